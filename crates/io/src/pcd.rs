//! PCD (PCL's Point Cloud Data): reading v0.5 / v0.7 with `DATA ascii`, `binary` and
//! `binary_compressed`, and binary v0.7 writing.
//!
//! Fields `x y z` (any numeric type, usually `F 4`) and, when all three are present,
//! `normal_x normal_y normal_z` are read; every other field (`rgb`, `curvature`, `_` padding,
//! `COUNT > 1` arrays) is skipped. `binary` records are row-major and little-endian;
//! `binary_compressed` is PCL's layout: `u32` compressed size, `u32` uncompressed size, then
//! LZF data holding each non-padding field for all points in turn (struct of arrays).

use std::io::Write;

use super::lzf;
use super::{
    checked_normals, decode_columns, flush_chunk, parse_f32, parse_f64, show, CloudIoError, Column, Layout, LineCursor,
    Raw, Scalar,
};
use grindvis_core::cloud::PointCloud;

const FMT: &str = "PCD";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum DataKind {
    Ascii,
    Binary,
    Compressed,
}

#[derive(Debug)]
struct Field {
    name: String,
    ty: Scalar,
    count: usize,
}

impl Field {
    fn bytes(&self) -> Option<usize> {
        self.ty.size().checked_mul(self.count)
    }
}

#[derive(Debug)]
struct Header {
    fields: Vec<Field>,
    points: usize,
    kind: DataKind,
    /// Offset of the first data byte (just past the `DATA` line).
    data_start: usize,
    /// Line number of the `DATA` line.
    data_line: usize,
    /// `WIDTH` when `HEIGHT` > 1: an organized capture of `HEIGHT` rows.
    organized_width: Option<u32>,
}

fn header_err(line: usize, message: impl Into<String>) -> CloudIoError {
    CloudIoError::Header { format: FMT, line, message: message.into() }
}

fn parse_list<T: std::str::FromStr>(words: &[&str], line: usize, key: &str) -> Result<Vec<T>, CloudIoError> {
    words
        .iter()
        .map(|w| {
            w.parse::<T>().map_err(|_| {
                header_err(line, format!("{key} value '{}' is not a non-negative integer", show(w.as_bytes())))
            })
        })
        .collect()
}

fn parse_one(words: &[&str], line: usize, key: &str) -> Result<u64, CloudIoError> {
    match words {
        [w] => parse_list::<u64>(&[w], line, key).map(|v| v.first().copied().unwrap_or(0)),
        _ => Err(header_err(line, format!("{key} needs exactly one value"))),
    }
}

fn scalar(ty: &str, size: usize) -> Option<Scalar> {
    Some(match (ty, size) {
        ("I", 1) => Scalar::I8,
        ("I", 2) => Scalar::I16,
        ("I", 4) => Scalar::I32,
        ("I", 8) => Scalar::I64,
        ("U", 1) => Scalar::U8,
        ("U", 2) => Scalar::U16,
        ("U", 4) => Scalar::U32,
        ("U", 8) => Scalar::U64,
        ("F", 4) => Scalar::F32,
        ("F", 8) => Scalar::F64,
        _ => return None,
    })
}

