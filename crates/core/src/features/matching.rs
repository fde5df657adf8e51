//! Exact nearest neighbours between two FPFH sets, both directions at once.
//!
//! A kd-tree is no help in 33 dimensions (measured ~65 µs a query over 11 600 FPFH, i.e. a
//! linear scan). The brute-force distance matrix ‖a‖² + ‖b‖² − 2 a·b is a matrix product,
//! which a blocked SGEMM does an order of magnitude faster than per-pair loops; one pass
//! gives each scan descriptor's nearest sample descriptor *and* each sample descriptor's
//! nearest scan descriptor, which is what a mutual filter needs.

use nalgebra::DMatrix;
use rayon::prelude::*;

/// The nearest descriptor on the other side: `(index, L2 distance)`, `None` if that side is
/// empty.
pub type Nearest = Option<(usize, f32)>;

/// Exact nearest neighbours (L2) between two sets of `D`-dimensional descriptors: for each `a[i]` the index of and distance to its nearest `b[j]`, and for each `b[j]` its
/// nearest `a[i]` (`None` when the other side is empty). Ties go to the lower index, so the
/// result is deterministic.
pub fn mutual_nearest<const D: usize>(a: &[[f32; D]], b: &[[f32; D]]) -> (Vec<Nearest>, Vec<Nearest>) {
    if a.is_empty() || b.is_empty() {
        return (vec![None; a.len()], vec![None; b.len()]);
    }
    const BLOCK: usize = 512;
    // B as an m × D matrix and its squared norms; each block's product is m × block, so
    // one A descriptor's dot products with all of B are one contiguous column.
    let bm = DMatrix::<f32>::from_fn(b.len(), D, |r, c| b[r][c]);
    let bn: Vec<f32> = b.iter().map(|f| f.iter().map(|x| x * x).sum()).collect();
    // Per block: each A row's nearest B, and each B column's nearest A row in the block as
    // (squared distance, A index) arrays.
    type Block = (Vec<Nearest>, Vec<f32>, Vec<u32>);
    let blocks: Vec<Block> = a
        .par_chunks(BLOCK)
        .enumerate()
        .map(|(blk, chunk)| {
            let am = DMatrix::<f32>::from_fn(D, chunk.len(), |r, c| chunk[c][r]);
            let dots = &bm * &am; // m × chunk.len(), column-major
            let dots = dots.as_slice();
            let m = b.len();
            let mut col_d2 = vec![f32::INFINITY; m];
            let mut col_at = vec![u32::MAX; b.len()];
            let rows = chunk
                .iter()
                .enumerate()
                .map(|(r, f)| {
                    let an: f32 = f.iter().map(|x| x * x).sum();
                    let at = (blk * BLOCK + r) as u32;
                    Some(scan_row(an, at, &bn, &dots[r * m..(r + 1) * m], &mut col_d2, &mut col_at))
                })
                .collect();
            (rows, col_d2, col_at)
        })
        .collect();
    let mut a_to_b = Vec::with_capacity(a.len());
    let mut b_best = vec![(f32::INFINITY, usize::MAX); b.len()];
    for (rows, col_d2, col_at) in blocks {
        a_to_b.extend(rows);
        for (acc, (&d, &i)) in b_best.iter_mut().zip(col_d2.iter().zip(&col_at)) {
            // blocks arrive in order, so strict < keeps the lowest index on ties
            if d < acc.0 {
                *acc = (d, i as usize);
            }
        }
    }
    let b_to_a = b_best.into_iter().map(|(d2, i)| (i != usize::MAX).then(|| (i, d2.sqrt()))).collect();
    (a_to_b, b_to_a)
}

