//! Accurate calibration (paper sec. 3.7 step 1–2): identifiability analysis of the detection
//! error model, the paper's single truncated-SVD step (eq. 18), and the default iterated
//! Levenberg–Marquardt on the full nonlinear kinematics, with per-observation weights and
//! the deviation prior as extra residual rows (the robust MAP fit of `robust.rs`).

use nalgebra::{DMatrix, DVector};
use rayon::prelude::*;

use super::design::{self, Prediction, SuggestedPose, WeakDirection};
use super::params::{distances, evaluate, joints_rad, Layout, State};
use super::robust::{self, DroppedObservation};
use super::{
    coarse, Calibration, CalibrationError, Divergence, FixedParameter, Identifiability, MdhDeviation, Observation,
    ParameterEstimate, ResidualStats,
};
use crate::math::{Iso3, Pt3};
use crate::robot::kinematics::{BETA, PER_JOINT};
use crate::robot::{nominal_params, JointParams, RobotModel};

/// Which solver turns the error model into parameters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Method {
    /// The error model iterated to convergence on the full kinematics (LM over the
    /// identifiable set). The default.
    #[default]
    Iterative,
    /// The paper: one linear step of eq. 17 from the coarse start, solved by truncated SVD
    /// (eq. 18) over all parameters.
    PaperLinear,
}

/// Options of [`calibrate`].
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrateOptions {
    /// The solver.
    pub method: Method,
    /// Three observations taken at one robot pose for the paper's three-point coarse
    /// calibration (eq. 8); empty: least-squares fit of all observations.
    pub coarse_indices: Vec<usize>,
    /// Also fit a 6-parameter base-frame correction (see the module docs for when).
    pub base_correction: bool,
    /// Start from this `⁴ₛT` instead of a coarse calibration (e.g. the previous calibration).
    pub initial_mount_from_scanner: Option<Iso3>,
    /// Iteration cap of the iterative solver.
    pub max_iterations: usize,
    /// A parameter is estimated only if its unit-scaled Jacobian column keeps at least this
    /// fraction of its norm after projecting out the columns kept before it.
    pub rank_tolerance: f64,
    /// Observations whose tracker centers lie within this distance (mm) are one sphere
    /// position for leave-one-position-out cross-validation.
    pub position_radius_mm: f64,
    /// Run the leave-one-position-out cross-validation.
    pub cross_validate: bool,
    /// Iterative method: fit with a Cauchy M-estimator first and drop the observations
    /// beyond `outlier_k` robust sigmas before the final least-squares fit.
    pub robust: bool,
    /// An observation is dropped when its residual distance exceeds this many robust
    /// per-axis sigmas (a χ²₃ tail of 1.5e-5 at 5).
    pub outlier_k: f64,
    /// Iterative method: a Gaussian prior on the MDH deviations (the robot model's
    /// [`crate::robot::DeviationPrior`]); off gives the plain least-squares fit.
    pub prior: bool,
    /// How many additional (position, orientation) poses to suggest (0: none).
    pub suggest_poses: usize,
    /// The joint ranges the cell works in, `[min, max]` degrees for joints 1..mount: where the
    /// error is predicted and the suggested poses aim. `None`: the span of the observations.
    pub working_volume: Option<Vec<[f64; 2]>>,
}

impl Default for CalibrateOptions {
    fn default() -> Self {
        Self {
            method: Method::Iterative,
            coarse_indices: Vec::new(),
            base_correction: false,
            initial_mount_from_scanner: None,
            max_iterations: 100,
            rank_tolerance: 1e-4,
            position_radius_mm: 5.0,
            cross_validate: true,
            robust: true,
            outlier_k: 5.0,
            prior: true,
            suggest_poses: 0,
            working_volume: None,
        }
    }
}

