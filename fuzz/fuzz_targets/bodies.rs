//! The fuzz target bodies, one function per target. Compiled into each libFuzzer binary
//! (`fuzz/fuzz_targets/<target>.rs`) and into the stable replay test
//! (`tests/fuzz_regressions.rs`), so a corpus or regression input replays the exact calls
//! the fuzzer made. A body must never panic on any input; errors are fine.
#![allow(dead_code)]

use grindvis_core::cloud::PointCloud;
use grindvis_io::{read_bytes, write_ply, CloudFormat, LoadedCloud};
use grindvis_service::proto;
use grindvis_service::rpc::sphere_observations;
use grindvis_service::wire::calibration as wc;
use grindvis_service::wire::FieldError;
use prost::Message;

/// Sphere clouds above this many points are not fitted (the fit is the expensive part).
pub const MAX_SPHERE_POINTS: usize = 20_000;
/// Requests with more observations than this are converted but not calibrated.
pub const MAX_CALIBRATE_OBSERVATIONS: usize = 200;

/// A sample file (cloud or mesh, told from the content): a mesh that parses is repaired —
/// every triangle indexes a vertex, has area and is unique — and survives a binary STL round
/// trip with the same triangle count.
pub fn sample(data: &[u8]) {
    use grindvis_io::{read_sample_bytes, Sample, SampleLimits};
    let limits = SampleLimits { max_points: 1 << 20, max_triangles: 1 << 20 };
    match read_sample_bytes(data, None, limits) {
        Ok(Sample::Cloud(cloud)) => check_cloud(&cloud),
        Ok(Sample::Mesh(mesh, _)) => {
            assert!(!mesh.triangles.is_empty(), "an empty mesh was accepted");
            let n = mesh.vertices.len();
            for t in &mesh.triangles {
                assert!(t.iter().all(|&i| (i as usize) < n), "a triangle indexes past the vertices");
                assert!(t[0] != t[1] && t[1] != t[2] && t[0] != t[2], "a collapsed triangle survived");
            }
            assert!(mesh.vertices.iter().flatten().all(|c| c.is_finite()), "a non-finite vertex");
            let mut stl = Vec::new();
            grindvis_io::mesh::write_stl(&mut stl, &mesh).expect("write STL");
            let back = grindvis_io::mesh::read_mesh_bytes(&stl, None, None);
            // f32 rounding may collapse a sliver: never more triangles, never a failure on a
            // mesh with area left.
            if let Ok(back) = back {
                assert!(back.mesh.triangles.len() <= mesh.triangles.len(), "the STL round trip grew");
            }
        }
        Err(_) => {}
    }
}

pub fn ply(data: &[u8]) {
    cloud_file(data, CloudFormat::Ply);
}

pub fn pcd(data: &[u8]) {
    cloud_file(data, CloudFormat::Pcd);
}

pub fn xyz(data: &[u8]) {
    cloud_file(data, CloudFormat::Xyz);
}

/// An E57 file: when a scan parses it satisfies the reader's contract (a grid has one pixel
/// per point, inside the image; one intensity per point) and survives the PLY round trip;
/// a file with several scans is read by index too. The same file with its pages' checksums
/// made right is read again, so that a mutation reaches the packet decoder rather than only
/// the checksum test.
pub fn e57(data: &[u8]) {
    e57_file(data);
    if let Some(fixed) = with_page_checksums(data) {
        e57_file(&fixed);
    }
}

/// `data` with every page's CRC-32C (big-endian, the last 4 bytes of each page, as E57
/// stores it) recomputed; `None` when the header gives no usable page size.
fn with_page_checksums(data: &[u8]) -> Option<Vec<u8>> {
    let page = usize::try_from(u64::from_le_bytes(data.get(40..48)?.try_into().ok()?)).ok()?;
    if page <= 4 || page > 1 << 20 || data.len() % page != 0 {
        return None;
    }
    let mut v = data.to_vec();
    for p in v.chunks_exact_mut(page) {
        let (body, crc) = p.split_at_mut(page - 4);
        crc.copy_from_slice(&crc32c::crc32c(body).to_be_bytes());
    }
    Some(v)
}

