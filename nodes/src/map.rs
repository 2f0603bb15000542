//! The logic of `map_node`: the vector map from a file, for fusion nodes that run
//! without the simulator's bags.
//!
//! `map_file` is a Lanelet2 `.osm` map (Autoware's, read by `v2xpnp_data::lanelet2`
//! into the simulator's lane types) or a bag with a `/map/vector` message (a map bag
//! from `v2xpnp map import`, or any scenario bag); the node publishes it once on
//! `map_topic` with the transient-local reliable QoS of the topic table (depth 1), so
//! fusion nodes that start later still get it, and keeps the publisher alive until
//! SIGINT/SIGTERM. `map_id` non-empty replaces the map's id.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Duration;

use serde::{Deserialize, Serialize};
use v2xpnp_msgs::v2xpnp_msgs::VectorMap;
use v2xpnp_ros::params::{NodeConfig, ParamsError};
use v2xpnp_ros::{topics, Qos};

use crate::node::{check, check_transport, Result};
use crate::transport::{Transport, TransportExt, TransportKind, TypedPublisher};

/// The parameters of `map_node`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MapNodeParams {
    /// A Lanelet2 `.osm` file or a bag with a `/map/vector` message.
    pub map_file: String,
    /// VectorMap output (transient-local, reliable).
    pub map_topic: String,
    /// Replaces the map's id when not empty (an imported `.osm` has its stem).
    pub map_id: String,
    /// `iceoryx2` or `dds`.
    pub transport: TransportKind,
}

impl Default for MapNodeParams {
    fn default() -> Self {
        MapNodeParams {
            map_file: String::new(),
            map_topic: topics::MAP.into(),
            map_id: String::new(),
            transport: TransportKind::Iceoryx2,
        }
    }
}

impl MapNodeParams {
    /// Checks that `map_file` is set and the transport reaches other processes.
    ///
    /// # Errors
    ///
    /// [`ParamsError::Invalid`] naming `node` and the parameter.
    pub fn validate(&self, node: &str) -> std::result::Result<(), ParamsError> {
        check(!self.map_file.is_empty(), node, || {
            "`map_file` must be set (a Lanelet2 .osm or a bag with /map/vector)".into()
        })?;
        check_transport(node, self.transport)
    }

    /// Reads `map_file` (and applies `map_id`).
    ///
    /// # Errors
    ///
    /// [`ParamsError::Invalid`] naming `node`, the file and what is wrong with it.
    pub fn load_map(&self, node: &str) -> std::result::Result<VectorMap, ParamsError> {
        let mut map = v2xpnp_data::mapfile::load(self.map_file.as_ref()).map_err(|e| {
            ParamsError::Invalid {
                node: node.to_owned(),
                reason: format!("`map_file`: {e:#}"),
            }
        })?;
        if !self.map_id.is_empty() {
            map.map_id.clone_from(&self.map_id);
        }
        Ok(map)
    }
}

/// Resolves `map_topic` against the node's namespace and remappings.
///
/// # Errors
///
/// An invalid topic name.
pub fn resolve_topics(cfg: &NodeConfig, p: &mut MapNodeParams) -> Result<()> {
    p.map_topic = cfg.resolve_topic(&p.map_topic)?;
    Ok(())
}

/// The running map server: the map, published once, and its publisher kept alive.
#[derive(Debug)]
pub struct MapNode {
    publisher: TypedPublisher<VectorMap>,
    map: VectorMap,
    topic: String,
}

impl MapNode {
    /// Offers `map_topic` transient-local and publishes `map` on it.
    ///
    /// # Errors
    ///
    /// The transport's.
    pub fn new(p: &MapNodeParams, map: VectorMap, transport: &dyn Transport) -> Result<Self> {
        let publisher = transport.publisher::<VectorMap>(&p.map_topic, &map_qos())?;
        publisher.publish(&map)?;
        Ok(Self {
            publisher,
            map,
            topic: p.map_topic.clone(),
        })
    }

    /// The map served.
    pub fn map(&self) -> &VectorMap {
        &self.map
    }

    /// Subscribers matched now.
    pub fn matched_subscribers(&self) -> usize {
        self.publisher.matched_subscribers()
    }

    /// Keeps the publisher (and its transient-local history) alive until `stop`,
    /// logging each change of the number of matched subscribers.
    pub fn run(&self, stop: &AtomicBool) {
        let mut matched = usize::MAX;
        while !stop.load(Ordering::Relaxed) {
            let now = self.matched_subscribers();
            if now != matched {
                tracing::info!("{}: {now} subscriber(s)", self.topic);
                matched = now;
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
}

/// The QoS of the map: transient-local, reliable, depth 1 (the topic table's).
pub fn map_qos() -> Qos {
    Qos::transient_local()
}
