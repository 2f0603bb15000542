//! A simulated scenario as ROS 2 messages in an MCAP bag, with the topics of SPEC
//! section 3:
//!
//! | topic | type | rate |
//! |---|---|---|
//! | `/clock` | rosgraph_msgs/Clock | every frame (10 Hz) |
//! | `/tf_static` | tf2_msgs/TFMessage | once: `<agent>/base_link` -> `<agent>/lidar` |
//! | `/tf` | tf2_msgs/TFMessage | every frame: `map` -> `<agent>/base_link` (estimated) |
//! | `/<agent>/lidar/points` | sensor_msgs/PointCloud2 | every frame, frame `<agent>/lidar` |
//! | `/<agent>/localization/odometry` | nav_msgs/Odometry | every frame, `map` -> `<agent>/base_link` (estimated) |
//! | `/map/vector` | v2xpnp_msgs/VectorMap | once, transient-local |
//! | `/ground_truth/objects` | v2xpnp_msgs/GroundTruth | every frame, `map`, and on for the 3 s prediction horizon past the last sweep |
//!
//! The bag's metadata record [`METADATA_NAME`] holds the preset, seed, agents, ego and
//! the occlusion figure (issue 3): the mean fraction of ground-truth objects in the
//! ego's evaluation range that the ego does not see but another agent does.

use std::collections::BTreeMap;

use anyhow::{Context, Result};
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::geometry_msgs::{
    Point, PoseWithCovariance, TransformStamped, Twist, TwistWithCovariance, Vector3,
};
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{write_points, Points};
use v2xpnp_msgs::rosgraph_msgs::Clock;
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{GroundTruth, GroundTruthObject, Polyline, VectorMap};
use v2xpnp_ros::{topics, Qos};
use v2xpnp_rosbag::BagWriter;
use v2xpnp_sim::{
    frame_visibility, AgentFrame, AgentSpec, Frame, ObjectClass, ObjectState, OcclusionStats,
    Scenario, ScenarioConfig,
};
use v2xpnp_vocab::geometry::{pose_of_iso, transform_of_iso};

/// Name of the bag metadata record the simulator writes.
pub const METADATA_NAME: &str = "v2xpnp_sim";
/// The world frame.
pub const MAP_FRAME: &str = "map";

use crate::{lidar_topic, odometry_topic};

/// `<agent>/lidar`.
pub fn lidar_frame(agent: &str) -> String {
    format!("{agent}/lidar")
}

/// `<agent>/base_link`.
pub fn base_frame(agent: &str) -> String {
    format!("{agent}/base_link")
}

/// What a written scenario bag holds, for the summary line and the metadata.
#[derive(Debug, Clone)]
pub struct SimSummary {
    /// Frames written (10 Hz).
    pub frames: usize,
    /// Occlusion statistics over all frames, for the ego.
    pub occlusion: OcclusionStats,
    /// Mean number of ground-truth objects per frame (whole scene).
    pub mean_objects: f64,
    /// Mean points per cloud, per agent (in agent order).
    pub mean_points: Vec<f64>,
}

/// A ROS time of nanoseconds since the epoch (saturating).
pub fn stamp(ns: u64) -> Time {
    Time::from_nanos(i64::try_from(ns).unwrap_or(i64::MAX))
}

/// A `geometry_msgs/Vector3`.
pub fn vector3(v: &nalgebra::Vector3<f64>) -> Vector3 {
    Vector3 {
        x: v.x,
        y: v.y,
        z: v.z,
    }
}

