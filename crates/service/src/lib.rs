//! # grindvis-service
//!
//! The gRPC service `grindvis.v1.VisionService` (tonic), with server reflection, the standard
//! health service and Prometheus metrics. The only crate of grindvis that knows the wire
//! format: it turns requests into calls of `grindvis-core` on files of `grindvis-io`.
//!
//! [`State`] holds the stores, the model cache, the compute pool and the metrics;
//! [`serve`] runs the server on a bound listener until a shutdown future resolves, then
//! drains in-flight RPCs. The RPC handlers validate on the runtime (cheap), run heavy work on
//! [`compute::Compute`], and map every error to the code `docs/DESIGN.md` names ([`status`]).
//!
//! # Layout
//!
//! | module | what lives there |
//! |---|---|
//! | [`proto`] | generated wire types of `proto/grindvis/v1/vision.proto` (with proto3 JSON) |
//! | [`wire`] | proto ↔ domain conversions with field-naming errors; the stored records |
//! | `handlers` | the RPCs: validate → convert → run on the pool → convert |
//! | [`status`] | domain errors → gRPC status codes |
//! | [`compute`] | the bounded compute queue on a rayon pool: deadlines, cancellation |
//! | [`auth`] | TLS, bearer tokens and roles |
//! | [`metrics`] | Prometheus metrics and the HTTP listener that serves them |
//! | [`config`] | service settings: file, `GRINDVIS_*` environment, flags |
#![deny(missing_docs)]

pub mod auth;
pub mod compute;
pub mod config;
mod handlers;
pub mod metrics;
pub mod status;
pub mod wire;

/// Generated wire types (`grindvis.v1`), with serde impls for the proto3 JSON mapping.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod proto {
    tonic::include_proto!("grindvis.v1");
    pub use crate::wire::packed::PackedPoints;
    include!(concat!(env!("OUT_DIR"), "/grindvis.v1.serde.rs"));
}

use std::future::Future;
use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use tonic::Status;

use crate::config::{ConfigError, ServiceConfig};
use crate::proto::vision_service_server::VisionServiceServer;
use grindvis_core::cloud::PointCloud;
use grindvis_core::registration::{RegistrationParams, SampleModel};
use grindvis_core::robot::RobotModel;
use grindvis_io::store::{CalibrationStore, ModelCache, StoreError, StoreProblem, StoredWorkpiece, WorkpieceStore};
use grindvis_io::{file_err, load_robot_model, RobotFileError};

pub use handlers::Service;

