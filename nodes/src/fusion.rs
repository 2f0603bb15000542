//! The fusion node's logic (one per ego): the agents' BEV features and the vector map
//! in, boxes with predicted trajectories out.
//!
//! - **Inputs**: `features_topic` (every agent's `BevFeature`, the ego's own among
//!   them: the one whose `agent_id` is this node's), `states_topic` (`AgentState`s),
//!   `map_topic` (`VectorMap`, transient-local).
//! - **When it fuses**: the ego's own feature at stamp `t` opens a step. The first
//!   step after the start (or a reset) waits for the ego's next feature or
//!   [`PEER_WAIT`], since the peers are not known yet. Later steps are fused as
//!   soon as every peer that is expected for `t` has a feature at `t` or later (within [`STEP_MATCH_NS`]); a peer is expected when its last `AgentState`
//!   is at `t` or later, or its newest feature is from the previous `max_delay_secs`.
//!   Otherwise it fuses with what it has when the ego's next feature arrives or after
//!   [`PEER_WAIT`] of wall time (not sim time: a replay at any rate, or one whose
//!   nodes lag behind `/clock`, waits the same). So a replay gives the same outputs
//!   whatever the processes' timing, as long as the peers keep up. The clock only
//!   detects time jumping back (a looping bag), which clears every buffered feature.
//! - **Which peers**: per peer, the newest buffered feature not after
//!   `t + STEP_MATCH_NS` (else its oldest). Dropped, counted by reason in
//!   [`FusionNode::drops`] and logged rate-limited: `mode` (the collaboration mode
//!   excludes the peer's type), `model_id` (another encoder), `stale` (older than
//!   `max_delay_secs` before `t`), `future` (more than `max_delay_secs` after `t`),
//!   `communication` (a one-step feature to a `multi_step` node or the other way
//!   round; the ego's own too, which skips the step), `out_of_range` (model frames
//!   farther apart than `comm_range_m`, planar), `decode` (the payload fails
//!   [`feature::decode`], has another shape than the link, or a multi-step frame
//!   fits none of the model's history steps), `capacity` (beyond the model's
//!   `fusion.max_agents`, farthest first).
//! - **How** (`communication`): `one_step` fuses one map per agent
//!   ([`Runtime::fuse`]); `multi_step` puts each agent's frames into the model's
//!   `temporal.history_frames` slots `temporal.frame_period_secs` apart by their
//!   age before the agent's newest (within a quarter period; a missing step is an
//!   empty slot) and fuses time and agents at the ego ([`Runtime::fuse_multi_step`]),
//!   each frame warped by its own pose: what `v2xpnp eval`'s `v2xpnp_multistep`
//!   computes.
//! - **Outputs**: `PredictedObjects` and `MarkerArray` in `map`, stamped `t`
//!   ([`crate::convert`] has the field conventions), also when nothing is detected.
//!   Object ids are stable across steps: a [`Tracker`] associates each step's
//!   detections with the previous objects' predicted positions (`track_gate_m`,
//!   `track_max_missed`; time going back resets it).
//! - An input with nothing for 5 s is named in the log with its type and QoS
//!   ([`InputWatch`]) and in `/diagnostics`; the ego's own features are watched as
//!   an input of their own ([`ego_features_input`]), the main one (`ERROR` when
//!   silent), since the peers' may keep coming while they stop.
//! - **Diagnostics** ([`crate::diagnostics`]): `/diagnostics` once a second (the
//!   features are the main input; the peer selection's drops are expected), with
//!   `peers_fused_last_step` and `peers_known`; each step's time on
//!   `processing_time_topic`.
//! - Bad input (an ego feature that does not decode, a feature of another model, an
//!   invalid map) is dropped and counted; the node keeps running.
//! - **Hostile input** (issue 14 item 1): what one peer can cost is bounded.
//!   - A sample above the largest feature the link can carry
//!     ([`feature::Expected::max_message_bytes`] for the model's history) is dropped
//!     before it is decoded (`too_large`).
//!   - On arrival, a feature of this node's model and communication must declare the
//!     link's shape, and a payload no longer than its raw size compresses to at
//!     worst ([`feature::check_expected`]): checked on the header, before anything
//!     is allocated or decompressed, and before it can replace a buffered feature
//!     (`decode`; a peer's failing LZ4 block is still only found when its step
//!     decodes it).
//!   - Per peer, at most `peer_features_per_step` features are taken between two of
//!     the ego's features (`rate_limit`; the ego's own are not limited): counted in
//!     steps, not wall time, so a replay at any rate is limited the same.
//!   - At most `max_peers` peers are tracked (features and states); a new one beyond
//!     is dropped (`peer_table_full`) unless it is one of `trusted_agents`, which
//!     evicts the untrusted peer heard from least recently. A peer whose newest
//!     feature (or state) is [`PEER_FORGET_NS`] older than the step is forgotten.
//!   - Each step's peers are ranked trusted first, then by distance, and decoded in
//!     that order only until the model's `fusion.max_agents` are filled, so fake
//!     peers cannot evict an allow-listed one (`capacity`) and a flood costs no
//!     decoding beyond them. With `trusted_agents` set, a step waits only for
//!     trusted peers; it never waits for a peer last seen farther than
//!     `comm_range_m` + [`WAIT_RANGE_MARGIN_M`].
//!   - A gap in an agent's `sequence` (queue overflow: a keep-last subscriber queue
//!     that filled up and dropped its oldest samples, or loss on the network) is
//!     counted as that many drops (`lost`); a sequence that goes back or jumps by
//!     more than [`MAX_SEQUENCE_GAP`] is taken as a restart.
//! - **Signed features** (issue 14 item 3, `require_signatures: true`): only the
//!   agents of the `trust_store` file ([`crate::trust`], the ego among them) are
//!   heard, and only what they signed (`v2xpnp_msgs::auth`, Ed25519). Every
//!   `BevFeature` and `AgentState` is checked after the size checks above and
//!   before it can open a step, take a peer's rate budget or a peer-table slot, or
//!   be decompressed, cheapest check first; each failure is dropped and counted
//!   (`/diagnostics` `drops:<reason>`, not an expected drop: a `WARN`):
//!   - `unknown_agent`: its `agent_id` is not in the trust store (a map lookup);
//!   - `wrong_role`: its `agent_type` is not the role the store gives the agent;
//!   - `spoofed_ego`: it claims the ego's id but is unsigned or its signature does
//!     not verify with the ego's key (another publisher using the ego's id);
//!   - `bad_signature`: the same for any other listed agent (unsigned, a signature
//!     of the wrong length, tampered with, or signed by another key);
//!   - `replay`: it is not newer than the last message accepted from that agent
//!     (features and states apart): accepted are a later `header.stamp`, or the
//!     same stamp with a `sequence` 1 to [`MAX_SEQUENCE_GAP`] ahead (both are
//!     signed). Checked on the numbers before the signature is, so a replayed
//!     message costs no hashing; a sender that restarts (its sequence back at 0)
//!     is taken again with its next, later stamp. So the ego's stamp cannot jump
//!     back: a looping bag needs `/clock` (`use_sim_time`), whose jump back clears
//!     what was accepted.
//!
//!   The signature is verified (one SHA-512 of the message and one Ed25519 check,
//!   BENCHMARKS.md) only for a listed agent with a signature of the right length
//!   and fresh numbers. `require_signatures: false` (the default) checks nothing:
//!   recordings made before signatures (decoded as unsigned) replay as before.

use std::collections::{BTreeMap, VecDeque};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use serde::{Deserialize, Serialize};
use tch::Tensor;
use v2xpnp_eval::tracking::{Tracker, TrackerConfig};
use v2xpnp_models::map::MapPolyline;
use v2xpnp_models::runtime::{AgentFeature, AgentFrames, Detection, Runtime, SentFrame};
use v2xpnp_msgs::autoware_perception_msgs::PredictedObjects;
use v2xpnp_msgs::feature::{self, Communication};
use v2xpnp_msgs::v2xpnp_msgs::{AgentState, BevFeature, VectorMap};
use v2xpnp_msgs::visualization_msgs::MarkerArray;
use v2xpnp_msgs::RosMessage;
use v2xpnp_ros::params::{NodeConfig, ParamsError};
use v2xpnp_ros::{topics, Qos};
use v2xpnp_vocab::{AgentType, CollaborationMode, Pose2};

