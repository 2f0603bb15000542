//! The agent node's logic (one per CAV and RSU): LiDAR sweeps and odometry in, one
//! compressed BEV feature per step out.
//!
//! - **Inputs**: `points_topic` (PointCloud2 in `<agent>/lidar`, any layout
//!   [`read_points`] reads), `odometry_topic` (`<agent>/base_link` in `map`),
//!   `/tf_static` (`<agent>/base_link` -> the cloud's frame, transient-local).
//! - **Steps** (`step_hz`, 2 Hz): aligned to cloud stamps on the grid of multiples of
//!   the step period (so that every agent steps at the same stamps): a cloud whose
//!   stamp is at least the next grid point minus [`TRIGGER_TOLERANCE`] of a period
//!   triggers a step; other clouds are only counted (not decoded). A step moves the
//!   cloud into the agent's model frame (`Pose2::model_frame(map_from_base)`, points
//!   through `map_from_base * base_from_lidar`, exactly as training does), encodes it
//!   ([`Runtime::encode_frame`]), keeps it in the [`History`], fuses the last
//!   `history_frames` slots a period apart (tolerance a quarter period) with
//!   [`Runtime::agent_feature`], and publishes an `AgentState` and then the
//!   `BevFeature` (F16, LZ4; one frame; pose = the model frame; frame
//!   `<agent>/base_link`; `model_id` from the runtime; `sequence` +1 per feature).
//! - **Odometry**: the pose at the cloud's stamp by the one lookup policy
//!   (`v2xpnp_vocab::pose_at`: interpolated between the messages around it, else the
//!   nearest within [`ODOMETRY_TOLERANCE_NS`]); a step cloud waits (without blocking) until an
//!   odometry message at or after its stamp or the next cloud arrives.
//! - **Drops** (counted by reason in [`AgentNode::drops`], logged rate-limited):
//!   `malformed_cloud`, `no_finite_points`, `no_tf_static`, `no_odometry`,
//!   `time_backwards`, `bad_odometry`, `bad_tf`, `inference`, `feature_encode`,
//!   `publish`. A cloud more than [`JUMP_BACK_NS`] older than the last one (a bag
//!   that loops, a restarted player), or `/clock` jumping back as much, clears the
//!   history and the step grid instead.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use v2xpnp_models::runtime::{History, Runtime};
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature::{self, Codec, Dtype, Shape};
use v2xpnp_msgs::geometry_msgs::Twist;
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{read_points, Points, ReadOptions};
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};
use v2xpnp_ros::params::{NodeConfig, ParamsError};
use v2xpnp_ros::{topics, Qos};
use v2xpnp_vocab::geometry::{iso_of_pose, iso_of_transform, pose_of_iso};
use v2xpnp_vocab::{points_to_model, pose_at, AgentType, Pose2, PoseLookup, POSE_TOLERANCE_NS};

use crate::clock::{Clock, JUMP_BACK_NS};
use crate::drops::Drops;
use crate::node::{check, check_agent, check_transport, drain, Result};
use crate::transport::{
    Transport, TransportError, TransportExt, TransportKind, TypedPublisher, TypedSubscriber,
};

/// Odometry farther than this from a cloud's stamp is not used for it (ns); between
/// two odometry messages the pose is interpolated (the one lookup policy,
/// `v2xpnp_vocab::pose_at`).
pub const ODOMETRY_TOLERANCE_NS: i64 = POSE_TOLERANCE_NS;

/// A cloud this fraction of a period before the next step's grid point triggers it.
pub const TRIGGER_TOLERANCE: f64 = 0.1;

/// Keep-last depth of the `points_qos: reliable` cloud subscription: 2 s of a 10 Hz
/// LiDAR. A step (inference) can take longer than the 0.5 s a depth of 5 holds on a
/// loaded machine, and the transport then dropped the next step's cloud; the clouds
/// between steps cost only their CDR copy (they are counted, not parsed).
/// (`sensor_data` keeps ROS 2's depth 5.)
pub const CLOUD_QUEUE_DEPTH: u32 = 20;

