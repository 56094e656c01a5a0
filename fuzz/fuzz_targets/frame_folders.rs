//! The per-file parsers of recorded-frame folders and the folder readers themselves:
//! 7-Scenes `frame-XXXXXX.pose.txt` and `camera-intrinsics.txt` (fusion and camera ingest
//! each have a reader), the JSON intrinsics summary of pattern folders (camera ingest) and
//! the OSD `summary.json` (segmentation).
//!
//! The input is split at its first NUL byte into `a` and `b`: `a` becomes the pose file and
//! `summary.json`, `b` the intrinsics file and `intrinsics.json` (without a NUL, `b` is a
//! valid intrinsics matrix); both are also fed to the string parsers directly. The folder
//! holds one valid 4x4 depth PNG.
#![no_main]

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;
use rescue_grasp_fuzz::{split_nul, write};

const K: &[u8] = b"525 0 2\n0 525 2\n0 0 1\n";

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = rescue_grasp_fuzz::fresh_dir("frame_folders");
        let png = d.join("frame-000000.depth.png");
        camera_ingest::png_io::write_gray16_png(&png, 4, 4, &[1000u16; 16]).expect("png");
        std::fs::create_dir_all(d.join("png")).expect("png/");
        camera_ingest::png_io::write_gray16_png(&d.join("png/s_depth_mm.png"), 4, 4, &[1000; 16])
            .expect("png");
        camera_ingest::png_io::write_gray16_png(&d.join("png/s_label_objects.png"), 4, 4, &[1; 16])
            .expect("png");
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let (a, b) = split_nul(data);
    let b = if data.contains(&0) { b } else { K };
    let p = Path::new("fuzz.txt");
    for text in [a, b] {
        if let Ok(t) = std::str::from_utf8(text) {
            let _ = fusion::frames::parse_intrinsics(p, t);
            let _ = fusion::frames::parse_pose(p, t);
            let _ = camera_ingest::files::intrinsics_from_matrix_text(t);
        }
    }
    let d = dir();
    write(d, "frame-000000.pose.txt", a);
    write(d, "camera-intrinsics.txt", b);
    write(d, "summary.json", a);
    write(d, "intrinsics.json", b);
    let _ = camera_ingest::files::read_pose(&d.join("frame-000000.pose.txt"));

    if let Ok(folder) = fusion::frames::FrameFolder::open(d) {
        let mut out = Vec::new();
        let _ = folder.read_depth(0, &mut out);
    }
    let mut buf = vec![0u16; 16];
    for spec in [
        camera_ingest::FolderSpec::seven_scenes(d.clone()),
        camera_ingest::FolderSpec {
            intrinsics_file: Some("intrinsics.json".into()),
            ..camera_ingest::FolderSpec::new(d.clone(), "frame-*.png")
        },
    ] {
        if let Ok(folder) = camera_ingest::DepthFolder::open(&spec) {
            let _ = folder.read_depth_into(0, &mut buf);
        }
    }
    if let Ok(ds) = segmentation::dataset::Dataset::open(d) {
        for info in ds.scenes.iter().take(4) {
            let _ = ds.load(info);
        }
    }
});