use crate::clock::{Clock, JUMP_BACK_NS};
use crate::convert::{markers, observations, predicted_objects};
use crate::diagnostics::{self, kv, Diagnostics};
use crate::drops::Drops;
use crate::node::{check, check_agent, check_transport, drain, Result};
use crate::parameters::{LiveParams, NodeParams, Settable};
use crate::transport::{
    Transport, TransportError, TransportExt, TransportKind, TypedPublisher, TypedSubscriber,
};
use crate::trust::TrustStore;
use crate::watch::{InputId, InputWatch};
use v2xpnp_msgs::auth::{self, AuthError, Signed};

/// Features of different agents this close in time belong to the same step (ns).
pub const STEP_MATCH_NS: i64 = 100_000_000;

/// Longest wall-clock wait for late peers once the ego's feature is there.
pub const PEER_WAIT: Duration = Duration::from_secs(1);

/// Features kept per peer.
const PEER_BUFFER: usize = 4;

/// A peer with nothing newer than this before the step (stamps, ns) is forgotten.
pub const PEER_FORGET_NS: i64 = 10_000_000_000;

/// A step does not wait for a peer last seen farther than `comm_range_m` plus this
/// (m): what a vehicle may cover between two steps, with room to spare.
pub const WAIT_RANGE_MARGIN_M: f64 = 25.0;

/// A larger jump in a peer's `sequence` is a restart, not a loss.
pub const MAX_SEQUENCE_GAP: u32 = 1000;

/// Per agent: its last sequence number and what is left of its rate budget.
#[derive(Debug, Clone, Copy)]
struct PeerMeta {
    last_sequence: Option<u32>,
    budget: u32,
    /// When it was last heard from (the node's arrival counter).
    heard: u64,
}

/// The last message accepted from one agent, `(stamp ns, sequence)`: what a newer
/// one must beat (`require_signatures`).
type Accepted = BTreeMap<String, (i64, u32)>;

/// Whether a message at `stamp` with `sequence` is newer than the last accepted one,
/// `last`: a later stamp, or the same stamp and a sequence 1 to
/// [`MAX_SEQUENCE_GAP`] ahead (wrapping).
pub fn is_fresh(stamp: i64, sequence: u32, last: Option<(i64, u32)>) -> bool {
    let Some((last_stamp, last_sequence)) = last else {
        return true;
    };
    let ahead = sequence.wrapping_sub(last_sequence);
    stamp > last_stamp || (stamp == last_stamp && (1..=MAX_SEQUENCE_GAP).contains(&ahead))
}

/// The trust store's verdict on one message (`require_signatures`), cheapest check
/// first: `Err((reason, detail))` to drop it. `agent_type` is the message's.
/// Records nothing: the caller notes an accepted message in `accepted`.
pub fn authenticate<T: Signed>(
    trust: &TrustStore,
    ego: &str,
    accepted: &BTreeMap<String, (i64, u32)>,
    agent_type: u8,
    msg: &mut T,
) -> std::result::Result<(), (&'static str, String)> {
    let id = msg.agent_id().to_owned();
    let (stamp, sequence) = (msg.stamp_ns(), msg.sequence());
    let what = format!("{} of {id} at {stamp} ns", short_type(T::TYPE_NAME));
    let Some(entry) = trust.get(&id) else {
        return Err((
            "unknown_agent",
            format!("{what}: {id:?} is not in the trust store"),
        ));
    };
    if let Some(role) = entry.role {
        if AgentType::from_code(agent_type) != Some(role) {
            return Err((
                "wrong_role",
                format!("{what}: agent_type {agent_type}, the trust store lists {id} as {role}"),
            ));
        }
    }
    let forged = |e: AuthError| {
        if id == ego {
            (
                "spoofed_ego",
                format!("{what}: claims the ego's id, {e} (not from the ego's key)"),
            )
        } else {
            ("bad_signature", format!("{what}: {e}"))
        }
    };
    match msg.signature().len() {
        0 => return Err(forged(AuthError::Unsigned)),
        auth::SIGNATURE_LEN => {}
        len => return Err(forged(AuthError::SignatureLength { len })),
    }
    let last = accepted.get(&id).copied();
    if !is_fresh(stamp, sequence, last) {
        let (ls, lq) = last.unwrap_or_default();
        return Err((
            "replay",
            format!(
                "{what}: sequence {sequence} is not newer than the last accepted, {lq} at {ls} ns"
            ),
        ));
    }
    auth::verify(msg, &entry.public_key).map_err(forged)
}

/// `BevFeature` of `v2xpnp_msgs/msg/BevFeature`.
fn short_type(type_name: &str) -> &str {
    type_name.rsplit('/').next().unwrap_or(type_name)
}

/// How the fusion node's log and `/diagnostics` name the ego's own features, an
/// input of their own in its [`InputWatch`]: `/v2x/bev_features from cav1`.
pub fn ego_features_input(features_topic: &str, ego: &str) -> String {
    format!("{features_topic} from {ego}")
}

/// Resolves the topic parameters of a fusion node in its namespace.
///
/// # Errors
///
/// An invalid topic name.
pub fn resolve_topics(cfg: &NodeConfig, p: &mut FusionNodeParams) -> Result<()> {
    for t in [
        &mut p.features_topic,
        &mut p.states_topic,
        &mut p.map_topic,
        &mut p.objects_topic,
        &mut p.markers_topic,
        &mut p.diagnostics_topic,
        &mut p.processing_time_topic,
    ] {
        *t = cfg.resolve_topic(t)?;
    }
    Ok(())
}

/// What one fusion step did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FusionReport {
    /// The step's stamp (the ego feature's), ns.
    pub stamp_ns: i64,
    /// Peers fused (agent ids, sorted), the ego not included.
    pub fused: Vec<String>,
    /// Peers dropped with the reason (sorted by id).
    pub dropped: Vec<(String, &'static str)>,
    /// Detections published.
    pub detections: usize,
    /// Publisher's wall clock to this node taking the ego's feature (ns).
    pub receive_ns: Option<u64>,
    /// Decoding every payload used.
    pub decode: Duration,
    /// The fusion network, decoding and NMS.
    pub inference: Duration,
    /// Building and publishing the objects and markers.
    pub publish: Duration,
    /// This node's wall clock when the objects were published (ns since the epoch).
    pub published_wall_ns: u64,
}

impl FusionReport {
    /// Logs this step at debug level on the target [`crate::node::TIMING_TARGET`], one
    /// machine-readable line: `fusion cav1 stamp_ns=.. receive_us=.. decode_us=..
    /// inference_us=.. publish_us=.. detections=.. fused=rsu1,rsu2
    /// dropped=cav2:out_of_range published_wall_ns=..` (`receive_us` of the ego's
    /// feature, -1 when unknown).
    pub fn log(&self, ego_id: &str) {
        tracing::debug!(
            target: crate::node::TIMING_TARGET,
            "fusion {ego_id} stamp_ns={} receive_us={} decode_us={} inference_us={} \
             publish_us={} detections={} fused={} dropped={} published_wall_ns={}",
            self.stamp_ns,
            self.receive_ns.map_or(-1, |r| (r / 1000) as i64),
            self.decode.as_micros(),
            self.inference.as_micros(),
            self.publish.as_micros(),
            self.detections,
            self.fused.join(","),
            self.dropped
                .iter()
                .map(|(id, why)| format!("{id}:{why}"))
                .collect::<Vec<_>>()
                .join(","),
            self.published_wall_ns
        );
    }
}

/// Counters of a fusion node.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct FusionStats {
    /// Features received (all agents).
    pub features: u64,
    /// Steps published.
    pub steps: u64,
    /// Peer features fused over all steps.
    pub peers_fused: u64,
}

#[derive(Debug)]
struct Received {
    msg: BevFeature,
    receive_ns: Option<u64>,
}

/// One agent's decoded feature, as the fusion of `communication` takes it.
#[derive(Debug)]
pub enum LinkInput {
    /// One map (one-step communication).
    OneStep(AgentFeature),
    /// The sender's frames in the model's history slots (multi-step).
    MultiStep(AgentFrames),
}

