//! The network as the nodes and `v2xpnp eval` run it, one step at a time.
//!
//! - Every input is in an agent's **model frame** (`v2xpnp_vocab::geometry`: its
//!   `base_link` levelled and raised by `MODEL_FRAME_HEIGHT_M`; `Pose2` is its pose in
//!   `map`, `points_to_model` moves a cloud into it).
//! - [`Runtime`] holds one variable store with both halves. [`Runtime::encode_frame`]
//!   turns one sweep into its BEV feature (what an agent caches per frame);
//!   [`Runtime::agent_feature`] fuses a history of those frames into the compressed
//!   feature an agent sends; [`Runtime::fuse`] is the ego's half: received features,
//!   relative poses, agent types and the vector map to [`Detection`]s in `map`.
//! - [`History`] keeps an agent's frames and picks the `T` slots of a step.
//!
//! Untrained weights are seeded (`tch::manual_seed(0)`) so that every process of a
//! launch builds the same network.

use std::collections::VecDeque;
use std::path::Path;

use tch::{nn, Device, Kind, Tensor};
use v2xpnp_vocab::{fnv1a, wrap_angle, Pose2, FNV_OFFSET};

use crate::anchors::Anchors;
use crate::config::ModelConfig;
use crate::decode::{decode, DetectedObject};
use crate::error::ModelError;
use crate::head::HeadOutput;
use crate::map::{MapBatch, MapInput, MapPolyline};
use crate::network::{mask_tensor, FusionInput, FusionMode, MultiStepInput, V2xpnp};

fn invalid(what: &str, reason: impl Into<String>) -> ModelError {
    ModelError::InvalidInput {
        what: what.to_string(),
        reason: reason.into(),
    }
}

/// One frame's BEV feature of one agent (before temporal fusion).
#[derive(Debug)]
pub struct FrameFeature {
    /// The sweep's stamp (ns).
    pub stamp_ns: i64,
    /// The agent's model frame at that stamp.
    pub pose: Pose2,
    /// `[1, C, H, W]` on the model's device.
    pub bev: Tensor,
}

/// What the history of one step looks like to the temporal blocks.
#[derive(Debug, Clone, PartialEq)]
pub struct HistoryLayout {
    /// Each slot's pose in the current frame, oldest first (zeros where missing).
    pub current_from_past: Vec<(f64, f64, f64)>,
    /// Each slot's age (s) relative to the current frame.
    pub ages_secs: Vec<f32>,
    /// Which slots hold a frame (the last, current one always does).
    pub mask: Vec<bool>,
}

impl HistoryLayout {
    /// The layout of `slots` (oldest first; the last must be present) given each
    /// present slot's `(stamp_ns, pose)`.
    pub fn new(slots: &[Option<(i64, Pose2)>]) -> Result<Self, ModelError> {
        let Some(Some((now, current))) = slots.last() else {
            return Err(invalid("history", "the current frame is missing"));
        };
        let mut out = Self {
            current_from_past: Vec::with_capacity(slots.len()),
            ages_secs: Vec::with_capacity(slots.len()),
            mask: Vec::with_capacity(slots.len()),
        };
        for s in slots {
            match s {
                Some((t, p)) => {
                    out.current_from_past.push(current.relative(p));
                    out.ages_secs.push(((now - t) as f64 * 1e-9) as f32);
                    out.mask.push(true);
                }
                None => {
                    out.current_from_past.push((0.0, 0.0, 0.0));
                    out.ages_secs.push(0.0);
                    out.mask.push(false);
                }
            }
        }
        Ok(out)
    }
}

/// An agent's recent frames, newest last.
#[derive(Debug, Default)]
pub struct History {
    frames: VecDeque<FrameFeature>,
}

impl History {
    /// An empty history.
    pub fn new() -> Self {
        Self::default()
    }

    /// Number of frames kept.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether no frame is kept.
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Forgets every frame (an agent restart, time jumping back).
    pub fn clear(&mut self) {
        self.frames.clear();
    }

    /// The newest frame's stamp.
    pub fn newest_ns(&self) -> Option<i64> {
        self.frames.back().map(|f| f.stamp_ns)
    }

