//! The two halves of the network, split where the radio link is.
//!
//! - [`AgentEncoder`] runs on every CAV and RSU: a sweep through the voxelizer, the
//!   pillar net and the backbone gives that frame's BEV feature (cached per frame); the
//!   last `T` frames, warped into the current frame by the agent's own odometry, go
//!   through `blocks` x (temporal attention, self-spatial window attention); the
//!   current frame's fused map is compressed by a 1x1 conv and sent.
//! - [`EgoFusion`] runs on the ego: every received feature is decompressed and warped
//!   into the ego's grid by its relative pose; `blocks` x (heterogeneous multi-agent
//!   attention, window attention) fuse them; the ego's map then takes the vector map in
//!   by map-BEV attention, and the heads give boxes and trajectories.
//!
//! Weight keys: `agent.*` and `ego.*` under the store's root ([`V2xpnp`]). The ego is
//! always agent 0 of a [`FusionInput`].
//!
//! Run the tests: `cargo test --release -p v2xpnp-models network`.

use tch::{nn, Device, Kind, Tensor};

use crate::backbone::Backbone;
use crate::compress::{Compressor, Decompressor, LinkPath};
use crate::config::{GridConfig, ModelConfig};
use crate::error::ModelError;
use crate::fusion::{max_fusion, MultiAgentAttention};
use crate::head::{HeadOutput, Heads};
use crate::map::{MapBatch, MapBevAttention, MapEncoder};
use crate::pillar::PillarEncoder;
use crate::temporal::TemporalAttention;
use crate::voxel::{PillarTensors, Voxelizer};
use crate::warp::warp_to_ego;
use crate::window::{SpatialHeads, WindowAttention};

fn invalid(what: &str, reason: String) -> ModelError {
    ModelError::InvalidInput {
        what: what.to_string(),
        reason,
    }
}

fn dims(x: &Tensor, what: &str, n: usize) -> Result<Vec<i64>, ModelError> {
    let s = x.size();
    if s.len() != n {
        return Err(invalid(what, format!("expected {n} dimensions, got {s:?}")));
    }
    Ok(s)
}

/// The sender half: LiDAR history to one compressed feature.
#[derive(Debug)]
pub struct AgentEncoder {
    voxelizer: Voxelizer,
    pillars: PillarEncoder,
    backbone: Backbone,
    temporal: Vec<(TemporalAttention, WindowAttention)>,
    compressor: Compressor,
    grid: GridConfig,
    device: Device,
}

impl AgentEncoder {
    /// Builds the encoder under `p` (`agent` in [`V2xpnp`]).
    pub fn new(p: nn::Path, cfg: &ModelConfig) -> Result<Self, ModelError> {
        let c = cfg.backbone.out_channels;
        let mut temporal = Vec::with_capacity(cfg.temporal.blocks);
        for i in 0..cfg.temporal.blocks {
            let b = &p / "temporal" / i;
            temporal.push((
                TemporalAttention::new(&b / "time", &cfg.temporal, c)?,
                WindowAttention::new(&b / "spatial", &cfg.spatial, SpatialHeads::AfterTemporal, c)?,
            ));
        }
        Ok(Self {
            voxelizer: Voxelizer::new(&cfg.grid, &cfg.pillars),
            pillars: PillarEncoder::new(&p / "pillars", cfg),
            backbone: Backbone::new(&p / "backbone", cfg),
            temporal,
            compressor: Compressor::new(&p / "compress", cfg),
            grid: cfg.grid.clone(),
            device: p.device(),
        })
    }

    /// The BEV feature of one sweep (points in the agent's model frame).
    ///
    /// # Shapes
    /// returns `[1, C, H, W]`.
    pub fn encode_sweep(
        &self,
        xyz_m: &[[f32; 3]],
        intensity: &[f32],
        train: bool,
    ) -> Result<Tensor, ModelError> {
        let pillars = self.voxelizer.voxelize(xyz_m, intensity)?;
        self.encode_pillars(&pillars.to_tensors(self.device)?, train)
    }

    /// The voxelizer (for batching sweeps in training).
    pub fn voxelizer(&self) -> &Voxelizer {
        &self.voxelizer
    }

    /// BEV features of a batch of voxelized sweeps.
    ///
    /// # Shapes
    /// returns `[B, C, H, W]`, `B = pillars.batch_size`.
    pub fn encode_pillars(
        &self,
        pillars: &PillarTensors,
        train: bool,
    ) -> Result<Tensor, ModelError> {
        let image = self.pillars.forward_t(pillars, train)?; // [B, C0, H0, W0]
        self.backbone.forward_t(&image, train) // [B, C, H, W]
    }

