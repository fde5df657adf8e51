//! Machining path points of one target (paper sec. 3.6, and a refined mode).
//!
//! Both modes box the target with the minimum-volume OBB and cut it along its longest side;
//! the refined mode cuts a curved bead (its center line more than 1 mm off the box's axis)
//! along that line instead, so that a station never spans two stretches of a bend.
//!
//! - [`PathMode::Paper`]: the paper's four steps — `n` equal slices (default 6), the
//!   centroid of each slice's difference points, snapped to the nearest scan point.
//! - [`PathMode::Refined`] (default): stations every `spacing` mm from one end of the box (or
//!   the center line) to the other *including both ends* (inset by 1 mm) (so the path covers the whole bead, not 5/6 of it); at
//!   each station the window of points within half a spacing, of which those in the top band
//!   (≥ 80% of the window's highest excess, spikes more than 20 % above its third highest left out) are averaged — the crest line, not the bead's
//!   hollow centroid — and that mean snapped along the surface normal to the window point
//!   least offset across it; the height reported is the mean of the three highest points within 1 mm of it.
//!   Stations lower than half the median station height (on a rounded end past the crest,
//!   or beside a gap in the data where only a flank's toe is left) are dropped. Beside a wall
//!   of the part (a fillet weld in a concave corner) a point's excess is its distance to the
//!   wall, so there the station ranks its points by their rise above the face the bead lies
//!   on instead, and reports that height and that face's normal, where that reads the bead
//!   higher than the excess does.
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
    // Where along the bead each point lies (and the least and greatest of it): along its own
    // center line for a curved bead in the refined mode, along the box otherwise.
    let (along, lo_end, hi_end) = matches!(mode, PathMode::Refined { .. })
        .then(|| along_center_line(t.points, &obb))
        .flatten()
        .unwrap_or_else(|| {
            let along = t.points.iter().map(|p| (p - obb.center).dot(&axis)).collect();
            (along, -obb.half_extents.x, obb.half_extents.x)
        });
    let half = 0.5 * (hi_end - lo_end);
    // (point index, excess height reported there, the base face's normal where a wall
    // stands beside the bead)
    let mut picks: Vec<(usize, f64, Option<Vector3<f64>>)> = Vec::new();
    match mode {
        PathMode::Paper { slices } => {
            let n = slices.max(1);
            let w = 2.0 * half / n as f64;
            for s in 0..n {
                let lo = lo_end + s as f64 * w;
                let members: Vec<usize> =
                    (0..t.points.len()).filter(|&i| along[i] >= lo && (along[i] < lo + w || s == n - 1)).collect();
                if members.is_empty() {
                    continue;
                }
                let c = members.iter().map(|&i| t.points[i]).sum::<Vector3<f64>>() / members.len() as f64;
                if let Some(i) = nearest(t.points, c) {
                    picks.push((i, t.excess[i], None));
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
            let base = base_normal(t);
            let high = {
                let mut e = t.excess.to_vec();
                e.sort_by(f64::total_cmp);
                e.get(e.len().saturating_sub(1) * 95 / 100).copied().unwrap_or(0.0)
            };
            for s in 0..n {
                let at = lo_end + inset + s as f64 * step;
                let window: Vec<usize> = (0..t.points.len()).filter(|&i| (along[i] - at).abs() <= win).collect();
                // A stray point above the bead (an outlier the cluster took in) must neither
                // set the band nor be snapped to: points more than 20 % above the third
                // highest excess here and above the whole target's 95th percentile are
                // spikes and left out of this station. (A sparse scan of a bead seen from
                // one side may hold only two crest points in a window, above the rest.)
                let mut ranked: Vec<f64> = window.iter().map(|&i| t.excess[i]).collect();
                ranked.sort_by(|a, b| b.total_cmp(a));
                let Some(&third) = ranked.get(2.min(ranked.len().saturating_sub(1))) else { continue };
                let limit = 1.2 * third.max(high).max(0.0);
                let window: Vec<usize> = window.into_iter().filter(|&i| t.excess[i] <= limit).collect();
                // The crest by excess; beside a wall of the part, by the rise above the face
                // the bead lies on (`rise_beside_a_wall`) where that reads the bead higher —
                // a reading that puts the crest lower than the excess does took the wrong
                // face for the base.
                let excess: Vec<f64> = window.iter().map(|&i| t.excess[i]).collect();
                let plain = crest_of(t, &window, &excess, None).map(|(i, height)| (i, height, None));
                let beside_wall = base
                    .and_then(|base| rise_beside_a_wall(t, &window, base))
                    .and_then(|(up, rise)| {
                        crest_of(t, &window, &rise, Some(up)).map(|(i, height)| (i, height, Some(up)))
                    })
                    .filter(|wall| plain.is_none_or(|plain| wall.1 > plain.1));
                if let Some((i, height, up)) = beside_wall.or(plain) {
                    if picks.last().map(|p| p.0) != Some(i) {
                        picks.push((i, height, up));
                    }
                }
            }
        }
    }
    // The rounded ends of a bead run down to its toes: the path follows them down to half
    // the bead's height (the median station height), no further. Inside the bead, a station
    // that low stands beside a gap in the data (a dropout patch took the crest, a flank's toe
    // is left): the path goes on from its neighbours.
    if matches!(mode, PathMode::Refined { .. }) && picks.len() > 2 {
        let mut heights: Vec<f64> = picks.iter().map(|p| p.1).collect();
        heights.sort_by(f64::total_cmp);
        let half = 0.5 * heights[heights.len() / 2];
        picks.retain(|p| p.1 >= half);
    }
    // Path order: along the box's longest side (already), tangents by central differences.
    let pos: Vec<Vector3<f64>> = picks.iter().map(|&(i, ..)| t.points[i]).collect();
    (0..picks.len())
        .map(|k| {
            let (i, excess_mm, up) = picks[k];
            let n = up.unwrap_or(t.normals[i]);
            let raw = if pos.len() < 2 { axis } else { pos[(k + 1).min(pos.len() - 1)] - pos[k.saturating_sub(1)] };
            let tangent = (raw - n * raw.dot(&n))
                .try_normalize(1e-12)
                .or_else(|| (axis - n * axis.dot(&n)).try_normalize(1e-12))
                .unwrap_or_else(|| n.cross(&Vector3::x()).try_normalize(1e-12).unwrap_or(Vector3::y()));
            PathPoint { position: t.points[i], normal: n, tangent, excess_mm }
        })
        .collect()
}

/// Width of a bead at its toes (mm): the footprint `w` of the smooth-toed cross-section
/// `e(d) = c · h · cos²(π d / w)` (0 beyond `|d| = w / 2`) fitted to the target's points by
/// least squares. `d` is a point's distance across the bead from its center line (through each
/// path station's height-weighted mean offset of the points around it), measured at the
/// points' feet on the sample surface; `h` is the path's crest height there and `c` the
/// crest's level in those units (the median of the central quarter: a path height is the
/// mean of its highest neighbours, a little above the crest). The difference stage keeps
/// only points above `threshold_mm`, so near the toes only the points noise lifted are
/// seen: the fit is censored at 1.5 × the threshold (points below left out, the model
/// clamped up to it), and `w` comes from a golden-section search.
///
/// The toes themselves lie below the threshold, so the profile's shape there is assumed,
/// not measured: a free exponent (`cos^p`) fits the flanks as well with a sharper crest and
/// a narrower foot, and drifts. A sharp-toed bead (parabolic or circular cross-section)
/// reads about 40 % wide (up to 75 % when it barely clears the threshold) — on the side of
/// grinding a little more, never less. Points
/// whose foot lies beyond the end stations (the rounded ends) are left out. `None` with fewer
/// than two path points or ten usable points.
pub fn bead_width(t: &TargetPoints<'_>, path: &[PathPoint], threshold_mm: f64) -> Option<f64> {
    if path.len() < 2 {
        return None;
    }
    // Everything is measured on the sample surface, at the feet of the points (a point less
    // its excess along the path's normal): otherwise the crest's height would leak into the
    // offsets across the bead wherever a normal is a few degrees off.
    let base: Vec<Vector3<f64>> = path.iter().map(|q| q.position - q.normal * q.excess_mm).collect();
    // (path segment, position along it 0–1, signed offset across it, e / h, h) per usable
    // point.
    let mut across_path: Vec<(usize, f64, f64, f64, f64)> = Vec::with_capacity(t.points.len());
    // The stations set beside a wall (`rise_beside_a_wall`): their height, a rise above the
    // face, exceeds every excess around them, where a station's height is otherwise the mean
    // of the highest excesses within `CREST_RADIUS_MM`.
    let beside_wall: Vec<bool> = path
        .iter()
        .map(|q| {
            let around = t
                .points
                .iter()
                .zip(t.excess)
                .filter(|(p, _)| (*p - q.position).norm_squared() <= CREST_RADIUS_MM * CREST_RADIUS_MM)
                .map(|(_, &e)| e)
                .fold(f64::NEG_INFINITY, f64::max);
            q.excess_mm > around + 1e-9
        })
        .collect();
    let cos30 = 30f64.to_radians().cos();
    for ((p, &e), normal) in t.points.iter().zip(t.excess).zip(t.normals) {
        // The nearest segment of the crest line, then the point's foot along the path's
        // normal there.
        let mut best: Option<(f64, usize)> = None;
        for k in 0..path.len() - 1 {
            let (a, b) = (path[k].position, path[k + 1].position);
            let ab = b - a;
            let l2 = ab.norm_squared();
            let s = if l2 > 0.0 { ((p - a).dot(&ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
            let d2 = (p - (a + ab * s)).norm_squared();
            if best.is_none_or(|x| d2 < x.0) {
                best = Some((d2, k));
            }
        }
        let Some((_, k)) = best else { continue };
        let (a, b) = (&path[k], &path[k + 1]);
        let n = (a.normal + b.normal).try_normalize(1e-12).unwrap_or(a.normal);
        // Beside a wall, a point measured against the wall (its normal far off the path's)
        // stands higher above the base face than its excess says: its rise above the path's
        // base is taken where that is the greater (`rise_beside_a_wall`).
        let against_wall = (beside_wall[k] || beside_wall[k + 1]) && normal.dot(&n) < cos30;
        let e = if against_wall { e.max((p - base[k]).dot(&n)) } else { e };
        let p = p - n * e;
        let ab = base[k + 1] - base[k];
        let l2 = ab.norm_squared();
        let s = if l2 > 0.0 { (p - base[k]).dot(&ab) / l2 } else { 0.0 };
        if (k == 0 && s < 0.0) || (k == path.len() - 2 && s > 1.0) {
            continue;
        }
        let s = s.clamp(0.0, 1.0);
        let foot = base[k] + ab * s;
        let along = (ab - n * ab.dot(&n)).try_normalize(1e-12).unwrap_or(a.tangent);
        let h = a.excess_mm * (1.0 - s) + b.excess_mm * s;
        if h <= 0.0 || e <= 0.0 {
            continue;
        }
        across_path.push((k, s, (p - foot).dot(&n.cross(&along)), e / h, h));
    }
    // The path's stations are scan points, a noise's width off the crest line, so the
    // segments between them stray across the bead. The center line is rebuilt through each
    // station's own center: the mean offset of the points within half a segment of it,
    // weighted by (e / h)¹⁶ so that the crest's points decide (those within a fifth of the
    // half width carry most of it). A tall bead seen obliquely hides its far flank from the
    // scanner, and the near flank's points alone would pull a mean over the whole section
    // off the crest; distances are taken from it.
    let mut sums = vec![(0.0f64, 0.0f64); path.len()];
    for &(k, s, y, r, _) in &across_path {
        let node = if s < 0.5 { k } else { k + 1 };
        let w = r.powi(16);
        sums[node].0 += w * y;
        sums[node].1 += w;
    }
    let center: Vec<f64> = sums.iter().map(|&(wy, w)| if w > 0.0 { wy / w } else { 0.0 }).collect();
    let samples: Vec<(f64, f64, f64)> = across_path
        .iter()
        .map(|&(k, s, y, r, h)| ((y - center[k] * (1.0 - s) - center[k + 1] * s).abs(), r, h))
        .collect();
    if samples.len() < 10 {
        return None;
    }
    // How far across the bead its points reach: the 95th percentile (a stray point beside
    // the bead must not set it).
    let mut across: Vec<f64> = samples.iter().map(|s| s.0).collect();
    across.sort_by(f64::total_cmp);
    let reach = across[(across.len() - 1) * 95 / 100];
    if reach <= 0.0 {
        return None;
    }
    // The crest's level in units of the path's heights (those are the mean of the highest
    // points, a little above it): the median over the central quarter.
    let mut top: Vec<f64> = samples.iter().filter(|s| s.0 <= 0.25 * reach).map(|s| s.1).collect();
    top.sort_by(f64::total_cmp);
    let scale = top.get(top.len() / 2).copied().unwrap_or(1.0);
    // Only points above the difference threshold are in the target: near the toe only those
    // that noise lifted survive. The fit is censored there: points below `cut` (1.5 ×
    // the threshold) are left out, and the model is never asked to go below it.
    let cut = 1.5 * threshold_mm.max(0.0);
    let samples: Vec<(f64, f64, f64)> = samples
        .into_iter()
        .filter_map(|(d, r, h)| {
            let c = cut / h;
            (r >= c).then_some((d, r, c))
        })
        .collect();
    if samples.len() < 10 {
        return None;
    }
    let residual = |a: f64| -> f64 {
        samples
            .iter()
            .map(|&(d, r, c)| {
                let f = if d < a { scale * (0.5 * std::f64::consts::PI * d / a).cos().powi(2) } else { 0.0 };
                (f.max(c) - r).powi(2)
            })
            .sum()
    };
    let (mut lo, mut hi) = (0.5 * reach, 3.0 * reach);
    let g = 0.5 * (5f64.sqrt() - 1.0);
    let (mut x1, mut x2) = (hi - g * (hi - lo), lo + g * (hi - lo));
    let (mut f1, mut f2) = (residual(x1), residual(x2));
    for _ in 0..40 {
        if f1 < f2 {
            hi = x2;
            (x2, f2) = (x1, f1);
            x1 = hi - g * (hi - lo);
            f1 = residual(x1);
        } else {
            lo = x1;
            (x1, f1) = (x2, f2);
            x2 = lo + g * (hi - lo);
            f2 = residual(x2);
        }
    }
    Some(2.0 * if f1 < f2 { x1 } else { x2 })
}

/// Edge (mm) of the cells whose centroids trace a curved bead's center line
/// ([`along_center_line`]): about a bead's width, so that the cells form a chain along it.
const CENTER_LINE_CELL_MM: f64 = 2.0;

/// A bead whose center line strays farther than this (mm) from its box's long axis is
/// curved: its stations follow the line, not the box.
const CURVED_MM: f64 = 1.0;

/// For a curved target, each point's position (mm) along the target's center line, and the
/// line's extent in that measure (the points' least and greatest); `None` for a straight
/// one (the line within [`CURVED_MM`] of the box's long axis) or one the line cannot trace.
///
/// The line: the points' centroids in cells of [`CENTER_LINE_CELL_MM`], neighbouring cells
/// (26-connected) linked, and the shortest chain between the two cells farthest apart along
/// the links (the second of two farthest-cell searches), smoothed; a point's position is the
/// arc length to its foot on the nearest segment (beyond the ends, the end segments'
/// extensions). Slabs across the box cut a bead that bends through more than a quarter
/// turn twice, and a station there averages two stretches of crest.
fn along_center_line(points: &[Vector3<f64>], obb: &super::obb::Obb) -> Option<(Vec<f64>, f64, f64)> {
    use std::cmp::Reverse;
    use std::collections::BinaryHeap;
    let key = |p: &Vector3<f64>| [p.x, p.y, p.z].map(|c| (c / CENTER_LINE_CELL_MM).floor() as i64);
    let mut cells: crate::cloud::FastMap<[i64; 3], usize> = crate::cloud::FastMap::default();
    let mut sums: Vec<(Vector3<f64>, f64)> = Vec::new();
    for p in points {
        let c = *cells.entry(key(p)).or_insert_with(|| {
            sums.push((Vector3::zeros(), 0.0));
            sums.len() - 1
        });
        sums[c].0 += p;
        sums[c].1 += 1.0;
    }
    if sums.len() < 3 {
        return None;
    }
    let nodes: Vec<Vector3<f64>> = sums.iter().map(|(s, n)| s / *n).collect();
    // Cells in a fixed order (first point's), links in a fixed order: the same line
    // whatever the map's iteration order.
    let mut links: Vec<Vec<(usize, f64)>> = vec![Vec::new(); nodes.len()];
    for (k, &c) in cells.iter() {
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if (dx, dy, dz) == (0, 0, 0) {
                        continue;
                    }
                    if let Some(&o) = cells.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        links[c].push((o, (nodes[c] - nodes[o]).norm()));
                    }
                }
            }
        }
    }
    for l in &mut links {
        l.sort_by_key(|a| a.0);
    }
    // Shortest chains from `from`: (distance, previous cell) per cell.
    let chains = |from: usize| -> Vec<(f64, usize)> {
        let mut best = vec![(f64::INFINITY, usize::MAX); nodes.len()];
        best[from] = (0.0, from);
        let mut heap = BinaryHeap::new();
        heap.push(Reverse((0u64, from)));
        while let Some(Reverse((d, c))) = heap.pop() {
            let d = f64::from_bits(d);
            if d > best[c].0 {
                continue;
            }
            for &(o, w) in &links[c] {
                if d + w < best[o].0 {
                    best[o] = (d + w, c);
                    heap.push(Reverse(((d + w).to_bits(), o)));
                }
            }
        }
        best
    };
    let farthest = |best: &[(f64, usize)]| -> Option<usize> {
        if best.iter().any(|b| b.0.is_infinite()) {
            return None; // cells in more than one piece: no single line
        }
        (0..best.len()).max_by(|&a, &b| best[a].0.total_cmp(&best[b].0).then(b.cmp(&a)))
    };
    let a = farthest(&chains(0))?;
    let from_a = chains(a);
    let b = farthest(&from_a)?;
    let mut line = vec![nodes[b]];
    let mut c = b;
    while c != a {
        c = from_a[c].1;
        line.push(nodes[c]);
    }
    if line.len() < 3 {
        return None;
    }
    // Smoothed: each inner vertex halfway to its neighbours' mean, twice.
    for _ in 0..2 {
        let prev = line.clone();
        for k in 1..line.len() - 1 {
            line[k] = 0.5 * prev[k] + 0.25 * (prev[k - 1] + prev[k + 1]);
        }
    }
    let axis = obb.axes.column(0).into_owned();
    let off_axis = line
        .iter()
        .map(|p| {
            let d = p - obb.center;
            (d - axis * d.dot(&axis)).norm()
        })
        .fold(0.0, f64::max);
    if off_axis <= CURVED_MM {
        return None;
    }
    let mut start = vec![0.0; line.len()];
    for k in 1..line.len() {
        start[k] = start[k - 1] + (line[k] - line[k - 1]).norm();
    }
    let last = line.len() - 2;
    let along: Vec<f64> = points
        .iter()
        .map(|p| {
            let mut best = (f64::INFINITY, 0.0);
            for k in 0..=last {
                let ab = line[k + 1] - line[k];
                let l2 = ab.norm_squared().max(1e-12);
                let raw = (p - line[k]).dot(&ab) / l2;
                let s = if k == 0 {
                    raw.min(1.0)
                } else if k == last {
                    raw.max(0.0)
                } else {
                    raw.clamp(0.0, 1.0)
                };
                let d2 = (p - line[k] - ab * s).norm_squared();
                if d2 < best.0 {
                    best = (d2, start[k] + s * l2.sqrt());
                }
            }
            best.1
        })
        .collect();
    let lo = along.iter().copied().fold(f64::INFINITY, f64::min);
    let hi = along.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    Some((along, lo, hi))
}

