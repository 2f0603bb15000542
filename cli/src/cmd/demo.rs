//! `v2xpnp demo [--bag BAG] [--out-dir DIR]`: the main job of the README.
//!
//! 1. Launches the real node processes on the bag (default `bags/sample_vc.mcap`):
//!    `v2xpnp launch launch_yaml/vc.launch.yaml bag:=BAG record:=DIR/output.mcap
//!    transport:=iceoryx2 weights:=W rate:=R`, four agent nodes, the fusion node of
//!    `cav1`, the player and the recorder, and waits until the bag has played. `W` is
//!    the shipped `models/weights/lite.safetensors` when it exists, else empty: the
//!    untrained network, with a warning (its metrics mean nothing).
//! 2. Reads the recorded `/cav1/perception/objects` back into detections and scores
//!    them against the bag's ground truth ([`v2xpnp_pipeline::scoring`]), the ego's
//!    model frame at each step from the bag's odometry, and prints the metrics table.
//! 3. Draws the last step (ground truth, detections, predicted trajectories, the map)
//!    into `DIR/bev.png`.
//!
//! `DIR/output.mcap` keeps everything the recorder saw (the bag's topics, the
//! features, the objects and the markers): open it in Foxglove.
//!
//! The nodes run with `V2XPNP_TORCH_THREADS=1` (five processes on a small machine)
//! and their own iceoryx2 prefix, unless those variables are set.

use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use anyhow::{bail, Context as _};
use clap::Args;
use v2xpnp_data::{SampleConfig, ScenarioBag};
use v2xpnp_eval::{MethodInfo, Report};
use v2xpnp_models::runtime::Detection;
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_nodes::convert::detections_of;
use v2xpnp_pipeline::scoring::{score_steps, ScoredStep};
use v2xpnp_rosbag::BagReader;
use v2xpnp_vocab::CollaborationMode;
use v2xpnp_vocab::Pose2;

use crate::cmd::eval::share_path;
use v2xpnp_render::{BevCanvas, LegendEntry, LegendSymbol, Rgba};

/// `v2xpnp demo`.
#[derive(Debug, Args)]
pub struct DemoArgs {
    /// The bag to play (default: the committed sample, `bags/sample_vc.mcap`).
    #[arg(long)]
    pub bag: Option<PathBuf>,
    /// Where the outputs go (`output.mcap`, `bev.png`).
    #[arg(long, default_value = "out/demo")]
    pub out_dir: PathBuf,
    /// Playback rate (0.5: half speed, which a 2-core machine keeps up with).
    #[arg(long, default_value_t = 0.5)]
    pub rate: f64,
    /// `iceoryx2` (one host) or `dds` (only inside a private network namespace, or
    /// with V2XPNP_ALLOW_DDS_ON_HOST_NETWORK=1).
    #[arg(long, default_value = "iceoryx2")]
    pub transport: String,
    /// Weights (default: the shipped `models/weights/lite.safetensors` if present).
    #[arg(long)]
    pub weights: Option<PathBuf>,
}

fn step(out: &mut dyn Write, what: &str) -> anyhow::Result<()> {
    writeln!(out, "\n==> {what}")?;
    Ok(())
}

/// The ego's outputs recorded in `recorded` (`/<ego>/perception/objects`) as scored
/// steps, each with the ego's model frame at its stamp from the bag's odometry.
///
/// # Errors
///
/// A bag that cannot be read, a step whose stamp has no ego odometry.
pub fn recorded_steps(bag: &ScenarioBag, recorded: &Path) -> anyhow::Result<Vec<ScoredStep>> {
    let ego = &bag.agents[bag.ego].name;
    let topic = format!("/{ego}/perception/objects");
    let reader = BagReader::open(recorded)
        .with_context(|| format!("cannot read the recording {}", recorded.display()))?;
    if reader.topic(&topic).is_none() {
        bail!(
            "{}: no {topic}: the fusion node published nothing (see its log above)",
            recorded.display()
        );
    }
    let mut steps = Vec::new();
    for m in reader.messages::<PredictedObjects>(&topic)? {
        let m = m.with_context(|| format!("{}: {topic}", recorded.display()))?;
        let stamp = u64::try_from(m.msg.header.stamp.as_nanos()).unwrap_or(0);
        let map_from_base = bag.map_from_base(bag.ego, stamp).with_context(|| {
            format!(
                "{}: no odometry of {ego} at {stamp} ns, the stamp of a recorded step",
                bag.path().display()
            )
        })?;
        steps.push(ScoredStep {
            stamp_ns: stamp,
            ego: Pose2::model_frame(&map_from_base),
            detections: detections_of(&m.msg),
        });
    }
    steps.sort_by_key(|s| s.stamp_ns);
    Ok(steps)
}

