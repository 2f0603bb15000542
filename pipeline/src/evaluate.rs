//! `v2xpnp eval`: every method on scenario bags, per collaboration mode, with the
//! same runtime the nodes run ([`v2xpnp_models::runtime`]).
//!
//! | method | what the ego fuses |
//! |---|---|
//! | `no_fusion` | its own feature only |
//! | `late` | every participant runs the model on its own feature; their boxes (with trajectories) go into the ego frame and through NMS |
//! | `early` | the raw points of every participant, moved into the ego's model frame per history frame, through the single-agent path |
//! | `fcooper` | every participant's feature, element-wise max after warping (its own fine-tuned ego weights) |
//! | `v2xpnp` | every participant's feature, heterogeneous multi-agent attention |
//! | `v2xpnp_multistep` | multi-step communication: every participant's last `T` frames, each its backbone map through the 1x1 compression; the ego warps them into its grid, fuses each agent's over time there (the agents' temporal weights), then over agents |
//!
//! Participants: the ego of the mode ([`crate::scene::participants`]) and the peers the mode
//! allows within the communication range at the step (the fusion node's rule).
//! Steps: every 0.5 s with a full history of `T` frames.
//!
//! Each method's steps also go through the fusion node's tracker: identity switches
//! per ground-truth track ([`crate::tracking`]).
//!
//! [`EvalOptions::perturbation`] puts the peers' messages through a faulty link
//! (delay, pose noise, loss, compression: [`crate::perturb`]), the same messages
//! for every method; the ego's own inputs are never touched.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use tch::Device;
use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_eval::report::{MethodInfo, Report};
use v2xpnp_eval::{EvalConfig, Evaluator};
use v2xpnp_models::map::MapPolyline;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::nms::nms;
use v2xpnp_models::runtime::{
    AgentFeature, AgentFrames, Detection, FrameFeature, Runtime, SentFrame,
};
use v2xpnp_models::ModelConfig;
use v2xpnp_vocab::Pose2;

use v2xpnp_vocab::CollaborationMode;

use crate::perturb::{moved, transmit, Perturbation};
use crate::scene::{agent_type, map_polylines, participants, ModelSweep};
use crate::scoring::{score_steps_visible, ScoredStep, Visibility};
use crate::tracking::{track_steps, TrackScore};

/// The methods of the comparison.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Method {
    /// Ego only.
    NoFusion,
    /// Boxes exchanged, merged by NMS.
    Late,
    /// Raw points exchanged.
    Early,
    /// Max fusion of intermediate features.
    FCooper,
    /// Multi-agent attention (the product).
    V2xpnp,
    /// V2XPnP with multi-step communication (frames sent, time fused at the ego).
    V2xpnpMultiStep,
}

impl Method {
    /// All, in the table's order.
    pub const ALL: [Method; 6] = [
        Self::NoFusion,
        Self::Late,
        Self::Early,
        Self::FCooper,
        Self::V2xpnp,
        Self::V2xpnpMultiStep,
    ];

    /// Parses a `--methods` entry.
    pub fn parse(s: &str) -> Option<Self> {
        Self::ALL.into_iter().find(|m| m.key() == s)
    }

    /// The JSON key.
    pub fn key(self) -> &'static str {
        match self {
            Self::NoFusion => "no_fusion",
            Self::Late => "late",
            Self::Early => "early",
            Self::FCooper => "fcooper",
            Self::V2xpnp => "v2xpnp",
            Self::V2xpnpMultiStep => "v2xpnp_multistep",
        }
    }

    fn info(self) -> MethodInfo {
        let label = match self {
            Self::NoFusion => "No Fusion",
            Self::Late => "Late Fusion",
            Self::Early => "Early Fusion",
            Self::FCooper => "F-Cooper",
            Self::V2xpnp => "V2XPnP",
            Self::V2xpnpMultiStep => "V2XPnP multi-step",
        };
        MethodInfo::new(self.key(), label, true, true)
    }
}

/// Everything `v2xpnp eval` needs.
#[derive(Debug, Clone)]
pub struct EvalOptions {
    /// The model.
    pub model: ModelConfig,
    /// V2XPnP weights (also used by no_fusion, late and early).
    pub weights: PathBuf,
    /// F-Cooper weights (required when `fcooper` is evaluated).
    pub fcooper_weights: Option<PathBuf>,
    /// Device.
    pub device: Device,
    /// Bags.
    pub bags: Vec<PathBuf>,
    /// Collaboration modes.
    pub modes: Vec<CollaborationMode>,
    /// Methods.
    pub methods: Vec<Method>,
    /// Metric settings (EPA's score threshold among them).
    pub eval_config: EvalConfig,
    /// Ground truth scored against: seen by the mode's agents, or by the ego alone.
    pub visibility: Visibility,
    /// The tracker the identity switches are measured with (the fusion node's
    /// `track_gate_m`, `track_max_missed`; `period_secs` the model's).
    pub tracker: v2xpnp_eval::TrackerConfig,
    /// Hide the progress bar.
    pub quiet: bool,
    /// Communication faults on the peers' messages ([`crate::perturb`]); the default
    /// is none. Early fusion takes none.
    pub perturbation: Perturbation,
}

