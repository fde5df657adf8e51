//! Scene-level tests of the generator.

use std::sync::OnceLock;

use super::grid::{RayGrid, TriGrid};
use super::vec3::{dot, norm, segment_from_origin_hits, sub, V3};
use super::*;
use grindvis_core::math::{to_point, Iso3};
use grindvis_core::rng::Rng;

fn part() -> &'static TriMesh {
    static PART: OnceLock<TriMesh> = OnceLock::new();
    PART.get_or_init(builtin_part)
}

fn default_scene() -> &'static Scene {
    static SCENE: OnceLock<Scene> = OnceLock::new();
    SCENE.get_or_init(|| {
        let t = std::time::Instant::now();
        let scene = generate(part(), &SceneParams::with_seed(11));
        eprintln!(
            "default scene: {} scan points, {} sample points, {:.0} ms",
            scene.scan.len(),
            scene.sample.len(),
            t.elapsed().as_secs_f64() * 1e3
        );
        scene
    })
}

fn f64p(p: &[f32; 3]) -> V3 {
    let q = to_point(p);
    [q.x, q.y, q.z]
}

#[test]
fn same_seed_same_scene_different_seed_different_pose() {
    let small = SceneParams { spacing_mm: 0.8, ..SceneParams::with_seed(3) };
    let a = generate(part(), &small);
    let b = generate(part(), &small);
    assert!(a == b);
    let c = generate(part(), &SceneParams { seed: 4, ..small });
    assert!((a.scan_from_sample.translation.vector - c.scan_from_sample.translation.vector).norm() > 1e-6);
    assert!(a.scan_from_sample.rotation.angle_to(&c.scan_from_sample.rotation) > 1e-6);
}

#[test]
fn rotation_is_bounded_and_part_is_in_front() {
    for seed in 0..20 {
        let params = SceneParams { max_rotation_deg: 30.0, ..SceneParams::with_seed(seed) };
        let mut rng = Rng::stream(seed, 1);
        let pose = super::generate::random_pose(part(), &params, &mut rng);
        assert!(pose.rotation.angle() <= 30f64.to_radians() + 1e-12);
        let c = part().bbox_center();
        let center = pose.transform_point(&nalgebra::Point3::new(c[0], c[1], c[2]));
        assert!((center.z - 400.0).abs() < 1e-9 && center.x.abs() <= 5.0 && center.y.abs() <= 5.0);
    }
}

#[test]
fn default_scene_size_kinds_and_surface_distance() {
    let scene = default_scene();
    let n = scene.scan.len();
    assert!((50_000..300_000).contains(&n), "{n}");
    assert!(scene.scan.normals.is_none());
    assert_eq!(scene.kinds.len(), n);
    assert_eq!(scene.excess_mm.len(), n);
    assert!(scene.sample.normals.is_some());
    let outliers = scene.kinds.iter().filter(|k| **k == PointKind::Outlier).count();
    assert!((outliers as f64 / n as f64 - 0.01).abs() < 0.001, "{outliers}");
    assert!(scene.kinds.iter().filter(|k| **k == PointKind::Ridge).count() > 200);

    let posed = part().transformed(&scene.scan_from_sample);
    let grid = TriGrid::new(&posed);
    let sigma5 = 5.0 * scene.params.noise_mm;
    let h = scene.ridges[0].height_mm;
    let mut back_facing = 0usize;
    for ((p, kind), e) in scene.scan.points.iter().zip(&scene.kinds).zip(&scene.excess_mm) {
        let q = f64p(p);
        let (_, face, d) = grid.closest(q).unwrap();
        match kind {
            PointKind::Part => {
                assert!(d <= sigma5, "part point {d} mm off the surface");
                // Visible points face the scanner (up to the nearest face flipping across an
                // edge under noise).
                if -dot(posed.face_normal(face as usize), q) <= 0.0 {
                    back_facing += 1;
                }
            }
            PointKind::Ridge => {
                let e = f64::from(*e);
                assert!(e > 0.0 && e <= h + 1e-9);
                assert!(d <= e + sigma5 + 0.02, "ridge point {d} mm off, excess {e}");
            }
            PointKind::Table => panic!("no table asked for"),
            PointKind::Clutter | PointKind::MixedPixel | PointKind::Multipath => panic!("no scanner model asked for"),
            PointKind::Pit => panic!("no pit asked for"),
            PointKind::Outlier => {}
        }
    }
    eprintln!("part points whose nearest face is back-facing: {back_facing}");
    assert!(back_facing as f64 <= 0.002 * n as f64, "{back_facing}");
}

