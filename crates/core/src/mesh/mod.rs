//! Triangle meshes: geometry, outward orientation, uniform surface sampling, and exact
//! signed distances to the surface.
//!
//! - [`TriMesh`]: the indexed mesh (mm, f64 vertices) of a CAD sample or a synthetic part;
//!   [`TriMesh::orient_outward`] repairs inconsistent winding. The file readers (STL, OBJ,
//!   PLY) are in `grindvis-io`.
//! - [`TriMesh::sample`] ([`Sampling`]): area-uniform points with exact face normals.
//! - [`MeshSurface`]: the signed distance of a point to the triangles (a BVH from parry3d,
//!   the only user of that crate, as kiddo is behind [`crate::cloud::KdIndex`]).
//! - [`vec3`]: plain `[f64; 3]` helpers.

mod distance;
mod sampling;
pub mod vec3;

pub use distance::{MeshSurface, SurfaceDistance};
pub use sampling::Sampling;

use crate::math::Iso3;
use vec3::{add, cross, dot, norm, normalize, scale, sub};

/// An indexed triangle mesh in mm (f64 vertices).
///
/// Triangles are counter-clockwise seen from outside, so the right-hand face normal
/// `(b − a) × (c − a)` points out of the solid ([`TriMesh::orient_outward`] makes it so).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct TriMesh {
    /// Vertex positions (mm).
    pub vertices: Vec<[f64; 3]>,
    /// Vertex indices of each triangle (into `vertices`).
    pub triangles: Vec<[u32; 3]>,
}

impl TriMesh {
    /// A closed, outward-oriented box with the given side lengths (mm), centered at the origin.
    pub fn cuboid(size: [f64; 3]) -> TriMesh {
        let h = size.map(|s| 0.5 * s);
        let vertices = (0..8)
            .map(|i| {
                [
                    if i & 1 == 0 { -h[0] } else { h[0] },
                    if i & 2 == 0 { -h[1] } else { h[1] },
                    if i & 4 == 0 { -h[2] } else { h[2] },
                ]
            })
            .collect();
        // Quads counter-clockwise seen from outside.
        let quads = [
            [0, 2, 3, 1], // -z
            [4, 5, 7, 6], // +z
            [0, 1, 5, 4], // -y
            [2, 6, 7, 3], // +y
            [0, 4, 6, 2], // -x
            [1, 3, 7, 5], // +x
        ];
        let triangles = quads.iter().flat_map(|q| [[q[0], q[1], q[2]], [q[0], q[2], q[3]]]).collect();
        TriMesh { vertices, triangles }
    }

    /// The corners `[a, b, c]` of triangle `t` (mm).
    #[inline]
    pub fn corners(&self, t: usize) -> [[f64; 3]; 3] {
        let [a, b, c] = self.triangles[t];
        [self.vertices[a as usize], self.vertices[b as usize], self.vertices[c as usize]]
    }

    /// Unit outward normal of triangle `t` (`[0, 0, 0]` for a degenerate triangle).
    pub fn face_normal(&self, t: usize) -> [f64; 3] {
        let [a, b, c] = self.corners(t);
        normalize(cross(sub(b, a), sub(c, a))).unwrap_or([0.0; 3])
    }

    /// Area of triangle `t` (mm²).
    pub fn triangle_area(&self, t: usize) -> f64 {
        let [a, b, c] = self.corners(t);
        0.5 * norm(cross(sub(b, a), sub(c, a)))
    }

    /// Total surface area (mm²).
    pub fn area(&self) -> f64 {
        (0..self.triangles.len()).map(|t| self.triangle_area(t)).sum()
    }

    /// Signed enclosed volume (mm³): positive for a closed mesh oriented outward.
    pub fn signed_volume(&self) -> f64 {
        signed_volume_of(self, 0..self.triangles.len())
    }