/// What an agent sent: its type, its model frame and the compressed feature.
type SentFeature = (u8, Pose2, tch::Tensor);

/// A multi-step frame message: stamp, pose, compressed map.
type FrameMessage = (i64, Pose2, tch::Tensor);

/// Per-bag frame features of one runtime, encoded once per (agent, stamp).
struct FrameCache<'a> {
    rt: &'a Runtime,
    bag: &'a ScenarioBag,
    sweeps: HashMap<(usize, u64), Option<ModelSweep>>,
    frames: HashMap<(usize, u64), Option<FrameFeature>>,
    early: HashMap<(Vec<usize>, usize, u64), Option<FrameFeature>>,
    features: HashMap<(usize, u64), Option<SentFeature>>,
    /// Multi-step messages: each frame's compressed backbone map.
    messages: HashMap<(usize, u64), Option<FrameMessage>>,
}

impl<'a> FrameCache<'a> {
    fn new(rt: &'a Runtime, bag: &'a ScenarioBag) -> Self {
        Self {
            rt,
            bag,
            sweeps: HashMap::new(),
            frames: HashMap::new(),
            early: HashMap::new(),
            features: HashMap::new(),
            messages: HashMap::new(),
        }
    }

    fn sweep(&mut self, agent: usize, stamp: u64) -> Result<Option<&ModelSweep>> {
        if !self.sweeps.contains_key(&(agent, stamp)) {
            let s = self
                .bag
                .sweep(agent, stamp)?
                .map(|s| ModelSweep::from_sweep(&s));
            self.sweeps.insert((agent, stamp), s);
        }
        Ok(self.sweeps[&(agent, stamp)].as_ref())
    }

    fn pose(&mut self, agent: usize, stamp: u64) -> Result<Option<Pose2>> {
        Ok(self.sweep(agent, stamp)?.map(|s| s.pose))
    }

    fn frame(&mut self, agent: usize, stamp: u64) -> Result<()> {
        if self.frames.contains_key(&(agent, stamp)) {
            return Ok(());
        }
        let f = match self.sweep(agent, stamp)? {
            Some(s) => {
                let s = s.clone();
                Some(
                    self.rt
                        .encode_frame(s.stamp_ns, s.pose, &s.xyz_m, &s.intensity)?,
                )
            }
            None => None,
        };
        self.frames.insert((agent, stamp), f);
        Ok(())
    }

    /// Early fusion: every participant's points in `ego`'s frame at `stamp`.
    fn early_frame(&mut self, participants: &[usize], stamp: u64) -> Result<()> {
        let key = (participants.to_vec(), participants[0], stamp);
        if self.early.contains_key(&key) {
            return Ok(());
        }
        let Some(ego) = self.pose(participants[0], stamp)? else {
            self.early.insert(key, None);
            return Ok(());
        };
        let (mut xyz, mut inten) = (Vec::new(), Vec::new());
        for &a in participants {
            if let Some(s) = self.sweep(a, stamp)? {
                s.moved_to(&ego, &mut xyz, &mut inten);
            }
        }
        let f = self.rt.encode_frame(stamp as i64, ego, &xyz, &inten)?;
        self.early.insert(key, Some(f));
        Ok(())
    }
}

fn slot_stamps(t: u64, cfg: &ModelConfig) -> Vec<u64> {
    let period = (cfg.temporal.frame_period_secs * 1e9).round() as u64;
    (0..cfg.temporal.history_frames as u64)
        .rev()
        .filter_map(|k| t.checked_sub(k * period))
        .collect()
}

/// The feature `agent` sends at `t` (None without a current sweep), computed once.
fn agent_feature(c: &mut FrameCache<'_>, agent: usize, t: u64) -> Result<Option<AgentFeature>> {
    if !c.features.contains_key(&(agent, t)) {
        let stamps = slot_stamps(t, c.rt.cfg());
        for &s in &stamps {
            c.frame(agent, s)?;
        }
        let slots: Vec<Option<&FrameFeature>> = stamps
            .iter()
            .map(|s| c.frames[&(agent, *s)].as_ref())
            .collect();
        let value = match slots.last() {
            Some(Some(current)) => Some((
                agent_type(&c.bag.agents[agent]),
                current.pose,
                c.rt.agent_feature(&slots)?,
            )),
            _ => None,
        };
        c.features.insert((agent, t), value);
    }
    Ok(c.features[&(agent, t)]
        .as_ref()
        .map(|(agent_type, pose, f)| AgentFeature {
            agent_type: *agent_type,
            pose: *pose,
            feature: f.shallow_clone(),
        }))
}