/// Everything [`calibrate`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationReport {
    /// The calibration.
    pub calibration: Calibration,
    /// Residual distances after the coarse calibration (nominal kinematics), mm.
    pub coarse: ResidualStats,
    /// Residual distances after the fit, mm.
    pub fit: ResidualStats,
    /// Per-observation residual distance after the fit, mm, in request order.
    pub residuals_mm: Vec<f64>,
    /// Rank, conditioning and fixed parameters.
    pub identifiability: Identifiability,
    /// Leave-one-position-out prediction errors, mm (`None` with fewer than 3 positions).
    pub cross_validation: Option<ResidualStats>,
    /// Estimated parameters with standard deviations.
    pub estimates: Vec<ParameterEstimate>,
    /// Solver iterations (1 for the paper's method).
    pub iterations: usize,
    /// Observations left out of the final fit as gross errors, in request order.
    pub dropped: Vec<DroppedObservation>,
    /// The position error the fit predicts over the working volume.
    pub predicted: Option<Prediction>,
    /// The least-determined parameter combinations, weakest first.
    pub weak_directions: Vec<WeakDirection>,
    /// Poses to add to the experiment, best first (`suggest_poses` of them when reachable).
    pub suggested_poses: Vec<SuggestedPose>,
    /// What the operator should look at, in words.
    pub warnings: Vec<String>,
}

/// Calibrates the scanner against the robot from sphere observations (paper sec. 3.7).
///
/// Steps: validate; coarse `⁴ₛT` (three-point eq. 8 when `coarseIndices` are given, else the
/// least-squares fit); the identifiable parameter set from the column-scaled Jacobian of
/// eq. 16 at the coarse start; then the chosen solver — for the iterative method the robust
/// fit of [`super::robust`] (M-estimator, drop of gross observations, MAP with the robot
/// model's deviation prior); residual statistics, parameter standard deviations (from the
/// posterior covariance) and leave-one-position-out cross-validation over the kept
/// observations; the predicted error over the working volume, the weak directions and, on
/// request, the suggested poses ([`super::design`]).
pub fn calibrate(
    model: &RobotModel,
    obs: &[Observation],
    opts: &CalibrateOptions,
) -> Result<CalibrationReport, CalibrationError> {
    validate(model, obs, opts)?;
    let nominal = nominal_params(model);
    let layout = Layout { joints: model.mount_joint, base: opts.base_correction };
    let coarse_t = if opts.coarse_indices.is_empty() {
        coarse::least_squares(&nominal, obs)?
    } else {
        coarse::three_point(&nominal, obs, &opts.coarse_indices)?
    };
    let start_t = opts.initial_mount_from_scanner.unwrap_or(coarse_t);
    let start = State { mount_from_scanner: start_t, base: Iso3::identity(), mdh: nominal.clone() };
    let q = joints_rad(obs);
    let (r0, j0) = evaluate(&start, &layout, obs, &q, true);
    let coarse_stats = ResidualStats::of(&distances(&r0));
    let j0 = j0.ok_or(CalibrationError::Diverged(Divergence::NoJacobian))?;
    let mut ident = identifiability(&j0, &layout, model, opts.rank_tolerance);
    let kept = ident.kept.clone();
    too_few(obs.len(), kept.len())?;
    let prior = Prior::new(&layout, &kept, model, &nominal);
    let mut warnings = Vec::new();
    let (fit, iterations) = match opts.method {
        Method::PaperLinear => {
            let state = paper_linear(start.clone(), &layout, obs, &q);
            let fit =
                Fit { state: checked(state)?, inliers: (0..obs.len()).collect(), dropped: Vec::new(), prior: None };
            (fit, 1)
        }
        Method::Iterative => robust::fit(&start, &layout, &kept, obs, &q, &j0, model, &prior, opts, &mut warnings)?,
    };
    let Fit { state, inliers, dropped, prior: fit_prior } = fit;
    let in_obs: Vec<Observation> = inliers.iter().map(|&i| obs[i].clone()).collect();
    let in_q: Vec<Vec<f64>> = inliers.iter().map(|&i| q[i].clone()).collect();
    let (r, _) = evaluate(&state, &layout, obs, &q, false);
    let residuals = distances(&r);
    let (r_in, j_in) = evaluate(&state, &layout, &in_obs, &in_q, true);
    let j_in = j_in.ok_or(CalibrationError::Diverged(Divergence::NoJacobian))?;
    ident.report.condition_number = condition_number(&j_in, &kept);
    let info = Information::new(&j_in, &r_in, &kept, fit_prior.as_ref());
    let estimates = estimates(&start, &state, &layout, &kept, &info);
    // The iterative solver converges to the training set's optimum from anywhere near it, so
    // its refits start warm from the full solution; the paper's single step must start where
    // it did.
    let cv_start = if opts.method == Method::Iterative { &state } else { &start };
    let cross_validation = if opts.cross_validate {
        cross_validate(cv_start, &layout, &kept, &in_obs, &in_q, opts, fit_prior.as_ref())
    } else {
        None
    };
    let fitted = design::Fitted {
        state: &state,
        layout: &layout,
        kept: &kept,
        obs: &in_obs,
        q: &in_q,
        jacobian: &j_in,
        info: &info,
    };
    let grid = design::Grid::new(&fitted, opts.working_volume.as_deref());
    let predicted = grid.as_ref().and_then(|g| design::predict(g, &info));
    let weak_directions = grid.as_ref().map_or_else(Vec::new, |g| design::weak_directions(&fitted, g));
    design::warn(predicted.as_ref(), &weak_directions, cross_validation.as_ref(), &mut warnings);
    let suggested_poses = match &grid {
        Some(g) if opts.suggest_poses > 0 => design::suggest(model, &fitted, g, opts.suggest_poses, &mut warnings),
        _ => Vec::new(),
    };
    let fit_stats = ResidualStats::of(&inliers.iter().map(|&i| residuals[i]).collect::<Vec<_>>());
    let calibration = Calibration {
        mount_from_scanner: state.mount_from_scanner,
        mount_from_scanner_coarse: coarse_t,
        mdh_deltas: deltas(&state.mdh, &nominal),
        base_correction: opts.base_correction.then_some(state.base),
        robot_model: model.name.clone(),
    };
    Ok(CalibrationReport {
        calibration,
        coarse: coarse_stats,
        fit: fit_stats,
        residuals_mm: residuals,
        identifiability: ident.report,
        cross_validation,
        estimates,
        iterations,
        dropped,
        predicted,
        weak_directions,
        suggested_poses,
        warnings,
    })
}

