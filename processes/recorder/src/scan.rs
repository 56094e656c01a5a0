//! A tolerant reader of MCAP files: walks the top-level records and the records inside each
//! chunk, and reports exactly where a damaged or unfinished file stops being readable.
//!
//! Used by `info` (files without a summary), `repair` and `replay`. Framing is checked here
//! (opcode, 8-byte length, body within the file); record bodies are decoded by the `mcap`
//! crate.

use std::ops::ControlFlow;

use mcap::records::Record;

/// Where a scan ended.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct ScanEnd {
    /// Bytes from the start of the file that held complete, decodable records.
    pub valid_until: usize,
    /// Why the scan stopped before the end of a finished file, if it did.
    pub error: Option<String>,
    /// Whether the file ended with the footer and closing magic.
    pub finished: bool,
}

const MAGIC: &[u8] = b"\x89MCAP0\r\n";
/// Largest uncompressed chunk accepted (the recorder writes 4 MiB chunks; other writers a few
/// MiB): a chunk is decompressed as a unit, so its size bounds what one chunk may allocate.
const MAX_CHUNK_UNCOMPRESSED_BYTES: u64 = 256 << 20;
const OP_CHUNK: u8 = 0x06;
const OP_FOOTER: u8 = 0x02;

/// Calls `visit(offset, record)` for every record, in file order; records inside a chunk are
/// visited after the chunk itself (as `Record::Chunk`) with the chunk's offset. A chunk that
/// does not decompress (unfinished, corrupt) ends the scan before it.
pub fn scan(buf: &[u8], visit: impl FnMut(usize, &Record<'_>) -> ControlFlow<()>) -> ScanEnd {
    scan_inner(buf, visit, None)
}

/// As [`scan`], but a chunk whose framing is intact (opcode, length within the file) and
/// whose content is damaged (does not decompress, bad CRC, records that do not decode) is
/// reported to `damaged(offset, why)` and skipped: the scan goes on with the next record.
pub fn scan_skipping_damaged_chunks(
    buf: &[u8],
    visit: impl FnMut(usize, &Record<'_>) -> ControlFlow<()>,
    mut damaged: impl FnMut(usize, String),
) -> ScanEnd {
    scan_inner(buf, visit, Some(&mut damaged))
}

fn scan_inner(
    buf: &[u8],
    mut visit: impl FnMut(usize, &Record<'_>) -> ControlFlow<()>,
    mut damaged: Option<&mut dyn FnMut(usize, String)>,
) -> ScanEnd {
    let stop = |valid_until, error: String| ScanEnd {
        valid_until,
        error: Some(error),
        finished: false,
    };
    if buf.len() < MAGIC.len() || &buf[..MAGIC.len()] != MAGIC {
        return stop(
            0,
            "not an MCAP file (the magic bytes at the start are missing)".into(),
        );
    }
    let mut pos = MAGIC.len();
    loop {
        if pos == buf.len() {
            return stop(
                pos,
                "the file ends without a footer (unfinished recording)".into(),
            );
        }
        if buf.len() - pos < 9 {
            return stop(pos, format!("truncated record header at byte {pos}"));
        }
        let op = buf[pos];
        let len = u64::from_le_bytes(buf[pos + 1..pos + 9].try_into().expect("8 bytes"));
        let body_start = pos + 9;
        if len > (buf.len() - body_start) as u64 {
            return stop(
                pos,
                format!(
                    "record (opcode 0x{op:02x}) at byte {pos} claims {len} bytes but only {} remain (truncated or unclosed)",
                    buf.len() - body_start
                ),
            );
        }
        let body = &buf[body_start..body_start + len as usize];
        if let Err(e) = check_lengths(op, body) {
            return stop(
                pos,
                format!("record (opcode 0x{op:02x}) at byte {pos} does not decode: {e}"),
            );
        }
        let record = match mcap::parse_record(op, body) {
            Ok(r) => r,
            Err(e) => {
                return stop(
                    pos,
                    format!("record (opcode 0x{op:02x}) at byte {pos} does not decode: {e}"),
                );
            }
        };
        if op == OP_CHUNK {
            // Decode the whole chunk first, so that a damaged chunk is rejected as a unit.
            let Record::Chunk { header, .. } = &record else {
                unreachable!("opcode 0x06 is a chunk")
            };
            let decoded = if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED_BYTES {
                Err(format!(
                    "chunk at byte {pos} claims {} uncompressed bytes, more than the {MAX_CHUNK_UNCOMPRESSED_BYTES} a chunk may hold",
                    header.uncompressed_size
                ))
            } else {
                chunk_records(&buf[pos..body_start + len as usize], header)
                    .map_err(|e| format!("chunk at byte {pos} does not decompress: {e}"))
            };
            let inner = match (decoded, damaged.as_mut()) {
                (Ok(v), _) => v,
                (Err(e), Some(report)) => {
                    report(pos, e);
                    pos = body_start + len as usize;
                    continue;
                }
                (Err(e), None) => return stop(pos, e),
            };
            if visit(pos, &record).is_break() {
                return ScanEnd {
                    valid_until: body_start + len as usize,
                    error: None,
                    finished: false,
                };
            }
            for r in &inner {
                if visit(pos, r).is_break() {
                    return ScanEnd {
                        valid_until: body_start + len as usize,
                        error: None,
                        finished: false,
                    };
                }
            }
        } else if visit(pos, &record).is_break() {
            return ScanEnd {
                valid_until: body_start + len as usize,
                error: None,
                finished: false,
            };
        }
        pos = body_start + len as usize;
        if op == OP_FOOTER {
            let finished = buf.len() - pos == MAGIC.len() && &buf[pos..] == MAGIC;
            return ScanEnd {
                valid_until: pos,
                error: (!finished)
                    .then(|| "the footer is not followed by the closing magic".to_string()),
                finished,
            };
        }
    }
}

/// The records inside one chunk record (`record`: opcode, length and body, as in the file).
///
/// `mcap::read::ChunkReader` bounds neither a record length inside a compressed chunk nor the
/// buffer it reserves for it (fuzzing: a 96-byte file asked for 1 TiB and aborted), so the
/// chunk is read with the crate's sans-io reader, whose record length limit is the chunk's
/// declared size: no record of a valid chunk is larger.
fn chunk_records(
    record: &[u8],
    header: &mcap::records::ChunkHeader,
) -> Result<Vec<Record<'static>>, String> {
    use mcap::sans_io::{LinearReadEvent, LinearReader, LinearReaderOptions};
    let limit = usize::try_from(header.uncompressed_size)
        .unwrap_or(usize::MAX)
        .max(record.len());
    let mut reader = LinearReader::new_with_options(
        LinearReaderOptions::default()
            .with_skip_start_magic(true)
            .with_skip_end_magic(true)
            .with_validate_chunk_crcs(true)
            .with_record_length_limit(limit),
    );
    // Bytes after the chunk's records (padding) are dropped: the reader would otherwise take
    // them for the rest of a record that claims more than the chunk holds, and underflow its
    // remaining-bytes count (fuzzing: a panic in mcap's `linear_reader.rs`).
    let records_end =
        (9 + 40 + header.compression.len() as u64).saturating_add(header.compressed_size);
    let trimmed;
    let mut rest = record;
    if (record.len() as u64) > records_end {
        let mut t = record[..records_end as usize].to_vec();
        t[1..9].copy_from_slice(&(records_end - 9).to_le_bytes());
        trimmed = t;
        rest = &trimmed;
    }
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event.map_err(|e| e.to_string())? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { data, opcode } => {
                check_lengths(opcode, data)?;
                out.push(
                    mcap::parse_record(opcode, data)
                        .map_err(|e| e.to_string())?
                        .into_owned(),
                );
            }
        }
    }
    Ok(out)
}

