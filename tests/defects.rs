//! Detect on scenes with several beads, with pits, and measured by the realistic scanner
//! model next to a fixture block and on a table: one target per bead, none on a pit, on the
//! clutter or on mixed pixels; paths on the crest, bead height and width against the truth;
//! procedural machined parts and castings, exactly symmetric ones included.

use std::collections::BTreeMap;

use grindvis_core::inspect::{detect, DetectError, DetectParams, DetectResult};
use grindvis_core::registration::SampleModel;
use grindvis_synth::{
    builtin_part, distance_to_polyline, generate, procedural_part, BeadShape, Ground, PartFamily, PitSpec, PointKind,
    RidgeSpec, ScannerModel, Scene, SceneParams, Symmetry,
};
use nalgebra::Vector3;

/// Detect, or `None` when the gate refuses (any other error fails the test).
fn run(scene: &Scene) -> Option<DetectResult> {
    let params = DetectParams::default();
    let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
    match detect(&model, &scene.scan, &params) {
        Ok(r) => Some(r),
        Err(DetectError::Unreliable { failure, .. }) => {
            eprintln!("seed {}: refused ({failure})", scene.params.seed);
            None
        }
        Err(e) => panic!("seed {}: {e}", scene.params.seed),
    }
}

/// The truth kinds of a target's scan points.
fn kinds_of(scene: &Scene, indices: &[usize]) -> BTreeMap<String, usize> {
    let mut m = BTreeMap::new();
    for &i in indices {
        *m.entry(format!("{:?}", scene.kinds[i])).or_insert(0) += 1;
    }
    m
}

/// Largest distance (mm) of a target's path points from the nearest true crest.
fn off_crest(scene: &Scene, r: &DetectResult, t: usize) -> f64 {
    let crests: Vec<Vec<Vector3<f64>>> =
        scene.ridges.iter().map(|r| r.crest.iter().map(|p| Vector3::from(*p)).collect()).collect();
    r.targets[t]
        .path
        .iter()
        .map(|p| crests.iter().map(|c| distance_to_polyline(&p.position, c).0).fold(f64::INFINITY, f64::min))
        .fold(0.0, f64::max)
}

/// As many targets as beads, each of at least 90 % bead points, with its path within 1 mm of
/// a true crest.
fn one_target_per_bead_on_its_crest(scene: &Scene, r: &DetectResult, seed: u64) {
    assert_eq!(r.targets.len(), scene.ridges.len(), "seed {seed}: one target per bead");
    for (t, target) in r.targets.iter().enumerate() {
        let k = kinds_of(scene, &target.indices);
        let ridge = k.get("Ridge").copied().unwrap_or(0);
        assert!(ridge * 10 >= target.indices.len() * 9, "seed {seed}: target {t} is not on a bead: {k:?}");
        let off = off_crest(scene, r, t);
        assert!(off <= 1.0, "seed {seed}: target {t} path {off:.2} mm off the crest");
    }
}

#[test]
fn three_beads_give_three_targets_on_their_crests() {
    let spec = |len: f64| RidgeSpec { height_mm: 1.5, width_mm: 3.0, length_mm: len, ..RidgeSpec::default() };
    let mut accepted = 0;
    for seed in [21, 22, 23] {
        let scene = generate(
            &builtin_part(),
            &SceneParams { ridges: vec![spec(40.0), spec(30.0), spec(25.0)], ..SceneParams::with_seed(seed) },
        );
        assert_eq!(scene.ridges.len(), 3, "seed {seed}: the generator placed every bead");
        let Some(r) = run(&scene) else { continue };
        accepted += 1;
        assert_eq!(r.targets.len(), 3, "seed {seed}: one target per bead");
        for t in 0..3 {
            let off = off_crest(&scene, &r, t);
            assert!(off <= 1.0, "seed {seed}: target {t} path {off} mm off every crest");
        }
    }
    assert!(accepted >= 2, "only {accepted} of 3 three-bead scenes accepted");
}

