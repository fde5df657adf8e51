//! Registration of a qualified sample to a test scan (paper sec. 3.3–3.4, and better).
//!
//! Pipeline of [`register`]: voxel grid (eq. 2) → normals → FPFH (eq. 3–5) → coarse
//! registration → coarse-to-fine ICP → quality. The sample side is done once per workpiece
//! in [`SampleModel::build`]; a scan pays only for its own side.
//!
//! - [`ransac`]: the default coarse method — mutual FPFH matches, RANSAC with edge-length
//!   prerejection, confidence-based early stop, refit on all inliers, top hypotheses
//!   verified by geometric fitness.
//! - [`sac_ia`]: the paper's SAC-IA (sec. 3.3, Huber eq. 6) + Levenberg–Marquardt.
//! - [`icp`]: point-to-point (sec. 3.4) and point-to-plane with a robust kernel.
//! - [`quality`]: fitness, inlier RMSE and the gate Detect uses to refuse.

pub mod icp;
pub mod kabsch;
mod model;
pub mod quality;
pub mod ransac;
pub mod sac_ia;
mod scale;
pub mod visibility;

use std::time::Instant;

pub use kabsch::rigid_fit;
pub use model::{ModelScales, SampleModel, ScanFeatures};
pub use quality::{GateFailure, Quality, QualityGate};
pub use scale::{feature_voxel, point_spacing};

/// Distinct runner-up RANSAC hypotheses (of at least [`ALTERNATIVE_FITNESS`] × the best's
/// coarse fitness) screened, refined and compared with the chosen one. On flat-faced CAD
/// parts the right pose can rank several places down before ICP (a featuretype view: the
/// truth refines to fitness 0.98, the first choice to 0.93 at 102 mm off); with 2 at 0.8
/// that view passed the gate wrong.
const ALTERNATIVES: usize = 8;

/// Least coarse fitness of a runner-up, relative to the best hypothesis.
const ALTERNATIVE_FITNESS: f64 = 0.6;

/// Distinct congruent-copy poses (see `congruent_alternatives`) screened as runners-up.
const CONGRUENT: usize = 2;

/// RANSAC draws of the congruent-copy search.
const CONGRUENT_DRAWS: usize = 4096;

use crate::cloud::PointCloud;
use crate::math::{self, Iso3};

