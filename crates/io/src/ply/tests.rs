//! Tests of `ply.rs`.

use super::*;
use crate::{read_bytes, CloudFormat};

fn sample_cloud(n: usize, normals: bool) -> PointCloud {
    let mut rng = grindvis_core::rng::Rng::new(7);
    let points: Vec<[f32; 3]> = (0..n)
        .map(|i| [rng.range(-500.0, 500.0) as f32, (i as f32) * 1e-3, if i % 3 == 0 { 1e-30 } else { -123_456.79 }])
        .collect();
    let ns = normals.then(|| {
        (0..n)
            .map(|_| {
                let v = rng.unit_vector();
                [v[0] as f32, v[1] as f32, v[2] as f32]
            })
            .collect()
    });
    PointCloud { points, normals: ns, curvature: None }
}

fn load(bytes: &[u8]) -> crate::LoadedCloud {
    read_bytes(bytes, Some(CloudFormat::Ply)).unwrap()
}

/// Big- or little-endian byte builder.
struct Bin {
    be: bool,
    buf: Vec<u8>,
}

macro_rules! put {
    ($($name:ident: $t:ty),*) => {
        impl Bin {
            $(fn $name(&mut self, v: $t) -> &mut Self {
                let b = if self.be { v.to_be_bytes() } else { v.to_le_bytes() };
                self.buf.extend_from_slice(&b);
                self
            })*
        }
    };
}
put!(i8: i8, u8: u8, u16: u16, i16: i16, i32: i32, u32: u32, f32: f32, f64: f64);

#[test]
fn round_trip_with_normals_and_colors_is_exact() {
    let cloud = sample_cloud(500, true);
    let colors: Vec<[u8; 3]> = (0..500).map(|i| [i as u8, 7, 255]).collect();
    let mut bytes = Vec::new();
    write_ply(&mut bytes, &cloud, Some(&colors)).unwrap();
    let header = String::from_utf8_lossy(&bytes[..300]);
    assert!(header.contains("property uchar red"), "{header}");
    let got = read_bytes(&bytes, None).unwrap();
    assert_eq!(got.format, CloudFormat::Ply);
    assert_eq!(got.dropped_non_finite, 0);
    assert_eq!(got.cloud, cloud);
}

#[test]
fn round_trip_positions_only_and_empty() {
    let cloud = sample_cloud(33, false);
    let mut bytes = Vec::new();
    write_ply(&mut bytes, &cloud, None).unwrap();
    assert_eq!(load(&bytes).cloud, cloud);

    let mut bytes = Vec::new();
    write_ply(&mut bytes, &PointCloud::default(), None).unwrap();
    let got = load(&bytes);
    assert!(got.cloud.is_empty());
    assert!(got.cloud.normals.is_none());
}

#[test]
fn writer_rejects_mismatched_colors() {
    let cloud = sample_cloud(3, false);
    let err = write_ply(&mut Vec::new(), &cloud, Some(&[[0, 0, 0]])).unwrap_err();
    assert!(matches!(err, CloudIoError::LengthMismatch { what: "colors", expected: 3, actual: 1 }));
}

#[test]
fn large_cloud_decodes_in_parallel_chunks_in_order() {
    let mut cloud = sample_cloud(250_123, true);
    let mut bytes = Vec::new();
    write_ply(&mut bytes, &cloud, None).unwrap();
    assert_eq!(load(&bytes).cloud, cloud);
    // NaNs in two different chunks are dropped and the order is kept.
    cloud.points[70_000][1] = f32::NAN;
    if let Some(ns) = &mut cloud.normals {
        ns[240_000][2] = f32::INFINITY;
    }
    let mut bytes = Vec::new();
    write_ply(&mut bytes, &cloud, None).unwrap();
    let got = load(&bytes);
    assert_eq!(got.dropped_non_finite, 2);
    assert_eq!(got.cloud.len(), 250_121);
    assert_eq!(got.cloud.points[70_000], cloud.points[70_001]);
    assert_eq!(got.cloud.points[239_998], cloud.points[239_999]);
    assert_eq!(got.cloud.points[239_999], cloud.points[240_001]);
    assert_eq!(got.cloud.points[250_120], cloud.points[250_122]);
}

