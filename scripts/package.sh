#!/usr/bin/env bash
# Builds a release: the binaries (v2xpnp, agent_node, fusion_node, map_node) stripped,
# with the rpath $ORIGIN/../lib, and the files they ship with, in an install prefix
#
#   v2xpnp-<version>-linux-x86_64[-cuda]/bin/      the binaries, v2xpnp-link-libtorch, gpu_check.sh
#   v2xpnp-<version>-linux-x86_64[-cuda]/lib/      empty: v2xpnp-link-libtorch links libtorch here
#   v2xpnp-<version>-linux-x86_64[-cuda]/share/v2xpnp/{launch_yaml,models/configs,models/weights,bags}
#
# as a folder and a .tar.gz beside it, and prints the archive's size (it fails over
# 64 MiB). libtorch is not packed: the release runs against the user's libtorch 2.11 or
# PyTorch 2.11 (scripts/release/README.md, the release's README).
#
#   bash scripts/package.sh                 # setup, release build, package into out/release
#   bash scripts/package.sh --no-build      # package the binaries already in target/release
#   bash scripts/package.sh --cuda          # the CUDA build (scripts/cargo_cuda.sh) instead
#
# Options: --out DIR (default out/release), --bin-dir DIR (where the built binaries
# are; default target/release, with --cuda target/cuda/x86_64-unknown-linux-gnu/release),
# --max-mib N (default 64). V2XPNP_PACKAGE_NO_BUILD=1 is --no-build.
# The archive is reproducible: sorted names, owner 0, file times of the last commit.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

log() { printf 'package: %s\n' "$*"; }
die() { printf 'package: error: %s\n' "$*" >&2; exit 1; }

BINARIES=(v2xpnp agent_node fusion_node map_node)
build=1
[[ "${V2XPNP_PACKAGE_NO_BUILD:-0}" == 1 ]] && build=0
cuda=0
out="$root/out/release"
bin_dir=""
max_mib=64
while (($#)); do
  case "$1" in
    --no-build) build=0 ;;
    --cuda) cuda=1 ;;
    --out) out="${2:?--out needs a folder}"; shift ;;
    --bin-dir) bin_dir="${2:?--bin-dir needs a folder}"; shift ;;
    --max-mib) max_mib="${2:?--max-mib needs a number}"; shift ;;
    -h | --help) sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) die "unknown argument $1 (--no-build, --cuda, --out DIR, --bin-dir DIR, --max-mib N)" ;;
  esac
  shift
done
[[ "$max_mib" =~ ^[0-9]+$ ]] || die "--max-mib $max_mib is not a number"

if [[ -z "$bin_dir" ]]; then
  if ((cuda)); then bin_dir="$root/target/cuda/x86_64-unknown-linux-gnu/release"; else bin_dir="$root/target/release"; fi
fi

# --- build ------------------------------------------------------------------------
if ((build)); then
  if ((cuda)); then
    bash scripts/setup.sh --cuda
    bash scripts/cargo_cuda.sh build --release -p v2xpnp-cli -p v2xpnp-nodes --bins
  else
    bash scripts/setup.sh
    cargo build --release -p v2xpnp-cli -p v2xpnp-nodes --bins
  fi
fi
for tool in strip readelf patchelf tar gzip; do
  command -v "$tool" >/dev/null 2>&1 || die "$tool is missing: run scripts/setup.sh (it installs binutils, patchelf, tar, gzip)"
done
for b in "${BINARIES[@]}"; do
  [[ -x "$bin_dir/$b" ]] || die "$bin_dir/$b is not built (cargo build --release -p v2xpnp-cli -p v2xpnp-nodes --bins, or drop --no-build)"
done
links_cuda=0
if readelf -d "$bin_dir/v2xpnp" | grep -q 'NEEDED.*\[libtorch_cuda\.so\]'; then links_cuda=1; fi
((cuda == links_cuda)) || die "$bin_dir/v2xpnp $( ((links_cuda)) && echo links || echo 'does not link') libtorch_cuda.so, but --cuda was $( ((cuda)) && echo given || echo 'not given')"

version="$(sed -n 's/^version = "\(.*\)"$/\1/p' Cargo.toml | head -n 1)"
[[ -n "$version" ]] || die "no version in Cargo.toml"
name="v2xpnp-$version-linux-x86_64"
((cuda)) && name+="-cuda"
mkdir -p "$out"
out="$(cd "$out" && pwd)"
stage="$out/.$name.tmp.$$"
trap 'rm -rf -- "$stage"' EXIT
rm -rf -- "$stage"
mkdir -p "$stage/bin" "$stage/lib" "$stage/share/v2xpnp"

