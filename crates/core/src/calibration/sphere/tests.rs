//! Tests of `sphere.rs`.

use super::*;
use crate::math::to_f32;

fn on_sphere(c: Vec3, r: f64, n: usize, max_theta_deg: f64, seed: u64) -> Vec<Vec3> {
    let mut rng = Rng::new(seed);
    let cos_min = max_theta_deg.to_radians().cos();
    (0..n)
        .map(|_| {
            let cos_t = rng.range(cos_min, 1.0);
            let sin_t = (1.0 - cos_t * cos_t).sqrt();
            let phi = rng.range(0.0, std::f64::consts::TAU);
            c + Vec3::new(sin_t * phi.cos(), sin_t * phi.sin(), -cos_t) * r
        })
        .collect()
}

#[test]
fn four_point_sample_is_the_sphere_through_them() {
    let c = Vec3::new(1.0, -2.0, 3.0);
    let pts = on_sphere(c, 7.5, 4, 90.0, 1);
    let mut out = [Ball { c: Vec3::zeros(), r: 0.0 }; 2];
    let mut rng = Rng::new(3);
    assert_eq!(minimal_sample(&pts, &mut rng, None, &mut out), 1);
    assert!((out[0].c - c).norm() < 1e-9, "{:?}", out[0]);
    assert!((out[0].r - 7.5).abs() < 1e-9);
}

#[test]
fn three_point_sample_gives_both_spheres_of_the_known_radius() {
    let c = Vec3::new(1.0, -2.0, 3.0);
    let pts = on_sphere(c, 7.5, 3, 60.0, 2);
    let mut out = [Ball { c: Vec3::zeros(), r: 0.0 }; 2];
    let mut rng = Rng::new(3);
    assert_eq!(minimal_sample(&pts, &mut rng, Some(7.5), &mut out), 2);
    let best = out.iter().map(|b| (b.c - c).norm()).fold(f64::INFINITY, f64::min);
    assert!(best < 1e-9, "{out:?}");
    for b in &out {
        for p in &pts {
            assert!(b.residual(p).abs() < 1e-9);
        }
    }
    // Three points farther apart than the radius allows: no sphere.
    assert_eq!(minimal_sample(&pts, &mut rng, Some(1.0), &mut out), 0);
}

#[test]
fn coplanar_four_points_give_no_sphere() {
    let pts = [Vec3::new(0.0, 0.0, 0.0), Vec3::new(1.0, 0.0, 0.0), Vec3::new(0.0, 1.0, 0.0), Vec3::new(1.0, 1.0, 0.0)];
    let mut out = [Ball { c: Vec3::zeros(), r: 0.0 }; 2];
    let mut rng = Rng::new(5);
    for _ in 0..20 {
        let k = minimal_sample(&pts, &mut rng, None, &mut out);
        assert!(k == 0 || !out[0].r.is_finite() || out[0].r > 1e6, "{:?}", out[0]);
    }
}

#[test]
fn algebraic_fit_is_exact_on_a_noise_free_cap() {
    let c = Vec3::new(5.0, 4.0, 30.0);
    let pts = on_sphere(c, 12.7, 200, 40.0, 4);
    let b = algebraic(&pts).unwrap();
    assert!((b.c - c).norm() < 1e-8 && (b.r - 12.7).abs() < 1e-8, "{b:?}");
}

#[test]
fn levenberg_marquardt_converges_from_a_poor_start() {
    let c = Vec3::new(0.0, 0.0, 20.0);
    let pts = on_sphere(c, 19.05, 500, 60.0, 5);
    let free = refine(&pts, Ball { c: c + Vec3::new(1.0, -1.5, 3.0), r: 15.0 }, false);
    assert!((free.c - c).norm() < 1e-8 && (free.r - 19.05).abs() < 1e-8, "{free:?}");
    let fixed = refine(&pts, Ball { c: c + Vec3::new(1.0, -1.5, 3.0), r: 19.05 }, true);
    assert!((fixed.c - c).norm() < 1e-8 && fixed.r == 19.05, "{fixed:?}");
}

