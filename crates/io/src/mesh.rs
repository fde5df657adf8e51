//! Triangle-mesh readers: STL (binary and ASCII), Wavefront OBJ (triangles and polygons)
//! and PLY with a `face` element, into [`grindvis_core::mesh::TriMesh`].
//!
//! [`read_mesh_bytes`] is the entry point the service uses: the format from the content
//! ([`MeshFormat::sniff`]), a triangle limit checked before decoding where the file declares
//! its count, and the repairs of [`repair`] (degenerate and duplicated triangles dropped,
//! winding made consistent and outward) reported in [`LoadedMesh::repairs`]. The per-format
//! readers return meshes with duplicate vertices merged (STL stores each triangle's corners
//! separately) and repaired the same way. Nothing in a file can make them panic: every
//! problem is a [`MeshError`] that says where.

use std::collections::HashMap;
use std::path::Path;

use grindvis_core::mesh::vec3;
use grindvis_core::mesh::TriMesh;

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
    /// A vertex coordinate of triangle `0` (0-based, in file order) is NaN or infinite.
    #[error("triangle {0} has a non-finite vertex coordinate (NaN or infinity)")]
    NonFinite(usize),
    /// A vertex coordinate on line `0` (1-based) is NaN or infinite.
    #[error("line {0}: non-finite vertex coordinate (NaN or infinity)")]
    NonFiniteLine(usize),
    /// The file declares more triangles than the caller accepts (checked before decoding
    /// where the header carries the count: binary STL, PLY).
    #[error("the mesh has {declared} triangles, more than the limit of {max} (max_triangles); simplify the mesh or raise the limit")]
    TooManyTriangles {
        /// Triangles the file declares (or holds, for ASCII STL and OBJ).
        declared: u64,
        /// The limit.
        max: usize,
    },
    /// The file holds no non-degenerate triangle.
    #[error("mesh has no triangles")]
    Empty,
    /// A PLY file's header or data is malformed.
    #[error("PLY mesh: {0}")]
    Ply(#[from] crate::CloudIoError),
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
    finish(parse_stl(bytes)?).map(|(mesh, _)| mesh)
}

fn parse_stl(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let binary_count = stl_count(bytes);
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
    merge_soup(&soup)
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
            return Err(MeshError::NonFiniteLine(line));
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
    let diag = vec3::norm(vec3::sub(hi, lo));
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
                                if vec3::dist2(vertices[i as usize], *v) <= tol * tol {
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
        // Collapsed triangles are kept for `repair` to count.
        triangles.push(idx);
    }
    Ok(TriMesh { vertices, triangles })
}

/// Reads a Wavefront OBJ file's bytes: `v x y z` lines and `f` lines whose corners may be
/// written `i`, `i/t`, `i//n` or `i/t/n`, with 1-based or negative (relative) indices.
/// Polygons are fan-triangulated; everything else (normals, texture coordinates, groups,
/// materials, lines) is ignored. Vertices are kept as written (not merged); triangles are
/// oriented outward.
pub fn read_obj(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    finish(parse_obj(bytes)?).map(|(mesh, _)| mesh)
}

fn parse_obj(bytes: &[u8]) -> Result<TriMesh, MeshError> {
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
        triangles.push(t);
    }
    Ok(TriMesh { vertices, triangles })
}

/// Reads a PLY mesh's bytes (ascii or binary, either byte order): the `vertex` element's
/// `x y z` and the `face` element's `vertex_indices` (or `vertex_index`) lists, polygons
/// split into triangle fans. Vertices are merged and degenerate triangles dropped as for
/// [`read_stl`]; units are the file's own.
pub fn read_ply(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    finish(parse_ply(bytes)?).map(|(mesh, _)| mesh)
}

