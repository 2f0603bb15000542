//! `v2xpnp train`: the staged schedule on scenario bags.
//!
//! 1. **detect** — single-frame, single-agent detection: every agent's sweep (CAVs
//!    and RSUs, at the bags' full sweep rate) is its own ego; the whole network runs
//!    with one history frame and one agent, so every stage learns the grid. Scene
//!    augmentation: the model frame is rotated by a random yaw and mirrored at random;
//!    points, boxes, futures and the map move together (one transform per sample, the
//!    same for every point and object).
//! 2. **cache** — the pillar net and backbone are frozen; every sweep a step history
//!    uses is encoded once (eval mode) and kept in memory as f16.
//! 3. **fuse** — temporal attention, compression, decompression, multi-agent
//!    attention, map attention and both heads train on the cached features with the
//!    full history (`T` frames) and prediction loss: a random ego (CAV or RSU) per
//!    sample, a random collaboration mode, peers within the communication range,
//!    each dropped with probability `peer_dropout`, poses jittered like localization
//!    noise.
//! 4. **fcooper** — the F-Cooper baseline: the same encoder weights, max fusion on
//!    the ego side, its decompressor, map attention and heads fine-tuned on the cache.
//!
//! Batches are prepared on a background thread (voxelization, target assignment,
//! map inputs) so the optimizer never waits on the bags. Every `checkpoint_every`
//! iterations the weights and the position in the schedule are saved
//! (`checkpoint.safetensors`, `checkpoint.json`); `--resume` continues from there
//! (Adam's moments restart). Metrics go to `metrics.jsonl`, one line per iteration.

use std::collections::HashMap;
use std::fs::File;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::mpsc::{sync_channel, Receiver};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use indicatif::{ProgressBar, ProgressStyle};
use serde::{Deserialize, Serialize};
use tch::nn::{self, OptimizerConfig};
use tch::{Device, Kind, Tensor};
use v2xpnp_data::{GtObject, SampleConfig, ScenarioBag};
use v2xpnp_models::anchors::Anchors;
use v2xpnp_models::compress::LinkPath;
use v2xpnp_models::loss::Loss;
use v2xpnp_models::map::{MapBatch, MapInput, MapPolyline};
use v2xpnp_models::network::{mask_tensor, FusionInput, FusionMode, MultiStepInput, V2xpnp};
use v2xpnp_models::runtime::HistoryLayout;
use v2xpnp_models::targets::{assign, Targets};
use v2xpnp_models::voxel::{PillarTensors, Voxelizer};
use v2xpnp_models::ModelConfig;
use v2xpnp_vocab::{AgentType, Pose2};

use crate::scene::{
    agent_type, grid_truth, map_polylines, polylines_in, GridTruth, ModelSweep, Rng,
};
use crate::stream::{SimStream, StreamConfig, StreamedSweep};

mod dump;
pub use dump::{detections_from_dump, dump_fuse_batch, DumpOptions, DumpSummary, CLIP_NORM};

/// Everything `v2xpnp train` needs.
#[derive(Debug, Clone)]
pub struct TrainOptions {
    /// The model.
    pub model: ModelConfig,
    /// Training bags.
    pub bags: Vec<PathBuf>,
    /// Output directory (weights, checkpoints, metrics).
    pub out_dir: PathBuf,
    /// Device.
    pub device: Device,
    /// Seed of initialisation, shuffling and augmentation.
    pub seed: u64,
    /// The simulator stream's settings (presets, densities), for `stream_detect` and
    /// `stream_scenes`; `None` uses [`StreamConfig::default`].
    pub stream: Option<StreamConfig>,
    /// Stage 1 takes its sweeps from the simulator stream instead of the bags
    /// (fresh scenes, every density of the stream); the bags feed stages 2-4.
    pub stream_detect: bool,
    /// Scenes simulated for stages 2-4 on top of the bags (the stream's presets and
    /// densities; their frozen features cached like the bags').
    pub stream_scenes: usize,
    /// Stage 1 trains the pillar net, backbone and heads alone (the backbone's map
    /// straight into the heads, PointPillars), several times faster per sweep than
    /// the whole single-agent network; stage 3 then trains what lies between.
    pub detect_heads_only: bool,
    /// Stage 1 iterations.
    pub detect_iters: usize,
    /// Stage 1 sweeps per batch.
    pub detect_batch: usize,
    /// Stage 1 learning rate.
    pub detect_lr: f64,
    /// Stage 3 iterations (one scene per iteration).
    pub fuse_iters: usize,
    /// Stage 3 learning rate.
    pub fuse_lr: f64,
    /// Stage 4 iterations (0: no F-Cooper weights).
    pub fcooper_iters: usize,
    /// Probability of dropping each peer in stage 3.
    pub peer_dropout: f64,
    /// Share of stage-3 scenes trained in multi-step communication (every agent
    /// sends its frames, the ego fuses them over time); the rest are one-step.
    pub multi_step_fraction: f64,
    /// Scenes per link path for recomputing the decompressor's running statistics
    /// after stage 3 (0: keep the running averages of training).
    pub recalibrate_bn: usize,
    /// Prediction loss scale in stage 1 (a single frame shows no motion).
    pub detect_pred_scale: f64,
    /// Prediction loss scale that stages 3 and 4 reach (see [`pred_ramp`]).
    pub fuse_pred_scale: f64,
    /// Share of stages 3 and 4 over which the prediction loss scale grows linearly
    /// from 0 to `fuse_pred_scale` (the paper's dynamic loss weighting; 0: constant).
    pub fuse_pred_ramp: f64,
    /// Iterations between checkpoints.
    pub checkpoint_every: usize,
    /// Continue from `out_dir/checkpoint.*`.
    pub resume: bool,
    /// Start from these weights instead of a fresh initialisation (ignored when
    /// resuming a checkpoint).
    pub init: Option<PathBuf>,
    /// Hide the progress bar (tests).
    pub quiet: bool,
}

/// Where training is in the schedule.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
struct Position {
    stage: u8,
    iteration: usize,
}

/// One line of `metrics.jsonl`.
#[derive(Debug, Serialize)]
struct MetricLine {
    stage: &'static str,
    iteration: usize,
    /// A stage-3 scene trained in multi-step communication.
    multi_step: bool,
    loss: f64,
    cls: f64,
    reg: f64,
    pred: f64,
    positives: i64,
    lr: f64,
    elapsed_secs: f64,
}

/// What training produced.
#[derive(Debug, Clone)]
pub struct TrainSummary {
    /// V2XPnP weights.
    pub weights: PathBuf,
    /// F-Cooper weights, when trained.
    pub fcooper: Option<PathBuf>,
    /// Wall time (s).
    pub elapsed_secs: f64,
}

/// A sweep reference: (bag, agent, stamp).
type SweepKey = (usize, usize, u64);

/// Frozen backbone features by sweep, with the sweep's model frame.
type FeatureCache = HashMap<SweepKey, (Pose2, Tensor)>;

/// A stage-1 batch, ready for the network.
struct DetectBatch {
    pillars: PillarTensors,
    targets: Targets,
    map: Option<MapBatch>,
}

