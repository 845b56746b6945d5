#!/usr/bin/env bash
# Fetches the Cranium CT from Debian's `invesalius-examples` package (GPL-2; never commit it)
# and writes data/cranium.mha: 256x256x108 int16 Hounsfield units, 0.957 x 0.957 x 1.5 mm.
# Needs no root: `apt-get download` fetches the .deb into a temporary folder.
set -euo pipefail
cd "$(dirname "$0")/.."

out=data/cranium.mha
matrix_sha256=d87fd5e6aaf2c4fdf4f3fe28ee3335192fc2464ed8e9682fc78530cb837938da
cranium_sha256=b42b41fca48382912c2c208c382350b6f6ee3b712b8cbf7b0ae55366c5a1995e
if [ -f "$out" ] && echo "$cranium_sha256  $out" | sha256sum -c --quiet - 2>/dev/null; then
  echo "$out is already there and checks out"
  exit 0
fi

tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
(cd "$tmp" && apt-get download invesalius-examples 2>&1 | grep -v "unsandboxed" >&2 || true)
ls "$tmp"/invesalius-examples_*.deb >/dev/null 2>&1 || {
  echo "apt-get download invesalius-examples failed; run 'apt-get update' (as root) and try again" >&2
  exit 1
}
dpkg-deb -x "$tmp"/invesalius-examples_*.deb "$tmp/pkg"
inv3="$tmp/pkg/usr/share/doc/invesalius-examples/examples/Cranium.inv3"
mkdir -p "$tmp/inv3"
tar -xzf "$inv3" -C "$tmp/inv3"
matrix=$(find "$tmp/inv3" -name matrix.dat | head -n 1)
plist=$(find "$tmp/inv3" -name main.plist | head -n 1)
[ -n "$matrix" ] && [ -n "$plist" ] || { echo "Cranium.inv3 holds no matrix.dat/main.plist" >&2; exit 1; }

echo "$matrix_sha256  $matrix" | sha256sum -c --quiet - || {
  echo "matrix.dat does not match the expected checksum; the package changed" >&2
  exit 1
}
# The metadata this file relies on (shape 108 256 256, int16, spacing 0.957 0.957 1.5).
grep -q "<string>int16</string>" "$plist"
grep -A4 "<key>shape</key>" "$plist" | grep -q "<integer>108</integer>"

mkdir -p data
{
  printf 'ObjectType = Image\n'
  printf 'NDims = 3\n'
  printf 'BinaryData = True\n'
  printf 'BinaryDataByteOrderMSB = False\n'
  printf 'CompressedData = False\n'
  printf 'DimSize = 256 256 108\n'
  printf 'ElementSpacing = 0.9570312 0.9570312 1.5\n'
  printf 'ElementType = MET_SHORT\n'
  printf 'ElementDataFile = LOCAL\n'
  cat "$matrix"
} > "$tmp/cranium.mha"
echo "$cranium_sha256  $tmp/cranium.mha" | sha256sum -c --quiet - || { echo "data/cranium.mha came out different" >&2; exit 1; }
mv "$tmp/cranium.mha" "$out"
echo "wrote $out ($(stat -c %s "$out") bytes; Cranium example of InVesalius, GPL-2)"
