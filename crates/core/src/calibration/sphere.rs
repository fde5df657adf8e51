//! Target-sphere fit from a scanner's partial view, for scanner-to-robot calibration (paper
//! sec. 3.7): the scanner sees one cap of a tracker ball; its center is the measurement.
//!
//! # Method
//! 1. Drop non-finite points; refuse too few points or coplanar points.
//! 2. Seeded RANSAC on a fixed subsample ([`SCORE_SAMPLE`] points): minimal samples of 4
//!    points (free radius, the sphere through them) or 3 points (known radius, the two
//!    spheres of that radius through them). With a given band a hypothesis is scored by its
//!    inliers (MSAC: Σ min(e², band²), Torr & Zisserman 2000); without one by the 30 %
//!    quantile of |residual| (least quantile of squares, Rousseeuw 1984 — LMedS at a lower
//!    quantile, so up to 70 % outliers, e.g. a plate behind the ball, are tolerated), whose
//!    robust sigma then gives the band.
//! 3. Algebraic fit `x² + y² + z² + Dx + Ey + Fz + G = 0` on the inliers (linear least
//!    squares); with a known radius the center is slid along the cap axis to that radius.
//! 4. Geometric Levenberg–Marquardt on Σ(|p − c| − r)² (r fixed when known), re-selecting
//!    inliers with the band max(3 σ, 0.05 mm), σ = 1.4826 · median |e|, until they settle.
//! 5. Report RMS, inlier/outlier counts and the visible cap angle; refuse results that fail
//!    the limits of [`SphereFitParams`] with a [`SphereFitError`] naming value and limit.
//!
//! All fitting is in f64 about the centroid of the cloud (points are at 350–450 mm).

use nalgebra::{Matrix3, Matrix4, SymmetricEigen, Vector4};

use crate::math::{to_vec, Pt3, Vec3};
use crate::rng::Rng;

/// Points the RANSAC stage scores each hypothesis on (the final selection uses all points).
pub const SCORE_SAMPLE: usize = 500;
/// Floor of a data-derived inlier band (mm).
const BAND_FLOOR_MM: f64 = 0.05;
/// Band half-width in robust sigmas.
const BAND_SIGMAS: f64 = 3.0;
/// `median |e| → σ` for a normal distribution (1 / Φ⁻¹(0.75)).
const MAD_TO_SIGMA: f64 = 1.4826;
/// Quantile of |e| a RANSAC hypothesis is scored by when no band is given.
const SCORE_QUANTILE: f64 = 0.3;
/// `SCORE_QUANTILE`-quantile of |e| → σ for a normal distribution (1 / Φ⁻¹(0.65)).
const QUANTILE_TO_SIGMA: f64 = 1.0 / 0.385_32;
/// Most inlier re-selections after the first Levenberg–Marquardt run (they stop once the
/// inlier set and band settle, usually after two or three).
const MAX_RESELECTIONS: usize = 6;
/// Thickness / extent ratio (√(λmin / λmax) of the covariance) below which points are coplanar.
const COPLANAR_RATIO: f64 = 1e-4;
/// Largest relative difference of the free radius from a known one.
const RADIUS_MISMATCH: f64 = 0.25;
/// Quantile of the inliers' angles from the cap axis that defines the cap (robust maximum).
const CAP_QUANTILE: f64 = 0.99;

/// Settings of [`fit_sphere`]. The defaults suit 12.7–38.1 mm tracker balls at 350–450 mm.
#[derive(Debug, Clone, PartialEq)]
pub struct SphereFitParams {
    /// Known sphere radius (mm), e.g. 19.05 for a 1.5" ball; `None` fits the radius too.
    pub radius_mm: Option<f64>,
    /// RANSAC seed; the same seed and points give the same result.
    pub seed: u64,
    /// RANSAC minimal samples drawn. Default 500.
    pub iterations: usize,
    /// Inlier band (mm, ± about the sphere) for RANSAC and the inlier selection. `None`
    /// (default): 3 robust sigmas of the residuals, at least 0.05 mm.
    pub inlier_mm: Option<f64>,
    /// Fewest points, and fewest inliers, to fit. Default 30, at least 4.
    pub min_points: usize,
    /// Smallest acceptable full opening angle of the visible cap (degrees). Default 30.
    ///
    /// With a free radius the center's error along the view axis grows fast as the cap
    /// shrinks: 1 σ ≈ 45 µm at 30°, 25 µm at 40°, 11 µm at 60°, 4.5 µm at 90° and 1 µm for
    /// the whole front cap (5 000 points, 0.03 mm range noise, 19.05 mm ball). With a known
    /// radius it stays ≈ 0.5 µm, the lateral error being 3.5 µm at 30°.
    /// [`SphereFit::center_std_mm`] reports the figure for each fit.
    pub min_cap_angle_deg: f64,
    /// Smallest acceptable cap angle (degrees) when the radius is fitted, not given.
    /// Default 60 (≈ 11 µm along the view axis, see above); give the radius to go lower.
    pub min_cap_angle_free_radius_deg: f64,
    /// Largest acceptable RMS geometric residual of the inliers (mm). Default 0.2.
    pub max_rms_mm: f64,
}

