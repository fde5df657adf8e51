//! The third road to the pose: point pair features voted over the sample's own pairs
//! (Drost, Ulrich, Navab and Ilic 2010; the method behind surface-based matching in machine
//! vision libraries).
//!
//! FPFH describes a point by the histogram of its neighbourhood; on a machined part most
//! neighbourhoods are a plane, a straight edge or a cylinder, alike wherever they are, and
//! on such views the mutual FPFH matches can hold no right one at all (an angle block seen
//! edge-on: 0 of 771). A pair of oriented points says more: its distance and the three
//! angles between its normals and the line joining them, `F = (‖d‖, ∠(n₁, d), ∠(n₂, d),
//! ∠(n₁, n₂))`. The sample's pairs are hashed by `F` once per workpiece. For a scan point
//! taken as reference, every scan pair it forms looks up the sample pairs with the same `F`,
//! and each votes for a sample reference point and a turn `α` about the reference normal;
//! the winning (point, α) is a pose. Right votes agree however few the right pairs are
//! among all; a pose is then verified on the scan like every other hypothesis.
//!
//! Pairs of nearly coplanar points (parallel normals, both across the line) are left out on
//! both sides: on a part of flat faces they are most of the pairs and agree with every
//! in-plane placement, so they vote for all of them and for none.
//!
//! Every loop runs in a fixed order and the votes are counts: the hypotheses are the same at
//! any thread count.

use std::collections::HashSet;

use rayon::prelude::*;

use crate::math::{to_point, to_vec, Iso3, Pt3, Vec3};
use nalgebra::{Rotation3, Translation3, UnitQuaternion, Vector3};

use super::ransac;

/// Angle bins over [0, π]: 12° each.
const ANGLE_BINS: u32 = 15;

/// Bins of the turn `α` about the reference normal over the full turn: 12° each.
const ALPHA_BINS: usize = 30;

/// The pair sampling, as a share of the sample's diameter (the method's usual 3–5 %), and
/// never finer than two feature voxels.
const SAMPLING_SHARE: f64 = 0.04;

/// Sample points the table is built over at most (pairs grow with the square).
const MAX_MODEL_POINTS: usize = 900;

/// Scan points at most, and every how many of them is a reference.
const MAX_SCENE_POINTS: usize = 1500;

/// See [`MAX_SCENE_POINTS`].
const REFERENCE_EVERY: usize = 3;

/// A pair counts as coplanar (left out) when its normals are within this angle of each other
/// and both within it of perpendicular to the line joining them.
const COPLANAR_DEG: f64 = 15.0;

/// Hypotheses returned at most (distinct poses, most votes first).
const KEEP: usize = 12;

/// The sample's pairs by feature: built once per workpiece.
#[derive(Debug, Clone, Default)]
pub struct PpfTable {
    /// The sampled points and their unit normals (sample frame).
    points: Vec<(Pt3, Vec3)>,
    /// For each point, the transform that moves it to the origin with its normal along +x.
    frames: Vec<Iso3>,
    /// Every pair as (feature key, reference point, α of the second point in the
    /// reference's frame), sorted by key (then by reference point): a key's pairs are one run.
    table: Vec<(u32, u32, f32)>,
    /// Distance step (mm) of the feature and the sampling.
    step_mm: f64,
    /// Largest pair distance (mm): the sample's diameter.
    diameter_mm: f64,
}

/// The transform that moves `p` to the origin and turns `n` onto +x.
fn frame(p: &Pt3, n: &Vec3) -> Iso3 {
    let rot = UnitQuaternion::rotation_between(n, &Vector3::x()).unwrap_or_else(|| {
        // n = −x: a half turn about y.
        UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::PI)
    });
    let t = -(rot * p.coords);
    Iso3::from_parts(Translation3::from(t), rot)
}

/// The turn about +x that brings `q` (already in a reference frame) into the half plane
/// y ≥ 0, z = 0.
fn alpha_of(q: &Pt3) -> f64 {
    (-q.z).atan2(q.y)
}

