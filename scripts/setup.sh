#!/usr/bin/env bash
# One-time, idempotent setup for building and testing v2xpnp-ros.
#
#   bash scripts/setup.sh        # from any directory; a second run takes about a second
#   bash scripts/setup.sh --cuda # also libtorch with CUDA (or V2XPNP_CUDA=1)
#
# 1. Debian packages needed to build, test and package (installed only when missing).
# 2. libtorch 2.11.0 for CPU at .deps/libtorch, taken from the PyPI torch wheel (SPEC
#    section 7), or a link to the user's own libtorch when LIBTORCH is set.
# 3. The test tools' Python venv at .deps/venv, from scripts/requirements-test.txt.
# 4. With --cuda only: libtorch 2.11.0 with CUDA 13.0 at .deps/libtorch-cuda, from the
#    same torch wheel (libtorch_cuda.so and its kin) and the NVIDIA runtime wheels
#    libtorch_cuda.so needs (readelf -d), pinned as torch 2.11.0's own requirements
#    pin them: 2.0 GB of NVIDIA wheels beside the 0.5 GB torch wheel, 3.6 GB
#    unpacked. Build with scripts/cargo_cuda.sh (binaries in
#    target/cuda/x86_64-unknown-linux-gnu/release). The CPU build is untouched.
# 5. With --peer only (implies --cuda): the PyTorch peer's venv at .deps/peer-venv
#    (peer/torch/README.md): the same torch wheel installed with --no-deps (1.2 GB
#    unpacked; `import torch` of this CUDA build loads the NVIDIA libraries of step 4,
#    which peer/torch preloads from .deps/libtorch-cuda/lib) and the few pure-Python
#    packages of scripts/requirements-peer.txt, pinned.
#
# Downloads, the unpacked libtorch and the venv live in the user cache
# ${XDG_CACHE_HOME:-$HOME/.cache}/v2xpnp and .deps only links there, so a fresh clone
# on the same machine is set up in about a second, without network.
# .cargo/config.toml points LIBTORCH and V2XPNP_PYTHON at .deps and puts
# .deps/libtorch/lib in the binaries' rpath: nothing has to be exported afterwards.
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
DEPS="$ROOT/.deps"
CACHE="${XDG_CACHE_HOME:-$HOME/.cache}/v2xpnp"
REQUIREMENTS="$ROOT/scripts/requirements-test.txt"

CUDA="${V2XPNP_CUDA:-0}"
PEER="${V2XPNP_PEER:-0}"
for arg in "$@"; do
  case "$arg" in
    --cuda) CUDA=1 ;;
    --peer) PEER=1 ;;
    -h | --help) sed -n '2,/^set -euo/p' "${BASH_SOURCE[0]}" | sed '$d; s/^# \{0,1\}//'; exit 0 ;;
    *) printf 'setup: error: unknown argument %s (--cuda, --peer, --help)\n' "$arg" >&2; exit 2 ;;
  esac
done
if [[ "$PEER" == 1 ]]; then CUDA=1; fi # import torch needs the NVIDIA libraries

TORCH_VERSION=2.11.0
CUDART_VERSION=13.0.96 # libtorch_cpu.so of this CUDA 13 build needs libcudart.so.13 ...
CUPTI_VERSION=13.0.85  # ... and libcupti.so.13, even on CPU.
# Bump the suffix when the set of unpacked files changes.
UNPACKED="$CACHE/libtorch-$TORCH_VERSION-cudart$CUDART_VERSION-cupti$CUPTI_VERSION-v1"
# What .deps/libtorch/lib holds: the CPU libraries and what libtorch_cpu.so needs
# beyond the system's (readelf -d). Not libtorch_cuda.so, so tch links CPU-only.
TORCH_LIBS=(libtorch_cpu.so libc10.so libtorch.so libgomp.so.1)
CUDA_LIBS=(libcudart.so.13 libcupti.so.13)

log() { printf 'setup: %s\n' "$*"; }
die() { printf 'setup: error: %s\n' "$*" >&2; exit 1; }

# Replaces PATH by a symlink to TARGET unless it already is one.
link() {
  local target="$1" path="$2"
  if [[ "$(readlink -- "$path" 2>/dev/null || true)" != "$target" ]]; then
    rm -rf -- "$path"
    ln -s -- "$target" "$path"
  fi
}

