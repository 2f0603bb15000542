//! `v2xpnp bench`: the measurements of `scripts/gpu_check.sh` (issue 15 item 3) from
//! the release binary, where there is no Rust to run `cargo bench`:
//!
//! - `--part step`: one agent's step and the ego's 4-agent fusion, the same
//!   measurement as `models/benches/step.rs` (random weights, a LiDAR-like cloud, a
//!   crossroads map), in fp32 or fp16 (`VarStore::half`); on CUDA each stage ends with
//!   a device synchronisation, so the times are the GPU's, not the launches'.
//! - `--part train`: a short burst of stage 1 of `v2xpnp train --stream` (single-frame
//!   detection on freshly simulated sweeps) in a temporary folder; sweeps per second
//!   from `metrics.jsonl` between its first and last iteration (the set-up and the
//!   first iteration excluded).
//!
//! Each run writes one JSON object (`--json FILE`, and a summary line on stdout). An
//! fp16 step the network cannot run is reported as `"status": "not supported"` with
//! libtorch's reason, not as an error and not as a number.

use std::io::Write;
use std::panic::{catch_unwind, AssertUnwindSafe};
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context as _, Result};
use clap::{Args, ValueEnum};
use serde_json::{json, Value};
use tch::{nn, Device};
use v2xpnp_models::device::parse_device;
use v2xpnp_models::network::{FusionMode, V2xpnp};
use v2xpnp_models::synthetic::{measure_step, FUSED_AGENTS};
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::stream::{Density, StreamConfig};
use v2xpnp_pipeline::train::{train, TrainOptions};

/// What to measure.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Part {
    /// Agent step and 4-agent fusion (models/benches/step.rs).
    Step,
    /// Samples per second of a short streamed stage-1 training burst.
    Train,
}

/// Weights' and activations' precision of `--part step`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Precision {
    /// Single precision (what the nodes run).
    Fp32,
    /// Half precision: the VarStore converted with `half()`.
    Fp16,
}

/// `v2xpnp bench`.
#[derive(Debug, Args)]
pub struct BenchArgs {
    /// What to measure.
    #[arg(long, value_enum)]
    pub part: Part,
    /// Built-in model configuration: `lite` or `paper`.
    #[arg(long, default_value = "lite")]
    pub config: String,
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// Precision of `--part step`.
    #[arg(long, value_enum, default_value = "fp32")]
    pub precision: Precision,
    /// Points per LiDAR cloud of `--part step`.
    #[arg(long, default_value_t = 220_000)]
    pub points: usize,
    /// Timed steps of `--part step` (medians and maxima over them).
    #[arg(long, default_value_t = 20)]
    pub iterations: usize,
    /// Untimed steps before them (CUDA's kernel selection, allocator).
    #[arg(long, default_value_t = 3)]
    pub warmup: usize,
    /// Stage-1 iterations of `--part train` (at least 2: the rate is taken between
    /// the first and the last).
    #[arg(long, default_value_t = 30)]
    pub train_iters: usize,
    /// Sweeps per stage-1 batch of `--part train`.
    #[arg(long, default_value_t = 2)]
    pub train_batch: usize,
    /// Streamed LiDAR density of `--part train` (`BEAMS` or `BEAMS@DEGREES`).
    #[arg(long, default_value = "32")]
    pub train_density: String,
    /// Torch CPU threads (0: torch's default).
    #[arg(long, default_value_t = 0)]
    pub threads: i32,
    /// Write the result, one JSON object, here.
    #[arg(long)]
    pub json: Option<PathBuf>,
}

/// Runs `v2xpnp bench`.
pub fn run(args: BenchArgs, out: &mut dyn Write) -> Result<()> {
    if args.threads > 0 {
        tch::set_num_threads(args.threads);
    }
    let device = parse_device(&args.device)?;
    let cfg = match args.config.as_str() {
        "lite" => ModelConfig::lite(),
        "paper" => ModelConfig::paper(),
        other => bail!("--config {other}: `lite` or `paper`"),
    };
    let result = match args.part {
        Part::Step => {
            if args.iterations == 0 {
                bail!("--iterations must be positive");
            }
            step_part(&args, &cfg, device)?
        }
        Part::Train => train_part(&args, &cfg, device)?,
    };
    let text = serde_json::to_string_pretty(&result)?;
    if let Some(path) = &args.json {
        std::fs::write(path, format!("{text}\n"))
            .with_context(|| format!("writing {}", path.display()))?;
    }
    writeln!(out, "{text}")?;
    Ok(())
}

