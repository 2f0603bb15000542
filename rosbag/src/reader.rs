//! [`BagReader`]: streaming, time-ordered reads of a `.mcap` file or a rosbag2 folder.

use std::cmp::Reverse;
use std::collections::{BTreeMap, BTreeSet, BinaryHeap, HashMap};
use std::fs::File;
use std::marker::PhantomData;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

use mcap::records::{op, Record};
use mcap::sans_io::indexed_reader::ReadOrder;
use mcap::sans_io::{IndexedReadEvent, IndexedReader, IndexedReaderOptions};
use memmap2::Mmap;
use serde::Serialize;
use v2xpnp_msgs::{cdr, RosMessage};

use crate::error::{BagError, Result};
use crate::metadata_yaml::MetadataFile;
use crate::MESSAGE_ENCODING;
use v2xpnp_ros::Qos;

/// One message as stored: its topic, type, times and CDR bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawMessage {
    /// Topic name.
    pub topic: Arc<str>,
    /// ROS type name as the schema names it (`pkg/msg/Type`).
    pub type_name: Arc<str>,
    /// Log (receive) time.
    pub log_time_ns: u64,
    /// Publish time.
    pub publish_time_ns: u64,
    /// CDR bytes with their 4-byte encapsulation header.
    pub data: Vec<u8>,
}

/// A decoded message with its times.
#[derive(Debug, Clone, PartialEq)]
pub struct Stamped<T> {
    /// Log (receive) time.
    pub log_time_ns: u64,
    /// Publish time.
    pub publish_time_ns: u64,
    /// The message.
    pub msg: T,
}

/// A topic of a bag.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TopicInfo {
    /// Topic name.
    pub name: String,
    /// ROS type name (`pkg/msg/Type`).
    pub type_name: String,
    /// Message encoding (`cdr`); rosbag2 calls it the serialization format.
    pub serialization_format: String,
    /// Schema encoding (`ros2msg` or `ros2idl`; empty without a schema).
    pub schema_encoding: String,
    /// Messages on the topic.
    pub message_count: u64,
    /// The QoS profiles offered by its publishers (from the first channel).
    pub offered_qos_profiles: Vec<Qos>,
}

/// A topic's statistics, from [`BagReader::info`].
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct TopicStats {
    /// The topic.
    #[serde(flatten)]
    pub topic: TopicInfo,
    /// Log time of its first message.
    pub first_ns: Option<u64>,
    /// Log time of its last message.
    pub last_ns: Option<u64>,
}

impl TopicStats {
    /// Mean message rate: (count - 1) / (last - first); `None` below two messages or
    /// for messages all at one time.
    pub fn frequency_hz(&self) -> Option<f64> {
        let (first, last) = (self.first_ns?, self.last_ns?);
        if self.topic.message_count < 2 || last <= first {
            return None;
        }
        Some((self.topic.message_count - 1) as f64 / ((last - first) as f64 * 1e-9))
    }
}

/// An MCAP `Metadata` record.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct MetadataRecord {
    /// Its name.
    pub name: String,
    /// Its entries.
    pub entries: BTreeMap<String, String>,
}

/// One MCAP file of a bag.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct FileInfo {
    /// The file.
    pub path: PathBuf,
    /// Its size.
    pub size_bytes: u64,
    /// The MCAP profile (`ros2` for rosbag2).
    pub profile: String,
    /// The library that wrote it.
    pub library: String,
    /// Messages in it.
    pub message_count: u64,
    /// Chunks in it.
    pub chunk_count: u64,
    /// Chunk compressions used (`zstd`, `lz4`, `none`).
    pub compression: Vec<String>,
    /// Whether its summary section (with chunk indexes) was used; otherwise it was
    /// scanned from start to end.
    pub indexed: bool,
}

/// Everything `v2xpnp bag info` shows.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct BagInfo {
    /// The bag as opened: a `.mcap` file or a rosbag2 folder.
    pub path: PathBuf,
    /// `mcap`.
    pub storage_identifier: String,
    /// `ros_distro` of `metadata.yaml` (rosbag2 folders only).
    pub ros_distro: Option<String>,
    /// Its MCAP files.
    pub files: Vec<FileInfo>,
    /// Total size of the files.
    pub size_bytes: u64,
    /// Messages in the bag.
    pub message_count: u64,
    /// Log time of the first message.
    pub start_ns: Option<u64>,
    /// Log time of the last message.
    pub end_ns: Option<u64>,
    /// `end - start` (0 for an empty bag).
    pub duration_ns: u64,
    /// Topics, sorted by name.
    pub topics: Vec<TopicStats>,
    /// Metadata records, in file order.
    pub metadata: Vec<MetadataRecord>,
    /// Chunk compressions used over all files.
    pub compression: Vec<String>,
}

/// Which messages [`BagReader::read`] yields: topics and a log-time range
/// `[start_ns, end_ns)`.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadOptions {
    topics: Option<BTreeSet<String>>,
    start_ns: Option<u64>,
    end_ns: Option<u64>,
}

impl ReadOptions {
    /// Every topic, all times.
    pub fn new() -> Self {
        Self::default()
    }
    /// Only these topics (each must exist in the bag).
    pub fn topics<I, S>(mut self, topics: I) -> Self
    where
        I: IntoIterator<Item = S>,
        S: Into<String>,
    {
        self.topics = Some(topics.into_iter().map(Into::into).collect());
        self
    }
    /// Only messages logged at or after `start_ns`.
    pub fn start_ns(mut self, start_ns: u64) -> Self {
        self.start_ns = Some(start_ns);
        self
    }
    /// Only messages logged before `end_ns`.
    pub fn end_ns(mut self, end_ns: u64) -> Self {
        self.end_ns = Some(end_ns);
        self
    }
}

/// Per-channel counts and log-time bounds.
#[derive(Debug, Clone, Copy, Default)]
struct ChannelStats {
    count: u64,
    first_ns: Option<u64>,
    last_ns: Option<u64>,
}

impl ChannelStats {
    fn add(&mut self, log_time_ns: u64) {
        self.count += 1;
        self.first_ns = Some(self.first_ns.map_or(log_time_ns, |t| t.min(log_time_ns)));
        self.last_ns = Some(self.last_ns.map_or(log_time_ns, |t| t.max(log_time_ns)));
    }
    fn merge(&mut self, other: &ChannelStats) {
        self.count += other.count;
        self.first_ns = min_opt(self.first_ns, other.first_ns);
        self.last_ns = max_opt(self.last_ns, other.last_ns);
    }
}

fn min_opt(a: Option<u64>, b: Option<u64>) -> Option<u64> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.min(b)),
        (a, b) => a.or(b),
    }
}

fn max_opt(a: Option<u64>, b: Option<u64>) -> Option<u64> {
    match (a, b) {
        (Some(a), Some(b)) => Some(a.max(b)),
        (a, b) => a.or(b),
    }
}

/// A channel of one file.
#[derive(Debug)]
struct ChannelMeta {
    topic: Arc<str>,
    type_name: Arc<str>,
    schema_encoding: String,
    message_encoding: String,
    qos: Vec<Qos>,
    count: u64,
}

