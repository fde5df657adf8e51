//! Scanner-to-robot calibration against a simulated cell with known ground truth
//! (the paper's design: 9 sphere positions in 3 layers × 6 orientations, 10 held-out
//! positions × 6 orientations, sphere center 0.03 mm, tracker 0.015 mm, joints 0.001°).

use grindvis_core::calibration::{
    base_from_scanner, calibrate, transform_points, CalibrateOptions, CalibrationError, Method, Observation,
    ResidualStats,
};
use grindvis_core::math::{Iso3, Pt3, Vec3};
use grindvis_core::robot::{base_from_mount, nominal_params};
use grindvis_synth::cell::{prediction_errors, simulate_cell, CellParams, SimulatedCell, SimulatedObservation};
use nalgebra::{Translation3, UnitQuaternion, Vector3};

fn obs(v: &[SimulatedObservation]) -> Vec<Observation> {
    v.iter().map(|s| s.observation.clone()).collect()
}

/// Held-out error statistics with the true parameters (the floor) and with `cal`.
fn held_out(cell: &SimulatedCell, cal: &grindvis_core::calibration::Calibration) -> (ResidualStats, ResidualStats) {
    let floor = ResidualStats::of(&prediction_errors(&cell.model, &cell.truth, &cell.held_out));
    let got = ResidualStats::of(&prediction_errors(&cell.model, cal, &cell.held_out));
    (floor, got)
}

#[test]
fn iterative_reaches_the_noise_floor_on_held_out_positions() {
    for seed in [1, 2, 3] {
        let cell = simulate_cell(&CellParams { seed, ..CellParams::default() });
        assert_eq!(cell.train.len(), 54, "9 positions x 6 orientations");
        assert_eq!(cell.held_out.len(), 60, "10 positions x 6 orientations");
        let report = calibrate(&cell.model, &obs(&cell.train), &CalibrateOptions::default()).unwrap();
        let (floor, got) = held_out(&cell, &report.calibration);
        eprintln!(
            "seed {seed}: coarse {:.3} mean, fit {:.4} mean; held-out floor {:.4}/{:.4}, got {:.4}/{:.4} (mean/max); cv {:?}; {} its",
            report.coarse.mean_mm,
            report.fit.mean_mm,
            floor.mean_mm,
            floor.max_mm,
            got.mean_mm,
            got.max_mm,
            report.cross_validation.map(|c| c.mean_mm),
            report.iterations
        );
        assert!(got.mean_mm <= 1.15 * floor.mean_mm, "seed {seed}: mean {} vs floor {}", got.mean_mm, floor.mean_mm);
        assert!(got.max_mm <= 1.3 * floor.max_mm, "seed {seed}: max {} vs floor {}", got.max_mm, floor.max_mm);
        assert!(report.coarse.mean_mm > 10.0 * report.fit.mean_mm, "the fit must do real work");
        // The fit residual and the cross-validation sit at the noise level too.
        let cv = report.cross_validation.unwrap();
        assert!(cv.mean_mm <= 1.3 * floor.mean_mm, "cv {cv:?}");
        assert_eq!(report.residuals_mm.len(), 54);
        // Identifiable MDH terms come back near the truth (within 4 sigma).
        for e in report.estimates.iter().filter(|e| e.name == "joint1.d_d_mm" || e.name == "joint1.d_a_mm") {
            let truth = if e.name.ends_with("d_d_mm") { -3.1596 } else { -1.0167 };
            assert!((e.value - truth).abs() < 4.0 * e.std + 0.02, "{}: {} ± {} vs {truth}", e.name, e.value, e.std);
        }
    }
}

