//! Tests of `fpfh.rs`.

use super::*;

#[test]
fn fast_atan2_matches_libm() {
    let mut rng = crate::rng::Rng::new(12);
    let mut worst = 0f32;
    for _ in 0..200_000 {
        let (y, x) = (rng.range(-2.0, 2.0) as f32, rng.range(-2.0, 2.0) as f32);
        worst = worst.max((fast_atan2(y, x) - y.atan2(x)).abs());
    }
    for (y, x) in [(0.0, 1.0), (0.0, -1.0), (-0.0, -1.0), (1.0, 0.0), (-1.0, 0.0), (0.0, 0.0), (3.0, 3.0)] {
        assert!((fast_atan2(y, x) - f32::atan2(y, x)).abs() < 1e-5, "{y} {x}");
    }
    assert!(worst < 2e-5, "worst error {worst}");
    eprintln!("fast_atan2 worst error {worst:e} rad");
}

#[test]
fn batched_pair_features_match_the_scalar_ones() {
    let mut rng = crate::rng::Rng::new(3);
    let mut unit = || rng.unit_vector().map(|x| x as f32);
    let (ps, ns) = ([1.0f32, 2.0, 3.0], unit());
    let mut nb: Vec<([f32; 3], [f32; 3])> = (0..500)
        .map(|i| {
            let d = unit();
            let s = 0.1 + (i % 7) as f32;
            ([ps[0] + s * d[0], ps[1] + s * d[1], ps[2] + s * d[2]], unit())
        })
        .collect();
    // Degenerate pairs: a coincident point, a line along the source normal, a target
    // normal along v.
    nb.push((ps, unit()));
    nb.push(([ps[0] + 2.0 * ns[0], ps[1] + 2.0 * ns[1], ps[2] + 2.0 * ns[2]], ns));
    nb.push(([ps[0] + 1.0, ps[1], ps[2]], [0.0, 1.0, 0.0]));
    let mut b = PairBatch::default();
    b.gather(nb.iter().map(|(p, n)| (p, n)));
    b.features(&ps, &ns);
    // NaN θ (left to the caller's libm fallback) only where both atan2 arguments vanish.
    assert!(b.f1.iter().filter(|v| v.is_nan()).count() <= 1);
    for (k, (p, n)) in nb.iter().enumerate() {
        match pair_features(&ps, &ns, p, n) {
            None => assert!(!b.ok[k], "pair {k} should be degenerate"),
            Some([f1, f2, f3, _]) => {
                assert!(b.ok[k], "pair {k}");
                assert!(b.f1[k].is_nan() || (b.f1[k] - f1).abs() < 1e-6, "pair {k}: θ {} vs {f1}", b.f1[k]);
                assert!((b.f2[k] - f2).abs() < 1e-6 && (b.f3[k] - f3).abs() < 1e-6, "pair {k}");
            }
        }
    }
}

use crate::cloud::{estimate_normals, CellGrid, KdIndex, NormalParams, PointCloud};
use crate::rng::Rng;

/// Direct, unoptimised FPFH in f64 straight from the definitions (brute-force
/// neighbourhoods, explicit acos comparison as in PCL's source).
fn naive(points: &[[f32; 3]], normals: &[[f32; 3]], r: f64) -> Vec<Vec<f64>> {
    let v = |a: &[f32; 3]| Vector3::new(f64::from(a[0]), f64::from(a[1]), f64::from(a[2]));
    let nbrs = |i: usize| -> Vec<(usize, f64)> {
        (0..points.len())
            .filter(|&j| j != i)
            .map(|j| (j, (v(&points[j]) - v(&points[i])).norm()))
            .filter(|&(_, d)| d <= r)
            .collect()
    };
    let spfh: Vec<Vec<f64>> = (0..points.len())
        .map(|i| {
            let mut h = vec![0.0; 33];
            let nb = nbrs(i);
            let mut valid = 0.0;
            for (j, _) in nb {
                let (mut ps, mut ns, mut pt, mut nt) = (v(&points[i]), v(&normals[i]), v(&points[j]), v(&normals[j]));
                let d = (pt - ps).norm();
                let a1 = ns.dot(&(pt - ps)) / d;
                let a2 = nt.dot(&(pt - ps)) / d;
                if a1.abs().acos() > a2.abs().acos() {
                    std::mem::swap(&mut ps, &mut pt);
                    std::mem::swap(&mut ns, &mut nt);
                }
                let u = ns;
                let vv = (pt - ps).cross(&u).normalize();
                let w = u.cross(&vv);
                let alpha = vv.dot(&nt);
                let phi = u.dot(&(pt - ps)) / d;
                let theta = w.dot(&nt).atan2(u.dot(&nt));
                let b = |x: f64, lo: f64, hi: f64| ((11.0 * (x - lo) / (hi - lo)).floor().max(0.0) as usize).min(10);
                h[b(theta, -std::f64::consts::PI, std::f64::consts::PI)] += 1.0;
                h[11 + b(alpha, -1.0, 1.0)] += 1.0;
                h[22 + b(phi, -1.0, 1.0)] += 1.0;
                valid += 1.0;
            }
            h.iter_mut().for_each(|x| *x *= 100.0 / valid);
            h
        })
        .collect();
    (0..points.len())
        .map(|i| {
            let mut h = vec![0.0; 33];
            for (j, d) in nbrs(i) {
                for b in 0..33 {
                    h[b] += spfh[j][b] / (d * d);
                }
            }
            for blk in h.chunks_mut(11) {
                let s: f64 = blk.iter().sum();
                blk.iter_mut().for_each(|x| *x *= 100.0 / s);
            }
            h
        })
        .collect()
}

