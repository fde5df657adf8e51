//! The workpiece library: each workpiece's sample (cloud or mesh) and default DetectParams
//! on disk.
//!
//! Layout: `<id>/sample-<version>.ply` (a cloud: binary PLY, normals kept) or
//! `<id>/sample-<version>.stl` (a mesh: binary STL, mm) and `<id>/workpiece.json`
//! (the metadata as JSON — the service stores the proto3 JSON `Workpiece` — and the name of
//! its sample file). A put writes a *new* sample
//! file, then the metadata (the commit point), then removes the old sample, each with
//! [`crate::atomic_write`]: a crash at any moment leaves either the old or the new version
//! complete, never neither. Sample files no metadata names are removed at the next start.

use std::collections::BTreeMap;
use std::fs;
use std::path::{Path, PathBuf};
use std::sync::RwLock;
use std::time::SystemTime;

use crate::Sample;
use serde::de::DeserializeOwned;
use serde::Serialize;

use super::{encode, io_err, valid_id, StoreError, StoreProblem};
use crate::{atomic_write, remove_temporaries, sync_dir};

/// What the workpiece library needs of a workpiece's metadata.
pub trait WorkpieceMeta: Clone + Serialize + DeserializeOwned {
    /// The workpiece id (a directory name: checked with [`super::valid_id`]).
    fn id(&self) -> &str;
    /// When this version was created (names its sample file).
    fn created(&self) -> SystemTime;
}

const META: &str = "workpiece.json";

/// What `workpiece.json` holds.
#[derive(serde::Serialize, serde::Deserialize)]
#[serde(bound = "M: WorkpieceMeta")]
struct MetaFile<M> {
    workpiece: M,
    sample: String,
}

/// Removes sample files in `dir` other than `keep`.
fn remove_other_samples(dir: &Path, keep: &str) {
    if let Ok(entries) = fs::read_dir(dir) {
        for e in entries.flatten() {
            let name = e.file_name().to_string_lossy().into_owned();
            if name.starts_with("sample-") && (name.ends_with(".ply") || name.ends_with(".stl")) && name != keep {
                let _ = fs::remove_file(e.path());
            }
        }
    }
}

/// A stored workpiece: its metadata and where its sample lives.
#[derive(Debug, Clone, PartialEq)]
pub struct StoredWorkpiece<M> {
    /// The metadata.
    pub meta: M,
    /// The sample cloud file.
    pub sample_path: PathBuf,
}

/// Crash-safe workpiece library.
#[derive(Debug)]
pub struct WorkpieceStore<M> {
    dir: PathBuf,
    items: RwLock<BTreeMap<String, StoredWorkpiece<M>>>,
}

impl<M: WorkpieceMeta> WorkpieceStore<M> {
    /// Opens (creating) the library in `dir`; returns it with the entries that were skipped.
    pub fn open(dir: &Path) -> Result<(Self, Vec<StoreProblem>), StoreError> {
        fs::create_dir_all(dir).map_err(io_err("creating", dir))?;
        let mut problems = Vec::new();
        let mut items = BTreeMap::new();
        let entries = fs::read_dir(dir).map_err(io_err("listing", dir))?;
        let mut paths: Vec<PathBuf> = entries.flatten().map(|e| e.path()).filter(|p| p.is_dir()).collect();
        paths.sort();
        for path in paths {
            let id = path.file_name().map(|n| n.to_string_lossy().into_owned()).unwrap_or_default();
            remove_temporaries(&path);
            let meta_path = path.join(META);
            if !meta_path.exists() {
                // An interrupted first put (or delete): never acknowledged, nothing is lost.
                let _ = fs::remove_dir_all(&path);
                continue;
            }
            let meta = fs::read(&meta_path)
                .map_err(|e| e.to_string())
                .and_then(|b| serde_json::from_slice::<MetaFile<M>>(&b).map_err(|e| format!("corrupt metadata: {e}")));
            match meta {
                Ok(m) if m.workpiece.id() != id => problems
                    .push(StoreProblem { path: meta_path, reason: format!("names workpiece `{}`", m.workpiece.id()) }),
                Ok(m) if !path.join(&m.sample).is_file() || m.sample.contains(['/', '\\']) => {
                    problems.push(StoreProblem { path: path.join(&m.sample), reason: "sample cloud missing".into() })
                }
                Ok(m) => {
                    remove_other_samples(&path, &m.sample);
                    items.insert(id, StoredWorkpiece { meta: m.workpiece, sample_path: path.join(&m.sample) });
                }
                Err(reason) => problems.push(StoreProblem { path: meta_path, reason }),
            }
        }
        Ok((Self { dir: dir.to_path_buf(), items: RwLock::new(items) }, problems))
    }