#[test]
fn the_reported_rank_matches_the_known_redundancies() {
    let cell = simulate_cell(&CellParams::default());
    let report = calibrate(&cell.model, &obs(&cell.train), &CalibrateOptions::default()).unwrap();
    let id = &report.identifiability;
    assert_eq!(id.parameters, 26);
    assert_eq!(id.rank, 21);
    let mut fixed: Vec<&str> = id.fixed.iter().map(|f| f.name.as_str()).collect();
    fixed.sort_unstable();
    // Δθ₄, Δd₄ trade against the hand-eye about/along the joint-4 axis, Δd₃ against Δd₂
    // (parallel axes 2 and 3), and β of the two non-parallel axes mix with θ and d.
    assert_eq!(
        fixed,
        ["joint2.d_beta_deg", "joint3.d_d_mm", "joint4.d_beta_deg", "joint4.d_d_mm", "joint4.d_theta_deg"]
    );
    let theta4 = id.fixed.iter().find(|f| f.name == "joint4.d_theta_deg").unwrap();
    assert!(theta4.reason.contains("hand_eye.rz_deg"), "{}", theta4.reason);
    let d3 = id.fixed.iter().find(|f| f.name == "joint3.d_d_mm").unwrap();
    assert!(d3.reason.contains("joint2.d_d_mm"), "{}", d3.reason);
    assert!(id.condition_number > 1.0 && id.condition_number < 1e4, "{}", id.condition_number);
    assert_eq!(report.estimates.len(), 21);
    // Fixed terms stay at nominal.
    let d4 = report.calibration.mdh_deltas[3];
    assert_eq!((d4.d_theta_deg, d4.d_d_mm, d4.d_beta_deg), (0.0, 0.0, 0.0));
}

/// `⁴ₛT` perturbed by `deg` about a skew axis and `mm` along another.
fn perturbed(t: &Iso3, deg: f64, mm: f64) -> Iso3 {
    let axis = Vector3::new(1.0, -2.0, 0.5).normalize();
    let shift = Vector3::new(0.3, 1.0, -0.6).normalize() * mm;
    Iso3::from_parts(Translation3::from(shift), UnitQuaternion::from_scaled_axis(axis * deg.to_radians())) * t
}

#[test]
fn iterative_converges_from_a_poor_start_where_one_linear_step_does_not() {
    let cell = simulate_cell(&CellParams::default());
    let start = perturbed(&cell.truth.mount_from_scanner, 5.0, 20.0);
    let o = obs(&cell.train);
    let run = |method| {
        let opts = CalibrateOptions { method, initial_mount_from_scanner: Some(start), ..CalibrateOptions::default() };
        let r = calibrate(&cell.model, &o, &opts).unwrap();
        held_out(&cell, &r.calibration)
    };
    let (floor, iterative) = run(Method::Iterative);
    let (_, linear) = run(Method::PaperLinear);
    eprintln!(
        "floor {:.4}, iterative {:.4}, paper-linear {:.4} (held-out mean)",
        floor.mean_mm, iterative.mean_mm, linear.mean_mm
    );
    assert!(iterative.mean_mm <= 1.15 * floor.mean_mm);
    assert!(iterative.max_mm <= 1.3 * floor.max_mm);
    assert!(linear.mean_mm > 3.0 * floor.mean_mm, "one linear step should not reach the floor from 5°/20 mm off");
}

#[test]
fn iterative_beats_paper_linear_when_deviations_are_large() {
    let cell = simulate_cell(&CellParams { deviation_scale: 8.0, ..CellParams::default() });
    let o = obs(&cell.train);
    let run = |method| {
        let r = calibrate(&cell.model, &o, &CalibrateOptions { method, ..CalibrateOptions::default() }).unwrap();
        held_out(&cell, &r.calibration)
    };
    let (floor, iterative) = run(Method::Iterative);
    let (_, linear) = run(Method::PaperLinear);
    eprintln!(
        "x8 deviations: floor {:.4}, iterative {:.4}, paper-linear {:.4}",
        floor.mean_mm, iterative.mean_mm, linear.mean_mm
    );
    assert!(iterative.mean_mm <= 1.15 * floor.mean_mm);
    assert!(linear.mean_mm > 1.2 * iterative.mean_mm);
}

#[test]
fn paper_linear_is_fine_at_table_2_magnitudes_from_a_good_start() {
    // The paper's claim, reproduced: small deviations and a good coarse start are within
    // reach of one linear step.
    let cell = simulate_cell(&CellParams::default());
    let opts = CalibrateOptions { method: Method::PaperLinear, ..CalibrateOptions::default() };
    let r = calibrate(&cell.model, &obs(&cell.train), &opts).unwrap();
    let (floor, got) = held_out(&cell, &r.calibration);
    eprintln!("paper-linear at Table 2: floor {:.4}, got {:.4}", floor.mean_mm, got.mean_mm);
    assert!(got.mean_mm < 3.0 * floor.mean_mm);
    assert!(got.mean_mm < 0.5 * r.coarse.mean_mm);
}

