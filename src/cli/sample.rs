//! The sample of `detect` and `register`: a point cloud or a CAD mesh, read from a file.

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
