//! Closed-form weighted rigid fit (Kabsch / Umeyama without scale) in f64.

use nalgebra::{Matrix3, Rotation3, UnitQuaternion, Vector3};

use crate::math::{Iso3, Pt3};

/// The rigid transform `b_from_a` minimising Σ wᵢ ‖b_from_a · aᵢ − bᵢ‖², or `None` when
/// fewer than 3 pairs carry weight or the points are (nearly) collinear.
///
/// Reflections are excluded (det R = +1) by the usual sign correction of the smallest
/// singular vector.
pub fn rigid_fit(pairs: impl Iterator<Item = (Pt3, Pt3, f64)> + Clone) -> Option<Iso3> {
    let mut wsum = 0.0;
    let mut ca = Vector3::zeros();
    let mut cb = Vector3::zeros();
    let mut count = 0usize;
    for (a, b, w) in pairs.clone() {
        if w > 0.0 {
            wsum += w;
            ca += a.coords * w;
            cb += b.coords * w;
            count += 1;
        }
    }
    if count < 3 || wsum <= 0.0 {
        return None;
    }
    ca /= wsum;
    cb /= wsum;
    let mut h = Matrix3::zeros();
    for (a, b, w) in pairs {
        if w > 0.0 {
            h += (a.coords - ca) * (b.coords - cb).transpose() * w;
        }
    }
    let svd = h.svd(true, true);
    let (u, vt) = (svd.u?, svd.v_t?);
    let s = svd.singular_values;
    // Rank ≥ 2 needed for a unique rotation.
    let mut sorted = [s[0], s[1], s[2]];
    sorted.sort_by(|x, y| y.total_cmp(x));
    if sorted[0] <= 0.0 || sorted[1] <= 1e-9 * sorted[0] {
        return None;
    }
    let mut d = Matrix3::identity();
    if (vt.transpose() * u.transpose()).determinant() < 0.0 {
        // flip the column belonging to the smallest singular value
        let imin = (0..3).min_by(|&i, &j| s[i].total_cmp(&s[j])).unwrap_or(2);
        d[(imin, imin)] = -1.0;
    }
    let r = vt.transpose() * d * u.transpose();
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(r));
    let t = cb - rot * ca;
    Some(Iso3::from_parts(t.into(), rot))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rng::Rng;

    #[test]
    fn recovers_an_exact_transform() {
        let truth = Iso3::new(Vector3::new(12.0, -3.0, 400.0), Vector3::new(0.4, -1.2, 2.5));
        let mut rng = Rng::new(1);
        let pts: Vec<Pt3> =
            (0..50).map(|_| Pt3::new(rng.range(-50.0, 50.0), rng.range(-50.0, 50.0), rng.range(-10.0, 10.0))).collect();
        let pairs: Vec<(Pt3, Pt3, f64)> = pts.iter().map(|p| (*p, truth * p, 1.0)).collect();
        let est = rigid_fit(pairs.iter().copied()).unwrap();
        assert!((est.to_homogeneous() - truth.to_homogeneous()).norm() < 1e-9);
    }

    #[test]
    fn refuses_degenerate_input() {
        let line: Vec<(Pt3, Pt3, f64)> =
            (0..10).map(|i| (Pt3::new(f64::from(i), 0.0, 0.0), Pt3::new(f64::from(i), 0.0, 0.0), 1.0)).collect();
        assert!(rigid_fit(line.iter().copied()).is_none());
        assert!(rigid_fit(line[..2].iter().copied()).is_none());
    }
}
