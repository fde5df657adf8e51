//! Frozen scenes: a few generated scenes stored under `tests/data/scenes/<name>/` (sample and
//! scan as binary PLY, the ground truth as JSON), so that
//! - Detect is checked on fixed clouds against their recorded truth, whatever the generator
//!   does later, and
//! - a change in the generator shows up as a failing comparison (and, once the fixtures are
//!   rewritten, as a diff of `truth.json` and the PLYs in review).
//!
//! Rewrite them after a deliberate generator change with
//! `GRINDVIS_WRITE_SCENE_FIXTURES=1 cargo test --release --test fixtures -- --ignored`.

use std::path::{Path, PathBuf};

use nalgebra::Vector3;

use grindvis_core::inspect::{detect, DetectParams};
use grindvis_core::math::{iso_from_row_major, iso_to_row_major, rms_between};
use grindvis_core::registration::SampleModel;
use grindvis_io::{read_file, write_file};
use grindvis_synth::{builtin_part, distance_to_polyline, generate, read_obj, Scene, SceneParams, TriMesh};

/// The frozen scenes: name, part, seed. Point spacing 1 mm keeps each under 1.5 MB.
fn scenes() -> Vec<(&'static str, TriMesh, u64)> {
    let fandisk = read_obj(&std::fs::read(data().join("fandisk.obj")).unwrap()).unwrap().scaled_to_longest_side(160.0);
    vec![("builtin-7", builtin_part(), 7), ("fandisk-700", fandisk, 700)]
}

fn params(seed: u64) -> SceneParams {
    SceneParams { spacing_mm: 1.0, ..SceneParams::with_seed(seed) }
}

fn data() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data")
}

#[derive(serde::Serialize, serde::Deserialize, Debug, PartialEq)]
#[serde(rename_all = "camelCase")]
struct Truth {
    seed: u64,
    sample_to_scan: Vec<f64>,
    crests: Vec<Vec<[f64; 3]>>,
    sample_points: usize,
    scan_points: usize,
}

fn truth_of(scene: &Scene, seed: u64) -> Truth {
    Truth {
        seed,
        sample_to_scan: iso_to_row_major(&scene.scan_from_sample).to_vec(),
        crests: scene.ridges.iter().map(|r| r.crest.clone()).collect(),
        sample_points: scene.sample.len(),
        scan_points: scene.scan.len(),
    }
}

fn read_truth(dir: &Path) -> Truth {
    serde_json::from_str(&std::fs::read_to_string(dir.join("truth.json")).unwrap()).unwrap()
}

#[test]
#[ignore = "rewrites the frozen scenes; set GRINDVIS_WRITE_SCENE_FIXTURES=1"]
fn write_scene_fixtures() {
    if std::env::var_os("GRINDVIS_WRITE_SCENE_FIXTURES").is_none() {
        return;
    }
    for (name, part, seed) in scenes() {
        let scene = generate(&part, &params(seed));
        let dir = data().join("scenes").join(name);
        std::fs::create_dir_all(&dir).unwrap();
        write_file(&dir.join("sample.ply"), &scene.sample).unwrap();
        write_file(&dir.join("scan.ply"), &scene.scan).unwrap();
        let json = serde_json::to_string_pretty(&truth_of(&scene, seed)).unwrap();
        std::fs::write(dir.join("truth.json"), json + "\n").unwrap();
    }
}

#[test]
fn the_generator_still_makes_the_frozen_scenes() {
    for (name, part, seed) in scenes() {
        let dir = data().join("scenes").join(name);
        let scene = generate(&part, &params(seed));
        let hint = "the scene generator changed: if that was meant, rewrite the fixtures \
                    (see tests/fixtures.rs) and review the diff";
        let truth = read_truth(&dir);
        let now = truth_of(&scene, seed);
        assert_eq!(now.sample_points, truth.sample_points, "{name}: {hint}");
        assert_eq!(now.scan_points, truth.scan_points, "{name}: {hint}");
        let pose_diff =
            now.sample_to_scan.iter().zip(&truth.sample_to_scan).map(|(a, b)| (a - b).abs()).fold(0.0, f64::max);
        assert!(pose_diff < 1e-9, "{name}: pose moved by {pose_diff}: {hint}");
        // (JSON keeps 17 significant digits; the last may not survive the round trip)
        let crest_diff = now
            .crests
            .iter()
            .flatten()
            .zip(truth.crests.iter().flatten())
            .flat_map(|(a, b)| (0..3).map(move |k| (a[k] - b[k]).abs()))
            .fold(0.0, f64::max);
        assert!(now.crests.len() == truth.crests.len() && crest_diff < 1e-9, "{name}: crests moved: {hint}");
        assert_eq!(read_file(&dir.join("scan.ply")).unwrap().cloud, scene.scan, "{name}: {hint}");
        assert_eq!(read_file(&dir.join("sample.ply")).unwrap().cloud, scene.sample, "{name}: {hint}");
    }
}

#[test]
fn frozen_scenes_detect_against_their_truth() {
    for (name, _, _) in scenes() {
        let dir = data().join("scenes").join(name);
        let truth = read_truth(&dir);
        let sample = read_file(&dir.join("sample.ply")).unwrap().cloud;
        let scan = read_file(&dir.join("scan.ply")).unwrap().cloud;
        let true_pose = iso_from_row_major(&truth.sample_to_scan).unwrap();
        let params = DetectParams::default();
        let model = SampleModel::build(&sample, &params.registration).unwrap();
        let r = detect(&model, &scan, &params).unwrap_or_else(|e| panic!("{name}: {e}"));
        let err = rms_between(&sample.points, &r.registration.scan_from_sample, &true_pose);
        eprintln!("{name}: pose {err:.4} mm off the truth, {} targets", r.targets.len());
        // 1 mm spacing: the pose is right to a tenth of it.
        assert!(err < 0.1, "{name}: pose {err} mm off the truth");
        assert_eq!(r.targets.len(), truth.crests.len(), "{name}: one target per bead");
        for t in &r.targets {
            let off = t
                .path
                .iter()
                .map(|p| {
                    truth
                        .crests
                        .iter()
                        .map(|c| {
                            let crest: Vec<Vector3<f64>> = c.iter().map(|q| Vector3::from(*q)).collect();
                            distance_to_polyline(&p.position, &crest).0
                        })
                        .fold(f64::INFINITY, f64::min)
                })
                .fold(0.0, f64::max);
            // Path points are measured scan points: at 1 mm spacing the nearest one to the
            // crest can be most of a spacing away, so the bound is 1.5 spacings.
            assert!(off <= 1.5, "{name}: a path point {off} mm off every true crest");
        }
    }
}
