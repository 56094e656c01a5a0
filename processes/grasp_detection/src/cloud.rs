//! Point-cloud preprocessing for grasp detection: voxel-grid downsampling, a uniform-grid
//! neighbour index, PCA normals oriented toward the viewpoint, and GPD's local reference frame
//! (normal and curvature axis from the covariance of the neighbourhood's normals).

use std::collections::HashMap;

use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};

/// A cloud with normals.
#[derive(Debug, Clone, Default)]
pub struct Cloud {
    /// Points, cloud frame, metres.
    pub points: Vec<Point3<f64>>,
    /// Unit normals, oriented toward the viewpoint (same order as `points`).
    pub normals: Vec<Vector3<f64>>,
}

/// Averages the points inside each cubic voxel of edge `voxel` (m).
pub fn voxelize(points: &[Point3<f64>], voxel: f64) -> Vec<Point3<f64>> {
    let mut cells: HashMap<[i64; 3], (Vector3<f64>, u32)> =
        HashMap::with_capacity(points.len() / 2);
    let mut order = Vec::new();
    for p in points {
        let key = [
            (p.x / voxel).floor() as i64,
            (p.y / voxel).floor() as i64,
            (p.z / voxel).floor() as i64,
        ];
        let e = cells.entry(key).or_insert_with(|| {
            order.push(key);
            (Vector3::zeros(), 0)
        });
        e.0 += p.coords;
        e.1 += 1;
    }
    // Insertion order keeps the output deterministic.
    order
        .iter()
        .map(|k| {
            let (sum, n) = cells[k];
            Point3::from(sum / n as f64)
        })
        .collect()
}

/// `v.floor() as i64` without a libm call (the baseline x86-64 target has no SSE4.1 `roundsd`;
/// this sits in the hottest loops).
#[inline]
fn floor_i64(v: f64) -> i64 {
    let t = v as i64;
    if (t as f64) > v { t - 1 } else { t }
}

/// A uniform grid over points for radius queries: a dense block of cells over the points'
/// bounding box, in compressed-row form (`start[c]..start[c + 1]` indexes `ids`), so that a
/// query reads a few contiguous runs and hashes nothing.
#[derive(Debug, Clone)]
pub struct Grid {
    cell: f64,
    origin: [i64; 3],
    dims: [i64; 3],
    start: Vec<u32>,
    ids: Vec<u32>,
}

/// Cells a grid may hold before it coarsens its cells (memory bound: 4 bytes a cell).
const MAX_GRID_CELLS: i64 = 1 << 22;

impl Grid {
    /// Indexes `points` with cells of edge `cell` (use the typical query radius; a grid whose
    /// bounding box would need more than 4 M cells uses larger cells, which only costs time).
    pub fn new(points: &[Point3<f64>], cell: f64) -> Self {
        let mut cell = cell;
        let mut lo = [0i64; 3];
        let mut dims = [1i64; 3];
        for _ in 0..64 {
            let mut hi = [i64::MIN; 3];
            lo = [i64::MAX; 3];
            for p in points {
                let k = Self::key(p, cell);
                for d in 0..3 {
                    lo[d] = lo[d].min(k[d]);
                    hi[d] = hi[d].max(k[d]);
                }
            }
            if points.is_empty() {
                lo = [0; 3];
                hi = [0; 3];
            }
            dims = [hi[0] - lo[0] + 1, hi[1] - lo[1] + 1, hi[2] - lo[2] + 1];
            if dims.iter().product::<i64>() <= MAX_GRID_CELLS {
                break;
            }
            cell *= 2.0;
        }
        let n = dims.iter().product::<i64>() as usize;
        let mut start = vec![0u32; n + 1];
        let index = |k: [i64; 3]| -> usize {
            (((k[2] - lo[2]) * dims[1] + (k[1] - lo[1])) * dims[0] + (k[0] - lo[0])) as usize
        };
        let cells: Vec<usize> = points.iter().map(|p| index(Self::key(p, cell))).collect();
        for &c in &cells {
            start[c + 1] += 1;
        }
        for c in 0..n {
            start[c + 1] += start[c];
        }
        let mut fill = start.clone();
        let mut ids = vec![0u32; points.len()];
        for (i, &c) in cells.iter().enumerate() {
            ids[fill[c] as usize] = i as u32;
            fill[c] += 1;
        }
        Self {
            cell,
            origin: lo,
            dims,
            start,
            ids,
        }
    }

