//! Reader and writer tests over every format: round trips, sniffing, errors that say where,
//! non-finite points, the point limit, and the release-mode load budget.

use super::*;
use std::path::PathBuf;

#[test]
fn a_compressed_pcd_declaring_too_many_points_is_refused_before_decoding() {
    // Found by fuzzing: 507 bytes of LZF back-references that expand to 10k points.
    let bomb = include_bytes!("../../../fuzz/regressions/pcd/binary_compressed_lzf_bomb_507B_to_10k_points.pcd");
    assert!(read_bytes(bomb, None).is_ok());
    match read_bytes_limited(bomb, None, Some(5_000)) {
        Err(CloudIoError::TooManyPoints { declared: 10_000, max: 5_000 }) => {}
        other => panic!("{other:?}"),
    }
}
use grindvis_core::rng::Rng;
use std::time::Instant;

const BUN0: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/bun0.pcd");
const BUN4: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/bun4.pcd");
const MILK: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/milk.pcd");

fn cloud(n: usize, normals: bool, seed: u64) -> PointCloud {
    let mut rng = Rng::new(seed);
    let points = (0..n)
        .map(|_| [rng.range(-200.0, 200.0) as f32, rng.range(-200.0, 200.0) as f32, rng.range(300.0, 450.0) as f32])
        .collect();
    let normals = normals.then(|| {
        (0..n)
            .map(|_| {
                let v = rng.unit_vector();
                [v[0] as f32, v[1] as f32, v[2] as f32]
            })
            .collect()
    });
    PointCloud { points, normals, curvature: None }
}

struct TempDir(PathBuf);

impl TempDir {
    fn new(tag: &str) -> Self {
        let p = std::env::temp_dir().join(format!("grindvis-io-{tag}-{}", std::process::id()));
        fs::create_dir_all(&p).unwrap();
        Self(p)
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        let _ = fs::remove_dir_all(&self.0);
    }
}

#[test]
fn format_from_extension() {
    let f = |p: &str| CloudFormat::from_path(Path::new(p));
    assert_eq!(f("a/scan.ply"), Some(CloudFormat::Ply));
    assert_eq!(f("SCAN.PLY"), Some(CloudFormat::Ply));
    assert_eq!(f("x.pcd"), Some(CloudFormat::Pcd));
    for ext in ["xyz", "asc", "txt", "pts", "csv", "Xyz"] {
        assert_eq!(f(&format!("p.{ext}")), Some(CloudFormat::Xyz), "{ext}");
    }
    assert_eq!(f("p.stl"), None);
    assert_eq!(f("noext"), None);
}

#[test]
fn format_sniffing() {
    assert_eq!(CloudFormat::sniff(b"ply\nformat"), Some(CloudFormat::Ply));
    assert_eq!(CloudFormat::sniff(b"ply\r\nformat"), Some(CloudFormat::Ply));
    assert_eq!(CloudFormat::sniff(b"# .PCD v0.7\nVERSION 0.7\n"), Some(CloudFormat::Pcd));
    assert_eq!(CloudFormat::sniff(b"VERSION .5\nFIELDS x"), Some(CloudFormat::Pcd));
    assert_eq!(CloudFormat::sniff(b"FIELDS x y z\n"), Some(CloudFormat::Pcd));
    assert_eq!(CloudFormat::sniff(b"# x y z\n1 2 3\n"), None);
    assert_eq!(CloudFormat::sniff(b"1 2 3\n"), None);
    assert_eq!(CloudFormat::sniff(b"plyx\n"), None);
    assert_eq!(CloudFormat::sniff(b""), None);
    let milk = fs::read(MILK).unwrap();
    assert_eq!(CloudFormat::sniff(&milk), Some(CloudFormat::Pcd));
}

