//! Organized captures: the sensor's row × column grid kept beside the points, so that the
//! neighbours of a point are its pixels' neighbours — no search needed.
//!
//! - [`PixelGrid`]: which pixel each point came from (holes are pixels without a point).
//! - [`grid_normals`]: normals from the tangents between neighbouring pixels.
//! - [`mixed_pixels`]: the returns between a near and a far surface along rays that graze a
//!   silhouette (the "veil" a depth discontinuity leaves), found from the angle between the
//!   viewing ray and the segments to the neighbouring pixels.

use rayon::prelude::*;

/// The pixel of every point of an organized capture, row-major (`row · width + column`).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct PixelGrid {
    /// Columns of the sensor image.
    pub width: u32,
    /// Rows of the sensor image.
    pub height: u32,
    /// One pixel index per point, each below `width · height`.
    pub pixel: Vec<u32>,
}

/// Most pixels per point a grid may have: a camera view with a small part in it is a tenth
/// full; beyond this the grid's tables (a byte and a `u32` per pixel) dwarf the cloud.
pub const MAX_PIXELS_PER_POINT: u64 = 64;

/// Marks a pixel without a point in [`PixelGrid::lookup`].
const HOLE: u32 = u32::MAX;

impl PixelGrid {
    /// A grid of `width × height` pixels; `None` when a pixel index is out of range, two
    /// points share a pixel, the image has more pixels than a `u32` counts, or it is so
    /// sparse ([`MAX_PIXELS_PER_POINT`]) that its per-pixel tables would cost far more
    /// memory than the points (such a file is read as a plain list of points).
    pub fn new(width: u32, height: u32, pixel: Vec<u32>) -> Option<Self> {
        let n = u64::from(width) * u64::from(height);
        let sparse = n > (MAX_PIXELS_PER_POINT * pixel.len() as u64).max(1 << 20);
        if n == 0 || n >= u64::from(HOLE) || sparse {
            return None;
        }
        // Every pixel inside the image and none twice; a bit per pixel (2 MB for a 16M-pixel
        // image) stays in cache.
        let mut seen = vec![0u64; (n as usize).div_ceil(64)];
        for &p in &pixel {
            let (word, bit) = (p as usize / 64, 1u64 << (p % 64));
            if u64::from(p) >= n || seen[word] & bit != 0 {
                return None;
            }
            seen[word] |= bit;
        }
        Some(Self { width, height, pixel })
    }

    /// Point index per pixel (`u32::MAX` for a hole).
    fn lookup(&self) -> Vec<u32> {
        let mut at = vec![HOLE; self.width as usize * self.height as usize];
        for (i, &p) in self.pixel.iter().enumerate() {
            at[p as usize] = i as u32;
        }
        at
    }

    /// Keeps the pixels of the points with `keep[i]` (the points are filtered alike).
    pub fn retain(&mut self, keep: &[bool]) {
        let mut k = keep.iter();
        self.pixel.retain(|_| k.next().copied().unwrap_or(false));
    }
}

