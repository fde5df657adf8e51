//! Coarse calibration: the paper's three-point method (eq. 7–8) and the default
//! least-squares rigid fit of all mount-frame pairs.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion};

use super::{CalibrationError, Observation};
use crate::math::{Iso3, Pt3, Vec3};
use crate::registration::kabsch::rigid_fit;
use crate::robot::{base_from_mount, JointParams};

/// Smallest angle (degrees) the three coarse points must span at the first point.
const MIN_SPREAD_DEG: f64 = 5.0;

/// The frame `P` of three points (paper sec. 3.7 step 2): origin `o`, x towards `a`, z normal
/// to the plane of `o, a, b`. Returns `outer_from_frame`, or `None` when they are collinear
/// (the angle at `o` is below 5°, or two points closer than 1 mm).
pub fn three_point_frame(o: &Pt3, a: &Pt3, b: &Pt3) -> Option<Iso3> {
    let (oa, ob) = (a - o, b - o);
    if oa.norm() < 1.0 || ob.norm() < 1.0 || (b - a).norm() < 1.0 {
        return None;
    }
    let sin = oa.cross(&ob).norm() / (oa.norm() * ob.norm());
    if sin < MIN_SPREAD_DEG.to_radians().sin() {
        return None;
    }
    let x = oa.normalize();
    let z = oa.cross(&ob).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Some(Iso3::from_parts(o.coords.into(), UnitQuaternion::from_rotation_matrix(&r)))
}

/// Paper eq. 8: `⁴ₛT = ᴮ₄T⁻¹ · P_B · P_S⁻¹` from three observations taken at one robot pose.
///
/// `indices` are positions in `obs` (`coarseIndices` on the wire); the three must share
/// their joint readings (within 0.001°) and their sphere centers must not be collinear.
pub fn three_point(params: &[JointParams], obs: &[Observation], indices: &[usize]) -> Result<Iso3, CalibrationError> {
    let [i, j, k] = <[usize; 3]>::try_from(indices).map_err(|_| {
        CalibrationError::field("coarseIndices", format!("needs exactly 3 indices, got {}", indices.len()))
    })?;
    for &x in &[i, j, k] {
        if x >= obs.len() {
            return Err(CalibrationError::field(
                "coarseIndices",
                format!("index {x} is out of range: there are {} observations", obs.len()),
            ));
        }
    }
    if i == j || j == k || i == k {
        return Err(CalibrationError::field("coarseIndices", "the three indices must differ"));
    }
    let same_pose = |a: &[f64], b: &[f64]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3);
    if !same_pose(&obs[i].joints_deg, &obs[j].joints_deg) || !same_pose(&obs[i].joints_deg, &obs[k].joints_deg) {
        return Err(CalibrationError::field(
            "coarseIndices",
            "the three-point method needs three observations taken at one robot pose (equal joint readings)",
        ));
    }
    let collinear = |what: &str| {
        CalibrationError::field(
            "coarseIndices",
            format!(
                "the three sphere positions are (nearly) collinear in the {what} frame; place the sphere at three \
                 positions spanning a triangle (angle ≥ {MIN_SPREAD_DEG}°, sides ≥ 1 mm)"
            ),
        )
    };
    let ps = three_point_frame(&obs[i].center_scanner, &obs[j].center_scanner, &obs[k].center_scanner)
        .ok_or_else(|| collinear("scanner"))?;
    let pb = three_point_frame(&obs[i].center_base, &obs[j].center_base, &obs[k].center_base)
        .ok_or_else(|| collinear("base"))?;
    let q: Vec<f64> = obs[i].joints_deg.iter().map(|d| d.to_radians()).collect();
    let t = base_from_mount(params, &q);
    Ok(t.inverse() * pb * ps.inverse())
}

/// Default coarse start: the least-squares rigid fit (Kabsch) of every observation's scanner
/// center to its tracker center brought into the mount frame by the nominal kinematics,
/// `ᴮ₄T(qᵢ)⁻¹ · ᴮXᵢ`. Uses all observations, so it averages noise the three-point method
/// keeps.
pub fn least_squares(params: &[JointParams], obs: &[Observation]) -> Result<Iso3, CalibrationError> {
    let pairs: Vec<(Pt3, Pt3, f64)> = obs
        .iter()
        .map(|o| {
            let q: Vec<f64> = o.joints_deg.iter().map(|d| d.to_radians()).collect();
            (o.center_scanner, base_from_mount(params, &q).inverse() * o.center_base, 1.0)
        })
        .collect();
    rigid_fit(pairs.iter().copied()).ok_or_else(|| {
        CalibrationError::field(
            "observations",
            "the sphere centers in the scanner frame are (nearly) collinear; observe the sphere at several \
             positions that span the scanner's field of view in all three directions",
        )
    })
}

/// Spread of the scanner-frame centers: the smallest singular value of their scatter, mm.
pub fn scanner_spread(obs: &[Observation]) -> f64 {
    if obs.is_empty() {
        return 0.0;
    }
    let mean = obs.iter().fold(Vec3::zeros(), |s, o| s + o.center_scanner.coords) / obs.len() as f64;
    let mut cov = Matrix3::zeros();
    for o in obs {
        let d = o.center_scanner.coords - mean;
        cov += d * d.transpose();
    }
    (cov.symmetric_eigenvalues().min().max(0.0) / obs.len() as f64).sqrt()
}
