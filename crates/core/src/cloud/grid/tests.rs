//! Tests of `grid.rs`.

use super::*;
use crate::rng::Rng;

fn surface(n: usize, seed: u64) -> Vec<[f32; 3]> {
    let mut rng = Rng::new(seed);
    (0..n)
        .map(|_| {
            let (x, y) = (rng.range(-30.0, 30.0), rng.range(-20.0, 20.0));
            [x as f32, y as f32, (0.01 * x * x + rng.range(-0.2, 0.2)) as f32]
        })
        .collect()
}

fn brute(points: &[[f32; 3]], q: &[f32; 3], r: f32) -> Vec<(u32, f32)> {
    let mut v: Vec<(u32, f32)> =
        points.iter().enumerate().map(|(i, p)| (i as u32, dist2(q, p))).filter(|&(_, d2)| d2 <= r * r).collect();
    v.sort_by(|a, b| a.1.total_cmp(&b.1).then(a.0.cmp(&b.0)));
    v
}

/// The grid over `pts` in each of its three layouts (the dense cells, the blocks through a
/// dense directory, the blocks through a hash map), with and without the kd-tree behind it.
fn layouts(pts: &[[f32; 3]], cell: f64) -> Vec<(CellGrid, CellGrid)> {
    let cells = CellGrid::with_dense_budget(pts, cell, usize::MAX);
    let Cells::Dense { start, .. } = &cells.cells else { panic!("an unbounded budget must give dense cells") };
    // Just short of the cells, enough for the blocks (1/64 of them, plus the spare ring).
    let blocks = start.len() / 8;
    let built: Vec<(CellGrid, CellGrid)> = [usize::MAX, blocks, 0]
        .into_iter()
        .map(|budget| {
            let kd = CellGrid { kd: Some(KdIndex::new(pts)), ..CellGrid::with_dense_budget(pts, cell, budget) };
            (CellGrid::with_dense_budget(pts, cell, budget), kd)
        })
        .collect();
    let names: Vec<&str> = built.iter().map(|(g, _)| g.layout()).collect();
    assert_eq!(names, ["dense", "blocked", "hashed"], "cell {cell}");
    built
}

#[test]
fn radius_and_nearest_match_brute_force() {
    let pts = surface(20_000, 3);
    let mut rng = Rng::new(4);
    for cell in [0.3, 0.7, 2.5] {
        for (grid, with_kd) in layouts(&pts, cell) {
            check_against_brute_force(&pts, &grid, &with_kd, cell, &mut rng);
        }
    }
}

fn check_against_brute_force(pts: &[[f32; 3]], grid: &CellGrid, with_kd: &CellGrid, cell: f64, rng: &mut Rng) {
    for _ in 0..300 {
        // Half of the queries near the surface (where the query's own cell usually holds a
        // point and bounds the search), half anywhere in and around its box.
        let q = if rng.range(0.0, 1.0) < 0.5 {
            let p = pts[(rng.range(0.0, 1.0) * pts.len() as f64) as usize % pts.len()];
            p.map(|v| v + rng.range(-0.6, 0.6) as f32)
        } else {
            [rng.range(-35.0, 35.0) as f32, rng.range(-25.0, 25.0) as f32, rng.range(-2.0, 12.0) as f32]
        };
        // Mostly a few cells; one in ten wider than the cell-by-cell limit.
        let r = if rng.range(0.0, 1.0) < 0.1 { rng.range(8.0, 20.0) } else { rng.range(0.1, 3.0) } as f32;
        let want = brute(pts, &q, r);
        let mut got: Vec<u32> = grid.radius_nearest(&q, r, usize::MAX).iter().map(|n| n.index as u32).collect();
        got.sort_unstable();
        let mut w: Vec<u32> = want.iter().map(|x| x.0).collect();
        w.sort_unstable();
        assert_eq!(got, w, "radius {r} at {q:?}, cell {cell}");
        // capped: exactly the nearest `max`
        let capped = grid.radius_nearest(&q, r, 5);
        assert_eq!(capped.len(), want.len().min(5));
        for n in &capped {
            assert!(want.iter().take(5).any(|x| x.0 as usize == n.index));
        }
        let all = brute(pts, &q, f32::INFINITY);
        let k = 1 + (rng.range(0.0, 40.0) as usize);
        let got: Vec<u32> = grid.knn(&q, k).iter().map(|n| n.index as u32).collect();
        let w: Vec<u32> = all.iter().take(k).map(|x| x.0).collect();
        assert_eq!(got, w, "knn {k} at {q:?}, cell {cell}");
        let nn = grid.nearest_within(&q, r).map(|n| n.index as u32);
        assert_eq!(nn, want.first().map(|x| x.0), "nearest within {r} at {q:?}, cell {cell}");
        // With the kd-tree behind the first block: the same answers.
        let nn = with_kd.nearest_within(&q, r).map(|n| n.index as u32);
        assert_eq!(nn, want.first().map(|x| x.0), "kd-backed nearest within {r} at {q:?}");
        assert_eq!(with_kd.nearest(&q).map(|n| n.index as u32), all.first().map(|x| x.0));
        assert_eq!(grid.nearest(&q).map(|n| n.index as u32), all.first().map(|x| x.0));
    }
}