fn parse_ply(bytes: &[u8]) -> Result<TriMesh, MeshError> {
    let (vertices, faces) = crate::read_ply_mesh(bytes)?;
    let mut soup = Vec::with_capacity(faces.len());
    for (t, f) in faces.iter().enumerate() {
        let mut tri = [[0.0; 3]; 3];
        for (corner, &i) in tri.iter_mut().zip(f) {
            let v = vertices.get(i as usize).ok_or_else(|| crate::CloudIoError::Data {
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
    merge_soup(&soup)
}

/// Reads a mesh file: the format from the extension (`.stl`, `.obj`, `.ply`, any case) or
/// else from the content ([`MeshFormat::sniff`]).
pub fn load_mesh(path: &Path) -> Result<TriMesh, MeshError> {
    let bytes = std::fs::read(path)?;
    let format = MeshFormat::from_path(path).or_else(|| MeshFormat::sniff(&bytes));
    match format {
        Some(f) => read_mesh_bytes(&bytes, Some(f), None).map(|l| l.mesh),
        None => Err(MeshError::Unsupported(path.display().to_string())),
    }
}

/// A triangle-mesh file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum MeshFormat {
    /// STL, binary or ASCII.
    Stl,
    /// Wavefront OBJ.
    Obj,
    /// Stanford PLY with a `face` element.
    Ply,
}

impl MeshFormat {
    /// The format named by a path's extension (`.stl`, `.obj`, `.ply`; any case). A `.ply`
    /// may hold a point cloud instead: [`MeshFormat::sniff`] tells.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "stl" => Some(Self::Stl),
            "obj" => Some(Self::Obj),
            "ply" => Some(Self::Ply),
            _ => None,
        }
    }

    /// The mesh format recognised from a file's content, or `None` for anything else (a
    /// point cloud included): a PLY header declaring a non-empty `face` element; a binary STL
    /// (exactly `84 + 50 · n` bytes, `n > 0`, and no PLY or PCD magic); an ASCII STL (`solid`
    /// then a `facet`); an OBJ (its first data line a `v`, `vn`, `vt`, `o`, `g` or `mtllib`
    /// statement).
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        match crate::CloudFormat::sniff(bytes) {
            Some(crate::CloudFormat::Ply) => return (ply_face_count(bytes) > 0).then_some(Self::Ply),
            Some(_) => return None,
            None => {}
        }
        if stl_count(bytes).is_some_and(|n| n > 0 && 84 + 50 * n == bytes.len() as u64) {
            return Some(Self::Stl);
        }
        let head = &bytes[..bytes.len().min(4096)];
        let text = String::from_utf8_lossy(head);
        let mut lines = text.lines().map(str::trim).filter(|l| !l.is_empty() && !l.starts_with('#'));
        let first = lines.next()?;
        if first.starts_with("solid") && text.contains("facet") {
            return Some(Self::Stl);
        }
        let keyword = first.split_whitespace().next()?;
        matches!(keyword, "v" | "vn" | "vt" | "o" | "g" | "mtllib" | "s" | "usemtl").then_some(Self::Obj)
    }

    /// Short upper-case name used in messages (`"STL"`, `"OBJ"`, `"PLY"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Stl => "STL",
            Self::Obj => "OBJ",
            Self::Ply => "PLY",
        }
    }
}

/// The triangle count a binary STL header declares (bytes 80–83), if the bytes reach it.
fn stl_count(bytes: &[u8]) -> Option<u64> {
    let count: [u8; 4] = bytes.get(80..84)?.try_into().ok()?;
    Some(u64::from(u32::from_le_bytes(count)))
}

/// The count a PLY header declares for its `face` element (0 without one or for a
/// malformed header: the cloud reader then says what is wrong).
fn ply_face_count(bytes: &[u8]) -> u64 {
    let head = &bytes[..bytes.len().min(16 * 1024)];
    let text = String::from_utf8_lossy(head);
    for line in text.lines().take(256) {
        let mut tok = line.split_whitespace();
        match (tok.next(), tok.next(), tok.next()) {
            (Some("end_header"), ..) => break,
            (Some("element"), Some("face"), Some(n)) => return n.parse().unwrap_or(0),
            _ => {}
        }
    }
    0
}

/// What [`repair`] changed in a mesh.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct MeshRepairs {
    /// Triangles dropped for having (nearly) no area: collapsed corners or three corners on
    /// a line (area below `1e-12 ×` the squared bounding-box diagonal).
    pub degenerate: usize,
    /// Triangles dropped because another one has the same three vertices.
    pub duplicated: usize,
    /// Triangles whose winding was reversed to agree with their neighbours and face outward
    /// ([`TriMesh::orient_outward`]).
    pub reoriented: usize,
}

impl MeshRepairs {
    /// True when nothing had to be changed.
    pub fn is_clean(&self) -> bool {
        *self == Self::default()
    }
}

impl std::fmt::Display for MeshRepairs {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} degenerate and {} duplicated triangles dropped, {} re-wound",
            self.degenerate, self.duplicated, self.reoriented
        )
    }
}

