//! A parallel decoder of one E57 scan's binary section (ASTM E2807 §9: the compressed-vector
//! section, its data packets and their bit-packed bytestreams), for the scans a 3D camera
//! writes: Cartesian or spherical coordinates as floats or (scaled) integers, invalid
//! states, intensity, row and column indices.
//!
//! The `e57` crate decodes a record at a time through queues (~120 ns per point); here the
//! pages' CRC-32C checks run in parallel, one walk over the packet headers gathers each
//! field's bytestream, and the records are decoded in parallel chunks by random access into
//! the streams (value `k` of a field `b` bits wide starts at bit `k·b`). The result is the
//! same as the crate's simple reader with spherical-to-Cartesian conversion and intensity
//! normalisation, which the tests check. Whatever this decoder does not recognise — a field
//! beyond those above, an index or ignored packet, a packet or section the crate would not
//! accept, a stream shorter than its records, an invalid state or flag out of range, a row
//! or column beyond `i32` — makes it return `None`, and the crate's reader decodes the scan
//! (and words its error).

use e57::{PointCloud, RecordDataType, RecordName, RecordValue};
use grindvis_core::cloud::organized::PixelGrid;
use rayon::prelude::*;

/// Bytes of the CRC at the end of every page.
const CHECKSUM: usize = 4;
/// Records decoded per parallel task.
const CHUNK: usize = 1 << 14;

/// The decoded scan: its valid, finite points (mm), the normalised intensity per point when
/// the prototype has one, the pixel grid when it has row and column indices that form one;
/// `dropped` counts the other records.
pub(super) struct Columns {
    pub points: Vec<[f32; 3]>,
    pub intensity: Option<Vec<f32>>,
    pub grid: Option<PixelGrid>,
    pub dropped: usize,
}

/// The file's bytes read through its pages: logical offsets skip each page's checksum.
struct Paged<'a> {
    bytes: &'a [u8],
    page: usize,
}

impl Paged<'_> {
    fn payload(&self) -> usize {
        self.page - CHECKSUM
    }

    fn logical(&self, physical: u64) -> Option<usize> {
        let p = usize::try_from(physical).ok()?;
        (p % self.page < self.payload()).then(|| p / self.page * self.payload() + p % self.page)
    }

    fn logical_len(&self) -> usize {
        self.bytes.len() / self.page * self.payload()
    }

    /// Appends `len` logical bytes from `at` to `out`; `false` past the end.
    fn read_into(&self, mut at: usize, mut len: usize, out: &mut Vec<u8>) -> bool {
        if at.checked_add(len).is_none_or(|end| end > self.logical_len()) {
            return false;
        }
        while len > 0 {
            let (page, within) = (at / self.payload(), at % self.payload());
            let n = (self.payload() - within).min(len);
            let start = page * self.page + within;
            out.extend_from_slice(&self.bytes[start..start + n]);
            at += n;
            len -= n;
        }
        true
    }

    fn read<const N: usize>(&self, at: usize) -> Option<[u8; N]> {
        let mut v = Vec::with_capacity(N);
        self.read_into(at, N, &mut v).then(|| v.try_into().ok()).flatten()
    }

    /// Whether the pages holding logical bytes `from..to` carry their right CRC-32C (stored
    /// big-endian, as every E57 writer does).
    fn pages_ok(&self, from: usize, to: usize) -> bool {
        let pages = self.bytes.len() / self.page;
        let (first, last) = (from / self.payload(), to.div_ceil(self.payload()).min(pages));
        (first..last).into_par_iter().all(|p| {
            let page = &self.bytes[p * self.page..(p + 1) * self.page];
            let (data, crc) = page.split_at(self.payload());
            crc32c::crc32c(data).to_be_bytes() == crc
        })
    }
}

/// How one field's values come out of its bytestream.
#[derive(Clone, Copy)]
enum Kind {
    Single,
    Double,
    /// `bits` wide, value = (min + raw) · scale + offset (scale 1, offset 0 for integers).
    Packed {
        bits: u32,
        min: i64,
        scale: f64,
        offset: f64,
    },
}

/// One field: its kind and its whole bytestream.
struct Field {
    kind: Kind,
    stream: Vec<u8>,
}

impl Kind {
    /// Bits a value takes in the stream.
    fn bits(self) -> u64 {
        match self {
            Kind::Single => 32,
            Kind::Double => 64,
            Kind::Packed { bits, .. } => u64::from(bits),
        }
    }
}

