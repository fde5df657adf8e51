//! CAD mesh samples: the model sampled from the triangles with their exact normals, the
//! deviation measured against the triangles, every mesh format giving the same answer, a
//! mesh in metres scaled into mm, and broken meshes refused with the triangle named.

use grindvis_core::inspect::{detect, DetectParams, DetectResult};
use grindvis_core::math::{rms_between, Iso3};
use grindvis_core::mesh::TriMesh;
use grindvis_core::registration::SampleModel;
use grindvis_io::mesh::{write_stl, MeshError};
use grindvis_io::{read_sample_bytes, Sample, SampleError, SampleLimits};
use grindvis_synth::{
    boss_box, distance_to_polyline, generate, procedural_part, PartFamily, PointKind, RidgeSpec, Scene, SceneParams,
};
use nalgebra::{Point3, Vector3};

const LIMITS: SampleLimits = SampleLimits { max_points: 5_000_000, max_triangles: 2_000_000 };

/// The box with a cylindrical boss (exactly symmetric under a half turn about z) and a
/// scan of it with one bead, Gaussian range noise and no outliers.
fn part_and_scene(seed: u64) -> (TriMesh, Scene) {
    let mesh = boss_box(false).mesh;
    let ridge = RidgeSpec { height_mm: 1.0, width_mm: 3.0, length_mm: 40.0, ..RidgeSpec::default() };
    let scene =
        generate(&mesh, &SceneParams { ridges: vec![ridge], outlier_fraction: 0.0, ..SceneParams::with_seed(seed) });
    (mesh, scene)
}

fn binary_stl(mesh: &TriMesh) -> Vec<u8> {
    let mut out = Vec::new();
    write_stl(&mut out, mesh).unwrap();
    out
}

/// The mesh's vertices rounded to f32 (what binary STL stores), so that every text format
/// written from it parses to the very same numbers.
fn f32_mesh(mesh: &TriMesh) -> TriMesh {
    TriMesh {
        vertices: mesh.vertices.iter().map(|v| v.map(|c| f64::from(c as f32))).collect(),
        triangles: mesh.triangles.clone(),
    }
}

fn ascii_stl(mesh: &TriMesh) -> Vec<u8> {
    let mut s = String::from("solid part\n");
    for t in 0..mesh.triangles.len() {
        let n = mesh.face_normal(t);
        s += &format!("facet normal {} {} {}\n outer loop\n", n[0], n[1], n[2]);
        for v in mesh.corners(t) {
            s += &format!("  vertex {} {} {}\n", v[0], v[1], v[2]);
        }
        s += " endloop\nendfacet\n";
    }
    s += "endsolid part\n";
    s.into_bytes()
}

fn obj(mesh: &TriMesh) -> Vec<u8> {
    let mut s = String::from("# part\no part\n");
    for v in &mesh.vertices {
        s += &format!("v {} {} {}\n", v[0], v[1], v[2]);
    }
    for t in &mesh.triangles {
        s += &format!("f {} {} {}\n", t[0] + 1, t[1] + 1, t[2] + 1);
    }
    s.into_bytes()
}

fn ply(mesh: &TriMesh) -> Vec<u8> {
    let mut s = format!(
        "ply\nformat ascii 1.0\nelement vertex {}\nproperty float x\nproperty float y\nproperty float z\n\
         element face {}\nproperty list uchar int vertex_indices\nend_header\n",
        mesh.vertices.len(),
        mesh.triangles.len()
    );
    for v in &mesh.vertices {
        s += &format!("{} {} {}\n", v[0] as f32, v[1] as f32, v[2] as f32);
    }
    for t in &mesh.triangles {
        s += &format!("3 {} {} {}\n", t[0], t[1], t[2]);
    }
    s.into_bytes()
}

fn mesh_of(bytes: &[u8]) -> TriMesh {
    match read_sample_bytes(bytes, None, LIMITS).unwrap() {
        Sample::Mesh(m, repairs) => {
            assert!(repairs.is_clean(), "{repairs}");
            m
        }
        Sample::Cloud(c) => panic!("a mesh read as a cloud of {} points", c.len()),
    }
}

