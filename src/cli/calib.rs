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
    /// Suggest this many poses to add (overrides the request's `suggestPoses`; default 6).
    #[arg(long)]
    suggest: Option<u32>,
}

/// Poses `grindvis calibrate` suggests when neither the flag nor the request says.
const DEFAULT_SUGGESTED: u32 = 6;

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
    let CalibrateArgs { robot: robot_path, request, output, suggest } = args;
    let (robot_path, request, output) = (robot_path.as_deref(), request.as_path(), output.as_deref());
    let model = robot(robot_path)?;
    let mut req: proto::CalibrateRequest = read_json(request, "CalibrateRequest")?;
    req.suggest_poses = match suggest {
        Some(n) => n,
        None if req.suggest_poses == 0 => DEFAULT_SUGGESTED,
        None => req.suggest_poses,
    };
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
    eprint!("{}", summary(&report, obs.len()));
    Ok(ExitCode::SUCCESS)
}

/// What `grindvis calibrate` tells the operator on stderr: the fit, what was dropped, the
/// predicted error, the weak directions, the warnings and the poses to add.
fn summary(r: &grindvis_core::calibration::CalibrationReport, observations: usize) -> String {
    use std::fmt::Write;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "grindvis: calibrated from {} of {observations} observations: coarse mean {:.3} mm, fit mean {:.4} mm \
         (max {:.4}), rank {} of {}",
        observations - r.dropped.len(),
        r.coarse.mean_mm,
        r.fit.mean_mm,
        r.fit.max_mm,
        r.identifiability.rank,
        r.identifiability.parameters
    );
    for d in &r.dropped {
        let _ = writeln!(
            s,
            "  dropped observation {} ({}): {:.3} mm off, {:.0} robust sigmas",
            d.index, d.label, d.residual_mm, d.sigmas
        );
    }
    if let Some(cv) = &r.cross_validation {
        let _ = writeln!(s, "  leave-one-position-out: mean {:.4} mm, max {:.4} mm", cv.mean_mm, cv.max_mm);
    }
    if let Some(p) = &r.predicted {
        let _ = writeln!(
            s,
            "  predicted over the working volume: mean {:.4} mm, max {:.4} mm (the noise alone: {:.4} / {:.4})",
            p.mean_mm, p.max_mm, p.floor_mean_mm, p.floor_max_mm
        );
    }
    for w in &r.weak_directions {
        let _ = writeln!(
            s,
            "  weak direction: {} (singular value {:.1e} of the largest), up to {:.4} mm",
            w.description, w.ratio, w.effect_mm
        );
    }
    for w in &r.warnings {
        let _ = writeln!(s, "  warning: {w}");
    }
    if !r.suggested_poses.is_empty() {
        let _ = writeln!(s, "  poses to add (joints °; sphere at, base mm; predicted max after):");
        for (i, p) in r.suggested_poses.iter().enumerate() {
            let joints: Vec<String> = p.joints_deg.iter().map(|q| format!("{q:.1}")).collect();
            let _ = writeln!(
                s,
                "    {}. joints [{}]  sphere ({:.0}, {:.0}, {:.0})  → {:.4} mm",
                i + 1,
                joints.join(", "),
                p.sphere_base.x,
                p.sphere_base.y,
                p.sphere_base.z,
                p.predicted_max_mm
            );
        }
    }
    s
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
