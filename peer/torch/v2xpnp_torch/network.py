"""The V2XPnP network in eager PyTorch, stage by stage (models/DESIGN.md).

Every function takes the weights as a dict of tensors under the safetensors keys of the
Rust VarStore (``agent.*``, ``ego.*``) and the config, and mirrors one module of
models/src/ in the plain form of the paper's research code: standard multi-head
attention with a -inf-like mask, windows by reshape, per-agent-type projections applied
per agent, layer norms with their own affines. Shapes as in DESIGN.md: NCHW maps,
``B = 1`` here.
"""

import math

import numpy as np
import torch
import torch.nn.functional as Fn

MASKED = -1e30
BN_EPS = 1e-3
BN_MOMENTUM = 0.01
LN_EPS = 1e-5


class Weights:
    """The safetensors tensors as torch tensors, looked up by prefix."""

    def __init__(self, arrays):
        self.t = {k: torch.from_numpy(v) for k, v in arrays.items()}

    def __getitem__(self, k):
        return self.t[k]

    def get(self, k):
        return self.t.get(k)


def linear(x, W, p, bias=True):
    return Fn.linear(x, W[p + ".weight"], W.get(p + ".bias") if bias else None)


def layer_norm(x, W, p):
    return Fn.layer_norm(x, x.shape[-1:], W[p + ".weight"], W[p + ".bias"], LN_EPS)


def batch_norm(x, W, p, mean=None, var=None, train=False):
    """Eval mode: the running statistics. Training mode (train.py): the batch's, and the
    running ones move by BN_MOMENTUM in place (tch's BatchNorm, models/src/pillar.rs)."""
    return Fn.batch_norm(x, W[p + ".running_mean"] if mean is None else mean,
                         W[p + ".running_var"] if var is None else var,
                         W[p + ".weight"], W[p + ".bias"], train, BN_MOMENTUM if train else 0.0, BN_EPS)


def ffn(x, W, p):
    return linear(Fn.gelu(linear(x, W, p + ".fc1")), W, p + ".fc2")


def masked_softmax(scores, valid, dim):
    """Softmax over `dim` with invalid keys at zero weight; rows without a valid key give 0."""
    s = scores.masked_fill(~valid, MASKED)
    a = torch.softmax(s, dim=dim)
    return a.masked_fill(~valid.any(dim=dim, keepdim=True), 0.0)


def sinusoidal(values, dim, min_period, max_period):
    n = dim // 2
    ratio = max_period / min_period
    freqs = np.array([2 * math.pi / (min_period * ratio ** (i / (n - 1) if n > 1 else 0.0))
                      for i in range(n)], dtype=np.float32)
    angles = values.float().unsqueeze(-1) * torch.from_numpy(freqs).to(values.device)
    return torch.cat([angles.sin(), angles.cos()], dim=-1)