    /// Warps `T` past features of one agent into its current frame.
    ///
    /// `current_from_past[k]` is frame `k`'s model-frame pose in the current model frame as
    /// `(dx, dy, dyaw)`; the current frame itself is `(0, 0, 0)` and is copied exactly.
    ///
    /// # Shapes
    /// `frames`: `[T, C, H, W]` -> `[T, C, H, W]`.
    pub fn align_history(
        &self,
        frames: &Tensor,
        current_from_past: &[(f64, f64, f64)],
    ) -> Result<Tensor, ModelError> {
        Ok(warp_to_ego(frames, current_from_past, &self.grid)?.features)
    }

    /// Temporal fusion of aligned history frames; returns the current (last) frame's
    /// fused feature, uncompressed.
    ///
    /// # Shapes
    /// - `frames`: `[B, T, C, H, W]`, oldest first, the last one current
    /// - `ages_secs`: `[B, T]` f32 (now minus each frame's stamp)
    /// - `frame_mask`: `[B, T]` bool (`false`: no sweep for that frame)
    /// - returns `[B, C, H, W]`
    pub fn fuse_history(
        &self,
        frames: &Tensor,
        ages_secs: &Tensor,
        frame_mask: &Tensor,
        train: bool,
    ) -> Result<Tensor, ModelError> {
        let s = dims(frames, "history frames", 5)?;
        let (b, t, c, h, w) = (s[0], s[1], s[2], s[3], s[4]);
        let missing = frame_mask.f_logical_not()?.f_view([b, t, 1, 1, 1])?;
        let mut x = frames.f_masked_fill(&missing, 0.0)?;
        let blocks = self.temporal.len();
        for (i, (time, spatial)) in self.temporal.iter().enumerate() {
            if i + 1 == blocks {
                // Only the current frame is sent: the last block computes just its
                // queries (exactly the same values) and its window attention.
                let current = time.forward_frame_t(&x, ages_secs, frame_mask, t - 1, train)?; // [B, C, H, W]
                return spatial.forward_t(&current, train);
            }
            x = time.forward_t(&x, ages_secs, frame_mask, train)?; // [B, T, C, H, W]
            x = spatial
                .forward_t(&x.f_reshape([b * t, c, h, w])?, train)? // [B T, C, H, W]
                .f_reshape([b, t, c, h, w])?
                .f_masked_fill(&missing, 0.0)?;
        }
        // No temporal blocks: the current frame as it is.
        Ok(x.f_select(1, t - 1)?) // [B, C, H, W]
    }

    /// The 1x1 compression for the radio link.
    ///
    /// # Shapes
    /// `[B, C, H, W]` -> `[B, C / r, H, W]`.
    pub fn compress(&self, fused: &Tensor) -> Result<Tensor, ModelError> {
        self.compressor.forward(fused)
    }
}

/// How the ego merges agents: the V2XPnP attention or the F-Cooper baseline.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum FusionMode {
    /// Heterogeneous multi-agent attention + window attention.
    Attention,
    /// Element-wise max over agents (F-Cooper).
    Max,
}

/// What the ego fuses.
#[derive(Debug)]
pub struct FusionInput<'a> {
    /// `[B, N, C / r, H, W]` received features; agent 0 is the ego.
    pub features: Tensor,
    /// `ego_from_agent[b][i]`: agent `i`'s model frame in the ego's model frame,
    /// `(dx, dy, dyaw)`; the ego's own is `(0, 0, 0)`.
    pub ego_from_agent: Vec<Vec<(f64, f64, f64)>>,
    /// `[B, N]` i64: 0 CAV, 1 RSU.
    pub agent_types: Tensor,
    /// `[B, N]` bool: present agents (padding and dropped peers are `false`).
    pub agent_mask: Tensor,
    /// The vector map around each ego, when the map branch is used.
    pub map: Option<&'a MapBatch>,
}

/// The receiver half: received features, poses, agent types and map to head outputs.
#[derive(Debug)]
pub struct EgoFusion {
    decompressor: Decompressor,
    blocks: Vec<(MultiAgentAttention, WindowAttention)>,
    map: Option<(MapEncoder, MapBevAttention)>,
    heads: Heads,
    mode: FusionMode,
    cfg: ModelConfig,
}

