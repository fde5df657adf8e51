//! Detect over many synthetic scenes, scored against the truth:
//! `cargo run --release --example sweep -- [SCENES_PER_PART] [FIRST_SEED]` (default 8, 1000).
//!
//! Parts: the builtin cast part, the seven meshes of `tests/data` at the size of a real part
//! of their kind, and the five procedural families (`grindvis_synth::parts`: a new part per
//! scene). `SWEEP_PART=name` keeps the parts whose name contains it.
//!
//! Each scene draws its own conditions from its seed ([`SceneParams::random`]): 0–3 beads
//! of any course (line, arc, wave, spline; 0.3–3 mm high, 1–4 mm wide, 20–80 mm long, some
//! across a fillet or beside an edge), 1–2 pits (0.3–2 mm deep) in a third of the scenes, a
//! table behind the part in a third, and a random pose. Two thirds are measured with the
//! realistic `ScannerModel` (range- and incidence-dependent noise along the ray, mixed
//! pixels, multipath, 0–3 dropout patches, a fixture block beside the part in half of them,
//! row/column order in half), the rest with the ideal scanner (isotropic range noise
//! 0.02–0.05 mm, 0–3 % outliers);
//! `SWEEP_SCANNER=1` or `=0` makes every scene realistic or ideal; `SWEEP_SEEDS=2008,3002`
//! reruns those scenes alone; `SWEEP_SAMPLE=mesh` takes the part's mesh as the sample (a CAD
//! model: [`SampleModel::from_mesh`]) instead of points sampled from it; `SWEEP_TRUTH=1`
//! prints, under a wrong pose (accepted or refused), the registration started at the truth
//! and how the two compare (the truth never found, or found and ranked below), with the FPFH
//! matches the truth bears out and the coarse hypothesis nearest it; `SWEEP_RANKS=1` prints
//! that for every scene, with where each scan feature's true partner ranks among the
//! sample's descriptors (brute force: slow); `SWEEP_WRONG=1` detects every scan against the
//! model of the next part in the list instead (a scan of the wrong workpiece: only a refusal
//! is right, any answer is wrong). `SWEEP_TIMES=3` times the best of three runs of Detect
//! per scene (each must give the same pose). `SWEEP_VERBOSE=1` prints, under a wrong
//! scene, each bead along its crest: covered by a path, seen but not covered, unseen, and the
//! highest excess measured there; `SWEEP_WHY=1` adds, for every crest point seen and not
//! covered, what became of the scan points around it.
//!
//! An accepted Detect is **right** when every target's path lies within 1 mm of a true crest
//! (at a bead's ends the path may follow the rounded end down to half height),
//! every bead is covered (≥ 80 % of the crest the scan saw within 1 mm of a target path) and
//! the pose is within 0.5 mm RMS — or the chosen pose carries the sample onto the same surface
//! under the scan (a symmetry of the part: as many of the scan's part points on the sample as
//! at the true pose, to 1 %);
//! anything else accepted is **wrong**, the outcome that destroys a part: a *false target*
//! (a path away from every crest) or a *missed bead*. A refusal is safe but costs a cycle.
//! A refusal is **ambiguous** when the truth shows the view cannot be solved: a pose off the
//! truth puts a different surface under the scan that fits the part's points as well (the
//! check is printed with the scene); the other scenes are **solvable**, and the right share
//! is of those.
//!
//! Over the right scenes: path points against the crest (mean and max per target), the
//! bead's height (median of the path's excess) and width against the truth. Over every
//! scene: Detect's own time (the model built beforehand) at the median, p95 and worst, and
//! the worst over the median — what a cell waits for in the slowest cycle.

use std::collections::BTreeMap;
use std::time::Instant;

use grindvis_core::inspect::{detect, DetectError, DetectParams, DetectResult};
use grindvis_core::math::rms_between;
use grindvis_core::registration::SampleModel;
use grindvis_synth::{
    builtin_part, distance_to_polyline, generate, load_mesh, procedural_part, PartFamily, PointKind, Ridge, Scene,
    SceneParams, TriMesh,
};
use nalgebra::{Point3, Vector3};

fn v(p: &[f64; 3]) -> Vector3<f64> {
    Vector3::new(p[0], p[1], p[2])
}

