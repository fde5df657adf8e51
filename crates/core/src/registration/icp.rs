//! Fine registration: ICP, coarse to fine.
//!
//! - Point-to-point, as the paper (sec. 3.4, Besl & McKay): closest points, closed-form
//!   registration of the *original* source to them, stop when the decrease of the mean
//!   square error `d_k − d_{k+1} < τ`.
//! - Point-to-plane (default): residual `nᵢ · (T pᵢ − sᵢ)` to the tangent plane of the
//!   nearest sample point, Tukey biweight with the level's correspondence distance as its
//!   scale (weld beads and outliers get no say), Gauss–Newton on the linearised motion.
//!   Converges in a few iterations to the noise floor where point-to-point on coarse voxels
//!   stalls at 0.2–0.5 mm.
//!
//! The scan (partial view) is the source and the sample (fuller) the target, so every scan
//! point on the part has a true partner. Levels: feature voxel → fine voxel with a shrinking
//! maximum correspondence distance. All sums are over fixed chunks added in order, so the
//! result does not depend on the thread count.

use nalgebra::{Matrix6, Rotation3, UnitQuaternion, Vector3, Vector6};
use rayon::prelude::*;

use crate::cloud::CellGrid;
use crate::math::{to_f32, to_point, to_vec, Iso3, Pt3};

use super::{rigid_fit, IcpMethod, RegistrationParams, SampleModel, ScanFeatures};

/// Result of [`refine`] or [`icp`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpResult {
    /// Refined `scan_from_sample`.
    pub scan_from_sample: Iso3,
    /// Iterations run (all levels).
    pub iterations: usize,
    /// Whether the last level stopped on its tolerance rather than the iteration cap.
    pub converged: bool,
    /// Correspondences used in the last iteration.
    pub correspondences: usize,
}

/// Settings of one ICP level.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct IcpSettings {
    /// Method.
    pub method: IcpMethod,
    /// Maximum correspondence distance (mm).
    pub max_distance_mm: f64,
    /// Iteration cap.
    pub max_iterations: usize,
    /// Point-to-point: stop when the MSE decreases by less than this (mm²) — the paper's τ.
    /// Point-to-plane: stop when the update moves points by less than this (mm) over the
    /// cloud's extent.
    pub tolerance: f64,
    /// Point-to-plane: anneal the Tukey scale (graduated, as GNC does): it starts at
    /// `max_distance_mm` and shrinks by 0.7 per iteration down to 4.685 × the residuals'
    /// robust σ (from their lower quartile), never below this floor (mm) nor a tenth of
    /// `max_distance_mm`. A bead's flank, a mixed pixel or an echo a few tenths of a mm off
    /// the surface then loses its say as the fit closes in, where a kernel the width of
    /// the correspondence distance lets it tilt the pose. The fit is not called converged
    /// before the scale has reached the end of its annealing. `None`: the scale stays
    /// `max_distance_mm`.
    pub anneal_to_mm: Option<f64>,
    /// Point-to-plane: the scanner origin of the source points, to weight each residual by
    /// the sensor's noise model — a triangulating sensor's range noise grows as range², and
    /// its component along the surface normal (the residual) does too, whatever the
    /// incidence — so weights go as range⁻⁴. `None`: equal weights.
    pub viewpoint: Option<[f64; 3]>,
    /// Point-to-plane: how much farther than `max_distance_mm` (as a share of it) a source
    /// point without a correspondence is searched, so that it is not searched again until
    /// the source has moved that far ([`FAR_SLACK`]); 0 searches every point every iteration.
    /// The same correspondences, and so the same result, either way.
    pub far_slack: f64,
}

impl IcpSettings {
    /// Settings with a fixed Tukey scale and equal weights.
    pub fn new(method: IcpMethod, max_distance_mm: f64, max_iterations: usize, tolerance: f64) -> Self {
        Self {
            method,
            max_distance_mm,
            max_iterations,
            tolerance,
            anneal_to_mm: None,
            viewpoint: None,
            far_slack: FAR_SLACK,
        }
    }
}

/// A target surface: points, unit normals (needed by point-to-plane) and their kd-tree.
pub struct Target<'a> {
    /// Points.
    pub points: &'a [[f32; 3]],
    /// Normals (same length) — may be empty for point-to-point.
    pub normals: &'a [[f32; 3]],
    /// kd-tree over `points`.
    pub index: &'a CellGrid,
    /// Typical distance between target points (mm): sizes the first, cheap search.
    pub spacing_mm: f64,
}

/// Runs one ICP level aligning `source` (scan frame) to `target` (sample frame), starting
/// from `scan_from_sample`.
pub fn icp(source: &[[f32; 3]], target: &Target<'_>, scan_from_sample: Iso3, s: &IcpSettings) -> IcpResult {
    match s.method {
        IcpMethod::PointToPlane if target.normals.len() == target.points.len() => {
            point_to_plane(source, target, scan_from_sample, s, None).0
        }
        _ => point_to_point(source, target, scan_from_sample, s),
    }
}

