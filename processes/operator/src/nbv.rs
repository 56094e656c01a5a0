//! Next-best-view selection by expected information gain over the area's unknown voxels.
//!
//! [`AreaGrid`] is a coarse occupancy grid of the area of interest's bounding cube (cells
//! unknown, free or occupied; only cells whose centre lies in the sphere count). Depth frames
//! update it by ray-casting every `stride`-th pixel from the camera (cells passed are free,
//! the cell of the measurement occupied). The gain of a view is the number of distinct unknown
//! cells in the sphere that its rays (a `cols × rows` grid over the field of view) reach before
//! an occupied cell: each unknown cell is one bit of entropy (p = 0.5), a known one none.
//! Rays walk the grid with the Amanatides–Woo voxel traversal.

use nalgebra::{Isometry3, Point3, Vector3};

use crate::procedure::AreaOfInterest;
use crate::views::ViewPose;

/// The state of one grid cell.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum CellState {
    /// Not observed.
    Unknown = 0,
    /// A ray passed through.
    Free = 1,
    /// A measurement ended here.
    Occupied = 2,
}

/// Pinhole model of the depth camera's rays for the gain.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct RayFan {
    /// Horizontal and vertical field of view, radians.
    pub fov_rad: [f64; 2],
    /// Rays across and down.
    pub rays: [usize; 2],
    /// Rays end here, metres.
    pub max_range_m: f64,
}

/// A depth image for [`AreaGrid::integrate_depth`].
#[derive(Debug, Clone, Copy)]
pub struct DepthView<'a> {
    /// Pixels, row-major, `width * height`.
    pub pixels: &'a [u16],
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Metres per unit.
    pub scale_m: f32,
    /// `fx, fy, cx, cy`, pixels.
    pub intrinsics: [f64; 4],
    /// Camera optical frame in the world.
    pub world_from_camera: Isometry3<f64>,
}

/// The coarse occupancy grid of an area of interest.
#[derive(Debug, Clone)]
pub struct AreaGrid {
    min: Vector3<f64>,
    voxel: f64,
    dims: [usize; 3],
    cells: Vec<CellState>,
    inside: Vec<bool>,
    inside_count: usize,
    stamp: Vec<u32>,
    epoch: u32,
}

impl AreaGrid {
    /// An all-unknown grid over `aoi`'s bounding cube with cells of `voxel_m`.
    pub fn new(aoi: &AreaOfInterest, voxel_m: f64) -> Self {
        let r = aoi.radius_m;
        let n = ((2.0 * r / voxel_m).ceil() as usize).max(1);
        let c = Vector3::from(aoi.center_m);
        let min = c - Vector3::repeat(n as f64 * voxel_m / 2.0);
        let dims = [n, n, n];
        let total = n * n * n;
        let mut inside = vec![false; total];
        for z in 0..n {
            for y in 0..n {
                for x in 0..n {
                    let p = min
                        + Vector3::new(x as f64 + 0.5, y as f64 + 0.5, z as f64 + 0.5) * voxel_m;
                    inside[x + n * (y + n * z)] = (p - c).norm() <= r;
                }
            }
        }
        let inside_count = inside.iter().filter(|b| **b).count();
        Self {
            min,
            voxel: voxel_m,
            dims,
            cells: vec![CellState::Unknown; total],
            inside,
            inside_count,
            stamp: vec![0; total],
            epoch: 0,
        }
    }

    /// Cells along each axis.
    pub fn dims(&self) -> [usize; 3] {
        self.dims
    }

    /// Cells whose centre lies in the sphere.
    pub fn inside_count(&self) -> usize {
        self.inside_count
    }

    /// Unknown cells in the sphere.
    pub fn unknown_count(&self) -> usize {
        self.cells
            .iter()
            .zip(&self.inside)
            .filter(|(c, i)| **i && **c == CellState::Unknown)
            .count()
    }

    /// Share of the sphere's cells still unknown.
    pub fn unknown_fraction(&self) -> f64 {
        self.unknown_count() as f64 / self.inside_count.max(1) as f64
    }

