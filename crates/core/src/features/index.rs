//! Nearest-neighbour search in FPFH space.
//!
//! A kd-tree in 33 dimensions degenerates to a brute-force scan (measured: ~65 µs a query
//! over 11 600 FPFH, no faster than a linear pass). FPFH of one part occupy a low-dimensional
//! subspace, so we index their projection onto the leading principal components (12 of 33,
//! holding nearly all the variance), fetch `CANDIDATES` neighbours there, and rank those by
//! the exact 33-bin distance. The answer is exact whenever the true neighbour is among the
//! candidates (almost always); the cost is a 12-D kd-tree query, ~10× cheaper.

use nalgebra::{DMatrix, SymmetricEigen};

use super::{Fpfh, FPFH_BINS};
use crate::cloud::{KdIndex, Neighbour};

const DIMS: usize = 12;
const CANDIDATES: usize = 16;

/// Projection of FPFH onto the leading principal components of a reference set (the
/// sample's): distances between projections approximate the full 33-bin distances while
/// costing half as much to compare.
#[derive(Debug, Clone)]
pub struct FeatureProjection {
    mean: [f32; FPFH_BINS],
    basis: [[f32; FPFH_BINS]; PROJECTED_DIMS],
    /// Fraction of the reference set's variance the projection keeps.
    pub kept_variance: f64,
}

/// Dimensions kept by [`FeatureProjection`].
pub const PROJECTED_DIMS: usize = 16;

impl FeatureProjection {
    /// The principal axes of `features`.
    pub fn fit(features: &[Fpfh]) -> Self {
        let (mean, eig_values, eig_vectors) = principal_axes(features);
        let mut basis = [[0f32; FPFH_BINS]; PROJECTED_DIMS];
        for (row, v) in basis.iter_mut().zip(&eig_vectors) {
            *row = *v;
        }
        let total: f64 = eig_values.iter().sum();
        let kept: f64 = eig_values.iter().take(PROJECTED_DIMS).sum();
        Self { mean, basis, kept_variance: if total > 0.0 { kept / total } else { 1.0 } }
    }

    /// `f` in the projected space.
    pub fn project(&self, f: &Fpfh) -> [f32; PROJECTED_DIMS] {
        let mut out = [0f32; PROJECTED_DIMS];
        for (o, row) in out.iter_mut().zip(&self.basis) {
            *o = row.iter().zip(f.iter().zip(&self.mean)).map(|(b, (x, m))| b * (x - m)).sum();
        }
        out
    }
}

/// Mean, eigenvalues (descending) and the matching eigenvectors of the covariance of
/// `features`.
fn principal_axes(features: &[Fpfh]) -> ([f32; FPFH_BINS], Vec<f64>, Vec<[f32; FPFH_BINS]>) {
    let n = features.len().max(1) as f64;
    let mut mean = [0f64; FPFH_BINS];
    for f in features {
        for (m, x) in mean.iter_mut().zip(f) {
            *m += f64::from(*x) / n;
        }
    }
    let mut cov = DMatrix::<f64>::zeros(FPFH_BINS, FPFH_BINS);
    for f in features {
        let d: Vec<f64> = (0..FPFH_BINS).map(|k| f64::from(f[k]) - mean[k]).collect();
        for a in 0..FPFH_BINS {
            for b in a..FPFH_BINS {
                cov[(a, b)] += d[a] * d[b];
            }
        }
    }
    for a in 0..FPFH_BINS {
        for b in 0..a {
            cov[(a, b)] = cov[(b, a)];
        }
    }
    let eig = SymmetricEigen::new(cov);
    let mut order: Vec<usize> = (0..FPFH_BINS).collect();
    order.sort_by(|&a, &b| eig.eigenvalues[b].total_cmp(&eig.eigenvalues[a]));
    let values = order.iter().map(|&c| eig.eigenvalues[c].max(0.0)).collect();
    let vectors = order.iter().map(|&c| std::array::from_fn(|k| eig.eigenvectors[(k, c)] as f32)).collect();
    (mean.map(|m| m as f32), values, vectors)
}

