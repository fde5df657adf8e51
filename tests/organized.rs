//! What real scanners deliver: E57 files written by another implementation (pye57, on
//! libE57Format: `tests/data/e57/`), several scans in one file, spherical coordinates,
//! truncated files; organized PCD captures with NaN holes; normals from the pixel grid and
//! mixed pixels at a step edge.

use grindvis_core::cloud::organized::{grid_normals, mixed_pixels, PixelGrid};
use grindvis_core::cloud::{estimate_normals, KdIndex, Neighbourhood, NormalParams, PointCloud};
use grindvis_core::rng::Rng;
use grindvis_io::{read_bytes, read_bytes_with, write_e57, CloudFormat, CloudIoError, ReadOptions};

fn data(name: &str) -> Vec<u8> {
    std::fs::read(format!("{}/tests/data/e57/{name}", env!("CARGO_MANIFEST_DIR"))).expect("test data")
}

#[test]
fn an_e57_from_another_implementation_reads_to_the_points_of_the_same_ply() {
    let e57 = read_bytes(&data("organized.e57"), None).unwrap();
    let ply = read_bytes(&data("organized.ply"), None).unwrap();
    assert_eq!(e57.format, CloudFormat::E57);
    assert_eq!(e57.cloud.len(), ply.cloud.len());
    assert!(e57.cloud.len() > 2500, "{}", e57.cloud.len());
    for (a, b) in e57.cloud.points.iter().zip(&ply.cloud.points) {
        for k in 0..3 {
            assert!((a[k] - b[k]).abs() < 1e-3, "{a:?} vs {b:?}: E57 metres must come out as millimetres");
        }
    }
    // The 64 × 48 grid is kept; the invalid points are its holes.
    let grid = e57.grid.as_ref().expect("row and column indices make a grid");
    assert_eq!((grid.width, grid.height), (64, 48));
    assert_eq!(grid.pixel.len(), e57.cloud.len());
    assert_eq!(e57.dropped_non_finite, 64 * 48 - e57.cloud.len());
    assert!(!grid.pixel.contains(&(10 * 64 + 20)), "the specular patch is a hole");
    let intensity = e57.intensity.as_ref().expect("intensity");
    assert!(intensity.iter().all(|v| (0.0..=1.0).contains(v)));
    // The pose is reported, not applied: the points stay in the scanner frame.
    let scan = e57.scan.as_ref().unwrap();
    assert_eq!((scan.index, scan.scans, scan.name.as_deref()), (0, 1, Some("capture")));
    let pose = scan.pose.expect("pose");
    assert!((pose.translation.vector - nalgebra::Vector3::new(100.0, -200.0, 300.0)).norm() < 1e-6);
    assert!((pose.rotation.angle().to_degrees() - 45.0).abs() < 1e-3);
}

#[test]
fn a_file_with_several_scans_needs_a_choice_and_lists_them() {
    let bytes = data("two_scans.e57");
    let all = read_bytes(&data("organized.e57"), None).unwrap().cloud.len();
    match read_bytes(&bytes, None) {
        Err(e @ CloudIoError::AmbiguousScan { .. }) => {
            let m = e.to_string();
            assert!(m.contains("0 `front`") && m.contains("1 `back`"), "{m}");
        }
        other => panic!("expected AmbiguousScan, got {other:?}"),
    }
    let pick = |s: &str| read_bytes_with(&bytes, None, &ReadOptions { scan: Some(s.into()), ..Default::default() });
    assert_eq!(pick("front").unwrap().cloud.len(), 1500);
    assert_eq!(pick("1").unwrap().cloud.len(), all - 1500);
    assert_eq!(pick("back").unwrap().scan.unwrap().index, 1);
    assert!(matches!(pick("side"), Err(CloudIoError::UnknownScan { .. })));
    // The limit is checked on the chosen scan's declared count, before decoding.
    let limited = ReadOptions { scan: Some("front".into()), max_points: Some(1000) };
    assert!(matches!(read_bytes_with(&bytes, None, &limited), Err(CloudIoError::TooManyPoints { declared: 1500, .. })));
}

