//! SAC-IA exactly as the paper (sec. 3.3, after Rusu et al. 2009), then Levenberg–Marquardt
//! refinement (Fitzgibbon 2003).
//!
//! Each iteration: (1) pick `s` scan points whose pairwise distances exceed `d_min`;
//! (2) for each, take the `k` sample points with the most similar FPFH and choose one at
//! random as its correspondence; (3) fit the rigid transform and score it with the Huber
//! penalty of eq. 6 over the scan's feature-level points. The best-scoring transform is kept.
//! Kept here so the paper's method can be compared with the default (`ransac`); the
//! only liberties taken: the error metric is evaluated on an evenly strided subset of at most
//! `error_points` scan points, and iterations run in parallel with one random stream each
//! (the best by (error, iteration) wins, so the result is thread-count independent).

use nalgebra::{Matrix6, Rotation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;

use crate::math::{to_f32, to_point, Iso3, Pt3};
use crate::rng::Rng;

use super::ransac::evaluate;
use super::{rigid_fit, CoarseResult, RegistrationParams, SampleModel, ScanFeatures};

/// SAC-IA settings (paper sec. 3.3). `None` scales derive from the feature voxel.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SacIaParams {
    /// Samples per iteration, `s` (≥ 3).
    pub samples: usize,
    /// Minimum pairwise distance of the samples, `d_min` (mm). Default: the FPFH radius.
    pub min_sample_distance_mm: Option<f64>,
    /// Candidate correspondences per sample, `k` (the most similar histograms).
    pub k_correspondences: usize,
    /// Huber threshold `t_e` of eq. 6 (mm). Default: 2 voxels.
    pub huber_mm: Option<f64>,
    /// Iterations.
    pub iterations: usize,
    /// Scan points the error metric is evaluated on.
    pub error_points: usize,
    /// Levenberg–Marquardt iterations after SAC-IA.
    pub lm_iterations: usize,
}

impl Default for SacIaParams {
    fn default() -> Self {
        Self {
            samples: 3,
            min_sample_distance_mm: None,
            k_correspondences: 10,
            huber_mm: None,
            iterations: 4000,
            error_points: 500,
            lm_iterations: 30,
        }
    }
}

/// Huber penalty, paper eq. 6: `0.5 e²` for `|e| ≤ t_e`, else `0.5 t_e (2|e| − t_e)`.
#[inline]
pub fn huber(e: f64, te: f64) -> f64 {
    let a = e.abs();
    if a <= te {
        0.5 * e * e
    } else {
        0.5 * te * (2.0 * a - te)
    }
}

/// Runs SAC-IA + LM and reports the result at the feature level.
pub fn coarse_sac_ia(model: &SampleModel, feats: &ScanFeatures, params: &RegistrationParams) -> CoarseResult {
    let sp = params.sac_ia;
    let voxel = model.scales.voxel_mm;
    let d_min2 = sp.min_sample_distance_mm.unwrap_or(model.scales.feature_radius_mm).powi(2);
    let te = sp.huber_mm.unwrap_or(2.0 * voxel);
    let scan = &feats.feature_level.cloud.points;
    let usable: Vec<usize> = (0..scan.len()).filter(|&i| feats.features[i].iter().any(|&x| x != 0.0)).collect();
    // Step 2's similarity lists, computed once for every scan point.
    let similar: Vec<Vec<usize>> = usable
        .par_iter()
        .map(|&i| {
            model
                .feature_index
                .knn(&feats.features[i], sp.k_correspondences.max(1))
                .into_iter()
                .map(|n| n.index)
                .collect()
        })
        .collect();
    let stride = scan.len().div_ceil(sp.error_points.max(1)).max(1);
    let error_set: Vec<Pt3> = scan.iter().step_by(stride).map(to_point).collect();
    let samples = sp.samples.max(3);

    let best = (0..sp.iterations)
        .into_par_iter()
        .filter_map(|it| {
            if usable.len() < samples {
                return None;
            }
            let mut rng = Rng::stream(params.seed ^ 0x5AC1A, it as u64);
            // Step 1: s samples with pairwise distance > d_min.
            let mut chosen: Vec<usize> = Vec::with_capacity(samples);
            let mut tries = 0;
            while chosen.len() < samples && tries < 100 * samples {
                tries += 1;
                let u = rng.below(usable.len());
                let p = to_point(&scan[usable[u]]);
                if chosen.iter().all(|&c| (to_point(&scan[usable[c]]) - p).norm_squared() > d_min2) {
                    chosen.push(u);
                }
            }
            if chosen.len() < samples {
                return None;
            }
            // Step 2: a random pick among the k most similar histograms.
            let pairs: Vec<(Pt3, Pt3, f64)> = chosen
                .iter()
                .filter_map(|&u| {
                    let list = &similar[u];
                    let j = *list.get(rng.below(list.len().max(1)))?;
                    Some((to_point(&scan[usable[u]]), to_point(&model.feature_level.cloud.points[j]), 1.0))
                })
                .collect();
            // Step 3: transform and Huber error metric (eq. 6).
            let sample_from_scan = rigid_fit(pairs.into_iter())?;
            let err: f64 = error_set
                .iter()
                .map(|q| {
                    let p = sample_from_scan * q;
                    model
                        .feature_level
                        .grid
                        .nearest(&to_f32(&p))
                        .map_or(0.5 * te * te, |nb| huber(f64::from(nb.distance), te))
                })
                .sum();
            Some((err, it, sample_from_scan))
        })
        .min_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));

    let start = best.map_or(Iso3::identity(), |b| b.2);
    let refined = levenberg_marquardt(model, scan, start, te, sp.lm_iterations);
    let mut r = evaluate(model, feats, refined.inverse());
    r.iterations = sp.iterations;
    r.correspondences = usable.len();
    r
}

