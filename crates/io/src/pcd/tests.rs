//! Tests of `pcd.rs`.

use super::*;
use crate::{read_bytes, read_file, CloudFormat, LoadedCloud};

/// One header field: name, TYPE, SIZE, COUNT.
type Def = (&'static str, char, usize, usize);

fn encode(ty: char, size: usize, v: f64) -> Vec<u8> {
    match (ty, size) {
        ('F', 4) => (v as f32).to_le_bytes().to_vec(),
        ('F', 8) => v.to_le_bytes().to_vec(),
        ('U', 1) => (v as u8).to_le_bytes().to_vec(),
        ('I', 2) => (v as i16).to_le_bytes().to_vec(),
        ('U', 4) => (v as u32).to_le_bytes().to_vec(),
        ('I', 8) => (v as i64).to_le_bytes().to_vec(),
        _ => unreachable!(),
    }
}

/// A PCD file with the given fields; `rows` hold one value per field element.
fn pcd_file(defs: &[Def], rows: &[Vec<f64>], data: &str) -> Vec<u8> {
    let col = |f: &dyn Fn(&Def) -> String| defs.iter().map(f).collect::<Vec<_>>().join(" ");
    let mut out = format!(
        "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {}\nSIZE {}\n\
         TYPE {}\nCOUNT {}\nWIDTH {}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {}\nDATA {data}\n",
        col(&|d| d.0.to_string()),
        col(&|d| d.2.to_string()),
        col(&|d| d.1.to_string()),
        col(&|d| d.3.to_string()),
        rows.len(),
        rows.len()
    )
    .into_bytes();
    // Value index of each field's first element.
    let starts: Vec<usize> = defs
        .iter()
        .scan(0, |acc, d| {
            let s = *acc;
            *acc += d.3;
            Some(s)
        })
        .collect();
    match data {
        "ascii" => {
            for r in rows {
                let line: Vec<String> = r.iter().map(|v| v.to_string()).collect();
                out.extend_from_slice(line.join(" ").as_bytes());
                out.push(b'\n');
            }
        }
        "binary" => {
            for r in rows {
                for (d, &s) in defs.iter().zip(&starts) {
                    for k in 0..d.3 {
                        out.extend(encode(d.1, d.2, r[s + k]));
                    }
                }
            }
        }
        "binary_compressed" => {
            let mut soa = Vec::new();
            for (d, &s) in defs.iter().zip(&starts) {
                if d.0 == "_" {
                    continue;
                }
                for r in rows {
                    for k in 0..d.3 {
                        soa.extend(encode(d.1, d.2, r[s + k]));
                    }
                }
            }
            let lzf = lzf::literal_only(&soa);
            out.extend_from_slice(&(lzf.len() as u32).to_le_bytes());
            out.extend_from_slice(&(soa.len() as u32).to_le_bytes());
            out.extend(lzf);
        }
        _ => unreachable!(),
    }
    out
}

const DEFS: [Def; 8] = [
    ("rgb", 'U', 4, 1),
    ("x", 'F', 4, 1),
    ("_", 'U', 1, 3),
    ("y", 'F', 4, 1),
    ("z", 'F', 8, 1),
    ("hist", 'I', 2, 3),
    ("normal_x", 'F', 4, 1),
    ("normal_y", 'F', 4, 1),
];

fn rows() -> Vec<Vec<f64>> {
    (0..50)
        .map(|i| {
            let f = f64::from(i);
            // rgb, x, pad×3, y, z, hist×3, normal_x, normal_y, then normal_z, curvature
            vec![4e9, f * 0.5, 0.0, 0.0, 0.0, -f, f * 1e-3 + 0.125, -7.0, 8.0, 9.0, 1.0, 0.0, 0.0, 0.5]
        })
        .collect()
}

fn defs_with_normals() -> Vec<Def> {
    let mut d = DEFS.to_vec();
    d.push(("normal_z", 'F', 4, 1));
    d.push(("curvature", 'F', 4, 1));
    d
}

fn load(bytes: &[u8]) -> LoadedCloud {
    read_bytes(bytes, None).unwrap()
}

#[test]
fn ascii_binary_and_compressed_skip_other_fields() {
    let expect: Vec<[f32; 3]> = (0..50)
        .map(|i| {
            let f = f64::from(i);
            [(f * 0.5) as f32, -f as f32, (f * 1e-3 + 0.125) as f32]
        })
        .collect();
    for data in ["ascii", "binary", "binary_compressed"] {
        let got = load(&pcd_file(&defs_with_normals(), &rows(), data));
        assert_eq!(got.format, CloudFormat::Pcd);
        assert_eq!(got.cloud.points, expect, "{data}");
        assert_eq!(got.cloud.normals, Some(vec![[1.0, 0.0, 0.0]; 50]), "{data}");
        // Without normal_z there are no normals.
        let rows: Vec<Vec<f64>> = rows().into_iter().map(|r| r[..12].to_vec()).collect();
        let got = load(&pcd_file(&DEFS, &rows, data));
        assert_eq!(got.cloud.points, expect, "{data}");
        assert_eq!(got.cloud.normals, None, "{data}");
    }
}

#[test]
fn write_pcd_round_trip_is_exact() {
    let mut rng = grindvis_core::rng::Rng::new(3);
    let points: Vec<[f32; 3]> = (0..300).map(|_| [rng.gaussian() as f32, rng.range(-1e4, 1e4) as f32, 1e-38]).collect();
    let normals: Vec<[f32; 3]> = (0..300)
        .map(|_| {
            let v = rng.unit_vector();
            [v[0] as f32, v[1] as f32, v[2] as f32]
        })
        .collect();
    for cloud in [PointCloud::from_points(points.clone()), PointCloud::with_normals(points.clone(), normals.clone())] {
        let mut bytes = Vec::new();
        write_pcd(&mut bytes, &cloud).unwrap();
        let got = load(&bytes);
        assert_eq!(got.cloud, cloud);
        assert_eq!(got.dropped_non_finite, 0);
    }
}

#[test]
fn non_finite_points_are_dropped_and_counted() {
    let text = "VERSION .5\nFIELDS x y z normal_x normal_y normal_z\nSIZE 4 4 4 4 4 4\n\
        TYPE F F F F F F\nWIDTH 4\nHEIGHT 1\nPOINTS 4\nDATA ascii\n\
        1 2 3 0 0 1\nnan nan nan nan nan nan\n\n4 5 6 0 inf 0\n7 8 9 1 0 0\n";
    let got = load(text.as_bytes());
    assert_eq!(got.dropped_non_finite, 2);
    assert_eq!(got.cloud.points, vec![[1.0, 2.0, 3.0], [7.0, 8.0, 9.0]]);
    assert_eq!(got.cloud.normals, Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]));
}