fn parse_header(data: &[u8]) -> Result<Header, CloudIoError> {
    let mut lc = LineCursor::new(data);
    let mut names: Option<(Vec<String>, usize)> = None;
    let mut sizes: Option<(Vec<usize>, usize)> = None;
    let mut types: Option<(Vec<String>, usize)> = None;
    let mut counts: Option<(Vec<usize>, usize)> = None;
    let (mut width, mut height, mut points) = (None, None, None);
    let kind = loop {
        let Some(raw) = lc.next_line() else {
            return Err(header_err(lc.line(), "the header ends without a DATA line"));
        };
        let line = lc.line();
        let text = String::from_utf8_lossy(raw);
        let text = text.trim();
        if text.is_empty() || text.starts_with('#') {
            continue;
        }
        let mut words = text.split_ascii_whitespace();
        let key = words.next().unwrap_or_default().to_ascii_uppercase();
        let rest: Vec<&str> = words.collect();
        match key.as_str() {
            "VERSION" | "VIEWPOINT" => {}
            "FIELDS" | "COLUMNS" => {
                if rest.is_empty() {
                    return Err(header_err(line, "FIELDS lists no fields"));
                }
                names = Some((rest.iter().map(|s| (*s).to_owned()).collect(), line));
            }
            "SIZE" => sizes = Some((parse_list(&rest, line, "SIZE")?, line)),
            "TYPE" => types = Some((rest.iter().map(|s| s.to_ascii_uppercase()).collect(), line)),
            "COUNT" => counts = Some((parse_list(&rest, line, "COUNT")?, line)),
            "WIDTH" => width = Some(parse_one(&rest, line, "WIDTH")?),
            "HEIGHT" => height = Some(parse_one(&rest, line, "HEIGHT")?),
            "POINTS" => points = Some((parse_one(&rest, line, "POINTS")?, line)),
            "DATA" => match rest.first().map(|s| s.to_ascii_lowercase()).as_deref() {
                Some("ascii") => break DataKind::Ascii,
                Some("binary") => break DataKind::Binary,
                Some("binary_compressed") => break DataKind::Compressed,
                other => {
                    return Err(header_err(
                        line,
                        format!(
                            "DATA '{}' unknown (expected ascii, binary or binary_compressed)",
                            show(other.unwrap_or_default().as_bytes())
                        ),
                    ))
                }
            },
            // Unknown keys are ignored, as PCL does.
            _ => {}
        }
    };
    let data_line = lc.line();
    let (names, _) = names.ok_or(CloudIoError::MissingField { format: FMT, field: "FIELDS" })?;
    let (sizes, size_line) = sizes.ok_or(CloudIoError::MissingField { format: FMT, field: "SIZE" })?;
    let (types, type_line) = types.ok_or(CloudIoError::MissingField { format: FMT, field: "TYPE" })?;
    let (counts, count_line) = counts.unwrap_or_else(|| (vec![1; names.len()], 0));
    for (len, key, line) in
        [(sizes.len(), "SIZE", size_line), (types.len(), "TYPE", type_line), (counts.len(), "COUNT", count_line)]
    {
        if len != names.len() {
            return Err(header_err(line, format!("{key} has {len} entries but FIELDS has {}", names.len())));
        }
    }
    let mut fields = Vec::with_capacity(names.len());
    for (((name, &size), ty), &count) in names.into_iter().zip(&sizes).zip(&types).zip(&counts) {
        let ty = scalar(ty, size).ok_or_else(|| {
            header_err(
                type_line,
                format!(
                    "field '{name}': TYPE {} with SIZE {size} is not supported \
                     (I/U take 1, 2, 4 or 8 bytes, F takes 4 or 8)",
                    show(ty.as_bytes())
                ),
            )
        })?;
        if count == 0 {
            return Err(header_err(count_line, format!("field '{name}' has COUNT 0 (must be at least 1)")));
        }
        fields.push(Field { name, ty, count });
    }
    let from_dims = width.map(|w| w.saturating_mul(height.unwrap_or(1)));
    let points = match (points, from_dims) {
        (Some((p, line)), Some(d)) if p != d => {
            return Err(header_err(
                line,
                format!(
                    "POINTS {p} disagrees with WIDTH × HEIGHT = {d} ({} × {})",
                    width.unwrap_or(0),
                    height.unwrap_or(1)
                ),
            ))
        }
        (Some((p, _)), _) => p,
        (None, Some(d)) => d,
        (None, None) => return Err(CloudIoError::MissingField { format: FMT, field: "POINTS" }),
    };
    let points = usize::try_from(points).map_err(|_| header_err(data_line, format!("POINTS {points} is too large")))?;
    let organized_width = match (width, height) {
        (Some(w), Some(h)) if h > 1 => u32::try_from(w).ok(),
        _ => None,
    };
    Ok(Header { fields, points, kind, data_start: lc.pos(), data_line, organized_width })
}

/// Indices into `fields` of `x y z` and (all three or none) `normal_x normal_y normal_z`.
fn wanted(fields: &[Field]) -> Result<([usize; 3], Option<[usize; 3]>), CloudIoError> {
    let find = |n: &str| fields.iter().position(|f| f.name == n);
    let mut xyz = [0; 3];
    for (slot, name) in xyz.iter_mut().zip(["x", "y", "z"]) {
        *slot = find(name).ok_or(CloudIoError::MissingField { format: FMT, field: name })?;
    }
    let normals = match (find("normal_x"), find("normal_y"), find("normal_z")) {
        (Some(a), Some(b), Some(c)) => Some([a, b, c]),
        _ => None,
    };
    Ok((xyz, normals))
}

/// The point count a PCD header declares.
pub(crate) fn declared_points(data: &[u8]) -> Result<usize, CloudIoError> {
    parse_header(data).map(|h| h.points)
}

/// The `WIDTH` of an organized PCD file (`HEIGHT` > 1), if the header parses.
pub(crate) fn organized_width(data: &[u8]) -> Option<u32> {
    parse_header(data).ok().and_then(|h| h.organized_width)
}

