//! What a calibration predicts and how to improve it: the parameter covariance of the fit
//! (eq. 16–17 linearised at the solution, with the prior) propagated to the position error
//! over the working volume, the least-determined parameter combinations in words, and a
//! G-optimal choice of additional sphere poses.
//!
//! The working volume is a grid over the joint ranges the cell works in (joints 1..mount;
//! later joints do not move the scanner) — given, or else the span of the observations'
//! readings, each range cut into equal bins and sampled at their centres — with the
//! scanner looking at a sphere where the observations saw it (their mean scanner-frame
//! center). A new observation's prediction error there is Gaussian with covariance
//! `J Σ Jᵀ + σ̂² I`: the parameters' share and the sensors' noise (per-axis `σ̂` of the fit).

use nalgebra::{DMatrix, Matrix3};
use rayon::prelude::*;

use super::params::{evaluate, Layout, State};
use super::solve::Information;
use super::Observation;
use crate::math::{Iso3, Pt3, Vec3};
use crate::robot::{base_from_mount, JointParams, RobotModel};

/// The position error a calibration predicts for new observations over the working volume.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Prediction {
    /// Mean over the grid of the expected error distance, mm.
    pub mean_mm: f64,
    /// The median of the largest error among as many new observations as the fit had,
    /// spread uniformly over the grid, mm: what the worst of a held-out set of the
    /// experiment's size reaches.
    pub max_mm: f64,
    /// The same two with exact parameters (the sensors' noise alone), mm.
    pub floor_mean_mm: f64,
    /// See [`Prediction::floor_mean_mm`].
    pub floor_max_mm: f64,
    /// Largest RMS position error the parameters' uncertainty alone causes, mm.
    pub parameter_max_mm: f64,
    /// Joint configurations in the grid.
    pub grid_points: usize,
}

/// A parameter combination the observations determine poorly.
#[derive(Debug, Clone, PartialEq)]
pub struct WeakDirection {
    /// Its singular value over the largest, of the unit-scaled Jacobian (1 = as well
    /// determined as the best; 0 = not at all).
    pub ratio: f64,
    /// The parameters it moves, largest share first, with their unit-scaled coefficients.
    pub terms: Vec<(String, f64)>,
    /// In words, e.g. `joint2.d_theta_deg against joint1.d_beta_deg`.
    pub description: String,
    /// Largest RMS position error over the working volume its uncertainty causes, mm.
    pub effect_mm: f64,
}

/// A pose to add to the experiment: where to put the sphere and where to drive the robot.
#[derive(Debug, Clone, PartialEq)]
pub struct SuggestedPose {
    /// Joint readings to drive to, degrees, joint 1 first.
    pub joints_deg: Vec<f64>,
    /// Where to place the sphere, base (tracker) frame, mm.
    pub sphere_base: Pt3,
    /// Where the scanner will then see it, scanner frame, mm.
    pub center_scanner: Pt3,
    /// The predicted max error once this pose and the ones before it are added, mm: as
    /// [`Prediction::max_mm`], for a held-out set as large as the experiment before the
    /// additions, so it compares with the fit's own prediction.
    pub predicted_max_mm: f64,
}

/// Mean of the χ distribution with 3 degrees of freedom over `√3`: `E‖e‖ = 0.921 √tr S` for
/// an isotropic 3D Gaussian error of covariance `S`.
const MEAN_OVER_RMS: f64 = 0.9213;
/// Most grid configurations of the working volume.
const GRID_MAX: usize = 1296;

/// The working volume: grid configurations (radians, every joint) and the scanner-frame
/// point. `None` without observations.
struct Volume {
    configs: Vec<Vec<f64>>,
    point: Pt3,
    /// Observations of the fit: the size of the held-out set the max is predicted for.
    observations: usize,
}

