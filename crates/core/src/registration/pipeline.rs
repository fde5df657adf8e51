//! [`register`]: the coarse stage, ICP, the runner-up screen (a better or an equally good
//! rival pose) and the quality measures the gate checks.

use std::cell::RefCell;
use std::time::Instant;

use rayon::prelude::*;

use super::congruent::congruent_alternatives;
use super::{
    icp, quality, ransac, sac_ia, slide, visibility, CoarseMethod, Registration, RegistrationError, RegistrationParams,
    RegistrationTimings, SampleModel, ScanFeatures,
};
use crate::cloud::PointCloud;
use crate::math::{self, Iso3};

/// Distinct runner-up RANSAC hypotheses (of at least [`ALTERNATIVE_FITNESS`] × the best's
/// coarse fitness) screened, refined and compared with the chosen one. On flat-faced CAD
/// parts the right pose can rank several places down before ICP (a featuretype view: the
/// truth refines to fitness 0.98, the first choice to 0.93 at 102 mm off); with 2 at 0.8
/// that view passed the gate wrong. The coarse stage's second pass
/// ([`ransac::SECOND_PASS_KEEP`]) adds its own on top, so that they never push the first
/// pass's out.
const ALTERNATIVES: usize = 8;

/// Runner-up hypotheses taken through the fine ICP at most, strongest first. Each costs
/// 40–80 ms on a 2-core machine, and the slowest registrations refine all eight; but 5 let a
/// flange's wrong twin through (its rival twin ranked sixth and went unrefined), and
/// refining every twin besides five others cost more time than the cut saved (sweep,
/// BENCHMARKS.md).
const REFINED: usize = 8;

/// A rival whose fitness (on the ICP subset) after the middle ICP level is this far below
/// the choice's is dropped there: the rules that let a rival win or refuse the choice all
/// ask for at least the choice's fitness less 0.1.
const HOPELESS: f64 = 0.15;

/// The screens' margins when the choice would fail the gate on its own: a candidate
/// explaining up to this much less of the scan (fitness) than the choice is screened, and
/// refined to the end (for a sound choice, 0.05 and [`HOPELESS`]).
const WEAK_SCREEN: f64 = 0.2;

/// See [`WEAK_SCREEN`].
const WEAK_HOPELESS: f64 = 0.3;

/// A rival the gate's own tests pass replaces a choice they fail when it explains at least
/// this share of the scan the choice explains.
const CLEANER_SHARE: f64 = 0.6;

/// A rival explaining this much more of the scan (fitness) wins with an RMSE up to
/// [`quality::AMBIGUOUS_RMSE_RATIO`] × the choice's, not only 1.2 ×.
const CLEARLY_MORE: f64 = 0.1;

/// Rounds of the runner-up screen at most: the first screens the coarse stage's hypotheses
/// and the choice's twins and half turns; each further one the twins and half turns of a
/// choice that changed in the round before (replaced by a rival, or moved by the slide
/// search). A pocketed block's choice was replaced twice before the truth, its half turn,
/// was among the candidates.
const ROUNDS: usize = 3;

/// A pose whose inlier RMSE after the middle ICP level exceeds this many times the gate's
/// limit fits nowhere: residuals spread evenly over the inlier band measure about 0.58 × its
/// width, 3.9 × the default limit, and a scan of the wrong workpiece measured 3.4 × (the
/// bench's). The last level, at the inlier distance, moves such a pose by a fraction of that
/// band and cannot bring it under the limit (0.56 → 0.56 mm there), so it runs short: the
/// chosen pose's for [`HOPELESS_ITERATIONS`], a rival's (when the choice fails the gate on
/// its own, so that nothing is weighed against a sound choice without its last level) not
/// at all — nor the rest of its middle level once it fits nowhere after [`MID_LOOK`]
/// iterations. A choice that fits nowhere gets no slide search either.
const HOPELESS_RMSE: f64 = 2.0;

/// The chosen pose's last-level iterations when it fits nowhere ([`HOPELESS_RMSE`]); 50
/// otherwise.
const HOPELESS_ITERATIONS: usize = 15;

/// A screened candidate this close to the chosen pose (RMS over the sample's feature points,
/// in inlier distances) is in its basin: the screen's ICP, from there, lands within a tenth
/// of a mm of it (every candidate that came this close did on the bench scans), and the
/// candidate is skipped as one that only confirms the choice.
const IN_BASIN: f64 = 0.5;

/// The screen's ICP iterations between two looks at whether a candidate has reached the
/// chosen pose's basin.
const SCREEN_STEP: usize = 3;

/// A rival's middle-level ICP iterations before the first look at whether it fits nowhere
/// (of 15; a wrong workpiece's eight rivals ran all 15 to measure the RMSE they had after 5).
const MID_LOOK: usize = 5;

/// Scan points the noise floor is measured on.
const NOISE_POINTS: usize = 20_000;

/// Least coarse fitness of a runner-up, relative to the best hypothesis.
const ALTERNATIVE_FITNESS: f64 = 0.6;

