//! Giving an object back the flank its support took.
//!
//! Geometric segmentation cuts a low object (a rope, a tape roll lying flat, a pipe) from the
//! floor or table it lies on along the concave crease; on a fused 5 mm map the crease is
//! rounded, and the object's lower flank (up to about half its height) often carries the
//! support's label. For the hand search those points are another object between the fingers:
//! the fingertips must stop before them, above the object's equator, and every hand fails.
//!
//! The support is recognised by its shape, not its label alone: a scene label whose points
//! lie on one plane (at least `inlier_share` of them within `plane_tol_m` of a plane fitted
//! robustly to them) is a support. Its points that stand off that plane by more than
//! `plane_tol_m` on the object's side and are connected to the segment (a chain of points,
//! each within `step_m` of the last, starting at a segment point, never farther than
//! `reach_m` from the segment) are given to the segment. Points on the plane stay the
//! support's: the fingertips still stop clear of the floor.

use nalgebra::{Matrix3, Point3, SymmetricEigen, Vector3};
use serde::Deserialize;
use shared_types::map_service::SurfacePoint;

use crate::cloud::Grid;

/// `[support]` of `config/grasp_detection.toml`.
#[derive(Debug, Clone, Copy, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct SupportParams {
    /// Off for `false`: the map's labels are taken as they are.
    pub reclaim_flank: bool,
    /// A label needs at least this many scene points to be considered a support.
    pub min_points: usize,
    /// Distance to the fitted plane within which a point is on it, m.
    pub plane_tol_m: f64,
    /// Share of a label's points on its plane for it to be a support, `(0, 1]`.
    pub inlier_share: f64,
    /// Largest gap between points of a flank chain, m.
    pub step_m: f64,
    /// Flank points stay within this distance of the segment's own points, m.
    pub reach_m: f64,
}

impl Default for SupportParams {
    fn default() -> Self {
        Self {
            reclaim_flank: true,
            min_points: 200,
            plane_tol_m: 0.003,
            inlier_share: 0.8,
            step_m: 0.006,
            reach_m: 0.02,
        }
    }
}

impl SupportParams {
    /// Checks the ranges; the error names the key.
    pub fn validate(&self) -> Result<(), String> {
        let pos = |v: f64| v.is_finite() && v > 0.0;
        if !pos(self.plane_tol_m) {
            return Err(format!(
                "support.plane_tol_m must be > 0, got {}",
                self.plane_tol_m
            ));
        }
        if !(self.inlier_share > 0.0 && self.inlier_share <= 1.0) {
            return Err(format!(
                "support.inlier_share must be in (0, 1], got {}",
                self.inlier_share
            ));
        }
        if !pos(self.step_m) || !pos(self.reach_m) {
            return Err(format!(
                "support.step_m and support.reach_m must be > 0, got {} and {}",
                self.step_m, self.reach_m
            ));
        }
        Ok(())
    }
}

/// A plane `n . p = d` with unit `n`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: Vector3<f64>,
    /// Offset along the normal, m.
    pub offset: f64,
}

impl Plane {
    /// Signed distance of `p`, m.
    pub fn distance(&self, p: &Point3<f64>) -> f64 {
        self.normal.dot(&p.coords) - self.offset
    }
}

/// Least-squares plane of `points` (the smallest principal axis through the centroid).
fn fit(points: &[Point3<f64>]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let c = points.iter().map(|p| p.coords).sum::<Vector3<f64>>() / points.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - c;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let i = eig.eigenvalues.imin();
    let n = eig.eigenvectors.column(i).into_owned();
    let n = n.try_normalize(1e-12)?;
    Some(Plane {
        normal: n,
        offset: n.dot(&c),
    })
}

/// The plane `points` lie on, when at least `share` of them are within `tol` of it: a
/// least-squares fit refined on its inliers (trimming the points off it, e.g. the creases
/// where objects stand on it).
pub fn support_plane(points: &[Point3<f64>], tol: f64, share: f64) -> Option<Plane> {
    let mut plane = fit(points)?;
    let mut inliers: Vec<Point3<f64>> = Vec::with_capacity(points.len());
    // Start wide (the first fit is pulled by the off-plane points), then narrow to `tol`.
    for band in [8.0 * tol, 4.0 * tol, 2.0 * tol, tol] {
        inliers.clear();
        inliers.extend(points.iter().filter(|p| plane.distance(p).abs() <= band));
        plane = fit(&inliers)?;
    }
    let on = points
        .iter()
        .filter(|p| plane.distance(p).abs() <= tol)
        .count();
    (on as f64 >= share * points.len() as f64).then_some(plane)
}

