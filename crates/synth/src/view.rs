//! Simulated single views: what a scanner at the origin looking along +z sees of a posed
//! mesh, plus the partial-view crop, range noise and the optional table plane.

use super::grid::RayGrid;
use super::vec3::{any_perpendicular, axpy, cross, dot, norm, normalize, rotate_about, scale, sub, V3};
use grindvis_core::mesh::Sampling;
use grindvis_core::mesh::TriMesh;
use grindvis_core::rng::Rng;

/// A visible surface sample of the posed mesh (scanner frame).
#[derive(Debug, Clone, Copy)]
pub(crate) struct ViewPoint {
    /// Position (mm).
    pub p: V3,
    /// Unit outward normal of the triangle it lies on (faces the scanner).
    pub n: V3,
    /// The triangle it lies on.
    pub t: u32,
}

/// Samples the front-facing triangles of `posed` (scanner frame) at `spacing` mm and keeps
/// the samples the scanner sees: incidence angle below `acos(min_cos)` and no triangle on
/// the ray from the scanner (exact ray cast through [`RayGrid`], O(1) per point).
pub(crate) fn visible_samples(
    posed: &TriMesh,
    rays: &RayGrid,
    spacing: f64,
    min_cos: f64,
    rng: &mut Rng,
) -> Vec<ViewPoint> {
    let normals: Vec<V3> = (0..posed.triangles.len()).map(|t| posed.face_normal(t)).collect();
    // n · (−p) is constant over a triangle's plane: front-facing is a per-triangle test.
    let front = |t: usize| -dot(normals[t], posed.corners(t)[0]) > 0.0;
    let (points, faces) = posed.sample_faces(Sampling::Spacing(spacing), rng, front);
    let keep: Vec<bool> = {
        use rayon::prelude::*;
        points
            .par_iter()
            .zip(faces.par_iter())
            .map(|(&p, &f)| {
                let n = normals[f as usize];
                let r = norm(p);
                r > 0.0 && -dot(n, p) / r > min_cos && !rays.occluded(p, Some(f))
            })
            .collect()
    };
    points
        .iter()
        .zip(&faces)
        .zip(&keep)
        .filter(|(_, &k)| k)
        .map(|((&p, &face), _)| ViewPoint { p, n: normals[face as usize], t: face })
        .collect()
}

/// The side of a field-of-view cut that stays: points `x` with `d · x ≥ threshold`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Kept {
    /// Unit normal of the cut plane, toward the kept side.
    pub d: V3,
    /// Offset (mm) of the plane along `d`.
    pub threshold: f64,
}

impl Kept {
    /// Is `p` on the kept side?
    #[inline]
    pub(crate) fn keeps(&self, p: V3) -> bool {
        dot(p, self.d) >= self.threshold
    }
}

/// Removes the fraction `fraction` (0–1) of `view` on one side of a random plane through the
/// line of sight (a limited field of view / a part partly outside the scan volume) and
/// returns the side kept, so that the table and fixture are cut by the same field of view.
pub(crate) fn crop(view: &mut Vec<ViewPoint>, fraction: f64, rng: &mut Rng) -> Option<Kept> {
    if view.is_empty() || fraction <= 0.0 {
        return None;
    }
    let center = view.iter().fold([0.0; 3], |acc, v| axpy(acc, v.p, 1.0 / view.len() as f64));
    let sight = normalize(center).unwrap_or([0.0, 0.0, 1.0]);
    let phi = rng.range(0.0, std::f64::consts::TAU);
    let d = rotate_about(any_perpendicular(sight), sight, phi);
    let mut proj: Vec<f64> = view.iter().map(|v| dot(v.p, d)).collect();
    let k = ((fraction.min(1.0) * view.len() as f64) as usize).min(view.len() - 1);
    let (_, &mut threshold, _) = proj.select_nth_unstable_by(k, f64::total_cmp);
    let kept = Kept { d, threshold };
    view.retain(|v| kept.keeps(v.p));
    Some(kept)
}

/// Moves `p` along the ray from the scanner by a Gaussian of `sigma` mm (triangulation
/// scanners err mostly in range).
#[inline]
pub(crate) fn range_noise(p: V3, sigma: f64, rng: &mut Rng) -> V3 {
    if sigma <= 0.0 {
        return p;
    }
    let r = norm(p);
    if r <= 0.0 {
        return p;
    }
    axpy(p, p, sigma * rng.gaussian() / r)
}

/// The table: a plane `{x : n · x = -depth}` with unit normal `n` toward the scanner.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Table {
    /// Unit normal toward the scanner.
    pub n: V3,
    /// Distance of the plane from the scanner (mm).
    pub depth: f64,
}

impl Table {
    /// Range (mm) at which the unit ray `dir` meets the table, if it does in front.
    pub(crate) fn range_along(&self, dir: V3) -> Option<f64> {
        let c = -dot(self.n, dir);
        (c > 1e-9).then(|| self.depth / c)
    }
}

/// A table plane just behind the posed part, tilted up to 15° from facing the scanner,
/// covering the part's outline plus 15 mm, sampled at `spacing` (jittered lattice) where
/// the part does not hide it. Returns the points and the plane.
pub(crate) fn table_points(posed: &TriMesh, rays: &RayGrid, spacing: f64, rng: &mut Rng) -> (Vec<V3>, Option<Table>) {
    if posed.vertices.is_empty() || spacing.is_nan() || spacing <= 0.0 {
        return (Vec::new(), None);
    }
    let tilt = rng.range(0.0, 15f64.to_radians());
    let axis = rotate_about([1.0, 0.0, 0.0], [0.0, 0.0, 1.0], rng.range(0.0, std::f64::consts::TAU));
    // Normal toward the scanner (≈ −z).
    let n = rotate_about([0.0, 0.0, -1.0], axis, tilt);
    let e1 = any_perpendicular(n);
    let e2 = cross(n, e1);
    let depth = posed.vertices.iter().map(|v| -dot(*v, n)).fold(f64::NEG_INFINITY, f64::max);
    let (mut lo, mut hi) = ([f64::INFINITY; 2], [f64::NEG_INFINITY; 2]);
    for v in &posed.vertices {
        let (a, b) = (dot(*v, e1), dot(*v, e2));
        lo = [lo[0].min(a), lo[1].min(b)];
        hi = [hi[0].max(a), hi[1].max(b)];
    }
    let margin = 15.0;
    let (x0, y0) = (lo[0] - margin, lo[1] - margin);
    let nx = ((hi[0] - lo[0] + 2.0 * margin) / spacing).ceil() as usize;
    let ny = ((hi[1] - lo[1] + 2.0 * margin) / spacing).ceil() as usize;
    let origin = scale(n, -depth);
    let mut out = Vec::new();
    for j in 0..ny {
        for i in 0..nx {
            let a = x0 + (i as f64 + rng.uniform()) * spacing;
            let b = y0 + (j as f64 + rng.uniform()) * spacing;
            let p = axpy(axpy(origin, e1, a), e2, b);
            if !rays.occluded(p, None) {
                out.push(p);
            }
        }
    }
    (out, Some(Table { n, depth }))
}

/// Unit vectors `(e1, e2)` spanning the plane perpendicular to the unit `n`.
pub(crate) fn tangent_basis(n: V3) -> (V3, V3) {
    let e1 = any_perpendicular(n);
    (e1, cross(n, e1))
}

/// The component of `v` perpendicular to the unit `n`.
#[inline]
pub(crate) fn reject(v: V3, n: V3) -> V3 {
    sub(v, scale(n, dot(v, n)))
}
