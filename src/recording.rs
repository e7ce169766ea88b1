//! rosbag2-compatible MCAP recordings: a deterministic writer and a streaming reader.
//!
//! Files follow rosbag2's MCAP layout (and the MCAP "ros2" profile): header profile `ros2`;
//! one schema per message type, named `pkg/msg/Name`, encoding `ros2msg`, holding the full
//! concatenated definition; one channel per topic, encoding `cdr`, with rosbag2's
//! `offered_qos_profiles` metadata; message data = the 4-byte CDR encapsulation header + body;
//! log and publish times in ns; per-channel sequence numbers starting at 1. A `rosbag2`
//! metadata record with `serialized_metadata` YAML is written at the end (optional). The QoS
//! YAML and that record follow rosbag2's bag format 9 (Jazzy and later) or 8 (what Humble's
//! rosbag2 reads): [`Rosbag2Version`], by default the one of the ROS distribution the crate is
//! built for.
//!
//! The writer's output is **byte-identical** for the same inputs and options, on any machine:
//! the zstd level is fixed, compression is single-threaded, the chunk size and the library
//! string are fixed.
//!
//! The reader streams the file with memory bounded by the largest chunk, validates chunk CRCs
//! before yielding a chunk's messages and the data and summary section CRCs, and reports
//! truncation or corruption as an error (with the byte offset) after the messages that were
//! intact — never a panic. A regular file whose summary section indexes its chunks (every
//! finished rosbag2 or gaussloc recording), and is intact itself, is read on past a damaged
//! chunk: the chunk is reported (its offset, log times and topics) and skipped, and the chunks
//! after it are read from the index.
//!
//! ```
//! use gaussloc::msgs::{Header, Image, Time};
//! use gaussloc::qos::QosSpec;
//! use gaussloc::recording::{RecordingReader, RecordingWriter};
//!
//! # fn main() -> Result<(), Box<dyn std::error::Error>> {
//! let dir = tempfile::tempdir()?;
//! let path = dir.path().join("demo.mcap");
//! let mut writer = RecordingWriter::create(&path)?;
//! let images = writer.add_topic::<Image>("/camera/image_raw", &QosSpec::sensor_data())?;
//! let img = Image::mono8(Header::new(Time::from_nanos(42), "cam"), 2, 2, vec![1, 2, 3, 4]);
//! writer.write(&images, 42, 42, &img)?;
//! writer.finish()?;
//!
//! let mut n = 0;
//! for message in RecordingReader::open(&path)? {
//!     let message = message?;
//!     assert_eq!(message.topic, "/camera/image_raw");
//!     assert_eq!(message.decode::<Image>()?, img);
//!     n += 1;
//! }
//! assert_eq!(n, 1);
//! # Ok(())
//! # }
//! ```

use std::{
    collections::BTreeMap,
    fs::File,
    io::{self, BufReader, BufWriter, Read, Seek, Write},
    path::{Path, PathBuf},
    sync::{
        Arc,
        atomic::{AtomicU64, Ordering},
    },
};

use mcap::{
    McapError,
    records::{MessageHeader, Metadata},
    sans_io::{LinearReaderOptions, SummaryReadEvent, SummaryReader, SummaryReaderOptions},
};

use crate::{
    msgs::{self, MsgError, RosMessage},
    qos::{PolicyEncoding, QosSpec},
};

/// MCAP header profile of ROS 2 recordings.
pub const PROFILE: &str = "ros2";
/// Schema encoding of `.msg` definitions.
pub const SCHEMA_ENCODING: &str = "ros2msg";
/// Message encoding of CDR payloads.
pub const MESSAGE_ENCODING: &str = "cdr";
/// Channel metadata key holding the QoS YAML.
pub const QOS_METADATA_KEY: &str = "offered_qos_profiles";
/// The library string written in the MCAP header (fixed, so that output does not depend on
/// the mcap crate version).
pub const LIBRARY: &str = "gaussloc";
/// The zstd level used by default.
pub const DEFAULT_ZSTD_LEVEL: u32 = 3;
/// The target uncompressed chunk size used by default, bytes.
pub const DEFAULT_CHUNK_SIZE: u64 = 1 << 20;
/// Largest record (or decompressed chunk) the reader accepts, bytes; larger lengths are
/// treated as corruption instead of being allocated.
pub const DEFAULT_RECORD_LENGTH_LIMIT: usize = 256 << 20;