fn sub(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn cross(a: [f32; 3], b: [f32; 3]) -> [f32; 3] {
    [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]
}

fn dot(a: [f32; 3], b: [f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

fn norm(a: [f32; 3]) -> f32 {
    dot(a, a).sqrt()
}

/// Normals of an organized capture from its grid: the cross product of the row and column
/// tangents, each the difference of the neighbours `step` pixels to either side (the nearest
/// pair that exists, down to one pixel, then one-sided), oriented toward `viewpoint` (the
/// sensor, mm). A point without a neighbour in a row or a column gets the zero vector.
///
/// Linear in the pixels and parallel over rows; with `step` 2 on a smooth surface it agrees
/// with a PCA normal over a few-pixel radius to about a degree at the paper's noise.
pub fn grid_normals(points: &[[f32; 3]], grid: &PixelGrid, viewpoint: [f32; 3], step: u32) -> Vec<[f32; 3]> {
    let at = grid.lookup();
    let (w, h) = (grid.width as i64, grid.height as i64);
    let get = |r: i64, c: i64| -> Option<[f32; 3]> {
        if r < 0 || c < 0 || r >= h || c >= w {
            return None;
        }
        let i = at[(r * w + c) as usize];
        (i != HOLE).then(|| points[i as usize])
    };
    // The tangent along (dr, dc) at (r, c): a central difference at the widest step both
    // sides have, else a one-sided one.
    let tangent = |r: i64, c: i64, dr: i64, dc: i64, p: [f32; 3]| -> Option<[f32; 3]> {
        for s in (1..=step.max(1) as i64).rev() {
            if let (Some(a), Some(b)) = (get(r + dr * s, c + dc * s), get(r - dr * s, c - dc * s)) {
                return Some(sub(a, b));
            }
        }
        get(r + dr, c + dc).map(|a| sub(a, p)).or_else(|| get(r - dr, c - dc).map(|b| sub(p, b)))
    };
    grid.pixel
        .par_iter()
        .zip(points.par_iter())
        .map(|(&px, &p)| {
            let (r, c) = (i64::from(px) / w, i64::from(px) % w);
            let (Some(tc), Some(tr)) = (tangent(r, c, 0, 1, p), tangent(r, c, 1, 0, p)) else {
                return [0.0; 3];
            };
            let n = cross(tc, tr);
            let len = norm(n);
            if len.is_nan() || len <= 0.0 {
                return [0.0; 3];
            }
            let s = if dot(n, sub(viewpoint, p)) < 0.0 { -1.0 / len } else { 1.0 / len };
            [n[0] * s, n[1] * s, n[2] * s]
        })
        .collect()
}

/// Mixed pixels of an organized capture: a point whose two neighbours along its row, or its
/// two neighbours along its column, both lie within `max_angle_deg` of its viewing ray from
/// `viewpoint` (mm). Such a point sits on a segment running along the ray between a near
/// and a far surface — a return mixed from both at a silhouette — or on a surface seen so
/// obliquely that its range is noise. The true edge pixels of either surface have one
/// neighbour on their own surface and stay.
pub fn mixed_pixels(points: &[[f32; 3]], grid: &PixelGrid, viewpoint: [f32; 3], max_angle_deg: f32) -> Vec<bool> {
    let at = grid.lookup();
    let (w, h) = (grid.width as i64, grid.height as i64);
    let sin_max = max_angle_deg.to_radians().sin();
    let get = |r: i64, c: i64| -> Option<[f32; 3]> {
        if r < 0 || c < 0 || r >= h || c >= w {
            return None;
        }
        let i = at[(r * w + c) as usize];
        (i != HOLE).then(|| points[i as usize])
    };
    grid.pixel
        .par_iter()
        .zip(points.par_iter())
        .map(|(&px, &p)| {
            let (r, c) = (i64::from(px) / w, i64::from(px) % w);
            let ray = sub(p, viewpoint);
            let rl = norm(ray);
            if rl.is_nan() || rl <= 0.0 {
                return false;
            }
            // Along the ray: |ray × e| small against |ray| |e|.
            let steep = |q: Option<[f32; 3]>| {
                q.is_some_and(|q| {
                    let e = sub(q, p);
                    let el = norm(e);
                    el > 0.0 && norm(cross(ray, e)) < sin_max * rl * el
                })
            };
            (steep(get(r, c - 1)) && steep(get(r, c + 1))) || (steep(get(r - 1, c)) && steep(get(r + 1, c)))
        })
        .collect()
}

/// What [`clean`] removes from an organized capture.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CleanParams {
    /// Mixed pixels: both neighbours along a row or a column within this angle (degrees) of
    /// the viewing ray. 0 turns the test off.
    pub mixed_pixel_angle_deg: f32,
    /// Points whose confidence (intensity, SNR; 0–1) is below this. 0 turns it off.
    pub min_confidence: f32,
    /// The sensor, in the cloud's frame (mm).
    pub viewpoint: [f32; 3],
}

/// What [`clean`] removed.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Cleaned {
    /// Points below the confidence threshold.
    pub low_confidence: usize,
    /// Mixed pixels.
    pub mixed: usize,
}

/// Drops the low-confidence points (when `confidence` has one value per point), then, for an
/// organized capture (`grid`), the mixed pixels of what remains; the grid loses the same
/// pixels. Normals and curvature, if the cloud has them, follow the points.
pub fn clean(
    cloud: &mut super::PointCloud,
    mut grid: Option<&mut PixelGrid>,
    confidence: Option<&[f32]>,
    p: &CleanParams,
) -> Cleaned {
    let mut out = Cleaned::default();
    if let Some(conf) = confidence.filter(|c| c.len() == cloud.points.len() && p.min_confidence > 0.0) {
        let keep: Vec<bool> = conf.iter().map(|&c| c >= p.min_confidence).collect();
        out.low_confidence = keep.iter().filter(|&&k| !k).count();
        if out.low_confidence > 0 {
            retain(cloud, grid.as_deref_mut(), &keep);
        }
    }
    if let Some(g) = grid.filter(|_| p.mixed_pixel_angle_deg > 0.0) {
        let mixed = mixed_pixels(&cloud.points, g, p.viewpoint, p.mixed_pixel_angle_deg);
        out.mixed = mixed.iter().filter(|&&m| m).count();
        if out.mixed > 0 {
            let keep: Vec<bool> = mixed.iter().map(|&m| !m).collect();
            retain(cloud, Some(g), &keep);
        }
    }
    out
}

/// Keeps the points (normals, curvature, pixels) with `keep[i]`, in place.
fn retain(cloud: &mut super::PointCloud, grid: Option<&mut PixelGrid>, keep: &[bool]) {
    fn keep_in<T>(v: &mut Vec<T>, keep: &[bool]) {
        let mut k = keep.iter();
        v.retain(|_| k.next().copied().unwrap_or(false));
    }
    keep_in(&mut cloud.points, keep);
    if let Some(n) = cloud.normals.as_mut() {
        keep_in(n, keep);
    }
    if let Some(c) = cloud.curvature.as_mut() {
        keep_in(c, keep);
    }
    if let Some(g) = grid {
        g.retain(keep);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A `w × h` pinhole capture (2.5 mrad pitch: 1 mm at 400 mm) of the surface `depth(u, v)`.
    fn capture(w: u32, h: u32, depth: impl Fn(f32, f32) -> Option<f32>) -> (Vec<[f32; 3]>, PixelGrid) {
        let (mut pts, mut pix) = (Vec::new(), Vec::new());
        for r in 0..h {
            for c in 0..w {
                let u = (c as f32 - w as f32 / 2.0) * 0.0025;
                let v = (r as f32 - h as f32 / 2.0) * 0.0025;
                if let Some(d) = depth(u, v) {
                    pts.push([u * d, v * d, d]);
                    pix.push(r * w + c);
                }
            }
        }
        (pts, PixelGrid::new(w, h, pix).expect("grid"))
    }

    #[test]
    fn clean_drops_low_confidence_with_or_without_a_grid_and_keeps_the_grid_in_step() {
        let (pts, grid) = capture(4, 3, |_, _| Some(400.0));
        let conf: Vec<f32> = (0..12).map(|i| if i % 3 == 0 { 0.1 } else { 0.9 }).collect();
        let p = CleanParams { mixed_pixel_angle_deg: 15.0, min_confidence: 0.5, viewpoint: [0.0; 3] };
        let mut cloud = crate::cloud::PointCloud::from_points(pts.clone());
        let mut g = grid.clone();
        let out = clean(&mut cloud, Some(&mut g), Some(&conf), &p);
        assert_eq!(out, Cleaned { low_confidence: 4, mixed: 0 });
        assert_eq!(g.pixel, vec![1, 2, 4, 5, 7, 8, 10, 11]);
        assert_eq!(cloud.points[0], pts[1]);
        let mut plain = crate::cloud::PointCloud::from_points(pts);
        assert_eq!(clean(&mut plain, None, Some(&conf), &p), out);
        assert_eq!(plain, cloud);
    }

    #[test]
    fn grids_are_validated() {
        assert!(PixelGrid::new(2, 2, vec![0, 3]).is_some());
        assert!(PixelGrid::new(2, 2, vec![0, 4]).is_none(), "out of range");
        assert!(PixelGrid::new(2, 2, vec![1, 1]).is_none(), "two points on one pixel");
        assert!(PixelGrid::new(0, 2, vec![]).is_none());
        // Two points in a 60 000 × 60 000 image would need 3.6 GB of tables: no grid.
        assert!(PixelGrid::new(60_000, 60_000, vec![0, 1]).is_none(), "too sparse");
        assert!(PixelGrid::new(1024, 1024, vec![0, 1]).is_some(), "a small image may be sparse");
    }

    #[test]
    fn grid_normals_of_a_tilted_plane_are_exact_and_face_the_sensor() {
        // z = 400 + 0.3 x: normal ∝ (−0.3, 0, 1) toward the sensor at the origin is (0.3, 0, −1).
        let (pts, grid) = capture(40, 30, |u, _| Some(400.0 / (1.0 - 0.3 * u)));
        let n = grid_normals(&pts, &grid, [0.0; 3], 2);
        let want = {
            let l = (0.09f32 + 1.0).sqrt();
            [0.3 / l, 0.0, -1.0 / l]
        };
        for v in &n {
            assert!(dot(*v, want) > 0.99999, "{v:?}");
        }
    }

    #[test]
    fn a_veil_between_two_surfaces_is_mixed_and_the_edges_stay() {
        // A foreground plane at 400 mm for u < 0, a background at 420 mm beyond; the two
        // columns between them return mixed ranges along their rays.
        let w = 40u32;
        let edge = |u: f32| ((u / 0.0025) + w as f32 / 2.0).round() as i32 - w as i32 / 2;
        let (pts, grid) = capture(w, 20, |u, _| match edge(u) {
            k if k < 0 => Some(400.0),
            0 => Some(407.0),
            1 => Some(414.0),
            _ => Some(420.0),
        });
        let mixed = mixed_pixels(&pts, &grid, [0.0; 3], 15.0);
        for (i, (&m, &px)) in mixed.iter().zip(&grid.pixel).enumerate() {
            let c = (px % w) as i32 - w as i32 / 2;
            assert_eq!(m, c == 0 || c == 1, "point {i} at column offset {c}");
        }
        // A plane facing the sensor has no mixed pixel.
        let (flat, g) = capture(30, 30, |_, _| Some(400.0));
        assert!(!mixed_pixels(&flat, &g, [0.0; 3], 15.0).iter().any(|&m| m));
    }
}