/// Most poses suggested by one request (each pick scans the whole candidate set).
pub const MAX_SUGGESTED: usize = 50;

/// Refuses a fit with fewer than two equations per estimated parameter.
pub(crate) fn too_few(observations: usize, parameters: usize) -> Result<(), CalibrationError> {
    let equations = 3 * observations;
    if equations < 2 * parameters {
        return Err(CalibrationError::TooFewObservations {
            have: observations,
            equations,
            parameters,
            need: (2 * parameters).div_ceil(3),
        });
    }
    Ok(())
}

/// A fitted state, the observations it was fitted on and the prior it used.
pub(crate) struct Fit {
    /// The solution.
    pub state: State,
    /// Indices of the observations of the final fit, ascending.
    pub inliers: Vec<usize>,
    /// The observations left out.
    pub dropped: Vec<DroppedObservation>,
    /// The prior of the final fit, scaled to its noise.
    pub prior: Option<ScaledPrior>,
}

/// The prior's one-sigma per estimated column (internal units; 0: no prior on it) and its
/// mean, the nominal table.
#[derive(Debug, Clone)]
pub(crate) struct Prior {
    sigma: Vec<f64>,
    nominal: Vec<JointParams>,
}

impl Prior {
    /// The robot model's deviation prior on every estimated MDH column; the hand-eye and
    /// base terms are free.
    pub fn new(layout: &Layout, kept: &[usize], model: &RobotModel, nominal: &[JointParams]) -> Self {
        let mut sigma = vec![0.0; layout.len()];
        for &c in kept.iter().filter(|&&c| c >= layout.mdh_offset()) {
            sigma[c] = if layout.is_angle(c) { model.prior.angle_deg.to_radians() } else { model.prior.length_mm };
        }
        Self { sigma, nominal: nominal.to_vec() }
    }

    /// The prior in units of a data residual whose per-axis noise is `noise_mm`.
    pub fn scaled(&self, noise_mm: f64) -> ScaledPrior {
        let root = self.sigma.iter().map(|&s| if s > 0.0 { noise_mm / s } else { 0.0 }).collect();
        ScaledPrior { root, nominal: self.nominal.clone() }
    }
}

/// A prior as extra residual rows: `root[c] · (nominal − value)` for column `c`, with
/// `root[c] = σ̂ / σ_c` so that they add to the data's squared residuals in mm².
#[derive(Debug, Clone)]
pub(crate) struct ScaledPrior {
    root: Vec<f64>,
    nominal: Vec<JointParams>,
}

