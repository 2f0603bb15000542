"""Pillar voxelization in numpy (models/DESIGN.md, voxel.rs's contract).

Features per point (OpenCOOD's PillarVFE with absolute xyz): x, y, z, intensity, offsets
to the pillar's point mean (3), offsets to the pillar centre (x, y), z minus the grid's z
centre; zero padded to ``max_points_per_pillar``. Pillars in cell order (row * W0 +
col), points in input order; past ``max_pillars`` the pillars with the most kept points
stay (ties: lower cell). ``sampling: even`` keeps evenly spaced points of a full pillar:
point ``j`` of ``t > n`` is kept when ``floor((j + 1) n / t) != floor(j n / t)``.
All arithmetic in float32, as the Rust voxelizer does it.
"""

import numpy as np

F = np.float32


def voxelize(xyz, intensity, cfg):
    """Returns (features [P, N, 10] f32, coords [P, 2] i64 (row, col), num_points [P] i64)."""
    g, p = cfg.grid, cfg["pillars"]
    n_max, max_pillars = p["max_points_per_pillar"], p["max_pillars"]
    rows, cols = cfg.pillar_rows, cfg.pillar_cols
    x_min, y_min = F(g["x_min_m"]), F(g["y_min_m"])
    z_min, z_max = F(g["z_min_m"]), F(g["z_max_m"])
    voxel, inv = F(g["voxel_m"]), F(1.0 / g["voxel_m"])
    z_centre = F(0.5 * (g["z_min_m"] + g["z_max_m"]))
    xyz = np.asarray(xyz, dtype=F)
    intensity = np.asarray(intensity, dtype=F)
    x, y, z = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    with np.errstate(invalid="ignore"):
        fc = (x - x_min) * inv
        fr = (y - y_min) * inv
        keep = (np.isfinite(intensity) & (z >= z_min) & (z < z_max) & (fc >= 0) & (fr >= 0)
                & (fc < F(cols)) & (fr < F(rows)))
    idx = np.nonzero(keep)[0]
    cell = fr[idx].astype(np.int64) * cols + fc[idx].astype(np.int64)
    counts = np.bincount(cell, minlength=rows * cols)
    occupied = np.nonzero(counts)[0]
    if len(occupied) > max_pillars:
        capped = np.minimum(counts[occupied], n_max)
        order = np.lexsort((occupied, -capped))[:max_pillars]
        occupied = np.sort(occupied[order])
    n_p = len(occupied)
    pillar_of_cell = np.full(rows * cols, -1, dtype=np.int64)
    pillar_of_cell[occupied] = np.arange(n_p)
    k = pillar_of_cell[cell]
    sel = k >= 0
    idx, k = idx[sel], k[sel]
    # Rank of each point within its pillar, in input order.
    order = np.argsort(k, kind="stable")
    ks = k[order]
    first = np.searchsorted(ks, ks, side="left")
    rank = np.empty_like(k)
    rank[order] = np.arange(len(ks)) - first
    total = counts[occupied][k]
    if p.get("sampling", "first") == "even":
        full = total > n_max
        keep_pt = ~full | (((rank + 1) * n_max) // np.maximum(total, 1) != (rank * n_max) // np.maximum(total, 1))
        slot = np.where(full, (rank * n_max) // np.maximum(total, 1), rank)
    else:
        keep_pt = rank < n_max
        slot = rank
    idx, k, slot = idx[keep_pt], k[keep_pt], slot[keep_pt]
    feats = np.zeros((n_p, n_max, 10), dtype=F)
    pts = xyz[idx]
    feats[k, slot, 0:3] = pts
    feats[k, slot, 3] = intensity[idx]
    num = np.bincount(k, minlength=n_p).astype(np.int64)
    sums = np.zeros((n_p, 3), dtype=F)
    np.add.at(sums, k, pts)  # sequential float32 sums, input order
    mean = sums * (F(1.0) / num.astype(F))[:, None]
    r, c = occupied // cols, occupied % cols
    xc = x_min + (c.astype(F) + F(0.5)) * voxel
    yc = y_min + (r.astype(F) + F(0.5)) * voxel
    feats[k, slot, 4:7] = pts - mean[k]
    feats[k, slot, 7] = pts[:, 0] - xc[k]
    feats[k, slot, 8] = pts[:, 1] - yc[k]
    feats[k, slot, 9] = pts[:, 2] - z_centre
    coords = np.stack([r, c], axis=1).astype(np.int64)
    return feats, coords, num
