//! The crate's one error type.

use std::path::PathBuf;

use v2xpnp_msgs::CdrError;

/// Everything that can go wrong writing or reading a bag.
///
/// Every variant names the file (or bag folder) it concerns; those about a topic name
/// the topic, and those about one message its log time.
#[derive(Debug, thiserror::Error)]
pub enum BagError {
    /// An I/O operation on a file failed (open, create, map, write, rename...).
    #[error("{}: cannot {action}: {source}", path.display())]
    Io {
        /// The file or folder.
        path: PathBuf,
        /// What was being done, e.g. "open" or "write metadata.yaml".
        action: &'static str,
        /// The OS error.
        source: std::io::Error,
    },
    /// The path does not exist.
    #[error("{}: no such file or folder", path.display())]
    NotFound {
        /// The path asked for.
        path: PathBuf,
    },
    /// A writer refuses to overwrite an existing bag.
    #[error("{}: already exists (a bag writer never overwrites; remove it first)", path.display())]
    AlreadyExists {
        /// The path asked for.
        path: PathBuf,
    },
    /// The file does not start with the MCAP magic bytes.
    #[error("{}: not an MCAP file (bad magic bytes at the start)", path.display())]
    NotMcap {
        /// The file.
        path: PathBuf,
    },
    /// The file starts like an MCAP but ends before its footer: typically a recording
    /// that was interrupted or a partial copy.
    #[error("{}: truncated MCAP file ({size_bytes} bytes): {what}", path.display())]
    Truncated {
        /// The file.
        path: PathBuf,
        /// Its size.
        size_bytes: u64,
        /// What is missing, e.g. "no footer and end magic".
        what: String,
    },
    /// A record's length-prefixed field declares more bytes than the record holds
    /// (checked before the `mcap` crate parses it, which would reserve that much).
    #[error(
        "{}: record at byte {offset} (opcode 0x{opcode:02x}) has a field longer than the record: a corrupt or hostile file",
        path.display()
    )]
    BadRecordLength {
        /// The file.
        path: PathBuf,
        /// Offset of the record (for a record inside an uncompressed chunk, the chunk's).
        offset: usize,
        /// The record's opcode.
        opcode: u8,
    },
    /// The `mcap` crate rejected a record (bad CRC, bad index, bad compression...).
    #[error("{}: {what}: {source}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What was being done, e.g. "read the summary section".
        what: &'static str,
        /// The MCAP error.
        source: mcap::McapError,
    },
    /// A rosbag2 folder without `metadata.yaml`.
    #[error("{}: not a rosbag2 folder (no metadata.yaml)", path.display())]
    MissingMetadataYaml {
        /// The folder.
        path: PathBuf,
    },
    /// `metadata.yaml` is not valid YAML in the rosbag2 layout.
    #[error("{}: invalid rosbag2 metadata.yaml: {source}", path.display())]
    MetadataYaml {
        /// The `metadata.yaml` file.
        path: PathBuf,
        /// The YAML error.
        source: serde_norway::Error,
    },
    /// `metadata.yaml` parses but describes something this reader cannot read.
    #[error("{}: {what}", path.display())]
    UnsupportedBag {
        /// The `metadata.yaml` file.
        path: PathBuf,
        /// What, e.g. "storage_identifier sqlite3 (only mcap is supported)".
        what: String,
    },
    /// A topic whose data is not CDR described by a ROS 2 schema.
    #[error(
        "{}: topic {topic}: schema encoding {schema_encoding:?} / message encoding \
         {message_encoding:?} is not a ROS 2 topic (expected ros2msg or ros2idl / cdr)",
        path.display()
    )]
    UnsupportedEncoding {
        /// The file.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The channel's schema encoding (empty when it has no schema).
        schema_encoding: String,
        /// The channel's message encoding.
        message_encoding: String,
    },
    /// One topic with two different types.
    #[error("{}: topic {topic} has two types, {first} and {second}", path.display())]
    TopicTypeConflict {
        /// The file that added the second type.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The type seen first.
        first: String,
        /// The other type.
        second: String,
    },
    /// A topic that the bag (or the writer) does not have.
    #[error("{}: no topic {topic} (topics: {})", path.display(), available.join(", "))]
    UnknownTopic {
        /// The bag.
        path: PathBuf,
        /// The topic asked for.
        topic: String,
        /// The topics there are.
        available: Vec<String>,
    },
    /// A typed call for a topic of another type.
    #[error("{}: topic {topic} has type {actual}, not {requested}", path.display())]
    TypeMismatch {
        /// The bag.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The type of the topic.
        actual: String,
        /// The type asked for.
        requested: String,
    },
    /// A message does not decode as its topic's type.
    #[error("{}: topic {topic}, message at {log_time_ns} ns: {source}", path.display())]
    Decode {
        /// The bag.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The message's log time.
        log_time_ns: u64,
        /// The CDR error.
        source: CdrError,
    },
    /// A message cannot be encoded, or raw bytes are not CDR.
    #[error("{}: topic {topic}: {source}", path.display())]
    Encode {
        /// The bag.
        path: PathBuf,
        /// The topic.
        topic: String,
        /// The CDR error.
        source: CdrError,
    },
}

/// Result with [`BagError`].
pub type Result<T, E = BagError> = std::result::Result<T, E>;
