//! Anchor target assignment for one sample (OpenCOOD / SECOND style), on the CPU.
//!
//! For every anchor, its BEV rotated IoU with every ground-truth box
//! (`v2xpnp_eval::iou::iou`) is computed, but only for the pairs that can overlap:
//! an anchor and a box can only intersect when their centres are closer than the sum
//! of their half diagonals, so for each box only the cells within that radius are
//! visited (exact, and a few hundred IoUs per box instead of `A * H * W`).
//!
//! Labels (anchor-index order of [`crate::anchors`]):
//! - `1` (positive): best IoU `>= pos_iou`, or the anchor(s) with the highest IoU of
//!   some box (ties all count; only when that IoU is above 0), matched to that box;
//! - `0` (negative): best IoU `< neg_iou` (anchors far from every box included);
//! - `-1` (ignored): in between.
//!
//! With `center_radius_m` set, a box also makes positive the anchors of every cell
//! whose centre lies within that distance of the box centre (always including the
//! cell that holds the centre) whose rotation is the closest to the box heading
//! modulo 180 degrees (both rotations when they are within 0.15 rad of each other's
//! distance); an anchor claimed by two boxes goes to the one with the nearer centre.
//!
//! Boxes that are not proper (non-finite or non-positive size) are ignored.
//!
//! For positives: `reg` is [`crate::box_coder::encode_box`] of the matched box on the
//! anchor; `traj[t]` is the box's future centre at step `t + 1` minus its current
//! centre (metres, same frame as the boxes: the agent's or ego's grid frame), and
//! `traj_valid[t]` its validity (false where the future is unknown or non-finite).
//! Everything else is zero / false; `matched_gt` is -1 for non-positives.

use tch::{Device, Kind, Tensor};
use v2xpnp_eval::iou::{iou, Box2};

use crate::anchors::Anchors;
use crate::box_coder::encode_box;
use crate::config::AnchorConfig;
use crate::error::ModelError;

/// Training targets.
///
/// # Shapes
///
/// Per sample ([`assign`]) with `K = A * H * W` anchors; [`Targets::stack`] adds a
/// leading `B`:
/// - `labels`: `[K]` `i64` in `{1, 0, -1}`
/// - `reg`: `[K, 7]` `f32`
/// - `traj`: `[K, T_f, 2]` `f32`
/// - `traj_valid`: `[K, T_f]` `bool`
/// - `matched_gt`: `[K]` `i64`, the box of each positive, -1 elsewhere
#[derive(Debug)]
pub struct Targets {
    /// `[K]` or `[B, K]`: 1 positive, 0 negative, -1 ignored.
    pub labels: Tensor,
    /// `[K, 7]` or `[B, K, 7]`: box residuals of positives.
    pub reg: Tensor,
    /// `[K, T_f, 2]` or `[B, K, T_f, 2]`: future centres minus the current centre.
    pub traj: Tensor,
    /// `[K, T_f]` or `[B, K, T_f]`: which future steps are known.
    pub traj_valid: Tensor,
    /// `[K]` or `[B, K]`: index of the matched box, -1 for non-positives.
    pub matched_gt: Tensor,
}

impl Targets {
    /// Stacks per-sample targets into a batch.
    ///
    /// # Shapes
    ///
    /// `B` targets of `[K, ...]` -> `[B, K, ...]`.
    pub fn stack(samples: &[Targets]) -> Result<Targets, ModelError> {
        let pick = |f: fn(&Targets) -> &Tensor| -> Result<Tensor, ModelError> {
            let ts: Vec<&Tensor> = samples.iter().map(f).collect();
            Ok(Tensor::f_stack(&ts, 0)?)
        };
        Ok(Targets {
            labels: pick(|t| &t.labels)?,
            reg: pick(|t| &t.reg)?,
            traj: pick(|t| &t.traj)?,
            traj_valid: pick(|t| &t.traj_valid)?,
            matched_gt: pick(|t| &t.matched_gt)?,
        })
    }

    /// The same targets on `device`.
    pub fn to_device(&self, device: Device) -> Result<Targets, ModelError> {
        Ok(Targets {
            labels: self.labels.f_to_device(device)?,
            reg: self.reg.f_to_device(device)?,
            traj: self.traj.f_to_device(device)?,
            traj_valid: self.traj_valid.f_to_device(device)?,
            matched_gt: self.matched_gt.f_to_device(device)?,
        })
    }

