#!/usr/bin/env bash
# Times what a new user runs, as the README says, from a fresh clone with an empty cargo cache
# (crates downloaded, every dependency compiled): scripts/system-shaderc.sh, the README's first
# command (`cargo run -- demo`, build included) and its second (`VKDEFORM_VALIDATION=1 cargo
# test`), and lists what the second compiled: the dev-dependencies (first built there) and
# vkdeform's test targets, and no crate the first had compiled, if the two builds' features agree. The figures in the README's "Setup" come from this script.
#
#   bash scripts/time-first-hour.sh [WORK_DIR]     (default /tmp/vkdeform-first-hour; removed first)
#
# Needs the README's apt packages and network access to crates.io. Exit code 1 if a command
# fails or the tests recompile a dependency.
set -euo pipefail
repo="$(cd "$(dirname "$0")/.." && pwd)"
work="${1:-/tmp/vkdeform-first-hour}"
rm -rf "$work"
mkdir -p "$work"
git clone -q "$repo" "$work/clone"
export CARGO_HOME="$work/cargo-home"
# rustup's proxies read the toolchain from RUSTUP_HOME, not CARGO_HOME.
export RUSTUP_HOME="${RUSTUP_HOME:-$HOME/.rustup}"
cd "$work/clone"

t() { # label, stdout file, stderr file, command...: runs it, prints its wall time
  local label="$1" out="$2" err="$3" start=$SECONDS
  shift 3
  if [ "$out" = "$err" ]; then "$@" >"$out" 2>&1; else "$@" >"$out" 2>"$err"; fi
  echo "$label: $((SECONDS - start)) s" | tee -a "$work/times.txt"
}

t "scripts/system-shaderc.sh" /dev/stdout /dev/stderr bash scripts/system-shaderc.sh
t "cargo run -- demo (build included)" "$work/demo.out" "$work/demo.err" cargo run -- demo
grep -E "^    Finished" "$work/demo.err" | tee -a "$work/times.txt"
t "VKDEFORM_VALIDATION=1 cargo test (its build included)" "$work/test.out" "$work/test.out" \
  env VKDEFORM_VALIDATION=1 cargo test
grep -E "^    Finished" "$work/test.out" | tee -a "$work/times.txt"
echo "compiled by the tests:" | tee -a "$work/times.txt"
grep "Compiling" "$work/test.out" | sort | uniq -c | tee -a "$work/times.txt"
echo "tests: $(grep '^test result' "$work/test.out" | awk '{p += $4; f += $6} END {print p " passed, " f " failed"}')" | tee -a "$work/times.txt"
compiled() { grep -o 'Compiling [^ ]* v[^ ]*' "$1" | sort -u || true; }
rebuilt="$(comm -12 <(compiled "$work/demo.err") <(compiled "$work/test.out") | grep -v '^Compiling vkdeform ' || true)"
echo "compiled by both (beyond vkdeform's test targets): ${rebuilt:-nothing}" | tee -a "$work/times.txt"
if [ -n "$rebuilt" ]; then
  echo "the tests recompiled what the demo had built" >&2
  exit 1
fi