impl Field {
    /// Values `range` into `out` (cleared first), as the crate's `RecordValue::to_f64`
    /// gives them; the stream holds them (checked by [`read_scan`]).
    fn decode(&self, range: std::ops::Range<usize>, out: &mut Vec<f64>) {
        out.clear();
        match self.kind {
            Kind::Single => out.extend(
                self.stream[4 * range.start..4 * range.end]
                    .chunks_exact(4)
                    .map(|b| f64::from(f32::from_le_bytes([b[0], b[1], b[2], b[3]]))),
            ),
            Kind::Double => out.extend(
                self.stream[8 * range.start..8 * range.end]
                    .chunks_exact(8)
                    .map(|b| f64::from_le_bytes([b[0], b[1], b[2], b[3], b[4], b[5], b[6], b[7]])),
            ),
            Kind::Packed { bits: 0, min, scale, offset } => out.resize(range.len(), min as f64 * scale + offset),
            Kind::Packed { bits, min, scale, offset } => {
                let (m, s) = (mask(bits), &self.stream);
                out.extend(range.map(|k| {
                    let bit = k as u64 * u64::from(bits);
                    let (start, shift) = ((bit / 8) as usize, (bit % 8) as u32);
                    let raw = if bits + shift <= 64 && start + 8 <= s.len() {
                        let w: [u8; 8] = s[start..start + 8].try_into().unwrap_or_default();
                        (u64::from_le_bytes(w) >> shift) & m
                    } else {
                        let end = ((bit + u64::from(bits)).div_ceil(8) as usize).min(s.len());
                        let mut w = [0u8; 16];
                        w[..end - start].copy_from_slice(&s[start..end]);
                        (u128::from_le_bytes(w) >> shift) as u64 & m
                    };
                    (i128::from(min) + i128::from(raw)) as i64 as f64 * scale + offset
                }));
            }
        }
    }
}

fn mask(bits: u32) -> u64 {
    if bits >= 64 {
        u64::MAX
    } else {
        (1u64 << bits) - 1
    }
}

fn kind(t: &RecordDataType) -> Option<Kind> {
    let bits = |min: i64, max: i64| {
        let range = i128::from(max) - i128::from(min);
        if range < 0 {
            None
        } else if range == 0 {
            Some(0)
        } else {
            Some(range.ilog2() + 1)
        }
    };
    Some(match *t {
        RecordDataType::Single { .. } => Kind::Single,
        RecordDataType::Double { .. } => Kind::Double,
        RecordDataType::Integer { min, max } => Kind::Packed { bits: bits(min, max)?, min, scale: 1.0, offset: 0.0 },
        RecordDataType::ScaledInteger { min, max, scale, offset } => {
            Kind::Packed { bits: bits(min, max)?, min, scale, offset }
        }
    })
}

/// The intensity normalisation of the crate's simple reader: the point cloud's intensity
/// limits, else the field type's range; value ↦ (clamp(v) − min) / (max − min).
fn intensity_range(pc: &PointCloud, t: &RecordDataType) -> Option<(f64, f64)> {
    let limits = pc.intensity_limits.as_ref().and_then(|l| match (&l.intensity_min, &l.intensity_max) {
        (Some(RecordValue::Double(a)), Some(RecordValue::Double(b))) => Some((*a, *b)),
        (Some(RecordValue::Single(a)), Some(RecordValue::Single(b))) => Some((f64::from(*a), f64::from(*b))),
        (Some(RecordValue::Integer(a)), Some(RecordValue::Integer(b))) => Some((*a as f64, *b as f64)),
        _ => None,
    });
    let (min, max) = limits.unwrap_or(match *t {
        RecordDataType::Single { min, max } => (f64::from(min.unwrap_or(f32::MIN)), f64::from(max.unwrap_or(f32::MAX))),
        RecordDataType::Double { min, max } => (min.unwrap_or(f64::MIN), max.unwrap_or(f64::MAX)),
        RecordDataType::ScaledInteger { min, max, scale, offset } => {
            (min as f64 * scale + offset, max as f64 * scale + offset)
        }
        RecordDataType::Integer { min, max } => (min as f64, max as f64),
    });
    (max >= min).then_some((min, max))
}

