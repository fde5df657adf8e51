//! Surface normals by PCA of each point's neighbourhood, oriented toward a viewpoint.
//!
//! The normal is the eigenvector of the neighbourhood covariance with the smallest
//! eigenvalue; curvature is the surface variation λ₀ / (λ₀ + λ₁ + λ₂) (Pauly et al. 2002).
//! Orientation: flipped so that `n · (viewpoint − p) ≥ 0` — the docs/DESIGN.md convention, and
//! what makes FPFH of the scan and of the sample comparable (inconsistent signs between the
//! two clouds were one of the reasons the paper's pipeline failed in our PCL rebuild).

use nalgebra::{Matrix3, SymmetricEigen, Vector3};
use rayon::prelude::*;

use super::{NeighbourSearch, PointCloud};

/// Which neighbours a normal is fitted to.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Neighbourhood {
    /// The `k` nearest points (including the point itself).
    Knn(usize),
    /// Every point within `radius_mm`, at most `max_k` of the nearest.
    Radius {
        /// Search radius (mm).
        radius_mm: f32,
        /// Cap on the neighbours used (nearest first).
        max_k: usize,
    },
}

/// Parameters of [`estimate_normals`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormalParams {
    /// The neighbourhood to fit.
    pub neighbourhood: Neighbourhood,
    /// Point the normals face (mm, cloud frame): the scanner origin by default.
    pub viewpoint: [f64; 3],
}

impl Default for NormalParams {
    fn default() -> Self {
        Self { neighbourhood: Neighbourhood::Knn(20), viewpoint: [0.0; 3] }
    }
}

/// Estimates a unit normal and curvature for every point of `cloud`, using `index` (a
/// kd-tree or a cell grid over `cloud.points`), and stores them in the cloud.
///
/// Points with fewer than 3 neighbours get the unit vector toward the viewpoint and
/// curvature 1 (flat-unknown). Runs in parallel; the result does not depend on the thread
/// count.
pub fn estimate_normals(cloud: &mut PointCloud, index: &impl NeighbourSearch, params: &NormalParams) {
    let vp = Vector3::from(params.viewpoint);
    let pts = &cloud.points;
    let normal_of = |p: &[f32; 3], fit: Option<(Vector3<f64>, f64)>| {
        let here = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        let (n, c) = fit.unwrap_or_else(|| ((vp - here).try_normalize(1e-12).unwrap_or(Vector3::z()), 1.0));
        let n = orient_toward(n, here, vp);
        ([n.x as f32, n.y as f32, n.z as f32], c as f32)
    };
    let (normals, curvature): (Vec<[f32; 3]>, Vec<f32>) = match params.neighbourhood {
        Neighbourhood::Knn(k) => {
            pts.par_iter().map(|p| normal_of(p, fit_plane(index.knn(p, k).iter().map(|n| &pts[n.index])))).unzip()
        }
        // All the radius queries at once (the index may batch them by cell).
        Neighbourhood::Radius { radius_mm, max_k } => index
            .radius_lists(pts, radius_mm, max_k)
            .par_iter()
            .zip(pts)
            .map(|(list, p)| normal_of(p, fit_plane(list.iter().map(|&(j, _)| &pts[j as usize]))))
            .unzip(),
    };
    cloud.normals = Some(normals);
    cloud.curvature = Some(curvature);
}

/// Flips `n` so that it faces `viewpoint` from `point`.
#[inline]
pub fn orient_toward(n: Vector3<f64>, point: Vector3<f64>, viewpoint: Vector3<f64>) -> Vector3<f64> {
    if n.dot(&(viewpoint - point)) < 0.0 {
        -n
    } else {
        n
    }
}

/// Least-squares plane through the points: (unit normal, surface variation), or `None` for
/// fewer than 3 points or a degenerate (collinear) set.
pub(crate) fn fit_plane<'a>(points: impl Iterator<Item = &'a [f32; 3]> + Clone) -> Option<(Vector3<f64>, f64)> {
    let mut n = 0usize;
    let mut mean = Vector3::zeros();
    for p in points.clone() {
        mean += Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
        n += 1;
    }
    if n < 3 {
        return None;
    }
    mean /= n as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])) - mean;
        cov += d * d.transpose();
    }
    let (l_min, l_max, normal) = smallest_eigen(&cov).or_else(|| {
        let eig = SymmetricEigen::new(cov);
        let (mut i0, mut i2) = (0, 0);
        for i in 1..3 {
            if eig.eigenvalues[i] < eig.eigenvalues[i0] {
                i0 = i;
            }
            if eig.eigenvalues[i] > eig.eigenvalues[i2] {
                i2 = i;
            }
        }
        Some((eig.eigenvalues[i0], eig.eigenvalues[i2], eig.eigenvectors.column(i0).into_owned()))
    })?;
    let total = cov.trace();
    if total <= 0.0 || l_max <= 1e-12 * total.max(1e-300) {
        return None;
    }
    let normal = normal.try_normalize(1e-12)?;
    Some((normal, l_min.max(0.0) / total))
}

