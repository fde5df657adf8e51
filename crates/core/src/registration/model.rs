//! The per-workpiece sample model and the per-scan features.

use std::time::Instant;

use crate::cloud::{
    estimate_normals, voxel_downsample, voxel_downsample_dense, voxel_downsample_points, CellGrid, Neighbourhood,
    NormalParams, PointCloud,
};
use crate::features::{compute_fpfh, FeatureIndex, FeatureProjection, Fpfh, FpfhParams, PROJECTED_DIMS};

use super::{scale, RegistrationError, RegistrationParams, RegistrationTimings};
use crate::cloud::plane::Plane;
use crate::math::Iso3;
use crate::mesh::{MeshSurface, Sampling, TriMesh};
use crate::rng::Rng;

/// Scales the model was built with (mm); reported back to the user.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ModelScales {
    /// Feature-level voxel.
    pub voxel_mm: f64,
    /// Normal radius at the fine level (feature-level normals are their voxel averages).
    pub normal_radius_mm: f64,
    /// FPFH radius.
    pub feature_radius_mm: f64,
    /// Voxel of the fine level (ICP target, quality, difference).
    pub fine_voxel_mm: f64,
    /// Measured spacing of the full-resolution sample.
    pub sample_spacing_mm: f64,
    /// First ICP level's maximum correspondence distance.
    pub icp_max_distance_mm: f64,
}

/// A cloud with normals and its cell grid (kd-tree inside).
pub struct Level {
    /// Points and normals.
    pub cloud: PointCloud,
    /// Cell grid over `cloud.points`, cells of the level's voxel, with a kd-tree for queries
    /// it does not settle (ICP correspondences, quality, the difference cloud).
    pub grid: CellGrid,
}

impl Level {
    pub(crate) fn new(cloud: PointCloud, voxel_mm: f64) -> Self {
        let grid = CellGrid::with_kd_fallback(&cloud.points, voxel_mm);
        Self { cloud, grid }
    }

    /// Normals of the level (always present on model levels).
    pub fn normals(&self) -> &[[f32; 3]] {
        self.cloud.normals.as_deref().unwrap_or(&[])
    }
}

/// Everything about a qualified sample that registration needs, built once per workpiece
/// (and parameters) and reused for every scan: the feature level (voxel grid, normals,
/// FPFH, kd-trees in 3-D and in feature space) and a fine level with normals.
pub struct SampleModel {
    /// Scales used.
    pub scales: ModelScales,
    /// Feature level.
    pub feature_level: Level,
    /// FPFH per feature-level point.
    pub features: Vec<Fpfh>,
    /// kd-tree over `features`.
    pub feature_index: FeatureIndex,
    /// Principal-component projection fitted to `features`.
    pub projection: FeatureProjection,
    /// `features` projected.
    pub projected: Vec<[f32; PROJECTED_DIMS]>,
    /// Fine level (ICP target, quality, difference cloud).
    pub fine: Level,
    /// Points in the full-resolution sample.
    pub full_points: usize,
    /// Did the sample carry its own normals?
    pub had_normals: bool,
    /// The rigid motions that carry the sample (nearly) onto itself, best first; empty for
    /// most parts ([`super::congruent::self_symmetries`]).
    pub symmetries: Vec<super::SampleSymmetry>,
    /// Translations that carry a good share of the sample onto itself without being
    /// symmetries (a hole pattern's pitch); empty for most parts
    /// ([`super::congruent::self_translations`]).
    pub repeats: Vec<super::SampleSymmetry>,
    /// Half turns of the sample about its three principal axes through the median of its
    /// points in those axes: the other faces a prismatic part (a plate, a box, a
    /// housing) offers a view of one face. Tried from every chosen pose, since feature
    /// matches on flat faces cannot propose them.
    pub half_turns: Vec<Iso3>,
    /// An upper bound (mm) of the sample's diameter (its largest point-to-point distance, to
    /// within 1 %): no face of the sample is wider, so a scan plane wider than this is a
    /// support the part lies on ([`super::support`]).
    pub diameter_mm: f64,
    /// The sample's triangles when it came from a mesh ([`SampleModel::from_mesh`]): the
    /// difference cloud then measures each scan point's signed distance to them exactly.
    pub surface: Option<MeshSurface>,
    /// The sample's point pairs by feature ([`super::ppf`]): the coarse stage's vote.
    pub ppf: super::ppf::PpfTable,
}

