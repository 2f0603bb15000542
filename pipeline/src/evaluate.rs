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

/// Bytes of the one message that carries an agent's present frames.
fn frames_message_bytes(a: &AgentFrames) -> Result<usize> {
    let maps: Vec<tch::Tensor> = a
        .frames
        .iter()
        .flatten()
        .map(|f| f.feature.shallow_clone())
        .collect();
    feature_message_bytes(&tch::Tensor::cat(&maps, 0), maps.len() as u32)
}

/// The link inputs of one step's participants `parts` (the ego first): none when the
/// ego has none, else the ego's and those of the peers that have one; each peer's
/// message is counted in `link` (the ego sends nothing).
fn gather<T>(
    parts: &[usize],
    link: &mut LinkBytes,
    mut get: impl FnMut(usize) -> Result<Option<T>>,
    bytes: impl Fn(&T) -> Result<usize>,
) -> Result<Vec<T>> {
    let mut out = Vec::with_capacity(parts.len());
    for (i, &a) in parts.iter().enumerate() {
        match get(a)? {
            Some(x) => {
                if i > 0 {
                    link.add(bytes(&x)?);
                }
                out.push(x);
            }
            None if i == 0 => return Ok(Vec::new()),
            None => {}
        }
    }
    Ok(out)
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

/// One method's steps on one bag and mode.
fn run_method(
    method: Method,
    c: &mut FrameCache<'_>,
    mode: CollaborationMode,
    map: Option<&[MapPolyline]>,
    pb: &ProgressBar,
    link: &mut LinkBytes,
) -> Result<Vec<ScoredStep>> {
    let bag = c.bag;
    let rt = c.rt;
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
        let mut parts = vec![ego];
        for &a in &all[1..] {
            if let Some(p) = c.pose(a, t)? {
                if p.distance(&ego_pose) <= rt.cfg().fusion.comm_range_m {
                    parts.push(a);
                }
            }
        }
        let detections = match method {
            Method::NoFusion => match agent_feature(c, ego, t)? {
                Some(f) => rt.fuse(&[f], map)?,
                None => continue,
            },
            Method::V2xpnp | Method::FCooper => {
                let feats = gather(
                    &parts,
                    link,
                    |a| agent_feature(c, a, t),
                    |f| feature_message_bytes(&f.feature, 1),
                )?;
                if feats.is_empty() {
                    continue;
                }
                rt.fuse(&feats, map)?
            }
            Method::V2xpnpMultiStep => {
                let agents = gather(
                    &parts,
                    link,
                    |a| agent_frames(c, a, t),
                    frames_message_bytes,
                )?;
                if agents.is_empty() {
                    continue;
                }
                rt.fuse_multi_step(&agents, map)?
            }
            Method::Late => {
                let mut dets = Vec::new();
                for &a in &parts {
                    if let Some(f) = agent_feature(c, a, t)? {
                        let own = rt.fuse(&[f], map)?;
                        if a != ego {
                            link.add(boxes_bytes(own.len(), rt.cfg().head.future_steps));
                        }
                        dets.extend(own);
                    }
                }
                late_merge(rt, &ego_pose, dets)
            }
            Method::Early => {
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
    )
}

/// Evaluates every method on every bag and mode.
pub fn evaluate(opts: &EvalOptions) -> Result<Evaluation> {
    if opts.bags.is_empty() {
        bail!("no bags to evaluate");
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
                let steps = run_method(method, cache, mode, map.as_deref(), &pb, link)?;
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
