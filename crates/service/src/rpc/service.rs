//! [`Service`]: the `VisionService` implementation; every RPC goes through
//! [`Service::observe`], which maps its error, records its metrics and logs it once.

use std::future::Future;
use std::sync::Arc;
use std::time::Instant;

use tonic::{Code, Request, Response, Status};
use tracing::Instrument;

use crate::compute::deadline;
use crate::error::RpcError;
use crate::proto;
use crate::proto::vision_service_server::VisionService;
use crate::State;

use super::{
    activate_calibration, calibrate, delete_workpiece, detect, get_calibration, get_workpiece, list_calibrations,
    list_workpieces, put_workpiece, transform,
};

/// The `VisionService` implementation over shared [`State`].
#[derive(Debug, Clone)]
pub struct Service {
    state: Arc<State>,
}

/// What every handler gets besides its message: the shared state, the request's deadline
/// and the caller (for the audit log).
pub(crate) struct Call {
    /// The shared state.
    pub state: Arc<State>,
    /// The client's deadline, counted from arrival.
    pub deadline: Option<Instant>,
    /// `token-name@peer`, for the audit log.
    pub caller: String,
}

impl Service {
    /// A service over `state`.
    pub fn new(state: Arc<State>) -> Self {
        Self { state }
    }

    /// Runs one RPC inside its span, within the client's deadline, maps its error to a
    /// status, records its outcome and logs it (the one place an RPC's error is logged).
    async fn observe<M, T, F, Fut>(
        &self,
        method: &'static str,
        req: Request<M>,
        handler: F,
    ) -> Result<Response<T>, Status>
    where
        F: FnOnce(Call, M) -> Fut,
        Fut: Future<Output = Result<T, RpcError>>,
    {
        let t = Instant::now();
        let call = Call { state: Arc::clone(&self.state), deadline: deadline(&req), caller: who(&req) };
        let deadline = call.deadline;
        let span = tracing::info_span!("rpc", method);
        let fut = handler(call, req.into_inner()).instrument(span.clone());
        let r: Result<T, Status> = match deadline {
            Some(d) => match tokio::time::timeout_at(d.into(), fut).await {
                Ok(r) => r.map_err(Status::from),
                Err(_) => Err(RpcError::from(crate::compute::ComputeError::DeadlineExceeded).into()),
            },
            None => fut.await.map_err(Status::from),
        };
        let secs = t.elapsed().as_secs_f64();
        let code = r.as_ref().map_or_else(Status::code, |_| Code::Ok);
        self.state.metrics.rpc(method, code, secs);
        self.state.metrics.queue_depth.set(self.state.compute.depth() as i64);
        let ms = secs * 1e3;
        span.in_scope(|| match &r {
            Ok(_) => tracing::info!(ms, "ok"),
            Err(s) if matches!(s.code(), Code::Internal | Code::Unknown) => {
                tracing::error!(ms, code = ?s.code(), message = s.message(), "failed")
            }
            Err(s) => tracing::warn!(ms, code = ?s.code(), message = s.message(), "refused"),
        });
        r.map(Response::new)
    }
}

/// Who is calling, for the audit log: the token's name (or `anonymous`) and the peer address.
fn who<T>(req: &Request<T>) -> String {
    let name = req.extensions().get::<crate::auth::Caller>().map_or("anonymous", |c| c.name.as_str());
    match req.remote_addr() {
        Some(a) => format!("{name}@{a}"),
        None => name.to_string(),
    }
}

/// One audit line per change to workpieces and calibrations (who, what, when — the log
/// line's timestamp).
pub(crate) fn audit(who: &str, action: &str, id: &str) {
    tracing::info!(target: "grindvis::audit", who, action, id, "audit");
}

#[tonic::async_trait]
impl VisionService for Service {
    async fn put_workpiece(
        &self,
        req: Request<proto::PutWorkpieceRequest>,
    ) -> Result<Response<proto::Workpiece>, Status> {
        self.observe("PutWorkpiece", req, put_workpiece::handle).await
    }

    async fn get_workpiece(
        &self,
        req: Request<proto::GetWorkpieceRequest>,
    ) -> Result<Response<proto::Workpiece>, Status> {
        self.observe("GetWorkpiece", req, get_workpiece::handle).await
    }

    async fn list_workpieces(
        &self,
        req: Request<proto::ListWorkpiecesRequest>,
    ) -> Result<Response<proto::ListWorkpiecesResponse>, Status> {
        self.observe("ListWorkpieces", req, list_workpieces::handle).await
    }

    async fn delete_workpiece(
        &self,
        req: Request<proto::DeleteWorkpieceRequest>,
    ) -> Result<Response<proto::DeleteWorkpieceResponse>, Status> {
        self.observe("DeleteWorkpiece", req, delete_workpiece::handle).await
    }

    async fn detect(&self, req: Request<proto::DetectRequest>) -> Result<Response<proto::DetectResponse>, Status> {
        self.observe("Detect", req, detect::handle).await
    }

    async fn calibrate(
        &self,
        req: Request<proto::CalibrateRequest>,
    ) -> Result<Response<proto::CalibrateResponse>, Status> {
        self.observe("Calibrate", req, calibrate::handle).await
    }

    async fn transform(
        &self,
        req: Request<proto::TransformRequest>,
    ) -> Result<Response<proto::TransformResponse>, Status> {
        self.observe("Transform", req, transform::handle).await
    }

    async fn get_calibration(
        &self,
        req: Request<proto::GetCalibrationRequest>,
    ) -> Result<Response<proto::Calibration>, Status> {
        self.observe("GetCalibration", req, get_calibration::handle).await
    }

    async fn list_calibrations(
        &self,
        req: Request<proto::ListCalibrationsRequest>,
    ) -> Result<Response<proto::ListCalibrationsResponse>, Status> {
        self.observe("ListCalibrations", req, list_calibrations::handle).await
    }

    async fn activate_calibration(
        &self,
        req: Request<proto::ActivateCalibrationRequest>,
    ) -> Result<Response<proto::Calibration>, Status> {
        self.observe("ActivateCalibration", req, activate_calibration::handle).await
    }
}