fn vf(p: &[f32; 3]) -> Vector3<f64> {
    Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// Where a scene's part comes from.
enum Source {
    Mesh(TriMesh),
    Family(PartFamily),
}

/// Outcome counts and detect times of one class of scene.
#[derive(Default)]
struct Tally {
    right: usize,
    wrong: usize,
    refused: usize,
    /// Refusals of views the truth shows to be ambiguous (see [`ambiguity`]).
    ambiguous: usize,
    ms: Vec<f64>,
}

impl Tally {
    fn add(&mut self, outcome: usize, ms: f64) {
        match outcome {
            0 => self.right += 1,
            1 => self.wrong += 1,
            3 => {
                self.refused += 1;
                self.ambiguous += 1;
            }
            _ => self.refused += 1,
        }
        self.ms.push(ms);
    }

    fn row(&self, name: &str) -> String {
        let n = self.right + self.wrong + self.refused;
        let mean = self.ms.iter().sum::<f64>() / self.ms.len().max(1) as f64;
        let max = self.ms.iter().copied().fold(0.0, f64::max);
        let solvable = n - self.ambiguous;
        format!(
            "| {name} | {n} | {solvable} | {} ({:.0} %) | {} | {} ({} ambiguous) | {:.0} | {:.0} |",
            self.right,
            100.0 * self.right as f64 / solvable.max(1) as f64,
            self.wrong,
            self.refused,
            self.ambiguous,
            mean,
            max
        )
    }
}

/// Per-target figures of the right scenes.
#[derive(Default)]
struct Accuracy {
    path_mean: Vec<f64>,
    path_max: Vec<f64>,
    height_err: Vec<f64>,
    width_err: Vec<f64>,
    /// The largest path mean, path max and width error so far, with the scene's seed.
    worst_mean: (f64, u64),
    worst_path: (f64, u64),
    worst_width: (f64, u64),
    /// Detect alone per scene (ms): the model built beforehand, the scoring left out.
    detect_ms: Vec<f64>,
    /// The slowest Detect so far (ms) and its scene's seed.
    slowest: (f64, u64),
}

impl Accuracy {
    /// Records one Detect's time (ms) on scene `seed`.
    fn timed(&mut self, ms: f64, seed: u64) {
        self.detect_ms.push(ms);
        if ms > self.slowest.0 {
            self.slowest = (ms, seed);
        }
    }
}

/// The line a path over `r` may follow: its crest, and at each end the centre line of the
/// rounded cap from the crest down to half height, a quarter of the width past the end of
/// the base (the profile is `cos²(π d / width)` at distance `d` from the base line).
fn crest_with_ends(r: &Ridge) -> Vec<Vector3<f64>> {
    let crest: Vec<Vector3<f64>> = r.crest.iter().map(v).collect();
    let n = r.base.len().min(r.normals.len());
    if n < 2 {
        return crest;
    }
    let cap = |end: usize, inner: usize| -> Vec<Vector3<f64>> {
        let (b, towards) = (v(&r.base[end]), v(&r.base[inner]));
        let Some(out) = (b - towards).try_normalize(1e-9) else { return Vec::new() };
        let normal = v(&r.normals[end]);
        (1..=8)
            .map(|k| {
                let d = 0.25 * r.width_mm * f64::from(k) / 8.0;
                let c = (std::f64::consts::PI * d / r.width_mm).cos();
                b + out * d + normal * (r.height_mm * c * c)
            })
            .collect()
    };
    let mut line = cap(0, 1);
    line.reverse();
    line.extend(crest);
    line.extend(cap(n - 1, n - 2));
    line
}

fn quantile(v: &[f64], q: f64) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s[((s.len() - 1) as f64 * q).round() as usize]
}

