//! ActivateCalibration: makes a calibration of the history the active one (rollback).

use super::{audit, Call};
use crate::error::RpcError;
use crate::proto;
use crate::wire::FieldError;

pub(super) async fn handle(call: Call, req: proto::ActivateCalibrationRequest) -> Result<proto::Calibration, RpcError> {
    if req.id.is_empty() {
        return Err(
            FieldError { field: "id".into(), reason: "is empty; name the calibration to activate".into() }.into()
        );
    }
    let cal = call.state.calibrations.activate(&req.id).map_err(RpcError::store("id"))?.calibration.unwrap_or_default();
    if cal.robot_model != call.state.robot.name {
        tracing::warn!(calibration = %req.id, model = %cal.robot_model, "activated a calibration made for another robot model");
    }
    audit(&call.caller, "activate_calibration", &req.id);
    Ok(cal)
}
