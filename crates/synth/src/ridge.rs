//! Ridges (weld beads) on the visible surface: tracing a crest curve over the posed mesh,
//! choosing the best-supported placement, and raising the scan points under it.

use super::grid::{PointGrid, TriGrid};
use super::vec3::{add, axpy, cross, dist2, dot, norm, normalize, rotate_about, scale, sub, V3};
use super::view::{reject, tangent_basis, ViewPoint};
use crate::scene::BeadShape;
use grindvis_core::mesh::TriMesh;
use grindvis_core::rng::Rng;

/// Arc length between traced crest samples (mm).
pub(crate) const STEP: f64 = 0.5;

/// A traced ridge footing: base points on the surface and their unit normals.
#[derive(Debug, Clone)]
pub(crate) struct Footing {
    pub base: Vec<V3>,
    pub normals: Vec<V3>,
}

/// The heading of a crest (rad, about the surface normal, relative to the start direction)
/// as a function of the signed arc length `s` from the center (mm).
#[derive(Debug, Clone)]
pub(crate) enum Heading {
    /// `rate · s`: a line (rate 0) or a circular arc.
    Arc { rate: f64 },
    /// `amplitude · sin(2π s / period + phase)`.
    Wave { amplitude: f64, period: f64, phase: f64 },
    /// Catmull–Rom spline through `knots` spaced `spacing` mm apart, the first at
    /// `s = -length / 2`.
    Spline { knots: Vec<f64>, spacing: f64, start: f64 },
}

impl Heading {
    /// A heading of `shape` for a crest of `length` mm turning by up to `max_turn` rad.
    pub(crate) fn random(shape: BeadShape, length: f64, max_turn: f64, rng: &mut Rng) -> Self {
        match shape {
            BeadShape::Line => Heading::Arc { rate: 0.0 },
            BeadShape::Arc => Heading::Arc { rate: rng.range(-1.0, 1.0) * max_turn / length },
            BeadShape::Wave => Heading::Wave {
                amplitude: rng.range(0.5, 1.0) * 0.5 * max_turn,
                period: rng.range(15.0, 35.0),
                phase: rng.range(0.0, std::f64::consts::TAU),
            },
            BeadShape::Spline => {
                let spacing = rng.range(12.0, 20.0);
                let n = (length / spacing).ceil() as usize + 3;
                let knots = (0..n).map(|_| rng.range(-0.5, 0.5) * max_turn).collect();
                Heading::Spline { knots, spacing, start: -0.5 * length - spacing }
            }
        }
    }

    /// The heading (rad) at signed arc length `s` (mm) from the center.
    pub(crate) fn at(&self, s: f64) -> f64 {
        match self {
            Heading::Arc { rate } => rate * s,
            Heading::Wave { amplitude, period, phase } => {
                amplitude * (std::f64::consts::TAU * s / period.max(1e-6) + phase).sin()
            }
            Heading::Spline { knots, spacing, start } => {
                if knots.len() < 4 {
                    return 0.0;
                }
                let u = ((s - start) / spacing.max(1e-6)).clamp(0.0, (knots.len() - 3) as f64 - 1e-9);
                let i = (u.floor() as usize).min(knots.len() - 4);
                let t = u - i as f64;
                let [p0, p1, p2, p3] = [knots[i], knots[i + 1], knots[i + 2], knots[i + 3]];
                0.5 * (2.0 * p1
                    + (p2 - p0) * t
                    + (2.0 * p0 - 5.0 * p1 + 4.0 * p2 - p3) * t * t
                    + (3.0 * p1 - p0 - 3.0 * p2 + p3) * t * t * t)
            }
        }
    }
}

/// How to trace a crest curve.
pub(crate) struct Walk {
    /// Arc length of the curve (mm).
    pub length: f64,
    /// The course of the crest.
    pub heading: Heading,
    /// Crest height (mm), for the crest spacing check.
    pub height: f64,
    /// Smallest cosine of the incidence angle for a base point to count as visible.
    pub min_cos: f64,
    /// Largest normal change between consecutive samples (degrees): 12 keeps the bead off
    /// sharp edges and tight fillets; 25 lets it cross the facets of a meshed fillet.
    pub max_bend_per_step_deg: f64,
}

