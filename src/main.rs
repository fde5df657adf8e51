//! `grindvis` command line: the service (`serve`) and offline jobs on files (detect, calibrate,
//! transform, fit-sphere).

mod cli;

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use clap::{Parser, Subcommand};

use grindvis::io::read_file;
use grindvis::math::iso_to_row_major;
use grindvis::registration::{register, CoarseMethod, IcpMethod, RegistrationParams, SampleModel};

#[derive(Parser)]
#[command(name = "grindvis", version, about = "3D vision for a robotic grinding cell")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run the gRPC service (VisionService, health, reflection, /metrics). With no settings at
    /// all it listens on 127.0.0.1:50051 with data in ./grindvis-data. Settings come from
    /// --config FILE (TOML), then GRINDVIS_* variables, then these flags.
    Serve(ServeArgs),
    /// Call a running service with the same JSON files the offline commands use.
    Client {
        #[command(flatten)]
        conn: cli::client::Connection,
        #[command(subcommand)]
        cmd: cli::client::ClientCommand,
    },
    /// Ask a running service's health service; exit 0 when SERVING, 1 otherwise.
    Health {
        #[command(flatten)]
        conn: cli::client::Connection,
        /// Service name to ask for ("" = the whole server).
        #[arg(long, default_value = "")]
        service: String,
    },
    /// Run Detect on a built-in synthetic workpiece (no files needed) and print the targets.
    Demo {
        /// Scene seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
        /// Where to write the PNG report.
        #[arg(long, default_value = "grindvis-demo.png")]
        report: PathBuf,
    },
    /// Find the extra material on a scan and its grinding path; prints the DetectResponse as
    /// proto3 JSON. Exit code 0 on success, 2 for bad input, 3 when the registration is not
    /// trustworthy (nothing is produced from it).
    Detect {
        /// Sample (qualified part) cloud: PLY, PCD or XYZ, in mm (normals used when present).
        #[arg(long)]
        sample: PathBuf,
        /// Scan cloud in the scanner frame: PLY, PCD or XYZ, in mm.
        #[arg(long)]
        scan: PathBuf,
        /// DetectParams as proto3 JSON (lowerCamelCase; zero fields are derived).
        #[arg(long)]
        params: Option<PathBuf>,
        /// Write the DetectResponse JSON here instead of stdout.
        #[arg(long)]
        output: Option<PathBuf>,
        /// Draw a PNG report (three orthographic views).
        #[arg(long)]
        report: Option<PathBuf>,
        /// Write coloured PLYs (registered sample, difference cloud, path) into this directory.
        #[arg(long)]
        export_dir: Option<PathBuf>,
    },
    /// Calibrate the scanner against the robot from sphere observations: reads a
    /// CalibrateRequest (proto3 JSON), writes a CalibrateResponse.
    Calibrate {
        /// Robot model (TOML); the embedded example when omitted.
        #[arg(long)]
        robot: Option<PathBuf>,
        /// CalibrateRequest JSON (sphere cloud paths are relative to its directory).
        #[arg(long)]
        request: PathBuf,
        /// Write the CalibrateResponse here instead of stdout.
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Transform scanner-frame points and normals into the robot base frame: reads a
    /// TransformRequest and a Calibration (or CalibrateResponse), writes a TransformResponse.
    Transform {
        /// Robot model (TOML); the embedded example when omitted.
        #[arg(long)]
        robot: Option<PathBuf>,
        /// Calibration JSON (a Calibration, or the CalibrateResponse that holds one).
        #[arg(long)]
        calibration: PathBuf,
        /// TransformRequest JSON.
        #[arg(long)]
        request: PathBuf,
        /// Write the TransformResponse here instead of stdout.
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Fit the target sphere in a cloud (PLY/PCD/XYZ, scanner frame) and print its centre.
    FitSphere {
        /// The cloud holding the sphere cap.
        #[arg(long)]
        cloud: PathBuf,
        /// Known sphere radius in mm (fitted when omitted).
        #[arg(long)]
        radius: Option<f64>,
        /// Seed of the RANSAC stage.
        #[arg(long, default_value_t = 0)]
        seed: u64,
    },
    /// Register a sample cloud to a scan and print the registration as JSON.
    Register {
        /// Sample (qualified part) cloud: PLY, PCD or XYZ, in mm.
        #[arg(long)]
        sample: PathBuf,
        /// Scan cloud (scanner frame): PLY, PCD or XYZ, in mm.
        #[arg(long)]
        scan: PathBuf,
        /// Use the paper's SAC-IA instead of the default RANSAC.
        #[arg(long)]
        sac_ia: bool,
        /// Use the paper's point-to-point ICP instead of point-to-plane.
        #[arg(long)]
        point_to_point: bool,
        /// Seed of the random stages.
        #[arg(long, default_value_t = 42)]
        seed: u64,
        /// Feature voxel (mm); derived from the data when omitted.
        #[arg(long)]
        voxel_mm: Option<f64>,
    },
}

/// `grindvis serve` settings; each overrides the config file.
#[derive(clap::Args, Debug, Default)]
struct ServeArgs {
    /// TOML config file (keys as in `deploy/grindvis.toml`).
    #[arg(long, env = "GRINDVIS_CONFIG")]
    config: Option<PathBuf>,
    /// gRPC listen address [default: 127.0.0.1:50051].
    #[arg(long, env = "GRINDVIS_LISTEN")]
    listen: Option<std::net::SocketAddr>,
    /// Data directory [default: ./grindvis-data].
    #[arg(long, env = "GRINDVIS_DATA_DIR")]
    data_dir: Option<PathBuf>,
    /// Where `path` cloud sources resolve [default: DATA_DIR/scans].
    #[arg(long, env = "GRINDVIS_SCAN_DIR")]
    scan_dir: Option<PathBuf>,
    /// Robot model file (TOML) [default: the embedded example].
    #[arg(long, env = "GRINDVIS_ROBOT")]
    robot: Option<PathBuf>,
    /// Prometheus /metrics address, empty to disable [default: 127.0.0.1:9464].
    #[arg(long, env = "GRINDVIS_METRICS_LISTEN")]
    metrics_listen: Option<String>,
    /// Log format: plain or json [default: plain].
    #[arg(long, env = "GRINDVIS_LOG_FORMAT")]
    log_format: Option<String>,
    /// Heavy jobs run at once [default: 1].
    #[arg(long, env = "GRINDVIS_COMPUTE_CONCURRENCY")]
    compute_concurrency: Option<usize>,
    /// Heavy jobs that may wait; beyond: RESOURCE_EXHAUSTED [default: 8].
    #[arg(long, env = "GRINDVIS_QUEUE_LENGTH")]
    queue_length: Option<usize>,
    /// Compute threads, 0 = one per core [default: 0].
    #[arg(long, env = "GRINDVIS_COMPUTE_THREADS")]
    compute_threads: Option<usize>,
    /// Largest gRPC message, MiB [default: 256].
    #[arg(long, env = "GRINDVIS_MAX_MESSAGE_MB")]
    max_message_mb: Option<usize>,
    /// Largest cloud, points [default: 5000000].
    #[arg(long, env = "GRINDVIS_MAX_POINTS")]
    max_points: Option<usize>,
    /// Model cache budget, MiB [default: 1024].
    #[arg(long, env = "GRINDVIS_MODEL_CACHE_MB")]
    model_cache_mb: Option<usize>,
    /// Server certificate chain (PEM): serve TLS.
    #[arg(long, env = "GRINDVIS_TLS_CERT")]
    tls_cert: Option<PathBuf>,
    /// Server private key (PEM).
    #[arg(long, env = "GRINDVIS_TLS_KEY")]
    tls_key: Option<PathBuf>,
    /// CA (PEM) for client certificates: mutual TLS.
    #[arg(long, env = "GRINDVIS_TLS_CLIENT_CA")]
    tls_client_ca: Option<PathBuf>,
    /// Bearer tokens with roles (TOML).
    #[arg(long, env = "GRINDVIS_TOKENS_FILE")]
    tokens_file: Option<PathBuf>,
}

impl ServeArgs {
    /// Defaults, then the config file, then these settings (env or flag).
    fn resolve(self) -> anyhow::Result<grindvis::config::ServiceConfig> {
        use grindvis::config::{LogFormat, ServiceConfig};
        let mut c = match &self.config {
            Some(p) => ServiceConfig::from_file(p)?,
            None => ServiceConfig::default(),
        };
        macro_rules! set {
            ($($f:ident),*) => { $( if let Some(v) = self.$f { c.$f = v; } )* };
        }
        set!(
            listen,
            data_dir,
            compute_concurrency,
            queue_length,
            compute_threads,
            max_message_mb,
            max_points,
            model_cache_mb
        );
        if self.scan_dir.is_some() {
            c.scan_dir = self.scan_dir;
        }
        if self.robot.is_some() {
            c.robot = self.robot;
        }
        if self.metrics_listen.is_some() {
            c.metrics_listen = self.metrics_listen;
        }
        for (dst, src) in [
            (&mut c.tls_cert, self.tls_cert),
            (&mut c.tls_key, self.tls_key),
            (&mut c.tls_client_ca, self.tls_client_ca),
            (&mut c.tokens_file, self.tokens_file),
        ] {
            if src.is_some() {
                *dst = src;
            }
        }
        if let Some(f) = self.log_format {
            c.log_format = match f.as_str() {
                "plain" => LogFormat::Plain,
                "json" => LogFormat::Json,
                other => anyhow::bail!(
                    "setting `log_format` (GRINDVIS_LOG_FORMAT, --log-format): `{other}` is not plain or json"
                ),
            };
        }
        c.validate()?;
        Ok(c)
    }
}

fn init_logging(format: grindvis::config::LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = match format {
        grindvis::config::LogFormat::Json => builder.json().with_current_span(true).try_init(),
        grindvis::config::LogFormat::Plain => builder.try_init(),
    };
}

/// `grindvis serve`: opens the stores, binds, serves until SIGINT/SIGTERM, drains.
fn serve(args: ServeArgs) -> anyhow::Result<ExitCode> {
    let config = args.resolve()?;
    init_logging(config.log_format);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(async move {
        use std::sync::Arc;
        let listen = config.listen;
        let metrics_addr = config.metrics_addr()?;
        let (state, problems) = grindvis::service::State::open(config)?;
        for p in &problems {
            tracing::warn!(path = %p.path.display(), reason = %p.reason, "skipped an unreadable record");
        }
        let state = Arc::new(state);
        let listener =
            tokio::net::TcpListener::bind(listen).await.with_context(|| format!("binding the gRPC address {listen}"))?;
        if !listen.ip().is_loopback() && !state.config.tls() {
            tracing::warn!(%listen, "listening beyond loopback without TLS: anyone on the network can call the service");
        }
        let (stop_tx, stop_rx) = tokio::sync::watch::channel(false);
        if let Some(addr) = metrics_addr {
            let l = grindvis::service::metrics::bind(addr)
                .await
                .with_context(|| format!("binding the metrics address {addr} (metrics_listen)"))?;
            let m = Arc::clone(&state.metrics);
            let mut rx = stop_rx.clone();
            tokio::spawn(async move {
                let stop = async move {
                    let _ = rx.wait_for(|v| *v).await;
                };
                if let Err(e) = grindvis::service::metrics::serve_metrics(l, m, stop).await {
                    tracing::error!(error = %e, "metrics server failed");
                }
            });
            tracing::info!(%addr, "metrics on http://{addr}/metrics");
        }
        tracing::info!(
            %listen,
            data_dir = %state.config.data_dir.display(),
            scan_dir = %state.scan_root.display(),
            robot = %state.robot.name,
            workpieces = state.workpieces.len(),
            calibrations = state.calibrations.len(),
            active_calibration = state.calibrations.active_id().unwrap_or_default(),
            "grindvis serving"
        );
        let shutdown = async move {
            wait_for_signal().await;
            let _ = stop_tx.send(true);
        };
        grindvis::service::serve(state, listener, shutdown).await?;
        tracing::info!("stopped");
        Ok::<_, anyhow::Error>(ExitCode::SUCCESS)
    })
}

async fn wait_for_signal() {
    #[cfg(unix)]
    {
        use tokio::signal::unix::{signal, SignalKind};
        match signal(SignalKind::terminate()) {
            Ok(mut term) => {
                tokio::select! {
                    _ = tokio::signal::ctrl_c() => {}
                    _ = term.recv() => {}
                }
            }
            Err(_) => {
                let _ = tokio::signal::ctrl_c().await;
            }
        }
    }
    #[cfg(not(unix))]
    {
        let _ = tokio::signal::ctrl_c().await;
    }
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("grindvis: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Serve(args) => serve(args),
        Command::Client { conn, cmd } => cli::client::run(&conn, cmd),
        Command::Health { conn, service } => cli::client::health(&conn, &service),
        Command::Demo { seed, report } => demo(seed, &report),
        Command::Detect { sample, scan, params, output, report, export_dir } => {
            detect_files(&sample, &scan, params.as_deref(), output.as_deref(), report.as_deref(), export_dir.as_deref())
        }
        Command::Calibrate { robot, request, output } => {
            cli::calib::calibrate_cmd(robot.as_deref(), &request, output.as_deref())
        }
        Command::Transform { robot, calibration, request, output } => {
            cli::calib::transform_cmd(robot.as_deref(), &calibration, &request, output.as_deref())
        }
        Command::FitSphere { cloud, radius, seed } => cli::calib::fit_sphere_cmd(&cloud, radius, seed),
        Command::Register { sample, scan, sac_ia, point_to_point, seed, voxel_mm } => {
            let sample = read_file(&sample).with_context(|| format!("reading sample {}", sample.display()))?;
            let scan = read_file(&scan).with_context(|| format!("reading scan {}", scan.display()))?;
            let params = RegistrationParams {
                coarse: if sac_ia { CoarseMethod::SacIa } else { CoarseMethod::Ransac },
                icp: if point_to_point { IcpMethod::PointToPoint } else { IcpMethod::PointToPlane },
                seed,
                voxel_mm,
                ..RegistrationParams::default()
            };
            let model = SampleModel::build(&sample.cloud, &params)?;
            let reg = register(&model, &scan.cloud, &params)?;
            let verdict = params.gate.check(&reg.quality);
            let out = serde_json::json!({
                "sampleToScan": iso_to_row_major(&reg.scan_from_sample),
                "fitness": reg.quality.fitness,
                "inlierRmseMm": reg.quality.inlier_rmse_mm,
                "iterations": reg.iterations,
                "converged": reg.converged,
                "coarseFitness": reg.coarse.fitness,
                "voxelMm": reg.scales.voxel_mm,
                "scanSpacingMm": reg.scan_spacing_mm,
                "timingsMs": {
                    "downsample": reg.timings.downsample_ms, "normals": reg.timings.normals_ms,
                    "features": reg.timings.features_ms, "coarse": reg.timings.coarse_ms,
                    "icp": reg.timings.icp_ms, "total": reg.timings.total_ms,
                },
                "reliable": verdict.is_ok(),
            });
            println!("{}", serde_json::to_string_pretty(&out)?);
            if let Err(why) = verdict {
                eprintln!("grindvis: {why}");
                return Ok(ExitCode::from(3));
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

/// Stage progress on stderr, only when a person is watching.
struct Progress {
    on: bool,
    start: Instant,
}

impl Progress {
    fn new() -> Self {
        Self { on: std::io::stderr().is_terminal(), start: Instant::now() }
    }

    fn stage(&self, what: &str) {
        if self.on {
            eprintln!("[{:>8.1} ms] {what}", self.start.elapsed().as_secs_f64() * 1e3);
        }
    }
}

fn detect_files(
    sample_path: &Path,
    scan_path: &Path,
    params_path: Option<&Path>,
    output: Option<&Path>,
    report: Option<&Path>,
    export_dir: Option<&Path>,
) -> anyhow::Result<ExitCode> {
    use grindvis::inspect::{detect, DetectError};
    let progress = Progress::new();
    let t_load = Instant::now();
    let params = match params_path {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading params {}", p.display()))?;
            let wire: grindvis::proto::DetectParams = serde_json::from_str(&text)
                .with_context(|| format!("params {} is not DetectParams JSON", p.display()))?;
            grindvis::wire::detect_params(&wire, "params.").with_context(|| format!("params {}", p.display()))?
        }
        None => grindvis::inspect::DetectParams::default(),
    };
    let sample = read_file(sample_path).with_context(|| format!("reading sample {}", sample_path.display()))?;
    progress.stage(&format!("sample {} points ({} non-finite dropped)", sample.cloud.len(), sample.dropped_non_finite));
    let scan = read_file(scan_path).with_context(|| format!("reading scan {}", scan_path.display()))?;
    progress.stage(&format!("scan {} points ({} non-finite dropped)", scan.cloud.len(), scan.dropped_non_finite));
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    let model = SampleModel::build(&sample.cloud, &params.registration).context("sample")?;
    progress.stage(&format!(
        "sample model: voxel {:.3} mm, {} feature points",
        model.scales.voxel_mm,
        model.coarse.cloud.len()
    ));
    let result = match detect(&model, &scan.cloud, &params) {
        Ok(r) => r,
        Err(DetectError::Unreliable { failure, .. }) => {
            eprintln!("grindvis: {failure}");
            return Ok(ExitCode::from(3));
        }
        Err(e) => return Err(e.into()),
    };
    let t = &result.registration.timings;
    progress.stage(&format!(
        "registered: fitness {:.3}, rmse {:.4} mm (normals {:.0} ms, FPFH {:.0} ms, coarse {:.0} ms, ICP {:.0} ms)",
        result.registration.quality.fitness,
        result.registration.quality.inlier_rmse_mm,
        t.normals_ms,
        t.features_ms,
        t.coarse_ms,
        t.icp_ms
    ));
    progress.stage(&format!("{} difference points, {} targets", result.difference_points, result.targets.len()));
    let response = grindvis::wire::detect_response(&result, &params, load_ms);
    let json = serde_json::to_string_pretty(&response)?;
    match output {
        Some(p) => std::fs::write(p, json + "\n").with_context(|| format!("writing {}", p.display()))?,
        None => println!("{json}"),
    }
    if let Some(p) = report {
        cli::report::write_report(p, &scan.cloud, &result)?;
        progress.stage(&format!("report {}", p.display()));
    }
    if let Some(dir) = export_dir {
        export(dir, &model, &scan.cloud, &result)?;
        progress.stage(&format!("exported to {}", dir.display()));
    }
    Ok(ExitCode::SUCCESS)
}

/// Coloured PLYs for CloudCompare / MeshLab: the registered sample (fine level, scan frame),
/// the difference cloud coloured by excess, and the path points with their normals.
fn export(
    dir: &Path,
    model: &SampleModel,
    scan: &grindvis::cloud::PointCloud,
    r: &grindvis::inspect::DetectResult,
) -> anyhow::Result<()> {
    use grindvis::cloud::PointCloud;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: &str, cloud: &PointCloud, colors: &[[u8; 3]]| -> anyhow::Result<()> {
        let path = dir.join(name);
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?,
        );
        grindvis::io::write_ply(&mut f, cloud, Some(colors)).with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    };
    let sample = model.fine.cloud.transformed(&r.registration.scan_from_sample);
    write("registered_sample.ply", &sample, &vec![[120, 140, 200]; sample.len()])?;
    let thr = r.scales.difference_threshold_mm as f32;
    let top = r.height_mm.iter().copied().fold(thr, f32::max);
    let idx: Vec<usize> = (0..scan.len()).filter(|&i| r.height_mm[i] > thr).collect();
    let diff = PointCloud::from_points(idx.iter().map(|&i| scan.points[i]).collect());
    let colors: Vec<[u8; 3]> = idx
        .iter()
        .map(|&i| {
            let t = ((r.height_mm[i] - thr) / (top - thr).max(1e-6)).clamp(0.0, 1.0);
            [(255.0 * t) as u8, (255.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8, (255.0 * (1.0 - t)) as u8]
        })
        .collect();
    write("difference.ply", &diff, &colors)?;
    let path_pts: Vec<&grindvis::inspect::PathPoint> = r.targets.iter().flat_map(|t| t.path.iter()).collect();
    let path = PointCloud::with_normals(
        path_pts.iter().map(|p| [p.position.x as f32, p.position.y as f32, p.position.z as f32]).collect(),
        path_pts.iter().map(|p| [p.normal.x as f32, p.normal.y as f32, p.normal.z as f32]).collect(),
    );
    write("path.ply", &path, &vec![[255, 0, 0]; path.len()])?;
    Ok(())
}

fn demo(seed: u64, report: &Path) -> anyhow::Result<ExitCode> {
    use grindvis::inspect::{detect, DetectParams};
    use grindvis::synth::{builtin_part, generate, SceneParams};
    let scene = generate(&builtin_part(), &SceneParams::with_seed(seed));
    println!(
        "built-in part: sample {} points (with normals), scan {} points, {} ridge(s), true rotation {:.1} deg",
        scene.sample.len(),
        scene.scan.len(),
        scene.ridges.len(),
        scene.scan_from_sample.rotation.angle().to_degrees()
    );
    let params = DetectParams::default();
    let model = SampleModel::build(&scene.sample, &params.registration)?;
    let result = detect(&model, &scene.scan, &params)?;
    let reg = &result.registration;
    let err = grindvis::math::rms_between(&scene.sample.points, &reg.scan_from_sample, &scene.scan_from_sample);
    println!(
        "registration: fitness {:.3}, inlier RMSE {:.4} mm, pose error vs truth {err:.4} mm, {:.0} ms (coarse {:.0} ms, ICP {:.0} ms, {} ICP iterations)",
        reg.quality.fitness, reg.quality.inlier_rmse_mm, reg.timings.total_ms, reg.timings.coarse_ms, reg.timings.icp_ms, reg.iterations
    );
    println!(
        "difference: {} extra-material points (threshold {:.3} mm), {} targets, detect {:.0} ms",
        result.difference_points,
        result.scales.difference_threshold_mm,
        result.targets.len(),
        result.timings.total_ms
    );
    for (t, target) in result.targets.iter().enumerate() {
        println!(
            "target {t}: {} points, length {:.1} mm, max excess {:.2} mm",
            target.points, target.length_mm, target.max_excess_mm
        );
        println!("  {:>3} {:>28} {:>24} {:>8} {:>10}", "#", "position (mm)", "normal", "excess", "to crest");
        for (k, p) in target.path.iter().enumerate() {
            let to_crest = scene
                .ridges
                .iter()
                .flat_map(|r| r.crest.iter())
                .map(|c| (nalgebra::Vector3::from(*c) - p.position).norm())
                .fold(f64::INFINITY, f64::min);
            println!(
                "  {k:>3} {:>8.2} {:>8.2} {:>9.2}  {:>7.3} {:>7.3} {:>7.3} {:>8.3} {:>9.3}",
                p.position.x, p.position.y, p.position.z, p.normal.x, p.normal.y, p.normal.z, p.excess_mm, to_crest
            );
        }
    }
    for r in &scene.ridges {
        println!("truth: ridge {:.1} mm long, {:.2} mm high, {:.1} mm wide", r.length_mm, r.height_mm, r.width_mm);
    }
    cli::report::write_report(report, &scene.scan, &result)?;
    println!("report: {}", report.display());
    Ok(ExitCode::SUCCESS)
}
