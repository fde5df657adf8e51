//! Registration diagnostics on one synthetic scene: `cargo run --release --example diag -- SEED`.
use grindvis_core::math::rms_between;
use grindvis_core::registration::{ransac, RegistrationParams, RegistrationTimings, SampleModel, ScanFeatures};
use grindvis_synth::{builtin_part, generate, SceneParams};

fn main() {
    let seed: u64 = std::env::args().nth(1).and_then(|s| s.parse().ok()).unwrap_or(0);
    let mesh = match std::env::var("MESH") {
        Ok(m) => grindvis_synth::load_mesh(std::path::Path::new(&m))
            .unwrap()
            .scaled_to_longest_side(std::env::var("SIZE").ok().and_then(|s| s.parse().ok()).unwrap_or(140.0)),
        Err(_) => builtin_part(),
    };
    // `REALISTIC=0.18`: the realistic scanner with a table and a fixture at that spacing.
    let realistic: Option<f64> = std::env::var("REALISTIC").ok().and_then(|s| s.parse().ok());
    let scene = match realistic {
        Some(spacing) => generate(
            &mesh,
            &SceneParams {
                spacing_mm: spacing,
                outlier_fraction: std::env::var("OUTLIERS").ok().and_then(|s| s.parse().ok()).unwrap_or(0.01),
                table: std::env::var("NO_TABLE").is_err(),
                scanner: std::env::var("IDEAL").is_err().then(|| grindvis_synth::ScannerModel {
                    fixture: std::env::var("NO_FIXTURE").is_err(),
                    mixed_pixel_fraction: std::env::var("MIXED").ok().and_then(|s| s.parse().ok()).unwrap_or(0.5),
                    multipath_fraction: std::env::var("MULTIPATH").ok().and_then(|s| s.parse().ok()).unwrap_or(0.05),
                    ..Default::default()
                }),
                ..SceneParams::with_seed(seed)
            },
        ),
        None => generate(&mesh, &SceneParams::with_seed(seed)),
    };
    let mut kinds = std::collections::BTreeMap::new();
    for k in &scene.kinds {
        *kinds.entry(format!("{k:?}")).or_insert(0usize) += 1;
    }
    println!("scan points by kind: {kinds:?}");
    let fr: Option<f64> = std::env::var("FR").ok().and_then(|s| s.parse().ok());
    let vt: Option<f64> = std::env::var("VOX").ok().and_then(|s| s.parse().ok());
    let mut params = RegistrationParams { voxel_mm: vt, ..RegistrationParams::default() };
    if let Some(fr) = fr {
        let v = vt.unwrap_or(1.81);
        params.feature_radius_mm = Some(fr * v);
    }
    let t = std::time::Instant::now();
    // `WRONG=1`: the model of another part (a scan of the wrong workpiece).
    let sample = if std::env::var("WRONG").is_ok() {
        generate(&grindvis_synth::boss_box(false).mesh, &SceneParams::with_seed(seed)).sample
    } else {
        scene.sample.clone()
    };
    let model = SampleModel::build(&sample, &params).unwrap();
    println!("sample {} pts, model {:?} in {:?}", scene.sample.len(), model.scales, t.elapsed());
    println!("coarse {} fine {}", model.feature_level.cloud.len(), model.fine.cloud.len());
    let mut tm = RegistrationTimings::default();
    let feats = ScanFeatures::build(&model, &scene.scan, &params, &mut tm).unwrap();
    println!(
        "scan {} pts spacing {:.3}; coarse {} fine {} icp_src {}; {:?}",
        scene.scan.len(),
        feats.spacing_mm,
        feats.feature_level.cloud.len(),
        feats.fine.len(),
        feats.icp_source.len(),
        tm
    );
    let t = std::time::Instant::now();
    let m = ransac::feature_matches(&model, &feats);
    println!("feature matching {:?}", t.elapsed());
    // true inlier ratio of matches
    let truth = scene.scan_from_sample;
    let good = m
        .iter()
        .filter(|&&(j, i)| {
            let s = grindvis_core::math::to_point(&model.feature_level.cloud.points[j]);
            let q = grindvis_core::math::to_point(&feats.feature_level.cloud.points[i]);
            (truth * s - q).norm() < 1.5 * model.scales.voxel_mm
        })
        .count();
    println!("matches {} truly good {}", m.len(), good);
    let t = std::time::Instant::now();
    let c = ransac::coarse_ransac(&model, &feats, &params);
    println!(
        "coarse {:?} in {:?}; err {:.3}",
        (c.fitness, c.inliers, c.iterations, c.rmse_mm),
        t.elapsed(),
        rms_between(&scene.sample.points, &c.scan_from_sample, &truth)
    );
    for _ in 0..2 {
        let r = grindvis_core::registration::register(&model, &scene.scan, &params).unwrap();
        println!(
            "register: pose {:.4} mm, fitness {:.3}, support plane {:.3}, clutter {:.3}; {:?}",
            rms_between(&scene.sample.points, &r.scan_from_sample, &truth),
            r.quality.fitness,
            r.quality.support_plane,
            r.quality.clutter(),
            r.timings
        );
    }
    feature_report(&model, &feats, &truth);
    normal_report(&model, &feats, &truth);
    self_match_report(&model);
    true_normal_report(&model, &feats, &truth);
    let te = ransac::evaluate(&model, &feats, truth);
    println!("truth fitness {:.3} rmse {:.3}", te.fitness, te.rmse_mm);
}

