//! The sample's own symmetries ([`self_symmetries`], once per model) and the congruent-copy
//! search of one view ([`congruent_alternatives`]): the other poses a symmetric part or view
//! allows, found on the sample itself, for the runner-up screen of [`super::register`].

use super::{clique, icp, model, ransac, RegistrationParams, SampleModel, ScanFeatures};
use crate::cloud::PointCloud;
use crate::features::PROJECTED_DIMS as PROJECTED;
use crate::math::{self, Iso3};

/// A rigid motion that carries the sample (nearly) onto itself.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleSymmetry {
    /// The motion, sample frame to sample frame.
    pub motion: Iso3,
    /// Share of the sample's fine-level points that the motion puts on the sample's surface
    /// (within 1.5 fine voxels, normals alike): 1 for an exact symmetry, less for a part that is
    /// symmetric but for a feature or two.
    pub fitness: f64,
}

impl SampleSymmetry {
    /// The motion carries the whole sample onto itself to the sampling of the surface: no
    /// view of the part can tell the two poses apart.
    pub fn is_exact(&self) -> bool {
        self.fitness >= EXACT_SYMMETRY
    }
}

/// Self-fitness of an exact symmetry ([`SampleSymmetry::is_exact`]): the exactly symmetric
/// parts measure 0.999–1, a housing symmetric but for one boss 0.98, a flange but for a
/// flat on its rim 0.96.
pub const EXACT_SYMMETRY: f64 = 0.99;

/// Least self-fitness of a symmetry worth trying on every scan (a housing symmetric but for
/// one boss measures 0.9 and more; a part with no symmetry stays below 0.5).
const MIN_SYMMETRY: f64 = 0.7;

/// Symmetries kept at most.
const SYMMETRIES: usize = 8;

/// The rigid motions that carry the sample onto itself, best first (none for most parts):
/// self-registration of the model. Every feature-level point is matched, by FPFH, to the most
/// similar sample point more than a feature radius away; RANSAC and the consistency graph
/// propose motions from these matches; each is refined by ICP of the sample onto itself and
/// kept when it puts at least [`MIN_SYMMETRY`] of the sample on its own surface and moves
/// the sample by more than two feature radii. Deterministic (seeded by `params.seed`).
pub fn self_symmetries(model: &SampleModel, params: &RegistrationParams) -> Vec<SampleSymmetry> {
    let pts = &model.feature_level.cloud.points;
    let normals = model.feature_level.normals();
    if pts.len() < 30 || normals.len() != pts.len() {
        return Vec::new();
    }
    let whole = region_features(model, (0..pts.len()).collect(), model.scales.sample_spacing_mm, 0.0);
    let apart = model.scales.feature_radius_mm as f32;
    let matches = matches_apart(model, &whole, apart);
    if matches.len() < 3 {
        return Vec::new();
    }
    let search = RegistrationParams { max_iterations: params.max_iterations.min(CONGRUENT_DRAWS), ..params.clone() };
    let found = ransac::ransac_over(model, &whole, &matches, &search);
    let mut proposals: Vec<Iso3> = std::iter::once(found.scan_from_sample)
        .chain(found.alternatives.iter().map(|a| a.0))
        .chain(clique::clique_hypotheses(model, &whole, &matches).into_iter().map(|c| c.0))
        .collect();
    proposals.truncate(2 * SYMMETRIES);
    let target =
        icp::Target { points: pts, normals, index: &model.feature_level.grid, spacing_mm: model.scales.voxel_mm };
    let settings = icp::IcpSettings::new(params.icp, model.scales.icp_max_distance_mm, 15, 1e-4);
    use rayon::prelude::*;
    // The feature level proposes: a short ICP of an even subset, scored on all of it.
    let coarse_stride = pts.len().div_ceil(SELF_COARSE_POINTS).max(1);
    let coarse_subset: Vec<[f32; 3]> = pts.iter().step_by(coarse_stride).copied().collect();
    let mut coarse: Vec<(Iso3, f64)> = proposals
        .par_iter()
        .map(|m| {
            let motion = icp::icp(&coarse_subset, &target, *m, &settings).scan_from_sample;
            (motion, ransac::evaluate(model, &whole, motion).fitness)
        })
        .collect();
    coarse.sort_by(|a, b| b.1.total_cmp(&a.1));
    let mut distinct: Vec<Iso3> = Vec::new();
    for (m, f) in coarse {
        if f < MIN_SYMMETRY || distinct.len() == SYMMETRIES {
            break;
        }
        if moves_apart(pts, &m, &distinct, f64::from(apart)) {
            distinct.push(m);
        }
    }
    // The fine level decides, since a motion that moves a hole by a voxel still fits the
    // coarse voxels: fine ICP over an even subset, then the share of that subset the motion
    // puts on the fine surface.
    let fine_pts = &model.fine.cloud.points;
    let (fine_subset, stride) = fine_self_subset(model);
    let fine_target = icp::Target {
        points: fine_pts,
        normals: model.fine.normals(),
        index: &model.fine.grid,
        spacing_mm: model.scales.fine_voxel_mm,
    };
    let fine_settings =
        icp::IcpSettings { max_distance_mm: 3.0 * model.scales.fine_voxel_mm, max_iterations: 10, ..settings };
    let refine = |m: &Iso3| {
        let motion = icp::icp(&fine_subset, &fine_target, *m, &fine_settings).scan_from_sample;
        SampleSymmetry { motion, fitness: fine_self_fitness(model, &fine_subset, stride, &motion) }
    };
    let mut out: Vec<SampleSymmetry> = distinct.par_iter().map(refine).filter(|s| s.fitness >= MIN_SYMMETRY).collect();
    // Symmetries compose: the search above may find a 45° turn of an eight-fold flange and
    // its 90° turn but not its 135° one. Products of the motions found are tried until no new
    // one passes (each at most once per round, so this ends).
    for _ in 0..SYMMETRIES {
        let known: Vec<Iso3> = out.iter().map(|s| s.motion).collect();
        let mut products: Vec<Iso3> = Vec::new();
        for a in &known {
            for b in &known {
                let c = a * b;
                if products.len() + known.len() < SYMMETRIES
                    && moves_apart(pts, &c, &known, f64::from(apart))
                    && moves_apart(pts, &c, &products, f64::from(apart))
                {
                    products.push(c);
                }
            }
        }
        let refined: Vec<SampleSymmetry> = products.par_iter().map(refine).collect();
        let before = out.len();
        let mut known = known;
        for s in refined {
            // The ICP may carry a product onto a motion already known.
            if s.fitness >= MIN_SYMMETRY && moves_apart(pts, &s.motion, &known, f64::from(apart)) {
                known.push(s.motion);
                out.push(s);
            }
        }
        if out.len() == before {
            break;
        }
    }
    out.sort_by(|a, b| b.fitness.total_cmp(&a.fitness));
    out
}