#[test]
fn three_point_coarse_calibration_recovers_the_hand_eye() {
    let cell = simulate_cell(&CellParams::default());
    let model = &cell.model;
    // Three sphere positions seen at one robot pose (paper sec. 3.7, step 1).
    let joints = cell.train[0].true_joints_deg.clone();
    let t = base_from_scanner(model, &cell.truth, &joints).unwrap();
    let mut o = obs(&cell.train);
    for (k, s) in
        [Pt3::new(-40.0, -30.0, 390.0), Pt3::new(50.0, -20.0, 410.0), Pt3::new(0.0, 45.0, 400.0)].iter().enumerate()
    {
        o.push(Observation {
            joints_deg: joints.clone(),
            center_scanner: *s,
            center_base: t * s,
            label: format!("coarse-{k}"),
        });
    }
    let idx = vec![54, 55, 56];
    let opts = CalibrateOptions { coarse_indices: idx.clone(), ..CalibrateOptions::default() };
    let r = calibrate(model, &o, &opts).unwrap();
    // Nominal kinematics (a few mm off) limit the coarse result; it must still be close.
    let coarse = r.calibration.mount_from_scanner_coarse;
    let d = coarse.inverse() * cell.truth.mount_from_scanner;
    assert!(d.translation.vector.norm() < 10.0, "{}", d.translation.vector.norm());
    assert!(d.rotation.angle().to_degrees() < 1.0, "{}", d.rotation.angle().to_degrees());
    // And the paper's eq. 8 is exact when the kinematics are: check against a direct
    // computation with the true chain.
    let mut truth_model = cell.model.clone();
    for (j, dev) in cell.truth.mdh_deltas.iter().enumerate() {
        let js = &mut truth_model.joints[j];
        js.alpha_deg += dev.d_alpha_deg;
        js.a_mm += dev.d_a_mm;
        js.d_mm += dev.d_d_mm;
        js.theta_deg += dev.d_theta_deg;
        js.beta_deg += dev.d_beta_deg;
    }
    let exact = grindvis_core::calibration::coarse::three_point(&nominal_params(&truth_model), &o, &idx).unwrap();
    let e = exact.inverse() * cell.truth.mount_from_scanner;
    assert!(e.translation.vector.norm() < 1e-6 && e.rotation.angle() < 1e-9, "{e}");
    let (floor, got) = held_out(&cell, &r.calibration);
    assert!(got.mean_mm <= 1.15 * floor.mean_mm);
}

#[test]
fn base_correction_takes_up_a_tracker_frame_not_on_axis_1() {
    // The tracker frame is tilted about the base y axis and shifted sideways: the MDH chain
    // cannot represent the shift, the 6-parameter base correction can.
    let offset = Iso3::from_parts(
        Translation3::new(0.5, 3.0, -1.0),
        UnitQuaternion::from_scaled_axis(Vector3::new(0.02, 0.05, 0.03).map(f64::to_radians)),
    );
    let cell = simulate_cell(&CellParams { base_offset: offset, ..CellParams::default() });
    let o = obs(&cell.train);
    let plain = calibrate(&cell.model, &o, &CalibrateOptions::default()).unwrap();
    let corrected =
        calibrate(&cell.model, &o, &CalibrateOptions { base_correction: true, ..CalibrateOptions::default() }).unwrap();
    let (floor, without) = held_out(&cell, &plain.calibration);
    let (_, with) = held_out(&cell, &corrected.calibration);
    eprintln!("base offset: floor {:.4}, without {:.4}, with {:.4}", floor.mean_mm, without.mean_mm, with.mean_mm);
    assert!(with.mean_mm <= 1.15 * floor.mean_mm);
    assert!(without.mean_mm > 2.0 * floor.mean_mm, "the plain model should not absorb a sideways base shift");
    assert!(corrected.calibration.base_correction.is_some());
    assert_eq!(corrected.identifiability.parameters, 32);
    // The joint-1 terms the base correction makes redundant are fixed.
    let fixed: Vec<&str> = corrected.identifiability.fixed.iter().map(|f| f.name.as_str()).collect();
    assert!(fixed.contains(&"joint1.d_theta_deg") && fixed.contains(&"joint1.d_d_mm"), "{fixed:?}");
}

