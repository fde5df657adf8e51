//! A cell grid (a "cell list"): exact fixed-radius and nearest-neighbour queries on surface
//! clouds, faster than a kd-tree when the radius is a few point spacings.
//!
//! Points are bucketed into cubic cells of edge `h`, sorted by cell so each cell's points are
//! contiguous (a copy in that order keeps a query's reads in a few cache lines). A compact
//! box indexes every cell's first slot in one array; a sparse one (a flat part, a scan with
//! far outliers) stores only the occupied 4×4×4-cell blocks, each with its cells' slots,
//! found through a directory of blocks (an array, or a hash map when even the blocks of the
//! box are too many), so a run of cells costs a lookup per block, not per cell. A query of
//! radius `r` visits the `(2m + 1)³` cells with `m = ⌈r / h⌉`: the block of Chebyshev radius
//! `m` around the query's cell holds every point within `m·h` of it, so the answer is exact.
//! A kd-tree descends ~log n levels per query and visits leaves of 32 points; on a scanned
//! surface with `h` near the radius the grid reads ~27 small buckets and nothing else. A
//! nearest search that finds nothing in its first 27 cells asks a bitmap of the occupied
//! 4×4×4-cell blocks before it widens: a query off the surface (a scan's table, a fixture,
//! an outlier, seen from the sample) is answered empty from a few bits, where the widening
//! search read every row of its ball.

use rayon::prelude::*;

use super::hash::FastMap;
use super::{KdIndex, Neighbour, NeighbourList};
use crate::math::dist2;

/// Bits per axis of a packed cell key.
const BITS: u32 = 21;
const MASK: u64 = (1 << BITS) - 1;
/// Widest block (in rings) searched cell by cell; wider queries scan every point.
const MAX_RINGS: u32 = 24;

/// Where each occupied cell's points are in the sorted arrays.
enum Cells {
    /// Compact boxes: `start[(x·ny + y)·nz + z]` is the first slot of cell (x, y, z), and
    /// the cells of one z-run are one contiguous slice (one read per row of a block).
    Dense { dims: [i64; 3], start: Vec<u32> },
    /// Sparse boxes (a flat part's box, a scan with far outliers): per occupied block of
    /// [`COARSE`]³ cells, the slot bounds of its cells, found through a directory of blocks.
    Blocked { bounds: Vec<u32>, directory: Directory },
}

/// Cells per axis of a block: of the occupied-block bitmap ([`Coarse`]) and of the blocked
/// layout ([`Cells::Blocked`]).
const COARSE: i64 = 4;

/// Slot bounds per (x, y) column of a block: the first slot of each of its [`COARSE`]
/// cells along z, and the end of the last.
const COLUMN: usize = COARSE as usize + 1;

/// Slot bounds per occupied block of the blocked layout.
const BLOCK_BOUNDS: usize = (COARSE * COARSE) as usize * COLUMN;

/// Where an occupied block's bounds start (in units of [`BLOCK_BOUNDS`]).
enum Directory {
    /// `id[(bx·ny + by)·nz + bz]`, `u32::MAX` for an empty block: boxes of at most the dense
    /// budget's count of blocks.
    Dense { dims: [i64; 3], id: Vec<u32> },
    /// Occupied blocks in a hash map from packed block key: one lookup per block a run
    /// crosses instead of one per cell.
    Hashed(FastMap<u64, u32>),
}

impl Directory {
    /// The occupied block at block coordinates `b` (non-negative), if any.
    #[inline]
    fn get(&self, b: [i64; 3]) -> Option<usize> {
        match self {
            Directory::Dense { dims, id } => {
                if b[0] >= dims[0] || b[1] >= dims[1] || b[2] >= dims[2] {
                    return None;
                }
                let k = id[Coarse::linear(*dims, b)];
                (k != u32::MAX).then_some(k as usize)
            }
            Directory::Hashed(map) => map.get(&pack(b[0] as u64, b[1] as u64, b[2] as u64)).map(|&k| k as usize),
        }
    }

    /// Records block `k` at block coordinates `b` (inside the box).
    fn insert(&mut self, b: [i64; 3], k: usize) {
        match self {
            Directory::Dense { dims, id } => id[Coarse::linear(*dims, b)] = k as u32,
            Directory::Hashed(map) => {
                map.insert(pack(b[0] as u64, b[1] as u64, b[2] as u64), k as u32);
            }
        }
    }
}