/// Traces a curve of arc length `walk.length` (mm) over the surface, centered at `start` (on
/// the mesh, outward normal `n0`) and leaving it along `dir` (unit, tangent), turning about
/// the normal as `walk.heading` says. Every sample is re-projected onto the mesh (closest
/// point). `None` when the curve leaves the visible surface, crosses a sharp edge or gets
/// stuck.
pub(crate) fn trace(grid: &TriGrid, mesh: &TriMesh, start: V3, n0: V3, dir: V3, walk: &Walk) -> Option<Footing> {
    let Walk { length, ref heading, height, min_cos, max_bend_per_step_deg } = *walk;
    let half = |sign: f64| -> Option<Vec<(V3, V3)>> {
        let mut out = Vec::new();
        let (mut b, mut n) = (start, n0);
        let mut t = normalize(reject(scale(dir, sign), n))?;
        let mut travelled = 0.0;
        let cos_bend = max_bend_per_step_deg.to_radians().cos();
        while travelled < 0.5 * length - 1e-9 {
            let step = STEP.min(0.5 * length - travelled);
            let (q, face, _) = grid.closest(axpy(b, t, step))?;
            let nq = mesh.face_normal(face as usize);
            let moved = norm(sub(q, b));
            if dot(nq, n) < cos_bend || moved < 0.5 * step || -dot(nq, q) / norm(q) < min_cos {
                return None;
            }
            // The crest must stay ≤ 1 mm between samples.
            if norm(sub(axpy(q, nq, height), axpy(b, n, height))) > 0.95 {
                return None;
            }
            let along = normalize(reject(sub(q, b), nq))?;
            // Walking backwards, the reversed tangent turns by the same heading change.
            let turn = heading.at(sign * (travelled + moved)) - heading.at(sign * travelled);
            t = normalize(rotate_about(along, nq, turn))?;
            travelled += moved;
            b = q;
            n = nq;
            out.push((b, n));
        }
        Some(out)
    };
    let fwd = half(1.0)?;
    let back = half(-1.0)?;
    let mut base = Vec::with_capacity(fwd.len() + back.len() + 1);
    let mut normals = Vec::with_capacity(base.capacity());
    for &(b, n) in back.iter().rev() {
        base.push(b);
        normals.push(n);
    }
    base.push(start);
    normals.push(n0);
    for &(b, n) in &fwd {
        base.push(b);
        normals.push(n);
    }
    Some(Footing { base, normals })
}

/// Fraction of probes along the footing (center line and both footprint edges) that have a
/// visible scan point within `radius` mm and keep clear of `taken` footings (with their
/// half widths).
pub(crate) fn support(
    f: &Footing,
    width: f64,
    points: &[V3],
    grid: &PointGrid,
    radius: f64,
    taken: &[(Footing, f64)],
) -> f64 {
    let mut probes = 0usize;
    let mut ok = 0usize;
    for i in 0..f.base.len() {
        let (b, n) = (f.base[i], f.normals[i]);
        let t = sub(f.base[(i + 1).min(f.base.len() - 1)], f.base[i.saturating_sub(1)]);
        let side = normalize(cross(n, t)).unwrap_or([0.0; 3]);
        for off in [-0.45 * width, 0.0, 0.45 * width] {
            let p = axpy(b, side, off);
            probes += 1;
            let clear = taken.iter().all(|(g, hw)| {
                let keep_out = (hw + 0.5 * width + 1.0).powi(2);
                g.base.iter().all(|q| dist2(*q, p) > keep_out)
            });
            if clear && grid.any_within(points, p, radius) {
                ok += 1;
            }
        }
    }
    ok as f64 / probes.max(1) as f64
}

