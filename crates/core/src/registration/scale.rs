//! Scale-dependent defaults derived from the data (docs/DESIGN.md: "defaults work without
//! tuning").

use crate::cloud::{KdIndex, PointCloud};

/// Point spacing (mm) of a surface cloud, defined as 1/√(areal density).
///
/// The density is measured from the radius of the 10 nearest neighbours at up to 2 000
/// query points of an evenly strided subset of at most 30 000 points, scaled back by the
/// stride (for a surface, density scales with the subsampling factor). This costs the same
/// for 10 k and for 2 M points, and needs no kd-tree over the full cloud. Returns 0 for
/// fewer than 11 points.
pub fn point_spacing(cloud: &PointCloud) -> f64 {
    const K: usize = 10;
    let n = cloud.len();
    if n <= K {
        return 0.0;
    }
    let stride = n.div_ceil(30_000);
    let sub: Vec<[f32; 3]> = cloud.points.iter().step_by(stride).copied().collect();
    let index = KdIndex::new(&sub);
    let qstride = sub.len().div_ceil(2_000);
    let mut spacing: Vec<f64> = sub
        .iter()
        .step_by(qstride)
        .filter_map(|p| {
            let nb = index.knn(p, K + 1);
            let r = f64::from(nb.get(K)?.distance);
            // K neighbours in a disc of radius r, over `stride` times fewer points.
            (r > 0.0).then(|| (std::f64::consts::PI * r * r / (K as f64 * stride as f64)).sqrt())
        })
        .collect();
    if spacing.is_empty() {
        return 0.0;
    }
    let mid = spacing.len() / 2;
    let (_, m, _) = spacing.select_nth_unstable_by(mid, f64::total_cmp);
    *m
}

/// The feature voxel (mm) for a cloud of `points` points at `spacing` mm: the voxel that
/// leaves about `target` voxels of surface, and never less than 1.5 × the spacing.
///
/// Surface area is estimated as `points × spacing²`.
pub fn feature_voxel(points: usize, spacing: f64, target: usize) -> f64 {
    let area = points as f64 * spacing * spacing;
    (area / target.max(1) as f64).sqrt().max(1.5 * spacing)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn spacing_of_a_grid_and_of_its_subsample_agree() {
        let mut pts = Vec::new();
        for i in 0..400 {
            for j in 0..400 {
                pts.push([i as f32 * 0.25, j as f32 * 0.25, 0.0]);
            }
        }
        let s = point_spacing(&PointCloud::from_points(pts));
        assert!((s - 0.25).abs() < 0.04, "{s}");
    }
}