    fn read(&self) -> std::sync::RwLockReadGuard<'_, BTreeMap<String, StoredWorkpiece<M>>> {
        self.items.read().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    fn write(&self) -> std::sync::RwLockWriteGuard<'_, BTreeMap<String, StoredWorkpiece<M>>> {
        self.items.write().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// Stores (or replaces) a workpiece durably; `meta.id` must be a valid id.
    pub fn put(&self, meta: M, sample: &Sample) -> Result<StoredWorkpiece<M>, StoreError> {
        let id = meta.id().to_string();
        if !valid_id(&id) {
            return Err(StoreError::BadId(id));
        }
        let dir = self.dir.join(&id);
        let mut items = self.write();
        fs::create_dir_all(&dir).map_err(io_err("creating", &dir))?;
        sync_dir(&self.dir)?;
        // A fresh file name per version: the previous version stays complete until the new
        // metadata (the commit point) names the new file.
        let since = meta.created().duration_since(SystemTime::UNIX_EPOCH).unwrap_or_default();
        let created = (since.as_secs(), since.subsec_nanos());
        let ext = if matches!(sample, Sample::Mesh(..)) { "stl" } else { "ply" };
        let mut name = format!("sample-{}-{:09}.{ext}", created.0, created.1);
        let mut k = 0;
        while dir.join(&name).exists() {
            k += 1;
            name = format!("sample-{}-{:09}-{k}.{ext}", created.0, created.1);
        }
        let sample_path = dir.join(&name);
        let mut bytes = Vec::new();
        match sample {
            Sample::Cloud(cloud) => crate::write_ply(&mut bytes, cloud, None)
                .map_err(|source| StoreError::Sample { path: sample_path.clone(), source: Box::new(source.into()) })?,
            Sample::Mesh(mesh, _) => crate::mesh::write_stl(&mut bytes, mesh).map_err(|source| StoreError::Sample {
                path: sample_path.clone(),
                source: Box::new(crate::CloudIoError::Write { source }.into()),
            })?,
        }
        atomic_write(&sample_path, &bytes)?;
        let file = MetaFile { workpiece: meta.clone(), sample: name.clone() };
        let meta_path = dir.join(META);
        atomic_write(&meta_path, &encode(&meta_path, &file)?)?;
        remove_other_samples(&dir, &name);
        let stored = StoredWorkpiece { meta, sample_path };
        items.insert(id, stored.clone());
        Ok(stored)
    }

    /// One workpiece.
    pub fn get(&self, id: &str) -> Result<StoredWorkpiece<M>, StoreError> {
        if !valid_id(id) {
            return Err(StoreError::BadId(id.to_string()));
        }
        self.read().get(id).cloned().ok_or_else(|| StoreError::NotFound { kind: "workpiece", id: id.to_string() })
    }

    /// Loads a workpiece's sample (cloud or mesh) from disk.
    pub fn load_sample(&self, w: &StoredWorkpiece<M>) -> Result<Sample, StoreError> {
        let err =
            |source: crate::SampleError| StoreError::Sample { path: w.sample_path.clone(), source: Box::new(source) };
        let bytes = fs::read(&w.sample_path)
            .map_err(|source| err(crate::CloudIoError::Io { path: w.sample_path.clone(), source }.into()))?;
        let limits = crate::SampleLimits { max_points: usize::MAX, max_triangles: usize::MAX };
        crate::read_sample_bytes(&bytes, Some(&w.sample_path), limits).map_err(err)
    }

