//! [`MeshSurface`]: exact signed distances from points to a triangle mesh.
//!
//! The only user of parry3d: its `TriMesh` keeps a bounding-volume hierarchy over the
//! triangles and projects a point onto the nearest one; with the mesh flagged as oriented it
//! also keeps the angle-weighted pseudo-normals of edges and vertices, which give the side of
//! a point whose foot lies on an edge or a corner (Bærentzen & Aanæs, *IEEE TVCG* 2005).
//! Walking the tree for every point of a dense scan costs several times the point-cloud
//! difference, so [`MeshSurface::with_hints`] also lists, per fine sample point, the
//! triangles near it: a scan point on the surface is answered from its nearest sample
//! point's list, exactly, and the tree only answers the rest (BENCHMARKS.md).
//! Everything else in grindvis sees plain arrays.

use parry3d::bounding_volume::Aabb;
use parry3d::math::Vector;
use parry3d::query::{PointQuery, PointQueryWithLocation};
use parry3d::shape::{TriMesh as ParryMesh, TriMeshFlags, TrianglePointLocation};
use rayon::prelude::*;

use super::TriMesh;

/// A mesh prepared for point queries: the triangles (f32, mm) in a BVH with their
/// pseudo-normals.
pub struct MeshSurface {
    mesh: ParryMesh,
    normals: Vec<[f32; 3]>,
    /// The triangles within `hint_radius` of each point given to
    /// [`MeshSurface::with_hints`], as ranges of `hint_triangles` (`u32::MAX` as the start:
    /// too many to list).
    hint_ranges: Vec<(u32, u32)>,
    /// `(distance to the hint point, triangle)`, nearest first within each range.
    hint_triangles: Vec<(f32, u32)>,
    hint_radius: f32,
    /// Per triangle: corner `a` and the edges `b − a`, `c − a` (mm), for the list walk.
    corners: Vec<[Vector; 3]>,
}

