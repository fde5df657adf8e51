//! Scene parameters and ground truth; [`generate`](super::generate) builds them.

use crate::scanner::ScannerModel;
use grindvis_core::cloud::PointCloud;
use grindvis_core::math::Iso3;
use grindvis_core::rng::Rng;

/// The course of a bead's crest over the surface, as a heading (the direction of travel in
/// the surface, measured about the normal) along its length.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum BeadShape {
    /// Straight: no turn.
    Line,
    /// A circular arc: constant turn, up to [`RidgeSpec::max_turn_deg`] in all.
    Arc,
    /// A weave: the heading swings sinusoidally by up to ±`max_turn_deg / 2`, 15–35 mm
    /// per period.
    Wave,
    /// A smooth free curve: the heading is a cubic (Catmull–Rom) spline through random knots
    /// every 12–20 mm, each within ±`max_turn_deg / 2`.
    Spline,
}

/// Where on the part a bead is put.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Ground {
    /// On the smoothest well-seen ground (a bead on a face).
    Smooth,
    /// Preferably across curved ground: over a fillet or a rounded edge.
    Fillet,
    /// Preferably beside a sharp edge of the part (2–3 mm from it), as fillet welds run.
    Edge,
}

/// Size and shape of one ridge (weld bead) to put on the scan.
#[derive(Debug, Clone, PartialEq)]
pub struct RidgeSpec {
    /// Crest height above the surface (mm; realistic 0.3–3).
    pub height_mm: f64,
    /// Footprint width (mm; realistic 1–4).
    pub width_mm: f64,
    /// Crest length along the surface (mm; realistic 20–80). The rounded ends add
    /// `width / 2` at each end of the footprint.
    pub length_mm: f64,
    /// Largest total change of direction along the crest (degrees): how far an arc bends,
    /// twice the swing of a wave or a spline.
    pub max_turn_deg: f64,
    /// The course of the crest.
    pub shape: BeadShape,
    /// Where the bead is put.
    pub ground: Ground,
}

impl Default for RidgeSpec {
    /// 1.5 mm high, 3 mm wide, 50 mm long, an arc of up to 20° on smooth ground.
    fn default() -> Self {
        Self {
            height_mm: 1.5,
            width_mm: 3.0,
            length_mm: 50.0,
            max_turn_deg: 20.0,
            shape: BeadShape::Arc,
            ground: Ground::Smooth,
        }
    }
}

impl RidgeSpec {
    /// A ridge with height, width and length uniform in the realistic ranges of docs/DESIGN.md
    /// (0.3–3 mm, 1–4 mm, 20–80 mm), any of the four shapes with up to 40° of turn, on smooth
    /// ground (70 %), across a fillet (15 %) or beside an edge (15 %).
    pub fn random(rng: &mut Rng) -> Self {
        let height_mm = rng.range(0.3, 3.0);
        let width_mm = rng.range(1.0, 4.0);
        let length_mm = rng.range(20.0, 80.0);
        let shape = [BeadShape::Line, BeadShape::Arc, BeadShape::Wave, BeadShape::Spline][rng.below(4)];
        let ground = match rng.below(20) {
            0..=13 => Ground::Smooth,
            14..=16 => Ground::Fillet,
            _ => Ground::Edge,
        };
        Self { height_mm, width_mm, length_mm, max_turn_deg: 40.0, shape, ground }
    }
}

/// Size of one pit (a dent: material missing), which a detector must never take for a target.
#[derive(Debug, Clone, PartialEq)]
pub struct PitSpec {
    /// Depth below the surface at the center (mm; realistic 0.3–2).
    pub depth_mm: f64,
    /// Diameter of the dent (mm; realistic 2–8).
    pub diameter_mm: f64,
}

impl PitSpec {
    /// A random pit in the realistic ranges.
    pub fn random(rng: &mut Rng) -> Self {
        Self { depth_mm: rng.range(0.3, 2.0), diameter_mm: rng.range(2.0, 8.0) }
    }
}

