"""Training the network in PyTorch: stage 3 of the staged schedule (one-step fusion).

Issue 15 item 5. The counterpart of pipeline/src/train.rs's stage 3 ("fuse"): the
temporal attention, compression, decompression, multi-agent attention, map attention
and both heads train on frozen backbone features with the full history; the pillar net
and backbone are frozen (their features come cached). Written from the Rust trainer's
definitions, in the research code's form:

- the loss (models/src/loss.rs, OpenCOOD's ``PointPillarLoss`` plus the prediction term):
  sigmoid focal classification over positive and negative anchors, normalised by each
  sample's positives; smooth L1 on the 7 box residuals of positives with SECOND's sine
  yaw difference; the mean squared trajectory error over each positive anchor's valid
  future steps, averaged over those anchors; ``cls_weight cls + reg_weight reg +
  pred_weight * scale * pred``;
- the schedule (train.rs): AdamW (decoupled decay 0.01, betas 0.9 / 0.999, eps 1e-8),
  the learning rate's linear warm-up over ``min(50, iters / 10)`` steps then cosine to
  5 %, the prediction scale's linear ramp over the first ``ramp`` share of the stage,
  gradient clipping to a total L2 norm of 10;
- training mode: the decompressor's batch norm normalises with the batch's statistics
  and moves its running statistics by momentum 0.01 (the only normalisation between
  the cache and the heads); nothing else differs from inference.

The samples are what ``pipeline/examples/train_dump.rs`` writes from a bag: each scene's
cached history frames (f16 values as f32), their poses, ages and mask, the agents' poses
in the ego frame and types, the map batch and the anchor targets the Rust side assigned
(``models/src/targets.rs``), so target assignment itself is the Rust trainer's, not
re-implemented here.
"""

import math

import numpy as np
import torch

from . import network as net
from . import post

FROZEN = ("agent.pillars.", "agent.backbone.")
RUNNING = (".running_mean", ".running_var")


# --- the schedule (pipeline/src/train.rs) -----------------------------------------------

def cosine_lr(base, it, total):
    warm = max(min(50, total // 10), 1)
    if it < warm:
        return base * (it + 1) / warm
    p = (it - warm) / max(total - warm, 1)
    return base * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * p)))


def pred_ramp(scale, ramp, it, iters):
    ramp_iters = min(max(ramp, 0.0), 1.0) * iters
    if ramp_iters < 1.0:
        return scale
    return scale * min((it + 1.0) / ramp_iters, 1.0)


# --- the loss (models/src/loss.rs) ----------------------------------------------------

def sigmoid_focal_loss(logits, targets, alpha, gamma):
    p = torch.sigmoid(logits)
    alpha_w = targets * alpha + (1 - targets) * (1 - alpha)
    pt = targets * (1 - p) + (1 - targets) * p
    bce = torch.nn.functional.binary_cross_entropy_with_logits(logits, targets, reduction="none")
    return alpha_w * pt.pow(gamma) * bce


def smooth_l1(diff, beta):
    n = diff.abs()
    if beta <= 0:
        return n
    return torch.where(n < beta, 0.5 * n * n / beta, n - 0.5 * beta)


def loss_terms(cls, reg, traj, targets, lcfg, pred_scale):
    """Head outputs (cls [B, A, H, W], reg [B, 7A, H, W], traj [B, A, T_f, 2, H, W]) against
    targets (labels [B, K], reg [B, K, 7], traj [B, K, T_f, 2], traj_valid [B, K, T_f])."""
    b, a, h, w = cls.shape
    t = traj.shape[2]
    labels, reg_t, traj_t, valid = targets
    flat_cls = cls.reshape(b, a * h * w)
    flat_reg = reg.view(b, a, 7, h, w).permute(0, 1, 3, 4, 2).reshape(b, a * h * w, 7)
    flat_traj = traj.permute(0, 1, 4, 5, 2, 3).reshape(b, a * h * w, t, 2)
    pos_b = labels == 1
    pos = pos_b.float()
    neg = (labels == 0).float()
    n_pos = pos.sum(1, keepdim=True).clamp(min=1.0)

    focal = sigmoid_focal_loss(flat_cls, pos, lcfg["focal_alpha"], lcfg["focal_gamma"])
    cls_loss = (focal * (pos + neg) / n_pos).sum() / b

    p_yaw, t_yaw = flat_reg[..., 6:7], reg_t[..., 6:7]
    p_enc = torch.cat([flat_reg[..., :6], torch.sin(p_yaw) * torch.cos(t_yaw)], -1)
    t_enc = torch.cat([reg_t[..., :6], torch.cos(p_yaw) * torch.sin(t_yaw)], -1)
    sl1 = smooth_l1(p_enc - t_enc, lcfg["smooth_l1_beta"]).sum(-1)
    sl1 = torch.where(pos_b, sl1, torch.zeros_like(sl1))
    reg_loss = (sl1 / n_pos).sum() / b

    mask = valid & pos_b.unsqueeze(-1)  # [B, K, T_f]
    sq = (flat_traj - traj_t).square().sum(-1)
    sq = torch.where(mask, sq, torch.zeros_like(sq))
    t_valid = mask.float().sum(-1)
    per_anchor = sq.sum(-1) / t_valid.clamp(min=1.0)
    n_det = (t_valid > 0).float().sum().clamp(min=1.0)
    pred_loss = per_anchor.sum() / n_det

    total = (lcfg["cls_weight"] * cls_loss + lcfg["reg_weight"] * reg_loss
             + lcfg["pred_weight"] * pred_scale * pred_loss)
    return {"cls": cls_loss, "reg": reg_loss, "pred": pred_loss, "total": total}


# --- the samples (pipeline/examples/train_dump.rs) -------------------------------------

