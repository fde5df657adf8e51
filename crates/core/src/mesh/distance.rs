//! [`MeshSurface`]: exact signed distances from points to a triangle mesh.
//!
//! The only user of parry3d: its `TriMesh` keeps a bounding-volume hierarchy over the
//! triangles and projects a point onto the nearest one; with the mesh flagged as oriented it
//! also keeps the angle-weighted pseudo-normals of edges and vertices, which give the side of
//! a point whose foot lies on an edge or a corner (Bærentzen & Aanæs, *IEEE TVCG* 2005).
//! Everything else in grindvis sees plain arrays.

use parry3d::math::Vector;
use parry3d::query::PointQueryWithLocation;
use parry3d::shape::{TriMesh as ParryMesh, TriMeshFlags};

use super::TriMesh;

/// A mesh prepared for point queries: the triangles (f32, mm) in a BVH with their
/// pseudo-normals.
pub struct MeshSurface {
    mesh: ParryMesh,
    normals: Vec<[f32; 3]>,
}

impl std::fmt::Debug for MeshSurface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshSurface").field("triangles", &self.normals.len()).finish()
    }
}

/// The nearest point of a [`MeshSurface`] to a query point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SurfaceDistance {
    /// Signed distance (mm): positive outside the surface (on the side its outward normals
    /// point to), negative inside — extra material above a sample face is positive.
    pub distance_mm: f32,
    /// The nearest point on the surface (mm).
    pub foot: [f32; 3],
    /// The triangle the foot lies on.
    pub triangle: u32,
}

impl MeshSurface {
    /// Builds the BVH over `mesh` (mm; triangles oriented outward, as the readers and
    /// [`TriMesh::orient_outward`] leave them). `None` for a mesh without triangles.
    ///
    /// # Performance
    /// A binned SAH build, about 0.1 s per 200 k triangles on one core.
    pub fn new(mesh: &TriMesh) -> Option<Self> {
        if mesh.triangles.is_empty() {
            return None;
        }
        let vertices: Vec<Vector> =
            mesh.vertices.iter().map(|v| Vector::new(v[0] as f32, v[1] as f32, v[2] as f32)).collect();
        let normals = (0..mesh.triangles.len()).map(|t| mesh.face_normal(t).map(|c| c as f32)).collect();
        let mesh = ParryMesh::with_flags(vertices, mesh.triangles.clone(), TriMeshFlags::ORIENTED).ok()?;
        Some(Self { mesh, normals })
    }

    /// Number of triangles.
    pub fn triangles(&self) -> usize {
        self.normals.len()
    }

    /// Unit outward normal of triangle `t` (`[0, 0, 0]` for a degenerate one).
    pub fn normal(&self, t: u32) -> [f32; 3] {
        self.normals.get(t as usize).copied().unwrap_or([0.0; 3])
    }

    /// The nearest surface point to `p` (mm, mesh frame) and the signed distance to it, or
    /// `None` when no triangle lies within `max_mm` (or `p` is not finite). The sign comes
    /// from the face normal where the foot is inside a triangle and from the edge or vertex
    /// pseudo-normal where it is on an edge or a corner, so it is right on both sides of a
    /// sharp edge.
    pub fn signed_distance(&self, p: [f32; 3], max_mm: f32) -> Option<SurfaceDistance> {
        let q = Vector::new(p[0], p[1], p[2]);
        let (proj, (triangle, _)) = self.mesh.project_local_point_and_get_location_with_max_dist(q, false, max_mm)?;
        let d = (q - proj.point).length();
        Some(SurfaceDistance {
            distance_mm: if proj.is_inside { -d } else { d },
            foot: [proj.point.x, proj.point.y, proj.point.z],
            triangle,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn signed_distances_to_a_box() {
        let surface = MeshSurface::new(&TriMesh::cuboid([20.0, 10.0, 4.0])).unwrap();
        assert_eq!(surface.triangles(), 12);
        // Above the top face, below it (inside), beyond an edge and a corner.
        let cases = [
            ([1.0, 2.0, 2.5], 0.5),
            ([1.0, 2.0, 1.5], -0.5),
            ([3.0, 0.0, -0.5], -1.5),
            ([11.0, 0.0, 3.0], 2f32.sqrt()),
            ([11.0, 6.0, 3.0], 3f32.sqrt()),
        ];
        for (p, want) in cases {
            let got = surface.signed_distance(p, 100.0).unwrap();
            assert!((got.distance_mm - want).abs() < 1e-5, "{p:?}: {} vs {want}", got.distance_mm);
        }
        let top = surface.signed_distance([1.0, 2.0, 2.5], 100.0).unwrap();
        assert_eq!(surface.normal(top.triangle), [0.0, 0.0, 1.0]);
        assert!((top.foot[2] - 2.0).abs() < 1e-6);
        assert!(surface.signed_distance([0.0, 0.0, 50.0], 10.0).is_none());
        assert!(surface.signed_distance([f32::NAN, 0.0, 0.0], 10.0).is_none());
    }
}
