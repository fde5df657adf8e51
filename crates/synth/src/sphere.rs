//! Simulated scans of a tracker ball: the cap a scanner at the origin sees, with range noise
//! along each ray and outliers (for the sphere-fit tests and benches).

use grindvis_core::math::{to_f32, Pt3, Vec3};
use grindvis_core::rng::Rng;

/// Simulates a scan of a sphere: the whole cap visible from a scanner at the origin.
///
/// See [`simulate_cap_limited`]; this is it with no cap limit (a ball at 400 mm shows
/// ≈ 175° of itself).
pub fn simulate_cap(
    center: Pt3,
    radius_mm: f64,
    points: usize,
    noise_mm: f64,
    outlier_fraction: f64,
    seed: u64,
) -> Vec<[f32; 3]> {
    simulate_cap_limited(center, radius_mm, points, noise_mm, outlier_fraction, 360.0, seed)
}

/// Simulates a scan of a sphere seen from a scanner at the origin (deterministic per seed).
///
/// Samples `points` points uniformly by area on the visible cap — the part of the sphere
/// facing the origin, further limited to a cap of full opening angle `max_cap_angle_deg`
/// about the center-to-scanner direction — adds Gaussian range noise of `noise_mm` (σ, mm)
/// along each viewing ray, then replaces `round(outlier_fraction · points)` points by
/// outliers: half uniform in a box of ±2 radii around the center, half pushed 0.5–3 mm off
/// the surface along its normal. Returns an empty cloud if the origin is inside the sphere.
pub fn simulate_cap_limited(
    center: Pt3,
    radius_mm: f64,
    points: usize,
    noise_mm: f64,
    outlier_fraction: f64,
    max_cap_angle_deg: f64,
    seed: u64,
) -> Vec<[f32; 3]> {
    let distance = center.coords.norm();
    if !(radius_mm > 0.0 && distance > radius_mm) {
        return Vec::new();
    }
    let axis = -center.coords / distance;
    let helper = if axis.x.abs() < 0.9 { Vec3::x() } else { Vec3::y() };
    let e1 = axis.cross(&helper).normalize();
    let e2 = axis.cross(&e1);
    // Visible from the origin: (p − c)·(o − c) > r², i.e. cos θ > r / d.
    let half = (max_cap_angle_deg.clamp(0.0, 360.0) / 2.0).to_radians();
    let cos_min = (radius_mm / distance).max(half.cos());
    let mut rng = Rng::new(seed);
    let mut cloud: Vec<Pt3> = (0..points)
        .map(|_| {
            let cos_t = rng.range(cos_min, 1.0);
            let sin_t = (1.0 - cos_t * cos_t).max(0.0).sqrt();
            let phi = rng.range(0.0, std::f64::consts::TAU);
            let surface = center + (axis * cos_t + (e1 * phi.cos() + e2 * phi.sin()) * sin_t) * radius_mm;
            surface + surface.coords.normalize() * (noise_mm * rng.gaussian())
        })
        .collect();
    let outliers = ((points as f64) * outlier_fraction.clamp(0.0, 1.0)).round() as usize;
    let mut order: Vec<usize> = (0..points).collect();
    for k in 0..outliers {
        order.swap(k, k + rng.below(points - k));
    }
    for (k, &i) in order[..outliers].iter().enumerate() {
        cloud[i] = if k % 2 == 0 {
            let mut v = || rng.range(-2.0 * radius_mm, 2.0 * radius_mm);
            center + Vec3::new(v(), v(), v())
        } else {
            let sign = if rng.uniform() < 0.5 { -1.0 } else { 1.0 };
            let normal = (cloud[i] - center).normalize();
            cloud[i] + normal * (sign * rng.range(0.5, 3.0))
        };
    }
    cloud.iter().map(to_f32).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn simulated_cap_has_the_requested_geometry() {
        let c = Pt3::new(10.0, -20.0, 400.0);
        let pts = simulate_cap_limited(c, 19.05, 2000, 0.0, 0.0, 40.0, 11);
        assert_eq!(pts.len(), 2000);
        let toward = (-c.coords).normalize();
        for p in &pts {
            let d = grindvis_core::math::to_point(p) - c;
            assert!((d.norm() - 19.05).abs() < 1e-3);
            assert!(d.normalize().dot(&toward) >= 20f64.to_radians().cos() - 1e-6);
        }
        let full = simulate_cap(c, 19.05, 2000, 0.0, 0.0, 11);
        let cos_visible = 19.05 / c.coords.norm();
        assert!(full
            .iter()
            .all(|p| (grindvis_core::math::to_point(p) - c).normalize().dot(&toward) >= cos_visible - 1e-6));
        assert!(simulate_cap(Pt3::new(0.0, 0.0, 5.0), 19.05, 100, 0.0, 0.0, 1).is_empty());
    }
}