fn data_file(path: &str) -> LoadedCloud {
    read_file(std::path::Path::new(path)).unwrap()
}

/// Bounds of a metre cloud scaled to mm.
fn extent_mm(c: &LoadedCloud) -> f64 {
    c.cloud.diagonal() * 1000.0
}

#[test]
fn pcl_bunny_scans_load() {
    let bun0 = data_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/bun0.pcd"));
    assert_eq!(bun0.cloud.len(), 397);
    assert_eq!(bun0.dropped_non_finite, 0);
    let n = bun0.cloud.normals.as_ref().unwrap();
    assert!(n.iter().all(|v| (v[0] * v[0] + v[1] * v[1] + v[2] * v[2] - 1.0).abs() < 1e-3));
    assert_eq!(bun0.cloud.points[0], [0.005_421_6, 0.11349, 0.040_749]);
    // The bunny is about 0.15 m across: 100–300 mm after scaling.
    assert!((100.0..300.0).contains(&extent_mm(&bun0)), "{}", extent_mm(&bun0));

    let bun4 = data_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/bun4.pcd"));
    assert_eq!(bun4.cloud.len(), 361);
    assert!(bun4.cloud.normals.is_none());
    assert_eq!(bun4.cloud.points[0], [0.053026, 0.11349, 0.077131]);
    assert!((100.0..300.0).contains(&extent_mm(&bun4)));
}