#[test]
fn pits_are_never_targets() {
    let pits = vec![
        PitSpec { depth_mm: 2.0, diameter_mm: 8.0 },
        PitSpec { depth_mm: 1.0, diameter_mm: 5.0 },
        PitSpec { depth_mm: 0.4, diameter_mm: 3.0 },
    ];
    let mut accepted = 0;
    for seed in [31, 32, 33] {
        // Pits alone, and pits beside a bead.
        for ridges in [vec![], vec![RidgeSpec::default()]] {
            let n_ridges = ridges.len();
            let scene =
                generate(&builtin_part(), &SceneParams { ridges, pits: pits.clone(), ..SceneParams::with_seed(seed) });
            let pit_points = scene.kinds.iter().filter(|k| **k == PointKind::Pit).count();
            assert!(pit_points > 100, "seed {seed}: the pits are in the scan ({pit_points} points)");
            let Some(r) = run(&scene) else { continue };
            accepted += 1;
            assert_eq!(r.targets.len(), n_ridges, "seed {seed}: {n_ridges} beads, targets {}", r.targets.len());
            for t in &r.targets {
                let k = kinds_of(&scene, &t.indices);
                assert_eq!(k.get("Pit"), None, "seed {seed}: a target holds pit points {k:?}");
            }
        }
    }
    assert!(accepted >= 4, "only {accepted} of 6 scenes with pits accepted");
}

#[test]
fn no_target_on_the_table_the_fixture_or_mixed_pixels() {
    let mut accepted = 0;
    for seed in [41, 42, 43, 44] {
        let scanner = ScannerModel { fixture: true, ..ScannerModel::default() };
        let scene = generate(
            &builtin_part(),
            // The whole part in view, so that the fixture beside it is too.
            &SceneParams { table: true, partial: false, scanner: Some(scanner), ..SceneParams::with_seed(seed) },
        );
        let count = |k: PointKind| scene.kinds.iter().filter(|x| **x == k).count();
        assert!(count(PointKind::Clutter) > 0 && count(PointKind::MixedPixel) > 0 && count(PointKind::Table) > 0);
        let Some(r) = run(&scene) else { continue };
        accepted += 1;
        one_target_per_bead_on_its_crest(&scene, &r, seed);
    }
    assert!(accepted >= 3, "only {accepted} of 4 cluttered scenes accepted");
}

/// Each target matched to the bead whose crest its path follows: (target, bead, path mean,
/// path max) in mm.
fn matched(scene: &Scene, r: &DetectResult) -> Vec<(usize, usize, f64, f64)> {
    (0..r.targets.len())
        .filter_map(|t| {
            (0..scene.ridges.len())
                .map(|k| {
                    let crest: Vec<Vector3<f64>> = scene.ridges[k].crest.iter().map(|p| Vector3::from(*p)).collect();
                    let d: Vec<f64> =
                        r.targets[t].path.iter().map(|p| distance_to_polyline(&p.position, &crest).0).collect();
                    (t, k, d.iter().sum::<f64>() / d.len().max(1) as f64, d.iter().copied().fold(0.0, f64::max))
                })
                .min_by(|a, b| a.3.total_cmp(&b.3))
        })
        .collect()
}

