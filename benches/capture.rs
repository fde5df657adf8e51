//! Organized captures of a structured-light camera's size: load (E57 against binary PLY of
//! the same points) and Detect on a cached model, against a 1.5M-point scan of the same part,
//! with the peak RSS of each job measured in a fresh process.
//!
//! `cargo bench --bench capture` (add `-- --quick` for a 2M-point capture). The scene is the
//! built-in part seen by the realistic scanner (table and fixture in view) at a fine spacing,
//! z-buffered into a pinhole image (the pixels without a return are holes) that holds about
//! 8M points; the
//! 1.5M-point scan is the same view at 0.18 mm, as in `benches/pipeline.rs`. Files go to
//! `target/capture-bench/`. Each measurement runs as a child process (`--measure`), so its
//! peak RSS is the job's own.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use grindvis_core::cloud::organized::PixelGrid;
use grindvis_core::cloud::PointCloud;
use grindvis_core::inspect::{detect, DetectParams};
use grindvis_core::registration::SampleModel;
use grindvis_io::{read_file, write_e57, write_file};
use grindvis_synth::{builtin_part, generate, ScannerModel, SceneParams};

/// Pixels per side of the capture's image area. The synthetic view (part, table, fixture)
/// fills about half of its bounding image, so 3960² pixels hold about 8M returns — what a
/// 2816 × 2816 camera filled edge to edge delivers.
const SIDE: u32 = 3960;

/// The process's peak resident set (`VmHWM` of `/proc/self/status`), MB; 0 where there is
/// no procfs.
fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(0.0, |kb| kb / 1024.0)
}

/// The scan z-buffered into a pinhole image of about `side × side` pixels with the aspect of
/// its rays' span (the nearest point of each pixel kept, the empty pixels holes).
fn organize(scan: &PointCloud, side: u32) -> (PointCloud, PixelGrid) {
    let uv: Vec<(f32, f32)> = scan.points.iter().map(|p| (p[0] / p[2], p[1] / p[2])).collect();
    let (mut u0, mut u1, mut v0, mut v1) = (f32::MAX, f32::MIN, f32::MAX, f32::MIN);
    for &(u, v) in &uv {
        (u0, u1, v0, v1) = (u0.min(u), u1.max(u), v0.min(v), v1.max(v));
    }
    let pitch = ((u1 - u0) * (v1 - v0)).sqrt() / side as f32 * 1.0001;
    let (w, h) = (((u1 - u0) / pitch).ceil() as u32, ((v1 - v0) / pitch).ceil() as u32);
    let mut best = vec![u32::MAX; (w * h) as usize];
    for (i, &(u, v)) in uv.iter().enumerate() {
        let c = (((u - u0) / pitch) as u32).min(w - 1);
        let r = (((v - v0) / pitch) as u32).min(h - 1);
        let px = (r * w + c) as usize;
        if best[px] == u32::MAX || scan.points[best[px] as usize][2] > scan.points[i][2] {
            best[px] = i as u32;
        }
    }
    let (mut idx, mut pixel) = (Vec::new(), Vec::new());
    for (px, &i) in best.iter().enumerate() {
        if i != u32::MAX {
            idx.push(i as usize);
            pixel.push(px as u32);
        }
    }
    let cloud = PointCloud::from_points(idx.iter().map(|&i| scan.points[i]).collect());
    (cloud, PixelGrid::new(w, h, pixel).expect("grid"))
}