/// Translations that carry a good share of the sample onto itself without being symmetries
/// of it (none for most parts): a plate's hole pattern shifted by its pitch, a row of ribs
/// by theirs. A view that sees only the repeated features and one edge of the part lies
/// under the true pose and under that pose shifted by the pitch, and feature matches, all
/// alike, rarely propose the true one, so the runner-up screen tries the choice moved by
/// each of these both ways.
///
/// Found by voting: the feature-level points whose descriptors stand out from the part's
/// flat faces (the most distinctive quarter, at most [`REPEAT_POINTS`]) are each paired
/// with their [`REPEAT_PARTNERS`] most similar others with the normal alike (a translation
/// keeps normals) more than two feature radii away; each pair votes for its offset in bins
/// of two voxels. The [`REPEATS`] strongest offsets (each bin with its neighbours, their
/// votes' mean offset; no two within two bins, a pair's opposite counted as the same) are
/// kept when they put at least [`MIN_REPEAT`] of the sample on its own surface, move it by
/// two feature radii, and are no symmetry already known. Deterministic.
pub fn self_translations(model: &SampleModel, symmetries: &[SampleSymmetry]) -> Vec<SampleSymmetry> {
    let pts = &model.feature_level.cloud.points;
    let normals = model.feature_level.normals();
    let feats = &model.projected;
    let n = pts.len().min(normals.len()).min(feats.len());
    if n < 30 {
        return Vec::new();
    }
    // Distinctiveness: distance from the mean descriptor (flat faces sit near it).
    let mut mean = [0f32; PROJECTED];
    for f in &feats[..n] {
        for (m, v) in mean.iter_mut().zip(f) {
            *m += v / n as f32;
        }
    }
    let sq = |a: &[f32; PROJECTED], b: &[f32; PROJECTED]| a.iter().zip(b).map(|(x, y)| (x - y) * (x - y)).sum::<f32>();
    let from_mean = |f: &[f32; PROJECTED]| sq(f, &mean);
    let mut order: Vec<usize> = (0..n).collect();
    order.sort_by(|&a, &b| from_mean(&feats[b]).total_cmp(&from_mean(&feats[a])).then(a.cmp(&b)));
    order.truncate((n / 4).max(30));
    let stride = order.len().div_ceil(REPEAT_POINTS).max(1);
    let salient: Vec<usize> = order.into_iter().step_by(stride).collect();
    let apart2 = (2.0 * model.scales.feature_radius_mm).powi(2) as f32;
    let bin = 2.0 * model.scales.voxel_mm;
    let key = |t: [f32; 3]| t.map(|c| (f64::from(c) / bin).round() as i64);
    use rayon::prelude::*;
    // Per salient point, its most similar partners' offsets (a pair and its opposite are
    // one translation, taken the way whose first nonzero bin coordinate is positive).
    let offsets: Vec<Vec<[f32; 3]>> = salient
        .par_iter()
        .map(|&i| {
            let mut near: Vec<(f32, usize)> = salient
                .iter()
                .filter(|&&j| {
                    j != i
                        && math::to_vec(&normals[i]).dot(&math::to_vec(&normals[j])) > 0.95
                        && math::dist2(&pts[i], &pts[j]) > apart2
                })
                .map(|&j| (sq(&feats[i], &feats[j]), j))
                .collect();
            near.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            near.iter()
                .take(REPEAT_PARTNERS)
                .map(|&(_, j)| {
                    let t = [0, 1, 2].map(|k| pts[j][k] - pts[i][k]);
                    let k = key(t);
                    if (k[0], k[1], k[2]) < (0, 0, 0) {
                        t.map(|c| -c)
                    } else {
                        t
                    }
                })
                .collect()
        })
        .collect();
    // Per bin: its votes and their sum, for the mean offset.
    let mut votes: std::collections::BTreeMap<[i64; 3], (usize, [f64; 3])> = std::collections::BTreeMap::new();
    for t in offsets.into_iter().flatten() {
        let e = votes.entry(key(t)).or_insert((0, [0.0; 3]));
        e.0 += 1;
        for (sum, v) in e.1.iter_mut().zip(t) {
            *sum += f64::from(v);
        }
    }
    // A bin with its neighbours: the count and the mean offset of their votes.
    let around = |k: &[i64; 3]| -> (usize, [f64; 3]) {
        let (mut count, mut sum) = (0, [0.0; 3]);
        for dx in -1..=1 {
            for dy in -1..=1 {
                for dz in -1..=1 {
                    if let Some((c, s)) = votes.get(&[k[0] + dx, k[1] + dy, k[2] + dz]) {
                        count += c;
                        (0..3).for_each(|a| sum[a] += s[a]);
                    }
                }
            }
        }
        (count, sum.map(|v| v / count.max(1) as f64))
    };
    let mut ranked: Vec<([i64; 3], usize, [f64; 3])> = votes
        .keys()
        .map(|k| {
            let (c, mean) = around(k);
            (*k, c, mean)
        })
        .collect();
    ranked.sort_by(|a, b| b.1.cmp(&a.1).then(a.0.cmp(&b.0)));
    let mut picked: Vec<([i64; 3], [f64; 3])> = Vec::new();
    for (k, v, mean) in ranked {
        if picked.len() == REPEATS || v < REPEAT_VOTES {
            break;
        }
        let close = |p: &[i64; 3], q: &[i64; 3]| (0..3).all(|a| (p[a] - q[a]).abs() <= 2);
        if picked.iter().all(|(p, _)| !close(p, &k) && !close(&p.map(|c| -c), &k)) {
            picked.push((k, mean));
        }
    }
    // The voted offset as it is: an ICP of the sample onto itself would slide it along the
    // faces (a plate's copy shifted by any amount still lies on the plate) away from the
    // pitch the features agree on. Its self-fitness at the fine level is measured, not
    // refined.
    let apart = model.scales.feature_radius_mm;
    let known: Vec<Iso3> = symmetries.iter().map(|s| s.motion).collect();
    let (fine_subset, fine_stride) = fine_self_subset(model);
    let mut out: Vec<SampleSymmetry> = Vec::new();
    for (_, t) in picked {
        let motion = Iso3::translation(t[0], t[1], t[2]);
        let fitness = fine_self_fitness(model, &fine_subset, fine_stride, &motion);
        let kept: Vec<Iso3> = out.iter().flat_map(|s| [s.motion, s.motion.inverse()]).collect();
        let moves = |others: &[Iso3]| moves_apart(pts, &motion, others, apart);
        if fitness >= MIN_REPEAT && moves(&known) && moves(&kept) {
            out.push(SampleSymmetry { motion, fitness });
        }
    }
    out
}