/// The bin of the turn `a` (radians, |a| < 2τ: the difference of two [`alpha_of`], one
/// stored as f32) over [`ALPHA_BINS`] of the full turn. The same as `a.rem_euclid(τ)`
/// binned: for |a| < 2τ the remainder is `a`, `a + τ` or `a − τ`, each exact in floating
/// point as the library's remainder is (Sterbenz's lemma), and then rounded the same way,
/// without the library call — the vote's innermost step.
#[inline]
fn alpha_bin(a: f64) -> usize {
    use std::f64::consts::TAU;
    let r = if a >= TAU {
        a - TAU
    } else if a >= 0.0 {
        a
    } else if a > -TAU {
        a + TAU
    } else {
        // Past −τ (an f32 α of ±π rounds outward): the remainder is a + τ, exact, ≤ 0.
        let m = a + TAU;
        if m < 0.0 {
            m + TAU
        } else {
            m
        }
    };
    ((r / TAU) * ALPHA_BINS as f64) as usize % ALPHA_BINS
}

/// The feature key of the pair (`p1`, `n1`) → (`p2`, `n2`), or None when the pair is too
/// close, too far or coplanar.
fn key(p1: &Pt3, n1: &Vec3, p2: &Pt3, n2: &Vec3, step_mm: f64, diameter_mm: f64) -> Option<u32> {
    let d = p2 - p1;
    let len = d.norm();
    if len < step_mm || len > diameter_mm {
        return None;
    }
    let u = d / len;
    let (c1, c2, c12) = (n1.dot(&u), n2.dot(&u), n1.dot(n2));
    let s = COPLANAR_DEG.to_radians().sin();
    if c12 > COPLANAR_DEG.to_radians().cos() && c1.abs() < s && c2.abs() < s {
        return None;
    }
    let bin = |c: f64| {
        ((c.clamp(-1.0, 1.0).acos() / std::f64::consts::PI * f64::from(ANGLE_BINS)) as u32).min(ANGLE_BINS - 1)
    };
    let dist = (len / step_mm) as u32;
    Some(((dist * ANGLE_BINS + bin(c1)) * ANGLE_BINS + bin(c2)) * ANGLE_BINS + bin(c12))
}

/// One point per cell of `step_mm` (the first in index order), of the points with a unit
/// normal, at most `max` of them (every k-th cell's point beyond that).
fn sampled(points: &[[f32; 3]], normals: &[[f32; 3]], step_mm: f64, max: usize) -> Vec<(Pt3, Vec3)> {
    let mut seen: HashSet<[i64; 3]> = HashSet::new();
    let mut out = Vec::new();
    for (p, n) in points.iter().zip(normals) {
        let n = to_vec(n);
        // A NaN or missing normal fails the test too.
        if n.norm().is_nan() || n.norm() <= 0.5 {
            continue;
        }
        let cell = p.map(|x| (f64::from(x) / step_mm).floor() as i64);
        if seen.insert(cell) {
            out.push((to_point(p), n.normalize()));
        }
    }
    if out.len() > max {
        let stride = out.len().div_ceil(max);
        out = out.into_iter().step_by(stride).collect();
    }
    out
}

impl PpfTable {
    /// The table of a sample's feature level (`points`, `normals`, sample frame; outward
    /// normals) whose diameter is `diameter_mm`; `voxel_mm` its feature voxel.
    pub fn build(points: &[[f32; 3]], normals: &[[f32; 3]], diameter_mm: f64, voxel_mm: f64) -> Self {
        let step_mm = (SAMPLING_SHARE * diameter_mm).max(2.0 * voxel_mm);
        let pts = sampled(points, normals, step_mm, MAX_MODEL_POINTS);
        let frames: Vec<Iso3> = pts.iter().map(|(p, n)| frame(p, n)).collect();
        // Rows built in parallel, flattened in reference order; the stable sort keeps that
        // order within a key.
        let mut table: Vec<(u32, u32, f32)> = (0..pts.len())
            .into_par_iter()
            .flat_map_iter(|r| {
                let (pr, nr) = pts[r];
                (0..pts.len())
                    .filter(|&i| i != r)
                    .filter_map(|i| {
                        let (pi, ni) = pts[i];
                        let k = key(&pr, &nr, &pi, &ni, step_mm, diameter_mm)?;
                        Some((k, r as u32, alpha_of(&(frames[r] * pi)) as f32))
                    })
                    .collect::<Vec<_>>()
            })
            .collect();
        table.par_sort_by_key(|e| e.0);
        Self { points: pts, frames, table, step_mm, diameter_mm }
    }