/// Points of the scan's fine level used by ICP.
const ICP_POINTS: usize = 10_000;

/// A feature-level point with fewer than [`ISOLATED_BELOW`] others within this many voxels is
/// an outlier, not surface (a surface point has about 12, the tip of a corner 4 or more): 1 %
/// of uniform outliers in a dense realistic scan made a third of its feature level, and of
/// 95 mutual matches 1 was right where 12 of 248 were without them.
const ISOLATED_RADIUS: f64 = 2.0;

/// See [`ISOLATED_RADIUS`].
const ISOLATED_BELOW: usize = 3;

/// Directions the sample's diameter bound is taken over (the bound is within 1 % above).
const DIAMETER_DIRECTIONS: usize = 512;

/// Target voxel count of the feature level.
const FEATURE_VOXELS: usize = 6_000;

impl SampleModel {
    /// Approximate heap size in bytes (clouds, normals, kd-trees, descriptors), for cache
    /// budgets.
    pub fn approx_bytes(&self) -> usize {
        // Per point: position + normal (24 B), then the cell grid with its kd-tree.
        let level = |l: &Level| l.cloud.len() * 24 + l.grid.heap_bytes();
        level(&self.feature_level)
            + level(&self.fine)
            + self.features.len() * std::mem::size_of::<Fpfh>()
            + self.projected.len() * (std::mem::size_of::<[f32; PROJECTED_DIMS]>() + 16)
            + self.ppf.heap_bytes()
            + self.surface.as_ref().map_or(0, MeshSurface::heap_bytes)
            + 4096
    }

