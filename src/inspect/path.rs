//! Machining path points of one target (paper sec. 3.6, and a refined mode).
//!
//! Both modes box the target with the minimum-volume OBB and cut it along its longest side.
//!
//! - [`PathMode::Paper`]: the paper's four steps — `n` equal slices (default 6), the
//!   centroid of each slice's difference points, snapped to the nearest scan point.
//! - [`PathMode::Refined`] (default): stations every `spacing` mm from one end of the box to
//!   the other *including both ends* (so the path covers the whole bead, not 5/6 of it); at
//!   each station the window of points within half a spacing, of which those in the top band
//!   (≥ 80% of the window's highest excess) are averaged — the crest line, not the bead's
//!   hollow centroid — and that mean snapped to the nearest window point.
//!
//! Every point carries the sample surface's normal under it (in the scan frame, toward the
//! scanner: the surface the tool restores; a PCA normal of a bead's crest tilts with its
//! flanks), the unit tangent along the path (orthogonal to the normal) and its excess height.

use nalgebra::Vector3;

use super::obb::min_volume_obb;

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
    let along: Vec<f64> = t.points.iter().map(|p| (p - obb.centre).dot(&axis)).collect();
    let half = obb.half_extents.x;
    let mut picks: Vec<usize> = Vec::new();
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
                    picks.push(i);
                }
            }
        }
        PathMode::Refined { spacing_mm } => {
            let spacing = if spacing_mm.is_finite() && spacing_mm > 0.0 { spacing_mm } else { 2.5 };
            let n = ((2.0 * half) / spacing).ceil().max(1.0) as usize + 1;
            let step = 2.0 * half / (n - 1).max(1) as f64;
            let win = 0.5 * step.max(1e-6);
            for s in 0..n {
                let at = -half + s as f64 * step;
                let window: Vec<usize> = (0..t.points.len()).filter(|&i| (along[i] - at).abs() <= win).collect();
                let Some(top) = window.iter().map(|&i| t.excess[i]).max_by(f64::total_cmp) else { continue };
                let band: Vec<usize> = window.iter().copied().filter(|&i| t.excess[i] >= 0.8 * top).collect();
                let c = band.iter().map(|&i| t.points[i]).sum::<Vector3<f64>>() / band.len().max(1) as f64;
                let best = window
                    .iter()
                    .copied()
                    .min_by(|&a, &b| (t.points[a] - c).norm_squared().total_cmp(&(t.points[b] - c).norm_squared()));
                if let Some(i) = best {
                    if picks.last() != Some(&i) {
                        picks.push(i);
                    }
                }
            }
        }
    }
    // Path order: along the box's longest side (already), tangents by central differences.
    let pos: Vec<Vector3<f64>> = picks.iter().map(|&i| t.points[i]).collect();
    (0..picks.len())
        .map(|k| {
            let i = picks[k];
            let n = t.normals[i];
            let raw = if pos.len() < 2 { axis } else { pos[(k + 1).min(pos.len() - 1)] - pos[k.saturating_sub(1)] };
            let tangent = (raw - n * raw.dot(&n))
                .try_normalize(1e-12)
                .or_else(|| (axis - n * axis.dot(&n)).try_normalize(1e-12))
                .unwrap_or_else(|| n.cross(&Vector3::x()).try_normalize(1e-12).unwrap_or(Vector3::y()));
            PathPoint { position: t.points[i], normal: n, tangent, excess_mm: t.excess[i] }
        })
        .collect()
}

fn nearest(points: &[Vector3<f64>], c: Vector3<f64>) -> Option<usize> {
    (0..points.len()).min_by(|&a, &b| (points[a] - c).norm_squared().total_cmp(&(points[b] - c).norm_squared()))
}
