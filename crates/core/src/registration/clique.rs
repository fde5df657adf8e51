//! The second road to the pose: a consistency graph over the FPFH matches, its densest
//! mutually consistent sets (maximal cliques grown from the graph's k-cores), and a
//! truncated-least-squares fit of each by graduated non-convexity (GNC-TLS).
//!
//! RANSAC draws pairs of matches and needs one all-right pair among its draws; when only a
//! percent or two of the matches are right (a narrow view, strong clutter) that can take more
//! draws than its budget allows. The consistency graph asks every pair at once: a rigid motion
//! keeps the distance between two points and the angles of their normals, so two right matches
//! always agree, and two wrong ones rarely do. The right matches form a clique; its size does
//! not depend on how many wrong matches surround it. TEASER++ and KISS-Matcher build the same
//! graph and solve for its maximum clique.
//!
//! Here each of the highest-core vertices seeds a greedy clique (neighbours taken by core
//! number, the pruning of a maximum-clique search without its exhaustive branching). Distinct
//! cliques give distinct hypotheses, so a symmetric view yields all of its twins, for the
//! caller to score on the scan like RANSAC's own.

use rayon::prelude::*;

use crate::math::{to_point, to_vec, Iso3, Pt3, Vec3};

use super::ransac::{self, Match};
use super::{rigid_fit, SampleModel, ScanFeatures};

/// Matches the graph is built over (the mutual ones first, then the best of the rest).
const MAX_NODES: usize = 2000;

/// Seeds of the greedy clique search, taken in decreasing core number.
const SEEDS: usize = 64;

/// Hypotheses returned at most.
const KEEP: usize = 8;

/// The graph's edge test on the cosines of the normals (≈ 14° near perpendicular): looser
/// than RANSAC's prerejection, since every edge of a clique is tested, not one.
const ANGLE_TOLERANCE: f64 = 0.25;

/// Poses of the largest distinct consistent sets of `matches` (sample index, scan index into
/// the two feature levels), best first, each with the size of its set. Matches agree when
/// their two edge lengths differ by at most two voxels and the normals keep their angles.
pub(super) fn clique_hypotheses(model: &SampleModel, feats: &ScanFeatures, matches: &[Match]) -> Vec<(Iso3, usize)> {
    let nodes = &matches[..matches.len().min(MAX_NODES)];
    if nodes.len() < 3 {
        return Vec::new();
    }
    let sample_pts = &model.feature_level.cloud.points;
    let scan_pts = &feats.feature_level.cloud.points;
    let (sample_n, scan_n) = (model.feature_level.normals(), feats.feature_level.normals());
    let node: Vec<(Pt3, Pt3, Vec3, Vec3)> = nodes
        .iter()
        .map(|&(j, i)| {
            let ns = sample_n.get(j).map_or_else(Vec3::zeros, to_vec);
            let nq = scan_n.get(i).map_or_else(Vec3::zeros, to_vec);
            (to_point(&sample_pts[j]), to_point(&scan_pts[i]), ns, nq)
        })
        .collect();
    let voxel = model.scales.voxel_mm;
    let bound = 2.0 * voxel;
    let min_edge = 2.0 * voxel;
    let agree = |a: usize, b: usize| {
        let (s1, q1, ns1, nq1) = node[a];
        let (s2, q2, ns2, nq2) = node[b];
        let (es, eq) = (s2 - s1, q2 - q1);
        let (ls, lq) = (es.norm(), eq.norm());
        if ls < min_edge || lq < min_edge || (ls - lq).abs() > bound {
            return false;
        }
        let (es, eq) = (es / ls, eq / lq);
        (ns1.dot(&ns2) - nq1.dot(&nq2)).abs() <= ANGLE_TOLERANCE
            && (ns1.dot(&es) - nq1.dot(&eq)).abs() <= ANGLE_TOLERANCE
            && (ns2.dot(&es) - nq2.dot(&eq)).abs() <= ANGLE_TOLERANCE
    };
    // Rows computed independently and collected in order: the same graph at any thread count.
    let n = node.len();
    let adjacency: Vec<Vec<u32>> =
        (0..n).into_par_iter().map(|a| (0..n).filter(|&b| b != a && agree(a, b)).map(|b| b as u32).collect()).collect();
    let core = core_numbers(&adjacency);
    let mut order: Vec<usize> = (0..n).filter(|&v| core[v] >= 2).collect();
    order.sort_by(|&a, &b| core[b].cmp(&core[a]).then(adjacency[b].len().cmp(&adjacency[a].len())).then(a.cmp(&b)));
    let cliques: Vec<Vec<usize>> =
        order.par_iter().take(SEEDS).map(|&seed| greedy_clique(seed, &adjacency, &core)).collect();

    let mut ranked: Vec<(Vec<usize>, usize)> = cliques.into_iter().zip(order.iter().copied()).collect();
    ranked.sort_by(|(a, sa), (b, sb)| b.len().cmp(&a.len()).then(sa.cmp(sb)));
    let mut out: Vec<(Iso3, usize)> = Vec::new();
    for (clique, _) in ranked {
        if clique.len() < 3 {
            break;
        }
        let pairs: Vec<(Pt3, Pt3)> = clique.iter().map(|&v| (node[v].0, node[v].1)).collect();
        let Some(pose) = gnc_tls(&pairs, voxel) else { continue };
        if !out.iter().any(|(o, _)| ransac::same_pose(o, &pose, voxel)) {
            out.push((pose, clique.len()));
        }
        if out.len() == KEEP {
            break;
        }
    }
    out
}

