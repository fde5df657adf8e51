//! # grindvis-io
//!
//! Files: point clouds (PLY, PCD, E57 and ASCII XYZ in and out), the robot model file, and the
//! service's durable store. Depends on `grindvis-core`, serde, serde_json and toml; no
//! network, no wire types.
//!
//! # Layout
//!
//! | file | what lives there |
//! |---|---|
//! | `lib.rs` | the API ([`read_file`], [`read_bytes`], [`write_file`]), [`CloudFormat`], [`LoadedCloud`] |
//! | `error.rs` | [`CloudIoError`], the one error type of every reader and writer |
//! | `decode.rs` | the fixed-stride binary decoder PLY and PCD share; the finite-point filter |
//! | `text.rs` | line cursor, number parsing and chunked writes of the text formats |
//! | `ply.rs` | PLY reader (ascii, binary LE/BE) and [`write_ply`] |
//! | `pcd.rs` | PCD reader (v0.5/v0.7, ascii, binary, binary_compressed) and [`write_pcd`] |
//! | `lzf.rs` | bounds-checked LZF decompression (PCD `binary_compressed`) |
//! | `xyz.rs` | ASCII `x y z [nx ny nz]` reader and [`write_xyz`] |
//! | `e57/` | ASTM E57 reader (one scan; Cartesian or spherical; row/column grid, intensity, pose; the points decoded in parallel, `packets.rs`) and [`write_e57`], with the `e57` crate |
//! | `atomic.rs` | [`atomic_write_with`]: the crash-safe writer every file goes through |
//! | [`mesh`] | triangle meshes: STL (binary, ASCII), OBJ, PLY with faces → [`grindvis_core::mesh::TriMesh`] |
//! | `sample.rs` | [`Sample`]: a qualified sample as a cloud or a mesh, [`read_sample_bytes`] |
//! | `robot_file.rs` | the robot model file (TOML) → [`grindvis_core::robot::RobotModel`] |
//! | [`store`] | calibration history, workpiece library (crash-safe files), model cache |
//!
//! Every reader works on an in-memory byte slice. Points with a non-finite coordinate (or a
//! non-finite normal) are dropped and counted in [`LoadedCloud::dropped_non_finite`]. A
//! malformed file gives a [`CloudIoError`] that says where, never a panic; declared counts are
//! never trusted for allocation beyond what the remaining bytes could hold.
//!
//! Units: the readers return the numbers in the file unchanged; grindvis clouds are in
//! millimetres (`docs/DESIGN.md`), so a file in metres must be scaled by the caller.

#![deny(missing_docs)]

mod atomic;
mod decode;
mod e57;
mod error;
mod lzf;
pub mod mesh;
mod pcd;
mod ply;
mod robot_file;
mod sample;
pub mod store;
mod text;
mod xyz;

#[cfg(test)]
mod tests;

pub use atomic::{atomic_write, atomic_write_with, file_err, remove_temporaries, sync_dir, FileError};
pub use e57::{write_e57, E57Scan};
pub use error::CloudIoError;
pub use pcd::write_pcd;
pub use ply::{read_ply_mesh, write_ply, PlyMesh};
pub use robot_file::{load_robot_model, robot_model_from_toml, RobotFileError, EXAMPLE_ROBOT_TOML};
pub use sample::{read_sample_bytes, Sample, SampleError, SampleLimits};
pub use xyz::write_xyz;

pub(crate) use decode::*;
pub(crate) use text::*;

use std::fs;
use std::path::Path;

use grindvis_core::cloud::organized::PixelGrid;
use grindvis_core::cloud::PointCloud;

/// A point-cloud file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CloudFormat {
    /// Stanford PLY (ascii, binary little- or big-endian).
    Ply,
    /// PCL's Point Cloud Data (v0.5 / v0.7; ascii, binary, binary_compressed).
    Pcd,
    /// ASCII `x y z [nx ny nz]` per line (`.xyz`, `.asc`, `.txt`, `.pts`, `.csv`).
    Xyz,
    /// ASTM E57 (`.e57`): one scan of the file, metres converted to millimetres.
    E57,
}

impl CloudFormat {
    /// The format named by a path's extension (case-insensitive): `.ply`, `.pcd`, or
    /// `.xyz` / `.asc` / `.txt` / `.pts` / `.csv`; `None` for anything else.
    pub fn from_path(path: &Path) -> Option<Self> {
        let ext = path.extension()?.to_str()?.to_ascii_lowercase();
        match ext.as_str() {
            "ply" => Some(Self::Ply),
            "pcd" => Some(Self::Pcd),
            "xyz" | "asc" | "txt" | "pts" | "csv" => Some(Self::Xyz),
            "e57" => Some(Self::E57),
            _ => None,
        }
    }

