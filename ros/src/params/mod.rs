//! ROS 2 style configuration of executables: parameter files, `--ros-args`, a typed
//! view of the merged parameters and ROS 2 name resolution.
//!
//! A node is configured the way `ros2 run pkg exec --ros-args ...` configures a ROS 2
//! node, so the same command lines and parameter files work for `agent_node` and
//! `fusion_node`:
//!
//! ```text
//! agent_node --ros-args -r __ns:=/cav1 -r __node:=agent_node \
//!     --params-file launch_yaml/params/nodes.yaml -p agent_id:=cav1 -p agent_index:=1 \
//!     -r lidar/points:=/cav1/velodyne_points --log-level debug
//! ```
//!
//! - [`ParamFile`]: the ROS 2 parameter YAML (`/**: ros__parameters: {...}`,
//!   `node_name: ros__parameters:`, `/ns/node_name:`, namespaces as nested keys), nested
//!   keys flattened with `.`, node keys matched by [`node_pattern_matches`] (`/**` any
//!   number of namespace tokens, `*` exactly one).
//! - [`RosArgs`]: the `--ros-args ... [--]` part of a command line (`-p`, `--param`,
//!   `--params-file`, `-r`, `--remap`, `__ns:=`, `__node:=`, `--log-level`).
//! - [`NodeConfig`]: both merged for one node, in command-line order, later values
//!   overriding earlier ones (rcl's rule); [`NodeConfig::typed`] fills a serde struct
//!   declared by the node and [`NodeConfig::resolve_topic`] resolves topic names
//!   (relative, `~/private`, `{node}`, remaps) as rcl does.
//! - The parameter structs of our two nodes live next to them
//!   (`v2xpnp_nodes::agent::AgentNodeParams`, `v2xpnp_nodes::fusion::FusionNodeParams`).
//!
//! Module layout: [`value`](self) types values, `file` reads parameter files, `names`
//! is the one validator of ROS 2 names, `args` parses `--ros-args`, `config` merges
//! them for one node, `de` is the serde view.
//!
//! ```
//! use serde::Deserialize;
//! use v2xpnp_ros::params::NodeConfig;
//!
//! #[derive(Debug, Default, Deserialize)]
//! #[serde(default, deny_unknown_fields)]
//! struct Agent {
//!     agent_id: String,
//!     points_topic: String,
//! }
//!
//! let args = ["--ros-args", "-r", "__ns:=/cav1", "-p", "agent_id:=cav1", "-p", "points_topic:=lidar/points"];
//! let cfg = NodeConfig::from_args("agent_node", "/", args)?;
//! assert_eq!(cfg.fqn(), "/cav1/agent_node");
//! let params = cfg.typed::<Agent>()?;
//! assert_eq!(params.node.agent_id, "cav1");
//! assert!(!params.use_sim_time);
//! assert_eq!(cfg.resolve_topic(&params.node.points_topic)?, "/cav1/lidar/points");
//! # Ok::<(), v2xpnp_ros::params::ParamsError>(())
//! ```
//!
//! Deviations from ROS 2, all on the strict side or documented here:
//! - Scalars are typed by YAML 1.2 (core schema): `true`/`True`/`TRUE` are booleans,
//!   `yes`/`on` are strings (rcl also reads those as booleans: write `true`).
//! - An integer is accepted where the struct declares a floating-point parameter
//!   (`step_hz: 2` for `2.0`); rclcpp would refuse it.
//! - A parameter nobody declared is an error (rclcpp ignores such overrides unless
//!   `allow_undeclared_parameters`); that catches typos in launch and parameter files.
//! - Arrays may not mix types, except integers and floats (promoted to floats); an
//!   empty array `[]` fits any array parameter.

use std::path::PathBuf;

mod args;
mod config;
mod de;
mod file;
mod names;
#[cfg(test)]
mod tests;
mod value;

pub use args::*;
pub use config::*;
pub use file::*;
pub use names::*;
pub use value::*;

/// Parameters every node takes besides its own ([`Params`] holds them).
pub const STANDARD_PARAMS: &[&str] = &["use_sim_time"];

/// Errors of configuration: reading files, parsing arguments, names and typed values.
#[derive(Debug, thiserror::Error)]
pub enum ParamsError {
    /// A parameter file could not be read.
    #[error("cannot read parameter file {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        #[source]
        source: std::io::Error,
    },
    /// A parameter file is not YAML.
    #[error("parameter file {}: {source}", path.display())]
    Yaml {
        /// The file.
        path: PathBuf,
        /// The parser's error, with line and column.
        #[source]
        source: serde_norway::Error,
    },
    /// A parameter file is YAML but not in the ROS 2 parameter layout.
    #[error("parameter file {}: at `{key}`: {reason}", path.display())]
    FileFormat {
        /// The file.
        path: PathBuf,
        /// Where in the file (node key and parameter name).
        key: String,
        /// What is wrong.
        reason: String,
    },
    /// A `--ros-args` argument that cannot be parsed.
    #[error("ROS argument `{arg}`: {reason}")]
    RosArg {
        /// The argument as given.
        arg: String,
        /// What is wrong.
        reason: String,
    },
    /// A node name, namespace or topic name that breaks the ROS 2 naming rules.
    #[error("invalid {kind} `{name}`: {reason}")]
    InvalidName {
        /// `node name`, `namespace` or `topic name`.
        kind: &'static str,
        /// The name.
        name: String,
        /// Which rule it breaks.
        reason: String,
    },
    /// A parameter whose value does not fit the type the node declares.
    #[error("parameter `{param}` ({origin}): {reason}")]
    Type {
        /// The parameter's full (dotted) name.
        param: String,
        /// Where its value was set.
        origin: ParamOrigin,
        /// The type mismatch.
        reason: String,
    },
    /// A parameter the node does not declare.
    #[error("unknown parameter `{param}` ({origin}): {reason}")]
    Unknown {
        /// The parameter's full (dotted) name.
        param: String,
        /// Where it was set.
        origin: ParamOrigin,
        /// The parameters that are declared there.
        reason: String,
    },
    /// The parameters of a node as a whole are invalid (a required one is missing, two
    /// contradict each other).
    #[error("parameters of node {node}: {reason}")]
    Invalid {
        /// The node's fully qualified name (or the parameter group).
        node: String,
        /// What is wrong.
        reason: String,
    },
}

pub(crate) type Result<T, E = ParamsError> = std::result::Result<T, E>;
