//! Tests of `mesh.rs`.

use super::*;

fn data(name: &str) -> Vec<u8> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data").join(name);
    std::fs::read(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn reads_the_trimesh_stl_parts() {
    for (name, verts, tris) in [
        ("idler_riser.STL", 782, 1572),
        ("featuretype.STL", 1722, 3476),
        ("angle_block.STL", 352, 704),
        ("plate_holes.STL", 618, 1252),
        ("octagonal_pocket.stl", 1631, 3262),
    ] {
        let mesh = read_stl(&data(name)).unwrap();
        assert_eq!(mesh.vertices.len(), verts, "{name}");
        assert_eq!(mesh.triangles.len(), tris, "{name}");
        assert!(mesh.is_closed_and_consistent(), "{name}");
        assert!(mesh.signed_volume() > 0.0, "{name}");
    }
}

#[test]
fn ascii_stl_and_errors() {
    let text = b"solid t\nfacet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 1 0\n endloop\nendfacet\nfacet normal 0 0 1\n outer loop\n  vertex 1 0 0\n  vertex 1 1 0\n  vertex 0 1 0\n endloop\nendfacet\nendsolid t\n";
    let m = read_stl(text).unwrap();
    assert_eq!((m.vertices.len(), m.triangles.len()), (4, 2));
    assert!(matches!(read_stl(b"solid x\n vertex 1 2\n"), Err(MeshError::Parse { line: 2, .. })));
    assert!(matches!(read_stl(&[0u8; 10]), Err(MeshError::Truncated { .. })));
    let mut short = vec![0u8; 84];
    short[80] = 5;
    assert!(matches!(read_stl(&short), Err(MeshError::Truncated { triangles: 5, .. })));
    let mut nan = vec![0u8; 134];
    nan[80] = 1;
    nan[96..100].copy_from_slice(&f32::NAN.to_le_bytes());
    assert!(matches!(read_stl(&nan), Err(MeshError::NonFinite(0))));
}

#[test]
fn obj_faces_polygons_and_negative_indices() {
    let text = b"# quad + triangle\nv 0 0 0\nv 1 0 0\nv 1 1 0\nv 0 1 0\nvt 0 0\nf 1/1 2/1 3/1 4/1\nv 0 0 1\nf -1//1 -5/2/1 -4\n";
    let m = read_obj(text).unwrap();
    assert_eq!(m.vertices.len(), 5);
    assert_eq!(m.triangles.len(), 3);
    assert!(m.triangles.contains(&[4, 0, 1]) || m.triangles.contains(&[4, 1, 0]));
    assert!(matches!(read_obj(b"v 0 0 0\nf 1 2 3\n"), Err(MeshError::IndexOutOfRange { line: 2, .. })));
    assert!(matches!(read_obj(b"v 0 0 0\nf 0 1 1\n"), Err(MeshError::IndexOutOfRange { .. })));
    assert!(matches!(read_obj(b"v 0 x 0\n"), Err(MeshError::Parse { line: 1, .. })));
    assert!(matches!(read_obj(b"v 0 0 0\n"), Err(MeshError::Empty)));
}

/// A unit cube as six quads, in the three PLY encodings, with an extra vertex property and
/// a face property before the index list; optionally with the faces before the vertices.
fn cube_ply(encoding: &str, faces_first: bool) -> Vec<u8> {
    let v: [[f32; 3]; 8] = [
        [0., 0., 0.],
        [1., 0., 0.],
        [1., 1., 0.],
        [0., 1., 0.],
        [0., 0., 1.],
        [1., 0., 1.],
        [1., 1., 1.],
        [0., 1., 1.],
    ];
    // Outward (counter-clockwise seen from outside) quads.
    let f: [[i32; 4]; 6] = [[0, 3, 2, 1], [4, 5, 6, 7], [0, 1, 5, 4], [2, 3, 7, 6], [1, 2, 6, 5], [0, 4, 7, 3]];
    let vh = "element vertex 8\nproperty float x\nproperty float y\nproperty float z\nproperty uchar confidence\n";
    let fh = "element face 6\nproperty ushort flags\nproperty list uchar int vertex_indices\n";
    let (a, b) = if faces_first { (fh, vh) } else { (vh, fh) };
    let mut out = format!("ply\nformat {encoding} 1.0\ncomment cube\n{a}{b}end_header\n").into_bytes();
    let be = encoding == "binary_big_endian";
    let mut verts = Vec::new();
    let mut faces = Vec::new();
    for p in &v {
        if encoding == "ascii" {
            verts.extend(format!("{} {} {} 7\n", p[0], p[1], p[2]).bytes());
        } else {
            for c in p {
                verts.extend(if be { c.to_be_bytes() } else { c.to_le_bytes() });
            }
            verts.push(7);
        }
    }
    for q in &f {
        if encoding == "ascii" {
            faces.extend(format!("3 4 {} {} {} {}\n", q[0], q[1], q[2], q[3]).bytes());
        } else {
            faces.extend(if be { 3u16.to_be_bytes() } else { 3u16.to_le_bytes() });
            faces.push(4);
            for i in q {
                faces.extend(if be { i.to_be_bytes() } else { i.to_le_bytes() });
            }
        }
    }
    if faces_first {
        out.extend(faces);
        out.extend(verts);
    } else {
        out.extend(verts);
        out.extend(faces);
    }
    out
}

#[test]
fn ply_meshes_in_every_encoding_and_order() {
    for enc in ["ascii", "binary_little_endian", "binary_big_endian"] {
        for faces_first in [false, true] {
            let m = read_ply(&cube_ply(enc, faces_first)).unwrap_or_else(|e| panic!("{enc} {faces_first}: {e}"));
            assert_eq!((m.vertices.len(), m.triangles.len()), (8, 12), "{enc} {faces_first}");
            assert!(m.is_closed_and_consistent(), "{enc} {faces_first}");
            assert!((m.signed_volume() - 1.0).abs() < 1e-9, "{enc} {faces_first}: {}", m.signed_volume());
        }
    }
}

#[test]
fn ply_mesh_errors() {
    let bad_index = String::from_utf8(cube_ply("ascii", false)).unwrap().replace("3 4 0 3 2 1", "3 4 0 3 2 9");
    let e = read_ply(bad_index.as_bytes()).unwrap_err();
    assert!(e.to_string().contains("refers to vertex 9, but there are 8 vertices"), "{e}");
    let no_list = String::from_utf8(cube_ply("ascii", false)).unwrap().replace("vertex_indices", "corners");
    assert!(read_ply(no_list.as_bytes()).unwrap_err().to_string().contains("vertex_indices"));
    let mut short = cube_ply("binary_little_endian", false);
    short.truncate(short.len() - 3);
    assert!(matches!(read_ply(&short), Err(MeshError::Ply(crate::CloudIoError::Truncated { .. }))));
    let points_only = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n";
    assert!(matches!(read_ply(points_only), Err(MeshError::Empty)));
}

/// trimesh's Stanford bunny (tests/data/README.md): 8 171 vertices, 8 146 after merging
/// duplicates; not watertight (holes in the base), but consistently oriented outward.
#[test]
fn reads_the_trimesh_bunny() {
    let m = read_ply(&data("bunny.ply")).unwrap();
    assert_eq!(m.vertices.len(), 8146);
    assert!(m.triangles.len() > 16_000, "{}", m.triangles.len());
    assert!(!m.is_closed_and_consistent());
    assert!(m.signed_volume() > 0.0);
    let longest = (0..3)
        .map(|d| {
            let (lo, hi) =
                m.vertices.iter().fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v[d]), hi.max(v[d])));
            hi - lo
        })
        .fold(0.0, f64::max);
    assert!((longest - 0.155).abs() < 0.005, "longest side {longest} m");
}

