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
    type Block = (Vec<Nearest>, Vec<(f32, usize)>);
    let blocks: Vec<Block> = a
        .par_chunks(BLOCK)
        .enumerate()
        .map(|(blk, chunk)| {
            let am = DMatrix::<f32>::from_fn(D, chunk.len(), |r, c| chunk[c][r]);
            let dots = &bm * &am; // m × chunk.len()
            let mut col_best = vec![(f32::INFINITY, usize::MAX); b.len()];
            let rows = chunk
                .iter()
                .enumerate()
                .map(|(r, f)| {
                    let an: f32 = f.iter().map(|x| x * x).sum();
                    let mut best = (f32::INFINITY, 0usize);
                    for ((c, bnc), dot) in bn.iter().enumerate().zip(dots.column(r).iter()) {
                        let d2 = (an + bnc - 2.0 * dot).max(0.0);
                        if d2 < best.0 {
                            best = (d2, c);
                        }
                        if d2 < col_best[c].0 {
                            col_best[c] = (d2, blk * BLOCK + r);
                        }
                    }
                    Some((best.1, best.0.sqrt()))
                })
                .collect();
            (rows, col_best)
        })
        .collect();
    let mut a_to_b = Vec::with_capacity(a.len());
    let mut b_best = vec![(f32::INFINITY, usize::MAX); b.len()];
    for (rows, cols) in blocks {
        a_to_b.extend(rows);
        for (acc, c) in b_best.iter_mut().zip(cols) {
            // blocks arrive in order, so strict < keeps the lowest index on ties
            if c.0 < acc.0 {
                *acc = c;
            }
        }
    }
    let b_to_a = b_best.into_iter().map(|(d2, i)| (i != usize::MAX).then(|| (i, d2.sqrt()))).collect();
    (a_to_b, b_to_a)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::Fpfh;
    use crate::rng::Rng;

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