/// Reads the points of a PCD file.
pub(crate) fn read(data: &[u8]) -> Result<Raw, CloudIoError> {
    let header = parse_header(data)?;
    let (xyz, normals) = wanted(&header.fields)?;
    let too_big = || header_err(header.data_line, "the declared record size overflows");
    match header.kind {
        DataKind::Ascii => read_ascii(data, &header, xyz, normals),
        DataKind::Binary => {
            // Row-major records: the offset of a field is the size of those before it.
            let mut offsets = Vec::with_capacity(header.fields.len());
            let mut stride = 0usize;
            for f in &header.fields {
                offsets.push(stride);
                stride = f.bytes().and_then(|b| stride.checked_add(b)).ok_or_else(too_big)?;
            }
            let needed = (header.points as u64).saturating_mul(stride as u64);
            let actual = data.len().saturating_sub(header.data_start) as u64;
            if needed > actual {
                return Err(CloudIoError::Truncated { format: FMT, expected_bytes: needed, actual_bytes: actual });
            }
            let col = |i: usize| Column {
                base: header.data_start.saturating_add(offsets.get(i).copied().unwrap_or(0)),
                stride,
                ty: header.fields.get(i).map_or(Scalar::F32, |f| f.ty),
            };
            let layout = Layout { xyz: xyz.map(col), normals: normals.map(|n| n.map(col)), big_endian: false };
            decode_columns(FMT, data, header.data_start, header.points, &layout)
        }
        DataKind::Compressed => read_compressed(data, &header, xyz, normals),
    }
}

fn read_compressed(
    data: &[u8],
    header: &Header,
    xyz: [usize; 3],
    normals: Option<[usize; 3]>,
) -> Result<Raw, CloudIoError> {
    let start = header.data_start;
    let truncated = |expected: u64| CloudIoError::Truncated {
        format: FMT,
        expected_bytes: expected,
        actual_bytes: data.len().saturating_sub(start) as u64,
    };
    let word = |at: usize| data.get(at..at + 4).and_then(|b| <[u8; 4]>::try_from(b).ok()).map(u32::from_le_bytes);
    let (Some(compressed), Some(uncompressed)) = (word(start), word(start + 4)) else {
        return Err(truncated(8));
    };
    let compressed = compressed as usize;
    let uncompressed = uncompressed as usize;
    let body =
        data.get(start + 8..).and_then(|d| d.get(..compressed)).ok_or_else(|| truncated(8 + compressed as u64))?;
    // Struct of arrays over the non-padding fields: field j starts at n × (sizes before j).
    let n = header.points;
    let mut bases = vec![None; header.fields.len()];
    let mut soa = 0usize;
    for (f, base) in header.fields.iter().zip(&mut bases) {
        if f.name == "_" {
            continue;
        }
        let bytes = f.bytes();
        *base = Some((n.checked_mul(soa), bytes));
        soa = bytes
            .and_then(|b| soa.checked_add(b))
            .ok_or_else(|| header_err(header.data_line, "the declared record size overflows"))?;
    }
    let data_err =
        |message: String| CloudIoError::Data { format: FMT, byte_offset: Some(start as u64), line: None, message };
    let expected = n.checked_mul(soa).ok_or_else(|| data_err(format!("{n} points × {soa} bytes overflows")))?;
    if uncompressed < expected {
        return Err(data_err(format!(
            "binary_compressed block declares {uncompressed} uncompressed bytes, \
             but {n} points × {soa} bytes need {expected}"
        )));
    }
    if uncompressed > compressed.saturating_mul(lzf::MAX_EXPANSION) {
        return Err(data_err(format!(
            "binary_compressed block declares {uncompressed} uncompressed bytes, more than \
             {compressed} LZF bytes can hold"
        )));
    }
    let buf = lzf::decompress(body, uncompressed).map_err(|e| data_err(e.to_string()))?;
    if buf.len() != uncompressed {
        return Err(data_err(format!(
            "binary_compressed block decompressed to {} bytes, the header declares {uncompressed}",
            buf.len()
        )));
    }
    let col = |i: usize| -> Result<Column, CloudIoError> {
        match (bases.get(i), header.fields.get(i)) {
            (Some(Some((Some(base), Some(stride)))), Some(f)) => Ok(Column { base: *base, stride: *stride, ty: f.ty }),
            _ => Err(header_err(header.data_line, "a coordinate field cannot be padding ('_')")),
        }
    };
    let [x, y, z] = xyz;
    let layout = Layout {
        xyz: [col(x)?, col(y)?, col(z)?],
        normals: match normals {
            Some([a, b, c]) => Some([col(a)?, col(b)?, col(c)?]),
            None => None,
        },
        big_endian: false,
    };
    decode_columns(FMT, &buf, 0, n, &layout)
}

