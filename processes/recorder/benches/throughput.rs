//! Recorder writer throughput: 614,400-byte depth frames (realistic: a tilted plane with a
//! box, ±3 mm noise, 1 % holes) through `Recording::write`, one thread, for zstd, lz4 and no
//! compression. MB/s = depth payload bytes (614,400 per frame) / wall time including chunk
//! compression and finishing the file. Also printed: the same with the Foxglove channels
//! (each frame then also written as RawImage + CameraCalibration + FrameTransform).
//!
//! `cargo bench -p recorder --bench throughput`

#[path = "../tests/common/mod.rs"]
mod common;

use std::time::Instant;

use recorder::config::{Compression, RecorderConfig};
use recorder::writer::Recording;
use shared_types::Message;

const FRAMES: u64 = 120;
const PAYLOAD: f64 = 614_400.0;

fn run(
    compression: Compression,
    foxglove: bool,
    frames: &[Box<shared_types::DepthFrame>],
) -> (f64, u64) {
    let dir = common::Scratch::new("bench");
    let cfg = RecorderConfig {
        compression,
        ..RecorderConfig::default()
    };
    let mut rec = Recording::create(
        &dir.0,
        "bench",
        "bench",
        cfg,
        vec![common::channel::<shared_types::DepthFrame>("depth")],
    )
    .unwrap();
    let t0 = Instant::now();
    for (i, f) in frames.iter().cycle().take(FRAMES as usize).enumerate() {
        let fox = if foxglove {
            recorder::foxglove_out::derive(&**f)
        } else {
            Vec::new()
        };
        rec.write(
            0,
            i as u64,
            f.header.stamp_ns,
            i as u64,
            f.wire_bytes(),
            &fox,
        )
        .unwrap();
        rec.tick().unwrap();
    }
    let files = rec.finish().unwrap();
    let secs = t0.elapsed().as_secs_f64();
    let size = files
        .iter()
        .map(|f| std::fs::metadata(f).unwrap().len())
        .sum();
    (FRAMES as f64 * PAYLOAD / 1e6 / secs, size)
}

fn main() {
    let mut rng = <rand_chacha::ChaCha8Rng as rand::SeedableRng>::seed_from_u64(3);
    // Ten distinct frames (noise differs), cycled.
    let frames: Vec<_> = (0..10).map(|i| common::depth_frame(i, &mut rng)).collect();
    println!(
        "{:<6} {:>10} {:>8}   {:>22}",
        "codec", "MB/s", "ratio", "MB/s with Foxglove"
    );
    let mut out = Vec::new();
    for (name, c) in [
        ("zstd", Compression::Zstd),
        ("lz4", Compression::Lz4),
        ("none", Compression::None),
    ] {
        // Median of three runs.
        let mut runs: Vec<(f64, u64)> = (0..3).map(|_| run(c, false, &frames)).collect();
        runs.sort_by(|a, b| a.0.total_cmp(&b.0));
        let (mbs, size) = runs[1];
        let (fox, _) = run(c, true, &frames);
        let ratio = FRAMES as f64 * PAYLOAD / size as f64;
        println!("{name:<6} {mbs:>10.1} {ratio:>7.2}x   {fox:>22.1}");
        out.push(mbs);
    }
    println!("target: zstd >= 100 MB/s on one core (one 30 Hz depth stream is 18 MB/s)");
    println!(
        "{{\"zstd_mb_s\":{:.1},\"lz4_mb_s\":{:.1},\"none_mb_s\":{:.1}}}",
        out[0], out[1], out[2]
    );
}
