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
use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::{Detection, Runtime};
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::feature::Communication;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
use v2xpnp_nodes::convert::detections_of;
use v2xpnp_nodes::fusion::{decode_link, LinkInput};
use v2xpnp_pipeline::scene::map_polylines;
use v2xpnp_pipeline::scoring::{score_steps, ScoredStep};
use v2xpnp_ros::topics;
use v2xpnp_rosbag::BagReader;
use v2xpnp_vocab::CollaborationMode;
use v2xpnp_vocab::Pose2;

use crate::cmd::eval::share_path;
use crate::cmd::render::{load_snapshot, SnapshotOptions};
use v2xpnp_render::{palette, render_snapshot, LegendEntry, LegendSymbol, Rgba, View};
use v2xpnp_vocab::AgentType;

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

/// The no-fusion baseline from the same run: each step's ego feature as the ego's
/// agent node published it (recorded on `/v2x/bev_features`), fused alone through the
/// same network, exactly as `v2xpnp eval`'s no-fusion method does on its own features.
/// One scored step per step the fusion node published (`steps`).
///
/// # Errors
///
/// The recording or the model cannot be read, an ego feature cannot be decoded.
pub fn recorded_no_fusion_steps(
    bag: &ScenarioBag,
    recorded: &Path,
    runtime: &Runtime,
    steps: &[ScoredStep],
) -> anyhow::Result<Vec<ScoredStep>> {
    let ego = &bag.agents[bag.ego].name;
    let reader = BagReader::open(recorded)
        .with_context(|| format!("cannot read the recording {}", recorded.display()))?;
    let topic = topics::BEV_FEATURES;
    let mut by_stamp = std::collections::BTreeMap::new();
    if reader.topic(topic).is_some() {
        for m in reader.messages::<BevFeature>(topic)? {
            let m = m.with_context(|| format!("{}: {topic}", recorded.display()))?;
            if &m.msg.agent_id == ego {
                let stamp = u64::try_from(m.msg.header.stamp.as_nanos()).unwrap_or(0);
                by_stamp.insert(stamp, m.msg);
            }
        }
    }
    let map = bag.map.as_ref().map(map_polylines);
    let mut out = Vec::with_capacity(steps.len());
    for s in steps {
        let Some(msg) = by_stamp.get(&s.stamp_ns) else {
            bail!(
                "{}: no {ego} feature at {} ns on {topic}, the stamp of a fused step",
                recorded.display(),
                s.stamp_ns
            );
        };
        let own = match decode_link(runtime, Communication::OneStep, msg) {
            Ok(LinkInput::OneStep(f)) => f,
            Ok(LinkInput::MultiStep(_)) => bail!("{}: decoded as multi-step", recorded.display()),
            Err(e) => bail!(
                "{}: {ego}'s feature at {} ns: {e}",
                recorded.display(),
                s.stamp_ns
            ),
        };
        out.push(ScoredStep {
            stamp_ns: s.stamp_ns,
            ego: s.ego,
            detections: runtime.fuse(&[own], map.as_deref())?,
        });
    }
    Ok(out)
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

/// Draws one step with the scene around it: the map, every agent's marker and its
/// cloud of the step (faint, one colour per agent; ground returns fainter), the ground
/// truth with its futures, the fusion node's detections with their predicted
/// trajectories; the title says which peers the ego fused and the time from the
/// bag's start.
pub fn render_step(
    bag: &ScenarioBag,
    s: &ScoredStep,
    fused: &[String],
    png: &Path,
) -> anyhow::Result<()> {
    let mut snapshot = load_snapshot(
        bag,
        s.stamp_ns,
        &SnapshotOptions {
            agents: None,
            points: true,
            ego: None,
        },
    )?;
    let ego = bag.agents[bag.ego].name.clone();
    snapshot.bag_name = match fused.len() {
        0 => "v2xpnp demo, no peer fused".to_string(),
        1 => "v2xpnp demo, 1 peer fused".to_string(),
        n => format!("v2xpnp demo, {n} peers fused"),
    };
    let view = View {
        center_m: Some([s.ego.x, s.ego.y]),
        range_m: 60.0,
        px_per_m: 8.0,
        point_alpha: 0.22,
        ground_alpha: 0.08,
        point_radius_px: 1.0,
        labels: false,
        legend: false,
    };
    let mut canvas = render_snapshot(&snapshot, &view)?;
    let gt_future = Rgba::rgb(90, 160, 255);
    for o in bag.objects_at(s.stamp_ns, &SampleConfig::default()) {
        let c = [o.center_m[0], o.center_m[1]];
        if !canvas.contains(c, 5.0) {
            continue;
        }
        let fut = std::iter::once(c).chain(
            o.future_xy_m
                .iter()
                .zip(&o.future_valid)
                .filter(|(_, v)| **v)
                .map(|(p, _)| *p),
        );
        canvas.draw_trajectory(&distinct(fut), gt_future.with_alpha(0.6), 1.5, 0.2);
    }
    let det_color = Rgba::rgb(80, 230, 110);
    let traj_color = Rgba::rgb(255, 160, 40);
    let drawn: Vec<&Detection> = s
        .detections
        .iter()
        .filter(|d| d.score >= DRAWN_SCORE)
        .collect();
    for d in &drawn {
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
    let mut legend = Vec::new();
    for a in &snapshot.agents {
        let symbol = match a.kind {
            AgentType::Cav => LegendSymbol::Triangle,
            AgentType::Rsu => LegendSymbol::Square,
        };
        let role = if a.name == ego {
            " (ego)"
        } else if fused.contains(&a.name) {
            " (fused)"
        } else {
            " (not fused)"
        };
        legend.push(LegendEntry::new(
            symbol,
            a.color,
            format!(
                "{}{role}: {}k points",
                a.name,
                (a.points_in_map.len() + 500) / 1000
            ),
        ));
    }
    legend.push(LegendEntry::new(
        LegendSymbol::Box,
        palette::VEHICLE,
        "ground truth (white: vehicle)",
    ));
    legend.push(LegendEntry::new(
        LegendSymbol::Line,
        gt_future,
        "ground-truth futures",
    ));
    legend.push(LegendEntry::new(
        LegendSymbol::Box,
        det_color,
        format!(
            "{} of {} detections: score >= {DRAWN_SCORE}",
            drawn.len(),
            s.detections.len()
        ),
    ));
    legend.push(LegendEntry::new(
        LegendSymbol::Line,
        traj_color,
        "predicted trajectories",
    ));
    canvas.draw_legend(&legend);
    canvas.save_png(png)
}

/// Detections scoring lower are left out of the picture (they count in AP).
const DRAWN_SCORE: f32 = 0.3;

/// The peers whose features the ego fused at `stamp_ns`: those within the fusion
/// node's range (`comm_range_m`) by the bag's odometry.
fn peers_in_range(bag: &ScenarioBag, stamp_ns: u64, range_m: f64) -> Vec<String> {
    let Some(ego) = bag.map_from_base(bag.ego, stamp_ns) else {
        return Vec::new();
    };
    let ego = Pose2::model_frame(&ego);
    (0..bag.agents.len())
        .filter(|&i| i != bag.ego)
        .filter(|&i| {
            bag.map_from_base(i, stamp_ns)
                .is_some_and(|p| Pose2::model_frame(&p).distance(&ego) <= range_m)
        })
        .map(|i| bag.agents[i].name.clone())
        .collect()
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
    let model_config = share_path("models/configs/lite.yaml");
    let cfg = ModelConfig::load(&model_config)
        .with_context(|| format!("model config {}", model_config.display()))?;
    let runtime = Runtime::load(
        &cfg,
        weights.as_deref(),
        tch::Device::Cpu,
        FusionMode::Attention,
    )
    .context("loading the model for the no-fusion baseline")?;
    let no_fusion = recorded_no_fusion_steps(&bag, &recorded, &runtime, &steps)?;
    let eval_nf = score_steps(&bag, &no_fusion, CollaborationMode::Vc)?;
    let mut report = Report::new();
    report.insert(
        CollaborationMode::Vc,
        MethodInfo::new("v2xpnp_nodes", "V2XPnP (nodes)", true, true),
        eval.metrics(),
    );
    report.insert(
        CollaborationMode::Vc,
        MethodInfo::new(
            "no_fusion_recorded",
            "No Fusion (ego's recorded features)",
            true,
            true,
        ),
        eval_nf.metrics(),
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
        let fused = peers_in_range(&bag, last.stamp_ns, cfg.fusion.comm_range_m);
        writeln!(
            out,
            "at the last step ({:.2} s into the bag) {} fused {} (peers within {} m)",
            last.stamp_ns
                .saturating_sub(bag.cloud_stamps().first().copied().unwrap_or(0))
                as f64
                * 1e-9,
            bag.agents[bag.ego].name,
            if fused.is_empty() {
                "no peer".to_string()
            } else {
                fused.join(", ")
            },
            cfg.fusion.comm_range_m
        )?;
        render_step(&bag, last, &fused, &png)?;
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