    /// Adds a frame; frames not newer than the newest are refused, frames older than
    /// `keep_ns` before the new one are forgotten.
    pub fn push(&mut self, frame: FrameFeature, keep_ns: i64) -> Result<(), ModelError> {
        if let Some(newest) = self.newest_ns() {
            if frame.stamp_ns <= newest {
                return Err(invalid(
                    "history",
                    format!(
                        "frame at {} ns is not newer than the newest ({newest} ns)",
                        frame.stamp_ns
                    ),
                ));
            }
        }
        let oldest = frame.stamp_ns - keep_ns;
        self.frames.push_back(frame);
        while self.frames.front().is_some_and(|f| f.stamp_ns < oldest) {
            self.frames.pop_front();
        }
        Ok(())
    }

    /// The `t` slots of a step ending at the newest frame, `period_ns` apart, oldest
    /// first: each slot takes the frame nearest its target time within
    /// `tolerance_ns`, or stays empty.
    pub fn slots(&self, t: usize, period_ns: i64, tolerance_ns: i64) -> Vec<Option<&FrameFeature>> {
        let Some(now) = self.newest_ns() else {
            return vec![None; t];
        };
        (0..t as i64)
            .rev()
            .map(|k| {
                let target = now - k * period_ns;
                self.frames
                    .iter()
                    .filter(|f| (f.stamp_ns - target).abs() <= tolerance_ns)
                    .min_by_key(|f| (f.stamp_ns - target).abs())
            })
            .collect()
    }
}

/// One agent's feature as the ego fuses it.
#[derive(Debug)]
pub struct AgentFeature {
    /// `v2xpnp_vocab::AgentType::code`.
    pub agent_type: u8,
    /// The agent's model frame in map at the feature's stamp.
    pub pose: Pose2,
    /// `[C / r, H, W]` or `[1, C / r, H, W]` (any device).
    pub feature: Tensor,
}

/// One frame an agent sends in multi-step communication.
#[derive(Debug)]
pub struct SentFrame {
    /// The sweep's stamp (ns).
    pub stamp_ns: i64,
    /// The agent's model frame in map at that stamp.
    pub pose: Pose2,
    /// `[C / r, H, W]` or `[1, C / r, H, W]`: the frame's compressed backbone map.
    pub feature: Tensor,
}

/// One agent's frames as the ego fuses them in multi-step communication.
#[derive(Debug)]
pub struct AgentFrames {
    /// `v2xpnp_vocab::AgentType::code`.
    pub agent_type: u8,
    /// The `T` history slots, oldest first; the last (current) one must be present.
    pub frames: Vec<Option<SentFrame>>,
}

/// One detected object in `map`.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Box centre in map (m).
    pub center_m: [f64; 3],
    /// Length, width, height (m).
    pub size_m: [f64; 3],
    /// Heading in map (rad).
    pub yaw_rad: f64,
    /// Score in (0, 1].
    pub score: f32,
    /// Future centres in map (m), `head.future_period_secs` apart, the first one
    /// period ahead.
    pub trajectory_m: Vec<[f64; 2]>,
}

impl Detection {
    /// A detection of the grid of the frame `frame` moved into map.
    pub fn from_local(d: &DetectedObject, frame: &Pose2) -> Self {
        let b = d.box7.map(f64::from);
        let [x, y] = frame.to_map([b[0], b[1]]);
        Self {
            center_m: [x, y, frame.z + b[2]],
            size_m: [b[3], b[4], b[5]],
            yaw_rad: wrap_angle(b[6] + frame.yaw),
            score: d.score,
            trajectory_m: d
                .trajectory
                .iter()
                .map(|p| frame.to_map([f64::from(p[0]), f64::from(p[1])]))
                .collect(),
        }
    }

    /// `[x, y, z, l, w, h, yaw]` in the frame `frame`.
    pub fn box7_in(&self, frame: &Pose2) -> [f32; 7] {
        let [x, y] = frame.to_local([self.center_m[0], self.center_m[1]]);
        [
            x as f32,
            y as f32,
            (self.center_m[2] - frame.z) as f32,
            self.size_m[0] as f32,
            self.size_m[1] as f32,
            self.size_m[2] as f32,
            wrap_angle(self.yaw_rad - frame.yaw) as f32,
        ]
    }
}

