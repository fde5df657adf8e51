//! Forward kinematics of the mount frame and analytic point Jacobians (paper eq. 7, 12–14).
//!
//! Each joint `i` (1-based) has five MDH parameters stored in the order of
//! the wire `MdhDelta`: `[α_{i−1}, a_{i−1}, d_i, θ_i, β_i]` (radians and mm inside), and
//! `ⁱ⁻¹ᵢT = RotX(α) · TransX(a) · RotY(β) · RotZ(θ + q) · TransZ(d)`.

use nalgebra::{Translation3, UnitQuaternion, Vector3};

use super::model::RobotModel;
use crate::math::{Iso3, Pt3, Vec3};

/// Index of `α_{i−1}` in a joint's parameter array.
pub const ALPHA: usize = 0;
/// Index of `a_{i−1}`.
pub const A: usize = 1;
/// Index of `d_i`.
pub const D: usize = 2;
/// Index of `θ_i`.
pub const THETA: usize = 3;
/// Index of `β_i`.
pub const BETA: usize = 4;
/// MDH parameters per joint.
pub const PER_JOINT: usize = 5;

/// MDH parameters of one joint, `[α (rad), a (mm), d (mm), θ (rad), β (rad)]`.
pub type JointParams = [f64; PER_JOINT];

/// The transform `ⁱ⁻¹ᵢT` of one joint at reading `q` (radians), i.e. `frame_i_to_frame_{i−1}`.
pub fn joint_transform(p: &JointParams, q_rad: f64) -> Iso3 {
    let rx = Iso3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::x_axis(), p[ALPHA]));
    let tx = Iso3::translation(p[A], 0.0, 0.0);
    let ry = Iso3::from_parts(Translation3::identity(), UnitQuaternion::from_axis_angle(&Vector3::y_axis(), p[BETA]));
    let rz = Iso3::from_parts(
        Translation3::identity(),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p[THETA] + q_rad),
    );
    let tz = Iso3::translation(0.0, 0.0, p[D]);
    rx * tx * ry * rz * tz
}

/// Nominal MDH table of a model up to its mount joint, in radians and mm.
pub fn nominal_params(model: &RobotModel) -> Vec<JointParams> {
    model.joints[..model.mount_joint]
        .iter()
        .map(|j| [j.alpha_deg.to_radians(), j.a_mm, j.d_mm, j.theta_deg.to_radians(), j.beta_deg.to_radians()])
        .collect()
}

/// `ᴮ₄T` (paper eq. 7): the mount frame in the base frame for joint readings `q_rad`
/// (one per entry of `params`; extra readings are ignored).
pub fn base_from_mount(params: &[JointParams], q_rad: &[f64]) -> Iso3 {
    params.iter().zip(q_rad).fold(Iso3::identity(), |t, (p, &q)| t * joint_transform(p, q))
}

/// A base-frame point and its derivatives with respect to every MDH parameter of the chain.
#[derive(Debug, Clone)]
pub struct PointJacobian {
    /// The point in the base frame, mm.
    pub point: Pt3,
    /// `∂point/∂p` per joint, in the order of [`JointParams`] (mm per rad or mm per mm).
    pub d_params: Vec<[Vec3; PER_JOINT]>,
    /// `ᴮ₄T` at this reading.
    pub base_from_mount: Iso3,
}

