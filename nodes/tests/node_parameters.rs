//! Parameters set at run time take effect in the running nodes (what the parameter
//! services do over DDS, here through the same [`LiveParams`] over the in-process
//! transport): two static RSUs 20 m apart in a scene that stands still (so every
//! step detects the same), the first one also the ego of an IC fusion node, the
//! shipped lite network (`models/weights/lite.safetensors`).
//!
//! - Every settable parameter of both nodes, set to a new value, is the value the
//!   node runs with after its next step; a read-only one is refused and changes
//!   nothing.
//! - `comm_range_m` below the peers' distance drops the peer (`out_of_range`) from
//!   the next step on; `min_score` between the detections' scores publishes the
//!   better ones only; `step_budget_ms` is the budget the `/diagnostics` status
//!   reports.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::sync::Arc;
use std::time::Duration;

use tch::Device;
use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::geometry_msgs::{Transform, TransformStamped, Vector3};
use v2xpnp_msgs::pointcloud::{write_points, Points};
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_nodes::agent::{self, AgentNode, AgentNodeParams};
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::fusion::{self, FusionNode, FusionNodeParams};
use v2xpnp_nodes::parameters::{flatten, LiveParams, NodeParams};
use v2xpnp_nodes::transport::inproc::InprocTransport;
use v2xpnp_nodes::transport::{TransportExt, TypedPublisher};
use v2xpnp_ros::params::{NodeConfig, ParamValue};
use v2xpnp_ros::Qos;

const T0: i64 = 1_700_000_000_000_000_000;
const STEP: i64 = 500_000_000;

/// A few walls and boxes around the sensor, in `<id>/lidar` (`node_logic`'s, the
/// same at every step).
fn cloud(id: &str, stamp: i64) -> PointCloud2 {
    let mut xyz = Vec::new();
    let mut intensity = Vec::new();
    for i in 0..3000 {
        let a = i as f32 * 0.0021;
        let r = 6.0 + (i % 37) as f32 * 0.9;
        xyz.push([r * a.cos(), r * a.sin(), -1.7 + (i % 11) as f32 * 0.15]);
        intensity.push((i % 100) as f32 / 100.0);
    }
    let points = Points {
        xyz_m: xyz,
        intensity: Some(intensity),
        ..Points::default()
    };
    write_points(
        &points,
        Header::new(Time::from_nanos(stamp), format!("{id}/lidar")),
    )
    .unwrap()
}

fn config(node: &str, ns: &str, params: &[&str]) -> NodeConfig {
    let mut args = vec!["--ros-args".to_owned(), "-r".into(), format!("__ns:={ns}")];
    for p in params {
        args.push("-p".into());
        args.push((*p).to_owned());
    }
    NodeConfig::from_args(node, "/", args).unwrap()
}

fn rsu_config(id: &str, index: i64, x: f64) -> NodeConfig {
    config(
        "agent_node",
        &format!("/{id}"),
        &[
            &format!("agent_id:={id}"),
            "agent_type:=rsu",
            &format!("agent_index:={index}"),
            "pose_source:=static",
            &format!("static_pose.x:={x}"),
            "history_frames:=2",
            "step_budget_ms:=1000000.0",
        ],
    )
}

/// A new valid value of a settable parameter, different from `old`.
fn new_value(name: &str, old: &ParamValue) -> ParamValue {
    match (name, old) {
        ("min_score", ParamValue::Double(v)) => {
            ParamValue::Double(if *v < 0.5 { 0.75 } else { 0.25 })
        }
        (_, ParamValue::Double(v)) => ParamValue::Double(v + 1.5),
        (_, ParamValue::Integer(v)) => ParamValue::Integer(v + 3),
        (_, other) => panic!("{name}: no new value for {other:?}"),
    }
}

/// Sets each settable parameter in turn to a new value; `step` runs the node's next
/// step and returns its parameters in effect, which must hold the value.
fn every_settable_takes_effect<T: NodeParams>(live: &LiveParams<T>, mut step: impl FnMut() -> T) {
    for s in T::SETTABLE {
        let old = live.get(s.name).unwrap();
        let value = new_value(s.name, &old);
        live.set(s.name, Some(value.clone())).unwrap();
        let running = flatten(&step()).unwrap();
        assert_eq!(running[s.name], value, "{} in the running node", s.name);
    }
}