/// Everything that shapes a synthetic scene. `Default` is a realistic scene.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneParams {
    /// Seed of every random choice: the same mesh and parameters give the same scene.
    pub seed: u64,
    /// Surface point spacing of the scan and of the sample (mm): each is sampled
    /// independently with one point per `spacing²` of surface (`1 / √density`, what
    /// `registration::point_spacing` measures). Default 0.4; clamped to ≥ 0.05.
    pub spacing_mm: f64,
    /// Standard deviation of the scan's Gaussian range noise, along the viewing ray (mm).
    /// Default 0.03.
    pub noise_mm: f64,
    /// Fraction of the final scan that is outliers, uniform in the view's bounding box grown
    /// by 10 mm. Default 0.01; clamped to 0–0.5.
    pub outlier_fraction: f64,
    /// Ridges to raise on the visible surface. Default: one [`RidgeSpec::default`].
    pub ridges: Vec<RidgeSpec>,
    /// Pits to sink into the visible surface, away from the ridges. Default none.
    pub pits: Vec<PitSpec>,
    /// Largest rotation of the part (degrees): random axis, angle uniform in
    /// `[0, max_rotation_deg]`. Default 180; clamped to 0–180.
    pub max_rotation_deg: f64,
    /// Distance of the part's bounding-box center in front of the scanner, along +z (mm).
    /// Default 400.
    pub distance_mm: f64,
    /// Largest random offset of the part center off the optical axis, in x and y (mm).
    /// Default 5.
    pub lateral_offset_mm: f64,
    /// Largest angle between a surface normal and the viewing ray for the scanner to see
    /// the point (degrees). Default 85.
    pub max_incidence_deg: f64,
    /// Add a table plane just behind the part (where the part does not hide it).
    /// Default false.
    pub table: bool,
    /// `true` (default): the sample is the whole mesh surface with its exact outward normals,
    /// like a CAD-derived sample. `false`: the sample is a single simulated scan of the
    /// defect-free part (no normals, its own noise, no outliers, no crop) taken with the part
    /// at `distance_mm` in the mesh's own orientation (identity rotation), expressed in the
    /// mesh frame — use a small `max_rotation_deg` for the test scan to overlap it.
    pub sample_normals: bool,
    /// `true` (default): crop away a random 10–30% of the visible part (a half-space through
    /// the line of sight); the same field of view cuts the table and the fixture beside it.
    pub partial: bool,
    /// The sensor: `None` (default) is ideal (isotropic `noise_mm` along the ray, shuffled
    /// points); `Some` applies a realistic [`ScannerModel`] (range- and incidence-dependent
    /// noise, mixed pixels, dropout, organized order, a fixture beside the part) and its
    /// noise replaces `noise_mm`.
    pub scanner: Option<ScannerModel>,
}

impl Default for SceneParams {
    fn default() -> Self {
        Self {
            seed: 0,
            spacing_mm: 0.4,
            noise_mm: 0.03,
            outlier_fraction: 0.01,
            ridges: vec![RidgeSpec::default()],
            pits: Vec::new(),
            max_rotation_deg: 180.0,
            distance_mm: 400.0,
            lateral_offset_mm: 5.0,
            max_incidence_deg: 85.0,
            table: false,
            sample_normals: true,
            partial: true,
            scanner: None,
        }
    }
}

impl SceneParams {
    /// The default scene with another seed.
    pub fn with_seed(seed: u64) -> Self {
        Self { seed, ..Self::default() }
    }

    /// Conditions of a cell's day, drawn from `seed`: 0–3 beads of any course (see
    /// [`RidgeSpec::random`]), 1–2 pits in a third of the scenes, a table in a third, range
    /// noise 0.02–0.05 mm, a random pose. Two thirds are measured with the realistic
    /// [`ScannerModel`] (0–3 dropout patches, a fixture beside the part in half of them,
    /// row/column order in half), the rest with the ideal scanner and 0–3 % outliers;
    /// `realistic` forces one or the other.
    pub fn random(seed: u64, realistic: Option<bool>) -> Self {
        let mut rng = Rng::new(seed ^ 0x5eed);
        let ridges = (0..rng.below(4)).map(|_| RidgeSpec::random(&mut rng)).collect();
        let realistic = realistic.unwrap_or(rng.below(3) != 0);
        let sp = SceneParams {
            seed,
            noise_mm: rng.range(0.02, 0.05),
            outlier_fraction: if realistic { 0.0 } else { rng.range(0.0, 0.03) },
            table: rng.below(3) == 0,
            ridges,
            ..SceneParams::default()
        };
        let model = ScannerModel {
            dropouts: rng.below(4),
            fixture: rng.below(2) == 0,
            organized: rng.below(2) == 0,
            ..ScannerModel::default()
        };
        let pits = if rng.below(3) == 0 {
            (0..1 + rng.below(2)).map(|_| PitSpec::random(&mut rng)).collect()
        } else {
            Vec::new()
        };
        SceneParams { scanner: realistic.then_some(model), pits, ..sp }
    }

