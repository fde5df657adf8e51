//! Uniform grids that keep the generator O(n): triangles by 3-D cell (closest point on the
//! mesh), triangles by image cell (occlusion rays from the scanner) and points by 3-D cell
//! (radius queries).

use super::vec3::{closest_point_on_triangle, dist2, segment_from_origin_hits, V3};
use grindvis_core::mesh::TriMesh;

/// Compressed cell → item lists (counting sort of items into cells).
struct Csr {
    offsets: Vec<u32>,
    items: Vec<u32>,
}

impl Csr {
    /// `boxes[i]` is the inclusive cell-index box `[lo, hi]` of item `i` in a grid of `dims`.
    fn from_boxes(dims: [usize; 3], boxes: &[Option<[[usize; 3]; 2]>]) -> Csr {
        let cells = dims[0] * dims[1] * dims[2];
        let id = |x: usize, y: usize, z: usize| x + dims[0] * (y + dims[1] * z);
        let mut counts = vec![0u32; cells + 1];
        let each = |bx: &[[usize; 3]; 2], f: &mut dyn FnMut(usize)| {
            for z in bx[0][2]..=bx[1][2] {
                for y in bx[0][1]..=bx[1][1] {
                    for x in bx[0][0]..=bx[1][0] {
                        f(id(x, y, z));
                    }
                }
            }
        };
        for bx in boxes.iter().flatten() {
            each(bx, &mut |c| counts[c + 1] += 1);
        }
        for c in 0..cells {
            counts[c + 1] += counts[c];
        }
        let mut fill = counts.clone();
        let mut items = vec![0u32; counts[cells] as usize];
        for (i, bx) in boxes.iter().enumerate() {
            if let Some(bx) = bx {
                each(bx, &mut |c| {
                    items[fill[c] as usize] = i as u32;
                    fill[c] += 1;
                });
            }
        }
        Csr { offsets: counts, items }
    }

    #[inline]
    fn cell(&self, c: usize) -> &[u32] {
        &self.items[self.offsets[c] as usize..self.offsets[c + 1] as usize]
    }
}

fn cell_range(lo: f64, hi: f64, origin: f64, cell: f64, n: usize) -> [usize; 2] {
    let a = ((lo - origin) / cell).floor().clamp(0.0, (n - 1) as f64) as usize;
    let b = ((hi - origin) / cell).floor().clamp(0.0, (n - 1) as f64) as usize;
    [a, b]
}

/// Triangles of a mesh bucketed by 3-D cell, for closest-point queries.
pub(crate) struct TriGrid<'a> {
    mesh: &'a TriMesh,
    lo: V3,
    cell: f64,
    dims: [usize; 3],
    csr: Csr,
}

impl<'a> TriGrid<'a> {
    /// Indexes every triangle of `mesh`.
    #[cfg(test)]
    pub(crate) fn new(mesh: &'a TriMesh) -> Self {
        Self::with_filter(mesh, |_| true)
    }

    /// Indexes the triangles of `mesh` that `keep` accepts (cells about twice the typical
    /// triangle size, at most ~1M cells and ~8 entries per triangle on average).
    pub(crate) fn with_filter(mesh: &'a TriMesh, keep: impl Fn(usize) -> bool) -> Self {
        let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
        let e = [0, 1, 2].map(|k| (hi[k] - lo[k]).max(1e-9));
        let nt = mesh.triangles.len().max(1);
        let typical = (mesh.area() / nt as f64).sqrt();
        let mut cell = (2.0 * typical).max((e[0] * e[1] * e[2] / 1.0e6).cbrt()).max(1e-6);
        let boxes = loop {
            let dims = e.map(|x| ((x / cell).floor() as usize + 1).min(4096));
            let mut entries = 0usize;
            let boxes: Vec<_> = (0..mesh.triangles.len())
                .map(|t| {
                    if !keep(t) {
                        return None;
                    }
                    let [a, b, c] = mesh.corners(t);
                    let r = [0, 1, 2].map(|k| {
                        let (l, h) = (a[k].min(b[k]).min(c[k]), a[k].max(b[k]).max(c[k]));
                        cell_range(l, h, lo[k], cell, dims[k])
                    });
                    entries += (r[0][1] - r[0][0] + 1) * (r[1][1] - r[1][0] + 1) * (r[2][1] - r[2][0] + 1);
                    Some([[r[0][0], r[1][0], r[2][0]], [r[0][1], r[1][1], r[2][1]]])
                })
                .collect();
            if entries <= 8 * nt + 1_000_000 {
                break (dims, boxes);
            }
            cell *= 1.6;
        };
        let (dims, boxes) = boxes;
        let csr = Csr::from_boxes(dims, &boxes);
        Self { mesh, lo, cell, dims, csr }
    }