/// Errors of writing and reading recordings.
#[derive(Debug, thiserror::Error)]
pub enum RecordingError {
    /// A file could not be created, opened or flushed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The I/O error.
        #[source]
        source: io::Error,
    },
    /// The MCAP writer failed (usually an I/O error of the output: a full disk), named by its
    /// file where it has one.
    #[error(
        "writing the recording{} failed: {source}",
        path.as_ref().map(|p| format!(" {}", p.display())).unwrap_or_default()
    )]
    Write {
        /// The output file (`None` for a writer into memory or another stream).
        path: Option<PathBuf>,
        /// What the MCAP writer reported.
        #[source]
        source: McapError,
    },
    /// The file is truncated or corrupt (or an I/O error occurred while reading it).
    #[error(
        "corrupt or truncated recording{}: {source} (detected after reading {offset} bytes)",
        topic.as_deref().map(|t| format!(" (topic {t})")).unwrap_or_default()
    )]
    Corrupt {
        /// The topic concerned, where the error names one.
        topic: Option<String>,
        /// How many bytes of the file had been read when the problem was detected.
        offset: u64,
        /// What the MCAP reader found.
        #[source]
        source: McapError,
    },
    /// A chunk of a recording is damaged (its CRC, compression or records), found while
    /// reading on past earlier damage from the summary's chunk index: its messages are lost, the
    /// reader goes on with the next chunk.
    #[error(
        "damaged chunk at byte offset {offset} (messages logged {} to {}{}): {source}; its messages are skipped",
        fmt_log_time(*start_time),
        fmt_log_time(*end_time),
        if topics.is_empty() { String::new() } else { format!(", on {}", topics.join(", ")) }
    )]
    DamagedChunk {
        /// Where the chunk record starts in the file.
        offset: u64,
        /// Log time of the chunk's first message, ns (from the index).
        start_time: u64,
        /// Log time of its last message, ns.
        end_time: u64,
        /// The topics it holds messages of (from the index), sorted.
        topics: Vec<String>,
        /// What reading it found.
        #[source]
        source: McapError,
    },
    /// A message was decoded as another type than its schema names.
    #[error(
        "topic {topic}: schema is {found:?}, cannot decode it as {expected} (message read at byte offset {offset})"
    )]
    SchemaMismatch {
        /// The message's topic.
        topic: String,
        /// File offset reached when the message was read.
        offset: u64,
        /// The requested type.
        expected: &'static str,
        /// The schema name in the file.
        found: String,
    },
    /// A message's encoding is not `cdr`.
    #[error(
        "topic {topic}: message encoding {encoding:?} is not \"cdr\" (message read at byte offset {offset})"
    )]
    UnsupportedEncoding {
        /// The message's topic.
        topic: String,
        /// File offset reached when the message was read.
        offset: u64,
        /// The channel's message encoding.
        encoding: String,
    },
    /// A message's payload does not decode.
    #[error("topic {topic}: {source} (message read at byte offset {offset})")]
    Decode {
        /// The message's topic.
        topic: String,
        /// File offset reached when the message was read.
        offset: u64,
        /// The CDR error.
        #[source]
        source: MsgError,
    },
    /// [`RecordingWriter::add_topic`] was called twice for one topic.
    #[error("topic {0} was already added to the recording")]
    DuplicateTopic(String),
    /// A message of one type was written to a topic of another.
    #[error("topic {topic} has type {expected}, cannot write a {found}")]
    TypeMismatch {
        /// The topic.
        topic: String,
        /// The topic's type.
        expected: String,
        /// The type of the message passed.
        found: &'static str,
    },
    /// [`RecordingWriter::write_raw`] was given bytes that are not a CDR payload.
    #[error("topic {topic}: payload is not a CDR payload: {source}")]
    InvalidPayload {
        /// The topic.
        topic: String,
        /// Why.
        #[source]
        source: MsgError,
    },
    /// A [`TopicId`] of another writer was used.
    #[error("unknown topic id {0}")]
    UnknownTopic(usize),
}

/// A log time in ns as seconds, to the nanosecond (`1700000000.000000042 s`).
fn fmt_log_time(ns: u64) -> String {
    format!("{}.{:09} s", ns / 1_000_000_000, ns % 1_000_000_000)
}

/// Chunk compression of a recording.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Compression {
    /// No compression (rosbag2's default).
    None,
    /// zstd at a fixed level (1–19), single-threaded.
    Zstd {
        /// The zstd level.
        level: u32,
    },
}

/// The rosbag2 bag format a recording's QoS YAML and `serialized_metadata` follow.
///
/// Version 9 (Jazzy) writes a QoS policy by name (`reliability: best_effort`) and a topic's
/// `offered_qos_profiles` in the bag's metadata as a YAML list. Humble's `ros2 bag play`
/// reads only the older form, rmw's enum numbers (`reliability: 2`), and throws on a name.
/// Version 8 is the last with that form, as rosbags writes it. A later rosbag2 decodes the
/// numbers when the bag's version is 8 or less (rosbag2_storage's `qos.cpp`). Neither form has
/// been played in a ROS install here: there is none.
///
/// ```
/// use gaussloc::recording::Rosbag2Version;
///
/// assert_eq!("8".parse::<Rosbag2Version>(), Ok(Rosbag2Version::V8));
/// assert_eq!(Rosbag2Version::V9.to_string(), "9");
/// assert!("7".parse::<Rosbag2Version>().is_err());
/// ```
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Rosbag2Version {
    /// Bag format 8: QoS policies as numbers (Humble's form).
    V8,
    /// Bag format 9: QoS policies as names (Jazzy's and later).
    V9,
}

impl Rosbag2Version {
    /// The format of the ROS distribution this crate is built for (its `humble` or `jazzy`
    /// feature): 8 before Jazzy, 9 from it on.
    pub fn compiled() -> Self {
        if ros2_client::COMPILED_ROS_DISTRO < ros2_client::RosDistro::Jazzy {
            Self::V8
        } else {
            Self::V9
        }
    }

    /// The format's number, as `serialized_metadata` writes it.
    pub const fn number(self) -> u32 {
        match self {
            Self::V8 => 8,
            Self::V9 => 9,
        }
    }

    /// How this format writes a QoS policy.
    pub const fn policy_encoding(self) -> PolicyEncoding {
        match self {
            Self::V8 => PolicyEncoding::Numbers,
            Self::V9 => PolicyEncoding::Names,
        }
    }
}

impl std::fmt::Display for Rosbag2Version {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}", self.number())
    }
}

impl std::str::FromStr for Rosbag2Version {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s.trim() {
            "8" => Ok(Self::V8),
            "9" => Ok(Self::V9),
            other => Err(format!(
                "rosbag2 bag format {other:?}: expected 8 (Humble) or 9 (Jazzy and later)"
            )),
        }
    }
}

/// Options of [`RecordingWriter`]. The same options and inputs give the same bytes.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct WriterOptions {
    /// Chunk compression (default zstd level [`DEFAULT_ZSTD_LEVEL`]).
    pub compression: Compression,
    /// Target uncompressed chunk size, bytes (default [`DEFAULT_CHUNK_SIZE`]).
    pub chunk_size: u64,
    /// Whether to write rosbag2's `rosbag2` / `serialized_metadata` metadata record (default
    /// true).
    pub rosbag2_metadata: bool,
    /// The bag format of the QoS YAML and of that record (default
    /// [`Rosbag2Version::compiled`]).
    pub rosbag2_version: Rosbag2Version,
}

impl Default for WriterOptions {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd {
                level: DEFAULT_ZSTD_LEVEL,
            },
            chunk_size: DEFAULT_CHUNK_SIZE,
            rosbag2_metadata: true,
            rosbag2_version: Rosbag2Version::compiled(),
        }
    }
}

/// Identifies a topic of a [`RecordingWriter`]; returned by [`RecordingWriter::add_topic`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub struct TopicId(usize);

#[derive(Debug)]
struct TopicState {
    topic: String,
    type_name: String,
    qos: QosSpec,
    channel_id: u16,
    next_sequence: u32,
    message_count: u64,
}

