//! The recorder's own config (`config/recorder.toml`).

use serde::Deserialize;

/// Chunk compression of the MCAP files.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Compression {
    /// zstd (the default: good ratio at well over the rate of a depth stream).
    Zstd,
    /// lz4 (faster, larger files).
    Lz4,
    /// Uncompressed chunks.
    None,
}

impl Compression {
    /// As the mcap crate's option.
    pub fn to_mcap(self) -> Option<mcap::Compression> {
        match self {
            Compression::Zstd => Some(mcap::Compression::Zstd),
            Compression::Lz4 => Some(mcap::Compression::Lz4),
            Compression::None => None,
        }
    }
}

/// How the recorder writes.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RecorderConfig {
    /// Chunk compression.
    pub compression: Compression,
    /// zstd level (1 fastest .. 19); ignored for lz4 and none.
    pub zstd_level: u32,
    /// Target uncompressed chunk size, bytes. A chunk is closed when it reaches this size.
    pub chunk_size_bytes: u64,
    /// A chunk is also closed when it is this old, milliseconds: after SIGKILL or power loss
    /// at most this much data is lost (the file reads up to its last complete chunk).
    pub chunk_max_age_ms: u64,
    /// Start a new file when the current one exceeds this many bytes (0: never).
    pub rotate_max_bytes: u64,
    /// Start a new file when the current one is older than this, seconds (0: never).
    pub rotate_max_duration_s: u64,
    /// File name prefix; default: the pipeline's name.
    pub file_prefix: Option<String>,
    /// Topic keys to record; empty: every topic of the pipeline file.
    pub topics: Vec<String>,
    /// Topic keys never recorded.
    pub exclude: Vec<String>,
    /// Record the heartbeats (`health/<process>`) of every process too.
    pub health: bool,
    /// Also write Foxglove well-known schemas next to the raw channels (images, transforms,
    /// calibration, the map cloud, segment boxes, grasp glyphs and the chosen grasp; see
    /// [`crate::foxglove_out`]), so that the file opens in Foxglove with images and a 3D view.
    pub foxglove: bool,
    /// Map point clouds (`/<map topic>/points`, `foxglove.PointCloud` of every surface voxel
    /// of the accumulated map) at most this many per second, plus a last one when the
    /// recording ends; 0: none (the recorder then keeps no map). A full map costs 20 bytes per
    /// surface voxel per cloud.
    pub map_cloud_hz: f64,
    /// Robot model config (`config/robots/<robot>.toml`) for the link transforms derived from
    /// joint states; relative paths are relative to the working folder; `None`: no link poses.
    pub robot: Option<std::path::PathBuf>,
    /// After recording stopped on a write error (a full disk), try a new file this often,
    /// milliseconds, and resume recording when it can be written (0: stay stopped).
    pub resume_retry_ms: u64,
}

impl Default for RecorderConfig {
    fn default() -> Self {
        Self {
            compression: Compression::Zstd,
            zstd_level: 1,
            chunk_size_bytes: 4 * 1024 * 1024,
            chunk_max_age_ms: 1000,
            rotate_max_bytes: 2 * 1024 * 1024 * 1024,
            rotate_max_duration_s: 0,
            file_prefix: None,
            topics: Vec::new(),
            exclude: Vec::new(),
            health: true,
            foxglove: true,
            map_cloud_hz: 1.0,
            robot: None,
            resume_retry_ms: 2000,
        }
    }
}