    /// Axis-aligned bounds `(min, max)` in mm, or `None` without vertices.
    pub fn bounds(&self) -> Option<([f64; 3], [f64; 3])> {
        let first = *self.vertices.first()?;
        Some(self.vertices.iter().fold((first, first), |(mut lo, mut hi), v| {
            for k in 0..3 {
                lo[k] = lo[k].min(v[k]);
                hi[k] = hi[k].max(v[k]);
            }
            (lo, hi)
        }))
    }

    /// Center of the bounding box (mm); the origin for an empty mesh.
    pub fn bbox_center(&self) -> [f64; 3] {
        self.bounds().map_or([0.0; 3], |(lo, hi)| scale(add(lo, hi), 0.5))
    }

    /// Bounding-box side lengths (mm).
    pub fn extent(&self) -> [f64; 3] {
        self.bounds().map_or([0.0; 3], |(lo, hi)| sub(hi, lo))
    }

    /// The mesh translated so its bounding-box center is the origin, then scaled uniformly
    /// so the longest bounding-box side is `longest_mm` (e.g. a CAD part in inches to a
    /// 150 mm part). A mesh with zero extent, or a non-positive `longest_mm`, is only centered.
    pub fn scaled_to_longest_side(&self, longest_mm: f64) -> TriMesh {
        let c = self.bbox_center();
        let e = self.extent();
        let longest = e[0].max(e[1]).max(e[2]);
        let s = if longest > 0.0 && longest_mm > 0.0 && longest_mm.is_finite() { longest_mm / longest } else { 1.0 };
        TriMesh {
            vertices: self.vertices.iter().map(|&v| scale(sub(v, c), s)).collect(),
            triangles: self.triangles.clone(),
        }
    }

    /// The mesh moved by `iso` (a `b_from_a` transform; orientation is preserved).
    pub fn transformed(&self, iso: &Iso3) -> TriMesh {
        let m = iso.to_homogeneous();
        let vertices = self
            .vertices
            .iter()
            .map(|v| {
                let mut out = [0.0; 3];
                for (r, o) in out.iter_mut().enumerate() {
                    *o = m[(r, 0)] * v[0] + m[(r, 1)] * v[1] + m[(r, 2)] * v[2] + m[(r, 3)];
                }
                out
            })
            .collect();
        TriMesh { vertices, triangles: self.triangles.clone() }
    }

    /// This mesh and `other` as one mesh (`other`'s triangles come after this one's).
    pub fn merged(&self, other: &TriMesh) -> TriMesh {
        let base = self.vertices.len() as u32;
        let mut m = self.clone();
        m.vertices.extend_from_slice(&other.vertices);
        m.triangles.extend(other.triangles.iter().map(|t| t.map(|i| i + base)));
        m
    }

    /// True when every edge is shared by exactly two triangles that traverse it in
    /// opposite directions (closed, manifold and consistently oriented).
    pub fn is_closed_and_consistent(&self) -> bool {
        let edges = sorted_edges(self);
        let mut i = 0;
        while i < edges.len() {
            let mut j = i;
            while j < edges.len() && edges[j].0 == edges[i].0 {
                j += 1;
            }
            if j - i != 2 || edges[i].2 == edges[i + 1].2 {
                return false;
            }
            i = j;
        }
        !edges.is_empty()
    }

