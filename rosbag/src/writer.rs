//! [`BagWriter`]: typed and raw messages into a bare `.mcap` or a rosbag2 folder.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};

use v2xpnp_msgs::{cdr, RosMessage, TypeInfo};

use crate::error::{BagError, Result};
use crate::metadata_yaml::{
    BagfileInformation, Duration, FileInformation, MetadataFile, StartingTime, TopicMetadata,
    TopicWithMessageCount, ROSBAG2_VERSION,
};
use crate::{MESSAGE_ENCODING, PROFILE, SCHEMA_ENCODING};
use v2xpnp_ros::Qos;

/// The `library` string in the MCAP header: fixed, so that files do not change with the
/// version of the `mcap` crate (which writes `mcap-rust/<version>` by default).
pub const LIBRARY: &str = "v2xpnp-rosbag";

/// Chunk compression.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Compression {
    /// Zstandard (rosbag2's default for MCAP).
    #[default]
    Zstd,
    /// LZ4 frames.
    Lz4,
    /// Uncompressed chunks.
    None,
}

/// How a [`BagWriter`] lays out its output.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterOptions {
    /// Chunk compression.
    pub compression: Compression,
    /// Target uncompressed size of a chunk in bytes (a chunk is closed once it
    /// grows past this).
    pub chunk_size_bytes: u64,
    /// `ros_distro` in `metadata.yaml` (the format written is Jazzy's).
    pub ros_distro: String,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            chunk_size_bytes: mcap::WriteOptions::DEFAULT_CHUNK_SIZE,
            ros_distro: "jazzy".to_string(),
        }
    }
}

impl WriterOptions {
    /// With this chunk compression.
    pub fn compression(mut self, compression: Compression) -> Self {
        self.compression = compression;
        self
    }
    /// With this target chunk size.
    pub fn chunk_size_bytes(mut self, bytes: u64) -> Self {
        self.chunk_size_bytes = bytes;
        self
    }
}

#[derive(Debug)]
enum Layout {
    File,
    Folder { dir: PathBuf, file_name: String },
}

#[derive(Debug)]
struct TopicState {
    name: String,
    type_name: &'static str,
    qos: Qos,
    channel_id: u16,
    message_count: u64,
    next_sequence: u32,
}

/// What [`BagWriter::finish`] wrote.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WrittenBag {
    /// The bag: the `.mcap` file or the rosbag2 folder.
    pub path: PathBuf,
    /// The MCAP files written.
    pub files: Vec<PathBuf>,
    /// Messages written.
    pub message_count: u64,
    /// Earliest log time, if any message was written.
    pub start_ns: Option<u64>,
    /// Latest log time, if any message was written.
    pub end_ns: Option<u64>,
}

/// Writes ROS 2 messages to an MCAP file, as rosbag2's MCAP storage plugin does.
///
/// Profile `ros2`; one schema per type, named `pkg/msg/Type`, encoding `ros2msg`, with
/// the type's full definition; one channel per topic, message encoding `cdr`, with the
/// QoS profile in its `offered_qos_profiles` metadata; chunked, with message indexes,
/// chunk indexes and statistics in the summary.
///
/// The output depends only on what is written: the same calls give byte-identical
/// files (no wall-clock time, a fixed [`LIBRARY`] string, single-threaded
/// compression).
///
/// Call [`finish`](Self::finish) and handle its error: a writer dropped without it
/// finishes the bag too, but can only log a failure.
pub struct BagWriter {
    path: PathBuf,
    mcap_path: PathBuf,
    layout: Layout,
    options: WriterOptions,
    inner: Option<mcap::Writer<BufWriter<File>>>,
    topics: Vec<TopicState>,
    topic_index: BTreeMap<String, usize>,
    start_ns: Option<u64>,
    end_ns: Option<u64>,
    message_count: u64,
    buf: Vec<u8>,
}

impl BagWriter {
    /// Creates a bare `.mcap` file at `path` (which must not exist).
    pub fn create_file(path: impl AsRef<Path>, options: WriterOptions) -> Result<Self> {
        let path = path.as_ref().to_path_buf();
        if path.exists() {
            return Err(BagError::AlreadyExists { path });
        }
        Self::open_mcap(path.clone(), path, Layout::File, options)
    }

