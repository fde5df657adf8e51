//! The gRPC service over loopback with the generated tonic client: every RPC's happy path
//! checked against the library and ground truth, each error code from a real bad request,
//! restart on the same data directory, rollback, health and reflection.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Duration;

use grindvis_core::inspect::{detect, DetectParams};
use grindvis_core::registration::SampleModel;
use grindvis_service::config::ServiceConfig;
use grindvis_service::proto;
use grindvis_service::proto::vision_service_client::VisionServiceClient;
use grindvis_service::{serve, State};
use grindvis_synth::cell::{simulate_cell, CellParams};
use grindvis_synth::{builtin_part, generate, Scene, SceneParams};
use tonic::transport::Channel;
use tonic::Code;

mod http;
use http::http_get;

struct Server {
    addr: SocketAddr,
    state: Arc<State>,
    stop: Option<tokio::sync::oneshot::Sender<()>>,
    handle: tokio::task::JoinHandle<()>,
}

impl Server {
    async fn start(config: ServiceConfig) -> Self {
        let (state, problems) = State::open(config).expect("state");
        assert!(problems.is_empty(), "{problems:?}");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let state = Arc::new(state);
        let st = Arc::clone(&state);
        let handle = tokio::spawn(async move {
            serve(st, listener, async {
                let _ = rx.await;
            })
            .await
            .expect("serve");
        });
        Self { addr, state, stop: Some(tx), handle }
    }

    async fn client(&self) -> VisionServiceClient<Channel> {
        let ch = Channel::from_shared(format!("http://{}", self.addr)).unwrap().connect().await.unwrap();
        VisionServiceClient::new(ch).max_decoding_message_size(256 << 20).max_encoding_message_size(256 << 20)
    }

