//! Planes in a point cloud: a seeded RANSAC for the largest one, its least-squares refit, and
//! the robust width of a point set along a direction (how large a planar patch is).

use crate::rng::Rng;

/// The plane `normal · p = offset` (unit `normal`, mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    /// Unit normal.
    pub normal: [f64; 3],
    /// Signed distance (mm) of the plane from the origin along `normal`.
    pub offset: f64,
}

impl Plane {
    /// Signed distance (mm) of `p` from the plane, positive on the side `normal` points to.
    #[inline]
    pub fn distance(&self, p: &[f32; 3]) -> f64 {
        let n = self.normal;
        n[0] * f64::from(p[0]) + n[1] * f64::from(p[1]) + n[2] * f64::from(p[2]) - self.offset
    }

    /// The same plane with its normal turned to face `viewpoint` (scan frame, mm).
    pub fn facing(self, viewpoint: [f64; 3]) -> Self {
        let n = self.normal;
        let side = n[0] * viewpoint[0] + n[1] * viewpoint[1] + n[2] * viewpoint[2] - self.offset;
        if side >= 0.0 {
            self
        } else {
            Self { normal: [-n[0], -n[1], -n[2]], offset: -self.offset }
        }
    }
}

/// The least-squares plane of `points` (the PCA plane through their centroid, as the normals
/// use), or `None` for fewer than 3 points.
pub fn fit_plane<'a>(points: impl Iterator<Item = &'a [f32; 3]> + Clone) -> Option<Plane> {
    let (normal, _) = super::normals::fit_plane(points.clone())?;
    let (sum, n) =
        points.fold((nalgebra::Vector3::<f64>::zeros(), 0usize), |(s, n), p| (s + crate::math::to_vec(p), n + 1));
    let mean = sum / n.max(1) as f64;
    Some(Plane { normal: [normal.x, normal.y, normal.z], offset: normal.dot(&mean) })
}

/// The plane through three points, or `None` when they are (nearly) collinear.
fn plane_through(a: &[f32; 3], b: &[f32; 3], c: &[f32; 3]) -> Option<Plane> {
    let (a, b, c) = (crate::math::to_vec(a), crate::math::to_vec(b), crate::math::to_vec(c));
    let n = (b - a).cross(&(c - a));
    let len = n.norm();
    let span = (b - a).norm().max((c - a).norm());
    if len.is_nan() || len <= 1e-3 * span * span {
        return None;
    }
    let n = n / len;
    Some(Plane { normal: [n.x, n.y, n.z], offset: n.dot(&a) })
}

/// Sample of `points` the plane search scores hypotheses on.
const SEARCH_POINTS: usize = 6000;

/// Hypotheses drawn by [`largest_plane`] at most: with 3 points per draw, a plane holding 15 %
/// of the points is hit by at least one all-inlier draw with probability
/// 1 − (1 − 0.15³)^1500 ≈ 0.994. Fewer are drawn once the best plane so far is large enough
/// to have been found with probability 0.999.
const DRAWS: usize = 1500;

