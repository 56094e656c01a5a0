//! The map as an occupancy set: fusion's TSDF blocks (`VoxelBlockBatch` on `map_blocks`)
//! reduced to occupied voxels, block by block (a newer copy of a block replaces the older).
//!
//! A voxel is occupied when it was observed (`weight >= min_weight`) and its TSDF is at most
//! `occupied_tsdf_voxels` voxel edges (on or behind the surface). The occupied voxels' centres
//! become obstacle points of the distance grid, inflated by half a voxel diagonal.

use std::collections::HashMap;

use nalgebra::{Isometry3, Point3};
use shared_types::{BLOCK_EDGE_VOXELS, VOXELS_PER_BLOCK, VoxelBlock};

use crate::config::EnvironmentSection;
use crate::environment::{BuildStats, DistanceGrid, GridBuilder};

/// Occupied voxels of the map, by block.
#[derive(Debug, Clone, Default)]
pub struct MapOccupancy {
    voxel_size_m: f64,
    blocks: HashMap<[i32; 3], Vec<u16>>,
    generation: u64,
}

impl MapOccupancy {
    /// Applies one block (voxel edge `voxel_size_m`, world frame); a changed voxel size
    /// drops the older blocks.
    pub fn apply_block(
        &mut self,
        voxel_size_m: f64,
        block: &VoxelBlock,
        min_weight: f32,
        occupied_tsdf_voxels: f32,
    ) {
        if (voxel_size_m - self.voxel_size_m).abs() > 1e-9 {
            self.blocks.clear();
            self.voxel_size_m = voxel_size_m;
        }
        let limit = occupied_tsdf_voxels * voxel_size_m as f32;
        let occupied: Vec<u16> = (0..VOXELS_PER_BLOCK)
            .filter(|&i| {
                let v = &block.voxels[i];
                v.weight >= min_weight && v.tsdf_m <= limit
            })
            .map(|i| i as u16)
            .collect();
        if occupied.is_empty() {
            self.blocks.remove(&block.block_index);
        } else {
            self.blocks.insert(block.block_index, occupied);
        }
        self.generation += 1;
    }

    /// Drops everything (map reset).
    pub fn clear(&mut self) {
        self.blocks.clear();
        self.generation += 1;
    }

    /// Incremented by every change.
    pub fn generation(&self) -> u64 {
        self.generation
    }

    /// Number of occupied voxels.
    pub fn voxel_count(&self) -> usize {
        self.blocks.values().map(Vec::len).sum()
    }

    /// Centres of the occupied voxels, world frame.
    pub fn centres(&self) -> impl Iterator<Item = Point3<f64>> + '_ {
        let e = BLOCK_EDGE_VOXELS as i64;
        let s = self.voxel_size_m;
        self.blocks.iter().flat_map(move |(b, voxels)| {
            voxels.iter().map(move |&i| {
                let i = i as i64;
                let (x, y, z) = (i % e, (i / e) % e, i / (e * e));
                Point3::new(
                    ((b[0] as i64 * e + x) as f64 + 0.5) * s,
                    ((b[1] as i64 * e + y) as f64 + 0.5) * s,
                    ((b[2] as i64 * e + z) as f64 + 0.5) * s,
                )
            })
        })
    }

    /// The distance grid of the occupied voxels (base frame, `base_from_world`) over the box
    /// of `env`.
    pub fn grid(
        &self,
        base_from_world: &Isometry3<f64>,
        env: &EnvironmentSection,
    ) -> (DistanceGrid, BuildStats) {
        let mut b = GridBuilder::new(env.min_m, env.max_m, env.resolution_m, env.max_distance_m);
        b.add_points(
            self.centres().map(|p| base_from_world * p),
            0.5 * 3f64.sqrt() * self.voxel_size_m,
        );
        b.build()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn occupied_voxels_become_obstacles() {
        let mut block: VoxelBlock = bytemuck::Zeroable::zeroed();
        block.block_index = [2, 0, 1];
        // Voxel (3, 4, 5): observed, behind the surface.
        let i = 3 + 8 * (4 + 8 * 5);
        block.voxels[i].weight = 5.0;
        block.voxels[i].tsdf_m = -0.002;
        // Voxel 0: observed free space; voxel 1: unobserved.
        block.voxels[0].weight = 5.0;
        block.voxels[0].tsdf_m = 0.02;
        block.voxels[1].tsdf_m = -0.01;
        let mut map = MapOccupancy::default();
        map.apply_block(0.01, &block, 1.0, 0.5);
        let c: Vec<_> = map.centres().collect();
        assert_eq!(c.len(), 1);
        let expect = Point3::new(0.195, 0.045, 0.135);
        assert!((c[0] - expect).norm() < 1e-12, "{:?}", c[0]);
        let env = EnvironmentSection {
            min_m: [0.0; 3],
            max_m: [0.4; 3],
            ..EnvironmentSection::default()
        };
        let (grid, stats) = map.grid(&Isometry3::identity(), &env);
        assert_eq!(stats.points, 1);
        assert!(grid.lower_bound(&expect.coords) < 0.0);
        let far = expect.coords + nalgebra::Vector3::new(0.15, 0.0, 0.0);
        let lb = grid.lower_bound(&far);
        assert!(lb <= 0.15 && lb > 0.15 - 0.05, "{lb}");
        // A newer copy of the block without the voxel removes it.
        block.voxels[i].tsdf_m = 0.02;
        map.apply_block(0.01, &block, 1.0, 0.5);
        assert_eq!(map.voxel_count(), 0);
    }
}
