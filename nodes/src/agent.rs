//! The agent node's logic (one per CAV and RSU): LiDAR sweeps and a pose in, one
//! compressed BEV feature per step out.
//!
//! - **Inputs**: `points_topic` (PointCloud2 in any frame the transform tree connects
//!   to `base_frame`, any layout [`read_points`] reads, QoS `points_qos`), the pose
//!   by `pose_source` (`odometry`: `odometry_topic`, `base_frame` in `map`; `tf`:
//!   `map_frame -> base_frame` from `/tf` + `/tf_static`; `static`: `static_pose`),
//!   `/tf_static` (transient-local) and `/tf` (the cloud's frame into `base_frame`,
//!   through any chain of frames: [`TfBuffer`]).
//! - **Steps** (`step_hz`, 2 Hz): aligned to cloud stamps on the grid of multiples of
//!   the step period (so that every agent steps at the same stamps): the first cloud
//!   from [`TRIGGER_TOLERANCE`] of a period before the next grid point to
//!   [`STEP_LATE_TOLERANCE`] after it is the step's cloud; other clouds are only
//!   counted (not decoded). Nothing can shift the grid: a step cloud that is
//!   dropped (any reason below) skips its step, and so does a grid point without a
//!   cloud in its window (`no_step_cloud`, counted when the next cloud comes);
//!   either way the next step is the next grid point ([`AgentStats::skipped`]). A
//!   step moves the
//!   cloud into the agent's model frame (`Pose2::model_frame(map_from_base)`, points
//!   through `map_from_base * base_from_sensor`, exactly as training does), with
//!   intensities scaled by `intensity_max` onto [0, 1] ([`scale_intensity`]), encodes
//!   it ([`Runtime::encode_frame`]), keeps it in the [`History`] when its map is
//!   finite (else `non_finite_feature`: one bad frame would poison the steps it is a
//!   slot of), fuses the last
//!   `history_frames` slots a period apart (tolerance a quarter period), and
//!   publishes an `AgentState` and then the `BevFeature` (F16, LZ4; pose = the model
//!   frame; frame `base_frame`; `model_id` from the runtime; `sequence` +1 per
//!   feature; a non-finite feature is not sent: `non_finite_feature`), both
//!   signed with the agent's key when `signing_key` names a key file (Ed25519,
//!   `v2xpnp_msgs::auth`; the state carries the feature's `sequence`; a file that
//!   others can read, or that holds no valid key, stops the node at start). What the
//!   feature carries is `communication`: `one_step` (the
//!   default) one map, the slots fused by [`Runtime::agent_feature`];
//!   `multi_step` one map per present slot, oldest first, each frame's own
//!   [`Runtime::frame_message`], with its stamp and model frame in `frame_stamps`
//!   and `frame_poses` (what `v2xpnp eval`'s `v2xpnp_multistep` sends).
//! - **Pose** at the cloud's stamp by the one lookup policy (`v2xpnp_vocab::pose_at`:
//!   interpolated between the samples around it, else the nearest within
//!   [`ODOMETRY_TOLERANCE_NS`]), for odometry and for every moving `/tf` edge alike.
//!   A step cloud waits (without blocking) until a sample at or after its stamp or
//!   the next cloud arrives, with `pose_source: tf` at most `tf_timeout_secs` of wall
//!   time. A static pose needs no wait. The cloud's frame is looked up in the tree
//!   when the cloud arrives (a moving sensor edge: the samples then at hand).
//! - **Drops** (counted by reason in [`AgentNode::drops`], logged rate-limited):
//!   `malformed_cloud`, `no_finite_points`, `no_tf_static` (no transform from the
//!   cloud's frame to `base_frame`: the frame is unknown or not connected),
//!   `no_odometry`, `no_tf` (no `map_frame -> base_frame` transform brackets the
//!   stamp), `no_step_cloud`, `non_finite_feature`, `time_backwards`,
//!   `bad_odometry`, `bad_tf`, `wrong_frame` (an odometry whose `frame_id` is not
//!   `map_frame` or whose `child_frame_id` is not `base_frame`; a `/tf` transform
//!   onto a frame that `/tf_static` fixes), `time_jump`, `inference`,
//!   `feature_encode`, `publish`.
//! - **Stamps that jump** (`v2xpnp_vocab::jump::JumpGate`): a cloud or an odometry
//!   more than [`JUMP_BACK_NS`] before or [`JUMP_AHEAD_NS`] after the newest, or a
//!   `/tf` sample beyond its edge's bounds (`v2xpnp_vocab::tf::TfPush`), is dropped
//!   as `time_jump`, so one wrong stamp evicts no good sample and shifts no grid;
//!   when the next one confirms the jump (a bag that loops, a restarted player) the
//!   series restarts, for clouds with the history and the step grid cleared.
//!   `/clock` jumping back by more than [`JUMP_BACK_NS`] clears them at once.
//! - **Silent inputs**: an input with nothing for 5 s is named in the log with its
//!   type and QoS ([`InputWatch`]) and in `/diagnostics` (`inputs_silent`).
//! - **Diagnostics** ([`crate::diagnostics`]): `/diagnostics` once a second (the
//!   clouds are the main input), the step's time on `processing_time_topic`.

use std::collections::{BTreeSet, VecDeque};
use std::path::Path;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};
use v2xpnp_models::runtime::{FrameFeature, History, Runtime};
use v2xpnp_msgs::auth;
use v2xpnp_msgs::builtin_interfaces::Time;
use v2xpnp_msgs::feature::{self, Codec, Communication, Dtype, Shape};
use v2xpnp_msgs::geometry_msgs::{TransformStamped, Twist};
use v2xpnp_msgs::nav_msgs::Odometry;
use v2xpnp_msgs::pointcloud::{read_points, Points, ReadOptions};
use v2xpnp_msgs::sensor_msgs::PointCloud2;
use v2xpnp_msgs::std_msgs::Header;
use v2xpnp_msgs::tf2_msgs::TFMessage;
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature};
use v2xpnp_msgs::RosMessage;
use v2xpnp_ros::params::{NodeConfig, ParamsError};
use v2xpnp_ros::{topics, Qos};
use v2xpnp_vocab::geometry::{iso_of_pose, iso_of_transform, pose_of_iso};
use v2xpnp_vocab::jump::{Gate, JumpGate};
use v2xpnp_vocab::tf::{iso_of_xyz_rpy, TfBuffer, TfPush};
use v2xpnp_vocab::{
    points_to_model, pose_at, wrap_angle, AgentType, Pose2, PoseLookup, POSE_TOLERANCE_NS,
};

