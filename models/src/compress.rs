//! 1x1 conv compression of the BEV feature for the radio link (SPEC section 4: the
//! paper's 1x1 convs, ratio `r` = `compression.ratio`).
//!
//! The sender's [`Compressor`] is a plain 1x1 conv with bias, `C -> C / r`; the
//! receiver's [`Decompressor`] is a 1x1 conv without bias, BatchNorm2d and ReLU,
//! `C / r -> C` (the backbone's features are ReLU outputs, so are the restored ones).
//!
//! Pose-conditioned decompression (this product's addition to the paper): a peer's
//! map is computed in the peer's own frame, so what its channels say about headings
//! is turned by the relative yaw `d` when the map is warped into the ego's grid. The
//! decompressor therefore adds a second 1x1 conv over the received channels times the
//! harmonics `(cos d - 1, sin d, cos 2d - 1, sin 2d)`: a channel mixing that depends
//! on `d` (a rotation of first- and second-order heading codes is exactly such a map).
//! The harmonics vanish at `d = 0`, and the conv starts at zero, so the ego's own map
//! and an untrained conditioning give the plain decompressor's output.
//!
//! Multi-step communication decompresses raw per-frame maps, whose statistics differ
//! from the temporally fused one-step maps: that path normalises with the same affine
//! but its own running statistics (`bn_frames.running_{mean,var}`), so eval-mode
//! normalisation fits each path ([`Decompressor::with_frames`]).
//! [`Decompressor::pre_norm`] and [`Decompressor::set_statistics`] recompute the
//! running statistics from data ("precise BN", training's `--recalibrate-bn`).
//!
//! Weight keys: `conv.weight`, `conv.bias` (compressor); `conv.weight`,
//! `rotation.weight`, `bn.*`, `bn_frames.running_{mean,var}` (decompressor).

use tch::nn::{self, Module, ModuleT};
use tch::Tensor;

use crate::config::ModelConfig;
use crate::error::ModelError;
use crate::pillar::bn_config;

/// Checks `[B, channels, H, W]`.
fn check(xs: &Tensor, channels: i64, what: &str) -> Result<(), ModelError> {
    let size = xs.size();
    if size.len() != 4 || size[1] != channels {
        return Err(ModelError::InvalidInput {
            what: what.into(),
            reason: format!("shape {size:?}, expected [B, {channels}, H, W]"),
        });
    }
    Ok(())
}

/// Sender side: `C -> C / r`.
#[derive(Debug)]
pub struct Compressor {
    conv: nn::Conv2D,
    channels: i64,
    compressed: i64,
}

impl Compressor {
    /// From `backbone.out_channels` to `out_channels / compression.ratio`.
    pub fn new(p: nn::Path, cfg: &ModelConfig) -> Self {
        let channels = cfg.backbone.out_channels;
        let compressed = compressed_channels(cfg);
        let conv = nn::conv2d(&p / "conv", channels, compressed, 1, Default::default());
        Self {
            conv,
            channels,
            compressed,
        }
    }

    /// `C / r`.
    pub fn out_channels(&self) -> i64 {
        self.compressed
    }

    /// # Shapes
    ///
    /// `[B, C, H, W]` -> `[B, C / r, H, W]`.
    pub fn forward(&self, xs: &Tensor) -> Result<Tensor, ModelError> {
        check(xs, self.channels, "compressor input")?;
        Ok(self.conv.forward(xs)) // [B, C / r, H, W]
    }
}

/// The harmonics of the relative yaw the decompressor is conditioned on.
const HARMONICS: i64 = 4;

/// Receiver side: `C / r -> C`.
#[derive(Debug)]
pub struct Decompressor {
    conv: nn::Conv2D,
    rotation: nn::Conv2D,
    bn: nn::BatchNorm,
    /// Running mean and variance of the multi-step (per-frame) path.
    frames: Option<(Tensor, Tensor)>,
    compressed: i64,
}

/// Which maps a decompressor normalises.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LinkPath {
    /// One temporally fused map per agent (one-step communication).
    OneStep,
    /// Every frame's own map (multi-step communication).
    Frames,
}