/// Closed-form smallest eigenpair of a symmetric 3 × 3 matrix (trigonometric solution of the
/// characteristic cubic, Smith 1961; eigenvector from the best-conditioned cross product of
/// two rows of `A − λI`): `(λ_min, λ_max, v_min)`. About ten times cheaper than an iterative
/// solver; `None` when the smallest eigenvalue is (nearly) repeated or the matrix is
/// isotropic, where the caller falls back to the iterative one.
fn smallest_eigen(a: &Matrix3<f64>) -> Option<(f64, f64, Vector3<f64>)> {
    let p1 = a[(0, 1)].powi(2) + a[(0, 2)].powi(2) + a[(1, 2)].powi(2);
    let q = a.trace() / 3.0;
    let p2 = (a[(0, 0)] - q).powi(2) + (a[(1, 1)] - q).powi(2) + (a[(2, 2)] - q).powi(2) + 2.0 * p1;
    let p = (p2 / 6.0).sqrt();
    if p.is_nan() || p <= 1e-12 * q.abs().max(1e-300) {
        return None;
    }
    let b = (a - Matrix3::identity() * q) / p;
    let r = (b.determinant() / 2.0).clamp(-1.0, 1.0);
    let phi = r.acos() / 3.0;
    let l_max = q + 2.0 * p * phi.cos();
    let l_min = q + 2.0 * p * (phi + 2.0 * std::f64::consts::FRAC_PI_3).cos();
    let l_mid = 3.0 * q - l_max - l_min;
    // a (nearly) repeated smallest eigenvalue has no unique eigenvector
    if l_mid - l_min < 1e-9 * (l_max - l_min).max(1e-300) {
        return None;
    }
    let m = a - Matrix3::identity() * l_min;
    let (r0, r1, r2) = (m.row(0).transpose(), m.row(1).transpose(), m.row(2).transpose());
    let candidates = [r0.cross(&r1), r0.cross(&r2), r1.cross(&r2)];
    let best = candidates.iter().max_by(|x, y| x.norm_squared().total_cmp(&y.norm_squared()))?;
    (best.norm_squared() > 0.0).then_some((l_min, l_max, *best))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::cloud::{CellGrid, KdIndex};
    use crate::rng::Rng;

    #[test]
    fn closed_form_eigenpair_matches_the_iterative_solver() {
        let mut rng = Rng::new(8);
        for _ in 0..2000 {
            let m = Matrix3::from_fn(|_, _| rng.range(-3.0, 3.0));
            let a = m * m.transpose() + Matrix3::from_diagonal(&Vector3::new(rng.uniform(), 0.0, 0.0));
            let Some((l, _, v)) = smallest_eigen(&a) else { continue };
            let eig = SymmetricEigen::new(a);
            let lmin = eig.eigenvalues.min();
            assert!((l - lmin).abs() < 1e-8 * a.norm().max(1.0), "{l} vs {lmin}");
            let v = v.normalize();
            assert!((a * v - v * l).norm() < 1e-6 * a.norm().max(1.0));
        }
    }

    #[test]
    fn plane_normal_is_exact_and_faces_the_viewpoint() {
        // A tilted plane z = 0.3x - 0.2y + 400, viewed from the origin.
        let mut rng = Rng::new(3);
        let pts: Vec<[f32; 3]> = (0..2000)
            .map(|_| {
                let x = rng.range(-20.0, 20.0);
                let y = rng.range(-20.0, 20.0);
                [x as f32, y as f32, (0.3 * x - 0.2 * y + 400.0) as f32]
            })
            .collect();
        let mut cloud = PointCloud::from_points(pts);
        let idx = KdIndex::new(&cloud.points);
        estimate_normals(&mut cloud, &idx, &NormalParams::default());
        let truth = Vector3::new(0.3, -0.2, -1.0).normalize(); // faces -z, toward the origin
        for (n, c) in cloud.normals.unwrap().iter().zip(cloud.curvature.unwrap()) {
            let n = Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
            assert!(n.dot(&truth) > 0.99999, "{n:?}");
            assert!(c < 1e-6);
        }
    }

    #[test]
    fn radius_neighbourhood_on_a_sphere() {
        let mut rng = Rng::new(4);
        let pts: Vec<[f32; 3]> = (0..5000)
            .map(|_| {
                let u = rng.unit_vector();
                [(u[0] * 50.0) as f32, (u[1] * 50.0) as f32, (u[2] * 50.0) as f32]
            })
            .collect();
        let mut cloud = PointCloud::from_points(pts);
        let idx = KdIndex::new(&cloud.points);
        let params =
            NormalParams { neighbourhood: Neighbourhood::Radius { radius_mm: 6.0, max_k: 64 }, viewpoint: [0.0; 3] };
        let mut by_grid = cloud.clone();
        estimate_normals(&mut cloud, &idx, &params);
        // The cell grid finds the same neighbourhoods, so the same normals.
        let grid = CellGrid::new(&by_grid.points, 6.0);
        estimate_normals(&mut by_grid, &grid, &params);
        for (a, b) in cloud.normals.as_ref().unwrap().iter().zip(by_grid.normals.as_ref().unwrap()) {
            assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-5), "{a:?} vs {b:?}");
        }
        for (p, n) in cloud.points.iter().zip(cloud.normals.unwrap()) {
            let radial = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])).normalize();
            let n = Vector3::new(f64::from(n[0]), f64::from(n[1]), f64::from(n[2]));
            // Viewpoint at the center: normals point inward.
            assert!(n.dot(&-radial) > 0.99, "{}", n.dot(&-radial));
        }
    }

    #[test]
    fn degenerate_neighbourhoods_fall_back_to_the_view_direction() {
        let mut cloud = PointCloud::from_points(vec![[0.0, 0.0, 10.0], [1.0, 0.0, 10.0]]);
        let idx = KdIndex::new(&cloud.points);
        estimate_normals(&mut cloud, &idx, &NormalParams::default());
        assert_eq!(cloud.normals.unwrap()[0], [0.0, 0.0, -1.0]);
    }
}