/// Share of the footing's samples that have a sharp edge of the part 2.5 mm beyond one side
/// of the footprint: the closest point of the visible surface to a probe there is more than
/// 0.5 mm away (the face ends) or on a face turned by more than 30°.
pub(crate) fn near_edge(f: &Footing, width: f64, mesh: &TriMesh, grid: &TriGrid) -> f64 {
    let cos_turn = 30f64.to_radians().cos();
    let mut near = 0usize;
    for i in 0..f.base.len() {
        let (b, n) = (f.base[i], f.normals[i]);
        let t = sub(f.base[(i + 1).min(f.base.len() - 1)], f.base[i.saturating_sub(1)]);
        let Some(side) = normalize(cross(n, t)) else { continue };
        let edge = [-1.0, 1.0].into_iter().any(|sign| {
            let probe = axpy(b, side, sign * (0.5 * width + 2.5));
            grid.closest(probe)
                .is_none_or(|(q, face, _)| dist2(q, probe) > 0.25 || dot(mesh.face_normal(face as usize), n) < cos_turn)
        });
        near += usize::from(edge);
    }
    near as f64 / f.base.len().max(1) as f64
}

/// A placed ridge: footing and cross-section (mm).
pub(crate) struct Placed {
    pub footing: Footing,
    pub height: f64,
    pub width: f64,
}

/// The bead profile: 1 on the crest, 0 at the footprint edge (`t = distance / half width`),
/// `cos²(π t / 2)` with zero slope at both ends.
#[inline]
fn profile(t: f64) -> f64 {
    if t >= 1.0 {
        0.0
    } else {
        let c = (0.5 * std::f64::consts::PI * t).cos();
        c * c
    }
}

