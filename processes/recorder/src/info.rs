//! `recorder info`: what a recording (or any MCAP file) holds.

use std::collections::{BTreeMap, BTreeSet};
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use serde::Serialize;

use crate::scan::scan;
use crate::writer::RAW_MESSAGE_ENCODING;

/// MCAP's registered message encodings plus ours.
pub const KNOWN_MESSAGE_ENCODINGS: &[&str] = &[
    "ros1",
    "cdr",
    "protobuf",
    "flatbuffer",
    "cbor",
    "json",
    RAW_MESSAGE_ENCODING,
];

/// A file that cannot be summarised.
#[derive(Debug, thiserror::Error)]
pub enum InfoError {
    /// The file could not be opened or mapped.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not readable as MCAP.
    #[error("{}: {message}", path.display())]
    Invalid {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// One channel of a file.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct TopicInfo {
    /// Topic name.
    pub topic: String,
    /// Schema name (`""` without a schema).
    pub schema_name: String,
    /// Schema encoding.
    pub schema_encoding: String,
    /// Message encoding.
    pub message_encoding: String,
    /// Messages on the channel.
    pub message_count: u64,
}

/// What `recorder info` reports.
#[derive(Debug, Clone, Serialize)]
pub struct FileInfo {
    /// The file.
    pub path: PathBuf,
    /// Size in bytes.
    pub bytes: u64,
    /// MCAP profile.
    pub profile: String,
    /// Writing library.
    pub library: String,
    /// Messages in the file.
    pub message_count: u64,
    /// Messages per topic (topics with messages; `topics` lists every channel).
    pub per_topic_counts: BTreeMap<String, u64>,
    /// Channels.
    pub topics: Vec<TopicInfo>,
    /// Earliest and latest log time, ns.
    pub log_time_ns: Option<[u64; 2]>,
    /// Number of chunks.
    pub chunk_count: u64,
    /// Chunk compressions used (`""` = none).
    pub compressions: Vec<String>,
    /// Metadata records by name.
    pub metadata: BTreeMap<String, BTreeMap<String, String>>,
    /// Messages lost before recording, per topic (from a rescue-grasp recording's metadata).
    pub drops: BTreeMap<String, u64>,
    /// Whether the file has a summary section (it was finished).
    pub summary_present: bool,
    /// Problems that do not stop the summary (e.g. unknown message encodings).
    pub warnings: Vec<String>,
}

/// Summarises `path` by reading it from start to end (decompressing every chunk), so that the
/// counts are those of the data actually in the file, not only what its summary claims.
pub fn info(path: &Path) -> Result<FileInfo, InfoError> {
    let io = |source| InfoError::Io {
        path: path.to_path_buf(),
        source,
    };
    let file = std::fs::File::open(path).map_err(io)?;
    // SAFETY: the file is only read; a recording being appended to concurrently is fine since
    // the scan stops at the first incomplete record.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io)?;
    let mut info = FileInfo {
        path: path.to_path_buf(),
        bytes: map.len() as u64,
        profile: String::new(),
        library: String::new(),
        message_count: 0,
        per_topic_counts: BTreeMap::new(),
        topics: Vec::new(),
        log_time_ns: None,
        chunk_count: 0,
        compressions: Vec::new(),
        metadata: BTreeMap::new(),
        drops: BTreeMap::new(),
        summary_present: false,
        warnings: Vec::new(),
    };
    let mut schemas: BTreeMap<u16, (String, String)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, TopicInfo> = BTreeMap::new();
    let mut compressions = BTreeSet::new();
    let mut in_summary = false;
    let mut orphans: BTreeMap<u16, u64> = BTreeMap::new();
    let end = scan(&map, |_, record| {
        match record {
            Record::Header(h) => {
                info.profile = h.profile.clone();
                info.library = h.library.clone();
            }
            Record::DataEnd(_) => in_summary = true,
            Record::Schema { header, .. } if !in_summary => {
                schemas.insert(header.id, (header.name.clone(), header.encoding.clone()));
            }
            Record::Channel(c) if !in_summary => {
                let (schema_name, schema_encoding) =
                    schemas.get(&c.schema_id).cloned().unwrap_or_default();
                channels.entry(c.id).or_insert(TopicInfo {
                    topic: c.topic.clone(),
                    schema_name,
                    schema_encoding,
                    message_encoding: c.message_encoding.clone(),
                    message_count: 0,
                });
            }
            Record::Message { header, .. } => {
                info.message_count += 1;
                if let Some(c) = channels.get_mut(&header.channel_id) {
                    c.message_count += 1;
                } else {
                    *orphans.entry(header.channel_id).or_insert(0) += 1;
                }
                let t = header.log_time;
                info.log_time_ns = Some(match info.log_time_ns {
                    Some([a, b]) => [a.min(t), b.max(t)],
                    None => [t, t],
                });
            }
            Record::Chunk { header, .. } => {
                info.chunk_count += 1;
                compressions.insert(header.compression.clone());
            }
            Record::Metadata(m) if !in_summary => {
                info.metadata.insert(m.name.clone(), m.metadata.clone());
            }
            Record::Footer(_) => info.summary_present = in_summary,
            _ => {}
        }
        ControlFlow::Continue(())
    });
    if let Some(e) = end.error {
        if !end.finished && info.message_count == 0 && end.valid_until <= 8 {
            return Err(InfoError::Invalid {
                path: path.to_path_buf(),
                message: e,
            });
        }
        if info.message_count == 0 {
            return Err(InfoError::Invalid {
                path: path.to_path_buf(),
                message: format!("{e}; no message is readable"),
            });
        }
        return Err(InfoError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "{e}; {} messages are readable before byte {} — `recorder repair {}` writes them to a valid file",
                info.message_count,
                end.valid_until,
                path.display()
            ),
        });
    }
    if let Some((id, n)) = orphans.iter().next() {
        return Err(InfoError::Invalid {
            path: path.to_path_buf(),
            message: format!(
                "{n} messages refer to channel id {id}, which has no channel record before them: not a valid MCAP file"
            ),
        });
    }
    for c in channels.values() {
        if !KNOWN_MESSAGE_ENCODINGS.contains(&c.message_encoding.as_str()) {
            info.warnings.push(format!(
                "{}: message encoding `{}` is not a registered MCAP encoding ({}); its messages cannot be decoded",
                c.topic,
                c.message_encoding,
                KNOWN_MESSAGE_ENCODINGS.join(", ")
            ));
        }
        if c.message_count > 0 {
            *info.per_topic_counts.entry(c.topic.clone()).or_insert(0) += c.message_count;
        }
    }
    info.topics = channels.into_values().collect();
    info.compressions = compressions.into_iter().collect();
    if let Some(d) = info.metadata.get("rescue_grasp.drops") {
        info.drops = d
            .iter()
            .filter_map(|(k, v)| v.parse().ok().map(|n| (k.clone(), n)))
            .collect();
    }
    Ok(info)
}