#[allow(dead_code)]
pub fn feature_report(model: &SampleModel, feats: &ScanFeatures, truth: &grindvis_core::math::Iso3) {
    let inv = truth.inverse();
    let mut ranks = Vec::new();
    let mut d_true = 0.0;
    let mut d_nn = 0.0;
    let mut n = 0;
    for (i, q) in feats.feature_level.cloud.points.iter().enumerate().step_by(25) {
        let p = grindvis_core::math::to_f32(&(inv * grindvis_core::math::to_point(q)));
        let Some(nb) = model.feature_level.grid.nearest(&p) else { continue };
        if nb.distance > 1.0 {
            continue;
        }
        let f = &feats.features[i];
        let dist = |a: &[f32; 33], b: &[f32; 33]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt();
        let dt = dist(f, &model.features[nb.index]);
        let rank = model.features.iter().filter(|g| dist(f, g) < dt).count();
        ranks.push(rank);
        d_true += dt;
        d_nn += model.feature_index.nearest(f).unwrap().distance;
        n += 1;
    }
    ranks.sort();
    println!(
        "feature: mean dist to true {:.2}, to nn {:.2}; rank median {} p10 {} p90 {} of {}",
        d_true / n as f32,
        d_nn / n as f32,
        ranks[ranks.len() / 2],
        ranks[ranks.len() / 10],
        ranks[ranks.len() * 9 / 10],
        model.features.len()
    );
    let f0 = &feats.features[0];
    println!("example scan hist {:?}", &f0[..]);
}

#[allow(dead_code)]
pub fn normal_report(model: &SampleModel, feats: &ScanFeatures, truth: &grindvis_core::math::Iso3) {
    let inv = truth.inverse();
    let mut dots = Vec::new();
    for (i, q) in feats.feature_level.cloud.points.iter().enumerate() {
        let p = grindvis_core::math::to_f32(&(inv * grindvis_core::math::to_point(q)));
        let Some(nb) = model.feature_level.grid.nearest(&p) else { continue };
        if nb.distance > 1.0 {
            continue;
        }
        let ns = truth.rotation * grindvis_core::math::to_vec(&model.feature_level.normals()[nb.index]);
        let nq = grindvis_core::math::to_vec(&feats.feature_level.normals()[i]);
        dots.push(ns.dot(&nq));
    }
    dots.sort_by(f64::total_cmp);
    let neg = dots.iter().filter(|d| **d < 0.0).count();
    println!(
        "normals: {} pairs, {} opposite, median dot {:.4}, p10 {:.4}",
        dots.len(),
        neg,
        dots[dots.len() / 2],
        dots[dots.len() / 10]
    );
}

#[allow(dead_code)]
pub fn self_match_report(model: &SampleModel) {
    // FPFH of the sample against itself under a rigid motion: must match perfectly.
    use grindvis_core::cloud::KdIndex;
    use grindvis_core::features::{compute_fpfh, FpfhParams};
    let iso =
        grindvis_core::math::Iso3::new(nalgebra::Vector3::new(5.0, 3.0, 400.0), nalgebra::Vector3::new(0.5, 1.0, -0.3));
    let moved = model.feature_level.cloud.transformed(&iso);
    let idx = KdIndex::new(&moved.points);
    let fp =
        FpfhParams { radius_mm: model.scales.feature_radius_mm as f32, max_neighbours: 100, ..FpfhParams::default() };
    let f = compute_fpfh(&moved.points, moved.normals.as_deref().unwrap(), &idx, &fp);
    let ok = f.iter().enumerate().filter(|(i, h)| model.feature_index.nearest(h).map(|n| n.index) == Some(*i)).count();
    println!("self-match {ok} of {}", f.len());
}

#[allow(dead_code)]
pub fn true_normal_report(model: &SampleModel, feats: &ScanFeatures, truth: &grindvis_core::math::Iso3) {
    use grindvis_core::cloud::KdIndex;
    use grindvis_core::features::{compute_fpfh, FpfhParams};
    let inv = truth.inverse();
    let pts = &feats.feature_level.cloud.points;
    let mut normals = Vec::new();
    let mut partner = Vec::new();
    for q in pts {
        let p = grindvis_core::math::to_f32(&(inv * grindvis_core::math::to_point(q)));
        let nb = model.feature_level.grid.nearest(&p).unwrap();
        let n = truth.rotation * grindvis_core::math::to_vec(&model.feature_level.normals()[nb.index]);
        normals.push([n.x as f32, n.y as f32, n.z as f32]);
        partner.push((nb.index, nb.distance));
    }
    let idx = KdIndex::new(pts);
    let fp =
        FpfhParams { radius_mm: model.scales.feature_radius_mm as f32, max_neighbours: 100, ..FpfhParams::default() };
    for (label, ns) in [("true normals", &normals[..]), ("pca normals", feats.feature_level.normals())] {
        let f = compute_fpfh(pts, ns, &idx, &fp);
        let dist = |a: &[f32; 33], b: &[f32; 33]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>().sqrt();
        let mut dt = 0.0;
        let mut n = 0;
        let mut hit = 0;
        for (i, (j, d)) in partner.iter().enumerate() {
            if *d > 1.0 {
                continue;
            }
            dt += dist(&f[i], &model.features[*j]);
            n += 1;
            let nn = model.feature_index.nearest(&f[i]).unwrap().index;
            let pn = grindvis_core::math::to_point(&model.feature_level.cloud.points[nn]);
            if (truth * pn - grindvis_core::math::to_point(&pts[i])).norm() < 3.0 {
                hit += 1;
            }
        }
        println!("{label}: mean feature dist to partner {:.2}; nn within 3 mm of truth: {hit} of {n}", dt / n as f32);
    }
}
