//! A block with a border of its neighbours' voxels, for the queries that cross block
//! borders (zero crossings, gradients, marching cubes).
//!
//! [`Padded::gather`] copies the voxels of local coordinates `-1..=9` along each axis (the
//! block's own `0..=7` plus one layer below and two above, taken from the 26 neighbours) into
//! dense arrays. Missing neighbours read as unobserved (weight 0). Cells and edges that
//! straddle a block border are thereby handled exactly like interior ones.

use shared_types::BLOCK_EDGE_VOXELS;

use crate::hash::BlockCoord;
use crate::math::{Vec3, normalized};
use crate::tsdf::TsdfMap;

/// Padded edge length: local coordinates `-1..=9`.
pub const P: usize = BLOCK_EDGE_VOXELS + 3;
const EDGE: i32 = BLOCK_EDGE_VOXELS as i32;

/// Index of padded coordinates (local + 1).
#[inline]
pub const fn pidx(x: usize, y: usize, z: usize) -> usize {
    x + P * (y + P * z)
}

/// A block with its neighbour border (see the module docs).
#[derive(Debug, Clone)]
pub struct Padded {
    /// TSDF per padded voxel, metres.
    pub tsdf: Vec<f32>,
    /// Weight per padded voxel (0 = unobserved or no block).
    pub weight: Vec<f32>,
    /// Label per padded voxel.
    pub label: Vec<u32>,
    /// Confidence per padded voxel.
    pub confidence: Vec<f32>,
    /// Slots of the 27 blocks around (index `(dx+1) + 3 (dy+1) + 9 (dz+1)`).
    pub neighbours: [Option<u32>; 27],
    /// The block.
    pub coord: BlockCoord,
}

impl Default for Padded {
    fn default() -> Self {
        Self {
            tsdf: vec![0.0; P * P * P],
            weight: vec![0.0; P * P * P],
            label: vec![0; P * P * P],
            confidence: vec![0.0; P * P * P],
            neighbours: [None; 27],
            coord: [0; 3],
        }
    }
}

/// Neighbour index of offsets in `-1..=1`.
#[inline]
pub const fn nidx(dx: i32, dy: i32, dz: i32) -> usize {
    ((dx + 1) + 3 * (dy + 1) + 9 * (dz + 1)) as usize
}

impl Padded {
    /// Fills the arrays for block `c` of `map`.
    pub fn gather(&mut self, map: &TsdfMap, c: BlockCoord) {
        self.coord = c;
        for dz in -1..=1 {
            for dy in -1..=1 {
                for dx in -1..=1 {
                    self.neighbours[nidx(dx, dy, dz)] =
                        map.slot_of([c[0] + dx, c[1] + dy, c[2] + dz]);
                }
            }
        }
        // Per padded coordinate: the neighbour offset and the voxel inside it.
        let split = |p: usize| {
            let l = p as i32 - 1;
            (l.div_euclid(EDGE), l.rem_euclid(EDGE) as usize)
        };
        for pz in 0..P {
            let (bz, vz) = split(pz);
            for py in 0..P {
                let (by, vy) = split(py);
                for px in 0..P {
                    let (bx, vx) = split(px);
                    let i = pidx(px, py, pz);
                    match self.neighbours[nidx(bx, by, bz)] {
                        Some(slot) => {
                            let v = &map.block(slot as usize).voxels[vx + 8 * (vy + 8 * vz)];
                            self.tsdf[i] = v.tsdf_m;
                            self.weight[i] = v.weight;
                            self.label[i] = v.label;
                            self.confidence[i] = v.confidence;
                        }
                        None => {
                            self.tsdf[i] = 0.0;
                            self.weight[i] = 0.0;
                            self.label[i] = 0;
                            self.confidence[i] = 0.0;
                        }
                    }
                }
            }
        }
    }

    /// The TSDF gradient at padded voxel `(x, y, z)` (each coordinate in `1..=P-2`) by
    /// central differences, one-sided where a neighbour is unobserved; per metre. Zero where
    /// no difference is available along an axis.
    #[inline]
    pub fn gradient(&self, x: usize, y: usize, z: usize, min_weight: f32, voxel_m: f32) -> Vec3 {
        let i = pidx(x, y, z);
        let mut g = [0.0f32; 3];
        let strides = [1, P, P * P];
        for (k, &s) in strides.iter().enumerate() {
            let (lo, hi) = (i - s, i + s);
            let lo_ok = self.weight[lo] >= min_weight;
            let hi_ok = self.weight[hi] >= min_weight;
            g[k] = match (lo_ok, hi_ok) {
                (true, true) => (self.tsdf[hi] - self.tsdf[lo]) / (2.0 * voxel_m),
                (false, true) => (self.tsdf[hi] - self.tsdf[i]) / voxel_m,
                (true, false) => (self.tsdf[i] - self.tsdf[lo]) / voxel_m,
                (false, false) => 0.0,
            };
        }
        g
    }

    /// Unit normal at the crossing between padded voxels `a` (coords) and `a + e_axis` at
    /// fraction `f`, from the interpolated gradients; falls back to the edge direction
    /// (from negative to positive) when the gradient vanishes.
    #[inline]
    pub fn crossing_normal(
        &self,
        a: [usize; 3],
        axis: usize,
        f: f32,
        min_weight: f32,
        voxel_m: f32,
    ) -> Vec3 {
        let mut b = a;
        b[axis] += 1;
        let g0 = self.gradient(a[0], a[1], a[2], min_weight, voxel_m);
        let g1 = self.gradient(b[0], b[1], b[2], min_weight, voxel_m);
        let g = [
            g0[0] + (g1[0] - g0[0]) * f,
            g0[1] + (g1[1] - g0[1]) * f,
            g0[2] + (g1[2] - g0[2]) * f,
        ];
        normalized(g).unwrap_or_else(|| {
            let mut n = [0.0; 3];
            n[axis] = if self.tsdf[pidx(a[0], a[1], a[2])] < 0.0 {
                1.0
            } else {
                -1.0
            };
            n
        })
    }
}
