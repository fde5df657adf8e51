//! The Detect job: registration → gate → difference → targets → paths.

use std::time::Instant;

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::cloud::mixed::{mixed_among, MixedParams};
use crate::cloud::{FastMap, PointCloud};
use crate::math::{to_point, to_vec};
use crate::registration::{register, GateFailure, Registration, RegistrationError, RegistrationParams, SampleModel};

use super::{
    bead_width, difference, euclidean_clusters, extract_path, min_volume_obb, ClusterParams, DifferenceParams,
    PathMode, PathPoint, PointClass, TargetPoints,
};

/// Least default difference threshold (mm). Below the noise the residuals still have
/// tails — facets and creases of CAD parts, voxels straddling an edge — and over 312 random
/// scenes (`examples/sweep.rs -- 24 1000`) a 0.05 mm floor let 17 clusters of them, 0.10–0.14
/// mm high, 25–49 points each, through as targets.
pub const MIN_DIFFERENCE_MM: f64 = 0.15;

/// Detect parameters. `None` values are derived from the data; [`DetectResult::scales`]
/// reports what was used.
#[derive(Debug, Clone, PartialEq)]
pub struct DetectParams {
    /// Registration (and gate) settings.
    pub registration: RegistrationParams,
    /// Height above the sample surface (mm) that counts as extra material.
    /// Default: 4 × the registration's noise floor ([`Quality::noise_mm`](crate::registration::Quality::noise_mm):
    /// noise of both clouds plus registration error, robust to bead flanks and mixed pixels),
    /// at least [`MIN_DIFFERENCE_MM`]; without a noise floor, 4 × the inlier RMSE.
    pub difference_threshold_mm: Option<f64>,
    /// Lateral margin (mm) beyond the sample's support. Default 3 × the fine voxel.
    pub support_margin_mm: Option<f64>,
    /// Heights above this (mm) are clutter, not material. Default 10.
    pub max_height_mm: f64,
    /// A scan point counts against the sample only where the sample faces the scanner with an
    /// incidence below `acos(min_facing_cos)` (see [`DifferenceParams::min_facing_cos`]).
    /// Default 0.05 (87°: beyond the ~85° a scanner sees at all, so no face it measures is
    /// excluded).
    pub min_facing_cos: f64,
    /// Clustering distance (mm). Default max(3 × scan spacing, 0.5 mm).
    pub cluster_distance_mm: Option<f64>,
    /// Minimum points per target. Default: the points of 4 mm² of surface, at least 10.
    pub min_cluster_points: Option<usize>,
    /// Minimum longest side of a target's box (mm). Default 2.
    pub min_cluster_extent_mm: f64,
    /// Path extraction.
    pub path: PathMode,
}

impl Default for DetectParams {
    fn default() -> Self {
        Self {
            registration: RegistrationParams::default(),
            difference_threshold_mm: None,
            support_margin_mm: None,
            max_height_mm: 10.0,
            min_facing_cos: 0.05,
            cluster_distance_mm: None,
            min_cluster_points: None,
            min_cluster_extent_mm: 2.0,
            path: PathMode::Refined { spacing_mm: 2.5 },
        }
    }
}

/// Why Detect gave no targets.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum DetectError {
    /// The input could not be registered at all.
    #[error(transparent)]
    Registration(#[from] RegistrationError),
    /// The registration is not trustworthy: no path is produced from it.
    #[error("{failure}")]
    Unreliable {
        /// Which criterion failed.
        failure: GateFailure,
        /// The registration that was refused (for diagnosis).
        registration: Box<Registration>,
    },
    /// The caller asked to stop (deadline passed or client gone) after `stage`.
    #[error("cancelled after the {stage} stage")]
    Cancelled {
        /// The last stage that completed.
        stage: &'static str,
    },
    /// A parameter is out of range.
    #[error("parameter {field}: {reason}")]
    BadParameter {
        /// Field name.
        field: &'static str,
        /// What is allowed.
        reason: &'static str,
    },
}

