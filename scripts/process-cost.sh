#!/usr/bin/env bash
# What a user pays, measured from outside (issue 14): one soft material everywhere, the head
# phantom 128³, one local grab of 2 h (the same reach in elements at every size), relaxation,
# inversion and a render, each size run as a whole process under /usr/bin/time -v:
# `vkdeform run SCENE --png` for 64³ dense and 256³, 512³, 1024³ bricked (8³ bricks, the
# default 512 MiB budget). Prints a table of wall time (and its ratio to the 64³ run), peak RSS,
# and the engine's GPU ms per stage; writes out/process-cost/summary.md.
# On lavapipe device memory is host memory, so peak RSS counts the grids too. Usage:
#   scripts/process-cost.sh [SIZES...]      (default: 64 256 512 1024)
#   VKDEFORM_BIN=target/release/vkdeform scripts/process-cost.sh
#   RENDER=0 scripts/process-cost.sh        (no --png: the grid's cost without the render's)
set -euo pipefail
cd "$(dirname "$0")/.."
bin="${VKDEFORM_BIN:-target/debug/vkdeform}"
sizes=("$@")
if [ ${#sizes[@]} -eq 0 ]; then sizes=(64 256 512 1024); fi
[ -x /usr/bin/time ] || { echo "needs /usr/bin/time (apt-get install time)" >&2; exit 2; }
[ -x "$bin" ] || { echo "no $bin: cargo build first (or set VKDEFORM_BIN)" >&2; exit 2; }
out=out/process-cost
render="${RENDER:-1}"
if [ "$render" = 0 ]; then out=out/process-cost-no-render; fi
mkdir -p "$out"
rows=()
base_wall=""
for n in "${sizes[@]}"; do
  storage=bricked
  if [ "$n" -le 64 ]; then storage=dense; fi
  # 2 h along z at the head's centre: h = 1/n of the unit box.
  mv=$(python3 -c "print(-2.0 / $n)")
  scene="$out/grid-$n.toml"
  cat > "$scene" <<TOML
# scripts/process-cost.sh: ${n}³ $storage, one soft material, one grab of 2 h.
[volume]
source = "phantom:head"
size = [128, 128, 128]
spacing = [1.0, 1.0, 1.0]

[grid]
dims = [$n, $n, $n]
storage = "$storage"
brick = 8

[[material]]
name = "soft"
amin = 0.8
amax = 1.25
shear = 0.15

[[interaction]]
kind = "grab"
at = [0.5, 0.5, 0.5]
move = [0.0, 0.0, $mv]

[pipeline]
relax_idle_max_passes = 0

[render]
width = 256
height = 256
TOML
  log="$out/grid-$n.log"
  # Once untimed first: lavapipe compiles each shader variant on its first dispatch and keeps
  # it in Mesa's disk cache, so the first run after a build pays LLVM; the timed run is a
  # user's second start.
  "$bin" run "$scene" > /dev/null 2>&1 || true
  png=(--png "$out/grid-$n.png")
  if [ "$render" = 0 ]; then png=(); fi
  if ! /usr/bin/time -v "$bin" run "$scene" "${png[@]}" > "$log" 2>&1; then
    echo "${n}³: failed, see $log" >&2
    tail -5 "$log" >&2
    rows+=("| ${n}³ | $storage | failed | | | $(grep -m1 -i error "$log" | cut -c1-80) |")
    continue
  fi
  wall=$(awk -F': ' '/Elapsed \(wall clock\)/ {print $2}' "$log" | awk -F: '{ if (NF == 3) print $1*3600 + $2*60 + $3; else print $1*60 + $2 }')
  rss=$(awk -F': ' '/Maximum resident set size/ {printf "%.0f", $2 / 1024}' "$log")
  if [ -z "$base_wall" ]; then base_wall="$wall"; fi
  ratio=$(python3 -c "print(f'{$wall / $base_wall:.2f}')")
  gpu=$(grep -E '^    (chainmail|relaxation|inverse):' "$log" | grep -o '[0-9.]* ms GPU' | awk '{printf "%s%.0f", (NR > 1 ? " / " : ""), $1}')
  render_ms=$(grep -o 'in [0-9.]* ms GPU' "$log" | awk '{printf "%.0f", $2}' || true)
  frame="$gpu / ${render_ms:--}"
  rows+=("| ${n}³ | $storage | $wall | $ratio | $rss | $frame |")
  echo "${n}³ $storage: wall $wall s (x$ratio), peak RSS $rss MiB"
done
{
  prefix=""
  if [ "$render" = 0 ]; then prefix="RENDER=0 "; fi
  echo "Command: \`${prefix}scripts/process-cost.sh ${sizes[*]}\` ($bin; $(date -u +%Y-%m-%d))."
  echo
  echo "| grid | storage | wall s | wall vs first | peak RSS MiB | GPU ms: ChainMail / relax / invert / render |"
  echo "| --- | --- | ---: | ---: | ---: | --- |"
  printf '%s\n' "${rows[@]}"
} | tee "$out/summary.md"
