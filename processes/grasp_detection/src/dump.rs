//! Selection dumps: what the pipeline process received for one selection (the segment's and
//! the scene's map points, the IK seed), written as JSON when `[process] dump_dir` is set, so
//! that a selection that went wrong on the robot or in a scenario can be replayed offline with
//! `grasp_detection select --input FILE` under another config or another build.
//!
//! Format (`rescue_grasp/SelectionDump/v2`): one JSON object with `segment_id`, `seed` (joint
//! positions in the robot's joint order, rad or m), `segment` and `scene` (arrays of
//! `[x, y, z, nx, ny, nz, label]`, world frame, metres; normals unit or zero) and `views` (the
//! camera poses the map was built from: `[x, y, z, qx, qy, qz, qw, fx, fy, cx, cy, width,
//! height]`, camera optical frame in the world frame, metres, pixels). Version 1 dumps (no
//! `views`) are read too, with no views: a replay of one runs without the free-space check.

use std::path::{Path, PathBuf};

use nalgebra::{Isometry3, Quaternion, Translation3, UnitQuaternion};
use serde::{Deserialize, Serialize};
use shared_types::map_service::SurfacePoint;

use crate::free_space::ViewCamera;

/// The format tag written into every dump.
pub const FORMAT: &str = "rescue_grasp/SelectionDump/v2";

/// The previous format, read without views.
pub const FORMAT_V1: &str = "rescue_grasp/SelectionDump/v1";

/// One selection's input.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SelectionDump {
    /// [`FORMAT`].
    pub format: String,
    /// The selected map segment.
    pub segment_id: u32,
    /// The IK seed: the arm's joint positions at the selection (robot joint order).
    pub seed: Vec<f64>,
    /// The segment's surface points, `[x, y, z, nx, ny, nz, label]`.
    pub segment: Vec<[f32; 7]>,
    /// The scene's surface points around the segment, same layout.
    pub scene: Vec<[f32; 7]>,
    /// The views the map was built from (see the module doc).
    #[serde(default)]
    pub views: Vec<[f64; 13]>,
}

/// A dump that could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum DumpError {
    /// File system.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// Why.
        source: std::io::Error,
    },
    /// Not a selection dump.
    #[error("{path}: not a selection dump: {why}")]
    Format {
        /// The file.
        path: PathBuf,
        /// Why.
        why: String,
    },
}

fn row(p: &SurfacePoint) -> [f32; 7] {
    let [x, y, z] = p.position_m;
    let [nx, ny, nz] = p.normal;
    [x, y, z, nx, ny, nz, p.label as f32]
}

fn point(r: &[f32; 7]) -> SurfacePoint {
    SurfacePoint {
        position_m: [r[0], r[1], r[2]],
        normal: [r[3], r[4], r[5]],
        label: r[6] as u32,
        ..Default::default()
    }
}

impl SelectionDump {
    /// A dump of `segment` and `scene` (world frame) with the IK `seed`.
    pub fn new(
        segment_id: u32,
        seed: &[f64],
        segment: &[SurfacePoint],
        scene: &[SurfacePoint],
    ) -> Self {
        Self {
            format: FORMAT.into(),
            segment_id,
            seed: seed.to_vec(),
            segment: segment.iter().map(row).collect(),
            scene: scene.iter().map(row).collect(),
            views: Vec::new(),
        }
    }

    /// The same dump with the views the map was built from.
    pub fn with_views(mut self, views: &[ViewCamera]) -> Self {
        self.views = views
            .iter()
            .map(|v| {
                let t = v.world_from_camera.translation.vector;
                let q = v.world_from_camera.rotation.quaternion();
                let [fx, fy, cx, cy] = v.intrinsics;
                [
                    t.x,
                    t.y,
                    t.z,
                    q.i,
                    q.j,
                    q.k,
                    q.w,
                    fx,
                    fy,
                    cx,
                    cy,
                    f64::from(v.size[0]),
                    f64::from(v.size[1]),
                ]
            })
            .collect();
        self
    }

    /// The views the map was built from.
    pub fn view_cameras(&self) -> Vec<ViewCamera> {
        self.views
            .iter()
            .map(|r| ViewCamera {
                world_from_camera: Isometry3::from_parts(
                    Translation3::new(r[0], r[1], r[2]),
                    UnitQuaternion::from_quaternion(Quaternion::new(r[6], r[3], r[4], r[5])),
                ),
                intrinsics: [r[7], r[8], r[9], r[10]],
                size: [r[11] as u32, r[12] as u32],
            })
            .collect()
    }

    /// The segment's points as the map service returns them.
    pub fn segment_points(&self) -> Vec<SurfacePoint> {
        self.segment.iter().map(point).collect()
    }

    /// The scene's points as the map service returns them.
    pub fn scene_points(&self) -> Vec<SurfacePoint> {
        self.scene.iter().map(point).collect()
    }

