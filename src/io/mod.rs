//! Point-cloud files: PLY, PCD and ASCII XYZ in, PLY / PCD / XYZ out.
//!
//! # Layout
//!
//! | file | what lives there |
//! |---|---|
//! | `mod.rs` | the API ([`read_file`], [`read_bytes`], [`write_file`]), [`CloudIoError`], the shared fixed-stride decoder |
//! | `ply.rs` | PLY reader (ascii, binary LE/BE) and [`write_ply`] |
//! | `pcd.rs` | PCD reader (v0.5/v0.7, ascii, binary, binary_compressed) and [`write_pcd`] |
//! | `lzf.rs` | bounds-checked LZF decompression (PCD `binary_compressed`) |
//! | `xyz.rs` | ASCII `x y z [nx ny nz]` reader and [`write_xyz`] |
//!
//! Every reader works on an in-memory byte slice. Points with a non-finite coordinate (or a
//! non-finite normal) are dropped and counted in [`LoadedCloud::dropped_non_finite`]. A
//! malformed file gives a [`CloudIoError`] that says where, never a panic; declared counts are
//! never trusted for allocation beyond what the remaining bytes could hold.
//!
//! Units: the readers return the numbers in the file unchanged; grindvis clouds are in
//! millimetres (DESIGN.md), so a file in metres must be scaled by the caller.

mod lzf;
mod pcd;
mod ply;
mod xyz;

pub use pcd::write_pcd;
pub use ply::write_ply;
pub use xyz::write_xyz;

use std::fs;
use std::io::Write;
use std::path::{Path, PathBuf};

use rayon::prelude::*;

use crate::cloud::PointCloud;

/// A point-cloud file format.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum CloudFormat {
    /// Stanford PLY (ascii, binary little- or big-endian).
    Ply,
    /// PCL's Point Cloud Data (v0.5 / v0.7; ascii, binary, binary_compressed).
    Pcd,
    /// ASCII `x y z [nx ny nz]` per line (`.xyz`, `.asc`, `.txt`, `.pts`, `.csv`).
    Xyz,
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
        let mut lines = LineCursor::new(bytes);
        // PCD: optional comment lines, then VERSION or FIELDS. Look at a few lines only.
        for _ in 0..64 {
            let line = lines.next_line()?.trim_ascii();
            if line.starts_with(b"#") {
                continue;
            }
            return (line.starts_with(b"VERSION") || line.starts_with(b"FIELDS"))
                .then_some(Self::Pcd);
        }
        None
    }

    /// Short upper-case name used in error messages (`"PLY"`, `"PCD"`, `"XYZ"`).
    pub fn name(self) -> &'static str {
        match self {
            Self::Ply => "PLY",
            Self::Pcd => "PCD",
            Self::Xyz => "XYZ",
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
}

/// Why a point-cloud file could not be read or written. Every variant says where.
#[derive(Debug, thiserror::Error)]
pub enum CloudIoError {
    /// Opening, reading or writing the file at `path` failed.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file concerned.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// Writing to a caller-supplied stream failed.
    #[error("writing point cloud: {source}")]
    Write {
        /// The underlying error.
        source: std::io::Error,
    },
    /// A header line is malformed.
    #[error("{format} header line {line}: {message}")]
    Header {
        /// `"PLY"` or `"PCD"`.
        format: &'static str,
        /// 1-based line number in the file.
        line: usize,
        /// What is wrong with it.
        message: String,
    },
    /// The data section is malformed.
    #[error("{format} data{}: {message}", location(.byte_offset, .line))]
    Data {
        /// `"PLY"`, `"PCD"` or `"XYZ"`.
        format: &'static str,
        /// Byte offset from the start of the file, for binary data.
        byte_offset: Option<u64>,
        /// 1-based line number in the file, for text data.
        line: Option<usize>,
        /// What is wrong with it.
        message: String,
    },
    /// The format could not be determined.
    #[error("unknown point-cloud format: {hint}")]
    UnknownFormat {
        /// What was seen, and how to say which format is meant.
        hint: String,
    },
    /// A required field (coordinate, element or header key) is absent.
    #[error("{format} file has no '{field}' (required)")]
    MissingField {
        /// `"PLY"`, `"PCD"` or `"XYZ"`.
        format: &'static str,
        /// The missing field, e.g. `"x"`, `"element vertex"`, `"SIZE"`.
        field: &'static str,
    },
    /// The binary data ends before the header's declared contents do.
    #[error(
        "{format} data truncated: the header declares {expected_bytes} bytes of data \
         but only {actual_bytes} follow the header"
    )]
    Truncated {
        /// `"PLY"` or `"PCD"`.
        format: &'static str,
        /// Bytes the header implies (at least), counted from the end of the header.
        expected_bytes: u64,
        /// Bytes actually present after the header.
        actual_bytes: u64,
    },
    /// The input has no bytes (or only whitespace).
    #[error("point-cloud input is empty")]
    Empty,
    /// An array passed to a writer does not have one entry per point.
    #[error("{what} has {actual} entries but the cloud has {expected} points")]
    LengthMismatch {
        /// Which array (`"normals"`, `"colors"`, `"curvature"`).
        what: &'static str,
        /// Number of points.
        expected: usize,
        /// Entries in the array.
        actual: usize,
    },
}

