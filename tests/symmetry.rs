//! Symmetric parts: the sample's own symmetries are found when its model is built; twin
//! poses by an exact symmetry put the same surface under the scan and are one answer; a
//! feature that breaks a symmetry decides the pose where the scan shows it, and where it does
//! not, Detect refuses and says why. A narrow view with outliers, and a table with a second
//! object beside the part, still register.

use std::f64::consts::PI;

use grindvis_core::inspect::{detect, DetectError, DetectParams, DetectResult};
use grindvis_core::math::{rms_between, Iso3};
use grindvis_core::registration::{
    exclusive_inliers, register, Explained, GateFailure, RegistrationParams, RegistrationTimings, SampleModel,
    SampleSymmetry, ScanFeatures,
};
use grindvis_synth::{
    boss_box, builtin_part, distance_to_polyline, generate, hole_plate, load_mesh, procedural_part, PartFamily,
    PointKind, RidgeSpec, ScannerModel, Scene, SceneParams, TriMesh, HOLE_PLATE_PITCH_MM,
};
use nalgebra::Vector3;

/// The part turned so that its top face (+z, with the boss) faces the scanner.
fn top_up(mesh: &TriMesh) -> TriMesh {
    mesh.transformed(&Iso3::rotation(Vector3::x() * PI))
}

/// A scene of `mesh` nearly in its own orientation (the scanner looks along +z, so it sees
/// the mesh's −z side), with `beads` beads of 30 mm.
fn scene(mesh: &TriMesh, seed: u64, beads: usize) -> Scene {
    let ridges = vec![RidgeSpec { length_mm: 30.0, ..RidgeSpec::default() }; beads];
    generate(mesh, &SceneParams { ridges, max_rotation_deg: 20.0, ..SceneParams::with_seed(seed) })
}

/// The half turn about the part's z axis among `symmetries`.
fn half_turn(symmetries: &[SampleSymmetry]) -> Option<&SampleSymmetry> {
    symmetries.iter().find(|s| {
        let axis = s.motion.rotation.axis().map_or(0.0, |a| a.z.abs());
        axis > 0.99 && (s.motion.rotation.angle() - PI).abs() < 2f64.to_radians()
    })
}

/// RMS distance (mm) of the sample between the chosen pose and the truth, or the truth moved
/// by any of `symmetries`, whichever is nearest.
fn pose_error_up_to(scene: &Scene, chosen: &Iso3, symmetries: &[SampleSymmetry]) -> f64 {
    let pts = &scene.sample.points;
    std::iter::once(Iso3::identity())
        .chain(symmetries.iter().map(|s| s.motion))
        .map(|m| rms_between(pts, chosen, &(scene.scan_from_sample * m)))
        .fold(f64::INFINITY, f64::min)
}

/// Largest and mean distance (mm) of the target's path from the nearest true crest.
fn off_crest(scene: &Scene, r: &DetectResult, t: usize) -> (f64, f64) {
    let crests: Vec<Vec<Vector3<f64>>> =
        scene.ridges.iter().map(|r| r.crest.iter().map(|p| Vector3::from(*p)).collect()).collect();
    let d: Vec<f64> = r.targets[t]
        .path
        .iter()
        .map(|p| crests.iter().map(|c| distance_to_polyline(&p.position, c).0).fold(f64::INFINITY, f64::min))
        .collect();
    (d.iter().copied().fold(0.0, f64::max), d.iter().sum::<f64>() / d.len().max(1) as f64)
}

