//! ListCalibrations: the history, oldest first, the active one marked.

use super::Call;
use crate::error::RpcError;
use crate::proto;

pub(super) async fn handle(
    call: Call,
    _req: proto::ListCalibrationsRequest,
) -> Result<proto::ListCalibrationsResponse, RpcError> {
    let calibrations = call.state.calibrations.list().into_iter().filter_map(|r| r.calibration).collect();
    Ok(proto::ListCalibrationsResponse { calibrations })
}
