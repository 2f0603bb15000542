//! DDS: ROS 2 over ros2-client 0.12 and RustDDS 0.15, interoperable with any ROS 2
//! node (rmw_fastrtps, rmw_cyclonedds) on the same domain.
//!
//! - Names: topic `/x` is the DDS topic `rt/x`, type `pkg/msg/T` the DDS type
//!   `pkg::msg::dds_::T_` (ros2-client's [`Name`] and [`MessageTypeName`] do the
//!   mapping). The process is a ROS 2 node (ros2-client [`Context`] + [`Node`]), so
//!   `ros2 node list` sees it.
//! - Bytes: samples pass through unchanged. A custom RustDDS serializer adapter
//!   writes the CDR body after the encapsulation header and the deserializer hands
//!   the received body back with the header RustDDS read, so nothing is decoded or
//!   re-encoded on the way (ros2-client's own publishers would re-serialize a Rust
//!   value).
//! - `ROS_DOMAIN_ID` is honoured by [`DdsConfig::from_env`] (ros2-client reads no
//!   ROS_* variable).
//! - QoS: [`Qos`] maps one to one (history and depth, reliability, durability);
//!   reliable writers block up to [`DdsConfig::max_blocking_time`] when their window
//!   is full.
//! - Large samples are paced at the application level ([`Pacing`], shared by the
//!   participant's publishers): bursts of 500 KB samples otherwise lose whole
//!   samples under both QoS.
//! - Logs: RustDDS warns on every datagram over 1500 bytes (target
//!   `rustdds::network::udp_sender`); add [`QUIET_LOG_DIRECTIVES`] to the tracing
//!   filter.
//! - ROS 2 distribution: built for Jazzy (the workspace enables ros2-client's
//!   `jazzy` feature, its default: 16-byte GIDs in the graph messages); for Humble
//!   select `humble` instead (24-byte GIDs). Topic data is the same for both.
//!
//! A participant multicasts. On the development machines and in CI it must never
//! see a real interface: [`DdsTransport::new`] refuses (panics) outside a private
//! network namespace made by [`crate::netns`], unless the deployment sets
//! [`crate::netns::ALLOW_HOST_NETWORK_ENV`].

use std::collections::{HashMap, VecDeque};
use std::convert::Infallible;
use std::sync::{Arc, Mutex, OnceLock};
use std::time::Duration;

use ros2_client::service::{Server, ServiceMapping};
use ros2_client::{Context, MessageTypeName, Name, Node, NodeName, NodeOptions, ServiceTypeName};
use rustdds::bytes::Bytes;
use rustdds::mio1::{Events, Interest, Poll, Token};
use rustdds::no_key::{
    DataWriter, Decode, DefaultDecoder, DeserializerAdapter, SerializerAdapter, SimpleDataReader,
};
use rustdds::policy;
use rustdds::{
    DomainParticipant, DomainParticipantBuilder, QosPolicies, QosPolicyBuilder,
    RepresentationIdentifier, Timestamp,
};
use v2xpnp_msgs::{RosMessage, TypeInfo};
use v2xpnp_ros::{Durability, History, Qos, QosDuration, Reliability};

use super::pacing::Pacer;
use super::{
    check_cdr_le, now_ns, queue_depth, validate_topic, DiscoveredTopic, Endpoint, Pacing,
    Publisher, RawSample, Result, SampleInfo, Subscriber, Transport, TransportError, TransportKind,
};

const BACKEND: &str = "dds";

/// Tracing filter directives that silence RustDDS's per-datagram warnings and
/// ros2-client's "ROS_DISTRO is not set" (append to an `EnvFilter`:
/// `format!("warn,{QUIET_LOG_DIRECTIVES}")`).
pub const QUIET_LOG_DIRECTIVES: &str =
    "rustdds::network::udp_sender=error,ros2_client::distributions=error";

/// DDS settings.
#[derive(Debug, Clone, PartialEq)]
pub struct DdsConfig {
    /// DDS domain (`ROS_DOMAIN_ID`).
    pub domain_id: u16,
    /// ROS node name of this process in the ROS graph.
    pub node_name: String,
    /// ROS namespace of that node (`/`).
    pub node_namespace: String,
    /// Pacing of large samples.
    pub pacing: Pacing,
    /// How long a reliable write may block when the writer's window is full.
    pub max_blocking_time: Duration,
}

