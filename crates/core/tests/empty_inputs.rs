//! Every algorithm of the core given nothing to work on: an empty cloud, no neighbours, no
//! matches, no target points. Each must return its documented empty result (or a typed
//! error), never panic, never invent points.

use grindvis_core::cloud::{
    estimate_normals, voxel_downsample, voxel_downsample_dense, CellGrid, KdIndex, NormalParams, PointCloud,
};
use grindvis_core::features::{compute_fpfh, mutual_nearest, FpfhParams};
use grindvis_core::inspect::{
    difference, euclidean_clusters, extract_path, min_volume_obb, pca_obb, ClusterParams, DifferenceParams, PathMode,
    PointClass, TargetPoints,
};
use grindvis_core::math::Iso3;
use grindvis_core::registration::icp::{icp, IcpSettings, Target};
use grindvis_core::registration::{
    ransac, register, sac_ia, IcpMethod, RegistrationError, RegistrationParams, RegistrationTimings, SampleModel,
    ScanFeatures,
};

/// A gently curved 60 × 60 mm patch at 350 mm, 0.5 mm spacing, normals toward the scanner.
fn patch(shift: f32) -> PointCloud {
    let mut points = Vec::new();
    for i in 0..120 {
        for j in 0..120 {
            let (x, y) = (i as f32 * 0.5 - 30.0 + shift, j as f32 * 0.5 - 30.0);
            points.push([x, y, 350.0 + 0.004 * (x * x + 0.5 * y * y)]);
        }
    }
    let mut c = PointCloud::from_points(points);
    let grid = CellGrid::new(&c.points, 1.5);
    estimate_normals(&mut c, &grid, &NormalParams::default());
    c
}

#[test]
fn voxel_grid_of_nothing_is_nothing() {
    let empty = PointCloud::default();
    assert!(voxel_downsample(&empty, 1.0).is_empty());
    assert!(voxel_downsample_dense(&[], 1.0, 0.1).is_empty());
}

#[test]
fn normals_of_an_empty_cloud_and_of_isolated_points() {
    let mut empty = PointCloud::default();
    estimate_normals(&mut empty, &CellGrid::new(&[], 1.0), &NormalParams::default());
    assert!(empty.is_empty());
    // Two points: no plane to fit; each gets the unit vector toward the viewpoint.
    let mut two = PointCloud::from_points(vec![[0.0, 0.0, 400.0], [50.0, 0.0, 400.0]]);
    let kd = KdIndex::new(&two.points);
    estimate_normals(&mut two, &kd, &NormalParams::default());
    let n = two.normals.as_ref().expect("normals are set");
    assert_eq!(n.len(), 2);
    assert!((n[0][2] + 1.0).abs() < 1e-6, "toward the origin: {:?}", n[0]);
}

#[test]
fn fpfh_of_nothing_and_of_points_without_neighbours() {
    let params = FpfhParams::default();
    assert!(compute_fpfh(&[], &[], &CellGrid::new(&[], 1.0), &params).is_empty());
    let pts = [[0.0, 0.0, 400.0], [100.0, 0.0, 400.0]];
    let nrm = [[0.0, 0.0, -1.0]; 2];
    let f = compute_fpfh(&pts, &nrm, &CellGrid::new(&pts, 1.0), &params);
    assert_eq!(f.len(), 2);
    assert!(f.iter().all(|h| h.iter().all(|&x| x == 0.0)), "no neighbour pair: an all-zero histogram");
    let (a, b) = mutual_nearest::<4>(&[], &[[1.0; 4]]);
    assert!(a.is_empty() && b == vec![None]);
}