#[test]
fn calibration_is_deterministic() {
    let cell = simulate_cell(&CellParams::default());
    let o = obs(&cell.train);
    let a = calibrate(&cell.model, &o, &CalibrateOptions::default()).unwrap();
    let b = calibrate(&cell.model, &o, &CalibrateOptions::default()).unwrap();
    assert_eq!(a, b);
}

#[test]
fn bad_input_is_refused_naming_the_field() {
    let cell = simulate_cell(&CellParams::default());
    let good = obs(&cell.train);
    let field_of = |o: &[Observation], opts: &CalibrateOptions| match calibrate(&cell.model, o, opts) {
        Err(CalibrationError::Field { field, reason }) => format!("{field}: {reason}"),
        Err(e) => format!("other: {e}"),
        Ok(_) => "ok".into(),
    };
    let d = CalibrateOptions::default();

    let mut o = good.clone();
    o[7].joints_deg.pop();
    let e = field_of(&o, &d);
    assert!(e.starts_with("observations[7].joints.jointsDeg") && e.contains("expected 6"), "{e}");

    let mut o = good.clone();
    o[3].center_scanner.x = f64::NAN;
    assert!(field_of(&o, &d).starts_with("observations[3].centerScanner"));
    let mut o = good.clone();
    o[5].center_base.z = f64::INFINITY;
    assert!(field_of(&o, &d).starts_with("observations[5].centerBase"));
    let mut o = good.clone();
    o[2].joints_deg[1] = f64::NAN;
    assert!(field_of(&o, &d).contains("joint 2 angle is not a finite number"));

    // Collinear coarse points at one pose.
    let joints = cell.train[0].true_joints_deg.clone();
    let t = base_from_scanner(&cell.model, &cell.truth, &joints).unwrap();
    let mut o = good.clone();
    for z in [380.0, 400.0, 420.0] {
        let s = Pt3::new(0.0, 0.0, z);
        o.push(Observation { joints_deg: joints.clone(), center_scanner: s, center_base: t * s, label: String::new() });
    }
    let opts = CalibrateOptions { coarse_indices: vec![54, 55, 56], ..CalibrateOptions::default() };
    let e = field_of(&o, &opts);
    assert!(e.starts_with("coarseIndices") && e.contains("collinear"), "{e}");
    let opts = CalibrateOptions { coarse_indices: vec![0, 1, 99], ..CalibrateOptions::default() };
    assert!(field_of(&good, &opts).contains("out of range"));
    let opts = CalibrateOptions { coarse_indices: vec![0, 1, 2], ..CalibrateOptions::default() };
    assert!(field_of(&good, &opts).contains("one robot pose"));

    // Too few observations for the identifiable parameters.
    match calibrate(&cell.model, &good[..12], &d) {
        Err(CalibrationError::TooFewObservations { have: 12, need, .. }) => assert!(need > 12),
        other => panic!("expected TooFewObservations, got {other:?}"),
    }
    assert!(field_of(&good[..2], &d).starts_with("observations"));
}