    /// Number of positive anchors (over the batch).
    pub fn num_positive(&self) -> i64 {
        self.labels.eq(1).sum(Kind::Int64).int64_value(&[])
    }
}

/// A tensor's values as `f32` on the CPU, flattened.
fn values(t: &Tensor) -> Result<Vec<f32>, ModelError> {
    let flat = t
        .f_to_device(Device::Cpu)?
        .f_to_kind(Kind::Float)?
        .f_reshape([-1])?;
    Ok(Vec::<f32>::try_from(&flat)?)
}

/// Assigns targets to every anchor for one sample.
///
/// # Shapes
///
/// `gt_boxes [M, 7]` (`[x, y, z, l, w, h, yaw]` in the grid frame), `gt_futures
/// [M, T_f, 2]` (absolute future centres, same frame), `gt_future_valid [M, T_f]`
/// (bool or 0/1) -> [`Targets`] of `K = A * H * W` anchors, on the CPU.
///
/// # Errors
///
/// [`ModelError::InvalidInput`] when the three inputs disagree in shape.
pub fn assign(
    anchors: &Anchors,
    gt_boxes: &Tensor,
    gt_futures: &Tensor,
    gt_future_valid: &Tensor,
    cfg: &AnchorConfig,
) -> Result<Targets, ModelError> {
    let bs = gt_boxes.size();
    let fs = gt_futures.size();
    let m = bs.first().copied().unwrap_or(-1);
    if bs.len() != 2
        || bs[1] != 7
        || fs.len() != 3
        || fs[0] != m
        || fs[2] != 2
        || gt_future_valid.size() != [m, fs[1]]
    {
        return Err(ModelError::InvalidInput {
            what: "ground truth".into(),
            reason: format!(
                "gt_boxes {bs:?}, gt_futures {fs:?}, gt_future_valid {:?}; expected [M, 7], [M, T_f, 2], [M, T_f]",
                gt_future_valid.size()
            ),
        });
    }
    let (m, steps) = (m as usize, fs[1] as usize);
    let boxes = values(gt_boxes)?;
    let futures = values(gt_futures)?;
    let valid = values(gt_future_valid)?;
    let gt: Vec<[f32; 7]> = boxes
        .chunks_exact(7)
        .map(|c| [c[0], c[1], c[2], c[3], c[4], c[5], c[6]])
        .collect();

    let k_total = anchors.len();
    let (a_n, rows, cols) = anchors.dims();
    let (x0, y0) = anchors.origin();
    let res = anchors.res_m();
    let mut best_iou = vec![0f64; k_total];
    let mut best_gt = vec![-1i64; k_total];
    let mut forced: Vec<(usize, usize)> = Vec::new();
    let mut pairs: Vec<(usize, f64)> = Vec::new();
    for (j, g) in gt.iter().enumerate() {
        let gb = Box2::new(
            [f64::from(g[0]), f64::from(g[1])],
            f64::from(g[3]),
            f64::from(g[4]),
            f64::from(g[6]),
        );
        if !(gb.is_proper() && g[5].is_finite() && g[5] > 0.0 && g[2].is_finite()) {
            continue;
        }
        // Cells whose centre lies within the overlap radius of the box centre.
        let radius = 0.5 * gb.length.hypot(gb.width) + anchors.max_half_diagonal();
        let cell_range = |centre: f64, origin: f64, n: usize| {
            let lo = ((centre - radius - origin) / res - 0.5).floor().max(0.0);
            let hi = ((centre + radius - origin) / res - 0.5)
                .ceil()
                .min(n as f64 - 1.0);
            (lo as usize, hi)
        };
        let (c_lo, c_hi) = cell_range(gb.center_xy[0], x0, cols);
        let (r_lo, r_hi) = cell_range(gb.center_xy[1], y0, rows);
        if c_hi < 0.0 || r_hi < 0.0 {
            continue;
        }
        pairs.clear();
        for r in r_lo..=(r_hi as usize) {
            for c in c_lo..=(c_hi as usize) {
                for a in 0..a_n {
                    let k = anchors.index(a, r, c);
                    let v = iou(&anchors.bev(k), &gb);
                    if v > 0.0 {
                        pairs.push((k, v));
                    }
                }
            }
        }
        let gt_best = pairs.iter().map(|p| p.1).fold(0.0, f64::max);
        for &(k, v) in &pairs {
            if v > best_iou[k] {
                best_iou[k] = v;
                best_gt[k] = j as i64;
            }
            if gt_best > 0.0 && v == gt_best {
                forced.push((k, j));
            }
        }
    }

    let mut labels = vec![0i64; k_total];
    let mut matched = vec![-1i64; k_total];
    for k in 0..k_total {
        let v = best_iou[k];
        if v >= cfg.pos_iou {
            labels[k] = 1;
            matched[k] = best_gt[k];
        } else if v >= cfg.neg_iou {
            labels[k] = -1;
        }
    }
    for &(k, j) in &forced {
        labels[k] = 1;
        matched[k] = j as i64;
    }
    if let Some(radius) = cfg.center_radius_m {
        for (k, j) in center_positives(anchors, &gt, radius, &cfg.rotations_deg, cfg.sizes.len()) {
            labels[k] = 1;
            matched[k] = j as i64;
        }
    }

    let mut reg = vec![0f32; k_total * 7];
    let mut traj = vec![0f32; k_total * steps * 2];
    let mut traj_valid = vec![false; k_total * steps];
    let anchor_boxes = anchors.boxes();
    for k in 0..k_total {
        let Ok(j) = usize::try_from(matched[k]) else {
            continue;
        };
        let g = &gt[j];
        reg[k * 7..k * 7 + 7].copy_from_slice(&encode_box(g, &anchor_boxes[k]));
        for t in 0..steps {
            let fx = futures[(j * steps + t) * 2];
            let fy = futures[(j * steps + t) * 2 + 1];
            if valid[j * steps + t] != 0.0 && fx.is_finite() && fy.is_finite() {
                traj[(k * steps + t) * 2] = fx - g[0];
                traj[(k * steps + t) * 2 + 1] = fy - g[1];
                traj_valid[k * steps + t] = true;
            }
        }
    }
    debug_assert_eq!(m, gt.len());
    let k = k_total as i64;
    let t = steps as i64;
    Ok(Targets {
        labels: Tensor::f_from_slice(&labels)?,
        reg: Tensor::f_from_slice(&reg)?.f_reshape([k, 7])?,
        traj: Tensor::f_from_slice(&traj)?.f_reshape([k, t, 2])?,
        traj_valid: Tensor::f_from_slice(&traj_valid)?.f_reshape([k, t])?,
        matched_gt: Tensor::f_from_slice(&matched)?,
    })
}