    /// The closest point of the mesh to `p`, its triangle and its distance (mm); `None`
    /// for an empty mesh. Rings of cells around `p` are searched until a triangle is found
    /// at distance `d`; then every cell meeting the cube `p ± d` is searched (exact).
    pub(crate) fn closest(&self, p: V3) -> Option<(V3, u32, f64)> {
        if self.csr.items.is_empty() {
            return None;
        }
        let dims = self.dims.map(|d| d as i64);
        let cell_of = |x: f64, k: usize| (((x - self.lo[k]) / self.cell).floor() as i64).clamp(0, dims[k] - 1);
        let c: [i64; 3] = [0, 1, 2].map(|k| cell_of(p[k], k));
        let mut best: Option<(V3, u32, f64)> = None;
        let visit = |x: i64, y: i64, z: i64, best: &mut Option<(V3, u32, f64)>| {
            let id = x as usize + self.dims[0] * (y as usize + self.dims[1] * z as usize);
            for &t in self.csr.cell(id) {
                let [a, b, cc] = self.mesh.corners(t as usize);
                let q = closest_point_on_triangle(p, a, b, cc);
                let d2 = dist2(p, q);
                if best.is_none_or(|b| d2 < b.2) {
                    *best = Some((q, t, d2));
                }
            }
        };
        let max_r = dims.iter().copied().max().unwrap_or(1);
        let mut r = 0;
        while best.is_none() && r <= max_r {
            for z in (c[2] - r).max(0)..=(c[2] + r).min(dims[2] - 1) {
                for y in (c[1] - r).max(0)..=(c[1] + r).min(dims[1] - 1) {
                    for x in (c[0] - r).max(0)..=(c[0] + r).min(dims[0] - 1) {
                        if (x - c[0]).abs().max((y - c[1]).abs()).max((z - c[2]).abs()) == r {
                            visit(x, y, z, &mut best);
                        }
                    }
                }
            }
            r += 1;
        }
        let searched = r - 1;
        let d = best?.2.sqrt();
        let lo: [i64; 3] = [0, 1, 2].map(|k| cell_of(p[k] - d, k));
        let hi: [i64; 3] = [0, 1, 2].map(|k| cell_of(p[k] + d, k));
        for z in lo[2]..=hi[2] {
            for y in lo[1]..=hi[1] {
                for x in lo[0]..=hi[0] {
                    if (x - c[0]).abs().max((y - c[1]).abs()).max((z - c[2]).abs()) > searched {
                        visit(x, y, z, &mut best);
                    }
                }
            }
        }
        best.map(|(q, t, d2)| (q, t, d2.sqrt()))
    }
}

/// Triangles bucketed by image cell of the scanner at the origin (pinhole coordinates
/// `x/z, y/z`): the ray to a point crosses only the triangles of the point's own cell.
pub(crate) struct RayGrid<'a> {
    mesh: &'a TriMesh,
    lo: [f64; 2],
    cell: f64,
    dims: [usize; 2],
    csr: Csr,
}

/// Nearest depth (mm) at which a point or triangle vertex counts as in front of the scanner.
pub(crate) const MIN_DEPTH: f64 = 1e-3;