#[test]
fn an_exactly_symmetric_box_is_flagged_and_answered_with_its_path() {
    let mesh = top_up(&boss_box(false).mesh);
    let params = DetectParams::default();
    for seed in [1u64, 2, 3] {
        let scene = scene(&mesh, seed, 1);
        let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
        let turn = half_turn(&model.symmetries).unwrap_or_else(|| panic!("seed {seed}: {:?}", model.symmetries));
        assert!(turn.is_exact(), "seed {seed}: the half turn carries only {:.3} of the box onto itself", turn.fitness);
        let r = detect(&model, &scene.scan, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        assert!(r.registration.symmetries.iter().any(SampleSymmetry::is_exact), "seed {seed}: not flagged");
        let err = pose_error_up_to(&scene, &r.registration.scan_from_sample, &model.symmetries);
        assert!(err <= 0.1, "seed {seed}: pose {err:.3} mm from the truth and its twins");
        assert_eq!(r.targets.len(), 1, "seed {seed}: one bead");
        let (max, mean) = off_crest(&scene, &r, 0);
        assert!(mean <= 0.3 && max <= 1.0, "seed {seed}: path {mean:.3} / {max:.3} mm off the crest");
    }
}

#[test]
fn a_hole_that_breaks_the_symmetry_decides_where_it_is_seen_and_refuses_where_not() {
    let part = boss_box(true);
    let params = DetectParams::default();
    // The top faces the scanner: the hole is in view, and only the true pose explains it.
    let mesh = top_up(&part.mesh);
    for seed in [4u64, 5] {
        let scene = scene(&mesh, seed, 0);
        let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
        let turn = half_turn(&model.symmetries).unwrap_or_else(|| panic!("seed {seed}: {:?}", model.symmetries));
        assert!(!turn.is_exact() && turn.fitness > 0.9, "seed {seed}: half turn self-fitness {:.3}", turn.fitness);
        let r = detect(&model, &scene.scan, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let err = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
        assert!(err <= 0.1, "seed {seed}: pose {err:.3} mm off");
        assert!(r.targets.is_empty(), "seed {seed}: {} targets on a clean part", r.targets.len());
    }
    // The bottom faces the scanner: nothing in view tells the half turn apart.
    for seed in [6u64, 7] {
        let scene = scene(&part.mesh, seed, 0);
        let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
        match detect(&model, &scene.scan, &params) {
            Err(DetectError::Unreliable { failure, .. }) => assert!(
                matches!(failure, GateFailure::HiddenAsymmetry { .. } | GateFailure::Ambiguous { .. }),
                "seed {seed}: refused for another reason: {failure}"
            ),
            Err(e) => panic!("seed {seed}: {e}"),
            Ok(r) => panic!(
                "seed {seed}: answered a view that cannot tell the pose, {:.3} mm off ({:?}; symmetries {:?})",
                rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample),
                r.registration.quality,
                model.symmetries.iter().map(|s| s.fitness).collect::<Vec<_>>()
            ),
        }
    }
}

/// The points the chosen pose explains, found once and compared with each rival's: the hole
/// seen from above tells the truth from its half turn (points only the truth explains, few
/// the other way), a pose is never apart from itself, and the kept set answers only for the
/// pose, noise and reach it was found with.
#[test]
fn the_points_a_choice_explains_tell_its_twin_apart() {
    let part = boss_box(true);
    let params = DetectParams::default();
    let scene = scene(&top_up(&part.mesh), 4, 0);
    let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
    let turn = half_turn(&model.symmetries).unwrap_or_else(|| panic!("{:?}", model.symmetries));
    let (truth, twin) = (scene.scan_from_sample, scene.scan_from_sample * turn.motion);
    let points = &scene.scan.points;
    let (d_in, noise, reach) = (0.3, 0.02, 2.0 * model.scales.fine_voxel_mm);
    let chosen = Explained::new(&model, points, &truth, d_in, noise, reach);
    let apart = chosen.apart_from(&model, points, &twin);
    assert!(
        apart.chosen_clearly_better() && apart.chosen_only >= 3 * apart.rival_only,
        "the hole must speak for the truth: {apart:?}"
    );
    let the_other_way = exclusive_inliers(&model, points, &twin, &truth, d_in, noise, reach);
    assert_eq!((the_other_way.chosen_only, the_other_way.rival_only), (apart.rival_only, apart.chosen_only));
    let itself = chosen.apart_from(&model, points, &truth);
    assert_eq!((itself.chosen_only, itself.rival_only), (0, 0));
    assert!(chosen.is_for(points.len(), &truth, d_in, noise, reach));
    assert!(!chosen.is_for(points.len(), &twin, d_in, noise, reach));
    assert!(!chosen.is_for(points.len(), &truth, d_in, 0.05, reach));
    assert!(!chosen.is_for(points.len(), &truth, d_in, noise, 2.0 * reach));
    assert!(!chosen.is_for(points.len() - 1, &truth, d_in, noise, reach));
}

/// A window of about 13 % of the sample's surface, with 2 % outliers: registered right, or
/// refused where the window shows too little to fix the pose — never accepted wrong.
#[test]
fn a_narrow_view_with_outliers_registers() {
    let mesh = builtin_part();
    let mut registered = 0;
    let seeds = [11u64, 12, 13, 14, 15];
    for seed in seeds {
        let mut scene = generate(&mesh, &SceneParams { ridges: vec![], ..SceneParams::with_seed(seed) });
        // A narrower field of view: keep the scan points whose viewing direction lies in a
        // square window around one point's, sized to 13 % of the sample's points (both are
        // sampled at the same spacing).
        let keep = (0.13 * scene.sample.points.len() as f64) as usize;
        let dir = |p: &[f32; 3]| (p[0] / p[2], p[1] / p[2]);
        let center = dir(&scene.scan.points[scene.scan.points.len() / 3]);
        let off = |p: &[f32; 3]| {
            let (u, v) = dir(p);
            (u - center.0).abs().max((v - center.1).abs())
        };
        let mut by_distance: Vec<[f32; 3]> = scene.scan.points.clone();
        by_distance.sort_by(|a, b| off(a).total_cmp(&off(b)));
        by_distance.truncate(keep.min(by_distance.len()));
        let (lo, hi) = by_distance.iter().fold(([f32::MAX; 3], [f32::MIN; 3]), |(lo, hi), p| {
            ([0, 1, 2].map(|k| lo[k].min(p[k])), [0, 1, 2].map(|k| hi[k].max(p[k])))
        });
        let mut rng = grindvis_core::rng::Rng::new(seed);
        let outliers = by_distance.len() / 50;
        for _ in 0..outliers {
            by_distance.push([0, 1, 2].map(|k| rng.range(f64::from(lo[k]) - 10.0, f64::from(hi[k]) + 10.0) as f32));
        }
        scene.scan = grindvis_core::cloud::PointCloud::from_points(by_distance);
        let params = RegistrationParams::default();
        let model = SampleModel::build(&scene.sample, &params).unwrap();
        let reg = register(&model, &scene.scan, &params).unwrap();
        let err = rms_between(&scene.sample.points, &reg.scan_from_sample, &scene.scan_from_sample);
        let verdict = params.gate.check(&reg.quality);
        eprintln!("seed {seed}: pose {err:.3} mm off, verdict {verdict:?}");
        if verdict.is_ok() {
            // A window onto a smooth stretch may not determine the pose (a refusal), but an
            // accepted pose must be right.
            assert!(err <= 0.1, "seed {seed}: a narrow view passed the gate {err:.3} mm off");
            registered += 1;
        }
    }
    assert!(registered >= 4, "narrow views registered right: {registered} of {}", seeds.len());
}

/// A table under the part and a fixture block beside it, through the realistic scanner: the
/// pose is right, the table is found and set aside (none of the part with it), and the
/// response says how much of the scan was clutter.
#[test]
fn a_table_and_a_second_object_do_not_sink_the_registration() {
    let mesh = builtin_part();
    let params = DetectParams::default();
    for seed in [21u64, 22] {
        let scanner = ScannerModel { fixture: true, ..ScannerModel::default() };
        let scene = generate(
            &mesh,
            &SceneParams { table: true, scanner: Some(scanner), ridges: vec![], ..SceneParams::with_seed(seed) },
        );
        let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
        let r = detect(&model, &scene.scan, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let err = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
        assert!(err <= 0.1, "seed {seed}: pose {err:.3} mm off");
        // The truth: the table, and the scan points farther than 5 mm from the sample at the
        // true pose.
        let inv = scene.scan_from_sample.inverse();
        let far = scene
            .scan
            .points
            .iter()
            .zip(&scene.kinds)
            .filter(|(q, kind)| {
                let p = inv * nalgebra::Point3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2]));
                **kind == PointKind::Table
                    || model.fine.grid.nearest_within(&[p.x as f32, p.y as f32, p.z as f32], 5.0).is_none()
            })
            .count();
        let table = scene.kinds.iter().filter(|k| **k == PointKind::Table).count() as f64 / scene.kinds.len() as f64;
        let on_support = r.registration.quality.support_plane;
        assert!(
            on_support > 0.5 * table && on_support <= table + 0.05,
            "seed {seed}: {on_support:.3} of the scan set aside as the table, {table:.3} true"
        );
        // The plane set aside is the table's, and the part does not lie on it.
        let mut tm = RegistrationTimings::default();
        let feats = ScanFeatures::build(&model, &scene.scan, &params.registration, &mut tm).unwrap();
        assert_eq!(feats.support_planes.len(), 1, "seed {seed}");
        let plane = feats.support_planes[0];
        let of_kind = |kind: PointKind, near: bool| {
            scene
                .scan
                .points
                .iter()
                .zip(&scene.kinds)
                .filter(|(p, k)| **k == kind && (plane.distance(p).abs() <= 0.5) == near)
                .count()
        };
        let (table_on, table_off) = (of_kind(PointKind::Table, true), of_kind(PointKind::Table, false));
        assert!(100 * table_on >= 99 * (table_on + table_off), "seed {seed}: {table_off} table points off the plane");
        let part_on = of_kind(PointKind::Part, true);
        assert!(
            part_on * 100 <= of_kind(PointKind::Part, false),
            "seed {seed}: {part_on} points of the part on the table's plane"
        );
        let clutter_truth = far as f64 / scene.scan.points.len() as f64;
        let clutter = r.registration.quality.clutter();
        assert!(
            (clutter - clutter_truth).abs() <= 0.1,
            "seed {seed}: clutter {clutter:.3} reported, {clutter_truth:.3} true"
        );
    }
}