use crate::clock::{Clock, JUMP_BACK_NS};
use crate::diagnostics::{self, Diagnostics};
use crate::drops::Drops;
use crate::node::{check, check_agent, check_transport, drain, Result};
use crate::parameters::{LiveParams, NodeParams, Settable};
use crate::transport::{
    Transport, TransportError, TransportExt, TransportKind, TypedPublisher, TypedSubscriber,
};
use crate::watch::{InputId, InputWatch};

/// Odometry farther than this from a cloud's stamp is not used for it (ns); between
/// two odometry messages the pose is interpolated (the one lookup policy,
/// `v2xpnp_vocab::pose_at`).
pub const ODOMETRY_TOLERANCE_NS: i64 = POSE_TOLERANCE_NS;

/// A cloud this fraction of a period before the next step's grid point triggers it.
pub const TRIGGER_TOLERANCE: f64 = 0.1;

/// A step's cloud may come up to (not including) this fraction of a period after its
/// grid point (a driver whose sweeps are not aligned to the grid); the first cloud
/// after that window without one is counted as `no_step_cloud` and the step is
/// skipped. At 2 Hz the window is [-50 ms, +100 ms): one sweep of a 10 Hz LiDAR
/// whatever its phase, and within the fusion node's `STEP_MATCH_NS`.
pub const STEP_LATE_TOLERANCE: f64 = 0.2;

/// A cloud or odometry stamped more than this after the newest is a jump: held out
/// until the next one confirms it (`v2xpnp_vocab::jump::JumpGate`), so one stamp
/// far ahead cannot shift the grid or evict the good odometry (ns).
pub const JUMP_AHEAD_NS: i64 = 1_000_000_000;

/// Keep-last depth of the `points_qos: reliable` cloud subscription: 2 s of a 10 Hz
/// LiDAR. A step (inference) can take longer than the 0.5 s a depth of 5 holds on a
/// loaded machine, and the transport then dropped the next step's cloud; the clouds
/// between steps cost only their CDR copy (they are counted, not parsed).
/// (`sensor_data` keeps ROS 2's depth 5.)
pub const CLOUD_QUEUE_DEPTH: u32 = 20;

/// Odometry kept (ns before the newest).
const ODOMETRY_KEEP_NS: i64 = 2_000_000_000;

/// With `pose_source: tf`, the twist of an AgentState is the pose difference over
/// this interval (ns).
pub const TF_TWIST_DT_NS: i64 = 100_000_000;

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
        &mut p.diagnostics_topic,
        &mut p.processing_time_topic,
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
    /// Quantizing and compressing the feature (and signing it and the state, with
    /// `signing_key`).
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
    /// History resets (time jumped back, or a jump of the stamps confirmed).
    pub resets: u64,
    /// Grid steps without a feature: the step's cloud was bad (dropped with its
    /// reason) or none came (`no_step_cloud`).
    pub skipped: u64,
}

#[derive(Debug)]
struct Pending {
    stamp_ns: i64,
    points: Points,
    base_from_sensor: Isometry3<f64>,
    receive_ns: Option<u64>,
    parse: Duration,
    since: Instant,
}

enum Lookup {
    Found(Isometry3<f64>, Twist),
    /// The drop reason and why.
    Missing(&'static str, String),
    NotYet,
}

/// What the node's inputs are in its [`InputWatch`].
#[derive(Debug, Clone, Copy)]
struct Watched {
    clouds: InputId,
    odometry: Option<InputId>,
    tf: Option<InputId>,
    tf_static: InputId,
}

/// One agent node over any transport (see the module docs).
#[derive(Debug)]
pub struct AgentNode<'r> {
    p: AgentNodeParams,
    runtime: &'r Runtime,
    clock: Box<dyn Clock>,
    clouds: TypedSubscriber<PointCloud2>,
    odometry: Option<TypedSubscriber<Odometry>>,
    tf: TypedSubscriber<TFMessage>,
    tf_static: TypedSubscriber<TFMessage>,
    features: TypedPublisher<BevFeature>,
    states: TypedPublisher<AgentState>,
    base_frame: String,
    default_sensor_frame: String,
    tree: TfBuffer,
    static_edges: BTreeSet<(String, String)>,
    static_pose: Isometry3<f64>,
    watch: InputWatch,
    watched: Watched,
    odom: VecDeque<(i64, Isometry3<f64>, Twist)>,
    odom_gate: JumpGate,
    cloud_gate: JumpGate,
    pending: Option<Pending>,
    history: History,
    last_cloud_ns: Option<i64>,
    next_step_ns: Option<i64>,
    period_ns: i64,
    sequence: u32,
    /// `signing_key`'s key, when set.
    key: Option<auth::SecretKey>,
    drops: Drops,
    stats: AgentStats,
    last_timing: Option<AgentStepTiming>,
    diag: Diagnostics,
    /// Parameters set at run time, and the generation applied.
    live: Option<(Arc<LiveParams<AgentNodeParams>>, u64)>,
}

