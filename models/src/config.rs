//! Hyper-parameters of the network, loaded from YAML (`models/configs/*.yaml`).
//!
//! Every struct rejects unknown keys, so a typo fails at load time naming the key.
//! Sizes of the paper's configuration are in `configs/paper.yaml` (SPEC section 4);
//! `configs/lite.yaml` is the real-time CPU variant.

use std::path::Path;

use serde::{Deserialize, Serialize};

use crate::error::ModelError;

/// The whole network.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Name of the variant (`paper`, `lite`, ...), recorded in features' `model_id`.
    pub name: String,
    /// The BEV grid of every agent.
    pub grid: GridConfig,
    /// Pillar voxelization and the pillar feature net.
    pub pillars: PillarConfig,
    /// 2D backbone.
    pub backbone: BackboneConfig,
    /// Temporal fusion at the sender (history, temporal attention).
    pub temporal: TemporalConfig,
    /// Self-spatial multi-scale window attention.
    pub spatial: SpatialConfig,
    /// 1x1 compression for the radio link.
    pub compression: CompressionConfig,
    /// Multi-agent spatial fusion at the ego.
    pub fusion: FusionConfig,
    /// Map encoder and map-BEV attention.
    pub map: MapConfig,
    /// Detection and prediction heads.
    pub head: HeadConfig,
    /// Anchor boxes.
    pub anchors: AnchorConfig,
    /// Decoding and NMS.
    pub post: PostConfig,
    /// Loss weights.
    pub loss: LossConfig,
}

/// The BEV grid in the agent's model frame (x forward, y left), metres.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct GridConfig {
    /// Lower x bound (m).
    pub x_min_m: f64,
    /// Upper x bound (m).
    pub x_max_m: f64,
    /// Lower y bound (m).
    pub y_min_m: f64,
    /// Upper y bound (m).
    pub y_max_m: f64,
    /// Lower z bound of points kept (m).
    pub z_min_m: f64,
    /// Upper z bound of points kept (m).
    pub z_max_m: f64,
    /// Pillar size in x and y (m).
    pub voxel_m: f64,
    /// Backbone output stride relative to the pillar grid (2 in the paper).
    pub feature_stride: i64,
}

impl GridConfig {
    /// Pillar grid columns (along x).
    pub fn pillar_cols(&self) -> i64 {
        ((self.x_max_m - self.x_min_m) / self.voxel_m).round() as i64
    }
    /// Pillar grid rows (along y).
    pub fn pillar_rows(&self) -> i64 {
        ((self.y_max_m - self.y_min_m) / self.voxel_m).round() as i64
    }
    /// Feature map columns `W`.
    pub fn feature_cols(&self) -> i64 {
        self.pillar_cols() / self.feature_stride
    }
    /// Feature map rows `H`.
    pub fn feature_rows(&self) -> i64 {
        self.pillar_rows() / self.feature_stride
    }
    /// Feature cell size (m).
    pub fn feature_res_m(&self) -> f64 {
        self.voxel_m * self.feature_stride as f64
    }
}

/// Pillars (PointPillars).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PillarConfig {
    /// At most this many points per pillar (32 in the paper).
    pub max_points_per_pillar: usize,
    /// At most this many pillars per cloud (32,000 in the paper).
    pub max_pillars: usize,
    /// Output channels of the pillar feature net (64 in V2X-Real).
    pub channels: i64,
    /// Which points a pillar with more than `max_points_per_pillar` keeps.
    #[serde(default)]
    pub sampling: PointSampling,
}

/// Which points a full pillar keeps.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointSampling {
    /// The first points in input order (OpenPCDet's choice). A scanning LiDAR lists
    /// its points column by column, so at 128 beams these are one thin azimuth slice
    /// of the pillar.
    #[default]
    First,
    /// Points evenly spaced over the pillar's input order (deterministic), so a dense
    /// cloud's pillar keeps its whole extent, as a sparse one's does.
    Even,
}