/// Both halves of the network with their weights, ready for inference.
#[derive(Debug)]
pub struct Runtime {
    /// The variable store (all weights).
    pub vs: nn::VarStore,
    /// The network.
    pub net: V2xpnp,
    /// Anchors of the grid.
    pub anchors: Anchors,
    /// `<config name>-<16 hex digits of the weights file's hash>` or
    /// `<config name>-untrained`: senders and receivers must agree on it.
    pub model_id: String,
    device: Device,
}

impl Runtime {
    /// Builds the network of `cfg` for `mode` on `device` and loads `weights` (all
    /// tensors, names and shapes checked); `None` leaves the seeded initial weights.
    pub fn load(
        cfg: &ModelConfig,
        weights: Option<&Path>,
        device: Device,
        mode: FusionMode,
    ) -> Result<Self, ModelError> {
        tch::manual_seed(0);
        let mut vs = nn::VarStore::new(device);
        let net = V2xpnp::new(&vs, cfg, mode)?;
        let model_id = match weights {
            Some(path) => {
                crate::weights::load(&mut vs, path)?;
                let bytes = std::fs::read(path).map_err(|e| ModelError::WeightsFile {
                    file: path.display().to_string(),
                    reason: e.to_string(),
                })?;
                format!("{}-{:016x}", cfg.name, fnv1a(FNV_OFFSET, &bytes))
            }
            None => format!("{}-untrained", cfg.name),
        };
        vs.freeze();
        Ok(Self {
            vs,
            net,
            anchors: Anchors::new(&cfg.anchors, &cfg.grid),
            model_id,
            device,
        })
    }

    /// The device the network runs on.
    pub fn device(&self) -> Device {
        self.device
    }

    /// The configuration.
    pub fn cfg(&self) -> &ModelConfig {
        &self.net.cfg
    }

    /// Feature map size `(C / r, H, W)` on the link.
    pub fn link_shape(&self) -> (i64, i64, i64) {
        let cfg = self.cfg();
        (
            crate::compress::compressed_channels(cfg),
            cfg.grid.feature_rows(),
            cfg.grid.feature_cols(),
        )
    }

    /// The BEV feature of one sweep already in the model frame `pose`.
    pub fn encode_frame(
        &self,
        stamp_ns: i64,
        pose: Pose2,
        xyz_model: &[[f32; 3]],
        intensity: &[f32],
    ) -> Result<FrameFeature, ModelError> {
        let bev = tch::no_grad(|| self.net.agent.encode_sweep(xyz_model, intensity, false))?;
        Ok(FrameFeature {
            stamp_ns,
            pose,
            bev,
        })
    }

    /// The compressed feature an agent sends for the history `slots` (oldest first;
    /// the last, current one must be present).
    ///
    /// # Shapes
    /// returns `[1, C / r, H, W]`.
    pub fn agent_feature(&self, slots: &[Option<&FrameFeature>]) -> Result<Tensor, ModelError> {
        let layout = HistoryLayout::new(
            &slots
                .iter()
                .map(|s| s.map(|f| (f.stamp_ns, f.pose)))
                .collect::<Vec<_>>(),
        )?;
        let Some(Some(current)) = slots.last() else {
            return Err(invalid("history", "the current frame is missing"));
        };
        tch::no_grad(|| {
            let frames: Vec<Tensor> = slots
                .iter()
                .map(|s| match s {
                    Some(f) => f.bev.f_squeeze_dim(0),
                    None => Ok(current.bev.f_squeeze_dim(0)?.f_zeros_like()?),
                })
                .collect::<Result<_, _>>()?;
            let aligned = self
                .net
                .agent
                .align_history(&Tensor::f_stack(&frames, 0)?, &layout.current_from_past)?
                .f_unsqueeze(0)?; // [1, T, C, H, W]
            let ages = Tensor::f_from_slice(&layout.ages_secs)?
                .f_view([1, slots.len() as i64])?
                .f_to_device(self.device)?;
            let mask = mask_tensor(std::slice::from_ref(&layout.mask), self.device)?;
            let fused = self.net.agent.fuse_history(&aligned, &ages, &mask, false)?;
            self.net.agent.compress(&fused)
        })
    }

