//! FPFH (paper eq. 3–5; Rusu, Blodow & Beetz, ICRA 2009).
//!
//! Bins are defined exactly as PCL's `FPFHEstimation` so histograms are comparable:
//! three blocks of 11 bins — f1 = θ = atan2(w·n₂, u·n₁·n₂) over [−π, π], f2 = α = v·n₂ over
//! [−1, 1], f3 = φ = u·(p₂−p₁)/d over [−1, 1] — each SPFH block sums to 100, and the pair
//! is ordered (source/target swapped) so that the source normal makes the smaller angle with
//! the connecting line, as PCL's `computePairFeatures` does.

use nalgebra::Vector3;
use rayon::prelude::*;

use crate::cloud::NeighbourSearch;

/// Number of bins per FPFH (3 features × 11 bins).
pub const FPFH_BINS: usize = 33;
const BINS_PER_FEATURE: usize = 11;

/// One FPFH descriptor.
pub type Fpfh = [f32; FPFH_BINS];

/// How neighbour SPFHs are weighted into the FPFH (paper eq. 5).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum FpfhWeighting {
    /// PCL and Open3D: Σ SPFH(p_k) / d_k² over the neighbours (the point itself excluded),
    /// each 11-bin block renormalised to 100. Histograms are comparable with PCL's.
    #[default]
    Pcl,
    /// The paper's eq. 5 literally: SPFH(p) + (1/k) Σ SPFH(p_k) / d_k, then each block
    /// renormalised to 100 (eq. 5 alone mixes units of 1/mm into the histogram).
    Paper,
}

/// Parameters of [`compute_fpfh`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FpfhParams {
    /// Neighbourhood radius (mm), used both for the SPFH and for the weighting.
    /// Should be several times the normal radius (we default to 5 voxels).
    pub radius_mm: f32,
    /// Cap on neighbours per point (nearest kept); bounds the cost on dense patches.
    pub max_neighbours: usize,
    /// Weighting of eq. 5.
    pub weighting: FpfhWeighting,
}

impl Default for FpfhParams {
    fn default() -> Self {
        Self { radius_mm: 5.0, max_neighbours: 128, weighting: FpfhWeighting::Pcl }
    }
}

/// The Darboux-frame pair features of paper eq. 3–4 for the pair (p₁, n₁), (p₂, n₂):
/// `[f1 = θ, f2 = α, f3 = φ, f4 = d]` as PCL's `computePairFeatures` computes them, or `None`
/// when the points coincide or the frame is degenerate (normal parallel to p₂ − p₁).
#[inline]
pub fn pair_features(p1: &[f32; 3], n1: &[f32; 3], p2: &[f32; 3], n2: &[f32; 3]) -> Option<[f32; 4]> {
    let v3 = |a: &[f32; 3]| Vector3::new(a[0], a[1], a[2]);
    let mut dp = v3(p2) - v3(p1);
    let d = dp.norm();
    if d == 0.0 {
        return None;
    }
    let (mut u, mut nt) = (v3(n1), v3(n2));
    let a1 = u.dot(&dp) / d;
    let a2 = nt.dot(&dp) / d;
    // Source = the point whose normal makes the smaller angle with the line: acos(|a|) is
    // decreasing in |a|, so compare |a| directly.
    let f3 = if a1.abs() < a2.abs() {
        std::mem::swap(&mut u, &mut nt);
        dp = -dp;
        -a2
    } else {
        a1
    };
    // eq. 3: u = n_s, v = (p_t − p_s) × u, w = u × v.
    let v = dp.cross(&u);
    let vn = v.norm();
    if vn == 0.0 {
        return None;
    }
    let v = v / vn;
    let w = u.cross(&v);
    // eq. 4.
    let f2 = v.dot(&nt);
    let f1 = fast_atan2(w.dot(&nt), u.dot(&nt));
    Some([f1, f2, f3, d])
}

/// atan2 to within 3e-6 rad (a minimax polynomial for atan on [0, 1] and octant folding),
/// about four times cheaper than libm's. Used only to bin θ into 11 bins of 0.57 rad, where
/// the error moves a pair across a bin edge about once in 10⁵ pairs.
#[inline]
pub fn fast_atan2(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let (num, den) = if ax >= ay { (ay, ax) } else { (ax, ay) };
    if den == 0.0 || !den.is_finite() {
        return y.atan2(x); // zeros, infinities and NaN as libm defines them
    }
    let t = num / den;
    let t2 = t * t;
    // atan(t) on [0, 1]: odd minimax polynomial of degree 11.
    let mut r = -0.011_721_2_f32;
    r = r * t2 + 0.052_653_3;
    r = r * t2 - 0.116_432_4;
    r = r * t2 + 0.193_543_5;
    r = r * t2 - 0.332_623_2;
    r = r * t2 + 0.999_977_3;
    let mut a = r * t;
    if ay > ax {
        a = FRAC_PI_2 - a;
    }
    if x < 0.0 {
        a = PI - a;
    }
    a.copysign(y)
}

