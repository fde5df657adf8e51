//! The default coarse registration: mutual FPFH correspondences, RANSAC over them with
//! pairwise edge-length prerejection, confidence-based early stop, a refit over all
//! inliers, and verification of the best hypotheses by geometric fitness (normals alike);
//! the consistency-graph solver's hypotheses (`clique`) are verified and ranked with them,
//! and a second pass over the scan points the best leaves unexplained adds a few more.
//!
//! Each hypothesis is drawn from **two** oriented matches (point + normal): two oriented
//! points fix a rigid motion, so a hypothesis is all-inlier with probability w² instead of
//! the w³ of three-point sampling — on smooth cast parts, where only a few percent of FPFH
//! matches are right, that is the difference between finding the pose and not. Prerejection
//! checks everything a rigid motion preserves: the edge length, the angle between the two
//! normals, and the angle of each normal to the edge.
//!
//! Better than the paper's SAC-IA in the ways our PCL rebuild showed it must be:
//! hypotheses are scored on the correspondence set (O(matches), not O(points) kd-tree
//! queries), most are rejected before any scoring, and the result is a pure function of the
//! seed: iteration `i` draws from its own stream `Rng::stream(seed, i)` and batches are
//! reduced in iteration order, so 1 or 2 threads give the same transform.

use rayon::prelude::*;

use crate::features::mutual_nearest;
use crate::math::{to_f32, to_point, to_vec, Iso3, Pt3, Vec3};
use crate::rng::Rng;

use super::{rigid_fit, CoarseResult, RegistrationParams, SampleModel, ScanFeatures};

/// A putative match: `(sample feature-level index, scan feature-level index)`.
pub type Match = (usize, usize);

/// Nearest-neighbour matches in FPFH space (the sample's 16 leading principal components,
/// which hold nearly all of its variance) from every scan point to the sample, kept only
/// when mutual (the sample point's nearest scan feature is the same point). Falls back to
/// the one-way matches when fewer than 30 are mutual. Points with an empty histogram match
/// nothing.
pub fn feature_matches(model: &SampleModel, feats: &ScanFeatures) -> Vec<Match> {
    MatchSets::new(model, feats).for_ransac()
}

/// The one-way FPFH matches of every scan point, each with its descriptor distance and
/// whether it is mutual.
struct MatchSets {
    one_way: Vec<(Match, f32, bool)>,
}

impl MatchSets {
    fn new(model: &SampleModel, feats: &ScanFeatures) -> Self {
        let all: Vec<usize> = (0..feats.projected.len()).collect();
        Self::among(model, feats, &all)
    }

    /// The matches of the scan feature-level points `scan` alone (ascending indices): a
    /// sample descriptor is mutual with its nearest among them.
    fn among(model: &SampleModel, feats: &ScanFeatures, scan: &[usize]) -> Self {
        let usable = |f: &crate::features::Fpfh| f.iter().any(|&x| x != 0.0);
        let projected: Vec<[f32; crate::features::PROJECTED_DIMS]> = scan.iter().map(|&i| feats.projected[i]).collect();
        // Index maps, not poses: the nearest sample feature of each scan point, and back.
        let (nearest_sample, nearest_scan) = mutual_nearest(&projected, &model.projected);
        let one_way = nearest_sample
            .iter()
            .enumerate()
            .filter(|(k, _)| usable(&feats.features[scan[*k]]))
            .filter_map(|(k, m)| m.map(|(j, d)| ((j, k), d)))
            .filter(|&((j, _), _)| usable(&model.features[j]))
            .map(|((j, k), d)| ((j, scan[k]), d, nearest_scan[j].is_some_and(|(back, _)| back == k)))
            .collect();
        Self { one_way }
    }

    /// RANSAC's matches: the mutual ones, or all when fewer than 30 are mutual.
    fn for_ransac(&self) -> Vec<Match> {
        let mutual: Vec<Match> = self.one_way.iter().filter(|m| m.2).map(|m| m.0).collect();
        if mutual.len() >= 30 {
            mutual
        } else {
            self.one_way.iter().map(|m| m.0).collect()
        }
    }