def scenes_of(dump):
    """The scenes of a dump (numpy arrays by name) as dicts of torch tensors."""
    count = int(dump["config.scenes"][0])
    out = []
    for s in range(count):
        g = lambda k: torch.from_numpy(dump[f"scene.{s}.{k}"])  # noqa: E731
        mapb = None
        if f"scene.{s}.map.pieces" in dump:
            mapb = tuple(g(f"map.{k}") for k in ("pieces", "piece_mask", "centres", "nearest", "nearest_mask"))
        out.append({
            "frames": g("frames"),
            "current_from_past": dump[f"scene.{s}.current_from_past"].astype(np.float64),
            "ages": g("ages"),
            "frame_mask": g("frame_mask"),
            "ego_from_agent": [tuple(map(float, p)) for p in dump[f"scene.{s}.ego_from_agent"]],
            "agent_types": g("agent_types"),
            "map": mapb,
            "targets": (g("targets.labels").unsqueeze(0), g("targets.reg").unsqueeze(0),
                        g("targets.traj").unsqueeze(0), g("targets.traj_valid").unsqueeze(0)),
        })
    return out


def to_device(scene, device):
    def mv(x):
        if isinstance(x, torch.Tensor):
            return x.to(device)
        if isinstance(x, tuple) and x and isinstance(x[0], torch.Tensor):
            return tuple(mv(v) for v in x)
        return x
    return {k: mv(v) for k, v in scene.items()}


# --- the network as a module ---------------------------------------------------------

def forward(W, cfg, scene, train):
    """Stage 3's forward pass on one scene (train.rs ``fuse_forward``, one-step): each
    agent's history aligned, fused over time and compressed; the ego decompresses, warps,
    fuses the agents, attends to the map and runs the heads."""
    frames = scene["frames"]
    n, t = frames.shape[:2]
    sent = []
    for i in range(n):
        poses = [tuple(map(float, p)) for p in scene["current_from_past"][i]]
        _, _, s = net.agent_fuse_compress(frames[i], poses, scene["ages"][i:i + 1],
                                          scene["frame_mask"][i:i + 1], W, cfg)
        sent.append(s)
    features = torch.stack(sent, 1)  # [1, N, C/r, H, W]
    mask = torch.ones(1, n, dtype=torch.bool, device=frames.device)
    ego = net.ego_fuse(features, scene["ego_from_agent"], scene["agent_types"].view(1, n), mask,
                       scene["map"], W, cfg, train=train)
    return net.heads(ego, W, cfg)


class FusionStage(torch.nn.Module):
    """Every tensor of a weights file: the trainable ones of stage 3 as parameters (in
    name order), the rest (frozen pillar net and backbone, running statistics, tensors
    the one-step path does not reach) as buffers. ``tensors()`` gives them back under the
    file's keys (the tch VarStore paths)."""

    def __init__(self, arrays, cfg, trainable):
        super().__init__()
        self.cfg = cfg
        self.names = sorted(arrays)
        self.trainable = [k for k in self.names if k in trainable]
        self.params = torch.nn.ParameterList(
            [torch.nn.Parameter(torch.from_numpy(arrays[k].copy())) for k in self.trainable])
        self.others = [k for k in self.names if k not in trainable]
        for i, k in enumerate(self.others):
            self.register_buffer(f"t{i}", torch.from_numpy(arrays[k].copy()))

    def weights(self):
        w = net.Weights({})
        w.t = dict(zip(self.trainable, self.params))
        w.t.update({k: getattr(self, f"t{i}") for i, k in enumerate(self.others)})
        return w

    def running_buffers(self):
        return [getattr(self, f"t{i}") for i, k in enumerate(self.others) if k.endswith(RUNNING)]

    def forward(self, scene, train=True):
        return forward(self.weights(), self.cfg, scene, train)

    def tensors(self):
        return {k: v.detach().cpu().numpy().copy() for k, v in self.weights().t.items()}


def candidates(names):
    """What stage 3 may train: all but the frozen encoder and the running statistics."""
    return {k for k in names if not k.startswith(FROZEN) and not k.endswith(RUNNING)}


def reached(arrays, cfg, scene, pred_scale, device="cpu"):
    """The candidates the loss of `scene` reaches (a gradient is defined), by one backward
    pass, and the loss terms at these weights (training mode, as the Rust dump's)."""
    stage = FusionStage(arrays, cfg, candidates(arrays)).to(device)
    cls, reg, traj = stage(scene, train=True)
    terms = loss_terms(cls, reg, traj, scene["targets"], cfg["loss"], pred_scale)
    terms["total"].backward()
    used = {k for k, p in zip(stage.trainable, stage.params) if p.grad is not None}
    return used, {k: float(v.detach()) for k, v in terms.items()}


def terms_at(arrays, cfg, scene, pred_scale, train, device="cpu"):
    """The loss terms of `scene` at these weights, without gradients; `train=False` runs
    the decompressor's batch norm on its running statistics (the control of train_ddp)."""
    stage = FusionStage(arrays, cfg, set()).to(device)
    with torch.no_grad():
        cls, reg, traj = stage(scene, train=train)
        return {k: float(v) for k, v in loss_terms(cls, reg, traj, scene["targets"], cfg["loss"],
                                                    pred_scale).items()}


def detections(arrays, cfg, scene, device="cpu"):
    """Eval-mode detections of a scene: (boxes [D, 7], scores [D], trajectories [D, T_f, 2])."""
    stage = FusionStage(arrays, cfg, set()).to(device)
    with torch.no_grad():
        cls, reg, traj = stage(scene, train=False)
    return post.decode(cls.cpu().numpy(), reg.cpu().numpy(), traj.cpu().numpy(), post.anchors(cfg), cfg)
