//! Random scenes in camera ingest's scene format: one target object and up to three clutter
//! objects on a flat ground plane (z = 0), each object from one of the families the rescue
//! robot meets: boxes, cans, pipes, tape rolls, rings, rope-like capsule chains and
//! irregular debris (a cluster of tilted boxes labelled as one instance).

use std::fmt::Write;

use camera_ingest::scene::PoseSpec;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};
use rand::{Rng, SeedableRng};

/// The object families, by index (`kind` in the data sets).
pub const KINDS: [&str; 7] = [
    "box",
    "can",
    "pipe",
    "tape_roll",
    "ring",
    "rope_chain",
    "debris",
];

/// A generated scene.
#[derive(Debug, Clone)]
pub struct SceneSpec {
    /// Scene file text (camera ingest's format).
    pub toml: String,
    /// Instance name of the target object (`o0`).
    pub target_instance: String,
    /// Family of the target.
    pub target_kind: u8,
    /// Centre of the target's footprint, at mid-height.
    pub target_centre: Point3<f64>,
    /// Horizontal radius of the target's footprint.
    pub target_radius: f64,
}

fn fmt3(v: [f64; 3]) -> String {
    format!("[{:.6}, {:.6}, {:.6}]", v[0], v[1], v[2])
}

fn pose_toml(iso: &Isometry3<f64>) -> String {
    let p = PoseSpec::from_isometry(iso);
    format!(
        "{{ position_m = {}, rpy_deg = {} }}",
        fmt3(p.position_m),
        fmt3(p.rpy_deg)
    )
}

fn rpy(r: f64, p: f64, y: f64) -> UnitQuaternion<f64> {
    UnitQuaternion::from_euler_angles(r.to_radians(), p.to_radians(), y.to_radians())
}

fn local(pos: [f64; 3], rot: UnitQuaternion<f64>) -> Isometry3<f64> {
    Isometry3::from_parts(Translation3::new(pos[0], pos[1], pos[2]), rot)
}

/// Appends the primitives of one object of family `kind` at `(x, y)` with yaw `yaw` (deg);
/// returns its horizontal radius and height.
fn object(
    rng: &mut impl Rng,
    out: &mut String,
    instance: &str,
    kind: usize,
    x: f64,
    y: f64,
    yaw: f64,
) -> (f64, f64) {
    let world = local([x, y, 0.0], rpy(0.0, 0.0, yaw));
    let surface = match rng.random_range(0..10) {
        0..6 => "matte",
        6..8 => "dark",
        _ => "specular",
    };
    let mut k = 0;
    let mut prim = |out: &mut String, pose: Isometry3<f64>, body: String| {
        writeln!(
            out,
            "\n[[objects]]\nname = \"{instance}_{k}\"\ninstance = \"{instance}\"\nsurface = \"{surface}\"\npose = {}\n{body}",
            pose_toml(&(world * pose))
        )
        .expect("string");
        k += 1;
    };
    let up = UnitQuaternion::identity();
    let lying = rpy(90.0, 0.0, 0.0);
    match kind {
        0 => {
            let s = [
                rng.random_range(0.02..0.14),
                rng.random_range(0.02..0.14),
                rng.random_range(0.015..0.10),
            ];
            prim(
                out,
                local([0.0, 0.0, s[2] / 2.0], up),
                format!("shape = \"box\"\nsize_m = {}", fmt3(s)),
            );
            (0.5 * (s[0] * s[0] + s[1] * s[1]).sqrt(), s[2])
        }
        1..=3 => {
            let (r, ri, len, upright) = match kind {
                1 => (
                    rng.random_range(0.015..0.045),
                    0.0,
                    rng.random_range(0.05..0.20),
                    rng.random_bool(0.5),
                ),
                2 => {
                    let r = rng.random_range(0.02..0.055);
                    (
                        r,
                        r - rng.random_range(0.003..0.012),
                        rng.random_range(0.10..0.40),
                        rng.random_bool(0.2),
                    )
                }
                _ => {
                    let r = rng.random_range(0.035..0.06);
                    (
                        r,
                        r - rng.random_range(0.01..0.025),
                        rng.random_range(0.02..0.05),
                        rng.random_bool(0.7),
                    )
                }
            };
            let body = format!(
                "shape = \"cylinder\"\nradius_m = {r:.6}\ninner_radius_m = {ri:.6}\nlength_m = {len:.6}"
            );
            if upright {
                prim(out, local([0.0, 0.0, len / 2.0], up), body);
                (r, len)
            } else {
                prim(out, local([0.0, 0.0, r], lying), body);
                (0.5 * len.hypot(2.0 * r), 2.0 * r)
            }
        }
        4 => {
            let major = rng.random_range(0.03..0.06);
            let minor = rng.random_range(0.008..0.02);
            prim(
                out,
                local([0.0, 0.0, minor], up),
                format!(
                    "shape = \"torus\"\nmajor_radius_m = {major:.6}\nminor_radius_m = {minor:.6}"
                ),
            );
            (major + minor, 2.0 * minor)
        }
        5 => {
            let r = rng.random_range(0.006..0.015);
            let n = rng.random_range(4..=8);
            let mut pts = vec![[0.0, 0.0, r]];
            let mut dir = 0.0f64;
            for _ in 1..n {
                dir += rng.random_range(-40.0f64..40.0).to_radians();
                let step = rng.random_range(0.03..0.05);
                let last = pts[pts.len() - 1];
                pts.push([last[0] + step * dir.cos(), last[1] + step * dir.sin(), r]);
            }
            let c = pts.iter().fold([0.0; 2], |a, p| [a[0] + p[0], a[1] + p[1]]);
            let c = [c[0] / n as f64, c[1] / n as f64];
            let list: Vec<String> = pts
                .iter()
                .map(|p| fmt3([p[0] - c[0], p[1] - c[1], p[2]]))
                .collect();
            let rad = pts
                .iter()
                .map(|p| (p[0] - c[0]).hypot(p[1] - c[1]))
                .fold(0.0, f64::max)
                + r;
            // The chain's points are in the object frame: the world pose carries the placement.
            prim(
                out,
                Isometry3::identity(),
                format!(
                    "shape = \"capsule_chain\"\nradius_m = {r:.6}\npoints_m = [{}]",
                    list.join(", ")
                ),
            );
            (rad, 2.0 * r)
        }
        _ => {
            let n = rng.random_range(2..=4);
            let mut rad: f64 = 0.0;
            let mut top: f64 = 0.0;
            for _ in 0..n {
                let s = [
                    rng.random_range(0.01..0.08),
                    rng.random_range(0.01..0.08),
                    rng.random_range(0.008..0.05),
                ];
                let rot = rpy(
                    rng.random_range(-35.0..35.0),
                    rng.random_range(-35.0..35.0),
                    rng.random_range(0.0..180.0),
                );
                // Lowest point of the rotated box at z = 0 (some rest on the others).
                let m = rot.to_rotation_matrix();
                let hz: f64 = (0..3).map(|i| m[(2, i)].abs() * s[i] / 2.0).sum();
                let off = [
                    rng.random_range(-0.035..0.035),
                    rng.random_range(-0.035..0.035),
                ];
                let lift = rng.random_range(0.0..0.02);
                prim(
                    out,
                    local([off[0], off[1], hz + lift], rot),
                    format!("shape = \"box\"\nsize_m = {}", fmt3(s)),
                );
                rad = rad.max(off[0].hypot(off[1]) + 0.5 * s[0].hypot(s[1]));
                top = top.max(2.0 * hz + lift);
            }
            (rad, top)
        }
    }
}

