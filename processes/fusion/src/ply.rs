//! Binary little-endian PLY output of meshes (vertices with normals, triangles) and a reader
//! of the same layout (for tests and the request client's round trips).

use std::io::{BufRead, BufWriter, Read, Write};
use std::path::{Path, PathBuf};

use crate::mesh::Mesh;

/// A PLY file that could not be written or read.
#[derive(Debug, thiserror::Error)]
pub enum PlyError {
    /// The OS refused.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The file is not a PLY of the layout this module writes.
    #[error("{}: {message}", path.display())]
    Format {
        /// The file.
        path: PathBuf,
        /// What is wrong.
        message: String,
    },
}

/// Writes `mesh` to `out` as binary little-endian PLY: `x y z nx ny nz` (float) per vertex,
/// `vertex_indices` (uchar count, int indices) per face.
pub fn write_ply_to(mesh: &Mesh, out: &mut impl Write) -> std::io::Result<()> {
    write!(
        out,
        "ply\nformat binary_little_endian 1.0\ncomment rescue-grasp fusion (TSDF marching cubes), metres, world frame\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         property float nx\nproperty float ny\nproperty float nz\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.positions.len(),
        mesh.triangles.len()
    )?;
    let mut buf = Vec::with_capacity(24 * 1024);
    for (p, n) in mesh.positions.iter().zip(&mesh.normals) {
        for v in p.iter().chain(n) {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if buf.len() >= 24 * 1000 {
            out.write_all(&buf)?;
            buf.clear();
        }
    }
    for t in &mesh.triangles {
        buf.push(3);
        for &i in t {
            buf.extend_from_slice(&(i as i32).to_le_bytes());
        }
        if buf.len() >= 24 * 1000 {
            out.write_all(&buf)?;
            buf.clear();
        }
    }
    out.write_all(&buf)?;
    out.flush()
}

/// Writes `mesh` to the file `path` (see [`write_ply_to`]).
pub fn write_ply(mesh: &Mesh, path: &Path) -> Result<(), PlyError> {
    let io = |source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let f = std::fs::File::create(path).map_err(io)?;
    let mut w = BufWriter::new(f);
    write_ply_to(mesh, &mut w).map_err(io)
}

/// Reads a PLY written by [`write_ply`] (labels read as 0).
pub fn read_ply(path: &Path) -> Result<Mesh, PlyError> {
    let io = |source| PlyError::Io {
        path: path.to_path_buf(),
        source,
    };
    let fmt = |message: String| PlyError::Format {
        path: path.to_path_buf(),
        message,
    };
    let f = std::fs::File::open(path).map_err(io)?;
    let mut r = std::io::BufReader::new(f);
    let mut line = String::new();
    let mut vertices = None;
    let mut faces = None;
    let mut first = true;
    loop {
        line.clear();
        if r.read_line(&mut line).map_err(io)? == 0 {
            return Err(fmt("no end_header".into()));
        }
        let l = line.trim_end();
        if first {
            if l != "ply" {
                return Err(fmt(format!("first line is {l:?}, expected \"ply\"")));
            }
            first = false;
            continue;
        }
        if l == "end_header" {
            break;
        }
        let parts: Vec<&str> = l.split_whitespace().collect();
        match parts.as_slice() {
            ["format", f, _] if *f != "binary_little_endian" => {
                return Err(fmt(format!("format {f} is not binary_little_endian")));
            }
            ["element", "vertex", n] => vertices = n.parse::<usize>().ok(),
            ["element", "face", n] => faces = n.parse::<usize>().ok(),
            _ => {}
        }
    }
    let (nv, nf) = match (vertices, faces) {
        (Some(v), Some(f)) => (v, f),
        _ => return Err(fmt("missing element vertex or face".into())),
    };
    let mut mesh = Mesh::default();
    let mut b = [0u8; 24];
    for _ in 0..nv {
        r.read_exact(&mut b).map_err(io)?;
        let v: [f32; 6] = std::array::from_fn(|i| {
            f32::from_le_bytes(b[4 * i..4 * i + 4].try_into().expect("4 bytes"))
        });
        mesh.positions.push([v[0], v[1], v[2]]);
        mesh.normals.push([v[3], v[4], v[5]]);
        mesh.labels.push(0);
    }
    let mut t = [0u8; 13];
    for i in 0..nf {
        r.read_exact(&mut t).map_err(io)?;
        if t[0] != 3 {
            return Err(fmt(format!("face {i} has {} vertices, expected 3", t[0])));
        }
        let idx: [u32; 3] = std::array::from_fn(|k| {
            i32::from_le_bytes(t[1 + 4 * k..5 + 4 * k].try_into().expect("4 bytes")) as u32
        });
        if idx.iter().any(|&v| v as usize >= nv) {
            return Err(fmt(format!("face {i} refers to a vertex beyond {nv}")));
        }
        mesh.triangles.push(idx);
    }
    Ok(mesh)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip() {
        let mesh = Mesh {
            positions: vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.5]],
            normals: vec![[0.0, 0.0, 1.0]; 3],
            labels: vec![0; 3],
            triangles: vec![[0, 1, 2]],
        };
        let path = std::env::temp_dir().join(format!("fusion-ply-{}.ply", std::process::id()));
        write_ply(&mesh, &path).unwrap();
        let bytes = std::fs::read(&path).unwrap();
        let header_end = bytes
            .windows(11)
            .position(|w| w == b"end_header\n")
            .unwrap()
            + 11;
        assert_eq!(bytes.len() - header_end, 3 * 24 + 13);
        assert_eq!(read_ply(&path).unwrap(), mesh);
        std::fs::write(&path, b"obj\n").unwrap();
        assert!(
            read_ply(&path)
                .unwrap_err()
                .to_string()
                .contains("expected \"ply\"")
        );
        let _ = std::fs::remove_file(&path);
    }
}
