//! [`State`]: what every RPC shares — the configuration, the robot model, the stores, the
//! model cache, the compute pool and the metrics — and the loaders every RPC uses.

use std::path::{Component, Path, PathBuf};
use std::sync::Arc;

use grindvis_core::calibration::Calibration;
use grindvis_core::cloud::organized::{self, CleanParams, PixelGrid};
use grindvis_core::cloud::PointCloud;
use grindvis_core::registration::{RegistrationParams, SampleModel};
use grindvis_core::robot::RobotModel;
use grindvis_io::store::{CalibrationStore, ModelCache, StoreError, StoreProblem, StoredWorkpiece, WorkpieceStore};
use grindvis_io::{file_err, load_robot_model, CloudIoError, Sample, SampleError, SampleLimits};

use crate::config::ServiceConfig;
use crate::error::{LoadError, RpcError};
use crate::{compute, metrics, proto, ServeError};

/// What the service does to every loaded scan, with `config`'s thresholds: drops the points
/// below `min_confidence` and, for an organized capture (`grid`), the mixed pixels, the
/// sensor at the origin (scans are in the scanner frame). The CLI's offline commands call it
/// too, with the defaults.
pub fn clean_capture(
    cloud: &mut PointCloud,
    mut grid: Option<PixelGrid>,
    confidence: Option<&[f32]>,
    config: &ServiceConfig,
) -> organized::Cleaned {
    let params = CleanParams {
        mixed_pixel_angle_deg: config.mixed_pixel_angle_deg as f32,
        min_confidence: config.min_confidence as f32,
        viewpoint: [0.0; 3],
    };
    organized::clean(cloud, grid.as_mut(), confidence, &params)
}

/// Everything the handlers share.
#[derive(Debug)]
pub struct State {
    /// The configuration in effect.
    pub config: ServiceConfig,
    /// The robot model calibrations and transforms use.
    pub robot: RobotModel,
    /// The canonical scan directory (`path` sources must resolve inside it).
    pub scan_root: PathBuf,
    /// The workpiece library.
    pub workpieces: WorkpieceStore<proto::Workpiece>,
    /// The calibration history.
    pub calibrations: CalibrationStore<proto::CalibrateResponse>,
    /// Built sample models.
    pub cache: ModelCache,
    /// The compute pool.
    pub compute: compute::Compute,
    /// Metrics.
    pub metrics: Arc<metrics::Metrics>,
    /// The last Detects, for the commissioning page (capacity 0 without the HTTP listener).
    pub history: crate::page::History,
}

impl State {
    /// Validates the config, loads the robot model and opens the stores (creating the data
    /// and scan directories). Returns the records skipped because they could not be read.
    pub fn open(config: ServiceConfig) -> Result<(Self, Vec<StoreProblem>), ServeError> {
        config.validate()?;
        let robot = match &config.robot {
            Some(p) => load_robot_model(p)?,
            None => RobotModel::example(),
        };
        let (workpieces, mut problems) = WorkpieceStore::open(&config.data_dir.join("workpieces"))?;
        let (calibrations, p2) = CalibrationStore::open(&config.data_dir.join("calibrations"))?;
        problems.extend(p2);
        let scan_dir = config.scan_dir();
        std::fs::create_dir_all(&scan_dir)
            .map_err(file_err("creating scan directory", &scan_dir))
            .map_err(StoreError::from)?;
        let scan_root = scan_dir
            .canonicalize()
            .map_err(file_err("resolving scan directory", &scan_dir))
            .map_err(StoreError::from)?;
        let compute = compute::Compute::new(config.compute_threads, config.compute_concurrency, config.queue_length)
            .map_err(|e| ServeError::Pool(e.to_string()))?;
        let cache = ModelCache::new(config.model_cache_mb.saturating_mul(1 << 20));
        // The history is for the page the HTTP listener serves: none without it.
        let listener = matches!(config.metrics_addr(), Ok(Some(_)));
        let history = crate::page::History::new(if listener { config.page_history } else { 0 });
        let state = Self {
            config,
            robot,
            scan_root,
            workpieces,
            calibrations,
            cache,
            compute,
            metrics: Arc::new(metrics::Metrics::default()),
            history,
        };
        Ok((state, problems))
    }

