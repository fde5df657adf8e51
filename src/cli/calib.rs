//! `grindvis calibrate | transform | fit-sphere`: the calibration jobs on files, speaking the
//! proto3 JSON mapping of the wire messages.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use anyhow::Context;

use grindvis_core::calibration::sphere::{fit_sphere, SphereFitParams};
use grindvis_core::calibration::{calibrate, transform_points};
use grindvis_core::robot::RobotModel;
use grindvis_service::proto;
use grindvis_service::rpc::sphere_observations;
use grindvis_service::wire::calibration as wc;
use grindvis_service::wire::FieldError;

/// The robot model from `--robot`, or the embedded example.
pub fn robot(path: Option<&Path>) -> anyhow::Result<RobotModel> {
    match path {
        Some(p) => grindvis_io::load_robot_model(p).map_err(Into::into),
        None => Ok(RobotModel::example()),
    }
}

/// Reads a proto3-JSON message from a file, naming the file and the message on error.
pub fn read_json<T: serde::de::DeserializeOwned>(path: &Path, what: &str) -> anyhow::Result<T> {
    let text = std::fs::read_to_string(path).with_context(|| format!("reading {what} {}", path.display()))?;
    serde_json::from_str(&text).with_context(|| format!("{} is not {what} JSON (proto3 JSON mapping)", path.display()))
}

/// Writes a message as pretty JSON to `output` or stdout.
pub fn write_json<T: serde::Serialize>(value: &T, output: Option<&Path>) -> anyhow::Result<()> {
    let json = serde_json::to_string_pretty(value)?;
    match output {
        Some(p) => std::fs::write(p, json + "\n").with_context(|| format!("writing {}", p.display())),
        None => {
            crate::cli::output::line(&json);
            Ok(())
        }
    }
}

/// `grindvis calibrate` arguments.
#[derive(clap::Args)]
pub struct CalibrateArgs {
    /// Robot model (TOML); the embedded example when omitted.
    #[arg(long)]
    robot: Option<PathBuf>,
    /// CalibrateRequest JSON (sphere cloud paths are relative to its directory).
    #[arg(long)]
    request: PathBuf,
    /// Write the CalibrateResponse here instead of stdout.
    #[arg(long)]
    output: Option<PathBuf>,
}

/// `grindvis transform` arguments.
#[derive(clap::Args)]
pub struct TransformArgs {
    /// Robot model (TOML); the embedded example when omitted.
    #[arg(long)]
    robot: Option<PathBuf>,
    /// Calibration JSON (a Calibration, or the CalibrateResponse that holds one).
    #[arg(long)]
    calibration: PathBuf,
    /// TransformRequest JSON.
    #[arg(long)]
    request: PathBuf,
    /// Write the TransformResponse here instead of stdout.
    #[arg(long)]
    output: Option<PathBuf>,
}

/// `grindvis fit-sphere` arguments.
#[derive(clap::Args)]
pub struct FitSphereArgs {
    /// The cloud holding the sphere cap.
    #[arg(long)]
    cloud: PathBuf,
    /// Known sphere radius in mm (fitted when omitted).
    #[arg(long)]
    radius: Option<f64>,
    /// Seed of the RANSAC stage.
    #[arg(long, default_value_t = 0)]
    seed: u64,
}

/// `grindvis calibrate`: a `CalibrateRequest` file → a `CalibrateResponse`. Sphere cloud
/// `path`s are read relative to the request file's directory.
pub fn calibrate_cmd(args: CalibrateArgs) -> anyhow::Result<ExitCode> {
    let CalibrateArgs { robot: robot_path, request, output } = args;
    let (robot_path, request, output) = (robot_path.as_deref(), request.as_path(), output.as_deref());
    let model = robot(robot_path)?;
    let req: proto::CalibrateRequest = read_json(request, "CalibrateRequest")?;
    let base = request.parent().map(Path::to_path_buf).unwrap_or_default();
    let load = move |p: &str, name: &str| -> Result<grindvis_core::cloud::PointCloud, FieldError> {
        let full: PathBuf = base.join(p);
        grindvis_io::read_file(&full)
            .map(|l| l.cloud)
            .map_err(|e| FieldError { field: name.to_string(), reason: format!("{}: {e}", full.display()) })
    };
    let (obs, fits) = sphere_observations(&req, |c, field| wc::cloud(c, field, &load)).context("request")?;
    let opts = wc::calibrate_options(&req).context("request")?;
    let report = calibrate(&model, &obs, &opts)?;
    let mut resp = wc::calibrate_response(&report, fits);
    if let Some(c) = resp.calibration.as_mut() {
        let ts = grindvis_service::wire::now();
        c.id = format!("cal-{}", ts.seconds);
        c.created = Some(ts);
        c.note = req.note.clone();
    }
    write_json(&resp, output)?;
    eprintln!(
        "grindvis: calibrated from {} observations: coarse mean {:.3} mm, fit mean {:.4} mm (max {:.4}), rank {} of {}",
        obs.len(),
        report.coarse.mean_mm,
        report.fit.mean_mm,
        report.fit.max_mm,
        report.identifiability.rank,
        report.identifiability.parameters
    );
    Ok(ExitCode::SUCCESS)
}

/// `grindvis transform`: a `TransformRequest` through a `Calibration` (or a whole
/// `CalibrateResponse`) → a `TransformResponse`.
pub fn transform_cmd(args: TransformArgs) -> anyhow::Result<ExitCode> {
    let TransformArgs { robot: robot_path, calibration, request, output } = args;
    let (robot_path, calibration, request, output) =
        (robot_path.as_deref(), calibration.as_path(), request.as_path(), output.as_deref());
    let model = robot(robot_path)?;
    let text = std::fs::read_to_string(calibration).with_context(|| format!("reading {}", calibration.display()))?;
    let cal: proto::Calibration = match serde_json::from_str::<proto::Calibration>(&text) {
        Ok(c) if !c.scanner_to_mount.is_empty() => c,
        _ => serde_json::from_str::<proto::CalibrateResponse>(&text)
            .ok()
            .and_then(|r| r.calibration)
            .with_context(|| format!("{} is neither Calibration nor CalibrateResponse JSON", calibration.display()))?,
    };
    let cal_domain = wc::calibration_from_proto(&cal, "calibration.")?;
    let req: proto::TransformRequest = read_json(request, "TransformRequest")?;
    let input = wc::transform_inputs(&req)?;
    let (p, n, t) = transform_points(&model, &cal_domain, &input.joints_deg, &input.points, &input.normals)?;
    write_json(&wc::transform_response(&p, &n, &t, &cal.id), output)?;
    Ok(ExitCode::SUCCESS)
}

/// `grindvis fit-sphere`: the target sphere in a cloud file, as `SphereFitResult` JSON.
pub fn fit_sphere_cmd(args: FitSphereArgs) -> anyhow::Result<ExitCode> {
    let FitSphereArgs { cloud, radius, seed } = args;
    let cloud = cloud.as_path();
    let loaded = grindvis_io::read_file(cloud).with_context(|| format!("reading {}", cloud.display()))?;
    let params = SphereFitParams { radius_mm: radius, seed, ..SphereFitParams::default() };
    let fit = fit_sphere(&loaded.cloud.points, &params)?;
    write_json(&wc::sphere_fit_result(0, &fit), None)?;
    Ok(ExitCode::SUCCESS)
}
