//! `v2xpnp convert`: datasets into bags. `v2xpnp convert opencood DIR --out FILE.mcap`
//! reads the OpenCOOD / V2X-Real layout (see [`v2xpnp_data::opencood`]).

use std::io::Write;
use std::path::PathBuf;
use std::time::Instant;

use anyhow::{bail, Context as _};
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};
use v2xpnp_rosbag::{BagWriter, Compression, WriterOptions};

use crate::cmd::simulate::CompressionArg;
use v2xpnp_data::opencood::convert::{
    load, write_bag, CloudChoice, ConvertOptions, ConvertSummary,
};
use v2xpnp_data::opencood::merge::MergeOptions;

/// `v2xpnp convert`.
#[derive(Debug, Args)]
pub struct ConvertArgs {
    /// The source format.
    #[command(subcommand)]
    pub source: ConvertSource,
}

/// Source formats.
#[derive(Debug, Subcommand)]
pub enum ConvertSource {
    /// The OpenCOOD / V2X-Real / V2XPnP layout: `<scenario>/<agent id>/<timestamp>.yaml`
    /// with `.pcd` or `.bin` clouds.
    Opencood(OpencoodArgs),
}

/// `v2xpnp convert opencood`.
#[derive(Debug, Args)]
pub struct OpencoodArgs {
    /// A scenario directory (agent directories named by integer id), or a directory
    /// of scenarios (then `--scenario` picks one unless there is only one).
    pub dir: PathBuf,
    /// Output `.mcap` file (or rosbag2 folder with `--rosbag2`).
    #[arg(long)]
    pub out: PathBuf,
    /// The scenario directory under DIR to convert.
    #[arg(long)]
    pub scenario: Option<String>,
    /// Time between frames, seconds (the dataset is 10 Hz).
    #[arg(long, default_value_t = 0.1)]
    pub frame_period_secs: f64,
    /// Stamp of the first frame, ns since the Unix epoch (default: the simulator's).
    #[arg(long, default_value_t = v2xpnp_sim::DEFAULT_START_STAMP_NS)]
    pub start_stamp_ns: u64,
    /// Boxes of different agents in one frame are one object above this BEV IoU.
    #[arg(long, default_value_t = 0.3)]
    pub iou_threshold: f64,
    /// Largest frame gap over which an agent's annotation id links its boxes
    /// (0: any gap; 1: consecutive frames only).
    #[arg(long, default_value_t = 0)]
    pub max_gap_frames: usize,
    /// Which cloud file to read when a frame has both.
    #[arg(long, value_enum, default_value_t = CloudChoice::Auto)]
    pub cloud: CloudChoice,
    /// Write a rosbag2 folder instead of one `.mcap` file.
    #[arg(long)]
    pub rosbag2: bool,
    /// Chunk compression (default none, as `v2xpnp simulate`).
    #[arg(long, value_enum, default_value_t = CompressionArg::None)]
    pub compression: CompressionArg,
    /// Replace an existing output.
    #[arg(long)]
    pub force: bool,
}

impl OpencoodArgs {
    /// The conversion options of the arguments.
    pub fn options(&self) -> anyhow::Result<ConvertOptions> {
        if !(self.frame_period_secs.is_finite() && self.frame_period_secs > 0.0) {
            bail!(
                "--frame-period-secs must be a positive number, got {}",
                self.frame_period_secs
            );
        }
        if !(0.0..1.0).contains(&self.iou_threshold) {
            bail!(
                "--iou-threshold must be in [0, 1), got {}",
                self.iou_threshold
            );
        }
        Ok(ConvertOptions {
            start_stamp_ns: self.start_stamp_ns,
            frame_period_ns: (self.frame_period_secs * 1e9).round() as u64,
            cloud: self.cloud,
            merge: MergeOptions {
                iou_threshold: self.iou_threshold,
                max_gap_frames: (self.max_gap_frames > 0).then_some(self.max_gap_frames),
                ..MergeOptions::default()
            },
        })
    }
}

/// Converts; returns the summary. On an error after the bag was started, the
/// partial bag is removed.
pub fn convert_opencood(
    args: &OpencoodArgs,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<ConvertSummary> {
    let opts = args.options()?;
    let loaded = load(&args.dir, args.scenario.as_deref(), &opts)?;
    if args.out.exists() {
        if !args.force {
            bail!("{} exists (pass --force to replace it)", args.out.display());
        }
        if args.out.is_dir() {
            std::fs::remove_dir_all(&args.out)
        } else {
            std::fs::remove_file(&args.out)
        }
        .with_context(|| format!("cannot remove {}", args.out.display()))?;
    }
    let options = WriterOptions::default().compression(match args.compression {
        CompressionArg::Zstd => Compression::Zstd,
        CompressionArg::Lz4 => Compression::Lz4,
        CompressionArg::None => Compression::None,
    });
    let mut writer = if args.rosbag2 {
        BagWriter::create_folder(&args.out, options)
    } else {
        BagWriter::create_file(&args.out, options)
    }
    .with_context(|| format!("cannot create {}", args.out.display()))?;
    let result = write_bag(&loaded, &opts, &mut writer, progress)
        .map_err(anyhow::Error::from)
        .and_then(|s| {
            writer
                .finish()
                .with_context(|| format!("cannot finish {}", args.out.display()))?;
            Ok(s)
        });
    if result.is_err() {
        let _ = if args.out.is_dir() {
            std::fs::remove_dir_all(&args.out)
        } else {
            std::fs::remove_file(&args.out)
        };
    }
    result
}

/// Runs `v2xpnp convert`.
pub fn run(args: ConvertArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    match args.source {
        ConvertSource::Opencood(args) => {
            let started = Instant::now();
            let bar = ProgressBar::new(0);
            bar.set_style(
                ProgressStyle::with_template(
                    "{spinner} converting [{bar:30}] {pos}/{len} frames {elapsed_precise} (eta {eta})",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar())
                .progress_chars("=> "),
            );
            let summary = convert_opencood(&args, &mut |k, total| {
                bar.set_length(total as u64);
                bar.set_position(k as u64 + 1);
            });
            bar.finish_and_clear();
            let s = summary?;
            let agents: Vec<String> = s
                .agents
                .iter()
                .map(|(name, id)| format!("{name} (id {id})"))
                .collect();
            writeln!(
                out,
                "wrote {} from scenario {} ({} frames, {:.1} s wall)\n\
                 agents: {}\n\
                 clouds: {} with {} points\n\
                 ground truth: {} boxes read, {} objects with ids, {} boxes over all frames \
                 ({} seen by two agents or more){}",
                args.out.display(),
                s.scenario,
                s.frames,
                started.elapsed().as_secs_f64(),
                agents.join(", "),
                s.clouds,
                s.points,
                s.annotations,
                s.objects,
                s.ground_truth_boxes,
                s.shared_boxes,
                if s.skipped_boxes > 0 {
                    format!("; {} boxes of other classes skipped", s.skipped_boxes)
                } else {
                    String::new()
                },
            )?;
            Ok(())
        }
    }
}