/// Coarse (global) registration method.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum CoarseMethod {
    /// Mutual FPFH correspondences + RANSAC with prerejection (default).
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
    /// ICP, all levels.
    pub icp_ms: f64,
    /// The free-space check of the chosen pose (`visibility`); fitness and RMSE of the
    /// poses are in `icp_ms`.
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
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Poses that would put a *congruent copy* of the scanned part of the sample onto the scan:
/// the other answers a symmetric view allows, for the runner-up check to score on the scan.
///
/// The RANSAC hypotheses of a nearly symmetric view can all sit around one of its poses,
/// leaving the other unseen (a riser-plate view passed the gate 60 mm off that way). So the
/// sample is asked directly: the feature-level sample points the scan covers under `pose`
/// (region R) are matched, by FPFH, to sample points more than a feature radius away, and
/// RANSAC looks for a motion M of the sample that carries another region onto R. Each
/// distinct M that explains at least 80 % of R and moves it by more than two feature radii
/// (at most [`CONGRUENT`] of them) gives the candidate `pose · M`, which the caller scores
/// on the scan like any runner-up. Costs 33–38 ms on the bench scenes (matching and
/// [`CONGRUENT_DRAWS`] RANSAC draws), plus the screening of the candidates.
fn congruent_alternatives(
    model: &SampleModel,
    feats: &ScanFeatures,
    pose: &Iso3,
    params: &RegistrationParams,
) -> Vec<Iso3> {
    use rayon::prelude::*;
    let voxel = model.scales.voxel_mm;
    let eps = (1.5 * voxel) as f32;
    let pts = &model.coarse.cloud.points;
    let normals = model.coarse.normals();
    let covered: Vec<usize> = (0..pts.len().min(normals.len()))
        .into_par_iter()
        .filter(|&j| {
            let q = math::to_f32(&pose.transform_point(&math::to_point(&pts[j])));
            feats.coarse.grid.nearest_within(&q, eps).is_some()
        })
        .collect();
    if covered.len() < 30 {
        return Vec::new();
    }
    let region = PointCloud::with_normals(
        covered.iter().map(|&j| pts[j]).collect(),
        covered.iter().map(|&j| normals[j]).collect(),
    );
    let region = ScanFeatures {
        spacing_mm: feats.spacing_mm,
        coarse: model::Level::new(region, voxel),
        features: covered.iter().map(|&j| model.features[j]).collect(),
        projected: covered.iter().map(|&j| model.projected[j]).collect(),
        fine: PointCloud::default(),
        icp_source: Vec::new(),
        inlier_distance_mm: feats.inlier_distance_mm,
    };
    let apart = model.scales.feature_radius_mm as f32;
    // Every QUERY_STRIDE-th region point asks for its match: a few hundred matches are plenty
    // for RANSAC, and the distance matrix shrinks by the stride.
    const QUERY_STRIDE: usize = 4;
    let q_feats: Vec<_> = region.projected.iter().step_by(QUERY_STRIDE).copied().collect();
    let q_pts: Vec<[f32; 3]> = region.coarse.cloud.points.iter().step_by(QUERY_STRIDE).copied().collect();
    let near = crate::features::nearest_apart(&q_feats, &q_pts, &model.projected, pts, apart);
    let matches: Vec<ransac::Match> =
        near.iter().enumerate().filter_map(|(i, m)| m.map(|(j, _)| (j, i * QUERY_STRIDE))).collect();
    if matches.len() < 3 {
        return Vec::new();
    }
    // Half the main search's minimum of draws: the copy, when there is one, is the dominant
    // structure among these matches.
    let search = RegistrationParams { max_iterations: params.max_iterations.min(CONGRUENT_DRAWS), ..params.clone() };
    let found = ransac::ransac_over(model, &region, &matches, &search);
    let r_pts = &region.coarse.cloud.points;
    let mut motions: Vec<Iso3> = Vec::new();
    for (m, f) in std::iter::once((found.scan_from_sample, found.fitness)).chain(found.alternatives) {
        // A copy lies clearly elsewhere: a motion that moves R by less than two feature radii
        // slides it over itself (on smooth or flat faces that always fits a little), and
        // two motions that differ by less than a feature radius are one copy.
        if f >= 0.8
            && math::rms_between(r_pts, &m, &Iso3::identity()) > 2.0 * f64::from(apart)
            && motions.iter().all(|o| math::rms_between(r_pts, &m, o) > f64::from(apart))
        {
            motions.push(m);
        }
        if motions.len() == CONGRUENT {
            break;
        }
    }
    motions.into_iter().map(|m| pose * m).collect()
}

