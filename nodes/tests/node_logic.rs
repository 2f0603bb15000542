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
use v2xpnp_msgs::feature::{self, Communication};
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
use v2xpnp_nodes::agent::{CloudQos, PoseSource, StaticPose};
use v2xpnp_nodes::clock::ManualClock;
use v2xpnp_nodes::fusion::FusionNode;
use v2xpnp_nodes::fusion::{multi_step_slots, FusionNodeParams};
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
    cloud_in(&format!("{id}/lidar"), stamp, k, 1.0)
}

/// The same cloud in `frame`, intensities in [0, `full_scale`] (a driver's range).
fn cloud_in(frame: &str, stamp: i64, k: i64, full_scale: f32) -> PointCloud2 {
    let mut xyz = Vec::new();
    let mut intensity = Vec::new();
    for i in 0..3000 {
        let a = i as f32 * 0.0021 + k as f32 * 0.01;
        let r = 6.0 + (i % 37) as f32 * 0.9;
        xyz.push([r * a.cos(), r * a.sin(), -1.7 + (i % 11) as f32 * 0.15]);
        intensity.push((i % 100) as f32 / 100.0 * full_scale);
    }
    let points = Points {
        xyz_m: xyz,
        intensity: Some(intensity),
        ..Points::default()
    };
    write_points(&points, Header::new(Time::from_nanos(stamp), frame)).unwrap()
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
    /// Every step the same clouds and poses (those of step 0).
    frozen: bool,
}

impl<'r> World<'r> {
    fn new(rt: &'r Runtime, agents: &[Agent], ego: &Agent, fusion: FusionNodeParams) -> Self {
        Self::with_agent_params(rt, agents, ego, fusion, agent_params)
    }

