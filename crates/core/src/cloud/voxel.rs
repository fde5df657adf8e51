//! Voxel-grid downsampling (paper eq. 2): every occupied voxel is replaced by the centroid
//! of its points.
//!
//! Occupied voxels live in a hash map keyed by packed integer voxel coordinates (no dense
//! grid, so a 0.1 mm voxel over a 2 m part is ~20 000 cells per axis and costs nothing until
//! occupied). Keys are 64-bit (21 bits per axis) when the extent allows, 128-bit otherwise,
//! so nothing overflows. Points are first counting-sorted by coarse bucket (16³ voxels) in
//! fixed chunks, then each bucket's voxels are summed in f64 in a small map of its own, in
//! chunk order, so the result is identical at any thread count. A box of at most 2²⁰ voxels
//! (a feature-level voxel over a whole scan) skips the sort: each fixed chunk sums straight
//! into a slot table over the box, and the chunks' sums are added in chunk order.

use std::hash::Hash;

use rayon::prelude::*;

use super::hash::FastMap;
use super::{Bucketed, PointCloud};

#[derive(Clone, Copy, Default)]
struct Acc {
    sum: [f64; 3],
    nsum: [f64; 3],
    count: u32,
}

impl Acc {
    #[inline]
    fn add(&mut self, p: &[f32; 3], n: Option<&[f32; 3]>) {
        self.count += 1;
        for (acc, v) in self.sum.iter_mut().zip(p) {
            *acc += f64::from(*v);
        }
        if let Some(n) = n {
            for (acc, v) in self.nsum.iter_mut().zip(n) {
                *acc += f64::from(*v);
            }
        }
    }

    fn merge(&mut self, o: &Acc) {
        self.count += o.count;
        for k in 0..3 {
            self.sum[k] += o.sum[k];
            self.nsum[k] += o.nsum[k];
        }
    }
}

/// Downsamples `cloud` to one centroid per occupied voxel of edge `voxel_mm` (paper eq. 2).
///
/// Normals, when present, are averaged per voxel and renormalised (a sample that carries
/// normals keeps them); curvature is dropped. Output order is by coarse bucket (16³ voxels),
/// then by voxel key: deterministic and independent of the thread count.
/// A non-positive or non-finite `voxel_mm`, or an empty cloud, returns a copy of the input.
///
/// # Performance
/// Two parallel passes: a counting sort of fixed chunks by coarse bucket, then one small
/// (cache-resident) voxel map per bucket; or, for a box of at most 2²⁰ voxels, one pass
/// into a slot table. 1.5M points → 15.9k voxels in ~11 ms on 2 cores (BENCHMARKS.md).
pub fn voxel_downsample(cloud: &PointCloud, voxel_mm: f64) -> PointCloud {
    downsample(&cloud.points, cloud.normals.as_deref(), voxel_mm).unwrap_or_else(|| cloud.clone())
}

/// [`voxel_downsample`] of positions only (any normals of the source are ignored, and no
/// copy of the input is made). A non-positive voxel or empty input returns the points as
/// they are.
pub fn voxel_downsample_points(points: &[[f32; 3]], voxel_mm: f64) -> PointCloud {
    downsample(points, None, voxel_mm).unwrap_or_else(|| PointCloud::from_points(points.to_vec()))
}

/// [`voxel_downsample_points`] that also drops sparse voxels: those holding fewer points than
/// `min_fraction` × the count of the voxel that holds the median point (isolated outliers and stray returns
/// each occupy a voxel of their own; on a surface scanned densely a voxel holds many points).
/// Use only where voxels are several point spacings wide.
pub fn voxel_downsample_dense(points: &[[f32; 3]], voxel_mm: f64, min_fraction: f64) -> PointCloud {
    downsample_with(points, None, voxel_mm, min_fraction).unwrap_or_else(|| PointCloud::from_points(points.to_vec()))
}

fn downsample(points: &[[f32; 3]], normals: Option<&[[f32; 3]]>, voxel_mm: f64) -> Option<PointCloud> {
    downsample_with(points, normals, voxel_mm, 0.0)
}

fn downsample_with(
    points: &[[f32; 3]],
    normals: Option<&[[f32; 3]]>,
    voxel_mm: f64,
    min_fraction: f64,
) -> Option<PointCloud> {
    downsample_paths(points, normals, voxel_mm, min_fraction, true)
}