/// Writes a rosbag2-compatible MCAP recording.
///
/// Call [`RecordingWriter::finish`] at the end; a writer dropped without it still writes the
/// summary (errors are then lost) but no rosbag2 metadata.
pub struct RecordingWriter<W: Write + Seek = BufWriter<File>> {
    writer: mcap::Writer<W>,
    options: WriterOptions,
    topics: Vec<TopicState>,
    path: Option<PathBuf>,
    /// With [`RecordingWriter::create_atomic`]: the temporary file being written and the file
    /// it is renamed to by [`RecordingWriter::finish`] (`path`, or the file a symbolic link at
    /// `path` points to); removed if the writer is dropped unfinished.
    pending: Option<crate::atomic_file::Pending>,
    time_range: Option<(u64, u64)>,
}

/// The writer's error, naming its file: a full disk is the output's, not the input's.
fn write_error(path: &Option<PathBuf>, source: McapError) -> RecordingError {
    RecordingError::Write {
        path: path.clone(),
        source,
    }
}

impl RecordingWriter<BufWriter<File>> {
    /// Creates (or truncates) the file at `path` with the default options.
    pub fn create(path: impl AsRef<Path>) -> Result<Self, RecordingError> {
        Self::create_with_options(path, WriterOptions::default())
    }

    /// Creates (or truncates) the file at `path`.
    pub fn create_with_options(
        path: impl AsRef<Path>,
        options: WriterOptions,
    ) -> Result<Self, RecordingError> {
        let path = path.as_ref();
        let file = File::create(path).map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let mut writer = Self::new(BufWriter::with_capacity(1 << 20, file), options)?;
        writer.path = Some(path.to_path_buf());
        Ok(writer)
    }

    /// Writes the recording to a temporary file beside `path` and renames it to `path` in
    /// [`RecordingWriter::finish`], so that a run that fails before it (a bad input, a full
    /// disk) leaves whatever file was at `path` untouched. The temporary file
    /// (`.NAME.XXXXXX.partial`) is removed when the writer is dropped unfinished; a process
    /// killed outright leaves it behind. The rename also never writes through a hard link: a
    /// `path` that is another name of a file still being read stays intact.
    ///
    /// An existing `path` that is no regular file (`/dev/null`, a FIFO) is refused: an MCAP
    /// writer seeks back to fill in its chunk headers. The cases a rename cannot serve (a
    /// read-only folder, another user's file, a mount point: [`crate::atomic_file`]) are
    /// written in place, as [`RecordingWriter::create_with_options`] does, or copied over at
    /// the end. A symbolic link is followed (its target is replaced, the link kept), and an
    /// existing file's permissions are kept.
    pub fn create_atomic(
        path: impl AsRef<Path>,
        options: WriterOptions,
    ) -> Result<Self, RecordingError> {
        let path = path.as_ref();
        let destination =
            crate::atomic_file::destination(path).map_err(|source| RecordingError::Io {
                path: path.to_path_buf(),
                source,
            })?;
        let (file, pending) = match destination {
            crate::atomic_file::Destination::Temporary(file, pending) => (file, pending),
            crate::atomic_file::Destination::NotRegular => {
                return Err(RecordingError::Io {
                    path: path.to_path_buf(),
                    source: io::Error::new(
                        io::ErrorKind::InvalidInput,
                        "not a regular file (an MCAP recording is written with seeks)",
                    ),
                });
            }
            crate::atomic_file::Destination::InPlace => {
                return Self::create_with_options(path, options);
            }
        };
        let mut writer = Self::new(BufWriter::with_capacity(1 << 20, file), options)?;
        writer.path = Some(path.to_path_buf());
        writer.pending = Some(pending);
        Ok(writer)
    }
}

impl<W: Write + Seek> RecordingWriter<W> {
    /// Writes a recording into any seekable output (e.g. `Cursor<Vec<u8>>`).
    pub fn new(output: W, options: WriterOptions) -> Result<Self, RecordingError> {
        let mcap_options = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(LIBRARY)
            .chunk_size(Some(options.chunk_size))
            .use_chunks(true);
        let mcap_options = match options.compression {
            Compression::None => mcap_options.compression(None),
            Compression::Zstd { level } => mcap_options
                .compression(Some(mcap::Compression::Zstd))
                .compression_level(level.max(1))
                // Multithreaded zstd would make the output depend on the machine's core count.
                .compression_threads(0),
        };
        let writer = mcap_options
            .create(output)
            .map_err(|source| RecordingError::Write { path: None, source })?;
        Ok(Self {
            writer,
            options,
            topics: Vec::new(),
            path: None,
            pending: None,
            time_range: None,
        })
    }

    /// Adds a topic carrying messages of type `T`, with the QoS its publisher offers.
    pub fn add_topic<T: RosMessage>(
        &mut self,
        topic: &str,
        qos: &QosSpec,
    ) -> Result<TopicId, RecordingError> {
        self.add_topic_raw(topic, T::TYPE_NAME, &T::definition(), qos)
    }

    /// Adds a topic of any type given by name (`pkg/msg/Name`) and full `ros2msg` definition,
    /// for [`RecordingWriter::write_raw`].
    pub fn add_topic_raw(
        &mut self,
        topic: &str,
        type_name: &str,
        definition: &str,
        qos: &QosSpec,
    ) -> Result<TopicId, RecordingError> {
        if self.topics.iter().any(|t| t.topic == topic) {
            return Err(RecordingError::DuplicateTopic(topic.to_string()));
        }
        let schema_id = self
            .writer
            .add_schema(type_name, SCHEMA_ENCODING, definition.as_bytes())
            .map_err(|source| write_error(&self.path, source))?;
        let metadata = BTreeMap::from([(
            QOS_METADATA_KEY.to_string(),
            qos.offered_qos_profiles_yaml_as(self.options.rosbag2_version.policy_encoding()),
        )]);
        let channel_id = self
            .writer
            .add_channel(schema_id, topic, MESSAGE_ENCODING, &metadata)
            .map_err(|source| write_error(&self.path, source))?;
        self.topics.push(TopicState {
            topic: topic.to_string(),
            type_name: type_name.to_string(),
            qos: *qos,
            channel_id,
            next_sequence: 1,
            message_count: 0,
        });
        Ok(TopicId(self.topics.len() - 1))
    }