impl ScaledPrior {
    /// The prior residual of column `col` at `state` (0 for columns without a prior).
    fn residual(&self, layout: &Layout, state: &State, col: usize) -> f64 {
        if self.root[col] == 0.0 || col < layout.mdh_offset() {
            return 0.0;
        }
        let m = col - layout.mdh_offset();
        let (j, k) = (m / PER_JOINT, m % PER_JOINT);
        self.root[col] * (self.nominal[j][k] - state.mdh[j][k])
    }

    /// The prior's share of the cost, mm².
    fn cost(&self, layout: &Layout, state: &State) -> f64 {
        (0..self.root.len()).map(|c| self.residual(layout, state, c).powi(2)).sum()
    }
}

/// The fit's information about the estimated columns: the normal matrix of the unit-scaled
/// columns with the prior added, the column scales and the per-axis noise `σ̂`. The
/// parameter covariance is `σ̂² · (diag(1/scale) · normal⁻¹ · diag(1/scale))`.
#[derive(Debug, Clone)]
pub(crate) struct Information {
    /// `JₛᵀJₛ + Pₛ` over the estimated columns (unit-scaled).
    pub normal: DMatrix<f64>,
    /// Column norms of the Jacobian of the fit's observations.
    pub scale: Vec<f64>,
    /// Per-axis residual sigma of the fit, mm (residual sum of squares over its degrees of
    /// freedom).
    pub sigma_mm: f64,
}

impl Information {
    /// The information of a fit with Jacobian `j` and residuals `r` over `kept`.
    pub fn new(j: &DMatrix<f64>, r: &DVector<f64>, kept: &[usize], prior: Option<&ScaledPrior>) -> Self {
        let scale = column_scales(j, kept);
        let js = DMatrix::from_fn(j.nrows(), kept.len(), |row, c| j[(row, kept[c])] / scale[c]);
        let mut normal = js.tr_mul(&js);
        if let Some(p) = prior {
            for (c, &col) in kept.iter().enumerate() {
                normal[(c, c)] += (p.root[col] / scale[c]).powi(2);
            }
        }
        let dof = r.len().saturating_sub(kept.len()).max(1);
        Self { normal, scale, sigma_mm: (r.norm_squared() / dof as f64).sqrt() }
    }

    /// The parameter covariance over the estimated columns, internal units.
    pub fn covariance(&self) -> Option<DMatrix<f64>> {
        let inv = self.normal.clone().try_inverse()?;
        let s2 = self.sigma_mm * self.sigma_mm;
        Some(DMatrix::from_fn(inv.nrows(), inv.ncols(), |a, b| inv[(a, b)] * s2 / (self.scale[a] * self.scale[b])))
    }
}

/// `state`, or a divergence error when a parameter is not finite.
fn checked(state: State) -> Result<State, CalibrationError> {
    let finite = state.mount_from_scanner.to_homogeneous().iter().all(|v| v.is_finite())
        && state.base.to_homogeneous().iter().all(|v| v.is_finite())
        && state.mdh.iter().flatten().all(|v| v.is_finite());
    if finite {
        Ok(state)
    } else {
        Err(CalibrationError::Diverged(Divergence::NotFinite))
    }
}

fn validate(model: &RobotModel, obs: &[Observation], opts: &CalibrateOptions) -> Result<(), CalibrationError> {
    if obs.len() < 3 {
        return Err(CalibrationError::field(
            "observations",
            format!("{} given; calibration needs sphere observations at several positions and orientations (the paper uses 54)", obs.len()),
        ));
    }
    for (i, o) in obs.iter().enumerate() {
        model
            .check_joints(&o.joints_deg)
            .map_err(|e| CalibrationError::field(format!("observations[{i}].joints.jointsDeg"), e.to_string()))?;
        let finite = |p: &Pt3| p.coords.iter().all(|v| v.is_finite());
        if !finite(&o.center_scanner) {
            return Err(CalibrationError::field(
                format!("observations[{i}].centerScanner"),
                "has a NaN or infinite coordinate",
            ));
        }
        if !finite(&o.center_base) {
            return Err(CalibrationError::field(
                format!("observations[{i}].centerBase"),
                "has a NaN or infinite coordinate",
            ));
        }
    }
    if !(opts.rank_tolerance > 0.0 && opts.rank_tolerance < 1.0) {
        return Err(CalibrationError::field("rank_tolerance", "must be in (0, 1)"));
    }
    if let Some(w) = &opts.working_volume {
        if w.len() != model.mount_joint {
            return Err(CalibrationError::field(
                "workingVolume",
                format!(
                    "has {} ranges; give one [min, max] per joint up to the scanner's (joints 1..{})",
                    w.len(),
                    model.mount_joint
                ),
            ));
        }
        for (i, [lo, hi]) in w.iter().enumerate() {
            if !(lo.is_finite() && hi.is_finite() && lo <= hi) {
                return Err(CalibrationError::field(
                    format!("workingVolume[{i}]"),
                    format!("is [{lo}, {hi}]; must be finite degrees with min ≤ max"),
                ));
            }
        }
    }
    if !(opts.outlier_k.is_finite() && opts.outlier_k >= 2.0) {
        return Err(CalibrationError::field(
            "outlierSigmas",
            format!(
                "is {}; must be at least 2 (default 5: a 1.5e-5 chance of dropping a good reading)",
                opts.outlier_k
            ),
        ));
    }
    if opts.suggest_poses > MAX_SUGGESTED {
        return Err(CalibrationError::field(
            "suggestPoses",
            format!("is {}; at most {MAX_SUGGESTED} poses are suggested at once", opts.suggest_poses),
        ));
    }
    if let Some(t) = opts.initial_mount_from_scanner {
        if !t.to_homogeneous().iter().all(|v| v.is_finite()) {
            return Err(CalibrationError::field("initial_mount_from_scanner", "is not finite"));
        }
    }
    Ok(())
}