fn run(mesh: &TriMesh, scene: &Scene) -> (SampleModel, DetectResult) {
    let params = DetectParams::default();
    let model = SampleModel::from_mesh(mesh, &params.registration).unwrap();
    let r = detect(&model, &scene.scan, &params).unwrap_or_else(|e| panic!("seed {}: {e}", scene.params.seed));
    (model, r)
}

/// RMS (mm) over the mesh's vertices of the estimated pose against the truth, the better of
/// the truth and the truth composed with the part's half turn about z.
fn pose_rms(mesh: &TriMesh, est: &Iso3, truth: &Iso3) -> f64 {
    let half = Iso3::rotation(Vector3::new(0.0, 0.0, std::f64::consts::PI));
    [*truth, truth * half]
        .iter()
        .map(|t| {
            let s: f64 =
                mesh.vertices.iter().map(|v| (est * Point3::from(*v) - t * Point3::from(*v)).norm_squared()).sum();
            (s / mesh.vertices.len() as f64).sqrt()
        })
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn a_mesh_sample_measures_every_point_against_its_triangles() {
    for seed in [3, 4] {
        let (mesh, scene) = part_and_scene(seed);
        let (model, r) = run(&mesh, &scene);
        assert!(model.surface.is_some() && model.had_normals);
        let rms = pose_rms(&mesh, &r.registration.scan_from_sample, &scene.scan_from_sample);
        assert!(rms <= 0.02, "seed {seed}: pose {rms:.4} mm RMS over the part");
        // One target, its path on the crest.
        assert_eq!(r.targets.len(), 1, "seed {seed}: {} targets", r.targets.len());
        let crest: Vec<Vector3<f64>> = scene.ridges[0].crest.iter().map(|p| Vector3::from(*p)).collect();
        let off: Vec<f64> = r.targets[0].path.iter().map(|p| distance_to_polyline(&p.position, &crest).0).collect();
        let mean = off.iter().sum::<f64>() / off.len() as f64;
        assert!(mean <= 0.2, "seed {seed}: path {mean:.3} mm off the crest on average");
        // Away from the bead, a scan point's deviation is its range noise projected on the
        // normal (the exact distance to the triangles is never more than the displacement):
        // within 3σ but for the Gaussian tail, and never a false difference.
        let sigma = scene.params.noise_mm as f32;
        let (mut away, mut judged, mut beyond3, mut worst) = (0usize, 0usize, 0usize, 0f32);
        for (i, p) in scene.scan.points.iter().enumerate() {
            let q = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            if scene.kinds[i] != PointKind::Part || distance_to_polyline(&q, &crest).0 < 6.0 {
                continue;
            }
            away += 1;
            let d = r.height_mm[i];
            if d.is_nan() {
                continue; // beyond the sample's edge or on a face turned away: not judged
            }
            judged += 1;
            beyond3 += usize::from(d.abs() > 3.0 * sigma);
            worst = worst.max(d.abs());
        }
        eprintln!("seed {seed}: {judged} of {away} part points away from the bead judged");
        assert!(judged as f64 >= 0.95 * away as f64, "seed {seed}: only {judged} of {away} part points judged");
        let share = beyond3 as f64 / judged as f64;
        assert!(share <= 0.004, "seed {seed}: {share:.4} of {judged} part points beyond 3σ");
        assert!(worst <= 5.0 * sigma, "seed {seed}: a part point deviates {worst:.3} mm (σ {sigma})");
        eprintln!("seed {seed}: pose {rms:.4} mm, path mean {mean:.3} mm, {share:.4} beyond 3σ, worst {worst:.3} mm");
    }
}

/// Points on the triangles themselves (not the model's samples) lie at distance 0 from the
/// mesh: exactly so against the triangles, where a tangent plane at the nearest sample point
/// is off by the curvature (r²/2R on the 2 mm fillets and the boss).
#[test]
fn deviation_is_exact_against_the_triangles_where_tangent_planes_are_not() {
    use grindvis_core::inspect::{difference, DifferenceParams, PointClass};
    use grindvis_core::mesh::Sampling;
    let mesh = boss_box(false).mesh;
    let mut model = SampleModel::from_mesh(&mesh, &DetectParams::default().registration).unwrap();
    let (points, _) = mesh.sample(Sampling::Count(30_000), &mut grindvis_core::rng::Rng::new(11));
    let scan: Vec<[f32; 3]> = points.iter().map(|p| p.map(|c| c as f32)).collect();
    let params = DifferenceParams {
        threshold_mm: 0.1,
        support_margin_mm: 1.5,
        max_height_mm: 10.0,
        viewpoint: [0.0, 0.0, 400.0],
        min_facing_cos: -1.0,
        support_plane: None,
        support_tolerance_mm: 0.0,
    };
    let worst = |model: &SampleModel| {
        let d = difference(model, &scan, &Iso3::identity(), &params);
        assert!(d.class.iter().all(|c| *c != PointClass::Outside));
        d.height_mm.iter().fold(0f32, |m, h| m.max(h.abs()))
    };
    let exact = worst(&model);
    model.surface = None;
    let planes = worst(&model);
    assert!(exact <= 2e-4, "{exact} mm against the triangles");
    assert!(planes >= 20.0 * exact.max(1e-4), "tangent planes {planes} mm, triangles {exact} mm");
    eprintln!("largest deviation of on-surface points: triangles {exact:.2e} mm, tangent planes {planes:.2e} mm");
}

#[test]
fn every_mesh_format_gives_the_same_answer() {
    let (mesh, scene) = part_and_scene(5);
    let mesh = f32_mesh(&mesh);
    // Binary STL stores each triangle's corners: read back, its vertices come in soup order.
    let reference = mesh_of(&binary_stl(&mesh));
    let (_, want) = run(&reference, &scene);
    for (name, bytes) in [("ASCII STL", ascii_stl(&reference)), ("OBJ", obj(&reference)), ("PLY", ply(&reference))] {
        let m = mesh_of(&bytes);
        assert_eq!(m, reference, "{name}: a different mesh");
        let (_, got) = run(&m, &scene);
        assert_eq!(got.registration.scan_from_sample, want.registration.scan_from_sample, "{name}");
        assert_eq!(got.targets.len(), want.targets.len(), "{name}");
        assert_eq!(got.height_mm.len(), want.height_mm.len());
    }
}

#[test]
fn a_mesh_in_metres_with_scale_1000_gives_the_answer_in_mm() {
    let (mesh, scene) = part_and_scene(6);
    let metres = TriMesh {
        vertices: mesh.vertices.iter().map(|v| v.map(|c| c / 1000.0)).collect(),
        triangles: mesh.triangles.clone(),
    };
    let scaled = match read_sample_bytes(&binary_stl(&metres), None, LIMITS).unwrap().scaled(1000.0) {
        Sample::Mesh(m, _) => m,
        other => panic!("{other:?}"),
    };
    let (_, in_mm) = run(&mesh_of(&binary_stl(&mesh)), &scene);
    let (_, from_m) = run(&scaled, &scene);
    let rms = pose_rms(&mesh, &from_m.registration.scan_from_sample, &in_mm.registration.scan_from_sample);
    assert!(rms <= 0.005, "{rms:.4} mm apart");
    assert_eq!(from_m.targets.len(), in_mm.targets.len());
    for (a, b) in from_m.targets.iter().zip(&in_mm.targets) {
        assert!((a.max_excess_mm - b.max_excess_mm).abs() < 0.05, "{} vs {}", a.max_excess_mm, b.max_excess_mm);
        assert!((a.length_mm - b.length_mm).abs() < 1.0, "{} vs {}", a.length_mm, b.length_mm);
    }
}

#[test]
fn broken_meshes_are_refused_with_the_triangle_named_and_repairs_are_reported() {
    let mesh = TriMesh::cuboid([20.0, 10.0, 4.0]);
    // A NaN corner in triangle 7 of a binary STL.
    let mut nan = binary_stl(&mesh);
    let at = 84 + 50 * 7 + 12 + 4;
    nan[at..at + 4].copy_from_slice(&f32::NAN.to_le_bytes());
    let e = read_sample_bytes(&nan, None, LIMITS).unwrap_err();
    assert!(matches!(e, SampleError::Mesh { format: "STL", source: MeshError::NonFinite(7) }), "{e:?}");
    assert!(e.to_string().contains("triangle 7"), "{e}");
    // An OBJ face pointing past the vertices: the line is named.
    let bad = String::from_utf8(obj(&mesh)).unwrap().replace("f 1 ", "f 99 ");
    let e = read_sample_bytes(bad.as_bytes(), None, LIMITS).unwrap_err();
    assert!(e.to_string().contains("vertex index 99 out of range"), "{e}");
    // A truncated binary STL: the count it promised.
    let full = binary_stl(&mesh);
    let e = read_sample_bytes(&full[..full.len() - 10], Some(std::path::Path::new("part.stl")), LIMITS).unwrap_err();
    assert!(e.to_string().contains("12 triangles"), "{e}");
    // Over the triangle limit: refused before decoding.
    let few = SampleLimits { max_points: 10, max_triangles: 11 };
    let e = read_sample_bytes(&full, None, few).unwrap_err();
    assert!(matches!(e, SampleError::Mesh { source: MeshError::TooManyTriangles { declared: 12, max: 11 }, .. }));
    // Degenerate, duplicated and inside-out triangles are repaired and counted.
    let mut messy = mesh.clone();
    messy.triangles[3].swap(1, 2);
    messy.triangles.push(messy.triangles[0]);
    messy.vertices.push([10.0, 5.0, 0.0]);
    messy.triangles.push([0, 1, 1]);
    let Sample::Mesh(fixed, repairs) = read_sample_bytes(&obj(&messy), None, LIMITS).unwrap() else {
        panic!("not a mesh")
    };
    assert_eq!((repairs.degenerate, repairs.duplicated, repairs.reoriented), (1, 1, 1), "{repairs}");
    assert_eq!(fixed.triangles.len(), 12);
    assert!(fixed.is_closed_and_consistent() && (fixed.signed_volume() - 800.0).abs() < 1e-9);
}

/// Pocketed blocks from CAD (no symmetry) in random scenes where the coarse stage's choice
/// is replaced by a better rival that is the truth turned half-way round: the truth is that
/// rival's own half turn, which is screened once it is the choice, and found.
#[test]
fn a_choice_replaced_by_a_rival_gets_its_own_twins_tried() {
    let params = DetectParams::default();
    for seed in [10005u64, 10020, 10021] {
        let part = procedural_part(PartFamily::PocketedBlock, seed);
        let scene = generate(&part.mesh, &SceneParams::random(seed, None));
        let model = SampleModel::from_mesh(&part.mesh, &params.registration).unwrap();
        let r = detect(&model, &scene.scan, &params).unwrap_or_else(|e| panic!("seed {seed}: {e}"));
        let err = rms_between(&scene.sample.points, &r.registration.scan_from_sample, &scene.scan_from_sample);
        // The truth, not its half turn (tens of mm away): where the view leaves the block
        // a little play along a face, the RMS over the whole sample grows beyond the view
        // (0.5 mm on one of these), while the surface under the scan and the path stay right.
        assert!(err <= 1.0, "seed {seed}: pose {err:.3} mm off the truth");
        assert_eq!(r.targets.len(), scene.ridges.len(), "seed {seed}: one target per bead");
        let crests: Vec<Vec<Vector3<f64>>> =
            scene.ridges.iter().map(|ridge| ridge.crest.iter().map(|c| Vector3::from(*c)).collect()).collect();
        for t in &r.targets {
            let off = t
                .path
                .iter()
                .map(|p| crests.iter().map(|c| distance_to_polyline(&p.position, c).0).fold(f64::INFINITY, f64::min))
                .fold(0.0, f64::max);
            assert!(off <= 1.0, "seed {seed}: a path point {off:.2} mm off every crest");
        }
    }
}
