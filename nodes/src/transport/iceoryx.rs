//! iceoryx2 0.10: zero-copy shared memory between the processes of one host.
//!
//! Each ROS topic is an iceoryx2 publish-subscribe service named after the topic
//! (`/v2x/bev_features`) with payload `[u8]` (the CDR bytes, header included) and a
//! `u64` user header (the publisher's wall clock in ns). The ROS type name is the
//! service attribute `ros2_type`: opening a topic with another type fails with
//! [`TransportError::TypeMismatch`] instead of silently meeting garbage.
//!
//! The iceoryx2 config is built in code ([`IceoryxConfig::to_iceoryx2`]) and handed to
//! the node, so no `iceoryx2.toml` is looked up (iceoryx2 otherwise reads
//! `./config/iceoryx2.toml` relative to the working directory, then the user's and
//! the system's, and two processes with different configs silently never meet).
//! Everything that must agree between processes is in [`IceoryxConfig`]; processes
//! with the same `ROS_DOMAIN_ID` (and `V2XPNP_ICEORYX2_PREFIX`, if set) meet.
//!
//! Service settings are raised from iceoryx2's small defaults (2 publishers, 8
//! subscribers, a buffer of 2) so that N agents, a fusion node, a recorder and a
//! player share a topic. Publishers allocate dynamically: a sample of any size is
//! loaned, the data segment grows (power of two) when a larger one comes.
//!
//! QoS: a subscriber's buffer is its keep-last depth (capped at the service's
//! `subscriber_max_buffer_size`); a full buffer drops its oldest sample (iceoryx2's
//! safe overflow), so a publisher never blocks. Every publisher keeps the service's
//! `history_size` last samples; a transient-local subscriber requests up to its depth
//! of them when it connects. Since iceoryx2 delivers history only when the publisher
//! updates its connections, a housekeeping thread does that every 10 ms for the
//! transient-local publishers of this transport (a latched map published once still
//! reaches a subscriber that starts later). iceoryx2 has no blocking receive for
//! publish-subscribe: [`Subscriber::wait`] polls with an exponential back-off from
//! 10 us up to [`IceoryxConfig::max_poll_interval`].
//!
//! A process that crashed leaves its ports in the shared memory; iceoryx2 removes
//! them when the next node is created (`cleanup_dead_nodes_on_creation`, kept on).

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex, Weak};
use std::time::{Duration, Instant};

use iceoryx2::node::{Node, NodeBuilder};
use iceoryx2::port::publisher::Publisher as IoxPublisher;
use iceoryx2::port::subscriber::Subscriber as IoxSubscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::{
    AllocationStrategy, AttributeVerifier, CallbackProgression, FileName, MessagingPattern,
    SemanticString, ServiceName, SignalHandlingMode,
};
use iceoryx2::service::attribute::{AttributeKey, AttributeValue};
use iceoryx2::service::ipc_threadsafe;
use iceoryx2::service::port_factory::publish_subscribe::PortFactory;
use iceoryx2::service::port_factory::PortFactory as _;
use iceoryx2::service::Service as _;
use v2xpnp_msgs::TypeInfo;
use v2xpnp_ros::Qos;

use super::{
    check_cdr_le, is_transient_local, now_ns, queue_depth, validate_topic, DiscoveredTopic,
    Endpoint, Publisher, RawSample, Result, SampleInfo, Subscriber, Transport, TransportError,
    TransportKind,
};

type Svc = ipc_threadsafe::Service;
type Factory = PortFactory<Svc, [u8], u64>;

/// The service attribute that carries the ROS type name.
pub const TYPE_ATTRIBUTE: &str = "ros2_type";

const BACKEND: &str = "iceoryx2";

/// Everything of the iceoryx2 setup that processes must agree on, and the polling
/// interval. Build it with [`IceoryxConfig::from_env`] (or `default()`), change fields,
/// hand it to [`IceoryxTransport::new`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IceoryxConfig {
    /// Prefix of every iceoryx2 file (shared memory, service and node files): only
    /// processes with the same prefix meet. Default `v2xpnp_d<ROS_DOMAIN_ID>_`.
    pub prefix: String,
    /// Publishers per topic.
    pub max_publishers: usize,
    /// Subscribers per topic.
    pub max_subscribers: usize,
    /// Nodes (processes) that may open one topic at once.
    pub max_nodes: usize,
    /// The largest subscriber buffer (keep-last depth) a topic supports.
    pub subscriber_max_buffer_size: usize,
    /// Samples each publisher keeps for late transient-local subscribers.
    pub history_size: usize,
    /// Samples a subscriber may hold at once (iceoryx2 `subscriber_max_borrowed_samples`).
    pub subscriber_max_borrowed_samples: usize,
    /// Samples a publisher may loan at once.
    pub publisher_max_loaned_samples: usize,
    /// A publisher's initial sample size; larger samples grow its data segment.
    pub initial_max_slice_len: usize,
    /// The longest sleep between two polls of a waiting subscriber.
    pub max_poll_interval: Duration,
}