/// Identifiability analysis and the estimated set.
pub(crate) struct Ident {
    pub report: Identifiability,
    pub kept: Vec<usize>,
}

/// Column priority: hand-eye, base correction, then per joint α, a, θ, d and β where the
/// model frees it; β of the other joints last. Earlier columns are kept when two trade
/// against each other, so redundancies resolve into the hand-eye (Δθ₄, Δd₄ of the mount
/// joint), the first of two parallel axes (Δd₂ kept, Δd₃ fixed), and modelled β's.
fn priority(layout: &Layout, model: &RobotModel) -> Vec<usize> {
    let mut order: Vec<usize> = (0..layout.mdh_offset()).collect();
    let mut late = Vec::new();
    for j in 1..=layout.joints {
        for k in [0, 1, 3, 2] {
            order.push(layout.mdh(j, k));
        }
        if model.joints[j - 1].beta_free {
            order.push(layout.mdh(j, BETA));
        } else {
            late.push(layout.mdh(j, BETA));
        }
    }
    order.extend(late);
    order
}

/// Numerical identifiability of the error model (eq. 16) at a linearisation point: a
/// Gram–Schmidt pass over the unit-scaled Jacobian columns in [`priority`] order keeps a
/// column when it adds a direction (residual ≥ `tol`), and explains each fixed column by
/// the kept columns it trades against.
pub(crate) fn identifiability(jac: &DMatrix<f64>, layout: &Layout, model: &RobotModel, tol: f64) -> Ident {
    let rows = jac.nrows();
    let mut basis: Vec<DVector<f64>> = Vec::new();
    let mut kept = Vec::new();
    let mut dropped = Vec::new();
    for col in priority(layout, model) {
        let c = jac.column(col).into_owned();
        let norm = c.norm();
        if norm < 1e-12 {
            dropped.push((col, None));
            continue;
        }
        let mut v = c / norm;
        for _ in 0..2 {
            for b in &basis {
                let dot = b.dot(&v);
                v.axpy(-dot, b, 1.0);
            }
        }
        let res = v.norm();
        if res >= tol {
            basis.push(v / res);
            kept.push(col);
        } else {
            dropped.push((col, Some(res)));
        }
    }
    kept.sort_unstable();
    // Explain dropped columns as combinations of the kept ones (unit-scaled least squares).
    let kn = unit_columns(jac, &kept);
    let svd = (rows > 0 && !kept.is_empty()).then(|| kn.clone().svd(true, true));
    let fixed = dropped
        .into_iter()
        .map(|(col, res)| {
            let name = layout.name(col);
            let reason = match (res, &svd) {
                (None, _) => "has no effect on the sphere centers of these observations; held at nominal".to_string(),
                (Some(res), Some(svd)) => {
                    let c = jac.column(col).into_owned();
                    let c = &c / c.norm();
                    let coef = svd.solve(&c, 1e-12).unwrap_or_else(|_| DVector::zeros(kept.len()));
                    let mut terms: Vec<(f64, usize)> =
                        coef.iter().zip(&kept).filter(|(v, _)| v.abs() > 0.05).map(|(v, &k)| (*v, k)).collect();
                    terms.sort_by(|a, b| b.0.abs().total_cmp(&a.0.abs()));
                    let list: Vec<String> =
                        terms.iter().take(4).map(|(v, k)| format!("{} ({:+.2})", layout.name(*k), v)).collect();
                    let why = if is_unmodelled_beta(layout, model, col) {
                        " (β of an axis not nominally parallel to the previous one, beta_free = false)"
                    } else {
                        ""
                    };
                    format!(
                        "not identifiable from sphere centers{why}: its effect equals a combination of {} \
                         (unexplained part {:.1e} of its norm, tolerance {tol:.0e}); held at nominal",
                        if list.is_empty() { "the estimated parameters".to_string() } else { list.join(", ") },
                        res
                    )
                }
                (Some(_), None) => "not identifiable; held at nominal".to_string(),
            };
            FixedParameter { name, reason }
        })
        .collect();
    Ident { report: Identifiability { rank: kept.len(), parameters: layout.len(), condition_number: 0.0, fixed }, kept }
}