/// Odometry kept (ns before the newest).
const ODOMETRY_KEEP_NS: i64 = 2_000_000_000;

/// Resolves the topic parameters of an agent node in its namespace (remaps applied).
///
/// # Errors
///
/// An invalid topic name.
pub fn resolve_topics(cfg: &NodeConfig, p: &mut AgentNodeParams) -> Result<()> {
    for t in [
        &mut p.points_topic,
        &mut p.odometry_topic,
        &mut p.features_topic,
        &mut p.states_topic,
    ] {
        *t = cfg.resolve_topic(t)?;
    }
    Ok(())
}

/// Time spent in one step, for benches and logs.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct AgentStepTiming {
    /// The step's stamp (the cloud's), ns.
    pub stamp_ns: i64,
    /// Publisher's wall clock to this node taking the cloud (ns), where the transport
    /// carries the publish time.
    pub receive_ns: Option<u64>,
    /// Decoding the PointCloud2.
    pub parse: Duration,
    /// Moving the points, encoding the frame and fusing the history.
    pub inference: Duration,
    /// Quantizing and compressing the feature.
    pub serialize: Duration,
    /// Publishing the state and the feature.
    pub publish: Duration,
    /// Bytes of the BevFeature payload.
    pub payload_bytes: usize,
    /// This node's wall clock when the feature was published (ns since the epoch).
    pub published_wall_ns: u64,
}

impl AgentStepTiming {
    /// Logs this step at debug level on the target [`crate::node::TIMING_TARGET`], one
    /// machine-readable line (`RUST_LOG=v2xpnp_timing=debug`; the latency bench
    /// parses it): `agent cav1 stamp_ns=.. receive_us=.. parse_us=.. inference_us=..
    /// serialize_us=.. publish_us=.. payload_bytes=.. published_wall_ns=..`
    /// (`receive_us` -1 where the transport carries no publish time).
    pub fn log(&self, agent_id: &str) {
        tracing::debug!(
            target: crate::node::TIMING_TARGET,
            "agent {agent_id} stamp_ns={} receive_us={} parse_us={} inference_us={} \
             serialize_us={} publish_us={} payload_bytes={} published_wall_ns={}",
            self.stamp_ns,
            self.receive_ns.map_or(-1, |r| (r / 1000) as i64),
            self.parse.as_micros(),
            self.inference.as_micros(),
            self.serialize.as_micros(),
            self.publish.as_micros(),
            self.payload_bytes,
            self.published_wall_ns
        );
    }
}

/// Counters of an agent node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct AgentStats {
    /// Clouds received.
    pub clouds: u64,
    /// Features published.
    pub steps: u64,
    /// History resets (time jumped back).
    pub resets: u64,
}

#[derive(Debug)]
struct Pending {
    stamp_ns: i64,
    points: Points,
    base_from_sensor: Isometry3<f64>,
    receive_ns: Option<u64>,
    parse: Duration,
}

enum Lookup {
    Found(Isometry3<f64>, Twist),
    Missing(String),
    NotYet,
}

/// One agent node over any transport (see the module docs).
#[derive(Debug)]
pub struct AgentNode<'r> {
    p: AgentNodeParams,
    runtime: &'r Runtime,
    clock: Box<dyn Clock>,
    clouds: TypedSubscriber<PointCloud2>,
    odometry: TypedSubscriber<Odometry>,
    tf_static: TypedSubscriber<TFMessage>,
    features: TypedPublisher<BevFeature>,
    states: TypedPublisher<AgentState>,
    base_frame: String,
    default_sensor_frame: String,
    base_from_sensor: BTreeMap<String, Isometry3<f64>>,
    odom: VecDeque<(i64, Isometry3<f64>, Twist)>,
    pending: Option<Pending>,
    history: History,
    last_cloud_ns: Option<i64>,
    next_step_ns: Option<i64>,
    period_ns: i64,
    sequence: u32,
    drops: Drops,
    stats: AgentStats,
    last_timing: Option<AgentStepTiming>,
}

