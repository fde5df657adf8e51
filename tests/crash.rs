//! Crash safety: the real `grindvis serve` binary is killed with SIGKILL at random moments
//! while a client loops over Calibrate and PutWorkpiece calls. After every kill the stores
//! are opened directly: every acknowledged record is intact, no record is partial, and the
//! active calibration is the last acknowledged activation (or the activation in flight when
//! the process died, which may have reached the disk before its answer was sent).

#![cfg(unix)]

use std::collections::BTreeMap;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use grindvis_core::rng::Rng;
use grindvis_io::store::{CalibrationStore, WorkpieceStore};
use grindvis_service::proto;
use grindvis_service::proto::vision_service_client::VisionServiceClient;
use grindvis_synth::cell::{simulate_cell, CellParams};
use tonic::transport::Channel;

fn free_port() -> u16 {
    std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port()
}

fn spawn(data: &std::path::Path, port: u16) -> Child {
    Command::new(env!("CARGO_BIN_EXE_grindvis"))
        .args(["serve", "--listen", &format!("127.0.0.1:{port}"), "--metrics-listen", "", "--compute-threads", "2"])
        .arg("--data-dir")
        .arg(data)
        .env("RUST_LOG", "error")
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap()
}

async fn connect(port: u16) -> VisionServiceClient<Channel> {
    let t = Instant::now();
    loop {
        if let Ok(ch) = Channel::from_shared(format!("http://127.0.0.1:{port}")).unwrap().connect().await {
            let mut c = VisionServiceClient::new(ch);
            if c.list_workpieces(proto::ListWorkpiecesRequest {}).await.is_ok() {
                return c;
            }
        }
        assert!(t.elapsed() < Duration::from_secs(30), "server did not come up");
        tokio::time::sleep(Duration::from_millis(10)).await;
    }
}

fn calibrate_request(
    cell: &grindvis_synth::cell::SimulatedCell,
    activate: bool,
    note: String,
) -> proto::CalibrateRequest {
    proto::CalibrateRequest {
        activate,
        note,
        ..grindvis_service::wire::calibration::calibrate_request(cell.train.iter().map(|s| &s.observation))
    }
}

/// A small sample cloud (a box surface on a 1.5 mm grid) that differs per `n`.
fn sample(n: u64) -> proto::PointCloud {
    let mut xyz = Vec::new();
    let (a, b) = (60.0 + (n % 7) as f32, 40.0);
    let mut x = 0.0;
    while x <= a {
        let mut y = 0.0;
        while y <= b {
            xyz.extend_from_slice(&[x, y, 0.0, x, y, 20.0]);
            y += 1.5;
        }
        x += 1.5;
    }
    proto::PointCloud {
        source: Some(proto::point_cloud::Source::Points(proto::PackedPoints { xyz, ..Default::default() })),
        ..Default::default()
    }
}

