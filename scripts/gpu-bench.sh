#!/usr/bin/env bash
# The prepared benchmark run for a real GPU (issue 21). It runs a vkdeform binary built
# elsewhere (never builds), each step under its own timeout inside one overall deadline, and
# writes everything under one folder:
#
#   env.txt          machine, driver and Vulkan loader facts (nvidia-smi, ldconfig, VK_* variables)
#   steps.tsv        one line per step: name, exit code, seconds, timeout, command
#   summary.md       the tables of docs/PERFORMANCE.md (scripts/gpu-bench-report.py), or why not
#   info/            `vkdeform info` as text and JSON (device, limits, chosen settings)
#   profile-<mode>-g<i>-v<j>/
#                    `bench` (one frame stage by stage, illumination on) at the i-th grid of
#                    GRIDS and the j-th viewport of VIEWS, for mode slices and raycast
#   table1/          `bench --table1` on the head phantom and the Cranium CT
#   table1-goal/     the same at grid 256 and 1024² only (the goal: ≥ 60 fps on an H100)
#   bricks/          `bench --bricks --uniform`
#   tradeoff/        `tradeoff`, a small sweep
#   skipping/        `bench --skipping`: the renderer with and without empty-space skipping
#   layouts/         `bench --layouts`: storage images against storage buffers (issue 15)
#   chainmail-block/, chainmail-global/  `bench` at the second grid, 64² viewport, with each
#                    ChainMail schedule: dispatches, local iterations, ms (issue 15)
#   relax-block/     the same with `--relax-schedule block` (relaxation in blocks: two
#                    dispatches a frame; chainmail-block/ is its red-black baseline)
#   relax-z-run/     the same with `--z-run 16`: the dense relaxation pass in runs of 16
#                    along z, lavapipe's choice, against the GPU's 1 in chainmail-block/
#   demo/            `demo` under validation; its log must end with "validation messages: 0"
#   <step>.log       each step's stdout and stderr
#
# The real run's sizes: GRIDS 64,128; VIEWS 512,1024; Table 1 grids 16..256 at 512²; bricks
# 64,256,512,1024; tradeoff and demo at 1024². `--dry-run` runs the same steps, writing the same
# files, at small sizes on whatever device there is (lavapipe in CI), in a minute or two.
#
# Usage:
#   scripts/gpu-bench.sh [--dry-run] [--bin PATH] [--out DIR] [--cranium PATH] [--deadline SECONDS]
#
# Defaults: --bin target/release/vkdeform; --cranium data/cranium.mha; --out out/gpu-bench, or
# /tmp/gpu-bench when $OUT is set (the device tool's folder): then the folder is also packed
# into $OUT/gpu-bench.tar.gz after every step, with steps.tsv and summary.md beside it, because
# only a few files come back from there; --deadline 420 (real) or 600 (dry run).
#
# On the device tool's GPU machine (docs/PERFORMANCE.md, "Real GPU"), prepared by
# scripts/gpu-bench-prepare.sh: the Vulkan loader comes from .gl/*.deb, the validation layer
# from .gl/layers/*.deb, both carried with the binary and the CT.
#
# Exit code: 0 when every step passed and every expected file is there, 1 otherwise (the
# results written so far are kept either way).
set -uo pipefail
cd "$(dirname "$0")/.."

dry_run=0
bin=target/release/vkdeform
cranium=data/cranium.mha
out=""
deadline=""
while [ $# -gt 0 ]; do
  case "$1" in
    --dry-run) dry_run=1 ;;
    --bin) bin="$2"; shift ;;
    --out) out="$2"; shift ;;
    --cranium) cranium="$2"; shift ;;
    --deadline) deadline="$2"; shift ;;
    -h|--help) sed -n '2,37p' "$0"; exit 0 ;;
    *) echo "gpu-bench.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
  esac
  shift
done

# With $OUT set, the results are packed into $OUT (the device tool brings back at most 8
# files from there): $OUT/gpu-bench.tar.gz holds everything, beside copies of steps.tsv and
# summary.md; the folder itself is written outside $OUT.
pack=""
if [ -n "${OUT:-}" ]; then
  mkdir -p "$OUT"
  pack="$(cd "$OUT" && pwd)/gpu-bench.tar.gz"
  if [ -z "$out" ]; then out=/tmp/gpu-bench; fi
fi
if [ -z "$out" ]; then out=out/gpu-bench; fi
chmod +x "$bin" 2>/dev/null || true # a carried file may lose its execute bit
if [ ! -x "$bin" ]; then
  echo "gpu-bench.sh: no vkdeform binary at '$bin' (build it with 'cargo build --release', or pass --bin)" >&2
  exit 2