/// Where the bounds of column (x, y) (cell coordinates) start within its block's.
#[inline]
fn column_of(x: i64, y: i64) -> usize {
    ((x % COARSE) * COARSE + y % COARSE) as usize * COLUMN
}

/// Which blocks of [`COARSE`]³ cells hold a point, one bit each: a nearest search whose
/// first 27 cells hold nothing asks these before it widens, and a ball over empty blocks
/// only (a scan's table or fixture seen from the sample, an outlier) is answered at once,
/// where the widening search would read every row of the ball.
struct Coarse {
    dims: [i64; 3],
    bits: Vec<u64>,
}

impl Coarse {
    /// The blocks of the occupied cells `cells` (coordinates) in a grid of `dims` cells.
    fn new(dims: [i64; 3], cells: impl Iterator<Item = [i64; 3]>) -> Self {
        let dims = dims.map(|d| (d + COARSE - 1) / COARSE);
        let mut bits = vec![0u64; (dims.iter().product::<i64>() as usize).div_ceil(64)];
        for c in cells {
            let i = Self::linear(dims, c.map(|v| v / COARSE));
            bits[i / 64] |= 1 << (i % 64);
        }
        Self { dims, bits }
    }

    #[inline]
    fn linear(dims: [i64; 3], b: [i64; 3]) -> usize {
        ((b[0] * dims[1] + b[1]) * dims[2] + b[2]) as usize
    }

    /// Whether any block meeting the cells `lo..=hi` (per axis, any coordinates) holds a point.
    fn any(&self, lo: [i64; 3], hi: [i64; 3]) -> bool {
        let b0 = [0, 1, 2].map(|k| lo[k].div_euclid(COARSE).max(0));
        let b1 = [0, 1, 2].map(|k| hi[k].div_euclid(COARSE).min(self.dims[k] - 1));
        for x in b0[0]..=b1[0] {
            for y in b0[1]..=b1[1] {
                for z in b0[2]..=b1[2] {
                    let i = Self::linear(self.dims, [x, y, z]);
                    if self.bits[i / 64] >> (i % 64) & 1 != 0 {
                        return true;
                    }
                }
            }
        }
        false
    }
}

/// Dense indexing is used when the box holds at most this many cells per point (plus a
/// floor), i.e. at most ~192 bytes of index per point: a scanned part's fine level at its
/// own voxel qualifies (~40 cells per point), a flat part's box or a huge one does not. The
/// same budget bounds the blocked layout's dense directory (4 bytes per block of 64 cells)
/// and the occupied-block bitmap.
const DENSE_CELLS_PER_POINT: usize = 48;

/// Cells (or blocks) every grid may index densely whatever its point count.
const DENSE_FLOOR: usize = 1 << 16;

/// A cell grid over a fixed set of `f32` points (mm), built once and shared read-only.
///
/// Indices returned are positions in the slice the grid was built from.
pub struct CellGrid {
    origin: [f64; 3],
    inv: f64,
    cell: f64,
    cells: Cells,
    /// Points in cell order.
    sorted: Vec<[f32; 3]>,
    /// Original index of each entry of `sorted`.
    index: Vec<u32>,
    /// The occupied blocks, where the box's blocks fit the dense budget.
    coarse: Option<Coarse>,
    /// kd-tree over the same points for searches past the 27-cell block (see
    /// [`CellGrid::with_kd_fallback`]).
    kd: Option<KdIndex>,
}

impl CellGrid {
    /// Builds the grid over `points` with cells of `cell_mm` (grown if needed so that the
    /// extent fits 2²¹ cells per axis). A non-positive or non-finite cell gives 1 mm.
    ///
    /// # Performance
    /// One parallel key pass and one parallel sort: ~5 ms for 125k points on 2 cores.
    pub fn new(points: &[[f32; 3]], cell_mm: f64) -> Self {
        Self::with_dense_budget(points, cell_mm, DENSE_CELLS_PER_POINT * points.len() + DENSE_FLOOR)
    }

