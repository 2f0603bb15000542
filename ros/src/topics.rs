//! The topics of SPEC section 3: their names (the constants below: every crate
//! spells a topic through them), types and default QoS, for tools that get a topic
//! name without a type (`v2xpnp record --topics /tf`).
//!
//! | topic | type | QoS |
//! |---|---|---|
//! | `/clock` | rosgraph_msgs/Clock | reliable 10 |
//! | `/tf` | tf2_msgs/TFMessage | reliable 100 |
//! | `/tf_static` | tf2_msgs/TFMessage | transient local, reliable 1 |
//! | `/map/vector` | v2xpnp_msgs/VectorMap | transient local, reliable 1 |
//! | `/ground_truth/objects` | v2xpnp_msgs/GroundTruth | reliable 10 |
//! | `/v2x/bev_features` | v2xpnp_msgs/BevFeature | reliable 10 |
//! | `/v2x/agent_states` | v2xpnp_msgs/AgentState | reliable 10 |
//! | `/<agent>/lidar/points` | sensor_msgs/PointCloud2 | sensor data (best effort 5) |
//! | `/<agent>/localization/odometry` | nav_msgs/Odometry | reliable 10 |
//! | `/<ego>/perception/objects` | autoware_perception_msgs/PredictedObjects | reliable 10 |
//! | `/<ego>/perception/markers` | visualization_msgs/MarkerArray | reliable 10 |
//! | `/diagnostics` | diagnostic_msgs/DiagnosticArray | reliable 10 |
//! | `/rosout` | rcl_interfaces/msg/Log | transient local, reliable 1000, lifespan 10 s ([`Qos::rosout`]) |
//!
//! Each node also publishes `~/debug/processing_time_ms` (tier4_debug_msgs/
//! Float64Stamped, [`PROCESSING_TIME`]), a private name (`/cav1/agent_node/debug/..`)
//! that this table does not match. Over DDS the agent and fusion nodes also publish
//! their log lines on `/rosout` and serve the ROS 2 parameter services
//! `~/list_parameters`, `~/get_parameters`, `~/get_parameter_types`,
//! `~/describe_parameters`, `~/set_parameters` and `~/set_parameters_atomically`
//! (rcl_interfaces/srv; [`PARAMETER_SERVICES`]).

use crate::Qos;
use v2xpnp_msgs::{type_info, TypeInfo};

/// `rosgraph_msgs/Clock`: simulated time.
pub const CLOCK: &str = "/clock";
/// `tf2_msgs/TFMessage`: moving frames (`map` -> `<agent>/base_link`).
pub const TF: &str = "/tf";
/// `tf2_msgs/TFMessage`, transient local: fixed frames (`base_link` -> `lidar`).
pub const TF_STATIC: &str = "/tf_static";
/// `v2xpnp_msgs/VectorMap`, transient local: lanes and crosswalks in `map`.
pub const MAP: &str = "/map/vector";
/// `v2xpnp_msgs/GroundTruth`: the simulator's objects.
pub const GROUND_TRUTH: &str = "/ground_truth/objects";
/// `v2xpnp_msgs/BevFeature`: every agent's compressed feature (one shared topic).
pub const BEV_FEATURES: &str = "/v2x/bev_features";
/// `v2xpnp_msgs/AgentState`: every agent's pose and type.
pub const AGENT_STATES: &str = "/v2x/agent_states";
/// Per agent, relative to its namespace: `sensor_msgs/PointCloud2`.
pub const LIDAR_POINTS: &str = "lidar/points";
/// Per agent: `nav_msgs/Odometry` (pose in `map`).
pub const ODOMETRY: &str = "localization/odometry";
/// Per ego: `autoware_perception_msgs/PredictedObjects`.
pub const OBJECTS: &str = "perception/objects";
/// Per ego: `visualization_msgs/MarkerArray`.
pub const MARKERS: &str = "perception/markers";

/// `diagnostic_msgs/DiagnosticArray`: every node's status, once a second.
pub const DIAGNOSTICS: &str = "/diagnostics";
/// Per node, private: `tier4_debug_msgs/Float64Stamped`, the step's processing time
/// in milliseconds (Autoware's `~/debug/processing_time_ms`).
pub const PROCESSING_TIME: &str = "~/debug/processing_time_ms";

/// `rcl_interfaces/msg/Log`: every node's log lines (rcl's `/rosout`).
pub const ROSOUT: &str = "/rosout";
/// The ROS 2 parameter services of a node, private (`~/list_parameters` is
/// `/cav1/agent_node/list_parameters`), with their `rcl_interfaces/srv` types.
pub const PARAMETER_SERVICES: &[(&str, &str)] = &[
    ("list_parameters", "ListParameters"),
    ("get_parameters", "GetParameters"),
    ("get_parameter_types", "GetParameterTypes"),
    ("describe_parameters", "DescribeParameters"),
    ("set_parameters", "SetParameters"),
    ("set_parameters_atomically", "SetParametersAtomically"),
];

/// `/<agent>/<suffix>`: a per-agent topic's absolute name.
pub fn agent_topic(agent: &str, suffix: &str) -> String {
    format!("/{agent}/{suffix}")
}

/// The agent of a per-agent topic `/<agent>/<suffix>` (one token), if it is one.
pub fn agent_of<'a>(topic: &'a str, suffix: &str) -> Option<&'a str> {
    topic
        .strip_prefix('/')?
        .strip_suffix(suffix)?
        .strip_suffix('/')
        .filter(|a| !a.is_empty() && !a.contains('/'))
}

