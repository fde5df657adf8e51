//! The RPCs of `VisionService`, one file each. Every handler has the same shape: validate and
//! convert on the runtime (cheap, so a refusal costs nothing), run the heavy part on the
//! compute pool ([`crate::compute::Compute`]), convert the result. Errors are [`RpcError`]s;
//! [`Service::observe`] maps each to its gRPC status (`crate::error`), records the metrics
//! and logs the outcome once.
//!
//! # Layout
//!
//! | file | RPC |
//! |---|---|
//! | `service.rs` | [`Service`]: the `VisionService` impl, each RPC wrapped by `observe` |
//! | `put_workpiece.rs` | PutWorkpiece: load the sample, build its model, store both |
//! | `get_workpiece.rs`, `list_workpieces.rs`, `delete_workpiece.rs` | the workpiece library |
//! | `detect.rs` | Detect: load, register, difference, targets, paths; base frame on request |
//! | `calibrate.rs` | Calibrate: sphere fits, the error-model solve, the history |
//! | `transform.rs` | Transform: scanner frame → base frame |
//! | `get_calibration.rs`, `list_calibrations.rs`, `activate_calibration.rs` | the calibration history |

mod activate_calibration;
mod calibrate;
mod delete_workpiece;
mod detect;
mod get_calibration;
mod get_workpiece;
mod list_calibrations;
mod list_workpieces;
mod put_workpiece;
mod service;
mod transform;

pub use calibrate::{sphere_observations, ObservationError};
pub use service::Service;
pub(crate) use service::{audit, Call};