impl Decompressor {
    /// From `out_channels / compression.ratio` back to `backbone.out_channels`.
    pub fn new(p: nn::Path, cfg: &ModelConfig) -> Self {
        let channels = cfg.backbone.out_channels;
        let compressed = compressed_channels(cfg);
        let conv = nn::conv2d(
            &p / "conv",
            compressed,
            channels,
            1,
            nn::ConvConfig {
                bias: false,
                ..Default::default()
            },
        );
        let rotation = nn::conv2d(
            &p / "rotation",
            HARMONICS * compressed,
            channels,
            1,
            nn::ConvConfig {
                bias: false,
                ws_init: nn::Init::Const(0.0),
                ..Default::default()
            },
        );
        let bn = nn::batch_norm2d(&p / "bn", channels, bn_config());
        Self {
            conv,
            rotation,
            bn,
            frames: None,
            compressed,
        }
    }

    /// A decompressor that also serves multi-step communication (its own running
    /// statistics for per-frame maps).
    pub fn with_frames(p: nn::Path, cfg: &ModelConfig) -> Self {
        let channels = cfg.backbone.out_channels;
        let mut d = Self::new(p.clone(), cfg);
        let f = &p / "bn_frames";
        d.frames = Some((
            f.zeros_no_train("running_mean", &[channels]),
            f.ones_no_train("running_var", &[channels]),
        ));
        d
    }

    /// Maps received in the receiver's own orientation (relative yaw 0).
    ///
    /// # Shapes
    ///
    /// `[B, C / r, H, W]` -> `[B, C, H, W]`.
    pub fn forward_t(&self, xs: &Tensor, train: bool) -> Result<Tensor, ModelError> {
        check(xs, self.compressed, "decompressor input")?;
        Ok(self.bn.forward_t(&self.conv.forward(xs), train).relu()) // [B, C, H, W]
    }

    /// Maps of agents whose frames are turned by `rel_yaw[i]` (radians, the agent's
    /// yaw in the receiver's frame) from the receiver's; all zeros is [`Self::forward_t`].
    ///
    /// # Shapes
    ///
    /// `[B, C / r, H, W]` and `B` yaws -> `[B, C, H, W]`.
    pub fn forward_posed_t(
        &self,
        xs: &Tensor,
        rel_yaw: &[f64],
        path: LinkPath,
        train: bool,
    ) -> Result<Tensor, ModelError> {
        let x = self.pre_norm(xs, rel_yaw)?;
        match (path, &self.frames) {
            (LinkPath::OneStep, _) => Ok(self.bn.forward_t(&x, train).relu()),
            (LinkPath::Frames, Some((mean, var))) => {
                let cfg = bn_config();
                Ok(x.f_batch_norm(
                    self.bn.ws.as_ref(),
                    self.bn.bs.as_ref(),
                    Some(mean),
                    Some(var),
                    train,
                    cfg.momentum,
                    cfg.eps,
                    cfg.cudnn_enabled,
                )?
                .relu()) // [B, C, H, W]
            }
            (LinkPath::Frames, None) => Err(ModelError::InvalidInput {
                what: "decompressor".into(),
                reason: "built without the multi-step path".into(),
            }),
        }
    }