/// A refined pose other than the choice, as the gate weighs it against the choice.
#[derive(Debug, Clone, Copy)]
struct Rival {
    /// Fitness on the choice's full-level scale.
    fitness: f64,
    /// RMS distance (mm) of the sample's feature points between it and the choice.
    offset_mm: f64,
    /// Inlier RMSE (mm) on the choice's full-level scale.
    rmse_mm: f64,
    /// The scan points it and the choice each explain alone, at the choice's noise floor.
    apart: quality::Exclusive,
    /// Self-fitness of the sample's symmetry relating it to the choice, if any.
    twin: Option<f64>,
    /// The pose.
    pose: Iso3,
}

impl Rival {
    /// Whether the gate's ambiguity test would refuse `chosen` for this rival: about as much
    /// of the scan explained, about as precisely, and not told apart by the points each
    /// explains alone.
    fn refuses(&self, chosen: &quality::Quality, margin: f64) -> bool {
        self.fitness >= chosen.fitness - margin
            && self.rmse_mm <= quality::AMBIGUOUS_RMSE_RATIO * chosen.inlier_rmse_mm
            && !quality::told_apart(&self.apart, self.twin)
    }

    /// Of two rivals the one the gate must weigh (`chosen` and `margin` as the gate sees
    /// them): one that makes the view ambiguous before one that does not (a looser fit
    /// explaining more of the scan must not hide a precise one explaining as much, a fandisk
    /// seen with a fixture: accepted 165 mm off), then one the points each pose explains
    /// alone do not tell apart from the choice before one they do (a twin putting the same
    /// surface under the scan), then the one explaining more of the scan.
    fn weighs_more_than(&self, other: &Rival, chosen: &quality::Quality, margin: f64) -> bool {
        let key = |r: &Rival| (r.refuses(chosen, margin), !quality::told_apart(&r.apart, r.twin), r.fitness);
        key(self) > key(other)
    }
}

/// Whether `q` fits nowhere: an inlier RMSE above [`HOPELESS_RMSE`] × the gate's limit.
fn fits_nowhere(q: &quality::Quality, params: &RegistrationParams) -> bool {
    q.inlier_rmse_mm > HOPELESS_RMSE * params.gate.max_rmse_for(q)
}

fn ms(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Registers `model` (built once per workpiece) to `scan` (scanner frame, full resolution).
///
/// Returns the transform and its quality; whether it is trustworthy is for
/// [`QualityGate::check`] (Detect refuses when it fails). A plane of the scan that may be the
/// table or a face of the part ([`ScanFeatures::doubtful_support`]) is read both ways when
/// the chosen pose explains mostly that plane, and the reading that explains more of the
/// scan, with the part in front of its table, is returned.
///
/// # Errors
/// [`RegistrationError::TooFewPoints`] when the scan has fewer than 30 finite points.
pub fn register(
    model: &SampleModel,
    scan: &PointCloud,
    params: &RegistrationParams,
) -> Result<Registration, RegistrationError> {
    let t0 = Instant::now();
    let mut timings = RegistrationTimings::default();
    let feats = ScanFeatures::build(model, scan, params, &mut timings)?;
    let begun = begin(model, &feats, params, timings);
    let Some(plane) = feats.doubtful_support.filter(|_| params.initial.is_none()) else {
        return Ok(finish(model, scan, &feats, params, begun, t0));
    };
    // A plane that may be the table or a face of the part: when the chosen pose explains
    // next to nothing but that plane, it may have laid a face of the part onto the table (a
    // plate's top face on a table the view crops to the plate's size: 200 mm off, the plate
    // itself unexplained). The other reading, the plane taken out as the support, is
    // registered too, and wins when it explains clearly more of the scan (the plane's points
    // counted as explained by the support) about as precisely, without sinking the part into
    // the plane.
    let reading = OtherReading::new(model, &feats, plane);
    let read_other = |mut timings: RegistrationTimings| {
        let t1 = Instant::now();
        let other = ScanFeatures::build_taking(model, scan, params, &mut timings, Some(plane)).ok()?;
        Some(solve(model, scan, &other, params, timings, t1))
    };
    // The other reading first when the pose found before the runner-up screen has laid the
    // part into the plane: where that reading wins and passes the gate, the screen of the
    // first one (its rounds refine rivals that, laid into the plane too, explain as little:
    // 3.5 s of a 4 s registration on an octagonal pocket) is not run.
    // A pose that fits nowhere gets it too when all it explains is the plane (an octagonal
    // pocket's with a mesh sample: 46 of its 24 552 inliers off the plane): its misfit is the
    // part laid into the plane, not a wrong workpiece.
    let early = reading.judge(&begun.quality, &begun.fine.scan_from_sample);
    let second = match (early.tried && (!fits_nowhere(&begun.quality, params) || early.plane_only))
        .then(|| read_other(begun.timings))
        .flatten()
    {
        Some(mut s) if reading.wins(&s, &early, params) && params.gate.check(&s.quality).is_ok() => {
            s.timings.total_ms = ms(t0);
            return Ok(s);
        }
        other => other,
    };
    let first = finish(model, scan, &feats, params, begun, t0);
    // A pose that fits nowhere is refused whichever reading holds: a wrong workpiece's scan
    // would pay for a second registration (1.6 s on a 2-core machine) to be refused again.
    if fits_nowhere(&first.quality, params) {
        return Ok(first);
    }
    let judged = reading.judge(&first.quality, &first.scan_from_sample);
    if !judged.tried {
        return Ok(first);
    }
    let Some(mut second) = second.or_else(|| read_other(first.timings)) else {
        return Ok(first);
    };
    if reading.wins(&second, &judged, params) {
        second.timings.total_ms = ms(t0);
        return Ok(second);
    }
    Ok(first)
}

/// The other reading of a doubtful support plane ([`register`]): the plane taken out as the
/// table, weighed against a first reading that kept it in the scan.
struct OtherReading<'a> {
    model: &'a SampleModel,
    plane: crate::cloud::plane::Plane,
    /// The scan's fine points on the plane.
    on_plane: Vec<[f32; 3]>,
    /// Scan fine points in all.
    scan_points: usize,
    inlier_distance_mm: f64,
}

