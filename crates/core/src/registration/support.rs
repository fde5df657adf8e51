//! The support plane: the table (or a fixture plate) the part lies on, found in the scan
//! before registration so that it neither drives the coarse stage nor dilutes the fitness.
//!
//! A plane of the scan is taken for a support only when no face of the sample could be it:
//! its patch is wider than the sample's diameter (a face of the sample can never be wider
//! than the sample), it faces the scanner, and next to nothing of the scan lies behind it.
//! A plate's own top face is never taken. A plane that passes every test but the width — a
//! table cropped to the part's size by the field of view, or a face of the part with nothing
//! behind it (an angle block's base behind its leg) — is reported as doubtful and left in the
//! scan: registration weighs both readings ([`super::register`]).

use crate::cloud::plane::{largest_plane, widest_in_plane, Plane};

/// Planes examined at most (the support need not be the largest plane of the scan: a large
/// face of the part can hold more points).
const PLANES_EXAMINED: usize = 3;

/// Least share of the scan a plane must hold to be examined.
const MIN_SHARE: f64 = 0.05;

/// A support patch must be this much wider than the sample's diameter: the margin covers the
/// noise at the patch's rim and the sample's diameter bound.
const WIDER_THAN_SAMPLE: f64 = 1.1;

/// Most of the scan's points (beyond the plane's own) that may lie behind a support plane:
/// the part stands in front of its table; only outliers and multipath returns lie behind.
const MAX_BEHIND: f64 = 0.1;

/// Trim (each end) of the patch's width, so a few stray points do not widen it.
const WIDTH_TRIM: f64 = 0.002;

/// Points of a patch its width is measured on, at most.
const WIDTH_POINTS: usize = 20_000;

/// The support planes of a scan and which points lie on them.
#[derive(Debug, Clone, Default)]
pub struct Support {
    /// The planes, normals toward the viewpoint.
    pub planes: Vec<Plane>,
    /// Per point of the searched cloud: on a support plane.
    pub on_support: Vec<bool>,
    /// The largest plane examined that faces the scanner with next to nothing behind it but
    /// is not wider than the sample: a table the view crops to the part's size, or a face of
    /// the part (an angle block's base behind its leg). Not taken out; registration decides
    /// ([`super::register`]).
    pub doubtful: Option<Plane>,
}

impl Support {
    /// Points on a support plane.
    pub fn count(&self) -> usize {
        self.on_support.iter().filter(|&&s| s).count()
    }
}