/// For each `a[i]` (at `a_pts[i]`), its nearest `b[j]` (L2) among those whose point `b_pts[j]`
/// lies more than `apart_mm` from `a_pts[i]`; `None` when there is none. Ties go to the lower
/// index.
///
/// Used to look for a region's congruent copy elsewhere on the same part (the nearest
/// descriptor of a point of a set is itself; this asks for the nearest one elsewhere).
/// Same blocked distance matrix as [`mutual_nearest`], one direction.
pub fn nearest_apart<const D: usize>(
    a: &[[f32; D]],
    a_pts: &[[f32; 3]],
    b: &[[f32; D]],
    b_pts: &[[f32; 3]],
    apart_mm: f32,
) -> Vec<Nearest> {
    let n = a.len().min(a_pts.len());
    let m = b.len().min(b_pts.len());
    if n == 0 || m == 0 {
        return vec![None; n];
    }
    const BLOCK: usize = 512;
    let bm = DMatrix::<f32>::from_fn(m, D, |r, c| b[r][c]);
    let bn: Vec<f32> = b[..m].iter().map(|f| f.iter().map(|x| x * x).sum()).collect();
    let (bx, by, bz): (Vec<f32>, Vec<f32>, Vec<f32>) = (
        b_pts[..m].iter().map(|p| p[0]).collect(),
        b_pts[..m].iter().map(|p| p[1]).collect(),
        b_pts[..m].iter().map(|p| p[2]).collect(),
    );
    let apart2 = apart_mm * apart_mm;
    a[..n]
        .par_chunks(BLOCK)
        .enumerate()
        .flat_map_iter(|(blk, chunk)| {
            let am = DMatrix::<f32>::from_fn(D, chunk.len(), |r, c| chunk[c][r]);
            let dots = &bm * &am;
            let (bn, bx, by, bz) = (&bn, &bx, &by, &bz);
            (0..chunk.len())
                .map(move |r| {
                    let (f, p) = (&chunk[r], &a_pts[blk * BLOCK + r]);
                    let an: f32 = f.iter().map(|x| x * x).sum();
                    let col = &dots.as_slice()[r * m..(r + 1) * m];
                    // Eight lanes of (minimum, index) with selects, as in `scan_row`.
                    let mut lane_d2 = [f32::INFINITY; LANES];
                    let mut lane_at = [u32::MAX; LANES];
                    let full = m / LANES * LANES;
                    for base in (0..full).step_by(LANES) {
                        let (x, y, z) = (&bx[base..base + LANES], &by[base..base + LANES], &bz[base..base + LANES]);
                        let (nb, dot) = (&bn[base..base + LANES], &col[base..base + LANES]);
                        for l in 0..LANES {
                            let s2 = (x[l] - p[0]).powi(2) + (y[l] - p[1]).powi(2) + (z[l] - p[2]).powi(2);
                            let v = (an + nb[l] - 2.0 * dot[l]).max(0.0);
                            let better = (s2 > apart2) & (v < lane_d2[l]);
                            lane_d2[l] = if better { v } else { lane_d2[l] };
                            lane_at[l] = if better { (base + l) as u32 } else { lane_at[l] };
                        }
                    }
                    let mut best = lanes_min(&lane_d2, &lane_at, u32::MAX);
                    for j in full..m {
                        let s2 = (bx[j] - p[0]).powi(2) + (by[j] - p[1]).powi(2) + (bz[j] - p[2]).powi(2);
                        let v = (an + bn[j] - 2.0 * col[j]).max(0.0);
                        if s2 > apart2 && v < best.0 {
                            best = (v, j as u32);
                        }
                    }
                    (best.1 != u32::MAX).then(|| (best.1 as usize, best.0.sqrt()))
                })
                .collect::<Vec<_>>()
        })
        .collect()
}

const LANES: usize = 8;

/// The smallest of the lanes' minima and its index (the lower index on ties); `(∞, none)`
/// when every lane is still empty.
#[inline]
fn lanes_min(d2: &[f32; LANES], at: &[u32; LANES], none: u32) -> (f32, u32) {
    let mut best = (f32::INFINITY, none);
    for (&d, &i) in d2.iter().zip(at) {
        if d < best.0 || (d == best.0 && i < best.1) {
            best = (d, i);
        }
    }
    best
}