/// A stage-3 scene: which cached frames, poses and targets.
struct FuseScene {
    /// Per participant (ego first): agent type and the `T` slots (cache keys).
    agents: Vec<(u8, Vec<Option<SweepKey>>)>,
    /// Each participant's current pose (jittered for peers).
    poses: Vec<Pose2>,
    targets: Targets,
    map: Option<MapBatch>,
    /// Trained through the multi-step path.
    multi_step: bool,
}

fn cosine_lr(base: f64, it: usize, total: usize) -> f64 {
    let warm = 50.min(total / 10).max(1);
    if it < warm {
        return base * (it + 1) as f64 / warm as f64;
    }
    let p = (it - warm) as f64 / (total - warm).max(1) as f64;
    base * (0.05 + 0.95 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
}

fn targets_of(anchors: &Anchors, gt: &GridTruth, cfg: &ModelConfig) -> Result<Targets> {
    let m = gt.boxes.len() as i64;
    let tf = cfg.head.future_steps as i64;
    let boxes: Vec<f32> = gt.boxes.iter().flatten().copied().collect();
    let fut: Vec<f32> = gt.futures.iter().flatten().flatten().copied().collect();
    let val: Vec<bool> = gt.valid.iter().flatten().copied().collect();
    Ok(assign(
        anchors,
        &Tensor::from_slice(&boxes).view([m, 7]),
        &Tensor::from_slice(&fut).view([m, tf, 2]),
        &Tensor::from_slice(&val).view([m, tf]),
        &cfg.anchors,
    )?)
}

fn map_batch(
    cfg: &ModelConfig,
    polylines: Option<&[MapPolyline]>,
    frame: &Pose2,
    mirror: bool,
) -> Result<Option<MapInput>> {
    match polylines {
        Some(p) if cfg.map.enabled => {
            let local = polylines_in(p, frame, mirror);
            Ok(Some(MapInput::build(
                &local,
                (0.0, 0.0, 0.0),
                &cfg.grid,
                &cfg.map,
            )?))
        }
        _ => Ok(None),
    }
}

struct Scenes {
    bags: Vec<ScenarioBag>,
    maps: Vec<Option<Vec<MapPolyline>>>,
}

impl Scenes {
    fn open(paths: &[PathBuf]) -> Result<Self> {
        let mut bags = Vec::new();
        let mut maps = Vec::new();
        for p in paths {
            let bag =
                ScenarioBag::open(p).with_context(|| format!("training bag {}", p.display()))?;
            maps.push(bag.map.as_ref().map(map_polylines));
            bags.push(bag);
        }
        if bags.is_empty() {
            bail!("no training bags given");
        }
        Ok(Self { bags, maps })
    }

    fn sweep(&self, (b, a, t): SweepKey) -> Result<Option<ModelSweep>> {
        Ok(self.bags[b]
            .sweep(a, t)?
            .map(|s| ModelSweep::from_sweep(&s)))
    }
}

/// What stages 3 and 4 need of a scene besides the cached features: its agents,
/// its map and the ground truth at every step stamp.
struct SceneMeta {
    agents: Vec<v2xpnp_data::AgentMeta>,
    map: Option<Vec<MapPolyline>>,
    objects: HashMap<u64, Vec<GtObject>>,
}

/// The scenes of the cached steps (bags first, then streamed scenes), by index.
type Metas = Arc<Vec<SceneMeta>>;

fn bag_metas(scenes: &Scenes, steps: &[(usize, u64)]) -> Vec<SceneMeta> {
    let cfg = SampleConfig::default();
    let mut metas: Vec<SceneMeta> = scenes
        .bags
        .iter()
        .zip(&scenes.maps)
        .map(|(bag, map)| SceneMeta {
            agents: bag.agents.clone(),
            map: map.clone(),
            objects: HashMap::new(),
        })
        .collect();
    for &(b, t) in steps {
        metas[b]
            .objects
            .insert(t, scenes.bags[b].objects_at(t, &cfg));
    }
    metas
}

/// Stage 1 items: every agent's sweep at every ego sweep stamp that has ground truth.
fn detect_items(scenes: &Scenes) -> Vec<SweepKey> {
    let cfg = SampleConfig::default();
    let mut items = Vec::new();
    for (b, bag) in scenes.bags.iter().enumerate() {
        for &t in bag.cloud_stamps() {
            if bag.objects_at(t, &cfg).is_empty() {
                continue;
            }
            for a in 0..bag.agents.len() {
                items.push((b, a, t));
            }
        }
    }
    items
}

/// Where stage 1 takes its sweeps ([`StreamedSweep`]s either way): the bags' sweeps
/// in shuffled epochs, or the simulator stream.
enum DetectData {
    Bags {
        scenes: Scenes,
        maps: Vec<Option<Arc<Vec<MapPolyline>>>>,
        items: Vec<SweepKey>,
        order: Vec<usize>,
        cursor: usize,
    },
    Stream(Box<SimStream>),
}

impl DetectData {
    fn next(&mut self, rng: &mut Rng, sample_cfg: &SampleConfig) -> Result<Option<StreamedSweep>> {
        match self {
            Self::Bags {
                scenes,
                maps,
                items,
                order,
                cursor,
            } => {
                if *cursor >= order.len() {
                    rng.shuffle(order);
                    *cursor = 0;
                }
                let (b, a, t) = items[order[*cursor]];
                *cursor += 1;
                let bag = &scenes.bags[b];
                let Some(raw) = bag.sweep(a, t)? else {
                    return Ok(None);
                };
                Ok(Some(StreamedSweep {
                    sweep: ModelSweep::from_sweep(&raw),
                    agent: bag.agents[a].name.clone(),
                    objects: Arc::new(bag.objects_at(t, sample_cfg)),
                    map: maps[b].clone(),
                }))
            }
            Self::Stream(stream) => Ok(Some(stream.next_sweep()?)),
        }
    }
}

#[allow(clippy::too_many_arguments)]
fn spawn_detect_loader(
    paths: Vec<PathBuf>,
    stream: Option<StreamConfig>,
    cfg: ModelConfig,
    batch: usize,
    iters: usize,
    start: usize,
    seed: u64,
) -> Result<(Receiver<Result<DetectBatch>>, usize)> {
    let mut rng = Rng::new(seed ^ 0xde7ec7);
    if start >= iters {
        // Nothing left to train in stage 1: no data to open.
        let (_, rx) = sync_channel(1);
        return Ok((rx, 0));
    }
    let (mut data, n_items) = match stream {
        Some(sc) => {
            // A resumed run streams on from a stream of its own position.
            let s = SimStream::new(sc, seed ^ (start as u64).wrapping_mul(0x9e37_79b9))?;
            (DetectData::Stream(Box::new(s)), 0)
        }
        None => {
            let scenes = Scenes::open(&paths)?;
            let items = detect_items(&scenes);
            if items.is_empty() {
                bail!("the training bags have no sweeps with ground truth");
            }
            let n = items.len();
            let mut order: Vec<usize> = (0..n).collect();
            rng.shuffle(&mut order);
            let cursor = (start * batch) % n;
            let maps = scenes
                .maps
                .iter()
                .map(|m| m.clone().map(Arc::new))
                .collect();
            (
                DetectData::Bags {
                    scenes,
                    maps,
                    items,
                    order,
                    cursor,
                },
                n,
            )
        }
    };
    let (tx, rx) = sync_channel(4);
    std::thread::spawn(move || {
        let voxelizer = Voxelizer::new(&cfg.grid, &cfg.pillars);
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let sample_cfg = SampleConfig::default();
        for _ in start..iters {
            let mut make = || -> Result<DetectBatch> {
                let mut pillars = Vec::with_capacity(batch);
                let mut targets = Vec::with_capacity(batch);
                let mut maps = Vec::with_capacity(batch);
                while pillars.len() < batch {
                    let Some(StreamedSweep {
                        sweep: mut s,
                        agent: name,
                        objects,
                        map,
                    }) = data.next(&mut rng, &sample_cfg)?
                    else {
                        continue;
                    };
                    // Augmentation: rotate the model frame, mirror at random.
                    let theta = rng.range(-0.5, 0.5);
                    let mirror = rng.uniform() < 0.5;
                    let mut frame = s.pose;
                    frame.yaw += theta;
                    let (mut xyz, mut inten) = (Vec::new(), Vec::new());
                    s.moved_to(&frame, &mut xyz, &mut inten);
                    if mirror {
                        for p in &mut xyz {
                            p[1] = -p[1];
                        }
                    }
                    s.xyz_m = xyz;
                    s.intensity = inten;
                    let name = name.as_str();
                    let gt = grid_truth(&objects, &frame, &cfg.grid, name, &[name], mirror);
                    targets.push(targets_of(&anchors, &gt, &cfg)?);
                    maps.push(map_batch(
                        &cfg,
                        map.as_deref().map(Vec::as_slice),
                        &frame,
                        mirror,
                    )?);
                    pillars.push(voxelizer.voxelize(&s.xyz_m, &s.intensity)?);
                }
                let map = if maps.iter().all(Option::is_some) {
                    let refs: Vec<&MapInput> = maps.iter().flatten().collect();
                    Some(MapBatch::from_inputs(&refs)?)
                } else {
                    None
                };
                Ok(DetectBatch {
                    pillars: PillarTensors::from_batch(&pillars, Device::Cpu)?,
                    targets: Targets::stack(&targets)?,
                    map,
                })
            };
            if tx.send(make()).is_err() {
                return;
            }
        }
    });
    Ok((rx, n_items))
}

fn pillars_to(p: PillarTensors, device: Device) -> PillarTensors {
    PillarTensors {
        features: p.features.to_device(device),
        coords: p.coords.to_device(device),
        num_points: p.num_points.to_device(device),
        batch_index: p.batch_index.to_device(device),
        batch_size: p.batch_size,
    }
}

fn map_to(m: Option<MapBatch>, device: Device) -> Result<Option<MapBatch>> {
    Ok(match m {
        Some(m) => Some(m.to_device(device)?),
        None => None,
    })
}

fn progress(total: usize, start: usize, label: &str, quiet: bool) -> ProgressBar {
    let pb = if quiet {
        ProgressBar::hidden()
    } else {
        ProgressBar::new(total as u64)
    };
    pb.set_style(
        ProgressStyle::with_template(
            "{prefix:>8} [{elapsed_precise}] {wide_bar} {pos}/{len} ETA {eta} {msg}",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    pb.set_prefix(label.to_string());
    pb.set_position(start as u64);
    pb
}

struct Trainer<'a> {
    opts: &'a TrainOptions,
    metrics: File,
    started: Instant,
}

impl Trainer<'_> {
    fn checkpoint(&self, vs: &nn::VarStore, pos: Position) -> Result<()> {
        trainer_checkpoint(self.opts, vs, None, pos)
    }

    #[allow(clippy::too_many_arguments)]
    fn log(
        &mut self,
        stage: &'static str,
        iteration: usize,
        multi_step: bool,
        terms: &v2xpnp_models::loss::LossTerms,
        positives: i64,
        lr: f64,
        pb: &ProgressBar,
    ) -> Result<f64> {
        let v = |t: &Tensor| t.double_value(&[]);
        let line = MetricLine {
            stage,
            iteration,
            multi_step,
            loss: v(&terms.total),
            cls: v(&terms.cls),
            reg: v(&terms.reg),
            pred: v(&terms.pred),
            positives,
            lr,
            elapsed_secs: self.started.elapsed().as_secs_f64(),
        };
        if !line.loss.is_finite() {
            bail!(
                "{stage} iteration {iteration}: the loss is not finite ({})",
                line.loss
            );
        }
        writeln!(self.metrics, "{}", serde_json::to_string(&line)?)?;
        pb.set_message(format!(
            "loss {:.3} (cls {:.3} reg {:.3} pred {:.3})",
            line.loss, line.cls, line.reg, line.pred
        ));
        Ok(line.loss)
    }
}

fn freeze(vs: &nn::VarStore, prefixes: &[&str]) {
    for (name, t) in vs.variables() {
        if prefixes.iter().any(|p| name.starts_with(p)) {
            let _ = t.set_requires_grad(false);
        }
    }
}

/// Encodes every sweep a step history uses with the frozen pillar net and backbone.
fn build_cache(
    net: &V2xpnp,
    scenes: &Scenes,
    cfg: &ModelConfig,
    quiet: bool,
) -> Result<(FeatureCache, Vec<(usize, u64)>)> {
    let sample_cfg = SampleConfig {
        history_frames: cfg.temporal.history_frames,
        ..SampleConfig::default()
    };
    let step_ns = (sample_cfg.step_secs * 1e9).round() as u64;
    let mut keys = Vec::new();
    let mut steps = Vec::new();
    for (b, bag) in scenes.bags.iter().enumerate() {
        for t in bag.step_stamps(&sample_cfg) {
            if bag.objects_at(t, &sample_cfg).is_empty() {
                continue;
            }
            steps.push((b, t));
            for a in 0..bag.agents.len() {
                for k in 0..sample_cfg.history_frames as u64 {
                    if let Some(s) = t.checked_sub(k * step_ns) {
                        keys.push((b, a, s));
                    }
                }
            }
        }
    }
    keys.sort_unstable();
    keys.dedup();
    let pb = progress(keys.len(), 0, "cache", quiet);
    let mut cache = HashMap::with_capacity(keys.len());
    for key in keys {
        pb.inc(1);
        let Some(s) = scenes.sweep(key)? else {
            continue;
        };
        let bev = tch::no_grad(|| net.agent.encode_sweep(&s.xyz_m, &s.intensity, false))?
            .squeeze_dim(0)
            .to_kind(Kind::Half)
            .to_device(Device::Cpu);
        cache.insert(key, (s.pose, bev));
    }
    pb.finish();
    Ok((cache, steps))
}

/// What [`build_stream_cache`] makes: the cached features, the steps and the scenes.
type StreamCache = (FeatureCache, Vec<(usize, u64)>, Vec<SceneMeta>);

/// Simulates `count` fresh scenes at the step rate and encodes every agent's sweep
/// at every step stamp with the frozen pillar net and backbone (the only thing kept
/// of a sweep): the streamed counterpart of [`build_cache`]. Scene indices start at
/// `first`.
fn build_stream_cache(
    net: &V2xpnp,
    stream_cfg: &StreamConfig,
    cfg: &ModelConfig,
    count: usize,
    first: usize,
    seed: u64,
    quiet: bool,
) -> Result<StreamCache> {
    let mut stream = SimStream::new(stream_cfg.clone(), seed ^ 0x57a6e3)?;
    let t_frames = cfg.temporal.history_frames;
    let pb = progress(count, 0, "sim+cache", quiet);
    let mut cache = HashMap::new();
    let mut steps = Vec::new();
    let mut metas = Vec::with_capacity(count);
    for i in 0..count {
        let scene = stream.step_scenario(cfg.temporal.frame_period_secs)?;
        let b = first + i;
        let mut objects = HashMap::new();
        for (k, &index) in scene.frames.iter().enumerate() {
            let t = scene.stamp_ns(index);
            let (objs, sweeps) = scene.cast(index)?;
            for (a, (_, s)) in sweeps.iter().enumerate() {
                let bev = tch::no_grad(|| net.agent.encode_sweep(&s.xyz_m, &s.intensity, false))?
                    .squeeze_dim(0)
                    .to_kind(Kind::Half)
                    .to_device(Device::Cpu);
                cache.insert((b, a, t), (s.pose, bev));
            }
            if k + 1 >= t_frames && !objs.is_empty() {
                steps.push((b, t));
                objects.insert(t, objs);
            }
        }
        metas.push(SceneMeta {
            agents: scene.agents,
            map: Some(scene.map.as_ref().clone()),
            objects,
        });
        pb.inc(1);
    }
    pb.finish();
    Ok((cache, steps, metas))
}

#[allow(clippy::too_many_arguments)]
fn spawn_fuse_loader(
    metas: Metas,
    cfg: ModelConfig,
    steps: Vec<(usize, u64)>,
    poses: Arc<HashMap<SweepKey, Pose2>>,
    iters: usize,
    start: usize,
    seed: u64,
    peer_dropout: f64,
    multi_step_fraction: f64,
) -> Result<Receiver<Result<FuseScene>>> {
    let (tx, rx) = sync_channel(4);
    std::thread::spawn(move || {
        let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
        let t_frames = cfg.temporal.history_frames as u64;
        let step_ns = (cfg.temporal.frame_period_secs * 1e9).round() as u64;
        let mut rng = Rng::new(seed ^ 0xf05e);
        for _ in 0..start {
            rng.next_u64();
        }
        for it in start..iters {
            // Multi-step scenes interleaved evenly: exactly `fraction` of them.
            let multi_step = (((it + 1) as f64 * multi_step_fraction).floor()
                - (it as f64 * multi_step_fraction).floor())
                > 0.0;
            let make = |rng: &mut Rng| -> Result<Option<FuseScene>> {
                let (b, t) = steps[rng.below(steps.len())];
                let bag = &metas[b];
                let n = bag.agents.len();
                let ego = rng.below(n);
                let Some(&ego_pose) = poses.get(&(b, ego, t)) else {
                    return Ok(None);
                };
                // Collaboration mode: all, CAVs only or RSUs only.
                let filter = rng.below(4);
                let mut agents = vec![ego];
                for a in (0..n).filter(|&a| a != ego) {
                    let kind = bag.agents[a].kind;
                    let allowed = match filter {
                        1 => kind == AgentType::Cav,
                        2 => kind == AgentType::Rsu,
                        _ => true,
                    };
                    let Some(p) = poses.get(&(b, a, t)) else {
                        continue;
                    };
                    if allowed
                        && p.distance(&ego_pose) <= cfg.fusion.comm_range_m
                        && rng.uniform() >= peer_dropout
                        && agents.len() < cfg.fusion.max_agents
                    {
                        agents.push(a);
                    }
                }
                let mut out_agents = Vec::with_capacity(agents.len());
                let mut out_poses = Vec::with_capacity(agents.len());
                for (i, &a) in agents.iter().enumerate() {
                    let slots: Vec<Option<SweepKey>> = (0..t_frames)
                        .rev()
                        .map(|k| {
                            let s = t.checked_sub(k * step_ns)?;
                            poses.contains_key(&(b, a, s)).then_some((b, a, s))
                        })
                        .collect();
                    let mut p = poses[&(b, a, t)];
                    if i > 0 {
                        p.x += rng.range(-0.2, 0.2);
                        p.y += rng.range(-0.2, 0.2);
                        p.yaw += rng.range(-0.01, 0.01);
                    }
                    out_agents.push((agent_type(&bag.agents[a]), slots));
                    out_poses.push(p);
                }
                let names: Vec<&str> = agents
                    .iter()
                    .map(|&a| bag.agents[a].name.as_str())
                    .collect();
                let Some(objects) = bag.objects.get(&t) else {
                    return Ok(None);
                };
                let gt = grid_truth(objects, &ego_pose, &cfg.grid, names[0], &names, false);
                let map = map_batch(&cfg, bag.map.as_deref(), &ego_pose, false)?
                    .map(|m| MapBatch::from_inputs(&[&m]))
                    .transpose()?;
                Ok(Some(FuseScene {
                    agents: out_agents,
                    poses: out_poses,
                    targets: targets_of(&anchors, &gt, &cfg)?,
                    map,
                    multi_step,
                }))
            };
            let scene = loop {
                match make(&mut rng) {
                    Ok(Some(s)) => break Ok(s),
                    Ok(None) => continue,
                    Err(e) => break Err(e),
                }
            };
            if tx.send(scene).is_err() {
                return;
            }
        }
    });
    Ok(rx)
}

/// A planar pose in another frame: `(dx, dy, dyaw)`.
type Planar = (f64, f64, f64);

/// A participant's history layout over its cached sweeps and its current (newest)
/// cached frame, as one-step communication warps them.
fn participant_history<'c>(
    slots: &[Option<SweepKey>],
    cache: &'c FeatureCache,
) -> Result<(HistoryLayout, &'c (Pose2, Tensor))> {
    let layout = HistoryLayout::new(
        &slots
            .iter()
            .map(|k| k.and_then(|k| cache.get(&k).map(|(p, _)| (k.2 as i64, *p))))
            .collect::<Vec<_>>(),
    )?;
    let current = slots
        .last()
        .copied()
        .flatten()
        .and_then(|k| cache.get(&k))
        .context("a participant without its current frame")?;
    Ok((layout, current))
}

