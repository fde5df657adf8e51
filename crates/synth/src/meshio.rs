//! STL (binary and ASCII) and Wavefront OBJ readers.
//!
//! Both return meshes with duplicate vertices merged (STL stores each triangle's corners
//! separately) and triangles oriented outward ([`TriMesh::orient_outward`]). Nothing in a
//! file can make them panic: every problem is a [`MeshError`].

use std::collections::HashMap;
use std::path::Path;

use super::mesh::TriMesh;

/// Why a mesh file could not be read.
#[derive(Debug, thiserror::Error)]
pub enum MeshError {
    /// The file could not be opened or read.
    #[error("cannot read mesh file: {0}")]
    Io(#[from] std::io::Error),
    /// A binary STL is shorter than its header and triangle count say.
    #[error("binary STL truncated: {actual} bytes, {expected} expected for {triangles} triangles")]
    Truncated {
        /// Bytes present.
        actual: u64,
        /// Bytes the header promises (`84 + 50 · triangles`).
        expected: u64,
        /// Triangle count in the header.
        triangles: u64,
    },
    /// A malformed line (1-based line number).
    #[error("line {line}: {message}")]
    Parse {
        /// 1-based line number.
        line: usize,
        /// What is wrong.
        message: String,
    },
    /// A face refers to a vertex that does not exist.
    #[error("line {line}: vertex index {index} out of range ({vertices} vertices)")]
    IndexOutOfRange {
        /// 1-based line number of the face.
        line: usize,
        /// The index as written in the file.
        index: i64,
        /// Number of vertices defined.
        vertices: usize,
    },
    /// A coordinate is NaN or infinite.
    #[error("non-finite vertex coordinate (triangle or line {0})")]
    NonFinite(usize),
    /// The file holds no non-degenerate triangle.
    #[error("mesh has no triangles")]
    Empty,
    /// A PLY file's header or data is malformed.
    #[error("PLY mesh: {0}")]
    Ply(#[from] grindvis_io::CloudIoError),
    /// The file format is not recognised (by extension for [`load_mesh`]).
    #[error("unsupported mesh format: {0}")]
    Unsupported(String),
}

/// Reads an STL file's bytes, binary or ASCII. Binary is recognised by its size
/// (`84 + 50 · n` bytes, even when the header starts with `solid`, as many CAD exporters
/// write); otherwise a file starting with `solid` is parsed as ASCII. Vertices closer than
/// `1e-6 ×` the bounding-box diagonal are merged; triangles that collapse are dropped.
/// Units are whatever the file uses (often mm or inches): see
/// [`TriMesh::scaled_to_longest_side`].
pub fn read_stl(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let binary_count =
        (bytes.len() >= 84).then(|| u64::from(u32::from_le_bytes([bytes[80], bytes[81], bytes[82], bytes[83]])));
    let looks_ascii = bytes.iter().skip_while(|b| b.is_ascii_whitespace()).take(5).eq(b"solid".iter());
    let soup = match binary_count {
        Some(n) if 84 + 50 * n == bytes.len() as u64 => read_binary_stl(bytes, n)?,
        _ if looks_ascii => read_ascii_stl(bytes)?,
        Some(n) if 84 + 50 * n < bytes.len() as u64 => read_binary_stl(bytes, n)?,
        Some(n) => {
            return Err(MeshError::Truncated { actual: bytes.len() as u64, expected: 84 + 50 * n, triangles: n })
        }
        None => return Err(MeshError::Truncated { actual: bytes.len() as u64, expected: 84, triangles: 0 }),
    };
    let mut mesh = merge_soup(&soup)?;
    mesh.orient_outward();
    Ok(mesh)
}

fn read_binary_stl(bytes: &[u8], n: u64) -> Result<Vec<[[f64; 3]; 3]>, MeshError> {
    let mut soup = Vec::with_capacity(n as usize);
    for (t, rec) in bytes[84..].chunks_exact(50).take(n as usize).enumerate() {
        let mut tri = [[0.0; 3]; 3];
        for (k, corner) in tri.iter_mut().enumerate() {
            for (d, c) in corner.iter_mut().enumerate() {
                let o = 12 + 12 * k + 4 * d;
                let v = f32::from_le_bytes([rec[o], rec[o + 1], rec[o + 2], rec[o + 3]]);
                if !v.is_finite() {
                    return Err(MeshError::NonFinite(t));
                }
                *c = f64::from(v);
            }
        }
        soup.push(tri);
    }
    Ok(soup)
}

fn read_ascii_stl(bytes: &[u8]) -> Result<Vec<[[f64; 3]; 3]>, MeshError> {
    let text = String::from_utf8_lossy(bytes);
    let mut soup = Vec::new();
    let mut corners: Vec<[f64; 3]> = Vec::with_capacity(3);
    for (i, line) in text.lines().enumerate() {
        let mut tok = line.split_whitespace();
        match tok.next() {
            Some("vertex") => {
                let v = parse_xyz(&mut tok, i + 1)?;
                corners.push(v);
                if corners.len() > 3 {
                    return Err(parse_err(i + 1, "more than three vertices in a facet"));
                }
            }
            Some("endloop") | Some("endfacet") if !corners.is_empty() => {
                if corners.len() != 3 {
                    return Err(parse_err(i + 1, "facet without exactly three vertices"));
                }
                soup.push([corners[0], corners[1], corners[2]]);
                corners.clear();
            }
            _ => {}
        }
    }
    if !corners.is_empty() {
        return Err(parse_err(text.lines().count(), "unterminated facet"));
    }
    Ok(soup)
}

fn parse_err(line: usize, message: &str) -> MeshError {
    MeshError::Parse { line, message: message.to_string() }
}

fn parse_xyz<'a>(tok: &mut impl Iterator<Item = &'a str>, line: usize) -> Result<[f64; 3], MeshError> {
    let mut v = [0.0; 3];
    for c in &mut v {
        let s = tok.next().ok_or_else(|| parse_err(line, "expected three coordinates"))?;
        *c = s.parse::<f64>().map_err(|e| parse_err(line, &format!("bad coordinate {s:?}: {e}")))?;
        if !c.is_finite() {
            return Err(MeshError::NonFinite(line));
        }
    }
    Ok(v)
}

/// Merges a triangle soup into an indexed mesh: corners within `1e-6 ×` the bounding-box
/// diagonal share one vertex (quantised hashing, neighbouring cells checked).
fn merge_soup(soup: &[[[f64; 3]; 3]]) -> Result<TriMesh, MeshError> {
    let all = soup.iter().flatten();
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for v in all {
        for k in 0..3 {
            lo[k] = lo[k].min(v[k]);
            hi[k] = hi[k].max(v[k]);
        }
    }
    if soup.is_empty() {
        return Err(MeshError::Empty);
    }
    let diag = super::vec3::norm(super::vec3::sub(hi, lo));
    let tol = (diag * 1e-6).max(1e-12);
    let key = |v: &[f64; 3]| -> [i64; 3] { [0, 1, 2].map(|k| ((v[k] - lo[k]) / tol).round() as i64) };
    let mut cells: HashMap<[i64; 3], Vec<u32>> = HashMap::with_capacity(soup.len() * 2);
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let mut triangles = Vec::with_capacity(soup.len());
    for tri in soup {
        let mut idx = [0u32; 3];
        for (slot, v) in idx.iter_mut().zip(tri) {
            let k = key(v);
            let mut found = None;
            'search: for dx in -1..=1 {
                for dy in -1..=1 {
                    for dz in -1..=1 {
                        if let Some(list) = cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                            for &i in list {
                                if super::vec3::dist2(vertices[i as usize], *v) <= tol * tol {
                                    found = Some(i);
                                    break 'search;
                                }
                            }
                        }
                    }
                }
            }
            *slot = match found {
                Some(i) => i,
                None => {
                    let i = u32::try_from(vertices.len()).map_err(|_| parse_err(0, "more than 2^32 vertices"))?;
                    vertices.push(*v);
                    cells.entry(k).or_default().push(i);
                    i
                }
            };
        }
        if idx[0] != idx[1] && idx[1] != idx[2] && idx[0] != idx[2] {
            triangles.push(idx);
        }
    }
    if triangles.is_empty() {
        return Err(MeshError::Empty);
    }
    Ok(TriMesh { vertices, triangles })
}