    /// All workpieces, by id.
    pub fn list(&self) -> Vec<M> {
        self.read().values().map(|w| w.meta.clone()).collect()
    }

    /// Deletes a workpiece: its metadata first (the commit point), then its files.
    pub fn delete(&self, id: &str) -> Result<(), StoreError> {
        if !valid_id(id) {
            return Err(StoreError::BadId(id.to_string()));
        }
        let mut items = self.write();
        if items.remove(id).is_none() {
            return Err(StoreError::NotFound { kind: "workpiece", id: id.to_string() });
        }
        let dir = self.dir.join(id);
        let meta = dir.join(META);
        fs::remove_file(&meta).map_err(io_err("removing", &meta))?;
        sync_dir(&dir)?;
        fs::remove_dir_all(&dir).map_err(io_err("removing", &dir))?;
        Ok(sync_dir(&self.dir)?)
    }

    /// Number of workpieces.
    pub fn len(&self) -> usize {
        self.read().len()
    }

    /// Whether the library is empty.
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use grindvis_core::cloud::PointCloud;

    #[derive(Clone, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
    struct Meta {
        id: String,
        points: usize,
    }

    impl WorkpieceMeta for Meta {
        fn id(&self) -> &str {
            &self.id
        }
        fn created(&self) -> SystemTime {
            SystemTime::UNIX_EPOCH
        }
    }

    #[test]
    fn put_get_delete_restart_and_partial_puts() {
        let dir = std::env::temp_dir().join(format!("grindvis-wpstore-{}", std::process::id()));
        let _ = fs::remove_dir_all(&dir);
        let (s, _) = WorkpieceStore::<Meta>::open(&dir).unwrap();
        let cloud = PointCloud::with_normals(vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0]], vec![[0.0, 0.0, 1.0]; 2]);
        let meta = Meta { id: "bracket-1".into(), points: 2 };
        let cloud = Sample::Cloud(cloud);
        s.put(meta.clone(), &cloud).unwrap();
        assert!(matches!(s.put(Meta { id: "../x".into(), points: 0 }, &cloud), Err(StoreError::BadId(_))));
        let w = s.get("bracket-1").unwrap();
        assert_eq!(s.load_sample(&w).unwrap(), cloud);
        // A mesh sample comes back as the same triangles (binary STL keeps f32 corners).
        let mesh = grindvis_core::mesh::TriMesh::cuboid([4.0, 2.0, 1.0]);
        let wm =
            s.put(Meta { id: "cad-1".into(), points: 8 }, &Sample::Mesh(mesh.clone(), Default::default())).unwrap();
        assert!(wm.sample_path.extension().is_some_and(|e| e == "stl"));
        match s.load_sample(&wm).unwrap() {
            Sample::Mesh(back, _) => {
                assert_eq!(back.triangles.len(), 12);
                assert!((back.signed_volume() - mesh.signed_volume()).abs() < 1e-9);
            }
            other => panic!("a mesh came back as {other:?}"),
        }
        s.delete("cad-1").unwrap();
        // A put interrupted before its metadata: a directory with only a sample.
        fs::create_dir_all(dir.join("half")).unwrap();
        fs::write(dir.join("half").join("sample-1-000000000.ply"), b"ply").unwrap();
        // Corrupt metadata: reported.
        fs::create_dir_all(dir.join("broken")).unwrap();
        fs::write(dir.join("broken").join("sample-1-000000000.ply"), b"ply").unwrap();
        fs::write(dir.join("broken").join(META), b"{{{").unwrap();
        drop(s);
        let (s, problems) = WorkpieceStore::<Meta>::open(&dir).unwrap();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert_eq!(s.list().iter().map(|w| w.id.as_str()).collect::<Vec<_>>(), ["bracket-1"]);
        assert!(!dir.join("half").exists(), "the half put is cleaned up");
        s.delete("bracket-1").unwrap();
        assert!(matches!(s.get("bracket-1"), Err(StoreError::NotFound { .. })));
        assert!(matches!(s.delete("bracket-1"), Err(StoreError::NotFound { .. })));
        fs::remove_dir_all(&dir).unwrap();
    }
}
