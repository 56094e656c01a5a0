//! Helpers shared by the fuzz targets: a scratch folder for the parsers that read files.
//!
//! Parsers that only take a path (PNG readers, folder readers, MCAP info/repair) get the
//! fuzz input written to a file in a per-process scratch folder: under `$RG_FUZZ_SCRATCH`
//! when set (`.ci/fuzz-smoke` and `fuzz/run-long` point it at a folder of their own under
//! `/dev/shm` and remove that folder when they end), else under `/dev/shm` when it exists, so
//! that no input touches the disk.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

/// The per-process scratch folder. libFuzzer ends the process with `exit`, which drops no
/// static, so the folder outlives the process: whoever runs the targets removes
/// `$RG_FUZZ_SCRATCH`.
pub fn scratch() -> &'static Path {
    static DIR: OnceLock<tempfile::TempDir> = OnceLock::new();
    DIR.get_or_init(|| {
        let parent = std::env::var_os("RG_FUZZ_SCRATCH")
            .map(PathBuf::from)
            .unwrap_or_else(|| PathBuf::from("/dev/shm"));
        tempfile::Builder::new()
            .prefix("rg-fuzz-")
            .tempdir_in(&parent)
            .or_else(|_| tempfile::tempdir())
            .expect("a scratch folder")
    })
    .path()
}

/// A fresh, empty sub-folder `name` of the scratch folder.
pub fn fresh_dir(name: &str) -> PathBuf {
    let dir = scratch().join(name);
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("create a scratch sub-folder");
    dir
}

/// Writes `bytes` to `dir/name` and returns the path.
pub fn write(dir: &Path, name: &str, bytes: &[u8]) -> PathBuf {
    let path = dir.join(name);
    std::fs::write(&path, bytes).expect("write a scratch file");
    path
}

/// Splits `data` at the first NUL byte (the second part is empty without one).
pub fn split_nul(data: &[u8]) -> (&[u8], &[u8]) {
    match data.iter().position(|&b| b == 0) {
        Some(i) => (&data[..i], &data[i + 1..]),
        None => (data, &[]),
    }
}

/// A copy of `data` with the CRC of every complete PNG chunk recomputed (the data is returned
/// unchanged after the first chunk that does not fit). Lets the fuzzer mutate chunk contents
/// (image size, bit depth, colour type) without tripping the decoder's CRC check.
pub fn fix_png_crcs(data: &[u8]) -> Vec<u8> {
    const SIGNATURE: &[u8] = b"\x89PNG\r\n\x1a\n";
    let mut out = data.to_vec();
    if !out.starts_with(SIGNATURE) {
        return out;
    }
    let mut pos = SIGNATURE.len();
    while pos + 12 <= out.len() {
        let len = u32::from_be_bytes(out[pos..pos + 4].try_into().expect("4 bytes")) as usize;
        let Some(end) = (pos + 8).checked_add(len).filter(|&e| e + 4 <= out.len()) else {
            break;
        };
        let crc = crc32fast::hash(&out[pos + 4..end]);
        out[end..end + 4].copy_from_slice(&crc.to_be_bytes());
        pos = end + 4;
    }
    out
}