/// Bytes of one BevFeature message (CDR, F16 + LZ4 payload) carrying `feature`
/// (`[frames, C / r, H, W]` or `[C / r, H, W]`), the way the agent node sends it.
pub fn feature_message_bytes(feature: &tch::Tensor, frames: u32) -> Result<usize> {
    use v2xpnp_msgs::feature::{encode, Codec, Dtype, Shape};
    let values: Vec<f32> = Vec::<f32>::try_from(
        feature
            .to_device(Device::Cpu)
            .to_kind(tch::Kind::Float)
            .reshape([-1]),
    )?;
    let per_frame = values.len() / frames.max(1) as usize;
    let size = feature.size();
    let (h, w) = (size[size.len() - 2] as u32, size[size.len() - 1] as u32);
    let shape = Shape {
        frames,
        channels: (per_frame / (h as usize * w as usize)) as u32,
        height: h,
        width: w,
    };
    let mut msg = v2xpnp_msgs::v2xpnp_msgs::BevFeature {
        frame_stamps: vec![Default::default(); frames as usize],
        frame_poses: vec![Default::default(); frames as usize],
        ..Default::default()
    };
    encode(&mut msg, shape, &values, Dtype::F16, Codec::Lz4)?;
    Ok(v2xpnp_msgs::cdr::encode(&msg)?.len())
}

/// Bytes of a box list as late fusion exchanges it: box (7), score and trajectory
/// (`T_f` x 2) as f32 per object, plus a 64-byte header.
fn boxes_bytes(n: usize, future_steps: usize) -> usize {
    64 + n * 4 * (7 + 1 + 2 * future_steps)
}

/// Mean bytes one agent sends per step.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct LinkBytes {
    /// Bytes summed over messages.
    pub bytes: u64,
    /// Messages (one per sending peer per step).
    pub messages: u64,
}

impl LinkBytes {
    fn add(&mut self, bytes: usize) {
        self.bytes += bytes as u64;
        self.messages += 1;
    }

    /// Mean bytes per message (0 without messages).
    pub fn mean(&self) -> f64 {
        if self.messages == 0 {
            0.0
        } else {
            self.bytes as f64 / self.messages as f64
        }
    }
}

/// What `agent` sends at `t` in multi-step communication: its frames of the step's
/// slots (`None` when the current one is missing).
fn agent_frames(c: &mut FrameCache<'_>, agent: usize, t: u64) -> Result<Option<AgentFrames>> {
    let stamps = slot_stamps(t, c.rt.cfg());
    let mut frames = Vec::with_capacity(stamps.len());
    for &s in &stamps {
        if !c.messages.contains_key(&(agent, s)) {
            c.frame(agent, s)?;
            let m = match &c.frames[&(agent, s)] {
                Some(f) => Some((f.stamp_ns, f.pose, c.rt.frame_message(f)?)),
                None => None,
            };
            c.messages.insert((agent, s), m);
        }
        frames.push(
            c.messages[&(agent, s)]
                .as_ref()
                .map(|(stamp, pose, f)| SentFrame {
                    stamp_ns: *stamp,
                    pose: *pose,
                    feature: f.shallow_clone(),
                }),
        );
    }
    if !matches!(frames.last(), Some(Some(_))) {
        return Ok(None);
    }
    Ok(Some(AgentFrames {
        agent_type: agent_type(&c.bag.agents[agent]),
        frames,
    }))
}

fn late_merge(rt: &Runtime, ego: &Pose2, dets: Vec<Detection>) -> Vec<Detection> {
    let boxes: Vec<[f32; 7]> = dets.iter().map(|d| d.box7_in(ego)).collect();
    let scores: Vec<f32> = dets.iter().map(|d| d.score).collect();
    let post = &rt.cfg().post;
    nms(&boxes, &scores, post.nms_iou, post.max_detections)
        .into_iter()
        .map(|i| dets[i].clone())
        .collect()
}

/// A peer's message as it reaches the ego at one step: who sent it, its stamp (the
/// step's, or earlier under a delay) and the pose it was computed at, as sent and as
/// the ego believes it (pose noise).
#[derive(Debug, Clone, Copy)]
struct PeerMessage {
    agent: usize,
    stamp: u64,
    pose: Pose2,
    believed: Pose2,
}

