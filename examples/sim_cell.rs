//! Writes a CalibrateRequest and a TransformRequest from the simulated cell
//! (`grindvis_synth::cell`, the paper's design) as proto3 JSON, to try the CLI with:
//!
//! ```sh
//! cargo run --release --example sim_cell -- deploy/examples
//! grindvis calibrate --request deploy/examples/calibrate-request.json --output cal.json
//! grindvis transform --calibration cal.json --request deploy/examples/transform-request.json
//! ```

use grindvis_core::math::Pt3;
use grindvis_service::proto;
use grindvis_synth::cell::{simulate_cell, CellParams};

fn v3(p: &Pt3) -> proto::Vec3 {
    proto::Vec3 { x: p.x, y: p.y, z: p.z }
}

fn main() -> anyhow::Result<()> {
    let dir = std::path::PathBuf::from(std::env::args().nth(1).unwrap_or_else(|| ".".into()));
    std::fs::create_dir_all(&dir)?;
    let cell = simulate_cell(&CellParams::default());
    let req = proto::CalibrateRequest {
        sphere_radius_mm: 19.05,
        note: "simulated cell: 9 positions x 6 orientations".into(),
        ..grindvis_service::wire::calibration::calibrate_request(cell.train.iter().map(|s| &s.observation))
    };
    std::fs::write(dir.join("calibrate-request.json"), serde_json::to_string_pretty(&req)? + "\n")?;
    let h = &cell.held_out[0];
    let treq = proto::TransformRequest {
        joints: Some(proto::JointState { joints_deg: h.observation.joints_deg.clone() }),
        points: vec![v3(&h.observation.center_scanner)],
        normals: vec![proto::Vec3 { x: 0.0, y: 0.0, z: -1.0 }],
        calibration_id: String::new(),
    };
    std::fs::write(dir.join("transform-request.json"), serde_json::to_string_pretty(&treq)? + "\n")?;
    println!(
        "wrote {}/calibrate-request.json ({} observations) and transform-request.json (tracker says {:.3} {:.3} {:.3})",
        dir.display(),
        req.observations.len(),
        h.observation.center_base.x,
        h.observation.center_base.y,
        h.observation.center_base.z
    );
    Ok(())
}
