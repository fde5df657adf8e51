//! The sample of `detect` and `register` (a point cloud or a CAD mesh) and their scan, read
//! from files.

use std::path::Path;

use anyhow::Context;
use grindvis_io::{read_sample_bytes, Sample, SampleLimits};

/// Reads the sample at `path` (PLY, PCD, XYZ cloud; STL, OBJ or PLY mesh — recognised from
/// the content, else the extension), its coordinates multiplied by `scale` into mm.
pub fn read(path: &Path, scale: f64) -> anyhow::Result<Sample> {
    if !(scale.is_finite() && scale > 0.0) {
        anyhow::bail!("--sample-scale {scale}: give a positive factor into mm (1000 for metres, 25.4 for inches)");
    }
    let bytes = std::fs::read(path).with_context(|| format!("reading sample {}", path.display()))?;
    let limits = SampleLimits { max_points: usize::MAX, max_triangles: usize::MAX };
    let sample =
        read_sample_bytes(&bytes, Some(path), limits).with_context(|| format!("reading sample {}", path.display()))?;
    Ok(sample.scaled(scale))
}

/// One line saying what the sample is.
pub fn describe(sample: &Sample) -> String {
    match sample {
        Sample::Cloud(c) => format!("sample {} points", c.len()),
        Sample::Mesh(m, r) if r.is_clean() => format!("sample mesh {} triangles", m.triangles.len()),
        Sample::Mesh(m, r) => format!("sample mesh {} triangles ({r})", m.triangles.len()),
    }
}

/// Reads the scan at `path` (PLY, PCD, E57, XYZ; `e57_scan` picks the scan of an E57 file
/// with several) and cleans it as the service does with its defaults: mixed pixels of an
/// organized capture removed. Returns the cloud and one line saying what was read.
pub fn read_scan(path: &Path, e57_scan: Option<&str>) -> anyhow::Result<(grindvis_core::cloud::PointCloud, String)> {
    let opts = grindvis_io::ReadOptions { max_points: None, scan: e57_scan.map(str::to_string) };
    let l = grindvis_io::read_file_with(path, &opts).with_context(|| format!("reading scan {}", path.display()))?;
    let mut cloud = l.cloud;
    let organized = l.grid.as_ref().map(|g| format!(", organized {} × {}", g.width, g.height)).unwrap_or_default();
    let removed = grindvis_service::clean_capture(
        &mut cloud,
        l.grid,
        l.intensity.as_deref(),
        &grindvis_service::config::ServiceConfig::default(),
    );
    let line = format!(
        "scan {} points ({} non-finite dropped{organized}, {} mixed pixels removed)",
        cloud.len(),
        l.dropped_non_finite,
        removed.mixed
    );
    Ok((cloud, line))
}