impl Default for DdsConfig {
    fn default() -> Self {
        Self {
            domain_id: 0,
            node_name: "v2xpnp".to_string(),
            node_namespace: "/".to_string(),
            pacing: Pacing::default(),
            max_blocking_time: Duration::from_secs(1),
        }
    }
}

impl DdsConfig {
    /// Defaults with `ROS_DOMAIN_ID` and the given node name.
    pub fn from_env(node_name: &str) -> Result<Self> {
        Ok(Self {
            domain_id: super::ros_domain_id()?,
            node_name: node_name.to_string(),
            ..Self::default()
        })
    }
}

/// The DDS backend: one participant, one ROS node.
pub struct DdsTransport {
    participant: DomainParticipant,
    node: Mutex<Node>,
    _context: Context,
    publisher: rustdds::Publisher,
    subscriber: rustdds::Subscriber,
    pacer: Arc<Pacer>,
    config: DdsConfig,
}

impl std::fmt::Debug for DdsTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DdsTransport")
            .field("domain_id", &self.config.domain_id)
            .field("node_name", &self.config.node_name)
            .finish()
    }
}

fn backend(topic: &str, action: &'static str, e: impl std::fmt::Display) -> TransportError {
    TransportError::Backend {
        backend: BACKEND,
        topic: topic.to_string(),
        action,
        message: e.to_string(),
    }
}

