//! Writing a recording: MCAP files with one raw channel per topic (plus Foxglove channels),
//! chunks closed by size and age, rotation by size or duration, drop counts in the metadata.

use std::collections::{BTreeMap, HashMap};
use std::fs::File;
use std::io::BufWriter;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use crate::config::RecorderConfig;
use crate::foxglove_out::FoxMessage;

/// MCAP message encoding of the raw channels: the little-endian bytes of the `#[repr(C)]`
/// struct described by the channel's schema, cut after the last valid element of a trailing
/// fixed-capacity array (missing bytes read as zero).
pub const RAW_MESSAGE_ENCODING: &str = "rescue_grasp.raw";
/// MCAP schema encoding of the raw channels: a JSON document of the struct layout (type name,
/// size, alignment, and per field name, offset, size, unit and type, recursively); see
/// `shared_types::layout`.
pub const LAYOUT_SCHEMA_ENCODING: &str = "rescue_grasp.layout+json";
/// MCAP profile of the recordings.
pub const PROFILE: &str = "rescue_grasp";

/// A topic to record.
#[derive(Debug, Clone)]
pub struct RawChannel {
    /// MCAP topic, `/<key>`.
    pub topic: String,
    /// Topic key in the pipeline file (`health/<name>` for heartbeats).
    pub key: String,
    /// Message type name (the schema name).
    pub type_name: String,
    /// The layout document (the schema data).
    pub layout_json: String,
}

/// A recording that cannot continue.
#[derive(Debug, thiserror::Error)]
pub enum WriteError {
    /// An I/O error on a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The MCAP writer failed.
    #[error("{}: {message}", path.display())]
    Mcap {
        /// The file.
        path: PathBuf,
        /// What failed.
        message: String,
        /// Whether the disk is full.
        disk_full: bool,
    },
}

impl WriteError {
    /// Whether the cause is a full disk (ENOSPC or a quota).
    pub fn is_disk_full(&self) -> bool {
        match self {
            WriteError::Io { source, .. } => is_enospc(source),
            WriteError::Mcap { disk_full, .. } => *disk_full,
        }
    }

    fn mcap(path: &Path, e: mcap::McapError) -> Self {
        // A write that fails inside a record comes back as a binrw error wrapping the I/O
        // error, one that fails in a compression stream or a flush as a plain I/O error.
        let disk_full = match &e {
            mcap::McapError::Io(io) => is_enospc(io),
            mcap::McapError::Parse(b) => {
                matches!(b.root_cause(), binrw::Error::Io(io) if is_enospc(io))
            }
            _ => false,
        };
        // mcap's text for a record writer failure is only "Record parse failed".
        let message = match &e {
            mcap::McapError::Parse(b) => format!("writing a record: {b}"),
            _ => e.to_string(),
        };
        WriteError::Mcap {
            path: path.to_path_buf(),
            message,
            disk_full,
        }
    }
}

fn is_enospc(e: &std::io::Error) -> bool {
    // ENOSPC (28) and EDQUOT (122) on Linux.
    matches!(e.raw_os_error(), Some(28) | Some(122))
        || e.kind() == std::io::ErrorKind::StorageFull
        || e.kind() == std::io::ErrorKind::QuotaExceeded
}

/// Writes one Foxglove message on its derived channel (declared on first use in each file):
/// topic `<raw topic>/<suffix>` of the raw channel it names, or else of `default_channel`.
fn write_fox(
    f: &mut OpenFile,
    channels: &[RawChannel],
    default_channel: Option<usize>,
    header: mcap::records::MessageHeader,
    fox: &FoxMessage,
) -> Result<(), WriteError> {
    let Some(index) = fox
        .channel
        .or(default_channel)
        .filter(|&i| i < channels.len())
    else {
        tracing::debug!("{} message without a raw channel skipped", fox.schema.name);
        return Ok(());
    };
    let key = (index, fox.suffix);
    let id = match f.fox_ids.get(&key) {
        Some(id) => *id,
        None => {
            let schema = f
                .writer
                .add_schema(&fox.schema.name, &fox.schema.encoding, &fox.schema.data)
                .map_err(|e| WriteError::mcap(&f.path, e))?;
            let topic = format!("{}/{}", channels[index].topic, fox.suffix);
            let meta =
                BTreeMap::from([("derived_from".to_string(), channels[index].topic.clone())]);
            let id = f
                .writer
                .add_channel(schema, &topic, &fox.schema.encoding, &meta)
                .map_err(|e| WriteError::mcap(&f.path, e))?;
            f.fox_ids.insert(key, id);
            id
        }
    };
    let header = mcap::records::MessageHeader {
        channel_id: id,
        publish_time: fox.publish_time_ns.unwrap_or(header.publish_time),
        ..header
    };
    f.writer
        .write_to_known_channel(&header, &fox.data)
        .map_err(|e| WriteError::mcap(&f.path, e))
}

