//! `cargo bench -p fusion --bench integrate`: integration and marching cubes, one thread.
//!
//! Frames: 640x480 views of `config/scenes/clutter.toml` rendered by camera_ingest's simulated
//! D435 (noise model on) on a ring around the objects at 0.6 m, with ground-truth label
//! images at half resolution (the label update is part of every timed frame). Map: 5 mm
//! voxels, 2 cm truncation. Timed: integration per frame (allocation, journal-free update,
//! label matching and voting, summaries, commit), fastest of three passes over fresh maps;
//! all times are CPU time of the thread (the development machine is shared; wall times are
//! printed too), and the peer measures its own the same way (`time.thread_time`);
//! marching cubes of a 0.5 m cube around the objects (and of the whole map); peak memory
//! (VmHWM) and bytes per block.
//!
//! The Open3D peer (`benches/open3d_peer.py`, `ScalableTSDFVolume`, same voxel and
//! truncation, `OMP_NUM_THREADS=1`) integrates the same frames, written to a temporary
//! folder in the 7-Scenes layout. Its figures are null, with the reason printed, when it
//! cannot run. Last line: one JSON object.

use std::path::{Path, PathBuf};
use std::time::Instant;

use camera_ingest::{CameraModel, NoiseConfig, Scene, SensorConfig, SimCamera};
use fusion::math::{Aabb, Pinhole};
use fusion::mesh::{Mesh, MeshRegion, MeshScratch, extract};
use fusion::tsdf::{DepthView, LabelView, MapParams, TsdfMap};

const FRAMES: usize = 30;
const PASSES: usize = 3;

struct Frame {
    depth: Vec<u16>,
    labels: Vec<u16>,
    pose: fusion::math::Rigid,
}

fn peak_rss_kib() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    s.lines()
        .find(|l| l.starts_with("VmHWM:"))?
        .split_whitespace()
        .nth(1)?
        .parse()
        .ok()
}