impl<'r> AgentNode<'r> {
    /// Creates the node's endpoints on `transport`. `p`'s topics must be absolute
    /// ([`resolve_topics`]) and `p` valid ([`AgentNodeParams::validate`]); `name`
    /// (the node's fully qualified name) prefixes its logs.
    ///
    /// # Errors
    ///
    /// When an endpoint cannot be created.
    pub fn new(
        name: &str,
        p: AgentNodeParams,
        runtime: &'r Runtime,
        transport: &dyn Transport,
        clock: Box<dyn Clock>,
    ) -> Result<Self> {
        let cloud_qos = match p.points_qos {
            CloudQos::Reliable => Qos::reliable(CLOUD_QUEUE_DEPTH),
            CloudQos::SensorData => Qos::sensor_data(),
        };
        let clouds = transport.subscriber::<PointCloud2>(&p.points_topic, &cloud_qos)?;
        let odometry = transport.subscriber::<Odometry>(&p.odometry_topic, &Qos::reliable(50))?;
        let tf_static =
            transport.subscriber::<TFMessage>(topics::TF_STATIC, &Qos::transient_local())?;
        let features = transport.publisher::<BevFeature>(&p.features_topic, &Qos::reliable(10))?;
        let states = transport.publisher::<AgentState>(&p.states_topic, &Qos::reliable(10))?;
        let period_ns = (1e9 / p.step_hz).round() as i64;
        Ok(Self {
            base_frame: format!("{}/base_link", p.agent_id),
            default_sensor_frame: format!("{}/lidar", p.agent_id),
            p,
            runtime,
            clock,
            clouds,
            odometry,
            tf_static,
            features,
            states,
            base_from_sensor: BTreeMap::new(),
            odom: VecDeque::new(),
            pending: None,
            history: History::new(),
            last_cloud_ns: None,
            next_step_ns: None,
            period_ns: period_ns.max(1),
            sequence: 0,
            drops: Drops::new(name),
            stats: AgentStats::default(),
            last_timing: None,
        })
    }

    /// What was dropped, by reason.
    pub fn drops(&self) -> &Drops {
        &self.drops
    }

    /// Counters.
    pub fn stats(&self) -> AgentStats {
        self.stats
    }

    /// Timing of the last step.
    pub fn last_timing(&self) -> Option<AgentStepTiming> {
        self.last_timing
    }

    /// Waits up to `timeout` for clouds, handles everything that arrived, and
    /// returns the number of features published.
    ///
    /// # Errors
    ///
    /// Only when a subscription fails for good; bad input is dropped and counted.
    pub fn spin_once(&mut self, timeout: Duration) -> Result<usize> {
        let before = self.stats.steps;
        self.drain_side_inputs();
        let mut clouds = Vec::new();
        let drops = &mut self.drops;
        match self.clouds.recv_timeout(timeout) {
            Ok(Some(c)) => clouds.push(c),
            Ok(None) => {}
            Err(e @ TransportError::Decode { .. }) => drops.drop("malformed_cloud", e),
            Err(e) => drops.drop("transport", e),
        }
        drain(
            &mut self.clouds,
            |c| clouds.push(c),
            |e| match e {
                TransportError::Decode { .. } => drops.drop("malformed_cloud", e),
                _ => drops.drop("transport", e),
            },
        );
        self.drain_side_inputs();
        for c in clouds {
            self.on_cloud(
                c.msg,
                c.info
                    .source_time_ns
                    .map(|s| c.info.receive_time_ns.saturating_sub(s)),
            );
        }
        self.try_finish_pending(false);
        Ok((self.stats.steps - before) as usize)
    }