struct Rig {
    bus: InprocTransport,
    clock: ManualClock,
    clouds: Vec<TypedPublisher<PointCloud2>>,
    /// Kept: its transient-local sample lives with it.
    _tf_static: TypedPublisher<TFMessage>,
}

impl Rig {
    fn new() -> Self {
        let bus = InprocTransport::new();
        let tf = bus
            .publisher::<TFMessage>("/tf_static", &Qos::transient_local())
            .unwrap();
        let edge = |id: &str| {
            let mut e = TransformStamped {
                header: Header::new(Time::from_nanos(T0), format!("{id}/base_link")),
                child_frame_id: format!("{id}/lidar"),
                transform: Transform {
                    translation: Vector3 {
                        x: 0.0,
                        y: 0.0,
                        z: 1.9,
                    },
                    ..Transform::default()
                },
            };
            e.transform.rotation.w = 1.0;
            e
        };
        tf.publish(&TFMessage {
            transforms: vec![edge("rsu1"), edge("rsu2")],
        })
        .unwrap();
        let clouds = ["rsu1", "rsu2"]
            .iter()
            .map(|id| {
                bus.publisher::<PointCloud2>(&format!("/{id}/lidar/points"), &Qos::reliable(5))
                    .unwrap()
            })
            .collect();
        Self {
            bus,
            clock: ManualClock::new(),
            clouds,
            _tf_static: tf,
        }
    }

    /// Both RSUs' clouds of step `k`, and the agents step on them.
    fn step_agents(&self, k: i64, agents: &mut [AgentNode<'_>]) {
        let stamp = T0 + k * STEP;
        self.clock.set(stamp);
        for (id, c) in ["rsu1", "rsu2"].iter().zip(&self.clouds) {
            c.publish(&cloud(id, stamp)).unwrap();
        }
        for a in agents.iter_mut() {
            let n = a.spin_once(Duration::ZERO).unwrap();
            assert_eq!(n, 1, "step {k}: dropped {}", a.drops().summary());
        }
    }
}

fn agent_node<'r>(
    rt: &'r Runtime,
    rig: &Rig,
    cfg: &NodeConfig,
) -> (AgentNode<'r>, Arc<LiveParams<AgentNodeParams>>) {
    let params = cfg.typed::<AgentNodeParams>().unwrap();
    params.node.validate(&cfg.fqn()).unwrap();
    let live = Arc::new(LiveParams::new(cfg, &params).unwrap());
    let mut p = params.node;
    agent::resolve_topics(cfg, &mut p).unwrap();
    let mut node =
        AgentNode::new(&cfg.fqn(), p, rt, &rig.bus, Box::new(rig.clock.clone())).unwrap();
    node.follow(Arc::clone(&live));
    (node, live)
}