/// The `GroundTruthObject` class code of a simulator class (what the bag writer
/// stores, the training stream uses and `v2xpnp_pipeline::scene::VEHICLE_CLASSES`
/// selects: one definition).
pub fn class_code(class: ObjectClass) -> u8 {
    match class {
        ObjectClass::Car => GroundTruthObject::CLASS_CAR,
        ObjectClass::Pedestrian => GroundTruthObject::CLASS_PEDESTRIAN,
        ObjectClass::Scooter => GroundTruthObject::CLASS_SCOOTER,
        ObjectClass::Motorcycle => GroundTruthObject::CLASS_MOTORCYCLE,
        ObjectClass::Bicycle => GroundTruthObject::CLASS_BICYCLE,
        ObjectClass::Truck => GroundTruthObject::CLASS_TRUCK,
        ObjectClass::Van => GroundTruthObject::CLASS_VAN,
        ObjectClass::ConcreteTruck => GroundTruthObject::CLASS_CONCRETE_TRUCK,
        ObjectClass::Bus => GroundTruthObject::CLASS_BUS,
        ObjectClass::RoadBarrier => GroundTruthObject::CLASS_BARRIER,
    }
}

/// The vector map message of a scenario, stamped at its first frame.
pub fn vector_map_msg(scenario: &Scenario, map_id: &str) -> VectorMap {
    let map = scenario.map();
    VectorMap {
        header: Header::new(stamp(scenario.stamp_ns(0)), MAP_FRAME),
        map_id: map_id.to_string(),
        polylines: map
            .polylines
            .iter()
            .map(|p| Polyline {
                id: p.id,
                lane_type: p.lane_type.code(),
                points: p
                    .points_m
                    .iter()
                    .map(|q| Point {
                        x: q.x,
                        y: q.y,
                        z: q.z,
                    })
                    .collect(),
            })
            .collect(),
    }
}

/// The static transforms `<agent>/base_link` -> `<agent>/lidar` of every agent.
pub fn tf_static_msg(scenario: &Scenario) -> TFMessage {
    let t0 = stamp(scenario.stamp_ns(0));
    TFMessage {
        transforms: scenario
            .agents()
            .iter()
            .map(|a| TransformStamped {
                header: Header::new(t0.clone(), base_frame(&a.name)),
                child_frame_id: lidar_frame(&a.name),
                transform: transform_of_iso(&a.base_from_lidar),
            })
            .collect(),
    }
}

/// The ground-truth message of one frame. `sweeps` are the agents' sweeps of that
/// frame (visibility per agent); `None` past the last recorded frame, where only the
/// futures are simulated.
pub fn ground_truth_msg(
    stamp_ns: u64,
    objects: &[ObjectState],
    sweeps: Option<&[AgentFrame]>,
    agents: &[AgentSpec],
) -> GroundTruth {
    let objects = objects
        .iter()
        .enumerate()
        .map(|(i, o)| {
            let mut seen_by = Vec::new();
            let mut seen_points = Vec::new();
            for a in sweeps.unwrap_or_default() {
                if a.sees.get(i).copied().unwrap_or(false) {
                    seen_by.push(agents[a.agent].name.clone());
                    seen_points.push(a.points_on_object.get(i).copied().unwrap_or(0));
                }
            }
            GroundTruthObject {
                id: o.id,
                object_class: class_code(o.class),
                pose: pose_of_iso(&o.pose()),
                dimensions: vector3(&o.size_m),
                velocity: vector3(&o.velocity_mps),
                is_static: o.is_static,
                seen_by,
                seen_points,
                agent_id: o.agent.map(|a| agents[a].name.clone()).unwrap_or_default(),
            }
        })
        .collect();
    GroundTruth {
        header: Header::new(stamp(stamp_ns), MAP_FRAME),
        objects,
    }
}

fn covariance(sigmas: [f64; 6]) -> [f64; 36] {
    let mut c = [0.0; 36];
    for (i, s) in sigmas.iter().enumerate() {
        c[i * 7] = s * s;
    }
    c
}