impl<'a> RayGrid<'a> {
    /// Indexes the triangles of `mesh` (scanner frame) that lie entirely in front of the
    /// scanner, with image cells of `cell` (radians, approximately; enlarged to keep at most
    /// 4M cells).
    pub(crate) fn new(mesh: &'a TriMesh, cell: f64) -> Self {
        let proj: Vec<Option<[f64; 2]>> =
            mesh.vertices.iter().map(|v| (v[2] > MIN_DEPTH).then(|| [v[0] / v[2], v[1] / v[2]])).collect();
        let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
        for q in proj.iter().flatten() {
            for k in 0..2 {
                lo[k] = lo[k].min(q[k]);
                hi[k] = hi[k].max(q[k]);
            }
        }
        if lo[0] > hi[0] {
            (lo, hi) = ([0.0; 2], [0.0; 2]);
        }
        let e = [(hi[0] - lo[0]).max(1e-12), (hi[1] - lo[1]).max(1e-12)];
        let cell = cell.max((e[0] * e[1] / 4.0e6).sqrt()).max(e[0].max(e[1]) / 4096.0).max(1e-12);
        let dims = e.map(|x| ((x / cell).floor() as usize + 1).min(4097));
        let boxes: Vec<_> = mesh
            .triangles
            .iter()
            .map(|tri| {
                let [a, b, c] = tri.map(|i| proj[i as usize]);
                let (a, b, c) = (a?, b?, c?);
                let r = [0, 1].map(|k| {
                    let (l, h) = (a[k].min(b[k]).min(c[k]), a[k].max(b[k]).max(c[k]));
                    cell_range(l, h, lo[k], cell, dims[k])
                });
                Some([[r[0][0], r[1][0], 0], [r[0][1], r[1][1], 0]])
            })
            .collect();
        let csr = Csr::from_boxes([dims[0], dims[1], 1], &boxes);
        Self { mesh, lo, cell, dims, csr }
    }

    /// True when the segment from the scanner to `p` (scanner frame, mm) crosses a triangle
    /// other than `own` before reaching `p`. Points not in front of the scanner count as
    /// occluded.
    pub(crate) fn occluded(&self, p: V3, own: Option<u32>) -> bool {
        if p[2] <= MIN_DEPTH {
            return true;
        }
        let (u, v) = (p[0] / p[2], p[1] / p[2]);
        let (i, j) = (((u - self.lo[0]) / self.cell).floor(), ((v - self.lo[1]) / self.cell).floor());
        if i < 0.0 || j < 0.0 || i >= self.dims[0] as f64 || j >= self.dims[1] as f64 {
            return false;
        }
        let id = i as usize + self.dims[0] * j as usize;
        self.csr.cell(id).iter().any(|&t| {
            if Some(t) == own {
                return false;
            }
            let [a, b, c] = self.mesh.corners(t as usize);
            segment_from_origin_hits(p, a, b, c)
        })
    }
}

/// Points bucketed by 3-D cell (sorted cell keys), for radius queries.
pub(crate) struct PointGrid {
    lo: V3,
    cell: f64,
    dims: [u64; 3],
    keys: Vec<(u64, u32)>,
}

