//! Procedural test parts (no files needed).
//!
//! - [`builtin_part`]: a cast-like, doubly curved plate of about 160 × 100 × 30 mm with
//!   bosses, a rib and pockets on both faces, placed so that no rotation maps the part onto
//!   itself (registration on it is unambiguous from any side).
//! - [`cuboid`]: an axis-aligned box, handy for tests.

use grindvis_core::mesh::TriMesh;

/// A closed, outward-oriented box with the given side lengths (mm), centered at the origin.
pub fn cuboid(size: [f64; 3]) -> TriMesh {
    TriMesh::cuboid(size)
}

/// Grid resolution of [`builtin_part`]'s faces (quads per side of the parameter square).
const GRID: usize = 200;
/// Vertex rows of the side wall between the top and bottom boundary loops.
const WALL_ROWS: usize = 6;

/// A smooth-edged raised (height > 0) or sunk (< 0) feature on a face: a capsule around the
/// segment `a`–`b` of radius `r` (mm, measured at half height) whose flank is `edge` mm wide.
struct Feature {
    a: [f64; 2],
    b: [f64; 2],
    r: f64,
    height: f64,
    edge: f64,
}

impl Feature {
    fn at(&self, x: f64, y: f64) -> f64 {
        let (dx, dy) = (self.b[0] - self.a[0], self.b[1] - self.a[1]);
        let l2 = dx * dx + dy * dy;
        let t = if l2 > 0.0 { (((x - self.a[0]) * dx + (y - self.a[1]) * dy) / l2).clamp(0.0, 1.0) } else { 0.0 };
        let (px, py) = (self.a[0] + t * dx - x, self.a[1] + t * dy - y);
        let d = (px * px + py * py).sqrt();
        let s = ((self.r + 0.5 * self.edge - d) / self.edge).clamp(0.0, 1.0);
        self.height * s * s * (3.0 - 2.0 * s)
    }
}

const TOP: [Feature; 3] = [
    // Round boss, right front.
    Feature { a: [46.0, 16.0], b: [46.0, 16.0], r: 11.0, height: 11.0, edge: 3.5 },
    // Slanted elongated boss, left rear.
    Feature { a: [-56.0, -18.0], b: [-30.0, -28.0], r: 6.0, height: 5.0, edge: 2.5 },
    // Round pocket, left front.
    Feature { a: [-12.0, 24.0], b: [-12.0, 24.0], r: 9.0, height: -3.0, edge: 2.5 },
];

const BOTTOM: [Feature; 2] = [
    // Rib underneath (protrudes downward).
    Feature { a: [-24.0, -4.0], b: [38.0, -28.0], r: 4.0, height: 5.0, edge: 2.5 },
    // Shallow recess underneath, right rear.
    Feature { a: [14.0, 30.0], b: [14.0, 30.0], r: 7.0, height: -2.5, edge: 2.0 },
];

/// Plate thickness between the mid-surface and the faces, before features (mm).
const THICKNESS: f64 = 7.0;

/// The doubly curved mid-surface of the plate (mm): a saddle with a twist and a cubic term,
/// so that no half-turn maps it onto itself.
fn mid_surface(x: f64, y: f64) -> f64 {
    let (u, v) = (x / 80.0, y / 50.0);
    10.0 * u * u - 5.0 * v * v + 2.0 * u * v + 1.5 * u * u * u
}

/// Footprint of the plate: the parameter square `[-1, 1]²` → a tapered rounded rectangle
/// (mm). The square goes to the unit disc (elliptical grid mapping), the disc to a
/// squircle (exponent 4), which is stretched to 80 × 50 mm half-axes and widened toward +x.
fn footprint(s: f64, t: f64) -> [f64; 2] {
    let dx = s * (1.0 - 0.5 * t * t).sqrt();
    let dy = t * (1.0 - 0.5 * s * s).sqrt();
    let rho = (dx * dx + dy * dy).sqrt();
    let (cx, cy) = if rho > 0.0 { (dx / rho, dy / rho) } else { (1.0, 0.0) };
    let squircle = (cx.powi(4) + cy.powi(4)).powf(-0.25);
    let x = 80.0 * rho * squircle * cx;
    let y = 47.0 * rho * squircle * cy * (1.0 + 0.12 * x / 80.0);
    [x, y]
}

fn top_z(x: f64, y: f64) -> f64 {
    mid_surface(x, y) + 0.5 * THICKNESS + TOP.iter().map(|f| f.at(x, y)).sum::<f64>()
}

fn bottom_z(x: f64, y: f64) -> f64 {
    mid_surface(x, y) - 0.5 * THICKNESS - BOTTOM.iter().map(|f| f.at(x, y)).sum::<f64>()
}