#[test]
fn radius_lists_equal_the_brute_force_neighbourhoods() {
    let pts = surface(6_000, 8);
    for (cell, r, max) in [(1.0, 1.0, usize::MAX), (1.0, 1.0, 7), (0.4, 1.3, 20), (2.0, 0.9, 12), (0.05, 2.0, 5)] {
        // The finest cells are too many for a dense index of cells or of blocks.
        let grids: Vec<CellGrid> = if cell < 0.1 {
            let grid = CellGrid::new(&pts, cell);
            assert_eq!(grid.layout(), "hashed");
            vec![grid]
        } else {
            layouts(&pts, cell).into_iter().map(|(grid, _)| grid).collect()
        };
        for grid in grids {
            assert!(grid.is_built_over(&pts));
            let lists = grid.radius_lists(r, max);
            assert_eq!(lists.len(), pts.len());
            for (i, list) in lists.iter().enumerate() {
                let mut want: Vec<(u32, u32)> =
                    brute(&pts, &pts[i], r).iter().take(max).map(|&(j, d2)| (j, d2.sqrt().to_bits())).collect();
                let mut got: Vec<(u32, u32)> = list.iter().map(|&(j, d)| (j, d.to_bits())).collect();
                want.sort_unstable();
                got.sort_unstable();
                assert_eq!(got, want, "point {i}, cell {cell}, radius {r}, max {max}, {}", grid.layout());
            }
        }
    }
    let other: Vec<[f32; 3]> = pts.iter().map(|p| [p[0] + 0.01, p[1], p[2]]).collect();
    assert!(!CellGrid::new(&pts, 1.0).is_built_over(&other));
}

#[test]
fn far_queries_find_nothing_and_blocks_hold_their_cells() {
    let pts = surface(5_000, 5);
    let grid = CellGrid::new(&pts, 1.0);
    assert!(grid.nearest_within(&[1e6, 0.0, 0.0], 5.0).is_none());
    assert!(grid.radius_nearest(&[0.0, 0.0, 500.0], 3.0, 10).is_empty());
    let q = pts[17];
    let key = grid.key_of(&q).unwrap();
    let c = grid.cell_center(key);
    assert!((0..3).all(|k| (c[k] - q[k]).abs() <= 0.5 + 1e-4));
    let mut seen = Vec::new();
    grid.for_each_in_block(key, 1, |s| seen.push(grid.index_at(s)));
    for (i, p) in pts.iter().enumerate() {
        if dist2(p, &q) <= 1.0 {
            assert!(seen.contains(&i), "point {i} within one cell of the query not in its block");
        }
    }
    let empty = CellGrid::new(&[], 1.0);
    assert!(empty.is_empty() && empty.nearest_within(&[0.0; 3], 1.0).is_none());
}

/// Between two planes 5 mm apart, on cells of 0.25 mm: the first 27 cells around a query
/// 2.4 mm above the lower plane hold nothing, the coarse blocks decide whether the search
/// widens, and it must still find the plane just within the radius — and nothing just
/// beyond it.
#[test]
fn a_search_past_empty_cells_finds_a_point_just_within_the_radius() {
    let pts: Vec<[f32; 3]> = (0..41)
        .flat_map(|i| {
            (0..41).flat_map(move |j| [0.0f32, 5.0].map(|z| [i as f32 * 0.5 - 10.0, j as f32 * 0.5 - 10.0, z]))
        })
        .collect();
    for (grid, _) in layouts(&pts, 0.25) {
        let mut rng = Rng::new(12);
        for _ in 0..200 {
            let q = [rng.range(-9.0, 9.0) as f32, rng.range(-9.0, 9.0) as f32, rng.range(1.5, 3.5) as f32];
            for r in [0.9, 1.6, 2.2, 2.6, 3.4] {
                let want = brute(&pts, &q, r).first().map(|x| x.0);
                assert_eq!(grid.nearest_within(&q, r).map(|n| n.index as u32), want, "within {r} of {q:?}");
            }
        }
    }
}
