//! The calibration history: every Calibrate result is an immutable, versioned record; one of
//! them is active; activation (rollback) only moves the pointer.
//!
//! Layout under the store directory: `<id>.json` (the record as JSON; the service stores the
//! proto3 JSON `CalibrateResponse`, whose `calibration` carries id, creation time, note and
//! robot model) and `ACTIVE` (the active id). Both are written with [`crate::atomic_write`].

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::RwLock;

use std::time::SystemTime;

use serde::de::DeserializeOwned;
use serde::Serialize;

use super::{encode, io_err, utc_stamp, valid_id, StoreError, StoreProblem};
use crate::{atomic_write, remove_temporaries};

/// What the calibration history needs of a record: its id, its stamp and its active flag.
pub trait CalibrationRecord: Clone + Serialize + DeserializeOwned {
    /// The record's id (empty when it has none yet).
    fn id(&self) -> &str;
    /// Gives a new record its id, creation time and note; it is stored inactive.
    fn assign(&mut self, id: &str, created: SystemTime, note: &str);
    /// Sets the active flag that reads of the store report.
    fn set_active(&mut self, active: bool);
    /// Checks a record read back from disk (`Err` says what is wrong with it).
    fn check(&self) -> Result<(), String>;
}

const ACTIVE: &str = "ACTIVE";

/// Versioned, crash-safe calibration records with one active.
#[derive(Debug)]
pub struct CalibrationStore<R> {
    dir: PathBuf,
    inner: RwLock<Inner<R>>,
    seq: AtomicU64,
}

#[derive(Debug)]
struct Inner<R> {
    records: BTreeMap<String, R>,
    active: Option<String>,
}

