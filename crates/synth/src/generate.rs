//! [`generate`]: the scan simulation, ridge placement, noise, table and outliers.

use nalgebra::{Translation3, Unit, UnitQuaternion, Vector3};

use super::grid::{PointGrid, RayGrid, TriGrid};
use super::ridge::{self, Footing, Placed};
use super::scanner;
use super::scene::{Ground, PointKind, Ridge, Scene, SceneParams};
use super::vec3::{axpy, dist2, dot, norm, sub, V3};
use super::view::{self, ViewPoint};
use grindvis_core::cloud::PointCloud;
use grindvis_core::math::Iso3;
use grindvis_core::mesh::Sampling;
use grindvis_core::mesh::TriMesh;
use grindvis_core::rng::Rng;

/// Independent random streams, so changing one feature does not reshuffle the others.
mod stream {
    pub const POSE: u64 = 1;
    pub const SAMPLE: u64 = 2;
    pub const SCAN: u64 = 3;
    pub const CROP: u64 = 4;
    pub const RIDGES: u64 = 5;
    pub const NOISE: u64 = 6;
    pub const TABLE: u64 = 7;
    pub const OUTLIERS: u64 = 8;
    pub const SHUFFLE: u64 = 9;
    pub const FIXTURE: u64 = 10;
    pub const DROPOUT: u64 = 11;
    pub const MIXED: u64 = 12;
    pub const PITS: u64 = 13;
    pub const MULTIPATH: u64 = 14;
}

/// Generates a scene of `mesh` (mm, oriented outward, as from [`super::read_stl`] or
/// [`super::builtin_part`]). Deterministic in `params` (including `seed`), whatever the
/// thread count.
///
/// Scan: pose the mesh; sample its front-facing triangles at `spacing_mm`; keep what the
/// scanner sees (incidence, exact occlusion by ray casting through an image grid — O(1) per
/// point instead of the approximate z-buffer a point splat would give); crop (partial view);
/// raise the ridges; add range noise, the table and outliers; shuffle.
pub fn generate(mesh: &TriMesh, params: &SceneParams) -> Scene {
    let p = params.sanitized();
    let min_cos = p.max_incidence_deg.to_radians().cos();
    let scan_from_sample = random_pose(mesh, &p, &mut Rng::stream(p.seed, stream::POSE));
    // The sample is independent of the scan: build it on the other core.
    let (sample, (points, kinds, excess_mm, placed)) =
        rayon::join(|| make_sample(mesh, &p, min_cos), || make_scan(mesh, &p, &scan_from_sample, min_cos));
    let ridges = placed
        .into_iter()
        .map(|r| {
            let crest = r.footing.base.iter().zip(&r.footing.normals).map(|(b, n)| axpy(*b, *n, r.height)).collect();
            let length = r.footing.base.windows(2).map(|w| norm(sub(w[1], w[0]))).sum();
            Ridge {
                crest,
                base: r.footing.base,
                normals: r.footing.normals,
                height_mm: r.height,
                width_mm: r.width,
                length_mm: length,
            }
        })
        .collect();
    Scene {
        sample,
        scan: PointCloud::from_points(points.iter().map(|q| q.map(|x| x as f32)).collect()),
        scan_from_sample,
        ridges,
        kinds,
        excess_mm,
        params: params.clone(),
    }
}

