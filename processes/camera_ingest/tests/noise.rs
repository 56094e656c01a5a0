//! The D435-class noise model: statistics, shadows, bands, dropouts, range, determinism.

mod common;

use camera_ingest::noise::DropoutConfig;
use camera_ingest::{CameraModel, NoiseConfig, look_at};
use common::{FLOOR, capture, looking_down, scene};
use nalgebra::{Point3, Vector3};

const CAM: CameraModel = CameraModel::D435_SIM_640X480;
const W: usize = CAM.width as usize;

/// Noise with only the axial component (no shadows, jitter, band or dropouts).
fn axial_only() -> NoiseConfig {
    NoiseConfig {
        stereo_shadows: false,
        lateral_jitter_prob: 0.0,
        edge_band_px: 0,
        dropout: DropoutConfig {
            matte: 0.0,
            dark: 0.0,
            specular: 0.0,
        },
        ..NoiseConfig::default()
    }
}

#[test]
fn axial_rms_on_a_plane_matches_the_model() {
    let s = scene(FLOOR);
    let noise = NoiseConfig::default();
    for (z, model_mm) in [(0.5, 0.6504), (1.0, 2.6016)] {
        // σ_z = z² · 0.08 / (615 · 0.05): stated in the README.
        let sigma = noise.axial_rms_m(z, CAM.fx);
        assert!((sigma * 1000.0 - model_mm).abs() < 1e-3, "{sigma}");
        // With 1 mm quantisation the RMS grows by the uniform rounding variance, 1/12 mm².
        let expected_mm = (model_mm * model_mm + 1.0 / 12.0).sqrt();
        let (mut n, mut sum, mut sum2) = (0usize, 0.0f64, 0.0f64);
        for frame in 0..3 {
            // The full default model: on a plain plane, only the axial noise acts.
            let f = capture(&s, noise.clone(), &looking_down(z), frame);
            for &d in &f.depth {
                assert_ne!(d, 0, "no invalid pixels on a plain matte plane");
                let e = f64::from(d) - z * 1000.0;
                n += 1;
                sum += e;
                sum2 += e * e;
            }
        }
        let rms = (sum2 / n as f64).sqrt();
        let mean = sum / n as f64;
        assert!(
            (rms - expected_mm).abs() < 0.02 * expected_mm,
            "z {z}: RMS {rms:.4} mm, model {expected_mm:.4} mm"
        );
        assert!(mean.abs() < 0.02, "z {z}: bias {mean:.4} mm");
    }
}

/// A 0.2 x 0.1 x 0.3 box on the floor under a camera 1 m up; returns the frame and the
/// box's top face as pixel columns [u0, u1] and rows [v0, v1].
fn box_scene(noise: NoiseConfig) -> (common::Frame, [usize; 4]) {
    let s = scene(&format!(
        "{FLOOR}[[objects]]\nname = \"box\"\nshape = \"box\"\nsize_m = [0.2, 0.1, 0.3]\n\
         pose = {{ position_m = [0, 0, 0.15] }}\n"
    ));
    let f = capture(&s, noise, &looking_down(1.0), 0);
    // Image x = world −y (0.1 wide), image y = world −x (0.2 tall), at 0.7 m.
    let half_u = 0.05 * CAM.fx / 0.7;
    let half_v = 0.1 * CAM.fy / 0.7;
    let bounds = [
        (CAM.cx - half_u).ceil() as usize,
        (CAM.cx + half_u).floor() as usize,
        (CAM.cy - half_v).ceil() as usize,
        (CAM.cy + half_v).floor() as usize,
    ];
    (f, bounds)
}

#[test]
fn stereo_shadows_fall_left_of_objects_with_the_predicted_width() {
    let noise = NoiseConfig {
        subpixel_rms_px: 0.0,
        ..axial_only()
    };
    let (f, [u0, u1, v0, v1]) = box_scene(NoiseConfig {
        stereo_shadows: true,
        ..noise
    });
    // Disparities 615 · 0.05 / z: 43.93 px on the box, 30.75 px on the floor: 13.2 px shadow.
    let width = 615.0 * 0.05 * (1.0 / 0.7 - 1.0);
    let mut shadow = 0;
    for v in 0..CAM.height as usize {
        for u in 0..W {
            let k = v * W + u;
            if f.depth[k] != 0 {
                continue;
            }
            shadow += 1;
            assert!(
                (v0..=v1).contains(&v),
                "shadow outside the box rows at ({u}, {v})"
            );
            assert!(u < u0, "shadow right of the box's left edge at ({u}, {v})");
            assert!(
                (u0 - u) as f64 <= width + 1.0,
                "shadow too wide at ({u}, {v})"
            );
            assert_eq!(f.labels[k], 1, "the shadow is on the floor");
        }
    }
    // Per row: the whole pixels within that width of the box's left edge (less the
    // 0.25 px shadow tolerance).
    for v in v0..=v1 {
        let row = (0..u0).filter(|&u| f.depth[v * W + u] == 0).count();
        assert!(
            (12..=14).contains(&row),
            "row {v}: {row} shadow pixels, expected about {width:.1}"
        );
    }
    assert_eq!(f.stats.noise.shadow, shadow as usize);
    // Nothing is invalid on the right side of the box.
    for v in v0..=v1 {
        for u in u1 + 1..W {
            assert_ne!(f.depth[v * W + u], 0, "({u}, {v})");
        }
    }
}