/// Why the service could not start.
#[derive(Debug, thiserror::Error)]
pub enum ServeError {
    /// A setting is wrong.
    #[error(transparent)]
    Config(#[from] ConfigError),
    /// The robot model file is wrong.
    #[error(transparent)]
    Robot(#[from] RobotFileError),
    /// A store could not be opened.
    #[error(transparent)]
    Store(#[from] StoreError),
    /// The compute pool could not start.
    #[error("compute pool: {0}")]
    Pool(String),
    /// The server failed.
    #[error("server: {0}")]
    Transport(String),
    /// TLS or token settings could not be loaded.
    #[error("setting `{setting}`: {reason}")]
    Security {
        /// The setting.
        setting: &'static str,
        /// What is wrong.
        reason: String,
    },
}

/// Everything the handlers share.
#[derive(Debug)]
pub struct State {
    /// The configuration in effect.
    pub config: ServiceConfig,
    /// The robot model calibrations and transforms use.
    pub robot: RobotModel,
    /// The canonical scan directory (`path` sources must resolve inside it).
    pub scan_root: PathBuf,
    /// The workpiece library.
    pub workpieces: WorkpieceStore<proto::Workpiece>,
    /// The calibration history.
    pub calibrations: CalibrationStore<proto::CalibrateResponse>,
    /// Built sample models.
    pub cache: ModelCache,
    /// The compute pool.
    pub compute: compute::Compute,
    /// Metrics.
    pub metrics: Arc<metrics::Metrics>,
}

impl State {
    /// Validates the config, loads the robot model and opens the stores (creating the data
    /// and scan directories). Returns the records skipped because they could not be read.
    pub fn open(config: ServiceConfig) -> Result<(Self, Vec<StoreProblem>), ServeError> {
        config.validate()?;
        let robot = match &config.robot {
            Some(p) => load_robot_model(p)?,
            None => RobotModel::example(),
        };
        let (workpieces, mut problems) = WorkpieceStore::open(&config.data_dir.join("workpieces"))?;
        let (calibrations, p2) = CalibrationStore::open(&config.data_dir.join("calibrations"))?;
        problems.extend(p2);
        let scan_dir = config.scan_dir();
        std::fs::create_dir_all(&scan_dir)
            .map_err(file_err("creating scan directory", &scan_dir))
            .map_err(StoreError::from)?;
        let scan_root = scan_dir
            .canonicalize()
            .map_err(file_err("resolving scan directory", &scan_dir))
            .map_err(StoreError::from)?;
        let compute = compute::Compute::new(config.compute_threads, config.compute_concurrency, config.queue_length)
            .map_err(|e| ServeError::Pool(e.to_string()))?;
        let cache = ModelCache::new(config.model_cache_mb.saturating_mul(1 << 20));
        let state = Self {
            config,
            robot,
            scan_root,
            workpieces,
            calibrations,
            cache,
            compute,
            metrics: Arc::new(metrics::Metrics::default()),
        };
        Ok((state, problems))
    }

    /// Resolves a `path` source strictly inside the scan directory: no `..`, and after
    /// following symlinks still inside. Escapes are `PERMISSION_DENIED`.
    pub fn resolve_scan_path(&self, rel: &str, field: &str) -> Result<PathBuf, Status> {
        if rel.is_empty() {
            return Err(Status::invalid_argument(format!("{field}: is empty")));
        }
        let p = Path::new(rel);
        if p.components().any(|c| matches!(c, Component::ParentDir)) {
            return Err(Status::permission_denied(format!(
                "{field}: `{rel}` contains `..`; paths must stay inside the scan directory"
            )));
        }
        let joined = if p.is_absolute() { p.to_path_buf() } else { self.scan_root.join(p) };
        let canonical = joined.canonicalize().map_err(|e| {
            if e.kind() == std::io::ErrorKind::NotFound {
                Status::not_found(format!("{field}: `{rel}` does not exist in the scan directory"))
            } else {
                Status::permission_denied(format!("{field}: `{rel}` cannot be opened: {e}"))
            }
        })?;
        if !canonical.starts_with(&self.scan_root) {
            return Err(Status::permission_denied(format!(
                "{field}: `{rel}` resolves outside the scan directory {}",
                self.scan_root.display()
            )));
        }
        if !canonical.is_file() {
            return Err(Status::invalid_argument(format!("{field}: `{rel}` is not a file")));
        }
        Ok(canonical)
    }

    /// A cloud from a wire `PointCloud` (inline, file bytes, or a path in the scan
    /// directory), within the configured point limit. Taken by value: inline points become
    /// the cloud without a copy.
    pub fn load_cloud(&self, c: Option<proto::PointCloud>, field: &str) -> Result<PointCloud, Status> {
        use proto::point_cloud::Source;
        let c = c.ok_or_else(|| Status::invalid_argument(format!("{field}: is missing")))?;
        let cloud = match c.source {
            Some(Source::Points(p)) => {
                if p.xyz.len() / 3 > self.config.max_points {
                    return Err(self.too_many(field, p.xyz.len() / 3));
                }
                p.into_cloud(&format!("{field}.points")).map_err(status::field)?
            }
            Some(Source::File(bytes)) => grindvis_io::read_bytes_limited(&bytes, None, Some(self.config.max_points))
                .map(|l| l.cloud)
                .map_err(|e| self.io_status(&format!("{field}.file"), e))?,
            Some(Source::Path(rel)) => {
                let path = self.resolve_scan_path(&rel, &format!("{field}.path"))?;
                grindvis_io::read_file_limited(&path, Some(self.config.max_points))
                    .map(|l| l.cloud)
                    .map_err(|e| self.io_status(&format!("{field}.path"), e))?
            }
            None => return Err(Status::invalid_argument(format!("{field}: is empty; give points, path or file"))),
        };
        if cloud.len() > self.config.max_points {
            return Err(self.too_many(field, cloud.len()));
        }
        if cloud.is_empty() {
            return Err(Status::invalid_argument(format!("{field}: has no finite points")));
        }
        Ok(cloud)
    }

    fn io_status(&self, field: &str, e: grindvis_io::CloudIoError) -> Status {
        match e {
            grindvis_io::CloudIoError::TooManyPoints { declared, .. } => self.too_many(field, declared),
            e => Status::invalid_argument(format!("{field}: {e}")),
        }
    }

    fn too_many(&self, field: &str, n: usize) -> Status {
        Status::resource_exhausted(format!(
            "{field}: {n} points exceeds max_points = {}; downsample the cloud or raise the limit",
            self.config.max_points
        ))
    }

    /// Cache key of a workpiece's model: its id and version (creation time) and the
    /// parameters the model depends on.
    pub fn model_key(meta: &proto::Workpiece, params: &RegistrationParams) -> String {
        let created = meta.created.as_ref().map_or((0, 0), |t| (t.seconds, t.nanos));
        format!(
            "{}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}",
            meta.id,
            created,
            params.voxel_mm,
            params.normal_radius_mm,
            params.feature_radius_mm,
            params.icp_max_distance_mm,
            params.sample_viewpoint
        )
    }

    /// The cached model of a stored workpiece for `params`, building (and caching) it when
    /// absent. Runs on the compute pool.
    pub fn workpiece_model(
        &self,
        w: &StoredWorkpiece<proto::Workpiece>,
        params: &RegistrationParams,
    ) -> Result<Arc<SampleModel>, Status> {
        let key = Self::model_key(&w.meta, params);
        if let Some(m) = self.cache.get(&key) {
            self.metrics.cache_hits.inc();
            return Ok(m);
        }
        self.metrics.cache_misses.inc();
        let t = std::time::Instant::now();
        let sample = self.workpieces.load_sample(w).map_err(|e| status::store(e, "workpiece"))?;
        let model = Arc::new(SampleModel::build(&sample, params).map_err(status::registration)?);
        self.metrics.stage_ms("sample_model", t.elapsed().as_secs_f64() * 1e3);
        self.cache.insert(&key, &w.meta.id, Arc::clone(&model));
        self.metrics.cache_bytes.set(self.cache.usage().0 as i64);
        Ok(model)
    }
}

/// The descriptor set of `grindvis.v1` (for reflection).
pub const FILE_DESCRIPTOR_SET: &[u8] = include_bytes!(concat!(env!("OUT_DIR"), "/grindvis_descriptor.bin"));

/// Runs the gRPC server on `listener` until `shutdown` resolves, then stops accepting,
/// marks health NOT_SERVING and drains in-flight RPCs.
pub async fn serve(
    state: Arc<State>,
    listener: tokio::net::TcpListener,
    shutdown: impl Future<Output = ()> + Send + 'static,
) -> Result<(), ServeError> {
    let (reporter, health) = tonic_health::server::health_reporter();
    // Reflection v1 and, for older grpcurl and grpcio-reflection, v1alpha.
    let reflection = || {
        tonic_reflection::server::Builder::configure()
            .register_encoded_file_descriptor_set(FILE_DESCRIPTOR_SET)
            .register_encoded_file_descriptor_set(tonic_health::pb::FILE_DESCRIPTOR_SET)
    };
    let reflection_v1 = reflection().build_v1().map_err(|e| ServeError::Transport(e.to_string()))?;
    let reflection_v1alpha = reflection().build_v1alpha().map_err(|e| ServeError::Transport(e.to_string()))?;
    let limit = state.config.max_message_mb.saturating_mul(1 << 20);
    let vision = VisionServiceServer::new(Service::new(Arc::clone(&state)))
        .max_decoding_message_size(limit)
        .max_encoding_message_size(limit);
    // The stores are open (State::open), so the service is ready.
    reporter.set_serving::<VisionServiceServer<Service>>().await;
    reporter.set_service_status("", tonic_health::ServingStatus::Serving).await;
    warm_models(&state);
    let reporter2 = reporter.clone();
    let on_shutdown = async move {
        shutdown.await;
        reporter2.set_not_serving::<VisionServiceServer<Service>>().await;
        reporter2.set_service_status("", tonic_health::ServingStatus::NotServing).await;
        tracing::info!("shutting down: draining in-flight RPCs");
    };
    let tokens = match &state.config.tokens_file {
        Some(p) => Some(Arc::new(
            auth::Tokens::load(p).map_err(|reason| ServeError::Security { setting: "tokens_file", reason })?,
        )),
        None => None,
    };
    // Scans are tens of MB: HTTP/2's default 64 KiB windows would make the client wait for
    // a window update every 64 KiB, and its default 16 KiB frames cost a header and a copy
    // each (1 MiB frames: 18.8 MB scan transfer + decode 13.7 -> 9.8 ms, BENCHMARKS.md).
    let mut builder = tonic::transport::Server::builder()
        .initial_stream_window_size(Some(8 << 20))
        .initial_connection_window_size(Some(16 << 20))
        .max_frame_size(Some(1 << 20));
    if let Some(tls) = tls_config(&state.config)? {
        builder =
            builder.tls_config(tls).map_err(|e| ServeError::Security { setting: "tls_cert", reason: e.to_string() })?;
    }
    builder
        .layer(compute::ArrivalLayer)
        .layer(auth::AuthLayer(tokens))
        .add_service(health)
        .add_service(reflection_v1)
        .add_service(reflection_v1alpha)
        .add_service(vision)
        .serve_with_incoming_shutdown(incoming(listener), on_shutdown)
        .await
        .map_err(|e| ServeError::Transport(e.to_string()))
}

/// The accepted connections of `listener`, with `TCP_NODELAY` and TCP keep-alive set.
///
/// Without `TCP_NODELAY` a response written as several segments (headers, message,
/// trailers) waits for the client's delayed ACK, 40 ms on Linux: that was most of a Detect
/// RPC's overhead over the library (BENCHMARKS.md). Keep-alive probes find a cell
/// controller that vanished without closing its connection.
fn incoming(listener: tokio::net::TcpListener) -> tonic::transport::server::TcpIncoming {
    tonic::transport::server::TcpIncoming::from(listener)
        .with_nodelay(Some(true))
        .with_keepalive(Some(std::time::Duration::from_secs(60)))
}

fn tls_config(c: &ServiceConfig) -> Result<Option<tonic::transport::ServerTlsConfig>, ServeError> {
    let read = |setting: &'static str, p: &Path| {
        std::fs::read(p).map_err(|e| ServeError::Security { setting, reason: format!("{}: {e}", p.display()) })
    };
    let (Some(cert), Some(key)) = (&c.tls_cert, &c.tls_key) else { return Ok(None) };
    let identity = tonic::transport::Identity::from_pem(read("tls_cert", cert)?, read("tls_key", key)?);
    let mut tls = tonic::transport::ServerTlsConfig::new().identity(identity);
    if let Some(ca) = &c.tls_client_ca {
        tls = tls.client_ca_root(tonic::transport::Certificate::from_pem(read("tls_client_ca", ca)?));
    }
    Ok(Some(tls))
}

/// Rebuilds the stored workpieces' models in the background after a start (measured faster
/// than loading serialised models would be worth: see BENCHMARKS.md), so the first Detect of
/// each pays only for its scan.
fn warm_models(state: &Arc<State>) {
    let list = state.workpieces.list();
    if list.is_empty() {
        return;
    }
    let st = Arc::clone(state);
    std::thread::spawn(move || {
        for meta in list {
            let Ok(w) = st.workpieces.get(&meta.id) else { continue };
            let params = meta
                .params
                .as_ref()
                .map(|p| crate::wire::detect_params(p, "params."))
                .transpose()
                .ok()
                .flatten()
                .unwrap_or_default();
            let r = st.compute_pool_install(|| st.workpiece_model(&w, &params.registration));
            if let Err(e) = r {
                tracing::warn!(workpiece = %meta.id, error = %e.message(), "could not rebuild the sample model");
            }
        }
    });
}

impl State {
    /// Runs `f` inside the compute pool (so its parallel stages use the pool's threads).
    pub fn compute_pool_install<T: Send>(&self, f: impl FnOnce() -> T + Send) -> T {
        self.compute.install(f)
    }
}

#[cfg(test)]
mod tests {
    use tokio_stream::StreamExt;

    /// Accepted connections have Nagle's algorithm off: with it on, a response written as
    /// several segments waited ~40 ms for the client's delayed ACK.
    #[tokio::test]
    async fn accepted_connections_have_nodelay() {
        let listener = tokio::net::TcpListener::bind("127.0.0.1:0").await.unwrap();
        let addr = listener.local_addr().unwrap();
        let mut inc = super::incoming(listener);
        let _client = tokio::net::TcpStream::connect(addr).await.unwrap();
        let accepted = inc.next().await.unwrap().unwrap();
        assert!(accepted.nodelay().unwrap(), "TCP_NODELAY is not set on an accepted connection");
        #[cfg(target_os = "linux")]
        {
            use std::os::fd::AsRawFd;
            let (mut on, mut len) = (0 as libc::c_int, std::mem::size_of::<libc::c_int>() as libc::socklen_t);
            // SAFETY: the fd is open for the duration of the call and `on`/`len` are valid
            // out-pointers of the sizes given.
            let rc = unsafe {
                libc::getsockopt(
                    accepted.as_raw_fd(),
                    libc::SOL_SOCKET,
                    libc::SO_KEEPALIVE,
                    (&mut on as *mut libc::c_int).cast(),
                    &mut len,
                )
            };
            assert_eq!(rc, 0);
            assert_ne!(on, 0, "SO_KEEPALIVE is not set on an accepted connection");
        }
    }
}
