//! In-process channels: a bus shared by the clones of one [`InprocTransport`].
//!
//! Delivery is synchronous (a sample is in every subscriber's queue when `publish`
//! returns), keep-last queues drop their oldest sample, and a transient-local
//! publisher keeps its last `depth` samples for transient-local subscribers that
//! join later. The first endpoint of a topic fixes its type.

use std::collections::{HashMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex, MutexGuard, Weak};
use std::time::Duration;

use v2xpnp_msgs::TypeInfo;
use v2xpnp_ros::Qos;

use super::{
    check_cdr_le, is_transient_local, now_ns, queue_depth, validate_topic, Endpoint, Publisher,
    RawSample, Result, SampleInfo, Subscriber, Transport, TransportError, TransportKind,
};

/// The in-process backend. Clones share one bus.
#[derive(Debug, Clone, Default)]
pub struct InprocTransport {
    bus: Arc<Mutex<Bus>>,
}

#[derive(Debug, Default)]
struct Bus {
    topics: HashMap<String, TopicState>,
}

#[derive(Debug)]
struct TopicState {
    type_name: &'static str,
    subscribers: Vec<Weak<Queue>>,
    /// Live publishers: their id and, when transient-local, their history.
    publishers: Vec<(u64, Option<History>)>,
    next_id: u64,
}

#[derive(Debug)]
struct History {
    depth: usize,
    samples: VecDeque<(Arc<[u8]>, u64)>,
}

#[derive(Debug)]
struct Queue {
    depth: Option<usize>,
    samples: Mutex<VecDeque<(Arc<[u8]>, u64)>>,
    ready: Condvar,
}

impl Queue {
    fn push(&self, data: Arc<[u8]>, source_ns: u64) {
        let mut samples = lock(&self.samples);
        samples.push_back((data, source_ns));
        if let Some(depth) = self.depth {
            while samples.len() > depth {
                samples.pop_front();
            }
        }
        self.ready.notify_all();
    }
}

fn lock<T>(m: &Mutex<T>) -> MutexGuard<'_, T> {
    match m.lock() {
        Ok(guard) => guard,
        Err(poisoned) => poisoned.into_inner(),
    }
}

impl InprocTransport {
    /// A new, empty bus.
    pub fn new() -> Self {
        Self::default()
    }

    fn topic_state<'a>(
        bus: &'a mut Bus,
        topic: &str,
        type_info: TypeInfo,
    ) -> Result<&'a mut TopicState> {
        validate_topic(topic)?;
        let state = bus
            .topics
            .entry(topic.to_string())
            .or_insert_with(|| TopicState {
                type_name: type_info.type_name,
                subscribers: Vec::new(),
                publishers: Vec::new(),
                next_id: 0,
            });
        if state.type_name != type_info.type_name {
            return Err(TransportError::TypeMismatch {
                topic: topic.to_string(),
                existing: state.type_name.to_string(),
                requested: type_info.type_name.to_string(),
            });
        }
        Ok(state)
    }
}

impl Transport for InprocTransport {
    fn kind(&self) -> TransportKind {
        TransportKind::Inproc
    }

    fn publisher_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Publisher>> {
        let mut bus = lock(&self.bus);
        let state = Self::topic_state(&mut bus, topic, type_info)?;
        let id = state.next_id;
        state.next_id += 1;
        let history = is_transient_local(qos).then(|| History {
            depth: queue_depth(qos).unwrap_or(usize::MAX),
            samples: VecDeque::new(),
        });
        state.publishers.push((id, history));
        Ok(Box::new(InprocPublisher {
            bus: self.bus.clone(),
            endpoint: Endpoint::new(topic, type_info, qos),
            id,
        }))
    }

    fn subscriber_raw(
        &self,
        topic: &str,
        type_info: TypeInfo,
        qos: &Qos,
    ) -> Result<Box<dyn Subscriber>> {
        let mut bus = lock(&self.bus);
        let state = Self::topic_state(&mut bus, topic, type_info)?;
        let depth = queue_depth(qos);
        let queue = Arc::new(Queue {
            depth,
            samples: Mutex::new(VecDeque::new()),
            ready: Condvar::new(),
        });
        if is_transient_local(qos) {
            for history in state.publishers.iter().filter_map(|(_, h)| h.as_ref()) {
                let take = depth.unwrap_or(usize::MAX).min(history.samples.len());
                for (data, source_ns) in history.samples.iter().skip(history.samples.len() - take) {
                    queue.push(data.clone(), *source_ns);
                }
            }
        }
        state.subscribers.retain(|w| w.strong_count() > 0);
        state.subscribers.push(Arc::downgrade(&queue));
        Ok(Box::new(InprocSubscriber {
            bus: self.bus.clone(),
            endpoint: Endpoint::new(topic, type_info, qos),
            queue,
        }))
    }