impl PointGrid {
    /// Indexes `points` (mm) with cubic cells of `cell` mm.
    pub(crate) fn new(points: &[V3], cell: f64) -> Self {
        let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
        for p in points {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        if points.is_empty() {
            (lo, hi) = ([0.0; 3], [0.0; 3]);
        }
        let cell = cell.max(1e-6).max((0..3).map(|k| hi[k] - lo[k]).fold(0.0, f64::max) / 1.0e6);
        let dims = [0, 1, 2].map(|k| ((hi[k] - lo[k]) / cell).floor() as u64 + 1);
        let mut g = Self { lo, cell, dims, keys: Vec::new() };
        let mut keys: Vec<(u64, u32)> =
            points.iter().enumerate().map(|(i, p)| (g.key(g.coords(*p)), i as u32)).collect();
        keys.sort_unstable();
        g.keys = keys;
        g
    }

    fn coords(&self, p: V3) -> [i64; 3] {
        [0, 1, 2].map(|k| ((p[k] - self.lo[k]) / self.cell).floor() as i64)
    }

    fn key(&self, c: [i64; 3]) -> u64 {
        c[0] as u64 + self.dims[0] * (c[1] as u64 + self.dims[1] * c[2] as u64)
    }

    /// Calls `f(index, squared distance)` for every indexed point within `radius` mm of `p`.
    pub(crate) fn for_each_within(&self, points: &[V3], p: V3, radius: f64, mut f: impl FnMut(usize, f64)) {
        let lo = self.coords([p[0] - radius, p[1] - radius, p[2] - radius]);
        let hi = self.coords([p[0] + radius, p[1] + radius, p[2] + radius]);
        let r2 = radius * radius;
        for z in lo[2].max(0)..=hi[2].min(self.dims[2] as i64 - 1) {
            for y in lo[1].max(0)..=hi[1].min(self.dims[1] as i64 - 1) {
                let x0 = lo[0].max(0);
                let x1 = hi[0].min(self.dims[0] as i64 - 1);
                if x0 > x1 {
                    continue;
                }
                // Cells x0..=x1 of this row are contiguous in key order.
                let k0 = self.key([x0, y, z]);
                let k1 = self.key([x1, y, z]);
                let start = self.keys.partition_point(|e| e.0 < k0);
                for &(k, i) in &self.keys[start..] {
                    if k > k1 {
                        break;
                    }
                    let d2 = dist2(points[i as usize], p);
                    if d2 <= r2 {
                        f(i as usize, d2);
                    }
                }
            }
        }
    }

    /// True when some indexed point lies within `radius` mm of `p`.
    pub(crate) fn any_within(&self, points: &[V3], p: V3, radius: f64) -> bool {
        let mut found = false;
        self.for_each_within(points, p, radius, |_, _| found = true);
        found
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::shapes::cuboid;
    use crate::Sampling;
    use grindvis_core::rng::Rng;

    #[test]
    fn closest_point_matches_brute_force() {
        let mesh = cuboid([10.0, 6.0, 2.0]);
        let (pts, _) = mesh.sample(Sampling::Count(40), &mut Rng::new(1));
        let grid = TriGrid::new(&mesh);
        let mut rng = Rng::new(2);
        for p in pts {
            let q = [p[0] + rng.range(-3.0, 3.0), p[1] + rng.range(-3.0, 3.0), p[2] + rng.range(-3.0, 3.0)];
            let brute = (0..mesh.triangles.len())
                .map(|t| {
                    let [a, b, c] = mesh.corners(t);
                    dist2(q, closest_point_on_triangle(q, a, b, c))
                })
                .fold(f64::INFINITY, f64::min)
                .sqrt();
            let (_, _, d) = grid.closest(q).unwrap();
            assert!((d - brute).abs() < 1e-9, "{d} vs {brute}");
        }
    }

    #[test]
    fn point_grid_radius_query() {
        let mut rng = Rng::new(5);
        let pts: Vec<V3> =
            (0..2000).map(|_| [rng.range(0.0, 20.0), rng.range(0.0, 5.0), rng.range(0.0, 9.0)]).collect();
        let g = PointGrid::new(&pts, 0.7);
        for q in [[3.0, 2.0, 4.0], [19.5, 0.1, 8.0], [-1.0, -1.0, -1.0]] {
            let mut got = Vec::new();
            g.for_each_within(&pts, q, 1.3, |i, _| got.push(i));
            got.sort_unstable();
            let want: Vec<usize> = (0..pts.len()).filter(|&i| dist2(pts[i], q) <= 1.69).collect();
            assert_eq!(got, want);
        }
    }
}