#[test]
fn discontinuities_get_an_invalid_band_on_the_far_side() {
    let (f, [u0, u1, v0, v1]) = box_scene(NoiseConfig {
        subpixel_rms_px: 0.0,
        edge_band_px: 1,
        ..axial_only()
    });
    let at = |u: usize, v: usize| f.depth[v * W + u];
    let vm = (v0 + v1) / 2;
    let um = (u0 + u1) / 2;
    // Just outside the top face, on the floor: invalid; just inside: valid.
    assert_eq!(at(u0 - 1, vm), 0);
    assert_eq!(at(u1 + 1, vm), 0);
    assert_eq!(at(um, v0 - 1), 0);
    assert_eq!(at(um, v1 + 1), 0);
    assert_eq!(at(u0, vm), 700);
    assert_eq!(at(u1, vm), 700);
    assert_eq!(at(u0 - 2, vm), 1000);
    let band = f.depth.iter().filter(|&&d| d == 0).count();
    let perimeter = 2 * (u1 - u0 + 1) + 2 * (v1 - v0 + 1);
    assert!(
        (band as i64 - perimeter as i64).abs() <= 8,
        "{band} band pixels for a perimeter of {perimeter}"
    );
}

#[test]
fn lateral_jitter_moves_edges_by_one_pixel() {
    let (f, [u0, u1, v0, v1]) = box_scene(NoiseConfig {
        subpixel_rms_px: 0.0,
        lateral_jitter_prob: 0.5,
        ..axial_only()
    });
    let (mut moved, mut edge_pixels) = (0, 0);
    for v in 0..CAM.height as usize {
        for u in 0..W {
            let inside = (u0..=u1).contains(&u) && (v0..=v1).contains(&v);
            let truth = if inside { 700 } else { 1000 };
            let d = f.depth[v * W + u];
            let near_edge = u + 1 >= u0 && u <= u1 + 1 && v + 1 >= v0 && v <= v1 + 1 && {
                let on_u = u + 1 == u0 || u == u0 || u == u1 || u == u1 + 1;
                let on_v = v + 1 == v0 || v == v0 || v == v1 || v == v1 + 1;
                on_u || on_v
            };
            if near_edge {
                edge_pixels += 1;
                assert!(d == 700 || d == 1000, "({u}, {v}): {d}");
                moved += usize::from(d != truth);
            } else {
                assert_eq!(d, truth, "({u}, {v}) away from the edges must not move");
            }
        }
    }
    // Half the edge pixels jitter, a quarter of those towards the other side... roughly 1/8
    // to 1/4 of the edge pixels change side.
    let frac = moved as f64 / edge_pixels as f64;
    assert!(
        (0.08..0.3).contains(&frac),
        "{moved} of {edge_pixels} edge pixels moved"
    );
    assert_eq!(f.stats.noise.jittered, f.stats.noise.jittered.max(moved));
}

#[test]
fn dropouts_follow_the_surface_class() {
    for (surface, p) in [("dark", 0.3), ("specular", 0.5), ("matte", 0.0)] {
        let s = scene(&FLOOR.replace("support = true", &format!("surface = \"{surface}\"")));
        let f = capture(&s, NoiseConfig::default(), &looking_down(0.8), 3);
        let lost = f.depth.iter().filter(|&&d| d == 0).count() as f64 / f.depth.len() as f64;
        assert!(
            (lost - p).abs() < 0.01,
            "{surface}: {lost} lost, expected {p}"
        );
    }
}

#[test]
fn noise_off_has_no_invalid_pixels_on_a_plain_plane() {
    let s = scene(FLOOR);
    let pose = look_at(
        &Point3::new(-0.5, 0.3, 1.0),
        &Point3::new(0.4, 0.0, 0.0),
        &Vector3::z(),
    )
    .unwrap();
    let f = capture(&s, NoiseConfig::disabled(), &pose, 0);
    assert!(f.depth.iter().all(|&d| d != 0));
    assert_eq!(f.stats.valid_pixels, f.depth.len());
}

#[test]
fn depths_outside_the_valid_range_are_invalid() {
    let s = scene(FLOOR);
    for noise in [NoiseConfig::disabled(), NoiseConfig::default()] {
        for h in [0.15, 4.2] {
            let f = capture(&s, noise.clone(), &looking_down(h), 0);
            assert!(f.depth.iter().all(|&d| d == 0), "height {h}");
            // Labels are geometric truth, independent of the sensor's range.
            assert!(f.labels.iter().all(|&l| l == 1));
        }
    }
}

#[test]
fn a_fixed_seed_is_deterministic() {
    let s = camera_ingest::Scene::load(&common::config_dir().join("scenes/clutter.toml")).unwrap();
    let pose = look_at(
        &Point3::new(0.2, 0.0, 0.75),
        &Point3::new(0.65, 0.0, 0.0),
        &Vector3::z(),
    )
    .unwrap();
    let a = capture(&s, NoiseConfig::default(), &pose, 7);
    let b = capture(&s, NoiseConfig::default(), &pose, 7);
    assert_eq!(a.depth, b.depth);
    assert_eq!(a.labels, b.labels);
    let other_frame = capture(&s, NoiseConfig::default(), &pose, 8);
    assert_ne!(a.depth, other_frame.depth);
    let other_seed = capture(
        &s,
        NoiseConfig {
            seed: 99,
            ..NoiseConfig::default()
        },
        &pose,
        7,
    );
    assert_ne!(a.depth, other_seed.depth);
    assert_eq!(a.labels, other_seed.labels);
    // Every noise component acted on the clutter scene.
    let n = a.stats.noise;
    assert!(
        n.shadow > 0 && n.jittered > 0 && n.edge_band > 0 && n.dropout > 0,
        "{n:?}"
    );
}
