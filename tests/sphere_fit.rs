//! Target-sphere fit against ground truth: simulated scanner views of 1.5" (19.05 mm) and
//! 1" (12.7 mm) tracker balls at ~400 mm, 0.03 mm range noise along the viewing ray and
//! injected outliers (see `simulate_cap`), plus every refusal the fit can give.

use grindvis_core::calibration::sphere::{fit_sphere, SphereFit, SphereFitError, SphereFitParams};
use grindvis_core::math::{to_point, Pt3, Vec3};
use grindvis_core::rng::Rng;
use grindvis_synth::sphere::{simulate_cap, simulate_cap_limited};

const BALL_MM: f64 = 19.05;

fn truth() -> Pt3 {
    Pt3::new(10.0, -20.0, 400.0)
}

fn params(radius_mm: Option<f64>, seed: u64) -> SphereFitParams {
    SphereFitParams { radius_mm, seed, ..Default::default() }
}

/// Accepts caps down to 30° with a free radius too, to measure small-cap accuracy.
fn small_caps(radius_mm: Option<f64>, seed: u64) -> SphereFitParams {
    SphereFitParams { min_cap_angle_free_radius_deg: 30.0, ..params(radius_mm, seed) }
}

#[test]
fn free_radius_fit_of_a_19mm_cap_is_accurate_to_microns() {
    // Over 60 seeds the z error (along the view axis, the worst) has σ ≈ 1.1 µm and the
    // radius error σ ≈ 0.4 µm; the bounds are ~3.5 σ.
    let outliers_injected = 25; // 0.5 % of 5 000
    for seed in 1..=8 {
        let pts = simulate_cap(truth(), BALL_MM, 5000, 0.03, 0.005, seed);
        let fit = fit_sphere(&pts, &params(None, seed)).unwrap();
        let err = (fit.center - truth()).norm();
        assert!(err < 0.004, "seed {seed}: center off by {err} mm");
        assert!((fit.radius_mm - BALL_MM).abs() < 0.0015, "seed {seed}: radius {}", fit.radius_mm);
        // Residual = ray noise × cos(incidence): 0.03 / √3 ≈ 0.017 mm over the cap.
        assert!(fit.rms_mm > 0.010 && fit.rms_mm < 0.020, "seed {seed}: rms {}", fit.rms_mm);
        assert_eq!(fit.inliers + fit.outliers, 5000);
        assert_eq!(fit.non_finite, 0);
        // The count is of the points outside the band about the fitted sphere; every injected
        // outlier off the true surface (by ≥ 0.5 mm, or a box point) is among them, and the
        // 0.05 mm band also drops the noise tail of the cap center (about 2 % of the points).
        let off = |p: &[f32; 3], c: Pt3, r: f64| ((to_point(p) - c).norm() - r).abs();
        let outside = pts.iter().filter(|p| off(p, fit.center, fit.radius_mm) > fit.inlier_band_mm).count();
        // (± a point or two at the band edge: the set was chosen before the last LM step.)
        assert!(fit.outliers.abs_diff(outside) <= 3, "seed {seed}: {} vs {outside}", fit.outliers);
        let injected: Vec<_> = pts.iter().filter(|p| off(p, truth(), BALL_MM) > 0.3).collect();
        assert!(injected.len() >= outliers_injected - 1 && injected.len() <= outliers_injected, "seed {seed}");
        assert!(injected.iter().all(|p| off(p, fit.center, fit.radius_mm) > fit.inlier_band_mm), "seed {seed}");
        assert!(fit.outliers < outliers_injected + 150, "seed {seed}: {fit:?}");
        // The whole visible cap of a 19.05 mm ball at 400 mm: 2·acos(19.05 / 400.6) = 174.5°.
        assert!(fit.cap_angle_deg > 172.0 && fit.cap_angle_deg < 175.0, "seed {seed}: cap {}", fit.cap_angle_deg);
    }
}