fn read_ascii(data: &[u8], header: &Header, xyz: [usize; 3], normals: Option<[usize; 3]>) -> Result<Raw, CloudIoError> {
    // Token index of each field's first value, and the number of values per line.
    let mut first = Vec::with_capacity(header.fields.len());
    let mut per_line = 0usize;
    for f in &header.fields {
        first.push(per_line);
        per_line = per_line
            .checked_add(f.count)
            .ok_or_else(|| header_err(header.data_line, "the declared COUNT values overflow"))?;
    }
    let wanted: Vec<(usize, usize)> =
        xyz.iter().chain(normals.iter().flatten()).enumerate().map(|(slot, &fi)| (slot, fi)).collect();
    let rest = data.get(header.data_start..).unwrap_or_default();
    let cap = header.points.min(rest.len() / per_line.saturating_mul(2).saturating_sub(1).max(1) + 1);
    let mut points = Vec::with_capacity(cap);
    let mut out_normals = normals.map(|_| Vec::with_capacity(cap));
    let mut lc = LineCursor::new(rest);
    let mut tokens: Vec<&[u8]> = Vec::with_capacity(per_line.min(1024));
    while points.len() < header.points {
        let Some(raw) = lc.next_line() else {
            return Err(CloudIoError::Data {
                format: FMT,
                byte_offset: None,
                line: Some(header.data_line + lc.line()),
                message: format!("the data ends after {} of {} points", points.len(), header.points),
            });
        };
        let line = header.data_line + lc.line();
        tokens.clear();
        tokens.extend(raw.split(|b| b.is_ascii_whitespace()).filter(|t| !t.is_empty()));
        if tokens.is_empty() {
            continue;
        }
        if tokens.len() != per_line {
            return Err(CloudIoError::Data {
                format: FMT,
                byte_offset: None,
                line: Some(line),
                message: format!(
                    "point {} has {} values but the header declares {per_line} per point",
                    points.len(),
                    tokens.len()
                ),
            });
        }
        let mut v = [f32::NAN; 6];
        for &(slot, fi) in &wanted {
            let (Some(f), Some(tok)) = (header.fields.get(fi), first.get(fi).and_then(|&t| tokens.get(t))) else {
                continue;
            };
            let value = if f.ty == Scalar::F32 { parse_f32(tok) } else { parse_f64(tok).map(|x| x as f32) };
            let value = value.ok_or_else(|| CloudIoError::Data {
                format: FMT,
                byte_offset: None,
                line: Some(line),
                message: format!("'{}' is not a number (field '{}')", show(tok), f.name),
            })?;
            if let Some(o) = v.get_mut(slot) {
                *o = value;
            }
        }
        let [x, y, z, a, b, c] = v;
        points.push([x, y, z]);
        if let Some(ns) = &mut out_normals {
            ns.push([a, b, c]);
        }
    }
    Ok(Raw { points, normals: out_normals })
}

/// Writes `cloud` as binary PCD v0.7: fields `x y z` (`F 4`), plus
/// `normal_x normal_y normal_z` when the cloud has normals; `WIDTH` = points, `HEIGHT 1`.
///
/// # Errors
/// [`CloudIoError::LengthMismatch`] when the normals do not have one entry per point,
/// [`CloudIoError::Write`] when the writer fails.
pub fn write_pcd(w: &mut impl Write, cloud: &PointCloud) -> Result<(), CloudIoError> {
    let normals = checked_normals(cloud)?;
    let n = cloud.points.len();
    let header = if normals.is_some() {
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\n\
             FIELDS x y z normal_x normal_y normal_z\nSIZE 4 4 4 4 4 4\nTYPE F F F F F F\n\
             COUNT 1 1 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n\
             DATA binary\n"
        )
    } else {
        format!(
            "# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z\n\
             SIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nWIDTH {n}\nHEIGHT 1\n\
             VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA binary\n"
        )
    };
    let mut buf = header.into_bytes();
    for (i, p) in cloud.points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(nv) = normals.and_then(|ns| ns.get(i)) {
            for v in nv {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        flush_chunk(w, &mut buf, false)?;
    }
    flush_chunk(w, &mut buf, true)
}

#[cfg(test)]
mod tests;