    /// The cell index of world point `p`, if inside the grid.
    pub fn index(&self, p: &Point3<f64>) -> Option<usize> {
        let l = (p.coords - self.min) / self.voxel;
        let mut ijk = [0usize; 3];
        for a in 0..3 {
            if l[a].is_nan() || l[a] < 0.0 || l[a] >= self.dims[a] as f64 {
                return None;
            }
            ijk[a] = l[a] as usize;
        }
        Some(self.flat(ijk))
    }

    fn flat(&self, [x, y, z]: [usize; 3]) -> usize {
        x + self.dims[0] * (y + self.dims[1] * z)
    }

    /// The state of the cell holding `p`.
    pub fn state_at(&self, p: &Point3<f64>) -> Option<CellState> {
        self.index(p).map(|i| self.cells[i])
    }

    /// Visits the cells a ray `origin + t·dir` (unit `dir`) crosses for `t` in `[0, t_end]`, in
    /// order, with the `t` at which it enters each; stops when `visit` returns false.
    pub fn traverse(
        &self,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        t_end: f64,
        mut visit: impl FnMut(usize, f64) -> bool,
    ) {
        let size = Vector3::new(
            self.dims[0] as f64,
            self.dims[1] as f64,
            self.dims[2] as f64,
        ) * self.voxel;
        let max = self.min + size;
        // Slab clipping to the grid's box.
        let (mut t0, mut t1) = (0.0f64, t_end);
        for a in 0..3 {
            if dir[a].abs() < 1e-12 {
                if origin[a] < self.min[a] || origin[a] >= max[a] {
                    return;
                }
            } else {
                let ta = (self.min[a] - origin[a]) / dir[a];
                let tb = (max[a] - origin[a]) / dir[a];
                t0 = t0.max(ta.min(tb));
                t1 = t1.min(ta.max(tb));
            }
        }
        if t0 >= t1 {
            return;
        }
        let p = origin.coords + dir * t0;
        let mut ijk = [0i64; 3];
        let mut step = [0i64; 3];
        let mut t_max = [f64::INFINITY; 3];
        let mut t_delta = [f64::INFINITY; 3];
        for a in 0..3 {
            let l = ((p[a] - self.min[a]) / self.voxel).floor() as i64;
            ijk[a] = l.clamp(0, self.dims[a] as i64 - 1);
            if dir[a] > 1e-12 {
                step[a] = 1;
                let boundary = self.min[a] + (ijk[a] + 1) as f64 * self.voxel;
                t_max[a] = t0 + (boundary - p[a]) / dir[a];
                t_delta[a] = self.voxel / dir[a];
            } else if dir[a] < -1e-12 {
                step[a] = -1;
                let boundary = self.min[a] + ijk[a] as f64 * self.voxel;
                t_max[a] = t0 + (boundary - p[a]) / dir[a];
                t_delta[a] = -self.voxel / dir[a];
            }
        }
        let mut t = t0;
        loop {
            let idx = self.flat([ijk[0] as usize, ijk[1] as usize, ijk[2] as usize]);
            if !visit(idx, t) {
                return;
            }
            let a = if t_max[0] <= t_max[1] && t_max[0] <= t_max[2] {
                0
            } else if t_max[1] <= t_max[2] {
                1
            } else {
                2
            };
            if t_max[a] > t1 {
                return;
            }
            t = t_max[a];
            ijk[a] += step[a];
            if ijk[a] < 0 || ijk[a] >= self.dims[a] as i64 {
                return;
            }
            t_max[a] += t_delta[a];
        }
    }