impl EgoFusion {
    /// Builds the fusion under `p` (`ego` in [`V2xpnp`]).
    pub fn new(p: nn::Path, cfg: &ModelConfig, mode: FusionMode) -> Result<Self, ModelError> {
        let c = cfg.backbone.out_channels;
        let mut blocks = Vec::new();
        if mode == FusionMode::Attention {
            for i in 0..cfg.fusion.blocks {
                let b = &p / "fusion" / i;
                blocks.push((
                    MultiAgentAttention::new(&b / "agents", &cfg.fusion, c)?,
                    WindowAttention::new(
                        &b / "spatial",
                        &cfg.spatial,
                        SpatialHeads::AfterFusion,
                        c,
                    )?,
                ));
            }
        }
        let map = if cfg.map.enabled {
            let m = &p / "map";
            Some((
                MapEncoder::new(&m / "encoder", &cfg.map, c)?,
                MapBevAttention::new(&m / "bev", &cfg.map, &cfg.grid, c)?,
            ))
        } else {
            None
        };
        Ok(Self {
            decompressor: match mode {
                // Only the attention fusion runs multi-step communication.
                FusionMode::Attention => Decompressor::with_frames(&p / "decompress", cfg),
                FusionMode::Max => Decompressor::new(&p / "decompress", cfg),
            },
            blocks,
            map,
            heads: Heads::new(&p / "heads", cfg),
            mode,
            cfg: cfg.clone(),
        })
    }

    /// Decompresses `[B, M, C / r, H, W]` maps, each conditioned on its relative yaw,
    /// and warps them into the ego's grid; returns the maps `[B, M, C, H, W]` and
    /// where each one has content, `[B, M, 1, H, W]` bool.
    fn decompress_warp(
        &self,
        features: &Tensor,
        ego_from: &[Vec<(f64, f64, f64)>],
        path: LinkPath,
        train: bool,
    ) -> Result<(Tensor, Tensor), ModelError> {
        let s = dims(features, "fusion features", 5)?;
        let (b, m, cr, h, w) = (s[0], s[1], s[2], s[3], s[4]);
        if ego_from.len() != b as usize || ego_from.iter().any(|p| p.len() != m as usize) {
            return Err(invalid(
                "fusion ego_from_agent",
                format!("need {b} x {m} poses"),
            ));
        }
        let c = self.cfg.backbone.out_channels;
        let yaws: Vec<f64> = ego_from.iter().flatten().map(|p| p.2).collect();
        let x = self.decompressor.forward_posed_t(
            &features.f_reshape([b * m, cr, h, w])?,
            &yaws,
            path,
            train,
        )?; // [B M, C, H, W]
        let x = x.f_reshape([b, m, c, h, w])?;
        let mut warped = Vec::with_capacity(b as usize);
        let mut masks = Vec::with_capacity(b as usize);
        for (i, poses) in ego_from.iter().enumerate() {
            let wr = warp_to_ego(&x.f_select(0, i as i64)?, poses, &self.cfg.grid)?;
            warped.push(wr.features);
            masks.push(wr.cell_mask);
        }
        Ok((Tensor::f_stack(&warped, 0)?, Tensor::f_stack(&masks, 0)?))
    }

    /// The decompressor (statistics recalibration).
    pub fn decompressor(&self) -> &Decompressor {
        &self.decompressor
    }

    /// The detection and prediction heads (training's detector-only stage 1 runs
    /// them straight on the backbone's map, which has the same shape).
    pub fn heads(&self) -> &Heads {
        &self.heads
    }

    /// Multi-agent fusion of maps already in the ego's grid, then the map branch.
    ///
    /// # Shapes
    /// `x`: `[B, N, C, H, W]`, `cell_mask`: `[B, N, 1, H, W]` -> `[B, C, H, W]`.
    fn fuse_aligned(
        &self,
        x: Tensor,
        cell_mask: &Tensor,
        agent_types: &Tensor,
        agent_mask: &Tensor,
        map: Option<&MapBatch>,
        train: bool,
    ) -> Result<Tensor, ModelError> {
        let s = dims(&x, "aligned features", 5)?;
        let (b, n, c, h, w) = (s[0], s[1], s[2], s[3], s[4]);
        let present = agent_mask.f_view([b, n, 1, 1, 1])?;
        let cell_mask = cell_mask.f_logical_and(&present)?; // [B, N, 1, H, W]
        let mut x = x.f_masked_fill(&cell_mask.f_logical_not()?, 0.0)?;
        let ego = match self.mode {
            FusionMode::Max => max_fusion(&x, &cell_mask)?,
            FusionMode::Attention => {
                let blocks = self.blocks.len();
                for (i, (agents, spatial)) in self.blocks.iter().enumerate() {
                    if i + 1 == blocks {
                        // Only the ego's map goes on: its queries alone (the same values).
                        let ego =
                            agents.forward_ego_t(&x, agent_types, agent_mask, &cell_mask, train)?;
                        x = spatial.forward_t(&ego, train)?.f_unsqueeze(1)?; // [B, 1, C, H, W]
                        break;
                    }
                    x = agents.forward_t(&x, agent_types, agent_mask, &cell_mask, train)?;
                    x = spatial
                        .forward_t(&x.f_reshape([b * n, c, h, w])?, train)?
                        .f_reshape([b, n, c, h, w])?
                        .f_masked_fill(&cell_mask.f_logical_not()?, 0.0)?;
                }
                x.f_select(1, 0)? // [B, C, H, W]: the ego's map
            }
        };
        match (&self.map, map) {
            (Some((encoder, attention)), Some(map)) => {
                let tokens = encoder.forward_t(&map.pieces, &map.piece_mask, train)?; // [B, S, C]
                attention.forward_t(&ego, &tokens, map, train)
            }
            _ => Ok(ego),
        }
    }

