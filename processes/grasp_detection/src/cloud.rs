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

/// A uniform grid over points for radius queries.
#[derive(Debug, Clone)]
pub struct Grid {
    cell: f64,
    cells: HashMap<[i64; 3], Vec<u32>>,
}

impl Grid {
    /// Indexes `points` with cells of edge `cell` (use the typical query radius).
    pub fn new(points: &[Point3<f64>], cell: f64) -> Self {
        let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::new();
        for (i, p) in points.iter().enumerate() {
            cells.entry(Self::key(p, cell)).or_default().push(i as u32);
        }
        Self { cell, cells }
    }

    fn key(p: &Point3<f64>, cell: f64) -> [i64; 3] {
        [
            (p.x / cell).floor() as i64,
            (p.y / cell).floor() as i64,
            (p.z / cell).floor() as i64,
        ]
    }

    /// Indices of the points within `radius` of `q`, appended to `out`.
    pub fn within(&self, points: &[Point3<f64>], q: &Point3<f64>, radius: f64, out: &mut Vec<u32>) {
        let r = (radius / self.cell).ceil() as i64;
        let c = Self::key(q, self.cell);
        let r2 = radius * radius;
        for dx in -r..=r {
            for dy in -r..=r {
                for dz in -r..=r {
                    if let Some(ids) = self.cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz]) {
                        out.extend(
                            ids.iter()
                                .copied()
                                .filter(|&i| (points[i as usize] - q).norm_squared() <= r2),
                        );
                    }
                }
            }
        }
    }

    /// Whether any point lies within `radius` of `q`.
    pub fn any_within(&self, points: &[Point3<f64>], q: &Point3<f64>, radius: f64) -> bool {
        let r = (radius / self.cell).ceil() as i64;
        let c = Self::key(q, self.cell);
        let r2 = radius * radius;
        for dx in -r..=r {
            for dy in -r..=r {
                for dz in -r..=r {
                    if let Some(ids) = self.cells.get(&[c[0] + dx, c[1] + dy, c[2] + dz])
                        && ids
                            .iter()
                            .any(|&i| (points[i as usize] - q).norm_squared() <= r2)
                    {
                        return true;
                    }
                }
            }
        }
        false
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
            let ref_grid = Grid::new(refs, radius);
            let mut nb = Vec::new();
            for (p, n) in points.iter().zip(normals.iter_mut()) {
                nb.clear();
                ref_grid.within(refs, p, radius, &mut nb);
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