    /// The map input of an ego at `ego` (`None` when the map branch is off or no map
    /// is known).
    pub fn map_input(
        &self,
        map: Option<&[MapPolyline]>,
        ego: &Pose2,
    ) -> Result<Option<MapInput>, ModelError> {
        let cfg = self.cfg();
        match map {
            Some(polylines) if cfg.map.enabled => {
                // ego_from_map: the map frame's pose seen from the ego.
                let inv = Pose2 {
                    x: 0.0,
                    y: 0.0,
                    z: 0.0,
                    yaw: 0.0,
                };
                let (x, y, yaw) = ego.relative(&inv);
                Ok(Some(MapInput::build(
                    polylines,
                    (x, y, yaw),
                    &cfg.grid,
                    &cfg.map,
                )?))
            }
            _ => Ok(None),
        }
    }

    /// A received map as `[C / r, H, W]` f32 on the model's device.
    fn link_tensor(&self, feature: &Tensor, what: &str) -> Result<Tensor, ModelError> {
        let (cr, h, w) = self.link_shape();
        let f = feature.f_reshape([-1])?;
        if f.numel() != (cr * h * w) as usize {
            return Err(invalid(
                "fusion",
                format!(
                    "{what} has {} values, the link carries {cr} x {h} x {w}",
                    f.numel()
                ),
            ));
        }
        Ok(f.f_view([cr, h, w])?
            .f_to_device(self.device)?
            .f_to_kind(Kind::Float)?)
    }

    /// The map batch of one ego.
    fn map_batch(
        &self,
        map: Option<&[MapPolyline]>,
        ego: &Pose2,
    ) -> Result<Option<MapBatch>, ModelError> {
        match self.map_input(map, ego)? {
            Some(m) => Ok(Some(MapBatch::from_inputs(&[&m])?.to_device(self.device)?)),
            None => Ok(None),
        }
    }

    /// Decoded head outputs of one ego, in map.
    fn detections(&self, out: &HeadOutput, ego: &Pose2) -> Result<Vec<Detection>, ModelError> {
        let objects = decode(out, &self.anchors, &self.cfg().post)?;
        Ok(objects
            .into_iter()
            .next()
            .unwrap_or_default()
            .iter()
            .map(|d| Detection::from_local(d, ego))
            .collect())
    }

    /// The message of one frame in multi-step communication: its backbone map
    /// through the same 1x1 compression.
    ///
    /// # Shapes
    /// returns `[1, C / r, H, W]`.
    pub fn frame_message(&self, frame: &FrameFeature) -> Result<Tensor, ModelError> {
        tch::no_grad(|| self.net.agent.compress(&frame.bev))
    }