fn location(byte_offset: &Option<u64>, line: &Option<usize>) -> String {
    match (byte_offset, line) {
        (Some(b), Some(l)) => format!(" at byte {b} (line {l})"),
        (Some(b), None) => format!(" at byte {b}"),
        (None, Some(l)) => format!(" line {l}"),
        (None, None) => String::new(),
    }
}

/// Reads a point-cloud file: the whole file is read into memory, the format taken from the
/// extension ([`CloudFormat::from_path`]) or else sniffed from the content.
///
/// # Errors
/// [`CloudIoError::Io`] when the file cannot be read (the path is in the error), otherwise
/// whatever [`read_bytes`] reports.
pub fn read_file(path: &Path) -> Result<LoadedCloud, CloudIoError> {
    let bytes = fs::read(path).map_err(|source| CloudIoError::Io {
        path: path.to_path_buf(),
        source,
    })?;
    let format = CloudFormat::from_path(path).or_else(|| CloudFormat::sniff(&bytes));
    if format.is_none() && !bytes.trim_ascii().is_empty() {
        return Err(CloudIoError::UnknownFormat {
            hint: format!(
                "{}: extension is not .ply/.pcd/.xyz/.asc/.txt/.pts/.csv and the content \
                 has no PLY or PCD header",
                path.display()
            ),
        });
    }
    read_bytes(&bytes, format)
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
    let raw = match format {
        CloudFormat::Ply => ply::read(bytes)?,
        CloudFormat::Pcd => pcd::read(bytes)?,
        CloudFormat::Xyz => xyz::read(bytes)?,
    };
    Ok(finish(raw, format))
}

/// Writes `cloud` to `path` in the format named by its extension: binary PLY, binary PCD,
/// or ASCII XYZ (`.xyz`/`.asc`/`.txt`/`.pts`; comma-separated for `.csv`). Normals are
/// written when the cloud has them. The file is written to a temporary sibling, synced and
/// renamed into place, so a reader never sees a half-written file.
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
    let csv = path
        .extension()
        .and_then(|e| e.to_str())
        .is_some_and(|e| e.eq_ignore_ascii_case("csv"));
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    tmp_name.push(format!(".tmp{}", std::process::id()));
    let tmp = path.with_file_name(tmp_name);
    let io_err = |p: &Path| {
        let p = p.to_path_buf();
        move |source| CloudIoError::Io { path: p, source }
    };
    let result = (|| {
        let file = fs::File::create(&tmp).map_err(io_err(&tmp))?;
        let mut w = std::io::BufWriter::with_capacity(1 << 16, file);
        let written = match format {
            CloudFormat::Ply => write_ply(&mut w, cloud, None),
            CloudFormat::Pcd => write_pcd(&mut w, cloud),
            CloudFormat::Xyz => xyz::write_sep(&mut w, cloud, if csv { ',' } else { ' ' }),
        };
        written.map_err(|e| match e {
            CloudIoError::Write { source } => CloudIoError::Io {
                path: tmp.clone(),
                source,
            },
            other => other,
        })?;
        let file = w.into_inner().map_err(|e| CloudIoError::Io {
            path: tmp.clone(),
            source: e.into_error(),
        })?;
        file.sync_all().map_err(io_err(&tmp))?;
        fs::rename(&tmp, path).map_err(io_err(path))
    })();
    if result.is_err() {
        let _ = fs::remove_file(&tmp);
    }
    result
}