    /// Creates a rosbag2 folder at `dir` (which must not exist): `dir/<name>_0.mcap` now
    /// and `dir/metadata.yaml` on [`finish`](Self::finish), `<name>` being the folder's
    /// name.
    pub fn create_folder(dir: impl AsRef<Path>, options: WriterOptions) -> Result<Self> {
        let dir = dir.as_ref().to_path_buf();
        if dir.exists() {
            return Err(BagError::AlreadyExists { path: dir });
        }
        let name = dir
            .file_name()
            .map(|n| n.to_string_lossy().into_owned())
            .filter(|n| !n.is_empty() && n != "..")
            .ok_or_else(|| BagError::Io {
                path: dir.clone(),
                action: "use as a bag folder (it has no name)",
                source: std::io::ErrorKind::InvalidInput.into(),
            })?;
        std::fs::create_dir_all(&dir).map_err(|source| BagError::Io {
            path: dir.clone(),
            action: "create the bag folder",
            source,
        })?;
        let file_name = format!("{name}_0.mcap");
        let mcap_path = dir.join(&file_name);
        Self::open_mcap(
            dir.clone(),
            mcap_path,
            Layout::Folder { dir, file_name },
            options,
        )
    }

    fn open_mcap(
        path: PathBuf,
        mcap_path: PathBuf,
        layout: Layout,
        options: WriterOptions,
    ) -> Result<Self> {
        let file = File::create_new(&mcap_path).map_err(|source| BagError::Io {
            path: mcap_path.clone(),
            action: "create",
            source,
        })?;
        let compression = match options.compression {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        };
        let inner = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(LIBRARY)
            .compression(compression)
            .chunk_size(Some(options.chunk_size_bytes))
            .compression_threads(0)
            .create(BufWriter::new(file))
            .map_err(|source| BagError::Mcap {
                path: mcap_path.clone(),
                what: "write the header",
                source,
            })?;
        Ok(Self {
            path,
            mcap_path,
            layout,
            options,
            inner: Some(inner),
            topics: Vec::new(),
            topic_index: BTreeMap::new(),
            start_ns: None,
            end_ns: None,
            message_count: 0,
            buf: Vec::new(),
        })
    }

    /// The bag being written: the `.mcap` file or the rosbag2 folder.
    pub fn path(&self) -> &Path {
        &self.path
    }

    /// Adds a topic of type `T` offered with `qos`. Adding the same topic again with
    /// the same type and QoS does nothing; with another, it is an error.
    pub fn add_topic<T: RosMessage>(&mut self, topic: &str, qos: &Qos) -> Result<()> {
        self.add_topic_of(topic, TypeInfo::of::<T>(), qos)
    }

    /// Like [`add_topic`](Self::add_topic), for a type known by its [`TypeInfo`]
    /// (e.g. from [`v2xpnp_msgs::type_info`]).
    pub fn add_topic_of(&mut self, topic: &str, info: TypeInfo, qos: &Qos) -> Result<()> {
        if let Some(&i) = self.topic_index.get(topic) {
            let existing = &self.topics[i];
            if existing.type_name != info.type_name {
                return Err(BagError::TopicTypeConflict {
                    path: self.path.clone(),
                    topic: topic.to_string(),
                    first: existing.type_name.to_string(),
                    second: info.type_name.to_string(),
                });
            }
            if existing.qos != *qos {
                return Err(BagError::UnsupportedBag {
                    path: self.path.clone(),
                    what: format!("topic {topic} was added with another QoS profile"),
                });
            }
            return Ok(());
        }
        let mcap_path = self.mcap_path.clone();
        let inner = self.inner_mut()?;
        let schema_id = inner
            .add_schema(info.type_name, SCHEMA_ENCODING, info.definition.as_bytes())
            .map_err(|source| BagError::Mcap {
                path: mcap_path.clone(),
                what: "add a schema",
                source,
            })?;
        let metadata = BTreeMap::from([(
            "offered_qos_profiles".to_string(),
            Qos::profiles_to_yaml(std::slice::from_ref(qos)),
        )]);
        let channel_id = inner
            .add_channel(schema_id, topic, MESSAGE_ENCODING, &metadata)
            .map_err(|source| BagError::Mcap {
                path: mcap_path,
                what: "add a channel",
                source,
            })?;
        self.topic_index
            .insert(topic.to_string(), self.topics.len());
        self.topics.push(TopicState {
            name: topic.to_string(),
            type_name: info.type_name,
            qos: *qos,
            channel_id,
            message_count: 0,
            next_sequence: 0,
        });
        Ok(())
    }

    /// Writes `msg` on `topic` (added with [`add_topic`](Self::add_topic)) with log
    /// and publish time `log_time_ns`.
    pub fn write<T: RosMessage>(&mut self, topic: &str, log_time_ns: u64, msg: &T) -> Result<()> {
        self.write_with_publish_time(topic, log_time_ns, log_time_ns, msg)
    }