/// Points without consecutive repeats (a zero-length segment cannot be stroked).
fn distinct(points: impl Iterator<Item = [f64; 2]>) -> Vec<[f64; 2]> {
    let mut out: Vec<[f64; 2]> = Vec::new();
    for p in points {
        if p.iter().all(|v| v.is_finite())
            && out
                .last()
                .is_none_or(|q| (q[0] - p[0]).hypot(q[1] - p[1]) > 0.05)
        {
            out.push(p);
        }
    }
    out
}

/// Draws one step: the map, the ground truth with its futures, the detections with
/// their predicted trajectories, around the ego.
pub fn render_step(bag: &ScenarioBag, s: &ScoredStep, png: &Path) -> anyhow::Result<()> {
    let mut canvas = BevCanvas::new([s.ego.x, s.ego.y], [75.0, 48.0], 8.0, Rgba::rgb(18, 20, 26))?;
    if let Some(map) = &bag.map {
        for p in &map.polylines {
            let pts: Vec<[f64; 2]> = p.points.iter().map(|q| [q.x, q.y]).collect();
            canvas.draw_polyline(&pts, Rgba::rgb(70, 74, 84), 1.5, false);
        }
    }
    let gt_color = Rgba::rgb(90, 160, 255);
    for o in bag.objects_at(s.stamp_ns, &SampleConfig::default()) {
        let c = [o.center_m[0], o.center_m[1]];
        if !canvas.contains(c, 5.0) {
            continue;
        }
        let fut: Vec<[f64; 2]> = std::iter::once(c)
            .chain(
                o.future_xy_m
                    .iter()
                    .zip(&o.future_valid)
                    .filter(|(_, v)| **v)
                    .map(|(p, _)| *p),
            )
            .collect();
        canvas.draw_trajectory(
            &distinct(fut.into_iter()),
            gt_color.with_alpha(0.6),
            1.5,
            0.2,
        );
        canvas.draw_box(c, o.yaw_rad, o.size_m[0], o.size_m[1], gt_color, None);
    }
    let det_color = Rgba::rgb(80, 230, 110);
    let traj_color = Rgba::rgb(255, 160, 40);
    for d in &s.detections {
        let c = [d.center_m[0], d.center_m[1]];
        let traj = distinct(std::iter::once(c).chain(d.trajectory_m.iter().copied()));
        canvas.draw_trajectory(&traj, traj_color, 2.0, 0.3);
        let label = format!("{:.2}", d.score);
        canvas.draw_box(
            c,
            d.yaw_rad,
            d.size_m[0],
            d.size_m[1],
            det_color,
            Some(&label),
        );
    }
    canvas.draw_title(
        &format!(
            "v2xpnp demo: {} at {:.1} s",
            bag.agents[bag.ego].name,
            s.stamp_ns as f64 * 1e-9
        ),
        Some(&format!(
            "{} detections, {}",
            s.detections.len(),
            bag.path().display()
        )),
    );
    canvas.draw_legend(&[
        LegendEntry::new(LegendSymbol::Box, gt_color, "ground truth (+ future)"),
        LegendEntry::new(LegendSymbol::Box, det_color, "detections (score)"),
        LegendEntry::new(LegendSymbol::Line, traj_color, "predicted trajectories"),
    ]);
    canvas.draw_scale_bar();
    canvas.save_png(png)
}

