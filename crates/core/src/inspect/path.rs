//! Machining path points of one target (paper sec. 3.6, and a refined mode).
//!
//! Both modes box the target with the minimum-volume OBB and cut it along its longest side.
//!
//! - [`PathMode::Paper`]: the paper's four steps — `n` equal slices (default 6), the
//!   centroid of each slice's difference points, snapped to the nearest scan point.
//! - [`PathMode::Refined`] (default): stations every `spacing` mm from one end of the box to
//!   the other *including both ends* (inset by 1 mm) (so the path covers the whole bead, not 5/6 of it); at
//!   each station the window of points within half a spacing, of which those in the top band
//!   (≥ 80% of the window's highest excess, spikes more than 20 % above its third highest left out) are averaged — the crest line, not the bead's
//!   hollow centroid — and that mean snapped along the surface normal to the window point
//!   least offset across it; the height reported is the mean of the three highest points within 1 mm of it.
//!
//! Every point carries the sample surface's normal under it (in the scan frame, toward the
//! scanner: the surface the tool restores; a PCA normal of a bead's crest tilts with its
//! flanks), the unit tangent along the path (orthogonal to the normal) and its excess height.

use nalgebra::Vector3;

use super::obb::min_volume_obb;

/// Radius (mm) around a path point over which its bead height is taken.
const CREST_RADIUS_MM: f64 = 1.0;

/// How path points are extracted from a target.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PathMode {
    /// The paper's method: `slices` equal slices, slice centroid snapped to the nearest scan
    /// point.
    Paper {
        /// Number of slices (paper: 6).
        slices: usize,
    },
    /// Crest stations every `spacing_mm`, ends included.
    Refined {
        /// Station spacing along the longest side (mm).
        spacing_mm: f64,
    },
}

/// A path point in the scan frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PathPoint {
    /// Position (mm): a measured scan point.
    pub position: Vector3<f64>,
    /// Unit normal toward the scanner.
    pub normal: Vector3<f64>,
    /// Unit tangent along the path.
    pub tangent: Vector3<f64>,
    /// Height of the extra material above the sample surface here (mm).
    pub excess_mm: f64,
}

/// One target's points, as the path extractor sees them.
pub struct TargetPoints<'a> {
    /// Positions (scan frame, mm).
    pub points: &'a [Vector3<f64>],
    /// Excess height of each (mm).
    pub excess: &'a [f64],
    /// Sample-surface normal under each (scan frame, unit, toward the scanner).
    pub normals: &'a [Vector3<f64>],
}

