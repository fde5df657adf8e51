//! The HTTP listener beside the gRPC port: Prometheus `/metrics` and the commissioning page.
//!
//! | route | what | token |
//! |---|---|---|
//! | `GET /` | the page (`web/`, built with Vite into one HTML file, embedded) | no: it holds no data |
//! | `GET /api/state` | health, version, robot model, active calibration, workpieces, queue | operator |
//! | `GET /api/detects` | the last Detects' summaries, newest first | operator |
//! | `GET /api/detects/{id}` | one Detect's [`DetectView`]: clouds, paths, gate, timings | operator |
//! | `GET /metrics` | Prometheus text exposition | no (scrapers) |
//!
//! With `tokens_file` set, the API answers 401 without a valid `Authorization: Bearer` token
//! (any role); with `tls_cert`/`tls_key` set, the listener speaks TLS with the gRPC port's
//! certificate, and requires a client certificate when `tls_client_ca` is set.

pub mod history;
pub mod view;

use std::future::Future;
use std::net::SocketAddr;
use std::sync::Arc;
use std::time::Instant;

use axum::extract::{Path as UrlPath, State};
use axum::http::{header, HeaderMap, HeaderValue, StatusCode};
use axum::middleware::{self, Next};
use axum::response::{IntoResponse, Response};
use axum::routing::get;
use serde::Serialize;

pub use history::History;
pub use view::{DetectSummary, DetectView, Layer, Layers, Verdict};

use crate::auth::Tokens;
use crate::{proto, ServeError};

/// The page: `web/dist/index.html`, the output of `npm run build` in `web/` (committed, so
/// building the service needs no Node).
pub const PAGE_HTML: &str = include_str!("../../../../web/dist/index.html");

/// The marker the offline copy of the page replaces with a [`DetectView`] (the page reads it
/// instead of the API when it holds one).
pub const VIEW_MARKER: &str = r#"<script id="grindvis-view" type="application/json">null</script>"#;