    /// Writes one message. `log_time` is when it was received (recorded), `publish_time` when
    /// it was sent, both in ns since the epoch.
    pub fn write<T: RosMessage>(
        &mut self,
        topic: &TopicId,
        log_time: u64,
        publish_time: u64,
        msg: &T,
    ) -> Result<(), RecordingError> {
        let state = self.topic(topic)?;
        if state.type_name != T::TYPE_NAME {
            return Err(RecordingError::TypeMismatch {
                topic: state.topic.clone(),
                expected: state.type_name.clone(),
                found: T::TYPE_NAME,
            });
        }
        let data = msgs::encode(msg);
        self.write_unchecked(topic.0, log_time, publish_time, &data)
    }

    /// Writes an already-encoded CDR payload (encapsulation header + body), e.g. a sample taken
    /// from DDS as is. The header must be CDR_LE or CDR_BE.
    pub fn write_raw(
        &mut self,
        topic: &TopicId,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let state = self.topic(topic)?;
        let invalid = |source| RecordingError::InvalidPayload {
            topic: state.topic.clone(),
            source,
        };
        match data {
            [0x00, 0x00 | 0x01, _, _, ..] => {}
            [a, b, _, _, ..] => {
                return Err(invalid(MsgError::UnsupportedEncapsulation { id: [*a, *b] }));
            }
            _ => return Err(invalid(MsgError::TooShort { len: data.len() })),
        }
        self.write_unchecked(topic.0, log_time, publish_time, data)
    }

    fn topic(&self, id: &TopicId) -> Result<&TopicState, RecordingError> {
        self.topics
            .get(id.0)
            .ok_or(RecordingError::UnknownTopic(id.0))
    }

    fn write_unchecked(
        &mut self,
        index: usize,
        log_time: u64,
        publish_time: u64,
        data: &[u8],
    ) -> Result<(), RecordingError> {
        let state = self
            .topics
            .get_mut(index)
            .ok_or(RecordingError::UnknownTopic(index))?;
        let header = MessageHeader {
            channel_id: state.channel_id,
            sequence: state.next_sequence,
            log_time,
            publish_time,
        };
        self.writer
            .write_to_known_channel(&header, data)
            .map_err(|source| write_error(&self.path, source))?;
        state.next_sequence = state.next_sequence.wrapping_add(1);
        state.message_count += 1;
        self.time_range = Some(match self.time_range {
            None => (log_time, log_time),
            Some((lo, hi)) => (lo.min(log_time), hi.max(log_time)),
        });
        Ok(())
    }

    /// Writes a metadata record (name + string map).
    pub fn write_metadata(
        &mut self,
        name: &str,
        metadata: BTreeMap<String, String>,
    ) -> Result<(), RecordingError> {
        self.writer
            .write_metadata(&Metadata {
                name: name.to_string(),
                metadata,
            })
            .map_err(|source| write_error(&self.path, source))
    }

    /// Number of messages written so far.
    pub fn message_count(&self) -> u64 {
        self.topics.iter().map(|t| t.message_count).sum()
    }

    /// Writes the rosbag2 metadata record (if enabled), the summary and footer, flushes, and
    /// returns the output.
    pub fn finish(mut self) -> Result<W, RecordingError> {
        if self.options.rosbag2_metadata {
            let yaml = self.rosbag2_metadata_yaml();
            self.write_metadata(
                "rosbag2",
                BTreeMap::from([("serialized_metadata".to_string(), yaml)]),
            )?;
        }
        self.writer
            .finish()
            .map_err(|source| write_error(&self.path, source))?;
        let path = self.path.take().unwrap_or_default();
        let pending = self.pending.take();
        let mut output = self.writer.into_inner();
        output.flush().map_err(|source| RecordingError::Io {
            path: path.clone(),
            source,
        })?;
        if let Some(pending) = pending {
            pending
                .commit()
                .map_err(|source| RecordingError::Io { path, source })?;
        }
        Ok(output)
    }

    /// rosbag2's `BagMetadata` (version 9, or 8: [`WriterOptions::rosbag2_version`]) as YAML,
    /// in the form rosbags writes into MCAP files.
    fn rosbag2_metadata_yaml(&self) -> String {
        let version = self.options.rosbag2_version;
        let file_name = self
            .path
            .as_ref()
            .and_then(|p| p.file_name())
            .map(|n| n.to_string_lossy().into_owned())
            .unwrap_or_default();
        let (start, end) = self.time_range.unwrap_or((0, 0));
        let duration = end - start;
        let count = self.message_count();
        let mut y = String::new();
        y.push_str(&format!("version: {version}\nstorage_identifier: mcap\n"));
        y.push_str(&format!(
            "relative_file_paths:\n- {}\n",
            yaml_str(&file_name)
        ));
        y.push_str(&format!("duration:\n  nanoseconds: {duration}\n"));
        y.push_str(&format!(
            "starting_time:\n  nanoseconds_since_epoch: {start}\n"
        ));
        y.push_str(&format!("message_count: {count}\n"));
        if self.topics.is_empty() {
            y.push_str("topics_with_message_count: []\n");
        } else {
            y.push_str("topics_with_message_count:\n");
        }
        for t in &self.topics {
            y.push_str("- topic_metadata:\n");
            y.push_str(&format!("    name: {}\n", yaml_str(&t.topic)));
            y.push_str(&format!("    type: {}\n", yaml_str(&t.type_name)));
            y.push_str("    serialization_format: cdr\n");
            let qos = t
                .qos
                .offered_qos_profiles_yaml_as(version.policy_encoding());
            match version {
                // Version 9 nests the profiles as YAML.
                Rosbag2Version::V9 => {
                    y.push_str("    offered_qos_profiles:\n");
                    for line in qos.lines() {
                        y.push_str("    ");
                        y.push_str(line);
                        y.push('\n');
                    }
                }
                // Up to version 8 they are a string holding the YAML, as the channel's.
                Rosbag2Version::V8 => {
                    y.push_str(&format!(
                        "    offered_qos_profiles: {}\n",
                        yaml_double_quoted(&qos)
                    ));
                }
            }
            y.push_str("    type_description_hash: ''\n");
            y.push_str(&format!("  message_count: {}\n", t.message_count));
        }
        // rosbag2's compression settings are about file/message compression; MCAP chunk
        // compression is internal to the storage plugin and not recorded here.
        y.push_str("compression_format: ''\ncompression_mode: ''\n");
        y.push_str(&format!("files:\n- path: {}\n", yaml_str(&file_name)));
        y.push_str(&format!(
            "  starting_time:\n    nanoseconds_since_epoch: {start}\n  duration:\n    nanoseconds: {duration}\n  message_count: {count}\n"
        ));
        y.push_str(&format!(
            "custom_data: {{}}\nros_distro: {}",
            ros2_client::COMPILED_ROS_DISTRO
        ));
        y
    }
}