/// The scan in the scanner frame (points in random order, or in the sensor's row/column
/// order with a [`ScannerModel`]), their kinds and excess heights, and the placed ridges.
fn make_scan(
    mesh: &TriMesh,
    p: &SceneParams,
    scan_from_sample: &Iso3,
    min_cos: f64,
) -> (Vec<V3>, Vec<PointKind>, Vec<f32>, Vec<Placed>) {
    let s = p.spacing_mm;
    let part = mesh.transformed(scan_from_sample);
    let scanner = p.scanner.as_ref();
    // The fixture is seen and occludes like the part, but carries no ridge.
    let fixture = match scanner {
        Some(m) if m.fixture => scanner::fixture_block(&part, &mut Rng::stream(p.seed, stream::FIXTURE)),
        _ => TriMesh::default(),
    };
    let part_triangles = part.triangles.len() as u32;
    let posed = if fixture.triangles.is_empty() { part.clone() } else { part.merged(&fixture) };
    let rays = ray_grid(&posed, s);
    let seen = view::visible_samples(&posed, &rays, s, min_cos, &mut Rng::stream(p.seed, stream::SCAN));
    let (mut vis, mut clutter): (Vec<ViewPoint>, Vec<ViewPoint>) = seen.into_iter().partition(|v| v.t < part_triangles);
    // The field of view cuts the part, and the fixture and table beside it, alike.
    let mut kept = None;
    if p.partial {
        let mut rng = Rng::stream(p.seed, stream::CROP);
        let fraction = rng.range(0.1, 0.3);
        kept = view::crop(&mut vis, fraction, &mut rng);
    }
    let in_view = |q: V3| kept.is_none_or(|k| k.keeps(q));
    clutter.retain(|v| in_view(v.p));

    let mut rng = Rng::stream(p.seed, stream::RIDGES);
    let (placed, (vis, excess)) = if p.ridges.is_empty() || vis.is_empty() {
        let n = vis.len();
        (Vec::new(), (vis, vec![0.0; n]))
    } else {
        let pts: Vec<V3> = vis.iter().map(|v| v.p).collect();
        let grid = PointGrid::new(&pts, 2.0 * s.max(0.5));
        let placed = place_ridges(&part, &vis, &pts, &grid, p, min_cos, &mut rng);
        let raised = ridge::raise(&vis, &placed, &grid, s, &mut rng);
        (placed, raised)
    };
    let mut kinds: Vec<PointKind> =
        excess.iter().map(|&e| if e > 0.0 { PointKind::Ridge } else { PointKind::Part }).collect();
    let mut excess: Vec<f32> = excess.iter().map(|&e| e as f32).collect();
    let mut surface = vis;
    sink_pits(&mut surface, &mut kinds, &mut excess, &placed, p, &mut Rng::stream(p.seed, stream::PITS));
    // What the beads hide from the sensor (their own far flanks, the surface behind them).
    if !placed.is_empty() {
        let pts: Vec<V3> = surface.iter().map(|v| v.p).collect();
        let grid = PointGrid::new(&pts, 2.0 * s.max(0.5));
        let keep: Vec<bool> = ridge::hidden_by(&placed, &pts, &grid).iter().map(|h| !h).collect();
        retain_by(&mut surface, &keep);
        retain_by(&mut kinds, &keep);
        retain_by(&mut excess, &keep);
    }
    surface.extend_from_slice(&clutter);
    kinds.extend(clutter.iter().map(|_| PointKind::Clutter));
    excess.extend(clutter.iter().map(|_| 0.0));

    // Dropout before noise: a specular spot removes the surface, whatever its height.
    if let Some(m) = scanner {
        let pts: Vec<V3> = surface.iter().map(|v| v.p).collect();
        let keep = scanner::dropout(&pts, m.dropouts, m.dropout_radius_mm, &mut Rng::stream(p.seed, stream::DROPOUT));
        retain_by(&mut surface, &keep);
        retain_by(&mut kinds, &keep);
        retain_by(&mut excess, &keep);
    }

    let mut rng = Rng::stream(p.seed, stream::NOISE);
    let sigma = |v: &ViewPoint| scanner.map_or(p.noise_mm, |m| m.range_sigma(v.p, v.n));
    let mut points: Vec<V3> = surface.iter().map(|v| view::range_noise(v.p, sigma(v), &mut rng)).collect();
    let mut table_plane = None;
    if p.table {
        let (table, plane) = view::table_points(&posed, &rays, s, &mut Rng::stream(p.seed, stream::TABLE));
        table_plane = plane;
        for t in table.into_iter().filter(|&t| in_view(t)) {
            let sd = match (scanner, plane) {
                (Some(m), Some(pl)) => m.range_sigma(t, pl.n),
                _ => p.noise_mm,
            };
            points.push(view::range_noise(t, sd, &mut rng));
            kinds.push(PointKind::Table);
            excess.push(0.0);
        }
    }
    if let Some(m) = scanner {
        let pixel = s / p.distance_mm.max(1.0);
        let near: Vec<V3> = surface.iter().map(|v| v.p).collect();
        let background = |dir: V3, r: f64, rng: &mut Rng| {
            table_plane.and_then(|t| t.range_along(dir)).unwrap_or_else(|| r + rng.range(5.0, 40.0))
        };
        let mut mrng = Rng::stream(p.seed, stream::MIXED);
        for q in scanner::mixed_pixels(&near, &rays, pixel, m.mixed_pixel_fraction, &background, &mut mrng) {
            points.push(q);
            kinds.push(PointKind::MixedPixel);
            excess.push(0.0);
        }
        let normals: Vec<V3> = surface.iter().map(|v| v.n).collect();
        let grid = PointGrid::new(&near, 4.0);
        let echoes = scanner::multipath(
            &near,
            &normals,
            &grid,
            m.multipath_fraction,
            &mut Rng::stream(p.seed, stream::MULTIPATH),
        );
        for q in echoes {
            points.push(q);
            kinds.push(PointKind::Multipath);
            excess.push(0.0);
        }
    }
    add_outliers(&mut points, &mut kinds, &mut excess, p.outlier_fraction, p.seed);
    match scanner {
        Some(m) if m.organized => {
            let order = scanner::organize(&points, s / p.distance_mm.max(1.0));
            points = order.iter().map(|&i| points[i]).collect();
            kinds = order.iter().map(|&i| kinds[i]).collect();
            excess = order.iter().map(|&i| excess[i]).collect();
        }
        _ => shuffle(&mut points, &mut kinds, &mut excess, &mut Rng::stream(p.seed, stream::SHUFFLE)),
    }

    (points, kinds, excess, placed)
}