#[test]
fn transform_matches_an_independent_computation() {
    let cell = simulate_cell(&CellParams::default());
    let model = &cell.model;
    let joints = [12.0, -25.0, 40.0, 70.0, 5.0, -3.0];
    let pts = [Pt3::new(1.0, 2.0, 400.0), Pt3::new(-30.0, 15.0, 380.0)];
    let nrm = [Vec3::new(0.0, 0.0, -1.0), Vec3::new(0.6, 0.0, -0.8)];
    let (bp, bn, t) = transform_points(model, &cell.truth, &joints, &pts, &nrm).unwrap();
    // Independent: compose the chain joint by joint from the Table-2-corrected model.
    let mut p = nominal_params(model);
    for d in &cell.truth.mdh_deltas {
        let v = d.to_internal();
        for k in 0..5 {
            p[d.joint as usize - 1][k] += v[k];
        }
    }
    let q: Vec<f64> = joints.iter().map(|d: &f64| d.to_radians()).collect();
    let mut chain = Iso3::identity();
    for (jp, qi) in p.iter().zip(&q) {
        let rx = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), jp[0]);
        let ry = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), jp[4]);
        let rz = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), jp[3] + qi);
        chain = chain
            * Iso3::from_parts(Translation3::identity(), rx)
            * Iso3::translation(jp[1], 0.0, 0.0)
            * Iso3::from_parts(Translation3::identity(), ry * rz)
            * Iso3::translation(0.0, 0.0, jp[2]);
    }
    assert!((chain.to_homogeneous() - base_from_mount(&p, &q).to_homogeneous()).norm() < 1e-9);
    let expect = chain * cell.truth.mount_from_scanner;
    assert!((t.to_homogeneous() - expect.to_homogeneous()).norm() < 1e-9);
    for i in 0..2 {
        assert!((bp[i] - expect * pts[i]).norm() < 1e-9);
        // Normals rotate and stay unit; they do not translate.
        assert!((bn[i] - expect.rotation * nrm[i].normalize()).norm() < 1e-12);
    }
    // Wrong joint count, mismatched normals, another robot's calibration.
    assert!(transform_points(model, &cell.truth, &joints[..4], &pts, &nrm).is_err());
    assert!(transform_points(model, &cell.truth, &joints, &pts, &nrm[..1]).is_err());
    let mut other = cell.truth.clone();
    other.robot_model = "another-robot".into();
    let e = transform_points(model, &other, &joints, &pts, &nrm).unwrap_err().to_string();
    assert!(e.contains("another-robot"), "{e}");
}

#[test]
fn sphere_clouds_give_centers_within_microns_and_the_floor_on_held_out() {
    use grindvis_service::proto;
    use grindvis_synth::sphere::simulate_cap;
    let cell = simulate_cell(&CellParams::default());
    let v3 = |p: &Pt3| proto::Vec3 { x: p.x, y: p.y, z: p.z };
    // Partial caps seen by the scanner, 0.03 mm ray noise, 0.5 % outliers, 19.05 mm ball.
    let observations = cell
        .train
        .iter()
        .enumerate()
        .map(|(i, s)| {
            let cap = simulate_cap(s.true_center_scanner, 19.05, 5000, 0.03, 0.005, 100 + i as u64);
            proto::SphereObservation {
                joints: Some(proto::JointState { joints_deg: s.observation.joints_deg.clone() }),
                scanner: Some(proto::sphere_observation::Scanner::SphereCloud(proto::PointCloud {
                    source: Some(proto::point_cloud::Source::Points(proto::PackedPoints {
                        xyz: cap.iter().flatten().copied().collect(),
                        ..Default::default()
                    })),
                    ..Default::default()
                })),
                center_base: Some(v3(&s.observation.center_base)),
                label: s.observation.label.clone(),
            }
        })
        .collect();
    let req = proto::CalibrateRequest { observations, sphere_radius_mm: 19.05, ..Default::default() };
    let no_paths = |_: &str, f: &str| -> Result<grindvis_core::cloud::PointCloud, grindvis_service::wire::FieldError> {
        Err(grindvis_service::wire::FieldError { field: f.into(), reason: "no paths here".into() })
    };
    let (o, fits) = grindvis_service::rpc::sphere_observations(&req, |c, f| {
        grindvis_service::wire::calibration::cloud(c, f, &no_paths)
    })
    .unwrap();
    assert_eq!(fits.len(), 54);
    let errs: Vec<f64> =
        o.iter().zip(&cell.train).map(|(a, s)| (a.center_scanner - s.true_center_scanner).norm()).collect();
    let center = ResidualStats::of(&errs);
    eprintln!("sphere centers vs truth: mean {:.4} max {:.4} mm", center.mean_mm, center.max_mm);
    assert!(center.max_mm < 0.01, "{center:?}");
    let report = calibrate(&cell.model, &o, &CalibrateOptions::default()).unwrap();
    let (floor, got) = held_out(&cell, &report.calibration);
    eprintln!(
        "sphere clouds: held-out floor {:.4}, got {:.4} (max {:.4} vs {:.4})",
        floor.mean_mm, got.mean_mm, got.max_mm, floor.max_mm
    );
    assert!(got.mean_mm <= 1.3 * floor.mean_mm);
    assert!(got.max_mm <= 1.3 * floor.max_mm);
}
