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
/// One nearest-neighbour query per scan point, parallel; ~1.5M points in ~0.2 s on 2 cores.
pub fn difference(
    model: &SampleModel,
    scan: &[[f32; 3]],
    scan_from_sample: &Iso3,
    params: &DifferenceParams,
) -> Difference {
    let sample_from_scan = scan_from_sample.inverse();
    let normals = model.fine.normals();
    let thr = params.threshold_mm;
    let margin2 = params.support_margin_mm * params.support_margin_mm;
    let reach = (margin2 + params.max_height_mm * params.max_height_mm).sqrt() as f32;
    let (height_mm, class): (Vec<f32>, Vec<PointClass>) = scan
        .par_iter()
        .map(|q| {
            let p = sample_from_scan.transform_point(&to_point(q));
            // Anything farther than this from every sample point is outside by definition.
            let Some(nb) = model.fine.index.nearest_within(&to_f32(&p), reach) else {
                return (0.0, PointClass::Outside);
            };
            let off = p - to_point(&model.fine.cloud.points[nb.index]);
            let d = normals.get(nb.index).map_or(0.0, |n| to_vec(n).dot(&off));
            let lateral2 = (off.norm_squared() - d * d).max(0.0);
            if lateral2 > margin2 || d.abs() > params.max_height_mm {
                (0.0, PointClass::Outside)
            } else if d > thr {
                (d as f32, PointClass::Extra)
            } else if d < -thr {
                (d as f32, PointClass::Missing)
            } else {
                (d as f32, PointClass::Surface)
            }
        })
        .unzip();
    let extra = class.iter().enumerate().filter(|(_, c)| **c == PointClass::Extra).map(|(i, _)| i).collect();
    let missing = class.iter().filter(|c| **c == PointClass::Missing).count();
    let outside = class.iter().filter(|c| **c == PointClass::Outside).count();
    Difference { height_mm, class, extra, missing, outside, params: *params }
}
