//! The difference cloud (paper sec. 3.5, done better): every full-resolution scan point's
//! signed distance to the registered sample *surface*.
//!
//! The paper keeps scan points with no registered-sample point within a threshold (a plain
//! nearest-neighbour test, which cannot tell extra from missing material and whose answer
//! depends on the sample's spacing). Here each scan point `q` is taken into the sample frame,
//! its nearest fine-level sample point `s` (normal `n`, outward) is found, and
//! `d = n · (q − s)` is its height above the tangent plane there: `d > 0` extra material,
//! `d < 0` missing material. A difference must not be explained by the plane of any other
//! sample point in the 5×5×5 fine cells around the point (at a sharp edge the nearest point
//! may sit on the other face). A point whose foot on that plane lies farther than the support
//! margin from `s` (beyond the sample's edge: fixtures, table, background), whose height
//! exceeds `max_height_mm` (a clamp, not a bead), or whose sample point faces away from the
//! scanner (a return the scanner cannot have measured on that face: mixed pixels along a
//! silhouette) is outside the sample's support and ignored.
//!
//! A CAD sample ([`SampleModel::from_mesh`]) keeps its triangles: there no sample point is
//! searched; each scan point's nearest triangle is found exactly
//! ([`crate::mesh::MeshSurface`]), the same support tests are made against that triangle (its
//! plane for the lateral offset, its normal for the facing), and the height is the exact
//! signed distance to it, not a tangent plane's.

use rayon::prelude::*;

use crate::cloud::plane::Plane;
use crate::cloud::{Bucketed, FastMap};
use crate::math::dist2;
use crate::math::{to_f32, to_point, to_vec, Iso3};
use crate::mesh::{MeshSurface, SurfaceDistance};
use crate::registration::SampleModel;

/// Chebyshev radius (fine cells) of the block searched for a sample point whose own tangent
/// plane explains an apparent difference: two cells reach the first voxels wholly on the
/// other face of a 60° edge (one cell holds only voxels straddling it).
const EXPLAIN_RINGS: u32 = 2;

/// A sample point explains an apparent difference by its tangent plane only when it lies on
/// another face than the nearest sample point: their normals at least 15° apart (cosine
/// below this). On one smooth face a neighbour's plane, up to two cells away and tilted by
/// the curvature and the sample's own normal noise, can explain a thin bead away: over 312
/// random scenes (`examples/sweep.rs -- 24 1000`) beads 0.33–0.35 mm high on a curved face
/// and beside a hole kept 77 % of their crest (the sweep asks 80 %); with this, 92–96 %.
const EXPLAIN_OTHER_FACE_COS: f32 = 0.966;

/// Classification of one scan point.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum PointClass {
    /// Explained by the sample surface (|d| ≤ threshold).
    Surface,
    /// Extra material: d > threshold.
    Extra,
    /// Missing material: d < −threshold.
    Missing,
    /// Outside the registered sample's support.
    Outside,
    /// A mixed pixel: a return between a near and a far surface along a ray that grazes a
    /// silhouette, standing above the surface like material (set by the target stage,
    /// [`crate::cloud::mixed`]). Neither material nor clutter.
    Mixed,
}

/// Settings of [`difference`] (mm).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DifferenceParams {
    /// |d| above this is a difference.
    pub threshold_mm: f64,
    /// Largest lateral offset of a point's foot from its nearest sample point.
    pub support_margin_mm: f64,
    /// Heights beyond this are clutter, not material.
    pub max_height_mm: f64,
    /// The scanner origin in scan coordinates (mm).
    pub viewpoint: [f64; 3],
    /// Least cosine between a sample point's normal and its direction to the scanner for the
    /// sample there to support a measurement; a scan point over a face turned (nearly) away
    /// from the scanner is outside — the scanner cannot see material on such a face, so a
    /// return there is a mixed pixel or multipath along a silhouette. Extra material may
    /// stand on a face turned [`EXTRA_FACING_SLACK`] further away (a bead on a face seen
    /// edge-on rises into view; the target stage drops the mixed pixels among it by their
    /// rays). −1 disables the check.
    pub min_facing_cos: f64,
    /// The support plane the registration set aside (the table, scan frame), if any: a scan
    /// point within `support_tolerance_mm` of it is outside without a search — most of a
    /// dense scan's table lies within the sample's grown bounds, and each of its points
    /// otherwise costs a nearest search far off the surface.
    pub support_plane: Option<Plane>,
    /// See `support_plane` (mm).
    pub support_tolerance_mm: f64,
}

