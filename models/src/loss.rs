//! The multi-task loss of the paper (supplementary "Loss Function"), as OpenCOOD's
//! `PointPillarLoss` computes the perception part.
//!
//! - Classification: sigmoid focal loss (`focal_alpha`, `focal_gamma`) over positive
//!   and negative anchors (weight 1 each, ignored anchors 0), each sample's sum
//!   divided by its number of positives (at least 1), averaged over the batch.
//! - Regression: smooth L1 (`smooth_l1_beta`) on the 7 residuals of positive anchors,
//!   the yaw compared as `sin(pred - target)` (SECOND's `add_sin_difference`: the
//!   prediction's yaw channel becomes `sin(p) cos(t)`, the target's `cos(p) sin(t)`),
//!   summed over the 7, normalised like the classification.
//! - Prediction (`L_pred`): for each positive anchor with at least one valid future
//!   step, the mean over its valid steps of `||mu_t - x_t||^2` (predicted minus target
//!   position relative to the box centre, metres), then the mean over those anchors
//!   in the batch (`1 / N_det` of the paper's formula).
//!
//! `total = cls_weight * cls + reg_weight * reg + pred_weight * pred_weight_scale *
//! pred`; `pred_weight_scale` is the dynamic weighting of the multi-agent stages
//! (1 elsewhere). [`LossTerms`] holds the unweighted terms and the weighted total.

use tch::{Kind, Tensor};

use crate::config::LossConfig;
use crate::error::ModelError;
use crate::head::HeadOutput;
use crate::targets::Targets;

/// Scalar loss terms (0-dim `f32` tensors, attached to the graph).
#[derive(Debug)]
pub struct LossTerms {
    /// Focal classification loss (unweighted).
    pub cls: Tensor,
    /// Smooth L1 box regression loss (unweighted).
    pub reg: Tensor,
    /// L2 trajectory loss (unweighted).
    pub pred: Tensor,
    /// The weighted sum to back-propagate.
    pub total: Tensor,
}

/// The loss with its weights.
#[derive(Debug, Clone)]
pub struct Loss {
    cfg: LossConfig,
}

/// Elementwise sigmoid focal loss of `logits` against `targets` in `{0, 1}`.
///
/// # Shapes
///
/// `logits [...]`, `targets [...]` (same) -> `[...]`.
pub fn sigmoid_focal_loss(
    logits: &Tensor,
    targets: &Tensor,
    alpha: f64,
    gamma: f64,
) -> Result<Tensor, ModelError> {
    let p = logits.f_sigmoid()?;
    let one_minus_t = targets.f_neg()?.f_add_scalar(1.0)?;
    let alpha_w = targets
        .f_mul_scalar(alpha)?
        .f_add(&one_minus_t.f_mul_scalar(1.0 - alpha)?)?;
    let pt = targets
        .f_mul(&p.f_neg()?.f_add_scalar(1.0)?)?
        .f_add(&one_minus_t.f_mul(&p)?)?;
    let weight = alpha_w.f_mul(&pt.f_pow_tensor_scalar(gamma)?)?;
    // Stable BCE with logits: max(x, 0) - x t + ln(1 + exp(-|x|)).
    let bce = logits
        .f_clamp_min(0.0)?
        .f_sub(&logits.f_mul(targets)?)?
        .f_add(&logits.f_abs()?.f_neg()?.f_exp()?.f_log1p()?)?;
    Ok(weight.f_mul(&bce)?)
}

/// Elementwise smooth L1 of `diff`: `0.5 d^2 / beta` below `beta`, `|d| - 0.5 beta`
/// above (`beta <= 0` gives L1).
pub fn smooth_l1(diff: &Tensor, beta: f64) -> Result<Tensor, ModelError> {
    let n = diff.f_abs()?;
    if beta <= 0.0 {
        return Ok(n);
    }
    let quad = n.f_square()?.f_mul_scalar(0.5 / beta)?;
    let lin = n.f_sub_scalar(0.5 * beta)?;
    Ok(quad.f_where_self(&n.f_lt(beta)?, &lin)?)
}

