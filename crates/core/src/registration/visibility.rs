//! Free-space check of a pose: a scanner cannot see through material.
//!
//! With the right pose, every scan point lies on the registered sample's visible surface or
//! in front of it (a bead, a fixture, an outlier). A wrong pose that still explains part of
//! the scan puts much of the rest *behind* the sample's visible surface, where the sample
//! says the scanner's ray was blocked. Fitness and RMSE cannot see this — they only look at
//! the points that fit — so a wrong pose of a flat-faced part can pass them at fitness 0.43.
//!
//! The sample's fine level, moved by the pose, is rendered into a depth map over viewing
//! directions from the scanner (nearest front-facing point per angular bin). A scan point is
//! *behind* when it is farther than the sample surface in its bin and the 8 around it by
//! more than a tolerance; only points whose 9 bins all hold sample surface are judged.

use crate::cloud::FastMap;
use crate::math::{to_point, to_vec, Iso3};

use super::SampleModel;

/// Scan points behind the registered sample's visible surface.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct SeeThrough {
    /// Scan points judged (their bin and its 8 neighbours hold sample surface).
    pub judged: usize,
    /// Of those, points more than the tolerance behind the surface.
    pub behind: usize,
    /// Angular bins of the registered sample's visible surface within the scan's field of
    /// view (the extent of the scan's viewing directions).
    pub surface_bins: usize,
    /// Of those, bins holding no scan point at or in front of the surface: sample surface the
    /// scanner should have seen and did not (a wrong pose set on clutter leaves most of the
    /// sample in empty space; a right one only the cropped or dropped-out part of the view).
    pub empty_bins: usize,
    /// Bins of the largest 8-connected region of the sample's visible surface (bins whose
    /// 8 neighbours hold surface too) where the scan holds points behind the surface and none
    /// at or in front of it: surface the scanner looked straight through. A dropout leaves
    /// bins empty, not seen through, and a pit is shallower than the tolerance; a feature of
    /// the sample that the scanned object lacks (a boss on a fixture block that matches the
    /// rest of a box) is seen through as one piece, however small a share of the scan points
    /// lies behind it.
    pub largest_hole_bins: usize,
}

impl SeeThrough {
    /// Share of the sample's visible surface bins that the scan covers (1 when nothing was
    /// rendered).
    pub fn support(&self) -> f64 {
        if self.surface_bins == 0 {
            1.0
        } else {
            1.0 - self.empty_bins as f64 / self.surface_bins as f64
        }
    }

    /// [`SeeThrough::largest_hole_bins`] over the visible surface bins (0 when nothing was
    /// rendered).
    pub fn hole(&self) -> f64 {
        if self.surface_bins == 0 {
            0.0
        } else {
            self.largest_hole_bins as f64 / self.surface_bins as f64
        }
    }

    /// `behind / judged` (0 when nothing could be judged).
    pub fn fraction(&self) -> f64 {
        if self.judged == 0 {
            0.0
        } else {
            self.behind as f64 / self.judged as f64
        }
    }
}

fn key(i: i64, j: i64) -> u64 {
    ((i as u32 as u64) << 32) | (j as u32 as u64)
}

/// The bin of a key made by [`key`].
fn unkey(k: u64) -> (i64, i64) {
    (i64::from((k >> 32) as u32 as i32), i64::from(k as u32 as i32))
}

/// The scanner's field of view, as a scan's own extent in viewing directions from its
/// viewpoint (2nd to 98th percentile of `x / z` and of `y / z`, so that a few outliers do
/// not widen it). Sample surface outside it was never in view (a narrow window onto a large
/// part), so it neither supports nor contradicts a pose. It depends on the scan alone: one
/// per registration serves every pose.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FieldOfView {
    /// The scanner origin in scan coordinates (it looks along +z).
    pub viewpoint: [f64; 3],
    /// `x / z` range of the viewing directions.
    pub u: (f64, f64),
    /// `y / z` range of the viewing directions.
    pub v: (f64, f64),
}

