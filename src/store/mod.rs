//! Durable state of the service: the calibration history ([`CalibrationStore`]) and the
//! workpiece library ([`WorkpieceStore`]), plus the in-memory [`ModelCache`].
//!
//! Every file is written crash-safely with [`atomic_write`] (temporary file, fsync, rename,
//! fsync of the directory), so after a crash at any moment a record is either complete or
//! absent. A record that cannot be read at start-up is reported and skipped; it never stops
//! the rest from serving.

mod cache;
mod calibrations;
mod workpieces;

pub use cache::ModelCache;
pub use calibrations::CalibrationStore;
pub use workpieces::{StoredWorkpiece, WorkpieceStore};

use std::fs::{self, File};
use std::io::Write;
use std::path::{Path, PathBuf};

/// A store operation that failed.
#[derive(Debug, thiserror::Error)]
pub enum StoreError {
    /// The file system refused.
    #[error("{what} {path}: {source}")]
    Io {
        /// What was being done.
        what: &'static str,
        /// The file or directory.
        path: PathBuf,
        /// The OS error.
        source: std::io::Error,
    },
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
    /// A record could not be encoded.
    #[error("encoding {0}")]
    Encode(String),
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
    move |source| StoreError::Io { what, path: path.to_path_buf(), source }
}

/// Writes `bytes` to `path` so that a crash leaves either the old file or the new one:
/// a temporary file in the same directory, fsync, rename over `path`, fsync the directory.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), StoreError> {
    let dir = path.parent().unwrap_or_else(|| Path::new("."));
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    {
        let mut f = File::create(&tmp).map_err(io_err("creating", &tmp))?;
        f.write_all(bytes).map_err(io_err("writing", &tmp))?;
        f.sync_all().map_err(io_err("syncing", &tmp))?;
    }
    fs::rename(&tmp, path).map_err(io_err("renaming into place", path))?;
    sync_dir(dir)
}

/// fsyncs a directory so a rename or removal in it is durable.
pub fn sync_dir(dir: &Path) -> Result<(), StoreError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(io_err("syncing directory", dir))
}

/// Whether `id` is usable as a record name (and a file name on every platform).
pub fn valid_id(id: &str) -> bool {
    !id.is_empty()
        && id.len() <= 128
        && !id.starts_with(['.', '-'])
        && id.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '_' | '-'))
}

/// Removes leftovers of interrupted writes (`.NAME.tmp-PID`) in `dir`.
fn remove_temporaries(dir: &Path) {
    if let Ok(entries) = fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && name.contains(".tmp-") {
                let _ = fs::remove_file(e.path());
            }
        }
    }
}

/// UTC time as `YYYYMMDDTHHMMSS.mmmZ` (sortable, for ids).
pub fn utc_stamp(ts: &pbjson_types::Timestamp) -> String {
    let secs = ts.seconds.max(0);
    let days = secs.div_euclid(86_400);
    let rem = secs.rem_euclid(86_400);
    // Civil date from days since 1970-01-01 (Howard Hinnant's algorithm).
    let z = days + 719_468;
    let era = z.div_euclid(146_097);
    let doe = z - era * 146_097;
    let yoe = (doe - doe / 1460 + doe / 36_524 - doe / 146_096) / 365;
    let doy = doe - (365 * yoe + yoe / 4 - yoe / 100);
    let mp = (5 * doy + 2) / 153;
    let d = doy - (153 * mp + 2) / 5 + 1;
    let m = if mp < 10 { mp + 3 } else { mp - 9 };
    let y = yoe + era * 400 + i64::from(m <= 2);
    format!("{y:04}{m:02}{d:02}T{:02}{:02}{:02}.{:03}Z", rem / 3600, (rem / 60) % 60, rem % 60, ts.nanos / 1_000_000)
}

/// The current time as a proto Timestamp.
pub fn now() -> pbjson_types::Timestamp {
    let d = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap_or_default();
    pbjson_types::Timestamp { seconds: d.as_secs() as i64, nanos: d.subsec_nanos() as i32 }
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
        let ts = pbjson_types::Timestamp { seconds: 1_797_184_512, nanos: 123_456_789 };
        assert_eq!(utc_stamp(&ts), "20261213T175512.123Z");
    }

    #[test]
    fn atomic_write_replaces_and_leaves_no_temporary() {
        let dir = std::env::temp_dir().join(format!("grindvis-atomic-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let p = dir.join("rec.json");
        atomic_write(&p, b"one").unwrap();
        atomic_write(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1);
        fs::remove_dir_all(&dir).unwrap();
    }
}
