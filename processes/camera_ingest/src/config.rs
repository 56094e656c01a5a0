//! `config/camera_ingest.toml`: the typed config of the camera ingest process.
//!
//! Plain serde structs with defaults; unknown keys are errors. The process parses the file
//! with `transport::config::parse_toml` (errors name the file, key and line) and then calls
//! [`IngestConfig::validate`]. Relative paths are relative to the config file's folder.

use std::collections::BTreeMap;
use std::path::PathBuf;

use serde::Deserialize;
use shared_types::CameraIntrinsics;

use crate::camera::CameraModel;
use crate::files::FolderSpec;
use crate::noise::{NoiseConfig, SensorConfig};
use crate::scene::PoseSpec;

/// The whole file.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IngestConfig {
    /// Where frames come from.
    #[serde(default)]
    pub source: SourceKind,
    /// The simulated camera and the output format.
    #[serde(default)]
    pub camera: CameraSection,
    /// Noise model of the simulated camera.
    #[serde(default)]
    pub noise: NoiseConfig,
    /// The simulated world and arm.
    #[serde(default)]
    pub sim: SimSection,
    /// The folder source; required when `source = "files"`.
    #[serde(default)]
    pub files: Option<FilesSection>,
}

/// `source`: where frames come from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum SourceKind {
    /// Rendered from a scene file at the arm's camera pose.
    #[default]
    Sim,
    /// Read from a folder of depth PNGs.
    Files,
}

/// `[camera]`: the simulated camera's image, rate and output.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CameraSection {
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
    /// Frame rate, Hz.
    pub rate_hz: f64,
    /// `header.frame_id` of the published frames.
    pub frame_id: String,
    /// Nearest valid depth, metres.
    pub min_depth_m: f64,
    /// Farthest valid depth, metres.
    pub max_depth_m: f64,
    /// Metres per depth unit (quantisation step).
    pub depth_scale_m: f64,
}

impl Default for CameraSection {
    fn default() -> Self {
        let c = CameraModel::D435_SIM_640X480;
        let s = SensorConfig::default();
        Self {
            width: c.width,
            height: c.height,
            fx: c.fx,
            fy: c.fy,
            cx: c.cx,
            cy: c.cy,
            rate_hz: 30.0,
            frame_id: "camera_optical".into(),
            min_depth_m: s.min_depth_m,
            max_depth_m: s.max_depth_m,
            depth_scale_m: s.depth_scale_m,
        }
    }
}

impl CameraSection {
    /// The camera model.
    pub fn model(&self) -> CameraModel {
        CameraModel {
            width: self.width,
            height: self.height,
            fx: self.fx,
            fy: self.fy,
            cx: self.cx,
            cy: self.cy,
        }
    }

    /// Range and quantisation.
    pub fn sensor(&self) -> SensorConfig {
        SensorConfig {
            min_depth_m: self.min_depth_m,
            max_depth_m: self.max_depth_m,
            depth_scale_m: self.depth_scale_m,
        }
    }
}

/// `[sim]`: the simulated world and the arm carrying the camera.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SimSection {
    /// The scene file.
    pub scene: PathBuf,
    /// How the camera pose is found.
    pub camera_pose: CameraPoseSource,
    /// The robot config (URDF and hand-eye transform), for `camera_pose = "forward_kinematics"`.
    pub robot: PathBuf,
    /// `package://NAME/` prefixes of the URDF's mesh paths, resolved to these folders.
    pub package_paths: BTreeMap<String, PathBuf>,
    /// Joint positions used until the first `JointState` arrives (rad or m, in the robot
    /// model's joint order); empty: the robot config's home configuration.
    pub initial_joint_positions_rad: Vec<f64>,
    /// Pose of the robot base in the world; default: the scene's `world_from_base`.
    pub world_from_base: Option<PoseSpec>,
    /// The camera pose for `camera_pose = "fixed"` (the fallback without a robot model).
    pub fixed_world_from_camera: Option<PoseSpec>,
    /// Whether ground-truth labels are published on `labels_truth`.
    pub publish_labels: bool,
    /// Whether labels are set to 0 where the depth image has no measurement.
    pub labels_mask_invalid_depth: bool,
}

/// `sim.camera_pose`: where the simulated camera is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum CameraPoseSource {
    /// Forward kinematics of the arm at the latest joint state, times the hand-eye transform.
    #[default]
    ForwardKinematics,
    /// `sim.fixed_world_from_camera`, ignoring the joint state.
    Fixed,
}