#[derive(Debug, Clone, Copy)]
enum BlockKind {
    /// A Chunk record at this file offset.
    Chunk,
    /// A Message record outside any chunk at this file offset.
    Message,
}

/// Something that holds messages, for the files we merge ourselves: a chunk or a lone
/// message record.
#[derive(Debug, Clone)]
struct Block {
    kind: BlockKind,
    offset: u64,
    start_ns: u64,
    end_ns: u64,
    /// Channels with messages in it, where known.
    channels: Option<BTreeSet<u16>>,
    compression: String,
}

/// How a file is read. Blocks are sorted by (start_ns, offset).
#[derive(Debug)]
enum Layout {
    /// A summary with chunk indexes, every chunk uncompressed: reads go through mcap's
    /// `IndexedReader`. Per chunk index, whether its CRC was found good by a read
    /// (the file does not change while open, so once is enough).
    Indexed(Box<mcap::Summary>, Vec<AtomicBool>),
    /// A summary with chunk indexes, some chunks compressed: ours, as `IndexedReader`
    /// skips chunk CRCs and checking them first decompresses each chunk twice (reads
    /// 1.5-2x slower than ours on zstd and lz4 bags, BENCHMARKS.md).
    Chunked(Box<mcap::Summary>, Vec<Block>),
    /// No usable summary: `IndexedReader` needs one, so we merge the blocks our scan
    /// found.
    Scanned(Vec<Block>),
}

impl Layout {
    fn summary(&self) -> Option<&mcap::Summary> {
        match self {
            Layout::Indexed(summary, _) | Layout::Chunked(summary, _) => Some(summary),
            Layout::Scanned(_) => None,
        }
    }
}

#[derive(Debug)]
struct McapFile {
    path: PathBuf,
    map: Mmap,
    profile: String,
    library: String,
    channels: BTreeMap<u16, ChannelMeta>,
    layout: Layout,
    /// Known after a linear scan; computed on demand otherwise.
    scanned_stats: Option<BTreeMap<u16, ChannelStats>>,
    bounds: Option<(u64, u64)>,
    metadata: Vec<MetadataRecord>,
}

/// Reads a bag: a bare `.mcap` file or a rosbag2 folder (`metadata.yaml` and the MCAP
/// files it lists).
///
/// Files are memory-mapped, never read whole. With a summary section (what rosbag2,
/// rosbags and [`crate::BagWriter`] write) only the summary is parsed at open;
/// without one, the file is scanned once. Reads decompress only the chunks whose
/// time range and channels match, check their CRCs, and yield messages in log-time
/// order across chunks and files, overlapping or not. Files with a summary and
/// uncompressed chunks (what `v2xpnp simulate` writes) are read through mcap's
/// `IndexedReader`; the others through our own merge of their chunks.
///
/// The maps assume the files do not change while open (as any mmap reader does).
#[derive(Debug)]
pub struct BagReader {
    path: PathBuf,
    folder: Option<FolderInfo>,
    files: Vec<McapFile>,
    topics: Vec<TopicInfo>,
    topic_index: BTreeMap<String, usize>,
}

#[derive(Debug)]
struct FolderInfo {
    ros_distro: String,
}

impl BagReader {
    /// Opens a `.mcap` file or a rosbag2 folder.
    pub fn open(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        let meta = std::fs::metadata(&path).map_err(|source| match source.kind() {
            std::io::ErrorKind::NotFound => BagError::NotFound { path: path.clone() },
            _ => BagError::Io {
                path: path.clone(),
                action: "open",
                source,
            },
        })?;
        let (folder, file_paths) = if meta.is_dir() {
            let (folder, files) = read_metadata_yaml(&path)?;
            (Some(folder), files)
        } else {
            (None, vec![path.clone()])
        };
        let files = file_paths
            .iter()
            .map(|p| McapFile::open(p))
            .collect::<Result<Vec<_>>>()?;

        let mut topics: Vec<TopicInfo> = Vec::new();
        let mut topic_index: BTreeMap<String, usize> = BTreeMap::new();
        for file in &files {
            for channel in file.channels.values() {
                match topic_index.get(&*channel.topic) {
                    Some(&i) => {
                        let topic = &mut topics[i];
                        if normalize_type(&topic.type_name) != normalize_type(&channel.type_name) {
                            return Err(BagError::TopicTypeConflict {
                                path: file.path.clone(),
                                topic: topic.name.clone(),
                                first: topic.type_name.clone(),
                                second: channel.type_name.to_string(),
                            });
                        }
                        topic.message_count += channel.count;
                    }
                    None => {
                        topic_index.insert(channel.topic.to_string(), topics.len());
                        topics.push(TopicInfo {
                            name: channel.topic.to_string(),
                            type_name: channel.type_name.to_string(),
                            serialization_format: channel.message_encoding.clone(),
                            schema_encoding: channel.schema_encoding.clone(),
                            message_count: channel.count,
                            offered_qos_profiles: channel.qos.clone(),
                        });
                    }
                }
            }
        }
        // Sorted by name, so the order does not depend on channel ids.
        let mut order: Vec<usize> = (0..topics.len()).collect();
        order.sort_by(|&a, &b| topics[a].name.cmp(&topics[b].name));
        let topics: Vec<TopicInfo> = order.into_iter().map(|i| topics[i].clone()).collect();
        let topic_index = topics
            .iter()
            .enumerate()
            .map(|(i, t)| (t.name.clone(), i))
            .collect();
        Ok(Self {
            path,
            folder,
            files,
            topics,
            topic_index,
        })
    }

    /// The bag as opened.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// The MCAP files, in the order `metadata.yaml` lists them.
    pub fn files(&self) -> Vec<&Path> {
        self.files.iter().map(|f| f.path.as_path()).collect()
    }

    /// The topics, sorted by name.
    pub fn topics(&self) -> &[TopicInfo] {
        &self.topics
    }

    /// One topic.
    pub fn topic(&self, name: &str) -> Option<&TopicInfo> {
        self.topic_index.get(name).map(|&i| &self.topics[i])
    }

    /// Messages in the bag.
    pub fn message_count(&self) -> u64 {
        self.topics.iter().map(|t| t.message_count).sum()
    }

    /// Log times of the first and last message, if any.
    pub fn time_bounds(&self) -> Option<(u64, u64)> {
        self.files
            .iter()
            .filter_map(|f| f.bounds)
            .reduce(|a, b| (a.0.min(b.0), a.1.max(b.1)))
    }

    /// The metadata records of all files, in order.
    pub fn metadata(&self) -> Vec<&MetadataRecord> {
        self.files.iter().flat_map(|f| f.metadata.iter()).collect()
    }

    /// The metadata record called `name` (the first, if several).
    pub fn metadata_record(&self, name: &str) -> Option<&MetadataRecord> {
        self.files
            .iter()
            .flat_map(|f| f.metadata.iter())
            .find(|m| m.name == name)
    }