/// Each prototype field's whole bytestream, from the packets of the section at `offset`
/// (physical), until every field holds `records` values.
fn streams(paged: &Paged<'_>, offset: u64, kinds: &[Kind], records: usize) -> Option<Vec<Vec<u8>>> {
    let header = paged.logical(offset)?;
    let h: [u8; 32] = paged.read(header)?;
    if h[0] != 1 {
        return None;
    }
    let section_len = usize::try_from(u64::from_le_bytes(h[8..16].try_into().ok()?)).ok()?;
    let mut at = paged.logical(u64::from_le_bytes(h[16..24].try_into().ok()?))?;
    // As the crate requires: an aligned section whose data follows its header.
    if section_len % 4 != 0 || at < header + 32 {
        return None;
    }
    let end = header.checked_add(section_len)?.min(paged.logical_len());
    let need: Vec<usize> = kinds
        .iter()
        .map(|k| usize::try_from((records as u64).checked_mul(k.bits())?.div_ceil(8)).ok())
        .collect::<Option<_>>()?;
    // One walk over the packet headers finds each stream's pieces; the copies then run in
    // parallel, a stream each.
    let n = kinds.len();
    let mut pieces: Vec<Vec<(usize, usize)>> = vec![Vec::new(); n];
    let mut have = vec![0usize; n];
    let mut sizes = vec![0usize; n];
    while have.iter().zip(&need).any(|(&h, &want)| h < want) {
        if at + 4 > end {
            return None;
        }
        let head: [u8; 4] = paged.read(at)?;
        let len = usize::from(u16::from_le_bytes([head[2], head[3]])) + 1;
        if len % 4 != 0 {
            return None;
        }
        match head[0] {
            // Index and ignored packets are for the crate's reader (capture writers put none
            // among the data).
            1 => {
                let count: [u8; 2] = paged.read(at + 4)?;
                if usize::from(u16::from_le_bytes(count)) != n {
                    return None;
                }
                let mut raw = Vec::with_capacity(2 * n);
                if !paged.read_into(at + 6, 2 * n, &mut raw) {
                    return None;
                }
                for (s, b) in sizes.iter_mut().zip(raw.chunks_exact(2)) {
                    *s = usize::from(u16::from_le_bytes([b[0], b[1]]));
                }
                let mut pos = at + 6 + 2 * n;
                // The crate moves past a packet by its contents aligned to 4 bytes: the packet
                // must be exactly that long, and inside the section.
                let used = 6 + 2 * n + sizes.iter().sum::<usize>();
                if used.div_ceil(4) * 4 != len || at + len > end {
                    return None;
                }
                for ((p, h), &s) in pieces.iter_mut().zip(&mut have).zip(&sizes) {
                    if s > 0 {
                        p.push((pos, s));
                    }
                    *h += s;
                    pos += s;
                }
            }
            _ => return None,
        }
        at += len;
    }
    if !paged.pages_ok(header, at) {
        return None;
    }
    pieces
        .par_iter()
        .zip(&have)
        .map(|(p, &total)| {
            let mut v = Vec::with_capacity(total);
            p.iter().all(|&(at, len)| paged.read_into(at, len, &mut v)).then_some(v)
        })
        .collect()
}