/// Reads a Wavefront OBJ file's bytes: `v x y z` lines and `f` lines whose corners may be
/// written `i`, `i/t`, `i//n` or `i/t/n`, with 1-based or negative (relative) indices.
/// Polygons are fan-triangulated; everything else (normals, texture coordinates, groups,
/// materials, lines) is ignored. Vertices are kept as written (not merged); triangles are
/// oriented outward.
pub fn read_obj(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let text = String::from_utf8_lossy(bytes);
    let mut vertices: Vec<[f64; 3]> = Vec::new();
    let mut faces: Vec<([i64; 3], usize)> = Vec::new();
    let mut poly: Vec<i64> = Vec::new();
    for (i, line) in text.lines().enumerate() {
        let line_no = i + 1;
        let line = line.split('#').next().unwrap_or("");
        let mut tok = line.split_whitespace();
        match tok.next() {
            Some("v") => vertices.push(parse_xyz(&mut tok, line_no)?),
            Some("f") => {
                poly.clear();
                for corner in tok {
                    let s = corner.split('/').next().unwrap_or("");
                    let raw: i64 = s.parse().map_err(|_| parse_err(line_no, &format!("bad face index {corner:?}")))?;
                    let n = vertices.len() as i64;
                    let index = match raw {
                        r if r > 0 => r - 1,
                        r if r < 0 => n + r,
                        _ => -1,
                    };
                    if index < 0 {
                        return Err(MeshError::IndexOutOfRange { line: line_no, index: raw, vertices: vertices.len() });
                    }
                    poly.push(index);
                }
                if poly.len() < 3 {
                    return Err(parse_err(line_no, "face with fewer than three corners"));
                }
                for k in 1..poly.len() - 1 {
                    faces.push(([poly[0], poly[k], poly[k + 1]], line_no));
                }
            }
            _ => {}
        }
    }
    let n = vertices.len();
    let mut triangles = Vec::with_capacity(faces.len());
    for (f, line) in faces {
        let mut t = [0u32; 3];
        for (slot, &index) in t.iter_mut().zip(&f) {
            *slot = u32::try_from(index).ok().filter(|&i| (i as usize) < n).ok_or(MeshError::IndexOutOfRange {
                line,
                index: index + 1,
                vertices: n,
            })?;
        }
        if t[0] != t[1] && t[1] != t[2] && t[0] != t[2] {
            triangles.push(t);
        }
    }
    if triangles.is_empty() {
        return Err(MeshError::Empty);
    }
    let mut mesh = TriMesh { vertices, triangles };
    mesh.orient_outward();
    Ok(mesh)
}

