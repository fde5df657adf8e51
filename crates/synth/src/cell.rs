//! A simulated calibration cell (paper sec. 5.2): a 6-axis robot with known MDH deviations,
//! a scanner on joint 4 with a known hand-eye `⁴ₛT`, a target sphere placed at positions in
//! layers and observed from several robot orientations, with sensor noise on the scanner's
//! sphere center, the laser tracker and the joint readings.
//!
//! The robot poses are found by inverse kinematics of the true robot so that the sphere sits
//! about `range_mm` in front of the scanner, with the forearm roll (joint 4) spread over the
//! orientations; the sphere positions and the roll angles are what make the error model
//! well-conditioned, as in the paper's design (9 positions in 3 layers × 6 orientations).

use nalgebra::{Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};

use grindvis_core::calibration::{reach, Calibration, MdhDeviation, Observation};
use grindvis_core::math::{Iso3, Pt3};
use grindvis_core::rng::Rng;
use grindvis_core::robot::kinematics::PER_JOINT;
use grindvis_core::robot::{base_from_mount, nominal_params, JointParams, RobotModel};

/// The simulator's knobs. Lengths mm, angles degrees.
#[derive(Debug, Clone, PartialEq)]
pub struct CellParams {
    /// Seed of every random choice.
    pub seed: u64,
    /// Multiplier of the true MDH deviations (1 = the magnitude of the paper's Table 2).
    pub deviation_scale: f64,
    /// Per-axis σ of the scanner's sphere-center measurement.
    pub center_noise_mm: f64,
    /// Per-axis σ of the laser tracker.
    pub tracker_noise_mm: f64,
    /// σ of each joint reading.
    pub joint_noise_deg: f64,
    /// Sphere positions per layer.
    pub per_layer: usize,
    /// Layers of sphere positions.
    pub layers: usize,
    /// Robot orientations per sphere position.
    pub orientations: usize,
    /// Held-out positions (on the mid-layers between the calibration layers).
    pub held_out_positions: usize,
    /// Nominal scanner-to-sphere range.
    pub range_mm: f64,
    /// Joint 4 is spread over ±this at every position (the paper's design: ±100°; a narrow
    /// spread leaves a direction of the parameters weakly determined).
    pub roll_spread_deg: f64,
    /// The same for the held-out observations: the orientations the cell works at.
    pub held_out_roll_spread_deg: f64,
    /// Tracker frame relative to the robot base (`robot_base_to_tracker`); identity when the
    /// tracker was set up on axis 1.
    pub base_offset: Iso3,
}

impl Default for CellParams {
    fn default() -> Self {
        Self {
            seed: 1,
            deviation_scale: 1.0,
            center_noise_mm: 0.03,
            tracker_noise_mm: 0.015,
            joint_noise_deg: 0.001,
            per_layer: 3,
            layers: 3,
            orientations: 6,
            held_out_positions: 10,
            range_mm: 400.0,
            roll_spread_deg: 100.0,
            held_out_roll_spread_deg: 100.0,
            base_offset: Iso3::identity(),
        }
    }
}

/// One simulated observation with its ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct SimulatedObservation {
    /// What the sensors report (noisy).
    pub observation: Observation,
    /// The true sphere center in the scanner frame.
    pub true_center_scanner: Pt3,
    /// The true sphere center in the tracker frame.
    pub true_center_base: Pt3,
    /// The true joint readings, degrees.
    pub true_joints_deg: Vec<f64>,
}

/// A simulated cell: the robot model, the true calibration and the observations.
#[derive(Debug, Clone)]
pub struct SimulatedCell {
    /// The nominal robot model (the embedded example).
    pub model: RobotModel,
    /// The true calibration (hand-eye, MDH deviations, base offset if any).
    pub truth: Calibration,
    /// Calibration observations, position-major.
    pub train: Vec<SimulatedObservation>,
    /// Held-out observations at other positions.
    pub held_out: Vec<SimulatedObservation>,
}

/// The paper's Table 2 deviations, `[Δα (°), Δa (mm), Δd (mm), Δθ (°), Δβ (°)]` per joint.
pub const PAPER_TABLE_2: [[f64; PER_JOINT]; 4] = [
    [-0.0088, -1.0167, -3.1596, 0.0052, 0.0],
    [-0.0001, 0.0001, -1.0152, -0.0007, 0.0],
    [0.0022, -0.0007, 0.3185, 0.0074, -0.0018],
    [-0.0027, 1.0445, 0.0834, 0.0026, 0.0],
];

/// A hand-eye like the paper's `⁴ₛT` (sec. 5.2, after accurate calibration), orthonormalised.
pub fn paper_hand_eye() -> Iso3 {
    let m = Matrix3::new(0.0259, -0.9995, 0.0158, 0.9913, 0.0277, 0.1290, -0.1294, 0.0124, 0.9915);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&m));
    Iso3::from_parts(Translation3::new(97.1918, -100.3302, -97.8178), rot)
}