/// Core number of every vertex (the largest k such that it belongs to the graph's k-core),
/// by the bucket algorithm of Batagelj and Zaversnik, O(V + E).
fn core_numbers(adjacency: &[Vec<u32>]) -> Vec<usize> {
    let n = adjacency.len();
    let mut degree: Vec<usize> = adjacency.iter().map(Vec::len).collect();
    let max_degree = degree.iter().copied().max().unwrap_or(0);
    // Vertices sorted by degree, with the start of each degree's bucket.
    let mut start = vec![0usize; max_degree + 2];
    for &d in &degree {
        start[d + 1] += 1;
    }
    for d in 0..=max_degree {
        start[d + 1] += start[d];
    }
    let mut next = start.clone();
    let mut sorted = vec![0usize; n];
    let mut position = vec![0usize; n];
    for v in 0..n {
        let d = degree[v];
        position[v] = next[d];
        sorted[next[d]] = v;
        next[d] += 1;
    }
    for i in 0..n {
        let v = sorted[i];
        for &u in &adjacency[v] {
            let u = u as usize;
            if degree[u] > degree[v] {
                // Move u to the front of its bucket, then shrink the bucket by one.
                let du = degree[u];
                let pu = position[u];
                let front = start[du];
                let w = sorted[front];
                if u != w {
                    sorted.swap(pu, front);
                    position[u] = front;
                    position[w] = pu;
                }
                start[du] = front + 1;
                degree[u] -= 1;
            }
        }
    }
    degree
}

/// A maximal clique through `seed`: neighbours added one at a time, the one of highest core
/// number (then lowest index) first, each adjacent to all chosen so far.
fn greedy_clique(seed: usize, adjacency: &[Vec<u32>], core: &[usize]) -> Vec<usize> {
    let mut clique = vec![seed];
    let mut candidates: Vec<u32> = adjacency[seed].clone();
    candidates.sort_by(|&a, &b| core[b as usize].cmp(&core[a as usize]).then(a.cmp(&b)));
    while let Some(&pick) = candidates.first() {
        clique.push(pick as usize);
        let neighbours = &adjacency[pick as usize];
        // Adjacency rows are ascending, so membership is a binary search.
        candidates.retain(|&c| c != pick && neighbours.binary_search(&c).is_ok());
    }
    clique
}

