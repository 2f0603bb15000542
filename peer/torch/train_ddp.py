"""Data-parallel stage-3 training of the V2XPnP network (issue 15 item 5).

Run under torchrun, one scene per process and step, gradients all-reduced
(DistributedDataParallel; gloo on the CPU, NCCL with --device cuda):

    torchrun --nproc_per_node 2 peer/torch/train_ddp.py BATCH.safetensors \\
        --weights INIT.safetensors --out-dir DIR [--iters 3] [--config models/configs/lite.yaml]

BATCH is what ``pipeline/examples/train_dump.rs`` writes from a bag (the scenes' network
inputs and anchor targets, the Rust trainer's loss terms at INIT and its first steps on
the batch); INIT the weights it wrote (--weights-out). Step ``i`` of rank ``r`` trains
scene ``(i * world + r) mod S``; with ``S == world`` every step's averaged gradient is the
gradient of the mean of the scenes' losses, what train_dump's steps descend, so the two
loss curves are compared step by step.

The decompressor's running statistics (the only buffers training moves) are averaged
over the ranks after every step, so every rank ends with the same tensors. Every rank
writes DIR/rank{r}.safetensors; rank 0 also DIR/trained.safetensors (the nodes' keys:
the tch VarStore paths, every tensor of INIT), DIR/detections.safetensors (scene 0's
detections with the trained weights, eval mode) and DIR/report.json, and prints one line
per check. Exit status 1 when a check fails.
"""

import argparse
import json
import os
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))

from v2xpnp_torch import load_torch  # noqa: E402

torch = load_torch()
import numpy as np  # noqa: E402
import torch.distributed as dist  # noqa: E402
from torch.nn.parallel import DistributedDataParallel  # noqa: E402

from v2xpnp_torch import config as config_mod  # noqa: E402
from v2xpnp_torch import safetensors_np  # noqa: E402
from v2xpnp_torch import train  # noqa: E402

REPO = Path(__file__).resolve().parents[2]

# Tolerances (README "Training"): the loss terms at the dumped weights, per term, and
# the mean loss before each step and after the last, |peer - tch| <= ATOL + RTOL |tch|;
# the schedule's learning rates and prediction scales to 1e-12; the trained weights,
# every tensor but the attention key biases, to WEIGHT_ATOL. A key bias adds the same
# q.b to every score of a query, so its gradient is zero but for float32 noise, which
# Adam's normalised step turns into steps of up to the learning rate either way: those
# (and the running statistics, which the ranks average) are reported, not compared.
ATOL, RTOL = 1e-6, 2e-5
WEIGHT_ATOL = 1e-3


def num(dump, key):
    return float(np.asarray(dump[key]).reshape(-1)[0])


def close(got, want, atol, rtol):
    return abs(got - want) <= atol + rtol * abs(want)


