//! Registration against ground truth on synthetic scenes (docs/DESIGN.md "Data for tests"):
//! curved parts sampled independently for sample and scan, a raised ridge, 0.03 mm noise,
//! a partial view, ~1% outliers, the part in a random pose (rotation up to 180°).

use grindvis_core::cloud::KdIndex;
use grindvis_core::math::{rms_between, to_f32, to_point, Iso3};
use grindvis_core::registration::{
    register, CoarseMethod, GateFailure, IcpMethod, Registration, RegistrationParams, SampleModel,
};
use grindvis_synth::{
    boss_box, builtin_part, generate, read_stl, PointKind, ScannerModel, Scene, SceneParams, TriMesh,
};

fn mesh(name: &str, longest_mm: f64) -> TriMesh {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name);
    read_stl(&std::fs::read(path).unwrap()).unwrap().scaled_to_longest_side(longest_mm)
}

/// RMS (mm) between the sample points moved by the estimate and by the truth.
fn pose_error(scene: &Scene, reg: &Registration) -> f64 {
    rms_between(&scene.sample.points, &reg.scan_from_sample, &scene.scan_from_sample)
}

fn run(scene: &Scene, params: &RegistrationParams) -> (Registration, f64) {
    let model = SampleModel::build(&scene.sample, params).unwrap();
    let reg = register(&model, &scene.scan, params).unwrap();
    let err = pose_error(scene, &reg);
    (reg, err)
}

#[test]
fn default_recovers_every_one_of_24_random_poses() {
    let part = builtin_part();
    let params = RegistrationParams::default();
    let mut worst = 0.0f64;
    for seed in 0..24 {
        let scene = generate(&part, &SceneParams::with_seed(seed));
        let (reg, err) = run(&scene, &params);
        eprintln!(
            "seed {seed:2}: angle {:6.1} deg, error {err:.4} mm, fitness {:.3}, rmse {:.4} mm, coarse {:.1} ms, icp {:.1} ms",
            scene.scan_from_sample.rotation.angle().to_degrees(),
            reg.quality.fitness,
            reg.quality.inlier_rmse_mm,
            reg.timings.coarse_ms,
            reg.timings.icp_ms
        );
        assert!(err < 0.05, "seed {seed}: pose error {err} mm");
        assert!(params.gate.check(&reg.quality).is_ok(), "seed {seed}: gate refused a correct registration");
        worst = worst.max(err);
    }
    eprintln!("worst pose error {worst:.4} mm");
}

/// CAD parts with large flat faces (trimesh's machined block and riser plate) are much harder
/// for FPFH than the cast built-in part: many points look alike, and some views are nearly
/// symmetric. Measured, not hidden: the test asserts the success rate we reach and prints
/// every result, including any wrong pose that the gate let through. A nearly symmetric view
/// whose other pose never appears among the RANSAC hypotheses is found by the search for a
/// congruent copy of the scanned region on the sample (`congruent_alternatives`).
#[test]
fn real_cad_parts_success_rate() {
    let params = RegistrationParams::default();
    let mut right = 0;
    let mut wrong_passed = 0;
    let mut total = 0;
    for (name, size) in [("idler_riser.STL", 140.0), ("featuretype.STL", 150.0)] {
        let part = mesh(name, size);
        for seed in 100..106 {
            let scene = generate(&part, &SceneParams::with_seed(seed));
            let (reg, err) = run(&scene, &params);
            let passed = params.gate.check(&reg.quality).is_ok();
            eprintln!(
                "{name} seed {seed}: error {err:.4} mm, fitness {:.3}, rmse {:.3} mm, gate {}",
                reg.quality.fitness,
                reg.quality.inlier_rmse_mm,
                if passed { "pass" } else { "refuse" }
            );
            total += 1;
            if err < 0.05 {
                right += 1;
            } else if passed && err > 1.0 {
                // a wrong basin, not an imprecise right one
                wrong_passed += 1;
            }
        }
    }
    eprintln!("CAD parts: {right} of {total} registered, {wrong_passed} wrong poses passed the gate");
    // Measured on this generator: 10 of 12 within 0.05 mm; the nearly symmetric riser view
    // (seed 104, whose other pose is 58 mm away) is refused as ambiguous since the congruent-
    // copy search found that pose; one view (riser 100) is refused for zero fitness. Before
    // that search: 8 of 12, and the symmetric view passed the gate 60 mm off.
    assert!(right >= 9, "only {right} of {total} CAD scenes registered");
    assert_eq!(wrong_passed, 0, "{wrong_passed} wrong poses passed the gate");
}