    /// Builds the model of `sample` (sample frame; normals used as given when present,
    /// otherwise estimated toward `params.sample_viewpoint`).
    ///
    /// # Errors
    /// Too few points, or a non-positive override scale.
    pub fn build(sample: &PointCloud, params: &RegistrationParams) -> Result<Self, RegistrationError> {
        check_scale("voxel_mm", params.voxel_mm)?;
        check_scale("normal_radius_mm", params.normal_radius_mm)?;
        check_scale("feature_radius_mm", params.feature_radius_mm)?;
        check_scale("icp_max_distance_mm", params.icp_max_distance_mm)?;
        if sample.len() < 30 {
            return Err(RegistrationError::TooFewPoints { which: "sample", got: sample.len(), need: 30 });
        }
        let spacing = scale::point_spacing(sample);
        let voxel = params.voxel_mm.unwrap_or_else(|| scale::feature_voxel(sample.len(), spacing, FEATURE_VOXELS));
        let fine_voxel = spacing.max(voxel / 5.0);
        let normal_radius = params.normal_radius_mm.unwrap_or(3.0 * fine_voxel);
        let feature_radius = params.feature_radius_mm.unwrap_or(5.0 * voxel);
        let scales = ModelScales {
            voxel_mm: voxel,
            normal_radius_mm: normal_radius,
            feature_radius_mm: feature_radius,
            fine_voxel_mm: fine_voxel,
            sample_spacing_mm: spacing,
            icp_max_distance_mm: params.icp_max_distance_mm.unwrap_or(2.0 * voxel),
        };
        let had_normals = sample.normals.is_some();

        // Normals live on the fine level: the sample's own when it has them, else PCA toward
        // its viewpoint. The feature level averages them per voxel — exactly what the scan
        // side does with its own fine-level PCA normals, so FPFH compares like with like
        // (PCA on coarse voxels blurs edges, where FPFH is most distinctive, differently on
        // a full CAD sample and on a partial scan).
        let mut fine = voxel_downsample(sample, fine_voxel);
        if !had_normals {
            let idx = CellGrid::new(&fine.points, normal_radius);
            estimate_normals(&mut fine, &idx, &normal_params(normal_radius, params.sample_viewpoint));
        }
        let downsampled = voxel_downsample(&fine, voxel).without_isolated(ISOLATED_RADIUS * voxel, ISOLATED_BELOW);
        let feature_level = Level::new(downsampled, voxel);
        let grid = CellGrid::new(&feature_level.cloud.points, feature_radius);
        let features =
            compute_fpfh(&feature_level.cloud.points, feature_level.normals(), &grid, &fpfh_params(feature_radius));
        let feature_index = FeatureIndex::new(&features);
        let projection = FeatureProjection::fit(&features);
        let projected = features.iter().map(|f| projection.project(f)).collect();
        let mut model = Self {
            projection,
            projected,
            scales,
            feature_level,
            features,
            feature_index,
            fine: Level::new(fine, fine_voxel),
            full_points: sample.len(),
            had_normals,
            symmetries: Vec::new(),
            repeats: Vec::new(),
            half_turns: Vec::new(),
            diameter_mm: 0.0,
            surface: None,
            ppf: super::ppf::PpfTable::default(),
        };
        // Over the feature level (a few thousand voxel centroids; each sample point lies
        // within a voxel diagonal of its voxel's centroid), widened by two voxel diagonals:
        // an upper bound still, at a twentieth of the cost of the fine level.
        model.diameter_mm = crate::cloud::plane::diameter_bound(&model.feature_level.cloud.points, DIAMETER_DIRECTIONS)
            + 2.0 * 3f64.sqrt() * voxel;
        model.ppf = super::ppf::PpfTable::build(
            &model.feature_level.cloud.points,
            model.feature_level.normals(),
            model.diameter_mm,
            voxel,
        );
        model.half_turns = principal_half_turns(&model.fine.cloud.points);
        model.symmetries = super::congruent::self_symmetries(&model, params);
        model.repeats = super::congruent::self_translations(&model, &model.symmetries);
        Ok(model)
    }

    /// The model of a CAD sample: `mesh` (mm, oriented outward) sampled area-uniformly with
    /// its exact face normals (creased at sharp edges), the model built from those points as
    /// by [`SampleModel::build`], and the triangles kept for the difference cloud.
    ///
    /// The sampling spacing is a sixth of the feature voxel (`voxel_mm`, or the voxel that
    /// leaves about 6 000 voxels of the mesh's area), so every fine voxel (a fifth of the
    /// feature voxel) holds points; at most [`MESH_SAMPLE_POINTS`] points. The sampling is
    /// stratified and seeded: the same mesh gives the same model.
    ///
    /// # Errors
    /// [`RegistrationError::BadParameter`] for a mesh without area (or a non-finite one) and
    /// the errors of [`SampleModel::build`].
    pub fn from_mesh(mesh: &TriMesh, params: &RegistrationParams) -> Result<Self, RegistrationError> {
        check_scale("voxel_mm", params.voxel_mm)?;
        let area = mesh.area();
        if !(area > 0.0 && area.is_finite()) {
            return Err(RegistrationError::BadParameter {
                field: "sample",
                value: area,
                reason: "a mesh sample must have a positive, finite surface area (mm²)",
            });
        }
        let voxel = params.voxel_mm.unwrap_or_else(|| (area / FEATURE_VOXELS as f64).sqrt());
        let spacing = (voxel / 7.5).max((area / MESH_SAMPLE_POINTS as f64).sqrt());
        let (points, normals) = mesh.sample(Sampling::Spacing(spacing), &mut Rng::new(MESH_SAMPLE_SEED));
        let cloud = PointCloud::with_normals(
            points.iter().map(|p| p.map(|c| c as f32)).collect(),
            normals.iter().map(|n| n.map(|c| c as f32)).collect(),
        );
        let mut params = params.clone();
        params.voxel_mm = Some(voxel);
        let mut model = Self::build(&cloud, &params)?;
        // Lists of the triangles near each fine-voxel cell the surface passes through: a scan
        // point on the surface is answered from its own cell's list. Each triangle is anchored
        // to its nearest fine point, whose normal the target stage reads.
        let fine = model.scales.fine_voxel_mm;
        let grid = &model.fine.grid;
        model.surface = MeshSurface::new(mesh).map(|s| {
            s.with_cells(fine, CELL_LIST_MARGIN * fine)
                .with_anchors(|c| grid.nearest(c).map_or(u32::MAX, |n| n.index as u32))
        });
        Ok(model)
    }
}

