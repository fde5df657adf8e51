//! In-memory cache of built [`SampleModel`]s under a byte budget, least recently used out.

use std::collections::HashMap;
use std::sync::{Arc, Mutex};

use grindvis_core::registration::SampleModel;

/// LRU cache of sample models keyed by workpiece id and the parameters they were built with.
pub struct ModelCache {
    budget_bytes: usize,
    inner: Mutex<Inner>,
}

#[derive(Default)]
struct Inner {
    map: HashMap<String, Entry>,
    tick: u64,
    used: usize,
}

struct Entry {
    workpiece: String,
    model: Arc<SampleModel>,
    bytes: usize,
    last_used: u64,
}

impl std::fmt::Debug for ModelCache {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let (bytes, entries) = self.usage();
        f.debug_struct("ModelCache")
            .field("budget_bytes", &self.budget_bytes)
            .field("bytes", &bytes)
            .field("entries", &entries)
            .finish()
    }
}

impl ModelCache {
    /// An empty cache holding at most `budget_bytes` of models.
    pub fn new(budget_bytes: usize) -> Self {
        Self { budget_bytes, inner: Mutex::new(Inner::default()) }
    }

    fn lock(&self) -> std::sync::MutexGuard<'_, Inner> {
        self.inner.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
    }

    /// The model for `key`, marking it recently used.
    pub fn get(&self, key: &str) -> Option<Arc<SampleModel>> {
        let mut inner = self.lock();
        inner.tick += 1;
        let tick = inner.tick;
        inner.map.get_mut(key).map(|e| {
            e.last_used = tick;
            Arc::clone(&e.model)
        })
    }

    /// Caches `model` under `key` (for `workpiece`), evicting least recently used models
    /// until the budget holds. A model larger than the whole budget is not cached.
    pub fn insert(&self, key: &str, workpiece: &str, model: Arc<SampleModel>) {
        let bytes = model.approx_bytes();
        if bytes > self.budget_bytes {
            return;
        }
        let mut inner = self.lock();
        inner.tick += 1;
        let tick = inner.tick;
        if let Some(old) = inner.map.remove(key) {
            inner.used -= old.bytes;
        }
        while inner.used + bytes > self.budget_bytes {
            let Some(victim) = inner.map.iter().min_by_key(|(_, e)| e.last_used).map(|(k, _)| k.clone()) else { break };
            if let Some(e) = inner.map.remove(&victim) {
                inner.used -= e.bytes;
            }
        }
        inner.used += bytes;
        inner.map.insert(key.to_string(), Entry { workpiece: workpiece.to_string(), model, bytes, last_used: tick });
    }

    /// Drops every model of `workpiece` (deleted or replaced).
    pub fn remove_workpiece(&self, workpiece: &str) {
        let mut inner = self.lock();
        let keys: Vec<String> =
            inner.map.iter().filter(|(_, e)| e.workpiece == workpiece).map(|(k, _)| k.clone()).collect();
        for k in keys {
            if let Some(e) = inner.map.remove(&k) {
                inner.used -= e.bytes;
            }
        }
    }

    /// Bytes and entries held.
    pub fn usage(&self) -> (usize, usize) {
        let inner = self.lock();
        (inner.used, inner.map.len())
    }
}