/// The messages of the peers `peers` that reach the ego (at `ego_pose`) for its step
/// `t` under `perturb`: not lost, with a sweep at the message's stamp, and within the
/// communication range by the pose the ego believes (the fusion node's rule).
fn peer_messages(
    c: &mut FrameCache<'_>,
    peers: &[usize],
    ego_pose: &Pose2,
    t: u64,
    perturb: &Perturbation,
) -> Result<Vec<PeerMessage>> {
    let range = c.rt.cfg().fusion.comm_range_m;
    let mut out = Vec::with_capacity(peers.len());
    for &agent in peers {
        let Some(stamp) = perturb.message_stamp(c.bag.cloud_stamps(), t) else {
            continue;
        };
        if perturb.dropped(agent, stamp) {
            continue;
        }
        let Some(pose) = c.pose(agent, stamp)? else {
            continue;
        };
        let believed = perturb.believed_pose(agent, stamp, pose);
        if believed.distance(ego_pose) <= range {
            out.push(PeerMessage {
                agent,
                stamp,
                pose,
                believed,
            });
        }
    }
    Ok(out)
}

/// What the ego receives of `feature` (and the message's bytes): as computed and
/// counted as the agent node's `F16` + LZ4 message without `--compression`, else
/// through [`transmit`].
fn received(
    feature: tch::Tensor,
    frames: u32,
    perturb: &Perturbation,
) -> Result<(tch::Tensor, usize)> {
    match perturb.compression {
        None => {
            let bytes = feature_message_bytes(&feature, frames)?;
            Ok((feature, bytes))
        }
        Some(c) => transmit(&feature, c),
    }
}

/// One method's steps on one bag and mode, the peers' messages under `perturb`.
fn run_method(
    method: Method,
    c: &mut FrameCache<'_>,
    mode: CollaborationMode,
    map: Option<&[MapPolyline]>,
    pb: &ProgressBar,
    link: &mut LinkBytes,
    perturb: &Perturbation,
) -> Result<Vec<ScoredStep>> {
    let bag = c.bag;
    let rt = c.rt;
    if method == Method::Early && !perturb.is_none() {
        bail!("early fusion takes no delay, pose noise, message loss or compression");
    }
    let (ego, all) = participants(mode, bag)
        .with_context(|| format!("{}: no ego for mode {}", bag.path().display(), mode.name()))?;
    let sample_cfg = SampleConfig {
        history_frames: rt.cfg().temporal.history_frames,
        ..SampleConfig::default()
    };
    let mut out = Vec::new();
    for t in bag.step_stamps(&sample_cfg) {
        pb.inc(1);
        if bag.objects_at(t, &sample_cfg).is_empty() {
            continue;
        }
        let Some(ego_pose) = c.pose(ego, t)? else {
            continue;
        };
        let peers = peer_messages(c, &all[1..], &ego_pose, t, perturb)?;
        let detections = match method {
            Method::NoFusion => match agent_feature(c, ego, t)? {
                Some(f) => rt.fuse(&[f], map)?,
                None => continue,
            },
            Method::V2xpnp | Method::FCooper => {
                let Some(own) = agent_feature(c, ego, t)? else {
                    continue;
                };
                let mut feats = vec![own];
                for m in &peers {
                    if let Some(f) = agent_feature(c, m.agent, m.stamp)? {
                        let (feature, bytes) = received(f.feature, 1, perturb)?;
                        link.add(bytes);
                        feats.push(AgentFeature {
                            pose: m.believed,
                            feature,
                            ..f
                        });
                    }
                }
                rt.fuse(&feats, map)?
            }
            Method::V2xpnpMultiStep => {
                let Some(own) = agent_frames(c, ego, t)? else {
                    continue;
                };
                let mut agents = vec![own];
                for m in &peers {
                    if let Some(mut a) = agent_frames(c, m.agent, m.stamp)? {
                        let present: Vec<usize> = (0..a.frames.len())
                            .filter(|&k| a.frames[k].is_some())
                            .collect();
                        let maps: Vec<tch::Tensor> = a
                            .frames
                            .iter()
                            .flatten()
                            .map(|f| f.feature.shallow_clone())
                            .collect();
                        // One message carries every frame (one scale for them all).
                        let (sent, bytes) =
                            received(tch::Tensor::cat(&maps, 0), maps.len() as u32, perturb)?;
                        link.add(bytes);
                        for (i, k) in present.into_iter().enumerate() {
                            if let Some(f) = a.frames[k].as_mut() {
                                f.pose = perturb.believed_pose(m.agent, f.stamp_ns as u64, f.pose);
                                if perturb.compression.is_some() {
                                    f.feature = sent.narrow(0, i as i64, 1);
                                }
                            }
                        }
                        agents.push(a);
                    }
                }
                rt.fuse_multi_step(&agents, map)?
            }
            Method::Late => {
                let mut dets = Vec::new();
                if let Some(f) = agent_feature(c, ego, t)? {
                    dets.extend(rt.fuse(&[f], map)?);
                }
                for m in &peers {
                    if let Some(f) = agent_feature(c, m.agent, m.stamp)? {
                        let own = rt.fuse(&[f], map)?;
                        link.add(boxes_bytes(own.len(), rt.cfg().head.future_steps));
                        dets.extend(
                            own.into_iter()
                                .map(|d| moved_detection(d, &m.pose, &m.believed)),
                        );
                    }
                }
                late_merge(rt, &ego_pose, dets)
            }
            Method::Early => {
                let parts: Vec<usize> = std::iter::once(ego)
                    .chain(peers.iter().map(|m| m.agent))
                    .collect();
                let stamps = slot_stamps(t, rt.cfg());
                for &s in &stamps {
                    c.early_frame(&parts, s)?;
                }
                for &a in &parts[1..] {
                    // The newest sweep of each peer (x, y, z, intensity as f32).
                    if let Some(s) = c.sweep(a, t)? {
                        link.add(16 * s.xyz_m.len());
                    }
                }
                let slots: Vec<Option<&FrameFeature>> = stamps
                    .iter()
                    .map(|s| c.early[&(parts.clone(), parts[0], *s)].as_ref())
                    .collect();
                if !matches!(slots.last(), Some(Some(_))) {
                    continue;
                }
                let feature = rt.agent_feature(&slots)?;
                rt.fuse(
                    &[AgentFeature {
                        agent_type: agent_type(&bag.agents[ego]),
                        pose: ego_pose,
                        feature,
                    }],
                    map,
                )?
            }
        };
        out.push(ScoredStep {
            stamp_ns: t,
            ego: ego_pose,
            detections,
        });
    }
    Ok(out)
}

