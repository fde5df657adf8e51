//! Per-stage benchmark of the registration pipeline at 2 threads.
//!
//! `cargo bench --bench pipeline` (add `-- --quick` for the small scene only). Scenes: the
//! built-in part scanned at ~100k and ~1.5M points by the ideal scanner, and at ~1.5M by the
//! realistic one (range- and incidence-dependent noise, mixed pixels, multipath, dropout, a
//! table and a fixture in view); the sample is the part's surface with normals, built once.
//! Each scene also prints the floor of the job — loading the scan plus one nearest-neighbour
//! pass of every scan point against the sample — and Detect's ratio to it. Last, a machined
//! part (the boss box, flat faces) scanned at ~1.4M points: its difference against a
//! point-cloud sample and against its CAD mesh. Prints the best of N runs per stage, writes
//! the clouds and the figures to `target/bench-data/` for `benches/open3d_compare.py`.

use grindvis_core::cloud::{
    estimate_normals, voxel_downsample_dense, voxel_downsample_points, CellGrid, KdIndex, Neighbourhood, NormalParams,
};
use grindvis_core::features::{compute_fpfh, FpfhParams};
use grindvis_core::inspect::{detect, difference, DetectParams, DifferenceParams};
use grindvis_core::registration::{
    icp, ransac, register, RegistrationParams, RegistrationTimings, SampleModel, ScanFeatures,
};
use grindvis_io::{read_file, write_file};
use grindvis_synth::{builtin_part, generate, ScannerModel, SceneParams};

mod common;
use common::best_ms;

/// Voxels of the dense (outlier-free) grid at `v`.
fn coarse_surface_points(points: &[[f32; 3]], v: f64) -> usize {
    voxel_downsample_dense(points, v, 0.1).len()
}

