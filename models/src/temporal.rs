//! Temporal attention (paper section 3.3, supplementary "V2XPnP Model Details"): the
//! frames of one agent's history attend to each other at each BEV cell only.
//!
//! Each frame gets a time embedding, the sinusoidal encoding of its age in seconds
//! through a linear layer, added to every cell. Then a pre-norm transformer layer runs
//! over the `T` frames of every cell: `x + MHSA(LN(x))`, `x + FFN(LN(x))`, with linear
//! query, key and value projections (the paper's "MLP") and missing frames masked out
//! as keys. The cells are a batch dimension, so the whole map is one batched matmul.
//!
//! Missing frames (`frame_mask` false) are zeroed in the output and never seen by the
//! other frames: their content, garbage or not, changes nothing.
//!
//! Only the current frame leaves the agent, so the last block needs one query per cell:
//! [`TemporalAttention::forward_frame_t`]. `train` is accepted for uniformity; the block
//! has no dropout or batch norm.

use tch::nn;
use tch::{Kind, Tensor};

use crate::attention::{
    check_kind, check_shape, invalid, linear, path_name, sinusoidal, TransformerLayer,
};
use crate::config::TemporalConfig;
use crate::error::ModelError;

/// Periods of the age encoding: the fastest turns a quarter per frame period
/// (`4 * frame_period_secs`), the slowest is this many times slower.
const TIME_PERIOD_SPAN: f64 = 100.0;

/// One temporal attention block. Weight keys: `time_proj` (`time_embedding_dim -> C`)
/// and the transformer layer `layer.{norm1, attn.{q, k, v, out}, norm2, ffn.{fc1,
/// fc2}}`.
#[derive(Debug)]
pub struct TemporalAttention {
    time_proj: nn::Linear,
    layer: TransformerLayer,
    channels: i64,
    time_dim: i64,
    min_period: f64,
}

impl TemporalAttention {
    /// A block over `channels` (`C`) feature channels, `cfg.heads` heads of
    /// `C / heads` channels each.
    pub fn new(p: nn::Path, cfg: &TemporalConfig, channels: i64) -> Result<Self, ModelError> {
        if cfg.heads <= 0 || channels % cfg.heads != 0 {
            return Err(invalid(
                format!("{}: temporal.heads", path_name(&p)),
                format!("channels {channels} must divide by heads {}", cfg.heads),
            ));
        }
        if cfg.frame_period_secs.is_nan() || cfg.frame_period_secs <= 0.0 {
            return Err(invalid(
                "temporal.frame_period_secs",
                format!("must be positive, found {}", cfg.frame_period_secs),
            ));
        }
        Ok(Self {
            time_proj: nn::linear(
                &p / "time_proj",
                cfg.time_embedding_dim,
                channels,
                Default::default(),
            ),
            layer: TransformerLayer::new(&p / "layer", channels, cfg.heads, cfg.ffn_ratio)?,
            channels,
            time_dim: cfg.time_embedding_dim,
            min_period: 4.0 * cfg.frame_period_secs,
        })
    }

    /// The time embedding of frame ages.
    ///
    /// # Shapes
    /// `ages_secs`: `[B, T]` -> `[B, T, C]`.
    pub fn time_embedding(&self, ages_secs: &Tensor) -> Result<Tensor, ModelError> {
        let e = sinusoidal(
            ages_secs,
            self.time_dim,
            self.min_period,
            self.min_period * TIME_PERIOD_SPAN,
        )?;
        linear(&self.time_proj, &e)
    }

    /// Checks the inputs and returns the zeroed tokens `[B, HW, T, C]` with their time
    /// embedding, and `(B, T, C, H, W)`.
    fn tokens(
        &self,
        x: &Tensor,
        ages_secs: &Tensor,
        frame_mask: &Tensor,
    ) -> Result<(Tensor, [i64; 5]), ModelError> {
        let size = check_shape(
            x,
            "temporal x",
            &[None, None, Some(self.channels), None, None],
        )?;
        let (b, t, c, h, w) = (size[0], size[1], size[2], size[3], size[4]);
        check_shape(ages_secs, "temporal ages_secs", &[Some(b), Some(t)])?;
        check_shape(frame_mask, "temporal frame_mask", &[Some(b), Some(t)])?;
        check_kind(frame_mask, "temporal frame_mask", Kind::Bool)?;
        // Missing frames are zeroed (NaN-safe) before anything sees them.
        let x = if bool::try_from(frame_mask.f_all()?)? {
            x.shallow_clone()
        } else {
            x.f_masked_fill(&frame_mask.f_logical_not()?.f_view([b, t, 1, 1, 1])?, 0.0)?
        };
        let emb = self.time_embedding(ages_secs)?; // [B, T, C]
        let tokens = x
            .f_permute([0, 3, 4, 1, 2])? // [B, H, W, T, C]
            .f_reshape([b, h * w, t, c])?
            .f_add(&emb.f_view([b, 1, t, c])?)?; // [B, HW, T, C], contiguous
        Ok((tokens, [b, t, c, h, w]))
    }

