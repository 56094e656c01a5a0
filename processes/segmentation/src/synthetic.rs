//! Analytic test scenes: boxes standing on a finite table, seen obliquely by a pinhole
//! camera, ray-cast exactly (depth rounded to millimetres like a real sensor's output).

use crate::Intrinsics;

/// A box standing on the table, in table coordinates (metres): `centre` along the table's
/// x (right) and forward axes, `half` extents along them, `height` above the table.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TableBox {
    /// Centre on the table, `[right, forward]`.
    pub centre: [f64; 2],
    /// Half extents, `[right, forward]`.
    pub half: [f64; 2],
    /// Height above the table.
    pub height: f64,
}

/// A rendered scene.
#[derive(Debug, Clone)]
pub struct SyntheticScene {
    /// Image width, pixels.
    pub width: usize,
    /// Image height, pixels.
    pub height: usize,
    /// Camera intrinsics.
    pub intrinsics: Intrinsics,
    /// Depth, millimetres, 0 where the ray hits nothing.
    pub depth_mm: Vec<u16>,
    /// What each pixel sees: 0 nothing, 1 table, `2 + i` box `i` (OSD's label scheme).
    pub truth: Vec<u16>,
}

/// The default scene: two boxes on a 1 m x 1 m table whose centre is 1 m in front of the
/// camera, which looks down on it at 50 degrees; Kinect-like intrinsics for the image size.
pub fn two_boxes_on_table(width: usize, height: usize) -> SyntheticScene {
    let boxes = [
        TableBox {
            centre: [-0.12, 0.0],
            half: [0.06, 0.05],
            height: 0.12,
        },
        TableBox {
            centre: [0.10, 0.06],
            half: [0.05, 0.08],
            height: 0.08,
        },
    ];
    let f = 525.0 * width as f64 / 640.0;
    let intrinsics = Intrinsics {
        fx: f,
        fy: f,
        cx: (width as f64 - 1.0) / 2.0,
        cy: (height as f64 - 1.0) / 2.0,
    };
    render(width, height, intrinsics, 50f64.to_radians(), 1.0, &boxes)
}

/// Renders `boxes` on a 1 m x 1 m table whose centre lies `distance_m` along the optical
/// axis; the optical axis makes the angle `elevation` with the table plane.
pub fn render(
    width: usize,
    height: usize,
    intrinsics: Intrinsics,
    elevation: f64,
    distance_m: f64,
    boxes: &[TableBox],
) -> SyntheticScene {
    // Table axes in the camera's optical frame (x right, y down, z forward).
    let (s, c) = elevation.sin_cos();
    let right = [1.0, 0.0, 0.0];
    let forward = [0.0, -s, c];
    let up = [0.0, -c, -s];
    let origin = [0.0, 0.0, distance_m];
    let dot = |a: [f64; 3], b: [f64; 3]| a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
    // Table coordinates of `origin + t * d - origin` are linear in t: coord(t) = t*a - b.
    let axes = [right, forward, up];
    let mut depth_mm = vec![0u16; width * height];
    let mut truth = vec![0u16; width * height];
    for v in 0..height {
        for u in 0..width {
            let d = [
                (u as f64 - intrinsics.cx) / intrinsics.fx,
                (v as f64 - intrinsics.cy) / intrinsics.fy,
                1.0,
            ];
            let a = axes.map(|e| dot(d, e));
            let b = axes.map(|e| dot(origin, e));
            let mut best = (f64::INFINITY, 0u16);
            // Table: up coordinate 0, inside the 1 m square.
            if a[2].abs() > 1e-12 {
                let t = b[2] / a[2];
                let (x, y) = (t * a[0] - b[0], t * a[1] - b[1]);
                if t > 0.0 && x.abs() <= 0.5 && y.abs() <= 0.5 {
                    best = (t, 1);
                }
            }
            for (k, bx) in boxes.iter().enumerate() {
                let lo = [bx.centre[0] - bx.half[0], bx.centre[1] - bx.half[1], 0.0];
                let hi = [
                    bx.centre[0] + bx.half[0],
                    bx.centre[1] + bx.half[1],
                    bx.height,
                ];
                let (mut t0, mut t1) = (0.0f64, f64::INFINITY);
                for ax in 0..3 {
                    if a[ax].abs() < 1e-12 {
                        let x = -b[ax];
                        if x < lo[ax] || x > hi[ax] {
                            t0 = f64::INFINITY;
                        }
                        continue;
                    }
                    let ta = (lo[ax] + b[ax]) / a[ax];
                    let tb = (hi[ax] + b[ax]) / a[ax];
                    t0 = t0.max(ta.min(tb));
                    t1 = t1.min(ta.max(tb));
                }
                if t0 <= t1 && t0 > 0.0 && t0 < best.0 {
                    best = (t0, 2 + k as u16);
                }
            }
            if best.1 != 0 {
                let i = v * width + u;
                // d_z = 1, so the ray parameter is the depth along the optical axis.
                depth_mm[i] = (best.0 * 1000.0).round().clamp(1.0, 65_535.0) as u16;
                truth[i] = best.1;
            }
        }
    }
    SyntheticScene {
        width,
        height,
        intrinsics,
        depth_mm,
        truth,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scene_shows_table_and_both_boxes_at_plausible_depths() {
        let s = two_boxes_on_table(640, 480);
        let count = |l: u16| s.truth.iter().filter(|&&t| t == l).count();
        assert!(count(1) > 100_000, "table {}", count(1));
        assert!(
            count(2) > 5_000 && count(3) > 5_000,
            "{} {}",
            count(2),
            count(3)
        );
        let (mut lo, mut hi) = (u16::MAX, 0);
        for &d in s.depth_mm.iter().filter(|&&d| d > 0) {
            lo = lo.min(d);
            hi = hi.max(d);
        }
        assert!(lo > 500 && hi < 1600, "{lo}..{hi}");
        // The centre pixel sees the table centre at 1 m.
        let c = 240 * 640 + 320;
        assert!(
            (s.depth_mm[c] as i32 - 1000).abs() <= 3,
            "{}",
            s.depth_mm[c]
        );
    }
}
