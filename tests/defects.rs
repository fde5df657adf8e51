//! Detect on scenes with several beads, with pits, and measured by the realistic scanner
//! model next to a fixture block: one target per bead, none on a pit, on the clutter or on
//! mixed pixels. (A table under the part is covered by `tests/detect.rs`.)

use std::collections::BTreeMap;

use grindvis_core::inspect::{detect, DetectError, DetectParams, DetectResult};
use grindvis_core::registration::SampleModel;
use grindvis_synth::{
    builtin_part, distance_to_polyline, generate, PitSpec, PointKind, RidgeSpec, ScannerModel, Scene, SceneParams,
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
fn no_target_on_the_fixture_or_mixed_pixels() {
    let mut accepted = 0;
    for seed in [41, 42, 43, 44] {
        let scanner = ScannerModel { fixture: true, ..ScannerModel::default() };
        let scene = generate(
            &builtin_part(),
            &SceneParams { table: false, scanner: Some(scanner), ..SceneParams::with_seed(seed) },
        );
        let count = |k: PointKind| scene.kinds.iter().filter(|x| **x == k).count();
        assert!(count(PointKind::Clutter) > 0 && count(PointKind::MixedPixel) > 0);
        let Some(r) = run(&scene) else { continue };
        accepted += 1;
        assert_eq!(r.targets.len(), scene.ridges.len(), "seed {seed}: one target per bead");
        for (t, target) in r.targets.iter().enumerate() {
            let k = kinds_of(&scene, &target.indices);
            let ridge = k.get("Ridge").copied().unwrap_or(0);
            assert!(ridge * 10 >= target.indices.len() * 9, "seed {seed}: target {t} is not on the bead: {k:?}");
            let off = off_crest(&scene, &r, t);
            assert!(off <= 1.0, "seed {seed}: target {t} path {off} mm off the crest");
        }
    }
    assert!(accepted >= 2, "only {accepted} of 4 cluttered scenes accepted");
}