struct OpenFile {
    path: PathBuf,
    writer: mcap::Writer<BufWriter<File>>,
    sync: File,
    raw_ids: Vec<u16>,
    fox_ids: HashMap<(usize, &'static str), u16>,
    opened: Instant,
    chunk_started: Option<Instant>,
    messages: u64,
}

/// Per-topic counters of the whole recording (all files).
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ChannelCounts {
    /// Messages written.
    pub written: u64,
    /// Messages lost before they reached the recorder (sequence gaps, overflow).
    pub dropped: u64,
    /// Messages received but not written because recording had stopped (disk full).
    pub not_written: u64,
}

/// A recording in progress: one or more MCAP files in a folder.
pub struct Recording {
    dir: PathBuf,
    prefix: String,
    session: String,
    config: RecorderConfig,
    channels: Vec<RawChannel>,
    counts: Vec<ChannelCounts>,
    file: Option<OpenFile>,
    next_index: u32,
    files: Vec<PathBuf>,
    stopped: Option<String>,
    /// When recording stopped (for the resume attempts).
    stopped_at: Option<Instant>,
    /// Last resume attempt.
    last_resume_try: Option<Instant>,
    /// Times recording resumed after a stop.
    resumed: u32,
    pipeline: String,
}

impl core::fmt::Debug for Recording {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Recording")
            .field("dir", &self.dir)
            .field("files", &self.files)
            .field("stopped", &self.stopped)
            .finish_non_exhaustive()
    }
}

/// `YYYYMMDD-HHMMSS` (UTC) of a UNIX time, for file names.
pub fn utc_stamp(unix_s: u64) -> String {
    let days = (unix_s / 86_400) as i64;
    let secs = unix_s % 86_400;
    // Civil from days (H. Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z.rem_euclid(146_097);
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!(
        "{y:04}{m:02}{d:02}-{:02}{:02}{:02}",
        secs / 3600,
        secs / 60 % 60,
        secs % 60
    )
}

