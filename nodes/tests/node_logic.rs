//! The agent and fusion node logic in one process over the in-process transport,
//! with a manual clock and the untrained (seeded) lite network: what each node
//! publishes, what it drops and why, and that the same input gives the same output.
//! No timing is asserted.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::time::Duration;

use tch::Device;
use v2xpnp_models::config::ModelConfig;
use v2xpnp_models::network::FusionMode;
use v2xpnp_models::runtime::Runtime;
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature;
use v2xpnp_msgs::geometry_msgs::{Pose, Transform, TransformStamped, Vector3};
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{write_points, Points};
use v2xpnp_msgs::sensor_msgs::{PointCloud2, PointField};
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};
use v2xpnp_msgs::visualization_msgs::{Marker, MarkerArray};
use v2xpnp_nodes::agent::AgentNode;
use v2xpnp_nodes::agent::AgentNodeParams;
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::fusion::FusionNode;
use v2xpnp_nodes::fusion::FusionNodeParams;
use v2xpnp_nodes::transport::inproc::InprocTransport;
use v2xpnp_nodes::transport::{Transport, TransportExt, TypedPublisher, TypedSubscriber};
use v2xpnp_ros::Qos;
use v2xpnp_vocab::{AgentType, CollaborationMode};

const T0: i64 = 1_700_000_000_000_000_000;
const STEP: i64 = 500_000_000;

fn runtime() -> Runtime {
    Runtime::load(
        &ModelConfig::lite(),
        None,
        Device::Cpu,
        FusionMode::Attention,
    )
    .unwrap()
}

#[derive(Debug, Clone)]
struct Agent {
    id: &'static str,
    agent_type: AgentType,
    index: i64,
    /// Base position at step k: (x0 + vx k, y0).
    x0: f64,
    y0: f64,
    vx: f64,
}

fn cav(id: &'static str, index: i64, x0: f64, y0: f64, vx: f64) -> Agent {
    Agent {
        id,
        agent_type: AgentType::Cav,
        index,
        x0,
        y0,
        vx,
    }
}

fn rsu(id: &'static str, index: i64, x0: f64, y0: f64) -> Agent {
    Agent {
        id,
        agent_type: AgentType::Rsu,
        index,
        x0,
        y0,
        vx: 0.0,
    }
}

fn agent_params(a: &Agent) -> AgentNodeParams {
    AgentNodeParams {
        agent_id: a.id.into(),
        agent_type: a.agent_type,
        agent_index: a.index,
        points_topic: format!("/{}/lidar/points", a.id),
        odometry_topic: format!("/{}/localization/odometry", a.id),
        history_frames: 3,
        ..AgentNodeParams::default()
    }
}

fn fusion_params(ego: &Agent, mode: CollaborationMode) -> FusionNodeParams {
    FusionNodeParams {
        agent_id: ego.id.into(),
        agent_type: ego.agent_type,
        agent_index: ego.index,
        collaboration_mode: mode,
        objects_topic: format!("/{}/perception/objects", ego.id),
        markers_topic: format!("/{}/perception/markers", ego.id),
        ..FusionNodeParams::default()
    }
}

