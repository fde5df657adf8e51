//! Scanner-to-robot calibration (paper sec. 3.7): target-sphere fit, coarse three-point and
//! least-squares starts, the detection error model (eq. 9–17) and its solvers,
//! identifiability, and the Transform of scanner-frame data into the base frame (eq. 1).
//!
//! The model: a sphere center `ˢX` seen by the scanner at joint readings `q` lies at
//! `ᴮX = C · ᴮ₄T(q; nominal + Δ) · ⁴ₛT · ˢX` in the base (laser-tracker) frame, where `C` is the
//! optional base-frame correction (identity unless requested). [`calibrate`] estimates
//! `⁴ₛT` and the MDH deviations `Δ` (and `C`) from observations.
//!
//! # When to use the base-frame correction
//! The MDH chain starts at axis 1: it can tilt axis 1 about the base x axis (`Δα₀`), shift it
//! along x (`Δa₀`), turn it (`Δθ₁`), lift it (`Δd₁`) and — through Hayati's `β₁` — tilt it
//! about y, but it cannot shift it sideways along y. When the base frame is *defined by the
//! tracker* (the tracker was not aligned to axis 1), turn `base_correction` on: a full
//! 6-parameter rigid correction then takes up the frame offset, and the joint-1 parameters it
//! makes redundant are fixed and reported. When the tracker frame was set up on axis 1 (the
//! usual robot-calibration practice and the paper's), leave it off.

pub mod coarse;
pub mod design;
pub mod params;
pub mod robust;
pub mod solve;
pub mod sphere;
pub mod transform;

pub use design::{reach, Prediction, SuggestedPose, WeakDirection};
pub use robust::DroppedObservation;
pub use solve::{calibrate, CalibrateOptions, CalibrationReport, Method};
pub use sphere::{fit_sphere, SphereFit, SphereFitError, SphereFitParams};
pub use transform::{base_from_scanner, transform_points, TransformError};

use crate::math::{Iso3, Pt3};

/// One target-sphere observation: the sphere center seen by the scanner, the joint readings
/// at that moment, and the laser tracker's measurement of the same center.
#[derive(Debug, Clone, PartialEq)]
pub struct Observation {
    /// Joint readings in degrees, joint 1 first (as many as the robot model has joints).
    pub joints_deg: Vec<f64>,
    /// Sphere center in the scanner frame, mm.
    pub center_scanner: Pt3,
    /// Sphere center in the base (tracker) frame, mm.
    pub center_base: Pt3,
    /// Free-form label, echoed in messages.
    pub label: String,
}

/// MDH deviations of one joint (the paper's Table 2), degrees and mm.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct MdhDeviation {
    /// 1-based joint.
    pub joint: u32,
    /// `Δα_{i−1}`, degrees.
    pub d_alpha_deg: f64,
    /// `Δa_{i−1}`, mm.
    pub d_a_mm: f64,
    /// `Δd_i`, mm.
    pub d_d_mm: f64,
    /// `Δθ_i`, degrees.
    pub d_theta_deg: f64,
    /// `Δβ_i`, degrees.
    pub d_beta_deg: f64,
}

impl MdhDeviation {
    /// As `[Δα, Δa, Δd, Δθ, Δβ]` in radians and mm (the order of [`crate::robot::JointParams`]).
    pub fn to_internal(&self) -> [f64; 5] {
        [
            self.d_alpha_deg.to_radians(),
            self.d_a_mm,
            self.d_d_mm,
            self.d_theta_deg.to_radians(),
            self.d_beta_deg.to_radians(),
        ]
    }

    /// From `[Δα, Δa, Δd, Δθ, Δβ]` in radians and mm.
    pub fn from_internal(joint: u32, v: &[f64; 5]) -> Self {
        Self {
            joint,
            d_alpha_deg: v[0].to_degrees(),
            d_a_mm: v[1],
            d_d_mm: v[2],
            d_theta_deg: v[3].to_degrees(),
            d_beta_deg: v[4].to_degrees(),
        }
    }
}

