//! GetWorkpiece: one workpiece's metadata.

use super::Call;
use crate::error::RpcError;
use crate::proto;

pub(super) async fn handle(call: Call, req: proto::GetWorkpieceRequest) -> Result<proto::Workpiece, RpcError> {
    call.state.workpieces.get(&req.id).map(|w| w.meta).map_err(RpcError::store("id"))
}