impl<'r> AgentNode<'r> {
    /// Creates the node's endpoints on `transport`. `p`'s topics must be absolute
    /// ([`resolve_topics`]) and `p` valid ([`AgentNodeParams::validate`]); `name`
    /// (the node's fully qualified name) prefixes its logs.
    ///
    /// # Errors
    ///
    /// When an endpoint cannot be created, or `signing_key` cannot be read.
    pub fn new(
        name: &str,
        p: AgentNodeParams,
        runtime: &'r Runtime,
        transport: &dyn Transport,
        clock: Box<dyn Clock>,
    ) -> Result<Self> {
        let key = if p.signing_key.is_empty() {
            None
        } else {
            let key = read_signing_key(Path::new(&p.signing_key))?;
            tracing::info!(
                "{name}: signing as {} with the key of {} (public key {})",
                p.agent_id,
                p.signing_key,
                key.public_key()
            );
            Some(key)
        };
        let cloud_qos = p.points_qos.qos();
        let clouds = transport.subscriber::<PointCloud2>(&p.points_topic, &cloud_qos)?;
        let odom_qos = Qos::reliable(50);
        let odometry = match p.pose_source {
            PoseSource::Odometry => {
                Some(transport.subscriber::<Odometry>(&p.odometry_topic, &odom_qos)?)
            }
            PoseSource::Tf | PoseSource::Static => None,
        };
        // /tf always: a cloud's frame may move relative to base_frame.
        let tf_qos = Qos::reliable(100);
        let tf = transport.subscriber::<TFMessage>(topics::TF, &tf_qos)?;
        let tf_static =
            transport.subscriber::<TFMessage>(topics::TF_STATIC, &Qos::transient_local())?;
        let features = transport.publisher::<BevFeature>(&p.features_topic, &Qos::reliable(10))?;
        let states = transport.publisher::<AgentState>(&p.states_topic, &Qos::reliable(10))?;
        let period_ns = (1e9 / p.step_hz).round() as i64;
        let diag = Diagnostics::new(
            transport,
            name,
            &p.agent_id,
            p.step_budget_ms(),
            &p.diagnostics_topic,
            &p.processing_time_topic,
        )?;
        let base_frame = p.base_frame();
        let now = Instant::now();
        let mut watch = InputWatch::new(name);
        let cloud_hint = match p.points_qos {
            CloudQos::Reliable => {
                "a reliable subscription does not match a best-effort driver over DDS (set \
                 points_qos: sensor_data)"
            }
            CloudQos::SensorData => "",
        };
        let watched = Watched {
            clouds: watch.add(
                &p.points_topic,
                PointCloud2::TYPE_NAME,
                &cloud_qos,
                cloud_hint,
                now,
            ),
            odometry: odometry
                .as_ref()
                .map(|_| watch.add(&p.odometry_topic, Odometry::TYPE_NAME, &odom_qos, "", now)),
            tf: (p.pose_source == PoseSource::Tf).then(|| {
                watch.add(
                    topics::TF,
                    TFMessage::TYPE_NAME,
                    &tf_qos,
                    &format!("pose_source tf looks up {} -> {base_frame}", p.map_frame),
                    now,
                )
            }),
            tf_static: watch.add(
                topics::TF_STATIC,
                TFMessage::TYPE_NAME,
                &Qos::transient_local(),
                &format!("clouds are moved into {base_frame} by it"),
                now,
            ),
        };
        Ok(Self {
            default_sensor_frame: format!("{}/lidar", p.agent_id),
            static_pose: p.static_pose.isometry().unwrap_or_else(Isometry3::identity),
            base_frame,
            p,
            runtime,
            clock,
            clouds,
            odometry,
            tf,
            tf_static,
            features,
            states,
            tree: TfBuffer::new(),
            static_edges: BTreeSet::new(),
            watch,
            watched,
            odom: VecDeque::new(),
            odom_gate: JumpGate::new(JUMP_BACK_NS, JUMP_AHEAD_NS),
            cloud_gate: JumpGate::new(JUMP_BACK_NS, JUMP_AHEAD_NS),
            pending: None,
            history: History::new(),
            last_cloud_ns: None,
            next_step_ns: None,
            period_ns: period_ns.max(1),
            sequence: 0,
            key,
            drops: Drops::new(name),
            stats: AgentStats::default(),
            last_timing: None,
            diag,
            live: None,
        })
    }

    /// Follows the parameters in `live` (the parameter services set them): the
    /// settable ones ([`AgentNodeParams::SETTABLE`]) take effect at the next
    /// [`AgentNode::spin_once`].
    pub fn follow(&mut self, live: Arc<LiveParams<AgentNodeParams>>) {
        self.live = Some((live, 0));
    }

    /// The parameters in effect (topics resolved).
    pub fn params(&self) -> &AgentNodeParams {
        &self.p
    }

