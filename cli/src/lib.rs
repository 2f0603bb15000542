//! The `v2xpnp` command's subcommands, as a library: the binary (`src/main.rs`) parses
//! [`Cli`] and calls [`run`]; tests call the same functions.
//!
//! Each subcommand group is a module of [`cmd`] with its clap arguments and a `run`
//! taking them and the output to write to. To add one (`simulate`, `train`, `eval`,
//! `play`, `record`, `launch`, `demo`), add a module there and a variant to
//! [`Command`].
//!
//! Owns argument parsing and orchestration only: bags are written and converted by
//! `v2xpnp-data`, scored by `v2xpnp-pipeline`, launched by `v2xpnp-ros`. Nothing below
//! depends on this crate.

pub mod cmd;

use std::io::Write;

use clap::{Parser, Subcommand};

/// Cooperative V2X perception on ROS 2: bags, simulation, training, evaluation.
#[derive(Debug, Parser)]
#[command(name = "v2xpnp", version, about, propagate_version = true)]
pub struct Cli {
    /// The subcommand.
    #[command(subcommand)]
    pub command: Command,
}

/// The subcommands.
#[derive(Debug, Subcommand)]
pub enum Command {
    /// Inspect bags (MCAP files and rosbag2 folders).
    Bag(cmd::bag::BagArgs),
    /// Simulate a multi-agent V2X scenario (ray-cast LiDAR, traffic, ground truth)
    /// and write it as an MCAP bag.
    Simulate(cmd::simulate::SimulateArgs),
    /// Convert a dataset into a bag with the simulator's topics (`convert opencood
    /// DIR`: the OpenCOOD / V2X-Real / V2XPnP layout).
    Convert(cmd::convert::ConvertArgs),
    /// Draw a bird's-eye view of one instant of a bag as a PNG (points, boxes, lanes,
    /// agents).
    Render(cmd::render::RenderArgs),
    /// Vector maps from other tools (`map import FILE.osm --out MAP.mcap`: a Lanelet2
    /// map as a map bag with one /map/vector message).
    Map(cmd::map::MapArgs),
    /// The demo: run the agent and fusion nodes on the sample bag (or BAG), record
    /// their outputs, print the metrics against the ground truth and draw them.
    Demo(cmd::demo::DemoArgs),
    /// Publish a bag's messages with its timing and /clock (over iceoryx2 or DDS).
    Play(cmd::play::PlayArgs),
    /// Record topics (over iceoryx2 or DDS) into an MCAP bag.
    Record(cmd::record::RecordArgs),
    /// Start the processes of a ROS 2 YAML launch file (`launch_yaml/vc.launch.yaml
    /// [name:=value ...]`), print their output prefixed per process, stop them all on
    /// Ctrl-C or when a required one exits.
    Launch(cmd::launch::LaunchArgs),
    /// Train a model on scenario bags: single-frame detection, cached backbone
    /// features, temporal + fusion + prediction, the F-Cooper baseline.
    Train(Box<cmd::train::TrainArgs>),
    /// Evaluate V2XPnP and the baselines (no fusion, late, early, F-Cooper) on
    /// scenario bags: AP@0.3/0.5/0.7, ADE, FDE, MR, EPA per collaboration mode.
    Eval(Box<cmd::eval::EvalArgs>),
    /// Measure one part of `scripts/gpu_check.sh` from the installed binary: the agent
    /// step and 4-agent fusion (fp32 or fp16), or a short training burst's samples per
    /// second; one JSON object.
    Bench(Box<cmd::bench::BenchArgs>),
    /// A new Ed25519 signing key for one agent (`--agent cav1 --out keys/`): the
    /// key file for its agent node's `signing_key`, and its entry for the fusion
    /// nodes' trust store (`--trust-store trust.yaml` appends it).
    Keygen(cmd::keygen::KeygenArgs),
}

/// Runs a parsed command line, writing its output to `out`.
pub fn run(cli: Cli, out: &mut dyn Write) -> anyhow::Result<()> {
    match cli.command {
        Command::Bag(args) => cmd::bag::run(args, out),
        Command::Simulate(args) => cmd::simulate::run(args, out),
        Command::Convert(args) => cmd::convert::run(args, out),
        Command::Render(args) => cmd::render::run(args, out),
        Command::Map(args) => cmd::map::run(args, out),
        Command::Demo(args) => cmd::demo::run(args, out),
        Command::Play(args) => cmd::play::run(args, out),
        Command::Record(args) => cmd::record::run(args, out),
        Command::Launch(args) => cmd::launch::run(args, out),
        Command::Train(args) => cmd::train::run(*args, out),
        Command::Eval(args) => cmd::eval::run(*args, out),
        Command::Bench(args) => cmd::bench::run(*args, out),
        Command::Keygen(args) => cmd::keygen::run(args, out),
    }
}

/// Parses `args` (with the program name first) and runs them: what the binary does,
/// for tests.
pub fn run_args<I, S>(args: I, out: &mut dyn Write) -> anyhow::Result<()>
where
    I: IntoIterator<Item = S>,
    S: Into<std::ffi::OsString> + Clone,
{
    run(Cli::try_parse_from(args)?, out)
}
