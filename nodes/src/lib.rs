//! The ROS 2 nodes of v2xpnp-ros and the transports they talk over.
//!
//! - [`transport`]: one [`transport::Transport`] trait over CDR bytes, with the
//!   backends in-process ([`transport::inproc`]), iceoryx2 shared memory
//!   ([`transport::iceoryx`], the default inside a host) and DDS
//!   ([`transport::dds`], ros2-client over RustDDS, between hosts).
//! - [`netns`]: private network namespaces; no DDS participant opens outside one
//!   on a development machine.
//! - The parameters of each node live next to it ([`agent::AgentNodeParams`],
//!   [`fusion::FusionNodeParams`]); the ROS 2 tooling they are read with (parameter
//!   files, `--ros-args`, names, QoS, topics, launch files) is `v2xpnp-ros`.
//! - [`agent`] and [`fusion`]: the logic of the `agent_node` and `fusion_node`
//!   executables (`src/bin/`), over an injected [`transport::Transport`] and
//!   [`clock::Clock`], so tests run them in one process on the in-process transport;
//!   [`convert`] holds their message conventions, [`drops`] their drop counters,
//!   [`node`] what both share (errors, start-up, shutdown), [`watch`] the log line
//!   naming an input that stays silent, [`diagnostics`] their `/diagnostics` status
//!   and `~/debug/processing_time_ms`.
//! - [`parameters`]: a running node's ROS 2 parameters (all listed, a few settable
//!   at run time), served over DDS by [`param_services`] (`ros2 param` reaches the
//!   nodes); [`rosout`]: their log lines on `/rosout`.
//! - [`trust`]: the fusion node's trust store (agent ids and the public keys their
//!   signed features and states must verify with, `v2xpnp_msgs::auth`).
//! - [`map`]: the logic of `map_node`, which serves the vector map from a file (a
//!   Lanelet2 `.osm` map or a map bag) transient-local.
//!
//! See `nodes/README.md` for the QoS each backend honours, the iceoryx2 settings,
//! DDS pacing and the test harness.
//!
//! Owns the running nodes and their transports. ROS 2 tooling (parameters, names,
//! QoS, topics, launch) is `v2xpnp-ros`; shared words are `v2xpnp-vocab`. Must not
//! depend on: the command line, the trainer (`v2xpnp-pipeline`).

pub mod agent;
pub mod clock;
pub mod convert;
pub mod diagnostics;
pub mod drops;
pub mod fusion;
pub mod map;
pub mod netns;
pub mod node;
pub mod param_services;
pub mod parameters;
pub mod rosout;
pub mod transport;
pub mod trust;
pub mod watch;