#[test]
fn known_radius_fit_is_accurate_for_both_ball_sizes() {
    for radius in [BALL_MM, 12.7] {
        for seed in 1..=6 {
            let pts = simulate_cap(truth(), radius, 5000, 0.03, 0.005, 100 + seed);
            let fit = fit_sphere(&pts, &params(Some(radius), seed)).unwrap();
            let err = (fit.center - truth()).norm();
            // σ(z) ≈ 0.5 µm with the radius known.
            assert!(err < 0.002, "r {radius} seed {seed}: center off by {err} mm");
            assert_eq!(fit.radius_mm, radius);
        }
    }
}

#[test]
fn small_ball_free_fit_is_accurate() {
    for seed in 1..=4 {
        let pts = simulate_cap(truth(), 12.7, 5000, 0.03, 0.005, 200 + seed);
        let fit = fit_sphere(&pts, &params(None, seed)).unwrap();
        let err = (fit.center - truth()).norm();
        assert!(err < 0.004, "seed {seed}: center off by {err} mm");
        assert!((fit.radius_mm - 12.7).abs() < 0.0015, "seed {seed}: radius {}", fit.radius_mm);
    }
}

#[test]
fn thirty_percent_outliers_are_rejected() {
    for seed in 1..=3 {
        let pts = simulate_cap(truth(), BALL_MM, 5000, 0.03, 0.3, seed);
        let fit = fit_sphere(&pts, &params(None, seed)).unwrap();
        let err = (fit.center - truth()).norm();
        assert!(err < 0.005, "seed {seed}: center off by {err} mm");
        assert!(fit.outliers >= 1500 && fit.outliers < 1500 + 150, "seed {seed}: {} outliers", fit.outliers);
    }
}

#[test]
fn ball_in_front_of_a_plate_is_found_without_a_band() {
    // 3 000 points on the ball, ~5 600 on a plate 25 mm behind its center: 65 % structured
    // outliers, beyond what a median (LMedS) score tolerates.
    let mut pts = simulate_cap(truth(), BALL_MM, 3000, 0.03, 0.0, 17);
    let mut rng = Rng::new(18);
    let mut plate = 0;
    for _ in 0..6000 {
        let (x, y) = (rng.range(-60.0, 80.0), rng.range(-90.0, 50.0));
        if (x - truth().x).hypot(y - truth().y) > BALL_MM {
            pts.push([x as f32, y as f32, (425.0 + 0.03 * rng.gaussian()) as f32]);
            plate += 1;
        }
    }
    for radius in [None, Some(BALL_MM)] {
        let fit = fit_sphere(&pts, &params(radius, 3)).unwrap();
        assert!((fit.center - truth()).norm() < 0.005, "radius {radius:?}: {fit:?}");
        assert!(fit.outliers >= plate && fit.outliers < plate + 100, "radius {radius:?}: {fit:?}");
    }
}

#[test]
fn reported_center_uncertainty_matches_the_scatter_over_seeds() {
    // A 60° cap with a free radius: σ along the view axis ≈ 11 µm, across it ≈ 1.6 µm.
    let n = 30;
    let (mut sq, mut predicted) = (Vec3::zeros(), Vec3::zeros());
    for seed in 0..n {
        let pts = simulate_cap_limited(truth(), BALL_MM, 5000, 0.03, 0.005, 60.0, 300 + seed);
        let fit = fit_sphere(&pts, &small_caps(None, seed)).unwrap();
        sq += (fit.center - truth()).map(|v| v * v);
        predicted += fit.center_std_mm;
    }
    let scatter = (sq / n as f64).map(f64::sqrt);
    let predicted = predicted / n as f64;
    assert!(predicted.z > 0.005 && predicted.z < 0.02, "{predicted}");
    for axis in 0..3 {
        let ratio = scatter[axis] / predicted[axis];
        assert!(ratio > 0.7 && ratio < 1.4, "axis {axis}: scatter {scatter} vs predicted {predicted}");
    }
}

#[test]
fn explicit_inlier_band_is_used_and_accurate() {
    let pts = simulate_cap(truth(), BALL_MM, 5000, 0.03, 0.01, 9);
    let fit = fit_sphere(&pts, &SphereFitParams { inlier_mm: Some(0.12), ..Default::default() }).unwrap();
    assert_eq!(fit.inlier_band_mm, 0.12);
    assert!((fit.center - truth()).norm() < 0.004, "{fit:?}");
    // 0.12 mm is 4 σ of the noisiest points: only the 50 injected outliers (and the odd box
    // outlier that lands on the shell) are out.
    assert!(fit.outliers >= 48 && fit.outliers <= 52, "{fit:?}");
}