impl Default for SphereFitParams {
    fn default() -> Self {
        Self {
            radius_mm: None,
            seed: 42,
            iterations: 500,
            inlier_mm: None,
            min_points: 30,
            min_cap_angle_deg: 30.0,
            min_cap_angle_free_radius_deg: 60.0,
            max_rms_mm: 0.2,
        }
    }
}

/// A fitted sphere and its quality.
#[derive(Debug, Clone, PartialEq)]
pub struct SphereFit {
    /// Center (mm, scanner frame).
    pub center: Pt3,
    /// Radius (mm); equal to [`SphereFitParams::radius_mm`] when that is given.
    pub radius_mm: f64,
    /// RMS of the inliers' geometric residuals |p − c| − r (mm).
    pub rms_mm: f64,
    /// Points within the final band.
    pub inliers: usize,
    /// Finite points outside the final band.
    pub outliers: usize,
    /// Non-finite points dropped before fitting.
    pub non_finite: usize,
    /// Final inlier band (mm, ± about the sphere).
    pub inlier_band_mm: f64,
    /// Full opening angle (degrees) of the cone from the center that holds 99 % of the inliers
    /// (a hemisphere reads ≈ 179°, the whole front cap of a ball at 400 mm ≈ 173°).
    pub cap_angle_deg: f64,
    /// One-sigma uncertainty of the center per scanner axis (mm), from the fit's covariance
    /// (residual RMS as the noise); largest along the view axis, and growing fast as the cap
    /// shrinks.
    pub center_std_mm: Vec3,
}

/// Why no sphere was returned; every message names the measured value, the limit and a fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SphereFitError {
    /// A parameter is out of range.
    #[error("parameter {field} = {value}: {reason}")]
    BadParameter {
        /// Field of [`SphereFitParams`].
        field: &'static str,
        /// Offending value.
        value: f64,
        /// What is allowed.
        reason: &'static str,
    },
    /// Too few finite points.
    #[error(
        "only {got} finite points; need at least {need} — move the sphere into the field of view (or widen the crop)"
    )]
    TooFewPoints {
        /// Finite points present.
        got: usize,
        /// Points needed.
        need: usize,
    },
    /// The points lie in a plane (or on a line).
    #[error("points are coplanar (thickness/extent ratio {thickness_ratio:.1e}, limit {limit:.0e}) — no sphere fits a flat patch; is the sphere in view?")]
    Coplanar {
        /// √(λmin / λmax) of the point covariance.
        thickness_ratio: f64,
        /// Limit below which the points count as coplanar.
        limit: f64,
    },
    /// No RANSAC sample gave a plausible sphere.
    #[error("none of {samples} RANSAC samples gave a sphere of radius at most {max_radius_mm:.1} mm — the points are degenerate or the sphere is not in the crop")]
    NoSphereFound {
        /// Minimal samples drawn.
        samples: usize,
        /// Largest radius a hypothesis may have (mm), from the cloud extent and the cap limit.
        max_radius_mm: f64,
    },
    /// Too few points on the sphere.
    #[error("only {inliers} points on the sphere (within ±{band_mm:.3} mm); need at least {need} — move the sphere into the field of view, or check the crop and the radius")]
    TooFewInliers {
        /// Inliers found.
        inliers: usize,
        /// Inliers needed.
        need: usize,
        /// Band used (mm).
        band_mm: f64,
    },
    /// The fitted radius is not a finite positive number.
    #[error("fitted radius {radius_mm} mm is not a finite positive number — the points do not describe a sphere")]
    BadRadius {
        /// Fitted radius (mm).
        radius_mm: f64,
    },
    /// Too little of the sphere is visible to fix its center along the view axis.
    #[error("visible cap spans only {cap_angle_deg:.1}°; need at least {min_deg:.1}° — turn more of the sphere toward the scanner (a flat surface also reads as a tiny cap)")]
    CapTooSmall {
        /// Measured full cap angle (degrees).
        cap_angle_deg: f64,
        /// Required (degrees).
        min_deg: f64,
    },
    /// The inliers do not lie on a sphere closely enough.
    #[error("sphere fit RMS {rms_mm:.4} mm exceeds {max_mm:.4} mm — dirty or non-spherical target, wrong object, or clutter in the crop")]
    RmsTooHigh {
        /// Measured RMS (mm).
        rms_mm: f64,
        /// Allowed (mm).
        max_mm: f64,
    },
    /// The free fit disagrees with the given radius.
    #[error("the points fit a sphere of radius {fitted_mm:.3} mm, more than {limit_pct:.0}% off the given radius_mm = {known_mm:.3} — wrong target ball or wrong radius setting")]
    RadiusMismatch {
        /// Given radius (mm).
        known_mm: f64,
        /// Free-fit radius (mm).
        fitted_mm: f64,
        /// Allowed difference (percent of the given radius).
        limit_pct: f64,
    },
}

