//! Head outputs to detected objects with trajectories.
//!
//! Per batch element: sigmoid scores of every anchor, those above
//! `post.score_threshold` (strictly), at most `post.max_candidates` of them by score,
//! boxes decoded from their residuals ([`crate::box_coder::decode`]), trajectories
//! made absolute (decoded box centre + the head's relative positions), then rotated
//! NMS ([`crate::nms::nms`], IoU `post.nms_iou`) down to `post.max_detections`;
//! last the kept scores are calibrated (`post.score_calibration`, when set).
//! Boxes with a non-finite value are dropped. The yaw is wrapped to `(-pi, pi]`.
//! Everything is in the frame of the grid the heads ran on (the ego's model frame
//! for `EgoFusion`).

use tch::{Device, Kind, Tensor};
use v2xpnp_vocab::wrap_angle;

use crate::anchors::Anchors;
use crate::box_coder;
use crate::config::PostConfig;
use crate::error::ModelError;
use crate::head::HeadOutput;
use crate::nms::nms;

/// One detected object.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectedObject {
    /// `[x, y, z, l, w, h, yaw]` in the grid frame (m, rad).
    pub box7: [f32; 7],
    /// Sigmoid score in `(score_threshold, 1]`, or its calibration
    /// (`post.score_calibration`, applied after the threshold and NMS).
    pub score: f32,
    /// `T_f` absolute future centres `[x, y]` in the grid frame (m), one per future
    /// step (`head.future_period_secs` apart, the first one period ahead).
    pub trajectory: Vec<[f32; 2]>,
}

/// A tensor's values as `f32` on the CPU, flattened.
fn values(t: &Tensor) -> Result<Vec<f32>, ModelError> {
    let flat = t
        .f_to_device(Device::Cpu)?
        .f_to_kind(Kind::Float)?
        .f_reshape([-1])?;
    Ok(Vec::<f32>::try_from(&flat)?)
}