/// What one-step communication sends in a scene: every participant's temporally
/// fused, compressed map `[N, C/r, H, W]` and its pose in the ego's frame.
fn one_step_link(
    net: &V2xpnp,
    scene: &FuseScene,
    cache: &FeatureCache,
    device: Device,
    train: bool,
) -> Result<(Tensor, Vec<Planar>)> {
    let mut aligned = Vec::with_capacity(scene.agents.len());
    let mut ages = Vec::new();
    let mut masks = Vec::new();
    for (_, slots) in &scene.agents {
        let (layout, current) = participant_history(slots, cache)?;
        let frames: Vec<Tensor> = slots
            .iter()
            .map(|k| match k.and_then(|k| cache.get(&k)) {
                Some((_, f)) => f.to_device(device).to_kind(Kind::Float),
                None => current
                    .1
                    .to_device(device)
                    .to_kind(Kind::Float)
                    .zeros_like(),
            })
            .collect();
        let stacked = Tensor::stack(&frames, 0);
        aligned.push(
            net.agent
                .align_history(&stacked, &layout.current_from_past)?,
        );
        ages.extend(layout.ages_secs);
        masks.push(layout.mask);
    }
    let n = scene.agents.len() as i64;
    let t = masks[0].len() as i64;
    let frames = Tensor::stack(&aligned, 0); // [N, T, C, H, W]
    let ages = Tensor::from_slice(&ages).view([n, t]).to_device(device);
    let mask = mask_tensor(&masks, device)?;
    let fused = net.agent.fuse_history(&frames, &ages, &mask, train)?; // [N, C, H, W]
    let sent = net.agent.compress(&fused)?; // [N, C/r, H, W]
    let ego = scene.poses[0];
    Ok((sent, scene.poses.iter().map(|p| ego.relative(p)).collect()))
}

