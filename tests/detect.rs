//! Detect against ground truth: the path found on a synthetic scene must follow the
//! true crest of the weld bead, cover it, carry the true surface normal and bead height; a
//! clean scan gives no target; clutter (outliers, a table) adds none.

use grindvis_core::inspect::{detect, DetectError, DetectParams, DetectResult, PathMode};
use grindvis_core::registration::SampleModel;
use grindvis_synth::{builtin_part, distance_to_polyline, generate, Ridge, RidgeSpec, Scene, SceneParams};
use nalgebra::Vector3;

fn run(scene: &Scene, params: &DetectParams) -> DetectResult {
    let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
    detect(&model, &scene.scan, params).unwrap()
}

fn v(p: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

struct Score {
    mean_mm: f64,
    max_mm: f64,
    coverage: f64,
    worst_normal_deg: f64,
    worst_excess_mm: f64,
    mean_excess_mm: f64,
}

/// True bead height at `p`: the highest true excess among scan points within 1 mm (the
/// generator records each point's excess without noise).
fn true_height(scene: &Scene, p: &Vector3<f64>) -> f64 {
    scene
        .scan
        .points
        .iter()
        .zip(&scene.excess_mm)
        .filter(|(q, _)| (Vector3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2])) - p).norm() <= 1.0)
        .map(|(_, e)| f64::from(*e))
        .fold(0.0, f64::max)
}