fi
case "$deadline" in
  "") if [ $dry_run = 1 ]; then deadline=600; else deadline=420; fi ;;
  *[!0-9]*) echo "gpu-bench.sh: --deadline must be whole seconds, got '$deadline'" >&2; exit 2 ;;
esac
bin=$(cd "$(dirname "$bin")" && pwd)/$(basename "$bin")
rm -rf "$out"
mkdir -p "$out"

# The sizes. Per step: a timeout (seconds) of its own, cut to what is left of the deadline.
if [ $dry_run = 1 ]; then
  GRIDS=(8 16); VIEWS=(64 96)
  # (the goal step on the phantom only: the same files, a minute less on lavapipe)
  TABLE1_GRIDS=8,16; TABLE1_VIEW=64; TABLE1_GOAL=(--grids 16 --size 96); GOAL_CRANIUM=no-ct-in-the-dry-run
  BRICK_SIZES=16,32; BRICK_ARGS=(--brick 8 --dense-up-to 32)
  TRADEOFF_ARGS=(--grids 8,16 --relax 0,2 --iterations 1,3 --precision f32,f16 --filter hardware --size 64 --frames 1)
  DEMO_ARGS=(--size 64 --grid 8 --phantom-size 64)
  PROFILE_EXTRA=(--iterations 2)
  SKIP_ARGS=(--viewports 64 --iterations 1 --grid 8)
  T_INFO=60; T_PROFILE=120; T_TABLE1=240; T_BRICKS=240; T_TRADEOFF=240; T_DEMO=240
else
  GRIDS=(64 128); VIEWS=(512 1024)
  TABLE1_GRIDS=16,32,64,128,256; TABLE1_VIEW=512; TABLE1_GOAL=(--grids 256 --size 1024); GOAL_CRANIUM=$cranium
  BRICK_SIZES=64,256,512,1024; BRICK_ARGS=()
  TRADEOFF_ARGS=(--grids 64,128 --relax 0,5 --iterations 1,3 --precision f32,f16 --filter hardware,manual --size 1024 --frames 3)
  DEMO_ARGS=(--size 1024)
  PROFILE_EXTRA=(--iterations 10 --warmup 2)
  SKIP_ARGS=(--viewports 512,1024 --iterations 5)
  T_INFO=30; T_PROFILE=30; T_TABLE1=90; T_BRICKS=90; T_TRADEOFF=90; T_DEMO=90
fi
MODES=(slices raycast)

# Every file a run writes, relative to $out: the dry run must write each of them too.
expected_files() {
  echo env.txt; echo steps.tsv; echo summary.md
  echo info/info.txt; echo info/info.json; echo info.log
  local m i j
  for m in "${MODES[@]}"; do
    for i in 1 2; do
      for j in 1 2; do
        echo "profile-$m-g$i-v$j/bench.json"; echo "profile-$m-g$i-v$j/bench.csv"; echo "profile-$m-g$i-v$j.log"
      done
    done
  done
  local t
  for t in table1 table1-goal; do
    for f in table1.json table1.csv table1.md; do echo "$t/$f"; done; echo "$t.log"
  done
  for f in bricks.json bricks.csv bricks.md; do echo "bricks/$f"; done; echo bricks.log
  for f in skipping.json skipping.md; do echo "skipping/$f"; done; echo skipping.log
  for f in layouts.json layouts.md; do echo "layouts/$f"; done; echo layouts.log
  for t in chainmail-block chainmail-global relax-block relax-z-run; do echo "$t/bench.json"; echo "$t.log"; done
  for f in tradeoff.json tradeoff.csv tradeoff.md tradeoff.png reference.png; do echo "tradeoff/$f"; done; echo tradeoff.log
  for f in before.png after.png side_by_side.png; do echo "demo/$f"; done; echo demo.log
}

start=$(date +%s)
left() { echo $((deadline - ($(date +%s) - start))); }

pack_results() {
  if [ -n "$pack" ]; then
    tar -czf "$pack.tmp" -C "$(dirname "$out")" "$(basename "$out")" && mv "$pack.tmp" "$pack"
    cp "$out/steps.tsv" "$(dirname "$pack")/steps.tsv"
    if [ -f "$out/summary.md" ]; then cp "$out/summary.md" "$(dirname "$pack")/summary.md"; fi
  fi
}