const ASCII: &str = "ply\r\nformat ascii 1.0\r\ncomment hand made\r\nobj_info test\r\n\
    element camera 2\r\nproperty float f\r\nproperty list uchar int ids\r\n\
    element vertex 3\r\nproperty double x\r\nproperty double y\r\nproperty double z\r\n\
    property uchar red\r\nproperty uchar green\r\nproperty uchar blue\r\n\
    property list uchar int tags\r\nproperty float nx\r\nproperty float ny\r\nproperty float nz\r\n\
    element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
    1.5 3 4 5 6\r\n2.5 0\r\n\
    0.1 0.2 0.3 255 0 10 2 7 8 0 0 1\r\n\
    -1e3 2.5e-3 -0 1 2 3 0 1 0 0\r\n\
    4 5 6 9 9 9 3 1 2 3 0 -1 0\r\n\
    3 0 1 2\r\n";

#[test]
fn ascii_doubles_lists_colours_faces_and_elements_before_vertex() {
    let got = load(ASCII.as_bytes());
    assert_eq!(
        got.cloud.points,
        vec![[0.1f64 as f32, 0.2f64 as f32, 0.3f64 as f32], [-1000.0, 2.5e-3f64 as f32, -0.0], [4.0, 5.0, 6.0]]
    );
    assert_eq!(got.cloud.normals, Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]));
}

/// A binary file: `camera` element (with a list) before `vertex`; the vertex element
/// has double x y z, extra scalars of several types, a list, and float32 normals;
/// then a face element.
fn binary(be: bool, lists_in_vertex: bool) -> Vec<u8> {
    let enc = if be { "binary_big_endian" } else { "binary_little_endian" };
    let list = if lists_in_vertex { "property list uint8 uint16 tags\n" } else { "" };
    let header = format!(
        "ply\nformat {enc} 1.0\nelement camera 2\nproperty int16 a\n\
         property list uchar float v\nelement vertex 3\nproperty float64 x\n\
         property int8 c\nproperty float64 y\nproperty float64 z\nproperty uint32 u\n\
         {list}property float32 nx\nproperty float32 ny\nproperty float32 nz\n\
         property short s\nelement face 2\nproperty list uchar int vertex_indices\n\
         end_header\n"
    );
    let mut b = Bin { be, buf: header.into_bytes() };
    b.i16(-5).u8(2).f32(1.0).f32(2.0);
    b.i16(6).u8(0);
    for i in 0..3 {
        let f = f64::from(i);
        b.f64(f + 0.5).i8(-1).f64(-f).f64(1e100 * 0.0 + f * 0.25).u32(u32::MAX);
        if lists_in_vertex {
            b.u8(i as u8);
            for k in 0..i {
                b.u16(k as u16);
            }
        }
        b.f32(0.0).f32(1.0).f32(0.0).i16(-3);
    }
    b.u8(3).i32(0).i32(1).i32(2);
    b.u8(3).i32(2).i32(1).i32(0);
    b.buf
}

#[test]
fn binary_le_and_be_with_extra_properties_lists_and_faces() {
    for be in [false, true] {
        for lists in [false, true] {
            let got = load(&binary(be, lists));
            assert_eq!(
                got.cloud.points,
                vec![[0.5, 0.0, 0.0], [1.5, -1.0, 0.25], [2.5, -2.0, 0.5]],
                "be {be} lists {lists}"
            );
            assert_eq!(got.cloud.normals, Some(vec![[0.0, 1.0, 0.0]; 3]));
        }
    }
}

#[test]
fn normals_need_all_three_components() {
    let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
        property float z\nproperty float nx\nproperty float ny\nend_header\n1 2 3 0 1\n";
    let got = load(text.as_bytes());
    assert_eq!(got.cloud.points, vec![[1.0, 2.0, 3.0]]);
    assert_eq!(got.cloud.normals, None);
}

