//! Minimal readers for the collision mesh formats URDFs use: STL (binary and ASCII) and
//! Wavefront OBJ (vertices and faces; objects and groups become separate parts, which is how
//! V-HACD convex decompositions are stored).
//!
//! Vertices are returned as written in the file (the mesh frame, normally metres), in f64.

use std::ops::Range;

/// A triangle mesh read from a file.
#[derive(Debug, Clone, PartialEq)]
pub struct MeshData {
    /// Vertex positions in the file's frame.
    pub vertices: Vec<[f64; 3]>,
    /// Triangles as indices into `vertices`, counter-clockwise as in the file.
    pub triangles: Vec<[u32; 3]>,
    /// Ranges of `triangles` forming separate parts (OBJ `o`/`g`); one part for STL.
    pub parts: Vec<Range<usize>>,
}

impl MeshData {
    /// The vertices used by the triangles of `part`, deduplicated by index.
    pub fn part_vertices(&self, part: usize) -> Vec<[f64; 3]> {
        let mut used = vec![false; self.vertices.len()];
        let mut out = Vec::new();
        for t in &self.triangles[self.parts[part].clone()] {
            for &i in t {
                if !std::mem::replace(&mut used[i as usize], true) {
                    out.push(self.vertices[i as usize]);
                }
            }
        }
        out
    }
}

/// Parses an STL file (binary when its size matches the binary layout, ASCII otherwise).
pub fn parse_stl(bytes: &[u8]) -> Result<MeshData, String> {
    if bytes.len() >= 84 {
        let n = u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]]) as usize;
        if n.checked_mul(50).and_then(|b| b.checked_add(84)) == Some(bytes.len()) {
            return parse_binary_stl(bytes, n);
        }
    }
    let head = &bytes[..bytes.len().min(5)];
    if head.eq_ignore_ascii_case(b"solid") {
        let text =
            std::str::from_utf8(bytes).map_err(|e| format!("ASCII STL is not UTF-8: {e}"))?;
        return parse_ascii_stl(text);
    }
    Err(format!(
        "not an STL file: {} bytes, neither 84 + 50 * triangle count (binary) nor starting with `solid` (ASCII)",
        bytes.len()
    ))
}

fn parse_binary_stl(bytes: &[u8], n: usize) -> Result<MeshData, String> {
    let mut vertices = Vec::with_capacity(3 * n);
    let mut triangles = Vec::with_capacity(n);
    let f =
        |o: usize| f32::from_le_bytes([bytes[o], bytes[o + 1], bytes[o + 2], bytes[o + 3]]) as f64;
    for t in 0..n {
        let base = 84 + 50 * t + 12; // skip the normal
        let first = vertices.len() as u32;
        for v in 0..3 {
            let o = base + 12 * v;
            let p = [f(o), f(o + 4), f(o + 8)];
            if p.iter().any(|c| !c.is_finite()) {
                return Err(format!("triangle {t} has a non-finite vertex {p:?}"));
            }
            vertices.push(p);
        }
        triangles.push([first, first + 1, first + 2]);
    }
    if triangles.is_empty() {
        return Err("binary STL has no triangles".into());
    }
    let len = triangles.len();
    Ok(MeshData {
        vertices,
        triangles,
        parts: std::iter::once(0..len).collect(),
    })
}

fn parse_ascii_stl(text: &str) -> Result<MeshData, String> {
    let mut vertices = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let mut it = line.split_whitespace();
        if it.next() == Some("vertex") {
            let mut p = [0.0; 3];
            for c in &mut p {
                *c = it
                    .next()
                    .and_then(|s| s.parse::<f64>().ok())
                    .filter(|v| v.is_finite())
                    .ok_or_else(|| format!("line {}: expected `vertex x y z`", line_no + 1))?;
            }
            vertices.push(p);
        }
    }
    if vertices.is_empty() || vertices.len() % 3 != 0 {
        return Err(format!(
            "ASCII STL has {} vertices, expected a positive multiple of 3",
            vertices.len()
        ));
    }
    let triangles: Vec<[u32; 3]> = (0..vertices.len() as u32 / 3)
        .map(|t| [3 * t, 3 * t + 1, 3 * t + 2])
        .collect();
    let len = triangles.len();
    Ok(MeshData {
        vertices,
        triangles,
        parts: std::iter::once(0..len).collect(),
    })
}