#[test]
fn crest_is_height_above_base_on_the_visible_surface() {
    let scene = default_scene();
    assert_eq!(scene.ridges.len(), 1);
    let r = &scene.ridges[0];
    let spec = &scene.params.ridges[0];
    assert!((r.length_mm - spec.length_mm).abs() < 1.0, "{}", r.length_mm);
    assert_eq!((r.height_mm, r.width_mm), (spec.height_mm, spec.width_mm));
    let posed = part().transformed(&scene.scan_from_sample);
    let grid = TriGrid::new(&posed);
    assert!(r.crest.len() == r.base.len() && r.base.len() == r.normals.len());
    for i in 0..r.base.len() {
        let (b, n, c) = (r.base[i], r.normals[i], r.crest[i]);
        assert!((norm(n) - 1.0).abs() < 1e-9 && -dot(n, b) > 0.0);
        assert!((norm(sub(c, b)) - r.height_mm).abs() < 1e-9);
        assert!(dot(sub(c, b), n) > 0.0);
        assert!(grid.closest(b).unwrap().2 < 1e-9);
        if i > 0 {
            assert!(norm(sub(c, r.crest[i - 1])) <= 1.0);
        }
    }
    // The bead is on the visible, uncropped surface: raised scan points all along it.
    let raised: Vec<V3> = scene
        .scan
        .points
        .iter()
        .zip(&scene.kinds)
        .filter(|(_, k)| **k == PointKind::Ridge)
        .map(|(p, _)| f64p(p))
        .collect();
    for c in &r.crest {
        assert!(raised.iter().any(|q| norm(sub(*q, *c)) < 0.5 * r.width_mm));
    }
    // The scan sees the bead: raised points reach the crest height.
    let top = scene.excess_mm.iter().copied().fold(0.0f32, f32::max);
    assert!(f64::from(top) > 0.95 * r.height_mm);
}

#[test]
fn ray_grid_matches_brute_force_occlusion() {
    // A small box in front of a large one: the large one's front face is partly hidden.
    let mut mesh = cuboid([60.0, 40.0, 10.0]).transformed(&Iso3::translation(0.0, 0.0, 300.0));
    let front = cuboid([15.0, 15.0, 5.0]).transformed(&Iso3::translation(3.0, -2.0, 250.0));
    let offset = mesh.vertices.len() as u32;
    mesh.vertices.extend(&front.vertices);
    mesh.triangles.extend(front.triangles.iter().map(|t| t.map(|i| i + offset)));
    let rays = RayGrid::new(&mesh, 0.5 / 300.0);
    let vis = super::view::visible_samples(&mesh, &rays, 0.5, 0.0, &mut Rng::new(1));
    let brute = |p: V3| {
        (0..mesh.triangles.len()).any(|t| {
            let [a, b, c] = mesh.corners(t);
            segment_from_origin_hits(p, a, b, c)
        })
    };
    assert!(vis.iter().all(|v| -dot(v.n, v.p) > 0.0 && !brute(v.p)));
    // Some of the big box's front face is hidden, the rest is there.
    let on_back = vis.iter().filter(|v| (v.p[2] - 295.0).abs() < 1e-9).count();
    let expected = (60.0 * 40.0 - 15.0 * 15.0 * (295.0f64 / 247.5).powi(2)) / 0.25;
    assert!((on_back as f64 - expected).abs() < 0.03 * expected, "{on_back} vs {expected}");
}

