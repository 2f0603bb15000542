//! One publish-subscribe abstraction for ROS 2 topics, with three backends.
//!
//! A [`Transport`] creates [`Publisher`]s and [`Subscriber`]s for a topic, a message
//! type ([`TypeInfo`]) and a [`Qos`]. Endpoints move CDR bytes (with their 4-byte
//! encapsulation header, exactly what rosbag2 stores and what DDS puts on the wire)
//! and are object safe (`Box<dyn Publisher>`), so bag tools handle any type by name;
//! [`TransportExt::publisher`] and [`TransportExt::subscriber`] wrap them into typed
//! endpoints that encode and decode with [`v2xpnp_msgs::cdr`].
//!
//! | backend | where | use |
//! |---|---|---|
//! | [`inproc`] | one process | unit tests, single-process pipelines |
//! | [`iceoryx`] | one host | zero-copy shared memory (iceoryx2 0.10), the default |
//! | [`dds`] | between hosts | ROS 2 over DDS (ros2-client 0.12 / RustDDS 0.15) |
//!
//! Receiving is a poll: [`Subscriber::try_recv_raw`] never blocks,
//! [`Subscriber::recv_raw_timeout`] blocks up to a timeout; a node's loop, driven by
//! its injected clock, calls them. There is no async API: none of the nodes needs one,
//! and every backend can wake a blocked receiver itself.
//!
//! QoS as each backend honours it:
//! - `history: keep_last, depth: N` — a subscriber keeps at most N unread samples
//!   and drops the oldest; `keep_all` is unbounded in-process, the service's maximum
//!   buffer with iceoryx2 and DDS keep-all with DDS.
//! - `durability: transient_local` — a publisher keeps its last N samples and a
//!   subscriber that is transient-local too receives them when it joins late.
//! - `reliability` — in-process and iceoryx2 never lose a sample except by the
//!   keep-last overwrite above; DDS maps it (best effort may drop).
//!
//! ```
//! use v2xpnp_msgs::builtin_interfaces::Time;
//! use v2xpnp_msgs::rosgraph_msgs::Clock;
//! use v2xpnp_nodes::transport::{inproc::InprocTransport, TransportExt};
//! use v2xpnp_ros::Qos;
//! # fn main() -> Result<(), v2xpnp_nodes::transport::TransportError> {
//! let bus = InprocTransport::new();
//! let mut sub = bus.subscriber::<Clock>("/clock", &Qos::default())?;
//! let publisher = bus.publisher::<Clock>("/clock", &Qos::default())?;
//! publisher.publish(&Clock { clock: Time::from_nanos(42) })?;
//! let got = sub.try_recv()?.expect("delivered synchronously");
//! assert_eq!(got.msg.clock.as_nanos(), 42);
//! # Ok(())
//! # }
//! ```

pub mod dds;
pub mod iceoryx;
pub mod inproc;

mod pacing;

use std::fmt;
use std::marker::PhantomData;
use std::str::FromStr;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use v2xpnp_msgs::{cdr, CdrError, RosMessage, TypeInfo};
use v2xpnp_ros::Qos;

pub use pacing::Pacing;

/// What can go wrong creating endpoints or moving samples.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    /// A received sample does not decode as the subscriber's type. The sample is
    /// consumed; the next call receives the next one.
    #[error("{topic}: dropped a sample that does not decode as {type_name}: {source}")]
    Decode {
        /// Topic.
        topic: String,
        /// The subscriber's type.
        type_name: &'static str,
        /// The CDR error.
        source: CdrError,
    },
    /// A received sample is larger than the subscriber takes
    /// ([`TypedSubscriber::set_max_bytes`]); it is consumed without being decoded.
    #[error("{topic}: dropped a sample of {bytes} bytes, above the {limit} bytes a {type_name} may have here")]
    TooLarge {
        /// Topic.
        topic: String,
        /// The subscriber's type.
        type_name: &'static str,
        /// The sample's size.
        bytes: usize,
        /// The subscriber's limit.
        limit: usize,
    },
    /// A message cannot be encoded.
    #[error("{topic}: cannot encode the message: {source}")]
    Encode {
        /// Topic.
        topic: String,
        /// The CDR error.
        source: CdrError,
    },
    /// The topic already carries another type.
    #[error("{topic}: the topic carries {existing}, not {requested}")]
    TypeMismatch {
        /// Topic.
        topic: String,
        /// The type the topic carries.
        existing: String,
        /// The type asked for.
        requested: String,
    },
    /// Not a valid absolute ROS 2 topic name.
    #[error("{topic:?} is not an absolute ROS 2 topic name: {reason}")]
    InvalidTopic {
        /// The name given.
        topic: String,
        /// Why not.
        reason: &'static str,
    },
    /// Raw bytes that are not little-endian plain CDR with its header.
    #[error(
        "{topic}: raw sample of {len} bytes is not little-endian plain CDR (header {header:02x?})"
    )]
    NotCdr {
        /// Topic.
        topic: String,
        /// Its length.
        len: usize,
        /// Its first bytes.
        header: Vec<u8>,
    },
    /// A configuration value is out of range.
    #[error("invalid transport configuration: {0}")]
    Config(String),
    /// The backend failed.
    #[error("{backend}: cannot {action} on {topic}: {message}")]
    Backend {
        /// `iceoryx2`, `dds` or `inproc`.
        backend: &'static str,
        /// Topic (or `-`).
        topic: String,
        /// What was being done.
        action: &'static str,
        /// The backend's error, as text.
        message: String,
    },
}

