//! The difference cloud (paper sec. 3.5, done better): every full-resolution scan point's
//! signed distance to the registered sample *surface*.
//!
//! The paper keeps scan points with no registered-sample point within a threshold (a plain
//! nearest-neighbour test, which cannot tell extra from missing material and whose answer
//! depends on the sample's spacing). Here each scan point `q` is taken into the sample frame,
//! its nearest fine-level sample point `s` (normal `n`, outward) is found, and
//! `d = n · (q − s)` is its height above the tangent plane there: `d > 0` extra material,
//! `d < 0` missing material. A point whose foot on that plane lies farther than the support
//! margin from `s` (beyond the sample's edge: fixtures, table, background), or whose height
//! exceeds `max_height_mm` (a clamp, not a bead), is outside the sample's support and
//! ignored.

use rayon::prelude::*;

use crate::math::{to_f32, to_point, to_vec, Iso3};
use crate::registration::SampleModel;

/// Classification of one scan point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PointClass {
    /// Explained by the sample surface (|d| ≤ threshold).
    Surface,
    /// Extra material: d > threshold.
    Extra,
    /// Missing material: d < −threshold.
    Missing,
    /// Outside the registered sample's support.
    Outside,
}

/// Settings of [`difference`] (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DifferenceParams {
    /// |d| above this is a difference.
    pub threshold_mm: f64,
    /// Largest lateral offset of a point's foot from its nearest sample point.
    pub support_margin_mm: f64,
    /// Heights beyond this are clutter, not material.
    pub max_height_mm: f64,
}

/// Per-point signed heights and classes of a scan against the registered sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Signed height (mm) of every scan point above the sample surface (0 when outside).
    pub height_mm: Vec<f32>,
    /// Class of every scan point.
    pub class: Vec<PointClass>,
    /// Indices of the extra-material points, ascending.
    pub extra: Vec<usize>,
    /// Count of missing-material points.
    pub missing: usize,
    /// Count of points outside the support.
    pub outside: usize,
    /// Settings used.
    pub params: DifferenceParams,
}

/// Computes the difference of `scan` (scanner frame) against `model` registered by
/// `scan_from_sample`.
///
/// # Performance
/// Exact nearest sample point per scan point, but one kd-tree search per occupied voxel of
/// the sample's fine spacing (see the body), parallel.
pub fn difference(
    model: &SampleModel,
    scan: &[[f32; 3]],
    scan_from_sample: &Iso3,
    params: &DifferenceParams,
) -> Difference {
    let sample_from_scan = scan_from_sample.inverse();
    let normals = model.fine.normals();
    let sample = &model.fine.cloud.points;
    let thr = params.threshold_mm;
    let margin2 = params.support_margin_mm * params.support_margin_mm;
    let reach = (margin2 + params.max_height_mm * params.max_height_mm).sqrt();

    // Points in the sample frame, grouped by a voxel of the sample's fine spacing: all points
    // of one voxel share their candidate nearest neighbours, found with one kd-tree query
    // per voxel instead of one per point (1.5M points → ~70k queries).
    let in_sample: Vec<[f32; 3]> =
        scan.par_iter().map(|q| to_f32(&sample_from_scan.transform_point(&to_point(q)))).collect();
    let cell = model.scales.fine_voxel_mm.max(1e-3);
    let inv = 1.0 / cell;
    // Only points inside the sample's bounds grown by `reach` can be inside its support; the
    // rest are outside without a search. Keys pack 21 bits per axis relative to that box.
    let (lo, hi) = model.fine.cloud.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let lo = [f64::from(lo[0]) - reach, f64::from(lo[1]) - reach, f64::from(lo[2]) - reach];
    let hi = [f64::from(hi[0]) + reach, f64::from(hi[1]) + reach, f64::from(hi[2]) + reach];
    let cells_per_axis = (0..3).map(|k| ((hi[k] - lo[k]) * inv).ceil()).fold(0.0, f64::max);
    let inv = if cells_per_axis >= f64::from(1u32 << 21) {
        f64::from((1u32 << 21) - 1) / (cells_per_axis * cell)
    } else {
        inv
    };
    let cell = 1.0 / inv;
    let key = |p: &[f32; 3]| -> Option<u64> {
        let mut k = 0u64;
        for a in 0..3 {
            let v = f64::from(p[a]);
            if !(v >= lo[a] && v <= hi[a]) {
                return None;
            }
            k = (k << 21) | ((v - lo[a]) * inv) as u64;
        }
        Some(k)
    };
    // (key, index, point) sorted by key: each voxel's points are contiguous in memory.
    let mut order: Vec<(u64, u32, [f32; 3])> =
        in_sample.par_iter().enumerate().filter_map(|(i, p)| key(p).map(|k| (k, i as u32, *p))).collect();
    order.par_sort_unstable_by_key(|e| e.0);
    let mut starts: Vec<usize> = vec![0];
    for i in 1..order.len() {
        if order[i].0 != order[i - 1].0 {
            starts.push(i);
        }
    }
    starts.push(order.len());
    let half_diagonal = 0.5 * cell * 3f64.sqrt();
    let classify = |q: &[f32; 3], s_idx: usize| -> (f32, PointClass) {
        let off = to_point(q) - to_point(&sample[s_idx]);
        let d = normals.get(s_idx).map_or(0.0, |n| to_vec(n).dot(&off));
        let lateral2 = (off.norm_squared() - d * d).max(0.0);
        if off.norm() > reach || lateral2 > margin2 || d.abs() > params.max_height_mm {
            (0.0, PointClass::Outside)
        } else if d > thr {
            (d as f32, PointClass::Extra)
        } else if d < -thr {
            (d as f32, PointClass::Missing)
        } else {
            (d as f32, PointClass::Surface)
        }
    };
    let per_voxel: Vec<Vec<(u32, f32, PointClass)>> = starts
        .par_windows(2)
        .map(|w| {
            let members = &order[w[0]..w[1]];
            let k = members[0].0;
            let mask = (1u64 << 21) - 1;
            let c = |shift: u32, a: usize| ((((k >> shift) & mask) as f64 + 0.5) * cell + lo[a]) as f32;
            let centre = [c(42, 0), c(21, 1), c(0, 2)];
            let outside = || members.iter().map(|&(_, i, _)| (i, 0.0, PointClass::Outside)).collect();
            let Some(nn) = model.fine.index.nearest(&centre) else { return outside() };
            if f64::from(nn.distance) > reach + half_diagonal {
                return outside();
            }
            // Every point of the voxel has its true nearest sample point within this radius
            // of the centre (triangle inequality), so the answer is exact.
            let r = (f64::from(nn.distance) + 2.0 * half_diagonal) as f32;
            let cands = model.fine.index.radius(&centre, r);
            members
                .iter()
                .map(|&(_, i, ref q)| {
                    let best = cands.iter().min_by(|a, b| {
                        let da = dist2(q, &sample[a.index]);
                        let db = dist2(q, &sample[b.index]);
                        da.total_cmp(&db).then(a.index.cmp(&b.index))
                    });
                    match best {
                        Some(nb) => {
                            let (h, c) = classify(q, nb.index);
                            (i, h, c)
                        }
                        None => (i, 0.0, PointClass::Outside),
                    }
                })
                .collect()
        })
        .collect();
    let mut height_mm = vec![0f32; scan.len()];
    let mut class = vec![PointClass::Outside; scan.len()];
    for v in per_voxel {
        for (i, h, c) in v {
            height_mm[i as usize] = h;
            class[i as usize] = c;
        }
    }
    let extra = class.iter().enumerate().filter(|(_, c)| **c == PointClass::Extra).map(|(i, _)| i).collect();
    let missing = class.iter().filter(|c| **c == PointClass::Missing).count();
    let outside = class.iter().filter(|c| **c == PointClass::Outside).count();
    Difference { height_mm, class, extra, missing, outside, params: *params }
}