fn main() {
    let mut args = std::env::args().skip(1);
    let per_part: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(8);
    let first: u64 = args.next().and_then(|s| s.parse().ok()).unwrap_or(1000);
    let scanner = match std::env::var("SWEEP_SCANNER").as_deref() {
        Ok("1") => Some(true),
        Ok("0") => Some(false),
        _ => None,
    };
    // `SWEEP_SAMPLE=mesh`: the part's mesh is the sample (a CAD model) instead of points
    // sampled from it.
    let mesh_samples = std::env::var("SWEEP_SAMPLE").is_ok_and(|v| v == "mesh");
    // `SWEEP_WRONG=1`: every scan is detected against the model of the next part in the list
    // (another part); the only right answer is a refusal.
    let wrong_part = std::env::var_os("SWEEP_WRONG").is_some();
    let data = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data");
    // Each mesh at the size of a real part of its kind (tests/data/README.md).
    let mut parts: Vec<(String, Source)> = vec![("builtin".into(), Source::Mesh(builtin_part()))];
    for (file, mm) in [
        ("fandisk.obj", 160.0),
        ("featuretype.STL", 150.0),
        ("idler_riser.STL", 140.0),
        ("bunny.ply", 155.0),
        ("angle_block.STL", 110.0),
        ("plate_holes.STL", 200.0),
        ("octagonal_pocket.stl", 180.0),
    ] {
        match load_mesh(&data.join(file)) {
            Ok(m) => parts.push((file.into(), Source::Mesh(m.scaled_to_longest_side(mm)))),
            Err(e) => eprintln!("{file}: {e}"),
        }
    }
    for f in PartFamily::ALL {
        parts.push((format!("procedural {}", f.name()), Source::Family(f)));
    }
    // Seeds follow a part's place in the full list, so a filtered run repeats its scenes.
    let mut parts: Vec<(usize, String, Source)> = parts.into_iter().enumerate().map(|(i, (n, s))| (i, n, s)).collect();
    if let Ok(only) = std::env::var("SWEEP_PART") {
        parts.retain(|(_, name, _)| name.contains(only.as_str()));
    }
    // `SWEEP_SEEDS=2008,3002` reruns those scenes alone.
    let only_seeds: Option<Vec<u64>> =
        std::env::var("SWEEP_SEEDS").ok().map(|s| s.split(',').filter_map(|x| x.trim().parse().ok()).collect());
    let params = DetectParams::default();
    let mut classes: BTreeMap<String, Tally> = BTreeMap::new();
    let mut total = Tally::default();
    let mut acc = Accuracy::default();
    let (mut false_targets, mut missed_beads, mut pit_targets) = (0usize, 0usize, 0usize);
    let mesh_of = |source: &Source, seed: u64| match source {
        Source::Mesh(m) => m.clone(),
        Source::Family(f) => procedural_part(*f, seed).mesh,
    };
    let all_parts = parts.len();
    for (pos, (index, name, source)) in parts.iter().enumerate() {
        // Every scene its own seed, so no two parts share conditions.
        for seed in (first..first + per_part).map(|k| k + 1000 * *index as u64) {
            if only_seeds.as_ref().is_some_and(|list| !list.contains(&seed)) {
                continue;
            }
            let sp = SceneParams::random(seed, scanner);
            let (mesh, family_note) = match source {
                Source::Mesh(m) => (m.clone(), String::new()),
                Source::Family(f) => {
                    let p = procedural_part(*f, seed);
                    (p.mesh, format!(" ({:?})", p.symmetry))
                }
            };
            let scene = generate(&mesh, &sp);
            let mut labels = vec![
                format!("part {name}"),
                format!("beads {}", scene.ridges.len()),
                if sp.scanner.is_some() { "scanner realistic".into() } else { "scanner ideal".into() },
            ];
            if sp.table {
                labels.push("clutter: table".into());
            }
            if sp.scanner.as_ref().is_some_and(|m| m.fixture) {
                labels.push("clutter: fixture".into());
            }
            if !sp.pits.is_empty() {
                labels.push("pits".into());
            }
            for r in sp.ridges.iter().take(scene.ridges.len()) {
                labels.push(format!("bead {:?}", r.shape).to_lowercase());
                labels.push(format!("bead ground {:?}", r.ground).to_lowercase());
            }
            labels.sort();
            labels.dedup();
            if wrong_part && all_parts > 1 {
                let (_, other_name, other) = &parts[(pos + 1) % all_parts];
                let other = mesh_of(other, seed);
                let model = if mesh_samples {
                    SampleModel::from_mesh(&other, &params.registration)
                } else {
                    let sample = generate(&other, &SceneParams { seed, spacing_mm: 0.4, ..SceneParams::default() });
                    SampleModel::build(&sample.sample, &params.registration)
                };
                // Detect alone is timed (a refusal's cost), not the other model's build nor
                // the scoring of an answer.
                let mut ms = 0.0;
                let outcome = match model {
                    Ok(m) => {
                        let t = Instant::now();
                        let detected = detect(&m, &scene.scan, &params);
                        ms = t.elapsed().as_secs_f64() * 1e3;
                        acc.timed(ms, seed);
                        match detected {
                            // An answer is wrong unless the view cannot tell the parts apart:
                            // the other part at the chosen pose explains the scan's part points
                            // (all but 1 %), as a view of a flat face both parts have would be.
                            Ok(r) => {
                                let part = part_points(&scene);
                                let explained = explained_by(&m, &part, &r.registration.scan_from_sample);
                                let share = explained.iter().filter(|e| **e).count() as f64 / part.len().max(1) as f64;
                                let same = share >= 0.99;
                                println!(
                                "{name} {seed} against {other_name}: {}, answered with {} targets ({}; the other part explains {:.1} % of the scan's part points; detect {ms:.0} ms)",
                                if same { "answered, truly ambiguous (the view cannot tell the parts apart; not solvable)" } else { "WRONG" },
                                r.targets.len(),
                                fit_summary(&r.registration.quality),
                                100.0 * share
                            );
                                if same {
                                    3
                                } else {
                                    1
                                }
                            }
                            Err(e) => {
                                println!("{name} {seed} against {other_name}: refused in {ms:.0} ms: {e}");
                                0
                            }
                        }
                    }
                    Err(e) => {
                        println!("{name} {seed} against {other_name}: sample model failed: {e}");
                        2
                    }
                };
                total.add(outcome, ms);
                labels.push("wrong part".into());
                for l in &labels {
                    classes.entry(l.clone()).or_default().add(outcome, ms);
                }
                continue;
            }
            let t = Instant::now();
            let model = if mesh_samples {
                SampleModel::from_mesh(&mesh, &params.registration)
            } else {
                SampleModel::build(&scene.sample, &params.registration)
            };
            let outcome = match model {
                Ok(model) => judge(
                    name,
                    &family_note,
                    seed,
                    &model,
                    &scene,
                    &params,
                    &mut acc,
                    &mut [&mut false_targets, &mut missed_beads, &mut pit_targets],
                ),
                Err(e) => {
                    println!("{name} {seed}: sample model failed: {e}");
                    2
                }
            };
            let ms = t.elapsed().as_secs_f64() * 1e3;
            total.add(outcome, ms);
            for l in &labels {
                classes.entry(l.clone()).or_default().add(outcome, ms);
            }
        }
    }
    println!();
    println!("| class | scenes | solvable | right (of solvable) | wrong | refused | mean ms | max ms |");
    println!("|---|---|---|---|---|---|---|---|");
    for (class, t) in &classes {
        println!("{}", t.row(class));
    }
    println!("{}", total.row("**all**"));
    println!();
    println!("false targets {false_targets}, missed beads {missed_beads}, targets on pits {pit_targets}");
    // "median / p95 / max" of a figure.
    let spread = |v: &[f64]| {
        format!("median {:.3} / p95 {:.3} / max {:.3}", quantile(v, 0.5), quantile(v, 0.95), quantile(v, 1.0))
    };
    println!(
        "right scenes, per target: path mean from crest {} mm (seed {}); path max {} mm (seed {})",
        spread(&acc.path_mean),
        acc.worst_mean.1,
        spread(&acc.path_max),
        acc.worst_path.1
    );
    println!(
        "bead height error {} mm; width error {} mm (seed {}) ({} targets)",
        spread(&acc.height_err),
        spread(&acc.width_err),
        acc.worst_width.1,
        acc.width_err.len()
    );
    let d = &acc.detect_ms;
    println!(
        "Detect alone (model prebuilt, {} scenes): median {:.0} / p95 {:.0} / max {:.0} ms (seed {}), max {:.2} × the median",
        d.len(),
        quantile(d, 0.5),
        quantile(d, 0.95),
        quantile(d, 1.0),
        acc.slowest.1,
        quantile(d, 1.0) / quantile(d, 0.5).max(1e-9)
    );
}