// ---------------------------------------------------------------------------------------
// Shared machinery for the readers.

/// Positions and (optional) normals as decoded, before non-finite points are dropped.
#[derive(Debug, Default)]
pub(crate) struct Raw {
    pub points: Vec<[f32; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
}

/// Drops every point whose position or normal has a non-finite component.
fn finish(raw: Raw, format: CloudFormat) -> LoadedCloud {
    let Raw {
        mut points,
        mut normals,
    } = raw;
    if let Some(ns) = &normals {
        if ns.len() != points.len() {
            // Cannot happen (decoders fill both together); never trust it with an index.
            normals = None;
        }
    }
    let finite = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
    let bad = match &normals {
        Some(ns) if points.len() > PAR_MIN_POINTS => points
            .par_iter()
            .zip(ns.par_iter())
            .filter(|(p, n)| !(finite(p) && finite(n)))
            .count(),
        Some(ns) => points
            .iter()
            .zip(ns)
            .filter(|(p, n)| !(finite(p) && finite(n)))
            .count(),
        None if points.len() > PAR_MIN_POINTS => {
            points.par_iter().filter(|p| !finite(p)).count()
        }
        None => points.iter().filter(|p| !finite(p)).count(),
    };
    if bad > 0 {
        let keep: Vec<bool> = match &normals {
            Some(ns) => points
                .iter()
                .zip(ns)
                .map(|(p, n)| finite(p) && finite(n))
                .collect(),
            None => points.iter().map(finite).collect(),
        };
        let mut k = keep.iter();
        points.retain(|_| k.next().copied().unwrap_or(false));
        if let Some(ns) = &mut normals {
            let mut k = keep.iter();
            ns.retain(|_| k.next().copied().unwrap_or(false));
        }
    }
    LoadedCloud {
        cloud: PointCloud {
            points,
            normals,
            curvature: None,
        },
        dropped_non_finite: bad,
        format,
    }
}

/// Above this many points the fixed-stride decoder and the finite check run on rayon.
const PAR_MIN_POINTS: usize = 200_000;
/// Points per parallel work item.
const PAR_CHUNK: usize = 1 << 16;

/// A numeric scalar type as stored in a PLY or PCD file.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Scalar {
    I8,
    U8,
    I16,
    U16,
    I32,
    U32,
    I64,
    U64,
    F32,
    F64,
}

impl Scalar {
    /// Size in bytes.
    pub fn size(self) -> usize {
        match self {
            Self::I8 | Self::U8 => 1,
            Self::I16 | Self::U16 => 2,
            Self::I32 | Self::U32 | Self::F32 => 4,
            Self::I64 | Self::U64 | Self::F64 => 8,
        }
    }

    /// True for the integer types.
    pub fn is_integer(self) -> bool {
        !matches!(self, Self::F32 | Self::F64)
    }
}

fn arr<const N: usize>(data: &[u8], off: usize) -> Option<[u8; N]> {
    data.get(off..off.checked_add(N)?)?.try_into().ok()
}

/// Reads one scalar of type `ty` at `off` as `f64` (`None` when out of range).
pub(crate) fn read_scalar(data: &[u8], off: usize, ty: Scalar, big_endian: bool) -> Option<f64> {
    macro_rules! rd {
        ($t:ty, $n:literal) => {{
            let b = arr::<$n>(data, off)?;
            if big_endian {
                <$t>::from_be_bytes(b) as f64
            } else {
                <$t>::from_le_bytes(b) as f64
            }
        }};
    }
    Some(match ty {
        Scalar::I8 => rd!(i8, 1),
        Scalar::U8 => rd!(u8, 1),
        Scalar::I16 => rd!(i16, 2),
        Scalar::U16 => rd!(u16, 2),
        Scalar::I32 => rd!(i32, 4),
        Scalar::U32 => rd!(u32, 4),
        Scalar::I64 => rd!(i64, 8),
        Scalar::U64 => rd!(u64, 8),
        Scalar::F32 => rd!(f32, 4),
        Scalar::F64 => rd!(f64, 8),
    })
}