impl Default for IceoryxConfig {
    fn default() -> Self {
        Self {
            prefix: "v2xpnp_d0_".to_string(),
            max_publishers: 16,
            max_subscribers: 16,
            max_nodes: 64,
            subscriber_max_buffer_size: 32,
            history_size: 16,
            subscriber_max_borrowed_samples: 2,
            publisher_max_loaned_samples: 2,
            initial_max_slice_len: 64 * 1024,
            max_poll_interval: Duration::from_micros(200),
        }
    }
}

impl IceoryxConfig {
    /// The default settings with the prefix of this environment: `ROS_DOMAIN_ID`
    /// gives `v2xpnp_d<id>_`, and `V2XPNP_ICEORYX2_PREFIX` replaces it (tests use it to
    /// keep parallel runs apart).
    pub fn from_env() -> Result<Self> {
        let prefix = match std::env::var("V2XPNP_ICEORYX2_PREFIX") {
            Ok(p) if !p.is_empty() => p,
            _ => format!("v2xpnp_d{}_", super::ros_domain_id()?),
        };
        Ok(Self {
            prefix,
            ..Self::default()
        })
    }

    /// The iceoryx2 config: iceoryx2's defaults with our prefix and service settings,
    /// and dead-node cleanup on node creation.
    pub fn to_iceoryx2(&self) -> Result<iceoryx2::config::Config> {
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix = FileName::new(self.prefix.as_bytes()).map_err(|e| {
            TransportError::Config(format!(
                "iceoryx2 prefix {:?} is not a file name: {e:?}",
                self.prefix
            ))
        })?;
        config.global.node.cleanup_dead_nodes_on_creation = true;
        config.global.node.cleanup_dead_nodes_on_destruction = true;
        config.global.service.cleanup_dead_nodes_on_open = true;
        let ps = &mut config.defaults.publish_subscribe;
        ps.max_publishers = self.max_publishers;
        ps.max_subscribers = self.max_subscribers;
        ps.max_nodes = self.max_nodes;
        ps.subscriber_max_buffer_size = self.subscriber_max_buffer_size;
        ps.publisher_history_size = self.history_size;
        ps.subscriber_max_borrowed_samples = self.subscriber_max_borrowed_samples;
        ps.publisher_max_loaned_samples = self.publisher_max_loaned_samples;
        ps.enable_safe_overflow = true;
        ps.publisher_allocation_strategy = AllocationStrategy::PowerOfTwo;
        Ok(config)
    }
}

/// The iceoryx2 backend: one iceoryx2 node.
pub struct IceoryxTransport {
    node: Node<Svc>,
    config: IceoryxConfig,
    iox_config: iceoryx2::config::Config,
    housekeeping: Arc<Housekeeping>,
}

impl std::fmt::Debug for IceoryxTransport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IceoryxTransport")
            .field("node", self.node.id())
            .field("config", &self.config)
            .finish()
    }
}

/// The transient-local publishers whose connections a background thread updates.
#[derive(Default)]
struct Housekeeping {
    publishers: Mutex<Vec<Weak<PublisherInner>>>,
    started: AtomicBool,
}

impl IceoryxTransport {
    /// Creates the node (which first removes the resources of dead nodes).
    pub fn new(config: &IceoryxConfig) -> Result<Self> {
        let iox_config = config.to_iceoryx2()?;
        let node = NodeBuilder::new()
            .config(&iox_config)
            // Ctrl-C is the application's: iceoryx2 must not install handlers.
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<Svc>()
            .map_err(|e| backend("-", "create a node", e))?;
        Ok(Self {
            node,
            config: config.clone(),
            iox_config,
            housekeeping: Arc::default(),
        })
    }

    /// The settings.
    pub fn config(&self) -> &IceoryxConfig {
        &self.config
    }

    /// Nodes of this prefix whose process died and whose resources are still there.
    pub fn dead_nodes(&self) -> Result<usize> {
        let mut dead = 0;
        Node::<Svc>::list(&self.iox_config, |state| {
            if matches!(state, iceoryx2::node::NodeState::Dead(_)) {
                dead += 1;
            }
            CallbackProgression::Continue
        })
        .map_err(|e| backend("-", "list nodes", e))?;
        Ok(dead)
    }

