//! `grindvis register`: the registration alone, on two files, printed as JSON.

use std::path::PathBuf;
use std::process::ExitCode;

use grindvis_core::math::iso_to_row_major;
use grindvis_core::registration::{register, CoarseMethod, IcpMethod, RegistrationParams};

/// `grindvis register` arguments.
#[derive(clap::Args)]
pub struct RegisterArgs {
    /// Sample (qualified part): a cloud (PLY, PCD, XYZ) or a CAD mesh (STL, OBJ, PLY with
    /// faces), in mm unless `--sample-scale` says otherwise.
    #[arg(long)]
    sample: PathBuf,
    /// Multiplies the sample's coordinates into mm (1000 for metres, 25.4 for inches).
    #[arg(long, default_value_t = 1.0)]
    sample_scale: f64,
    /// Scan cloud (scanner frame): PLY, PCD, E57 (metres, read as mm) or XYZ, in mm.
    #[arg(long)]
    scan: PathBuf,
    /// The scan of an E57 file that holds several: its index or name.
    #[arg(long)]
    e57_scan: Option<String>,
    /// Use the paper's SAC-IA instead of the default RANSAC.
    #[arg(long)]
    sac_ia: bool,
    /// Use the paper's point-to-point ICP instead of point-to-plane.
    #[arg(long)]
    point_to_point: bool,
    /// Seed of the random stages.
    #[arg(long, default_value_t = 42)]
    seed: u64,
    /// Feature voxel (mm); derived from the data when omitted.
    #[arg(long)]
    voxel_mm: Option<f64>,
}

/// Registers the sample to the scan; exit 3 when the gate refuses the pose.
pub fn run(args: RegisterArgs) -> anyhow::Result<ExitCode> {
    let RegisterArgs { sample, sample_scale, scan, e57_scan, sac_ia, point_to_point, seed, voxel_mm } = args;
    let sample = crate::cli::sample::read(&sample, sample_scale)?;
    let (scan, _) = crate::cli::sample::read_scan(&scan, e57_scan.as_deref())?;
    let params = RegistrationParams {
        coarse: if sac_ia { CoarseMethod::SacIa } else { CoarseMethod::Ransac },
        icp: if point_to_point { IcpMethod::PointToPoint } else { IcpMethod::PointToPlane },
        seed,
        voxel_mm,
        ..RegistrationParams::default()
    };
    let model = grindvis_service::State::sample_model(&sample, &params)?;
    let reg = register(&model, &scan, &params)?;
    let verdict = params.gate.check(&reg.quality);
    let out = serde_json::json!({
        "sampleToScan": iso_to_row_major(&reg.scan_from_sample),
        "fitness": reg.quality.fitness,
        "inlierRmseMm": reg.quality.inlier_rmse_mm,
        "iterations": reg.iterations,
        "converged": reg.converged,
        "coarseFitness": reg.coarse.fitness,
        "voxelMm": reg.scales.voxel_mm,
        "scanSpacingMm": reg.scan_spacing_mm,
        "timingsMs": {
            "downsample": reg.timings.downsample_ms, "normals": reg.timings.normals_ms,
            "features": reg.timings.features_ms, "coarse": reg.timings.coarse_ms,
            "icp": reg.timings.icp_ms, "total": reg.timings.total_ms,
        },
        "reliable": verdict.is_ok(),
    });
    crate::cli::output::line(&serde_json::to_string_pretty(&out)?);
    if let Err(why) = verdict {
        eprintln!("grindvis: {why}");
        return Ok(ExitCode::from(3));
    }
    Ok(ExitCode::SUCCESS)
}