    /// Runs until `stop` is set.
    ///
    /// # Errors
    ///
    /// As [`AgentNode::spin_once`].
    pub fn run(&mut self, stop: &AtomicBool) -> Result<()> {
        while !stop.load(Ordering::SeqCst) {
            self.spin_once(Duration::from_millis(50))?;
        }
        Ok(())
    }

    fn reset(&mut self, why: &str) {
        tracing::warn!(
            "{}: {why}: clearing the history and the step grid",
            self.p.agent_id
        );
        self.history.clear();
        self.next_step_ns = None;
        self.last_cloud_ns = None;
        self.pending = None;
        self.stats.resets += 1;
    }

    fn drain_side_inputs(&mut self) {
        let mut tfs = Vec::new();
        let drops = &mut self.drops;
        drain(
            &mut self.tf_static,
            |m| tfs.push(m.msg),
            |e| drops.drop("bad_tf", e),
        );
        for tf in tfs {
            for t in tf.transforms {
                if t.header.frame_id != self.base_frame {
                    continue;
                }
                match iso_of_transform(&t.transform) {
                    Some(iso) => {
                        if self
                            .base_from_sensor
                            .insert(t.child_frame_id.clone(), iso)
                            .is_none()
                        {
                            tracing::info!(
                                "{}: /tf_static {} -> {} received",
                                self.p.agent_id,
                                self.base_frame,
                                t.child_frame_id
                            );
                        }
                    }
                    None => self.drops.drop(
                        "bad_tf",
                        format!(
                            "/tf_static {} -> {}: non-finite or zero rotation",
                            t.header.frame_id, t.child_frame_id
                        ),
                    ),
                }
            }
        }
        let mut odoms = Vec::new();
        let drops = &mut self.drops;
        drain(
            &mut self.odometry,
            |m| odoms.push(m.msg),
            |e| drops.drop("bad_odometry", e),
        );
        for o in odoms {
            self.on_odometry(o);
        }
        if let Some(jump) = self.clock.take_jump_back() {
            self.reset(&format!(
                "/clock jumped back by {:.3} s",
                jump as f64 * 1e-9
            ));
            self.odom.clear();
        }
    }

    fn on_odometry(&mut self, o: Odometry) {
        let t = o.header.stamp.as_nanos();
        let Some(iso) = iso_of_pose(&o.pose.pose) else {
            self.drops.drop(
                "bad_odometry",
                format!("odometry at {t} ns: non-finite pose or zero quaternion"),
            );
            return;
        };
        if let Some(&(newest, _, _)) = self.odom.back() {
            if t < newest - JUMP_BACK_NS {
                self.odom.clear();
            } else if t <= newest {
                self.drops.drop(
                    "time_backwards",
                    format!("odometry at {t} ns is not newer than {newest} ns"),
                );
                return;
            }
        }
        self.odom.push_back((t, iso, o.twist.twist));
        while self
            .odom
            .front()
            .is_some_and(|(s, _, _)| *s < t - ODOMETRY_KEEP_NS)
        {
            self.odom.pop_front();
        }
        self.try_finish_pending(false);
    }

    /// The grid point at or after `t`.
    fn ceil_grid(&self, t: i64) -> i64 {
        let p = self.period_ns;
        let r = t.rem_euclid(p);
        if r == 0 {
            t
        } else {
            t - r + p
        }
    }

    fn tolerance_ns(&self) -> i64 {
        (self.period_ns as f64 * TRIGGER_TOLERANCE) as i64
    }

