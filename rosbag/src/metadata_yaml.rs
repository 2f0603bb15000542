//! `metadata.yaml` of a rosbag2 folder (format version 9, as ROS 2 Jazzy writes it).
//!
//! Writing produces every key rosbag2 and rosbags expect. Reading is lenient: only what
//! locating and opening the storage files needs is required, so bags of older versions
//! (Humble writes version 5) open too.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use v2xpnp_ros::Qos;

/// The rosbag2 metadata format version written.
pub const ROSBAG2_VERSION: u32 = 9;

/// The whole file: one top-level key.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct MetadataFile {
    pub rosbag2_bagfile_information: BagfileInformation,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct BagfileInformation {
    pub version: u32,
    pub storage_identifier: String,
    #[serde(default)]
    pub duration: Duration,
    #[serde(default)]
    pub starting_time: StartingTime,
    #[serde(default)]
    pub message_count: u64,
    #[serde(default)]
    pub topics_with_message_count: Vec<TopicWithMessageCount>,
    #[serde(default)]
    pub compression_format: String,
    #[serde(default)]
    pub compression_mode: String,
    pub relative_file_paths: Vec<String>,
    #[serde(default)]
    pub files: Vec<FileInformation>,
    #[serde(default)]
    pub custom_data: Option<BTreeMap<String, String>>,
    #[serde(default)]
    pub ros_distro: String,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(crate) struct Duration {
    pub nanoseconds: u64,
}

#[derive(Debug, Clone, Copy, Default, Serialize, Deserialize)]
pub(crate) struct StartingTime {
    pub nanoseconds_since_epoch: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct TopicWithMessageCount {
    pub topic_metadata: TopicMetadata,
    #[serde(default)]
    pub message_count: u64,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct TopicMetadata {
    pub name: String,
    #[serde(rename = "type")]
    pub type_name: String,
    pub serialization_format: String,
    /// A list in version 9; a YAML string in versions 4 to 8 (not needed on read).
    #[serde(default, deserialize_with = "lenient_qos")]
    pub offered_qos_profiles: Vec<Qos>,
    #[serde(default)]
    pub type_description_hash: String,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub(crate) struct FileInformation {
    pub path: String,
    pub starting_time: StartingTime,
    pub duration: Duration,
    pub message_count: u64,
}

/// Accepts the version 9 list, the older string, or anything else as "unknown" (empty):
/// the reader takes QoS from the MCAP channels, so this never blocks opening a bag.
fn lenient_qos<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<Qos>, D::Error> {
    #[derive(Deserialize)]
    #[serde(untagged)]
    enum Either {
        List(Vec<Qos>),
        Text(String),
        Other(serde::de::IgnoredAny),
    }
    Ok(match Either::deserialize(d)? {
        Either::List(v) => v,
        Either::Text(s) => Qos::profiles_from_yaml(&s).unwrap_or_default(),
        Either::Other(_) => Vec::new(),
    })
}