    /// [`CellGrid::new`] with at most `dense` cells (or blocks) indexed densely: the cells
    /// when the box holds at most that many, else the blocks when they fit, else a hash map
    /// of the occupied blocks. The layout changes the cost of a query, never its answer.
    fn with_dense_budget(points: &[[f32; 3]], cell_mm: f64, dense: usize) -> Self {
        let mut cell = if cell_mm.is_finite() && cell_mm > 0.0 { cell_mm } else { 1.0 };
        let (lo, hi) = super::bounds_of(points).unwrap_or(([0.0; 3], [0.0; 3]));
        let origin = [f64::from(lo[0]), f64::from(lo[1]), f64::from(lo[2])];
        let extent = (0..3).map(|k| f64::from(hi[k]) - origin[k]).fold(0.0, f64::max);
        // Leave room for one ring of cells past the far side of the bounds.
        let max_cells = f64::from((1u32 << BITS) - 4);
        if extent / cell >= max_cells {
            cell = extent / max_cells;
        }
        let inv = 1.0 / cell;
        // Cell coordinates start one cell below the lowest point, so that the ring around
        // every occupied cell has keys too.
        let origin = [origin[0] - cell, origin[1] - cell, origin[2] - cell];
        let mut keyed: Vec<(u64, u32)> = points
            .par_iter()
            .enumerate()
            .map(|(i, p)| {
                let c = cell_coords(&origin, inv, p).unwrap_or([0; 3]);
                (pack(c[0] as u64, c[1] as u64, c[2] as u64), i as u32)
            })
            .collect();
        keyed.par_sort_unstable();
        // Packed keys order cells as (x, y, z) lexicographically, which is also the order of
        // the dense linear index, so one sort serves every layout.
        // Every point's coordinates are at most those of the upper corner (one ring spare).
        let top = cell_coords(&origin, inv, &hi).unwrap_or([0; 3]);
        let dims = [top[0] + 2, top[1] + 2, top[2] + 2];
        let count = |dims: [i64; 3]| dims.iter().try_fold(1usize, |acc, &d| acc.checked_mul(d as usize));
        let block_dims = dims.map(|d| (d + COARSE - 1) / COARSE);
        let blocks_fit = count(block_dims).is_some_and(|t| t <= dense);
        let coarse = blocks_fit.then(|| Coarse::new(dims, keyed.iter().map(|&(k, _)| unpack(k))));
        let cells = match count(dims) {
            Some(t) if t <= dense => {
                let lin = |k: u64| {
                    let [x, y, z] = unpack(k).map(|v| v as usize);
                    ((x * dims[1] as usize) + y) * dims[2] as usize + z
                };
                let mut start = vec![0u32; t + 1];
                for &(k, _) in &keyed {
                    start[lin(k) + 1] += 1;
                }
                for c in 0..t {
                    start[c + 1] += start[c];
                }
                Cells::Dense { dims, start }
            }
            _ => blocked(&keyed, block_dims, blocks_fit),
        };
        let sorted = keyed.par_iter().map(|&(_, i)| points[i as usize]).collect();
        let index = keyed.into_iter().map(|(_, i)| i).collect();
        Self { origin, inv, cell, cells, sorted, index, coarse, kd: None }
    }

    /// [`CellGrid::new`] plus a kd-tree over the same points: nearest searches that the
    /// 27-cell block does not settle (queries more than a cell from every point: outliers,
    /// non-overlapping parts of a scan) go to the tree instead of a widening block, and
    /// [`CellGrid::nearest`] has no radius at all.
    pub fn with_kd_fallback(points: &[[f32; 3]], cell_mm: f64) -> Self {
        Self { kd: Some(KdIndex::new(points)), ..Self::new(points, cell_mm) }
    }

    /// The nearest indexed point to `q`, however far (ties to the lower index in the block;
    /// from the kd-tree when there is one and the block does not settle it).
    pub fn nearest(&self, q: &[f32; 3]) -> Option<Neighbour> {
        self.nearest_within(q, self.cell as f32).or_else(|| self.nearest_beyond_block(q))
    }

    /// The nearest indexed point to `q` for a caller whose own search of the 27-cell block
    /// around `q` found nothing within a cell: the kd-tree when there is one (no second look
    /// at the block), else a widening search.
    pub fn nearest_beyond_block(&self, q: &[f32; 3]) -> Option<Neighbour> {
        match &self.kd {
            Some(kd) => kd.nearest(q),
            None => self.nearest_within(q, f32::INFINITY),
        }
    }