/// [`icp`] with a look at the pose (`scan_from_sample`) before every `every`-th iteration
/// (the first included): when `stop` says so, the fit ends there, with `true`. The same fit
/// as [`icp`] run `every` iterations at a time with the look between the runs (a fit with a
/// fixed kernel has no state but the pose), without starting the far points'
/// ([`IcpSettings::far_slack`]) bookkeeping afresh each time.
pub fn icp_watched(
    source: &[[f32; 3]],
    target: &Target<'_>,
    scan_from_sample: Iso3,
    s: &IcpSettings,
    every: usize,
    stop: &dyn Fn(&Iso3) -> bool,
) -> (IcpResult, bool) {
    match s.method {
        IcpMethod::PointToPlane if target.normals.len() == target.points.len() => {
            point_to_plane(source, target, scan_from_sample, s, Some((every.max(1), stop)))
        }
        _ => {
            let (mut pose, mut done) = (scan_from_sample, 0);
            let mut last = IcpResult { scan_from_sample, iterations: 0, converged: false, correspondences: 0 };
            while done < s.max_iterations {
                if stop(&pose) {
                    return (last, true);
                }
                let step = every.max(1).min(s.max_iterations - done);
                let r = point_to_point(source, target, pose, &IcpSettings { max_iterations: step, ..*s });
                (pose, done) = (r.scan_from_sample, done + r.iterations);
                last = IcpResult { iterations: done, ..r };
                if r.converged || r.iterations < step {
                    break;
                }
            }
            (last, false)
        }
    }
}

/// The coarse-to-fine schedule used by [`super::register`], at most `max_iterations` per
/// level.
pub fn refine(
    model: &SampleModel,
    feats: &ScanFeatures,
    start: Iso3,
    params: &RegistrationParams,
    max_iterations: usize,
) -> IcpResult {
    refine_levels(model, feats, start, params, max_iterations, Levels::All)
}

/// Which levels of [`refine`]'s schedule to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Levels {
    /// All three: feature level, then the fine level twice.
    All,
    /// The middle level alone (every other point of the ICP subset, at half the first
    /// level's correspondence distance): where a rival hypothesis lands well enough to tell
    /// whether it can compete, before the last level pins it down.
    Middle,
    /// The feature level and the middle one: [`Levels::All`] but for the last level, which
    /// the caller runs (or cuts short) once it has seen where these land.
    Head,
    /// The last level alone (the ICP subset at the inlier distance, weighted by the sensor's
    /// noise model, its kernel annealed to the residuals' noise).
    Last,
}

