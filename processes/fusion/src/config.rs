//! The typed `config/fusion.toml`: every key has a default; unknown keys are errors.
//!
//! Parsing is done by the binary with `transport::config::parse_toml` (file, key and line in
//! errors); [`FusionConfig::validate`] checks the ranges the types cannot express and yields
//! the [`MapParams`] the map uses.

use std::path::PathBuf;

use serde::Deserialize;

use crate::engine::SyncParams;
use crate::labels::LabelParams;
use crate::tsdf::MapParams;

/// The whole file.
#[derive(Debug, Clone, Default, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct FusionConfig {
    /// The TSDF.
    pub tsdf: TsdfSection,
    /// The operator's area of interest.
    pub area_of_interest: AoiSection,
    /// The segmented scene model.
    pub labels: LabelParams,
    /// Pairing of depth and label frames.
    pub sync: SyncParams,
    /// Crash safety.
    pub persistence: PersistenceSection,
    /// What is published per frame.
    pub publish: PublishSection,
    /// The request-response services.
    pub requests: RequestSection,
}

/// `[tsdf]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TsdfSection {
    /// Voxel edge, metres.
    pub voxel_size_m: f32,
    /// Truncation distance, metres (at least two voxels).
    pub truncation_m: f32,
    /// Cap of the integration weight (a whole number of frames).
    pub max_weight: f32,
    /// Weight drop-off behind the surface: measurements more than one voxel behind it count
    /// less, down to 0 at the truncation distance.
    pub weight_dropoff: bool,
    /// Depths below this are ignored, metres.
    pub min_depth_m: f32,
    /// Depths above this are ignored, metres.
    pub max_depth_m: f32,
    /// Every n-th pixel along each axis allocates blocks (1 = every pixel).
    pub allocation_stride: usize,
    /// Blocks the map can hold (8208 bytes each in the pool).
    pub block_capacity: usize,
    /// Smallest weight of a voxel used for surfaces, meshes and segment statistics.
    pub surface_min_weight: f32,
    /// Largest TSDF difference across a voxel edge that counts as a surface, metres.
    pub max_crossing_jump_m: f32,
    /// Blocks whose memory is mapped in at start (no page faults while the map grows into
    /// them); capped at `block_capacity`.
    pub preallocate_blocks: usize,
}

impl Default for TsdfSection {
    fn default() -> Self {
        let m = MapParams::default();
        Self {
            voxel_size_m: m.voxel_size_m,
            truncation_m: m.truncation_m,
            max_weight: m.max_weight,
            weight_dropoff: m.weight_dropoff,
            min_depth_m: m.min_depth_m,
            max_depth_m: m.max_depth_m,
            allocation_stride: m.allocation_stride,
            block_capacity: 65536,
            surface_min_weight: m.surface_min_weight,
            max_crossing_jump_m: m.max_crossing_jump_m,
            preallocate_blocks: m.preallocate_blocks,
        }
    }
}

/// `[area_of_interest]`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct AoiSection {
    /// Margin added to the operator's radius, metres.
    pub margin_m: f32,
}

impl Default for AoiSection {
    fn default() -> Self {
        Self {
            margin_m: MapParams::default().aoi_margin_m,
        }
    }
}

/// Where the map lives.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PoolMode {
    /// A file in shared memory (`/dev/shm`), recovered after a crash.
    Shm,
    /// Process memory only (lost with the process).
    Memory,
}

/// When an existing pool file is recovered at start.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RecoverPolicy {
    /// When the supervisor restarts the process (`RG_START_COUNT` > 1); a first start begins
    /// with an empty map.
    Restart,
    /// Always (also on a first start: a map from an earlier run is continued).
    Always,
    /// Never: every start begins with an empty map.
    Never,
}

/// `[persistence]`.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PersistenceSection {
    /// Where the blocks live.
    pub mode: PoolMode,
    /// The pool file; default `/dev/shm/rescue-grasp-fusion-<pipeline name>.pool`.
    pub path: Option<PathBuf>,
    /// When an existing pool is recovered.
    pub recover: RecoverPolicy,
    /// Remove the pool file on an orderly exit (SIGTERM). Off by default: a SIGTERM sent to a
    /// slow but living process would otherwise cost the map.
    pub remove_on_exit: bool,
}

impl Default for PersistenceSection {
    fn default() -> Self {
        Self {
            mode: PoolMode::Shm,
            path: None,
            recover: RecoverPolicy::Restart,
            remove_on_exit: false,
        }
    }
}

/// `[publish]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct PublishSection {
    /// Publish the changed blocks of every frame on `map_blocks`.
    pub blocks: bool,
    /// Publish the segment table on `segments` after every frame.
    pub segments: bool,
}

impl Default for PublishSection {
    fn default() -> Self {
        Self {
            blocks: true,
            segments: true,
        }
    }
}

/// `[requests]`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct RequestSection {
    /// Whether the point and mesh services are offered.
    pub enabled: bool,
    /// Points a response can hold before the shared memory grows (power of two steps).
    pub initial_points: usize,
    /// Triangles a mesh response can hold before the shared memory grows.
    pub initial_triangles: usize,
    /// Largest number of points or triangles of one response (more are cut, status says so).
    pub max_items: usize,
}

impl Default for RequestSection {
    fn default() -> Self {
        Self {
            enabled: true,
            initial_points: 1 << 16,
            initial_triangles: 1 << 16,
            max_items: 1 << 22,
        }
    }
}

/// A value out of range: the dotted key and what was expected.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("key `{key}`: {message}")]
pub struct ConfigIssue {
    /// Dotted key, e.g. `tsdf.voxel_size_m`.
    pub key: String,
    /// What is wrong.
    pub message: String,
}