    /// Applies the settable parameters of `live`, if they changed.
    fn apply_live_params(&mut self) {
        let Some((live, seen)) = &mut self.live else {
            return;
        };
        let Some(new) = live.changed(seen) else {
            return;
        };
        self.p.intensity_max = new.intensity_max;
        self.p.tf_timeout_secs = new.tf_timeout_secs;
        self.p.step_budget_ms = new.step_budget_ms;
        self.diag.set_budget_ms(self.p.step_budget_ms());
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
        self.apply_live_params();
        self.watch.poll(Instant::now());
        if self.diag.due(Instant::now()) {
            self.publish_diagnostics();
        }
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
        self.watch
            .seen(self.watched.clouds, clouds.len(), Instant::now());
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

    /// Publishes the `/diagnostics` status now ([`AgentNode::spin_once`] does once a
    /// second), and returns it.
    pub fn publish_diagnostics(&mut self) -> v2xpnp_msgs::diagnostic_msgs::DiagnosticStatus {
        let now = Instant::now();
        let inputs = diagnostics::Inputs {
            watch: &self.watch,
            main: self.watched.clouds,
            drops: &self.drops,
            expected: &[],
        };
        let status = self.diag.status(now, inputs, Vec::new());
        let stamp = self
            .clock
            .now_ns()
            .unwrap_or_else(|| crate::transport::now_ns() as i64);
        if let Err(e) = self.diag.publish(now, stamp, status.clone()) {
            self.drops.drop("publish", e);
        }
        status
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
        self.cloud_gate.clear();
        self.pending = None;
        self.stats.resets += 1;
    }

    fn drain_side_inputs(&mut self) {
        let now = Instant::now();
        let drops = &mut self.drops;
        let mut statics = Vec::new();
        drain(
            &mut self.tf_static,
            |m| statics.push(m.msg),
            |e| drops.drop("bad_tf", e),
        );
        let mut moving = Vec::new();
        drain(
            &mut self.tf,
            |m| moving.push(m.msg),
            |e| drops.drop("bad_tf", e),
        );
        self.watch.seen(self.watched.tf_static, statics.len(), now);
        if let Some(id) = self.watched.tf {
            self.watch.seen(id, moving.len(), now);
        }
        for t in statics.into_iter().flat_map(|m| m.transforms) {
            self.on_transform(t, true);
        }
        for t in moving.into_iter().flat_map(|m| m.transforms) {
            self.on_transform(t, false);
        }
        let mut odoms = Vec::new();
        if let Some(sub) = &mut self.odometry {
            let drops = &mut self.drops;
            drain(
                sub,
                |m| odoms.push(m.msg),
                |e| drops.drop("bad_odometry", e),
            );
        }
        if let Some(id) = self.watched.odometry {
            self.watch.seen(id, odoms.len(), now);
        }
        for o in odoms {
            self.on_odometry(o);
        }
        if let Some(jump) = self.clock.take_jump_back() {
            self.reset(&format!(
                "/clock jumped back by {:.3} s",
                jump as f64 * 1e-9
            ));
            self.odom.clear();
            self.odom_gate.clear();
            self.tree.clear_moving();
        }
    }

    /// One transform of `/tf_static` (`fixed`) or `/tf` into the tree.
    fn on_transform(&mut self, t: TransformStamped, fixed: bool) {
        let (parent, child) = (&t.header.frame_id, &t.child_frame_id);
        let topic = if fixed { topics::TF_STATIC } else { topics::TF };
        let iso = match iso_of_transform(&t.transform) {
            Some(iso) if !parent.is_empty() && !child.is_empty() && parent != child => iso,
            Some(_) => {
                self.drops.drop(
                    "bad_tf",
                    format!("{topic} {parent:?} -> {child:?}: empty or equal frame ids"),
                );
                return;
            }
            None => {
                self.drops.drop(
                    "bad_tf",
                    format!("{topic} {parent} -> {child}: non-finite or zero rotation"),
                );
                return;
            }
        };
        if fixed {
            self.tree.set_static(parent, child, iso);
            if self.static_edges.insert((parent.clone(), child.clone())) {
                tracing::info!(
                    "{}: /tf_static {parent} -> {child} received",
                    self.p.agent_id
                );
            }
            return;
        }
        if let Some((p, _)) = self.static_edges.iter().find(|(_, c)| c == child) {
            // tf2 gives each frame one parent: a /tf edge onto a frame /tf_static
            // fixes would replace the mount the clouds are moved by.
            self.drops.drop(
                "wrong_frame",
                format!("/tf {parent} -> {child}: {child} is fixed by /tf_static {p} -> {child}"),
            );
            return;
        }
        let stamp = t.header.stamp.as_nanos();
        match self.tree.push(parent, child, stamp, iso) {
            TfPush::Added { .. } => {}
            TfPush::Held { newest_ns } => self.drops.drop(
                "time_jump",
                format!(
                    "/tf {parent} -> {child} at {stamp} ns is {:+.3} s from the edge's newest: \
                     held until the next sample confirms the jump",
                    (stamp as f64 - newest_ns as f64) * 1e-9
                ),
            ),
            TfPush::Restarted => tracing::warn!(
                "{}: /tf {parent} -> {child} jumped to {stamp} ns: the edge restarts",
                self.p.agent_id
            ),
        }
    }

    fn on_odometry(&mut self, o: Odometry) {
        let t = o.header.stamp.as_nanos();
        if o.header.frame_id != self.p.map_frame || o.child_frame_id != self.base_frame {
            self.drops.drop(
                "wrong_frame",
                format!(
                    "odometry at {t} ns is {:?} -> {:?}, expected {:?} -> {:?} (map_frame, \
                     base_frame)",
                    o.header.frame_id, o.child_frame_id, self.p.map_frame, self.base_frame
                ),
            );
            return;
        }
        let Some(iso) = iso_of_pose(&o.pose.pose) else {
            self.drops.drop(
                "bad_odometry",
                format!("odometry at {t} ns: non-finite pose or zero quaternion"),
            );
            return;
        };
        let newest = self.odom.back().map(|&(n, _, _)| n);
        match gate_sample(&mut self.odom_gate, &mut self.drops, "odometry", newest, t) {
            None => return,
            Some(Gate::Restart) => {
                tracing::warn!(
                    "{}: odometry jumped to {t} ns: its samples restart",
                    self.p.agent_id
                );
                self.odom.clear();
            }
            Some(_) => {}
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

    fn late_ns(&self) -> i64 {
        ((self.period_ns as f64 * STEP_LATE_TOLERANCE) as i64).max(1)
    }

    /// The step at the current grid point is skipped: counted under `reason` (the
    /// step cloud's drop reason, or `no_step_cloud`) and in [`AgentStats::skipped`].
    fn skip(&mut self, reason: &'static str, detail: impl std::fmt::Display) {
        self.stats.skipped += 1;
        self.drops.drop(reason, detail);
    }

    fn on_cloud(&mut self, cloud: PointCloud2, receive_ns: Option<u64>) {
        self.stats.clouds += 1;
        if self.pending.is_some() {
            self.drain_side_inputs();
            self.try_finish_pending(true);
        }
        let stamp = cloud.header.stamp.as_nanos();
        match gate_sample(
            &mut self.cloud_gate,
            &mut self.drops,
            "cloud",
            self.last_cloud_ns,
            stamp,
        ) {
            None => return,
            Some(Gate::Take | Gate::Held { .. }) => {}
            Some(Gate::Restart) => {
                let last = self.last_cloud_ns.unwrap_or(stamp);
                self.reset(&format!(
                    "cloud stamps jumped by {:+.3} s",
                    (stamp as f64 - last as f64) * 1e-9
                ));
            }
        }
        self.last_cloud_ns = Some(stamp);
        let (tol, late) = (self.tolerance_ns(), self.late_ns());
        let mut target = match self.next_step_ns {
            Some(t) => t,
            None => self.ceil_grid(stamp - tol),
        };
        if stamp >= target + late {
            // No cloud came within the window of `target` (nor of the grid points
            // after it, up to this cloud): each is skipped, the grid goes on.
            let next = self.ceil_grid(stamp - tol);
            let missed = (next - target) / self.period_ns;
            for k in 0..missed {
                let g = target + k * self.period_ns;
                self.skip(
                    "no_step_cloud",
                    format!(
                        "no cloud within [-{} ms, +{} ms) of the step at {g} ns (the next is at \
                         {stamp} ns)",
                        tol / 1_000_000,
                        late / 1_000_000
                    ),
                );
            }
            target = next;
        }
        self.next_step_ns = Some(target);
        if stamp < target - tol {
            return; // between steps
        }
        // This is the step's cloud: whatever becomes of it, the next step is the next
        // grid point.
        self.next_step_ns = Some(target + self.period_ns);
        let frame = if cloud.header.frame_id.is_empty() {
            self.default_sensor_frame.clone()
        } else {
            cloud.header.frame_id.clone()
        };
        let base_from_sensor = match self.tree.lookup(&self.base_frame, &frame, stamp) {
            Ok(l) => l.target_from_source,
            Err(e) => {
                self.skip(
                    "no_tf_static",
                    format!(
                        "cloud at {stamp} ns in frame {frame}: no /tf_static (or /tf) \
                         transform {} -> {frame} yet: {e}",
                        self.base_frame
                    ),
                );
                return;
            }
        };
        let t0 = Instant::now();
        let points = match read_points(&cloud, &ReadOptions::default()) {
            Ok(p) => p,
            Err(e) => {
                self.skip("malformed_cloud", format!("cloud at {stamp} ns: {e}"));
                return;
            }
        };
        if points.is_empty() {
            self.skip(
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
            since: Instant::now(),
        });
        self.try_finish_pending(false);
    }

    fn odometry_at(&self, t: i64, force: bool) -> Lookup {
        let Some(&(newest, _, _)) = self.odom.back() else {
            return if force {
                Lookup::Missing("no_odometry", "no odometry received".into())
            } else {
                Lookup::NotYet
            };
        };
        if newest < t && !force {
            return Lookup::NotYet;
        }
        match pose_at(self.odom.len(), |i| self.odom[i].0, |i| self.odom[i].1, t) {
            PoseLookup::Found(iso, nearest) => Lookup::Found(iso, self.odom[nearest].2.clone()),
            PoseLookup::TooFar { dt_ns } => Lookup::Missing(
                "no_odometry",
                format!(
                    "the nearest odometry is {:.0} ms away (limit {} ms)",
                    dt_ns as f64 * 1e-6,
                    ODOMETRY_TOLERANCE_NS / 1_000_000
                ),
            ),
            PoseLookup::Empty => Lookup::Missing("no_odometry", "no odometry received".into()),
        }
    }

    /// `map_frame -> base_frame` at `t` from the transform tree: waits (unless
    /// `force`) while no moving edge on the path has a sample at or after `t`.
    fn tf_at(&self, t: i64, force: bool) -> Lookup {
        let (map, base) = (&self.p.map_frame, &self.base_frame);
        match self.tree.lookup(map, base, t) {
            Ok(l) if !force && l.newest_ns.is_some_and(|n| n < t) => Lookup::NotYet,
            Ok(l) => {
                let twist = self.tf_twist(t, &l.target_from_source);
                Lookup::Found(l.target_from_source, twist)
            }
            Err(_) if !force => Lookup::NotYet,
            Err(e) => Lookup::Missing("no_tf", format!("{map} -> {base}: {e}")),
        }
    }

    /// The body-frame twist of `base_frame` at `t` by differencing the tree over
    /// [`TF_TWIST_DT_NS`] (zero when the earlier pose is not available).
    fn tf_twist(&self, t: i64, map_from_base: &Isometry3<f64>) -> Twist {
        let mut twist = Twist::default();
        let Ok(prev) = self
            .tree
            .lookup(&self.p.map_frame, &self.base_frame, t - TF_TWIST_DT_NS)
        else {
            return twist;
        };
        let prev = prev.target_from_source;
        let dt = TF_TWIST_DT_NS as f64 * 1e-9;
        let v_map = (map_from_base.translation.vector - prev.translation.vector) / dt;
        let v = map_from_base.rotation.inverse() * v_map;
        (twist.linear.x, twist.linear.y, twist.linear.z) = (v.x, v.y, v.z);
        let yaw = |iso: &Isometry3<f64>| iso.rotation.euler_angles().2;
        twist.angular.z = wrap_angle(yaw(map_from_base) - yaw(&prev)) / dt;
        twist
    }

    /// The pose of `base_frame` in `map_frame` at `t` by `pose_source`.
    fn pose_at_stamp(&self, t: i64, force: bool) -> Lookup {
        match self.p.pose_source {
            PoseSource::Odometry => self.odometry_at(t, force),
            PoseSource::Tf => self.tf_at(t, force),
            PoseSource::Static => Lookup::Found(self.static_pose, Twist::default()),
        }
    }

    fn try_finish_pending(&mut self, force: bool) {
        let Some((stamp, since)) = self.pending.as_ref().map(|p| (p.stamp_ns, p.since)) else {
            return;
        };
        let timed_out = self.p.pose_source == PoseSource::Tf
            && since.elapsed().as_secs_f64() >= self.p.tf_timeout_secs;
        match self.pose_at_stamp(stamp, force || timed_out) {
            Lookup::NotYet => {}
            Lookup::Missing(reason, why) => {
                self.pending = None;
                self.skip(reason, format!("cloud at {stamp} ns: {why}"));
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
        let mut intensity = p.points.intensity.unwrap_or_else(|| vec![0.0; n]);
        scale_intensity(&mut intensity, self.p.intensity_max);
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
            self.skip(
                "no_finite_points",
                format!("cloud at {stamp} ns: no finite point in the model frame"),
            );
            return;
        }
        let t_frames = self.p.history_frames as usize;
        let frame_feature = match self.runtime.encode_frame(stamp, frame, &xyz, &inten) {
            Ok(f) => f,
            Err(e) => {
                self.skip("inference", format!("cloud at {stamp} ns: {e}"));
                return;
            }
        };
        // Only finite frames enter the history: one bad frame would poison the
        // steps it is a slot of.
        match all_finite(&frame_feature.bev) {
            Ok(true) => {}
            Ok(false) => {
                self.skip(
                    "non_finite_feature",
                    format!("cloud at {stamp} ns: its frame's BEV map is not finite"),
                );
                return;
            }
            Err(e) => {
                self.skip("inference", format!("cloud at {stamp} ns: {e}"));
                return;
            }
        }
        let keep = self.period_ns * (t_frames as i64 - 1) + self.period_ns / 2;
        if let Err(e) = self.history.push(frame_feature, keep) {
            self.skip("time_backwards", e);
            return;
        }
        let slots = self
            .history
            .slots(t_frames, self.period_ns, self.period_ns / 4);
        let link = match link_maps(self.runtime, self.p.communication, &slots) {
            Ok(l) => l,
            Err(e) => {
                self.skip("inference", format!("step at {stamp} ns: {e}"));
                return;
            }
        };
        if !link.values.iter().all(|v| v.is_finite()) {
            self.skip(
                "non_finite_feature",
                format!("step at {stamp} ns: the feature to send is not finite"),
            );
            return;
        }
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
            communication: self.p.communication.code(),
            history_frames: t_frames as u32,
            frame_stamps: link.frames.iter().map(|f| Time::from_nanos(f.0)).collect(),
            frame_poses: link.frames.iter().map(|f| f.1.to_pose()).collect(),
            ..Default::default()
        };
        let shape = Shape {
            frames: link.frames.len() as u32,
            channels: c as u32,
            height: h as u32,
            width: w as u32,
        };
        if let Err(e) = feature::encode(&mut msg, shape, &link.values, Dtype::F16, Codec::Lz4) {
            self.skip("feature_encode", format!("step at {stamp} ns: {e}"));
            return;
        }
        let mut state = AgentState {
            header: Header::new(Time::from_nanos(stamp), "map"),
            agent_id: self.p.agent_id.clone(),
            agent_index: self.p.agent_index as i32,
            agent_type: self.p.agent_type.code(),
            pose: pose_of_iso(&map_from_lidar),
            twist,
            sequence: self.sequence,
            signature: Vec::new(),
        };
        if let Some(key) = &self.key {
            let signed = auth::sign(&mut msg, key).and_then(|()| auth::sign(&mut state, key));
            if let Err(e) = signed {
                self.skip(
                    "feature_encode",
                    format!("step at {stamp} ns: signing: {e}"),
                );
                return;
            }
        }
        let t2 = Instant::now();
        if let Err(e) = self.states.publish(&state) {
            self.drops.drop("publish", e);
        }
        if let Err(e) = self.features.publish(&msg) {
            self.skip("publish", e);
            return;
        }
        let t3 = Instant::now();
        self.sequence = self.sequence.wrapping_add(1);
        self.stats.steps += 1;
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
        if let Err(e) = self.diag.step(stamp, p.parse + (t3 - t0)) {
            self.drops.drop("publish", e);
        }
    }
}

/// The maps of one step's BevFeature: `(stamp, model frame)` of each map, oldest
/// first, and their values, row-major `[frames, C / r, H, W]`.
struct LinkMaps {
    frames: Vec<(i64, Pose2)>,
    values: Vec<f32>,
}

/// What `communication` sends for the history `slots` (oldest first, the current
/// one present): one-step, the slots fused into one map ([`Runtime::agent_feature`],
/// stamped with the current frame); multi-step, every present slot's own map
/// ([`Runtime::frame_message`]), as `v2xpnp eval`'s multi-step method sends them.
fn link_maps(
    runtime: &Runtime,
    communication: Communication,
    slots: &[Option<&FrameFeature>],
) -> std::result::Result<LinkMaps, String> {
    let Some(Some(current)) = slots.last() else {
        return Err("the current frame is missing".into());
    };
    match communication {
        Communication::OneStep => {
            let fused = runtime.agent_feature(slots).map_err(|e| e.to_string())?;
            Ok(LinkMaps {
                frames: vec![(current.stamp_ns, current.pose)],
                values: tensor_values(&fused)?,
            })
        }
        Communication::MultiStep => {
            let mut out = LinkMaps {
                frames: Vec::with_capacity(slots.len()),
                values: Vec::new(),
            };
            for f in slots.iter().flatten() {
                let map = runtime.frame_message(f).map_err(|e| e.to_string())?;
                out.values.extend(tensor_values(&map)?);
                out.frames.push((f.stamp_ns, f.pose));
            }
            Ok(out)
        }
    }
}

/// Whether every value of `t` is finite.
fn all_finite(t: &tch::Tensor) -> std::result::Result<bool, String> {
    t.f_isfinite()
        .and_then(|f| f.f_all())
        .map_err(|e| e.to_string())
        .and_then(|a| bool::try_from(&a).map_err(|e| e.to_string()))
}

/// A tensor's values as f32 on the CPU, row-major.
fn tensor_values(t: &tch::Tensor) -> std::result::Result<Vec<f32>, String> {
    t.f_flatten(0, -1)
        .and_then(|t| t.f_to_kind(tch::Kind::Float))
        .and_then(|t| t.f_to_device(tch::Device::Cpu))
        .map_err(|e| e.to_string())
        .and_then(|t| Vec::<f32>::try_from(&t).map_err(|e| e.to_string()))
}

// ---------------------------------------------------------------------------------
// Parameters
// ---------------------------------------------------------------------------------

/// QoS of the point-cloud subscription.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CloudQos {
    /// Reliable, keep last [`CLOUD_QUEUE_DEPTH`] (what `v2xpnp play --reliable`
    /// publishes; replays stay deterministic). Over DDS it matches reliable writers
    /// only.
    #[default]
    Reliable,
    /// Best effort, keep last 5 (`rclcpp::SensorDataQoS`, what LiDAR drivers and
    /// Autoware use; also spelled `best_effort`). Over DDS it matches reliable and
    /// best-effort writers.
    #[serde(alias = "best_effort")]
    SensorData,
}

impl CloudQos {
    /// The subscription's QoS profile.
    pub fn qos(self) -> Qos {
        match self {
            CloudQos::Reliable => Qos::reliable(CLOUD_QUEUE_DEPTH),
            CloudQos::SensorData => Qos::sensor_data(),
        }
    }
}

/// Where an agent's pose (`base_frame` in `map_frame`) at a cloud's stamp comes from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoseSource {
    /// nav_msgs/Odometry on `odometry_topic` (its pose is `base_frame` in `map`).
    #[default]
    Odometry,
    /// `map_frame -> base_frame` from `/tf` and `/tf_static` (Autoware's
    /// localization publishes it), through any chain of frames.
    Tf,
    /// A fixed, surveyed pose (`static_pose`): an RSU.
    Static,
}

/// A surveyed pose of `base_frame` in `map_frame` (`pose_source: static`): position
/// in metres, angles in radians (roll and pitch are usually 0: the model frame is
/// levelled anyway, but they tilt the cloud).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StaticPose {
    /// x in map (m).
    pub x: f64,
    /// y in map (m).
    pub y: f64,
    /// z in map (m): the ground under the sensor (`base_link` at the pole's foot).
    pub z: f64,
    /// Roll (rad).
    pub roll: f64,
    /// Pitch (rad).
    pub pitch: f64,
    /// Yaw (rad, counter-clockwise from map x).
    pub yaw: f64,
}

