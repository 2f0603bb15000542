//! `/diagnostics` and `~/debug/processing_time_ms` of both nodes in one process over
//! the in-process transport (two static RSUs, the first one also the ego of an IC
//! fusion node; the untrained lite network): one processing time per step stamped
//! with the step, and a status per node with its keys and level. No timing is
//! asserted beyond "longer than zero" (the budgets are set far from any real time).

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use tch::Device;
use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::diagnostic_msgs::{DiagnosticArray, DiagnosticStatus};
use v2xpnp_msgs::geometry_msgs::{Transform, TransformStamped, Vector3};
use v2xpnp_msgs::pointcloud::{write_points, Points};
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::tier4_debug_msgs::Float64Stamped;
use v2xpnp_nodes::agent::{AgentNode, AgentNodeParams, PoseSource, StaticPose};
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::fusion::{FusionNode, FusionNodeParams};
use v2xpnp_nodes::transport::inproc::InprocTransport;
use v2xpnp_nodes::transport::{TransportExt, TypedSubscriber};
use v2xpnp_ros::Qos;
use v2xpnp_vocab::{AgentType, CollaborationMode};

const T0: i64 = 1_700_000_000_000_000_000;
const STEP: i64 = 500_000_000;

fn cloud(id: &str, stamp: i64, k: i64) -> PointCloud2 {
    let mut xyz = Vec::new();
    for i in 0..2000 {
        let a = i as f32 * 0.0031 + k as f32 * 0.01;
        let r = 6.0 + (i % 29) as f32 * 0.9;
        xyz.push([r * a.cos(), r * a.sin(), -1.7 + (i % 11) as f32 * 0.15]);
    }
    let points = Points {
        xyz_m: xyz,
        ..Points::default()
    };
    write_points(
        &points,
        Header::new(Time::from_nanos(stamp), format!("{id}/lidar")),
    )
    .unwrap()
}

fn rsu(id: &str, index: i64, x: f64) -> AgentNodeParams {
    AgentNodeParams {
        agent_id: id.into(),
        agent_type: AgentType::Rsu,
        agent_index: index,
        points_topic: format!("/{id}/lidar/points"),
        pose_source: PoseSource::Static,
        static_pose: StaticPose {
            x,
            ..StaticPose::default()
        },
        history_frames: 2,
        // Far from any real step time: the level below does not depend on the machine.
        step_budget_ms: 1e6,
        ..AgentNodeParams::default()
    }
}

fn all<T: v2xpnp_msgs::RosMessage>(sub: &mut TypedSubscriber<T>) -> Vec<T> {
    let mut v = Vec::new();
    while let Some(m) = sub.try_recv().unwrap() {
        v.push(m.msg);
    }
    v
}

fn value<'a>(s: &'a DiagnosticStatus, key: &str) -> &'a str {
    s.values
        .iter()
        .find(|v| v.key == key)
        .map(|v| v.value.as_str())
        .unwrap_or_else(|| panic!("{}: no key {key} in {:?}", s.name, s.values))
}