/// The true MDH parameters of a cell's robot (nominal + the true deviations), joints 1..mount.
pub fn true_params(model: &RobotModel, deltas: &[MdhDeviation]) -> Vec<JointParams> {
    let mut p = nominal_params(model);
    for d in deltas {
        let v = d.to_internal();
        for k in 0..PER_JOINT {
            p[d.joint as usize - 1][k] += v[k];
        }
    }
    p
}

/// Starting joints 1..4 (radians) for the inverse kinematics of a pose that looks at `p` with
/// joint 4 at `q4`: the base turned towards it, the arm in four postures.
fn ik_seeds(p: &Pt3, q4: f64) -> [[f64; 4]; 4] {
    let q1 = p.y.atan2(p.x);
    [[q1, 0.0, 0.0, q4], [q1, -0.5, 0.5, q4], [q1, 0.4, -0.3, q4], [q1, -0.9, 1.2, q4]]
}

/// Sphere positions of the calibration layers and of the held-out mid-layers, base frame.
fn positions(params: &CellParams, rng: &mut Rng) -> (Vec<Pt3>, Vec<Pt3>) {
    let (z0, dz) = (330.0, 150.0);
    let layer_z = |l: usize, layers: usize| {
        if layers <= 1 {
            z0
        } else {
            z0 - dz + 2.0 * dz * l as f64 / (layers - 1) as f64
        }
    };
    let mut train = Vec::new();
    for l in 0..params.layers {
        for k in 0..params.per_layer {
            let a = if params.per_layer <= 1 { 0.0 } else { -35.0 + 70.0 * k as f64 / (params.per_layer - 1) as f64 };
            let r = if k % 2 == 0 { 720.0 } else { 800.0 };
            let a = a.to_radians();
            train.push(Pt3::new(r * a.cos(), r * a.sin(), layer_z(l, params.layers)));
        }
    }
    let mut held = Vec::new();
    for i in 0..params.held_out_positions {
        let l = i % params.layers.saturating_sub(1).max(1);
        let z = if params.layers > 1 { 0.5 * (layer_z(l, params.layers) + layer_z(l + 1, params.layers)) } else { z0 };
        let a = rng.range(-30.0, 30.0).to_radians();
        let r = rng.range(730.0, 790.0);
        held.push(Pt3::new(r * a.cos(), r * a.sin(), z));
    }
    (train, held)
}

/// Builds a simulated cell from the embedded example robot model.
pub fn simulate_cell(params: &CellParams) -> SimulatedCell {
    let model = RobotModel::example();
    let mut rng = Rng::new(params.seed);
    let mdh_deltas: Vec<MdhDeviation> = PAPER_TABLE_2
        .iter()
        .enumerate()
        .map(|(j, row)| {
            let s = params.deviation_scale;
            MdhDeviation {
                joint: j as u32 + 1,
                d_alpha_deg: row[0] * s,
                d_a_mm: row[1] * s,
                d_d_mm: row[2] * s,
                d_theta_deg: row[3] * s,
                d_beta_deg: row[4] * s,
            }
        })
        .collect();
    let truth = Calibration {
        mount_from_scanner: paper_hand_eye(),
        mount_from_scanner_coarse: paper_hand_eye(),
        mdh_deltas,
        base_correction: (params.base_offset != Iso3::identity()).then_some(params.base_offset),
        robot_model: model.name.clone(),
    };
    let tp = true_params(&model, &truth.mdh_deltas);
    let (train_pos, held_pos) = positions(params, &mut rng);
    let observe = |positions: &[Pt3], stream: u64, spread: f64| -> Vec<SimulatedObservation> {
        let mut out = Vec::new();
        for (pi, p) in positions.iter().enumerate() {
            let mut rng = Rng::stream(params.seed ^ stream, pi as u64);
            let mut found = 0;
            let n = params.orientations.max(1);
            for o in 0..n * 4 {
                if found == n {
                    break;
                }
                // Spread joint 4 over ±roll_spread_deg, then try again with other seeds if needed.
                let frac = if n == 1 { 0.5 } else { (o % n) as f64 / (n - 1) as f64 };
                let q4 = (-spread + 2.0 * spread * frac + rng.range(-5.0, 5.0)).to_radians();
                let target =
                    Pt3::new(rng.range(-30.0, 30.0), rng.range(-30.0, 30.0), params.range_mm + rng.range(-20.0, 20.0));
                let Some(q) = ik_seeds(p, q4).iter().find_map(|s| {
                    reach(&tp, &truth.mount_from_scanner, &params.base_offset, &model, &[0.0; 2], p, &target, s)
                }) else {
                    continue;
                };
                found += 1;
                let noisy = |rng: &mut Rng, v: &Pt3, s: f64| {
                    Pt3::from(v.coords + Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * s)
                };
                let joints_deg: Vec<f64> = q.iter().map(|v| v + rng.gaussian() * params.joint_noise_deg).collect();
                out.push(SimulatedObservation {
                    observation: Observation {
                        joints_deg,
                        center_scanner: noisy(&mut rng, &target, params.center_noise_mm),
                        center_base: noisy(&mut rng, p, params.tracker_noise_mm),
                        label: format!("P{}-O{}", pi + 1, found),
                    },
                    true_center_scanner: target,
                    true_center_base: *p,
                    true_joints_deg: q,
                });
            }
        }
        out
    };
    let train = observe(&train_pos, 0x7a11, params.roll_spread_deg);
    let held_out = observe(&held_pos, 0x4e1d, params.held_out_roll_spread_deg);
    SimulatedCell { model, truth, train, held_out }
}

