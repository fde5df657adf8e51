//! `grindvis client …` and `grindvis health`: the CLI as a client of a running service,
//! sending the same proto3 JSON files the offline commands read, so offline and online runs
//! are interchangeable.

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Duration;

use anyhow::Context;
use clap::Subcommand;
use tonic::transport::{Certificate, Channel, ClientTlsConfig, Identity};

use super::calib::{read_json, write_json};
use grindvis_service::proto;
use grindvis_service::proto::vision_service_client::VisionServiceClient;

/// How to reach the service.
#[derive(clap::Args, Debug)]
pub struct Connection {
    /// Service address (`http://…` or, with TLS, `https://…`).
    #[arg(long, env = "GRINDVIS_ADDR", default_value = "http://127.0.0.1:50051")]
    pub addr: String,
    /// File holding a bearer token (sent as `authorization: Bearer …`).
    #[arg(long, env = "GRINDVIS_TOKEN_FILE")]
    pub token_file: Option<PathBuf>,
    /// CA certificate (PEM) to verify the server with.
    #[arg(long)]
    pub ca: Option<PathBuf>,
    /// Client certificate (PEM) for mutual TLS.
    #[arg(long, requires = "key")]
    pub cert: Option<PathBuf>,
    /// Client key (PEM) for mutual TLS.
    #[arg(long, requires = "cert")]
    pub key: Option<PathBuf>,
    /// Server name to verify the certificate against (default: the host of --addr).
    #[arg(long)]
    pub domain: Option<String>,
    /// Per-call deadline in seconds.
    #[arg(long, default_value_t = 120.0)]
    pub timeout_s: f64,
}

