//! `grindvis calibrate | transform | fit-sphere` end to end on files, in proto3 JSON.

use std::path::PathBuf;
use std::process::Command;

use grindvis_core::math::Pt3;
use grindvis_io::write_file;
use grindvis_service::proto;
use grindvis_synth::cell::{simulate_cell, CellParams};
use grindvis_synth::sphere::simulate_cap;

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_grindvis"))
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grindvis-clical-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn v3(p: &Pt3) -> proto::Vec3 {
    proto::Vec3 { x: p.x, y: p.y, z: p.z }
}

#[test]
fn calibrate_then_transform_through_the_cli() {
    let dir = tmp("roundtrip");
    let cell = simulate_cell(&CellParams::default());
    let req = proto::CalibrateRequest {
        note: "cli test".into(),
        ..grindvis_service::wire::calibration::calibrate_request(cell.train.iter().map(|s| &s.observation))
    };
    let req_path = dir.join("calibrate.json");
    std::fs::write(&req_path, serde_json::to_string(&req).unwrap()).unwrap();
    let out_path = dir.join("calibration.json");
    let out = bin().args(["calibrate", "--request"]).arg(&req_path).arg("--output").arg(&out_path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let said = String::from_utf8_lossy(&out.stderr);
    assert!(said.contains("predicted over the working volume") && said.contains("weak direction:"), "{said}");
    assert!(said.contains("poses to add") && said.contains("    6. joints ["), "six poses are printed: {said}");
    let text = std::fs::read_to_string(&out_path).unwrap();
    // The proto3 JSON names the contract fixes.
    for key in [
        "scannerToMount",
        "scannerToMountCoarse",
        "mdhDeltas",
        "dAlphaDeg",
        "dAMm",
        "dDMm",
        "dThetaDeg",
        "identifiability",
    ] {
        assert!(text.contains(key), "missing {key}");
    }
    let resp: proto::CalibrateResponse = serde_json::from_str(&text).unwrap();
    assert_eq!(resp.identifiability.as_ref().unwrap().rank, 21);
    assert_eq!(resp.residuals_mm.len(), 54);
    assert!(resp.fit.as_ref().unwrap().mean_mm < 0.1);
    // The poses printed are in the response, reachable within the joint limits.
    assert_eq!(resp.suggested_poses.len(), 6);
    for p in &resp.suggested_poses {
        cell.model.check_joints(&p.joints.as_ref().unwrap().joints_deg).unwrap();
        assert!(p.predicted_max_mm > 0.0 && p.sphere_base.is_some());
    }
    assert!(resp.predicted.as_ref().unwrap().mean_mm > 0.0);

    // Transform a held-out sphere center through the CLI: it lands on the tracker's reading.
    let h = &cell.held_out[7];
    let treq = proto::TransformRequest {
        joints: Some(proto::JointState { joints_deg: h.observation.joints_deg.clone() }),
        points: vec![v3(&h.observation.center_scanner)],
        normals: vec![proto::Vec3 { x: 0.0, y: 0.0, z: -2.0 }],
        calibration_id: String::new(),
    };
    let treq_path = dir.join("transform.json");
    std::fs::write(&treq_path, serde_json::to_string(&treq).unwrap()).unwrap();
    let out =
        bin().args(["transform", "--calibration"]).arg(&out_path).arg("--request").arg(&treq_path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let tresp: proto::TransformResponse = serde_json::from_slice(&out.stdout).unwrap();
    let p = &tresp.points[0];
    let t = h.observation.center_base;
    let err = ((p.x - t.x).powi(2) + (p.y - t.y).powi(2) + (p.z - t.z).powi(2)).sqrt();
    assert!(err < 0.3, "held-out center off by {err} mm");
    let n = &tresp.normals[0];
    assert!(((n.x * n.x + n.y * n.y + n.z * n.z).sqrt() - 1.0).abs() < 1e-9, "normals come back unit");
    assert_eq!(tresp.scanner_to_base.len(), 16);

    // Wrong joint count: exit 2 and the field is named.
    let mut bad = treq.clone();
    bad.joints = Some(proto::JointState { joints_deg: vec![0.0; 4] });
    std::fs::write(&treq_path, serde_json::to_string(&bad).unwrap()).unwrap();
    let out =
        bin().args(["transform", "--calibration"]).arg(&out_path).arg("--request").arg(&treq_path).output().unwrap();
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("joints.jointsDeg") && err.contains("expected 6"), "{err}");
}

#[test]
fn fit_sphere_prints_the_center() {
    let dir = tmp("fit");
    let c = Pt3::new(12.0, -8.0, 405.0);
    let pts = simulate_cap(c, 19.05, 5000, 0.03, 0.005, 3);
    let path = dir.join("sphere.ply");
    write_file(&path, &grindvis_core::cloud::PointCloud::from_points(pts)).unwrap();
    let out = bin().args(["fit-sphere", "--radius", "19.05", "--cloud"]).arg(&path).output().unwrap();
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r: proto::SphereFitResult = serde_json::from_slice(&out.stdout).unwrap();
    let ce = r.center.unwrap();
    let err = ((ce.x - c.x).powi(2) + (ce.y - c.y).powi(2) + (ce.z - c.z).powi(2)).sqrt();
    assert!(err < 0.01, "center off by {err} mm");
    // A flat patch is no sphere: exit 2 with the reason.
    let flat: Vec<[f32; 3]> = (0..2000).map(|i| [(i % 50) as f32 * 0.5, (i / 50) as f32 * 0.5, 400.0]).collect();
    write_file(&path, &grindvis_core::cloud::PointCloud::from_points(flat)).unwrap();
    let out = bin().args(["fit-sphere", "--cloud"]).arg(&path).output().unwrap();
    assert_eq!(out.status.code(), Some(2), "{}", String::from_utf8_lossy(&out.stdout));
}
