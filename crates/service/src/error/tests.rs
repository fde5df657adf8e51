//! Every error variant's gRPC code and the message a PLC programmer reads.

use std::path::PathBuf;

use tonic::Code;

use super::*;
use grindvis_core::calibration::Divergence;
use grindvis_core::robot::JointError;

fn field() -> FieldError {
    FieldError { field: "params.voxelMm".into(), reason: "must be positive".into() }
}

fn io_error() -> std::io::Error {
    std::io::Error::new(std::io::ErrorKind::PermissionDenied, "denied")
}

/// (error, expected code, a fragment the message must contain).
fn cases() -> Vec<(RpcError, Code, &'static str)> {
    let f = |s: &str| s.to_string();
    let load = |e: LoadError| RpcError::Load(e);
    vec![
        (RpcError::Field(field()), Code::InvalidArgument, "params.voxelMm: must be positive"),
        (load(LoadError::Missing { field: f("scan") }), Code::InvalidArgument, "scan: is missing"),
        (load(LoadError::EmptyPath { field: f("scan.path") }), Code::InvalidArgument, "scan.path: is empty"),
        (
            load(LoadError::OutsideScanDir { field: f("scan.path"), path: f("../x"), why: f("contains `..`") }),
            Code::PermissionDenied,
            "paths must stay inside the scan directory",
        ),
        (
            load(LoadError::NotFound { field: f("scan.path"), path: f("a.ply") }),
            Code::NotFound,
            "`a.ply` does not exist",
        ),
        (load(LoadError::NotAFile { field: f("scan.path"), path: f("dir") }), Code::InvalidArgument, "is not a file"),
        (
            load(LoadError::TooManyPoints { field: f("scan"), points: 9, max: 5 }),
            Code::ResourceExhausted,
            "9 points exceeds max_points = 5",
        ),
        (
            load(LoadError::Parse { field: f("scan.file"), source: CloudIoError::Empty }),
            Code::InvalidArgument,
            "scan.file: point-cloud input is empty",
        ),
        (
            load(LoadError::Parse {
                field: f("scan.file"),
                source: CloudIoError::TooManyPoints { declared: 10, max: 5 },
            }),
            Code::ResourceExhausted,
            "declares 10 points",
        ),
        (
            load(LoadError::Parse {
                field: f("scan.path"),
                source: CloudIoError::Io { path: PathBuf::from("/s/a.ply"), source: io_error() },
            }),
            Code::Internal,
            "/s/a.ply",
        ),
        (load(LoadError::Points(field())), Code::InvalidArgument, "params.voxelMm"),
        (load(LoadError::NoFinitePoints { field: f("scan") }), Code::InvalidArgument, "scan: has no finite points"),
        (
            load(LoadError::Unreadable { field: f("scan.path"), path: PathBuf::from("/s/x"), source: io_error() }),
            Code::PermissionDenied,
            "cannot be opened",
        ),
        (
            load(LoadError::Unreadable {
                field: f("scan.path"),
                path: PathBuf::from("/s/x"),
                source: std::io::Error::other("disk failure"),
            }),
            Code::Internal,
            "disk failure",
        ),
        (
            RpcError::store("workpiece")(StoreError::NotFound { kind: "workpiece", id: f("w1") }),
            Code::NotFound,
            "workpiece `w1` not found",
        ),
        (RpcError::store("id")(StoreError::BadId(f("../x"))), Code::InvalidArgument, "id: id `../x` is not allowed"),
        (
            RpcError::store("id")(StoreError::File(grindvis_io::FileError {
                op: "writing",
                path: PathBuf::from("/d/w.json"),
                source: io_error(),
            })),
            Code::Internal,
            "storage failure: writing /d/w.json",
        ),
        (RpcError::Detect(DetectError::Cancelled { stage: "icp" }), Code::Cancelled, "stopped after the icp stage"),
        (
            RpcError::Detect(DetectError::BadParameter { field: "voxel_mm", reason: "must be positive" }),
            Code::InvalidArgument,
            "params.voxel_mm: must be positive",
        ),
        (
            RpcError::Registration(RegistrationError::TooFewPoints { which: "scan", got: 3, need: 10 }),
            Code::InvalidArgument,
            "scan cloud has 3 points",
        ),
        (
            RpcError::Detect(DetectError::Registration(RegistrationError::BadParameter {
                field: "voxel_mm",
                value: -1.0,
                reason: "must be positive",
            })),
            Code::InvalidArgument,
            "parameter voxel_mm = -1",
        ),
        (
            RpcError::SphereFit {
                field: f("observations[2].sphereCloud"),
                source: SphereFitError::TooFewPoints { got: 3, need: 10 },
            },
            Code::InvalidArgument,
            "observations[2].sphereCloud",
        ),
        (
            RpcError::Calibration(CalibrationError::Field { field: f("coarseIndices"), reason: f("repeats 3") }),
            Code::InvalidArgument,
            "coarseIndices: repeats 3",
        ),
        (
            RpcError::Calibration(CalibrationError::TooFewObservations {
                have: 3,
                equations: 9,
                parameters: 20,
                need: 7,
            }),
            Code::InvalidArgument,
            "3 observations give 9 equations",
        ),
        (
            RpcError::Calibration(CalibrationError::Diverged(Divergence::NotFinite)),
            Code::FailedPrecondition,
            "calibration diverged: the solution is not finite",
        ),
        (
            RpcError::Transform(TransformError::OtherRobot { calibration: f("a"), loaded: f("b") }),
            Code::FailedPrecondition,
            "made for robot model `a`",
        ),
        (
            RpcError::Transform(TransformError::TooManyDeviations { deltas: 6, mount_joint: 4 }),
            Code::FailedPrecondition,
            "deviations for 6 joints",
        ),
        (
            RpcError::Transform(TransformError::UnknownJoint { joint: 9, joints: 6 }),
            Code::FailedPrecondition,
            "joint 9 outside 1..=6",
        ),
        (
            RpcError::Transform(TransformError::Joints(JointError::NotFinite { joint: 2 })),
            Code::InvalidArgument,
            "joint 2 angle is not a finite number",
        ),
        (
            RpcError::Transform(TransformError::NormalCount { normals: 2, points: 3 }),
            Code::InvalidArgument,
            "2 normals for 3 points",
        ),
        (RpcError::Transform(TransformError::BadNormal(4)), Code::InvalidArgument, "normals[4]"),
        (RpcError::Transform(TransformError::Point(1)), Code::InvalidArgument, "points[1]"),
        (RpcError::NoActiveCalibration, Code::FailedPrecondition, "no active calibration"),
        (
            RpcError::UnusableCalibration { id: f("cal-1"), source: field() },
            Code::Internal,
            "stored calibration `cal-1` is unusable",
        ),
        (
            RpcError::Compute(ComputeError::Busy { running: 9, concurrency: 1, queue_length: 8 }),
            Code::ResourceExhausted,
            "busy: 9 jobs running or queued",
        ),
        (RpcError::Compute(ComputeError::DeadlineExceeded), Code::DeadlineExceeded, "deadline passed"),
        (RpcError::Compute(ComputeError::ShuttingDown), Code::Unavailable, "shutting down"),
        (RpcError::Compute(ComputeError::Cancelled), Code::Cancelled, "cancelled"),
        (RpcError::Compute(ComputeError::Lost), Code::Internal, "without a result"),
    ]
}

/// `DetectError::Unreliable` carries a whole registration; its code and message are checked
/// end to end by the service tests (a scan of the wrong part is refused with
/// `FAILED_PRECONDITION`).
#[test]
fn every_error_has_its_code_and_says_what_to_fix() {
    for (e, code, fragment) in cases() {
        let debug = format!("{e:?}");
        let status = Status::from(e);
        assert_eq!(status.code(), code, "{debug}");
        assert!(status.message().contains(fragment), "{debug}: `{}` lacks `{fragment}`", status.message());
    }
}
