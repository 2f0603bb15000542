//! Multi-step communication through the nodes: the committed sample bag
//! (`bags/sample_vc.mcap`) played message by message over the in-process transport into
//! four agent nodes and cav1's fusion node, all in `communication: multi_step`, with
//! the shipped weights (`models/weights/lite.safetensors`, `models/configs/lite.yaml`).
//! The fusion node's PredictedObjects must hold the detections `v2xpnp eval`'s
//! `v2xpnp_multistep` method computes for the same steps
//! (`v2xpnp_pipeline::evaluate::method_steps`), box for box within a tolerance that
//! covers the link's f16 quantization (eval fuses the f32 maps), and be farther than
//! that from the one-step method's: the comparison can tell the two apart. The same
//! holds for the default `one_step` against eval's `v2xpnp`.
//!
//! Deterministic: the fusion node is only spun once every agent has published the
//! step the ego opened, and then flushed, so no wall-clock wait (its `PEER_WAIT`)
//! decides what is fused. No timing is asserted.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::{BTreeMap, BTreeSet};
use std::time::Duration;

use tch::Device;
use v2xpnp_data::ScenarioBag;
use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::{Detection, Runtime};
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::feature::Communication;
use v2xpnp_msgs::v2xpnp_msgs::BevFeature;
use v2xpnp_nodes::agent::{AgentNode, AgentNodeParams};
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::convert::detections_of;
use v2xpnp_nodes::fusion::{FusionNode, FusionNodeParams, FusionReport};
use v2xpnp_nodes::transport::inproc::InprocTransport;
use v2xpnp_nodes::transport::{Transport, TransportExt};
use v2xpnp_pipeline::evaluate::{method_steps, Method};
use v2xpnp_pipeline::scoring::ScoredStep;
use v2xpnp_ros::Qos;
use v2xpnp_rosbag::{BagReader, ReadOptions};
use v2xpnp_tests::repo;
use v2xpnp_vocab::{CollaborationMode, Pose2};

/// Batches of bag time between spins of the agent nodes (ns): half the clouds' period.
const BATCH_NS: u64 = 50_000_000;

/// Largest differences allowed between a node detection and eval's. f16 on the link
/// moves each map value by at most 2^-11 relative; on this bag the boxes then move by
/// under a millimetre and the scores by under 1e-3 (the test prints what it saw).
const TOLERANCE: Diff = Diff {
    center_m: 0.01,
    size_m: 0.01,
    yaw_rad: 0.005,
    score: 0.005,
    trajectory_m: 0.02,
};

fn runtime() -> Runtime {
    let cfg = ModelConfig::load(&repo().join("models/configs/lite.yaml")).unwrap();
    let weights = repo().join("models/weights/lite.safetensors");
    Runtime::load(
        &cfg,
        Some(weights.as_path()),
        Device::Cpu,
        FusionMode::Attention,
    )
    .unwrap()
}

/// What the nodes published on the bag.
struct Run {
    /// cav1's PredictedObjects by stamp.
    objects: BTreeMap<i64, PredictedObjects>,
    /// Every BevFeature, in publication order.
    features: Vec<BevFeature>,
    /// The fusion node's report of each step it published.
    reports: Vec<FusionReport>,
    /// The fusion node's drops (`reason=count, ...`).
    fusion_drops: String,
    /// Each agent node's drops.
    agent_drops: Vec<String>,
}