    /// Resolves a `path` source strictly inside the scan directory: no `..`, and after
    /// following symlinks still inside. Escapes are [`LoadError::OutsideScanDir`]
    /// (`PERMISSION_DENIED`).
    pub fn resolve_scan_path(&self, rel: &str, field: &str) -> Result<PathBuf, LoadError> {
        if rel.is_empty() {
            return Err(LoadError::EmptyPath { field: field.to_string() });
        }
        let outside = |why: String| LoadError::OutsideScanDir { field: field.to_string(), path: rel.to_string(), why };
        let p = Path::new(rel);
        if p.components().any(|c| matches!(c, Component::ParentDir)) {
            return Err(outside("contains `..`".into()));
        }
        let joined = if p.is_absolute() { p.to_path_buf() } else { self.scan_root.join(p) };
        let canonical = joined.canonicalize().map_err(|source| {
            if source.kind() == std::io::ErrorKind::NotFound {
                LoadError::NotFound { field: field.to_string(), path: rel.to_string() }
            } else {
                LoadError::Unreadable { field: field.to_string(), path: joined.clone(), source }
            }
        })?;
        if !canonical.starts_with(&self.scan_root) {
            return Err(outside(format!("resolves outside the scan directory {}", self.scan_root.display())));
        }
        if !canonical.is_file() {
            return Err(LoadError::NotAFile { field: field.to_string(), path: rel.to_string() });
        }
        Ok(canonical)
    }

    /// A cloud from a wire `PointCloud` (inline, file bytes, or a path in the scan
    /// directory), within the configured point limit. Taken by value: inline points become
    /// the cloud without a copy.
    pub fn load_cloud(&self, c: Option<proto::PointCloud>, field: &str) -> Result<PointCloud, LoadError> {
        use proto::point_cloud::Source;
        let max = self.config.max_points;
        let too_many = |points: usize| LoadError::TooManyPoints { field: field.to_string(), points, max };
        let parse = |field: String| {
            move |source| match source {
                CloudIoError::TooManyPoints { declared, max } => {
                    LoadError::TooManyPoints { field, points: declared, max }
                }
                source => LoadError::Parse { field, source },
            }
        };
        let missing = || LoadError::Missing { field: field.to_string() };
        let c = c.ok_or_else(missing)?;
        let opts = grindvis_io::ReadOptions {
            max_points: Some(max),
            scan: (!c.scan.trim().is_empty()).then(|| c.scan.clone()),
        };
        let loaded = |l: grindvis_io::LoadedCloud| {
            if let Some(s) = &l.scan {
                let pose = s.pose.map(|p| format!("{:.3?}", grindvis_core::math::iso_to_row_major(&p)));
                tracing::info!(
                    field,
                    scan = s.index,
                    name = s.name.as_deref().unwrap_or(""),
                    scans = s.scans,
                    pose = pose.as_deref().unwrap_or("none"),
                    "E57 scan read in its own (scanner) frame; its pose in the file is not applied"
                );
            }
            (l.cloud, l.grid, l.intensity)
        };
        let (mut cloud, grid, confidence) = match c.source {
            Some(Source::Points(p)) => {
                if p.xyz.len() / 3 > max {
                    return Err(too_many(p.xyz.len() / 3));
                }
                p.into_parts(&format!("{field}.points")).map_err(LoadError::Points)?
            }
            Some(Source::File(bytes)) => {
                grindvis_io::read_bytes_with(&bytes, None, &opts).map(loaded).map_err(parse(format!("{field}.file")))?
            }
            Some(Source::Path(rel)) => {
                let path = self.resolve_scan_path(&rel, &format!("{field}.path"))?;
                grindvis_io::read_file_with(&path, &opts).map(loaded).map_err(parse(format!("{field}.path")))?
            }
            None => return Err(missing()),
        };
        self.clean(&mut cloud, grid, confidence.as_deref(), field);
        self.checked(cloud, field)
    }

