//! ROS 2 tooling for the v2xpnp-ros executables, with no transport and no model in
//! it, so the tools and their tests build without libtorch, iceoryx2 or DDS:
//!
//! - [`params`]: parameter files, `--ros-args`, a typed serde view of a node's merged
//!   parameters and the one validator of ROS 2 names (nodes, namespaces, topics).
//! - [`qos`]: QoS profiles as rosbag2 stores them and the transports honour them.
//! - [`topics`]: the topic table of SPEC section 3 (names, types, default QoS), the one
//!   place a topic name is spelled.
//! - [`launch`]: the ROS 2 launch YAML format resolved into the processes that
//!   `v2xpnp launch` starts.
//! - [`share`]: where the shipped files (launch files, parameters, model configs,
//!   weights, the sample bag) are, in the source tree or an installed prefix.
//!
//! Must not depend on: tch, iceoryx2, ros2-client / rustdds, tokio, or any other
//! v2xpnp crate but `v2xpnp-msgs` (`scripts/check_forbidden_deps.sh` checks it).

pub mod launch;
pub mod params;
pub mod qos;
pub mod share;
pub mod topics;

pub use qos::{Durability, History, Liveliness, Qos, QosDuration, Reliability};