    fn discover_topics(&self) -> Result<Vec<super::DiscoveredTopic>> {
        let bus = lock(&self.bus);
        let mut topics: Vec<_> = bus
            .topics
            .iter()
            .filter(|(_, s)| !s.publishers.is_empty())
            .map(|(topic, s)| super::DiscoveredTopic {
                topic: topic.clone(),
                type_name: s.type_name.to_string(),
            })
            .collect();
        topics.sort_by(|a, b| a.topic.cmp(&b.topic));
        Ok(topics)
    }
}

#[derive(Debug)]
struct InprocPublisher {
    bus: Arc<Mutex<Bus>>,
    endpoint: Endpoint,
    id: u64,
}

impl Publisher for InprocPublisher {
    fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }
    fn publish_raw(&self, cdr: &[u8]) -> Result<()> {
        check_cdr_le(&self.endpoint.topic, cdr)?;
        let data: Arc<[u8]> = Arc::from(cdr);
        let source_ns = now_ns();
        let mut bus = lock(&self.bus);
        let Some(state) = bus.topics.get_mut(&self.endpoint.topic) else {
            return Ok(());
        };
        if let Some((_, Some(history))) = state.publishers.iter_mut().find(|(id, _)| *id == self.id)
        {
            history.samples.push_back((data.clone(), source_ns));
            while history.samples.len() > history.depth {
                history.samples.pop_front();
            }
        }
        state.subscribers.retain(|w| w.strong_count() > 0);
        for queue in state.subscribers.iter().filter_map(Weak::upgrade) {
            queue.push(data.clone(), source_ns);
        }
        Ok(())
    }
    fn matched_subscribers(&self) -> usize {
        let bus = lock(&self.bus);
        bus.topics.get(&self.endpoint.topic).map_or(0, |s| {
            s.subscribers
                .iter()
                .filter(|w| w.strong_count() > 0)
                .count()
        })
    }
}

impl Drop for InprocPublisher {
    fn drop(&mut self) {
        let mut bus = lock(&self.bus);
        if let Some(state) = bus.topics.get_mut(&self.endpoint.topic) {
            state.publishers.retain(|(id, _)| *id != self.id);
        }
    }
}

#[derive(Debug)]
struct InprocSubscriber {
    bus: Arc<Mutex<Bus>>,
    endpoint: Endpoint,
    queue: Arc<Queue>,
}

impl Subscriber for InprocSubscriber {
    fn endpoint(&self) -> &Endpoint {
        &self.endpoint
    }
    fn try_recv_raw(&mut self) -> Result<Option<RawSample>> {
        Ok(lock(&self.queue.samples)
            .pop_front()
            .map(|(data, source_ns)| RawSample {
                data: data.to_vec(),
                info: SampleInfo {
                    source_time_ns: Some(source_ns),
                    receive_time_ns: now_ns(),
                },
            }))
    }
    fn try_recv_with(&mut self, f: &mut dyn FnMut(&[u8], &SampleInfo)) -> Result<bool> {
        let next = lock(&self.queue.samples).pop_front();
        Ok(match next {
            Some((data, source_ns)) => {
                let info = SampleInfo {
                    source_time_ns: Some(source_ns),
                    receive_time_ns: now_ns(),
                };
                f(&data, &info);
                true
            }
            None => false,
        })
    }
    fn wait(&mut self, timeout: Duration) -> Result<bool> {
        let samples = lock(&self.queue.samples);
        if !samples.is_empty() {
            return Ok(true);
        }
        let (samples, _) = match self.queue.ready.wait_timeout(samples, timeout) {
            Ok(r) => r,
            Err(poisoned) => poisoned.into_inner(),
        };
        Ok(!samples.is_empty())
    }
    fn matched_publishers(&self) -> usize {
        let bus = lock(&self.bus);
        bus.topics
            .get(&self.endpoint.topic)
            .map_or(0, |s| s.publishers.len())
    }
}