/// Per-point signed heights and classes of a scan against the registered sample.
#[derive(Debug, Clone, PartialEq)]
pub struct Difference {
    /// Signed height (mm) of every scan point above the sample surface (0 when outside).
    pub height_mm: Vec<f32>,
    /// Class of every scan point.
    pub class: Vec<PointClass>,
    /// Index (in the model's fine level) of every scan point's nearest sample point (for a
    /// CAD sample: the fine point nearest its nearest triangle), or `u32::MAX` for points
    /// outside the support.
    pub nearest: Vec<u32>,
    /// Indices of the extra-material points, ascending.
    pub extra: Vec<usize>,
    /// Count of missing-material points.
    pub missing: usize,
    /// Count of points outside the support.
    pub outside: usize,
    /// Settings used.
    pub params: DifferenceParams,
}

/// Computes the difference of `scan` (scanner frame) against `model` registered by
/// `scan_from_sample`.
///
/// # Performance
/// Exact nearest sample point per scan point from the model's cell grid: points bucketed by
/// a coarse cell (one counting sort per chunk, no global sort), each bucket's candidate
/// blocks gathered once and kept in cache, a handful of distances per point, parallel (see
/// BENCHMARKS.md for the 1.5M-point figure).
pub fn difference(
    model: &SampleModel,
    scan: &[[f32; 3]],
    scan_from_sample: &Iso3,
    params: &DifferenceParams,
) -> Difference {
    let sample_from_scan = scan_from_sample.inverse();
    let normals = model.fine.normals();
    let sample = &model.fine.cloud.points;
    let grid = &model.fine.grid;
    let cell = grid.cell_mm();
    let thr = params.threshold_mm;
    let margin2 = params.support_margin_mm * params.support_margin_mm;
    let reach = (margin2 + params.max_height_mm * params.max_height_mm).sqrt();
    // Only points inside the sample's bounds grown by `reach` can be inside its support; the
    // rest are outside without a search.
    let (lo, hi) = model.fine.cloud.bounds().unwrap_or(([0.0; 3], [0.0; 3]));
    let lo = [f64::from(lo[0]) - reach, f64::from(lo[1]) - reach, f64::from(lo[2]) - reach];
    let hi = [f64::from(hi[0]) + reach, f64::from(hi[1]) + reach, f64::from(hi[2]) + reach];
    // Which sample points face the scanner, once per call (the sample is far smaller than a
    // dense scan, and each scan point asks about several sample points).
    let eye = sample_from_scan.transform_point(&crate::math::Pt3::from(params.viewpoint));
    // The cosine of each sample point's incidence.
    let facing: Vec<f32> = if params.min_facing_cos <= -1.0 || normals.len() != sample.len() || model.surface.is_some()
    {
        Vec::new()
    } else {
        sample
            .par_iter()
            .zip(normals.par_iter())
            .map(|(s, n)| {
                let to_eye = eye - to_point(s);
                (to_vec(n).dot(&to_eye) / to_eye.norm().max(1e-12)) as f32
            })
            .collect()
    };
    // Whether the sample at `s_idx` supports a measurement `d` mm above it (see
    // [`supports`]).
    let faces_scanner = |s_idx: usize, d: f64| facing.get(s_idx).is_none_or(|&c| supports(f64::from(c), d, params));

    let by_height = |d: f64| -> (f32, PointClass) {
        if d.abs() > params.max_height_mm {
            (0.0, PointClass::Outside)
        } else if d > thr {
            (d as f32, PointClass::Extra)
        } else if d < -thr {
            (d as f32, PointClass::Missing)
        } else {
            (d as f32, PointClass::Surface)
        }
    };
    let classify = |q: &[f32; 3], s_idx: usize| -> (f32, PointClass) {
        let off = to_point(q) - to_point(&sample[s_idx]);
        let d = normals.get(s_idx).map_or(0.0, |n| to_vec(n).dot(&off));
        let lateral2 = (off.norm_squared() - d * d).max(0.0);
        if off.norm() > reach || lateral2 > margin2 || !faces_scanner(s_idx, d) {
            (0.0, PointClass::Outside)
        } else {
            by_height(d)
        }
    };
    // A CAD sample: the nearest triangle, exactly, from the cell's list (no nearest sample
    // point is searched), then the same support tests against the triangle — its plane for
    // the lateral offset (nonzero only beyond an open mesh's border or a corner), its normal
    // for the facing — and the signed distance as the height. The point's sample point is
    // its triangle's anchor.
    let on_mesh =
        |surface: &MeshSurface, q: &[f32; 3], sd: Option<SurfaceDistance>| -> Option<(u32, f32, PointClass)> {
            let sd = sd?;
            let n = to_vec(&surface.normal(sd.triangle));
            let foot = to_point(&sd.foot);
            let off = to_point(q) - foot;
            let along = n.dot(&off);
            let to_eye = eye - foot;
            let faces = params.min_facing_cos <= -1.0
                || supports(n.dot(&to_eye) / to_eye.norm().max(1e-12), f64::from(sd.distance_mm), params);
            let s = surface.anchor(sd.triangle);
            if off.norm_squared() - along * along > margin2 || !faces {
                return Some((s, 0.0, PointClass::Outside));
            }
            let (h, c) = by_height(f64::from(sd.distance_mm));
            Some((s, h, c))
        };
    // Scan points come in any order (the synthetic ones shuffled), and a nearest search in
    // random order misses the cache on every lookup. So the work is done bucket by bucket:
    // pass 1 counting-sorts each chunk of the scan by a coarse cell (16 fine cells wide) of
    // the sample frame; pass 2 takes one coarse cell at a time across all chunks, so the
    // sample points, grid cells and candidate blocks it touches stay in cache.
    let (nb, coarse_of) = coarse_buckets(&lo, &hi, 16.0 * cell);
    let to_sample = |q: &[f32; 3]| to_f32(&sample_from_scan.transform_point(&to_point(q)));
    const CHUNK: usize = 1 << 16;
    // Each item: the scan index and the point in the sample frame.
    let chunks: Vec<Bucketed<(u32, [f32; 3])>> = scan
        .par_chunks(CHUNK)
        .enumerate()
        .map(|(c, qs)| {
            let tagged: Vec<(u32, (u32, [f32; 3]))> = qs
                .iter()
                .enumerate()
                .filter_map(|(j, q)| {
                    if params.support_plane.is_some_and(|p| p.distance(q).abs() <= params.support_tolerance_mm) {
                        return None;
                    }
                    let q = to_sample(q);
                    coarse_of(&q).map(|b| (b, ((c * CHUNK + j) as u32, q)))
                })
                .collect();
            Bucketed::new(&tagged, nb)
        })
        .collect();
    // The nearest sample point of each point from the 27-cell block around its fine cell,
    // which holds every sample point within one cell of it: a best candidate no farther than
    // a cell is the exact nearest. Blocks are gathered once per fine cell and bucket; points
    // farther from the surface (tall extra material, clutter) ask the kd-tree, unbounded
    // (a bounded kiddo search would visit every point within the wide reach).
    let per_bucket: Vec<Vec<(u32, u32, f32, PointClass)>> = (0..nb)
        .into_par_iter()
        .map(|b| {
            let mut out = Vec::new();
            if let Some(surface) = &model.surface {
                for ch in &chunks {
                    surface.signed_distances_within(
                        ch.bucket(b),
                        |item| item.1,
                        reach as f32,
                        |&(i, ref q), sd| {
                            if let Some((s, h, c)) = on_mesh(surface, q, sd) {
                                out.push((i, s, h, c));
                            }
                        },
                    );
                }
                return out;
            }
            let mut blocks: FastMap<u64, (u32, u32)> = FastMap::default();
            let mut arena: Vec<u32> = Vec::new();
            for ch in &chunks {
                for &(i, ref q) in ch.bucket(b) {
                    let cands = match grid.key_of(q) {
                        Some(key) => {
                            let (s, e) = *blocks.entry(key).or_insert_with(|| {
                                let s = arena.len() as u32;
                                grid.for_each_in_block(key, 1, |slot| arena.push(slot as u32));
                                (s, arena.len() as u32)
                            });
                            &arena[s as usize..e as usize]
                        }
                        None => &[][..],
                    };
                    let mut best: Option<(f32, usize)> = None;
                    for &slot in cands {
                        let slot = slot as usize;
                        let cand = (dist2(q, grid.point_at(slot)), grid.index_at(slot));
                        if best.is_none_or(|b| cand.0 < b.0 || (cand.0 == b.0 && cand.1 < b.1)) {
                            best = Some(cand);
                        }
                    }
                    let found = match best {
                        Some((d2, s)) if f64::from(d2.sqrt()) <= cell => Some((s, f64::from(d2.sqrt()))),
                        // The block already failed: straight to the search beyond it.
                        _ => grid
                            .nearest_beyond_block(q)
                            .filter(|nb| f64::from(nb.distance) <= reach)
                            .map(|nb| (nb.index, f64::from(nb.distance))),
                    };
                    if let Some((s, dist)) = found {
                        let (mut h, mut c) = classify(q, s);
                        // Near a sharp edge the nearest sample point can lie on the other
                        // face, whose tangent plane puts a point of this face up to
                        // ~spacing · sin(dihedral) above or below it (and a voxel straddling
                        // the edge averages both faces). A difference that close to the
                        // sample counts only if no sample point within EXPLAIN_RINGS cells
                        // on another face explains it by its own plane (on a smooth face they
                        // all give about the same height, [`EXPLAIN_OTHER_FACE_COS`]; a tall
                        // bead stands too far off to be checked).
                        if matches!(c, PointClass::Extra | PointClass::Missing)
                            && dist <= f64::from(EXPLAIN_RINGS) * cell
                        {
                            let n0 = normals.get(s);
                            if let Some(key) = grid.key_of(q) {
                                grid.for_each_in_block(key, EXPLAIN_RINGS, |slot| {
                                    if c == PointClass::Surface {
                                        return;
                                    }
                                    let other = grid.index_at(slot);
                                    let same_face = n0.zip(normals.get(other)).is_some_and(|(a, b)| {
                                        a[0] * b[0] + a[1] * b[1] + a[2] * b[2] > EXPLAIN_OTHER_FACE_COS
                                    });
                                    if !same_face {
                                        let hc = classify(q, other);
                                        if hc.1 == PointClass::Surface {
                                            (h, c) = hc;
                                        }
                                    }
                                });
                            }
                        }
                        out.push((i, s as u32, h, c));
                    }
                }
            }
            out
        })
        .collect();
    let mut height_mm = vec![0f32; scan.len()];
    let mut class = vec![PointClass::Outside; scan.len()];
    let mut nearest = vec![u32::MAX; scan.len()];
    for bucket in per_bucket {
        for (i, s, h, c) in bucket {
            height_mm[i as usize] = h;
            if c != PointClass::Outside {
                nearest[i as usize] = s;
            }
            class[i as usize] = c;
        }
    }
    let extra = class.iter().enumerate().filter(|(_, c)| **c == PointClass::Extra).map(|(i, _)| i).collect();
    let missing = class.iter().filter(|c| **c == PointClass::Missing).count();
    let outside = class.iter().filter(|c| **c == PointClass::Outside).count();
    Difference { height_mm, class, nearest, extra, missing, outside, params: *params }
}

