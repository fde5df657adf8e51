//! The robot model: the nominal MDH table, the joint that carries the scanner, and where
//! Hayati's β is modelled. The file format (TOML) is read by `grindvis_io::robot_file`; this
//! module holds the types and their validation only.

/// Nominal MDH parameters of one joint `i` (docs/DESIGN.md "Conventions"), degrees and mm.
///
/// `ⁱ⁻¹ᵢT = RotX(α_{i−1}) · TransX(a_{i−1}) · RotY(β_i) · RotZ(θ_i + q_i) · TransZ(d_i)`.
#[derive(Debug, Clone, PartialEq)]
pub struct JointSpec {
    /// Link twist `α_{i−1}` in degrees.
    pub alpha_deg: f64,
    /// Link length `a_{i−1}` in mm.
    pub a_mm: f64,
    /// Joint-angle offset `θ_i` in degrees, added to the joint reading `q_i`.
    pub theta_deg: f64,
    /// Link offset `d_i` in mm.
    pub d_mm: f64,
    /// Hayati's extra rotation `β_i` about the intermediate y axis, degrees (default 0).
    pub beta_deg: f64,
    /// True where axis `i` is nominally parallel to axis `i−1`: there `β_i` replaces the
    /// ill-conditioned `d_i`-like freedom and is the preferred calibration parameter.
    pub beta_free: bool,
    /// Optional joint limits in degrees `[min, max]`, checked by [`RobotModel::check_joints`].
    pub limits_deg: Option<[f64; 2]>,
}

/// A robot model: name, MDH table (joint 1 first) and the joint that carries the scanner.
#[derive(Debug, Clone, PartialEq)]
pub struct RobotModel {
    /// Model name, recorded in every calibration made with it.
    pub name: String,
    /// The joint (1-based) whose frame carries the scanner (default 4).
    pub mount_joint: usize,
    /// One entry per joint, in order.
    pub joints: Vec<JointSpec>,
    /// How far the MDH deviations are expected to stray from this table (the calibration's
    /// prior).
    pub prior: DeviationPrior,
}

/// The spread of the MDH deviations a robot of this model has by manufacture: the one-sigma
/// of a zero-mean Gaussian prior on every estimated deviation, one value per parameter kind.
/// The calibration's MAP fit uses it to keep the directions the observations leave weakly
/// determined near the nominal table instead of letting noise push them.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DeviationPrior {
    /// σ of the length deviations `Δa`, `Δd`, mm.
    pub length_mm: f64,
    /// σ of the angle deviations `Δα`, `Δθ`, `Δβ`, degrees.
    pub angle_deg: f64,
}

impl Default for DeviationPrior {
    /// Typical tolerances of a machined and assembled arm, for a model file that does not
    /// say: 0.5 mm and 0.05°.
    fn default() -> Self {
        Self { length_mm: 0.5, angle_deg: 0.05 }
    }
}

/// The joint that carries the scanner when a model file does not say (the forearm roll).
pub const DEFAULT_MOUNT_JOINT: usize = 4;

/// A robot model that cannot be used, naming the field.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum RobotModelError {
    /// A field has a value that cannot be right.
    #[error("robot model field `{field}`: {reason}")]
    Field {
        /// Path of the field, e.g. `joints[2].a_mm`.
        field: String,
        /// What is wrong with it.
        reason: String,
    },
}

/// Joint readings that do not fit the model.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum JointError {
    /// Wrong number of readings.
    #[error("expected {expected} joint angles (one per joint of robot model `{model}`), got {got}")]
    Count {
        /// Joints in the model.
        expected: usize,
        /// Readings given.
        got: usize,
        /// Model name.
        model: String,
    },
    /// A reading is NaN or infinite.
    #[error("joint {joint} angle is not a finite number")]
    NotFinite {
        /// 1-based joint.
        joint: usize,
    },
    /// A reading outside the model's limits.
    #[error("joint {joint} angle {value_deg}° is outside its limits [{min_deg}°, {max_deg}°]")]
    OutOfLimits {
        /// 1-based joint.
        joint: usize,
        /// The reading.
        value_deg: f64,
        /// Lower limit.
        min_deg: f64,
        /// Upper limit.
        max_deg: f64,
    },
}

/// One joint of [`RobotModel::example`]: `(α, a, θ, d, β free, limits)`.
type ExampleJoint = (f64, f64, f64, f64, bool, [f64; 2]);

/// The nominal table of the example robot (an EFORT ER3A-C60), the same numbers as the
/// shipped model file `deploy/robot/efort-er3a-c60.toml` (a test in `grindvis-io` checks that
/// the two agree).
const EXAMPLE_JOINTS: [ExampleJoint; 6] = [
    (0.0, 0.0, 0.0, 330.0, false, [-170.0, 170.0]),
    (-90.0, 50.0, -90.0, 0.0, false, [-135.0, 90.0]),
    (0.0, 270.0, 0.0, 0.0, true, [-80.0, 190.0]),
    (-90.0, 70.0, 0.0, 299.0, false, [-190.0, 190.0]),
    (90.0, 0.0, 0.0, 0.0, false, [-125.0, 125.0]),
    (-90.0, 0.0, 0.0, 74.0, false, [-360.0, 360.0]),
];

/// The prior of the example robot: the deviations the paper identified on an arm of this
/// class (its Table 2) are within 0.009° and 3.2 mm.
const EXAMPLE_PRIOR: DeviationPrior = DeviationPrior { length_mm: 2.0, angle_deg: 0.01 };