/// A peer's detection placed with the pose the ego believes (`to`) instead of the
/// one the peer computed it at (`from`): box, heading and trajectory moved together.
fn moved_detection(mut d: Detection, from: &Pose2, to: &Pose2) -> Detection {
    if from == to {
        return d;
    }
    let [x, y] = moved([d.center_m[0], d.center_m[1]], from, to);
    d.center_m[0] = x;
    d.center_m[1] = y;
    d.yaw_rad = v2xpnp_vocab::wrap_angle(d.yaw_rad + to.yaw - from.yaw);
    for p in &mut d.trajectory_m {
        *p = moved(*p, from, to);
    }
    d
}

/// The steps `method` gives on `bag` in `mode` with the runtime `rt`, each with its
/// detections in `map`: what [`evaluate`] scores (the node tests compare the fusion
/// node's outputs with them).
///
/// # Errors
///
/// A bag that cannot be read, a mode without an ego, the model failing.
pub fn method_steps(
    rt: &Runtime,
    bag: &ScenarioBag,
    mode: CollaborationMode,
    method: Method,
) -> Result<Vec<ScoredStep>> {
    method_steps_perturbed(rt, bag, mode, method, &Perturbation::default())
}

/// [`method_steps`] with the peers' messages under `perturb` ([`crate::perturb`]).
///
/// # Errors
///
/// As [`method_steps`]; early fusion with a perturbation.
pub fn method_steps_perturbed(
    rt: &Runtime,
    bag: &ScenarioBag,
    mode: CollaborationMode,
    method: Method,
    perturb: &Perturbation,
) -> Result<Vec<ScoredStep>> {
    let map = bag.map.as_ref().map(map_polylines);
    let mut cache = FrameCache::new(rt, bag);
    let mut link = LinkBytes::default();
    run_method(
        method,
        &mut cache,
        mode,
        map.as_deref(),
        &ProgressBar::hidden(),
        &mut link,
        perturb,
    )
}

