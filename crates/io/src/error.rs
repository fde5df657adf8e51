//! [`CloudIoError`]: every way a point-cloud file can fail to read or write, each saying where.

use std::path::PathBuf;

/// Why a point-cloud file could not be read or written. Every variant says where.
#[derive(Debug, thiserror::Error)]
pub enum CloudIoError {
    /// The file declares more points than the caller accepts (checked before decoding, so a
    /// small compressed file cannot make the reader allocate gigabytes).
    #[error("the file declares {declared} points, more than the limit of {max}")]
    TooManyPoints {
        /// Points the header declares.
        declared: usize,
        /// The limit.
        max: usize,
    },
    /// Opening, reading or writing the file at `path` failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Writing to a caller-supplied stream failed.
    #[error("writing point cloud: {source}")]
    Write {
        /// The underlying error.
        source: std::io::Error,
    },
    /// A header line is malformed.
    #[error("{format} header line {line}: {message}")]
    Header {
        /// `"PLY"` or `"PCD"`.
        format: &'static str,
        /// 1-based line number in the file.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// The data section is malformed.
    #[error("{format} data{}: {message}", location(.byte_offset, .line))]
    Data {
        /// `"PLY"`, `"PCD"` or `"XYZ"`.
        format: &'static str,
        /// Byte offset from the start of the file, for binary data.
        byte_offset: Option<u64>,
        /// 1-based line number in the file, for text data.
        line: Option<usize>,
        /// What is wrong with it.
        message: String,
    },
    /// The format could not be determined.
    #[error("unknown point-cloud format: {hint}")]
    UnknownFormat {
        /// What was seen, and how to say which format is meant.
        hint: String,
    },
    /// A required field (coordinate, element or header key) is absent.
    #[error("{format} file has no '{field}' (required)")]
    MissingField {
        /// `"PLY"`, `"PCD"` or `"XYZ"`.
        format: &'static str,
        /// The missing field, e.g. `"x"`, `"element vertex"`, `"SIZE"`.
        field: &'static str,
    },
    /// The binary data ends before the header's declared contents do.
    #[error(
        "{format} data truncated: the header declares {expected_bytes} bytes of data \
         but only {actual_bytes} follow the header"
    )]
    Truncated {
        /// `"PLY"` or `"PCD"`.
        format: &'static str,
        /// Bytes the header implies (at least), counted from the end of the header.
        expected_bytes: u64,
        /// Bytes actually present after the header.
        actual_bytes: u64,
    },
    /// An E57 file holds several scans and none was chosen.
    #[error("the E57 file holds several scans: {scans}; choose one by index or name (`scan`)")]
    AmbiguousScan {
        /// The scans, `index `name``.
        scans: String,
    },
    /// The chosen scan is not in the E57 file.
    #[error("the E57 file has no scan `{scan}`; it holds {scans}")]
    UnknownScan {
        /// The choice given.
        scan: String,
        /// The scans, `index `name``.
        scans: String,
    },
    /// The input has no bytes (or only whitespace).
    #[error("point-cloud input is empty")]
    Empty,
    /// An array passed to a writer does not have one entry per point.
    #[error("{what} has {actual} entries but the cloud has {expected} points")]
    LengthMismatch {
        /// Which array (`"normals"`, `"colors"`, `"curvature"`).
        what: &'static str,
        /// Number of points.
        expected: usize,
        /// Entries in the array.
        actual: usize,
    },
}

fn location(byte_offset: &Option<u64>, line: &Option<usize>) -> String {
    match (byte_offset, line) {
        (Some(b), Some(l)) => format!(" at byte {b} (line {l})"),
        (Some(b), None) => format!(" at byte {b}"),
        (None, Some(l)) => format!(" line {l}"),
        (None, None) => String::new(),
    }
}

impl From<crate::FileError> for CloudIoError {
    fn from(e: crate::FileError) -> Self {
        CloudIoError::Io { path: e.path, source: e.source }
    }
}
