//! PutWorkpiece: loads the sample, builds its model (so the first Detect pays only for the
//! scan), and stores the sample and its default DetectParams durably.

use std::sync::Arc;
use std::time::Instant;

use grindvis_io::store::valid_id;
use grindvis_io::Sample;

use super::{audit, Call};
use crate::error::RpcError;
use crate::wire::{self, FieldError};
use crate::{proto, State};

pub(super) async fn handle(call: Call, req: proto::PutWorkpieceRequest) -> Result<proto::Workpiece, RpcError> {
    if !valid_id(&req.id) {
        return Err(FieldError {
            field: "id".into(),
            reason: format!(
                "`{}` is not allowed: use 1–128 characters from A–Z a–z 0–9 . _ - , not starting with . or -",
                req.id
            ),
        }
        .into());
    }
    let wire_params = req.params.unwrap_or_default();
    let params = wire::detect_params(&wire_params, "params.")?;
    let st = Arc::clone(&call.state);
    let (id, caller, sample_msg, scale) = (req.id, call.caller, req.sample, req.sample_scale);
    call.state
        .compute
        .run(call.deadline, move |_| -> Result<proto::Workpiece, RpcError> {
            let sample = st.load_sample(sample_msg, "sample", scale, "sample_scale")?;
            let t = Instant::now();
            let model = Arc::new(State::sample_model(&sample, &params.registration)?);
            st.metrics.stage_ms("sample_model", t.elapsed().as_secs_f64() * 1e3);
            let meta = proto::Workpiece {
                id: id.clone(),
                sample_points: sample.points() as u64,
                params: Some(wire_params),
                created: Some(wire::now()),
                sample_triangles: sample.triangles() as u64,
                sample_repairs: match &sample {
                    Sample::Mesh(_, r) if !r.is_clean() => r.to_string(),
                    _ => String::new(),
                },
            };
            st.workpieces.put(meta.clone(), &sample).map_err(RpcError::store("id"))?;
            st.cache.remove_workpiece(&id);
            // Cached under the key a Detect with the stored params will look up.
            st.cache.insert(&State::model_key(&meta, &params.registration), &id, model);
            st.metrics.cache_bytes.set(st.cache.usage().0 as i64);
            tracing::info!(
                workpiece = %id,
                points = sample.points(),
                triangles = sample.triangles(),
                repairs = %meta.sample_repairs,
                "workpiece stored"
            );
            audit(&caller, "put_workpiece", &id);
            Ok(meta)
        })
        .await?
}