impl RobotModel {
    /// The example robot the service runs with when no model file is given: a six-axis arm
    /// (EFORT ER3A-C60) with the scanner on joint 4 and Hayati's β on the parallel joint 3.
    pub fn example() -> Self {
        let joints = EXAMPLE_JOINTS
            .iter()
            .map(|&(alpha_deg, a_mm, theta_deg, d_mm, beta_free, limits)| JointSpec {
                alpha_deg,
                a_mm,
                theta_deg,
                d_mm,
                beta_deg: 0.0,
                beta_free,
                limits_deg: Some(limits),
            })
            .collect();
        RobotModel { name: "efort-er3a-c60".into(), mount_joint: DEFAULT_MOUNT_JOINT, joints, prior: EXAMPLE_PRIOR }
    }

    /// Checks the table: at least one joint, a mount joint inside it, finite values,
    /// angles within ±360°, lengths within ±10 m.
    pub fn validate(&self) -> Result<(), RobotModelError> {
        let field = |f: String, reason: &str| RobotModelError::Field { field: f, reason: reason.to_string() };
        if self.name.trim().is_empty() {
            return Err(field("name".into(), "must not be empty"));
        }
        if self.joints.is_empty() {
            return Err(field("joints".into(), "needs at least one [[joints]] table"));
        }
        if self.mount_joint == 0 || self.mount_joint > self.joints.len() {
            return Err(RobotModelError::Field {
                field: "mount_joint".into(),
                reason: format!(
                    "is {}, must be between 1 and the number of joints ({})",
                    self.mount_joint,
                    self.joints.len()
                ),
            });
        }
        for (name, v) in [("prior.length_mm", self.prior.length_mm), ("prior.angle_deg", self.prior.angle_deg)] {
            if !(v.is_finite() && v > 0.0) {
                return Err(RobotModelError::Field {
                    field: name.into(),
                    reason: format!("is {v}, must be a positive number (the one-sigma of the deviations)"),
                });
            }
        }
        for (i, j) in self.joints.iter().enumerate() {
            for (name, v, limit) in [
                ("alpha_deg", j.alpha_deg, 360.0),
                ("a_mm", j.a_mm, 10_000.0),
                ("theta_deg", j.theta_deg, 360.0),
                ("d_mm", j.d_mm, 10_000.0),
                ("beta_deg", j.beta_deg, 360.0),
            ] {
                if !v.is_finite() || v.abs() > limit {
                    return Err(RobotModelError::Field {
                        field: format!("joints[{i}].{name}"),
                        reason: format!("is {v}, must be a finite number within ±{limit}"),
                    });
                }
            }
            if let Some([lo, hi]) = j.limits_deg {
                if !(lo.is_finite() && hi.is_finite() && lo < hi) {
                    return Err(field(format!("joints[{i}].limits_deg"), "must be [min, max] with min < max"));
                }
            }
        }
        Ok(())
    }

    /// Number of joints in the table.
    pub fn joint_count(&self) -> usize {
        self.joints.len()
    }

    /// Validates a joint reading (degrees): count, finiteness, limits.
    pub fn check_joints(&self, joints_deg: &[f64]) -> Result<(), JointError> {
        if joints_deg.len() != self.joints.len() {
            return Err(JointError::Count {
                expected: self.joints.len(),
                got: joints_deg.len(),
                model: self.name.clone(),
            });
        }
        for (i, (&q, spec)) in joints_deg.iter().zip(&self.joints).enumerate() {
            if !q.is_finite() {
                return Err(JointError::NotFinite { joint: i + 1 });
            }
            if let Some([lo, hi]) = spec.limits_deg {
                if q < lo || q > hi {
                    return Err(JointError::OutOfLimits { joint: i + 1, value_deg: q, min_deg: lo, max_deg: hi });
                }
            }
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn example_model_loads() {
        let m = RobotModel::example();
        assert_eq!(m.mount_joint, 4);
        assert_eq!(m.joints.len(), 6);
        assert!(m.joints[2].beta_free, "joint 3 is parallel to joint 2");
    }

    #[test]
    fn bad_tables_name_the_field() {
        let err = |f: &dyn Fn(&mut RobotModel)| {
            let mut m = RobotModel::example();
            f(&mut m);
            m.validate().unwrap_err().to_string()
        };
        assert!(err(&|m| m.mount_joint = 7).contains("mount_joint"));
        assert!(err(&|m| m.joints[0].a_mm = 1e9).contains("joints[0].a_mm"));
        assert!(err(&|m| m.joints[1].limits_deg = Some([5.0, -5.0])).contains("joints[1].limits_deg"));
        assert!(err(&|m| m.name.clear()).contains("name"));
        assert!(err(&|m| m.joints.clear()).contains("joints"));
        assert!(err(&|m| m.prior.angle_deg = 0.0).contains("prior.angle_deg"));
        assert!(err(&|m| m.prior.length_mm = f64::NAN).contains("prior.length_mm"));
    }

    #[test]
    fn joint_readings_are_checked() {
        let m = RobotModel::example();
        assert!(matches!(m.check_joints(&[0.0; 5]), Err(JointError::Count { expected: 6, got: 5, .. })));
        assert!(matches!(
            m.check_joints(&[0.0, f64::NAN, 0.0, 0.0, 0.0, 0.0]),
            Err(JointError::NotFinite { joint: 2 })
        ));
        assert!(m.check_joints(&[0.0; 6]).is_ok());
    }
}