/// One fusion node over any transport (see the module docs).
#[derive(Debug)]
pub struct FusionNode<'r> {
    p: FusionNodeParams,
    runtime: &'r Runtime,
    clock: Box<dyn Clock>,
    features: TypedSubscriber<BevFeature>,
    states: TypedSubscriber<AgentState>,
    map_sub: TypedSubscriber<VectorMap>,
    objects: TypedPublisher<PredictedObjects>,
    markers: TypedPublisher<MarkerArray>,
    peers: BTreeMap<String, VecDeque<Received>>,
    peer_states: BTreeMap<String, AgentState>,
    /// Sequence and rate budget per agent (the ego included).
    meta: BTreeMap<String, PeerMeta>,
    /// Arrivals so far (orders [`PeerMeta::heard`]).
    arrivals: u64,
    /// What a feature of this node's model and communication must declare.
    expected: feature::Expected,
    map: Option<Vec<MapPolyline>>,
    pending: Option<(Received, Instant)>,
    last_ego_ns: Option<i64>,
    drops: Drops,
    stats: FusionStats,
    last: Option<FusionReport>,
    tally: BTreeMap<(String, &'static str), u64>,
    warm: bool,
    watch: InputWatch,
    /// Features, states, map, the ego's own features in [`FusionNode::watch`].
    watched: [InputId; 4],
    diag: Diagnostics,
    /// Stable object ids.
    tracker: Tracker,
    /// Parameters set at run time, and the generation applied.
    live: Option<(Arc<LiveParams<FusionNodeParams>>, u64)>,
    /// With `require_signatures`: the agents heard, their keys.
    trust: Option<TrustStore>,
    /// The last feature and the last state accepted per agent (signed mode).
    accepted_features: Accepted,
    accepted_states: Accepted,
}

impl<'r> FusionNode<'r> {
    /// Creates the node's endpoints on `transport` (`p`'s topics absolute, `p`
    /// valid); `name` prefixes its logs.
    ///
    /// # Errors
    ///
    /// When an endpoint cannot be created, or with `require_signatures` when the
    /// trust store does not load or does not list the ego.
    pub fn new(
        name: &str,
        p: FusionNodeParams,
        runtime: &'r Runtime,
        transport: &dyn Transport,
        clock: Box<dyn Clock>,
    ) -> Result<Self> {
        let trust = if p.require_signatures {
            let store = TrustStore::load(std::path::Path::new(&p.trust_store))?;
            check(store.contains(&p.agent_id), name, || {
                format!(
                    "`trust_store` {} does not list the ego {} (its own features are \
                     signed too)",
                    p.trust_store, p.agent_id
                )
            })?;
            tracing::info!(
                "{name}: signed features required, {} agents trusted ({}) from {}",
                store.len(),
                store.ids().collect::<Vec<_>>().join(","),
                p.trust_store
            );
            Some(store)
        } else {
            if !p.trust_store.is_empty() {
                tracing::warn!(
                    "{name}: trust_store {} is not checked: require_signatures is false",
                    p.trust_store
                );
            }
            None
        };
        let (in_qos, map_qos) = (Qos::reliable(32), Qos::transient_local());
        let mut features = transport.subscriber::<BevFeature>(&p.features_topic, &in_qos)?;
        let (c, h, w) = runtime.link_shape();
        let history = runtime.cfg().temporal.history_frames.max(1) as u32;
        let link = |max_frames| feature::Expected {
            channels: c as u32,
            height: h as u32,
            width: w as u32,
            max_frames,
        };
        // The wire bound admits both communications (the other kind is dropped by
        // name, `communication`); the shape check is this node's.
        features.set_max_bytes(link(history).max_message_bytes());
        let expected = link(match p.communication {
            Communication::OneStep => 1,
            Communication::MultiStep => history,
        });
        let states = transport.subscriber::<AgentState>(&p.states_topic, &in_qos)?;
        let map_sub = transport.subscriber::<VectorMap>(&p.map_topic, &map_qos)?;
        let now = Instant::now();
        let mut watch = InputWatch::new(name);
        let watched = [
            watch.add(
                &p.features_topic,
                BevFeature::TYPE_NAME,
                &in_qos,
                &format!("the ego's own ({}) opens each step", p.agent_id),
                now,
            ),
            watch.add(&p.states_topic, AgentState::TYPE_NAME, &in_qos, "", now),
            watch.add(
                &p.map_topic,
                VectorMap::TYPE_NAME,
                &map_qos,
                "fusing without a map meanwhile",
                now,
            ),
            // The peers' features may keep coming while the ego's stop: nothing is
            // fused then, so the ego's own are the main input.
            watch.add(
                &ego_features_input(&p.features_topic, &p.agent_id),
                BevFeature::TYPE_NAME,
                &in_qos,
                &format!(
                    "nothing is fused without the ego's own features (is {}'s agent node running?)",
                    p.agent_id
                ),
                now,
            ),
        ];
        let objects =
            transport.publisher::<PredictedObjects>(&p.objects_topic, &Qos::reliable(10))?;
        let markers = transport.publisher::<MarkerArray>(&p.markers_topic, &Qos::reliable(10))?;
        let diag = Diagnostics::new(
            transport,
            name,
            &p.agent_id,
            p.step_budget_ms,
            &p.diagnostics_topic,
            &p.processing_time_topic,
        )?;
        let tracker = Tracker::new(
            &p.agent_id,
            TrackerConfig {
                gate_m: p.track_gate_m,
                max_missed: p.track_max_missed,
                period_secs: runtime.cfg().head.future_period_secs,
            },
        );
        Ok(Self {
            p,
            runtime,
            clock,
            features,
            states,
            map_sub,
            objects,
            markers,
            peers: BTreeMap::new(),
            peer_states: BTreeMap::new(),
            meta: BTreeMap::new(),
            arrivals: 0,
            expected,
            map: None,
            pending: None,
            last_ego_ns: None,
            drops: Drops::new(name),
            stats: FusionStats::default(),
            last: None,
            tally: BTreeMap::new(),
            warm: false,
            watch,
            watched,
            diag,
            tracker,
            live: None,
            trust,
            accepted_features: BTreeMap::new(),
            accepted_states: BTreeMap::new(),
        })
    }

    /// Follows the parameters in `live` (the parameter services set them): the
    /// settable ones ([`FusionNodeParams::SETTABLE`]) take effect at the next
    /// [`FusionNode::spin_once`].
    pub fn follow(&mut self, live: Arc<LiveParams<FusionNodeParams>>) {
        self.live = Some((live, 0));
    }

    /// The parameters in effect (topics resolved).
    pub fn params(&self) -> &FusionNodeParams {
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
        let p = &mut self.p;
        p.comm_range_m = new.comm_range_m;
        p.max_delay_secs = new.max_delay_secs;
        p.min_score = new.min_score;
        p.track_gate_m = new.track_gate_m;
        p.track_max_missed = new.track_max_missed;
        p.step_budget_ms = new.step_budget_ms;
        self.diag.set_budget_ms(p.step_budget_ms);
        self.tracker.set_config(TrackerConfig {
            gate_m: p.track_gate_m,
            max_missed: p.track_max_missed,
            ..*self.tracker.config()
        });
    }

    /// What was dropped, by reason.
    pub fn drops(&self) -> &Drops {
        &self.drops
    }

    /// Counters.
    pub fn stats(&self) -> FusionStats {
        self.stats
    }

    /// The last step's report.
    pub fn last_report(&self) -> Option<&FusionReport> {
        self.last.as_ref()
    }

    /// Per peer and outcome (`fused` or a drop reason), how many steps:
    /// `cav2 out_of_range=6, rsu1 fused=5, ...`.
    pub fn peer_summary(&self) -> String {
        self.tally
            .iter()
            .map(|((id, what), n)| format!("{id} {what}={n}"))
            .collect::<Vec<_>>()
            .join(", ")
    }

    /// Whether the vector map has arrived.
    pub fn has_map(&self) -> bool {
        self.map.is_some()
    }