/// A random scene: `object_rng` decides the target object's family, shape and surface (the
/// same object in every scene of it), `rng` its placement, the clutter and everything else.
pub fn random_scene(object_rng: &mut impl Rng, rng: &mut impl Rng, name: &str) -> SceneSpec {
    let mut toml = format!(
        "[scene]\nname = \"{name}\"\ntessellation_tolerance_m = 0.0005\n\n[[objects]]\nname = \"ground\"\nshape = \"plane\"\nsupport = true\nsurface = \"matte\"\nextent_m = [1.6, 1.6]\npose = {{ position_m = [0.55, 0.0, 0.0] }}\n"
    );
    let kind = object_rng.random_range(0..KINDS.len());
    let (tx, ty) = (rng.random_range(0.45..0.65), rng.random_range(-0.15..0.15));
    let yaw = rng.random_range(0.0..360.0);
    let (radius, height) = object(object_rng, &mut toml, "o0", kind, tx, ty, yaw);
    let clutter = rng.random_range(0..=3);
    let mut placed = vec![(tx, ty, radius)];
    for c in 0..clutter {
        let ck = rng.random_range(0..KINDS.len());
        // Clutter next to the target, footprints (roughly) apart.
        let mut tmp = String::new();
        let mut sub = rand_chacha::ChaCha8Rng::from_rng(&mut *rng);
        let probe = {
            let mut s2 = sub.clone();
            object(&mut s2, &mut String::new(), "probe", ck, 0.0, 0.0, 0.0).0
        };
        let mut spot = None;
        for _ in 0..10 {
            let a: f64 = rng.random_range(0.0..std::f64::consts::TAU);
            let d = radius + probe + rng.random_range(0.005..0.08);
            let (x, y) = (tx + d * a.cos(), ty + d * a.sin());
            if placed
                .iter()
                .all(|&(px, py, pr)| (x - px).hypot(y - py) > pr + probe)
            {
                spot = Some((x, y));
                break;
            }
        }
        if let Some((x, y)) = spot {
            let cyaw = rng.random_range(0.0..360.0);
            object(&mut sub, &mut tmp, &format!("c{c}"), ck, x, y, cyaw);
            toml.push_str(&tmp);
            placed.push((x, y, probe));
        }
    }
    SceneSpec {
        toml,
        target_instance: "o0".into(),
        target_kind: kind as u8,
        target_centre: Point3::new(tx, ty, 0.5 * height),
        target_radius: radius,
    }
}

/// Camera positions looking at `target` from `views` directions `spread_deg` apart in azimuth
/// around a random start (each jittered by up to ±15° when more than one), 0.35–0.65 m away,
/// 35–80° above the horizon.
pub fn camera_eyes(
    rng: &mut impl Rng,
    target: &Point3<f64>,
    views: usize,
    spread_deg: f64,
) -> Vec<Point3<f64>> {
    let az0: f64 = rng.random_range(0.0..360.0);
    (0..views)
        .map(|i| {
            let jitter = if views > 1 {
                rng.random_range(-15.0..15.0)
            } else {
                0.0
            };
            let az = (az0 + spread_deg * i as f64 + jitter).to_radians();
            let el: f64 = rng.random_range(35.0f64..80.0).to_radians();
            let d = rng.random_range(0.35..0.65);
            target + Vector3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()) * d
        })
        .collect()
}