/// What multi-step communication sends in a scene: every participant's frames
/// compressed one by one, `[N T, C/r, H, W]`, each frame's pose in the ego's current
/// frame `[N][T]`, ages `[N T]` and presence `[N T]`.
type MultiStepLink = (Tensor, Vec<Vec<Planar>>, Vec<f32>, Vec<bool>);

fn multi_step_link(
    net: &V2xpnp,
    scene: &FuseScene,
    cache: &FeatureCache,
    device: Device,
) -> Result<MultiStepLink> {
    let ego = scene.poses[0];
    let mut frames = Vec::new();
    let mut poses = Vec::with_capacity(scene.agents.len());
    let mut ages = Vec::new();
    let mut mask = Vec::new();
    for (i, (_, slots)) in scene.agents.iter().enumerate() {
        let current_key = slots
            .last()
            .copied()
            .flatten()
            .context("a participant without its current frame")?;
        let current = cache
            .get(&current_key)
            .context("a participant without its current frame")?;
        // The scene's (jittered) current pose; past frames keep their odometry
        // relative to the current one.
        let now_pose = current.0;
        let jittered = scene.poses[i];
        let mut agent_poses = Vec::with_capacity(slots.len());
        for k in slots {
            match k.and_then(|k| cache.get(&k).map(|(p, f)| (k, p, f))) {
                Some((key, p, f)) => {
                    let (dx, dy, dyaw) = now_pose.relative(p);
                    let [x, y] = jittered.to_map([dx, dy]);
                    let in_map = Pose2 {
                        x,
                        y,
                        z: p.z,
                        yaw: jittered.yaw + dyaw,
                    };
                    frames.push(f.to_device(device).to_kind(Kind::Float));
                    agent_poses.push(ego.relative(&in_map));
                    ages.push(((current_key.2 - key.2) as f64 * 1e-9) as f32);
                    mask.push(true);
                }
                None => {
                    frames.push(
                        current
                            .1
                            .to_device(device)
                            .to_kind(Kind::Float)
                            .zeros_like(),
                    );
                    agent_poses.push((0.0, 0.0, 0.0));
                    ages.push(0.0);
                    mask.push(false);
                }
            }
        }
        poses.push(agent_poses);
    }
    let sent = net.agent.compress(&Tensor::stack(&frames, 0))?; // [N T, C/r, H, W]
    Ok((sent, poses, ages, mask))
}

