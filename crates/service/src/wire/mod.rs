//! Conversions between the wire types ([`crate::proto`]) and the domain types, shared by the
//! CLI and (later) the service. Conversions *into* the domain validate and name the field
//! that is wrong; conversions *out* cannot fail. Calibrate and Transform live in [`calibration`].

pub mod calibration;
pub mod packed;
mod records;

pub use records::{now, system_time, timestamp};

use crate::proto;
use grindvis_core::inspect::{DetectParams, DetectResult, MachiningTarget, PathMode, PathPoint};
use grindvis_core::math::iso_to_row_major;
use grindvis_core::registration::{CoarseMethod, IcpMethod, Registration};

/// A wire field that cannot be converted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
#[error("{field}: {reason}")]
pub struct FieldError {
    /// The field, in proto3 JSON spelling (`params.voxelMm`).
    pub field: String,
    /// What is wrong and what is allowed.
    pub reason: String,
}

fn field(name: &str, reason: impl Into<String>) -> FieldError {
    FieldError { field: name.to_string(), reason: reason.into() }
}

/// `0` = derive from the data; otherwise a positive, finite number of mm.
fn scale(name: &str, v: f64) -> Result<Option<f64>, FieldError> {
    if v == 0.0 {
        Ok(None)
    } else if v.is_finite() && v > 0.0 {
        Ok(Some(v))
    } else {
        Err(field(name, format!("{v} is not allowed: give a positive number of mm, or 0 to derive it from the data")))
    }
}

fn fraction(name: &str, v: f64) -> Result<Option<f64>, FieldError> {
    if v == 0.0 {
        Ok(None)
    } else if (0.0..=1.0).contains(&v) {
        Ok(Some(v))
    } else {
        Err(field(name, format!("{v} is not a fraction in [0, 1]")))
    }
}

/// Wire `DetectParams` (zero = default) → domain [`DetectParams`].
///
/// # Errors
/// The first invalid field, named as in proto3 JSON under `prefix` (e.g. `params.`).
pub fn detect_params(p: &proto::DetectParams, prefix: &str) -> Result<DetectParams, FieldError> {
    let f = |n: &str| format!("{prefix}{n}");
    let mut d = DetectParams::default();
    let r = &mut d.registration;
    r.voxel_mm = scale(&f("voxelMm"), p.voxel_mm)?;
    r.normal_radius_mm = scale(&f("normalRadiusMm"), p.normal_radius_mm)?;
    r.feature_radius_mm = scale(&f("featureRadiusMm"), p.feature_radius_mm)?;
    r.icp_max_distance_mm = scale(&f("icpMaxDistanceMm"), p.icp_max_distance_mm)?;
    if p.seed != 0 {
        r.seed = p.seed;
    }
    r.coarse = match proto::CoarseMethod::try_from(p.coarse_method) {
        Ok(proto::CoarseMethod::Unspecified | proto::CoarseMethod::Ransac) => CoarseMethod::Ransac,
        Ok(proto::CoarseMethod::SacIa) => CoarseMethod::SacIa,
        Err(_) => return Err(field(&f("coarseMethod"), format!("unknown value {}", p.coarse_method))),
    };
    r.icp = match proto::IcpMethod::try_from(p.icp_method) {
        Ok(proto::IcpMethod::Unspecified | proto::IcpMethod::PointToPlane) => IcpMethod::PointToPlane,
        Ok(proto::IcpMethod::PointToPoint) => IcpMethod::PointToPoint,
        Err(_) => return Err(field(&f("icpMethod"), format!("unknown value {}", p.icp_method))),
    };
    if let Some(m) = fraction(&f("minFitness"), p.min_fitness)? {
        r.gate.min_fitness = m;
    }
    r.gate.max_rmse_mm = scale(&f("maxRmseMm"), p.max_rmse_mm)?;
    if let Some(m) = fraction(&f("maxSeeThrough"), p.max_see_through)? {
        r.gate.max_see_through = m;
    }
    if let Some(m) = fraction(&f("minSupport"), p.min_support)? {
        r.gate.min_support = m;
    }
    if let Some(m) = fraction(&f("maxSeeThroughRegion"), p.max_see_through_region)? {
        r.gate.max_see_through_region = m;
    }
    if p.max_iterations != 0 {
        r.max_iterations = p.max_iterations as usize;
        r.sac_ia.iterations = p.max_iterations as usize;
    }
    if let Some(vp) = &p.viewpoint {
        if ![vp.x, vp.y, vp.z].iter().all(|x| x.is_finite()) {
            return Err(field(&f("viewpoint"), "must be finite"));
        }
        r.viewpoint = [vp.x, vp.y, vp.z];
    }
    d.difference_threshold_mm = scale(&f("differenceThresholdMm"), p.difference_threshold_mm)?;
    d.cluster_distance_mm = scale(&f("clusterDistanceMm"), p.cluster_distance_mm)?;
    d.support_margin_mm = scale(&f("supportMarginMm"), p.support_margin_mm)?;
    if p.min_cluster_points != 0 {
        d.min_cluster_points = Some(p.min_cluster_points as usize);
    }
    if p.min_facing_cos != 0.0 {
        if !(p.min_facing_cos >= -1.0 && p.min_facing_cos < 1.0) {
            return Err(field(
                &f("minFacingCos"),
                format!(
                    "{} is not allowed: give a cosine in [-1, 1), -1 to disable, 0 for the default",
                    p.min_facing_cos
                ),
            ));
        }
        d.min_facing_cos = p.min_facing_cos;
    }
    if let Some(e) = scale(&f("minClusterExtentMm"), p.min_cluster_extent_mm)? {
        d.min_cluster_extent_mm = e;
    }
    let spacing = scale(&f("pathSpacingMm"), p.path_spacing_mm)?;
    d.path = match proto::PathMethod::try_from(p.path_method) {
        Ok(proto::PathMethod::Paper) => {
            PathMode::Paper { slices: if p.path_slices == 0 { 6 } else { p.path_slices as usize } }
        }
        Ok(proto::PathMethod::Unspecified | proto::PathMethod::Refined) => match (spacing, p.path_slices) {
            (Some(s), _) => PathMode::Refined { spacing_mm: s },
            (None, 0) => PathMode::Refined { spacing_mm: 2.5 },
            // a slice count on the refined path: spread that many stations
            (None, n) => PathMode::Paper { slices: n as usize },
        },
        Err(_) => return Err(field(&f("pathMethod"), format!("unknown value {}", p.path_method))),
    };
    Ok(d)
}