#[derive(Debug, Clone)]
enum Op {
    Calibrate { note: String, activate: bool },
    Put { id: String, points: u64 },
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn sigkill_at_random_moments_loses_no_acknowledged_record() {
    let dir = std::env::temp_dir().join(format!("grindvis-crash-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let data = dir.join("data");
    let cell = simulate_cell(&CellParams { seed: 5, ..CellParams::default() });
    let kills: usize = std::env::var("GRINDVIS_CRASH_KILLS").ok().and_then(|s| s.parse().ok()).unwrap_or(50);
    let mut rng = Rng::new(2026);
    // What the server acknowledged: calibration note -> id, workpiece id -> points.
    let mut acked_cal: BTreeMap<String, String> = BTreeMap::new();
    let mut acked_wp: BTreeMap<String, u64> = BTreeMap::new();
    let mut last_active: Option<String> = None;
    let mut op_no = 0u64;
    let mut total_acked = 0usize;
    for kill in 0..kills {
        let port = free_port();
        let mut child = spawn(&data, port);
        let mut c = connect(port).await;
        let deadline = Instant::now() + Duration::from_millis(rng.range(30.0, 400.0) as u64);
        let mut in_flight: Option<Op> = None;
        // Send operations until the kill moment; the one running then is "in flight".
        while Instant::now() < deadline {
            op_no += 1;
            let op = if rng.uniform() < 0.6 {
                Op::Calibrate { note: format!("n{op_no}"), activate: rng.uniform() < 0.5 }
            } else {
                Op::Put { id: format!("wp-{}", op_no % 13), points: 0 }
            };
            in_flight = Some(op.clone());
            let left = deadline.saturating_duration_since(Instant::now());
            let call = async {
                match &op {
                    Op::Calibrate { note, activate } => c
                        .calibrate(calibrate_request(&cell, *activate, note.clone()))
                        .await
                        .map(|r| Op::Put { id: r.into_inner().calibration.unwrap_or_default().id, points: 0 }),
                    Op::Put { id, .. } => c
                        .put_workpiece(proto::PutWorkpieceRequest {
                            id: id.clone(),
                            sample: Some(sample(op_no)),
                            params: None,
                            ..Default::default()
                        })
                        .await
                        .map(|r| Op::Put { id: id.clone(), points: r.into_inner().sample_points }),
                }
            };
            match tokio::time::timeout(left, call).await {
                Ok(Ok(Op::Put { id, points })) => {
                    match &op {
                        Op::Calibrate { note, activate } => {
                            acked_cal.insert(note.clone(), id.clone());
                            if *activate {
                                last_active = Some(id);
                            }
                        }
                        Op::Put { .. } => {
                            acked_wp.insert(id, points);
                        }
                    }
                    total_acked += 1;
                    in_flight = None;
                }
                Ok(Ok(_)) => unreachable!(),
                Ok(Err(s)) => panic!("kill {kill}: the server refused {op:?}: {s}"),
                Err(_) => break, // the kill moment came while this call was running
            }
        }
        child.kill().unwrap(); // SIGKILL
        child.wait().unwrap();

        // Open the stores directly: nothing partial, everything acknowledged intact.
        let (cals, problems) = CalibrationStore::<proto::CalibrateResponse>::open(&data.join("calibrations")).unwrap();
        assert!(problems.is_empty(), "kill {kill}: unreadable calibration records {problems:?}");
        let (wps, problems) = WorkpieceStore::<proto::Workpiece>::open(&data.join("workpieces")).unwrap();
        assert!(problems.is_empty(), "kill {kill}: unreadable workpieces {problems:?}");
        let stored: BTreeMap<String, proto::Calibration> =
            cals.list().into_iter().filter_map(|r| r.calibration).map(|c| (c.id.clone(), c)).collect();
        for (note, id) in &acked_cal {
            let c = stored.get(id).unwrap_or_else(|| panic!("kill {kill}: acknowledged calibration {id} lost"));
            assert_eq!(&c.note, note, "kill {kill}: record {id} changed");
            assert_eq!(c.scanner_to_mount.len(), 16);
        }
        for (id, points) in &acked_wp {
            // A later put of the same id may have been in flight: then either version is fine.
            match (wps.get(id), &in_flight) {
                (Ok(w), _) if w.meta.sample_points == *points => {
                    let cloud = wps.load_sample(&w).unwrap();
                    assert_eq!(cloud.points() as u64, *points, "kill {kill}: sample of {id} damaged");
                }
                (Ok(_), Some(Op::Put { id: f, .. })) if f == id => {}
                (Err(_), Some(Op::Put { id: f, .. })) if f == id => {
                    panic!("kill {kill}: replacing {id} lost the acknowledged version")
                }
                (other, _) => panic!("kill {kill}: acknowledged workpiece {id} lost or wrong: {other:?}"),
            }
        }
        // An in-flight put that reached the disk is the truth from now on.
        if let Some(Op::Put { id, .. }) = &in_flight {
            if let Ok(w) = wps.get(id) {
                acked_wp.insert(id.clone(), w.meta.sample_points);
            }
        }
        let active = cals.active_id();
        let allowed_in_flight = matches!(&in_flight, Some(Op::Calibrate { activate: true, .. }));
        if active != last_active {
            assert!(
                allowed_in_flight && active.as_ref().is_some_and(|a| !acked_cal.values().any(|v| v == a)),
                "kill {kill}: active {active:?}, last acknowledged activation {last_active:?}, in flight {in_flight:?}"
            );
            // The in-flight activation reached the disk: it is now the truth.
            last_active = active;
        }
        drop(cals);
        drop(wps);
    }
    eprintln!(
        "{kills} SIGKILLs, {total_acked} acknowledged operations, {} calibrations, {} workpieces",
        acked_cal.len(),
        acked_wp.len()
    );
    assert!(total_acked > kills, "the loop must get work done between kills");
    // A final clean start serves everything.
    let port = free_port();
    let mut child = spawn(&data, port);
    let mut c = connect(port).await;
    let list = c.list_calibrations(proto::ListCalibrationsRequest {}).await.unwrap().into_inner();
    assert!(list.calibrations.len() >= acked_cal.len());
    child.kill().unwrap();
    child.wait().unwrap();
    std::fs::remove_dir_all(&dir).unwrap();
}
