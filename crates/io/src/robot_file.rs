//! The robot model file (TOML): the nominal MDH table, the joint that carries the scanner
//! and where Hayati's β is modelled, read into [`RobotModel`] and validated.
//!
//! ```toml
//! name = "efort-er3a-c60"
//! mount_joint = 4            # default 4
//! [[joints]]                 # one table per joint, joint 1 first
//! alpha_deg = 0.0            # α_{i−1}
//! a_mm = 0.0                 # a_{i−1}
//! theta_deg = 0.0            # θ_i offset
//! d_mm = 330.0               # d_i
//! beta_deg = 0.0             # optional, default 0
//! beta_free = false          # optional: axis i nominally parallel to axis i−1
//! limits_deg = [-170, 170]   # optional
//! [prior]                    # optional: one-sigma of the MDH deviations (calibration)
//! length_mm = 0.5            # Δa, Δd; default 0.5
//! angle_deg = 0.05           # Δα, Δθ, Δβ; default 0.05
//! ```

use std::path::{Path, PathBuf};

use grindvis_core::robot::model::DEFAULT_MOUNT_JOINT;
use grindvis_core::robot::{DeviationPrior, JointSpec, RobotModel, RobotModelError};
use serde::Deserialize;

/// The example model file shipped in `deploy/robot/efort-er3a-c60.toml` (the same numbers as
/// [`RobotModel::example`]).
pub const EXAMPLE_ROBOT_TOML: &str = include_str!("../../../deploy/robot/efort-er3a-c60.toml");

/// A robot model file that cannot be used.
#[derive(Debug, thiserror::Error)]
pub enum RobotFileError {
    /// The file could not be read.
    #[error("cannot read robot model {}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
    /// The TOML does not parse or has a wrong, missing or unknown field.
    #[error("robot model: {0}")]
    Toml(#[from] toml::de::Error),
    /// The table parses but a value cannot be right.
    #[error(transparent)]
    Invalid(#[from] RobotModelError),
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct JointFile {
    alpha_deg: f64,
    a_mm: f64,
    theta_deg: f64,
    d_mm: f64,
    #[serde(default)]
    beta_deg: f64,
    #[serde(default)]
    beta_free: bool,
    #[serde(default)]
    limits_deg: Option<[f64; 2]>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct ModelFile {
    name: String,
    #[serde(default = "default_mount")]
    mount_joint: usize,
    joints: Vec<JointFile>,
    #[serde(default)]
    prior: Option<PriorFile>,
}

#[derive(Deserialize)]
#[serde(deny_unknown_fields)]
struct PriorFile {
    length_mm: Option<f64>,
    angle_deg: Option<f64>,
}

fn default_mount() -> usize {
    DEFAULT_MOUNT_JOINT
}

/// Parses and validates a robot model from TOML text.
///
/// # Errors
/// [`RobotFileError::Toml`] naming the line and field, or [`RobotFileError::Invalid`] naming
/// the field whose value cannot be right.
pub fn robot_model_from_toml(text: &str) -> Result<RobotModel, RobotFileError> {
    let file: ModelFile = toml::from_str(text)?;
    let joints = file
        .joints
        .into_iter()
        .map(|j| JointSpec {
            alpha_deg: j.alpha_deg,
            a_mm: j.a_mm,
            theta_deg: j.theta_deg,
            d_mm: j.d_mm,
            beta_deg: j.beta_deg,
            beta_free: j.beta_free,
            limits_deg: j.limits_deg,
        })
        .collect();
    let d = DeviationPrior::default();
    let prior = file.prior.map_or(d, |p| DeviationPrior {
        length_mm: p.length_mm.unwrap_or(d.length_mm),
        angle_deg: p.angle_deg.unwrap_or(d.angle_deg),
    });
    let model = RobotModel { name: file.name, mount_joint: file.mount_joint, joints, prior };
    model.validate()?;
    Ok(model)
}

/// Reads, parses and validates a robot model file.
///
/// # Errors
/// [`RobotFileError::Io`] with the path, or the errors of [`robot_model_from_toml`].
pub fn load_robot_model(path: &Path) -> Result<RobotModel, RobotFileError> {
    let text =
        std::fs::read_to_string(path).map_err(|source| RobotFileError::Io { path: path.to_path_buf(), source })?;
    robot_model_from_toml(&text)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_file_is_the_built_in_example() {
        assert_eq!(robot_model_from_toml(EXAMPLE_ROBOT_TOML).unwrap(), RobotModel::example());
    }

    #[test]
    fn bad_models_name_the_field() {
        let err = |t: &str| robot_model_from_toml(t).map(|_| ()).unwrap_err().to_string();
        let e = err("name = \"x\"\nmount_joint = 3\n[[joints]]\nalpha_deg=0\na_mm=0\ntheta_deg=0\nd_mm=0\n");
        assert!(e.contains("mount_joint"), "{e}");
        let e = err("name = \"x\"\nmount_joint = 1\n[[joints]]\nalpha_deg=0\na_mm=0\ntheta_deg=0\n");
        assert!(e.contains("d_mm"), "{e}");
        let e = err("name = \"x\"\nmount_joint = 1\n[[joints]]\nalpha_deg=0\na_mm=1e9\ntheta_deg=0\nd_mm=0\n");
        assert!(e.contains("joints[0].a_mm"), "{e}");
        let e = err("name = \"x\"\nmount_joint = 1\n[[joints]]\nalpha_deg=0\na_mm=0\ntheta_deg=0\nd_mm=0\nbogus=1\n");
        assert!(e.contains("bogus"), "{e}");
        let joint = "[[joints]]\nalpha_deg=0\na_mm=0\ntheta_deg=0\nd_mm=0\n";
        let e = err(&format!("name = \"x\"\nmount_joint = 1\n{joint}[prior]\nangle_deg = -1\n"));
        assert!(e.contains("prior.angle_deg"), "{e}");
        let m = robot_model_from_toml(&format!("name = \"x\"\nmount_joint = 1\n{joint}[prior]\nlength_mm = 0.2\n"))
            .unwrap();
        assert_eq!(m.prior, DeviationPrior { length_mm: 0.2, angle_deg: 0.05 });
        let missing = Path::new("/nonexistent/robot.toml");
        assert!(load_robot_model(missing).unwrap_err().to_string().contains("/nonexistent/robot.toml"));
    }
}