/// BaseBEVBackbone with upsampling and a shrink conv.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct BackboneConfig {
    /// Convs per block after its strided conv ([3, 5, 8]).
    pub layer_nums: Vec<usize>,
    /// Stride of each block's first conv ([2, 2, 2]).
    pub layer_strides: Vec<i64>,
    /// Channels of each block ([64, 128, 256]).
    pub num_filters: Vec<i64>,
    /// Deconv stride back from each block ([1, 2, 4]).
    pub upsample_strides: Vec<i64>,
    /// Channels after each deconv ([128, 128, 128]).
    pub num_upsample_filters: Vec<i64>,
    /// Channels `C` of the final feature after the shrink conv (256).
    pub out_channels: i64,
}

/// Sender-side temporal fusion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TemporalConfig {
    /// Frames of history with the current one (T = 5: 2 s at 2 Hz).
    pub history_frames: usize,
    /// Seconds between fused frames (0.5 at 2 Hz).
    pub frame_period_secs: f64,
    /// Stacked (temporal attention, self-spatial attention) blocks (3).
    pub blocks: usize,
    /// Heads of the temporal attention (4).
    pub heads: i64,
    /// Channels of the time embedding before its linear layer.
    pub time_embedding_dim: i64,
    /// Hidden size of the feed-forward layers, as a multiple of `C`.
    pub ffn_ratio: i64,
}

/// Self-spatial multi-scale window attention.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SpatialConfig {
    /// Window sizes in cells ([2, 4, 8]).
    pub windows: Vec<i64>,
    /// Heads per window after temporal attention ([8, 4, 2]).
    pub heads_after_temporal: Vec<i64>,
    /// Heads per window after multi-agent attention ([16, 8, 4]).
    pub heads_after_fusion: Vec<i64>,
    /// Per-head channels (so a branch has `heads * dim_head` channels).
    pub dim_head: i64,
    /// Hidden size of the feed-forward layer, as a multiple of `C`.
    pub ffn_ratio: i64,
}

/// 1x1 conv compression of the feature sent over the radio.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct CompressionConfig {
    /// `C / r`: `r` (32 in the paper).
    pub ratio: i64,
}

/// Ego-side multi-agent spatial fusion.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FusionConfig {
    /// Stacked (multi-agent attention, self-spatial attention) blocks (3).
    pub blocks: usize,
    /// Heads of the multi-agent attention (8).
    pub heads: i64,
    /// Per-head channels.
    pub dim_head: i64,
    /// Most agents fused, the ego included (padding beyond the agents present).
    pub max_agents: usize,
    /// Communication range (m): peers farther from the ego are dropped (50).
    pub comm_range_m: f64,
    /// Hidden size of the feed-forward layers, as a multiple of `C`.
    pub ffn_ratio: i64,
}

/// Map polyline encoder and map-BEV attention.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MapConfig {
    /// Whether the map branch is used (the "Map" column of the paper's table).
    pub enabled: bool,
    /// Waypoints per polyline piece (10).
    pub points_per_polyline: usize,
    /// Nearest pieces per BEV cell (5).
    pub nearest: usize,
    /// Only pieces within this distance of a cell count (m).
    pub max_distance_m: f64,
    /// Hidden size of the waypoint MLP (256 in the paper; projected to `C`).
    pub hidden: i64,
    /// Transformer layers over map pieces (1-2).
    pub layers: usize,
    /// Heads of those layers (2).
    pub heads: i64,
    /// Heads of the map-BEV attention.
    pub bev_heads: i64,
}

/// Heads.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct HeadConfig {
    /// Future steps predicted (6: 3 s at 2 Hz).
    pub future_steps: usize,
    /// Seconds between future steps (0.5).
    pub future_period_secs: f64,
    /// Hidden channels of the prediction head's first conv.
    pub prediction_hidden: i64,
}

/// Anchor boxes: `sizes.len() * rotations_deg.len()` anchors per cell.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AnchorConfig {
    /// Sizes `[l, w, h]` (m): vehicle 3.9 x 1.6 x 1.56 in V2X-Real.
    pub sizes: Vec<[f64; 3]>,
    /// Anchor centre height in the model frame (m).
    pub z_center_m: f64,
    /// Rotations (degrees): [0, 90].
    pub rotations_deg: Vec<f64>,
    /// IoU at or above which an anchor is positive (0.6).
    pub pos_iou: f64,
    /// IoU below which an anchor is negative (0.45).
    pub neg_iou: f64,
    /// Centre-based positives on top of the IoU rule (absent: IoU only, as OpenCOOD).
    /// The anchors of every cell whose centre lies within this distance of a box's
    /// centre (and always of the cell holding it) are positive for that box when their
    /// rotation is the closest to its heading (modulo 180 degrees). On a coarse grid
    /// (1.6 m cells) the IoU rule leaves about one positive per car and none for long
    /// vehicles or cars at 45 degrees; this keeps 1-4 per object whatever its size.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub center_radius_m: Option<f64>,
}

