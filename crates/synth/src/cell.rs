//! A simulated calibration cell (paper sec. 5.2): a 6-axis robot with known MDH deviations,
//! a scanner on joint 4 with a known hand-eye `⁴ₛT`, a target sphere placed at positions in
//! layers and observed from several robot orientations, with sensor noise on the scanner's
//! sphere center, the laser tracker and the joint readings.
//!
//! The robot poses are found by inverse kinematics of the true robot so that the sphere sits
//! about `range_mm` in front of the scanner, with the forearm roll (joint 4) spread over the
//! orientations; the sphere positions and the roll angles are what make the error model
//! well-conditioned, as in the paper's design (9 positions in 3 layers × 6 orientations).

use nalgebra::{Matrix3, Matrix4x3, Rotation3, Translation3, UnitQuaternion, Vector3, Vector4};

use grindvis_core::calibration::{Calibration, MdhDeviation, Observation};
use grindvis_core::math::{Iso3, Pt3, Vec3};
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

fn true_params(model: &RobotModel, deltas: &[MdhDeviation]) -> Vec<JointParams> {
    let mut p = nominal_params(model);
    for d in deltas {
        let v = d.to_internal();
        for k in 0..PER_JOINT {
            p[d.joint as usize - 1][k] += v[k];
        }
    }
    p
}

/// Solves joints 1..4 (radians, joints 5, 6 at 0) so that the true scanner sees base point
/// `p` at scanner-frame `target`, starting from `seed` (Gauss–Newton, minimum-norm steps;
/// joint 4 stays near its seed). `None` when it does not converge or leaves the limits.
fn solve_pose(
    params: &[JointParams],
    hand_eye: &Iso3,
    base: &Iso3,
    model: &RobotModel,
    p: &Pt3,
    target: &Pt3,
    seed: [f64; 4],
) -> Option<Vec<f64>> {
    let f = |q: &[f64; 4]| -> Vec3 {
        let t = base * base_from_mount(params, q) * hand_eye;
        (t.inverse() * p) - target
    };
    let mut q = seed;
    for _ in 0..60 {
        let r = f(&q);
        if r.norm() < 1e-10 {
            break;
        }
        let mut j = Matrix4x3::zeros();
        for k in 0..4 {
            let h = 1e-7;
            let mut qp = q;
            qp[k] += h;
            let mut qm = q;
            qm[k] -= h;
            let col = (f(&qp) - f(&qm)) / (2.0 * h);
            j.set_row(k, &col.transpose());
        }
        // r(q + δ) ≈ r + Jᵀδ, min ‖δ‖ subject to Jᵀδ = −r.
        let jt = j.transpose();
        let gram = jt * j;
        let x = gram.try_inverse()? * (-r);
        let delta: Vector4<f64> = j * x;
        let step = delta.norm();
        let scale = if step > 0.3 { 0.3 / step } else { 1.0 };
        for k in 0..4 {
            q[k] += delta[k] * scale;
        }
    }
    if f(&q).norm() > 1e-8 {
        return None;
    }
    let mut out: Vec<f64> = q.iter().map(|v| v.to_degrees()).collect();
    out.extend([0.0; 2]);
    for (v, j) in out.iter_mut().zip(&model.joints) {
        // Bring angles into (−180°, 180°].
        *v = (*v + 180.0).rem_euclid(360.0) - 180.0;
        if let Some([lo, hi]) = j.limits_deg {
            if *v < lo || *v > hi {
                return None;
            }
        }
    }
    Some(out)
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
    let observe = |positions: &[Pt3], stream: u64| -> Vec<SimulatedObservation> {
        let mut out = Vec::new();
        for (pi, p) in positions.iter().enumerate() {
            let mut rng = Rng::stream(params.seed ^ stream, pi as u64);
            let mut found = 0;
            let n = params.orientations.max(1);
            for o in 0..n * 4 {
                if found == n {
                    break;
                }
                // Spread joint 4 over ±100°, then try again with other seeds if needed.
                let frac = if n == 1 { 0.5 } else { (o % n) as f64 / (n - 1) as f64 };
                let q4 = (-100.0 + 200.0 * frac + rng.range(-5.0, 5.0)).to_radians();
                let target =
                    Pt3::new(rng.range(-30.0, 30.0), rng.range(-30.0, 30.0), params.range_mm + rng.range(-20.0, 20.0));
                let q1 = p.y.atan2(p.x);
                let seeds = [[q1, 0.0, 0.0, q4], [q1, -0.5, 0.5, q4], [q1, 0.4, -0.3, q4], [q1, -0.9, 1.2, q4]];
                let Some(q) = seeds.iter().find_map(|s| {
                    solve_pose(&tp, &truth.mount_from_scanner, &params.base_offset, &model, p, &target, *s)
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
    let train = observe(&train_pos, 0x7a11);
    let held_out = observe(&held_pos, 0x4e1d);
    SimulatedCell { model, truth, train, held_out }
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
