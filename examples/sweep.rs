//! Detect over many synthetic scenes of every mesh, scored against the truth:
//! `cargo run --release --example sweep -- [SCENES_PER_MESH] [FIRST_SEED]` (default 8, 1000;
//! `SWEEP_MESH=bunny` for one mesh; `SWEEP_SCANNER=1` measures every scene with the realistic
//! [`ScannerModel`] — range- and incidence-dependent noise, mixed pixels, 0–3 dropout patches,
//! a fixture block beside the part in half the scenes, row/column order in half;
//! `SWEEP_PITS=1` sinks 0–2 random pits, 0.3–2 mm deep, into every scene — a target on one is
//! wrong).
//!
//! Each scene draws its own conditions from its seed: 0–2 random ridges (docs/DESIGN.md's
//! realistic ranges), range noise 0.02–0.05 mm, 0–3 % outliers, a table behind the part in a
//! third of the scenes, and a random pose. An accepted Detect is **right** when every target's
//! path lies within 1 mm of a true crest, every placed ridge is covered (≥ 80 % of its crest
//! within 1 mm of a target path, of the crest the scan saw) and the pose is within 0.5 mm RMS; anything else accepted is
//! **wrong** — the outcome that destroys a part. A refusal is safe but costs a cycle.

use grindvis_core::inspect::{detect, DetectParams};
use grindvis_core::math::rms_between;
use grindvis_core::registration::SampleModel;
use grindvis_core::rng::Rng;
use grindvis_synth::{
    builtin_part, distance_to_polyline, generate, load_mesh, PitSpec, PointKind, RidgeSpec, ScannerModel, SceneParams,
    TriMesh,
};
use nalgebra::Vector3;