/// How far (in cosine) beyond [`DifferenceParams::min_facing_cos`] a face may turn from the
/// scanner and still carry extra material: a bead on a face seen edge-on stands out of it
/// toward the scanner, which measures its crest and near flank. Over 312 random scenes
/// (`examples/sweep.rs -- 24 1000`), beads on faces seen at 89–90° lost up to 70 % of
/// their crest to the facing test.
const EXTRA_FACING_SLACK: f64 = 0.15;

/// Whether a face seen at incidence cosine `cos` supports a scan point `d` mm above it:
/// facing the scanner by more than [`DifferenceParams::min_facing_cos`], or — for extra
/// material, `d` above the threshold — by more than [`EXTRA_FACING_SLACK`] less.
fn supports(cos: f64, d: f64, params: &DifferenceParams) -> bool {
    cos > params.min_facing_cos || (d > params.threshold_mm && cos > params.min_facing_cos - EXTRA_FACING_SLACK)
}

/// A dense grid of coarse buckets over the box `lo..hi` with cells of about `edge` mm (grown
/// so that there are at most 2¹⁶ buckets): their count, and the bucket of a point (`None`
/// outside the box).
fn coarse_buckets(lo: &[f64; 3], hi: &[f64; 3], edge: f64) -> (usize, impl Fn(&[f32; 3]) -> Option<u32> + Sync) {
    let span = [hi[0] - lo[0], hi[1] - lo[1], hi[2] - lo[2]];
    let mut edge = edge.max(1e-3);
    let count = |e: f64| span.map(|s| ((s / e).floor() as usize + 1).max(1));
    while count(edge).iter().product::<usize>() > 1 << 16 {
        edge *= 1.25;
    }
    let n = count(edge);
    let (lo, inv) = (*lo, 1.0 / edge);
    let bucket = move |q: &[f32; 3]| -> Option<u32> {
        let mut b = 0usize;
        for a in 0..3 {
            let v = (f64::from(q[a]) - lo[a]) * inv;
            if !(v >= 0.0 && v < n[a] as f64) {
                return None;
            }
            b = b * n[a] + v as usize;
        }
        Some(b as u32)
    };
    (n.iter().product(), bucket)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::PointCloud;
    use crate::registration::RegistrationParams;
    use crate::rng::Rng;

    /// Material is judged only on faces the scanner can see: a bump over a face turned away
    /// from the scanner is outside (mixed pixels along a silhouette sit over such faces); a
    /// bump over a face seen edge-on stands out of it into view and counts.
    #[test]
    fn a_face_turned_away_from_the_scanner_supports_no_difference() {
        let mut rng = Rng::new(8);
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        for _ in 0..20_000 {
            pts.push([rng.range(-20.0, 20.0) as f32, rng.range(-20.0, 20.0) as f32, 0.0]);
            nrm.push([0.0, 0.0, 1.0]);
        }
        let model = SampleModel::build(&PointCloud::with_normals(pts, nrm), &RegistrationParams::default()).unwrap();
        let bump: Vec<[f32; 3]> =
            (0..200).map(|_| [rng.range(-1.0, 1.0) as f32, rng.range(-1.0, 1.0) as f32, 1.0]).collect();
        let extra_from = |viewpoint: [f64; 3]| {
            let params = DifferenceParams {
                threshold_mm: 0.1,
                support_margin_mm: 1.5,
                max_height_mm: 10.0,
                viewpoint,
                min_facing_cos: 0.1,
                support_plane: None,
                support_tolerance_mm: 0.0,
            };
            difference(&model, &bump, &Iso3::identity(), &params).extra.len()
        };
        assert_eq!(extra_from([0.0, 0.0, 400.0]), 200, "facing the scanner: all extra");
        assert_eq!(extra_from([0.0, 0.0, -400.0]), 0, "turned away");
        assert_eq!(extra_from([4000.0, 0.0, 100.0]), 200, "edge-on (cos 0.025)");
        assert_eq!(extra_from([4000.0, 0.0, -816.0]), 0, "turned away by 12° (cos -0.2)");
    }

    #[test]
    fn grouped_search_matches_a_per_point_search_and_signs_the_height() {
        // Sample: a gently curved sheet with upward normals; scan: its own resampling with a
        // bump (+), a dent (−) and far clutter, in a shifted frame.
        let mut rng = Rng::new(2);
        let surf = |x: f64, y: f64| 0.002 * x * x - 0.001 * x * y;
        let mut pts = Vec::new();
        let mut nrm = Vec::new();
        for _ in 0..60_000 {
            let (x, y) = (rng.range(-40.0, 40.0), rng.range(-40.0, 40.0));
            pts.push([x as f32, y as f32, surf(x, y) as f32]);
            let n = nalgebra::Vector3::new(-(0.004 * x - 0.001 * y), 0.001 * x, 1.0).normalize();
            nrm.push([n.x as f32, n.y as f32, n.z as f32]);
        }
        let model = SampleModel::build(&PointCloud::with_normals(pts, nrm), &RegistrationParams::default()).unwrap();
        let shift = Iso3::translation(5.0, -3.0, 400.0);
        let mut scan = Vec::new();
        for _ in 0..40_000 {
            let (x, y) = (rng.range(-35.0, 35.0), rng.range(-35.0, 35.0));
            let bump = if (x - 10.0).hypot(y) < 4.0 {
                1.0
            } else if (x + 10.0).hypot(y) < 4.0 {
                -0.8
            } else {
                0.0
            };
            scan.push(to_f32(&(shift * crate::math::Pt3::new(x, y, surf(x, y) + bump))));
        }
        scan.push([500.0, 500.0, 500.0]);
        let params = DifferenceParams {
            threshold_mm: 0.2,
            support_margin_mm: 1.5,
            max_height_mm: 10.0,
            viewpoint: [0.0; 3],
            min_facing_cos: -1.0,
            support_plane: None,
            support_tolerance_mm: 0.0,
        };
        let d = difference(&model, &scan, &shift, &params);
        let inv = shift.inverse();
        for (i, q) in scan.iter().enumerate().step_by(97) {
            let p = inv.transform_point(&to_point(q));
            let nb = model.fine.grid.nearest(&to_f32(&p)).unwrap();
            let off = p - to_point(&model.fine.cloud.points[nb.index]);
            let h = to_vec(&model.fine.normals()[nb.index]).dot(&off);
            if d.class[i] != PointClass::Outside {
                assert!((f64::from(d.height_mm[i]) - h).abs() < 1e-4, "point {i}: {} vs {h}", d.height_mm[i]);
            }
        }
        assert_eq!(*d.class.last().unwrap(), PointClass::Outside);
        assert!(d.extra.len() > 100 && d.missing > 100, "extra {} missing {}", d.extra.len(), d.missing);
        for &i in &d.extra {
            let p = inv.transform_point(&to_point(&scan[i]));
            assert!((p.x - 10.0).hypot(p.y) < 4.5, "extra point outside the bump");
        }
        // A table 8 mm below, around the part: set aside as the support plane, its points
        // are outside without a search, and the part's classes do not change.
        let part = scan.len();
        for _ in 0..20_000 {
            let (x, y) = (rng.range(-60.0, 60.0), rng.range(-60.0, 60.0));
            if x.abs().max(y.abs()) > 41.0 {
                scan.push(to_f32(&(shift * crate::math::Pt3::new(x, y, -8.0))));
            }
        }
        let table = crate::cloud::plane::Plane { normal: [0.0, 0.0, -1.0], offset: -392.0 };
        let with_table = DifferenceParams { support_plane: Some(table), support_tolerance_mm: 0.5, ..params };
        let d2 = difference(&model, &scan, &shift, &with_table);
        assert_eq!(d2.class[..part], d.class[..], "the part's points are classed alike");
        assert_eq!(d2.extra, d.extra);
        assert!(d2.class[part..].iter().all(|c| *c == PointClass::Outside));
    }
    /// A roof (two faces meeting at a 60° convex edge): a clean scan of it has no extra or
    /// missing material along the edge, where the nearest sample point may lie on the other
    /// face; a bump beside the edge is still found.
    #[test]
    fn a_sharp_edge_is_not_a_difference_but_a_bump_beside_it_is() {
        let mut rng = Rng::new(5);
        let slope = 60f64.to_radians().tan();
        let surf = |x: f64| if x < 0.0 { 0.0 } else { -slope * x };
        let n_of = |x: f64| {
            if x < 0.0 {
                nalgebra::Vector3::new(0.0, 0.0, 1.0)
            } else {
                nalgebra::Vector3::new(slope, 0.0, 1.0).normalize()
            }
        };
        let (mut pts, mut nrm) = (Vec::new(), Vec::new());
        for _ in 0..40_000 {
            // Uniform over the faces' area (the sloped face is 1 / cos longer per unit x).
            let (x, y) = (rng.range(-30.0, 15.0), rng.range(-30.0, 30.0));
            pts.push([x as f32, y as f32, surf(x) as f32]);
            let n = n_of(x);
            nrm.push([n.x as f32, n.y as f32, n.z as f32]);
        }
        let model = SampleModel::build(&PointCloud::with_normals(pts, nrm), &RegistrationParams::default()).unwrap();
        let bump = |x: f64, y: f64| if (x + 3.0).hypot(y) < 1.5 { 1.0 } else { 0.0 };
        let scan: Vec<[f32; 3]> = (0..30_000)
            .map(|_| {
                let (x, y) = (rng.range(-25.0, 10.0), rng.range(-25.0, 25.0));
                [x as f32, y as f32, (surf(x) + bump(x, y)) as f32]
            })
            .collect();
        let params = DifferenceParams {
            threshold_mm: 0.1,
            support_margin_mm: 1.5,
            max_height_mm: 10.0,
            viewpoint: [0.0; 3],
            min_facing_cos: -1.0,
            support_plane: None,
            support_tolerance_mm: 0.0,
        };
        let d = difference(&model, &scan, &Iso3::identity(), &params);
        let near_edge_wrong = scan
            .iter()
            .zip(&d.class)
            .filter(|(q, c)| {
                bump(f64::from(q[0]), f64::from(q[1])) == 0.0 && matches!(c, PointClass::Extra | PointClass::Missing)
            })
            .count();
        let bad: Vec<_> = scan
            .iter()
            .zip(&d.class)
            .zip(&d.height_mm)
            .filter(|((q, c), _)| {
                bump(f64::from(q[0]), f64::from(q[1])) == 0.0 && matches!(c, PointClass::Extra | PointClass::Missing)
            })
            .take(8)
            .collect();
        assert_eq!(near_edge_wrong, 0, "clean points along the edge classified as a difference: {bad:?}");
        let on_bump = scan.iter().filter(|q| bump(f64::from(q[0]), f64::from(q[1])) > 0.0).count();
        assert!(d.extra.len() as f64 >= 0.9 * on_bump as f64, "bump: {} of {on_bump} points extra", d.extra.len());
    }
}