impl FieldOfView {
    /// The field of view of `scan` (scan frame) seen from `viewpoint`; unbounded when no
    /// point lies in front of it.
    pub fn of(scan: &[[f32; 3]], viewpoint: [f64; 3]) -> Self {
        let vp = nalgebra::Point3::new(viewpoint[0], viewpoint[1], viewpoint[2]);
        let (mut us, mut vs): (Vec<f64>, Vec<f64>) = scan
            .iter()
            .filter_map(|q| {
                let d = to_point(q) - vp;
                (d.z > 0.0).then(|| (d.x / d.z, d.y / d.z))
            })
            .unzip();
        let extent = |v: &mut Vec<f64>| -> (f64, f64) {
            if v.is_empty() {
                return (f64::NEG_INFINITY, f64::INFINITY);
            }
            let n = v.len();
            let lo = *v.select_nth_unstable_by(n / 50, f64::total_cmp).1;
            let hi = *v.select_nth_unstable_by(n - 1 - n / 50, f64::total_cmp).1;
            (lo, hi)
        };
        Self { viewpoint, u: extent(&mut us), v: extent(&mut vs) }
    }
}

/// Counts the points of `scan` (scan frame) behind the surface of `model` moved by
/// `scan_from_sample`, seen from the viewpoint of `fov` (the field of view of the same scan)
/// looking along +z: angular bins of `bin_mm` at the sample's median depth, points more than
/// `tolerance_mm` behind. Points at or behind the viewpoint's plane are not judged.
pub fn see_through(
    model: &SampleModel,
    scan: &[[f32; 3]],
    fov: &FieldOfView,
    scan_from_sample: &Iso3,
    bin_mm: f64,
    tolerance_mm: f64,
) -> SeeThrough {
    let vp = nalgebra::Point3::new(fov.viewpoint[0], fov.viewpoint[1], fov.viewpoint[2]);
    let normals = model.fine.normals();
    // Front-facing sample points in the scan frame: (direction u, v, depth).
    let front: Vec<(f64, f64, f64)> = model
        .fine
        .cloud
        .points
        .iter()
        .zip(normals)
        .filter_map(|(p, n)| {
            let p = scan_from_sample * to_point(p);
            let n = scan_from_sample.rotation * to_vec(n);
            let d = p - vp;
            (d.z > 0.0 && n.dot(&d) < 0.0).then(|| (d.x / d.z, d.y / d.z, d.norm()))
        })
        .collect();
    if front.is_empty() || bin_mm.is_nan() || bin_mm <= 0.0 {
        return SeeThrough::default();
    }
    let mut depths: Vec<f64> = front.iter().map(|f| f.2).collect();
    let mid = depths.len() / 2;
    let median = *depths.select_nth_unstable_by(mid, f64::total_cmp).1;
    let inv = median / bin_mm;
    let bin = |u: f64, v: f64| ((u * inv).floor() as i64, (v * inv).floor() as i64);
    let mut near: FastMap<u64, f64> = FastMap::default();
    for &(u, v, r) in &front {
        let (i, j) = bin(u, v);
        near.entry(key(i, j)).and_modify(|d| *d = d.min(r)).or_insert(r);
    }
    // The field of view in bins (the bin of a percentile is the percentile of the bins).
    let (lo, hi) = (bin(fov.u.0, fov.v.0), bin(fov.u.1, fov.v.1));
    let in_view = |(i, j): (i64, i64)| i >= lo.0 && i <= hi.0 && j >= lo.1 && j <= hi.1;
    let surface_bins = near.keys().filter(|&&k| in_view(unkey(k))).count();
    let mut out = SeeThrough { surface_bins, ..SeeThrough::default() };
    let mut seen: FastMap<u64, ()> = FastMap::default();
    let mut behind_bins: FastMap<u64, ()> = FastMap::default();
    'points: for q in scan {
        let d = to_point(q) - vp;
        if d.z <= 0.0 {
            continue;
        }
        let (i, j) = bin(d.x / d.z, d.y / d.z);
        if in_view((i, j)) && near.get(&key(i, j)).is_some_and(|&r| d.norm() <= r + tolerance_mm) {
            seen.insert(key(i, j), ());
        }
        let mut farthest = f64::NEG_INFINITY;
        for di in -1..=1 {
            for dj in -1..=1 {
                match near.get(&key(i + di, j + dj)) {
                    Some(&r) => farthest = farthest.max(r),
                    None => continue 'points,
                }
            }
        }
        out.judged += 1;
        if d.norm() > farthest + tolerance_mm {
            out.behind += 1;
            if in_view((i, j)) {
                behind_bins.insert(key(i, j), ());
            }
        }
    }
    out.empty_bins = out.surface_bins.saturating_sub(seen.len());
    // Bins seen through, then their largest connected region (keys sorted: the same
    // answer whatever the map's order).
    let mut holes: Vec<u64> = behind_bins.keys().filter(|k| !seen.contains_key(k)).copied().collect();
    holes.sort_unstable();
    let mut unvisited: FastMap<u64, ()> = holes.iter().map(|&k| (k, ())).collect();
    let mut stack = Vec::new();
    for &start in &holes {
        if unvisited.remove(&start).is_none() {
            continue;
        }
        let mut size = 0;
        stack.push(start);
        while let Some(k) = stack.pop() {
            size += 1;
            let (i, j) = unkey(k);
            for di in -1..=1 {
                for dj in -1..=1 {
                    let n = key(i + di, j + dj);
                    if unvisited.remove(&n).is_some() {
                        stack.push(n);
                    }
                }
            }
        }
        out.largest_hole_bins = out.largest_hole_bins.max(size);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::PointCloud;
    use crate::registration::RegistrationParams;

    /// A plate facing the scanner: its own scan is never behind it; the scan of a plate 20 mm
    /// farther away is all behind; a plate nearer is in front (allowed).
    #[test]
    fn points_behind_the_surface_are_counted_and_in_front_are_not() {
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        for i in 0..200 {
            for j in 0..200 {
                pts.push([i as f32 * 0.3 - 30.0, j as f32 * 0.3 - 30.0, 0.0]);
                nrm.push([0.0, 0.0, -1.0]);
            }
        }
        let model = SampleModel::build(&PointCloud::with_normals(pts, nrm), &RegistrationParams::default()).unwrap();
        let pose = Iso3::translation(0.0, 0.0, 400.0);
        let plate = |z: f32| -> Vec<[f32; 3]> {
            (0..100).flat_map(|i| (0..100).map(move |j| [i as f32 * 0.5 - 25.0, j as f32 * 0.5 - 25.0, z])).collect()
        };
        let judge = |z: f32| {
            let scan = plate(z);
            see_through(&model, &scan, &FieldOfView::of(&scan, [0.0; 3]), &pose, 1.0, 2.0)
        };
        let on = judge(400.0);
        assert!(on.judged > 8000 && on.behind == 0, "{on:?}");
        let behind = judge(420.0);
        assert!(behind.fraction() > 0.99, "{behind:?}");
        let front = judge(380.0);
        assert_eq!(front.behind, 0, "{front:?}");
    }

    /// A plate with a disc standing 10 mm toward the scanner: a scan of the plate alone (the
    /// disc missing) sees through the disc's surface in one piece, though few of its points
    /// lie behind the sample; the full part's scan sees through nothing, nor does a scan with
    /// a patch of dropout (no points there at all).
    #[test]
    fn a_missing_feature_is_seen_through_as_one_region_and_a_dropout_is_not() {
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        let disc = |x: f32, y: f32| x * x + y * y <= 64.0;
        for i in 0..200 {
            for j in 0..200 {
                let (x, y) = (i as f32 * 0.3 - 30.0, j as f32 * 0.3 - 30.0);
                pts.push([x, y, if disc(x, y) { -10.0 } else { 0.0 }]);
                nrm.push([0.0, 0.0, -1.0]);
            }
        }
        let model = SampleModel::build(&PointCloud::with_normals(pts, nrm), &RegistrationParams::default()).unwrap();
        let pose = Iso3::translation(0.0, 0.0, 400.0);
        let scan_of = |with_disc: bool, dropout: bool| -> Vec<[f32; 3]> {
            (0..120)
                .flat_map(|i| (0..120).map(move |j| (i as f32 * 0.5 - 30.0, j as f32 * 0.5 - 30.0)))
                .filter(|&(x, y)| !(dropout && (x - 15.0).powi(2) + y * y <= 36.0))
                .map(|(x, y)| [x, y, if with_disc && disc(x, y) { 390.0 } else { 400.0 }])
                .collect()
        };
        let judge =
            |scan: Vec<[f32; 3]>| see_through(&model, &scan, &FieldOfView::of(&scan, [0.0; 3]), &pose, 0.6, 2.0);
        let missing = judge(scan_of(false, false));
        // The disc is ~5 % of the plate's area; its bins are one region.
        assert!(missing.hole() > 0.03 && missing.hole() < 0.07, "{missing:?}");
        assert!(missing.fraction() < 0.1, "few points behind: {missing:?}");
        let whole = judge(scan_of(true, false));
        assert_eq!(whole.largest_hole_bins, 0, "{whole:?}");
        let dropout = judge(scan_of(true, true));
        assert_eq!(dropout.largest_hole_bins, 0, "{dropout:?}");
        assert!(dropout.support() < whole.support(), "{dropout:?} vs {whole:?}");
    }
}