    /// Waits up to `timeout` for features, handles everything that arrived and fuses
    /// the ego's step when it is ready; returns the number of steps published.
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
        let mut got = Vec::new();
        let drops = &mut self.drops;
        match self.features.recv_timeout(timeout) {
            Ok(Some(m)) => got.push(m),
            Ok(None) => {}
            Err(e @ TransportError::Decode { .. }) => drops.drop("bad_feature", e),
            Err(e @ TransportError::TooLarge { .. }) => drops.drop("too_large", e),
            Err(e) => drops.drop("transport", e),
        }
        drain(
            &mut self.features,
            |m| got.push(m),
            |e| match e {
                TransportError::Decode { .. } => drops.drop("bad_feature", e),
                TransportError::TooLarge { .. } => drops.drop("too_large", e),
                _ => drops.drop("transport", e),
            },
        );
        self.watch.seen(self.watched[0], got.len(), Instant::now());
        // States are published before features: take the ones that came with these.
        self.drain_side_inputs();
        for m in got {
            let receive_ns = m
                .info
                .source_time_ns
                .map(|s| m.info.receive_time_ns.saturating_sub(s));
            self.on_feature(Received {
                msg: m.msg,
                receive_ns,
            });
        }
        if self.pending_ready() {
            self.fuse_pending();
        }
        Ok((self.stats.steps - before) as usize)
    }

    /// Publishes the `/diagnostics` status now ([`FusionNode::spin_once`] does once a
    /// second), and returns it.
    pub fn publish_diagnostics(&mut self) -> v2xpnp_msgs::diagnostic_msgs::DiagnosticStatus {
        self.publish_diagnostics_at(Instant::now())
    }

    /// [`FusionNode::publish_diagnostics`] as at `now` (tests look ahead of the
    /// wall clock: an input silent for 5 s without waiting 5 s).
    pub fn publish_diagnostics_at(
        &mut self,
        now: Instant,
    ) -> v2xpnp_msgs::diagnostic_msgs::DiagnosticStatus {
        const PEER_SELECTION: &[&str] = &["mode", "stale", "future", "out_of_range", "capacity"];
        let fused = self.last.as_ref().map_or(&[][..], |r| &r.fused[..]);
        let mut known: Vec<&str> = self
            .peers
            .keys()
            .chain(self.peer_states.keys())
            .map(String::as_str)
            .filter(|id| *id != self.p.agent_id)
            .collect();
        known.sort_unstable();
        known.dedup();
        let extra = vec![
            kv("peers_fused_last_step", fused.len()),
            kv("peers_fused", fused.join(",")),
            kv("peers_known", known.len()),
            kv("peers_known_ids", known.join(",")),
            kv(
                "signatures",
                self.trust.as_ref().map_or_else(
                    || "not checked".to_string(),
                    |t| format!("required ({} agents trusted)", t.len()),
                ),
            ),
        ];
        let inputs = diagnostics::Inputs {
            watch: &self.watch,
            main: self.watched[3],
            drops: &self.drops,
            expected: PEER_SELECTION,
        };
        let status = self.diag.status(now, inputs, extra);
        let stamp = self
            .clock
            .now_ns()
            .unwrap_or_else(|| crate::transport::now_ns() as i64);
        if let Err(e) = self.diag.publish(now, stamp, status.clone()) {
            self.drops.drop("publish", e);
        }
        status
    }

    /// Fuses the pending step, if any, with what has arrived (at shutdown, in tests).
    pub fn flush(&mut self) -> usize {
        let before = self.stats.steps;
        self.drain_side_inputs();
        self.fuse_pending();
        (self.stats.steps - before) as usize
    }

    /// Runs until `stop` is set, then fuses a pending step.
    ///
    /// # Errors
    ///
    /// As [`FusionNode::spin_once`].
    pub fn run(&mut self, stop: &AtomicBool) -> Result<()> {
        while !stop.load(Ordering::SeqCst) {
            self.spin_once(Duration::from_millis(20))?;
        }
        self.flush();
        Ok(())
    }

    fn reset(&mut self, why: &str) {
        tracing::warn!("{}: {why}: forgetting every feature", self.p.agent_id);
        self.peers.clear();
        self.peer_states.clear();
        self.meta.clear();
        self.accepted_features.clear();
        self.accepted_states.clear();
        self.pending = None;
        self.last_ego_ns = None;
        self.warm = false;
    }

    fn drain_side_inputs(&mut self) {
        let mut states = Vec::new();
        let mut maps = Vec::new();
        let drops = &mut self.drops;
        drain(
            &mut self.states,
            |m| states.push(m.msg),
            |e| drops.drop("bad_state", e),
        );
        drain(
            &mut self.map_sub,
            |m| maps.push(m.msg),
            |e| drops.drop("bad_map", e),
        );
        let now = Instant::now();
        self.watch.seen(self.watched[1], states.len(), now);
        self.watch.seen(self.watched[2], maps.len(), now);
        for mut s in states {
            let p = &s.pose.position;
            if s.agent_id.is_empty() || ![p.x, p.y, p.z].iter().all(|v| v.is_finite()) {
                self.drops.drop(
                    "bad_state",
                    format!("AgentState of {:?}: no id or a non-finite pose", s.agent_id),
                );
                continue;
            }
            if let Some(trust) = &self.trust {
                let verdict = authenticate(
                    trust,
                    &self.p.agent_id,
                    &self.accepted_states,
                    s.agent_type,
                    &mut s,
                );
                if let Err((reason, detail)) = verdict {
                    self.drops.drop(reason, detail);
                    continue;
                }
                self.accepted_states
                    .insert(s.agent_id.clone(), (s.header.stamp.as_nanos(), s.sequence));
            }
            if !self.peer_states.contains_key(&s.agent_id)
                && self.peer_states.len() >= self.p.max_peers as usize
                && !self.is_trusted(&s.agent_id)
            {
                self.drops.drop(
                    "peer_table_full",
                    format!(
                        "AgentState of {:?}: {} agents' states are tracked already (max_peers)",
                        s.agent_id,
                        self.peer_states.len()
                    ),
                );
                continue;
            }
            self.peer_states.insert(s.agent_id.clone(), s);
        }
        for m in maps {
            self.on_map(m);
        }
        if let Some(jump) = self.clock.take_jump_back() {
            self.reset(&format!(
                "/clock jumped back by {:.3} s",
                jump as f64 * 1e-9
            ));
        }
    }

    fn on_map(&mut self, m: VectorMap) {
        let mut polylines = Vec::with_capacity(m.polylines.len());
        let mut bad = 0usize;
        for p in &m.polylines {
            let pts: Vec<[f64; 2]> = p.points.iter().map(|q| [q.x, q.y]).collect();
            if pts.len() < 2 || !pts.iter().flatten().all(|v| v.is_finite()) {
                bad += 1;
                continue;
            }
            polylines.push((p.lane_type, pts));
        }
        if bad > 0 {
            self.drops.drop(
                "bad_map",
                format!(
                    "map {:?}: {bad} of {} polylines have fewer than 2 points or non-finite ones",
                    m.map_id,
                    m.polylines.len()
                ),
            );
        }
        tracing::info!(
            "{}: vector map {:?} with {} polylines",
            self.p.agent_id,
            m.map_id,
            polylines.len()
        );
        self.map = Some(polylines);
    }

    fn on_feature(&mut self, mut r: Received) {
        self.stats.features += 1;
        let id = r.msg.agent_id.clone();
        let stamp = r.msg.header.stamp.as_nanos();
        if id.is_empty() {
            self.drops
                .drop("bad_feature", "a BevFeature without agent_id");
            return;
        }
        // The ego's own input is alive (in signed mode only once it verified).
        if id == self.p.agent_id && self.trust.is_none() {
            self.watch.seen(self.watched[3], 1, Instant::now());
        }
        // Bounded decoding: the declared sizes against the link's, on the header,
        // before the feature can open a step or replace a buffered one. A feature of
        // another model or communication is dropped by name when a step takes it.
        if r.msg.model_id == self.runtime.model_id
            && r.msg.communication == self.p.communication.code()
        {
            if let Err(e) = feature::check_expected(&r.msg, &self.expected) {
                self.drops
                    .drop("decode", format!("{id} at {stamp} ns, on arrival: {e}"));
                return;
            }
        }
        // Signed mode: only a listed agent's fresh, signed feature goes on (before
        // it can take a peer slot, a rate budget or open a step).
        if let Some(trust) = &self.trust {
            let verdict = authenticate(
                trust,
                &self.p.agent_id,
                &self.accepted_features,
                r.msg.agent_type,
                &mut r.msg,
            );
            if let Err((reason, detail)) = verdict {
                self.drops.drop(reason, detail);
                return;
            }
            self.accepted_features
                .insert(id.clone(), (stamp, r.msg.sequence));
            if id == self.p.agent_id {
                self.watch.seen(self.watched[3], 1, Instant::now());
            }
        }
        let is_ego = id == self.p.agent_id;
        if !is_ego && !self.peers.contains_key(&id) && !self.admit_peer(&id, stamp) {
            return;
        }
        self.arrivals += 1;
        let per_step = self.p.peer_features_per_step;
        let meta = self.meta.entry(id.clone()).or_insert(PeerMeta {
            last_sequence: None,
            budget: per_step,
            heard: 0,
        });
        meta.heard = self.arrivals;
        let seq = r.msg.sequence;
        if let Some(last) = meta.last_sequence.replace(seq) {
            let gap = seq.wrapping_sub(last).wrapping_sub(1);
            if gap > 0 && gap <= MAX_SEQUENCE_GAP {
                self.drops.drop_n(
                    "lost",
                    u64::from(gap),
                    format!(
                        "{id}: sequence {seq} after {last}: {gap} features never arrived \
                         (a subscriber queue overflowed or the network lost them)"
                    ),
                );
            }
        }
        if !is_ego && per_step > 0 {
            if meta.budget == 0 {
                self.drops.drop(
                    "rate_limit",
                    format!(
                        "{id} at {stamp} ns: more than {per_step} features since the ego's \
                         last (peer_features_per_step)"
                    ),
                );
                return;
            }
            meta.budget -= 1;
        }
        if is_ego {
            if let Some(last) = self.last_ego_ns {
                if stamp < last - JUMP_BACK_NS {
                    self.reset(&format!(
                        "the ego's feature stamp jumped back by {:.3} s",
                        (last - stamp) as f64 * 1e-9
                    ));
                } else if stamp <= last {
                    self.drops.drop(
                        "time_backwards",
                        format!("ego feature at {stamp} ns is not newer than {last} ns"),
                    );
                    return;
                }
            }
            self.last_ego_ns = Some(stamp);
            let per_step = self.p.peer_features_per_step;
            for m in self.meta.values_mut() {
                m.budget = per_step;
            }
            if self.pending.is_some() {
                self.fuse_pending();
            }
            self.pending = Some((r, Instant::now()));
            return;
        }
        let buf = self.peers.entry(id).or_default();
        if let Some(newest) = buf.back().map(|b| b.msg.header.stamp.as_nanos()) {
            if stamp < newest - JUMP_BACK_NS {
                buf.clear(); // the peer restarted or its bag looped
            }
        }
        buf.retain(|b| b.msg.header.stamp.as_nanos() != stamp);
        let at = buf.partition_point(|b| b.msg.header.stamp.as_nanos() < stamp);
        buf.insert(at, r);
        while buf.len() > PEER_BUFFER {
            buf.pop_front();
        }
    }

    fn is_trusted(&self, id: &str) -> bool {
        self.p.trusted_agents.iter().any(|t| t == id)
    }

    /// Whether a peer not tracked yet may be: there is room under `max_peers`, or it
    /// is trusted and an untrusted peer (the one heard from least recently) makes
    /// room. Drops it (`peer_table_full`) otherwise.
    fn admit_peer(&mut self, id: &str, stamp: i64) -> bool {
        let max = self.p.max_peers as usize;
        if self.peers.len() < max {
            return true;
        }
        if self.is_trusted(id) {
            let victim = self
                .peers
                .keys()
                .filter(|k| !self.is_trusted(k))
                .min_by_key(|k| self.meta.get(*k).map_or(0, |m| m.heard))
                .cloned();
            if let Some(v) = victim {
                tracing::info!(
                    "{}: trusted peer {id} evicts untrusted {v} from the full peer table",
                    self.p.agent_id
                );
                self.peers.remove(&v);
                self.meta.remove(&v);
                return true;
            }
        }
        self.drops.drop(
            "peer_table_full",
            format!(
                "{id} at {stamp} ns: {} peers are tracked already (max_peers)",
                self.peers.len()
            ),
        );
        false
    }

    /// Forgets the peers with nothing from the last [`PEER_FORGET_NS`] before `t`.
    fn forget_silent_peers(&mut self, t: i64) {
        let horizon = t.saturating_sub(PEER_FORGET_NS);
        self.peers.retain(|_, b| {
            b.back()
                .is_some_and(|r| r.msg.header.stamp.as_nanos() >= horizon)
        });
        self.peer_states
            .retain(|_, s| s.header.stamp.as_nanos() >= horizon);
        let me = &self.p.agent_id;
        let (peers, states) = (&self.peers, &self.peer_states);
        self.meta
            .retain(|id, _| id == me || peers.contains_key(id) || states.contains_key(id));
    }

    fn max_delay_ns(&self) -> i64 {
        (self.p.max_delay_secs * 1e9).round() as i64
    }

    /// Whether the pending step has every expected peer, or waited long enough.
    fn pending_ready(&mut self) -> bool {
        let Some((ego, since)) = &self.pending else {
            return false;
        };
        let t = ego.msg.header.stamp.as_nanos();
        if since.elapsed() >= PEER_WAIT {
            return true;
        }
        if !self.warm {
            // The first step after the start: which peers exist is not known yet.
            return false;
        }
        let max_delay = self.max_delay_ns();
        let ego_pose = Pose2::of_pose(&ego.msg.pose);
        let wait_range = self.p.comm_range_m + WAIT_RANGE_MARGIN_M;
        let only_trusted = !self.p.trusted_agents.is_empty();
        let mut ids: Vec<&String> = self.peers.keys().chain(self.peer_states.keys()).collect();
        ids.sort();
        ids.dedup();
        for id in ids {
            if *id == self.p.agent_id || (only_trusted && !self.is_trusted(id)) {
                continue;
            }
            let last_pose = self
                .peers
                .get(id)
                .and_then(|b| b.back())
                .map(|b| &b.msg.pose)
                .or(self.peer_states.get(id).map(|s| &s.pose));
            let far = |p: &v2xpnp_msgs::geometry_msgs::Pose| {
                let d = ego_pose.distance(&Pose2::of_pose(p));
                d.is_nan() || d > wait_range
            };
            if last_pose.is_some_and(far) {
                continue;
            }
            let newest = self
                .peers
                .get(id)
                .and_then(|b| b.back())
                .map(|b| (b.msg.header.stamp.as_nanos(), b.msg.agent_type));
            let state = self.peer_states.get(id);
            let agent_type = newest
                .map(|n| n.1)
                .or(state.map(|s| s.agent_type))
                .and_then(AgentType::from_code);
            if !agent_type.is_some_and(|a| self.p.collaboration_mode.accepts(a)) {
                continue;
            }
            let has_step = newest.is_some_and(|(s, _)| s >= t - STEP_MATCH_NS);
            if has_step {
                continue;
            }
            let announced = state.is_some_and(|s| s.header.stamp.as_nanos() >= t - STEP_MATCH_NS);
            let recent = newest.is_some_and(|(s, _)| s >= t - max_delay - STEP_MATCH_NS);
            if announced || recent {
                return false;
            }
        }
        true
    }

    fn decode_link(&self, msg: &BevFeature) -> std::result::Result<LinkInput, String> {
        decode_link(self.runtime, self.p.communication, msg)
    }

    fn fuse_pending(&mut self) {
        let Some((ego, _)) = self.pending.take() else {
            return;
        };
        let t = ego.msg.header.stamp.as_nanos();
        let t0 = Instant::now();
        self.forget_silent_peers(t);
        let me = self.p.agent_id.clone();
        if ego.msg.model_id != self.runtime.model_id {
            self.drops.drop(
                "model_id",
                format!(
                    "{me} (ego) at {t} ns: model_id {:?}, this node runs {:?}",
                    ego.msg.model_id, self.runtime.model_id
                ),
            );
            return;
        }
        let want = self.p.communication;
        if ego.msg.communication != want.code() {
            self.drops.drop(
                "communication",
                format!(
                    "{me} (ego) at {t} ns: {}, this node expects {want}",
                    communication_name(ego.msg.communication)
                ),
            );
            return;
        }
        let ego_feature = match self.decode_link(&ego.msg) {
            Ok(f) => f,
            Err(e) => {
                self.drops
                    .drop("decode", format!("{me} (ego) at {t} ns: {e}"));
                return;
            }
        };
        let ego_pose = Pose2::of_pose(&ego.msg.pose);
        let max_delay = self.max_delay_ns();
        let mut report = FusionReport {
            stamp_ns: t,
            receive_ns: ego.receive_ns,
            ..Default::default()
        };
        // (untrusted, distance, id, feature): decoded in this order further down.
        let mut ranked: Vec<(bool, f64, &String, &BevFeature)> = Vec::new();
        let mut dropped: Vec<(String, &'static str, String)> = Vec::new();
        for (id, buf) in &self.peers {
            let Some(r) = buf
                .iter()
                .rev()
                .find(|b| b.msg.header.stamp.as_nanos() <= t + STEP_MATCH_NS)
                .or(buf.front())
            else {
                continue;
            };
            let m = &r.msg;
            let s = m.header.stamp.as_nanos();
            let Some(agent_type) = AgentType::from_code(m.agent_type) else {
                dropped.push((
                    id.clone(),
                    "decode",
                    format!("unknown agent_type {}", m.agent_type),
                ));
                continue;
            };
            if !self.p.collaboration_mode.accepts(agent_type) {
                dropped.push((
                    id.clone(),
                    "mode",
                    format!(
                        "{agent_type:?} peers are not fused in {:?}",
                        self.p.collaboration_mode
                    ),
                ));
                continue;
            }
            if m.model_id != self.runtime.model_id {
                dropped.push((
                    id.clone(),
                    "model_id",
                    format!(
                        "model_id {:?}, this node runs {:?}",
                        m.model_id, self.runtime.model_id
                    ),
                ));
                continue;
            }
            if m.communication != want.code() {
                dropped.push((
                    id.clone(),
                    "communication",
                    format!(
                        "{}, this node expects {want}",
                        communication_name(m.communication)
                    ),
                ));
                continue;
            }
            if t - s > max_delay {
                dropped.push((
                    id.clone(),
                    "stale",
                    format!(
                        "feature at {s} ns is {:.3} s older than the ego's",
                        (t - s) as f64 * 1e-9
                    ),
                ));
                continue;
            }
            if s - t > max_delay {
                dropped.push((
                    id.clone(),
                    "future",
                    format!(
                        "feature at {s} ns is {:.3} s after the ego's",
                        (s - t) as f64 * 1e-9
                    ),
                ));
                continue;
            }
            let pose = Pose2::of_pose(&m.pose);
            let d = ego_pose.distance(&pose);
            if d.is_nan() || d > self.p.comm_range_m {
                dropped.push((
                    id.clone(),
                    "out_of_range",
                    format!(
                        "{d:.1} m from the ego (comm_range_m {})",
                        self.p.comm_range_m
                    ),
                ));
                continue;
            }
            ranked.push((!self.is_trusted(id), d, id, m));
        }
        // Trusted peers first, then the nearest; decoded only until the model's
        // agents are filled (a peer that fails to decode makes room for the next).
        ranked.sort_by(|a, b| a.0.cmp(&b.0).then(a.1.total_cmp(&b.1)).then(a.2.cmp(b.2)));
        let capacity = self.runtime.cfg().fusion.max_agents.saturating_sub(1);
        let mut candidates: Vec<(String, LinkInput)> = Vec::new();
        for (untrusted, d, id, m) in ranked {
            if candidates.len() >= capacity {
                let whom = if untrusted { "" } else { "trusted " };
                dropped.push((
                    id.clone(),
                    "capacity",
                    format!(
                        "{whom}peer {d:.1} m away, beyond the {capacity} peers the model fuses \
                         (trusted first, then the nearest)"
                    ),
                ));
                continue;
            }
            match self.decode_link(m) {
                Ok(f) => candidates.push((id.clone(), f)),
                Err(e) => dropped.push((id.clone(), "decode", e)),
            }
        }
        for (id, reason, detail) in &dropped {
            self.drops
                .drop(reason, format!("{id} at step {t} ns: {detail}"));
            report.dropped.push((id.clone(), reason));
        }
        let mut agents = vec![ego_feature];
        for (id, a) in candidates {
            report.fused.push(id);
            agents.push(a);
        }
        report.fused.sort();
        report.dropped.sort();
        self.warm = true;
        for id in &report.fused {
            *self.tally.entry((id.clone(), "fused")).or_insert(0) += 1;
        }
        for (id, reason) in &report.dropped {
            *self.tally.entry((id.clone(), reason)).or_insert(0) += 1;
        }
        let t1 = Instant::now();
        let detections: Vec<Detection> = match self.fuse(agents) {
            Ok(d) => d,
            Err(e) => {
                self.drops.drop("inference", format!("step at {t} ns: {e}"));
                return;
            }
        };
        let t2 = Instant::now();
        let min_score = self.p.min_score;
        let detections: Vec<Detection> = detections
            .into_iter()
            .filter(|d| f64::from(d.score) >= min_score)
            .collect();
        let period = self.runtime.cfg().head.future_period_secs;
        let ids = self.tracker.step(t, &observations(&detections));
        let objects = predicted_objects(&detections, &ids, t, period);
        let marks = markers(&detections, t);
        if let Err(e) = self.objects.publish(&objects) {
            self.drops.drop("publish", e);
        }
        if let Err(e) = self.markers.publish(&marks) {
            self.drops.drop("publish", e);
        }
        let t3 = Instant::now();
        self.stats.steps += 1;
        self.stats.peers_fused += report.fused.len() as u64;
        report.detections = detections.len();
        report.decode = t1 - t0;
        report.inference = t2 - t1;
        report.publish = t3 - t2;
        report.published_wall_ns = crate::transport::now_ns();
        report.log(&self.p.agent_id);
        if let Err(e) = self.diag.step(t, t3 - t0) {
            self.drops.drop("publish", e);
        }
        self.last = Some(report);
    }

    /// Fuses `agents` (the ego first, every one decoded for this node's
    /// communication).
    fn fuse(&self, agents: Vec<LinkInput>) -> std::result::Result<Vec<Detection>, String> {
        let map = self.map.as_deref();
        let mixed = || "features of both communications in one step".to_string();
        let result = match self.p.communication {
            Communication::OneStep => {
                let features = agents
                    .into_iter()
                    .map(|a| match a {
                        LinkInput::OneStep(f) => Ok(f),
                        LinkInput::MultiStep(_) => Err(mixed()),
                    })
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                self.runtime.fuse(&features, map)
            }
            Communication::MultiStep => {
                let frames = agents
                    .into_iter()
                    .map(|a| match a {
                        LinkInput::MultiStep(f) => Ok(f),
                        LinkInput::OneStep(_) => Err(mixed()),
                    })
                    .collect::<std::result::Result<Vec<_>, _>>()?;
                self.runtime.fuse_multi_step(&frames, map)
            }
        };
        result.map_err(|e| e.to_string())
    }
}