/// Realistic scans of procedural parts with 1–3 beads of every course: one target per bead,
/// paths on the crest, each bead's height within 0.1 mm and width within 0.3 mm of the
/// truth.
#[test]
fn beads_on_machined_parts_and_castings_are_found_measured_and_followed() {
    let shapes = [BeadShape::Line, BeadShape::Arc, BeadShape::Wave, BeadShape::Spline];
    let (mut accepted, mut scenes) = (0, 0);
    for (k, family) in [PartFamily::PocketedBlock, PartFamily::AngleBlock, PartFamily::Casting].into_iter().enumerate()
    {
        for seed in 0..2u64 {
            let part = procedural_part(family, 50 + seed);
            let n = 1 + (seed as usize + k) % 3;
            let ridges = (0..n)
                .map(|i| RidgeSpec {
                    height_mm: 0.6 + 0.7 * i as f64,
                    width_mm: 2.0 + 0.6 * i as f64,
                    length_mm: 35.0,
                    max_turn_deg: 30.0,
                    shape: shapes[(i + k + seed as usize) % 4],
                    ..RidgeSpec::default()
                })
                .collect();
            let scanner = ScannerModel { fixture: seed == 1, ..ScannerModel::default() };
            let scene = generate(
                &part.mesh,
                &SceneParams { ridges, scanner: Some(scanner), ..SceneParams::with_seed(60 + 10 * k as u64 + seed) },
            );
            scenes += 1;
            let Some(r) = run(&scene) else { continue };
            accepted += 1;
            let name = format!("{} {seed}", family.name());
            assert_eq!(r.targets.len(), scene.ridges.len(), "{name}: one target per bead");
            let m = matched(&scene, &r);
            let mut beads: Vec<usize> = m.iter().map(|x| x.1).collect();
            beads.sort_unstable();
            beads.dedup();
            assert_eq!(beads.len(), scene.ridges.len(), "{name}: every bead has its target");
            for (t, b, mean, max) in m {
                let (target, truth) = (&r.targets[t], &scene.ridges[b]);
                assert!(mean <= 0.3 && max <= 1.0, "{name}: path {mean:.3} / {max:.3} mm off the crest");
                let mut ex: Vec<f64> = target.path.iter().map(|p| p.excess_mm).collect();
                ex.sort_by(f64::total_cmp);
                let h = ex[ex.len() / 2];
                assert!((h - truth.height_mm).abs() <= 0.1, "{name}: height {h:.3}, truth {:.3}", truth.height_mm);
                assert!(
                    (target.width_mm - truth.width_mm).abs() <= 0.3,
                    "{name}: width {:.3}, truth {:.3}",
                    target.width_mm,
                    truth.width_mm
                );
            }
        }
    }
    assert!(accepted * 6 >= scenes * 5, "only {accepted} of {scenes} scans of procedural parts accepted");
}

/// An exactly symmetric part (a flange's bolt circle, a housing's half turn): the twin
/// poses put the same surface under the scan, so Detect answers, with paths on the crest;
/// a clean scan of one gives no target.
#[test]
fn symmetric_parts_are_answered_not_refused() {
    let mut accepted = 0;
    let mut tried = 0;
    for (family, seed) in
        [(PartFamily::Flange, 0u64), (PartFamily::Flange, 1), (PartFamily::Housing, 0), (PartFamily::Housing, 2)]
    {
        let part = procedural_part(family, seed);
        if !matches!(part.symmetry, Symmetry::Rotational(_)) {
            continue;
        }
        for ridges in [vec![], vec![RidgeSpec { length_mm: 30.0, ..RidgeSpec::default() }]] {
            tried += 1;
            let n = ridges.len();
            let scene = generate(&part.mesh, &SceneParams { ridges, ..SceneParams::with_seed(90 + seed) });
            let Some(r) = run(&scene) else { continue };
            accepted += 1;
            assert_eq!(r.targets.len(), n, "{} {seed}: {n} beads", family.name());
            for (_, _, mean, max) in matched(&scene, &r) {
                assert!(mean <= 0.3 && max <= 1.0, "{} {seed}: path {mean:.3} / {max:.3} mm off", family.name());
            }
        }
    }
    assert!(tried >= 4, "only {tried} symmetric scenes");
    assert!(accepted * 4 >= tried * 3, "only {accepted} of {tried} scans of symmetric parts answered");
}

/// Multipath echoes behind inner corners (pockets, the inside of an angle) never become
/// targets: a clean scan registered right gives none, and no target anywhere is made of
/// echoes.
#[test]
fn multipath_echoes_are_no_targets() {
    let mut right = 0;
    for (family, seed) in [(PartFamily::PocketedBlock, 7), (PartFamily::AngleBlock, 8), (PartFamily::PocketedBlock, 9)]
    {
        let part = procedural_part(family, seed);
        let scene = generate(
            &part.mesh,
            &SceneParams {
                ridges: vec![],
                scanner: Some(ScannerModel { multipath_fraction: 0.2, fixture: false, ..ScannerModel::default() }),
                ..SceneParams::with_seed(seed)
            },
        );
        let echoes = scene.kinds.iter().filter(|k| **k == PointKind::Multipath).count();
        assert!(echoes > 20, "seed {seed}: the pocket's corners give echoes ({echoes})");
        let Some(r) = run(&scene) else { continue };
        let kinds: Vec<_> = r.targets.iter().map(|t| kinds_of(&scene, &t.indices)).collect();
        for k in &kinds {
            let n: usize = k.values().sum();
            assert!(k.get("Multipath").copied().unwrap_or(0) * 10 < n, "seed {seed}: a target of echoes {k:?}");
        }
        let pose = grindvis_core::math::rms_between(
            &scene.sample.points,
            &r.registration.scan_from_sample,
            &scene.scan_from_sample,
        );
        if pose < 0.5 {
            right += 1;
            assert!(r.targets.is_empty(), "seed {seed}: targets on a clean part: {kinds:?}");
        }
    }
    assert!(right >= 2, "only {right} of 3 clean scans registered right");
}