#[test]
fn pcl_milk_binary_compressed_loads() {
    let milk = data_file(concat!(env!("CARGO_MANIFEST_DIR"), "/../../tests/data/milk.pcd"));
    eprintln!("milk.pcd: {} points, {} non-finite dropped", milk.cloud.len(), milk.dropped_non_finite);
    assert_eq!(milk.cloud.len() + milk.dropped_non_finite, 13_704);
    assert!(milk.cloud.len() > 13_000);
    let d = extent_mm(&milk);
    assert!((50.0..1000.0).contains(&d), "{d}");
}

#[test]
fn header_errors() {
    let base = |size: &str, ty: &str| {
        format!(
            "# c\nVERSION 0.7\nFIELDS x y z\nSIZE {size}\nTYPE {ty}\nWIDTH 1\nPOINTS 1\n\
             DATA ascii\n1 2 3\n"
        )
    };
    let err = read_bytes(base("4 4", "F F F").as_bytes(), None).unwrap_err();
    assert_eq!(err.to_string(), "PCD header line 4: SIZE has 2 entries but FIELDS has 3");
    let err = read_bytes(base("4 4 2", "F F F").as_bytes(), None).unwrap_err();
    assert!(matches!(err, CloudIoError::Header { line: 5, .. }), "{err}");
    let err = read_bytes(base("4 4 x", "F F F").as_bytes(), None).unwrap_err();
    assert!(matches!(err, CloudIoError::Header { line: 4, .. }), "{err}");
    let missing_x = "FIELDS a y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n";
    assert!(matches!(read_bytes(missing_x.as_bytes(), None), Err(CloudIoError::MissingField { field: "x", .. })));
    let no_data = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\n";
    assert!(matches!(read_bytes(no_data.as_bytes(), None), Err(CloudIoError::Header { line: 4, .. })));
    let disagree = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nWIDTH 2\nPOINTS 1\nDATA ascii\n1 2 3\n";
    assert!(matches!(read_bytes(disagree.as_bytes(), None), Err(CloudIoError::Header { line: 5, .. })));
}

#[test]
fn data_errors() {
    let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 3\nDATA ascii\n1 2 3\n4 5\n";
    let err = read_bytes(text.as_bytes(), None).unwrap_err();
    assert!(matches!(err, CloudIoError::Data { line: Some(7), .. }), "{err}");
    let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 2\nDATA ascii\n1 2 3\n4 5 q\n";
    let err = read_bytes(text.as_bytes(), None).unwrap_err();
    assert_eq!(err.to_string(), "PCD data line 7: 'q' is not a number (field 'z')");
    let text = "FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 3\nDATA ascii\n1 2 3\n";
    let err = read_bytes(text.as_bytes(), None).unwrap_err();
    assert!(err.to_string().contains("ends after 1 of 3 points"), "{err}");

    let mut bin = pcd_file(&DEFS, &vec![vec![0.0; 12]; 4], "binary");
    bin.pop();
    assert!(matches!(
        read_bytes(&bin, None),
        Err(CloudIoError::Truncated { expected_bytes: 148, actual_bytes: 147, .. })
    ));
    let comp = pcd_file(&DEFS, &vec![vec![0.0; 12]; 4], "binary_compressed");
    let data_at = comp.windows(18).position(|w| w == b"binary_compressed\n").unwrap() + 18;
    // Declared uncompressed size too small for the points.
    let mut bad = comp.clone();
    bad[data_at + 4] -= 1;
    assert!(matches!(read_bytes(&bad, None), Err(CloudIoError::Data { .. })));
    // Declared sizes larger than the data.
    let mut bad = comp.clone();
    bad[data_at + 3] = 0xff;
    assert!(matches!(read_bytes(&bad, None), Err(CloudIoError::Truncated { .. })));
    // A corrupt LZF stream.
    let mut bad = comp.clone();
    bad[data_at + 8] = 0x20;
    assert!(matches!(read_bytes(&bad, None), Err(CloudIoError::Data { .. })));
    // Too short for the two size words.
    assert!(matches!(
        read_bytes(&comp[..data_at + 5], None),
        Err(CloudIoError::Truncated { expected_bytes: 8, actual_bytes: 5, .. })
    ));
}
