//! Mixed pixels of an unorganized cloud: the returns a depth discontinuity leaves between a
//! near and a far surface along the rays that graze a silhouette (the "veil"), found without
//! the sensor's pixel grid ([`super::organized::mixed_pixels`] does it with the grid).
//!
//! A scanner measures the first surface along each ray, so a return on a surface has
//! nothing in front of it on its own ray, and neighbours all around it: about a dozen within
//! two spacings. A mixed pixel has the near surface it was mixed from within a pixel of its
//! ray, nearer by more than the noise, and stands alone: a veil spreads its points over the
//! depth of the jump. A point is mixed when it has both. A surface point with a stray
//! return in front of it (a veil, an outlier) keeps its neighbours and stays; so does a
//! point just past a silhouette, which has the near surface in front but its own surface
//! around it.
//!
//! Only the candidate points are judged (the target stage asks about the points it would
//! otherwise call material); the cloud is read once to gather the points near their rays.

use rayon::prelude::*;

use super::FastMap;

/// Settings of [`mixed_among`] (mm, degrees).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MixedParams {
    /// The sensor in the cloud's frame (mm); it looks along +z.
    pub viewpoint: [f32; 3],
    /// How close to a point's ray another point must lie to be on the same ray (mm, at the
    /// other point): about a pixel's footprint, 1.5–2 × the scan spacing.
    pub lateral_mm: f32,
    /// Least depth difference along the ray (mm) for a point to be in front: above the range
    /// noise and a pixel's footprint, so that two points of an oblique surface a noise apart
    /// in depth are not taken for a point and its veil.
    pub min_depth_mm: f32,
    /// Largest angle (degrees) between the ray and the segment to the point in front (a
    /// surface seen at incidence θ makes 90° − θ).
    pub max_angle_deg: f32,
    /// Radius (mm) within which a point on a surface has neighbours.
    pub neighbour_radius_mm: f32,
    /// Fewer neighbours than this within `neighbour_radius_mm`: the point stands alone.
    pub min_neighbours: usize,
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn key(i: i64, j: i64) -> u64 {
    ((i as u32 as u64) << 32) | (j as u32 as u64)
}

