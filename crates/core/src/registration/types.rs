//! The registration's settings ([`RegistrationParams`]), results ([`Registration`],
//! [`CoarseResult`], [`RegistrationTimings`]) and errors ([`RegistrationError`]).

use super::{sac_ia, QualityGate};
use super::{ModelScales, Quality};
use crate::math::Iso3;

/// Coarse (global) registration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CoarseMethod {
    /// Mutual FPFH correspondences + RANSAC with prerejection, beside the consistency-graph
    /// solver over the best matches; the hypotheses of both verified alike (default).
    #[default]
    Ransac,
    /// The paper's SAC-IA followed by Levenberg–Marquardt.
    SacIa,
}

/// Fine registration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum IcpMethod {
    /// Point-to-plane with Tukey weights (default).
    #[default]
    PointToPlane,
    /// The paper's point-to-point ICP (sec. 3.4).
    PointToPoint,
}

/// Parameters of [`SampleModel::build`] and [`register`]. `None` scales are derived from the
/// data; every value used is reported in [`Registration::scales`].
#[derive(Debug, Clone, PartialEq)]
pub struct RegistrationParams {
    /// Voxel edge (mm) of the feature level. Default: ≈ 10 000 voxels over the sample.
    pub voxel_mm: Option<f64>,
    /// Normal radius (mm) at the feature level. Default 2 voxels.
    pub normal_radius_mm: Option<f64>,
    /// FPFH radius (mm). Default 5 voxels.
    pub feature_radius_mm: Option<f64>,
    /// Maximum correspondence distance (mm) of the first ICP level. Default 2 voxels; later
    /// levels shrink it down to the inlier distance.
    pub icp_max_distance_mm: Option<f64>,
    /// Inlier distance (mm) for fitness/RMSE. Default 2.5 × the finer of the two spacings,
    /// at least 4 × the estimated noise.
    pub inlier_distance_mm: Option<f64>,
    /// Coarse method.
    pub coarse: CoarseMethod,
    /// Fine method.
    pub icp: IcpMethod,
    /// Seed of every random choice.
    pub seed: u64,
    /// RANSAC iteration cap (default 100 000) or SAC-IA iterations (default 1 000 when this
    /// is left at the RANSAC default).
    pub max_iterations: usize,
    /// RANSAC early-stop confidence.
    pub confidence: f64,
    /// The scanner origin in scan coordinates (normals face it).
    pub viewpoint: [f64; 3],
    /// Viewpoint of the sample's normals when it carries none (its own scanner origin).
    pub sample_viewpoint: [f64; 3],
    /// Paper SAC-IA settings.
    pub sac_ia: sac_ia::SacIaParams,
    /// Skip the coarse stage and start ICP here (`scan_from_sample`).
    pub initial: Option<Iso3>,
    /// The gate.
    pub gate: QualityGate,
}

impl Default for RegistrationParams {
    fn default() -> Self {
        Self {
            voxel_mm: None,
            normal_radius_mm: None,
            feature_radius_mm: None,
            icp_max_distance_mm: None,
            inlier_distance_mm: None,
            coarse: CoarseMethod::Ransac,
            icp: IcpMethod::PointToPlane,
            seed: 42,
            max_iterations: 100_000,
            confidence: 0.9999,
            viewpoint: [0.0; 3],
            sample_viewpoint: [0.0; 3],
            sac_ia: sac_ia::SacIaParams::default(),
            initial: None,
            gate: QualityGate::default(),
        }
    }
}

/// Why registration could not even be attempted.
#[derive(Debug, thiserror::Error, Clone, PartialEq)]
pub enum RegistrationError {
    /// A cloud has too few points to register.
    #[error("{which} cloud has {got} points after filtering; at least {need} are needed")]
    TooFewPoints {
        /// `"sample"` or `"scan"`.
        which: &'static str,
        /// Points present.
        got: usize,
        /// Points needed.
        need: usize,
    },
    /// A parameter is out of range.
    #[error("parameter {field} = {value}: {reason}")]
    BadParameter {
        /// Field name.
        field: &'static str,
        /// Offending value.
        value: f64,
        /// What is allowed.
        reason: &'static str,
    },
}

/// Wall-clock time of each registration stage (ms).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct RegistrationTimings {
    /// Voxel grids of the scan.
    pub downsample_ms: f64,
    /// Scan normals.
    pub normals_ms: f64,
    /// Scan FPFH.
    pub features_ms: f64,
    /// Coarse registration.
    pub coarse_ms: f64,
    /// ICP, all levels, and the runner-up screen (each rival's ICP, fitness, RMSE and
    /// free-space check).
    pub icp_ms: f64,
    /// The noise floor of the chosen pose.
    pub quality_ms: f64,
    /// Everything.
    pub total_ms: f64,
}

/// Outcome of the coarse stage.
#[derive(Debug, Clone, PartialEq)]
pub struct CoarseResult {
    /// `scan_from_sample` estimate.
    pub scan_from_sample: Iso3,
    /// Feature correspondences considered.
    pub correspondences: usize,
    /// Correspondences consistent with the estimate.
    pub inliers: usize,
    /// Hypotheses drawn.
    pub iterations: usize,
    /// Geometric fitness at the feature level.
    pub fitness: f64,
    /// Geometric inlier RMSE (mm) at the feature level.
    pub rmse_mm: f64,
    /// Other distinct verified hypotheses with their feature-level fitness, best first.
    pub alternatives: Vec<(Iso3, f64)>,
}

/// A registration and its quality (data, not a verdict: see [`QualityGate`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Registration {
    /// Maps sample coordinates into the scan frame (`sample_to_scan` on the wire).
    pub scan_from_sample: Iso3,
    /// Fitness, RMSE, inliers at the inlier distance.
    pub quality: Quality,
    /// ICP iterations over all levels.
    pub iterations: usize,
    /// Did the last ICP level converge (update below tolerance)?
    pub converged: bool,
    /// The coarse stage.
    pub coarse: CoarseResult,
    /// Scales used.
    pub scales: ModelScales,
    /// Scan point spacing (mm), measured.
    pub scan_spacing_mm: f64,
    /// Stage timings.
    pub timings: RegistrationTimings,
    /// The strongest rival pose (`scan_from_sample`) the runner-up screen refined, when any:
    /// the one [`Quality::runner_up_fitness`] and the ambiguity test describe.
    pub runner_up: Option<Iso3>,
    /// The sample's own symmetries ([`super::SampleModel::symmetries`]): poses that differ by an
    /// exact one cannot be told apart by any scan.
    pub symmetries: Vec<super::SampleSymmetry>,
    /// The support planes set aside before registration (the table; scan frame, normals
    /// toward the scanner; largest first), see [`super::support`].
    pub support_planes: Vec<crate::cloud::plane::Plane>,
    /// Distance (mm) from a support plane within which a point lies on it.
    pub support_tolerance_mm: f64,
}
