//! The kd-tree: the only module that imports kiddo, so a swap is one file.
//!
//! kiddo reports *squared* Euclidean distances and takes a squared radius; this wrapper
//! speaks plain distances in mm at its interface.

use std::num::NonZero;

use kiddo::immutable::float::kdtree::ImmutableKdTree;
use kiddo::SquaredEuclidean;

/// A static kd-tree over `D`-dimensional `f32` points (3 for clouds, 33 for FPFH), built once
/// and shared read-only by every query (it is `Sync`).
///
/// Indices returned are positions in the slice the tree was built from.
pub struct KdIndex<const D: usize = 3> {
    tree: Option<ImmutableKdTree<f32, u32, D, 32>>,
    len: usize,
}

/// A neighbour found by a query: index into the indexed slice and distance (same units as the
/// points, mm for clouds).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Neighbour {
    /// Index of the point in the indexed slice.
    pub index: usize,
    /// Euclidean distance to the query.
    pub distance: f32,
}

impl<const D: usize> KdIndex<D> {
    /// Builds the tree over `points`. An empty slice gives an index that finds nothing.
    ///
    /// # Performance
    /// O(n log n); about 25 ms for 1.5M 3-D points on one core.
    pub fn new(points: &[[f32; D]]) -> Self {
        let tree = if points.is_empty() { None } else { Some(ImmutableKdTree::new_from_slice(points)) };
        Self { tree, len: points.len() }
    }

    /// Number of indexed points.
    pub fn len(&self) -> usize {
        self.len
    }

    /// True when nothing is indexed.
    pub fn is_empty(&self) -> bool {
        self.len == 0
    }

    /// The nearest indexed point to `q`, or `None` when the index is empty.
    #[inline]
    pub fn nearest(&self, q: &[f32; D]) -> Option<Neighbour> {
        let tree = self.tree.as_ref()?;
        let nn = tree.nearest_one::<SquaredEuclidean>(q);
        Some(Neighbour { index: nn.item as usize, distance: nn.distance.max(0.0).sqrt() })
    }

    /// The nearest indexed point within `radius` of `q`, or `None`. Much cheaper than
    /// [`KdIndex::nearest`] for queries far from the cloud (clutter, wrong poses), because
    /// the search never leaves the radius.
    #[inline]
    pub fn nearest_within(&self, q: &[f32; D], radius: f32) -> Option<Neighbour> {
        let tree = self.tree.as_ref()?;
        let one = NonZero::new(1)?;
        // kiddo takes the squared radius.
        tree.nearest_n_within::<SquaredEuclidean>(q, radius * radius, one, false)
            .into_iter()
            .next()
            .map(|nn| Neighbour { index: nn.item as usize, distance: nn.distance.max(0.0).sqrt() })
    }

    /// [`KdIndex::nearest_within`] for clouds of about `spacing` between points: most queries
    /// lie within a spacing or two of the cloud and are answered by a search of that small
    /// ball (a bounded search visits every point inside its radius, so a wide radius is
    /// slow); only the rest search the full `radius`.
    #[inline]
    pub fn nearest_within_hint(&self, q: &[f32; D], radius: f32, spacing: f32) -> Option<Neighbour> {
        let small = 1.5 * spacing;
        if small < radius {
            if let Some(nb) = self.nearest_within(q, small) {
                // The nearest within the small ball is the nearest overall.
                return Some(nb);
            }
        }
        self.nearest_within(q, radius)
    }

    /// The `k` nearest indexed points to `q`, nearest first (fewer if the index is smaller).
    pub fn knn(&self, q: &[f32; D], k: usize) -> Vec<Neighbour> {
        let (Some(tree), Some(k)) = (self.tree.as_ref(), NonZero::new(k)) else {
            return Vec::new();
        };
        tree.nearest_n::<SquaredEuclidean>(q, k)
            .into_iter()
            .map(|nn| Neighbour { index: nn.item as usize, distance: nn.distance.max(0.0).sqrt() })
            .collect()
    }

    /// Every indexed point within `radius` of `q` (inclusive), in no particular order.
    pub fn radius(&self, q: &[f32; D], radius: f32) -> Vec<Neighbour> {
        let Some(tree) = self.tree.as_ref() else {
            return Vec::new();
        };
        // kiddo's radius queries take the *squared* radius.
        tree.within_unsorted::<SquaredEuclidean>(q, radius * radius)
            .into_iter()
            .map(|nn| Neighbour { index: nn.item as usize, distance: nn.distance.max(0.0).sqrt() })
            .collect()
    }

    /// Like [`KdIndex::radius`] but sorted nearest first and truncated to `max` results.
    pub fn radius_sorted(&self, q: &[f32; D], radius: f32, max: usize) -> Vec<Neighbour> {
        let mut v = self.radius_nearest(q, radius, max);
        v.sort_unstable_by(|a, b| a.distance.total_cmp(&b.distance).then(a.index.cmp(&b.index)));
        v
    }

    /// The (at most) `max` nearest points within `radius`, in no particular (but
    /// deterministic) order: a linear-time selection instead of a sort.
    pub fn radius_nearest(&self, q: &[f32; D], radius: f32, max: usize) -> Vec<Neighbour> {
        let (Some(tree), Some(max)) = (self.tree.as_ref(), NonZero::new(max)) else {
            return Vec::new();
        };
        // kiddo takes the squared radius; a bounded heap keeps the `max` nearest.
        tree.nearest_n_within::<SquaredEuclidean>(q, radius * radius, max, false)
            .into_iter()
            .map(|nn| Neighbour { index: nn.item as usize, distance: nn.distance.max(0.0).sqrt() })
            .collect()
    }
}