/// Reads a PLY mesh's bytes (ascii or binary, either byte order): the `vertex` element's
/// `x y z` and the `face` element's `vertex_indices` (or `vertex_index`) lists, polygons
/// split into triangle fans. Vertices are merged and degenerate triangles dropped as for
/// [`read_stl`]; units are the file's own.
pub fn read_ply(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let (vertices, faces) = grindvis_io::read_ply_mesh(bytes)?;
    let mut soup = Vec::with_capacity(faces.len());
    for (t, f) in faces.iter().enumerate() {
        let mut tri = [[0.0; 3]; 3];
        for (corner, &i) in tri.iter_mut().zip(f) {
            let v = vertices.get(i as usize).ok_or_else(|| grindvis_io::CloudIoError::Data {
                format: "PLY",
                byte_offset: None,
                line: None,
                message: format!("face {t} refers to vertex {i}, but there are {} vertices", vertices.len()),
            })?;
            if !v.iter().all(|c| c.is_finite()) {
                return Err(MeshError::NonFinite(t));
            }
            *corner = v.map(f64::from);
        }
        soup.push(tri);
    }
    let mut mesh = merge_soup(&soup)?;
    mesh.orient_outward();
    Ok(mesh)
}

/// Reads a mesh file, choosing the reader by extension (`.stl`, `.obj` or `.ply`, any case).
pub fn load_mesh(path: &Path) -> Result<TriMesh, MeshError> {
    let ext = path.extension().and_then(|e| e.to_str()).map(str::to_ascii_lowercase).unwrap_or_default();
    match ext.as_str() {
        "stl" => read_stl(&std::fs::read(path)?),
        "obj" => read_obj(&std::fs::read(path)?),
        "ply" => read_ply(&std::fs::read(path)?),
        _ => Err(MeshError::Unsupported(path.display().to_string())),
    }
}

#[cfg(test)]
mod tests;