    async fn stop(mut self) {
        if let Some(tx) = self.stop.take() {
            let _ = tx.send(());
        }
        tokio::time::timeout(Duration::from_secs(30), self.handle).await.expect("drained in time").unwrap();
    }
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("grindvis-svc-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    d
}

fn config(dir: &Path) -> ServiceConfig {
    ServiceConfig { data_dir: dir.to_path_buf(), metrics_listen: None, compute_threads: 2, ..ServiceConfig::default() }
}

fn packed(c: &grindvis_core::cloud::PointCloud) -> proto::PointCloud {
    grindvis_service::wire::calibration::inline_cloud(c)
}

fn path_cloud(p: &str) -> proto::PointCloud {
    proto::PointCloud { source: Some(proto::point_cloud::Source::Path(p.to_string())), ..Default::default() }
}

fn scene(seed: u64) -> Scene {
    generate(&builtin_part(), &SceneParams::with_seed(seed))
}

fn calibrate_request(activate: bool, note: &str) -> proto::CalibrateRequest {
    let cell = simulate_cell(&CellParams::default());
    proto::CalibrateRequest {
        activate,
        note: note.into(),
        ..grindvis_service::wire::calibration::calibrate_request(cell.train.iter().map(|s| &s.observation))
    }
}

fn code<T: std::fmt::Debug>(r: Result<tonic::Response<T>, tonic::Status>) -> (Code, String) {
    match r {
        Ok(v) => panic!("expected an error, got {v:?}"),
        Err(s) => (s.code(), s.message().to_string()),
    }
}

const JOINTS: [f64; 6] = [5.0, -20.0, 35.0, 40.0, 0.0, 0.0];

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn every_rpc_against_the_library_and_ground_truth() {
    let dir = tmp("happy");
    let server = Server::start(config(&dir)).await;
    let mut c = server.client().await;
    let sc = scene(7);

    // Workpiece library.
    let wp = c
        .put_workpiece(proto::PutWorkpieceRequest {
            id: "cast-7".into(),
            sample: Some(packed(&sc.sample)),
            params: None,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(wp.sample_points, sc.sample.len() as u64);
    assert!(wp.created.is_some());
    assert_eq!(c.get_workpiece(proto::GetWorkpieceRequest { id: "cast-7".into() }).await.unwrap().into_inner(), wp);
    let list = c.list_workpieces(proto::ListWorkpiecesRequest {}).await.unwrap().into_inner();
    assert_eq!(list.workpieces.len(), 1);

    // Detect through the service returns what the library returns.
    let resp = c
        .detect(proto::DetectRequest { workpiece: "cast-7".into(), scan: Some(packed(&sc.scan)), ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    let params = DetectParams::default();
    let model = SampleModel::build(&sc.sample, &params.registration).unwrap();
    let lib = detect(&model, &sc.scan, &params).unwrap();
    assert_eq!(resp.targets.len(), lib.targets.len());
    assert!(!resp.targets.is_empty());
    for (t, l) in resp.targets.iter().zip(&lib.targets) {
        assert_eq!(t.path.len(), l.path.len());
        for (p, q) in t.path.iter().zip(&l.path) {
            let pos = p.position.unwrap();
            let d = ((pos.x - q.position.x).powi(2) + (pos.y - q.position.y).powi(2) + (pos.z - q.position.z).powi(2))
                .sqrt();
            assert!(d < 1e-6, "service and library disagree by {d} mm");
        }
        assert!(t.path_base.is_empty(), "no joints, no base-frame path");
    }
    let reg = resp.registration.unwrap();
    assert!(reg.fitness > 0.9 && reg.sample_to_scan.len() == 16);

    // A gross tracker reading is dropped and named; the pose suggestions come back.
    let mut gross = proto::CalibrateRequest { suggest_poses: 3, ..calibrate_request(false, "gross") };
    gross.observations[11].center_base.as_mut().unwrap().z += 4.0;
    let g = c.calibrate(gross).await.unwrap().into_inner();
    assert_eq!(g.dropped.len(), 1);
    assert_eq!((g.dropped[0].index, g.dropped[0].label.as_str()), (11, "P2-O6"));
    assert!((g.dropped[0].residual_mm - 4.0).abs() < 0.5, "{:?}", g.dropped);
    assert_eq!(g.suggested_poses.len(), 3);
    assert!(g.predicted.unwrap().max_mm > 0.0 && !g.weak_directions.is_empty());

    // Calibrate (activate) and the history.
    let cal = c.calibrate(calibrate_request(true, "commissioning")).await.unwrap().into_inner();
    let cal_id = cal.calibration.as_ref().unwrap().id.clone();
    assert!(cal.calibration.as_ref().unwrap().active);
    assert_eq!(cal.identifiability.unwrap().rank, 21);
    assert!(cal.fit.unwrap().mean_mm < 0.1);
    let hist = c.list_calibrations(proto::ListCalibrationsRequest {}).await.unwrap().into_inner();
    assert_eq!(hist.calibrations.len(), 2);
    assert_eq!(hist.calibrations.iter().filter(|h| h.note == "commissioning").count(), 1);
    let active = c.get_calibration(proto::GetCalibrationRequest { id: String::new() }).await.unwrap().into_inner();
    assert_eq!(active.id, cal_id);

    // Transform equals the library's Transform with the stored calibration.
    let pts = vec![proto::Vec3 { x: 1.0, y: -2.0, z: 400.0 }];
    let nrm = vec![proto::Vec3 { x: 0.0, y: 0.0, z: -1.0 }];
    let tr = c
        .transform(proto::TransformRequest {
            joints: Some(proto::JointState { joints_deg: JOINTS.to_vec() }),
            points: pts.clone(),
            normals: nrm.clone(),
            calibration_id: String::new(),
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(tr.calibration_id, cal_id);
    let dom = grindvis_service::wire::calibration::calibration_from_proto(&active, "").unwrap();
    let robot = grindvis_core::robot::RobotModel::example();
    let (lp, ln, _) = grindvis_core::calibration::transform_points(
        &robot,
        &dom,
        &JOINTS,
        &[grindvis_core::math::Pt3::new(1.0, -2.0, 400.0)],
        &[grindvis_core::math::Vec3::new(0.0, 0.0, -1.0)],
    )
    .unwrap();
    let (p, n) = (tr.points[0], tr.normals[0]);
    assert!((p.x - lp[0].x).abs() < 1e-9 && (p.y - lp[0].y).abs() < 1e-9 && (p.z - lp[0].z).abs() < 1e-9);
    assert!((n.x - ln[0].x).abs() < 1e-12 && (n.z - ln[0].z).abs() < 1e-12);
    // A large Transform (run on the compute pool) gives the same answer point by point.
    let many: Vec<proto::Vec3> =
        (0..30_000).map(|i| proto::Vec3 { x: f64::from(i % 200) - 100.0, y: f64::from(i / 200), z: 400.0 }).collect();
    let big = c
        .transform(proto::TransformRequest {
            joints: Some(proto::JointState { joints_deg: JOINTS.to_vec() }),
            points: many.clone(),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(big.points.len(), many.len());
    let as_pts: Vec<_> = many.iter().map(|v| grindvis_core::math::Pt3::new(v.x, v.y, v.z)).collect();
    let (lbig, _, _) = grindvis_core::calibration::transform_points(&robot, &dom, &JOINTS, &as_pts, &[]).unwrap();
    for (w, l) in big.points.iter().zip(&lbig) {
        assert!((w.x - l.x).abs() < 1e-9 && (w.y - l.y).abs() < 1e-9 && (w.z - l.z).abs() < 1e-9);
    }

    // Detect with joints: path_base is Transform of the scanner-frame path.
    let resp = c
        .detect(proto::DetectRequest {
            workpiece: "cast-7".into(),
            scan: Some(packed(&sc.scan)),
            joints: Some(proto::JointState { joints_deg: JOINTS.to_vec() }),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(resp.calibration_id, cal_id);
    let t0 = &resp.targets[0];
    assert_eq!(t0.path_base.len(), t0.path.len());
    let tr = c
        .transform(proto::TransformRequest {
            joints: Some(proto::JointState { joints_deg: JOINTS.to_vec() }),
            points: t0.path.iter().map(|p| p.position.unwrap()).collect(),
            normals: t0.path.iter().map(|p| p.normal.unwrap()).collect(),
            calibration_id: cal_id.clone(),
        })
        .await
        .unwrap()
        .into_inner();
    for (b, (tp, tn)) in t0.path_base.iter().zip(tr.points.iter().zip(&tr.normals)) {
        let (bp, bn) = (b.position.unwrap(), b.normal.unwrap());
        assert!((bp.x - tp.x).abs() < 1e-9 && (bp.y - tp.y).abs() < 1e-9 && (bp.z - tp.z).abs() < 1e-9);
        assert!((bn.x - tn.x).abs() < 1e-9 && (bn.y - tn.y).abs() < 1e-9 && (bn.z - tn.z).abs() < 1e-9);
    }

    // Detect with an ad hoc sample and a scan by path inside the scan directory.
    grindvis_io::write_file(&dir.join("scans/scan-7.ply"), &sc.scan).unwrap();
    let adhoc = c
        .detect(proto::DetectRequest {
            sample: Some(packed(&sc.sample)),
            scan: Some(path_cloud("scan-7.ply")),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(adhoc.targets.len(), lib.targets.len());

    // Delete.
    c.delete_workpiece(proto::DeleteWorkpieceRequest { id: "cast-7".into() }).await.unwrap();
    let (k, _) = code(c.get_workpiece(proto::GetWorkpieceRequest { id: "cast-7".into() }).await);
    assert_eq!(k, Code::NotFound);
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn each_error_code_from_a_real_bad_request() {
    let dir = tmp("errors");
    let server = Server::start(ServiceConfig { max_points: 400_000, ..config(&dir) }).await;
    let mut c = server.client().await;
    let sc = scene(8);
    c.put_workpiece(proto::PutWorkpieceRequest {
        id: "p".into(),
        sample: Some(packed(&sc.sample)),
        params: None,
        ..Default::default()
    })
    .await
    .unwrap();
    let scan = || Some(packed(&sc.scan));
    let joints = || Some(proto::JointState { joints_deg: JOINTS.to_vec() });

    // INVALID_ARGUMENT, naming the field.
    let (k, m) = code(c.detect(proto::DetectRequest { scan: scan(), ..Default::default() }).await);
    assert_eq!(k, Code::InvalidArgument);
    assert!(m.contains("workpiece"), "{m}");
    let (k, m) = code(c.detect(proto::DetectRequest { workpiece: "p".into(), ..Default::default() }).await);
    assert!(k == Code::InvalidArgument && m.contains("scan"), "{k:?} {m}");
    let bad = proto::DetectParams { voxel_mm: -1.0, ..Default::default() };
    let (k, m) = code(
        c.detect(proto::DetectRequest { workpiece: "p".into(), scan: scan(), params: Some(bad), ..Default::default() })
            .await,
    );
    assert!(k == Code::InvalidArgument && m.contains("voxelMm"), "{k:?} {m}");
    let (k, m) = code(
        c.put_workpiece(proto::PutWorkpieceRequest {
            id: "../evil".into(),
            sample: Some(packed(&sc.sample)),
            params: None,
            ..Default::default()
        })
        .await,
    );
    assert!(k == Code::InvalidArgument && m.contains("id"), "{k:?} {m}");
    let odd = proto::PointCloud {
        source: Some(proto::point_cloud::Source::Points(proto::PackedPoints {
            xyz: vec![1.0, 2.0],
            ..Default::default()
        })),
        ..Default::default()
    };
    let (k, m) =
        code(c.detect(proto::DetectRequest { workpiece: "p".into(), scan: Some(odd), ..Default::default() }).await);
    assert!(k == Code::InvalidArgument && m.contains("scan.points.xyz"), "{k:?} {m}");
    let mut req = calibrate_request(false, "");
    req.observations[4].joints = Some(proto::JointState { joints_deg: vec![0.0; 4] });
    let (k, m) = code(c.calibrate(req).await);
    assert!(k == Code::InvalidArgument && m.contains("observations[4].joints.jointsDeg"), "{k:?} {m}");
    let range = |min_deg, max_deg| proto::JointRange { min_deg, max_deg };
    for (req, name) in [
        (
            proto::CalibrateRequest { working_volume: vec![range(0.0, 1.0)], ..calibrate_request(false, "") },
            "workingVolume",
        ),
        (
            proto::CalibrateRequest {
                working_volume: vec![range(0.0, 1.0), range(0.0, 1.0), range(5.0, -5.0), range(0.0, 1.0)],
                ..calibrate_request(false, "")
            },
            "workingVolume[2]",
        ),
        (proto::CalibrateRequest { outlier_sigmas: 1.0, ..calibrate_request(false, "") }, "outlierSigmas"),
        (proto::CalibrateRequest { suggest_poses: 1000, ..calibrate_request(false, "") }, "suggestPoses"),
    ] {
        let (k, m) = code(c.calibrate(req).await);
        assert!(k == Code::InvalidArgument && m.starts_with(name), "{k:?} {m}");
    }

    // FAILED_PRECONDITION: no active calibration for a base-frame request.
    let (k, m) = code(
        c.detect(proto::DetectRequest { workpiece: "p".into(), scan: scan(), joints: joints(), ..Default::default() })
            .await,
    );
    assert!(k == Code::FailedPrecondition && m.contains("no active calibration"), "{k:?} {m}");
    let (k, _) = code(c.transform(proto::TransformRequest { joints: joints(), ..Default::default() }).await);
    assert_eq!(k, Code::FailedPrecondition);
    // FAILED_PRECONDITION: the scan shows another part; the gate refuses.
    let other = generate(&grindvis_synth::cuboid([120.0, 60.0, 40.0]), &SceneParams::with_seed(9));
    let (k, m) = code(
        c.detect(proto::DetectRequest { workpiece: "p".into(), scan: Some(packed(&other.scan)), ..Default::default() })
            .await,
    );
    assert!(k == Code::FailedPrecondition && m.contains("not trustworthy"), "{k:?} {m}");

    // NOT_FOUND.
    let (k, _) =
        code(c.detect(proto::DetectRequest { workpiece: "nope".into(), scan: scan(), ..Default::default() }).await);
    assert_eq!(k, Code::NotFound);
    let (k, _) = code(c.activate_calibration(proto::ActivateCalibrationRequest { id: "cal-nope".into() }).await);
    assert_eq!(k, Code::NotFound);
    let (k, _) = code(
        c.transform(proto::TransformRequest {
            joints: joints(),
            calibration_id: "cal-nope".into(),
            ..Default::default()
        })
        .await,
    );
    assert_eq!(k, Code::NotFound);

    // PERMISSION_DENIED: `..`, an absolute path elsewhere, a symlink out of the scan directory.
    let (k, _) = code(
        c.detect(proto::DetectRequest {
            workpiece: "p".into(),
            scan: Some(path_cloud("../x.ply")),
            ..Default::default()
        })
        .await,
    );
    assert_eq!(k, Code::PermissionDenied);
    let outside = dir.join("outside.ply");
    grindvis_io::write_file(&outside, &sc.scan).unwrap();
    let (k, _) = code(
        c.detect(proto::DetectRequest {
            workpiece: "p".into(),
            scan: Some(path_cloud(outside.to_str().unwrap())),
            ..Default::default()
        })
        .await,
    );
    assert_eq!(k, Code::PermissionDenied);
    #[cfg(unix)]
    {
        std::os::unix::fs::symlink(&outside, dir.join("scans/link.ply")).unwrap();
        let (k, m) = code(
            c.detect(proto::DetectRequest {
                workpiece: "p".into(),
                scan: Some(path_cloud("link.ply")),
                ..Default::default()
            })
            .await,
        );
        assert!(k == Code::PermissionDenied && m.contains("outside"), "{k:?} {m}");
    }

    // RESOURCE_EXHAUSTED: more points than max_points.
    let big = generate(&builtin_part(), &SceneParams { seed: 3, spacing_mm: 0.12, ..SceneParams::default() });
    assert!(big.scan.len() > 400_000);
    let (k, m) = code(
        c.detect(proto::DetectRequest { workpiece: "p".into(), scan: Some(packed(&big.scan)), ..Default::default() })
            .await,
    );
    assert!(k == Code::ResourceExhausted && m.contains("max_points"), "{k:?} {m}");

    // DEADLINE_EXCEEDED: a deadline far shorter than a Detect (this 100k-point Detect takes
    // ~230 ms here; registration alone is well over 100 ms on any 2-core machine). The scan
    // goes by path, so the request arrives at once and the server's answer (sent 10 ms
    // before the deadline) beats the tonic client's own timer, which would report CANCELLED.
    grindvis_io::write_file(&dir.join("scans/scan-8.ply"), &sc.scan).unwrap();
    let mut req = tonic::Request::new(proto::DetectRequest {
        workpiece: "p".into(),
        scan: Some(path_cloud("scan-8.ply")),
        ..Default::default()
    });
    req.set_timeout(Duration::from_millis(100));
    let (k, m) = code(c.detect(req).await);
    assert_eq!(k, Code::DeadlineExceeded, "{m}");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_full_queue_answers_resource_exhausted_and_health_stays_fast() {
    let dir = tmp("queue");
    let server = Server::start(ServiceConfig { compute_concurrency: 1, queue_length: 0, ..config(&dir) }).await;
    let mut c = server.client().await;
    let sc = scene(10);
    c.put_workpiece(proto::PutWorkpieceRequest {
        id: "q".into(),
        sample: Some(packed(&sc.sample)),
        params: None,
        ..Default::default()
    })
    .await
    .unwrap();
    let mut c2 = c.clone();
    // A dense scan (~450k points, several hundred ms of Detect) by path: both requests arrive
    // at once, so the second finds the only slot taken however fast the machine is.
    let dense = generate(&builtin_part(), &SceneParams { seed: 10, spacing_mm: 0.12, ..SceneParams::default() });
    std::fs::create_dir_all(dir.join("scans")).unwrap();
    grindvis_io::write_file(&dir.join("scans/queue.ply"), &dense.scan).unwrap();
    let req = proto::DetectRequest { workpiece: "q".into(), scan: Some(path_cloud("queue.ply")), ..Default::default() };
    let r2 = req.clone();
    let first = tokio::spawn(async move { c2.detect(r2).await });
    // Wait until the first Detect holds the only slot.
    let t = std::time::Instant::now();
    while server.state.compute.depth() == 0 {
        assert!(t.elapsed() < Duration::from_secs(30), "the first Detect never started");
        tokio::time::sleep(Duration::from_millis(2)).await;
    }
    // While it runs: a second heavy job is refused, health and small RPCs answer at once.
    let (k, m) = code(c.detect(req).await);
    assert!(k == Code::ResourceExhausted && m.contains("queue_length"), "{k:?} {m}");
    let ch = Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap();
    let mut health = tonic_health::pb::health_client::HealthClient::new(ch);
    let t = std::time::Instant::now();
    let h = health
        .check(tonic_health::pb::HealthCheckRequest { service: "grindvis.v1.VisionService".into() })
        .await
        .unwrap()
        .into_inner();
    let health_ms = t.elapsed().as_secs_f64() * 1e3;
    assert_eq!(h.status, tonic_health::pb::health_check_response::ServingStatus::Serving as i32);
    c.list_workpieces(proto::ListWorkpiecesRequest {}).await.unwrap();
    eprintln!("health check during a Detect: {health_ms:.2} ms");
    assert!(first.await.unwrap().is_ok(), "the running Detect completes");
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn restart_keeps_workpieces_and_the_active_calibration_and_rollback_works() {
    let dir = tmp("restart");
    let sc = scene(11);
    let (first_id, second_id);
    {
        let server = Server::start(config(&dir)).await;
        let mut c = server.client().await;
        c.put_workpiece(proto::PutWorkpieceRequest {
            id: "keep".into(),
            sample: Some(packed(&sc.sample)),
            params: None,
            ..Default::default()
        })
        .await
        .unwrap();
        first_id = c.calibrate(calibrate_request(true, "first")).await.unwrap().into_inner().calibration.unwrap().id;
        let second = c.calibrate(calibrate_request(true, "second")).await.unwrap().into_inner().calibration.unwrap();
        second_id = second.id;
        assert_ne!(first_id, second_id);
        let active = c.get_calibration(proto::GetCalibrationRequest::default()).await.unwrap().into_inner();
        assert_eq!(active.id, second_id);
        // Rollback.
        let rolled = c
            .activate_calibration(proto::ActivateCalibrationRequest { id: first_id.clone() })
            .await
            .unwrap()
            .into_inner();
        assert!(rolled.active && rolled.id == first_id);
        server.stop().await;
    }
    let server = Server::start(config(&dir)).await;
    let mut c = server.client().await;
    let list = c.list_workpieces(proto::ListWorkpiecesRequest {}).await.unwrap().into_inner();
    assert_eq!(list.workpieces.iter().map(|w| w.id.as_str()).collect::<Vec<_>>(), ["keep"]);
    let hist = c.list_calibrations(proto::ListCalibrationsRequest {}).await.unwrap().into_inner();
    assert_eq!(hist.calibrations.len(), 2);
    let active: Vec<&str> = hist.calibrations.iter().filter(|c| c.active).map(|c| c.id.as_str()).collect();
    assert_eq!(active, [first_id.as_str()]);
    let r = c
        .detect(proto::DetectRequest {
            workpiece: "keep".into(),
            scan: Some(packed(&sc.scan)),
            joints: Some(proto::JointState { joints_deg: JOINTS.to_vec() }),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(r.calibration_id, first_id);
    assert!(!r.targets.is_empty() && !r.targets[0].path_base.is_empty());
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn reflection_lists_the_services() {
    use tonic_reflection::pb::v1::server_reflection_client::ServerReflectionClient;
    use tonic_reflection::pb::v1::server_reflection_request::MessageRequest;
    use tonic_reflection::pb::v1::server_reflection_response::MessageResponse;
    use tonic_reflection::pb::v1::ServerReflectionRequest;
    let dir = tmp("reflection");
    let server = Server::start(config(&dir)).await;
    let ch = Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap();
    let mut r = ServerReflectionClient::new(ch);
    let req = ServerReflectionRequest {
        host: String::new(),
        message_request: Some(MessageRequest::ListServices(String::new())),
    };
    let mut stream = r.server_reflection_info(tokio_stream::iter(vec![req])).await.unwrap().into_inner();
    let msg = stream.message().await.unwrap().unwrap();
    let Some(MessageResponse::ListServicesResponse(list)) = msg.message_response else { panic!("{msg:?}") };
    let names: Vec<String> = list.service.into_iter().map(|s| s.name).collect();
    for want in ["grindvis.v1.VisionService", "grpc.health.v1.Health"] {
        assert!(names.iter().any(|n| n == want), "{names:?}");
    }
    server.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn metrics_count_rpcs_by_method_and_code() {
    let dir = tmp("metrics");
    let server = Server::start(config(&dir)).await;
    let mut c = server.client().await;
    c.list_workpieces(proto::ListWorkpiecesRequest {}).await.unwrap();
    let _ = c.get_workpiece(proto::GetWorkpieceRequest { id: "absent".into() }).await;
    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let addr = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let h = tokio::spawn(grindvis_service::page::serve_http(Arc::clone(&server.state), listener, async {
        let _ = rx.await;
    }));
    let (status, _, body) = http_get(addr, "/metrics", None).await;
    let body = String::from_utf8(body).unwrap();
    assert_eq!(status, 200, "{body}");
    for want in [
        "grindvis_rpcs_total{method=\"ListWorkpieces\",code=\"Ok\"} 1",
        "grindvis_rpcs_total{method=\"GetWorkpiece\",code=\"NotFound\"} 1",
        "grindvis_rpc_latency_seconds_bucket",
        "grindvis_queue_depth",
    ] {
        assert!(body.contains(want), "missing {want} in\n{body}");
    }
    let _ = tx.send(());
    h.await.unwrap().unwrap();
    server.stop().await;
}

/// A CAD mesh as the workpiece: PutWorkpiece with STL bytes, Detect against it (the same
/// answer as the library's mesh model, the deviation map on request), the stored mesh after
/// a restart, and a broken or oversized mesh or a bad scale refused with the reason.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_cad_mesh_sample_through_put_workpiece_and_detect() {
    use grindvis_synth::{boss_box, PointKind};
    let dir = tmp("cad");
    let mesh = boss_box(false).mesh;
    let sc = generate(&mesh, &SceneParams { outlier_fraction: 0.0, table: true, ..SceneParams::with_seed(12) });
    let mut stl = Vec::new();
    grindvis_io::mesh::write_stl(&mut stl, &mesh).unwrap();
    let file = |bytes: &[u8]| proto::PointCloud {
        source: Some(proto::point_cloud::Source::File(bytes.to_vec())),
        ..Default::default()
    };
    let request = || proto::DetectRequest {
        workpiece: "cad".into(),
        scan: Some(packed(&sc.scan)),
        return_deviation: true,
        ..Default::default()
    };
    let first = {
        let server = Server::start(config(&dir)).await;
        let mut c = server.client().await;
        let wp = c
            .put_workpiece(proto::PutWorkpieceRequest {
                id: "cad".into(),
                sample: Some(file(&stl)),
                ..Default::default()
            })
            .await
            .unwrap()
            .into_inner();
        assert_eq!(wp.sample_triangles, mesh.triangles.len() as u64);
        assert!(wp.sample_repairs.is_empty(), "{}", wp.sample_repairs);
        let r = c.detect(request()).await.unwrap().into_inner();
        // The library on the same mesh (read back from the same bytes) gives the same answer.
        let params = DetectParams::default();
        let back = match grindvis_io::read_sample_bytes(
            &stl,
            None,
            grindvis_io::SampleLimits { max_points: 1, max_triangles: 1 << 20 },
        )
        .unwrap()
        {
            grindvis_io::Sample::Mesh(m, _) => m,
            other => panic!("{other:?}"),
        };
        let model = SampleModel::from_mesh(&back, &params.registration).unwrap();
        let lib = detect(&model, &sc.scan, &params).unwrap();
        assert_eq!(r.targets.len(), lib.targets.len());
        assert!(!r.targets.is_empty());
        // The deviation map: one value per scan point; NaN on the table, small on the part.
        assert_eq!(r.deviation.len(), sc.scan.len());
        let (mut table, mut table_nan, mut part_big) = (0, 0, 0);
        for (k, d) in sc.kinds.iter().zip(&r.deviation) {
            match k {
                PointKind::Table => {
                    table += 1;
                    table_nan += usize::from(d.is_nan());
                }
                PointKind::Part => part_big += usize::from(d.is_finite() && d.abs() > 0.15),
                _ => {}
            }
        }
        assert!(table > 1000 && table_nan == table, "{table_nan} of {table} table points NaN");
        assert!(part_big < sc.scan.len() / 500, "{part_big} part points deviate > 0.15 mm");
        let without = c.detect(proto::DetectRequest { return_deviation: false, ..request() }).await.unwrap();
        assert!(without.into_inner().deviation.is_empty());

        // Refusals: a bad scale, a broken mesh named with its triangle, too many triangles.
        let bad_scale = proto::PutWorkpieceRequest {
            id: "x".into(),
            sample: Some(file(&stl)),
            sample_scale: -1.0,
            ..Default::default()
        };
        let (k, m) = code(c.put_workpiece(bad_scale).await);
        assert!(k == Code::InvalidArgument && m.contains("sample_scale"), "{k:?} {m}");
        let mut broken = stl.clone();
        let at = 84 + 50 * 7 + 12;
        broken[at..at + 4].copy_from_slice(&f32::INFINITY.to_le_bytes());
        let scans = dir.join("scans");
        std::fs::create_dir_all(&scans).unwrap();
        std::fs::write(scans.join("housing.stl"), &broken).unwrap();
        let (k, m) = code(
            c.detect(proto::DetectRequest {
                sample: Some(path_cloud("housing.stl")),
                scan: Some(packed(&sc.scan)),
                ..Default::default()
            })
            .await,
        );
        assert!(k == Code::InvalidArgument && m.contains("housing.stl") && m.contains("triangle 7"), "{k:?} {m}");
        server.stop().await;
        r
    };
    let small = Server::start(ServiceConfig { max_triangles: 1000, ..config(&dir) }).await;
    let mut c = small.client().await;
    let (k, m) = code(
        c.put_workpiece(proto::PutWorkpieceRequest {
            id: "big".into(),
            sample: Some(file(&stl)),
            ..Default::default()
        })
        .await,
    );
    assert!(k == Code::ResourceExhausted && m.contains("max_triangles"), "{k:?} {m}");
    // After the restart the stored mesh gives the same pose.
    let again = c.detect(request()).await.unwrap().into_inner();
    assert_eq!(again.registration.unwrap().sample_to_scan, first.registration.unwrap().sample_to_scan);
    small.stop().await;
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn e57_scans_and_organized_captures_through_detect() {
    let dir = tmp("e57");
    let server = Server::start(config(&dir)).await;
    let mut c = server.client().await;
    let sc = scene(7);
    c.put_workpiece(proto::PutWorkpieceRequest {
        id: "cast-7".into(),
        sample: Some(packed(&sc.sample)),
        ..Default::default()
    })
    .await
    .unwrap();
    let want = c
        .detect(proto::DetectRequest { workpiece: "cast-7".into(), scan: Some(packed(&sc.scan)), ..Default::default() })
        .await
        .unwrap()
        .into_inner();
    // The same scan as an E57 file (metres on disk) gives the same answer.
    let mut e57 = std::io::Cursor::new(Vec::new());
    grindvis_io::write_e57(&mut e57, &sc.scan, None, "scan").unwrap();
    let file = |bytes: Vec<u8>, scan: &str| proto::PointCloud {
        source: Some(proto::point_cloud::Source::File(bytes)),
        scan: scan.into(),
    };
    let got = c
        .detect(proto::DetectRequest {
            workpiece: "cast-7".into(),
            scan: Some(file(e57.into_inner(), "")),
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert_eq!(got.targets.len(), want.targets.len());
    let (a, b) = (got.registration.unwrap().sample_to_scan, want.registration.unwrap().sample_to_scan);
    assert!(a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-3), "{a:?} vs {b:?}");
    // A file with several scans and no choice is refused with the list; a bad choice too.
    let two = std::fs::read(concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/e57/two_scans.e57")).unwrap();
    let (k, m) = code(
        c.detect(proto::DetectRequest {
            workpiece: "cast-7".into(),
            scan: Some(file(two.clone(), "")),
            ..Default::default()
        })
        .await,
    );
    assert!(k == Code::InvalidArgument && m.starts_with("scan.file") && m.contains("1 `back`"), "{k:?} {m}");
    let (k, m) = code(
        c.detect(proto::DetectRequest {
            workpiece: "cast-7".into(),
            scan: Some(file(two, "side")),
            ..Default::default()
        })
        .await,
    );
    assert!(k == Code::InvalidArgument && m.contains("no scan `side`"), "{k:?} {m}");
    // An organized capture on the wire: a bad width names the field.
    let mut p = grindvis_service::proto::PackedPoints::from_cloud(&sc.scan);
    p.width = (7..).find(|w| sc.scan.len() as u32 % w != 0).unwrap();
    let bad = proto::PointCloud { source: Some(proto::point_cloud::Source::Points(p)), ..Default::default() };
    let (k, m) = code(
        c.detect(proto::DetectRequest { workpiece: "cast-7".into(), scan: Some(bad), ..Default::default() }).await,
    );
    assert!(k == Code::InvalidArgument && m.starts_with("scan.points.width"), "{k:?} {m}");
    server.stop().await;
}

/// A `w × h` organized capture of a plane 400 mm away (0.1 mm pixels, a 280 mm field of view
/// for a 2816-pixel camera), every 50th pixel a hole.
fn plane_capture(w: u32, h: u32) -> Vec<f32> {
    let mut xyz = Vec::with_capacity(3 * (w * h) as usize);
    for r in 0..h {
        for c in 0..w {
            if (r * w + c) % 50 == 0 {
                xyz.extend([f32::NAN; 3]);
            } else {
                xyz.extend([0.1 * (c as f32 - w as f32 / 2.0), 0.1 * (r as f32 - h as f32 / 2.0), 400.0]);
            }
        }
    }
    xyz
}

#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn a_7_9m_point_capture_passes_the_default_limits_inline_and_by_path() {
    let dir = tmp("big");
    let server = Server::start(config(&dir)).await;
    let mut c = server.client().await.max_decoding_message_size(256 << 20).max_encoding_message_size(256 << 20);
    c.put_workpiece(proto::PutWorkpieceRequest {
        id: "cast-7".into(),
        sample: Some(packed(&scene(7).sample)),
        ..Default::default()
    })
    .await
    .unwrap();
    let (w, h) = (2816, 2816);
    let xyz = plane_capture(w, h);
    // Inline, organized: 95 MB on the wire, under max_message_mb and max_points. A plane is not
    // the part, so the answer is a refusal of the pose — not a limit.
    let inline = proto::PointCloud {
        source: Some(proto::point_cloud::Source::Points(proto::PackedPoints {
            xyz: xyz.clone(),
            width: w,
            ..Default::default()
        })),
        ..Default::default()
    };
    let t = std::time::Instant::now();
    let (k, m) = code(
        c.detect(proto::DetectRequest { workpiece: "cast-7".into(), scan: Some(inline), ..Default::default() }).await,
    );
    eprintln!("inline 7.9M capture: {k:?} in {:.1} s: {m}", t.elapsed().as_secs_f64());
    assert_eq!(k, Code::FailedPrecondition, "{m}");
    // By path: the same capture as an organized PCD in the scan directory.
    let scans = dir.join("scans");
    std::fs::create_dir_all(&scans).unwrap();
    let mut pcd = format!(
        "VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {w}\nHEIGHT {h}\nPOINTS {}\nDATA binary\n",
        w * h
    )
    .into_bytes();
    pcd.extend(xyz.iter().flat_map(|v| v.to_le_bytes()));
    std::fs::write(scans.join("capture.pcd"), pcd).unwrap();
    let (k, m) = code(
        c.detect(proto::DetectRequest {
            workpiece: "cast-7".into(),
            scan: Some(path_cloud("capture.pcd")),
            ..Default::default()
        })
        .await,
    );
    assert_eq!(k, Code::FailedPrecondition, "{m}");
    server.stop().await;
}

fn i16s(b64: &serde_json::Value) -> Vec<i16> {
    use base64::Engine as _;
    let b = base64::engine::general_purpose::STANDARD.decode(b64.as_str().unwrap()).unwrap();
    b.chunks_exact(2).map(|c| i16::from_le_bytes([c[0], c[1]])).collect()
}

/// The commissioning page's API: the last Detects (accepted, refused, failed) with what
/// they drew, checked against the RPCs' answers and the scan; the page itself open, its data
/// behind the tokens.
#[tokio::test(flavor = "multi_thread", worker_threads = 2)]
async fn the_page_keeps_the_last_detects_behind_the_tokens() {
    const ADMIN: &str = "admin-token-for-the-page-test";
    const OPERATOR: &str = "operator-token-for-the-page";
    let dir = tmp("page");
    let tokens = dir.join("tokens.toml");
    std::fs::write(
        &tokens,
        format!(
            "[[token]]\nname = \"eng\"\nrole = \"admin\"\ntoken = \"{ADMIN}\"\n\
             [[token]]\nname = \"page\"\nrole = \"operator\"\ntoken = \"{OPERATOR}\"\n"
        ),
    )
    .unwrap();
    // The history is kept when the HTTP listener that serves it is configured.
    let server = Server::start(ServiceConfig {
        tokens_file: Some(tokens),
        page_history: 3,
        metrics_listen: Some("127.0.0.1:0".into()),
        ..config(&dir.join("data"))
    })
    .await;
    let ch = Channel::from_shared(format!("http://{}", server.addr)).unwrap().connect().await.unwrap();
    let mut c = VisionServiceClient::with_interceptor(ch, |mut r: tonic::Request<()>| {
        r.metadata_mut().insert("authorization", format!("Bearer {ADMIN}").parse().unwrap());
        Ok(r)
    })
    .max_decoding_message_size(256 << 20)
    .max_encoding_message_size(256 << 20);
    let sc = scene(7);
    c.put_workpiece(proto::PutWorkpieceRequest {
        id: "cast-7".into(),
        sample: Some(packed(&sc.sample)),
        ..Default::default()
    })
    .await
    .unwrap();
    // 1: bad input (dropped from the history of three by the fourth), 2: accepted,
    // 3: refused by a strict gate, 4: no such workpiece.
    let (code1, _) = code(c.detect(proto::DetectRequest { scan: Some(packed(&sc.scan)), ..Default::default() }).await);
    assert_eq!(code1, Code::InvalidArgument);
    let accepted = c
        .detect(proto::DetectRequest {
            workpiece: "cast-7".into(),
            scan: Some(packed(&sc.scan)),
            return_deviation: true,
            ..Default::default()
        })
        .await
        .unwrap()
        .into_inner();
    assert!(!accepted.targets.is_empty());
    let strict = proto::DetectParams { min_fitness: 0.999, ..Default::default() };
    let (code3, refusal) = code(
        c.detect(proto::DetectRequest {
            workpiece: "cast-7".into(),
            scan: Some(packed(&sc.scan)),
            params: Some(strict),
            ..Default::default()
        })
        .await,
    );
    assert_eq!(code3, Code::FailedPrecondition);
    let (code4, _) = code(
        c.detect(proto::DetectRequest {
            workpiece: "absent".into(),
            scan: Some(packed(&sc.scan)),
            ..Default::default()
        })
        .await,
    );
    assert_eq!(code4, Code::NotFound);

    let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
    let http = listener.local_addr().unwrap();
    let (tx, rx) = tokio::sync::oneshot::channel::<()>();
    let h = tokio::spawn(grindvis_service::page::serve_http(Arc::clone(&server.state), listener, async {
        let _ = rx.await;
    }));

    // The page holds no data and is open; the data needs a token.
    let (status, head, body) = http_get(http, "/", None).await;
    assert_eq!(status, 200);
    assert!(head.to_ascii_lowercase().contains("content-type: text/html"), "{head}");
    assert!(String::from_utf8_lossy(&body).contains(grindvis_service::page::VIEW_MARKER));
    for (path, token) in [("/api/detects", None), ("/api/detects", Some("not-a-token-of-ours")), ("/api/state", None)] {
        let (status, head, body) = http_get(http, path, token).await;
        assert_eq!(status, 401, "{path} with {token:?}");
        assert!(head.to_ascii_lowercase().contains("www-authenticate: bearer"), "{head}");
        assert!(!String::from_utf8_lossy(&body).contains("\"id\""), "no data without a token");
    }

    let json = |b: &[u8]| serde_json::from_slice::<serde_json::Value>(b).unwrap();
    let (status, _, body) = http_get(http, "/api/detects", Some(OPERATOR)).await;
    assert_eq!(status, 200);
    let list = json(&body);
    let seen: Vec<(u64, &str, &str)> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|d| (d["id"].as_u64().unwrap(), d["verdict"].as_str().unwrap(), d["code"].as_str().unwrap()))
        .collect();
    assert_eq!(
        seen,
        vec![(4, "error", "NOT_FOUND"), (3, "refused", "FAILED_PRECONDITION"), (2, "accepted", "OK")],
        "the last three, newest first"
    );
    assert_eq!(list[0]["workpiece"], "absent");
    assert!(list[0]["caller"].as_str().unwrap().starts_with("eng@"));
    assert_eq!(list[1]["message"], refusal.as_str(), "the refusal as the RPC said it");

    // The accepted Detect: the paths as the RPC returned them, the scan points and their
    // deviations as the RPC's map, within the quantisation.
    let (status, _, body) = http_get(http, "/api/detects/2", Some(OPERATOR)).await;
    assert_eq!(status, 200);
    let v = json(&body);
    assert_eq!(v["paths"].as_array().unwrap().len(), accepted.targets.len());
    for (vt, t) in v["paths"].as_array().unwrap().iter().zip(&accepted.targets) {
        let vp = vt["path"].as_array().unwrap();
        assert_eq!(vp.len(), t.path.len());
        for (a, b) in vp.iter().zip(&t.path) {
            let p = b.position.unwrap();
            let near = |v: &serde_json::Value, w: f64| (v.as_f64().unwrap() - w).abs() < 1e-9;
            assert!(near(&a["position"]["x"], p.x) && near(&a["position"]["z"], p.z), "{a} vs {p:?}");
            assert!(near(&a["excessMm"], b.excess_mm));
        }
    }
    let layer = &v["scan"];
    let n = sc.scan.len();
    let stride = n.div_ceil(grindvis_service::page::view::MAX_SCAN_POINTS).max(1);
    assert_eq!(layer["total"].as_u64(), Some(n as u64));
    assert_eq!(layer["count"].as_u64(), Some(n.div_ceil(stride) as u64));
    let (q, dev) = (i16s(&layer["positions"]), i16s(&layer["deviationUm"]));
    let step = layer["stepMm"].as_f64().unwrap();
    let origin: Vec<f64> = layer["origin"].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
    let mut on_part = 0;
    for (j, i) in (0..n).step_by(stride).enumerate() {
        for k in 0..3 {
            let back = origin[k] + step * f64::from(q[3 * j + k]);
            assert!((back - f64::from(sc.scan.points[i][k])).abs() <= 0.5 * step + 1e-4, "point {i}");
        }
        let d = accepted.deviation[i];
        if d.is_nan() {
            assert_eq!(dev[j], grindvis_service::page::view::OFF_PART, "point {i} is off the part");
        } else {
            on_part += 1;
            assert!((f64::from(dev[j]) - f64::from(d) * 1e3).abs() <= 0.51, "point {i}: {} µm vs {d} mm", dev[j]);
        }
    }
    assert!(on_part > n / (2 * stride), "most of the scan is the part");
    assert!(v["sample"]["count"].as_u64().unwrap() > 1000);

    // The refused Detect: the refused registration, the gate that refused it, and the scan
    // coloured by its distance to the refused pose (right here: the gate was only strict).
    let (_, _, body) = http_get(http, "/api/detects/3", Some(OPERATOR)).await;
    let r = json(&body);
    let fitness = r["registration"]["fitness"].as_f64().unwrap();
    assert!(fitness > 0.9 && fitness < 0.999, "{fitness}");
    assert_eq!(r["gate"]["minFitness"].as_f64(), Some(0.999));
    assert!(r["paths"].as_array().unwrap().is_empty());
    let band = r["toleranceMm"].as_f64().unwrap();
    let d = i16s(&r["scan"]["deviationUm"]);
    let explained =
        d.iter().filter(|&&x| x != grindvis_service::page::view::OFF_PART && f64::from(x).abs() <= band * 1e3).count();
    assert!(explained as f64 > 0.8 * d.len() as f64, "{explained} of {} explained by the refused pose", d.len());

    for (path, want) in [("/api/detects/1", 404), ("/api/detects/x", 400), ("/nope", 404)] {
        assert_eq!(http_get(http, path, Some(OPERATOR)).await.0, want, "{path}");
    }
    let (_, _, body) = http_get(http, "/api/state", Some(OPERATOR)).await;
    let s = json(&body);
    assert_eq!(s["health"], "SERVING");
    assert_eq!(s["robot"]["name"], server.state.robot.name.as_str());
    assert_eq!(s["workpieces"][0]["id"], "cast-7");
    assert_eq!((s["historyCapacity"].as_u64(), s["auth"].as_bool()), (Some(3), Some(true)));
    let (status, _, body) = http_get(http, "/metrics", None).await;
    assert!(status == 200 && String::from_utf8_lossy(&body).contains("grindvis_rpcs_total"), "scrapers need no token");
    let _ = tx.send(());
    h.await.unwrap().unwrap();
    server.stop().await;
}