def main():
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("batch")
    ap.add_argument("--weights", required=True, help="the initial weights (train_dump --weights-out)")
    ap.add_argument("--out-dir", required=True)
    ap.add_argument("--config", default=str(REPO / "models/configs/lite.yaml"))
    ap.add_argument("--iters", type=int, help="steps (default: the dump's)")
    ap.add_argument("--stage-iters", type=int, help="schedule length (default: the dump's)")
    ap.add_argument("--lr", type=float, help="the stage's learning rate (default: the dump's)")
    ap.add_argument("--device", default="cpu", choices=["cpu", "cuda"])
    ap.add_argument("--threads", type=int, default=1, help="torch intra-op threads per process")
    ap.add_argument("--rust-trained", help="the Rust trainer's weights after the same steps "
                    "(train_dump --trained-out): report the largest difference")
    args = ap.parse_args()

    backend = "nccl" if args.device == "cuda" else "gloo"
    dist.init_process_group(backend)
    rank, world = dist.get_rank(), dist.get_world_size()
    if args.device == "cuda":
        local = int(os.environ.get("LOCAL_RANK", rank))
        torch.cuda.set_device(local)
        device = torch.device("cuda", local)
    else:
        device = torch.device("cpu")
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    out_dir = Path(args.out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)

    cfg = config_mod.load(args.config)
    arrays = safetensors_np.load(args.weights)
    dump = safetensors_np.load(args.batch)
    scenes = [train.to_device(s, device) for s in train.scenes_of(dump)]
    n_scenes = len(scenes)
    lr0 = args.lr if args.lr is not None else num(dump, "config.fuse_lr")
    iters = args.iters if args.iters is not None else int(num(dump, "config.iters"))
    stage_iters = args.stage_iters if args.stage_iters is not None else int(num(dump, "config.stage_iters"))
    stage_iters = max(stage_iters, iters)
    scale, ramp = num(dump, "config.pred_scale"), num(dump, "config.pred_ramp")
    clip = num(dump, "config.clip_norm")
    wd = num(dump, "config.weight_decay")
    same_run = (lr0, stage_iters) == (num(dump, "config.fuse_lr"), int(num(dump, "config.stage_iters")))
    checks = []

    def check(name, ok, **numbers):
        checks.append({"name": name, "pass": bool(ok), **numbers})

    # (a) The loss terms at the dumped weights, each rank its scenes, against tch's.
    ps0 = train.pred_ramp(scale, ramp, 0, stage_iters)
    mine = list(range(rank, n_scenes, world))
    used_sets, init_terms = [], {}
    for s in mine:
        used, terms = train.reached({k: v.copy() for k, v in arrays.items()}, cfg, scenes[s], ps0, device)
        used_sets.append(sorted(used))
        init_terms[s] = terms
    gathered = [None] * world
    dist.all_gather_object(gathered, (used_sets, init_terms))
    all_sets = [set(u) for g in gathered for u in g[0]]
    trainable = set.intersection(*all_sets)
    if set.union(*all_sets) != trainable:
        raise SystemExit(f"rank {rank}: the scenes reach different tensors: "
                         f"{sorted(set.union(*all_sets) - trainable)}")
    terms_all = {s: t for g in gathered for s, t in g[1].items()}
    if rank == 0:
        for s in range(n_scenes):
            for k in ("cls", "reg", "pred", "total"):
                want = num(dump, f"scene.{s}.loss.{k}")
                got = terms_all[s][k]
                check(f"scene {s} loss.{k} at the initial weights", close(got, want, ATOL, RTOL),
                      peer=got, tch=want, abs_diff=abs(got - want), bound=ATOL + RTOL * abs(want))

        # Control: the same network with the decompressor's batch norm in eval mode (the
        # running statistics instead of the batch's) must miss tch's training-mode loss.
        eval_total = train.terms_at(arrays, cfg, scenes[0], ps0, False, device)["total"]
        want = num(dump, "scene.0.loss.total")
        check("control: eval-mode batch norm misses scene 0's loss.total",
              not close(eval_total, want, ATOL, RTOL), peer=eval_total, tch=want,
              abs_diff=abs(eval_total - want), bound=ATOL + RTOL * abs(want))

    # (b) DDP training.
    stage = train.FusionStage(arrays, cfg, trainable).to(device)
    ddp = DistributedDataParallel(stage, broadcast_buffers=False)
    opt = torch.optim.AdamW(stage.params, lr=lr0, betas=(0.9, 0.999), eps=1e-8, weight_decay=wd)
    losses, lrs, scales = [], [], []
    for it in range(iters):
        lr = train.cosine_lr(lr0, it, stage_iters)
        ps = train.pred_ramp(scale, ramp, it, stage_iters)
        for g in opt.param_groups:
            g["lr"] = lr
        scene = scenes[(it * world + rank) % n_scenes]
        opt.zero_grad(set_to_none=True)
        cls, reg, traj = ddp(scene)
        terms = train.loss_terms(cls, reg, traj, scene["targets"], cfg["loss"], ps)
        terms["total"].backward()  # DDP: gradients averaged over the ranks
        torch.nn.utils.clip_grad_norm_(stage.params, clip)
        opt.step()
        with torch.no_grad():
            for b in stage.running_buffers():
                dist.all_reduce(b)
                b /= world
        mean = terms["total"].detach().clone()
        dist.all_reduce(mean)
        losses.append(float(mean) / world)
        lrs.append(lr)
        scales.append(ps)
        if rank == 0:
            print(f"train_ddp: step {it}: lr {lr:.3e} pred scale {ps:.3f} mean loss {losses[-1]:.6f}",
                  flush=True)
    trained = stage.tensors()
    # The loss after the last step (training mode, as train_dump's; the exported running
    # statistics are those before this pass).
    ps_end = train.pred_ramp(scale, ramp, max(iters - 1, 0), stage_iters)
    with torch.no_grad():
        s = scenes[rank % n_scenes]
        cls, reg, traj = stage(s)
        t = train.loss_terms(cls, reg, traj, s["targets"], cfg["loss"], ps_end)
        lw = cfg["loss"]
        # The same terms at step 0's prediction scale, for "the loss went down".
        at_ps0 = lw["cls_weight"] * t["cls"] + lw["reg_weight"] * t["reg"] + lw["pred_weight"] * ps0 * t["pred"]
        after = torch.stack([t["total"], at_ps0])
    dist.all_reduce(after)
    after, after_ps0 = (float(v) / world for v in after)

    safetensors_np.save(trained, out_dir / f"rank{rank}.safetensors")
    dist.barrier()
    if rank == 0:
        safetensors_np.save(trained, out_dir / "trained.safetensors")
        check("the schedule's learning rates equal train.rs's",
              not same_run or np.allclose(lrs, dump["train.lr"][:iters], rtol=0, atol=1e-12),
              peer=lrs, tch=dump["train.lr"].tolist())
        check("the schedule's prediction scales equal train.rs's",
              not same_run or np.allclose(scales, dump["train.pred_scale"][:iters], rtol=0, atol=1e-12),
              peer=scales, tch=dump["train.pred_scale"].tolist())
        comparable = same_run and world == n_scenes and iters <= len(dump["train.loss"])
        if comparable:
            for it in range(iters):
                want = float(dump["train.loss"][it])
                check(f"mean loss before step {it}", close(losses[it], want, ATOL, RTOL),
                      peer=losses[it], tch=want, abs_diff=abs(losses[it] - want),
                      bound=ATOL + RTOL * abs(want))
            if iters == int(num(dump, "config.iters")):
                want = num(dump, "train.loss_after")
                check("mean loss after the last step", close(after, want, ATOL, RTOL),
                      peer=after, tch=want, abs_diff=abs(after - want), bound=ATOL + RTOL * abs(want))
        check("the loss went down (step 0's prediction scale)", after_ps0 < losses[0],
              before=losses[0], after=after_ps0)
        if args.rust_trained and comparable and iters == int(num(dump, "config.iters")):
            rust = safetensors_np.load(args.rust_trained)
            moved = max(float(np.abs(trained[k] - arrays[k]).max()) for k in trainable)
            diff = {k: float(np.abs(trained[k].astype(np.float64) - rust[k]).max()) for k in trainable}
            keys = [k for k in trainable if not k.endswith(".k.bias")]
            worst = max(keys, key=diff.get)
            check("trained weights equal the Rust trainer's (all but the key biases)",
                  diff[worst] <= WEIGHT_ATOL, max_abs_diff=diff[worst], tensor=worst,
                  largest_step=moved, bound=WEIGHT_ATOL)
            kb = [k for k in trainable if k.endswith(".k.bias")]
            if kb:
                worst = max(kb, key=diff.get)
                checks.append({"name": "attention key biases vs the Rust trainer's (reported)",
                               "pass": True, "max_abs_diff": diff[worst], "tensor": worst})
            run = [k for k in arrays if k.endswith(train.RUNNING)]
            worst = max(run, key=lambda k: float(np.abs(trained[k] - rust[k]).max()))
            checks.append({"name": "running statistics vs the Rust trainer's (reported: ranks average)",
                           "pass": True, "max_abs_diff": float(np.abs(trained[worst] - rust[worst]).max()),
                           "tensor": worst})
        boxes, scores, traj = train.detections(trained, cfg, scenes[0], device)
        safetensors_np.save({"boxes": boxes.astype(np.float32), "scores": scores.astype(np.float32),
                             "trajectories": traj.astype(np.float32)}, out_dir / "detections.safetensors")
        report = {"world": world, "backend": backend, "iters": iters, "scenes": n_scenes,
                  "trainable": len(trainable), "losses": losses, "loss_after": after, "loss_after_at_step0_scale": after_ps0,
                  "detections": int(len(scores)), "checks": checks}
        with open(out_dir / "report.json", "w") as f:
            json.dump(report, f, indent=1)
        for c in checks:
            nums = " ".join(f"{k} {v:.3g}" for k, v in c.items() if isinstance(v, float))
            print(f"{'PASS' if c['pass'] else 'FAIL'} {c['name']} {nums}".rstrip(), flush=True)
        ok = all(c["pass"] for c in checks)
        print(f"train_ddp: {'PASS' if ok else 'FAIL'} ({len(trainable)} trainable tensors, "
              f"{len(scores)} detections of scene 0)", flush=True)
    else:
        ok = True
    flag = torch.tensor([0 if ok else 1], device=device)
    dist.broadcast(flag, 0)
    dist.destroy_process_group()
    sys.exit(int(flag))


if __name__ == "__main__":
    main()
