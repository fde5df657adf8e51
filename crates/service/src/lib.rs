//! # grindvis-service
//!
//! The gRPC service `grindvis.v1.VisionService` (tonic), with server reflection, the standard
//! health service and Prometheus metrics. The only crate of grindvis that knows the wire
//! format: it turns requests into calls of `grindvis-core` on files of `grindvis-io`.
//!
//! [`State`] holds the stores, the model cache, the compute pool and the metrics;
//! [`serve`] runs the server on a bound listener until a shutdown future resolves, then
//! drains in-flight RPCs. The RPC handlers validate on the runtime (cheap), run heavy work on
//! [`compute::Compute`], and map every error to the code `docs/DESIGN.md` names ([`error`]).
//!
//! # Layout
//!
//! | module | what lives there |
//! |---|---|
//! | [`proto`] | generated wire types of `proto/grindvis/v1/vision.proto` (with proto3 JSON) |
//! | [`wire`] | proto ↔ domain conversions with field-naming errors; the stored records |
//! | [`rpc`] | one file per RPC: validate → convert → run on the pool → convert |
//! | [`error`] | [`RpcError`] and the one exhaustive map from domain errors to gRPC codes |
//! | `state.rs` | [`State`]: stores, cache, pool, metrics; the cloud and calibration loaders |
//! | [`compute`] | the bounded compute queue on a rayon pool: deadlines, cancellation |
//! | [`auth`] | TLS, bearer tokens and roles |
//! | [`metrics`] | Prometheus metrics |
//! | [`page`] | the HTTP listener: the commissioning page, its API, `/metrics`; the Detect history |
//! | `tls.rs` | TLS for the HTTP listener (rustls, the gRPC port's files) |
//! | [`config`] | service settings: file, `GRINDVIS_*` environment, flags |
#![deny(missing_docs)]

pub mod auth;
pub mod compute;
pub mod config;
pub mod error;
pub mod metrics;
pub mod page;
pub mod rpc;
mod state;
mod tls;
pub mod wire;

/// Generated wire types (`grindvis.v1`), with serde impls for the proto3 JSON mapping.
#[allow(missing_docs, clippy::all, clippy::pedantic)]
pub mod proto {
    tonic::include_proto!("grindvis.v1");
    pub use crate::wire::packed::PackedPoints;
    include!(concat!(env!("OUT_DIR"), "/grindvis.v1.serde.rs"));
}

use std::future::Future;
use std::path::Path;
use std::sync::Arc;

use grindvis_io::store::StoreError;
use grindvis_io::RobotFileError;

use crate::config::{ConfigError, ServiceConfig};
use crate::proto::vision_service_server::VisionServiceServer;

pub use error::{LoadError, RpcError};
pub use rpc::Service;
pub use state::{clean_capture, State};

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
    state::warm_models(&state);
    let reporter2 = reporter.clone();
    let on_shutdown = async move {
        shutdown.await;
        reporter2.set_not_serving::<VisionServiceServer<Service>>().await;
        reporter2.set_service_status("", tonic_health::ServingStatus::NotServing).await;
        tracing::info!("shutting down: draining in-flight RPCs");
    };
    let tokens = auth::load_tokens(&state.config)?;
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
