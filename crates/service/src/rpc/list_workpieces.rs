//! ListWorkpieces: every workpiece's metadata, by id.

use super::Call;
use crate::error::RpcError;
use crate::proto;

pub(super) async fn handle(
    call: Call,
    _req: proto::ListWorkpiecesRequest,
) -> Result<proto::ListWorkpiecesResponse, RpcError> {
    Ok(proto::ListWorkpiecesResponse { workpieces: call.state.workpieces.list() })
}
