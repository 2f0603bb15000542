//! MCAP bags in the rosbag2 layout: a typed writer and a streaming reader for the
//! messages of [`v2xpnp_msgs`].
//!
//! The files are laid out as rosbag2's MCAP storage plugin writes them (profile `ros2`,
//! schemas `pkg/msg/Type` in `ros2msg` with the full definition, `cdr` messages,
//! chunked, indexed). `tests/tests/bag_interop.rs` checks them with rosbags and
//! mcap-ros2-support, and reads bags rosbags wrote. A bag is
//! either a bare `.mcap` file or a rosbag2 folder: `<name>_0.mcap` plus a version 9
//! `metadata.yaml` whose QoS profiles match the channels' (rosbags silently yields
//! nothing for a topic where they differ).
//!
//! ```
//! use v2xpnp_msgs::rosgraph_msgs::Clock;
//! use v2xpnp_msgs::builtin_interfaces::Time;
//! use v2xpnp_ros::Qos;
//! use v2xpnp_rosbag::{BagReader, BagWriter, ReadOptions, WriterOptions};
//!
//! # fn main() -> Result<(), v2xpnp_rosbag::BagError> {
//! let dir = tempfile::tempdir().unwrap();
//! let path = dir.path().join("clock_bag");
//! let mut bag = BagWriter::create_folder(&path, WriterOptions::default())?;
//! bag.add_topic::<Clock>("/clock", &Qos::default())?;
//! for i in 0..10u64 {
//!     let t = 1_700_000_000_000_000_000 + i * 100_000_000;
//!     bag.write("/clock", t, &Clock { clock: Time::from_nanos(t as i64) })?;
//! }
//! bag.write_metadata("scenario", [("occlusion".to_string(), "0.31".to_string())].into())?;
//! bag.finish()?;
//!
//! let bag = BagReader::open(&path)?;
//! assert_eq!(bag.topic("/clock").unwrap().message_count, 10);
//! let clocks: Vec<_> = bag.messages::<Clock>("/clock")?.collect::<Result<_, _>>()?;
//! assert_eq!(clocks[3].msg.clock.as_nanos(), clocks[3].log_time_ns as i64);
//! // A time range [start, end) and a topic set, without decoding chunks outside it.
//! let start = 1_700_000_000_200_000_000;
//! let raw = bag.read(&ReadOptions::new().topics(["/clock"]).start_ns(start).end_ns(start + 1))?;
//! assert_eq!(raw.count(), 1);
//! assert_eq!(bag.metadata_record("scenario").unwrap().entries["occlusion"], "0.31");
//! # Ok(())
//! # }
//! ```
//!
//! Owns the bag format (MCAP in the rosbag2 layout, `metadata.yaml`); QoS profiles are
//! `v2xpnp_ros::Qos`. Must not depend on: tch, the model, any transport
//! (`scripts/check_forbidden_deps.sh`).

mod error;
mod guard;
mod metadata_yaml;
mod reader;
mod writer;

pub use error::{BagError, Result};
pub use metadata_yaml::ROSBAG2_VERSION;
pub use reader::{
    BagInfo, BagReader, FileInfo, Messages, MetadataRecord, RawMessage, ReadOptions, Stamped,
    TopicInfo, TopicStats, TypedMessages,
};
pub use writer::{BagWriter, Compression, WriterOptions, WrittenBag, LIBRARY};

/// MCAP profile of rosbag2 files.
pub const PROFILE: &str = "ros2";
/// Schema encoding written: the `.msg` text with its dependencies.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Message encoding (rosbag2's serialization format).
pub const MESSAGE_ENCODING: &str = "cdr";

#[cfg(test)]
mod tests;
