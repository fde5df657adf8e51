//! Calibrate: the sphere observations (fitting a sphere to every `sphereCloud`) → the
//! scanner-to-mount transform and the MDH deviations (paper eq. 7–18), stored in the
//! history and activated on request.
//!
//! [`sphere_observations`] is the stage the CLI's `grindvis calibrate` shares: it loads each
//! sphere cloud with the caller's loader (the service: inside its scan directory, within
//! `max_points`; the CLI: relative to the request file) and fits the sphere.

use std::sync::Arc;
use std::time::Instant;

use grindvis_core::calibration::sphere::{fit_sphere, SphereFitError, SphereFitParams};
use grindvis_core::calibration::{calibrate, Observation};
use grindvis_core::cloud::PointCloud;

use super::{audit, Call};
use crate::error::{LoadError, RpcError};
use crate::proto;
use crate::wire::calibration::{self as wc, SphereSource};
use crate::wire::FieldError;

/// Why the observations of a `CalibrateRequest` could not be made; `E` is the cloud
/// loader's error.
#[derive(Debug)]
pub enum ObservationError<E> {
    /// A field is missing or out of range.
    Field(FieldError),
    /// A sphere cloud could not be loaded.
    Load(E),
    /// A sphere cloud gave no sphere.
    Fit {
        /// The observation's `sphereCloud` field.
        field: String,
        /// Why.
        source: SphereFitError,
    },
}

impl<E: std::fmt::Display> std::fmt::Display for ObservationError<E> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            ObservationError::Field(e) => e.fmt(f),
            ObservationError::Load(e) => e.fmt(f),
            ObservationError::Fit { field, source } => write!(f, "{field}: {source}"),
        }
    }
}

impl<E: std::fmt::Debug + std::fmt::Display> std::error::Error for ObservationError<E> {}

impl From<ObservationError<LoadError>> for RpcError {
    fn from(e: ObservationError<LoadError>) -> Self {
        match e {
            ObservationError::Field(e) => RpcError::Field(e),
            ObservationError::Load(e) => RpcError::Load(e),
            ObservationError::Fit { field, source } => RpcError::SphereFit { field, source },
        }
    }
}

/// The observations of `req` with every sphere cloud loaded by `load(cloud, field)` and its
/// sphere fitted (known radius `sphereRadiusMm`, or fitted when 0; RANSAC seeded by the
/// observation's index). Returns the observations and the fits, in request order.
///
/// # Errors
/// The first field error, loader error or failed fit, naming the observation.
pub fn sphere_observations<E>(
    req: &proto::CalibrateRequest,
    load: impl Fn(&proto::PointCloud, &str) -> Result<PointCloud, E>,
) -> Result<(Vec<Observation>, Vec<proto::SphereFitResult>), ObservationError<E>> {
    let (inputs, radius_mm) = wc::observation_inputs(req).map_err(ObservationError::Field)?;
    let mut out = Vec::with_capacity(inputs.len());
    let mut fits = Vec::new();
    for (i, o) in inputs.into_iter().enumerate() {
        let center_scanner = match o.sphere {
            SphereSource::Center(c) => c,
            SphereSource::Cloud(c) => {
                let field = format!("observations[{i}].sphereCloud");
                let cloud = load(c, &field).map_err(ObservationError::Load)?;
                let params = SphereFitParams { radius_mm, seed: i as u64, ..SphereFitParams::default() };
                let fit =
                    fit_sphere(&cloud.points, &params).map_err(|source| ObservationError::Fit { field, source })?;
                fits.push(wc::sphere_fit_result(i as u32, &fit));
                fit.center
            }
        };
        out.push(Observation { joints_deg: o.joints_deg, center_scanner, center_base: o.center_base, label: o.label });
    }
    Ok((out, fits))
}

pub(super) async fn handle(call: Call, req: proto::CalibrateRequest) -> Result<proto::CalibrateResponse, RpcError> {
    let opts = wc::calibrate_options(&req)?;
    let st = Arc::clone(&call.state);
    let caller = call.caller;
    call.state
        .compute
        .run(call.deadline, move |_| -> Result<proto::CalibrateResponse, RpcError> {
            let (obs, fits) = sphere_observations(&req, |c, field| st.load_cloud(Some(c.clone()), field))?;
            let t = Instant::now();
            let report = calibrate(&st.robot, &obs, &opts)?;
            st.metrics.stage_ms("calibrate", t.elapsed().as_secs_f64() * 1e3);
            let rec = wc::calibrate_response(&report, fits);
            let stored = st.calibrations.insert(rec, &req.note, req.activate).map_err(RpcError::store("id"))?;
            let cal_id = stored.calibration.as_ref().map_or("", |c| c.id.as_str());
            audit(&caller, if req.activate { "calibrate_and_activate" } else { "calibrate" }, cal_id);
            tracing::info!(
                calibration = %cal_id,
                observations = obs.len(),
                fit_mean_mm = report.fit.mean_mm,
                activated = req.activate,
                "calibration stored"
            );
            Ok(stored)
        })
        .await?
}
