//! Inputs found by `fuzz/` (target `mcap`), kept as tests of the read paths.

use std::ops::ControlFlow;

fn record(op: u8, body: &[u8]) -> Vec<u8> {
    let mut out = vec![op];
    out.extend_from_slice(&(body.len() as u64).to_le_bytes());
    out.extend_from_slice(body);
    out
}

fn string(s: &[u8]) -> Vec<u8> {
    let mut out = (s.len() as u32).to_le_bytes().to_vec();
    out.extend_from_slice(s);
    out
}

/// A file holding a header and one chunk of `compression` with `uncompressed_size` and the
/// (compressed) `data`.
fn file_with_chunk(compression: &[u8], uncompressed_size: u64, data: &[u8]) -> Vec<u8> {
    let mut chunk = Vec::new();
    chunk.extend_from_slice(&0u64.to_le_bytes()); // message start time
    chunk.extend_from_slice(&0u64.to_le_bytes()); // message end time
    chunk.extend_from_slice(&uncompressed_size.to_le_bytes());
    chunk.extend_from_slice(&0u32.to_le_bytes()); // no CRC
    chunk.extend_from_slice(&string(compression));
    chunk.extend_from_slice(&(data.len() as u64).to_le_bytes());
    chunk.extend_from_slice(data);
    let mut file = b"\x89MCAP0\r\n".to_vec();
    file.extend_from_slice(&record(0x01, &[string(b""), string(b"")].concat()));
    file.extend_from_slice(&record(0x06, &chunk));
    file
}

/// A zstd frame holding `content` in one raw (stored) block.
fn zstd_raw_frame(content: &[u8]) -> Vec<u8> {
    let mut out = vec![0x28, 0xb5, 0x2f, 0xfd, 0x00, 0x00];
    let block_header = 1 | ((content.len() as u32) << 3); // last block, raw
    out.extend_from_slice(&block_header.to_le_bytes()[..3]);
    out.extend_from_slice(content);
    out
}

fn scan_error(file: &[u8]) -> String {
    let end = recorder::scan::scan(file, |_, _| ControlFlow::Continue(()));
    end.error.expect("the scan reports an error")
}

/// A record inside a zstd chunk claimed 1 TiB: `mcap::read::ChunkReader` reserved it up front
/// and the process aborted (96-byte input).
#[test]
fn record_length_inside_a_compressed_chunk_is_bounded() {
    let mut inner = vec![0x05];
    inner.extend_from_slice(&(1u64 << 40).to_le_bytes());
    let file = file_with_chunk(b"zstd", inner.len() as u64, &zstd_raw_frame(&inner));
    assert_eq!(file.len(), 96);
    let e = scan_error(&file);
    assert!(e.contains("does not decompress"), "{e}");
    // The same chunk with a well-formed record inside still reads.
    let mut ok = vec![0x0F]; // DataEnd
    ok.extend_from_slice(&4u64.to_le_bytes());
    ok.extend_from_slice(&0u32.to_le_bytes());
    let file = file_with_chunk(b"zstd", ok.len() as u64, &zstd_raw_frame(&ok));
    let mut records = 0;
    let end = recorder::scan::scan(&file, |_, _| {
        records += 1;
        ControlFlow::Continue(())
    });
    assert_eq!(records, 3, "header, chunk and the record inside: {end:?}");
}

#[test]
fn absurd_chunk_size_is_an_error_not_an_allocation() {
    let file = file_with_chunk(b"zstd", 1 << 40, &zstd_raw_frame(&[0; 9]));
    let e = scan_error(&file);
    assert!(e.contains("claims 1099511627776 uncompressed bytes"), "{e}");
}

/// A 22-byte Header record whose profile string claimed 2.6 GB: `mcap::parse_record` reserved
/// it before reading (out of memory under the fuzzer; an abort where such a reservation fails).
#[test]
fn string_length_beyond_the_record_is_an_error_not_a_reservation() {
    let mut header = 2_602_672_894u32.to_le_bytes().to_vec();
    header.extend_from_slice(&[0; 18]);
    let mut file = b"\x89MCAP0\r\n".to_vec();
    file.extend_from_slice(&record(0x01, &header));
    let e = scan_error(&file);
    assert!(e.contains("runs past its end"), "{e}");
    // The same inside a chunk: a Metadata record with an overlong map.
    let mut metadata = string(b"name");
    metadata.extend_from_slice(&u32::MAX.to_le_bytes());
    let inner = record(0x0C, &metadata);
    let file = file_with_chunk(b"", inner.len() as u64, &inner);
    let e = scan_error(&file);
    assert!(e.contains("runs past its end"), "{e}");
}

/// An uncompressed chunk whose last record claims more bytes than the chunk's records hold,
/// followed by padding: mcap's reader took the padding for the record's rest and underflowed
/// its remaining-bytes count (a panic with overflow checks, garbage records without).
#[test]
fn record_running_into_the_chunk_padding_is_an_error() {
    let mut records = vec![0x0F]; // DataEnd claiming 20 bytes, 4 present
    records.extend_from_slice(&20u64.to_le_bytes());
    records.extend_from_slice(&[0; 4]);
    let mut file = file_with_chunk(b"", records.len() as u64, &records);
    // Append 30 bytes of padding inside the chunk record and fix its length.
    file.extend_from_slice(&[0; 30]);
    let chunk_at = 8 + 9 + 8; // magic, header record (two empty strings)
    let len = u64::from_le_bytes(file[chunk_at + 1..chunk_at + 9].try_into().unwrap());
    file[chunk_at + 1..chunk_at + 9].copy_from_slice(&(len + 30).to_le_bytes());
    let e = scan_error(&file);
    assert!(e.contains("does not decompress"), "{e}");
}
