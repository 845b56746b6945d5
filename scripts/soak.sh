#!/usr/bin/env bash
# The soak: consecutive grabs on the head phantom's face (pushed and pulled in turn at four
# points, an idle relaxation every 50), checking every frame (no link over 1e-4 h after
# ChainMail or relaxation, no fold, no NaN, never the pass cap) and that host and device memory
# stay flat. Writes out/soak/soak.json and soak.csv (a sample per 50 grabs, with the resident
# forward and inverse bricks); exits non-zero, naming the frame, if any check failed.
# docs/ROBUSTNESS.md has the last results. Usage:
#   scripts/soak.sh [GRABS] [bench options...]     e.g.
#   scripts/soak.sh 1000 --grid 32
#   scripts/soak.sh 1000 --grid 32 --storage bricked --memory-budget 8
set -euo pipefail
cd "$(dirname "$0")/.."
grabs="${1:-1000}"
shift || true
args=("$@")
if [ ${#args[@]} -eq 0 ]; then args=(--grid 32); fi
cargo build --release --locked
# Whole-process wall time and peak RSS from outside (Debian package `time`).
timer=()
if [ -x /usr/bin/time ]; then timer=(/usr/bin/time -v); else echo "no /usr/bin/time (apt-get install time): no peak RSS" >&2; fi
"${timer[@]}" target/release/vkdeform bench --soak "$grabs" "${args[@]}" --out out/soak
