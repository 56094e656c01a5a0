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
pub fn scan(buf: &[u8], mut visit: impl FnMut(usize, &Record<'_>) -> ControlFlow<()>) -> ScanEnd {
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
            if header.uncompressed_size > MAX_CHUNK_UNCOMPRESSED_BYTES {
                return stop(
                    pos,
                    format!(
                        "chunk at byte {pos} claims {} uncompressed bytes, more than the {MAX_CHUNK_UNCOMPRESSED_BYTES} a chunk may hold",
                        header.uncompressed_size
                    ),
                );
            }
            let inner = match chunk_records(&buf[pos..body_start + len as usize], header) {
                Ok(v) => v,
                Err(e) => {
                    return stop(pos, format!("chunk at byte {pos} does not decompress: {e}"));
                }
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
) -> Result<Vec<Record<'static>>, mcap::McapError> {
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
    let mut rest = record;
    let mut out = Vec::new();
    while let Some(event) = reader.next_event() {
        match event? {
            LinearReadEvent::ReadRequest(need) => {
                let n = need.min(rest.len());
                reader.insert(n).copy_from_slice(&rest[..n]);
                reader.notify_read(n);
                rest = &rest[n..];
            }
            LinearReadEvent::Record { data, opcode } => {
                out.push(mcap::parse_record(opcode, data)?.into_owned());
            }
        }
    }
    Ok(out)
}