/// One point's neighbours as `(index, distance mm)` pairs, from
/// [`NeighbourSearch::radius_lists`].
pub type NeighbourList = Vec<(u32, f32)>;

/// Neighbour queries over an indexed 3-D cloud: implemented by the kd-tree and by the cell
/// grid ([`super::CellGrid`]), so a stage can take whichever suits its radius.
pub trait NeighbourSearch: Sync {
    /// The (at most) `max` nearest points within `radius` (mm) of `q`, in no particular but
    /// deterministic order.
    fn radius_nearest(&self, q: &[f32; 3], radius: f32, max: usize) -> Vec<Neighbour>;
    /// The `k` nearest points to `q`, nearest first.
    fn knn(&self, q: &[f32; 3], k: usize) -> Vec<Neighbour>;
    /// The radius neighbourhood of every point of `points`: entry `i` holds
    /// `radius_nearest(points[i], radius, max)` as `(index, distance mm)` pairs. Indexes
    /// built over `points` itself may answer all the queries at once, faster.
    fn radius_lists(&self, points: &[[f32; 3]], radius: f32, max: usize) -> Vec<NeighbourList> {
        per_point_lists(self, points, radius, max)
    }
}

/// [`NeighbourSearch::radius_lists`] one query at a time, in parallel.
fn per_point_lists(
    index: &(impl NeighbourSearch + ?Sized),
    points: &[[f32; 3]],
    radius: f32,
    max: usize,
) -> Vec<NeighbourList> {
    use rayon::prelude::*;
    points
        .par_iter()
        .map(|p| index.radius_nearest(p, radius, max).iter().map(|nb| (nb.index as u32, nb.distance)).collect())
        .collect()
}

impl NeighbourSearch for KdIndex<3> {
    fn radius_nearest(&self, q: &[f32; 3], radius: f32, max: usize) -> Vec<Neighbour> {
        KdIndex::radius_nearest(self, q, radius, max)
    }
    fn knn(&self, q: &[f32; 3], k: usize) -> Vec<Neighbour> {
        KdIndex::knn(self, q, k)
    }
}

impl NeighbourSearch for super::CellGrid {
    fn radius_nearest(&self, q: &[f32; 3], radius: f32, max: usize) -> Vec<Neighbour> {
        super::CellGrid::radius_nearest(self, q, radius, max)
    }
    fn knn(&self, q: &[f32; 3], k: usize) -> Vec<Neighbour> {
        super::CellGrid::knn(self, q, k)
    }
    fn radius_lists(&self, points: &[[f32; 3]], radius: f32, max: usize) -> Vec<NeighbourList> {
        // The cell-at-a-time join needs the queries to be the indexed points themselves.
        if self.is_built_over(points) {
            super::CellGrid::radius_lists(self, radius, max)
        } else {
            per_point_lists(self, points, radius, max)
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn cloud(n: usize, seed: u64) -> Vec<[f32; 3]> {
        let mut rng = Rng::new(seed);
        (0..n)
            .map(|_| [rng.range(-50.0, 50.0) as f32, rng.range(-50.0, 50.0) as f32, rng.range(-5.0, 5.0) as f32])
            .collect()
    }

    fn brute(points: &[[f32; 3]], q: &[f32; 3]) -> Vec<(usize, f32)> {
        let mut v: Vec<(usize, f32)> = points
            .iter()
            .enumerate()
            .map(|(i, p)| {
                let d = ((p[0] - q[0]).powi(2) + (p[1] - q[1]).powi(2) + (p[2] - q[2]).powi(2)).sqrt();
                (i, d)
            })
            .collect();
        v.sort_by(|a, b| a.1.total_cmp(&b.1));
        v
    }

    #[test]
    fn matches_brute_force() {
        let pts = cloud(3000, 1);
        let idx = KdIndex::new(&pts);
        let queries = cloud(200, 2);
        for q in &queries {
            let truth = brute(&pts, q);
            let nn = idx.nearest(q).unwrap();
            assert!((nn.distance - truth[0].1).abs() < 1e-4);
            match idx.nearest_within(q, 2.0) {
                Some(w) => assert!((w.distance - truth[0].1).abs() < 1e-4 && truth[0].1 <= 2.0),
                None => assert!(truth[0].1 > 2.0),
            }
            let k = idx.knn(q, 10);
            assert_eq!(k.len(), 10);
            for (a, b) in k.iter().zip(&truth) {
                assert!((a.distance - b.1).abs() < 1e-4);
            }
            let r = 6.0;
            let mut got: Vec<usize> = idx.radius(q, r).iter().map(|n| n.index).collect();
            got.sort_unstable();
            let mut want: Vec<usize> = truth.iter().filter(|t| t.1 <= r).map(|t| t.0).collect();
            want.sort_unstable();
            assert_eq!(got, want);
        }
    }

    #[test]
    fn empty_index_finds_nothing() {
        let idx = KdIndex::<3>::new(&[]);
        assert!(idx.nearest(&[0.0; 3]).is_none());
        assert!(idx.knn(&[0.0; 3], 5).is_empty());
        assert!(idx.radius(&[0.0; 3], 5.0).is_empty());
    }

    #[test]
    fn many_duplicates_do_not_break_the_tree() {
        let mut pts = vec![[1.0f32, 2.0, 3.0]; 500];
        pts.push([10.0, 0.0, 0.0]);
        let idx = KdIndex::new(&pts);
        assert_eq!(idx.nearest(&[9.0, 0.0, 0.0]).unwrap().index, 500);
        assert_eq!(idx.radius(&[1.0, 2.0, 3.0], 0.1).len(), 500);
    }
}
