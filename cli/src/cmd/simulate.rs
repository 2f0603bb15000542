//! `v2xpnp simulate`: a simulated multi-agent scenario written as an MCAP bag.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _};
use clap::{Args, ValueEnum};
use indicatif::{ProgressBar, ProgressStyle};
use v2xpnp_rosbag::{BagWriter, Compression, WriterOptions};
use v2xpnp_sim::{Preset, Scenario, ScenarioConfig};

use v2xpnp_data::opencood::write::{
    scenario_dir as opencood_scenario_dir, write_dataset, IdMode, WriteOptions,
};
use v2xpnp_data::opencood::CloudFormat;
use v2xpnp_data::simbag::{write_scenario, SimSummary};

/// Output layout.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum Format {
    /// One `.mcap` file (profile ros2).
    Mcap,
    /// A rosbag2 folder: `<name>_0.mcap` plus `metadata.yaml`.
    Rosbag2,
    /// The OpenCOOD / V2X-Real dataset layout under the `--out` folder:
    /// `<scenario>/<agent id>/<timestamp>.yaml` + `.pcd` (see `v2xpnp convert opencood`).
    Opencood,
}

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
pub enum CompressionArg {
    /// zstd: smaller files, slower (LiDAR floats shrink by about 30 %).
    Zstd,
    /// lz4: about 10 % smaller LiDAR bags for about 50 % more writing time.
    Lz4,
    /// No compression: the fastest (LiDAR floats barely compress).
    None,
}

/// `v2xpnp simulate`.
#[derive(Debug, Args)]
pub struct SimulateArgs {
    /// Scenario preset: vc, ic, v2v, i2i, tjunction, roundabout.
    #[arg(long, default_value = "vc")]
    pub preset: String,
    /// A scenario YAML (a full or partial `ScenarioConfig`) applied over the preset.
    #[arg(long)]
    pub config: Option<PathBuf>,
    /// Seed of every random choice; the same arguments give a byte-identical bag.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Length of the scenario (frames at 10 Hz).
    #[arg(long, default_value_t = 20.0)]
    pub duration_secs: f64,
    /// LiDAR beams of every agent (default: the preset's, 128 on CAVs).
    #[arg(long)]
    pub beams: Option<u16>,
    /// Horizontal resolution of every LiDAR (degrees).
    #[arg(long)]
    pub azimuth_resolution_deg: Option<f64>,
    /// Output file (`--format mcap`) or folder (`--format rosbag2`; `--format opencood`:
    /// the folder that gets the scenario folder).
    #[arg(long)]
    pub out: PathBuf,
    /// Output layout.
    #[arg(long, value_enum, default_value_t = Format::Mcap)]
    pub format: Format,
    /// Chunk compression.
    #[arg(long, value_enum, default_value_t = CompressionArg::None)]
    pub compression: CompressionArg,
    /// Replace an existing output (with `--format opencood`: the scenario folder).
    #[arg(long)]
    pub force: bool,
    /// `--format opencood`: cloud files, binary PCD or float32 N x 4 `.bin`.
    #[arg(long, value_enum, default_value_t = CloudFormat::Pcd)]
    pub cloud_format: CloudFormat,
    /// `--format opencood`: annotation ids, the simulator's track ids (`global`) or
    /// each agent's own numbering (`per-agent`).
    #[arg(long, value_enum, default_value_t = IdMode::Global)]
    pub opencood_ids: IdMode,
    /// `--format opencood`: name of the scenario folder (default `<preset>_seed<seed>`).
    #[arg(long)]
    pub scenario_name: Option<String>,
}

impl SimulateArgs {
    /// `--format opencood` options of the arguments.
    pub fn opencood_options(&self) -> WriteOptions {
        WriteOptions {
            scenario_name: self
                .scenario_name
                .clone()
                .unwrap_or_else(|| format!("{}_seed{}", self.preset, self.seed)),
            cloud: self.cloud_format,
            ids: self.opencood_ids,
        }
    }

    /// What is written: the bag, or the scenario folder of `--format opencood`.
    pub fn output_path(&self) -> PathBuf {
        match self.format {
            Format::Opencood => opencood_scenario_dir(&self.out, &self.opencood_options()),
            Format::Mcap | Format::Rosbag2 => self.out.clone(),
        }
    }
}

