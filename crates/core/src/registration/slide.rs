//! The slide search: a pose that point-to-plane ICP cannot pin down along some direction is
//! searched along it by the points it explains.
//!
//! A view of mostly flat faces (a plate's top and the floor of its pocket, with the walls
//! seen edge-on) constrains the pose weakly along those faces: point-to-plane residuals
//! measure only along the normals, so the few points that tell the right pose from one slid
//! a few mm along the faces — floor points past the end of the pocket, the rim — carry no
//! gradient, and a robust kernel discards them as outliers. ICP then stops wherever the
//! coarse stage left the slide (2–8 mm off on such views), and from the true pose it slides
//! there too: both are minima.
//!
//! The weak directions are the eigenvectors of the point-to-plane information matrix
//! `Σ JᵀJ`, `J = [(p − c) × n / L, n]` (rotations about the matched points' centroid `c`,
//! scaled by their RMS radius `L` so a unit step moves points by ~1 mm), whose eigenvalues
//! are a small fraction of the largest. Over the span of their translations a grid of poses
//! is scored by the number of ICP points the sample explains — within two fine voxels of a
//! sample point and near its tangent plane, which the slid pose's stray floor points are
//! not. A second, far grid at a step of one feature voxel reaches slides by most of a
//! pocket's length (a housing's coarse pose 11 mm along it), and its best cells are searched
//! again at the fine step about themselves. The best cells are refined by the last ICP
//! level, and the best of those is kept only if it explains clearly more than the start at
//! the noise floor.
//!
//! Every sum is a count, every order fixed: the result is the same at any thread count.

use nalgebra::{Matrix6, SymmetricEigen, Translation3, Vector3, Vector6};
use rayon::prelude::*;

use super::{icp, quality, RegistrationParams, SampleModel, ScanFeatures};
use crate::math::{to_f32, to_point, to_vec, Iso3, Pt3};

/// The search runs when the weakest eigenvalue is below this fraction of the largest: the
/// views that slid had 1.2–3.4 %.
const SEARCH_BELOW: f64 = 0.05;

/// Then the directions whose eigenvalues are below this fraction of the largest span the
/// search (a slide of 8 mm had its two translations at 3.4 % and 6.3 %).
const WEAK_RATIO: f64 = 0.15;

/// Weak directions searched at most (a slide within a plate's plane is two translations and
/// a turn about its normal).
const MAX_WEAK: usize = 3;

/// The coarse grid's step, in fine voxels.
const COARSE_STEP_FINE: f64 = 2.0;

/// How far the grid reaches along each direction, in feature voxels.
const REACH_VOXELS: f64 = 3.0;

/// How far the far grid reaches along each direction, in feature voxels (its step is one):
/// a housing's coarse pose slid 11 mm along its pocket, past the near grid.
const WIDE_REACH_VOXELS: f64 = 8.0;

/// Best grid cells (a step and a half apart, each explaining more than the pose itself)
/// refined by the last ICP level.
const PEAKS: usize = 2;

/// Iterations of that refinement: its kernel anneals from the inlier distance to the noise
/// in about eight.
const REFINE_ITERATIONS: usize = 12;

/// The grid's tolerance off the tangent plane, in inlier distances.
const GRID_TOLERANCE: f64 = 0.5;

/// Points the grid is scored on (an even subset of the ICP points).
const SEARCH_POINTS: usize = 1500;

/// The found pose must explain this share of the ICP points more than the start (and at
/// least [`MIN_GAIN_POINTS`]), after its refinement.
const MIN_GAIN: f64 = 0.005;

/// See [`MIN_GAIN`].
const MIN_GAIN_POINTS: usize = 20;

/// The weak directions of `scan_from_sample` over `points` (scan frame): the unit
/// eigenvectors `(ω L, t)` (sample frame) whose eigenvalues are below [`WEAK_RATIO`] of the
/// largest, weakest first — none unless the weakest is below [`SEARCH_BELOW`].
fn weak_directions(model: &SampleModel, points: &[[f32; 3]], scan_from_sample: &Iso3, d_in: f32) -> Vec<Vector6<f64>> {
    let normals = model.fine.normals();
    if normals.is_empty() {
        return Vec::new();
    }
    let inv = scan_from_sample.inverse();
    let matched: Vec<(Pt3, Vector3<f64>)> = points
        .par_chunks(4096)
        .flat_map_iter(|chunk| {
            chunk.iter().filter_map(move |q| {
                let p = inv.transform_point(&to_point(q));
                let nb = model.fine.grid.nearest_within(&to_f32(&p), d_in)?;
                Some((p, to_vec(&normals[nb.index])))
            })
        })
        .collect();
    if matched.len() < 30 {
        return Vec::new();
    }
    let n = matched.len() as f64;
    let c = Pt3::from(matched.iter().map(|(p, _)| p.coords).sum::<Vector3<f64>>() / n);
    let l = (matched.iter().map(|(p, _)| (p - c).norm_squared()).sum::<f64>() / n).sqrt().max(1e-6);
    let mut h = Matrix6::zeros();
    for (p, nrm) in &matched {
        let a = (p - c).cross(nrm) / l;
        let j = Vector6::new(a.x, a.y, a.z, nrm.x, nrm.y, nrm.z);
        h += j * j.transpose();
    }
    let e = SymmetricEigen::new(h);
    let max = e.eigenvalues.max();
    if max.is_nan() || max <= 0.0 || e.eigenvalues.min() >= SEARCH_BELOW * max {
        return Vec::new();
    }
    let mut order: Vec<usize> = (0..6).filter(|&i| e.eigenvalues[i] < WEAK_RATIO * max).collect();
    order.sort_by(|&a, &b| e.eigenvalues[a].total_cmp(&e.eigenvalues[b]));
    order.truncate(MAX_WEAK);
    order.into_iter().map(|i| e.eigenvectors.column(i).into_owned()).collect()
}