/// A YAML single-quoted scalar.
fn yaml_str(s: &str) -> String {
    format!("'{}'", s.replace('\'', "''"))
}

/// A YAML double-quoted scalar, for text of several lines (a single-quoted one folds a line
/// break into a space); rosbag2's own emitter writes the QoS string this way.
fn yaml_double_quoted(s: &str) -> String {
    let escaped = s
        .replace('\\', "\\\\")
        .replace('"', "\\\"")
        .replace('\n', "\\n");
    format!("\"{escaped}\"")
}

/// One message read from a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RecordedMessage {
    /// ROS topic name (e.g. `/camera/image_raw`).
    pub topic: String,
    /// Schema name, the ROS type (e.g. `sensor_msgs/msg/Image`); empty if the channel has no
    /// schema.
    pub schema_name: String,
    /// Channel message encoding (`cdr` for ROS 2).
    pub message_encoding: String,
    /// Receive (record) time, ns.
    pub log_time: u64,
    /// Send time, ns.
    pub publish_time: u64,
    /// Sequence number within the channel (rosbag2 writes 0).
    pub sequence: u32,
    /// The payload: CDR encapsulation header + body.
    pub data: Vec<u8>,
    /// How many bytes of the file had been read when this message was yielded (the end of its
    /// chunk); used in error messages.
    pub offset: u64,
}

impl RecordedMessage {
    /// Decodes the payload as `T`, after checking that the schema is `T::TYPE_NAME` and the
    /// encoding `cdr`. Errors name the topic and the byte offset.
    pub fn decode<T: RosMessage>(&self) -> Result<T, RecordingError> {
        if self.schema_name != T::TYPE_NAME {
            return Err(RecordingError::SchemaMismatch {
                topic: self.topic.clone(),
                offset: self.offset,
                expected: T::TYPE_NAME,
                found: self.schema_name.clone(),
            });
        }
        if self.message_encoding != MESSAGE_ENCODING {
            return Err(RecordingError::UnsupportedEncoding {
                topic: self.topic.clone(),
                offset: self.offset,
                encoding: self.message_encoding.clone(),
            });
        }
        msgs::decode(&self.data).map_err(|source| RecordingError::Decode {
            topic: self.topic.clone(),
            offset: self.offset,
            source,
        })
    }
}

/// A [`Read`] adapter counting the bytes read, shared with the reader for error offsets.
struct CountingReader<R> {
    inner: R,
    count: Arc<AtomicU64>,
}

impl<R: Read> Read for CountingReader<R> {
    fn read(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        let n = self.inner.read(buf)?;
        self.count.fetch_add(n as u64, Ordering::Relaxed);
        Ok(n)
    }
}

/// Streams the messages of a recording in file order.
///
/// Memory is bounded by the largest chunk, not the file. Each chunk's CRC is checked before
/// any of its messages is yielded, so a corrupt chunk yields no (possibly wrong) messages. The
/// iterator yields the intact messages and an error for each damaged part of the file. From a
/// stream ([`RecordingReader::new`], a named pipe), or a file without an intact chunk index
/// (cut short, or its summary section's CRC wrong), the first error ends it. A regular file
/// ([`RecordingReader::open`]) whose summary section indexes its chunks is read on past the
/// damage: each later chunk is read by its index entry, one at a time, and a chunk
/// that is damaged too is reported as [`RecordingError::DamagedChunk`] and skipped. No message
/// is yielded twice: the chunks read from the index are those that start after the last one
/// messages came from.
pub struct RecordingReader<R: Read = BufReader<File>> {
    inner: mcap::io::MessageReader<CountingReader<R>>,
    position: Arc<AtomicU64>,
    /// The file (a second handle: a regular file's, not a FIFO's), for reading on from its
    /// chunk index after damage.
    source_file: Option<(File, PathBuf)>,
    /// Bytes read when a message was last yielded: chunks starting at or after it have
    /// yielded nothing yet.
    yielded_up_to: u64,
    state: ReadState,
}

/// Where a [`RecordingReader`] is.
enum ReadState {
    /// Streaming the file (the normal case).
    Linear,
    /// Reading on past damage, chunk by chunk from the summary's index.
    Indexed(Box<IndexedRecovery>),
    /// Finished.
    Done,
}

/// Reading a file's remaining chunks by their index entries.
struct IndexedRecovery {
    file: File,
    summary: mcap::Summary,
    /// Index entries of the chunks still to read, in file order.
    chunks: std::vec::IntoIter<mcap::records::ChunkIndex>,
    /// What is read and not yet yielded: a chunk's messages, or errors.
    pending: std::collections::VecDeque<Result<RecordedMessage, RecordingError>>,
    /// The streaming reader's error, and the bytes it had read: a chunk starting before that
    /// point that is damaged explains it (and is reported instead); if every one reads well,
    /// the damage was between chunks and the error is yielded where it was found.
    linear_error: Option<(RecordingError, u64)>,
}

impl RecordingReader<BufReader<File>> {
    /// Opens a recording file.
    pub fn open(path: impl AsRef<Path>) -> Result<Self, RecordingError> {
        let path = path.as_ref();
        let file = File::open(path).map_err(|source| RecordingError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        // (The streaming reader never reads again once it has failed, so the handles' shared
        // offset does not matter.)
        let second = match file.metadata() {
            Ok(m) if m.is_file() => file.try_clone().ok(),
            _ => None,
        };
        let mut reader = Self::new(BufReader::with_capacity(1 << 16, file));
        reader.source_file = second.map(|f| (f, path.to_path_buf()));
        Ok(reader)
    }
}

impl<R: Read> RecordingReader<R> {
    /// Reads a recording from any byte stream.
    pub fn new(source: R) -> Self {
        let position = Arc::new(AtomicU64::new(0));
        let inner = mcap::io::MessageReader::new_with_options(
            CountingReader {
                inner: source,
                count: Arc::clone(&position),
            },
            streaming_options(),
        );
        Self {
            inner,
            position,
            source_file: None,
            yielded_up_to: 0,
            state: ReadState::Linear,
        }
    }