impl DdsTransport {
    /// Creates the participant and the node.
    ///
    /// # Panics
    /// Outside a private network namespace (see [`crate::netns::assert_dds_allowed`]):
    /// no DDS traffic may leave a development machine.
    pub fn new(config: &DdsConfig) -> Result<Self> {
        // The guard comes first: nothing below may run in the host's namespace.
        crate::netns::assert_dds_allowed();
        let participant = DomainParticipantBuilder::new(config.domain_id)
            .build()
            .map_err(|e| backend("-", "create the DDS participant", e))?;
        let context = Context::from_domain_participant(participant.clone())
            .map_err(|e| backend("-", "create the ROS 2 context", e))?;
        let node_name = NodeName::new(&config.node_namespace, &config.node_name).map_err(|e| {
            TransportError::Config(format!(
                "bad ROS node name {:?} in {:?}: {e:?}",
                config.node_name, config.node_namespace
            ))
        })?;
        let node = context
            .new_node(
                node_name,
                NodeOptions::new()
                    .enable_rosout(false)
                    .start_parameter_services(false),
            )
            .map_err(|e| backend("-", "create the ROS 2 node", format!("{e:?}")))?;
        let default_qos = QosPolicyBuilder::new().build();
        let publisher = participant
            .create_publisher(&default_qos)
            .map_err(|e| backend("-", "create a DDS publisher", e))?;
        let subscriber = participant
            .create_subscriber(&default_qos)
            .map_err(|e| backend("-", "create a DDS subscriber", e))?;
        Ok(Self {
            participant,
            node: Mutex::new(node),
            _context: context,
            publisher,
            subscriber,
            pacer: Arc::new(Pacer::new(config.pacing)),
            config: config.clone(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &DdsConfig {
        &self.config
    }

    /// The DDS participant (discovery: who reads and writes which topic).
    pub fn participant(&self) -> &DomainParticipant {
        &self.participant
    }

    /// A ROS 2 service server of this node on the absolute service name `service`
    /// (`/cav1/agent_node/get_parameters`) of the type `pkg/srv/srv_type`, requests
    /// and replies with the QoS `qos` (rclcpp's services default: reliable, keep last
    /// 10, volatile). The request/reply mapping is rmw_cyclonedds_cpp's
    /// ([`ServiceMapping::Cyclone`]: the client's 8-byte id and the 8-byte sequence
    /// number ahead of the request in the sample, echoed ahead of the reply), so
    /// `ros2 service call` and `ros2 param` over rmw_cyclonedds_cpp reach it.
    ///
    /// # Errors
    ///
    /// [`TransportError::Backend`] when the topics, reader or writer cannot be made.
    pub fn server<Req, Resp>(
        &self,
        service: &str,
        pkg: &str,
        srv_type: &str,
        qos: &Qos,
    ) -> Result<Server<Req, Resp>>
    where
        Req: ros2_client::Message + Clone + 'static,
        Resp: ros2_client::Message + 'static,
    {
        validate_topic(service)?;
        let name = Name::parse(service)
            .map_err(|e| backend(service, "parse the service name", format!("{e:?}")))?;
        let qos = ros2_client::QosProfile::from(&self.dds_qos(qos));
        let mut node = self
            .node
            .lock()
            .map_err(|_| backend(service, "lock the node", "poisoned"))?;
        node.create_server(
            ServiceMapping::Cyclone,
            &name,
            &ServiceTypeName::new(pkg, srv_type),
            qos.clone(),
            qos,
        )
        .map_err(|e| backend(service, "create a service server", e))
    }

    fn topic(&self, topic: &str, type_info: TypeInfo, qos: &QosPolicies) -> Result<rustdds::Topic> {
        validate_topic(topic)?;
        let name = Name::parse(topic)
            .map_err(|e| backend(topic, "parse the topic name", format!("{e:?}")))?;
        let type_name = message_type_name(type_info.type_name).ok_or_else(|| {
            TransportError::Config(format!(
                "{:?} is not a ROS type name pkg/msg/Type",
                type_info.type_name
            ))
        })?;
        let node = self
            .node
            .lock()
            .map_err(|_| backend(topic, "lock the node", "poisoned"))?;
        node.create_topic(&name, type_name, &ros2_client::QosProfile::from(qos))
            .map_err(|e| backend(topic, "create the DDS topic", e))
    }

    fn dds_qos(&self, qos: &Qos) -> QosPolicies {
        dds_qos(qos, self.config.max_blocking_time)
    }
}

/// `pkg/msg/Type` as ros2-client's type name.
fn message_type_name(type_name: &str) -> Option<MessageTypeName> {
    match type_name.split('/').collect::<Vec<_>>().as_slice() {
        [pkg, "msg", ty] | [pkg, ty] => Some(MessageTypeName::new(pkg, ty)),
        _ => None,
    }
}

/// Our QoS as DDS QoS policies.
pub fn dds_qos(qos: &Qos, max_blocking_time: Duration) -> QosPolicies {
    let history = match qos.history {
        History::KeepAll => policy::History::KeepAll,
        _ => policy::History::KeepLast {
            depth: qos.depth.clamp(1, i32::MAX as u32) as i32,
        },
    };
    let reliability = match qos.reliability {
        Reliability::BestEffort => policy::Reliability::BestEffort,
        _ => policy::Reliability::Reliable {
            max_blocking_time: rustdds::Duration::from_nanos(max_blocking_time.as_nanos() as i64),
        },
    };
    let durability = match qos.durability {
        Durability::TransientLocal => policy::Durability::TransientLocal,
        _ => policy::Durability::Volatile,
    };
    let builder = QosPolicyBuilder::new()
        .history(history)
        .reliability(reliability)
        .durability(durability);
    if qos.lifespan == QosDuration::INFINITE {
        builder.build()
    } else {
        let ns = qos.lifespan.sec.saturating_mul(1_000_000_000) + qos.lifespan.nsec;
        builder
            .lifespan(policy::Lifespan {
                duration: rustdds::Duration::from_nanos(ns.min(i64::MAX as u64) as i64),
            })
            .build()
    }
}

fn timestamp_ns(t: Timestamp) -> u64 {
    let ticks = t.to_ticks();
    (ticks >> 32) * 1_000_000_000 + (((ticks & 0xffff_ffff) * 1_000_000_000) >> 32)
}

/// A CDR sample as RustDDS sees it: the representation and the body after the
/// 4-byte encapsulation header.
#[derive(Debug, Clone)]
pub struct RawCdr {
    representation: RepresentationIdentifier,
    body: Bytes,
}

/// Serializer adapter that writes [`RawCdr`] bodies as they are.
#[derive(Debug)]
pub struct RawCdrAdapter;

impl SerializerAdapter<RawCdr> for RawCdrAdapter {
    type Error = Infallible;
    fn output_encoding() -> RepresentationIdentifier {
        RepresentationIdentifier::CDR_LE
    }
    fn to_bytes(value: &RawCdr) -> std::result::Result<Bytes, Infallible> {
        Ok(value.body.clone())
    }
}

const RAW_ENCODINGS: [RepresentationIdentifier; 2] = [
    RepresentationIdentifier::CDR_LE,
    RepresentationIdentifier::CDR_BE,
];

impl DeserializerAdapter<RawCdr> for RawCdrAdapter {
    type Error = Infallible;
    type Decoded = RawCdr;
    fn supported_encodings() -> &'static [RepresentationIdentifier] {
        &RAW_ENCODINGS
    }
    fn transform_decoded(decoded: RawCdr) -> RawCdr {
        decoded
    }
}

impl DefaultDecoder<RawCdr> for RawCdrAdapter {
    type Decoder = RawCdrDecoder;
    const DECODER: RawCdrDecoder = RawCdrDecoder;
}

/// Copies the received body out.
#[derive(Debug, Clone, Copy)]
pub struct RawCdrDecoder;

impl<'de> Decode<'de, RawCdr> for RawCdrDecoder {
    type Error = Infallible;
    fn decode_bytes(
        self,
        input_bytes: &'de [u8],
        encoding: RepresentationIdentifier,
    ) -> std::result::Result<RawCdr, Infallible> {
        Ok(RawCdr {
            representation: encoding,
            body: Bytes::copy_from_slice(input_bytes),
        })
    }
}

impl Transport for DdsTransport {
    fn kind(&self) -> TransportKind {
        TransportKind::Dds
    }

    fn as_dds(&self) -> Option<&DdsTransport> {
        Some(self)
    }

    fn publisher_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Publisher>> {
        let dds_qos = self.dds_qos(qos);
        let dds_topic = self.topic(topic, type_info, &dds_qos)?;
        let writer = self
            .publisher
            .create_datawriter_no_key::<RawCdr, RawCdrAdapter>(&dds_topic, Some(dds_qos))
            .map_err(|e| backend(topic, "create a data writer", e))?;
        Ok(Box::new(DdsPublisher {
            endpoint: Endpoint::new(topic, type_info, qos),
            writer,
            pacer: self.pacer.clone(),
            participant: self.participant.clone(),
        }))
    }

    fn subscriber_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Subscriber>> {
        let dds_qos = self.dds_qos(qos);
        let dds_topic = self.topic(topic, type_info, &dds_qos)?;
        let mut reader = self
            .subscriber
            .create_simple_datareader_no_key::<RawCdr, RawCdrAdapter>(&dds_topic, Some(dds_qos))
            .map_err(|e| backend(topic, "create a data reader", e))?;
        let poll = Poll::new().map_err(|e| backend(topic, "create a poll", e))?;
        poll.registry()
            .register(&mut reader, Token(0), Interest::READABLE)
            .map_err(|e| backend(topic, "register the reader", e))?;
        Ok(Box::new(DdsSubscriber {
            endpoint: Endpoint::new(topic, type_info, qos),
            dds_topic: dds_topic_name(topic),
            reader,
            poll,
            events: Events::with_capacity(4),
            participant: self.participant.clone(),
            pending: VecDeque::new(),
            depth: queue_depth(qos),
            volatile_since_ns: (!super::is_transient_local(qos)).then(now_ns),
            exact_len: exact_len_fn(type_info.type_name),
        }))
    }

    fn discover_topics(&self) -> Result<Vec<DiscoveredTopic>> {
        let types = v2xpnp_msgs::all_types();
        let mut topics: Vec<DiscoveredTopic> = self
            .participant
            .discovered_writers()
            .into_iter()
            .filter_map(|w| {
                let data = &w.publication_topic_data;
                let topic = data.topic_name.strip_prefix("rt/")?;
                let type_name = types
                    .iter()
                    .find(|t| t.dds_type_name == data.type_name)
                    .map(|t| t.type_name.to_string())
                    .or_else(|| ros_type_from_dds(&data.type_name))?;
                Some(DiscoveredTopic {
                    topic: format!("/{topic}"),
                    type_name,
                })
            })
            .collect();
        topics.sort_by(|a, b| a.topic.cmp(&b.topic));
        topics.dedup();
        Ok(topics)
    }
}

/// `pkg::msg::dds_::Type_` as `pkg/msg/Type`.
fn ros_type_from_dds(dds: &str) -> Option<String> {
    let (pkg, rest) = dds.split_once("::msg::dds_::")?;
    let ty = rest.strip_suffix('_')?;
    Some(format!("{pkg}/msg/{ty}"))
}

fn dds_topic_name(topic: &str) -> String {
    format!("rt{topic}")
}

struct DdsPublisher {
    endpoint: Endpoint,
    writer: DataWriter<RawCdr, RawCdrAdapter>,
    pacer: Arc<Pacer>,
    participant: DomainParticipant,
}

impl std::fmt::Debug for DdsPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DdsPublisher")
            .field("topic", &self.endpoint.topic)
            .field("type", &self.endpoint.type_info.type_name)
            .finish()
    }
}

impl Publisher for DdsPublisher {
    fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }
    fn publish_raw(&self, cdr: &[u8]) -> Result<()> {
        check_cdr_le(&self.endpoint.topic, cdr)?;
        self.pacer.take(cdr.len());
        let sample = RawCdr {
            representation: RepresentationIdentifier::CDR_LE,
            body: Bytes::copy_from_slice(&cdr[4..]),
        };
        self.writer
            .write(sample, Some(Timestamp::now()))
            .map_err(|e| backend(&self.endpoint.topic, "write a sample", format!("{e:?}")))
    }
    fn flush(&self, timeout: Duration) -> Result<bool> {
        self.writer.wait_for_acknowledgments(timeout).map_err(|e| {
            backend(
                &self.endpoint.topic,
                "wait for acknowledgments",
                format!("{e:?}"),
            )
        })
    }
    fn matched_subscribers(&self) -> usize {
        // RustDDS 0.15 has no working matched-subscriptions query: count the
        // discovered readers of the topic instead.
        let dds_topic = dds_topic_name(&self.endpoint.topic);
        self.participant
            .discovered_readers()
            .iter()
            .filter(|r| r.subscription_topic_data.topic_name == dds_topic)
            .count()
    }
}