/// Decodes scan `pc` of the E57 file `bytes`, or `None` when it is not of the kind this
/// decoder reads (the caller then uses the crate's reader).
pub(super) fn read_scan(bytes: &[u8], pc: &PointCloud) -> Option<Columns> {
    let page = usize::try_from(u64::from_le_bytes(bytes.get(40..48)?.try_into().ok()?)).ok()?;
    if page <= CHECKSUM || page > 1 << 20 || bytes.len() % page != 0 {
        return None;
    }
    let paged = Paged { bytes, page };
    let records = usize::try_from(pc.records).ok()?;
    // A record takes at least a bit per coordinate: a larger count is not of this file
    // (constant, zero-bit fields would let the loop below run over it).
    if records > bytes.len().saturating_mul(8) / 3 {
        return None;
    }
    // The fields a capture carries; anything else (colour, time stamps, returns) is the
    // crate's, which checks them as it reads them.
    let known = [
        RecordName::CartesianX,
        RecordName::CartesianY,
        RecordName::CartesianZ,
        RecordName::CartesianInvalidState,
        RecordName::SphericalRange,
        RecordName::SphericalAzimuth,
        RecordName::SphericalElevation,
        RecordName::SphericalInvalidState,
        RecordName::Intensity,
        RecordName::IsIntensityInvalid,
        RecordName::RowIndex,
        RecordName::ColumnIndex,
    ];
    if pc.prototype.iter().any(|r| !known.contains(&r.name)) {
        return None;
    }
    let kinds: Vec<Kind> = pc.prototype.iter().map(|r| kind(&r.data_type)).collect::<Option<_>>()?;
    let find = |n: RecordName| pc.prototype.iter().position(|r| r.name == n);
    let cart = (find(RecordName::CartesianX), find(RecordName::CartesianY), find(RecordName::CartesianZ));
    let sph =
        (find(RecordName::SphericalRange), find(RecordName::SphericalAzimuth), find(RecordName::SphericalElevation));
    let cart = match cart {
        (Some(x), Some(y), Some(z)) => Some([x, y, z]),
        _ => None,
    };
    let sph = match sph {
        (Some(r), Some(a), Some(e)) => Some([r, a, e]),
        _ => None,
    };
    let (cart_invalid, sph_invalid) =
        (find(RecordName::CartesianInvalidState), find(RecordName::SphericalInvalidState));
    let intensity = find(RecordName::Intensity);
    let intensity_invalid = find(RecordName::IsIntensityInvalid);
    let norm = match intensity {
        Some(i) => Some(intensity_range(pc, &pc.prototype[i].data_type)?),
        None => None,
    };
    let cell = match (find(RecordName::RowIndex), find(RecordName::ColumnIndex)) {
        (Some(r), Some(c)) => Some((r, c)),
        _ => None,
    };
    if cart.is_none() && sph.is_none() {
        return None;
    }
    let fields: Vec<Field> = streams(&paged, pc.file_offset, &kinds, records)?
        .into_iter()
        .zip(&kinds)
        .map(|(stream, &kind)| Field { kind, stream })
        .collect();
    if fields.iter().any(|f| (f.stream.len() as u64) * 8 < records as u64 * f.kind.bits()) {
        return None;
    }
    // Each chunk decodes its records a field at a time, then assembles the points.
    let parts: Option<Vec<Part>> = (0..records.div_ceil(CHUNK))
        .into_par_iter()
        .map(|c| {
            let range = c * CHUNK..((c + 1) * CHUNK).min(records);
            let n = range.len();
            let column = |f: Option<usize>| {
                let mut v = Vec::with_capacity(n);
                if let Some(i) = f {
                    fields[i].decode(range.clone(), &mut v);
                }
                v
            };
            let states = |f: Option<usize>, present: bool| -> Option<Vec<f64>> {
                let v = match f {
                    Some(_) => column(f),
                    None => vec![if present { 0.0 } else { 2.0 }; n],
                };
                v.iter().all(|&s| matches!(s as i64, 0..=2)).then_some(v)
            };
            let cs = states(cart_invalid, cart.is_some())?;
            let ss = states(sph_invalid, sph.is_some())?;
            let [a, b, c3] = cart.map_or([None; 3], |f| f.map(Some)).map(column);
            let [r, az, el] = sph.map_or([None; 3], |f| f.map(Some)).map(column);
            let inten = column(intensity);
            let inten_bad = column(intensity_invalid);
            let (rows, cols) = match cell {
                Some((rf, cf)) => (column(Some(rf)), column(Some(cf))),
                None => (Vec::new(), Vec::new()),
            };
            // The crate checks the intensity flag of every record, dropped ones too.
            if intensity.is_some()
                && intensity_invalid.is_some()
                && !inten_bad.iter().all(|&v| matches!(v as i64, 0 | 1))
            {
                return None;
            }
            let mut part = Part::with_capacity(n, intensity.is_some(), cell.is_some());
            for k in 0..n {
                let xyz = if cart.is_some() && cs[k] as i64 == 0 {
                    [a[k], b[k], c3[k]]
                } else if sph.is_some() && ss[k] as i64 == 0 {
                    let ce = el[k].cos();
                    [r[k] * ce * az[k].cos(), r[k] * ce * az[k].sin(), r[k] * el[k].sin()]
                } else {
                    part.dropped += 1;
                    continue;
                };
                let p = xyz.map(|v| (v * super::MM_PER_M) as f32);
                if !p.iter().all(|v| v.is_finite()) {
                    part.dropped += 1;
                    continue;
                }
                part.points.push(p);
                if let Some((lo, hi)) = norm {
                    let bad = if intensity_invalid.is_some() { inten_bad[k] as i64 } else { 0 };
                    part.intensity.push(if bad == 0 {
                        ((inten[k].clamp(lo, hi) - lo) * (1.0 / (hi - lo))) as f32
                    } else {
                        f32::NAN
                    });
                }
                if cell.is_some() {
                    part.cell(rows[k] as i64, cols[k] as i64);
                }
            }
            // Indices beyond `i32` are the crate's to judge (its grid works in `i64`).
            (cell.is_none() || part.cells.is_some()).then_some(part)
        })
        .collect();
    let parts = parts?;
    Some(assemble(&parts, intensity.is_some(), cell.is_some()))
}