#[test]
fn single_scan_sample_and_table() {
    let params = SceneParams {
        spacing_mm: 0.6,
        sample_normals: false,
        table: true,
        max_rotation_deg: 20.0,
        ..SceneParams::with_seed(5)
    };
    let scene = generate(part(), &params);
    assert!(scene.sample.normals.is_none() && !scene.sample.is_empty());
    // The sample is a single view in the mesh frame: near the surface, about half of it.
    let grid = TriGrid::new(part());
    assert!(scene.sample.points.iter().all(|p| grid.closest(f64p(p)).unwrap().2 <= 0.15));
    let full = part().area() / 0.36;
    assert!((scene.sample.len() as f64) < 0.7 * full);
    // Table points lie behind the part.
    let posed = part().transformed(&scene.scan_from_sample);
    let far = posed.vertices.iter().map(|v| v[2]).fold(f64::NEG_INFINITY, f64::max);
    let table: Vec<_> = scene.scan.points.iter().zip(&scene.kinds).filter(|(_, k)| **k == PointKind::Table).collect();
    assert!(table.len() > 10_000);
    assert!(table.iter().all(|(p, _)| f64::from(p[2]) > far - 60.0));
}

#[test]
fn stl_part_scene_with_random_ridges() {
    let bytes = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/featuretype.STL")).unwrap();
    let mesh = read_stl(&bytes).unwrap().scaled_to_longest_side(150.0);
    let mut rng = Rng::new(9);
    let params = SceneParams {
        spacing_mm: 0.5,
        ridges: (0..3).map(|_| RidgeSpec::random(&mut rng)).collect(),
        ..SceneParams::with_seed(21)
    };
    let scene = generate(&mesh, &params);
    assert_eq!(scene.ridges.len(), 3);
    for (r, spec) in scene.ridges.iter().zip(&params.ridges) {
        assert!((r.length_mm - spec.length_mm).abs() < 1.0);
    }
}

#[test]
fn degenerate_inputs_do_not_panic() {
    let empty = TriMesh::default();
    let scene = generate(&empty, &SceneParams::with_seed(1));
    assert!(scene.scan.is_empty() && scene.sample.is_empty() && scene.ridges.is_empty());
    let weird = SceneParams {
        spacing_mm: f64::NAN,
        noise_mm: -1.0,
        outlier_fraction: 2.0,
        max_rotation_deg: 1e9,
        distance_mm: -400.0,
        table: true,
        ..SceneParams::with_seed(2)
    };
    let scene = generate(&cuboid([20.0, 20.0, 20.0]), &weird);
    assert!(scene.scan.is_empty() && scene.ridges.is_empty());
    // A ridge longer than anything visible is skipped, not forced.
    let long = SceneParams {
        spacing_mm: 1.0,
        ridges: vec![RidgeSpec { length_mm: 500.0, ..RidgeSpec::default() }],
        ..SceneParams::with_seed(3)
    };
    assert!(generate(&cuboid([20.0, 20.0, 20.0]), &long).ridges.is_empty());
}

/// Headings (rad) of the crest's base polyline, relative to the first segment, in the plane of
/// a flat face (normal `n`).
fn headings(r: &Ridge) -> Vec<f64> {
    let n = r.normals[0];
    let seg: Vec<V3> = r.base.windows(2).map(|w| sub(w[1], w[0])).collect();
    let first = seg[0];
    seg.iter()
        .map(|d| {
            let c = super::vec3::cross(first, *d);
            dot(c, n).atan2(dot(first, *d))
        })
        .collect()
}