    /// Drops the points below `min_confidence` and, for an organized capture, the mixed
    /// pixels (the scan is in the scanner frame: the sensor is at the origin).
    fn clean(&self, cloud: &mut PointCloud, grid: Option<PixelGrid>, confidence: Option<&[f32]>, field: &str) {
        let removed = clean_capture(cloud, grid, confidence, &self.config);
        if removed.mixed + removed.low_confidence > 0 {
            tracing::debug!(
                field,
                mixed = removed.mixed,
                low_confidence = removed.low_confidence,
                "cleaned the capture"
            );
        }
    }

    /// A cloud within the point limit and with points.
    fn checked(&self, cloud: PointCloud, field: &str) -> Result<PointCloud, LoadError> {
        let max = self.config.max_points;
        if cloud.len() > max {
            return Err(LoadError::TooManyPoints { field: field.to_string(), points: cloud.len(), max });
        }
        if cloud.is_empty() {
            return Err(LoadError::NoFinitePoints { field: field.to_string() });
        }
        Ok(cloud)
    }

    /// A qualified sample from a wire `PointCloud`: inline points, or a file (bytes or a path
    /// in the scan directory) holding a point cloud or a mesh (STL, OBJ, PLY with faces;
    /// recognised from the content), within `max_points` / `max_triangles`, multiplied by
    /// `scale` (request field `scale_field`; 0 means 1).
    pub fn load_sample(
        &self,
        c: Option<proto::PointCloud>,
        field: &str,
        scale: f64,
        scale_field: &str,
    ) -> Result<Sample, LoadError> {
        use proto::point_cloud::Source;
        let scale = match scale {
            0.0 => 1.0,
            s if s.is_finite() && s > 0.0 => s,
            value => return Err(LoadError::BadScale { field: scale_field.to_string(), value }),
        };
        let limits = SampleLimits { max_points: self.config.max_points, max_triangles: self.config.max_triangles };
        let read = |bytes: &[u8], path: Option<&std::path::Path>, field: String| {
            let name = path.and_then(|p| p.file_name()).map(|n| n.to_string_lossy().into_owned());
            let sample = grindvis_io::read_sample_bytes(bytes, path, limits).map_err(|e| match e {
                SampleError::Cloud(CloudIoError::TooManyPoints { declared, max }) => {
                    LoadError::TooManyPoints { field: field.clone(), points: declared, max }
                }
                SampleError::Cloud(source) => LoadError::Parse { field: field.clone(), source },
                SampleError::Mesh { format, source } => {
                    LoadError::Mesh { field: field.clone(), name, format, source: Box::new(source) }
                }
            })?;
            match sample {
                Sample::Cloud(cloud) => self.checked(cloud, &field).map(Sample::Cloud),
                mesh => Ok(mesh),
            }
        };
        let sample = match c {
            Some(proto::PointCloud { source: Some(Source::File(bytes)), .. }) => {
                read(&bytes, None, format!("{field}.file"))?
            }
            Some(proto::PointCloud { source: Some(Source::Path(rel)), .. }) => {
                let path = self.resolve_scan_path(&rel, &format!("{field}.path"))?;
                let bytes = std::fs::read(&path).map_err(|source| LoadError::Unreadable {
                    field: format!("{field}.path"),
                    path: path.clone(),
                    source,
                })?;
                read(&bytes, Some(&path), format!("{field}.path"))?
            }
            // Inline points (or nothing): a cloud, checked by `load_cloud`.
            other => Sample::Cloud(self.load_cloud(other, field)?),
        };
        Ok(sample.scaled(scale))
    }