/// Result of the transport functions.
pub type Result<T, E = TransportError> = std::result::Result<T, E>;

/// Metadata of a received sample.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct SampleInfo {
    /// The publisher's wall clock when it published (ns since the UNIX epoch), where
    /// the backend carries it (all three do).
    pub source_time_ns: Option<u64>,
    /// This process's wall clock when the sample was taken (ns since the UNIX epoch).
    pub receive_time_ns: u64,
}

/// A received sample: CDR bytes with their encapsulation header.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawSample {
    /// CDR bytes, header included.
    pub data: Vec<u8>,
    /// Times.
    pub info: SampleInfo,
}

/// A received, decoded message.
#[derive(Debug, Clone, PartialEq)]
pub struct Received<T> {
    /// The message.
    pub msg: T,
    /// Times.
    pub info: SampleInfo,
}

/// The backends (also a node's `transport` parameter: `iceoryx2` or `dds`).
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, serde::Serialize, serde::Deserialize,
)]
#[serde(rename_all = "lowercase")]
pub enum TransportKind {
    /// In-process channels (tests; a node process refuses it).
    Inproc,
    /// iceoryx2 zero-copy shared memory, inside one host (the default).
    #[default]
    Iceoryx2,
    /// ROS 2 DDS through ros2-client, between hosts and to other ROS 2 nodes.
    Dds,
}

impl TransportKind {
    /// `inproc`, `iceoryx2` or `dds`.
    pub fn as_str(self) -> &'static str {
        match self {
            Self::Inproc => "inproc",
            Self::Iceoryx2 => "iceoryx2",
            Self::Dds => "dds",
        }
    }
}

impl fmt::Display for TransportKind {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.as_str())
    }
}

impl FromStr for TransportKind {
    type Err = String;
    fn from_str(s: &str) -> std::result::Result<Self, String> {
        match s {
            "inproc" => Ok(Self::Inproc),
            "iceoryx2" | "iox2" | "shm" => Ok(Self::Iceoryx2),
            "dds" | "ros2" => Ok(Self::Dds),
            _ => Err(format!(
                "unknown transport {s:?} (expected iceoryx2, dds or inproc)"
            )),
        }
    }
}

/// A topic another process publishes, as a transport sees it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct DiscoveredTopic {
    /// ROS 2 topic name (`/x`).
    pub topic: String,
    /// ROS type name (`pkg/msg/Type`).
    pub type_name: String,
}

/// What a publisher or subscriber is for: its topic, message type and QoS.
#[derive(Debug, Clone, PartialEq)]
pub struct Endpoint {
    /// ROS 2 topic name (`/x`).
    pub topic: String,
    /// The message type.
    pub type_info: TypeInfo,
    /// The QoS it offers (publisher) or requests (subscriber).
    pub qos: Qos,
}

impl Endpoint {
    /// An endpoint on `topic`.
    pub fn new(topic: &str, type_info: TypeInfo, qos: &Qos) -> Self {
        Self {
            topic: topic.to_string(),
            type_info,
            qos: *qos,
        }
    }
}