#[test]
fn bead_shapes_follow_their_course() {
    // The top face of a large plate, seen face on: every bead lies on one flat face.
    let plate = cuboid([160.0, 160.0, 10.0]);
    for shape in [BeadShape::Line, BeadShape::Arc, BeadShape::Wave, BeadShape::Spline] {
        let mut turns = Vec::new();
        for seed in 0..6 {
            let params = SceneParams {
                spacing_mm: 0.6,
                max_rotation_deg: 0.0,
                partial: false,
                ridges: vec![RidgeSpec { length_mm: 60.0, max_turn_deg: 40.0, shape, ..RidgeSpec::default() }],
                ..SceneParams::with_seed(40 + seed)
            };
            let scene = generate(&plate, &params);
            assert_eq!(scene.ridges.len(), 1, "{shape:?} {seed}");
            let h = headings(&scene.ridges[0]);
            let (lo, hi) = h.iter().fold((0.0f64, 0.0f64), |(a, b), x| (a.min(*x), b.max(*x)));
            // Sign changes of the turn rate: how often the course swings back.
            let rates: Vec<f64> = h.windows(8).map(|w| w[7] - w[0]).filter(|d| d.abs() > 1e-3).collect();
            let swings = rates.windows(2).filter(|w| w[0] * w[1] < 0.0).count();
            turns.push((hi - lo, swings));
        }
        let max_turn = turns.iter().map(|t| t.0).fold(0.0, f64::max);
        let max_swings = turns.iter().map(|t| t.1).max().unwrap_or(0);
        match shape {
            BeadShape::Line => assert!(max_turn < 0.02, "a line turns {max_turn} rad"),
            BeadShape::Arc => {
                assert!(max_turn > 0.2 && max_turn < 0.72, "arcs turn up to {max_turn} rad");
                assert_eq!(max_swings, 0, "an arc turns one way");
            }
            BeadShape::Wave => assert!(max_swings >= 2 && max_turn < 0.72, "waves: {turns:?}"),
            BeadShape::Spline => assert!(max_turn > 0.1 && max_turn < 0.72, "splines: {turns:?}"),
        }
    }
}

#[test]
fn beads_cross_fillets_and_run_beside_edges_when_asked() {
    let part = parts::procedural_part(PartFamily::Housing, 3).mesh;
    let bend = |r: &Ridge| r.normals.windows(2).map(|n| dot(n[0], n[1]).clamp(-1.0, 1.0).acos()).sum::<f64>();
    let (mut smooth, mut fillet, mut edge_gap, mut smooth_gap) = (0.0, 0.0, Vec::new(), Vec::new());
    for seed in 0..6 {
        let at = |ground| {
            let params = SceneParams {
                spacing_mm: 0.6,
                ridges: vec![RidgeSpec { length_mm: 30.0, ground, ..RidgeSpec::default() }],
                ..SceneParams::with_seed(70 + seed)
            };
            generate(&part, &params)
        };
        let (a, b, c) = (at(Ground::Smooth), at(Ground::Fillet), at(Ground::Edge));
        smooth += a.ridges.iter().map(bend).sum::<f64>();
        fillet += b.ridges.iter().map(bend).sum::<f64>();
        // Distance of the crest's middle to the nearest face turned more than 30° from the
        // bead's ground.
        let gap = |s: &Scene| {
            let r = &s.ridges[0];
            let mid = r.base[r.base.len() / 2];
            let n = r.normals[r.base.len() / 2];
            let pose = s.scan_from_sample;
            let posed = part.transformed(&pose);
            (0..posed.triangles.len())
                .filter(|&t| dot(posed.face_normal(t), n) < 30f64.to_radians().cos())
                .map(|t| {
                    let [a, b, c] = posed.corners(t);
                    norm(sub(super::vec3::closest_point_on_triangle(mid, a, b, c), mid))
                })
                .fold(f64::INFINITY, f64::min)
        };
        if !c.ridges.is_empty() {
            edge_gap.push(gap(&c));
        }
        if !a.ridges.is_empty() {
            smooth_gap.push(gap(&a));
        }
    }
    assert!(fillet > 2.0 * smooth + 0.2, "across fillets {fillet} rad of bend, on smooth ground {smooth}");
    let median = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    let (e, s) = (median(&mut edge_gap), median(&mut smooth_gap));
    assert!(e < 8.0 && 2.0 * e < s, "beside an edge the crest is {e} mm from one, on smooth ground {s} mm");
}