/// Decodes every batch element.
///
/// # Shapes
///
/// `out`: `cls [B, A, H, W]`, `reg [B, A*7, H, W]`, `traj [B, A, T_f, 2, H, W]`;
/// `anchors`: `A * H * W` -> `B` lists of at most `max_detections` objects, by
/// decreasing score.
///
/// # Errors
///
/// [`ModelError::InvalidInput`] when the outputs and the anchors disagree.
pub fn decode(
    out: &HeadOutput,
    anchors: &Anchors,
    cfg: &PostConfig,
) -> Result<Vec<Vec<DetectedObject>>, ModelError> {
    let (b, a, t, h, w) = out.dims()?;
    if anchors.dims() != (a as usize, h as usize, w as usize) {
        return Err(ModelError::InvalidInput {
            what: "anchors".into(),
            reason: format!(
                "(A, H, W) = {:?}, head outputs have {:?}",
                anchors.dims(),
                (a, h, w)
            ),
        });
    }
    let device = out.cls.device();
    let anchor_flat = anchors.flat(device)?; // [K, 7]
    let scores_all = out.flat_cls()?.f_sigmoid()?; // [B, K]
    let reg_all = out.flat_reg()?; // [B, K, 7]
    let traj_all = out.flat_traj()?; // [B, K, T_f, 2]
    let steps = t as usize;
    let mut result = Vec::with_capacity(b as usize);
    tch::no_grad(|| -> Result<(), ModelError> {
        for bi in 0..b {
            let scores = scores_all.f_get(bi)?; // [K]
            let mut keep = scores
                .f_gt(cfg.score_threshold)?
                .f_nonzero()?
                .f_squeeze_dim(1)?; // [K1]
            let mut kept_scores = scores.f_index_select(0, &keep)?; // [K1]
            let k1 = keep.size()[0];
            let cap = i64::try_from(cfg.max_candidates).unwrap_or(i64::MAX);
            if k1 > cap {
                let (top, idx) = kept_scores.f_topk(cap, 0, true, true)?;
                keep = keep.f_index_select(0, &idx)?;
                kept_scores = top;
            }
            let boxes = box_coder::decode(
                &reg_all.f_get(bi)?.f_index_select(0, &keep)?,
                &anchor_flat.f_index_select(0, &keep)?,
            )?; // [K2, 7]
            let traj = traj_all.f_get(bi)?.f_index_select(0, &keep)?; // [K2, T_f, 2]
            let boxes = values(&boxes)?;
            let traj = values(&traj)?;
            let scores = values(&kept_scores)?;
            let mut cand_boxes = Vec::with_capacity(scores.len());
            let mut cand_scores = Vec::with_capacity(scores.len());
            let mut cand_rows = Vec::with_capacity(scores.len());
            for (i, c) in boxes.chunks_exact(7).enumerate() {
                let bx = [
                    c[0],
                    c[1],
                    c[2],
                    c[3],
                    c[4],
                    c[5],
                    wrap_angle(f64::from(c[6])) as f32,
                ];
                let tr = &traj[i * steps * 2..(i + 1) * steps * 2];
                if bx.iter().chain(tr).all(|v| v.is_finite()) {
                    cand_boxes.push(bx);
                    cand_scores.push(scores[i]);
                    cand_rows.push(i);
                }
            }
            let kept = nms(&cand_boxes, &cand_scores, cfg.nms_iou, cfg.max_detections);
            result.push(
                kept.into_iter()
                    .map(|j| {
                        let bx = cand_boxes[j];
                        let tr = &traj[cand_rows[j] * steps * 2..][..steps * 2];
                        let raw = cand_scores[j];
                        DetectedObject {
                            box7: bx,
                            score: cfg.score_calibration.map_or(raw, |c| c.apply(raw)),
                            trajectory: tr
                                .chunks_exact(2)
                                .map(|p| [bx[0] + p[0], bx[1] + p[1]])
                                .collect(),
                        }
                    })
                    .collect(),
            );
        }
        Ok(())
    })?;
    Ok(result)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::box_coder::encode_box;
    use crate::config::ModelConfig;

    /// The small test network, raw sigmoid scores (lite.yaml's shipped calibration
    /// has its own test below).
    fn small_cfg() -> ModelConfig {
        let mut cfg = ModelConfig::test_small();
        cfg.post.score_calibration = None;
        cfg
    }

    /// Outputs with all scores at logit -10 except the given anchors.
    fn outputs(
        anchors: &Anchors,
        objects: &[(usize, f32, [f32; 7], [f32; 2])],
        steps: i64,
    ) -> HeadOutput {
        let (a, h, w) = anchors.dims();
        let k = a * h * w;
        let mut cls = vec![-10f32; k];
        let mut reg = vec![0f32; k * 7];
        let mut traj = vec![0f32; k * steps as usize * 2];
        for &(idx, logit, gt, step) in objects {
            cls[idx] = logit;
            reg[idx * 7..idx * 7 + 7].copy_from_slice(&encode_box(&gt, &anchors.boxes()[idx]));
            for s in 0..steps as usize {
                traj[(idx * steps as usize + s) * 2] = step[0] * (s + 1) as f32;
                traj[(idx * steps as usize + s) * 2 + 1] = step[1] * (s + 1) as f32;
            }
        }
        let (a, h, w) = (a as i64, h as i64, w as i64);
        HeadOutput {
            cls: Tensor::from_slice(&cls).reshape([1, a, h, w]),
            reg: Tensor::from_slice(&reg)
                .reshape([1, a, h, w, 7])
                .permute([0, 1, 4, 2, 3])
                .reshape([1, a * 7, h, w]),
            traj: Tensor::from_slice(&traj)
                .reshape([1, a, h, w, steps, 2])
                .permute([0, 1, 4, 5, 2, 3])
                .contiguous(),
        }
    }

    #[test]
    fn decode_inverts_encode_and_makes_trajectories_absolute() {
        let cfg = small_cfg();
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let car = [5.3f32, 1.2, -0.9, 4.2, 1.8, 1.6, 0.25];
        let k = anchors.index(0, 4, 2);
        let out = outputs(&anchors, &[(k, 3.0, car, [1.0, 0.5])], 6);
        let dets = decode(&out, &anchors, &cfg.post).unwrap();
        assert_eq!(dets.len(), 1);
        assert_eq!(dets[0].len(), 1);
        let d = &dets[0][0];
        for (x, y) in d.box7.iter().zip(&car) {
            assert!((x - y).abs() < 1e-5, "{:?}", d.box7);
        }
        assert!((d.score - 1.0 / (1.0 + (-3.0f32).exp())).abs() < 1e-6);
        assert_eq!(d.trajectory.len(), 6);
        let last = d.trajectory[5];
        assert!((last[0] - (5.3 + 6.0)).abs() < 1e-5 && (last[1] - (1.2 + 3.0)).abs() < 1e-5);
    }

    #[test]
    fn nms_and_thresholds_apply() {
        let cfg = small_cfg();
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let car = [5.3f32, 1.2, -0.9, 4.2, 1.8, 1.6, 0.25];
        let near = [5.8f32, 1.2, -0.9, 4.2, 1.8, 1.6, 0.25];
        let far = [12.0f32, -6.0, -0.9, 4.0, 1.7, 1.6, 3.0];
        let objs = [
            (anchors.index(0, 4, 2), 1.0, car, [0.0, 0.0]),
            (anchors.index(0, 4, 3), 2.0, near, [0.0, 0.0]),
            (anchors.index(1, 1, 6), 0.5, far, [0.0, 0.0]),
            // Below the 0.2 threshold: sigmoid(-2) = 0.12.
            (
                anchors.index(1, 7, 7),
                -2.0,
                [14.0, 6.0, -1.0, 4.0, 1.7, 1.6, 0.0],
                [0.0, 0.0],
            ),
        ];
        let out = outputs(&anchors, &objs, 6);
        let dets = &decode(&out, &anchors, &cfg.post).unwrap()[0];
        assert_eq!(dets.len(), 2);
        assert!((dets[0].box7[0] - 5.8).abs() < 1e-5);
        assert!((dets[1].box7[0] - 12.0).abs() < 1e-5);
        // Yaw 3.0 stays (inside [-pi, pi)).
        assert!((dets[1].box7[6] - 3.0).abs() < 1e-5);
        let mut post = cfg.post.clone();
        post.max_candidates = 1;
        let dets = &decode(&out, &anchors, &post).unwrap()[0];
        assert_eq!(dets.len(), 1);
        assert!((dets[0].box7[0] - 5.8).abs() < 1e-5);
        post.max_candidates = 100;
        post.max_detections = 1;
        assert_eq!(decode(&out, &anchors, &post).unwrap()[0].len(), 1);
        // Calibration maps the kept scores after the threshold and NMS: the same
        // boxes in the same order, scores sigmoid(2 logit(s) + 1).
        let mut post = cfg.post.clone();
        post.score_calibration = Some(crate::config::ScoreCalibration {
            scale: 2.0,
            shift: 1.0,
        });
        let raw = &decode(&out, &anchors, &cfg.post).unwrap()[0];
        let cal = &decode(&out, &anchors, &post).unwrap()[0];
        assert_eq!(raw.len(), cal.len());
        for (r, c) in raw.iter().zip(cal) {
            assert_eq!(r.box7, c.box7);
            let logit = (r.score / (1.0 - r.score)).ln();
            let want = 1.0 / (1.0 + (-(2.0 * logit + 1.0)).exp());
            assert!((c.score - want).abs() < 1e-5, "{} -> {}", r.score, c.score);
        }
    }

    #[test]
    fn yaw_wraps_and_mismatched_anchors_are_an_error() {
        assert!((wrap_angle(3.0 * std::f64::consts::PI).abs() - std::f64::consts::PI).abs() < 1e-9);
        assert!((wrap_angle(-0.5) + 0.5).abs() < 1e-12);
        let cfg = small_cfg();
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let lite = ModelConfig::lite();
        let other = Anchors::new(&lite.anchors, &lite.grid);
        let out = outputs(&anchors, &[], 6);
        assert!(decode(&out, &other, &cfg.post).is_err());
        assert!(decode(&out, &anchors, &cfg.post).unwrap()[0].is_empty());
    }
}