#[test]
fn sample_without_normals_a_single_scan_of_the_qualified_part() {
    let part = builtin_part();
    let params = RegistrationParams { sample_viewpoint: [0.0, 0.0, -400.0], ..RegistrationParams::default() };
    for seed in 200..204 {
        let sp = SceneParams { sample_normals: false, max_rotation_deg: 40.0, ..SceneParams::with_seed(seed) };
        let scene = generate(&part, &sp);
        assert!(scene.sample.normals.is_none());
        let (reg, err) = run(&scene, &params);
        eprintln!("seed {seed}: error {err:.4} mm, fitness {:.3}", reg.quality.fitness);
        assert!(err < 0.05, "seed {seed}: pose error {err} mm");
    }
}

#[test]
fn paper_sac_ia_with_lm_then_icp() {
    let part = builtin_part();
    let params = RegistrationParams { coarse: CoarseMethod::SacIa, ..RegistrationParams::default() };
    // The paper's SAC-IA (one hypothesis, no rival screen) lands in a wrong basin on some
    // views: seed 302's, whose bead hides the surface behind it, is 11 mm off.
    let mut right = 0;
    for seed in [300, 301, 302] {
        let scene = generate(&part, &SceneParams::with_seed(seed));
        let (reg, err) = run(&scene, &params);
        eprintln!("SAC-IA seed {seed}: error {err:.4} mm, coarse fitness {:.3}", reg.coarse.fitness);
        right += usize::from(err < 0.05);
    }
    assert!(right >= 2, "SAC-IA registered only {right} of 3 views within 0.05 mm");
}

#[test]
fn point_to_point_icp_is_available() {
    let part = builtin_part();
    let params = RegistrationParams { icp: IcpMethod::PointToPoint, ..RegistrationParams::default() };
    let scene = generate(&part, &SceneParams::with_seed(400));
    let (_, err) = run(&scene, &params);
    eprintln!("point-to-point: error {err:.4} mm");
    // Point-to-point on independently resampled surfaces stalls at a fraction of the
    // spacing (0.2-0.5 mm in PCL; 0.21 mm here); it must still land
    // in the right basin. Point-to-plane, the default, reaches 0.01-0.03 mm on the same scenes.
    assert!(err < 0.3, "pose error {err} mm");
}

#[test]
fn same_seed_same_transform_at_one_and_two_threads() {
    let part = builtin_part();
    let scene = generate(&part, &SceneParams::with_seed(7));
    for coarse in [CoarseMethod::Ransac, CoarseMethod::SacIa] {
        let params = RegistrationParams { coarse, ..RegistrationParams::default() };
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap();
        let a: Iso3 = one.install(|| run(&scene, &params).0.scan_from_sample);
        let b: Iso3 = two.install(|| run(&scene, &params).0.scan_from_sample);
        assert_eq!(a, b, "{coarse:?}: thread count changed the result");
    }
}

#[test]
fn gate_refuses_a_scan_of_another_part() {
    let params = RegistrationParams::default();
    let scene_a = generate(&builtin_part(), &SceneParams::with_seed(500));
    let scene_b = generate(&mesh("featuretype.STL", 150.0), &SceneParams::with_seed(501));
    let model = SampleModel::build(&scene_a.sample, &params).unwrap();
    let reg = register(&model, &scene_b.scan, &params).unwrap();
    eprintln!("wrong part: fitness {:.3} rmse {:.3}", reg.quality.fitness, reg.quality.inlier_rmse_mm);
    assert!(
        params.gate.check(&reg.quality).is_err(),
        "gate passed a registration to the wrong part: {:?}",
        reg.quality
    );
}

/// The boxed part's model against a scan of another part on a table with a plain fixture
/// block beside it: the model fits the block's faces, and only its boss, which the block
/// lacks, shows the pose is wrong — the scanner looks straight through it. Few scan points
/// lie behind the sample (the block's top where the boss should stand), so the share of
/// points behind passes; the seen-through region does not.
#[test]
fn a_sample_set_on_a_fixture_block_that_lacks_its_boss_is_refused() {
    let params = RegistrationParams::default();
    let sample = generate(&boss_box(false).mesh, &SceneParams { seed: 11, spacing_mm: 0.4, ..SceneParams::default() });
    let model = SampleModel::build(&sample.sample, &params).unwrap();
    let scanner = Some(ScannerModel { fixture: true, ..ScannerModel::default() });
    let scene = generate(
        &builtin_part(),
        // The whole part in view, so that the field of view does not cut the fixture.
        &SceneParams { seed: 19, spacing_mm: 0.18, table: true, partial: false, scanner, ..SceneParams::default() },
    );
    let reg = register(&model, &scene.scan, &params).unwrap();
    // Where the pose put the box: on the fixture block.
    let placed: Vec<[f32; 3]> =
        model.fine.cloud.points.iter().map(|p| to_f32(&reg.scan_from_sample.transform_point(&to_point(p)))).collect();
    let kd = KdIndex::new(&placed);
    let (mut on_block, mut on_any) = (0, 0);
    for (q, kind) in scene.scan.points.iter().zip(&scene.kinds) {
        if kd.nearest(q).is_some_and(|n| n.distance < 0.3) {
            on_any += 1;
            on_block += usize::from(*kind == PointKind::Clutter);
        }
    }
    assert!(on_block > 50_000 && on_block * 100 > 99 * on_any, "{on_block} of {on_any} on the block");
    assert!(reg.quality.see_through < params.gate.max_see_through, "{:?}", reg.quality);
    match params.gate.check(&reg.quality) {
        Err(GateFailure::SeesThroughRegion { share, max }) => assert!(share > 2.0 * max, "{share} vs {max}"),
        other => panic!("expected the seen-through region to refuse: {other:?} ({:?})", reg.quality),
    }
}