/// What [`reclaim_flank`] did.
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct FlankStats {
    /// Scene labels recognised as planar supports.
    pub supports: usize,
    /// Scene points given to the segment.
    pub reclaimed: usize,
}

/// Moves the support's off-plane points connected to `segment` from `scene` into `segment`
/// (see the module doc), relabelled as the segment's. Both are world-frame map points.
pub fn reclaim_flank(
    segment: &mut Vec<SurfacePoint>,
    scene: &mut Vec<SurfacePoint>,
    params: &SupportParams,
) -> FlankStats {
    let mut stats = FlankStats::default();
    if !params.reclaim_flank || segment.is_empty() || scene.is_empty() {
        return stats;
    }
    let pt = |p: &SurfacePoint| Point3::from(p.position_m.map(f64::from));
    let seg_centroid =
        segment.iter().map(|p| pt(p).coords).sum::<Vector3<f64>>() / segment.len() as f64;
    let mut labels: Vec<u32> = scene.iter().map(|p| p.label).collect();
    labels.sort_unstable();
    labels.dedup();
    // Scene point index -> candidate flank point (off a support plane, on the object's side).
    let mut candidate = vec![false; scene.len()];
    for &label in &labels {
        let idx: Vec<usize> = (0..scene.len())
            .filter(|&i| scene[i].label == label)
            .collect();
        if idx.len() < params.min_points {
            continue;
        }
        let pts: Vec<Point3<f64>> = idx.iter().map(|&i| pt(&scene[i])).collect();
        let Some(plane) = support_plane(&pts, params.plane_tol_m, params.inlier_share) else {
            continue;
        };
        stats.supports += 1;
        // The object lies on the side of the plane its centroid is on.
        let side = plane.distance(&Point3::from(seg_centroid)).signum();
        for (&i, p) in idx.iter().zip(&pts) {
            if plane.distance(p) * side > params.plane_tol_m {
                candidate[i] = true;
            }
        }
    }
    if !candidate.iter().any(|&c| c) {
        return stats;
    }
    // Grow from the segment through candidate points (chains of steps <= step_m), within
    // reach_m of the segment.
    let seg_pts: Vec<Point3<f64>> = segment.iter().map(pt).collect();
    let seg_grid = Grid::new(&seg_pts, params.reach_m);
    let (ids, cand_pts): (Vec<usize>, Vec<Point3<f64>>) = (0..scene.len())
        .filter(|&i| candidate[i])
        .map(|i| (i, pt(&scene[i])))
        .filter(|(_, p)| seg_grid.any_within(&seg_pts, p, params.reach_m))
        .unzip();
    let cand_grid = Grid::new(&cand_pts, params.step_m);
    let mut reached = vec![false; cand_pts.len()];
    let mut frontier = seg_pts;
    let mut near = Vec::new();
    while let Some(q) = frontier.pop() {
        near.clear();
        cand_grid.within(&cand_pts, &q, params.step_m, &mut near);
        for &k in &near {
            if !reached[k as usize] {
                reached[k as usize] = true;
                frontier.push(cand_pts[k as usize]);
            }
        }
    }
    let mut taken = vec![false; scene.len()];
    for (k, &i) in ids.iter().enumerate() {
        taken[i] = reached[k];
    }
    let label = segment[0].label;
    let mut kept = Vec::with_capacity(scene.len());
    for (i, p) in scene.drain(..).enumerate() {
        if taken[i] {
            segment.push(SurfacePoint { label, ..p });
            stats.reclaimed += 1;
        } else {
            kept.push(p);
        }
    }
    *scene = kept;
    stats
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sp(x: f64, y: f64, z: f64, label: u32) -> SurfacePoint {
        SurfacePoint {
            position_m: [x as f32, y as f32, z as f32],
            normal: [0.0, 0.0, 1.0],
            label,
            ..Default::default()
        }
    }

    /// A floor (label 1) at z = 0 with a rope of radius 10 mm along x at y = 0: the upper
    /// half labelled 2 (the segment), the lower flank (z in (3, 10) mm) labelled 1 like the
    /// floor, as a fused map's crease gives it; and a box (label 3) 5 cm away.
    fn rope_on_floor() -> (Vec<SurfacePoint>, Vec<SurfacePoint>) {
        let (mut seg, mut scene) = (Vec::new(), Vec::new());
        let r = 0.01;
        for i in 0..60 {
            for j in 0..60 {
                let (x, y) = (-0.15 + i as f64 * 0.005, -0.15 + j as f64 * 0.005);
                if y.abs() > r {
                    scene.push(sp(x, y, 0.0, 1));
                }
            }
        }
        for i in 0..40 {
            let x = -0.1 + i as f64 * 0.005;
            for k in 0..24 {
                let a = std::f64::consts::TAU * k as f64 / 24.0;
                let (y, z) = (r * a.cos(), r + r * a.sin());
                if z >= r {
                    seg.push(sp(x, y, z, 2));
                } else if z > 0.003 {
                    scene.push(sp(x, y, z, 1));
                }
            }
        }
        for i in 0..10 {
            for k in 0..10 {
                scene.push(sp(
                    0.05 + i as f64 * 0.004,
                    0.05,
                    0.004 + k as f64 * 0.004,
                    3,
                ));
            }
        }
        (seg, scene)
    }

    #[test]
    fn a_plane_is_found_through_its_creases_and_a_curved_label_is_no_support() {
        let (_, scene) = rope_on_floor();
        let floor: Vec<Point3<f64>> = scene
            .iter()
            .filter(|p| p.label == 1)
            .map(|p| Point3::from(p.position_m.map(f64::from)))
            .collect();
        let plane = support_plane(&floor, 0.003, 0.8).expect("the floor is a support");
        assert!(
            plane.normal.z.abs() > 0.999 && plane.offset.abs() < 1e-3,
            "{plane:?}"
        );
        // A cylinder's surface is no plane.
        let tube: Vec<Point3<f64>> = (0..400)
            .map(|k| {
                let a = std::f64::consts::TAU * (k % 40) as f64 / 40.0;
                Point3::new(0.05 * a.cos(), 0.05 * a.sin(), 0.01 * (k / 40) as f64)
            })
            .collect();
        assert!(support_plane(&tube, 0.003, 0.8).is_none());
    }

    #[test]
    fn the_lower_flank_goes_back_to_the_rope_and_the_floor_and_the_box_stay() {
        let (mut seg, mut scene) = rope_on_floor();
        let flank = scene
            .iter()
            .filter(|p| p.label == 1 && p.position_m[2] > 0.003)
            .count();
        let (n_seg, n_scene) = (seg.len(), scene.len());
        let stats = reclaim_flank(&mut seg, &mut scene, &SupportParams::default());
        assert_eq!(stats.supports, 1, "the box is too small to count");
        assert_eq!(stats.reclaimed, flank, "{stats:?}");
        assert_eq!(seg.len(), n_seg + flank);
        assert_eq!(scene.len(), n_scene - flank);
        assert!(seg.iter().all(|p| p.label == 2));
        assert!(
            scene
                .iter()
                .all(|p| p.position_m[2] <= 0.003 || p.label == 3)
        );
        // Switched off: nothing moves.
        let (mut seg, mut scene) = rope_on_floor();
        let off = SupportParams {
            reclaim_flank: false,
            ..SupportParams::default()
        };
        assert_eq!(
            reclaim_flank(&mut seg, &mut scene, &off),
            FlankStats::default()
        );
        assert_eq!(seg.len(), n_seg);
    }

    #[test]
    fn off_plane_support_points_out_of_reach_stay_the_supports() {
        let (mut seg, mut scene) = rope_on_floor();
        // A bump of floor-labelled points 6 cm from the rope: off the plane, not connected.
        for k in 0..5 {
            scene.push(sp(0.0, 0.07 + k as f64 * 0.004, 0.008, 1));
        }
        let stats = reclaim_flank(&mut seg, &mut scene, &SupportParams::default());
        assert!(stats.reclaimed > 0);
        assert_eq!(
            scene
                .iter()
                .filter(|p| p.label == 1 && p.position_m[1] > 0.06 && p.position_m[2] > 0.003)
                .count(),
            5
        );
    }

    #[test]
    fn bad_values_name_the_key() {
        let p = SupportParams {
            inlier_share: 1.5,
            ..SupportParams::default()
        };
        assert!(p.validate().unwrap_err().contains("support.inlier_share"));
    }
}