/// A sphere in the centered fitting frame.
#[derive(Debug, Clone, Copy)]
struct Ball {
    c: Vec3,
    r: f64,
}

impl Ball {
    #[inline]
    fn residual(&self, p: &Vec3) -> f64 {
        (p - self.c).norm() - self.r
    }
}

impl SphereFitParams {
    fn validate(&self) -> Result<(), SphereFitError> {
        let bad = |field, value, reason| Err(SphereFitError::BadParameter { field, value, reason });
        if let Some(r) = self.radius_mm {
            if !(r.is_finite() && r > 0.0) {
                return bad("radius_mm", r, "must be a finite radius > 0 mm (or None to fit it)");
            }
        }
        if let Some(b) = self.inlier_mm {
            if !(b.is_finite() && b > 0.0) {
                return bad("inlier_mm", b, "must be a finite band > 0 mm (or None to derive it)");
            }
        }
        if self.iterations == 0 {
            return bad("iterations", 0.0, "need at least one RANSAC sample");
        }
        if self.min_points < 4 {
            return bad("min_points", self.min_points as f64, "a sphere needs at least 4 points");
        }
        if !(0.0..=360.0).contains(&self.min_cap_angle_deg) {
            return bad("min_cap_angle_deg", self.min_cap_angle_deg, "must be within 0–360°");
        }
        if !(0.0..=360.0).contains(&self.min_cap_angle_free_radius_deg) {
            return bad("min_cap_angle_free_radius_deg", self.min_cap_angle_free_radius_deg, "must be within 0–360°");
        }
        if self.max_rms_mm.is_nan() || self.max_rms_mm <= 0.0 {
            return bad("max_rms_mm", self.max_rms_mm, "must be > 0 mm");
        }
        Ok(())
    }
}