    /// Bytes of the input read so far.
    pub fn bytes_read(&self) -> u64 {
        self.position.load(Ordering::Relaxed)
    }

    /// After the streaming reader's `error`: the way on through the chunk index, if the file
    /// has an intact one (its CRC checked) with chunks not yet read.
    fn recovery(&mut self, error: RecordingError) -> Result<IndexedRecovery, RecordingError> {
        let Some((mut file, path)) = self.source_file.take() else {
            return Err(error);
        };
        let Ok(size) = file.metadata().map(|m| m.len()) else {
            return Err(error);
        };
        let Ok(true) = summary_crc_matches(&mut file, size) else {
            return Err(error);
        };
        let Ok(Some(summary)) = read_mcap_summary(&mut file, &path) else {
            return Err(error);
        };
        let mut chunks: Vec<_> = (summary.chunk_indexes.iter())
            .filter(|c| c.chunk_start_offset >= self.yielded_up_to)
            .filter(|c| {
                (c.chunk_start_offset.checked_add(c.chunk_length)).is_some_and(|end| end <= size)
            })
            .cloned()
            .collect();
        chunks.sort_by_key(|c| c.chunk_start_offset);
        // No chunk twice, none inside another (an index that says otherwise is not this file's).
        let mut end = 0;
        chunks.retain(|c| {
            let keep = c.chunk_start_offset >= end;
            if keep {
                end = c.chunk_start_offset + c.chunk_length;
            }
            keep
        });
        if chunks.is_empty() {
            return Err(error);
        }
        Ok(IndexedRecovery {
            file,
            summary,
            chunks: chunks.into_iter(),
            pending: Default::default(),
            linear_error: Some((error, self.bytes_read())),
        })
    }
}

/// The streaming reader's checks: every CRC (each chunk's before any of its messages), and
/// lengths past [`DEFAULT_RECORD_LENGTH_LIMIT`] refused as corruption.
fn streaming_options() -> LinearReaderOptions {
    LinearReaderOptions::default()
        .with_validate_chunk_crcs(true)
        .with_prevalidate_chunk_crcs(true)
        .with_validate_data_section_crc(true)
        .with_validate_summary_section_crc(true)
        .with_record_length_limit(DEFAULT_RECORD_LENGTH_LIMIT)
}

/// The topic an MCAP error names, if any.
fn error_topic(err: &McapError) -> Option<String> {
    match err {
        McapError::UnknownSchema(topic, _) | McapError::ConflictingChannels(topic) => {
            Some(topic.clone())
        }
        _ => None,
    }
}

/// A message read, with the offset its errors will name.
fn recorded(message: mcap::Message<'_>, offset: u64) -> RecordedMessage {
    let channel = &message.channel;
    RecordedMessage {
        topic: channel.topic.clone(),
        schema_name: (channel.schema.as_ref())
            .map(|s| s.name.clone())
            .unwrap_or_default(),
        message_encoding: channel.message_encoding.clone(),
        log_time: message.log_time,
        publish_time: message.publish_time,
        sequence: message.sequence,
        data: message.data.into_owned(),
        offset,
    }
}

impl IndexedRecovery {
    /// All messages of the chunk `index` names, or why it cannot be read. The whole chunk is
    /// read (and its CRC checked) before any of its messages is yielded.
    fn read_chunk(
        &mut self,
        index: &mcap::records::ChunkIndex,
    ) -> Result<Vec<RecordedMessage>, McapError> {
        // opcode (1) + record length (8), then the chunk header and data.
        const RECORD_PREFIX: u64 = 9;
        let length = index.chunk_length;
        if length < RECORD_PREFIX || length > DEFAULT_RECORD_LENGTH_LIMIT as u64 {
            return Err(McapError::BadIndex);
        }
        self.file
            .seek(io::SeekFrom::Start(index.chunk_start_offset))?;
        let mut record = vec![0; length as usize];
        self.file.read_exact(&mut record)?;
        let body_length = u64::from_le_bytes(record[1..9].try_into().expect("8 bytes"));
        if record[0] != mcap::records::op::CHUNK || body_length != length - RECORD_PREFIX {
            return Err(McapError::BadIndex);
        }
        // The chunk record alone, through the streaming reader with the same checks and
        // limits as the whole file (mcap's `ChunkReader` allocates whatever lengths damaged
        // data holds); its messages' channels are the summary's.
        let mut reader = mcap::sans_io::LinearReader::new_with_options(
            streaming_options()
                .with_skip_start_magic(true)
                .with_skip_end_magic(true),
        );
        let end = index.chunk_start_offset + length;
        let mut rest = &record[..];
        let mut messages = Vec::new();
        while let Some(event) = reader.next_event() {
            match event? {
                mcap::sans_io::LinearReadEvent::ReadRequest(need) => {
                    let n = need.min(rest.len());
                    reader.insert(n).copy_from_slice(&rest[..n]);
                    reader.notify_read(n);
                    rest = &rest[n..];
                }
                mcap::sans_io::LinearReadEvent::Record { opcode, data } => {
                    let mcap::records::Record::Message { header, data } =
                        mcap::read::parse_record(opcode, data)?
                    else {
                        continue;
                    };
                    let channel = (self.summary.channels.get(&header.channel_id)).ok_or(
                        McapError::UnknownChannel(header.sequence, header.channel_id),
                    )?;
                    let message = mcap::Message {
                        channel: Arc::clone(channel),
                        sequence: header.sequence,
                        log_time: header.log_time,
                        publish_time: header.publish_time,
                        data,
                    };
                    messages.push(recorded(message, end));
                }
            }
        }
        Ok(messages)
    }

    /// The topics a chunk's index entry says it holds, sorted.
    fn topics(&self, index: &mcap::records::ChunkIndex) -> Vec<String> {
        let mut topics: Vec<String> = (index.message_index_offsets.keys())
            .map(|id| match self.summary.channels.get(id) {
                Some(c) => c.topic.clone(),
                None => format!("channel {id}"),
            })
            .collect();
        topics.sort();
        topics.dedup();
        topics
    }