impl StaticPose {
    /// `map_from_base`; `None` when a value is not finite.
    pub fn isometry(&self) -> Option<Isometry3<f64>> {
        iso_of_xyz_rpy([self.x, self.y, self.z], [self.roll, self.pitch, self.yaw])
    }
}

/// Maps a driver's raw intensities onto the [0, 1] range the model was trained on
/// (the simulator's and the sample bags' convention): divided by `full_scale` (1 for
/// the simulator, 255 for 8-bit drivers such as Ouster's and Velodyne's, 65535 for
/// 16-bit ones), clamped to [0, 1]; a non-finite value becomes 0.
pub fn scale_intensity(values: &mut [f32], full_scale: f64) {
    let full = full_scale as f32;
    for v in values {
        *v = if v.is_finite() {
            (*v / full).clamp(0.0, 1.0)
        } else {
            0.0
        };
    }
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
    /// QoS of the cloud subscription: `reliable` (replays) or `sensor_data` (also
    /// `best_effort`: drivers).
    pub points_qos: CloudQos,
    /// Full scale of the cloud's intensity (1.0 simulator and bags, 255.0 8-bit
    /// drivers, 65535.0 16-bit): intensities are divided by it and clamped to [0, 1].
    pub intensity_max: f64,
    /// Where the pose comes from: `odometry`, `tf` or `static`.
    pub pose_source: PoseSource,
    /// nav_msgs/Odometry input (pose in `map`), with `pose_source: odometry`.
    pub odometry_topic: String,
    /// The world frame of the poses (`tf`: the lookup's target).
    pub map_frame: String,
    /// The agent's body frame; empty: `<agent_id>/base_link`. Clouds are moved into
    /// it by `/tf_static` (or `/tf`) from their `header.frame_id`.
    pub base_frame: String,
    /// With `pose_source: tf`: how long (wall time) a step cloud waits for a
    /// transform at or after its stamp before the nearest one is used (s).
    pub tf_timeout_secs: f64,
    /// With `pose_source: static`: `base_frame`'s surveyed pose in `map_frame`
    /// (`static_pose.x`, `.y`, `.z`, `.roll`, `.pitch`, `.yaw`).
    pub static_pose: StaticPose,
    /// BevFeature output (one shared topic, sender id inside).
    pub features_topic: String,
    /// AgentState output.
    pub states_topic: String,
    /// Steps per second (one BevFeature per step, aligned to cloud stamps).
    pub step_hz: f64,
    /// Frames of history per step, the current one included (T): fused here
    /// (`one_step`) or sent (`multi_step`).
    pub history_frames: u32,
    /// What each BevFeature carries: `one_step` (one map, the history fused here; the
    /// product) or `multi_step` (every frame's own map of the last `history_frames`
    /// steps; the fusion node fuses time). The fusion nodes must expect the same.
    pub communication: Communication,
    /// Model configuration YAML (`models/configs/lite.yaml`).
    pub model_config: String,
    /// Safetensors weights; empty: untrained (random) weights, with a warning.
    pub weights: String,
    /// `iceoryx2` or `dds`.
    pub transport: TransportKind,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// A step (parse, inference, serialization, publish) longer than this is a
    /// `WARN` on `/diagnostics` (ms); 0: one step period (`1000 / step_hz`).
    pub step_budget_ms: f64,
    /// diagnostic_msgs/DiagnosticArray output, once a second.
    pub diagnostics_topic: String,
    /// tier4_debug_msgs/Float64Stamped output, each step's time in ms (private to
    /// the node: `/cav1/agent_node/debug/processing_time_ms`).
    pub processing_time_topic: String,
    /// A key file (`v2xpnp keygen`: the Ed25519 secret key's 64 hex digits, mode
    /// 0600) to sign every BevFeature and AgentState with; empty: unsigned.
    pub signing_key: String,
}

