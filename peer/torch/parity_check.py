#!/usr/bin/env python3
"""PyTorch peer parity check (issue 15 item 4): the tch network against this one.

    python peer/torch/parity_check.py DUMP [--config models/configs/lite.yaml]
        [--weights models/weights/lite.safetensors] [--json OUT]

DUMP is what `cargo run --release -p v2xpnp-models --example parity_dump -- --out DUMP`
writes: the synthetic inputs, the tch network's intermediate maps and its detections.
The peer runs the same steps from the raw clouds (voxelization in numpy, the network in
eager torch, decoding and NMS in numpy) and compares, per output:

- chained: the peer's own result from the clouds on (errors accumulate through the stages);
- stagewise: the peer's stage fed the tch network's input of that stage.

Tolerance (float32 throughout, different op orders and fused forms on each side):
max |peer - tch| <= ATOL + RTOL * max |tch| per tensor, ATOL = RTOL = 1e-5; the
voxelizer's pillars must match exactly (coords, counts) and to 1e-6 m (features);
detections: the same number, the same order, boxes and trajectories within 1e-4 m/rad,
calibrated scores within 1e-5.

Negative controls (always run): the same stagewise comparisons with one weight moved
by a ramp of amplitude 1e-2 (a ramp, not a constant: a constant bias shift is softmax
invariant) must FAIL, so the tolerance is shown to separate "the same network" from "a
slightly different one": the temporal block's window bias table, the fusion's value
projection, the map-BEV attention's query projection, and the fusion's relation
matrices unless its query and key projections are zero in these weights (then no
relation matrix can change anything: the shipped lite weights; run the check on the
seeded initial weights too, `parity_dump --weights seeded --save-weights`). Exit status 0 when every check
passes and every control fails, 1 otherwise.
"""

import argparse
import json
import sys
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from v2xpnp_torch import REPO, load_torch  # noqa: E402

torch = load_torch()

import numpy as np  # noqa: E402

from v2xpnp_torch import config as config_mod  # noqa: E402
from v2xpnp_torch import network as net  # noqa: E402
from v2xpnp_torch import post, safetensors_np, step  # noqa: E402