    fn on_cloud(&mut self, cloud: PointCloud2, receive_ns: Option<u64>) {
        self.stats.clouds += 1;
        if self.pending.is_some() {
            self.drain_side_inputs();
            self.try_finish_pending(true);
        }
        let stamp = cloud.header.stamp.as_nanos();
        if let Some(last) = self.last_cloud_ns {
            if stamp < last - JUMP_BACK_NS {
                self.reset(&format!(
                    "cloud stamp jumped back by {:.3} s",
                    (last - stamp) as f64 * 1e-9
                ));
            } else if stamp <= last {
                self.drops.drop(
                    "time_backwards",
                    format!("cloud at {stamp} ns is not newer than the last ({last} ns)"),
                );
                return;
            }
        }
        self.last_cloud_ns = Some(stamp);
        let tol = self.tolerance_ns();
        let target = match self.next_step_ns {
            Some(t) => t,
            None => {
                let t = self.ceil_grid(stamp - tol);
                self.next_step_ns = Some(t);
                t
            }
        };
        if stamp < target - tol {
            return; // between steps
        }
        let frame = if cloud.header.frame_id.is_empty() {
            self.default_sensor_frame.clone()
        } else {
            cloud.header.frame_id.clone()
        };
        let Some(&base_from_sensor) = self.base_from_sensor.get(&frame) else {
            self.drops.drop(
                "no_tf_static",
                format!(
                    "cloud at {stamp} ns: no /tf_static transform {} -> {frame} yet",
                    self.base_frame
                ),
            );
            return;
        };
        let t0 = Instant::now();
        let points = match read_points(&cloud, &ReadOptions::default()) {
            Ok(p) => p,
            Err(e) => {
                self.drops
                    .drop("malformed_cloud", format!("cloud at {stamp} ns: {e}"));
                return;
            }
        };
        if points.is_empty() {
            self.drops.drop(
                "no_finite_points",
                format!(
                    "cloud at {stamp} ns has no finite point ({} x {})",
                    cloud.height, cloud.width
                ),
            );
            return;
        }
        self.pending = Some(Pending {
            stamp_ns: stamp,
            points,
            base_from_sensor,
            receive_ns,
            parse: t0.elapsed(),
        });
        self.try_finish_pending(false);
    }

    fn odometry_at(&self, t: i64, force: bool) -> Lookup {
        let Some(&(newest, _, _)) = self.odom.back() else {
            return if force {
                Lookup::Missing("no odometry received".into())
            } else {
                Lookup::NotYet
            };
        };
        if newest < t && !force {
            return Lookup::NotYet;
        }
        match pose_at(self.odom.len(), |i| self.odom[i].0, |i| self.odom[i].1, t) {
            PoseLookup::Found(iso, nearest) => Lookup::Found(iso, self.odom[nearest].2.clone()),
            PoseLookup::TooFar { dt_ns } => Lookup::Missing(format!(
                "the nearest odometry is {:.0} ms away (limit {} ms)",
                dt_ns as f64 * 1e-6,
                ODOMETRY_TOLERANCE_NS / 1_000_000
            )),
            PoseLookup::Empty => Lookup::Missing("no odometry received".into()),
        }
    }

    fn try_finish_pending(&mut self, force: bool) {
        let Some(stamp) = self.pending.as_ref().map(|p| p.stamp_ns) else {
            return;
        };
        match self.odometry_at(stamp, force) {
            Lookup::NotYet => {}
            Lookup::Missing(why) => {
                self.pending = None;
                self.drops
                    .drop("no_odometry", format!("cloud at {stamp} ns: {why}"));
            }
            Lookup::Found(map_from_base, twist) => {
                if let Some(p) = self.pending.take() {
                    self.step(p, map_from_base, twist);
                }
            }
        }
    }