    fn next(&mut self) -> Option<Result<RecordedMessage, RecordingError>> {
        loop {
            if let Some(item) = self.pending.pop_front() {
                return Some(item);
            }
            let Some(index) = self.chunks.next() else {
                return self.linear_error.take().map(|(e, _)| Err(e));
            };
            let start = index.chunk_start_offset;
            let before_the_failure = self.linear_error.as_ref().map(|(_, at)| start < *at);
            if before_the_failure == Some(false) {
                // Every chunk before the point of failure read well: the damage was between
                // chunks (an index record), and no message was lost to it.
                let (e, _) = self.linear_error.take().expect("checked");
                self.pending.push_back(Err(e));
            }
            match self.read_chunk(&index) {
                Ok(messages) => self.pending.extend(messages.into_iter().map(Ok)),
                Err(source) => {
                    if before_the_failure == Some(true) {
                        // (This chunk's error says more than the streaming reader's.)
                        self.linear_error = None;
                    }
                    self.pending.push_back(Err(RecordingError::DamagedChunk {
                        offset: start,
                        start_time: index.message_start_time,
                        end_time: index.message_end_time,
                        topics: self.topics(&index),
                        source,
                    }));
                }
            }
        }
    }
}

impl<R: Read> Iterator for RecordingReader<R> {
    type Item = Result<RecordedMessage, RecordingError>;

    fn next(&mut self) -> Option<Self::Item> {
        match &mut self.state {
            ReadState::Done => None,
            ReadState::Indexed(recovery) => {
                let item = recovery.next();
                if item.is_none() {
                    self.state = ReadState::Done;
                }
                item
            }
            ReadState::Linear => match self.inner.next() {
                None => {
                    self.state = ReadState::Done;
                    None
                }
                Some(Err(source)) => {
                    let error = RecordingError::Corrupt {
                        topic: error_topic(&source),
                        offset: self.bytes_read(),
                        source,
                    };
                    match self.recovery(error) {
                        Ok(recovery) => {
                            self.state = ReadState::Indexed(Box::new(recovery));
                            self.next()
                        }
                        Err(error) => {
                            self.state = ReadState::Done;
                            Some(Err(error))
                        }
                    }
                }
                Some(Ok(message)) => {
                    let offset = self.bytes_read();
                    self.yielded_up_to = offset;
                    Some(Ok(recorded(message, offset)))
                }
            },
        }
    }
}

/// One topic of a [`RecordingSummary`].
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicSummary {
    /// ROS topic name.
    pub topic: String,
    /// Schema name (ROS type); empty without schema.
    pub schema_name: String,
    /// Schema encoding (`ros2msg`); empty without schema.
    pub schema_encoding: String,
    /// Message encoding (`cdr`).
    pub message_encoding: String,
    /// Number of messages.
    pub message_count: u64,
    /// The offered QoS, if the channel metadata has a readable `offered_qos_profiles`.
    pub qos: Option<QosSpec>,
}

/// Topics, types, counts and time range of a recording (see [`summary`]).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct RecordingSummary {
    /// Topics, sorted by name.
    pub topics: Vec<TopicSummary>,
    /// Total number of messages.
    pub message_count: u64,
    /// Earliest and latest log time, ns (`None` without messages).
    pub time_range: Option<(u64, u64)>,
    /// The first read error of a scan (a recording cut short ends with one; a damaged chunk
    /// is one, and the scan went on past it): the figures above are of the messages that
    /// could be read. `None` for a summary section's figures or a clean scan.
    pub read_error: Option<String>,
}