/// The plane holding the most of `points` (those with `usable[i]`) within `threshold_mm`:
/// seeded RANSAC over an even sample, then a least-squares refit over its inliers in the
/// sample, twice. `None` when fewer than 3 points are usable or every draw was degenerate.
/// The same `seed` gives the same plane on any machine.
pub fn largest_plane(points: &[[f32; 3]], usable: &[bool], threshold_mm: f64, seed: u64) -> Option<Plane> {
    let pool: Vec<[f32; 3]> = points.iter().zip(usable).filter(|(_, &u)| u).map(|(p, _)| *p).collect();
    if pool.len() < 3 || threshold_mm.is_nan() || threshold_mm <= 0.0 {
        return None;
    }
    let stride = pool.len().div_ceil(SEARCH_POINTS).max(1);
    let sample: Vec<[f32; 3]> = pool.iter().step_by(stride).copied().collect();
    let count = |pl: &Plane| sample.iter().filter(|p| pl.distance(p).abs() <= threshold_mm).count();
    let mut rng = Rng::new(seed);
    let mut best: Option<(usize, Plane)> = None;
    // Draws needed for a 0.999 chance of one all-inlier draw at the best plane's share so
    // far: a table holding half the scan is certain after a few dozen, not DRAWS.
    let needed = |inliers: usize| {
        let w = (inliers as f64 / sample.len() as f64).clamp(1e-6, 1.0 - 1e-9);
        ((1.0f64 - 0.999).ln() / (1.0 - w * w * w).ln()).ceil()
    };
    for draw in 0..DRAWS {
        if best.is_some_and(|(b, _)| draw as f64 >= needed(b)) {
            break;
        }
        let (i, j, k) = (rng.below(sample.len()), rng.below(sample.len()), rng.below(sample.len()));
        let Some(pl) = plane_through(&sample[i], &sample[j], &sample[k]) else { continue };
        let c = count(&pl);
        if best.is_none_or(|(b, _)| c > b) {
            best = Some((c, pl));
        }
    }
    let (_, mut plane) = best?;
    for _ in 0..2 {
        match fit_plane(sample.iter().filter(|p| plane.distance(p).abs() <= threshold_mm)) {
            Some(p) => plane = p,
            None => break,
        }
    }
    Some(plane)
}

/// Width (mm) of `points` along the unit `dir`: the spread between the `trim` and `1 − trim`
/// quantiles of their projections (`trim` 0 for the full extent). 0 when empty.
pub fn width_along(points: &[[f32; 3]], dir: [f64; 3], trim: f64) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let along = |p: &[f32; 3]| dir[0] * f64::from(p[0]) + dir[1] * f64::from(p[1]) + dir[2] * f64::from(p[2]);
    if trim <= 0.0 {
        let (lo, hi) =
            points.iter().map(along).fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), x| (lo.min(x), hi.max(x)));
        return hi - lo;
    }
    let mut proj: Vec<f64> = points.iter().map(along).collect();
    let last = proj.len() - 1;
    let lo_at = ((last as f64) * trim.clamp(0.0, 0.5)).round() as usize;
    let hi_at = last - lo_at;
    let hi = *proj.select_nth_unstable_by(hi_at, f64::total_cmp).1;
    let lo = *proj.select_nth_unstable_by(lo_at, f64::total_cmp).1;
    hi - lo
}

/// The diameter (mm) of `points` from above: the largest width over `directions` directions
/// spread evenly over the half sphere (a Fibonacci lattice), widened by the largest error of a
/// lattice that fine (the width along a direction `γ` off the diameter's is at least
/// `cos γ` of it). A planar patch of these points can never be wider than this.
pub fn diameter_bound(points: &[[f32; 3]], directions: usize) -> f64 {
    let n = directions.max(8);
    let golden = std::f64::consts::PI * (3.0 - 5f64.sqrt());
    let widest = (0..n)
        .map(|i| {
            let z = (i as f64 + 0.5) / n as f64; // half sphere: z in (0, 1)
            let r = (1.0 - z * z).sqrt();
            let a = golden * i as f64;
            width_along(points, [r * a.cos(), r * a.sin(), z], 0.0)
        })
        .fold(0.0, f64::max);
    // Neighbouring lattice directions are about sqrt(2π / n) apart; the diameter lies within
    // half of that from one of them.
    let gap = (2.0 * std::f64::consts::PI / n as f64).sqrt();
    widest / (gap / 2.0).cos().max(0.5)
}