/// Fits a sphere (center and radius in mm) to a scanner's view of a target ball.
///
/// # Arguments
/// * `points` — the cropped cloud (mm, scanner frame); non-finite points are dropped.
/// * `params` — known radius, RANSAC seed and the acceptance limits.
///
/// # Returns
/// The sphere with its RMS, inlier/outlier counts and visible cap angle.
///
/// # Errors
/// Bad parameters; too few points or inliers; coplanar points; a cap smaller than
/// `min_cap_angle_deg`; an RMS above `max_rms_mm`; a non-finite radius; with a known
/// radius, a free fit more than 25 % away from it.
///
/// # Performance
/// O(iterations · 500 + n · LM iterations), single-threaded, no allocation per RANSAC
/// sample: about 2.5 ms for 5 000 points in release (1.1 ms for 1 000, 8 ms for 20 000).
pub fn fit_sphere(points: &[[f32; 3]], params: &SphereFitParams) -> Result<SphereFit, SphereFitError> {
    params.validate()?;
    let need = params.min_points;
    let mut pts: Vec<Vec3> = points.iter().filter(|p| p.iter().all(|v| v.is_finite())).map(to_vec).collect();
    let non_finite = points.len() - pts.len();
    if pts.len() < need {
        return Err(SphereFitError::TooFewPoints { got: pts.len(), need });
    }
    let origin = pts.iter().sum::<Vec3>() / pts.len() as f64;
    pts.iter_mut().for_each(|p| *p -= origin);
    let thickness_ratio = thickness_ratio(&pts);
    if thickness_ratio.is_nan() || thickness_ratio < COPLANAR_RATIO {
        return Err(SphereFitError::Coplanar { thickness_ratio, limit: COPLANAR_RATIO });
    }

    let (hypothesis, mut band) = ransac(&pts, params)?;
    let mut inliers = Vec::with_capacity(pts.len());
    let mut buf = Vec::with_capacity(pts.len());
    select(&pts, &hypothesis, band, need, &mut inliers)?;
    let fixed = params.radius_mm.is_some();
    let start = match (algebraic(&inliers), params.radius_mm) {
        (Some(free), Some(r)) => with_radius(&inliers, free, r),
        (Some(free), None) => free,
        (None, _) => hypothesis,
    };
    let mut ball = refine(&inliers, start, fixed);
    let mut settled = (inliers.len(), band);
    for _ in 0..MAX_RESELECTIONS {
        if params.inlier_mm.is_none() {
            band = (BAND_SIGMAS * robust_sigma(&inliers, &ball, &mut buf)).max(BAND_FLOOR_MM);
        }
        select(&pts, &ball, band, need, &mut inliers)?;
        ball = refine(&inliers, ball, fixed);
        if inliers.len() == settled.0 && (band - settled.1).abs() <= 1e-6 * band {
            break;
        }
        settled = (inliers.len(), band);
    }

    if !(ball.r.is_finite() && ball.r > 0.0 && ball.c.iter().all(|v| v.is_finite())) {
        return Err(SphereFitError::BadRadius { radius_mm: ball.r });
    }
    let cap_angle_deg = cap_opening_deg(&inliers, &ball, &mut buf);
    let min_cap = if params.radius_mm.is_some() {
        params.min_cap_angle_deg
    } else {
        params.min_cap_angle_deg.max(params.min_cap_angle_free_radius_deg)
    };
    if cap_angle_deg.is_nan() || cap_angle_deg < min_cap {
        return Err(SphereFitError::CapTooSmall { cap_angle_deg, min_deg: min_cap });
    }
    let rms = |b: &Ball| (inliers.iter().map(|p| b.residual(p).powi(2)).sum::<f64>() / inliers.len() as f64).sqrt();
    let rms_mm = rms(&ball);
    if let Some(known_mm) = params.radius_mm {
        let free = refine(&inliers, ball, false);
        if (free.r - known_mm).abs() > RADIUS_MISMATCH * known_mm {
            // A flat patch fits a huge sphere: say so rather than blame the radius.
            let free_cap_deg = cap_opening_deg(&inliers, &free, &mut buf);
            if free_cap_deg.is_nan() || free_cap_deg < params.min_cap_angle_deg {
                return Err(SphereFitError::CapTooSmall {
                    cap_angle_deg: free_cap_deg,
                    min_deg: params.min_cap_angle_deg,
                });
            }
            // Only when the points do fit a sphere well, just one of another size.
            if rms(&free) <= params.max_rms_mm {
                let limit_pct = 100.0 * RADIUS_MISMATCH;
                return Err(SphereFitError::RadiusMismatch { known_mm, fitted_mm: free.r, limit_pct });
            }
        }
    }
    if rms_mm.is_nan() || rms_mm > params.max_rms_mm {
        return Err(SphereFitError::RmsTooHigh { rms_mm, max_mm: params.max_rms_mm });
    }
    Ok(SphereFit {
        center: Pt3::from(ball.c + origin),
        radius_mm: ball.r,
        rms_mm,
        inliers: inliers.len(),
        outliers: pts.len() - inliers.len(),
        non_finite,
        inlier_band_mm: band,
        cap_angle_deg,
        center_std_mm: center_std(&inliers, &ball, fixed, rms_mm),
    })
}