/// Publishes CDR samples of one type on one topic.
pub trait Publisher: Send + Sync + fmt::Debug {
    /// Its topic, type and QoS.
    fn endpoint(&self) -> &Endpoint;
    /// The topic.
    fn topic(&self) -> &str {
        &self.endpoint().topic
    }
    /// The message type.
    fn type_info(&self) -> TypeInfo {
        self.endpoint().type_info
    }
    /// The QoS it offers.
    fn qos(&self) -> &Qos {
        &self.endpoint().qos
    }
    /// Publishes one sample: CDR bytes with their encapsulation header (little-endian
    /// plain CDR, `00 01 00 00`), passed through unchanged.
    fn publish_raw(&self, cdr: &[u8]) -> Result<()>;
    /// Subscribers currently connected (DDS: discovered readers of the topic).
    fn matched_subscribers(&self) -> usize;
    /// Waits up to `timeout` until every connected subscriber has everything
    /// published so far (DDS: acknowledged by every reliable reader); returns
    /// whether it got there. In-process and iceoryx2 deliver on publish: `true`.
    /// Call it before a process that published its last samples exits.
    fn flush(&self, timeout: Duration) -> Result<bool> {
        let _ = timeout;
        Ok(true)
    }
}

/// Receives CDR samples of one type on one topic.
pub trait Subscriber: Send + fmt::Debug {
    /// Its topic, type and QoS.
    fn endpoint(&self) -> &Endpoint;
    /// The topic.
    fn topic(&self) -> &str {
        &self.endpoint().topic
    }
    /// The message type.
    fn type_info(&self) -> TypeInfo {
        self.endpoint().type_info
    }
    /// The QoS it requests.
    fn qos(&self) -> &Qos {
        &self.endpoint().qos
    }
    /// The next sample if one is there; never blocks.
    fn try_recv_raw(&mut self) -> Result<Option<RawSample>>;
    /// Like [`try_recv_raw`](Self::try_recv_raw) but lends the bytes where they lie
    /// (the shared-memory sample with iceoryx2) instead of copying them out; returns
    /// whether a sample was there.
    fn try_recv_with(&mut self, f: &mut dyn FnMut(&[u8], &SampleInfo)) -> Result<bool> {
        match self.try_recv_raw()? {
            Some(sample) => {
                f(&sample.data, &sample.info);
                Ok(true)
            }
            None => Ok(false),
        }
    }
    /// Blocks until a sample may be there or `timeout` passed; returns whether one
    /// may be there (a wake-up can be spurious: then `try_recv_raw` gives `None`).
    fn wait(&mut self, timeout: Duration) -> Result<bool>;
    /// Publishers currently connected (DDS: discovered writers of the topic).
    fn matched_publishers(&self) -> usize;

    /// The next sample, waiting up to `timeout` for it.
    fn recv_raw_timeout(&mut self, timeout: Duration) -> Result<Option<RawSample>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(sample) = self.try_recv_raw()? {
                return Ok(Some(sample));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.wait(deadline - now)?;
        }
    }
}

/// Creates endpoints. Object safe; the typed helpers are in [`TransportExt`].
pub trait Transport: Send + Sync + fmt::Debug {
    /// Which backend.
    fn kind(&self) -> TransportKind;
    /// A publisher of `type_info` on the absolute topic `topic`.
    fn publisher_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Publisher>>;
    /// A subscriber of `type_info` on the absolute topic `topic`.
    fn subscriber_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Subscriber>>;
    /// Topics that publishers of other processes offer, with their types, as far as
    /// the backend can tell now (DDS discovery, the iceoryx2 service list).
    fn discover_topics(&self) -> Result<Vec<DiscoveredTopic>> {
        Ok(Vec::new())
    }
    /// The DDS backend itself, for what only DDS has (ROS 2 services); `None` for
    /// the others.
    fn as_dds(&self) -> Option<&dds::DdsTransport> {
        None
    }
}

/// Typed endpoints over any [`Transport`].
pub trait TransportExt: Transport {
    /// A publisher of `T` that encodes with [`cdr::encode`].
    fn publisher<T: RosMessage>(&self, topic: &str, qos: &Qos) -> Result<TypedPublisher<T>> {
        Ok(TypedPublisher::new(self.publisher_raw(
            topic,
            TypeInfo::of::<T>(),
            qos,
        )?))
    }
    /// A subscriber of `T` that decodes with [`cdr::decode`].
    fn subscriber<T: RosMessage>(&self, topic: &str, qos: &Qos) -> Result<TypedSubscriber<T>> {
        Ok(TypedSubscriber::new(self.subscriber_raw(
            topic,
            TypeInfo::of::<T>(),
            qos,
        )?))
    }
}

