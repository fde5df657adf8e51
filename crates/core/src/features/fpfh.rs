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
    let den = x.abs().max(y.abs());
    if den == 0.0 || !den.is_finite() {
        return y.atan2(x); // zeros, infinities and NaN as libm defines them
    }
    atan2_core(y, x)
}

/// The polynomial and octant folding of [`fast_atan2`] as selects, so it vectorises; NaN
/// when both arguments are zero (callers that need atan2(0, 0) use [`fast_atan2`]).
#[inline(always)]
fn atan2_core(y: f32, x: f32) -> f32 {
    use std::f32::consts::{FRAC_PI_2, PI};
    let (ax, ay) = (x.abs(), y.abs());
    let t = ax.min(ay) / ax.max(ay);
    let t2 = t * t;
    // atan(t) on [0, 1]: odd minimax polynomial of degree 11.
    let mut r = -0.011_721_2_f32;
    r = r * t2 + 0.052_653_3;
    r = r * t2 - 0.116_432_4;
    r = r * t2 + 0.193_543_5;
    r = r * t2 - 0.332_623_2;
    r = r * t2 + 0.999_977_3;
    let mut a = r * t;
    a = if ay > ax { FRAC_PI_2 - a } else { a };
    a = if x < 0.0 { PI - a } else { a };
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
/// Neighbourhoods are searched once, all together ([`NeighbourSearch::radius_lists`]: a
/// cell grid answers them a cell at a time), and shared by both passes. The pair features
/// of a neighbourhood are one vectorised loop over a structure-of-arrays batch. Both passes
/// run in parallel. ~28 ms for 15k points at 64 neighbours on 2 cores.
pub fn compute_fpfh(
    points: &[[f32; 3]],
    normals: &[[f32; 3]],
    index: &impl NeighbourSearch,
    params: &FpfhParams,
) -> Vec<Fpfh> {
    let n = points.len().min(normals.len());
    // Neighbourhoods (index, distance), all queries at once; self and facing-away excluded.
    let mut lists = index.radius_lists(&points[..n], params.radius_mm, params.max_neighbours + 1);
    lists.par_iter_mut().enumerate().for_each(|(i, nb)| {
        nb.retain(|&(j, _)| j as usize != i && (j as usize) < n && facing(&normals[i], &normals[j as usize]));
    });

    // Pass 1: SPFH of every point (eq. 3–4), blocks normalised to 100 as PCL. Each
    // neighbourhood is gathered into a structure-of-arrays batch whose pair features are one
    // branch-free loop (vectorised), then binned.
    let spfh: Vec<Fpfh> = (0..n)
        .into_par_iter()
        .map_init(PairBatch::default, |batch, i| {
            let mut h = [0f32; FPFH_BINS];
            let nb = &lists[i];
            if nb.is_empty() {
                return h;
            }
            batch.gather(nb.iter().map(|&(j, _)| (&points[j as usize], &normals[j as usize])));
            batch.features(&points[i], &normals[i]);
            let mut valid = 0u32;
            for (k, &(j, _)) in nb.iter().enumerate() {
                if !batch.ok[k] {
                    continue;
                }
                let mut f1 = batch.f1[k];
                if f1.is_nan() {
                    // θ of a target normal along v (both atan2 arguments zero): libm's value.
                    let j = j as usize;
                    f1 = pair_features(&points[i], &normals[i], &points[j], &normals[j]).map_or(0.0, |f| f[0]);
                }
                h[bin(f1, -std::f32::consts::PI, std::f32::consts::PI)] += 1.0;
                h[BINS_PER_FEATURE + bin(batch.f2[k], -1.0, 1.0)] += 1.0;
                h[2 * BINS_PER_FEATURE + bin(batch.f3[k], -1.0, 1.0)] += 1.0;
                valid += 1;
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

/// One point's neighbours in structure-of-arrays form and their pair features with it.
#[derive(Default)]
struct PairBatch {
    p: [Vec<f32>; 3],
    n: [Vec<f32>; 3],
    f1: Vec<f32>,
    f2: Vec<f32>,
    f3: Vec<f32>,
    ok: Vec<bool>,
}

impl PairBatch {
    fn gather<'a>(&mut self, nb: impl Iterator<Item = (&'a [f32; 3], &'a [f32; 3])>) {
        for v in self.p.iter_mut().chain(self.n.iter_mut()) {
            v.clear();
        }
        for (p, n) in nb {
            for k in 0..3 {
                self.p[k].push(p[k]);
                self.n[k].push(n[k]);
            }
        }
    }

    /// [`pair_features`] of (`ps`, `ns`) with every gathered neighbour, the swap and the
    /// degenerate cases as selects so the loop vectorises. `ok[k]` is false where
    /// `pair_features` gives `None`; `f1[k]` is NaN where θ needs libm's atan2 (both of its
    /// arguments zero).
    fn features(&mut self, ps: &[f32; 3], ns: &[f32; 3]) {
        let len = self.p[0].len();
        for v in [&mut self.f1, &mut self.f2, &mut self.f3] {
            v.resize(len, 0.0);
        }
        self.ok.resize(len, false);
        let (px, py, pz) = (&self.p[0][..len], &self.p[1][..len], &self.p[2][..len]);
        let (nx, ny, nz) = (&self.n[0][..len], &self.n[1][..len], &self.n[2][..len]);
        let (f1, f2, f3, ok) = (&mut self.f1[..len], &mut self.f2[..len], &mut self.f3[..len], &mut self.ok[..len]);
        for k in 0..len {
            let (dx, dy, dz) = (px[k] - ps[0], py[k] - ps[1], pz[k] - ps[2]);
            let d = (dx * dx + dy * dy + dz * dz).sqrt();
            let a1 = (ns[0] * dx + ns[1] * dy + ns[2] * dz) / d;
            let a2 = (nx[k] * dx + ny[k] * dy + nz[k] * dz) / d;
            // Source = the point whose normal makes the smaller angle with the line.
            let swap = a1.abs() < a2.abs();
            let sel = |a: f32, b: f32| if swap { b } else { a };
            let (ux, uy, uz) = (sel(ns[0], nx[k]), sel(ns[1], ny[k]), sel(ns[2], nz[k]));
            let (tx, ty, tz) = (sel(nx[k], ns[0]), sel(ny[k], ns[1]), sel(nz[k], ns[2]));
            let (ex, ey, ez) = (sel(dx, -dx), sel(dy, -dy), sel(dz, -dz));
            f3[k] = sel(a1, -a2);
            // eq. 3: v = (p_t − p_s) × u normalised, w = u × v.
            let (vx, vy, vz) = (ey * uz - ez * uy, ez * ux - ex * uz, ex * uy - ey * ux);
            let vn = (vx * vx + vy * vy + vz * vz).sqrt();
            let (vx, vy, vz) = (vx / vn, vy / vn, vz / vn);
            let (wx, wy, wz) = (uy * vz - uz * vy, uz * vx - ux * vz, ux * vy - uy * vx);
            // eq. 4.
            f2[k] = vx * tx + vy * ty + vz * tz;
            let (y, x) = (wx * tx + wy * ty + wz * tz, ux * tx + uy * ty + uz * tz);
            f1[k] = atan2_core(y, x);
            ok[k] = d > 0.0 && vn > 0.0;
        }
    }
}

#[inline]
fn add_scaled(h: &mut Fpfh, src: &Fpfh, w: f32) {
    for (a, b) in h.iter_mut().zip(src) {
        *a += w * b;
    }
}

#[cfg(test)]
mod tests;
