//! Every way an RPC can fail ([`RpcError`], with the cloud loader's [`LoadError`]) and the
//! one map from it to a gRPC status (`docs/DESIGN.md` "API contract"): bad input
//! `INVALID_ARGUMENT` naming the field, unknown ids `NOT_FOUND`, untrustworthy registration,
//! no active calibration or a calibration for another robot `FAILED_PRECONDITION`, busy or
//! too large `RESOURCE_EXHAUSTED`, deadline `DEADLINE_EXCEEDED`, paths outside the scan
//! directory `PERMISSION_DENIED`.
//!
//! Every `match` below names each variant of the domain error it maps, with no wildcard arm:
//! a new variant anywhere in the core, the store or the I/O layer does not compile until it
//! is given a code here. Nothing here logs; the RPC wrapper logs each outcome once.

use std::path::PathBuf;

use tonic::{Code, Status};

use grindvis_core::calibration::{CalibrationError, SphereFitError, TransformError};
use grindvis_core::inspect::DetectError;
use grindvis_core::registration::RegistrationError;
use grindvis_io::mesh::MeshError;
use grindvis_io::store::StoreError;
use grindvis_io::CloudIoError;

use crate::compute::ComputeError;
use crate::wire::FieldError;

/// Why an RPC gave no answer.
#[derive(Debug, thiserror::Error)]
pub enum RpcError {
    /// A request field cannot be converted.
    #[error(transparent)]
    Field(#[from] FieldError),
    /// A cloud named by the request could not be loaded.
    #[error(transparent)]
    Load(#[from] LoadError),
    /// The store refused; `field` is the request field holding the id.
    #[error("{}", store_message(field, source))]
    Store {
        /// The request field the id came from (`id`, `workpiece`, `calibration_id`).
        field: &'static str,
        /// What the store said.
        source: StoreError,
    },
    /// Detect stopped or refused.
    #[error("{}", detect_message(.0))]
    Detect(#[from] DetectError),
    /// A sample model could not be built.
    #[error(transparent)]
    Registration(#[from] RegistrationError),
    /// A sphere cloud of a Calibrate request gave no sphere.
    #[error("{field}: {source}")]
    SphereFit {
        /// The observation's `sphereCloud` field.
        field: String,
        /// Why the fit failed.
        source: SphereFitError,
    },
    /// The calibration could not be computed.
    #[error(transparent)]
    Calibration(#[from] CalibrationError),
    /// A Transform (or a Detect's base-frame path) could not be computed.
    #[error(transparent)]
    Transform(#[from] TransformError),
    /// No calibration named and none is active.
    #[error(
        "no active calibration: run Calibrate with activate = true, or ActivateCalibration, \
         or name one in calibration_id"
    )]
    NoActiveCalibration,
    /// A stored calibration record cannot be used (the store is damaged).
    #[error("stored calibration `{id}` is unusable: {source}")]
    UnusableCalibration {
        /// The record's id.
        id: String,
        /// What is wrong with it.
        source: FieldError,
    },
    /// The compute pool gave no result.
    #[error(transparent)]
    Compute(#[from] ComputeError),
}

/// Why a cloud named by a request (inline points, file bytes or a path in the scan
/// directory) could not be loaded.
#[derive(Debug, thiserror::Error)]
pub enum LoadError {
    /// The field is absent or has no source.
    #[error("{field}: is missing; give points, path or file")]
    Missing {
        /// The request field.
        field: String,
    },
    /// An empty path.
    #[error("{field}: is empty")]
    EmptyPath {
        /// The request field.
        field: String,
    },
    /// The path leaves the scan directory (`..`, or a symlink pointing out).
    #[error("{field}: `{path}` {why}; paths must stay inside the scan directory")]
    OutsideScanDir {
        /// The request field.
        field: String,
        /// The path as given.
        path: String,
        /// How it leaves.
        why: String,
    },
    /// The path names nothing.
    #[error("{field}: `{path}` does not exist in the scan directory")]
    NotFound {
        /// The request field.
        field: String,
        /// The path as given.
        path: String,
    },
    /// The path names a directory or a special file.
    #[error("{field}: `{path}` is not a file")]
    NotAFile {
        /// The request field.
        field: String,
        /// The path as given.
        path: String,
    },
    /// The cloud is larger than `max_points`.
    #[error("{field}: {points} points exceeds max_points = {max}; downsample the cloud or raise the limit")]
    TooManyPoints {
        /// The request field.
        field: String,
        /// Points in (or declared by) the cloud.
        points: usize,
        /// The configured limit.
        max: usize,
    },
    /// The file or bytes do not parse.
    #[error("{field}: {source}")]
    Parse {
        /// The request field (`….file` or `….path`).
        field: String,
        /// The reader's error, saying where.
        source: CloudIoError,
    },
    /// A mesh sample does not parse, or is beyond `max_triangles`.
    #[error("{field}: {format} mesh{}: {source}", name.as_deref().map(|n| format!(" `{n}`")).unwrap_or_default())]
    Mesh {
        /// The request field (`….file` or `….path`).
        field: String,
        /// The file name, when given by path.
        name: Option<String>,
        /// `"STL"`, `"OBJ"` or `"PLY"`.
        format: &'static str,
        /// The reader's error, saying where (line, byte, triangle).
        source: Box<MeshError>,
    },
    /// A scale factor is zero, negative or not finite.
    #[error("{field}: {value} is not a scale; give a positive factor into mm (1000 for a sample in metres, 25.4 for inches), or 0 for 1")]
    BadScale {
        /// The request field.
        field: String,
        /// The value given.
        value: f64,
    },
    /// The inline packed points are malformed.
    #[error(transparent)]
    Points(FieldError),
    /// Every point is NaN or infinite.
    #[error("{field}: has no finite points")]
    NoFinitePoints {
        /// The request field.
        field: String,
    },
    /// A file in the scan directory cannot be resolved (permissions, I/O).
    #[error("{field}: `{}` cannot be opened: {source}", path.display())]
    Unreadable {
        /// The request field.
        field: String,
        /// The path as resolved.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
}

fn store_message(field: &str, e: &StoreError) -> String {
    match e {
        StoreError::BadId(_) => format!("{field}: {e}"),
        StoreError::NotFound { .. } => e.to_string(),
        StoreError::File(_) | StoreError::Encode { .. } | StoreError::Sample { .. } => {
            format!("storage failure: {e}")
        }
    }
}

impl RpcError {
    /// The store's error about the id in request field `field`.
    pub fn store(field: &'static str) -> impl FnOnce(StoreError) -> RpcError {
        move |source| RpcError::Store { field, source }
    }

    /// The gRPC code of this error.
    pub fn code(&self) -> Code {
        match self {
            RpcError::Field(_) => Code::InvalidArgument,
            RpcError::SphereFit { source, .. } => sphere_fit_code(source),
            RpcError::Load(e) => load_code(e),
            RpcError::Store { source, .. } => store_code(source),
            RpcError::Detect(e) => detect_code(e),
            RpcError::Registration(e) => registration_code(e),
            RpcError::Calibration(e) => calibration_code(e),
            RpcError::Transform(e) => transform_code(e),
            RpcError::NoActiveCalibration => Code::FailedPrecondition,
            RpcError::UnusableCalibration { .. } => Code::Internal,
            RpcError::Compute(e) => compute_code(e),
        }
    }
}

impl From<RpcError> for Status {
    fn from(e: RpcError) -> Status {
        Status::new(e.code(), e.to_string())
    }
}

/// What a PLC programmer reads for a Detect that gave no path.
fn detect_message(e: &DetectError) -> String {
    match e {
        DetectError::Unreliable { failure, .. } => format!(
            "registration not trustworthy, no path produced: {failure}; check that the scan shows this workpiece"
        ),
        DetectError::BadParameter { field, reason } => format!("params.{field}: {reason}"),
        DetectError::Cancelled { stage } => format!("stopped after the {stage} stage"),
        DetectError::Registration(r) => r.to_string(),
    }
}

fn load_code(e: &LoadError) -> Code {
    match e {
        LoadError::Missing { .. }
        | LoadError::EmptyPath { .. }
        | LoadError::NotAFile { .. }
        | LoadError::Points(_)
        | LoadError::NoFinitePoints { .. } => Code::InvalidArgument,
        LoadError::Parse { source, .. } => cloud_io_code(source),
        LoadError::Mesh { source, .. } => match **source {
            MeshError::TooManyTriangles { .. } => Code::ResourceExhausted,
            MeshError::Io(_) => Code::Internal,
            _ => Code::InvalidArgument,
        },
        LoadError::BadScale { .. } => Code::InvalidArgument,
        LoadError::OutsideScanDir { .. } => Code::PermissionDenied,
        LoadError::Unreadable { source, .. } if source.kind() == std::io::ErrorKind::PermissionDenied => {
            Code::PermissionDenied
        }
        LoadError::Unreadable { .. } => Code::Internal,
        LoadError::NotFound { .. } => Code::NotFound,
        LoadError::TooManyPoints { .. } => Code::ResourceExhausted,
    }
}

fn sphere_fit_code(e: &SphereFitError) -> Code {
    // Every failed fit is a problem with the cloud or settings the request gave.
    match e {
        SphereFitError::BadParameter { .. }
        | SphereFitError::TooFewPoints { .. }
        | SphereFitError::Coplanar { .. }
        | SphereFitError::NoSphereFound { .. }
        | SphereFitError::TooFewInliers { .. }
        | SphereFitError::BadRadius { .. }
        | SphereFitError::CapTooSmall { .. }
        | SphereFitError::RmsTooHigh { .. }
        | SphereFitError::RadiusMismatch { .. } => Code::InvalidArgument,
    }
}

fn cloud_io_code(e: &CloudIoError) -> Code {
    match e {
        CloudIoError::TooManyPoints { .. } => Code::ResourceExhausted,
        CloudIoError::Io { .. } | CloudIoError::Write { .. } => Code::Internal,
        CloudIoError::Header { .. }
        | CloudIoError::Data { .. }
        | CloudIoError::UnknownFormat { .. }
        | CloudIoError::MissingField { .. }
        | CloudIoError::Truncated { .. }
        | CloudIoError::Empty
        | CloudIoError::AmbiguousScan { .. }
        | CloudIoError::UnknownScan { .. }
        | CloudIoError::LengthMismatch { .. } => Code::InvalidArgument,
    }
}

fn store_code(e: &StoreError) -> Code {
    match e {
        StoreError::NotFound { .. } => Code::NotFound,
        StoreError::BadId(_) => Code::InvalidArgument,
        StoreError::File(_) | StoreError::Encode { .. } | StoreError::Sample { .. } => Code::Internal,
    }
}

fn detect_code(e: &DetectError) -> Code {
    match e {
        DetectError::Registration(r) => registration_code(r),
        DetectError::Unreliable { .. } => Code::FailedPrecondition,
        DetectError::Cancelled { .. } => Code::Cancelled,
        DetectError::BadParameter { .. } => Code::InvalidArgument,
    }
}

fn registration_code(e: &RegistrationError) -> Code {
    match e {
        RegistrationError::TooFewPoints { .. } | RegistrationError::BadParameter { .. } => Code::InvalidArgument,
    }
}

fn calibration_code(e: &CalibrationError) -> Code {
    match e {
        CalibrationError::Field { .. } | CalibrationError::TooFewObservations { .. } => Code::InvalidArgument,
        CalibrationError::Diverged(_) => Code::FailedPrecondition,
    }
}

fn transform_code(e: &TransformError) -> Code {
    match e {
        TransformError::OtherRobot { .. }
        | TransformError::TooManyDeviations { .. }
        | TransformError::UnknownJoint { .. } => Code::FailedPrecondition,
        TransformError::Joints(_)
        | TransformError::NormalCount { .. }
        | TransformError::BadNormal(_)
        | TransformError::Point(_) => Code::InvalidArgument,
    }
}

fn compute_code(e: &ComputeError) -> Code {
    match e {
        ComputeError::Busy { .. } => Code::ResourceExhausted,
        ComputeError::DeadlineExceeded => Code::DeadlineExceeded,
        ComputeError::ShuttingDown => Code::Unavailable,
        ComputeError::Cancelled => Code::Cancelled,
        ComputeError::Lost => Code::Internal,
    }
}

#[cfg(test)]
mod tests;