/// Messages of one agent in one frame: odometry, the `/tf` entry and the cloud.
fn agent_msgs(
    frame: &Frame,
    agent_index: usize,
    cfg: &ScenarioConfig,
    agents: &[AgentSpec],
    cloud: v2xpnp_sim::LidarCloud,
) -> Result<(Odometry, TransformStamped, PointCloud2)> {
    let af = &frame.agents[agent_index];
    let spec = &agents[af.agent];
    let t = stamp(frame.stamp_ns);
    let loc = &cfg.localization;
    let pose_sigma = [
        loc.position_sigma_m,
        loc.position_sigma_m,
        loc.height_sigma_m,
        loc.tilt_sigma_deg.to_radians(),
        loc.tilt_sigma_deg.to_radians(),
        loc.yaw_sigma_deg.to_radians(),
    ];
    let est = pose_of_iso(&af.pose.est_pose);
    let odom = Odometry {
        header: Header::new(t.clone(), MAP_FRAME),
        child_frame_id: base_frame(&spec.name),
        pose: PoseWithCovariance {
            pose: est.clone(),
            covariance: covariance(pose_sigma),
        },
        twist: TwistWithCovariance {
            twist: Twist {
                linear: vector3(&af.pose.twist.linear_mps),
                angular: vector3(&af.pose.twist.angular_radps),
            },
            covariance: covariance([0.1, 0.1, 0.1, 0.01, 0.01, 0.01]),
        },
    };
    let tf = TransformStamped {
        header: Header::new(t.clone(), MAP_FRAME),
        child_frame_id: base_frame(&spec.name),
        transform: transform_of_iso(&af.pose.est_pose),
    };
    let points = Points {
        xyz_m: cloud.xyz_m,
        intensity: Some(cloud.intensity),
        ring: Some(cloud.ring),
        time_offset_secs: Some(cloud.time_offset_secs),
    };
    let pc = write_points(&points, Header::new(t, lidar_frame(&spec.name)))
        .with_context(|| format!("cloud of {} at frame {}", spec.name, frame.index))?;
    Ok((odom, tf, pc))
}

/// Declares every topic of a scenario bag on `writer`.
pub fn add_topics(writer: &mut BagWriter, agents: &[AgentSpec]) -> Result<()> {
    let names: Vec<&str> = agents.iter().map(|a| a.name.as_str()).collect();
    Ok(add_topics_for(writer, &names, true)?)
}

/// Declares the topics of a scenario bag for the agents `names` on `writer`, with
/// `/map/vector` when `with_map` (the dataset converter has no map).
pub fn add_topics_for(
    writer: &mut BagWriter,
    names: &[&str],
    with_map: bool,
) -> v2xpnp_rosbag::Result<()> {
    writer.add_topic::<Clock>(topics::CLOCK, &Qos::default())?;
    writer.add_topic::<TFMessage>(topics::TF_STATIC, &Qos::transient_local())?;
    writer.add_topic::<TFMessage>(topics::TF, &Qos::default())?;
    if with_map {
        writer.add_topic::<VectorMap>(topics::MAP, &Qos::transient_local())?;
    }
    writer.add_topic::<GroundTruth>(topics::GROUND_TRUTH, &Qos::reliable(10))?;
    for name in names {
        writer.add_topic::<Odometry>(&odometry_topic(name), &Qos::default())?;
        writer.add_topic::<PointCloud2>(&lidar_topic(name), &Qos::sensor_data())?;
    }
    Ok(())
}