impl Default for SimSection {
    fn default() -> Self {
        Self {
            scene: "scenes/clutter.toml".into(),
            camera_pose: CameraPoseSource::default(),
            robot: "robots/rescue_arm.toml".into(),
            package_paths: BTreeMap::new(),
            initial_joint_positions_rad: Vec::new(),
            world_from_base: None,
            fixed_world_from_camera: None,
            publish_labels: true,
            labels_mask_invalid_depth: false,
        }
    }
}

/// `[files]`: a folder of depth PNGs.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FilesSection {
    /// The folder.
    pub dir: PathBuf,
    /// Folder layout preset: `seven_scenes` fills the patterns, intrinsics file and invalid
    /// value of a 7-Scenes sequence where they are not given.
    #[serde(default)]
    pub preset: Option<FolderPreset>,
    /// Depth file pattern with one `*` (default `*.png`; 7-Scenes: `frame-*.depth.png`).
    #[serde(default)]
    pub depth_pattern: Option<String>,
    /// Pose file pattern with one `*` (4x4 row-major `world_from_camera`); none: no poses.
    #[serde(default)]
    pub pose_pattern: Option<String>,
    /// Intrinsics of every frame.
    #[serde(default)]
    pub intrinsics: Option<IntrinsicsSpec>,
    /// Intrinsics file relative to `dir`: 3x3 text matrix or JSON summary.
    #[serde(default)]
    pub intrinsics_file: Option<PathBuf>,
    /// Metres per depth unit of the images.
    #[serde(default = "default_depth_scale")]
    pub depth_scale_m: f64,
    /// Raw values meaning "no measurement" besides 0.
    #[serde(default)]
    pub invalid_values: Option<Vec<u16>>,
    /// Publish rate, Hz.
    #[serde(default = "default_files_rate")]
    pub rate_hz: f64,
    /// Start again at the first frame after the last (false: stop publishing, keep running).
    #[serde(default = "default_true", rename = "loop")]
    pub looping: bool,
    /// Pose published for frames without a pose file; default identity.
    #[serde(default)]
    pub world_from_camera: Option<PoseSpec>,
}

/// `files.preset`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum FolderPreset {
    /// Microsoft 7-Scenes sequence folder.
    SevenScenes,
}

/// `files.intrinsics = { fx, fy, cx, cy }`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct IntrinsicsSpec {
    /// Focal length along x, pixels.
    pub fx: f64,
    /// Focal length along y, pixels.
    pub fy: f64,
    /// Principal point column, pixels.
    pub cx: f64,
    /// Principal point row, pixels.
    pub cy: f64,
}

fn default_depth_scale() -> f64 {
    0.001
}

fn default_files_rate() -> f64 {
    10.0
}

fn default_true() -> bool {
    true
}

impl FilesSection {
    /// The folder description, with `dir` resolved against `base` (the config's folder).
    pub fn folder_spec(&self, base: &std::path::Path) -> FolderSpec {
        let dir = base.join(&self.dir);
        let mut spec = match self.preset {
            Some(FolderPreset::SevenScenes) => FolderSpec::seven_scenes(dir),
            None => FolderSpec::new(dir, "*.png"),
        };
        if let Some(p) = &self.depth_pattern {
            spec.depth_pattern = p.clone();
        }
        if let Some(p) = &self.pose_pattern {
            spec.pose_pattern = Some(p.clone());
        }
        if let Some(k) = &self.intrinsics {
            spec.intrinsics = Some(CameraIntrinsics {
                fx: k.fx,
                fy: k.fy,
                cx: k.cx,
                cy: k.cy,
            });
        }
        if let Some(f) = &self.intrinsics_file {
            spec.intrinsics_file = Some(f.clone());
        }
        if let Some(v) = &self.invalid_values {
            spec.invalid_values = v.clone();
        }
        spec.depth_scale_m = self.depth_scale_m;
        spec
    }
}

