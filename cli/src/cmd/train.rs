//! `v2xpnp train --data BAG... --out-dir DIR`: the staged schedule of
//! [`v2xpnp_pipeline::train`] (single-frame detection, feature cache, temporal +
//! fusion + prediction, F-Cooper), with a progress bar, `metrics.jsonl`,
//! checkpoints and `--resume`.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context as _, Result};
use clap::Args;
use v2xpnp_models::device::parse_device;
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::stream::{Density, StreamConfig};
use v2xpnp_pipeline::train::{train, TrainOptions};

use super::eval::share_path;

/// `v2xpnp train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Training bags (simulated or converted scenarios); they feed every stage, or
    /// stages 2-4 with `--stream` (then optional: without them training ends after
    /// the streamed stage 1).
    #[arg(long, num_args = 1.., required_unless_present_any = ["stream", "stream_scenes"])]
    pub data: Vec<PathBuf>,
    /// Stage 1 streams fresh scenes from the simulator (training seeds only,
    /// `v2xpnp_pipeline::protocol`) instead of reading the bags' sweeps.
    #[arg(long)]
    pub stream: bool,
    /// Streamed LiDAR densities, `BEAMS` (0.2 degrees) or `BEAMS@DEGREES`, one drawn
    /// per scene (density augmentation).
    #[arg(long, value_delimiter = ',', default_value = "16@1.2,32,64,128")]
    pub stream_densities: Vec<String>,
    /// Streamed presets, one drawn per scene.
    #[arg(
        long,
        value_delimiter = ',',
        default_value = "vc,ic,v2v,tjunction,roundabout"
    )]
    pub stream_presets: Vec<String>,
    /// Scenes simulated for stages 2-4 (fusion, F-Cooper) on top of `--data`: every
    /// agent's sweep at every 0.5 s step, encoded once by the frozen backbone.
    #[arg(long, default_value_t = 0)]
    pub stream_scenes: usize,
    /// Seconds simulated per streamed scene.
    #[arg(long, default_value_t = 20.0)]
    pub stream_duration_secs: f64,
    /// Frames cast per streamed scene before the next one (each gives every agent's
    /// sweep).
    #[arg(long, default_value_t = 24)]
    pub stream_frames_per_scene: usize,
    /// Output directory: `<config>.safetensors`, `<config>_fcooper.safetensors`,
    /// `stage1.safetensors` (when stage 1 ran), `checkpoint.*`, `metrics.jsonl`.
    #[arg(long)]
    pub out_dir: PathBuf,
    /// Model configuration YAML (default: the shipped lite config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Seed of initialisation, shuffling and augmentation.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Stage 1 (single-frame detection) iterations.
    #[arg(long, default_value_t = 1500)]
    pub detect_iters: usize,
    /// Stage 1 sweeps per batch.
    #[arg(long, default_value_t = 2)]
    pub detect_batch: usize,
    /// Stage 1 learning rate.
    #[arg(long, default_value_t = 2e-3)]
    pub detect_lr: f64,
    /// Stage 1 trains PointPillars alone (pillar net, backbone, heads on the
    /// backbone's map): several times more sweeps per second; what lies between
    /// trains in stage 3.
    #[arg(long)]
    pub detect_heads_only: bool,
    /// Scale of the prediction loss in stage 1: a single frame shows no motion, and
    /// the squared 3 s errors of moving vehicles would otherwise dominate the
    /// clipped gradient of the detector.
    #[arg(long, default_value_t = 0.2)]
    pub detect_pred_scale: f64,
    /// Scale of the prediction loss that stages 3 and 4 reach (on top of
    /// `loss.pred_weight`): the squared errors of 3 s trajectories, in square metres,
    /// are tens of times the detection terms, and at scale 1 they take the clipped
    /// gradient and the boxes' precision with it.
    #[arg(long, default_value_t = 0.1)]
    pub fuse_pred_scale: f64,
    /// Share of stages 3 and 4 over which the prediction loss scale grows linearly
    /// from 0 to `--fuse-pred-scale` (the paper's dynamic loss weighting; 0 keeps it
    /// constant).
    #[arg(long, default_value_t = 0.5)]
    pub fuse_pred_ramp: f64,
    /// Stage 3 (temporal + fusion + prediction) iterations, one scene each.
    #[arg(long, default_value_t = 2000)]
    pub fuse_iters: usize,
    /// Stage 3 and 4 learning rate.
    #[arg(long, default_value_t = 1e-3)]
    pub fuse_lr: f64,
    /// Stage 4 (F-Cooper) iterations; 0 skips it.
    #[arg(long, default_value_t = 500)]
    pub fcooper_iters: usize,
    /// Probability of dropping each peer in stage 3.
    #[arg(long, default_value_t = 0.25)]
    pub peer_dropout: f64,
    /// Share of stage-3 scenes trained in multi-step communication (frames sent,
    /// fused over time at the ego); the rest one-step.
    #[arg(long, default_value_t = 0.25)]
    pub multi_step_fraction: f64,
    /// Scenes per link path (one-step, multi-step) for recomputing the
    /// decompressor's batch-norm statistics after stage 3 (0: off).
    #[arg(long, default_value_t = 200)]
    pub recalibrate_bn: usize,
    /// Iterations between checkpoints.
    #[arg(long, default_value_t = 200)]
    pub checkpoint_every: usize,
    /// Continue from OUT_DIR/checkpoint.json.
    #[arg(long)]
    pub resume: bool,
    /// Start from these weights (a previous run's) instead of a fresh initialisation;
    /// tensors the file lacks (parts added since) keep their initial values.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Torch CPU threads (0: torch's default).
    #[arg(long, default_value_t = 0)]
    pub threads: i32,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
}