    /// Writes the dump to `dir/selection-<segment>-<unix ms>.json` (the folder is created)
    /// and returns the path.
    pub fn write_into(&self, dir: &Path) -> Result<PathBuf, DumpError> {
        let io = |path: &Path| {
            let path = path.to_path_buf();
            move |source| DumpError::Io { path, source }
        };
        std::fs::create_dir_all(dir).map_err(io(dir))?;
        let ms = std::time::SystemTime::now()
            .duration_since(std::time::UNIX_EPOCH)
            .map(|d| d.as_millis())
            .unwrap_or(0);
        let path = dir.join(format!("selection-{}-{ms}.json", self.segment_id));
        let text = serde_json::to_string(self).map_err(|e| DumpError::Format {
            path: path.clone(),
            why: e.to_string(),
        })?;
        // Written beside and renamed, so that a reader never sees half a dump.
        let tmp = path.with_extension("json.part");
        std::fs::write(&tmp, text).map_err(io(&tmp))?;
        std::fs::rename(&tmp, &path).map_err(io(&path))?;
        Ok(path)
    }

    /// Reads a dump written by [`SelectionDump::write_into`].
    pub fn read(path: &Path) -> Result<Self, DumpError> {
        let text = std::fs::read_to_string(path).map_err(|source| DumpError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        let d: Self = serde_json::from_str(&text).map_err(|e| DumpError::Format {
            path: path.to_path_buf(),
            why: e.to_string(),
        })?;
        if d.format != FORMAT && d.format != FORMAT_V1 {
            return Err(DumpError::Format {
                path: path.to_path_buf(),
                why: format!(
                    "format `{}`, expected `{FORMAT}` or `{FORMAT_V1}`",
                    d.format
                ),
            });
        }
        if d.format == FORMAT_V1 && !d.views.is_empty() {
            return Err(DumpError::Format {
                path: path.to_path_buf(),
                why: format!("`views` in a `{FORMAT_V1}` dump"),
            });
        }
        let bad_view = d.views.iter().position(|r| {
            let q = Quaternion::new(r[6], r[3], r[4], r[5]);
            !r.iter().all(|v| v.is_finite()) || q.norm() < 1e-9 || r[11] < 1.0 || r[12] < 1.0
        });
        if let Some(i) = bad_view {
            return Err(DumpError::Format {
                path: path.to_path_buf(),
                why: format!("views[{i}]: not a camera pose with intrinsics and image size"),
            });
        }
        Ok(d)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_dump_reads_back_as_written_and_a_foreign_file_is_refused() {
        let p = |x: f32, label: u32| SurfacePoint {
            position_m: [x, 0.5, 0.25],
            normal: [0.0, 0.0, 1.0],
            label,
            ..Default::default()
        };
        let view = ViewCamera {
            world_from_camera: Isometry3::from_parts(
                Translation3::new(0.1, 0.2, 0.9),
                UnitQuaternion::from_euler_angles(3.0, 0.2, -0.4),
            ),
            intrinsics: [615.0, 615.0, 320.0, 240.0],
            size: [640, 480],
        };
        let d = SelectionDump::new(7, &[0.1, -0.2], &[p(0.1, 7), p(0.2, 7)], &[p(0.3, 2)])
            .with_views(&[view]);
        let dir = std::env::temp_dir().join(format!("gd-dump-{}", std::process::id()));
        let path = d.write_into(&dir).unwrap();
        let back = SelectionDump::read(&path).unwrap();
        // Points are f32 and read back exactly; the views' f64 to within the last digit.
        assert_eq!(
            SelectionDump {
                views: Vec::new(),
                ..back.clone()
            },
            SelectionDump {
                views: Vec::new(),
                ..d.clone()
            }
        );
        assert_eq!(back.segment_points()[1].position_m, [0.2, 0.5, 0.25]);
        assert_eq!(back.scene_points()[0].label, 2);
        let v = back.view_cameras()[0];
        assert!(
            (v.world_from_camera.to_homogeneous() - view.world_from_camera.to_homogeneous())
                .abs()
                .max()
                < 1e-12
        );
        assert_eq!((v.intrinsics, v.size), (view.intrinsics, view.size));
        // A version 1 dump reads with no views.
        std::fs::write(
            &path,
            r#"{"format":"rescue_grasp/SelectionDump/v1","segment_id":1,"seed":[],"segment":[],"scene":[]}"#,
        )
        .unwrap();
        assert!(SelectionDump::read(&path).unwrap().views.is_empty());
        std::fs::write(
            &path,
            r#"{"format":"rescue_grasp/SelectionDump/v2","segment_id":1,"seed":[],"segment":[],"scene":[],"views":[[0,0,0,0,0,0,0,1,1,1,1,640,480]]}"#,
        )
        .unwrap();
        let e = SelectionDump::read(&path).unwrap_err().to_string();
        assert!(e.contains("views[0]"), "{e}");
        std::fs::write(
            &path,
            r#"{"format":"other","segment_id":1,"seed":[],"segment":[],"scene":[]}"#,
        )
        .unwrap();
        let e = SelectionDump::read(&path).unwrap_err().to_string();
        assert!(e.contains("format `other`"), "{e}");
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