/// Tall beads (2.6–3 mm high, 1.2–4 mm wide) on realistic scans of CAD parts with sharp
/// edges: their steep flanks and the sides that hang over an edge are partly unexplained by
/// the sample, like clutter, but they are the bead's own fringe, so each bead still gets its
/// target.
#[test]
fn tall_beads_are_not_taken_for_clutter() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let (mut accepted, mut scenes) = (0, 0);
    for (file, mm) in [("fandisk.obj", 160.0), ("idler_riser.STL", 140.0)] {
        let mesh = grindvis_synth::load_mesh(&data.join(file)).unwrap().scaled_to_longest_side(mm);
        for seed in 0..3u64 {
            let ridges = [(2.65, 1.25, BeadShape::Wave), (2.96, 3.88, BeadShape::Wave), (2.6, 2.0, BeadShape::Spline)]
                .into_iter()
                .map(|(height_mm, width_mm, shape)| RidgeSpec {
                    height_mm,
                    width_mm,
                    length_mm: 55.0,
                    max_turn_deg: 30.0,
                    shape,
                    ground: if seed == 2 { Ground::Edge } else { Ground::Smooth },
                })
                .collect();
            let scanner = ScannerModel { fixture: seed == 1, ..ScannerModel::default() };
            let scene =
                generate(&mesh, &SceneParams { ridges, scanner: Some(scanner), ..SceneParams::with_seed(110 + seed) });
            scenes += 1;
            let Some(r) = run(&scene) else { continue };
            accepted += 1;
            let m = matched(&scene, &r);
            let mut beads: Vec<usize> = m.iter().filter(|x| x.3 <= 1.0).map(|x| x.1).collect();
            beads.sort_unstable();
            beads.dedup();
            assert_eq!(beads.len(), scene.ridges.len(), "{file} {seed}: every bead has its target: {m:?}");
            for (t, b, mean, max) in m {
                assert!(
                    mean <= 0.3 && max <= 1.0,
                    "{file} {seed}: target {t} on bead {b}: path {mean:.3} / {max:.3} mm"
                );
            }
        }
    }
    // Three such beads cover much of a view, and their toes, within the inlier distance of
    // the surface they stand on, raise the inlier RMSE: where the beads hide the surface
    // behind them, two of the six views exceed the gate's RMSE limit and are refused.
    assert!(accepted * 3 >= scenes * 2, "only {accepted} of {scenes} scenes accepted");
}

/// A veil of mixed pixels hanging from a step of the part stands up to a few millimetres
/// above the face behind it, in a scan without the sensor's pixel grid: it is no target, and
/// each bead still gets one (a machined block with pockets; a CAD part with steps — scenes
/// of the sweep where the veil was a target of its own).
#[test]
fn a_veil_of_mixed_pixels_along_a_step_is_no_target() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let featuretype = grindvis_synth::load_mesh(&data.join("featuretype.STL")).unwrap().scaled_to_longest_side(150.0);
    for (mesh, seed) in [(procedural_part(PartFamily::PocketedBlock, 14000).mesh, 14000), (featuretype, 3020)] {
        let scene = generate(&mesh, &SceneParams::random(seed, None));
        assert!(scene.kinds.contains(&PointKind::MixedPixel), "seed {seed}: the scene has mixed pixels");
        let r = run(&scene).unwrap_or_else(|| panic!("seed {seed}: refused"));
        assert!(r.mixed_points > 0, "seed {seed}: mixed pixels above the surface were dropped");
        one_target_per_bead_on_its_crest(&scene, &r, seed);
    }
}

