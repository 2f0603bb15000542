#!/usr/bin/env bash
# Runs cargo against libtorch with CUDA (.deps/libtorch-cuda, from
# `scripts/setup.sh --cuda`), in a target folder of its own, so the CPU build in
# target/release stays as it is:
#
#   bash scripts/setup.sh --cuda
#   bash scripts/cargo_cuda.sh build --release -p v2xpnp-cli -p v2xpnp-nodes --bins
#   target/cuda/x86_64-unknown-linux-gnu/release/v2xpnp eval --device cuda ...
#
# Any cargo command works (`test`, `nextest run`, `bench`); the arguments go to cargo.
#
# What differs from a plain `cargo build`:
# - LIBTORCH is .deps/libtorch-cuda, whose lib/ holds libtorch_cuda.so, so torch-sys
#   asks for it (build.rs: `use_cuda`).
# - tch calls nothing in libtorch_cuda.so directly, so the linker's --as-needed (rustc's
#   default) would drop it, and libtorch would never register its CUDA backend: the
#   binaries link it with --no-as-needed (readelf -d shows it NEEDED).
# - The rpath points at .deps/libtorch-cuda/lib (RPATH, not RUNPATH, as in
#   .cargo/config.toml, whose rustflags these flags replace).
# - Only target artifacts get these flags (CARGO_BUILD_TARGET is set, so build scripts
#   and proc macros are built for the host without them and never load libtorch_cuda):
#   hence the target triple in the output folder.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
lib="$root/.deps/libtorch-cuda/lib"
if [[ ! -f "$lib/libtorch_cuda.so" ]]; then
  printf 'cargo_cuda: error: %s has no libtorch_cuda.so: run `bash scripts/setup.sh --cuda` first\n' \
    "$lib" >&2
  exit 1
fi
triple=x86_64-unknown-linux-gnu

export LIBTORCH="$root/.deps/libtorch-cuda"
export CARGO_TARGET_DIR="$root/target/cuda"
export CARGO_BUILD_TARGET="$triple"
# target/cuda/<triple>/<profile>/<bin> and .../<profile>/{deps,examples}/<test>.
flags=(
  -C link-arg=-Wl,--disable-new-dtags
  -C 'link-arg=-Wl,-rpath,$ORIGIN/../../../../.deps/libtorch-cuda/lib'
  -C 'link-arg=-Wl,-rpath,$ORIGIN/../../../../../.deps/libtorch-cuda/lib'
  -C "link-arg=-L$lib"
  -C link-arg=-Wl,--no-as-needed
  -C link-arg=-ltorch_cuda
  -C link-arg=-Wl,--as-needed
)
# The unit separator keeps a path with spaces in one flag.
CARGO_ENCODED_RUSTFLAGS="$(IFS=$'\x1f'; printf '%s' "${flags[*]}")"
export CARGO_ENCODED_RUSTFLAGS
unset RUSTFLAGS
# Doctests are linked in a temporary folder and run from the package folder.
export RUSTDOCFLAGS="-C link-arg=-Wl,--disable-new-dtags -C link-arg=-Wl,-rpath,../.deps/libtorch-cuda/lib"
cd "$root"
exec cargo "$@"