/// Plays the sample bag into four agent nodes and cav1's fusion node (VC), the
/// agents sending `agents` and the fusion node expecting `fusion`.
fn run_nodes(rt: &Runtime, agents: Communication, fusion: Communication) -> Run {
    let path = repo().join("bags/sample_vc.mcap");
    let scenario = ScenarioBag::open(&path).unwrap();
    let bag = BagReader::open(&path).unwrap();
    let bus = InprocTransport::new();
    let clock = ManualClock::new();
    let mut features_tap = bus
        .subscriber::<BevFeature>("/v2x/bev_features", &Qos::reliable(1000))
        .unwrap();
    let mut objects_tap = bus
        .subscriber::<PredictedObjects>("/cav1/perception/objects", &Qos::reliable(100))
        .unwrap();
    let ids: Vec<String> = scenario.agents.iter().map(|a| a.name.clone()).collect();
    let mut nodes: Vec<AgentNode<'_>> = scenario
        .agents
        .iter()
        .map(|a| {
            let p = AgentNodeParams {
                agent_id: a.name.clone(),
                agent_type: a.kind,
                agent_index: i64::from(a.index),
                points_topic: format!("/{}/lidar/points", a.name),
                odometry_topic: format!("/{}/localization/odometry", a.name),
                history_frames: rt.cfg().temporal.history_frames as u32,
                communication: agents,
                ..AgentNodeParams::default()
            };
            AgentNode::new(
                &format!("/{}/agent_node", a.name),
                p,
                rt,
                &bus,
                Box::new(clock.clone()),
            )
            .unwrap()
        })
        .collect();
    let ego = &scenario.agents[scenario.ego];
    assert_eq!(ego.name, "cav1");
    let mut fusion_node = FusionNode::new(
        "/cav1/fusion_node",
        FusionNodeParams {
            agent_id: ego.name.clone(),
            agent_type: ego.kind,
            agent_index: i64::from(ego.index),
            collaboration_mode: CollaborationMode::Vc,
            objects_topic: "/cav1/perception/objects".into(),
            markers_topic: "/cav1/perception/markers".into(),
            communication: fusion,
            ..FusionNodeParams::default()
        },
        rt,
        &bus,
        Box::new(clock.clone()),
    )
    .unwrap();

    // The bag's topics as they are (raw CDR), but /clock: the clock is the test's.
    let mut publishers = BTreeMap::new();
    for t in bag.topics() {
        if t.name == "/clock" {
            continue;
        }
        let info = v2xpnp_msgs::all_types()
            .into_iter()
            .find(|i| i.type_name == t.type_name)
            .unwrap_or_else(|| panic!("unknown type {}", t.type_name));
        let qos = if t.name == "/tf_static" || t.name == "/map/vector" {
            Qos::transient_local()
        } else {
            Qos::reliable(100)
        };
        publishers.insert(
            t.name.clone(),
            bus.publisher_raw(&t.name, info, &qos).unwrap(),
        );
    }

    let mut run = Run {
        objects: BTreeMap::new(),
        features: Vec::new(),
        reports: Vec::new(),
        fusion_drops: String::new(),
        agent_drops: Vec::new(),
    };
    let mut published: BTreeMap<String, BTreeSet<i64>> = BTreeMap::new();
    let mut fused_up_to: Option<i64> = None;
    let fuse = |fusion_node: &mut FusionNode<'_>, run: &mut Run| {
        let mut n = fusion_node.spin_once(Duration::ZERO).unwrap();
        if n == 1 {
            run.reports.extend(fusion_node.last_report().cloned());
        }
        n = fusion_node.flush();
        if n == 1 {
            run.reports.extend(fusion_node.last_report().cloned());
        }
    };
    let mut process = |now_ns: u64,
                       nodes: &mut Vec<AgentNode<'_>>,
                       fusion_node: &mut FusionNode<'_>,
                       run: &mut Run| {
        clock.set(now_ns as i64);
        for a in nodes.iter_mut() {
            a.spin_once(Duration::ZERO).unwrap();
        }
        while let Some(f) = features_tap.try_recv().unwrap() {
            published
                .entry(f.msg.agent_id.clone())
                .or_default()
                .insert(f.msg.header.stamp.as_nanos());
            run.features.push(f.msg);
        }
        // The step the ego opened last, once every agent has published it.
        let Some(&newest) = published.get("cav1").and_then(|s| s.last()) else {
            return;
        };
        let all = ids
            .iter()
            .all(|id| published.get(id).is_some_and(|s| s.contains(&newest)));
        if all && fused_up_to.is_none_or(|f| f < newest) {
            fuse(fusion_node, run);
            fused_up_to = Some(newest);
        }
    };
    let messages = bag
        .read(&ReadOptions::new().topics(publishers.keys().cloned()))
        .unwrap();
    let mut boundary: Option<u64> = None;
    for m in messages {
        let m = m.unwrap();
        let b = *boundary.get_or_insert(m.log_time_ns + BATCH_NS);
        if m.log_time_ns >= b {
            process(b, &mut nodes, &mut fusion_node, &mut run);
            boundary = Some(b + BATCH_NS * ((m.log_time_ns - b) / BATCH_NS + 1));
        }
        publishers[&*m.topic].publish_raw(&m.data).unwrap();
    }
    let end = boundary.unwrap_or(0);
    process(end, &mut nodes, &mut fusion_node, &mut run);
    fuse(&mut fusion_node, &mut run);
    while let Some(o) = objects_tap.try_recv().unwrap() {
        run.objects.insert(o.msg.header.stamp.as_nanos(), o.msg);
    }
    run.fusion_drops = fusion_node.drops().summary();
    run.agent_drops = nodes.iter().map(|a| a.drops().summary()).collect();
    run
}

