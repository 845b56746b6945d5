#!/usr/bin/env bash
# Links Debian's shaderc and glslang into build.rs instead of compiling glslang from source.
#
# shaderc-sys builds glslang with cmake when it finds no usable system library (about 15 of the
# 25 minutes of a first build on 2 cores). Debian 12 ships shaderc (libshaderc-dev) but its
# libshaderc.so is under-linked (it needs glslang, which glslang-dev ships only as static
# archives), so shaderc-sys cannot use it alone. This script checks that the static archives
# are all there and writes .cargo/config.toml (ignored by git) with an override of shaderc-sys's
# build script (`links = "shaderc"`) that links libshaderc_combined.a with glslang's and
# SPIRV-Tools' archives. Without it, or with `--remove`, the build compiles glslang as before.
#
#   apt-get install libshaderc-dev glslang-dev spirv-tools
#   bash scripts/system-shaderc.sh            # writes .cargo/config.toml
#   bash scripts/system-shaderc.sh --remove   # back to build-from-source
#
# It links a probe program against the archives and compiles a shader with it before writing.
# Exit codes: 0 written (or removed); 2 nothing written: a library missing (the apt command is
# printed), the archives do not link, or the probe failed.
set -euo pipefail
cd "$(dirname "$0")/.."

config=.cargo/config.toml
marker="# written by scripts/system-shaderc.sh"

if [ "${1:-}" = "--remove" ]; then
  if [ -f "$config" ] && grep -qF "$marker" "$config"; then
    rm -f "$config"
    echo "removed $config: shaderc-sys builds glslang from source again"
  else
    echo "no $config written by this script; nothing to remove"
  fi
  exit 0
fi
if [ $# -gt 0 ]; then
  echo "usage: bash scripts/system-shaderc.sh [--remove]" >&2
  exit 2
fi

triple="$(rustc -vV | sed -n 's/^host: //p')"
case "$triple" in
  x86_64-unknown-linux-gnu) multiarch=x86_64-linux-gnu ;;
  aarch64-unknown-linux-gnu) multiarch=aarch64-linux-gnu ;;
  *)
    echo "system shaderc: host $triple is not a Debian/Ubuntu multiarch Linux; keep build-from-source" >&2
    exit 2
    ;;
esac
libdir="/usr/lib/$multiarch"

# Required archives (→ Debian package), then glslang's parts that glslang 12 (Debian 12) ships
# as archives of their own and later versions fold into libglslang.a: linked where present.
required=(shaderc_combined:libshaderc-dev glslang:glslang-dev SPIRV-Tools-opt:spirv-tools SPIRV-Tools:spirv-tools)
optional=(MachineIndependent OSDependent OGLCompiler GenericCodeGen SPIRV glslang-default-resource-limits)
missing_pkgs=()
names=()
for entry in "${required[@]}"; do
  name="${entry%%:*}"
  if [ ! -f "$libdir/lib$name.a" ]; then
    echo "system shaderc: $libdir/lib$name.a is missing (package ${entry##*:})" >&2
    missing_pkgs+=("${entry##*:}")
  fi
  names+=("$name")
done
if [ ${#missing_pkgs[@]} -gt 0 ]; then
  pkgs="$(printf '%s\n' "${missing_pkgs[@]}" | sort -u | tr '\n' ' ')"
  echo "install them with: apt-get install $pkgs(nothing written; the build compiles glslang from source)" >&2
  exit 2
fi
for name in "${optional[@]}"; do
  if [ -f "$libdir/lib$name.a" ]; then names+=("$name"); fi
done

# The archives must link and compile a shader, or the override would break the build.
if ! command -v cc >/dev/null; then
  echo "system shaderc: no C compiler (cc) to check the archives with; apt-get install g++ (nothing written)" >&2
  exit 2
fi
probe="$(mktemp -d)"
trap 'rm -rf "$probe"' EXIT
cat >"$probe/probe.c" <<'C'
#include <shaderc/shaderc.h>
#include <string.h>
int main(void) {
  const char *src = "#version 450\nlayout(local_size_x = 1) in;\nvoid main() {}\n";
  shaderc_compiler_t c = shaderc_compiler_initialize();
  shaderc_compilation_result_t r =
      shaderc_compile_into_spv(c, src, strlen(src), shaderc_compute_shader, "probe.comp", "main", NULL);
  int ok = shaderc_result_get_compilation_status(r) == shaderc_compilation_status_success &&
           shaderc_result_get_length(r) > 20;
  shaderc_result_release(r);
  shaderc_compiler_release(c);
  return ok ? 0 : 1;
}
C
link_flags=()
for name in "${names[@]}"; do link_flags+=("-l$name"); done
if ! cc "$probe/probe.c" -o "$probe/probe" -L"$libdir" -Wl,--start-group "${link_flags[@]}" -Wl,--end-group \
  -lstdc++ -lm -lpthread 2>"$probe/link.log"; then
  echo "system shaderc: the archives in $libdir do not link together (nothing written):" >&2
  head -5 "$probe/link.log" >&2
  exit 2
fi
if ! "$probe/probe"; then
  echo "system shaderc: the linked shaderc did not compile a test shader (nothing written)" >&2
  exit 2
fi
libs=()
for name in "${names[@]}"; do libs+=("\"static=$name\""); done

if [ -f "$config" ] && ! grep -qF "$marker" "$config"; then
  echo "system shaderc: $config exists and was not written by this script; add the override by hand:" >&2
  echo "  [target.$triple.shaderc] rustc-link-search = [\"native=$libdir\"], rustc-link-lib = [${libs[*]}, \"dylib=stdc++\"]" >&2
  exit 2
fi

mkdir -p .cargo
tmp="$(mktemp "$config.XXXXXX")"
{
  echo "$marker: shaderc-sys's build script is replaced by Debian's"
  echo "# shaderc and glslang archives. Delete this file (or run the script with --remove) to"
  echo "# compile glslang from source instead."
  echo "[target.$triple.shaderc]"
  echo "rustc-link-search = [\"native=$libdir\"]"
  echo "rustc-link-lib = [$(IFS=,; echo "${libs[*]}" | sed 's/,/, /g'), \"dylib=stdc++\"]"
} >"$tmp"
mv "$tmp" "$config"
echo "wrote $config: build.rs links Debian's shaderc ($(dpkg-query -W -f='${Version}' libshaderc-dev 2>/dev/null || echo '?')) and glslang ($(dpkg-query -W -f='${Version}' glslang-dev 2>/dev/null || echo '?'))"
