//! The parameter vector of the detection error model (paper eq. 16) and what it computes:
//! residuals and the analytic Jacobian `[ᴮ₄Tᵢ Pᵢ  Qᵢ Mᵢ]` for every observation.
//!
//! Column layout: 6 hand-eye terms `(dx, dy, dz, δx, δy, δz)` (eq. 10, a left-multiplied
//! differential motion of `⁴ₛT` in the mount frame), then — when enabled — 6 base-correction
//! terms of the same form in the base frame, then `[Δα, Δa, Δd, Δθ, Δβ]` per joint 1..mount.

use nalgebra::{DMatrix, DVector, Translation3, UnitQuaternion, Vector3};

use super::Observation;
use crate::math::{Iso3, Pt3, Vec3};
use crate::robot::kinematics::{point_jacobian, JointParams, PER_JOINT};

/// Names of the six rigid-motion terms, translation first (mm), then rotation (degrees).
const RIGID: [&str; 6] = ["dx_mm", "dy_mm", "dz_mm", "rx_deg", "ry_deg", "rz_deg"];
/// Names of the MDH terms, in [`JointParams`] order.
const MDH: [&str; PER_JOINT] = ["d_alpha_deg", "d_a_mm", "d_d_mm", "d_theta_deg", "d_beta_deg"];

/// Which parameters exist and where their columns are.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Layout {
    /// Joints 1..=`joints` carry MDH terms (the mount joint).
    pub joints: usize,
    /// Whether the 6 base-correction columns are present.
    pub base: bool,
}

impl Layout {
    /// Total number of columns.
    pub fn len(&self) -> usize {
        6 + if self.base { 6 } else { 0 } + PER_JOINT * self.joints
    }

    /// Always false (there are at least the six hand-eye terms).
    pub fn is_empty(&self) -> bool {
        false
    }

    /// First MDH column.
    pub fn mdh_offset(&self) -> usize {
        if self.base {
            12
        } else {
            6
        }
    }

    /// Column of MDH term `k` of 1-based joint `j`.
    pub fn mdh(&self, j: usize, k: usize) -> usize {
        self.mdh_offset() + (j - 1) * PER_JOINT + k
    }

    /// Human-readable name of a column, e.g. `hand_eye.rz_deg`, `base.dy_mm`, `joint3.d_beta_deg`.
    pub fn name(&self, col: usize) -> String {
        if col < 6 {
            return format!("hand_eye.{}", RIGID[col]);
        }
        if self.base && col < 12 {
            return format!("base.{}", RIGID[col - 6]);
        }
        let m = col - self.mdh_offset();
        format!("joint{}.{}", m / PER_JOINT + 1, MDH[m % PER_JOINT])
    }

    /// Whether a column is an angle (radians inside, degrees outside).
    pub fn is_angle(&self, col: usize) -> bool {
        let rigid = |c: usize| c % 6 >= 3;
        if col < 6 || (self.base && col < 12) {
            return rigid(col);
        }
        let k = (col - self.mdh_offset()) % PER_JOINT;
        k == 0 || k == 3 || k == 4
    }
}

/// Current estimate of every model quantity.
#[derive(Debug, Clone, PartialEq)]
pub struct State {
    /// `⁴ₛT`.
    pub mount_from_scanner: Iso3,
    /// Base correction `C` (identity when not fitted).
    pub base: Iso3,
    /// Actual MDH parameters (nominal + deviation) of joints 1..mount, radians / mm.
    pub mdh: Vec<JointParams>,
}

/// A small rigid motion `X ↦ R(φ) X + ρ` (first order `X + ρ + φ × X`, eq. 10).
pub fn rigid_increment(v: &[f64]) -> Iso3 {
    let rho = Vector3::new(v[0], v[1], v[2]);
    let phi = Vector3::new(v[3], v[4], v[5]);
    Iso3::from_parts(Translation3::from(rho), UnitQuaternion::from_scaled_axis(phi))
}

impl State {
    /// Applies a step `delta` (one entry per column of `layout`, internal units) in place.
    pub fn apply(&mut self, layout: &Layout, delta: &[f64]) {
        self.mount_from_scanner = rigid_increment(&delta[0..6]) * self.mount_from_scanner;
        if layout.base {
            self.base = rigid_increment(&delta[6..12]) * self.base;
        }
        let off = layout.mdh_offset();
        for (j, p) in self.mdh.iter_mut().enumerate() {
            for (k, v) in p.iter_mut().enumerate() {
                *v += delta[off + j * PER_JOINT + k];
            }
        }
    }