/// Runs of Detect per scene, the best timed (`SWEEP_TIMES`, default 1).
fn times() -> usize {
    std::env::var("SWEEP_TIMES").ok().and_then(|s| s.parse().ok()).unwrap_or(1).max(1)
}

/// The gate's figures of an accepted pose, for the scene's line.
fn fit_summary(q: &grindvis_core::registration::Quality) -> String {
    format!(
        "fitness {:.3} (local {:.3}), rmse {:.3} mm, noise {:.3} mm, see-through {:.3} (region {:.4}), support {:.3}",
        q.fitness, q.local_fitness, q.inlier_rmse_mm, q.noise_mm, q.see_through, q.see_through_region, q.support
    )
}

/// The self-fitness of each of the sample's symmetries, to 3 decimals.
fn symmetry_fits(model: &SampleModel) -> Vec<f64> {
    model.symmetries.iter().map(|s| (s.fitness * 1000.0).round() / 1000.0).collect()
}

/// The scan's own part points (truth: neither bead, pit nor clutter).
fn part_points(scene: &Scene) -> Vec<&[f32; 3]> {
    scene.scan.points.iter().zip(&scene.kinds).filter(|(_, k)| **k == PointKind::Part).map(|(p, _)| p).collect()
}

/// Which of `part` the sample at `pose` explains: within 0.3 mm of the tangent plane of a
/// fine-level point at most two fine voxels away (the distance to the nearest voxel centroid
/// alone is up to half a voxel on a perfect fit, and grows where the sample's own scan is
/// sparse).
fn explained_by(model: &SampleModel, part: &[&[f32; 3]], pose: &grindvis_core::math::Iso3) -> Vec<bool> {
    let reach = (2.0 * model.scales.fine_voxel_mm) as f32;
    let normals = model.fine.normals();
    let inv = pose.inverse();
    part.iter()
        .map(|q| {
            let p = inv.transform_point(&Point3::from(vf(q)));
            model.fine.grid.nearest_within(&[p.x as f32, p.y as f32, p.z as f32], reach).is_some_and(|nb| {
                let s = model.fine.cloud.points[nb.index];
                let n = normals.get(nb.index).map_or(Vector3::zeros(), vf);
                (p.coords - vf(&s)).dot(&n).abs() <= 0.3
            })
        })
        .collect()
}

/// Whether `pose` is the truth moved by an exact symmetry of the sample: the same answer.
fn exact_twin(model: &SampleModel, scene: &Scene, pose: &grindvis_core::math::Iso3) -> bool {
    model.symmetries.iter().filter(|s| s.is_exact()).any(|s| {
        rms_between(&scene.sample.points, pose, &(scene.scan_from_sample * s.motion)) <= model.scales.feature_radius_mm
    })
}