def sinusoidal_2d(xy, dim, min_period, max_period):
    return torch.cat([sinusoidal(xy[..., 0], dim // 2, min_period, max_period),
                      sinusoidal(xy[..., 1], dim // 2, min_period, max_period)], dim=-1)


# --- agent: pillars, backbone --------------------------------------------------------

def pillar_vfe(features, coords, num_points, W, cfg):
    """PillarVFE on the valid points only, max per pillar, scatter: [1, C0, H0, W0]."""
    p = "agent.pillars.pfn"
    c0 = cfg["pillars"]["channels"]
    h0, w0 = cfg.pillar_rows, cfg.pillar_cols
    P, N, _ = features.shape
    valid = torch.arange(N).unsqueeze(0) < num_points.unsqueeze(1)  # [P, N]
    x = Fn.linear(features[valid], W[p + ".linear.weight"])  # [V, C0]
    x = torch.relu(batch_norm(x, W, p + ".norm"))
    pillar = torch.arange(P).unsqueeze(1).expand(P, N)[valid]
    pooled = torch.zeros(P, c0).scatter_reduce_(0, pillar.unsqueeze(1).expand_as(x), x, "amax")
    canvas = torch.zeros(h0 * w0, c0)
    canvas[coords[:, 0] * w0 + coords[:, 1]] = pooled
    return canvas.view(1, h0, w0, c0).permute(0, 3, 1, 2).contiguous()


def conv_bn_relu(x, W, p, stride=1, padding=1):
    return torch.relu(batch_norm(Fn.conv2d(x, W[p + ".conv.weight"], None, stride, padding), W, p + ".bn"))


def backbone(x, W, cfg):
    b = cfg["backbone"]
    ups = []
    for i, (n, stride, up) in enumerate(zip(b["layer_nums"], b["layer_strides"], b["upsample_strides"])):
        for k in range(n + 1):
            x = conv_bn_relu(x, W, f"agent.backbone.blocks.{i}.{k}", stride if k == 0 else 1)
        d = f"agent.backbone.deblocks.{i}"
        if up > 1:
            y = Fn.conv_transpose2d(x, W[d + ".deconv.weight"], None, up)
        else:
            y = Fn.conv2d(x, W[d + ".conv.weight"])
        ups.append(torch.relu(batch_norm(y, W, d + ".bn")))
    return conv_bn_relu(torch.cat(ups, 1), W, "agent.backbone.shrink")


# --- warping ---------------------------------------------------------------------------

def affine_theta(poses, cfg):
    g = cfg.grid
    w, h, res = cfg.cols, cfg.rows, cfg.res
    hx, hy = 0.5 * w * res, 0.5 * h * res
    ox, oy = g["x_min_m"] + hx, g["y_min_m"] + hy
    rows = []
    for dx, dy, yaw in poses:
        s, c = math.sin(yaw), math.cos(yaw)
        ex, ey = ox - dx, oy - dy
        bx = (c * ex + s * ey - ox) / hx
        by = (-s * ex + c * ey - oy) / hy
        rows.append([[c, s * hy / hx, bx], [-s * hx / hy, c, by]])
    return torch.tensor(np.array(rows, dtype=np.float32))


def warp_to_ego(x, poses, cfg):
    """Warps [N, C, H, W] by each pose; returns the maps and the in-grid masks [N, 1, H, W]."""
    n, c, h, w = x.shape
    grid = Fn.affine_grid(affine_theta(poses, cfg).to(x.device), [n, c, h, w], align_corners=False)
    y = Fn.grid_sample(x, grid, mode="bilinear", padding_mode="zeros", align_corners=False)
    mask = (grid.abs() <= 1).all(-1).unsqueeze(1)
    for i, pose in enumerate(poses):
        if tuple(pose) == (0.0, 0.0, 0.0):
            y[i] = x[i]
            mask[i] = True
    return y, mask


# --- attention blocks ----------------------------------------------------------------

def mha(q_in, k_in, v_in, W, p, heads, valid=None):
    """Multi-head attention of queries [..., L, C] over keys [..., S, C]; valid [..., S]."""
    q = linear(q_in, W, p + ".q")
    k = linear(k_in, W, p + ".k")
    v = linear(v_in, W, p + ".v")
    *lead, L, inner = q.shape
    S = k.shape[-2]
    d = inner // heads
    q = q.view(*lead, L, heads, d).transpose(-3, -2)
    k = k.view(*lead, S, heads, d).transpose(-3, -2)
    v = v.view(*lead, S, heads, d).transpose(-3, -2)
    scores = q @ k.transpose(-2, -1) / math.sqrt(d)  # [..., h, L, S]
    if valid is None:
        a = torch.softmax(scores, -1)
    else:
        a = masked_softmax(scores, valid.unsqueeze(-2).unsqueeze(-2).expand_as(scores), -1)
    o = (a @ v).transpose(-3, -2).reshape(*lead, L, inner)
    return linear(o, W, p + ".out")


def transformer_layer(x, W, p, heads, valid=None, query=None):
    """Pre-norm layer; with `query`, only that token's output ([..., C])."""
    xn = layer_norm(x, W, p + ".norm1")
    if query is None:
        y = x + mha(xn, xn, xn, W, p + ".attn", heads, valid)
    else:
        y = x[..., query:query + 1, :] + mha(xn[..., query:query + 1, :], xn, xn, W, p + ".attn", heads, valid)
    y = y + ffn(layer_norm(y, W, p + ".norm2"), W, p + ".ffn")
    return y if query is None else y.squeeze(-2)


def temporal_block(x, ages, frame_mask, W, p, cfg, current_only):
    """Temporal attention per cell across frames: [B, T, C, H, W] -> the same, or with
    `current_only` the current (last) frame's queries alone, [B, C, H, W]."""
    t_cfg = cfg["temporal"]
    b, t, c, h, w = x.shape
    x = x.masked_fill(~frame_mask.view(b, t, 1, 1, 1), 0.0)
    period = 4.0 * t_cfg["frame_period_secs"]
    emb = linear(sinusoidal(ages, t_cfg["time_embedding_dim"], period, 100.0 * period), W, p + ".time_proj")
    tokens = x.permute(0, 3, 4, 1, 2).reshape(b, h * w, t, c) + emb.view(b, 1, t, c)
    valid = frame_mask.view(b, 1, t).expand(b, h * w, t)
    if current_only:
        y = transformer_layer(tokens, W, p + ".layer", t_cfg["heads"], valid, query=t - 1)  # [B, HW, C]
        y = y.view(b, h, w, c).permute(0, 3, 1, 2)
        return y.masked_fill(~frame_mask[:, t - 1].view(b, 1, 1, 1), 0.0)
    y = transformer_layer(tokens, W, p + ".layer", t_cfg["heads"], valid)  # [B, HW, T, C]
    y = y.view(b, h, w, t, c).permute(0, 3, 4, 1, 2)
    return y.masked_fill(~frame_mask.view(b, t, 1, 1, 1), 0.0)


def window_branch(xn, W, p, window, heads, dim_head):
    """One window size: MHSA in P x P windows with Swin's relative position bias."""
    b, h, w, c = xn.shape
    P = window
    hp, wp = -(-h // P) * P, -(-w // P) * P
    x = Fn.pad(xn, (0, 0, 0, wp - w, 0, hp - h))
    nh, nw = hp // P, wp // P
    qkv = Fn.linear(x, W[p + ".qkv.weight"])  # [B, Hp, Wp, 3 m d]
    qkv = qkv.view(b, nh, P, nw, P, 3, heads, dim_head).permute(5, 0, 1, 3, 6, 2, 4, 7)
    qkv = qkv.reshape(3, b, nh * nw, heads, P * P, dim_head)
    q, k, v = qkv[0], qkv[1], qkv[2]
    r = torch.arange(P, device=xn.device).repeat_interleave(P)  # cell i = (r, c) = (i // P, i % P)
    cc = torch.arange(P, device=xn.device).repeat(P)
    span = 2 * P - 1
    index = (r.view(-1, 1) - r.view(1, -1) + P - 1) * span + (cc.view(-1, 1) - cc.view(1, -1) + P - 1)
    bias = W[p + ".relative_position_bias"][index].permute(2, 0, 1)  # [m, L, L]
    scores = q @ k.transpose(-2, -1) / math.sqrt(dim_head) + bias
    real = ((torch.arange(hp, device=xn.device) < h).view(hp, 1)
            & (torch.arange(wp, device=xn.device) < w).view(1, wp))
    real = real.view(nh, P, nw, P).permute(0, 2, 1, 3).reshape(nh * nw, 1, 1, P * P)
    a = masked_softmax(scores, real.expand_as(scores), -1)
    o = (a @ v).view(b, nh, nw, heads, P, P, dim_head).permute(0, 1, 4, 2, 5, 3, 6)
    o = o.reshape(b, hp, wp, heads * dim_head)[:, :h, :w]
    return linear(o, W, p + ".out")


def window_attention(x, W, p, cfg, after_fusion):
    """Multi-scale window attention merged by split attention, pre-norm, + FFN."""
    s = cfg["spatial"]
    heads = s["heads_after_fusion"] if after_fusion else s["heads_after_temporal"]
    xl = x.permute(0, 2, 3, 1)
    xn = layer_norm(xl, W, p + ".norm1")
    ys = [window_branch(xn, W, f"{p}.branches.{i}", P, m, s["dim_head"])
          for i, (P, m) in enumerate(zip(s["windows"], heads))]
    gap = sum(y.mean(dim=(1, 2)) for y in ys)  # [B, C]
    a = torch.relu(layer_norm(Fn.linear(gap, W[p + ".split.fc1.weight"]), W, p + ".split.norm"))
    logits = Fn.linear(a, W[p + ".split.fc2.weight"]).view(x.shape[0], len(ys), -1)
    weights = torch.softmax(logits, 1) if len(ys) > 1 else torch.sigmoid(logits)
    merged = sum(weights[:, k].view(-1, 1, 1, weights.shape[-1]) * y for k, y in enumerate(ys))
    y = xl + merged
    y = y + ffn(layer_norm(y, W, p + ".norm2"), W, p + ".ffn")
    return y.permute(0, 3, 1, 2).contiguous()


# --- the agent step -------------------------------------------------------------------

def encode_sweep(features, coords, num_points, W, cfg):
    return backbone(pillar_vfe(features, coords, num_points, W, cfg), W, cfg)


def agent_fuse_compress(frames, poses, ages, frame_mask, W, cfg):
    """[T, C, H, W] history (oldest first) -> (aligned, fused [1, C, H, W], sent [1, C/r, H, W])."""
    aligned, _ = warp_to_ego(frames, poses, cfg)
    aligned = aligned.unsqueeze(0)
    b, t, c, h, w = aligned.shape
    missing = ~frame_mask.view(b, t, 1, 1, 1)
    x = aligned.masked_fill(missing, 0.0)
    blocks = cfg["temporal"]["blocks"]
    for i in range(blocks):
        p = f"agent.temporal.{i}"
        if i + 1 == blocks:
            cur = temporal_block(x, ages, frame_mask, W, p + ".time", cfg, current_only=True)
            fused = window_attention(cur, W, p + ".spatial", cfg, after_fusion=False)
            break
        x = temporal_block(x, ages, frame_mask, W, p + ".time", cfg, current_only=False)
        x = window_attention(x.reshape(b * t, c, h, w), W, p + ".spatial", cfg, after_fusion=False)
        x = x.view(b, t, c, h, w).masked_fill(missing, 0.0)
    else:
        fused = x[:, t - 1]
    sent = Fn.conv2d(fused, W["agent.compress.conv.weight"], W["agent.compress.conv.bias"])
    return aligned, fused, sent


# --- the ego step -----------------------------------------------------------------------

def decompress(x, yaws, W, train=False):
    """[M, C/r, H, W] -> [M, C, H, W], conditioned on each map's relative yaw."""
    p = "ego.decompress"
    base = Fn.conv2d(x, W[p + ".conv.weight"])
    h = torch.tensor(np.array([[math.cos(d) - 1, math.sin(d), math.cos(2 * d) - 1, math.sin(2 * d)]
                               for d in yaws], dtype=np.float32)).to(x.device)
    posed = (x.unsqueeze(1) * h.view(-1, 4, 1, 1, 1)).flatten(1, 2)
    y = base + Fn.conv2d(posed, W[p + ".rotation.weight"])
    return torch.relu(batch_norm(y, W, p + ".bn", train=train))


def multi_agent_attention(x, types, agent_mask, cell_mask, W, p, cfg, nq):
    """Heterogeneous multi-agent attention, the queries of agents 0..nq: [B, nq, C, H, W]."""
    f = cfg["fusion"]
    m, d = f["heads"], f["dim_head"]
    b, n, c, h, w = x.shape
    L = h * w
    types = types.masked_fill(~agent_mask, 0)
    valid = cell_mask.view(b, n, L) & agent_mask.view(b, n, 1)  # [B, N, L]
    xl = x.view(b, n, c, L).transpose(2, 3).masked_fill(~valid.unsqueeze(-1), 0.0)  # [B, N, L, C]

    def typed(name, t, z):
        return Fn.linear(z, W[f"{p}.{name}.weight"][t], W[f"{p}.{name}.bias"][t])

    def typed_ln(name, t, z):
        return Fn.layer_norm(z, (c,), W[f"{p}.{name}.weight"][t], W[f"{p}.{name}.bias"][t], LN_EPS)

    out = []
    for bi in range(b):
        ts = [int(v) for v in types[bi]]
        xn = [typed_ln("norm1", ts[j], xl[bi, j]) for j in range(n)]
        k = torch.stack([typed("k", ts[j], xn[j]).view(L, m, d) for j in range(n)])  # [N, L, m, d]
        v = torch.stack([typed("v", ts[j], xn[j]).view(L, m, d) for j in range(n)])
        rel = W[p + ".relation_att"]  # [4, m, d, d]
        per_query = []
        for i in range(nq):
            q = typed("q", ts[i], xn[i]).view(L, m, d)
            scores = torch.stack([
                torch.einsum("lmd,mde,lme->lm", q, rel[2 * ts[i] + ts[j]], k[j]) for j in range(n)
            ]) / math.sqrt(d)  # [N, L, m]
            a = masked_softmax(scores, valid[bi].unsqueeze(-1).expand_as(scores), 0)
            o = (a.unsqueeze(-1) * v).sum(0).reshape(L, m * d)
            y = xl[bi, i] + typed("out", ts[i], o)
            y = y + typed("ffn.fc2", ts[i], Fn.gelu(typed("ffn.fc1", ts[i], typed_ln("norm2", ts[i], y))))
            y = y.masked_fill(~valid[bi, i].unsqueeze(-1), 0.0)
            per_query.append(y.transpose(0, 1).reshape(c, h, w))
        out.append(torch.stack(per_query))
    return torch.stack(out)


def map_encoder(pieces, piece_mask, W, cfg):
    p = "ego.map.encoder"
    x = linear(pieces, W, p + ".point_mlp.fc1")
    x = linear(torch.relu(layer_norm(x, W, p + ".point_mlp.norm")), W, p + ".point_mlp.fc2")
    x = x.max(dim=2).values  # [B, S, hidden]
    for i in range(cfg["map"]["layers"]):
        x = transformer_layer(x, W, f"{p}.layers.{i}", cfg["map"]["heads"], piece_mask)
    y = linear(x, W, p + ".proj")
    return y.masked_fill(~piece_mask.unsqueeze(-1), 0.0)


def map_bev_attention(bev, tokens, centres, nearest, nearest_mask, W, cfg):
    """Each cell's BEV token attends to itself and its nearest map pieces (residual)."""
    p = "ego.map.bev"
    b, c, h, w = bev.shape
    L = h * w
    res = cfg.res
    min_period = 4.0 * res
    g = cfg.grid
    cells = np.array([[g["x_min_m"] + (col + 0.5) * res, g["y_min_m"] + (row + 0.5) * res]
                      for row in range(h) for col in range(w)], dtype=np.float32)
    cell_pos = sinusoidal_2d(torch.from_numpy(cells).to(bev.device), c, min_period, 100.0 * min_period)
    bl = bev.permute(0, 2, 3, 1).reshape(b, L, c)
    bn = layer_norm(bl, W, p + ".norm_bev")
    mn = layer_norm(tokens, W, p + ".norm_map")
    pos = sinusoidal_2d(centres, c, min_period, 100.0 * min_period)
    s = tokens.shape[1]
    near = nearest.clamp(0, s - 1)  # [B, L, K]
    gather = lambda t: torch.stack([t[i][near[i]] for i in range(b)])  # [B, L, K, C]
    k_in = torch.cat([(bn + cell_pos).unsqueeze(2), gather(mn + pos)], 2)  # [B, L, 1+K, C]
    v_in = torch.cat([bn.unsqueeze(2), gather(mn)], 2)
    q_in = (bn + cell_pos).unsqueeze(2)  # [B, L, 1, C]
    valid = torch.cat([torch.ones(b, L, 1, dtype=torch.bool, device=bev.device), nearest_mask], 2)
    o = mha(q_in, k_in, v_in, W, p + ".attn", cfg["map"]["bev_heads"], valid).squeeze(2)
    o = o.masked_fill(~nearest_mask.any(-1, keepdim=True), 0.0)
    return (bl + o).view(b, h, w, c).permute(0, 3, 1, 2).contiguous()


def heads(x, W, cfg):
    p = "ego.heads"
    cls = Fn.conv2d(x, W[p + ".cls.weight"], W[p + ".cls.bias"])
    reg = Fn.conv2d(x, W[p + ".reg.weight"], W[p + ".reg.bias"])
    hid = torch.relu(Fn.conv2d(x, W[p + ".pred_hidden.weight"], W[p + ".pred_hidden.bias"], padding=1))
    steps = Fn.conv2d(hid, W[p + ".pred_out.weight"], W[p + ".pred_out.bias"])
    b, _, h, w = x.shape
    traj = steps.view(b, cfg.anchors_per_cell, cfg["head"]["future_steps"], 2, h, w).cumsum(2)
    return cls, reg, traj


def ego_fuse(features, poses, types, agent_mask, mapb, W, cfg, train=False):
    """[1, N, C/r, H, W] received maps -> the ego's fused map [1, C, H, W] (before the heads)."""
    b, n, cr, h, w = features.shape
    x = decompress(features.reshape(b * n, cr, h, w), [pz[2] for pz in poses], W, train)
    x, cell_mask = warp_to_ego(x, poses, cfg)
    x, cell_mask = x.view(b, n, -1, h, w), cell_mask.view(b, n, 1, h, w)
    cell_mask = cell_mask & agent_mask.view(b, n, 1, 1, 1)
    x = x.masked_fill(~cell_mask, 0.0)
    blocks = cfg["fusion"]["blocks"]
    for i in range(blocks):
        p = f"ego.fusion.{i}"
        last = i + 1 == blocks
        x = multi_agent_attention(x, types, agent_mask, cell_mask, W, p + ".agents", cfg, 1 if last else n)
        q = x.shape[1]
        x = window_attention(x.reshape(b * q, -1, h, w), W, p + ".spatial", cfg, after_fusion=True)
        x = x.view(b, q, -1, h, w)
        if not last:
            x = x.masked_fill(~cell_mask, 0.0)
    ego = x[:, 0]
    if cfg["map"]["enabled"] and mapb is not None:
        pieces, piece_mask, centres, nearest, nearest_mask = mapb
        if pieces.shape[1] > 0 and nearest.shape[2] > 0:
            tokens = map_encoder(pieces, piece_mask, W, cfg)
            ego = map_bev_attention(ego, tokens, centres, nearest, nearest_mask, W, cfg)
    return ego