fn device_name(device: Device) -> String {
    match device {
        Device::Cpu => "cpu".into(),
        Device::Cuda(i) => format!("cuda:{i}"),
        other => format!("{other:?}"),
    }
}

/// `--part step`; fp16 that libtorch refuses is `"not supported"`.
fn step_part(args: &BenchArgs, cfg: &ModelConfig, device: Device) -> Result<Value> {
    let base = json!({
        "part": "step",
        "config": cfg.name,
        "device": device_name(device),
        "precision": match args.precision { Precision::Fp32 => "fp32", Precision::Fp16 => "fp16" },
        "points": args.points,
        "threads": tch::get_num_threads(),
    });
    let measured = catch_unwind(AssertUnwindSafe(|| step_measurement(args, cfg, device)));
    let reason = match (measured, args.precision) {
        (Ok(Ok(v)), _) => return Ok(merge(base, v)),
        (Ok(Err(e)), Precision::Fp32) => return Err(e.context("fp32 step")),
        (Err(panic), Precision::Fp32) => bail!("fp32 step panicked: {}", panic_text(&*panic)),
        (Ok(Err(e)), Precision::Fp16) => format!("{e:#}"),
        (Err(panic), Precision::Fp16) => panic_text(&*panic),
    };
    Ok(merge(
        base,
        json!({ "status": "not supported", "reason": first_lines(&reason) }),
    ))
}

fn merge(mut a: Value, b: Value) -> Value {
    if let (Some(a), Value::Object(b)) = (a.as_object_mut(), b) {
        a.extend(b);
    }
    a
}

fn panic_text(panic: &(dyn std::any::Any + Send)) -> String {
    panic
        .downcast_ref::<String>()
        .cloned()
        .or_else(|| panic.downcast_ref::<&str>().map(|s| (*s).to_owned()))
        .unwrap_or_else(|| "a panic without a message".into())
}

/// libtorch's messages carry a C++ backtrace ("Exception raised from ..." and frames,
/// real or escaped newlines in a `Debug` string): keep the message.
fn first_lines(s: &str) -> String {
    let end = ["\\nException raised", "\nException raised", "\\n", "\n"]
        .iter()
        .filter_map(|m| s.find(m))
        .min()
        .unwrap_or(s.len());
    s[..end].chars().take(400).collect()
}

/// The measurement of `models/benches/step.rs` ([`measure_step`]) with warm-up steps,
/// as JSON.
fn step_measurement(args: &BenchArgs, cfg: &ModelConfig, device: Device) -> Result<Value> {
    let _guard = tch::no_grad_guard();
    tch::manual_seed(0);
    let mut vs = nn::VarStore::new(device);
    let net = V2xpnp::new(&vs, cfg, FusionMode::Attention)?;
    if args.precision == Precision::Fp16 {
        vs.half();
    }
    let params: i64 = vs
        .trainable_variables()
        .iter()
        .map(|t| t.numel() as i64)
        .sum();
    let steps = measure_step(&net, cfg, device, args.points, args.warmup, args.iterations)?;
    let t = cfg.temporal.history_frames;
    let n = FUSED_AGENTS;
    let mut times: [Vec<f64>; 5] = [
        steps.iter().map(|s| s.encode_sweep).collect(),
        steps.iter().map(|s| s.fuse_history_compress).collect(),
        steps.iter().map(|s| s.agent_step()).collect(),
        steps.iter().map(|s| s.fusion).collect(),
        steps.iter().map(|s| s.total()).collect(),
    ];
    let stats = |v: &mut Vec<f64>| {
        v.sort_by(|a, b| a.total_cmp(b));
        json!({ "median": v[v.len() / 2], "max": v[v.len() - 1] })
    };
    let [enc, fuse, agent, ego, total] = &mut times;
    Ok(json!({
        "status": "measured",
        "parameters": params,
        "history_frames": t,
        "agents_fused": n,
        "grid": [cfg.grid.feature_rows(), cfg.grid.feature_cols()],
        "warmup": args.warmup,
        "iterations": args.iterations,
        "ms": {
            "agent_encode_sweep": stats(enc),
            "agent_fuse_history_compress": stats(fuse),
            "agent_step": stats(agent),
            "fusion_4_agents": stats(ego),
            "step_total": stats(total),
        },
    }))
}

