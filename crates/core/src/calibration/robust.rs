//! The robust fit of the iterative method: a Cauchy M-estimator on each observation's
//! residual distance (iteratively reweighted, scale from the residuals' median), then the
//! observations beyond `k` robust sigmas are dropped — never so many that a parameter
//! becomes unidentifiable — and the inliers are fitted by least squares with the prior
//! (the MAP estimate of the error model, paper eq. 16–17, under Gaussian noise).

use nalgebra::DMatrix;

use super::params::{distances, evaluate, Layout, State};
use super::solve::{identifiability, solve, too_few, CalibrateOptions, Fit, Prior};
use super::{CalibrationError, Observation};
use crate::robot::RobotModel;

/// An observation left out of the final fit as a gross error.
#[derive(Debug, Clone, PartialEq)]
pub struct DroppedObservation {
    /// Index in the request.
    pub index: usize,
    /// The observation's label.
    pub label: String,
    /// Its residual distance under the robust fit, mm.
    pub residual_mm: f64,
    /// The same in robust per-axis sigmas of the fit.
    pub sigmas: f64,
}

/// Reweighting rounds of the M-estimator (each a warm Levenberg–Marquardt run).
const ROUNDS: usize = 4;
/// Cauchy constant in per-axis sigmas: the one-dimensional 95 %-efficiency constant 2.385
/// scaled by √3, since the weight acts on a 3D residual distance.
const CAUCHY_C: f64 = 4.13;
/// Median of the χ distribution with 3 degrees of freedom: a 3D residual distance of
/// per-axis sigma σ has median 1.538 σ.
const CHI3_MEDIAN: f64 = 1.5382;
/// Beyond this share of flagged observations the model, not the readings, is wrong: nothing
/// is dropped and the operator is told.
const MAX_DROPPED_SHARE: f64 = 0.25;

/// The robust per-axis sigma of a set of residual distances, mm.
pub(crate) fn robust_sigma(d: &[f64]) -> f64 {
    let mut v = d.to_vec();
    v.sort_by(f64::total_cmp);
    let med = if v.is_empty() { 0.0 } else { v[v.len() / 2] };
    (med / CHI3_MEDIAN).max(1e-9)
}

/// The per-axis residual sigma of a least-squares fit: residual sum of squares over the
/// degrees of freedom, mm.
fn ls_sigma(state: &State, layout: &Layout, obs: &[Observation], q: &[Vec<f64>], parameters: usize) -> f64 {
    let (r, _) = evaluate(state, layout, obs, q, false);
    let dof = r.len().saturating_sub(parameters).max(1);
    (r.norm_squared() / dof as f64).sqrt().max(1e-9)
}

/// The iterative method's fit: least squares from `start`, the M-estimator and the drop of
/// gross observations when `opts.robust`, then the final fit on the inliers with the prior
/// when `opts.prior`. Returns the fit and the solver iterations spent.
#[allow(clippy::too_many_arguments)]
pub(crate) fn fit(
    start: &State,
    layout: &Layout,
    kept: &[usize],
    obs: &[Observation],
    q: &[Vec<f64>],
    j0: &DMatrix<f64>,
    model: &RobotModel,
    prior: &Prior,
    opts: &CalibrateOptions,
    warnings: &mut Vec<String>,
) -> Result<(Fit, usize), CalibrationError> {
    let n = obs.len();
    let (mut state, mut iterations) = solve(start.clone(), layout, kept, obs, q, opts, None, None)?;
    let mut inliers: Vec<usize> = (0..n).collect();
    let mut dropped = Vec::new();
    let mut sigma = ls_sigma(&state, layout, obs, q, kept.len());
    if opts.robust {
        let mut d = distances(&evaluate(&state, layout, obs, q, false).0);
        for _ in 0..ROUNDS {
            let s = robust_sigma(&d);
            let w: Vec<f64> = d.iter().map(|x| 1.0 / (1.0 + (x / (CAUCHY_C * s)).powi(2))).collect();
            let scaled = opts.prior.then(|| prior.scaled(s));
            let (st, it) = solve(state, layout, kept, obs, q, opts, Some(&w), scaled.as_ref())?;
            state = st;
            iterations += it;
            d = distances(&evaluate(&state, layout, obs, q, false).0);
        }
        let s = robust_sigma(&d);
        sigma = s;
        let mut flagged: Vec<usize> = (0..n).filter(|&i| d[i] > opts.outlier_k * s).collect();
        flagged.sort_by(|&a, &b| d[b].total_cmp(&d[a]).then(a.cmp(&b)));
        if flagged.len() as f64 > MAX_DROPPED_SHARE * n as f64 {
            warnings.push(format!(
                "{} of {n} observations lie beyond {}σ ({s:.3} mm per axis) of the robust fit: too many to be \
                 gross readings, so none was dropped; check the robot model, the joint order and the tracker frame",
                flagged.len(),
                opts.outlier_k
            ));
        } else {
            for i in flagged {
                let trial: Vec<usize> = inliers.iter().copied().filter(|&k| k != i).collect();
                let label = &obs[i].label;
                if too_few(trial.len(), kept.len()).is_err() {
                    warnings.push(format!(
                        "observation {i} ({label}) is {:.3} mm off ({:.0}σ) but was kept: without it too few \
                         observations remain for the parameters",
                        d[i],
                        d[i] / s
                    ));
                    continue;
                }
                let rows: Vec<usize> = trial.iter().flat_map(|&k| 3 * k..3 * k + 3).collect();
                let sub = j0.select_rows(rows.iter());
                let id = identifiability(&sub, layout, model, opts.rank_tolerance);
                if id.kept != kept {
                    let lost: Vec<String> =
                        kept.iter().filter(|c| !id.kept.contains(c)).map(|&c| layout.name(c)).collect();
                    warnings.push(format!(
                        "observation {i} ({label}) is {:.3} mm off ({:.0}σ) but was kept: without it {} could \
                         not be determined; repeat it or add observations near it",
                        d[i],
                        d[i] / s,
                        if lost.is_empty() { "the estimated set would change".to_string() } else { lost.join(", ") }
                    ));
                    continue;
                }
                inliers = trial;
                dropped.push(DroppedObservation {
                    index: i,
                    label: label.clone(),
                    residual_mm: d[i],
                    sigmas: d[i] / s,
                });
            }
        }
        dropped.sort_by_key(|x| x.index);
    }
    let in_obs: Vec<Observation> = inliers.iter().map(|&i| obs[i].clone()).collect();
    let in_q: Vec<Vec<f64>> = inliers.iter().map(|&i| q[i].clone()).collect();
    let mut scaled = None;
    // The final fit: least squares on the inliers (with the prior scaled to their noise,
    // re-estimated once from the fit's own residuals).
    let rounds = if opts.prior { 2 } else { 1 };
    for _ in 0..rounds {
        scaled = opts.prior.then(|| prior.scaled(sigma));
        let (st, it) = solve(state, layout, kept, &in_obs, &in_q, opts, None, scaled.as_ref())?;
        state = st;
        iterations += it;
        sigma = ls_sigma(&state, layout, &in_obs, &in_q, kept.len());
    }
    Ok((Fit { state, inliers, dropped, prior: scaled }, iterations))
}