/// A scanner-to-robot calibration: everything Transform needs besides the robot model.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// `⁴ₛT` after accurate calibration: scanner frame into the mount frame.
    pub mount_from_scanner: Iso3,
    /// `⁴ₛT` of the coarse calibration the fit started from.
    pub mount_from_scanner_coarse: Iso3,
    /// Deviations of joints 1..mount from the nominal table.
    pub mdh_deltas: Vec<MdhDeviation>,
    /// Base-frame correction `C` (robot base into tracker frame), when it was fitted.
    pub base_correction: Option<Iso3>,
    /// Name of the robot model it was made with.
    pub robot_model: String,
}

/// Mean, RMS, maximum and standard deviation of residual distances, mm.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct ResidualStats {
    /// Mean distance.
    pub mean_mm: f64,
    /// Root mean square distance.
    pub rms_mm: f64,
    /// Largest distance.
    pub max_mm: f64,
    /// Standard deviation of the distances.
    pub std_mm: f64,
}

impl ResidualStats {
    /// Statistics of a list of distances (all zero when empty).
    pub fn of(d: &[f64]) -> Self {
        if d.is_empty() {
            return Self::default();
        }
        let n = d.len() as f64;
        let mean = d.iter().sum::<f64>() / n;
        let rms = (d.iter().map(|x| x * x).sum::<f64>() / n).sqrt();
        let max = d.iter().copied().fold(0.0, f64::max);
        let std = (d.iter().map(|x| (x - mean).powi(2)).sum::<f64>() / n).sqrt();
        Self { mean_mm: mean, rms_mm: rms, max_mm: max, std_mm: std }
    }
}

/// A parameter left out of the fit, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct FixedParameter {
    /// Parameter name, e.g. `joint4.d_theta_deg`.
    pub name: String,
    /// Why it is fixed (at its nominal value).
    pub reason: String,
}

/// What the observations can determine.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Identifiability {
    /// Numerical rank of the column-scaled Jacobian over all parameters.
    pub rank: usize,
    /// Parameters in the model (6 hand-eye + 5 per joint up to the mount, + 6 base).
    pub parameters: usize,
    /// Condition number of the column-scaled Jacobian of the estimated set.
    pub condition_number: f64,
    /// The parameters held at nominal, with the reason.
    pub fixed: Vec<FixedParameter>,
}

/// An estimated parameter with its standard deviation.
#[derive(Debug, Clone, PartialEq)]
pub struct ParameterEstimate {
    /// Parameter name, e.g. `joint2.d_a_mm` or `hand_eye.rz_deg`.
    pub name: String,
    /// Estimated value (deviation from nominal for MDH terms; for hand-eye and base terms,
    /// the correction applied to the coarse start), in the unit its name ends with.
    pub value: f64,
    /// One-sigma standard deviation from the fit's covariance, same unit.
    pub std: f64,
}

/// A calibration request that cannot be served, naming the field to fix.
#[derive(Debug, thiserror::Error)]
pub enum CalibrationError {
    /// A field has a bad value.
    #[error("{field}: {reason}")]
    Field {
        /// Proto path of the field, e.g. `observations[3].joints.jointsDeg`.
        field: String,
        /// What is wrong and what to do.
        reason: String,
    },
    /// Too few observations for the parameters that must be estimated.
    #[error(
        "observations: {have} observations give {equations} equations, too few for {parameters} \
         identifiable parameters; add observations (at least {need}; the paper's design uses 54: \
         9 sphere positions × 6 robot orientations)"
    )]
    TooFewObservations {
        /// Observations given.
        have: usize,
        /// Equations (3 per observation).
        equations: usize,
        /// Parameters to estimate.
        parameters: usize,
        /// Observations needed.
        need: usize,
    },
    /// The solver did not produce a finite result.
    #[error("calibration diverged: {0}; check the observations for gross errors (swapped labels, wrong joint order)")]
    Diverged(Divergence),
}

/// How the solver diverged.
#[derive(Debug, Clone, Copy, PartialEq, Eq, thiserror::Error)]
pub enum Divergence {
    /// The error model's Jacobian could not be formed at the start or an iterate.
    #[error("no Jacobian")]
    NoJacobian,
    /// The solution has a NaN or infinite parameter.
    #[error("the solution is not finite")]
    NotFinite,
}

impl CalibrationError {
    pub(crate) fn field(field: impl Into<String>, reason: impl Into<String>) -> Self {
        Self::Field { field: field.into(), reason: reason.into() }
    }
}
