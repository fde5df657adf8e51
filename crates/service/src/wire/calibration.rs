//! Wire ↔ domain conversions of Calibrate, Transform and clouds given as [`proto::PointCloud`].

use super::{field, FieldError};
use crate::proto;
use grindvis_core::calibration::sphere::SphereFit;
use grindvis_core::calibration::{
    CalibrateOptions, Calibration, CalibrationReport, MdhDeviation, Method, Observation, ResidualStats,
};
use grindvis_core::cloud::PointCloud;
use grindvis_core::math::{iso_from_row_major, iso_to_row_major, Pt3, Vec3};

/// Loads the cloud behind a `path` source; the caller decides where paths may point (the CLI:
/// relative to a base directory, the service: strictly inside its scan directory).
pub type PathLoader<'a> = &'a dyn Fn(&str, &str) -> Result<PointCloud, FieldError>;

/// A cloud as an inline wire `PointCloud` (packed points, and normals when it has them).
pub fn inline_cloud(c: &PointCloud) -> proto::PointCloud {
    proto::PointCloud {
        source: Some(proto::point_cloud::Source::Points(proto::PackedPoints::from_cloud(c))),
        ..Default::default()
    }
}

/// A [`proto::PointCloud`] (inline points, file bytes, or a path through `load_path`).
pub fn cloud(c: &proto::PointCloud, name: &str, load_path: PathLoader<'_>) -> Result<PointCloud, FieldError> {
    use proto::point_cloud::Source;
    match &c.source {
        Some(Source::Points(p)) => p.clone().into_cloud(&format!("{name}.points")),
        Some(Source::File(bytes)) => grindvis_io::read_bytes(bytes, None)
            .map(|l| l.cloud)
            .map_err(|e| field(&format!("{name}.file"), e.to_string())),
        Some(Source::Path(path)) => load_path(path, &format!("{name}.path")),
        None => Err(field(name, "is empty: give points, path or file")),
    }
}

fn vec3(v: &Option<proto::Vec3>, name: &str) -> Result<Pt3, FieldError> {
    let v = v.as_ref().ok_or_else(|| field(name, "is missing"))?;
    let p = Pt3::new(v.x, v.y, v.z);
    if p.coords.iter().all(|c| c.is_finite()) {
        Ok(p)
    } else {
        Err(field(name, "has a NaN or infinite coordinate"))
    }
}

fn to_vec3(p: &Vec3) -> proto::Vec3 {
    proto::Vec3 { x: p.x, y: p.y, z: p.z }
}

/// Where an observation's sphere center comes from.
#[derive(Debug, Clone, Copy)]
pub enum SphereSource<'a> {
    /// Fitted already (`centerScanner`, mm, scanner frame).
    Center(Pt3),
    /// A cloud of the sphere cap to fit (`sphereCloud`).
    Cloud(&'a proto::PointCloud),
}

/// One observation of a `CalibrateRequest`, converted and checked, its sphere cloud (if any)
/// not yet loaded or fitted.
#[derive(Debug, Clone)]
pub struct ObservationInput<'a> {
    /// The robot's joint readings (degrees).
    pub joints_deg: Vec<f64>,
    /// The sphere center, or the cloud to fit it in.
    pub sphere: SphereSource<'a>,
    /// The laser tracker's sphere center in the base frame (mm).
    pub center_base: Pt3,
    /// The observation's label.
    pub label: String,
}

/// The observations of a `CalibrateRequest` and the known sphere radius (`None`: fit it).
///
/// # Errors
/// A [`FieldError`] naming the first field that is missing or out of range.
pub fn observation_inputs(
    req: &proto::CalibrateRequest,
) -> Result<(Vec<ObservationInput<'_>>, Option<f64>), FieldError> {
    use proto::sphere_observation::Scanner;
    let r = req.sphere_radius_mm;
    if !(r == 0.0 || (r.is_finite() && r > 0.0 && r < 1000.0)) {
        return Err(field(
            "sphereRadiusMm",
            format!("{r} is not allowed: give the target sphere's radius in mm, or 0 to fit it"),
        ));
    }
    let mut out = Vec::with_capacity(req.observations.len());
    for (i, o) in req.observations.iter().enumerate() {
        let name = format!("observations[{i}]");
        let joints = o.joints.as_ref().ok_or_else(|| field(&format!("{name}.joints"), "is missing"))?;
        let sphere = match &o.scanner {
            Some(Scanner::CenterScanner(v)) => SphereSource::Center(vec3(&Some(*v), &format!("{name}.centerScanner"))?),
            Some(Scanner::SphereCloud(c)) => SphereSource::Cloud(c),
            None => return Err(field(&name, "needs centerScanner or sphereCloud")),
        };
        out.push(ObservationInput {
            joints_deg: joints.joints_deg.clone(),
            sphere,
            center_base: vec3(&o.center_base, &format!("{name}.centerBase"))?,
            label: o.label.clone(),
        });
    }
    Ok((out, (r > 0.0).then_some(r)))
}