fn vec3(v: &nalgebra::Vector3<f64>) -> proto::Vec3 {
    proto::Vec3 { x: v.x, y: v.y, z: v.z }
}

fn path_point(p: &PathPoint) -> proto::PathPoint {
    proto::PathPoint {
        position: Some(vec3(&p.position)),
        normal: Some(vec3(&p.normal)),
        tangent: Some(vec3(&p.tangent)),
        excess_mm: p.excess_mm,
    }
}

fn target(t: &MachiningTarget) -> proto::MachiningTarget {
    proto::MachiningTarget {
        path: t.path.iter().map(path_point).collect(),
        path_base: Vec::new(),
        points: t.points as u64,
        max_excess_mm: t.max_excess_mm,
        length_mm: t.length_mm,
        width_mm: t.width_mm,
    }
}

/// Domain registration → wire `Registration` (the pose, its figures, the sample's
/// symmetries and the rival pose the ambiguity test weighed).
pub fn registration(reg: &Registration) -> proto::Registration {
    proto::Registration {
        sample_to_scan: iso_to_row_major(&reg.scan_from_sample).to_vec(),
        fitness: reg.quality.fitness,
        inlier_rmse_mm: reg.quality.inlier_rmse_mm,
        iterations: reg.iterations as u32,
        converged: reg.converged,
        correspondences: reg.quality.inliers as u64,
        coarse_fitness: reg.coarse.fitness,
        coarse_rmse_mm: reg.coarse.rmse_mm,
        local_fitness: reg.quality.local_fitness,
        noise_mm: reg.quality.noise_mm,
        support: reg.quality.support,
        see_through: reg.quality.see_through,
        see_through_region: reg.quality.see_through_region,
        symmetric: reg.symmetries.iter().any(|s| s.is_exact()),
        symmetries: reg
            .symmetries
            .iter()
            .map(|s| proto::SampleSymmetry {
                motion: iso_to_row_major(&s.motion).to_vec(),
                fitness: s.fitness,
                exact: s.is_exact(),
            })
            .collect(),
        clutter: reg.quality.clutter(),
        support_plane: reg.quality.support_plane,
        runner_up_to_scan: reg.runner_up.map(|p| iso_to_row_major(&p).to_vec()).unwrap_or_default(),
    }
}

