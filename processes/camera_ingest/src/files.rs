//! Folders of recorded depth images: 16-bit PNGs with intrinsics and optional poses.
//!
//! Two layouts are covered by one description ([`FolderSpec`]):
//!
//! - **pattern folders** such as the OSD images (`learn0_depth_mm.png`, …) with the
//!   intrinsics given explicitly or in a JSON summary (`{"learn0": {"fx": …, "fy": …, "cx": …,
//!   "cy": …}, …}` or one top-level `{"fx": …}` object);
//! - **7-Scenes folders** ([`FolderSpec::seven_scenes`]): `frame-XXXXXX.depth.png` (millimetres,
//!   65535 = invalid), `frame-XXXXXX.pose.txt` (4x4 camera-to-world, row-major) and
//!   `camera-intrinsics.txt` (3x3 K).
//!
//! A depth file pattern has one `*`; the text it matches names the frame, and the pose
//! pattern's `*` is replaced by it to find the frame's pose file. Frames are ordered by name
//! with digit runs compared as numbers (`frame-2` before `frame-10`). Everything that can be
//! checked without decoding pixels (PNG headers, intrinsics, poses) is checked when the
//! folder is opened, so that bad input fails at start-up with the file named.

use std::path::{Path, PathBuf};

use nalgebra::Isometry3;
use shared_types::CameraIntrinsics;

use crate::camera::isometry_from_matrix;
use crate::png_io::{self, PngError};

/// How to read a folder of depth images.
#[derive(Debug, Clone, PartialEq)]
pub struct FolderSpec {
    /// The folder.
    pub dir: PathBuf,
    /// File name pattern of the depth images with one `*`, e.g. `*_depth_mm.png`.
    pub depth_pattern: String,
    /// File name pattern of the pose files (`*` = the frame's name), e.g. `frame-*.pose.txt`;
    /// each holds a 4x4 row-major `world_from_camera`. `None`: frames have no pose.
    pub pose_pattern: Option<String>,
    /// Intrinsics of every frame; takes precedence over `intrinsics_file`.
    pub intrinsics: Option<CameraIntrinsics>,
    /// Intrinsics file, relative to `dir` unless absolute: a 3x3 matrix in text (`.txt`,
    /// 7-Scenes `camera-intrinsics.txt`) or a JSON summary (`.json`, see the module docs).
    /// `None` and no `intrinsics`: `camera-intrinsics.txt` in `dir` if it exists.
    pub intrinsics_file: Option<PathBuf>,
    /// Metres per depth unit of the images.
    pub depth_scale_m: f64,
    /// Raw values that mean "no measurement" besides 0 (7-Scenes: 65535).
    pub invalid_values: Vec<u16>,
}

impl FolderSpec {
    /// A pattern folder with millimetre depth and no poses.
    pub fn new(dir: impl Into<PathBuf>, depth_pattern: &str) -> Self {
        Self {
            dir: dir.into(),
            depth_pattern: depth_pattern.into(),
            pose_pattern: None,
            intrinsics: None,
            intrinsics_file: None,
            depth_scale_m: 0.001,
            invalid_values: Vec::new(),
        }
    }

    /// A 7-Scenes sequence folder (`seq-01/`).
    pub fn seven_scenes(dir: impl Into<PathBuf>) -> Self {
        Self {
            pose_pattern: Some("frame-*.pose.txt".into()),
            intrinsics_file: Some("camera-intrinsics.txt".into()),
            invalid_values: vec![u16::MAX],
            ..Self::new(dir, "frame-*.depth.png")
        }
    }
}