/// One RPC.
#[derive(Subcommand, Debug)]
pub enum ClientCommand {
    /// Detect: `--request DetectRequest.json`, or `--workpiece ID --scan FILE` (sent as bytes).
    Detect {
        /// DetectRequest JSON.
        #[arg(long, conflicts_with_all = ["workpiece", "scan"])]
        request: Option<PathBuf>,
        /// Stored workpiece id.
        #[arg(long, requires = "scan")]
        workpiece: Option<String>,
        /// Scan file (PLY/PCD/XYZ), sent inline as file bytes.
        #[arg(long)]
        scan: Option<PathBuf>,
        /// Where to write the DetectResponse JSON (default stdout).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// PutWorkpiece: `--id ID --sample FILE` (sent as bytes) or `--request PutWorkpieceRequest.json`.
    PutWorkpiece {
        /// PutWorkpieceRequest JSON.
        #[arg(long, conflicts_with_all = ["id", "sample"])]
        request: Option<PathBuf>,
        /// Workpiece id.
        #[arg(long, requires = "sample")]
        id: Option<String>,
        /// Sample file: a cloud (PLY, PCD, XYZ) or a CAD mesh (STL, OBJ, PLY with faces).
        #[arg(long)]
        sample: Option<PathBuf>,
        /// Multiplies the sample's coordinates into mm (1000 for metres, 25.4 for inches).
        #[arg(long, default_value_t = 1.0)]
        sample_scale: f64,
    },
    /// GetWorkpiece.
    GetWorkpiece {
        /// Workpiece id.
        #[arg(long)]
        id: String,
    },
    /// ListWorkpieces.
    ListWorkpieces,
    /// DeleteWorkpiece.
    DeleteWorkpiece {
        /// Workpiece id.
        #[arg(long)]
        id: String,
    },
    /// Calibrate: a CalibrateRequest JSON (sphere cloud paths resolve in the server's scan directory).
    Calibrate {
        /// CalibrateRequest JSON.
        #[arg(long)]
        request: PathBuf,
        /// Where to write the CalibrateResponse JSON (default stdout).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// Transform: a TransformRequest JSON.
    Transform {
        /// TransformRequest JSON.
        #[arg(long)]
        request: PathBuf,
        /// Where to write the TransformResponse JSON (default stdout).
        #[arg(long)]
        output: Option<PathBuf>,
    },
    /// GetCalibration (the active one without --id).
    GetCalibration {
        /// Calibration id.
        #[arg(long, default_value = "")]
        id: String,
    },
    /// ListCalibrations.
    ListCalibrations,
    /// ActivateCalibration (rollback).
    ActivateCalibration {
        /// Calibration id.
        #[arg(long)]
        id: String,
    },
}

async fn channel(c: &Connection) -> anyhow::Result<Channel> {
    let mut ep = Channel::from_shared(c.addr.clone()).with_context(|| format!("--addr {} is not a URL", c.addr))?;
    if c.addr.starts_with("https://") || c.ca.is_some() {
        let mut tls = ClientTlsConfig::new();
        if let Some(d) = &c.domain {
            tls = tls.domain_name(d.clone());
        }
        if let Some(ca) = &c.ca {
            let pem = std::fs::read(ca).with_context(|| format!("reading --ca {}", ca.display()))?;
            tls = tls.ca_certificate(Certificate::from_pem(pem));
        }
        if let (Some(cert), Some(key)) = (&c.cert, &c.key) {
            let cert = std::fs::read(cert).with_context(|| format!("reading --cert {}", cert.display()))?;
            let key = std::fs::read(key).with_context(|| format!("reading --key {}", key.display()))?;
            tls = tls.identity(Identity::from_pem(cert, key));
        }
        ep = ep.tls_config(tls).context("TLS configuration")?;
    }
    ep.connect_timeout(Duration::from_secs(10)).connect().await.with_context(|| format!("connecting to {}", c.addr))
}

fn token(c: &Connection) -> anyhow::Result<Option<tonic::metadata::MetadataValue<tonic::metadata::Ascii>>> {
    let Some(p) = &c.token_file else { return Ok(None) };
    let t = std::fs::read_to_string(p).with_context(|| format!("reading --token-file {}", p.display()))?;
    let v = format!("Bearer {}", t.trim()).parse().context("the token has characters a header cannot carry")?;
    Ok(Some(v))
}

fn file_cloud(path: &Path) -> anyhow::Result<proto::PointCloud> {
    let bytes = std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
    Ok(proto::PointCloud { source: Some(proto::point_cloud::Source::File(bytes)), ..Default::default() })
}

/// Exit code of a refused call: 2 bad request, 3 refused on purpose, 4 try again.
fn status_exit(s: &tonic::Status) -> ExitCode {
    use tonic::Code::*;
    eprintln!("grindvis: {:?}: {}", s.code(), s.message());
    ExitCode::from(match s.code() {
        InvalidArgument | NotFound | PermissionDenied | Unauthenticated | AlreadyExists | OutOfRange => 2,
        FailedPrecondition | Aborted => 3,
        _ => 4,
    })
}

fn request<T>(
    m: T,
    timeout: Duration,
    token: Option<&tonic::metadata::MetadataValue<tonic::metadata::Ascii>>,
) -> tonic::Request<T> {
    let mut r = tonic::Request::new(m);
    r.set_timeout(timeout);
    if let Some(t) = token {
        r.metadata_mut().insert("authorization", t.clone());
    }
    r
}

/// Runs one client command against a service.
pub fn run(conn: &Connection, cmd: ClientCommand) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async {
        let ch = channel(conn).await?;
        let tok = token(conn)?;
        let limit = 512 << 20;
        let mut c = VisionServiceClient::new(ch).max_decoding_message_size(limit).max_encoding_message_size(limit);
        let timeout = Duration::from_secs_f64(conn.timeout_s.max(0.001));
        macro_rules! req {
            ($m:expr) => {
                request($m, timeout, tok.as_ref())
            };
        }
        macro_rules! call {
            ($fut:expr, $out:expr) => {
                match $fut.await {
                    Ok(r) => {
                        write_json(&r.into_inner(), $out)?;
                        Ok(ExitCode::SUCCESS)
                    }
                    Err(s) => Ok(status_exit(&s)),
                }
            };
        }
        match cmd {
            ClientCommand::Detect { request, workpiece, scan, output } => {
                let m: proto::DetectRequest = match (request, workpiece, scan) {
                    (Some(p), _, _) => read_json(&p, "DetectRequest")?,
                    (None, Some(w), Some(s)) => {
                        proto::DetectRequest { workpiece: w, scan: Some(file_cloud(&s)?), ..Default::default() }
                    }
                    _ => anyhow::bail!("give --request FILE, or --workpiece ID and --scan FILE"),
                };
                call!(c.detect(req!(m)), output.as_deref())
            }
            ClientCommand::PutWorkpiece { request, id, sample, sample_scale } => {
                let m: proto::PutWorkpieceRequest = match (request, id, sample) {
                    (Some(p), _, _) => read_json(&p, "PutWorkpieceRequest")?,
                    (None, Some(id), Some(s)) => {
                        proto::PutWorkpieceRequest { id, sample: Some(file_cloud(&s)?), params: None, sample_scale }
                    }
                    _ => anyhow::bail!("give --request FILE, or --id ID and --sample FILE"),
                };
                call!(c.put_workpiece(req!(m)), None)
            }
            ClientCommand::GetWorkpiece { id } => call!(c.get_workpiece(req!(proto::GetWorkpieceRequest { id })), None),
            ClientCommand::ListWorkpieces => call!(c.list_workpieces(req!(proto::ListWorkpiecesRequest {})), None),
            ClientCommand::DeleteWorkpiece { id } => {
                call!(c.delete_workpiece(req!(proto::DeleteWorkpieceRequest { id })), None)
            }
            ClientCommand::Calibrate { request, output } => {
                let m: proto::CalibrateRequest = read_json(&request, "CalibrateRequest")?;
                call!(c.calibrate(req!(m)), output.as_deref())
            }
            ClientCommand::Transform { request, output } => {
                let m: proto::TransformRequest = read_json(&request, "TransformRequest")?;
                call!(c.transform(req!(m)), output.as_deref())
            }
            ClientCommand::GetCalibration { id } => {
                call!(c.get_calibration(req!(proto::GetCalibrationRequest { id })), None)
            }
            ClientCommand::ListCalibrations => {
                call!(c.list_calibrations(req!(proto::ListCalibrationsRequest {})), None)
            }
            ClientCommand::ActivateCalibration { id } => {
                call!(c.activate_calibration(req!(proto::ActivateCalibrationRequest { id })), None)
            }
        }
    })
}