    /// Fuses the frames of every cell.
    ///
    /// `ages_secs` is each frame's age (now minus its stamp, seconds, `>= 0`);
    /// `frame_mask` is `false` for missing frames, whose output is zero.
    ///
    /// # Shapes
    /// - `x`: `[B, T, C, H, W]` float
    /// - `ages_secs`: `[B, T]` float
    /// - `frame_mask`: `[B, T]` bool
    /// - returns `[B, T, C, H, W]`
    pub fn forward_t(
        &self,
        x: &Tensor,
        ages_secs: &Tensor,
        frame_mask: &Tensor,
        _train: bool,
    ) -> Result<Tensor, ModelError> {
        let (tokens, [b, t, c, h, w]) = self.tokens(x, ages_secs, frame_mask)?;
        let key_mask = frame_mask.f_view([b, 1, 1, 1, t])?; // over [B, HW, heads, T, T]
        let y = self.layer.forward(&tokens, Some(&key_mask))?; // [B, HW, T, C]
        let y = y
            .f_view([b, h, w, t, c])?
            .f_permute([0, 3, 4, 1, 2])? // [B, T, C, H, W]
            .f_contiguous()?;
        if bool::try_from(frame_mask.f_all()?)? {
            return Ok(y);
        }
        Ok(y.f_masked_fill(&frame_mask.f_logical_not()?.f_view([b, t, 1, 1, 1])?, 0.0)?)
    }