    /// The format recognised from a file's first bytes: `ply` on the first line means PLY;
    /// leading `#` comment lines followed by `VERSION` or `FIELDS` (or a file starting with
    /// either keyword) means PCD. ASCII XYZ has no magic, so it is never sniffed: `None`.
    pub fn sniff(bytes: &[u8]) -> Option<Self> {
        if bytes.starts_with(b"ply\n") || bytes.starts_with(b"ply\r\n") {
            return Some(Self::Ply);
        }
        if bytes.starts_with(b"ASTM-E57") {
            return Some(Self::E57);
        }
        let mut lines = LineCursor::new(bytes);
        // PCD: optional comment lines, then VERSION or FIELDS. Look at a few lines only.
        for _ in 0..64 {
            let line = lines.next_line()?.trim_ascii();
            if line.starts_with(b"#") {
                continue;
            }
            return (line.starts_with(b"VERSION") || line.starts_with(b"FIELDS")).then_some(Self::Pcd);
        }
        None
    }

    /// Short upper-case name used in error messages (`"PLY"`, `"PCD"`, `"XYZ"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Ply => "PLY",
            Self::Pcd => "PCD",
            Self::Xyz => "XYZ",
            Self::E57 => "E57",
        }
    }
}

/// A cloud read from a file, with what the reader had to leave out.
#[derive(Debug, Clone, PartialEq)]
pub struct LoadedCloud {
    /// The finite points (and normals, when the file has all three normal components).
    pub cloud: PointCloud,
    /// Points dropped because a coordinate or a normal component was NaN or infinite.
    pub dropped_non_finite: usize,
    /// The format the bytes were parsed as.
    pub format: CloudFormat,
    /// The sensor's pixel of every point, when the source is an organized capture (a PCD
    /// with `HEIGHT` > 1, an E57 scan with row and column indices); the dropped points are
    /// its holes.
    pub grid: Option<PixelGrid>,
    /// Per-point intensity (E57, normalised to 0–1 by the scan's limits), when the source
    /// carries one.
    pub intensity: Option<Vec<f32>>,
    /// Which scan of an E57 file was read, and its pose.
    pub scan: Option<E57Scan>,
}

/// How [`read_bytes_with`] reads a file.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct ReadOptions {
    /// Refuse, before decoding, a file that declares more points than this.
    pub max_points: Option<usize>,
    /// The scan of an E57 file with several: its index or name (required then).
    pub scan: Option<String>,
}

/// Reads a point-cloud file: the whole file is read into memory, the format taken from the
/// extension ([`CloudFormat::from_path`]) or else sniffed from the content.
///
/// # Errors
/// [`CloudIoError::Io`] when the file cannot be read (the path is in the error), otherwise
/// whatever [`read_bytes`] reports.
pub fn read_file(path: &Path) -> Result<LoadedCloud, CloudIoError> {
    read_file_limited(path, None)
}

/// [`read_file`] with the point limit of [`read_bytes_limited`].
pub fn read_file_limited(path: &Path, max_points: Option<usize>) -> Result<LoadedCloud, CloudIoError> {
    read_file_with(path, &ReadOptions { max_points, scan: None })
}

/// [`read_file`] with the options of [`read_bytes_with`].
pub fn read_file_with(path: &Path, opts: &ReadOptions) -> Result<LoadedCloud, CloudIoError> {
    let bytes = fs::read(path).map_err(|source| CloudIoError::Io { path: path.to_path_buf(), source })?;
    let format = CloudFormat::from_path(path).or_else(|| CloudFormat::sniff(&bytes));
    if format.is_none() && !bytes.trim_ascii().is_empty() {
        return Err(CloudIoError::UnknownFormat {
            hint: format!(
                "{}: extension is not .ply/.pcd/.e57/.xyz/.asc/.txt/.pts/.csv and the content \
                 has no PLY, PCD or E57 header",
                path.display()
            ),
        });
    }
    read_bytes_with(&bytes, format, opts)
}

/// Parses a point-cloud file held in memory. `format: None` sniffs PLY or PCD from the
/// content ([`CloudFormat::sniff`]); ASCII XYZ must be named explicitly.
///
/// # Errors
/// [`CloudIoError::Empty`] for empty input, [`CloudIoError::UnknownFormat`] when `None` was
/// given and the content is neither PLY nor PCD, and the header / data errors of each format.
///
/// # Performance
/// Binary data with a fixed record layout is decoded with precomputed offsets straight into
/// the output arrays, in parallel chunks above 200,000 points.
pub fn read_bytes(bytes: &[u8], format: Option<CloudFormat>) -> Result<LoadedCloud, CloudIoError> {
    read_bytes_limited(bytes, format, None)
}