/// A sphere fit on the wire.
pub fn sphere_fit_result(observation: u32, f: &SphereFit) -> proto::SphereFitResult {
    proto::SphereFitResult {
        observation,
        center: Some(to_vec3(&f.center.coords)),
        radius_mm: f.radius_mm,
        rms_mm: f.rms_mm,
        inliers: f.inliers as u32,
        outliers: f.outliers as u32,
        cap_angle_deg: f.cap_angle_deg,
    }
}

/// Solver options of a `CalibrateRequest`.
pub fn calibrate_options(req: &proto::CalibrateRequest) -> Result<CalibrateOptions, FieldError> {
    let method = match proto::CalibrationMethod::try_from(req.method) {
        Ok(proto::CalibrationMethod::Unspecified | proto::CalibrationMethod::Iterative) => Method::Iterative,
        Ok(proto::CalibrationMethod::PaperLinear) => Method::PaperLinear,
        Err(_) => {
            return Err(field(
                "method",
                format!("{} is not a CalibrationMethod (ITERATIVE or PAPER_LINEAR)", req.method),
            ))
        }
    };
    let d = CalibrateOptions::default();
    Ok(CalibrateOptions {
        method,
        coarse_indices: req.coarse_indices.iter().map(|&i| i as usize).collect(),
        base_correction: req.base_correction,
        robust: !req.without_outlier_rejection,
        prior: !req.without_prior,
        outlier_k: if req.outlier_sigmas == 0.0 { d.outlier_k } else { req.outlier_sigmas },
        suggest_poses: req.suggest_poses as usize,
        working_volume: (!req.working_volume.is_empty())
            .then(|| req.working_volume.iter().map(|r| [r.min_deg, r.max_deg]).collect()),
        ..d
    })
}

fn stats(s: &ResidualStats) -> proto::ResidualStats {
    proto::ResidualStats { mean_mm: s.mean_mm, rms_mm: s.rms_mm, max_mm: s.max_mm, std_mm: s.std_mm }
}

/// A domain calibration on the wire; `id`, `created`, `active` and `note` come from the store.
pub fn calibration_to_proto(c: &Calibration) -> proto::Calibration {
    proto::Calibration {
        scanner_to_mount: iso_to_row_major(&c.mount_from_scanner).to_vec(),
        scanner_to_mount_coarse: iso_to_row_major(&c.mount_from_scanner_coarse).to_vec(),
        mdh_deltas: c
            .mdh_deltas
            .iter()
            .map(|d| proto::MdhDelta {
                joint: d.joint,
                d_alpha_deg: d.d_alpha_deg,
                d_a_mm: d.d_a_mm,
                d_d_mm: d.d_d_mm,
                d_theta_deg: d.d_theta_deg,
                d_beta_deg: d.d_beta_deg,
            })
            .collect(),
        robot_model: c.robot_model.clone(),
        base_correction: c.base_correction.map(|b| iso_to_row_major(&b).to_vec()).unwrap_or_default(),
        ..proto::Calibration::default()
    }
}

/// A wire calibration → the domain one, validating the transforms.
pub fn calibration_from_proto(c: &proto::Calibration, name: &str) -> Result<Calibration, FieldError> {
    let iso = |v: &[f64], f: &str| {
        iso_from_row_major(v)
            .ok_or_else(|| field(&format!("{name}{f}"), "must be 16 finite row-major doubles of a rigid transform"))
    };
    let mut deltas = Vec::with_capacity(c.mdh_deltas.len());
    for (i, d) in c.mdh_deltas.iter().enumerate() {
        let vals = [d.d_alpha_deg, d.d_a_mm, d.d_d_mm, d.d_theta_deg, d.d_beta_deg];
        if !vals.iter().all(|v| v.is_finite()) || d.joint == 0 {
            return Err(field(&format!("{name}mdhDeltas[{i}]"), "needs a joint ≥ 1 and finite deviations"));
        }
        deltas.push(MdhDeviation {
            joint: d.joint,
            d_alpha_deg: d.d_alpha_deg,
            d_a_mm: d.d_a_mm,
            d_d_mm: d.d_d_mm,
            d_theta_deg: d.d_theta_deg,
            d_beta_deg: d.d_beta_deg,
        });
    }
    let mount_from_scanner = iso(&c.scanner_to_mount, "scannerToMount")?;
    Ok(Calibration {
        mount_from_scanner,
        mount_from_scanner_coarse: if c.scanner_to_mount_coarse.is_empty() {
            mount_from_scanner
        } else {
            iso(&c.scanner_to_mount_coarse, "scannerToMountCoarse")?
        },
        mdh_deltas: deltas,
        base_correction: if c.base_correction.is_empty() {
            None
        } else {
            Some(iso(&c.base_correction, "baseCorrection")?)
        },
        robot_model: c.robot_model.clone(),
    })
}