/// A `BevFeature.communication` code in words.
fn communication_name(code: u8) -> String {
    Communication::from_code(code).map_or_else(
        || format!("communication {code}"),
        |c| format!("a {c} feature"),
    )
}

/// The history slot (0 the oldest of `t`, `t - 1` the current one) of each of a
/// multi-step feature's frames, from their stamps (oldest first, the last the
/// newest): the step `k` periods before the newest whose stamp is within a quarter
/// period of the frame's; a frame near none of the `t` steps, or two in one slot,
/// are refused.
pub fn multi_step_slots(
    stamps_ns: &[i64],
    t: usize,
    period_ns: i64,
) -> std::result::Result<Vec<usize>, String> {
    let (Some(&newest), true) = (stamps_ns.last(), period_ns > 0) else {
        return Err("no frame".into());
    };
    let mut taken = vec![false; t];
    let mut out = Vec::with_capacity(stamps_ns.len());
    for (i, &s) in stamps_ns.iter().enumerate() {
        let age = newest - s;
        let back = (age + period_ns / 2).div_euclid(period_ns);
        let off = (age - back * period_ns).abs();
        if back < 0 || back >= t as i64 || off > period_ns / 4 {
            return Err(format!(
                "frame {i} at {s} ns is {:.3} s before the newest: not one of the model's {t}                  steps {:.3} s apart (within a quarter period)",
                age as f64 * 1e-9,
                period_ns as f64 * 1e-9
            ));
        }
        let slot = t - 1 - back as usize;
        if std::mem::replace(&mut taken[slot], true) {
            return Err(format!(
                "frame {i} at {s} ns falls into the step {back} periods back, as an earlier frame"
            ));
        }
        out.push(slot);
    }
    Ok(out)
}

