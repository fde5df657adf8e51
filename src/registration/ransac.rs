//! The default coarse registration: mutual FPFH correspondences, RANSAC over them with
//! pairwise edge-length prerejection, confidence-based early stop, a refit over all
//! inliers, and verification of the best hypotheses by geometric fitness.
//!
//! Better than the paper's SAC-IA in the ways our PCL rebuild showed it must be:
//! hypotheses are scored on the correspondence set (O(matches), not O(points) kd-tree
//! queries), most are rejected before any scoring, and the result is a pure function of the
//! seed: iteration `i` draws from its own stream `Rng::stream(seed, i)` and batches are
//! reduced in iteration order, so 1 or 2 threads give the same transform.

use rayon::prelude::*;

use crate::math::{to_f32, to_point, Iso3, Pt3};
use crate::rng::Rng;

use super::{rigid_fit, CoarseResult, RegistrationParams, SampleModel, ScanFeatures};

/// A putative match: `(sample coarse index, scan coarse index)`.
pub type Match = (usize, usize);

/// Nearest-neighbour matches in FPFH space from every scan point to the sample, kept only
/// when mutual (the sample point's nearest scan feature is the same point). Falls back to
/// the one-way matches when fewer than 30 are mutual. Points with an empty histogram match
/// nothing.
pub fn feature_matches(model: &SampleModel, feats: &ScanFeatures) -> Vec<Match> {
    let one_way: Vec<Option<Match>> = feats
        .features
        .par_iter()
        .enumerate()
        .map(|(i, f)| {
            if f.iter().all(|&x| x == 0.0) {
                return None;
            }
            model.feature_index.nearest(f).map(|nb| (nb.index, i))
        })
        .collect();
    let mutual: Vec<Match> = one_way
        .par_iter()
        .filter_map(|m| {
            let (j, i) = (*m)?;
            let back = feats.feature_index.nearest(&model.features[j])?;
            (back.index == i).then_some((j, i))
        })
        .collect();
    if mutual.len() >= 30 {
        mutual
    } else {
        one_way.into_iter().flatten().collect()
    }
}

struct Hypothesis {
    inliers: usize,
    iteration: usize,
    scan_from_sample: Iso3,
}

fn count_inliers(t: &Iso3, pairs: &[(Pt3, Pt3)], eps2: f64) -> usize {
    pairs.iter().filter(|(s, q)| (t * s - q).norm_squared() <= eps2).count()
}