/// `--part train`: stage 1 of `v2xpnp train --stream` for `--train-iters`.
fn train_part(args: &BenchArgs, cfg: &ModelConfig, device: Device) -> Result<Value> {
    if args.train_iters < 2 {
        bail!("--train-iters must be at least 2");
    }
    let dir = std::env::temp_dir().join(format!("v2xpnp-bench-train-{}", std::process::id()));
    std::fs::create_dir_all(&dir).with_context(|| format!("creating {}", dir.display()))?;
    let result = train_burst(args, cfg, device, &dir);
    let _ = std::fs::remove_dir_all(&dir);
    result
}

fn train_burst(
    args: &BenchArgs,
    cfg: &ModelConfig,
    device: Device,
    dir: &std::path::Path,
) -> Result<Value> {
    let density = Density::parse(&args.train_density)
        .with_context(|| format!("--train-density {}", args.train_density))?;
    let batch = args.train_batch.max(1);
    let opts = TrainOptions {
        stream_scenes: 0,
        stream_detect: true,
        detect_heads_only: false,
        stream: Some(StreamConfig {
            presets: vec![v2xpnp_sim::Preset::Vc],
            densities: vec![density],
            frames_per_scenario: 24,
            duration_secs: 20.0,
            future_steps: cfg.head.future_steps,
            future_period_secs: cfg.head.future_period_secs,
        }),
        model: cfg.clone(),
        bags: Vec::new(),
        out_dir: dir.to_path_buf(),
        device,
        seed: 0,
        detect_iters: args.train_iters,
        detect_batch: batch,
        detect_lr: 2e-3,
        fuse_iters: 0,
        fuse_lr: 1e-3,
        fcooper_iters: 0,
        peer_dropout: 0.25,
        multi_step_fraction: 0.25,
        recalibrate_bn: 0,
        detect_pred_scale: 0.2,
        fuse_pred_scale: 0.1,
        fuse_pred_ramp: 0.5,
        checkpoint_every: args.train_iters + 1,
        resume: false,
        init: None,
        quiet: true,
    };
    let started = Instant::now();
    train(&opts).context("training burst")?;
    let wall = started.elapsed().as_secs_f64();
    let metrics_path = dir.join("metrics.jsonl");
    let metrics = std::fs::read_to_string(&metrics_path)
        .with_context(|| format!("reading {}", metrics_path.display()))?;
    let lines: Vec<Value> = metrics
        .lines()
        .map(serde_json::from_str)
        .collect::<Result<_, _>>()
        .context("metrics.jsonl")?;
    let detect: Vec<(f64, f64)> = lines
        .iter()
        .filter(|l| l["stage"] == "detect")
        .filter_map(|l| Some((l["iteration"].as_f64()?, l["elapsed_secs"].as_f64()?)))
        .collect();
    let (Some(first), Some(last)) = (detect.first(), detect.last()) else {
        bail!("metrics.jsonl has no stage-1 lines");
    };
    let secs = last.1 - first.1;
    let iterations = last.0 - first.0;
    if iterations < 1.0 || secs <= 0.0 {
        bail!("metrics.jsonl: too few stage-1 iterations to time ({iterations})");
    }
    let final_loss = lines
        .iter()
        .rev()
        .find(|l| l["stage"] == "detect")
        .and_then(|l| l["loss"].as_f64());
    Ok(json!({
        "part": "train",
        "status": "measured",
        "stage": "detect (stage 1, streamed, whole single-agent network)",
        "config": cfg.name,
        "device": device_name(device),
        "precision": "fp32",
        "threads": tch::get_num_threads(),
        "density": args.train_density,
        "batch": batch,
        "iterations": args.train_iters,
        "timed_iterations": iterations,
        "timed_secs": secs,
        "samples_per_sec": iterations * batch as f64 / secs,
        "iterations_per_sec": iterations / secs,
        "wall_secs": wall,
        "final_loss": final_loss,
    }))
}