/// Sinks each requested pit into the visible part surface: centered on a random part point
/// at least a pit diameter (plus half a bead width) from every ridge, the points within its
/// radius moved inward along their normal by `depth · cos²(π t / 2)`, `t` the distance from
/// the center over the radius. Excess heights are negative there.
fn sink_pits(
    vis: &mut [ViewPoint],
    kinds: &mut [PointKind],
    excess: &mut [f32],
    ridges: &[Placed],
    p: &SceneParams,
    rng: &mut Rng,
) {
    if p.pits.is_empty() || vis.is_empty() {
        return;
    }
    let pts: Vec<V3> = vis.iter().map(|v| v.p).collect();
    let grid = PointGrid::new(&pts, 2.0 * p.spacing_mm.max(0.5));
    let mut centers: Vec<(V3, f64)> = Vec::new();
    for pit in &p.pits {
        let (depth, radius) = (pit.depth_mm.abs(), 0.5 * pit.diameter_mm.abs().max(0.1));
        // A center clear of the ridges and of earlier pits (32 tries, else no pit).
        let clear = |c: V3| {
            ridges.iter().all(|r| {
                let keep_off = 2.0 * radius + 0.5 * r.width;
                r.footing.base.iter().all(|b| dist2(*b, c) > keep_off * keep_off)
            }) && centers.iter().all(|(o, r)| dist2(*o, c) > (2.0 * (radius + r)).powi(2))
        };
        let Some(center) =
            (0..32).map(|_| rng.below(vis.len())).find(|&i| kinds[i] == PointKind::Part && clear(pts[i]))
        else {
            continue;
        };
        let c = pts[center];
        centers.push((c, radius));
        grid.for_each_within(&pts, c, radius, |i, d2| {
            if kinds[i] != PointKind::Part {
                return;
            }
            let t = d2.sqrt() / radius;
            let h = depth * (0.5 * std::f64::consts::PI * t).cos().powi(2);
            vis[i].p = axpy(vis[i].p, vis[i].n, -h);
            kinds[i] = PointKind::Pit;
            excess[i] = -h as f32;
        });
    }
}