/// CPU time of this thread, seconds (the machine is shared: wall time would count the time
/// other processes had the core).
fn cpu_s() -> f64 {
    let mut ts = libc::timespec {
        tv_sec: 0,
        tv_nsec: 0,
    };
    // SAFETY: a valid pointer to a timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_THREAD_CPUTIME_ID, &mut ts) };
    ts.tv_sec as f64 + ts.tv_nsec as f64 * 1e-9
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn main() {
    // `cargo bench` passes `--bench`; nothing else is expected.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../..");
    let scene_path = root.join("config/scenes/clutter.toml");
    let scene = Scene::load(&scene_path).expect("scene");
    let camera = CameraModel::D435_SIM_640X480;
    let noise = NoiseConfig {
        seed: 7,
        ..NoiseConfig::default()
    };
    let mut sim = SimCamera::new(&scene, camera, noise, SensorConfig::default()).expect("camera");
    let objects = fusion::eval::objects_sphere(&scene).expect("objects");
    let poses = fusion::eval::view_poses(objects.center, 0.6, FRAMES).expect("poses");
    let (w, h) = (camera.width as usize, camera.height as usize);
    let k = Pinhole::from_message(&camera.intrinsics());
    // Half-resolution labels in segmentation's convention (label pixel u' covers 2u', 2u'+1).
    let lk = Pinhole {
        fx: k.fx / 2.0,
        fy: k.fy / 2.0,
        cx: (k.cx - 0.5) / 2.0,
        cy: (k.cy - 0.5) / 2.0,
    };
    let mut frames = Vec::new();
    let mut truth = vec![0u16; w * h];
    for (i, pose) in poses.iter().enumerate() {
        let mut depth = vec![0u16; w * h];
        let iso = nalgebra::Isometry3::from_parts(
            nalgebra::Translation3::new(
                f64::from(pose.translation[0]),
                f64::from(pose.translation[1]),
                f64::from(pose.translation[2]),
            ),
            nalgebra::UnitQuaternion::from_matrix(&nalgebra::Matrix3::from_fn(|r, c| {
                f64::from(pose.rotation[r][c])
            })),
        );
        sim.capture(&iso, i as u64, &mut depth, &mut truth)
            .expect("capture");
        let labels = (0..(w / 2) * (h / 2))
            .map(|j| {
                let (u, v) = (j % (w / 2), j / (w / 2));
                let p = 2 * v * w + 2 * u;
                if depth[p] != 0 { truth[p] } else { 0 }
            })
            .collect();
        frames.push(Frame {
            depth,
            labels,
            pose: *pose,
        });
    }
    // The peer's 2 cm truncation on both sides, stated (it is also the default today).
    let params = MapParams {
        truncation_m: 0.02,
        ..MapParams::default()
    };
    let mut per_frame = Vec::new();
    let mut per_frame_wall = Vec::new();
    let mut map = None;
    let mut stats_blocks = 0;
    let mut parts = [0u64; 4];
    let mut updated_voxels = 0usize;
    let (mut walks, mut visits) = (0usize, 0usize);
    for _ in 0..PASSES {
        let mut m = TsdfMap::in_memory(params, 1 << 16).expect("map");
        let t0 = Instant::now();
        let c0 = cpu_s();
        for (i, f) in frames.iter().enumerate() {
            let dv = DepthView {
                depth: &f.depth,
                width: w,
                height: h,
                depth_scale_m: 0.001,
                intrinsics: k,
                world_from_camera: f.pose,
                sequence: i as u64,
                stamp_ns: i as u64,
            };
            let lv = LabelView {
                labels: &f.labels,
                width: w / 2,
                height: h / 2,
                intrinsics: lk,
            };
            let s = m.integrate(&dv, Some(&lv)).expect("integrate");
            stats_blocks += s.touched_blocks;
            updated_voxels += s.updated_voxels;
            walks += s.segments_walked;
            visits += s.block_visits;
            for (p, v) in
                parts
                    .iter_mut()
                    .zip([s.allocate_us, s.update_us, s.labels_us, s.commit_us])
            {
                *p += u64::from(v);
            }
        }
        per_frame.push((cpu_s() - c0) * 1e3 / frames.len() as f64);
        per_frame_wall.push(t0.elapsed().as_secs_f64() * 1e3 / frames.len() as f64);
        map = Some(m);
    }
    let map = map.expect("a pass");
    // The same frames with every pixel allocating (allocation_stride = 1), for comparison.
    let (stride1_ms, stride1_blocks, stride1_voxels) = {
        let mut m = TsdfMap::in_memory(
            MapParams {
                allocation_stride: 1,
                ..params
            },
            1 << 16,
        )
        .expect("map");
        let t0 = cpu_s();
        for (i, f) in frames.iter().enumerate() {
            let dv = DepthView {
                depth: &f.depth,
                width: w,
                height: h,
                depth_scale_m: 0.001,
                intrinsics: k,
                world_from_camera: f.pose,
                sequence: i as u64,
                stamp_ns: i as u64,
            };
            let lv = LabelView {
                labels: &f.labels,
                width: w / 2,
                height: h / 2,
                intrinsics: lk,
            };
            m.integrate(&dv, Some(&lv)).expect("integrate");
        }
        (
            (cpu_s() - t0) * 1e3 / frames.len() as f64,
            m.slot_count(),
            m.observed_voxels(),
        )
    };
    eprintln!(
        "fusion: allocation from every pixel instead of every {}th: {stride1_ms:.2} ms/frame, {stride1_blocks} blocks and {stride1_voxels} observed voxels (stride {}: {} blocks, {} observed voxels)",
        params.allocation_stride,
        params.allocation_stride,
        map.slot_count(),
        map.observed_voxels()
    );
    let integrate_ms = per_frame.iter().copied().fold(f64::INFINITY, f64::min);
    // The same frames into a journalled pool in /dev/shm (as the pipeline process runs).
    let journal_ms = {
        let path = std::env::temp_dir().join(format!("fusion-bench-{}.pool", std::process::id()));
        let shm = Path::new("/dev/shm").join(path.file_name().expect("name"));
        let (pool, report) = fusion::pool::Pool::open_file(
            &shm,
            1 << 16,
            params.voxel_size_m,
            params.truncation_m,
            false,
        )
        .expect("pool");
        let mut m = TsdfMap::new(params, pool, report);
        let t0 = cpu_s();
        for (i, f) in frames.iter().enumerate() {
            let dv = DepthView {
                depth: &f.depth,
                width: w,
                height: h,
                depth_scale_m: 0.001,
                intrinsics: k,
                world_from_camera: f.pose,
                sequence: i as u64,
                stamp_ns: i as u64,
            };
            let lv = LabelView {
                labels: &f.labels,
                width: w / 2,
                height: h / 2,
                intrinsics: lk,
            };
            m.integrate(&dv, Some(&lv)).expect("integrate");
        }
        let ms = (cpu_s() - t0) * 1e3 / frames.len() as f64;
        let _ = m.pool().remove_file();
        ms
    };
    eprintln!(
        "fusion: with the crash-safe pool in /dev/shm (undo journal): {journal_ms:.2} ms/frame"
    );
    let c = objects.center;
    let cube = Aabb {
        min: c.map(|v| v - 0.25),
        max: c.map(|v| v + 0.25),
    };
    let mut mesh = Mesh::default();
    let mut scratch = MeshScratch::default();
    let mut times = Vec::new();
    for _ in 0..5 {
        let t0 = cpu_s();
        extract(&map, MeshRegion::Box(cube), &mut scratch, &mut mesh);
        times.push((cpu_s() - t0) * 1e3);
    }
    let mesh_ms = median(times);
    let cube_triangles = mesh.triangles.len();
    let mut times = Vec::new();
    for _ in 0..3 {
        let t0 = cpu_s();
        extract(&map, MeshRegion::All, &mut scratch, &mut mesh);
        times.push((cpu_s() - t0) * 1e3);
    }
    let mesh_all_ms = median(times);
    let all_triangles = mesh.triangles.len();
    let peak_kib = peak_rss_kib();
    let pool_bytes = TsdfMap::POOL_BYTES_PER_BLOCK;
    let ram_bytes = map.ram_bytes_per_block();
    eprintln!(
        "fusion: {FRAMES} frames 640x480 of {}, 5 mm voxels, one thread: {integrate_ms:.2} ms/frame with labels (CPU time; passes {per_frame:.2?}, wall {per_frame_wall:.2?}); \
         {} blocks ({:.0} touched/frame); marching cubes of the 0.5 m cube {mesh_ms:.1} ms ({cube_triangles} triangles), of the whole map {mesh_all_ms:.1} ms ({all_triangles} triangles)",
        scene_path.display(),
        map.slot_count(),
        stats_blocks as f64 / (PASSES * FRAMES) as f64,
    );
    eprintln!(
        "fusion: peak memory (VmHWM, whole benchmark incl. frames and renderer) {} MiB; {pool_bytes} bytes per block in the pool (+ {} bytes of undo image when journalled and changed) + {ram_bytes} bytes of RAM index/summary",
        peak_kib
            .map(|k| format!("{:.1}", k as f64 / 1024.0))
            .unwrap_or_else(|| "?".into()),
        pool_bytes + 16,
    );
    let per = |v: u64| v as f64 / 1e3 / (PASSES * FRAMES) as f64;
    eprintln!(
        "fusion: per frame: {:.0} band segments walked ({:.0} block visits), {:.0} voxels updated of {:.0} in the touched blocks",
        walks as f64 / (PASSES * FRAMES) as f64,
        visits as f64 / (PASSES * FRAMES) as f64,
        updated_voxels as f64 / (PASSES * FRAMES) as f64,
        (stats_blocks * 512) as f64 / (PASSES * FRAMES) as f64
    );
    eprintln!(
        "fusion: per frame: allocation {:.2} ms, journal + voxel update {:.2} ms, labels {:.2} ms, summaries + commit {:.2} ms",
        per(parts[0]),
        per(parts[1]),
        per(parts[2]),
        per(parts[3])
    );
    let (o3d_integrate, o3d_mesh) = if std::env::var_os("FUSION_BENCH_NO_PEER").is_some() {
        eprintln!("open3d peer: skipped (FUSION_BENCH_NO_PEER is set)");
        (None, None)
    } else {
        open3d_peer(&frames, w, h, &k, params.max_depth_m)
    };
    let j = serde_json::json!({
        "integrate_ms": integrate_ms,
        "mesh_ms": mesh_ms,
        "open3d_integrate_ms": o3d_integrate,
        "open3d_mesh_ms": o3d_mesh,
    });
    eprintln!(
        "fusion: details {}",
        serde_json::json!({
            "mesh_all_ms": mesh_all_ms,
            "integrate_journal_ms": journal_ms,
            "integrate_stride1_ms": stride1_ms,
            "observed_voxels": map.observed_voxels(),
            "observed_voxels_stride1": stride1_voxels,
            "blocks": map.slot_count(),
            "cube_triangles": cube_triangles,
            "all_triangles": all_triangles,
            "peak_rss_mib": peak_kib.map(|k| k as f64 / 1024.0),
            "pool_bytes_per_block": pool_bytes,
            "ram_bytes_per_block": ram_bytes,
            "speedup_integrate": o3d_integrate.map(|o| o / integrate_ms),
            "speedup_mesh": o3d_mesh.map(|o| o / mesh_ms),
        })
    );
    println!("{j}");
}

/// Writes the frames for the peer and runs it; `(integrate_ms, mesh_ms)` or nulls.
fn open3d_peer(
    frames: &[Frame],
    w: usize,
    h: usize,
    k: &Pinhole,
    max_depth: f32,
) -> (Option<f64>, Option<f64>) {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("fusion-bench-frames-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).expect("temp folder");
    fusion::frames::write_intrinsics(&dir, k).expect("intrinsics");
    for (i, f) in frames.iter().enumerate() {
        fusion::frames::write_frame(&dir, i, w, h, &f.depth, &f.pose).expect("frame");
    }
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("benches/open3d_peer.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg("--frames")
        .arg(&dir)
        .args([
            "--voxel",
            "0.005",
            "--trunc",
            "0.02",
            "--max-depth",
            &max_depth.to_string(),
        ])
        .env("OMP_NUM_THREADS", "1")
        .output();
    let _ = std::fs::remove_dir_all(&dir);
    let out = match out {
        Ok(o) => o,
        Err(e) => {
            eprintln!("open3d peer: cannot run python3: {e}");
            return (None, None);
        }
    };
    let stdout = String::from_utf8_lossy(&out.stdout);
    let last = stdout.lines().last().unwrap_or_default();
    let v: serde_json::Value = match serde_json::from_str(last) {
        Ok(v) => v,
        Err(_) => {
            eprintln!(
                "open3d peer: no result ({}): {}",
                out.status,
                String::from_utf8_lossy(&out.stderr).trim()
            );
            return (None, None);
        }
    };
    if let Some(e) = v.get("error") {
        eprintln!("open3d peer: {e}");
        return (None, None);
    }
    eprintln!("open3d peer: {v}");
    (v["integrate_ms"].as_f64(), v["mesh_ms"].as_f64())
}
