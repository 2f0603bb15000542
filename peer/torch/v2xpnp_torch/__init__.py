"""V2XPnP in eager PyTorch: an independent peer of the tch network in models/src/.

Issue 15 item 4. Loads the safetensors weights the Rust nodes load (the same keys) and
runs one agent step (numpy voxelization, PillarVFE, backbone, history warp, temporal and
window attention, compression) and one ego fusion step (decompression, warp,
heterogeneous multi-agent attention, window attention, map encoder and map-BEV attention,
heads, box decoding and rotated NMS in numpy). Written from the config and
models/DESIGN.md's conventions, module by module, as the research code (OpenCOOD,
V2X-ViT) writes them, not from tch's optimised forms (folded layer norms, grouped
windows, one-query attention by broadcasting).

``import torch`` of the PyPI wheel (a CUDA build) needs the NVIDIA runtime libraries even
on the CPU: :func:`load_torch` preloads them from the folder scripts/setup.sh --peer
unpacks (``.deps/libtorch-cuda/lib``, or ``V2XPNP_TORCH_CUDA_LIBS``) when they are not
installed as wheels, the way torch's own ``_preload_cuda_deps`` does from site-packages.
"""

import ctypes
import os
from pathlib import Path

REPO = Path(__file__).resolve().parents[3]

# The sonames libtorch_cuda.so / libtorch_python.so need, in the order torch preloads them.
_CUDA_SONAMES = [
    "libcudart.so.13", "libcupti.so.13", "libnvJitLink.so.13", "libcublasLt.so.13",
    "libcublas.so.13", "libcudnn.so.9", "libnvrtc.so.13", "libcufft.so.12",
    "libcurand.so.10", "libcusparse.so.12", "libcusparseLt.so.0", "libcusolver.so.12",
    "libnccl.so.2", "libnvshmem_host.so.3", "libcufile.so.0",
]


def load_torch():
    """Imports torch, preloading the NVIDIA libraries from the setup folder if needed."""
    try:
        import torch  # noqa: F401  (wheels installed the normal way)
        return torch
    except (ImportError, OSError, ValueError):
        pass
    lib = Path(os.environ.get("V2XPNP_TORCH_CUDA_LIBS", REPO / ".deps" / "libtorch-cuda" / "lib"))
    if not lib.is_dir():
        raise ImportError(
            f"torch needs the NVIDIA runtime libraries and {lib} does not exist: "
            "run scripts/setup.sh --peer")
    for name in _CUDA_SONAMES:
        path = lib / name
        if path.exists():
            ctypes.CDLL(str(path), mode=ctypes.RTLD_GLOBAL)
    import sys
    for mod in [m for m in sys.modules if m == "torch" or m.startswith("torch.")]:
        del sys.modules[mod]
    import torch
    return torch