fn is_unmodelled_beta(layout: &Layout, model: &RobotModel, col: usize) -> bool {
    let off = layout.mdh_offset();
    col >= off && (col - off) % PER_JOINT == BETA && !model.joints[(col - off) / PER_JOINT].beta_free
}

/// The selected columns of `jac`, each scaled to unit norm (zero columns left as they are).
fn unit_columns(jac: &DMatrix<f64>, cols: &[usize]) -> DMatrix<f64> {
    let mut m = DMatrix::zeros(jac.nrows(), cols.len());
    for (i, &c) in cols.iter().enumerate() {
        let col = jac.column(c);
        let n = col.norm();
        m.set_column(i, &(if n > 0.0 { col / n } else { col.into_owned() }));
    }
    m
}

fn column_scales(jac: &DMatrix<f64>, cols: &[usize]) -> Vec<f64> {
    cols.iter()
        .map(|&c| {
            let n = jac.column(c).norm();
            if n > 0.0 {
                n
            } else {
                1.0
            }
        })
        .collect()
}

fn condition_number(jac: &DMatrix<f64>, kept: &[usize]) -> f64 {
    if kept.is_empty() {
        return 0.0;
    }
    let sv = unit_columns(jac, kept).singular_values();
    let (mx, mn) = sv.iter().fold((0.0f64, f64::INFINITY), |(a, b), &s| (a.max(s), b.min(s)));
    if mn > 0.0 {
        mx / mn
    } else {
        f64::INFINITY
    }
}

/// Runs the chosen solver from `start` over the `kept` columns: the paper's single step, or
/// Levenberg–Marquardt with per-observation `weights` (`None`: all 1) and the `prior`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn solve(
    start: State,
    layout: &Layout,
    kept: &[usize],
    obs: &[Observation],
    q: &[Vec<f64>],
    opts: &CalibrateOptions,
    weights: Option<&[f64]>,
    prior: Option<&ScaledPrior>,
) -> Result<(State, usize), CalibrationError> {
    let (state, its) = match opts.method {
        Method::PaperLinear => (paper_linear(start, layout, obs, q), 1),
        Method::Iterative => {
            let problem = Problem { layout, kept, obs, q, weights, prior };
            levenberg_marquardt(start, &problem, opts.max_iterations)
        }
    };
    Ok((checked(state)?, its))
}

/// Relative singular-value cut of the paper's generalised inverse (eq. 18).
const PAPER_SVD_TOLERANCE: f64 = 1e-6;

/// Paper eq. 17–18: `ΔE = H⁺ G` with `H⁺` the truncated-SVD pseudo-inverse of the
/// (column-scaled) Jacobian over every parameter, applied once.
fn paper_linear(mut state: State, layout: &Layout, obs: &[Observation], q: &[Vec<f64>]) -> State {
    let (r, j) = evaluate(&state, layout, obs, q, true);
    let Some(j) = j else { return state };
    let all: Vec<usize> = (0..layout.len()).collect();
    let scale = column_scales(&j, &all);
    let js = DMatrix::from_fn(j.nrows(), j.ncols(), |r, c| j[(r, c)] / scale[c]);
    let svd = js.svd(true, true);
    let smax = svd.singular_values.max();
    let Ok(ds) = svd.solve(&r, PAPER_SVD_TOLERANCE * smax) else { return state };
    let delta: Vec<f64> = ds.iter().zip(&scale).map(|(d, s)| d / s).collect();
    state.apply(layout, &delta);
    state
}

