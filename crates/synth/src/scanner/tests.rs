//! Each scanner effect on a known surface.

use super::*;
use crate::grid::RayGrid;
use crate::view::range_noise;
use crate::{generate, PointKind, SceneParams};

/// A flat 40 × 40 × 2 mm plate facing the scanner, its front face at z = `z`.
fn plate(z: f64) -> TriMesh {
    cuboid([40.0, 40.0, 2.0]).transformed(&Iso3::translation(0.0, 0.0, z + 1.0))
}

#[test]
fn noise_grows_with_range_squared_and_with_incidence() {
    let m = ScannerModel::default();
    let facing = [0.0, 0.0, -1.0];
    let at = |r: f64| m.range_sigma([0.0, 0.0, r], facing);
    assert!((at(400.0) - 0.02).abs() < 1e-12);
    assert!((at(450.0) / at(350.0) - (450.0f64 / 350.0).powi(2)).abs() < 1e-12);
    // 60° incidence doubles σ; grazing is capped at the gain.
    let tilted = |deg: f64| {
        let a = f64::to_radians(deg);
        m.range_sigma([0.0, 0.0, 400.0], [a.sin(), 0.0, -a.cos()])
    };
    assert!((tilted(60.0) / at(400.0) - 2.0).abs() < 1e-9);
    assert!((tilted(89.0) / at(400.0) - m.max_incidence_gain).abs() < 1e-9);
    // Measured: the spread along the ray is the σ asked for.
    let mut rng = Rng::new(3);
    let sigma = tilted(60.0);
    let r: Vec<f64> = (0..20_000).map(|_| norm(range_noise([0.0, 0.0, 400.0], sigma, &mut rng)) - 400.0).collect();
    let sd = (r.iter().map(|x| x * x).sum::<f64>() / r.len() as f64).sqrt();
    assert!((sd / sigma - 1.0).abs() < 0.03, "measured {sd}, asked {sigma}");
}

#[test]
fn a_mixed_pixel_lies_between_the_near_surface_and_the_background() {
    let mesh = plate(400.0);
    let rays = RayGrid::new(&mesh, 0.001);
    // Points across the front face, edge included.
    let points: Vec<V3> =
        (0..=40).flat_map(|i| (0..=40).map(move |j| [i as f64 - 20.0, j as f64 - 20.0, 400.0])).collect();
    let pixel = 0.5 / 400.0;
    let table = 450.0;
    let background = |dir: V3, _r: f64, _rng: &mut Rng| table / dir[2];
    let mixed = mixed_pixels(&points, &rays, pixel, 1.0, &background, &mut Rng::new(5));
    assert!(!mixed.is_empty(), "the plate's outline is a silhouette");
    for q in &mixed {
        assert!(q[2] > 404.5 && q[2] < 445.5, "{q:?} not between the plate (400) and the table (450)");
        // Only at the outline: within a pixel (plus rounding) of the plate's edge.
        let edge = (20.0 - q[0].abs() * 400.0 / q[2]).min(20.0 - q[1].abs() * 400.0 / q[2]);
        assert!(edge < 1.5, "{q:?} is {edge} mm inside the outline");
    }
    // The interior has no mixed pixels: every point's neighbours hit the plate.
    let interior: Vec<V3> = points.iter().copied().filter(|p| p[0].abs() < 15.0 && p[1].abs() < 15.0).collect();
    assert!(mixed_pixels(&interior, &rays, pixel, 1.0, &background, &mut Rng::new(5)).is_empty());
}

#[test]
fn a_dropout_patch_is_empty_and_small() {
    let points: Vec<V3> = (0..60).flat_map(|i| (0..60).map(move |j| [i as f64 * 0.5, j as f64 * 0.5, 400.0])).collect();
    let keep = dropout(&points, 1, [2.0, 2.0], &mut Rng::new(9));
    let removed: Vec<V3> = points.iter().zip(&keep).filter(|(_, k)| !**k).map(|(p, _)| *p).collect();
    assert!(!removed.is_empty());
    // Some point of the cloud is the patch center: everything within 2 mm of it is gone,
    // everything beyond is kept.
    let center = points.iter().find(|c| points.iter().zip(&keep).all(|(p, k)| *k == (dist2(*p, **c) > 4.0)));
    assert!(center.is_some(), "the removed points are not one 2 mm disc");
}

#[test]
fn organized_order_is_row_by_row() {
    let points: Vec<V3> = vec![[1.0, 1.0, 400.0], [-1.0, -1.0, 400.0], [1.0, -1.0, 400.0], [-1.0, 1.0, 400.0]];
    let order = organize(&points, 0.5 / 400.0);
    assert_eq!(order, vec![1, 2, 3, 0]);
}

