//! `recorder repair`: turns an unfinished or damaged recording (killed recorder, power loss,
//! corrupted blocks) into a valid, indexed MCAP file holding every complete, intact chunk of
//! the original. A chunk whose content is damaged is skipped and the chunks after it are
//! kept; declarations lost with it are taken from the file's summary when it has one.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::ops::ControlFlow;
use std::path::{Path, PathBuf};

use mcap::records::Record;
use serde::Serialize;

use crate::info::InfoError;
use crate::scan::{scan, scan_skipping_damaged_chunks};

/// What a repair recovered.
#[derive(Debug, Clone, Serialize)]
pub struct RepairReport {
    /// The damaged file.
    pub input: PathBuf,
    /// The repaired file.
    pub output: PathBuf,
    /// Messages recovered.
    pub messages: u64,
    /// Channels recovered.
    pub channels: u64,
    /// Bytes of the input that held complete records.
    pub valid_bytes: u64,
    /// Bytes of the input dropped (the incomplete tail).
    pub discarded_bytes: u64,
    /// Why the input's readable part ended (`None` if it was already complete).
    pub stopped_because: Option<String>,
    /// Chunks skipped because their content is damaged (offset and why); the chunks
    /// after them are recovered.
    pub damaged_chunks: Vec<String>,
    /// Messages dropped because no schema/channel declaration of theirs survived.
    pub messages_without_channel: u64,
}

/// Reads `input` up to its last complete record and writes everything readable to `output`
/// (which must not exist) as a finished, indexed file, compressed with `compression`.
pub fn repair(
    input: &Path,
    output: &Path,
    compression: Option<mcap::Compression>,
) -> Result<RepairReport, InfoError> {
    let io_in = |source| InfoError::Io {
        path: input.to_path_buf(),
        source,
    };
    let io_out = |source| InfoError::Io {
        path: output.to_path_buf(),
        source,
    };
    let bad_out = |e: mcap::McapError| InfoError::Invalid {
        path: output.to_path_buf(),
        message: e.to_string(),
    };
    let file = File::open(input).map_err(io_in)?;
    // SAFETY: read-only mapping of a file nobody writes to any more.
    let map = unsafe { memmap2::Mmap::map(&file) }.map_err(io_in)?;
    let out = File::create_new(output).map_err(io_out)?;
    let mut profile = String::new();
    // First pass for the header (profile, library) so that the output keeps them.
    let _ = scan(&map, |_, r| {
        if let Record::Header(h) = r {
            profile = h.profile.clone();
        }
        ControlFlow::Break(())
    });
    let mut writer = mcap::WriteOptions::new()
        .profile(profile)
        .library(format!(
            "rescue-grasp recorder {} (repair)",
            env!("CARGO_PKG_VERSION")
        ))
        .compression(compression)
        .create(BufWriter::new(out))
        .map_err(bad_out)?;
    // Pass 1: every schema and channel the file declares, in its chunks or in its summary
    // (a finished file repeats them there), so that messages whose declarations were in a
    // damaged chunk are still recovered.
    let mut schemas: BTreeMap<u16, (String, String, Vec<u8>)> = BTreeMap::new();
    let mut channels: BTreeMap<u16, mcap::records::Channel> = BTreeMap::new();
    let _ = scan_skipping_damaged_chunks(
        &map,
        |_, record| {
            match record {
                Record::Schema { header, data } => {
                    schemas.entry(header.id).or_insert_with(|| {
                        (header.name.clone(), header.encoding.clone(), data.to_vec())
                    });
                }
                Record::Channel(c) => {
                    channels.entry(c.id).or_insert_with(|| c.clone());
                }
                _ => {}
            }
            ControlFlow::Continue(())
        },
        |_, _| {},
    );
    // Pass 2: the messages, metadata and attachments of every readable chunk.
    let mut written_schemas: BTreeMap<u16, u16> = BTreeMap::new();
    let mut channel_ids: BTreeMap<u16, u16> = BTreeMap::new();
    let mut messages = 0u64;
    let mut in_summary = false;
    let mut failure: Option<mcap::McapError> = None;
    let mut damaged: Vec<String> = Vec::new();
    let mut unknown_channel = 0u64;
    let end = scan_skipping_damaged_chunks(
        &map,
        |_, record| {
            let r: Result<(), mcap::McapError> = (|| {
                match record {
                    Record::DataEnd(_) => in_summary = true,
                    Record::Message { header, data } => {
                        let id = match channel_ids.get(&header.channel_id) {
                            Some(id) => Some(*id),
                            None => match channels.get(&header.channel_id) {
                                Some(c) => {
                                    let schema_id = match schemas.get(&c.schema_id) {
                                        Some((name, enc, data)) => {
                                            match written_schemas.get(&c.schema_id) {
                                                Some(id) => *id,
                                                None => {
                                                    let id = writer.add_schema(name, enc, data)?;
                                                    written_schemas.insert(c.schema_id, id);
                                                    id
                                                }
                                            }
                                        }
                                        None => 0,
                                    };
                                    let id = writer.add_channel(
                                        schema_id,
                                        &c.topic,
                                        &c.message_encoding,
                                        &c.metadata,
                                    )?;
                                    channel_ids.insert(c.id, id);
                                    Some(id)
                                }
                                None => None,
                            },
                        };
                        match id {
                            Some(id) => {
                                let h = mcap::records::MessageHeader {
                                    channel_id: id,
                                    ..*header
                                };
                                writer.write_to_known_channel(&h, data)?;
                                messages += 1;
                            }
                            None => unknown_channel += 1,
                        }
                    }
                    Record::Metadata(m) if !in_summary => writer.write_metadata(m)?,
                    Record::Attachment { header, data, .. } if !in_summary => {
                        writer.attach(&mcap::Attachment {
                            log_time: header.log_time,
                            create_time: header.create_time,
                            name: header.name.clone(),
                            media_type: header.media_type.clone(),
                            data: std::borrow::Cow::Borrowed(data),
                        })?;
                    }
                    _ => {}
                }
                Ok(())
            })();
            match r {
                Ok(()) => ControlFlow::Continue(()),
                Err(e) => {
                    failure = Some(e);
                    ControlFlow::Break(())
                }
            }
        },
        |_, why| damaged.push(why),
    );
    if let Some(e) = failure {
        return Err(bad_out(e));
    }
    if end.valid_until <= 8 && messages == 0 && end.error.is_some() {
        let _ = std::fs::remove_file(output);
        return Err(InfoError::Invalid {
            path: input.to_path_buf(),
            message: format!("nothing recoverable: {}", end.error.unwrap_or_default()),
        });
    }
    writer.finish().map_err(bad_out)?;
    drop(writer);
    Ok(RepairReport {
        input: input.to_path_buf(),
        output: output.to_path_buf(),
        messages,
        channels: channel_ids.len() as u64,
        valid_bytes: end.valid_until as u64,
        discarded_bytes: (map.len() - end.valid_until) as u64,
        stopped_because: end.error,
        damaged_chunks: damaged,
        messages_without_channel: unknown_channel,
    })
}