/// Removes every scan point within `radius_mm` of `centre` (a specular spot), with its truth.
fn cut_spot(scene: &mut Scene, centre: Vector3<f64>, radius_mm: f64) {
    let keep: Vec<bool> =
        scene.scan.points.iter().map(|p| (Vector3::from(p.map(f64::from)) - centre).norm() > radius_mm).collect();
    let mut k = keep.iter();
    scene.scan.points.retain(|_| *k.next().unwrap());
    let mut k = keep.iter();
    scene.kinds.retain(|_| *k.next().unwrap());
    let mut k = keep.iter();
    scene.excess_mm.retain(|_| *k.next().unwrap());
}

/// A specular spot 5 mm across on the middle of a bead leaves no data there: the two ends of
/// the bead are still one target, whose path runs on the crest on both sides of the gap.
#[test]
fn a_bead_cut_by_a_dropout_is_one_target() {
    let mut accepted = 0;
    for seed in [61u64, 62, 63] {
        let spec = RidgeSpec { height_mm: 1.2, width_mm: 2.5, length_mm: 50.0, ..RidgeSpec::default() };
        let mut scene = generate(&builtin_part(), &SceneParams { ridges: vec![spec], ..SceneParams::with_seed(seed) });
        let crest = scene.ridges[0].crest.clone();
        let middle = Vector3::from(crest[crest.len() / 2]);
        cut_spot(&mut scene, middle, 2.5);
        let Some(r) = run(&scene) else { continue };
        accepted += 1;
        assert_eq!(r.targets.len(), 1, "seed {seed}: one target for the bead, {} found", r.targets.len());
        let off = off_crest(&scene, &r, 0);
        assert!(off <= 1.0, "seed {seed}: path {off:.2} mm off the crest");
        let path = &r.targets[0].path;
        let along =
            |p: &Vector3<f64>| distance_to_polyline(p, &crest.iter().map(|q| Vector3::from(*q)).collect::<Vec<_>>()).1;
        let (first, last) = (along(&path[0].position), along(&path[path.len() - 1].position));
        let mid = crest.len() / 2;
        assert!(first.min(last) < mid && first.max(last) > mid, "seed {seed}: the path spans the gap");
    }
    assert!(accepted >= 2, "only {accepted} of 3 scenes accepted");
}

/// A dropout patch near a bead's end leaves a piece of it too small to be a target on its
/// own: it is still part of the bead's target, and the path runs to the bead's end.
#[test]
fn the_piece_of_a_bead_beyond_a_dropout_near_its_end_is_followed() {
    let mut accepted = 0;
    for seed in [64u64, 65, 66] {
        let spec = RidgeSpec { height_mm: 1.2, width_mm: 2.5, length_mm: 40.0, ..RidgeSpec::default() };
        let mut scene = generate(&builtin_part(), &SceneParams { ridges: vec![spec], ..SceneParams::with_seed(seed) });
        let crest: Vec<Vector3<f64>> = scene.ridges[0].crest.iter().map(|q| Vector3::from(*q)).collect();
        // Arc length along the crest at each of its points.
        let mut arc = vec![0.0];
        for w in crest.windows(2) {
            arc.push(arc[arc.len() - 1] + (w[1] - w[0]).norm());
        }
        let end = arc[arc.len() - 1];
        let at = |s: f64| crest[arc.iter().position(|&a| a >= s).unwrap_or(crest.len() - 1)];
        // A spot 5 mm across whose edge lies 2 mm before the bead's end.
        cut_spot(&mut scene, at(end - 4.5), 2.5);
        let Some(r) = run(&scene) else { continue };
        accepted += 1;
        assert_eq!(r.targets.len(), 1, "seed {seed}: one target for the bead, {} found", r.targets.len());
        let off = off_crest(&scene, &r, 0);
        assert!(off <= 1.0, "seed {seed}: path {off:.2} mm off the crest");
        let reach =
            r.targets[0].path.iter().map(|p| arc[distance_to_polyline(&p.position, &crest).1]).fold(0.0, f64::max);
        assert!(reach >= end - 2.0, "seed {seed}: the path stops {:.1} mm before the bead's end", end - reach);
    }
    assert!(accepted >= 2, "only {accepted} of 3 scenes accepted");
}

