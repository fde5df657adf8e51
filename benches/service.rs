//! The service over loopback: `cargo bench --bench service` (add `-- --quick` for a short run).
//!
//! - Detect RPC latency for a ~1.5M-point scan, sent inline (packed floats) and by `path`,
//!   against the in-process library (`detect()` on the same prebuilt model; plus reading the
//!   file for the `path` case).
//! - Health-check latency (p50 / p99 / max) while two Detects run back to back.
//! - Resident memory of the process (server + client) over 100 Detects of a 100k scan.

use std::sync::Arc;
use std::time::{Duration, Instant};

mod common;

use common::rss_mb;
use grindvis_core::inspect::{detect, DetectParams};
use grindvis_core::registration::SampleModel;
use grindvis_service::config::ServiceConfig;
use grindvis_service::proto;
use grindvis_service::proto::vision_service_client::VisionServiceClient;
use grindvis_service::wire::calibration::inline_cloud;
use grindvis_service::{serve, State};
use grindvis_synth::{builtin_part, generate, SceneParams};
use tonic::transport::Channel;

fn best(v: &[f64]) -> f64 {
    v.iter().copied().fold(f64::INFINITY, f64::min)
}

fn pct(v: &mut [f64], p: f64) -> f64 {
    v.sort_by(f64::total_cmp);
    v[((v.len() - 1) as f64 * p).round() as usize]
}