impl AnchorConfig {
    /// Anchors per cell `A`.
    pub fn per_cell(&self) -> usize {
        self.sizes.len() * self.rotations_deg.len()
    }
}

/// Decoding.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PostConfig {
    /// Score threshold (0.2 in V2X-Real).
    pub score_threshold: f64,
    /// Rotated NMS IoU threshold (0.15 in V2X-Real).
    pub nms_iou: f64,
    /// Most boxes kept before NMS.
    pub max_candidates: usize,
    /// Most boxes kept after NMS.
    pub max_detections: usize,
    /// Platt scaling of the kept boxes' scores, fitted on validation for the weights
    /// this config ships with (`v2xpnp eval --calibration`'s `platt`); thresholds and
    /// NMS use the network's own score. None: the sigmoid score as it is.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub score_calibration: Option<ScoreCalibration>,
}

/// Calibrated score `sigmoid(scale * logit(score) + shift)` (Platt scaling): monotone,
/// so the ranking, AP and NMS are those of the raw score.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ScoreCalibration {
    /// Factor on the score's logit (> 0).
    pub scale: f64,
    /// Added to the scaled logit.
    pub shift: f64,
}

impl ScoreCalibration {
    /// The calibrated score of a sigmoid score in `(0, 1)`.
    pub fn apply(&self, score: f32) -> f32 {
        let p = f64::from(score).clamp(1e-6, 1.0 - 1e-6);
        let z = self.scale * (p / (1.0 - p)).ln() + self.shift;
        (1.0 / (1.0 + (-z).exp())) as f32
    }
}

/// Loss weights and parameters.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LossConfig {
    /// Weight of box regression (2.0).
    pub reg_weight: f64,
    /// Weight of classification (1.0).
    pub cls_weight: f64,
    /// Weight of trajectory prediction (2.0).
    pub pred_weight: f64,
    /// Focal loss alpha (0.25).
    pub focal_alpha: f64,
    /// Focal loss gamma (2.0).
    pub focal_gamma: f64,
    /// Smooth L1 beta (1/9).
    pub smooth_l1_beta: f64,
}

impl ModelConfig {
    /// Parses a YAML config; `origin` names the source in errors.
    pub fn from_yaml(text: &str, origin: &str) -> Result<Self, ModelError> {
        let cfg: ModelConfig = serde_norway::from_str(text).map_err(|e| ModelError::Config {
            origin: origin.to_string(),
            reason: e.to_string(),
        })?;
        cfg.validate().map_err(|reason| ModelError::Config {
            origin: origin.to_string(),
            reason,
        })?;
        Ok(cfg)
    }

    /// Loads a YAML config file.
    pub fn load(path: &Path) -> Result<Self, ModelError> {
        let text = std::fs::read_to_string(path).map_err(|e| ModelError::Config {
            origin: path.display().to_string(),
            reason: e.to_string(),
        })?;
        Self::from_yaml(&text, &path.display().to_string())
    }

    /// The shipped `paper` configuration.
    pub fn paper() -> Self {
        // The embedded file is part of the crate and tested to parse.
        #[allow(clippy::expect_used)]
        Self::from_yaml(include_str!("../configs/paper.yaml"), "configs/paper.yaml")
            .expect("configs/paper.yaml is valid")
    }

    /// The shipped `lite` configuration.
    pub fn lite() -> Self {
        #[allow(clippy::expect_used)]
        Self::from_yaml(include_str!("../configs/lite.yaml"), "configs/lite.yaml")
            .expect("configs/lite.yaml is valid")
    }

