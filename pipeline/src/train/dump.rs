//! A fixed stage-3 batch for the PyTorch peer's trainer (issue 15 item 5,
//! `peer/torch/README.md`).
//!
//! Stage 3 (one-step fusion) of [`super::train`] on a few fixed scenes of one bag, in
//! the trainer's own code: the frozen pillar net and backbone encode every sweep a
//! scene's histories use into the f16 feature cache ([`super::build_cache`]'s
//! encoding), the scenes are [`super::FuseScene`]s, the forward pass is
//! [`super::fuse_forward`], the loss [`Loss::compute`] with the stage's prediction
//! ramp, the optimizer [`super::optimizer`] (AdamW, decay 0.01) with the stage's
//! cosine schedule and the trainer's gradient clipping (total norm 10).
//!
//! What differs from a training run is only the choice of the scenes: the loader's
//! random choices (step, ego, collaboration mode, peer dropout, pose jitter) are
//! replaced by a fixed one: `scenes` step stamps evenly over the bag, the ego of scene
//! `s` agent `2 s mod n`, every peer within the communication range (at most
//! `fusion.max_agents`), no jitter.
//!
//! Written to one safetensors file, per scene `s` (`scene.{s}.*`): the network inputs
//! (`frames [N, T, C, H, W]` f32, the cached f16 features or zeros for a missing slot,
//! `current_from_past [N, T, 3]`, `ages [N, T]`, `frame_mask [N, T]`, `ego_from_agent
//! [N, 3]`, `agent_types [N]`, the map batch `map.*`), the targets (`targets.labels`,
//! `.reg`, `.traj`, `.traj_valid`) and the loss terms at the initial weights
//! (`loss.{cls,reg,pred,total}` at iteration 0's prediction scale); then `train.*`:
//! `iters` steps of the stage on the mean of the scenes' losses (what data-parallel
//! training on one scene per process averages): each step's learning rate,
//! prediction scale, mean loss before the step and every scene's terms, and the loss
//! after the last step; `config.*` the stage's hyper-parameters.

use std::collections::HashMap;
use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use tch::nn;
use tch::{Device, Kind, Tensor};
use v2xpnp_data::SampleConfig;
use v2xpnp_models::anchors::Anchors;
use v2xpnp_models::loss::Loss;
use v2xpnp_models::map::MapBatch;
use v2xpnp_models::network::{FusionMode, V2xpnp};
use v2xpnp_models::ModelConfig;

use super::{
    cosine_lr, freeze, fuse_forward, map_batch, optimizer, pred_ramp, revive_collapsed, targets_of,
    FeatureCache, FuseScene, Scenes, SweepKey,
};
use crate::scene::{agent_type, grid_truth};

/// The trainer's gradient clipping (total L2 norm), as in every stage.
pub const CLIP_NORM: f64 = 10.0;

/// What [`dump_fuse_batch`] runs.
#[derive(Debug, Clone)]
pub struct DumpOptions {
    /// The model.
    pub model: ModelConfig,
    /// The bag the scenes come from.
    pub bag: PathBuf,
    /// Initial weights (as `v2xpnp train --init`: collapsed tensors start again from
    /// the seeded initialisation); `None`: the seeded initialisation.
    pub init: Option<PathBuf>,
    /// Seed of the initialisation.
    pub seed: u64,
    /// Scenes in the batch.
    pub scenes: usize,
    /// Stage-3 steps to run on the batch.
    pub iters: usize,
    /// Length of the stage the schedule is computed for (learning-rate warm-up and
    /// cosine, prediction ramp); at least `iters`.
    pub stage_iters: usize,
    /// Stage 3 learning rate (`--fuse-lr`).
    pub fuse_lr: f64,
    /// `--fuse-pred-scale`.
    pub pred_scale: f64,
    /// `--fuse-pred-ramp`.
    pub pred_ramp: f64,
    /// The dump.
    pub out: PathBuf,
    /// Where the initial weights go (what the peer starts from).
    pub weights_out: PathBuf,
    /// Where the weights after the `iters` steps go, if anywhere.
    pub trained_out: Option<PathBuf>,
}