/// `direct`: whether a small box may take the direct path (tests compare both paths).
fn downsample_paths(
    points: &[[f32; 3]],
    normals: Option<&[[f32; 3]]>,
    voxel_mm: f64,
    min_fraction: f64,
    direct: bool,
) -> Option<PointCloud> {
    let (lo, hi) = super::par_bounds_of(points)?;
    if !(voxel_mm.is_finite() && voxel_mm > 0.0) {
        return None;
    }
    let inv = 1.0 / voxel_mm;
    let origin = [f64::from(lo[0]), f64::from(lo[1]), f64::from(lo[2])];
    let dims = [0, 1, 2].map(|k| ((f64::from(hi[k]) - origin[k]) * inv) as u64 + 1);
    let cell = move |p: &[f32; 3]| -> [u64; 3] {
        // Offsets from the lower corner are ≥ 0, so truncation is the floor (and `as`
        // saturates a rounding-negative value to 0) without a libm call per axis.
        let c = |k: usize| ((f64::from(p[k]) - origin[k]) * inv) as i64 as u64;
        [c(0), c(1), c(2)]
    };
    let grid = Buckets::new(dims);
    let total = dims.iter().try_fold(1u64, |a, &d| a.checked_mul(d));
    if direct && total.is_some_and(|t| t <= DIRECT_VOXELS) {
        let cells = match normals {
            Some(ns) if ns.len() == points.len() => sum_direct(points.len(), |j| (points[j], ns[j]), dims, &grid, cell),
            _ => sum_direct(points.len(), |j| points[j], dims, &grid, cell),
        };
        return Some(finish(cells, min_fraction, normals.is_some_and(|ns| ns.len() == points.len())));
    }
    Some(if dims.iter().all(|&d| d < (1 << 21)) {
        accumulate(points, normals, min_fraction, &grid, cell, |c| (c[0] << 42) | (c[1] << 21) | c[2])
    } else {
        accumulate(points, normals, min_fraction, &grid, cell, |c| {
            (u128::from(c[0]) << 84) | (u128::from(c[1]) << 42) | u128::from(c[2])
        })
    })
}

/// Boxes of at most this many voxels (4 MiB of slot table) are summed directly, without
/// the bucket sort: a feature-level voxel over a whole scan (1.5M points → 16k voxels in a
/// box of ~10⁵) touches few enough table entries to stay in cache.
const DIRECT_VOXELS: u64 = 1 << 20;

/// Points per fixed chunk of the direct path (the unit of parallel work; fixed, so sums are
/// added in the same order at any thread count).
const DIRECT_CHUNK: usize = 1 << 18;

/// Per fixed chunk, every voxel's sums through a direct-indexed slot table over the whole
/// box; the chunks' sums are then added in chunk order. Returns `(key, sums)` in the order
/// of the bucketed path (bucket, then key).
fn sum_direct<I: VoxelItem>(
    n: usize,
    item: impl Fn(usize) -> I + Sync,
    dims: [u64; 3],
    buckets: &Buckets,
    cell: impl Fn(&[f32; 3]) -> [u64; 3] + Sync,
) -> Vec<(u64, Acc)> {
    let total = (dims[0] * dims[1] * dims[2]) as usize;
    let lin = |c: &[u64; 3]| ((c[0] * dims[1] + c[1]) * dims[2] + c[2]) as usize;
    // Slot tables hold slot + 1 (0 = empty), so a fresh one is a zeroed allocation.
    let parts: Vec<Vec<(u32, Acc)>> = (0..n.div_ceil(DIRECT_CHUNK))
        .into_par_iter()
        .map_init(
            || vec![0u32; total],
            |table, ch| {
                let mut cells: Vec<(u32, Acc)> = Vec::new();
                for j in ch * DIRECT_CHUNK..((ch + 1) * DIRECT_CHUNK).min(n) {
                    let it = item(j);
                    let p = it.point();
                    let l = lin(&cell(p));
                    let t = &mut table[l];
                    if *t == 0 {
                        cells.push((l as u32, Acc::default()));
                        *t = cells.len() as u32;
                    }
                    cells[*t as usize - 1].1.add(p, it.normal());
                }
                for (l, _) in &cells {
                    table[*l as usize] = 0;
                }
                cells
            },
        )
        .collect();
    let mut table = vec![0u32; total];
    let mut cells: Vec<(u32, Acc)> = Vec::new();
    for part in parts {
        for (l, a) in part {
            let t = &mut table[l as usize];
            if *t == 0 {
                cells.push((l, Acc::default()));
                *t = cells.len() as u32;
            }
            cells[*t as usize - 1].1.merge(&a);
        }
    }
    let coords = |l: u32| {
        let l = u64::from(l);
        [l / (dims[1] * dims[2]), (l / dims[2]) % dims[1], l % dims[2]]
    };
    let mut keyed: Vec<(usize, u64, Acc)> = cells
        .into_iter()
        .map(|(l, a)| {
            let c = coords(l);
            (buckets.of(&c), (c[0] << 42) | (c[1] << 21) | c[2], a)
        })
        .collect();
    keyed.sort_unstable_by_key(|&(b, k, _)| (b, k));
    keyed.into_iter().map(|(_, k, a)| (k, a)).collect()
}

