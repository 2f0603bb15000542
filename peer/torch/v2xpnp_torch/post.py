"""Anchors, box decoding and rotated NMS in numpy (anchors.rs, box_coder.rs, decode.rs).

Anchors at the feature cell centres, sizes outer and rotations inner, flattened in the
heads' [A, H, W] order. OpenCOOD's residual coder. Greedy NMS by decreasing score (ties:
lower index first) with the BEV rotated IoU of convex polygons: intersection vertices
(corners inside the other box and edge crossings) ordered by angle, shoelace area.
"""

import math

import numpy as np


def anchors(cfg):
    """[A * H * W, 7] float32 in anchor-index order (a * H + h) * W + w."""
    g, a = cfg.grid, cfg["anchors"]
    h, w, res = cfg.rows, cfg.cols, cfg.res
    xs = np.array([g["x_min_m"] + (c + 0.5) * res for c in range(w)])
    ys = np.array([g["y_min_m"] + (r + 0.5) * res for r in range(h)])
    out = []
    for size in a["sizes"]:
        for rot in a["rotations_deg"]:
            box = np.zeros((h, w, 7), dtype=np.float32)
            box[..., 0] = xs[None, :].astype(np.float32)
            box[..., 1] = ys[:, None].astype(np.float32)
            box[..., 2] = np.float32(a["z_center_m"])
            box[..., 3:6] = np.array(size, dtype=np.float32)
            box[..., 6] = np.float32(math.radians(rot))
            out.append(box.reshape(-1, 7))
    return np.concatenate(out)


def decode_boxes(d, a):
    diag = np.sqrt(a[:, 3] ** 2 + a[:, 4] ** 2)
    return np.stack([d[:, 0] * diag + a[:, 0], d[:, 1] * diag + a[:, 1], d[:, 2] * a[:, 5] + a[:, 2],
                     np.exp(d[:, 3]) * a[:, 3], np.exp(d[:, 4]) * a[:, 4], np.exp(d[:, 5]) * a[:, 5],
                     d[:, 6] + a[:, 6]], axis=1)


def wrap_angle(a):
    x = np.mod(a, 2 * np.pi)
    return np.where(x > np.pi, x - 2 * np.pi, x)


def corners(b):
    """[M, 4, 2] counter-clockwise corners of BEV boxes [M, >= 7] (x, y, _, l, w, _, yaw)."""
    c, s = np.cos(b[:, 6]), np.sin(b[:, 6])
    hl, hw = 0.5 * b[:, 3], 0.5 * b[:, 4]
    local = np.array([[1, 1], [-1, 1], [-1, -1], [1, -1]], dtype=np.float64)
    lx = local[None, :, 0] * hl[:, None]
    ly = local[None, :, 1] * hw[:, None]
    return np.stack([b[:, None, 0] + c[:, None] * lx - s[:, None] * ly,
                     b[:, None, 1] + s[:, None] * lx + c[:, None] * ly], axis=-1)


def _inside(p, poly):
    """Whether points p [M, K, 2] lie in the CCW convex polygons poly [M, 4, 2]."""
    e0 = poly
    e1 = np.roll(poly, -1, axis=1)
    ex = (e1 - e0)[:, None]  # [M, 1, 4, 2]
    rel = p[:, :, None] - e0[:, None]  # [M, K, 4, 2]
    cross = ex[..., 0] * rel[..., 1] - ex[..., 1] * rel[..., 0]
    return (cross >= -1e-9).all(-1)