#[test]
fn spherical_coordinates_are_converted() {
    use e57::{E57Writer, Record, RecordValue};
    let mut buf = std::io::Cursor::new(Vec::new());
    let want: Vec<(f64, f64, f64)> =
        (0..50).map(|i| (0.4 + 0.001 * i as f64, 0.01 * i as f64, -0.005 * i as f64)).collect();
    {
        let mut w = E57Writer::new(&mut buf, "{test}").unwrap();
        let proto = vec![Record::SPHERICAL_RANGE_F64, Record::SPHERICAL_AZIMUTH_F64, Record::SPHERICAL_ELEVATION_F64];
        let mut pc = w.add_pointcloud("{scan}", proto).unwrap();
        for &(r, az, el) in &want {
            pc.add_point(vec![RecordValue::Double(r), RecordValue::Double(az), RecordValue::Double(el)]).unwrap();
        }
        pc.finalize().unwrap();
        w.finalize().unwrap();
    }
    let got = read_bytes(buf.get_ref(), None).unwrap();
    assert_eq!(got.cloud.len(), want.len());
    for (p, &(r, az, el)) in got.cloud.points.iter().zip(&want) {
        let x = 1000.0 * r * el.cos() * az.cos();
        let y = 1000.0 * r * el.cos() * az.sin();
        let z = 1000.0 * r * el.sin();
        assert!(
            (f64::from(p[0]) - x).abs() < 1e-3
                && (f64::from(p[1]) - y).abs() < 1e-3
                && (f64::from(p[2]) - z).abs() < 1e-3
        );
    }
}

#[test]
fn a_truncated_e57_is_a_clear_error() {
    let bytes = data("organized.e57");
    for cut in [bytes.len() / 2, bytes.len() - 100, 40] {
        let e = read_bytes(&bytes[..cut], None).expect_err("truncated");
        let m = e.to_string();
        assert!(m.contains("E57"), "cut at {cut}: {m}");
    }
}

#[test]
fn an_e57_written_here_reads_back_with_its_grid() {
    let src = read_bytes(&data("organized.e57"), None).unwrap();
    let mut buf = std::io::Cursor::new(Vec::new());
    write_e57(&mut buf, &src.cloud, src.grid.as_ref(), "round trip").unwrap();
    let back = read_bytes(buf.get_ref(), None).unwrap();
    assert_eq!(back.grid, src.grid);
    assert_eq!(back.scan.unwrap().name.as_deref(), Some("round trip"));
    for (a, b) in back.cloud.points.iter().zip(&src.cloud.points) {
        assert!((0..3).all(|k| (a[k] - b[k]).abs() < 1e-4), "{a:?} vs {b:?}");
    }
}

#[test]
fn an_organized_pcd_keeps_its_grid_and_its_holes() {
    let mut text = String::from(
        "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH 4\nHEIGHT 3\nPOINTS 12\nDATA ascii\n",
    );
    for i in 0..12 {
        if i == 5 || i == 10 {
            text.push_str("nan nan nan\n");
        } else {
            text.push_str(&format!("{i} {} 400\n", i * 2));
        }
    }
    let l = read_bytes(text.as_bytes(), None).unwrap();
    let g = l.grid.expect("HEIGHT > 1 is an organized capture");
    assert_eq!((g.width, g.height), (4, 3));
    assert_eq!(g.pixel, vec![0, 1, 2, 3, 4, 6, 7, 8, 9, 11]);
    assert_eq!(l.cloud.points[5], [6.0, 12.0, 400.0]);
    assert_eq!(l.dropped_non_finite, 2);
    // HEIGHT 1 is a plain list.
    let flat = text.replace("WIDTH 4\nHEIGHT 3", "WIDTH 12\nHEIGHT 1");
    assert!(read_bytes(flat.as_bytes(), None).unwrap().grid.is_none());
}