/// A well-known topic: exact (`/clock`) or a suffix after one agent token
/// (`/<agent>/lidar/points`).
#[derive(Debug, Clone, Copy)]
pub struct WellKnown {
    /// `/clock`, or `lidar/points` for a per-agent suffix.
    pub pattern: &'static str,
    /// Whether `pattern` follows one `/<agent>` token.
    pub per_agent: bool,
    /// ROS type name.
    pub type_name: &'static str,
    /// Default QoS.
    pub qos: fn() -> Qos,
}

fn reliable10() -> Qos {
    Qos::reliable(10)
}
fn reliable100() -> Qos {
    Qos::reliable(100)
}

/// The table.
pub const WELL_KNOWN: &[WellKnown] = &[
    WellKnown {
        pattern: CLOCK,
        per_agent: false,
        type_name: "rosgraph_msgs/msg/Clock",
        qos: reliable10,
    },
    WellKnown {
        pattern: TF,
        per_agent: false,
        type_name: "tf2_msgs/msg/TFMessage",
        qos: reliable100,
    },
    WellKnown {
        pattern: TF_STATIC,
        per_agent: false,
        type_name: "tf2_msgs/msg/TFMessage",
        qos: Qos::transient_local,
    },
    WellKnown {
        pattern: MAP,
        per_agent: false,
        type_name: "v2xpnp_msgs/msg/VectorMap",
        qos: Qos::transient_local,
    },
    WellKnown {
        pattern: GROUND_TRUTH,
        per_agent: false,
        type_name: "v2xpnp_msgs/msg/GroundTruth",
        qos: reliable10,
    },
    WellKnown {
        pattern: BEV_FEATURES,
        per_agent: false,
        type_name: "v2xpnp_msgs/msg/BevFeature",
        qos: reliable10,
    },
    WellKnown {
        pattern: AGENT_STATES,
        per_agent: false,
        type_name: "v2xpnp_msgs/msg/AgentState",
        qos: reliable10,
    },
    WellKnown {
        pattern: DIAGNOSTICS,
        per_agent: false,
        type_name: "diagnostic_msgs/msg/DiagnosticArray",
        qos: reliable10,
    },
    WellKnown {
        pattern: ROSOUT,
        per_agent: false,
        type_name: "rcl_interfaces/msg/Log",
        qos: Qos::rosout,
    },
    WellKnown {
        pattern: LIDAR_POINTS,
        per_agent: true,
        type_name: "sensor_msgs/msg/PointCloud2",
        qos: Qos::sensor_data,
    },
    WellKnown {
        pattern: ODOMETRY,
        per_agent: true,
        type_name: "nav_msgs/msg/Odometry",
        qos: reliable10,
    },
    WellKnown {
        pattern: OBJECTS,
        per_agent: true,
        type_name: "autoware_perception_msgs/msg/PredictedObjects",
        qos: reliable10,
    },
    WellKnown {
        pattern: MARKERS,
        per_agent: true,
        type_name: "visualization_msgs/msg/MarkerArray",
        qos: reliable10,
    },
];

/// The table entry of `topic`, if any.
pub fn well_known(topic: &str) -> Option<&'static WellKnown> {
    WELL_KNOWN.iter().find(|w| {
        if w.per_agent {
            agent_of(topic, w.pattern).is_some()
        } else {
            topic == w.pattern
        }
    })
}

/// The type and default QoS of a well-known topic.
pub fn lookup(topic: &str) -> Option<(TypeInfo, Qos)> {
    let w = well_known(topic)?;
    Some((type_info(w.type_name)?, (w.qos)()))
}

/// The QoS rosbag2 conventions give a topic without recorded QoS: the table's, or
/// the rclcpp default (reliable, keep last 10, volatile).
pub fn default_qos(topic: &str) -> Qos {
    well_known(topic).map_or_else(Qos::default, |w| (w.qos)())
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn table_resolves_types_and_patterns() {
        for w in WELL_KNOWN {
            assert!(type_info(w.type_name).is_some(), "{}", w.type_name);
        }
        let (t, q) = lookup("/cav1/lidar/points").unwrap();
        assert_eq!(t.type_name, "sensor_msgs/msg/PointCloud2");
        assert_eq!(q, Qos::sensor_data());
        assert_eq!(lookup("/map/vector").unwrap().1, Qos::transient_local());
        assert_eq!(
            lookup("/rsu1/localization/odometry").unwrap().0.type_name,
            "nav_msgs/msg/Odometry"
        );
        assert!(lookup("/a/b/lidar/points").is_none());
        assert!(lookup("/lidar/points").is_none());
        assert!(lookup("/unknown").is_none());
        assert_eq!(
            lookup(DIAGNOSTICS).unwrap().0.type_name,
            "diagnostic_msgs/msg/DiagnosticArray"
        );
        assert_eq!(agent_of("/cav1/lidar/points", LIDAR_POINTS), Some("cav1"));
        assert_eq!(agent_of("/a/b/lidar/points", LIDAR_POINTS), None);
        assert_eq!(agent_of("/lidar/points", LIDAR_POINTS), None);
        assert_eq!(agent_topic("rsu1", ODOMETRY), "/rsu1/localization/odometry");
        assert_eq!(default_qos("/unknown"), Qos::default());
    }
}