def iou_one_many(a, bs):
    """BEV rotated IoU of box a [7] with boxes bs [M, 7] (float64)."""
    m = len(bs)
    ca = np.broadcast_to(corners(a[None])[0], (m, 4, 2))
    cb = corners(bs)
    pts = [ca, cb]
    valid = [_inside(ca, cb), _inside(cb, ca)]
    # Edge crossings: edges of a x edges of b.
    p, r = ca[:, :, None], (np.roll(ca, -1, 1) - ca)[:, :, None]  # [M, 4, 1, 2]
    q, s = cb[:, None], (np.roll(cb, -1, 1) - cb)[:, None]  # [M, 1, 4, 2]
    rxs = r[..., 0] * s[..., 1] - r[..., 1] * s[..., 0]  # [M, 4, 4]
    qp = q - p
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (qp[..., 0] * s[..., 1] - qp[..., 1] * s[..., 0]) / rxs
        u = (qp[..., 0] * r[..., 1] - qp[..., 1] * r[..., 0]) / rxs
    ok = (np.abs(rxs) > 1e-12) & (t >= 0) & (t <= 1) & (u >= 0) & (u <= 1)
    x = p + np.nan_to_num(t)[..., None] * r  # [M, 4, 4, 2]
    pts.append(x.reshape(m, 16, 2))
    valid.append(ok.reshape(m, 16))
    pts = np.concatenate(pts, 1)  # [M, 24, 2]
    valid = np.concatenate(valid, 1)
    cnt = valid.sum(1)
    centre = (pts * valid[..., None]).sum(1) / np.maximum(cnt, 1)[:, None]
    ang = np.arctan2(pts[..., 1] - centre[:, None, 1], pts[..., 0] - centre[:, None, 0])
    ang = np.where(valid, ang, np.inf)
    order = np.argsort(ang, axis=1)
    sp = np.take_along_axis(pts, order[..., None], 1)
    sv = np.take_along_axis(valid, order, 1)
    sp = np.where(sv[..., None], sp, sp[:, :1])  # invalid slots repeat the first vertex
    nxt = np.roll(sp, -1, 1)
    area = 0.5 * np.abs((sp[..., 0] * nxt[..., 1] - sp[..., 1] * nxt[..., 0]).sum(1))
    area = np.where(cnt >= 3, area, 0.0)
    union = a[3] * a[4] + bs[:, 3] * bs[:, 4] - area
    return np.where((area > 0) & (union > 0), np.clip(area / np.where(union > 0, union, 1), 0, 1), 0.0)


def aabb(b):
    c, s = np.abs(np.cos(b[:, 6])), np.abs(np.sin(b[:, 6]))
    hx = 0.5 * (c * b[:, 3] + s * b[:, 4])
    hy = 0.5 * (s * b[:, 3] + c * b[:, 4])
    return np.stack([b[:, 0] - hx, b[:, 1] - hy, b[:, 0] + hx, b[:, 1] + hy], 1)


def nms(boxes, scores, iou_threshold, max_out):
    """Greedy rotated NMS; indices kept, by decreasing score."""
    b = np.asarray(boxes, dtype=np.float64)
    sc = np.asarray(scores)
    proper = np.isfinite(sc) & np.isfinite(b).all(1) & (b[:, 3] > 0) & (b[:, 4] > 0)
    order = [i for i in np.argsort(-sc, kind="stable") if proper[i]]
    box_aabb = aabb(b) if len(b) else np.zeros((0, 4))
    kept = []
    for i in order:
        if len(kept) >= max_out:
            break
        if kept:
            k = np.array(kept)
            ka, ia = box_aabb[k], box_aabb[i]
            near = (ia[0] < ka[:, 2]) & (ka[:, 0] < ia[2]) & (ia[1] < ka[:, 3]) & (ka[:, 1] < ia[3])
            if near.any() and (iou_one_many(b[i], b[k[near]]) > iou_threshold).any():
                continue
        kept.append(i)
    return kept


def decode(cls, reg, traj, anchor_flat, cfg):
    """Head outputs (numpy, B = 1) -> (boxes [D, 7], scores [D], trajectories [D, T_f, 2])."""
    post = cfg["post"]
    _, a, t, _, h, w = traj.shape
    scores = 1.0 / (1.0 + np.exp(-cls.reshape(-1).astype(np.float64)))
    scores = scores.astype(np.float32)
    reg = reg.reshape(a, 7, h, w).transpose(0, 2, 3, 1).reshape(-1, 7)
    traj = traj.reshape(a, t, 2, h, w).transpose(0, 3, 4, 1, 2).reshape(-1, t, 2)
    keep = np.nonzero(scores > post["score_threshold"])[0]
    if len(keep) > post["max_candidates"]:
        top = np.argsort(-scores[keep], kind="stable")[:post["max_candidates"]]
        keep = keep[top]
    boxes = decode_boxes(reg[keep], anchor_flat[keep]).astype(np.float32)
    boxes[:, 6] = wrap_angle(boxes[:, 6].astype(np.float64)).astype(np.float32)
    tr = traj[keep]
    finite = np.isfinite(boxes).all(1) & np.isfinite(tr).reshape(len(keep), -1).all(1)
    boxes, tr, sc = boxes[finite], tr[finite], scores[keep][finite]
    kept = nms(boxes, sc, post["nms_iou"], post["max_detections"])
    boxes, tr, sc = boxes[kept], tr[kept], sc[kept]
    cal = post.get("score_calibration")
    if cal:
        p = np.clip(sc.astype(np.float64), 1e-6, 1 - 1e-6)
        z = cal["scale"] * np.log(p / (1 - p)) + cal["shift"]
        sc = (1 / (1 + np.exp(-z))).astype(np.float32)
    return boxes, sc, tr + boxes[:, None, 0:2]
