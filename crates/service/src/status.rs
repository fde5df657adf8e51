//! Domain errors → gRPC status codes (docs/DESIGN.md "API contract"): bad input
//! `INVALID_ARGUMENT` naming the field, unknown ids `NOT_FOUND`, untrustworthy registration
//! or no active calibration `FAILED_PRECONDITION`, busy/too large `RESOURCE_EXHAUSTED`,
//! deadline `DEADLINE_EXCEEDED`, paths outside the scan directory `PERMISSION_DENIED`.

use tonic::Status;

use crate::wire::FieldError;
use grindvis_core::calibration::{CalibrationError, TransformError};
use grindvis_core::inspect::DetectError;
use grindvis_core::registration::RegistrationError;
use grindvis_io::store::StoreError;

/// `INVALID_ARGUMENT` for a wire field.
pub fn field(e: FieldError) -> Status {
    Status::invalid_argument(e.to_string())
}

/// Store errors: missing → `NOT_FOUND`, bad id → `INVALID_ARGUMENT`, I/O → `INTERNAL`.
pub fn store(e: StoreError, id_field: &str) -> Status {
    match e {
        StoreError::NotFound { .. } => Status::not_found(e.to_string()),
        StoreError::BadId(_) => Status::invalid_argument(format!("{id_field}: {e}")),
        StoreError::File(_) | StoreError::Encode { .. } | StoreError::Sample { .. } => {
            tracing::error!(error = %e, "store failure");
            Status::internal(format!("storage failure: {e}"))
        }
    }
}

/// Detect errors; `Unreliable` is a refusal with the gate's reason.
pub fn detect(e: DetectError) -> Status {
    match e {
        DetectError::Unreliable { failure, .. } => Status::failed_precondition(format!(
            "registration not trustworthy, no path produced: {failure}; check that the scan shows this workpiece"
        )),
        DetectError::Registration(r) => registration(r),
        DetectError::BadParameter { field, reason } => Status::invalid_argument(format!("params.{field}: {reason}")),
        DetectError::Cancelled { stage } => Status::cancelled(format!("stopped after the {stage} stage")),
    }
}

/// Registration errors are problems with the clouds or parameters given.
pub fn registration(e: RegistrationError) -> Status {
    Status::invalid_argument(e.to_string())
}

/// Calibration errors.
pub fn calibration(e: CalibrationError) -> Status {
    match e {
        CalibrationError::Field { .. } | CalibrationError::TooFewObservations { .. } => {
            Status::invalid_argument(e.to_string())
        }
        CalibrationError::Diverged(_) => Status::failed_precondition(e.to_string()),
    }
}

/// Transform errors: a calibration made for another robot is a precondition failure.
pub fn transform(e: TransformError) -> Status {
    match e {
        TransformError::Calibration(_) => Status::failed_precondition(e.to_string()),
        _ => Status::invalid_argument(e.to_string()),
    }
}