// ---------------------------------------------------------------------------------
// Parameters
// ---------------------------------------------------------------------------------

/// The parameters of `fusion_node` (one per ego).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct FusionNodeParams {
    /// The ego's agent id: its own BevFeature is the fusion's anchor (`cav1`).
    pub agent_id: String,
    /// The ego's type.
    pub agent_type: AgentType,
    /// The ego's V2X-Real index.
    pub agent_index: i64,
    /// Which peers are fused: `vc`, `ic`, `v2v` or `i2i`.
    pub collaboration_mode: CollaborationMode,
    /// BevFeature input.
    pub features_topic: String,
    /// AgentState input.
    pub states_topic: String,
    /// VectorMap input (transient-local).
    pub map_topic: String,
    /// autoware_perception_msgs/PredictedObjects output (frame `map`).
    pub objects_topic: String,
    /// visualization_msgs/MarkerArray output.
    pub markers_topic: String,
    /// Peers farther than this from the ego are dropped, in metres.
    pub comm_range_m: f64,
    /// Peer features older than this relative to the ego's newest are dropped, in
    /// seconds.
    pub max_delay_secs: f64,
    /// What the features carry and how they are fused: `one_step` (one fused map per
    /// agent; the product) or `multi_step` (every frame's map; time fused here). A
    /// feature of the other kind is dropped (`communication`).
    pub communication: Communication,
    /// Model configuration YAML.
    pub model_config: String,
    /// Safetensors weights; empty: untrained (random) weights, with a warning.
    pub weights: String,
    /// `iceoryx2` or `dds`.
    pub transport: TransportKind,
    /// `cpu`, `cuda` or `cuda:N`.
    pub device: String,
    /// A step (decode, fusion, publish) longer than this is a `WARN` on
    /// `/diagnostics` (ms; the default is one period of the agents' default 2 Hz).
    pub step_budget_ms: f64,
    /// diagnostic_msgs/DiagnosticArray output, once a second.
    pub diagnostics_topic: String,
    /// tier4_debug_msgs/Float64Stamped output, each step's time in ms (private to
    /// the node: `/cav1/fusion_node/debug/processing_time_ms`).
    pub processing_time_topic: String,
    /// Largest distance between an object's predicted position and a detection that
    /// keeps the object's id, in metres.
    pub track_gate_m: f64,
    /// Steps an object without a detection keeps its id (coasting on its
    /// prediction).
    pub track_max_missed: u32,
    /// Detections scoring below this are not published (0: every detection the
    /// model keeps, above its configuration's `post.score_threshold`).
    pub min_score: f64,
    /// Peers fused before any other (nearer) one, never evicted from the peer table,
    /// and, when set, the only peers a step waits for (agent ids; empty: none).
    pub trusted_agents: Vec<String>,
    /// Most peers tracked at once (features and states alike); a new one beyond is
    /// dropped (`peer_table_full`) unless it is trusted.
    pub max_peers: u32,
    /// Most features taken from one peer between two of the ego's features; more
    /// are dropped (`rate_limit`). 0: no limit.
    pub peer_features_per_step: u32,
    /// The trust store file (`crate::trust`: agent id -> Ed25519 public key, role),
    /// read at start with `require_signatures`; empty: none.
    pub trust_store: String,
    /// Fuse only the trust store's agents, and only their signed, fresh features
    /// and states (`unknown_agent`, `wrong_role`, `bad_signature`, `spoofed_ego`,
    /// `replay`); false (the default): nothing is checked, for recordings made
    /// before signatures.
    pub require_signatures: bool,
}