/// The difference stage's settings as `detect()` set them for `det` (registered as `reg`).
fn difference_params(
    det: &grindvis_core::inspect::DetectResult,
    reg: &grindvis_core::registration::Registration,
    dparams: &DetectParams,
) -> DifferenceParams {
    DifferenceParams {
        threshold_mm: det.scales.difference_threshold_mm,
        support_margin_mm: det.scales.support_margin_mm,
        max_height_mm: dparams.max_height_mm,
        viewpoint: dparams.registration.viewpoint,
        min_facing_cos: dparams.min_facing_cos,
        support_plane: reg.support_planes.first().copied(),
        support_tolerance_mm: reg.support_tolerance_mm,
    }
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let threads = std::env::var("GRINDVIS_BENCH_THREADS").ok().and_then(|s| s.parse().ok()).unwrap_or(2);
    rayon::ThreadPoolBuilder::new().num_threads(threads).build_global().ok();
    let out_dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("target/bench-data");
    std::fs::create_dir_all(&out_dir).ok();
    let runs = if quick { 2 } else { 7 };

    let part = builtin_part();
    let mut scenes = vec![("scan-100k", 0.33, false)];
    if !quick {
        scenes.push(("scan-1.5M", 0.085, false));
        // The table and the fixture take most of a realistic view: at 0.18 mm the scan holds
        // ~1.5M points, like the ideal scene at 0.085 mm.
        scenes.push(("scan-1.5M-realistic", 0.18, true));
    }
    let params = RegistrationParams::default();
    let sample_scene = generate(&part, &SceneParams { seed: 11, spacing_mm: 0.4, ..SceneParams::default() });
    let (t_model, model) = best_ms(1, || SampleModel::build(&sample_scene.sample, &params).expect("model"));
    println!("threads {threads}; sample {} points -> model in {t_model:.1} ms (feature level {} points, fine level {} points, voxel {:.3} mm)",
        sample_scene.sample.len(), model.feature_level.cloud.len(), model.fine.cloud.len(), model.scales.voxel_mm);
    // Another part's model: a scan of the wrong workpiece must be refused at about the cost of
    // an answer.
    let wrong_model = (!quick).then(|| {
        let other = grindvis_synth::boss_box(false).mesh;
        let sample = generate(&other, &SceneParams { seed: 11, spacing_mm: 0.4, ..SceneParams::default() }).sample;
        SampleModel::build(&sample, &params).expect("model of the other part")
    });
    // The same part as a CAD sample: its mesh, sampled from the triangles, which the
    // difference then measures against.
    let (t_mesh_model, mesh_model) = best_ms(1, || SampleModel::from_mesh(&part, &params).expect("mesh model"));
    println!(
        "CAD sample: {} triangles -> model in {t_mesh_model:.1} ms ({} points sampled, fine level {} points)",
        part.triangles.len(),
        mesh_model.full_points,
        mesh_model.fine.cloud.len()
    );
    let sample_file = "sample.ply";
    write_file(&out_dir.join(sample_file), &sample_scene.sample).expect("write sample");

    let mut json_scenes = Vec::new();
    for (name, spacing, realistic) in scenes {
        let scanner = realistic.then(|| ScannerModel { fixture: true, ..ScannerModel::default() });
        let scene = generate(
            &part,
            &SceneParams { seed: 12, spacing_mm: spacing, table: realistic, scanner, ..SceneParams::default() },
        );
        let scan = &scene.scan;
        let scan_file = format!("{name}.ply");
        let path = out_dir.join(&scan_file);
        write_file(&path, scan).expect("write scan");
        let (t_load, loaded) = best_ms(runs, || read_file(&path).expect("read"));
        assert_eq!(loaded.cloud.len(), scan.len());

        let v = model.scales.voxel_mm;
        let (t_voxel, coarse) = best_ms(runs, || voxel_downsample_points(&scan.points, v));
        let np = NormalParams {
            neighbourhood: Neighbourhood::Radius { radius_mm: model.scales.normal_radius_mm as f32, max_k: 30 },
            viewpoint: [0.0; 3],
        };
        let (t_normals, with_normals) = best_ms(runs, || {
            let mut c = coarse.clone();
            let idx = CellGrid::new(&c.points, model.scales.normal_radius_mm);
            estimate_normals(&mut c, &idx, &np);
            c
        });
        let fp = FpfhParams {
            radius_mm: model.scales.feature_radius_mm as f32,
            max_neighbours: 100,
            ..FpfhParams::default()
        };
        let normals = with_normals.normals.as_deref().unwrap_or(&[]);
        // Grid build included: it is part of the stage in `register()`.
        let (t_fpfh, _) = best_ms(runs, || {
            let grid = CellGrid::new(&with_normals.points, f64::from(fp.radius_mm));
            compute_fpfh(&with_normals.points, normals, &grid, &fp)
        });
        // The neighbour search alone, as the stage does it (cell grid, all queries a cell at
        // a time, build included) and with the kd-tree (one query per point) for comparison.
        let search = |index: &(dyn Fn(&[f32; 3]) -> usize + Sync)| {
            use rayon::prelude::*;
            with_normals.points.par_iter().map(index).sum::<usize>()
        };
        let (t_fpfh_search, _) = best_ms(runs, || {
            let grid = CellGrid::new(&with_normals.points, f64::from(fp.radius_mm));
            grid.radius_lists(fp.radius_mm, fp.max_neighbours + 1).len()
        });
        let idx = KdIndex::new(&with_normals.points);
        let (t_fpfh_search_kd, _) =
            best_ms(runs, || search(&|p| idx.radius_nearest(p, fp.radius_mm, fp.max_neighbours + 1).len()));

        // The reference size of the Open3D comparison: ~15k *surface* points (the raw grid above also holds one
        // voxel per outlier). Voxel chosen for ~15k dense voxels, outlier voxels dropped.
        let v15 = v * (coarse_surface_points(&scan.points, v) as f64 / 15_000.0).sqrt();
        let surf = voxel_downsample_dense(&scan.points, v15, 0.1);
        let (t_n15, surf_n) = best_ms(runs, || {
            let mut c = surf.clone();
            let idx = CellGrid::new(&c.points, 2.0 * v15);
            let np = NormalParams {
                neighbourhood: Neighbourhood::Radius { radius_mm: (2.0 * v15) as f32, max_k: 30 },
                viewpoint: [0.0; 3],
            };
            estimate_normals(&mut c, &idx, &np);
            c
        });
        let fp15 = FpfhParams { radius_mm: (5.0 * v15) as f32, max_neighbours: 64, ..FpfhParams::default() };
        let (t_f15, _) = best_ms(runs, || {
            let grid = CellGrid::new(&surf_n.points, 5.0 * v15);
            compute_fpfh(&surf_n.points, surf_n.normals.as_deref().unwrap_or(&[]), &grid, &fp15)
        });
        let mut tm = RegistrationTimings::default();
        let feats = ScanFeatures::build(&model, scan, &params, &mut tm).expect("features");
        let (t_coarse, coarse_res) = best_ms(runs, || ransac::coarse_ransac(&model, &feats, &params));
        let (t_icp, fine) = best_ms(runs, || icp::refine(&model, &feats, coarse_res.scan_from_sample, &params, 50));
        let (t_total, reg) = best_ms(runs, || register(&model, scan, &params).expect("register"));
        let err =
            grindvis_core::math::rms_between(&scene.sample.points, &reg.scan_from_sample, &scene.scan_from_sample);
        let dparams = DetectParams::default();
        let (t_detect, det) = best_ms(runs, || detect(&model, scan, &dparams).expect("detect"));
        let diff_params = difference_params(&det, &reg, &dparams);
        let (t_diff, _) = best_ms(runs, || difference(&model, &scan.points, &reg.scan_from_sample, &diff_params));
        // The mesh's frame is the sample's: the same pose measures against the triangles.
        let (t_diff_mesh, _) =
            best_ms(runs, || difference(&mesh_model, &scan.points, &reg.scan_from_sample, &diff_params));
        // The floor of the job: every scan point read and asked once for its nearest sample
        // point (fine level, within the inlier distance, at the registered pose).
        let d_in = feats.inlier_distance_mm as f32;
        let (t_nn, _) = best_ms(runs, || {
            use rayon::prelude::*;
            let inv = reg.scan_from_sample.inverse();
            scan.points
                .par_iter()
                .filter(|q| {
                    let p = inv * nalgebra::Point3::new(f64::from(q[0]), f64::from(q[1]), f64::from(q[2]));
                    model.fine.grid.nearest_within(&[p.x as f32, p.y as f32, p.z as f32], d_in).is_some()
                })
                .count()
        });
        let floor = t_load + t_nn;
        let refusal = wrong_model.as_ref().map(|m| best_ms(runs, || detect(m, scan, &dparams)));

        println!(
            "\n{name}: {} scan points -> {} at voxel {v:.3} mm (fine level {} points, ICP source {})",
            scan.len(),
            coarse.len(),
            feats.fine.len(),
            feats.icp_source.len()
        );
        println!("  {:<28} {:>9.1} ms", "load binary PLY", t_load);
        println!("  {:<28} {:>9.1} ms", "voxel grid (full scan)", t_voxel);
        println!("  {:<28} {:>9.1} ms", "normals (feature level)", t_normals);
        println!(
            "  {:<28} {:>9.1} ms  (of which neighbour search {t_fpfh_search:.1} ms; with the kd-tree {t_fpfh_search_kd:.1} ms)",
            "FPFH (feature level)", t_fpfh
        );
        println!(
            "  {:<28} {:>9.1} ms  ({} surface points at voxel {v15:.3} mm)",
            "normals @ ~15k surface pts",
            t_n15,
            surf.len()
        );
        println!(
            "  {:<28} {:>9.1} ms  (radius {:.2} mm, ≤ 64 neighbours)",
            "FPFH @ ~15k surface pts",
            t_f15,
            5.0 * v15
        );
        println!("  {:<28} {:>9.1} ms", "coarse (RANSAC)", t_coarse);
        println!("  {:<28} {:>9.1} ms  ({} iterations over the levels)", "ICP (3 levels)", t_icp, fine.iterations);
        println!(
            "  {:<28} {:>9.1} ms  (pose error {err:.4} mm, fitness {:.3}, rmse {:.4} mm)",
            "register() end to end", t_total, reg.quality.fitness, reg.quality.inlier_rmse_mm
        );
        println!(
            "  {:<28} {:>9.1} ms  ({} targets, {} difference points)",
            "detect() end to end",
            t_detect,
            det.targets.len(),
            det.difference_points
        );
        println!("  {:<28} {:>9.1} ms  (full resolution)", "difference cloud", t_diff);
        println!("  {:<28} {:>9.1} ms  (against the triangles)", "difference, CAD sample", t_diff_mesh);
        println!(
            "  {:<28} {:>9.1} ms  (load {t_load:.1} + one nearest-neighbour pass {t_nn:.1}); load + detect = {:.1} × the floor",
            "floor of the job",
            floor,
            (t_load + t_detect) / floor.max(1e-9)
        );
        if let Some((t_refuse, outcome)) = &refusal {
            let what = match outcome {
                Ok(r) => format!("answered with {} targets: not refused", r.targets.len()),
                Err(e) => format!("refused: {}", e.to_string().chars().take(90).collect::<String>()),
            };
            println!("  {:<28} {:>9.1} ms  ({what})", "detect(), wrong part", t_refuse);
        }
        json_scenes.push(serde_json::json!({
            "name": name, "scan_file": scan_file, "sample_file": sample_file, "points": scan.len(),
            "scales": {
                "voxel_mm": v, "normal_radius_mm": model.scales.normal_radius_mm, "feature_radius_mm": model.scales.feature_radius_mm,
                "fine_voxel_mm": model.scales.fine_voxel_mm, "inlier_distance_mm": feats.inlier_distance_mm,
            },
            "ms": {"normals15k": t_n15, "fpfh15k": t_f15, "load": t_load, "voxel": t_voxel, "normals": t_normals, "fpfh": t_fpfh, "coarse": t_coarse, "icp": t_icp, "total": t_total, "detect": t_detect, "difference": t_diff, "difference_mesh": t_diff_mesh, "floor": floor},
        }));
    }
    // A machined part's CAD sample: flat faces, where each cell's triangles mostly lie in one
    // plane (the part above is a freeform height field, the costliest case for the triangles).
    let machined = grindvis_synth::boss_box(false).mesh;
    let sample = generate(&machined, &SceneParams { seed: 11, spacing_mm: 0.4, ..SceneParams::default() }).sample;
    let point_model = SampleModel::build(&sample, &params).expect("model of the machined part");
    let (t_machined_model, machined_model) =
        best_ms(1, || SampleModel::from_mesh(&machined, &params).expect("CAD model of the machined part"));
    let spacing = if quick { 0.25 } else { 0.07 };
    let scene = generate(&machined, &SceneParams { seed: 12, spacing_mm: spacing, ..SceneParams::default() });
    let dparams = DetectParams::default();
    let det = detect(&point_model, &scene.scan, &dparams).expect("detect on the machined part");
    let reg = &det.registration;
    let diff_params = difference_params(&det, reg, &dparams);
    let (t_diff, _) =
        best_ms(runs, || difference(&point_model, &scene.scan.points, &reg.scan_from_sample, &diff_params));
    let (t_diff_mesh, _) =
        best_ms(runs, || difference(&machined_model, &scene.scan.points, &reg.scan_from_sample, &diff_params));
    println!(
        "\nmachined part (boss box, {} triangles -> CAD model in {t_machined_model:.1} ms): {} scan points",
        machined.triangles.len(),
        scene.scan.len()
    );
    println!("  {:<28} {:>9.1} ms  (full resolution)", "difference cloud", t_diff);
    println!(
        "  {:<28} {:>9.1} ms  (against the triangles: {:.2} × the point-cloud difference)",
        "difference, CAD sample",
        t_diff_mesh,
        t_diff_mesh / t_diff.max(1e-9)
    );
    let json = serde_json::json!({ "threads": threads, "scenes": json_scenes });
    std::fs::write(out_dir.join("grindvis.json"), serde_json::to_string_pretty(&json).unwrap_or_default()).ok();
}