/// Keeps the items whose `keep` flag is set.
fn retain_by<T>(items: &mut Vec<T>, keep: &[bool]) {
    let mut k = keep.iter();
    items.retain(|_| k.next().copied().unwrap_or(true));
}

/// Random rotation (axis uniform on the sphere, angle uniform up to the maximum) about the
/// mesh's bounding-box center, which lands at `(±offset, ±offset, distance)`.
pub(super) fn random_pose(mesh: &TriMesh, p: &SceneParams, rng: &mut Rng) -> Iso3 {
    let axis = rng.unit_vector();
    let angle = rng.uniform() * p.max_rotation_deg.to_radians();
    let rot = UnitQuaternion::from_axis_angle(&Unit::new_normalize(Vector3::from(axis)), angle);
    let target = Vector3::new(
        rng.range(-1.0, 1.0) * p.lateral_offset_mm,
        rng.range(-1.0, 1.0) * p.lateral_offset_mm,
        p.distance_mm,
    );
    let c = Vector3::from(mesh.bbox_center());
    Iso3::from_parts(Translation3::from(target - rot * c), rot)
}

/// Image grid for the occlusion rays: cells of about the spacing (or the typical triangle
/// size) at the part's distance.
fn ray_grid(posed: &TriMesh, spacing: f64) -> RayGrid<'_> {
    let dist = norm(posed.bbox_center()).max(1.0);
    let typical = (posed.area() / posed.triangles.len().max(1) as f64).sqrt();
    RayGrid::new(posed, 2.0 * spacing.max(typical) / dist)
}

fn make_sample(mesh: &TriMesh, p: &SceneParams, min_cos: f64) -> PointCloud {
    let mut rng = Rng::stream(p.seed, stream::SAMPLE);
    if p.sample_normals {
        let (pts, normals) = mesh.sample(Sampling::Spacing(p.spacing_mm), &mut rng);
        let f = |v: &[f64; 3]| v.map(|x| x as f32);
        return PointCloud::with_normals(pts.iter().map(f).collect(), normals.iter().map(f).collect());
    }
    // A single scan of the defect-free part in its own orientation at the nominal distance.
    let c = mesh.bbox_center();
    let shift = [-c[0], -c[1], p.distance_mm - c[2]];
    let posed = mesh.transformed(&Iso3::translation(shift[0], shift[1], shift[2]));
    let rays = ray_grid(&posed, p.spacing_mm);
    let vis = view::visible_samples(&posed, &rays, p.spacing_mm, min_cos, &mut rng);
    let points = vis
        .iter()
        .map(|v| {
            let q = sub(view::range_noise(v.p, p.noise_mm, &mut rng), shift);
            q.map(|x| x as f32)
        })
        .collect();
    PointCloud::from_points(points)
}