/// The page with `view` inlined: a self-contained HTML file that opens with no service.
pub fn offline_page(view: &DetectView) -> Result<String, serde_json::Error> {
    // `<` only occurs inside JSON strings, where `\u003c` is the same character and can
    // neither end the script element (`</script>`) nor open a comment (`<!--`).
    let json = serde_json::to_string(view)?.replace('<', "\\u003c");
    let inlined = format!(r#"<script id="grindvis-view" type="application/json">{json}</script>"#);
    Ok(PAGE_HTML.replacen(VIEW_MARKER, &inlined, 1))
}

/// The service's state as the page shows it.
#[derive(Debug, Serialize)]
#[serde(rename_all = "camelCase")]
struct ServiceState {
    service: &'static str,
    version: &'static str,
    health: &'static str,
    uptime_s: f64,
    grpc_listen: String,
    tls: bool,
    auth: bool,
    robot: RobotSummary,
    active_calibration: Option<proto::Calibration>,
    calibrations: usize,
    workpieces: Vec<proto::Workpiece>,
    queue_depth: usize,
    compute_concurrency: usize,
    queue_length: usize,
    history_capacity: usize,
}

#[derive(Debug, Serialize)]
#[serde(rename_all = "camelCase")]
struct RobotSummary {
    name: String,
    joints: usize,
    mount_joint: usize,
}

#[derive(Clone)]
struct App {
    state: Arc<crate::State>,
    tokens: Option<Arc<Tokens>>,
    started: Instant,
}

fn json<T: Serialize>(value: &T) -> Response {
    match serde_json::to_vec(value) {
        Ok(body) => {
            ([(header::CONTENT_TYPE, "application/json"), (header::CACHE_CONTROL, "no-store")], body).into_response()
        }
        Err(e) => error(StatusCode::INTERNAL_SERVER_ERROR, &format!("encoding the answer: {e}")),
    }
}

fn error(status: StatusCode, message: &str) -> Response {
    let body = serde_json::json!({ "error": message }).to_string();
    let mut r = (status, [(header::CONTENT_TYPE, "application/json")], body).into_response();
    if status == StatusCode::UNAUTHORIZED {
        r.headers_mut().insert(header::WWW_AUTHENTICATE, HeaderValue::from_static("Bearer realm=\"grindvis\""));
    }
    r
}

impl App {
    /// `Ok` when the request carries a known token or, with no tokens configured, when it is
    /// addressed to an IP address or `localhost`: a web page the operator opens elsewhere
    /// could otherwise point a DNS name of its own at this listener and read the API
    /// (DNS rebinding).
    fn authorize(&self, headers: &HeaderMap) -> Result<(), Response> {
        let Some(tokens) = &self.tokens else {
            let host = headers.get(header::HOST).and_then(|h| h.to_str().ok()).unwrap_or("");
            return if host_is_address(host) {
                Ok(())
            } else {
                Err(error(
                    StatusCode::FORBIDDEN,
                    "without tokens the API answers only requests addressed to an IP address or localhost; \
                     open the page by address, or configure tokens_file",
                ))
            };
        };
        let presented = headers.get(header::AUTHORIZATION).map(HeaderValue::as_bytes).and_then(crate::auth::bearer);
        let Some(presented) = presented else {
            return Err(error(
                StatusCode::UNAUTHORIZED,
                "this service needs a token: send `Authorization: Bearer <token>`",
            ));
        };
        match tokens.identify(presented) {
            Some(_) => Ok(()),
            None => Err(error(StatusCode::UNAUTHORIZED, "unknown token")),
        }
    }

    fn service_state(&self) -> ServiceState {
        let s = &self.state;
        let c = &s.config;
        let active_calibration =
            s.calibrations.active_id().and_then(|id| s.calibrations.get(&id).ok()).and_then(|r| r.calibration);
        ServiceState {
            service: "grindvis",
            version: env!("CARGO_PKG_VERSION"),
            health: "SERVING",
            uptime_s: self.started.elapsed().as_secs_f64(),
            grpc_listen: c.listen.to_string(),
            tls: c.tls(),
            auth: self.tokens.is_some(),
            robot: RobotSummary {
                name: s.robot.name.clone(),
                joints: s.robot.joints.len(),
                mount_joint: s.robot.mount_joint,
            },
            active_calibration,
            calibrations: s.calibrations.len(),
            workpieces: s.workpieces.list(),
            queue_depth: s.compute.depth(),
            compute_concurrency: c.compute_concurrency,
            queue_length: c.queue_length,
            history_capacity: s.history.capacity(),
        }
    }
}

/// Whether a `Host` header names an IP address or `localhost` (with or without a port).
fn host_is_address(host: &str) -> bool {
    let name = match host.strip_prefix('[') {
        Some(v6) => return v6.split(']').next().is_some_and(|a| a.parse::<std::net::Ipv6Addr>().is_ok()),
        None => host.rsplit_once(':').map_or(host, |(h, port)| if port.parse::<u16>().is_ok() { h } else { host }),
    };
    name.eq_ignore_ascii_case("localhost") || name.parse::<std::net::Ipv4Addr>().is_ok()
}

/// The page: one HTML file with its scripts and styles inlined.
async fn page() -> impl IntoResponse {
    (
        [
            (header::CONTENT_TYPE, "text/html; charset=utf-8"),
            (header::CACHE_CONTROL, "no-cache"),
            (
                header::CONTENT_SECURITY_POLICY,
                "default-src 'self'; script-src 'self' 'unsafe-inline'; style-src 'self' 'unsafe-inline'; \
                 img-src 'self' data: blob:; connect-src 'self'",
            ),
        ],
        PAGE_HTML,
    )
}

async fn metrics(State(a): State<App>) -> impl IntoResponse {
    ([(header::CONTENT_TYPE, "text/plain; version=0.0.4")], a.state.metrics.encode())
}

/// In front of every `/api` route: [`App::authorize`].
async fn guard(State(a): State<App>, req: axum::extract::Request, next: Next) -> Response {
    match a.authorize(req.headers()) {
        Ok(()) => next.run(req).await,
        Err(r) => r,
    }
}

async fn service_state(State(a): State<App>) -> Response {
    json(&a.service_state())
}

async fn detects(State(a): State<App>) -> Response {
    json(&a.state.history.summaries())
}

async fn detect(State(a): State<App>, UrlPath(id): UrlPath<String>) -> Response {
    let Ok(n) = id.parse::<u64>() else {
        return error(StatusCode::BAD_REQUEST, &format!("detect id `{id}` is not a number"));
    };
    match a.state.history.get(n) {
        Some(v) => json(&*v),
        None => error(
            StatusCode::NOT_FOUND,
            &format!("detect {n} is not kept (the last {} are)", a.state.history.capacity()),
        ),
    }
}

/// The page's router over `state`; `tokens` guard the API.
pub fn router(state: Arc<crate::State>, tokens: Option<Arc<Tokens>>) -> axum::Router {
    let app = App { state, tokens, started: Instant::now() };
    let api = axum::Router::new()
        .route("/api/state", get(service_state))
        .route("/api/detects", get(detects))
        .route("/api/detects/{id}", get(detect))
        .route_layer(middleware::from_fn_with_state(app.clone(), guard));
    axum::Router::new()
        .route("/", get(page))
        .route("/index.html", get(page))
        .route("/metrics", get(metrics))
        .merge(api)
        .fallback(|| async { error(StatusCode::NOT_FOUND, "no such page: try / or /metrics") })
        .with_state(app)
}

/// Serves the page and `/metrics` on `listener` until `shutdown` resolves: TLS when the
/// config gives a certificate, the API behind the config's tokens.
///
/// # Errors
/// The TLS files or the tokens file cannot be loaded.
pub async fn serve_http(
    state: Arc<crate::State>,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let tokens = crate::auth::load_tokens(&state.config)?;
    let tls = crate::tls::server_config(&state.config)?;
    let app = router(state, tokens);
    let r = match tls {
        Some(cfg) => {
            let l = crate::tls::TlsListener::new(listener, cfg);
            axum::serve(l, app).with_graceful_shutdown(shutdown).await
        }
        None => axum::serve(listener, app).with_graceful_shutdown(shutdown).await,
    };
    r.map_err(|e| ServeError::Transport(e.to_string()))
}

/// Loads the HTTP listener's TLS files and tokens, as [`serve_http`] will, to fail a start
/// early with the setting named.
///
/// # Errors
/// As [`serve_http`].
pub fn check_http_settings(config: &crate::config::ServiceConfig) -> Result<(), ServeError> {
    crate::auth::load_tokens(config)?;
    crate::tls::server_config(config)?;
    Ok(())
}

/// Binds the page's listener.
///
/// # Errors
/// The address cannot be bound.
pub async fn bind(addr: SocketAddr) -> std::io::Result<tokio::net::TcpListener> {
    tokio::net::TcpListener::bind(addr).await
}

#[cfg(test)]
mod tests {
    use super::view::{failed, Layer, MAX_RIVAL_POINTS, MAX_SAMPLE_POINTS, MAX_SCAN_POINTS};
    use super::*;
    use grindvis_core::cloud::PointCloud;

    /// The largest view the page is sent: a 1.5M-point scan with its deviations, the sample
    /// and a rival — under 5 MB whatever the scan's size, since the layers are capped.
    #[test]
    fn a_view_of_a_large_scan_stays_under_five_megabytes() {
        let grid = |n: usize, s: f32| -> PointCloud {
            let w = (n as f64).sqrt() as usize;
            PointCloud::from_points((0..n).map(|i| [(i % w) as f32 * s, (i / w) as f32 * s, 400.0]).collect())
        };
        let scan = grid(1_500_000, 0.1);
        let dev: Vec<f32> =
            (0..scan.len()).map(|i| if i % 9 == 0 { f32::NAN } else { (i % 300) as f32 * 0.01 }).collect();
        let sample = grid(400_000, 0.2);
        let view = DetectView {
            summary: failed(tonic::Code::Ok, String::new()),
            scan: Some(Layer::new(&scan, None, Some(&dev), MAX_SCAN_POINTS)),
            sample: Some(Layer::new(&sample, None, None, MAX_SAMPLE_POINTS)),
            rival: Some(Layer::new(&sample, None, None, MAX_RIVAL_POINTS)),
            paths: Vec::new(),
        };
        let bytes = serde_json::to_vec(&view).unwrap().len();
        assert!(bytes < 5_000_000, "{bytes} bytes");
        assert!(view.scan.as_ref().unwrap().count <= MAX_SCAN_POINTS);
    }

    #[test]
    fn only_addresses_and_localhost_pass_without_tokens() {
        for ok in ["127.0.0.1:9464", "10.0.0.7", "localhost:9464", "LOCALHOST", "[::1]:9464", "[fe80::1]"] {
            assert!(host_is_address(ok), "{ok}");
        }
        for bad in ["evil.example:9464", "evil.example", "", "127.0.0.1.evil.example", "[nope]:1"] {
            assert!(!host_is_address(bad), "{bad}");
        }
    }

    /// The offline page carries the view inside its script element, whatever its strings hold.
    #[test]
    fn the_offline_page_inlines_the_view_safely() {
        let mut s = failed(tonic::Code::NotFound, "workpiece `</script><!--x` not found".into());
        s.workpiece = "</script><script>alert(1)</script>".into();
        let html = offline_page(&DetectView::new(s, Layers::default(), Vec::new())).unwrap();
        assert!(!html.contains(VIEW_MARKER), "the marker is replaced");
        let start = html.find(r#"<script id="grindvis-view" type="application/json">"#).unwrap();
        let body = &html[start..];
        let json_start = body.find('>').unwrap() + 1;
        let json_end = body.find("</script>").unwrap();
        let v: serde_json::Value = serde_json::from_str(&body[json_start..json_end]).unwrap();
        assert_eq!(v["workpiece"], "</script><script>alert(1)</script>");
        assert_eq!(v["message"], "workpiece `</script><!--x` not found");
    }
}
