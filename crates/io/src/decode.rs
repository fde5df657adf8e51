//! The fixed-stride binary decoder PLY and PCD share, and the finite-point filter every
//! reader ends with.

use rayon::prelude::*;

use crate::{CloudFormat, CloudIoError, LoadedCloud};
use grindvis_core::cloud::organized::PixelGrid;
use grindvis_core::cloud::PointCloud;

/// Positions and (optional) normals as decoded, before non-finite points are dropped.
#[derive(Debug, Default)]
pub(crate) struct Raw {
    pub points: Vec<[f32; 3]>,
    pub normals: Option<Vec<[f32; 3]>>,
}

/// Drops every point whose position or normal has a non-finite component. With
/// `grid_width`, the points are an organized capture in row-major order: the dropped ones
/// become holes of its [`PixelGrid`].
pub(crate) fn finish(raw: Raw, format: CloudFormat, grid_width: Option<u32>) -> LoadedCloud {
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
    let n = points.len();
    let organized = grid_width.filter(|&w| w > 0 && n % w as usize == 0 && n / w as usize > 1);
    let mut pixel: Option<Vec<u32>> = organized.map(|_| (0..n as u32).collect());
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
        if let Some(px) = &mut pixel {
            let mut k = keep.iter();
            px.retain(|_| k.next().copied().unwrap_or(false));
        }
    }
    let grid = organized.zip(pixel).and_then(|(w, px)| PixelGrid::new(w, (n / w as usize) as u32, px));
    LoadedCloud {
        cloud: PointCloud { points, normals, curvature: None },
        dropped_non_finite: bad,
        format,
        grid,
        intensity: None,
        scan: None,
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