impl<X: Transport + ?Sized> TransportExt for X {}

/// A publisher of `T`.
#[derive(Debug)]
pub struct TypedPublisher<T> {
    inner: Box<dyn Publisher>,
    _type: PhantomData<fn(T)>,
}

impl<T: RosMessage> TypedPublisher<T> {
    /// Wraps a raw publisher (whose type should be `T`).
    pub fn new(inner: Box<dyn Publisher>) -> Self {
        Self {
            inner,
            _type: PhantomData,
        }
    }
    /// Encodes and publishes `msg`.
    pub fn publish(&self, msg: &T) -> Result<()> {
        let bytes = cdr::encode(msg).map_err(|source| TransportError::Encode {
            topic: self.inner.topic().to_string(),
            source,
        })?;
        self.inner.publish_raw(&bytes)
    }
    /// The raw publisher underneath.
    pub fn raw(&self) -> &dyn Publisher {
        &*self.inner
    }
    /// Subscribers currently connected.
    pub fn matched_subscribers(&self) -> usize {
        self.inner.matched_subscribers()
    }
}

/// A subscriber of `T`. A sample that does not decode is consumed and returned as
/// [`TransportError::Decode`] naming the topic: log it and call again.
#[derive(Debug)]
pub struct TypedSubscriber<T> {
    inner: Box<dyn Subscriber>,
    max_bytes: Option<usize>,
    _type: PhantomData<fn() -> T>,
}

impl<T: RosMessage> TypedSubscriber<T> {
    /// Wraps a raw subscriber (whose type should be `T`).
    pub fn new(inner: Box<dyn Subscriber>) -> Self {
        Self {
            inner,
            max_bytes: None,
            _type: PhantomData,
        }
    }
    /// Refuses samples larger than `limit` bytes (CDR with its header) before
    /// decoding them: [`TypedSubscriber::try_recv`] consumes such a sample and returns
    /// [`TransportError::TooLarge`]. A receiver that knows how large its input can be
    /// (the fusion node: the link's feature size) so bounds what one sample costs.
    pub fn set_max_bytes(&mut self, limit: usize) {
        self.max_bytes = Some(limit);
    }
    /// The next message if one is there; never blocks.
    pub fn try_recv(&mut self) -> Result<Option<Received<T>>> {
        let mut decoded = None;
        let max_bytes = self.max_bytes.unwrap_or(usize::MAX);
        let got = self.inner.try_recv_with(&mut |bytes, info| {
            decoded = Some(if bytes.len() > max_bytes {
                (Err(bytes.len()), *info)
            } else {
                (Ok(cdr::decode::<T>(bytes)), *info)
            });
        })?;
        debug_assert_eq!(got, decoded.is_some());
        match decoded {
            None => Ok(None),
            Some((Ok(Ok(msg)), info)) => Ok(Some(Received { msg, info })),
            Some((Ok(Err(source)), _)) => Err(TransportError::Decode {
                topic: self.inner.topic().to_string(),
                type_name: T::TYPE_NAME,
                source,
            }),
            Some((Err(bytes), _)) => Err(TransportError::TooLarge {
                topic: self.inner.topic().to_string(),
                type_name: T::TYPE_NAME,
                bytes,
                limit: max_bytes,
            }),
        }
    }
    /// The next message, waiting up to `timeout`.
    pub fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<Received<T>>> {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(received) = self.try_recv()? {
                return Ok(Some(received));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            self.inner.wait(deadline - now)?;
        }
    }
    /// The raw subscriber underneath.
    pub fn raw(&mut self) -> &mut dyn Subscriber {
        &mut *self.inner
    }
    /// Publishers currently connected.
    pub fn matched_publishers(&self) -> usize {
        self.inner.matched_publishers()
    }
}