    /// Log times of every message on `topic`, sorted, without reading the messages
    /// where the files have message indexes (what rosbag2, rosbags and our writer
    /// write); blocks without one are decompressed.
    pub fn log_times(&self, topic: &str) -> Result<Vec<u64>> {
        if !self.topic_index.contains_key(topic) {
            return Err(self.unknown_topic(topic));
        }
        let mut times = Vec::new();
        for file in &self.files {
            let channels: BTreeSet<u16> = file
                .channels
                .iter()
                .filter(|(_, c)| &*c.topic == topic)
                .map(|(&id, _)| id)
                .collect();
            if !channels.is_empty() {
                file.for_each_log_time(Some(&channels), &mut |_, t| times.push(t))?;
            }
        }
        times.sort_unstable();
        Ok(times)
    }

    /// Statistics of the bag, its files and its topics (per-topic times come from the
    /// message indexes, or from decompressing chunks that have none).
    pub fn info(&self) -> Result<BagInfo> {
        let mut per_topic: BTreeMap<&str, ChannelStats> = BTreeMap::new();
        let mut files = Vec::new();
        let mut compression = BTreeSet::new();
        for file in &self.files {
            let stats = file.channel_stats()?;
            for (id, s) in &stats {
                if let Some(channel) = file.channels.get(id) {
                    per_topic.entry(&channel.topic).or_default().merge(s);
                }
            }
            let chunk_compressions = file.chunk_compressions();
            let chunk_count = chunk_compressions.len() as u64;
            let file_compression: BTreeSet<String> = chunk_compressions
                .into_iter()
                .map(|c| if c.is_empty() { "none" } else { c }.to_string())
                .collect();
            compression.extend(file_compression.iter().cloned());
            files.push(FileInfo {
                path: file.path.clone(),
                size_bytes: file.map.len() as u64,
                profile: file.profile.clone(),
                library: file.library.clone(),
                message_count: file.channels.values().map(|c| c.count).sum(),
                chunk_count,
                compression: file_compression.into_iter().collect(),
                indexed: file.layout.summary().is_some(),
            });
        }
        let topics = self
            .topics
            .iter()
            .map(|t| {
                let s = per_topic.get(t.name.as_str()).copied().unwrap_or_default();
                TopicStats {
                    topic: t.clone(),
                    first_ns: s.first_ns,
                    last_ns: s.last_ns,
                }
            })
            .collect();
        let bounds = self.time_bounds();
        Ok(BagInfo {
            path: self.path.clone(),
            storage_identifier: "mcap".to_string(),
            ros_distro: self.folder.as_ref().map(|f| f.ros_distro.clone()),
            size_bytes: files.iter().map(|f| f.size_bytes).sum(),
            files,
            message_count: self.message_count(),
            start_ns: bounds.map(|b| b.0),
            end_ns: bounds.map(|b| b.1),
            duration_ns: bounds.map_or(0, |b| b.1 - b.0),
            topics,
            metadata: self.metadata().into_iter().cloned().collect(),
            compression: compression.into_iter().collect(),
        })
    }

    /// Streams the messages `options` selects, in log-time order (ties in file order,
    /// except between chunks that overlap in time; across the files of a folder in the
    /// order `metadata.yaml` lists them). Fails up front for an unknown topic or a
    /// selected topic that is not ROS 2 CDR; decoding errors come from the iterator,
    /// which then ends.
    pub fn read(&self, options: &ReadOptions) -> Result<Messages<'_>> {
        if let Some(topics) = &options.topics {
            for topic in topics {
                if !self.topic_index.contains_key(topic) {
                    return Err(self.unknown_topic(topic));
                }
            }
        }
        let wanted = |topic: &str| options.topics.as_ref().is_none_or(|t| t.contains(topic));
        let mut allowed: Vec<BTreeSet<u16>> = Vec::with_capacity(self.files.len());
        for file in &self.files {
            let mut ids = BTreeSet::new();
            for (&id, channel) in &file.channels {
                if !wanted(&channel.topic) {
                    continue;
                }
                let schema_ok = matches!(channel.schema_encoding.as_str(), "ros2msg" | "ros2idl");
                if !schema_ok || channel.message_encoding != MESSAGE_ENCODING {
                    return Err(BagError::UnsupportedEncoding {
                        path: file.path.clone(),
                        topic: channel.topic.to_string(),
                        schema_encoding: channel.schema_encoding.clone(),
                        message_encoding: channel.message_encoding.clone(),
                    });
                }
                ids.insert(id);
            }
            allowed.push(ids);
        }
        let window = Window {
            start_ns: options.start_ns,
            end_ns: options.end_ns,
        };
        let mut sources = Vec::new();
        // An empty or crossed range, or a file without the topics: nothing to read there.
        if !window.is_empty() {
            for (file, allowed) in self.files.iter().zip(allowed) {
                if !allowed.is_empty() {
                    sources.push(file.source(allowed, options.topics.as_ref(), window)?);
                }
            }
        }
        Ok(Messages {
            bag: self,
            heads: Vec::new(),
            heap: BinaryHeap::new(),
            started: false,
            pending_error: None,
            sources,
            done: false,
        })
    }

    /// Streams and decodes the messages of `topic`, which must have type `T`.
    pub fn messages<T: RosMessage>(&self, topic: &str) -> Result<TypedMessages<'_, T>> {
        self.messages_with(topic, ReadOptions::new())
    }

    /// Like [`messages`](Self::messages), for log times in `[start_ns, end_ns)`.
    pub fn messages_between<T: RosMessage>(
        &self,
        topic: &str,
        start_ns: u64,
        end_ns: u64,
    ) -> Result<TypedMessages<'_, T>> {
        self.messages_with(topic, ReadOptions::new().start_ns(start_ns).end_ns(end_ns))
    }

    fn messages_with<T: RosMessage>(
        &self,
        topic: &str,
        options: ReadOptions,
    ) -> Result<TypedMessages<'_, T>> {
        let info = self.topic(topic).ok_or_else(|| self.unknown_topic(topic))?;
        if normalize_type(&info.type_name) != T::TYPE_NAME {
            return Err(BagError::TypeMismatch {
                path: self.path.clone(),
                topic: topic.to_string(),
                actual: info.type_name.clone(),
                requested: T::TYPE_NAME.to_string(),
            });
        }
        let inner = self.read(&options.topics([topic]))?;
        Ok(TypedMessages {
            inner,
            _type: PhantomData,
        })
    }

    fn unknown_topic(&self, topic: &str) -> BagError {
        BagError::UnknownTopic {
            path: self.path.clone(),
            topic: topic.to_string(),
            available: self.topics.iter().map(|t| t.name.clone()).collect(),
        }
    }
}

/// `pkg/Type` to `pkg/msg/Type`; anything else unchanged.
fn normalize_type(name: &str) -> std::borrow::Cow<'_, str> {
    let mut parts = name.split('/');
    match (parts.next(), parts.next(), parts.next()) {
        (Some(pkg), Some(ty), None) => format!("{pkg}/msg/{ty}").into(),
        _ => name.into(),
    }
}

