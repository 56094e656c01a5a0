//! Reading a recording back for `recorder replay`: the raw channels' messages in file order
//! (= receive order) with their times.

use std::collections::BTreeMap;
use std::ops::ControlFlow;
use std::path::Path;

use mcap::records::Record;

use crate::info::InfoError;
use crate::scan::scan_skipping_damaged_chunks;
use crate::writer::RAW_MESSAGE_ENCODING;

/// A raw channel of a recording.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ReplayChannel {
    /// MCAP topic.
    pub topic: String,
    /// Topic key in the pipeline file.
    pub key: String,
    /// Message type name.
    pub type_name: String,
    /// The channel's id in the file.
    pub id: u16,
}

/// One recorded message.
#[derive(Debug)]
pub struct ReplayMessage<'a> {
    /// Index into the channels returned by [`channels`].
    pub channel: usize,
    /// Receive time when recorded, ns.
    pub log_time_ns: u64,
    /// Capture time, ns.
    pub publish_time_ns: u64,
    /// The wire bytes.
    pub data: &'a [u8],
}

/// The raw channels of the file, and the reason for every channel that cannot be replayed.
/// Declarations in a damaged chunk are taken from the file's summary when it has one.
pub fn channels(map: &[u8], path: &Path) -> Result<(Vec<ReplayChannel>, Vec<String>), InfoError> {
    let mut schemas: BTreeMap<u16, String> = BTreeMap::new();
    let mut found: BTreeMap<u16, ReplayChannel> = BTreeMap::new();
    let mut refused = Vec::new();
    let mut first_damage: Option<String> = None;
    let end = scan_skipping_damaged_chunks(
        map,
        |_, r| {
            match r {
                Record::Schema { header, .. } => {
                    schemas.insert(header.id, header.name.clone());
                }
                Record::Channel(c) if !found.contains_key(&c.id) => {
                    if c.message_encoding != RAW_MESSAGE_ENCODING {
                        if !c.metadata.contains_key("derived_from") {
                            refused.push(format!(
                            "{}: message encoding `{}` (replay republishes only `{RAW_MESSAGE_ENCODING}` channels written by the recorder)",
                            c.topic, c.message_encoding
                        ));
                        }
                    } else if let (Some(key), Some(ty)) =
                        (c.metadata.get("topic_key"), schemas.get(&c.schema_id))
                    {
                        found.insert(
                            c.id,
                            ReplayChannel {
                                topic: c.topic.clone(),
                                key: key.clone(),
                                type_name: ty.clone(),
                                id: c.id,
                            },
                        );
                    } else {
                        refused.push(format!(
                            "{}: raw channel without topic_key metadata or schema",
                            c.topic
                        ));
                    }
                }
                _ => {}
            }
            ControlFlow::Continue(())
        },
        |_, why| {
            first_damage.get_or_insert(why);
        },
    );
    if let Some(e) = end.error.or(first_damage)
        && found.is_empty()
    {
        return Err(InfoError::Invalid {
            path: path.to_path_buf(),
            message: e,
        });
    }
    refused.sort_unstable();
    refused.dedup();
    Ok((found.into_values().collect(), refused))
}

/// Calls `f` for every message of the raw channels `channels` (as returned by [`channels`]),
/// in file order, until it breaks. A chunk whose content is damaged is skipped; returns
/// what was damaged: every skipped chunk, then why reading stopped early (a truncated file).
pub fn for_each_message(
    map: &[u8],
    channels: &[ReplayChannel],
    mut f: impl FnMut(ReplayMessage<'_>) -> ControlFlow<()>,
) -> Vec<String> {
    // Ids from `channels` (their declarations may sit in a damaged chunk), and any
    // declaration met on the way.
    let mut index: BTreeMap<u16, usize> = channels
        .iter()
        .enumerate()
        .map(|(i, c)| (c.id, i))
        .collect();
    let mut damaged = Vec::new();
    let end = scan_skipping_damaged_chunks(
        map,
        |_, r| {
            match r {
                Record::Channel(c) => {
                    if let Some(i) = channels.iter().position(|ch| {
                        ch.topic == c.topic && c.message_encoding == RAW_MESSAGE_ENCODING
                    }) {
                        index.insert(c.id, i);
                    }
                }
                Record::Message { header, data } => {
                    if let Some(&channel) = index.get(&header.channel_id) {
                        return f(ReplayMessage {
                            channel,
                            log_time_ns: header.log_time,
                            publish_time_ns: header.publish_time,
                            data,
                        });
                    }
                }
                Record::DataEnd(_) => return ControlFlow::Break(()),
                _ => {}
            }
            ControlFlow::Continue(())
        },
        |_, why| damaged.push(why),
    );
    damaged.extend(end.error.filter(|_| !end.finished));
    damaged
}