/// One chunk's records, decoded.
struct Part {
    points: Vec<[f32; 3]>,
    intensity: Vec<f32>,
    /// (row, column) per point; `None` once one is beyond `i32` (the scan is then left to
    /// the crate's reader).
    cells: Option<Vec<[i32; 2]>>,
    /// The smallest and largest row and column seen.
    bounds: [i64; 4],
    dropped: usize,
}

impl Part {
    fn with_capacity(n: usize, intensity: bool, cells: bool) -> Self {
        Self {
            points: Vec::with_capacity(n),
            intensity: Vec::with_capacity(if intensity { n } else { 0 }),
            cells: cells.then(|| Vec::with_capacity(n)),
            bounds: [i64::MAX, i64::MIN, i64::MAX, i64::MIN],
            dropped: 0,
        }
    }

    fn cell(&mut self, r: i64, c: i64) {
        let (Some(cells), Ok(r32), Ok(c32)) = (self.cells.as_mut(), i32::try_from(r), i32::try_from(c)) else {
            self.cells = None;
            return;
        };
        cells.push([r32, c32]);
        let b = &mut self.bounds;
        (b[0], b[1], b[2], b[3]) = (b[0].min(r), b[1].max(r), b[2].min(c), b[3].max(c));
    }
}

/// `src`'s pieces mapped by `f` into one vector, in order, a piece per parallel task.
fn concat_map<S: Sync, T: Copy + Default + Send>(src: &[&[S]], f: impl Fn(&S) -> T + Sync) -> Vec<T> {
    let mut out = vec![T::default(); src.iter().map(|s| s.len()).sum()];
    let mut rest = &mut out[..];
    let mut dst = Vec::with_capacity(src.len());
    for s in src {
        let (a, b) = rest.split_at_mut(s.len());
        dst.push(a);
        rest = b;
    }
    dst.into_par_iter().zip(src.par_iter()).for_each(|(d, s)| {
        for (o, x) in d.iter_mut().zip(s.iter()) {
            *o = f(x);
        }
    });
    out
}

/// The chunks joined: points, intensities, and the pixel grid of the (row, column) indices
/// when they form one (as [`super::grid_of`] decides for the crate's reader).
fn assemble(parts: &[Part], intensity: bool, cells: bool) -> Columns {
    let points = concat_map(&parts.iter().map(|p| &p.points[..]).collect::<Vec<_>>(), |&p| p);
    let intensity = intensity.then(|| concat_map(&parts.iter().map(|p| &p.intensity[..]).collect::<Vec<_>>(), |&i| i));
    let grid = if cells { grid(parts, points.len()) } else { None };
    Columns { points, intensity, grid, dropped: parts.iter().map(|p| p.dropped).sum() }
}

fn grid(parts: &[Part], n: usize) -> Option<PixelGrid> {
    let b = parts.iter().fold([i64::MAX, i64::MIN, i64::MAX, i64::MIN], |a, p| {
        [a[0].min(p.bounds[0]), a[1].max(p.bounds[1]), a[2].min(p.bounds[2]), a[3].max(p.bounds[3])]
    });
    if n == 0 || b[0] < 0 || b[2] < 0 {
        return None;
    }
    let width = u32::try_from(b[3] - b[2] + 1).ok()?;
    let height = u32::try_from(b[1] - b[0] + 1).ok()?;
    // Every (row, column) lies in the bounds, so every pixel index is below width × height.
    u32::try_from(u64::from(width) * u64::from(height)).ok()?;
    let cells: Vec<&[[i32; 2]]> = parts.iter().map(|p| p.cells.as_deref()).collect::<Option<_>>()?;
    let (r0, c0, w) = (b[0], b[2], i64::from(width));
    let pixel = concat_map(&cells, |&[r, col]| ((i64::from(r) - r0) * w + (i64::from(col) - c0)) as u32);
    PixelGrid::new(width, height, pixel)
}
