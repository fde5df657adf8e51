#!/usr/bin/env python3
"""Run the stages of grindvis's benchmark in Open3D on the same clouds.

The last row per scene compares grindvis's whole detect() (registration, difference,
targets, paths) with the sum of Open3D's stages (registration + compute_point_cloud_distance).

Usage:
    cargo bench --bench pipeline            # writes target/bench-data/*.ply and grindvis.json
    pip install open3d                      # once (its wheel needs libusb-1.0-0 from Debian)
    python3 benches/open3d_compare.py       # prints Open3D's times and the ratio to ours

Same inputs, same scales (voxel, normal radius, FPFH radius, ICP distances are read from
grindvis.json), same thread count (OMP_NUM_THREADS, default 2).
"""
import json
import os
import sys
import time

os.environ.setdefault("OMP_NUM_THREADS", "2")

try:
    import numpy as np
    import open3d as o3d
except ImportError:
    sys.exit("needs open3d and numpy: pip install open3d")

DATA = os.path.join(os.path.dirname(__file__), "..", "target", "bench-data")


def best_of(fn, runs=5):
    best, out = float("inf"), None
    for _ in range(runs):
        t = time.perf_counter()
        out = fn()
        best = min(best, (time.perf_counter() - t) * 1e3)
    return best, out


def main():
    with open(os.path.join(DATA, "grindvis.json")) as f:
        ours = json.load(f)
    rows = []
    for scene in ours["scenes"]:
        sc = scene["scales"]
        scan = o3d.io.read_point_cloud(os.path.join(DATA, scene["scan_file"]))
        sample = o3d.io.read_point_cloud(os.path.join(DATA, scene["sample_file"]))
        v = sc["voxel_mm"]
        t_voxel, scan_d = best_of(lambda: scan.voxel_down_sample(v))
        sample_d = sample.voxel_down_sample(v)
        param = o3d.geometry.KDTreeSearchParamHybrid(radius=sc["normal_radius_mm"], max_nn=30)

        def normals():
            c = o3d.geometry.PointCloud(scan_d)
            c.estimate_normals(param)
            c.orient_normals_towards_camera_location([0.0, 0.0, 0.0])
            return c

        t_normals, scan_n = best_of(normals)
        fparam = o3d.geometry.KDTreeSearchParamHybrid(radius=sc["feature_radius_mm"], max_nn=100)
        t_fpfh, f_scan = best_of(lambda: o3d.pipelines.registration.compute_fpfh_feature(scan_n, fparam))
        if not sample_d.has_normals():
            sample_d.estimate_normals(param)
        f_sample = o3d.pipelines.registration.compute_fpfh_feature(sample_d, fparam)
        dist = 1.5 * v
        reg = o3d.pipelines.registration

        def coarse():
            return reg.registration_ransac_based_on_feature_matching(
                sample_d, scan_n, f_sample, f_scan, True, dist,
                reg.TransformationEstimationPointToPoint(False), 3,
                [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(dist)],
                reg.RANSACConvergenceCriteria(100000, 0.999))

        t_coarse, res = best_of(coarse, runs=3)
        fine_scan = scan.voxel_down_sample(sc["fine_voxel_mm"])
        fine_sample = sample.voxel_down_sample(sc["fine_voxel_mm"])
        if not fine_sample.has_normals():
            fine_sample.estimate_normals(o3d.geometry.KDTreeSearchParamKNN(24))
        init = np.linalg.inv(res.transformation)

        def icp():
            return reg.registration_icp(fine_scan, fine_sample, sc["inlier_distance_mm"] * 2, init,
                                        reg.TransformationEstimationPointToPlane(),
                                        reg.ICPConvergenceCriteria(max_iteration=30))

        t_icp, fine_res = best_of(icp, runs=3)
        # The difference stage: Open3D's per-point distance from the full-resolution scan to
        # the registered sample (what the paper's FLANN search computes).
        registered = o3d.geometry.PointCloud(sample)
        registered.transform(np.linalg.inv(fine_res.transformation))
        t_diff, _ = best_of(lambda: scan.compute_point_cloud_distance(registered), runs=1)
        o3d_t = {"voxel": t_voxel, "normals": t_normals, "fpfh": t_fpfh, "coarse": t_coarse, "icp": t_icp,
                 "difference": t_diff}
        o3d_t["pipeline"] = sum(o3d_t.values())
        for stage, t in o3d_t.items():
            g = scene["ms"]["detect"] if stage == "pipeline" else scene["ms"][stage]
            rows.append((scene["name"], stage, g, t, t / g if g > 0 else float("nan")))
    print(f"{'scene':<12} {'stage':<8} {'grindvis ms':>12} {'open3d ms':>10} {'ratio':>7}")
    for r in rows:
        print(f"{r[0]:<12} {r[1]:<8} {r[2]:>12.1f} {r[3]:>10.1f} {r[4]:>6.1f}x")


if __name__ == "__main__":
    main()