    /// Every match, the mutual ones first, each group by descriptor distance (then scan
    /// index): the consistency graph takes the head of this list.
    fn ranked(&self) -> Vec<Match> {
        let mut all: Vec<&(Match, f32, bool)> = self.one_way.iter().collect();
        all.sort_by(|a, b| b.2.cmp(&a.2).then(a.1.total_cmp(&b.1)).then(a.0 .1.cmp(&b.0 .1)));
        all.into_iter().map(|m| m.0).collect()
    }
}

/// Two hypotheses are one pose: they differ by less than a voxel and 0.05 rad (≈ 3°).
pub(super) fn same_pose(a: &Iso3, b: &Iso3, voxel_mm: f64) -> bool {
    let delta = a.inverse() * b;
    delta.translation.vector.norm() < voxel_mm && delta.rotation.angle() < 0.05
}

struct Hypothesis {
    /// Geometric score on a fixed subsample of the scan (fraction within `eps`).
    score: f64,
    inliers: usize,
    iteration: usize,
    scan_from_sample: Iso3,
}

fn quick_score(model: &SampleModel, probe: &[(Pt3, Vec3)], scan_from_sample: &Iso3, eps: f32) -> f64 {
    let inv = scan_from_sample.inverse();
    let normals = model.feature_level.normals();
    let hits = probe
        .iter()
        .filter(|(q, n)| {
            model
                .feature_level
                .grid
                .nearest_within(&to_f32(&(inv * q)), eps)
                .is_some_and(|nb| faces_alike(normals.get(nb.index), &(inv.rotation * n)))
        })
        .count();
    hits as f64 / probe.len().max(1) as f64
}

/// Does a scan point's normal (moved into the sample frame) face the same side as the sample
/// point it lies on? A pose that lays the scan on the inside of the sample's surface — the
/// part turned inside out, the scan on its back faces — puts every point on the surface with
/// the normals opposed; counting such points made a flipped pose look as good as the right
/// one. A sample without normals accepts every point.
fn faces_alike(sample_normal: Option<&[f32; 3]>, scan_normal: &Vec3) -> bool {
    sample_normal.is_none_or(|n| to_vec(n).dot(scan_normal) > 0.0)
}

fn count_inliers(t: &Iso3, pairs: &[(Pt3, Pt3)], eps2: f64) -> usize {
    pairs.iter().filter(|(s, q)| (t * s - q).norm_squared() <= eps2).count()
}

/// Runs the default coarse registration: RANSAC over the mutual matches, and the
/// consistency-graph solver ([`super::clique`]) over the best of all matches; every
/// hypothesis of either is verified by the same geometric fitness, the best first. Never
/// fails: with no usable matches it returns the identity with zero fitness, which the quality
/// gate then refuses.
pub fn coarse_ransac(model: &SampleModel, feats: &ScanFeatures, params: &RegistrationParams) -> CoarseResult {
    let sets = MatchSets::new(model, feats);
    let mut result = ransac_over(model, feats, &sets.for_ransac(), params);
    let graph = super::clique::clique_hypotheses(model, feats, &sets.ranked());
    let voxel = model.scales.voxel_mm;
    // The point-pair vote, each pose brought into its basin by a short feature-level ICP
    // (the vote's bins are 12° and a few voxels wide).
    let voted = model.ppf.hypotheses(&feats.feature_level.cloud.points, feats.feature_level.normals(), voxel);
    let target = super::icp::Target {
        points: &model.feature_level.cloud.points,
        normals: model.feature_level.normals(),
        index: &model.feature_level.grid,
        spacing_mm: voxel,
    };
    let settle = super::icp::IcpSettings::new(params.icp, 4.0 * voxel, PPF_ICP_ITERATIONS, 1e-3);
    let stride = feats.feature_level.cloud.len().div_ceil(PPF_ICP_POINTS).max(1);
    let source: Vec<[f32; 3]> = feats.feature_level.cloud.points.iter().step_by(stride).copied().collect();
    let voted: Vec<(Iso3, usize)> = voted
        .into_par_iter()
        .map(|(pose, votes)| (super::icp::icp(&source, &target, pose, &settle).scan_from_sample, votes))
        .collect();
    let known: Vec<Iso3> =
        std::iter::once(result.scan_from_sample).chain(result.alternatives.iter().map(|a| a.0)).collect();
    let mut fresh: Vec<(Iso3, usize)> = Vec::new();
    for (pose, size) in graph.into_iter().chain(voted) {
        if !known.iter().chain(fresh.iter().map(|f| &f.0)).any(|k| same_pose(k, &pose, voxel)) {
            fresh.push((pose, size));
        }
    }
    let scored: Vec<(CoarseResult, usize)> =
        fresh.into_par_iter().map(|(pose, size)| (evaluate(model, feats, pose), size)).collect();
    for (r, size) in scored {
        merge(&mut result, r, size);
    }
    if let Some(rest) = second_pass(model, feats, &result, params) {
        let known: Vec<Iso3> =
            std::iter::once(result.scan_from_sample).chain(result.alternatives.iter().map(|a| a.0)).collect();
        // A few of them only: on a part the first pass found slightly off, its many poses
        // of the same basin would crowd the first pass's out of the screen.
        let found = std::iter::once((rest.scan_from_sample, rest.fitness)).chain(rest.alternatives.iter().copied());
        let fresh: Vec<(Iso3, f64)> =
            found.filter(|(pose, _)| !known.iter().any(|k| same_pose(k, pose, voxel))).take(SECOND_PASS_KEEP).collect();
        // They join as alternatives, never first: a pose the first pass found a few mm off
        // scores lower at the coarse level than a rival basin of the rest, yet its full ICP
        // is what finds the truth; the screen refines every alternative and lets the better win.
        for (pose, _) in fresh {
            let r = evaluate(model, feats, pose);
            let at = result.alternatives.partition_point(|a| a.1 >= r.fitness);
            result.alternatives.insert(at, (r.scan_from_sample, r.fitness));
        }
    }
    result
}

