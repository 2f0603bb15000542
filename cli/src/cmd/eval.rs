//! `v2xpnp eval --data BAG... --mode vc --methods no_fusion,late,early,fcooper,v2xpnp
//! --json OUT.json`: the methods of [`v2xpnp_pipeline::evaluate`] with the shipped
//! weights and config as defaults; prints the paper's table and writes
//! `mode -> method -> {"ap30", "ap50", "ap70", "ade", "fde", "mr", "epa"}`; also
//! prints each method's identity switches under the fusion node's tracker
//! (`--track-gate-m`, `--track-max-missed`: [`v2xpnp_pipeline::tracking`]).
//! `--delay-ms`, `--pose-noise`, `--message-loss` and `--compression` put the peers'
//! messages through a faulty link ([`v2xpnp_pipeline::perturb`]; the robustness
//! curves of `scripts/robustness.sh`).

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context as _, Result};
use clap::Args;
use v2xpnp_models::device::parse_device;
use v2xpnp_models::ModelConfig;
use v2xpnp_pipeline::evaluate::{evaluate, EvalOptions, Method};
use v2xpnp_pipeline::perturb::{Compression, Perturbation, PoseNoise};
use v2xpnp_pipeline::scoring::Visibility;
use v2xpnp_vocab::CollaborationMode;

/// A file of the source tree or install (`$V2XPNP_SHARE_DIR`, an install's
/// `share/v2xpnp`, the source tree above the executable, the tree this was built
/// from): [`v2xpnp_ros::share::share_path`].
pub fn share_path(rel: &str) -> PathBuf {
    v2xpnp_ros::share::share_path(rel)
}

/// `v2xpnp eval`.
#[derive(Debug, Args)]
pub struct EvalArgs {
    /// Scenario bags (held-out seeds).
    #[arg(long, num_args = 1.., required = true)]
    pub data: Vec<PathBuf>,
    /// Collaboration modes: vc, ic, v2v, i2i (comma-separated).
    #[arg(long, default_value = "vc", value_delimiter = ',')]
    pub mode: Vec<String>,
    /// Methods: no_fusion, late, early, fcooper, v2xpnp, v2xpnp_multistep
    /// (comma-separated).
    #[arg(
        long,
        default_value = "no_fusion,late,early,fcooper,v2xpnp,v2xpnp_multistep",
        value_delimiter = ','
    )]
    pub methods: Vec<String>,
    /// Model configuration YAML (default: the shipped lite config).
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// V2XPnP weights (default: the shipped models/weights/lite.safetensors).
    #[arg(long)]
    pub weights: Option<PathBuf>,
    /// F-Cooper weights (default: models/weights/lite_fcooper.safetensors).
    #[arg(long)]
    pub fcooper_weights: Option<PathBuf>,
    /// Write the JSON report here.
    #[arg(long)]
    pub json: Option<PathBuf>,
    /// `cpu`, `cuda` or `cuda:N`.
    #[arg(long, default_value = "cpu")]
    pub device: String,
    /// EPA counts detections scoring above this (VAD's and ViP3D's code: 0.6).
    #[arg(long, default_value_t = 0.6)]
    pub epa_score_threshold: f64,
    /// Ground truth to score against: `mode` (seen by any agent of the mode, the
    /// paper's rule) or `ego` (seen by the ego itself: single-agent detection).
    #[arg(long, default_value = "mode")]
    pub gt: String,
    /// Write the scores' reliability here (JSON: mode -> method -> ten score bins
    /// with their true positives at IoU 0.5, ECE, duplicates); draw it with
    /// `scripts/plot_reliability.py`. Choose thresholds on validation seeds only.
    #[arg(long)]
    pub calibration: Option<PathBuf>,
    /// The tracker's gate for the identity switches, metres (the fusion node's
    /// `track_gate_m`).
    #[arg(long, default_value_t = 2.5)]
    pub track_gate_m: f64,
    /// Steps the tracker keeps an undetected object (the fusion node's
    /// `track_max_missed`).
    #[arg(long, default_value_t = 2)]
    pub track_max_missed: u32,
    /// No progress bar.
    #[arg(long)]
    pub quiet: bool,
    /// Link delay (ms): each peer's message at the ego's step is the newest one it
    /// sent at least this long before (its feature or boxes of that sweep, with the
    /// pose it had then). Peers only; not with `early`.
    #[arg(long, default_value_t = 0)]
    pub delay_ms: u64,
    /// How often peers send under `--delay-ms` (ms, on the ego's sweep stamps): 100
    /// is every sweep (V2X-ViT's delay test); 500 is the nodes' 2 Hz steps.
    #[arg(long, default_value_t = 100)]
    pub send_period_ms: u64,
    /// `M,DEG`: Gaussian noise, std M metres on x and on y and DEG degrees on yaw, on
    /// each peer message's pose as the ego believes it (seeded: `--perturbation-seed`).
    #[arg(long)]
    pub pose_noise: Option<String>,
    /// Probability that each peer message is lost (0 to 1, seeded).
    #[arg(long, default_value_t = 0.0)]
    pub message_loss: f64,
    /// Ratio of the feature a peer sends to the raw backbone map in f32: the link's
    /// channel ratio (`compression.ratio`, 8 in lite) times 32 / payload bits. Lite:
    /// 8 (F32), 16 (F16, the agent node's), 32 (the codec's I8), 64 and 128 (the I8
    /// scheme at 4 and 2 bits). Without it the features stay f32 and messages are
    /// counted as F16. Late fusion sends boxes: no effect on it.
    #[arg(long)]
    pub compression: Option<u32>,
    /// Seed of the pose noise and message loss draws (the same draws for every
    /// method: keyed by sender and message stamp).
    #[arg(long, default_value_t = 0)]
    pub perturbation_seed: u64,
}

