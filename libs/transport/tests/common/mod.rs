//! Test data shared by the transport tests.

use shared_types::DepthFrame;

/// The test pattern of frame `seq`; every field the receivers check is written (a loaned
/// sample is not cleared). The Python mirror (`python/depth_frame_mirror.py`) checks the same.
pub fn fill_frame(f: &mut DepthFrame, seq: u64) {
    f.width = 640;
    f.height = 480;
    f.depth_scale_m = 0.001;
    f.reserved = 0;
    f.intrinsics.fx = 615.0;
    f.intrinsics.fy = 615.5;
    f.intrinsics.cx = 320.25;
    f.intrinsics.cy = 240.75;
    f.world_from_camera.translation_m = [0.1, -0.2, 0.3 + seq as f64];
    f.world_from_camera.rotation_xyzw = [0.0, 0.0, 0.0, 1.0];
    f.header.stamp_ns = 1_700_000_000_000_000_000 + seq;
    f.header.frame_id = shared_types::FrameId::new("camera_optical").unwrap();
    for (i, p) in f.depth_mut().iter_mut().enumerate() {
        *p = ((i as u64 * 7 + seq) % 65_521) as u16;
    }
}
