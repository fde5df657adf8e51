//! The congruent-copy search: the other poses a symmetric view allows, found on the sample
//! itself, for the runner-up screen of [`super::register`].

use super::{model, ransac, RegistrationParams, SampleModel, ScanFeatures};
use crate::cloud::PointCloud;
use crate::math::{self, Iso3};

/// Distinct congruent-copy poses (see [`congruent_alternatives`]) screened as runners-up.
const CONGRUENT: usize = 2;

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
    let region = PointCloud::with_normals(
        covered.iter().map(|&j| pts[j]).collect(),
        covered.iter().map(|&j| normals[j]).collect(),
    );
    let region = ScanFeatures {
        spacing_mm: feats.spacing_mm,
        feature_level: model::Level::new(region, voxel),
        features: covered.iter().map(|&j| model.features[j]).collect(),
        projected: covered.iter().map(|&j| model.projected[j]).collect(),
        fine: PointCloud::default(),
        icp_source: Vec::new(),
        inlier_distance_mm: feats.inlier_distance_mm,
    };
    let apart = model.scales.feature_radius_mm as f32;
    // Every QUERY_STRIDE-th region point asks for its match: a few hundred matches are plenty
    // for RANSAC, and the distance matrix shrinks by the stride.
    const QUERY_STRIDE: usize = 4;
    let q_feats: Vec<_> = region.projected.iter().step_by(QUERY_STRIDE).copied().collect();
    let q_pts: Vec<[f32; 3]> = region.feature_level.cloud.points.iter().step_by(QUERY_STRIDE).copied().collect();
    let near = crate::features::nearest_apart(&q_feats, &q_pts, &model.projected, pts, apart);
    let matches: Vec<ransac::Match> =
        near.iter().enumerate().filter_map(|(i, m)| m.map(|(j, _)| (j, i * QUERY_STRIDE))).collect();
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
        // A copy lies clearly elsewhere: a motion that moves R by less than two feature radii
        // slides it over itself (on smooth or flat faces that always fits a little), and
        // two motions that differ by less than a feature radius are one copy.
        if f >= 0.8
            && math::rms_between(r_pts, &m, &Iso3::identity()) > 2.0 * f64::from(apart)
            && motions.iter().all(|o| math::rms_between(r_pts, &m, o) > f64::from(apart))
        {
            motions.push(m);
        }
        if motions.len() == CONGRUENT {
            break;
        }
    }
    motions.into_iter().map(|m| pose * m).collect()
}
