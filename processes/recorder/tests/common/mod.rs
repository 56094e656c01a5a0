//! Shared helpers of the recorder tests.

#![allow(dead_code)]

use std::path::{Path, PathBuf};

use recorder::config::RecorderConfig;
use recorder::writer::{RawChannel, Recording};
use shared_types::layout::Describe;
use shared_types::{DepthFrame, LabelFrame, Message, ProcessHealth};

/// `../shared/data` or `$SHARED_DATA`; panics (never skips) when missing.
pub fn shared_data() -> PathBuf {
    let p = std::env::var_os("SHARED_DATA")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join("../../../shared/data"));
    assert!(
        p.join("mcap").is_dir(),
        "the shared test data is missing at {} (set SHARED_DATA)",
        p.display()
    );
    p
}

pub fn channel<T: Message + Describe>(key: &str) -> RawChannel {
    RawChannel {
        topic: format!("/{key}"),
        key: key.into(),
        type_name: T::TYPE_NAME.into(),
        layout_json: shared_types::layout::layout_json::<T>(),
    }
}

/// The channels of the synthetic recordings: depth, labels, health.
pub fn channels() -> Vec<RawChannel> {
    vec![
        channel::<DepthFrame>("depth"),
        channel::<LabelFrame>("labels"),
        channel::<ProcessHealth>("health/camera_ingest"),
    ]
}

/// A depth frame with realistic content: a tilted plane with a box, sensor-like noise, holes.
pub fn depth_frame(seq: u64, rng: &mut impl rand::Rng) -> Box<DepthFrame> {
    let mut f: Box<DepthFrame> = bytemuck::zeroed_box();
    f.header.sequence = seq;
    f.header.stamp_ns = 1_765_000_000_000_000_000 + seq * 33_333_333;
    f.header.frame_id = shared_types::FrameId::new("camera_optical").unwrap();
    f.width = 640;
    f.height = 480;
    f.depth_scale_m = 0.001;
    f.intrinsics = shared_types::CameraIntrinsics {
        fx: 615.0,
        fy: 615.0,
        cx: 319.5,
        cy: 239.5,
    };
    f.world_from_camera = shared_types::Pose {
        translation_m: [0.3, 0.0, 0.8],
        rotation_xyzw: [1.0, 0.0, 0.0, 0.0],
    };
    for v in 0..480usize {
        for u in 0..640usize {
            let mut z = 700.0 + 0.4 * v as f64;
            if (250..400).contains(&u) && (180..300).contains(&v) {
                z -= 120.0;
            }
            let noise: f64 = rng.random_range(-3.0..3.0);
            let hole = rng.random_range(0..100) == 0;
            f.pixels[v * 640 + u] = if hole { 0 } else { (z + noise) as u16 };
        }
    }
    f
}

pub fn label_frame(seq: u64) -> Box<LabelFrame> {
    let mut l: Box<LabelFrame> = bytemuck::zeroed_box();
    l.header.sequence = seq;
    l.header.stamp_ns = 1_765_000_000_000_000_000 + seq * 33_333_333;
    l.depth_sequence = seq;
    l.width = 320;
    l.height = 240;
    l.subsample = 2;
    l.segment_count = 2;
    for (i, x) in l.labels[..320 * 240].iter_mut().enumerate() {
        *x = if (i % 320) < 160 { 1 } else { 2 };
    }
    l
}

/// Writes `frames` depth + label frames and a heartbeat each, like the recorder does.
pub fn write_synthetic(rec: &mut Recording, frames: u64) {
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(7);
    for seq in 0..frames {
        let d = depth_frame(seq, &mut rng);
        let fox = recorder::foxglove_out::derive(&*d);
        rec.write(
            0,
            d.header.stamp_ns + 1_000,
            d.header.stamp_ns,
            seq,
            d.wire_bytes(),
            &fox,
        )
        .unwrap();
        let l = label_frame(seq);
        let fox = recorder::foxglove_out::derive(&*l);
        rec.write(
            1,
            l.header.stamp_ns + 2_000,
            l.header.stamp_ns,
            seq,
            l.wire_bytes(),
            &fox,
        )
        .unwrap();
        let mut h = ProcessHealth {
            state: 2,
            pid: 42,
            ..Default::default()
        };
        h.header.sequence = seq;
        h.header.stamp_ns = d.header.stamp_ns;
        h.name = shared_types::Name::new("camera_ingest").unwrap();
        rec.write(
            2,
            h.header.stamp_ns + 3_000,
            h.header.stamp_ns,
            seq,
            h.wire_bytes(),
            &[],
        )
        .unwrap();
    }
}

pub fn config() -> RecorderConfig {
    RecorderConfig::default()
}

/// Runs `python3 tests/python/check_recording.py FILE ...`, panicking with its output.
pub fn python_check(args: &[&str]) -> String {
    let python = std::env::var("RG_PYTHON").unwrap_or_else(|_| "python3".into());
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/python/check_recording.py");
    let out = std::process::Command::new(&python)
        .arg(&script)
        .args(args)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {python}: {e}"));
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    assert!(
        out.status.success(),
        "python check failed ({}):\n{text}\n(the check needs `pip install mcap foxglove-schemas-protobuf`)",
        out.status
    );
    text
}

/// A scratch folder removed on drop.
pub struct Scratch(pub PathBuf);

impl Scratch {
    pub fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!(
            "rg-recorder-{tag}-{}-{}",
            std::process::id(),
            shared_types::now_ns() % 1_000_000_000
        ));
        std::fs::create_dir_all(&p).unwrap();
        Self(p)
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.0);
    }
}