/// Summarises a recording. Uses the MCAP summary section when it has statistics (a few reads
/// near the end of the file); otherwise (none, as in a recording cut short, or one without
/// statistics) streams through all messages, counting those that can be read.
pub fn summary(path: impl AsRef<Path>) -> Result<RecordingSummary, RecordingError> {
    let path = path.as_ref();
    let mut file = File::open(path).map_err(|source| RecordingError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    // A summary section that cannot be read (a recording cut short has no footer, and mcap's
    // summary reader then fails on the closing magic) is no summary: the messages are scanned.
    match read_mcap_summary(&mut file, path) {
        Ok(Some(s)) if s.stats.is_some() => Ok(summary_from_mcap(&s)),
        Ok(_) | Err(RecordingError::Corrupt { .. }) => {
            summary_by_scanning(RecordingReader::open(path)?)
        }
        Err(e) => Err(e),
    }
}

/// The MCAP summary section of `file` (at `path`; `None` if it has none; an error for a file
/// without a footer, as a recording cut short).
fn read_mcap_summary(
    file: &mut File,
    path: &Path,
) -> Result<Option<mcap::Summary>, RecordingError> {
    let io_err = |source| RecordingError::Io {
        path: path.to_path_buf(),
        source,
    };
    let size = file.metadata().map_err(io_err)?.len();
    let mut reader = SummaryReader::new_with_options(
        SummaryReaderOptions::default()
            .with_file_size(size)
            .with_record_length_limit(DEFAULT_RECORD_LENGTH_LIMIT),
    );
    let corrupt = |source| RecordingError::Corrupt {
        topic: None,
        offset: size,
        source,
    };
    while let Some(event) = reader.next_event() {
        match event.map_err(corrupt)? {
            SummaryReadEvent::ReadRequest(need) => {
                let read = file.read(reader.insert(need)).map_err(io_err)?;
                reader.notify_read(read);
            }
            SummaryReadEvent::SeekRequest(to) => {
                let pos = file.seek(to).map_err(io_err)?;
                reader.notify_seeked(pos);
            }
        }
    }
    Ok(reader.finish())
}

/// Whether the summary section's CRC, in the footer, matches it. mcap's summary reader does
/// not check it, and reading on past damage trusts the chunk index the summary holds; a
/// footer whose CRC is 0 (not computed by its writer) has nothing to check against.
fn summary_crc_matches(file: &mut File, size: u64) -> io::Result<bool> {
    // The footer record: opcode (1), length (8), summary_start (8), summary_offset_start (8),
    // summary_crc (4); then the closing magic (8).
    const FOOTER: u64 = 1 + 8 + 8 + 8 + 4;
    const MAGIC: u64 = 8;
    let Some(footer_start) = size.checked_sub(FOOTER + MAGIC) else {
        return Ok(false);
    };
    file.seek(io::SeekFrom::Start(footer_start))?;
    let mut footer = [0_u8; FOOTER as usize];
    file.read_exact(&mut footer)?;
    let field = |at: usize| u64::from_le_bytes(footer[at..at + 8].try_into().expect("8 bytes"));
    let summary_start = field(9);
    let crc = u32::from_le_bytes(footer[25..29].try_into().expect("4 bytes"));
    if footer[0] != mcap::records::op::FOOTER || summary_start == 0 || summary_start > footer_start
    {
        return Ok(false);
    }
    if crc == 0 {
        return Ok(true);
    }
    // From the summary's start through the footer's summary_offset_start (the MCAP spec).
    file.seek(io::SeekFrom::Start(summary_start))?;
    let mut hasher = crc32fast::Hasher::new();
    let mut remaining = footer_start + FOOTER - 4 - summary_start;
    let mut buf = vec![0; 1 << 16];
    while remaining > 0 {
        let n = remaining.min(buf.len() as u64) as usize;
        file.read_exact(&mut buf[..n])?;
        hasher.update(&buf[..n]);
        remaining -= n as u64;
    }
    Ok(hasher.finalize() == crc)
}

fn summary_from_mcap(s: &mcap::Summary) -> RecordingSummary {
    let stats = s.stats.as_ref();
    // In channel id order (mcap's map is a HashMap, whose order changes from run to run), then
    // by topic: two channels on one topic keep their file order.
    let mut channels: Vec<_> = s.channels.iter().collect();
    channels.sort_by_key(|(id, _)| **id);
    let mut topics: Vec<TopicSummary> = channels
        .into_iter()
        .map(|(id, channel)| TopicSummary {
            topic: channel.topic.clone(),
            schema_name: channel
                .schema
                .as_ref()
                .map(|s| s.name.clone())
                .unwrap_or_default(),
            schema_encoding: channel
                .schema
                .as_ref()
                .map(|s| s.encoding.clone())
                .unwrap_or_default(),
            message_encoding: channel.message_encoding.clone(),
            message_count: stats
                .and_then(|st| st.channel_message_counts.get(id).copied())
                .unwrap_or(0),
            qos: channel
                .metadata
                .get(QOS_METADATA_KEY)
                .and_then(|y| QosSpec::from_offered_qos_profiles_yaml(y)),
        })
        .collect();
    topics.sort_by(|a, b| a.topic.cmp(&b.topic)); // stable
    let message_count = stats.map(|st| st.message_count).unwrap_or(0);
    let time_range = stats
        .filter(|st| st.message_count > 0)
        .map(|st| (st.message_start_time, st.message_end_time));
    RecordingSummary {
        topics,
        message_count,
        time_range,
        read_error: None,
    }
}

fn summary_by_scanning<R: Read>(
    reader: RecordingReader<R>,
) -> Result<RecordingSummary, RecordingError> {
    let mut topics: BTreeMap<String, TopicSummary> = BTreeMap::new();
    let mut out = RecordingSummary::default();
    for message in reader {
        // The reader goes on past a damaged chunk and ends after a recording cut short.
        let message = match message {
            Ok(m) => m,
            Err(e) => {
                out.read_error.get_or_insert_with(|| e.to_string());
                continue;
            }
        };
        out.message_count += 1;
        out.time_range = Some(match out.time_range {
            None => (message.log_time, message.log_time),
            Some((lo, hi)) => (lo.min(message.log_time), hi.max(message.log_time)),
        });
        topics
            .entry(message.topic.clone())
            .or_insert_with(|| TopicSummary {
                topic: message.topic.clone(),
                schema_name: message.schema_name.clone(),
                schema_encoding: String::new(),
                message_encoding: message.message_encoding.clone(),
                message_count: 0,
                qos: None,
            })
            .message_count += 1;
    }
    out.topics = topics.into_values().collect();
    Ok(out)
}

#[cfg(test)]
mod tests {
    use std::io::Cursor;

    use super::*;
    use crate::msgs::{Header, Time};

    fn small_recording() -> Vec<u8> {
        let mut w =
            RecordingWriter::new(Cursor::new(Vec::new()), WriterOptions::default()).unwrap();
        let t = w.add_topic::<Header>("/h", &QosSpec::reliable(10)).unwrap();
        for i in 0..5u64 {
            w.write(&t, i, i, &Header::new(Time::from_nanos(i), "f"))
                .unwrap();
        }
        w.finish().unwrap().into_inner()
    }

    #[test]
    fn in_memory_round_trip_with_sequences() {
        let bytes = small_recording();
        let msgs: Vec<_> = RecordingReader::new(Cursor::new(bytes))
            .collect::<Result<_, _>>()
            .unwrap();
        assert_eq!(msgs.len(), 5);
        for (i, m) in msgs.iter().enumerate() {
            assert_eq!(m.sequence, i as u32 + 1);
            assert_eq!(
                m.decode::<Header>().unwrap().stamp,
                Time::from_nanos(i as u64)
            );
        }
    }

    #[test]
    fn wrong_type_and_bad_payload_are_rejected() {
        let mut w =
            RecordingWriter::new(Cursor::new(Vec::new()), WriterOptions::default()).unwrap();
        let t = w.add_topic::<Header>("/h", &QosSpec::reliable(10)).unwrap();
        assert!(matches!(
            w.write(&t, 0, 0, &Time::new(1, 2)),
            Err(RecordingError::TypeMismatch { .. })
        ));
        assert!(matches!(
            w.write_raw(&t, 0, 0, &[0, 1]),
            Err(RecordingError::InvalidPayload { .. })
        ));
        assert!(matches!(
            w.write_raw(&t, 0, 0, &[0, 9, 0, 0]),
            Err(RecordingError::InvalidPayload { .. })
        ));
        assert!(matches!(
            w.add_topic::<Time>("/h", &QosSpec::reliable(1)),
            Err(RecordingError::DuplicateTopic(_))
        ));
        assert!(matches!(
            w.write_raw(&TopicId(7), 0, 0, &[0, 1, 0, 0]),
            Err(RecordingError::UnknownTopic(7))
        ));
    }
}