/// Extracts the ordered path of one target. Returns an empty path for an empty target.
pub fn extract_path(t: &TargetPoints<'_>, mode: PathMode) -> Vec<PathPoint> {
    let Some(obb) = min_volume_obb(t.points) else {
        return Vec::new();
    };
    let axis = obb.axes.column(0).into_owned();
    let along: Vec<f64> = t.points.iter().map(|p| (p - obb.center).dot(&axis)).collect();
    let half = obb.half_extents.x;
    // (point index, excess height reported there)
    let mut picks: Vec<(usize, f64)> = Vec::new();
    match mode {
        PathMode::Paper { slices } => {
            let n = slices.max(1);
            let w = 2.0 * half / n as f64;
            for s in 0..n {
                let lo = -half + s as f64 * w;
                let members: Vec<usize> =
                    (0..t.points.len()).filter(|&i| along[i] >= lo && (along[i] < lo + w || s == n - 1)).collect();
                if members.is_empty() {
                    continue;
                }
                let c = members.iter().map(|&i| t.points[i]).sum::<Vector3<f64>>() / members.len() as f64;
                if let Some(i) = nearest(t.points, c) {
                    picks.push((i, t.excess[i]));
                }
            }
        }
        PathMode::Refined { spacing_mm } => {
            let spacing = if spacing_mm.is_finite() && spacing_mm > 0.0 { spacing_mm } else { 2.5 };
            // End stations sit one crest radius inside the box, on the full-height bead
            // rather than on its rounded end (the tool's radius covers the rest).
            let inset = CREST_RADIUS_MM.min(half);
            let span = 2.0 * (half - inset);
            let n = (span / spacing).ceil().max(1.0) as usize + 1;
            let step = span / (n - 1).max(1) as f64;
            let win = 0.5 * step.max(2.0 * CREST_RADIUS_MM);
            for s in 0..n {
                let at = -half + inset + s as f64 * step;
                let window: Vec<usize> = (0..t.points.len()).filter(|&i| (along[i] - at).abs() <= win).collect();
                // A stray point above the bead (an outlier the cluster took in) must neither
                // set the band nor be snapped to: points more than 20 % above the third
                // highest excess are spikes and left out of this station.
                let mut ranked: Vec<f64> = window.iter().map(|&i| t.excess[i]).collect();
                ranked.sort_by(|a, b| b.total_cmp(a));
                let Some(&third) = ranked.get(2.min(ranked.len().saturating_sub(1))) else { continue };
                let window: Vec<usize> = window.into_iter().filter(|&i| t.excess[i] <= 1.2 * third.max(0.0)).collect();
                let Some(top) = window.iter().map(|&i| t.excess[i]).max_by(f64::total_cmp) else { continue };
                let band: Vec<usize> = window.iter().copied().filter(|&i| t.excess[i] >= 0.8 * top).collect();
                let c = band.iter().map(|&i| t.points[i]).sum::<Vector3<f64>>() / band.len().max(1) as f64;
                // The band's centroid lies under the curved crest; snap along the surface
                // normal, i.e. to the window point with the smallest offset across it.
                let n = band
                    .iter()
                    .map(|&i| t.normals[i])
                    .sum::<Vector3<f64>>()
                    .try_normalize(1e-12)
                    .unwrap_or(Vector3::z());
                let lateral = |i: usize| {
                    let d = t.points[i] - c;
                    (d - n * d.dot(&n)).norm_squared()
                };
                let best = band.iter().copied().min_by(|&a, &b| lateral(a).total_cmp(&lateral(b)));
                if let Some(i) = best {
                    if picks.last().map(|p| p.0) != Some(i) {
                        // Height of the bead here: the mean of the three highest points within
                        // `CREST_RADIUS_MM` — its crest, less noisy than any single point; few points
                        // lie on a narrow crest, so a percentile would sit on the flanks.
                        let mut ex: Vec<f64> = window
                            .iter()
                            .filter(|&&j| {
                                (t.points[j] - t.points[i]).norm_squared() <= CREST_RADIUS_MM * CREST_RADIUS_MM
                            })
                            .map(|&j| t.excess[j])
                            .collect();
                        ex.sort_by(|a, b| b.total_cmp(a));
                        let top = ex.len().min(3);
                        let height = ex[..top].iter().sum::<f64>() / top.max(1) as f64;
                        picks.push((i, height));
                    }
                }
            }
        }
    }
    // Path order: along the box's longest side (already), tangents by central differences.
    let pos: Vec<Vector3<f64>> = picks.iter().map(|&(i, _)| t.points[i]).collect();
    (0..picks.len())
        .map(|k| {
            let (i, excess_mm) = picks[k];
            let n = t.normals[i];
            let raw = if pos.len() < 2 { axis } else { pos[(k + 1).min(pos.len() - 1)] - pos[k.saturating_sub(1)] };
            let tangent = (raw - n * raw.dot(&n))
                .try_normalize(1e-12)
                .or_else(|| (axis - n * axis.dot(&n)).try_normalize(1e-12))
                .unwrap_or_else(|| n.cross(&Vector3::x()).try_normalize(1e-12).unwrap_or(Vector3::y()));
            PathPoint { position: t.points[i], normal: n, tangent, excess_mm }
        })
        .collect()
}

fn nearest(points: &[Vector3<f64>], c: Vector3<f64>) -> Option<usize> {
    (0..points.len()).min_by(|&a, &b| (points[a] - c).norm_squared().total_cmp(&(points[b] - c).norm_squared()))
}
