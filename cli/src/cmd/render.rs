//! `v2xpnp render BAG --time T --out FILE.png`: a bird's-eye view of one instant of a
//! bag: every agent's LiDAR points in `map` (a colour per agent), the ground-truth
//! boxes with their ids, the lanes, the agents' poses and the ego's evaluation range.
//!
//! For each agent the cloud nearest the instant is drawn, placed by the agent's
//! odometry at the cloud's stamp (the one lookup policy) composed with the
//! `/tf_static` transform `<agent>/base_link` -> `<agent>/lidar`. The bag is read
//! through `v2xpnp_data::ScenarioBag` (opened tolerantly: an agent without odometry
//! is drawn without a pose), the reader of training and evaluation.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::time::Instant;

use anyhow::{bail, Context as _, Result};
use clap::Args;
use nalgebra::{Isometry3, Point3};
use v2xpnp_data::ScenarioBag;
use v2xpnp_render::{palette, render_snapshot, AgentView, Snapshot, View};

/// How far from the instant a cloud, odometry or ground truth may be, nanoseconds.
pub const WINDOW_NS: u64 = 1_000_000_000;

/// `v2xpnp render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// The bag (`.mcap` file or rosbag2 folder).
    pub bag: PathBuf,
    /// Instant to draw, seconds from the bag's first message (default: the middle of the LiDAR sweeps).
    #[arg(long, conflicts_with = "stamp_ns")]
    pub time: Option<f64>,
    /// Instant to draw as a log time, nanoseconds.
    #[arg(long)]
    pub stamp_ns: Option<u64>,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Half extent of the view, metres.
    #[arg(long, default_value_t = 80.0)]
    pub range_m: f64,
    /// Pixels per metre.
    #[arg(long, default_value_t = 6.0)]
    pub px_per_m: f64,
    /// Only these agents' clouds (comma-separated names; every agent's pose is still
    /// drawn).
    #[arg(long, value_delimiter = ',')]
    pub agents: Option<Vec<String>>,
    /// Draw no LiDAR points.
    #[arg(long)]
    pub no_points: bool,
    /// Centre of the view in `map`, `X,Y` metres (default: the middle of the agents).
    #[arg(long, allow_hyphen_values = true, value_parser = parse_xy)]
    pub center: Option<XyArg>,
    /// The ego whose evaluation range is drawn (default: the `ego` of the bag's
    /// `v2xpnp_sim` metadata).
    #[arg(long)]
    pub ego: Option<String>,
    /// Opacity of one LiDAR point above the ground (0..=1).
    #[arg(long, default_value_t = 0.5)]
    pub point_alpha: f32,
    /// Opacity of the pixels with ground returns (0..=1; drawn once per pixel and agent).
    #[arg(long, default_value_t = 0.22)]
    pub ground_alpha: f32,
    /// Radius of a LiDAR point above the ground, pixels (under 1.5: square splats of
    /// 2 x radius pixels).
    #[arg(long, default_value_t = 1.0)]
    pub point_radius_px: f32,
    /// Leave out the ground-truth ids.
    #[arg(long)]
    pub no_labels: bool,
    /// Leave out the legend.
    #[arg(long)]
    pub no_legend: bool,
}

/// An `X,Y` pair of metres.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct XyArg(pub [f64; 2]);

fn parse_xy(s: &str) -> Result<XyArg, String> {
    let parts: Vec<&str> = s.split(',').map(str::trim).collect();
    match parts.as_slice() {
        [x, y] => {
            let x: f64 = x.parse().map_err(|e| format!("{x}: {e}"))?;
            let y: f64 = y.parse().map_err(|e| format!("{y}: {e}"))?;
            Ok(XyArg([x, y]))
        }
        _ => Err(format!("expected X,Y in metres, got {s:?}")),
    }
}

/// What [`load_snapshot`] reads.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SnapshotOptions {
    /// Only these agents' clouds (`None`: all).
    pub agents: Option<Vec<String>>,
    /// Read the clouds at all.
    pub points: bool,
    /// Override the bag's ego.
    pub ego: Option<String>,
}

fn yaw_of(iso: &Isometry3<f64>) -> f64 {
    let (_, _, yaw) = iso.rotation.euler_angles();
    yaw
}