/// Drops degenerate and duplicated triangles of `mesh` and orients the rest consistently
/// outward. Unused vertices are kept (they change nothing downstream).
pub fn repair(mesh: &mut TriMesh) -> MeshRepairs {
    let mut repairs = MeshRepairs::default();
    let diag2 = mesh.bounds().map_or(0.0, |(lo, hi)| vec3::dist2(lo, hi));
    let before = mesh.triangles.len();
    let mut kept = Vec::with_capacity(before);
    for t in 0..before {
        if 2.0 * mesh.triangle_area(t) > 1e-12 * diag2 {
            kept.push(mesh.triangles[t]);
        }
    }
    repairs.degenerate = before - kept.len();
    let mut keys: Vec<([u32; 3], usize)> = kept
        .iter()
        .enumerate()
        .map(|(i, t)| {
            let mut k = *t;
            k.sort_unstable();
            (k, i)
        })
        .collect();
    keys.sort_unstable();
    let mut duplicate = vec![false; kept.len()];
    for w in keys.windows(2) {
        if w[0].0 == w[1].0 {
            duplicate[w[1].1] = true;
        }
    }
    repairs.duplicated = duplicate.iter().filter(|&&d| d).count();
    mesh.triangles = kept.into_iter().zip(&duplicate).filter(|(_, &d)| !d).map(|(t, _)| t).collect();
    repairs.reoriented = mesh.orient_outward();
    repairs
}

/// A mesh read by [`read_mesh_bytes`], with what the reader had to repair.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedMesh {
    /// The mesh (the file's units), oriented outward.
    pub mesh: TriMesh,
    /// The format the bytes were parsed as.
    pub format: MeshFormat,
    /// What was repaired.
    pub repairs: MeshRepairs,
}

/// Parses a mesh held in memory. `format: None` sniffs it ([`MeshFormat::sniff`]). A file
/// declaring more than `max_triangles` triangles is refused before decoding
/// ([`MeshError::TooManyTriangles`]); ASCII formats are counted after parsing (their size
/// bounds the memory either way).
///
/// # Errors
/// [`MeshError::Unsupported`] when the content is no mesh format, and the parse errors of
/// each reader, each naming the line, byte or triangle.
pub fn read_mesh_bytes(
    bytes: &[u8],
    format: Option<MeshFormat>,
    max_triangles: Option<usize>,
) -> Result<LoadedMesh, MeshError> {
    let format = format
        .or_else(|| MeshFormat::sniff(bytes))
        .ok_or_else(|| MeshError::Unsupported("the content is not STL, OBJ or a PLY with faces".to_string()))?;
    let too_many = |declared: u64, max: usize| MeshError::TooManyTriangles { declared, max };
    if let Some(max) = max_triangles {
        let declared = match format {
            MeshFormat::Ply => Some(ply_face_count(bytes)),
            MeshFormat::Stl if !bytes.starts_with(b"solid") => stl_count(bytes),
            _ => None,
        };
        if let Some(n) = declared.filter(|&n| n > max as u64) {
            return Err(too_many(n, max));
        }
    }
    let raw = match format {
        MeshFormat::Stl => parse_stl(bytes)?,
        MeshFormat::Obj => parse_obj(bytes)?,
        MeshFormat::Ply => parse_ply(bytes)?,
    };
    if let Some(max) = max_triangles.filter(|&m| raw.triangles.len() > m) {
        return Err(too_many(raw.triangles.len() as u64, max));
    }
    let (mesh, repairs) = finish(raw)?;
    Ok(LoadedMesh { mesh, format, repairs })
}

/// Writes `mesh` as binary STL: an 80-byte header, the count, then per triangle its face
/// normal and corners as little-endian f32 (mm).
///
/// # Errors
/// The writer's error; a mesh of more than 2³² − 1 triangles is refused as `InvalidInput`.
pub fn write_stl(w: &mut impl std::io::Write, mesh: &TriMesh) -> std::io::Result<()> {
    let n = u32::try_from(mesh.triangles.len())
        .map_err(|_| std::io::Error::new(std::io::ErrorKind::InvalidInput, "more than 2^32 - 1 triangles"))?;
    let mut header = [b' '; 80];
    header[..23].copy_from_slice(b"grindvis sample mesh mm");
    let mut out = Vec::with_capacity(84 + 50 * mesh.triangles.len());
    out.extend_from_slice(&header);
    out.extend_from_slice(&n.to_le_bytes());
    for t in 0..mesh.triangles.len() {
        for c in mesh.face_normal(t) {
            out.extend_from_slice(&(c as f32).to_le_bytes());
        }
        for v in mesh.corners(t) {
            for c in v {
                out.extend_from_slice(&(c as f32).to_le_bytes());
            }
        }
        out.extend_from_slice(&[0, 0]);
    }
    w.write_all(&out)
}

/// Repairs a parsed mesh; [`MeshError::Empty`] when no triangle survives.
fn finish(mut mesh: TriMesh) -> Result<(TriMesh, MeshRepairs), MeshError> {
    let repairs = repair(&mut mesh);
    if mesh.triangles.is_empty() {
        return Err(MeshError::Empty);
    }
    Ok((mesh, repairs))
}

#[cfg(test)]
mod tests;