    /// The ego's half in multi-step communication: `agents[0]` is the ego (its
    /// current frame's pose defines the output grid); every agent's frames are
    /// warped into it and fused over time there, then over agents.
    pub fn fuse_multi_step(
        &self,
        agents: &[AgentFrames],
        map: Option<&[MapPolyline]>,
    ) -> Result<Vec<Detection>, ModelError> {
        let t = self.cfg().temporal.history_frames;
        let Some(Some(ego)) = agents.first().and_then(|a| a.frames.last()) else {
            return Err(invalid("fusion", "no ego frame"));
        };
        let ego_pose = ego.pose;
        let (cr, h, w) = self.link_shape();
        let n = agents.len();
        let mut features = Vec::with_capacity(n * t);
        let mut poses = Vec::with_capacity(n);
        let mut ages = Vec::with_capacity(n * t);
        let mut mask = Vec::with_capacity(n * t);
        let mut types = Vec::with_capacity(n);
        for (i, a) in agents.iter().enumerate() {
            if a.frames.len() != t {
                return Err(invalid(
                    "fusion",
                    format!(
                        "agent {i} has {} frames, the model takes {t}",
                        a.frames.len()
                    ),
                ));
            }
            let Some(Some(current)) = a.frames.last() else {
                return Err(invalid("fusion", format!("agent {i} has no current frame")));
            };
            let mut agent_poses = Vec::with_capacity(t);
            for (k, slot) in a.frames.iter().enumerate() {
                match slot {
                    Some(f) => {
                        features
                            .push(self.link_tensor(&f.feature, &format!("agent {i} frame {k}"))?);
                        agent_poses.push(ego_pose.relative(&f.pose));
                        ages.push(((current.stamp_ns - f.stamp_ns) as f64 * 1e-9) as f32);
                        mask.push(true);
                    }
                    None => {
                        features.push(Tensor::f_zeros([cr, h, w], (Kind::Float, self.device))?);
                        agent_poses.push((0.0, 0.0, 0.0));
                        ages.push(0.0);
                        mask.push(false);
                    }
                }
            }
            poses.push(agent_poses);
            types.push(i64::from(a.agent_type.min(1)));
        }
        let map_batch = self.map_batch(map, &ego_pose)?;
        let (n, t) = (n as i64, t as i64);
        let out = tch::no_grad(|| {
            let input = MultiStepInput {
                features: Tensor::f_stack(&features, 0)?.f_view([1, n, t, cr, h, w])?,
                ego_from_frame: vec![poses],
                ages_secs: Tensor::f_from_slice(&ages)?
                    .f_view([1, n, t])?
                    .f_to_device(self.device)?,
                frame_mask: Tensor::f_from_slice(&mask)?
                    .f_view([1, n, t])?
                    .f_to_device(self.device)?,
                agent_types: Tensor::f_from_slice(&types)?
                    .f_view([1, n])?
                    .f_to_device(self.device)?,
                agent_mask: mask_tensor(&[vec![true; n as usize]], self.device)?,
                map: map_batch.as_ref(),
            };
            self.net
                .ego
                .forward_multi_step_t(&self.net.agent, &input, false)
        })?;
        self.detections(&out, &ego_pose)
    }

    /// The ego's half: `agents[0]` is the ego (its pose defines the output grid),
    /// the others are peers already checked for range and age.
    pub fn fuse(
        &self,
        agents: &[AgentFeature],
        map: Option<&[MapPolyline]>,
    ) -> Result<Vec<Detection>, ModelError> {
        let Some(ego) = agents.first() else {
            return Err(invalid("fusion", "no ego feature"));
        };
        let mut features = Vec::with_capacity(agents.len());
        let mut poses = Vec::with_capacity(agents.len());
        let mut types = Vec::with_capacity(agents.len());
        for (i, a) in agents.iter().enumerate() {
            features.push(self.link_tensor(&a.feature, &format!("feature {i}"))?);
            poses.push(ego.pose.relative(&a.pose));
            types.push(i64::from(a.agent_type.min(1)));
        }
        let map_batch = self.map_batch(map, &ego.pose)?;
        let n = agents.len() as i64;
        let out = tch::no_grad(|| {
            let input = FusionInput {
                features: Tensor::f_stack(&features, 0)?.f_unsqueeze(0)?,
                ego_from_agent: vec![poses],
                agent_types: Tensor::f_from_slice(&types)?
                    .f_view([1, n])?
                    .f_to_device(self.device)?,
                agent_mask: mask_tensor(&[vec![true; agents.len()]], self.device)?,
                map: map_batch.as_ref(),
            };
            self.net.ego.forward_t(&input, false)
        })?;
        self.detections(&out, &ego.pose)
    }
}

#[cfg(test)]
mod tests {
    use nalgebra::{Isometry3, Translation3, UnitQuaternion};
    use v2xpnp_vocab::{points_to_model, AgentType, MODEL_FRAME_HEIGHT_M};

    use super::*;

    fn pose(x: f64, y: f64, yaw: f64) -> Pose2 {
        Pose2 { x, y, z: 0.0, yaw }
    }

