//! Euclidean clustering of the difference cloud into machining targets.

use std::collections::HashMap;

use rayon::prelude::*;

use crate::cloud::CellGrid;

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
/// `min_points` are dropped. Deterministic: union–find over neighbour lists, components
/// ordered by (size desc, first index).
pub fn euclidean_clusters(points: &[[f32; 3]], params: &ClusterParams) -> Vec<Vec<usize>> {
    let n = points.len();
    if n == 0 {
        return Vec::new();
    }
    // A cell grid one distance wide: each query reads 27 cells; only the neighbours after
    // the point itself are kept (each edge once).
    let r = params.distance_mm as f32;
    let index = CellGrid::new(points, f64::from(r));
    let neighbours: Vec<Vec<usize>> = points
        .par_iter()
        .enumerate()
        .map(|(i, p)| {
            index.radius_nearest(p, r, usize::MAX).into_iter().map(|nb| nb.index).filter(|&j| j > i).collect()
        })
        .collect();
    let mut parent: Vec<usize> = (0..n).collect();
    fn find(parent: &mut [usize], mut x: usize) -> usize {
        while parent[x] != x {
            parent[x] = parent[parent[x]];
            x = parent[x];
        }
        x
    }
    for (i, nb) in neighbours.iter().enumerate() {
        for &j in nb {
            let (a, b) = (find(&mut parent, i), find(&mut parent, j));
            if a != b {
                let (lo, hi) = (a.min(b), a.max(b));
                parent[hi] = lo;
            }
        }
    }
    let mut groups: HashMap<usize, Vec<usize>> = HashMap::new();
    for i in 0..n {
        let root = find(&mut parent, i);
        groups.entry(root).or_default().push(i);
    }
    let mut out: Vec<Vec<usize>> = groups.into_values().filter(|g| g.len() >= params.min_points.max(1)).collect();
    out.sort_by(|a, b| b.len().cmp(&a.len()).then(a[0].cmp(&b[0])));
    out
}

#[cfg(test)]
mod tests {
    use super::*;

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
