//! [`MeshSurface`]: exact signed distances from points to a triangle mesh.
//!
//! The only user of parry3d: its `TriMesh` keeps a bounding-volume hierarchy over the
//! triangles and projects a point onto the nearest one; with the mesh flagged as oriented it
//! also keeps the angle-weighted pseudo-normals of edges and vertices, which give the side of
//! a point whose foot lies on an edge or a corner (Bærentzen & Aanæs, *IEEE TVCG* 2005).
//! Walking the tree for every point of a dense scan costs several times the point-cloud
//! difference, so [`MeshSurface::with_cells`] also lists, per cell of a grid over the
//! surface, the triangles near the cell: a scan point on the surface is answered from its
//! own cell's list, exactly, with one lookup and no nearest-point search (each listed
//! triangle first bounded by four planes, [`Prism`]; the walk ends at the first face holding
//! the foot where all of a cell's triangles lie in one plane, as on a machined part's flat
//! faces), and the tree only answers the rest (BENCHMARKS.md). Everything else in grindvis sees plain arrays.

use parry3d::math::Vector;
use parry3d::query::PointQueryWithLocation;
use parry3d::shape::{TriMesh as ParryMesh, TriMeshFlags, TrianglePointLocation};
use rayon::prelude::*;

use super::TriMesh;
use crate::cloud::FastMap;

/// A mesh prepared for point queries: the triangles (f32, mm) in a BVH with their
/// pseudo-normals, and the triangle lists of the cells the surface passes through.
pub struct MeshSurface {
    mesh: ParryMesh,
    /// Per triangle: corner `a` and the edges `b − a`, `c − a` (mm), for the list walk.
    corners: Vec<[Vector; 3]>,
    /// Per triangle: its plane and the planes through its edges, for the list walk.
    prisms: Vec<Prism>,
    cells: CellLists,
    /// Per triangle: a caller's point index near it ([`MeshSurface::with_anchors`]).
    anchors: Vec<u32>,
}

/// The triangles within `radius` of the center of each listed cell (cubes of edge `cell`
/// from `origin`), nearest first.
#[derive(Default)]
struct CellLists {
    origin: [f32; 3],
    inv: f32,
    cell: f32,
    radius: f32,
    /// Packed key of a block of 4×4×4 cells → the block's first slot in `slots`.
    blocks: FastMap<u64, u32>,
    /// Per cell of every block: its range of `entries` (empty: no list; `u32::MAX` as the
    /// start: too many to list), the end's top bit set ([`PLANAR`]) when every listed
    /// triangle lies in one plane. Neighbouring scan points read neighbouring slots, where a
    /// map per cell would scatter them.
    slots: Vec<(u32, u32)>,
    /// `(distance to the cell's center, triangle)`.
    entries: Vec<(f32, u32)>,
}

/// The plane of a triangle (unit normal `n`, offset `d = n · a`) and the three planes through
/// its edges perpendicular to it (unit normals `m` pointing out of the triangle, offsets `e`):
/// for a point `q` at height `h = n · q − d` whose distances beyond the edge planes are
/// `o = m · q − e`, the distance to the triangle is at least `√(h² + max(0, o)²)`, and exactly
/// `|h|` when no `o` is positive (the foot lies inside the face). Four dot products, no
/// branch: most triangles of a list are passed over by this bound alone.
#[derive(Clone, Copy)]
struct Prism {
    n: Vector,
    d: f32,
    m: [Vector; 3],
    e: [f32; 3],
}

impl Prism {
    /// The prism of triangle `a, b, c` (counter-clockwise seen from outside). A degenerate
    /// triangle gets edge planes that bound nothing and never claim the foot.
    fn new(a: Vector, b: Vector, c: Vector) -> Self {
        let n = (b - a).cross(c - a).normalize_or_zero();
        if n == Vector::ZERO {
            return Self { n, d: 0.0, m: [Vector::ZERO; 3], e: [-f32::MIN_POSITIVE; 3] };
        }
        // Edges in parry3d's order: AB, BC, CA.
        let edge = |p: Vector, q: Vector| {
            let m = (q - p).cross(n).normalize_or_zero();
            (m, m.dot(p))
        };
        let [(m0, e0), (m1, e1), (m2, e2)] = [edge(a, b), edge(b, c), edge(c, a)];
        Self { n, d: n.dot(a), m: [m0, m1, m2], e: [e0, e1, e2] }
    }

