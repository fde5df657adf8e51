//! Durable state of the service: the calibration history ([`CalibrationStore`]) and the
//! workpiece library ([`WorkpieceStore`]), plus the in-memory [`ModelCache`].
//!
//! The store holds records of types the caller chooses ([`CalibrationRecord`],
//! [`WorkpieceMeta`]; the service stores its wire messages' proto3 JSON), so this crate knows
//! no wire format. Every file is written crash-safely with [`crate::atomic_write`] (temporary
//! file, fsync, rename, fsync of the directory), so after a crash at any moment a record is either complete or
//! absent. A record that cannot be read at start-up is reported and skipped; it never stops
//! the rest from serving.

mod cache;
mod calibrations;
mod workpieces;

pub use cache::ModelCache;
pub use calibrations::{CalibrationRecord, CalibrationStore};
pub use workpieces::{StoredWorkpiece, WorkpieceMeta, WorkpieceStore};

use std::path::{Path, PathBuf};
use std::time::SystemTime;

use crate::{file_err, FileError};

/// A store operation that failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file system refused (the operation and the path are in the error).
    #[error(transparent)]
    File(#[from] FileError),
    /// No record with this id.
    #[error("{kind} `{id}` not found")]
    NotFound {
        /// `workpiece` or `calibration`.
        kind: &'static str,
        /// The id asked for.
        id: String,
    },
    /// An id that cannot be used as a file name.
    #[error("id `{0}` is not allowed: use 1–128 characters from A–Z a–z 0–9 . _ - , not starting with . or -")]
    BadId(String),
    /// A record could not be encoded as JSON.
    #[error("encoding {}: {source}", path.display())]
    Encode {
        /// The file the record was for.
        path: PathBuf,
        /// The encoder's error.
        source: serde_json::Error,
    },
    /// A sample (cloud or mesh) could not be written or read back.
    #[error("sample {}: {source}", path.display())]
    Sample {
        /// The sample file.
        path: PathBuf,
        /// The reader's or writer's error.
        source: Box<crate::SampleError>,
    },
}

/// A record skipped at start-up, and why.
#[derive(Debug, Clone, PartialEq)]
pub struct StoreProblem {
    /// The file or directory.
    pub path: PathBuf,
    /// What is wrong with it.
    pub reason: String,
}

fn io_err<'a>(what: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> StoreError + 'a {
    let f = file_err(what, path);
    move |e| StoreError::File(f(e))
}

fn encode<T: serde::Serialize>(path: &Path, value: &T) -> Result<Vec<u8>, StoreError> {
    serde_json::to_vec_pretty(value).map_err(|source| StoreError::Encode { path: path.to_path_buf(), source })
}

/// Whether `id` is usable as a record name (and a file name on every platform).
pub fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 128
        && !id.starts_with(['.', '-'])
        && id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

/// UTC time as `YYYYMMDDTHHMMSS.mmmZ` (sortable, for ids); times before 1970 give 1970.
pub fn utc_stamp(t: SystemTime) -> String {
    let d = t.duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default();
    let secs = d.as_secs() as i64;
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d_ = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d_:02}T{:02}{:02}{:02}.{:03}Z", rem / 3600, (rem / 60) % 60, rem % 60, d.subsec_millis())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ids_and_stamps() {
        assert!(valid_id("bracket-7.rev_b"));
        for bad in ["", ".hidden", "-x", "a/b", "..", "a b", &"x".repeat(129)] {
            assert!(!valid_id(bad), "{bad}");
        }
        let t = SystemTime::UNIX_EPOCH + std::time::Duration::new(1_797_184_512, 123_456_789);
        assert_eq!(utc_stamp(t), "20261213T175512.123Z");
    }
}