# --- 1. Debian packages -----------------------------------------------------------
debian_packages() {
  # iproute2 and util-linux (unshare): private network namespaces for DDS tests.
  # g++: torch-sys compiles its C++ wrapper. ca-certificates: pip over HTTPS.
  # binutils (strip, readelf) and patchelf: scripts/package.sh sets the release
  # binaries' rpath; tar (with gzip) packs the release.
  local wanted=(iproute2 util-linux g++ ca-certificates binutils patchelf tar gzip)
  if ! command -v python3 >/dev/null 2>&1 \
    || ! python3 -c 'import ensurepip, venv' >/dev/null 2>&1 \
    || ! python3 -m pip --version >/dev/null 2>&1; then
    wanted+=(python3 python3-venv python3-pip)
  fi
  if ! command -v dpkg >/dev/null 2>&1; then
    log "no dpkg: not a Debian system, make sure these are installed: ${wanted[*]}"
    return
  fi
  local missing=() pkg
  for pkg in "${wanted[@]}"; do
    dpkg -s "$pkg" 2>/dev/null | grep -q '^Status: install ok installed' || missing+=("$pkg")
  done
  if ((${#missing[@]} == 0)); then
    log "Debian packages: all present"
    return
  fi
  local sudo=()
  if ((EUID != 0)); then
    command -v sudo >/dev/null 2>&1 || die "missing Debian packages ${missing[*]}: run as root or install them"
    sudo=(sudo)
  fi
  log "Debian packages: installing ${missing[*]}"
  "${sudo[@]}" apt-get update -qq
  DEBIAN_FRONTEND=noninteractive "${sudo[@]}" apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
}

# --- 2. libtorch ------------------------------------------------------------------
# Prints the path of the cached wheel matching a glob, or nothing.
cached_wheel() {
  compgen -G "$CACHE/wheels/$1" | head -n 1 || true
}

download_wheels() {
  local torch cudart cupti
  torch="$(cached_wheel "torch-$TORCH_VERSION-cp311-cp311-manylinux_2_28_x86_64.whl")"
  cudart="$(cached_wheel "nvidia_cuda_runtime-$CUDART_VERSION*-py3-none-*x86_64*.whl")"
  cupti="$(cached_wheel "nvidia_cuda_cupti-$CUPTI_VERSION*-py3-none-*x86_64*.whl")"
  if [[ -z "$torch" || -z "$cudart" || -z "$cupti" ]]; then
    log "libtorch: downloading the torch $TORCH_VERSION wheel from PyPI (about 530 MB)"
    mkdir -p "$CACHE/wheels"
    # The wheels are chosen for their C++ libraries, not for this Python: pin the tags.
    # pip takes only the platforms named, so name every glibc up to torch's 2.28 (the
    # NVIDIA wheels are manylinux2014 = 2.17 and 2.25).
    local platforms=(--platform manylinux2014_x86_64) v
    for v in $(seq 17 28); do platforms+=(--platform "manylinux_2_${v}_x86_64"); done
    python3 -m pip download --quiet --no-deps --only-binary=:all: \
      --implementation cp --python-version 3.11 --abi cp311 "${platforms[@]}" \
      --dest "$CACHE/wheels" \
      "torch==$TORCH_VERSION" "nvidia-cuda-runtime==$CUDART_VERSION.*" \
      "nvidia-cuda-cupti==$CUPTI_VERSION.*"
    torch="$(cached_wheel "torch-$TORCH_VERSION-cp311-cp311-manylinux_2_28_x86_64.whl")"
    cudart="$(cached_wheel "nvidia_cuda_runtime-$CUDART_VERSION*-py3-none-*x86_64*.whl")"
    cupti="$(cached_wheel "nvidia_cuda_cupti-$CUPTI_VERSION*-py3-none-*x86_64*.whl")"
    [[ -n "$torch" && -n "$cudart" && -n "$cupti" ]] || die "pip download left no wheels in $CACHE/wheels"
  fi
  WHEELS=("$torch" "$cudart" "$cupti")
}

# Extracts from the wheels (argv 4..) into argv 1 the headers, the CMake files, the
# version and the libraries named in argv 2 and 3.
UNPACK_PY='
import sys, zipfile
dest, torch_libs, cuda_libs, wheels = sys.argv[1], sys.argv[2].split(), sys.argv[3].split(), sys.argv[4:]
exact = ({"torch/version.py"} | {f"torch/lib/{n}" for n in torch_libs}
         | {f"nvidia/cu13/lib/{n}" for n in cuda_libs})
for wheel in wheels:
    with zipfile.ZipFile(wheel) as z:
        names = [n for n in z.namelist()
                 if n in exact or n.startswith(("torch/include/", "torch/share/"))]
        z.extractall(dest, names)  # checks each member CRC
'

# Unpacks only what building and running against libtorch needs (about 500 MB of the
# wheels' 1.1 GB; 2.5 s instead of 10 s for a full unzip) into a temporary folder,
# marks it complete, then renames it: a half-unpacked folder is never used.
unpack_libtorch() {
  [[ -f "$UNPACKED/.complete" ]] && return
  download_wheels
  log "libtorch: unpacking into $UNPACKED"
  rm -rf -- "$UNPACKED" "$UNPACKED".tmp.*
  local tmp="$UNPACKED.tmp.$$"
  mkdir -p "$tmp"
  python3 -c "$UNPACK_PY" "$tmp" "${TORCH_LIBS[*]}" "${CUDA_LIBS[*]}" "${WHEELS[@]}" \
    || die "unpacking failed; if a wheel is damaged, delete it from $CACHE/wheels and rerun"
  local name
  for name in "${TORCH_LIBS[@]}"; do
    [[ -f "$tmp/torch/lib/$name" ]] || die "torch wheel has no torch/lib/$name"
  done
  for name in "${CUDA_LIBS[@]}"; do
    [[ -f "$tmp/nvidia/cu13/lib/$name" ]] || die "NVIDIA wheels have no nvidia/cu13/lib/$name"
  done
  printf '%s\n' "${WHEELS[@]##*/}" >"$tmp/.complete"
  mv -T -- "$tmp" "$UNPACKED"
}

libtorch_from_wheel() {
  unpack_libtorch

  if [[ -L "$DEPS/libtorch" ]]; then rm -f -- "$DEPS/libtorch"; fi # was a user's LIBTORCH
  mkdir -p "$DEPS/libtorch/lib"
  link "$UNPACKED/torch/include" "$DEPS/libtorch/include"
  link "$UNPACKED/torch/share" "$DEPS/libtorch/share"
  local name version
  for name in "${TORCH_LIBS[@]}"; do
    link "$UNPACKED/torch/lib/$name" "$DEPS/libtorch/lib/$name"
  done
  link libgomp.so.1 "$DEPS/libtorch/lib/libgomp.so" # torch-sys passes -lgomp
  for name in "${CUDA_LIBS[@]}"; do
    link "$UNPACKED/nvidia/cu13/lib/$name" "$DEPS/libtorch/lib/$name"
  done
  # Anything else (libtorch_cuda.so from an older layout) would change how tch links.
  for name in "$DEPS"/libtorch/lib/*; do
    case " ${TORCH_LIBS[*]} ${CUDA_LIBS[*]} libgomp.so " in
      *" ${name##*/} "*) ;;
      *) rm -rf -- "$name" ;;
    esac
  done
  # torch-sys checks the version in build-version (as in the libtorch zip) against the
  # one tch was made for, so a mismatch fails the build instead of crashing at run time.
  version="$(sed -n "s/^__version__ = '\(.*\)'$/\1/p" "$UNPACKED/torch/version.py")"
  [[ "$(cat "$DEPS/libtorch/build-version" 2>/dev/null || true)" == "$version" ]] \
    || printf '%s\n' "$version" >"$DEPS/libtorch/build-version"
  log "libtorch: $version (CPU) at .deps/libtorch"
}

libtorch_from_user() {
  local dir
  dir="$(cd -- "$LIBTORCH" 2>/dev/null && pwd -P)" || die "LIBTORCH=$LIBTORCH is not a directory"
  [[ -f "$dir/lib/libtorch_cpu.so" ]] || die "LIBTORCH=$LIBTORCH has no lib/libtorch_cpu.so"
  if [[ -d "$DEPS/libtorch" && ! -L "$DEPS/libtorch" ]]; then rm -rf -- "$DEPS/libtorch"; fi
  link "$dir" "$DEPS/libtorch"
  log "libtorch: .deps/libtorch -> $dir (from LIBTORCH)"
}

libtorch() {
  local user="${LIBTORCH:-}"
  # LIBTORCH exported from cargo's [env] names .deps/libtorch itself: not the user's.
  if [[ -n "$user" && "$(realpath -ms -- "$user")" == "$(realpath -ms -- "$DEPS/libtorch")" ]]; then
    user=""
  fi
  if [[ -n "$user" ]]; then libtorch_from_user; else libtorch_from_wheel; fi
  # Every library must resolve from .deps/libtorch/lib alone, as the rpath will do.
  local unresolved
  unresolved="$(env -u LD_LIBRARY_PATH ldd "$DEPS/libtorch/lib/libtorch_cpu.so" | grep 'not found' || true)"
  [[ -z "$unresolved" ]] || die "libtorch_cpu.so has unresolved libraries:"$'\n'"$unresolved"
}

# --- 3. Python venv for the tests -------------------------------------------------
# The venv lives in the cache, one per requirements file (its hash in the name and in
# .complete), and .deps/venv links to it: a fresh clone reuses it at once. Tests must
# not install into it.
venv() {
  local hash dir
  hash="$(sha256sum "$REQUIREMENTS" | cut -d' ' -f1)"
  dir="$CACHE/venv-${hash:0:16}"
  if [[ "$(cat "$dir/.complete" 2>/dev/null || true)" != "$hash" ]] \
    || ! "$dir/bin/python" -c '' >/dev/null 2>&1; then
    log "venv: creating $dir from scripts/requirements-test.txt"
    rm -rf -- "$dir"
    python3 -m venv "$dir"
    # From a wheelhouse in the cache, filled from PyPI only when a pinned wheel is
    # missing (pip's own HTTP cache stored nothing on these machines).
    local pip=("$dir/bin/python" -m pip --disable-pip-version-check)
    local wheelhouse="$CACHE/venv-wheels"
    if ! "${pip[@]}" install --quiet --no-index --find-links "$wheelhouse" \
      -r "$REQUIREMENTS" 2>/dev/null; then
      log "venv: downloading the pinned packages from PyPI"
      "${pip[@]}" download --quiet --dest "$wheelhouse" -r "$REQUIREMENTS"
      "${pip[@]}" install --quiet --no-index --find-links "$wheelhouse" -r "$REQUIREMENTS"
    fi
    printf '%s\n' "$hash" >"$dir/.complete"
  fi
  link "$dir" "$DEPS/venv"
  log "venv: .deps/venv, Python $("$DEPS/venv/bin/python" -c 'import sys; print(sys.version.split()[0])'), $(grep -c '==' "$REQUIREMENTS") pinned packages"
}

# --- 4. libtorch with CUDA (--cuda) ---------------------------------------------
# The NVIDIA wheels libtorch_cuda.so and its kin load (readelf -d: cublas, cublasLt,
# cufft, cufile, curand, cusparse, cusparseLt, cudnn, nccl, nvshmem_host; cusparse
# needs nvJitLink; libtorch_cuda_linalg.so cusolver and libcaffe2_nvrtc.so nvrtc,
# both loaded on first use), at the versions torch 2.11.0's own requirements pin
# (cuda-toolkit 13.0.2, nvidia-cudnn-cu13 9.19.0.56, ...). cudart and cupti are the
# CPU set's.
CUDA_WHEELS=(
  "nvidia-cublas==13.1.0.3.*" "nvidia-cufft==12.0.0.61.*" "nvidia-cufile==1.15.1.6.*"
  "nvidia-curand==10.4.0.35.*" "nvidia-cusolver==12.0.4.66.*" "nvidia-cusparse==12.6.3.3.*"
  "nvidia-nvjitlink==13.0.88.*" "nvidia-cuda-nvrtc==13.0.88.*"
  "nvidia-cudnn-cu13==9.19.0.56" "nvidia-cusparselt-cu13==0.8.0"
  "nvidia-nccl-cu13==2.28.9" "nvidia-nvshmem-cu13==3.4.5"
)
# The torch wheel's libraries of the CUDA build (libtorch_global_deps.so and
# libtorch_python.so are Python's, libshm.so the DataLoader's).
TORCH_CUDA_LIBS=(libtorch_cuda.so libc10_cuda.so libtorch_nvshmem.so
  libtorch_cuda_linalg.so libcaffe2_nvrtc.so)
UNPACKED_CUDA="$CACHE/libtorch-cuda-$TORCH_VERSION-cu130-v1"

# Prints the cached wheel of a requirement `name==version[.*]`, or nothing.
cached_requirement() {
  local name="${1%%==*}" version="${1#*==}"
  cached_wheel "${name//-/_}-${version%.\*}*-py3-none-*x86_64*.whl"
}

download_cuda_wheels() {
  local req missing=() found
  CUDA_WHEEL_FILES=()
  for req in "${CUDA_WHEELS[@]}"; do
    found="$(cached_requirement "$req")"
    if [[ -z "$found" ]]; then missing+=("$req"); else CUDA_WHEEL_FILES+=("$found"); fi
  done
  ((${#missing[@]} == 0)) && return
  log "libtorch-cuda: downloading ${#missing[@]} NVIDIA wheels from PyPI (2.0 GB in all)"
  local platforms=(--platform manylinux2014_x86_64) v
  for v in $(seq 12 28); do platforms+=(--platform "manylinux_2_${v}_x86_64"); done
  python3 -m pip download --quiet --no-deps --only-binary=:all: \
    --implementation cp --python-version 3.11 --abi cp311 "${platforms[@]}" \
    --dest "$CACHE/wheels" "${missing[@]}"
  for req in "${missing[@]}"; do
    found="$(cached_requirement "$req")"
    [[ -n "$found" ]] || die "pip download left no wheel for $req in $CACHE/wheels"
    CUDA_WHEEL_FILES+=("$found")
  done
}

# Extracts into argv 1, flat as in the libtorch zip: lib/ with the CPU and CUDA
# libraries of the torch wheel (argv 2) and every shared library of the NVIDIA wheels
# (argv 3..; cudnn loads its engines by name from its own folder), include/, share/
# and version.py. One folder: the binaries' rpath reaches all of them, whatever
# $ORIGIN the libraries' own rpaths expand to.
UNPACK_CUDA_PY='
import os, re, shutil, sys, zipfile
dest, torch_libs, wheels = sys.argv[1], sys.argv[2].split(), sys.argv[3:]
so = re.compile(r"^nvidia/[^/]+/lib/[^/]+\.so(\.[0-9.]+)?$")
for wheel in wheels:
    with zipfile.ZipFile(wheel) as z:
        for info in z.infolist():
            n = info.filename
            if n.startswith(("torch/include/", "torch/share/")) or n == "torch/version.py":
                target = os.path.join(dest, n[len("torch/"):])
            elif n in {f"torch/lib/{l}" for l in torch_libs}:
                target = os.path.join(dest, "lib", os.path.basename(n))
            elif so.match(n):
                target = os.path.join(dest, "lib", os.path.basename(n))
            else:
                continue
            if n.endswith("/"):
                continue
            os.makedirs(os.path.dirname(target), exist_ok=True)
            with z.open(info) as src, open(target, "wb") as out:  # checks the CRC
                shutil.copyfileobj(src, out, 1 << 20)
'

libtorch_cuda() {
  local dest="$DEPS/libtorch-cuda"
  if [[ ! -f "$UNPACKED_CUDA/.complete" ]]; then
    download_wheels
    download_cuda_wheels
    log "libtorch-cuda: unpacking into $UNPACKED_CUDA (3.6 GB)"
    local need=$((4500 * 1024)) avail # KiB: the unpacked size and some room
    avail="$(df -Pk "$CACHE" | awk 'NR == 2 {print $4}')"
    ((avail > need)) || die "libtorch-cuda needs about 4.5 GB free in $CACHE, $((avail / 1024)) MB left"
    rm -rf -- "$UNPACKED_CUDA" "$UNPACKED_CUDA".tmp.*
    local tmp="$UNPACKED_CUDA.tmp.$$"
    mkdir -p "$tmp"
    python3 -c "$UNPACK_CUDA_PY" "$tmp" "${TORCH_LIBS[*]} ${TORCH_CUDA_LIBS[*]}" \
      "${WHEELS[@]}" "${CUDA_WHEEL_FILES[@]}" \
      || die "unpacking failed; if a wheel is damaged, delete it from $CACHE/wheels and rerun"
    local name
    for name in "${TORCH_LIBS[@]}" "${TORCH_CUDA_LIBS[@]}" "${CUDA_LIBS[@]}"; do
      [[ -f "$tmp/lib/$name" ]] || die "the wheels have no $name"
    done
    ln -s libgomp.so.1 "$tmp/lib/libgomp.so" # torch-sys passes -lgomp
    sed -n "s/^__version__ = '\(.*\)'$/\1/p" "$tmp/version.py" >"$tmp/build-version"
    printf '%s\n' "${WHEELS[@]##*/}" "${CUDA_WHEEL_FILES[@]##*/}" >"$tmp/.complete"
    mv -T -- "$tmp" "$UNPACKED_CUDA"
  fi
  link "$UNPACKED_CUDA" "$dest"
  # Every library libtorch_cuda.so needs must resolve from the folder alone, as the
  # rpath of a CUDA build will (libcuda.so.1 is the driver's, loaded when a GPU is
  # used, and may be missing here).
  local unresolved
  unresolved="$(env -u LD_LIBRARY_PATH ldd "$dest/lib/libtorch_cuda.so" \
    | grep 'not found' || true)"
  [[ -z "$unresolved" ]] || die "libtorch_cuda.so has unresolved libraries:"$'\n'"$unresolved"
  log "libtorch-cuda: $(cat "$dest/build-version") (CUDA) at .deps/libtorch-cuda, $(du -sh -L "$dest/lib" | cut -f1) of libraries; build with scripts/cargo_cuda.sh"
}

# --- 5. The PyTorch peer's venv (--peer) -----------------------------------------
# Like the test venv: one per (requirements file, torch wheel) in the cache, linked
# from .deps/peer-venv. The pinned packages first, then torch without its dependencies
# (so pip has nothing to resolve against them).
peer_venv() {
  local reqs="$ROOT/scripts/requirements-peer.txt" hash dir torch
  download_wheels
  torch="${WHEELS[0]}"
  hash="$({ sha256sum "$reqs" | cut -d' ' -f1; basename "$torch"; } | sha256sum | cut -d' ' -f1)"
  dir="$CACHE/peer-venv-${hash:0:16}"
  if [[ "$(cat "$dir/.complete" 2>/dev/null || true)" != "$hash" ]] \
    || ! "$dir/bin/python" -c '' >/dev/null 2>&1; then
    log "peer-venv: creating $dir (torch $TORCH_VERSION --no-deps, scripts/requirements-peer.txt)"
    rm -rf -- "$dir"
    python3 -m venv "$dir"
    local pip=("$dir/bin/python" -m pip --disable-pip-version-check)
    local wheelhouse="$CACHE/venv-wheels"
    if ! "${pip[@]}" install --quiet --no-index --find-links "$wheelhouse" -r "$reqs" 2>/dev/null; then
      log "peer-venv: downloading the pinned packages from PyPI"
      "${pip[@]}" download --quiet --dest "$wheelhouse" -r "$reqs"
      "${pip[@]}" install --quiet --no-index --find-links "$wheelhouse" -r "$reqs"
    fi
    "${pip[@]}" install --quiet --no-deps --no-compile "$torch"
    # The import the peer does, with the libraries of step 4.
    (cd "$ROOT/peer/torch" && "$dir/bin/python" -c \
      'from v2xpnp_torch import load_torch; import sys; sys.stdout.write(load_torch().__version__)' \
      >"$dir/.torch-version") || die "peer-venv: importing torch failed (see above)"
    printf '%s\n' "$hash" >"$dir/.complete"
  fi
  link "$dir" "$DEPS/peer-venv"
  log "peer-venv: .deps/peer-venv, torch $(cat "$dir/.torch-version") on CPU"
}

[[ "$(uname -sm)" == "Linux x86_64" ]] || die "only Linux x86_64 is supported (the torch wheel is manylinux x86_64)"
debian_packages
mkdir -p "$CACHE" "$DEPS"
# One setup at a time per cache (parallel CI jobs on one machine); released on exit.
if command -v flock >/dev/null 2>&1; then
  exec 9>"$CACHE/.lock"
  flock 9
fi
libtorch
venv
if [[ "$CUDA" == 1 ]]; then libtorch_cuda; fi
if [[ "$PEER" == 1 ]]; then peer_venv; fi
log "done"