/// One machining target.
#[derive(Debug, Clone, PartialEq)]
pub struct MachiningTarget {
    /// Path points in the scan frame, in path order.
    pub path: Vec<PathPoint>,
    /// Difference points in the target.
    pub points: usize,
    /// Largest excess height (mm).
    pub max_excess_mm: f64,
    /// Longest side of the target's box (mm).
    pub length_mm: f64,
    /// Width of the bead at its toes (mm), from a cross-section fitted across the path
    /// ([`super::path::bead_width`]); 0 when the target is too small to fit one.
    pub width_mm: f64,
    /// Indices of the target's scan points (into the input scan).
    pub indices: Vec<usize>,
}

/// Scales the inspection used (mm).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct InspectScales {
    /// Difference threshold.
    pub difference_threshold_mm: f64,
    /// Support margin.
    pub support_margin_mm: f64,
    /// Clustering distance.
    pub cluster_distance_mm: f64,
    /// Minimum points per target.
    pub min_cluster_points: usize,
}

/// Stage timings of Detect (ms); registration stages are in the registration.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct DetectTimings {
    /// Difference cloud.
    pub difference_ms: f64,
    /// Clustering and paths.
    pub targets_ms: f64,
    /// Everything.
    pub total_ms: f64,
}

/// Result of [`detect`].
#[derive(Debug, Clone, PartialEq)]
pub struct DetectResult {
    /// The registration (passed the gate).
    pub registration: Registration,
    /// Targets, largest first.
    pub targets: Vec<MachiningTarget>,
    /// Scan points classified as extra material.
    pub difference_points: usize,
    /// Scan points classified as missing material.
    pub missing_points: usize,
    /// Scan points outside the sample's support.
    pub outside_points: usize,
    /// Scan points above the surface that are mixed pixels, returns between a near and a far
    /// surface along rays that graze a silhouette ([`crate::cloud::mixed`]): not material
    /// (NaN in `height_mm`).
    pub mixed_points: usize,
    /// Signed deviation of every scan point from the registered sample surface (mm, scan
    /// order; positive = extra material), NaN where the point is not on the part (outside
    /// the sample's support: clutter, table, beyond an edge). The deviation map.
    pub height_mm: Vec<f32>,
    /// Scales used.
    pub scales: InspectScales,
    /// Timings.
    pub timings: DetectTimings,
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Runs Detect: registers `model` to `scan` (scanner frame, full resolution), refuses when
/// the gate fails, and returns the machining targets with their paths.
///
/// A defect-free scan gives zero targets.
///
/// # Errors
/// [`DetectError::Registration`] for unusable input, [`DetectError::Unreliable`] when the
/// registration fails the gate, [`DetectError::BadParameter`] for out-of-range overrides.
pub fn detect(model: &SampleModel, scan: &PointCloud, params: &DetectParams) -> Result<DetectResult, DetectError> {
    detect_cancellable(model, scan, params, &|| false)
}

/// [`detect`] that asks `stop` between stages (after registration, after the difference
/// cloud) and returns [`DetectError::Cancelled`] when it says so — for a service whose client
/// went away or whose deadline passed.
pub fn detect_cancellable(
    model: &SampleModel,
    scan: &PointCloud,
    params: &DetectParams,
    stop: &(dyn Fn() -> bool + Sync),
) -> Result<DetectResult, DetectError> {
    let t0 = Instant::now();
    for (field, v) in [
        ("difference_threshold_mm", params.difference_threshold_mm),
        ("support_margin_mm", params.support_margin_mm),
        ("cluster_distance_mm", params.cluster_distance_mm),
        ("max_height_mm", Some(params.max_height_mm)),
    ] {
        if let Some(x) = v {
            if !(x.is_finite() && x > 0.0) {
                return Err(DetectError::BadParameter { field, reason: "must be a positive number of mm" });
            }
        }
    }
    if stop() {
        return Err(DetectError::Cancelled { stage: "start" });
    }
    let registration = register(model, scan, &params.registration)?;
    if stop() {
        return Err(DetectError::Cancelled { stage: "registration" });
    }
    if let Err(failure) = params.registration.gate.check(&registration.quality) {
        return Err(DetectError::Unreliable { failure, registration: Box::new(registration) });
    }
    let spacing = registration.scan_spacing_mm.max(1e-3);
    let scales = InspectScales {
        difference_threshold_mm: params.difference_threshold_mm.unwrap_or_else(|| {
            let q = &registration.quality;
            (4.0 * if q.noise_mm > 0.0 { q.noise_mm } else { q.inlier_rmse_mm }).max(MIN_DIFFERENCE_MM)
        }),
        support_margin_mm: params.support_margin_mm.unwrap_or(3.0 * model.scales.fine_voxel_mm),
        cluster_distance_mm: params.cluster_distance_mm.unwrap_or((3.0 * spacing).max(0.5)),
        min_cluster_points: params.min_cluster_points.unwrap_or(((4.0 / (spacing * spacing)).ceil() as usize).max(10)),
    };

    let t = Instant::now();
    let mut diff = difference(
        model,
        &scan.points,
        &registration.scan_from_sample,
        &DifferenceParams {
            threshold_mm: scales.difference_threshold_mm,
            support_margin_mm: scales.support_margin_mm,
            max_height_mm: params.max_height_mm,
            viewpoint: params.registration.viewpoint,
            min_facing_cos: params.min_facing_cos,
            support_plane: registration.support_planes.first().copied(),
            support_tolerance_mm: registration.support_tolerance_mm,
        },
    );
    // A veil of mixed pixels hanging from a silhouette stands above the surface behind it
    // like material; the rays tell it apart.
    let mixed_points = drop_mixed(&mut diff, &scan.points, params.registration.viewpoint, spacing, &scales);
    let difference_ms = ms(t);
    if stop() {
        return Err(DetectError::Cancelled { stage: "difference" });
    }

    let t = Instant::now();
    let extra_pts: Vec<[f32; 3]> = diff.extra.iter().map(|&i| scan.points[i]).collect();
    // Clusters down to a fragment's size: a low bead shows the threshold only along a thin
    // band of its crest, which noise and dropouts cut into pieces smaller than a target.
    // Those pieces count only where they continue a full target (below).
    let fragment_points = (scales.min_cluster_points / FRAGMENT_SHARE).max(MIN_FRAGMENT_POINTS);
    let clusters = euclidean_clusters(
        &extra_pts,
        &ClusterParams {
            distance_mm: scales.cluster_distance_mm,
            min_points: fragment_points.min(scales.min_cluster_points),
        },
    );
    // A surface crossing a voxel holds about (edge / spacing)² points: half of that marks
    // one; silhouette returns are a point or two per voxel.
    let surface_count = (scales.cluster_distance_mm / spacing).powi(2);
    let clutter =
        ClutterGrid::new(scan, &diff.class, scales.cluster_distance_mm, (0.5 * surface_count).ceil().max(3.0) as u32);
    let rot = registration.scan_from_sample.rotation;
    let vp = Vector3::from(params.registration.viewpoint);
    // A target from its scan points (with their positions and box length): normals, path
    // and width.
    let build_target = |indices: Vec<usize>, points: Vec<Vector3<f64>>, length_mm: f64| -> MachiningTarget {
        let excess: Vec<f64> = indices.iter().map(|&i| f64::from(diff.height_mm[i])).collect();
        let normals: Vec<Vector3<f64>> = indices
            .par_iter()
            .map(|&i| {
                let q = to_point(&scan.points[i]);
                // The difference stage already found the nearest sample point.
                let n = diff
                    .nearest
                    .get(i)
                    .and_then(|&s| model.fine.normals().get(s as usize))
                    .map_or_else(|| (vp - q.coords).normalize(), |n| rot * to_vec(n));
                let n = n.try_normalize(1e-12).unwrap_or(Vector3::z());
                if n.dot(&(vp - q.coords)) < 0.0 {
                    -n
                } else {
                    n
                }
            })
            .collect();
        let target_points = TargetPoints { points: &points, excess: &excess, normals: &normals };
        let path = extract_path(&target_points, params.path);
        let width_mm = bead_width(&target_points, &path, scales.difference_threshold_mm).unwrap_or(0.0);
        let max_excess_mm = excess.iter().copied().fold(0.0, f64::max);
        MachiningTarget { path, points: indices.len(), max_excess_mm, length_mm, width_mm, indices }
    };
    let mut targets = Vec::new();
    let mut fragments = Vec::new();
    for cluster in clusters {
        let full = cluster.len() >= scales.min_cluster_points;
        let indices: Vec<usize> = cluster.iter().map(|&k| diff.extra[k]).collect();
        // A difference region that runs into out-of-support geometry (a table or fixture
        // meeting the part) is clutter, not material on the part.
        let external = clutter.external_near(&indices, &scan.points);
        let touching = indices.par_iter().filter(|&&i| clutter.touches(&scan.points[i], &external)).count();
        if touching * 10 >= indices.len() {
            continue;
        }
        let points: Vec<Vector3<f64>> = indices.iter().map(|&i| to_vec(&scan.points[i])).collect();
        let Some(obb) = min_volume_obb(&points) else { continue };
        let length = 2.0 * obb.half_extents.x;
        if !full {
            fragments.push(build_target(indices, points, length));
        } else if length >= params.min_cluster_extent_mm {
            targets.push(build_target(indices, points, length));
        }
    }
    // A bead a specular spot, a crease or a dip below the threshold cuts in two is one bead:
    // pieces that continue each other end to end are one target with one path — two
    // targets, or a target and a fragment too small to stand alone.
    let rebuild = |indices: Vec<usize>| {
        let points: Vec<Vector3<f64>> = indices.iter().map(|&i| to_vec(&scan.points[i])).collect();
        let length = min_volume_obb(&points).map_or(0.0, |o| 2.0 * o.half_extents.x);
        build_target(indices, points, length)
    };
    loop {
        if let Some((a, b)) = continuing_pair(&targets) {
            let mut indices = std::mem::take(&mut targets[a].indices);
            indices.extend(std::mem::take(&mut targets[b].indices));
            targets.remove(b.max(a));
            targets.remove(b.min(a));
            targets.push(rebuild(indices));
        } else if let Some((a, f)) =
            (0..targets.len()).find_map(|a| fragments.iter().position(|f| continued_by(&targets[a], f)).map(|f| (a, f)))
        {
            let mut indices = std::mem::take(&mut targets[a].indices);
            indices.extend(fragments.swap_remove(f).indices);
            targets.swap_remove(a);
            targets.push(rebuild(indices));
        } else {
            break;
        }
    }
    targets.sort_by_key(|x| std::cmp::Reverse(x.points));
    let targets_ms = ms(t);
    Ok(DetectResult {
        registration,
        targets,
        difference_points: diff.extra.len(),
        missing_points: diff.missing,
        outside_points: diff.outside,
        mixed_points,
        height_mm: diff
            .height_mm
            .iter()
            .zip(&diff.class)
            .map(|(&h, &c)| if matches!(c, PointClass::Outside | PointClass::Mixed) { f32::NAN } else { h })
            .collect(),
        scales,
        timings: DetectTimings { difference_ms, targets_ms, total_ms: ms(t0) },
    })
}

/// A fragment (a cluster too small to be a target, joined to one it continues) holds at
/// least this share of a target's least point count …
const FRAGMENT_SHARE: usize = 4;
/// … and at least this many points.
const MIN_FRAGMENT_POINTS: usize = 5;

/// Largest gap (mm) between the path ends of two fragments of one bead: a dropout patch
/// (up to 6 mm across) and the end stations' inset on either side.
const MERGE_GAP_MM: f64 = 8.0;

/// Two targets whose paths continue each other (see [`continuing`]), the first found.
fn continuing_pair(targets: &[MachiningTarget]) -> Option<(usize, usize)> {
    (0..targets.len())
        .find_map(|a| ((a + 1)..targets.len()).find(|&b| continuing(&targets[a], &targets[b])).map(|b| (a, b)))
}

/// Does one end of `a`'s path continue into one end of `b`'s: within [`MERGE_GAP_MM`], the
/// gap within 30° of both ends' outward tangents, the two heading the same way within 45°,
/// less than half a bead width (at least 1 mm) aside of their mean heading, and bead
/// heights within a factor 2?
fn continuing(a: &MachiningTarget, b: &MachiningTarget) -> bool {
    let (ha, hb) = (median_height(a), median_height(b));
    if a.path.is_empty() || b.path.is_empty() || !(ha > 0.0 && hb > 0.0) || ha > 2.0 * hb || hb > 2.0 * ha {
        return false;
    }
    // (position, outward tangent) of both ends of a path.
    let ends = |t: &MachiningTarget| {
        let (first, last) = (t.path[0], t.path[t.path.len() - 1]);
        [(first.position, -first.tangent), (last.position, last.tangent)]
    };
    let aside = (0.5 * a.width_mm.max(b.width_mm)).max(1.0);
    let cos30 = 30f64.to_radians().cos();
    let cos45 = 45f64.to_radians().cos();
    ends(a).iter().any(|&(pa, ta)| {
        ends(b).iter().any(|&(pb, tb)| {
            let gap = pb - pa;
            let len = gap.norm();
            if len > MERGE_GAP_MM {
                return false;
            }
            if len < 1e-9 {
                return true;
            }
            // Aside of the line the two ends share (their mean heading).
            let heading = (ta - tb).try_normalize(1e-12).unwrap_or(ta);
            let lateral = (gap - heading * gap.dot(&heading)).norm();
            gap.dot(&ta) >= cos30 * len && -gap.dot(&tb) >= cos30 * len && -ta.dot(&tb) >= cos45 && lateral <= aside
        })
    })
}

/// Does `fragment` continue one end of `target`'s path? As [`continuing`]; or, for a
/// fragment no longer than twice the bead's width (whose own box may lie across the bead),
/// its path's mean within [`MERGE_GAP_MM`] of the end, within 30° of its outward tangent,
/// less than half a bead width (at least 1 mm) aside of it, at a height within a factor 2.
fn continued_by(target: &MachiningTarget, fragment: &MachiningTarget) -> bool {
    if continuing(target, fragment) {
        return true;
    }
    if target.path.is_empty() || fragment.path.is_empty() || fragment.length_mm > 2.0 * target.width_mm {
        return false;
    }
    let (ht, hf) = (median_height(target), median_height(fragment));
    if !(ht > 0.0 && hf > 0.0) || ht > 2.0 * hf || hf > 2.0 * ht {
        return false;
    }
    let centre = fragment.path.iter().map(|p| p.position).sum::<Vector3<f64>>() / fragment.path.len() as f64;
    let (first, last) = (target.path[0], target.path[target.path.len() - 1]);
    let aside = (0.5 * target.width_mm).max(1.0);
    let cos30 = 30f64.to_radians().cos();
    [(first.position, -first.tangent), (last.position, last.tangent)].iter().any(|&(end, out)| {
        let gap = centre - end;
        let len = gap.norm();
        let lateral = (gap - out * gap.dot(&out)).norm();
        len <= MERGE_GAP_MM && gap.dot(&out) >= cos30 * len && lateral <= aside
    })
}

/// The median excess height (mm) of a target's path points.
fn median_height(t: &MachiningTarget) -> f64 {
    let mut h: Vec<f64> = t.path.iter().map(|p| p.excess_mm).collect();
    h.sort_by(f64::total_cmp);
    h.get(h.len() / 2).copied().unwrap_or(0.0)
}

/// Reclassifies the mixed pixels among the extra-material points of `diff` as
/// [`PointClass::Mixed`] and returns their count: a point nearer by more than the difference
/// threshold and two scan spacings within 1.5 spacings of its ray and 15° of it (the
/// organized captures' default), and fewer than 3 neighbours within two spacings, where a
/// surface has about 12.
fn drop_mixed(
    diff: &mut super::difference::Difference,
    points: &[[f32; 3]],
    viewpoint: [f64; 3],
    spacing_mm: f64,
    scales: &InspectScales,
) -> usize {
    let s = spacing_mm as f32;
    let mixed = mixed_among(
        points,
        &diff.extra,
        &MixedParams {
            viewpoint: viewpoint.map(|v| v as f32),
            lateral_mm: 1.5 * s,
            min_depth_mm: (2.0 * s).max(scales.difference_threshold_mm as f32),
            max_angle_deg: 15.0,
            neighbour_radius_mm: 2.0 * s,
            min_neighbours: 3,
        },
    );
    let mut kept = Vec::with_capacity(diff.extra.len());
    for (&i, &m) in diff.extra.iter().zip(&mixed) {
        if m {
            diff.class[i] = PointClass::Mixed;
            diff.height_mm[i] = 0.0;
        } else {
            kept.push(i);
        }
    }
    let dropped = diff.extra.len() - kept.len();
    diff.extra = kept;
    dropped
}

/// Voxels (edge = cluster distance) holding at least `min_count` out-of-support scan points:
/// where a surface the sample does not explain (a table, a fixture) lies, not the sparse
/// mixed pixels and multipath returns along the part's silhouettes and corners.
struct ClutterGrid {
    cells: FastMap<u64, u32>,
    inv: f64,
}

impl ClutterGrid {
    fn new(scan: &PointCloud, class: &[PointClass], cell_mm: f64, min_count: u32) -> Self {
        let inv = 1.0 / cell_mm.max(1e-6);
        let maps: Vec<FastMap<u64, u32>> = scan
            .points
            .par_chunks(1 << 16)
            .zip(class.par_chunks(1 << 16))
            .map(|(ps, cs)| {
                let mut m: FastMap<u64, u32> = FastMap::default();
                for (p, c) in ps.iter().zip(cs) {
                    if *c == PointClass::Outside {
                        *m.entry(Self::key(Self::coords(p, inv))).or_default() += 1;
                    }
                }
                m
            })
            .collect();
        let mut cells: FastMap<u64, u32> = FastMap::default();
        for m in maps {
            for (k, n) in m {
                *cells.entry(k).or_default() += n;
            }
        }
        cells.retain(|_, n| *n >= min_count);
        Self { cells, inv }
    }