/// [`read_bytes`] refusing, before any decoding, a file that declares more than `max_points`
/// points ([`CloudIoError::TooManyPoints`]). PLY and XYZ data cannot expand beyond their
/// byte size; PCD `binary_compressed` can (LZF, up to 88×), so its header count is checked.
pub fn read_bytes_limited(
    bytes: &[u8],
    format: Option<CloudFormat>,
    max_points: Option<usize>,
) -> Result<LoadedCloud, CloudIoError> {
    read_bytes_with(bytes, format, &ReadOptions { max_points, scan: None })
}

/// [`read_bytes`] with a point limit (checked before decoding where the header declares a
/// count) and, for an E57 file with several scans, the scan to read. A `scan` given for
/// another format is ignored.
pub fn read_bytes_with(
    bytes: &[u8],
    format: Option<CloudFormat>,
    opts: &ReadOptions,
) -> Result<LoadedCloud, CloudIoError> {
    let sniffed = format.or_else(|| CloudFormat::sniff(bytes));
    if let (Some(max), Some(CloudFormat::Pcd)) = (opts.max_points, sniffed) {
        if let Ok(declared) = pcd::declared_points(bytes) {
            if declared > max {
                return Err(CloudIoError::TooManyPoints { declared, max });
            }
        }
    }
    if sniffed == Some(CloudFormat::E57) && !bytes.is_empty() {
        let (mut loaded, scan) = e57::read(bytes, opts.scan.as_deref(), opts.max_points)?;
        loaded.scan = Some(scan);
        return Ok(loaded);
    }
    read_bytes_unlimited(bytes, format)
}

fn read_bytes_unlimited(bytes: &[u8], format: Option<CloudFormat>) -> Result<LoadedCloud, CloudIoError> {
    if bytes.trim_ascii().is_empty() {
        return Err(CloudIoError::Empty);
    }
    let format = match format.or_else(|| CloudFormat::sniff(bytes)) {
        Some(f) => f,
        None => {
            let start: String = String::from_utf8_lossy(bytes.get(..16).unwrap_or(bytes))
                .chars()
                .map(|c| if c.is_control() { ' ' } else { c })
                .collect();
            return Err(CloudIoError::UnknownFormat {
                hint: format!(
                    "content starting {start:?} has no PLY or PCD header; \
                     name the format (CloudFormat::Xyz for ASCII x y z)"
                ),
            });
        }
    };
    let (raw, width) = match format {
        CloudFormat::Ply => (ply::read(bytes)?, None),
        CloudFormat::Pcd => (pcd::read(bytes)?, pcd::organized_width(bytes)),
        CloudFormat::Xyz => (xyz::read(bytes)?, None),
        CloudFormat::E57 => return e57::read(bytes, None, None).map(|(l, s)| LoadedCloud { scan: Some(s), ..l }),
    };
    Ok(finish(raw, format, width))
}

/// Writes `cloud` to `path` in the format named by its extension: binary PLY, binary PCD,
/// or ASCII XYZ (`.xyz`/`.asc`/`.txt`/`.pts`; comma-separated for `.csv`). Normals are
/// written when the cloud has them. The file goes through [`atomic_write_with`], so a reader
/// never sees a half-written file.
///
/// # Errors
/// [`CloudIoError::UnknownFormat`] for an unknown extension, [`CloudIoError::Io`] (with the
/// path) when writing fails, [`CloudIoError::LengthMismatch`] for inconsistent normals.
pub fn write_file(path: &Path, cloud: &PointCloud) -> Result<(), CloudIoError> {
    let format = CloudFormat::from_path(path).ok_or_else(|| CloudIoError::UnknownFormat {
        hint: format!(
            "{}: cannot tell the output format from the extension \
             (use .ply, .pcd, .xyz, .asc, .txt, .pts or .csv)",
            path.display()
        ),
    })?;
    let csv = path.extension().and_then(|e| e.to_str()).is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    atomic_write_with(path, |w| {
        let written = match format {
            CloudFormat::Ply => write_ply(w, cloud, None),
            CloudFormat::Pcd => write_pcd(w, cloud),
            CloudFormat::Xyz => xyz::write_sep(w, cloud, if csv { ',' } else { ' ' }),
            CloudFormat::E57 => {
                // The E57 writer seeks back to patch its header: build the file in memory.
                let mut buf = std::io::Cursor::new(Vec::new());
                write_e57(&mut buf, cloud, None, "grindvis")?;
                std::io::Write::write_all(w, buf.get_ref()).map_err(|source| CloudIoError::Write { source })
            }
        };
        written.map_err(|e| match e {
            CloudIoError::Write { source } => CloudIoError::Io { path: path.to_path_buf(), source },
            other => other,
        })
    })
}
