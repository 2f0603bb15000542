#!/usr/bin/env python3
"""The PyTorch peer's per-step time on parity_dump's inputs (issue 15 item 4).

    python peer/torch/bench.py DUMP [--threads 2] [--iterations 10] [--weights W]

Times what parity_dump --bench times on the tch side, stage by stage, after 2 warm-up
steps, and prints one JSON line of medians (ms):

- agent_step: numpy voxelization of the newest sweep, PillarVFE + backbone, warp of the
  T history frames (the older frames' features cached, as the agent node caches them),
  temporal + window attention, compression;
- fusion_heads: decompression, warp, multi-agent + window attention, map encoder and
  map-BEV attention, heads, of 4 agents;
- decode_nms: sigmoid, top-k, box decoding, rotated NMS (numpy), calibration.

The map input (polylines to pieces and each cell's nearest pieces) is taken from the dump
as the tch side built it; parity_dump reports its time apart (map_input_ms).
"""

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from v2xpnp_torch import REPO, load_torch  # noqa: E402

torch = load_torch()

from v2xpnp_torch import config as config_mod  # noqa: E402
from v2xpnp_torch import network as net  # noqa: E402
from v2xpnp_torch import post, safetensors_np, step  # noqa: E402


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dump")
    ap.add_argument("--config", default=str(REPO / "models/configs/lite.yaml"))
    ap.add_argument("--weights", default=str(REPO / "models/weights/lite.safetensors"))
    ap.add_argument("--threads", type=int, default=None)
    ap.add_argument("--iterations", type=int, default=10)
    args = ap.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.set_grad_enabled(False)
    cfg = config_mod.load(args.config)
    W = net.Weights(safetensors_np.load(args.weights))
    D = safetensors_np.load(args.dump)
    t = cfg["temporal"]["history_frames"]
    clouds = [(D[f"input.cloud.{k}.xyz"], D[f"input.cloud.{k}.intensity"]) for k in range(t)]
    poses = [tuple(map(float, p)) for p in D["input.history_poses"]]
    ages = D["input.history_ages"]
    agent_poses = [tuple(map(float, p)) for p in D["input.agent_poses"]]
    types = torch.from_numpy(D["ego.agent_types"])
    mapb = tuple(torch.from_numpy(D[f"ego.map.{k}"])
                 for k in ("pieces", "piece_mask", "centres", "nearest", "nearest_mask"))
    anchor_flat = post.anchors(cfg)
    older = torch.cat([step.encode_cloud(*clouds[k], W, cfg)[0] for k in range(t - 1)], 0)
    times = []
    for it in range(2 + args.iterations):
        t0 = time.perf_counter()
        a = step.agent_step(clouds[t - 1], older, poses, ages, W, cfg)
        t1 = time.perf_counter()
        n = len(agent_poses)
        mask = torch.ones(1, n, dtype=torch.bool)
        fused = net.ego_fuse(step.received(a["sent"]), agent_poses, types, mask, mapb, W, cfg)
        cls, reg, traj = net.heads(fused, W, cfg)
        t2 = time.perf_counter()
        boxes, scores, _ = post.decode(cls.numpy(), reg.numpy(), traj.numpy(), anchor_flat, cfg)
        t3 = time.perf_counter()
        if it >= 2:
            times.append(((t1 - t0) * 1e3, (t2 - t1) * 1e3, (t3 - t2) * 1e3, (t3 - t0) * 1e3))
    med = [statistics.median(v[k] for v in times) for k in range(4)]
    print(json.dumps({
        "impl": "python-torch", "torch": torch.__version__, "threads": torch.get_num_threads(),
        "newest_sweep_points": int(len(clouds[-1][0])),
        "iterations": args.iterations, "detections": int(len(scores)),
        "agent_step_ms": round(med[0], 2), "fusion_heads_ms": round(med[1], 2),
        "decode_nms_ms": round(med[2], 2), "step_ms": round(med[3], 2),
    }))


if __name__ == "__main__":
    main()