impl IngestConfig {
    /// Semantic checks; returns `(key, message)` naming the offending key.
    pub fn validate(&self) -> Result<(), (String, String)> {
        let c = &self.camera;
        self.camera
            .model()
            .validate()
            .map_err(|m| ("camera".to_string(), m))?;
        let rate_ok = |r: f64| r.is_finite() && r > 0.0 && r <= 1000.0;
        if !rate_ok(c.rate_hz) {
            return Err((
                "camera.rate_hz".into(),
                format!("expected a rate in (0, 1000] Hz, found {}", c.rate_hz),
            ));
        }
        if shared_types::FrameId::new(&c.frame_id).is_err() || c.frame_id.is_empty() {
            return Err((
                "camera.frame_id".into(),
                format!(
                    "expected a non-empty name of at most {} bytes",
                    shared_types::FrameId::CAPACITY
                ),
            ));
        }
        if !(c.depth_scale_m.is_finite() && c.depth_scale_m > 0.0) {
            return Err((
                "camera.depth_scale_m".into(),
                format!("expected a positive scale, found {}", c.depth_scale_m),
            ));
        }
        if !(c.min_depth_m.is_finite()
            && c.max_depth_m.is_finite()
            && 0.0 <= c.min_depth_m
            && c.min_depth_m < c.max_depth_m
            && c.max_depth_m / c.depth_scale_m <= f64::from(u16::MAX))
        {
            return Err((
                "camera.max_depth_m".into(),
                format!(
                    "expected 0 <= min_depth_m < max_depth_m <= 65535 * depth_scale_m, found {} and {}",
                    c.min_depth_m, c.max_depth_m
                ),
            ));
        }
        self.noise
            .validate()
            .map_err(|(k, m)| (format!("noise.{k}"), m))?;
        if self.sim.camera_pose == CameraPoseSource::Fixed
            && self.sim.fixed_world_from_camera.is_none()
            && self.source == SourceKind::Sim
        {
            return Err((
                "sim.fixed_world_from_camera".into(),
                "camera_pose = \"fixed\" needs sim.fixed_world_from_camera".into(),
            ));
        }
        if self
            .sim
            .initial_joint_positions_rad
            .iter()
            .any(|v| !v.is_finite())
        {
            return Err((
                "sim.initial_joint_positions_rad".into(),
                "expected finite joint values".into(),
            ));
        }
        match (&self.source, &self.files) {
            (SourceKind::Files, None) => {
                return Err((
                    "files".into(),
                    "source = \"files\" needs a [files] section".into(),
                ));
            }
            (_, Some(f)) => {
                if !rate_ok(f.rate_hz) {
                    return Err((
                        "files.rate_hz".into(),
                        format!("expected a rate in (0, 1000] Hz, found {}", f.rate_hz),
                    ));
                }
                if !(f.depth_scale_m.is_finite() && f.depth_scale_m > 0.0) {
                    return Err((
                        "files.depth_scale_m".into(),
                        format!("expected a positive scale, found {}", f.depth_scale_m),
                    ));
                }
            }
            _ => {}
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_the_d435_sim() {
        let c: IngestConfig = toml::from_str("").unwrap();
        assert_eq!(c.source, SourceKind::Sim);
        assert_eq!(c.camera.model(), CameraModel::D435_SIM_640X480);
        assert_eq!(c.camera.rate_hz, 30.0);
        assert!(c.noise.enabled);
        assert_eq!(c.sim.camera_pose, CameraPoseSource::ForwardKinematics);
        assert!(c.validate().is_ok());
    }

    #[test]
    fn semantic_errors_name_keys() {
        let bad = |text: &str| {
            toml::from_str::<IngestConfig>(text)
                .unwrap()
                .validate()
                .unwrap_err()
                .0
        };
        assert_eq!(bad("[camera]\nrate_hz = 0"), "camera.rate_hz");
        assert_eq!(bad("[noise.dropout]\ndark = 1.5"), "noise.dropout.dark");
        assert_eq!(bad("source = \"files\""), "files");
        assert_eq!(
            bad("[sim]\ncamera_pose = \"fixed\""),
            "sim.fixed_world_from_camera"
        );
        assert_eq!(bad("[camera]\nwidth = 4000"), "camera");
    }

    #[test]
    fn seven_scenes_preset_fills_the_layout() {
        let c: IngestConfig =
            toml::from_str("source = \"files\"\n[files]\ndir = \"seq-01\"\npreset = \"seven_scenes\"\nrate_hz = 5\n")
                .unwrap();
        let spec = c.files.unwrap().folder_spec(std::path::Path::new("/data"));
        assert_eq!(spec.dir, std::path::Path::new("/data/seq-01"));
        assert_eq!(spec.depth_pattern, "frame-*.depth.png");
        assert_eq!(spec.pose_pattern.as_deref(), Some("frame-*.pose.txt"));
        assert_eq!(spec.invalid_values, [u16::MAX]);
    }
}
