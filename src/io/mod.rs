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
pub(crate) mod ply;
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
    /// The file declares more points than the caller accepts (checked before decoding, so a
    /// small compressed file cannot make the reader allocate gigabytes).
    #[error("the file declares {declared} points, more than the limit of {max}")]
    TooManyPoints {
        /// Points the header declares.
        declared: usize,
        /// The limit.
        max: usize,
    },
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
    read_file_limited(path, None)
}

/// [`read_file`] with the point limit of [`read_bytes_limited`].
pub fn read_file_limited(path: &Path, max_points: Option<usize>) -> Result<LoadedCloud, CloudIoError> {
    let bytes = fs::read(path).map_err(|source| CloudIoError::Io { path: path.to_path_buf(), source })?;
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
    read_bytes_limited(&bytes, format, max_points)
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
    if let (Some(max), Some(CloudFormat::Pcd)) = (max_points, format.or_else(|| CloudFormat::sniff(bytes))) {
        if let Ok(declared) = pcd::declared_points(bytes) {
            if declared > max {
                return Err(CloudIoError::TooManyPoints { declared, max });
            }
        }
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
/// renamed into place (then the directory is synced), so a reader never sees a half-written
/// file.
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
    let mut tmp_name = path.file_name().unwrap_or_default().to_os_string();
    static WRITES: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
    let n = WRITES.fetch_add(1, std::sync::atomic::Ordering::Relaxed);
    tmp_name.push(format!(".tmp{}-{n}", std::process::id()));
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
            CloudIoError::Write { source } => CloudIoError::Io { path: tmp.clone(), source },
            other => other,
        })?;
        let file = w.into_inner().map_err(|e| CloudIoError::Io { path: tmp.clone(), source: e.into_error() })?;
        file.sync_all().map_err(io_err(&tmp))?;
        fs::rename(&tmp, path).map_err(io_err(path))?;
        // Make the rename durable (best effort: not every platform can sync a directory).
        if let Some(dir) = path.parent().filter(|d| !d.as_os_str().is_empty()) {
            if let Ok(d) = fs::File::open(dir) {
                let _ = d.sync_all();
            }
        }
        Ok(())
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
    let Raw { mut points, mut normals } = raw;
    if let Some(ns) = &normals {
        if ns.len() != points.len() {
            // Cannot happen (decoders fill both together); never trust it with an index.
            normals = None;
        }
    }
    let finite = |p: &[f32; 3]| p.iter().all(|v| v.is_finite());
    let bad = match &normals {
        Some(ns) if points.len() > PAR_MIN_POINTS => {
            points.par_iter().zip(ns.par_iter()).filter(|(p, n)| !(finite(p) && finite(n))).count()
        }
        Some(ns) => points.iter().zip(ns).filter(|(p, n)| !(finite(p) && finite(n))).count(),
        None if points.len() > PAR_MIN_POINTS => points.par_iter().filter(|p| !finite(p)).count(),
        None => points.iter().filter(|p| !finite(p)).count(),
    };
    if bad > 0 {
        let keep: Vec<bool> = match &normals {
            Some(ns) => points.iter().zip(ns).map(|(p, n)| finite(p) && finite(n)).collect(),
            None => points.iter().map(finite).collect(),
        };
        let mut k = keep.iter();
        points.retain(|_| k.next().copied().unwrap_or(false));
        if let Some(ns) = &mut normals {
            let mut k = keep.iter();
            ns.retain(|_| k.next().copied().unwrap_or(false));
        }
    }
    LoadedCloud { cloud: PointCloud { points, normals, curvature: None }, dropped_non_finite: bad, format }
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
        read_scalar(data, col.base + i * col.stride, col.ty, self.big_endian).map_or(f32::NAN, |v| v as f32)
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
        (false, be) => fill(AnyReader { big_endian: be }, data, layout, first, points, normals),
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
        return Ok(Raw { points: Vec::new(), normals: layout.normals.map(|_| Vec::new()) });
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
        Self { data, pos: 0, line: 0 }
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
        Some(ns) if ns.len() != cloud.points.len() => {
            Err(CloudIoError::LengthMismatch { what: "normals", expected: cloud.points.len(), actual: ns.len() })
        }
        Some(ns) => Ok(Some(ns)),
        None => Ok(None),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_compressed_pcd_declaring_too_many_points_is_refused_before_decoding() {
        // Found by fuzzing: 507 bytes of LZF back-references that expand to 10k points.
        let bomb = include_bytes!("../../fuzz/regressions/pcd/binary_compressed_lzf_bomb_507B_to_10k_points.pcd");
        assert!(read_bytes(bomb, None).is_ok());
        match read_bytes_limited(bomb, None, Some(5_000)) {
            Err(CloudIoError::TooManyPoints { declared: 10_000, max: 5_000 }) => {}
            other => panic!("{other:?}"),
        }
    }
    use crate::rng::Rng;
    use std::time::Instant;

    const BUN0: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/bun0.pcd");
    const BUN4: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/bun4.pcd");
    const MILK: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/milk.pcd");

    fn cloud(n: usize, normals: bool, seed: u64) -> PointCloud {
        let mut rng = Rng::new(seed);
        let points = (0..n)
            .map(|_| [rng.range(-200.0, 200.0) as f32, rng.range(-200.0, 200.0) as f32, rng.range(300.0, 450.0) as f32])
            .collect();
        let normals = normals.then(|| {
            (0..n)
                .map(|_| {
                    let v = rng.unit_vector();
                    [v[0] as f32, v[1] as f32, v[2] as f32]
                })
                .collect()
        });
        PointCloud { points, normals, curvature: None }
    }

    struct TempDir(PathBuf);

    impl TempDir {
        fn new(tag: &str) -> Self {
            let p = std::env::temp_dir().join(format!("grindvis-io-{tag}-{}", std::process::id()));
            fs::create_dir_all(&p).unwrap();
            Self(p)
        }
    }

    impl Drop for TempDir {
        fn drop(&mut self) {
            let _ = fs::remove_dir_all(&self.0);
        }
    }

    #[test]
    fn format_from_extension() {
        let f = |p: &str| CloudFormat::from_path(Path::new(p));
        assert_eq!(f("a/scan.ply"), Some(CloudFormat::Ply));
        assert_eq!(f("SCAN.PLY"), Some(CloudFormat::Ply));
        assert_eq!(f("x.pcd"), Some(CloudFormat::Pcd));
        for ext in ["xyz", "asc", "txt", "pts", "csv", "Xyz"] {
            assert_eq!(f(&format!("p.{ext}")), Some(CloudFormat::Xyz), "{ext}");
        }
        assert_eq!(f("p.stl"), None);
        assert_eq!(f("noext"), None);
    }

    #[test]
    fn format_sniffing() {
        assert_eq!(CloudFormat::sniff(b"ply\nformat"), Some(CloudFormat::Ply));
        assert_eq!(CloudFormat::sniff(b"ply\r\nformat"), Some(CloudFormat::Ply));
        assert_eq!(CloudFormat::sniff(b"# .PCD v0.7\nVERSION 0.7\n"), Some(CloudFormat::Pcd));
        assert_eq!(CloudFormat::sniff(b"VERSION .5\nFIELDS x"), Some(CloudFormat::Pcd));
        assert_eq!(CloudFormat::sniff(b"FIELDS x y z\n"), Some(CloudFormat::Pcd));
        assert_eq!(CloudFormat::sniff(b"# x y z\n1 2 3\n"), None);
        assert_eq!(CloudFormat::sniff(b"1 2 3\n"), None);
        assert_eq!(CloudFormat::sniff(b"plyx\n"), None);
        assert_eq!(CloudFormat::sniff(b""), None);
        let milk = fs::read(MILK).unwrap();
        assert_eq!(CloudFormat::sniff(&milk), Some(CloudFormat::Pcd));
    }

    #[test]
    fn empty_and_unknown_inputs() {
        assert!(matches!(read_bytes(b"", None), Err(CloudIoError::Empty)));
        assert!(matches!(read_bytes(b" \n\t", Some(CloudFormat::Ply)), Err(CloudIoError::Empty)));
        let err = read_bytes(b"1 2 3\n", None).unwrap_err();
        assert!(matches!(err, CloudIoError::UnknownFormat { .. }));
        assert!(err.to_string().contains("CloudFormat::Xyz"), "{err}");
        // A file that declares no points is a valid, empty cloud.
        let got = read_bytes(b"FIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 0\nDATA binary\n", None).unwrap();
        assert!(got.cloud.is_empty());
    }

    #[test]
    fn read_file_by_extension_sniff_and_missing() {
        let bun0 = read_file(Path::new(BUN0)).unwrap();
        assert_eq!((bun0.cloud.len(), bun0.format), (397, CloudFormat::Pcd));
        let dir = TempDir::new("sniff");
        let p = dir.0.join("scan.dat");
        fs::copy(BUN4, &p).unwrap();
        assert_eq!(read_file(&p).unwrap().cloud.len(), 361);
        fs::write(&p, "1 2 3\n").unwrap();
        assert!(matches!(read_file(&p), Err(CloudIoError::UnknownFormat { .. })));
        let missing = dir.0.join("nope.ply");
        match read_file(&missing) {
            Err(CloudIoError::Io { path, .. }) => assert_eq!(path, missing),
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn write_file_round_trips_every_format() {
        let dir = TempDir::new("write");
        for normals in [false, true] {
            let c = cloud(1000, normals, 5);
            for ext in ["ply", "pcd", "xyz", "asc", "csv", "TXT"] {
                let p = dir.0.join(format!("out.{ext}"));
                write_file(&p, &c).unwrap();
                let got = read_file(&p).unwrap();
                assert_eq!(got.cloud, c, "{ext} normals {normals}");
                assert_eq!(got.dropped_non_finite, 0);
            }
        }
        let csv = fs::read_to_string(dir.0.join("out.csv")).unwrap();
        assert_eq!(csv.lines().nth(1).unwrap().matches(',').count(), 5);
        // Only the final files remain (no temporaries).
        assert_eq!(fs::read_dir(&dir.0).unwrap().count(), 6);
        assert!(matches!(
            write_file(&dir.0.join("out.stl"), &cloud(3, false, 1)),
            Err(CloudIoError::UnknownFormat { .. })
        ));
        match write_file(&dir.0.join("no/such/dir/out.ply"), &cloud(3, false, 1)) {
            Err(CloudIoError::Io { path, .. }) => assert!(path.starts_with(dir.0.join("no"))),
            other => panic!("{other:?}"),
        }
        let mut bad = cloud(3, true, 1);
        bad.normals.as_mut().unwrap().pop();
        assert!(matches!(
            write_file(&dir.0.join("bad.pcd"), &bad),
            Err(CloudIoError::LengthMismatch { what: "normals", expected: 3, actual: 2 })
        ));
    }

    #[test]
    fn non_finite_points_are_dropped_and_counted_in_every_format() {
        let mut c = cloud(10, true, 9);
        c.points[2][0] = f32::NAN;
        c.points[5][2] = f32::NEG_INFINITY;
        c.normals.as_mut().unwrap()[7][1] = f32::NAN;
        let keep: Vec<usize> = (0..10).filter(|i| ![2, 5, 7].contains(i)).collect();
        let expect = c.select(&keep);
        for format in [CloudFormat::Ply, CloudFormat::Pcd, CloudFormat::Xyz] {
            let mut bytes = Vec::new();
            match format {
                CloudFormat::Ply => write_ply(&mut bytes, &c, None).unwrap(),
                CloudFormat::Pcd => write_pcd(&mut bytes, &c).unwrap(),
                CloudFormat::Xyz => write_xyz(&mut bytes, &c).unwrap(),
            }
            let got = read_bytes(&bytes, Some(format)).unwrap();
            assert_eq!(got.dropped_non_finite, 3, "{format:?}");
            assert_eq!(got.cloud, expect, "{format:?}");
        }
    }

    #[test]
    fn error_messages_say_where() {
        let e = CloudIoError::Data {
            format: "PLY",
            byte_offset: Some(120),
            line: None,
            message: "list 'l' has a negative length -1".into(),
        };
        assert_eq!(e.to_string(), "PLY data at byte 120: list 'l' has a negative length -1");
        let e = CloudIoError::Truncated { format: "PCD", expected_bytes: 36, actual_bytes: 10 };
        assert!(e.to_string().contains("declares 36 bytes"), "{e}");
        let e = CloudIoError::MissingField { format: "PLY", field: "x" };
        assert_eq!(e.to_string(), "PLY file has no 'x' (required)");
    }

    // ---- seeded mutation loop ----------------------------------------------------------

    const HUGE: [&str; 9] = [
        "0",
        "1",
        "-1",
        "2147483647",
        "4294967295",
        "4294967296",
        "99999999999",
        "18446744073709551615",
        "99999999999999999999999",
    ];

    fn mutate(rng: &mut Rng, base: &[u8]) -> Vec<u8> {
        let mut b = base.to_vec();
        for _ in 0..1 + rng.below(3) {
            let len = b.len();
            match rng.below(8) {
                0 if len > 0 => {
                    let i = rng.below(len);
                    b[i] ^= 1 << rng.below(8);
                }
                1 => b.insert(rng.below(len + 1), rng.next_u64() as u8),
                2 if len > 0 => {
                    let i = rng.below(len);
                    let n = 1 + rng.below(16.min(len - i));
                    b.drain(i..i + n);
                }
                3 => b.truncate(rng.below(len + 1)),
                4 | 5 => {
                    // A number in the header set to something extreme.
                    let digits: Vec<usize> = (0..len.min(700)).filter(|&i| b[i].is_ascii_digit()).collect();
                    if !digits.is_empty() {
                        let start = digits[rng.below(digits.len())];
                        let end = (start..len).find(|&i| !b[i].is_ascii_digit()).unwrap_or(len);
                        b.splice(start..end, HUGE[rng.below(HUGE.len())].bytes());
                    }
                }
                6 if len >= 4 => {
                    let i = rng.below(len - 3);
                    let v = if rng.below(2) == 0 { u32::MAX } else { rng.next_u64() as u32 };
                    b[i..i + 4].copy_from_slice(&v.to_le_bytes());
                }
                _ if len > 0 => {
                    let i = rng.below(len);
                    let n = 1 + rng.below(64.min(len - i));
                    let chunk = b[i..i + n].to_vec();
                    let j = rng.below(b.len() + 1);
                    b.splice(j..j, chunk);
                }
                _ => {}
            }
        }
        b
    }

    /// Small valid files of every kind and encoding.
    fn corpus() -> Vec<(&'static str, Vec<u8>, usize)> {
        let c = cloud(12, true, 2);
        let colors: Vec<[u8; 3]> = (0..12).map(|i| [i, 2 * i, 3 * i]).collect();
        let mut ply_le = Vec::new();
        write_ply(&mut ply_le, &c, Some(&colors)).unwrap();
        let mut pcd_bin = Vec::new();
        write_pcd(&mut pcd_bin, &c).unwrap();
        let mut xyz = Vec::new();
        write_xyz(&mut xyz, &c).unwrap();
        let ply_ascii = b"ply\nformat ascii 1.0\nelement cam 1\nproperty list uchar float v\n\
            element vertex 3\nproperty double x\nproperty float y\nproperty float z\n\
            property list uchar int l\nproperty uchar r\nproperty float nx\nproperty float ny\n\
            property float nz\nelement face 1\nproperty list uchar int vertex_indices\n\
            end_header\n2 0.5 0.25\n1 2 3 2 4 5 200 0 0 1\n4 5 6 0 9 0 1 0\n7 8 9 1 1 1 1 0 0\n\
            3 0 1 2\n"
            .to_vec();
        let mut ply_be = b"ply\nformat binary_big_endian 1.0\nelement vertex 3\n\
            property float x\nproperty float y\nproperty float z\nproperty list uchar int l\n\
            property ushort s\nelement face 1\nproperty list uchar uint vertex_indices\n\
            end_header\n"
            .to_vec();
        for i in 0..3u8 {
            for v in [1.0f32, 2.0, 3.0] {
                ply_be.extend_from_slice(&(v * f32::from(i)).to_be_bytes());
            }
            ply_be.push(i);
            for k in 0..i32::from(i) {
                ply_be.extend_from_slice(&k.to_be_bytes());
            }
            ply_be.extend_from_slice(&7u16.to_be_bytes());
        }
        ply_be.push(3);
        for k in 0..3u32 {
            ply_be.extend_from_slice(&k.to_be_bytes());
        }
        // binary_compressed: x y z, 2 padding bytes, rgb; struct of arrays without padding.
        let mut soa = Vec::new();
        for k in 0..4 {
            for p in &c.points {
                let v = if k < 3 { p[k] } else { 0.5 };
                soa.extend_from_slice(&v.to_le_bytes());
            }
        }
        let packed = lzf::literal_only(&soa);
        let mut pcd_comp = "# .PCD v0.7\nVERSION 0.7\nFIELDS x y z _ rgb\nSIZE 4 4 4 1 4\nTYPE F F F U F\n\
             COUNT 1 1 1 2 1\nWIDTH 12\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS 12\n\
             DATA binary_compressed\n"
            .as_bytes()
            .to_vec();
        pcd_comp.extend_from_slice(&(packed.len() as u32).to_le_bytes());
        pcd_comp.extend_from_slice(&(soa.len() as u32).to_le_bytes());
        pcd_comp.extend_from_slice(&packed);
        vec![
            ("ply binary_little_endian", ply_le, 600),
            ("ply binary_big_endian", ply_be, 600),
            ("ply ascii", ply_ascii, 600),
            ("pcd binary", pcd_bin, 500),
            ("pcd binary_compressed", pcd_comp, 600),
            ("pcd ascii bun0", fs::read(BUN0).unwrap(), 300),
            ("pcd binary_compressed milk", fs::read(MILK).unwrap(), 200),
            ("xyz", xyz, 500),
        ]
    }

    #[test]
    fn seeded_byte_mutations_never_panic() {
        let formats = [None, Some(CloudFormat::Ply), Some(CloudFormat::Pcd), Some(CloudFormat::Xyz)];
        let (mut ok, mut err, mut total) = (0usize, 0usize, 0usize);
        for (b, (name, base, iterations)) in corpus().into_iter().enumerate() {
            // Every base file is valid before mutation.
            assert!(read_bytes(&base, None).is_ok() || name == "xyz", "{name}");
            let mut rng = Rng::new(0x5EED_0000 + b as u64);
            for it in 0..iterations {
                let m = mutate(&mut rng, &base);
                for format in formats {
                    let r = std::panic::catch_unwind(|| read_bytes(&m, format));
                    match r {
                        Ok(Ok(_)) => ok += 1,
                        Ok(Err(e)) => {
                            assert!(!e.to_string().is_empty());
                            err += 1;
                        }
                        Err(_) => panic!("{name}: iteration {it} with {format:?} panicked"),
                    }
                }
                total += 1;
            }
        }
        eprintln!("{total} mutated files: {ok} parses ok, {err} typed errors");
        assert!(total >= 3000, "{total}");
        assert!(ok > 1000 && err > 1000, "ok {ok} err {err}");
    }

    /// The release-mode budget: a 1.5M-point `x y z nx ny nz` binary PLY in well under 100 ms.
    /// Run with `cargo test --release --lib io::tests::load_1_5m -- --ignored --nocapture`.
    #[test]
    #[ignore = "timing benchmark; run in release with --ignored --nocapture"]
    fn load_1_5m_point_binary_ply() {
        let c = cloud(1_500_000, true, 1);
        let mut bytes = Vec::new();
        write_ply(&mut bytes, &c, None).unwrap();
        let dir = TempDir::new("bench");
        let path = dir.0.join("big.ply");
        fs::write(&path, &bytes).unwrap();
        let time = |f: &dyn Fn() -> LoadedCloud| {
            (0..7)
                .map(|_| {
                    let t = Instant::now();
                    let got = f();
                    let dt = t.elapsed().as_secs_f64() * 1e3;
                    assert_eq!(got.cloud.len(), 1_500_000);
                    dt
                })
                .fold(f64::INFINITY, f64::min)
        };
        let mem = time(&|| read_bytes(&bytes, Some(CloudFormat::Ply)).unwrap());
        let file = time(&|| read_file(&path).unwrap());
        eprintln!(
            "1.5M-point binary PLY ({} MB): read_bytes {mem:.1} ms, read_file {file:.1} ms \
             (best of 7, {} rayon threads)",
            bytes.len() / 1_000_000,
            rayon::current_num_threads()
        );
        assert_eq!(read_bytes(&bytes, None).unwrap().cloud, c);
        if !cfg!(debug_assertions) {
            assert!(mem < 100.0 && file < 100.0);
        }
    }
}
