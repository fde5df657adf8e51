//! The calibration history: every Calibrate result is an immutable, versioned record; one of
//! them is active; activation (rollback) only moves the pointer.
//!
//! Layout under the store directory: `<id>.json` (the proto3 JSON `CalibrateResponse`, with
//! its `calibration` carrying id, creation time, note and robot model) and `ACTIVE` (the
//! active id). Both are written with [`super::atomic_write`].

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::RwLock;

use super::{atomic_write, io_err, now, remove_temporaries, utc_stamp, valid_id, StoreError, StoreProblem};
use crate::proto;

const ACTIVE: &str = "ACTIVE";

/// Versioned, crash-safe calibration records with one active.
#[derive(Debug)]
pub struct CalibrationStore {
    dir: PathBuf,
    inner: RwLock<Inner>,
    seq: AtomicU64,
}

#[derive(Debug, Default)]
struct Inner {
    records: BTreeMap<String, proto::CalibrateResponse>,
    active: Option<String>,
}

impl CalibrationStore {
    /// Opens (creating) the store in `dir`; returns it with the records that were skipped.
    pub fn open(dir: &Path) -> Result<(Self, Vec<StoreProblem>), StoreError> {
        fs::create_dir_all(dir).map_err(io_err("creating", dir))?;
        remove_temporaries(dir);
        let mut problems = Vec::new();
        let mut inner = Inner::default();
        let entries = fs::read_dir(dir).map_err(io_err("listing", dir))?;
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).collect();
        paths.sort();
        for path in paths {
            let Some(name) = path.file_name().map(|n| n.to_string_lossy().into_owned()) else { continue };
            let Some(id) = name.strip_suffix(".json") else { continue };
            match read_record(&path) {
                Ok(rec) if rec.calibration.as_ref().is_some_and(|c| c.id == id) => {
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

    fn read(&self) -> std::sync::RwLockReadGuard<'_, Inner> {
        self.inner.read().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, Inner> {
        self.inner.write().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Stores a new record (assigning id and creation time, keeping `note`), durably, and
    /// activates it when `activate`. Returns the stored record.
    pub fn insert(
        &self,
        mut record: proto::CalibrateResponse,
        note: &str,
        activate: bool,
    ) -> Result<proto::CalibrateResponse, StoreError> {
        let created = now();
        // Hold the write lock across the file writes so ids and the active pointer never race.
        let mut inner = self.write();
        let id = loop {
            let id = format!("cal-{}-{:03}", utc_stamp(&created), self.seq.fetch_add(1, Ordering::Relaxed) % 1000);
            if !inner.records.contains_key(&id) {
                break id;
            }
        };
        let cal = record.calibration.get_or_insert_with(Default::default);
        cal.id = id.clone();
        cal.created = Some(created);
        cal.note = note.to_string();
        cal.active = false;
        let json = serde_json::to_vec_pretty(&record).map_err(|e| StoreError::Encode(e.to_string()))?;
        atomic_write(&self.dir.join(format!("{id}.json")), &json)?;
        inner.records.insert(id.clone(), record.clone());
        if activate {
            atomic_write(&self.dir.join(ACTIVE), id.as_bytes())?;
            inner.active = Some(id);
        }
        let active = inner.active.clone();
        drop(inner);
        Ok(mark(record, active.as_deref()))
    }

    /// Makes `id` the active calibration (durably) and returns it.
    pub fn activate(&self, id: &str) -> Result<proto::Calibration, StoreError> {
        let mut inner = self.write();
        let rec = inner
            .records
            .get(id)
            .cloned()
            .ok_or_else(|| StoreError::NotFound { kind: "calibration", id: id.to_string() })?;
        atomic_write(&self.dir.join(ACTIVE), id.as_bytes())?;
        inner.active = Some(id.to_string());
        Ok(mark(rec, Some(id)).calibration.unwrap_or_default())
    }

    /// The record `id`, or the active one when `id` is empty.
    pub fn get(&self, id: &str) -> Result<proto::CalibrateResponse, StoreError> {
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
    pub fn list(&self) -> Vec<proto::Calibration> {
        let inner = self.read();
        inner.records.values().filter_map(|r| mark(r.clone(), inner.active.as_deref()).calibration).collect()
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

fn mark(mut rec: proto::CalibrateResponse, active: Option<&str>) -> proto::CalibrateResponse {
    if let Some(c) = rec.calibration.as_mut() {
        c.active = active == Some(c.id.as_str());
    }
    rec
}

fn read_record(path: &Path) -> Result<proto::CalibrateResponse, String> {
    let bytes = fs::read(path).map_err(|e| e.to_string())?;
    let rec: proto::CalibrateResponse = serde_json::from_slice(&bytes).map_err(|e| format!("corrupt record: {e}"))?;
    let cal = rec.calibration.as_ref().ok_or("record has no calibration")?;
    if cal.scanner_to_mount.len() != 16 {
        return Err("record's scannerToMount is not 16 numbers".into());
    }
    Ok(rec)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record() -> proto::CalibrateResponse {
        let mut m = vec![0.0; 16];
        for i in 0..4 {
            m[i * 5] = 1.0;
        }
        proto::CalibrateResponse {
            calibration: Some(proto::Calibration {
                scanner_to_mount: m,
                robot_model: "r".into(),
                ..Default::default()
            }),
            ..Default::default()
        }
    }

    #[test]
    fn history_activation_restart_and_corruption() {
        let dir = std::env::temp_dir().join(format!("grindvis-calstore-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let (s, problems) = CalibrationStore::open(&dir).unwrap();
        assert!(problems.is_empty() && s.is_empty());
        let a = s.insert(record(), "first", true).unwrap().calibration.unwrap();
        let b = s.insert(record(), "second", false).unwrap().calibration.unwrap();
        assert!(a.active && !b.active && a.id != b.id);
        assert_eq!(s.get("").unwrap().calibration.unwrap().id, a.id);
        s.activate(&b.id).unwrap();
        assert_eq!(s.active_id().as_deref(), Some(b.id.as_str()));
        assert!(matches!(s.activate("cal-nope"), Err(StoreError::NotFound { .. })));
        drop(s);
        // Restart: history and active pointer come back; a corrupt record is skipped.
        fs::write(dir.join("cal-bogus.json"), b"{ not json").unwrap();
        let (s, problems) = CalibrationStore::open(&dir).unwrap();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert_eq!(s.len(), 2);
        assert_eq!(s.active_id().as_deref(), Some(b.id.as_str()));
        let list = s.list();
        assert_eq!(list.iter().map(|c| c.note.as_str()).collect::<Vec<_>>(), ["first", "second"]);
        assert!(list[1].active && !list[0].active);
        // The active record itself corrupt: reported, nothing active, the rest served.
        fs::write(dir.join(format!("{}.json", b.id)), b"garbage").unwrap();
        let (s, problems) = CalibrationStore::open(&dir).unwrap();
        assert_eq!(problems.len(), 3, "bogus, the corrupt active record, and the dangling ACTIVE pointer");
        assert_eq!(s.active_id(), None);
        assert_eq!(s.len(), 1);
        fs::remove_dir_all(&dir).unwrap();
    }
}