impl Default for FusionNodeParams {
    fn default() -> Self {
        FusionNodeParams {
            agent_id: String::new(),
            agent_type: AgentType::Cav,
            agent_index: 0,
            collaboration_mode: CollaborationMode::Vc,
            features_topic: topics::BEV_FEATURES.into(),
            states_topic: topics::AGENT_STATES.into(),
            map_topic: topics::MAP.into(),
            objects_topic: topics::OBJECTS.into(),
            markers_topic: topics::MARKERS.into(),
            comm_range_m: 50.0,
            max_delay_secs: 0.5,
            communication: Communication::OneStep,
            model_config: "models/configs/lite.yaml".into(),
            weights: String::new(),
            transport: TransportKind::Iceoryx2,
            device: "cpu".into(),
            step_budget_ms: 500.0,
            diagnostics_topic: topics::DIAGNOSTICS.into(),
            processing_time_topic: topics::PROCESSING_TIME.into(),
            track_gate_m: 2.5,
            track_max_missed: 2,
            min_score: 0.0,
            trusted_agents: Vec::new(),
            max_peers: 32,
            peer_features_per_step: 4,
            trust_store: String::new(),
            require_signatures: false,
        }
    }
}

impl NodeParams for FusionNodeParams {
    const SETTABLE: &'static [Settable] = &[
        Settable {
            name: "comm_range_m",
            description: "peers farther than this from the ego are dropped (m)",
            constraints: "> 0",
        },
        Settable {
            name: "max_delay_secs",
            description: "peer features older than this relative to the ego's are dropped (s)",
            constraints: ">= 0",
        },
        Settable {
            name: "min_score",
            description: "detections scoring below this are not published",
            constraints: "in [0, 1]",
        },
        Settable {
            name: "track_gate_m",
            description: "a detection this close to an object's prediction keeps its id (m)",
            constraints: "> 0",
        },
        Settable {
            name: "track_max_missed",
            description: "steps an undetected object keeps its id",
            constraints: ">= 0",
        },
        Settable {
            name: "step_budget_ms",
            description: "a step longer than this is a WARN on /diagnostics (ms)",
            constraints: "> 0",
        },
    ];

    fn check(&self, fqn: &str) -> std::result::Result<(), ParamsError> {
        self.validate(fqn)
    }
}

impl FusionNodeParams {
    /// Checks what types alone cannot: the ego id is set, its index and type agree,
    /// the mode fits the ego's type, range and delay are sensible.
    ///
    /// # Errors
    ///
    /// [`ParamsError::Invalid`] naming `node` and the parameter.
    pub fn validate(&self, node: &str) -> std::result::Result<(), ParamsError> {
        check_agent(node, &self.agent_id, self.agent_type, self.agent_index)?;
        let mode = self.collaboration_mode;
        check(mode.ego_type() == self.agent_type, node, || {
            format!(
                "`collaboration_mode` {mode} needs an ego of type {}, `agent_type` is {}",
                mode.ego_type(),
                self.agent_type
            )
        })?;
        check(
            self.comm_range_m.is_finite() && self.comm_range_m > 0.0,
            node,
            || format!("`comm_range_m` must be > 0, got {}", self.comm_range_m),
        )?;
        check(
            self.max_delay_secs.is_finite() && self.max_delay_secs >= 0.0,
            node,
            || format!("`max_delay_secs` must be >= 0, got {}", self.max_delay_secs),
        )?;
        check(
            self.track_gate_m.is_finite() && self.track_gate_m > 0.0,
            node,
            || format!("`track_gate_m` must be > 0, got {}", self.track_gate_m),
        )?;
        check((0.0..=1.0).contains(&self.min_score), node, || {
            format!("`min_score` must be in [0, 1], got {}", self.min_score)
        })?;
        check(!self.model_config.is_empty(), node, || {
            "`model_config` must be set".into()
        })?;
        check(self.max_peers >= 1, node, || {
            "`max_peers` must be >= 1, got 0".into()
        })?;
        check(
            !self.trusted_agents.iter().any(|a| a.is_empty()),
            node,
            || "`trusted_agents` holds an empty id".into(),
        )?;
        check(
            self.step_budget_ms.is_finite() && self.step_budget_ms > 0.0,
            node,
            || format!("`step_budget_ms` must be > 0, got {}", self.step_budget_ms),
        )?;
        check(
            !self.require_signatures || !self.trust_store.is_empty(),
            node,
            || "`require_signatures` needs a `trust_store` file".into(),
        )?;
        check_transport(node, self.transport)
    }
}