/// Reads a rosbag2 folder's `metadata.yaml`: the folder's facts and its MCAP files.
fn read_metadata_yaml(dir: &Path) -> Result<(FolderInfo, Vec<PathBuf>)> {
    let yaml_path = dir.join("metadata.yaml");
    let text = match std::fs::read_to_string(&yaml_path) {
        Ok(text) => text,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err(BagError::MissingMetadataYaml {
                path: dir.to_path_buf(),
            })
        }
        Err(source) => {
            return Err(BagError::Io {
                path: yaml_path,
                action: "read",
                source,
            })
        }
    };
    let meta: MetadataFile =
        serde_norway::from_str(&text).map_err(|source| BagError::MetadataYaml {
            path: yaml_path.clone(),
            source,
        })?;
    let info = meta.rosbag2_bagfile_information;
    let unsupported = |what: String| BagError::UnsupportedBag {
        path: yaml_path.clone(),
        what,
    };
    if info.storage_identifier != "mcap" {
        return Err(unsupported(format!(
            "storage_identifier {:?} (only mcap is supported)",
            info.storage_identifier
        )));
    }
    let mode = info.compression_mode.to_ascii_lowercase();
    if !mode.is_empty() && mode != "none" {
        return Err(unsupported(format!(
            "compression_mode {:?} with format {:?} (only uncompressed files, with compressed \
             MCAP chunks inside, are supported)",
            info.compression_mode, info.compression_format
        )));
    }
    if info.relative_file_paths.is_empty() {
        return Err(unsupported("relative_file_paths is empty".to_string()));
    }
    let mut files = Vec::new();
    for rel in &info.relative_file_paths {
        let direct = dir.join(rel);
        // Old rosbag2 versions stored the folder name in front of the file name.
        let by_name = Path::new(rel).file_name().map(|n| dir.join(n));
        let path = match by_name {
            Some(p) if !direct.is_file() && p.is_file() => p,
            _ => direct,
        };
        if !path.is_file() {
            return Err(BagError::NotFound { path });
        }
        files.push(path);
    }
    Ok((
        FolderInfo {
            ros_distro: info.ros_distro,
        },
        files,
    ))
}

/// The record at `pos`: opcode, body and the offset after it; `None` if it runs past
/// the end of `map`.
/// `mcap::parse_record` after [`crate::guard::record_fits`] (a record whose fields
/// claim more than it holds is refused as too large instead of reserved for).
fn parse_record(opcode: u8, body: &[u8]) -> std::result::Result<Record<'_>, mcap::McapError> {
    if !crate::guard::record_fits(opcode, body) {
        return Err(mcap::McapError::RecordTooLarge {
            opcode,
            len: body.len() as u64,
        });
    }
    mcap::parse_record(opcode, body)
}

pub(crate) fn record_at(map: &[u8], pos: usize) -> Option<(u8, &[u8], usize)> {
    let opcode = *map.get(pos)?;
    let len = u64::from_le_bytes(map.get(pos + 1..pos + 9)?.try_into().ok()?);
    let start = pos + 9;
    let end = start.checked_add(usize::try_from(len).ok()?)?;
    Some((opcode, map.get(start..end)?, end))
}

/// A raw channel before its schema is resolved.
#[derive(Debug)]
struct RawChannel {
    schema_id: u16,
    topic: String,
    message_encoding: String,
    metadata: BTreeMap<String, String>,
}

fn parse_qos_metadata(path: &Path, topic: &str, metadata: &BTreeMap<String, String>) -> Vec<Qos> {
    match metadata
        .get("offered_qos_profiles")
        .map(|s| Qos::profiles_from_yaml(s))
    {
        Some(Ok(q)) => q,
        Some(Err(err)) => {
            tracing::warn!(path = %path.display(), topic, %err, "unreadable offered_qos_profiles");
            Vec::new()
        }
        None => Vec::new(),
    }
}

impl McapFile {
    fn open(path: &Path) -> Result<Self> {
        let path = path.to_path_buf();
        let file = File::open(&path).map_err(|source| match source.kind() {
            std::io::ErrorKind::NotFound => BagError::NotFound { path: path.clone() },
            _ => BagError::Io {
                path: path.clone(),
                action: "open",
                source,
            },
        })?;
        let size = file
            .metadata()
            .map_err(|source| BagError::Io {
                path: path.clone(),
                action: "stat",
                source,
            })?
            .len();
        if size == 0 {
            return Err(BagError::NotMcap { path });
        }
        // SAFETY: the map is only read, and a bag is not modified while it is read (a
        // file truncated under the reader would fault, as with any mmap reader).
        #[allow(unsafe_code)]
        let map = unsafe { Mmap::map(&file) }.map_err(|source| BagError::Io {
            path: path.clone(),
            action: "memory-map",
            source,
        })?;
        let magic = mcap::MAGIC;
        let truncated = |what: &str| BagError::Truncated {
            path: path.clone(),
            size_bytes: size,
            what: what.to_string(),
        };
        if !map.starts_with(magic) {
            if map.len() < magic.len() && magic.starts_with(&map) {
                return Err(truncated("only part of the magic bytes"));
            }
            return Err(BagError::NotMcap { path });
        }
        let (opcode, body, _) =
            record_at(&map, magic.len()).ok_or_else(|| truncated("no complete header record"))?;
        if let Some((offset, opcode)) = crate::guard::first_bad_record(&map, magic.len()) {
            return Err(BagError::BadRecordLength {
                path,
                offset,
                opcode,
            });
        }
        let header = match (opcode, parse_record(opcode, body)) {
            (op::HEADER, Ok(Record::Header(h))) => h,
            (_, Err(source)) => {
                return Err(BagError::Mcap {
                    path,
                    what: "parse the header record",
                    source,
                })
            }
            _ => return Err(BagError::NotMcap { path }),
        };
        // Footer (1 + 8 + 20 bytes) and end magic.
        if map.len() < 2 * magic.len() + 29 || !map.ends_with(magic) {
            return Err(truncated(
                "no footer and end magic (an interrupted recording?)",
            ));
        }
        let summary = mcap::Summary::read(&map).map_err(|source| BagError::Mcap {
            path: path.clone(),
            what: "read the summary section",
            source,
        })?;
        let mut file = Self {
            path,
            map,
            profile: header.profile,
            library: header.library,
            channels: BTreeMap::new(),
            layout: Layout::Scanned(Vec::new()),
            scanned_stats: None,
            bounds: None,
            metadata: Vec::new(),
        };
        let usable = summary.filter(|s| !s.chunk_indexes.is_empty() && !s.channels.is_empty());
        match usable {
            Some(summary) => file.load_summary(Box::new(summary))?,
            None => file.scan()?,
        }
        Ok(file)
    }

