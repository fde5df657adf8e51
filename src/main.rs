//! `grindvis` command line: offline jobs on files (the service comes in a later issue).

use std::path::PathBuf;
use std::process::ExitCode;

use anyhow::Context;
use clap::{Parser, Subcommand};

use grindvis::io::read_file;
use grindvis::math::iso_to_row_major;
use grindvis::registration::{register, CoarseMethod, IcpMethod, RegistrationParams, SampleModel};

#[derive(Parser)]
#[command(name = "grindvis", version, about = "3D vision for a robotic grinding cell")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run Detect on a built-in synthetic workpiece (no files needed) and print the targets.
    Demo {
        /// Scene seed.
        #[arg(long, default_value_t = 7)]
        seed: u64,
    },
    /// Register a sample cloud to a scan and print the registration as JSON.
    Register {
        /// Sample (qualified part) cloud: PLY, PCD or XYZ, in mm.
        #[arg(long)]
        sample: PathBuf,
        /// Scan cloud (scanner frame): PLY, PCD or XYZ, in mm.
        #[arg(long)]
        scan: PathBuf,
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
    },
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    match run(cli) {
        Ok(code) => code,
        Err(e) => {
            eprintln!("grindvis: {e:#}");
            ExitCode::from(2)
        }
    }
}

fn run(cli: Cli) -> anyhow::Result<ExitCode> {
    match cli.command {
        Command::Demo { seed } => demo(seed),
        Command::Register { sample, scan, sac_ia, point_to_point, seed, voxel_mm } => {
            let sample = read_file(&sample).with_context(|| format!("reading sample {}", sample.display()))?;
            let scan = read_file(&scan).with_context(|| format!("reading scan {}", scan.display()))?;
            let params = RegistrationParams {
                coarse: if sac_ia { CoarseMethod::SacIa } else { CoarseMethod::Ransac },
                icp: if point_to_point { IcpMethod::PointToPoint } else { IcpMethod::PointToPlane },
                seed,
                voxel_mm,
                ..RegistrationParams::default()
            };
            let model = SampleModel::build(&sample.cloud, &params)?;
            let reg = register(&model, &scan.cloud, &params)?;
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
            println!("{}", serde_json::to_string_pretty(&out)?);
            if let Err(why) = verdict {
                eprintln!("grindvis: {why}");
                return Ok(ExitCode::from(3));
            }
            Ok(ExitCode::SUCCESS)
        }
    }
}

fn demo(seed: u64) -> anyhow::Result<ExitCode> {
    use grindvis::inspect::{detect, DetectParams};
    use grindvis::synth::{builtin_part, generate, SceneParams};
    let scene = generate(&builtin_part(), &SceneParams::with_seed(seed));
    println!(
        "built-in part: sample {} points (with normals), scan {} points, {} ridge(s), true rotation {:.1} deg",
        scene.sample.len(),
        scene.scan.len(),
        scene.ridges.len(),
        scene.scan_from_sample.rotation.angle().to_degrees()
    );
    let params = DetectParams::default();
    let model = SampleModel::build(&scene.sample, &params.registration)?;
    let result = detect(&model, &scene.scan, &params)?;
    let reg = &result.registration;
    let err = grindvis::math::rms_between(&scene.sample.points, &reg.scan_from_sample, &scene.scan_from_sample);
    println!(
        "registration: fitness {:.3}, inlier RMSE {:.4} mm, pose error vs truth {err:.4} mm, {:.0} ms (coarse {:.0} ms, ICP {:.0} ms, {} ICP iterations)",
        reg.quality.fitness, reg.quality.inlier_rmse_mm, reg.timings.total_ms, reg.timings.coarse_ms, reg.timings.icp_ms, reg.iterations
    );
    println!(
        "difference: {} extra-material points (threshold {:.3} mm), {} targets, detect {:.0} ms",
        result.difference_points,
        result.scales.difference_threshold_mm,
        result.targets.len(),
        result.timings.total_ms
    );
    for (t, target) in result.targets.iter().enumerate() {
        println!(
            "target {t}: {} points, length {:.1} mm, max excess {:.2} mm",
            target.points, target.length_mm, target.max_excess_mm
        );
        println!("  {:>3} {:>28} {:>24} {:>8} {:>10}", "#", "position (mm)", "normal", "excess", "to crest");
        for (k, p) in target.path.iter().enumerate() {
            let to_crest = scene
                .ridges
                .iter()
                .flat_map(|r| r.crest.iter())
                .map(|c| (nalgebra::Vector3::from(*c) - p.position).norm())
                .fold(f64::INFINITY, f64::min);
            println!(
                "  {k:>3} {:>8.2} {:>8.2} {:>9.2}  {:>7.3} {:>7.3} {:>7.3} {:>8.3} {:>9.3}",
                p.position.x, p.position.y, p.position.z, p.normal.x, p.normal.y, p.normal.z, p.excess_mm, to_crest
            );
        }
    }
    for r in &scene.ridges {
        println!("truth: ridge {:.1} mm long, {:.2} mm high, {:.1} mm wide", r.length_mm, r.height_mm, r.width_mm);
    }
    Ok(ExitCode::SUCCESS)
}