/// Salient feature-level points voting in [`self_translations`].
const REPEAT_POINTS: usize = 800;

/// Most similar partners of each salient point in [`self_translations`].
const REPEAT_PARTNERS: usize = 8;

/// Strongest offsets measured in [`self_translations`] (each kept or dropped by its
/// self-fitness; none is refined).
const REPEATS: usize = 3;

/// Least votes (with the neighbouring bins) of an offset worth measuring.
const REPEAT_VOTES: usize = 12;

/// Least self-fitness of a repeat: a plate's hole pattern shifted by its pitch keeps the
/// overlap of the plate with its shifted copy.
const MIN_REPEAT: f64 = 0.3;

/// Does motion `m` carry `pts` somewhere new: more than two `apart_mm` from where they are
/// (less only slides them over themselves, which on smooth or flat faces always fits a
/// little), and more than `apart_mm` from where each of `others` carries them (closer is
/// the same copy)?
fn moves_apart(pts: &[[f32; 3]], m: &Iso3, others: &[Iso3], apart_mm: f64) -> bool {
    math::rms_between(pts, m, &Iso3::identity()) > 2.0 * apart_mm
        && others.iter().all(|o| math::rms_between(pts, m, o) > apart_mm)
}

/// Feature-level points of the proposals' ICP.
const SELF_COARSE_POINTS: usize = 2_000;