/// Observes the sphere at base-frame `sphere` with the robot driven to `joints_deg` (e.g. a
/// suggested pose, computed with an estimated calibration): the true robot and scanner see
/// it where they truly are, and the readings get the cell's noise (seeded by `seed`).
pub fn observe_at(
    cell: &SimulatedCell,
    params: &CellParams,
    joints_deg: &[f64],
    sphere: Pt3,
    seed: u64,
    label: String,
) -> SimulatedObservation {
    let tp = true_params(&cell.model, &cell.truth.mdh_deltas);
    let q: Vec<f64> = joints_deg.iter().map(|v| v.to_radians()).collect();
    let t = params.base_offset * base_from_mount(&tp, &q) * cell.truth.mount_from_scanner;
    let target = t.inverse() * sphere;
    let mut rng = Rng::stream(params.seed ^ 0x5e55, seed);
    let noisy = |rng: &mut Rng, v: &Pt3, s: f64| {
        Pt3::from(v.coords + Vector3::new(rng.gaussian(), rng.gaussian(), rng.gaussian()) * s)
    };
    let read: Vec<f64> = joints_deg.iter().map(|v| v + rng.gaussian() * params.joint_noise_deg).collect();
    SimulatedObservation {
        observation: Observation {
            joints_deg: read,
            center_scanner: noisy(&mut rng, &target, params.center_noise_mm),
            center_base: noisy(&mut rng, &sphere, params.tracker_noise_mm),
            label,
        },
        true_center_scanner: target,
        true_center_base: sphere,
        true_joints_deg: joints_deg.to_vec(),
    }
}

/// `count` random reachable poses of the true robot: sphere positions uniform over the box
/// the calibration positions span, joint 4 uniform over its limits, the sphere about
/// `range_mm` in front of the scanner. Returns (joint readings in degrees, sphere position).
pub fn random_poses(cell: &SimulatedCell, params: &CellParams, count: usize, seed: u64) -> Vec<(Vec<f64>, Pt3)> {
    let tp = true_params(&cell.model, &cell.truth.mdh_deltas);
    let (mut lo, mut hi) = (Vector3::repeat(f64::INFINITY), Vector3::repeat(f64::NEG_INFINITY));
    for s in &cell.train {
        lo = lo.inf(&s.true_center_base.coords);
        hi = hi.sup(&s.true_center_base.coords);
    }
    let [r_lo, r_hi] = cell.model.joints[3].limits_deg.unwrap_or([-180.0, 180.0]);
    let mut rng = Rng::new(seed ^ 0x7a2d);
    let mut out = Vec::new();
    for _ in 0..count * 50 {
        if out.len() == count {
            break;
        }
        let p = Pt3::new(rng.range(lo.x, hi.x), rng.range(lo.y, hi.y), rng.range(lo.z, hi.z));
        let target = Pt3::new(rng.range(-30.0, 30.0), rng.range(-30.0, 30.0), params.range_mm + rng.range(-20.0, 20.0));
        let q4 = rng.range(r_lo, r_hi).to_radians();
        if let Some(q) = ik_seeds(&p, q4).iter().find_map(|s| {
            reach(&tp, &cell.truth.mount_from_scanner, &params.base_offset, &cell.model, &[0.0; 2], &p, &target, s)
        }) {
            out.push((q, p));
        }
    }
    out
}

/// Prediction error (mm) of each observation under a calibration: distance between the
/// tracker center and `base_from_scanner · center_scanner`, from the observation's (noisy)
/// readings. With the true calibration this is the sensors' noise floor.
pub fn prediction_errors(model: &RobotModel, cal: &Calibration, obs: &[SimulatedObservation]) -> Vec<f64> {
    obs.iter()
        .map(|s| {
            let o = &s.observation;
            match grindvis_core::calibration::base_from_scanner(model, cal, &o.joints_deg) {
                Ok(t) => (o.center_base - t * o.center_scanner).norm(),
                Err(_) => f64::INFINITY,
            }
        })
        .collect()
}