/// Runs the demo.
pub fn run(args: DemoArgs, out: &mut dyn Write) -> anyhow::Result<()> {
    let bag_path = args
        .bag
        .clone()
        .unwrap_or_else(|| share_path("bags/sample_vc.mcap"));
    if !bag_path.exists() {
        bail!("bag {}: no such file or folder", bag_path.display());
    }
    if !(args.rate.is_finite() && args.rate > 0.0) {
        bail!("--rate must be positive, not {}", args.rate);
    }
    let bag = ScenarioBag::open(&bag_path)
        .with_context(|| format!("{} is not a scenario bag", bag_path.display()))?;
    std::fs::create_dir_all(&args.out_dir)
        .with_context(|| format!("cannot create {}", args.out_dir.display()))?;
    let recorded = args.out_dir.join("output.mcap");
    if recorded.exists() {
        std::fs::remove_file(&recorded)
            .with_context(|| format!("cannot replace {}", recorded.display()))?;
    }
    let weights = match &args.weights {
        Some(w) if !w.exists() => bail!("weights {}: no such file", w.display()),
        Some(w) => Some(w.clone()),
        None => Some(share_path("models/weights/lite.safetensors")).filter(|w| w.exists()),
    };
    if weights.is_none() {
        writeln!(
            out,
            "warning: no models/weights/lite.safetensors: the nodes run the untrained \
             network, so the metrics below mean nothing (train with `v2xpnp train`)"
        )?;
    }
    let launch_file = share_path("launch_yaml/vc.launch.yaml");
    let exe = std::env::current_exe().context("cannot find the v2xpnp executable")?;
    let weights_arg = weights
        .as_ref()
        .map(|w| w.display().to_string())
        .unwrap_or_default();
    step(
        out,
        &format!(
            "v2xpnp launch {} bag:={} record:={} transport:={} rate:={} weights:={weights_arg}",
            launch_file.display(),
            bag_path.display(),
            recorded.display(),
            args.transport,
            args.rate
        ),
    )?;
    let mut cmd = Command::new(&exe);
    cmd.arg("launch")
        .arg(&launch_file)
        .arg(format!("bag:={}", bag_path.display()))
        .arg(format!("record:={}", recorded.display()))
        .arg(format!("transport:={}", args.transport))
        .arg(format!("rate:={}", args.rate))
        .arg(format!("weights:={weights_arg}"))
        .args(["--color", "never"])
        .stdin(Stdio::null())
        .stdout(Stdio::piped());
    if std::env::var_os("V2XPNP_TORCH_THREADS").is_none() {
        cmd.env("V2XPNP_TORCH_THREADS", "1");
    }
    if std::env::var_os("V2XPNP_ICEORYX2_PREFIX").is_none() {
        cmd.env(
            "V2XPNP_ICEORYX2_PREFIX",
            format!("v2xpnp_demo_{}_", std::process::id()),
        );
    }
    if std::env::var_os("RUST_LOG").is_none() {
        cmd.env("RUST_LOG", "warn,agent_node=info,fusion_node=info");
    }
    let mut child = cmd
        .spawn()
        .with_context(|| format!("cannot start {} launch", exe.display()))?;
    if let Some(stdout) = child.stdout.take() {
        for line in BufReader::new(stdout).lines() {
            writeln!(out, "{}", line.context("reading the launch output")?)?;
        }
    }
    let status = child.wait().context("waiting for the launch")?;
    if !status.success() {
        bail!("the launch failed ({status}); its output is above");
    }

    step(
        out,
        "scoring the recorded objects against the bag's ground truth",
    )?;
    let steps = recorded_steps(&bag, &recorded)?;
    if steps.is_empty() {
        bail!("{}: the fusion node published no step", recorded.display());
    }
    let eval = score_steps(&bag, &steps, CollaborationMode::Vc)?;
    let counts = eval.counts();
    let mut report = Report::new();
    report.insert(
        CollaborationMode::Vc,
        MethodInfo::new("v2xpnp_nodes", "V2XPnP (nodes)", true, true),
        eval.metrics(),
    );
    write!(out, "{}", report.to_table())?;
    writeln!(
        out,
        "{} steps, {} detections, {} ground-truth boxes{}",
        counts.frames,
        counts.detections,
        counts.ground_truth,
        if weights.is_none() {
            " (untrained weights)"
        } else {
            ""
        }
    )?;
    let png = args.out_dir.join("bev.png");
    if let Some(last) = steps.last() {
        render_step(&bag, last, &png)?;
    }
    writeln!(
        out,
        "\ndemo outputs in {}: output.mcap (the bag's topics, features, objects and markers: \
         open it in Foxglove) and {}",
        args.out_dir.display(),
        png.display()
    )?;
    Ok(())
}

/// Every detection of a set of steps (for tests and tools).
pub fn all_detections(steps: &[ScoredStep]) -> impl Iterator<Item = &Detection> {
    steps.iter().flat_map(|s| s.detections.iter())
}