/// Coarse buckets of 2^`shift` voxels a side over the occupied box (at most 2¹⁶ of them):
/// the unit of parallel work, small enough that its voxels fit a direct-indexed table.
struct Buckets {
    shift: u32,
    dims: [u64; 3],
}

/// Widest bucket side (as a power of two) that gets a direct-indexed table (64³ slots).
const MAX_TABLE_SHIFT: u32 = 6;

impl Buckets {
    fn new(voxels: [u64; 3]) -> Self {
        let mut shift = 4;
        let dims = |s: u32| voxels.map(|v| (v >> s) + 1);
        while dims(shift).iter().try_fold(1u64, |a, &d| a.checked_mul(d)).is_none_or(|n| n > 1 << 16) {
            shift += 1;
        }
        Self { shift, dims: dims(shift) }
    }

    fn count(&self) -> usize {
        (self.dims[0] * self.dims[1] * self.dims[2]) as usize
    }

    #[inline]
    fn of(&self, c: &[u64; 3]) -> usize {
        let s = self.shift;
        (((c[0] >> s) * self.dims[1] + (c[1] >> s)) * self.dims[2] + (c[2] >> s)) as usize
    }

    /// Index of voxel `c` inside its bucket's table.
    #[inline]
    fn local(&self, c: &[u64; 3]) -> usize {
        let (s, m) = (self.shift, (1u64 << self.shift) - 1);
        ((((c[0] & m) << (2 * s)) | ((c[1] & m) << s)) | (c[2] & m)) as usize
    }
}

/// A point to be summed into its voxel: the position, and the normal when the cloud has them.
trait VoxelItem: Copy + Send + Sync {
    fn point(&self) -> &[f32; 3];
    fn normal(&self) -> Option<&[f32; 3]>;
}

impl VoxelItem for [f32; 3] {
    fn point(&self) -> &[f32; 3] {
        self
    }
    fn normal(&self) -> Option<&[f32; 3]> {
        None
    }
}

impl VoxelItem for ([f32; 3], [f32; 3]) {
    fn point(&self) -> &[f32; 3] {
        &self.0
    }
    fn normal(&self) -> Option<&[f32; 3]> {
        Some(&self.1)
    }
}

fn accumulate<K, C, P>(
    points: &[[f32; 3]],
    normals: Option<&[[f32; 3]]>,
    min_fraction: f64,
    buckets: &Buckets,
    cell: C,
    pack: P,
) -> PointCloud
where
    K: Hash + Eq + Ord + Copy + Send + Sync,
    C: Fn(&[f32; 3]) -> [u64; 3] + Sync,
    P: Fn([u64; 3]) -> K + Sync,
{
    // Pass 1: each chunk counting-sorted by coarse bucket (a shuffled scan would otherwise
    // hit one random entry of a large map per point). Items carry their normal only when
    // there are normals, so a bare scan sorts 12-byte items.
    fn sort_chunks<I: VoxelItem>(
        n: usize,
        item: impl Fn(usize) -> I + Sync,
        bucket: impl Fn(&[f32; 3]) -> u32 + Sync,
        nb: usize,
    ) -> Vec<Bucketed<I>> {
        const CHUNK: usize = 1 << 16;
        (0..n.div_ceil(CHUNK))
            .into_par_iter()
            .map(|c| {
                let tagged: Vec<(u32, I)> = (c * CHUNK..((c + 1) * CHUNK).min(n))
                    .map(|j| {
                        let it = item(j);
                        (bucket(it.point()), it)
                    })
                    .collect();
                Bucketed::new(&tagged, nb)
            })
            .collect()
    }
    let nb = buckets.count();
    let bucket = |p: &[f32; 3]| buckets.of(&cell(p)) as u32;
    match normals {
        Some(ns) if ns.len() == points.len() => {
            let chunks = sort_chunks(points.len(), |j| (points[j], ns[j]), bucket, nb);
            sum_buckets(&chunks, min_fraction, buckets, &cell, &pack, true)
        }
        _ => {
            let chunks = sort_chunks(points.len(), |j| points[j], bucket, nb);
            sum_buckets(&chunks, min_fraction, buckets, &cell, &pack, false)
        }
    }
}