impl Volume {
    /// The grid over `working` (degrees per joint, joints 1..mount) or, without it, over the
    /// span of the observations' readings: the centres of equal bins per joint.
    fn new(layout: &Layout, q: &[Vec<f64>], obs: &[Observation], working: Option<&[[f64; 2]]>) -> Option<Self> {
        let first = q.first()?;
        let joints = first.len();
        let m = layout.joints.min(joints);
        let levels = ((GRID_MAX as f64).powf(1.0 / m as f64).floor() as usize).max(2);
        let mut axes: Vec<Vec<f64>> = Vec::with_capacity(joints);
        for k in 0..joints {
            let mut v: Vec<f64> = q.iter().map(|c| c[k]).collect();
            v.sort_by(f64::total_cmp);
            if k < m {
                let (lo, hi) = match working.and_then(|w| w.get(k)) {
                    Some([a, b]) => (a.to_radians(), b.to_radians()),
                    None => (v[0], v[v.len() - 1]),
                };
                axes.push((0..levels).map(|i| lo + (hi - lo) * (i as f64 + 0.5) / levels as f64).collect());
            } else {
                axes.push(vec![v[v.len() / 2]]);
            }
        }
        let mut configs = vec![Vec::with_capacity(joints)];
        for axis in &axes {
            configs = configs
                .into_iter()
                .flat_map(|c: Vec<f64>| {
                    axis.iter().map(move |&a| {
                        let mut c = c.clone();
                        c.push(a);
                        c
                    })
                })
                .collect();
        }
        let n = obs.len() as f64;
        let point = Pt3::from(obs.iter().map(|o| o.center_scanner.coords).sum::<Vec3>() / n);
        Some(Self { configs, point, observations: obs.len() })
    }
}

/// The unit-scaled 3 × kept Jacobians of the predicted base-frame position at `configs`,
/// the scanner seeing `point`.
fn jacobians(
    state: &State,
    layout: &Layout,
    kept: &[usize],
    scale: &[f64],
    configs: &[Vec<f64>],
    point: &Pt3,
) -> Vec<DMatrix<f64>> {
    let probe: Vec<Observation> = configs
        .iter()
        .map(|_| Observation {
            joints_deg: Vec::new(),
            center_scanner: *point,
            center_base: Pt3::origin(),
            label: String::new(),
        })
        .collect();
    let Some(j) = evaluate(state, layout, &probe, configs, true).1 else { return Vec::new() };
    (0..configs.len()).map(|g| DMatrix::from_fn(3, kept.len(), |r, c| j[(3 * g + r, kept[c])] / scale[c])).collect()
}

/// A finished fit as the design functions read it: the solution, its parameter layout and
/// estimated columns, the observations it was fitted on (with their joint readings in
/// radians) and its information.
pub(crate) struct Fitted<'a> {
    /// The solution.
    pub state: &'a State,
    /// The parameter columns.
    pub layout: &'a Layout,
    /// The estimated columns.
    pub kept: &'a [usize],
    /// The observations of the fit.
    pub obs: &'a [Observation],
    /// Their joint readings, radians.
    pub q: &'a [Vec<f64>],
    /// The Jacobian of the fit's observations at the solution (all columns).
    pub jacobian: &'a DMatrix<f64>,
    /// The fit's information.
    pub info: &'a Information,
}

/// The working volume with the unit-scaled Jacobians of its grid configurations at the fit.
pub(crate) struct Grid {
    vol: Volume,
    jg: Vec<DMatrix<f64>>,
}

impl Grid {
    /// The grid of the fit over `working` (or the observations' span).
    pub fn new(f: &Fitted, working: Option<&[[f64; 2]]>) -> Option<Self> {
        let vol = Volume::new(f.layout, f.q, f.obs, working)?;
        let jg = jacobians(f.state, f.layout, f.kept, &f.info.scale, &vol.configs, &vol.point);
        (!jg.is_empty()).then_some(Self { vol, jg })
    }
}

