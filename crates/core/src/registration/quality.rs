//! Registration quality (fitness, inlier RMSE) and the gate that turns it into a verdict.

use rayon::prelude::*;

use crate::math::{to_f32, to_point, to_vec, Iso3};

use super::SampleModel;

/// Quality of a registration at a given inlier distance.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Quality {
    /// Fraction of scan points (fine level) with a registered-sample point within the
    /// inlier distance. The scan is the partial view, so a correct registration of a clean
    /// scan is near 1.
    pub fitness: f64,
    /// Fitness over the scan points near the registered sample only (a sample point within
    /// [`NEAR_SAMPLE_MM`]): a table or a fixture in view lowers [`Quality::fitness`] with the
    /// pose right, not this. 0 when nothing is near.
    pub local_fitness: f64,
    /// RMS point-to-plane distance (mm) of the inliers to the sample surface — at the noise
    /// floor when the registration is right.
    pub inlier_rmse_mm: f64,
    /// RMS point-to-point distance (mm) of the inliers (includes the sample's spacing).
    pub point_rmse_mm: f64,
    /// Inlier count.
    pub inliers: usize,
    /// Scan points considered.
    pub points: usize,
    /// Inlier distance used (mm).
    pub inlier_distance_mm: f64,
    /// Fitness of the best clearly different pose found (after its own ICP), if any.
    pub runner_up_fitness: Option<f64>,
    /// RMS offset (mm) of the sample between that pose and the chosen one.
    pub runner_up_offset_mm: Option<f64>,
    /// Inlier RMSE (mm) of that pose, on the chosen pose's scale.
    pub runner_up_rmse_mm: Option<f64>,
    /// The scan points that pose and the chosen one explain apart at the noise floor
    /// ([`exclusive_inliers`]).
    pub runner_up_exclusive: Option<Exclusive>,
    /// When that pose differs from the chosen one by a symmetry of the sample
    /// ([`super::SampleSymmetry`]), the symmetry's self-fitness: at
    /// [`super::EXACT_SYMMETRY`] or more no scan can tell the two apart (one answer); below,
    /// only the feature that breaks the symmetry can, where the scan shows it.
    pub runner_up_twin: Option<f64>,
    /// Fraction of the judged scan points that lie behind the registered sample's visible
    /// surface (a scanner cannot see through material; see `visibility`). 0 when not measured.
    pub see_through: f64,
    /// Share of the registered sample's visible surface (angular bins, see `visibility`) the
    /// scan covers. 1 when not measured.
    pub support: f64,
    /// Share of the registered sample's visible surface in its largest connected region that
    /// the scan sees straight through (points only behind it; see `visibility`). 0 when not
    /// measured.
    pub see_through_region: f64,
    /// Noise floor of the fit (mm): a robust σ (1.4826 × the median absolute point-to-plane
    /// residual) of the inliers among single scan points, so that weld-bead flanks and mixed
    /// pixels within the inlier distance do not inflate it as they do the RMSE. (Heights are
    /// measured along the sample normal: a triangulating sensor's range error grows as
    /// 1 / cos θ with the incidence, its component along the normal does not.) 0 when not
    /// measured.
    pub noise_mm: f64,
    /// Share of the scan's fine level on a support plane (the table the part lies on, see
    /// [`super::support`]), set aside before registration: the fitness figures are over the
    /// rest. 0 when none was found.
    pub support_plane: f64,
}

impl Quality {
    /// Share of the scan points that are not the part: those on the support plane, and of
    /// the rest those farther than [`NEAR_SAMPLE_MM`] from the registered sample (a fixture,
    /// other objects) — what the part cannot explain at any pose.
    pub fn clutter(&self) -> f64 {
        let off_sample =
            if self.local_fitness > 0.0 { (1.0 - self.fitness / self.local_fitness).clamp(0.0, 1.0) } else { 0.0 };
        let s = self.support_plane.clamp(0.0, 1.0);
        s + (1.0 - s) * off_sample
    }
}