#[test]
fn icp_without_source_or_target_points_keeps_the_start() {
    let start = Iso3::translation(1.0, 2.0, 3.0);
    let settings = IcpSettings::new(IcpMethod::PointToPlane, 2.0, 10, 1e-6);
    let target_pts = patch(0.0);
    let grid = CellGrid::with_kd_fallback(&target_pts.points, 1.0);
    let target = Target {
        points: &target_pts.points,
        normals: target_pts.normals.as_deref().unwrap_or_default(),
        index: &grid,
        spacing_mm: 0.5,
    };
    let r = icp(&[], &target, start, &settings);
    assert_eq!(r.scan_from_sample, start);
    assert_eq!(r.correspondences, 0);
    let no_grid = CellGrid::with_kd_fallback(&[], 1.0);
    let empty = Target { points: &[], normals: &[], index: &no_grid, spacing_mm: 0.5 };
    let r = icp(&target_pts.points, &empty, start, &settings);
    assert_eq!(r.scan_from_sample, start);
    assert_eq!(r.correspondences, 0);
}

#[test]
fn registration_refuses_empty_and_tiny_clouds_with_a_typed_error() {
    let params = RegistrationParams::default();
    assert!(matches!(
        SampleModel::build(&PointCloud::default(), &params),
        Err(RegistrationError::TooFewPoints { got: 0, .. })
    ));
    let model = SampleModel::build(&patch(0.0), &params).unwrap();
    let few = PointCloud::from_points(vec![[0.0, 0.0, 350.0]; 5]);
    assert!(matches!(register(&model, &few, &params), Err(RegistrationError::TooFewPoints { got: 5, .. })));
    let mut timings = RegistrationTimings::default();
    assert!(ScanFeatures::build(&model, &PointCloud::default(), &params, &mut timings).is_err());
}

#[test]
fn ransac_and_sac_ia_without_matches_give_no_pose_and_zero_fitness() {
    let params = RegistrationParams::default();
    let model = SampleModel::build(&patch(0.0), &params).unwrap();
    let mut timings = RegistrationTimings::default();
    let mut feats = ScanFeatures::build(&model, &patch(3.0), &params, &mut timings).unwrap();
    let r = ransac::ransac_over(&model, &feats, &[], &params);
    assert_eq!(r.inliers, 0);
    assert_eq!(r.correspondences, 0);
    assert!(r.alternatives.is_empty());
    // SAC-IA with no usable feature: every histogram empty.
    for f in &mut feats.features {
        *f = [0.0; grindvis_core::features::FPFH_BINS];
    }
    let r = sac_ia::coarse_sac_ia(&model, &feats, &params);
    assert_eq!(r.inliers, 0, "{r:?}");
}

#[test]
fn difference_of_an_empty_scan_is_empty() {
    let params = RegistrationParams::default();
    let model = SampleModel::build(&patch(0.0), &params).unwrap();
    let dp = DifferenceParams {
        threshold_mm: 0.1,
        support_margin_mm: 1.0,
        max_height_mm: 5.0,
        viewpoint: [0.0; 3],
        min_facing_cos: 0.1,
        support_plane: None,
        support_tolerance_mm: 0.0,
    };
    let d = difference(&model, &[], &Iso3::identity(), &dp);
    assert!(d.height_mm.is_empty() && d.class.is_empty() && d.extra.is_empty());
    assert_eq!((d.missing, d.outside), (0, 0));
    // A scan far from the sample: every point outside, none extra.
    let far = [[0.0, 0.0, 900.0]; 3];
    let d = difference(&model, &far, &Iso3::identity(), &dp);
    assert!(d.class.iter().all(|c| *c == PointClass::Outside) && d.extra.is_empty());
}

#[test]
fn clusters_obb_and_path_of_nothing() {
    assert!(euclidean_clusters(&[], &ClusterParams { distance_mm: 1.0, min_points: 1 }).is_empty());
    assert!(euclidean_clusters(&[[0.0; 3]; 3], &ClusterParams { distance_mm: 1.0, min_points: 5 }).is_empty());
    assert!(pca_obb(&[]).is_none());
    assert!(min_volume_obb(&[]).is_none());
    let t = TargetPoints { points: &[], excess: &[], normals: &[] };
    for mode in [PathMode::Paper { slices: 6 }, PathMode::Refined { spacing_mm: 2.0 }] {
        assert!(extract_path(&t, mode).is_empty());
    }
}
