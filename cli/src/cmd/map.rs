//! `v2xpnp map import FILE.osm --out MAP.mcap [--map-id ID] [--force]`: a Lanelet2 map
//! (Autoware's OSM XML with `local_x`/`local_y` node tags) into the vector map the
//! model takes (`v2xpnp_data::lanelet2`), written as a map bag: one `/map/vector`
//! message, transient-local (`v2xpnp_data::mapfile`). `v2xpnp play MAP.mcap` publishes
//! it, `map_node` (`map_file:=MAP.mcap` or the `.osm` itself) serves it.

use std::io::Write;
use std::path::PathBuf;

use anyhow::{bail, Context as _};
use clap::{Args, Subcommand};
use v2xpnp_data::mapfile;
use v2xpnp_msgs::v2xpnp_msgs::{Polyline, VectorMap};

/// `v2xpnp map`.
#[derive(Debug, Args)]
pub struct MapArgs {
    /// What to do.
    #[command(subcommand)]
    pub command: MapCommand,
}

/// The `map` subcommands.
#[derive(Debug, Subcommand)]
pub enum MapCommand {
    /// Import a Lanelet2 map (`.osm`, local coordinates) as a map bag with one
    /// /map/vector message (transient-local).
    Import(ImportArgs),
}

/// `v2xpnp map import`.
#[derive(Debug, Args)]
pub struct ImportArgs {
    /// The Lanelet2 `.osm` file.
    pub file: PathBuf,
    /// The map bag to write (`.mcap`).
    #[arg(long)]
    pub out: PathBuf,
    /// The map id in the message (default: the file's stem).
    #[arg(long)]
    pub map_id: Option<String>,
    /// Replace `--out` if it exists.
    #[arg(long)]
    pub force: bool,
}

/// Runs a `map` subcommand.
pub fn run(args: MapArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    match args.command {
        MapCommand::Import(args) => import(&args, out),
    }
}

/// `map import`.
pub fn import(args: &ImportArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let map_id = args
        .map_id
        .clone()
        .unwrap_or_else(|| mapfile::default_map_id(&args.file));
    let map = v2xpnp_data::lanelet2::import(&args.file, &map_id)?;
    if map.polylines.is_empty() {
        bail!("{}: no lanelet in the file", args.file.display());
    }
    if args.out.exists() {
        if !args.force {
            bail!("{} exists (use --force to replace it)", args.out.display());
        }
        std::fs::remove_file(&args.out)
            .with_context(|| format!("cannot replace {}", args.out.display()))?;
    }
    mapfile::write_bag(&args.out, &map)?;
    writeln!(
        out,
        "{}: map {map_id}: {} -> {}",
        args.file.display(),
        summary(&map),
        args.out.display()
    )
    .context("cannot write to stdout")?;
    Ok(())
}

/// `N polylines (a driving, b boundary, ...)`.
pub fn summary(map: &VectorMap) -> String {
    let names = [
        (Polyline::LANE_DRIVING, "driving"),
        (Polyline::LANE_SHOULDER, "shoulder"),
        (Polyline::LANE_PARKING, "parking"),
        (Polyline::LANE_BOUNDARY, "boundary"),
        (Polyline::LANE_SIDEWALK, "sidewalk"),
        (Polyline::LANE_UNKNOWN, "unknown"),
        (Polyline::LANE_CROSSWALK, "crosswalk"),
    ];
    let parts: Vec<String> = names
        .iter()
        .filter_map(|&(t, name)| {
            let n = map.polylines.iter().filter(|p| p.lane_type == t).count();
            (n > 0).then(|| format!("{n} {name}"))
        })
        .collect();
    let points: usize = map.polylines.iter().map(|p| p.points.len()).sum();
    format!(
        "{} polylines ({}), {points} points",
        map.polylines.len(),
        parts.join(", ")
    )
}