#[test]
fn same_seed_gives_the_identical_fit_and_other_seeds_agree() {
    let pts = simulate_cap(truth(), BALL_MM, 5000, 0.03, 0.005, 3);
    assert_eq!(pts, simulate_cap(truth(), BALL_MM, 5000, 0.03, 0.005, 3));
    assert_ne!(pts, simulate_cap(truth(), BALL_MM, 5000, 0.03, 0.005, 4));
    let a = fit_sphere(&pts, &params(None, 7)).unwrap();
    let b = fit_sphere(&pts, &params(None, 7)).unwrap();
    assert_eq!(a, b);
    // Other RANSAC seeds reach the same optimum, up to a few points at the band edge (≤ 0.4 µm
    // seen; the statistical σ is ~1 µm).
    for seed in 8..12 {
        let c = fit_sphere(&pts, &params(None, seed)).unwrap();
        assert!((a.center - c.center).norm() < 5e-4 && (a.radius_mm - c.radius_mm).abs() < 5e-4, "{a:?} vs {c:?}");
    }
}

#[test]
fn fifteen_degree_cap_is_refused_for_its_cap_angle() {
    let pts = simulate_cap_limited(truth(), BALL_MM, 5000, 0.03, 0.005, 15.0, 5);
    for radius in [None, Some(BALL_MM)] {
        match fit_sphere(&pts, &params(radius, 1)) {
            Err(e @ SphereFitError::CapTooSmall { cap_angle_deg, min_deg }) => {
                assert!(cap_angle_deg > 13.0 && cap_angle_deg < 16.0, "{cap_angle_deg}");
                // A fitted radius needs a larger cap than a known one.
                let want = if radius.is_some() { 30.0 } else { 60.0 };
                assert_eq!(min_deg, want);
                let msg = e.to_string();
                assert!(msg.contains(&format!("{want:.1}°")) && msg.contains(&format!("{cap_angle_deg:.1}°")), "{msg}");
            }
            other => panic!("radius {radius:?}: {other:?}"),
        }
    }
}

#[test]
fn forty_degree_cap_is_accurate_with_a_known_radius() {
    // With the radius known a 40° cap still fixes the center to a few µm (σ ≈ 2.5 µm across
    // the view axis, 0.4 µm along it); free, the view-axis σ is ≈ 25 µm.
    let pts = simulate_cap_limited(truth(), BALL_MM, 5000, 0.03, 0.005, 40.0, 6);
    let fit = fit_sphere(&pts, &params(Some(BALL_MM), 1)).unwrap();
    assert!((fit.center - truth()).norm() < 0.01, "{fit:?}");
    assert!(fit.cap_angle_deg > 38.0 && fit.cap_angle_deg < 41.0, "{fit:?}");
    assert!(matches!(fit_sphere(&pts, &params(None, 1)), Err(SphereFitError::CapTooSmall { .. })));
    let free = fit_sphere(&pts, &small_caps(None, 1)).unwrap();
    assert!(free.center_std_mm.z > 10.0 * fit.center_std_mm.z, "{free:?} vs {fit:?}");
    assert!(free.center_std_mm.z > 0.015 && free.center_std_mm.z < 0.04, "{free:?}");
}

#[test]
fn noisy_plane_is_refused_as_a_tiny_cap() {
    // A flat patch is a huge sphere (radius ~ 30 m) seen over a fraction of a degree.
    let mut rng = Rng::new(11);
    let pts: Vec<[f32; 3]> = (0..5000)
        .map(|_| [rng.range(-20.0, 20.0) as f32, rng.range(-20.0, 20.0) as f32, (400.0 + 0.03 * rng.gaussian()) as f32])
        .collect();
    for radius in [None, Some(BALL_MM)] {
        match fit_sphere(&pts, &params(radius, 1)) {
            Err(SphereFitError::CapTooSmall { cap_angle_deg, .. }) => assert!(cap_angle_deg < 1.0, "{cap_angle_deg}"),
            other => panic!("radius {radius:?}: {other:?}"),
        }
    }
}