/// SECOND's `add_sin_difference` on the last (yaw) of 7 channels: returns the
/// prediction with yaw `sin(p) cos(t)` and the target with yaw `cos(p) sin(t)`, whose
/// difference is `sin(p - t)`.
///
/// # Shapes
///
/// `pred [..., 7]`, `target [..., 7]` -> both `[..., 7]`.
pub fn add_sin_difference(pred: &Tensor, target: &Tensor) -> Result<(Tensor, Tensor), ModelError> {
    let p = pred.f_narrow(-1, 6, 1)?;
    let t = target.f_narrow(-1, 6, 1)?;
    let p_enc = p.f_sin()?.f_mul(&t.f_cos()?)?;
    let t_enc = p.f_cos()?.f_mul(&t.f_sin()?)?;
    Ok((
        Tensor::f_cat(&[pred.f_narrow(-1, 0, 6)?, p_enc], -1)?,
        Tensor::f_cat(&[target.f_narrow(-1, 0, 6)?, t_enc], -1)?,
    ))
}

impl Loss {
    /// The loss of `cfg`.
    pub fn new(cfg: &LossConfig) -> Self {
        Self { cfg: cfg.clone() }
    }

    /// The loss of a batch of head outputs against its targets.
    ///
    /// # Shapes
    ///
    /// `out`: `cls [B, A, H, W]`, `reg [B, A*7, H, W]`, `traj [B, A, T_f, 2, H, W]`;
    /// `targets` stacked ([`Targets::stack`]) to `[B, K, ...]` with `K = A * H * W`
    /// (unstacked `[K, ...]` is taken as `B = 1`); moved to `out`'s device.
    ///
    /// # Errors
    ///
    /// [`ModelError::InvalidInput`] when the targets do not match the outputs.
    pub fn compute(
        &self,
        out: &HeadOutput,
        targets: &Targets,
        pred_weight_scale: f64,
    ) -> Result<LossTerms, ModelError> {
        let (b, a, t, h, w) = out.dims()?;
        let k = a * h * w;
        let device = out.cls.device();
        let batched = |x: &Tensor| -> Result<Tensor, ModelError> {
            let x = x.f_to_device(device)?;
            Ok(if x.dim() > 0 && x.size()[0] == k && b == 1 {
                x.f_unsqueeze(0)?
            } else {
                x
            })
        };
        let labels = batched(&targets.labels)?; // [B, K]
        let reg_t = batched(&targets.reg)?; // [B, K, 7]
        let traj_t = batched(&targets.traj)?; // [B, K, T_f, 2]
        let valid = batched(&targets.traj_valid)?; // [B, K, T_f]
        if labels.size() != [b, k]
            || reg_t.size() != [b, k, 7]
            || traj_t.size() != [b, k, t, 2]
            || valid.size() != [b, k, t]
        {
            return Err(ModelError::InvalidInput {
                what: "targets".into(),
                reason: format!(
                    "labels {:?}, reg {:?}, traj {:?}, traj_valid {:?} for outputs of B {b}, K {k}, T_f {t}",
                    labels.size(),
                    reg_t.size(),
                    traj_t.size(),
                    valid.size()
                ),
            });
        }
        let pos_b = labels.f_eq(1)?; // [B, K]
        let pos = pos_b.f_to_kind(Kind::Float)?;
        let neg = labels.f_eq(0)?.f_to_kind(Kind::Float)?;
        let n_pos = pos
            .f_sum_dim_intlist([1i64].as_slice(), true, Kind::Float)?
            .f_clamp_min(1.0)?; // [B, 1]
        let batch = b as f64;

        // Classification.
        let cls_w = pos.f_add(&neg)?.f_div(&n_pos)?; // [B, K]
        let focal = sigmoid_focal_loss(
            &out.flat_cls()?,
            &pos,
            self.cfg.focal_alpha,
            self.cfg.focal_gamma,
        )?; // [B, K]
        let cls = focal
            .f_mul(&cls_w)?
            .f_sum(Kind::Float)?
            .f_div_scalar(batch)?;

        // Box regression.
        let (p_sin, t_sin) = add_sin_difference(&out.flat_reg()?, &reg_t)?; // [B, K, 7]
        let sl1 = smooth_l1(&p_sin.f_sub(&t_sin)?, self.cfg.smooth_l1_beta)?.f_sum_dim_intlist(
            [-1i64].as_slice(),
            false,
            Kind::Float,
        )?; // [B, K]
        let sl1 = sl1.f_where_self(&pos_b, &sl1.f_zeros_like()?)?;
        let reg = sl1.f_div(&n_pos)?.f_sum(Kind::Float)?.f_div_scalar(batch)?;

        // Trajectory.
        let mask = valid
            .f_to_kind(Kind::Bool)?
            .f_logical_and(&pos_b.f_unsqueeze(-1)?)?; // [B, K, T_f]
        let sq = out
            .flat_traj()?
            .f_sub(&traj_t)?
            .f_square()?
            .f_sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)?; // [B, K, T_f]
        let sq = sq.f_where_self(&mask, &sq.f_zeros_like()?)?;
        let t_valid = mask.f_sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)?; // [B, K]
        let per_anchor = sq
            .f_sum_dim_intlist([-1i64].as_slice(), false, Kind::Float)?
            .f_div(&t_valid.f_clamp_min(1.0)?)?; // [B, K]
        let n_det = t_valid.f_gt(0.0)?.f_sum(Kind::Float)?.f_clamp_min(1.0)?;
        let pred = per_anchor.f_sum(Kind::Float)?.f_div(&n_det)?;

        let total = cls
            .f_mul_scalar(self.cfg.cls_weight)?
            .f_add(&reg.f_mul_scalar(self.cfg.reg_weight)?)?
            .f_add(&pred.f_mul_scalar(self.cfg.pred_weight * pred_weight_scale)?)?;
        Ok(LossTerms {
            cls,
            reg,
            pred,
            total,
        })
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;
    use crate::anchors::Anchors;
    use crate::config::ModelConfig;
    use crate::head::Heads;
    use crate::targets::assign;
    use tch::nn;
    use tch::Device;

    fn small_cfg() -> ModelConfig {
        ModelConfig::test_small()
    }

    /// Two cars with futures, on the 8 x 8 feature grid of `small_cfg`.
    fn targets(anchors: &Anchors, cfg: &ModelConfig) -> Targets {
        let boxes = Tensor::from_slice(&[
            5.0f32, 1.0, -1.0, 4.0, 1.7, 1.5, 0.2, 11.0, -5.0, -1.0, 3.8, 1.6, 1.5, 1.5,
        ])
        .reshape([2, 7]);
        let fut: Vec<f32> = (0..2 * 6 * 2)
            .map(|i| (i as f32 * 0.37).sin() * 3.0 + 5.0)
            .collect();
        let fut = Tensor::from_slice(&fut).reshape([2, 6, 2]);
        let valid = Tensor::from_slice(&[
            true, true, true, true, false, false, true, true, true, true, true, true,
        ])
        .reshape([2, 6]);
        assign(anchors, &boxes, &fut, &valid, &cfg.anchors).unwrap()
    }

    /// Head outputs whose regression and trajectory equal the targets.
    fn perfect(t: &Targets, a: i64, h: i64, w: i64, steps: i64) -> HeadOutput {
        let reg = t
            .reg
            .reshape([1, a, h, w, 7])
            .permute([0, 1, 4, 2, 3])
            .reshape([1, a * 7, h, w]);
        let traj = t
            .traj
            .reshape([1, a, h, w, steps, 2])
            .permute([0, 1, 4, 5, 2, 3])
            .contiguous();
        // Confident, correct scores: +20 for positives, -20 elsewhere.
        let cls = (t.labels.eq(1).to_kind(Kind::Float) * 40.0 - 20.0).reshape([1, a, h, w]);
        HeadOutput { cls, reg, traj }
    }

    #[test]
    fn focal_and_smooth_l1_match_hand_values() {
        let x = Tensor::from_slice(&[0.0f32, 0.0]);
        let y = Tensor::from_slice(&[1.0f32, 0.0]);
        let f: Vec<f32> = Vec::try_from(&sigmoid_focal_loss(&x, &y, 0.25, 2.0).unwrap()).unwrap();
        // p = 0.5: 0.25 * 0.5^2 * ln 2 and 0.75 * 0.5^2 * ln 2.
        assert!((f[0] - 0.0625 * 2f32.ln()).abs() < 1e-6);
        assert!((f[1] - 0.1875 * 2f32.ln()).abs() < 1e-6);
        let d = Tensor::from_slice(&[0.05f32, -1.0]);
        let s: Vec<f32> = Vec::try_from(&smooth_l1(&d, 0.1).unwrap()).unwrap();
        assert!((s[0] - 0.5 * 0.0025 / 0.1).abs() < 1e-7);
        assert!((s[1] - 0.95).abs() < 1e-6);
        // sin difference: yaw pi apart costs nothing.
        let p = Tensor::from_slice(&[0f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3]);
        let q = Tensor::from_slice(&[0f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3 + std::f32::consts::PI]);
        let (a, b) = add_sin_difference(&p, &q).unwrap();
        assert!((a - b).abs().max().double_value(&[]) < 1e-6);
    }

    #[test]
    fn perfect_predictions_cost_nothing_but_classification_noise() {
        let cfg = small_cfg();
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let t = targets(&anchors, &cfg);
        assert!(t.num_positive() >= 2);
        let out = perfect(&t, 2, 8, 8, 6);
        let terms = Loss::new(&cfg.loss).compute(&out, &t, 1.0).unwrap();
        assert!(
            terms.reg.double_value(&[]).abs() < 1e-10,
            "{}",
            terms.reg.double_value(&[])
        );
        assert!(terms.pred.double_value(&[]).abs() < 1e-10);
        assert!(terms.cls.double_value(&[]) < 1e-6);
        // A trajectory off by (1, 0) at every valid step costs exactly 1.
        let out2 = HeadOutput {
            traj: &out.traj + Tensor::from_slice(&[1.0f32, 0.0]).reshape([1, 1, 1, 2, 1, 1]),
            ..perfect(&t, 2, 8, 8, 6)
        };
        let terms2 = Loss::new(&cfg.loss).compute(&out2, &t, 3.0).unwrap();
        assert!((terms2.pred.double_value(&[]) - 1.0).abs() < 1e-5);
        let want = cfg.loss.cls_weight * terms2.cls.double_value(&[])
            + cfg.loss.reg_weight * terms2.reg.double_value(&[])
            + cfg.loss.pred_weight * 3.0 * terms2.pred.double_value(&[]);
        assert!((terms2.total.double_value(&[]) - want).abs() < 1e-5);
    }

    #[test]
    fn gradients_reach_every_head_parameter() {
        tch::manual_seed(3);
        let cfg = small_cfg();
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let t = targets(&anchors, &cfg);
        let batch = Targets::stack(&[t, targets(&anchors, &cfg)]).unwrap();
        let vs = nn::VarStore::new(Device::Cpu);
        let heads = Heads::new(vs.root() / "heads", &cfg);
        let x = Tensor::rand([2, 64, 8, 8], (Kind::Float, Device::Cpu));
        let out = heads.forward(&x).unwrap();
        let terms = Loss::new(&cfg.loss).compute(&out, &batch, 1.0).unwrap();
        assert!(terms.total.requires_grad());
        terms.total.backward();
        let vars = vs.variables();
        assert_eq!(vars.len(), 8);
        for (name, v) in vars {
            assert!(v.requires_grad(), "{name}");
            let g = v.grad();
            assert!(g.defined(), "{name}: no grad");
            let norm = g.abs().sum(Kind::Float).double_value(&[]);
            assert!(norm > 0.0 && norm.is_finite(), "{name}: grad {norm}");
        }
    }

    #[test]
    fn mismatched_targets_are_an_error() {
        let cfg = small_cfg();
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let t = targets(&anchors, &cfg);
        let out = perfect(&t, 2, 8, 8, 6);
        let mut other = cfg.clone();
        other.grid.x_max_m = 32.0;
        let anchors2 = Anchors::new(&other.anchors, &other.grid);
        let t2 = targets(&anchors2, &other);
        let err = Loss::new(&cfg.loss)
            .compute(&out, &t2, 1.0)
            .unwrap_err()
            .to_string();
        assert!(err.contains("targets"), "{err}");
    }
}