/// Points (of the ICP subset of the scan) that one of two twin poses must explain beyond twice
/// the other's own to be told apart from it: a boss that breaks a housing's half-turn symmetry
/// showed as 7.
pub const TWIN_POINTS: usize = 5;

/// Reach (mm) of [`Quality::local_fitness`]: scan points farther than this from every
/// registered sample point are clutter, whatever the pose.
pub const NEAR_SAMPLE_MM: f64 = 5.0;

/// Measures [`Quality::noise_mm`] of `scan_from_sample` over `scan` (scan frame): the robust
/// σ of the point-to-plane residuals of the points with a sample point within
/// `inlier_distance_mm`. 0 without inliers or normals.
pub fn noise_floor(model: &SampleModel, scan: &[[f32; 3]], scan_from_sample: &Iso3, inlier_distance_mm: f64) -> f64 {
    let normals = model.fine.normals();
    if normals.is_empty() {
        return 0.0;
    }
    let sample_from_scan = scan_from_sample.inverse();
    let d_in = inlier_distance_mm as f32;
    let mut r: Vec<f32> = scan
        .par_chunks(4096)
        .flat_map_iter(|chunk| {
            chunk.iter().filter_map(move |q| {
                let p = sample_from_scan.transform_point(&to_point(q));
                let nb = model.fine.grid.nearest_within(&to_f32(&p), d_in)?;
                let n = to_vec(normals.get(nb.index)?);
                let s = to_point(&model.fine.cloud.points[nb.index]);
                Some(n.dot(&(p - s)).abs() as f32)
            })
        })
        .collect();
    if r.is_empty() {
        return 0.0;
    }
    let mid = r.len() / 2;
    let (_, m, _) = r.select_nth_unstable_by(mid, f32::total_cmp);
    1.4826 * f64::from(*m)
}

/// Measures `scan_from_sample` over scan points (the fine level, or an even subset of it)
/// against the model's fine level.
pub fn measure(
    model: &SampleModel,
    scan_fine: &[[f32; 3]],
    scan_from_sample: &Iso3,
    inlier_distance_mm: f64,
) -> Quality {
    let sample_from_scan = scan_from_sample.inverse();
    let normals = model.fine.normals();
    let d_in = inlier_distance_mm as f32;
    let near = NEAR_SAMPLE_MM.max(inlier_distance_mm) as f32;
    // Fixed chunks, summed in order: identical at any thread count.
    let parts: Vec<(usize, f64, f64, usize)> = scan_fine
        .par_chunks(4096)
        .map(|chunk| {
            let (mut n, mut s_plane, mut s_point, mut nearby) = (0usize, 0.0f64, 0.0f64, 0usize);
            for q in chunk {
                let p = sample_from_scan.transform_point(&to_point(q));
                let pf = to_f32(&p);
                let inlier = model.fine.grid.nearest_within(&pf, d_in);
                // Near the sample: asked of the coarse feature level, cheap at 5 mm.
                if inlier.is_some() || model.feature_level.grid.nearest_within(&pf, near).is_some() {
                    nearby += 1;
                }
                if let Some(nb) = inlier {
                    {
                        let s = to_point(&model.fine.cloud.points[nb.index]);
                        let r = normals.get(nb.index).map_or(f64::from(nb.distance), |nrm| to_vec(nrm).dot(&(p - s)));
                        n += 1;
                        s_plane += r * r;
                        s_point += f64::from(nb.distance).powi(2);
                    }
                }
            }
            (n, s_plane, s_point, nearby)
        })
        .collect();
    let (n, sp, spt, nearby) = parts.iter().fold((0, 0.0, 0.0, 0), |a, b| (a.0 + b.0, a.1 + b.1, a.2 + b.2, a.3 + b.3));
    let total = scan_fine.len();
    Quality {
        fitness: if total > 0 { n as f64 / total as f64 } else { 0.0 },
        local_fitness: if nearby > 0 { n as f64 / nearby as f64 } else { 0.0 },
        inlier_rmse_mm: if n > 0 { (sp / n as f64).sqrt() } else { f64::INFINITY },
        point_rmse_mm: if n > 0 { (spt / n as f64).sqrt() } else { f64::INFINITY },
        inliers: n,
        points: total,
        inlier_distance_mm,
        runner_up_fitness: None,
        runner_up_offset_mm: None,
        runner_up_rmse_mm: None,
        runner_up_exclusive: None,
        runner_up_twin: None,
        see_through: 0.0,
        see_through_region: 0.0,
        support: 1.0,
        noise_mm: 0.0,
        support_plane: 0.0,
    }
}