/// Levenberg–Marquardt on Σ Huber(‖T qᵢ − sᵢ‖) with `sᵢ` the nearest sample point, re-found
/// every iteration (Fitzgibbon's LM-ICP); returns the refined `sample_from_scan`.
fn levenberg_marquardt(model: &SampleModel, scan: &[[f32; 3]], start: Iso3, te: f64, iterations: usize) -> Iso3 {
    let mut t = start;
    let mut lambda = 1e-3;
    let cost = |t: &Iso3| -> f64 {
        scan.par_chunks(1024)
            .map(|c| {
                c.iter()
                    .map(|q| {
                        let p = t * to_point(q);
                        model
                            .feature_level
                            .grid
                            .nearest(&to_f32(&p))
                            .map_or(0.0, |nb| huber(f64::from(nb.distance), te))
                    })
                    .sum::<f64>()
            })
            .collect::<Vec<f64>>()
            .iter()
            .sum()
    };
    let mut current = cost(&t);
    for _ in 0..iterations {
        // IRLS normal equations of the Huber cost at the current nearest points.
        let parts: Vec<(Matrix6<f64>, Vector6<f64>)> = scan
            .par_chunks(1024)
            .map(|c| {
                let mut h = Matrix6::zeros();
                let mut g = Vector6::zeros();
                for q in c {
                    let p = t * to_point(q);
                    let Some(nb) = model.feature_level.grid.nearest(&to_f32(&p)) else { continue };
                    let r = p - to_point(&model.feature_level.cloud.points[nb.index]);
                    let e = r.norm();
                    let w = if e <= te { 1.0 } else { te / e };
                    // d(p)/d(ω, t) = [−[p]×, I]
                    let px = p.coords.cross_matrix();
                    for k in 0..3 {
                        let row = Vector6::new(
                            -px[(k, 0)],
                            -px[(k, 1)],
                            -px[(k, 2)],
                            f64::from(u8::from(k == 0)),
                            f64::from(u8::from(k == 1)),
                            f64::from(u8::from(k == 2)),
                        );
                        h += row * row.transpose() * w;
                        g += row * (w * r[k]);
                    }
                }
                (h, g)
            })
            .collect();
        let (mut h, mut g) = (Matrix6::zeros(), Vector6::zeros());
        for (a, b) in parts {
            h += a;
            g += b;
        }
        let mut improved = false;
        for _ in 0..8 {
            let mut damped = h;
            for k in 0..6 {
                damped[(k, k)] *= 1.0 + lambda;
            }
            let Some(chol) = damped.cholesky() else { break };
            let x = chol.solve(&(-g));
            let omega = Vector3::new(x[0], x[1], x[2]);
            let delta =
                Iso3::from_parts(Vector3::new(x[3], x[4], x[5]).into(), UnitQuaternion::from(Rotation3::new(omega)));
            let cand = delta * t;
            let c = cost(&cand);
            if c < current {
                t = cand;
                current = c;
                lambda = (lambda * 0.3).max(1e-9);
                improved = true;
                if x.norm() < 1e-9 {
                    return t;
                }
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    t
}

#[cfg(test)]
mod tests {
    use super::huber;

    #[test]
    fn huber_is_eq_6() {
        assert_eq!(huber(0.5, 1.0), 0.125);
        assert_eq!(huber(-0.5, 1.0), 0.125);
        assert_eq!(huber(3.0, 1.0), 0.5 * (6.0 - 1.0));
        // continuous at the threshold
        assert!((huber(1.0 - 1e-12, 1.0) - huber(1.0 + 1e-12, 1.0)).abs() < 1e-9);
    }
}