# --- bin/ -------------------------------------------------------------------------
# Stripped copies (target/release keeps its symbols), rpath $ORIGIN/../lib as RPATH
# (not RUNPATH, as in .cargo/config.toml): libtorch's own dependencies are searched
# there too.
for b in "${BINARIES[@]}"; do
  cp -- "$bin_dir/$b" "$stage/bin/$b"
  chmod u+w "$stage/bin/$b"
  strip --strip-all "$stage/bin/$b"
  patchelf --force-rpath --set-rpath '$ORIGIN/../lib' "$stage/bin/$b"
  rpath="$(readelf -d "$stage/bin/$b" | sed -n 's/.*(RPATH).*\[\(.*\)\]/\1/p')"
  [[ "$rpath" == '$ORIGIN/../lib' ]] || die "$b: rpath is '$rpath' after patchelf"
  if readelf -d "$stage/bin/$b" | grep -q RUNPATH; then die "$b has a RUNPATH"; fi
done
install -m 755 scripts/release/v2xpnp-link-libtorch "$stage/bin/v2xpnp-link-libtorch"
install -m 755 scripts/release/gpu_check.sh "$stage/bin/gpu_check.sh" # issue 15 item 3: BENCHMARKS.md

# --- share/v2xpnp -----------------------------------------------------------------
# The layout of the source tree, so $(find-pkg-share v2xpnp)/models/... in the launch
# files and the commands' defaults find the same relative paths.
share="$stage/share/v2xpnp"
mkdir -p "$share/models/configs" "$share/models/weights" "$share/bags"
cp -r launch_yaml "$share/launch_yaml"
cp models/configs/*.yaml "$share/models/configs/"
cp models/weights/*.safetensors models/weights/README.md "$share/models/weights/"
cp bags/sample_vc.mcap bags/README.md "$share/bags/"
for f in bags/*.yaml; do [[ -f "$f" ]] && cp "$f" "$share/bags/"; done # the scenarios they were made from
cp scripts/release/README.md "$share/README.md"
cp scripts/release/README.md "$stage/README.md"
commit="$(git rev-parse --short=12 HEAD 2>/dev/null || echo unknown)"
dirty=""
[[ -n "$(git status --porcelain 2>/dev/null | head -n 1)" ]] && dirty=" (built from a working tree with uncommitted changes)"
libtorch_kind="CPU"
((cuda)) && libtorch_kind="CUDA"
printf 'v2xpnp %s, commit %s%s, libtorch 2.11 (%s build), %s\n' \
  "$version" "$commit" "$dirty" "$libtorch_kind" "$(uname -m)" >"$share/VERSION"
[[ ! -e "$share/launch_yaml/vc.launch.yaml" ]] && die "no launch_yaml/vc.launch.yaml"

# --- folder and archive -----------------------------------------------------------
rm -rf -- "${out:?}/$name"
mv -T -- "$stage" "$out/$name"
trap - EXIT
mtime="$(git log -1 --format=%ct 2>/dev/null || date +%s)"
archive="$out/$name.tar.gz"
tar -C "$out" --sort=name --owner=0 --group=0 --numeric-owner --mtime="@$mtime" \
  -cf - "$name" | gzip -n -9 >"$archive.tmp"
mv -f -- "$archive.tmp" "$archive"

bytes="$(stat -c %s "$archive")"
limit=$((max_mib * 1024 * 1024))
mib="$(awk -v b="$bytes" 'BEGIN {printf "%.1f", b / 1048576}')"
unpacked="$(du -sb "$out/$name" | cut -f1)"
log "folder  $out/$name ($(awk -v b="$unpacked" 'BEGIN {printf "%.1f", b / 1048576}') MiB unpacked)"
for b in "${BINARIES[@]}"; do
  log "  bin/$b $(awk -v b="$(stat -c %s "$out/$name/bin/$b")" 'BEGIN {printf "%.1f", b / 1048576}') MiB (stripped; $(awk -v b="$(stat -c %s "$bin_dir/$b")" 'BEGIN {printf "%.1f", b / 1048576}') MiB built)"
done
log "archive $archive: $bytes bytes = $mib MiB (limit $max_mib MiB)"
((bytes <= limit)) || die "the archive is $mib MiB, over the $max_mib MiB limit"