/// Builds the scenario config of the arguments.
pub fn scenario_config(args: &SimulateArgs) -> anyhow::Result<ScenarioConfig> {
    let preset: Preset = args
        .preset
        .parse()
        .map_err(|e| anyhow::anyhow!("--preset {}: {e}", args.preset))?;
    let mut cfg = match &args.config {
        None => ScenarioConfig::preset(preset),
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("cannot read {}", path.display()))?;
            serde_norway::from_str(&text)
                .with_context(|| format!("{}: not a valid scenario config", path.display()))?
        }
    };
    cfg.seed = args.seed;
    if !(args.duration_secs.is_finite() && args.duration_secs > 0.0) {
        bail!(
            "--duration-secs must be a positive number, got {}",
            args.duration_secs
        );
    }
    cfg.duration_secs = args.duration_secs;
    if let Some(beams) = args.beams {
        cfg.cav_lidar.beams = beams;
        cfg.rsu_lidar.beams = beams;
    }
    if let Some(res) = args.azimuth_resolution_deg {
        cfg.cav_lidar.azimuth_resolution_deg = res;
        cfg.rsu_lidar.azimuth_resolution_deg = res;
    }
    cfg.validate().context("invalid scenario")?;
    Ok(cfg)
}

fn remove_existing(path: &Path, force: bool) -> anyhow::Result<()> {
    if !path.exists() {
        return Ok(());
    }
    if !force {
        bail!("{} exists (pass --force to replace it)", path.display());
    }
    if path.is_dir() {
        std::fs::remove_dir_all(path)
    } else {
        std::fs::remove_file(path)
    }
    .with_context(|| format!("cannot remove {}", path.display()))
}

/// Simulates and writes the bag; returns the summary.
pub fn simulate_to_bag(
    args: &SimulateArgs,
    progress: &mut dyn FnMut(usize, usize),
) -> anyhow::Result<SimSummary> {
    let cfg = scenario_config(args)?;
    let scenario = Scenario::new(cfg).context("cannot build the scenario")?;
    let total = scenario.frame_count();
    if args.format == Format::Opencood {
        let opts = args.opencood_options();
        remove_existing(&opencood_scenario_dir(&args.out, &opts), args.force)?;
        return write_dataset(&scenario, &args.out, &opts, &mut |i| progress(i, total))
            .with_context(|| format!("writing {}", args.output_path().display()));
    }
    remove_existing(&args.out, args.force)?;
    let options = WriterOptions::default().compression(match args.compression {
        CompressionArg::Zstd => Compression::Zstd,
        CompressionArg::Lz4 => Compression::Lz4,
        CompressionArg::None => Compression::None,
    });
    let mut writer = match args.format {
        Format::Mcap | Format::Opencood => BagWriter::create_file(&args.out, options),
        Format::Rosbag2 => BagWriter::create_folder(&args.out, options),
    }
    .with_context(|| format!("cannot create {}", args.out.display()))?;
    let summary = write_scenario(&scenario, &args.preset, &mut writer, &mut |i| {
        progress(i, total)
    })
    .with_context(|| format!("writing {}", args.out.display()))?;
    writer
        .finish()
        .with_context(|| format!("cannot finish {}", args.out.display()))?;
    Ok(summary)
}

/// Runs `v2xpnp simulate`.
pub fn run(args: SimulateArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let started = Instant::now();
    let bar = ProgressBar::new(0);
    bar.set_style(
        ProgressStyle::with_template(
            "{spinner} simulating [{bar:30}] {pos}/{len} frames {elapsed_precise} (eta {eta})",
        )
        .unwrap_or_else(|_| ProgressStyle::default_bar())
        .progress_chars("=> "),
    );
    let summary = simulate_to_bag(&args, &mut |i, total| {
        bar.set_length(total as u64);
        bar.set_position(i as u64 + 1);
    });
    bar.finish_and_clear();
    let summary = summary?;
    let occ = &summary.occlusion;
    let points: Vec<String> = summary
        .mean_points
        .iter()
        .map(|p| format!("{p:.0}"))
        .collect();
    writeln!(
        out,
        "wrote {} ({} frames, {:.1} s wall)\n\
         objects: {:.1} in the scene, {:.1} in the ego's evaluation range per frame\n\
         points per cloud (agent order): {}\n\
         occlusion: {:.1} % of the ground-truth objects in the ego's evaluation range are \
         unseen by the ego but seen by another agent (mean over frames)",
        args.output_path().display(),
        summary.frames,
        started.elapsed().as_secs_f64(),
        summary.mean_objects,
        occ.mean_in_range(),
        points.join(", "),
        100.0 * occ.mean_occluded_fraction(),
    )?;
    Ok(())
}