ATOL = RTOL = 1e-5
DET_ATOL = 1e-4
SCORE_ATOL = 1e-5
CONTROLS = [
    ("agent.temporal.0.spatial.branches.1.relative_position_bias", "agent.sent"),
    ("ego.fusion.0.agents.v.weight", "ego.cls"),
    ("ego.map.bev.attn.q.weight", "ego.cls"),
    ("ego.fusion.0.agents.relation_att", "ego.cls"),
]


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("dump")
    ap.add_argument("--config", default=str(REPO / "models/configs/lite.yaml"))
    ap.add_argument("--weights", default=str(REPO / "models/weights/lite.safetensors"))
    ap.add_argument("--json", help="write the measured differences here")
    ap.add_argument("--skip-detections", action="store_true",
                    help="compare the maps only (untrained weights: the scores saturate to 1.0 in "
                         "float32, so which boxes survive top-k and NMS among the ties is arbitrary)")
    args = ap.parse_args()
    torch.set_grad_enabled(False)
    cfg = config_mod.load(args.config)
    W = net.Weights(safetensors_np.load(args.weights))
    D = safetensors_np.load(args.dump)
    T = lambda k: torch.from_numpy(D[k])  # noqa: E731
    t = cfg["temporal"]["history_frames"]
    clouds = [(D[f"input.cloud.{k}.xyz"], D[f"input.cloud.{k}.intensity"]) for k in range(t)]
    poses = [tuple(map(float, p)) for p in D["input.history_poses"]]
    ages = D["input.history_ages"]
    agent_poses = [tuple(map(float, p)) for p in D["input.agent_poses"]]
    types = T("ego.agent_types")
    mapb = tuple(T(f"ego.map.{k}") for k in ("pieces", "piece_mask", "centres", "nearest", "nearest_mask"))
    anchor_flat = post.anchors(cfg)

    results, ok = [], True

    def check(name, got, want, atol=ATOL, rtol=RTOL):
        nonlocal ok
        got = got.numpy() if hasattr(got, "numpy") else np.asarray(got)
        want = np.asarray(want)
        if got.shape != want.shape:
            results.append({"name": name, "pass": False, "reason": f"shape {got.shape} vs {want.shape}"})
            ok = False
            return
        diff = float(np.abs(got.astype(np.float64) - want.astype(np.float64)).max()) if got.size else 0.0
        scale = float(np.abs(want).max()) if want.size else 0.0
        bound = atol + rtol * scale
        passed = diff <= bound
        ok &= passed
        results.append({"name": name, "max_abs_diff": diff, "max_abs_ref": scale, "bound": bound, "pass": passed})

    # The older frames as the agent cached them (peer-encoded, from their clouds).
    older = torch.cat([step.encode_cloud(*clouds[k], W, cfg)[0] for k in range(t - 1)], 0)
    a = step.agent_step(clouds[t - 1], older, poses, ages, W, cfg)
    f, c, n = a["pillars"]
    check("agent.pillars.coords (exact)", c, D["agent.pillars.coords"], 0, 0)
    check("agent.pillars.num_points (exact)", n, D["agent.pillars.num_points"], 0, 0)
    check("agent.pillars.features", f, D["agent.pillars.features"], 1e-6, 0)
    check("agent.frames (pillar net + backbone) chained", a["frames"], D["agent.frames"])
    check("agent.aligned chained", a["aligned"], D["agent.aligned"])
    check("agent.fused chained", a["fused"], D["agent.fused"])
    check("agent.sent chained", a["sent"], D["agent.sent"])
    # Stagewise: the history fusion on tch's frames.
    frames = T("agent.frames")
    ones = torch.ones(1, t, dtype=torch.bool)
    al, fu, se = net.agent_fuse_compress(frames, poses, torch.from_numpy(ages).view(1, t), ones, W, cfg)
    check("agent.aligned stagewise", al, D["agent.aligned"])
    check("agent.fused stagewise", fu, D["agent.fused"])
    check("agent.sent stagewise", se, D["agent.sent"])

    # Ego step, chained from the peer's own sent map, and stagewise from tch's.
    feats = step.received(a["sent"])
    check("ego.features chained", feats, D["ego.features"])
    e = step.ego_step(feats, agent_poses, types, mapb, anchor_flat, W, cfg)
    s = step.ego_step(T("ego.features"), agent_poses, types, mapb, anchor_flat, W, cfg)
    for name, r in (("chained", e), ("stagewise", s)):
        for k in ("fused", "cls", "reg", "traj"):
            check(f"ego.{k} {name}", r[k], D[f"ego.{k}"])
        if args.skip_detections:
            continue
        boxes, scores, traj = r["det"]
        want = len(D["det.scores"])
        if len(scores) != want:
            ok = False
            results.append({"name": f"detections {name}", "pass": False,
                            "reason": f"{len(scores)} detections, tch has {want}"})
            continue
        check(f"det.boxes {name} ({want} detections)", boxes, D["det.boxes"], DET_ATOL, 0)
        check(f"det.scores {name}", scores, D["det.scores"], SCORE_ATOL, 0)
        check(f"det.trajectories {name}", traj, D["det.trajectories"], DET_ATOL, 0)

    # Negative controls: a perturbed weight must be detected.
    degenerate = max(float(W[f"ego.fusion.0.agents.{k}.weight"].abs().max()) for k in ("q", "k")) < 1e-30
    if degenerate:
        print("NOTE: ego.fusion.0.agents.{q,k}.weight are zero in these weights (max |w| < 1e-30): the "
              "multi-agent attention is uniform over the valid agents and its relation matrices "
              "cannot matter; their control is left out (the seeded weights' run covers them)")
    for key, output in CONTROLS:
        if degenerate and key.endswith("relation_att"):
            continue
        saved = W.t[key]
        W.t[key] = saved + 1e-2 * torch.linspace(-1, 1, saved.numel()).view(saved.shape)
        if output.startswith("agent."):
            got = net.agent_fuse_compress(frames, poses, torch.from_numpy(ages).view(1, t), ones, W, cfg)[2]
        else:
            got = step.ego_step(T("ego.features"), agent_poses, types, mapb, anchor_flat, W, cfg)["cls"]
        W.t[key] = saved
        want = D[output]
        diff = float(np.abs(got.numpy().astype(np.float64) - want).max())
        bound = ATOL + RTOL * float(np.abs(want).max())
        detected = diff > bound
        ok &= detected
        results.append({"name": f"control: {key} + 1e-2 -> {output} differs", "max_abs_diff": diff,
                        "max_abs_ref": float(np.abs(want).max()), "bound": bound, "pass": detected})

    width = max(len(r["name"]) for r in results)
    for r in results:
        if "max_abs_diff" in r:
            print(f"{'ok  ' if r['pass'] else 'FAIL'} {r['name']:<{width}}  max|diff| {r['max_abs_diff']:.3e}"
                  f"  (bound {r['bound']:.1e}, max|tch| {r['max_abs_ref']:.3g})")
        else:
            print(f"FAIL {r['name']:<{width}}  {r['reason']}")
    if args.json:
        Path(args.json).write_text(json.dumps({"pass": ok, "checks": results}, indent=1))
    print("parity: PASS" if ok else "parity: FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
