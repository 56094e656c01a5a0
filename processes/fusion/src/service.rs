//! Fusion's side of the map services ([`shared_types::map_service`]): the server ports it
//! answers on, plus the conversions between the algorithm's indexed [`Mesh`] and the
//! triangle soup the mesh service sends. The generic request-response machinery and the
//! client ([`transport::service::MapClient`]) live in `transport`.

use iceoryx2::prelude::*;
use shared_types::VoxelBlock;
use shared_types::map_service::{
    BLOCKS_SERVICE, BlocksRequest, MESH_SERVICE, MapResponseHeader, MeshRequest, MeshTriangle,
    POINTS_SERVICE, PointsRequest, SurfacePoint,
};
use transport::service::ServicePort;
pub use transport::service::{MapClient, ServiceError, service_name};
use transport::{IoxService, PipelineConfig};

use crate::mesh::Mesh;

/// The points service's server port.
pub type PointsPort = ServicePort<PointsRequest, SurfacePoint, MapResponseHeader>;
/// The mesh service's server port.
pub type MeshPort = ServicePort<MeshRequest, MeshTriangle, MapResponseHeader>;
/// The blocks service's server port.
pub type BlocksPort = ServicePort<BlocksRequest, VoxelBlock, MapResponseHeader>;

/// The server ports of the map services.
#[derive(Debug)]
pub struct Servers {
    /// Surface points of a segment.
    pub points: PointsPort,
    /// Triangle meshes.
    pub mesh: MeshPort,
    /// Pages of the map's blocks.
    pub blocks: BlocksPort,
}

/// Most blocks in one answer of the blocks service (8 KiB each).
pub const MAX_BLOCKS_PER_PAGE: u32 = 512;

/// Creates the server ports of the three services.
pub fn create_servers(
    node: &Node<IoxService>,
    pipeline: &PipelineConfig,
    initial_points: usize,
    initial_triangles: usize,
) -> Result<Servers, ServiceError> {
    Ok(Servers {
        points: PointsPort::create(node, service_name(pipeline, POINTS_SERVICE), initial_points)?,
        mesh: MeshPort::create(
            node,
            service_name(pipeline, MESH_SERVICE),
            initial_triangles,
        )?,
        blocks: BlocksPort::create(
            node,
            service_name(pipeline, BLOCKS_SERVICE),
            MAX_BLOCKS_PER_PAGE as usize,
        )?,
    })
}

/// Rebuilds an indexed mesh from a triangle soup (vertices shared by bit-identical position).
pub fn index_mesh(triangles: &[MeshTriangle]) -> Mesh {
    let mut mesh = Mesh::default();
    let mut ids: std::collections::HashMap<[u32; 3], u32> =
        std::collections::HashMap::with_capacity(triangles.len());
    for t in triangles {
        let mut tri = [0u32; 3];
        for k in 0..3 {
            let p = t.positions_m[k];
            let key = p.map(f32::to_bits);
            let next = mesh.positions.len() as u32;
            let id = *ids.entry(key).or_insert(next);
            if id == next {
                mesh.positions.push(p);
                mesh.normals.push(t.normals[k]);
                mesh.labels.push(t.label);
            }
            tri[k] = id;
        }
        mesh.triangles.push(tri);
    }
    mesh
}

/// The triangle soup of `mesh` (what the mesh service sends).
pub fn soup(mesh: &Mesh, out: &mut Vec<MeshTriangle>) {
    out.clear();
    out.extend(mesh.triangles.iter().map(|t| MeshTriangle {
        positions_m: t.map(|i| mesh.positions[i as usize]),
        normals: t.map(|i| mesh.normals[i as usize]),
        label: mesh.labels[t[0] as usize],
        reserved: 0,
    }));
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn soup_round_trips_to_the_indexed_mesh() {
        let mesh = Mesh {
            positions: vec![
                [0.0, 0.0, 0.0],
                [1.0, 0.0, 0.0],
                [0.0, 1.0, 0.0],
                [1.0, 1.0, 0.0],
            ],
            normals: vec![[0.0, 0.0, 1.0]; 4],
            labels: vec![7; 4],
            triangles: vec![[0, 1, 2], [1, 3, 2]],
        };
        let mut s = Vec::new();
        soup(&mesh, &mut s);
        assert_eq!(s.len(), 2);
        assert_eq!(index_mesh(&s), mesh);
    }
}
