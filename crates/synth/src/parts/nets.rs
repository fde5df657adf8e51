//! The mesher: surface nets over a regular grid, with every vertex projected onto the
//! solid's surface by Newton steps on its distance function, so flat faces come out flat
//! and curved ones within the grid's sagitta.

use super::solid::Solid;
use crate::vec3::{dist2, V3};
use grindvis_core::mesh::TriMesh;
use rayon::prelude::*;

/// Triangle mesh of the surface of `solid` inside the box `lo`–`hi` (mm) on a grid of
/// `cell` mm, triangles counter-clockwise seen from outside (outward normals).
///
/// One vertex per grid cell the surface crosses (the mean of the crossings of the cell's
/// edges, then projected onto the surface and kept inside the cell); two triangles per grid
/// edge with a sign change. Sharp edges are cut by at most about one cell. Deterministic at
/// any thread count.
pub(crate) fn mesh_solid(solid: &Solid, lo: V3, hi: V3, cell: f64) -> TriMesh {
    let h = cell.max(0.05);
    let origin = lo.map(|x| x - 2.0 * h);
    let n = [0, 1, 2].map(|k| (((hi[k] - lo[k]) / h).ceil() as usize + 5).max(2));
    let (nx, ny, nz) = (n[0], n[1], n[2]);
    let node =
        |i: usize, j: usize, k: usize| [origin[0] + i as f64 * h, origin[1] + j as f64 * h, origin[2] + k as f64 * h];
    let mut value = vec![0.0f64; nx * ny * nz];
    value.par_chunks_mut(nx * ny).enumerate().for_each(|(k, slab)| {
        for j in 0..ny {
            for i in 0..nx {
                slab[j * nx + i] = solid.distance(node(i, j, k));
            }
        }
    });
    let at = |i: usize, j: usize, k: usize| value[(k * ny + j) * nx + i];
    let (cx, cy, cz) = (nx - 1, ny - 1, nz - 1);

    // Vertices of the crossed cells, slab by slab, in index order.
    let per_slab: Vec<Vec<(usize, V3)>> = (0..cz)
        .into_par_iter()
        .map(|k| {
            let mut out = Vec::new();
            for j in 0..cy {
                for i in 0..cx {
                    let corners =
                        [0usize, 1, 2, 3, 4, 5, 6, 7].map(|c| at(i + (c & 1), j + ((c >> 1) & 1), k + (c >> 2)));
                    let inside = corners.iter().filter(|&&f| f < 0.0).count();
                    if inside == 0 || inside == 8 {
                        continue;
                    }
                    let (mut sum, mut count) = ([0.0; 3], 0.0);
                    for (a, b) in CELL_EDGES {
                        let (fa, fb) = (corners[a], corners[b]);
                        if (fa < 0.0) != (fb < 0.0) {
                            let t = fa / (fa - fb);
                            let pa = corner_offset(a);
                            let pb = corner_offset(b);
                            for d in 0..3 {
                                sum[d] += pa[d] + t * (pb[d] - pa[d]);
                            }
                            count += 1.0;
                        }
                    }
                    let base = node(i, j, k);
                    let guess = [0, 1, 2].map(|d| base[d] + h * sum[d] / count);
                    out.push(((k * cy + j) * cx + i, project(solid, guess, base, h)));
                }
            }
            out
        })
        .collect();
    let mut index = vec![u32::MAX; cx * cy * cz];
    let mut vertices = Vec::new();
    for (c, p) in per_slab.into_iter().flatten() {
        index[c] = vertices.len() as u32;
        vertices.push(p);
    }
    let cell_at = |i: usize, j: usize, k: usize| index[(k * cy + j) * cx + i];

    let mut triangles = Vec::new();
    let mut quad = |q: [u32; 4], flip: bool| {
        if q.contains(&u32::MAX) {
            return;
        }
        let q = if flip { [q[0], q[3], q[2], q[1]] } else { q };
        // Split along the shorter diagonal.
        let [a, b, c, d] = q.map(|v| vertices[v as usize]);
        if dist2(a, c) <= dist2(b, d) {
            triangles.push([q[0], q[1], q[2]]);
            triangles.push([q[0], q[2], q[3]]);
        } else {
            triangles.push([q[0], q[1], q[3]]);
            triangles.push([q[1], q[2], q[3]]);
        }
    };
    for k in 1..nz - 1 {
        for j in 1..ny - 1 {
            for i in 1..nx - 1 {
                let f = at(i, j, k) < 0.0;
                // Edge along x to (i+1, j, k): the cells around it in (y, z) order face +x.
                if i + 1 < nx && f != (at(i + 1, j, k) < 0.0) {
                    quad([cell_at(i, j - 1, k - 1), cell_at(i, j, k - 1), cell_at(i, j, k), cell_at(i, j - 1, k)], !f);
                }
                if j + 1 < ny && f != (at(i, j + 1, k) < 0.0) {
                    quad([cell_at(i - 1, j, k - 1), cell_at(i - 1, j, k), cell_at(i, j, k), cell_at(i, j, k - 1)], !f);
                }
                if k + 1 < nz && f != (at(i, j, k + 1) < 0.0) {
                    quad([cell_at(i - 1, j - 1, k), cell_at(i, j - 1, k), cell_at(i, j, k), cell_at(i - 1, j, k)], !f);
                }
            }
        }
    }
    let vertices: Vec<V3> = vertices;
    TriMesh { vertices, triangles }
}