impl Default for AgentNodeParams {
    fn default() -> Self {
        AgentNodeParams {
            agent_id: String::new(),
            agent_type: AgentType::Cav,
            agent_index: 0,
            points_topic: topics::LIDAR_POINTS.into(),
            points_qos: CloudQos::Reliable,
            intensity_max: 1.0,
            pose_source: PoseSource::Odometry,
            odometry_topic: topics::ODOMETRY.into(),
            map_frame: "map".into(),
            base_frame: String::new(),
            tf_timeout_secs: 0.2,
            static_pose: StaticPose::default(),
            features_topic: topics::BEV_FEATURES.into(),
            states_topic: topics::AGENT_STATES.into(),
            step_hz: 2.0,
            history_frames: 5,
            communication: Communication::OneStep,
            model_config: "models/configs/lite.yaml".into(),
            weights: String::new(),
            transport: TransportKind::Iceoryx2,
            device: "cpu".into(),
            step_budget_ms: 0.0,
            diagnostics_topic: topics::DIAGNOSTICS.into(),
            processing_time_topic: topics::PROCESSING_TIME.into(),
            signing_key: String::new(),
        }
    }
}

/// Reads an agent's signing key file, refusing one that the group or others may
/// read or write (as ssh does).
///
/// # Errors
///
/// The file cannot be read, is open to others, or holds no valid key.
pub fn read_signing_key(path: &Path) -> Result<auth::SecretKey> {
    #[cfg(unix)]
    {
        use std::os::unix::fs::PermissionsExt as _;
        let mode = std::fs::metadata(path)
            .map_err(|source| auth::AuthError::Read {
                path: path.display().to_string(),
                source,
            })?
            .permissions()
            .mode();
        if mode & 0o077 != 0 {
            return Err(auth::AuthError::BadKey {
                what: format!("signing_key {}", path.display()),
                why: format!(
                    "mode {:04o}: others may read it (chmod 600 {})",
                    mode & 0o7777,
                    path.display()
                ),
            }
            .into());
        }
    }
    Ok(auth::SecretKey::read_file(path)?)
}