    /// Heap bytes held (points, indices, cell index and the kd-tree if any), for cache
    /// budgets.
    pub fn heap_bytes(&self) -> usize {
        let cells = match &self.cells {
            Cells::Dense { start, .. } => start.len() * 4,
            Cells::Blocked { bounds, directory } => {
                bounds.len() * 4
                    + match directory {
                        Directory::Dense { id, .. } => id.len() * 4,
                        Directory::Hashed(map) => map.capacity() * 13,
                    }
            }
        };
        let coarse = self.coarse.as_ref().map_or(0, |c| c.bits.len() * 8);
        self.sorted.len() * 16 + cells + coarse + self.kd.as_ref().map_or(0, |k| k.len() * 16)
    }

    /// The layout in use: "dense", "blocked" (dense directory) or "hashed".
    #[cfg(test)]
    fn layout(&self) -> &'static str {
        match &self.cells {
            Cells::Dense { .. } => "dense",
            Cells::Blocked { directory: Directory::Dense { .. }, .. } => "blocked",
            Cells::Blocked { directory: Directory::Hashed(_), .. } => "hashed",
        }
    }

    /// Cell edge (mm) in use.
    pub fn cell_mm(&self) -> f64 {
        self.cell
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.sorted.len()
    }

    /// True when nothing is indexed.
    pub fn is_empty(&self) -> bool {
        self.sorted.is_empty()
    }

    /// Integer cell coordinates of `q`, or `None` outside the keyable range.
    #[inline]
    fn coords(&self, q: &[f32; 3]) -> Option<[i64; 3]> {
        cell_coords(&self.origin, self.inv, q)
    }

    /// The packed key of the cell holding `q`, or `None` when `q` is outside the keyable
    /// range (far from every point). Points with the same key share a cell.
    #[inline]
    pub fn key_of(&self, q: &[f32; 3]) -> Option<u64> {
        let c = self.coords(q)?;
        c.iter().all(|v| (0..=MASK as i64).contains(v)).then(|| pack(c[0] as u64, c[1] as u64, c[2] as u64))
    }

    /// Center (mm) of the cell with `key`.
    pub fn cell_center(&self, key: u64) -> [f32; 3] {
        let c = |shift: u32, k: usize| (((key >> shift) & MASK) as f64 + 0.5) * self.cell + self.origin[k];
        [c(2 * BITS, 0) as f32, c(BITS, 1) as f32, c(0, 2) as f32]
    }

    /// Calls `f(slot)` for every indexed point in the cells of Chebyshev radius `rings`
    /// around the cell with `key` (slots index [`CellGrid::point_at`] / [`CellGrid::index_at`]).
    /// For any query inside that cell, every point within `rings × cell_mm` of it is visited
    /// (and some farther ones).
    pub fn for_each_in_block(&self, key: u64, rings: u32, f: impl FnMut(usize)) {
        let c = [(key >> (2 * BITS)) & MASK, (key >> BITS) & MASK, key & MASK];
        self.visit_shells(c.map(|v| v as i64), 0, rings, f);
    }

    /// Point stored in `slot`.
    #[inline]
    pub fn point_at(&self, slot: usize) -> &[f32; 3] {
        &self.sorted[slot]
    }

    /// Original index of the point in `slot`.
    #[inline]
    pub fn index_at(&self, slot: usize) -> usize {
        self.index[slot] as usize
    }

    /// Visits the slots of every cell whose Chebyshev distance from `c` is in
    /// `from..=to`, row by row: each (x, y) row of the block is one or two z-runs.
    ///
    /// A block wider than [`MAX_RINGS`] visits every point instead, inner shells included
    /// (exact for a nearest search, and bounded by the cloud size rather than by the cube of
    /// the radius).
    #[inline]
    fn visit_shells(&self, c: [i64; 3], from: u32, to: u32, mut f: impl FnMut(usize)) {
        if to > MAX_RINGS {
            (0..self.sorted.len()).for_each(f);
            return;
        }
        let (to, from) = (i64::from(to), i64::from(from));
        for dx in -to..=to {
            for dy in -to..=to {
                let (x, y) = (c[0] + dx, c[1] + dy);
                if dx.abs().max(dy.abs()) < from {
                    // Inside the shells already visited: only the two ends of the row.
                    self.visit_run(x, y, c[2] - to, c[2] - from, &mut f);
                    self.visit_run(x, y, c[2] + from, c[2] + to, &mut f);
                } else {
                    self.visit_run(x, y, c[2] - to, c[2] + to, &mut f);
                }
            }
        }
    }

    /// Visits the slots of every cell that meets the ball of `radius` (mm) around `q` (whose
    /// cell is `c`): columns whose (x, y) gap to `q` exceeds the radius are skipped and each
    /// remaining z-run is trimmed to the chord through the ball, so about the ball's volume
    /// is read instead of the enclosing cube's (52 % of it for large radii). The ball is
    /// widened by a relative 1e-5 so that no point the f32 distance test would accept is
    /// missed; the caller still tests every visited point.
    #[inline]
    fn visit_ball(&self, q: &[f32; 3], c: [i64; 3], radius: f32, mut f: impl FnMut(usize)) {
        let rings = (f64::from(radius) * self.inv).ceil();
        if rings > f64::from(MAX_RINGS) {
            (0..self.sorted.len()).for_each(f);
            return;
        }
        let rings = rings as i64;
        // Everything in cell units, where cell x spans [x, x + 1).
        let u = [0, 1, 2].map(|k| (f64::from(q[k]) - self.origin[k]) * self.inv);
        let rho = f64::from(radius) * self.inv * (1.0 + 1e-5) + 1e-9;
        let rho2 = rho * rho;
        let gap = |u: f64, x: i64| (x as f64 - u).max(u - (x + 1) as f64).max(0.0);
        for x in c[0] - rings..=c[0] + rings {
            let gx2 = gap(u[0], x).powi(2);
            if gx2 > rho2 {
                continue;
            }
            for y in c[1] - rings..=c[1] + rings {
                let rem = rho2 - gx2 - gap(u[1], y).powi(2);
                if rem < 0.0 {
                    continue;
                }
                let h = rem.sqrt();
                let (z0, z1) = ((u[2] - h).floor() as i64, (u[2] + h).floor() as i64);
                self.visit_run(x, y, z0.max(c[2] - rings), z1.min(c[2] + rings), &mut f);
            }
        }
    }

    /// Visits the slots of cells (x, y, z0..=z1), clipped to the grid.
    #[inline]
    fn visit_run(&self, x: i64, y: i64, z0: i64, z1: i64, f: &mut impl FnMut(usize)) {
        match &self.cells {
            Cells::Dense { dims, start } => {
                if x < 0 || y < 0 || x >= dims[0] || y >= dims[1] {
                    return;
                }
                let (z0, z1) = (z0.max(0), z1.min(dims[2] - 1));
                if z0 > z1 {
                    return;
                }
                let row = ((x * dims[1] + y) * dims[2]) as usize;
                let (s, e) = (start[row + z0 as usize], start[row + z1 as usize + 1]);
                (s as usize..e as usize).for_each(f);
            }
            Cells::Blocked { bounds, directory } => {
                if x < 0 || y < 0 || x > MASK as i64 || y > MASK as i64 {
                    return;
                }
                let (z0, z1) = (z0.max(0), z1.min(MASK as i64));
                if z0 > z1 {
                    return;
                }
                let column = column_of(x, y);
                let (bx, by) = (x / COARSE, y / COARSE);
                for bz in z0 / COARSE..=z1 / COARSE {
                    let Some(block) = directory.get([bx, by, bz]) else { continue };
                    let at = block * BLOCK_BOUNDS + column;
                    let (lo, hi) = ((z0 - bz * COARSE).max(0) as usize, (z1 - bz * COARSE).min(COARSE - 1) as usize);
                    (bounds[at + lo] as usize..bounds[at + hi + 1] as usize).for_each(&mut *f);
                }
            }
        }
    }

    /// Every indexed point within `radius` (mm) of `q`, at most the `max` nearest, in no
    /// particular (but deterministic) order. Same contract as [`super::KdIndex::radius_nearest`].
    pub fn radius_nearest(&self, q: &[f32; 3], radius: f32, max: usize) -> Vec<Neighbour> {
        let mut out = Vec::with_capacity(2 * max.min(128));
        let Some(c) = self.coords(q) else { return out };
        if max == 0 || radius.is_nan() || radius < 0.0 {
            return out;
        }
        let r2 = radius * radius;
        // Squared distances while collecting; square roots only for the ones kept.
        self.visit_ball(q, c, radius, |s| {
            let d2 = dist2(q, &self.sorted[s]);
            if d2 <= r2 {
                out.push(Neighbour { index: self.index[s] as usize, distance: d2 });
            }
        });
        if out.len() > max {
            out.select_nth_unstable_by(max - 1, |a, b| a.distance.total_cmp(&b.distance).then(a.index.cmp(&b.index)));
            out.truncate(max);
        }
        for n in &mut out {
            n.distance = n.distance.sqrt();
        }
        out
    }

    /// The radius neighbourhood of every indexed point: entry `i` holds the points that
    /// [`CellGrid::radius_nearest`]`(points[i], radius, max)` returns (the point itself
    /// included), as `(index, distance mm)` pairs in no particular but deterministic order.
    ///
    /// # Performance
    /// Queries are taken a cell at a time. The cell's candidate block is gathered once into
    /// coordinate arrays; each query's squared distances to it are one vectorised loop, and
    /// the ones within the radius are kept without a branch. On a ~15k-point surface at
    /// 64 neighbours this is about a third of the time of a search per point.
    pub fn radius_lists(&self, radius: f32, max: usize) -> Vec<NeighbourList> {
        let n = self.sorted.len();
        let mut out: Vec<NeighbourList> = vec![Vec::new(); n];
        if n == 0 || max == 0 || radius.is_nan() || radius < 0.0 {
            return out;
        }
        let rings = (f64::from(radius) * self.inv).ceil();
        if rings > f64::from(MAX_RINGS) {
            let lists: Vec<(u32, NeighbourList)> = (0..n)
                .into_par_iter()
                .map(|s| {
                    let found = self.radius_nearest(&self.sorted[s], radius, max);
                    (self.index[s], found.iter().map(|nb| (nb.index as u32, nb.distance)).collect())
                })
                .collect();
            for (i, list) in lists {
                out[i as usize] = list;
            }
            return out;
        }
        let rings = rings as i64;
        // Runs of slots that share a cell (slots are in cell order).
        let mut runs: Vec<(usize, usize, Option<[i64; 3]>)> = Vec::new();
        let mut first = 0;
        let mut key = self.coords(&self.sorted[0]);
        for s in 1..=n {
            let k = if s < n { self.coords(&self.sorted[s]) } else { None };
            if s == n || k != key {
                runs.push((first, s, key));
                first = s;
                key = k;
            }
        }
        let r2 = radius * radius;
        // The block: cells whose box lies within the radius of the query cell's box.
        let rho = f64::from(radius) * self.inv * (1.0 + 1e-5) + 1e-9;
        let per_cell: Vec<Vec<(u32, NeighbourList)>> = runs
            .par_iter()
            .map_init(SelfJoinScratch::default, |b, &(s, e, c)| {
                let Some(c) = c else {
                    return (s..e).map(|q| (self.index[q], Vec::new())).collect();
                };
                b.clear();
                for dx in -rings..=rings {
                    let gx2 = ((dx.abs() - 1).max(0) as f64).powi(2);
                    for dy in -rings..=rings {
                        let rem = rho * rho - gx2 - ((dy.abs() - 1).max(0) as f64).powi(2);
                        if rem < 0.0 {
                            continue;
                        }
                        let dz = (rem.sqrt().floor() as i64 + 1).min(rings);
                        self.visit_run(c[0] + dx, c[1] + dy, c[2] - dz, c[2] + dz, &mut |slot| b.push(slot, self));
                    }
                }
                (s..e).map(|q| (self.index[q], b.within(&self.sorted[q], r2, max))).collect()
            })
            .collect();
        for cell in per_cell {
            for (i, list) in cell {
                out[i as usize] = list;
            }
        }
        out
    }

    /// True when the grid indexes exactly `points` (same points at the same indices).
    pub fn is_built_over(&self, points: &[[f32; 3]]) -> bool {
        points.len() == self.sorted.len()
            && self.index.iter().zip(&self.sorted).all(|(&i, p)| points.get(i as usize) == Some(p))
    }

    /// The `k` nearest indexed points to `q`, nearest first (ties to the lower index; fewer
    /// if the grid holds fewer). Searches shell by shell until the `k`-th is provably final.
    pub fn knn(&self, q: &[f32; 3], k: usize) -> Vec<Neighbour> {
        let Some(c) = self.coords(q) else { return Vec::new() };
        if k == 0 {
            return Vec::new();
        }
        let by = |a: &(f32, u32), b: &(f32, u32)| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1));
        let mut found: Vec<(f32, u32)> = Vec::with_capacity(2 * k);
        let (mut from, mut to) = (0, 1);
        loop {
            if to > MAX_RINGS {
                // One full scan instead of a huge block (it revisits the inner shells).
                found.clear();
                self.visit_shells(c, 0, to, |s| found.push((dist2(q, &self.sorted[s]), self.index[s])));
                break;
            }
            self.visit_shells(c, from, to, |s| found.push((dist2(q, &self.sorted[s]), self.index[s])));
            if found.len() >= k {
                found.select_nth_unstable_by(k - 1, by);
                found.truncate(k);
                // Every point within `to × cell` has been seen: the k-th is final if inside.
                if found[k - 1].0.sqrt() <= (f64::from(to) * self.cell) as f32 {
                    break;
                }
            }
            if found.len() == self.sorted.len() {
                break;
            }
            from = to + 1;
            to *= 2;
        }
        found.sort_unstable_by(by);
        found.truncate(k);
        found.into_iter().map(|(d2, i)| Neighbour { index: i as usize, distance: d2.sqrt() }).collect()
    }

    /// The nearest indexed point within `radius` (mm) of `q` (ties to the lower index), or
    /// `None`. Searches shell by shell and stops as soon as the best point found is provably
    /// the nearest, so a query near the surface costs one 27-cell block.
    pub fn nearest_within(&self, q: &[f32; 3], radius: f32) -> Option<Neighbour> {
        let c = self.coords(q)?;
        if radius.is_nan() || radius < 0.0 {
            return None;
        }
        let rings = (f64::from(radius) * self.inv).ceil() as u32;
        let mut best: Option<(f32, u32)> = None;
        let mut from = 0;
        let mut to = 1.min(rings);
        loop {
            self.visit_shells(c, from, to, |s| {
                let cand = (dist2(q, &self.sorted[s]), self.index[s]);
                if best.is_none_or(|b| cand.0 < b.0 || (cand.0 == b.0 && cand.1 < b.1)) {
                    best = Some(cand);
                }
            });
            // Every point within `to × cell` of q lies in the block visited so far.
            let covered = (f64::from(to) * self.cell) as f32;
            if let Some((d2, _)) = best {
                if d2.sqrt() <= covered {
                    break;
                }
            }
            if to >= rings {
                break;
            }
            // Nothing in the first block: nothing at all in the ball's blocks either, often.
            if best.is_none() && from == 0 {
                if let Some(coarse) = &self.coarse {
                    let r = i64::from(rings);
                    if !coarse.any(c.map(|v| v - r), c.map(|v| v + r)) {
                        return None;
                    }
                }
            }
            if let Some(kd) = &self.kd {
                // Past the first block (a hashed directory) or the 9³ block (dense cells, one
                // slice per row; blocks through an array) the tree is cheaper than a widening
                // block.
                let limit = match &self.cells {
                    Cells::Blocked { directory: Directory::Hashed(_), .. } => 1,
                    _ => 4,
                };
                if to >= limit {
                    // Bounded: nothing lies within the block already searched, so the ball
                    // holds few points, where an unbounded search from a point far off a
                    // dense surface (clutter, a wrong pose) visits many leaves.
                    return kd.nearest_within(q, radius);
                }
            }
            from = to + 1;
            to = (to * 2).min(rings);
        }
        let (d2, i) = best?;
        let d = d2.sqrt();
        (d <= radius).then_some(Neighbour { index: i as usize, distance: d })
    }
}