/// A depth folder that could not be used.
#[derive(Debug, thiserror::Error)]
pub enum FilesError {
    /// The folder could not be listed.
    #[error("{}: cannot list the folder: {source}", dir.display())]
    ListDir {
        /// The folder.
        dir: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// A pattern does not have exactly one `*`.
    #[error("pattern {pattern:?}: expected exactly one '*' (e.g. \"frame-*.depth.png\")")]
    Pattern {
        /// The pattern.
        pattern: String,
    },
    /// No file matches the depth pattern.
    #[error("{}: no file matches {pattern:?}", dir.display())]
    NoFrames {
        /// The folder.
        dir: PathBuf,
        /// The pattern.
        pattern: String,
    },
    /// Neither `intrinsics` nor an intrinsics file is available.
    #[error("{}: no intrinsics: give them in the config, name an intrinsics file, or put camera-intrinsics.txt in the folder", dir.display())]
    MissingIntrinsics {
        /// The folder.
        dir: PathBuf,
    },
    /// The intrinsics file could not be read or understood.
    #[error("{}: {message}", path.display())]
    Intrinsics {
        /// The intrinsics file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A pose file could not be read or understood.
    #[error("{}: {message}", path.display())]
    Pose {
        /// The pose file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
    /// A depth image could not be read or is not an acceptable depth image.
    #[error(transparent)]
    Png(#[from] PngError),
    /// The depth scale is not positive.
    #[error("depth_scale_m must be positive, found {0}")]
    DepthScale(f64),
    /// A frame index outside the folder.
    #[error("frame {index} requested from a folder of {len} frames")]
    Index {
        /// The index.
        index: usize,
        /// Number of frames.
        len: usize,
    },
}

/// One frame of a folder.
#[derive(Debug, Clone, PartialEq)]
pub struct FrameInfo {
    /// The frame's name (what the pattern's `*` matched).
    pub name: String,
    /// The depth image.
    pub depth_path: PathBuf,
    /// Image width, pixels.
    pub width: u32,
    /// Image height, pixels.
    pub height: u32,
    /// Intrinsics of this frame.
    pub intrinsics: CameraIntrinsics,
    /// `world_from_camera` from the pose file, if the folder has poses.
    pub world_from_camera: Option<Isometry3<f64>>,
}

/// An opened, checked folder of depth images.
#[derive(Debug, Clone)]
pub struct DepthFolder {
    spec: FolderSpec,
    frames: Vec<FrameInfo>,
}

impl DepthFolder {
    /// Lists and checks the folder: every depth PNG's header, the intrinsics of every frame
    /// and every pose file.
    pub fn open(spec: &FolderSpec) -> Result<Self, FilesError> {
        if !(spec.depth_scale_m.is_finite() && spec.depth_scale_m > 0.0) {
            return Err(FilesError::DepthScale(spec.depth_scale_m));
        }
        let (prefix, suffix) = split_pattern(&spec.depth_pattern)?;
        if let Some(p) = &spec.pose_pattern {
            split_pattern(p)?;
        }
        let listing = std::fs::read_dir(&spec.dir).map_err(|source| FilesError::ListDir {
            dir: spec.dir.clone(),
            source,
        })?;
        let mut found: Vec<(String, PathBuf)> = Vec::new();
        for entry in listing {
            let entry = entry.map_err(|source| FilesError::ListDir {
                dir: spec.dir.clone(),
                source,
            })?;
            let file_name = entry.file_name();
            let Some(name) = file_name.to_str() else {
                continue;
            };
            if name.len() >= prefix.len() + suffix.len()
                && name.starts_with(prefix)
                && name.ends_with(suffix)
            {
                let stem = &name[prefix.len()..name.len() - suffix.len()];
                found.push((stem.to_string(), entry.path()));
            }
        }
        if found.is_empty() {
            return Err(FilesError::NoFrames {
                dir: spec.dir.clone(),
                pattern: spec.depth_pattern.clone(),
            });
        }
        found.sort_by(|a, b| natural_cmp(&a.0, &b.0));
        let intrinsics = IntrinsicsSource::resolve(spec)?;
        let mut frames = Vec::with_capacity(found.len());
        for (name, depth_path) in found {
            let (width, height) = png_io::depth_png_size(&depth_path)?;
            let file_name = depth_path
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            let k = intrinsics.for_frame(&name, &file_name)?;
            let world_from_camera = match &spec.pose_pattern {
                Some(p) => Some(read_pose(&spec.dir.join(p.replacen('*', &name, 1)))?),
                None => None,
            };
            frames.push(FrameInfo {
                name,
                depth_path,
                width,
                height,
                intrinsics: k,
                world_from_camera,
            });
        }
        Ok(Self {
            spec: spec.clone(),
            frames,
        })
    }

    /// The frames, in order.
    pub fn frames(&self) -> &[FrameInfo] {
        &self.frames
    }

    /// Number of frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    /// Whether the folder has no frames (never true for an opened folder).
    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    /// Metres per depth unit of the images.
    pub fn depth_scale_m(&self) -> f64 {
        self.spec.depth_scale_m
    }

    /// Decodes frame `index` straight into `out` (at least `width * height` entries), with
    /// the folder's invalid values replaced by 0. Returns the frame's info.
    pub fn read_depth_into(&self, index: usize, out: &mut [u16]) -> Result<&FrameInfo, FilesError> {
        let frame = self.frames.get(index).ok_or(FilesError::Index {
            index,
            len: self.frames.len(),
        })?;
        let (w, h) = png_io::read_depth_png_into(&frame.depth_path, out)?;
        if (w, h) != (frame.width, frame.height) {
            return Err(PngError::Format {
                path: frame.depth_path.clone(),
                message: format!(
                    "image changed from {}x{} to {w}x{h} since the folder was opened",
                    frame.width, frame.height
                ),
            }
            .into());
        }
        if !self.spec.invalid_values.is_empty() {
            for v in &mut out[..w as usize * h as usize] {
                if self.spec.invalid_values.contains(v) {
                    *v = 0;
                }
            }
        }
        Ok(frame)
    }
}

fn split_pattern(pattern: &str) -> Result<(&str, &str), FilesError> {
    match pattern.split_once('*') {
        Some((a, b)) if !b.contains('*') && !pattern.contains('/') => Ok((a, b)),
        _ => Err(FilesError::Pattern {
            pattern: pattern.into(),
        }),
    }
}

/// Compares names with digit runs as numbers.
fn natural_cmp(a: &str, b: &str) -> std::cmp::Ordering {
    fn parts(s: &str) -> Vec<(bool, &str)> {
        let mut out = Vec::new();
        let mut start = 0;
        let bytes = s.as_bytes();
        for i in 1..=bytes.len() {
            if i == bytes.len() || bytes[i].is_ascii_digit() != bytes[start].is_ascii_digit() {
                out.push((bytes[start].is_ascii_digit(), &s[start..i]));
                start = i;
            }
        }
        out
    }
    let (pa, pb) = (parts(a), parts(b));
    for (x, y) in pa.iter().zip(&pb) {
        let ord = match (x, y) {
            ((true, x), (true, y)) => {
                let (xt, yt) = (x.trim_start_matches('0'), y.trim_start_matches('0'));
                xt.len().cmp(&yt.len()).then_with(|| xt.cmp(yt))
            }
            ((_, x), (_, y)) => x.cmp(y),
        };
        if ord.is_ne() {
            return ord;
        }
    }
    pa.len().cmp(&pb.len()).then_with(|| a.cmp(b))
}

enum IntrinsicsSource {
    Fixed(CameraIntrinsics),
    PerName {
        path: PathBuf,
        entries: Vec<(String, CameraIntrinsics)>,
    },
}

impl IntrinsicsSource {
    fn resolve(spec: &FolderSpec) -> Result<Self, FilesError> {
        if let Some(k) = spec.intrinsics {
            check_intrinsics(&k).map_err(|message| FilesError::Intrinsics {
                path: spec.dir.clone(),
                message,
            })?;
            return Ok(Self::Fixed(k));
        }
        let path = match &spec.intrinsics_file {
            Some(p) if p.is_absolute() => p.clone(),
            Some(p) => spec.dir.join(p),
            None => {
                let default = spec.dir.join("camera-intrinsics.txt");
                if !default.exists() {
                    return Err(FilesError::MissingIntrinsics {
                        dir: spec.dir.clone(),
                    });
                }
                default
            }
        };
        let err = |message: String| FilesError::Intrinsics {
            path: path.clone(),
            message,
        };
        let text = std::fs::read_to_string(&path)
            .map_err(|e| err(format!("cannot read the intrinsics file: {e}")))?;
        let is_json = path
            .extension()
            .is_some_and(|e| e.eq_ignore_ascii_case("json"));
        if is_json {
            let value: serde_json::Value =
                serde_json::from_str(&text).map_err(|e| err(format!("not valid JSON: {e}")))?;
            let obj = value
                .as_object()
                .ok_or_else(|| err("expected a JSON object".into()))?;
            if obj.contains_key("fx") {
                return Ok(Self::Fixed(intrinsics_from_json(&value).map_err(err)?));
            }
            let mut entries = Vec::new();
            for (name, v) in obj {
                let k = intrinsics_from_json(v).map_err(|m| err(format!("entry {name:?}: {m}")))?;
                entries.push((name.clone(), k));
            }
            // Longest names first, so that "learn1" is not taken for "learn17".
            entries.sort_by_key(|e| std::cmp::Reverse(e.0.len()));
            Ok(Self::PerName { path, entries })
        } else {
            let k = intrinsics_from_matrix_text(&text).map_err(err)?;
            Ok(Self::Fixed(k))
        }
    }

    fn for_frame(&self, name: &str, file_name: &str) -> Result<CameraIntrinsics, FilesError> {
        match self {
            Self::Fixed(k) => Ok(*k),
            Self::PerName { path, entries } => entries
                .iter()
                .find(|(key, _)| {
                    key == name
                        || (file_name.starts_with(key.as_str())
                            && file_name[key.len()..]
                                .chars()
                                .next()
                                .is_some_and(|c| !c.is_ascii_alphanumeric()))
                })
                .map(|(_, k)| *k)
                .ok_or_else(|| FilesError::Intrinsics {
                    path: path.clone(),
                    message: format!("no entry for frame {file_name:?}"),
                }),
        }
    }
}

fn check_intrinsics(k: &CameraIntrinsics) -> Result<(), String> {
    if !(k.fx.is_finite() && k.fx > 0.0 && k.fy.is_finite() && k.fy > 0.0) {
        return Err(format!(
            "focal lengths must be positive, found fx {} fy {}",
            k.fx, k.fy
        ));
    }
    if !(k.cx.is_finite() && k.cy.is_finite()) {
        return Err(format!(
            "principal point must be finite, found {} {}",
            k.cx, k.cy
        ));
    }
    Ok(())
}

fn intrinsics_from_json(v: &serde_json::Value) -> Result<CameraIntrinsics, String> {
    let get = |key: &str| {
        v.get(key)
            .and_then(serde_json::Value::as_f64)
            .ok_or_else(|| format!("missing number `{key}`"))
    };
    let k = CameraIntrinsics {
        fx: get("fx")?,
        fy: get("fy")?,
        cx: get("cx")?,
        cy: get("cy")?,
    };
    check_intrinsics(&k)?;
    Ok(k)
}

/// Intrinsics from a 3x3 matrix written as 9 numbers (whitespace-separated, row-major).
pub fn intrinsics_from_matrix_text(text: &str) -> Result<CameraIntrinsics, String> {
    let m = parse_numbers::<9>(text)?;
    if m[1].abs() > 1e-9 || m[3].abs() > 1e-9 || m[6].abs() > 1e-9 || m[7].abs() > 1e-9 {
        return Err(format!(
            "expected a pinhole matrix [fx 0 cx; 0 fy cy; 0 0 1] without skew, found {m:?}"
        ));
    }
    if (m[8] - 1.0).abs() > 1e-9 {
        return Err(format!("expected 1 as the last entry, found {}", m[8]));
    }
    let k = CameraIntrinsics {
        fx: m[0],
        fy: m[4],
        cx: m[2],
        cy: m[5],
    };
    check_intrinsics(&k)?;
    Ok(k)
}

fn parse_numbers<const N: usize>(text: &str) -> Result<[f64; N], String> {
    let values: Vec<f64> = text
        .split_whitespace()
        .map(|t| {
            t.parse::<f64>()
                .map_err(|_| format!("{t:?} is not a number"))
        })
        .collect::<Result<_, _>>()?;
    values
        .try_into()
        .map_err(|v: Vec<f64>| format!("expected {N} numbers, found {}", v.len()))
}

/// Reads a 4x4 row-major homogeneous `world_from_camera` (7-Scenes `pose.txt`).
pub fn read_pose(path: &Path) -> Result<Isometry3<f64>, FilesError> {
    let err = |message: String| FilesError::Pose {
        path: path.to_path_buf(),
        message,
    };
    let text = std::fs::read_to_string(path)
        .map_err(|e| err(format!("cannot read the pose file: {e}")))?;
    let v = parse_numbers::<16>(&text).map_err(err)?;
    let rows: [[f64; 4]; 4] = std::array::from_fn(|i| std::array::from_fn(|j| v[4 * i + j]));
    isometry_from_matrix(&rows).map_err(err)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn natural_order() {
        let mut v = vec!["frame-10", "frame-2", "learn17", "learn0", "frame-000001"];
        v.sort_by(|a, b| natural_cmp(a, b));
        assert_eq!(
            v,
            ["frame-000001", "frame-2", "frame-10", "learn0", "learn17"]
        );
    }

    #[test]
    fn matrix_intrinsics() {
        let k = intrinsics_from_matrix_text("585 0 320\n0 585 240\n0 0 1\n").unwrap();
        assert_eq!((k.fx, k.fy, k.cx, k.cy), (585.0, 585.0, 320.0, 240.0));
        assert!(
            intrinsics_from_matrix_text("1 2 3")
                .unwrap_err()
                .contains("expected 9 numbers")
        );
        assert!(
            intrinsics_from_matrix_text("585 1 320 0 585 240 0 0 1")
                .unwrap_err()
                .contains("skew")
        );
    }

    #[test]
    fn patterns_need_one_star() {
        assert!(split_pattern("*.png").is_ok());
        assert!(split_pattern("a.png").is_err());
        assert!(split_pattern("*_*.png").is_err());
    }
}
