//! Detect: the scan (and an ad hoc sample, or the stored workpiece's cached model) → the
//! registration, the difference cloud, the targets and their grinding paths; in the robot
//! base frame too when joint readings are given.

use std::sync::Arc;
use std::time::Instant;

use prost::Message;

use grindvis_core::calibration::base_from_scanner;
use grindvis_core::inspect::{detect_cancellable, DetectError};
use grindvis_core::math::{Iso3, Pt3, Vec3};

use grindvis_io::store::StoredWorkpiece;

use super::Call;
use crate::error::RpcError;
use crate::page::view::{self, DetectView, Layers};
use crate::wire::{self, FieldError};
use crate::{proto, State};

enum SampleSource {
    /// Boxed: a stored workpiece carries its default parameters and is far larger than a
    /// cloud's handle.
    Stored(Box<StoredWorkpiece<proto::Workpiece>>),
    AdHoc(proto::PointCloud),
}

/// Runs one Detect and records it for the commissioning page (accepted, refused with the
/// refused registration, or failed with the reason).
pub(super) async fn handle(call: Call, req: proto::DetectRequest) -> Result<proto::DetectResponse, RpcError> {
    let t = Instant::now();
    let state = Arc::clone(&call.state);
    let (workpiece, caller) = (req.workpiece.clone(), call.caller.clone());
    // Capacity 0 when the page is off (no HTTP listener, or `page_history = 0`).
    let keep = state.history.capacity() > 0;
    let (out, view) = run(call, req, keep).await;
    if keep {
        let mut view = view.unwrap_or_else(|| {
            let code = out.as_ref().err().map_or(tonic::Code::Ok, RpcError::code);
            DetectView::new(view::failed(code, error_text(&out)), Layers::default(), Vec::new())
        });
        view.summary.workpiece = view::clip(workpiece);
        view.summary.caller = view::clip(caller);
        view.summary.message = view::clip(std::mem::take(&mut view.summary.message));
        view.summary.ms = t.elapsed().as_secs_f64() * 1e3;
        state.history.push(view);
    }
    out
}

fn error_text<T>(r: &Result<T, RpcError>) -> String {
    r.as_ref().err().map(ToString::to_string).unwrap_or_default()
}

async fn run(
    call: Call,
    mut req: proto::DetectRequest,
    keep: bool,
) -> (Result<proto::DetectResponse, RpcError>, Option<DetectView>) {
    let (params, job) = match prepare(&call, &mut req) {
        Ok(p) => p,
        Err(e) => return (Err(e), None),
    };
    let (source, base) = job;
    let st = Arc::clone(&call.state);
    // Moved, not copied: an inline scan is tens of MB.
    let scan_msg = req.scan.take();
    let (sample_scale, return_deviation) = (req.sample_scale, req.return_deviation);
    let job_params = params.clone();
    let ran = call
        .state
        .compute
        .run(call.deadline, move |flag| {
            let t = Instant::now();
            let scan = st.load_cloud(scan_msg, "scan")?;
            let params = job_params;
            let model = match source {
                SampleSource::Stored(w) => st.workpiece_model(&w, &params.registration)?,
                SampleSource::AdHoc(s) => {
                    let sample = st.load_sample(Some(s), "sample", sample_scale, "sample_scale")?;
                    Arc::new(State::sample_model(&sample, &params.registration)?)
                }
            };
            let load_ms = t.elapsed().as_secs_f64() * 1e3;
            let r = detect_cancellable(&model, &scan, &params, &|| flag.is_set());
            // The page's clouds, while the scan and the model are at hand.
            let layers = match (&r, keep && !flag.is_set()) {
                (Ok(d), true) => Some(Layers::new(&model, &scan, &d.registration, Some(&d.height_mm))),
                (Err(DetectError::Unreliable { registration, .. }), true) => {
                    Some(Layers::new(&model, &scan, registration, None))
                }
                _ => None,
            };
            Ok::<_, RpcError>((r, load_ms, layers, scan.len()))
        })
        .await;
    let (r, load_ms, layers, scan_points) = match ran {
        Ok(Ok(x)) => x,
        Ok(Err(e)) => return (Err(e), None),
        Err(e) => return (Err(e.into()), None),
    };
    let result = match r {
        Ok(result) => result,
        Err(e) => {
            let err = RpcError::Detect(e);
            let view = match (&err, layers) {
                (RpcError::Detect(DetectError::Unreliable { registration, .. }), Some(l)) => {
                    let summary = view::refused(registration, &params, err.code(), err.to_string(), scan_points);
                    Some(DetectView::new(summary, l, Vec::new()))
                }
                _ => None,
            };
            return (Err(err), view);
        }
    };
    record_stages(&call, &result, load_ms);
    let mut resp = wire::detect_response(&result, &params, load_ms);
    if let Some((id, base_from_scanner)) = base {
        for target in &mut resp.targets {
            target.path_base = target.path.iter().map(|p| to_base(&base_from_scanner, p)).collect();
        }
        resp.calibration_id = id;
    }
    let view = layers.map(|l| {
        let (summary, paths) = view::accepted(&result, &params, &resp, scan_points);
        DetectView::new(summary, l, paths)
    });
    if return_deviation {
        resp.deviation = result.height_mm;
    }
    (Ok(resp), view)
}