/// [`refine`] restricted to `levels`.
pub fn refine_levels(
    model: &SampleModel,
    feats: &ScanFeatures,
    start: Iso3,
    params: &RegistrationParams,
    max_iterations: usize,
    levels: Levels,
) -> IcpResult {
    let run = match levels {
        Levels::All => 0..3,
        Levels::Middle => 1..2,
        Levels::Head => 0..2,
        Levels::Last => 2..3,
    };
    let sc = model.scales;
    let d_in = feats.inlier_distance_mm;
    let coarse = Target {
        points: &model.feature_level.cloud.points,
        normals: model.feature_level.normals(),
        index: &model.feature_level.grid,
        spacing_mm: sc.voxel_mm,
    };
    let fine = Target {
        points: &model.fine.cloud.points,
        normals: model.fine.normals(),
        index: &model.fine.grid,
        spacing_mm: sc.fine_voxel_mm,
    };
    let tol: f64 = if params.icp == IcpMethod::PointToPoint { 1e-6 } else { 1e-4 };
    // Earlier levels only need to hand the next one a good start: looser tolerances and, for
    // the middle level, every other point. Tolerances are in µm-scale motion (see
    // `IcpSettings::tolerance`); the last level is the one that sets the accuracy.
    let half: Vec<[f32; 3]> = feats.icp_source.iter().step_by(2).copied().collect();
    // Voxel centroids pin the pose down to a few hundredths of their spacing, no better:
    // asked for 0.01 mm at a 2.3 mm voxel, the feature level cycled through the same three
    // steps of 0.013-0.031 from its 9th iteration to its cap of 20 (24 ms of a 37 ms ICP on
    // the 100k bench scene), and the next level's first step was 0.18 either way. Its motion
    // tolerance is therefore at least 2 % of its voxel.
    let coarse_tol = match params.icp {
        IcpMethod::PointToPlane => (100.0 * tol).max(0.02 * sc.voxel_mm),
        IcpMethod::PointToPoint => 100.0 * tol,
    };
    let levels: [(&[[f32; 3]], &Target<'_>, f64, f64); 3] = [
        (&feats.feature_level.cloud.points, &coarse, sc.icp_max_distance_mm, coarse_tol),
        (&half, &fine, (0.5 * sc.icp_max_distance_mm).max(d_in), 10.0 * tol),
        (&feats.icp_source, &fine, d_in, tol),
    ];
    let mut t = start;
    let mut iterations = 0;
    let mut last = None;
    for (level, (src, tgt, dmax, tolerance)) in levels.into_iter().enumerate() {
        if !run.contains(&level) {
            continue;
        }
        // The feature level can dither between voxel correspondences without meeting its
        // tolerance (50 iterations on one bench scene, after which the fine levels converged
        // in 3-4); it only hands the next level a start, so it gets at most 20.
        let max_iterations = if level == 0 { max_iterations.min(20) } else { max_iterations };
        // The last level, at the noise floor, weights by the sensor's noise model and anneals
        // its kernel down to the residuals' noise.
        let last_level = level == 2;
        let settings = IcpSettings {
            anneal_to_mm: last_level.then_some(0.0),
            viewpoint: last_level.then_some(params.viewpoint),
            ..IcpSettings::new(params.icp, dmax, max_iterations, tolerance)
        };
        let r = icp(src, tgt, t, &settings);
        iterations += r.iterations;
        t = r.scan_from_sample;
        last = Some(r);
    }
    IcpResult {
        scan_from_sample: t,
        iterations,
        converged: last.is_some_and(|r| r.converged),
        correspondences: last.map_or(0, |r| r.correspondences),
    }
}

const CHUNK: usize = 512;

/// Levenberg–Marquardt damping of the point-to-plane normal equations, relative to the mean
/// diagonal of each block: far below any direction a surface constrains (a groove's slide
/// shows at 10⁻³–10⁻²), far above one it leaves free (a plate's slide: the normals' noise
/// squared, 10⁻¹⁰ at 10⁻⁵ rad).
const DAMPING: f64 = 1e-6;

/// A correspondence of the point-to-plane ICP: (source index, target index, residual mm).
type Correspondence = (u32, u32, f64);

/// The default of [`IcpSettings::far_slack`]: how much farther than the correspondence distance (as a share of it) a source point without
/// a correspondence is searched, from the second iteration on: one with no target point even
/// there cannot gain a correspondence until the steps since have moved the source that far,
/// and is not searched again until then. The table and the fixture beside a part, half of a
/// realistic scan's fine level, otherwise search the whole correspondence ball every
/// iteration (the costliest query of all: nothing to stop it early), and the last level's 15
/// iterations spent most of their time there. The correspondences are the same as with a
/// search of every point every iteration.
const FAR_SLACK: f64 = 0.5;

/// A look at the pose every so many iterations that may end the fit ([`icp_watched`]).
type Watch<'w> = Option<(usize, &'w dyn Fn(&Iso3) -> bool)>;

