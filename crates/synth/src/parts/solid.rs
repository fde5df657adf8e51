//! Solids as signed distance functions (negative inside, mm), built by constructive solid
//! geometry: primitives, unions, differences, intersections and their filleted (smooth)
//! variants. [`super::nets::mesh_solid`] turns one into a triangle mesh.

use crate::vec3::{dot, norm, sub, V3};

/// A solid as a tree of primitives and boolean operations. Distances are exact for the
/// primitives and a lower bound (still 1-Lipschitz) after the booleans, which is all the
/// mesher's Newton projection needs.
#[derive(Debug, Clone)]
pub(crate) enum Solid {
    /// Axis-aligned box centered at `center`, half extents `half`, edges rounded by
    /// `radius` (0 = sharp).
    Box { center: V3, half: V3, radius: f64 },
    /// Cylinder along z, centered at `center`, radius `radius`, height `height`.
    CylinderZ { center: V3, radius: f64, height: f64 },
    /// Cylinder along x, centered at `center`.
    CylinderX { center: V3, radius: f64, height: f64 },
    /// Cylinder along y, centered at `center`.
    CylinderY { center: V3, radius: f64, height: f64 },
    /// Ellipsoid with semi-axes `radii` along x, y, z (bound, not exact).
    Ellipsoid { center: V3, radii: V3 },
    /// Segment `a`–`b` swept by a ball of radius `radius`.
    Capsule { a: V3, b: V3, radius: f64 },
    /// Half-space `n · p ≤ offset` (`n` unit).
    HalfSpace { n: V3, offset: f64 },
    /// Union; `fillet` > 0 blends the seam with a fillet of about that radius.
    Union(Vec<Solid>, f64),
    /// The first solid less the others; `fillet` > 0 rounds the cut edges.
    Difference(Box<Solid>, Vec<Solid>, f64),
    /// Intersection (sharp).
    Intersection(Vec<Solid>),
}

/// Polynomial smooth minimum: `min(a, b)` with a blend of width `k` (mm).
fn smin(a: f64, b: f64, k: f64) -> f64 {
    if k <= 0.0 {
        return a.min(b);
    }
    let h = (0.5 + 0.5 * (b - a) / k).clamp(0.0, 1.0);
    b + (a - b) * h - k * h * (1.0 - h)
}

/// Smooth maximum, the dual of [`smin`].
fn smax(a: f64, b: f64, k: f64) -> f64 {
    -smin(-a, -b, k)
}

/// Signed distance to a capped cylinder whose axis is the third coordinate of `(u, v, w)`.
fn cylinder(u: f64, v: f64, w: f64, radius: f64, height: f64) -> f64 {
    let dr = (u * u + v * v).sqrt() - radius;
    let dh = w.abs() - 0.5 * height;
    let outside = (dr.max(0.0).powi(2) + dh.max(0.0).powi(2)).sqrt();
    outside + dr.max(dh).min(0.0)
}