/// A calibration report on the wire.
pub fn calibrate_response(r: &CalibrationReport, sphere_fits: Vec<proto::SphereFitResult>) -> proto::CalibrateResponse {
    let id = &r.identifiability;
    proto::CalibrateResponse {
        calibration: Some(calibration_to_proto(&r.calibration)),
        coarse: Some(stats(&r.coarse)),
        fit: Some(stats(&r.fit)),
        residuals_mm: r.residuals_mm.clone(),
        identifiability: Some(proto::Identifiability {
            rank: id.rank as u32,
            condition_number: id.condition_number,
            fixed: id
                .fixed
                .iter()
                .map(|f| proto::FixedParameter { name: f.name.clone(), reason: f.reason.clone() })
                .collect(),
            parameters: id.parameters as u32,
        }),
        cross_validation: r.cross_validation.as_ref().map(stats),
        estimates: r
            .estimates
            .iter()
            .map(|e| proto::ParameterEstimate { name: e.name.clone(), value: e.value, std: e.std })
            .collect(),
        iterations: r.iterations as u32,
        sphere_fits,
        dropped: r
            .dropped
            .iter()
            .map(|d| proto::DroppedObservation {
                index: d.index as u32,
                label: d.label.clone(),
                residual_mm: d.residual_mm,
                sigmas: d.sigmas,
            })
            .collect(),
        predicted: r.predicted.map(|p| proto::PredictedError {
            mean_mm: p.mean_mm,
            max_mm: p.max_mm,
            floor_mean_mm: p.floor_mean_mm,
            floor_max_mm: p.floor_max_mm,
            parameter_max_mm: p.parameter_max_mm,
            grid_points: p.grid_points as u32,
        }),
        weak_directions: r
            .weak_directions
            .iter()
            .map(|w| proto::WeakDirection {
                ratio: w.ratio,
                terms: w
                    .terms
                    .iter()
                    .map(|(name, c)| proto::WeakTerm { name: name.clone(), coefficient: *c })
                    .collect(),
                description: w.description.clone(),
                effect_mm: w.effect_mm,
            })
            .collect(),
        suggested_poses: r
            .suggested_poses
            .iter()
            .map(|s| proto::SuggestedPose {
                joints: Some(proto::JointState { joints_deg: s.joints_deg.clone() }),
                sphere_base: Some(to_vec3(&s.sphere_base.coords)),
                center_scanner: Some(to_vec3(&s.center_scanner.coords)),
                predicted_max_mm: s.predicted_max_mm,
            })
            .collect(),
        warnings: r.warnings.clone(),
    }
}

/// The inputs of a Transform: joint readings (degrees), points (mm) and normals.
#[derive(Debug, Clone, PartialEq)]
pub struct TransformInputs {
    /// Joint readings in degrees.
    pub joints_deg: Vec<f64>,
    /// Scanner-frame points, mm.
    pub points: Vec<Pt3>,
    /// Scanner-frame normals (none, or one per point).
    pub normals: Vec<Vec3>,
}

/// Points and normals of a `TransformRequest` (normals: none, or one per point).
pub fn transform_inputs(req: &proto::TransformRequest) -> Result<TransformInputs, FieldError> {
    let joints = req.joints.as_ref().ok_or_else(|| field("joints", "is missing"))?.joints_deg.clone();
    let mut points = Vec::with_capacity(req.points.len());
    for (i, p) in req.points.iter().enumerate() {
        points.push(vec3(&Some(*p), &format!("points[{i}]"))?);
    }
    let mut normals = Vec::with_capacity(req.normals.len());
    for (i, n) in req.normals.iter().enumerate() {
        normals.push(vec3(&Some(*n), &format!("normals[{i}]"))?.coords);
    }
    Ok(TransformInputs { joints_deg: joints, points, normals })
}

/// A Transform result on the wire.
pub fn transform_response(
    points: &[Pt3],
    normals: &[Vec3],
    t: &grindvis_core::math::Iso3,
    id: &str,
) -> proto::TransformResponse {
    proto::TransformResponse {
        points: points.iter().map(|p| to_vec3(&p.coords)).collect(),
        normals: normals.iter().map(to_vec3).collect(),
        scanner_to_base: iso_to_row_major(t).to_vec(),
        calibration_id: id.to_string(),
    }
}

/// Calibration observations (sphere centers already fitted) as a wire `CalibrateRequest`:
/// what a client sends for them, e.g. from a simulated cell.
pub fn calibrate_request<'a>(observations: impl IntoIterator<Item = &'a Observation>) -> proto::CalibrateRequest {
    let v3 = |p: &grindvis_core::math::Pt3| proto::Vec3 { x: p.x, y: p.y, z: p.z };
    proto::CalibrateRequest {
        observations: observations
            .into_iter()
            .map(|o| proto::SphereObservation {
                joints: Some(proto::JointState { joints_deg: o.joints_deg.clone() }),
                scanner: Some(proto::sphere_observation::Scanner::CenterScanner(v3(&o.center_scanner))),
                center_base: Some(v3(&o.center_base)),
                label: o.label.clone(),
            })
            .collect(),
        ..Default::default()
    }
}