/// The width (mm) of the widest of `directions` directions in the plane with unit normal
/// `normal` (evenly over a half turn), each trimmed by `trim` at both ends: a robust lower
/// bound of the diameter of a planar patch.
pub fn widest_in_plane(points: &[[f32; 3]], normal: [f64; 3], directions: usize, trim: f64) -> f64 {
    let n = nalgebra::Vector3::from(normal);
    let helper = if n.x.abs() < 0.9 { nalgebra::Vector3::x() } else { nalgebra::Vector3::y() };
    let e1 = n.cross(&helper).normalize();
    let e2 = n.cross(&e1);
    (0..directions.max(1))
        .map(|i| {
            let a = std::f64::consts::PI * i as f64 / directions.max(1) as f64;
            let d = e1 * a.cos() + e2 * a.sin();
            width_along(points, [d.x, d.y, d.z], trim)
        })
        .fold(0.0, f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn grid_plane(n: usize, step: f32, z: impl Fn(f32, f32) -> f32) -> Vec<[f32; 3]> {
        (0..n * n).map(|k| ((k % n) as f32 * step, (k / n) as f32 * step)).map(|(x, y)| [x, y, z(x, y)]).collect()
    }

    #[test]
    fn largest_plane_is_found_among_clutter() {
        // A tilted 100 × 100 mm plane (10 000 points) and 4 000 points of a box standing on it.
        let mut pts = grid_plane(100, 1.0, |x, _| 0.2 * x + 5.0);
        let mut rng = Rng::new(3);
        for _ in 0..4000 {
            pts.push([rng.range(20.0, 60.0) as f32, rng.range(20.0, 60.0) as f32, rng.range(30.0, 60.0) as f32]);
        }
        let usable = vec![true; pts.len()];
        let pl = largest_plane(&pts, &usable, 0.2, 7).expect("a plane");
        let expect = nalgebra::Vector3::new(-0.2, 0.0, 1.0).normalize();
        let got = nalgebra::Vector3::from(pl.normal);
        assert!(got.dot(&expect).abs() > 0.99999, "normal {got:?}");
        for p in &pts[..10_000] {
            assert!(pl.distance(p).abs() < 1e-3, "{p:?} off the plane by {}", pl.distance(p));
        }
        // Same seed, same plane; points marked unusable are never searched.
        assert_eq!(largest_plane(&pts, &usable, 0.2, 7), Some(pl));
        let only_box: Vec<bool> = (0..pts.len()).map(|i| i >= 10_000).collect();
        let other = largest_plane(&pts, &only_box, 0.2, 7).expect("some plane in the box cloud");
        assert!(pts[..10_000].iter().filter(|p| other.distance(p).abs() <= 0.2).count() < 2000);
    }

    #[test]
    fn facing_turns_the_normal_to_the_viewpoint() {
        let pl = Plane { normal: [0.0, 0.0, 1.0], offset: 400.0 };
        let f = pl.facing([0.0; 3]);
        assert_eq!(f.normal, [0.0, 0.0, -1.0]);
        assert!(f.distance(&[0.0, 0.0, 390.0]) > 0.0, "the viewpoint's side is positive");
        assert_eq!(f.facing([0.0; 3]), f);
    }

    #[test]
    fn widths_bound_the_diameter() {
        // A disc of radius 50: its bounding-box diagonal is 141, its diameter 100.
        let mut rng = Rng::new(1);
        let disc: Vec<[f32; 3]> = (0..20_000)
            .filter_map(|_| {
                let (x, y) = (rng.range(-50.0, 50.0), rng.range(-50.0, 50.0));
                (x * x + y * y <= 2500.0).then_some([x as f32, y as f32, 0.0])
            })
            .collect();
        let d = diameter_bound(&disc, 128);
        assert!((100.0..103.0).contains(&d), "diameter bound {d}");
        let w = widest_in_plane(&disc, [0.0, 0.0, 1.0], 16, 0.0);
        assert!((99.0..=100.0).contains(&w), "widest in plane {w}");
        assert!(widest_in_plane(&disc, [0.0, 0.0, 1.0], 16, 0.01) < w);
        assert_eq!(width_along(&[], [1.0, 0.0, 0.0], 0.0), 0.0);
        let pl = fit_plane([[0.0, 0.0, 5.0], [1.0, 0.0, 5.0], [0.0, 1.0, 5.0], [1.0, 1.0, 5.0]].iter()).expect("plane");
        assert!(pl.normal[2].abs() > 0.999_999 && (pl.distance(&[3.0, 4.0, 5.0])).abs() < 1e-9);
        assert!(fit_plane([[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]].iter()).is_none(), "two points span no plane");
    }
}