/// Checks that `topic` is an absolute ROS 2 topic name: `/` then tokens of
/// `[A-Za-z_][A-Za-z0-9_]*` separated by single `/`, without `__` or a trailing `/`.
/// Nodes resolve namespaces and remaps before they ask a transport.
pub fn validate_topic(topic: &str) -> Result<()> {
    let invalid = |reason| TransportError::InvalidTopic {
        topic: topic.to_string(),
        reason,
    };
    let rest = topic
        .strip_prefix('/')
        .ok_or_else(|| invalid("it must start with '/'"))?;
    if rest.is_empty() {
        return Err(invalid("it has no name after '/'"));
    }
    if topic.contains("__") {
        return Err(invalid("it contains '__'"));
    }
    for token in rest.split('/') {
        let mut chars = token.chars();
        match chars.next() {
            None => return Err(invalid("it has an empty token ('//' or a trailing '/')")),
            Some(c) if !(c.is_ascii_alphabetic() || c == '_') => {
                return Err(invalid(
                    "a token starts with a character other than a letter or '_'",
                ))
            }
            Some(_) => {}
        }
        if !chars.all(|c| c.is_ascii_alphanumeric() || c == '_') {
            return Err(invalid("a character is not a letter, digit, '_' or '/'"));
        }
    }
    Ok(())
}

/// Checks that `cdr` starts with the little-endian plain CDR header.
pub(crate) fn check_cdr_le(topic: &str, cdr: &[u8]) -> Result<()> {
    if cdr.len() < 4 || cdr[..2] != cdr::CDR_LE[..2] {
        return Err(TransportError::NotCdr {
            topic: topic.to_string(),
            len: cdr.len(),
            header: cdr[..cdr.len().min(4)].to_vec(),
        });
    }
    Ok(())
}

/// The wall clock in ns since the UNIX epoch.
pub(crate) fn now_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The subscriber queue length a QoS asks for: its depth for keep-last (at least 1),
/// `None` (unbounded) for keep-all.
pub(crate) fn queue_depth(qos: &Qos) -> Option<usize> {
    use v2xpnp_ros::History;
    match qos.history {
        History::KeepAll => None,
        _ => Some((qos.depth as usize).max(1)),
    }
}

/// Whether the QoS is transient-local.
pub(crate) fn is_transient_local(qos: &Qos) -> bool {
    qos.durability == v2xpnp_ros::Durability::TransientLocal
}

/// Options of every backend, for tools that pick one by name.
#[derive(Debug, Clone, Default)]
pub struct TransportOptions {
    /// iceoryx2 settings.
    pub iceoryx: iceoryx::IceoryxConfig,
    /// DDS settings.
    pub dds: dds::DdsConfig,
}

impl TransportOptions {
    /// Both backends' settings from the environment (`ROS_DOMAIN_ID`, see
    /// [`iceoryx::IceoryxConfig::from_env`] and [`dds::DdsConfig::from_env`]).
    pub fn from_env(node_name: &str) -> Result<Self> {
        Ok(Self {
            iceoryx: iceoryx::IceoryxConfig::from_env()?,
            dds: dds::DdsConfig::from_env(node_name)?,
        })
    }
}

/// Opens a transport of `kind`.
pub fn open(kind: TransportKind, options: &TransportOptions) -> Result<Box<dyn Transport>> {
    Ok(match kind {
        TransportKind::Inproc => Box::new(inproc::InprocTransport::new()),
        TransportKind::Iceoryx2 => Box::new(iceoryx::IceoryxTransport::new(&options.iceoryx)?),
        TransportKind::Dds => Box::new(dds::DdsTransport::new(&options.dds)?),
    })
}

/// Reads `ROS_DOMAIN_ID` (0 when unset; ROS 2 allows 0..=232 on Linux).
pub fn ros_domain_id() -> Result<u16> {
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(text) if text.trim().is_empty() => Ok(0),
        Ok(text) => match text.trim().parse::<u16>() {
            Ok(id) if id <= 232 => Ok(id),
            _ => Err(TransportError::Config(format!(
                "ROS_DOMAIN_ID={text:?} is not a domain id in 0..=232"
            ))),
        },
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn topic_names() {
        for ok in [
            "/clock",
            "/v2x/bev_features",
            "/cav1/lidar/points",
            "/_a/b1",
        ] {
            validate_topic(ok).unwrap();
        }
        for bad in ["clock", "/", "/a//b", "/a/", "/1a", "/a b", "/a__b", "/a-b"] {
            assert!(validate_topic(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn kinds_parse() {
        assert_eq!(
            "iceoryx2".parse::<TransportKind>(),
            Ok(TransportKind::Iceoryx2)
        );
        assert_eq!("dds".parse::<TransportKind>(), Ok(TransportKind::Dds));
        assert!("zenoh".parse::<TransportKind>().is_err());
    }
}