/// Fine-level points of the self-fitness of a symmetry.
const SELF_FINE_POINTS: usize = 8_000;

/// An even subset of about [`SELF_FINE_POINTS`] of the sample's fine level and its stride,
/// the points a self-fitness ([`fine_self_fitness`]) is measured on.
fn fine_self_subset(model: &SampleModel) -> (Vec<[f32; 3]>, usize) {
    let fine_pts = &model.fine.cloud.points;
    let stride = fine_pts.len().div_ceil(SELF_FINE_POINTS).max(1);
    (fine_pts.iter().step_by(stride).copied().collect(), stride)
}

/// Share of `points` (every `stride`-th fine-level point, sample frame) that `motion` puts
/// within 1.5 fine voxels of the fine level with the normals alike.
fn fine_self_fitness(model: &SampleModel, points: &[[f32; 3]], stride: usize, motion: &Iso3) -> f64 {
    let normals = model.fine.normals();
    let reach = (1.5 * model.scales.fine_voxel_mm) as f32;
    let hits = points
        .iter()
        .enumerate()
        .filter(|(k, p)| {
            let q = math::to_f32(&motion.transform_point(&math::to_point(p)));
            model.fine.grid.nearest_within(&q, reach).is_some_and(|nb| {
                match (normals.get(k * stride), normals.get(nb.index)) {
                    (Some(a), Some(b)) => (motion.rotation * math::to_vec(a)).dot(&math::to_vec(b)) > 0.0,
                    _ => true,
                }
            })
        })
        .count();
    hits as f64 / points.len().max(1) as f64
}

/// The feature-level sample points `indices` as the scan side of a registration of the sample
/// onto itself.
fn region_features(model: &SampleModel, indices: Vec<usize>, spacing_mm: f64, inlier_distance_mm: f64) -> ScanFeatures {
    let pts = &model.feature_level.cloud.points;
    let normals = model.feature_level.normals();
    let region = PointCloud::with_normals(
        indices.iter().map(|&j| pts[j]).collect(),
        indices.iter().map(|&j| normals[j]).collect(),
    );
    ScanFeatures {
        spacing_mm,
        feature_level: model::Level::new(region, model.scales.voxel_mm),
        features: indices.iter().map(|&j| model.features[j]).collect(),
        projected: indices.iter().map(|&j| model.projected[j]).collect(),
        fine: PointCloud::default(),
        icp_source: Vec::new(),
        inlier_distance_mm,
        with_support: Vec::new(),
        support_planes: Vec::new(),
        support_points: 0,
        support_tolerance_mm: 0.0,
        doubtful_support: None,
    }
}

