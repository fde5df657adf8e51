//! A scanner model for the test scan: what the structured-light and laser-line sensors of a
//! grinding cell do to the surface they measure at 350–450 mm.
//!
//! - **Range noise along the ray**, σ = σ₀ · (r / r₀)² / max(cos θ, 1 / gain): triangulation
//!   error grows with the square of the range and with the incidence angle θ, so a grazing
//!   surface is noisier than one facing the sensor ([`ScannerModel::range_sigma`]).
//! - **Mixed pixels** at depth discontinuities: a pixel straddling a silhouette returns a
//!   depth between the near surface and what lies behind it (the table, or a few cm of
//!   nothing), on the ray through the pixel boundary ([`mixed_pixels`]).
//! - **Multipath** behind concave corners: light reflected off one face of an inner corner
//!   onto the other returns a range a few millimetres too long ([`multipath`]).
//! - **Dropout**: patches of missing data (specular spots), each at most a few millimetres
//!   across, so a bead (≥ 20 mm long) is never lost whole ([`dropout`]).
//! - **Organized order**: points in the sensor's row/column order ([`organize`]), as a
//!   camera delivers them; `organized: false` shuffles them instead.
//! - **Clutter**: a fixture block beside the part, seen (and occluding) in the scan only
//!   ([`fixture_block`]); the table plane is [`super::SceneParams::table`].

use super::grid::{PointGrid, RayGrid};
use super::shapes::cuboid;
use super::vec3::{axpy, cross, dist2, dot, norm, normalize, scale, sub, V3};
use grindvis_core::math::Iso3;
use grindvis_core::mesh::TriMesh;
use grindvis_core::rng::Rng;
use nalgebra::{Translation3, UnitQuaternion, Vector3};

/// How the simulated sensor measures. `Default` is a realistic structured-light camera of a
/// grinding cell.
#[derive(Debug, Clone, PartialEq)]
pub struct ScannerModel {
    /// Range noise σ (mm) at `reference_range_mm` on a surface facing the sensor. Default 0.02.
    pub sigma_mm: f64,
    /// Range at which `sigma_mm` holds (mm). Default 400.
    pub reference_range_mm: f64,
    /// Largest growth of σ with incidence (the 1/cos θ factor is capped here). Default 4.
    pub max_incidence_gain: f64,
    /// Probability that a silhouette pixel returns a mixed depth. Default 0.5.
    pub mixed_pixel_fraction: f64,
    /// Probability that a point in a concave corner (another face within 4 mm, turned
    /// ≥ 45° and in front of it) also returns a multipath echo behind it. Default 0.05.
    pub multipath_fraction: f64,
    /// Dropout patches per scan. Default 3.
    pub dropouts: usize,
    /// Radius range of a dropout patch (mm). Default 1–3.
    pub dropout_radius_mm: [f64; 2],
    /// A fixture block beside the part. Default true.
    pub fixture: bool,
    /// Deliver the points in row/column order (else shuffled). Default true.
    pub organized: bool,
}

impl Default for ScannerModel {
    fn default() -> Self {
        Self {
            sigma_mm: 0.02,
            reference_range_mm: 400.0,
            max_incidence_gain: 4.0,
            mixed_pixel_fraction: 0.5,
            multipath_fraction: 0.05,
            dropouts: 3,
            dropout_radius_mm: [1.0, 3.0],
            fixture: true,
            organized: true,
        }
    }
}

impl ScannerModel {
    /// σ (mm) of the range noise of a point at `p` (scanner frame, mm) on a surface with unit
    /// normal `n`: `σ₀ · (r / r₀)² / max(cos θ, 1 / gain)`.
    pub fn range_sigma(&self, p: [f64; 3], n: [f64; 3]) -> f64 {
        let r = norm(p);
        if r <= 0.0 || self.sigma_mm.is_nan() || self.sigma_mm <= 0.0 {
            return 0.0;
        }
        let cos = (-dot(n, p) / r).abs();
        let floor = 1.0 / self.max_incidence_gain.max(1.0);
        self.sigma_mm * (r / self.reference_range_mm.max(1.0)).powi(2) / cos.max(floor)
    }
}

/// What lies behind a silhouette pixel: the range (mm) at which the ray `dir` (unit) meets
/// the background, given the near range `r`.
pub(crate) type Background<'a> = &'a dyn Fn(V3, f64, &mut Rng) -> f64;

/// Mixed pixels along the silhouettes of the posed scene: for each surface point whose
/// neighbouring pixel (pitch `pixel` rad) misses the mesh, with probability `fraction`, a
/// return on the ray through the pixel boundary at a depth uniformly between 10 % and 90 %
/// of the way from the near surface to the background.
pub(crate) fn mixed_pixels(
    points: &[V3],
    rays: &RayGrid,
    pixel: f64,
    fraction: f64,
    background: Background<'_>,
    rng: &mut Rng,
) -> Vec<V3> {
    let mut out = Vec::new();
    if fraction <= 0.0 || pixel <= 0.0 {
        return out;
    }
    for &p in points {
        let r = norm(p);
        let Some(d) = normalize(p) else { continue };
        let ex = normalize(cross([0.0, 1.0, 0.0], d)).unwrap_or([1.0, 0.0, 0.0]);
        let ey = cross(d, ex);
        for e in [ex, scale(ex, -1.0), ey, scale(ey, -1.0)] {
            let Some(next) = normalize(axpy(d, e, pixel)) else { continue };
            // The neighbour's ray misses everything up to well behind this point.
            if rays.occluded(scale(next, r + 500.0), None) {
                continue;
            }
            if rng.uniform() < fraction {
                let Some(mid) = normalize(axpy(d, e, 0.5 * pixel)) else { continue };
                let far = background(mid, r, rng).max(r);
                out.push(scale(mid, r + rng.range(0.1, 0.9) * (far - r)));
            }
            break;
        }
    }
    out
}