    /// The convolutions before the normalisation (statistics recalibration).
    ///
    /// # Shapes
    ///
    /// `[B, C / r, H, W]` and `B` yaws -> `[B, C, H, W]`.
    pub fn pre_norm(&self, xs: &Tensor, rel_yaw: &[f64]) -> Result<Tensor, ModelError> {
        check(xs, self.compressed, "decompressor input")?;
        let s = xs.size();
        if rel_yaw.len() as i64 != s[0] || rel_yaw.iter().any(|d| !d.is_finite()) {
            return Err(ModelError::InvalidInput {
                what: "decompressor yaws".into(),
                reason: format!("{} yaws for {} maps, all finite", rel_yaw.len(), s[0]),
            });
        }
        let base = self.conv.forward(xs); // [B, C, H, W]
        let x = if rel_yaw.iter().all(|d| *d == 0.0) {
            base
        } else {
            let h: Vec<f32> = rel_yaw
                .iter()
                .flat_map(|d| {
                    [
                        d.cos() - 1.0,
                        d.sin(),
                        (2.0 * d).cos() - 1.0,
                        (2.0 * d).sin(),
                    ]
                    .map(|v| v as f32)
                })
                .collect();
            let h = Tensor::f_from_slice(&h)?
                .f_view([s[0], HARMONICS, 1, 1, 1])?
                .f_to_device(xs.device())?
                .f_to_kind(xs.kind())?;
            let posed = xs
                .f_unsqueeze(1)?
                .f_mul(&h)? // [B, 4, C / r, H, W]
                .f_reshape([s[0], HARMONICS * self.compressed, s[2], s[3]])?;
            base.f_add(&self.rotation.forward(&posed))?
        };
        Ok(x)
    }

    /// Replaces a path's running statistics (`[C]` each).
    pub fn set_statistics(
        &self,
        path: LinkPath,
        mean: &Tensor,
        var: &Tensor,
    ) -> Result<(), ModelError> {
        let (m, v) = match (path, &self.frames) {
            (LinkPath::OneStep, _) => (&self.bn.running_mean, &self.bn.running_var),
            (LinkPath::Frames, Some((m, v))) => (m, v),
            (LinkPath::Frames, None) => {
                return Err(ModelError::InvalidInput {
                    what: "decompressor".into(),
                    reason: "built without the multi-step path".into(),
                })
            }
        };
        tch::no_grad(|| -> Result<(), ModelError> {
            m.shallow_clone().f_copy_(mean)?;
            v.shallow_clone().f_copy_(var)?;
            Ok(())
        })
    }
}

/// `C / r`, the channels sent over the radio.
pub fn compressed_channels(cfg: &ModelConfig) -> i64 {
    cfg.backbone.out_channels / cfg.compression.ratio.max(1)
}

/// Bytes of one compressed `f32` feature map on the `H x W` feature grid.
pub fn compressed_bytes(cfg: &ModelConfig) -> usize {
    let n = compressed_channels(cfg) * cfg.grid.feature_rows() * cfg.grid.feature_cols();
    usize::try_from(n).unwrap_or(0) * std::mem::size_of::<f32>()
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)] // reason: a failed unwrap is a failed test
mod tests {
    use super::*;
    use tch::{Device, Kind};

    #[test]
    fn round_trip_shapes_for_both_configs() {
        for (cfg, c, cr) in [(ModelConfig::paper(), 256, 8), (ModelConfig::lite(), 64, 8)] {
            let vs = nn::VarStore::new(Device::Cpu);
            let comp = Compressor::new(vs.root() / "compressor", &cfg);
            let decomp = Decompressor::new(vs.root() / "decompressor", &cfg);
            assert_eq!(comp.out_channels(), cr);
            let x = Tensor::rand([2, c, 6, 10], (Kind::Float, Device::Cpu));
            let y = comp.forward(&x).unwrap();
            assert_eq!(y.size(), vec![2, cr, 6, 10]);
            let z = decomp.forward_t(&y, true).unwrap();
            assert_eq!(z.size(), vec![2, c, 6, 10]);
            assert!(z.min().double_value(&[]) >= 0.0);
            assert!(comp.forward(&y).is_err());
            let keys = vs.variables();
            for k in [
                "compressor.conv.weight",
                "compressor.conv.bias",
                "decompressor.conv.weight",
                "decompressor.rotation.weight",
                "decompressor.bn.weight",
            ] {
                assert!(keys.contains_key(k), "{k}");
            }
        }
    }