/// Forward kinematics of a mount-frame point and its analytic Jacobian with respect to all
/// MDH parameters (the columns of `Qᵢ Mᵢ` in paper eq. 14, derived exactly rather than via
/// differential transforms).
///
/// Each elementary motion of `ⁱ⁻¹ᵢT` contributes `axis × (X − origin)` (rotations) or `axis`
/// (translations), with axis and origin of the intermediate frame it acts in.
pub fn point_jacobian(params: &[JointParams], q_rad: &[f64], x_mount: &Pt3) -> PointJacobian {
    // Intermediate frames per joint: (x axis and origin of F_{i−1}), (y axis and origin
    // after RotX·TransX), (z axis and origin after RotY).
    let mut frames: Vec<[(Vec3, Vec3); 3]> = Vec::with_capacity(params.len());
    let mut t = Iso3::identity();
    for (p, &q) in params.iter().zip(q_rad) {
        let fx = (t.rotation * Vec3::x(), t.translation.vector);
        let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), p[ALPHA]);
        let t1 = t * Iso3::from_parts(Translation3::new(p[A], 0.0, 0.0), rx);
        // Iso3 from_parts applies rotation first, then translation: RotX·TransX means the
        // translation is along x, which RotX leaves unchanged, so the order is immaterial.
        let fy = (t1.rotation * Vec3::y(), t1.translation.vector);
        let ry = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), p[BETA]);
        let t2 = t1 * Iso3::from_parts(Translation3::identity(), ry);
        let fz = (t2.rotation * Vec3::z(), t2.translation.vector);
        let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), p[THETA] + q);
        t = t2 * Iso3::from_parts(Translation3::identity(), rz) * Iso3::translation(0.0, 0.0, p[D]);
        frames.push([fx, fy, fz]);
    }
    let x = t * x_mount;
    let xv = x.coords;
    let d_params = frames
        .iter()
        .map(|[(ax, ox), (ay, oy), (az, oz)]| {
            let mut col = [Vec3::zeros(); PER_JOINT];
            col[ALPHA] = ax.cross(&(xv - ox));
            col[A] = *ax;
            col[BETA] = ay.cross(&(xv - oy));
            col[THETA] = az.cross(&(xv - oz));
            col[D] = *az;
            col
        })
        .collect();
    PointJacobian { point: x, d_params, base_from_mount: t }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn planar_two_link(l1: f64) -> Vec<JointParams> {
        vec![[0.0, 0.0, 0.0, 0.0, 0.0], [0.0, l1, 0.0, 0.0, 0.0]]
    }

    #[test]
    fn planar_two_link_matches_hand_computation() {
        let params = planar_two_link(300.0);
        for (q1, q2) in [(0.0f64, 0.0f64), (30.0, 45.0), (-120.0, 80.0)] {
            let (q1r, q2r) = (q1.to_radians(), q2.to_radians());
            let t = base_from_mount(&params, &[q1r, q2r]);
            // A point 200 mm along the second link's x axis.
            let p = t * Pt3::new(200.0, 0.0, 0.0);
            let ex = Pt3::new(
                300.0 * q1r.cos() + 200.0 * (q1r + q2r).cos(),
                300.0 * q1r.sin() + 200.0 * (q1r + q2r).sin(),
                0.0,
            );
            assert!((p - ex).norm() < 1e-9, "{p} vs {ex}");
        }
    }

    #[test]
    fn a_delta_d_shifts_along_the_joint_axis_by_exactly_that_much() {
        let mut params = vec![[0.0, 0.0, 100.0, 0.0, 0.0], [-90f64.to_radians(), 50.0, 0.0, 0.0, 0.0]];
        let q = [0.3, -0.7];
        let x = Pt3::new(10.0, 20.0, 30.0);
        let before = base_from_mount(&params, &q) * x;
        params[1][D] += 1.5;
        let after = base_from_mount(&params, &q) * x;
        let axis = base_from_mount(&params, &q).rotation * Vec3::z();
        assert!(((after - before) - axis * 1.5).norm() < 1e-12);
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let params: Vec<JointParams> = vec![
            [0.0, 0.0, 330.0, 0.0, 0.01],
            [-90f64.to_radians(), 50.0, 0.0, -90f64.to_radians(), -0.02],
            [0.001, 270.0, 0.5, 0.0, 0.003],
            [-90f64.to_radians(), 70.0, 300.0, 0.0, 0.004],
        ];
        let q = [0.4, -0.3, 0.9, 1.7];
        let x = Pt3::new(96.0, -97.0, 300.0);
        let jac = point_jacobian(&params, &q, &x);
        assert!((jac.point - base_from_mount(&params, &q) * x).norm() < 1e-9);
        for j in 0..params.len() {
            for k in 0..PER_JOINT {
                let h = 1e-6;
                let mut plus = params.clone();
                plus[j][k] += h;
                let mut minus = params.clone();
                minus[j][k] -= h;
                let fd = (base_from_mount(&plus, &q) * x - base_from_mount(&minus, &q) * x) / (2.0 * h);
                let an = jac.d_params[j][k];
                assert!((fd - an).norm() < 1e-5 * (1.0 + an.norm()), "joint {} param {k}: fd {fd} an {an}", j + 1);
            }
        }
    }
}