    /// As [`World::new`], each agent node with `params(agent)`.
    fn with_agent_params(
        rt: &'r Runtime,
        agents: &[Agent],
        ego: &Agent,
        fusion: FusionNodeParams,
        params: impl Fn(&Agent) -> AgentNodeParams,
    ) -> Self {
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
                    params(a),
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
            frozen: false,
        }
    }

    /// Every agent's odometry and cloud of step k (a cloud every 0.1 s between
    /// steps too), then every agent node, then the fusion node.
    fn step(&mut self, k: i64) -> usize {
        for sub in 0..5 {
            let stamp = T0 + k * STEP + sub * 100_000_000;
            self.clock.set(stamp);
            for i in &self.inputs {
                let kk = if self.frozen { 0 } else { k * 5 + sub };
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
fn object_ids_are_stable_while_the_scene_stays_the_same() {
    // The untrained network's boxes (its trajectories are noise, 5-25 m per step:
    // the tracker's last-position match keeps these ids).
    let rt = runtime();
    // Nothing moves: once the history is full, every step sees the same scene.
    let agents = vec![
        cav("cav1", 1, 0.0, 0.0, 0.0),
        cav("cav2", 2, 20.0, 5.0, 0.0),
        rsu("rsu1", -1, 10.0, -15.0),
    ];
    let mut w = World::new(
        &rt,
        &agents,
        &agents[0],
        fusion_params(&agents[0], CollaborationMode::Vc),
    );
    w.frozen = true;
    for k in 0..6 {
        w.step(k);
    }
    let objects = World::all(&mut w.objects);
    assert_eq!(objects.len(), 6);
    let ids = |o: &PredictedObjects| -> Vec<[u8; 16]> {
        o.objects.iter().map(|x| x.object_id.uuid).collect()
    };
    let (a, b) = (&objects[4], &objects[5]);
    assert!(
        !a.objects.is_empty(),
        "the untrained network detects something"
    );
    assert_eq!(a.objects.len(), b.objects.len());
    for (x, y) in a.objects.iter().zip(&b.objects) {
        assert_eq!(
            x.kinematics.initial_pose_with_covariance.pose,
            y.kinematics.initial_pose_with_covariance.pose,
            "the same scene, the same boxes"
        );
    }
    assert_eq!(ids(a), ids(b), "the same objects keep their ids");
    let mut unique = ids(b);
    unique.sort_unstable();
    unique.dedup();
    assert_eq!(unique.len(), b.objects.len(), "one id per object");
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
    stale.frame_stamps = vec![stale.header.stamp.clone()];
    tap.publish(&stale).unwrap();
    // A fourth whose payload is cut short: decode fails.
    let mut corrupt = rsu_feature.clone();
    corrupt.agent_id = "rsu3".into();
    corrupt.agent_index = -3;
    corrupt.header.stamp = Time::from_nanos(T0 + 2 * STEP);
    corrupt.frame_stamps = vec![corrupt.header.stamp.clone()];
    corrupt.payload.truncate(corrupt.payload.len() / 2);
    tap.publish(&corrupt).unwrap();
    // And one from another encoder.
    let mut other = rsu_feature.clone();
    other.agent_id = "rsu4".into();
    other.agent_index = -4;
    other.header.stamp = Time::from_nanos(T0 + 2 * STEP);
    other.frame_stamps = vec![other.header.stamp.clone()];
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
    future.frame_stamps = vec![future.header.stamp.clone()];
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
    bad_ego.frame_stamps = vec![bad_ego.header.stamp.clone()];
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
    // (ego, mode, fused, dropped for the mode)
    let cases: [(usize, CollaborationMode, &[&str], &[&str]); 3] = [
        (0, CollaborationMode::V2v, &["cav2"], &["rsu1", "rsu2"]),
        (2, CollaborationMode::I2i, &["rsu2"], &["cav1", "cav2"]),
        (2, CollaborationMode::Ic, &["cav1", "cav2", "rsu2"], &[]),
    ];
    for (ego, mode, fused, dropped) in cases {
        let mut w = World::new(
            &rt,
            &agents,
            &agents[ego],
            fusion_params(&agents[ego], mode),
        );
        assert_eq!(w.step(0), 1, "{mode:?}");
        let r = w.fusion.last_report().unwrap();
        assert_eq!(r.fused, fused, "{mode:?}");
        let expected: Vec<(String, &str)> =
            dropped.iter().map(|a| (a.to_string(), "mode")).collect();
        assert_eq!(r.dropped, expected, "{mode:?}");
    }
}

#[test]
fn multi_step_agents_send_every_frame_and_the_fusion_node_refuses_the_other_kind() {
    let rt = runtime();
    let agents = vc_agents();
    let mut fusion = fusion_params(&agents[0], CollaborationMode::Vc);
    fusion.communication = Communication::MultiStep;
    // cav2 stays one-step: the multi-step fusion node drops it.
    let mut w = World::with_agent_params(&rt, &agents, &agents[0], fusion, |a| AgentNodeParams {
        communication: if a.id == "cav2" {
            Communication::OneStep
        } else {
            Communication::MultiStep
        },
        ..agent_params(a)
    });
    for k in 0..4 {
        assert_eq!(w.step(k), 1, "step {k}: one fusion output");
        let r = w.fusion.last_report().unwrap();
        assert_eq!(r.fused, ["rsu1"], "step {k}");
        assert_eq!(r.dropped, [("cav2".to_string(), "communication")]);
    }
    assert_eq!(w.fusion.drops().count("communication"), 4);
    assert_eq!(
        w.fusion.drops().counts().len(),
        1,
        "{}",
        w.fusion.drops().summary()
    );
    let features = World::all(&mut w.features);
    let (c, h, wd) = rt.link_shape();
    let cav1: Vec<&BevFeature> = features.iter().filter(|f| f.agent_id == "cav1").collect();
    // history_frames 3: the frames it has of its last three steps, oldest first.
    assert_eq!(
        cav1.iter().map(|f| f.frames).collect::<Vec<_>>(),
        [1, 2, 3, 3]
    );
    for (k, f) in cav1.iter().enumerate() {
        let k = k as i64;
        assert_eq!(f.communication, BevFeature::COMMUNICATION_MULTI_STEP);
        assert_eq!(f.history_frames, 3);
        let first = (k - 2).max(0);
        let stamps: Vec<i64> = f.frame_stamps.iter().map(|s| s.as_nanos()).collect();
        assert_eq!(
            stamps,
            (first..=k).map(|j| T0 + j * STEP).collect::<Vec<_>>()
        );
        // Each frame's model frame: cav1 moves 0.4 m per 0.1 s cloud (2 m a step).
        for (j, p) in (first..=k).zip(&f.frame_poses) {
            assert!((p.position.x - 2.0 * j as f64).abs() < 1e-9, "{p:?}");
            assert!((p.position.z - 1.9).abs() < 1e-9);
        }
        assert_eq!(f.frame_poses.last(), Some(&f.pose));
        let map = feature::decode(f).unwrap();
        assert_eq!(map.values.len() as i64, i64::from(f.frames) * c * h * wd);
    }
    // The frames are each one's own map: the newest frame's map of step 1 is the
    // oldest but one of step 2's (the same frame, the same bytes after f16).
    let map_of = |f: &BevFeature, i: usize| {
        let n = (c * h * wd) as usize;
        feature::decode(f).unwrap().values[i * n..(i + 1) * n].to_vec()
    };
    assert_eq!(map_of(cav1[1], 1), map_of(cav1[2], 1));
    assert_ne!(map_of(cav1[2], 1), map_of(cav1[2], 2));
    for f in features.iter().filter(|f| f.agent_id == "cav2") {
        assert_eq!(f.communication, BevFeature::COMMUNICATION_ONE_STEP);
        assert_eq!(f.frames, 1);
    }

    // A one-step fusion node skips every step of a multi-step ego.
    let mut w = World::with_agent_params(
        &rt,
        &agents,
        &agents[0],
        fusion_params(&agents[0], CollaborationMode::Vc),
        |a| AgentNodeParams {
            communication: Communication::MultiStep,
            ..agent_params(a)
        },
    );
    for k in 0..2 {
        assert_eq!(w.step(k), 0, "step {k}: nothing fused");
    }
    assert_eq!(w.fusion.flush(), 0, "the last step too");
    assert_eq!(w.fusion.drops().count("communication"), 2);
    assert!(World::all(&mut w.objects).is_empty());
}

#[test]
fn multi_step_frames_go_into_the_history_slots_by_age() {
    const P: i64 = 500_000_000;
    let t = T0 + 10 * P;
    // The model's T = 5 slots, 0.5 s apart: slot 4 is the newest frame.
    assert_eq!(
        multi_step_slots(&[t - 2 * P, t - P, t], 5, P),
        Ok(vec![2, 3, 4])
    );
    assert_eq!(
        multi_step_slots(&[t - 4 * P, t], 5, P),
        Ok(vec![0, 4]),
        "a gap"
    );
    assert_eq!(multi_step_slots(&[t], 5, P), Ok(vec![4]));
    // Up to a quarter period of jitter is the same step.
    assert_eq!(
        multi_step_slots(&[t - 2 * P + P / 4, t - P - P / 4, t], 5, P),
        Ok(vec![2, 3, 4])
    );
    for (stamps, why) in [
        (vec![t - 5 * P, t], "older than the T steps"),
        (vec![t - P / 2, t], "half-way between two steps"),
        (vec![t - P / 5, t], "in the newest frame's step"),
    ] {
        assert!(
            multi_step_slots(&stamps, 5, P).is_err(),
            "{why}: {stamps:?}"
        );
    }
    assert!(multi_step_slots(&[], 5, P).is_err());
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

    // A step cloud without a z field, then one of NaNs only: each skips its step.
    let mut no_z = cloud("cav1", T0 + STEP, 0);
    no_z.fields.retain(|f| f.name != "z");
    clouds.publish(&no_z).unwrap();
    let mut nans = cloud("cav1", T0 + 2 * STEP, 0);
    let nan = f32::NAN.to_le_bytes();
    let step = nans.point_step as usize;
    for p in nans.data.chunks_mut(step) {
        p[0..4].copy_from_slice(&nan);
    }
    clouds.publish(&nans).unwrap();
    assert_eq!(spin(&mut node), 0);
    assert_eq!(node.drops().count("malformed_cloud"), 1);
    assert_eq!(node.drops().count("no_finite_points"), 1);

    // A step cloud 300 ms after the last odometry (none closer comes): no odometry.
    clouds.publish(&cloud("cav1", T0 + 3 * STEP, 0)).unwrap();
    spin(&mut node);
    // ... decided when the next cloud arrives, at the next grid point: with
    // odometry this time.
    // (Odometry 2 s after the last: held until the next one confirms the jump.)
    odom.publish(&odometry(&a, T0 + 4 * STEP - 1, 1)).unwrap();
    odom.publish(&odometry(&a, T0 + 4 * STEP, 1)).unwrap();
    clouds.publish(&cloud("cav1", T0 + 4 * STEP, 1)).unwrap();
    assert_eq!(spin(&mut node), 1, "the step at 2 s");
    assert_eq!(node.drops().count("no_odometry"), 1);
    assert_eq!(node.stats().skipped, 4, "0, 0.5, 1 and 1.5 s");
    // Time going backwards a little: dropped; a lot (a bag loop): held until the next
    // cloud confirms it, then a reset, then steps.
    clouds
        .publish(&cloud("cav1", T0 + 4 * STEP - 1, 1))
        .unwrap();
    spin(&mut node);
    assert_eq!(node.drops().count("time_backwards"), 1);
    odom.publish(&odometry(&a, T0 - 5 * STEP - 1, 1)).unwrap();
    clouds
        .publish(&cloud("cav1", T0 - 5 * STEP - 1, 1))
        .unwrap();
    assert_eq!(spin(&mut node), 0, "one cloud 4.5 s back is held");
    assert_eq!(
        node.drops().count("time_jump"),
        3,
        "the cloud and two odometry"
    );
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

fn transform(
    parent: &str,
    child: &str,
    stamp: i64,
    iso: &nalgebra::Isometry3<f64>,
) -> TransformStamped {
    TransformStamped {
        header: Header::new(Time::from_nanos(stamp), parent),
        child_frame_id: child.into(),
        transform: v2xpnp_vocab::geometry::transform_of_iso(iso),
    }
}

fn tilted(x: f64, y: f64, z: f64, roll: f64, pitch: f64, yaw: f64) -> nalgebra::Isometry3<f64> {
    v2xpnp_vocab::tf::iso_of_xyz_rpy([x, y, z], [roll, pitch, yaw]).unwrap()
}

/// One agent node on its own bus with the inputs' publishers.
struct Solo<'r> {
    node: AgentNode<'r>,
    clouds: TypedPublisher<PointCloud2>,
    tf: TypedPublisher<TFMessage>,
    tf_static: TypedPublisher<TFMessage>,
    features: TypedSubscriber<BevFeature>,
    states: TypedSubscriber<AgentState>,
    _bus: InprocTransport,
}

impl<'r> Solo<'r> {
    fn new(rt: &'r Runtime, p: AgentNodeParams) -> Self {
        let bus = InprocTransport::new();
        let tf_static = bus
            .publisher::<TFMessage>("/tf_static", &Qos::transient_local())
            .unwrap();
        let tf = bus
            .publisher::<TFMessage>("/tf", &Qos::reliable(100))
            .unwrap();
        let clouds = bus
            .publisher::<PointCloud2>(&p.points_topic, &Qos::sensor_data())
            .unwrap();
        let features = bus
            .subscriber::<BevFeature>("/v2x/bev_features", &Qos::reliable(100))
            .unwrap();
        let states = bus
            .subscriber::<AgentState>("/v2x/agent_states", &Qos::reliable(100))
            .unwrap();
        let name = format!("/{}/agent_node", p.agent_id);
        let node = AgentNode::new(&name, p, rt, &bus, Box::new(ManualClock::new())).unwrap();
        Self {
            node,
            clouds,
            tf,
            tf_static,
            features,
            states,
            _bus: bus,
        }
    }

    fn spin(&mut self) -> usize {
        self.node.spin_once(Duration::ZERO).unwrap()
    }
}

/// An RSU as deployed: a surveyed pose, no odometry, a driver publishing in its own
/// frame (`os_sensor`, two /tf_static edges below `base_link`), 8-bit intensities.
fn rsu_static_params() -> AgentNodeParams {
    AgentNodeParams {
        agent_id: "rsu1".into(),
        agent_type: AgentType::Rsu,
        agent_index: -1,
        points_topic: "/rsu1/points".into(),
        pose_source: PoseSource::Static,
        static_pose: StaticPose {
            x: 10.0,
            y: -15.0,
            z: 0.5,
            yaw: 0.3,
            ..StaticPose::default()
        },
        base_frame: "base_link".into(),
        points_qos: CloudQos::SensorData,
        intensity_max: 255.0,
        history_frames: 2,
        ..AgentNodeParams::default()
    }
}

fn base_from_mount() -> nalgebra::Isometry3<f64> {
    tilted(0.2, 0.0, 4.8, 0.0, 0.05, 0.0)
}

fn mount_from_sensor() -> nalgebra::Isometry3<f64> {
    tilted(0.0, 0.1, 0.2, 0.0, 0.0, std::f64::consts::FRAC_PI_2)
}

fn values(f: &BevFeature) -> Vec<f32> {
    feature::decode(f).unwrap().values
}

fn max_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Runs two steps of the static RSU with clouds in `frame` whose intensities span
/// [0, `full_scale`]; returns its features and states.
fn run_static_rsu(
    rt: &Runtime,
    p: AgentNodeParams,
    statics: Vec<TransformStamped>,
    frame: &str,
    full_scale: f32,
) -> (Vec<BevFeature>, Vec<AgentState>, String) {
    let mut s = Solo::new(rt, p);
    s.tf_static
        .publish(&TFMessage {
            transforms: statics,
        })
        .unwrap();
    for k in 0..2 {
        let stamp = T0 + k * STEP;
        s.clouds
            .publish(&cloud_in(frame, stamp, k, full_scale))
            .unwrap();
        assert_eq!(s.spin(), 1, "step {k}: a static pose needs no wait");
    }
    let drops = s.node.drops().summary();
    (
        World::all(&mut s.features),
        World::all(&mut s.states),
        drops,
    )
}

#[test]
fn a_static_rsu_without_odometry_steps_on_a_driver_frame_via_tf_static() {
    let rt = runtime();
    let chain = vec![
        transform("base_link", "os_mount", T0, &base_from_mount()),
        transform("os_mount", "os_sensor", T0, &mount_from_sensor()),
    ];
    let (features, states, drops) =
        run_static_rsu(&rt, rsu_static_params(), chain.clone(), "os_sensor", 255.0);
    assert!(drops.is_empty(), "{drops}");
    assert_eq!(features.len(), 2);
    for f in &features {
        assert_eq!(f.agent_id, "rsu1");
        assert_eq!(f.header.frame_id, "base_link");
        assert_eq!(f.agent_type, BevFeature::AGENT_RSU);
        // The model frame: the surveyed pose, raised by 1.9 m.
        assert!((f.pose.position.x - 10.0).abs() < 1e-9);
        assert!((f.pose.position.y + 15.0).abs() < 1e-9);
        assert!((f.pose.position.z - 2.4).abs() < 1e-9);
        assert!((f.pose.orientation.yaw() - 0.3).abs() < 1e-9);
    }
    // The AgentState is the sensor's pose in map, through both /tf_static edges.
    let map_from_base = tilted(10.0, -15.0, 0.5, 0.0, 0.0, 0.3);
    let want = map_from_base * base_from_mount() * mount_from_sensor();
    let got = v2xpnp_vocab::geometry::iso_of_pose(&states[0].pose).unwrap();
    assert!((got.to_homogeneous() - want.to_homogeneous()).norm() < 1e-9);
    assert_eq!(
        states[0].twist,
        Default::default(),
        "a static agent stands still"
    );

    // The same clouds already in a frame one /tf_static edge below base_link, with
    // intensities in [0, 1]: the same features (the chain and the scaling are exact
    // up to float rounding).
    let direct = vec![transform(
        "base_link",
        "rsu1/lidar",
        T0,
        &(base_from_mount() * mount_from_sensor()),
    )];
    let reference = AgentNodeParams {
        intensity_max: 1.0,
        ..rsu_static_params()
    };
    let (same, _, _) = run_static_rsu(&rt, reference.clone(), direct.clone(), "rsu1/lidar", 1.0);
    for (a, b) in features.iter().zip(&same) {
        let d = max_diff(&values(a), &values(b));
        assert!(d < 1e-3, "features differ by {d}");
    }
    // Unscaled 8-bit intensities change the features: the parameter matters.
    let (unscaled, _, _) = run_static_rsu(&rt, reference, direct, "rsu1/lidar", 255.0);
    let d = max_diff(&values(&features[1]), &values(&unscaled[1]));
    assert!(
        d > 1e-2,
        "unscaled intensities gave the same features ({d})"
    );
}

#[test]
fn a_cloud_in_an_unknown_frame_is_dropped_with_a_reason_and_later_ones_step() {
    let rt = runtime();
    let mut s = Solo::new(&rt, rsu_static_params());
    s.tf_static
        .publish(&TFMessage {
            transforms: vec![
                transform("base_link", "os_mount", T0, &base_from_mount()),
                transform("os_mount", "os_sensor", T0, &mount_from_sensor()),
                // Another tree: known, but not connected to base_link.
                transform("other_base", "velodyne", T0, &base_from_mount()),
            ],
        })
        .unwrap();
    s.clouds.publish(&cloud_in("hesai", T0, 0, 255.0)).unwrap();
    assert_eq!(s.spin(), 0);
    assert_eq!(s.node.drops().count("no_tf_static"), 1);
    s.clouds
        .publish(&cloud_in("velodyne", T0 + STEP, 0, 255.0))
        .unwrap();
    assert_eq!(s.spin(), 0);
    assert_eq!(s.node.drops().count("no_tf_static"), 2);
    // A good cloud right after a bad step cloud belongs to no step.
    s.clouds
        .publish(&cloud_in("os_sensor", T0 + STEP + 1, 0, 255.0))
        .unwrap();
    assert_eq!(s.spin(), 0, "the bad cloud's step is skipped");
    s.clouds
        .publish(&cloud_in("os_sensor", T0 + 2 * STEP, 0, 255.0))
        .unwrap();
    assert_eq!(s.spin(), 1, "the next grid point steps");
    assert_eq!(s.node.drops().summary(), "no_tf_static=2");
    assert_eq!(s.node.stats().skipped, 2);
    let f = World::all(&mut s.features);
    assert_eq!(f.len(), 1);
    assert_eq!(f[0].header.stamp.as_nanos(), T0 + 2 * STEP);
}

fn cav_tf_params(timeout_secs: f64) -> AgentNodeParams {
    AgentNodeParams {
        agent_id: "cav1".into(),
        agent_index: 1,
        points_topic: "/sensing/lidar/top/pointcloud".into(),
        pose_source: PoseSource::Tf,
        base_frame: "base_link".into(),
        tf_timeout_secs: timeout_secs,
        history_frames: 2,
        ..AgentNodeParams::default()
    }
}

/// `map -> odom` fixed, `odom -> base_link` moving at 8 m/s along x with yaw 0.2.
fn odom_to_base(stamp: i64) -> TFMessage {
    let x = 8.0 * (stamp - T0) as f64 * 1e-9;
    TFMessage {
        transforms: vec![transform(
            "odom",
            "base_link",
            stamp,
            &tilted(x, 0.0, 0.0, 0.0, 0.0, 0.2),
        )],
    }
}

/// The statics of the `tf` pose source tests: the lidar 1.9 m above base_link,
/// `odom` at (100, 50) in `map`.
fn publish_tf_statics(s: &mut Solo<'_>) {
    s.tf_static
        .publish(&TFMessage {
            transforms: vec![
                transform(
                    "base_link",
                    "velodyne_top",
                    T0,
                    &tilted(1.0, 0.0, 1.9, 0.0, 0.0, 0.0),
                ),
                transform("map", "odom", T0, &tilted(100.0, 50.0, 0.0, 0.0, 0.0, 0.0)),
            ],
        })
        .unwrap();
}

#[test]
fn an_agent_with_pose_source_tf_interpolates_map_to_base_link() {
    let rt = runtime();
    // A timeout no test machine reaches: waiting is decided by the samples only.
    let mut s = Solo::new(&rt, cav_tf_params(600.0));
    publish_tf_statics(&mut s);
    let ms = 1_000_000;
    s.tf.publish(&odom_to_base(T0 - 150 * ms)).unwrap();
    s.tf.publish(&odom_to_base(T0 - 50 * ms)).unwrap();
    // The cloud at T0 has a sample before it only: it waits.
    s.clouds
        .publish(&cloud_in("velodyne_top", T0, 0, 1.0))
        .unwrap();
    assert_eq!(s.spin(), 0, "waits for a sample at or after the stamp");
    s.tf.publish(&odom_to_base(T0 + 50 * ms)).unwrap();
    assert_eq!(s.spin(), 1);
    let f = World::all(&mut s.features);
    assert_eq!(f.len(), 1);
    // Interpolated at T0: odom x 0 -> map x 100.
    assert!(
        (f[0].pose.position.x - 100.0).abs() < 1e-9,
        "{:?}",
        f[0].pose
    );
    assert!((f[0].pose.position.y - 50.0).abs() < 1e-9);
    assert!((f[0].pose.position.z - 1.9).abs() < 1e-9);
    assert!((f[0].pose.orientation.yaw() - 0.2).abs() < 1e-9);
    assert_eq!(f[0].header.frame_id, "base_link");
    let st = World::all(&mut s.states);
    assert!(
        (st[0].twist.linear.x - 8.0 * 0.2f64.cos()).abs() < 1e-6,
        "{:?}",
        st[0].twist
    );
    assert!((st[0].twist.linear.y + 8.0 * 0.2f64.sin()).abs() < 1e-6);
    assert!(
        s.node.drops().counts().is_empty(),
        "{}",
        s.node.drops().summary()
    );

    // Next step: the samples around it already arrived.
    for k in 1..=3 {
        s.tf.publish(&odom_to_base(T0 + STEP + (2 * k - 3) * 50 * ms))
            .unwrap();
    }
    s.clouds
        .publish(&cloud_in("velodyne_top", T0 + STEP, 1, 1.0))
        .unwrap();
    assert_eq!(s.spin(), 1);
    let f = World::all(&mut s.features);
    assert!(
        (f[0].pose.position.x - 104.0).abs() < 1e-9,
        "{:?}",
        f[0].pose
    );
}

#[test]
fn without_a_transform_near_the_stamp_the_tf_timeout_drops_the_cloud_with_a_reason() {
    let rt = runtime();
    let mut s = Solo::new(&rt, cav_tf_params(0.0));
    publish_tf_statics(&mut s);
    // No map -> base_link at all.
    s.clouds
        .publish(&cloud_in("velodyne_top", T0, 0, 1.0))
        .unwrap();
    assert_eq!(s.spin(), 0);
    assert_eq!(s.node.drops().count("no_tf"), 1);
    // The newest sample 300 ms before the stamp: nothing brackets it.
    s.tf.publish(&odom_to_base(T0 + STEP - 300_000_000))
        .unwrap();
    s.clouds
        .publish(&cloud_in("velodyne_top", T0 + STEP, 1, 1.0))
        .unwrap();
    assert_eq!(s.spin(), 0);
    assert_eq!(s.node.drops().count("no_tf"), 2);
    // A sample at the stamp: the node goes on.
    s.tf.publish(&odom_to_base(T0 + 2 * STEP)).unwrap();
    s.clouds
        .publish(&cloud_in("velodyne_top", T0 + 2 * STEP, 2, 1.0))
        .unwrap();
    assert_eq!(s.spin(), 1);
    assert_eq!(s.node.drops().summary(), "no_tf=2");
}

/// One input of an agent at a 0.1 s tick.
enum Input {
    Cloud(PointCloud2),
    Odom(Box<Odometry>),
    Tf(TFMessage),
    /// CDR bytes on the cloud topic that are no PointCloud2.
    RawCloud(Vec<u8>),
}

/// The agent of issue 14's grid checks: cav1 moving at 0.8 m/s, odometry and a cloud
/// every 0.1 s for 8 steps, each tick's inputs through `tamper(stamp, inputs)`.
/// Returns the features, the drops and the counters.
fn run_tampered(
    rt: &Runtime,
    tamper: &dyn Fn(i64, &mut Vec<Input>),
) -> (Vec<BevFeature>, String, v2xpnp_nodes::agent::AgentStats) {
    let a = cav("cav1", 1, 0.0, 0.0, 0.4);
    let bus = InprocTransport::new();
    let tf_static_pub = bus
        .publisher::<TFMessage>("/tf_static", &Qos::transient_local())
        .unwrap();
    tf_static_pub
        .publish(&tf_static(std::slice::from_ref(&a)))
        .unwrap();
    let tf = bus
        .publisher::<TFMessage>("/tf", &Qos::reliable(100))
        .unwrap();
    let clouds = bus
        .publisher::<PointCloud2>("/cav1/lidar/points", &Qos::reliable(5))
        .unwrap();
    let raw = bus
        .publisher_raw(
            "/cav1/lidar/points",
            v2xpnp_msgs::TypeInfo::of::<PointCloud2>(),
            &Qos::reliable(5),
        )
        .unwrap();
    let odom = bus
        .publisher::<Odometry>("/cav1/localization/odometry", &Qos::reliable(10))
        .unwrap();
    let mut features = bus
        .subscriber::<BevFeature>("/v2x/bev_features", &Qos::reliable(100))
        .unwrap();
    let clock = ManualClock::new();
    let mut node = AgentNode::new(
        "/cav1/agent_node",
        agent_params(&a),
        rt,
        &bus,
        Box::new(clock.clone()),
    )
    .unwrap();
    for tick in 0..40 {
        let stamp = T0 + tick * 100_000_000;
        clock.set(stamp);
        let mut inputs = vec![
            Input::Odom(Box::new(odometry(&a, stamp, tick))),
            Input::Cloud(cloud("cav1", stamp, tick)),
        ];
        tamper(stamp, &mut inputs);
        for i in inputs {
            match i {
                Input::Cloud(c) => clouds.publish(&c).unwrap(),
                Input::Odom(o) => odom.publish(&o).unwrap(),
                Input::Tf(t) => tf.publish(&t).unwrap(),
                Input::RawCloud(b) => raw.publish_raw(&b).unwrap(),
            }
            node.spin_once(Duration::ZERO).unwrap();
        }
    }
    (
        World::all(&mut features),
        node.drops().summary(),
        node.stats(),
    )
}

/// Issue 14 item 2: one bad input at the step at 1.5 s skips at most that step,
/// with its reason counted, and every other step comes at the same grid stamp as in
/// a clean run; steps whose history (3 frames) does not hold the bad one carry the
/// clean run's feature.
#[test]
fn one_bad_input_skips_at_most_its_step_and_the_grid_holds() {
    let rt = runtime();
    let (clean, drops, stats) = run_tampered(&rt, &|_, _| {});
    assert_eq!(drops, "", "the clean run drops nothing");
    assert_eq!((stats.steps, stats.skipped), (8, 0));
    let grid: Vec<i64> = (0..8).map(|k| T0 + k * STEP).collect();
    let stamps =
        |f: &[BevFeature]| -> Vec<i64> { f.iter().map(|f| f.header.stamp.as_nanos()).collect() };
    assert_eq!(stamps(&clean), grid);

    const BAD: i64 = T0 + 3 * STEP;
    const HOUR: i64 = 3_600_000_000_000;
    let cloud_at = |i: &mut Vec<Input>, f: &dyn Fn(&mut PointCloud2)| {
        for x in i.iter_mut() {
            if let Input::Cloud(c) = x {
                f(c);
            }
        }
    };
    let odom_at = |i: &mut Vec<Input>, f: &dyn Fn(&mut Odometry)| {
        for x in i.iter_mut() {
            if let Input::Odom(o) = x {
                f(o);
            }
        }
    };
    let no_z = |c: &mut PointCloud2| c.fields.retain(|f| f.name != "z");
    let all_nan = |c: &mut PointCloud2| {
        let step = c.point_step as usize;
        for p in c.data.chunks_mut(step) {
            p[0..4].copy_from_slice(&f32::NAN.to_le_bytes());
        }
    };
    let far_point = |c: &mut PointCloud2| {
        c.data[0..4].copy_from_slice(&3e38f32.to_le_bytes());
    };
    let mount = |x: f64| TFMessage {
        transforms: vec![transform(
            "cav1/base_link",
            "cav1/lidar",
            BAD,
            &nalgebra::Isometry3::translation(x, 0.0, 1.9),
        )],
    };
    // (case, tamper at BAD's tick, drops, the step at BAD skipped); a far point
    // replaces a real one, so the steps with BAD's frame differ (finite).
    type Case<'a> = (&'a str, Box<dyn Fn(&mut Vec<Input>) + 'a>, &'a str, bool);
    let changes_the_cloud = "a point 3e38 m away in the step cloud";
    let cases: Vec<Case<'_>> = vec![
        (
            "a step cloud without z",
            Box::new(|i| cloud_at(i, &no_z)),
            "malformed_cloud=1",
            true,
        ),
        (
            "a step cloud of NaNs",
            Box::new(|i| cloud_at(i, &all_nan)),
            "no_finite_points=1",
            true,
        ),
        (
            "no step cloud",
            Box::new(|i| i.retain(|x| !matches!(x, Input::Cloud(_)))),
            "no_step_cloud=1",
            true,
        ),
        (
            "CDR bytes that are no cloud",
            Box::new(|i| {
                i.retain(|x| !matches!(x, Input::Cloud(_)));
                i.push(Input::RawCloud(vec![0, 1, 0, 0, 9]));
            }),
            "malformed_cloud=1, no_step_cloud=1",
            true,
        ),
        (
            "a step cloud in an unknown frame",
            Box::new(|i| cloud_at(i, &|c| c.header.frame_id = "velodyne".into())),
            "no_tf_static=1",
            true,
        ),
        (
            "a step cloud stamped an hour ahead",
            Box::new(|i| cloud_at(i, &|c| c.header.stamp = Time::from_nanos(BAD + HOUR))),
            "no_step_cloud=1, time_jump=1",
            true,
        ),
        (
            "one more cloud stamped an hour ahead",
            Box::new(|i| i.push(Input::Cloud(cloud("cav1", BAD + HOUR, 0)))),
            "time_jump=1",
            false,
        ),
        (
            "one more cloud stamped an hour back",
            Box::new(|i| i.insert(0, Input::Cloud(cloud("cav1", BAD - HOUR, 0)))),
            "time_jump=1",
            false,
        ),
        (
            "a point 3e38 m away in the step cloud",
            Box::new(|i| cloud_at(i, &far_point)),
            "",
            false,
        ),
        (
            "a non-finite odometry at the step",
            Box::new(|i| odom_at(i, &|o| o.pose.pose.position.x = f64::NAN)),
            "bad_odometry=1",
            false,
        ),
        (
            "the step's odometry in another frame",
            Box::new(|i| odom_at(i, &|o| o.child_frame_id = "cav2/base_link".into())),
            "wrong_frame=1",
            false,
        ),
        (
            "the step's odometry in another world frame",
            Box::new(|i| odom_at(i, &|o| o.header.frame_id = "odom".into())),
            "wrong_frame=1",
            false,
        ),
        (
            "one more odometry stamped an hour ahead",
            Box::new(|i| {
                let mut o = odometry(&cav("cav1", 1, 0.0, 0.0, 0.4), BAD + HOUR, 0);
                o.pose.pose.position.x = 1e6;
                i.insert(0, Input::Odom(Box::new(o)));
            }),
            "time_jump=1",
            false,
        ),
        (
            "one more odometry stamped an hour back",
            Box::new(|i| {
                let o = odometry(&cav("cav1", 1, 0.0, 0.0, 0.4), BAD - HOUR, 0);
                i.insert(1, Input::Odom(Box::new(o)));
            }),
            "time_jump=1",
            false,
        ),
        (
            "/tf onto the lidar frame /tf_static fixes",
            Box::new(|i| i.insert(0, Input::Tf(mount(3.0)))),
            "wrong_frame=1",
            false,
        ),
    ];
    for (case, tamper, want_drops, skipped) in cases {
        let (got, drops, stats) = run_tampered(&rt, &|stamp, inputs| {
            if stamp == BAD {
                tamper(inputs)
            }
        });
        assert_eq!(drops, want_drops, "{case}");
        assert_eq!(stats.skipped, u64::from(skipped), "{case}");
        let want: Vec<i64> = grid
            .iter()
            .copied()
            .filter(|&t| !(skipped && t == BAD))
            .collect();
        assert_eq!(stamps(&got), want, "{case}: the grid holds");
        for f in &got {
            let t = f.header.stamp.as_nanos();
            let k = ((t - T0) / STEP) as usize;
            let v = values(f);
            assert!(v.iter().all(|x| x.is_finite()), "{case}: step {k}");
            // The steps whose 3 history slots miss the bad one are the clean run's
            // (the interpolated odometry of a bad one: to rounding).
            let touched =
                (skipped || case == changes_the_cloud) && (BAD..BAD + 3 * STEP).contains(&t);
            if !touched {
                let d = max_diff(&v, &values(&clean[k]));
                assert!(
                    d < 1e-4,
                    "{case}: step {k} differs from the clean run by {d}"
                );
            }
        }
    }
}

/// Issue 14 item 4: the fusion node watches its ego's own features as an input of
/// their own, the main one: when they stop while the peers' keep coming, its
/// `/diagnostics` is an `ERROR` naming them (looked at 6 s ahead of the wall clock,
/// when every input is silent: what the test checks is the naming and the count,
/// not how long).
#[test]
fn the_fusion_node_names_the_egos_own_features_when_they_stop() {
    use v2xpnp_msgs::diagnostic_msgs::DiagnosticStatus;
    let rt = runtime();
    let agents = vc_agents();
    let mut w = World::new(
        &rt,
        &agents,
        &agents[0],
        fusion_params(&agents[0], CollaborationMode::Vc),
    );
    for k in 0..2 {
        w.step(k);
    }
    // cav1's agent node stops; the peers go on.
    w.agents.remove(0);
    w.inputs.remove(0);
    for k in 2..4 {
        w.step(k);
    }
    let later =
        std::time::Instant::now() + v2xpnp_nodes::watch::SILENT_AFTER + Duration::from_secs(1);
    let s = w.fusion.publish_diagnostics_at(later);
    let ego = v2xpnp_nodes::fusion::ego_features_input("/v2x/bev_features", "cav1");
    assert_eq!(ego, "/v2x/bev_features from cav1");
    let value = |key: &str| {
        s.values
            .iter()
            .find(|kv| kv.key == key)
            .map(|kv| kv.value.clone())
            .unwrap_or_else(|| panic!("no {key} in {:?}", s.values))
    };
    assert_eq!(value(&format!("received:{ego}")), "2", "the ego's own only");
    assert_eq!(value("received:/v2x/bev_features"), "10", "2 x 3 + 2 x 2");
    assert_eq!(s.level, DiagnosticStatus::ERROR);
    assert!(
        s.message.contains(&format!("nothing on {ego} for ")),
        "{}",
        s.message
    );
    assert!(value("inputs_silent").contains(&ego));
}