    /// A small grid for unit tests: 16 m x 16 m of 1 m pillars in front of the
    /// agent, the lite network otherwise.
    #[cfg(test)]
    pub(crate) fn test_small() -> Self {
        let mut cfg = Self::lite();
        cfg.grid.x_min_m = 0.0;
        cfg.grid.x_max_m = 16.0;
        cfg.grid.y_min_m = -8.0;
        cfg.grid.y_max_m = 8.0;
        cfg.grid.voxel_m = 1.0;
        cfg
    }

    /// Checks relations between fields that serde cannot.
    pub fn validate(&self) -> Result<(), String> {
        let g = &self.grid;
        if !(g.voxel_m > 0.0 && g.x_max_m > g.x_min_m && g.y_max_m > g.y_min_m) {
            return Err("grid: need voxel_m > 0, x_max_m > x_min_m, y_max_m > y_min_m".into());
        }
        let b = &self.backbone;
        let total_stride: i64 = b.layer_strides.iter().product();
        if total_stride <= 0
            || g.pillar_cols() % total_stride != 0
            || g.pillar_rows() % total_stride != 0
        {
            return Err(format!(
                "grid: {} x {} pillars must divide by the backbone's total stride {}",
                g.pillar_rows(),
                g.pillar_cols(),
                total_stride
            ));
        }
        let mut cumulative = 1;
        for (stride, up) in b.layer_strides.iter().zip(&b.upsample_strides) {
            cumulative *= stride;
            if *up <= 0 || cumulative / up != g.feature_stride || cumulative % up != 0 {
                return Err(format!(
                    "backbone: every block's stride over its upsample stride must equal feature_stride {}",
                    g.feature_stride
                ));
            }
        }
        let b = &self.backbone;
        let n = b.layer_nums.len();
        if [
            b.layer_strides.len(),
            b.num_filters.len(),
            b.upsample_strides.len(),
            b.num_upsample_filters.len(),
        ]
        .iter()
        .any(|&l| l != n)
        {
            return Err("backbone: layer_nums, layer_strides, num_filters, upsample_strides and num_upsample_filters must have the same length".into());
        }
        let s = &self.spatial;
        if s.windows.len() != s.heads_after_temporal.len()
            || s.windows.len() != s.heads_after_fusion.len()
        {
            return Err("spatial: windows, heads_after_temporal and heads_after_fusion must have the same length".into());
        }
        if b.out_channels % self.compression.ratio != 0 {
            return Err(format!(
                "compression: out_channels {} must divide by ratio {}",
                b.out_channels, self.compression.ratio
            ));
        }
        if b.out_channels % self.temporal.heads != 0 {
            return Err(format!(
                "temporal: out_channels {} must divide by heads {}",
                b.out_channels, self.temporal.heads
            ));
        }
        if self.anchors.per_cell() == 0 {
            return Err("anchors: need at least one size and one rotation".into());
        }
        if let Some(r) = self.anchors.center_radius_m {
            if !(r.is_finite() && r >= 0.0) {
                return Err(format!(
                    "anchors: center_radius_m {r} must be a finite distance >= 0"
                ));
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shipped_configs_parse_and_have_the_paper_sizes() {
        let p = ModelConfig::paper();
        assert_eq!((p.grid.pillar_rows(), p.grid.pillar_cols()), (200, 352));
        assert_eq!((p.grid.feature_rows(), p.grid.feature_cols()), (100, 176));
        assert_eq!(p.backbone.layer_nums, vec![3, 5, 8]);
        assert_eq!(p.backbone.out_channels, 256);
        assert_eq!(p.temporal.history_frames, 5);
        assert_eq!(p.head.future_steps, 6);
        assert_eq!(p.spatial.windows, vec![2, 4, 8]);
        assert_eq!(p.anchors.per_cell(), 2);
        let l = ModelConfig::lite();
        assert_eq!(l.name, "lite");
    }

    #[test]
    fn unknown_keys_are_rejected_naming_the_key() {
        let text =
            include_str!("../configs/lite.yaml").replace("pillars:", "pillars:\n  typo_key: 1");
        let err = ModelConfig::from_yaml(&text, "test.yaml")
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("typo_key") && err.contains("test.yaml"),
            "{err}"
        );
    }
}
