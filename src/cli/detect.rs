//! `grindvis detect`: the Detect job on files, printed as the proto3 JSON `DetectResponse`,
//! with an optional PNG report and coloured PLY exports.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::time::Instant;

use anyhow::Context;
use grindvis_service::page;

/// `grindvis detect` arguments.
#[derive(clap::Args)]
pub struct DetectArgs {
    /// Sample (qualified part): a cloud (PLY, PCD, XYZ; normals used when present) or a CAD
    /// mesh (STL, OBJ, PLY with faces), in mm unless `--sample-scale` says otherwise.
    #[arg(long)]
    sample: PathBuf,
    /// Multiplies the sample's coordinates into mm (1000 for metres, 25.4 for inches).
    #[arg(long, default_value_t = 1.0)]
    sample_scale: f64,
    /// Scan cloud in the scanner frame: PLY, PCD, E57 (metres, read as mm) or XYZ, in mm.
    #[arg(long)]
    scan: PathBuf,
    /// The scan of an E57 file that holds several: its index or name.
    #[arg(long)]
    e57_scan: Option<String>,
    /// DetectParams as proto3 JSON (lowerCamelCase; zero fields are derived).
    #[arg(long)]
    params: Option<PathBuf>,
    /// Write the DetectResponse JSON here instead of stdout.
    #[arg(long)]
    output: Option<PathBuf>,
    /// Draw a PNG report (three orthographic views).
    #[arg(long)]
    report: Option<PathBuf>,
    /// Write coloured PLYs (registered sample, difference cloud, deviation map, path), their
    /// E57 copies and `view.html` (the commissioning page's 3D view, self-contained) into this
    /// directory; for a refused Detect, `view.html` alone, with the refused pose.
    #[arg(long)]
    export_dir: Option<PathBuf>,
}

/// Runs Detect on the files; exit 3 when the registration is not trustworthy.
pub fn run(a: DetectArgs) -> anyhow::Result<ExitCode> {
    detect_files(
        (&a.sample, a.sample_scale),
        (&a.scan, a.e57_scan.as_deref()),
        a.params.as_deref(),
        a.output.as_deref(),
        a.report.as_deref(),
        a.export_dir.as_deref(),
    )
}

/// Stage progress on stderr, only when a person is watching.
struct Progress {
    on: bool,
    start: Instant,
}

impl Progress {
    fn new() -> Self {
        Self { on: std::io::stderr().is_terminal(), start: Instant::now() }
    }

    fn stage(&self, what: &str) {
        if self.on {
            eprintln!("[{:>8.1} ms] {what}", self.start.elapsed().as_secs_f64() * 1e3);
        }
    }
}

fn detect_files(
    (sample_path, sample_scale): (&Path, f64),
    (scan_path, e57_scan): (&Path, Option<&str>),
    params_path: Option<&Path>,
    output: Option<&Path>,
    report: Option<&Path>,
    export_dir: Option<&Path>,
) -> anyhow::Result<ExitCode> {
    use grindvis_core::inspect::{detect, DetectError};
    let progress = Progress::new();
    let t_load = Instant::now();
    let params = match params_path {
        Some(p) => {
            let text = std::fs::read_to_string(p).with_context(|| format!("reading params {}", p.display()))?;
            let wire: grindvis_service::proto::DetectParams = serde_json::from_str(&text)
                .with_context(|| format!("params {} is not DetectParams JSON", p.display()))?;
            grindvis_service::wire::detect_params(&wire, "params.")
                .with_context(|| format!("params {}", p.display()))?
        }
        None => grindvis_core::inspect::DetectParams::default(),
    };
    let sample = crate::cli::sample::read(sample_path, sample_scale)?;
    progress.stage(&crate::cli::sample::describe(&sample));
    let (scan, what) = crate::cli::sample::read_scan(scan_path, e57_scan)?;
    progress.stage(&what);
    let load_ms = t_load.elapsed().as_secs_f64() * 1e3;
    let model = grindvis_service::State::sample_model(&sample, &params.registration).context("sample")?;
    progress.stage(&format!(
        "sample model: voxel {:.3} mm, {} feature points",
        model.scales.voxel_mm,
        model.feature_level.cloud.len()
    ));
    let result = match detect(&model, &scan, &params) {
        Ok(r) => r,
        Err(DetectError::Unreliable { failure, registration }) => {
            eprintln!("grindvis: {failure}");
            if let Some(dir) = export_dir {
                // The refused hypothesis and the rival, to see why.
                let summary = page::view::refused(
                    &registration,
                    &params,
                    tonic::Code::FailedPrecondition,
                    failure.to_string(),
                    scan.len(),
                );
                let layers = page::Layers::new(&model, &scan, &registration, None);
                write_page(dir, &page::DetectView::new(summary, layers, Vec::new()))?;
                progress.stage(&format!("exported the refused pose to {}", dir.join("view.html").display()));
            }
            return Ok(ExitCode::from(3));
        }
        Err(e) => return Err(e.into()),
    };
    let t = &result.registration.timings;
    progress.stage(&format!(
        "registered: fitness {:.3}, rmse {:.4} mm (normals {:.0} ms, FPFH {:.0} ms, coarse {:.0} ms, ICP {:.0} ms)",
        result.registration.quality.fitness,
        result.registration.quality.inlier_rmse_mm,
        t.normals_ms,
        t.features_ms,
        t.coarse_ms,
        t.icp_ms
    ));
    progress.stage(&format!("{} difference points, {} targets", result.difference_points, result.targets.len()));
    let response = grindvis_service::wire::detect_response(&result, &params, load_ms);
    let json = serde_json::to_string_pretty(&response)?;
    match output {
        Some(p) => std::fs::write(p, json + "\n").with_context(|| format!("writing {}", p.display()))?,
        None => crate::cli::output::line(&json),
    }
    if let Some(p) = report {
        crate::cli::report::write_report(p, &scan, &result)?;
        progress.stage(&format!("report {}", p.display()));
    }
    if let Some(dir) = export_dir {
        export(dir, &model, &scan, &result)?;
        let (summary, paths) = page::view::accepted(&result, &params, &response, scan.len());
        let layers = page::Layers::new(&model, &scan, &result.registration, Some(&result.height_mm));
        write_page(dir, &page::DetectView::new(summary, layers, paths))?;
        progress.stage(&format!("exported to {}", dir.display()));
    }
    Ok(ExitCode::SUCCESS)
}