/// `scan_from_sample` with the scan moved by `t` (mm) in the sample frame.
fn shifted(scan_from_sample: &Iso3, t: &Vector3<f64>) -> Iso3 {
    (Translation3::from(*t) * scan_from_sample.inverse()).inverse()
}

/// Points of `points` (scan frame) the sample explains under `scan_from_sample`: within two
/// fine voxels of a sample point and within `tau` mm of its tangent plane. Parallel over
/// chunks.
fn explained(model: &SampleModel, points: &[[f32; 3]], scan_from_sample: &Iso3, tau: f64) -> usize {
    points.par_chunks(4096).map(|chunk| explained_serial(model, chunk, scan_from_sample, tau)).sum()
}

/// [`explained`] on one thread (the grid search runs its poses in parallel).
fn explained_serial(model: &SampleModel, points: &[[f32; 3]], scan_from_sample: &Iso3, tau: f64) -> usize {
    explained_over(model, points, scan_from_sample, tau, 0)
}

/// [`explained_serial`], exact where the count exceeds `floor`; once the points left cannot
/// lift it above `floor`, the count so far (at most `floor`) is returned. The grid keeps only
/// cells above the start's count, and most cells of a grid miss the scan well before the end.
fn explained_over(model: &SampleModel, points: &[[f32; 3]], scan_from_sample: &Iso3, tau: f64, floor: usize) -> usize {
    let explains = quality::explains(model, scan_from_sample, (2.0 * model.scales.fine_voxel_mm) as f32, tau);
    let mut count = 0;
    for (k, q) in points.iter().enumerate() {
        count += usize::from(explains(q));
        if count + (points.len() - k - 1) <= floor {
            break;
        }
    }
    count
}

/// `points` in an order that spreads consecutive points over the whole set (a fixed
/// multiplicative permutation), so that a grid cell that misses one region of the scan misses
/// within its first points.
fn spread(points: Vec<[f32; 3]>) -> Vec<[f32; 3]> {
    let n = points.len();
    if n < 3 {
        return points;
    }
    // A step near n / φ coprime to n visits every index once.
    let mut step = ((n as f64) * 0.618_033_988_75) as usize;
    while gcd(step, n) != 1 {
        step += 1;
    }
    (0..n).map(|i| points[(i * step) % n]).collect()
}

/// Greatest common divisor.
fn gcd(mut a: usize, mut b: usize) -> usize {
    while b != 0 {
        (a, b) = (b, a % b);
    }
    a
}

/// What [`unslide`] found.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Unslid {
    /// The better pose: the last ICP level's result from the best grid cell.
    pub icp: icp::IcpResult,
    /// ICP points explained at the start and at the better pose.
    pub explained: (usize, usize),
}

/// The translations of the weak directions: an orthonormal basis (sample frame) of at most
/// two of them, weakest first. A weak direction that is mostly a turn adds nothing; the
/// refinement that follows the search sets the turn.
fn slide_basis(dirs: &[Vector6<f64>]) -> Vec<Vector3<f64>> {
    let mut basis: Vec<Vector3<f64>> = Vec::new();
    for d in dirs {
        let mut t = Vector3::new(d[3], d[4], d[5]);
        for b in &basis {
            t -= b * b.dot(&t);
        }
        if t.norm() >= 0.5 && basis.len() < 2 {
            basis.push(t.normalize());
        }
    }
    basis
}