/// Whether the sample at `scan_from_sample` explains a scan point (scan frame): a fine sample
/// point lies within `reach_mm` and the scan point is within `tolerance_mm` of its tangent
/// plane (of the point itself, for a sample without normals). The test behind
/// [`exclusive_inliers`] and the slide search.
pub(crate) fn explains<'a>(
    model: &'a SampleModel,
    scan_from_sample: &Iso3,
    reach_mm: f32,
    tolerance_mm: f64,
) -> impl Fn(&[f32; 3]) -> bool + 'a {
    let normals = model.fine.normals();
    let inv = scan_from_sample.inverse();
    move |q: &[f32; 3]| {
        let p = inv.transform_point(&to_point(q));
        let Some(nb) = model.fine.grid.nearest_within(&to_f32(&p), reach_mm) else { return false };
        let Some(n) = normals.get(nb.index).map(to_vec) else { return true };
        let s = to_point(&model.fine.cloud.points[nb.index]);
        n.dot(&(p - s)).abs() <= tolerance_mm
    }
}

/// Counts the points of `scan_fine` (scan frame) that the sample explains at the noise
/// floor under pose `a` (the chosen one) and not under `b` (a rival), and the other way: a point is explained
/// when a sample point lies within `reach_mm` (the inlier distance, or less where the
/// sample's own gaps must count) and its point-to-plane residual is at most 3 × `noise_mm`
/// (at least a tenth of `inlier_distance_mm`). Two poses
/// that differ by a symmetry of the sample put the same surface under the scan and explain
/// the same points; a rival that is really different explains points of its own.
pub fn exclusive_inliers(
    model: &SampleModel,
    scan_fine: &[[f32; 3]],
    a: &Iso3,
    b: &Iso3,
    inlier_distance_mm: f64,
    noise_mm: f64,
    reach_mm: f64,
) -> Exclusive {
    let chosen = Explained::new(model, scan_fine, a, inlier_distance_mm, noise_mm, reach_mm);
    chosen.apart_from(model, scan_fine, b)
}

/// Which points of a scan the sample explains at the noise floor under one pose, as
/// [`exclusive_inliers`] tests them: found once for the chosen pose, then compared with
/// every rival's ([`Explained::apart_from`]), which halves the cost of telling each apart.
#[derive(Debug, Clone)]
pub struct Explained {
    pose: Iso3,
    reach_mm: f32,
    tolerance_mm: f64,
    /// Per scan point, in order.
    explained: Vec<bool>,
}

impl Explained {
    /// The points of `scan_fine` (scan frame) the sample at `pose` explains, with the reach
    /// and tolerance of [`exclusive_inliers`] for `inlier_distance_mm`, `noise_mm` and
    /// `reach_mm`.
    pub fn new(
        model: &SampleModel,
        scan_fine: &[[f32; 3]],
        pose: &Iso3,
        inlier_distance_mm: f64,
        noise_mm: f64,
        reach_mm: f64,
    ) -> Self {
        let reach_mm = reach_mm as f32;
        let tolerance_mm = Self::tolerance(inlier_distance_mm, noise_mm);
        let test = explains(model, pose, reach_mm, tolerance_mm);
        let explained = scan_fine.par_chunks(4096).flat_map_iter(|chunk| chunk.iter().map(&test)).collect();
        Self { pose: *pose, reach_mm, tolerance_mm, explained }
    }

    /// True when this is what [`Explained::new`] gives for these arguments over `points` scan
    /// points.
    pub fn is_for(&self, points: usize, pose: &Iso3, inlier_distance_mm: f64, noise_mm: f64, reach_mm: f64) -> bool {
        self.explained.len() == points
            && self.pose == *pose
            && self.reach_mm == reach_mm as f32
            && self.tolerance_mm == Self::tolerance(inlier_distance_mm, noise_mm)
    }