/// What the dump measured.
#[derive(Debug, Clone)]
pub struct DumpSummary {
    /// Agents per scene.
    pub agents: Vec<usize>,
    /// Positive anchors per scene.
    pub positives: Vec<i64>,
    /// Mean total loss before each step, then after the last.
    pub losses: Vec<f64>,
}

fn scalar(v: f64) -> Tensor {
    Tensor::from_slice(&[v])
}

/// The fixed scenes: `count` step stamps evenly over bag 0 of `scenes`.
fn fixed_scenes(
    scenes: &Scenes,
    cfg: &ModelConfig,
    count: usize,
) -> Result<(Vec<FuseScene>, Vec<SweepKey>)> {
    let sample_cfg = SampleConfig {
        history_frames: cfg.temporal.history_frames,
        ..SampleConfig::default()
    };
    let bag = &scenes.bags[0];
    let steps: Vec<u64> = bag
        .step_stamps(&sample_cfg)
        .into_iter()
        .filter(|&t| !bag.objects_at(t, &sample_cfg).is_empty())
        .collect();
    if steps.len() < count || count == 0 {
        bail!(
            "{} steps with a full history and ground truth, {count} wanted",
            steps.len()
        );
    }
    let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
    let t_frames = cfg.temporal.history_frames as u64;
    let step_ns = (cfg.temporal.frame_period_secs * 1e9).round() as u64;
    let n = bag.agents.len();
    let mut out = Vec::with_capacity(count);
    let mut keys = Vec::new();
    for s in 0..count {
        let t = steps[if count == 1 {
            0
        } else {
            s * (steps.len() - 1) / (count - 1)
        }];
        let ego = (2 * s) % n;
        let pose_of = |a: usize| -> Result<Option<v2xpnp_vocab::Pose2>> {
            Ok(scenes.sweep((0, a, t))?.map(|sw| sw.pose))
        };
        let ego_pose = pose_of(ego)?.context("the ego has no sweep at the step")?;
        let mut agents = vec![(ego, ego_pose)];
        for a in (0..n).filter(|&a| a != ego) {
            if let Some(p) = pose_of(a)? {
                if p.distance(&ego_pose) <= cfg.fusion.comm_range_m
                    && agents.len() < cfg.fusion.max_agents
                {
                    agents.push((a, p));
                }
            }
        }
        let mut slots_of = Vec::with_capacity(agents.len());
        for &(a, _) in &agents {
            let slots: Vec<Option<SweepKey>> = (0..t_frames)
                .rev()
                .map(|k| t.checked_sub(k * step_ns).map(|st| (0, a, st)))
                .collect();
            keys.extend(slots.iter().flatten().copied());
            slots_of.push((agent_type(&bag.agents[a]), slots));
        }
        let names: Vec<&str> = agents
            .iter()
            .map(|&(a, _)| bag.agents[a].name.as_str())
            .collect();
        let objects = bag.objects_at(t, &sample_cfg);
        let gt = grid_truth(&objects, &ego_pose, &cfg.grid, names[0], &names, false);
        let map = map_batch(cfg, scenes.maps[0].as_deref(), &ego_pose, false)?
            .map(|m| MapBatch::from_inputs(&[&m]))
            .transpose()?;
        out.push(FuseScene {
            agents: slots_of,
            poses: agents.iter().map(|&(_, p)| p).collect(),
            targets: targets_of(&anchors, &gt, cfg)?,
            map,
            multi_step: false,
        });
    }
    keys.sort_unstable();
    keys.dedup();
    Ok((out, keys))
}

/// The cache of `keys`, encoded as [`super::build_cache`] encodes (eval mode, f16).
fn cache_of(net: &V2xpnp, scenes: &Scenes, keys: &[SweepKey]) -> Result<FeatureCache> {
    let mut cache = HashMap::with_capacity(keys.len());
    for &key in keys {
        let Some(s) = scenes.sweep(key)? else {
            continue;
        };
        let bev = tch::no_grad(|| net.agent.encode_sweep(&s.xyz_m, &s.intensity, false))?
            .squeeze_dim(0)
            .to_kind(Kind::Half)
            .to_device(Device::Cpu);
        cache.insert(key, (s.pose, bev));
    }
    Ok(cache)
}