/// Places each requested ridge: 32 random candidates (center on a visible point, random
/// tangent direction and bend), footprints at least 2 mm clear of the ridges placed before,
/// keeping the traceable one with the best visible support
/// (center line and both footprint edges covered by scan points — so away from the crop
/// edge and the silhouette — clear of earlier ridges), less a penalty for sharp bends of
/// the ground under it.
fn place_ridges(
    posed: &TriMesh,
    vis: &[ViewPoint],
    pts: &[V3],
    grid: &PointGrid,
    p: &SceneParams,
    min_cos: f64,
    rng: &mut Rng,
) -> Vec<Placed> {
    // The crest stays on the visible surface: index only the front-facing triangles.
    let tri_grid = TriGrid::with_filter(posed, |t| {
        let [a, _, _] = posed.corners(t);
        -dot(posed.face_normal(t), a) > 0.0
    });
    let radius = (1.5 * p.spacing_mm).max(0.6);
    let mut taken: Vec<(Footing, f64)> = Vec::new();
    let mut placed = Vec::new();
    for spec in &p.ridges {
        let (h, w) = (spec.height_mm.abs(), spec.width_mm.abs().max(1e-3));
        let length = spec.length_mm.abs().max(2.0 * ridge::STEP);
        let mut best: Option<(f64, Footing)> = None;
        for _ in 0..32 {
            let v = vis[rng.below(vis.len())];
            let (e1, e2) = view::tangent_basis(v.n);
            let phi = rng.range(0.0, std::f64::consts::TAU);
            let dir = axpy(e1.map(|x| x * phi.cos()), e2, phi.sin());
            let walk = ridge::Walk {
                length,
                heading: ridge::Heading::random(spec.shape, length, spec.max_turn_deg.abs().to_radians(), rng),
                height: h,
                min_cos,
                max_bend_per_step_deg: if spec.ground == Ground::Fillet { 25.0 } else { 12.0 },
            };
            let Some(f) = ridge::trace(&tri_grid, posed, v.p, v.n, dir, &walk) else {
                continue;
            };
            // Beads never overlap: footprints at least 2 mm apart (one target per bead).
            let clear = taken.iter().all(|(g, hw)| {
                let keep_out = (hw + 0.5 * w + 2.0).powi(2);
                f.base.iter().all(|b| g.base.iter().all(|q| dist2(*q, *b) > keep_out))
            });
            if !clear {
                continue;
            }
            // On smooth ground a bead over a tight fillet is kept only if nothing smoother is
            // as well supported; across a fillet the bend is sought; beside an edge, the
            // share of its length that runs within 2–3 mm of one.
            let max_bend = f.normals.windows(2).map(|n| dot(n[0], n[1]).clamp(-1.0, 1.0).acos()).fold(0.0, f64::max);
            let support = ridge::support(&f, w, pts, grid, radius, &taken);
            let score = match spec.ground {
                Ground::Smooth => support - 0.5 * max_bend,
                Ground::Fillet => support + 2.0 * f.normals.windows(2).map(|n| 1.0 - dot(n[0], n[1])).sum::<f64>(),
                Ground::Edge => support - 0.5 * max_bend + ridge::near_edge(&f, w, posed, &tri_grid),
            };
            if best.as_ref().is_none_or(|b| score > b.0) {
                best = Some((score, f));
            }
        }
        if let Some((_, f)) = best {
            taken.push((f.clone(), 0.5 * w));
            placed.push(Placed { footing: f, height: h, width: w });
        }
    }
    placed
}

fn add_outliers(points: &mut Vec<V3>, kinds: &mut Vec<PointKind>, excess: &mut Vec<f32>, fraction: f64, seed: u64) {
    if points.is_empty() || fraction <= 0.0 {
        return;
    }
    let (mut lo, mut hi) = ([f64::INFINITY; 3], [f64::NEG_INFINITY; 3]);
    for q in points.iter() {
        for k in 0..3 {
            lo[k] = lo[k].min(q[k] - 10.0);
            hi[k] = hi[k].max(q[k] + 10.0);
        }
    }
    let n = (points.len() as f64 * fraction / (1.0 - fraction)).round() as usize;
    let mut rng = Rng::stream(seed, stream::OUTLIERS);
    for _ in 0..n {
        points.push([0, 1, 2].map(|k| rng.range(lo[k], hi[k])));
        kinds.push(PointKind::Outlier);
        excess.push(0.0);
    }
}

fn shuffle(points: &mut [V3], kinds: &mut [PointKind], excess: &mut [f32], rng: &mut Rng) {
    for i in (1..points.len()).rev() {
        let j = rng.below(i + 1);
        points.swap(i, j);
        kinds.swap(i, j);
        excess.swap(i, j);
    }
}