/// Multipath echoes: for each surface point (position `points[i]`, unit normal `normals[i]`)
/// in a concave corner — a point of another face within 4 mm whose normal is turned ≥ 45°
/// and which lies in front of this point's tangent plane (and this point in front of its) —
/// with probability `fraction`, a return on the same ray 0.5–4 mm behind the surface: the
/// light went by the other face, so the path and the triangulated range are too long.
pub(crate) fn multipath(points: &[V3], normals: &[V3], grid: &PointGrid, fraction: f64, rng: &mut Rng) -> Vec<V3> {
    let mut out = Vec::new();
    if fraction <= 0.0 {
        return out;
    }
    let cos_turn = std::f64::consts::FRAC_PI_4.cos();
    for (i, (&p, &n)) in points.iter().zip(normals).enumerate() {
        let mut corner = false;
        grid.for_each_within(points, p, 4.0, |j, _| {
            if corner || j == i {
                return;
            }
            let (q, m) = (points[j], normals[j]);
            let d = sub(q, p);
            corner = dot(n, m) < cos_turn && dot(d, n) > 0.3 && -dot(d, m) > 0.3;
        });
        if corner && rng.uniform() < fraction {
            if let Some(ray) = normalize(p) {
                out.push(axpy(p, ray, rng.range(0.5, 4.0)));
            }
        }
    }
    out
}

/// Dropout: `count` patches, each centered on a random point of `points` with a radius drawn
/// from `radius_mm`; returns the mask of the points kept.
pub(crate) fn dropout(points: &[V3], count: usize, radius_mm: [f64; 2], rng: &mut Rng) -> Vec<bool> {
    let mut keep = vec![true; points.len()];
    if points.is_empty() {
        return keep;
    }
    let (lo, hi) = (radius_mm[0].min(radius_mm[1]).max(0.0), radius_mm[0].max(radius_mm[1]).max(0.0));
    for _ in 0..count {
        let c = points[rng.below(points.len())];
        let r = rng.range(lo, hi);
        for (k, p) in keep.iter_mut().zip(points) {
            if dist2(*p, c) <= r * r {
                *k = false;
            }
        }
    }
    keep
}

/// The order in which a sensor of angular pitch `pixel` (rad) delivers `points`: by image
/// row, then column, then range.
pub(crate) fn organize(points: &[V3], pixel: f64) -> Vec<usize> {
    let pixel = pixel.max(1e-9);
    // (row, column, range) of each point, computed once, not per comparison.
    let keys: Vec<(i64, i64, f64)> = points
        .iter()
        .map(|p| {
            let z = p[2].max(1e-9);
            ((p[1] / z / pixel).floor() as i64, (p[0] / z / pixel).floor() as i64, norm(*p))
        })
        .collect();
    let mut order: Vec<usize> = (0..points.len()).collect();
    order.sort_by(|&a, &b| {
        let (ka, kb) = (keys[a], keys[b]);
        (ka.0, ka.1).cmp(&(kb.0, kb.1)).then(ka.2.total_cmp(&kb.2)).then(a.cmp(&b))
    });
    order
}

/// A fixture block beside the posed part (scanner frame): a box a third to a half of the
/// part's size, turned about the viewing axis, 5–20 mm from the part's bounding box on a
/// random side, at the part's depth.
pub(crate) fn fixture_block(posed: &TriMesh, rng: &mut Rng) -> TriMesh {
    let Some((lo, hi)) = posed.bounds() else { return TriMesh::default() };
    let ext = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let size = [ext[0].max(ext[1]) * rng.range(0.3, 0.5), ext[0].max(ext[1]) * rng.range(0.2, 0.4), ext[2].max(10.0)];
    let c = posed.bbox_center();
    let phi = rng.range(0.0, std::f64::consts::TAU);
    let dir = [phi.cos(), phi.sin(), 0.0];
    // Far enough along `dir` that the block's circumsphere clears the part's box.
    let part_reach = 0.5 * (ext[0] * dir[0].abs() + ext[1] * dir[1].abs());
    let block_reach = 0.5 * (size[0] * size[0] + size[1] * size[1]).sqrt();
    let offset = part_reach + block_reach + rng.range(5.0, 20.0);
    let center = [c[0] + offset * dir[0], c[1] + offset * dir[1], c[2] + rng.range(-0.2, 0.2) * ext[2]];
    let turn = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), rng.range(0.0, std::f64::consts::PI));
    cuboid(size).transformed(&Iso3::from_parts(Translation3::new(center[0], center[1], center[2]), turn))
}

#[cfg(test)]
mod tests;