    #[test]
    fn points_move_into_the_levelled_model_frame() {
        // A LiDAR 5 m up a pole, tilted down 10 degrees, base at (2, 3) facing +y.
        let base = Isometry3::from_parts(
            Translation3::new(2.0, 3.0, 0.5),
            UnitQuaternion::from_euler_angles(0.0, 0.0, std::f64::consts::FRAC_PI_2),
        );
        let base_from_lidar = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, 5.0),
            UnitQuaternion::from_euler_angles(0.0, 10f64.to_radians(), 0.0),
        );
        let map_from_lidar = base * base_from_lidar;
        let frame = Pose2::model_frame(&base);
        // A point on the ground 10 m in front of the base (in map: (2, 13, 0.5)).
        let lidar_from_map = map_from_lidar.inverse();
        let p = lidar_from_map * nalgebra::Point3::new(2.0, 13.0, 0.5);
        let (mut xyz, mut i) = (Vec::new(), Vec::new());
        points_to_model(
            &map_from_lidar,
            &frame,
            &[[p.x as f32, p.y as f32, p.z as f32], [f32::NAN, 0.0, 0.0]],
            &[0.5, 0.1],
            &mut xyz,
            &mut i,
        );
        assert_eq!(xyz.len(), 1);
        assert_eq!(i, vec![0.5]);
        let q = xyz[0];
        assert!((q[0] - 10.0).abs() < 1e-4, "{q:?}");
        assert!(q[1].abs() < 1e-4, "{q:?}");
        assert!(
            (f64::from(q[2]) + MODEL_FRAME_HEIGHT_M).abs() < 1e-4,
            "{q:?}"
        );
    }

    #[test]
    fn history_slots_pick_the_nearest_frame_or_leave_a_gap() {
        let mut h = History::new();
        for t in [0i64, 500, 1000, 2000] {
            h.push(
                FrameFeature {
                    stamp_ns: t * 1_000_000,
                    pose: pose(t as f64, 0.0, 0.0),
                    bev: Tensor::zeros([1], (Kind::Float, Device::Cpu)),
                },
                10_000_000_000,
            )
            .unwrap();
        }
        let slots = h.slots(4, 500_000_000, 100_000_000);
        let stamps: Vec<Option<i64>> = slots
            .iter()
            .map(|s| s.map(|f| f.stamp_ns / 1_000_000))
            .collect();
        assert_eq!(stamps, vec![Some(500), Some(1000), None, Some(2000)]);
        let layout = HistoryLayout::new(
            &slots
                .iter()
                .map(|s| s.map(|f| (f.stamp_ns, f.pose)))
                .collect::<Vec<_>>(),
        )
        .unwrap();
        assert_eq!(layout.mask, vec![true, true, false, true]);
        assert!((layout.ages_secs[0] - 1.5).abs() < 1e-6);
        assert!((layout.current_from_past[0].0 + 1500.0).abs() < 1e-9);
        let older = FrameFeature {
            stamp_ns: 0,
            pose: pose(0.0, 0.0, 0.0),
            bev: Tensor::zeros([1], (Kind::Float, Device::Cpu)),
        };
        assert!(h.push(older, 10_000_000_000).is_err());
    }

    #[test]
    fn an_untrained_runtime_runs_both_halves_deterministically() {
        let cfg = ModelConfig::lite();
        let rt = Runtime::load(&cfg, None, Device::Cpu, FusionMode::Attention).unwrap();
        // The second runtime gets the first one's tensors: `cargo test` runs tests on
        // threads that share torch's global generator, so two untrained loads are only
        // identical when nothing else draws random numbers in between.
        let mut rt2 = Runtime::load(&cfg, None, Device::Cpu, FusionMode::Attention).unwrap();
        rt2.vs.copy(&rt.vs).unwrap();
        assert_eq!(rt.model_id, "lite-untrained");
        let xyz: Vec<[f32; 3]> = (0..2000)
            .map(|i| {
                let a = i as f32 * 0.01;
                [10.0 * a.cos(), 10.0 * a.sin(), -1.0]
            })
            .collect();
        let inten = vec![0.3; xyz.len()];
        let p = pose(0.0, 0.0, 0.0);
        let f = rt.encode_frame(0, p, &xyz, &inten).unwrap();
        let g = rt2.encode_frame(0, p, &xyz, &inten).unwrap();
        assert!(f.bev.equal(&g.bev));
        let feat = rt.agent_feature(&[None, Some(&f)]).unwrap();
        let (cr, h, w) = rt.link_shape();
        assert_eq!(feat.size(), vec![1, cr, h, w]);
        let agents = [
            AgentFeature {
                agent_type: AgentType::Cav.code(),
                pose: p,
                feature: feat.shallow_clone(),
            },
            AgentFeature {
                agent_type: AgentType::Rsu.code(),
                pose: pose(10.0, 0.0, 1.0),
                feature: feat.shallow_clone(),
            },
        ];
        let a = rt.fuse(&agents, None).unwrap();
        let b = rt.fuse(&agents, None).unwrap();
        assert_eq!(a, b);
        let bad = [AgentFeature {
            agent_type: AgentType::Cav.code(),
            pose: p,
            feature: Tensor::zeros([3], (Kind::Float, Device::Cpu)),
        }];
        assert!(rt.fuse(&bad, None).is_err());

        // Multi-step: T frames per agent, a gap allowed, the current one required.
        let t = cfg.temporal.history_frames;
        let msg = rt.frame_message(&f).unwrap();
        assert_eq!(msg.size(), vec![1, cr, h, w]);
        let frames = |gap: bool, stamp0: i64, at: Pose2| -> Vec<Option<SentFrame>> {
            (0..t)
                .map(|k| {
                    (!(gap && k == 0)).then(|| SentFrame {
                        stamp_ns: stamp0 + k as i64 * 500_000_000,
                        pose: at,
                        feature: msg.shallow_clone(),
                    })
                })
                .collect()
        };
        let agents = [
            AgentFrames {
                agent_type: AgentType::Cav.code(),
                frames: frames(false, 0, p),
            },
            AgentFrames {
                agent_type: AgentType::Rsu.code(),
                frames: frames(true, 0, pose(10.0, 0.0, 1.0)),
            },
        ];
        let a = rt.fuse_multi_step(&agents, None).unwrap();
        assert_eq!(a, rt.fuse_multi_step(&agents, None).unwrap());
        let mut short = frames(false, 0, p);
        short.pop();
        let bad = [AgentFrames {
            agent_type: AgentType::Cav.code(),
            frames: short,
        }];
        assert!(rt.fuse_multi_step(&bad, None).is_err());
        let mut no_current = frames(false, 0, p);
        *no_current.last_mut().unwrap() = None;
        let bad = [AgentFrames {
            agent_type: AgentType::Cav.code(),
            frames: no_current,
        }];
        assert!(rt.fuse_multi_step(&bad, None).is_err());
    }
}