fn bumpy_surface(n: usize, seed: u64) -> PointCloud {
    let mut rng = Rng::new(seed);
    let pts = (0..n)
        .map(|_| {
            let x = rng.range(-10.0, 10.0);
            let y = rng.range(-10.0, 10.0);
            [x as f32, y as f32, (100.0 + 2.0 * (x * 0.4).sin() * (y * 0.3).cos() + 0.05 * x * x) as f32]
        })
        .collect();
    let mut c = PointCloud::from_points(pts);
    let idx = KdIndex::new(&c.points);
    estimate_normals(&mut c, &idx, &NormalParams::default());
    c
}

#[test]
fn matches_a_direct_computation() {
    let c = bumpy_surface(600, 11);
    let idx = KdIndex::new(&c.points);
    let normals = c.normals.as_ref().unwrap();
    let params = FpfhParams { radius_mm: 3.0, max_neighbours: 10_000, weighting: FpfhWeighting::Pcl };
    let fast = compute_fpfh(&c.points, normals, &idx, &params);
    let slow = naive(&c.points, normals, 3.0);
    let mut worst = 0.0f64;
    for (a, b) in fast.iter().zip(&slow) {
        for k in 0..33 {
            worst = worst.max((f64::from(a[k]) - b[k]).abs());
        }
    }
    // f32 vs f64 can move a feature that sits exactly on a bin edge; such flips are rare
    // and small once weighted, everything else agrees to rounding.
    assert!(worst < 0.5, "max bin difference {worst}");
    // The cell grid finds the same neighbourhoods as the kd-tree.
    let by_grid = compute_fpfh(&c.points, normals, &CellGrid::new(&c.points, 3.0), &params);
    for (a, b) in fast.iter().zip(&by_grid) {
        assert!(a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-3), "{a:?} vs {b:?}");
    }
}

#[test]
fn invariant_to_rigid_motion() {
    let c = bumpy_surface(1500, 5);
    let iso = crate::math::Iso3::new(Vector3::new(10.0, -20.0, 5.0).cast(), Vector3::new(0.3, -0.5, 1.1).cast());
    let moved = c.transformed(&iso);
    let p = FpfhParams { radius_mm: 3.0, ..FpfhParams::default() };
    let a = compute_fpfh(&c.points, c.normals.as_ref().unwrap(), &KdIndex::new(&c.points), &p);
    let b = compute_fpfh(&moved.points, moved.normals.as_ref().unwrap(), &KdIndex::new(&moved.points), &p);
    let mean_l1: f32 =
        a.iter().zip(&b).map(|(x, y)| x.iter().zip(y).map(|(u, v)| (u - v).abs()).sum::<f32>()).sum::<f32>()
            / a.len() as f32;
    assert!(mean_l1 < 1.0, "mean L1 {mean_l1}");
}

#[test]
fn block_sums_are_100_and_isolated_points_are_zero() {
    let mut c = bumpy_surface(400, 9);
    c.points.push([500.0, 500.0, 500.0]);
    c.normals.as_mut().unwrap().push([0.0, 0.0, 1.0]);
    let idx = KdIndex::new(&c.points);
    let f = compute_fpfh(
        &c.points,
        c.normals.as_ref().unwrap(),
        &idx,
        &FpfhParams { radius_mm: 3.0, ..FpfhParams::default() },
    );
    for h in &f[..400] {
        for blk in h.chunks(11) {
            assert!((blk.iter().sum::<f32>() - 100.0).abs() < 1e-2);
        }
    }
    assert!(f[400].iter().all(|&x| x == 0.0));
}