/// A first reading as [`OtherReading`] judges it.
struct FirstReading {
    /// Its inliers (over the scan's fine level).
    inliers: usize,
    /// Its inlier RMSE (mm).
    rmse_mm: f64,
    /// It explains mostly the plane ([`ON_PLANE_SHARE`]), so the other reading must be tried.
    tried: bool,
    /// It explains the plane and next to nothing else ([`PLANE_ONLY_SHARE`]): it has laid the
    /// part into the plane.
    plane_only: bool,
}

impl<'a> OtherReading<'a> {
    fn new(model: &'a SampleModel, feats: &ScanFeatures, plane: crate::cloud::plane::Plane) -> Self {
        let tol = feats.support_tolerance_mm;
        let on_plane = feats.fine.points.iter().filter(|p| plane.distance(p).abs() <= tol).copied().collect();
        Self { model, plane, on_plane, scan_points: feats.fine.len(), inlier_distance_mm: feats.inlier_distance_mm }
    }

    /// A first reading with quality `q` at `pose`, the plane's points it explains counted as
    /// its inliers are.
    fn judge(&self, q: &quality::Quality, pose: &Iso3) -> FirstReading {
        let on_plane = quality::measure(self.model, &self.on_plane, pose, self.inlier_distance_mm).inliers;
        let inliers = q.inliers as f64;
        FirstReading {
            inliers: q.inliers,
            rmse_mm: q.inlier_rmse_mm,
            tried: on_plane as f64 > ON_PLANE_SHARE * inliers,
            plane_only: q.inliers.saturating_sub(on_plane) as f64 <= PLANE_ONLY_SHARE * inliers,
        }
    }

    /// Whether the other reading `second` wins over the `first`.
    fn wins(&self, second: &Registration, first: &FirstReading, params: &RegistrationParams) -> bool {
        let explained = self.on_plane.len() + second.quality.inliers;
        let clearly_more = explained as f64 >= first.inliers as f64 + READING_MARGIN * self.scan_points as f64;
        // A first reading that has laid the part into the plane has the plane's own RMSE,
        // which says nothing of the part, so the other reading need only fit as tightly as
        // the gate asks of any pose (a plate cropped with its table: the truth's 0.148 mm
        // against the plane's 0.089).
        let as_precise = second.quality.inlier_rmse_mm <= READING_RMSE_RATIO * first.rmse_mm
            || (first.plane_only && second.quality.inlier_rmse_mm <= params.gate.max_rmse_for(&second.quality));
        let sunk = || {
            let pose = second.scan_from_sample;
            let behind = |s: &&[f32; 3]| self.plane.distance(&math::to_f32(&(pose * math::to_point(s)))) < -SUNK_MM;
            let points = &self.model.fine.cloud.points;
            points.par_iter().filter(behind).count() as f64 > MAX_SUNK * points.len() as f64
        };
        clearly_more && as_precise && !sunk()
    }
}

/// Share of the chosen pose's inliers on a doubtful support plane above which its other
/// reading is tried ([`register`]): the poses laid into a table had 99.96–100 %; a right pose
/// on a plate whose top face was the doubtful plane 82 % (the pocket's floor and walls the
/// rest).
const ON_PLANE_SHARE: f64 = 0.95;

/// The support reading's inlier RMSE may exceed the first reading's by this factor at most: a
/// pose that explains clutter beside the part explains it loosely (0.172 mm against the right
/// pose's 0.076 mm on a plate beside a fixture), the plate off its table as tightly as the
/// table itself (0.148 against 0.161).
const READING_RMSE_RATIO: f64 = 1.2;

/// Share of the first reading's inliers off a doubtful plane below which that reading
/// explains the plane alone ([`register`]): the plates laid into their cropped table had
/// none off it.
const PLANE_ONLY_SHARE: f64 = 0.01;

/// The support reading of a doubtful plane wins when it explains this share of the scan more
/// than the first reading (plate_holes on a cropped table: 0.89 against 0.68; an angle block
/// whose base was doubtful: the same to 0.01 %, and sunk).
const READING_MARGIN: f64 = 0.1;

/// A sample point this far (mm) behind a support plane is sunk into it.
const SUNK_MM: f64 = 2.0;