    /// Orients the triangles consistently within each edge-connected component (flood fill
    /// over manifold edges), then flips every component whose signed volume is negative, so
    /// face normals point outward. Open components are made consistent and flipped by the
    /// same volume rule (well defined for nearly closed meshes). Returns the number of
    /// triangles flipped.
    pub fn orient_outward(&mut self) -> usize {
        let n = self.triangles.len();
        let edges = sorted_edges(self);
        // Adjacency over manifold edges: (neighbour, same_direction).
        let mut adj: Vec<Vec<(u32, bool)>> = vec![Vec::new(); n];
        let mut i = 0;
        while i < edges.len() {
            let mut j = i;
            while j < edges.len() && edges[j].0 == edges[i].0 {
                j += 1;
            }
            if j - i == 2 {
                let (a, b) = (edges[i], edges[i + 1]);
                let same = a.2 == b.2;
                adj[a.1 as usize].push((b.1, same));
                adj[b.1 as usize].push((a.1, same));
            }
            i = j;
        }
        let mut flip = vec![false; n];
        let mut seen = vec![false; n];
        let mut flipped = 0;
        let mut stack = Vec::new();
        for seed in 0..n {
            if seen[seed] {
                continue;
            }
            let mut component = vec![seed];
            seen[seed] = true;
            stack.push(seed);
            while let Some(t) = stack.pop() {
                for &(u, same) in &adj[t] {
                    let u = u as usize;
                    if !seen[u] {
                        seen[u] = true;
                        // Neighbours must traverse the shared edge in opposite directions.
                        flip[u] = flip[t] ^ same;
                        component.push(u);
                        stack.push(u);
                    }
                }
            }
            for &t in &component {
                if flip[t] {
                    self.triangles[t].swap(1, 2);
                }
            }
            if signed_volume_of(self, component.iter().copied()) < 0.0 {
                for &t in &component {
                    self.triangles[t].swap(1, 2);
                }
                flipped += component.iter().filter(|&&t| !flip[t]).count();
            } else {
                flipped += component.iter().filter(|&&t| flip[t]).count();
            }
        }
        flipped
    }
}

/// Signed volume (mm³) of the triangles `tris`, by the divergence theorem about the
/// centroid of their first vertex (translation-invariant for closed components).
fn signed_volume_of(mesh: &TriMesh, tris: impl Iterator<Item = usize>) -> f64 {
    let mut origin = None;
    let mut v = 0.0;
    for t in tris {
        let [a, b, c] = mesh.corners(t);
        let o = *origin.get_or_insert(a);
        let (a, b, c) = (sub(a, o), sub(b, o), sub(c, o));
        v += dot(a, cross(b, c));
    }
    v / 6.0
}

/// Every directed triangle edge as `(undirected key, triangle, forward?)`, sorted by key.
fn sorted_edges(mesh: &TriMesh) -> Vec<(u64, u32, bool)> {
    let mut edges = Vec::with_capacity(mesh.triangles.len() * 3);
    for (t, tri) in mesh.triangles.iter().enumerate() {
        for k in 0..3 {
            let (a, b) = (tri[k], tri[(k + 1) % 3]);
            let key = (u64::from(a.min(b)) << 32) | u64::from(a.max(b));
            edges.push((key, t as u32, a < b));
        }
    }
    edges.sort_unstable();
    edges
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cuboid(size: [f64; 3]) -> TriMesh {
        TriMesh::cuboid(size)
    }

    #[test]
    fn cube_geometry() {
        let cube = cuboid([20.0, 10.0, 4.0]);
        assert!(cube.is_closed_and_consistent());
        assert!((cube.area() - 2.0 * (200.0 + 80.0 + 40.0)).abs() < 1e-9);
        assert!((cube.signed_volume() - 800.0).abs() < 1e-9);
        assert_eq!(cube.face_normal(0), [0.0, 0.0, -1.0]);
    }

    #[test]
    fn orientation_is_repaired() {
        let mut cube = cuboid([3.0, 4.0, 5.0]);
        let good = cube.clone();
        for t in [0, 3, 7] {
            cube.triangles[t].swap(0, 1);
        }
        // Whole mesh inside out + some flipped faces.
        let mut inverted = good.clone();
        for t in &mut inverted.triangles {
            t.swap(1, 2);
        }
        assert_eq!(cube.orient_outward(), 3);
        assert!(cube.is_closed_and_consistent() && cube.signed_volume() > 0.0);
        assert_eq!(inverted.orient_outward(), 12);
        assert!(inverted.signed_volume() > 0.0);
    }

    #[test]
    fn scaled_and_centered() {
        let m = cuboid([2.0, 1.0, 0.5]).transformed(&Iso3::translation(5.0, 6.0, 7.0));
        let s = m.scaled_to_longest_side(100.0);
        assert!(norm(s.bbox_center()) < 1e-9);
        let e = s.extent();
        assert!((e[0] - 100.0).abs() < 1e-9 && (e[1] - 50.0).abs() < 1e-9);
    }
}