#[test]
fn the_fixture_stands_beside_the_part() {
    let part = plate(400.0);
    for seed in 0..20 {
        let block = fixture_block(&part, &mut Rng::new(seed));
        assert_eq!(block.triangles.len(), 12);
        // A separating line in the image plane: some direction along which the whole block
        // lies beyond the whole part, by at least the 5 mm gap.
        let apart = (0..360).any(|deg| {
            let a = f64::from(deg).to_radians();
            let d = [a.cos(), a.sin(), 0.0];
            let part_max = part.vertices.iter().map(|v| dot(*v, d)).fold(f64::NEG_INFINITY, f64::max);
            let block_min = block.vertices.iter().map(|v| dot(*v, d)).fold(f64::INFINITY, f64::min);
            block_min > part_max + 4.9
        });
        assert!(apart, "seed {seed}: the block touches the part");
    }
}

#[test]
fn a_realistic_scan_has_every_effect_and_the_ideal_one_none() {
    let part = crate::builtin_part();
    let ideal = SceneParams { table: true, ..SceneParams::with_seed(11) };
    let real = SceneParams { scanner: Some(ScannerModel::default()), ..ideal.clone() };
    let (a, b) = (generate(&part, &ideal), generate(&part, &real));
    let count = |s: &crate::Scene, k: PointKind| s.kinds.iter().filter(|x| **x == k).count();
    assert_eq!(count(&a, PointKind::Clutter) + count(&a, PointKind::MixedPixel), 0);
    assert!(count(&b, PointKind::Clutter) > 500, "the fixture is seen");
    assert!(count(&b, PointKind::MixedPixel) > 20, "silhouettes give mixed pixels");
    assert_eq!(a.ridges.len(), 1);
    assert_eq!(b.ridges.len(), 1, "the bead survives dropout");
    assert!(count(&b, PointKind::Ridge) > 100);
    // Same pose, same bead placement stream: the scanner changes the measurement only.
    assert_eq!(a.scan_from_sample, b.scan_from_sample);
    // Organized: consecutive points are mostly image neighbours (within a few pixels).
    let near = b.scan.points.windows(2).filter(|w| {
        let d = (0..3).map(|k| (w[0][k] - w[1][k]).powi(2)).sum::<f32>();
        d < 4.0
    });
    assert!(near.count() * 10 > b.scan.len() * 8, "row order keeps neighbours together");
}

#[test]
fn multipath_echoes_lie_behind_inner_corners_only() {
    // An inner corner opened towards the scanner: a floor facing -x+(-z) and a wall facing
    // +x+(-z), meeting along the y axis at 400 mm, 0.5 mm grid, each 20 mm wide.
    let (s, c) = (std::f64::consts::FRAC_1_SQRT_2, std::f64::consts::FRAC_1_SQRT_2);
    let mut points = Vec::new();
    let mut normals = Vec::new();
    for i in 1..=40 {
        let u = f64::from(i) * 0.5;
        for j in -20..=20 {
            let y = f64::from(j) * 0.5;
            points.push([u * c, y, 400.0 - u * s]);
            normals.push([-s, 0.0, -c]);
            points.push([-u * c, y, 400.0 - u * s]);
            normals.push([s, 0.0, -c]);
        }
    }
    let grid = PointGrid::new(&points, 4.0);
    let echoes = multipath(&points, &normals, &grid, 1.0, &mut Rng::new(2));
    assert!(!echoes.is_empty(), "the corner gives echoes");
    for q in &echoes {
        // On the ray of a corner point, 0.5–4 mm behind it.
        let src = points
            .iter()
            .filter(|p| {
                let d = normalize(**p).unwrap_or([0.0; 3]);
                let along = dot(*q, d);
                norm(sub(*q, scale(d, along))) < 1e-6 && (0.5..=4.0).contains(&(along - norm(**p)))
            })
            .count();
        assert!(src > 0, "{q:?} is not behind a surface point");
        // Near the corner: within 4 mm of the other face means within about 4 mm of the
        // corner line.
        assert!(q[0].abs() < 4.0 * c + 1e-9, "{q:?} far from the corner");
    }
    // A flat plate has no inner corner.
    let flat: Vec<V3> = (0..40).flat_map(|i| (0..40).map(move |j| [i as f64 * 0.5, j as f64 * 0.5, 400.0])).collect();
    let up = vec![[0.0, 0.0, -1.0]; flat.len()];
    assert!(multipath(&flat, &up, &PointGrid::new(&flat, 4.0), 1.0, &mut Rng::new(2)).is_empty());
}
