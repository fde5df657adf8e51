//! Service configuration: embedded defaults, then a TOML file (`--config`), then
//! `GRINDVIS_*` environment variables, then flags — each later source overriding the earlier.
//! [`ServiceConfig::validate`] names the setting that is wrong.

use std::net::SocketAddr;
use std::path::{Path, PathBuf};

use serde::Deserialize;

/// Log line format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LogFormat {
    /// Human-readable lines.
    #[default]
    Plain,
    /// One JSON object per line.
    Json,
}

/// Everything `grindvis serve` can be told. Field names are the TOML keys; the environment
/// variable is `GRINDVIS_` + the key in upper case; the flag is `--` + the key with dashes.
#[derive(Debug, Clone, PartialEq, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ServiceConfig {
    /// gRPC listen address (default `127.0.0.1:50051`).
    pub listen: SocketAddr,
    /// Data directory: workpieces, calibrations (default `./grindvis-data`).
    pub data_dir: PathBuf,
    /// Where `path` cloud sources resolve (default `<data_dir>/scans`); nothing outside it
    /// is ever read.
    pub scan_dir: Option<PathBuf>,
    /// Robot model file (default: the embedded example model).
    pub robot: Option<PathBuf>,
    /// HTTP address of `/metrics` and the commissioning page (`/`, see [`crate::page`]);
    /// empty string disables both.
    pub metrics_listen: Option<String>,
    /// Detects the commissioning page keeps in memory, newest first (each about 3 MB at
    /// most: its clouds are decimated); 0 keeps none.
    pub page_history: usize,
    /// Log format.
    pub log_format: LogFormat,
    /// Heavy jobs (Detect, PutWorkpiece, Calibrate) run at once; each uses the whole
    /// compute pool.
    pub compute_concurrency: usize,
    /// Heavy jobs that may wait for a slot; beyond that a request gets `RESOURCE_EXHAUSTED`.
    pub queue_length: usize,
    /// Threads of the compute pool (0: one per core).
    pub compute_threads: usize,
    /// Largest gRPC message accepted, MiB.
    pub max_message_mb: usize,
    /// Largest cloud accepted, points.
    pub max_points: usize,
    /// Largest mesh sample accepted, triangles.
    pub max_triangles: usize,
    /// Organized captures: a point whose two neighbours along a row or a column both lie
    /// within this angle (degrees) of its viewing ray is a mixed pixel and is dropped; 0 off.
    pub mixed_pixel_angle_deg: f64,
    /// Points whose confidence (intensity or SNR, 0–1) is below this are dropped; 0 off.
    pub min_confidence: f64,
    /// Memory budget of the sample-model cache, MiB.
    pub model_cache_mb: usize,
    /// Server certificate chain (PEM); with `tls_key`, serves TLS.
    pub tls_cert: Option<PathBuf>,
    /// Server private key (PEM).
    pub tls_key: Option<PathBuf>,
    /// CA (PEM) client certificates must chain to: enables mutual TLS.
    pub tls_client_ca: Option<PathBuf>,
    /// Bearer tokens with roles (TOML, see [`crate::auth`]); none: no authentication.
    pub tokens_file: Option<PathBuf>,
}

impl Default for ServiceConfig {
    fn default() -> Self {
        Self {
            listen: SocketAddr::from(([127, 0, 0, 1], 50051)),
            data_dir: PathBuf::from("./grindvis-data"),
            scan_dir: None,
            robot: None,
            metrics_listen: Some("127.0.0.1:9464".into()),
            page_history: 10,
            log_format: LogFormat::Plain,
            compute_concurrency: 1,
            queue_length: 8,
            compute_threads: 0,
            max_message_mb: 256,
            max_points: 10_000_000,
            max_triangles: 2_000_000,
            mixed_pixel_angle_deg: 15.0,
            min_confidence: 0.0,
            model_cache_mb: 1024,
            tls_cert: None,
            tls_key: None,
            tls_client_ca: None,
            tokens_file: None,
        }
    }
}

/// A setting that cannot be used.
#[derive(Debug, thiserror::Error)]
#[error("setting `{setting}` (GRINDVIS_{env}, --{flag}): {reason}")]
pub struct ConfigError {
    /// TOML key.
    pub setting: String,
    /// Environment variable suffix.
    pub env: String,
    /// Flag name.
    pub flag: String,
    /// What is wrong.
    pub reason: String,
}

fn bad(setting: &str, reason: impl Into<String>) -> ConfigError {
    ConfigError {
        setting: setting.to_string(),
        env: setting.to_uppercase(),
        flag: setting.replace('_', "-"),
        reason: reason.into(),
    }
}

impl ServiceConfig {
    /// Reads a TOML config file (unknown keys refused).
    pub fn from_file(path: &Path) -> Result<Self, ConfigError> {
        let text =
            std::fs::read_to_string(path).map_err(|e| bad("config", format!("cannot read {}: {e}", path.display())))?;
        toml::from_str(&text).map_err(|e| bad("config", format!("{}: {e}", path.display())))
    }