    /// The point-to-plane residual (mm) up to which a point is explained: 3 × the noise, not
    /// below a tenth of the inlier distance (the sample's own discretisation — its fine level
    /// averages points per voxel — differs between two poses by a few hundredths of a mm).
    fn tolerance(inlier_distance_mm: f64, noise_mm: f64) -> f64 {
        (3.0 * noise_mm).max(0.1 * inlier_distance_mm)
    }

    /// The points this pose explains and the sample at `rival` does not, and the other way
    /// ([`exclusive_inliers`] of this pose and `rival`); `scan_fine` the points this was
    /// found over.
    pub fn apart_from(&self, model: &SampleModel, scan_fine: &[[f32; 3]], rival: &Iso3) -> Exclusive {
        let test = explains(model, rival, self.reach_mm, self.tolerance_mm);
        let parts: Vec<(usize, usize)> = scan_fine
            .par_chunks(4096)
            .zip(self.explained.par_chunks(4096))
            .map(|(chunk, by_chosen)| {
                chunk.iter().zip(by_chosen).fold((0, 0), |(x, y), (q, &a)| match (a, test(q)) {
                    (true, false) => (x + 1, y),
                    (false, true) => (x, y + 1),
                    _ => (x, y),
                })
            })
            .collect();
        let (chosen_only, rival_only) = parts.iter().fold((0, 0), |s, p| (s.0 + p.0, s.1 + p.1));
        Exclusive { chosen_only, rival_only, compared: scan_fine.len() }
    }
}

/// Scan points two poses explain apart at the noise floor ([`exclusive_inliers`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Exclusive {
    /// Points the chosen pose explains and the rival does not.
    pub chosen_only: usize,
    /// Points the rival explains and the chosen pose does not.
    pub rival_only: usize,
    /// Points compared.
    pub compared: usize,
}

impl Exclusive {
    /// Points a pose must explain beyond another's to be told apart from it: 0.3 % of those
    /// compared, at least 30 (a small target's worth).
    pub fn distinct(&self) -> usize {
        (3 * self.compared / 1000).max(30)
    }

    /// Both poses explain the same points: the same surface under the scan, so the same
    /// difference cloud and the same paths.
    pub fn same_surface(&self) -> bool {
        self.chosen_only + self.rival_only <= self.distinct()
    }

    /// Nearly the same points: at most 2 % of them explained by one pose alone. Between two
    /// poses a symmetry of the sample relates, that is the sampling of the two surfaces, not
    /// a feature of the part.
    pub fn nearly_same_surface(&self) -> bool {
        self.chosen_only + self.rival_only <= (self.compared / 50).max(self.distinct())
    }

    /// The chosen pose explains clearly more: at least twice the rival's own points and a
    /// target's worth beyond.
    pub fn chosen_clearly_better(&self) -> bool {
        self.chosen_only >= 2 * self.rival_only + self.distinct()
    }

    /// The rival explains clearly more (it should be chosen instead).
    pub fn rival_clearly_better(&self) -> bool {
        self.rival_only >= 2 * self.chosen_only + self.distinct()
    }
}