    fn mcap_error(&self, what: &'static str) -> impl FnOnce(mcap::McapError) -> BagError + '_ {
        move |source| BagError::Mcap {
            path: self.path.clone(),
            what,
            source,
        }
    }

    fn load_summary(&mut self, summary: Box<mcap::Summary>) -> Result<()> {
        for (&id, channel) in &summary.channels {
            let (type_name, schema_encoding) = match &channel.schema {
                Some(s) => (s.name.clone(), s.encoding.clone()),
                None => (String::new(), String::new()),
            };
            let qos = parse_qos_metadata(&self.path, &channel.topic, &channel.metadata);
            self.channels.insert(
                id,
                ChannelMeta {
                    topic: channel.topic.as_str().into(),
                    type_name: type_name.into(),
                    schema_encoding,
                    message_encoding: channel.message_encoding.clone(),
                    qos,
                    count: 0,
                },
            );
        }
        for index in &summary.metadata_indexes {
            let record = mcap::read::metadata(&self.map, index)
                .map_err(self.mcap_error("read a metadata record"))?;
            self.metadata.push(MetadataRecord {
                name: record.name,
                entries: record.metadata,
            });
        }
        let stats = summary.stats.clone();
        self.layout = if summary
            .chunk_indexes
            .iter()
            .all(|c| c.compression.is_empty())
        {
            let checked = summary.chunk_indexes.iter().map(|_| AtomicBool::new(false));
            let checked = checked.collect();
            Layout::Indexed(summary, checked)
        } else {
            let mut blocks: Vec<Block> = summary
                .chunk_indexes
                .iter()
                .map(|index| Block {
                    kind: BlockKind::Chunk,
                    offset: index.chunk_start_offset,
                    start_ns: index.message_start_time,
                    end_ns: index.message_end_time,
                    channels: (!index.message_index_offsets.is_empty())
                        .then(|| index.message_index_offsets.keys().copied().collect()),
                    compression: index.compression.clone(),
                })
                .collect();
            blocks.sort_by_key(|b| (b.start_ns, b.offset));
            Layout::Chunked(summary, blocks)
        };
        match stats {
            Some(stats) => {
                for (id, count) in &stats.channel_message_counts {
                    if let Some(c) = self.channels.get_mut(id) {
                        c.count = *count;
                    }
                }
                self.bounds = (stats.message_count > 0)
                    .then_some((stats.message_start_time, stats.message_end_time));
            }
            None => {
                let stats = self.stats_from_chunks()?;
                self.apply_stats(&stats);
                self.scanned_stats = Some(stats);
            }
        }
        Ok(())
    }

    fn apply_stats(&mut self, stats: &BTreeMap<u16, ChannelStats>) {
        let mut bounds: Option<(u64, u64)> = None;
        for (id, s) in stats {
            if let Some(c) = self.channels.get_mut(id) {
                c.count = s.count;
            }
            if let (Some(first), Some(last)) = (s.first_ns, s.last_ns) {
                bounds = Some(bounds.map_or((first, last), |b| (b.0.min(first), b.1.max(last))));
            }
        }
        self.bounds = bounds;
    }

    /// Scans the whole file (no usable summary): every record, decompressing chunks to
    /// find the schemas and channels inside them.
    fn scan(&mut self) -> Result<()> {
        let map_len = self.map.len();
        let size = map_len as u64;
        let mut schemas: HashMap<u16, (String, String)> = HashMap::new();
        let mut raw_channels: BTreeMap<u16, RawChannel> = BTreeMap::new();
        let mut stats: BTreeMap<u16, ChannelStats> = BTreeMap::new();
        let mut blocks = Vec::new();
        let mut metadata = Vec::new();
        let mut pos = mcap::MAGIC.len();
        let path = self.path.clone();
        let truncated = |pos: usize| BagError::Truncated {
            path: path.clone(),
            size_bytes: size,
            what: format!("a record at offset {pos} runs past the end of the file"),
        };
        let mcap_err = |what: &'static str| {
            let path = path.clone();
            move |source| BagError::Mcap { path, what, source }
        };
        while pos < map_len - mcap::MAGIC.len() {
            let (opcode, body, next) = record_at(&self.map, pos).ok_or_else(|| truncated(pos))?;
            match opcode {
                op::SCHEMA | op::CHANNEL => {
                    let record = parse_record(opcode, body).map_err(mcap_err("parse a record"))?;
                    register(&record, &mut schemas, &mut raw_channels);
                }
                op::MESSAGE => {
                    if let Record::Message { header, .. } =
                        parse_record(opcode, body).map_err(mcap_err("parse a message"))?
                    {
                        stats
                            .entry(header.channel_id)
                            .or_default()
                            .add(header.log_time);
                        blocks.push(Block {
                            kind: BlockKind::Message,
                            offset: pos as u64,
                            start_ns: header.log_time,
                            end_ns: header.log_time,
                            channels: Some(BTreeSet::from([header.channel_id])),
                            compression: String::new(),
                        });
                    }
                }
                op::CHUNK => {
                    let Record::Chunk { header, data } =
                        parse_record(opcode, body).map_err(mcap_err("parse a chunk"))?
                    else {
                        // parse_record gives a chunk for op::CHUNK; anything else is a bug.
                        return Err(mcap_err("parse a chunk")(mcap::McapError::BadIndex));
                    };
                    let mut channels = BTreeSet::new();
                    let compression = header.compression.clone();
                    let (start_ns, end_ns) = (header.message_start_time, header.message_end_time);
                    let reader = mcap::read::ChunkReader::new(header, &data)
                        .map_err(mcap_err("decompress a chunk"))?;
                    for record in reader {
                        let record = record.map_err(mcap_err("read a chunk"))?;
                        if let Record::Message { header, .. } = &record {
                            channels.insert(header.channel_id);
                            stats
                                .entry(header.channel_id)
                                .or_default()
                                .add(header.log_time);
                        } else {
                            register(&record, &mut schemas, &mut raw_channels);
                        }
                    }
                    blocks.push(Block {
                        kind: BlockKind::Chunk,
                        offset: pos as u64,
                        start_ns,
                        end_ns,
                        channels: Some(channels),
                        compression,
                    });
                }
                op::METADATA => {
                    if let Record::Metadata(m) =
                        parse_record(opcode, body).map_err(mcap_err("parse a metadata record"))?
                    {
                        metadata.push(MetadataRecord {
                            name: m.name,
                            entries: m.metadata,
                        });
                    }
                }
                op::DATA_END | op::FOOTER => break,
                _ => {}
            }
            pos = next;
        }
        for (id, raw) in raw_channels {
            let (type_name, schema_encoding) =
                schemas.get(&raw.schema_id).cloned().unwrap_or_default();
            let qos = parse_qos_metadata(&self.path, &raw.topic, &raw.metadata);
            self.channels.insert(
                id,
                ChannelMeta {
                    topic: raw.topic.into(),
                    type_name: type_name.into(),
                    schema_encoding,
                    message_encoding: raw.message_encoding,
                    qos,
                    count: 0,
                },
            );
        }
        blocks.sort_by_key(|b| (b.start_ns, b.offset));
        self.layout = Layout::Scanned(blocks);
        self.metadata = metadata;
        self.apply_stats(&stats);
        self.scanned_stats = Some(stats);
        Ok(())
    }

