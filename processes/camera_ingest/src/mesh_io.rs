//! Triangle meshes from STL (binary or ASCII) and Wavefront OBJ files.

use std::path::Path;

use nalgebra::Point3;

/// Largest triangle count of one mesh (a scene is meant to render in a few milliseconds).
pub const MAX_MESH_TRIANGLES: usize = 200_000;

/// Vertices (metres) and triangles (vertex indices) of a mesh.
pub type Mesh = (Vec<Point3<f64>>, Vec<[u32; 3]>);

/// Loads the mesh at `path`, multiplying coordinates by `scale` (e.g. 0.001 for a
/// millimetre STL). The format follows the extension (`.stl`, `.obj`, any case).
///
/// Returns the vertices and the triangles; the error is a message without the path.
pub fn load_mesh(path: &Path, scale: f64) -> Result<Mesh, String> {
    let ext = path
        .extension()
        .map(|e| e.to_string_lossy().to_ascii_lowercase())
        .unwrap_or_default();
    let (vertices, triangles) = match ext.as_str() {
        "stl" => load_stl(path)?,
        "obj" => load_obj(path)?,
        _ => {
            return Err(format!(
                "unsupported mesh format {ext:?} (expected .stl or .obj)"
            ));
        }
    };
    if triangles.is_empty() {
        return Err("the mesh has no triangles".into());
    }
    if triangles.len() > MAX_MESH_TRIANGLES {
        return Err(format!(
            "{} triangles are too many (at most {MAX_MESH_TRIANGLES})",
            triangles.len()
        ));
    }
    let n = vertices.len();
    if let Some(t) = triangles
        .iter()
        .find(|t| t.iter().any(|&i| i as usize >= n))
    {
        return Err(format!(
            "a triangle refers to vertex {:?} of only {n}",
            t.iter().max()
        ));
    }
    let vertices: Vec<Point3<f64>> = vertices
        .into_iter()
        .map(|v| Point3::from(v.map(|c| f64::from(c) * scale)))
        .collect();
    if vertices
        .iter()
        .any(|v| v.coords.iter().any(|c| !c.is_finite() || c.abs() > 100.0))
    {
        return Err("vertex coordinates must be finite and within ±100 m after scaling".into());
    }
    Ok((vertices, triangles))
}

type RawMesh = (Vec<[f32; 3]>, Vec<[u32; 3]>);

fn load_stl(path: &Path) -> Result<RawMesh, String> {
    let mut file = std::fs::File::open(path).map_err(|e| e.to_string())?;
    let mesh = stl_io::read_stl(&mut file).map_err(|e| format!("not a valid STL file: {e}"))?;
    let vertices = mesh.vertices.iter().map(|v| v.0).collect();
    let triangles = mesh
        .faces
        .iter()
        .map(|f| f.vertices.map(|i| i as u32))
        .collect();
    Ok((vertices, triangles))
}

fn load_obj(path: &Path) -> Result<RawMesh, String> {
    let options = tobj::LoadOptions {
        triangulate: true,
        single_index: true,
        ignore_points: true,
        ignore_lines: true,
    };
    let (models, _materials) =
        tobj::load_obj(path, &options).map_err(|e| format!("not a valid OBJ file: {e}"))?;
    let mut vertices = Vec::new();
    let mut triangles = Vec::new();
    for m in &models {
        let base = vertices.len() as u32;
        vertices.extend(m.mesh.positions.chunks_exact(3).map(|c| [c[0], c[1], c[2]]));
        triangles.extend(
            m.mesh
                .indices
                .chunks_exact(3)
                .map(|c| [c[0] + base, c[1] + base, c[2] + base]),
        );
    }
    Ok((vertices, triangles))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tmp(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("cam-mesh-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        dir.join(name)
    }

    #[test]
    fn loads_ascii_stl_and_obj() {
        let stl = tmp("tri.stl");
        std::fs::write(
            &stl,
            "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1000 0 0\nvertex 0 1000 0\nendloop\nendfacet\nendsolid t\n",
        )
        .unwrap();
        let (v, t) = load_mesh(&stl, 0.001).unwrap();
        assert_eq!(t.len(), 1);
        assert!(v.iter().any(|p| (p.x - 1.0).abs() < 1e-9));
        let obj = tmp("quad.obj");
        std::fs::write(&obj, "v 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1 2 3 4\n").unwrap();
        let (v, t) = load_mesh(&obj, 1.0).unwrap();
        assert_eq!((v.len(), t.len()), (4, 2));
    }

    #[test]
    fn rejects_bad_meshes() {
        let bad = tmp("bad.stl");
        std::fs::write(&bad, "this is no stl").unwrap();
        assert!(load_mesh(&bad, 1.0).unwrap_err().contains("STL"));
        let ply = tmp("x.ply");
        std::fs::write(&ply, "ply").unwrap();
        assert!(load_mesh(&ply, 1.0).unwrap_err().contains("unsupported"));
        assert!(load_mesh(&tmp("missing.obj"), 1.0).is_err());
    }
}