#[test]
fn empty_and_unknown_inputs() {
    assert!(matches!(read_bytes(b"", None), Err(CloudIoError::Empty)));
    assert!(matches!(read_bytes(b" \n\t", Some(CloudFormat::Ply)), Err(CloudIoError::Empty)));
    let err = read_bytes(b"1 2 3\n", None).unwrap_err();
    assert!(matches!(err, CloudIoError::UnknownFormat { .. }));
    assert!(err.to_string().contains("CloudFormat::Xyz"), "{err}");
    // A file that declares no points is a valid, empty cloud.
    let got = read_bytes(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 0\nDATA binary\n", None).unwrap();
    assert!(got.cloud.is_empty());
}

#[test]
fn read_file_by_extension_sniff_and_missing() {
    let bun0 = read_file(Path::new(BUN0)).unwrap();
    assert_eq!((bun0.cloud.len(), bun0.format), (397, CloudFormat::Pcd));
    let dir = TempDir::new("sniff");
    let p = dir.0.join("scan.dat");
    fs::copy(BUN4, &p).unwrap();
    assert_eq!(read_file(&p).unwrap().cloud.len(), 361);
    fs::write(&p, "1 2 3\n").unwrap();
    assert!(matches!(read_file(&p), Err(CloudIoError::UnknownFormat { .. })));
    let missing = dir.0.join("nope.ply");
    match read_file(&missing) {
        Err(CloudIoError::Io { path, .. }) => assert_eq!(path, missing),
        other => panic!("{other:?}"),
    }
}

#[test]
fn write_file_round_trips_every_format() {
    let dir = TempDir::new("write");
    for normals in [false, true] {
        let c = cloud(1000, normals, 5);
        for ext in ["ply", "pcd", "xyz", "asc", "csv", "TXT"] {
            let p = dir.0.join(format!("out.{ext}"));
            write_file(&p, &c).unwrap();
            let got = read_file(&p).unwrap();
            assert_eq!(got.cloud, c, "{ext} normals {normals}");
            assert_eq!(got.dropped_non_finite, 0);
        }
    }
    let csv = fs::read_to_string(dir.0.join("out.csv")).unwrap();
    assert_eq!(csv.lines().nth(1).unwrap().matches(',').count(), 5);
    // Only the final files remain (no temporaries).
    assert_eq!(fs::read_dir(&dir.0).unwrap().count(), 6);
    assert!(matches!(write_file(&dir.0.join("out.stl"), &cloud(3, false, 1)), Err(CloudIoError::UnknownFormat { .. })));
    match write_file(&dir.0.join("no/such/dir/out.ply"), &cloud(3, false, 1)) {
        Err(CloudIoError::Io { path, .. }) => assert!(path.starts_with(dir.0.join("no"))),
        other => panic!("{other:?}"),
    }
    let mut bad = cloud(3, true, 1);
    bad.normals.as_mut().unwrap().pop();
    assert!(matches!(
        write_file(&dir.0.join("bad.pcd"), &bad),
        Err(CloudIoError::LengthMismatch { what: "normals", expected: 3, actual: 2 })
    ));
}

#[test]
fn non_finite_points_are_dropped_and_counted_in_every_format() {
    let mut c = cloud(10, true, 9);
    c.points[2][0] = f32::NAN;
    c.points[5][2] = f32::NEG_INFINITY;
    c.normals.as_mut().unwrap()[7][1] = f32::NAN;
    let keep: Vec<usize> = (0..10).filter(|i| ![2, 5, 7].contains(i)).collect();
    let expect = c.select(&keep);
    for format in [CloudFormat::Ply, CloudFormat::Pcd, CloudFormat::Xyz] {
        let mut bytes = Vec::new();
        match format {
            CloudFormat::Ply => write_ply(&mut bytes, &c, None).unwrap(),
            CloudFormat::Pcd => write_pcd(&mut bytes, &c).unwrap(),
            CloudFormat::Xyz => write_xyz(&mut bytes, &c).unwrap(),
            CloudFormat::E57 => unreachable!("E57 has no normals; tests/organized.rs covers it"),
        }
        let got = read_bytes(&bytes, Some(format)).unwrap();
        assert_eq!(got.dropped_non_finite, 3, "{format:?}");
        assert_eq!(got.cloud, expect, "{format:?}");
    }
}

#[test]
fn error_messages_say_where() {
    let e = CloudIoError::Data {
        format: "PLY",
        byte_offset: Some(120),
        line: None,
        message: "list 'l' has a negative length -1".into(),
    };
    assert_eq!(e.to_string(), "PLY data at byte 120: list 'l' has a negative length -1");
    let e = CloudIoError::Truncated { format: "PCD", expected_bytes: 36, actual_bytes: 10 };
    assert!(e.to_string().contains("declares 36 bytes"), "{e}");
    let e = CloudIoError::MissingField { format: "PLY", field: "x" };
    assert_eq!(e.to_string(), "PLY file has no 'x' (required)");
}

/// The release-mode budget: a 1.5M-point `x y z nx ny nz` binary PLY in well under 100 ms.
/// Run with `cargo test --release -p grindvis-io --lib tests::load_1_5m -- --ignored --nocapture`.
#[test]
#[ignore = "timing benchmark; run in release with --ignored --nocapture"]
fn load_1_5m_point_binary_ply() {
    let c = cloud(1_500_000, true, 1);
    let mut bytes = Vec::new();
    write_ply(&mut bytes, &c, None).unwrap();
    let dir = TempDir::new("bench");
    let path = dir.0.join("big.ply");
    fs::write(&path, &bytes).unwrap();
    let time = |f: &dyn Fn() -> LoadedCloud| {
        (0..7)
            .map(|_| {
                let t = Instant::now();
                let got = f();
                let dt = t.elapsed().as_secs_f64() * 1e3;
                assert_eq!(got.cloud.len(), 1_500_000);
                dt
            })
            .fold(f64::INFINITY, f64::min)
    };
    let mem = time(&|| read_bytes(&bytes, Some(CloudFormat::Ply)).unwrap());
    let file = time(&|| read_file(&path).unwrap());
    eprintln!(
        "1.5M-point binary PLY ({} MB): read_bytes {mem:.1} ms, read_file {file:.1} ms \
         (best of 7, {} rayon threads)",
        bytes.len() / 1_000_000,
        rayon::current_num_threads()
    );
    assert_eq!(read_bytes(&bytes, None).unwrap().cloud, c);
    if !cfg!(debug_assertions) {
        assert!(mem < 100.0 && file < 100.0);
    }
}
