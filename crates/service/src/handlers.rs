//! The RPC handlers of `VisionService`: cheap validation on the runtime, heavy work on the
//! compute pool, one span and one metrics sample per RPC.

use std::future::Future;
use std::sync::Arc;
use std::time::Instant;

use prost::Message;
use tonic::{Code, Request, Response, Status};
use tracing::Instrument;

use super::compute::deadline;
use super::{status, State};
use crate::proto;
use crate::proto::vision_service_server::VisionService;
use crate::wire::calibration as wc;
use grindvis_core::calibration::{calibrate, scanner_to_base, Calibration};
use grindvis_core::inspect::detect_cancellable;
use grindvis_core::math::Iso3;
use grindvis_core::registration::SampleModel;
use grindvis_io::store::valid_id;

/// The `VisionService` implementation over shared [`State`].
#[derive(Debug, Clone)]
pub struct Service {
    state: Arc<State>,
}

impl Service {
    /// A service over `state`.
    pub fn new(state: Arc<State>) -> Self {
        Self { state }
    }

    /// Runs one RPC inside its span, within the client's deadline, and records its outcome.
    async fn observe<T>(
        &self,
        method: &'static str,
        deadline: Option<Instant>,
        fut: impl Future<Output = Result<T, Status>>,
    ) -> Result<Response<T>, Status> {
        let t = Instant::now();
        let span = tracing::info_span!("rpc", method);
        let fut = fut.instrument(span.clone());
        let r = match deadline {
            Some(d) => tokio::time::timeout_at(d.into(), fut)
                .await
                .unwrap_or_else(|_| Err(Status::deadline_exceeded("the deadline passed before the answer was ready"))),
            None => fut.await,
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

    /// The calibration a request names, or the active one. `FAILED_PRECONDITION` when none is
    /// active, `NOT_FOUND` for an unknown id.
    fn calibration(&self, id: &str) -> Result<(String, Calibration), Status> {
        let rec = match self.state.calibrations.get(id) {
            Ok(r) => r,
            Err(grindvis_io::store::StoreError::NotFound { .. }) if id.is_empty() => {
                return Err(Status::failed_precondition(
                    "no active calibration: run Calibrate with activate = true, or ActivateCalibration, \
                     or name one in calibration_id",
                ))
            }
            Err(e) => return Err(status::store(e, "calibration_id")),
        };
        let cal = rec.calibration.unwrap_or_default();
        let domain = wc::calibration_from_proto(&cal, "calibration.")
            .map_err(|e| Status::internal(format!("stored calibration `{}` is unusable: {e}", cal.id)))?;
        Ok((cal.id, domain))
    }
}

/// Who is calling, for the audit log: the token's name (or `anonymous`) and the peer address.
fn who<T>(req: &Request<T>) -> String {
    let name = req.extensions().get::<super::auth::Caller>().map_or("anonymous", |c| c.name.as_str());
    match req.remote_addr() {
        Some(a) => format!("{name}@{a}"),
        None => name.to_string(),
    }
}

/// One audit line per change to workpieces and calibrations (who, what, when — the log
/// line's timestamp).
fn audit(who: &str, action: &str, id: &str) {
    tracing::info!(target: "grindvis::audit", who, action, id, "audit");
}

/// `base` applied to a scanner-frame path point (positions move, directions rotate).
fn to_base(t: &Iso3, p: &proto::PathPoint) -> proto::PathPoint {
    let pt = |v: &Option<proto::Vec3>| v.map(|v| t * grindvis_core::math::Pt3::new(v.x, v.y, v.z));
    let dir = |v: &Option<proto::Vec3>| v.map(|v| t.rotation * grindvis_core::math::Vec3::new(v.x, v.y, v.z));
    let w = |v: grindvis_core::math::Vec3| proto::Vec3 { x: v.x, y: v.y, z: v.z };
    proto::PathPoint {
        position: pt(&p.position).map(|q| w(q.coords)),
        normal: dir(&p.normal).map(w),
        tangent: dir(&p.tangent).map(w),
        excess_mm: p.excess_mm,
    }
}

/// Workpiece defaults overridden field by field by the request's set (non-default) fields.
fn merged_params(defaults: Option<&proto::DetectParams>, request: Option<&proto::DetectParams>) -> proto::DetectParams {
    let mut p = defaults.copied().unwrap_or_default();
    if let Some(r) = request {
        // proto3 encodes only non-default fields, so a merge is exactly "request overrides".
        if p.merge(r.encode_to_vec().as_slice()).is_err() {
            p = *r;
        }
    }
    p
}

enum SampleSource {
    Stored(grindvis_io::store::StoredWorkpiece<proto::Workpiece>),
    AdHoc(proto::PointCloud),
}

#[tonic::async_trait]
impl VisionService for Service {
    async fn put_workpiece(
        &self,
        req: Request<proto::PutWorkpieceRequest>,
    ) -> Result<Response<proto::Workpiece>, Status> {
        let deadline = deadline(&req);
        let caller = who(&req);
        let req = req.into_inner();
        self.observe("PutWorkpiece", deadline, async move {
            if !valid_id(&req.id) {
                return Err(Status::invalid_argument(format!(
                    "id: `{}` is not allowed: use 1–128 characters from A–Z a–z 0–9 . _ - , not starting with . or -",
                    req.id
                )));
            }
            let wire_params = req.params.unwrap_or_default();
            let params = crate::wire::detect_params(&wire_params, "params.").map_err(status::field)?;
            let st = Arc::clone(&self.state);
            let id = req.id.clone();
            let meta = self
                .state
                .compute
                .run(deadline, move |_| -> Result<proto::Workpiece, Status> {
                    let sample = st.load_cloud(req.sample, "sample")?;
                    let t = Instant::now();
                    let model =
                        Arc::new(SampleModel::build(&sample, &params.registration).map_err(status::registration)?);
                    st.metrics.stage_ms("sample_model", t.elapsed().as_secs_f64() * 1e3);
                    let meta = proto::Workpiece {
                        id: id.clone(),
                        sample_points: sample.len() as u64,
                        params: Some(wire_params),
                        created: Some(crate::wire::now()),
                    };
                    st.workpieces.put(meta.clone(), &sample).map_err(|e| status::store(e, "id"))?;
                    st.cache.remove_workpiece(&id);
                    // Cached under the key a Detect with the stored params will look up.
                    st.cache.insert(&State::model_key(&meta, &params.registration), &id, model);
                    st.metrics.cache_bytes.set(st.cache.usage().0 as i64);
                    tracing::info!(workpiece = %id, points = sample.len(), "workpiece stored");
                    audit(&caller, "put_workpiece", &id);
                    Ok(meta)
                })
                .await??;
            Ok(meta)
        })
        .await
    }

    async fn get_workpiece(
        &self,
        req: Request<proto::GetWorkpieceRequest>,
    ) -> Result<Response<proto::Workpiece>, Status> {
        let deadline = deadline(&req);
        let id = req.into_inner().id;
        self.observe("GetWorkpiece", deadline, async move {
            self.state.workpieces.get(&id).map(|w| w.meta).map_err(|e| status::store(e, "id"))
        })
        .await
    }

    async fn list_workpieces(
        &self,
        req: Request<proto::ListWorkpiecesRequest>,
    ) -> Result<Response<proto::ListWorkpiecesResponse>, Status> {
        let deadline = deadline(&req);
        self.observe("ListWorkpieces", deadline, async move {
            Ok(proto::ListWorkpiecesResponse { workpieces: self.state.workpieces.list() })
        })
        .await
    }

    async fn delete_workpiece(
        &self,
        req: Request<proto::DeleteWorkpieceRequest>,
    ) -> Result<Response<proto::DeleteWorkpieceResponse>, Status> {
        let deadline = deadline(&req);
        let caller = who(&req);
        let id = req.into_inner().id;
        self.observe("DeleteWorkpiece", deadline, async move {
            self.state.workpieces.delete(&id).map_err(|e| status::store(e, "id"))?;
            self.state.cache.remove_workpiece(&id);
            audit(&caller, "delete_workpiece", &id);
            Ok(proto::DeleteWorkpieceResponse {})
        })
        .await
    }

    async fn detect(&self, req: Request<proto::DetectRequest>) -> Result<Response<proto::DetectResponse>, Status> {
        let deadline = deadline(&req);
        let mut req = req.into_inner();
        self.observe("Detect", deadline, async move {
            // Everything cheap is checked before any compute is spent.
            let source = match (req.workpiece.is_empty(), req.sample.take()) {
                (false, None) => SampleSource::Stored(
                    self.state.workpieces.get(&req.workpiece).map_err(|e| status::store(e, "workpiece"))?,
                ),
                (true, Some(s)) => SampleSource::AdHoc(s),
                (false, Some(_)) => {
                    return Err(Status::invalid_argument("workpiece and sample: give one of them, not both"))
                }
                (true, None) => {
                    return Err(Status::invalid_argument(
                        "workpiece: is empty; name a stored workpiece or give an ad hoc sample",
                    ))
                }
            };
            let defaults = match &source {
                SampleSource::Stored(w) => w.meta.params,
                SampleSource::AdHoc(_) => None,
            };
            let wire_params = merged_params(defaults.as_ref(), req.params.as_ref());
            let params = crate::wire::detect_params(&wire_params, "params.").map_err(status::field)?;
            let base = match &req.joints {
                Some(j) => {
                    let (id, cal) = self.calibration(&req.calibration_id)?;
                    let t = scanner_to_base(&self.state.robot, &cal, &j.joints_deg).map_err(status::transform)?;
                    Some((id, t))
                }
                None if !req.calibration_id.is_empty() => {
                    return Err(Status::invalid_argument("joints: needed when calibration_id is given"))
                }
                None => None,
            };
            let st = Arc::clone(&self.state);
            // Moved, not copied: an inline scan is tens of MB.
            let scan_msg = req.scan;
            let job_params = params.clone();
            let (result, load_ms) = self
                .state
                .compute
                .run(deadline, move |flag| {
                    let t = Instant::now();
                    let scan = st.load_cloud(scan_msg, "scan")?;
                    let params = job_params;
                    let model = match source {
                        SampleSource::Stored(w) => st.workpiece_model(&w, &params.registration)?,
                        SampleSource::AdHoc(s) => {
                            let sample = st.load_cloud(Some(s), "sample")?;
                            Arc::new(SampleModel::build(&sample, &params.registration).map_err(status::registration)?)
                        }
                    };
                    let load_ms = t.elapsed().as_secs_f64() * 1e3;
                    let r = detect_cancellable(&model, &scan, &params, &|| flag.is_set()).map_err(status::detect)?;
                    Ok::<_, Status>((r, load_ms))
                })
                .await??;
            let m = &self.state.metrics;
            let t = &result.registration.timings;
            for (stage, ms) in [
                ("load", load_ms),
                ("downsample", t.downsample_ms),
                ("normals", t.normals_ms),
                ("features", t.features_ms),
                ("coarse", t.coarse_ms),
                ("icp", t.icp_ms),
                ("difference", result.timings.difference_ms),
                ("targets", result.timings.targets_ms),
            ] {
                m.stage_ms(stage, ms);
            }
            tracing::info!(
                targets = result.targets.len(),
                fitness = result.registration.quality.fitness,
                rmse_mm = result.registration.quality.inlier_rmse_mm,
                coarse_ms = t.coarse_ms,
                icp_ms = t.icp_ms,
                difference_ms = result.timings.difference_ms,
                "detect stages"
            );
            let mut resp = crate::wire::detect_response(&result, &params, load_ms);
            if let Some((id, t)) = base {
                for target in &mut resp.targets {
                    target.path_base = target.path.iter().map(|p| to_base(&t, p)).collect();
                }
                resp.calibration_id = id;
            }
            Ok(resp)
        })
        .await
    }

    async fn calibrate(
        &self,
        req: Request<proto::CalibrateRequest>,
    ) -> Result<Response<proto::CalibrateResponse>, Status> {
        let deadline = deadline(&req);
        let caller = who(&req);
        let req = req.into_inner();
        self.observe("Calibrate", deadline, async move {
            let opts = wc::calibrate_options(&req).map_err(status::field)?;
            let st = Arc::clone(&self.state);
            let (note, activate) = (req.note.clone(), req.activate);
            let resp = self
                .state
                .compute
                .run(deadline, move |_| -> Result<proto::CalibrateResponse, Status> {
                    // Paths inside sphere clouds resolve in the scan directory; an escape is
                    // PERMISSION_DENIED, not a field error.
                    let denied = std::sync::Mutex::new(None);
                    let load =
                        |rel: &str, field: &str| -> Result<grindvis_core::cloud::PointCloud, crate::wire::FieldError> {
                            let path = st.resolve_scan_path(rel, field).map_err(|s| {
                                let msg = s.message().to_string();
                                if let Ok(mut d) = denied.lock() {
                                    d.get_or_insert(s);
                                }
                                crate::wire::FieldError { field: field.to_string(), reason: msg }
                            })?;
                            grindvis_io::read_file(&path).map(|l| l.cloud).map_err(|e| crate::wire::FieldError {
                                field: field.to_string(),
                                reason: e.to_string(),
                            })
                        };
                    let (obs, fits) = match wc::observations(&req, &load) {
                        Ok(v) => v,
                        Err(e) => {
                            let d = denied.lock().ok().and_then(|mut d| d.take());
                            return Err(d.unwrap_or_else(|| status::field(e)));
                        }
                    };
                    let t = Instant::now();
                    let report = calibrate(&st.robot, &obs, &opts).map_err(status::calibration)?;
                    st.metrics.stage_ms("calibrate", t.elapsed().as_secs_f64() * 1e3);
                    let rec = wc::calibrate_response(&report, fits);
                    let stored = st.calibrations.insert(rec, &note, activate).map_err(|e| status::store(e, "id"))?;
                    let cal_id = stored.calibration.as_ref().map(|c| c.id.as_str()).unwrap_or("");
                    audit(&caller, if activate { "calibrate_and_activate" } else { "calibrate" }, cal_id);
                    tracing::info!(
                        calibration = %cal_id,
                        observations = obs.len(),
                        fit_mean_mm = report.fit.mean_mm,
                        activated = activate,
                        "calibration stored"
                    );
                    Ok(stored)
                })
                .await??;
            Ok(resp)
        })
        .await
    }

    async fn transform(
        &self,
        req: Request<proto::TransformRequest>,
    ) -> Result<Response<proto::TransformResponse>, Status> {
        let deadline = deadline(&req);
        let req = req.into_inner();
        self.observe("Transform", deadline, async move {
            if req.points.len() > self.state.config.max_points {
                return Err(Status::resource_exhausted(format!(
                    "points: {} exceeds max_points = {}",
                    req.points.len(),
                    self.state.config.max_points
                )));
            }
            let input = wc::transform_inputs(&req).map_err(status::field)?;
            let (id, cal) = self.calibration(&req.calibration_id)?;
            let (p, n, t) = grindvis_core::calibration::transform_points(
                &self.state.robot,
                &cal,
                &input.joints_deg,
                &input.points,
                &input.normals,
            )
            .map_err(status::transform)?;
            Ok(wc::transform_response(&p, &n, &t, &id))
        })
        .await
    }

    async fn get_calibration(
        &self,
        req: Request<proto::GetCalibrationRequest>,
    ) -> Result<Response<proto::Calibration>, Status> {
        let deadline = deadline(&req);
        let id = req.into_inner().id;
        self.observe("GetCalibration", deadline, async move {
            match self.state.calibrations.get(&id) {
                Ok(r) => Ok(r.calibration.unwrap_or_default()),
                Err(grindvis_io::store::StoreError::NotFound { .. }) if id.is_empty() => {
                    Err(Status::not_found("no calibration is active"))
                }
                Err(e) => Err(status::store(e, "id")),
            }
        })
        .await
    }

    async fn list_calibrations(
        &self,
        req: Request<proto::ListCalibrationsRequest>,
    ) -> Result<Response<proto::ListCalibrationsResponse>, Status> {
        let deadline = deadline(&req);
        self.observe("ListCalibrations", deadline, async move {
            Ok(proto::ListCalibrationsResponse {
                calibrations: self.state.calibrations.list().into_iter().filter_map(|r| r.calibration).collect(),
            })
        })
        .await
    }

    async fn activate_calibration(
        &self,
        req: Request<proto::ActivateCalibrationRequest>,
    ) -> Result<Response<proto::Calibration>, Status> {
        let deadline = deadline(&req);
        let caller = who(&req);
        let id = req.into_inner().id;
        self.observe("ActivateCalibration", deadline, async move {
            if id.is_empty() {
                return Err(Status::invalid_argument("id: is empty; name the calibration to activate"));
            }
            let cal = self.state.calibrations.activate(&id).map_err(|e| status::store(e, "id"))?.calibration.unwrap_or_default();
            if cal.robot_model != self.state.robot.name {
                tracing::warn!(calibration = %id, model = %cal.robot_model, "activated a calibration made for another robot model");
            }
            audit(&caller, "activate_calibration", &id);
            Ok(cal)
        })
        .await
    }
}
