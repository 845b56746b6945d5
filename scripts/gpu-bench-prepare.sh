#!/usr/bin/env bash
# Prepares, here, everything scripts/gpu-bench.sh needs on the device tool's GPU machine, which
# has no network and no Rust toolchain (issue 21):
#   target/release/vkdeform   built here (cargo build --release --locked)
#   data/cranium.mha          the Cranium CT (scripts/fetch-ct-head.sh; GPL-2, never committed)
#   .gl/*.deb                 the Vulkan loader and the GL libraries the NVIDIA driver's Vulkan
#                             library needs (unpacked into / there when it lacks libvulkan.so.1)
#   .gl/layers/*.deb          the Khronos validation layer (unpacked under /tmp there)
# then checks that what travels fits the tool's 64 MiB and prints the call to make.
# Needs apt-get (downloads need no root; `apt-get update` may).
set -euo pipefail
cd "$(dirname "$0")/.."

echo "== release build"
cargo build --release --locked --bin vkdeform

# What the GPU machine cannot tell (it has no .git): the commit and the binary's checksum.
{
  echo "built: $(date -u +%Y-%m-%dT%H:%M:%SZ) on $(uname -srm)"
  echo "commit: $(git rev-parse HEAD)$(git diff --quiet HEAD -- src shaders_glsl build.rs Cargo.toml Cargo.lock || echo ' (with uncommitted changes)')"
  echo "binary sha256: $(sha256sum target/release/vkdeform | cut -d' ' -f1)"
} >/tmp/gpu-bench-build.txt

echo "== the Cranium CT"
bash scripts/fetch-ct-head.sh

echo "== Vulkan loader and validation layer packages (amd64) into .gl/"
lists=/tmp/gpu-bench-apt-lists
mkdir -p .gl/layers "$lists/partial"
o=(-oAPT::Architecture=amd64 -oAPT::Architectures=amd64 "-oDir::State::Lists=$lists")
apt-get "${o[@]}" update -qq
rm -f .gl/*.deb .gl/layers/*.deb
(cd .gl && apt-get "${o[@]}" download libvulkan1 libegl1 libglvnd0 libopengl0 libgl1 libglx0 libgles2)
(cd .gl/layers && apt-get "${o[@]}" download vulkan-validationlayers)
mv /tmp/gpu-bench-build.txt .gl/build.txt
ls -l .gl .gl/layers

tree_bytes=$(git ls-files -z --cached --others --exclude-standard | du -cb --files0-from=- 2>/dev/null | tail -n 1 | cut -f1)
carried_bytes=$(du -cb .gl target/release/vkdeform data/cranium.mha | tail -n 1 | cut -f1)
total=$((tree_bytes + carried_bytes))
echo "== what travels: $((total / 1048576)) MiB of 64 (working tree $((tree_bytes / 1048576)) MiB, carried $((carried_bytes / 1048576)) MiB)"
if [ "$total" -gt $((64 * 1048576)) ]; then
  echo "over the device tool's 64 MiB: remove untracked files from the working tree first" >&2
  exit 1
fi

echo "== the dry run of the same steps on this machine's device"
bash scripts/gpu-bench.sh --dry-run --bin target/release/vkdeform --out target/gpu-bench-dry

cat <<'EOF'
== ready. The device tool's call (one call; the script keeps to 420 s):
  run(command="bash scripts/gpu-bench.sh",
      carry=[".gl", "target/release/vkdeform", "data/cranium.mha"],
      timeout_s=480)
Its files come back under the reply's files_at: gpu-bench.tar.gz (everything), steps.tsv and
summary.md (the tables; or run scripts/gpu-bench-report.py on the archive). Then give_back.
EOF
