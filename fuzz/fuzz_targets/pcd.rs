//! PCD point clouds (ASCII, binary, binary_compressed/LZF): `grasp_detection::pcd`.
#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Ok(cloud) = grasp_detection::pcd::parse_pcd(data) {
        // Exercise the accessors the detector uses.
        let _ = cloud.xyz();
        let _ = cloud.field("label").map(|f| f.count());
        let _ = cloud.viewpoint_position();
    }
    // The raw LZF decoder on its own, with the expected size taken from the input.
    if data.len() >= 2 {
        let expected = usize::from(u16::from_le_bytes([data[0], data[1]]));
        let _ = grasp_detection::pcd::lzf_decompress(&data[2..], expected);
    }
});