/// Cell coordinates of `q` for a grid at `origin` with `inv` cells per mm; the one function
/// that buckets both the indexed points and the queries, so the two always agree.
#[inline]
fn cell_coords(origin: &[f64; 3], inv: f64, q: &[f32; 3]) -> Option<[i64; 3]> {
    let mut c = [0i64; 3];
    for k in 0..3 {
        let v = (f64::from(q[k]) - origin[k]) * inv;
        // Out-of-range coordinates are fine for queries (their blocks may reach into the
        // grid); only non-finite or absurdly far ones are refused.
        if v.is_nan() || v.abs() >= 1e15 {
            return None;
        }
        // floor without a libm call: truncate, then step down for negative fractions.
        let t = v as i64;
        c[k] = if (t as f64) > v { t - 1 } else { t };
    }
    Some(c)
}

#[inline]
fn pack(x: u64, y: u64, z: u64) -> u64 {
    (x << (2 * BITS)) | (y << BITS) | z
}

/// The cell coordinates of a packed key.
#[inline]
fn unpack(k: u64) -> [i64; 3] {
    [(k >> (2 * BITS)) & MASK, (k >> BITS) & MASK, k & MASK].map(|v| v as i64)
}

/// The blocked layout of the sorted `keyed` cells in a box of `block_dims` blocks, its
/// directory dense when `dense_directory`. Blocks are numbered in the order of their first
/// cell, so the layout is the same on any thread count.
fn blocked(keyed: &[(u64, u32)], block_dims: [i64; 3], dense_directory: bool) -> Cells {
    let block_of = |c: [i64; 3]| c.map(|v| v / COARSE);
    let mut directory = if dense_directory {
        let total = block_dims.iter().product::<i64>() as usize;
        Directory::Dense { dims: block_dims, id: vec![u32::MAX; total] }
    } else {
        Directory::Hashed(FastMap::default())
    };
    let mut bounds: Vec<u32> = Vec::new();
    // The first slot of every occupied cell and the end of each column's last; the rest
    // (u32::MAX) filled below.
    let mut first = 0usize;
    for i in 1..=keyed.len() {
        if i < keyed.len() && keyed[i].0 == keyed[first].0 {
            continue;
        }
        let c = unpack(keyed[first].0);
        let b = block_of(c);
        let block = directory.get(b).unwrap_or_else(|| {
            let k = bounds.len() / BLOCK_BOUNDS;
            bounds.resize(bounds.len() + BLOCK_BOUNDS, u32::MAX);
            directory.insert(b, k);
            k
        });
        let at = block * BLOCK_BOUNDS + column_of(c[0], c[1]);
        bounds[at + (c[2] % COARSE) as usize] = first as u32;
        // A column's cells are consecutive slots: the last one seen ends it.
        bounds[at + COLUMN - 1] = i as u32;
        first = i;
    }
    // An empty cell starts where the next occupied one of its column does (an empty range);
    // an empty column is all zeros.
    for column in bounds.chunks_mut(COLUMN) {
        if column[COLUMN - 1] == u32::MAX {
            column.fill(0);
        }
        for z in (0..COLUMN - 1).rev() {
            if column[z] == u32::MAX {
                column[z] = column[z + 1];
            }
        }
    }
    Cells::Blocked { bounds, directory }
}