/// A `w × h` pinhole capture (2.5 mrad pitch) of `depth(u, v)` with Gaussian range noise
/// `sigma` mm along each ray.
fn capture(w: u32, h: u32, sigma: f32, seed: u64, depth: impl Fn(f32, f32) -> f32) -> (Vec<[f32; 3]>, PixelGrid) {
    let mut rng = Rng::new(seed);
    let (mut pts, mut pix) = (Vec::new(), Vec::new());
    for r in 0..h {
        for c in 0..w {
            let (u, v) = ((c as f32 - w as f32 / 2.0) * 0.0025, (r as f32 - h as f32 / 2.0) * 0.0025);
            let d = depth(u, v) + sigma * rng.gaussian() as f32;
            pts.push([u * d, v * d, d]);
            pix.push(r * w + c);
        }
    }
    (pts, PixelGrid::new(w, h, pix).unwrap())
}

fn angle_deg(a: [f32; 3], b: [f32; 3]) -> f64 {
    let d = f64::from(a[0] * b[0] + a[1] * b[1] + a[2] * b[2]);
    d.clamp(-1.0, 1.0).acos().to_degrees()
}

#[test]
fn grid_normals_agree_with_pca_normals_on_a_smooth_surface() {
    // A cylinder of radius 150 mm, axis along y, its crest 400 mm from the sensor, with the
    // default scanner's 0.02 mm range noise.
    let (pts, grid) = capture(120, 100, 0.02, 3, |u, _| {
        let x = u * 400.0;
        400.0 + 150.0 - (150.0f32 * 150.0 - x * x).sqrt()
    });
    let g = grid_normals(&pts, &grid, [0.0; 3], 2);
    let mut cloud = PointCloud::from_points(pts.clone());
    let idx = KdIndex::new(&cloud.points);
    estimate_normals(
        &mut cloud,
        &idx,
        &NormalParams { neighbourhood: Neighbourhood::Radius { radius_mm: 2.5, max_k: 64 }, viewpoint: [0.0; 3] },
    );
    let pca = cloud.normals.unwrap();
    // Away from the image border, where both see a full neighbourhood.
    let mut angles: Vec<f64> = grid
        .pixel
        .iter()
        .enumerate()
        .filter(|(_, &px)| {
            let (r, c) = (px / 120, px % 120);
            (4..116).contains(&c) && (4..96).contains(&r)
        })
        .map(|(i, _)| angle_deg(g[i], pca[i]))
        .collect();
    angles.sort_by(f64::total_cmp);
    let p95 = angles[angles.len() * 95 / 100];
    eprintln!("grid vs PCA normals: median {:.2}°, p95 {p95:.2}°", angles[angles.len() / 2]);
    assert!(p95 <= 2.0, "p95 {p95}");
}

#[test]
fn mixed_pixels_at_a_step_edge_are_removed() {
    // A 15 mm step: the near plane at 400 mm for u < 0, the far one at 415 mm; the two pixel
    // columns straddling the edge return depths between them, as a silhouette pixel does.
    let w = 80u32;
    let col = |u: f32| (u / 0.0025 + w as f32 / 2.0).round() as i64 - i64::from(w) / 2;
    let (pts, grid) = capture(w, 60, 0.02, 5, |u, _| match col(u) {
        k if k < 0 => 400.0,
        0 => 405.0,
        1 => 410.0,
        _ => 415.0,
    });
    let mixed = mixed_pixels(&pts, &grid, [0.0; 3], 15.0);
    let mut kept_good = 0;
    let mut good = 0;
    for (&m, &px) in mixed.iter().zip(&grid.pixel) {
        let c = i64::from(px % w) - i64::from(w) / 2;
        if c == 0 || c == 1 {
            assert!(m, "a mixed pixel at column offset {c} stayed");
        } else {
            good += 1;
            kept_good += usize::from(!m);
        }
    }
    assert_eq!(kept_good, good, "no true surface point is taken for a mixed one");
}