#[test]
fn header_errors_name_the_line() {
    let text = "ply\nformat ascii 1.0\ncomment x\nelement vertex 1\nproperty float x\n\
        property float y\nproperty flot z\nend_header\n1 2 3\n";
    let err = read_bytes(text.as_bytes(), Some(CloudFormat::Ply)).unwrap_err();
    assert_eq!(err.to_string(), "PLY header line 7: property type 'flot' unknown");
    let cases = [
        ("plyx\n", 1),
        ("ply\nformat ascii 1.0\nelement vertex 1\n", 3),
        ("ply\nformat binary 1.0\nend_header\n", 2),
        ("ply\nproperty float x\nend_header\n", 2),
        ("ply\nformat ascii 1.0\nelement vertex -3\nend_header\n", 3),
        ("ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n", 4),
        ("ply\nelement vertex 1\nend_header\n", 3),
        ("ply\nformat ascii 1.0\nbogus\nend_header\n", 3),
    ];
    for (text, line) in cases {
        match read_bytes(text.as_bytes(), Some(CloudFormat::Ply)) {
            Err(CloudIoError::Header { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
            other => panic!("{text:?}: {other:?}"),
        }
    }
    let no_z = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
        end_header\n1 2\n";
    assert!(matches!(read_bytes(no_z.as_bytes(), None), Err(CloudIoError::MissingField { format: "PLY", field: "z" })));
    let no_vertex = "ply\nformat ascii 1.0\nelement face 0\nend_header\n";
    assert!(matches!(
        read_bytes(no_vertex.as_bytes(), None),
        Err(CloudIoError::MissingField { field: "element vertex", .. })
    ));
}

#[test]
fn data_errors_and_truncation() {
    let bad = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
        property float z\nend_header\n1 2 3\n4 five 6\n";
    let err = read_bytes(bad.as_bytes(), None).unwrap_err();
    assert!(matches!(err, CloudIoError::Data { line: Some(9), .. }), "{err}");
    assert!(err.to_string().contains("'five' is not a number"), "{err}");

    let short = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
        property float z\nend_header\n1 2 3\n4 5\n";
    let err = read_bytes(short.as_bytes(), None).unwrap_err();
    assert!(err.to_string().contains("ends in element 'vertex' 1 of 3"), "{err}");

    let mut bytes = Vec::new();
    write_ply(&mut bytes, &sample_cloud(10, true), None).unwrap();
    bytes.truncate(bytes.len() - 5);
    match read_bytes(&bytes, None) {
        Err(CloudIoError::Truncated { expected_bytes: 240, actual_bytes: 235, .. }) => {}
        other => panic!("{other:?}"),
    }
}

#[test]
fn huge_declared_counts_fail_fast_without_allocating() {
    let huge = "18446744073709551615";
    for enc in ["ascii", "binary_little_endian", "binary_big_endian"] {
        for list in ["", "property list uchar int l\n"] {
            let text = format!(
                "ply\nformat {enc} 1.0\nelement junk {huge}\nelement vertex {huge}\n\
                 property float x\nproperty float y\nproperty float z\n{list}end_header\n\
                 1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22\n"
            );
            let got = read_bytes(text.as_bytes(), None);
            assert!(
                matches!(got, Err(CloudIoError::Truncated { .. } | CloudIoError::Data { .. })),
                "{enc} {list:?}: {got:?}"
            );
        }
    }
    let list_before = "ply\nformat binary_little_endian 1.0\nelement e 4000000000\n\
        property list uint int l\nelement vertex 0\nproperty float x\nproperty float y\n\
        property float z\nend_header\n";
    let mut bytes = list_before.as_bytes().to_vec();
    bytes.extend_from_slice(&[0xff; 4]);
    assert!(matches!(read_bytes(&bytes, None), Err(CloudIoError::Truncated { .. })));
}