/// Registers `model` (built once per workpiece) to `scan` (scanner frame, full resolution).
///
/// Returns the transform and its quality; whether it is trustworthy is for
/// [`QualityGate::check`] (Detect refuses when it fails).
///
/// # Errors
/// [`RegistrationError::TooFewPoints`] when the scan has fewer than 30 finite points.
pub fn register(
    model: &SampleModel,
    scan: &PointCloud,
    params: &RegistrationParams,
) -> Result<Registration, RegistrationError> {
    let t0 = Instant::now();
    let mut timings = RegistrationTimings::default();
    let feats = ScanFeatures::build(model, scan, params, &mut timings)?;

    let t = Instant::now();
    let coarse = match params.initial {
        Some(initial) => ransac::evaluate(model, &feats, initial),
        None => match params.coarse {
            CoarseMethod::Ransac => ransac::coarse_ransac(model, &feats, params),
            CoarseMethod::SacIa => sac_ia::coarse_sac_ia(model, &feats, params),
        },
    };
    timings.coarse_ms = ms(t);

    let t = Instant::now();
    let mut fine = icp::refine(model, &feats, coarse.scan_from_sample, params, 50);
    timings.icp_ms = ms(t);

    let t = Instant::now();
    let mut quality = quality::measure(model, &feats.fine.points, &fine.scan_from_sample, feats.inlier_distance_mm);
    // Refine the strongest other hypotheses too: a better one replaces the choice, and one
    // that explains the scan (nearly) as well from a clearly different pose makes the result
    // ambiguous — a symmetric view cannot tell the two apart, so the gate must refuse.
    // (fitness, offset from the chosen pose, RMSE) of the strongest other pose.
    let mut rival: Option<(f64, f64, f64)> = None;
    let coarse_target = icp::Target {
        points: &model.coarse.cloud.points,
        normals: model.coarse.normals(),
        index: &model.coarse.grid,
        spacing_mm: model.scales.voxel_mm,
    };
    let screen = icp::IcpSettings {
        method: params.icp,
        max_distance_mm: model.scales.icp_max_distance_mm,
        max_iterations: 15,
        tolerance: 1e-4,
    };
    let main_screen = ransac::evaluate(model, &feats, fine.scan_from_sample).fitness;
    // The screen's ICP runs on at most SCREEN_POINTS of the feature level (a dense scan's raw
    // feature grid holds ~16k voxels, most of them outliers); its result is scored on all.
    const SCREEN_POINTS: usize = 4000;
    let stride = feats.coarse.cloud.len().div_ceil(SCREEN_POINTS).max(1);
    let screen_source: Vec<[f32; 3]> = feats.coarse.cloud.points.iter().step_by(stride).copied().collect();
    // Rivals are scored on the ICP subset (an even stride of the fine level, ~10k points),
    // against the chosen pose scored the same way; only a rival that wins is measured in full.
    let subset = &feats.icp_source;
    let d_in = feats.inlier_distance_mm;
    let mut chosen_sub = quality::measure(model, subset, &fine.scan_from_sample, d_in);
    let mut candidates: Vec<Iso3> = coarse
        .alternatives
        .iter()
        .take(ALTERNATIVES)
        .take_while(|(_, f)| *f >= ALTERNATIVE_FITNESS * coarse.fitness)
        .map(|(t, _)| *t)
        .collect();
    if params.initial.is_none() {
        candidates.extend(congruent_alternatives(model, &feats, &fine.scan_from_sample, params));
    }
    for alt in &candidates {
        // Cheap screens first: the pose as it is, then after one short ICP at the feature
        // level, scored there.
        if ransac::evaluate(model, &feats, *alt).fitness < main_screen - 0.2 {
            continue;
        }
        let screened = icp::icp(&screen_source, &coarse_target, *alt, &screen).scan_from_sample;
        if ransac::evaluate(model, &feats, screened).fitness < main_screen - 0.05 {
            continue;
        }
        // Already in the chosen pose's basin (the feature-level ICP lands within a few
        // hundredths of a mm of it): the fine refinement would only confirm that.
        if math::rms_between(&model.coarse.cloud.points, &screened, &fine.scan_from_sample) <= d_in {
            continue;
        }
        let r = icp::refine_fine(model, &feats, screened, params, 15);
        let offset = math::rms_between(&model.coarse.cloud.points, &r.scan_from_sample, &fine.scan_from_sample);
        if offset <= d_in {
            continue; // the same pose, reached from elsewhere
        }
        let q = quality::measure(model, subset, &r.scan_from_sample, d_in);
        // The rival's fitness and RMSE on the chosen pose's full-level scale.
        let q_fitness = quality.fitness + (q.fitness - chosen_sub.fitness);
        let q_rmse = quality.inlier_rmse_mm * q.inlier_rmse_mm / chosen_sub.inlier_rmse_mm.max(1e-9);
        // A rival wins when it explains more of the scan as precisely, or about as much of it
        // markedly more precisely (the chosen pose then fails the ambiguity test as a rival).
        let more = q_fitness > quality.fitness + 0.01 && q.inlier_rmse_mm <= chosen_sub.inlier_rmse_mm * 1.2;
        let tighter = q_fitness >= quality.fitness - params.gate.ambiguity_margin
            && q.inlier_rmse_mm * quality::AMBIGUOUS_RMSE_RATIO < chosen_sub.inlier_rmse_mm;
        if more || tighter {
            rival = Some((quality.fitness, offset, quality.inlier_rmse_mm));
            quality = quality::measure(model, &feats.fine.points, &r.scan_from_sample, d_in);
            fine = r;
            chosen_sub = q;
        } else if rival.is_none_or(|(f, _, _)| q_fitness > f) {
            rival = Some((q_fitness, offset, q_rmse));
        }
    }
    quality.runner_up_fitness = rival.map(|r| r.0);
    quality.runner_up_offset_mm = rival.map(|r| r.1);
    quality.runner_up_rmse_mm = rival.map(|r| r.2);
    timings.icp_ms += ms(t);
    let t = Instant::now();
    quality.see_through = visibility::see_through(
        model,
        &feats.icp_source,
        &fine.scan_from_sample,
        params.viewpoint,
        2.0 * model.scales.fine_voxel_mm,
        2.0 * model.scales.voxel_mm,
    )
    .fraction();
    timings.quality_ms = ms(t);
    timings.total_ms = ms(t0);

    Ok(Registration {
        scan_from_sample: fine.scan_from_sample,
        quality,
        iterations: fine.iterations,
        converged: fine.converged,
        coarse,
        scales: model.scales,
        scan_spacing_mm: feats.spacing_mm,
        timings,
    })
}
