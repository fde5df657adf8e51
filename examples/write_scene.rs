//! Writes one synthetic grinding scene (the built-in cast-like part with a weld-bead ridge)
//! with its ground truth, for trying the service from outside Rust:
//!
//! ```sh
//! cargo run --release --example write_scene -- DIR [--seed N] [--spacing MM]
//! ```
//!
//! Creates `DIR` if needed and writes
//!
//! - `DIR/sample.ply`: the qualified sample, in the sample (mesh) frame (mm);
//! - `DIR/scan.ply`: the test scan with extra material, in the scanner frame (mm);
//! - `DIR/truth.json`: `{"sampleToScan": [16 numbers, row-major], "crests": [[[x, y, z], ...], ...]}`,
//!   the true pose mapping sample coordinates into the scanner frame and each ridge's crest
//!   polyline in the scanner frame (mm).
//!
//! The seed defaults to 7; the scan's point spacing to the generator's (0.4 mm, ~75k points;
//! 0.085 mm gives ~1.5M). Point `grindvis serve --scan-dir DIR` at the directory and the
//! clouds can be referenced as `path: "sample.ply"` / `path: "scan.ply"`.

use std::path::PathBuf;

use anyhow::{bail, Context};
use grindvis_core::math::iso_to_row_major;
use grindvis_synth::{builtin_part, generate, SceneParams};

const USAGE: &str = "usage: write_scene DIR [--seed N] [--spacing MM]";

#[derive(serde::Serialize)]
#[serde(rename_all = "camelCase")]
struct Truth {
    sample_to_scan: [f64; 16],
    crests: Vec<Vec<[f64; 3]>>,
}

fn parse_args() -> anyhow::Result<(PathBuf, u64, Option<f64>)> {
    let mut dir = None;
    let mut seed = 7;
    let mut spacing = None;
    let mut args = std::env::args().skip(1);
    while let Some(arg) = args.next() {
        match arg.as_str() {
            "--seed" => {
                let value = args.next().context("--seed needs a value")?;
                seed = value.parse().with_context(|| format!("--seed {value:?} is not an unsigned integer"))?;
            }
            "--spacing" => {
                let value = args.next().context("--spacing needs a value")?;
                let mm: f64 = value.parse().with_context(|| format!("--spacing {value:?} is not a number"))?;
                if !(mm.is_finite() && mm >= 0.02) {
                    bail!("--spacing {mm}: give at least 0.02 mm");
                }
                spacing = Some(mm);
            }
            "-h" | "--help" => {
                println!("{USAGE}");
                std::process::exit(0);
            }
            other if other.starts_with('-') => bail!("unknown option {other:?}\n{USAGE}"),
            other if dir.is_none() => dir = Some(PathBuf::from(other)),
            other => bail!("unexpected argument {other:?}\n{USAGE}"),
        }
    }
    let dir = dir.with_context(|| format!("missing DIR\n{USAGE}"))?;
    Ok((dir, seed, spacing))
}

fn main() -> anyhow::Result<()> {
    let (dir, seed, spacing) = parse_args()?;
    std::fs::create_dir_all(&dir).with_context(|| format!("cannot create {}", dir.display()))?;

    let mut params = SceneParams::with_seed(seed);
    if let Some(mm) = spacing {
        params.spacing_mm = mm;
    }
    let scene = generate(&builtin_part(), &params);
    if scene.ridges.is_empty() {
        bail!("seed {seed}: no ridge could be placed on the part; try another seed");
    }

    let sample_path = dir.join("sample.ply");
    grindvis_io::write_file(&sample_path, &scene.sample)
        .with_context(|| format!("cannot write {}", sample_path.display()))?;
    let scan_path = dir.join("scan.ply");
    grindvis_io::write_file(&scan_path, &scene.scan)
        .with_context(|| format!("cannot write {}", scan_path.display()))?;

    let truth = Truth {
        sample_to_scan: iso_to_row_major(&scene.scan_from_sample),
        crests: scene.ridges.iter().map(|r| r.crest.clone()).collect(),
    };
    let truth_path = dir.join("truth.json");
    let json = serde_json::to_string_pretty(&truth).context("cannot serialise the ground truth")?;
    std::fs::write(&truth_path, json + "\n").with_context(|| format!("cannot write {}", truth_path.display()))?;

    println!(
        "seed {seed}: wrote {} ({} points), {} ({} points) and {} ({} crest polyline(s))",
        sample_path.display(),
        scene.sample.points.len(),
        scan_path.display(),
        scene.scan.points.len(),
        truth_path.display(),
        truth.crests.len()
    );
    Ok(())
}