/// The forward pass of stage 3/4 on one scene: one-step, or multi-step (the ego
/// warps every frame into its current frame, fuses each agent's over time there
/// with the agents' temporal blocks, then over agents).
fn fuse_forward(
    net: &V2xpnp,
    scene: &FuseScene,
    cache: &FeatureCache,
    device: Device,
) -> Result<v2xpnp_models::head::HeadOutput> {
    let n = scene.agents.len() as i64;
    let types: Vec<i64> = scene.agents.iter().map(|(t, _)| i64::from(*t)).collect();
    let agent_types = Tensor::from_slice(&types).view([1, n]).to_device(device);
    let agent_mask = mask_tensor(&[vec![true; n as usize]], device)?;
    if scene.multi_step {
        let (sent, poses, ages, mask) = multi_step_link(net, scene, cache, device)?;
        let s = sent.size();
        let t = s[0] / n;
        let input = MultiStepInput {
            features: sent.view([1, n, t, s[1], s[2], s[3]]),
            ego_from_frame: vec![poses],
            ages_secs: Tensor::from_slice(&ages).view([1, n, t]).to_device(device),
            frame_mask: Tensor::from_slice(&mask).view([1, n, t]).to_device(device),
            agent_types,
            agent_mask,
            map: scene.map.as_ref(),
        };
        return Ok(net.ego.forward_multi_step_t(&net.agent, &input, true)?);
    }
    let (sent, ego_from) = one_step_link(net, scene, cache, device, true)?;
    let input = FusionInput {
        features: sent.unsqueeze(0),
        ego_from_agent: vec![ego_from],
        agent_types,
        agent_mask,
        map: scene.map.as_ref(),
    };
    Ok(net.ego.forward_t(&input, true)?)
}

/// Recomputes the decompressor's running statistics, for each link path, from the
/// training scenes ("precise BN"): the average over `scenes` scenes of each scene's
/// per-channel mean and variance of the normalisation's input, in eval mode
/// upstream. Training normalises with each batch's own statistics, and the running
/// averages it keeps on the way lag behind the weights; these are what eval mode
/// then uses.
#[allow(clippy::too_many_arguments)]
fn recalibrate_decompressor(
    net: &V2xpnp,
    opts: &TrainOptions,
    metas: &Metas,
    steps: &[(usize, u64)],
    poses: &Arc<HashMap<SweepKey, Pose2>>,
    cache: &FeatureCache,
    scenes: usize,
    seed: u64,
) -> Result<()> {
    let dec = net.ego.decompressor();
    for (path, fraction, label) in [
        (LinkPath::OneStep, 0.0, "bn one-step"),
        (LinkPath::Frames, 1.0, "bn frames"),
    ] {
        let rx = spawn_fuse_loader(
            metas.clone(),
            opts.model.clone(),
            steps.to_vec(),
            poses.clone(),
            scenes,
            0,
            seed,
            opts.peer_dropout,
            fraction,
        )?;
        let pb = progress(scenes, 0, label, opts.quiet);
        let (mut mean, mut var): (Option<Tensor>, Option<Tensor>) = (None, None);
        for _ in 0..scenes {
            let scene = rx.recv().context("the recalibration loader stopped")??;
            let (m, v) = tch::no_grad(|| -> Result<(Tensor, Tensor)> {
                let (sent, yaws) = match path {
                    LinkPath::OneStep => {
                        let (sent, ego_from) =
                            one_step_link(net, &scene, cache, opts.device, false)?;
                        (sent, ego_from.iter().map(|p| p.2).collect::<Vec<_>>())
                    }
                    LinkPath::Frames => {
                        let (sent, poses, _, _) = multi_step_link(net, &scene, cache, opts.device)?;
                        (sent, poses.iter().flatten().map(|p| p.2).collect())
                    }
                };
                let x = dec.pre_norm(&sent, &yaws)?;
                let dims = [0i64, 2, 3];
                Ok((
                    x.mean_dim(dims.as_slice(), false, Kind::Float),
                    x.var_dim(dims.as_slice(), true, false),
                ))
            })?;
            mean = Some(mean.map_or(m.shallow_clone(), |a| a + &m));
            var = Some(var.map_or(v.shallow_clone(), |a| a + &v));
            pb.inc(1);
        }
        pb.finish();
        if let (Some(m), Some(v)) = (mean, var) {
            dec.set_statistics(path, &(m / scenes as f64), &(v / scenes as f64))?;
        }
    }
    tracing::info!("decompressor statistics recalibrated on {scenes} scenes per path");
    Ok(())
}