/// Evaluates every method on every bag and mode.
pub fn evaluate(opts: &EvalOptions) -> Result<Evaluation> {
    if opts.bags.is_empty() {
        bail!("no bags to evaluate");
    }
    if !opts.perturbation.is_none() && opts.methods.contains(&Method::Early) {
        bail!(
            "early fusion takes no delay, pose noise, message loss or compression (--methods without early)"
        );
    }
    let main = Runtime::load(
        &opts.model,
        Some(&opts.weights),
        opts.device,
        FusionMode::Attention,
    )?;
    let fcooper = if opts.methods.contains(&Method::FCooper) {
        let path = opts.fcooper_weights.as_ref().context(
            "fcooper needs its weights (--fcooper-weights, default models/weights/lite_fcooper.safetensors)",
        )?;
        Some(Runtime::load(
            &opts.model,
            Some(path),
            opts.device,
            FusionMode::Max,
        )?)
    } else {
        None
    };
    let bags: Vec<ScenarioBag> = opts
        .bags
        .iter()
        .map(|p| ScenarioBag::open(p).with_context(|| format!("evaluation bag {}", p.display())))
        .collect::<Result<_>>()?;
    let sample_cfg = SampleConfig {
        history_frames: opts.model.temporal.history_frames,
        ..SampleConfig::default()
    };
    let total: usize = bags
        .iter()
        .map(|b| b.step_stamps(&sample_cfg).len())
        .sum::<usize>()
        * opts.modes.len()
        * opts.methods.len();
    let pb = if opts.quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total as u64)
    };
    pb.set_style(
        ProgressStyle::with_template(
            "eval [{elapsed_precise}] {wide_bar} {pos}/{len} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let mut evals: HashMap<(CollaborationMode, Method), Evaluator> = HashMap::new();
    let mut links: HashMap<(CollaborationMode, Method), LinkBytes> = HashMap::new();
    let mut tracks: HashMap<(CollaborationMode, Method), TrackScore> = HashMap::new();
    for bag in &bags {
        let map = bag.map.as_ref().map(map_polylines);
        let mut main_cache = FrameCache::new(&main, bag);
        let mut fcooper_cache = fcooper.as_ref().map(|rt| FrameCache::new(rt, bag));
        for &mode in &opts.modes {
            if participants(mode, bag).is_none() {
                continue;
            }
            for &method in &opts.methods {
                pb.set_message(format!("{} {}", mode.label(), method.key()));
                let cache = match (method, fcooper_cache.as_mut()) {
                    (Method::FCooper, Some(c)) => c,
                    _ => &mut main_cache,
                };
                let link = links.entry((mode, method)).or_default();
                let steps = run_method(
                    method,
                    cache,
                    mode,
                    map.as_deref(),
                    &pb,
                    link,
                    &opts.perturbation,
                )?;
                tracks
                    .entry((mode, method))
                    .or_default()
                    .merge(&track_steps(
                        bag,
                        &steps,
                        mode,
                        opts.visibility,
                        opts.tracker,
                    )?);
                evals
                    .entry((mode, method))
                    .or_insert_with(|| Evaluator::new(opts.eval_config.clone()))
                    .merge(&score_steps_visible(
                        bag,
                        &steps,
                        mode,
                        &opts.eval_config,
                        opts.visibility,
                    )?)?;
            }
        }
    }
    let mut report = Report::new();
    let mut calibration = Vec::new();
    for &mode in &opts.modes {
        for &method in &opts.methods {
            if let Some(e) = evals.get(&(mode, method)) {
                report.insert(mode, method.info(), e.metrics());
                calibration.push((mode, method.key().to_string(), e.calibration()));
            }
        }
    }
    pb.finish_and_clear();
    let mut bytes = Vec::new();
    let mut id_switches = Vec::new();
    for &mode in &opts.modes {
        for &method in &opts.methods {
            if let Some(t) = tracks.get(&(mode, method)) {
                id_switches.push((mode, method.key().to_string(), t.clone()));
            }
            bytes.push((
                mode,
                method.key().to_string(),
                links.get(&(mode, method)).copied().unwrap_or_default(),
            ));
        }
    }
    Ok(Evaluation {
        report,
        bytes,
        calibration,
        id_switches,
    })
}

/// What `evaluate` measured.
#[derive(Debug, Clone)]
pub struct Evaluation {
    /// Metrics per mode and method.
    pub report: Report,
    /// Bytes per peer message per mode and method.
    pub bytes: Vec<(CollaborationMode, String, LinkBytes)>,
    /// Score reliability and duplicates per mode and method.
    pub calibration: Vec<(CollaborationMode, String, v2xpnp_eval::Calibration)>,
    /// Identity switches per mode and method, with the tracker and with new ids
    /// every step.
    pub id_switches: Vec<(CollaborationMode, String, TrackScore)>,
}

impl Evaluation {
    /// A Markdown table of the scores' calibration: expected calibration error at IoU
    /// 0.5, duplicate detections per 100 ground-truth objects and the Platt scaling
    /// that would calibrate the scores (`post.score_calibration`).
    pub fn calibration_table(&self) -> String {
        let mut out = String::from(
            "| Mode | Method | detections | ECE | duplicates per 100 objects | Platt scale, shift |\n|---|---|---:|---:|---:|---:|\n",
        );
        for (mode, method, c) in &self.calibration {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {:.1} | {} |\n",
                mode.label(),
                method,
                c.detections,
                c.ece.map_or("-".to_string(), |e| format!("{e:.3}")),
                100.0 * c.duplicates as f64 / c.ground_truth.max(1) as f64,
                c.platt.map_or("-".to_string(), |p| format!(
                    "{:.3}, {:.3}",
                    p.scale, p.shift
                ))
            ));
        }
        out
    }

    /// The calibration as JSON: `mode -> method -> Calibration`.
    pub fn calibration_json(&self) -> Result<String> {
        let mut map: std::collections::BTreeMap<&str, std::collections::BTreeMap<&str, _>> =
            std::collections::BTreeMap::new();
        for (mode, method, c) in &self.calibration {
            map.entry(mode.name())
                .or_default()
                .insert(method.as_str(), c);
        }
        Ok(serde_json::to_string_pretty(&map)?)
    }

    /// A Markdown table of the identity switches: per 100 ground-truth tracks and per
    /// repeated match (a ground-truth object matched again after its first match),
    /// with the tracker's ids and with new ids every step.
    pub fn id_switches_table(&self) -> String {
        let mut out = String::from(
            "| Mode | Method | GT tracks | matched GT boxes | ID switches | per 100 GT tracks | per repeated match | per-step ids: switches | per 100 GT tracks |\n|---|---|---:|---:|---:|---:|---:|---:|---:|\n",
        );
        let pct = |v: Option<f64>| v.map_or("-".to_string(), |v| format!("{v:.1}"));
        for (mode, method, t) in &self.id_switches {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {}% | {} | {} |\n",
                mode.label(),
                method,
                t.tracked.tracks,
                t.tracked.matches,
                t.tracked.switches,
                pct(t.tracked.per_100_tracks()),
                pct(t.tracked.switch_rate()),
                t.per_step.switches,
                pct(t.per_step.per_100_tracks()),
            ));
        }
        out
    }

    /// A Markdown table of the bytes each peer sends per step.
    pub fn bytes_table(&self) -> String {
        let mut out = String::from(
            "| Mode | Method | bytes per peer per step | messages |\n|---|---|---:|---:|\n",
        );
        for (mode, method, b) in &self.bytes {
            out.push_str(&format!(
                "| {} | {} | {:.0} | {} |\n",
                mode.label(),
                method,
                b.mean(),
                b.messages
            ));
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use std::path::Path;

    use super::*;
    use crate::perturb::{Compression, PoseNoise};

    const MS: u64 = 1_000_000;

    /// What `v2xpnp simulate --preset vc --seed 2 --duration-secs 3 --beams 16
    /// --azimuth-resolution-deg 1.0` writes: steps at 2.0 and 2.5 s, 4 agents.
    fn bag(dir: &Path) -> ScenarioBag {
        let path = dir.join("vc.mcap");
        let mut cfg = v2xpnp_sim::ScenarioConfig::preset(v2xpnp_sim::Preset::Vc);
        cfg.seed = 2;
        cfg.duration_secs = 3.0;
        for lidar in [&mut cfg.cav_lidar, &mut cfg.rsu_lidar] {
            lidar.beams = 16;
            lidar.azimuth_resolution_deg = 1.0;
        }
        let scenario = v2xpnp_sim::Scenario::new(cfg).unwrap();
        let mut writer =
            v2xpnp_rosbag::BagWriter::create_file(&path, v2xpnp_rosbag::WriterOptions::default())
                .unwrap();
        v2xpnp_data::simbag::write_scenario(&scenario, "vc", &mut writer, &mut |_| {}).unwrap();
        writer.finish().unwrap();
        ScenarioBag::open(&path).unwrap()
    }

    /// The shipped lite model.
    fn runtime() -> Runtime {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
        let cfg = ModelConfig::load(&root.join("models/configs/lite.yaml")).unwrap();
        Runtime::load(
            &cfg,
            Some(&root.join("models/weights/lite.safetensors")),
            Device::Cpu,
            FusionMode::Attention,
        )
        .unwrap()
    }

    fn steps(rt: &Runtime, bag: &ScenarioBag, method: Method, p: &Perturbation) -> Vec<ScoredStep> {
        method_steps_perturbed(rt, bag, CollaborationMode::Vc, method, p).unwrap()
    }

    fn boxes(steps: &[ScoredStep]) -> usize {
        steps.iter().map(|s| s.detections.len()).sum()
    }

    #[test]
    fn zero_perturbation_gives_the_steps_of_no_option() {
        let dir = tempfile::tempdir().unwrap();
        let (bag, rt) = (bag(dir.path()), runtime());
        let zero = Perturbation {
            delay_ns: 0,
            send_period_ns: 500 * MS,
            pose_noise: Some(PoseNoise::default()),
            loss: 0.0,
            // f32 through the codec and back: the values as computed.
            compression: Some(Compression::F32),
            seed: 11,
        };
        for method in [Method::Late, Method::V2xpnp, Method::V2xpnpMultiStep] {
            let clean = method_steps(&rt, &bag, CollaborationMode::Vc, method).unwrap();
            assert_eq!(clean.len(), 2, "{method:?}");
            assert!(boxes(&clean) > 0, "{method:?}");
            assert_eq!(steps(&rt, &bag, method, &zero), clean, "{method:?}");
        }
        // Early fusion takes no perturbation.
        let err = method_steps_perturbed(
            &rt,
            &bag,
            CollaborationMode::Vc,
            Method::Early,
            &Perturbation { loss: 0.5, ..zero },
        )
        .unwrap_err();
        assert!(err.to_string().contains("early fusion"), "{err}");
    }

    #[test]
    fn all_messages_lost_is_no_fusion_and_noise_is_seeded() {
        let dir = tempfile::tempdir().unwrap();
        let (bag, rt) = (bag(dir.path()), runtime());
        let none = Perturbation::default();
        let alone = steps(&rt, &bag, Method::NoFusion, &none);
        let lost = Perturbation { loss: 1.0, ..none };
        assert_eq!(steps(&rt, &bag, Method::V2xpnp, &lost), alone);
        assert_eq!(steps(&rt, &bag, Method::Late, &lost), alone);
        assert_ne!(
            steps(&rt, &bag, Method::V2xpnp, &none),
            alone,
            "peers change it"
        );
        // The ego's own inputs are never perturbed.
        let noisy = |seed| Perturbation {
            pose_noise: Some(PoseNoise {
                xy_m: 1.0,
                yaw_deg: 1.0,
            }),
            delay_ns: 300 * MS,
            compression: Some(Compression::I4),
            seed,
            ..none
        };
        assert_eq!(steps(&rt, &bag, Method::NoFusion, &noisy(3)), alone);
        for method in [Method::Late, Method::V2xpnp] {
            let a = steps(&rt, &bag, method, &noisy(3));
            assert_eq!(a, steps(&rt, &bag, method, &noisy(3)), "{method:?}: seeded");
            assert_ne!(
                a,
                steps(&rt, &bag, method, &noisy(4)),
                "{method:?}: another seed"
            );
            assert_ne!(a, steps(&rt, &bag, method, &none), "{method:?}: an effect");
        }
    }

    #[test]
    fn delay_fuses_the_peers_earlier_messages() {
        let dir = tempfile::tempdir().unwrap();
        let (bag, rt) = (bag(dir.path()), runtime());
        let map = bag.map.as_ref().map(map_polylines);
        let map = map.as_deref();
        let delay = Perturbation {
            delay_ns: 400 * MS,
            ..Perturbation::default()
        };
        let late = steps(&rt, &bag, Method::Late, &delay);
        let v2xpnp = steps(&rt, &bag, Method::V2xpnp, &delay);
        assert_eq!(late.len(), 2);
        assert_ne!(
            v2xpnp,
            steps(&rt, &bag, Method::V2xpnp, &Perturbation::default())
        );
        // What the ego gets at t: its own feature at t, each peer's of t - 400 ms (the
        // sweep 4 periods back) placed with the pose it had then.
        let (ego, all) = participants(CollaborationMode::Vc, &bag).unwrap();
        let mut c = FrameCache::new(&rt, &bag);
        let (mut peers_fused, mut moved) = (0, 0);
        for (l, v) in late.iter().zip(&v2xpnp) {
            let t = l.stamp_ns;
            let s = t - 400 * MS;
            let own = agent_feature(&mut c, ego, t).unwrap().unwrap();
            let ego_pose = own.pose;
            let mut dets = rt
                .fuse(&[agent_feature(&mut c, ego, t).unwrap().unwrap()], map)
                .unwrap();
            let mut feats = vec![own];
            for &a in &all[1..] {
                let f = agent_feature(&mut c, a, s).unwrap().unwrap();
                assert_eq!(Some(f.pose), c.pose(a, s).unwrap());
                if Some(f.pose) != c.pose(a, t).unwrap() {
                    moved += 1;
                }
                if f.pose.distance(&ego_pose) > rt.cfg().fusion.comm_range_m {
                    continue;
                }
                peers_fused += 1;
                dets.extend(
                    rt.fuse(&[agent_feature(&mut c, a, s).unwrap().unwrap()], map)
                        .unwrap(),
                );
                feats.push(f);
            }
            assert_eq!(
                l.detections,
                late_merge(&rt, &ego_pose, dets),
                "late at {t}"
            );
            assert_eq!(v.detections, rt.fuse(&feats, map).unwrap(), "v2xpnp at {t}");
        }
        assert!(peers_fused > 0 && moved > 0, "{peers_fused} {moved}");
    }
}