/// Thresholds that mark a registration unreliable (Detect refuses it).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct QualityGate {
    /// Minimum fitness. Default 0.4: clutter in view (a table, a fixture) legitimately
    /// leaves part of the scan unexplained — a table under the part measured 0.54 with the
    /// pose right — so wrong poses are caught chiefly by the RMSE and ambiguity tests.
    pub min_fitness: f64,
    /// Maximum inlier RMSE (mm). Default: 0.15 × the inlier distance — about 0.17 mm at
    /// 0.4 mm spacing, where right registrations measure 0.07–0.13 mm (noise of both clouds
    /// plus weld-bead flanks inside the inlier distance) and the wrong-but-plausible poses
    /// of symmetric CAD views 0.22 mm and more — raised where the scan near the sample is
    /// explained almost entirely ([`RMSE_RELIEF_FROM`]).
    pub max_rmse_mm: Option<f64>,
    /// Minimum inlier count. Default 200.
    pub min_inliers: usize,
    /// Refuse when a clearly different pose explains the scan within this much fitness of the
    /// chosen one, about as precisely (RMSE at most [`AMBIGUOUS_RMSE_RATIO`] × the chosen
    /// one's): a symmetric view. Default 0.05.
    pub ambiguity_margin: f64,
    /// Refuse when more than this fraction of the judged scan points lies behind the
    /// registered sample's visible surface ([`Quality::see_through`]). Default 0.2: over 140
    /// random scenes (`examples/sweep.rs`, outliers up to 3 %) right poses measured at most
    /// 0.03, and wrong ones 0.16–1.0 — one, 68 mm off at fitness 0.433, measured 0.996
    /// and had passed every other test.
    pub max_see_through: f64,
    /// Refuse when a connected region of more than this share of the registered sample's
    /// visible surface is seen straight through ([`Quality::see_through_region`]): a feature
    /// of the sample the scanned object lacks. Default 0.01: over the sweep
    /// (`examples/sweep.rs -- 24 1000`) the 288 right poses measured at most 0.0022; the boxed
    /// part set on a plain fixture block, every other test passed, 0.047 (its boss), and an
    /// octagonal pocket's pose 156 mm off, which a limit of 0.03 let through once a rival
    /// beyond it no longer made the view ambiguous, 0.026.
    pub max_see_through_region: f64,
    /// Refuse when the scan covers less than this share of the registered sample's visible
    /// surface ([`Quality::support`]). Default 0.55: over 78 random scenes
    /// (`examples/sweep.rs -- 6 1000`, clutter, crops of 10–30 % and dropout included) right
    /// poses measured 0.66 and more; a sample set on a fixture block 164 mm from the truth
    /// measured 0.42 and had passed every other test.
    pub min_support: f64,
}

/// Local fitness above which the default RMSE limit grows: by [`RMSE_RELIEF_SLOPE`] × the
/// inlier distance per unit of local fitness beyond this, to 0.25 × at 1. Where nearly every
/// scan point near the sample lies within the inlier distance, a high RMSE is the flanks of
/// tall beads inside that distance (the scans a cell must answer), not a loose fit: over the
/// sweep (`examples/sweep.rs -- 24 1000`) right poses refused for their RMSE — three beads
/// up to 2.9 mm high — had local fitness 0.984 and 0.998 and RMSE 0.153–0.155 × the inlier
/// distance, while every wrong pose the RMSE test refused had 0.945 or less.
pub const RMSE_RELIEF_FROM: f64 = 0.95;

/// See [`RMSE_RELIEF_FROM`]: the limit's growth (× the inlier distance) per unit of local
/// fitness.
pub const RMSE_RELIEF_SLOPE: f64 = 2.0;

/// Least fitness over the whole scan, clutter included, with any local fitness.
pub const MIN_SCAN_FITNESS: f64 = 0.1;

/// A rival pose makes a view ambiguous only if its inlier RMSE is within this factor of the
/// chosen pose's. Under a true symmetry both put the scan on the surface at the noise floor;
/// a rival that covers as much of the scan but twice as loosely (a flat face slid along
/// itself, a pocket half filled) is a worse fit, not an equal one. Measured on CAD views
/// (`examples/sweep.rs`, seeds 1000–1007 and 2000–2009): the right pose had rivals within
/// the fitness margin at 2.1× and 8.2× its RMSE; the views still refused as ambiguous had
/// both poses wrong (12–87 mm off), their RMSEs within 1.12× of each other.
pub const AMBIGUOUS_RMSE_RATIO: f64 = 1.5;

impl Default for QualityGate {
    fn default() -> Self {
        Self {
            min_fitness: 0.4,
            max_rmse_mm: None,
            min_inliers: 200,
            ambiguity_margin: 0.05,
            max_see_through: 0.2,
            max_see_through_region: 0.01,
            min_support: 0.55,
        }
    }
}

