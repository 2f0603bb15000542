"""``torchrun`` for the peer's venv: preloads the NVIDIA libraries ``import torch`` of the
PyPI wheel needs (v2xpnp_torch.load_torch), then runs torch.distributed.run's main with
the same arguments. Where torch is installed the normal way, plain ``torchrun`` does the
same:

    python peer/torch/torchrun.py --nproc_per_node 2 peer/torch/train_ddp.py ...
"""

import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from v2xpnp_torch import load_torch  # noqa: E402

load_torch()
from torch.distributed.run import main  # noqa: E402

if __name__ == "__main__":
    main()
