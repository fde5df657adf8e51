//! Transform (paper eq. 1): scanner-frame points and normals into the robot base frame,
//! `ᴮX = C · ᴮ₄T(q; nominal + Δ) · ⁴ₛT · ˢX`; normals are rotated, never translated.

use super::Calibration;
use crate::math::{Iso3, Pt3, Vec3};
use crate::robot::kinematics::PER_JOINT;
use crate::robot::{base_from_mount, nominal_params, JointError, RobotModel};

/// A Transform that cannot be computed, naming what to fix.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum TransformError {
    /// Joint readings that do not fit the model.
    #[error("joints.jointsDeg: {0}")]
    Joints(#[from] JointError),
    /// The calibration was made for another robot model.
    #[error("calibration: was made for robot model `{calibration}`, but the loaded model is `{loaded}`")]
    OtherRobot {
        /// The robot model the calibration names.
        calibration: String,
        /// The robot model the service runs with.
        loaded: String,
    },
    /// The calibration has deviations for more joints than lie below the scanner mount.
    #[error("calibration: has MDH deviations for {deltas} joints, the model's scanner mount is joint {mount_joint}")]
    TooManyDeviations {
        /// Joints with deviations.
        deltas: usize,
        /// The joint carrying the scanner.
        mount_joint: usize,
    },
    /// A deviation names a joint the model does not have.
    #[error("calibration: MDH deviation for joint {joint} outside 1..={joints}")]
    UnknownJoint {
        /// The joint named.
        joint: usize,
        /// Joints in the model.
        joints: usize,
    },
    /// Normals given, but not one per point.
    #[error("normals: {normals} normals for {points} points; give one per point or none")]
    NormalCount {
        /// Normals given.
        normals: usize,
        /// Points given.
        points: usize,
    },
    /// A normal that cannot be made unit length.
    #[error("normals[{0}] is zero, NaN or infinite")]
    BadNormal(usize),
    /// A point is NaN or infinite.
    #[error("points[{0}]: has a NaN or infinite coordinate")]
    Point(usize),
}

/// `base_from_scanner` for joint readings `joints_deg` (degrees, one per model joint).
pub fn base_from_scanner(model: &RobotModel, cal: &Calibration, joints_deg: &[f64]) -> Result<Iso3, TransformError> {
    model.check_joints(joints_deg)?;
    if cal.robot_model != model.name {
        return Err(TransformError::OtherRobot { calibration: cal.robot_model.clone(), loaded: model.name.clone() });
    }
    if cal.mdh_deltas.len() > model.mount_joint {
        return Err(TransformError::TooManyDeviations { deltas: cal.mdh_deltas.len(), mount_joint: model.mount_joint });
    }
    let mut params = nominal_params(model);
    for d in &cal.mdh_deltas {
        let j = d.joint as usize;
        if j == 0 || j > params.len() {
            return Err(TransformError::UnknownJoint { joint: j, joints: params.len() });
        }
        let v = d.to_internal();
        for k in 0..PER_JOINT {
            params[j - 1][k] += v[k];
        }
    }
    let q: Vec<f64> = joints_deg.iter().map(|d| d.to_radians()).collect();
    let base = cal.base_correction.unwrap_or_else(Iso3::identity);
    Ok(base * base_from_mount(&params, &q) * cal.mount_from_scanner)
}

/// Transforms points (and normals, one per point or none) from the scanner frame into the
/// base frame. Returns the points, the unit normals and `base_from_scanner`.
pub fn transform_points(
    model: &RobotModel,
    cal: &Calibration,
    joints_deg: &[f64],
    points: &[Pt3],
    normals: &[Vec3],
) -> Result<(Vec<Pt3>, Vec<Vec3>, Iso3), TransformError> {
    if !normals.is_empty() && normals.len() != points.len() {
        return Err(TransformError::NormalCount { normals: normals.len(), points: points.len() });
    }
    if let Some(i) = points.iter().position(|p| !p.coords.iter().all(|v| v.is_finite())) {
        return Err(TransformError::Point(i));
    }
    if let Some(i) = normals.iter().position(|n| !(n.iter().all(|v| v.is_finite()) && n.norm() > 1e-12)) {
        return Err(TransformError::BadNormal(i));
    }
    let t = base_from_scanner(model, cal, joints_deg)?;
    let pts = points.iter().map(|p| t * p).collect();
    let nrm = normals.iter().map(|n| (t.rotation * n).normalize()).collect();
    Ok((pts, nrm, t))
}
