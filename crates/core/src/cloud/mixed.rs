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

/// The packed key of bin (i, j), ordered as (i, j) are (each biased by 2³¹), so that the
/// bins j0..=j1 of one row i are one run of keys.
fn key(i: i64, j: i64) -> u64 {
    let biased = |v: i64| u64::from((v as i32 as u32) ^ 0x8000_0000);
    (biased(i) << 32) | biased(j)
}

/// The angular bins a point of the cloud must fall in to be gathered: the blocks of `r`
/// rings around each candidate's bin. A bitmap over the candidates' bounding box of bins
/// when that box is small (the usual case: a part's candidates span a few hundred bins per
/// axis), a hash set otherwise; either answers the same.
enum Wanted {
    /// Bits of the box `[i0, i0 + w) × [j0, j0 + h)`, row by row.
    Dense { i0: i64, j0: i64, w: i64, h: i64, bits: Vec<u64> },
    /// Packed bin keys.
    Sparse(FastMap<u64, ()>),
    /// No candidate.
    Empty,
}

/// Largest bin box held as a bitmap (bits): 2 MiB.
const DENSE_BINS: i64 = 1 << 24;

impl Wanted {
    /// The bins of the blocks `((bi, bj), r)`.
    fn around(blocks: impl Iterator<Item = ((i64, i64), i64)>) -> Self {
        Self::around_within(blocks, DENSE_BINS)
    }

    /// [`Wanted::around`], a bitmap when the box holds at most `dense_bins` bins.
    fn around_within(blocks: impl Iterator<Item = ((i64, i64), i64)>, dense_bins: i64) -> Self {
        let blocks: Vec<((i64, i64), i64)> = blocks.collect();
        let Some(i0) = blocks.iter().map(|((i, _), r)| i - r).min() else { return Self::Empty };
        let j0 = blocks.iter().map(|((_, j), r)| j - r).min().unwrap_or(0);
        let i1 = blocks.iter().map(|((i, _), r)| i + r).max().unwrap_or(i0);
        let j1 = blocks.iter().map(|((_, j), r)| j + r).max().unwrap_or(j0);
        let (w, h) = (i1 - i0 + 1, j1 - j0 + 1);
        if w.checked_mul(h).is_some_and(|n| n <= dense_bins) {
            let mut bits = vec![0u64; ((w * h) as usize).div_ceil(64)];
            for ((bi, bj), r) in blocks {
                for i in bi - r..=bi + r {
                    for j in bj - r..=bj + r {
                        let at = ((i - i0) * h + (j - j0)) as usize;
                        bits[at / 64] |= 1 << (at % 64);
                    }
                }
            }
            Self::Dense { i0, j0, w, h, bits }
        } else {
            let mut set = FastMap::default();
            for ((bi, bj), r) in blocks {
                for i in bi - r..=bi + r {
                    for j in bj - r..=bj + r {
                        set.insert(key(i, j), ());
                    }
                }
            }
            Self::Sparse(set)
        }
    }

    /// Whether bin (i, j) is wanted.
    fn contains(&self, i: i64, j: i64) -> bool {
        match self {
            Self::Dense { i0, j0, w, h, bits } => {
                let (x, y) = (i - i0, j - j0);
                if x < 0 || y < 0 || x >= *w || y >= *h {
                    return false;
                }
                let at = (x * h + y) as usize;
                bits[at / 64] & (1 << (at % 64)) != 0
            }
            Self::Sparse(set) => set.contains_key(&key(i, j)),
            Self::Empty => false,
        }
    }
}

/// For each of `candidates` (indices into `points`), whether it is a mixed pixel (see the
/// module's rule). Points at or behind the viewpoint's plane are never mixed.
///
/// # Performance
/// One parallel pass over `points` keeps those whose viewing direction falls in an angular
/// bin near a candidate's, sorted by bin; each candidate then reads the few bins around its
/// own, a row of them at a time (one binary search per row). Linear in the cloud, a bit
/// test per point (a hash lookup where the candidates spread very wide).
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
    let wanted = Wanted::around(
        candidates.iter().filter_map(|&i| points.get(i).and_then(view)).map(|d| (bin_of(d), rings_of(d))),
    );
    let gathered: Vec<Vec<(u64, u32)>> = points
        .par_chunks(1 << 16)
        .enumerate()
        .map(|(c, chunk)| {
            chunk
                .iter()
                .enumerate()
                .filter_map(|(j, q)| {
                    let (bi, bj) = bin_of(view(q)?);
                    wanted.contains(bi, bj).then_some((key(bi, bj), (c * (1 << 16) + j) as u32))
                })
                .collect()
        })
        .collect();
    // By bin, then by index: the bins of one row of a block are one run, in the cloud's
    // order within each bin.
    let mut gathered: Vec<(u64, u32)> = gathered.into_iter().flatten().collect();
    gathered.par_sort_unstable();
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
                let (lo, hi) = (key(bi + di, bj - r), key(bi + di, bj + r));
                let from = gathered.partition_point(|e| e.0 < lo);
                for &(_, j) in gathered[from..].iter().take_while(|e| e.0 <= hi) {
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

    /// The bitmap and the hash set want the same bins, negative ones and the box's edges
    /// included.
    #[test]
    fn wanted_bins_are_the_same_either_way() {
        let blocks = [((-3, 5), 1), ((7, -2), 2), ((0, 0), 1), ((-1, -1), 3)];
        let dense = Wanted::around_within(blocks.into_iter(), DENSE_BINS);
        let sparse = Wanted::around_within(blocks.into_iter(), 0);
        assert!(matches!(dense, Wanted::Dense { .. }) && matches!(sparse, Wanted::Sparse(_)));
        let mut wanted = 0;
        for i in -12..12 {
            for j in -12..12 {
                let truth = blocks.iter().any(|((bi, bj), r)| (i - bi).abs() <= *r && (j - bj).abs() <= *r);
                assert_eq!(dense.contains(i, j), truth, "bitmap, bin ({i}, {j})");
                assert_eq!(sparse.contains(i, j), truth, "hash set, bin ({i}, {j})");
                wanted += usize::from(truth);
            }
        }
        assert!(wanted > 40);
        assert!(!Wanted::around_within(std::iter::empty(), DENSE_BINS).contains(0, 0));
    }

    /// Keys order bins as (i, j) do, across zero: a row's bins are one run.
    #[test]
    fn keys_keep_the_order_of_bins() {
        let bins = [(-2i64, -3i64), (-2, 0), (-2, 4), (-1, -7), (0, -1), (0, 0), (3, 2)];
        for w in bins.windows(2) {
            assert!(key(w[0].0, w[0].1) < key(w[1].0, w[1].1), "{:?} before {:?}", w[0], w[1]);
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