fn make(dir: &Path, quick: bool) {
    std::fs::create_dir_all(dir).expect("dir");
    let part = builtin_part();
    let scene = |seed: u64, spacing: f64, scanner: bool| {
        let scanner = scanner.then(ScannerModel::default);
        generate(&part, &SceneParams { seed, spacing_mm: spacing, table: true, scanner, ..SceneParams::default() })
    };
    let t = Instant::now();
    let sample = generate(&part, &SceneParams { seed: 11, spacing_mm: 0.4, ..SceneParams::default() }).sample;
    write_file(&dir.join("sample.ply"), &sample).expect("sample");
    let small = scene(12, 0.18, true).scan;
    write_file(&dir.join("scan-1.5M.ply"), &small).expect("1.5M");
    // About two raw points per pixel, so that most pixels of the view have a return.
    let big = scene(12, if quick { 0.1 } else { 0.056 }, true).scan;
    let (cloud, grid) = organize(&big, if quick { 1600 } else { SIDE });
    write_file(&dir.join("capture.ply"), &cloud).expect("ply");
    // The E57 writer reads back what it wrote to patch the header: open for both.
    let mut f = std::fs::OpenOptions::new()
        .read(true)
        .write(true)
        .create(true)
        .truncate(true)
        .open(dir.join("capture.e57"))
        .expect("e57");
    write_e57(&mut f, &cloud, Some(&grid), "capture").expect("e57");
    println!(
        "wrote {}: sample {} points, 1.5M scan {} points, capture {} × {} with {} points ({} raw) in {:.1} s",
        dir.display(),
        sample.len(),
        small.len(),
        grid.width,
        grid.height,
        cloud.len(),
        big.len(),
        t.elapsed().as_secs_f64()
    );
}

/// One job in this process: load `file`, then Detect on a model built beforehand.
fn measure(dir: &Path, file: &str) {
    rayon::ThreadPoolBuilder::new().num_threads(2).build_global().ok();
    let params = DetectParams::default();
    let sample = read_file(&dir.join("sample.ply")).expect("sample").cloud;
    let model = SampleModel::build(&sample, &params.registration).expect("model");
    drop(sample);
    let base_rss = peak_rss_mb();
    let mut loads = Vec::new();
    let mut cloud = PointCloud::default();
    for _ in 0..2 {
        let t = Instant::now();
        let l = read_file(&dir.join(file)).expect("load");
        let read_ms = t.elapsed().as_secs_f64() * 1e3;
        let mut c = l.cloud;
        let removed = grindvis_service::clean_capture(
            &mut c,
            l.grid,
            l.intensity.as_deref(),
            &grindvis_service::config::ServiceConfig::default(),
        );
        loads.push((t.elapsed().as_secs_f64() * 1e3, removed.mixed, read_ms));
        cloud = c;
    }
    let mut detects = Vec::new();
    let mut result = None;
    for _ in 0..2 {
        let t = Instant::now();
        let r = detect(&model, &cloud, &params);
        detects.push(t.elapsed().as_secs_f64() * 1e3);
        result = Some(r);
    }
    let load = loads.iter().map(|l| l.0).fold(f64::INFINITY, f64::min);
    let det = detects.iter().copied().fold(f64::INFINITY, f64::min);
    let outcome = match result {
        Some(Ok(r)) => format!("{} targets, fitness {:.3}", r.targets.len(), r.registration.quality.fitness),
        Some(Err(e)) => format!("refused: {e}"),
        None => String::new(),
    };
    println!(
        "{file:<14} {:>9} points  load {load:8.1} ms (read {:.1} ms; {} mixed pixels removed)  detect {det:8.1} ms  peak RSS {:7.1} MB (model and sample {:.1} MB)  {outcome}",
        cloud.len(),
        loads.iter().map(|l| l.2).fold(f64::INFINITY, f64::min),
        loads[0].1,
        peak_rss_mb(),
        base_rss
    );
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let dir = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("target/capture-bench");
    if let Some(i) = args.iter().position(|a| a == "--measure") {
        measure(&dir, &args[i + 1]);
        return;
    }
    let quick = args.iter().any(|a| a == "--quick");
    // Generating the capture takes minutes: the files are kept, and remade for --quick (a
    // different size) or on request.
    let stamp = dir.join(if quick { "quick" } else { "full" });
    if !stamp.exists() || args.iter().any(|a| a == "--regenerate") {
        let _ = std::fs::remove_dir_all(&dir);
        make(&dir, quick);
        std::fs::write(&stamp, b"").expect("stamp");
    }
    let me = std::env::current_exe().expect("exe");
    for file in ["scan-1.5M.ply", "capture.ply", "capture.e57"] {
        let out = Command::new(&me).args(["--measure", file]).output().expect("child");
        print!("{}", String::from_utf8_lossy(&out.stdout));
        if !out.status.success() {
            eprint!("{}", String::from_utf8_lossy(&out.stderr));
        }
    }
}