    /// Integrates one measurement: the camera at `origin` saw a surface at `end`.
    pub fn integrate_ray(&mut self, origin: &Point3<f64>, end: &Point3<f64>) {
        let v = end - origin;
        let len = v.norm();
        if len.is_nan() || len <= 1e-9 {
            return;
        }
        let dir = v / len;
        let end_idx = self.index(end);
        let mut updates: Vec<(usize, CellState)> = Vec::new();
        self.traverse(origin, &dir, len, |idx, _| {
            if Some(idx) == end_idx {
                updates.push((idx, CellState::Occupied));
                false
            } else {
                updates.push((idx, CellState::Free));
                true
            }
        });
        for (idx, s) in updates {
            // An occupied cell stays occupied (a grazing ray passes a surface cell's corner).
            if s == CellState::Occupied || self.cells[idx] == CellState::Unknown {
                self.cells[idx] = s;
            }
        }
    }

    /// Integrates every `stride`-th pixel (in both directions) of a depth image; pixels with
    /// no measurement or beyond `max_range_m` are skipped. Returns the rays cast.
    pub fn integrate_depth(
        &mut self,
        depth: &DepthView<'_>,
        stride: usize,
        max_range_m: f64,
    ) -> usize {
        let [fx, fy, cx, cy] = depth.intrinsics;
        if !(fx > 0.0 && fy > 0.0) || depth.pixels.len() < depth.width * depth.height {
            return 0;
        }
        let origin = Point3::from(depth.world_from_camera.translation.vector);
        let stride = stride.max(1);
        let mut n = 0;
        for v in (0..depth.height).step_by(stride) {
            for u in (0..depth.width).step_by(stride) {
                let raw = depth.pixels[v * depth.width + u];
                if raw == 0 {
                    continue;
                }
                let z = raw as f64 * depth.scale_m as f64;
                if z > max_range_m {
                    continue;
                }
                let pc = Point3::new((u as f64 - cx) * z / fx, (v as f64 - cy) * z / fy, z);
                let pw = depth.world_from_camera * pc;
                self.integrate_ray(&origin, &pw);
                n += 1;
            }
        }
        n
    }

    /// Expected information gain of a camera at `world_from_camera`: distinct unknown cells
    /// of the sphere its rays reach before an occupied cell.
    pub fn gain(&mut self, world_from_camera: &Isometry3<f64>, fan: &RayFan) -> usize {
        self.epoch = self.epoch.wrapping_add(1);
        if self.epoch == 0 {
            self.stamp.iter_mut().for_each(|s| *s = 0);
            self.epoch = 1;
        }
        let epoch = self.epoch;
        let origin = Point3::from(world_from_camera.translation.vector);
        let [cols, rows] = fan.rays;
        let tx = (fan.fov_rad[0] / 2.0).tan();
        let ty = (fan.fov_rad[1] / 2.0).tan();
        let mut count = 0;
        let mut stamp = std::mem::take(&mut self.stamp);
        for r in 0..rows {
            let y = if rows == 1 {
                0.0
            } else {
                ty * (2.0 * r as f64 / (rows - 1) as f64 - 1.0)
            };
            for c in 0..cols {
                let x = if cols == 1 {
                    0.0
                } else {
                    tx * (2.0 * c as f64 / (cols - 1) as f64 - 1.0)
                };
                let dir = world_from_camera.rotation * Vector3::new(x, y, 1.0).normalize();
                self.traverse(&origin, &dir, fan.max_range_m, |idx, _| {
                    match self.cells[idx] {
                        CellState::Occupied => return false,
                        CellState::Unknown if self.inside[idx] && stamp[idx] != epoch => {
                            stamp[idx] = epoch;
                            count += 1;
                        }
                        _ => {}
                    }
                    true
                });
            }
        }
        self.stamp = stamp;
        count
    }
}