/// Runs `v2xpnp train`.
pub fn run(args: TrainArgs, out: &mut dyn Write) -> Result<()> {
    let config = args
        .config
        .clone()
        .unwrap_or_else(|| share_path("models/configs/lite.yaml"));
    let model = ModelConfig::load(&config)?;
    for b in &args.data {
        if !b.exists() {
            bail!("training bag {}: no such file or folder", b.display());
        }
    }
    if args.checkpoint_every == 0 {
        bail!("--checkpoint-every must be positive");
    }
    if args.threads > 0 {
        tch::set_num_threads(args.threads);
    }
    let device = parse_device(&args.device)?;
    if args.data.is_empty()
        && args.stream_scenes == 0
        && (args.fuse_iters > 0 || args.fcooper_iters > 0)
    {
        tracing::warn!("no --data and no --stream-scenes: training ends after stage 1");
    }
    let stream = if args.stream || args.stream_scenes > 0 {
        let presets = args
            .stream_presets
            .iter()
            .map(|p| {
                p.parse::<v2xpnp_sim::Preset>()
                    .map_err(|e| anyhow::anyhow!("--stream-presets {p}: {e}"))
            })
            .collect::<Result<Vec<_>>>()?;
        let densities = args
            .stream_densities
            .iter()
            .map(|d| Density::parse(d).with_context(|| format!("--stream-densities {d}")))
            .collect::<Result<Vec<_>>>()?;
        Some(StreamConfig {
            presets,
            densities,
            frames_per_scenario: args.stream_frames_per_scene.max(1),
            duration_secs: args.stream_duration_secs,
            future_steps: model.head.future_steps,
            future_period_secs: model.head.future_period_secs,
        })
    } else {
        None
    };
    let opts = TrainOptions {
        stream_scenes: args.stream_scenes,
        stream_detect: args.stream,
        detect_heads_only: args.detect_heads_only,
        stream,
        model,
        bags: args.data,
        out_dir: args.out_dir,
        device,
        seed: args.seed,
        detect_iters: args.detect_iters,
        detect_batch: args.detect_batch.max(1),
        detect_lr: args.detect_lr,
        fuse_iters: args.fuse_iters,
        fuse_lr: args.fuse_lr,
        fcooper_iters: args.fcooper_iters,
        peer_dropout: args.peer_dropout,
        multi_step_fraction: args.multi_step_fraction.clamp(0.0, 1.0),
        recalibrate_bn: args.recalibrate_bn,
        detect_pred_scale: args.detect_pred_scale.max(0.0),
        fuse_pred_scale: args.fuse_pred_scale.max(0.0),
        fuse_pred_ramp: args.fuse_pred_ramp.clamp(0.0, 1.0),
        checkpoint_every: args.checkpoint_every,
        resume: args.resume,
        init: args.init,
        quiet: args.quiet,
    };
    let summary = train(&opts).context("training")?;
    writeln!(
        out,
        "trained in {:.0} s: {}{}",
        summary.elapsed_secs,
        summary.weights.display(),
        summary
            .fcooper
            .map(|p| format!(", {}", p.display()))
            .unwrap_or_default()
    )?;
    Ok(())
}