#[test]
fn exact_plane_is_refused_as_coplanar() {
    let pts: Vec<[f32; 3]> = (0..400).map(|i| [(i % 20) as f32, (i / 20) as f32, 400.0]).collect();
    match fit_sphere(&pts, &SphereFitParams::default()) {
        Err(SphereFitError::Coplanar { thickness_ratio, limit }) => assert!(thickness_ratio < limit),
        other => panic!("{other:?}"),
    }
}

#[test]
fn uniform_noise_is_refused() {
    let mut rng = Rng::new(12);
    let mut v = || rng.range(-50.0, 50.0);
    let pts: Vec<[f32; 3]> = (0..5000).map(|_| [v() as f32, v() as f32, (400.0 + v()) as f32]).collect();
    let res = fit_sphere(&pts, &SphereFitParams::default());
    assert!(matches!(res, Err(SphereFitError::RmsTooHigh { .. } | SphereFitError::TooFewInliers { .. })), "{res:?}");
    // With a tight band hardly any random point lies on a sphere.
    let tight = SphereFitParams { inlier_mm: Some(0.05), ..Default::default() };
    match fit_sphere(&pts, &tight) {
        Err(e @ SphereFitError::TooFewInliers { inliers, need: 30, band_mm }) => {
            assert!(inliers < 30 && band_mm == 0.05);
            assert!(e.to_string().contains(&format!("only {inliers} points")), "{e}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn too_few_points_are_refused_with_the_counts() {
    let pts = simulate_cap(truth(), BALL_MM, 12, 0.03, 0.0, 1);
    match fit_sphere(&pts, &SphereFitParams::default()) {
        Err(e @ SphereFitError::TooFewPoints { got: 12, need: 30 }) => {
            let msg = e.to_string();
            assert!(msg.contains("only 12") && msg.contains("at least 30"), "{msg}");
        }
        other => panic!("{other:?}"),
    }
    assert!(matches!(fit_sphere(&[], &SphereFitParams::default()), Err(SphereFitError::TooFewPoints { got: 0, .. })));
}

#[test]
fn non_finite_points_are_dropped() {
    let clean = simulate_cap(truth(), BALL_MM, 3000, 0.03, 0.005, 13);
    let mut dirty = Vec::new();
    for (i, p) in clean.iter().enumerate() {
        if i % 100 == 0 {
            dirty.push([f32::NAN, 0.0, 400.0]);
            dirty.push([1.0, f32::INFINITY, 400.0]);
        }
        dirty.push(*p);
    }
    let a = fit_sphere(&clean, &params(None, 2)).unwrap();
    let b = fit_sphere(&dirty, &params(None, 2)).unwrap();
    assert_eq!(b.non_finite, 60);
    assert_eq!(SphereFit { non_finite: 0, ..b }, a);
    let only_nan = vec![[f32::NAN; 3]; 100];
    assert!(matches!(
        fit_sphere(&only_nan, &SphereFitParams::default()),
        Err(SphereFitError::TooFewPoints { got: 0, .. })
    ));
}

#[test]
fn wrong_known_radius_is_refused() {
    // A 1.5" ball measured with the 1" radius set.
    let pts = simulate_cap(truth(), BALL_MM, 5000, 0.03, 0.005, 14);
    let res = fit_sphere(&pts, &params(Some(12.7), 1));
    match res {
        Err(SphereFitError::RadiusMismatch { known_mm, fitted_mm, .. }) => {
            assert_eq!(known_mm, 12.7);
            assert!((fitted_mm - BALL_MM).abs() < 0.1, "{fitted_mm}");
        }
        other => panic!("{other:?}"),
    }
}

#[test]
fn high_noise_is_refused_for_its_rms() {
    let pts = simulate_cap(truth(), BALL_MM, 5000, 0.6, 0.0, 15);
    match fit_sphere(&pts, &SphereFitParams::default()) {
        Err(SphereFitError::RmsTooHigh { rms_mm, max_mm }) => assert!(rms_mm > max_mm && max_mm == 0.2, "{rms_mm}"),
        other => panic!("{other:?}"),
    }
}