    /// Per-channel counts and times: from the scan, else from the message indexes,
    /// else by decompressing the chunks that have none.
    fn channel_stats(&self) -> Result<BTreeMap<u16, ChannelStats>> {
        match &self.scanned_stats {
            Some(stats) => Ok(stats.clone()),
            None => self.stats_from_chunks(),
        }
    }

    fn stats_from_chunks(&self) -> Result<BTreeMap<u16, ChannelStats>> {
        let mut stats: BTreeMap<u16, ChannelStats> = BTreeMap::new();
        self.for_each_log_time(None, &mut |channel, log_time| {
            stats.entry(channel).or_default().add(log_time)
        })?;
        Ok(stats)
    }

    /// Calls `f(channel, log_time)` for every message (of `only` channels, if given):
    /// from the message indexes, else by decompressing the chunks that have none.
    fn for_each_log_time(
        &self,
        only: Option<&BTreeSet<u16>>,
        f: &mut dyn FnMut(u16, u64),
    ) -> Result<()> {
        let wanted = |channel: u16| only.is_none_or(|o| o.contains(&channel));
        match &self.layout {
            Layout::Indexed(summary, _) | Layout::Chunked(summary, _) => {
                for index in &summary.chunk_indexes {
                    let offsets = &index.message_index_offsets;
                    if offsets.is_empty() {
                        let messages = summary
                            .stream_chunk(&self.map, index)
                            .map_err(self.mcap_error("decompress a chunk"))?;
                        for message in messages {
                            let message = message.map_err(self.mcap_error("read a chunk"))?;
                            if wanted(message.channel.id) {
                                f(message.channel.id, message.log_time);
                            }
                        }
                        continue;
                    }
                    // Ours, not mcap's `Summary::read_message_indexes`, which reads every
                    // channel's index and keys them by the whole channel: 1.6-2.2 ms
                    // against 0.17 ms for `log_times` of one topic of vc_100_b32.
                    for (&channel, &offset) in offsets {
                        if !wanted(channel) {
                            continue;
                        }
                        let index = self.message_index_at(offset)?;
                        if index.channel_id != channel {
                            return Err(BagError::Mcap {
                                path: self.path.clone(),
                                what: "read a message index",
                                source: mcap::McapError::BadIndex,
                            });
                        }
                        for entry in &index.records {
                            f(channel, entry.log_time);
                        }
                    }
                }
            }
            Layout::Scanned(blocks) => {
                for block in blocks {
                    let present = block.channels.as_ref();
                    if only.zip(present).is_some_and(|(o, p)| o.is_disjoint(p)) {
                        continue;
                    }
                    for message in self.load_block(block)? {
                        if wanted(message.channel_id) {
                            f(message.channel_id, message.log_time);
                        }
                    }
                }
            }
        }
        Ok(())
    }

    /// The compression of each chunk (empty for none).
    fn chunk_compressions(&self) -> Vec<&str> {
        match &self.layout {
            Layout::Indexed(summary, _) | Layout::Chunked(summary, _) => summary
                .chunk_indexes
                .iter()
                .map(|c| c.compression.as_str())
                .collect(),
            Layout::Scanned(blocks) => blocks
                .iter()
                .filter(|b| matches!(b.kind, BlockKind::Chunk))
                .map(|b| b.compression.as_str())
                .collect(),
        }
    }

    /// The messages of `allowed` channels in `window`, in log-time order: through mcap's
    /// `IndexedReader`, else from our blocks.
    fn source<'a>(
        &'a self,
        allowed: BTreeSet<u16>,
        topics: Option<&BTreeSet<String>>,
        window: Window,
    ) -> Result<Source<'a>> {
        match &self.layout {
            Layout::Indexed(summary, checked) => {
                let mut options = IndexedReaderOptions::new().with_order(ReadOrder::LogTime);
                if let Some(topics) = topics {
                    // Only with topics that have channels here: an empty set would mean all.
                    options = options.include_topics(topics.iter().cloned());
                }
                if let Some(start) = window.start_ns {
                    options = options.starting_at(start);
                }
                if let Some(end) = window.end_ns {
                    options = options.ending_before(end);
                }
                let reader = IndexedReader::new_with_options(summary, options)
                    .map_err(self.mcap_error("index the chunks"))?;
                // The chunks the reader will decompress, by its own criteria (the time
                // range, and with a topic filter the channels of the message indexes),
                // by the offset of their data, which is what it asks for.
                let mut chunk_starts = HashMap::new();
                for (i, c) in summary.chunk_indexes.iter().enumerate() {
                    let offsets = &c.message_index_offsets;
                    let selected = window.overlaps(c.message_start_time, c.message_end_time)
                        && (topics.is_none()
                            || offsets.is_empty()
                            || offsets.keys().any(|id| allowed.contains(id)));
                    if selected {
                        let data_offset = c
                            .compressed_data_offset()
                            .map_err(self.mcap_error("index the chunks"))?;
                        chunk_starts.insert(data_offset, (c.chunk_start_offset, i));
                    }
                }
                Ok(Source::Indexed(IndexedSource {
                    file: self,
                    reader,
                    allowed,
                    chunk_starts,
                    checked,
                    chunks_opened: 0,
                }))
            }
            Layout::Chunked(_, blocks) | Layout::Scanned(blocks) => {
                let selected = blocks
                    .iter()
                    .enumerate()
                    .filter(|(_, b)| {
                        window.overlaps(b.start_ns, b.end_ns)
                            && b.channels
                                .as_ref()
                                .is_none_or(|c| c.iter().any(|id| allowed.contains(id)))
                    })
                    .map(|(i, _)| i)
                    .collect();
                Ok(Source::Blocks(BlockSource {
                    file: self,
                    blocks,
                    selected,
                    next_block: 0,
                    allowed,
                    window,
                    heap: BinaryHeap::new(),
                    next_seq: 0,
                }))
            }
        }
    }

    fn message_index_at(&self, offset: u64) -> Result<mcap::records::MessageIndex> {
        let bad = || BagError::Mcap {
            path: self.path.clone(),
            what: "read a message index",
            source: mcap::McapError::BadIndex,
        };
        let pos = usize::try_from(offset).map_err(|_| bad())?;
        let (opcode, body, _) = record_at(&self.map, pos).ok_or_else(bad)?;
        match parse_record(opcode, body).map_err(self.mcap_error("read a message index"))? {
            Record::MessageIndex(index) if opcode == op::MESSAGE_INDEX => Ok(index),
            _ => Err(bad()),
        }
    }

    /// Checks the chunk record at `offset` against its CRC (a CRC of 0 means none),
    /// decompressing it through mcap's validating `ChunkReader`.
    fn check_chunk(&self, offset: u64) -> Result<()> {
        let bad = || self.mcap_error("locate a chunk")(mcap::McapError::BadIndex);
        let pos = usize::try_from(offset).map_err(|_| bad())?;
        let (opcode, body, _) = record_at(&self.map, pos).ok_or_else(bad)?;
        if opcode != op::CHUNK {
            return Err(bad());
        }
        let Record::Chunk { header, data } =
            parse_record(opcode, body).map_err(self.mcap_error("parse a chunk"))?
        else {
            return Err(bad());
        };
        if header.uncompressed_crc == 0 {
            return Ok(());
        }
        let reader = mcap::read::ChunkReader::new(header, &data)
            .map_err(self.mcap_error("decompress a chunk"))?;
        for record in reader {
            record.map_err(self.mcap_error("read a chunk"))?;
        }
        Ok(())
    }

    /// Decompresses a block into its messages, in file order.
    fn load_block(&self, block: &Block) -> Result<Vec<LoadedMessage>> {
        let bad = || BagError::Mcap {
            path: self.path.clone(),
            what: "locate a chunk",
            source: mcap::McapError::BadIndex,
        };
        let pos = usize::try_from(block.offset).map_err(|_| bad())?;
        let (opcode, body, _) = record_at(&self.map, pos).ok_or_else(bad)?;
        let record = parse_record(opcode, body).map_err(self.mcap_error("parse a chunk"))?;
        let mut out = Vec::new();
        match (block.kind, record) {
            (BlockKind::Message, Record::Message { header, data }) => out.push(LoadedMessage {
                channel_id: header.channel_id,
                log_time: header.log_time,
                publish_time: header.publish_time,
                data: data.into_owned(),
            }),
            (BlockKind::Chunk, Record::Chunk { header, data }) => {
                let reader = mcap::read::ChunkReader::new(header, &data)
                    .map_err(self.mcap_error("decompress a chunk"))?;
                for record in reader {
                    if let Record::Message { header, data } =
                        record.map_err(self.mcap_error("read a chunk"))?
                    {
                        out.push(LoadedMessage {
                            channel_id: header.channel_id,
                            log_time: header.log_time,
                            publish_time: header.publish_time,
                            data: data.into_owned(),
                        });
                    }
                }
            }
            _ => return Err(bad()),
        }
        Ok(out)
    }
}

