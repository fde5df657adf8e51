//! Bounded load test over loopback: `cargo bench --bench load -- [--seconds N]` (default
//! 180 s; `--quick` = 20 s). Four clients send Detects of a ~100k-point scan, four send
//! Transforms, one probes health every 10 ms, against a server with `compute_concurrency`
//! 1 and `queue_length` 2. Expected: no error at all except `RESOURCE_EXHAUSTED` for Detects
//! beyond the queue; health p99 within 20 ms; resident memory flat. Exits 1 otherwise.

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

mod common;

use common::rss_mb;
use grindvis_service::config::ServiceConfig;
use grindvis_service::proto;
use grindvis_service::proto::vision_service_client::VisionServiceClient;
use grindvis_service::wire::calibration::inline_cloud;
use grindvis_service::{serve, State};
use grindvis_synth::cell::{simulate_cell, CellParams};
use grindvis_synth::{builtin_part, generate, SceneParams};
use tonic::transport::Channel;

type Tally = Arc<Mutex<BTreeMap<String, usize>>>;

fn count(t: &Tally, key: String) {
    if let Ok(mut m) = t.lock() {
        *m.entry(key).or_default() += 1;
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let quick = args.iter().any(|a| a == "--quick");
    let seconds: u64 = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .and_then(|s| s.parse().ok())
        .unwrap_or(if quick { 20 } else { 180 });
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let dir = std::env::temp_dir().join(format!("grindvis-load-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let part = builtin_part();
    let sample = generate(&part, &SceneParams { seed: 21, spacing_mm: 0.4, ..SceneParams::default() });
    let scan = generate(&part, &SceneParams { seed: 22, spacing_mm: 0.33, ..SceneParams::default() });
    let cell = simulate_cell(&CellParams::default());
    let ok = rt.block_on(async move {
        let config = ServiceConfig {
            data_dir: dir.clone(),
            metrics_listen: None,
            compute_threads: 2,
            compute_concurrency: 1,
            queue_length: 2,
            ..ServiceConfig::default()
        };
        let (state, _) = State::open(config).expect("state");
        // The server gets a runtime of its own, as `grindvis serve` does (2 workers); the
        // clients are other programs in a real cell.
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let (addr_tx, addr_rx) = std::sync::mpsc::channel();
        let server = std::thread::spawn(move || {
            let srt = tokio::runtime::Builder::new_multi_thread()
                .worker_threads(2)
                .enable_all()
                .build()
                .expect("server runtime");
            srt.block_on(async move {
                let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
                let _ = addr_tx.send(listener.local_addr().expect("addr"));
                let _ = serve(Arc::new(state), listener, async {
                    let _ = rx.await;
                })
                .await;
            });
        });
        let addr = addr_rx.recv().expect("server address");
        let ch = Channel::from_shared(format!("http://{addr}")).expect("uri").connect().await.expect("connect");
        let mut c = VisionServiceClient::new(ch.clone()).max_encoding_message_size(64 << 20);
        c.put_workpiece(proto::PutWorkpieceRequest {
            id: "load".into(),
            sample: Some(inline_cloud(&sample.sample)),
            params: None,
            ..Default::default()
        })
        .await
        .expect("put");
        let cal = proto::CalibrateRequest {
            activate: true,
            ..grindvis_service::wire::calibration::calibrate_request(cell.train.iter().map(|s| &s.observation))
        };
        c.calibrate(cal).await.expect("calibrate");

        let stop = Arc::new(AtomicBool::new(false));
        let tally: Tally = Arc::default();
        let detect_req = proto::DetectRequest {
            workpiece: "load".into(),
            scan: Some(inline_cloud(&scan.scan)),
            joints: Some(proto::JointState { joints_deg: vec![5.0, -20.0, 35.0, 40.0, 0.0, 0.0] }),
            ..Default::default()
        };
        let mut tasks = Vec::new();
        for _ in 0..4 {
            let (mut c, stop, tally, req) = (c.clone(), Arc::clone(&stop), Arc::clone(&tally), detect_req.clone());
            tasks.push(tokio::spawn(async move {
                while !stop.load(Ordering::Relaxed) {
                    match c.detect(req.clone()).await {
                        Ok(r) if !r.get_ref().targets.is_empty() && !r.get_ref().targets[0].path_base.is_empty() => {
                            count(&tally, "Detect Ok".into())
                        }
                        Ok(_) => count(&tally, "Detect Ok but no base-frame target (wrong)".into()),
                        Err(s) => {
                            count(&tally, format!("Detect {:?}", s.code()));
                            // A well-behaved client backs off when told the server is busy.
                            tokio::time::sleep(Duration::from_millis(200)).await;
                        }
                    }
                }
            }));
        }
        for k in 0..4 {
            let (mut c, stop, tally) = (c.clone(), Arc::clone(&stop), Arc::clone(&tally));
            tasks.push(tokio::spawn(async move {
                let req = proto::TransformRequest {
                    joints: Some(proto::JointState { joints_deg: vec![k as f64, -20.0, 35.0, 40.0, 0.0, 0.0] }),
                    points: (0..100).map(|i| proto::Vec3 { x: i as f64, y: 0.0, z: 400.0 }).collect(),
                    normals: vec![],
                    calibration_id: String::new(),
                };
                while !stop.load(Ordering::Relaxed) {
                    match c.transform(req.clone()).await {
                        Ok(_) => count(&tally, "Transform Ok".into()),
                        Err(s) => count(&tally, format!("Transform {:?}", s.code())),
                    }
                    tokio::time::sleep(Duration::from_millis(2)).await;
                }
            }));
        }
        // The health prober is its own program too (a kubelet, a container HEALTHCHECK).
        let health_lat = Arc::new(Mutex::new(Vec::new()));
        let prober = {
            let (stop, lat) = (Arc::clone(&stop), Arc::clone(&health_lat));
            std::thread::spawn(move || {
                let prt = tokio::runtime::Builder::new_current_thread().enable_all().build().expect("probe runtime");
                prt.block_on(async move {
                    let ch =
                        Channel::from_shared(format!("http://{addr}")).expect("uri").connect().await.expect("connect");
                    let mut h = tonic_health::pb::health_client::HealthClient::new(ch);
                    while !stop.load(Ordering::Relaxed) {
                        let t = Instant::now();
                        let r = h.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await;
                        let ms = t.elapsed().as_secs_f64() * 1e3;
                        if let Ok(mut v) = lat.lock() {
                            v.push(if r.is_ok() { ms } else { f64::INFINITY });
                        }
                        tokio::time::sleep(Duration::from_millis(10)).await;
                    }
                });
            })
        };
        let t0 = Instant::now();
        let mut rss = Vec::new();
        while t0.elapsed() < Duration::from_secs(seconds) {
            tokio::time::sleep(Duration::from_secs(1).min(Duration::from_secs(seconds))).await;
            let s = t0.elapsed().as_secs();
            if rss.is_empty() || s % 10 == 0 || t0.elapsed() >= Duration::from_secs(seconds) {
                rss.push((s, rss_mb()));
            }
        }
        stop.store(true, Ordering::Relaxed);
        for t in tasks {
            let _ = t.await;
        }
        let _ = prober.join();
        let _ = tx.send(());
        let _ = server.join();
        let _ = std::fs::remove_dir_all(&dir);

        let tally = tally.lock().map(|m| m.clone()).unwrap_or_default();
        let mut lat = health_lat.lock().map(|v| v.clone()).unwrap_or_default();
        lat.sort_by(f64::total_cmp);
        let p = |q: f64| lat[((lat.len() - 1) as f64 * q).round() as usize];
        println!(
            "load test: {seconds} s, 4 Detect clients (scan {} points), 4 Transform clients, health every 10 ms",
            scan.scan.len()
        );
        for (k, v) in &tally {
            println!("  {k:<45} {v}");
        }
        println!("  health: {} checks, p50 {:.2} ms, p99 {:.2} ms, max {:.2} ms", lat.len(), p(0.5), p(0.99), p(1.0));
        println!(
            "  resident memory: {}",
            rss.iter().map(|(s, m)| format!("{s} s {m:.0} MB")).collect::<Vec<_>>().join(", ")
        );
        let unexpected: Vec<&String> =
            tally.keys().filter(|k| !(k.ends_with(" Ok") || k.as_str() == "Detect ResourceExhausted")).collect();
        let grew = rss.len() > 2 && rss[rss.len() - 1].1 > 1.2 * rss[1].1;
        let pass =
            unexpected.is_empty() && p(0.99) <= 20.0 && !grew && tally.get("Detect Ok").copied().unwrap_or(0) > 0;
        println!("  {}", if pass { "PASS" } else { "FAIL" });
        pass
    });
    if !ok {
        std::process::exit(1);
    }
}