/// Is a refused view truly ambiguous? The chosen pose and the rival the refusal weighed are
/// held against the truth on the scan's own part points (within 0.3 mm of the sample's
/// surface): a
/// pose more than 0.5 mm from the truth that explains at least half as many part points the
/// truth does not as the truth explains that it does not, with one of the two sets at least
/// 1 % of the part, puts a different surface under the scan that fits it as well — no
/// registration can choose. Two poses explaining the same points put the same surface
/// there: unless an exact symmetry of the sample relates them (one answer, so the view was
/// solvable), the scan does not determine the pose — the feature that tells them apart is out
/// of view — and a refusal is the answer the contract asks for (answering with the same
/// surface gives the same paths, and the judge calls that right too). Returns the counts of the
/// ambiguous pose `(its own points, the truth's own)`, if any.
fn ambiguity(
    model: &SampleModel,
    scene: &Scene,
    reg: &grindvis_core::registration::Registration,
) -> Option<(usize, usize)> {
    let part = part_points(scene);
    let explained = |pose: &grindvis_core::math::Iso3| explained_by(model, &part, pose);
    let truth = explained(&scene.scan_from_sample);
    std::iter::once(reg.scan_from_sample).chain(reg.runner_up).find_map(|pose| {
        if rms_between(&scene.sample.points, &pose, &scene.scan_from_sample) <= 0.5 {
            return None;
        }
        let other = explained(&pose);
        let own = other.iter().zip(&truth).filter(|(o, t)| **o && !**t).count();
        let truths = other.iter().zip(&truth).filter(|(o, t)| !**o && **t).count();
        let distinct = own.max(truths) * 100 >= part.len();
        // A different surface that fits as well, or the same surface under the scan from a
        // pose no exact symmetry relates to the truth (what breaks the symmetry is out of
        // view): the scan does not determine the pose.
        ((distinct && 2 * own >= truths) || (!distinct && !exact_twin(model, scene, &pose))).then_some((own, truths))
    })
}