/// The built-in test part: a closed, outward-oriented, cast-like plate about
/// 160 × 98 × 30 mm (mm units, centered at its bounding-box center; ~200k triangles).
///
/// A saddle-shaped plate 7 mm thick with a tapered, rounded-rectangle outline; on top a
/// 9 mm round boss, a slanted 5 mm elongated boss and a 3 mm pocket, underneath a 4 mm rib
/// and a 2.5 mm recess, all with smooth flanks. Outline, curvature and features are
/// asymmetric, so every view of the part determines its pose.
pub fn builtin_part() -> TriMesh {
    let n = GRID;
    let side = n + 1;
    let mut vertices = Vec::with_capacity(2 * side * side + 4 * n * (WALL_ROWS - 1));
    let mut xy = Vec::with_capacity(side * side);
    for j in 0..side {
        for i in 0..side {
            let s = -1.0 + 2.0 * i as f64 / n as f64;
            let t = -1.0 + 2.0 * j as f64 / n as f64;
            xy.push(footprint(s, t));
        }
    }
    for &[x, y] in &xy {
        vertices.push([x, y, top_z(x, y)]);
    }
    for &[x, y] in &xy {
        vertices.push([x, y, bottom_z(x, y)]);
    }
    let top = |i: usize, j: usize| (j * side + i) as u32;
    let bottom = |i: usize, j: usize| (side * side + j * side + i) as u32;
    let mut triangles = Vec::with_capacity(4 * n * n + 8 * n * WALL_ROWS);
    for j in 0..n {
        for i in 0..n {
            let (a, b, c, d) = (top(i, j), top(i + 1, j), top(i + 1, j + 1), top(i, j + 1));
            triangles.push([a, b, c]);
            triangles.push([a, c, d]);
            let (a, b, c, d) = (bottom(i, j), bottom(i + 1, j), bottom(i + 1, j + 1), bottom(i, j + 1));
            triangles.push([a, c, b]);
            triangles.push([a, d, c]);
        }
    }
    // Boundary loop of the parameter square, counter-clockwise seen from +z.
    let mut lp: Vec<(usize, usize)> = Vec::with_capacity(4 * n);
    lp.extend((0..n).map(|i| (i, 0)));
    lp.extend((0..n).map(|j| (n, j)));
    lp.extend((0..n).map(|i| (n - i, n)));
    lp.extend((0..n).map(|j| (0, n - j)));
    // Wall rows: row 0 is the top loop, row WALL_ROWS the bottom loop, in between new vertices.
    let mut rows: Vec<Vec<u32>> = Vec::with_capacity(WALL_ROWS + 1);
    rows.push(lp.iter().map(|&(i, j)| top(i, j)).collect());
    for r in 1..WALL_ROWS {
        let f = r as f64 / WALL_ROWS as f64;
        let row = lp
            .iter()
            .map(|&(i, j)| {
                let (pt, pb) = (vertices[top(i, j) as usize], vertices[bottom(i, j) as usize]);
                vertices.push([pt[0], pt[1], pt[2] + f * (pb[2] - pt[2])]);
                (vertices.len() - 1) as u32
            })
            .collect();
        rows.push(row);
    }
    rows.push(lp.iter().map(|&(i, j)| bottom(i, j)).collect());
    let m = lp.len();
    for r in 0..WALL_ROWS {
        for k in 0..m {
            let k1 = (k + 1) % m;
            let (t0, t1, b0, b1) = (rows[r][k], rows[r][k1], rows[r + 1][k], rows[r + 1][k1]);
            triangles.push([t0, b0, b1]);
            triangles.push([t0, b1, t1]);
        }
    }
    let mesh = TriMesh { vertices, triangles };
    let c = mesh.bbox_center();
    TriMesh {
        vertices: mesh.vertices.iter().map(|v| [v[0] - c[0], v[1] - c[1], v[2] - c[2]]).collect(),
        triangles: mesh.triangles,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn builtin_part_is_closed_outward_and_sized() {
        let part = builtin_part();
        assert!(part.is_closed_and_consistent());
        assert!(part.signed_volume() > 0.0);
        let mut copy = part.clone();
        assert_eq!(copy.orient_outward(), 0);
        let e = part.extent();
        assert!((150.0..170.0).contains(&e[0]), "{e:?}");
        assert!((90.0..110.0).contains(&e[1]), "{e:?}");
        assert!((25.0..35.0).contains(&e[2]), "{e:?}");
        // The plate never gets thinner than 2 mm (features do not break through).
        for j in 0..=40 {
            for i in 0..=40 {
                let [x, y] = footprint(-1.0 + i as f64 / 20.0, -1.0 + j as f64 / 20.0);
                assert!(top_z(x, y) - bottom_z(x, y) > 2.0, "({x}, {y})");
            }
        }
    }

    #[test]
    fn cuboid_is_closed() {
        let c = cuboid([1.0, 2.0, 3.0]);
        assert!(c.is_closed_and_consistent() && (c.signed_volume() - 6.0).abs() < 1e-12);
    }
}