    /// The output of frame `frame` only (typically the current one after the last
    /// block): the same as `forward_t(..).select(1, frame)`, with one query per cell
    /// instead of `T` (the other frames are keys and values only).
    ///
    /// # Shapes
    /// `x`: `[B, T, C, H, W]`, `ages_secs`: `[B, T]`, `frame_mask`: `[B, T]` bool ->
    /// `[B, C, H, W]` (zero where that frame is missing).
    pub fn forward_frame_t(
        &self,
        x: &Tensor,
        ages_secs: &Tensor,
        frame_mask: &Tensor,
        frame: i64,
        _train: bool,
    ) -> Result<Tensor, ModelError> {
        let (tokens, [b, t, c, h, w]) = self.tokens(x, ages_secs, frame_mask)?;
        if !(0..t).contains(&frame) {
            return Err(invalid(
                "temporal frame",
                format!("frame {frame} not in 0..{t}"),
            ));
        }
        let key_mask = frame_mask.f_view([b, 1, t])?; // over [B, HW, T]
        let y = self.layer.forward_one(&tokens, frame, Some(&key_mask))?; // [B, HW, C]
        let y = y
            .f_view([b, h, w, c])?
            .f_permute([0, 3, 1, 2])?
            .f_contiguous()?; // [B, C, H, W]
        let missing = frame_mask
            .f_select(1, frame)?
            .f_logical_not()?
            .f_view([b, 1, 1, 1])?;
        Ok(y.f_masked_fill(&missing, 0.0)?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ModelConfig;
    use tch::Device;

    fn block(cfg: &ModelConfig, c: i64) -> (nn::VarStore, TemporalAttention) {
        let vs = nn::VarStore::new(Device::Cpu);
        let m = TemporalAttention::new(vs.root() / "temporal", &cfg.temporal, c).unwrap();
        (vs, m)
    }

    fn ages(b: i64, t: i64) -> Tensor {
        (Tensor::arange(t, (Kind::Float, Device::Cpu)) * 0.5)
            .view([1, t])
            .repeat([b, 1])
    }

    #[test]
    fn output_has_the_input_shape_for_both_configs() {
        for cfg in [ModelConfig::lite(), ModelConfig::paper()] {
            let c = 16;
            let (_vs, m) = block(&cfg, c);
            let x = Tensor::randn([2, 5, c, 3, 4], (Kind::Float, Device::Cpu));
            let mask = Tensor::ones([2, 5], (Kind::Bool, Device::Cpu));
            let y = m.forward_t(&x, &ages(2, 5), &mask, false).unwrap();
            assert_eq!(y.size(), vec![2, 5, c, 3, 4]);
            assert_eq!(y.isnan().sum(Kind::Int64).int64_value(&[]), 0);
        }
    }

    #[test]
    fn a_missing_frame_changes_nothing_and_outputs_zeros() {
        tch::manual_seed(3);
        let (_vs, m) = block(&ModelConfig::lite(), 16);
        let x = Tensor::randn([1, 5, 16, 3, 4], (Kind::Float, Device::Cpu));
        let mask = Tensor::from_slice(&[true, true, false, true, true]).view([1, 5]);
        let y = m.forward_t(&x, &ages(1, 5), &mask, false).unwrap();
        let garbage = x.copy();
        garbage
            .get(0)
            .get(2)
            .copy_(&(Tensor::randn([16, 3, 4], (Kind::Float, Device::Cpu)) * 1e4));
        let _ = garbage.get(0).get(2).get(0).fill_(f64::NAN);
        let y2 = m.forward_t(&garbage, &ages(1, 5), &mask, false).unwrap();
        assert_eq!((&y - &y2).abs().max().double_value(&[]), 0.0);
        assert_eq!(y.get(0).get(2).abs().max().double_value(&[]), 0.0);
        // And the mask is really used: unmasking the frame changes the others.
        let all = Tensor::ones([1, 5], (Kind::Bool, Device::Cpu));
        let y3 = m.forward_t(&x, &ages(1, 5), &all, false).unwrap();
        assert!(
            (y.get(0).get(0) - y3.get(0).get(0))
                .abs()
                .max()
                .double_value(&[])
                > 1e-6
        );
    }

    #[test]
    fn cells_do_not_mix_and_ages_matter() {
        tch::manual_seed(4);
        let (_vs, m) = block(&ModelConfig::lite(), 16);
        let x = Tensor::randn([1, 3, 16, 2, 2], (Kind::Float, Device::Cpu));
        let mask = Tensor::ones([1, 3], (Kind::Bool, Device::Cpu));
        let y = m.forward_t(&x, &ages(1, 3), &mask, false).unwrap();
        // Changing cell (1, 1) of every frame leaves cell (0, 0) alone.
        let x2 = x.copy();
        let _ = x2.narrow(3, 1, 1).narrow(4, 1, 1).fill_(5.0);
        let y2 = m.forward_t(&x2, &ages(1, 3), &mask, false).unwrap();
        let cell = |t: &Tensor| t.narrow(3, 0, 1).narrow(4, 0, 1);
        assert_eq!((cell(&y) - cell(&y2)).abs().max().double_value(&[]), 0.0);
        assert!((&y - &y2).abs().max().double_value(&[]) > 1e-3);
        // Other ages, other output.
        let y3 = m.forward_t(&x, &(ages(1, 3) * 2.0), &mask, false).unwrap();
        assert!((&y - &y3).abs().max().double_value(&[]) > 1e-4);
    }

    #[test]
    fn one_frame_equals_the_full_output() {
        tch::manual_seed(12);
        let (_vs, m) = block(&ModelConfig::lite(), 16);
        let x = Tensor::randn([2, 4, 16, 3, 5], (Kind::Float, Device::Cpu));
        let mask =
            Tensor::from_slice(&[true, true, false, true, true, true, true, false]).view([2, 4]);
        let full = m.forward_t(&x, &ages(2, 4), &mask, false).unwrap();
        for f in 0..4 {
            let one = m.forward_frame_t(&x, &ages(2, 4), &mask, f, false).unwrap();
            assert!(
                (full.select(1, f) - one).abs().max().double_value(&[]) < 1e-5,
                "frame {f}"
            );
        }
        assert!(m.forward_frame_t(&x, &ages(2, 4), &mask, 4, false).is_err());
    }

    #[test]
    fn every_parameter_gets_a_finite_gradient() {
        let (vs, m) = block(&ModelConfig::lite(), 16);
        let x = Tensor::randn([1, 3, 16, 2, 3], (Kind::Float, Device::Cpu));
        let mask = Tensor::from_slice(&[true, false, true]).view([1, 3]);
        let y = m.forward_t(&x, &ages(1, 3), &mask, true).unwrap();
        let z = m.forward_frame_t(&x, &ages(1, 3), &mask, 0, true).unwrap();
        (y.sum(Kind::Float) + z.sum(Kind::Float)).backward();
        for (name, v) in vs.variables() {
            let g = v.grad();
            assert!(g.defined(), "{name} has no gradient");
            assert_eq!(g.isnan().sum(Kind::Int64).int64_value(&[]), 0, "{name}");
        }
    }

    #[test]
    fn bad_shapes_are_errors() {
        let (_vs, m) = block(&ModelConfig::lite(), 16);
        let x = Tensor::randn([1, 3, 8, 2, 2], (Kind::Float, Device::Cpu));
        let mask = Tensor::ones([1, 3], (Kind::Bool, Device::Cpu));
        assert!(m.forward_t(&x, &ages(1, 3), &mask, false).is_err());
        let x = Tensor::randn([1, 3, 16, 2, 2], (Kind::Float, Device::Cpu));
        assert!(m.forward_t(&x, &ages(1, 4), &mask, false).is_err());
        assert!(m
            .forward_t(&x, &ages(1, 3), &mask.to_kind(Kind::Float), false)
            .is_err());
    }
}