/// One station's crest among its `window` (indices into `t`) ranked by `h` (per window
/// point: its excess, or its rise above the face of normal `up`): the band of points within
/// 80 % of the highest, their mean weighted by (h / top)¹⁶ so that the points nearest the top
/// decide (a steep bead seen obliquely shows the scanner one flank only, even within the
/// band, and a plain mean leans onto it), snapped along the surface normal (`up`, or the
/// band's mean normal) to the band point least offset across it. Returns that point and the
/// bead's height there: the mean `h` of the three highest points within `CREST_RADIUS_MM`
/// (less noisy than any single point; few points lie on a narrow crest, so a percentile would
/// sit on the flanks).
fn crest_of(t: &TargetPoints<'_>, window: &[usize], h: &[f64], up: Option<Vector3<f64>>) -> Option<(usize, f64)> {
    let top = h.iter().copied().max_by(f64::total_cmp)?;
    let band: Vec<usize> = (0..window.len()).filter(|&k| h[k] >= 0.8 * top).collect();
    let (sum, weight) = band.iter().fold((Vector3::zeros(), 0.0), |(s, w), &k| {
        let r = (h[k] / top).powi(16);
        (s + t.points[window[k]] * r, w + r)
    });
    let c = if weight > 0.0 { sum / weight } else { t.points[window[*band.first()?]] };
    let n = up.unwrap_or_else(|| {
        band.iter().map(|&k| t.normals[window[k]]).sum::<Vector3<f64>>().try_normalize(1e-12).unwrap_or(Vector3::z())
    });
    let lateral = |k: usize| {
        let d = t.points[window[k]] - c;
        (d - n * d.dot(&n)).norm_squared()
    };
    let i = window[band.iter().copied().min_by(|&a, &b| lateral(a).total_cmp(&lateral(b)))?];
    let mut near: Vec<f64> = (0..window.len())
        .filter(|&j| (t.points[window[j]] - t.points[i]).norm_squared() <= CREST_RADIUS_MM * CREST_RADIUS_MM)
        .map(|j| h[j])
        .collect();
    near.sort_by(|a, b| b.total_cmp(a));
    let three = near.len().min(3);
    Some((i, near[..three].iter().sum::<f64>() / three.max(1) as f64))
}