    fn open_service(&self, topic: &str, type_info: TypeInfo) -> Result<Factory> {
        validate_topic(topic)?;
        let name = ServiceName::new(topic).map_err(|e| backend(topic, "name a service", e))?;
        let key = AttributeKey::new(TYPE_ATTRIBUTE.as_bytes())
            .map_err(|e| backend(topic, "make an attribute key", e))?;
        let value = AttributeValue::new(type_info.type_name.as_bytes())
            .map_err(|e| backend(topic, "make an attribute value", e))?;
        let verifier = AttributeVerifier::new()
            .require(&key, &value)
            .map_err(|e| backend(topic, "require the type attribute", e))?;
        let c = &self.config;
        let result = self
            .node
            .service_builder(&name)
            .publish_subscribe::<[u8]>()
            .user_header::<u64>()
            .max_publishers(c.max_publishers)
            .max_subscribers(c.max_subscribers)
            .max_nodes(c.max_nodes)
            .subscriber_max_buffer_size(c.subscriber_max_buffer_size)
            .history_size(c.history_size)
            .subscriber_max_borrowed_samples(c.subscriber_max_borrowed_samples)
            .enable_safe_overflow(true)
            .open_or_create_with_attributes(&verifier);
        match result {
            Ok(factory) => Ok(factory),
            Err(e) => {
                // Tell a type conflict apart from other incompatibilities.
                if let Some(existing) = self.type_of(&name)? {
                    if existing != type_info.type_name {
                        return Err(TransportError::TypeMismatch {
                            topic: topic.to_string(),
                            existing,
                            requested: type_info.type_name.to_string(),
                        });
                    }
                }
                Err(backend(topic, "open or create the service", e))
            }
        }
    }

    /// The `ros2_type` of an existing service.
    fn type_of(&self, name: &ServiceName) -> Result<Option<String>> {
        let details = Svc::details(name, &self.iox_config, MessagingPattern::PublishSubscribe)
            .map_err(|e| backend(name.as_str(), "read the service details", e))?;
        Ok(details.and_then(|d| type_attribute(d.static_details.attributes())))
    }

    fn start_housekeeping(&self) {
        if self.housekeeping.started.swap(true, Ordering::SeqCst) {
            return;
        }
        let weak = Arc::downgrade(&self.housekeeping);
        let spawned = std::thread::Builder::new()
            .name("iceoryx2-latched".into())
            .spawn(move || loop {
                std::thread::sleep(Duration::from_millis(10));
                let Some(hk) = weak.upgrade() else { return };
                let live: Vec<Arc<PublisherInner>> = {
                    let mut list = match hk.publishers.lock() {
                        Ok(g) => g,
                        Err(p) => p.into_inner(),
                    };
                    list.retain(|w| w.strong_count() > 0);
                    list.iter().filter_map(Weak::upgrade).collect()
                };
                for p in live {
                    if let Ok(publisher) = p.publisher.lock() {
                        if let Err(e) = publisher.update_connections() {
                            tracing::debug!(topic = %p.topic, "iceoryx2 connection update: {e:?}");
                        }
                    }
                }
            });
        if let Err(e) = spawned {
            tracing::warn!("cannot start the iceoryx2 housekeeping thread: {e}");
        }
    }
}

fn type_attribute(attributes: &iceoryx2::prelude::AttributeSet) -> Option<String> {
    let key = AttributeKey::new(TYPE_ATTRIBUTE.as_bytes()).ok()?;
    attributes
        .key_value(&key, 0)
        .map(|v| String::from_utf8_lossy(v.as_bytes()).into_owned())
}

fn backend(topic: &str, action: &'static str, e: impl std::fmt::Debug) -> TransportError {
    TransportError::Backend {
        backend: BACKEND,
        topic: topic.to_string(),
        action,
        message: format!("{e:?}"),
    }
}

impl Transport for IceoryxTransport {
    fn kind(&self) -> TransportKind {
        TransportKind::Iceoryx2
    }

    fn publisher_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Publisher>> {
        let factory = self.open_service(topic, type_info)?;
        let publisher = factory
            .publisher_builder()
            .initial_max_slice_len(self.config.initial_max_slice_len)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .max_loaned_samples(self.config.publisher_max_loaned_samples)
            .create()
            .map_err(|e| backend(topic, "create a publisher", e))?;
        let inner = Arc::new(PublisherInner {
            topic: topic.to_string(),
            publisher: Mutex::new(publisher),
        });
        if is_transient_local(qos) {
            if let Ok(mut list) = self.housekeeping.publishers.lock() {
                list.push(Arc::downgrade(&inner));
            }
            self.start_housekeeping();
        }
        Ok(Box::new(IceoryxPublisher {
            inner,
            endpoint: Endpoint::new(topic, type_info, qos),
            factory,
        }))
    }