    #[test]
    fn pose_conditioning_is_neutral_at_zero_yaw_and_learnable_elsewhere() {
        let cfg = ModelConfig::lite();
        let vs = nn::VarStore::new(Device::Cpu);
        let d = Decompressor::new(vs.root() / "d", &cfg);
        let x = Tensor::rand([3, 8, 5, 7], (Kind::Float, Device::Cpu));
        let plain = d.forward_t(&x, false).unwrap();
        // Untrained (zero) conditioning: every yaw gives the plain output.
        let one = LinkPath::OneStep;
        let posed = d
            .forward_posed_t(&x, &[0.0, 1.2, -2.5], one, false)
            .unwrap();
        assert!(plain.allclose(&posed, 1e-6, 1e-6, false));
        // With weights, yaw 0 still gives the plain map and other yaws do not.
        tch::no_grad(|| {
            let mut w = d.rotation.ws.shallow_clone();
            w.copy_(&Tensor::randn(w.size(), (Kind::Float, Device::Cpu)));
        });
        let posed = d
            .forward_posed_t(&x, &[0.0, 1.2, -2.5], one, false)
            .unwrap();
        assert!(plain.get(0).allclose(&posed.get(0), 1e-6, 1e-6, false));
        assert!(!plain.get(1).allclose(&posed.get(1), 1e-3, 1e-3, false));
        // The conditioning gets a gradient even from its zero start.
        let vs2 = nn::VarStore::new(Device::Cpu);
        let d2 = Decompressor::new(vs2.root() / "d", &cfg);
        d2.forward_posed_t(&x, &[0.0, 1.2, -2.5], one, true)
            .unwrap()
            .square()
            .sum(Kind::Float)
            .backward();
        assert!(
            d2.rotation
                .ws
                .grad()
                .abs()
                .sum(Kind::Float)
                .double_value(&[])
                > 0.0
        );
        assert!(d
            .forward_posed_t(&x, &[0.0, f64::NAN, 1.0], one, false)
            .is_err());
        assert!(d.forward_posed_t(&x, &[0.0], one, false).is_err());
        // Without the multi-step path there are no per-frame statistics.
        assert!(d
            .forward_posed_t(&x, &[0.0; 3], LinkPath::Frames, false)
            .is_err());
    }

    #[test]
    fn each_path_keeps_its_own_running_statistics() {
        let cfg = ModelConfig::lite();
        let vs = nn::VarStore::new(Device::Cpu);
        let d = Decompressor::with_frames(vs.root() / "d", &cfg);
        let keys = vs.variables();
        assert!(keys.contains_key("d.bn_frames.running_mean"));
        assert!(keys.contains_key("d.bn_frames.running_var"));
        let x = Tensor::rand([2, 8, 5, 7], (Kind::Float, Device::Cpu));
        let yaw = [0.0, 0.7];
        // Training the per-frame path moves only its statistics.
        let before = d.bn.running_mean.copy();
        let _ = d
            .forward_posed_t(&(&x * 5.0), &yaw, LinkPath::Frames, true)
            .unwrap();
        assert!(d.bn.running_mean.equal(&before));
        let (fm, _) = d.frames.as_ref().unwrap();
        assert!(fm.abs().sum(Kind::Float).double_value(&[]) > 0.0);
        // Set statistics: eval mode normalises with exactly them.
        let pre = d.pre_norm(&x, &yaw).unwrap();
        let mean = pre.mean_dim([0i64, 2, 3].as_slice(), false, Kind::Float);
        let var = pre.var_dim([0i64, 2, 3].as_slice(), false, false);
        d.set_statistics(LinkPath::Frames, &mean, &var).unwrap();
        let y = d
            .forward_posed_t(&x, &yaw, LinkPath::Frames, false)
            .unwrap();
        let want =
            d.bn.forward_t(&pre, true) // batch statistics, the same values
                .relu();
        assert!(y.allclose(&want, 1e-4, 1e-4, false));
        let one = d
            .forward_posed_t(&x, &yaw, LinkPath::OneStep, false)
            .unwrap();
        assert!(!one.allclose(&y, 1e-4, 1e-4, false));
    }

    #[test]
    fn compressed_size() {
        // lite: 64 / 8 = 8 channels on 50 x 88 cells of f32.
        assert_eq!(compressed_bytes(&ModelConfig::lite()), 8 * 50 * 88 * 4);
    }
}