/// Domain result → wire `DetectResponse` (scanner frame; `path_base` left empty).
/// `load_ms` is the time spent reading inputs, if any.
pub fn detect_response(r: &DetectResult, params: &DetectParams, load_ms: f64) -> proto::DetectResponse {
    let reg = &r.registration;
    let t = &reg.timings;
    let used = proto::DetectParams {
        voxel_mm: reg.scales.voxel_mm,
        normal_radius_mm: reg.scales.normal_radius_mm,
        feature_radius_mm: reg.scales.feature_radius_mm,
        icp_max_distance_mm: reg.scales.icp_max_distance_mm,
        difference_threshold_mm: r.scales.difference_threshold_mm,
        cluster_distance_mm: r.scales.cluster_distance_mm,
        min_cluster_points: r.scales.min_cluster_points as u32,
        min_cluster_extent_mm: params.min_cluster_extent_mm,
        path_slices: match params.path {
            PathMode::Paper { slices } => slices as u32,
            PathMode::Refined { .. } => 0,
        },
        path_spacing_mm: match params.path {
            PathMode::Refined { spacing_mm } => spacing_mm,
            PathMode::Paper { .. } => 0.0,
        },
        seed: params.registration.seed,
        coarse_method: match params.registration.coarse {
            CoarseMethod::Ransac => proto::CoarseMethod::Ransac as i32,
            CoarseMethod::SacIa => proto::CoarseMethod::SacIa as i32,
        },
        icp_method: match params.registration.icp {
            IcpMethod::PointToPlane => proto::IcpMethod::PointToPlane as i32,
            IcpMethod::PointToPoint => proto::IcpMethod::PointToPoint as i32,
        },
        path_method: match params.path {
            PathMode::Paper { .. } => proto::PathMethod::Paper as i32,
            PathMode::Refined { .. } => proto::PathMethod::Refined as i32,
        },
        min_fitness: params.registration.gate.min_fitness,
        max_rmse_mm: params.registration.gate.max_rmse_for(&reg.quality),
        max_see_through: params.registration.gate.max_see_through,
        min_support: params.registration.gate.min_support,
        max_see_through_region: params.registration.gate.max_see_through_region,
        min_facing_cos: params.min_facing_cos,
        max_iterations: params.registration.max_iterations as u32,
        support_margin_mm: r.scales.support_margin_mm,
        viewpoint: Some(proto::Vec3 {
            x: params.registration.viewpoint[0],
            y: params.registration.viewpoint[1],
            z: params.registration.viewpoint[2],
        }),
    };
    proto::DetectResponse {
        registration: Some(registration(reg)),
        targets: r.targets.iter().map(target).collect(),
        difference_points: r.difference_points as u64,
        timings: Some(proto::StageTimings {
            load_ms,
            downsample_ms: t.downsample_ms,
            normals_ms: t.normals_ms,
            features_ms: t.features_ms,
            coarse_ms: t.coarse_ms,
            icp_ms: t.icp_ms,
            difference_ms: r.timings.difference_ms,
            targets_ms: r.timings.targets_ms,
            total_ms: r.timings.total_ms + load_ms,
        }),
        calibration_id: String::new(),
        params_used: Some(used),
        deviation: Vec::new(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bad_fields_are_named() {
        let p = proto::DetectParams { voxel_mm: -1.0, ..Default::default() };
        let e = detect_params(&p, "params.").unwrap_err();
        assert_eq!(e.field, "params.voxelMm");
        let p = proto::DetectParams { min_fitness: 1.5, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap_err().field, "minFitness");
        let p = proto::DetectParams { max_see_through: -0.1, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap_err().field, "maxSeeThrough");
        let p = proto::DetectParams { max_see_through: 0.5, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap().registration.gate.max_see_through, 0.5);
        let p = proto::DetectParams { max_see_through_region: 1.5, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap_err().field, "maxSeeThroughRegion");
        let p = proto::DetectParams { max_see_through_region: 0.05, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap().registration.gate.max_see_through_region, 0.05);
        let p = proto::DetectParams { min_facing_cos: 1.5, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap_err().field, "minFacingCos");
        let p = proto::DetectParams { min_facing_cos: -1.0, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap().min_facing_cos, -1.0);
        assert_eq!(detect_params(&proto::DetectParams::default(), "").unwrap().min_facing_cos, 0.05);
        let p = proto::DetectParams { coarse_method: 9, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap_err().field, "coarseMethod");
        let p = proto::DetectParams { difference_threshold_mm: f64::NAN, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap_err().field, "differenceThresholdMm");
    }

    #[test]
    fn zeros_mean_defaults() {
        let d = detect_params(&proto::DetectParams::default(), "").unwrap();
        assert_eq!(d, DetectParams::default());
        let p = proto::DetectParams { path_method: proto::PathMethod::Paper as i32, ..Default::default() };
        assert_eq!(detect_params(&p, "").unwrap().path, PathMode::Paper { slices: 6 });
    }
}