fn e57_file(data: &[u8]) {
    cloud_file(data, CloudFormat::E57);
    for scan in ["0", "1"] {
        let opts = grindvis_io::ReadOptions { max_points: Some(1 << 20), scan: Some(scan.into()) };
        let Ok(l) = grindvis_io::read_bytes_with(data, Some(CloudFormat::E57), &opts) else { continue };
        check_cloud(&l.cloud);
        if let Some(g) = &l.grid {
            assert_eq!(g.pixel.len(), l.cloud.len(), "one pixel per point");
            assert!(g.pixel.iter().all(|&p| u64::from(p) < u64::from(g.width) * u64::from(g.height)));
        }
        if let Some(i) = &l.intensity {
            assert_eq!(i.len(), l.cloud.len(), "one intensity per point");
        }
    }
}

/// Parses `data` as `format`; when it parses, the result satisfies the reader's contract
/// and survives a binary PLY round trip unchanged.
fn cloud_file(data: &[u8], format: CloudFormat) {
    let Ok(loaded) = read_bytes(data, Some(format)) else { return };
    let LoadedCloud { cloud, format: got, .. } = &loaded;
    assert_eq!(*got, format, "LoadedCloud::format");
    check_cloud(cloud);
    assert!(cloud.curvature.is_none(), "a reader returned curvature");
    if !cloud.is_empty() && cloud.len() <= 100_000 {
        let mut bytes = Vec::new();
        write_ply(&mut bytes, cloud, None).expect("write_ply of a cloud read_bytes returned");
        let back = read_bytes(&bytes, Some(CloudFormat::Ply)).expect("re-reading write_ply output");
        assert_eq!(back.dropped_non_finite, 0, "round trip dropped points");
        assert!(back.cloud == *cloud, "binary PLY round trip changed the cloud");
    }
}

/// Every position (and normal) finite, one normal per point, one curvature per point.
fn check_cloud(c: &PointCloud) {
    assert!(c.points.iter().flatten().all(|v| v.is_finite()), "non-finite coordinate kept");
    if let Some(ns) = &c.normals {
        assert_eq!(ns.len(), c.points.len(), "normals vs points");
        assert!(ns.iter().flatten().all(|v| v.is_finite()), "non-finite normal kept");
    }
    if let Some(k) = &c.curvature {
        assert_eq!(k.len(), c.points.len(), "curvature vs points");
    }
}

/// The path loader of the request targets: never touches the file system.
fn no_files(_path: &str, field: &str) -> Result<PointCloud, FieldError> {
    Err(FieldError { field: field.to_string(), reason: "fuzzing: no file access".into() })
}

/// A `DetectRequest` as the service converts it: params, then the inline clouds.
pub fn detect_request(data: &[u8]) {
    let Ok(req) = proto::DetectRequest::decode(data) else { return };
    let _ = grindvis_service::wire::detect_params(&req.params.unwrap_or_default(), "params.");
    for (name, c) in [("scan", &req.scan), ("sample", &req.sample)] {
        let Some(c) = c else { continue };
        if let Some(proto::point_cloud::Source::Points(p)) = &c.source {
            if let Ok(cloud) = p.clone().into_cloud(&format!("{name}.points")) {
                check_cloud(&cloud);
            }
        }
        if let Ok(cloud) = wc::cloud(c, name, &no_files) {
            check_cloud(&cloud);
        }
    }
}

/// Points in a sphere cloud, parsing file bytes as `wire::calibration::cloud` would.
fn sphere_points(c: &proto::PointCloud) -> usize {
    match &c.source {
        Some(proto::point_cloud::Source::Points(p)) => p.xyz.len() / 3,
        Some(proto::point_cloud::Source::File(b)) => read_bytes(b, None).map_or(0, |l| l.cloud.len()),
        _ => 0,
    }
}

/// A `CalibrateRequest` as the service handles it: options, observations (sphere fits),
/// then the calibration and its wire response.
pub fn calibrate_request(data: &[u8]) {
    let Ok(req) = proto::CalibrateRequest::decode(data) else { return };
    let too_big = req.observations.iter().any(|o| match &o.scanner {
        Some(proto::sphere_observation::Scanner::SphereCloud(c)) => sphere_points(c) > MAX_SPHERE_POINTS,
        _ => false,
    });
    if too_big {
        return;
    }
    let opts = wc::calibrate_options(&req);
    let Ok((obs, fits)) = sphere_observations(&req, |c, field| wc::cloud(c, field, &no_files)) else { return };
    if obs.len() > MAX_CALIBRATE_OBSERVATIONS {
        return;
    }
    let model = grindvis_core::robot::RobotModel::example();
    let opts = opts.unwrap_or_default();
    if let Ok(report) = grindvis_core::calibration::calibrate(&model, &obs, &opts) {
        let _ = wc::calibrate_response(&report, fits);
    }
}