/// The network inputs of a scene as [`super::one_step_link`] builds them, for the dump.
fn scene_tensors(
    s: usize,
    scene: &FuseScene,
    cache: &FeatureCache,
) -> Result<Vec<(String, Tensor)>> {
    let mut frames = Vec::new();
    let (mut poses, mut ages, mut masks) = (Vec::new(), Vec::new(), Vec::new());
    for (_, slots) in &scene.agents {
        let (layout, current) = super::participant_history(slots, cache)?;
        for k in slots {
            frames.push(match k.and_then(|k| cache.get(&k)) {
                Some((_, f)) => f.to_kind(Kind::Float),
                None => current.1.to_kind(Kind::Float).zeros_like(),
            });
        }
        poses.extend(
            layout
                .current_from_past
                .iter()
                .flat_map(|&(x, y, w)| [x, y, w]),
        );
        ages.extend(layout.ages_secs);
        masks.extend(layout.mask);
    }
    let n = scene.agents.len() as i64;
    let t = (masks.len() as i64) / n;
    let f = Tensor::stack(&frames, 0);
    let fs = f.size();
    let ego = scene.poses[0];
    let ego_from: Vec<f64> = scene
        .poses
        .iter()
        .flat_map(|p| {
            let (x, y, w) = ego.relative(p);
            [x, y, w]
        })
        .collect();
    let types: Vec<i64> = scene.agents.iter().map(|(t, _)| i64::from(*t)).collect();
    let p = |k: &str| format!("scene.{s}.{k}");
    let mut out = vec![
        (p("frames"), f.view([n, t, fs[1], fs[2], fs[3]])),
        (
            p("current_from_past"),
            Tensor::from_slice(&poses).view([n, t, 3]),
        ),
        (p("ages"), Tensor::from_slice(&ages).view([n, t])),
        (p("frame_mask"), Tensor::from_slice(&masks).view([n, t])),
        (
            p("ego_from_agent"),
            Tensor::from_slice(&ego_from).view([n, 3]),
        ),
        (p("agent_types"), Tensor::from_slice(&types)),
        (p("targets.labels"), scene.targets.labels.shallow_clone()),
        (p("targets.reg"), scene.targets.reg.shallow_clone()),
        (p("targets.traj"), scene.targets.traj.shallow_clone()),
        (
            p("targets.traj_valid"),
            scene.targets.traj_valid.shallow_clone(),
        ),
    ];
    if let Some(m) = &scene.map {
        out.extend([
            (p("map.pieces"), m.pieces.shallow_clone()),
            (p("map.piece_mask"), m.piece_mask.shallow_clone()),
            (p("map.centres"), m.centres.shallow_clone()),
            (p("map.nearest"), m.nearest.shallow_clone()),
            (p("map.nearest_mask"), m.nearest_mask.shallow_clone()),
        ]);
    }
    Ok(out)
}