    /// Like [`write`](Self::write), with a publish time of its own (rosbag2 records the
    /// time the publisher sent it, where known).
    pub fn write_with_publish_time<T: RosMessage>(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        msg: &T,
    ) -> Result<()> {
        let index = self.topic(topic)?;
        let actual = self.topics[index].type_name;
        if actual != T::TYPE_NAME {
            return Err(BagError::TypeMismatch {
                path: self.path.clone(),
                topic: topic.to_string(),
                actual: actual.to_string(),
                requested: T::TYPE_NAME.to_string(),
            });
        }
        let mut buf = std::mem::take(&mut self.buf);
        let encoded = cdr::encode_into(msg, &mut buf).map_err(|source| BagError::Encode {
            path: self.path.clone(),
            topic: topic.to_string(),
            source,
        });
        let written =
            encoded.and_then(|()| self.write_at(index, log_time_ns, publish_time_ns, &buf));
        self.buf = buf;
        written
    }

    /// Writes already-encoded CDR bytes (with their 4-byte encapsulation header) on
    /// `topic`, with log and publish time `log_time_ns`.
    pub fn write_raw(&mut self, topic: &str, log_time_ns: u64, cdr_bytes: &[u8]) -> Result<()> {
        self.write_raw_with_publish_time(topic, log_time_ns, log_time_ns, cdr_bytes)
    }

    /// Like [`write_raw`](Self::write_raw), with a publish time of its own.
    pub fn write_raw_with_publish_time(
        &mut self,
        topic: &str,
        log_time_ns: u64,
        publish_time_ns: u64,
        cdr_bytes: &[u8],
    ) -> Result<()> {
        let index = self.topic(topic)?;
        if cdr_bytes.len() < 4 || cdr_bytes[0] != 0 || cdr_bytes[1] > 1 {
            return Err(BagError::Encode {
                path: self.path.clone(),
                topic: topic.to_string(),
                source: if cdr_bytes.len() < 4 {
                    v2xpnp_msgs::CdrError::TooShort {
                        type_name: self.topics[index].type_name,
                        len: cdr_bytes.len(),
                    }
                } else {
                    v2xpnp_msgs::CdrError::UnsupportedEncapsulation {
                        type_name: self.topics[index].type_name,
                        kind: [cdr_bytes[0], cdr_bytes[1]],
                    }
                },
            });
        }
        self.write_at(index, log_time_ns, publish_time_ns, cdr_bytes)
    }

    /// Writes an MCAP `Metadata` record: a name and a map of strings (for example the
    /// simulator's settings or the occlusion figure of a scenario). It closes the
    /// current chunk, so write metadata rarely.
    pub fn write_metadata(&mut self, name: &str, entries: BTreeMap<String, String>) -> Result<()> {
        let path = self.mcap_path.clone();
        let record = mcap::records::Metadata {
            name: name.to_string(),
            metadata: entries,
        };
        self.inner_mut()?
            .write_metadata(&record)
            .map_err(|source| BagError::Mcap {
                path,
                what: "write a metadata record",
                source,
            })
    }

    /// Closes the MCAP file (summary, footer) and, for a folder, writes
    /// `metadata.yaml`.
    pub fn finish(mut self) -> Result<WrittenBag> {
        self.finish_inner()
    }

    fn finish_inner(&mut self) -> Result<WrittenBag> {
        let mcap_path = self.mcap_path.clone();
        let mut inner = self.inner.take().ok_or_else(|| self.finished_error())?;
        inner.finish().map_err(|source| BagError::Mcap {
            path: mcap_path.clone(),
            what: "finish",
            source,
        })?;
        let buffered = inner.into_inner();
        let file = buffered.into_inner().map_err(|e| BagError::Io {
            path: mcap_path.clone(),
            action: "flush",
            source: e.into_error(),
        })?;
        file.sync_all().map_err(|source| BagError::Io {
            path: mcap_path.clone(),
            action: "sync",
            source,
        })?;
        if let Layout::Folder { dir, file_name } = &self.layout {
            self.write_metadata_yaml(dir, file_name)?;
        }
        Ok(WrittenBag {
            path: self.path.clone(),
            files: vec![mcap_path],
            message_count: self.message_count,
            start_ns: self.start_ns,
            end_ns: self.end_ns,
        })
    }