/// Most points [`SampleModel::from_mesh`] samples from a mesh (a larger part is sampled
/// more coarsely).
pub const MESH_SAMPLE_POINTS: usize = 2_000_000;
/// Distance (fine voxels) from the surface within which [`MeshSurface::with_cells`] answers
/// a point from its cell's list (cells one fine voxel wide); farther points (tall material)
/// ask the BVH.
const CELL_LIST_MARGIN: f64 = 0.5;
/// Seed of the stratified mesh sampling.
const MESH_SAMPLE_SEED: u64 = 0x3e54_cad0;

/// Half turns about the principal axes of `points` through their median in those axes (none
/// for fewer than 3 points).
fn principal_half_turns(points: &[[f32; 3]]) -> Vec<Iso3> {
    use nalgebra::{Matrix3, Point3, Rotation3, Unit, UnitQuaternion, Vector3};
    if points.len() < 3 {
        return Vec::new();
    }
    let n = points.len() as f64;
    let mean = points.iter().fold(Vector3::zeros(), |a, p| a + crate::math::to_vec(p)) / n;
    let cov = points.iter().fold(Matrix3::zeros(), |a, p| {
        let d = crate::math::to_vec(p) - mean;
        a + d * d.transpose()
    }) / n;
    let axes = cov.symmetric_eigen().eigenvectors;
    // The median in each axis rather than the middle of the extent: a boss or a flange on
    // one face shifts the extent, not the median of a surface that is mostly opposite faces.
    let mut local: [Vec<f64>; 3] = [Vec::new(), Vec::new(), Vec::new()];
    for p in points {
        let l = axes.transpose() * (crate::math::to_vec(p) - mean);
        for k in 0..3 {
            local[k].push(l[k]);
        }
    }
    let mid = local.map(|mut v| {
        let m = v.len() / 2;
        *v.select_nth_unstable_by(m, f64::total_cmp).1
    });
    let center = Point3::from(mean + axes * Vector3::new(mid[0], mid[1], mid[2]));
    (0..3)
        .map(|k| {
            let axis = Unit::new_normalize(axes.column(k).into_owned());
            let turn = UnitQuaternion::from_rotation_matrix(&Rotation3::from_axis_angle(&axis, std::f64::consts::PI));
            // A half turn about the line through `center`: p ↦ c + R (p − c).
            Iso3::from_parts((center.coords - turn * center.coords).into(), turn)
        })
        .collect()
}

/// Distance (mm) from a support plane within which a fine-level point is on it: one fine
/// voxel (the fine level averages the sensor noise well below that; a part 1 mm thick still
/// stands clear of its table at the usual fine voxels of 0.2–0.5 mm).
fn support_threshold(fine_voxel_mm: f64) -> f64 {
    fine_voxel_mm
}

fn check_scale(field: &'static str, v: Option<f64>) -> Result<(), RegistrationError> {
    match v {
        Some(x) if !(x.is_finite() && x > 0.0) => {
            Err(RegistrationError::BadParameter { field, value: x, reason: "must be a positive number of mm" })
        }
        _ => Ok(()),
    }
}