/// Puts hypothesis `r` (`inliers` agreeing matches) into `result`: first when it explains
/// more of the scan, else among the alternatives by fitness.
fn merge(result: &mut CoarseResult, r: CoarseResult, inliers: usize) {
    if r.fitness > result.fitness {
        let previous = (result.scan_from_sample, result.fitness);
        result.alternatives.insert(0, previous);
        result.scan_from_sample = r.scan_from_sample;
        result.fitness = r.fitness;
        result.rmse_mm = r.rmse_mm;
        result.inliers = inliers;
    } else {
        let at = result.alternatives.partition_point(|a| a.1 >= r.fitness);
        result.alternatives.insert(at, (r.scan_from_sample, r.fitness));
    }
}

/// Iterations of the short ICP that settles each point-pair hypothesis.
const PPF_ICP_ITERATIONS: usize = 10;

/// Scan feature-level points that ICP runs on.
const PPF_ICP_POINTS: usize = 2000;

/// Least share of the scan's feature level the best hypothesis must leave unexplained for
/// the second pass to run: below it there is no room for another object the part's size.
const SECOND_PASS_SHARE: f64 = 0.2;

/// Hypotheses of the second pass added to the first's.
pub(super) const SECOND_PASS_KEEP: usize = 3;

/// Sequential RANSAC: the same search over the scan points the best hypothesis leaves
/// unexplained. A fixture or a second object can gather the most consistent matches — a
/// box-like part fits a box-like fixture face for face, and its corners are the scan's most
/// distinctive descriptors — so the part itself never gets drawn; without the points that
/// pose explains, the part's matches are the majority. It draws from every one-way match of
/// the rest: mutual ones are too few there (72 of 1617 points on a pocketed block beside a
/// fixture, and the part was not found from them). `None` when there is too little left.
fn second_pass(
    model: &SampleModel,
    feats: &ScanFeatures,
    best: &CoarseResult,
    params: &RegistrationParams,
) -> Option<CoarseResult> {
    let inv = best.scan_from_sample.inverse();
    let reach = (2.0 * model.scales.voxel_mm) as f32;
    let pts = &feats.feature_level.cloud.points;
    let rest: Vec<usize> = (0..pts.len())
        .into_par_iter()
        .filter(|&i| model.feature_level.grid.nearest_within(&to_f32(&(inv * to_point(&pts[i]))), reach).is_none())
        .collect();
    if (rest.len() as f64) < SECOND_PASS_SHARE * pts.len() as f64 || rest.len() < 100 {
        return None;
    }
    let matches: Vec<Match> = MatchSets::among(model, feats, &rest).one_way.iter().map(|m| m.0).collect();
    let seeded = RegistrationParams { seed: params.seed ^ 0x5ec0_d9a5, ..params.clone() };
    let r = ransac_over(model, feats, &matches, &seeded);
    (r.fitness > 0.0).then_some(r)
}

