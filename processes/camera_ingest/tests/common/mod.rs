//! Helpers shared by the integration tests.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

use camera_ingest::{CameraModel, NoiseConfig, Scene, SensorConfig, SimCamera, look_at};
use nalgebra::{Isometry3, Point3, Vector3};

/// The repository's `config/` folder.
pub fn config_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config")
}

/// The third-party data folder: `$SHARED_DATA`, else `<repo>/../shared/data`. Panics (the test
/// fails, it is never skipped) when it is missing.
pub fn shared_data() -> PathBuf {
    let dir = std::env::var_os("SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    assert!(
        dir.join("osd/png").is_dir(),
        "the shared test data is missing: expected {}/osd/png (set SHARED_DATA)",
        dir.display()
    );
    dir
}

/// A fresh temporary folder for one test.
pub fn temp_dir(tag: &str) -> PathBuf {
    let nanos = std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.subsec_nanos())
        .unwrap_or(0);
    let dir = std::env::temp_dir().join(format!(
        "camera-ingest-tests/{tag}-{}-{nanos}",
        std::process::id()
    ));
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// A scene from TOML text (meshes relative to `base`).
pub fn scene_in(text: &str, base: &Path) -> Scene {
    Scene::from_toml_str(text, &base.join("inline.toml"))
        .unwrap_or_else(|e| panic!("test scene does not parse: {e}"))
}

/// A scene from TOML text.
pub fn scene(text: &str) -> Scene {
    scene_in(text, Path::new("."))
}

/// A camera looking straight down from `height` above the world origin (image x = world −y,
/// image y = world −x).
pub fn looking_down(height: f64) -> Isometry3<f64> {
    look_at(
        &Point3::new(0.0, 0.0, height),
        &Point3::origin(),
        &Vector3::x(),
    )
    .unwrap()
}

/// One captured frame.
pub struct Frame {
    pub depth: Vec<u16>,
    pub labels: Vec<u16>,
    pub stats: camera_ingest::CaptureStats,
}

/// Captures one frame of `scene` from `pose` with the default 640x480 camera.
pub fn capture(scene: &Scene, noise: NoiseConfig, pose: &Isometry3<f64>, frame: u64) -> Frame {
    let cam = CameraModel::D435_SIM_640X480;
    let mut sim = SimCamera::new(scene, cam, noise, SensorConfig::default()).unwrap();
    let mut depth = vec![0u16; cam.pixel_count()];
    let mut labels = vec![0u16; cam.pixel_count()];
    let stats = sim.capture(pose, frame, &mut depth, &mut labels).unwrap();
    Frame {
        depth,
        labels,
        stats,
    }
}

/// A floor plane 8 m x 8 m at z = 0 (label 1).
pub const FLOOR: &str =
    "[[objects]]\nname = \"floor\"\nshape = \"plane\"\nsupport = true\nextent_m = [8, 8]\n";