fn normal_params(radius: f64, viewpoint: [f64; 3]) -> NormalParams {
    NormalParams { neighbourhood: Neighbourhood::Radius { radius_mm: radius as f32, max_k: 30 }, viewpoint }
}

/// FPFH at the feature level: 5 voxels, the nearest 64 neighbours (on a voxel grid that is
/// most of the disc; 64 instead of 100 costs no registration in the scene tests and saves a
/// third of the time).
fn fpfh_params(radius: f64) -> FpfhParams {
    FpfhParams { radius_mm: radius as f32, max_neighbours: 64, ..FpfhParams::default() }
}

/// The scan's side of registration: feature level with FPFH, fine level, ICP subsample.
pub struct ScanFeatures {
    /// Measured spacing of the full-resolution scan (mm).
    pub spacing_mm: f64,
    /// Feature level (same voxel as the model).
    pub feature_level: Level,
    /// FPFH per feature-level point.
    pub features: Vec<Fpfh>,
    /// `features` in the model's projection (for matching).
    pub projected: Vec<[f32; PROJECTED_DIMS]>,
    /// Fine level (voxel of the model's fine level, or the scan spacing if coarser).
    pub fine: PointCloud,
    /// Evenly strided subset of `fine` used by the fine ICP levels (≤ 10 000 points: the
    /// pose from 10 000 point-to-plane residuals at 0.03 mm noise is good to well under a µm).
    pub icp_source: Vec<[f32; 3]>,
    /// Inlier distance (mm) for quality.
    pub inlier_distance_mm: f64,
    /// The whole fine level when a support plane was taken out of `fine`, else empty (then
    /// `fine` is the whole): see [`ScanFeatures::scene`].
    pub with_support: Vec<[f32; 3]>,
    /// The support planes found and taken out of `fine` ([`super::support`]), normals toward
    /// the viewpoint.
    pub support_planes: Vec<Plane>,
    /// Points of [`ScanFeatures::scene`] on a support plane (not in `fine`).
    pub support_points: usize,
    /// Distance (mm) from a support plane within which a point lies on it.
    pub support_tolerance_mm: f64,
    /// A plane of the scan that may be a support or a face of the part
    /// ([`super::support::Support::doubtful`]), left in `fine`.
    pub doubtful_support: Option<Plane>,
}

impl ScanFeatures {
    /// The whole fine level, support planes included: the free-space check judges poses
    /// against everything the scanner saw (a pose that hides the table is wrong).
    pub fn scene(&self) -> &[[f32; 3]] {
        if self.with_support.is_empty() {
            &self.fine.points
        } else {
            &self.with_support
        }
    }

    /// Computes the scan side for `model`, recording stage times in `timings`.
    ///
    /// # Errors
    /// [`RegistrationError::TooFewPoints`] when the scan has fewer than 30 points.
    pub fn build(
        model: &SampleModel,
        scan: &PointCloud,
        params: &RegistrationParams,
        timings: &mut RegistrationTimings,
    ) -> Result<Self, RegistrationError> {
        Self::build_taking(model, scan, params, timings, None)
    }