/// The quarter of `points` (indices into `t`) with the lowest excess, lowest first (ties in
/// index order): a bead's toes.
fn lowest_quarter(t: &TargetPoints<'_>, mut points: Vec<usize>) -> Vec<usize> {
    points.sort_by(|&a, &b| t.excess[a].total_cmp(&t.excess[b]));
    points.truncate(points.len() / 4);
    points
}

/// The normal of the face a target's bead lies on: the one most of the target's lowest
/// quarter of points (by excess: its toes) share within 15°, from up to 24 candidates. Beside
/// a wall the points against the wall stand higher than the toes, so the face wins even at
/// stations where the bead crowds the wall. `None` for fewer than 8 points.
fn base_normal(t: &TargetPoints<'_>) -> Option<Vector3<f64>> {
    const CANDIDATES: usize = 24;
    if t.points.len() < 8 {
        return None;
    }
    let low = lowest_quarter(t, (0..t.points.len()).collect());
    let cos15 = 15f64.to_radians().cos();
    low.iter()
        .step_by(low.len().div_ceil(CANDIDATES))
        .map(|&c| t.normals[c])
        .max_by_key(|n| low.iter().filter(|&&j| t.normals[j].dot(n) >= cos15).count())
}

/// A bead beside a wall of the part (a fillet weld in a concave corner): where the wall is
/// nearer to a point than the face the bead lies on, the point's excess — its distance to the
/// nearest sample surface — is its distance to the wall, and the window's highest excess lies
/// between crest and wall, below and beside the crest. The face here: the mean normal of the
/// window's points within 15° of the target's `base` ([`base_normal`]), its level along that
/// normal the median foot (`p · n − e`) of those points; each point's rise is its height
/// above that level along that normal. `None` (the excess stands) unless some points' normals
/// are more than 30° off the face's and agree on one wall, the toes lie on the face, and the
/// highest rise exceeds the highest excess by 0.2 mm and 10 % — never on a face, a convex
/// edge (the points past it hang below the face), a concave fillet (its normals turn through
/// every angle), a bead running up the wall, or a curved base (its points fall away from the
/// tangent plane; where the normal turns by more than 15° along the bead, no window point
/// shares the target's and nothing changes).
fn rise_beside_a_wall(t: &TargetPoints<'_>, window: &[usize], base: Vector3<f64>) -> Option<(Vector3<f64>, Vec<f64>)> {
    let (cos15, cos30) = (15f64.to_radians().cos(), 30f64.to_radians().cos());
    let on_face: Vec<usize> = window.iter().copied().filter(|&j| t.normals[j].dot(&base) >= cos15).collect();
    if on_face.len() < 4 {
        return None;
    }
    let up = on_face.iter().map(|&j| t.normals[j]).sum::<Vector3<f64>>().try_normalize(1e-12)?;
    // A wall: the points off the face's normal by more than 30° lie against one plane (nine
    // in ten of their normals within 10° of their mean), and the bead's toes are mostly on the
    // face (fewer than three in four of the window's lowest quarter are against the wall). A
    // concave fillet turns its normals through every angle in between, and where the toes
    // are against the wall too, the bead runs up the wall itself: there the excess is the
    // height above the surface.
    let off: Vec<usize> = window.iter().copied().filter(|&j| t.normals[j].dot(&up) < cos30).collect();
    let wall = off.iter().map(|&j| t.normals[j]).sum::<Vector3<f64>>().try_normalize(1e-12)?;
    let cos10 = 10f64.to_radians().cos();
    let against = off.iter().filter(|&&j| t.normals[j].dot(&wall) >= cos10).count();
    let low = lowest_quarter(t, window.to_vec());
    let toes_off = low.iter().filter(|&&j| t.normals[j].dot(&up) < cos30).count();
    if against * 10 < off.len() * 9 || toes_off * 4 >= low.len() * 3 {
        return None;
    }
    let mut feet: Vec<f64> = on_face.iter().map(|&j| t.points[j].dot(&up) - t.excess[j]).collect();
    feet.sort_by(f64::total_cmp);
    let level = feet[feet.len() / 2];
    let rise: Vec<f64> = window.iter().map(|&j| t.points[j].dot(&up) - level).collect();
    let top_rise = rise.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let top_excess = window.iter().map(|&j| t.excess[j]).fold(f64::NEG_INFINITY, f64::max);
    (top_rise > top_excess + 0.2f64.max(0.1 * top_excess)).then_some((up, rise))
}