    /// The fused BEV feature of the ego, before the heads.
    ///
    /// # Shapes
    /// returns `[B, C, H, W]`.
    pub fn fuse(&self, input: &FusionInput<'_>, train: bool) -> Result<Tensor, ModelError> {
        let (x, cell_mask) = self.decompress_warp(
            &input.features,
            &input.ego_from_agent,
            LinkPath::OneStep,
            train,
        )?;
        self.fuse_aligned(
            x,
            &cell_mask,
            &input.agent_types,
            &input.agent_mask,
            input.map,
            train,
        )
    }

    /// Multi-step communication: every agent sends its last `T` frames' compressed
    /// backbone maps; the ego decompresses them, warps each frame straight into its
    /// own grid, runs the agent's temporal blocks (`temporal`, the same weights as the
    /// senders') per agent there, and fuses the agents as in [`Self::fuse`].
    ///
    /// # Shapes
    /// returns `[B, C, H, W]`.
    pub fn fuse_multi_step(
        &self,
        temporal: &AgentEncoder,
        input: &MultiStepInput<'_>,
        train: bool,
    ) -> Result<Tensor, ModelError> {
        let s = dims(&input.features, "multi-step features", 6)?;
        let (b, n, t, cr, h, w) = (s[0], s[1], s[2], s[3], s[4], s[5]);
        if input.ego_from_frame.len() != b as usize
            || input
                .ego_from_frame
                .iter()
                .any(|a| a.len() != n as usize || a.iter().any(|f| f.len() != t as usize))
        {
            return Err(invalid(
                "multi-step ego_from_frame",
                format!("need {b} x {n} x {t} poses"),
            ));
        }
        let c = self.cfg.backbone.out_channels;
        let flat: Vec<Vec<(f64, f64, f64)>> = input
            .ego_from_frame
            .iter()
            .map(|a| a.iter().flatten().copied().collect())
            .collect();
        let (x, cells) = self.decompress_warp(
            &input.features.f_reshape([b, n * t, cr, h, w])?,
            &flat,
            LinkPath::Frames,
            train,
        )?;
        let frames = x.f_reshape([b * n, t, c, h, w])?;
        let fused = temporal.fuse_history(
            &frames,
            &input.ages_secs.f_reshape([b * n, t])?,
            &input.frame_mask.f_reshape([b * n, t])?,
            train,
        )?; // [B N, C, H, W]
            // Where an agent has content: its current frame's footprint.
        let cell_mask = cells.f_reshape([b, n, t, 1, h, w])?.f_select(2, t - 1)?; // [B, N, 1, H, W]
        self.fuse_aligned(
            fused.f_reshape([b, n, c, h, w])?,
            &cell_mask,
            &input.agent_types,
            &input.agent_mask,
            input.map,
            train,
        )
    }

    /// Multi-step fusion and heads.
    pub fn forward_multi_step_t(
        &self,
        temporal: &AgentEncoder,
        input: &MultiStepInput<'_>,
        train: bool,
    ) -> Result<HeadOutput, ModelError> {
        self.heads
            .forward(&self.fuse_multi_step(temporal, input, train)?)
    }

    /// Fusion and heads.
    pub fn forward_t(
        &self,
        input: &FusionInput<'_>,
        train: bool,
    ) -> Result<HeadOutput, ModelError> {
        self.heads.forward(&self.fuse(input, train)?)
    }
}

/// What the ego fuses in multi-step communication.
#[derive(Debug)]
pub struct MultiStepInput<'a> {
    /// `[B, N, T, C / r, H, W]`: each agent's compressed backbone maps of its last
    /// `T` frames, oldest first (zeros where a frame is missing); agent 0 is the ego.
    pub features: Tensor,
    /// `ego_from_frame[b][i][k]`: agent `i`'s frame `k` model frame in the ego's
    /// current model frame (`(0, 0, 0)` for missing frames).
    pub ego_from_frame: Vec<Vec<Vec<(f64, f64, f64)>>>,
    /// `[B, N, T]` f32: each frame's age relative to that agent's current frame.
    pub ages_secs: Tensor,
    /// `[B, N, T]` bool: present frames (every present agent's last one is).
    pub frame_mask: Tensor,
    /// `[B, N]` i64: 0 CAV, 1 RSU.
    pub agent_types: Tensor,
    /// `[B, N]` bool: present agents.
    pub agent_mask: Tensor,
    /// The vector map around each ego.
    pub map: Option<&'a MapBatch>,
}