    /// [`ScanFeatures::build`] with `take` (scan frame, normal toward the viewpoint) taken out
    /// as a support plane besides those found: the other reading of a
    /// [`ScanFeatures::doubtful_support`].
    ///
    /// # Errors
    /// As [`ScanFeatures::build`], and when nothing but the planes is left.
    pub fn build_taking(
        model: &SampleModel,
        scan: &PointCloud,
        params: &RegistrationParams,
        timings: &mut RegistrationTimings,
        take: Option<Plane>,
    ) -> Result<Self, RegistrationError> {
        check_scale("inlier_distance_mm", params.inlier_distance_mm)?;
        if scan.len() < 30 {
            return Err(RegistrationError::TooFewPoints { which: "scan", got: scan.len(), need: 30 });
        }
        let s = model.scales;
        let t = Instant::now();
        let spacing = scale::point_spacing(scan);
        // Fine voxels are several scan spacings wide on a dense scan: a voxel with under a
        // tenth of the median count is a stray return or outlier, not surface.
        let fine_voxel = s.fine_voxel_mm.max(spacing);
        let mut fine = if fine_voxel >= 2.0 * spacing {
            voxel_downsample_dense(&scan.points, fine_voxel, 0.1)
        } else {
            voxel_downsample_points(&scan.points, fine_voxel)
        };
        // The table the part lies on: found before anything else, so its points neither
        // match features nor pull ICP, and do not dilute the fitness.
        let mut support = super::support::find_support(
            &fine.points,
            model.diameter_mm,
            params.viewpoint,
            support_threshold(fine_voxel),
            params.seed,
        );
        if let Some(plane) = take {
            let tol = support_threshold(fine_voxel);
            for (on, p) in support.on_support.iter_mut().zip(&fine.points) {
                *on |= plane.distance(p).abs() <= tol;
            }
            support.planes.push(plane);
            support.doubtful = None;
        }
        let support_points = support.count();
        let mut with_support = Vec::new();
        if support_points > 0 {
            let off: Vec<[f32; 3]> =
                fine.points.iter().zip(&support.on_support).filter(|(_, &on)| !on).map(|(p, _)| *p).collect();
            with_support = std::mem::replace(&mut fine, PointCloud::from_points(off)).points;
        }
        if fine.len() < 30 {
            return Err(RegistrationError::TooFewPoints {
                which: "scan (off the support plane)",
                got: fine.len(),
                need: 30,
            });
        }
        timings.downsample_ms = t.elapsed().as_secs_f64() * 1e3;

        let t = Instant::now();
        // A cell grid one normal radius wide answers these queries from 27 cells, several
        // times faster than the kd-tree at this radius.
        let fine_grid = CellGrid::new(&fine.points, s.normal_radius_mm);
        estimate_normals(&mut fine, &fine_grid, &normal_params(s.normal_radius_mm, params.viewpoint));
        let downsampled =
            voxel_downsample(&fine, s.voxel_mm).without_isolated(ISOLATED_RADIUS * s.voxel_mm, ISOLATED_BELOW);
        if downsampled.len() < 10 {
            return Err(RegistrationError::TooFewPoints {
                which: "scan (feature level)",
                got: downsampled.len(),
                need: 10,
            });
        }
        let feature_level = Level::new(downsampled, s.voxel_mm);
        timings.normals_ms = t.elapsed().as_secs_f64() * 1e3;

        let t = Instant::now();
        let grid = CellGrid::new(&feature_level.cloud.points, s.feature_radius_mm);
        let features = compute_fpfh(
            &feature_level.cloud.points,
            feature_level.normals(),
            &grid,
            &fpfh_params(s.feature_radius_mm),
        );
        let projected = features.iter().map(|f| model.projection.project(f)).collect();
        timings.features_ms = t.elapsed().as_secs_f64() * 1e3;

        let fine = PointCloud { normals: None, curvature: None, ..fine };
        let stride = fine.len().div_ceil(ICP_POINTS).max(1);
        let icp_source = fine.points.iter().step_by(stride).copied().collect();
        let inlier = params.inlier_distance_mm.unwrap_or(2.5 * spacing.max(s.fine_voxel_mm));
        Ok(Self {
            spacing_mm: spacing,
            feature_level,
            features,
            projected,
            fine,
            icp_source,
            inlier_distance_mm: inlier,
            with_support,
            support_planes: support.planes,
            support_points,
            support_tolerance_mm: support_threshold(fine_voxel),
            doubtful_support: support.doubtful,
        })
    }
}
