//! 16-bit depth PNGs through every reader of the project: `camera_ingest::png_io` (header
//! check, decode into a `DepthFrame`-sized buffer, decode into a new buffer),
//! `segmentation::dataset::read_png_u16` and the fusion 7-Scenes folder reader
//! (`fusion::frames::FrameFolder`, with a valid pose and intrinsics next to the image).
//!
//! The chunk CRCs of the input are recomputed before it is written (see
//! [`rescue_grasp_fuzz::fix_png_crcs`]), so that mutated headers reach the readers instead of
//! failing the CRC check.
#![no_main]

use std::path::PathBuf;
use std::sync::OnceLock;

use libfuzzer_sys::fuzz_target;

/// The capacity of a `DepthFrame` (1280 x 720), the buffer the camera process decodes into.
const MAX_W: usize = 1280;
const MAX_H: usize = 720;

fn dir() -> &'static PathBuf {
    static DIR: OnceLock<PathBuf> = OnceLock::new();
    DIR.get_or_init(|| {
        let d = rescue_grasp_fuzz::fresh_dir("depth_png");
        rescue_grasp_fuzz::write(&d, "camera-intrinsics.txt", b"525 0 2\n0 525 2\n0 0 1\n");
        rescue_grasp_fuzz::write(
            &d,
            "frame-000000.pose.txt",
            b"1 0 0 0\n0 1 0 0\n0 0 1 0\n0 0 0 1\n",
        );
        d
    })
}

fuzz_target!(|data: &[u8]| {
    let data = rescue_grasp_fuzz::fix_png_crcs(data);
    let path = rescue_grasp_fuzz::write(dir(), "frame-000000.depth.png", &data);
    let _ = camera_ingest::png_io::depth_png_size(&path);
    let mut frame = vec![0u16; MAX_W * MAX_H];
    let _ = camera_ingest::png_io::read_depth_png_into(&path, &mut frame);
    let _ = camera_ingest::png_io::read_depth_png(&path);
    let _ = segmentation::dataset::read_png_u16(&path);
    if let Ok(folder) = fusion::frames::FrameFolder::open(dir()) {
        let mut out = Vec::new();
        let _ = folder.read_depth(0, &mut out);
    }
});