/// Why the gate refused a registration.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum GateFailure {
    /// Too little of the scan is explained by the sample.
    #[error("registration unreliable: fitness {fitness:.3} is below the minimum {min:.3} (is this the right workpiece, and is it in view?)")]
    LowFitness {
        /// Measured.
        fitness: f64,
        /// Required.
        min: f64,
    },
    /// The residuals are too large.
    #[error("registration unreliable: inlier RMSE {rmse_mm:.4} mm exceeds {max_mm:.4} mm")]
    HighRmse {
        /// Measured (mm).
        rmse_mm: f64,
        /// Allowed (mm).
        max_mm: f64,
    },
    /// Another, clearly different pose explains the scan about as well.
    #[error("registration ambiguous: a pose {offset_mm:.1} mm away explains the scan nearly as well (fitness {rival:.3} vs {fitness:.3}); the visible surface is too symmetric to tell them apart — scan from another angle")]
    Ambiguous {
        /// Chosen pose's fitness.
        fitness: f64,
        /// The rival's fitness.
        rival: f64,
        /// RMS offset between the two poses (mm).
        offset_mm: f64,
    },
    /// The part is symmetric but for a feature the scan does not show: a twin pose, by a near
    /// symmetry of the sample, explains the scan as well.
    #[error("registration ambiguous: the part is symmetric but for a feature this view does not show (a motion carries {:.1} % of the sample onto itself), so a pose {offset_mm:.1} mm away explains the scan as well — scan the side with the feature that breaks the symmetry", symmetry_fitness * 100.0)]
    HiddenAsymmetry {
        /// RMS offset between the two poses (mm).
        offset_mm: f64,
        /// Self-fitness of the symmetry relating them.
        symmetry_fitness: f64,
    },
    /// The scan sees through the registered sample: a wrong pose.
    #[error("registration contradicts the scan: {:.0} % of the scan points lie behind the registered sample's surface (at most {:.0} % allowed), which a scanner cannot see; the pose is wrong — is this the right workpiece?", fraction * 100.0, max * 100.0)]
    SeesThrough {
        /// Measured fraction.
        fraction: f64,
        /// Allowed fraction.
        max: f64,
    },
    /// A connected region of the registered sample's visible surface is seen through: a
    /// feature of the sample the scanned object lacks.
    #[error("registration contradicts the scan: the scanner looked straight through {:.1} % of the registered sample's visible surface in one piece (at most {:.1} % allowed), measuring only points behind it; a feature of the sample is missing from the scanned object — is this the right workpiece?", share * 100.0, max * 100.0)]
    SeesThroughRegion {
        /// Measured share of the visible surface.
        share: f64,
        /// Allowed share.
        max: f64,
    },
    /// Most of the registered sample's visible surface has no scan points: the sample set on
    /// something else (a fixture, the table), or the part hidden.
    #[error("registration contradicts the scan: only {:.0} % of the registered sample's visible surface has scan points (at least {:.0} % expected); the pose is wrong — set on a fixture or the table? — or the part is hidden: is this the right workpiece, and is it in view?", support * 100.0, min * 100.0)]
    Unsupported {
        /// Measured share.
        support: f64,
        /// Required share.
        min: f64,
    },
    /// Too few inliers to trust anything.
    #[error("registration unreliable: only {inliers} inlier points (need {min})")]
    FewInliers {
        /// Measured.
        inliers: usize,
        /// Required.
        min: usize,
    },
}

impl QualityGate {
    /// The maximum RMSE (mm) in force for `q`.
    pub fn max_rmse_for(&self, q: &Quality) -> f64 {
        let relief = RMSE_RELIEF_SLOPE * (q.local_fitness.clamp(0.0, 1.0) - RMSE_RELIEF_FROM).max(0.0);
        self.max_rmse_mm.unwrap_or((0.15 + relief) * q.inlier_distance_mm)
    }