/// √(λmin / λmax) of the covariance of centered points (0 for a plane, a line or one point).
fn thickness_ratio(pts: &[Vec3]) -> f64 {
    let cov = pts.iter().fold(Matrix3::zeros(), |acc, p| acc + p * p.transpose());
    let eig = SymmetricEigen::new(cov).eigenvalues;
    let max = eig.max();
    if max > 0.0 {
        (eig.min().max(0.0) / max).sqrt()
    } else {
        0.0
    }
}

/// Seeded RANSAC (MSAC with a band, least quantile without); returns the best hypothesis and
/// the band.
fn ransac(pts: &[Vec3], params: &SphereFitParams) -> Result<(Ball, f64), SphereFitError> {
    let n = pts.len();
    let mut rng = Rng::new(params.seed);
    // Partial Fisher–Yates: a fixed random scoring subsample.
    let m = n.min(SCORE_SAMPLE);
    let mut order: Vec<usize> = (0..n).collect();
    for k in 0..m {
        order.swap(k, k + rng.below(n - k));
    }
    let scored: Vec<Vec3> = order[..m].iter().map(|&i| pts[i]).collect();
    let mut abs_res = vec![0.0; m];
    // A free sphere whose cap would span under a quarter of the minimum cap angle across the
    // whole cloud extent can never pass; skipping such hypotheses keeps planes from winning.
    let (lo, hi) = pts.iter().fold((pts[0], pts[0]), |(lo, hi), p| (lo.inf(p), hi.sup(p)));
    let half = (params.min_cap_angle_deg.min(180.0) / 8.0).to_radians();
    let max_radius_mm = match params.radius_mm {
        None if half > 0.0 => (hi - lo).norm() / (2.0 * half.sin()),
        _ => f64::INFINITY,
    };

    let mut best: Option<(f64, Ball)> = None;
    let mut candidates = [Ball { c: Vec3::zeros(), r: 0.0 }; 2];
    for _ in 0..params.iterations {
        let count = minimal_sample(pts, &mut rng, params.radius_mm, &mut candidates);
        for ball in &candidates[..count] {
            if !(ball.r > 0.0 && ball.r <= max_radius_mm) {
                continue;
            }
            let bound = best.as_ref().map_or(f64::INFINITY, |(c, _)| *c);
            let cost = match params.inlier_mm {
                Some(b) => msac_cost(&scored, ball, b, bound),
                None => quantile_cost(&scored, ball, bound, &mut abs_res),
            };
            if let Some(cost) = cost {
                best = Some((cost, *ball));
            }
        }
    }
    let (cost, ball) = best.ok_or(SphereFitError::NoSphereFound { samples: params.iterations, max_radius_mm })?;
    let band = match params.inlier_mm {
        Some(b) => b,
        None => (BAND_SIGMAS * QUANTILE_TO_SIGMA * cost).max(BAND_FLOOR_MM),
    };
    Ok((ball, band))
}

/// MSAC cost Σ min(e², band²) if it is below `bound` (gives up as soon as it is not).
fn msac_cost(pts: &[Vec3], ball: &Ball, band: f64, bound: f64) -> Option<f64> {
    let mut cost = 0.0;
    for p in pts {
        cost += ball.residual(p).powi(2).min(band * band);
        if cost >= bound {
            return None;
        }
    }
    Some(cost)
}

/// The [`SCORE_QUANTILE`] quantile of |e| if it is below `bound`. It beats `bound` only if
/// more than that share of the points lie closer than `bound`, so most hypotheses are
/// rejected by a count, without a selection.
fn quantile_cost(pts: &[Vec3], ball: &Ball, bound: f64, buf: &mut [f64]) -> Option<f64> {
    let rank = (pts.len() as f64 * SCORE_QUANTILE) as usize;
    let (mut closer, mut left) = (0, pts.len());
    for (e, p) in buf.iter_mut().zip(pts) {
        *e = ball.residual(p).abs();
        left -= 1;
        closer += usize::from(*e < bound);
        if closer + left <= rank {
            return None;
        }
    }
    let quantile = *buf.select_nth_unstable_by(rank, f64::total_cmp).1;
    (quantile < bound).then_some(quantile)
}