/// `|a|` of an angle folded to `[-pi/2, pi/2)`: how far a heading is from an anchor
/// rotation when a box and its 180-degree turn are the same box.
fn half_turn_distance(a: f64) -> f64 {
    let pi = std::f64::consts::PI;
    ((a + pi / 2.0).rem_euclid(pi) - pi / 2.0).abs()
}

/// The centre rule of [`assign`]: `(anchor, box)` pairs, each anchor once (the box
/// with the nearer centre wins).
fn center_positives(
    anchors: &Anchors,
    gt: &[[f32; 7]],
    radius: f64,
    rotations_deg: &[f64],
    sizes: usize,
) -> Vec<(usize, usize)> {
    let (_, rows, cols) = anchors.dims();
    let (x0, y0) = anchors.origin();
    let res = anchors.res_m();
    let rotations: Vec<f64> = rotations_deg.iter().map(|r| r.to_radians()).collect();
    let mut claim: std::collections::HashMap<usize, (f64, usize)> =
        std::collections::HashMap::new();
    for (j, g) in gt.iter().enumerate() {
        let (cx, cy, yaw) = (f64::from(g[0]), f64::from(g[1]), f64::from(g[6]));
        let proper = g.iter().all(|v| v.is_finite()) && g[3] > 0.0 && g[4] > 0.0 && g[5] > 0.0;
        if !proper {
            continue;
        }
        let home = (((cx - x0) / res).floor(), ((cy - y0) / res).floor());
        let dist: Vec<f64> = rotations
            .iter()
            .map(|r| half_turn_distance(yaw - r))
            .collect();
        let best = dist.iter().copied().fold(f64::INFINITY, f64::min);
        let reach = (radius / res).ceil() + 1.0;
        let (c_lo, c_hi) = (
            (home.0 - reach).max(0.0),
            (home.0 + reach).min(cols as f64 - 1.0),
        );
        let (r_lo, r_hi) = (
            (home.1 - reach).max(0.0),
            (home.1 + reach).min(rows as f64 - 1.0),
        );
        if c_hi < c_lo || r_hi < r_lo {
            continue;
        }
        for r in (r_lo as usize)..=(r_hi as usize) {
            for c in (c_lo as usize)..=(c_hi as usize) {
                let (px, py) = (x0 + (c as f64 + 0.5) * res, y0 + (r as f64 + 0.5) * res);
                let d = (px - cx).hypot(py - cy);
                let is_home = (c as f64, r as f64) == home;
                if d > radius && !is_home {
                    continue;
                }
                for s in 0..sizes {
                    for (ri, dr) in dist.iter().enumerate() {
                        if *dr > best + 0.15 {
                            continue;
                        }
                        let k = anchors.index(s * rotations.len() + ri, r, c);
                        let e = claim.entry(k).or_insert((d, j));
                        if d < e.0 {
                            *e = (d, j);
                        }
                    }
                }
            }
        }
    }
    let mut out: Vec<(usize, usize)> = claim.into_iter().map(|(k, (_, j))| (k, j)).collect();
    out.sort_unstable();
    out
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::config::ModelConfig;

    /// A 10 x 8 feature grid of 1 m cells: x in [0, 10), y in [-4, 4); the IoU rule
    /// alone (tests of the centre rule set `center_radius_m` themselves).
    fn setup() -> (Anchors, AnchorConfig) {
        let mut cfg = ModelConfig::lite();
        cfg.grid.x_min_m = 0.0;
        cfg.grid.x_max_m = 10.0;
        cfg.grid.y_min_m = -4.0;
        cfg.grid.y_max_m = 4.0;
        cfg.grid.voxel_m = 0.5;
        cfg.anchors.center_radius_m = None;
        (Anchors::new(&cfg.anchors, &cfg.grid), cfg.anchors)
    }

    fn gt(boxes: &[[f32; 7]], futures: &[[f32; 2]], valid: &[bool]) -> (Tensor, Tensor, Tensor) {
        let m = boxes.len() as i64;
        let t = futures.len() as i64 / m.max(1);
        (
            Tensor::from_slice(boxes.as_flattened()).reshape([m, 7]),
            Tensor::from_slice(futures.as_flattened()).reshape([m, t, 2]),
            Tensor::from_slice(valid).reshape([m, t]),
        )
    }

    #[test]
    fn a_box_on_an_anchor_is_positive_with_exact_targets() {
        let (anchors, cfg) = setup();
        // Exactly anchor 0 of cell (row 4, col 5): centre (5.5, 0.5), yaw 0.
        let b = [5.5f32, 0.5, -1.0, 3.9, 1.6, 1.56, 0.0];
        let (boxes, fut, val) = gt(
            &[b],
            &[[6.5, 0.5], [7.5, 1.0], [9.0, 9.0]],
            &[true, true, false],
        );
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        let k = anchors.index(0, 4, 5) as i64;
        assert_eq!(t.labels.int64_value(&[k]), 1);
        assert_eq!(t.matched_gt.int64_value(&[k]), 0);
        assert!(t.reg.get(k).abs().max().double_value(&[]) < 1e-6);
        let traj: Vec<f32> = Vec::try_from(&t.traj.get(k).reshape([-1])).unwrap();
        assert_eq!(traj, vec![1.0, 0.0, 2.0, 0.5, 0.0, 0.0]);
        let v: Vec<bool> = Vec::try_from(&t.traj_valid.get(k)).unwrap();
        assert_eq!(v, vec![true, true, false]);
        // The 90-degree anchor of the same cell overlaps (IoU 1.6^2 / (2 * 6.24 - 2.56)
        // = 0.26 < 0.45): negative.
        let k90 = anchors.index(1, 4, 5) as i64;
        assert_eq!(t.labels.int64_value(&[k90]), 0);
        // Neighbours along x at 1 m: IoU (2.9 * 1.6) / (2 * 6.24 - 4.64) = 0.59: ignored.
        let kn = anchors.index(0, 4, 6) as i64;
        assert_eq!(t.labels.int64_value(&[kn]), -1);
        // Far anchors are negatives, and non-positives have no targets.
        let far = anchors.index(0, 0, 0) as i64;
        assert_eq!(t.labels.int64_value(&[far]), 0);
        assert_eq!(t.matched_gt.int64_value(&[kn]), -1);
        assert_eq!(t.traj_valid.get(kn).any().int64_value(&[]), 0);
        assert_eq!(t.labels.size(), vec![anchors.len() as i64]);
        assert_eq!(t.traj.size(), vec![anchors.len() as i64, 3, 2]);
        assert_eq!(t.num_positive(), 1);
    }

    #[test]
    fn every_box_gets_its_best_anchor_even_below_pos_iou() {
        let (anchors, cfg) = setup();
        // A pedestrian-sized box: IoU with any vehicle anchor is far below 0.6.
        let b = [2.3f32, -1.2, -1.0, 0.8, 0.6, 1.7, 0.3];
        let (boxes, fut, val) = gt(&[b], &[[2.3, -1.2]], &[true]);
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        // The box lies inside several anchors, all with the same IoU 0.48 / 6.24: the
        // tie makes every one of them positive.
        let pos = t.labels.eq(1).nonzero().squeeze_dim(1);
        let n = pos.size()[0];
        assert!(n >= 1);
        assert_eq!(t.labels.eq(-1).sum(Kind::Int64).int64_value(&[]), 0);
        for i in 0..n {
            let k = pos.int64_value(&[i]);
            assert_eq!(t.matched_gt.int64_value(&[k]), 0);
            // Its residuals decode back to the box.
            let d: Vec<f32> = Vec::try_from(&t.reg.get(k)).unwrap();
            let back = crate::box_coder::decode_box(
                &<[f32; 7]>::try_from(d).unwrap(),
                &anchors.boxes()[k as usize],
            );
            for (x, y) in back.iter().zip(&b) {
                assert!((x - y).abs() < 1e-5, "{back:?}");
            }
        }
        // A box that no anchor fully contains has a single best anchor.
        let c = [5.5f32, 0.5, -1.0, 3.9, 1.2, 1.56, 0.0];
        let (boxes, fut, val) = gt(&[c], &[[0.0, 0.0]], &[true]);
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        assert_eq!(t.num_positive(), 1);
        assert_eq!(t.labels.int64_value(&[anchors.index(0, 4, 5) as i64]), 1);
    }

    #[test]
    fn two_boxes_and_an_improper_one() {
        let (anchors, cfg) = setup();
        let a = [5.5f32, 0.5, -1.0, 3.9, 1.6, 1.56, 0.0];
        let b = [
            2.5f32,
            -2.5,
            -1.0,
            3.9,
            1.6,
            1.56,
            std::f32::consts::FRAC_PI_2 + 0.01,
        ];
        let bad = [8.0f32, 3.0, -1.0, 0.0, 1.6, 1.56, 0.0];
        let (boxes, fut, val) = gt(&[a, b, bad], &[[0.0, 0.0]; 3], &[true, false, true]);
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        let ka = anchors.index(0, 4, 5) as i64;
        let kb = anchors.index(1, 1, 2) as i64;
        assert_eq!(t.matched_gt.int64_value(&[ka]), 0);
        assert_eq!(t.matched_gt.int64_value(&[kb]), 1);
        // Box b's future is invalid; a's is valid.
        assert!(t.traj_valid.get(ka).all().int64_value(&[]) != 0);
        assert!(t.traj_valid.get(kb).any().int64_value(&[]) == 0);
        // Nothing is matched to the degenerate box.
        assert_eq!(t.matched_gt.eq(2).sum(Kind::Int64).int64_value(&[]), 0);
        let batch =
            Targets::stack(&[t, assign(&anchors, &boxes, &fut, &val, &cfg).unwrap()]).unwrap();
        assert_eq!(batch.labels.size(), vec![2, anchors.len() as i64]);
        assert_eq!(batch.traj_valid.size(), vec![2, anchors.len() as i64, 1]);
    }

    #[test]
    fn no_boxes_means_all_negative_and_bad_shapes_are_errors() {
        let (anchors, cfg) = setup();
        let boxes = Tensor::zeros([0, 7], (Kind::Float, Device::Cpu));
        let fut = Tensor::zeros([0, 6, 2], (Kind::Float, Device::Cpu));
        let val = Tensor::zeros([0, 6], (Kind::Bool, Device::Cpu));
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        assert_eq!(t.labels.abs().sum(Kind::Int64).int64_value(&[]), 0);
        assert_eq!(t.traj.size(), vec![anchors.len() as i64, 6, 2]);
        let val5 = Tensor::zeros([0, 5], (Kind::Bool, Device::Cpu));
        assert!(assign(&anchors, &boxes, &fut, &val5, &cfg).is_err());
    }

    #[test]
    fn boxes_outside_the_grid_are_skipped_and_edges_work() {
        let (anchors, cfg) = setup();
        let out = [50.0f32, 50.0, -1.0, 3.9, 1.6, 1.56, 0.0];
        let edge = [0.5f32, -3.5, -1.0, 3.9, 1.6, 1.56, 0.0];
        let (boxes, fut, val) = gt(&[out, edge], &[[0.0, 0.0]; 2], &[true, true]);
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        assert_eq!(t.matched_gt.eq(0).sum(Kind::Int64).int64_value(&[]), 0);
        assert_eq!(
            t.matched_gt.int64_value(&[anchors.index(0, 0, 0) as i64]),
            1
        );
    }

    #[test]
    fn the_centre_rule_gives_a_long_or_turned_box_several_positives() {
        let (anchors, mut cfg) = setup();
        // A bus of 12 m at 45 degrees centred on a cell corner: the IoU rule finds
        // only its forced best anchor(s).
        let bus = [
            5.0f32,
            0.0,
            -1.0,
            12.0,
            2.5,
            3.0,
            std::f32::consts::FRAC_PI_4,
        ];
        let (boxes, fut, val) = gt(&[bus], &[[0.0, 0.0]], &[true]);
        let by_iou = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        cfg.center_radius_m = Some(0.8);
        let by_centre = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        // 1 m cells: the four cells around (5, 0), both rotations (45 degrees is as
        // far from 0 as from 90), all matched to the bus.
        assert!(by_centre.num_positive() >= 8);
        assert!(by_centre.num_positive() > by_iou.num_positive());
        for (r, c) in [(3, 4), (3, 5), (4, 4), (4, 5)] {
            for a in 0..2 {
                let k = anchors.index(a, r, c) as i64;
                assert_eq!(
                    by_centre.labels.int64_value(&[k]),
                    1,
                    "cell {r},{c} anchor {a}"
                );
                assert_eq!(by_centre.matched_gt.int64_value(&[k]), 0);
            }
        }
        // A car heading along x (or against it) takes the 0-degree anchors only, and a
        // radius of 0 still keeps the cell holding its centre.
        cfg.center_radius_m = Some(0.0);
        let car = [5.5f32, 0.5, -1.0, 3.9, 1.6, 1.56, std::f32::consts::PI];
        let (boxes, fut, val) = gt(&[car], &[[0.0, 0.0]], &[true]);
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        assert_eq!(t.labels.int64_value(&[anchors.index(0, 4, 5) as i64]), 1);
        assert_eq!(t.labels.int64_value(&[anchors.index(1, 4, 5) as i64]), 0);
    }

    #[test]
    fn with_two_boxes_the_nearer_centre_wins_an_anchor() {
        let (anchors, mut cfg) = setup();
        cfg.center_radius_m = Some(1.6);
        let a = [4.6f32, 0.5, -1.0, 3.9, 1.6, 1.56, 0.0];
        let b = [6.4f32, 0.5, -1.0, 3.9, 1.6, 1.56, 0.0];
        let (boxes, fut, val) = gt(&[a, b], &[[0.0, 0.0]; 2], &[true, true]);
        let t = assign(&anchors, &boxes, &fut, &val, &cfg).unwrap();
        // Cell (4, 4) has its centre at (4.5, 0.5): nearer a; (4, 6) at (6.5, 0.5): b.
        assert_eq!(
            t.matched_gt.int64_value(&[anchors.index(0, 4, 4) as i64]),
            0
        );
        assert_eq!(
            t.matched_gt.int64_value(&[anchors.index(0, 4, 6) as i64]),
            1
        );
    }

    #[test]
    fn half_turn_distance_folds_headings() {
        let pi = std::f64::consts::PI;
        assert!(half_turn_distance(0.0).abs() < 1e-12);
        assert!(half_turn_distance(pi).abs() < 1e-12);
        assert!((half_turn_distance(pi / 2.0 - 0.1) - (pi / 2.0 - 0.1)).abs() < 1e-12);
        assert!((half_turn_distance(-0.3) - 0.3).abs() < 1e-12);
    }
}