impl Recording {
    /// Starts a recording of `channels` in `dir` (created if needed); the first file is
    /// opened at once so that a bad folder is reported at start.
    pub fn create(
        dir: &Path,
        prefix: &str,
        pipeline: &str,
        config: RecorderConfig,
        channels: Vec<RawChannel>,
    ) -> Result<Self, WriteError> {
        std::fs::create_dir_all(dir).map_err(|source| WriteError::Io {
            path: dir.to_path_buf(),
            source,
        })?;
        let now = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_secs())
            .unwrap_or(0);
        let mut rec = Self {
            dir: dir.to_path_buf(),
            prefix: prefix.to_string(),
            session: utc_stamp(now),
            counts: vec![ChannelCounts::default(); channels.len()],
            channels,
            config,
            file: None,
            next_index: 0,
            files: Vec::new(),
            stopped: None,
            stopped_at: None,
            last_resume_try: None,
            resumed: 0,
            pipeline: pipeline.to_string(),
        };
        rec.open_next()?;
        Ok(rec)
    }

    /// The channels, in the order of the indexes used by [`Recording::write`].
    pub fn channels(&self) -> &[RawChannel] {
        &self.channels
    }

    /// Counters per channel.
    pub fn counts(&self) -> &[ChannelCounts] {
        &self.counts
    }

    /// Files written so far (the current one last).
    pub fn files(&self) -> &[PathBuf] {
        &self.files
    }

    /// Why recording stopped (disk full, I/O error), if it did; messages are then counted as
    /// not written and the process keeps running.
    pub fn stopped(&self) -> Option<&str> {
        self.stopped.as_deref()
    }

    /// Times recording resumed in a new file after it had stopped (`resume_retry_ms`).
    pub fn resumed(&self) -> u32 {
        self.resumed
    }

    /// The file being written.
    pub fn current_file(&self) -> Option<&Path> {
        self.file.as_ref().map(|f| f.path.as_path())
    }

    fn file_path(&self, index: u32) -> PathBuf {
        self.dir
            .join(format!("{}_{}_{index:03}.mcap", self.prefix, self.session))
    }

    fn open_next(&mut self) -> Result<(), WriteError> {
        // A recorder restarted within the same second continues the numbering instead of
        // touching the files of its predecessor.
        while self.file_path(self.next_index).exists() {
            self.next_index += 1;
        }
        let path = self.file_path(self.next_index);
        self.next_index += 1;
        let io = |source| WriteError::Io {
            path: path.clone(),
            source,
        };
        let file = File::create_new(&path).map_err(io)?;
        let sync = file.try_clone().map_err(io)?;
        let mut opts = mcap::WriteOptions::new()
            .profile(PROFILE)
            .library(format!(
                "rescue-grasp recorder {}",
                env!("CARGO_PKG_VERSION")
            ))
            .compression(self.config.compression.to_mcap())
            .chunk_size(Some(self.config.chunk_size_bytes));
        if self.config.compression == crate::config::Compression::Zstd {
            opts = opts.compression_level(self.config.zstd_level);
        }
        let mut writer = opts
            .create(BufWriter::with_capacity(1 << 20, file))
            .map_err(|e| WriteError::mcap(&path, e))?;
        let mut raw_ids = Vec::with_capacity(self.channels.len());
        for ch in &self.channels {
            let schema = writer
                .add_schema(
                    &ch.type_name,
                    LAYOUT_SCHEMA_ENCODING,
                    ch.layout_json.as_bytes(),
                )
                .map_err(|e| WriteError::mcap(&path, e))?;
            let meta = BTreeMap::from([
                ("topic_key".to_string(), ch.key.clone()),
                ("pipeline".to_string(), self.pipeline.clone()),
            ]);
            let id = writer
                .add_channel(schema, &ch.topic, RAW_MESSAGE_ENCODING, &meta)
                .map_err(|e| WriteError::mcap(&path, e))?;
            raw_ids.push(id);
        }
        tracing::info!(file = %path.display(), "recording to a new file");
        self.files.push(path.clone());
        self.file = Some(OpenFile {
            path,
            writer,
            sync,
            raw_ids,
            fox_ids: HashMap::new(),
            opened: Instant::now(),
            chunk_started: None,
            messages: 0,
        });
        Ok(())
    }

    /// Records one received message of channel `index`: its raw wire bytes, and the Foxglove
    /// messages derived from it. `log_time_ns` is the receive time, `publish_time_ns` the
    /// header's capture time, `sequence` the publisher's sequence number (MCAP keeps 32 bits).
    pub fn write(
        &mut self,
        index: usize,
        log_time_ns: u64,
        publish_time_ns: u64,
        sequence: u64,
        wire: &[u8],
        foxglove: &[FoxMessage],
    ) -> Result<(), WriteError> {
        if self.stopped.is_some() {
            self.counts[index].not_written += 1;
            return Ok(());
        }
        let result = self.write_inner(
            index,
            log_time_ns,
            publish_time_ns,
            sequence,
            wire,
            foxglove,
        );
        if let Err(e) = &result {
            self.stop(e);
            self.counts[index].not_written += 1;
        } else {
            self.counts[index].written += 1;
        }
        result
    }

    fn write_inner(
        &mut self,
        index: usize,
        log_time: u64,
        publish_time: u64,
        sequence: u64,
        wire: &[u8],
        foxglove: &[FoxMessage],
    ) -> Result<(), WriteError> {
        let f = self.file.as_mut().expect("a file is open while recording");
        let header = mcap::records::MessageHeader {
            channel_id: f.raw_ids[index],
            sequence: sequence as u32,
            log_time,
            publish_time,
        };
        f.writer
            .write_to_known_channel(&header, wire)
            .map_err(|e| WriteError::mcap(&f.path, e))?;
        for fox in foxglove {
            write_fox(f, &self.channels, Some(index), header, fox)?;
        }
        f.messages += 1;
        f.chunk_started.get_or_insert_with(Instant::now);
        Ok(())
    }

    /// Records Foxglove messages that no received message carries at this moment (the map
    /// cloud emitted on a tick, the state repeated at the start of a new file, the last
    /// cloud at the end). Each must name its raw channel ([`FoxMessage::channel`]); those
    /// that do not are skipped. Their log time is `log_time_ns`, their publish time their
    /// own or else `log_time_ns`. A write error stops the recording like [`Recording::write`].
    pub fn write_derived(
        &mut self,
        log_time_ns: u64,
        foxglove: &[FoxMessage],
    ) -> Result<(), WriteError> {
        if self.stopped.is_some() || foxglove.is_empty() {
            return Ok(());
        }
        let f = self.file.as_mut().expect("a file is open while recording");
        let header = mcap::records::MessageHeader {
            channel_id: 0,
            sequence: 0,
            log_time: log_time_ns,
            publish_time: log_time_ns,
        };
        let mut result = Ok(());
        for fox in foxglove {
            result = write_fox(f, &self.channels, None, header, fox);
            if result.is_err() {
                break;
            }
        }
        match &result {
            Ok(()) => {
                f.chunk_started.get_or_insert_with(Instant::now);
            }
            Err(e) => self.stop(e),
        }
        result
    }

    /// Records that `n` more messages of channel `index` were lost before reaching us.
    pub fn add_dropped(&mut self, index: usize, n: u64) {
        self.counts[index].dropped += n;
    }

    /// Time-driven work: closes a chunk older than `chunk_max_age_ms` (and syncs it to disk),
    /// rotates the file by size or age. Call at least every `chunk_max_age_ms`.
    pub fn tick(&mut self) -> Result<(), WriteError> {
        if self.stopped.is_some() {
            self.try_resume();
            return Ok(());
        }
        let r = self.tick_inner();
        if let Err(e) = &r {
            self.stop(e);
        }
        r
    }

    fn tick_inner(&mut self) -> Result<(), WriteError> {
        let max_age = Duration::from_millis(self.config.chunk_max_age_ms);
        let Some(f) = self.file.as_mut() else {
            return Ok(());
        };
        if f.chunk_started.is_some_and(|t| t.elapsed() >= max_age) {
            f.writer.flush().map_err(|e| WriteError::mcap(&f.path, e))?;
            f.sync.sync_data().map_err(|source| WriteError::Io {
                path: f.path.clone(),
                source,
            })?;
            f.chunk_started = None;
        }
        let size = f.sync.metadata().map(|m| m.len()).unwrap_or(0);
        let too_big = self.config.rotate_max_bytes > 0 && size >= self.config.rotate_max_bytes;
        let too_old = self.config.rotate_max_duration_s > 0
            && f.opened.elapsed() >= Duration::from_secs(self.config.rotate_max_duration_s);
        if (too_big || too_old) && f.messages > 0 {
            self.finish_file()?;
            self.open_next()?;
        }
        Ok(())
    }

    /// While stopped: every `resume_retry_ms`, a new file; recording resumes in it when its
    /// header and schemas could be written and synced (space was freed). A failed attempt
    /// leaves at most an empty or partial file of a few KiB, removed again.
    fn try_resume(&mut self) {
        let retry = self.config.resume_retry_ms;
        if retry == 0 {
            return;
        }
        let since = self.last_resume_try.or(self.stopped_at);
        if since.is_some_and(|t| t.elapsed() < Duration::from_millis(retry)) {
            return;
        }
        self.last_resume_try = Some(Instant::now());
        let attempt = self.open_next().and_then(|()| {
            let f = self.file.as_mut().expect("just opened");
            f.writer.flush().map_err(|e| WriteError::mcap(&f.path, e))?;
            f.sync.sync_data().map_err(|source| WriteError::Io {
                path: f.path.clone(),
                source,
            })
        });
        match attempt {
            Ok(()) => {
                let not_written: u64 = self.counts.iter().map(|c| c.not_written).sum();
                tracing::warn!(
                    file = %self.current_file().map(|p| p.display().to_string()).unwrap_or_default(),
                    not_written,
                    "recording resumed after: {}",
                    self.stopped.as_deref().unwrap_or("?")
                );
                self.stopped = None;
                self.stopped_at = None;
                self.last_resume_try = None;
                self.resumed += 1;
            }
            Err(e) => {
                tracing::debug!("recording still cannot resume: {e}");
                // The attempted file: opened (then dropped here) or only created.
                let path = self.file_path(self.next_index - 1);
                if let Some(f) = self.file.take() {
                    drop(f.writer.into_inner());
                }
                self.files.retain(|p| p != &path);
                let _ = std::fs::remove_file(&path);
            }
        }
    }

    fn stop(&mut self, e: &WriteError) {
        let why = if e.is_disk_full() {
            format!("recording stopped: disk full ({e})")
        } else {
            format!("recording stopped: {e}")
        };
        tracing::error!("{why}");
        self.stopped = Some(why);
        self.stopped_at = Some(Instant::now());
        self.last_resume_try = None;
        // Keep what is on disk readable up to its last complete chunk: drop the open chunk
        // and do not try to write a summary to a failing disk (a plain drop would).
        if let Some(f) = self.file.take() {
            let _ = f.writer.into_inner();
        }
    }

    fn finish_file(&mut self) -> Result<(), WriteError> {
        let Some(mut f) = self.file.take() else {
            return Ok(());
        };
        let drops: BTreeMap<String, String> = self
            .channels
            .iter()
            .zip(&self.counts)
            .map(|(c, n)| (c.topic.clone(), n.dropped.to_string()))
            .collect();
        let info = BTreeMap::from([
            ("pipeline".to_string(), self.pipeline.clone()),
            ("session".to_string(), self.session.clone()),
            ("file_index".to_string(), (self.next_index - 1).to_string()),
        ]);
        let m = |e| WriteError::mcap(&f.path, e);
        f.writer
            .write_metadata(&mcap::records::Metadata {
                name: "rescue_grasp.drops".into(),
                metadata: drops,
            })
            .map_err(m)?;
        f.writer
            .write_metadata(&mcap::records::Metadata {
                name: "rescue_grasp.recording".into(),
                metadata: info,
            })
            .map_err(m)?;
        f.writer.finish().map_err(m)?;
        // Dropping the writer flushes the buffered tail to the file.
        drop(f.writer);
        f.sync.sync_all().map_err(|source| WriteError::Io {
            path: f.path.clone(),
            source,
        })?;
        tracing::info!(file = %f.path.display(), messages = f.messages, "recording file finished");
        Ok(())
    }

    /// Finishes the current file (summary, indexes, drop counts) and returns all files.
    pub fn finish(mut self) -> Result<Vec<PathBuf>, WriteError> {
        if self.stopped.is_none() {
            self.finish_file()?;
        }
        Ok(std::mem::take(&mut self.files))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_full_disk_is_recognised_however_mcap_wraps_it() {
        let enospc = || std::io::Error::from_raw_os_error(28);
        let p = Path::new("x.mcap");
        assert!(WriteError::mcap(p, mcap::McapError::Io(enospc())).is_disk_full());
        // The record writer's error: seen on CI when the disk filled inside a record.
        let parse = mcap::McapError::Parse(binrw::Error::Io(enospc()));
        assert_eq!(parse.to_string(), "Record parse failed");
        let e = WriteError::mcap(p, parse);
        assert!(e.is_disk_full());
        assert!(e.to_string().contains("No space left on device"), "{e}");
        let other = std::io::Error::from_raw_os_error(5); // EIO
        assert!(!WriteError::mcap(p, mcap::McapError::Io(other)).is_disk_full());
        let other = mcap::McapError::Parse(binrw::Error::Io(std::io::Error::from_raw_os_error(5)));
        assert!(!WriteError::mcap(p, other).is_disk_full());
    }
}