#[test]
fn with_radius_keeps_the_cap_apex() {
    let c = Vec3::new(0.0, 0.0, 20.0);
    let pts = on_sphere(c, 10.0, 300, 30.0, 6);
    // The same cap seen as a 12 mm sphere: its apex is the true one, so sliding it to 10 mm
    // lands near the true center.
    let apex = c + Vec3::new(0.0, 0.0, -10.0);
    let wrong = Ball { c: apex + Vec3::new(0.0, 0.0, 12.0), r: 12.0 };
    // (The sampled cap's mean direction tilts by a few mrad, hence the tolerance; the
    // unslid center is 2 mm off.)
    let b = with_radius(&pts, wrong, 10.0);
    assert!((b.c - c).norm() < 0.02, "{b:?}");
}

#[test]
fn cap_angle_of_a_hemisphere_and_a_small_cap() {
    let ball = Ball { c: Vec3::zeros(), r: 10.0 };
    let mut buf = Vec::new();
    let hemi = on_sphere(ball.c, ball.r, 20_000, 90.0, 7);
    let a = cap_opening_deg(&hemi, &ball, &mut buf);
    // 99 % of a hemisphere's area lies within acos(0.01) = 89.43° of its pole.
    assert!((a - 178.85).abs() < 0.3, "{a}");
    let small = on_sphere(ball.c, ball.r, 5_000, 10.0, 8);
    let a = cap_opening_deg(&small, &ball, &mut buf);
    assert!((a - 19.9).abs() < 0.2, "{a}");
}

#[test]
fn robust_sigma_of_gaussian_residuals() {
    let ball = Ball { c: Vec3::zeros(), r: 10.0 };
    let mut rng = Rng::new(9);
    let pts: Vec<Vec3> = (0..20_000)
        .map(|_| {
            let u = rng.unit_vector();
            Vec3::new(u[0], u[1], u[2]) * (10.0 + 0.05 * rng.gaussian())
        })
        .collect();
    let s = robust_sigma(&pts, &ball, &mut Vec::new());
    assert!((s - 0.05).abs() < 0.002, "{s}");
}

#[test]
fn thickness_ratio_tells_planes_from_caps() {
    let plane: Vec<Vec3> = (0..100).map(|i| Vec3::new((i % 10) as f64, (i / 10) as f64, 0.0)).collect();
    let mean = plane.iter().sum::<Vec3>() / 100.0;
    let plane: Vec<Vec3> = plane.iter().map(|p| p - mean).collect();
    assert!(thickness_ratio(&plane) < 1e-12);
    let cap = on_sphere(Vec3::zeros(), 19.05, 1000, 15.0, 10);
    let mean = cap.iter().sum::<Vec3>() / 1000.0;
    let cap: Vec<Vec3> = cap.iter().map(|p| p - mean).collect();
    assert!(thickness_ratio(&cap) > 1e-2);
}

#[test]
fn parameters_are_validated() {
    let pts: Vec<[f32; 3]> =
        on_sphere(Vec3::new(0.0, 0.0, 400.0), 19.05, 500, 80.0, 1).iter().map(|p| to_f32(&Pt3::from(*p))).collect();
    let cases: [(SphereFitParams, &str); 6] = [
        (SphereFitParams { radius_mm: Some(-1.0), ..Default::default() }, "radius_mm"),
        (SphereFitParams { inlier_mm: Some(f64::NAN), ..Default::default() }, "inlier_mm"),
        (SphereFitParams { iterations: 0, ..Default::default() }, "iterations"),
        (SphereFitParams { min_points: 3, ..Default::default() }, "min_points"),
        (SphereFitParams { min_cap_angle_deg: -5.0, ..Default::default() }, "min_cap_angle_deg"),
        (SphereFitParams { max_rms_mm: 0.0, ..Default::default() }, "max_rms_mm"),
    ];
    for (params, name) in cases {
        match fit_sphere(&pts, &params) {
            Err(SphereFitError::BadParameter { field, .. }) => assert_eq!(field, name),
            other => panic!("{name}: {other:?}"),
        }
    }
}