#[test]
fn both_nodes_report_diagnostics_and_processing_time() {
    let rt = Runtime::load(
        &ModelConfig::lite(),
        None,
        Device::Cpu,
        FusionMode::Attention,
    )
    .unwrap();
    let bus = InprocTransport::new();
    let clock = ManualClock::new();
    let tf = bus
        .publisher::<TFMessage>("/tf_static", &Qos::transient_local())
        .unwrap();
    let edge = |id: &str| TransformStamped {
        header: Header::new(Time::from_nanos(T0), format!("{id}/base_link")),
        child_frame_id: format!("{id}/lidar"),
        transform: Transform {
            translation: Vector3 {
                x: 0.0,
                y: 0.0,
                z: 5.0,
            },
            ..Transform::default()
        },
    };
    let mut identity = edge("rsu1");
    identity.transform.rotation.w = 1.0;
    let mut second = edge("rsu2");
    second.transform.rotation.w = 1.0;
    tf.publish(&TFMessage {
        transforms: vec![identity, second],
    })
    .unwrap();
    let mut diagnostics = bus
        .subscriber::<DiagnosticArray>("/diagnostics", &Qos::reliable(100))
        .unwrap();
    let mut agent_times = bus
        .subscriber::<Float64Stamped>(
            "/rsu1/agent_node/debug/processing_time_ms",
            &Qos::reliable(100),
        )
        .unwrap();
    let mut fusion_times = bus
        .subscriber::<Float64Stamped>(
            "/rsu1/fusion_node/debug/processing_time_ms",
            &Qos::reliable(100),
        )
        .unwrap();
    let mut agents: Vec<AgentNode<'_>> = [rsu("rsu1", -1, 0.0), rsu("rsu2", -2, 20.0)]
        .into_iter()
        .map(|p| {
            let name = format!("/{}/agent_node", p.agent_id);
            AgentNode::new(&name, p, &rt, &bus, Box::new(clock.clone())).unwrap()
        })
        .collect();
    let clouds: Vec<_> = ["rsu1", "rsu2"]
        .iter()
        .map(|id| {
            bus.publisher::<PointCloud2>(&format!("/{id}/lidar/points"), &Qos::reliable(5))
                .unwrap()
        })
        .collect();
    let mut fusion = FusionNode::new(
        "/rsu1/fusion_node",
        FusionNodeParams {
            agent_id: "rsu1".into(),
            agent_type: AgentType::Rsu,
            agent_index: -1,
            collaboration_mode: CollaborationMode::Ic,
            objects_topic: "/rsu1/perception/objects".into(),
            markers_topic: "/rsu1/perception/markers".into(),
            // Below any real step time: the status warns.
            step_budget_ms: 1e-6,
            ..FusionNodeParams::default()
        },
        &rt,
        &bus,
        Box::new(clock.clone()),
    )
    .unwrap();

    for k in 0..3 {
        let stamp = T0 + k * STEP;
        clock.set(stamp);
        for (id, c) in ["rsu1", "rsu2"].iter().zip(&clouds) {
            c.publish(&cloud(id, stamp, k)).unwrap();
        }
        for a in &mut agents {
            assert_eq!(a.spin_once(Duration::ZERO).unwrap(), 1, "step {k}");
        }
        fusion.spin_once(Duration::ZERO).unwrap();
        if k == 0 {
            fusion.flush();
        }
    }
    assert_eq!(fusion.stats().steps, 3);

    // One processing time per step, stamped with the step's stamp.
    let steps: Vec<i64> = (0..3).map(|k| T0 + k * STEP).collect();
    let times = all(&mut agent_times);
    assert_eq!(
        times.iter().map(|t| t.stamp.as_nanos()).collect::<Vec<_>>(),
        steps
    );
    assert!(times.iter().all(|t| t.data > 0.0 && t.data.is_finite()));
    let times = all(&mut fusion_times);
    assert_eq!(
        times.iter().map(|t| t.stamp.as_nanos()).collect::<Vec<_>>(),
        steps
    );

    // The agent: OK, its step times, its inputs, no drops. (One more cloud between
    // steps first, so that a slow machine cannot make the clouds look silent.)
    clouds[0]
        .publish(&cloud("rsu1", T0 + 2 * STEP + 100_000_000, 9))
        .unwrap();
    assert_eq!(agents[0].spin_once(Duration::ZERO).unwrap(), 0);
    let s = agents[0].publish_diagnostics();
    assert_eq!(s.name, "agent_node: node_status");
    assert_eq!(s.hardware_id, "rsu1");
    assert_eq!((s.level, s.message.as_str()), (DiagnosticStatus::OK, "OK"));
    assert_eq!(value(&s, "steps"), "3");
    let last: f64 = value(&s, "step_time_last_ms").parse().unwrap();
    let mean: f64 = value(&s, "step_time_mean_ms").parse().unwrap();
    let max: f64 = value(&s, "step_time_max_ms").parse().unwrap();
    assert!(
        0.0 < last && last <= max && mean <= max,
        "{last} {mean} {max}"
    );
    assert_eq!(value(&s, "step_time_budget_ms"), "1000000.000");
    assert_eq!(value(&s, "inputs_silent"), "none");
    assert_eq!(value(&s, "received:/rsu1/lidar/points"), "4");
    assert_eq!(value(&s, "received:/tf_static"), "1");
    assert_eq!(value(&s, "drops_total"), "0");

    // The fusion node: over its budget (WARN), the peer it fused and knows.
    let f = fusion.publish_diagnostics();
    assert_eq!(f.name, "fusion_node: node_status");
    // WARN (ERROR only if the features looked silent on a very slow machine).
    assert!(f.level >= DiagnosticStatus::WARN, "{}", f.message);
    assert!(f.message.contains("budget"), "{}", f.message);
    assert_eq!(value(&f, "steps"), "3");
    assert_eq!(value(&f, "peers_fused_last_step"), "1");
    assert_eq!(value(&f, "peers_fused"), "rsu2");
    assert_eq!(value(&f, "peers_known"), "1");
    assert_eq!(value(&f, "peers_known_ids"), "rsu2");
    assert_eq!(value(&f, "received:/v2x/bev_features"), "6");

    // Both went out on /diagnostics, one status per array (the nodes may have sent
    // earlier ones of their own while they stepped, a second after they started).
    let arrays = all(&mut diagnostics);
    assert!(arrays.iter().all(|a| a.status.len() == 1));
    let names: Vec<&str> = arrays
        .iter()
        .flat_map(|a| a.status.iter().map(|s| s.name.as_str()))
        .collect();
    assert_eq!(
        names[names.len() - 2..],
        ["agent_node: node_status", "fusion_node: node_status"]
    );
    let mine = &arrays[arrays.len() - 1];
    assert_eq!(
        mine.header.stamp.as_nanos(),
        T0 + 2 * STEP,
        "the node's clock"
    );
    assert_eq!(mine.status[0], f);
}
