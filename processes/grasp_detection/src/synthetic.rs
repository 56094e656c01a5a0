//! Analytic test scenes for tests and benchmarks: sampled object surfaces and a ground plane
//! in the robot base frame (x forward, z up), as a fused map would deliver them.

use nalgebra::Point3;

/// Points on the closed surface of an upright cylinder (a can, a pipe standing up): side
/// and top, `n` points in total, centre of the bottom at `at`.
pub fn cylinder(at: Point3<f64>, radius: f64, height: f64, n: usize) -> Vec<Point3<f64>> {
    let side = n * 9 / 10;
    let rings =
        ((side as f64 * height / (std::f64::consts::TAU * radius)).sqrt()).max(2.0) as usize;
    let per_ring = (side / rings).max(8);
    let mut v = Vec::with_capacity(n);
    for r in 0..rings {
        let z = height * (r as f64 + 0.5) / rings as f64;
        for k in 0..per_ring {
            let a = std::f64::consts::TAU * (k as f64 + 0.5 * (r % 2) as f64) / per_ring as f64;
            v.push(Point3::new(
                at.x + radius * a.cos(),
                at.y + radius * a.sin(),
                at.z + z,
            ));
        }
    }
    // The top disc, on a sunflower spiral.
    let top = n.saturating_sub(v.len());
    for k in 0..top {
        let rr = radius * ((k as f64 + 0.5) / top as f64).sqrt();
        let a = k as f64 * 2.399_963_229_728_653;
        v.push(Point3::new(
            at.x + rr * a.cos(),
            at.y + rr * a.sin(),
            at.z + height,
        ));
    }
    v
}

/// A square patch of ground at height `z`, `half` m around `(cx, cy)`, spacing `step` m.
pub fn ground(cx: f64, cy: f64, z: f64, half: f64, step: f64) -> Vec<Point3<f64>> {
    let n = (2.0 * half / step) as i64;
    let mut v = Vec::new();
    for i in 0..=n {
        for j in 0..=n {
            v.push(Point3::new(
                cx - half + i as f64 * step,
                cy - half + j as f64 * step,
                z,
            ));
        }
    }
    v
}