impl Solid {
    /// Signed distance from `p` (mm) to the surface: negative inside.
    pub(crate) fn distance(&self, p: V3) -> f64 {
        match self {
            Solid::Box { center, half, radius } => {
                let r = radius.max(0.0);
                let q = [0, 1, 2].map(|k| (p[k] - center[k]).abs() - (half[k] - r).max(0.0));
                let outside = norm(q.map(|x| x.max(0.0)));
                outside + q[0].max(q[1]).max(q[2]).min(0.0) - r
            }
            Solid::CylinderZ { center, radius, height } => {
                let d = sub(p, *center);
                cylinder(d[0], d[1], d[2], *radius, *height)
            }
            Solid::CylinderX { center, radius, height } => {
                let d = sub(p, *center);
                cylinder(d[1], d[2], d[0], *radius, *height)
            }
            Solid::CylinderY { center, radius, height } => {
                let d = sub(p, *center);
                cylinder(d[2], d[0], d[1], *radius, *height)
            }
            Solid::Ellipsoid { center, radii } => {
                let d = sub(p, *center);
                let k0 = norm([0, 1, 2].map(|k| d[k] / radii[k]));
                let k1 = norm([0, 1, 2].map(|k| d[k] / (radii[k] * radii[k])));
                if k1 > 0.0 {
                    k0 * (k0 - 1.0) / k1
                } else {
                    -radii[0].min(radii[1]).min(radii[2])
                }
            }
            Solid::Capsule { a, b, radius } => {
                let (pa, ba) = (sub(p, *a), sub(*b, *a));
                let l2 = dot(ba, ba);
                let h = if l2 > 0.0 { (dot(pa, ba) / l2).clamp(0.0, 1.0) } else { 0.0 };
                norm(sub(pa, ba.map(|x| x * h))) - radius
            }
            Solid::HalfSpace { n, offset } => dot(*n, p) - offset,
            Solid::Union(parts, k) => {
                parts.iter().map(|s| s.distance(p)).reduce(|a, b| smin(a, b, *k)).unwrap_or(f64::INFINITY)
            }
            Solid::Difference(base, cuts, k) => cuts.iter().fold(base.distance(p), |d, c| smax(d, -c.distance(p), *k)),
            Solid::Intersection(parts) => parts.iter().map(|s| s.distance(p)).fold(f64::NEG_INFINITY, f64::max),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn primitives_measure_true_distances() {
        let b = Solid::Box { center: [1.0, 2.0, 3.0], half: [2.0, 3.0, 4.0], radius: 0.0 };
        assert!((b.distance([1.0, 2.0, 3.0]) + 2.0).abs() < 1e-12);
        assert!((b.distance([6.0, 2.0, 3.0]) - 3.0).abs() < 1e-12);
        let r = Solid::Box { center: [0.0; 3], half: [2.0, 2.0, 2.0], radius: 1.0 };
        // Off a rounded corner: the distance to the corner sphere.
        assert!((r.distance([3.0, 3.0, 3.0]) - (2.0 * 3f64.sqrt() - 1.0)).abs() < 1e-9);
        let z = Solid::CylinderZ { center: [0.0; 3], radius: 5.0, height: 4.0 };
        assert!((z.distance([8.0, 0.0, 0.0]) - 3.0).abs() < 1e-12);
        assert!((z.distance([0.0, 0.0, 3.0]) - 1.0).abs() < 1e-12);
        let x = Solid::CylinderX { center: [0.0; 3], radius: 5.0, height: 4.0 };
        assert!((x.distance([3.0, 0.0, 0.0]) - 1.0).abs() < 1e-12);
        let e = Solid::Ellipsoid { center: [0.0; 3], radii: [3.0, 3.0, 3.0] };
        assert!((e.distance([5.0, 0.0, 0.0]) - 2.0).abs() < 1e-12);
    }

    #[test]
    fn booleans_carve_and_blend() {
        let plate = Solid::Box { center: [0.0; 3], half: [10.0, 10.0, 2.0], radius: 0.0 };
        let hole = Solid::CylinderZ { center: [0.0; 3], radius: 3.0, height: 10.0 };
        let d = Solid::Difference(Box::new(plate.clone()), vec![hole.clone()], 0.0);
        assert!(d.distance([0.0; 3]) > 0.0, "the hole is outside the solid");
        assert!(d.distance([5.0, 0.0, 0.0]) < 0.0);
        let boss = Solid::CylinderZ { center: [0.0, 0.0, 4.0], radius: 3.0, height: 4.0 };
        let sharp = Solid::Union(vec![plate.clone(), boss.clone()], 0.0);
        let filleted = Solid::Union(vec![plate, boss], 2.0);
        // The fillet adds material in the inner corner, never removes any.
        let corner = [3.4, 0.0, 2.4];
        assert!(sharp.distance(corner) > 0.0 && filleted.distance(corner) < sharp.distance(corner));
    }
}