/// [`coarse_ransac`] over given matches `(sample index, scan index)` into the two feature
/// levels.
pub fn ransac_over(
    model: &SampleModel,
    feats: &ScanFeatures,
    matches: &[Match],
    params: &RegistrationParams,
) -> CoarseResult {
    let pairs: Vec<(Pt3, Pt3)> = matches
        .iter()
        .map(|&(j, i)| (to_point(&model.feature_level.cloud.points[j]), to_point(&feats.feature_level.cloud.points[i])))
        .collect();
    let pair_normals: Vec<(Vec3, Vec3)> = matches
        .iter()
        .map(|&(j, i)| (to_vec(&model.feature_level.normals()[j]), to_vec(&feats.feature_level.normals()[i])))
        .collect();
    let voxel = model.scales.voxel_mm;
    let eps = 1.5 * voxel;
    let eps2 = eps * eps;
    let min_edge = 3.0 * voxel;
    const LENGTH_TOLERANCE: f64 = 0.1;
    const ANGLE_TOLERANCE: f64 = 0.15; // on cosines, ≈ 9° near perpendicular
    const BATCH: usize = 1024;
    const KEEP: usize = 16;

    // Hypotheses are ranked by how much of the scan they explain (on a fixed probe subset),
    // not by how many feature matches agree: on smooth parts a wrong pose can gather as many
    // agreeing matches as the right one, but not as much of the surface.
    let probe_stride = feats.feature_level.cloud.len().div_ceil(256).max(1);
    let probe: Vec<(Pt3, Vec3)> = feats
        .feature_level
        .cloud
        .points
        .iter()
        .zip(feats.feature_level.normals())
        .step_by(probe_stride)
        .map(|(p, n)| (to_point(p), to_vec(n)))
        .collect();
    let mut best: Vec<Hypothesis> = Vec::new();
    let mut needed = params.max_iterations;
    let mut drawn = 0;
    if pairs.len() >= 2 {
        while drawn < needed.min(params.max_iterations) {
            let end = (drawn + BATCH).min(params.max_iterations);
            let batch: Vec<Hypothesis> = (drawn..end)
                .into_par_iter()
                .filter_map(|it| {
                    let mut rng = Rng::stream(params.seed, it as u64);
                    let a = rng.below(pairs.len());
                    let b = rng.below(pairs.len());
                    if a == b {
                        return None;
                    }
                    let (s1, q1) = pairs[a];
                    let (s2, q2) = pairs[b];
                    let (ns1, nq1) = pair_normals[a];
                    let (ns2, nq2) = pair_normals[b];
                    // Prerejection: a rigid motion preserves the edge and every angle.
                    let es = s2 - s1;
                    let eq = q2 - q1;
                    let (ls, lq) = (es.norm(), eq.norm());
                    if ls < min_edge || lq < min_edge || (ls - lq).abs() > LENGTH_TOLERANCE * ls.max(lq) {
                        return None;
                    }
                    let (es, eq) = (es / ls, eq / lq);
                    if (ns1.dot(&ns2) - nq1.dot(&nq2)).abs() > ANGLE_TOLERANCE
                        || (ns1.dot(&es) - nq1.dot(&eq)).abs() > ANGLE_TOLERANCE
                        || (ns2.dot(&es) - nq2.dot(&eq)).abs() > ANGLE_TOLERANCE
                    {
                        return None;
                    }
                    // Two oriented points → four points, one rigid fit.
                    let arm = 0.5 * ls;
                    let quad = [(s1, q1), (s2, q2), (s1 + ns1 * arm, q1 + nq1 * arm), (s2 + ns2 * arm, q2 + nq2 * arm)];
                    let t = rigid_fit(quad.iter().map(|(s, q)| (*s, *q, 1.0)))?;
                    let inliers = count_inliers(&t, &pairs, eps2);
                    if inliers < 3 {
                        return None;
                    }
                    let score = quick_score(model, &probe, &t, eps as f32);
                    Some(Hypothesis { score, inliers, iteration: it, scan_from_sample: t })
                })
                .collect();
            drawn = end;
            best.extend(batch);
            best.sort_by(|x, y| {
                y.score.total_cmp(&x.score).then(y.inliers.cmp(&x.inliers)).then(x.iteration.cmp(&y.iteration))
            });
            best.truncate(KEEP * 8);
            if let Some(top) = best.first() {
                let w = top.inliers as f64 / pairs.len() as f64;
                let p_good = w * w;
                if p_good > 0.0 && p_good < 1.0 {
                    needed = ((1.0 - params.confidence).ln() / (1.0 - p_good).ln()).ceil() as usize;
                    needed = needed.max(8 * BATCH);
                } else if p_good >= 1.0 {
                    needed = drawn;
                }
            }
        }
    }

    // Refit each of the strongest distinct hypotheses on its inliers and verify it
    // geometrically on the feature-level clouds.
    let mut distinct: Vec<Hypothesis> = Vec::new();
    for h in best {
        let dup = distinct.iter().any(|d| same_pose(&d.scan_from_sample, &h.scan_from_sample, voxel));
        if !dup {
            distinct.push(h);
        }
        if distinct.len() == KEEP {
            break;
        }
    }
    let candidates: Vec<(CoarseResult, usize)> = distinct
        .into_par_iter()
        .map(|h| {
            let mut t = h.scan_from_sample;
            for _ in 0..3 {
                let inl = pairs.iter().filter(|(s, q)| (t * s - q).norm_squared() <= eps2).map(|(s, q)| (*s, *q, 1.0));
                match rigid_fit(inl) {
                    Some(r) => t = r,
                    None => break,
                }
            }
            let mut res = evaluate(model, feats, t);
            res.correspondences = pairs.len();
            res.inliers = count_inliers(&t, &pairs, eps2);
            (res, h.iteration)
        })
        .collect();
    let mut ranked = candidates;
    ranked.sort_by(|(a, ia), (b, ib)| b.fitness.total_cmp(&a.fitness).then(b.inliers.cmp(&a.inliers)).then(ia.cmp(ib)));
    let alternatives: Vec<(Iso3, f64)> = ranked.iter().skip(1).map(|(r, _)| (r.scan_from_sample, r.fitness)).collect();
    match ranked.into_iter().next() {
        Some((mut r, _)) => {
            r.iterations = drawn;
            r.alternatives = alternatives;
            r
        }
        None => {
            let mut r = evaluate(model, feats, Iso3::identity());
            r.correspondences = pairs.len();
            r.iterations = drawn;
            r
        }
    }
}