/// Runs the default coarse registration. Never fails: with no usable matches it returns the
/// identity with zero fitness, which the quality gate then refuses.
pub fn coarse_ransac(model: &SampleModel, feats: &ScanFeatures, params: &RegistrationParams) -> CoarseResult {
    let matches = feature_matches(model, feats);
    let pairs: Vec<(Pt3, Pt3)> = matches
        .iter()
        .map(|&(j, i)| (to_point(&model.coarse.cloud.points[j]), to_point(&feats.coarse.cloud.points[i])))
        .collect();
    let voxel = model.scales.voxel_mm;
    let eps = 1.5 * voxel;
    let eps2 = eps * eps;
    let min_edge2 = (3.0 * voxel).powi(2);
    const EDGE_SIMILARITY: f64 = 0.9;
    const BATCH: usize = 512;
    const KEEP: usize = 6;

    let mut best: Vec<Hypothesis> = Vec::new();
    let mut needed = params.max_iterations;
    let mut drawn = 0;
    if pairs.len() >= 3 {
        while drawn < needed.min(params.max_iterations) {
            let end = (drawn + BATCH).min(params.max_iterations);
            let batch: Vec<Hypothesis> = (drawn..end)
                .into_par_iter()
                .filter_map(|it| {
                    let mut rng = Rng::stream(params.seed, it as u64);
                    let a = rng.below(pairs.len());
                    let b = rng.below(pairs.len());
                    let c = rng.below(pairs.len());
                    if a == b || b == c || a == c {
                        return None;
                    }
                    let tri = [pairs[a], pairs[b], pairs[c]];
                    // Prerejection: a rigid motion preserves every edge length.
                    for (x, y) in [(0, 1), (1, 2), (0, 2)] {
                        let ds = (tri[x].0 - tri[y].0).norm_squared();
                        let dq = (tri[x].1 - tri[y].1).norm_squared();
                        if ds < min_edge2 || dq < min_edge2 {
                            return None;
                        }
                        let ratio = (ds.min(dq) / ds.max(dq)).sqrt();
                        if ratio < EDGE_SIMILARITY {
                            return None;
                        }
                    }
                    let t = rigid_fit(tri.iter().map(|(s, q)| (*s, *q, 1.0)))?;
                    let inliers = count_inliers(&t, &pairs, eps2);
                    (inliers >= 3).then_some(Hypothesis { inliers, iteration: it, scan_from_sample: t })
                })
                .collect();
            drawn = end;
            best.extend(batch);
            best.sort_by(|x, y| y.inliers.cmp(&x.inliers).then(x.iteration.cmp(&y.iteration)));
            best.truncate(KEEP * 4);
            if let Some(top) = best.first() {
                let w = top.inliers as f64 / pairs.len() as f64;
                let p_good = w.powi(3);
                if p_good > 0.0 && p_good < 1.0 {
                    needed = ((1.0 - params.confidence).ln() / (1.0 - p_good).ln()).ceil() as usize;
                    needed = needed.max(2 * BATCH);
                } else if p_good >= 1.0 {
                    needed = drawn;
                }
            }
        }
    }

    // Refit each of the strongest distinct hypotheses on its inliers and verify it
    // geometrically on the feature-level clouds.
    let mut distinct: Vec<Hypothesis> = Vec::new();
    for h in best {
        let dup = distinct.iter().any(|d| {
            let delta = d.scan_from_sample.inverse() * h.scan_from_sample;
            delta.translation.vector.norm() < voxel && delta.rotation.angle() < 0.05
        });
        if !dup {
            distinct.push(h);
        }
        if distinct.len() == KEEP {
            break;
        }
    }
    let candidates: Vec<(CoarseResult, usize)> = distinct
        .into_par_iter()
        .map(|h| {
            let mut t = h.scan_from_sample;
            for _ in 0..3 {
                let inl = pairs.iter().filter(|(s, q)| (t * s - q).norm_squared() <= eps2).map(|(s, q)| (*s, *q, 1.0));
                match rigid_fit(inl) {
                    Some(r) => t = r,
                    None => break,
                }
            }
            let mut res = evaluate(model, feats, t);
            res.correspondences = pairs.len();
            res.inliers = count_inliers(&t, &pairs, eps2);
            (res, h.iteration)
        })
        .collect();
    let chosen = candidates.into_iter().max_by(|(a, ia), (b, ib)| {
        a.fitness
            .total_cmp(&b.fitness)
            .then(a.inliers.cmp(&b.inliers))
            .then(ib.cmp(ia))
    });
    match chosen {
        Some((mut r, _)) => {
            r.iterations = drawn;
            r
        }
        None => {
            let mut r = evaluate(model, feats, Iso3::identity());
            r.correspondences = pairs.len();
            r.iterations = drawn;
            r
        }
    }
}

/// Geometric fitness and RMSE of `scan_from_sample` at the feature level: the fraction of
/// scan feature-level points with a sample feature-level point within 1.5 voxels.
pub fn evaluate(model: &SampleModel, feats: &ScanFeatures, scan_from_sample: Iso3) -> CoarseResult {
    let inv = scan_from_sample.inverse();
    let d_max = (1.5 * model.scales.voxel_mm) as f32;
    let pts = &feats.coarse.cloud.points;
    let parts: Vec<(usize, f64)> = pts
        .par_chunks(1024)
        .map(|c| {
            let mut n = 0;
            let mut s = 0.0;
            for q in c {
                let p = to_f32(&inv.transform_point(&to_point(q)));
                if let Some(nb) = model.coarse.index.nearest(&p) {
                    if nb.distance <= d_max {
                        n += 1;
                        s += f64::from(nb.distance).powi(2);
                    }
                }
            }
            (n, s)
        })
        .collect();
    let (n, s) = parts.iter().fold((0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    CoarseResult {
        scan_from_sample,
        correspondences: 0,
        inliers: 0,
        iterations: 0,
        fitness: if pts.is_empty() { 0.0 } else { n as f64 / pts.len() as f64 },
        rmse_mm: if n > 0 { (s / n as f64).sqrt() } else { f64::INFINITY },
    }
}