    /// Passes `q` or says why not.
    ///
    /// # Errors
    /// The first failed criterion.
    pub fn check(&self, q: &Quality) -> Result<(), GateFailure> {
        if q.inliers < self.min_inliers {
            return Err(GateFailure::FewInliers { inliers: q.inliers, min: self.min_inliers });
        }
        // Clutter in view (a table, a fixture) is not the sample's to explain: the fitness
        // that counts is over the scan near the registered sample, with a floor on the whole.
        let fitness = if q.local_fitness > 0.0 { q.local_fitness } else { q.fitness };
        if q.fitness.is_nan() || fitness.is_nan() || fitness < self.min_fitness || q.fitness < MIN_SCAN_FITNESS {
            return Err(GateFailure::LowFitness { fitness: q.fitness.min(fitness), min: self.min_fitness });
        }
        if q.see_through > self.max_see_through {
            return Err(GateFailure::SeesThrough { fraction: q.see_through, max: self.max_see_through });
        }
        if q.see_through_region > self.max_see_through_region {
            return Err(GateFailure::SeesThroughRegion {
                share: q.see_through_region,
                max: self.max_see_through_region,
            });
        }
        if q.support.is_nan() || q.support < self.min_support {
            return Err(GateFailure::Unsupported { support: q.support, min: self.min_support });
        }
        if let (Some(rival), Some(offset_mm)) = (q.runner_up_fitness, q.runner_up_offset_mm) {
            let as_precise = q.runner_up_rmse_mm.is_none_or(|r| r <= AMBIGUOUS_RMSE_RATIO * q.inlier_rmse_mm);
            // At the noise floor: the same surface under the scan (a symmetry of the part:
            // the same difference, the same path), or the chosen pose explaining clearly more
            // of it, is no ambiguity.
            let told_apart = q.runner_up_exclusive.is_some_and(|e| told_apart(&e, q.runner_up_twin));
            if rival >= q.fitness - self.ambiguity_margin && as_precise && !told_apart {
                return Err(match q.runner_up_twin.filter(|f| *f < super::EXACT_SYMMETRY) {
                    Some(symmetry_fitness) => GateFailure::HiddenAsymmetry { offset_mm, symmetry_fitness },
                    None => GateFailure::Ambiguous { fitness: q.fitness, rival, offset_mm },
                });
            }
        }
        let max = self.max_rmse_for(q);
        if q.inlier_rmse_mm.is_nan() || q.inlier_rmse_mm > max {
            return Err(GateFailure::HighRmse { rmse_mm: q.inlier_rmse_mm, max_mm: max });
        }
        Ok(())
    }
}

