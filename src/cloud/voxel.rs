//! Voxel-grid downsampling (paper eq. 2): every occupied voxel is replaced by the centroid
//! of its points.
//!
//! Occupied voxels live in a hash map keyed by packed integer voxel coordinates (no dense
//! grid, so a 0.1 mm voxel over a 2 m part is ~20 000 cells per axis and costs nothing until
//! occupied). Keys are 64-bit (21 bits per axis) when the extent allows, 128-bit otherwise,
//! so nothing overflows. Points are accumulated in f64 per thread chunk, the chunk maps are
//! merged, and the output is sorted by key, so the result is identical at any thread count.

use std::hash::Hash;

use rayon::prelude::*;

use super::hash::FastMap;
use super::PointCloud;

#[derive(Clone, Copy, Default)]
struct Acc {
    sum: [f64; 3],
    nsum: [f64; 3],
    count: u32,
}

/// Downsamples `cloud` to one centroid per occupied voxel of edge `voxel_mm` (paper eq. 2).
///
/// Normals, when present, are averaged per voxel and renormalised (a sample that carries
/// normals keeps them); curvature is dropped. Output order is by voxel key (deterministic).
/// A non-positive or non-finite `voxel_mm`, or an empty cloud, returns a copy of the input.
///
/// # Performance
/// One hash insert per point, parallel over fixed chunks: 1.5M points → ~15k voxels in
/// ~10 ms on 2 cores (see BENCHMARKS.md).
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
    let (lo, hi) = super::bounds_of(points)?;
    if !(voxel_mm.is_finite() && voxel_mm > 0.0) {
        return None;
    }
    let inv = 1.0 / voxel_mm;
    let origin = [f64::from(lo[0]), f64::from(lo[1]), f64::from(lo[2])];
    let cells = (0..3).map(|k| ((f64::from(hi[k]) - origin[k]) * inv).floor() as u64 + 1).max().unwrap_or(1);
    let cell = move |p: &[f32; 3]| -> [u64; 3] {
        // Offsets from the lower corner are ≥ 0, so truncation is the floor (and `as`
        // saturates a rounding-negative value to 0) without a libm call per axis.
        let c = |k: usize| ((f64::from(p[k]) - origin[k]) * inv) as u64;
        [c(0), c(1), c(2)]
    };
    Some(if cells < (1 << 21) {
        accumulate(points, normals, min_fraction, |p| {
            let c = cell(p);
            (c[0] << 42) | (c[1] << 21) | c[2]
        })
    } else {
        accumulate(points, normals, min_fraction, |p| {
            let c = cell(p);
            (u128::from(c[0]) << 84) | (u128::from(c[1]) << 42) | u128::from(c[2])
        })
    })
}

#[inline]
fn merge_into(a: &mut Acc, v: &Acc) {
    a.count += v.count;
    for j in 0..3 {
        a.sum[j] += v.sum[j];
        a.nsum[j] += v.nsum[j];
    }
}