/// One least-squares problem: the observations, their weights and the prior.
struct Problem<'a> {
    layout: &'a Layout,
    kept: &'a [usize],
    obs: &'a [Observation],
    q: &'a [Vec<f64>],
    weights: Option<&'a [f64]>,
    prior: Option<&'a ScaledPrior>,
}

impl Problem<'_> {
    fn weight(&self, i: usize) -> f64 {
        self.weights.map_or(1.0, |w| w[i])
    }

    /// `Σ wᵢ‖rᵢ‖² + Σ (σ̂/σ_c)²(nominal − value)²`, mm².
    fn cost(&self, state: &State, r: &DVector<f64>) -> f64 {
        let data: f64 = (0..r.len() / 3).map(|i| self.weight(i) * r.fixed_rows::<3>(3 * i).norm_squared()).sum();
        data + self.prior.map_or(0.0, |p| p.cost(self.layout, state))
    }

    /// The damped system's parts over the unit-scaled estimated columns: `JₛᵀWJₛ + Pₛ`,
    /// `JₛᵀWr + Pₛ-residuals`, and the column scales.
    fn normal_equations(
        &self,
        state: &State,
        j: &DMatrix<f64>,
        r: &DVector<f64>,
    ) -> (DMatrix<f64>, DVector<f64>, Vec<f64>) {
        let scale = column_scales(j, self.kept);
        let js = DMatrix::from_fn(j.nrows(), self.kept.len(), |row, c| {
            self.weight(row / 3).sqrt() * j[(row, self.kept[c])] / scale[c]
        });
        let rw = DVector::from_fn(r.len(), |row, _| self.weight(row / 3).sqrt() * r[row]);
        let mut a = js.tr_mul(&js);
        let mut g = js.tr_mul(&rw);
        if let Some(p) = self.prior {
            for (c, &col) in self.kept.iter().enumerate() {
                let jc = p.root[col] / scale[c];
                a[(c, c)] += jc * jc;
                g[c] += jc * p.residual(self.layout, state, col);
            }
        }
        (a, g, scale)
    }
}

/// Levenberg–Marquardt on the full nonlinear model over the identifiable columns, with
/// unit-scaled columns and multiplicative updates of `⁴ₛT` and `C`; the cost is the weighted
/// residuals plus the prior (a MAP estimate when the weights are 1 and the prior is on).
fn levenberg_marquardt(mut state: State, p: &Problem, max_iterations: usize) -> (State, usize) {
    let layout = p.layout;
    let mut lambda = 1e-4;
    let (mut r, mut j) = evaluate(&state, layout, p.obs, p.q, true);
    let mut cost = p.cost(&state, &r);
    let mut it = 0;
    while it < max_iterations {
        it += 1;
        let Some(jm) = j.as_ref() else { break };
        let (a, g, scale) = p.normal_equations(&state, jm, &r);
        let mut accepted = false;
        let mut step_norm = 0.0;
        while lambda < 1e10 {
            let mut damped = a.clone();
            for d in 0..damped.nrows() {
                damped[(d, d)] += lambda * (1.0 + a[(d, d)]);
            }
            let Some(chol) = damped.cholesky() else {
                lambda *= 10.0;
                continue;
            };
            let ds = chol.solve(&g);
            let mut delta = vec![0.0; layout.len()];
            for (c, &col) in p.kept.iter().enumerate() {
                delta[col] = ds[c] / scale[c];
            }
            let mut cand = state.clone();
            cand.apply(layout, &delta);
            let (rn, _) = evaluate(&cand, layout, p.obs, p.q, false);
            let cn = p.cost(&cand, &rn);
            if cn.is_finite() && cn <= cost {
                let gain = cost - cn;
                state = cand;
                lambda = (lambda / 3.0).max(1e-12);
                step_norm = ds.norm();
                accepted = true;
                let done = gain <= 1e-12 * cost.max(1e-30) || step_norm < 1e-10;
                cost = cn;
                let (r2, j2) = evaluate(&state, layout, p.obs, p.q, true);
                r = r2;
                j = j2;
                if done {
                    return (state, it);
                }
                break;
            }
            lambda *= 4.0;
        }
        if !accepted || step_norm < 1e-12 {
            break;
        }
    }
    (state, it)
}