/// The whole network in one variable store: `agent.*` and `ego.*`.
#[derive(Debug)]
pub struct V2xpnp {
    /// The sender half.
    pub agent: AgentEncoder,
    /// The receiver half.
    pub ego: EgoFusion,
    /// The configuration it was built from.
    pub cfg: ModelConfig,
}

impl V2xpnp {
    /// Builds both halves under the store's root.
    pub fn new(vs: &nn::VarStore, cfg: &ModelConfig, mode: FusionMode) -> Result<Self, ModelError> {
        let root = vs.root();
        Ok(Self {
            agent: AgentEncoder::new(&root / "agent", cfg)?,
            ego: EgoFusion::new(&root / "ego", cfg, mode)?,
            cfg: cfg.clone(),
        })
    }
}

/// A `[B, N]` bool mask from per-scene flags.
pub fn mask_tensor(mask: &[Vec<bool>], device: Device) -> Result<Tensor, ModelError> {
    let b = mask.len() as i64;
    let n = mask.first().map_or(0, Vec::len) as i64;
    let flat: Vec<bool> = mask.iter().flatten().copied().collect();
    Ok(Tensor::f_from_slice(&flat)?
        .f_view([b, n])?
        .f_to_device(device)?
        .f_to_kind(Kind::Bool)?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn small_lite() -> ModelConfig {
        let mut cfg = ModelConfig::lite();
        // A 32 x 48 m patch of the lite grid: the same layers, a quicker test.
        cfg.grid.x_min_m = -25.6;
        cfg.grid.x_max_m = 25.6;
        cfg.grid.y_min_m = -16.0;
        cfg.grid.y_max_m = 16.0;
        cfg.validate().unwrap();
        cfg
    }

    fn cloud(seed: u64, n: usize) -> (Vec<[f32; 3]>, Vec<f32>) {
        let mut s = seed
            .wrapping_mul(6364136223846793005)
            .wrapping_add(1442695040888963407);
        let mut next = || {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            ((s >> 33) as f64 / (1u64 << 31) as f64) as f32
        };
        let pts: Vec<[f32; 3]> = (0..n)
            .map(|_| {
                [
                    next() * 50.0 - 25.0,
                    next() * 30.0 - 15.0,
                    next() * 3.0 - 2.5,
                ]
            })
            .collect();
        let inten = (0..n).map(|_| next()).collect();
        (pts, inten)
    }

    struct Fixture {
        vs: nn::VarStore,
        net: V2xpnp,
        cfg: ModelConfig,
    }

    fn fixture(mode: FusionMode) -> Fixture {
        tch::manual_seed(0);
        let cfg = small_lite();
        let vs = nn::VarStore::new(Device::Cpu);
        let net = V2xpnp::new(&vs, &cfg, mode).unwrap();
        Fixture { vs, net, cfg }
    }

    /// One agent's compressed feature from `t` sweeps.
    fn agent_feature(f: &Fixture, seed: u64, t: usize, mask: &[bool]) -> Tensor {
        let feats: Vec<Tensor> = (0..t)
            .map(|k| {
                let (p, i) = cloud(seed * 10 + k as u64, 3000);
                f.net
                    .agent
                    .encode_sweep(&p, &i, false)
                    .unwrap()
                    .squeeze_dim(0)
            })
            .collect();
        let frames = Tensor::stack(&feats, 0);
        let poses: Vec<(f64, f64, f64)> = (0..t)
            .map(|k| (-(t as f64 - 1.0 - k as f64) * 2.0, 0.1, 0.0))
            .collect();
        let mut poses = poses;
        poses[t - 1] = (0.0, 0.0, 0.0);
        let aligned = f
            .net
            .agent
            .align_history(&frames, &poses)
            .unwrap()
            .unsqueeze(0);
        let ages =
            Tensor::from_slice(&(0..t).map(|k| (t - 1 - k) as f32 * 0.5).collect::<Vec<_>>())
                .view([1, t as i64]);
        let m = mask_tensor(&[mask.to_vec()], Device::Cpu).unwrap();
        let fused = f
            .net
            .agent
            .fuse_history(&aligned, &ages, &m, false)
            .unwrap();
        f.net.agent.compress(&fused).unwrap()
    }

    fn fusion_input(features: Tensor, mask: Vec<bool>, types: Vec<i64>) -> FusionInput<'static> {
        let n = mask.len();
        let poses = vec![(0..n)
            .map(|i| {
                if i == 0 {
                    (0.0, 0.0, 0.0)
                } else {
                    (3.0 * i as f64, -2.0, 0.2)
                }
            })
            .collect()];
        FusionInput {
            features,
            ego_from_agent: poses,
            agent_types: Tensor::from_slice(&types).view([1, n as i64]),
            agent_mask: mask_tensor(&[mask], Device::Cpu).unwrap(),
            map: None,
        }
    }

    #[test]
    fn shapes_of_both_halves_for_lite() {
        let f = fixture(FusionMode::Attention);
        let (h, w) = (f.cfg.grid.feature_rows(), f.cfg.grid.feature_cols());
        let c = f.cfg.backbone.out_channels;
        let (p, i) = cloud(1, 2000);
        let bev = f.net.agent.encode_sweep(&p, &i, false).unwrap();
        assert_eq!(bev.size(), vec![1, c, h, w]);
        let sent = agent_feature(&f, 1, 5, &[true; 5]);
        assert_eq!(sent.size(), vec![1, c / f.cfg.compression.ratio, h, w]);
        let features = Tensor::stack(&[sent.shallow_clone(), sent.shallow_clone(), sent], 1);
        let out = f
            .net
            .ego
            .forward_t(&fusion_input(features, vec![true; 3], vec![0, 0, 1]), false)
            .unwrap();
        let a = f.cfg.anchors.per_cell() as i64;
        assert_eq!(out.cls.size(), vec![1, a, h, w]);
        assert_eq!(out.reg.size(), vec![1, a * 7, h, w]);
        assert_eq!(
            out.traj.size(),
            vec![1, a, f.cfg.head.future_steps as i64, 2, h, w]
        );
    }

    #[test]
    fn a_missing_history_frame_changes_nothing_whatever_it_holds() {
        let f = fixture(FusionMode::Attention);
        let t = 3;
        let (h, w) = (f.cfg.grid.feature_rows(), f.cfg.grid.feature_cols());
        let c = f.cfg.backbone.out_channels;
        let base = Tensor::randn([1, t, c, h, w], (Kind::Float, Device::Cpu));
        let garbage = base.copy();
        let _ = garbage.narrow(1, 0, 1).fill_(1e6);
        let ages = Tensor::from_slice(&[1.0f32, 0.5, 0.0]).view([1, 3]);
        let mask = mask_tensor(&[vec![false, true, true]], Device::Cpu).unwrap();
        let a = f
            .net
            .agent
            .fuse_history(&base, &ages, &mask, false)
            .unwrap();
        let b = f
            .net
            .agent
            .fuse_history(&garbage, &ages, &mask, false)
            .unwrap();
        assert!(a.equal(&b));
        assert!(a.isfinite().all().int64_value(&[]) == 1);
        // ... while a present frame does matter.
        let all = mask_tensor(&[vec![true, true, true]], Device::Cpu).unwrap();
        let c1 = f.net.agent.fuse_history(&base, &ages, &all, false).unwrap();
        let c2 = f
            .net
            .agent
            .fuse_history(&garbage, &ages, &all, false)
            .unwrap();
        assert!(!c1.allclose(&c2, 1e-5, 1e-5, false));
    }

    #[test]
    fn an_absent_agent_changes_nothing_whatever_it_holds() {
        for mode in [FusionMode::Attention, FusionMode::Max] {
            let f = fixture(mode);
            let ego = agent_feature(&f, 3, 2, &[true, true]);
            let peer = agent_feature(&f, 4, 2, &[true, true]);
            let noise = Tensor::randn_like(&peer) * 1e3;
            let with_peer = |p: &Tensor, present: bool| {
                let features = Tensor::stack(&[ego.shallow_clone(), p.shallow_clone()], 1);
                f.net
                    .ego
                    .forward_t(
                        &fusion_input(features, vec![true, present], vec![0, 1]),
                        false,
                    )
                    .unwrap()
            };
            let a = with_peer(&peer, false);
            let b = with_peer(&noise, false);
            assert!(
                a.cls.equal(&b.cls) && a.reg.equal(&b.reg) && a.traj.equal(&b.traj),
                "{mode:?}"
            );
            // The same, present, changes the output.
            let c = with_peer(&peer, true);
            assert!(!a.cls.allclose(&c.cls, 1e-6, 1e-6, false), "{mode:?}");
        }
    }

    #[test]
    fn inference_is_deterministic_and_survives_save_and_load() {
        let f = fixture(FusionMode::Attention);
        let ego = agent_feature(&f, 5, 2, &[true, true]);
        let features = Tensor::stack(&[ego.shallow_clone(), ego], 1);
        let run = |net: &V2xpnp| {
            net.ego
                .forward_t(
                    &fusion_input(features.shallow_clone(), vec![true, true], vec![0, 0]),
                    false,
                )
                .unwrap()
        };
        let a = run(&f.net);
        let b = run(&f.net);
        assert!(a.cls.equal(&b.cls) && a.traj.equal(&b.traj));

        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("w.safetensors");
        crate::weights::save(&f.vs, &path).unwrap();
        tch::manual_seed(123);
        let mut vs2 = nn::VarStore::new(Device::Cpu);
        let net2 = V2xpnp::new(&vs2, &f.cfg, FusionMode::Attention).unwrap();
        let before = run(&net2);
        assert!(!before.cls.allclose(&a.cls, 1e-6, 1e-6, false));
        crate::weights::load(&mut vs2, &path).unwrap();
        let after = run(&net2);
        assert!(after.cls.equal(&a.cls) && after.reg.equal(&a.reg) && after.traj.equal(&a.traj));
    }

    #[test]
    fn every_parameter_gets_a_gradient() {
        let f = fixture(FusionMode::Attention);
        // Training mode through both halves, with the map branch off (its own test
        // lives in map.rs) so the loss reaches every other parameter.
        let t = 2;
        let feats: Vec<Tensor> = (0..t)
            .map(|k| {
                let (p, i) = cloud(7 + k as u64, 3000);
                f.net
                    .agent
                    .encode_sweep(&p, &i, true)
                    .unwrap()
                    .squeeze_dim(0)
            })
            .collect();
        let frames = f
            .net
            .agent
            .align_history(
                &Tensor::stack(&feats, 0),
                &[(-1.0, 0.0, 0.05), (0.0, 0.0, 0.0)],
            )
            .unwrap()
            .unsqueeze(0);
        let ages = Tensor::from_slice(&[0.5f32, 0.0]).view([1, 2]);
        let mask = mask_tensor(&[vec![true, true]], Device::Cpu).unwrap();
        let fused = f
            .net
            .agent
            .fuse_history(&frames, &ages, &mask, true)
            .unwrap();
        let sent = f.net.agent.compress(&fused).unwrap();
        let features = Tensor::stack(&[sent.shallow_clone(), sent], 1);
        let out = f
            .net
            .ego
            .forward_t(&fusion_input(features, vec![true, true], vec![0, 1]), true)
            .unwrap();
        let loss = out.cls.square().mean(Kind::Float)
            + out.reg.square().mean(Kind::Float)
            + out.traj.square().mean(Kind::Float);
        loss.backward();
        let mut missing = Vec::new();
        for (name, var) in f.vs.variables() {
            if name.starts_with("ego.map.") || !var.requires_grad() {
                continue;
            }
            let g = var.grad();
            if !g.defined() || g.abs().sum(Kind::Float).double_value(&[]) == 0.0 {
                missing.push(name);
            }
        }
        missing.sort();
        assert!(missing.is_empty(), "no gradient for {missing:?}");
    }

    /// A multi-step input of `n` agents with `t` random compressed frames each.
    fn multi_step_input(
        f: &Fixture,
        features: Tensor,
        frame_mask: Vec<Vec<bool>>,
        agent_mask: Vec<bool>,
    ) -> MultiStepInput<'static> {
        let s = features.size();
        let (n, t) = (s[1] as usize, s[2] as usize);
        let _ = f;
        let poses = vec![(0..n)
            .map(|i| {
                (0..t)
                    .map(|k| {
                        let back = (t - 1 - k) as f64;
                        (3.0 * i as f64 - back, -2.0 * i as f64, 0.4 * i as f64)
                    })
                    .collect()
            })
            .collect()];
        let ages: Vec<f32> = (0..n)
            .flat_map(|_| (0..t).map(move |k| (t - 1 - k) as f32 * 0.5))
            .collect();
        let flat: Vec<bool> = frame_mask.iter().flatten().copied().collect();
        MultiStepInput {
            features,
            ego_from_frame: poses,
            ages_secs: Tensor::from_slice(&ages).view([1, n as i64, t as i64]),
            frame_mask: Tensor::from_slice(&flat).view([1, n as i64, t as i64]),
            agent_types: Tensor::from_slice(&(0..n as i64).map(|i| i % 2).collect::<Vec<_>>())
                .view([1, n as i64]),
            agent_mask: mask_tensor(&[agent_mask], Device::Cpu).unwrap(),
            map: None,
        }
    }

    #[test]
    fn multi_step_shapes_and_masks() {
        let f = fixture(FusionMode::Attention);
        let (h, w) = (f.cfg.grid.feature_rows(), f.cfg.grid.feature_cols());
        let cr = f.cfg.backbone.out_channels / f.cfg.compression.ratio;
        let base = Tensor::randn([1, 2, 3, cr, h, w], (Kind::Float, Device::Cpu));
        let run = |x: &Tensor, frames: Vec<Vec<bool>>, agents: Vec<bool>| {
            f.net
                .ego
                .forward_multi_step_t(
                    &f.net.agent,
                    &multi_step_input(&f, x.shallow_clone(), frames, agents),
                    false,
                )
                .unwrap()
        };
        let all = || vec![vec![true; 3]; 2];
        let a = run(&base, all(), vec![true, true]);
        let anchors = f.cfg.anchors.per_cell() as i64;
        assert_eq!(a.cls.size(), vec![1, anchors, h, w]);
        assert!(a.reg.isfinite().all().int64_value(&[]) == 1);
        // A missing frame (the peer's oldest) changes nothing whatever it holds.
        let garbage = base.copy();
        let _ = garbage.narrow(1, 1, 1).narrow(2, 0, 1).fill_(1e4);
        let gap = || vec![vec![true; 3], vec![false, true, true]];
        let b1 = run(&base, gap(), vec![true, true]);
        let b2 = run(&garbage, gap(), vec![true, true]);
        assert!(b1.cls.equal(&b2.cls) && b1.traj.equal(&b2.traj));
        // ... but it does matter when present.
        let b3 = run(&garbage, all(), vec![true, true]);
        assert!(!b3.cls.allclose(&b1.cls, 1e-6, 1e-6, false));
        // An absent agent changes nothing whatever it holds.
        let noise = base.copy();
        let _ = noise.narrow(1, 1, 1).fill_(-3e3);
        let c1 = run(&base, all(), vec![true, false]);
        let c2 = run(&noise, all(), vec![true, false]);
        assert!(c1.cls.equal(&c2.cls) && c1.reg.equal(&c2.reg));
        assert!(!c1.cls.allclose(&a.cls, 1e-6, 1e-6, false));
        // Poses of the wrong count are refused.
        let mut bad = multi_step_input(&f, base.shallow_clone(), all(), vec![true, true]);
        bad.ego_from_frame[0][1].pop();
        assert!(f
            .net
            .ego
            .forward_multi_step_t(&f.net.agent, &bad, false)
            .is_err());
    }

    #[test]
    fn multi_step_is_the_same_parts_in_the_other_order() {
        // The ego alone with one frame: multi-step must equal decompressing the
        // frame, running the agent's temporal block on it, then the ego's fusion.
        let f = fixture(FusionMode::Attention);
        let (h, w) = (f.cfg.grid.feature_rows(), f.cfg.grid.feature_cols());
        let cr = f.cfg.backbone.out_channels / f.cfg.compression.ratio;
        let x = Tensor::randn([1, 1, 1, cr, h, w], (Kind::Float, Device::Cpu));
        let input = MultiStepInput {
            features: x.shallow_clone(),
            ego_from_frame: vec![vec![vec![(0.0, 0.0, 0.0)]]],
            ages_secs: Tensor::zeros([1, 1, 1], (Kind::Float, Device::Cpu)),
            frame_mask: Tensor::ones([1, 1, 1], (Kind::Bool, Device::Cpu)),
            agent_types: Tensor::zeros([1, 1], (Kind::Int64, Device::Cpu)),
            agent_mask: mask_tensor(&[vec![true]], Device::Cpu).unwrap(),
            map: None,
        };
        let got = f
            .net
            .ego
            .fuse_multi_step(&f.net.agent, &input, false)
            .unwrap();
        let dec = f
            .net
            .ego
            .decompressor
            .forward_posed_t(&x.view([1, cr, h, w]), &[0.0], LinkPath::Frames, false)
            .unwrap();
        let temporal = f
            .net
            .agent
            .fuse_history(
                &dec.unsqueeze(1),
                &Tensor::zeros([1, 1], (Kind::Float, Device::Cpu)),
                &Tensor::ones([1, 1], (Kind::Bool, Device::Cpu)),
                false,
            )
            .unwrap();
        let (_, cells) = f
            .net
            .ego
            .decompress_warp(
                &x.view([1, 1, cr, h, w]),
                &[vec![(0.0, 0.0, 0.0)]],
                LinkPath::Frames,
                false,
            )
            .unwrap();
        let want = f
            .net
            .ego
            .fuse_aligned(
                temporal.unsqueeze(1),
                &cells,
                &input.agent_types,
                &input.agent_mask,
                None,
                false,
            )
            .unwrap();
        assert!(got.allclose(&want, 1e-5, 1e-5, false));
    }
}