/// Differences between detections: centre, size (largest axis), heading, score,
/// trajectory (largest point distance; infinite for another length).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
struct Diff {
    center_m: f64,
    size_m: f64,
    yaw_rad: f64,
    score: f32,
    trajectory_m: f64,
}

impl Diff {
    fn between(a: &Detection, b: &Detection) -> Self {
        let axis =
            |u: &[f64; 3], v: &[f64; 3]| (0..3).map(|i| (u[i] - v[i]).abs()).fold(0.0, f64::max);
        let trajectory_m = if a.trajectory_m.len() == b.trajectory_m.len() {
            a.trajectory_m
                .iter()
                .zip(&b.trajectory_m)
                .map(|(p, q)| (p[0] - q[0]).hypot(p[1] - q[1]))
                .fold(0.0, f64::max)
        } else {
            f64::INFINITY
        };
        Self {
            center_m: axis(&a.center_m, &b.center_m),
            size_m: axis(&a.size_m, &b.size_m),
            yaw_rad: v2xpnp_vocab::wrap_angle(a.yaw_rad - b.yaw_rad).abs(),
            score: (a.score - b.score).abs(),
            trajectory_m,
        }
    }

    fn within(&self, tol: &Diff) -> bool {
        self.center_m <= tol.center_m
            && self.size_m <= tol.size_m
            && self.yaw_rad <= tol.yaw_rad
            && self.score <= tol.score
            && self.trajectory_m <= tol.trajectory_m
    }

    fn max(self, o: Diff) -> Self {
        Self {
            center_m: self.center_m.max(o.center_m),
            size_m: self.size_m.max(o.size_m),
            yaw_rad: self.yaw_rad.max(o.yaw_rad),
            score: self.score.max(o.score),
            trajectory_m: self.trajectory_m.max(o.trajectory_m),
        }
    }
}

/// Matches `node`'s detections one to one with `eval`'s (each eval detection, in
/// eval's order, with the nearest free node detection by centre) and returns the
/// largest differences; `Err` names the first pair beyond [`TOLERANCE`].
fn same_detections(node: &[Detection], eval: &[Detection]) -> Result<Diff, String> {
    if node.len() != eval.len() {
        return Err(format!(
            "{} detections from the node, {} from eval",
            node.len(),
            eval.len()
        ));
    }
    let mut free: Vec<bool> = vec![true; node.len()];
    let mut worst = Diff::default();
    for (i, e) in eval.iter().enumerate() {
        let best = (0..node.len())
            .filter(|&j| free[j])
            .map(|j| (j, Diff::between(&node[j], e)))
            .min_by(|a, b| a.1.center_m.total_cmp(&b.1.center_m));
        let Some((j, d)) = best else {
            return Err(format!("eval detection {i} has no partner"));
        };
        if !d.within(&TOLERANCE) {
            return Err(format!(
                "eval detection {i} (score {:.3} at {:?}): the nearest node detection \
                 differs by {d:?}",
                e.score, e.center_m
            ));
        }
        free[j] = false;
        worst = worst.max(d);
    }
    Ok(worst)
}

/// The largest differences over `eval`'s steps between the node's objects and eval's
/// detections.
fn compare(run: &Run, eval: &[ScoredStep]) -> Result<Diff, String> {
    let mut worst = Diff::default();
    for step in eval {
        let stamp = step.stamp_ns as i64;
        let Some(objects) = run.objects.get(&stamp) else {
            return Err(format!("no PredictedObjects at {stamp} ns"));
        };
        let d = same_detections(&detections_of(objects), &step.detections)
            .map_err(|e| format!("step {stamp} ns: {e}"))?;
        worst = worst.max(d);
    }
    Ok(worst)
}