    fn write_metadata_yaml(&self, dir: &Path, file_name: &str) -> Result<()> {
        let start = self.start_ns.unwrap_or(0);
        let duration = self.end_ns.unwrap_or(0) - start;
        let info = BagfileInformation {
            version: ROSBAG2_VERSION,
            storage_identifier: "mcap".to_string(),
            duration: Duration {
                nanoseconds: duration,
            },
            starting_time: StartingTime {
                nanoseconds_since_epoch: start,
            },
            message_count: self.message_count,
            topics_with_message_count: self
                .topics
                .iter()
                .map(|t| TopicWithMessageCount {
                    topic_metadata: TopicMetadata {
                        name: t.name.clone(),
                        type_name: t.type_name.to_string(),
                        serialization_format: MESSAGE_ENCODING.to_string(),
                        offered_qos_profiles: vec![t.qos],
                        type_description_hash: String::new(),
                    },
                    message_count: t.message_count,
                })
                .collect(),
            compression_format: String::new(),
            compression_mode: String::new(),
            relative_file_paths: vec![file_name.to_string()],
            files: vec![FileInformation {
                path: file_name.to_string(),
                starting_time: StartingTime {
                    nanoseconds_since_epoch: start,
                },
                duration: Duration {
                    nanoseconds: duration,
                },
                message_count: self.message_count,
            }],
            custom_data: None,
            ros_distro: self.options.ros_distro.clone(),
        };
        let yaml_path = dir.join("metadata.yaml");
        let text = serde_norway::to_string(&MetadataFile {
            rosbag2_bagfile_information: info,
        })
        .map_err(|source| BagError::MetadataYaml {
            path: yaml_path.clone(),
            source,
        })?;
        // Written under a temporary name and renamed, so a metadata.yaml that exists is
        // complete.
        let tmp = dir.join("metadata.yaml.tmp");
        std::fs::write(&tmp, text).map_err(|source| BagError::Io {
            path: tmp.clone(),
            action: "write",
            source,
        })?;
        std::fs::rename(&tmp, &yaml_path).map_err(|source| BagError::Io {
            path: yaml_path,
            action: "rename metadata.yaml.tmp to",
            source,
        })
    }

    fn write_at(
        &mut self,
        index: usize,
        log_time_ns: u64,
        publish_time_ns: u64,
        data: &[u8],
    ) -> Result<()> {
        let mcap_path = self.mcap_path.clone();
        let topic = &mut self.topics[index];
        let header = mcap::records::MessageHeader {
            channel_id: topic.channel_id,
            sequence: topic.next_sequence,
            log_time: log_time_ns,
            publish_time: publish_time_ns,
        };
        let Some(inner) = self.inner.as_mut() else {
            return Err(BagError::Io {
                path: mcap_path,
                action: "write to a finished bag",
                source: std::io::ErrorKind::BrokenPipe.into(),
            });
        };
        inner
            .write_to_known_channel(&header, data)
            .map_err(|source| BagError::Mcap {
                path: mcap_path,
                what: "write a message",
                source,
            })?;
        topic.next_sequence = topic.next_sequence.wrapping_add(1);
        topic.message_count += 1;
        self.message_count += 1;
        self.start_ns = Some(self.start_ns.map_or(log_time_ns, |t| t.min(log_time_ns)));
        self.end_ns = Some(self.end_ns.map_or(log_time_ns, |t| t.max(log_time_ns)));
        Ok(())
    }

    fn topic(&self, topic: &str) -> Result<usize> {
        self.topic_index
            .get(topic)
            .copied()
            .ok_or_else(|| BagError::UnknownTopic {
                path: self.path.clone(),
                topic: topic.to_string(),
                available: self.topics.iter().map(|t| t.name.clone()).collect(),
            })
    }

    fn inner_mut(&mut self) -> Result<&mut mcap::Writer<BufWriter<File>>> {
        let error = self.finished_error();
        self.inner.as_mut().ok_or(error)
    }

    fn finished_error(&self) -> BagError {
        BagError::Io {
            path: self.mcap_path.clone(),
            action: "write to a finished bag",
            source: std::io::ErrorKind::BrokenPipe.into(),
        }
    }
}

impl std::fmt::Debug for BagWriter {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("BagWriter")
            .field("path", &self.path)
            .field("layout", &self.layout)
            .field("options", &self.options)
            .field("topics", &self.topics)
            .field("message_count", &self.message_count)
            .field("finished", &self.inner.is_none())
            .finish_non_exhaustive()
    }
}

impl Drop for BagWriter {
    fn drop(&mut self) {
        if self.inner.is_some() {
            tracing::warn!(path = %self.path.display(), "bag writer dropped without finish(); finishing it now");
            if let Err(err) = self.finish_inner() {
                tracing::error!(%err, "could not finish the bag");
            }
        }
    }
}