#[cfg(test)]
mod frame_tests {
    use super::*;

    /// A feature seen by an agent lands where the same point is in the ego's grid,
    /// with the poses `Runtime::fuse` passes (`ego.relative(agent)`).
    #[test]
    fn warping_by_relative_model_frames_puts_content_where_the_point_is() {
        let grid = ModelConfig::lite().grid;
        let res = grid.feature_res_m();
        let (h, w) = (grid.feature_rows(), grid.feature_cols());
        let cell = |x: f64, y: f64| {
            (
                ((y - grid.y_min_m) / res).floor() as i64,
                ((x - grid.x_min_m) / res).floor() as i64,
            )
        };
        let ego = Pose2 {
            x: 100.0,
            y: 50.0,
            z: 0.0,
            yaw: 0.3,
        };
        let agent = Pose2 {
            x: 110.0,
            y: 45.0,
            z: 0.0,
            yaw: 0.3 + std::f64::consts::FRAC_PI_2,
        };
        // A point 12 m ahead of the agent, 4 m to its left.
        let local = [12.0 + 0.5 * res, 4.0 + 0.5 * res];
        let in_map = agent.to_map(local);
        let in_ego = ego.to_local(in_map);
        let x = Tensor::zeros([1, 1, h, w], (Kind::Float, Device::Cpu));
        let (r, c) = cell(local[0], local[1]);
        let _ = x.get(0).get(0).get(r).get(c).fill_(1.0);
        let warped = crate::warp::warp_to_ego(&x, &[ego.relative(&agent)], &grid).unwrap();
        let flat = warped.features.reshape([-1]);
        let best = flat.argmax(0, false).int64_value(&[]);
        let (er, ec) = cell(in_ego[0], in_ego[1]);
        assert_eq!(
            (best / w, best % w),
            (er, ec),
            "expected the peak at {in_ego:?}"
        );
    }
}