fn issue(key: &str, message: String) -> ConfigIssue {
    ConfigIssue {
        key: key.into(),
        message,
    }
}

fn positive(key: &str, v: f32) -> Result<(), ConfigIssue> {
    if v.is_finite() && v > 0.0 {
        Ok(())
    } else {
        Err(issue(key, format!("expected a positive number, found {v}")))
    }
}

impl FusionConfig {
    /// Checks ranges and returns the map parameters.
    pub fn validate(&self) -> Result<MapParams, ConfigIssue> {
        let t = &self.tsdf;
        positive("tsdf.voxel_size_m", t.voxel_size_m)?;
        positive("tsdf.truncation_m", t.truncation_m)?;
        if !(t.max_weight.is_finite()
            && t.max_weight >= 1.0
            && t.max_weight.fract() == 0.0
            && t.max_weight <= 65536.0)
        {
            return Err(issue(
                "tsdf.max_weight",
                format!(
                    "expected a whole number of frames in 1..=65536, found {}",
                    t.max_weight
                ),
            ));
        }
        positive("tsdf.max_depth_m", t.max_depth_m)?;
        positive("tsdf.max_crossing_jump_m", t.max_crossing_jump_m)?;
        if t.truncation_m < 2.0 * t.voxel_size_m {
            return Err(issue(
                "tsdf.truncation_m",
                format!(
                    "expected at least two voxels ({} m), found {}",
                    2.0 * t.voxel_size_m,
                    t.truncation_m
                ),
            ));
        }
        if !(t.min_depth_m.is_finite() && t.min_depth_m >= 0.0 && t.min_depth_m < t.max_depth_m) {
            return Err(issue(
                "tsdf.min_depth_m",
                format!(
                    "expected 0 <= min_depth_m < max_depth_m ({}), found {}",
                    t.max_depth_m, t.min_depth_m
                ),
            ));
        }
        if !(1..=16).contains(&t.allocation_stride) {
            return Err(issue(
                "tsdf.allocation_stride",
                format!("expected 1..=16, found {}", t.allocation_stride),
            ));
        }
        if !(1..=1 << 24).contains(&t.block_capacity) {
            return Err(issue(
                "tsdf.block_capacity",
                format!("expected 1..=16777216, found {}", t.block_capacity),
            ));
        }
        if !(t.surface_min_weight.is_finite() && t.surface_min_weight > 0.0) {
            return Err(issue(
                "tsdf.surface_min_weight",
                format!("expected > 0, found {}", t.surface_min_weight),
            ));
        }
        if !(self.area_of_interest.margin_m.is_finite() && self.area_of_interest.margin_m >= 0.0) {
            return Err(issue(
                "area_of_interest.margin_m",
                format!("expected >= 0, found {}", self.area_of_interest.margin_m),
            ));
        }
        self.labels
            .validate()
            .map_err(|(k, m)| issue(&format!("labels.{k}"), m))?;
        if self.sync.depth_cache_frames == 0 || self.sync.pending_labels == 0 {
            return Err(issue(
                "sync.depth_cache_frames",
                "expected at least 1 frame (and pending_labels too)".into(),
            ));
        }
        if self.requests.max_items == 0
            || self.requests.initial_points == 0
            || self.requests.initial_triangles == 0
        {
            return Err(issue(
                "requests.max_items",
                "expected at least 1 (initial sizes too)".into(),
            ));
        }
        Ok(MapParams {
            voxel_size_m: t.voxel_size_m,
            truncation_m: t.truncation_m,
            max_weight: t.max_weight,
            weight_dropoff: t.weight_dropoff,
            min_depth_m: t.min_depth_m,
            max_depth_m: t.max_depth_m,
            allocation_stride: t.allocation_stride,
            aoi_margin_m: self.area_of_interest.margin_m,
            surface_min_weight: t.surface_min_weight,
            max_crossing_jump_m: t.max_crossing_jump_m,
            preallocate_blocks: t.preallocate_blocks.min(t.block_capacity),
            labels: self.labels,
        })
    }

    /// The pool file for pipeline `pipeline_name`.
    pub fn pool_path(&self, pipeline_name: &str) -> PathBuf {
        self.persistence.path.clone().unwrap_or_else(|| {
            PathBuf::from(format!("/dev/shm/rescue-grasp-fusion-{pipeline_name}.pool"))
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_validate_and_ranges_are_checked() {
        let c = FusionConfig::default();
        let p = c.validate().unwrap();
        assert_eq!(p.voxel_size_m, 0.005);
        assert_eq!(
            c.pool_path("rg"),
            PathBuf::from("/dev/shm/rescue-grasp-fusion-rg.pool")
        );
        let mut bad = c.clone();
        bad.tsdf.truncation_m = 0.006;
        assert_eq!(bad.validate().unwrap_err().key, "tsdf.truncation_m");
        let mut bad = c.clone();
        bad.labels.match_min_overlap = 2.0;
        assert_eq!(bad.validate().unwrap_err().key, "labels.match_min_overlap");
        let mut bad = c;
        bad.tsdf.allocation_stride = 0;
        assert!(
            bad.validate()
                .unwrap_err()
                .to_string()
                .contains("allocation_stride")
        );
    }

    #[test]
    fn shipped_config_file_parses() {
        let path = concat!(env!("CARGO_MANIFEST_DIR"), "/../../config/fusion.toml");
        let text = std::fs::read_to_string(path).expect("config/fusion.toml");
        let c: FusionConfig =
            transport::config::parse_toml(&text, std::path::Path::new(path)).expect("keys");
        c.validate().expect("valid");
        assert_eq!(c.tsdf.voxel_size_m, 0.005);
    }
}