/// A candidate block in structure-of-arrays form, for [`CellGrid::radius_lists`].
#[derive(Default)]
struct SelfJoinScratch {
    x: Vec<f32>,
    y: Vec<f32>,
    z: Vec<f32>,
    index: Vec<u32>,
    d2: Vec<f32>,
    keep: Vec<u32>,
    keys: Vec<u64>,
}

impl SelfJoinScratch {
    fn clear(&mut self) {
        self.x.clear();
        self.y.clear();
        self.z.clear();
        self.index.clear();
    }

    #[inline]
    fn push(&mut self, slot: usize, grid: &CellGrid) {
        let p = &grid.sorted[slot];
        self.x.push(p[0]);
        self.y.push(p[1]);
        self.z.push(p[2]);
        self.index.push(grid.index[slot]);
    }

    /// The candidates within `√r2` of `q`, at most the `max` nearest (ties to the lower
    /// index), with distances: the same set and distances as a per-point search.
    fn within(&mut self, q: &[f32; 3], r2: f32, max: usize) -> NeighbourList {
        let m = self.x.len();
        self.d2.resize(m, 0.0);
        self.keep.resize(m, 0);
        let (x, y, z, d2) = (&self.x[..m], &self.y[..m], &self.z[..m], &mut self.d2[..m]);
        for k in 0..m {
            // As `dist2(q, p)`, term for term.
            d2[k] = (q[0] - x[k]).powi(2) + (q[1] - y[k]).powi(2) + (q[2] - z[k]).powi(2);
        }
        let keep = &mut self.keep[..m];
        let mut kept = 0;
        for (k, &d) in d2.iter().enumerate() {
            keep[kept] = k as u32;
            kept += usize::from(d <= r2);
        }
        let keep = &keep[..kept];
        if kept <= max {
            return keep.iter().map(|&k| (self.index[k as usize], d2[k as usize].sqrt())).collect();
        }
        // Squared distances are non-negative, so their bits order as the values do: one
        // integer key per candidate orders by (distance, index).
        self.keys.clear();
        self.keys.extend(
            keep.iter().map(|&k| (u64::from(d2[k as usize].to_bits()) << 32) | u64::from(self.index[k as usize])),
        );
        self.keys.select_nth_unstable(max - 1);
        self.keys[..max]
            .iter()
            .map(|&key| ((key & 0xffff_ffff) as u32, f32::from_bits((key >> 32) as u32).sqrt()))
            .collect()
    }
}

#[cfg(test)]
mod tests;
