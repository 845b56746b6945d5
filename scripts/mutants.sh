#!/usr/bin/env bash
# Applies each deliberate mutation in scripts/mutants/ (a wrong kernel or reference, kept out of
# the build), runs the test its header names, and checks that the test FAILS; then reverts it.
# A mutant that passes its test is a check that cannot fail: the script says so and exits 1.
#
#   bash scripts/mutants.sh                 # every mutant
#   bash scripts/mutants.sh NAME [NAME...]  # the named ones (file names without .patch)
#
# Each patch starts with a header: "Mutant: NAME" and "Test: <cargo test arguments>", then the
# diff (git apply skips the header). The working tree must not have changes to the patched
# files, and nobody else may build or test in it meanwhile (the mutant is in the tree while
# its tests run): where others share the tree, run it in a worktree
# (`git worktree add /tmp/mutants && bash /tmp/mutants/scripts/mutants.sh`). Each mutant
# rebuilds the library (shaders included) and its test targets; each test run is limited to
# MUTANT_TIMEOUT seconds (default 900: a hung test counts as not killed).
set -uo pipefail
cd "$(dirname "$0")/.."
dir=scripts/mutants
if [ $# -gt 0 ]; then
    names=("$@")
else
    names=()
    for p in "$dir"/*.patch; do names+=("$(basename "$p" .patch)"); done
fi
export VKDEFORM_VALIDATION=1
survived=0
current=""
timeout_s=${MUTANT_TIMEOUT:-900}
revert() {
    [ -z "$current" ] && return 0
    if ! git apply -R "$current"; then
        echo "could not revert $current: the tree holds the mutant; fix it by hand" >&2
        exit 3
    fi
    current=""
}
trap revert EXIT
trap 'revert; exit 130' INT TERM
printf '%-32s %-8s %s\n' mutant result "test"
for name in "${names[@]}"; do
    patch="$dir/$name.patch"
    [ -f "$patch" ] || { echo "no such mutant: $patch" >&2; exit 2; }
    mapfile -t tests < <(sed -n 's/^Test: //p' "$patch")
    [ ${#tests[@]} -gt 0 ] || { echo "$patch: no 'Test:' line" >&2; exit 2; }
    git apply --check "$patch" || { echo "$patch does not apply" >&2; exit 2; }
    git apply "$patch" && current="$patch"
    mkdir -p target/mutants
    # Every test the header names must fail on the mutant.
    for k in "${!tests[@]}"; do
        read -r -a args <<<"${tests[$k]}"
        log="target/mutants/$name.$k.log"
        if timeout "$timeout_s" cargo test "${args[@]}" >"$log" 2>&1; then
            result=SURVIVED
            survived=$((survived + 1))
        elif grep -q "^test result: FAILED\|panicked at" "$log"; then
            result=killed
        else
            result=BROKEN   # it did not build, or timed out: not a test failure
            survived=$((survived + 1))
        fi
        printf '%-32s %-8s %s\n' "$name" "$result" "${args[*]}"
        if [ "$result" = killed ]; then
            grep -m1 -A1 "panicked at" "$log" | tail -1 | cut -c1-200 | sed 's/^/    /'
        fi
    done
    revert
done
[ "$survived" -eq 0 ] || { echo "$survived mutant(s) not killed (logs in target/mutants/)" >&2; exit 1; }