/// Where one coordinate of every record lives: record `i` has it at `base + i * stride`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Column {
    pub base: usize,
    pub stride: usize,
    pub ty: Scalar,
}

/// The columns of a fixed-layout binary block (array-of-structs or struct-of-arrays).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Layout {
    pub xyz: [Column; 3],
    pub normals: Option<[Column; 3]>,
    pub big_endian: bool,
}

impl Layout {
    fn columns(&self) -> impl Iterator<Item = &Column> {
        self.xyz.iter().chain(self.normals.iter().flatten())
    }
}

/// Reads a single coordinate for the hot loop; one implementation per storage layout so the
/// common case (all `f32`) is monomorphic, with no per-property dispatch.
trait CoordReader: Copy + Send + Sync {
    fn read(self, data: &[u8], col: &Column, i: usize) -> f32;
}

#[derive(Clone, Copy)]
struct F32Reader<const BE: bool>;

impl<const BE: bool> CoordReader for F32Reader<BE> {
    #[inline(always)]
    fn read(self, data: &[u8], col: &Column, i: usize) -> f32 {
        match arr::<4>(data, col.base + i * col.stride) {
            Some(b) if BE => f32::from_be_bytes(b),
            Some(b) => f32::from_le_bytes(b),
            None => f32::NAN,
        }
    }
}

#[derive(Clone, Copy)]
struct AnyReader {
    big_endian: bool,
}

impl CoordReader for AnyReader {
    #[inline]
    fn read(self, data: &[u8], col: &Column, i: usize) -> f32 {
        read_scalar(data, col.base + i * col.stride, col.ty, self.big_endian)
            .map_or(f32::NAN, |v| v as f32)
    }
}

fn fill<R: CoordReader>(
    r: R,
    data: &[u8],
    layout: &Layout,
    first: usize,
    points: &mut [[f32; 3]],
    normals: Option<&mut [[f32; 3]]>,
) {
    let [cx, cy, cz] = &layout.xyz;
    for (j, p) in points.iter_mut().enumerate() {
        let i = first + j;
        *p = [r.read(data, cx, i), r.read(data, cy, i), r.read(data, cz, i)];
    }
    if let (Some(ns), Some([nx, ny, nz])) = (normals, &layout.normals) {
        for (j, n) in ns.iter_mut().enumerate() {
            let i = first + j;
            *n = [r.read(data, nx, i), r.read(data, ny, i), r.read(data, nz, i)];
        }
    }
}

fn fill_dispatch(
    data: &[u8],
    layout: &Layout,
    first: usize,
    points: &mut [[f32; 3]],
    normals: Option<&mut [[f32; 3]]>,
) {
    let all_f32 = layout.columns().all(|c| c.ty == Scalar::F32);
    match (all_f32, layout.big_endian) {
        (true, false) => fill(F32Reader::<false>, data, layout, first, points, normals),
        (true, true) => fill(F32Reader::<true>, data, layout, first, points, normals),
        (false, be) => fill(
            AnyReader { big_endian: be },
            data,
            layout,
            first,
            points,
            normals,
        ),
    }
}

