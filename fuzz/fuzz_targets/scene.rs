//! Scene files (`config/scenes/*.toml`): `camera_ingest::Scene::from_toml_str` with its
//! validation, plus the camera-ingest mesh loader (STL/OBJ through stl_io and tobj) on the
//! same bytes.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| rescue_grasp_fuzz::fresh_dir("scene"))
}

fuzz_target!(|data: &[u8]| {
    if let Ok(text) = std::str::from_utf8(data) {
        // Mesh files named by the scene resolve into the scratch folder, which holds only the
        // two files written below (from the previous input).
        let path = dir().join("fuzz.toml");
        if let Ok(scene) = camera_ingest::Scene::from_toml_str(text, &path) {
            for inst in &scene.instances {
                let _ = scene.label_of(&inst.name);
                let _ = scene.instance(inst.label);
            }
        }
    }
    for name in ["m.stl", "m.obj"] {
        let p = rescue_grasp_fuzz::write(dir(), name, data);
        let _ = camera_ingest::mesh_io::load_mesh(&p, 1.0);
    }
});