/// One A row (squared norm `an`, index `at`) against every B column: updates the columns'
/// running minima `col_d2` / `col_at` (strict <, so with rows taken in ascending order ties
/// keep the lower A index) and returns the row's nearest column (lowest on ties) and its L2
/// distance.
///
/// Written as eight independent lanes with selects and no early exit: a plain running
/// minimum is one long dependency chain (floating-point min cannot be reordered), eight
/// lanes vectorise.
#[inline]
fn scan_row(an: f32, at: u32, bn: &[f32], dots: &[f32], col_d2: &mut [f32], col_at: &mut [u32]) -> (usize, f32) {
    let m = bn.len().min(dots.len()).min(col_d2.len()).min(col_at.len());
    let mut lane_d2 = [f32::INFINITY; LANES];
    let mut lane_at = [0u32; LANES];
    let full = m / LANES * LANES;
    for base in (0..full).step_by(LANES) {
        let (bn, dots) = (&bn[base..base + LANES], &dots[base..base + LANES]);
        let (cd, ca) = (&mut col_d2[base..base + LANES], &mut col_at[base..base + LANES]);
        for l in 0..LANES {
            let v = (an + bn[l] - 2.0 * dots[l]).max(0.0);
            let col_better = v < cd[l];
            cd[l] = if col_better { v } else { cd[l] };
            ca[l] = if col_better { at } else { ca[l] };
            let row_better = v < lane_d2[l];
            lane_d2[l] = if row_better { v } else { lane_d2[l] };
            lane_at[l] = if row_better { (base + l) as u32 } else { lane_at[l] };
        }
    }
    let mut best = lanes_min(&lane_d2, &lane_at, 0);
    for c in full..m {
        let v = (an + bn[c] - 2.0 * dots[c]).max(0.0);
        if v < col_d2[c] {
            col_d2[c] = v;
            col_at[c] = at;
        }
        if v < best.0 {
            best = (v, c as u32);
        }
    }
    (best.1 as usize, best.0.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::Fpfh;
    use crate::rng::Rng;

    #[test]
    fn nearest_apart_skips_the_near_ones() {
        let mut rng = Rng::new(8);
        let mut make = |n: usize| -> (Vec<[f32; 16]>, Vec<[f32; 3]>) {
            let f = (0..n).map(|_| std::array::from_fn(|_| rng.range(0.0, 5.0) as f32)).collect();
            let p = (0..n).map(|_| std::array::from_fn(|_| rng.range(0.0, 30.0) as f32)).collect();
            (f, p)
        };
        let (a, ap) = make(300);
        let (b, bp) = make(1001);
        let apart = 12.0f32;
        let got = nearest_apart(&a, &ap, &b, &bp, apart);
        let d = |x: &[f32; 16], y: &[f32; 16]| x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum::<f32>();
        let s = |x: &[f32; 3], y: &[f32; 3]| x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum::<f32>();
        for i in 0..a.len() {
            let want = (0..b.len())
                .filter(|&j| s(&ap[i], &bp[j]) > apart * apart)
                .min_by(|&p, &q| d(&a[i], &b[p]).total_cmp(&d(&a[i], &b[q])));
            match (got[i], want) {
                (Some((j, dist)), Some(w)) => {
                    assert!(s(&ap[i], &bp[j]) > apart * apart, "row {i}: match too close");
                    assert!(j == w || (d(&a[i], &b[j]) - d(&a[i], &b[w])).abs() < 1e-2, "row {i}");
                    assert!((dist * dist - d(&a[i], &b[j])).abs() < 1e-2);
                }
                (None, None) => {}
                other => panic!("row {i}: {other:?}"),
            }
        }
        // Nothing far enough: no match.
        assert!(nearest_apart(&a, &ap, &b, &bp, 1e4).iter().all(Option::is_none));
    }

    #[test]
    fn agrees_with_a_direct_scan() {
        let mut rng = Rng::new(4);
        let mut make =
            |n: usize| -> Vec<Fpfh> { (0..n).map(|_| std::array::from_fn(|_| rng.range(0.0, 20.0) as f32)).collect() };
        let a = make(700);
        let b = make(900);
        let (ab, ba) = mutual_nearest(&a, &b);
        let d = |x: &Fpfh, y: &Fpfh| x.iter().zip(y).map(|(p, q)| (p - q) * (p - q)).sum::<f32>();
        for (i, f) in a.iter().enumerate() {
            let j = (0..b.len()).min_by(|&p, &q| d(f, &b[p]).total_cmp(&d(f, &b[q]))).unwrap();
            let got = ab[i].unwrap();
            assert!(got.0 == j || (d(f, &b[got.0]) - d(f, &b[j])).abs() < 1e-2);
        }
        for (j, f) in b.iter().enumerate() {
            let i = (0..a.len()).min_by(|&p, &q| d(f, &a[p]).total_cmp(&d(f, &a[q]))).unwrap();
            let got = ba[j].unwrap();
            assert!(got.0 == i || (d(f, &a[got.0]) - d(f, &a[i])).abs() < 1e-2);
        }
    }
}
