//! The one crash-safe file writer of grindvis: every file the service or the CLI writes
//! (point clouds, calibration records, workpiece metadata and samples) goes through
//! [`atomic_write_with`].
//!
//! A temporary sibling `.NAME.tmp-PID-N` is written, fsynced and renamed over the target, then
//! the directory is fsynced, so after a crash at any moment the target is either the old file
//! or the new one, complete. Leftover temporaries are removed by [`remove_temporaries`].

use std::fs::{self, File};
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

/// A file-system operation that failed: what was being done, on which path, and the OS error.
#[derive(Debug, thiserror::Error)]
#[error("{op} {}: {source}", path.display())]
pub struct FileError {
    /// What was being done (`"creating"`, `"writing"`, `"renaming into place"`, …).
    pub op: &'static str,
    /// The file or directory.
    pub path: PathBuf,
    /// The OS error.
    #[source]
    pub source: std::io::Error,
}

/// A closure turning an OS error on `path` into a [`FileError`] for `op`.
pub fn file_err<'a>(op: &'static str, path: &'a Path) -> impl FnOnce(std::io::Error) -> FileError + 'a {
    move |source| FileError { op, path: path.to_path_buf(), source }
}

/// Writes `path` crash-safely with `write` filling a buffered temporary file.
///
/// # Errors
/// Whatever `write` returns, or a [`FileError`] (converted into `E`) naming the temporary
/// file or the target. The temporary file is removed on any error.
pub fn atomic_write_with<E: From<FileError>>(
    path: &Path,
    write: impl FnOnce(&mut BufWriter<File>) -> Result<(), E>,
) -> Result<(), E> {
    let tmp = temp_path(path);
    let result = (|| {
        let file = File::create(&tmp).map_err(file_err("creating", &tmp))?;
        let mut w = BufWriter::with_capacity(1 << 16, file);
        write(&mut w)?;
        let file =
            w.into_inner().map_err(|e| FileError { op: "writing", path: tmp.clone(), source: e.into_error() })?;
        file.sync_all().map_err(file_err("syncing", &tmp))?;
        fs::rename(&tmp, path).map_err(file_err("renaming into place", path))?;
        sync_dir(parent(path))?;
        Ok(())
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

/// Writes `bytes` to `path` crash-safely (see [`atomic_write_with`]).
///
/// # Errors
/// A [`FileError`] naming the file and the step that failed.
pub fn atomic_write(path: &Path, bytes: &[u8]) -> Result<(), FileError> {
    atomic_write_with(path, |w| w.write_all(bytes).map_err(file_err("writing", path)))
}

/// fsyncs a directory so a rename or removal in it is durable.
///
/// # Errors
/// A [`FileError`] naming the directory.
pub fn sync_dir(dir: &Path) -> Result<(), FileError> {
    File::open(dir).and_then(|d| d.sync_all()).map_err(file_err("syncing directory", dir))
}

/// Removes leftovers of interrupted writes (`.NAME.tmp-…`) in `dir` (best effort).
pub fn remove_temporaries(dir: &Path) {
    if let Ok(entries) = fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with('.') && name.contains(".tmp-") {
                let _ = fs::remove_file(e.path());
            }
        }
    }
}

fn parent(path: &Path) -> &Path {
    path.parent().filter(|d| !d.as_os_str().is_empty()).unwrap_or_else(|| Path::new("."))
}

/// `.NAME.tmp-PID-N` beside `path`: unique per process and write, hidden, recognisable.
fn temp_path(path: &Path) -> PathBuf {
    static WRITES: AtomicU64 = AtomicU64::new(0);
    let n = WRITES.fetch_add(1, Ordering::Relaxed);
    let name = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
    parent(path).join(format!(".{name}.tmp-{}-{n}", std::process::id()))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn replaces_leaves_no_temporary_and_names_the_path() {
        let dir = std::env::temp_dir().join(format!("grindvis-atomic-{}", std::process::id()));
        fs::create_dir_all(&dir).unwrap();
        let p = dir.join("rec.json");
        atomic_write(&p, b"one").unwrap();
        atomic_write(&p, b"two").unwrap();
        assert_eq!(fs::read(&p).unwrap(), b"two");
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1);
        let missing = dir.join("no-such-dir").join("x.json");
        let e = atomic_write(&missing, b"x").unwrap_err();
        assert_eq!(e.op, "creating");
        assert!(e.to_string().contains("no-such-dir"), "{e}");
        fs::write(dir.join(".rec.json.tmp-1-0"), b"left over").unwrap();
        remove_temporaries(&dir);
        assert_eq!(fs::read_dir(&dir).unwrap().count(), 1);
        fs::remove_dir_all(&dir).unwrap();
    }
}