fn register(
    record: &Record<'_>,
    schemas: &mut HashMap<u16, (String, String)>,
    channels: &mut BTreeMap<u16, RawChannel>,
) {
    match record {
        Record::Schema { header, .. } => {
            schemas.insert(header.id, (header.name.clone(), header.encoding.clone()));
        }
        Record::Channel(c) => {
            channels.insert(
                c.id,
                RawChannel {
                    schema_id: c.schema_id,
                    topic: c.topic.clone(),
                    message_encoding: c.message_encoding.clone(),
                    metadata: c.metadata.clone(),
                },
            );
        }
        _ => {}
    }
}

#[derive(Debug)]
struct LoadedMessage {
    channel_id: u16,
    log_time: u64,
    publish_time: u64,
    data: Vec<u8>,
}

/// A log-time range `[start_ns, end_ns)`, either side open.
#[derive(Debug, Clone, Copy)]
struct Window {
    start_ns: Option<u64>,
    end_ns: Option<u64>,
}

impl Window {
    fn contains(&self, log_time: u64) -> bool {
        self.start_ns.is_none_or(|s| log_time >= s) && self.end_ns.is_none_or(|e| log_time < e)
    }
    /// Whether it meets `[first, last]`.
    fn overlaps(&self, first: u64, last: u64) -> bool {
        self.start_ns.is_none_or(|s| last >= s) && self.end_ns.is_none_or(|e| first < e)
    }
    fn is_empty(&self) -> bool {
        matches!((self.start_ns, self.end_ns), (Some(s), Some(e)) if e <= s)
    }
}

/// The messages of one file, in log-time order (ties in file order, except between
/// chunks that overlap in time).
#[derive(Debug)]
enum Source<'a> {
    Indexed(IndexedSource<'a>),
    Blocks(BlockSource<'a>),
}

impl Source<'_> {
    fn next(&mut self) -> Option<Result<RawMessage>> {
        match self {
            Source::Indexed(s) => s.next(),
            Source::Blocks(s) => s.next(),
        }
    }
    fn chunks_opened(&self) -> usize {
        match self {
            Source::Indexed(s) => s.chunks_opened,
            Source::Blocks(s) => s.next_block,
        }
    }
    fn chunks_selected(&self) -> usize {
        match self {
            Source::Indexed(s) => s.chunk_starts.len(),
            Source::Blocks(s) => s.selected.len(),
        }
    }
}

/// A file with a summary and uncompressed chunks, read by mcap's `IndexedReader`: it
/// picks the chunks by time range and channel, loads them and yields their messages in
/// log-time order (ties in file order where chunks do not overlap in time); we hand it
/// the chunk bytes straight from the map, after checking their CRC.
struct IndexedSource<'a> {
    file: &'a McapFile,
    reader: IndexedReader,
    allowed: BTreeSet<u16>,
    /// Chunk start and index by data offset, of the chunks the reader will ask for.
    chunk_starts: HashMap<u64, (u64, usize)>,
    /// Whether each chunk's CRC was found good.
    checked: &'a [AtomicBool],
    chunks_opened: usize,
}

impl std::fmt::Debug for IndexedSource<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IndexedSource")
            .field("path", &self.file.path)
            .field("allowed", &self.allowed)
            .field("chunks_selected", &self.chunk_starts.len())
            .field("chunks_opened", &self.chunks_opened)
            .finish_non_exhaustive()
    }
}

impl IndexedSource<'_> {
    fn next(&mut self) -> Option<Result<RawMessage>> {
        let file = self.file;
        loop {
            let event = match self.reader.next_event()? {
                Ok(event) => event,
                Err(source) => return Some(Err(file.mcap_error("read a chunk")(source))),
            };
            match event {
                IndexedReadEvent::ReadChunkRequest { offset, length } => {
                    // IndexedReader never sees the chunk header, so it cannot check the
                    // chunk CRC (its docs say so): mcap's ChunkReader checks it first.
                    let checked = match self.chunk_starts.get(&offset) {
                        Some(&(_, i)) if self.checked[i].load(Ordering::Relaxed) => Ok(()),
                        Some(&(start, i)) => file
                            .check_chunk(start)
                            .map(|()| self.checked[i].store(true, Ordering::Relaxed)),
                        None => Err(file.mcap_error("locate a chunk")(mcap::McapError::BadIndex)),
                    };
                    if let Err(err) = checked {
                        return Some(Err(err));
                    }
                    let data = usize::try_from(offset)
                        .ok()
                        .and_then(|start| file.map.get(start..start.checked_add(length)?));
                    let Some(data) = data else {
                        return Some(Err(file.mcap_error("locate a chunk")(
                            mcap::McapError::BadIndex,
                        )));
                    };
                    if let Err(source) = self.reader.insert_chunk_record_data(offset, data) {
                        return Some(Err(file.mcap_error("decompress a chunk")(source)));
                    }
                    self.chunks_opened += 1;
                }
                IndexedReadEvent::Message { header, data } => {
                    let Some(channel) = file.channels.get(&header.channel_id) else {
                        return Some(Err(file.mcap_error("read a chunk")(
                            mcap::McapError::UnknownChannel(header.sequence, header.channel_id),
                        )));
                    };
                    if !self.allowed.contains(&header.channel_id) {
                        continue;
                    }
                    return Some(Ok(RawMessage {
                        topic: channel.topic.clone(),
                        type_name: channel.type_name.clone(),
                        log_time_ns: header.log_time,
                        publish_time_ns: header.publish_time,
                        data: data.to_vec(),
                    }));
                }
            }
        }
    }
}