/// Parses a Wavefront OBJ file: `v` and `f` records (polygons are fan-triangulated, negative
/// indices count from the end); `o` and `g` start a new part.
pub fn parse_obj(text: &str) -> Result<MeshData, String> {
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let mut triangles: Vec<[u32; 3]> = Vec::new();
    let mut parts: Vec<Range<usize>> = Vec::new();
    let mut part_start = 0usize;
    let mut face: Vec<u32> = Vec::new();
    for (line_no, line) in text.lines().enumerate() {
        let line_no = line_no + 1;
        let mut it = line.split_whitespace();
        match it.next() {
            Some("v") => {
                let mut p = [0.0; 3];
                for c in &mut p {
                    *c = it
                        .next()
                        .and_then(|s| s.parse::<f64>().ok())
                        .filter(|v| v.is_finite())
                        .ok_or_else(|| format!("line {line_no}: expected `v x y z`"))?;
                }
                vertices.push(p);
            }
            Some("f") => {
                face.clear();
                for token in it {
                    let index_text = token.split('/').next().unwrap_or("");
                    let raw: i64 = index_text
                        .parse()
                        .map_err(|_| format!("line {line_no}: bad face index `{token}`"))?;
                    let index = if raw > 0 {
                        raw - 1
                    } else if raw < 0 {
                        vertices.len() as i64 + raw
                    } else {
                        -1
                    };
                    if index < 0 || index >= vertices.len() as i64 {
                        return Err(format!(
                            "line {line_no}: face index {raw} out of range (1..={} vertices so far)",
                            vertices.len()
                        ));
                    }
                    face.push(index as u32);
                }
                if face.len() < 3 {
                    return Err(format!("line {line_no}: face with {} vertices", face.len()));
                }
                for k in 1..face.len() - 1 {
                    triangles.push([face[0], face[k], face[k + 1]]);
                }
            }
            Some("o") | Some("g") if triangles.len() > part_start => {
                parts.push(part_start..triangles.len());
                part_start = triangles.len();
            }
            _ => {}
        }
    }
    if triangles.len() > part_start {
        parts.push(part_start..triangles.len());
    }
    if triangles.is_empty() {
        return Err("OBJ has no faces".into());
    }
    Ok(MeshData {
        vertices,
        triangles,
        parts,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn binary_stl(tris: &[[[f32; 3]; 3]]) -> Vec<u8> {
        let mut b = vec![0u8; 80];
        b.extend_from_slice(&(tris.len() as u32).to_le_bytes());
        for t in tris {
            b.extend_from_slice(&[0u8; 12]);
            for v in t {
                for c in v {
                    b.extend_from_slice(&c.to_le_bytes());
                }
            }
            b.extend_from_slice(&[0u8; 2]);
        }
        b
    }

    #[test]
    fn binary_stl_round_trip_even_with_solid_header() {
        let mut bytes = binary_stl(&[[[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.5]]]);
        bytes[..5].copy_from_slice(b"solid");
        let m = parse_stl(&bytes).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2]]);
        assert_eq!(m.vertices[2], [0.0, 2.0, 0.5]);
    }

    #[test]
    fn truncated_binary_stl_is_rejected() {
        let bytes = binary_stl(&[[[0.0; 3]; 3]]);
        let err = parse_stl(&bytes[..bytes.len() - 1]).unwrap_err();
        assert!(err.contains("not an STL"), "{err}");
    }

    #[test]
    fn ascii_stl() {
        let text = "solid t\nfacet normal 0 0 1\nouter loop\nvertex 0 0 0\nvertex 1 0 0\nvertex 0 1 0\nendloop\nendfacet\nendsolid t\n";
        let m = parse_stl(text.as_bytes()).unwrap();
        assert_eq!(m.vertices.len(), 3);
        assert_eq!(m.vertices[1], [1.0, 0.0, 0.0]);
    }

    #[test]
    fn obj_quads_negative_indices_and_parts() {
        let text = "o a\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nf 1/1/1 2/2/2 3//3 4\no b\nv 0 0 1\nv 1 0 1\nv 0 1 1\nf -3 -2 -1\n";
        let m = parse_obj(text).unwrap();
        assert_eq!(m.triangles, vec![[0, 1, 2], [0, 2, 3], [4, 5, 6]]);
        assert_eq!(m.parts, vec![0..2, 2..3]);
        assert_eq!(
            m.part_vertices(1),
            vec![[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 1.0, 1.0]]
        );
    }

    #[test]
    fn obj_bad_index_names_line() {
        let err = parse_obj("v 0 0 0\nf 1 2 3\n").unwrap_err();
        assert!(err.starts_with("line 2"), "{err}");
    }
}