/// Share of the sample's points sunk into a support plane that a pose may have (noise at the
/// part's foot, a chamfer's edge).
const MAX_SUNK: f64 = 0.02;

/// Registers `feats` (built from `scan`), the stage times so far in `timings`, `t0` the start.
fn solve(
    model: &SampleModel,
    scan: &PointCloud,
    feats: &ScanFeatures,
    params: &RegistrationParams,
    timings: RegistrationTimings,
    t0: Instant,
) -> Registration {
    finish(model, scan, feats, params, begin(model, feats, params, timings), t0)
}

/// The chosen pose after the coarse stage and ICP, before the runner-up screen.
struct Begun {
    coarse: super::CoarseResult,
    fine: icp::IcpResult,
    /// Over the scan's fine level.
    quality: quality::Quality,
    timings: RegistrationTimings,
}

/// The coarse stage and ICP of [`solve`].
fn begin(
    model: &SampleModel,
    feats: &ScanFeatures,
    params: &RegistrationParams,
    mut timings: RegistrationTimings,
) -> Begun {
    let t = Instant::now();
    let coarse = match params.initial {
        Some(initial) => ransac::evaluate(model, feats, initial),
        None => match params.coarse {
            CoarseMethod::Ransac => ransac::coarse_ransac(model, feats, params),
            CoarseMethod::SacIa => sac_ia::coarse_sac_ia(model, feats, params),
        },
    };
    timings.coarse_ms = ms(t);

    let t = Instant::now();
    let d_in = feats.inlier_distance_mm;
    // A pose that fits nowhere after the middle level gets a short last level: a wrong
    // workpiece's choice ran all three levels to their caps (120 iterations).
    let head = icp::refine_levels(model, feats, coarse.scan_from_sample, params, 50, icp::Levels::Head);
    let q_head = quality::measure(model, &feats.icp_source, &head.scan_from_sample, d_in);
    let last_cap = if fits_nowhere(&q_head, params) { HOPELESS_ITERATIONS } else { 50 };
    let last = icp::refine_levels(model, feats, head.scan_from_sample, params, last_cap, icp::Levels::Last);
    let fine = icp::IcpResult { iterations: head.iterations + last.iterations, ..last };
    let quality = quality::measure(model, &feats.fine.points, &fine.scan_from_sample, d_in);
    timings.icp_ms = ms(t);
    Begun { coarse, fine, quality, timings }
}