    /// The signed height of `q` over the plane, and how far `q` lies beyond the farthest
    /// edge plane (≤ 0 inside the prism over the face).
    #[inline(always)]
    fn height_and_outside(&self, q: Vector) -> (f32, f32) {
        let o = (self.m[0].dot(q) - self.e[0]).max(self.m[1].dot(q) - self.e[1]).max(self.m[2].dot(q) - self.e[2]);
        (self.n.dot(q) - self.d, o)
    }
}

/// The low 10 bits of `v` spread to every third bit (for a 30-bit Morton code).
fn spread_bits(v: u32) -> u32 {
    let mut x = v & 0x3ff;
    x = (x | (x << 16)) & 0x0300_00ff;
    x = (x | (x << 8)) & 0x0300_f00f;
    x = (x | (x << 4)) & 0x030c_30c3;
    (x | (x << 2)) & 0x0924_9249
}

/// Bits per axis of a packed cell key.
const KEY_BITS: u32 = 21;

impl CellLists {
    /// Integer coordinates of the cell holding `p`, `None` outside the keyable range.
    #[inline]
    fn key(&self, p: &[f32; 3]) -> Option<u64> {
        let mut key = 0u64;
        for (v, o) in p.iter().zip(self.origin) {
            // Non-negative here, so truncation is the floor (without a call to `floorf`).
            let c = (v - o) * self.inv;
            if !(c >= 0.0 && c < (1u32 << KEY_BITS) as f32) {
                return None;
            }
            key = (key << KEY_BITS) | c as u64;
        }
        Some(key)
    }

    /// The packed key of cell `ijk` (each coordinate in `0..2^KEY_BITS`).
    #[inline]
    fn pack(ijk: [u64; 3]) -> u64 {
        (ijk[0] << (2 * KEY_BITS)) | (ijk[1] << KEY_BITS) | ijk[2]
    }

    /// The cell coordinates of a packed key.
    #[inline]
    fn unpack(key: u64) -> [u64; 3] {
        let mask = (1u64 << KEY_BITS) - 1;
        [(key >> (2 * KEY_BITS)) & mask, (key >> KEY_BITS) & mask, key & mask]
    }

    /// The block of cell `key` and the cell's slot within it.
    #[inline]
    fn block_of(key: u64) -> (u64, usize) {
        let ijk = Self::unpack(key);
        let local = ((ijk[0] & 3) << 4) | ((ijk[1] & 3) << 2) | (ijk[2] & 3);
        (Self::pack(ijk.map(|c| c >> 2)), local as usize)
    }

    /// Sets the entry range of cell `key`.
    fn insert(&mut self, key: u64, range: (u32, u32)) {
        let (block, local) = Self::block_of(key);
        let next = (self.slots.len() / 64) as u32;
        let base = *self.blocks.entry(block).or_insert(next);
        if base == next {
            self.slots.resize(self.slots.len() + 64, (0, 0));
        }
        self.slots[base as usize * 64 + local] = range;
    }

    /// The slot of cell `key` as stored (`None` outside every block).
    #[inline]
    fn slot(&self, key: u64) -> Option<(u32, u32)> {
        let (block, local) = Self::block_of(key);
        let base = *self.blocks.get(&block)? as usize;
        Some(self.slots[base * 64 + local])
    }

    /// The entry range of cell `key` (the end may carry [`PLANAR`]): `None` when the cell has
    /// no list or too long a one.
    #[inline]
    fn get(&self, key: u64) -> Option<(u32, u32)> {
        self.slot(key).filter(|r| r.0 < r.1 & !PLANAR && r.0 != u32::MAX)
    }