    fn key(p: &Point3<f64>, cell: f64) -> [i64; 3] {
        [
            floor_i64(p.x / cell),
            floor_i64(p.y / cell),
            floor_i64(p.z / cell),
        ]
    }

    /// Calls `visit` with the ids of each run of cells (one x-row at a time) that can hold
    /// points within `radius` of `q`; stops when it returns `true`.
    #[inline]
    fn runs(&self, q: &Point3<f64>, radius: f64, mut visit: impl FnMut(&[u32]) -> bool) {
        let lo = Self::key(
            &Point3::new(q.x - radius, q.y - radius, q.z - radius),
            self.cell,
        );
        let hi = Self::key(
            &Point3::new(q.x + radius, q.y + radius, q.z + radius),
            self.cell,
        );
        let clamp = |v: i64, d: usize| (v - self.origin[d]).clamp(0, self.dims[d] - 1);
        if (0..3).any(|d| hi[d] < self.origin[d] || lo[d] > self.origin[d] + self.dims[d] - 1) {
            return;
        }
        let (x0, x1) = (clamp(lo[0], 0), clamp(hi[0], 0));
        for z in clamp(lo[2], 2)..=clamp(hi[2], 2) {
            for y in clamp(lo[1], 1)..=clamp(hi[1], 1) {
                let row = (z * self.dims[1] + y) * self.dims[0];
                let (a, b) = (
                    self.start[(row + x0) as usize] as usize,
                    self.start[(row + x1 + 1) as usize] as usize,
                );
                if visit(&self.ids[a..b]) {
                    return;
                }
            }
        }
    }

    /// Indices of the points within `radius` of `q`, appended to `out`.
    pub fn within(&self, points: &[Point3<f64>], q: &Point3<f64>, radius: f64, out: &mut Vec<u32>) {
        let r2 = radius * radius;
        self.runs(q, radius, |ids| {
            out.extend(
                ids.iter()
                    .copied()
                    .filter(|&i| (points[i as usize] - q).norm_squared() <= r2),
            );
            false
        });
    }

    /// Whether any point lies within `radius` of `q`.
    pub fn any_within(&self, points: &[Point3<f64>], q: &Point3<f64>, radius: f64) -> bool {
        let r2 = radius * radius;
        let mut found = false;
        self.runs(q, radius, |ids| {
            found = ids
                .iter()
                .any(|&i| (points[i as usize] - q).norm_squared() <= r2);
            found
        });
        found
    }
}

/// Normals by PCA over the neighbours within `radius` (eigenvector of the smallest
/// eigenvalue of their covariance), flipped toward `viewpoint`. A point with fewer than three
/// neighbours gets the direction to the viewpoint.
pub fn estimate_normals(
    points: &[Point3<f64>],
    grid: &Grid,
    radius: f64,
    viewpoint: &Point3<f64>,
) -> Vec<Vector3<f64>> {
    let mut nb = Vec::new();
    points
        .iter()
        .map(|p| {
            nb.clear();
            grid.within(points, p, radius, &mut nb);
            let to_view = viewpoint - p;
            let fallback = Unit::try_new(to_view, 1e-12)
                .map(|u| u.into_inner())
                .unwrap_or(Vector3::z());
            if nb.len() < 3 {
                return fallback;
            }
            let mean = nb
                .iter()
                .map(|&i| points[i as usize].coords)
                .sum::<Vector3<f64>>()
                / nb.len() as f64;
            let mut cov = Matrix3::zeros();
            for &i in &nb {
                let d = points[i as usize].coords - mean;
                cov += d * d.transpose();
            }
            let eig = SymmetricEigen::new(cov);
            let k = eig.eigenvalues.imin();
            let mut n: Vector3<f64> = eig.eigenvectors.column(k).into_owned();
            if n.norm_squared() < 1e-20 {
                return fallback;
            }
            n.normalize_mut();
            if n.dot(&to_view) < 0.0 {
                n = -n;
            }
            n
        })
        .collect()
}