    fn coords(p: &[f32; 3], inv: f64) -> [i64; 3] {
        [0, 1, 2].map(|k| (f64::from(p[k]) * inv).floor() as i64)
    }

    /// Packs cell coordinates (21 bits each around 0, clamped: ±1 M cells is ±500 m at the
    /// smallest cluster distance).
    fn key(c: [i64; 3]) -> u64 {
        let f = |v: i64| (v.clamp(-(1 << 20), (1 << 20) - 1) + (1 << 20)) as u64;
        (f(c[0]) << 42) | (f(c[1]) << 21) | f(c[2])
    }

    /// The 27 cells around (and including) cell `k`.
    fn around(k: [i64; 3]) -> impl Iterator<Item = [i64; 3]> {
        (-1..=1)
            .flat_map(move |dx| (-1..=1).flat_map(move |dy| (-1..=1).map(move |dz| [k[0] + dx, k[1] + dy, k[2] + dz])))
    }

    /// The clutter cells next to the difference region `indices` (into `points`) that belong
    /// to a surface reaching away from it: from each, the connected clutter cells are walked
    /// until [`EXTERNAL_CELLS`] of them lie more than [`REGION_REACH`] cells from every cell
    /// of the region. A fixture's or a table's face runs on; the unexplained fringe of a
    /// tall bead itself (its flanks beyond the part's edge, its grazing sides) does not, and
    /// must not make the bead look like clutter.
    fn external_near(&self, indices: &[usize], points: &[[f32; 3]]) -> FastMap<u64, ()> {
        let mut external: FastMap<u64, ()> = FastMap::default();
        if self.cells.is_empty() {
            return external;
        }
        // The region's cells, each once (a cell holds many of its points).
        let mut region: FastMap<u64, ()> = FastMap::default();
        let mut region_cells: Vec<[i64; 3]> = Vec::new();
        for &i in indices {
            let c = Self::coords(&points[i], self.inv);
            if region.insert(Self::key(c), ()).is_none() {
                region_cells.push(c);
            }
        }
        let near_region = |c: [i64; 3]| {
            let r = REGION_REACH;
            (-r..=r).any(|dx| {
                (-r..=r).any(|dy| (-r..=r).any(|dz| region.contains_key(&Self::key([c[0] + dx, c[1] + dy, c[2] + dz]))))
            })
        };
        let mut settled: FastMap<u64, ()> = FastMap::default();
        // The clutter cells next to the region, each once.
        let seeds: Vec<[i64; 3]> = {
            let mut seen: FastMap<u64, ()> = FastMap::default();
            region_cells
                .iter()
                .flat_map(|&r| Self::around(r))
                .filter(|&c| {
                    let k = Self::key(c);
                    self.cells.contains_key(&k) && seen.insert(k, ()).is_none()
                })
                .collect()
        };
        for &seed in &seeds {
            if settled.contains_key(&Self::key(seed)) {
                continue;
            }
            // Breadth-first over connected clutter cells, bounded.
            let mut queue = std::collections::VecDeque::from([seed]);
            let mut visited: Vec<[i64; 3]> = vec![seed];
            let mut seen: FastMap<u64, ()> = FastMap::default();
            seen.insert(Self::key(seed), ());
            let mut away = 0usize;
            while let Some(c) = queue.pop_front() {
                if !near_region(c) {
                    away += 1;
                    if away >= EXTERNAL_CELLS {
                        break;
                    }
                }
                if visited.len() >= WALK_CELLS {
                    break;
                }
                for n in Self::around(c) {
                    let k = Self::key(n);
                    if self.cells.contains_key(&k) && seen.insert(k, ()).is_none() {
                        visited.push(n);
                        queue.push_back(n);
                    }
                }
            }
            let reaches_away = away >= EXTERNAL_CELLS || visited.len() >= WALK_CELLS;
            for c in visited {
                let k = Self::key(c);
                settled.insert(k, ());
                if reaches_away {
                    external.insert(k, ());
                }
            }
        }
        // A fringe is thin beside the region it borders. Unexplained cells next to a tenth
        // of the region's own are a surface the pose does not explain right there — the
        // walls of a feature a near-twin pose misplaced — and count as clutter too.
        if seeds.len() * 10 >= region_cells.len() {
            for c in seeds {
                external.insert(Self::key(c), ());
            }
        }
        external
    }

    /// Does `p` lie next to one of the `external` clutter cells?
    fn touches(&self, p: &[f32; 3], external: &FastMap<u64, ()>) -> bool {
        if external.is_empty() {
            return false;
        }
        Self::around(Self::coords(p, self.inv)).any(|c| external.contains_key(&Self::key(c)))
    }
}

/// Clutter cells more than [`REGION_REACH`] cells from a difference region that make the
/// clutter next to it a surface of its own (see [`ClutterGrid::external_near`]).
const EXTERNAL_CELLS: usize = 8;

/// Cells (Chebyshev) around a difference region within which unexplained points are its own
/// fringe.
const REGION_REACH: i64 = 2;

/// Clutter cells walked at most from one seed.
const WALK_CELLS: usize = 4096;