/// The best view among those not yet `visited`: the one with the largest gain, with that
/// gain; `None` when every view was visited.
pub fn next_best_view(
    grid: &mut AreaGrid,
    views: &[ViewPose],
    visited: &[bool],
    fan: &RayFan,
) -> Option<(usize, usize)> {
    let mut best: Option<(usize, usize)> = None;
    for (i, v) in views.iter().enumerate() {
        if visited.get(i).copied().unwrap_or(false) {
            continue;
        }
        let g = grid.gain(&v.world_from_camera, fan);
        if best.is_none_or(|(_, bg)| g > bg) {
            best = Some((i, g));
        }
    }
    best
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::views::look_at;

    const AOI: AreaOfInterest = AreaOfInterest {
        center_m: [0.5, 0.0, 0.0],
        radius_m: 0.1,
    };

    fn fan() -> RayFan {
        RayFan {
            fov_rad: [60f64.to_radians(), 45f64.to_radians()],
            rays: [32, 24],
            max_range_m: 2.0,
        }
    }

    #[test]
    fn grid_covers_the_sphere() {
        let g = AreaGrid::new(&AOI, 0.01);
        assert_eq!(g.dims(), [20, 20, 20]);
        let sphere = 4.0 / 3.0 * std::f64::consts::PI * 10f64.powi(3);
        let rel = (g.inside_count() as f64 - sphere).abs() / sphere;
        assert!(rel < 0.05, "{} vs {sphere}", g.inside_count());
        assert_eq!(g.unknown_fraction(), 1.0);
        assert_eq!(
            g.state_at(&Point3::new(0.5, 0.0, 0.0)),
            Some(CellState::Unknown)
        );
        assert_eq!(g.state_at(&Point3::new(0.7, 0.0, 0.0)), None);
    }

    #[test]
    fn traversal_visits_consecutive_cells() {
        let g = AreaGrid::new(&AOI, 0.01);
        let mut seen = Vec::new();
        // Along +x through the centre row, starting outside the grid.
        g.traverse(
            &Point3::new(0.2, 0.0005, 0.0005),
            &Vector3::x(),
            1.0,
            |i, _| {
                seen.push(i);
                true
            },
        );
        assert_eq!(seen.len(), 20);
        for w in seen.windows(2) {
            assert_eq!(w[1], w[0] + 1);
        }
        // A ray that misses the grid visits nothing.
        let mut n = 0;
        g.traverse(&Point3::new(0.2, 0.5, 0.0), &Vector3::x(), 1.0, |_, _| {
            n += 1;
            true
        });
        assert_eq!(n, 0);
        // A diagonal ray only steps to face neighbours.
        let mut last: Option<[usize; 3]> = None;
        g.traverse(
            &Point3::new(0.38, -0.13, -0.11),
            &Vector3::new(1.0, 0.9, 0.7).normalize(),
            1.0,
            |i, _| {
                let c = [i % 20, (i / 20) % 20, i / 400];
                if let Some(l) = last {
                    let d: usize = (0..3).map(|a| c[a].abs_diff(l[a])).sum();
                    assert_eq!(d, 1);
                }
                last = Some(c);
                true
            },
        );
        assert!(last.is_some());
    }

    #[test]
    fn a_ray_frees_cells_and_occupies_its_end() {
        let mut g = AreaGrid::new(&AOI, 0.01);
        let o = Point3::new(0.5, 0.0, 0.5);
        let e = Point3::new(0.5, 0.0, -0.0495);
        g.integrate_ray(&o, &e);
        assert_eq!(
            g.state_at(&Point3::new(0.5, 0.0, 0.05)),
            Some(CellState::Free)
        );
        assert_eq!(g.state_at(&e), Some(CellState::Occupied));
        // Beyond the measurement stays unknown.
        assert_eq!(
            g.state_at(&Point3::new(0.5, 0.0, -0.08)),
            Some(CellState::Unknown)
        );
        // A later ray through the occupied cell does not free it.
        g.integrate_ray(&Point3::new(0.5, 0.0, -0.5), &Point3::new(0.5, 0.0, 0.5));
        assert_eq!(g.state_at(&e), Some(CellState::Occupied));
    }

    /// A depth image of the plane z = `plane_z` seen by a camera looking straight down.
    fn plane_image(cam: &Isometry3<f64>, plane_z: f64) -> (Vec<u16>, [f64; 4]) {
        let (w, h) = (64usize, 48usize);
        let intr = [50.0, 50.0, 31.5, 23.5];
        let mut px = vec![0u16; w * h];
        let o = Point3::from(cam.translation.vector);
        for v in 0..h {
            for u in 0..w {
                let d = cam.rotation
                    * Vector3::new(
                        (u as f64 - intr[2]) / intr[0],
                        (v as f64 - intr[3]) / intr[1],
                        1.0,
                    );
                let t = (plane_z - o.z) / d.z;
                px[v * w + u] = (t * 1000.0).round() as u16; // z-depth = t for a unit-z ray
            }
        }
        (px, intr)
    }

    #[test]
    fn depth_integration_reduces_the_unknown_and_the_gain() {
        let mut g = AreaGrid::new(&AOI, 0.01);
        let centre = Point3::from(AOI.center_m);
        let top = look_at(Point3::new(0.5, 0.0, 0.5), centre, Vector3::z(), 0.0);
        let side = look_at(Point3::new(0.5, 0.5, 0.0), centre, Vector3::z(), 0.0);
        let away = look_at(
            Point3::new(0.5, 0.0, 0.5),
            Point3::new(0.5, 0.0, 1.5),
            Vector3::z(),
            0.0,
        );
        let f = fan();
        let g_top = g.gain(&top, &f);
        let g_side = g.gain(&side, &f);
        assert!(g_top > 100 && g_side > 100, "{g_top} {g_side}");
        assert_eq!(g.gain(&away, &f), 0);

        let (px, intr) = plane_image(&top, 0.0);
        let rays = g.integrate_depth(
            &DepthView {
                pixels: &px,
                width: 64,
                height: 48,
                scale_m: 0.001,
                intrinsics: intr,
                world_from_camera: top,
            },
            1,
            2.0,
        );
        assert_eq!(rays, 64 * 48);
        assert!(g.unknown_fraction() < 0.6, "{}", g.unknown_fraction());
        assert_eq!(
            g.state_at(&Point3::new(0.5, 0.0, 0.05)),
            Some(CellState::Free)
        );
        assert_eq!(
            g.state_at(&Point3::new(0.5, 0.0, -0.05)),
            Some(CellState::Unknown)
        );
        // The top view has little left to see (the plane blocks what is below); the side
        // view still sees the unknown lower half.
        let g_top2 = g.gain(&top, &f);
        let g_side2 = g.gain(&side, &f);
        assert!(g_top2 < g_top / 10, "{g_top2} vs {g_top}");
        assert!(g_side2 > g_top2 * 3, "{g_side2} vs {g_top2}");
    }

    #[test]
    fn next_best_view_picks_the_most_unknown_and_skips_visited() {
        let mut g = AreaGrid::new(&AOI, 0.01);
        let centre = Point3::from(AOI.center_m);
        let view = |eye: Point3<f64>, index| ViewPose {
            index,
            world_from_camera: look_at(eye, centre, Vector3::z(), 0.0),
            q: vec![],
        };
        let views = vec![
            view(Point3::new(0.5, 0.0, 0.5), 0),
            view(Point3::new(0.5, 0.5, 0.05), 1),
            view(Point3::new(0.5, -0.5, 0.05), 2),
        ];
        let (px, intr) = plane_image(&views[0].world_from_camera, 0.0);
        g.integrate_depth(
            &DepthView {
                pixels: &px,
                width: 64,
                height: 48,
                scale_m: 0.001,
                intrinsics: intr,
                world_from_camera: views[0].world_from_camera,
            },
            1,
            2.0,
        );
        let f = fan();
        let (best, gain) = next_best_view(&mut g, &views, &[false; 3], &f).unwrap();
        assert!(best == 1 || best == 2, "{best}");
        assert!(gain > 0);
        let (best2, _) = next_best_view(&mut g, &views, &[false, true, true], &f).unwrap();
        assert_eq!(best2, 0);
        assert!(next_best_view(&mut g, &views, &[true; 3], &f).is_none());
    }
}