/// Builds the fixed batch, runs `iters` stage-3 steps on it and writes the dump.
///
/// # Errors
///
/// A bag without enough steps, weights that do not fit, an I/O error.
pub fn dump_fuse_batch(opts: &DumpOptions) -> Result<DumpSummary> {
    let cfg = &opts.model;
    let device = Device::Cpu;
    tch::manual_seed(opts.seed as i64);
    let mut vs = nn::VarStore::new(device);
    let net = V2xpnp::new(&vs, cfg, FusionMode::Attention)?;
    if let Some(init) = &opts.init {
        v2xpnp_models::weights::load_matching(&mut vs, init)?;
        let fresh = nn::VarStore::new(device);
        V2xpnp::new(&fresh, cfg, FusionMode::Attention)?;
        revive_collapsed(&vs, &fresh)?;
    }
    v2xpnp_models::weights::save(&vs, &opts.weights_out)?;
    let stage_iters = opts.stage_iters.max(opts.iters);

    let scenes = Scenes::open(std::slice::from_ref(&opts.bag))?;
    let (batch, keys) = fixed_scenes(&scenes, cfg, opts.scenes)?;
    let cache = cache_of(&net, &scenes, &keys)?;
    freeze(&vs, &["agent.pillars", "agent.backbone"]);
    let loss = Loss::new(&cfg.loss);

    let mut tensors = Vec::new();
    for (s, scene) in batch.iter().enumerate() {
        tensors.extend(scene_tensors(s, scene, &cache)?);
    }
    // The terms at the initial weights (a forward in training mode, as the stage's).
    let ps0 = pred_ramp(opts.pred_scale, opts.pred_ramp, 0, stage_iters);
    for (s, scene) in batch.iter().enumerate() {
        let out = tch::no_grad(|| fuse_forward(&net, scene, &cache, device))?;
        let terms = loss.compute(&out, &scene.targets, ps0)?;
        for (k, v) in [
            ("cls", &terms.cls),
            ("reg", &terms.reg),
            ("pred", &terms.pred),
            ("total", &terms.total),
        ] {
            tensors.push((format!("scene.{s}.loss.{k}"), v.to_kind(Kind::Double)));
        }
    }

    let mut opt = optimizer(&vs, opts.fuse_lr)?;
    let (mut lrs, mut scales, mut losses, mut terms_log) = (vec![], vec![], vec![], vec![]);
    let mean_loss = |ps: f64, log: Option<&mut Vec<f64>>| -> Result<Tensor> {
        let mut total: Option<Tensor> = None;
        let mut rows = Vec::new();
        for scene in &batch {
            let out = fuse_forward(&net, scene, &cache, device)?;
            let t = loss.compute(&out, &scene.targets, ps)?;
            rows.extend([&t.cls, &t.reg, &t.pred, &t.total].map(|x| x.double_value(&[])));
            total = Some(match total {
                Some(a) => a + &t.total,
                None => t.total,
            });
        }
        if let Some(l) = log {
            l.extend(rows);
        }
        Ok(total.context("no scenes")? / batch.len() as f64)
    };
    for it in 0..opts.iters {
        let lr = cosine_lr(opts.fuse_lr, it, stage_iters);
        opt.set_lr(lr);
        let ps = pred_ramp(opts.pred_scale, opts.pred_ramp, it, stage_iters);
        let total = mean_loss(ps, Some(&mut terms_log))?;
        losses.push(total.double_value(&[]));
        lrs.push(lr);
        scales.push(ps);
        opt.backward_step_clip_norm(&total, CLIP_NORM);
    }
    let ps_end = pred_ramp(
        opts.pred_scale,
        opts.pred_ramp,
        opts.iters.saturating_sub(1),
        stage_iters,
    );
    let after = tch::no_grad(|| mean_loss(ps_end, None))?.double_value(&[]);
    losses.push(after);
    if let Some(path) = &opts.trained_out {
        v2xpnp_models::weights::save(&vs, path)?;
    }
    let k = opts.iters as i64;
    let sc = batch.len() as i64;
    tensors.extend([
        ("train.lr".to_string(), Tensor::from_slice(&lrs)),
        ("train.pred_scale".to_string(), Tensor::from_slice(&scales)),
        (
            "train.loss".to_string(),
            Tensor::from_slice(&losses[..opts.iters]),
        ),
        (
            "train.scene_terms".to_string(),
            Tensor::from_slice(&terms_log).view([k, sc, 4]),
        ),
        ("train.loss_after".to_string(), scalar(after)),
        ("train.pred_scale_after".to_string(), scalar(ps_end)),
        ("config.fuse_lr".to_string(), scalar(opts.fuse_lr)),
        ("config.pred_scale".to_string(), scalar(opts.pred_scale)),
        ("config.pred_ramp".to_string(), scalar(opts.pred_ramp)),
        ("config.stage_iters".to_string(), scalar(stage_iters as f64)),
        ("config.iters".to_string(), scalar(opts.iters as f64)),
        ("config.scenes".to_string(), scalar(batch.len() as f64)),
        ("config.clip_norm".to_string(), scalar(CLIP_NORM)),
        (
            "config.weight_decay".to_string(),
            scalar(super::WEIGHT_DECAY),
        ),
    ]);
    let contiguous: Vec<(String, Tensor)> = tensors
        .into_iter()
        .map(|(n, x)| (n, x.contiguous()))
        .collect();
    Tensor::write_safetensors(&contiguous, &opts.out)
        .with_context(|| format!("writing {}", opts.out.display()))?;
    Ok(DumpSummary {
        agents: batch.iter().map(|s| s.agents.len()).collect(),
        positives: batch.iter().map(|s| s.targets.num_positive()).collect(),
        losses,
    })
}