/// Finds the support planes of `points` (scan frame, mm; the fine level) for a sample of
/// diameter `sample_diameter_mm`, seen from `viewpoint`: inliers within `threshold_mm`.
/// Deterministic for a given `seed`.
pub fn find_support(
    points: &[[f32; 3]],
    sample_diameter_mm: f64,
    viewpoint: [f64; 3],
    threshold_mm: f64,
    seed: u64,
) -> Support {
    let mut support = Support { planes: Vec::new(), on_support: vec![false; points.len()], doubtful: None };
    let positive = |x: f64| x > 0.0 && x.is_finite();
    if points.is_empty() || !positive(sample_diameter_mm) || !positive(threshold_mm) {
        return support;
    }
    let mut usable = vec![true; points.len()];
    for attempt in 0..PLANES_EXAMINED {
        let Some(plane) = largest_plane(points, &usable, threshold_mm, seed.wrapping_add(attempt as u64)) else {
            break;
        };
        let plane = plane.facing(viewpoint);
        let inliers: Vec<usize> =
            (0..points.len()).filter(|&i| usable[i] && plane.distance(&points[i]).abs() <= threshold_mm).collect();
        if (inliers.len() as f64) < MIN_SHARE * points.len() as f64 {
            break;
        }
        let stride = inliers.len().div_ceil(WIDTH_POINTS).max(1);
        let patch: Vec<[f32; 3]> = inliers.iter().step_by(stride).map(|&i| points[i]).collect();
        let wide = widest_in_plane(&patch, plane.normal, 24, WIDTH_TRIM) > WIDER_THAN_SAMPLE * sample_diameter_mm;
        let rest = points.len() - inliers.len();
        let behind = points.iter().filter(|p| plane.distance(p) < -3.0 * threshold_mm).count();
        let in_front = rest > 0 && (behind as f64) <= MAX_BEHIND * rest as f64;
        for &i in &inliers {
            usable[i] = false;
            if wide && in_front {
                support.on_support[i] = true;
            }
        }
        if wide && in_front {
            support.planes.push(plane);
        } else if in_front && support.doubtful.is_none() {
            support.doubtful = Some(plane);
        }
    }
    support
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A 60 × 40 × 20 mm box's top and one side, 400 mm in front of the origin, on a table
    /// `w` × `h` mm behind it (z = 420).
    fn scene(w: f64, h: f64) -> (Vec<[f32; 3]>, usize) {
        let mut rng = Rng::new(5);
        let mut pts = Vec::new();
        let mut x = -w / 2.0;
        while x <= w / 2.0 {
            let mut y = -h / 2.0;
            while y <= h / 2.0 {
                if !(x.abs() < 30.0 && y.abs() < 20.0) {
                    pts.push([x as f32, y as f32, (420.0 + 0.02 * rng.gaussian()) as f32]);
                }
                y += 0.5;
            }
            x += 0.5;
        }
        let table = pts.len();
        for i in 0..120 {
            for j in 0..80 {
                pts.push([(-30.0 + 0.5 * i as f64) as f32, (-20.0 + 0.5 * j as f64) as f32, 400.0]);
            }
        }
        for i in 0..120 {
            for k in 0..40 {
                pts.push([(-30.0 + 0.5 * i as f64) as f32, -20.0, (400.0 + 0.5 * k as f64) as f32]);
            }
        }
        (pts, table)
    }

    #[test]
    fn a_table_wider_than_the_part_is_found_and_only_it() {
        let (pts, table) = scene(160.0, 160.0);
        let diameter = (60f64.powi(2) + 40f64.powi(2) + 20f64.powi(2)).sqrt();
        let s = find_support(&pts, diameter, [0.0; 3], 0.3, 1);
        assert_eq!(s.planes.len(), 1);
        assert!(s.planes[0].normal[2] < -0.999, "normal toward the scanner: {:?}", s.planes[0].normal);
        assert_eq!(s.on_support[..table].iter().filter(|&&x| x).count(), table, "every table point");
        assert_eq!(s.on_support[table..].iter().filter(|&&x| x).count(), 0, "no point of the part");
        assert_eq!(s.count(), table);
    }

    #[test]
    fn a_face_of_the_part_or_a_cropped_table_is_never_support() {
        // The table cropped to 66 × 46 mm (diagonal 80.5) is narrower than 1.1 × the box's
        // diameter (75 mm).
        let (pts, _) = scene(66.0, 46.0);
        let diameter = (60f64.powi(2) + 40f64.powi(2) + 20f64.powi(2)).sqrt();
        let cropped = find_support(&pts, diameter, [0.0; 3], 0.3, 1);
        assert!(cropped.planes.is_empty());
        assert_eq!(cropped.count(), 0);
        // The whole table, for a part whose diameter it does not exceed, is doubtful: it
        // faces the scanner with nothing behind it, and is not taken out.
        let (whole, _) = scene(160.0, 160.0);
        let narrow = find_support(&whole, 300.0, [0.0; 3], 0.3, 1);
        assert!(narrow.planes.is_empty());
        assert_eq!(narrow.count(), 0);
        let doubtful = narrow.doubtful.expect("the table is doubtful");
        assert!(doubtful.normal[2] < -0.999 && doubtful.distance(&[0.0, 0.0, 420.0]).abs() < 0.05, "{doubtful:?}");
        // The top face alone, of a part whose diameter it cannot exceed.
        let top: Vec<[f32; 3]> = (0..9600).map(|k| [(k % 120) as f32 * 0.5, (k / 120) as f32 * 0.5, 400.0]).collect();
        assert!(find_support(&top, 72.2, [0.0; 3], 0.3, 1).planes.is_empty());
        // A wide plane with most of the scan behind it is a wall in front, not a support.
        let (mut pts, table) = scene(160.0, 160.0);
        for p in &mut pts[table..] {
            p[2] = 840.0 - p[2];
        }
        let wall = find_support(&pts, diameter, [0.0; 3], 0.3, 1);
        assert!(wall.planes.is_empty());
        // Not the wall (the scan lies behind it): the box's far face, all in front of it.
        let doubtful = wall.doubtful.expect("the box's far face is doubtful");
        assert!(doubtful.distance(&[0.0, 0.0, 440.0]).abs() < 0.05, "{doubtful:?}");
    }
}