/// `grindvis health`: exit 0 when the service reports SERVING, 1 otherwise (for container
/// HEALTHCHECKs and scripts).
pub fn health(conn: &Connection, service: &str) -> anyhow::Result<ExitCode> {
    let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
    rt.block_on(async {
        let ch = match channel(conn).await {
            Ok(c) => c,
            Err(e) => {
                eprintln!("grindvis health: {e:#}");
                return Ok(ExitCode::from(1));
            }
        };
        let mut h = tonic_health::pb::health_client::HealthClient::new(ch);
        let mut r = tonic::Request::new(tonic_health::pb::HealthCheckRequest { service: service.to_string() });
        r.set_timeout(Duration::from_secs_f64(conn.timeout_s.clamp(0.001, 10.0)));
        match h.check(r).await {
            Ok(resp) => {
                let s = resp.into_inner().status;
                let serving = s == tonic_health::pb::health_check_response::ServingStatus::Serving as i32;
                let name = tonic_health::pb::health_check_response::ServingStatus::try_from(s)
                    .map_or_else(|_| s.to_string(), |v| v.as_str_name().to_string());
                crate::cli::output::line(&name);
                Ok(ExitCode::from(if serving { 0 } else { 1 }))
            }
            Err(s) => {
                eprintln!("grindvis health: {:?}: {}", s.code(), s.message());
                Ok(ExitCode::from(1))
            }
        }
    })
}