/// How estimated normals are oriented (a PCA normal has no sign).
#[derive(Debug, Clone, Copy)]
pub enum NormalOrientation<'a> {
    /// Toward the sensor's viewpoint (a single view, or a cloud file with a `VIEWPOINT`).
    Viewpoint(Point3<f64>),
    /// Like the nearest reference normal within the normal radius (a fused map, whose surface
    /// normals are the TSDF gradient and point out of the object on every side); a point with
    /// no reference normal near it falls back to `fallback_viewpoint`.
    Reference {
        /// Reference positions.
        points: &'a [Point3<f64>],
        /// Unit outward normals of `points`.
        normals: &'a [Vector3<f64>],
        /// The viewpoint used where no reference is near.
        fallback_viewpoint: Point3<f64>,
    },
}

/// Normals of `points` (PCA over `radius`, see [`estimate_normals`]) oriented as `orientation`
/// says.
pub fn oriented_normals(
    points: &[Point3<f64>],
    grid: &Grid,
    radius: f64,
    orientation: &NormalOrientation<'_>,
) -> Vec<Vector3<f64>> {
    match orientation {
        NormalOrientation::Viewpoint(v) => estimate_normals(points, grid, radius, v),
        NormalOrientation::Reference {
            points: refs,
            normals: ref_normals,
            fallback_viewpoint,
        } => {
            let mut normals = estimate_normals(points, grid, radius, fallback_viewpoint);
            // The nearest reference point, searched within a third of the radius first (the
            // points are usually a downsampling of the references, so one is that close) and
            // within the radius only when none is: the same point, a ninth of the cells.
            let near = radius / 3.0;
            let ref_grid = Grid::new(refs, near);
            let mut nb = Vec::new();
            for (p, n) in points.iter().zip(normals.iter_mut()) {
                nb.clear();
                ref_grid.within(refs, p, near, &mut nb);
                if nb.is_empty() {
                    ref_grid.within(refs, p, radius, &mut nb);
                }
                let nearest = nb.iter().copied().min_by(|&a, &b| {
                    (refs[a as usize] - p)
                        .norm_squared()
                        .total_cmp(&(refs[b as usize] - p).norm_squared())
                });
                if let Some(k) = nearest
                    && n.dot(&ref_normals[k as usize]) < 0.0
                {
                    *n = -*n;
                }
            }
            normals
        }
    }
}

/// GPD's local reference frame at a sample: the normal (dominant direction of the
/// neighbourhood's normals, oriented like the sample's own normal) and the curvature axis
/// (the direction in which the normals vary least, e.g. a cylinder's axis).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LocalFrame {
    /// Surface normal, unit, pointing out of the surface (toward the viewpoint).
    pub normal: Vector3<f64>,
    /// Curvature axis, unit, perpendicular to `normal`.
    pub axis: Vector3<f64>,
}