#[test]
fn the_multi_step_fusion_node_gives_what_eval_computes() {
    let rt = runtime();
    let scenario = ScenarioBag::open(&repo().join("bags/sample_vc.mcap")).unwrap();
    let eval_multi = method_steps(
        &rt,
        &scenario,
        CollaborationMode::Vc,
        Method::V2xpnpMultiStep,
    )
    .unwrap();
    let eval_one = method_steps(&rt, &scenario, CollaborationMode::Vc, Method::V2xpnp).unwrap();
    assert!(
        eval_multi.len() >= 2,
        "eval scores {} steps of the bag",
        eval_multi.len()
    );
    assert!(
        eval_multi.iter().all(|s| !s.detections.is_empty()),
        "eval's multi-step detects something at every step"
    );

    let run = run_nodes(&rt, Communication::MultiStep, Communication::MultiStep);
    let t = rt.cfg().temporal.history_frames;
    let period = (rt.cfg().temporal.frame_period_secs * 1e9).round() as i64;
    assert_eq!(run.fusion_drops, "", "nothing is dropped in this bag");
    assert!(
        run.agent_drops.iter().all(String::is_empty),
        "{:?}",
        run.agent_drops
    );
    for step in &eval_multi {
        let stamp = step.stamp_ns as i64;
        let report = run
            .reports
            .iter()
            .find(|r| r.stamp_ns == stamp)
            .unwrap_or_else(|| panic!("no fusion step at {stamp} ns"));
        // The peers eval fuses: every one within the communication range at t.
        let ego = Pose2::model_frame(&scenario.map_from_base(scenario.ego, step.stamp_ns).unwrap());
        let in_range: Vec<&str> = (0..scenario.agents.len())
            .filter(|&i| i != scenario.ego)
            .filter(|&i| {
                let p = Pose2::model_frame(&scenario.map_from_base(i, step.stamp_ns).unwrap());
                p.distance(&ego) <= rt.cfg().fusion.comm_range_m
            })
            .map(|i| scenario.agents[i].name.as_str())
            .collect();
        assert_eq!(report.fused, in_range, "{report:?}");
        assert_eq!(
            report.fused.len(),
            3,
            "all three peers are within range in this bag"
        );
        // Every agent sent its T frames of the step, oldest first, one pose each.
        for f in run
            .features
            .iter()
            .filter(|f| f.header.stamp.as_nanos() == stamp)
        {
            assert_eq!(f.communication, BevFeature::COMMUNICATION_MULTI_STEP);
            assert_eq!(f.frames as usize, t, "{}", f.agent_id);
            let stamps: Vec<i64> = f.frame_stamps.iter().map(|s| s.as_nanos()).collect();
            let want: Vec<i64> = (0..t as i64).rev().map(|k| stamp - k * period).collect();
            assert_eq!(stamps, want, "{}", f.agent_id);
            assert_eq!(f.frame_poses.len(), t);
            assert_eq!(f.frame_poses.last(), Some(&f.pose));
        }
    }
    // The first steps send the frames they have: 1, 2, ... maps.
    let first: Vec<u32> = run
        .features
        .iter()
        .filter(|f| f.agent_id == "cav1")
        .map(|f| f.frames)
        .collect();
    assert_eq!(first[..t], (1..=t as u32).collect::<Vec<_>>()[..]);

    let worst = compare(&run, &eval_multi).unwrap_or_else(|e| panic!("multi-step: {e}"));
    println!(
        "multi-step node vs eval on {} steps: largest differences {worst:?}",
        eval_multi.len()
    );
    // The comparison tells the methods apart: one-step eval is not multi-step.
    let one = compare(&run, &eval_one);
    println!("multi-step node vs one-step eval: {one:?}");
    assert!(
        one.is_err(),
        "the multi-step node matches one-step eval too: the tolerances are too loose"
    );
}

#[test]
fn the_one_step_fusion_node_gives_what_eval_computes() {
    // The same harness on the default path: one-step agents and fusion node against
    // eval's `v2xpnp` method.
    let rt = runtime();
    let scenario = ScenarioBag::open(&repo().join("bags/sample_vc.mcap")).unwrap();
    let eval_one = method_steps(&rt, &scenario, CollaborationMode::Vc, Method::V2xpnp).unwrap();
    assert!(eval_one.len() >= 2);
    let run = run_nodes(&rt, Communication::OneStep, Communication::OneStep);
    assert_eq!(run.fusion_drops, "");
    for f in &run.features {
        assert_eq!(f.communication, BevFeature::COMMUNICATION_ONE_STEP);
        assert_eq!(f.frames, 1);
        assert_eq!(f.frame_stamps, std::slice::from_ref(&f.header.stamp));
        assert_eq!(f.frame_poses, std::slice::from_ref(&f.pose));
    }
    let worst = compare(&run, &eval_one).unwrap_or_else(|e| panic!("one-step: {e}"));
    println!(
        "one-step node vs eval on {} steps: largest differences {worst:?}",
        eval_one.len()
    );
}
