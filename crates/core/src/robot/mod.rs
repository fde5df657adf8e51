//! The robot: model file (TOML), MDH forward kinematics of the scanner's mount frame and its
//! analytic Jacobians (docs/DESIGN.md "Conventions"; paper sec. 3.7, eq. 7).

pub mod kinematics;
pub mod model;

pub use kinematics::{base_from_mount, nominal_params, point_jacobian, JointParams, PointJacobian};
pub use model::{DeviationPrior, JointError, JointSpec, RobotModel, RobotModelError};