/// One stage trained on cached features (stage 3, or stage 4 for F-Cooper).
struct FuseStage {
    label: &'static str,
    iters: usize,
    start: usize,
    seed: u64,
    multi_step_fraction: f64,
}

/// What both fusion stages (3 and 4) train on.
struct FuseData<'a> {
    metas: &'a Metas,
    steps: &'a [(usize, u64)],
    poses: &'a Arc<HashMap<SweepKey, Pose2>>,
    cache: &'a FeatureCache,
    loss: &'a Loss,
}

/// Every stage's optimizer: Adam with decoupled weight decay (AdamW, 0.01).
///
/// Adam with the decay added to the gradient (what the trainer used through run S8)
/// moves a weight whose own gradient is far below `wd * w` by `lr` towards zero at
/// every step; the multi-agent attention's queries, keys and relation matrices, whose
/// logits get no gradient at cells only one agent covers, went to ~1e-38 that way in
/// every shipped file, leaving a uniform average over the agents (and at q = k = 0
/// their gradient is zero, so they never came back). Decoupled, the decay is
/// `lr * wd * w` per step.
fn optimizer(vs: &nn::VarStore, lr: f64) -> Result<nn::Optimizer> {
    Ok(nn::AdamW {
        wd: WEIGHT_DECAY,
        ..Default::default()
    }
    .build(vs, lr)?)
}

/// The decoupled weight decay of [`optimizer`].
pub const WEIGHT_DECAY: f64 = 0.01;

/// Re-initialises the tensors of `vs` that collapsed to zero (every element below
/// 1e-20 in magnitude) although their initial values in `fresh` (the same network,
/// freshly built) are not zero; returns their names. The collapse is a saddle the
/// optimizer cannot leave (see [`optimizer`]), so a run that starts from such
/// weights starts those tensors again.
pub fn revive_collapsed(vs: &nn::VarStore, fresh: &nn::VarStore) -> Result<Vec<String>> {
    let fresh_vars = fresh.variables();
    let mut revived = Vec::new();
    let _guard = tch::no_grad_guard();
    for (name, mut t) in vs.variables() {
        let Some(init) = fresh_vars.get(&name) else {
            continue;
        };
        let max = |x: &Tensor| -> Result<f64> { Ok(x.f_abs()?.f_max()?.f_double_value(&[])?) };
        if t.numel() == 0 || max(&t)? >= 1e-20 || max(init)? == 0.0 {
            continue;
        }
        t.f_copy_(&init.f_to_device(t.device())?)?;
        revived.push(name);
    }
    revived.sort();
    Ok(revived)
}

/// Saves the training position (and the F-Cooper store's own checkpoint in stage 4).
fn trainer_checkpoint(
    opts: &TrainOptions,
    vs: &nn::VarStore,
    fcooper: Option<&nn::VarStore>,
    pos: Position,
) -> Result<()> {
    let dir = &opts.out_dir;
    if let Some(fvs) = fcooper {
        v2xpnp_models::weights::save(fvs, &dir.join("fcooper_checkpoint.safetensors"))?;
    }
    v2xpnp_models::weights::save(vs, &dir.join("checkpoint.safetensors"))?;
    std::fs::write(dir.join("checkpoint.json"), serde_json::to_string(&pos)?)
        .with_context(|| format!("writing {}", dir.join("checkpoint.json").display()))?;
    Ok(())
}

/// The prediction loss scale of iteration `it` of a stage of `iters`: the paper's
/// dynamic weighting of its multi-agent stage ("gradually increases the weight
/// assigned to the prediction loss"), linear from 0 to `scale` over the first `ramp`
/// share of the stage, then constant.
pub fn pred_ramp(scale: f64, ramp: f64, it: usize, iters: usize) -> f64 {
    let ramp_iters = ramp.clamp(0.0, 1.0) * iters as f64;
    if ramp_iters < 1.0 {
        return scale;
    }
    scale * ((it as f64 + 1.0) / ramp_iters).min(1.0)
}

/// The loop of a stage on cached features: scenes from a loader thread, Adam with a
/// cosine schedule, one metrics line per iteration, `checkpoint(iterations done)`
/// every `checkpoint_every` iterations.
fn run_fuse_stage(
    trainer: &mut Trainer<'_>,
    net: &V2xpnp,
    vs: &nn::VarStore,
    stage: &FuseStage,
    data: &FuseData<'_>,
    checkpoint: impl Fn(usize) -> Result<()>,
) -> Result<()> {
    let opts = trainer.opts;
    let (cache, loss) = (data.cache, data.loss);
    let rx = spawn_fuse_loader(
        data.metas.clone(),
        opts.model.clone(),
        data.steps.to_vec(),
        data.poses.clone(),
        stage.iters,
        stage.start,
        stage.seed,
        opts.peer_dropout,
        stage.multi_step_fraction,
    )?;
    let mut opt = optimizer(vs, opts.fuse_lr)?;
    let pb = progress(stage.iters, stage.start, stage.label, opts.quiet);
    for it in stage.start..stage.iters {
        let scene = rx
            .recv()
            .with_context(|| format!("the {} loader stopped", stage.label))??;
        let lr = cosine_lr(opts.fuse_lr, it, stage.iters);
        opt.set_lr(lr);
        let out = fuse_forward(net, &scene, cache, opts.device)?;
        let pred_scale = pred_ramp(opts.fuse_pred_scale, opts.fuse_pred_ramp, it, stage.iters);
        let terms = loss.compute(&out, &scene.targets, pred_scale)?;
        opt.backward_step_clip_norm(&terms.total, CLIP_NORM);
        trainer.log(
            stage.label,
            it,
            scene.multi_step,
            &terms,
            scene.targets.num_positive(),
            lr,
            &pb,
        )?;
        pb.inc(1);
        if (it + 1) % opts.checkpoint_every == 0 {
            checkpoint(it + 1)?;
        }
    }
    pb.finish();
    Ok(())
}

fn load_position(dir: &Path) -> Result<Option<Position>> {
    let p = dir.join("checkpoint.json");
    if !p.is_file() {
        return Ok(None);
    }
    let text = std::fs::read_to_string(&p).with_context(|| format!("reading {}", p.display()))?;
    Ok(Some(serde_json::from_str(&text).with_context(|| {
        format!("{}: not a checkpoint position", p.display())
    })?))
}