/// Housings with a fixture beside them in random scenes, where a pose off the truth and a
/// rival that explains the scan as well from elsewhere were both found, and then a twin of
/// the choice (the part is symmetric under a half turn, or but for its boss) was refined
/// too: the twin, which the points each pose explains alone tell apart from the choice,
/// must not hide the rival from the gate. Detect refuses, or answers with the right pose.
#[test]
fn a_twin_of_the_choice_never_hides_a_rival_that_makes_the_view_ambiguous() {
    let params = DetectParams::default();
    for (seed, from_mesh) in [(9012u64, false), (9017, true)] {
        let part = procedural_part(PartFamily::Housing, seed);
        let scene = generate(&part.mesh, &SceneParams::random(seed, None));
        let model = if from_mesh {
            SampleModel::from_mesh(&part.mesh, &params.registration).unwrap()
        } else {
            SampleModel::build(&scene.sample, &params.registration).unwrap()
        };
        match detect(&model, &scene.scan, &params) {
            Err(DetectError::Unreliable { failure, .. }) => assert!(
                matches!(failure, GateFailure::Ambiguous { .. } | GateFailure::HiddenAsymmetry { .. }),
                "seed {seed}: refused for another reason: {failure}"
            ),
            Err(e) => panic!("seed {seed}: {e}"),
            Ok(r) => {
                let exact: Vec<SampleSymmetry> = model.symmetries.iter().filter(|s| s.is_exact()).cloned().collect();
                let err = pose_error_up_to(&scene, &r.registration.scan_from_sample, &exact);
                assert!(err <= 0.5, "seed {seed}: accepted {err:.3} mm off the truth and its exact twins");
            }
        }
    }
}

