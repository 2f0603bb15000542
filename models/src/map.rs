//! The vector map branch (paper section 3.2 "Map Feature Extraction", supplementary):
//! map inputs built in plain Rust, the polyline encoder, and the map-BEV attention that
//! injects the map into the fused BEV feature.
//!
//! # Map input ([`MapInput::build`])
//!
//! 1. Every polyline (lane type, points in the `map` frame) is moved into the ego's
//!    model frame by `ego_from_map = (x, y, yaw)`: `p_e = R(yaw) p_m + (x, y)`.
//!    Repeated points are dropped and segments longer than [`MAX_WAYPOINT_SPACING_M`]
//!    are split evenly, so sparse maps get waypoints at most that far apart (the
//!    simulator's maps are already 1 m apart and are kept as they are).
//! 2. The polyline is cut into pieces of `points_per_polyline` (`n`, 10) consecutive
//!    waypoints at its own spacing; consecutive pieces share their end point, so every
//!    segment belongs to exactly one piece. The last piece of a polyline, if shorter,
//!    is padded by repeating its last waypoint row (so max-pooling ignores the padding).
//! 3. Each waypoint has 7 attributes: `x, y` (ego frame, normalised as
//!    `(x - x_centre) / half_extent_x`, likewise `y`, so the grid spans `[-1, 1]`),
//!    `dx, dy` (unit direction to the next waypoint of the polyline, or from the
//!    previous one at its end; 0 for a single point), the lane type code (as is: 0
//!    unknown, 1 driving, ..., 5 boundary, 6 crosswalk) and `x_prev, y_prev` (the previous
//!    waypoint of the polyline, normalised like `x, y`; the point itself at the start).
//! 4. For every feature cell (row-major, `r * W + c`), the `nearest` (5) pieces within
//!    `max_distance_m` by point-to-polyline distance from the cell centre, nearest first,
//!    with a validity mask (unused slots index 0 and are masked). A uniform hash of the
//!    pieces' bounding boxes and an expanding ring search per cell keep this at a few
//!    milliseconds for the paper's 100 x 176 grid.
//! 5. Only the pieces that are among some cell's nearest are kept (in their original
//!    order): the others would never reach the BEV feature and only cost encoder time.
//!
//! # Networks
//!
//! [`MapEncoder`]: waypoint MLP (`Linear(7, hidden) -> LN -> ReLU -> Linear(hidden,
//! hidden)`), max over the waypoints, `layers` pre-norm transformer layers with `heads`
//! heads over the pieces of a scene, `Linear(hidden, C)`.
//!
//! [`MapBevAttention`]: at each cell, the tokens are the cell's BEV feature and its
//! `nearest` map tokens; queries and keys get sinusoidal 2D position embeddings (the cell
//! centre for the BEV token, the piece's centroid for a map token, metres), values do
//! not (the paper's equation 2). Only the BEV token's output is kept, so only it is a
//! query (the same result as full self-attention followed by taking the BEV token). The
//! update is residual (`bev + Out(Attn(...))`, pre-norm); a cell with no map piece in
//! range keeps its input exactly.

use std::f64;

use tch::nn::{self, Module};
use tch::{Device, Kind, Tensor};

use crate::attention::{
    attend_one, check_kind, check_shape, invalid, layer_norm, linear, path_name, sinusoidal_2d,
    MultiHeadAttention, TransformerLayer,
};
use crate::config::{GridConfig, MapConfig};
use crate::error::ModelError;

/// Attributes per waypoint: x, y, dx, dy, lane type, x_prev, y_prev.
pub const MAP_ATTRIBUTES: i64 = 7;
/// Longest gap between consecutive waypoints after resampling (m).
pub const MAX_WAYPOINT_SPACING_M: f64 = 1.0;
/// Hidden size of the map transformer's feed-forward layers, as a multiple of `hidden`.
const MAP_FFN_RATIO: i64 = 2;
/// Position embedding periods: the fastest is this many feature cells...
const POS_MIN_PERIOD_CELLS: f64 = 4.0;
/// ... and the slowest this many times slower.
const POS_PERIOD_SPAN: f64 = 100.0;

/// One map polyline: its lane type code and its points `(x, y)` in the `map` frame (m).
pub type MapPolyline = (u8, Vec<[f64; 2]>);

/// The map of one scene around one ego, ready for the networks (CPU tensors; see
/// [`MapInput::to_device`]).
#[derive(Debug)]
pub struct MapInput {
    /// `[S, n, 7]` f32 waypoint attributes of the `S` pieces.
    pub pieces: Tensor,
    /// `[S, 2]` f32 centroid of each piece's waypoints in the ego frame (m).
    pub centres: Tensor,
    /// `[H * W, K]` i64 indices into the pieces, nearest first.
    pub nearest: Tensor,
    /// `[H * W, K]` bool, `true` where `nearest` holds a piece within range.
    pub nearest_mask: Tensor,
}

/// The geometry of the feature grid, for map building.
#[derive(Debug, Clone, Copy)]
struct CellGrid {
    rows: usize,
    cols: usize,
    res: f64,
    x_min: f64,
    y_min: f64,
    /// Grid centre and half extents, for the attribute normalisation.
    centre: [f64; 2],
    half: [f64; 2],
}

impl CellGrid {
    fn new(grid: &GridConfig) -> Result<Self, ModelError> {
        let (rows, cols, res) = (
            grid.feature_rows(),
            grid.feature_cols(),
            grid.feature_res_m(),
        );
        if rows <= 0 || cols <= 0 || res.is_nan() || res <= 0.0 {
            return Err(invalid(
                "map grid",
                format!("empty grid {rows} x {cols} of {res} m cells"),
            ));
        }
        let half = [0.5 * cols as f64 * res, 0.5 * rows as f64 * res];
        Ok(Self {
            rows: rows as usize,
            cols: cols as usize,
            res,
            x_min: grid.x_min_m,
            y_min: grid.y_min_m,
            centre: [grid.x_min_m + half[0], grid.y_min_m + half[1]],
            half,
        })
    }

    /// Centre of cell (row, col) in metres.
    fn cell_centre(&self, row: usize, col: usize) -> [f64; 2] {
        [
            self.x_min + (col as f64 + 0.5) * self.res,
            self.y_min + (row as f64 + 0.5) * self.res,
        ]
    }