/// Every [`QUERY_STRIDE`]-th region point matched, by FPFH, to the most similar sample point
/// more than `apart_mm` away: `(sample index, region index)`.
fn matches_apart(model: &SampleModel, region: &ScanFeatures, apart_mm: f32) -> Vec<ransac::Match> {
    let q_feats: Vec<_> = region.projected.iter().step_by(QUERY_STRIDE).copied().collect();
    let q_pts: Vec<[f32; 3]> = region.feature_level.cloud.points.iter().step_by(QUERY_STRIDE).copied().collect();
    let near =
        crate::features::nearest_apart(&q_feats, &q_pts, &model.projected, &model.feature_level.cloud.points, apart_mm);
    near.iter().enumerate().filter_map(|(i, m)| m.map(|(j, _)| (j, i * QUERY_STRIDE))).collect()
}

/// Region points that ask for a match: a few hundred matches are plenty for RANSAC, and the
/// distance matrix shrinks by the stride.
const QUERY_STRIDE: usize = 4;

/// Distinct congruent-copy poses (see [`congruent_alternatives`]) screened as runners-up.
const CONGRUENT: usize = 4;

/// RANSAC draws of the congruent-copy search.
const CONGRUENT_DRAWS: usize = 4096;

/// Poses that would put a *congruent copy* of the scanned part of the sample onto the scan:
/// the other answers a symmetric view allows, for the runner-up check to score on the scan.
///
/// The RANSAC hypotheses of a nearly symmetric view can all sit around one of its poses,
/// leaving the other unseen (a riser-plate view passed the gate 60 mm off that way). So the
/// sample is asked directly: the feature-level sample points the scan covers under `pose`
/// (region R) are matched, by FPFH, to sample points more than a feature radius away, and
/// RANSAC looks for a motion M of the sample that carries another region onto R. Each
/// distinct M that explains at least 80 % of R and moves it by more than two feature radii
/// (at most [`CONGRUENT`] of them) gives the candidate `pose · M`, which the caller scores
/// on the scan like any runner-up. Costs 33–38 ms on the bench scenes (matching and
/// [`CONGRUENT_DRAWS`] RANSAC draws), plus the screening of the candidates.
pub(super) fn congruent_alternatives(
    model: &SampleModel,
    feats: &ScanFeatures,
    pose: &Iso3,
    params: &RegistrationParams,
) -> Vec<Iso3> {
    use rayon::prelude::*;
    let voxel = model.scales.voxel_mm;
    let eps = (1.5 * voxel) as f32;
    let pts = &model.feature_level.cloud.points;
    let normals = model.feature_level.normals();
    let covered: Vec<usize> = (0..pts.len().min(normals.len()))
        .into_par_iter()
        .filter(|&j| {
            let q = math::to_f32(&pose.transform_point(&math::to_point(&pts[j])));
            feats.feature_level.grid.nearest_within(&q, eps).is_some()
        })
        .collect();
    if covered.len() < 30 {
        return Vec::new();
    }
    let region = region_features(model, covered, feats.spacing_mm, feats.inlier_distance_mm);
    let apart = model.scales.feature_radius_mm as f32;
    let matches = matches_apart(model, &region, apart);
    if matches.len() < 3 {
        return Vec::new();
    }
    // Half the main search's minimum of draws: the copy, when there is one, is the dominant
    // structure among these matches.
    let search = RegistrationParams { max_iterations: params.max_iterations.min(CONGRUENT_DRAWS), ..params.clone() };
    // RANSAC between the sample and its own covered region: the "scan" side is the region,
    // so each hypothesis is a motion of the sample onto itself (`region_from_sample`).
    let found = ransac::ransac_over(model, &region, &matches, &search);
    let r_pts = &region.feature_level.cloud.points;
    let mut motions: Vec<Iso3> = Vec::new();
    let hypotheses = std::iter::once((found.scan_from_sample, found.fitness)).chain(found.alternatives);
    for (region_from_sample, f) in hypotheses {
        let m = region_from_sample;
        // A copy covers most of R and lies clearly elsewhere.
        if f >= 0.8 && moves_apart(r_pts, &m, &motions, f64::from(apart)) {
            motions.push(m);
        }
        if motions.len() == CONGRUENT {
            break;
        }
    }
    motions.into_iter().map(|m| pose * m).collect()
}