#[test]
fn empty_and_tiny_inputs_are_errors_not_panics() {
    let params = RegistrationParams::default();
    let empty = grindvis_core::cloud::PointCloud::default();
    assert!(SampleModel::build(&empty, &params).is_err());
    let scene = generate(&builtin_part(), &SceneParams::with_seed(1));
    let model = SampleModel::build(&scene.sample, &params).unwrap();
    assert!(register(&model, &empty, &params).is_err());
    let few = grindvis_core::cloud::PointCloud::from_points(scene.scan.points[..10].to_vec());
    assert!(register(&model, &few, &params).is_err());
    let bad = RegistrationParams { voxel_mm: Some(-1.0), ..RegistrationParams::default() };
    assert!(SampleModel::build(&scene.sample, &bad).is_err());
}

/// trimesh's fandisk (160 mm; provenance in tests/data/README.md): every view registers or is
/// refused, never a wrong pose, and at least five of the six register to 0.05 mm.
#[test]
fn fandisk_views_register_or_are_refused() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fandisk.obj");
    let part = grindvis_synth::read_obj(&std::fs::read(path).unwrap()).unwrap().scaled_to_longest_side(160.0);
    let params = RegistrationParams::default();
    let mut right = 0;
    for seed in 700..706 {
        let scene = generate(&part, &SceneParams::with_seed(seed));
        let (reg, err) = run(&scene, &params);
        let passed = params.gate.check(&reg.quality).is_ok();
        eprintln!(
            "fandisk seed {seed}: error {err:.4} mm, fitness {:.3}, rmse {:.3} mm, gate {}",
            reg.quality.fitness,
            reg.quality.inlier_rmse_mm,
            if passed { "pass" } else { "refuse" }
        );
        if err < 0.05 {
            right += 1;
        } else {
            assert!(!passed || err < 1.0, "seed {seed}: a pose {err} mm off passed the gate");
        }
    }
    eprintln!("fandisk: {right} of 6 registered");
    assert!(right >= 5, "only {right} of 6 fandisk views registered to 0.05 mm");
}

/// Machined parts seen where their FPFH matches bear out nothing (mutual matches right under
/// the truth: 0 of 61 on a featuretype view, 0 of 771 on an angle block seen edge-on, 1 of 114
/// on a housing): the point-pair vote proposes the pose, and it registers and passes the gate.
#[test]
fn views_without_a_right_fpfh_match_are_found_by_the_point_pair_vote() {
    use grindvis_synth::{procedural_part, PartFamily};
    let params = RegistrationParams::default();
    let scenes: [(TriMesh, u64); 3] = [
        (mesh("featuretype.STL", 150.0), 3007),
        (mesh("angle_block.STL", 110.0), 6019),
        (procedural_part(PartFamily::Housing, 9007).mesh, 9007),
    ];
    for (part, seed) in scenes {
        let scene = generate(&part, &SceneParams::random(seed, None));
        let (reg, err) = run(&scene, &params);
        eprintln!("seed {seed}: {err:.4} mm off, fitness {:.3}", reg.quality.fitness);
        // Found by the vote, not tens of mm off; over the whole part a small tilt beyond the
        // view (0.13–0.20 mm on the featuretype view) is left, the noise floor not reached.
        assert!(err <= 0.25, "seed {seed}: {err:.3} mm off the truth");
        assert_eq!(params.gate.check(&reg.quality), Ok(()), "seed {seed}: the right pose is refused");
    }
}

/// A fandisk on a table with a fixture beside it, where a pose 165 mm off explains a little
/// more of the scan than the truth: a looser rival explaining more of it outranked the truth
/// as the rival the gate weighs, then a replacement of the choice kept only that one, and the
/// pose was accepted. Every rival weighed is measured against the final choice: the gate
/// refuses the view as ambiguous, or the pose is right.
#[test]
fn a_loose_rival_never_hides_a_precise_one_from_the_gate() {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/fandisk.obj");
    let part = grindvis_synth::load_mesh(&path).unwrap().scaled_to_longest_side(160.0);
    let params = RegistrationParams::default();
    let scene = generate(&part, &SceneParams::random(2019, None));
    let (reg, err) = run(&scene, &params);
    match params.gate.check(&reg.quality) {
        Ok(()) => assert!(err <= 0.5, "accepted {err:.3} mm off the truth"),
        Err(failure) => assert!(
            matches!(failure, grindvis_core::registration::GateFailure::Ambiguous { .. }),
            "refused for another reason: {failure}"
        ),
    }
}

