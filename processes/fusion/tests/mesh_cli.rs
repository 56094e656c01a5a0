//! `fusion mesh --frames DIR`: a synthetic 7-Scenes folder (analytic depth of a sphere and a
//! box on a floor, 16-bit millimetre PNGs, 4x4 poses, 3x3 intrinsics) is meshed by the binary
//! and the mesh is compared with the analytic surfaces.

mod common;

use std::path::{Path, PathBuf};
use std::process::Command;

use common::{Shape, quantize, render, ring};
use fusion::frames::{write_frame, write_intrinsics};
use fusion::math::Pinhole;

fn temp_dir(tag: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("fusion-mesh-cli-{tag}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn scene() -> Vec<Shape> {
    vec![
        Shape::Floor {
            height: 0.0,
            half: 0.4,
        },
        Shape::Sphere {
            center: [0.06, 0.05, 0.07],
            radius: 0.07,
        },
        Shape::Box {
            min: [-0.15, -0.12, 0.0],
            max: [-0.03, -0.02, 0.09],
        },
    ]
}

const K: Pinhole = Pinhole {
    fx: 525.0,
    fy: 525.0,
    cx: 319.5,
    cy: 239.5,
};

fn write_folder(dir: &Path, frames: usize) {
    write_intrinsics(dir, &K).unwrap();
    let shapes = scene();
    for (i, pose) in ring([0.0, 0.0, 0.04], 0.7, 50.0, frames).iter().enumerate() {
        let (depth, _) = render(&shapes, &K, 640, 480, pose);
        let mm = quantize(&depth, 0.001);
        write_frame(dir, i, 640, 480, &mm, pose).unwrap();
    }
}

fn fusion() -> Command {
    Command::new(env!("CARGO_BIN_EXE_fusion"))
}

#[test]
fn mesh_of_a_synthetic_folder_lies_on_the_analytic_surface() {
    let dir = temp_dir("ok");
    write_folder(&dir, 10);
    let out = dir.join("mesh.ply");
    let o = fusion()
        .args(["mesh", "--frames"])
        .arg(&dir)
        .args(["--voxel", "0.005", "--max-frames", "8", "--out"])
        .arg(&out)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    let stdout = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{stderr}\n{stdout}");
    assert!(stderr.contains("8 of 10 frames"), "{stderr}");
    assert!(stderr.contains("[    8/8]"), "progress on stderr: {stderr}");
    assert!(
        stdout.contains("vertices") && stdout.contains("faces"),
        "{stdout}"
    );
    let mesh = fusion::ply::read_ply(&out).unwrap();
    assert!(
        mesh.triangles.len() > 20_000,
        "{} triangles",
        mesh.triangles.len()
    );
    let shapes = scene();
    let mut sum = 0.0f64;
    let mut worst = 0.0f32;
    for p in &mesh.positions {
        let d = shapes
            .iter()
            .map(|s| s.distance(*p))
            .fold(f32::INFINITY, f32::min);
        sum += f64::from(d);
        worst = worst.max(d);
    }
    let mean_mm = sum / mesh.positions.len() as f64 * 1000.0;
    eprintln!(
        "{} vertices, mean distance {mean_mm:.3} mm, worst {:.2} mm",
        mesh.positions.len(),
        worst * 1000.0
    );
    assert!(
        mean_mm <= 2.0,
        "mean distance to the analytic surface {mean_mm:.3} mm"
    );
    // Normals are unit length.
    for n in &mesh.normals {
        assert!((fusion::math::norm(*n) - 1.0).abs() < 1e-3);
    }
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn bad_folders_fail_with_the_file_named() {
    let dir = temp_dir("bad");
    write_folder(&dir, 2);
    // A frame of another size.
    let small = vec![1000u16; 320 * 240];
    write_frame(&dir, 7, 320, 240, &small, &fusion::math::Rigid::IDENTITY).unwrap();
    let o = fusion()
        .args(["mesh", "--frames"])
        .arg(&dir)
        .args(["--out"])
        .arg(dir.join("x.ply"))
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        stderr.contains("frame-000007.depth.png") && stderr.contains("320x240"),
        "{stderr}"
    );
    // No frames at all.
    let empty = temp_dir("empty");
    let o = fusion()
        .args(["mesh", "--frames"])
        .arg(&empty)
        .args(["--out"])
        .arg(empty.join("x.ply"))
        .output()
        .unwrap();
    assert!(!o.status.success());
    assert!(String::from_utf8_lossy(&o.stderr).contains("no frame-XXXXXX.depth.png"));
    let _ = std::fs::remove_dir_all(&dir);
    let _ = std::fs::remove_dir_all(&empty);
}