    /// Center (mm) of the cell with `key`.
    #[inline]
    fn center(&self, key: u64) -> Vector {
        let c = Self::unpack(key).map(|c| c as f32);
        Vector::new(
            (c[0] + 0.5) * self.cell + self.origin[0],
            (c[1] + 0.5) * self.cell + self.origin[1],
            (c[2] + 0.5) * self.cell + self.origin[2],
        )
    }
}

/// The flag on a cell's range end ([`CellLists::slots`]) that says all its listed triangles lie
/// in one plane: a point whose foot falls inside one of them is answered by it, as every other
/// listed triangle is at least that far (most cells of a machined part lie on a flat face).
const PLANAR: u32 = 1 << 31;

/// How far (mm) the planes of a planar cell's triangles may part within the cell's radius: a
/// tenth of a micrometre, the rounding of f32 coordinates of a part some 100 mm across.
const PLANAR_TOLERANCE_MM: f32 = 1e-4;

/// Most triangles listed for one cell; a point in a cell near more (a very fine mesh) is
/// answered by the BVH.
const MAX_CELL_TRIANGLES: usize = 64;

impl std::fmt::Debug for MeshSurface {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MeshSurface")
            .field("triangles", &self.prisms.len())
            .field("blocks", &self.cells.blocks.len())
            .finish()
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
        // Triangles in Morton order of their centroids: a bucket of nearby scan points then
        // reads nearby memory.
        let mut order: Vec<u32> = (0..mesh.triangles.len() as u32).collect();
        let (lo, hi) = mesh.bounds().unwrap_or(([0.0; 3], [1.0; 3]));
        let scale = [0, 1, 2].map(|k| 1023.0 / (hi[k] - lo[k]).max(1e-9));
        let code = |t: u32| {
            let [a, b, c] = mesh.corners(t as usize);
            let q = [0, 1, 2].map(|k| (((a[k] + b[k] + c[k]) / 3.0 - lo[k]) * scale[k]).clamp(0.0, 1023.0) as u32);
            (spread_bits(q[0]) << 2) | (spread_bits(q[1]) << 1) | spread_bits(q[2])
        };
        order.sort_by_cached_key(|&t| code(t));
        let triangles = order.iter().map(|&t| mesh.triangles[t as usize]).collect();
        let mesh = ParryMesh::with_flags(vertices, triangles, TriMeshFlags::ORIENTED).ok()?;
        let corners = mesh.triangles().map(|tri| [tri.a, tri.b - tri.a, tri.c - tri.a]).collect();
        let prisms = mesh.triangles().map(|tri| Prism::new(tri.a, tri.b, tri.c)).collect();
        Some(Self { mesh, corners, prisms, cells: CellLists::default(), anchors: Vec::new() })
    }

    /// Lists, for every cell of edge `cell_mm` whose center lies within
    /// `margin_mm + ½√3·cell_mm` of the surface, the triangles within that radius of the
    /// center, for [`MeshSurface::signed_distance_within`]: every point within `margin_mm`
    /// of the surface finds its cell listed, and the list holds its nearest triangle. Built
    /// from the triangles (each tests the cells around it), so no part of the surface is
    /// missed however finely it is meshed. Parallel and deterministic; 8 bytes per listed
    /// triangle, at most 64 per cell (`MAX_CELL_TRIANGLES`; a cell near more is answered by
    /// the BVH).
    pub fn with_cells(mut self, cell_mm: f64, margin_mm: f64) -> Self {
        let cell = cell_mm as f32;
        let radius = margin_mm as f32 + 0.5 * 3f32.sqrt() * cell;
        let lo = self.corners.iter().fold([f32::INFINITY; 3], |lo, [a, ab, ac]| {
            let (b, c) = (*a + *ab, *a + *ac);
            [0, 1, 2].map(|k| lo[k].min(a[k]).min(b[k]).min(c[k]))
        });
        if !lo.iter().all(|v| v.is_finite()) || cell.is_nan() || cell <= 0.0 {
            return self;
        }
        let mut cells =
            CellLists { origin: lo.map(|v| v - radius - cell), inv: 1.0 / cell, cell, radius, ..CellLists::default() };
        // (cell, (distance of its center to the triangle as f32 bits, triangle)) for every
        // cell within reach of every triangle; distances are non-negative, so their bits sort
        // as the values do.
        let per_chunk: Vec<Vec<(u64, u64)>> = (0..self.corners.len() as u32)
            .collect::<Vec<_>>()
            .par_chunks(2048)
            .map(|ts| {
                let mut out = Vec::new();
                for &t in ts {
                    self.cells_near_triangle(&cells, t, &mut out);
                }
                out
            })
            .collect();
        let mut near: Vec<(u64, u64)> = Vec::with_capacity(per_chunk.iter().map(Vec::len).sum());
        for chunk in per_chunk {
            near.extend_from_slice(&chunk);
        }
        near.par_sort_unstable();
        let mut first = 0;
        while first < near.len() {
            let key = near[first].0;
            let end = first + near[first..].iter().take_while(|e| e.0 == key).count();
            let range = if end - first <= MAX_CELL_TRIANGLES {
                let start = cells.entries.len() as u32;
                cells
                    .entries
                    .extend(near[first..end].iter().map(|&(_, e)| (f32::from_bits((e >> 32) as u32), e as u32)));
                let planar = self.coplanar(&cells.entries[start as usize..], cells.center(key), radius);
                (start, cells.entries.len() as u32 | if planar { PLANAR } else { 0 })
            } else {
                (u32::MAX, 0)
            };
            cells.insert(key, range);
            first = end;
        }
        cells.entries.shrink_to_fit();
        cells.slots.shrink_to_fit();
        self.cells = cells;
        self
    }

    /// Whether the planes of the triangles of `entries` part by at most [`PLANAR_TOLERANCE_MM`]
    /// within `radius` of `center`, with the same outward side.
    fn coplanar(&self, entries: &[(f32, u32)], center: Vector, radius: f32) -> bool {
        let Some(&(_, first)) = entries.first() else { return false };
        let p0 = &self.prisms[first as usize];
        let h0 = p0.n.dot(center) - p0.d;
        p0.n != Vector::ZERO
            && entries.iter().all(|&(_, t)| {
                let p = &self.prisms[t as usize];
                ((p.n.dot(center) - p.d) - h0).abs() + (p.n - p0.n).length() * radius <= PLANAR_TOLERANCE_MM
            })
    }

    /// Appends to `out` every cell of `cells` whose center lies within its radius of
    /// triangle `t`, as `(key, (distance bits << 32) | t)`. The cells are walked in columns
    /// along the axis the triangle's normal is closest to, each column cut to the slab
    /// within the radius of the triangle's plane, so few cells are tested in vain.
    fn cells_near_triangle(&self, cells: &CellLists, t: u32, out: &mut Vec<(u64, u64)>) {
        let [a, ab, ac] = self.corners[t as usize];
        let (b, c) = (a + ab, a + ac);
        let r = cells.radius;
        let top = (1i64 << KEY_BITS) - 1;
        let span = |k: usize| {
            let (lo, hi) = (a[k].min(b[k]).min(c[k]) - r, a[k].max(b[k]).max(c[k]) + r);
            let to = |v: f32| ((v - cells.origin[k]) * cells.inv).floor() as i64;
            (to(lo).max(0), to(hi).min(top))
        };
        let spans = [span(0), span(1), span(2)];
        let n = ab.cross(ac).normalize_or_zero();
        // The column axis: the normal's largest component.
        let w = if n.x.abs() >= n.y.abs() && n.x.abs() >= n.z.abs() {
            0
        } else if n.y.abs() >= n.z.abs() {
            1
        } else {
            2
        };
        let (u, v) = ((w + 1) % 3, (w + 2) % 3);
        let center = |i: i64, k: usize| (i as f32 + 0.5) * cells.cell + cells.origin[k];
        for i in spans[u].0..=spans[u].1 {
            for j in spans[v].0..=spans[v].1 {
                let (mut lo, mut hi) = spans[w];
                if n[w].abs() > 1e-3 {
                    // n · (c − a) within ±r, solved for the column coordinate.
                    let s = n[u] * (center(i, u) - a[u]) + n[v] * (center(j, v) - a[v]);
                    let (z0, z1) = ((-r - s) / n[w] + a[w], (r - s) / n[w] + a[w]);
                    let to = |z: f32| (z - cells.origin[w]) * cells.inv - 0.5;
                    lo = lo.max(to(z0.min(z1)).ceil() as i64);
                    hi = hi.min(to(z0.max(z1)).floor() as i64);
                }
                for k in lo..=hi {
                    let mut ijk = [0i64; 3];
                    (ijk[u], ijk[v], ijk[w]) = (i, j, k);
                    let p = Vector::new(center(ijk[0], 0), center(ijk[1], 1), center(ijk[2], 2));
                    let d = (p - self.closest_on_triangle(p, t).0).length();
                    if d <= r {
                        out.push((
                            CellLists::pack(ijk.map(|c| c as u64)),
                            (u64::from(d.to_bits()) << 32) | u64::from(t),
                        ));
                    }
                }
            }
        }
    }

    /// Records, for every triangle, `anchor(centroid)`: an index of the caller's (the
    /// model's fine point nearest the triangle), returned by [`MeshSurface::anchor`].
    pub fn with_anchors(mut self, anchor: impl Fn(&[f32; 3]) -> u32 + Sync) -> Self {
        self.anchors = self
            .corners
            .par_iter()
            .map(|[a, ab, ac]| {
                let c = *a + (*ab + *ac) / 3.0;
                anchor(&[c.x, c.y, c.z])
            })
            .collect();
        self
    }

    /// The anchor of triangle `t` ([`MeshSurface::with_anchors`]), `u32::MAX` when none was
    /// recorded.
    pub fn anchor(&self, t: u32) -> u32 {
        self.anchors.get(t as usize).copied().unwrap_or(u32::MAX)
    }

    /// The nearest of `entries` (`(distance from c, triangle)`, ascending) to `q`, which lies
    /// `near_mm` from `c`: its distance, triangle, foot and where the foot lies. A triangle
    /// `D` from `c` is at least `D − near_mm` from `q`, so the walk stops once that exceeds
    /// the best found; a triangle whose prism bound is no nearer than the best is passed
    /// over; one whose face holds the foot is answered by its plane, and ends the walk when
    /// the entries are `planar` (every other one lies in that plane, no nearer); only the
    /// rest (a foot on an edge or a corner) take the closest-point test.
    #[inline]
    fn walk(
        &self,
        q: Vector,
        entries: &[(f32, u32)],
        near_mm: f32,
        planar: bool,
    ) -> Option<(f32, u32, Vector, TrianglePointLocation)> {
        let (mut best_d, mut best_t) = (f32::INFINITY, u32::MAX);
        let (mut foot, mut loc) = (q, TrianglePointLocation::OnVertex(0));
        for &(from_center, t) in entries {
            if from_center - near_mm > best_d {
                break;
            }
            let (h, out) = self.prisms[t as usize].height_and_outside(q);
            let out = out.max(0.0);
            if h * h + out * out >= best_d * best_d {
                continue;
            }
            if out == 0.0 {
                let n = self.prisms[t as usize].n;
                (best_d, best_t, foot, loc) = (h.abs(), t, q - n * h, TrianglePointLocation::OnFace(0, [0.0; 3]));
                if planar {
                    break;
                }
                continue;
            }
            let (f, l) = self.closest_on_triangle(q, t);
            let d = (q - f).length();
            if d < best_d {
                (best_d, best_t, foot, loc) = (d, t, f, l);
            }
        }
        (best_t != u32::MAX).then_some((best_d, best_t, foot, loc))
    }

    /// [`MeshSurface::signed_distance`] of `p` from the list of the cell holding it. Every
    /// triangle within `d` of `p` lies within `d + |p − c|` of the cell's center `c`, so when
    /// the nearest listed triangle is at `d ≤ radius − |p − c|` the list holds the answer
    /// and no tree is walked — the case of every scan point on or near the surface. `Err`
    /// when the list cannot vouch for its answer (tall material, no list), with the nearest
    /// listed triangle's answer if there was one: a bound for the tree.
    fn in_cell(&self, p: &[f32; 3]) -> Result<SurfaceDistance, Option<SurfaceDistance>> {
        self.in_listed_cell(p, self.listed(p))
    }

    /// The key and entry range of the cell holding `p`, if it has a list.
    #[inline]
    fn listed(&self, p: &[f32; 3]) -> Option<(u64, (u32, u32))> {
        self.cells.key(p).and_then(|key| Some((key, self.cells.get(key)?)))
    }

    /// [`MeshSurface::in_cell`] with the cell already looked up ([`MeshSurface::listed`]).
    #[inline]
    fn in_listed_cell(
        &self,
        p: &[f32; 3],
        listed: Option<(u64, (u32, u32))>,
    ) -> Result<SurfaceDistance, Option<SurfaceDistance>> {
        let cells = &self.cells;
        let Some((key, (start, end))) = listed else {
            return Err(None);
        };
        let q = Vector::new(p[0], p[1], p[2]);
        let near_mm = (q - cells.center(key)).length();
        let entries = &cells.entries[start as usize..(end & !PLANAR) as usize];
        let Some((d, t, foot, loc)) = self.walk(q, entries, near_mm, end & PLANAR != 0) else {
            return Err(None);
        };
        let answer = self.signed(q, d, t, foot, loc);
        if d + near_mm > cells.radius {
            return Err(Some(answer));
        }
        Ok(answer)
    }

    /// The answer for `q` whose foot on triangle `t` is `foot`, at `loc`, `d` from it.
    #[inline]
    fn signed(&self, q: Vector, d: f32, t: u32, foot: Vector, loc: TrianglePointLocation) -> SurfaceDistance {
        let inside = (q - foot).dot(self.pseudo_normal(t, loc)) <= 0.0;
        SurfaceDistance { distance_mm: if inside { -d } else { d }, foot: [foot.x, foot.y, foot.z], triangle: t }
    }

    /// [`MeshSurface::signed_distance`] of `p` within `max_mm`, from its cell's list where
    /// that list holds the answer ([`MeshSurface::with_cells`]), from the BVH otherwise (its
    /// search bounded by the list's nearest triangle, if any). Exact either way.
    pub fn signed_distance_within(&self, p: [f32; 3], max_mm: f32) -> Option<SurfaceDistance> {
        self.settle(p, self.in_cell(&p), max_mm)
    }

    /// [`MeshSurface::signed_distance_within`] of each of `items` (its point: `point`), in
    /// order, handed to `answer` with the item. The same answers, sooner: the cells' lists
    /// of a batch of points are looked up, and the head of each list read, before any list
    /// is walked, so that the batch's cache misses (cell slot, list, first triangle: three
    /// dependent loads per point on a sparse scan) overlap instead of following each other.
    pub fn signed_distances_within<T>(
        &self,
        items: &[T],
        point: impl Fn(&T) -> [f32; 3],
        max_mm: f32,
        mut answer: impl FnMut(&T, Option<SurfaceDistance>),
    ) {
        const BATCH: usize = 16;
        for batch in items.chunks(BATCH) {
            let mut listed = [None; BATCH];
            for (l, item) in listed.iter_mut().zip(batch) {
                *l = self.listed(&point(item));
            }
            // Read ahead: the head of each list and its first triangle's prism.
            let mut ahead = 0.0f32;
            for &(_, (start, _)) in listed.iter().flatten() {
                if let Some(&(from_center, t)) = self.cells.entries.get(start as usize) {
                    ahead += from_center + self.prisms.get(t as usize).map_or(0.0, |pr| pr.n.x);
                }
            }
            std::hint::black_box(ahead);
            for (item, l) in batch.iter().zip(listed) {
                let p = point(item);
                answer(item, self.settle(p, self.in_listed_cell(&p, l), max_mm));
            }
        }
    }

    /// The answer within `max_mm` for `p` from its cell's list (`listed`, see
    /// [`MeshSurface::in_cell`]), or from the BVH where the list cannot vouch for it.
    #[inline]
    fn settle(
        &self,
        p: [f32; 3],
        listed: Result<SurfaceDistance, Option<SurfaceDistance>>,
        max_mm: f32,
    ) -> Option<SurfaceDistance> {
        let candidate = match listed {
            Ok(sd) => return (sd.distance_mm.abs() <= max_mm).then_some(sd),
            Err(listed) => listed,
        };
        let within = |sd: &SurfaceDistance| sd.distance_mm.abs() <= max_mm;
        let bound = candidate.map_or(max_mm, |c| c.distance_mm.abs().min(max_mm));
        // Widened by a hair so that the candidate itself lies within the tree's bound.
        self.signed_distance(p, bound * (1.0 + 1e-5) + 1e-6).filter(within).or(candidate.filter(within))
    }

    /// Approximate heap size in bytes (triangles, BVH, pseudo-normals, cell lists).
    pub fn heap_bytes(&self) -> usize {
        // Per triangle: indices, corners, prism, BVH leaf and node, edge
        // pseudo-normals, anchor; per vertex: position and pseudo-normal.
        self.prisms.len() * (12 + 36 + std::mem::size_of::<Prism>() + 64 + 36 + 4)
            + self.mesh.vertices().len() * 24
            + self.cells.entries.len() * 8
            + self.cells.slots.len() * 8
            + self.cells.blocks.capacity() * 13
    }

    /// The closest point of triangle `t` to `q` and where it lies (vertex, edge or face,
    /// parry3d's numbering: edge 0 = AB, 1 = BC, 2 = AC), by the Voronoi regions of the
    /// triangle (Ericson, *Real-Time Collision Detection*, 5.1.5), in f32.
    #[inline(always)]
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
        // The prism's normal: the face's, and already in cache after the walk.
        let face = || self.prisms[t as usize].n;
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
        self.prisms.len()
    }

    /// Unit outward normal of triangle `t` (`[0, 0, 0]` for a degenerate one).
    pub fn normal(&self, t: u32) -> [f32; 3] {
        self.prisms.get(t as usize).map_or([0.0; 3], |p| p.n.to_array())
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

    /// A sphere of `radius` (mm) from `lon × lat` quads (the poles fans), outward.
    fn uv_sphere(radius: f64, lon: u32, lat: u32) -> TriMesh {
        let mut vertices = vec![[0.0, 0.0, radius], [0.0, 0.0, -radius]];
        for i in 1..lat {
            let th = std::f64::consts::PI * f64::from(i) / f64::from(lat);
            for j in 0..lon {
                let ph = 2.0 * std::f64::consts::PI * f64::from(j) / f64::from(lon);
                vertices.push([radius * th.sin() * ph.cos(), radius * th.sin() * ph.sin(), radius * th.cos()]);
            }
        }
        let at = |i: u32, j: u32| 2 + (i - 1) * lon + j % lon;
        let mut triangles = Vec::new();
        for j in 0..lon {
            triangles.push([0, at(1, j), at(1, j + 1)]);
            triangles.push([1, at(lat - 1, j + 1), at(lat - 1, j)]);
            for i in 1..lat - 1 {
                triangles.push([at(i, j), at(i + 1, j), at(i + 1, j + 1)]);
                triangles.push([at(i, j), at(i + 1, j + 1), at(i, j + 1)]);
            }
        }
        let mut mesh = TriMesh { vertices, triangles };
        mesh.orient_outward();
        mesh
    }

    /// The cell lists give the same answer as the unbounded search, wherever the point is.
    #[test]
    fn cell_lists_bound_the_search_without_changing_the_answer() {
        let mut rng = crate::rng::Rng::new(5);
        // A box (large flat faces: feet inside faces, on edges and corners) and a finely
        // tessellated sphere (curved: the nearest triangle is rarely the first listed, and
        // feet fall on edges and vertices between near coplanar triangles).
        for mesh in [TriMesh::cuboid([20.0, 10.0, 4.0]), uv_sphere(6.0, 40, 20)] {
            let n = mesh.triangles.len();
            let seeds: Vec<[f32; 3]> = (0..3000)
                .map(|_| {
                    let [a, b, c] = mesh.corners(rng.below(n));
                    let (u, v) = (rng.uniform(), rng.uniform());
                    let (u, v) = if u + v > 1.0 { (1.0 - u, 1.0 - v) } else { (u, v) };
                    [0, 1, 2].map(|k| (a[k] + u * (b[k] - a[k]) + v * (c[k] - a[k])) as f32)
                })
                .collect();
            let surface = MeshSurface::new(&mesh).unwrap().with_cells(1.0, 0.5);
            // The box's cells away from its edges list one face's triangles: planar, their
            // walk ends at the face holding the foot. Near the edges, and on the sphere, not.
            let slots = surface.cells.slots.iter().filter(|r| r.0 < r.1 & !PLANAR).collect::<Vec<_>>();
            let planar = slots.iter().filter(|r| r.1 & PLANAR != 0).count() as f64 / slots.len() as f64;
            if n == 12 {
                assert!(planar > 0.5, "{planar} of the box's cells planar");
            } else {
                assert!(planar < 0.05, "{planar} of the sphere's cells planar");
            }
            let (mut listed, mut near) = (0, 0);
            for _ in 0..4000 {
                // Near the surface (often within the lists' reach) and farther off.
                let s = seeds[rng.below(seeds.len())];
                let spread = if rng.uniform() < 0.8 { 0.5 } else { 4.0 };
                let p = s.map(|c| c + rng.range(-spread, spread) as f32);
                let a = surface.signed_distance(p, f32::MAX).unwrap();
                let b = surface.signed_distance_within(p, f32::MAX).unwrap();
                assert!((a.distance_mm - b.distance_mm).abs() < 1e-5, "{p:?}: {a:?} vs {b:?}");
                // The same foot, or (two triangles at the same distance, inside a valley of
                // the tessellation) another foot as near.
                let from_p = |f: [f32; 3]| (0..3).map(|k| (p[k] - f[k]).powi(2)).sum::<f32>().sqrt();
                let same_foot = (0..3).all(|k| (a.foot[k] - b.foot[k]).abs() < 1e-4);
                assert!(same_foot || (from_p(b.foot) - b.distance_mm.abs()).abs() < 1e-5, "{p:?}: {a:?} vs {b:?}");
                // Within the margin of the surface, the lists always answer, but for cells
                // near more triangles than a list holds (the sphere's pole fans).
                let from_list = surface.in_cell(&p);
                let overflow =
                    surface.cells.key(&p).and_then(|k| surface.cells.slot(k)).is_some_and(|r| r.0 == u32::MAX);
                if a.distance_mm.abs() <= 0.5 && !overflow {
                    assert!(from_list.is_ok(), "{p:?} {a:?}");
                    near += 1;
                }
                listed += usize::from(from_list.is_ok());
                // Within a bound: the same, or nothing when the surface is farther.
                let c = surface.signed_distance_within(p, 1.0);
                assert_eq!(c.is_some(), a.distance_mm.abs() <= 1.0, "{p:?}: {a:?} vs {c:?}");
            }
            assert!(near > 2000 && listed >= near, "{n} triangles: {listed} answered by the lists, {near} near");
            // A batch at a time: the same answers, in order, for every point (37 points: two
            // full batches and a partial one), within a bound and without.
            let mut own = crate::rng::Rng::new(6);
            let points: Vec<[f32; 3]> =
                (0..37 * 20).map(|_| seeds[own.below(seeds.len())].map(|c| c + own.range(-2.0, 2.0) as f32)).collect();
            for max_mm in [f32::MAX, 1.0] {
                for items in points.chunks(37) {
                    let mut got = Vec::new();
                    surface.signed_distances_within(items, |p| *p, max_mm, |p, sd| got.push((*p, sd)));
                    let want: Vec<_> = items.iter().map(|p| (*p, surface.signed_distance_within(*p, max_mm))).collect();
                    assert_eq!(got, want);
                }
            }
        }
        let surface = MeshSurface::new(&TriMesh::cuboid([20.0, 10.0, 4.0])).unwrap();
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