/// Parts beside a fixture or on a table, where a wrong pose explains more of the scan than
/// the part itself but fails the gate on its own (a housing: 0.50 of the scan at 0.20 mm RMSE
/// against the truth's 0.37 at 0.06 mm; an angle block: 40 % of the scan seen through it).
/// The screens let the weaker candidates through, and the one the gate's tests pass wins.
#[test]
fn a_choice_the_gate_would_refuse_gives_way_to_a_clean_rival() {
    use grindvis_synth::{procedural_part, PartFamily};
    let params = RegistrationParams::default();
    for (family, seed) in [(PartFamily::Housing, 9009u64), (PartFamily::AngleBlock, 11001)] {
        let part = procedural_part(family, seed);
        let scene = generate(&part.mesh, &SceneParams::random(seed, None));
        let (reg, err) = run(&scene, &params);
        assert!(err <= 0.1, "seed {seed}: {err:.3} mm off the truth");
        assert_eq!(params.gate.check(&reg.quality), Ok(()), "seed {seed}: the right pose is refused");
    }
}

/// A plate on a table the view crops with it: the table is not wider than the plate, so it
/// is not taken for the support at once, and the plate's top face laid into it explains more
/// of the scan than the plate itself (209 mm off, passing the gate). All that pose explains
/// lies on the plane, so the other reading is registered too — the plane as the table — and
/// wins: it explains clearly more of the scan, with the part in front of the table, and as
/// tightly as the gate asks (0.148 mm; the plane alone fits to 0.089 mm, which says nothing
/// of the part).
#[test]
fn a_plate_on_a_table_cropped_to_its_size_is_not_laid_into_the_table() {
    let params = RegistrationParams::default();
    let (name, longest, seed) = ("plate_holes.STL", 200.0, 11003u64);
    let part = mesh(name, longest);
    let sp = SceneParams::random(seed, None);
    assert!(sp.table, "{name} {seed}: the scene has no table");
    let scene = generate(&part, &sp);
    let (reg, err) = run(&scene, &params);
    assert!(err <= 0.1, "{name} {seed}: {err:.3} mm off the truth");
    assert_eq!(params.gate.check(&reg.quality), Ok(()), "{name} {seed}: the right pose is refused");
    assert_eq!(reg.support_planes.len(), 1, "{name} {seed}: the table is the support");
    // The table's normal is the one the table points have.
    let table: Vec<[f32; 3]> =
        scene.scan.points.iter().zip(&scene.kinds).filter(|(_, k)| **k == PointKind::Table).map(|(p, _)| *p).collect();
    let on = table.iter().filter(|p| reg.support_planes[0].distance(p).abs() <= 1.0).count();
    assert!(on * 10 >= table.len() * 9, "{name} {seed}: {on} of {} table points on the support", table.len());
}

/// The other side of the same rule: an angle block whose base, seen behind its leg, faces the
/// scanner with nothing behind it is doubtful too, but the chosen pose explains the leg as
/// well (69 % of its inliers on the base): the base stays part of the part, not a table.
#[test]
fn a_face_of_the_part_that_looks_like_a_table_stays_part_of_the_part() {
    use grindvis_core::registration::{RegistrationTimings, ScanFeatures};
    use grindvis_synth::{procedural_part, PartFamily};
    let params = RegistrationParams::default();
    let seed = 11013;
    let part = procedural_part(PartFamily::AngleBlock, seed);
    let scene = generate(&part.mesh, &SceneParams::random(seed, None));
    let model = SampleModel::build(&scene.sample, &params).unwrap();
    let feats = ScanFeatures::build(&model, &scene.scan, &params, &mut RegistrationTimings::default()).unwrap();
    let face = feats.doubtful_support.expect("the base is doubtful");
    let on_face = scene
        .scan
        .points
        .iter()
        .zip(&scene.kinds)
        .filter(|(p, k)| **k == PointKind::Part && face.distance(p).abs() < 0.5);
    assert!(on_face.count() * 4 > scene.scan.len(), "the doubtful plane is the block's base");
    let reg = register(&model, &scene.scan, &params).unwrap();
    let err = pose_error(&scene, &reg);
    assert!(err <= 0.1, "{err:.3} mm off the truth");
    assert_eq!(params.gate.check(&reg.quality), Ok(()));
    assert!(reg.support_planes.is_empty(), "the base was taken for a table: {:?}", reg.support_planes);
}