fn point_to_plane(
    source: &[[f32; 3]],
    target: &Target<'_>,
    start: Iso3,
    s: &IcpSettings,
    watch: Watch<'_>,
) -> (IcpResult, bool) {
    let mut sample_from_scan = start.inverse();
    let dmax = s.max_distance_mm as f32;
    // Range weights relative to the mean range, so the Hessian keeps its scale.
    let weights: Option<Vec<f64>> = s.viewpoint.map(|vp| {
        let vp = Vector3::from(vp);
        let r2: Vec<f64> = source.iter().map(|q| (to_vec(q) - vp).norm_squared().max(1e-12)).collect();
        let mean = r2.iter().sum::<f64>() / r2.len().max(1) as f64;
        r2.iter().map(|&r| (mean / r).powi(2)).collect()
    });
    let mut converged = false;
    let mut used = 0;
    let mut it = 0;
    let mut scale = s.max_distance_mm;
    // Far points ([`IcpSettings::far_slack`]): per source point, the travel when it was last
    // found farther than `probe` from every target point (NaN: not known to be far).
    let slack = s.far_slack.max(0.0) * s.max_distance_mm;
    let probe = (s.max_distance_mm + slack) as f32;
    let mut far_at = vec![f64::NAN; source.len()];
    let mut travel = Travel::new(source, &sample_from_scan);
    while it < s.max_iterations {
        if let Some((every, stop)) = watch {
            if it % every == 0 && stop(&sample_from_scan.inverse()) {
                let r = IcpResult {
                    scan_from_sample: sample_from_scan.inverse(),
                    iterations: it,
                    converged: false,
                    correspondences: used,
                };
                return (r, true);
            }
        }
        let moved = travel.moved_mm;
        it += 1;
        // Pass 1: each point's correspondence and residual, chunk by chunk in order.
        let pairs: Vec<Vec<Correspondence>> = source
            .par_chunks(CHUNK)
            .zip(far_at.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(c, (chunk, far_at))| {
                chunk
                    .iter()
                    .zip(far_at.iter_mut())
                    .enumerate()
                    .filter_map(|(k, (q, far_at))| {
                        if moved - *far_at < slack {
                            return None;
                        }
                        let p = sample_from_scan.transform_point(&to_point(q));
                        let Some(nb) = target.index.nearest_within(&to_f32(&p), dmax) else {
                            if it > 1 && slack > 0.0 && target.index.nearest_within(&to_f32(&p), probe).is_none() {
                                *far_at = moved;
                            }
                            return None;
                        };
                        let nrm = to_vec(&target.normals[nb.index]);
                        let r = nrm.dot(&(p - to_point(&target.points[nb.index])));
                        Some(((c * CHUNK + k) as u32, nb.index as u32, r))
                    })
                    .collect()
            })
            .collect();
        // The Tukey scale: the correspondence distance, or annealed toward the noise: 4.685 σ
        // with σ from the lower quartile of |r| (a quarter of a Gaussian's |r| lie below
        // 0.3186 σ; beads and stray points, even a quarter of the view, do not move it).
        let mut annealed = true;
        if let Some(floor) = s.anneal_to_mm {
            let mut abs_r: Vec<f64> = pairs.iter().flatten().map(|p| p.2.abs()).collect();
            let sigma = if abs_r.is_empty() {
                0.0
            } else {
                let q = abs_r.len() / 4;
                *abs_r.select_nth_unstable_by(q, f64::total_cmp).1 / 0.3186
            };
            let end = (4.685 * sigma).max(floor).max(0.1 * s.max_distance_mm).min(s.max_distance_mm);
            if it > 1 {
                scale = (0.7 * scale).max(end);
            }
            annealed = scale <= end;
        }
        let c = scale;
        let c2 = c * c;
        // Pass 2: the weighted normal equations, summed per chunk and then in chunk order.
        let parts: Vec<(Matrix6<f64>, Vector6<f64>, usize, f64)> = pairs
            .par_iter()
            .map(|chunk| {
                let mut h = Matrix6::zeros();
                let mut g = Vector6::zeros();
                let mut n = 0;
                let mut reach2 = 0.0f64;
                for &(k, t, r) in chunk {
                    let u = r * r / c2;
                    if u >= 1.0 {
                        continue;
                    }
                    let w = (1.0 - u) * (1.0 - u) * weights.as_ref().map_or(1.0, |w| w[k as usize]);
                    let p = sample_from_scan.transform_point(&to_point(&source[k as usize]));
                    let nrm = to_vec(&target.normals[t as usize]);
                    let pxn = p.coords.cross(&nrm);
                    let j = Vector6::new(pxn.x, pxn.y, pxn.z, nrm.x, nrm.y, nrm.z);
                    h += j * j.transpose() * w;
                    g += j * (w * r);
                    n += 1;
                    reach2 = reach2.max(p.coords.norm_squared());
                }
                (h, g, n, reach2)
            })
            .collect();
        let (mut h, mut g, mut n, mut reach2) = (Matrix6::zeros(), Vector6::zeros(), 0, 0.0f64);
        for (ph, pg, pn, pr) in parts {
            h += ph;
            g += pg;
            n += pn;
            reach2 = reach2.max(pr);
        }
        used = n;
        if n < 6 {
            break;
        }
        // A whisper of damping (Levenberg–Marquardt, per block: rotation and translation
        // have different units), so that a direction the residuals do not constrain gets no
        // step rather than one set by the noise of the normals.
        let (rot, tra) = ((0..3).map(|i| h[(i, i)]).sum::<f64>(), (3..6).map(|i| h[(i, i)]).sum::<f64>());
        for i in 0..3 {
            h[(i, i)] += DAMPING * rot / 3.0;
            h[(i + 3, i + 3)] += DAMPING * tra / 3.0;
        }
        let Some(chol) = h.cholesky() else { break };
        let Some(x) = trust_region(chol.solve(&(-g)), reach2.sqrt(), s.max_distance_mm) else { break };
        let omega = Vector3::new(x[0], x[1], x[2]);
        let delta =
            Iso3::from_parts(Vector3::new(x[3], x[4], x[5]).into(), UnitQuaternion::from(Rotation3::new(omega)));
        sample_from_scan = delta * sample_from_scan;
        travel.step(&omega, &Vector3::new(x[3], x[4], x[5]));
        if annealed && omega.norm() * 100.0 + Vector3::new(x[3], x[4], x[5]).norm() < s.tolerance {
            converged = true;
            break;
        }
    }
    (
        IcpResult { scan_from_sample: sample_from_scan.inverse(), iterations: it, converged, correspondences: used },
        false,
    )
}