/// The detections of scene `scene` of a dump with the weights `weights`, by the nodes'
/// inference path: every tensor of the file loaded strictly into a fresh network
/// ([`v2xpnp_models::weights::load`], as the nodes load), then each agent's history
/// aligned and fused in eval mode, compressed, and the ego's fusion, heads, decoding
/// and NMS on the result.
///
/// # Errors
///
/// Weights that do not fit the config, a dump without the scene.
pub fn detections_from_dump(
    cfg: &ModelConfig,
    weights: &std::path::Path,
    dump: &std::path::Path,
    scene: usize,
) -> Result<Vec<v2xpnp_models::decode::DetectedObject>> {
    let _guard = tch::no_grad_guard();
    let mut vs = nn::VarStore::new(Device::Cpu);
    let net = V2xpnp::new(&vs, cfg, FusionMode::Attention)?;
    v2xpnp_models::weights::load(&mut vs, weights)?;
    let d: HashMap<String, Tensor> = Tensor::read_safetensors(dump)
        .with_context(|| format!("reading {}", dump.display()))?
        .into_iter()
        .collect();
    let get = |k: &str| -> Result<&Tensor> {
        d.get(&format!("scene.{scene}.{k}"))
            .with_context(|| format!("{}: no scene.{scene}.{k}", dump.display()))
    };
    let frames = get("frames")?;
    let (n, t) = (frames.size()[0], frames.size()[1]);
    let past = Vec::<f64>::try_from(&get("current_from_past")?.reshape([-1]))?;
    let mut aligned = Vec::with_capacity(n as usize);
    for i in 0..n {
        let poses: Vec<(f64, f64, f64)> = (0..t as usize)
            .map(|k| {
                let o = (i as usize * t as usize + k) * 3;
                (past[o], past[o + 1], past[o + 2])
            })
            .collect();
        aligned.push(net.agent.align_history(&frames.get(i), &poses)?);
    }
    let fused = net.agent.fuse_history(
        &Tensor::stack(&aligned, 0),
        get("ages")?,
        get("frame_mask")?,
        false,
    )?;
    let sent = net.agent.compress(&fused)?;
    let ego = Vec::<f64>::try_from(&get("ego_from_agent")?.reshape([-1]))?;
    let map = MapBatch {
        pieces: get("map.pieces")?.shallow_clone(),
        piece_mask: get("map.piece_mask")?.shallow_clone(),
        centres: get("map.centres")?.shallow_clone(),
        nearest: get("map.nearest")?.shallow_clone(),
        nearest_mask: get("map.nearest_mask")?.shallow_clone(),
    };
    let input = v2xpnp_models::network::FusionInput {
        features: sent.unsqueeze(0),
        ego_from_agent: vec![ego.chunks_exact(3).map(|p| (p[0], p[1], p[2])).collect()],
        agent_types: get("agent_types")?.view([1, n]),
        agent_mask: Tensor::ones([1, n], (Kind::Bool, Device::Cpu)),
        map: Some(&map),
    };
    let out = net.ego.forward_t(&input, false)?;
    let anchors = Anchors::new(&cfg.anchors, &cfg.grid);
    Ok(v2xpnp_models::decode::decode(&out, &anchors, &cfg.post)?
        .into_iter()
        .next()
        .unwrap_or_default())
}