/// The commissioning page's view of this Detect as one self-contained HTML file
/// (`view.html`): opens in a browser with no service and no network.
fn write_page(dir: &Path, view: &page::DetectView) -> anyhow::Result<()> {
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let path = dir.join("view.html");
    let html = page::offline_page(view)?;
    grindvis_io::atomic_write(&path, html.as_bytes()).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}

/// Coloured PLYs for CloudCompare / MeshLab: the registered sample (fine level, scan frame),
/// the difference cloud coloured by excess, and the path points with their normals.
fn export(
    dir: &Path,
    model: &grindvis_core::registration::SampleModel,
    scan: &grindvis_core::cloud::PointCloud,
    r: &grindvis_core::inspect::DetectResult,
) -> anyhow::Result<()> {
    use grindvis_core::cloud::PointCloud;
    std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    let write = |name: &str, cloud: &PointCloud, colors: &[[u8; 3]]| -> anyhow::Result<()> {
        let path = dir.join(name);
        let mut f = std::io::BufWriter::new(
            std::fs::File::create(&path).with_context(|| format!("creating {}", path.display()))?,
        );
        grindvis_io::write_ply(&mut f, cloud, Some(colors)).with_context(|| format!("writing {}", path.display()))?;
        Ok(())
    };
    let sample = model.fine.cloud.transformed(&r.registration.scan_from_sample);
    write("registered_sample.ply", &sample, &vec![[120, 140, 200]; sample.len()])?;
    let thr = r.scales.difference_threshold_mm as f32;
    let top = r.height_mm.iter().copied().fold(thr, f32::max);
    let idx: Vec<usize> = (0..scan.len()).filter(|&i| r.height_mm[i] > thr).collect();
    let diff = PointCloud::from_points(idx.iter().map(|&i| scan.points[i]).collect());
    let colors: Vec<[u8; 3]> = idx
        .iter()
        .map(|&i| {
            let t = ((r.height_mm[i] - thr) / (top - thr).max(1e-6)).clamp(0.0, 1.0);
            [(255.0 * t) as u8, (255.0 * (1.0 - (2.0 * t - 1.0).abs())) as u8, (255.0 * (1.0 - t)) as u8]
        })
        .collect();
    write("difference.ply", &diff, &colors)?;
    // The deviation map: every point on the part, coloured by its deviation against the
    // tolerance band (the difference threshold), as the report draws it.
    let on_part: Vec<usize> = (0..scan.len()).filter(|&i| r.height_mm[i].is_finite()).collect();
    let deviation = PointCloud::from_points(on_part.iter().map(|&i| scan.points[i]).collect());
    let colors: Vec<[u8; 3]> = on_part.iter().map(|&i| super::report::deviation_color(r.height_mm[i], thr)).collect();
    write("deviation.ply", &deviation, &colors)?;
    let path_pts: Vec<&grindvis_core::inspect::PathPoint> = r.targets.iter().flat_map(|t| t.path.iter()).collect();
    let path = PointCloud::with_normals(
        path_pts.iter().map(|p| [p.position.x as f32, p.position.y as f32, p.position.z as f32]).collect(),
        path_pts.iter().map(|p| [p.normal.x as f32, p.normal.y as f32, p.normal.z as f32]).collect(),
    );
    write("path.ply", &path, &vec![[255, 0, 0]; path.len()])?;
    // The same registered sample and deviation points as E57 (metres), for metrology software.
    for (name, cloud) in [("registered_sample.e57", &sample), ("deviation.e57", &deviation)] {
        let path = dir.join(name);
        grindvis_io::write_file(&path, cloud).with_context(|| format!("writing {}", path.display()))?;
    }
    Ok(())
}