/// Decodes `n` records described by `layout` from `data`.
///
/// `data_start` is the offset where the data section begins (for [`CloudIoError::Truncated`]).
/// Every column is checked to lie inside `data` before anything is allocated.
pub(crate) fn decode_columns(
    format: &'static str,
    data: &[u8],
    data_start: usize,
    n: usize,
    layout: &Layout,
) -> Result<Raw, CloudIoError> {
    if n == 0 {
        return Ok(Raw {
            points: Vec::new(),
            normals: layout.normals.map(|_| Vec::new()),
        });
    }
    let mut needed: u64 = 0;
    for c in layout.columns() {
        let end = (n as u64 - 1)
            .checked_mul(c.stride as u64)
            .and_then(|v| v.checked_add(c.base as u64))
            .and_then(|v| v.checked_add(c.ty.size() as u64))
            .unwrap_or(u64::MAX);
        needed = needed.max(end);
    }
    if needed > data.len() as u64 {
        return Err(CloudIoError::Truncated {
            format,
            expected_bytes: needed.saturating_sub(data_start as u64),
            actual_bytes: data.len().saturating_sub(data_start) as u64,
        });
    }
    let mut points = vec![[0f32; 3]; n];
    let mut normals = layout.normals.map(|_| vec![[0f32; 3]; n]);
    if n > PAR_MIN_POINTS {
        match &mut normals {
            Some(ns) => points
                .par_chunks_mut(PAR_CHUNK)
                .zip(ns.par_chunks_mut(PAR_CHUNK))
                .enumerate()
                .for_each(|(c, (p, nn))| fill_dispatch(data, layout, c * PAR_CHUNK, p, Some(nn))),
            None => points
                .par_chunks_mut(PAR_CHUNK)
                .enumerate()
                .for_each(|(c, p)| fill_dispatch(data, layout, c * PAR_CHUNK, p, None)),
        }
    } else {
        fill_dispatch(data, layout, 0, &mut points, normals.as_deref_mut());
    }
    Ok(Raw { points, normals })
}

/// Iterates over the lines of a byte slice, tracking line numbers and the byte position.
pub(crate) struct LineCursor<'a> {
    data: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> LineCursor<'a> {
    /// A cursor at the start of `data`.
    pub fn new(data: &'a [u8]) -> Self {
        Self {
            data,
            pos: 0,
            line: 0,
        }
    }

    /// The next line without its `\n` / `\r\n`, or `None` at the end.
    pub fn next_line(&mut self) -> Option<&'a [u8]> {
        let rest = self.data.get(self.pos..)?;
        if rest.is_empty() {
            return None;
        }
        let (line, advance) = match rest.iter().position(|&b| b == b'\n') {
            Some(i) => (rest.get(..i).unwrap_or_default(), i + 1),
            None => (rest, rest.len()),
        };
        self.pos += advance;
        self.line += 1;
        Some(line.strip_suffix(b"\r").unwrap_or(line))
    }

    /// 1-based number of the line last returned.
    pub fn line(&self) -> usize {
        self.line
    }

    /// Byte offset just past the line last returned.
    pub fn pos(&self) -> usize {
        self.pos
    }
}

/// Parses an ASCII decimal token as `f32` (exact for `f32` text, e.g. from [`write_xyz`]).
pub(crate) fn parse_f32(tok: &[u8]) -> Option<f32> {
    std::str::from_utf8(tok).ok()?.parse().ok()
}

/// Parses an ASCII decimal token as `f64`.
pub(crate) fn parse_f64(tok: &[u8]) -> Option<f64> {
    std::str::from_utf8(tok).ok()?.parse().ok()
}

/// A token for an error message: lossy UTF-8, at most 32 characters.
pub(crate) fn show(tok: &[u8]) -> String {
    let s = String::from_utf8_lossy(tok);
    if s.chars().count() > 32 {
        format!("{}…", s.chars().take(32).collect::<String>())
    } else {
        s.into_owned()
    }
}

/// Writes `buf` and clears it once it has grown past 64 KiB (and always when `last`).
pub(crate) fn flush_chunk(w: &mut impl Write, buf: &mut Vec<u8>, last: bool) -> Result<(), CloudIoError> {
    if last || buf.len() >= 1 << 16 {
        w.write_all(buf).map_err(|source| CloudIoError::Write { source })?;
        buf.clear();
    }
    Ok(())
}

/// Checks the normals of a cloud about to be written.
pub(crate) fn checked_normals(cloud: &PointCloud) -> Result<Option<&[[f32; 3]]>, CloudIoError> {
    match &cloud.normals {
        Some(ns) if ns.len() != cloud.points.len() => Err(CloudIoError::LengthMismatch {
            what: "normals",
            expected: cloud.points.len(),
            actual: ns.len(),
        }),
        Some(ns) => Ok(Some(ns)),
        None => Ok(None),
    }
}

#[cfg(test)]
mod tests {}