/// What a Detect needs before any compute is spent: the parameters, the sample's source and
/// the base-frame transform when joints are given. Everything here is cheap.
#[allow(clippy::type_complexity)]
fn prepare(
    call: &Call,
    req: &mut proto::DetectRequest,
) -> Result<(grindvis_core::inspect::DetectParams, (SampleSource, Option<(String, Iso3)>)), RpcError> {
    let bad = |field: &str, reason: &str| RpcError::Field(FieldError { field: field.into(), reason: reason.into() });
    // Everything cheap is checked before any compute is spent.
    let source = match (req.workpiece.is_empty(), req.sample.take()) {
        (false, None) => SampleSource::Stored(Box::new(
            call.state.workpieces.get(&req.workpiece).map_err(RpcError::store("workpiece"))?,
        )),
        (true, Some(s)) => SampleSource::AdHoc(s),
        (false, Some(_)) => return Err(bad("workpiece and sample", "give one of them, not both")),
        (true, None) => {
            return Err(bad("workpiece", "is empty; name a stored workpiece or give an ad hoc sample"));
        }
    };
    let defaults = match &source {
        SampleSource::Stored(w) => w.meta.params,
        SampleSource::AdHoc(_) => None,
    };
    let wire_params = merged_params(defaults.as_ref(), req.params.as_ref());
    let params = wire::detect_params(&wire_params, "params.")?;
    let base = match &req.joints {
        Some(j) => {
            let (id, cal) = call.state.calibration(&req.calibration_id)?;
            Some((id, base_from_scanner(&call.state.robot, &cal, &j.joints_deg)?))
        }
        None if !req.calibration_id.is_empty() => return Err(bad("joints", "needed when calibration_id is given")),
        None => None,
    };
    Ok((params, (source, base)))
}

/// Stage timings into the metrics and one log line.
fn record_stages(call: &Call, result: &grindvis_core::inspect::DetectResult, load_ms: f64) {
    let m = &call.state.metrics;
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
}

/// A scanner-frame path point in the base frame (positions move, directions rotate).
fn to_base(base_from_scanner: &Iso3, p: &proto::PathPoint) -> proto::PathPoint {
    let pt = |v: &Option<proto::Vec3>| v.map(|v| base_from_scanner * Pt3::new(v.x, v.y, v.z));
    let dir = |v: &Option<proto::Vec3>| v.map(|v| base_from_scanner.rotation * Vec3::new(v.x, v.y, v.z));
    let w = |v: Vec3| proto::Vec3 { x: v.x, y: v.y, z: v.z };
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
