//! Renders the default scene (`config/scenes/clutter.toml`) at the camera of
//! `config/camera_ingest.toml` (640x480, noise model on) from the fixed default camera pose,
//! on one core, and prints the median frame time as the last line:
//! `{"render_ms": …}` (rasterisation + noise + labels, per frame).
//!
//! Run with `cargo bench -p camera_ingest --bench render`.

use std::path::PathBuf;
use std::time::Instant;

use camera_ingest::{IngestConfig, Scene, SimCamera};

const WARMUP: u64 = 10;
const FRAMES: u64 = 100;

fn main() {
    let root = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../config");
    let config_path = root.join("camera_ingest.toml");
    let text = std::fs::read_to_string(&config_path).expect("read config/camera_ingest.toml");
    let config: IngestConfig = toml::from_str(&text).expect("parse config/camera_ingest.toml");
    let scene = Scene::load(&root.join(&config.sim.scene)).expect("load the default scene");
    let pose = config
        .sim
        .fixed_world_from_camera
        .expect("config has sim.fixed_world_from_camera")
        .isometry();
    let camera = config.camera.model();
    let mut sim = SimCamera::new(&scene, camera, config.noise.clone(), config.camera.sensor())
        .expect("simulated camera");
    let mut depth = vec![0u16; camera.pixel_count()];
    let mut labels = vec![0u16; camera.pixel_count()];
    for i in 0..WARMUP {
        sim.capture(&pose, i, &mut depth, &mut labels).unwrap();
    }
    // The ideal sensor (noise off) on the same frames: the rasteriser's share. Frames of the
    // two alternate, so that both see the same machine load.
    let mut ideal = SimCamera::new(
        &scene,
        camera,
        camera_ingest::NoiseConfig::disabled(),
        config.camera.sensor(),
    )
    .expect("simulated camera");
    let mut times_ms = Vec::with_capacity(FRAMES as usize);
    let mut ideal_ms = Vec::with_capacity(FRAMES as usize);
    let mut last = None;
    for i in 0..FRAMES {
        let t = Instant::now();
        let stats = sim
            .capture(&pose, WARMUP + i, &mut depth, &mut labels)
            .unwrap();
        times_ms.push(t.elapsed().as_secs_f64() * 1e3);
        last = Some(stats);
        std::hint::black_box((&depth, &labels));
        let t = Instant::now();
        ideal.capture(&pose, i, &mut depth, &mut labels).unwrap();
        ideal_ms.push(t.elapsed().as_secs_f64() * 1e3);
        std::hint::black_box((&depth, &labels));
    }
    times_ms.sort_by(f64::total_cmp);
    let median = times_ms[times_ms.len() / 2];
    ideal_ms.sort_by(f64::total_cmp);
    let ideal_median = ideal_ms[ideal_ms.len() / 2];
    let p90 = times_ms[times_ms.len() * 9 / 10];
    let stats = last.expect("frames rendered");
    println!(
        "scene {} ({} triangles, {} chunks), {}x{}, noise {}: median {median:.3} ms, p90 {p90:.3} ms, min {:.3} ms over {FRAMES} frames",
        scene.name,
        sim.render_scene().triangle_count(),
        sim.render_scene().chunk_count(),
        camera.width,
        camera.height,
        config.noise.enabled,
        times_ms[0],
    );
    println!("last frame: {stats:?}");
    println!(
        "ideal sensor (noise off, rasterisation + quantisation + labels): median {ideal_median:.3} ms"
    );
    println!(
        "{}",
        serde_json::json!({
            "render_ms": (median * 1000.0).round() / 1000.0,
            "p90_ms": (p90 * 1000.0).round() / 1000.0,
            "noise_off_ms": (ideal_median * 1000.0).round() / 1000.0,
            "frames": FRAMES,
            "width": camera.width,
            "height": camera.height,
            "triangles": sim.render_scene().triangle_count(),
            "noise": config.noise.enabled,
        })
    );
}