struct DdsSubscriber {
    endpoint: Endpoint,
    dds_topic: String,
    reader: SimpleDataReader<RawCdr, RawCdrAdapter>,
    poll: Poll,
    events: Events,
    participant: DomainParticipant,
    /// Samples taken from the reader, not yet handed out: RustDDS's simple reader
    /// keeps every sample, so keep-last is applied here.
    pending: VecDeque<RawSample>,
    depth: Option<usize>,
    /// For a volatile subscription, when it was created: RustDDS 0.15 hands a
    /// transient-local writer's history to volatile readers too, so samples
    /// published before that are dropped here.
    volatile_since_ns: Option<u64>,
    exact_len: Option<ExactLen>,
}

impl DdsSubscriber {
    /// Moves every sample the reader has into `pending`, keeping the newest `depth`.
    fn take_all(&mut self) -> Result<()> {
        self.reader.drain_read_notifications();
        loop {
            let change = self
                .reader
                .try_take_one()
                .map_err(|e| backend(&self.endpoint.topic, "take a sample", format!("{e:?}")))?;
            let Some(change) = change else {
                break;
            };
            let source_time_ns = change.source_timestamp().map(timestamp_ns);
            if let (Some(since), Some(source)) = (self.volatile_since_ns, source_time_ns) {
                if source < since {
                    continue;
                }
            }
            let raw = change.into_value();
            let rep = raw.representation.to_bytes();
            let mut data = Vec::with_capacity(4 + raw.body.len());
            data.extend_from_slice(&[rep[0], rep[1], 0, 0]);
            data.extend_from_slice(&raw.body);
            self.trim_padding(&mut data);
            self.pending.push_back(RawSample {
                data,
                info: SampleInfo {
                    source_time_ns,
                    receive_time_ns: now_ns(),
                },
            });
            if let Some(depth) = self.depth {
                while self.pending.len() > depth {
                    self.pending.pop_front();
                }
            }
        }
        Ok(())
    }