impl NodeParams for AgentNodeParams {
    const SETTABLE: &'static [Settable] = &[
        Settable {
            name: "intensity_max",
            description: "full scale of the cloud's intensity: divided by it, clamped to [0, 1]",
            constraints: "> 0",
        },
        Settable {
            name: "tf_timeout_secs",
            description: "pose_source tf: how long a step cloud waits for a transform (s)",
            constraints: ">= 0",
        },
        Settable {
            name: "step_budget_ms",
            description: "a step longer than this is a WARN on /diagnostics (ms; 0: one period)",
            constraints: ">= 0",
        },
    ];

    fn check(&self, fqn: &str) -> std::result::Result<(), ParamsError> {
        self.validate(fqn)
    }
}

impl AgentNodeParams {
    /// The step-time budget (ms): `step_budget_ms`, or one step period when it is 0.
    pub fn step_budget_ms(&self) -> f64 {
        if self.step_budget_ms > 0.0 {
            self.step_budget_ms
        } else {
            1e3 / self.step_hz
        }
    }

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
        check(
            self.intensity_max.is_finite() && self.intensity_max > 0.0,
            node,
            || {
                format!(
                    "`intensity_max` must be > 0 (1.0, 255.0, 65535.0), got {}",
                    self.intensity_max
                )
            },
        )?;
        check(
            self.tf_timeout_secs.is_finite() && self.tf_timeout_secs >= 0.0,
            node,
            || {
                format!(
                    "`tf_timeout_secs` must be >= 0, got {}",
                    self.tf_timeout_secs
                )
            },
        )?;
        check(!self.map_frame.is_empty(), node, || {
            "`map_frame` must be set (`map`)".into()
        })?;
        check(self.static_pose.isometry().is_some(), node, || {
            format!("`static_pose` must be finite, got {:?}", self.static_pose)
        })?;
        check(
            self.step_budget_ms.is_finite() && self.step_budget_ms >= 0.0,
            node,
            || {
                format!(
                    "`step_budget_ms` must be >= 0 (0: one step period), got {}",
                    self.step_budget_ms
                )
            },
        )?;
        check_transport(node, self.transport)
    }

    /// The body frame: `base_frame`, or `<agent_id>/base_link` when it is empty.
    pub fn base_frame(&self) -> String {
        if self.base_frame.is_empty() {
            format!("{}/base_link", self.agent_id)
        } else {
            self.base_frame.clone()
        }
    }
}

