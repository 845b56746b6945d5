#!/usr/bin/env bash
# The soak: 10 000 consecutive grabs on the head phantom (16^3 grid, an idle relaxation every
# 50), checking that host and device memory and the passes per grab stay bounded and that no
# element is ever NaN or infinite. Writes out/soak/soak.json and soak.csv; exits non-zero if any
# check failed. About 10 minutes on lavapipe (2 cores). docs/ROBUSTNESS.md has the last result.
set -euo pipefail
cd "$(dirname "$0")/.."
grabs="${1:-10000}"
cargo build --release --locked
target/release/vkdeform bench --soak "$grabs" --grid 16 --out out/soak