    /// RTPS pads a sample to a multiple of 4 bytes and RustDDS hands the padding
    /// on. Where the type is known, cut the sample to its exact CDR length, so the
    /// bytes are the publisher's, byte for byte.
    fn trim_padding(&self, data: &mut Vec<u8>) {
        if !data.len().is_multiple_of(4) {
            return;
        }
        if let Some(exact) = self.exact_len.and_then(|f| f(data)) {
            let extra = data.len().saturating_sub(exact);
            if (1..=3).contains(&extra) && data[exact..].iter().all(|b| *b == 0) {
                data.truncate(exact);
            }
        }
    }
}

/// Computes the exact CDR length of a sample of one type.
type ExactLen = fn(&[u8]) -> Option<usize>;

fn cdr_len<T: RosMessage>(bytes: &[u8]) -> Option<usize> {
    let body = bytes.get(4..)?;
    let used = match bytes.get(..2)? {
        [0, 1] => {
            cdr_encoding::from_bytes::<T, byteorder::LittleEndian>(body)
                .ok()?
                .1
        }
        [0, 0] => {
            cdr_encoding::from_bytes::<T, byteorder::BigEndian>(body)
                .ok()?
                .1
        }
        _ => return None,
    };
    Some(4 + used)
}

/// The exact-length function of a type `v2xpnp_msgs` knows.
fn exact_len_fn(type_name: &str) -> Option<ExactLen> {
    static TABLE: OnceLock<HashMap<&'static str, ExactLen>> = OnceLock::new();
    let table = TABLE.get_or_init(|| {
        let mut table: HashMap<&'static str, ExactLen> = HashMap::new();
        macro_rules! add {
            ($t:ty) => {
                table.insert(<$t as RosMessage>::TYPE_NAME, cdr_len::<$t> as ExactLen);
            };
        }
        v2xpnp_msgs::for_each_message!(add);
        table
    });
    table.get(type_name).copied()
}