/// The local reference frame from the normals `neighbours` (indices into `normals`) around a
/// point whose own normal is `own`; `None` when degenerate.
pub fn local_frame(
    normals: &[Vector3<f64>],
    neighbours: &[u32],
    own: &Vector3<f64>,
) -> Option<LocalFrame> {
    if neighbours.len() < 3 {
        return None;
    }
    let mut m = Matrix3::zeros();
    for &i in neighbours {
        let n = normals[i as usize];
        m += n * n.transpose();
    }
    let eig = SymmetricEigen::new(m);
    let mut normal: Vector3<f64> = eig.eigenvectors.column(eig.eigenvalues.imax()).into_owned();
    if normal.dot(own) < 0.0 {
        normal = -normal;
    }
    let raw_axis: Vector3<f64> = eig.eigenvectors.column(eig.eigenvalues.imin()).into_owned();
    // Orthogonalise against the normal (exact for a symmetric eigenbasis, but be robust).
    let axis = raw_axis - normal * raw_axis.dot(&normal);
    let axis = Unit::try_new(axis, 1e-9)?.into_inner();
    Some(LocalFrame {
        normal: normal.normalize(),
        axis,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cylinder(radius: f64, len: f64, n: usize) -> Vec<Point3<f64>> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                let a = std::f64::consts::TAU * i as f64 / n as f64;
                v.push(Point3::new(
                    radius * a.cos(),
                    radius * a.sin(),
                    len * j as f64 / n as f64,
                ));
            }
        }
        v
    }

    #[test]
    fn voxelize_averages_per_cell() {
        let pts = vec![
            Point3::new(0.001, 0.0, 0.0),
            Point3::new(0.002, 0.0, 0.0),
            Point3::new(0.011, 0.0, 0.0),
        ];
        let v = voxelize(&pts, 0.01);
        assert_eq!(v.len(), 2);
        assert!((v[0].x - 0.0015).abs() < 1e-12);
    }

    #[test]
    fn reference_normals_orient_both_sides_of_a_slab() {
        // Two parallel planes 2 cm apart (a thin box seen from both sides): one viewpoint
        // would orient both the same way; the reference normals point out of each side.
        let mut pts = Vec::new();
        let mut refs = Vec::new();
        for i in 0..15 {
            for j in 0..15 {
                let (x, y) = (i as f64 * 0.003, j as f64 * 0.003);
                pts.push(Point3::new(x, y, 0.0));
                pts.push(Point3::new(x, y, 0.02));
                refs.push(Vector3::new(0.0, 0.0, -1.0));
                refs.push(Vector3::new(0.0, 0.0, 1.0));
            }
        }
        let grid = Grid::new(&pts, 0.01);
        let view = Point3::new(0.02, 0.02, 1.0);
        let from_view = oriented_normals(&pts, &grid, 0.01, &NormalOrientation::Viewpoint(view));
        assert!(from_view.iter().all(|n| n.z > 0.9));
        let oriented = oriented_normals(
            &pts,
            &grid,
            0.01,
            &NormalOrientation::Reference {
                points: &pts,
                normals: &refs,
                fallback_viewpoint: view,
            },
        );
        for (n, r) in oriented.iter().zip(&refs) {
            assert!(n.dot(r) > 0.9, "{n} vs {r}");
        }
    }

    #[test]
    fn plane_normals_point_to_the_viewpoint() {
        let pts: Vec<_> = (0..400)
            .map(|i| Point3::new((i % 20) as f64 * 0.003, (i / 20) as f64 * 0.003, 0.5))
            .collect();
        let g = Grid::new(&pts, 0.01);
        let n = estimate_normals(&pts, &g, 0.01, &Point3::origin());
        assert!(
            n.iter()
                .all(|n| (n - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-6)
        );
    }

    #[test]
    fn cylinder_frame_axis_is_the_cylinder_axis() {
        let pts = cylinder(0.03, 0.1, 60);
        let g = Grid::new(&pts, 0.01);
        // Viewpoint far out on +x: normals on the +x side point outward.
        let normals = estimate_normals(&pts, &g, 0.012, &Point3::new(1.0, 0.0, 0.05));
        let i = pts
            .iter()
            .position(|p| p.x > 0.0299 && (p.z - 0.05).abs() < 0.002)
            .unwrap();
        let mut nb = Vec::new();
        g.within(&pts, &pts[i], 0.015, &mut nb);
        let f = local_frame(&normals, &nb, &normals[i]).unwrap();
        assert!(f.axis.z.abs() > 0.99, "axis {:?}", f.axis);
        assert!(f.normal.x > 0.99, "normal {:?}", f.normal);
    }
}