/// Resolves `--time` / `--stamp-ns` (default: the middle) to a log time within the
/// bag's bounds.
pub fn resolve_stamp(
    path: &Path,
    bounds: (u64, u64),
    time_secs: Option<f64>,
    stamp_ns: Option<u64>,
) -> Result<u64> {
    let (start, end) = bounds;
    let span = |ns: u64| ns.saturating_sub(start) as f64 * 1e-9;
    let stamp = match (time_secs, stamp_ns) {
        (Some(t), _) => {
            if !t.is_finite() || t < 0.0 || start as f64 + t * 1e9 > end as f64 + 0.5 {
                bail!(
                    "{}: --time {t} s is outside the bag (0 ..= {:.3} s from its start)",
                    path.display(),
                    span(end)
                );
            }
            (start + (t * 1e9).round() as u64).min(end)
        }
        (None, Some(ns)) => {
            if ns < start || ns > end {
                bail!(
                    "{}: --stamp-ns {ns} is outside the bag ({start} ..= {end})",
                    path.display()
                );
            }
            ns
        }
        (None, None) => start + (end - start) / 2,
    };
    Ok(stamp)
}

/// Reads one instant of a bag: for each agent the cloud nearest `stamp_ns` (within
/// [`WINDOW_NS`]) in `map`, its pose, the ground truth nearest the instant and the
/// vector map in force then; everything through [`ScenarioBag`].
pub fn load_snapshot(
    bag: &ScenarioBag,
    stamp_ns: u64,
    options: &SnapshotOptions,
) -> Result<Snapshot> {
    let path = bag.path();
    let meta = bag.metadata();
    let names: Vec<&str> = bag.agents.iter().map(|a| a.name.as_str()).collect();

    if let Some(wanted) = &options.agents {
        for w in wanted {
            if !names.contains(&w.as_str()) {
                bail!(
                    "{}: --agents {w}: no such agent (the bag's agents are {})",
                    path.display(),
                    names.join(", ")
                );
            }
        }
    }
    let wants_cloud = |n: &str| {
        options.points
            && options
                .agents
                .as_ref()
                .is_none_or(|w| w.iter().any(|x| x == n))
    };

    let map = bag.map_at(stamp_ns)?;
    let ground_truth = bag.ground_truth_near(stamp_ns, WINDOW_NS)?;
    if ground_truth.is_none() && bag.has_ground_truth() {
        tracing::warn!(
            "{}: no ground truth within 1 s of the instant",
            path.display()
        );
    }

    let mut agents = Vec::with_capacity(bag.agents.len());
    let mut clouds = 0usize;
    for (index, agent) in bag.agents.iter().enumerate() {
        let name = &agent.name;
        let pose = bag.map_from_base(index, stamp_ns);
        let mut view = AgentView {
            name: name.clone(),
            kind: agent.kind,
            color: palette::agent(index),
            pose_xy_yaw: pose.map(|p| [p.translation.x, p.translation.y, yaw_of(&p)]),
            cloud_stamp_ns: None,
            points_in_map: Vec::new(),
        };
        let cloud = if wants_cloud(name) {
            bag.cloud_near(index, stamp_ns, WINDOW_NS)?
        } else {
            None
        };
        if let Some(cloud) = cloud {
            if !cloud.frame_known {
                tracing::warn!(
                    "{}: no /tf_static {name}/base_link -> {}; drawing the cloud of {name} as if in {name}/base_link",
                    path.display(),
                    cloud.frame_id
                );
            }
            match cloud.map_from_cloud {
                Some(map_from_cloud) => {
                    let m = map_from_cloud.cast::<f32>();
                    view.points_in_map = cloud
                        .points
                        .xyz_m
                        .iter()
                        .map(|p| {
                            let q = m * Point3::new(p[0], p[1], p[2]);
                            [q.x, q.y, q.z]
                        })
                        .collect();
                    view.cloud_stamp_ns = Some(cloud.stamp_ns);
                    clouds += 1;
                }
                None => tracing::warn!(
                    "{}: no odometry of {name} within 1 s; its cloud is not drawn",
                    path.display()
                ),
            }
        } else if wants_cloud(name) {
            tracing::warn!(
                "{}: no cloud of {name} within 1 s of the instant",
                path.display()
            );
        }
        agents.push(view);
    }
    if options.points && clouds == 0 {
        bail!(
            "{}: no clouds within 1 s of the instant {stamp_ns} ns",
            path.display()
        );
    }

    let ego = options.ego.clone().or_else(|| meta.get("ego").cloned());
    if let Some(e) = &ego {
        if !names.contains(&e.as_str()) {
            bail!(
                "{}: ego {e} is not an agent of the bag ({})",
                path.display(),
                names.join(", ")
            );
        }
    }
    let bag_name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_else(|| path.display().to_string());
    let scene = meta.get("preset").map(|preset| match meta.get("seed") {
        Some(seed) => format!("preset {preset}, seed {seed}"),
        None => format!("preset {preset}"),
    });
    Ok(Snapshot {
        bag_name,
        scene,
        start_ns: bag.time_bounds().map(|b| b.0).unwrap_or(stamp_ns),
        stamp_ns,
        ego,
        agents,
        ground_truth,
        map,
    })
}