    /// The model of a sample: [`SampleModel::from_mesh`] for a mesh, else
    /// [`SampleModel::build`].
    pub fn sample_model(sample: &Sample, params: &RegistrationParams) -> Result<SampleModel, RpcError> {
        Ok(match sample {
            Sample::Cloud(cloud) => SampleModel::build(cloud, params)?,
            Sample::Mesh(mesh, _) => SampleModel::from_mesh(mesh, params)?,
        })
    }

    /// The calibration a request names, or the active one when `id` is empty:
    /// [`RpcError::NoActiveCalibration`] when none is active, `NOT_FOUND` for an unknown id.
    pub fn calibration(&self, id: &str) -> Result<(String, Calibration), RpcError> {
        let rec = match self.calibrations.get(id) {
            Ok(r) => r,
            Err(StoreError::NotFound { .. }) if id.is_empty() => return Err(RpcError::NoActiveCalibration),
            Err(e) => return Err(RpcError::store("calibration_id")(e)),
        };
        let cal = rec.calibration.unwrap_or_default();
        let domain = crate::wire::calibration::calibration_from_proto(&cal, "calibration.")
            .map_err(|source| RpcError::UnusableCalibration { id: cal.id.clone(), source })?;
        Ok((cal.id, domain))
    }

    /// Runs `f` inside the compute pool (so its parallel stages use the pool's threads).
    pub fn compute_pool_install<T: Send>(&self, f: impl FnOnce() -> T + Send) -> T {
        self.compute.install(f)
    }

    /// Cache key of a workpiece's model: its id and version (creation time) and the
    /// parameters the model depends on.
    pub fn model_key(meta: &proto::Workpiece, params: &RegistrationParams) -> String {
        let created = meta.created.as_ref().map_or((0, 0), |t| (t.seconds, t.nanos));
        format!(
            "{}|{:?}|{:?}|{:?}|{:?}|{:?}|{:?}",
            meta.id,
            created,
            params.voxel_mm,
            params.normal_radius_mm,
            params.feature_radius_mm,
            params.icp_max_distance_mm,
            params.sample_viewpoint
        )
    }

    /// The cached model of a stored workpiece for `params`, building (and caching) it when
    /// absent. Runs on the compute pool.
    pub fn workpiece_model(
        &self,
        w: &StoredWorkpiece<proto::Workpiece>,
        params: &RegistrationParams,
    ) -> Result<Arc<SampleModel>, RpcError> {
        let key = Self::model_key(&w.meta, params);
        if let Some(m) = self.cache.get(&key) {
            self.metrics.cache_hits.inc();
            return Ok(m);
        }
        self.metrics.cache_misses.inc();
        let t = std::time::Instant::now();
        let sample = self.workpieces.load_sample(w).map_err(RpcError::store("workpiece"))?;
        let model = Arc::new(Self::sample_model(&sample, params)?);
        self.metrics.stage_ms("sample_model", t.elapsed().as_secs_f64() * 1e3);
        self.cache.insert(&key, &w.meta.id, Arc::clone(&model));
        self.metrics.cache_bytes.set(self.cache.usage().0 as i64);
        Ok(model)
    }
}

/// Rebuilds the sample models of the stored workpieces in the background after a start, so
/// the first Detect of each pays only for its scan.
pub(crate) fn warm_models(state: &Arc<State>) {
    let list = state.workpieces.list();
    if list.is_empty() {
        return;
    }
    let st = Arc::clone(state);
    std::thread::spawn(move || {
        for meta in list {
            let Ok(w) = st.workpieces.get(&meta.id) else { continue };
            let params = meta
                .params
                .as_ref()
                .map(|p| crate::wire::detect_params(p, "params."))
                .transpose()
                .ok()
                .flatten()
                .unwrap_or_default();
            let r = st.compute_pool_install(|| st.workpiece_model(&w, &params.registration));
            if let Err(e) = r {
                tracing::warn!(workpiece = %meta.id, error = %e, "could not rebuild the sample model");
            }
        }
    });
}
