#!/usr/bin/env bash
# The viewer during a drag and an orbit (examples/view-session.json: 12 drag steps and 8 orbit
# steps in a 512² window, render --size 256, the head phantom at grid 32³), under Xvfb: the
# median wall time of the frames while the input moved, for
#   1. the viewer before issue 16: slices, no skipping, full resolution (--fps 0);
#   2. ray casting with skipping at full resolution (--fps 0);
#   3. the default: ray casting with skipping, resolution chosen to hold --fps 15;
#   4. the same holding --fps 2.
# Usage: bash scripts/viewer-fps.sh [BINARY]   (default target/debug/vkdeform; build it first)
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${1:-target/debug/vkdeform}
out=$(mktemp -d)
run() {
    local label=$1; shift
    local line
    line=$(xvfb-run -a -s "-screen 0 640x640x24" "$bin" view --replay examples/view-session.json --out "$out" "$@" | grep '^interactive:')
    printf '%-44s %s\n' "$label ($*)" "${line#interactive: }"
}
# One untimed run first: lavapipe compiles the shaders into Mesa's cache.
xvfb-run -a -s "-screen 0 640x640x24" "$bin" view --replay examples/view-session.json --out "$out" >/dev/null
run "before: slices, no skipping, full size" --mode slices --no-skip --fps 0
run "ray casting, skipping, full size" --fps 0
run "default: ray casting, skipping, 15 fps budget"
run "ray casting, skipping, 2 fps budget" --fps 2
rm -rf "$out"