/// The rigid motion `b_from_a` of `pairs` (a, b) by truncated least squares: residuals beyond
/// `bound` (mm) cost a constant, so outliers have no pull. Solved by graduated non-convexity
/// (Yang et al. 2020): weighted Kabsch fits while the surrogate's convexity parameter μ
/// shrinks towards the true TLS cost. `None` when the pairs cannot fix a motion.
pub(super) fn gnc_tls(pairs: &[(Pt3, Pt3)], bound: f64) -> Option<Iso3> {
    let fit = |w: &[f64]| rigid_fit(pairs.iter().zip(w).map(|((a, b), w)| (*a, *b, *w)));
    let mut weights = vec![1.0; pairs.len()];
    let mut pose = fit(&weights)?;
    let c2 = bound * bound;
    let residuals = |t: &Iso3| pairs.iter().map(|(a, b)| (t * a - b).norm_squared()).collect::<Vec<f64>>();
    let r2 = residuals(&pose);
    let r2_max = r2.iter().copied().fold(0.0, f64::max);
    if r2_max <= c2 {
        return Some(pose);
    }
    let mut mu = 1.0 / (2.0 * r2_max / c2 - 1.0).max(1e-6);
    for _ in 0..64 {
        let r2 = residuals(&pose);
        for (w, &r) in weights.iter_mut().zip(&r2) {
            *w = if r >= (mu + 1.0) / mu * c2 {
                0.0
            } else if r <= mu / (mu + 1.0) * c2 {
                1.0
            } else {
                (c2 * mu * (mu + 1.0) / r).sqrt() - mu
            };
        }
        pose = fit(&weights)?;
        if weights.iter().all(|&w| w == 0.0 || w == 1.0) && mu > 1e3 {
            break;
        }
        mu *= 1.4;
    }
    Some(pose)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    /// A graph of two 5-cliques joined by one edge and a pendant: cores 4, 4 and 1.
    #[test]
    fn core_numbers_of_two_cliques_and_a_pendant() {
        let mut edges: Vec<(usize, usize)> = Vec::new();
        for base in [0, 5] {
            for a in 0..5 {
                for b in a + 1..5 {
                    edges.push((base + a, base + b));
                }
            }
        }
        edges.push((4, 5));
        edges.push((9, 10));
        let mut adjacency = vec![Vec::new(); 11];
        for (a, b) in edges {
            adjacency[a].push(b as u32);
            adjacency[b].push(a as u32);
        }
        for row in &mut adjacency {
            row.sort_unstable();
        }
        let core = core_numbers(&adjacency);
        assert_eq!(core, vec![4, 4, 4, 4, 4, 4, 4, 4, 4, 4, 1]);
        let clique = greedy_clique(0, &adjacency, &core);
        let mut sorted = clique.clone();
        sorted.sort_unstable();
        assert_eq!(sorted, vec![0, 1, 2, 3, 4]);
    }

    /// 30 right pairs among 70 wild ones: the TLS fit recovers the motion to the noise.
    #[test]
    fn gnc_tls_ignores_outliers() {
        let truth = Iso3::new(Vec3::new(10.0, -20.0, 380.0), Vec3::new(0.3, -0.7, 1.9));
        let mut rng = Rng::new(7);
        let mut pairs = Vec::new();
        for k in 0..100 {
            let a = Pt3::new(rng.range(-60.0, 60.0), rng.range(-60.0, 60.0), rng.range(-20.0, 20.0));
            let b = if k < 30 {
                truth * a + Vec3::new(rng.gaussian() * 0.05, rng.gaussian() * 0.05, rng.gaussian() * 0.05)
            } else {
                Pt3::new(rng.range(-100.0, 100.0), rng.range(-100.0, 100.0), rng.range(300.0, 450.0))
            };
            pairs.push((a, b));
        }
        let est = gnc_tls(&pairs, 1.0).expect("a fit");
        let probe = [Pt3::new(50.0, 50.0, 0.0), Pt3::new(-50.0, 20.0, 10.0), Pt3::new(0.0, -60.0, -15.0)];
        for p in probe {
            assert!((est * p - truth * p).norm() < 0.2, "{}", (est * p - truth * p).norm());
        }
    }
}