fn sum_buckets<K, C, P, I: VoxelItem>(
    chunks: &[Bucketed<I>],
    min_fraction: f64,
    buckets: &Buckets,
    cell: &C,
    pack: &P,
    with_normals: bool,
) -> PointCloud
where
    K: Hash + Eq + Ord + Copy + Send + Sync,
    C: Fn(&[f32; 3]) -> [u64; 3] + Sync,
    P: Fn([u64; 3]) -> K + Sync,
{
    let nb = buckets.count();
    // Pass 2: per bucket, its voxels summed over every chunk's share of it, in chunk order
    // (so each voxel's f64 sums are added in a fixed order at any thread count). Voxels are
    // found through a direct-indexed table of the bucket's 2^(3·shift) voxels, reused by the
    // thread and reset entry by entry; a hash map only for huge sparse boxes.
    let table_len = if buckets.shift <= MAX_TABLE_SHIFT { 1usize << (3 * buckets.shift) } else { 0 };
    let per_bucket: Vec<Vec<(K, Acc)>> = (0..nb)
        .into_par_iter()
        .map_init(
            || vec![u32::MAX; table_len],
            |table, b| {
                let mut cells: Vec<(K, Acc)> = Vec::new();
                let mut map: FastMap<K, u32> = FastMap::default();
                let mut touched: Vec<u32> = Vec::new();
                for ch in chunks {
                    for it in ch.bucket(b) {
                        let p = it.point();
                        let c = cell(p);
                        let slot = if table_len > 0 {
                            let l = buckets.local(&c);
                            let t = &mut table[l];
                            if *t == u32::MAX {
                                *t = cells.len() as u32;
                                touched.push(l as u32);
                                cells.push((pack(c), Acc::default()));
                            }
                            *t as usize
                        } else {
                            let next = cells.len() as u32;
                            let t = *map.entry(pack(c)).or_insert(next);
                            if t == next {
                                cells.push((pack(c), Acc::default()));
                            }
                            t as usize
                        };
                        cells[slot].1.add(p, it.normal());
                    }
                }
                for &l in &touched {
                    table[l as usize] = u32::MAX;
                }
                cells.sort_unstable_by_key(|c| c.0);
                cells
            },
        )
        .collect();
    finish(per_bucket.into_iter().flatten().collect(), min_fraction, with_normals)
}

/// Centroids (and renormalised mean normals) of the summed voxels, in their given order,
/// without the sparse ones when `min_fraction` > 0.
fn finish<K>(mut cells: Vec<(K, Acc)>, min_fraction: f64, with_normals: bool) -> PointCloud {
    if min_fraction > 0.0 && !cells.is_empty() {
        // The count of the voxel holding the median *point*: most points lie on the surface,
        // even when isolated outliers occupy most of the voxels.
        let mut counts: Vec<u32> = cells.iter().map(|c| c.1.count).collect();
        counts.sort_unstable();
        let total: u64 = counts.iter().map(|&c| u64::from(c)).sum();
        let mut acc = 0u64;
        let median = counts
            .iter()
            .copied()
            .find(|&c| {
                acc += u64::from(c);
                2 * acc >= total
            })
            .unwrap_or(1);
        // A voxel holding a single point where the median one holds 4 or more is a stray
        // return however small the fraction: at a few points per voxel the fraction's
        // threshold rounds to one, and 1 % of uniform outliers in a dense scan then left a
        // feature point in a third of the voxels.
        let stray = if median >= 4 { 2 } else { 1 };
        let min = ((min_fraction * f64::from(median)).ceil() as u32).max(stray);
        cells.retain(|c| c.1.count >= min);
    }
    let points = cells
        .iter()
        .map(|(_, a)| {
            let n = f64::from(a.count);
            [(a.sum[0] / n) as f32, (a.sum[1] / n) as f32, (a.sum[2] / n) as f32]
        })
        .collect();
    let normals = with_normals.then(|| {
        cells
            .iter()
            .map(|(_, a)| {
                let l = (a.nsum[0].powi(2) + a.nsum[1].powi(2) + a.nsum[2].powi(2)).sqrt();
                if l > 1e-12 {
                    [(a.nsum[0] / l) as f32, (a.nsum[1] / l) as f32, (a.nsum[2] / l) as f32]
                } else {
                    [0.0, 0.0, 1.0]
                }
            })
            .collect()
    });
    PointCloud { points, normals, curvature: None }
}

#[cfg(test)]
mod tests;