/// The twelve edges of a cell as pairs of corner numbers (bit 0: +x, bit 1: +y, bit 2: +z).
const CELL_EDGES: [(usize, usize); 12] =
    [(0, 1), (2, 3), (4, 5), (6, 7), (0, 2), (1, 3), (4, 6), (5, 7), (0, 4), (1, 5), (2, 6), (3, 7)];

/// Offset of corner `c` from the cell's lowest corner, in cells.
fn corner_offset(c: usize) -> V3 {
    [(c & 1) as f64, ((c >> 1) & 1) as f64, (c >> 2) as f64]
}

/// `p` moved onto the zero set of `solid` by up to four Newton steps along the numeric
/// gradient, kept within half a cell of the cell whose lowest corner is `base` (side `h`), so
/// a vertex near a sharp edge stays near its cell (the edge is cut there).
fn project(solid: &Solid, mut p: V3, base: V3, h: f64) -> V3 {
    let e = 1e-3 * h;
    for _ in 0..4 {
        let f = solid.distance(p);
        if f.abs() < 1e-6 * h {
            break;
        }
        let g = [0, 1, 2].map(|d| {
            let (mut a, mut b) = (p, p);
            a[d] += e;
            b[d] -= e;
            (solid.distance(a) - solid.distance(b)) / (2.0 * e)
        });
        let g2 = g[0] * g[0] + g[1] * g[1] + g[2] * g[2];
        if g2 < 1e-12 {
            break;
        }
        for d in 0..3 {
            p[d] = (p[d] - f * g[d] / g2).clamp(base[d] - 0.5 * h, base[d] + 1.5 * h);
        }
    }
    p
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_ball_is_closed_outward_and_on_its_surface() {
        let ball = Solid::Ellipsoid { center: [1.0, 2.0, 3.0], radii: [20.0; 3] };
        let m = mesh_solid(&ball, [-19.0, -18.0, -17.0], [21.0, 22.0, 23.0], 1.0);
        assert!(m.is_closed_and_consistent());
        let v = 4.0 / 3.0 * std::f64::consts::PI * 20f64.powi(3);
        assert!((m.signed_volume() - v).abs() < 0.01 * v, "volume {} of {v}", m.signed_volume());
        let worst = m.vertices.iter().map(|p| ball.distance(*p).abs()).fold(0.0, f64::max);
        assert!(worst < 1e-4, "a vertex {worst} mm off the sphere");
    }

    #[test]
    fn a_box_keeps_its_flat_faces_and_volume() {
        let b = Solid::Box { center: [0.0; 3], half: [10.3, 6.2, 4.1], radius: 0.0 };
        let m = mesh_solid(&b, [-10.3, -6.2, -4.1], [10.3, 6.2, 4.1], 0.7);
        assert!(m.is_closed_and_consistent());
        let v = 8.0 * 10.3 * 6.2 * 4.1;
        // Cut edges lose at most about a cell's worth along each edge.
        assert!(m.signed_volume() < v && m.signed_volume() > 0.97 * v, "volume {} of {v}", m.signed_volume());
        // Facets inside a face lie in that face: their normals are the face's.
        let on_top = (0..m.triangles.len())
            .filter(|&t| m.corners(t).iter().all(|c| c[2] > 4.1 - 1e-9 && c[0].abs() < 9.0 && c[1].abs() < 5.0))
            .collect::<Vec<_>>();
        assert!(on_top.len() > 100);
        assert!(on_top.iter().all(|&t| (m.face_normal(t)[2] - 1.0).abs() < 1e-9));
    }
}
