//! `grindvis demo`: the whole Detect job on a built-in synthetic workpiece, no files needed,
//! printed against the scene's ground truth, with a PNG report.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use grindvis_core::registration::SampleModel;

use crate::cli::output::line;

/// `grindvis demo` arguments.
#[derive(clap::Args)]
pub struct DemoArgs {
    /// Scene seed.
    #[arg(long, default_value_t = 7)]
    seed: u64,
    /// Where to write the PNG report.
    #[arg(long, default_value = "grindvis-demo.png")]
    report: PathBuf,
}

/// Runs the demo.
pub fn run(a: DemoArgs) -> anyhow::Result<ExitCode> {
    demo(a.seed, &a.report)
}

fn demo(seed: u64, report: &Path) -> anyhow::Result<ExitCode> {
    use grindvis_core::inspect::{detect, DetectParams};
    use grindvis_synth::{builtin_part, generate, SceneParams};
    let scene = generate(&builtin_part(), &SceneParams::with_seed(seed));
    line(&format!(
        "built-in part: sample {} points (with normals), scan {} points, {} ridge(s), true rotation {:.1} deg",
        scene.sample.len(),
        scene.scan.len(),
        scene.ridges.len(),
        scene.scan_from_sample.rotation.angle().to_degrees()
    ));
    let params = DetectParams::default();
    let model = SampleModel::build(&scene.sample, &params.registration)?;
    let result = detect(&model, &scene.scan, &params)?;
    let reg = &result.registration;
    let err = grindvis_core::math::rms_between(&scene.sample.points, &reg.scan_from_sample, &scene.scan_from_sample);
    line(&format!(
        "registration: fitness {:.3}, inlier RMSE {:.4} mm, pose error vs truth {err:.4} mm, {:.0} ms (coarse {:.0} ms, ICP {:.0} ms, {} ICP iterations)",
        reg.quality.fitness, reg.quality.inlier_rmse_mm, reg.timings.total_ms, reg.timings.coarse_ms, reg.timings.icp_ms, reg.iterations
    ));
    line(&format!(
        "difference: {} extra-material points (threshold {:.3} mm), {} targets, detect {:.0} ms",
        result.difference_points,
        result.scales.difference_threshold_mm,
        result.targets.len(),
        result.timings.total_ms
    ));
    for (t, target) in result.targets.iter().enumerate() {
        line(&format!(
            "target {t}: {} points, length {:.1} mm, width {:.1} mm, max excess {:.2} mm",
            target.points, target.length_mm, target.width_mm, target.max_excess_mm
        ));
        line(&format!("  {:>3} {:>28} {:>24} {:>8} {:>10}", "#", "position (mm)", "normal", "excess", "to crest"));
        for (k, p) in target.path.iter().enumerate() {
            let to_crest = scene
                .ridges
                .iter()
                .flat_map(|r| r.crest.iter())
                .map(|c| (nalgebra::Vector3::from(*c) - p.position).norm())
                .fold(f64::INFINITY, f64::min);
            line(&format!(
                "  {k:>3} {:>8.2} {:>8.2} {:>9.2}  {:>7.3} {:>7.3} {:>7.3} {:>8.3} {:>9.3}",
                p.position.x, p.position.y, p.position.z, p.normal.x, p.normal.y, p.normal.z, p.excess_mm, to_crest
            ));
        }
    }
    for r in &scene.ridges {
        line(&format!(
            "truth: ridge {:.1} mm long, {:.2} mm high, {:.1} mm wide",
            r.length_mm, r.height_mm, r.width_mm
        ));
    }
    crate::cli::report::write_report(report, &scene.scan, &result)?;
    line(&format!("report: {}", report.display()));
    Ok(ExitCode::SUCCESS)
}