#[test]
fn parameters_set_at_run_time_take_effect() {
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("..");
    let rt = Runtime::load(
        &ModelConfig::load(&root.join("models/configs/lite.yaml")).unwrap(),
        Some(&root.join("models/weights/lite.safetensors")),
        Device::Cpu,
        FusionMode::Attention,
    )
    .unwrap();
    let rig = Rig::new();
    let (a1, agent_live) = agent_node(&rt, &rig, &rsu_config("rsu1", -1, 0.0));
    let (a2, _) = agent_node(&rt, &rig, &rsu_config("rsu2", -2, 20.0));
    let mut agents = vec![a1, a2];

    let cfg = config(
        "fusion_node",
        "/rsu1",
        &[
            "agent_id:=rsu1",
            "agent_type:=rsu",
            "agent_index:=-1",
            "collaboration_mode:=ic",
            "step_budget_ms:=1000000.0",
        ],
    );
    let params = cfg.typed::<FusionNodeParams>().unwrap();
    params.node.validate(&cfg.fqn()).unwrap();
    let live = Arc::new(LiveParams::new(&cfg, &params).unwrap());
    let mut p = params.node;
    fusion::resolve_topics(&cfg, &mut p).unwrap();
    let mut objects = rig
        .bus
        .subscriber::<PredictedObjects>(&p.objects_topic, &Qos::reliable(100))
        .unwrap();
    let mut fusion =
        FusionNode::new(&cfg.fqn(), p, &rt, &rig.bus, Box::new(rig.clock.clone())).unwrap();
    fusion.follow(Arc::clone(&live));
    let mut k = 0;
    let mut fuse = |agents: &mut [AgentNode<'_>], fusion: &mut FusionNode<'_>| {
        rig.step_agents(k, agents);
        fusion.spin_once(Duration::ZERO).unwrap();
        fusion.flush();
        k += 1;
        fusion.last_report().cloned().unwrap()
    };

    // As started, once the agents' histories are full (the scene stands still, so
    // every step detects the same): the peer 20 m away is fused.
    let scores = |o: &mut v2xpnp_nodes::transport::TypedSubscriber<PredictedObjects>| {
        let last = std::iter::from_fn(|| o.try_recv().unwrap())
            .last()
            .unwrap()
            .msg;
        let mut s: Vec<f32> = last
            .objects
            .iter()
            .map(|x| x.existence_probability)
            .collect();
        s.sort_by(f32::total_cmp);
        s
    };
    for _ in 0..3 {
        fuse(&mut agents, &mut fusion);
    }
    let r = fuse(&mut agents, &mut fusion);
    assert_eq!(r.fused, ["rsu2"]);
    let all = scores(&mut objects);
    assert_eq!(all.len(), r.detections);
    let mid = all.len() / 2;
    assert!(
        mid >= 1 && all[mid - 1] < all[mid],
        "the shipped weights detect objects of different scores here: {all:?}"
    );

    // min_score between them: only the better half is published.
    let threshold = f64::from(all[mid - 1] + all[mid]) / 2.0;
    live.set("min_score", Some(ParamValue::Double(threshold)))
        .unwrap();
    let r = fuse(&mut agents, &mut fusion);
    let kept = scores(&mut objects);
    assert_eq!(kept, all[mid..], "min_score {threshold}");
    assert_eq!(r.detections, kept.len());

    // comm_range_m below 20 m: the next step drops the peer.
    live.set("min_score", Some(ParamValue::Double(0.0)))
        .unwrap();
    live.set("comm_range_m", Some(ParamValue::Double(10.0)))
        .unwrap();
    let r = fuse(&mut agents, &mut fusion);
    assert!(r.fused.is_empty());
    assert_eq!(r.dropped, [("rsu2".to_string(), "out_of_range")]);
    assert_eq!(fusion.drops().count("out_of_range"), 1);

    // Back to 50 m (an integer for the double) and min_score 0: as before.
    live.set("comm_range_m", Some(ParamValue::Integer(50)))
        .unwrap();
    let r = fuse(&mut agents, &mut fusion);
    assert_eq!(r.fused, ["rsu2"]);
    let _ = scores(&mut objects);
    assert_eq!(r.detections, all.len());

    // The step budget is what /diagnostics reports.
    live.set("step_budget_ms", Some(ParamValue::Integer(250)))
        .unwrap();
    fuse(&mut agents, &mut fusion);
    let status = fusion.publish_diagnostics();
    let budget = status
        .values
        .iter()
        .find(|v| v.key == "step_time_budget_ms")
        .map(|v| v.value.clone());
    assert_eq!(budget.as_deref(), Some("250.000"));

    // A read-only parameter: refused, nothing changes.
    let before = fusion.params().clone();
    let e = live
        .set("collaboration_mode", Some(ParamValue::String("vc".into())))
        .unwrap_err();
    assert!(e.contains("read-only"), "{e}");
    fuse(&mut agents, &mut fusion);
    assert_eq!(fusion.params(), &before);

    // Every settable parameter, in the running nodes.
    every_settable_takes_effect(&live, || {
        fuse(&mut agents, &mut fusion);
        fusion.params().clone()
    });
    // The agents go on from the fusion steps' last (a jump of the cloud stamps would
    // be held until a second cloud confirms it).
    let mut step = k;
    every_settable_takes_effect(&agent_live, || {
        rig.step_agents(step, &mut agents);
        step += 1;
        agents[0].params().clone()
    });
    agent_live
        .set("step_budget_ms", Some(ParamValue::Double(0.0)))
        .unwrap();
    rig.step_agents(step, &mut agents);
    let status = agents[0].publish_diagnostics();
    let budget = status
        .values
        .iter()
        .find(|v| v.key == "step_time_budget_ms")
        .map(|v| v.value.clone());
    assert_eq!(budget.as_deref(), Some("500.000"), "0: one step period");
}