fn score(scene: &Scene, ridge: &Ridge, path: &[grindvis_core::inspect::PathPoint]) -> Score {
    let crest: Vec<Vector3<f64>> = ridge.crest.iter().map(v).collect();
    let pts: Vec<Vector3<f64>> = path.iter().map(|p| p.position).collect();
    let mut sum = 0.0;
    let mut max = 0.0f64;
    let mut worst_normal = 0.0f64;
    let mut worst_excess = 0.0f64;
    let mut sum_excess = 0.0f64;
    for p in path {
        let (d, k) = distance_to_polyline(&p.position, &crest);
        sum += d;
        max = max.max(d);
        let n_true = v(&ridge.normals[k]);
        worst_normal = worst_normal.max(p.normal.dot(&n_true).clamp(-1.0, 1.0).acos().to_degrees());
        let th = true_height(scene, &p.position);
        worst_excess = worst_excess.max((p.excess_mm - th).abs());
        sum_excess += (p.excess_mm - th).abs();
        assert!((p.normal.norm() - 1.0).abs() < 1e-9 && (p.tangent.norm() - 1.0).abs() < 1e-9);
        assert!(p.normal.dot(&p.tangent).abs() < 1e-9, "tangent not orthogonal to normal");
    }
    // coverage: of the crest the scan saw (bead points within 1 mm), the length within 1 mm
    // of the path polyline
    let bead: Vec<Vector3<f64>> = scene
        .scan
        .points
        .iter()
        .zip(&scene.kinds)
        .filter(|(_, k)| **k == grindvis_synth::PointKind::Ridge)
        .map(|(p, _)| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
        .collect();
    let mut covered = 0.0;
    let mut total = 0.0;
    for w in crest.windows(2) {
        let seg = (w[1] - w[0]).norm();
        let mid = (w[0] + w[1]) * 0.5;
        if !bead.iter().any(|b| (b - mid).norm() <= 1.0) {
            continue;
        }
        total += seg;
        if pts.len() >= 2 && distance_to_polyline(&mid, &pts).0 <= 1.0 {
            covered += seg;
        }
    }
    Score {
        mean_mm: sum / path.len().max(1) as f64,
        max_mm: max,
        coverage: covered / total.max(1e-9),
        worst_normal_deg: worst_normal,
        worst_excess_mm: worst_excess,
        mean_excess_mm: sum_excess / path.len().max(1) as f64,
    }
}

#[test]
fn path_follows_the_true_crest() {
    let params = DetectParams::default();
    for seed in [7, 21, 33, 48] {
        let scene = generate(&builtin_part(), &SceneParams::with_seed(seed));
        assert_eq!(scene.ridges.len(), 1);
        let r = run(&scene, &params);
        assert_eq!(r.targets.len(), 1, "seed {seed}: {} targets", r.targets.len());
        let s = score(&scene, &scene.ridges[0], &r.targets[0].path);
        eprintln!(
            "seed {seed}: {} path points, mean {:.3} mm, max {:.3} mm, coverage {:.1}%, normal {:.2} deg, excess worst {:.3} mean {:.3} mm",
            r.targets[0].path.len(),
            s.mean_mm,
            s.max_mm,
            100.0 * s.coverage,
            s.worst_normal_deg,
            s.worst_excess_mm,
            s.mean_excess_mm
        );
        assert!(s.mean_mm <= 0.5 && s.max_mm <= 1.0, "seed {seed}: crest distance mean {} max {}", s.mean_mm, s.max_mm);
        assert!(s.coverage >= 0.9, "seed {seed}: coverage {}", s.coverage);
        assert!(s.worst_normal_deg <= 3.0, "seed {seed}: normal off by {} deg", s.worst_normal_deg);
        // The generator raises the bead along the crest's normal; we measure height along the
        // sample surface's own normal, which on the curved part differs by a few degrees at
        // the flanks — hence 0.1 mm on average and 0.15 mm at worst.
        assert!(
            s.mean_excess_mm <= 0.1 && s.worst_excess_mm <= 0.15,
            "seed {seed}: excess off by {} mm (mean {})",
            s.worst_excess_mm,
            s.mean_excess_mm
        );
    }
}

#[test]
fn paper_mode_gives_six_points_near_the_bead() {
    let params = DetectParams { path: PathMode::Paper { slices: 6 }, ..DetectParams::default() };
    let scene = generate(&builtin_part(), &SceneParams::with_seed(7));
    let r = run(&scene, &params);
    assert_eq!(r.targets.len(), 1);
    let path = &r.targets[0].path;
    assert_eq!(path.len(), 6);
    let s = score(&scene, &scene.ridges[0], path);
    eprintln!("paper mode: mean {:.3} mm, max {:.3} mm, coverage {:.1}%", s.mean_mm, s.max_mm, 100.0 * s.coverage);
    // The paper's slice centroids sit inside the bead: near it, not on its crest.
    assert!(s.max_mm <= 2.0);
}

#[test]
fn two_ridges_give_two_targets() {
    let sp = SceneParams {
        ridges: vec![
            RidgeSpec { length_mm: 35.0, ..RidgeSpec::default() },
            RidgeSpec { length_mm: 30.0, height_mm: 1.0, ..RidgeSpec::default() },
        ],
        ..SceneParams::with_seed(61)
    };
    let scene = generate(&builtin_part(), &sp);
    assert_eq!(scene.ridges.len(), 2, "generator placed {} ridges", scene.ridges.len());
    let r = run(&scene, &DetectParams::default());
    assert_eq!(r.targets.len(), 2);
    // each target's path lies on a different ridge
    for t in &r.targets {
        let d: Vec<f64> = scene
            .ridges
            .iter()
            .map(|ridge| {
                let crest: Vec<Vector3<f64>> = ridge.crest.iter().map(v).collect();
                t.path.iter().map(|p| distance_to_polyline(&p.position, &crest).0).fold(0.0, f64::max)
            })
            .collect();
        assert!(d.iter().any(|&x| x <= 1.0), "target not on a ridge: {d:?}");
    }
}

#[test]
fn defect_free_scan_gives_no_target() {
    for seed in [5, 9] {
        let scene = generate(&builtin_part(), &SceneParams { ridges: vec![], ..SceneParams::with_seed(seed) });
        let r = run(&scene, &DetectParams::default());
        assert!(r.targets.is_empty(), "seed {seed}: {} targets on a clean part", r.targets.len());
    }
}

#[test]
fn outliers_and_a_table_add_no_targets() {
    let sp = SceneParams { outlier_fraction: 0.02, table: true, ..SceneParams::with_seed(7) };
    let scene = generate(&builtin_part(), &sp);
    let r = run(&scene, &DetectParams::default());
    assert_eq!(r.targets.len(), 1, "{} targets with outliers and a table", r.targets.len());
    let s = score(&scene, &scene.ridges[0], &r.targets[0].path);
    assert!(s.max_mm <= 1.0);
    let clean = generate(&builtin_part(), &SceneParams { ridges: vec![], ..sp });
    assert!(run(&clean, &DetectParams::default()).targets.is_empty());
}

/// Other parts (tests/data, with their provenance): when the
/// registration is accepted, the path must be right; a refusal is allowed, a wrong path not.
#[test]
fn other_meshes_give_right_paths_or_refuse() {
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    let parts = [
        (
            "fandisk.obj",
            grindvis_synth::read_obj(&std::fs::read(data.join("fandisk.obj")).unwrap())
                .unwrap()
                .scaled_to_longest_side(160.0),
        ),
        (
            "featuretype.STL",
            grindvis_synth::read_stl(&std::fs::read(data.join("featuretype.STL")).unwrap())
                .unwrap()
                .scaled_to_longest_side(150.0),
        ),
        (
            "idler_riser.STL",
            grindvis_synth::read_stl(&std::fs::read(data.join("idler_riser.STL")).unwrap())
                .unwrap()
                .scaled_to_longest_side(140.0),
        ),
        (
            "bunny.ply",
            grindvis_synth::read_ply(&std::fs::read(data.join("bunny.ply")).unwrap())
                .unwrap()
                .scaled_to_longest_side(155.0),
        ),
    ];
    let params = DetectParams::default();
    let mut accepted = 0;
    for (name, part) in &parts {
        for seed in [801, 802, 803] {
            let scene = generate(part, &SceneParams::with_seed(seed));
            let model = SampleModel::build(&scene.sample, &params.registration).unwrap();
            let r = match detect(&model, &scene.scan, &params) {
                Ok(r) => r,
                // Only the gate's refusal is a refusal; any other error is a defect.
                Err(DetectError::Unreliable { failure, .. }) => {
                    eprintln!("{name} seed {seed}: refused ({failure})");
                    continue;
                }
                Err(e) => panic!("{name} seed {seed}: {e}"),
            };
            accepted += 1;
            let on_ridge: Vec<bool> = r
                .targets
                .iter()
                .map(|t| {
                    scene.ridges.iter().any(|ridge| {
                        let crest: Vec<Vector3<f64>> = ridge.crest.iter().map(v).collect();
                        t.path.iter().all(|p| distance_to_polyline(&p.position, &crest).0 <= 1.0)
                    })
                })
                .collect();
            eprintln!("{name} seed {seed}: {} targets, on a ridge: {on_ridge:?}", r.targets.len());
            assert!(on_ridge.iter().all(|&b| b), "{name} seed {seed}: a target off every ridge");
            assert_eq!(r.targets.len(), scene.ridges.len(), "{name} seed {seed}");
            // (the generator may fail to place a ridge on a view: then no target is right)
            if let (Some(ridge), Some(t)) = (scene.ridges.first(), r.targets.first()) {
                let s = score(&scene, ridge, &t.path);
                assert!(
                    s.mean_mm <= 0.5 && s.max_mm <= 1.0 && s.coverage >= 0.9,
                    "{name} seed {seed}: mean {} max {} coverage {}",
                    s.mean_mm,
                    s.max_mm,
                    s.coverage
                );
            }
        }
    }
    let total = 3 * parts.len();
    eprintln!("{accepted} of {total} scenes accepted");
    // Refusals are safe but cost a cycle: most views of these parts must go through.
    assert!(accepted * 3 >= total * 2, "only {accepted} of {total} scenes accepted");
}