/// Parameter estimates and their 1σ from `σ̂² (JᵀJ + P)⁻¹` over the estimated columns.
fn estimates(
    start: &State,
    state: &State,
    layout: &Layout,
    kept: &[usize],
    info: &Information,
) -> Vec<ParameterEstimate> {
    let mut values = vec![0.0; layout.len()];
    let he = state.mount_from_scanner * start.mount_from_scanner.inverse();
    rigid_values(&he, &mut values[0..6]);
    if layout.base {
        rigid_values(&state.base, &mut values[6..12]);
    }
    for (jn, (p, p0)) in state.mdh.iter().zip(&start.mdh).enumerate() {
        for k in 0..PER_JOINT {
            values[layout.mdh(jn + 1, k)] = p[k] - p0[k];
        }
    }
    let cov = info.covariance();
    kept.iter()
        .enumerate()
        .map(|(c, &col)| {
            let var = cov.as_ref().map_or(f64::NAN, |m| m[(c, c)]);
            let mut std = var.max(0.0).sqrt();
            let mut value = values[col];
            if layout.is_angle(col) {
                std = std.to_degrees();
                value = value.to_degrees();
            }
            ParameterEstimate { name: layout.name(col), value, std }
        })
        .collect()
}

fn rigid_values(t: &Iso3, out: &mut [f64]) {
    let v = t.translation.vector;
    let w = t.rotation.scaled_axis();
    out.copy_from_slice(&[v.x, v.y, v.z, w.x, w.y, w.z]);
}

fn deltas(mdh: &[JointParams], nominal: &[JointParams]) -> Vec<MdhDeviation> {
    mdh.iter()
        .zip(nominal)
        .enumerate()
        .map(|(j, (p, n))| {
            let mut d = [0.0; PER_JOINT];
            for k in 0..PER_JOINT {
                d[k] = p[k] - n[k];
            }
            MdhDeviation::from_internal(j as u32 + 1, &d)
        })
        .collect()
}

/// Groups observations into sphere positions: greedy, by tracker center within `radius` mm
/// of the group's first member.
pub fn positions(obs: &[Observation], radius: f64) -> Vec<usize> {
    let mut heads: Vec<Pt3> = Vec::new();
    obs.iter()
        .map(|o| {
            if let Some(g) = heads.iter().position(|h| (h - o.center_base).norm() <= radius) {
                g
            } else {
                heads.push(o.center_base);
                heads.len() - 1
            }
        })
        .collect()
}

/// Leave-one-position-out: refit without each sphere position (same estimated set) and
/// predict the held-out observations. Positions run in parallel; the result does not depend
/// on the thread count (each refit is sequential and the errors are concatenated in order).
fn cross_validate(
    start: &State,
    layout: &Layout,
    kept: &[usize],
    obs: &[Observation],
    q: &[Vec<f64>],
    opts: &CalibrateOptions,
    prior: Option<&ScaledPrior>,
) -> Option<ResidualStats> {
    let group = positions(obs, opts.position_radius_mm);
    let groups = group.iter().max().map_or(0, |g| g + 1);
    if groups < 3 {
        return None;
    }
    // Warm refits move a little from the full solution: a few steps reach the optimum.
    let cv_opts = CalibrateOptions {
        max_iterations: if opts.method == Method::Iterative { 5 } else { opts.max_iterations },
        ..opts.clone()
    };
    let per_group: Option<Vec<Vec<f64>>> = (0..groups)
        .into_par_iter()
        .map(|g| {
            let (train, test): (Vec<usize>, Vec<usize>) = (0..obs.len()).partition(|&i| group[i] != g);
            if 3 * train.len() < 2 * kept.len() {
                return None;
            }
            let tr_obs: Vec<Observation> = train.iter().map(|&i| obs[i].clone()).collect();
            let tr_q: Vec<Vec<f64>> = train.iter().map(|&i| q[i].clone()).collect();
            let (state, _) = solve(start.clone(), layout, kept, &tr_obs, &tr_q, &cv_opts, None, prior).ok()?;
            Some(
                test.iter()
                    .map(|&i| (obs[i].center_base - state.predict(&q[i], &obs[i].center_scanner)).norm())
                    .collect(),
            )
        })
        .collect();
    Some(ResidualStats::of(&per_group?.concat()))
}