/// The best cells of a square grid of translations `center + (i, j) · step` (`|i|, |j| ≤ n`,
/// along the first `dims` ≤ 2 directions), scored by `score`: at most `keep` cells a step and
/// a half apart, each scoring more than `floor`, the highest first (among equals the cell
/// nearer the centre; a fixed order).
fn grid_peaks(
    dims: usize,
    center: [f64; 2],
    step: f64,
    n: i64,
    floor: usize,
    keep: usize,
    score: &(dyn Fn(&[f64; 2]) -> usize + Sync),
) -> Vec<[f64; 2]> {
    let axis = |k: usize| if k < dims { -n..=n } else { 0..=0 };
    let cells: Vec<[f64; 2]> = axis(0)
        .flat_map(|i| axis(1).map(move |j| [center[0] + i as f64 * step, center[1] + j as f64 * step]))
        .collect();
    let mut scored: Vec<([f64; 2], usize)> = cells.par_iter().map(|u| (*u, score(u))).collect();
    let from = |u: &[f64; 2]| (u[0] - center[0]).abs() + (u[1] - center[1]).abs();
    scored.sort_by(|a, b| b.1.cmp(&a.1).then(from(&a.0).total_cmp(&from(&b.0))));
    let mut peaks: Vec<[f64; 2]> = Vec::new();
    for (u, count) in &scored {
        if peaks.len() == keep || *count <= floor {
            break;
        }
        if peaks.iter().all(|p| (p[0] - u[0]).abs().max((p[1] - u[1]).abs()) > 1.5 * step) {
            peaks.push(*u);
        }
    }
    peaks
}

/// Searches the weak directions of `scan_from_sample` for a pose that explains clearly more
/// of the scan's ICP points (see the module docs): a grid of translations over their span,
/// scored on an even subset, the best cells refined by the last ICP level and scored on all.
/// `None` when the pose has no weak direction or no better pose was found: the pose stands.
pub fn unslide(
    model: &SampleModel,
    feats: &ScanFeatures,
    scan_from_sample: &Iso3,
    params: &RegistrationParams,
) -> Option<Unslid> {
    let pts = &feats.icp_source;
    let d_in = feats.inlier_distance_mm;
    let basis = slide_basis(&weak_directions(model, pts, scan_from_sample, d_in as f32));
    if basis.is_empty() {
        return None;
    }
    let noise = quality::noise_floor(model, pts, scan_from_sample, d_in);
    let tau = (3.0 * noise).max(0.5 * model.scales.fine_voxel_mm).min(d_in);
    let step = COARSE_STEP_FINE * model.scales.fine_voxel_mm;
    let near = (REACH_VOXELS * model.scales.voxel_mm / step).floor() as i64;
    // Far slides, a step of a feature voxel: the best far cells are then searched at the fine
    // step about themselves, so a slide by a pocket's length lands as close as a near one.
    let wide = model.scales.voxel_mm;
    let far = (WIDE_REACH_VOXELS * model.scales.voxel_mm / wide).floor() as i64;
    let half = (wide / step).ceil() as i64;
    // A point farther from the sample at the start than any cell moves it (along each of at
    // most two directions) plus the reach of `explains` is explained by no cell: left out, it
    // changes no count, and the cells that miss the scan stop sooner (a fixture beside the
    // part held 42 % of the subset on the realistic bench scene).
    let per_axis = (near as f64 * step).max(far as f64 * wide + half as f64 * step);
    let reach = (std::f64::consts::SQRT_2 * per_axis + 2.0 * model.scales.fine_voxel_mm) as f32;
    let inv = scan_from_sample.inverse();
    let few = spread(
        pts.par_iter()
            .step_by(pts.len().div_ceil(SEARCH_POINTS).max(1))
            .filter(|q| model.fine.grid.nearest_within(&to_f32(&inv.transform_point(&to_point(q))), reach).is_some())
            .copied()
            .collect(),
    );
    let at = |u: &[f64; 2]| shifted(scan_from_sample, &basis.iter().zip(u).map(|(b, x)| b * *x).sum());
    // The grid scores at a looser tolerance: a cell near the right pose but turned a little
    // (the grid moves only along translations) still stands out.
    let tau_grid = tau.max(GRID_TOLERANCE * d_in);
    let here = explained_serial(model, &few, &at(&[0.0, 0.0]), tau_grid);
    // Cells at or below the start are never kept: their counts need not be exact.
    let score = |u: &[f64; 2]| explained_over(model, &few, &at(u), tau_grid, here);
    let mut peaks = grid_peaks(basis.len(), [0.0, 0.0], step, near, here, PEAKS, &score);
    for c in grid_peaks(basis.len(), [0.0, 0.0], wide, far, here, PEAKS, &score) {
        if c[0].abs().max(c[1].abs()) <= near as f64 * step {
            continue; // the near grid covered it
        }
        peaks.extend(grid_peaks(basis.len(), c, step, half, here, 1, &score));
    }
    if peaks.is_empty() {
        return None;
    }
    let start = explained(model, pts, scan_from_sample, tau);
    let gain = ((MIN_GAIN * pts.len() as f64).ceil() as usize).max(MIN_GAIN_POINTS);
    let mut best: Option<Unslid> = None;
    for u in peaks {
        let r = icp::refine_levels(model, feats, at(&u), params, REFINE_ITERATIONS, icp::Levels::Last);
        let after = explained(model, pts, &r.scan_from_sample, tau);
        if after >= start + gain && best.is_none_or(|b| after > b.explained.1) {
            best = Some(Unslid { icp: r, explained: (start, after) });
        }
    }
    best
}
