//! Point clouds and the geometry that works directly on them.
//!
//! - [`PointCloud`]: flat, cache-friendly `f32` storage (one `Vec<[f32; 3]>` per attribute).
//! - [`KdIndex`]: the kd-tree (the only module that imports kiddo).
//! - [`CellGrid`]: a hashed cell grid, for fixed-radius queries of a few point spacings.
//! - [`voxel_downsample`]: voxel-grid centroids (paper eq. 2).
//! - [`estimate_normals`]: PCA normals with curvature, oriented toward a viewpoint.
//! - [`plane`]: the largest plane of a cloud (seeded RANSAC), widths and diameters.
//! - [`organized`]: the sensor's pixel grid of an organized capture, grid normals, mixed pixels.
//! - [`mixed`]: mixed pixels of an unorganized cloud, from the rays alone.

mod grid;
mod hash;
mod knn;
pub mod mixed;
mod normals;
pub mod organized;
pub mod plane;
mod voxel;

pub use grid::CellGrid;
pub(crate) use hash::FastMap;
pub use knn::{KdIndex, Neighbour, NeighbourList, NeighbourSearch};
pub use normals::{estimate_normals, orient_toward, Neighbourhood, NormalParams};
pub use voxel::{voxel_downsample, voxel_downsample_dense, voxel_downsample_points};

/// Axis-aligned bounds `(min, max)` of `points`, or `None` when empty.
pub fn bounds_of(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    let first = *points.first()?;
    Some(points.iter().fold((first, first), |(mut lo, mut hi), p| {
        for k in 0..3 {
            lo[k] = lo[k].min(p[k]);
            hi[k] = hi[k].max(p[k]);
        }
        (lo, hi)
    }))
}

/// Items counting-sorted by bucket, stable: bucket `b` holds `items[offsets[b]..offsets[b + 1]]`
/// in their original order. The voxel grid and the difference cloud sort each fixed chunk of
/// a (possibly shuffled) scan this way, so a later pass can work one spatial bucket at a time
/// with everything it touches in cache.
pub(crate) struct Bucketed<T> {
    offsets: Vec<u32>,
    items: Vec<T>,
}

impl<T: Copy> Bucketed<T> {
    /// Sorts `(bucket, item)` pairs into `buckets` buckets (every bucket below `buckets`).
    pub(crate) fn new(tagged: &[(u32, T)], buckets: usize) -> Self {
        let mut offsets = vec![0u32; buckets + 1];
        for t in tagged {
            offsets[t.0 as usize + 1] += 1;
        }
        for b in 0..buckets {
            offsets[b + 1] += offsets[b];
        }
        let mut fill = offsets.clone();
        let mut items = Vec::with_capacity(tagged.len());
        // Every slot is written exactly once below; start from copies of the first item.
        if let Some(&(_, first)) = tagged.first() {
            items.resize(tagged.len(), first);
        }
        for &(b, item) in tagged {
            let at = &mut fill[b as usize];
            items[*at as usize] = item;
            *at += 1;
        }
        Self { offsets, items }
    }

    /// The items of bucket `b`.
    pub(crate) fn bucket(&self, b: usize) -> &[T] {
        &self.items[self.offsets[b] as usize..self.offsets[b + 1] as usize]
    }
}

/// [`bounds_of`] computed in parallel (for large clouds).
pub(crate) fn par_bounds_of(points: &[[f32; 3]]) -> Option<([f32; 3], [f32; 3])> {
    use rayon::prelude::*;
    points.par_chunks(1 << 16).filter_map(bounds_of).reduce_with(|(alo, ahi), (blo, bhi)| {
        ([0, 1, 2].map(|k| alo[k].min(blo[k])), [0, 1, 2].map(|k| ahi[k].max(bhi[k])))
    })
}