/// A bead 2 mm high and 2 mm wide on a plane 400 mm from the sensor: seen straight on it
/// hides nothing; seen at 60° it hides its own far flank and a strip of the plane behind it,
/// no wider than the shadow its height casts, and never its crest or near flank.
#[test]
fn a_tall_bead_seen_obliquely_hides_its_far_flank_and_the_surface_behind_it() {
    use super::grid::PointGrid;
    use super::ridge::{hidden_by, Footing, Placed};
    let (h, w) = (2.0, 2.0);
    for tilt_deg in [0.0f64, 60.0] {
        // The plane through (0, 0, 400) tilted about the y axis (the bead runs along y).
        let (c, s) = (tilt_deg.to_radians().cos(), tilt_deg.to_radians().sin());
        let n = [-s, 0.0, -c]; // towards the sensor
        let u = [c, 0.0, -s]; // across the bead, in the plane
        let on = |a: f64, y: f64, z: f64| [u[0] * a + n[0] * z, y + n[1] * z, 400.0 + u[2] * a + n[2] * z];
        let footing = Footing {
            base: (0..=40).map(|k| on(0.0, -10.0 + 0.5 * f64::from(k), 0.0)).collect(),
            normals: vec![n; 41],
        };
        let bead = Placed { footing, height: h, width: w };
        // Points across the bead at y = 0: on the plane, raised by the profile under the bead.
        let profile = |a: f64| if a.abs() < 0.5 * w { h * (std::f64::consts::PI * a / w).cos().powi(2) } else { 0.0 };
        let across: Vec<f64> = (-80..=80).map(|k| f64::from(k) * 0.05).collect();
        let pts: Vec<V3> = across.iter().map(|&a| on(a, 0.0, profile(a))).collect();
        let hidden = hidden_by(&[bead], &pts, &PointGrid::new(&pts, 1.0));
        let hidden_at: Vec<f64> = across.iter().zip(&hidden).filter(|(_, h)| **h).map(|(a, _)| *a).collect();
        if tilt_deg == 0.0 {
            assert!(hidden_at.is_empty(), "seen straight on nothing is hidden: {hidden_at:?}");
            continue;
        }
        // The far side is the one turned away from the sensor (at the origin).
        let far = -dot(u, [0.0, 0.0, -400.0]).signum();
        assert!(!hidden_at.is_empty(), "at {tilt_deg}° the far flank is hidden");
        for &a in &hidden_at {
            assert!(a * far > 0.0, "only the far side is hidden, not {a}");
            // The crest's shadow on the plane reaches h·tan(60°) past the crest.
            assert!(a.abs() <= h * 60f64.to_radians().tan() + 0.1, "hidden at {a}, beyond the shadow");
        }
        assert!(hidden_at.iter().any(|a| a.abs() > 0.5 * w), "a strip of the plane behind the bead is hidden");
        assert!(!hidden[across.iter().position(|a| a.abs() < 1e-9).unwrap()], "the crest is seen");
    }
}

#[test]
fn the_field_of_view_cuts_the_table_and_fixture_with_the_part() {
    // Without dropout patches, which land elsewhere on another set of points.
    let scanner = ScannerModel { dropouts: 0, ..ScannerModel::default() };
    let count = |partial: bool, kind: PointKind| {
        let params = SceneParams {
            spacing_mm: 0.6,
            table: true,
            partial,
            scanner: Some(scanner.clone()),
            ..SceneParams::with_seed(7)
        };
        generate(part(), &params).kinds.iter().filter(|&&k| k == kind).count()
    };
    let (whole_table, cut_table) = (count(false, PointKind::Table), count(true, PointKind::Table));
    let (whole_fixture, cut_fixture) = (count(false, PointKind::Clutter), count(true, PointKind::Clutter));
    assert!(whole_table > 10_000 && whole_fixture > 1_000, "table {whole_table}, fixture {whole_fixture}");
    // The cut removes 10–30 % of the part; the plane runs on across the table beside it.
    assert!((cut_table as f64) < 0.95 * whole_table as f64, "table {cut_table} of {whole_table}");
    // Here the cut runs through the fixture too: part of it stays in view, part goes.
    assert!(
        cut_fixture > 0 && (cut_fixture as f64) < 0.95 * whole_fixture as f64,
        "fixture {cut_fixture} of {whole_fixture}"
    );
}