/// Neighbours whose normals differ by more than 120° belong to the opposite face of a thin
/// wall: a scanner never sees both at once, so a CAD sample that has them would describe a
/// different patch than the scan. They are left out of both clouds' neighbourhoods.
#[inline]
fn facing(a: &[f32; 3], b: &[f32; 3]) -> bool {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2] > -0.5
}

#[inline]
fn bin(value: f32, lo: f32, hi: f32) -> usize {
    // Truncation equals floor here: a value below `lo` truncates to 0 or below and is
    // clamped to bin 0 either way (and NaN converts to 0); no libm call per feature.
    let b = (BINS_PER_FEATURE as f32 * (value - lo) / (hi - lo)) as i32;
    b.clamp(0, BINS_PER_FEATURE as i32 - 1) as usize
}

/// Computes one FPFH per point.
///
/// `index` must be a kd-tree or cell grid over `points` (a [`crate::cloud::CellGrid`] one
/// radius wide is the faster); `normals` are unit and consistently oriented.
/// A point with no valid neighbour pair gets an all-zero histogram (it will match nothing).
///
/// # Performance
/// Neighbourhoods are searched once and shared by both passes (flat buffers, no
/// per-point allocation after the search); both passes run in parallel.
pub fn compute_fpfh(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    index: &impl NeighbourSearch,
    params: &FpfhParams,
) -> Vec<Fpfh> {
    let n = points.len().min(normals.len());
    // Neighbourhoods as CSR (offsets, (index, distance)); self excluded.
    let lists: Vec<Vec<(u32, f32)>> = (0..n)
        .into_par_iter()
        .map(|i| {
            index
                .radius_nearest(&points[i], params.radius_mm, params.max_neighbours + 1)
                .into_iter()
                .filter(|nb| nb.index != i && nb.index < n && facing(&normals[i], &normals[nb.index]))
                .map(|nb| (nb.index as u32, nb.distance))
                .collect()
        })
        .collect();

    // Pass 1: SPFH of every point (eq. 3–4), blocks normalised to 100 as PCL.
    let spfh: Vec<Fpfh> = (0..n)
        .into_par_iter()
        .map(|i| {
            let mut h = [0f32; FPFH_BINS];
            let nb = &lists[i];
            if nb.is_empty() {
                return h;
            }
            let mut valid = 0u32;
            for &(j, _) in nb {
                let j = j as usize;
                if let Some([f1, f2, f3, _]) = pair_features(&points[i], &normals[i], &points[j], &normals[j]) {
                    h[bin(f1, -std::f32::consts::PI, std::f32::consts::PI)] += 1.0;
                    h[BINS_PER_FEATURE + bin(f2, -1.0, 1.0)] += 1.0;
                    h[2 * BINS_PER_FEATURE + bin(f3, -1.0, 1.0)] += 1.0;
                    valid += 1;
                }
            }
            if valid > 0 {
                let s = 100.0 / valid as f32;
                h.iter_mut().for_each(|x| *x *= s);
            }
            h
        })
        .collect();

    // Pass 2: weighted combination of the neighbours' SPFH (eq. 5).
    (0..n)
        .into_par_iter()
        .map(|i| {
            let mut h = [0f32; FPFH_BINS];
            let nb = &lists[i];
            match params.weighting {
                FpfhWeighting::Pcl => {
                    for &(j, d) in nb {
                        if d > 0.0 {
                            let w = 1.0 / (d * d);
                            add_scaled(&mut h, &spfh[j as usize], w);
                        }
                    }
                }
                FpfhWeighting::Paper => {
                    let k = nb.len().max(1) as f32;
                    for &(j, d) in nb {
                        if d > 0.0 {
                            add_scaled(&mut h, &spfh[j as usize], 1.0 / (k * d));
                        }
                    }
                    add_scaled(&mut h, &spfh[i], 1.0);
                }
            }
            for block in h.chunks_exact_mut(BINS_PER_FEATURE) {
                let s: f32 = block.iter().sum();
                if s > 0.0 {
                    let k = 100.0 / s;
                    block.iter_mut().for_each(|x| *x *= k);
                }
            }
            h
        })
        .collect()
}

#[inline]
fn add_scaled(h: &mut Fpfh, src: &Fpfh, w: f32) {
    for (a, b) in h.iter_mut().zip(src) {
        *a += w * b;
    }
}

#[cfg(test)]
mod tests {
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
                    let (mut ps, mut ns, mut pt, mut nt) =
                        (v(&points[i]), v(&normals[i]), v(&points[j]), v(&normals[j]));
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
                    let b =
                        |x: f64, lo: f64, hi: f64| ((11.0 * (x - lo) / (hi - lo)).floor().max(0.0) as usize).min(10);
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
}