/// Runs Detect on one scene and scores it: 0 right, 1 wrong, 2 refused, 3 refused where the
/// view is truly ambiguous ([`ambiguity`]). `counts` are the false targets, missed beads and
/// targets on pits so far.
#[allow(clippy::too_many_arguments)]
fn judge(
    name: &str,
    note: &str,
    seed: u64,
    model: &SampleModel,
    scene: &Scene,
    params: &DetectParams,
    acc: &mut Accuracy,
    counts: &mut [&mut usize; 3],
) -> usize {
    let t = Instant::now();
    let detected = detect(model, &scene.scan, params);
    let mut detect_ms = t.elapsed().as_secs_f64() * 1e3;
    // `SWEEP_TIMES=k`: the best of k runs (a shared machine's hiccups leave the tail alone),
    // each the same answer as the first.
    for _ in 1..times() {
        let t = Instant::now();
        let again = detect(model, &scene.scan, params);
        detect_ms = detect_ms.min(t.elapsed().as_secs_f64() * 1e3);
        let pose = |d: &Result<DetectResult, _>| d.as_ref().ok().map(|r| r.registration.scan_from_sample);
        assert_eq!(pose(&again), pose(&detected), "seed {seed}: a second Detect answered differently");
    }
    acc.timed(detect_ms, seed);
    let r = match detected {
        Ok(r) => r,
        Err(e) => {
            let detail = match &e {
                DetectError::Unreliable { registration, .. } => {
                    let q = &registration.quality;
                    let pose =
                        rms_between(&scene.sample.points, &registration.scan_from_sample, &scene.scan_from_sample);
                    format!(
                        " [chosen pose {pose:.3} mm off the truth, fitness {:.3} (local {:.3}), rmse {:.3} mm, see-through {:.4} (region {:.4}), support {:.3}; rival rmse {:?} mm, told apart by {:?}, twin {:?}; sample symmetries {:?}; coarse {:.0} ms, icp {:.0} ms; detect {detect_ms:.0} ms]",
                        q.fitness, q.local_fitness, q.inlier_rmse_mm, q.see_through, q.see_through_region, q.support, q.runner_up_rmse_mm, q.runner_up_exclusive, q.runner_up_twin,
                        symmetry_fits(model),
                        registration.timings.coarse_ms,
                        registration.timings.icp_ms,
                    )
                }
                _ => String::new(),
            };
            let ambiguous = match &e {
                DetectError::Unreliable { registration, .. } => ambiguity(model, scene, registration),
                _ => None,
            };
            match ambiguous {
                Some((own, truths)) => {
                    println!("{name}{note} {seed}: refused, truly ambiguous (a pose off the truth explains {own} part points the truth does not, the truth {truths} it does not): {e}{detail}");
                    return 3;
                }
                None => println!("{name}{note} {seed}: refused: {e}{detail}"),
            }
            if let DetectError::Unreliable { registration, .. } = &e {
                let off = rms_between(&scene.sample.points, &registration.scan_from_sample, &scene.scan_from_sample);
                if off > 0.5 && std::env::var_os("SWEEP_TRUTH").is_some() {
                    truth_against_choice(model, scene, params, registration);
                }
            }
            return 2;
        }
    };
    let pose = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
    // A symmetry of the part, or of the view: the chosen pose explains the scan's part points
    // the true one does (all but 1 % of them), so it puts the same surface under the scan and
    // gives the same paths.
    let part = part_points(scene);
    let on_sample_at = |pose: &grindvis_core::math::Iso3| {
        let inv = pose.inverse();
        let on = part
            .iter()
            .filter(|q| {
                let p = inv.transform_point(&Point3::from(vf(q)));
                model.fine.grid.nearest(&[p.x as f32, p.y as f32, p.z as f32]).is_some_and(|nb| nb.distance <= 0.3)
            })
            .count();
        on as f64 / part.len().max(1) as f64
    };
    let on_sample = on_sample_at(&r.registration.scan_from_sample);
    let pose_ok = pose <= 0.5 || {
        let (at_truth, at_pose) = (
            explained_by(model, &part, &scene.scan_from_sample),
            explained_by(model, &part, &r.registration.scan_from_sample),
        );
        let lost = at_truth.iter().zip(&at_pose).filter(|(t, p)| **t && !**p).count();
        lost * 100 <= part.len()
    };
    let crests: Vec<Vec<Vector3<f64>>> = scene.ridges.iter().map(|r| r.crest.iter().map(v).collect()).collect();
    let ground: Vec<Vec<Vector3<f64>>> = scene.ridges.iter().map(crest_with_ends).collect();
    // Each target: the nearest crest (with its rounded ends) and the path's distances to it.
    let mut target_ok = Vec::new();
    for t in &r.targets {
        let best = ground
            .iter()
            .enumerate()
            .map(|(k, c)| {
                let d: Vec<f64> = t.path.iter().map(|p| distance_to_polyline(&p.position, c).0).collect();
                (k, d.iter().copied().fold(0.0, f64::max), d)
            })
            .min_by(|a, b| a.1.total_cmp(&b.1));
        let pit = t.indices.iter().filter(|&&i| scene.kinds[i] == PointKind::Pit).count() * 2 > t.indices.len();
        match best {
            Some((k, max, d)) if max <= 1.0 => target_ok.push(Some((k, max, d))),
            _ => {
                *counts[0] += 1;
                if pit {
                    *counts[2] += 1;
                }
                target_ok.push(None);
            }
        }
    }
    // Coverage: only the part of a crest the scan saw can be covered.
    let ridge_pts: Vec<Vector3<f64>> = scene
        .scan
        .points
        .iter()
        .zip(&scene.kinds)
        .filter(|(_, k)| **k == PointKind::Ridge)
        .map(|(p, _)| vf(p))
        .collect();
    let paths: Vec<Vec<Vector3<f64>>> = r.targets.iter().map(|t| t.path.iter().map(|p| p.position).collect()).collect();
    let covered: Vec<f64> = crests
        .iter()
        .map(|c| {
            let seen: Vec<&Vector3<f64>> =
                c.iter().filter(|q| ridge_pts.iter().any(|p| (p - *q).norm() <= 1.0)).collect();
            let near = seen.iter().filter(|q| paths.iter().any(|line| distance_to_polyline(q, line).0 <= 1.0)).count();
            if seen.is_empty() {
                1.0
            } else {
                near as f64 / seen.len() as f64
            }
        })
        .collect();
    let missed = covered.iter().filter(|&&c| c < 0.8).count();
    *counts[1] += missed;
    let ok = pose_ok && target_ok.iter().all(Option::is_some) && missed == 0;
    if ok {
        for (t, m) in r.targets.iter().zip(&target_ok) {
            let Some((k, max, d)) = m else { continue };
            let truth = &scene.ridges[*k];
            let mean = d.iter().sum::<f64>() / d.len().max(1) as f64;
            acc.path_mean.push(mean);
            if mean > acc.worst_mean.0 {
                acc.worst_mean = (mean, seed);
            }
            acc.path_max.push(*max);
            if *max > acc.worst_path.0 {
                acc.worst_path = (*max, seed);
            }
            let mut ex: Vec<f64> = t.path.iter().map(|p| p.excess_mm).collect();
            ex.sort_by(f64::total_cmp);
            if let Some(h) = ex.get(ex.len() / 2) {
                acc.height_err.push((h - truth.height_mm).abs());
            }
            if t.width_mm > 0.0 {
                let e = (t.width_mm - truth.width_mm).abs();
                acc.width_err.push(e);
                if e > acc.worst_width.0 {
                    acc.worst_width = (e, seed);
                }
            }
            if std::env::var_os("SWEEP_VERBOSE").is_some() {
                println!(
                    "    target: height {:.3} (truth {:.3}) mm, width {:.2} (truth {:.2}) mm, path mean {:.3} max {max:.3} mm",
                    ex.get(ex.len() / 2).copied().unwrap_or(f64::NAN),
                    truth.height_mm,
                    t.width_mm,
                    truth.width_mm,
                    d.iter().sum::<f64>() / d.len().max(1) as f64
                );
            }
        }
    } else {
        // Each bead: how much of it the scan saw and how much stood above the threshold.
        let thr = r.scales.difference_threshold_mm as f32;
        for (k, (ridge, c)) in scene.ridges.iter().zip(&crests).enumerate() {
            let (mut seen, mut above) = (0usize, 0usize);
            let mut in_target = vec![0usize; r.targets.len()];
            let member: std::collections::HashMap<usize, usize> =
                r.targets.iter().enumerate().flat_map(|(t, x)| x.indices.iter().map(move |&i| (i, t))).collect();
            for (i, p) in scene.scan.points.iter().enumerate() {
                if scene.kinds[i] == PointKind::Ridge
                    && distance_to_polyline(&vf(p), c).0 <= ridge.width_mm + ridge.height_mm
                {
                    seen += 1;
                    if r.height_mm[i] > thr {
                        above += 1;
                    }
                    if let Some(&t) = member.get(&i) {
                        in_target[t] += 1;
                    }
                }
            }
            // Along the crest: '#' covered by a path, '.' seen but not covered, ' ' unseen;
            // the digit under it is the highest measured excess within 1 mm, in tenths of mm.
            let (mut map, mut lift) = (String::new(), String::new());
            for q in c {
                let near: Vec<usize> = (0..scene.scan.points.len())
                    .filter(|&i| scene.kinds[i] == PointKind::Ridge && (vf(&scene.scan.points[i]) - q).norm() <= 1.0)
                    .collect();
                let on_path = paths.iter().any(|line| distance_to_polyline(q, line).0 <= 1.0);
                map.push(if near.is_empty() {
                    ' '
                } else if on_path {
                    '#'
                } else {
                    '.'
                });
                if !near.is_empty() && !on_path && std::env::var_os("SWEEP_WHY").is_some() {
                    let nan = near.iter().filter(|&&i| r.height_mm[i].is_nan()).count();
                    let up = near.iter().filter(|&&i| r.height_mm[i] > thr).count();
                    let tg = near.iter().filter(|&&i| member.contains_key(&i)).count();
                    println!(
                        "      uncovered crest point: {} near, {nan} outside/mixed, {up} above, {tg} in a target",
                        near.len()
                    );
                    if let Some(&i) = near.iter().find(|&&i| r.height_mm[i].is_nan()) {
                        let inv = r.registration.scan_from_sample.inverse();
                        let q = inv.transform_point(&Point3::from(vf(&scene.scan.points[i])));
                        let eye = inv.transform_point(&Point3::origin());
                        let qf = [q.x as f32, q.y as f32, q.z as f32];
                        if let Some(nb) = model.fine.grid.nearest(&qf) {
                            let sp = model.fine.cloud.points[nb.index];
                            let n = model.fine.normals()[nb.index];
                            let n = Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
                            let off = q - Point3::new(f64::from(sp[0]), f64::from(sp[1]), f64::from(sp[2]));
                            let d = n.dot(&off);
                            let to_eye = (eye - q).normalize();
                            println!(
                                "        outside point: dist {:.2} height {d:.2} lateral {:.2} facing cos {:.3}",
                                off.norm(),
                                (off.norm_squared() - d * d).max(0.0).sqrt(),
                                n.dot(&to_eye)
                            );
                        }
                    }
                }
                let top = near.iter().map(|&i| r.height_mm[i]).fold(f32::NEG_INFINITY, f32::max);
                lift.push(if near.is_empty() { ' ' } else { char::from(b'0' + (top * 10.0).clamp(0.0, 9.0) as u8) });
            }
            println!(
                "    bead {k}: {:.2} mm high, {:.2} wide, {:.0} long, {:?}; {seen} scan points, {above} above the {thr:.3} mm threshold, in targets {in_target:?}, covered {:.2}\n      |{map}|\n      |{lift}|",
                ridge.height_mm, ridge.width_mm, ridge.length_mm, scene.params.ridges.get(k).map(|s| (s.shape, s.ground)), covered[k]
            );
        }
        for (t, m) in r.targets.iter().zip(&target_ok) {
            let mut kinds = BTreeMap::new();
            for &i in &t.indices {
                *kinds.entry(format!("{:?}", scene.kinds[i])).or_insert(0usize) += 1;
            }
            // How far the path strays from the nearest crest: all of it, and where.
            let off: Vec<f64> = t
                .path
                .iter()
                .map(|p| ground.iter().map(|c| distance_to_polyline(&p.position, c).0).fold(f64::INFINITY, f64::min))
                .collect();
            let worst = off.iter().copied().enumerate().max_by(|a, b| a.1.total_cmp(&b.1));
            println!(
                "    target: {} points, max excess {:.2} mm, length {:.1} mm, {} (path point {} of {} {:.2} mm from a crest), scan points by truth {kinds:?}",
                t.points,
                t.max_excess_mm,
                t.length_mm,
                if m.is_some() { "on a crest" } else { "FALSE" },
                worst.map_or(0, |w| w.0),
                off.len(),
                worst.map_or(0.0, |w| w.1),
            );
        }
    }
    println!(
        "{name}{note} {seed}: {} — pose {pose:.3} mm (on sample {on_sample:.3}), {}, rival {:?} (twin {:?}), sample symmetries {:?}, coarse {:.0} ms, icp {:.0} ms, detect {detect_ms:.0} ms, {} beads, {} targets, crest covered {:?}",
        if ok { "right" } else { "WRONG" },
        fit_summary(&r.registration.quality),
        r.registration.quality.runner_up_exclusive,
        r.registration.quality.runner_up_twin,
        symmetry_fits(model),
        r.registration.timings.coarse_ms,
        r.registration.timings.icp_ms,
        scene.ridges.len(),
        r.targets.len(),
        covered.iter().map(|c| (c * 100.0).round() / 100.0).collect::<Vec<_>>(),
    );
    if (!ok && !pose_ok && std::env::var_os("SWEEP_TRUTH").is_some()) || std::env::var_os("SWEEP_RANKS").is_some() {
        truth_against_choice(model, scene, params, &r.registration);
    }
    if ok {
        0
    } else {
        1
    }
}

