//! Area-weighted uniform surface sampling of a [`TriMesh`].

use super::vec3::{add, dist2, dot, norm, normalize, scale, sub};
use super::TriMesh;
use crate::rng::Rng;

/// How densely [`TriMesh::sample`] samples the surface.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sampling {
    /// Exactly this many points, area-weighted independent uniform samples.
    Count(usize),
    /// A stratified (jittered-lattice) sampling with a surface density of one point per
    /// `spacing × spacing` mm² — uniform in expectation like `Count`, but without the clumps
    /// and holes of independent sampling. `spacing` is thus `1 / √(areal density)`, the
    /// definition `registration::point_spacing` measures; the mean nearest-neighbour distance
    /// is about 0.57 × spacing. Non-positive or non-finite spacings give no points.
    Spacing(f64),
}

impl TriMesh {
    /// Samples the surface uniformly by area: returns `(points, normals)` in the mesh frame
    /// (mm, unit outward face normals). Deterministic given the state of `rng`.
    pub fn sample(&self, sampling: Sampling, rng: &mut Rng) -> (Vec<[f64; 3]>, Vec<[f64; 3]>) {
        let (points, faces) = self.sample_faces(sampling, rng, |_| true);
        let normals = faces.iter().map(|&f| self.face_normal(f as usize)).collect();
        (points, normals)
    }

    /// Like [`TriMesh::sample`], but returns the triangle index of each point and samples
    /// only the triangles `keep` accepts.
    pub fn sample_faces(
        &self,
        sampling: Sampling,
        rng: &mut Rng,
        keep: impl Fn(usize) -> bool,
    ) -> (Vec<[f64; 3]>, Vec<u32>) {
        match sampling {
            Sampling::Count(n) => self.sample_count(n, rng, keep),
            Sampling::Spacing(s) if s > 0.0 && s.is_finite() => self.sample_lattice(s, rng, keep),
            Sampling::Spacing(_) => (Vec::new(), Vec::new()),
        }
    }

    fn sample_count(&self, n: usize, rng: &mut Rng, keep: impl Fn(usize) -> bool) -> (Vec<[f64; 3]>, Vec<u32>) {
        let mut cumulative = Vec::with_capacity(self.triangles.len());
        let mut total = 0.0;
        for t in 0..self.triangles.len() {
            if keep(t) {
                total += self.triangle_area(t);
            }
            cumulative.push(total);
        }
        if n == 0 || total <= 0.0 || !total.is_finite() {
            return (Vec::new(), Vec::new());
        }
        let mut points = Vec::with_capacity(n);
        let mut faces = Vec::with_capacity(n);
        for _ in 0..n {
            let x = rng.uniform() * total;
            let t = cumulative.partition_point(|&c| c <= x).min(cumulative.len() - 1);
            let [a, b, c] = self.corners(t);
            let r1 = rng.uniform().sqrt();
            let r2 = rng.uniform();
            let p = add(scale(a, 1.0 - r1), add(scale(b, r1 * (1.0 - r2)), scale(c, r1 * r2)));
            points.push(p);
            faces.push(t as u32);
        }
        (points, faces)
    }

    /// One jittered point per `s × s` cell of a lattice laid in each triangle's plane along
    /// its longest edge; points outside the triangle are dropped. Each cell's point is
    /// uniform in the cell, so the density is exactly `1 / s²` everywhere.
    fn sample_lattice(&self, s: f64, rng: &mut Rng, keep: impl Fn(usize) -> bool) -> (Vec<[f64; 3]>, Vec<u32>) {
        let expected = (self.area() / (s * s)) as usize;
        let mut points = Vec::with_capacity(expected + expected / 8);
        let mut faces = Vec::with_capacity(expected + expected / 8);
        for t in 0..self.triangles.len() {
            if !keep(t) {
                continue;
            }
            let [p0, p1, p2] = self.corners(t);
            // Rotate the corners so that a→b is the longest edge.
            let l01 = dist2(p0, p1);
            let l12 = dist2(p1, p2);
            let l20 = dist2(p2, p0);
            let (a, b, c) = if l01 >= l12 && l01 >= l20 {
                (p0, p1, p2)
            } else if l12 >= l20 {
                (p1, p2, p0)
            } else {
                (p2, p0, p1)
            };
            let ab = sub(b, a);
            let len = norm(ab);
            let Some(e1) = normalize(ab) else { continue };
            let ac = sub(c, a);
            let cx = dot(ac, e1);
            let off = sub(ac, scale(e1, cx));
            let height = norm(off);
            let Some(e2) = normalize(off) else { continue };
            // In-plane coordinates: a = (0, 0), b = (len, 0), c = (cx, height), 0 ≤ cx ≤ len.
            let ox = rng.uniform() * s;
            let oy = rng.uniform() * s;
            let nx = ((len + ox) / s).ceil() as usize;
            let ny = ((height + oy) / s).ceil() as usize;
            for j in 0..ny {
                for i in 0..nx {
                    let x = (i as f64 + rng.uniform()) * s - ox;
                    let y = (j as f64 + rng.uniform()) * s - oy;
                    // Inside: y ≥ 0, left of c→a and right of b→c (edge functions).
                    if y < 0.0 || x * height - y * cx < 0.0 || (len - x) * height - y * (len - cx) < 0.0 {
                        continue;
                    }
                    points.push(add(a, add(scale(e1, x), scale(e2, y))));
                    faces.push(t as u32);
                }
            }
        }
        (points, faces)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cuboid(size: [f64; 3]) -> TriMesh {
        TriMesh::cuboid(size)
    }

    #[test]
    fn cube_samples_are_uniform_and_outward() {
        let cube = cuboid([20.0, 10.0, 4.0]);
        for sampling in [Sampling::Spacing(0.5), Sampling::Count(3000)] {
            let (p, n) = cube.sample(sampling, &mut Rng::new(3));
            // Outward: the normal points away from the centroid (origin) for every sample.
            assert!(p.iter().zip(&n).all(|(p, n)| dot(*p, *n) > 0.0));
            assert!(n.iter().all(|n| (norm(*n) - 1.0).abs() < 1e-12));
            if let Sampling::Spacing(s) = sampling {
                let expected = cube.area() / (s * s);
                assert!((p.len() as f64 - expected).abs() < 0.03 * expected, "{}", p.len());
            }
        }
    }
}