#[test]
fn the_format_is_told_from_the_content() {
    let cube = TriMesh::cuboid([2.0, 1.0, 1.0]);
    let mut stl = Vec::new();
    write_stl(&mut stl, &cube).unwrap();
    assert_eq!(MeshFormat::sniff(&stl), Some(MeshFormat::Stl));
    assert_eq!(read_stl(&stl).unwrap().triangles.len(), 12);
    let ascii = b"solid x\nfacet normal 0 0 1\n outer loop\n  vertex 0 0 0\n  vertex 1 0 0\n  vertex 0 1 0\n endloop\nendfacet\nendsolid x\n";
    assert_eq!(MeshFormat::sniff(ascii), Some(MeshFormat::Stl));
    assert_eq!(
        MeshFormat::sniff(b"# exported\nmtllib part.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n"),
        Some(MeshFormat::Obj)
    );
    assert_eq!(MeshFormat::sniff(&cube_ply("binary_little_endian", false)), Some(MeshFormat::Ply));
    // Clouds are no meshes: a PLY without faces, a PCD, ASCII XYZ.
    let points_only = b"ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\nproperty float z\nend_header\n0 0 0\n";
    assert_eq!(MeshFormat::sniff(points_only), None);
    assert_eq!(MeshFormat::sniff(b"VERSION .7\nFIELDS x y z\n"), None);
    assert_eq!(MeshFormat::sniff(b"1.0 2.0 3.0\n4 5 6\n"), None);
    let e = read_mesh_bytes(b"1.0 2.0 3.0\n", None, None).unwrap_err();
    assert!(e.to_string().contains("not STL, OBJ or a PLY with faces"), "{e}");
}
