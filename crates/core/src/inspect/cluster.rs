//! Euclidean clustering of the difference cloud into machining targets.

use crate::cloud::FastMap;
use crate::math::dist2;

/// Settings of [`euclidean_clusters`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ClusterParams {
    /// Points closer than this (mm) are connected.
    pub distance_mm: f64,
    /// Clusters with fewer points are dropped (noise, outliers).
    pub min_points: usize,
}

/// Connected components of `points` under the `distance_mm` neighbourhood graph, each as a
/// list of indices into `points` (ascending), largest first; components smaller than
/// `min_points` are dropped. Deterministic: components ordered by (size desc, first index).
///
/// # Performance
/// Exact, without listing neighbours: points are bucketed into cells of edge `d / √3`, so
/// all points of one cell are within `d` of each other and join at once; two cells within
/// two cells of each other are joined when any cross pair is within `d`, and a pair of cells
/// already in one component is never examined. On a dense difference cloud (~100 points in
/// a `d`-ball) that is a few thousand cell unions instead of millions of point pairs.
pub fn euclidean_clusters(points: &[[f32; 3]], params: &ClusterParams) -> Vec<Vec<usize>> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    let d = params.distance_mm;
    if !(d.is_finite() && d > 0.0) {
        // Nothing is connected: every point is its own component.
        return if params.min_points <= 1 { (0..n).map(|i| vec![i]).collect() } else { Vec::new() };
    }
    let d2 = (d * d) as f32;
    // Shrunk by a hair so that rounding can never put two points farther than d in one cell.
    let cell = d / 3f64.sqrt() * (1.0 - 1e-6);
    let coords = |p: &[f32; 3]| -> (i64, i64, i64) {
        let c = |k: usize| (f64::from(p[k]) / cell).floor() as i64;
        (c(0), c(1), c(2))
    };
    let mut index: FastMap<(i64, i64, i64), u32> = FastMap::default();
    let mut members: Vec<Vec<u32>> = Vec::new();
    let mut keys: Vec<(i64, i64, i64)> = Vec::new();
    let mut cell_of = Vec::with_capacity(n);
    for (i, p) in points.iter().enumerate() {
        let k = coords(p);
        let next = members.len() as u32;
        let c = *index.entry(k).or_insert(next);
        if c == next {
            members.push(Vec::new());
            keys.push(k);
        }
        members[c as usize].push(i as u32);
        cell_of.push(c);
    }
    let mut parent: Vec<u32> = (0..members.len() as u32).collect();
    fn find(parent: &mut [u32], mut x: u32) -> u32 {
        while parent[x as usize] != x {
            parent[x as usize] = parent[parent[x as usize] as usize];
            x = parent[x as usize];
        }
        x
    }
    let near = |a: &[u32], b: &[u32]| {
        a.iter().any(|&i| b.iter().any(|&j| dist2(&points[i as usize], &points[j as usize]) <= d2))
    };
    for a in 0..members.len() {
        let (x, y, z) = keys[a];
        for dx in -2..=2 {
            for dy in -2..=2 {
                for dz in -2..=2 {
                    let Some(&b) = index.get(&(x + dx, y + dy, z + dz)) else { continue };
                    if b as usize <= a {
                        continue;
                    }
                    let (ra, rb) = (find(&mut parent, a as u32), find(&mut parent, b));
                    if ra != rb && near(&members[a], &members[b as usize]) {
                        parent[ra.max(rb) as usize] = ra.min(rb);
                    }
                }
            }
        }
    }
    // Component of every point: its cell's. Members are pushed in index order.
    let mut groups: FastMap<u32, Vec<usize>> = FastMap::default();
    let mut order: Vec<u32> = Vec::new();
    for (i, &c) in cell_of.iter().enumerate() {
        let root = find(&mut parent, c);
        groups
            .entry(root)
            .or_insert_with(|| {
                order.push(root);
                Vec::new()
            })
            .push(i);
    }
    let mut out: Vec<Vec<usize>> =
        order.into_iter().filter_map(|k| groups.remove(&k)).filter(|g| g.len() >= params.min_points.max(1)).collect();
    out.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_components_as_all_pairs_union_find() {
        let mut rng = crate::rng::Rng::new(21);
        for (n, spread, d) in [(400, 10.0, 0.8), (1500, 30.0, 1.1), (300, 3.0, 0.15)] {
            let pts: Vec<[f32; 3]> = (0..n)
                .map(|_| [rng.range(0.0, spread) as f32, rng.range(0.0, spread) as f32, rng.range(0.0, 1.0) as f32])
                .collect();
            let mut parent: Vec<usize> = (0..n).collect();
            fn find(p: &mut [usize], mut x: usize) -> usize {
                while p[x] != x {
                    x = p[x];
                }
                x
            }
            for i in 0..n {
                for j in i + 1..n {
                    if dist2(&pts[i], &pts[j]) <= (d * d) as f32 {
                        let (a, b) = (find(&mut parent, i), find(&mut parent, j));
                        parent[a.max(b)] = a.min(b);
                    }
                }
            }
            let mut want: Vec<Vec<usize>> = Vec::new();
            let mut by_root: std::collections::BTreeMap<usize, Vec<usize>> = Default::default();
            for i in 0..n {
                by_root.entry(find(&mut parent, i)).or_default().push(i);
            }
            want.extend(by_root.into_values());
            want.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
            let got = euclidean_clusters(&pts, &ClusterParams { distance_mm: d, min_points: 1 });
            assert_eq!(got, want, "n {n} spread {spread} d {d}");
        }
    }

    #[test]
    fn two_blobs_and_noise() {
        let mut pts = Vec::new();
        for i in 0..50 {
            pts.push([i as f32 * 0.2, 0.0, 0.0]);
            pts.push([i as f32 * 0.2, 20.0, 0.0]);
        }
        pts.push([100.0, 100.0, 100.0]);
        let c = euclidean_clusters(&pts, &ClusterParams { distance_mm: 0.5, min_points: 5 });
        assert_eq!(c.len(), 2);
        assert_eq!(c[0].len(), 50);
        assert!(c[0].iter().all(|&i| pts[i][1] == 0.0));
        assert!(c[1].iter().all(|&i| pts[i][1] == 20.0));
    }
}