    /// The scan directory in effect.
    pub fn scan_dir(&self) -> PathBuf {
        self.scan_dir.clone().unwrap_or_else(|| self.data_dir.join("scans"))
    }

    /// Whether the gRPC port serves TLS.
    pub fn tls(&self) -> bool {
        self.tls_cert.is_some()
    }

    /// The metrics address in effect (`None`: disabled).
    pub fn metrics_addr(&self) -> Result<Option<SocketAddr>, ConfigError> {
        match self.metrics_listen.as_deref().map(str::trim) {
            None | Some("") => Ok(None),
            Some(s) => s.parse().map(Some).map_err(|_| bad("metrics_listen", format!("`{s}` is not HOST:PORT"))),
        }
    }

    /// Checks every setting; the first bad one is named.
    pub fn validate(&self) -> Result<(), ConfigError> {
        if self.compute_concurrency == 0 {
            return Err(bad("compute_concurrency", "must be at least 1"));
        }
        if self.max_message_mb == 0 || self.max_message_mb > 4096 {
            return Err(bad("max_message_mb", "must be between 1 and 4096"));
        }
        if self.max_points == 0 {
            return Err(bad("max_points", "must be at least 1"));
        }
        if !(self.mixed_pixel_angle_deg.is_finite() && (0.0..45.0).contains(&self.mixed_pixel_angle_deg)) {
            return Err(bad("mixed_pixel_angle_deg", "must be in [0, 45) degrees (0 turns the filter off)"));
        }
        if !(self.min_confidence.is_finite() && (0.0..1.0).contains(&self.min_confidence)) {
            return Err(bad("min_confidence", "must be in [0, 1) (0 turns the threshold off)"));
        }
        if self.max_triangles == 0 {
            return Err(bad("max_triangles", "must be at least 1"));
        }
        if self.page_history > 1000 {
            return Err(bad("page_history", "must be at most 1000 (each kept Detect holds up to ~3 MB)"));
        }
        if self.compute_threads > 1024 {
            return Err(bad("compute_threads", "must be at most 1024"));
        }
        self.metrics_addr()?;
        if let Some(r) = &self.robot {
            if !r.is_file() {
                return Err(bad("robot", format!("{} is not a file", r.display())));
            }
        }
        match (&self.tls_cert, &self.tls_key) {
            (Some(_), None) => return Err(bad("tls_key", "is needed with tls_cert")),
            (None, Some(_)) => return Err(bad("tls_cert", "is needed with tls_key")),
            _ => {}
        }
        if self.tls_client_ca.is_some() && self.tls_cert.is_none() {
            return Err(bad("tls_client_ca", "mutual TLS needs tls_cert and tls_key too"));
        }
        for (name, p) in [
            ("tls_cert", &self.tls_cert),
            ("tls_key", &self.tls_key),
            ("tls_client_ca", &self.tls_client_ca),
            ("tokens_file", &self.tokens_file),
        ] {
            if let Some(p) = p {
                if !p.is_file() {
                    return Err(bad(name, format!("{} is not a readable file", p.display())));
                }
            }
        }
        if self.data_dir.as_os_str().is_empty() {
            return Err(bad("data_dir", "must not be empty"));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_shipped_example_config_is_the_defaults() {
        let p = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../deploy/grindvis.toml");
        assert_eq!(ServiceConfig::from_file(&p).unwrap(), ServiceConfig::default());
    }

    #[test]
    fn file_settings_and_errors_name_the_setting() {
        let dir = std::env::temp_dir().join(format!("grindvis-config-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let p = dir.join("c.toml");
        std::fs::write(&p, "listen = \"0.0.0.0:6000\"\nqueue_length = 2\nlog_format = \"json\"\n").unwrap();
        let c = ServiceConfig::from_file(&p).unwrap();
        assert_eq!(c.listen.port(), 6000);
        assert_eq!(c.queue_length, 2);
        assert_eq!(c.log_format, LogFormat::Json);
        assert_eq!(c.data_dir, PathBuf::from("./grindvis-data"));
        std::fs::write(&p, "queue_lenght = 2\n").unwrap();
        let e = ServiceConfig::from_file(&p).unwrap_err().to_string();
        assert!(e.contains("queue_lenght"), "{e}");
        let e = ServiceConfig { compute_concurrency: 0, ..ServiceConfig::default() }.validate().unwrap_err();
        assert!(
            e.to_string().contains("GRINDVIS_COMPUTE_CONCURRENCY") && e.to_string().contains("--compute-concurrency")
        );
        let e =
            ServiceConfig { metrics_listen: Some("nope".into()), ..ServiceConfig::default() }.validate().unwrap_err();
        assert!(e.to_string().contains("metrics_listen"));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