/// A bound on how far (mm) any source point has moved in the sample frame since a fit began:
/// each step turns the source by θ about the sample's origin and shifts it, moving a point
/// `|p|` from the origin by at most `θ·|p|` plus the shift, and `|p|` itself grows by at most
/// the travel so far.
struct Travel {
    /// The source's farthest point from the sample's origin at the start (mm).
    reach0_mm: f64,
    /// The bound so far (mm).
    moved_mm: f64,
}

impl Travel {
    /// No travel yet, for `source` (scan frame) at `sample_from_scan`.
    fn new(source: &[[f32; 3]], sample_from_scan: &Iso3) -> Self {
        let reach0_mm =
            source.iter().map(|q| sample_from_scan.transform_point(&to_point(q)).coords.norm()).fold(0.0, f64::max);
        Self { reach0_mm, moved_mm: 0.0 }
    }

    /// Adds a step: rotation vector `omega` (rad), then translation `shift` (mm).
    fn step(&mut self, omega: &Vector3<f64>, shift: &Vector3<f64>) {
        self.moved_mm += omega.norm() * (self.reach0_mm + self.moved_mm) + shift.norm();
    }
}

/// Caps a Gauss–Newton step `x` (rotation vector, then translation, in the sample frame) so
/// that it moves no correspondence farther than `max_move_mm` (`reach_mm`: the farthest
/// correspondence from the sample's origin, about which the step rotates). Correspondences
/// are searched within that distance, so a longer step is not supported by them: it comes
/// from a direction the residuals do not constrain (a plane alone leaves the slide along it
/// free), where a nearly singular system can send the pose anywhere.
/// `None` for a step that is not finite.
fn trust_region(x: Vector6<f64>, reach_mm: f64, max_move_mm: f64) -> Option<Vector6<f64>> {
    let moved = Vector3::new(x[0], x[1], x[2]).norm() * reach_mm + Vector3::new(x[3], x[4], x[5]).norm();
    if !moved.is_finite() {
        None
    } else if moved <= max_move_mm {
        Some(x)
    } else {
        Some(x * (max_move_mm / moved))
    }
}