/// `SWEEP_TRUTH=1`: for a wrong pose (accepted or refused), the registration started at the truth, and how the two
/// compare on the measures the rival screen uses — whether the truth was never among the
/// hypotheses or was found and ranked below the wrong pose.
fn truth_against_choice(
    model: &SampleModel,
    scene: &Scene,
    params: &DetectParams,
    chosen: &grindvis_core::registration::Registration,
) {
    use grindvis_core::registration::{quality, register, RegistrationParams, RegistrationTimings, ScanFeatures};
    let rp = RegistrationParams { initial: Some(scene.scan_from_sample), ..params.registration.clone() };
    let Ok(at_truth) = register(model, &scene.scan, &rp) else { return };
    let q = &at_truth.quality;
    let feats = ScanFeatures::build(model, &scene.scan, &params.registration, &mut RegistrationTimings::default());
    let Ok(feats) = feats else { return };
    let d_in = feats.inlier_distance_mm;
    let noise = quality::noise_floor(model, &feats.icp_source, &chosen.scan_from_sample, d_in);
    let apart = quality::exclusive_inliers(
        model,
        &feats.icp_source,
        &chosen.scan_from_sample,
        &at_truth.scan_from_sample,
        d_in,
        noise,
        d_in,
    );
    // The feature matches the truth bears out (within two feature voxels), and the coarse
    // hypothesis nearest the truth.
    let matches = grindvis_core::registration::ransac::feature_matches(model, &feats);
    let (sp, qp) = (&model.feature_level.cloud.points, &feats.feature_level.cloud.points);
    let right = matches
        .iter()
        .filter(|&&(j, i)| {
            let p = scene.scan_from_sample.transform_point(&Point3::from(vf(&sp[j])));
            (p.coords - vf(&qp[i])).norm() <= 2.0 * model.scales.voxel_mm
        })
        .count();
    let c = &chosen.coarse;
    let nearest = std::iter::once((c.scan_from_sample, c.fitness))
        .chain(c.alternatives.iter().copied())
        .enumerate()
        .map(|(k, (pose, f))| (k, rms_between(&scene.sample.points, &pose, &scene.scan_from_sample), f))
        .min_by(|a, b| a.1.total_cmp(&b.1));
    println!(
        "    feature matches {} ({right} right under the truth); coarse hypotheses {} (best fitness {:.3}), the nearest the truth {nearest:.3?} (rank, mm off, fitness)",
        matches.len(),
        1 + c.alternatives.len(),
        c.fitness
    );
    if std::env::var_os("SWEEP_RANKS").is_some() {
        use rayon::prelude::*;
        let inv = scene.scan_from_sample.inverse();
        let ranks: Vec<Option<usize>> = (0..qp.len())
            .into_par_iter()
            .map(|i| {
                let p = inv.transform_point(&Point3::from(vf(&qp[i])));
                let nb = model
                    .feature_level
                    .grid
                    .nearest_within(&[p.x as f32, p.y as f32, p.z as f32], model.scales.voxel_mm as f32)?;
                let d = |a: &[f32], b: &[f32]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>();
                let own = d(&feats.projected[i], &model.projected[nb.index]);
                Some(model.projected.iter().filter(|m| d(&feats.projected[i], &m[..]) < own).count())
            })
            .collect();
        let with = ranks.iter().flatten().count();
        let at = |k: usize| ranks.iter().flatten().filter(|&&r| r < k).count();
        println!("    scan feature points {} ({with} on the sample under the truth): partner ranked first {}, top 5 {}, top 20 {}, top 100 {} of {} sample features", qp.len(), at(1), at(5), at(20), at(100), model.projected.len());
    }
    // The motion from the truth to the choice, in the sample frame.
    let rel = scene.scan_from_sample.inverse() * chosen.scan_from_sample;
    println!(
        "    chosen = truth · motion: a turn of {:.4}° about {:.3?} and a shift of {:.3?} mm; the sample's half turns about {:.3?}",
        rel.rotation.angle().to_degrees(),
        rel.rotation.axis().map(|a| a.into_inner()).unwrap_or_default().as_slice(),
        rel.translation.vector.as_slice(),
        model.half_turns.iter().map(|m| m.rotation.axis().map(|a| a.into_inner()).unwrap_or_default()).map(|a| [a.x, a.y, a.z]).collect::<Vec<_>>()
    );
    println!(
        "    from the truth: pose {:.3} mm off, fitness {:.3} (local {:.3}), rmse {:.3} mm, see-through {:.3}, support {:.3}; against the choice {apart:?}",
        rms_between(&scene.sample.points, &at_truth.scan_from_sample, &scene.scan_from_sample),
        q.fitness,
        q.local_fitness,
        q.inlier_rmse_mm,
        q.see_through,
        q.support,
    );
}