/// Decodes `msg` into what the fusion of `communication` takes through `runtime`'s
/// link (the caller checked that `msg` is of that communication): the fusion node's
/// decoder, also the demo's for recorded features. The declared sizes are checked
/// against the link's before anything is allocated or decompressed
/// ([`feature::decode_expecting`]).
///
/// # Errors
///
/// The reason, when the payload does not decode or has another shape than the link.
pub fn decode_link(
    runtime: &Runtime,
    communication: Communication,
    msg: &BevFeature,
) -> std::result::Result<LinkInput, String> {
    let (c, h, w) = runtime.link_shape();
    let expected = feature::Expected {
        channels: c as u32,
        height: h as u32,
        width: w as u32,
        max_frames: match communication {
            Communication::OneStep => 1,
            Communication::MultiStep => runtime.cfg().temporal.history_frames.max(1) as u32,
        },
    };
    let map = feature::decode_expecting(msg, &expected).map_err(|e| e.to_string())?;
    let frames = i64::from(map.shape.frames);
    let values = Tensor::f_from_slice(&map.values)
        .and_then(|t| t.f_view([frames, c, h, w]))
        .map_err(|e| e.to_string())?;
    match communication {
        Communication::OneStep => Ok(LinkInput::OneStep(AgentFeature {
            agent_type: msg.agent_type,
            pose: Pose2::of_pose(&msg.pose),
            feature: values.f_squeeze_dim(0).map_err(|e| e.to_string())?,
        })),
        Communication::MultiStep => {
            let cfg = &runtime.cfg().temporal;
            let slots = multi_step_slots(
                &msg.frame_stamps
                    .iter()
                    .map(|s| s.as_nanos())
                    .collect::<Vec<_>>(),
                cfg.history_frames,
                (cfg.frame_period_secs * 1e9).round() as i64,
            )?;
            let mut frames: Vec<Option<SentFrame>> =
                (0..cfg.history_frames).map(|_| None).collect();
            for (i, slot) in slots.into_iter().enumerate() {
                frames[slot] = Some(SentFrame {
                    stamp_ns: msg.frame_stamps[i].as_nanos(),
                    pose: Pose2::of_pose(&msg.frame_poses[i]),
                    feature: values.f_get(i as i64).map_err(|e| e.to_string())?,
                });
            }
            Ok(LinkInput::MultiStep(AgentFrames {
                agent_type: msg.agent_type,
                frames,
            }))
        }
    }
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]

    use super::*;
    use v2xpnp_msgs::auth::SecretKey;
    use v2xpnp_msgs::builtin_interfaces::Time;
    use v2xpnp_msgs::std_msgs::Header;

    fn key(n: u8) -> SecretKey {
        SecretKey::from_seed([n; 32])
    }

    /// cav1 (the ego, any role), cav2 (a CAV), rsu1 (an RSU).
    fn store() -> TrustStore {
        let text = format!(
            "agents:\n{}{}{}",
            TrustStore::entry_line("cav1", &key(1).public_key(), None),
            TrustStore::entry_line("cav2", &key(2).public_key(), Some(AgentType::Cav)),
            TrustStore::entry_line("rsu1", &key(3).public_key(), Some(AgentType::Rsu)),
        );
        TrustStore::parse(&text, "trust.yaml").unwrap()
    }

    fn state(id: &str, ty: AgentType, stamp: i64, sequence: u32, signer: Option<u8>) -> AgentState {
        let mut s = AgentState {
            header: Header::new(Time::from_nanos(stamp), "map"),
            agent_id: id.into(),
            agent_type: ty.code(),
            sequence,
            ..Default::default()
        };
        if let Some(n) = signer {
            auth::sign(&mut s, &key(n)).unwrap();
        }
        s
    }

    fn verdict(accepted: &Accepted, mut s: AgentState) -> std::result::Result<(), &'static str> {
        let ty = s.agent_type;
        authenticate(&store(), "cav1", accepted, ty, &mut s).map_err(|(r, _)| r)
    }

    #[test]
    fn freshness_is_a_later_stamp_or_the_same_stamp_with_a_later_sequence() {
        assert!(is_fresh(5, 0, None));
        assert!(is_fresh(6, 3, Some((5, 3))), "later stamp");
        assert!(is_fresh(6, 0, Some((5, 900))), "a restarted sender");
        assert!(is_fresh(5, 4, Some((5, 3))), "same stamp, sequence ahead");
        assert!(is_fresh(5, 0, Some((5, u32::MAX))), "wrapping");
        assert!(!is_fresh(5, 3, Some((5, 3))), "the same message again");
        assert!(!is_fresh(5, 2, Some((5, 3))), "same stamp, sequence back");
        assert!(!is_fresh(4, 9, Some((5, 3))), "an earlier stamp");
        assert!(
            !is_fresh(5, 3 + MAX_SEQUENCE_GAP + 1, Some((5, 3))),
            "too far ahead"
        );
    }

    #[test]
    fn each_forgery_has_its_reason() {
        use AgentType::{Cav, Rsu};
        let mut accepted = Accepted::new();
        // Listed agents with their own keys: accepted.
        assert_eq!(
            verdict(&accepted, state("cav2", Cav, 10, 1, Some(2))),
            Ok(())
        );
        assert_eq!(
            verdict(&accepted, state("cav1", Cav, 10, 1, Some(1))),
            Ok(())
        );
        // Not listed, whatever it signs with.
        assert_eq!(
            verdict(&accepted, state("fake", Cav, 10, 1, Some(9))),
            Err("unknown_agent")
        );
        // rsu1 is listed as an RSU.
        assert_eq!(
            verdict(&accepted, state("rsu1", Cav, 10, 1, Some(3))),
            Err("wrong_role")
        );
        // Unsigned, another key, tampered: bad_signature; for the ego's id,
        // spoofed_ego.
        assert_eq!(
            verdict(&accepted, state("cav2", Cav, 10, 1, None)),
            Err("bad_signature")
        );
        assert_eq!(
            verdict(&accepted, state("cav2", Cav, 10, 1, Some(3))),
            Err("bad_signature")
        );
        let mut tampered = state("cav2", Cav, 10, 1, Some(2));
        tampered.pose.position.x = 1.0;
        assert_eq!(verdict(&accepted, tampered), Err("bad_signature"));
        let mut short = state("cav2", Cav, 10, 1, Some(2));
        short.signature.pop();
        assert_eq!(verdict(&accepted, short), Err("bad_signature"));
        assert_eq!(
            verdict(&accepted, state("cav1", Cav, 10, 1, Some(9))),
            Err("spoofed_ego")
        );
        assert_eq!(
            verdict(&accepted, state("cav1", Cav, 10, 1, None)),
            Err("spoofed_ego")
        );
        // After (10, 1) was accepted, the same again or an older one is a
        // replay, checked before the signature (a forged replay costs no hash).
        accepted.insert("cav2".into(), (10, 1));
        assert_eq!(
            verdict(&accepted, state("cav2", Cav, 10, 1, Some(2))),
            Err("replay")
        );
        assert_eq!(
            verdict(&accepted, state("cav2", Cav, 9, 7, Some(2))),
            Err("replay")
        );
        assert_eq!(
            verdict(&accepted, state("cav2", Cav, 10, 0, Some(9))),
            Err("replay")
        );
        assert_eq!(
            verdict(&accepted, state("cav2", Cav, 11, 2, Some(2))),
            Ok(())
        );
        // The other role matches.
        assert_eq!(
            verdict(&accepted, state("rsu1", Rsu, 10, 1, Some(3))),
            Ok(())
        );
    }
}