/// The communication faults of `args` for `model`.
pub fn perturbation(args: &EvalArgs, model: &ModelConfig) -> Result<Perturbation> {
    if !(0.0..=1.0).contains(&args.message_loss) {
        bail!(
            "--message-loss {}: expected a probability from 0 to 1",
            args.message_loss
        );
    }
    if args.send_period_ms == 0 {
        bail!("--send-period-ms 0: expected a period of at least 1 ms");
    }
    Ok(Perturbation {
        delay_ns: args.delay_ms * 1_000_000,
        send_period_ns: args.send_period_ms * 1_000_000,
        pose_noise: args
            .pose_noise
            .as_deref()
            .map(PoseNoise::parse)
            .transpose()?,
        loss: args.message_loss,
        compression: args
            .compression
            .map(|r| Compression::from_ratio(r, model))
            .transpose()?,
        seed: args.perturbation_seed,
    })
}

/// Runs `v2xpnp eval`.
pub fn run(args: EvalArgs, out: &mut dyn Write) -> Result<()> {
    let config = args
        .config
        .clone()
        .unwrap_or_else(|| share_path("models/configs/lite.yaml"));
    let model = ModelConfig::load(&config)?;
    let perturbation = perturbation(&args, &model)?;
    let modes = args
        .mode
        .iter()
        .map(|m| {
            CollaborationMode::parse(m)
                .with_context(|| format!("--mode {m}: expected vc, ic, v2v or i2i"))
        })
        .collect::<Result<Vec<_>>>()?;
    let methods = args
        .methods
        .iter()
        .map(|m| {
            Method::parse(m).with_context(|| {
                format!(
                    "--methods {m}: expected no_fusion, late, early, fcooper, v2xpnp or v2xpnp_multistep"
                )
            })
        })
        .collect::<Result<Vec<_>>>()?;
    for b in &args.data {
        if !b.exists() {
            bail!("evaluation bag {}: no such file or folder", b.display());
        }
    }
    let weights = args
        .weights
        .clone()
        .unwrap_or_else(|| share_path(&format!("models/weights/{}.safetensors", model.name)));
    let fcooper_weights = Some(args.fcooper_weights.clone().unwrap_or_else(|| {
        share_path(&format!(
            "models/weights/{}_fcooper.safetensors",
            model.name
        ))
    }));
    let visibility = match args.gt.as_str() {
        "mode" => Visibility::Mode,
        "ego" => Visibility::Ego,
        other => bail!("--gt {other}: expected mode or ego"),
    };
    let tracker = v2xpnp_eval::TrackerConfig {
        gate_m: args.track_gate_m,
        max_missed: args.track_max_missed,
        period_secs: model.head.future_period_secs,
    };
    let opts = EvalOptions {
        tracker,
        visibility,
        model,
        weights,
        fcooper_weights,
        device: parse_device(&args.device)?,
        bags: args.data,
        modes,
        methods,
        eval_config: {
            let mut c = v2xpnp_eval::EvalConfig::default();
            c.epa.score_threshold = args.epa_score_threshold;
            c
        },
        quiet: args.quiet,
        perturbation,
    };
    let evaluation = evaluate(&opts)?;
    if !perturbation.is_none() {
        writeln!(
            out,
            "Peers' messages: delay {} ms (sent every {} ms), pose noise {}, message loss {}, compression {} (seed {})\n",
            args.delay_ms,
            args.send_period_ms,
            args.pose_noise.as_deref().unwrap_or("none"),
            args.message_loss,
            perturbation.compression.map_or("none".to_string(), |c| format!(
                "{}x ({} bits)",
                c.ratio(&opts.model),
                c.bits()
            )),
            args.perturbation_seed
        )?;
    }
    write!(out, "{}", evaluation.report.to_table())?;
    writeln!(
        out,
        "\nWhat one peer sends per step:\n\n{}",
        evaluation.bytes_table()
    )?;
    writeln!(
        out,
        "\nScore calibration (IoU 0.5) and duplicates:\n\n{}",
        evaluation.calibration_table()
    )?;
    writeln!(
        out,
        "\nIdentity switches (CLEAR-MOT, centre distance 2 m; gate {} m, {} missed steps):\n\n{}",
        args.track_gate_m,
        args.track_max_missed,
        evaluation.id_switches_table()
    )?;
    if let Some(path) = &args.calibration {
        std::fs::write(path, evaluation.calibration_json()?)
            .with_context(|| format!("writing {}", path.display()))?;
        writeln!(out, "wrote {}", path.display())?;
    }
    if let Some(path) = &args.json {
        std::fs::write(path, evaluation.report.to_json_pretty()?)
            .with_context(|| format!("writing {}", path.display()))?;
        writeln!(out, "wrote {}", path.display())?;
    }
    Ok(())
}
