//! Transform: scanner-frame points and normals into the robot base frame (paper eq. 1),
//! on the compute pool — a request may carry up to `max_points` points.

use grindvis_core::calibration::transform_points;

use super::Call;
use crate::error::{LoadError, RpcError};
use crate::proto;
use crate::wire::calibration as wc;

pub(super) async fn handle(call: Call, req: proto::TransformRequest) -> Result<proto::TransformResponse, RpcError> {
    let max = call.state.config.max_points;
    if req.points.len() > max {
        return Err(LoadError::TooManyPoints { field: "points".into(), points: req.points.len(), max }.into());
    }
    let (id, cal) = call.state.calibration(&req.calibration_id)?;
    let st = std::sync::Arc::clone(&call.state);
    call.state
        .compute
        .run(call.deadline, move |_| -> Result<proto::TransformResponse, RpcError> {
            let input = wc::transform_inputs(&req)?;
            let (p, n, t) = transform_points(&st.robot, &cal, &input.joints_deg, &input.points, &input.normals)?;
            Ok(wc::transform_response(&p, &n, &t, &id))
        })
        .await?
}
