//! `grindvis serve`: settings from the config file, `GRINDVIS_*` variables and flags (in that
//! order of precedence, lowest first), logging, and the server until SIGINT or SIGTERM.

use std::io::IsTerminal;
use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;

/// `grindvis serve` settings; each overrides the config file.
#[derive(clap::Args, Debug, Default)]
pub struct ServeArgs {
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
    /// HTTP address of the commissioning page (/) and Prometheus /metrics, empty to disable
    /// [default: 127.0.0.1:9464].
    #[arg(long, env = "GRINDVIS_METRICS_LISTEN")]
    metrics_listen: Option<String>,
    /// Detects the commissioning page keeps in memory [default: 10].
    #[arg(long, env = "GRINDVIS_PAGE_HISTORY")]
    page_history: Option<usize>,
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
    /// Largest cloud, points [default: 10000000].
    #[arg(long, env = "GRINDVIS_MAX_POINTS")]
    max_points: Option<usize>,
    /// Largest mesh sample, triangles [default: 2000000].
    #[arg(long, env = "GRINDVIS_MAX_TRIANGLES")]
    max_triangles: Option<usize>,
    /// Organized captures: mixed-pixel angle, degrees; 0 off [default: 15].
    #[arg(long, env = "GRINDVIS_MIXED_PIXEL_ANGLE_DEG")]
    mixed_pixel_angle_deg: Option<f64>,
    /// Drop points below this confidence (0–1); 0 off [default: 0].
    #[arg(long, env = "GRINDVIS_MIN_CONFIDENCE")]
    min_confidence: Option<f64>,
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
    fn resolve(self) -> anyhow::Result<grindvis_service::config::ServiceConfig> {
        use grindvis_service::config::{LogFormat, ServiceConfig};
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
            max_triangles,
            page_history,
            mixed_pixel_angle_deg,
            min_confidence,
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

fn init_logging(format: grindvis_service::config::LogFormat) {
    let filter = tracing_subscriber::EnvFilter::try_from_default_env()
        .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info"));
    let builder = tracing_subscriber::fmt()
        .with_env_filter(filter)
        .with_writer(std::io::stderr)
        .with_ansi(std::io::stderr().is_terminal());
    let _ = match format {
        grindvis_service::config::LogFormat::Json => builder.json().with_current_span(true).try_init(),
        grindvis_service::config::LogFormat::Plain => builder.try_init(),
    };
}

/// `grindvis serve`: opens the stores, binds, serves until SIGINT/SIGTERM, drains.
pub fn serve(args: ServeArgs) -> anyhow::Result<ExitCode> {
    let config = args.resolve()?;
    init_logging(config.log_format);
    let rt = tokio::runtime::Builder::new_multi_thread().worker_threads(2).enable_all().build()?;
    rt.block_on(async move {
        use std::sync::Arc;
        let listen = config.listen;
        let metrics_addr = config.metrics_addr()?;
        let (state, problems) = grindvis_service::State::open(config)?;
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
            let l = grindvis_service::page::bind(addr)
                .await
                .with_context(|| format!("binding the HTTP address {addr} (metrics_listen)"))?;
            let s = Arc::clone(&state);
            let mut rx = stop_rx.clone();
            let scheme = if state.config.tls() { "https" } else { "http" };
            // Load the TLS files and tokens now, so a bad file stops the start, not the page.
            grindvis_service::page::check_http_settings(&state.config)?;
            tokio::spawn(async move {
                let stop = async move {
                    let _ = rx.wait_for(|v| *v).await;
                };
                if let Err(e) = grindvis_service::page::serve_http(s, l, stop).await {
                    tracing::error!(error = %e, "HTTP server failed");
                }
            });
            tracing::info!(%addr, "commissioning page on {scheme}://{addr}/, metrics on {scheme}://{addr}/metrics");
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
        grindvis_service::serve(state, listener, shutdown).await?;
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
