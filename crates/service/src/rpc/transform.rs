//! Transform: scanner-frame points and normals into the robot base frame (paper eq. 1).
//!
//! A request may carry up to `max_points` points: a large one is transformed on the compute
//! pool, off the async runtime; a small one (a path, a few fixture points) is answered at
//! once, so it never waits in the queue behind a Detect.

use std::sync::Arc;

use grindvis_core::calibration::transform_points;

use super::Call;
use crate::error::{LoadError, RpcError};
use crate::proto;
use crate::wire::calibration as wc;

/// Requests up to this many points are transformed on the runtime (tens of microseconds);
/// larger ones go to the compute pool.
const INLINE_POINTS: usize = 20_000;

pub(super) async fn handle(call: Call, req: proto::TransformRequest) -> Result<proto::TransformResponse, RpcError> {
    let max = call.state.config.max_points;
    if req.points.len() > max {
        return Err(LoadError::TooManyPoints { field: "points".into(), points: req.points.len(), max }.into());
    }
    let (id, cal) = call.state.calibration(&req.calibration_id)?;
    let inline = req.points.len().max(req.normals.len()) <= INLINE_POINTS;
    let st = Arc::clone(&call.state);
    let job = move || -> Result<proto::TransformResponse, RpcError> {
        let input = wc::transform_inputs(&req)?;
        let (p, n, t) = transform_points(&st.robot, &cal, &input.joints_deg, &input.points, &input.normals)?;
        Ok(wc::transform_response(&p, &n, &t, &id))
    };
    if inline {
        return job();
    }
    call.state.compute.run(call.deadline, move |_| job()).await?
}