/// Scene `seed` of `examples/sweep.rs` (the ideal or realistic scanner as it draws) of the
/// mesh `file` in `tests/data` scaled to `mm` on its longest side, and Detect's answer; a
/// refusal fails the test.
fn sweep_scene(file: &str, mm: f64, seed: u64) -> (Scene, DetectResult) {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let mesh = grindvis_synth::load_mesh(&data.join(file)).unwrap().scaled_to_longest_side(mm);
    let scene = generate(&mesh, &SceneParams::random(seed, None));
    let r = run(&scene).unwrap_or_else(|| panic!("{file} {seed}: refused"));
    (scene, r)
}

/// A bead on a face the scanner sees edge-on (its normal within a degree of square to the
/// rays) stands out of that face into view: it is material, not clutter. Two scenes of the
/// sweep (a CAD part and an angle block, each bead ≥ 0.78 mm high): every bead has most of
/// its scan points in targets — where the face's points counted as outside the support, the
/// edge-on beads had none or a sixth of theirs.
#[test]
fn a_bead_on_a_face_seen_edge_on_is_a_target() {
    for (file, mm, seed) in [("featuretype.STL", 150.0, 3010), ("angle_block.STL", 110.0, 6004)] {
        let (scene, r) = sweep_scene(file, mm, seed);
        let in_target: std::collections::HashSet<usize> =
            r.targets.iter().flat_map(|t| t.indices.iter().copied()).collect();
        assert!(!scene.ridges.is_empty(), "{file} {seed}: the scene has no bead");
        for (k, ridge) in scene.ridges.iter().enumerate() {
            let crest: Vec<Vector3<f64>> = ridge.crest.iter().map(|p| Vector3::from(*p)).collect();
            let reach = ridge.width_mm + ridge.height_mm;
            let bead: Vec<usize> = (0..scene.scan.points.len())
                .filter(|&i| scene.kinds[i] == PointKind::Ridge)
                .filter(|&i| {
                    let p = scene.scan.points[i];
                    let q = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                    distance_to_polyline(&q, &crest).0 <= reach
                })
                .collect();
            let found = bead.iter().filter(|i| in_target.contains(i)).count();
            assert!(
                found * 2 >= bead.len(),
                "{file} {seed}: bead {k} ({:.2} mm high) has {found} of its {} scan points in targets",
                ridge.height_mm,
                bead.len()
            );
        }
    }
}

/// A bead a third of a millimetre high on a curved face (a cast figure) and beside a hole (a
/// plate): its crest clears the threshold by a couple of tenths, which a neighbouring sample
/// point's tangent plane on the same face — tilted by the curvature — must not explain away.
/// Two scenes of the sweep: at least 85 % of the crest the scan sees lies within 1 mm of a
/// target's path (where any sample point near the bead could explain it, 78 % on the figure).
#[test]
fn a_thin_bead_on_a_curved_face_is_found_along_its_crest() {
    for (file, mm, seed) in [("bunny.ply", 155.0, 5017), ("plate_holes.STL", 200.0, 7001)] {
        let (scene, r) = sweep_scene(file, mm, seed);
        let paths: Vec<Vec<Vector3<f64>>> =
            r.targets.iter().map(|t| t.path.iter().map(|p| p.position).collect()).collect();
        let ridge_points: Vec<Vector3<f64>> = (0..scene.scan.points.len())
            .filter(|&i| scene.kinds[i] == PointKind::Ridge)
            .map(|i| {
                let p = scene.scan.points[i];
                Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
            })
            .collect();
        let thin: Vec<_> = scene.ridges.iter().filter(|b| b.height_mm < 0.4).collect();
        assert!(!thin.is_empty(), "{file} {seed}: the scene has no thin bead");
        for ridge in thin {
            // Crest points the scan saw: a bead point within half the bead's width.
            let seen: Vec<Vector3<f64>> = ridge
                .crest
                .iter()
                .map(|p| Vector3::from(*p))
                .filter(|c| ridge_points.iter().any(|q| (q - c).norm() <= 0.5 * ridge.width_mm))
                .collect();
            let covered = seen
                .iter()
                .filter(|c| paths.iter().any(|path| path.len() >= 2 && distance_to_polyline(c, path).0 <= 1.0))
                .count();
            assert!(
                covered as f64 >= 0.85 * seen.len() as f64 && seen.len() >= 10,
                "{file} {seed}: {covered} of the {} crest points seen ({:.2} mm high bead) within 1 mm of a path",
                seen.len(),
                ridge.height_mm
            );
        }
    }
}
