//! Real sensor data: PCL's two Stanford-bunny range scans `bun0.pcd` and `bun4.pcd` (the
//! pair PCL's own registration tests align), scaled from metres to mm. No ground truth comes
//! with them, so the check is independent agreement: registering A→B and B→A must give
//! mutually inverse transforms, with residuals at the scans' own resolution.

use grindvis_core::cloud::PointCloud;
use grindvis_core::math::Iso3;
use grindvis_core::registration::{register, RegistrationParams, SampleModel};
use grindvis_io::read_file;

fn load_mm(name: &str) -> PointCloud {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/data").join(name);
    let loaded = read_file(&path).unwrap();
    let mut c = loaded.cloud;
    c.normals = None; // register from positions only, as a scan would arrive
    c.curvature = None;
    for p in &mut c.points {
        for v in p.iter_mut() {
            *v *= 1000.0;
        }
    }
    c
}

#[test]
fn bunny_views_register_consistently_both_ways() {
    let a = load_mm("bun0.pcd");
    let b = load_mm("bun4.pcd");
    assert_eq!(a.len(), 397);
    assert_eq!(b.len(), 361);
    // Each range scan was taken by a scanner looking at the bunny from its front (+z in the
    // scan's frame is away from the sensor); put the viewpoint well in front of the cloud.
    let params = |c: &PointCloud| {
        let (lo, hi) = c.bounds().unwrap();
        let center = [(lo[0] + hi[0]) as f64 / 2.0, (lo[1] + hi[1]) as f64 / 2.0, (lo[2] + hi[2]) as f64 / 2.0];
        RegistrationParams {
            viewpoint: [center[0], center[1], center[2] + 1000.0],
            sample_viewpoint: [center[0], center[1], center[2] + 1000.0],
            ..RegistrationParams::default()
        }
    };
    let pa = params(&a);
    let pb = params(&b);
    let ab = register(&SampleModel::build(&a, &pb).unwrap(), &b, &pb).unwrap();
    let ba = register(&SampleModel::build(&b, &pa).unwrap(), &a, &pa).unwrap();
    let round: Iso3 = ab.scan_from_sample * ba.scan_from_sample;
    let dt = round.translation.vector.norm();
    let dr = round.rotation.angle().to_degrees();
    eprintln!(
        "bun0->bun4 fitness {:.3} rmse {:.3} mm; bun4->bun0 fitness {:.3} rmse {:.3} mm; round trip {dt:.3} mm {dr:.3} deg",
        ab.quality.fitness, ab.quality.inlier_rmse_mm, ba.quality.fitness, ba.quality.inlier_rmse_mm
    );
    assert!(ab.quality.fitness > 0.6 && ba.quality.fitness > 0.6);
    // The scans are sparse (~400 points, ~6 mm apart); the two independent directions must
    // agree to well under the spacing: a wrong basin would be off by tens of mm and degrees.
    let spacing = ab.scan_spacing_mm.max(ba.scan_spacing_mm);
    eprintln!("spacing {spacing:.2} mm");
    assert!(dt < 0.5 * spacing && dr < 2.5, "round trip {dt} mm, {dr} deg");
}