/// Runs the schedule.
pub fn train(opts: &TrainOptions) -> Result<TrainSummary> {
    let cfg = &opts.model;
    let device = opts.device;
    std::fs::create_dir_all(&opts.out_dir)
        .with_context(|| format!("creating {}", opts.out_dir.display()))?;
    tch::manual_seed(opts.seed as i64);
    let mut vs = nn::VarStore::new(device);
    let net = V2xpnp::new(&vs, cfg, FusionMode::Attention)?;
    let mut pos = Position {
        stage: 1,
        iteration: 0,
    };
    let resumed = opts.resume && load_position(&opts.out_dir)?.is_some();
    if let (Some(init), false) = (&opts.init, resumed) {
        let missing = v2xpnp_models::weights::load_matching(&mut vs, init)?;
        tracing::info!("initialised from {}", init.display());
        let fresh = nn::VarStore::new(device);
        V2xpnp::new(&fresh, cfg, FusionMode::Attention)?;
        let revived = revive_collapsed(&vs, &fresh)?;
        if !revived.is_empty() {
            tracing::warn!(
                "{}: {} tensors had collapsed to zero and start again from their initial values: {}",
                init.display(),
                revived.len(),
                revived.join(", ")
            );
        }
        if !missing.is_empty() {
            tracing::warn!(
                "{} lacks {} tensors, which keep their initial values: {}",
                init.display(),
                missing.len(),
                missing.join(", ")
            );
        }
    }
    if opts.resume {
        if let Some(p) = load_position(&opts.out_dir)? {
            v2xpnp_models::weights::load(&mut vs, &opts.out_dir.join("checkpoint.safetensors"))?;
            tracing::info!("resuming at stage {} iteration {}", p.stage, p.iteration);
            pos = p;
        }
    }
    let metrics = File::options()
        .create(true)
        .append(true)
        .open(opts.out_dir.join("metrics.jsonl"))
        .with_context(|| format!("opening {}", opts.out_dir.join("metrics.jsonl").display()))?;
    let mut trainer = Trainer {
        opts,
        metrics,
        started: Instant::now(),
    };
    let loss = Loss::new(&cfg.loss);

    // Stage 1: single-frame detection.
    if pos.stage == 1 {
        let (rx, n_items) = spawn_detect_loader(
            opts.bags.clone(),
            opts.stream_detect
                .then(|| opts.stream.clone().unwrap_or_default()),
            cfg.clone(),
            opts.detect_batch,
            opts.detect_iters,
            pos.iteration,
            opts.seed,
        )?;
        if opts.stream_detect {
            tracing::info!(
                "stage 1: streamed from the simulator, {} iterations",
                opts.detect_iters
            );
        } else {
            tracing::info!(
                "stage 1: {n_items} sweeps, {} iterations",
                opts.detect_iters
            );
        }
        let mut opt = optimizer(&vs, opts.detect_lr)?;
        let pb = progress(opts.detect_iters, pos.iteration, "detect", opts.quiet);
        for it in pos.iteration..opts.detect_iters {
            let batch = rx.recv().context("the stage-1 loader stopped")??;
            let lr = cosine_lr(opts.detect_lr, it, opts.detect_iters);
            opt.set_lr(lr);
            let b = batch.pillars.batch_size;
            let pillars = pillars_to(batch.pillars, device);
            let map = map_to(batch.map, device)?;
            let bev = net.agent.encode_pillars(&pillars, true)?; // [B, C, H, W]
            let out = if opts.detect_heads_only {
                // PointPillars alone: the backbone's map straight into the heads.
                net.ego.heads().forward(&bev)?
            } else {
                let frames = bev.unsqueeze(1);
                let ages = Tensor::zeros([b, 1], (Kind::Float, device));
                let mask = Tensor::ones([b, 1], (Kind::Bool, device));
                let fused = net.agent.fuse_history(&frames, &ages, &mask, true)?;
                let sent = net.agent.compress(&fused)?;
                let input = FusionInput {
                    features: sent.unsqueeze(1),
                    ego_from_agent: vec![vec![(0.0, 0.0, 0.0)]; b as usize],
                    agent_types: Tensor::zeros([b, 1], (Kind::Int64, device)),
                    agent_mask: Tensor::ones([b, 1], (Kind::Bool, device)),
                    map: map.as_ref(),
                };
                net.ego.forward_t(&input, true)?
            };
            let terms = loss.compute(&out, &batch.targets, opts.detect_pred_scale)?;
            opt.backward_step_clip_norm(&terms.total, CLIP_NORM);
            trainer.log(
                "detect",
                it,
                false,
                &terms,
                batch.targets.num_positive(),
                lr,
                &pb,
            )?;
            pb.inc(1);
            if (it + 1) % opts.checkpoint_every == 0 {
                trainer.checkpoint(
                    &vs,
                    Position {
                        stage: 1,
                        iteration: it + 1,
                    },
                )?;
            }
        }
        pb.finish();
        if opts.detect_iters > 0 {
            v2xpnp_models::weights::save(&vs, &opts.out_dir.join("stage1.safetensors"))?;
        }
        pos = Position {
            stage: 3,
            iteration: 0,
        };
        trainer.checkpoint(&vs, pos)?;
    }

    let weights = opts.out_dir.join(format!("{}.safetensors", cfg.name));
    if opts.bags.is_empty() && opts.stream_scenes == 0 {
        // A streamed stage 1 without bags: the detector is the result.
        v2xpnp_models::weights::save(&vs, &weights)?;
        return Ok(TrainSummary {
            weights,
            fcooper: None,
            elapsed_secs: trainer.started.elapsed().as_secs_f64(),
        });
    }
    if pos.stage > 4 {
        // Everything done already (a resumed finished run): keep the outputs.
        v2xpnp_models::weights::save(&vs, &weights)?;
        let fpath = opts
            .out_dir
            .join(format!("{}_fcooper.safetensors", cfg.name));
        return Ok(TrainSummary {
            weights,
            fcooper: fpath.is_file().then_some(fpath),
            elapsed_secs: trainer.started.elapsed().as_secs_f64(),
        });
    }

    // Stage 2: cache the frozen features (the bags', then the streamed scenes').
    freeze(&vs, &["agent.pillars", "agent.backbone"]);
    let (mut cache, mut steps, mut metas) = if opts.bags.is_empty() {
        (HashMap::new(), Vec::new(), Vec::new())
    } else {
        let scenes = Scenes::open(&opts.bags)?;
        let (cache, steps) = build_cache(&net, &scenes, cfg, opts.quiet)?;
        let metas = bag_metas(&scenes, &steps);
        (cache, steps, metas)
    };
    if opts.stream_scenes > 0 {
        let stream_cfg = opts.stream.clone().unwrap_or_default();
        let (c, s, m) = build_stream_cache(
            &net,
            &stream_cfg,
            cfg,
            opts.stream_scenes,
            metas.len(),
            opts.seed,
            opts.quiet,
        )?;
        cache.extend(c);
        steps.extend(s);
        metas.extend(m);
    }
    let metas: Metas = Arc::new(metas);
    if steps.is_empty() {
        bail!("the training bags have no step with a full history and ground truth");
    }
    let poses: Arc<HashMap<SweepKey, Pose2>> =
        Arc::new(cache.iter().map(|(k, (p, _))| (*k, *p)).collect());
    tracing::info!(
        "stage 2: cached {} frames for {} steps",
        cache.len(),
        steps.len()
    );

    let data = FuseData {
        metas: &metas,
        steps: &steps,
        poses: &poses,
        cache: &cache,
        loss: &loss,
    };
    // Stage 3: temporal + fusion + prediction.
    if pos.stage == 3 {
        let stage = FuseStage {
            label: "fuse",
            iters: opts.fuse_iters,
            start: pos.iteration,
            seed: opts.seed,
            multi_step_fraction: opts.multi_step_fraction,
        };
        run_fuse_stage(&mut trainer, &net, &vs, &stage, &data, |it| {
            trainer_checkpoint(
                opts,
                &vs,
                None,
                Position {
                    stage: 3,
                    iteration: it,
                },
            )
        })?;
        if opts.recalibrate_bn > 0 {
            recalibrate_decompressor(
                &net,
                opts,
                &metas,
                &steps,
                &poses,
                &cache,
                opts.recalibrate_bn,
                opts.seed ^ 0xb17,
            )?;
        }
        pos = Position {
            stage: 4,
            iteration: 0,
        };
        trainer.checkpoint(&vs, pos)?;
    }
    v2xpnp_models::weights::save(&vs, &weights)?;

    // Stage 4: F-Cooper from the same encoder.
    let mut fcooper = None;
    let fpath = opts
        .out_dir
        .join(format!("{}_fcooper.safetensors", cfg.name));
    if opts.fcooper_iters > 0 {
        tch::manual_seed(opts.seed as i64 + 1);
        let mut fvs = nn::VarStore::new(device);
        let fnet = V2xpnp::new(&fvs, cfg, FusionMode::Max)?;
        fvs.copy(&vs)?;
        let start = if pos.stage == 4 { pos.iteration } else { 0 };
        if start > 0
            && opts
                .out_dir
                .join("fcooper_checkpoint.safetensors")
                .is_file()
        {
            v2xpnp_models::weights::load(
                &mut fvs,
                &opts.out_dir.join("fcooper_checkpoint.safetensors"),
            )?;
        }
        freeze(&fvs, &["agent."]);
        let stage = FuseStage {
            label: "fcooper",
            iters: opts.fcooper_iters,
            start,
            seed: opts.seed + 1,
            multi_step_fraction: 0.0,
        };
        run_fuse_stage(&mut trainer, &fnet, &fvs, &stage, &data, |it| {
            trainer_checkpoint(
                opts,
                &vs,
                Some(&fvs),
                Position {
                    stage: 4,
                    iteration: it,
                },
            )
        })?;
        v2xpnp_models::weights::save(&fvs, &fpath)?;
        fcooper = Some(fpath);
    }
    trainer.checkpoint(
        &vs,
        Position {
            stage: 5,
            iteration: 0,
        },
    )?;
    Ok(TrainSummary {
        weights,
        fcooper,
        elapsed_secs: trainer.started.elapsed().as_secs_f64(),
    })
}

