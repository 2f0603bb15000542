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
use v2xpnp_pipeline::train::{train, TrainOptions};

use super::eval::share_path;

/// `v2xpnp train`.
#[derive(Debug, Args)]
pub struct TrainArgs {
    /// Training bags (simulated or converted scenarios).
    #[arg(long, num_args = 1.., required = true)]
    pub data: Vec<PathBuf>,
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
    let opts = TrainOptions {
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
        detect_pred_scale: 0.2,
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