impl std::fmt::Debug for DdsSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("DdsSubscriber")
            .field("topic", &self.endpoint.topic)
            .field("type", &self.endpoint.type_info.type_name)
            .finish()
    }
}

impl Subscriber for DdsSubscriber {
    fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }
    fn try_recv_raw(&mut self) -> Result<Option<RawSample>> {
        self.take_all()?;
        Ok(self.pending.pop_front())
    }
    fn wait(&mut self, timeout: Duration) -> Result<bool> {
        if !self.pending.is_empty() {
            return Ok(true);
        }
        match self.poll.poll(&mut self.events, Some(timeout)) {
            Ok(()) => Ok(!self.events.is_empty()),
            // A signal (SIGTERM to stop the node) interrupted the wait: nothing
            // arrived, the caller looks at its stop flag and polls again.
            Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Ok(false),
            Err(e) => Err(backend(&self.endpoint.topic, "poll", e)),
        }
    }
    fn matched_publishers(&self) -> usize {
        self.participant
            .discovered_writers()
            .iter()
            .filter(|w| w.publication_topic_data.topic_name == self.dds_topic)
            .count()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn names_map_as_ros2_does() {
        let t = message_type_name("v2xpnp_msgs/msg/BevFeature").unwrap();
        assert_eq!(t.dds_msg_type(), "v2xpnp_msgs::msg::dds_::BevFeature_");
        assert_eq!(
            ros_type_from_dds("sensor_msgs::msg::dds_::PointCloud2_").as_deref(),
            Some("sensor_msgs/msg/PointCloud2")
        );
        let name = Name::parse("/v2x/bev_features").unwrap();
        let node = NodeName::new("/", "n").unwrap();
        assert_eq!(name.to_dds_name("rt", &node, ""), "rt/v2x/bev_features");
        assert_eq!(dds_topic_name("/v2x/bev_features"), "rt/v2x/bev_features");
    }

    #[test]
    fn timestamps_convert() {
        let t = Timestamp::from_ticks((5u64 << 32) | (1u64 << 31));
        assert_eq!(timestamp_ns(t), 5_500_000_000);
    }

    #[test]
    fn qos_maps() {
        let q = dds_qos(&Qos::transient_local(), Duration::from_millis(100));
        assert_eq!(q.durability(), Some(policy::Durability::TransientLocal));
        assert_eq!(q.history(), Some(policy::History::KeepLast { depth: 1 }));
        assert!(q.is_reliable());
        let q = dds_qos(&Qos::sensor_data(), Duration::from_millis(100));
        assert!(!q.is_reliable());
        assert_eq!(q.history(), Some(policy::History::KeepLast { depth: 5 }));
        assert_eq!(q.lifespan(), None);
        let q = dds_qos(&Qos::rosout(), Duration::from_millis(100));
        assert_eq!(q.durability(), Some(policy::Durability::TransientLocal));
        assert_eq!(q.history(), Some(policy::History::KeepLast { depth: 1000 }));
        assert_eq!(
            q.lifespan(),
            Some(policy::Lifespan {
                duration: rustdds::Duration::from_secs(10)
            })
        );
    }
}