#[cfg(test)]
mod tests {
    use super::{optimizer, pred_ramp, revive_collapsed};
    use tch::nn::{self, OptimizerConfig};
    use tch::{Device, Kind, Tensor};
    use v2xpnp_models::network::{FusionMode, V2xpnp};
    use v2xpnp_models::ModelConfig;

    /// 200 steps at lr 0.01 on a loss whose gradient is zero for `w` (1.0 at the
    /// start); returns `w` after them.
    fn weight_without_gradient(opt: impl Fn(&nn::VarStore) -> nn::Optimizer) -> f64 {
        let vs = nn::VarStore::new(Device::Cpu);
        let w = vs.root().var("w", &[1], nn::Init::Const(1.0));
        let u = vs.root().var("u", &[1], nn::Init::Const(1.0));
        let mut o = opt(&vs);
        for _ in 0..200 {
            let loss = (&u * &u).sum(Kind::Float) + (&w * 0.0).sum(Kind::Float);
            o.backward_step(&loss);
        }
        w.double_value(&[0])
    }

    #[test]
    fn the_optimizer_does_not_decay_weights_without_gradient_to_zero() {
        // Adam with the decay in the gradient (the trainer through run S8): each step
        // moves w by about lr towards zero.
        let coupled =
            weight_without_gradient(|vs| nn::Adam::default().wd(1e-4).build(vs, 0.01).unwrap());
        assert!(coupled < 0.1, "coupled decay collapses w: {coupled}");
        // Decoupled: w shrinks by lr * wd per step, 2 % over 200 steps.
        let ours = weight_without_gradient(|vs| optimizer(vs, 0.01).unwrap());
        assert!(
            (ours - (1.0f64 - 0.01 * 0.01).powi(200)).abs() < 1e-5,
            "{ours}"
        );
    }

    #[test]
    fn collapsed_tensors_start_again_from_a_fresh_network() {
        let cfg = ModelConfig::lite();
        let vs = nn::VarStore::new(Device::Cpu);
        V2xpnp::new(&vs, &cfg, FusionMode::Attention).unwrap();
        let fresh = nn::VarStore::new(Device::Cpu);
        V2xpnp::new(&fresh, &cfg, FusionMode::Attention).unwrap();
        assert!(revive_collapsed(&vs, &fresh).unwrap().is_empty());
        let vars = vs.variables();
        let _guard = tch::no_grad_guard();
        for name in [
            "ego.fusion.0.agents.q.weight",
            "ego.fusion.0.agents.relation_att",
            "ego.fusion.0.agents.q.bias",
            "ego.decompress.rotation.weight",
        ] {
            let mut t = vars[name].shallow_clone();
            t.copy_(&(Tensor::ones_like(&t) * 1e-38));
        }
        let keep = vars["ego.fusion.0.agents.v.weight"].copy();
        // The decompressor's rotation term starts at zero, so zero is not a collapse.
        let revived = [
            "ego.fusion.0.agents.q.bias",
            "ego.fusion.0.agents.q.weight",
            "ego.fusion.0.agents.relation_att",
        ];
        assert_eq!(revive_collapsed(&vs, &fresh).unwrap(), revived);
        let fresh_vars = fresh.variables();
        for name in revived {
            assert!(vars[name].equal(&fresh_vars[name]), "{name}");
        }
        assert!(vars["ego.fusion.0.agents.v.weight"].equal(&keep));
    }

    #[test]
    fn the_prediction_weight_grows_then_holds() {
        // Half of 100 iterations to reach 0.1: 0.002 after the first, 0.05 midway
        // through the ramp, 0.1 from iteration 49 on.
        assert!((pred_ramp(0.1, 0.5, 0, 100) - 0.002).abs() < 1e-12);
        assert!((pred_ramp(0.1, 0.5, 24, 100) - 0.05).abs() < 1e-12);
        assert!((pred_ramp(0.1, 0.5, 49, 100) - 0.1).abs() < 1e-12);
        assert!((pred_ramp(0.1, 0.5, 99, 100) - 0.1).abs() < 1e-12);
        let ramp: Vec<f64> = (0..50).map(|i| pred_ramp(0.1, 0.5, i, 100)).collect();
        assert!(ramp.windows(2).all(|w| w[0] < w[1]));
        // No ramp, or a stage too short for one: the scale throughout.
        assert_eq!(pred_ramp(0.3, 0.0, 0, 100), 0.3);
        assert_eq!(pred_ramp(0.3, 0.5, 0, 1), 0.3);
    }
}