    /// Bounding box of the cell centres `[x0, y0, x1, y1]`.
    fn centres_box(&self) -> [f64; 4] {
        let a = self.cell_centre(0, 0);
        let b = self.cell_centre(self.rows - 1, self.cols - 1);
        [a[0], a[1], b[0], b[1]]
    }
}

/// Squared distance from a point to an axis-aligned box `[x0, y0, x1, y1]`.
fn box_dist2(p: [f64; 2], b: &[f64; 4]) -> f64 {
    let dx = (b[0] - p[0]).max(0.0).max(p[0] - b[2]);
    let dy = (b[1] - p[1]).max(0.0).max(p[1] - b[3]);
    dx * dx + dy * dy
}

/// Squared distance between two axis-aligned boxes.
fn box_box_dist2(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    let dx = (b[0] - a[2]).max(0.0).max(a[0] - b[2]);
    let dy = (b[1] - a[3]).max(0.0).max(a[1] - b[3]);
    dx * dx + dy * dy
}

/// Squared distance from `p` to the polyline `pts` (a point if it has one point).
fn polyline_dist2(p: [f64; 2], pts: &[[f64; 2]]) -> f64 {
    let mut best = f64::INFINITY;
    if pts.len() == 1 {
        let (dx, dy) = (p[0] - pts[0][0], p[1] - pts[0][1]);
        return dx * dx + dy * dy;
    }
    for s in pts.windows(2) {
        let (a, b) = (s[0], s[1]);
        let (ux, uy) = (b[0] - a[0], b[1] - a[1]);
        let len2 = ux * ux + uy * uy;
        let t = if len2 > 0.0 {
            (((p[0] - a[0]) * ux + (p[1] - a[1]) * uy) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (dx, dy) = (p[0] - (a[0] + t * ux), p[1] - (a[1] + t * uy));
        best = best.min(dx * dx + dy * dy);
    }
    best
}

fn bounding_box(pts: &[[f64; 2]]) -> [f64; 4] {
    pts.iter().fold(
        [
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        ],
        |b, p| {
            [
                b[0].min(p[0]),
                b[1].min(p[1]),
                b[2].max(p[0]),
                b[3].max(p[1]),
            ]
        },
    )
}

/// The pieces of the map kept for one grid, in plain Rust.
#[derive(Debug, Default)]
struct Pieces {
    /// `[S * n * 7]` attributes.
    attributes: Vec<f32>,
    /// `[S]` centroids (m).
    centres: Vec<[f64; 2]>,
    /// `[S]` bounding boxes (m).
    boxes: Vec<[f64; 4]>,
    /// Waypoints of all pieces, piece `s` at `points[offsets[s]..offsets[s + 1]]`.
    points: Vec<[f64; 2]>,
    offsets: Vec<usize>,
}

impl Pieces {
    fn len(&self) -> usize {
        self.centres.len()
    }

    fn points(&self, s: usize) -> &[[f64; 2]] {
        &self.points[self.offsets[s]..self.offsets[s + 1]]
    }

    /// Transforms, resamples and cuts the polylines; keeps the pieces within
    /// `max_distance` of a cell centre.
    fn build(
        polylines: &[MapPolyline],
        ego_from_map: (f64, f64, f64),
        cells: &CellGrid,
        n: usize,
        max_distance: f64,
    ) -> Result<Self, ModelError> {
        let (tx, ty, yaw) = ego_from_map;
        if !(tx.is_finite() && ty.is_finite() && yaw.is_finite()) {
            return Err(invalid(
                "ego_from_map",
                format!("non-finite pose ({tx}, {ty}, {yaw})"),
            ));
        }
        let (sin, cos) = yaw.sin_cos();
        let keep_box = cells.centres_box();
        let d2 = max_distance * max_distance;
        let norm = |p: [f64; 2]| {
            [
                ((p[0] - cells.centre[0]) / cells.half[0]) as f32,
                ((p[1] - cells.centre[1]) / cells.half[1]) as f32,
            ]
        };
        let mut out = Pieces {
            offsets: vec![0],
            ..Default::default()
        };
        let mut line: Vec<[f64; 2]> = Vec::new();
        for (i, (lane_type, pts)) in polylines.iter().enumerate() {
            line.clear();
            for p in pts {
                if !(p[0].is_finite() && p[1].is_finite()) {
                    return Err(invalid(
                        format!("map polyline {i}"),
                        format!("non-finite point {p:?}"),
                    ));
                }
                let e = [cos * p[0] - sin * p[1] + tx, sin * p[0] + cos * p[1] + ty];
                match line.last() {
                    Some(last)
                        if (e[0] - last[0]).abs() < 1e-9 && (e[1] - last[1]).abs() < 1e-9 => {}
                    Some(&last) => {
                        let gap = ((e[0] - last[0]).powi(2) + (e[1] - last[1]).powi(2)).sqrt();
                        let steps = (gap / MAX_WAYPOINT_SPACING_M).ceil().max(1.0) as usize;
                        for k in 1..steps {
                            let t = k as f64 / steps as f64;
                            line.push([
                                last[0] + t * (e[0] - last[0]),
                                last[1] + t * (e[1] - last[1]),
                            ]);
                        }
                        line.push(e);
                    }
                    None => line.push(e),
                }
            }
            if line.is_empty() || box_box_dist2(&bounding_box(&line), &keep_box) > d2 {
                continue;
            }
            let len = line.len();
            let step = n.saturating_sub(1).max(1);
            let mut start = 0;
            loop {
                let end = (start + n - 1).min(len - 1);
                let piece = &line[start..=end];
                let bbox = bounding_box(piece);
                if box_box_dist2(&bbox, &keep_box) <= d2 {
                    for k in 0..n {
                        let g = (start + k).min(end);
                        let p = line[g];
                        let dir = if g + 1 < len {
                            [line[g + 1][0] - p[0], line[g + 1][1] - p[1]]
                        } else if g > 0 {
                            [p[0] - line[g - 1][0], p[1] - line[g - 1][1]]
                        } else {
                            [0.0, 0.0]
                        };
                        let dl = (dir[0] * dir[0] + dir[1] * dir[1]).sqrt();
                        let dir = if dl > 0.0 {
                            [dir[0] / dl, dir[1] / dl]
                        } else {
                            [0.0, 0.0]
                        };
                        let prev = if g > 0 { line[g - 1] } else { p };
                        let (pn, qn) = (norm(p), norm(prev));
                        out.attributes.extend([
                            pn[0],
                            pn[1],
                            dir[0] as f32,
                            dir[1] as f32,
                            f32::from(*lane_type),
                            qn[0],
                            qn[1],
                        ]);
                    }
                    let m = piece.len() as f64;
                    let c = piece
                        .iter()
                        .fold([0.0, 0.0], |a, p| [a[0] + p[0], a[1] + p[1]]);
                    out.centres.push([c[0] / m, c[1] / m]);
                    out.boxes.push(bbox);
                    out.points.extend_from_slice(piece);
                    out.offsets.push(out.points.len());
                }
                if end + 1 >= len {
                    break;
                }
                start += step;
            }
        }
        Ok(out)
    }

    /// For every cell, the `k` nearest pieces within `max_distance` (indices into the
    /// pieces, nearest first; `None` where fewer are in range).
    fn nearest(&self, cells: &CellGrid, k: usize, max_distance: f64) -> Vec<Option<u32>> {
        let n_cells = cells.rows * cells.cols;
        let mut result = vec![None; n_cells * k];
        if self.len() == 0 || k == 0 {
            return result;
        }
        // Uniform hash over the cell centres' box grown by the range.
        let bucket = (max_distance / 4.0).clamp(2.0 * cells.res, 16.0).max(1e-3);
        let cb = cells.centres_box();
        let (x0, y0) = (cb[0] - max_distance, cb[1] - max_distance);
        let nbx = (((cb[2] - cb[0] + 2.0 * max_distance) / bucket).floor() as usize + 1).max(1);
        let nby = (((cb[3] - cb[1] + 2.0 * max_distance) / bucket).floor() as usize + 1).max(1);
        let to_bucket = |v: f64, v0: f64, nb: usize| -> usize {
            (((v - v0) / bucket).floor().max(0.0) as usize).min(nb - 1)
        };
        let mut counts = vec![0u32; nbx * nby + 1];
        let span = |b: &[f64; 4]| {
            (
                to_bucket(b[0], x0, nbx),
                to_bucket(b[2], x0, nbx),
                to_bucket(b[1], y0, nby),
                to_bucket(b[3], y0, nby),
            )
        };
        for b in &self.boxes {
            let (bx0, bx1, by0, by1) = span(b);
            for by in by0..=by1 {
                for bx in bx0..=bx1 {
                    counts[by * nbx + bx + 1] += 1;
                }
            }
        }
        for i in 1..counts.len() {
            counts[i] += counts[i - 1];
        }
        let mut fill = counts.clone();
        let mut members = vec![0u32; counts[nbx * nby] as usize];
        for (s, b) in self.boxes.iter().enumerate() {
            let (bx0, bx1, by0, by1) = span(b);
            for by in by0..=by1 {
                for bx in bx0..=bx1 {
                    let slot = &mut fill[by * nbx + bx];
                    members[*slot as usize] = s as u32;
                    *slot += 1;
                }
            }
        }

        let d2max = max_distance * max_distance;
        let mut seen = vec![u32::MAX; self.len()];
        let mut best: Vec<(f64, u32)> = Vec::with_capacity(k + 1);
        for row in 0..cells.rows {
            for col in 0..cells.cols {
                let cell = row * cells.cols + col;
                let p = cells.cell_centre(row, col);
                let (ix, iy) = (
                    to_bucket(p[0], x0, nbx) as i64,
                    to_bucket(p[1], y0, nby) as i64,
                );
                best.clear();
                let mut r: i64 = 0;
                loop {
                    if r > 0 {
                        // Lower bound on the distance to any bucket of ring r.
                        let lo_x = x0 + (ix - r + 1) as f64 * bucket;
                        let hi_x = x0 + (ix + r) as f64 * bucket;
                        let lo_y = y0 + (iy - r + 1) as f64 * bucket;
                        let hi_y = y0 + (iy + r) as f64 * bucket;
                        let lb = (p[0] - lo_x)
                            .min(hi_x - p[0])
                            .min(p[1] - lo_y)
                            .min(hi_y - p[1])
                            .max(0.0);
                        let lb2 = lb * lb;
                        let kth = if best.len() == k {
                            best[k - 1].0
                        } else {
                            d2max
                        };
                        if lb2 > kth || lb2 > d2max {
                            break;
                        }
                        if ix - r < 0 && iy - r < 0 && ix + r >= nbx as i64 && iy + r >= nby as i64
                        {
                            break;
                        }
                    }
                    for by in (iy - r)..=(iy + r) {
                        if by < 0 || by >= nby as i64 {
                            continue;
                        }
                        let ring_row = by == iy - r || by == iy + r;
                        let mut bx = ix - r;
                        while bx <= ix + r {
                            if bx >= 0 && bx < nbx as i64 {
                                let bi = by as usize * nbx + bx as usize;
                                for &s in &members[counts[bi] as usize..counts[bi + 1] as usize] {
                                    let su = s as usize;
                                    if seen[su] == cell as u32 {
                                        continue;
                                    }
                                    seen[su] = cell as u32;
                                    let kth = if best.len() == k {
                                        best[k - 1].0
                                    } else {
                                        d2max
                                    };
                                    if box_dist2(p, &self.boxes[su]) > kth {
                                        continue;
                                    }
                                    let d2 = polyline_dist2(p, self.points(su));
                                    if d2 <= kth && (best.len() < k || d2 < kth) {
                                        let at = best.partition_point(|&(d, _)| d <= d2);
                                        best.insert(at, (d2, s));
                                        best.truncate(k);
                                    }
                                }
                            }
                            // Inner rows of the ring: only its two end columns.
                            bx += if ring_row || r == 0 { 1 } else { 2 * r };
                        }
                    }
                    r += 1;
                }
                for (slot, &(_, s)) in best.iter().enumerate() {
                    result[cell * k + slot] = Some(s);
                }
            }
        }
        result
    }
}

impl MapInput {
    /// Builds the map input of one ego (see the module docs for every step).
    ///
    /// `ego_from_map` is the map frame's pose in the ego's model frame, `(x, y, yaw)`:
    /// a map point `p` is at `R(yaw) p + (x, y)` for the ego.
    ///
    /// # Shapes
    /// returns pieces `[S, n, 7]`, centres `[S, 2]`, nearest and nearest_mask
    /// `[H * W, K]` (`n = points_per_polyline`, `K = nearest`, `H x W` the feature grid).
    pub fn build(
        polylines: &[MapPolyline],
        ego_from_map: (f64, f64, f64),
        grid: &GridConfig,
        cfg: &MapConfig,
    ) -> Result<Self, ModelError> {
        let cells = CellGrid::new(grid)?;
        let n = cfg.points_per_polyline;
        if n == 0 || cfg.nearest == 0 || cfg.max_distance_m.is_nan() || cfg.max_distance_m < 0.0 {
            return Err(invalid(
                "map config",
                "need points_per_polyline > 0, nearest > 0 and max_distance_m >= 0",
            ));
        }
        let pieces = Pieces::build(polylines, ego_from_map, &cells, n, cfg.max_distance_m)?;
        let nearest = pieces.nearest(&cells, cfg.nearest, cfg.max_distance_m);
        // Keep the pieces some cell uses, renumbered in their original order.
        let mut new_index = vec![u32::MAX; pieces.len()];
        for s in nearest.iter().flatten() {
            new_index[*s as usize] = 0;
        }
        let mut kept = 0u32;
        let mut attributes = Vec::new();
        let mut centres: Vec<f32> = Vec::new();
        let stride = n * MAP_ATTRIBUTES as usize;
        for (s, slot) in new_index.iter_mut().enumerate() {
            if *slot == 0 {
                *slot = kept;
                kept += 1;
                attributes.extend_from_slice(&pieces.attributes[s * stride..(s + 1) * stride]);
                centres.extend(pieces.centres[s].map(|v| v as f32));
            }
        }
        let s = i64::from(kept);
        let (hw, k) = ((cells.rows * cells.cols) as i64, cfg.nearest as i64);
        let idx: Vec<i64> = nearest
            .iter()
            .map(|v| v.map_or(0, |s| i64::from(new_index[s as usize])))
            .collect();
        let mask: Vec<bool> = nearest.iter().map(Option::is_some).collect();
        Ok(Self {
            pieces: Tensor::f_from_slice(&attributes)?.f_view([s, n as i64, MAP_ATTRIBUTES])?,
            centres: Tensor::f_from_slice(&centres)?.f_view([s, 2])?,
            nearest: Tensor::f_from_slice(&idx)?.f_view([hw, k])?,
            nearest_mask: Tensor::f_from_slice(&mask)?.f_view([hw, k])?,
        })
    }

    /// Number of pieces `S`.
    pub fn num_pieces(&self) -> i64 {
        self.pieces.size().first().copied().unwrap_or(0)
    }

    /// The same input on `device`.
    pub fn to_device(&self, device: Device) -> Result<Self, ModelError> {
        Ok(Self {
            pieces: self.pieces.f_to_device(device)?,
            centres: self.centres.f_to_device(device)?,
            nearest: self.nearest.f_to_device(device)?,
            nearest_mask: self.nearest_mask.f_to_device(device)?,
        })
    }
}

/// The map inputs of a batch of scenes, pieces padded to the largest `S`.
#[derive(Debug)]
pub struct MapBatch {
    /// `[B, S, n, 7]` f32 (zeros for padding).
    pub pieces: Tensor,
    /// `[B, S]` bool, real pieces.
    pub piece_mask: Tensor,
    /// `[B, S, 2]` f32 centroids (m).
    pub centres: Tensor,
    /// `[B, H * W, K]` i64, per-scene piece indices.
    pub nearest: Tensor,
    /// `[B, H * W, K]` bool.
    pub nearest_mask: Tensor,
}

impl MapBatch {
    /// Stacks scenes, padding their pieces. All inputs must share the grid, `n` and `K`.
    pub fn from_inputs(inputs: &[&MapInput]) -> Result<Self, ModelError> {
        let Some(first) = inputs.first() else {
            return Err(invalid("map batch", "no scene"));
        };
        let ps = first.pieces.size();
        let device = first.pieces.device();
        let s_max = inputs.iter().map(|m| m.num_pieces()).max().unwrap_or(0);
        let (mut pieces, mut masks, mut centres, mut nearest, mut nmask) =
            (vec![], vec![], vec![], vec![], vec![]);
        for m in inputs {
            let s = m.num_pieces();
            check_shape(
                &m.pieces,
                "map pieces",
                &[Some(s), Some(ps[1]), Some(MAP_ATTRIBUTES)],
            )?;
            check_shape(
                &m.nearest,
                "map nearest",
                &[Some(first.nearest.size()[0]), Some(first.nearest.size()[1])],
            )?;
            let pad = s_max - s;
            pieces.push(m.pieces.f_constant_pad_nd([0, 0, 0, 0, 0, pad])?);
            centres.push(m.centres.f_constant_pad_nd([0, 0, 0, pad])?);
            masks.push(Tensor::f_arange(s_max, (Kind::Int64, device))?.f_lt(s)?);
            nearest.push(m.nearest.shallow_clone());
            nmask.push(m.nearest_mask.shallow_clone());
        }
        Ok(Self {
            pieces: Tensor::f_stack(&pieces, 0)?,
            piece_mask: Tensor::f_stack(&masks, 0)?,
            centres: Tensor::f_stack(&centres, 0)?,
            nearest: Tensor::f_stack(&nearest, 0)?,
            nearest_mask: Tensor::f_stack(&nmask, 0)?,
        })
    }

    /// The same batch on `device`.
    pub fn to_device(&self, device: Device) -> Result<Self, ModelError> {
        Ok(Self {
            pieces: self.pieces.f_to_device(device)?,
            piece_mask: self.piece_mask.f_to_device(device)?,
            centres: self.centres.f_to_device(device)?,
            nearest: self.nearest.f_to_device(device)?,
            nearest_mask: self.nearest_mask.f_to_device(device)?,
        })
    }
}

/// The polyline encoder. Weight keys: `point_mlp.{fc1, norm, fc2}`, `layers.{i}` (see
/// [`TransformerLayer`]), `proj` (`hidden -> C`).
#[derive(Debug)]
pub struct MapEncoder {
    fc1: nn::Linear,
    norm: nn::LayerNorm,
    fc2: nn::Linear,
    layers: Vec<TransformerLayer>,
    proj: nn::Linear,
}

impl MapEncoder {
    /// An encoder to `channels` (`C`) channels.
    pub fn new(p: nn::Path, cfg: &MapConfig, channels: i64) -> Result<Self, ModelError> {
        let h = cfg.hidden;
        if h <= 0 || cfg.heads <= 0 || h % cfg.heads != 0 {
            return Err(invalid(
                format!("{}: map.hidden", path_name(&p)),
                format!(
                    "hidden {h} must be positive and divide by heads {}",
                    cfg.heads
                ),
            ));
        }
        let mlp = &p / "point_mlp";
        let lp = &p / "layers";
        Ok(Self {
            fc1: nn::linear(&mlp / "fc1", MAP_ATTRIBUTES, h, Default::default()),
            norm: layer_norm(&mlp / "norm", h),
            fc2: nn::linear(&mlp / "fc2", h, h, Default::default()),
            layers: (0..cfg.layers)
                .map(|i| TransformerLayer::new(&lp / i, h, cfg.heads, MAP_FFN_RATIO))
                .collect::<Result<_, _>>()?,
            proj: nn::linear(&p / "proj", h, channels, Default::default()),
        })
    }

    /// Map tokens of every piece; padded pieces are masked out and output zero.
    ///
    /// # Shapes
    /// `pieces`: `[B, S, n, 7]`, `piece_mask`: `[B, S]` bool -> `[B, S, C]`.
    pub fn forward_t(
        &self,
        pieces: &Tensor,
        piece_mask: &Tensor,
        _train: bool,
    ) -> Result<Tensor, ModelError> {
        let s = check_shape(
            pieces,
            "map pieces",
            &[None, None, None, Some(MAP_ATTRIBUTES)],
        )?;
        check_shape(piece_mask, "map piece_mask", &[Some(s[0]), Some(s[1])])?;
        check_kind(piece_mask, "map piece_mask", Kind::Bool)?;
        let x = linear(&self.fc1, pieces)?; // [B, S, n, hidden]
        let x = linear(&self.fc2, &self.norm.forward(&x).f_relu()?)?;
        let (mut x, _) = x.f_max_dim(2, false)?; // [B, S, hidden]
        let key_mask = piece_mask.f_view([s[0], 1, 1, s[1]])?; // over [B, heads, S, S]
        for layer in &self.layers {
            x = layer.forward(&x, Some(&key_mask))?;
        }
        let y = linear(&self.proj, &x)?; // [B, S, C]
        Ok(y.f_masked_fill(&piece_mask.f_logical_not()?.f_unsqueeze(-1)?, 0.0)?)
    }
}

/// Map-BEV attention. Weight keys: `norm_bev`, `norm_map`, `attn.{q, k, v, out}`
/// (`C -> C`, `bev_heads` heads).
#[derive(Debug)]
pub struct MapBevAttention {
    norm_bev: nn::LayerNorm,
    norm_map: nn::LayerNorm,
    attn: MultiHeadAttention,
    /// `[H * W, C]` position embedding of the cell centres (a constant, not a weight).
    cell_pos: Tensor,
    channels: i64,
    rows: i64,
    cols: i64,
    min_period: f64,
}

impl MapBevAttention {
    /// Attention over `channels` (`C`) channels on the feature grid of `grid`.
    pub fn new(
        p: nn::Path,
        cfg: &MapConfig,
        grid: &GridConfig,
        channels: i64,
    ) -> Result<Self, ModelError> {
        if cfg.bev_heads <= 0 || channels % cfg.bev_heads != 0 || channels % 4 != 0 {
            return Err(invalid(
                format!("{}: map.bev_heads", path_name(&p)),
                format!(
                    "channels {channels} must divide by bev_heads {} and by 4",
                    cfg.bev_heads
                ),
            ));
        }
        let cells = CellGrid::new(grid)?;
        let centres: Vec<f32> = (0..cells.rows)
            .flat_map(|r| (0..cells.cols).map(move |c| (r, c)))
            .flat_map(|(r, c)| {
                let p = cells.cell_centre(r, c);
                [p[0] as f32, p[1] as f32]
            })
            .collect();
        let min_period = POS_MIN_PERIOD_CELLS * cells.res;
        let xy = Tensor::f_from_slice(&centres)?.f_view([(cells.rows * cells.cols) as i64, 2])?;
        let cell_pos = sinusoidal_2d(&xy, channels, min_period, min_period * POS_PERIOD_SPAN)?
            .f_to_device(p.device())?;
        Ok(Self {
            norm_bev: layer_norm(&p / "norm_bev", channels),
            norm_map: layer_norm(&p / "norm_map", channels),
            attn: MultiHeadAttention::new(
                &p / "attn",
                channels,
                cfg.bev_heads,
                channels / cfg.bev_heads,
            )?,
            cell_pos,
            channels,
            rows: cells.rows as i64,
            cols: cells.cols as i64,
            min_period,
        })
    }

    /// Injects the map into the BEV feature.
    ///
    /// # Shapes
    /// - `bev`: `[B, C, H, W]` (the feature grid)
    /// - `map_tokens`: `[B, S, C]` from [`MapEncoder::forward_t`]
    /// - `map`: the batch the tokens came from (centres, nearest, masks)
    /// - returns `[B, C, H, W]`; cells without a piece in range are unchanged
    pub fn forward_t(
        &self,
        bev: &Tensor,
        map_tokens: &Tensor,
        map: &MapBatch,
        _train: bool,
    ) -> Result<Tensor, ModelError> {
        let (c, h, w) = (self.channels, self.rows, self.cols);
        let b = check_shape(bev, "map-BEV bev", &[None, Some(c), Some(h), Some(w)])?[0];
        let s = check_shape(map_tokens, "map-BEV map_tokens", &[Some(b), None, Some(c)])?[1];
        check_shape(
            &map.centres,
            "map-BEV centres",
            &[Some(b), Some(s), Some(2)],
        )?;
        let k = check_shape(
            &map.nearest,
            "map-BEV nearest",
            &[Some(b), Some(h * w), None],
        )?[2];
        check_shape(
            &map.nearest_mask,
            "map-BEV nearest_mask",
            &[Some(b), Some(h * w), Some(k)],
        )?;
        check_kind(&map.nearest, "map-BEV nearest", Kind::Int64)?;
        check_kind(&map.nearest_mask, "map-BEV nearest_mask", Kind::Bool)?;
        if s == 0 || k == 0 {
            return Ok(bev.shallow_clone());
        }
        let l = h * w;
        let heads = self.attn.heads;

        let bl = bev
            .f_permute([0, 2, 3, 1])?
            .f_reshape([b, l, c])?
            .f_contiguous()?; // [B, HW, C]
        let bn = self.norm_bev.forward(&bl);
        let qk_bev = bn.f_add(&self.cell_pos)?;
        let q = linear(&self.attn.q, &qk_bev)?; // [B, HW, C]
        let k_bev = linear(&self.attn.k, &qk_bev)?.f_reshape([b * l, c])?;
        let v_bev = linear(&self.attn.v, &bn)?.f_reshape([b * l, c])?;

        // Keys and values of the pieces, projected once per piece; one table with the
        // cells' own, gathered per cell as [own, nearest...].
        let mn = self.norm_map.forward(map_tokens); // [B, S, C]
        let pos = sinusoidal_2d(
            &map.centres,
            c,
            self.min_period,
            self.min_period * POS_PERIOD_SPAN,
        )?;
        let k_map = linear(&self.attn.k, &mn.f_add(&pos)?)?.f_reshape([b * s, c])?;
        let v_map = linear(&self.attn.v, &mn)?.f_reshape([b * s, c])?;
        let k_table = Tensor::f_cat(&[&k_map, &k_bev], 0)?; // [BS + BHW, C]
        let v_table = Tensor::f_cat(&[&v_map, &v_bev], 0)?;
        let dev = bev.device();
        let piece_offset = Tensor::f_arange(b, (Kind::Int64, dev))?
            .f_mul_scalar(s)?
            .f_view([b, 1, 1])?;
        let near = map.nearest.f_clamp(0, s - 1)?.f_add(&piece_offset)?; // [B, HW, K]
        let own = Tensor::f_arange(b * l, (Kind::Int64, dev))?
            .f_add_scalar(b * s)?
            .f_view([b, l, 1])?;
        let idx = Tensor::f_cat(&[&own, &near], 2)?.f_reshape([b * l * (1 + k)])?;
        let keys = k_table.f_index_select(0, &idx)?.f_view([b, l, 1 + k, c])?;
        let values = v_table.f_index_select(0, &idx)?.f_view([b, l, 1 + k, c])?;

        let bev_valid = Tensor::f_ones([b, l, 1], (Kind::Bool, dev))?;
        let key_mask = Tensor::f_cat(&[&bev_valid, &map.nearest_mask], 2)?; // [B, HW, 1 + K]
        let o = attend_one(&q, &keys, &values, heads, Some(&key_mask))?; // [B, HW, C]
        let o = linear(&self.attn.out, &o)?;
        let has_map = map.nearest_mask.f_any_dim(-1, true)?; // [B, HW, 1]
        let y = bl.f_add(&o.f_masked_fill(&has_map.f_logical_not()?, 0.0)?)?;
        Ok(y.f_view([b, h, w, c])?
            .f_permute([0, 3, 1, 2])?
            .f_contiguous()?) // [B, C, H, W]
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;

    /// A 10 x 16 grid of 2 m cells: x in [-16, 16), y in [-10, 10).
    fn small_grid() -> GridConfig {
        GridConfig {
            x_min_m: -16.0,
            x_max_m: 16.0,
            y_min_m: -10.0,
            y_max_m: 10.0,
            z_min_m: -3.0,
            z_max_m: 1.0,
            voxel_m: 1.0,
            feature_stride: 2,
        }
    }

    fn map_cfg() -> MapConfig {
        MapConfig {
            enabled: true,
            points_per_polyline: 10,
            nearest: 3,
            max_distance_m: 6.0,
            hidden: 16,
            layers: 1,
            heads: 2,
            bev_heads: 2,
        }
    }

    /// A straight line along x at height `y`, `n` points 1 m apart from `x0`.
    fn line(lane: u8, x0: f64, y: f64, n: usize) -> MapPolyline {
        (lane, (0..n).map(|i| [x0 + i as f64, y]).collect())
    }

    #[test]
    fn pieces_are_cut_padded_and_attributed_as_documented() {
        // 15 points -> pieces 0..=9 and 9..=14 (6 points, padded to 10).
        let m = MapInput::build(
            &[line(1, -5.0, 2.0, 15)],
            (0.0, 0.0, 0.0),
            &small_grid(),
            &map_cfg(),
        )
        .unwrap();
        assert_eq!(m.pieces.size(), vec![2, 10, 7]);
        let p = |s: i64, k: i64, a: i64| m.pieces.double_value(&[s, k, a]);
        // x normalised by the half extent 16, y by 10.
        assert!((p(0, 0, 0) - (-5.0 / 16.0)).abs() < 1e-6);
        assert!((p(0, 0, 1) - 0.2).abs() < 1e-6);
        assert_eq!((p(0, 0, 2), p(0, 0, 3), p(0, 0, 4)), (1.0, 0.0, 1.0));
        // The first waypoint's previous point is itself; later ones the one before.
        assert!((p(0, 0, 5) - p(0, 0, 0)).abs() < 1e-7);
        assert!((p(0, 3, 5) - p(0, 2, 0)).abs() < 1e-7);
        // Second piece starts at the first's end point and its previous point is point 8.
        assert!((p(1, 0, 0) - p(0, 9, 0)).abs() < 1e-7);
        assert!((p(1, 0, 5) - p(0, 8, 0)).abs() < 1e-7);
        // Padding repeats the last real waypoint (point 14) exactly.
        let last = m.pieces.get(1).get(5);
        for k in 6..10 {
            assert_eq!(
                (m.pieces.get(1).get(k) - &last)
                    .abs()
                    .max()
                    .double_value(&[]),
                0.0
            );
        }
        assert!((p(1, 5, 0) - 9.0 / 16.0).abs() < 1e-6);
        assert_eq!((p(1, 5, 2), p(1, 5, 3)), (1.0, 0.0)); // end: direction of the last segment
                                                          // Centroids in metres.
        assert!((m.centres.double_value(&[0, 0]) - (-0.5)).abs() < 1e-6);
        assert!((m.centres.double_value(&[1, 0]) - 6.5).abs() < 1e-6);
    }

    #[test]
    fn sparse_polylines_are_resampled_and_transformed_into_the_ego_frame() {
        // Two points 4 m apart along map y; the map frame is turned -90 degrees and
        // shifted for the ego: p_e = R(-90) p_m + (1, 2) = (p_y + 1, -p_x + 2).
        let poly = vec![(5u8, vec![[0.0, 0.0], [0.0, 4.0]])];
        let m = MapInput::build(
            &poly,
            (1.0, 2.0, -std::f64::consts::FRAC_PI_2),
            &small_grid(),
            &map_cfg(),
        )
        .unwrap();
        assert_eq!(m.pieces.size(), vec![1, 10, 7]);
        // 5 waypoints (1 m apart) from (1, 2) to (5, 2), then padding.
        let xs: Vec<f64> = (0..10)
            .map(|k| m.pieces.double_value(&[0, k, 0]) * 16.0)
            .collect();
        let want = [1.0, 2.0, 3.0, 4.0, 5.0, 5.0, 5.0, 5.0, 5.0, 5.0];
        for (a, b) in xs.iter().zip(want) {
            assert!((a - b).abs() < 1e-5, "{xs:?}");
        }
        assert!((m.pieces.double_value(&[0, 0, 1]) * 10.0 - 2.0).abs() < 1e-5);
        assert_eq!(m.pieces.double_value(&[0, 0, 4]), 5.0);
    }

    #[test]
    fn nearest_pieces_match_brute_force() {
        let grid = small_grid();
        let cfg = map_cfg();
        let polys = vec![
            line(1, -20.0, 0.0, 40),
            line(2, -10.0, 5.0, 12),
            line(5, 3.0, -7.0, 30),
            (
                6,
                vec![
                    [-3.0, -3.0],
                    [-3.0, 3.0],
                    [3.0, 3.0],
                    [3.0, -3.0],
                    [-3.0, -3.0],
                ],
            ),
            line(3, 40.0, 40.0, 5), // far away: dropped
        ];
        let m = MapInput::build(&polys, (0.5, -0.25, 0.1), &grid, &cfg).unwrap();
        // Brute force over all pieces near the grid.
        let cells = CellGrid::new(&grid).unwrap();
        let pieces =
            Pieces::build(&polys, (0.5, -0.25, 0.1), &cells, 10, cfg.max_distance_m).unwrap();
        assert!(pieces.centres.iter().all(|c| c[0] < 30.0));
        assert!(m.num_pieces() <= pieces.len() as i64 && m.num_pieces() > 10);
        // The kept pieces' waypoints, back in metres.
        let kept: Vec<Vec<[f64; 2]>> = (0..m.num_pieces())
            .map(|s| {
                (0..10)
                    .map(|k| {
                        let x = m.pieces.double_value(&[s, k, 0]) * cells.half[0] + cells.centre[0];
                        let y = m.pieces.double_value(&[s, k, 1]) * cells.half[1] + cells.centre[1];
                        [x, y]
                    })
                    .collect()
            })
            .collect();
        let mut checked = 0;
        for r in 0..cells.rows {
            for c in 0..cells.cols {
                let p = cells.cell_centre(r, c);
                let mut d: Vec<f64> = (0..pieces.len())
                    .map(|s| polyline_dist2(p, pieces.points(s)))
                    .filter(|d| *d <= 36.0)
                    .collect();
                d.sort_by(f64::total_cmp);
                let cell = (r * cells.cols + c) as i64;
                for slot in 0..3 {
                    let valid = bool::try_from(m.nearest_mask.get(cell).get(slot)).unwrap();
                    assert_eq!(valid, slot < d.len() as i64, "cell ({r}, {c}) slot {slot}");
                    if valid {
                        let got = m.nearest.int64_value(&[cell, slot]) as usize;
                        // Same distance (ties may swap indices).
                        let dg = polyline_dist2(p, &kept[got]);
                        // (The kept waypoints went through f32.)
                        assert!(
                            (dg - d[slot as usize]).abs() < 1e-3,
                            "cell ({r}, {c}) slot {slot}"
                        );
                        checked += 1;
                    }
                }
            }
        }
        assert!(checked > 200);
    }

    fn modules(c: i64) -> (nn::VarStore, MapEncoder, MapBevAttention) {
        tch::manual_seed(11);
        let vs = nn::VarStore::new(Device::Cpu);
        let enc = MapEncoder::new(vs.root() / "map_encoder", &map_cfg(), c).unwrap();
        let att =
            MapBevAttention::new(vs.root() / "map_bev", &map_cfg(), &small_grid(), c).unwrap();
        (vs, enc, att)
    }

    #[test]
    fn without_map_pieces_the_bev_is_unchanged() {
        let (_vs, enc, att) = modules(8);
        let empty = MapInput::build(&[], (0.0, 0.0, 0.0), &small_grid(), &map_cfg()).unwrap();
        assert_eq!(empty.num_pieces(), 0);
        let batch = MapBatch::from_inputs(&[&empty]).unwrap();
        let tokens = enc
            .forward_t(&batch.pieces, &batch.piece_mask, false)
            .unwrap();
        assert_eq!(tokens.size(), vec![1, 0, 8]);
        let bev = Tensor::randn([1, 8, 10, 16], (Kind::Float, Device::Cpu));
        let y = att.forward_t(&bev, &tokens, &batch, false).unwrap();
        assert_eq!((&y - &bev).abs().max().double_value(&[]), 0.0);
        // A map far from the grid: pieces dropped, same result. A map in one corner: cells
        // out of its range are unchanged, the others not.
        let corner = MapInput::build(
            &[line(1, -16.0, -10.0, 4)],
            (0.0, 0.0, 0.0),
            &small_grid(),
            &map_cfg(),
        )
        .unwrap();
        let b2 = MapBatch::from_inputs(&[&corner]).unwrap();
        let t2 = enc.forward_t(&b2.pieces, &b2.piece_mask, false).unwrap();
        let y2 = att.forward_t(&bev, &t2, &b2, false).unwrap();
        let changed = (&y2 - &bev)
            .abs()
            .sum_dim_intlist([0, 1].as_slice(), false, Kind::Float)
            .gt(0.0);
        let has = corner.nearest_mask.any_dim(-1, false).view([10, 16]);
        assert!(bool::try_from(changed.eq_tensor(&has).all()).unwrap());
        assert!(bool::try_from(has.any()).unwrap());
    }

    #[test]
    fn a_cell_depends_only_on_its_own_nearest_pieces() {
        let (_vs, enc, att) = modules(8);
        let polys = vec![line(1, -16.0, -6.0, 33), line(2, -16.0, 6.0, 33)];
        let m = MapInput::build(&polys, (0.0, 0.0, 0.0), &small_grid(), &map_cfg()).unwrap();
        let batch = MapBatch::from_inputs(&[&m]).unwrap();
        let tokens = enc
            .forward_t(&batch.pieces, &batch.piece_mask, false)
            .unwrap();
        let bev = Tensor::randn([1, 8, 10, 16], (Kind::Float, Device::Cpu));
        let y = att.forward_t(&bev, &tokens, &batch, false).unwrap();
        // Perturb the token of piece 0 only.
        let t2 = tokens.copy();
        let _ = t2.get(0).get(0).fill_(3.0);
        let y2 = att.forward_t(&bev, &t2, &batch, false).unwrap();
        let changed = (&y2 - &y)
            .abs()
            .sum_dim_intlist([0, 1].as_slice(), false, Kind::Float)
            .gt(0.0)
            .view([160]);
        let uses = m
            .nearest
            .eq(0)
            .logical_and(&m.nearest_mask)
            .any_dim(-1, false);
        assert!(bool::try_from(changed.eq_tensor(&uses).all()).unwrap());
        assert!(bool::try_from(uses.any()).unwrap());
        // Batches: two scenes with different piece counts give each scene's own result.
        let other =
            MapInput::build(&polys[..1], (0.0, 1.0, 0.0), &small_grid(), &map_cfg()).unwrap();
        let both = MapBatch::from_inputs(&[&m, &other]).unwrap();
        let tb = enc
            .forward_t(&both.pieces, &both.piece_mask, false)
            .unwrap();
        assert!((tb.get(0) - tokens.get(0)).abs().max().double_value(&[]) < 1e-5);
        let yb = att
            .forward_t(&Tensor::cat(&[&bev, &bev], 0), &tb, &both, false)
            .unwrap();
        assert!((yb.get(0) - y.get(0)).abs().max().double_value(&[]) < 1e-5);
        let b1 = MapBatch::from_inputs(&[&other]).unwrap();
        let t1 = enc.forward_t(&b1.pieces, &b1.piece_mask, false).unwrap();
        let y1 = att.forward_t(&bev, &t1, &b1, false).unwrap();
        assert!((yb.get(1) - y1.get(0)).abs().max().double_value(&[]) < 1e-5);
    }

    #[test]
    fn every_parameter_gets_a_finite_gradient() {
        let (vs, enc, att) = modules(8);
        let polys = vec![line(1, -16.0, -6.0, 33), line(5, -16.0, 6.0, 33)];
        let m = MapInput::build(&polys, (0.0, 0.0, 0.0), &small_grid(), &map_cfg()).unwrap();
        let empty = MapInput::build(&[], (0.0, 0.0, 0.0), &small_grid(), &map_cfg()).unwrap();
        let batch = MapBatch::from_inputs(&[&m, &empty]).unwrap();
        let tokens = enc
            .forward_t(&batch.pieces, &batch.piece_mask, true)
            .unwrap();
        let bev = Tensor::randn([2, 8, 10, 16], (Kind::Float, Device::Cpu));
        let y = att.forward_t(&bev, &tokens, &batch, true).unwrap();
        assert_eq!((y.get(1) - bev.get(1)).abs().max().double_value(&[]), 0.0);
        y.sum(Kind::Float).backward();
        for (name, v) in vs.variables() {
            let g = v.grad();
            assert!(g.defined(), "{name} has no gradient");
            assert_eq!(g.isnan().sum(Kind::Int64).int64_value(&[]), 0, "{name}");
        }
    }

    #[test]
    fn shipped_configs_build_and_run() {
        for cfg in [ModelConfig::lite(), ModelConfig::paper()] {
            let vs = nn::VarStore::new(Device::Cpu);
            let c = 16;
            let enc = MapEncoder::new(vs.root() / "e", &cfg.map, c).unwrap();
            let att = MapBevAttention::new(vs.root() / "a", &cfg.map, &cfg.grid, c).unwrap();
            let m = MapInput::build(
                &[line(1, -30.0, 3.0, 60)],
                (0.0, 0.0, 0.0),
                &cfg.grid,
                &cfg.map,
            )
            .unwrap();
            let (h, w) = (cfg.grid.feature_rows(), cfg.grid.feature_cols());
            assert_eq!(m.nearest.size(), vec![h * w, cfg.map.nearest as i64]);
            let batch = MapBatch::from_inputs(&[&m]).unwrap();
            let tokens = enc
                .forward_t(&batch.pieces, &batch.piece_mask, false)
                .unwrap();
            let bev = Tensor::randn([1, c, h, w], (Kind::Float, Device::Cpu));
            let y = att.forward_t(&bev, &tokens, &batch, false).unwrap();
            assert_eq!(y.size(), vec![1, c, h, w]);
            assert_eq!(y.isnan().sum(Kind::Int64).int64_value(&[]), 0);
        }
    }
}
