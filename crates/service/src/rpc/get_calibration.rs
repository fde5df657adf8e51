//! GetCalibration: one calibration of the history, or the active one when no id is given
//! (`NOT_FOUND` naming `(active)` when none is).

use super::Call;
use crate::error::RpcError;
use crate::proto;

pub(super) async fn handle(call: Call, req: proto::GetCalibrationRequest) -> Result<proto::Calibration, RpcError> {
    let rec = call.state.calibrations.get(&req.id).map_err(RpcError::store("id"))?;
    Ok(rec.calibration.unwrap_or_default())
}