/// Geometric fitness and RMSE of `scan_from_sample` at the feature level: the fraction of
/// scan feature-level points with a sample feature-level point within 1.5 voxels whose normal
/// faces the same side.
pub fn evaluate(model: &SampleModel, feats: &ScanFeatures, scan_from_sample: Iso3) -> CoarseResult {
    let inv = scan_from_sample.inverse();
    let d_max = (1.5 * model.scales.voxel_mm) as f32;
    let pts = &feats.feature_level.cloud.points;
    let scan_normals = feats.feature_level.normals();
    let sample_normals = model.feature_level.normals();
    let parts: Vec<(usize, f64)> = pts
        .par_chunks(1024)
        .enumerate()
        .map(|(c, chunk)| {
            let mut n = 0;
            let mut s = 0.0;
            for (k, q) in chunk.iter().enumerate() {
                let p = to_f32(&inv.transform_point(&to_point(q)));
                let Some(nb) = model.feature_level.grid.nearest_within(&p, d_max) else { continue };
                let alike = scan_normals
                    .get(c * 1024 + k)
                    .is_none_or(|nq| faces_alike(sample_normals.get(nb.index), &(inv.rotation * to_vec(nq))));
                if alike {
                    n += 1;
                    s += f64::from(nb.distance).powi(2);
                }
            }
            (n, s)
        })
        .collect();
    let (n, s) = parts.iter().fold((0, 0.0), |a, b| (a.0 + b.0, a.1 + b.1));
    CoarseResult {
        scan_from_sample,
        correspondences: 0,
        inliers: 0,
        iterations: 0,
        fitness: if pts.is_empty() { 0.0 } else { n as f64 / pts.len() as f64 },
        rmse_mm: if n > 0 { (s / n as f64).sqrt() } else { f64::INFINITY },
        alternatives: Vec::new(),
    }
}