#[inline]
fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::PointCloud;
    use crate::registration::RegistrationParams;
    use crate::rng::Rng;

    #[test]
    fn grouped_search_matches_a_per_point_search_and_signs_the_height() {
        // Sample: a gently curved sheet with upward normals; scan: its own resampling with a
        // bump (+), a dent (−) and far clutter, in a shifted frame.
        let mut rng = Rng::new(2);
        let surf = |x: f64, y: f64| 0.002 * x * x - 0.001 * x * y;
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        for _ in 0..60_000 {
            let (x, y) = (rng.range(-40.0, 40.0), rng.range(-40.0, 40.0));
            pts.push([x as f32, y as f32, surf(x, y) as f32]);
            let n = nalgebra::Vector3::new(-(0.004 * x - 0.001 * y), 0.001 * x, 1.0).normalize();
            nrm.push([n.x as f32, n.y as f32, n.z as f32]);
        }
        let model = SampleModel::build(&PointCloud::with_normals(pts, nrm), &RegistrationParams::default()).unwrap();
        let shift = Iso3::translation(5.0, -3.0, 400.0);
        let mut scan = Vec::new();
        for _ in 0..40_000 {
            let (x, y) = (rng.range(-35.0, 35.0), rng.range(-35.0, 35.0));
            let bump = if (x - 10.0).hypot(y) < 4.0 {
                1.0
            } else if (x + 10.0).hypot(y) < 4.0 {
                -0.8
            } else {
                0.0
            };
            scan.push(to_f32(&(shift * crate::math::Pt3::new(x, y, surf(x, y) + bump))));
        }
        scan.push([500.0, 500.0, 500.0]);
        let params = DifferenceParams { threshold_mm: 0.2, support_margin_mm: 1.5, max_height_mm: 10.0 };
        let d = difference(&model, &scan, &shift, &params);
        let inv = shift.inverse();
        for (i, q) in scan.iter().enumerate().step_by(97) {
            let p = inv.transform_point(&to_point(q));
            let nb = model.fine.index.nearest(&to_f32(&p)).unwrap();
            let off = p - to_point(&model.fine.cloud.points[nb.index]);
            let h = to_vec(&model.fine.normals()[nb.index]).dot(&off);
            if d.class[i] != PointClass::Outside {
                assert!((f64::from(d.height_mm[i]) - h).abs() < 1e-4, "point {i}: {} vs {h}", d.height_mm[i]);
            }
        }
        assert_eq!(*d.class.last().unwrap(), PointClass::Outside);
        assert!(d.extra.len() > 100 && d.missing > 100, "extra {} missing {}", d.extra.len(), d.missing);
        for &i in &d.extra {
            let p = inv.transform_point(&to_point(&scan[i]));
            assert!((p.x - 10.0).hypot(p.y) < 4.5, "extra point outside the bump");
        }
    }
}