/// For each of `candidates` (indices into `points`), whether it is a mixed pixel (see the
/// module's rule). Points at or behind the viewpoint's plane are never mixed.
///
/// # Performance
/// One parallel pass over `points` keeps those whose viewing direction falls in an angular
/// bin near a candidate's; each candidate then reads the few bins around its own. Linear in
/// the cloud, a hash lookup per point.
pub fn mixed_among(points: &[[f32; 3]], candidates: &[usize], p: &MixedParams) -> Vec<bool> {
    let reach = p.lateral_mm.max(p.neighbour_radius_mm);
    let view = |q: &[f32; 3]| -> Option<[f32; 3]> {
        let d = sub(*q, p.viewpoint);
        (d[2] > 0.0 && d[2].is_finite()).then_some(d)
    };
    let far_z = candidates.iter().filter_map(|&i| points.get(i).and_then(view)).map(|d| d[2]).fold(0f32, f32::max);
    if candidates.is_empty() || far_z <= 0.0 || reach.is_nan() || reach <= 0.0 {
        return vec![false; candidates.len()];
    }
    // Bins of viewing direction (x / z, y / z), as wide as the reach at the farthest
    // candidate; a nearer candidate reads more rings of them.
    let bin = f64::from(reach / far_z);
    let bin_of = |d: [f32; 3]| {
        let z = f64::from(d[2]);
        ((f64::from(d[0]) / z / bin).floor() as i64, (f64::from(d[1]) / z / bin).floor() as i64)
    };
    let rings_of = |d: [f32; 3]| (far_z / d[2]).ceil().clamp(1.0, 8.0) as i64;
    let mut wanted: FastMap<u64, ()> = FastMap::default();
    for &i in candidates {
        let Some(d) = points.get(i).and_then(view) else { continue };
        let ((bi, bj), r) = (bin_of(d), rings_of(d));
        for di in -r..=r {
            for dj in -r..=r {
                wanted.insert(key(bi + di, bj + dj), ());
            }
        }
    }
    let gathered: Vec<Vec<(u64, u32)>> = points
        .par_chunks(1 << 16)
        .enumerate()
        .map(|(c, chunk)| {
            chunk
                .iter()
                .enumerate()
                .filter_map(|(j, q)| {
                    let (bi, bj) = bin_of(view(q)?);
                    let k = key(bi, bj);
                    wanted.contains_key(&k).then_some((k, (c * (1 << 16) + j) as u32))
                })
                .collect()
        })
        .collect();
    let mut near: FastMap<u64, Vec<u32>> = FastMap::default();
    for (k, i) in gathered.into_iter().flatten() {
        near.entry(k).or_default().push(i);
    }
    let tan = p.max_angle_deg.to_radians().tan();
    let r2 = p.neighbour_radius_mm * p.neighbour_radius_mm;
    candidates
        .par_iter()
        .map(|&i| {
            let Some(d) = points.get(i).and_then(view) else { return false };
            let ray = {
                let l = dot(d, d).sqrt();
                [d[0] / l, d[1] / l, d[2] / l]
            };
            let ((bi, bj), r) = (bin_of(d), rings_of(d));
            let (mut front, mut neighbours) = (false, 0usize);
            for di in -r..=r {
                for dj in -r..=r {
                    let Some(list) = near.get(&key(bi + di, bj + dj)) else { continue };
                    for &j in list {
                        if j as usize == i {
                            continue;
                        }
                        let e = sub(points[j as usize], points[i]);
                        let len2 = dot(e, e);
                        if len2 <= r2 {
                            neighbours += 1;
                        }
                        let along = dot(e, ray);
                        let lateral = (len2 - along * along).max(0.0).sqrt();
                        if -along > p.min_depth_mm && lateral <= p.lateral_mm && lateral <= tan * -along {
                            front = true;
                        }
                    }
                }
            }
            front && neighbours < p.min_neighbours
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    fn params() -> MixedParams {
        MixedParams {
            viewpoint: [0.0; 3],
            lateral_mm: 0.5,
            min_depth_mm: 0.5,
            max_angle_deg: 15.0,
            neighbour_radius_mm: 0.5,
            min_neighbours: 3,
        }
    }

    /// A step seen from above: an upper face (z = 380) ending at x = 0, a lower face
    /// 20 mm farther, and a veil of mixed returns on the rays along the step's edge. Every
    /// veil point is mixed; no point of either face is, also where the veil lies in front
    /// of the lower face or an outlier stands in front of the upper one.
    #[test]
    fn a_veil_between_two_faces_is_mixed_and_the_faces_are_not() {
        let mut rng = Rng::new(3);
        let spacing = 0.25f32;
        let mut pts: Vec<[f32; 3]> = Vec::new();
        // Faces on a jittered grid at the spacing, range noise 0.02 mm along z.
        for i in -80..80 {
            for j in -80..80 {
                let (x, y) = (i as f32 * spacing, j as f32 * spacing);
                let (x, y) = (x + rng.range(-0.05, 0.05) as f32, y + rng.range(-0.05, 0.05) as f32);
                let z = if x < 0.0 { 380.0 } else { 400.0 };
                pts.push([x, y, z + 0.02 * rng.gaussian() as f32]);
            }
        }
        let faces = pts.len();
        // Veil: on the rays half a pixel past the edge (x = 0 at z = 380), between the two
        // faces.
        for j in -80..80 {
            if rng.uniform() < 0.5 {
                let y = j as f32 * spacing;
                let t = rng.range(0.1, 0.9) as f32;
                let z = 380.0 + t * 20.0;
                let dir = [0.5 * spacing / 380.0, y / 380.0, 1.0];
                pts.push([dir[0] * z, dir[1] * z, z]);
            }
        }
        let veil = pts.len() - faces;
        // An outlier 5 mm in front of the upper face.
        pts.push([-5.0 * 375.0 / 380.0, 0.0, 375.0]);
        let all: Vec<usize> = (0..pts.len()).collect();
        let mixed = mixed_among(&pts, &all, &params());
        let veil_mixed = mixed[faces..faces + veil].iter().filter(|&&m| m).count();
        assert_eq!(veil_mixed, veil, "every veil point is mixed");
        let face_mixed: Vec<usize> = (0..faces).filter(|&i| mixed[i]).collect();
        assert!(face_mixed.is_empty(), "face points called mixed: {:?}", &face_mixed[..face_mixed.len().min(5)]);
    }

    /// A face seen at 70° incidence is not a veil, nor a bump on it.
    #[test]
    fn an_oblique_face_is_not_mixed() {
        let mut rng = Rng::new(4);
        let slope = 70f32.to_radians().tan();
        let pts: Vec<[f32; 3]> = (0..40_000)
            .map(|_| {
                let (x, y) = (rng.range(-10.0, 10.0) as f32, rng.range(-20.0, 20.0) as f32);
                let bump = if x.hypot(y) < 2.0 { 0.8 } else { 0.0 };
                [x, y, 400.0 + slope * x - bump + 0.03 * rng.gaussian() as f32]
            })
            .collect();
        let all: Vec<usize> = (0..pts.len()).collect();
        let mixed = mixed_among(&pts, &all, &params());
        assert_eq!(mixed.iter().filter(|&&m| m).count(), 0);
    }
}