/// Displacement of the surface point `p` (unit outward normal `n`) by the ridge: returns
/// `(height mm, unit direction, slope)` where slope is |d height / d distance|, or `None`
/// outside the footprint. Ends are rounded (distance to the polyline).
fn displacement(r: &Placed, p: V3, n: V3) -> Option<(f64, V3, f64)> {
    let f = &r.footing;
    let half = 0.5 * r.width;
    let mut best: Option<(f64, usize, f64)> = None;
    for k in 0..f.base.len().saturating_sub(1).max(1) {
        let a = f.base[k];
        let b = f.base[(k + 1).min(f.base.len() - 1)];
        let ab = sub(b, a);
        let l2 = dot(ab, ab);
        let s = if l2 > 0.0 { (dot(sub(p, a), ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
        let d2 = dist2(p, axpy(a, ab, s));
        if best.is_none_or(|x| d2 < x.0) {
            best = Some((d2, k, s));
        }
    }
    let (d2, k, s) = best?;
    let d = d2.sqrt();
    if d >= half {
        return None;
    }
    let k1 = (k + 1).min(f.base.len() - 1);
    let dir = normalize(add(scale(f.normals[k], 1.0 - s), scale(f.normals[k1], s)))?;
    let foot = add(scale(f.base[k], 1.0 - s), scale(f.base[k1], s));
    // Same sheet of the surface only (not the far side of a thin wall).
    if dot(dir, n) < 0.5 || dot(sub(p, foot), dir).abs() > 0.25 * r.width + 0.5 {
        return None;
    }
    let t = d / half;
    let h = r.height * profile(t);
    let slope = r.height * std::f64::consts::PI / r.width * (std::f64::consts::PI * t).sin();
    (h > 0.0).then_some((h, dir, slope))
}

/// Largest displacement of `p` over all ridges.
fn max_displacement(ridges: &[Placed], p: V3, n: V3) -> Option<(f64, V3, f64)> {
    ridges.iter().filter_map(|r| displacement(r, p, n)).max_by(|a, b| a.0.total_cmp(&b.0))
}

/// Raises the view points under the ridges and adds points on the stretched bead flanks
/// so that the bead surface keeps about one point per `spacing²`. Returns the new point
/// list and each point's excess height (mm, 0 off the ridges).
pub(crate) fn raise(
    view: &[ViewPoint],
    ridges: &[Placed],
    grid: &PointGrid,
    spacing: f64,
    rng: &mut Rng,
) -> (Vec<ViewPoint>, Vec<f64>) {
    let points: Vec<V3> = view.iter().map(|v| v.p).collect();
    let mut hit = vec![false; view.len()];
    for r in ridges {
        for b in &r.footing.base {
            grid.for_each_within(&points, *b, 0.5 * r.width + STEP, |i, _| hit[i] = true);
        }
    }
    let mut out = view.to_vec();
    let mut excess = vec![0.0; view.len()];
    for i in (0..view.len()).filter(|&i| hit[i]) {
        let v = view[i];
        let Some((h, dir, slope)) = max_displacement(ridges, v.p, v.n) else { continue };
        out[i].p = axpy(v.p, dir, h);
        excess[i] = h;
        // Stretch of the surface element by the displacement: sqrt(1 + slope²).
        let extra = (1.0 + slope * slope).sqrt() - 1.0 + rng.uniform();
        let (e1, e2) = tangent_basis(v.n);
        for _ in 0..extra.floor() as usize {
            let q = axpy(axpy(v.p, e1, rng.range(-0.5, 0.5) * spacing), e2, rng.range(-0.5, 0.5) * spacing);
            if let Some((h, dir, _)) = max_displacement(ridges, q, v.n) {
                out.push(ViewPoint { p: axpy(q, dir, h), ..v });
                excess.push(h);
            }
        }
    }
    (out, excess)
}

/// Where `x` is over the bead `r`: the base line's nearest segment among `lo..hi`, the
/// height above it along the surface normal and whether that is under the cross-section at
/// the lateral distance (inside the bead).
fn over(r: &Placed, x: V3, lo: usize, hi: usize) -> Option<(usize, f64, bool)> {
    let f = &r.footing;
    let mut best: Option<(f64, usize, V3, V3)> = None;
    for k in lo..hi.min(f.base.len().saturating_sub(1)) {
        let (a, b) = (f.base[k], f.base[k + 1]);
        let ab = sub(b, a);
        let l2 = dot(ab, ab);
        let s = if l2 > 0.0 { (dot(sub(x, a), ab) / l2).clamp(0.0, 1.0) } else { 0.0 };
        let foot = axpy(a, ab, s);
        let d2 = dist2(x, foot);
        if best.is_none_or(|q| d2 < q.0) {
            best = Some((d2, k, foot, add(scale(f.normals[k], 1.0 - s), scale(f.normals[k + 1], s))));
        }
    }
    let (d2, k, foot, n) = best?;
    let n = normalize(n)?;
    let z = dot(sub(x, foot), n);
    let lateral = (d2 - z * z).max(0.0).sqrt();
    let inside = z > 0.0 && lateral < 0.5 * r.width && z < r.height * profile(lateral / (0.5 * r.width));
    Some((k, z, inside))
}

/// Which of `points` (scanner frame: the sensor at the origin) the beads hide: the ray from
/// the point to the sensor passes through a bead. A scanner sees the first surface along each
/// ray, so a tall bead seen obliquely hides its own far flank and a strip of the surface
/// behind it; raising the points under a bead after the visibility test leaves those in.
pub(crate) fn hidden_by(ridges: &[Placed], points: &[V3], grid: &PointGrid) -> Vec<bool> {
    const STEP_ALONG_RAY: f64 = 0.05;
    let mut hidden = vec![false; points.len()];
    for r in ridges {
        let f = &r.footing;
        if f.base.len() < 2 {
            continue;
        }
        // A ray rising at 15° over the surface clears the bead within 4 heights of it.
        let reach = 4.0 * r.height + 0.5 * r.width + STEP;
        let window = ((reach + 0.5 * r.width) / STEP).ceil() as usize + 2;
        let mut near: Vec<(usize, usize)> = Vec::new();
        let mut seen = vec![false; points.len()];
        for (k, b) in f.base.iter().enumerate() {
            grid.for_each_within(points, *b, reach, |i, _| {
                if !seen[i] {
                    seen[i] = true;
                    near.push((i, k));
                }
            });
        }
        for (i, k) in near {
            if hidden[i] {
                continue;
            }
            let p = points[i];
            let Some(ray) = normalize(scale(p, -1.0)) else { continue };
            // The nearest segment moves by at most one per step along the ray once found.
            let mut at = (k.saturating_sub(window), k + window);
            for s in 2..=(reach / STEP_ALONG_RAY).ceil() as usize {
                let Some((seg, z, inside)) = over(r, axpy(p, ray, s as f64 * STEP_ALONG_RAY), at.0, at.1) else {
                    break;
                };
                if inside {
                    hidden[i] = true;
                    break;
                }
                // Above the crest height: the ray only climbs away from the surface.
                if z > r.height + STEP_ALONG_RAY {
                    break;
                }
                at = (seg.saturating_sub(2), seg + 3);
            }
        }
    }
    hidden
}