# The Vulkan loader, the driver and the validation layer on a machine that lacks them (the
# device tool's GPU machine); on a machine that has them (here, CI) nothing changes.
setup_vulkan() {
  # (grep without -q: with pipefail, -q can stop ldconfig by SIGPIPE and read as "missing")
  if ! ldconfig -p 2>/dev/null | grep 'libvulkan\.so\.1' >/dev/null; then
    if ls .gl/*.deb >/dev/null 2>&1; then
      echo "no libvulkan.so.1: unpacking the carried loader debs (.gl/*.deb)"
      for f in .gl/*.deb; do dpkg -x "$f" /; done
      ldconfig
    else
      echo "no libvulkan.so.1 and no .gl/*.deb to unpack (run scripts/gpu-bench-prepare.sh here first)"
    fi
  fi
  local nv=/usr/local/nvidia/share/vulkan/icd.d/nvidia_icd.json
  if [ -z "${VK_DRIVER_FILES:-}" ] && [ -f "$nv" ] &&
     ! ls /usr/share/vulkan/icd.d/nvidia* /etc/vulkan/icd.d/nvidia* >/dev/null 2>&1; then
    echo "the NVIDIA driver's manifest is outside the loader's search path: VK_DRIVER_FILES=$nv"
    export VK_DRIVER_FILES=$nv
    export __EGL_VENDOR_LIBRARY_FILENAMES=/usr/local/nvidia/share/glvnd/egl_vendor.d/10_nvidia.json
  fi
  # GPU_BENCH_CARRIED_LAYERS=1 uses the carried layer even where one is installed (to test it).
  if { [ "${GPU_BENCH_CARRIED_LAYERS:-0}" = 1 ] ||
       ! ls /usr/share/vulkan/explicit_layer.d/VkLayer_khronos_validation.json >/dev/null 2>&1; } &&
     ls .gl/layers/*.deb >/dev/null 2>&1; then
    echo "no validation layer installed: unpacking .gl/layers/*.deb into /tmp/gpu-bench-layers"
    rm -rf /tmp/gpu-bench-layers
    for f in .gl/layers/*.deb; do dpkg -x "$f" /tmp/gpu-bench-layers; done
    export VK_LAYER_PATH=/tmp/gpu-bench-layers/usr/share/vulkan/explicit_layer.d
    export LD_LIBRARY_PATH=/tmp/gpu-bench-layers/usr/lib/x86_64-linux-gnu${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}
  fi
}

write_env() {
  {
    echo "date: $(date -u +%Y-%m-%dT%H:%M:%SZ)"
    echo "mode: $([ $dry_run = 1 ] && echo dry-run || echo real)"
    echo "binary: $bin ($("$bin" --version 2>&1)), sha256 $(sha256sum "$bin" | cut -d' ' -f1)"
    if git rev-parse --git-dir >/dev/null 2>&1; then
      echo "source: commit $(git rev-parse HEAD)$(git diff --quiet HEAD -- src shaders_glsl build.rs Cargo.toml Cargo.lock || echo ' (with uncommitted changes)')"
    fi
    if [ -f .gl/build.txt ]; then echo "--- .gl/build.txt (written where the binary was built)"; cat .gl/build.txt; fi
    echo "uname: $(uname -srm)"
    echo "cpus: $(nproc)"
    grep -m1 'model name' /proc/cpuinfo 2>/dev/null
    grep MemTotal /proc/meminfo 2>/dev/null
    echo "--- nvidia-smi"
    timeout 20 nvidia-smi --query-gpu=name,driver_version,memory.total,clocks.max.sm --format=csv 2>&1 || echo "(no nvidia-smi)"
    echo "--- Vulkan loader"
    ldconfig -p 2>/dev/null | grep libvulkan || echo "(no libvulkan in ldconfig)"
    echo "--- Vulkan environment"
    env | grep -E '^(VK_|VKDEFORM_|LD_LIBRARY_PATH)' | sort || true
    echo "--- driver manifests"
    ls /usr/share/vulkan/icd.d /etc/vulkan/icd.d /usr/local/nvidia/share/vulkan/icd.d 2>/dev/null || true
  } >"$out/env.txt" 2>&1
}

# step NAME TIMEOUT COMMAND...: runs COMMAND with its output in NAME.log, records the line
# in steps.tsv, and packs the results.
status=0
step() {
  local name=$1 limit=$2; shift 2
  local remaining; remaining=$(left)
  if [ "$remaining" -lt "$limit" ]; then limit=$remaining; fi
  # Under 20 s left: a step that cannot finish writes nothing useful.
  if [ "$limit" -lt 20 ]; then
    printf '%s\t%s\t%s\t%s\t%s\n' "$name" skipped 0 0 "$*" >>"$out/steps.tsv"
    echo "== $name: skipped, ${remaining} s left of the ${deadline} s deadline"
    status=1
    return
  fi
  echo "== $name (timeout ${limit} s): $*"
  local t0 rc; t0=$(date +%s)
  timeout --kill-after=10 "$limit" "$@" >"$out/$name.log" 2>&1
  rc=$?
  local secs=$(($(date +%s) - t0))
  printf '%s\t%s\t%s\t%s\t%s\n' "$name" "$rc" "$secs" "$limit" "$*" >>"$out/steps.tsv"
  if [ $rc -ne 0 ]; then
    status=1
    echo "   exit $rc after ${secs} s; the end of $name.log:"
    tail -n 5 "$out/$name.log" | sed 's/^/   | /'
  else
    echo "   done in ${secs} s"
  fi
  pack_results
}

setup_vulkan
write_env
printf 'step\texit\tseconds\ttimeout\tcommand\n' >"$out/steps.tsv"

mkdir -p "$out/info"
step info "$T_INFO" bash -c "'$bin' info >'$out/info/info.txt' && '$bin' info --json >'$out/info/info.json' && cat '$out/info/info.txt'"

# The validation verdict first, then the goal figures (Table 1), then the rest.
step demo "$T_DEMO" env VKDEFORM_VALIDATION=1 "$bin" demo "${DEMO_ARGS[@]}" --out "$out/demo"
if ! grep -q '^validation messages: 0$' "$out/demo.log"; then
  echo "the demo did not end with 'validation messages: 0' (see demo.log)"
  status=1
fi

if [ ! -f "$cranium" ]; then
  echo "note: no CT at $cranium (scripts/fetch-ct-head.sh fetches it); Table 1 will have the phantom only" | tee -a "$out/env.txt"
fi
step table1-goal "$T_TABLE1" "$bin" bench --table1 "${TABLE1_GOAL[@]}" --cranium "$GOAL_CRANIUM" --out "$out/table1-goal"
step table1 "$T_TABLE1" "$bin" bench --table1 --grids "$TABLE1_GRIDS" --size "$TABLE1_VIEW" --cranium "$cranium" --out "$out/table1"

for m in "${MODES[@]}"; do
  for i in 1 2; do
    for j in 1 2; do
      g=${GRIDS[$((i - 1))]}; v=${VIEWS[$((j - 1))]}
      step "profile-$m-g$i-v$j" "$T_PROFILE" "$bin" bench --grid "$g" --size "$v" --mode "$m" --illumination \
        "${PROFILE_EXTRA[@]}" --out "$out/profile-$m-g$i-v$j"
    done
  done
done

step bricks "$T_BRICKS" "$bin" bench --bricks --sizes "$BRICK_SIZES" --uniform "${BRICK_ARGS[@]}" --out "$out/bricks"
step tradeoff "$T_TRADEOFF" "$bin" tradeoff "${TRADEOFF_ARGS[@]}" --out "$out/tradeoff"
step skipping "$T_PROFILE" "$bin" bench --skipping "${SKIP_ARGS[@]}" --out "$out/skipping"
step layouts "$T_PROFILE" "$bin" bench --layouts --iterations 9 --out "$out/layouts"
for sched in block global; do
  step "chainmail-$sched" "$T_PROFILE" "$bin" bench --grid "${GRIDS[1]}" --size 64 --schedule "$sched" \
    "${PROFILE_EXTRA[@]}" --out "$out/chainmail-$sched"
done
step relax-block "$T_PROFILE" "$bin" bench --grid "${GRIDS[1]}" --size 64 --relax-schedule block \
  "${PROFILE_EXTRA[@]}" --out "$out/relax-block"
step relax-z-run "$T_PROFILE" "$bin" --z-run 16 bench --grid "${GRIDS[1]}" --size 64 \
  "${PROFILE_EXTRA[@]}" --out "$out/relax-z-run"

# The tables, then the check that every expected file is there.
if command -v python3 >/dev/null; then
  python3 scripts/gpu-bench-report.py "$out" >"$out/summary.md" 2>"$out/report.log" || {
    echo "gpu-bench-report.py failed:"; cat "$out/report.log"; status=1
  }
else
  echo "(no python3 here: run scripts/gpu-bench-report.py on the results elsewhere)" >"$out/summary.md"
fi
rm -f "$out/report.log"
missing=0
while read -r f; do
  if [ ! -s "$out/$f" ]; then echo "missing or empty: $f"; missing=$((missing + 1)); fi
done < <(expected_files)
if [ $missing -gt 0 ]; then status=1; fi
echo "== $(($(date +%s) - start)) s in all; $missing expected files missing; results in $out${pack:+ and $pack}"
pack_results
exit $status