/// Whether the points the chosen pose and a rival each explain alone (at the noise floor)
/// tell the two apart, so that the rival makes no ambiguity: the same surface under the scan,
/// or the choice explaining clearly more of it. `twin` is the self-fitness of the sample's
/// symmetry relating the two, if any: a twin by an exact symmetry is the same answer when the
/// two differ only by the sampling of their surfaces; a twin by a near symmetry is told apart
/// only by the feature that breaks it.
pub fn told_apart(e: &Exclusive, twin: Option<f64>) -> bool {
    match twin {
        Some(f) if f >= super::EXACT_SYMMETRY => {
            e.same_surface() || e.nearly_same_surface() || e.chosen_clearly_better()
        }
        Some(_) => e.chosen_only >= 2 * e.rival_only + TWIN_POINTS,
        None => e.same_surface() || e.chosen_clearly_better(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn quality(rival_fitness: f64, rival_rmse: Option<f64>) -> Quality {
        Quality {
            fitness: 0.90,
            inlier_rmse_mm: 0.08,
            point_rmse_mm: 0.2,
            inliers: 5000,
            points: 5600,
            inlier_distance_mm: 1.0,
            runner_up_fitness: Some(rival_fitness),
            runner_up_offset_mm: Some(20.0),
            runner_up_rmse_mm: rival_rmse,
            runner_up_exclusive: None,
            runner_up_twin: None,
            see_through: 0.0,
            see_through_region: 0.0,
            support: 1.0,
            local_fitness: 0.0,
            noise_mm: 0.0,
            support_plane: 0.0,
        }
    }

    /// A rival within the fitness margin makes the view ambiguous only when it fits about as
    /// precisely; one that fits twice as loosely is a worse pose, and one far below in
    /// fitness never counts.
    #[test]
    fn ambiguity_needs_a_rival_as_precise_as_the_choice() {
        let gate = QualityGate::default();
        assert!(matches!(gate.check(&quality(0.88, Some(0.085))), Err(GateFailure::Ambiguous { .. })));
        assert!(matches!(gate.check(&quality(0.88, None)), Err(GateFailure::Ambiguous { .. })));
        assert_eq!(gate.check(&quality(0.88, Some(0.16))), Ok(()));
        assert_eq!(gate.check(&quality(0.80, Some(0.08))), Ok(()));
    }

    /// At the noise floor: a rival that explains the same points (a symmetry of the part)
    /// or clearly fewer of its own is no ambiguity; one with as many of its own is.
    #[test]
    fn rivals_told_apart_at_the_noise_floor_are_no_ambiguity() {
        let gate = QualityGate::default();
        let mut q = quality(0.89, Some(0.08));
        let apart = |chosen_only, rival_only| Some(Exclusive { chosen_only, rival_only, compared: 10_000 });
        q.runner_up_exclusive = apart(12, 9);
        assert_eq!(gate.check(&q), Ok(()), "the same surface under the scan");
        q.runner_up_exclusive = apart(400, 40);
        assert_eq!(gate.check(&q), Ok(()), "the chosen pose explains a feature the rival does not");
        q.runner_up_exclusive = apart(400, 300);
        assert!(matches!(gate.check(&q), Err(GateFailure::Ambiguous { .. })), "each explains its own part");
        let e = apart(40, 400).unwrap();
        assert!(e.rival_clearly_better() && !e.chosen_clearly_better() && !e.same_surface());
    }

    /// Clutter lowers the fitness over the whole scan, not over the scan near the sample.
    #[test]
    fn the_fitness_that_counts_is_near_the_sample() {
        let gate = QualityGate::default();
        let mut q = quality(0.3, Some(0.2));
        q.fitness = 0.25;
        assert!(matches!(gate.check(&q), Err(GateFailure::LowFitness { .. })));
        q.local_fitness = 0.9;
        assert_eq!(gate.check(&q), Ok(()));
        q.fitness = 0.05;
        assert!(matches!(gate.check(&q), Err(GateFailure::LowFitness { .. })), "below the floor on the whole");
    }

    /// Tall beads inflate the RMSE of a pose that explains nearly every scan point near the
    /// sample; a loose fit explains less, and keeps the plain limit.
    #[test]
    fn the_rmse_limit_grows_only_where_the_scan_near_the_sample_is_explained() {
        let gate = QualityGate::default();
        let mut q = quality(0.3, None);
        q.inlier_rmse_mm = 0.2;
        q.local_fitness = 0.93;
        assert!((gate.max_rmse_for(&q) - 0.15).abs() < 1e-12);
        assert_eq!(gate.check(&q), Err(GateFailure::HighRmse { rmse_mm: 0.2, max_mm: 0.15 }));
        q.local_fitness = 0.99;
        assert!((gate.max_rmse_for(&q) - 0.23).abs() < 1e-12);
        assert_eq!(gate.check(&q), Ok(()));
        q.local_fitness = 1.0;
        q.inlier_rmse_mm = 0.26;
        assert!(matches!(gate.check(&q), Err(GateFailure::HighRmse { .. })), "at most 0.25 × the inlier distance");
        // An explicit limit is the limit.
        let fixed = QualityGate { max_rmse_mm: Some(0.1), ..QualityGate::default() };
        assert_eq!(fixed.max_rmse_for(&q), 0.1);
    }

    #[test]
    fn a_pose_the_scan_sees_through_is_refused() {
        let gate = QualityGate::default();
        let mut q = quality(0.5, Some(0.2));
        q.see_through = 0.03;
        assert_eq!(gate.check(&q), Ok(()));
        q.see_through = 0.6;
        let e = gate.check(&q).unwrap_err();
        assert!(matches!(e, GateFailure::SeesThrough { .. }));
        assert!(e.to_string().contains("60 % of the scan points lie behind"), "{e}");
    }
}