/// A file we merge ourselves: its blocks, opened in order of their start time once the
/// next message could come from them, merged through a heap.
#[derive(Debug)]
struct BlockSource<'a> {
    file: &'a McapFile,
    blocks: &'a [Block],
    /// Indexes into `blocks` of those in the window with allowed channels, sorted.
    selected: Vec<usize>,
    next_block: usize,
    allowed: BTreeSet<u16>,
    window: Window,
    heap: BinaryHeap<Reverse<Pending>>,
    next_seq: u64,
}

/// A message waiting in the merge, ordered by (log time, load order).
#[derive(Debug)]
struct Pending {
    log_time_ns: u64,
    seq: u64,
    message: RawMessage,
}

impl PartialEq for Pending {
    fn eq(&self, other: &Self) -> bool {
        (self.log_time_ns, self.seq) == (other.log_time_ns, other.seq)
    }
}
impl Eq for Pending {}
impl PartialOrd for Pending {
    fn partial_cmp(&self, other: &Self) -> Option<std::cmp::Ordering> {
        Some(self.cmp(other))
    }
}
impl Ord for Pending {
    fn cmp(&self, other: &Self) -> std::cmp::Ordering {
        (self.log_time_ns, self.seq).cmp(&(other.log_time_ns, other.seq))
    }
}

impl BlockSource<'_> {
    fn load(&mut self, block_index: usize) -> Result<()> {
        let file = self.file;
        for m in file.load_block(&self.blocks[block_index])? {
            if !self.window.contains(m.log_time) {
                continue;
            }
            if !self.allowed.contains(&m.channel_id) {
                if !file.channels.contains_key(&m.channel_id) {
                    return Err(BagError::Mcap {
                        path: file.path.clone(),
                        what: "read a chunk",
                        source: mcap::McapError::UnknownChannel(0, m.channel_id),
                    });
                }
                continue;
            }
            let Some(channel) = file.channels.get(&m.channel_id) else {
                continue;
            };
            self.heap.push(Reverse(Pending {
                log_time_ns: m.log_time,
                seq: self.next_seq,
                message: RawMessage {
                    topic: channel.topic.clone(),
                    type_name: channel.type_name.clone(),
                    log_time_ns: m.log_time,
                    publish_time_ns: m.publish_time,
                    data: m.data,
                },
            }));
            self.next_seq += 1;
        }
        Ok(())
    }

    fn next(&mut self) -> Option<Result<RawMessage>> {
        // Open every block that could hold a message before the earliest one waiting.
        while let Some(&b) = self.selected.get(self.next_block) {
            let start_ns = self.blocks[b].start_ns;
            let needed = self
                .heap
                .peek()
                .is_none_or(|Reverse(p)| start_ns <= p.log_time_ns);
            if !needed {
                break;
            }
            self.next_block += 1;
            if let Err(err) = self.load(b) {
                return Some(Err(err));
            }
        }
        self.heap.pop().map(|Reverse(p)| Ok(p.message))
    }
}

/// Iterator over [`RawMessage`]s in log-time order, from [`BagReader::read`].
///
/// Each file is read in log-time order on its own (ties in file order): through mcap's
/// `IndexedReader`, which holds the chunks it has decompressed and not yet passed, or,
/// for a file without a usable summary, from the blocks our scan found. Several files
/// (a split rosbag2 folder) are merged by log time, ties in the order the folder lists
/// the files.
#[derive(Debug)]
pub struct Messages<'a> {
    bag: &'a BagReader,
    /// One per file with something to read, in the bag's order.
    sources: Vec<Source<'a>>,
    /// With several sources: the next message of each.
    heads: Vec<Option<RawMessage>>,
    /// With several sources: (log time, source) of each head.
    heap: BinaryHeap<Reverse<(u64, usize)>>,
    started: bool,
    /// An error met while reading ahead, yielded after the message before it.
    pending_error: Option<BagError>,
    done: bool,
}

impl Messages<'_> {
    /// Chunks (in files without a summary, also message records outside chunks)
    /// decompressed so far: a measure of how much of the files a read touched.
    pub fn blocks_opened(&self) -> usize {
        self.sources.iter().map(Source::chunks_opened).sum()
    }

    /// Chunks whose time range and channels match the read; the rest are never
    /// decompressed.
    pub fn blocks_selected(&self) -> usize {
        self.sources.iter().map(Source::chunks_selected).sum()
    }

    /// Reads the next message of source `i` into the merge.
    fn refill(&mut self, i: usize) -> Result<()> {
        match self.sources[i].next() {
            Some(Ok(message)) => {
                self.heap.push(Reverse((message.log_time_ns, i)));
                self.heads[i] = Some(message);
                Ok(())
            }
            Some(Err(err)) => Err(err),
            None => Ok(()),
        }
    }

    /// The next message of several sources.
    fn merge_next(&mut self) -> Option<Result<RawMessage>> {
        if !self.started {
            self.started = true;
            self.heads = self.sources.iter().map(|_| None).collect();
            for i in 0..self.sources.len() {
                if let Err(err) = self.refill(i) {
                    return Some(Err(err));
                }
            }
        }
        let Reverse((_, i)) = self.heap.pop()?;
        let message = self.heads[i].take()?;
        if let Err(err) = self.refill(i) {
            self.pending_error = Some(err);
        }
        Some(Ok(message))
    }
}

impl Iterator for Messages<'_> {
    type Item = Result<RawMessage>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.done {
            return None;
        }
        if let Some(err) = self.pending_error.take() {
            self.done = true;
            return Some(Err(err));
        }
        let next = match self.sources.as_mut_slice() {
            [] => None,
            [only] => only.next(),
            _ => self.merge_next(),
        };
        if !matches!(next, Some(Ok(_))) {
            self.done = true;
        }
        next
    }
}

/// Iterator over decoded messages of one topic, from [`BagReader::messages`].
#[derive(Debug)]
pub struct TypedMessages<'a, T> {
    inner: Messages<'a>,
    _type: PhantomData<fn() -> T>,
}

impl<T: RosMessage> Iterator for TypedMessages<'_, T> {
    type Item = Result<Stamped<T>>;

    fn next(&mut self) -> Option<Self::Item> {
        let raw = match self.inner.next()? {
            Ok(raw) => raw,
            Err(err) => return Some(Err(err)),
        };
        Some(match cdr::decode::<T>(&raw.data) {
            Ok(msg) => Ok(Stamped {
                log_time_ns: raw.log_time_ns,
                publish_time_ns: raw.publish_time_ns,
                msg,
            }),
            Err(source) => {
                self.inner.done = true;
                Err(BagError::Decode {
                    path: self.inner.bag.path.clone(),
                    topic: raw.topic.to_string(),
                    log_time_ns: raw.log_time_ns,
                    source,
                })
            }
        })
    }
}