/// A search structure over a set of FPFH descriptors.
pub struct FeatureIndex {
    features: Vec<Fpfh>,
    mean: [f32; FPFH_BINS],
    basis: [[f32; FPFH_BINS]; DIMS],
    tree: KdIndex<DIMS>,
}

impl FeatureIndex {
    /// Indexes `features` (copied).
    pub fn new(features: &[Fpfh]) -> Self {
        let (mean, _, vectors) = principal_axes(features);
        let mut basis = [[0f32; FPFH_BINS]; DIMS];
        for (row, v) in basis.iter_mut().zip(&vectors) {
            *row = *v;
        }
        let mut me = Self { features: features.to_vec(), mean, basis, tree: KdIndex::new(&[]) };
        let projected: Vec<[f32; DIMS]> = features.iter().map(|f| me.project(f)).collect();
        me.tree = KdIndex::new(&projected);
        me
    }

    fn project(&self, f: &Fpfh) -> [f32; DIMS] {
        let mut out = [0f32; DIMS];
        for (o, row) in out.iter_mut().zip(&self.basis) {
            *o = row.iter().zip(f.iter().zip(&self.mean)).map(|(b, (x, m))| b * (x - m)).sum();
        }
        out
    }

    /// Number of indexed descriptors.
    pub fn len(&self) -> usize {
        self.features.len()
    }

    /// True when empty.
    pub fn is_empty(&self) -> bool {
        self.features.is_empty()
    }

    /// The `k` nearest descriptors to `f` by exact L2 distance among the candidates, nearest
    /// first.
    pub fn knn(&self, f: &Fpfh, k: usize) -> Vec<Neighbour> {
        let mut cands: Vec<Neighbour> = self
            .tree
            .knn(&self.project(f), CANDIDATES.max(k))
            .into_iter()
            .map(|nb| {
                let g = &self.features[nb.index];
                let d2: f32 = f.iter().zip(g).map(|(a, b)| (a - b) * (a - b)).sum();
                Neighbour { index: nb.index, distance: d2.sqrt() }
            })
            .collect();
        cands.sort_by(|a, b| a.distance.total_cmp(&b.distance).then(a.index.cmp(&b.index)));
        cands.truncate(k);
        cands
    }

    /// The nearest descriptor to `f` (see [`FeatureIndex::knn`]).
    pub fn nearest(&self, f: &Fpfh) -> Option<Neighbour> {
        self.knn(f, 1).into_iter().next()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn agrees_with_brute_force_on_structured_descriptors() {
        // Descriptors mixing a few prototypes (as FPFH of one part do), plus noise.
        let mut rng = Rng::new(9);
        let protos: Vec<Fpfh> = (0..6).map(|_| std::array::from_fn(|_| rng.range(0.0, 30.0) as f32)).collect();
        let make = |rng: &mut Rng| -> Fpfh {
            let w: Vec<f64> = (0..6).map(|_| rng.uniform()).collect();
            std::array::from_fn(|k| {
                (0..6).map(|p| w[p] as f32 * protos[p][k]).sum::<f32>() + rng.range(0.0, 0.5) as f32
            })
        };
        let data: Vec<Fpfh> = (0..3000).map(|_| make(&mut rng)).collect();
        let index = FeatureIndex::new(&data);
        let mut agree = 0;
        for _ in 0..300 {
            let q = make(&mut rng);
            let brute = (0..data.len())
                .min_by(|&a, &b| {
                    let da: f32 = q.iter().zip(&data[a]).map(|(x, y)| (x - y) * (x - y)).sum();
                    let db: f32 = q.iter().zip(&data[b]).map(|(x, y)| (x - y) * (x - y)).sum();
                    da.total_cmp(&db)
                })
                .unwrap();
            if index.nearest(&q).map(|n| n.index) == Some(brute) {
                agree += 1;
            }
        }
        assert!(agree >= 290, "{agree} of 300 agree with brute force");
    }
}