/// `tr(J N⁻¹ Jᵀ)` for every grid Jacobian, `None` when `normal` is singular.
fn traces(normal: &DMatrix<f64>, jg: &[DMatrix<f64>]) -> Option<Vec<f64>> {
    let chol = normal.clone().cholesky()?;
    Some(jg.iter().map(|j| chol.solve(&j.transpose()).component_mul(&j.transpose()).sum()).collect())
}

/// Mean and max of the predicted error from the parameters' share `σ̂² · trace` per grid
/// point and the noise, for a held-out set of `n` observations (see [`Prediction::max_mm`]).
fn summarize(tr: &[f64], sigma: f64, n: usize) -> (f64, f64) {
    let noise = 3.0 * sigma * sigma;
    let rms: Vec<f64> = tr.iter().map(|t| (sigma * sigma * t + noise).sqrt()).collect();
    let mean = MEAN_OVER_RMS * rms.iter().sum::<f64>() / rms.len().max(1) as f64;
    (mean, median_of_max(&rms, n.max(1)))
}

/// The median of the largest of `n` error distances, each drawn at a grid point chosen
/// uniformly, where the error at grid point `g` is an isotropic 3D Gaussian of RMS
/// `rms[g]`: the `x` with `(mean_g F(x / s_g))ⁿ = ½`, `F` the χ₃ distribution function and
/// `s_g = rms[g] / √3` the per-axis σ. Bisection, to 1e-6 of the answer.
///
/// The parameters' share of the error is taken as isotropic too, where a weak design makes
/// it nearly one-dimensional (a 1-D error's tail is longer: its 99th percentile is 2.58 ×
/// its RMS against 1.94 × in 3-D); on such designs the prediction leans low where that
/// share dominates. On the paper's design the noise dominates and it is within 24 % of the
/// measured held-out max.
fn median_of_max(rms: &[f64], n: usize) -> f64 {
    let top = rms.iter().copied().fold(0.0, f64::max);
    if rms.is_empty() || top <= 0.0 {
        return 0.0;
    }
    // The per-draw probability the median of the max leaves below it.
    let target = 0.5f64.powf(1.0 / n as f64);
    let cdf = |x: f64| rms.iter().map(|&r| chi3_cdf(x * 3f64.sqrt() / r.max(1e-300))).sum::<f64>() / rms.len() as f64;
    let (mut lo, mut hi) = (0.0, 10.0 * top);
    while hi - lo > 1e-6 * hi {
        let mid = 0.5 * (lo + hi);
        if cdf(mid) < target {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

/// The χ distribution function with 3 degrees of freedom: `P(‖z‖ ≤ r)` for a standard
/// normal `z` in 3D, `erf(r/√2) − √(2/π) r e^{−r²/2}`.
fn chi3_cdf(r: f64) -> f64 {
    if r <= 0.0 {
        return 0.0;
    }
    (erf(r / std::f64::consts::SQRT_2) - (2.0 / std::f64::consts::PI).sqrt() * r * (-0.5 * r * r).exp()).clamp(0.0, 1.0)
}

/// The error function, Abramowitz & Stegun 7.1.26 (absolute error under 1.5e-7), `x ≥ 0`.
fn erf(x: f64) -> f64 {
    let t = 1.0 / (1.0 + 0.327_591_1 * x);
    let poly =
        t * (0.254_829_592 + t * (-0.284_496_736 + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
    1.0 - poly * (-x * x).exp()
}

/// The predicted error over the working volume of the fit with information `info`.
pub(crate) fn predict(grid: &Grid, info: &Information) -> Option<Prediction> {
    let tr = traces(&info.normal, &grid.jg)?;
    let n = grid.vol.observations;
    let (mean_mm, max_mm) = summarize(&tr, info.sigma_mm, n);
    // The noise alone is the same at every grid point: one point stands for all.
    let (floor_mean_mm, floor_max_mm) = summarize(&[0.0], info.sigma_mm, n);
    let parameter_max_mm = info.sigma_mm * tr.iter().copied().fold(0.0, f64::max).sqrt();
    Some(Prediction { mean_mm, max_mm, floor_mean_mm, floor_max_mm, parameter_max_mm, grid_points: tr.len() })
}

/// How many weakest directions are reported.
const WEAK_REPORTED: usize = 2;
/// A parameter takes part in a direction when its coefficient is at least this.
const WEAK_TERM: f64 = 0.25;

/// The weakest parameter combinations of the fit: the right singular vectors of the
/// unit-scaled data Jacobian with the smallest singular values, each with what its
/// posterior uncertainty does to positions over the working volume.
pub(crate) fn weak_directions(f: &Fitted, grid: &Grid) -> Vec<WeakDirection> {
    let Fitted { layout, kept, jacobian: j, info, .. } = *f;
    let js = DMatrix::from_fn(j.nrows(), kept.len(), |r, c| j[(r, kept[c])] / info.scale[c]);
    let svd = js.svd(false, true);
    let Some(vt) = svd.v_t else { return Vec::new() };
    let sv = &svd.singular_values;
    let smax = sv.max();
    let Some(inv) = info.normal.clone().try_inverse() else { return Vec::new() };
    let mut order: Vec<usize> = (0..sv.len()).collect();
    order.sort_by(|&a, &b| sv[a].total_cmp(&sv[b]));
    order
        .into_iter()
        .take(WEAK_REPORTED)
        .map(|i| {
            let v = vt.row(i).transpose();
            let mut terms: Vec<(String, f64)> = v
                .iter()
                .zip(kept)
                .filter(|(c, _)| c.abs() >= WEAK_TERM)
                .map(|(c, &col)| (layout.name(col), *c))
                .collect();
            terms.sort_by(|a, b| b.1.abs().total_cmp(&a.1.abs()));
            terms.truncate(4);
            let names: Vec<&str> = terms.iter().map(|t| t.0.as_str()).collect();
            let description = match names.as_slice() {
                [] => "a spread combination of parameters".to_string(),
                [one] => format!("{one} alone"),
                [first, rest @ ..] => format!("{first} against {}", rest.join(" and ")),
            };
            let sd = info.sigma_mm * (v.transpose() * &inv * &v)[(0, 0)].max(0.0).sqrt();
            let effect_mm = grid.jg.iter().map(|g| (g * &v).norm() * sd).fold(0.0, f64::max);
            WeakDirection { ratio: if smax > 0.0 { sv[i] / smax } else { 0.0 }, terms, description, effect_mm }
        })
        .collect()
}

/// A predicted max beyond this multiple of the noise's own is worth a warning.
const WARN_MAX_RATIO: f64 = 1.5;

/// So is a predicted mean beyond this multiple of the noise's own: the fit then adds a tenth
/// to every position the cell works at, on average.
const WARN_MEAN_RATIO: f64 = 1.1;

/// Warnings about what the prediction shows.
pub(crate) fn warn(
    predicted: Option<&Prediction>,
    weak: &[WeakDirection],
    cross_validation: Option<&super::ResidualStats>,
    warnings: &mut Vec<String>,
) {
    let Some(p) = predicted else { return };
    let why = weak.first().map_or(String::new(), |w| {
        format!(
            "; the weakest direction, {} (singular value {:.1e} of the largest), alone accounts for up to {:.3} mm",
            w.description, w.ratio, w.effect_mm
        )
    });
    // The max first: it is what a cell's worst part sees.
    let beyond =
        [("max", p.max_mm, p.floor_max_mm, WARN_MAX_RATIO), ("mean", p.mean_mm, p.floor_mean_mm, WARN_MEAN_RATIO)]
            .into_iter()
            .find(|&(_, value, floor, ratio)| value > ratio * floor);
    if let Some((kind, value, floor, _)) = beyond {
        warnings.push(format!(
            "predicted {kind} error over the working volume {value:.3} mm, {:.2} × what the sensors' noise alone \
             gives ({floor:.3} mm){why}: add the suggested poses (or observations at other sphere positions and \
             orientations) and calibrate again",
            value / floor,
        ));
    }
    if let Some(cv) = cross_validation {
        if cv.max_mm > 2.0 * p.max_mm {
            warnings.push(format!(
                "the leave-one-position-out max {:.3} mm is {:.1} × the predicted max {:.3} mm: some sphere \
                 position is explained worse than the noise allows; look at the residuals of its observations",
                cv.max_mm,
                cv.max_mm / p.max_mm,
                p.max_mm
            ));
        }
    }
}

/// Joint readings (degrees, every joint) that bring the scanner of the chain `params`,
/// `⁴ₛT = hand_eye` and base correction `base` to see base-frame point `p` at scanner-frame
/// `target`: Gauss–Newton with minimum-norm steps over joints 1..mount from `seed` (radians,
/// joints 1..mount), the later joints held at `tail_deg`. `None` when it does not converge
/// or a joint leaves the model's limits.
#[allow(clippy::too_many_arguments)]
pub fn reach(
    params: &[JointParams],
    hand_eye: &Iso3,
    base: &Iso3,
    model: &RobotModel,
    tail_deg: &[f64],
    p: &Pt3,
    target: &Pt3,
    seed: &[f64],
) -> Option<Vec<f64>> {
    let m = params.len();
    if m < 3 || seed.len() != m {
        return None;
    }
    let f = |q: &[f64]| -> Vec3 {
        let t = base * base_from_mount(params, q) * hand_eye;
        (t.inverse() * p) - target
    };
    let mut q = seed.to_vec();
    for _ in 0..60 {
        let r = f(&q);
        if r.norm() < 1e-10 {
            break;
        }
        // Central differences per joint, then the minimum-norm step of `r + Jᵀδ = 0`.
        let mut cols = Vec::with_capacity(m);
        for k in 0..m {
            let h = 1e-7;
            let mut qp = q.clone();
            qp[k] += h;
            let mut qm = q.clone();
            qm[k] -= h;
            cols.push((f(&qp) - f(&qm)) / (2.0 * h));
        }
        let gram = Matrix3::from_fn(|a, b| cols.iter().map(|c| c[a] * c[b]).sum());
        let x = gram.try_inverse()? * (-r);
        let delta: Vec<f64> = cols.iter().map(|c| c.dot(&x)).collect();
        let step = delta.iter().map(|d| d * d).sum::<f64>().sqrt();
        let s = if step > 0.3 { 0.3 / step } else { 1.0 };
        for (qk, d) in q.iter_mut().zip(&delta) {
            *qk += d * s;
        }
    }
    if f(&q).norm() > 1e-8 {
        return None;
    }
    let mut out: Vec<f64> = q.iter().map(|v| v.to_degrees()).collect();
    out.extend_from_slice(tail_deg);
    for (v, j) in out.iter_mut().zip(&model.joints) {
        // Bring angles into (−180°, 180°].
        *v = (*v + 180.0).rem_euclid(360.0) - 180.0 + 0.0;
        if let Some([lo, hi]) = j.limits_deg {
            if *v < lo || *v > hi {
                return None;
            }
        }
    }
    Some(out)
}

/// Sphere positions per axis of the candidate grid (over the box the tracker centers span).
const POSITION_LEVELS: usize = 3;
/// Angles of the mount joint tried at every position, over its limits.
const ROLL_LEVELS: usize = 8;
/// Observations whose readings seed the inverse kinematics of a candidate.
const SEEDS: usize = 3;

/// A reachable candidate pose.
struct Candidate {
    joints_deg: Vec<f64>,
    sphere: Pt3,
}

/// Candidate poses: sphere positions on a grid over the box the observations' tracker
/// centers span, each with the mount joint at angles spread over its limits, reached by the
/// current calibration's inverse kinematics with the sphere where the scanner saw it.
fn candidates(model: &RobotModel, state: &State, obs: &[Observation], q: &[Vec<f64>], point: &Pt3) -> Vec<Candidate> {
    let m = state.mdh.len();
    let joints = model.joints.len();
    let (mut lo, mut hi) = (Vec3::repeat(f64::INFINITY), Vec3::repeat(f64::NEG_INFINITY));
    for o in obs {
        lo = lo.inf(&o.center_base.coords);
        hi = hi.sup(&o.center_base.coords);
    }
    let tail: Vec<f64> = (m..joints)
        .map(|k| {
            let mut v: Vec<f64> = obs.iter().map(|o| o.joints_deg[k]).collect();
            v.sort_by(f64::total_cmp);
            v[v.len() / 2]
        })
        .collect();
    let [roll_lo, roll_hi] = model.joints[m - 1].limits_deg.unwrap_or([-180.0, 180.0]);
    let level = |a: f64, b: f64, i: usize| a + (b - a) * i as f64 / (POSITION_LEVELS - 1) as f64;
    let mut spots = Vec::new();
    for (ix, iy, iz) in (0..POSITION_LEVELS)
        .flat_map(|x| (0..POSITION_LEVELS).flat_map(move |y| (0..POSITION_LEVELS).map(move |z| (x, y, z))))
    {
        let p = Pt3::new(level(lo.x, hi.x, ix), level(lo.y, hi.y, iy), level(lo.z, hi.z, iz));
        for k in 0..ROLL_LEVELS {
            let roll = roll_lo + (roll_hi - roll_lo) * (k as f64 + 0.5) / ROLL_LEVELS as f64;
            spots.push((p, roll.to_radians()));
        }
    }
    spots
        .into_par_iter()
        .filter_map(|(p, roll)| {
            let mut near: Vec<usize> = (0..obs.len()).collect();
            near.sort_by(|&a, &b| {
                (obs[a].center_base - p).norm().total_cmp(&(obs[b].center_base - p).norm()).then(a.cmp(&b))
            });
            near.into_iter().take(SEEDS).find_map(|i| {
                let mut seed: Vec<f64> = q[i][..m].to_vec();
                seed[m - 1] = roll;
                let joints_deg =
                    reach(&state.mdh, &state.mount_from_scanner, &state.base, model, &tail, &p, point, &seed)?;
                Some(Candidate { joints_deg, sphere: p })
            })
        })
        .collect()
}

/// Suggests `count` poses that most reduce the parameters' share of the worst error over the
/// working volume (G-optimal design, greedy over the candidate set: each pick minimises the
/// largest parameter-induced error variance over the grid, by a rank-3 update of the fit's
/// information); each pose reports the predicted max it leads to.
pub(crate) fn suggest(
    model: &RobotModel,
    f: &Fitted,
    grid: &Grid,
    count: usize,
    warnings: &mut Vec<String>,
) -> Vec<SuggestedPose> {
    let Fitted { state, layout, kept, obs, q, info, .. } = *f;
    let (vol, jg) = (&grid.vol, &grid.jg);
    if layout.joints < 3 {
        warnings.push("no poses suggested: the scanner rides on fewer than three joints".into());
        return Vec::new();
    }
    let cands = candidates(model, state, obs, q, &vol.point);
    if cands.is_empty() {
        warnings.push("no poses suggested: no candidate pose is reachable within the joint limits".into());
        return Vec::new();
    }
    let cfg: Vec<Vec<f64>> = cands.iter().map(|c| c.joints_deg.iter().map(|v| v.to_radians()).collect()).collect();
    let jc = jacobians(state, layout, kept, &info.scale, &cfg, &vol.point);
    let mut normal = info.normal.clone();
    let mut taken = vec![false; cands.len()];
    let mut out = Vec::new();
    // The grid's Jacobians stacked (3 rows per configuration): one product per candidate
    // instead of one small matrix per grid point.
    let k = kept.len();
    let j_stack = DMatrix::from_fn(3 * jg.len(), k, |r, c| jg[r / 3][(r % 3, c)]);
    for _ in 0..count.min(cands.len()) {
        let Some(inv) = normal.clone().try_inverse() else { break };
        let g = &j_stack * &inv;
        // tr(J N⁻¹ Jᵀ) per grid point: the sum of the products of its three rows of G and J.
        let prod = g.component_mul(&j_stack);
        let base: Vec<f64> = (0..jg.len()).map(|p| prod.rows(3 * p, 3).sum()).collect();
        // Woodbury: tr(J (N + CᵀC)⁻¹ Jᵀ) = tr(J N⁻¹ Jᵀ) − tr(B (I + C N⁻¹ Cᵀ)⁻¹ Bᵀ), B = J N⁻¹ Cᵀ.
        let worst: Vec<f64> = jc
            .par_iter()
            .enumerate()
            .map(|(i, c)| {
                if taken[i] {
                    return f64::INFINITY;
                }
                let ct = c.transpose();
                let inner = Matrix3::identity() + to3(&(c * &inv * &ct));
                let Some(inner_inv) = inner.try_inverse() else { return f64::INFINITY };
                let b_all = &g * &ct;
                base.iter()
                    .enumerate()
                    .map(|(p, b)| {
                        let bm: Matrix3<f64> = b_all.fixed_view::<3, 3>(3 * p, 0).into_owned();
                        b - (bm * inner_inv * bm.transpose()).trace()
                    })
                    .fold(0.0, f64::max)
            })
            .collect();
        let Some(best) =
            (0..worst.len()).filter(|&i| worst[i].is_finite()).min_by(|&a, &b| worst[a].total_cmp(&worst[b]))
        else {
            break;
        };
        taken[best] = true;
        normal += jc[best].transpose() * &jc[best];
        let tr = traces(&normal, jg).unwrap_or_default();
        let (_, predicted_max_mm) = summarize(&tr, info.sigma_mm, vol.observations);
        out.push(SuggestedPose {
            joints_deg: cands[best].joints_deg.clone(),
            sphere_base: cands[best].sphere,
            center_scanner: vol.point,
            predicted_max_mm,
        });
    }
    out
}

/// A 3 × 3 dynamic matrix as a fixed one.
fn to3(m: &DMatrix<f64>) -> Matrix3<f64> {
    Matrix3::from_fn(|r, c| m[(r, c)])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn chi3_distribution_function_at_known_quantiles() {
        // Median 1.5382, 99th percentile 3.3682 of χ₃.
        assert!((chi3_cdf(1.538_2) - 0.5).abs() < 1e-4);
        assert!((chi3_cdf(3.368_2) - 0.99).abs() < 1e-4);
        assert_eq!(chi3_cdf(0.0), 0.0);
    }

    #[test]
    fn the_median_of_the_max_grows_with_the_set_and_follows_the_worst_points() {
        let s = 0.02; // per-axis σ, mm
        let rms = s * 3f64.sqrt();
        // One draw: the χ₃ median.
        assert!((median_of_max(&[rms], 1) / s - 1.538_2).abs() < 1e-3);
        // n draws at one point: the quantile 0.5^(1/n); for n = 69 that is the 99th percentile.
        assert!((median_of_max(&[rms], 69) / s - 3.368_2).abs() < 2e-3);
        // Half the volume twice as noisy: between the two uniform answers, nearer the worse.
        let mixed = median_of_max(&[rms, 2.0 * rms], 60);
        let (low, high) = (median_of_max(&[rms], 60), median_of_max(&[2.0 * rms], 60));
        assert!(mixed > 0.85 * high && mixed < high && mixed > low, "{low} {mixed} {high}");
    }
}