/// A stamp gate's verdict on `what` at `t` after the newest sample `newest`: `None`
/// when the sample is dropped (not newer than the newest: `time_backwards`; held back
/// as a possible jump: `time_jump`), else the verdict (`Take` or `Restart`).
fn gate_sample(
    gate: &mut JumpGate,
    drops: &mut Drops,
    what: &str,
    newest: Option<i64>,
    t: i64,
) -> Option<Gate> {
    match gate.check(newest, t) {
        Gate::Take => {
            if let Some(newest) = newest.filter(|&n| t <= n) {
                drops.drop(
                    "time_backwards",
                    format!("{what} at {t} ns is not newer than the newest ({newest} ns)"),
                );
                return None;
            }
            Some(Gate::Take)
        }
        Gate::Held { newest_ns } => {
            drops.drop(
                "time_jump",
                format!(
                    "{what} at {t} ns is {:+.3} s from the newest: held until the next one \
                     confirms the jump",
                    (t as f64 - newest_ns as f64) * 1e-9
                ),
            );
            None
        }
        Gate::Restart => Some(Gate::Restart),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn intensities_map_onto_the_trained_range() {
        let mut sim = vec![0.0, 0.25, 1.0];
        scale_intensity(&mut sim, 1.0);
        assert_eq!(sim, [0.0, 0.25, 1.0], "the simulator's [0, 1] is unchanged");
        let mut ouster = vec![0.0, 51.0, 255.0, 300.0, -1.0, f32::NAN];
        scale_intensity(&mut ouster, 255.0);
        assert_eq!(ouster, [0.0, 0.2, 1.0, 1.0, 0.0, 0.0]);
        let mut u16s = vec![65535.0, 6553.5];
        scale_intensity(&mut u16s, 65535.0);
        assert!((u16s[0] - 1.0).abs() < 1e-6 && (u16s[1] - 0.1).abs() < 1e-6);
    }

    #[test]
    fn non_finite_maps_are_found() {
        for (values, finite) in [
            (vec![0.0f32, -3e38, 3e38], true),
            (vec![1.0, f32::INFINITY], false),
            (vec![f32::NAN, 0.0], false),
        ] {
            let t = tch::Tensor::from_slice(&values).reshape([1, 1, 1, -1]);
            assert_eq!(all_finite(&t), Ok(finite), "{values:?}");
        }
    }

    #[test]
    fn pose_parameters_read_validate_and_default() -> std::result::Result<(), ParamsError> {
        let c = crate::node::tests::rsu1_agent(&[
            "pose_source:=static",
            "static_pose.x:=12.5",
            "static_pose.y:=-3",
            "static_pose.yaw:=1.2",
            "points_qos:=best_effort",
            "intensity_max:=255.0",
            "base_frame:=base_link",
        ]);
        let p = c.typed::<AgentNodeParams>()?.node;
        p.validate(&c.fqn())?;
        assert_eq!(p.pose_source, PoseSource::Static);
        assert_eq!(
            p.points_qos,
            CloudQos::SensorData,
            "best_effort is sensor_data"
        );
        assert_eq!(p.points_qos.qos(), Qos::sensor_data());
        assert_eq!(p.base_frame(), "base_link");
        let iso = p.static_pose.isometry().unwrap_or_else(Isometry3::identity);
        assert!(
            (iso.translation.x - 12.5).abs() < 1e-12 && (iso.translation.y + 3.0).abs() < 1e-12
        );
        assert!((iso.rotation.euler_angles().2 - 1.2).abs() < 1e-12);
        assert_eq!(p.static_pose.z, 0.0);

        let d = AgentNodeParams {
            agent_id: "cav1".into(),
            agent_index: 1,
            ..AgentNodeParams::default()
        };
        assert_eq!(d.pose_source, PoseSource::Odometry);
        assert_eq!(d.base_frame(), "cav1/base_link");
        assert_eq!(d.intensity_max, 1.0);
        for bad in [
            AgentNodeParams {
                intensity_max: 0.0,
                ..d.clone()
            },
            AgentNodeParams {
                tf_timeout_secs: -1.0,
                ..d.clone()
            },
            AgentNodeParams {
                static_pose: StaticPose {
                    yaw: f64::NAN,
                    ..StaticPose::default()
                },
                ..d.clone()
            },
            AgentNodeParams {
                map_frame: String::new(),
                ..d.clone()
            },
        ] {
            assert!(bad.validate("/cav1/agent_node").is_err(), "{bad:?}");
        }
        let typo =
            NodeConfig::from_args("agent_node", "/", ["--ros-args", "-p", "pose_source:=gps"])?;
        assert!(typo.typed::<AgentNodeParams>().is_err());
        let typo = NodeConfig::from_args(
            "agent_node",
            "/",
            ["--ros-args", "-p", "static_pose.heading:=1.0"],
        )?;
        assert!(typo.typed::<AgentNodeParams>().is_err());
        Ok(())
    }
}