/// Nearly symmetric parts (a housing's one boss, a flange's odd hole) seen with the feature
/// that breaks the symmetry barely in view: a few dozen of the scan's 40k points. The choice
/// and its twin are told apart on every fine scan point, not on the ICP subset alone, where
/// the feature is a handful of points on both sides. Detect answers, with the right pose and
/// every bead's path on its crest.
#[test]
fn a_feature_barely_in_view_decides_between_near_twins() {
    let params = DetectParams::default();
    for (family, seed) in [(PartFamily::Housing, 9019u64), (PartFamily::Flange, 12019)] {
        let part = procedural_part(family, seed);
        let scene = generate(&part.mesh, &SceneParams::random(seed, None));
        let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
        assert!(
            model.symmetries.iter().any(|s| !s.is_exact()),
            "seed {seed}: no near symmetry found ({:?}): the test shows nothing",
            model.symmetries.iter().map(|s| s.fitness).collect::<Vec<_>>()
        );
        let r = detect(&model, &scene.scan, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let off = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
        assert!(off <= 0.1, "seed {seed}: {off:.3} mm off the truth");
        assert_eq!(r.targets.len(), scene.ridges.len(), "seed {seed}: one target per bead");
        for t in 0..r.targets.len() {
            let (max, mean) = off_crest(&scene, &r, t);
            assert!(max <= 1.0 && mean <= 0.3, "seed {seed}: target {t} path {mean:.2} / {max:.2} mm off the crest");
        }
    }
}

/// A pocketed block whose coarse choice is replaced twice before the truth, the half turn of
/// the second replacement, is among the candidates: each choice that changes gets its own
/// twins and half turns tried.
#[test]
fn a_choice_replaced_twice_still_gets_its_half_turn_tried() {
    let params = DetectParams::default();
    let seed = 10010;
    let part = procedural_part(PartFamily::PocketedBlock, seed);
    let scene = generate(&part.mesh, &SceneParams::random(seed, None));
    let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
    let r = detect(&model, &scene.scan, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
    let off = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
    assert!(off <= 0.1, "seed {seed}: {off:.3} mm off the truth");
}

/// A plate with a row of holes at a known pitch: the pitch is found as a repeat of the part
/// (a translation, no symmetry); a part without one has none.
#[test]
fn a_plates_hole_pitch_is_found_as_a_repeat_and_a_cast_part_has_none() {
    let params = RegistrationParams::default();
    let plate = generate(&hole_plate().mesh, &SceneParams { seed: 1, spacing_mm: 0.4, ..SceneParams::default() });
    let model = SampleModel::build(&plate.sample, &params).unwrap();
    assert!(!model.symmetries.iter().any(SampleSymmetry::is_exact), "{:?}", model.symmetries);
    let pitch = |s: &SampleSymmetry| {
        let t = s.motion.translation.vector;
        let along = t.x.abs();
        (s.motion.rotation.angle().to_degrees(), (along - HOLE_PLATE_PITCH_MM).abs().max(t.y.abs()).max(t.z.abs()))
    };
    let found: Vec<(f64, f64)> = model.repeats.iter().map(pitch).collect();
    assert!(
        found.iter().any(|&(angle, off)| angle < 0.5 && off <= 3.0),
        "no repeat within 3 mm of the {HOLE_PLATE_PITCH_MM} mm pitch along x: {found:?} (turn °, mm off)"
    );
    let cast = generate(&builtin_part(), &SceneParams { seed: 1, spacing_mm: 0.4, ..SceneParams::default() });
    let model = SampleModel::build(&cast.sample, &params).unwrap();
    assert!(model.repeats.is_empty(), "the cast part repeats: {:?}", model.repeats);
}

/// A plate whose view shows holes and one edge, where the coarse stage's hypotheses and the
/// rival replacing the choice all sit one pitch off the truth: the truth is the choice moved
/// by a repeat of the plate, tried as a candidate. Refused as ambiguous or answered right,
/// never answered a pitch off.
#[test]
fn a_view_of_a_hole_pattern_is_not_answered_a_pitch_off() {
    let params = DetectParams::default();
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data/plate_holes.STL");
    let mesh = load_mesh(&data).unwrap().scaled_to_longest_side(200.0);
    let seed = 26002;
    let scene = generate(&mesh, &SceneParams::random(seed, None));
    let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
    assert!(!model.repeats.is_empty(), "the plate's repeats were not found");
    match detect(&model, &scene.scan, &params) {
        Ok(r) => {
            let off = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
            assert!(off <= 0.5, "answered {off:.3} mm off the truth");
        }
        Err(DetectError::Unreliable { .. }) => {}
        Err(e) => panic!("{e}"),
    }
}