/// The runner-up screen, the slide search and the quality measures of [`solve`], after
/// [`begin`].
fn finish(
    model: &SampleModel,
    scan: &PointCloud,
    feats: &ScanFeatures,
    params: &RegistrationParams,
    begun: Begun,
    t0: Instant,
) -> Registration {
    let Begun { coarse, mut fine, mut quality, mut timings } = begun;
    let d_in = feats.inlier_distance_mm;
    let fits_nowhere = |q: &quality::Quality| fits_nowhere(q, params);
    let t = Instant::now();
    // Refine the strongest other hypotheses too: a better one replaces the choice, and one
    // that explains the scan (nearly) as well from a clearly different pose makes the result
    // ambiguous — a symmetric view cannot tell the two apart, so the gate must refuse.
    // (fitness, offset from the chosen pose, RMSE, points told apart, self-fitness of the
    // symmetry relating the two if any) of the strongest other pose.
    let mut rival: Option<Rival> = None;
    let coarse_target = icp::Target {
        points: &model.feature_level.cloud.points,
        normals: model.feature_level.normals(),
        index: &model.feature_level.grid,
        spacing_mm: model.scales.voxel_mm,
    };
    let screen = icp::IcpSettings::new(params.icp, model.scales.icp_max_distance_mm, 15, 1e-4);
    let main_screen = ransac::evaluate(model, feats, fine.scan_from_sample).fitness;
    // The screen's ICP runs on at most SCREEN_POINTS of the feature level (a dense scan's raw
    // feature grid holds ~16k voxels, most of them outliers); its result is scored on all.
    const SCREEN_POINTS: usize = 4000;
    let stride = feats.feature_level.cloud.len().div_ceil(SCREEN_POINTS).max(1);
    let screen_source: Vec<[f32; 3]> = feats.feature_level.cloud.points.iter().step_by(stride).copied().collect();
    // Rivals are scored on the ICP subset (an even stride of the fine level, ~10k points),
    // against the chosen pose scored the same way; only a rival that wins is measured in full.
    let subset = &feats.icp_source;
    let mut chosen_sub = quality::measure(model, subset, &fine.scan_from_sample, d_in);
    let noise_of = |pose: &Iso3| quality::noise_floor(model, subset, pose, d_in);
    let mut chosen_noise = noise_of(&fine.scan_from_sample);
    let mut candidates: Vec<Iso3> = coarse
        .alternatives
        .iter()
        .take(ALTERNATIVES + ransac::SECOND_PASS_KEEP)
        .take_while(|(_, f)| *f >= ALTERNATIVE_FITNESS * coarse.fitness)
        .map(|(t, _)| *t)
        .collect();
    // The coarse stage's own hypotheses are verified poses, screened as they are first; the
    // ones built from motions of the sample land a few mm off and need their ICP first.
    let verified = candidates.len();
    if params.initial.is_none() {
        candidates.extend(congruent_alternatives(model, feats, &fine.scan_from_sample, params));
        // The part's own symmetries: the twin poses of the choice are always tried, since
        // the coarse stage may have found only one of them (and maybe not the one the scan's
        // asymmetric feature picks).
        candidates.extend(model.symmetries.iter().map(|s| fine.scan_from_sample * s.motion));
        candidates.extend(model.half_turns.iter().map(|m| fine.scan_from_sample * m));
    }
    let (mut candidates, mut shifted) = with_repeats(candidates, model, &fine.scan_from_sample, fits_nowhere(&quality));
    // The free-space check of a pose: a pose that contradicts the scan cannot be the answer,
    // so it neither rivals the choice nor is kept as it.
    let fov = visibility::FieldOfView::of(feats.scene(), params.viewpoint);
    let view_of = |pose: &Iso3| {
        visibility::see_through(
            model,
            feats.scene(),
            &fov,
            pose,
            2.0 * model.scales.fine_voxel_mm,
            2.0 * model.scales.voxel_mm,
        )
    };
    let contradicts = |v: &visibility::SeeThrough| {
        v.fraction() > params.gate.max_see_through
            || v.hole() > params.gate.max_see_through_region
            || v.support() < params.gate.min_support
    };
    // Would the gate refuse a pose with this view and quality on its own?
    let weak = |v: &visibility::SeeThrough, q: &quality::Quality| {
        contradicts(v) || q.inlier_rmse_mm > params.gate.max_rmse_for(q)
    };
    let mut chosen_view = view_of(&fine.scan_from_sample);
    let twin_radius = model.scales.feature_radius_mm;
    let fpts = &model.feature_level.cloud.points;
    // The points the choice explains at the noise floor, kept while it stays the choice:
    // every rival is told apart from the same choice (slot 0: all fine points, for twins;
    // 1: the ICP subset).
    let chosen_explained: RefCell<[Option<quality::Explained>; 2]> = RefCell::new([None, None]);
    let apart = |slot: usize, points: &[[f32; 3]], choice: &Iso3, pose: &Iso3, noise: f64, reach: f64| {
        let mut kept = chosen_explained.borrow_mut();
        let chosen = match &mut kept[slot] {
            Some(e) if e.is_for(points.len(), choice, d_in, noise, reach) => e,
            other => other.insert(quality::Explained::new(model, points, choice, d_in, noise, reach)),
        };
        chosen.apart_from(model, points, pose)
    };
    // `pose` measured as a rival of `choice` (`full`: the choice's full-level quality;
    // `sub` and `noise`: its quality and noise floor on the ICP subset), with the pose's own
    // quality on the subset; None where it is the choice itself.
    let against = |pose: &Iso3, choice: &Iso3, full: &quality::Quality, sub: &quality::Quality, noise: f64| {
        let offset_mm = math::rms_between(fpts, pose, choice);
        (offset_mm > d_in).then(|| {
            let q = quality::measure(model, subset, pose, d_in);
            let twin = model
                .symmetries
                .iter()
                .find(|s| math::rms_between(fpts, pose, &(choice * s.motion)) <= twin_radius)
                .map(|s| s.fitness);
            let rival = Rival {
                fitness: full.fitness + (q.fitness - sub.fitness),
                offset_mm,
                rmse_mm: full.inlier_rmse_mm * q.inlier_rmse_mm / sub.inlier_rmse_mm.max(1e-9),
                // Twins differ only where the feature that breaks the symmetry is: on every
                // fine point, not the ICP subset (a flange's odd hole is a few dozen of 40k
                // points), and within two fine voxels of a sample point, so that where the
                // sample's own scan has a gap under one twin the points there count against it.
                apart: match twin {
                    Some(_) => apart(0, &feats.fine.points, choice, pose, noise, 2.0 * model.scales.fine_voxel_mm),
                    None => apart(1, subset, choice, pose, noise, d_in),
                },
                twin,
                pose: *pose,
            };
            (rival, q)
        })
    };
    // The choice may sit slid along faces that constrain it weakly (a plate seen from
    // above): searched along those directions once the rivals of the coarse stage are
    // weighed, so they stay what the coarse stage and ICP found; the free space must agree
    // with the move. True when the choice moved.
    let slide_choice = |fine: &mut icp::IcpResult,
                        quality: &mut quality::Quality,
                        chosen_view: &mut visibility::SeeThrough,
                        rival: &mut Option<Rival>| {
        // A choice that fits nowhere is no slid copy of the part's pose (a slid plate still
        // lies on its faces at the noise floor): nothing to search (a wrong workpiece's
        // choice paid 0.3 s of a 1.8 s refusal for it).
        if fits_nowhere(quality) {
            return false;
        }
        let Some(u) = slide::unslide(model, feats, &fine.scan_from_sample, params) else { return false };
        let view = view_of(&u.icp.scan_from_sample);
        if contradicts(&view) && !contradicts(chosen_view) {
            return false;
        }
        *fine = icp::IcpResult { iterations: fine.iterations + u.icp.iterations, ..u.icp };
        let before = *quality;
        *quality = quality::measure(model, &feats.fine.points, &fine.scan_from_sample, d_in);
        *chosen_view = view;
        // The rival gets the same search, so the ambiguity test weighs the two at their
        // best, and is measured against the moved choice as the screen measured it.
        let noise = noise_of(&fine.scan_from_sample);
        let chosen_sub = quality::measure(model, subset, &fine.scan_from_sample, d_in);
        // A search that moved only the choice must not make an ambiguous view look
        // decided: the rival is credited with at least the choice's own gain in fitness
        // and RMSE, and of the points told apart before and after the search the
        // comparison less in the choice's favour stands.
        let gain = quality.fitness - before.fitness;
        let tighter = quality.inlier_rmse_mm / before.inlier_rmse_mm.max(1e-9);
        *rival = rival.and_then(|old| {
            let pose = slide::unslide(model, feats, &old.pose, params)
                .filter(|u| !contradicts(&view_of(&u.icp.scan_from_sample)))
                .map_or(old.pose, |u| u.icp.scan_from_sample);
            let (now, _) = against(&pose, &fine.scan_from_sample, quality, &chosen_sub, noise)?;
            let lead = |e: &quality::Exclusive| e.chosen_only as i64 - e.rival_only as i64;
            Some(Rival {
                fitness: now.fitness.max(old.fitness + gain),
                rmse_mm: now.rmse_mm.min(old.rmse_mm * tighter),
                apart: if lead(&now.apart) <= lead(&old.apart) { now.apart } else { old.apart },
                ..now
            })
        });
        true
    };
    // Every candidate through the cheap screens (in parallel, each on its own): the pose as
    // it is (the coarse stage's own), then after one short ICP at the feature level, scored
    // there. The strongest go on first and at most REFINED of them through the fine ICP: one
    // that screens weaker cannot win, and the count, not a clock, bounds the cost of a scan
    // with many rivals, so the answer stays the same on any machine.
    let mut refined: Vec<Iso3> = Vec::new();
    // Where the refined candidates landed: after the middle ICP level and after the last.
    let mut landed: Vec<Iso3> = Vec::new();
    // The refined rivals weighed against the choice, and the choices a rival replaced.
    let mut weighed: Vec<Iso3> = Vec::new();
    // The choice the slide search last ran on (its result, when it moved the choice).
    let mut searched: Option<Iso3> = None;
    let (mut verified, mut main_screen) = (verified, main_screen);
    // [`ROUNDS`] at most: the twins and half turns above are those of the first choice, so
    // when a rival replaces it (or the slide search moves it), the new choice's own are
    // screened and refined in the next round (a pocketed block's coarse choice, 62° off,
    // replaced by the truth turned half-way round: the truth is that pose's half turn, never
    // among the first round's candidates).
    for round in 0..ROUNDS {
        let (mut this_round, mut replaced) = (0, false);
        // A choice the gate would refuse on its own (it contradicts the free space, or fits
        // looser than the RMSE limit) lets weaker candidates through the screens: a pose
        // explaining more of the scan with a fixture can outscore the part itself (a
        // housing: 0.50 of the scan at 0.20 mm, refused, against the truth's 0.37 at 0.06 mm).
        let weak_choice = weak(&chosen_view, &quality);
        let (screen_margin, hopeless) = if weak_choice { (WEAK_SCREEN, WEAK_HOPELESS) } else { (0.05, HOPELESS) };
        let mut screened: Vec<(usize, Iso3, f64)> = candidates
            .par_iter()
            .enumerate()
            .filter_map(|(k, alt)| {
                if k < verified && ransac::evaluate(model, feats, *alt).fitness < main_screen - 0.2 {
                    return None;
                }
                // The screen's ICP with a look every few iterations; a candidate that reaches
                // the chosen pose's basin is done: its fine refinement would only confirm the
                // choice, and it is skipped below. Most of a scan's candidates are the choice's
                // near copies (11 of 15 on the bench scans, 0.4–15 mm off), which ran all 15
                // iterations to land there.
                let in_basin = |pose: &Iso3| math::rms_between(fpts, pose, &fine.scan_from_sample) <= IN_BASIN * d_in;
                let (r, stopped) =
                    icp::icp_watched(&screen_source, &coarse_target, *alt, &screen, SCREEN_STEP, &in_basin);
                if stopped {
                    return None;
                }
                let pose = r.scan_from_sample;
                let f = ransac::evaluate(model, feats, pose).fitness;
                (f >= main_screen - screen_margin).then_some((k, pose, f))
            })
            .collect();
        screened.sort_by(|a, b| b.2.total_cmp(&a.2).then(a.0.cmp(&b.0)));
        for (k, screened, _) in screened {
            // Already in the chosen pose's basin (the feature-level ICP lands within a few
            // hundredths of a mm of it), or in one refined before: the fine refinement would
            // only confirm that.
            if math::rms_between(fpts, &screened, &fine.scan_from_sample) <= d_in
                || refined.iter().any(|r| math::rms_between(fpts, &screened, r) <= d_in)
            {
                continue;
            }
            if this_round == REFINED {
                break;
            }
            refined.push(screened);
            this_round += 1;
            // A rival that explains clearly less than the choice once in the fine basin can
            // neither replace it nor make it ambiguous (every rule below asks for at least the
            // choice's fitness less 0.1): the last level would only pin down a loser.
            // When the choice fails the gate on its own, a rival that fits nowhere a third of
            // the way through the middle level is dropped there (that level's only state is
            // the pose, so the two parts add up to one run).
            let mut mid = icp::refine_levels(model, feats, screened, params, MID_LOOK, icp::Levels::Middle);
            if !mid.converged && mid.iterations == MID_LOOK {
                if weak_choice && fits_nowhere(&quality::measure(model, subset, &mid.scan_from_sample, d_in)) {
                    continue;
                }
                let rest =
                    icp::refine_levels(model, feats, mid.scan_from_sample, params, 15 - MID_LOOK, icp::Levels::Middle);
                mid = icp::IcpResult { iterations: mid.iterations + rest.iterations, ..rest };
            }
            // Landed in the chosen pose's basin, or where a candidate refined before landed (the
            // twins of a plate with a row of holes: four of one round's eight ended on the same
            // pose): the last level would end where that one did.
            let landed_before = math::rms_between(fpts, &mid.scan_from_sample, &fine.scan_from_sample) <= d_in
                || landed.iter().any(|p| math::rms_between(fpts, &mid.scan_from_sample, p) <= d_in);
            landed.push(mid.scan_from_sample);
            if landed_before {
                continue;
            }
            let q_mid = quality::measure(model, subset, &mid.scan_from_sample, d_in);
            if q_mid.fitness < chosen_sub.fitness - hopeless || (weak_choice && fits_nowhere(&q_mid)) {
                continue;
            }
            let last = icp::refine_levels(model, feats, mid.scan_from_sample, params, 15, icp::Levels::Last);
            let r = icp::IcpResult { iterations: mid.iterations + last.iterations, ..last };
            landed.push(r.scan_from_sample);
            let offset = math::rms_between(fpts, &r.scan_from_sample, &fine.scan_from_sample);
            if offset <= d_in {
                continue; // the same pose, reached from elsewhere
            }
            let rival_view = view_of(&r.scan_from_sample);
            if contradicts(&rival_view) {
                continue;
            }
            // The rival on the chosen pose's full-level scale, and its own quality.
            let Some((this, q)) =
                against(&r.scan_from_sample, &fine.scan_from_sample, &quality, &chosen_sub, chosen_noise)
            else {
                continue;
            };
            let (q_fitness, twin, apart) = (this.fitness, this.twin, this.apart);
            // A rival wins when it explains more of the scan as precisely, or about as much of
            // it markedly more precisely (the chosen pose then fails the ambiguity test as a
            // rival). At the noise floor, the points each pose explains and the other does not
            // decide first: a rival explaining clearly more wins, one explaining clearly less
            // never.
            // Explaining a tenth more of the scan outweighs a looser fit (the part's own beads
            // and pits against a fixture's clean faces), up to the ambiguity test's ratio.
            let looser = if q_fitness > quality.fitness + CLEARLY_MORE { quality::AMBIGUOUS_RMSE_RATIO } else { 1.2 };
            let more = q_fitness > quality.fitness + 0.01 && q.inlier_rmse_mm <= chosen_sub.inlier_rmse_mm * looser;
            let tighter = q_fitness >= quality.fitness - params.gate.ambiguity_margin
                && q.inlier_rmse_mm * quality::AMBIGUOUS_RMSE_RATIO < chosen_sub.inlier_rmse_mm;
            // The choice's copy shifted by a repeat of the part replaces it only by explaining
            // more of the scan: on a view of the repeated features such a copy passes the free
            // space and the gate about as often as the choice fails them (a support a point
            // short), so the two rules below, which ask only that, are not for it.
            let unshifted = k < shifted;
            // A rival consistent with the free space replaces a choice that is not.
            let freer = unshifted && contradicts(&chosen_view) && q_fitness >= quality.fitness - 0.1;
            // A rival the gate's own tests pass replaces a choice they fail, if it explains
            // a fair share of what the choice explains and the points each explains alone
            // do not speak for the choice.
            let cleaner = unshifted
                && weak(&chosen_view, &quality)
                && !weak(&rival_view, &q)
                && q_fitness >= CLEANER_SHARE * quality.fitness
                && !apart.chosen_clearly_better();
            // Between twins everything but the feature that breaks the symmetry is the same
            // surface, so the few points only one of them explains decide.
            let twin_better = twin.is_some() && apart.rival_only >= 2 * apart.chosen_only + quality::TWIN_POINTS;
            if freer
                || cleaner
                || twin_better
                || apart.rival_clearly_better()
                || ((more || tighter) && !apart.chosen_clearly_better())
            {
                let swapped =
                    quality::Exclusive { chosen_only: apart.rival_only, rival_only: apart.chosen_only, ..apart };
                // A choice that contradicts the scan is no rival of its replacement.
                let demoted = (!contradicts(&chosen_view)).then_some(Rival {
                    fitness: quality.fitness,
                    offset_mm: offset,
                    rmse_mm: quality.inlier_rmse_mm,
                    apart: swapped,
                    twin,
                    pose: fine.scan_from_sample,
                });
                quality = quality::measure(model, &feats.fine.points, &r.scan_from_sample, d_in);
                fine = r;
                chosen_sub = q;
                chosen_noise = noise_of(&fine.scan_from_sample);
                chosen_view = rival_view;
                replaced = true;
                // Every rival weighed so far, measured against the new choice, and the demoted
                // choice: the one the gate must weigh stays (the kept one alone is not enough:
                // it was the strongest against the old choice, and a precise rival it
                // outranked there may make the new choice ambiguous).
                let margin = params.gate.ambiguity_margin;
                rival = weighed
                    .iter()
                    .filter_map(|p| against(p, &fine.scan_from_sample, &quality, &chosen_sub, chosen_noise))
                    .map(|(k, _)| k)
                    .chain(demoted)
                    .reduce(|a, b| if b.weighs_more_than(&a, &quality, margin) { b } else { a });
                weighed.push(this.pose);
                weighed.extend(demoted.map(|d| d.pose));
            } else {
                if rival.as_ref().is_none_or(|k| this.weighs_more_than(k, &quality, params.gate.ambiguity_margin)) {
                    rival = Some(this);
                }
                weighed.push(this.pose);
            }
        }
        if round + 1 == ROUNDS || params.initial.is_some() {
            break;
        }
        if !replaced {
            // The choice stands: its slide search now, and when it moved, the twins and half
            // turns of the moved choice in the second round (a pocketed block's choice, a half
            // turn of the truth slid 0.8 mm: its half turn before the move missed the truth).
            searched = Some(fine.scan_from_sample);
            if !slide_choice(&mut fine, &mut quality, &mut chosen_view, &mut rival) {
                break;
            }
            searched = Some(fine.scan_from_sample);
            chosen_sub = quality::measure(model, subset, &fine.scan_from_sample, d_in);
            chosen_noise = noise_of(&fine.scan_from_sample);
        }
        let twins = model
            .symmetries
            .iter()
            .map(|s| fine.scan_from_sample * s.motion)
            .chain(model.half_turns.iter().map(|m| fine.scan_from_sample * m))
            .collect();
        (candidates, shifted) = with_repeats(twins, model, &fine.scan_from_sample, fits_nowhere(&quality));
        verified = 0;
        main_screen = ransac::evaluate(model, feats, fine.scan_from_sample).fitness;
    }
    // Searched once more when the choice changed after the first search.
    if searched != Some(fine.scan_from_sample) {
        slide_choice(&mut fine, &mut quality, &mut chosen_view, &mut rival);
    }
    quality.runner_up_fitness = rival.map(|r| r.fitness);
    quality.runner_up_offset_mm = rival.map(|r| r.offset_mm);
    quality.runner_up_rmse_mm = rival.map(|r| r.rmse_mm);
    quality.runner_up_exclusive = rival.map(|r| r.apart);
    quality.runner_up_twin = rival.and_then(|r| r.twin);
    timings.icp_ms += ms(t);
    let t = Instant::now();
    let view = chosen_view;
    quality.see_through = view.fraction();
    quality.support = view.support();
    quality.see_through_region = view.hole();
    quality.support_plane = feats.support_points as f64 / feats.scene().len().max(1) as f64;
    // The noise floor of single measurements, as the difference stage judges them (the fine
    // level averages points per voxel and would understate it): an even subset of the scan.
    let stride = scan.points.len().div_ceil(NOISE_POINTS).max(1);
    let raw: Vec<[f32; 3]> = scan.points.iter().step_by(stride).copied().collect();
    quality.noise_mm = quality::noise_floor(model, &raw, &fine.scan_from_sample, feats.inlier_distance_mm);
    timings.quality_ms = ms(t);
    timings.total_ms = ms(t0);

    Registration {
        scan_from_sample: fine.scan_from_sample,
        quality,
        iterations: fine.iterations,
        converged: fine.converged,
        coarse,
        scales: model.scales,
        scan_spacing_mm: feats.spacing_mm,
        timings,
        runner_up: rival.map(|r| r.pose),
        symmetries: model.symmetries.clone(),
        support_planes: feats.support_planes.clone(),
        support_tolerance_mm: feats.support_tolerance_mm,
    }
}

/// `candidates` followed by `choice` moved by each of the part's repeats both ways (the view
/// of a hole pattern and one edge also fits the pose shifted by the pitch), and the index
/// where those shifted copies begin. None for a choice that fits nowhere (`hopeless`): a
/// copy shifted by the pitch lies on the repeated features only where the choice itself
/// does, and a wrong workpiece's refusal would pay for screening them.
fn with_repeats(mut candidates: Vec<Iso3>, model: &SampleModel, choice: &Iso3, hopeless: bool) -> (Vec<Iso3>, usize) {
    let start = candidates.len();
    if !hopeless {
        candidates.extend(model.repeats.iter().flat_map(|r| [choice * r.motion, choice * r.motion.inverse()]));
    }
    (candidates, start)
}