fn v(p: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

fn main() {
    let mut args = std::env::args().skip(1);
    let per_mesh: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(8);
    let first: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(1000);
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    // Each mesh at the size of a real part of its kind (tests/data/README.md).
    let mut meshes: Vec<(&str, TriMesh)> = vec![("builtin", builtin_part())];
    for (file, mm) in
        [("fandisk.obj", 160.0), ("featuretype.STL", 150.0), ("idler_riser.STL", 140.0), ("bunny.ply", 155.0)]
    {
        match load_mesh(&data.join(file)) {
            Ok(m) => meshes.push((file, m.scaled_to_longest_side(mm))),
            Err(e) => eprintln!("{file}: {e}"),
        }
    }
    // SWEEP_MESH=name keeps only the meshes whose name contains it.
    if let Ok(only) = std::env::var("SWEEP_MESH") {
        meshes.retain(|(name, _)| name.contains(only.as_str()));
    }
    let params = DetectParams::default();
    let realistic = std::env::var_os("SWEEP_SCANNER").is_some();
    let with_pits = std::env::var_os("SWEEP_PITS").is_some();
    let mut totals = (0, 0, 0);
    // Outcome per class of scene: (right, wrong, refused).
    let mut by_class: std::collections::BTreeMap<String, [usize; 3]> = std::collections::BTreeMap::new();
    for (name, mesh) in &meshes {
        let (mut right, mut wrong, mut refused) = (0, 0, 0);
        for seed in first..first + per_mesh {
            let mut rng = Rng::new(seed ^ 0x5eed);
            let ridges = (0..rng.below(3)).map(|_| RidgeSpec::random(&mut rng)).collect();
            let sp = SceneParams {
                seed,
                noise_mm: rng.range(0.02, 0.05),
                outlier_fraction: rng.range(0.0, 0.03),
                table: rng.below(3) == 0,
                ridges,
                ..SceneParams::default()
            };
            // Drawn after the other conditions, so the ideal and the realistic sweep share them.
            let sp = SceneParams {
                scanner: realistic.then(|| ScannerModel {
                    dropouts: rng.below(4),
                    fixture: rng.below(2) == 0,
                    organized: rng.below(2) == 0,
                    ..ScannerModel::default()
                }),
                ..sp
            };
            let sp = SceneParams {
                pits: if with_pits {
                    (0..rng.below(3)).map(|_| PitSpec::random(&mut rng)).collect()
                } else {
                    Vec::new()
                },
                ..sp
            };
            if std::env::var_os("SWEEP_RIDGES").is_some() {
                println!("{name} {seed}: ridges {:?}", sp.ridges);
            }
            let scene = generate(mesh, &sp);
            let classes = {
                let mut c = vec![format!("beads {}", scene.ridges.len())];
                if sp.table {
                    c.push("table".into());
                }
                if !sp.pits.is_empty() {
                    c.push("pits".into());
                }
                match &sp.scanner {
                    Some(m) => {
                        c.push("realistic scanner".into());
                        if m.fixture {
                            c.push("fixture".into());
                        }
                    }
                    None => c.push("ideal scanner".into()),
                }
                c
            };
            let mut tally = |k: usize| {
                for c in &classes {
                    by_class.entry(c.clone()).or_default()[k] += 1;
                }
            };
            let model = match SampleModel::build(&scene.sample, &params.registration) {
                Ok(m) => m,
                Err(e) => {
                    println!("{name} {seed}: sample model failed: {e}");
                    refused += 1;
                    tally(2);
                    continue;
                }
            };
            let r = match detect(&model, &scene.scan, &params) {
                Ok(r) => r,
                Err(e) => {
                    let rival = match &e {
                        grindvis_core::inspect::DetectError::Unreliable { registration, .. } => {
                            let q = &registration.quality;
                            let pose = rms_between(
                                &scene.sample.points,
                                &registration.scan_from_sample,
                                &scene.scan_from_sample,
                            );
                            format!(
                                " [chosen pose {pose:.3} mm off the truth, rmse {:.3} mm, see-through {:.4}; rival rmse {:?} mm]",
                                q.inlier_rmse_mm, q.see_through, q.runner_up_rmse_mm
                            )
                        }
                        _ => String::new(),
                    };
                    println!("{name} {seed}: refused: {e}{rival}");
                    refused += 1;
                    tally(2);
                    continue;
                }
            };
            let pose = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
            let crests: Vec<Vec<Vector3<f64>>> = scene.ridges.iter().map(|r| r.crest.iter().map(v).collect()).collect();
            let off: Vec<f64> = r
                .targets
                .iter()
                .map(|t| {
                    crests
                        .iter()
                        .map(|c| t.path.iter().map(|p| distance_to_polyline(&p.position, c).0).fold(0.0, f64::max))
                        .fold(f64::INFINITY, f64::min)
                })
                .collect();
            // Only the part of a crest the scan saw can be covered (the view may crop it).
            let ridge_pts: Vec<Vector3<f64>> = scene
                .scan
                .points
                .iter()
                .zip(&scene.kinds)
                .filter(|(_, k)| **k == PointKind::Ridge)
                .map(|(p, _)| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
                .collect();
            let paths: Vec<Vec<Vector3<f64>>> =
                r.targets.iter().map(|t| t.path.iter().map(|p| p.position).collect()).collect();
            let covered: Vec<f64> = crests
                .iter()
                .map(|c| {
                    let seen: Vec<&Vector3<f64>> =
                        c.iter().filter(|q| ridge_pts.iter().any(|p| (p - *q).norm() <= 1.0)).collect();
                    let near =
                        seen.iter().filter(|q| paths.iter().any(|line| distance_to_polyline(q, line).0 <= 1.0)).count();
                    if seen.is_empty() {
                        1.0
                    } else {
                        near as f64 / seen.len() as f64
                    }
                })
                .collect();
            if pose > 0.5 {
                // How the truth would have scored, and whether the chosen pose is merely a
                // symmetry of the part (the scan's part points on the sample surface anyway).
                let truth = grindvis_core::registration::RegistrationParams {
                    initial: Some(scene.scan_from_sample),
                    ..params.registration.clone()
                };
                let at_truth = grindvis_core::registration::register(&model, &scene.scan, &truth);
                let inv = r.registration.scan_from_sample.inverse();
                let part: Vec<&[f32; 3]> = scene
                    .scan
                    .points
                    .iter()
                    .zip(&scene.kinds)
                    .filter(|(_, k)| **k == PointKind::Part)
                    .map(|(p, _)| p)
                    .collect();
                let on = part
                    .iter()
                    .filter(|q| {
                        let p = inv.transform_point(&nalgebra::Point3::new(
                            f64::from(q[0]),
                            f64::from(q[1]),
                            f64::from(q[2]),
                        ));
                        let p = [p.x as f32, p.y as f32, p.z as f32];
                        model.fine.grid.nearest(&p).is_some_and(|nb| nb.distance <= 0.3)
                    })
                    .count();
                println!(
                    "    at the true pose: {:?}; part points on the sample surface at the chosen pose: {:.3}",
                    at_truth.map(|g| (g.quality.fitness, g.quality.inlier_rmse_mm)),
                    on as f64 / part.len().max(1) as f64
                );
            }
            let ok = pose <= 0.5 && off.iter().all(|&d| d <= 1.0) && covered.iter().all(|&c| c >= 0.8);
            if ok {
                right += 1;
                tally(0);
            } else {
                wrong += 1;
                tally(1);
                for t in &r.targets {
                    let mut kinds = std::collections::BTreeMap::new();
                    for &i in &t.indices {
                        *kinds.entry(format!("{:?}", scene.kinds[i])).or_insert(0usize) += 1;
                    }
                    let offs: Vec<String> = t
                        .path
                        .iter()
                        .map(|p| {
                            let d = crests
                                .iter()
                                .map(|c| distance_to_polyline(&p.position, c).0)
                                .fold(f64::INFINITY, f64::min);
                            format!("{d:.2}")
                        })
                        .collect();
                    println!(
                        "    target: {} points, max excess {:.2} mm, length {:.1} mm, scan points by truth {kinds:?}, path points off crest {}",
                        t.points, t.max_excess_mm, t.length_mm, offs.join(" ")
                    );
                }
            }
            let inside = r.missing_points as f64 / (scene.scan.len() - r.outside_points).max(1) as f64;
            println!(
                "{name} {seed}: {} — pose {pose:.3} mm, see-through {:.4}, missing {inside:.4}, extra {:.4}, fitness {:.3}, {} ridges, {} targets, path off crest {:?} mm, crest covered {:?}",
                if ok { "right" } else { "WRONG" },
                r.registration.quality.see_through,
                r.difference_points as f64 / (scene.scan.len() - r.outside_points).max(1) as f64,
                r.registration.quality.fitness,
                scene.ridges.len(),
                r.targets.len(),
                off.iter().map(|d| (d * 100.0).round() / 100.0).collect::<Vec<_>>(),
                covered.iter().map(|c| (c * 100.0).round() / 100.0).collect::<Vec<_>>(),
            );
        }
        println!("== {name}: {right} right, {wrong} wrong, {refused} refused of {per_mesh}");
        totals.0 += right;
        totals.1 += wrong;
        totals.2 += refused;
    }
    for (class, [r, w, f]) in &by_class {
        println!("== class {class}: {r} right, {w} wrong, {f} refused");
    }
    println!("== all: {} right, {} wrong, {} refused", totals.0, totals.1, totals.2);
}