    /// Predicted base-frame center of one observation (joint readings in radians).
    pub fn predict(&self, q_rad: &[f64], center_scanner: &Pt3) -> Pt3 {
        let x_m = self.mount_from_scanner * center_scanner;
        self.base * (crate::robot::base_from_mount(&self.mdh, q_rad) * x_m)
    }
}

/// Joint readings of every observation in radians.
pub fn joints_rad(obs: &[Observation]) -> Vec<Vec<f64>> {
    obs.iter().map(|o| o.joints_deg.iter().map(|q| q.to_radians()).collect()).collect()
}

/// Residual vector `H = ᴮX_measured − ᴮX_predicted` (3 rows per observation, eq. 17) and,
/// when `with_jacobian`, the full Jacobian of the prediction (3N × `layout.len()`).
pub fn evaluate(
    state: &State,
    layout: &Layout,
    obs: &[Observation],
    q_rad: &[Vec<f64>],
    with_jacobian: bool,
) -> (DVector<f64>, Option<DMatrix<f64>>) {
    let n = obs.len();
    let mut r = DVector::zeros(3 * n);
    let mut jac = with_jacobian.then(|| DMatrix::zeros(3 * n, layout.len()));
    let rc = state.base.rotation;
    for (i, (o, q)) in obs.iter().zip(q_rad).enumerate() {
        let x_m = state.mount_from_scanner * o.center_scanner;
        let pj = point_jacobian(&state.mdh, q, &x_m);
        let x_b = state.base * pj.point;
        let res = o.center_base - x_b;
        r.fixed_rows_mut::<3>(3 * i).copy_from(&res);
        if let Some(jm) = jac.as_mut() {
            let rt = rc * pj.base_from_mount.rotation;
            let mut set = |col: usize, v: Vec3| jm.fixed_view_mut::<3, 1>(3 * i, col).copy_from(&v);
            for k in 0..3 {
                let e = Vec3::ith(k, 1.0);
                set(k, rt * e);
                set(3 + k, rt * e.cross(&x_m.coords));
            }
            if layout.base {
                for k in 0..3 {
                    let e = Vec3::ith(k, 1.0);
                    set(6 + k, e);
                    set(9 + k, e.cross(&x_b.coords));
                }
            }
            for (j, cols) in pj.d_params.iter().enumerate() {
                for (k, c) in cols.iter().enumerate() {
                    set(layout.mdh(j + 1, k), rc * c);
                }
            }
        }
    }
    (r, jac)
}

/// Euclidean residual distance of each observation from a residual vector.
pub fn distances(r: &DVector<f64>) -> Vec<f64> {
    (0..r.len() / 3).map(|i| r.fixed_rows::<3>(3 * i).norm()).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::robot::{nominal_params, RobotModel};

    #[test]
    fn jacobian_matches_finite_differences_including_hand_eye_and_base() {
        let model = RobotModel::example();
        let layout = Layout { joints: model.mount_joint, base: true };
        let state = State {
            mount_from_scanner: Iso3::from_parts(
                Translation3::new(96.0, -97.0, -99.0),
                UnitQuaternion::from_euler_angles(0.1, -0.12, 1.58),
            ),
            base: Iso3::from_parts(
                Translation3::new(1.0, 2.0, -0.5),
                UnitQuaternion::from_euler_angles(0.01, 0.02, -0.01),
            ),
            mdh: nominal_params(&model),
        };
        let obs = vec![Observation {
            joints_deg: vec![10.0, -20.0, 30.0, 45.0, 0.0, 0.0],
            center_scanner: Pt3::new(5.0, -8.0, 402.0),
            center_base: Pt3::origin(),
            label: String::new(),
        }];
        let q = joints_rad(&obs);
        let (r0, jac) = evaluate(&state, &layout, &obs, &q, true);
        let jac = jac.unwrap_or_else(|| DMatrix::zeros(0, 0));
        for col in 0..layout.len() {
            let h = 1e-6;
            let mut d = vec![0.0; layout.len()];
            d[col] = h;
            let mut plus = state.clone();
            plus.apply(&layout, &d);
            d[col] = -h;
            let mut minus = state.clone();
            minus.apply(&layout, &d);
            let (rp, _) = evaluate(&plus, &layout, &obs, &q, false);
            let (rm, _) = evaluate(&minus, &layout, &obs, &q, false);
            // residual = measured − predicted, so the prediction's derivative is −∂r.
            let fd = -(rp - rm) / (2.0 * h);
            let an = jac.column(col);
            assert!((&fd - an).norm() < 1e-4 * (1.0 + an.norm()), "{}: fd {fd} an {an}", layout.name(col));
        }
        assert_eq!(r0.len(), 3);
        assert_eq!(layout.name(layout.mdh(3, 4)), "joint3.d_beta_deg");
    }
}