impl<R: CalibrationRecord> CalibrationStore<R> {
    /// Opens (creating) the store in `dir`; returns it with the records that were skipped.
    pub fn open(dir: &Path) -> Result<(Self, Vec<StoreProblem>), StoreError> {
        fs::create_dir_all(dir).map_err(io_err("creating", dir))?;
        remove_temporaries(dir);
        let mut problems = Vec::new();
        let mut inner = Inner { records: BTreeMap::new(), active: None };
        let entries = fs::read_dir(dir).map_err(io_err("listing", dir))?;
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        paths.sort();
        for path in paths {
            let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else { continue };
            let Some(id) = name.strip_suffix(".json") else { continue };
            match read_record::<R>(&path) {
                Ok(rec) if rec.id() == id => {
                    inner.records.insert(id.to_string(), rec);
                }
                Ok(_) => problems.push(StoreProblem { path, reason: "record id does not match its file name".into() }),
                Err(reason) => problems.push(StoreProblem { path, reason }),
            }
        }
        let active_path = dir.join(ACTIVE);
        match fs::read_to_string(&active_path) {
            Ok(id) => {
                let id = id.trim().to_string();
                if inner.records.contains_key(&id) {
                    inner.active = Some(id);
                } else {
                    problems.push(StoreProblem {
                        path: active_path,
                        reason: format!(
                            "names calibration `{id}`, which is missing or unreadable; no calibration is active"
                        ),
                    });
                }
            }
            Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
            Err(e) => problems.push(StoreProblem { path: active_path, reason: e.to_string() }),
        }
        let store = Self { dir: dir.to_path_buf(), inner: RwLock::new(inner), seq: AtomicU64::new(0) };
        Ok((store, problems))
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Inner<R>> {
        self.inner.read().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, Inner<R>> {
        self.inner.write().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Stores a new record (assigning id and creation time, keeping `note`), durably, and
    /// activates it when `activate`. Returns the stored record.
    pub fn insert(&self, mut record: R, note: &str, activate: bool) -> Result<R, StoreError> {
        let created = SystemTime::now();
        // Hold the write lock across the file writes so ids and the active pointer never race.
        let mut inner = self.write();
        let id = loop {
            let id = format!("cal-{}-{:03}", utc_stamp(created), self.seq.fetch_add(1, Ordering::Relaxed) % 1000);
            if !inner.records.contains_key(&id) {
                break id;
            }
        };
        record.assign(&id, created, note);
        record.set_active(false);
        let path = self.dir.join(format!("{id}.json"));
        atomic_write(&path, &encode(&path, &record)?)?;
        inner.records.insert(id.clone(), record.clone());
        if activate {
            atomic_write(&self.dir.join(ACTIVE), id.as_bytes())?;
            inner.active = Some(id);
        }
        let active = inner.active.clone();
        drop(inner);
        Ok(mark(record, active.as_deref()))
    }

    /// Makes `id` the active calibration (durably) and returns its record.
    pub fn activate(&self, id: &str) -> Result<R, StoreError> {
        let mut inner = self.write();
        let rec = inner
            .records
            .get(id)
            .cloned()
            .ok_or_else(|| StoreError::NotFound { kind: "calibration", id: id.to_string() })?;
        atomic_write(&self.dir.join(ACTIVE), id.as_bytes())?;
        inner.active = Some(id.to_string());
        Ok(mark(rec, Some(id)))
    }

    /// The record `id`, or the active one when `id` is empty.
    pub fn get(&self, id: &str) -> Result<R, StoreError> {
        let inner = self.read();
        let key = if id.is_empty() {
            inner.active.clone().ok_or_else(|| StoreError::NotFound { kind: "calibration", id: "(active)".into() })?
        } else {
            if !valid_id(id) {
                return Err(StoreError::BadId(id.to_string()));
            }
            id.to_string()
        };
        let rec = inner.records.get(&key).cloned().ok_or(StoreError::NotFound { kind: "calibration", id: key })?;
        Ok(mark(rec, inner.active.as_deref()))
    }

    /// The active calibration's id, if any.
    pub fn active_id(&self) -> Option<String> {
        self.read().active.clone()
    }

    /// Every calibration, oldest first, with `active` set on the active one.
    pub fn list(&self) -> Vec<R> {
        let inner = self.read();
        inner.records.values().map(|r| mark(r.clone(), inner.active.as_deref())).collect()
    }

    /// Number of stored records.
    pub fn len(&self) -> usize {
        self.read().records.len()
    }

    /// Whether the history is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

fn mark<R: CalibrationRecord>(mut rec: R, active: Option<&str>) -> R {
    let is_active = active == Some(rec.id());
    rec.set_active(is_active);
    rec
}

fn read_record<R: CalibrationRecord>(path: &Path) -> Result<R, String> {
    let bytes = fs::read(path).map_err(|e| e.to_string())?;
    let rec: R = serde_json::from_slice(&bytes).map_err(|e| format!("corrupt record: {e}"))?;
    rec.check()?;
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[derive(Clone, Debug, Default, serde::Serialize, serde::Deserialize)]
    struct Rec {
        id: String,
        note: String,
        active: bool,
        matrix: Vec<f64>,
    }

    impl CalibrationRecord for Rec {
        fn id(&self) -> &str {
            &self.id
        }
        fn assign(&mut self, id: &str, _created: SystemTime, note: &str) {
            self.id = id.into();
            self.note = note.into();
        }
        fn set_active(&mut self, active: bool) {
            self.active = active;
        }
        fn check(&self) -> Result<(), String> {
            (self.matrix.len() == 16).then_some(()).ok_or_else(|| "matrix is not 16 numbers".into())
        }
    }

    fn record() -> Rec {
        Rec { matrix: vec![0.0; 16], ..Default::default() }
    }

    #[test]
    fn history_activation_restart_and_corruption() {
        let dir = std::env::temp_dir().join(format!("grindvis-calstore-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let (s, problems) = CalibrationStore::<Rec>::open(&dir).unwrap();
        assert!(problems.is_empty() && s.is_empty());
        let a = s.insert(record(), "first", true).unwrap();
        let b = s.insert(record(), "second", false).unwrap();
        assert!(a.active && !b.active && a.id != b.id);
        assert_eq!(s.get("").unwrap().id, a.id);
        s.activate(&b.id).unwrap();
        assert_eq!(s.active_id().as_deref(), Some(b.id.as_str()));
        assert!(matches!(s.activate("cal-nope"), Err(StoreError::NotFound { .. })));
        drop(s);
        // Restart: history and active pointer come back; a corrupt record is skipped.
        fs::write(dir.join("cal-bogus.json"), b"{ not json").unwrap();
        let (s, problems) = CalibrationStore::<Rec>::open(&dir).unwrap();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert_eq!(s.len(), 2);
        assert_eq!(s.active_id().as_deref(), Some(b.id.as_str()));
        let list = s.list();
        assert_eq!(list.iter().map(|c| c.note.as_str()).collect::<Vec<_>>(), ["first", "second"]);
        assert!(list[1].active && !list[0].active);
        // A record that parses but fails its check is skipped too.
        fs::write(dir.join("cal-short.json"), br#"{"id":"cal-short","note":"","active":false,"matrix":[1]}"#).unwrap();
        let (_, problems) = CalibrationStore::<Rec>::open(&dir).unwrap();
        assert!(problems.iter().any(|p| p.reason.contains("16 numbers")), "{problems:?}");
        fs::remove_file(dir.join("cal-short.json")).unwrap();
        // The active record itself corrupt: reported, nothing active, the rest served.
        fs::write(dir.join(format!("{}.json", b.id)), b"garbage").unwrap();
        let (s, problems) = CalibrationStore::<Rec>::open(&dir).unwrap();
        assert_eq!(problems.len(), 3, "bogus, the corrupt active record, and the dangling ACTIVE pointer");
        assert_eq!(s.active_id(), None);
        assert_eq!(s.len(), 1);
        fs::remove_dir_all(&dir).unwrap();
    }
}
