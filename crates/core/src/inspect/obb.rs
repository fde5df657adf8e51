//! Oriented bounding boxes: PCA, refined toward the minimum volume.
//!
//! The paper (sec. 3.6, step 1) asks for the minimum bounding box (Barequet & Har-Peled
//! 2001). A PCA box is only an approximation — on a curved bead it can be far from the
//! minimum. We start from the PCA frame and refine it by coordinate descent on the three
//! rotation angles (golden-section-like shrinking steps from 45° down to 0.05°), keeping
//! every rotation that reduces the volume; this converges to a local minimum of the
//! volume, in practice the global one for the elongated targets we box.

use nalgebra::{Matrix3, Rotation3, SymmetricEigen, Vector3};

/// An oriented box: `center + axes · (±half_extents)`. Axes are the columns of `axes`,
/// sorted so that axis 0 is the longest side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Obb {
    /// Center (mm).
    pub center: Vector3<f64>,
    /// Orthonormal axes (columns), longest first.
    pub axes: Matrix3<f64>,
    /// Half side lengths (mm), along `axes`.
    pub half_extents: Vector3<f64>,
}

impl Obb {
    /// Volume (mm³).
    pub fn volume(&self) -> f64 {
        8.0 * self.half_extents.x * self.half_extents.y * self.half_extents.z
    }
}

fn fit_in_frame(points: &[Vector3<f64>], axes: &Matrix3<f64>) -> Obb {
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    let rt = axes.transpose();
    for p in points {
        let l = rt * p;
        lo = lo.inf(&l);
        hi = hi.sup(&l);
    }
    let mid = (lo + hi) * 0.5;
    Obb { center: axes * mid, axes: *axes, half_extents: (hi - lo) * 0.5 }
}

fn volume_in(points: &[Vector3<f64>], axes: &Matrix3<f64>) -> f64 {
    let e = fit_in_frame(points, axes).half_extents;
    // a tiny floor keeps flat sets (zero thickness) ordered by area
    (e.x + 1e-9) * (e.y + 1e-9) * (e.z + 1e-9)
}

/// The PCA box of `points` (mm), or `None` when empty.
pub fn pca_obb(points: &[Vector3<f64>]) -> Option<Obb> {
    if points.is_empty() {
        return None;
    }
    let mean = points.iter().sum::<Vector3<f64>>() / points.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p - mean;
        cov += d * d.transpose();
    }
    // `sorted` orders the axes by extent, so the eigenvectors can be taken as they come.
    let axes = right_handed(SymmetricEigen::new(cov).eigenvectors, [0, 1, 2]);
    Some(sorted(fit_in_frame(points, &axes)))
}

/// The columns of `m` in `order`, the last flipped if needed to make a right-handed frame.
fn right_handed(m: Matrix3<f64>, order: [usize; 3]) -> Matrix3<f64> {
    let mut axes = Matrix3::from_columns(&order.map(|i| m.column(i).into_owned()));
    if axes.determinant() < 0.0 {
        axes.set_column(2, &(-axes.column(2)));
    }
    axes
}

/// The minimum-volume box of `points`, refined from the PCA box (see module docs).
pub fn min_volume_obb(points: &[Vector3<f64>]) -> Option<Obb> {
    let start = pca_obb(points)?;
    let mut axes = start.axes;
    let mut best = volume_in(points, &axes);
    let mut step = 45f64.to_radians();
    while step > 0.05f64.to_radians() {
        let mut improved = false;
        for k in 0..3 {
            for sign in [1.0, -1.0] {
                let axis = Vector3::ith_axis(k);
                let rot = Rotation3::from_axis_angle(&axis, sign * step);
                let cand = axes * rot.matrix();
                let v = volume_in(points, &cand);
                if v < best * (1.0 - 1e-9) {
                    best = v;
                    axes = cand;
                    improved = true;
                }
            }
        }
        if !improved {
            step *= 0.5;
        }
    }
    Some(sorted(fit_in_frame(points, &axes)))
}

/// Reorders the axes longest first (keeping a right-handed frame).
fn sorted(b: Obb) -> Obb {
    let mut idx = [0usize, 1, 2];
    idx.sort_by(|&x, &y| b.half_extents[y].total_cmp(&b.half_extents[x]));
    let axes = right_handed(b.axes, idx);
    Obb {
        center: b.center,
        axes,
        half_extents: Vector3::new(b.half_extents[idx[0]], b.half_extents[idx[1]], b.half_extents[idx[2]]),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn refined_box_is_tight_on_a_rotated_box_where_pca_is_not() {
        // Points filling a 40 × 10 × 2 box plus a few points that skew the PCA axes.
        let mut rng = Rng::new(5);
        let rot = Rotation3::from_euler_angles(0.3, -0.4, 0.9);
        let mut pts: Vec<Vector3<f64>> = (0..4000)
            .map(|_| rot * Vector3::new(rng.range(-20.0, 20.0), rng.range(-5.0, 5.0), rng.range(-1.0, 1.0)))
            .collect();
        // a dense clump in one corner tilts the covariance
        for _ in 0..1500 {
            pts.push(rot * Vector3::new(rng.range(15.0, 20.0), rng.range(3.0, 5.0), rng.range(0.5, 1.0)));
        }
        let pca = pca_obb(&pts).unwrap();
        let best = min_volume_obb(&pts).unwrap();
        let truth = 40.0 * 10.0 * 2.0;
        assert!(best.volume() <= pca.volume());
        assert!(best.volume() < truth * 1.03, "refined {} vs true {truth}", best.volume());
        assert!((best.half_extents.x - 20.0).abs() < 0.3);
        // longest axis recovered
        assert!((best.axes.column(0).dot(&(rot * Vector3::x()))).abs() > 0.999);
    }
}