    /// The parameters with non-finite or out-of-range values replaced or clamped (see each
    /// field).
    pub(crate) fn sanitized(&self) -> Self {
        let finite = |x: f64, d: f64| if x.is_finite() { x } else { d };
        Self {
            spacing_mm: finite(self.spacing_mm, 0.4).max(0.05),
            noise_mm: finite(self.noise_mm, 0.0).max(0.0),
            outlier_fraction: finite(self.outlier_fraction, 0.0).clamp(0.0, 0.5),
            max_rotation_deg: finite(self.max_rotation_deg, 0.0).clamp(0.0, 180.0),
            distance_mm: finite(self.distance_mm, 400.0),
            lateral_offset_mm: finite(self.lateral_offset_mm, 0.0).abs(),
            max_incidence_deg: finite(self.max_incidence_deg, 85.0).clamp(0.0, 89.9),
            ..self.clone()
        }
    }
}

/// Ground truth of one ridge, in the scanner frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Ridge {
    /// Crest polyline on top of the bead (mm), samples ≤ 1 mm apart (0.5 mm along the base).
    pub crest: Vec<[f64; 3]>,
    /// Surface points under the crest (mm): `crest[i] = base[i] + normals[i] · height_mm`.
    pub base: Vec<[f64; 3]>,
    /// Unit outward surface normals at `base`; they face the scanner.
    pub normals: Vec<[f64; 3]>,
    /// Crest height above the surface (mm).
    pub height_mm: f64,
    /// Footprint width (mm).
    pub width_mm: f64,
    /// Length of the base polyline (mm); the footprint extends `width_mm / 2` past each end
    /// with a rounded cap.
    pub length_mm: f64,
}

/// What a scan point is, for scoring detectors against the truth.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum PointKind {
    /// On the part surface (off the ridges).
    Part,
    /// Raised by a ridge (its excess is in [`Scene::excess_mm`]).
    Ridge,
    /// On the table plane.
    Table,
    /// A uniform outlier.
    Outlier,
    /// On the fixture block beside the part ([`ScannerModel::fixture`]).
    Clutter,
    /// Sunk by a pit (its negative excess is in [`Scene::excess_mm`]).
    Pit,
    /// A mixed pixel at a silhouette: between the near surface and the background.
    MixedPixel,
    /// A multipath echo behind a concave corner: a few millimetres behind the surface.
    Multipath,
}

/// A generated scene with its ground truth.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// The qualified sample, in the sample (= mesh) frame (mm).
    pub sample: PointCloud,
    /// The test scan in the scanner frame (mm), no normals, points in random order.
    pub scan: PointCloud,
    /// The true pose: maps sample (mesh) coordinates into the scanner frame.
    pub scan_from_sample: Iso3,
    /// Ground truth of the ridges that were placed (one per [`SceneParams::ridges`] entry
    /// unless no visible placement was found for it).
    pub ridges: Vec<Ridge>,
    /// What each scan point is (same order as `scan.points`).
    pub kinds: Vec<PointKind>,
    /// Height of each scan point above the defect-free surface before noise (mm): the
    /// ridge displacement, 0 elsewhere.
    pub excess_mm: Vec<f32>,
    /// The parameters the scene was made with.
    pub params: SceneParams,
}

/// Distance (mm) from `p` to the polyline through `line`, and the index of the vertex
/// nearest the closest point (for looking up per-vertex truth such as [`Ridge::normals`]).
/// `(∞, 0)` for an empty line. For scoring detected paths against [`Ridge::crest`].
pub fn distance_to_polyline(p: &nalgebra::Vector3<f64>, line: &[nalgebra::Vector3<f64>]) -> (f64, usize) {
    let mut best = (f64::INFINITY, 0);
    for (k, a) in line.iter().enumerate() {
        let d = (a - p).norm();
        if d < best.0 {
            best = (d, k);
        }
        if let Some(b) = line.get(k + 1) {
            let t = ((p - a).dot(&(b - a)) / (b - a).norm_squared().max(1e-12)).clamp(0.0, 1.0);
            let d = (a + (b - a) * t - p).norm();
            if d < best.0 {
                best = (d, if t < 0.5 { k } else { k + 1 });
            }
        }
    }
    best
}