fn nearest(points: &[Vector3<f64>], c: Vector3<f64>) -> Option<usize> {
    (0..points.len()).min_by(|&a, &b| (points[a] - c).norm_squared().total_cmp(&(points[b] - c).norm_squared()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// Points of a straight bead along x on the plane z = 0 (normal +z), cross-section
    /// `h · profile(2|y| / w)`, 0.3 mm grid, height noise `sigma`, only the points above
    /// `threshold` (as the difference stage keeps them).
    fn bead(h: f64, w: f64, profile: impl Fn(f64) -> f64, sigma: f64, threshold: f64) -> (Vec<Vector3<f64>>, Vec<f64>) {
        let mut rng = Rng::new(4);
        let (mut points, mut excess) = (Vec::new(), Vec::new());
        for i in -100..=100 {
            for j in -20..=20 {
                let (x, y) = (f64::from(i) * 0.3, f64::from(j) * 0.3 * w / 4.0);
                let t = 2.0 * y.abs() / w;
                let e = if t < 1.0 { h * profile(t) } else { 0.0 } + sigma * rng.gaussian();
                if e > threshold {
                    points.push(Vector3::new(x, y, e));
                    excess.push(e);
                }
            }
        }
        (points, excess)
    }

    #[test]
    fn the_width_of_smooth_and_sharp_toed_beads() {
        let cos2 = |t: f64| (0.5 * std::f64::consts::PI * t).cos().powi(2);
        let parabola = |t: f64| 1.0 - t * t;
        // A circular segment, its center 0.44 radii below the base.
        let circle = |t: f64| ((1.0 - (0.9 * t).powi(2)).sqrt() - 0.19f64.sqrt()) / (1.0 - 0.19f64.sqrt());
        for (h, w) in [(1.5, 3.0), (1.0, 1.5), (3.0, 4.0), (0.8, 3.5), (0.4, 1.2)] {
            let width = |profile: &dyn Fn(f64) -> f64| {
                let (points, excess) = bead(h, w, profile, 0.03, 0.12);
                let normals = vec![Vector3::z(); points.len()];
                let t = TargetPoints { points: &points, excess: &excess, normals: &normals };
                let path = extract_path(&t, PathMode::Refined { spacing_mm: 2.5 });
                bead_width(&t, &path, 0.12).expect("a bead this size has a width")
            };
            let smooth = width(&cos2);
            assert!((smooth - w).abs() <= 0.15 * w, "cos² {h} × {w}: width {smooth:.3} mm");
            // Sharp toes: read wide, never narrow.
            for (kind, got) in [("parabola", width(&parabola)), ("circular segment", width(&circle))] {
                assert!(got >= w - 0.1 && got <= 1.75 * w, "{kind} {h} × {w}: width {got:.3} mm");
            }
        }
    }

    /// A tall bead seen obliquely: the scanner does not see its far flank below the point
    /// where its rays graze the section (here the flank at y > 0 below 85 % of the crest's
    /// height is missing, as a view 60° off the normal leaves a cos² bead about as high as
    /// wide). The width still comes from the seen flank and the crest, within
    /// 0.3 mm.
    #[test]
    fn a_bead_seen_from_one_side_keeps_its_width() {
        let cos2 = |t: f64| (0.5 * std::f64::consts::PI * t).cos().powi(2);
        for (h, w) in [(2.8, 3.4), (2.0, 2.2), (1.5, 3.8)] {
            let (all, all_excess) = bead(h, w, cos2, 0.03, 0.12);
            let (points, excess): (Vec<Vector3<f64>>, Vec<f64>) =
                all.into_iter().zip(all_excess).filter(|(p, e)| p.y <= 0.0 || *e >= 0.85 * h).unzip();
            let normals = vec![Vector3::z(); points.len()];
            let t = TargetPoints { points: &points, excess: &excess, normals: &normals };
            let path = extract_path(&t, PathMode::Refined { spacing_mm: 2.5 });
            let got = bead_width(&t, &path, 0.12).expect("a bead this size has a width");
            assert!((got - w).abs() <= 0.3, "{h} × {w} seen from one side: width {got:.3} mm");
        }
    }

    /// A U-shaped bead (two 15 mm legs 12 mm apart joined by a half circle): the box's long
    /// side runs along the legs, and a slab across it holds both legs, whose mean lies
    /// between them, 6 mm off the crest. Stations along the bead's own center line stay on
    /// the crest all the way round, in order, and reach both ends.
    #[test]
    fn a_curved_bead_is_followed_round_its_bend() {
        let (h, w, r, leg) = (1.5, 2.5, 6.0, 15.0);
        let mut crest: Vec<Vector3<f64>> = Vec::new();
        for k in 0..=150 {
            crest.push(Vector3::new(-r, -leg + f64::from(k) * 0.1, 0.0));
        }
        for k in 1..180 {
            let a = std::f64::consts::PI * (1.0 - f64::from(k) / 180.0);
            crest.push(Vector3::new(r * a.cos(), r * a.sin(), 0.0));
        }
        for k in 0..=150 {
            crest.push(Vector3::new(r, -f64::from(k) * 0.1, 0.0));
        }
        let off_crest = |p: &Vector3<f64>| {
            crest.iter().map(|c| (Vector3::new(p.x, p.y, 0.0) - c).norm()).fold(f64::INFINITY, f64::min)
        };
        let mut rng = Rng::new(9);
        let (mut points, mut excess) = (Vec::new(), Vec::new());
        for i in -35..=35 {
            for j in -55..=25 {
                let (x, y) = (f64::from(i) * 0.3, f64::from(j) * 0.3);
                let d = off_crest(&Vector3::new(x, y, 0.0));
                let e = if d < 0.5 * w { h * (std::f64::consts::PI * d / w).cos().powi(2) } else { 0.0 }
                    + 0.03 * rng.gaussian();
                if e > 0.12 {
                    points.push(Vector3::new(x, y, e));
                    excess.push(e);
                }
            }
        }
        let normals = vec![Vector3::z(); points.len()];
        let t = TargetPoints { points: &points, excess: &excess, normals: &normals };
        let path = extract_path(&t, PathMode::Refined { spacing_mm: 2.5 });
        assert!(path.len() >= 15, "{} path points", path.len());
        for (k, p) in path.iter().enumerate() {
            let off = off_crest(&p.position);
            assert!(off <= 0.4, "path point {k} at {:?} is {off:.2} mm off the crest", p.position);
        }
        // In order along the bead: consecutive points a station apart, never across the U.
        for pair in path.windows(2) {
            let step = (pair[1].position - pair[0].position).norm();
            assert!(step <= 4.0, "a step of {step:.2} mm between path points");
        }
        let ends = [path[0].position, path[path.len() - 1].position];
        for end in [crest[0], crest[crest.len() - 1]] {
            let reach = ends.iter().map(|e| (Vector3::new(e.x, e.y, 0.0) - end).norm()).fold(f64::INFINITY, f64::min);
            assert!(reach <= 2.5, "the path ends {reach:.2} mm from the bead's end at {end:?}");
        }
    }

    /// A bead in a concave corner, beside a wall of the part (a fillet weld): the wall
    /// (y = −1.7 mm, rising from the face z = 0) is nearer than the face to the points on the
    /// bead's wall side, so their excess is their distance to the wall and the highest excess
    /// lies beside the crest, 0.7 mm below it. The path still runs
    /// on the crest, with the crest's height and the base face's normal, and the width is the
    /// bead's.
    #[test]
    fn a_bead_beside_a_wall_keeps_its_crest_and_height() {
        let (h, w, wall) = (2.8, 2.6, -1.7);
        let cos2 = |t: f64| (0.5 * std::f64::consts::PI * t).cos().powi(2);
        let mut rng = Rng::new(11);
        let (mut points, mut excess, mut normals) = (Vec::new(), Vec::new(), Vec::new());
        for i in -80..=80 {
            for j in -40..=40 {
                let (x, y) = (f64::from(i) * 0.2, f64::from(j) * 0.05);
                if y <= wall {
                    continue;
                }
                let t = 2.0 * y.abs() / w;
                let z = if t < 1.0 { h * cos2(t) } else { 0.0 } + 0.02 * rng.gaussian();
                let to_wall = y - wall;
                let (e, n) = if z <= to_wall { (z, Vector3::z()) } else { (to_wall, Vector3::y()) };
                if e > 0.12 {
                    points.push(Vector3::new(x, y, z));
                    excess.push(e);
                    normals.push(n);
                }
            }
        }
        let top_excess = excess.iter().copied().fold(0.0, f64::max);
        assert!(top_excess < h - 0.5, "the wall must hide the crest's height from the excess ({top_excess:.2} mm)");
        let t = TargetPoints { points: &points, excess: &excess, normals: &normals };
        let path = extract_path(&t, PathMode::Refined { spacing_mm: 2.5 });
        assert!(path.len() >= 10, "{} path points", path.len());
        for (k, p) in path.iter().enumerate() {
            let off = (Vector3::new(0.0, p.position.y, p.position.z) - Vector3::new(0.0, 0.0, h)).norm();
            assert!(off <= 0.3, "path point {k} at {:?} is {off:.2} mm off the crest", p.position);
            assert!((p.excess_mm - h).abs() <= 0.1, "path point {k}: height {:.3} mm, the bead's {h}", p.excess_mm);
            assert!(p.normal.dot(&Vector3::z()) > 0.999, "path point {k}: normal {:?}", p.normal);
        }
        let got = bead_width(&t, &path, 0.12).expect("a bead this size has a width");
        assert!((got - w).abs() <= 0.3, "beside the wall: width {got:.3} mm, the bead's {w}");
    }
}