/// Simulates every frame of `scenario` and writes it to `writer` (topics declared
/// here), calling `progress` after each frame. Frames are computed on a second thread
/// while the previous one is encoded and written.
pub fn write_scenario(
    scenario: &Scenario,
    preset: &str,
    writer: &mut BagWriter,
    progress: &mut dyn FnMut(usize),
) -> Result<SimSummary> {
    let agents = scenario.agents();
    let cfg = scenario.config();
    let ego = scenario.ego();
    add_topics(writer, agents)?;

    let t0 = scenario.stamp_ns(0);
    let map_id = format!("{preset}-seed{}", cfg.seed);
    writer.write(topics::MAP, t0, &vector_map_msg(scenario, &map_id))?;
    writer.write(topics::TF_STATIC, t0, &tf_static_msg(scenario))?;

    let mut occlusion = OcclusionStats::default();
    let mut objects_total = 0usize;
    let mut points_total = vec![0usize; agents.len()];
    let frame_count = scenario.frame_count();

    std::thread::scope(|s| -> Result<()> {
        let (tx, rx) = std::sync::mpsc::sync_channel::<Result<Frame, v2xpnp_sim::SimError>>(1);
        s.spawn(move || {
            for i in 0..frame_count {
                if tx.send(scenario.frame(i)).is_err() {
                    break;
                }
            }
        });
        for received in rx {
            let mut frame = received.context("simulating a frame")?;
            let t = frame.stamp_ns;
            occlusion.add(&frame_visibility(&frame, ego));
            objects_total += frame.objects.len();
            writer.write(topics::CLOCK, t, &Clock { clock: stamp(t) })?;
            writer.write(
                topics::GROUND_TRUTH,
                t,
                &ground_truth_msg(t, &frame.objects, Some(&frame.agents), agents),
            )?;
            let mut tf = TFMessage::default();
            let mut per_agent = Vec::with_capacity(frame.agents.len());
            for k in 0..frame.agents.len() {
                let cloud = std::mem::take(&mut frame.agents[k].cloud);
                points_total[frame.agents[k].agent] += cloud.len();
                let (odom, tfs, pc) = agent_msgs(&frame, k, cfg, agents, cloud)?;
                tf.transforms.push(tfs);
                per_agent.push((frame.agents[k].agent, odom, pc));
            }
            writer.write(topics::TF, t, &tf)?;
            for (a, odom, pc) in per_agent {
                let name = &agents[a].name;
                writer.write(&odometry_topic(name), t, &odom)?;
                writer.write(&lidar_topic(name), t, &pc)?;
            }
            progress(frame.index);
        }
        Ok(())
    })?;

    // Ground truth goes on past the last sweep for the prediction horizon, so every
    // recorded frame has its full future in the bag.
    for k in frame_count..scenario.trajectory_len() {
        if let Some(objects) = scenario.objects(k) {
            let t = scenario.stamp_ns(k);
            writer.write(
                topics::GROUND_TRUTH,
                t,
                &ground_truth_msg(t, objects, None, agents),
            )?;
        }
    }

    let frames = occlusion.frames;
    let summary = SimSummary {
        frames,
        mean_objects: objects_total as f64 / frames.max(1) as f64,
        mean_points: points_total
            .iter()
            .map(|&p| p as f64 / frames.max(1) as f64)
            .collect(),
        occlusion,
    };
    writer.write_metadata(METADATA_NAME, metadata(scenario, preset, &summary)?)?;
    Ok(summary)
}

fn metadata(scenario: &Scenario, preset: &str, s: &SimSummary) -> Result<BTreeMap<String, String>> {
    let cfg = scenario.config();
    let agents = scenario
        .agents()
        .iter()
        .map(|a| format!("{}:{}:{:?}", a.name, a.id, a.kind).to_lowercase())
        .collect::<Vec<_>>()
        .join(",");
    let mut m = BTreeMap::new();
    m.insert("preset".into(), preset.to_string());
    m.insert("seed".into(), cfg.seed.to_string());
    m.insert("duration_secs".into(), format!("{}", cfg.duration_secs));
    m.insert("frames".into(), s.frames.to_string());
    m.insert("ego".into(), scenario.agents()[scenario.ego()].name.clone());
    m.insert("agents".into(), agents);
    m.insert(
        "occlusion_fraction".into(),
        format!("{:.4}", s.occlusion.mean_occluded_fraction()),
    );
    m.insert(
        "mean_objects_in_eval_range".into(),
        format!("{:.2}", s.occlusion.mean_in_range()),
    );
    m.insert(
        "mean_objects_seen_by_ego".into(),
        format!("{:.2}", s.occlusion.mean_seen_by_ego()),
    );
    m.insert(
        "mean_objects_seen_only_by_others".into(),
        format!("{:.2}", s.occlusion.mean_only_by_others()),
    );
    m.insert(
        "mean_objects_in_scene".into(),
        format!("{:.2}", s.mean_objects),
    );
    m.insert("config_json".into(), serde_json::to_string(cfg)?);
    m.insert(
        "generator".into(),
        format!("v2xpnp-sim {}", env!("CARGO_PKG_VERSION")),
    );
    Ok(m)
}