/// Draws 4 (free radius) or 3 (known radius) distinct points and writes the spheres through
/// them into `out`; returns how many (0 for a degenerate sample).
fn minimal_sample(pts: &[Vec3], rng: &mut Rng, radius: Option<f64>, out: &mut [Ball; 2]) -> usize {
    let k = if radius.is_some() { 3 } else { 4 };
    let mut idx = [0usize; 4];
    for i in 0..k {
        idx[i] = loop {
            let j = rng.below(pts.len());
            if !idx[..i].contains(&j) {
                break j;
            }
        };
    }
    let p0 = pts[idx[0]];
    let a = pts[idx[1]] - p0;
    let b = pts[idx[2]] - p0;
    match radius {
        None => {
            // Sphere through four points: 2 qᵢ·c = |qᵢ|² with qᵢ = pᵢ − p₀.
            let q = pts[idx[3]] - p0;
            let m = Matrix3::from_rows(&[a.transpose(), b.transpose(), q.transpose()]);
            let rhs = Vec3::new(a.norm_squared(), b.norm_squared(), q.norm_squared()) * 0.5;
            match m.lu().solve(&rhs) {
                Some(c) if c.iter().all(|v| v.is_finite()) => {
                    out[0] = Ball { c: p0 + c, r: c.norm() };
                    1
                }
                _ => 0,
            }
        }
        Some(r) => {
            // Circumcenter of (0, a, b), then ± along the triangle normal to radius r.
            let n = a.cross(&b);
            let nn = n.norm_squared();
            if nn.is_nan() || nn <= 0.0 {
                return 0;
            }
            let o = (b * a.norm_squared() - a * b.norm_squared()).cross(&n) / (2.0 * nn);
            let h2 = r * r - o.norm_squared();
            if h2.is_nan() || h2 < 0.0 {
                return 0;
            }
            let offset = n * (h2 / nn).sqrt();
            out[0] = Ball { c: p0 + o + offset, r };
            out[1] = Ball { c: p0 + o - offset, r };
            2
        }
    }
}

/// Points within `band` of the sphere into `out`; too few is an error.
fn select(pts: &[Vec3], ball: &Ball, band: f64, need: usize, out: &mut Vec<Vec3>) -> Result<(), SphereFitError> {
    out.clear();
    out.extend(pts.iter().filter(|p| ball.residual(p).abs() <= band));
    if out.len() < need {
        return Err(SphereFitError::TooFewInliers { inliers: out.len(), need, band_mm: band });
    }
    Ok(())
}

/// Linear least squares on x² + y² + z² + Dx + Ey + Fz + G = 0, about the points' mean.
fn algebraic(pts: &[Vec3]) -> Option<Ball> {
    let mean = pts.iter().sum::<Vec3>() / pts.len() as f64;
    let (mut ata, mut atb) = (Matrix4::zeros(), Vector4::zeros());
    for p in pts {
        let q = p - mean;
        let a = Vector4::new(q.x, q.y, q.z, 1.0);
        ata += a * a.transpose();
        atb -= a * q.norm_squared();
    }
    let x = ata.cholesky()?.solve(&atb);
    let c = -x.xyz() * 0.5;
    let r2 = c.norm_squared() - x.w;
    (r2 > 0.0 && r2.is_finite()).then(|| Ball { c: c + mean, r: r2.sqrt() })
}

/// Slides a free fit along its cap axis so the cap apex stays put at radius `r`.
fn with_radius(pts: &[Vec3], free: Ball, r: f64) -> Ball {
    let axis = pts.iter().filter_map(|p| (p - free.c).try_normalize(0.0)).sum::<Vec3>();
    let axis = axis.try_normalize(1e-12).unwrap_or_else(Vec3::zeros);
    Ball { c: free.c + axis * (free.r - r), r }
}