fn point_to_point(source: &[[f32; 3]], target: &Target<'_>, start: Iso3, s: &IcpSettings) -> IcpResult {
    let mut sample_from_scan = start.inverse();
    let dmax = s.max_distance_mm as f32;
    let mut prev_mse = f64::INFINITY;
    let mut converged = false;
    let mut used = 0;
    let mut it = 0;
    while it < s.max_iterations {
        it += 1;
        // Step 1: closest points Y_k = C(P_k, X).
        let pairs: Vec<(Pt3, Pt3, f64)> = source
            .par_iter()
            .filter_map(|q| {
                let p = sample_from_scan.transform_point(&to_point(q));
                let nb = target.index.nearest_within(&to_f32(&p), dmax)?;
                Some((to_point(q), to_point(&target.points[nb.index]), 1.0))
            })
            .collect();
        used = pairs.len();
        // Step 2: registration of the original P_0 to Y_k; step 3: apply it.
        let Some(t) = rigid_fit(pairs.iter().copied()) else { break };
        sample_from_scan = t;
        let mse = pairs.iter().map(|(q, y, _)| (t * q - y).norm_squared()).sum::<f64>() / pairs.len().max(1) as f64;
        // Step 4: stop when d_k − d_{k+1} < τ.
        if (prev_mse - mse).abs() < s.tolerance {
            converged = true;
            break;
        }
        prev_mse = mse;
    }
    IcpResult { scan_from_sample: sample_from_scan.inverse(), iterations: it, converged, correspondences: used }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::{estimate_normals, KdIndex, NormalParams, PointCloud};
    use crate::rng::Rng;

    fn surface(n: usize, seed: u64) -> PointCloud {
        let mut rng = Rng::new(seed);
        let pts = (0..n)
            .map(|_| {
                let x = rng.range(-40.0, 40.0);
                let y = rng.range(-30.0, 30.0);
                [x as f32, y as f32, (5.0 * (x / 15.0).sin() * (y / 11.0).cos() + 0.01 * x * y) as f32]
            })
            .collect();
        let mut c = PointCloud::from_points(pts);
        let idx = KdIndex::new(&c.points);
        estimate_normals(&mut c, &idx, &NormalParams { viewpoint: [0.0, 0.0, 100.0], ..NormalParams::default() });
        c
    }

    /// `sample` with its normals as a target, searched through `index`.
    fn surface_target<'a>(sample: &'a PointCloud, index: &'a CellGrid) -> Target<'a> {
        Target { points: &sample.points, normals: sample.normals.as_deref().unwrap(), index, spacing_mm: 0.5 }
    }

    /// Source points far from the target are searched again only once the source has moved
    /// far enough to bring them into reach: with clutter above a curved surface, in reach and
    /// out of it, and far above it, the result is the one of a search of every point every
    /// iteration, to the bit.
    #[test]
    fn far_points_skipped_give_the_same_fit() {
        let sample = surface(40_000, 4);
        let index = CellGrid::new(&sample.points, 0.5);
        let target = surface_target(&sample, &index);
        // The surface's points seen from a pose turned 1.1° about y and raised 0.5 mm, and
        // clutter: points 1.0–1.45 mm above the surface near its x = −40 mm end, which the
        // turn lifts another 1.1–1.3 mm (most of them out of the 1.5 mm reach at the start, in
        // it at the end), and points far above, which the fit sets aside. (Points set aside
        // and brought back into reach: the next test.)
        let mut rng = Rng::new(5);
        let truth = Iso3::from_parts(
            Vector3::new(0.0, 0.0, 0.5).into(),
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.019),
        );
        let mut scan: Vec<[f32; 3]> = sample.points.iter().step_by(4).map(|p| to_f32(&(truth * to_point(p)))).collect();
        let seen = scan.len();
        for _ in 0..3000 {
            let (x, y) = (rng.range(-40.0, -30.0), rng.range(-30.0, 30.0));
            let z = 5.0 * (x / 15.0).sin() * (y / 11.0).cos() + 0.01 * x * y;
            scan.push(to_f32(&(truth * Pt3::new(x, y, z + rng.range(1.0, 1.45)))));
            scan.push([rng.range(-40.0, 40.0) as f32, rng.range(-30.0, 30.0) as f32, rng.range(20.0, 60.0) as f32]);
        }
        let settings = IcpSettings::new(IcpMethod::PointToPlane, 1.5, 30, 1e-6);
        let skipping = icp(&scan, &target, Iso3::identity(), &settings);
        let searching = icp(&scan, &target, Iso3::identity(), &IcpSettings { far_slack: 0.0, ..settings });
        assert_eq!(skipping.iterations, searching.iterations);
        assert_eq!(skipping.correspondences, searching.correspondences);
        assert_eq!(skipping.scan_from_sample, searching.scan_from_sample);
        // The clutter slab came into reach: more correspondences than the surface's own points.
        assert!(skipping.correspondences > seen, "{} of {seen}", skipping.correspondences);
    }

    /// Far points come back when the fit turns them into reach. A plane seen turned 1.1°
    /// about an axis through its near end, with two arms along that axis 300 mm out: the arms
    /// hold the step's turn to 0.005 rad (no correspondence may move farther than the reach),
    /// so the fit turns back over four steps, and the points 200–300 mm out, 4–6 mm off the
    /// plane at the start and 3–4.5 mm after the first step, are set aside at the second and
    /// must be searched again as the turn brings them in.
    #[test]
    fn far_points_come_back_when_the_fit_turns_them_into_reach() {
        let plane: Vec<[f32; 3]> = (0..160)
            .flat_map(|i| (0..310).map(move |j| [-10.0 + 2.0 * i as f32, -310.0 + 2.0 * j as f32, 0.0]))
            .collect();
        let normals = vec![[0.0f32, 0.0, 1.0]; plane.len()];
        let index = CellGrid::new(&plane, 2.0);
        let target = Target { points: &plane, normals: &normals, index: &index, spacing_mm: 2.0 };
        let strip = |x0: f64, x1: f64, y0: f64, y1: f64| -> Vec<Pt3> {
            let (nx, ny) = (((x1 - x0) / 2.0) as usize + 1, ((y1 - y0) / 2.0) as usize + 1);
            (0..nx)
                .flat_map(|i| (0..ny).map(move |j| Pt3::new(x0 + 2.0 * i as f64, y0 + 2.0 * j as f64, 0.0)))
                .collect()
        };
        let near = strip(0.0, 60.0, -20.0, 20.0);
        let far = strip(200.0, 300.0, -20.0, 20.0);
        let arms = [strip(0.0, 0.0, 250.0, 300.0), strip(0.0, 0.0, -300.0, -250.0)].concat();
        let turn = Iso3::from_parts(Vector3::zeros().into(), UnitQuaternion::from_axis_angle(&Vector3::y_axis(), 0.02));
        let scan: Vec<[f32; 3]> = [&near[..], &far, &arms].concat().iter().map(|p| to_f32(&(turn * p))).collect();
        let settings = IcpSettings::new(IcpMethod::PointToPlane, 1.5, 30, 1e-6);
        let skipping = icp(&scan, &target, Iso3::identity(), &settings);
        let searching = icp(&scan, &target, Iso3::identity(), &IcpSettings { far_slack: 0.0, ..settings });
        assert_eq!(skipping, searching);
        // Every point found its plane in the end, the far ones too, and the turn is undone.
        assert_eq!(skipping.correspondences, scan.len());
        assert!(skipping.iterations >= 4, "{} iterations", skipping.iterations);
        let left = (skipping.scan_from_sample.rotation * turn.rotation.inverse()).angle();
        assert!(left < 1e-6, "{left} rad left");
    }

    /// A watched fit is the fit run a few iterations at a time with the look between the
    /// runs: the same pose where the look stops it, and where it does not.
    #[test]
    fn a_watched_fit_is_the_fit_in_steps() {
        let sample = surface(40_000, 6);
        let index = CellGrid::new(&sample.points, 0.5);
        let target = surface_target(&sample, &index);
        let truth = Iso3::from_parts(
            Vector3::new(0.8, -0.6, 0.4).into(),
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), 0.03),
        );
        let scan: Vec<[f32; 3]> = sample.points.iter().step_by(8).map(|p| to_f32(&(truth * to_point(p)))).collect();
        let settings = IcpSettings::new(IcpMethod::PointToPlane, 3.0, 15, 1e-6);
        let off = |pose: &Iso3| (pose.translation.vector - truth.translation.vector).norm();
        for near_mm in [0.05, 0.0] {
            let stop = |pose: &Iso3| off(pose) <= near_mm;
            let (watched, stopped) = icp_watched(&scan, &target, Iso3::identity(), &settings, 3, &stop);
            let (mut pose, mut done, mut stepped_stop) = (Iso3::identity(), 0, false);
            while done < settings.max_iterations {
                if stop(&pose) {
                    stepped_stop = true;
                    break;
                }
                let step = 3.min(settings.max_iterations - done);
                let r = icp(&scan, &target, pose, &IcpSettings { max_iterations: step, ..settings });
                (pose, done) = (r.scan_from_sample, done + r.iterations);
                if r.converged || r.iterations < step {
                    break;
                }
            }
            assert_eq!(stopped, stepped_stop, "near {near_mm}");
            assert_eq!(stopped, near_mm > 0.0, "near {near_mm}: the look stops the fit only when asked to");
            let apart = (watched.scan_from_sample.inverse() * pose).translation.vector.norm();
            assert!(apart < 1e-9, "near {near_mm}: {apart} mm apart");
        }
    }

    /// The travel bound holds every point's motion over a run of turns and shifts, also far
    /// from the origin, where a small turn moves a point most; and for steps that keep one
    /// direction, as a fit's do, it is close to the farthest point's motion.
    #[test]
    fn the_travel_bound_holds_every_points_motion() {
        let mut rng = Rng::new(9);
        let start: Vec<[f32; 3]> = (0..500).map(|_| [0, 1, 2].map(|_| rng.range(-300.0, 300.0) as f32)).collect();
        for steady in [false, true] {
            let mut pose = Iso3::identity();
            let mut travel = Travel::new(&start, &pose);
            let (omega0, shift0) = (Vector3::new(0.004, -0.002, 0.003), Vector3::new(0.2, 0.1, -0.3));
            for _ in 0..40 {
                let (omega, shift) = if steady {
                    (omega0, shift0)
                } else {
                    (
                        Vector3::new(rng.range(-0.01, 0.01), rng.range(-0.01, 0.01), rng.range(-0.01, 0.01)),
                        Vector3::new(rng.range(-0.5, 0.5), rng.range(-0.5, 0.5), rng.range(-0.5, 0.5)),
                    )
                };
                pose = Iso3::from_parts(shift.into(), UnitQuaternion::from(Rotation3::new(omega))) * pose;
                travel.step(&omega, &shift);
                let farthest = start.iter().map(|q| (pose * to_point(q) - to_point(q)).norm()).fold(0.0, f64::max);
                assert!(farthest <= travel.moved_mm, "{farthest} > {}", travel.moved_mm);
                if steady {
                    assert!(travel.moved_mm < 1.5 * farthest, "{} for {farthest}", travel.moved_mm);
                }
            }
        }
    }

    /// Two beads 0.8 mm high within the last level's correspondence distance: with the
    /// kernel at that distance they tilt the pose; with the kernel annealed to the noise
    /// they get no say.
    #[test]
    fn the_annealed_kernel_keeps_beads_from_tilting_the_pose() {
        let sample = surface(40_000, 2);
        let index = CellGrid::new(&sample.points, 0.5);
        let target = surface_target(&sample, &index);
        let truth = Iso3::new(Vector3::new(0.0, 0.0, 400.0), Vector3::new(0.01, 0.02, 0.0));
        let mut rng = Rng::new(9);
        let normals = sample.normals.as_deref().unwrap();
        let scan: Vec<[f32; 3]> = sample
            .points
            .iter()
            .zip(normals)
            .step_by(4)
            .map(|(p, n)| {
                // Two beads across the view, 4 mm wide and 0.8 mm high (cos² profiles).
                let bead = |x0: f32| {
                    let u = (p[0] - x0) / 2.0;
                    if u.abs() < 1.0 {
                        0.8 * (u * std::f32::consts::FRAC_PI_2).cos().powi(2)
                    } else {
                        0.0
                    }
                };
                let lift = f64::from(bead(20.0) + bead(32.0)) + 0.02 * rng.gaussian();
                let q = [p[0] + n[0] * lift as f32, p[1] + n[1] * lift as f32, p[2] + n[2] * lift as f32];
                to_f32(&(truth * to_point(&q)))
            })
            .collect();
        let fixed = IcpSettings::new(IcpMethod::PointToPlane, 1.2, 50, 1e-6);
        let annealed = IcpSettings { anneal_to_mm: Some(0.0), viewpoint: Some([0.0; 3]), ..fixed };
        // As in `refine`: the level before runs with the fixed kernel, and has been pulled
        // by the beads when the last one starts.
        let before = icp(&scan, &target, truth, &fixed).scan_from_sample;
        let err = |s: &IcpSettings| {
            let r = icp(&scan, &target, before, s);
            crate::math::rms_between(&sample.points, &r.scan_from_sample, &truth)
        };
        let (e_fixed, e_annealed) = (err(&fixed), err(&annealed));
        assert!(e_annealed < 0.01, "annealed kernel: {e_annealed} mm off");
        assert!(e_fixed > 5.0 * e_annealed, "fixed kernel {e_fixed} mm, annealed {e_annealed} mm");
        // From a rough start (a feature-level pose) it closes in on the same pose.
        let rough = truth * Iso3::new(Vector3::new(0.4, -0.3, 0.5), Vector3::new(0.004, -0.003, 0.002));
        let r = icp(&scan, &target, rough, &annealed);
        let e_rough = crate::math::rms_between(&sample.points, &r.scan_from_sample, &truth);
        assert!(e_rough < 0.01, "from a rough start: {e_rough} mm off");
    }

    /// A plate alone constrains only the motion across it: the slide along it and the turn
    /// about its normal rest on the normals' noise (here 10⁻⁵ rad), and the normal equations
    /// are nearly singular there. Damped, with steps capped at the correspondence distance,
    /// the pose stays put along the plate; undamped and uncapped this fit ended 250 mm away
    /// (and one on a real scene 3·10¹¹ mm away).
    #[test]
    fn a_plate_alone_does_not_send_the_pose_away() {
        let mut rng = Rng::new(4);
        let points: Vec<[f32; 3]> = (0..20_000)
            .map(|_| [rng.range(-40.0, 40.0) as f32, rng.range(-30.0, 30.0) as f32, (0.01 * rng.gaussian()) as f32])
            .collect();
        let normals: Vec<[f32; 3]> = (0..points.len())
            .map(|_| {
                let n = Vector3::new(1e-5 * rng.gaussian(), 1e-5 * rng.gaussian(), 1.0).normalize();
                [n.x as f32, n.y as f32, n.z as f32]
            })
            .collect();
        let index = CellGrid::new(&points, 0.5);
        let target = Target { points: &points, normals: &normals, index: &index, spacing_mm: 0.5 };
        let scan: Vec<[f32; 3]> = points.iter().step_by(4).map(|p| [p[0] + 0.3, p[1] - 0.2, p[2] + 0.4]).collect();
        let s = IcpSettings { anneal_to_mm: Some(0.0), ..IcpSettings::new(IcpMethod::PointToPlane, 1.5, 60, 1e-9) };
        let r = icp(&scan, &target, Iso3::identity(), &s);
        let moved = r.scan_from_sample.translation.vector;
        // Across the plate the offset is found; along it, the pose stays where the scan is.
        assert!((moved.z - 0.4).abs() < 0.01, "across the plate: {moved:?}");
        assert!(moved.xy().norm() < 5.0 && r.scan_from_sample.rotation.angle() < 0.1, "{:?}", r.scan_from_sample);
    }

    #[test]
    fn both_methods_recover_an_exactly_known_transform() {
        let sample = surface(20_000, 1);
        let index = CellGrid::new(&sample.points, 0.5);
        let truth = Iso3::new(Vector3::new(0.8, -0.5, 0.6), Vector3::new(0.02, -0.015, 0.03));
        // The scan is the sample seen through the truth: exact correspondences exist.
        let scan: Vec<[f32; 3]> = sample.points.iter().step_by(3).map(|p| to_f32(&(truth * to_point(p)))).collect();
        let target = surface_target(&sample, &index);
        for method in [IcpMethod::PointToPlane, IcpMethod::PointToPoint] {
            let s = IcpSettings::new(method, 3.0, 100, 1e-9);
            let r = icp(&scan, &target, Iso3::identity(), &s);
            let err = crate::math::rms_between(&sample.points, &r.scan_from_sample, &truth);
            assert!(err < 1e-3, "{method:?}: {err} mm after {} iterations", r.iterations);
        }
    }
}
