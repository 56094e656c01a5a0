//! Locating the third-party test data (`/work/shared/data` layout) and the package map of
//! `robots/SOURCES.md`.
#![allow(dead_code)] // each test binary uses part of this module

use std::path::PathBuf;

/// `$SHARED_DATA`, else `<CARGO_MANIFEST_DIR>/../../../shared/data`. Panics (fails the test)
/// with the path tried when the folder is missing: these tests never skip.
pub fn shared_data() -> PathBuf {
    let path = match std::env::var_os("SHARED_DATA") {
        Some(p) => PathBuf::from(p),
        None => PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"),
    };
    assert!(
        path.join("robots").is_dir(),
        "shared test data not found: {} has no robots/ folder (set SHARED_DATA to the shared/data folder)",
        path.display()
    );
    path
}

/// `shared/data/robots`.
pub fn robots_dir() -> PathBuf {
    shared_data().join("robots")
}

/// The `package://` mapping given in `shared/data/SOURCES.md`.
pub fn package_paths() -> Vec<(String, PathBuf)> {
    let r = robots_dir();
    vec![
        ("example-robot-data".into(), r.join("example-robot-data")),
        (
            "xarm_description".into(),
            r.join("pybullet_data/xarm/xarm_description"),
        ),
        (
            "xarm_gripper".into(),
            r.join("pybullet_data/xarm/xarm_gripper"),
        ),
        (
            "unimation_puma560_description".into(),
            r.join("rtb-data/unimation_puma560_description"),
        ),
    ]
}

/// Reads and parses a JSON file under `robots/`.
pub fn read_json(name: &str) -> serde_json::Value {
    let path = robots_dir().join(name);
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read oracle {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: invalid JSON: {e}", path.display()))
}

/// A JSON array of numbers as `Vec<f64>`.
pub fn f64s(v: &serde_json::Value) -> Vec<f64> {
    v.as_array()
        .expect("array")
        .iter()
        .map(|x| x.as_f64().expect("number"))
        .collect()
}

/// The repository's `config/robots` folder.
pub fn config_robots_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config/robots")
}