fn main() {
    let quick = std::env::args().any(|a| a == "--quick");
    let runs = if quick { 2 } else { 9 };
    let verbose = std::env::var_os("GRINDVIS_BENCH_VERBOSE").is_some();
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build().expect("runtime");
    let dir = std::env::temp_dir().join(format!("grindvis-bench-service-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    let part = builtin_part();
    let sample = generate(&part, &SceneParams { seed: 11, spacing_mm: 0.4, ..SceneParams::default() });
    let big = generate(
        &part,
        &SceneParams { seed: 12, spacing_mm: if quick { 0.2 } else { 0.085 }, ..SceneParams::default() },
    );
    let small = generate(&part, &SceneParams { seed: 13, spacing_mm: 0.33, ..SceneParams::default() });
    std::fs::create_dir_all(dir.join("scans")).expect("scan dir");
    grindvis_io::write_file(&dir.join("scans/big.ply"), &big.scan).expect("write scan");

    // In-process library on the same compute pool size.
    let params = DetectParams::default();
    let pool = rayon::ThreadPoolBuilder::new().num_threads(2).build().expect("pool");
    let model = SampleModel::build(&sample.sample, &params.registration).expect("model");
    println!("scan {} points; sample {} points", big.scan.len(), sample.sample.len());

    rt.block_on(async {
        let config = ServiceConfig {
            data_dir: dir.clone(),
            metrics_listen: None,
            compute_threads: 2,
            ..ServiceConfig::default()
        };
        let (state, _) = State::open(config).expect("state");
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.expect("bind");
        let addr = listener.local_addr().expect("addr");
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(serve(Arc::new(state), listener, async {
            let _ = rx.await;
        }));
        let ch = Channel::from_shared(format!("http://{addr}")).expect("uri").connect().await.expect("connect");
        let mut c = VisionServiceClient::new(ch.clone())
            .max_decoding_message_size(512 << 20)
            .max_encoding_message_size(512 << 20);
        c.put_workpiece(proto::PutWorkpieceRequest {
            id: "bench".into(),
            sample: Some(inline_cloud(&sample.sample)),
            params: None,
            ..Default::default()
        })
        .await
        .expect("put");
        let inline = proto::DetectRequest {
            workpiece: "bench".into(),
            scan: Some(inline_cloud(&big.scan)),
            ..Default::default()
        };
        let by_path = proto::DetectRequest {
            workpiece: "bench".into(),
            scan: Some(proto::PointCloud { source: Some(proto::point_cloud::Source::Path("big.ply".into())), ..Default::default() }),
            ..Default::default()
        };
        // Interleaved, so drift of a shared host hits every variant alike.
        let (mut lib, mut lib_file, mut rpc_inline, mut rpc_path) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
        // Per RPC: wall time minus the server's job total (its load + detect()): transfer,
        // decode, queueing and the response, the part the service adds around the compute.
        let (mut outside_inline, mut outside_path) = (Vec::new(), Vec::new());
        for _ in 0..runs {
            let t = Instant::now();
            let r = pool.install(|| detect(&model, &big.scan, &params)).expect("detect");
            lib.push(t.elapsed().as_secs_f64() * 1e3);
            if verbose {
                eprintln!("  library: registration {:?}, {:?}", r.registration.timings, r.timings);
            }
            let t = Instant::now();
            let scan = grindvis_io::read_file(&dir.join("scans/big.ply")).expect("read").cloud;
            pool.install(|| detect(&model, &scan, &params)).expect("detect");
            lib_file.push(t.elapsed().as_secs_f64() * 1e3);
            drop(scan);
            for (req, v, out) in
                [(&inline, &mut rpc_inline, &mut outside_inline), (&by_path, &mut rpc_path, &mut outside_path)]
            {
                // The request is built before the clock starts, as a client holding its scan
                // in wire form would; the clone is only because tonic takes it by value.
                let req = req.clone();
                let t = Instant::now();
                let r = c.detect(req).await.expect("detect rpc").into_inner();
                let wall = t.elapsed().as_secs_f64() * 1e3;
                v.push(wall);
                assert!(!r.targets.is_empty());
                let served = r.timings.as_ref().map_or(f64::NAN, |s| s.total_ms);
                out.push(wall - served);
                if verbose {
                    eprintln!("  RPC {wall:.1} ms, of which outside the job {:.1} ms: {:?}", wall - served, r.timings);
                }
            }
        }
        // Three views of the same runs: best to best (the machine at its fastest), median to
        // median, and the median of each run's ratio to the library run just before it
        // (paired, so drift between runs cancels).
        println!("library detect()                      best {:8.1} ms, median {:8.1} ms", best(&lib), pct(&mut lib.clone(), 0.5));
        println!(
            "library read PLY + detect()           best {:8.1} ms, median {:8.1} ms",
            best(&lib_file),
            pct(&mut lib_file.clone(), 0.5)
        );
        for (name, v, base, out) in [
            ("inline packed", &rpc_inline, &lib, &mut outside_inline),
            ("path", &rpc_path, &lib_file, &mut outside_path),
        ] {
            let (b, m) = (best(v), pct(&mut v.clone(), 0.5));
            let mut paired: Vec<f64> = v.iter().zip(base.iter()).map(|(r, l)| 100.0 * (r / l - 1.0)).collect();
            println!(
                "Detect RPC, {name:<14}         best {b:8.1} ms, median {m:8.1} ms  (overhead {:+.1} % best to best, {:+.1} % median to median, {:+.1} % paired median)",
                100.0 * (b / best(base) - 1.0),
                100.0 * (m / pct(&mut base.clone(), 0.5) - 1.0),
                pct(&mut paired, 0.5)
            );
            println!("  time outside the compute job        median {:8.1} ms, max {:8.1} ms", pct(out, 0.5), out.iter().copied().fold(0.0, f64::max));
        }

        // Transport alone: the same inline scan to a workpiece that does not exist (answered
        // NOT_FOUND right after decoding).
        let mut tr = Vec::new();
        for _ in 0..runs {
            let req = proto::DetectRequest { workpiece: "missing".into(), ..inline.clone() };
            std::hint::black_box(&req);
            let t = Instant::now();
            let r = c.detect(req).await;
            tr.push(t.elapsed().as_secs_f64() * 1e3);
            assert_eq!(r.map(|_| ()).unwrap_err().code(), tonic::Code::NotFound);
        }
        println!(
            "inline scan transfer + decode only    best {:8.1} ms ({:.1} MB)",
            best(&tr),
            (big.scan.len() * 12) as f64 / 1e6
        );

        // Health while two Detects run back to back.
        let mut c2 = c.clone();
        let req = inline.clone();
        let busy = tokio::spawn(async move {
            for _ in 0..2 {
                c2.detect(req.clone()).await.expect("detect");
            }
        });
        let mut health = tonic_health::pb::health_client::HealthClient::new(ch.clone());
        let mut lat = Vec::new();
        while !busy.is_finished() {
            let t = Instant::now();
            health.check(tonic_health::pb::HealthCheckRequest { service: String::new() }).await.expect("health");
            lat.push(t.elapsed().as_secs_f64() * 1e3);
            tokio::time::sleep(Duration::from_millis(5)).await;
        }
        let n = lat.len();
        let max = lat.iter().copied().fold(0.0, f64::max);
        println!(
            "health during 2 Detects: {n} checks, p50 {:.2} ms, p99 {:.2} ms, max {max:.2} ms",
            pct(&mut lat, 0.5),
            pct(&mut lat, 0.99)
        );

        // Memory over repeated Detects of a 100k scan.
        let small_req = proto::DetectRequest {
            workpiece: "bench".into(),
            scan: Some(inline_cloud(&small.scan)),
            ..Default::default()
        };
        let total = if quick { 20 } else { 100 };
        let mut marks = Vec::new();
        for i in 1..=total {
            c.detect(small_req.clone()).await.expect("detect");
            if i == 1 || i == total / 10 || i == total / 2 || i == total {
                marks.push(format!("after {i}: {:.0} MB", rss_mb()));
            }
        }
        println!("resident memory (server + client, {} points per scan): {}", small.scan.len(), marks.join(", "));
        let _ = tx.send(());
        let _ = server.await;
    });
    let _ = std::fs::remove_dir_all(&dir);
}