/// A point cloud in millimetres, stored as flat arrays of `f32` triples.
///
/// `normals` and `curvature`, when present, have exactly `points.len()` entries.
/// Normals are unit vectors oriented toward the viewpoint (docs/DESIGN.md conventions).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct PointCloud {
    /// Point positions (mm).
    pub points: Vec<[f32; 3]>,
    /// Unit normals, one per point, if known.
    pub normals: Option<Vec<[f32; 3]>>,
    /// Surface variation λ₀ / (λ₀ + λ₁ + λ₂) from the PCA of each neighbourhood, if computed.
    pub curvature: Option<Vec<f32>>,
}

impl PointCloud {
    /// A cloud of positions only.
    pub fn from_points(points: Vec<[f32; 3]>) -> Self {
        Self { points, normals: None, curvature: None }
    }

    /// A cloud with positions and normals (same length; checked in debug builds).
    pub fn with_normals(points: Vec<[f32; 3]>, normals: Vec<[f32; 3]>) -> Self {
        debug_assert_eq!(points.len(), normals.len());
        Self { points, normals: Some(normals), curvature: None }
    }

    /// Number of points.
    pub fn len(&self) -> usize {
        self.points.len()
    }

    /// True when the cloud has no points.
    pub fn is_empty(&self) -> bool {
        self.points.is_empty()
    }

    /// Axis-aligned bounds `(min, max)` in mm, or `None` for an empty cloud.
    pub fn bounds(&self) -> Option<([f32; 3], [f32; 3])> {
        bounds_of(&self.points)
    }

    /// Length of the bounding-box diagonal (mm); 0 for an empty cloud.
    pub fn diagonal(&self) -> f64 {
        self.bounds().map_or(0.0, |(lo, hi)| {
            let d: f64 = (0..3).map(|k| f64::from(hi[k] - lo[k]).powi(2)).sum();
            d.sqrt()
        })
    }

    /// The cloud with every point (and normal) moved by `iso` (a `b_from_a` transform).
    pub fn transformed(&self, iso: &crate::math::Iso3) -> Self {
        let points =
            self.points.iter().map(|p| crate::math::to_f32(&iso.transform_point(&crate::math::to_point(p)))).collect();
        let normals = self.normals.as_ref().map(|ns| {
            ns.iter()
                .map(|n| {
                    let v = iso.rotation * crate::math::to_vec(n);
                    [v.x as f32, v.y as f32, v.z as f32]
                })
                .collect()
        });
        Self { points, normals, curvature: self.curvature.clone() }
    }

    /// The cloud without its isolated points: those with fewer than `min_neighbours` other
    /// points within `radius_mm`. On a voxel grid a surface point has about π (r / voxel)²
    /// neighbours, an edge point half that; a stray return or a uniform outlier, alone in
    /// its voxel, has none — and, left in, it becomes a feature point with a meaningless
    /// normal that also pollutes the FPFH of every surface point within reach.
    pub fn without_isolated(&self, radius_mm: f64, min_neighbours: usize) -> Self {
        use rayon::prelude::*;
        if self.is_empty() || radius_mm.is_nan() || radius_mm <= 0.0 {
            return self.clone();
        }
        let grid = CellGrid::new(&self.points, radius_mm);
        let r = radius_mm as f32;
        let keep: Vec<usize> = (0..self.len())
            .into_par_iter()
            .filter(|&i| grid.radius_nearest(&self.points[i], r, min_neighbours + 1).len() > min_neighbours)
            .collect();
        if keep.len() == self.len() {
            return self.clone();
        }
        self.select(&keep)
    }

    /// The sub-cloud at `indices` (normals and curvature carried along).
    pub fn select(&self, indices: &[usize]) -> Self {
        Self {
            points: indices.iter().map(|&i| self.points[i]).collect(),
            normals: self.normals.as_ref().map(|n| indices.iter().map(|&i| n[i]).collect()),
            curvature: self.curvature.as_ref().map(|c| indices.iter().map(|&i| c[i]).collect()),
        }
    }
}
