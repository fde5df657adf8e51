//! Math aliases and conversions between the `f32` cloud storage and `f64` solvers.

use nalgebra::{Isometry3, Matrix4, Point3, Vector3};

/// A rigid transform in f64, named `b_from_a` inside the code (`p_b = b_from_a * p_a`).
pub type Iso3 = Isometry3<f64>;
/// A 3-vector in f64.
pub type Vec3 = Vector3<f64>;
/// A 3-point in f64.
pub type Pt3 = Point3<f64>;

/// An `f32` triple as an f64 point.
#[inline]
pub fn to_point(p: &[f32; 3]) -> Pt3 {
    Pt3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// An `f32` triple as an f64 vector.
#[inline]
pub fn to_vec(p: &[f32; 3]) -> Vec3 {
    Vec3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]))
}

/// An f64 point back to `f32` storage.
#[inline]
pub fn to_f32(p: &Pt3) -> [f32; 3] {
    [p.x as f32, p.y as f32, p.z as f32]
}

/// Squared distance (mm²) between two `f32` points.
#[inline]
pub fn dist2(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    (a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)
}

/// Row-major 16 doubles of a homogeneous transform (the wire format).
pub fn iso_to_row_major(iso: &Iso3) -> [f64; 16] {
    let m: Matrix4<f64> = iso.to_homogeneous();
    let mut out = [0.0; 16];
    for r in 0..4 {
        for c in 0..4 {
            out[r * 4 + c] = m[(r, c)];
        }
    }
    out
}

/// Parses 16 row-major doubles into a rigid transform.
///
/// Returns `None` unless the last row is `0 0 0 1` and the rotation block is orthonormal
/// with determinant +1 within `1e-6`.
pub fn iso_from_row_major(v: &[f64]) -> Option<Iso3> {
    if v.len() != 16 || v.iter().any(|x| !x.is_finite()) {
        return None;
    }
    let m = Matrix4::from_row_slice(v);
    let last = [m[(3, 0)], m[(3, 1)], m[(3, 2)], m[(3, 3)]];
    if last[0].abs() > 1e-9 || last[1].abs() > 1e-9 || last[2].abs() > 1e-9 || (last[3] - 1.0).abs() > 1e-9 {
        return None;
    }
    let r = m.fixed_view::<3, 3>(0, 0).into_owned();
    if (r.transpose() * r - nalgebra::Matrix3::identity()).norm() > 1e-6 || (r.determinant() - 1.0).abs() > 1e-6 {
        return None;
    }
    let rot = nalgebra::UnitQuaternion::from_matrix(&r);
    let t = Vec3::new(m[(0, 3)], m[(1, 3)], m[(2, 3)]);
    Some(Iso3::from_parts(t.into(), rot))
}

/// RMS distance (mm) between `points` moved by `a` and by `b`.
pub fn rms_between(points: &[[f32; 3]], a: &Iso3, b: &Iso3) -> f64 {
    if points.is_empty() {
        return 0.0;
    }
    let s: f64 = points
        .iter()
        .map(|p| {
            let q = to_point(p);
            (a.transform_point(&q) - b.transform_point(&q)).norm_squared()
        })
        .sum();
    (s / points.len() as f64).sqrt()
}