/// Most triangles listed for one hint point; a point near more (a very fine mesh) is
/// answered by the BVH.
const MAX_HINT_TRIANGLES: usize = 64;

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
        let corners = mesh.triangles().map(|tri| [tri.a, tri.b - tri.a, tri.c - tri.a]).collect();
        Some(Self { mesh, normals, hint_ranges: Vec::new(), hint_triangles: Vec::new(), hint_radius: 0.0, corners })
    }

    /// Lists, for each of `points` (mm, mesh frame: a model's fine level), the triangles
    /// within `radius_mm` of it, for [`MeshSurface::signed_distance_near`]. Parallel; 8 bytes
    /// per listed triangle, at most 64 per point (`MAX_HINT_TRIANGLES`).
    pub fn with_hints(mut self, points: &[[f32; 3]], radius_mm: f64) -> Self {
        let r = radius_mm as f32;
        let lists: Vec<Option<Vec<(f32, u32)>>> = points
            .par_iter()
            .map(|p| {
                let q = Vector::new(p[0], p[1], p[2]);
                let aabb = Aabb::new(q - Vector::splat(r), q + Vector::splat(r));
                let mut near: Vec<(f32, u32)> = self
                    .mesh
                    .bvh()
                    .intersect_aabb(&aabb)
                    .map(|t| (self.mesh.triangle(t).distance_to_local_point(q, false), t))
                    .filter(|&(d, _)| d <= r)
                    .collect();
                near.sort_unstable_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
                (near.len() <= MAX_HINT_TRIANGLES).then_some(near)
            })
            .collect();
        self.hint_ranges = Vec::with_capacity(points.len());
        self.hint_triangles.clear();
        for list in lists {
            match list {
                Some(l) => {
                    let start = self.hint_triangles.len() as u32;
                    self.hint_triangles.extend_from_slice(&l);
                    self.hint_ranges.push((start, self.hint_triangles.len() as u32));
                }
                None => self.hint_ranges.push((u32::MAX, 0)),
            }
        }
        self.hint_radius = r;
        self
    }

    /// [`MeshSurface::signed_distance`] of `p`, which lies `near_mm` from the hinted point
    /// `near` (an index into the points given to [`MeshSurface::with_hints`]). Every
    /// triangle within `d` of `p` lies within `d + near_mm` of the hinted point, so when the
    /// nearest listed triangle is at `d ≤ radius − near_mm` the list holds the answer and no
    /// tree is walked — the case of every scan point on or near the surface. Otherwise (tall
    /// material, no list) the BVH answers. Exact either way.
    pub fn signed_distance_near(&self, p: [f32; 3], near: usize, near_mm: f32) -> Option<SurfaceDistance> {
        let q = Vector::new(p[0], p[1], p[2]);
        if let Some(&(start, end)) = self.hint_ranges.get(near).filter(|r| r.0 != u32::MAX) {
            // Nearest to the hint point first: a triangle `D` from it is at least
            // `D − near_mm` from `p`, so the walk stops once that exceeds the best found.
            let mut best: Option<(f32, u32, Vector, TrianglePointLocation)> = None;
            for &(from_hint, t) in &self.hint_triangles[start as usize..end as usize] {
                if best.as_ref().is_some_and(|b| from_hint - near_mm > b.0) {
                    break;
                }
                let (foot, loc) = self.closest_on_triangle(q, t);
                let d = (q - foot).length();
                if best.as_ref().is_none_or(|b| d < b.0) {
                    best = Some((d, t, foot, loc));
                }
            }
            if let Some((d, t, foot, loc)) = best.filter(|b| b.0 + near_mm <= self.hint_radius) {
                let inside = (q - foot).dot(self.pseudo_normal(t, loc)) <= 0.0;
                return Some(SurfaceDistance {
                    distance_mm: if inside { -d } else { d },
                    foot: [foot.x, foot.y, foot.z],
                    triangle: t,
                });
            }
        }
        self.signed_distance(p, f32::MAX)
    }

    /// The closest point of triangle `t` to `q` and where it lies (vertex, edge or face,
    /// parry3d's numbering: edge 0 = AB, 1 = BC, 2 = AC), by the Voronoi regions of the
    /// triangle (Ericson, *Real-Time Collision Detection*, 5.1.5), in f32.
    #[inline]
    fn closest_on_triangle(&self, q: Vector, t: u32) -> (Vector, TrianglePointLocation) {
        let [a, ab, ac] = self.corners[t as usize];
        let ap = q - a;
        let (d1, d2) = (ab.dot(ap), ac.dot(ap));
        if d1 <= 0.0 && d2 <= 0.0 {
            return (a, TrianglePointLocation::OnVertex(0));
        }
        let bp = ap - ab;
        let (d3, d4) = (ab.dot(bp), ac.dot(bp));
        if d3 >= 0.0 && d4 <= d3 {
            return (a + ab, TrianglePointLocation::OnVertex(1));
        }
        let vc = d1 * d4 - d3 * d2;
        if vc <= 0.0 && d1 >= 0.0 && d3 <= 0.0 {
            let v = d1 / (d1 - d3);
            return (a + ab * v, TrianglePointLocation::OnEdge(0, [1.0 - v, v]));
        }
        let cp = ap - ac;
        let (d5, d6) = (ab.dot(cp), ac.dot(cp));
        if d6 >= 0.0 && d5 <= d6 {
            return (a + ac, TrianglePointLocation::OnVertex(2));
        }
        let vb = d5 * d2 - d1 * d6;
        if vb <= 0.0 && d2 >= 0.0 && d6 <= 0.0 {
            let w = d2 / (d2 - d6);
            return (a + ac * w, TrianglePointLocation::OnEdge(2, [1.0 - w, w]));
        }
        let va = d3 * d6 - d5 * d4;
        if va <= 0.0 && (d4 - d3) >= 0.0 && (d5 - d6) >= 0.0 {
            let w = (d4 - d3) / ((d4 - d3) + (d5 - d6));
            return (a + ab + (ac - ab) * w, TrianglePointLocation::OnEdge(1, [1.0 - w, w]));
        }
        let denom = 1.0 / (va + vb + vc);
        let (v, w) = (vb * denom, vc * denom);
        (a + ab * v + ac * w, TrianglePointLocation::OnFace(0, [1.0 - v - w, v, w]))
    }

    /// The outward normal that decides the side of a point whose foot is at `loc` on
    /// triangle `t`: the face's normal inside it, the angle-weighted pseudo-normal on an
    /// edge or a corner (as parry3d's own projection takes it).
    fn pseudo_normal(&self, t: u32, loc: TrianglePointLocation) -> Vector {
        let face = || self.mesh.triangle(t).scaled_normal();
        let Some(pn) = self.mesh.pseudo_normals() else { return face() };
        match loc {
            TrianglePointLocation::OnEdge(i, _) => {
                pn.edges_pseudo_normal.get(t as usize).map_or_else(face, |e| e[i as usize])
            }
            TrianglePointLocation::OnVertex(i) => {
                let v = self.mesh.indices()[t as usize][i as usize];
                pn.vertices_pseudo_normal.get(v as usize).copied().unwrap_or_else(face)
            }
            _ => face(),
        }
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

    /// The hinted search gives the same answer as the unbounded one, whichever point hints.
    #[test]
    fn a_hint_bounds_the_search_without_changing_the_answer() {
        let mut rng = crate::rng::Rng::new(5);
        let hints: Vec<[f32; 3]> = (0..50).map(|_| [0, 1, 2].map(|_| rng.range(-12.0, 12.0) as f32)).collect();
        let surface = MeshSurface::new(&TriMesh::cuboid([20.0, 10.0, 4.0])).unwrap().with_hints(&hints, 3.0);
        let mut listed = 0;
        for _ in 0..4000 {
            let near = rng.below(hints.len());
            // Near the hint point (often within the radius, so the list answers).
            let p = [0, 1, 2].map(|k| hints[near][k] + rng.range(-2.0, 2.0) as f32);
            let h = hints[near];
            let near_mm = ((p[0] - h[0]).powi(2) + (p[1] - h[1]).powi(2) + (p[2] - h[2]).powi(2)).sqrt();
            let a = surface.signed_distance(p, f32::MAX).unwrap();
            let b = surface.signed_distance_near(p, near, near_mm).unwrap();
            assert!((a.distance_mm - b.distance_mm).abs() < 1e-5, "{p:?}: {a:?} vs {b:?}");
            listed += usize::from(a.distance_mm.abs() + near_mm <= 3.0);
        }
        assert!(listed > 200, "{listed} points answered by the lists");
        // The list walk's own point-triangle distance agrees with parry3d's in every region.
        for _ in 0..4000 {
            let q =
                Vector::new(rng.range(-12.0, 12.0) as f32, rng.range(-8.0, 8.0) as f32, rng.range(-4.0, 4.0) as f32);
            let t = rng.below(12) as u32;
            let (want, want_loc) = surface.mesh.triangle(t).project_local_point_and_get_location(q, false);
            let (foot, loc) = surface.closest_on_triangle(q, t);
            assert!((foot - want.point).length() < 1e-5, "{q:?} on {t}: {foot:?} vs {:?}", want.point);
            assert_eq!(std::mem::discriminant(&loc), std::mem::discriminant(&want_loc), "{q:?} on {t}");
            if let (TrianglePointLocation::OnEdge(i, _), TrianglePointLocation::OnEdge(j, _))
            | (TrianglePointLocation::OnVertex(i), TrianglePointLocation::OnVertex(j)) = (loc, want_loc)
            {
                assert_eq!(i, j, "{q:?} on {t}");
            }
        }
    }
}
