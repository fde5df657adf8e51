//! Tests of `voxel.rs`.

use super::*;

#[test]
fn centroids_by_hand() {
    // two points in voxel (0,0,0), one in voxel (1,0,0) at 1 mm voxels.
    let cloud = PointCloud::from_points(vec![[0.1, 0.2, 0.3], [0.3, 0.4, 0.5], [1.5, 0.5, 0.5]]);
    let out = voxel_downsample(&cloud, 1.0);
    assert_eq!(out.len(), 2);
    let a = out.points[0];
    assert!((a[0] - 0.2).abs() < 1e-6 && (a[1] - 0.3).abs() < 1e-6 && (a[2] - 0.4).abs() < 1e-6);
    assert_eq!(out.points[1], [1.5, 0.5, 0.5]);
}

#[test]
fn fine_voxels_over_a_large_part_do_not_overflow() {
    // 0.1 mm voxels over 2 m: 20 000 cells per axis; 0.0001 mm forces the 128-bit key.
    let cloud = PointCloud::from_points(vec![[-1000.0, -1000.0, 0.0], [1000.0, 1000.0, 1.0], [1000.0, 1000.0, 1.0]]);
    assert_eq!(voxel_downsample(&cloud, 0.1).len(), 2);
    assert_eq!(voxel_downsample(&cloud, 1e-4).len(), 2);
}

#[test]
fn deterministic_and_thread_independent() {
    let mut rng = crate::rng::Rng::new(7);
    let pts: Vec<[f32; 3]> = (0..200_000)
        .map(|_| [rng.range(0.0, 100.0) as f32, rng.range(0.0, 50.0) as f32, rng.range(0.0, 1.0) as f32])
        .collect();
    let cloud = PointCloud::from_points(pts);
    let a = voxel_downsample(&cloud, 1.0);
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    let b = pool.install(|| voxel_downsample(&cloud, 1.0));
    assert_eq!(a, b);
    assert_eq!(a.len(), 100 * 50);
}

#[test]
fn direct_and_bucketed_paths_agree() {
    // More points than one direct chunk, a box small enough for the direct path.
    let mut rng = crate::rng::Rng::new(21);
    let n = 3 * DIRECT_CHUNK + 1234;
    let pts: Vec<[f32; 3]> =
        (0..n).map(|_| [0, 1, 2].map(|k| rng.range(-20.0, 30.0 + 5.0 * f64::from(k)) as f32)).collect();
    let nrm: Vec<[f32; 3]> = (0..n).map(|_| rng.unit_vector().map(|x| x as f32)).collect();
    for normals in [None, Some(&nrm[..])] {
        let direct = downsample_paths(&pts, normals, 1.3, 0.0, true).unwrap();
        let bucketed = downsample_paths(&pts, normals, 1.3, 0.0, false).unwrap();
        assert_eq!(direct.len(), bucketed.len());
        for (a, b) in direct.points.iter().zip(&bucketed.points) {
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-5), "{a:?} vs {b:?}");
        }
        if let (Some(a), Some(b)) = (&direct.normals, &bucketed.normals) {
            assert!(a.iter().zip(b).all(|(x, y)| (0..3).all(|k| (x[k] - y[k]).abs() < 1e-5)));
        }
        assert_eq!(direct.normals.is_some(), normals.is_some());
    }
    let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap();
    assert_eq!(one.install(|| voxel_downsample_points(&pts, 1.3)), voxel_downsample_points(&pts, 1.3));
}

#[test]
fn sparse_voxels_are_dropped() {
    // a dense 10 × 10 patch (100 points per 1 mm voxel) and two isolated outliers
    let mut pts = Vec::new();
    for i in 0..100 {
        for j in 0..100 {
            pts.push([i as f32 * 0.1, j as f32 * 0.1, 0.0]);
        }
    }
    pts.push([50.0, 50.0, 50.0]);
    pts.push([-30.0, 5.0, 9.0]);
    assert_eq!(voxel_downsample_points(&pts, 1.0).len(), 102);
    assert_eq!(voxel_downsample_dense(&pts, 1.0, 0.1).len(), 100);
}

#[test]
fn normals_are_averaged() {
    let cloud =
        PointCloud::with_normals(vec![[0.1, 0.1, 0.1], [0.2, 0.2, 0.2]], vec![[1.0, 0.0, 0.0], [0.0, 1.0, 0.0]]);
    let out = voxel_downsample(&cloud, 1.0);
    let n = out.normals.unwrap()[0];
    assert!((n[0] - std::f32::consts::FRAC_1_SQRT_2).abs() < 1e-6 && n[2] == 0.0);
}