/// A cloud of a few walls and boxes around the sensor, in `<agent>/lidar`.
fn cloud(id: &str, stamp: i64, k: i64) -> PointCloud2 {
    let mut xyz = Vec::new();
    let mut intensity = Vec::new();
    for i in 0..3000 {
        let a = i as f32 * 0.0021 + k as f32 * 0.01;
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

fn odometry(a: &Agent, stamp: i64, k: i64) -> Odometry {
    let mut o = Odometry {
        header: Header::new(Time::from_nanos(stamp), "map"),
        child_frame_id: format!("{}/base_link", a.id),
        ..Odometry::default()
    };
    o.pose.pose = Pose::from_xyz_yaw(a.x0 + a.vx * k as f64, a.y0, 0.0, 0.1);
    o.twist.twist.linear.x = a.vx / 0.5;
    o
}

fn tf_static(agents: &[Agent]) -> TFMessage {
    TFMessage {
        transforms: agents
            .iter()
            .map(|a| TransformStamped {
                header: Header::new(Time::from_nanos(T0), format!("{}/base_link", a.id)),
                child_frame_id: format!("{}/lidar", a.id),
                transform: Transform {
                    translation: Vector3 {
                        x: 0.5,
                        y: 0.0,
                        z: if a.agent_type == AgentType::Rsu {
                            5.0
                        } else {
                            1.9
                        },
                    },
                    ..Transform::default()
                },
            })
            .collect(),
    }
}

/// Publishers of one agent's inputs.
struct Inputs {
    agent: Agent,
    clouds: TypedPublisher<PointCloud2>,
    odometry: TypedPublisher<Odometry>,
}

/// A bus with agent nodes, one fusion node, and taps on its outputs.
struct World<'r> {
    bus: InprocTransport,
    clock: ManualClock,
    inputs: Vec<Inputs>,
    agents: Vec<AgentNode<'r>>,
    fusion: FusionNode<'r>,
    objects: TypedSubscriber<PredictedObjects>,
    markers: TypedSubscriber<MarkerArray>,
    features: TypedSubscriber<BevFeature>,
    states: TypedSubscriber<AgentState>,
    _tf: TypedPublisher<TFMessage>,
}

impl<'r> World<'r> {
    fn new(rt: &'r Runtime, agents: &[Agent], ego: &Agent, fusion: FusionNodeParams) -> Self {
        let bus = InprocTransport::new();
        let clock = ManualClock::new();
        let tf = bus
            .publisher::<TFMessage>("/tf_static", &Qos::transient_local())
            .unwrap();
        tf.publish(&tf_static(agents)).unwrap();
        let features = bus
            .subscriber::<BevFeature>("/v2x/bev_features", &Qos::reliable(100))
            .unwrap();
        let states = bus
            .subscriber::<AgentState>("/v2x/agent_states", &Qos::reliable(100))
            .unwrap();
        let objects = bus
            .subscriber::<PredictedObjects>(
                &format!("/{}/perception/objects", ego.id),
                &Qos::reliable(100),
            )
            .unwrap();
        let markers = bus
            .subscriber::<MarkerArray>(
                &format!("/{}/perception/markers", ego.id),
                &Qos::reliable(100),
            )
            .unwrap();
        let nodes = agents
            .iter()
            .map(|a| {
                AgentNode::new(
                    &format!("/{}/agent_node", a.id),
                    agent_params(a),
                    rt,
                    &bus,
                    Box::new(clock.clone()),
                )
                .unwrap()
            })
            .collect();
        let inputs = agents
            .iter()
            .map(|a| Inputs {
                agent: a.clone(),
                clouds: bus
                    .publisher(&format!("/{}/lidar/points", a.id), &Qos::reliable(5))
                    .unwrap(),
                odometry: bus
                    .publisher(
                        &format!("/{}/localization/odometry", a.id),
                        &Qos::reliable(10),
                    )
                    .unwrap(),
            })
            .collect();
        let fusion = FusionNode::new(
            &format!("/{}/fusion_node", ego.id),
            fusion,
            rt,
            &bus,
            Box::new(clock.clone()),
        )
        .unwrap();
        Self {
            bus,
            clock,
            inputs,
            agents: nodes,
            fusion,
            objects,
            markers,
            features,
            states,
            _tf: tf,
        }
    }

    /// Every agent's odometry and cloud of step k (a cloud every 0.1 s between
    /// steps too), then every agent node, then the fusion node.
    fn step(&mut self, k: i64) -> usize {
        for sub in 0..5 {
            let stamp = T0 + k * STEP + sub * 100_000_000;
            self.clock.set(stamp);
            for i in &self.inputs {
                let kk = k * 5 + sub;
                i.odometry.publish(&odometry(&i.agent, stamp, kk)).unwrap();
                i.clouds.publish(&cloud(i.agent.id, stamp, kk)).unwrap();
            }
            for a in &mut self.agents {
                a.spin_once(Duration::ZERO).unwrap();
            }
        }
        let n = self.fusion.spin_once(Duration::ZERO).unwrap();
        if k == 0 {
            // The first step waits for peers it does not know yet (until the ego's
            // next feature or PEER_WAIT): flush it.
            assert_eq!(n, 0, "the first step waits");
            return self.fusion.flush();
        }
        n
    }

    fn all<T: v2xpnp_msgs::RosMessage>(sub: &mut TypedSubscriber<T>) -> Vec<T> {
        let mut v = Vec::new();
        while let Some(m) = sub.try_recv().unwrap() {
            v.push(m.msg);
        }
        v
    }
}

fn vc_agents() -> Vec<Agent> {
    vec![
        cav("cav1", 1, 0.0, 0.0, 0.4),
        cav("cav2", 2, 20.0, 5.0, 0.0),
        rsu("rsu1", -1, 10.0, -15.0),
    ]
}

/// Runs `steps` steps of the VC scene and returns the objects, markers and features.
fn run_vc(rt: &Runtime, steps: i64) -> (Vec<PredictedObjects>, Vec<MarkerArray>, Vec<BevFeature>) {
    let agents = vc_agents();
    let mut w = World::new(
        rt,
        &agents,
        &agents[0],
        fusion_params(&agents[0], CollaborationMode::Vc),
    );
    for k in 0..steps {
        w.step(k);
    }
    (
        World::all(&mut w.objects),
        World::all(&mut w.markers),
        World::all(&mut w.features),
    )
}

#[test]
fn agents_step_at_step_hz_and_fusion_fuses_every_peer() {
    let rt = runtime();
    let agents = vc_agents();
    let mut w = World::new(
        &rt,
        &agents,
        &agents[0],
        fusion_params(&agents[0], CollaborationMode::Vc),
    );
    for k in 0..3 {
        assert_eq!(w.step(k), 1, "step {k}: one fusion output");
        let r = w.fusion.last_report().unwrap();
        assert_eq!(r.stamp_ns, T0 + k * STEP);
        assert_eq!(r.fused, ["cav2", "rsu1"], "step {k}: {:?}", r.dropped);
        assert!(r.dropped.is_empty(), "{:?}", r.dropped);
    }
    for a in &w.agents {
        // 15 clouds at 10 Hz, one step every 0.5 s.
        assert_eq!(a.stats().clouds, 15);
        assert_eq!(a.stats().steps, 3);
        assert!(a.drops().counts().is_empty(), "{}", a.drops().summary());
    }
    let states = World::all(&mut w.states);
    let features = World::all(&mut w.features);
    assert_eq!(states.len(), 9);
    assert_eq!(features.len(), 9);
    let (c, h, wd) = rt.link_shape();
    for f in &features {
        let map = feature::decode(f).unwrap();
        assert_eq!(map.values.len() as i64, c * h * wd);
        assert_eq!(f.model_id, "lite-untrained");
        assert_eq!(f.frame_stamps, vec![f.header.stamp.clone()]);
        assert_eq!(f.history_frames, 3);
        assert_eq!(f.header.frame_id, format!("{}/base_link", f.agent_id));
        assert_eq!(f.dtype, BevFeature::DTYPE_F16);
        assert_eq!(f.codec, BevFeature::CODEC_LZ4);
        assert_eq!(f.channels_full, 64);
    }
    let cav1: Vec<&BevFeature> = features.iter().filter(|f| f.agent_id == "cav1").collect();
    assert_eq!(
        cav1.iter().map(|f| f.sequence).collect::<Vec<_>>(),
        [0, 1, 2]
    );
    // The model frame: base_link raised by 1.9 m, yaw of the odometry.
    assert!((cav1[1].pose.position.x - 0.4 * 5.0).abs() < 1e-9);
    assert!((cav1[1].pose.position.z - 1.9).abs() < 1e-9);
    assert!((cav1[1].pose.orientation.yaw() - 0.1).abs() < 1e-9);
    let rsu_state = states.iter().find(|s| s.agent_id == "rsu1").unwrap();
    assert_eq!(rsu_state.agent_type, AgentState::AGENT_RSU);
    assert!((rsu_state.pose.position.z - 5.0).abs() < 1e-9, "lidar pose");
    let objects = World::all(&mut w.objects);
    let markers = World::all(&mut w.markers);
    assert_eq!(objects.len(), 3);
    assert_eq!(markers.len(), 3);
    for (o, m) in objects.iter().zip(&markers) {
        assert_eq!(o.header.frame_id, "map");
        assert_eq!(m.markers[0].action, Marker::DELETEALL);
        assert_eq!(m.markers.len(), 1 + 3 * o.objects.len());
        for obj in &o.objects {
            assert_eq!(obj.kinematics.predicted_paths.len(), 1);
            assert_eq!(
                obj.kinematics.predicted_paths[0].path.len(),
                1 + rt.cfg().head.future_steps
            );
        }
    }
}

#[test]
fn the_same_input_gives_the_same_outputs() {
    let rt = runtime();
    let a = run_vc(&rt, 3);
    let b = run_vc(&rt, 3);
    assert_eq!(a.0.len(), 3);
    assert_eq!(a.2.len(), 9);
    assert!(a.0 == b.0, "objects differ between two runs");
    assert!(a.1 == b.1, "markers differ between two runs");
    assert!(a.2 == b.2, "features differ between two runs");
}

#[test]
fn a_peer_beyond_the_range_and_a_stale_or_corrupt_one_are_dropped() {
    let rt = runtime();
    let agents = vec![
        cav("cav1", 1, 0.0, 0.0, 0.0),
        // 30 m away, then driving off by 5 m per 0.1 s: 55 m at step 1.
        cav("cav2", 2, 30.0, 0.0, 5.0),
        rsu("rsu1", -1, 10.0, 10.0),
    ];
    let mut w = World::new(
        &rt,
        &agents,
        &agents[0],
        fusion_params(&agents[0], CollaborationMode::Vc),
    );
    let tap = w
        .bus
        .publisher::<BevFeature>("/v2x/bev_features", &Qos::reliable(10))
        .unwrap();
    assert_eq!(w.step(0), 1);
    assert_eq!(w.fusion.last_report().unwrap().fused, ["cav2", "rsu1"]);
    let rsu_feature = World::all(&mut w.features)
        .into_iter()
        .find(|f| f.agent_id == "rsu1")
        .unwrap();

    assert_eq!(w.step(1), 1);
    let r = w.fusion.last_report().unwrap().clone();
    assert_eq!(r.fused, ["rsu1"]);
    assert_eq!(r.dropped, [("cav2".to_string(), "out_of_range")]);
    assert_eq!(w.fusion.drops().count("out_of_range"), 1);

    // A third peer whose only feature is 0.8 s old (max_delay_secs 0.5): stale.
    let mut stale = rsu_feature.clone();
    stale.agent_id = "rsu2".into();
    stale.agent_index = -2;
    stale.header.stamp = Time::from_nanos(T0 + 2 * STEP - 800_000_000);
    tap.publish(&stale).unwrap();
    // A fourth whose payload is cut short: decode fails.
    let mut corrupt = rsu_feature.clone();
    corrupt.agent_id = "rsu3".into();
    corrupt.agent_index = -3;
    corrupt.header.stamp = Time::from_nanos(T0 + 2 * STEP);
    corrupt.payload.truncate(corrupt.payload.len() / 2);
    tap.publish(&corrupt).unwrap();
    // And one from another encoder.
    let mut other = rsu_feature.clone();
    other.agent_id = "rsu4".into();
    other.agent_index = -4;
    other.header.stamp = Time::from_nanos(T0 + 2 * STEP);
    other.model_id = "paper-0123456789abcdef".into();
    tap.publish(&other).unwrap();

    assert_eq!(w.step(2), 1, "the node goes on");
    let r = w.fusion.last_report().unwrap().clone();
    assert_eq!(r.fused, ["rsu1"]);
    let mut dropped = r.dropped.clone();
    dropped.sort();
    assert_eq!(
        dropped,
        [
            ("cav2".to_string(), "out_of_range"),
            ("rsu2".to_string(), "stale"),
            ("rsu3".to_string(), "decode"),
            ("rsu4".to_string(), "model_id"),
        ]
    );
    assert_eq!(w.fusion.drops().count("stale"), 1);
    assert_eq!(w.fusion.drops().count("decode"), 1);
    // A feature from the future (0.8 s ahead) is dropped too. rsu3 and rsu4 were
    // active 0.5 s ago and have nothing for this step: the step waits for them until
    // flushed (the node waits at most PEER_WAIT of wall time).
    let mut future = rsu_feature.clone();
    future.agent_id = "rsu5".into();
    future.agent_index = -5;
    future.header.stamp = Time::from_nanos(T0 + 3 * STEP + 800_000_000);
    tap.publish(&future).unwrap();
    assert_eq!(w.step(3), 0, "waiting for rsu3 and rsu4");
    assert_eq!(w.fusion.flush(), 1);
    let r = w.fusion.last_report().unwrap().clone();
    assert_eq!(r.stamp_ns, T0 + 3 * STEP);
    assert!(
        r.dropped.contains(&("rsu5".to_string(), "future")),
        "{:?}",
        r.dropped
    );
    assert_eq!(r.fused, ["rsu1"]);
    // A corrupt ego feature gives no output but does not stop the node.
    let decode_before = w.fusion.drops().count("decode");
    let mut bad_ego = World::all(&mut w.features)
        .into_iter()
        .find(|f| f.agent_id == "cav1")
        .unwrap();
    bad_ego.header.stamp = Time::from_nanos(T0 + 4 * STEP - 1);
    bad_ego.raw_size += 1;
    tap.publish(&bad_ego).unwrap();
    assert_eq!(w.fusion.spin_once(Duration::ZERO).unwrap(), 0);
    assert_eq!(
        w.step(4),
        1,
        "the bad ego step is dropped, the next one fused"
    );
    assert_eq!(w.fusion.drops().count("decode"), decode_before + 1);
    assert_eq!(w.fusion.stats().steps, 5);
    assert_eq!(w.fusion.last_report().unwrap().stamp_ns, T0 + 4 * STEP);
    assert_eq!(World::all(&mut w.objects).len(), 5);
}

#[test]
fn collaboration_modes_filter_peer_types() {
    let rt = runtime();
    let agents = vec![
        cav("cav1", 1, 0.0, 0.0, 0.0),
        cav("cav2", 2, 15.0, 0.0, 0.0),
        rsu("rsu1", -1, 10.0, 10.0),
        rsu("rsu2", -2, -10.0, 10.0),
    ];
    let mut w = World::new(
        &rt,
        &agents,
        &agents[0],
        fusion_params(&agents[0], CollaborationMode::V2v),
    );
    assert_eq!(w.step(0), 1);
    let r = w.fusion.last_report().unwrap();
    assert_eq!(r.fused, ["cav2"]);
    assert_eq!(
        r.dropped,
        [("rsu1".to_string(), "mode"), ("rsu2".to_string(), "mode")]
    );

    let mut w = World::new(
        &rt,
        &agents,
        &agents[2],
        fusion_params(&agents[2], CollaborationMode::I2i),
    );
    assert_eq!(w.step(0), 1);
    let r = w.fusion.last_report().unwrap();
    assert_eq!(r.fused, ["rsu2"]);
    assert_eq!(
        r.dropped,
        [("cav1".to_string(), "mode"), ("cav2".to_string(), "mode")]
    );

    let mut w = World::new(
        &rt,
        &agents,
        &agents[2],
        fusion_params(&agents[2], CollaborationMode::Ic),
    );
    assert_eq!(w.step(0), 1);
    assert_eq!(
        w.fusion.last_report().unwrap().fused,
        ["cav1", "cav2", "rsu2"]
    );
}

#[test]
fn the_agent_drops_bad_input_with_a_reason_and_goes_on() {
    let rt = runtime();
    let a = cav("cav1", 1, 0.0, 0.0, 0.0);
    let bus = InprocTransport::new();
    let clock = ManualClock::new();
    let mut node = AgentNode::new(
        "/cav1/agent_node",
        agent_params(&a),
        &rt,
        &bus,
        Box::new(clock),
    )
    .unwrap();
    let clouds = bus
        .publisher::<PointCloud2>("/cav1/lidar/points", &Qos::reliable(5))
        .unwrap();
    let odom = bus
        .publisher::<Odometry>("/cav1/localization/odometry", &Qos::reliable(10))
        .unwrap();
    let mut features = bus
        .subscriber::<BevFeature>("/v2x/bev_features", &Qos::reliable(100))
        .unwrap();
    let tf = bus
        .publisher::<TFMessage>("/tf_static", &Qos::transient_local())
        .unwrap();
    let spin = |node: &mut AgentNode<'_>| node.spin_once(Duration::ZERO).unwrap();

    // Before /tf_static: dropped.
    odom.publish(&odometry(&a, T0, 0)).unwrap();
    clouds.publish(&cloud("cav1", T0, 0)).unwrap();
    assert_eq!(spin(&mut node), 0);
    assert_eq!(node.drops().count("no_tf_static"), 1);
    tf.publish(&tf_static(std::slice::from_ref(&a))).unwrap();

    // A cloud without a z field, then one of NaNs only: the grid point stays open.
    let mut no_z = cloud("cav1", T0 + 1, 0);
    no_z.fields.retain(|f| f.name != "z");
    clouds.publish(&no_z).unwrap();
    let mut nans = cloud("cav1", T0 + 2, 0);
    let nan = f32::NAN.to_le_bytes();
    let step = nans.point_step as usize;
    for p in nans.data.chunks_mut(step) {
        p[0..4].copy_from_slice(&nan);
    }
    clouds.publish(&nans).unwrap();
    assert_eq!(spin(&mut node), 0);
    assert_eq!(node.drops().count("malformed_cloud"), 1);
    assert_eq!(node.drops().count("no_finite_points"), 1);

    // A cloud 300 ms after the last odometry (none closer comes): no odometry.
    clouds.publish(&cloud("cav1", T0 + 300_000_000, 0)).unwrap();
    spin(&mut node);
    // ... decided when the next cloud arrives: with odometry this time.
    odom.publish(&odometry(&a, T0 + 500_000_000, 1)).unwrap();
    clouds.publish(&cloud("cav1", T0 + 500_000_000, 1)).unwrap();
    assert_eq!(spin(&mut node), 1, "the step at 0.5 s");
    assert_eq!(node.drops().count("no_odometry"), 1);
    // Time going backwards a little: dropped; a lot (a bag loop): a reset, then steps.
    clouds.publish(&cloud("cav1", T0 + 400_000_000, 1)).unwrap();
    spin(&mut node);
    assert_eq!(node.drops().count("time_backwards"), 1);
    odom.publish(&odometry(&a, T0 - 5 * STEP, 1)).unwrap();
    clouds.publish(&cloud("cav1", T0 - 5 * STEP, 1)).unwrap();
    assert_eq!(spin(&mut node), 1, "stepped right after the jump back");
    assert_eq!(node.stats().resets, 1);
    // A CDR sample that is not a PointCloud2 at all.
    let raw = bus
        .publisher_raw(
            "/cav1/lidar/points",
            v2xpnp_msgs::TypeInfo::of::<PointCloud2>(),
            &Qos::reliable(5),
        )
        .unwrap();
    raw.publish_raw(&[0, 1, 0, 0, 9]).unwrap();
    spin(&mut node);
    assert_eq!(node.drops().count("malformed_cloud"), 2);
    // And it still steps.
    odom.publish(&odometry(&a, T0 - 4 * STEP, 2)).unwrap();
    clouds.publish(&cloud("cav1", T0 - 4 * STEP, 2)).unwrap();
    assert_eq!(spin(&mut node), 1);
    let mut n = 0;
    while let Some(f) = features.try_recv().unwrap() {
        assert!(feature::decode(&f.msg).is_ok());
        n += 1;
    }
    assert_eq!(n, 3);
    let _ = PointField::FLOAT32;
}