/// Checks that every length-prefixed field (string, byte array, map) of an MCAP record body
/// lies within the body. `mcap::parse_record` (0.26, through binrw) reserves what a string's
/// length prefix claims, up to 4 GiB, before reading it (fuzzing: a 29 KB file asked for
/// 2.6 GB); fixed-size fields and trailing bytes (fields added by later MCAP versions) are
/// not checked here.
fn check_lengths(op: u8, body: &[u8]) -> Result<(), String> {
    struct Fields<'a> {
        body: &'a [u8],
        pos: usize,
    }
    impl<'a> Fields<'a> {
        fn take(&mut self, n: u64) -> Result<&'a [u8], String> {
            let start = self.pos;
            let end = usize::try_from(n)
                .ok()
                .and_then(|n| start.checked_add(n))
                .filter(|&end| end <= self.body.len())
                .ok_or_else(|| {
                    format!(
                        "a field of {n} bytes at byte {start} of the record runs past its end ({} bytes)",
                        self.body.len()
                    )
                })?;
            self.pos = end;
            Ok(&self.body[start..end])
        }
        fn len32(&mut self) -> Result<u64, String> {
            let b = self.take(4)?;
            Ok(u64::from(u32::from_le_bytes(
                b.try_into().expect("4 bytes"),
            )))
        }
        fn len64(&mut self) -> Result<u64, String> {
            let b = self.take(8)?;
            Ok(u64::from_le_bytes(b.try_into().expect("8 bytes")))
        }
        /// A string, `uint32`-length bytes or a map of fixed-size entries.
        fn prefixed32(&mut self) -> Result<&'a [u8], String> {
            let n = self.len32()?;
            self.take(n)
        }
        /// A `Map<String, String>`: the entries' strings must lie within the map.
        fn string_map(&mut self) -> Result<(), String> {
            let mut map = Fields {
                body: self.prefixed32()?,
                pos: 0,
            };
            while map.pos < map.body.len() {
                map.prefixed32()?;
                map.prefixed32()?;
            }
            Ok(())
        }
    }
    let mut f = Fields { body, pos: 0 };
    match op {
        // Header: profile, library.
        0x01 => {
            f.prefixed32()?;
            f.prefixed32()?;
        }
        // Schema: id, name, encoding, data.
        0x03 => {
            f.take(2)?;
            f.prefixed32()?;
            f.prefixed32()?;
            f.prefixed32()?;
        }
        // Channel: id, schema id, topic, message encoding, metadata.
        0x04 => {
            f.take(4)?;
            f.prefixed32()?;
            f.prefixed32()?;
            f.string_map()?;
        }
        // Chunk: times, uncompressed size and CRC, compression, records.
        0x06 => {
            f.take(28)?;
            f.prefixed32()?;
            let n = f.len64()?;
            f.take(n)?;
        }
        // Message index: channel id, (time, offset) array.
        0x07 => {
            f.take(2)?;
            f.prefixed32()?;
        }
        // Chunk index: times, offset, length, message index offsets, index length, compression.
        0x08 => {
            f.take(32)?;
            f.prefixed32()?;
            f.take(8)?;
            f.prefixed32()?;
        }
        // Attachment: times, name, media type, data.
        0x09 => {
            f.take(16)?;
            f.prefixed32()?;
            f.prefixed32()?;
            let n = f.len64()?;
            f.take(n)?;
        }
        // Attachment index: offset, length, times, size, name, media type.
        0x0A => {
            f.take(40)?;
            f.prefixed32()?;
            f.prefixed32()?;
        }
        // Statistics: counts, times, per-channel message counts.
        0x0B => {
            f.take(42)?;
            f.prefixed32()?;
        }
        // Metadata: name, map.
        0x0C => {
            f.prefixed32()?;
            f.string_map()?;
        }
        // Metadata index: offset, length, name.
        0x0D => {
            f.take(16)?;
            f.prefixed32()?;
        }
        // Footer, Message, Summary offset, Data end, unknown opcodes: no length prefix that
        // the crate allocates from.
        _ => {}
    }
    Ok(())
}