fn accumulate<K, F>(points: &[[f32; 3]], normals: Option<&[[f32; 3]]>, min_fraction: f64, key: F) -> PointCloud
where
    K: Hash + Eq + Ord + Copy + Send + Sync,
    F: Fn(&[f32; 3]) -> K + Sync,
{
    const CHUNK: usize = 1 << 18;
    let maps: Vec<FastMap<K, Acc>> = points
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, pts)| {
            let mut map: FastMap<K, Acc> = FastMap::default();
            map.reserve(pts.len() / 16);
            // Scanners emit points in scan-line order, so consecutive points mostly share a
            // voxel: sum a run locally and touch the map once per run, not once per point.
            let mut run_key: Option<K> = None;
            let mut a = Acc::default();
            for (i, p) in pts.iter().enumerate() {
                let k = key(p);
                if run_key != Some(k) {
                    if let Some(rk) = run_key {
                        merge_into(map.entry(rk).or_default(), &a);
                    }
                    run_key = Some(k);
                    a = Acc::default();
                }
                a.count += 1;
                for (acc, v) in a.sum.iter_mut().zip(p) {
                    *acc += f64::from(*v);
                }
                if let Some(n) = normals.and_then(|ns| ns.get(c * CHUNK + i)) {
                    for (acc, v) in a.nsum.iter_mut().zip(n) {
                        *acc += f64::from(*v);
                    }
                }
            }
            if let Some(rk) = run_key {
                merge_into(map.entry(rk).or_default(), &a);
            }
            map
        })
        .collect();
    // Merge in chunk order; f64 sums of a voxel are then added in a fixed order.
    let mut iter = maps.into_iter();
    let mut total = iter.next().unwrap_or_default();
    for m in iter {
        for (k, v) in m {
            merge_into(total.entry(k).or_default(), &v);
        }
    }
    let mut cells: Vec<(K, Acc)> = total.into_iter().collect();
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
        let min = (min_fraction * f64::from(median)).ceil() as u32;
        cells.retain(|c| c.1.count >= min);
    }
    cells.par_sort_unstable_by_key(|c| c.0);
    let points = cells
        .iter()
        .map(|(_, a)| {
            let n = f64::from(a.count);
            [(a.sum[0] / n) as f32, (a.sum[1] / n) as f32, (a.sum[2] / n) as f32]
        })
        .collect();
    let normals = normals.map(|_| {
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
mod tests {
    use super::*;

    #[test]
    fn centroids_by_hand() {
        // two points in voxel (0,0,0), one in voxel (1,0,0) at 1 mm voxels.
        let cloud = PointCloud::from_points(vec![[0.1, 0.2, 0.3], [0.3, 0.4, 0.5], [1.5, 0.5, 0.5]]);
        let out = voxel_downsample(&cloud, 1.0);
        assert_eq!(out.len(), 2);
        let a = out.points[0];
        assert!((a[0] - 0.2).abs() < 1e-6 && (a[1] - 0.3).abs() < 1e-6 && (a[2] - 0.4).abs() < 1e-6);
        assert_eq!(out.points[1], [1.5, 0.5, 0.5]);
    }

    #[test]
    fn fine_voxels_over_a_large_part_do_not_overflow() {
        // 0.1 mm voxels over 2 m: 20 000 cells per axis; 0.0001 mm forces the 128-bit key.
        let cloud =
            PointCloud::from_points(vec![[-1000.0, -1000.0, 0.0], [1000.0, 1000.0, 1.0], [1000.0, 1000.0, 1.0]]);
        assert_eq!(voxel_downsample(&cloud, 0.1).len(), 2);
        assert_eq!(voxel_downsample(&cloud, 1e-4).len(), 2);
    }

    #[test]
    fn deterministic_and_thread_independent() {
        let mut rng = crate::rng::Rng::new(7);
        let pts: Vec<[f32; 3]> = (0..200_000)
            .map(|_| [rng.range(0.0, 100.0) as f32, rng.range(0.0, 50.0) as f32, rng.range(0.0, 1.0) as f32])
            .collect();
        let cloud = PointCloud::from_points(pts);
        let a = voxel_downsample(&cloud, 1.0);
        let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let b = pool.install(|| voxel_downsample(&cloud, 1.0));
        assert_eq!(a, b);
        assert_eq!(a.len(), 100 * 50);
    }

    #[test]
    fn sparse_voxels_are_dropped() {
        // a dense 10 × 10 patch (100 points per 1 mm voxel) and two isolated outliers
        let mut pts = Vec::new();
        for i in 0..100 {
            for j in 0..100 {
                pts.push([i as f32 * 0.1, j as f32 * 0.1, 0.0]);
            }
        }
        pts.push([50.0, 50.0, 50.0]);
        pts.push([-30.0, 5.0, 9.0]);
        assert_eq!(voxel_downsample_points(&pts, 1.0).len(), 102);
        assert_eq!(voxel_downsample_dense(&pts, 1.0, 0.1).len(), 100);
    }

    #[test]
    fn normals_are_averaged() {
        let cloud =
            PointCloud::with_normals(vec![[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]], vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
        let out = voxel_downsample(&cloud, 1.0);
        let n = out.normals.unwrap()[0];
        assert!((n[0] - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6 && n[2] == 0.0);
    }
}
