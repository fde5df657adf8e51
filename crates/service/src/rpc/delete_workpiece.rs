//! DeleteWorkpiece: the workpiece, its sample file and its cached models.

use super::{audit, Call};
use crate::error::RpcError;
use crate::proto;

pub(super) async fn handle(
    call: Call,
    req: proto::DeleteWorkpieceRequest,
) -> Result<proto::DeleteWorkpieceResponse, RpcError> {
    call.state.workpieces.delete(&req.id).map_err(RpcError::store("id"))?;
    call.state.cache.remove_workpiece(&req.id);
    audit(&call.caller, "delete_workpiece", &req.id);
    Ok(proto::DeleteWorkpieceResponse {})
}