    fn step(&mut self, p: Pending, map_from_base: Isometry3<f64>, twist: Twist) {
        let t0 = Instant::now();
        let stamp = p.stamp_ns;
        let map_from_lidar = map_from_base * p.base_from_sensor;
        let frame = Pose2::model_frame(&map_from_base);
        let n = p.points.len();
        let intensity = p.points.intensity.unwrap_or_else(|| vec![0.0; n]);
        let (mut xyz, mut inten) = (Vec::new(), Vec::new());
        points_to_model(
            &map_from_lidar,
            &frame,
            &p.points.xyz_m,
            &intensity,
            &mut xyz,
            &mut inten,
        );
        if xyz.is_empty() {
            self.drops.drop(
                "no_finite_points",
                format!("cloud at {stamp} ns: no finite point in the model frame"),
            );
            return;
        }
        let t_frames = self.p.history_frames as usize;
        let frame_feature = match self.runtime.encode_frame(stamp, frame, &xyz, &inten) {
            Ok(f) => f,
            Err(e) => {
                self.drops
                    .drop("inference", format!("cloud at {stamp} ns: {e}"));
                return;
            }
        };
        let keep = self.period_ns * (t_frames as i64 - 1) + self.period_ns / 2;
        if let Err(e) = self.history.push(frame_feature, keep) {
            self.drops.drop("time_backwards", e);
            return;
        }
        let slots = self
            .history
            .slots(t_frames, self.period_ns, self.period_ns / 4);
        let tensor = match self.runtime.agent_feature(&slots) {
            Ok(t) => t,
            Err(e) => {
                self.drops
                    .drop("inference", format!("step at {stamp} ns: {e}"));
                return;
            }
        };
        let values = match tensor
            .f_flatten(0, -1)
            .and_then(|t| t.f_to_kind(tch::Kind::Float))
            .and_then(|t| t.f_to_device(tch::Device::Cpu))
            .map_err(|e| e.to_string())
            .and_then(|t| Vec::<f32>::try_from(&t).map_err(|e| e.to_string()))
        {
            Ok(v) => v,
            Err(e) => {
                self.drops
                    .drop("inference", format!("step at {stamp} ns: {e}"));
                return;
            }
        };
        let t1 = Instant::now();
        let cfg = self.runtime.cfg();
        let (c, h, w) = self.runtime.link_shape();
        let header = Header::new(Time::from_nanos(stamp), self.base_frame.clone());
        let mut msg = BevFeature {
            header: header.clone(),
            agent_id: self.p.agent_id.clone(),
            agent_index: self.p.agent_index as i32,
            agent_type: self.p.agent_type.code(),
            sequence: self.sequence,
            model_id: self.runtime.model_id.clone(),
            pose: frame.to_pose(),
            x_min_m: cfg.grid.x_min_m as f32,
            x_max_m: cfg.grid.x_max_m as f32,
            y_min_m: cfg.grid.y_min_m as f32,
            y_max_m: cfg.grid.y_max_m as f32,
            resolution_m: cfg.grid.feature_res_m() as f32,
            channels_full: cfg.backbone.out_channels as u32,
            history_frames: t_frames as u32,
            frame_stamps: vec![Time::from_nanos(stamp)],
            ..Default::default()
        };
        let shape = Shape {
            frames: 1,
            channels: c as u32,
            height: h as u32,
            width: w as u32,
        };
        if let Err(e) = feature::encode(&mut msg, shape, &values, Dtype::F16, Codec::Lz4) {
            self.drops
                .drop("feature_encode", format!("step at {stamp} ns: {e}"));
            return;
        }
        let t2 = Instant::now();
        let state = AgentState {
            header: Header::new(Time::from_nanos(stamp), "map"),
            agent_id: self.p.agent_id.clone(),
            agent_index: self.p.agent_index as i32,
            agent_type: self.p.agent_type.code(),
            pose: pose_of_iso(&map_from_lidar),
            twist,
        };
        if let Err(e) = self.states.publish(&state) {
            self.drops.drop("publish", e);
        }
        if let Err(e) = self.features.publish(&msg) {
            self.drops.drop("publish", e);
            return;
        }
        let t3 = Instant::now();
        self.sequence = self.sequence.wrapping_add(1);
        self.stats.steps += 1;
        self.next_step_ns = Some(self.ceil_grid(stamp + self.period_ns - self.tolerance_ns()));
        self.last_timing = Some(AgentStepTiming {
            stamp_ns: stamp,
            receive_ns: p.receive_ns,
            parse: p.parse,
            inference: t1 - t0,
            serialize: t2 - t1,
            publish: t3 - t2,
            payload_bytes: msg.payload.len(),
            published_wall_ns: crate::transport::now_ns(),
        });
        if let Some(t) = &self.last_timing {
            t.log(&self.p.agent_id);
        }
    }
}