    /// Whether the table holds any pair.
    pub fn is_empty(&self) -> bool {
        self.table.is_empty()
    }

    /// Approximate heap size in bytes.
    pub fn heap_bytes(&self) -> usize {
        self.points.len() * (48 + 56) + self.table.len() * std::mem::size_of::<(u32, u32, f32)>()
    }

    /// The pairs whose feature is `key`.
    fn bucket(&self, key: u32) -> &[(u32, u32, f32)] {
        let from = self.table.partition_point(|e| e.0 < key);
        let to = from + self.table[from..].partition_point(|e| e.0 == key);
        &self.table[from..to]
    }

    /// Poses (`scan_from_sample`) voted for by the scan's feature level (`points`,
    /// `normals` toward the scanner, scan frame), most votes first, at most [`KEEP`] of them
    /// more than a voxel or 3° apart, each with its votes.
    pub fn hypotheses(&self, points: &[[f32; 3]], normals: &[[f32; 3]], voxel_mm: f64) -> Vec<(Iso3, usize)> {
        if self.table.is_empty() {
            return Vec::new();
        }
        let scene = sampled(points, normals, self.step_mm, MAX_SCENE_POINTS);
        let refs: Vec<usize> = (0..scene.len()).step_by(REFERENCE_EVERY).collect();
        let m = self.points.len();
        let votes: Vec<Option<(Iso3, usize)>> = refs
            .par_iter()
            // One accumulator per worker, cleared for each reference.
            .map_init(
                || vec![0u32; m * ALPHA_BINS],
                |acc, &r| {
                    let (sr, nr) = scene[r];
                    let to_frame = frame(&sr, &nr);
                    acc.fill(0);
                    for (i, (si, ni)) in scene.iter().enumerate() {
                        if i == r {
                            continue;
                        }
                        let Some(k) = key(&sr, &nr, si, ni, self.step_mm, self.diameter_mm) else { continue };
                        let bucket = self.bucket(k);
                        if bucket.is_empty() {
                            continue;
                        }
                        let alpha_s = alpha_of(&(to_frame * si));
                        for &(_, mr, alpha_m) in bucket {
                            let bin = alpha_bin(f64::from(alpha_m) - alpha_s);
                            acc[mr as usize * ALPHA_BINS + bin] += 1;
                        }
                    }
                    let (best, &count) = acc.iter().enumerate().max_by(|a, b| a.1.cmp(b.1).then(b.0.cmp(&a.0)))?;
                    if count < 3 {
                        return None;
                    }
                    let (mr, bin) = (best / ALPHA_BINS, best % ALPHA_BINS);
                    let alpha = (bin as f64 + 0.5) / ALPHA_BINS as f64 * std::f64::consts::TAU;
                    let turn = Iso3::from_parts(
                        Translation3::identity(),
                        UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&Vector3::x_axis(), alpha)),
                    );
                    Some((to_frame.inverse() * turn * self.frames[mr], count as usize))
                },
            )
            .collect();
        let mut all: Vec<(Iso3, usize)> = votes.into_iter().flatten().collect();
        all.sort_by_key(|a| std::cmp::Reverse(a.1));
        let mut out: Vec<(Iso3, usize)> = Vec::new();
        for (pose, count) in all {
            if !out.iter().any(|(o, _)| ransac::same_pose(o, &pose, voxel_mm)) {
                out.push((pose, count));
                if out.len() == KEEP {
                    break;
                }
            }
        }
        out
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Points with outward normals on the faces of an L-shaped block (mm).
    fn l_block() -> (Vec<[f32; 3]>, Vec<[f32; 3]>) {
        let (mut p, mut n) = (Vec::new(), Vec::new());
        let mut face = |o: [f64; 3], u: [f64; 3], v: [f64; 3], nu: usize, nv: usize, normal: [f32; 3]| {
            for i in 0..nu {
                for j in 0..nv {
                    let (a, b) = (i as f64, j as f64);
                    p.push([
                        (o[0] + a * u[0] + b * v[0]) as f32,
                        (o[1] + a * u[1] + b * v[1]) as f32,
                        (o[2] + a * u[2] + b * v[2]) as f32,
                    ]);
                    n.push(normal);
                }
            }
        };
        // Base 60 × 40 × 10 and an upright 10 × 40 × 40 at x = 0..10.
        face([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 61, 41, [0.0, 0.0, -1.0]);
        face([10.0, 0.0, 10.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 51, 41, [0.0, 0.0, 1.0]);
        face([0.0, 0.0, 50.0], [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], 11, 41, [0.0, 0.0, 1.0]);
        face([0.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 41, 51, [-1.0, 0.0, 0.0]);
        face([10.0, 0.0, 10.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 41, 41, [1.0, 0.0, 0.0]);
        face([60.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0], 41, 11, [1.0, 0.0, 0.0]);
        face([0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], 61, 11, [0.0, -1.0, 0.0]);
        face([0.0, 0.0, 10.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0], 11, 41, [0.0, -1.0, 0.0]);
        (p, n)
    }

    /// The turn's bin is the remainder's, over the whole range the vote produces.
    #[test]
    fn alpha_bins_match_the_euclidean_remainder() {
        use std::f64::consts::{PI, TAU};
        let reference = |a: f64| ((a.rem_euclid(TAU) / TAU) * ALPHA_BINS as f64) as usize % ALPHA_BINS;
        let mut a = -2.0 * PI - 1e-3;
        while a <= 2.0 * PI + 1e-3 {
            assert_eq!(alpha_bin(a), reference(a), "a = {a}");
            // Its neighbours one unit in the last place either way.
            for b in [f64::from_bits(a.to_bits() + 1), f64::from_bits(a.to_bits() - 1)] {
                assert_eq!(alpha_bin(b), reference(b), "a = {b}");
            }
            a += TAU / (7.0 * ALPHA_BINS as f64) + 1e-7;
        }
        let f32_pi = f64::from(std::f32::consts::PI);
        for a in [
            -TAU,
            -PI,
            -0.0,
            0.0,
            PI,
            TAU,
            // One unit in the last place below τ, above −τ and below −τ.
            f64::from_bits(TAU.to_bits() - 1),
            f64::from_bits((-TAU).to_bits() - 1),
            f64::from_bits((-TAU).to_bits() + 1),
            -f32_pi - PI,
            f32_pi + PI,
        ] {
            assert_eq!(alpha_bin(a), reference(a), "a = {a}");
        }
    }

    /// A scan of the block moved by a known pose, seen from one side only (the faces whose
    /// normals face −y and +z and +x in the sample frame): the vote finds the pose among its
    /// first hypotheses, though all the faces are planes.
    #[test]
    fn the_vote_finds_an_l_block_from_its_faces() {
        let (p, n) = l_block();
        let table = PpfTable::build(&p, &n, 80.0, 1.0);
        assert!(!table.is_empty());
        let truth = Iso3::new(Vector3::new(5.0, -20.0, 400.0), Vector3::new(0.4, -0.9, 0.3));
        let seen: Vec<usize> = (0..p.len()).filter(|&i| n[i][1] < -0.5 || n[i][2] > 0.5 || n[i][0] > 0.5).collect();
        let scan_p: Vec<[f32; 3]> = seen
            .iter()
            .map(|&i| {
                let q = truth * to_point(&p[i]);
                [q.x as f32, q.y as f32, q.z as f32]
            })
            .collect();
        let scan_n: Vec<[f32; 3]> = seen
            .iter()
            .map(|&i| {
                let m = truth.rotation * to_vec(&n[i]);
                [m.x as f32, m.y as f32, m.z as f32]
            })
            .collect();
        let found = table.hypotheses(&scan_p, &scan_n, 1.0);
        assert!(!found.is_empty());
        let best = found
            .iter()
            .take(3)
            .map(|(pose, _)| {
                let d = pose.inverse() * truth;
                (d.translation.vector.norm(), d.rotation.angle().to_degrees())
            })
            .min_by(|a, b| a.0.total_cmp(&b.0))
            .unwrap();
        assert!(best.0 < 5.0 && best.1 < 10.0, "nearest of the first three: {best:?}");
    }
}