/// Renders the picture of the arguments.
pub fn render(args: &RenderArgs) -> Result<(Snapshot, v2xpnp_render::BevCanvas)> {
    let bag = ScenarioBag::open_tolerant(&args.bag)
        .with_context(|| format!("cannot open the bag {}", args.bag.display()))?;
    let bounds = bag
        .time_bounds()
        .with_context(|| format!("{}: the bag has no messages", args.bag.display()))?;
    let mut stamp_ns = resolve_stamp(&args.bag, bounds, args.time, args.stamp_ns)?;
    if args.time.is_none() && args.stamp_ns.is_none() {
        // Default: the middle of the sweeps (simulated ground truth runs on past them).
        let sweeps = bag
            .sweep_bounds()
            .with_context(|| format!("cannot read {}", args.bag.display()))?;
        if let Some((first, last)) = sweeps {
            stamp_ns = first + (last - first) / 2;
        }
    }
    if !(args.point_radius_px.is_finite() && args.point_radius_px > 0.0) {
        bail!(
            "--point-radius-px must be positive, got {}",
            args.point_radius_px
        );
    }
    for (name, alpha) in [
        ("--point-alpha", args.point_alpha),
        ("--ground-alpha", args.ground_alpha),
    ] {
        if !(alpha.is_finite() && (0.0..=1.0).contains(&alpha)) {
            bail!("{name} must be within 0..=1, got {alpha}");
        }
    }
    let snapshot = load_snapshot(
        &bag,
        stamp_ns,
        &SnapshotOptions {
            agents: args.agents.clone(),
            points: !args.no_points,
            ego: args.ego.clone(),
        },
    )?;
    let view = View {
        center_m: args.center.map(|c| c.0),
        range_m: args.range_m,
        px_per_m: args.px_per_m,
        point_alpha: args.point_alpha,
        ground_alpha: args.ground_alpha,
        point_radius_px: args.point_radius_px,
        labels: !args.no_labels,
        legend: !args.no_legend,
    };
    let canvas = render_snapshot(&snapshot, &view).context("cannot render the picture")?;
    Ok((snapshot, canvas))
}

/// Runs `v2xpnp render`.
pub fn run(args: RenderArgs, out: &mut dyn Write) -> Result<()> {
    let started = Instant::now();
    let (snapshot, canvas) = render(&args)?;
    canvas.save_png(&args.out)?;
    let points: usize = snapshot.agents.iter().map(|a| a.points_in_map.len()).sum();
    let objects = snapshot
        .ground_truth
        .as_ref()
        .map_or(&[][..], |g| g.objects.as_slice());
    let in_view: Vec<_> = objects
        .iter()
        .filter(|o| canvas.contains([o.pose.position.x, o.pose.position.y], 0.0))
        .collect();
    let unseen = in_view.iter().filter(|o| o.seen_by.is_empty()).count();
    writeln!(
        out,
        "wrote {} ({} x {} px centred on ({:.1}, {:.1}) m; t = {:.2} s; {} points of {} agents; \
         {} ground-truth objects, {} in view, {} of them seen by no agent; {:.1} s)",
        args.out.display(),
        canvas.width(),
        canvas.height(),
        canvas.center_m()[0],
        canvas.center_m()[1],
        snapshot.time_secs(),
        points,
        snapshot
            .agents
            .iter()
            .filter(|a| !a.points_in_map.is_empty())
            .count(),
        objects.len(),
        in_view.len(),
        unseen,
        started.elapsed().as_secs_f64(),
    )?;
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used, clippy::expect_used)]

    use super::*;

    #[test]
    fn stamp_resolution_checks_bounds() {
        let p = Path::new("x.mcap");
        let b = (1_000_000_000, 3_000_000_000);
        assert_eq!(resolve_stamp(p, b, None, None).unwrap(), 2_000_000_000);
        assert_eq!(resolve_stamp(p, b, Some(0.5), None).unwrap(), 1_500_000_000);
        assert_eq!(
            resolve_stamp(p, b, None, Some(1_200_000_000)).unwrap(),
            1_200_000_000
        );
        let e = resolve_stamp(p, b, Some(2.5), None)
            .unwrap_err()
            .to_string();
        assert!(e.contains("x.mcap") && e.contains("outside"), "{e}");
        assert!(resolve_stamp(p, b, Some(-1.0), None).is_err());
        assert!(resolve_stamp(p, b, None, Some(5)).is_err());
    }

    #[test]
    fn xy_argument_parses() {
        assert_eq!(parse_xy("-10.5, 3").unwrap(), XyArg([-10.5, 3.0]));
        assert!(parse_xy("1").is_err());
        assert!(parse_xy("a,b").is_err());
    }
}