    fn subscriber_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Subscriber>> {
        let factory = self.open_service(topic, type_info)?;
        let buffer = queue_depth(qos)
            .unwrap_or(usize::MAX)
            .min(self.config.subscriber_max_buffer_size)
            .max(1);
        let history = if is_transient_local(qos) {
            buffer.min(self.config.history_size)
        } else {
            0
        };
        let subscriber = factory
            .subscriber_builder()
            .buffer_size(buffer)
            .history_request(history)
            .create()
            .map_err(|e| backend(topic, "create a subscriber", e))?;
        Ok(Box::new(IceoryxSubscriber {
            endpoint: Endpoint::new(topic, type_info, qos),
            subscriber,
            factory,
            max_poll: self.config.max_poll_interval,
        }))
    }

    fn discover_topics(&self) -> Result<Vec<DiscoveredTopic>> {
        let mut topics = Vec::new();
        Svc::list(&self.iox_config, |details| {
            let config = &details.static_details;
            if matches!(
                config.messaging_pattern(),
                iceoryx2::service::static_config::messaging_pattern::MessagingPattern::PublishSubscribe(_)
            ) {
                if let Some(type_name) = type_attribute(config.attributes()) {
                    topics.push(DiscoveredTopic {
                        topic: config.name().as_str().to_string(),
                        type_name,
                    });
                }
            }
            CallbackProgression::Continue
        })
        .map_err(|e| backend("-", "list services", e))?;
        topics.sort_by(|a, b| a.topic.cmp(&b.topic));
        topics.dedup();
        Ok(topics)
    }
}

struct PublisherInner {
    topic: String,
    publisher: Mutex<IoxPublisher<Svc, [u8], u64>>,
}

struct IceoryxPublisher {
    inner: Arc<PublisherInner>,
    endpoint: Endpoint,
    factory: Factory,
}

impl std::fmt::Debug for IceoryxPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IceoryxPublisher")
            .field("topic", &self.inner.topic)
            .field("type", &self.endpoint.type_info.type_name)
            .finish()
    }
}

impl Publisher for IceoryxPublisher {
    fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }
    fn publish_raw(&self, cdr: &[u8]) -> Result<()> {
        let topic = &self.inner.topic;
        check_cdr_le(topic, cdr)?;
        let publisher = self
            .inner
            .publisher
            .lock()
            .map_err(|_| backend(topic, "lock the publisher", "poisoned"))?;
        let sample = publisher
            .loan_slice_uninit(cdr.len())
            .map_err(|e| backend(topic, "loan a sample", e))?;
        let mut sample = sample.write_from_slice(cdr);
        *sample.user_header_mut() = now_ns();
        sample
            .send()
            .map_err(|e| backend(topic, "send a sample", e))?;
        Ok(())
    }
    fn matched_subscribers(&self) -> usize {
        self.factory.dynamic_config().number_of_subscribers()
    }
}

struct IceoryxSubscriber {
    endpoint: Endpoint,
    subscriber: IoxSubscriber<Svc, [u8], u64>,
    factory: Factory,
    max_poll: Duration,
}

impl std::fmt::Debug for IceoryxSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IceoryxSubscriber")
            .field("topic", &self.endpoint.topic)
            .field("type", &self.endpoint.type_info.type_name)
            .finish()
    }
}

impl Subscriber for IceoryxSubscriber {
    fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }
    fn try_recv_raw(&mut self) -> Result<Option<RawSample>> {
        let mut out = None;
        self.try_recv_with(&mut |bytes, info| {
            out = Some(RawSample {
                data: bytes.to_vec(),
                info: *info,
            })
        })?;
        Ok(out)
    }
    fn try_recv_with(&mut self, f: &mut dyn FnMut(&[u8], &SampleInfo)) -> Result<bool> {
        let sample = self
            .subscriber
            .receive()
            .map_err(|e| backend(&self.endpoint.topic, "receive", e))?;
        Ok(match sample {
            Some(sample) => {
                let source = *sample.user_header();
                let info = SampleInfo {
                    source_time_ns: (source != 0).then_some(source),
                    receive_time_ns: now_ns(),
                };
                f(sample.payload(), &info);
                true
            }
            None => false,
        })
    }
    fn wait(&mut self, timeout: Duration) -> Result<bool> {
        let deadline = Instant::now() + timeout;
        let mut pause = Duration::from_micros(10);
        loop {
            if self
                .subscriber
                .has_samples()
                .map_err(|e| backend(&self.endpoint.topic, "poll", e))?
            {
                return Ok(true);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(false);
            }
            std::thread::sleep(pause.min(deadline - now));
            pause = (pause * 2).min(self.max_poll);
        }
    }
    fn matched_publishers(&self) -> usize {
        self.factory.dynamic_config().number_of_publishers()
    }
}