/// JᵀJ, Jᵀe and Σe² of the geometric residuals eᵢ = |pᵢ − c| − r, in one pass. The Jacobian
/// row is [−uᵢᵀ, −1] (0 for a fixed r), uᵢ = (pᵢ − c) / |pᵢ − c|.
fn normal_equations(pts: &[Vec3], ball: &Ball, fixed_r: bool) -> (Matrix4<f64>, Vector4<f64>, f64) {
    let (mut jtj, mut jte, mut cost) = (Matrix4::zeros(), Vector4::zeros(), 0.0);
    let jr = if fixed_r { 0.0 } else { -1.0 };
    for p in pts {
        let d = p - ball.c;
        let len = d.norm();
        let u = if len > 0.0 { d / len } else { Vec3::zeros() };
        let j = Vector4::new(-u.x, -u.y, -u.z, jr);
        let e = len - ball.r;
        jtj.syger(1.0, &j, &j, 1.0); // lower triangle only
        jte += j * e;
        cost += e * e;
    }
    jtj.fill_upper_triangle_with_lower_triangle();
    (jtj, jte, cost)
}

/// One-sigma center uncertainty (mm per axis): √diag((JᵀJ)⁻¹) · rms, the Gauss–Newton
/// covariance with the residual RMS as noise (infinite when singular).
fn center_std(pts: &[Vec3], ball: &Ball, fixed_r: bool, rms: f64) -> Vec3 {
    let (mut jtj, _, _) = normal_equations(pts, ball, fixed_r);
    if fixed_r {
        jtj[(3, 3)] = 1.0;
    }
    match jtj.cholesky().map(|c| c.inverse()) {
        Some(cov) => Vec3::new(cov[(0, 0)], cov[(1, 1)], cov[(2, 2)]).map(|v| v.max(0.0).sqrt() * rms),
        None => Vec3::repeat(f64::INFINITY),
    }
}

/// Geometric Levenberg–Marquardt on Σ(|p − c| − r)², r held when `fixed_r`. Each trial's pass
/// also yields the normal equations for the next step.
fn refine(pts: &[Vec3], start: Ball, fixed_r: bool) -> Ball {
    let mut ball = start;
    let (mut jtj, mut jte, mut current) = normal_equations(pts, &ball, fixed_r);
    let mut lambda = 1e-3;
    for _ in 0..100 {
        let mut step = None;
        while lambda < 1e12 {
            let mut a = jtj;
            for i in 0..4 {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-9);
            }
            if fixed_r {
                a[(3, 3)] = 1.0;
            }
            if let Some(delta) = a.cholesky().map(|c| c.solve(&-jte)) {
                let trial = Ball { c: ball.c + delta.xyz(), r: ball.r + delta.w };
                let normal = normal_equations(pts, &trial, fixed_r);
                if normal.2 <= current {
                    step = Some((trial, normal, delta.norm()));
                    break;
                }
            }
            lambda *= 10.0;
        }
        let Some((trial, normal, step_mm)) = step else { break };
        let gain = current - normal.2;
        ball = trial;
        (jtj, jte, current) = normal;
        lambda = (lambda * 0.1).max(1e-12);
        // 10 nm: far below the statistical error of a cap fit (≥ 0.3 µm).
        if step_mm < 1e-5 || gain <= 1e-12 * current {
            break;
        }
    }
    ball
}

/// σ = 1.4826 · median |e| of the points' residuals.
fn robust_sigma(pts: &[Vec3], ball: &Ball, buf: &mut Vec<f64>) -> f64 {
    buf.clear();
    buf.extend(pts.iter().map(|p| ball.residual(p).abs()));
    let mid = buf.len() / 2;
    MAD_TO_SIGMA * *buf.select_nth_unstable_by(mid, f64::total_cmp).1
}

/// Full opening angle (degrees) of the cone about the mean direction holding 99 % of the points.
fn cap_opening_deg(pts: &[Vec3], ball: &Ball, buf: &mut Vec<f64>) -> f64 {
    let axis = pts.iter().filter_map(|p| (p - ball.c).try_normalize(0.0)).sum::<Vec3>();
    let Some(axis) = axis.try_normalize(1e-12) else { return 360.0 };
    buf.clear();
    buf.extend(
        pts.iter().filter_map(|p| (p - ball.c).try_normalize(0.0)).map(|u| u.dot(&axis).clamp(-1.0, 1.0).acos()),
    );
    if buf.is_empty() {
        return 0.0;
    }
    let rank = ((buf.len() as f64 * CAP_QUANTILE).ceil() as usize).clamp(1, buf.len()) - 1;
    2.0 * buf.select_nth_unstable_by(rank, f64::total_cmp).1.to_degrees()
}

#[cfg(test)]
mod tests;