// ---------------------------------------------------------------------------------
// Parameters
// ---------------------------------------------------------------------------------

/// QoS of the point-cloud subscription.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CloudQos {
    /// Reliable, keep last 5 (what `ros2 bag play` and `v2xpnp play` publish).
    #[default]
    Reliable,
    /// Best effort, keep last 5 (`rclcpp::SensorDataQoS`, what LiDAR drivers publish).
    SensorData,
}

/// The parameters of `agent_node` (one per CAV and RSU). Topic names are resolved with
/// [`NodeConfig::resolve_topic`], so relative defaults land in the agent's namespace
/// (`lidar/points` in `/cav1` is `/cav1/lidar/points`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct AgentNodeParams {
    /// This agent's id, the sender id of its BevFeature and AgentState (`cav1`).
    pub agent_id: String,
    /// `cav` or `rsu`.
    pub agent_type: AgentType,
    /// V2X-Real index: >= 0 CAV (`cav1` = 1), < 0 RSU (`rsu1` = -1).
    pub agent_index: i64,
    /// PointCloud2 input.
    pub points_topic: String,
    /// QoS of the cloud subscription: `reliable` or `sensor_data`.
    pub points_qos: CloudQos,
    /// nav_msgs/Odometry input (pose in `map`).
    pub odometry_topic: String,
    /// BevFeature output (one shared topic, sender id inside).
    pub features_topic: String,
    /// AgentState output.
    pub states_topic: String,
    /// Steps per second (one BevFeature per step, aligned to cloud stamps).
    pub step_hz: f64,
    /// Frames of history fused per step, the current one included (T).
    pub history_frames: u32,
    /// Model configuration YAML (`models/configs/lite.yaml`).
    pub model_config: String,
    /// Safetensors weights; empty: untrained (random) weights, with a warning.
    pub weights: String,
    /// `iceoryx2` or `dds`.
    pub transport: TransportKind,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
}

impl Default for AgentNodeParams {
    fn default() -> Self {
        AgentNodeParams {
            agent_id: String::new(),
            agent_type: AgentType::Cav,
            agent_index: 0,
            points_topic: topics::LIDAR_POINTS.into(),
            points_qos: CloudQos::Reliable,
            odometry_topic: topics::ODOMETRY.into(),
            features_topic: topics::BEV_FEATURES.into(),
            states_topic: topics::AGENT_STATES.into(),
            step_hz: 2.0,
            history_frames: 5,
            model_config: "models/configs/lite.yaml".into(),
            weights: String::new(),
            transport: TransportKind::Iceoryx2,
            device: "cpu".into(),
        }
    }
}

impl AgentNodeParams {
    /// Checks what types alone cannot: the id is set, the index sign fits the type,
    /// rates and counts are positive.
    ///
    /// # Errors
    ///
    /// [`ParamsError::Invalid`] naming `node` and the parameter.
    pub fn validate(&self, node: &str) -> std::result::Result<(), ParamsError> {
        check_agent(node, &self.agent_id, self.agent_type, self.agent_index)?;
        check(self.step_hz.is_finite() && self.step_hz > 0.0, node, || {
            format!("`step_hz` must be > 0, got {}", self.step_hz)
        })?;
        check(self.history_frames >= 1, node, || {
            "`history_frames` must be >= 1".into()
        })?;
        check(!self.model_config.is_empty(), node, || {
            "`model_config` must be set".into()
        })?;
        check_transport(node, self.transport)
    }
}
