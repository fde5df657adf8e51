//! PLY: reading (ascii, binary little- and big-endian) and binary little-endian writing.
//!
//! Only the `vertex` element is decoded: `x y z` (any numeric type, usually `float` or
//! `double`) and, when all three are present, `nx ny nz`. Every other property (scalars of
//! any type, `list` properties) is skipped by size; elements before `vertex` are skipped
//! properly, elements after it are not read at all.

use std::io::Write;

use super::{
    checked_normals, decode_columns, flush_chunk, parse_f32, parse_f64, read_scalar, show, CloudIoError, Column,
    Layout, LineCursor, Raw, Scalar,
};
use grindvis_core::cloud::PointCloud;

const FMT: &str = "PLY";

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Encoding {
    Ascii,
    Le,
    Be,
}

#[derive(Debug, Clone, Copy)]
enum Kind {
    Scalar(Scalar),
    List { count: Scalar, item: Scalar },
}

#[derive(Debug)]
struct Property {
    name: String,
    kind: Kind,
    line: usize,
}

#[derive(Debug)]
struct Element {
    name: String,
    count: u64,
    props: Vec<Property>,
}

#[derive(Debug)]
struct Header {
    encoding: Encoding,
    elements: Vec<Element>,
    /// Offset of the first data byte.
    data_start: usize,
    /// Number of header lines (the data starts on the next line, for ascii).
    lines: usize,
}

fn scalar_type(name: &str) -> Option<Scalar> {
    Some(match name {
        "char" | "int8" => Scalar::I8,
        "uchar" | "uint8" => Scalar::U8,
        "short" | "int16" => Scalar::I16,
        "ushort" | "uint16" => Scalar::U16,
        "int" | "int32" => Scalar::I32,
        "uint" | "uint32" => Scalar::U32,
        "float" | "float32" => Scalar::F32,
        "double" | "float64" => Scalar::F64,
        _ => return None,
    })
}

fn header_err(line: usize, message: impl Into<String>) -> CloudIoError {
    CloudIoError::Header { format: FMT, line, message: message.into() }
}

fn parse_header(data: &[u8]) -> Result<Header, CloudIoError> {
    let mut lc = LineCursor::new(data);
    match lc.next_line() {
        Some(l) if l.trim_ascii_end() == b"ply" => {}
        _ => return Err(header_err(1, "the first line must be 'ply'")),
    }
    let mut encoding = None;
    let mut elements: Vec<Element> = Vec::new();
    loop {
        let Some(raw) = lc.next_line() else {
            return Err(header_err(lc.line(), "the header ends without 'end_header'"));
        };
        let line = lc.line();
        let text = String::from_utf8_lossy(raw);
        let mut words = text.split_ascii_whitespace();
        match words.next() {
            None | Some("comment") | Some("obj_info") => {}
            Some("format") => {
                encoding = Some(match words.next() {
                    Some("ascii") => Encoding::Ascii,
                    Some("binary_little_endian") => Encoding::Le,
                    Some("binary_big_endian") => Encoding::Be,
                    Some(other) => {
                        return Err(header_err(
                            line,
                            format!(
                                "format '{}' unknown (expected ascii, binary_little_endian \
                                 or binary_big_endian)",
                                show(other.as_bytes())
                            ),
                        ))
                    }
                    None => return Err(header_err(line, "the format line names no encoding")),
                });
            }
            Some("element") => {
                let (Some(name), Some(count)) = (words.next(), words.next()) else {
                    return Err(header_err(line, "an element line needs a name and a count"));
                };
                let count = count.parse::<u64>().map_err(|_| {
                    header_err(
                        line,
                        format!(
                            "element '{}' count '{}' is not a non-negative integer",
                            show(name.as_bytes()),
                            show(count.as_bytes())
                        ),
                    )
                })?;
                elements.push(Element { name: name.to_owned(), count, props: Vec::new() });
            }
            Some("property") => {
                let Some(element) = elements.last_mut() else {
                    return Err(header_err(line, "a property line comes before any element"));
                };
                let Some(ty) = words.next() else {
                    return Err(header_err(line, "a property line needs a type and a name"));
                };
                let unknown = |t: &str| header_err(line, format!("property type '{}' unknown", show(t.as_bytes())));
                let kind = if ty == "list" {
                    let (Some(ct), Some(it)) = (words.next(), words.next()) else {
                        return Err(header_err(line, "a list property needs a count type, an item type and a name"));
                    };
                    let count = scalar_type(ct).ok_or_else(|| unknown(ct))?;
                    if !count.is_integer() {
                        return Err(header_err(line, format!("list count type '{ct}' must be an integer type")));
                    }
                    Kind::List { count, item: scalar_type(it).ok_or_else(|| unknown(it))? }
                } else {
                    Kind::Scalar(scalar_type(ty).ok_or_else(|| unknown(ty))?)
                };
                let Some(name) = words.next() else {
                    return Err(header_err(line, "the property has no name"));
                };
                element.props.push(Property { name: name.to_owned(), kind, line });
            }
            Some("end_header") => break,
            Some(other) => return Err(header_err(line, format!("unknown keyword '{}'", show(other.as_bytes())))),
        }
    }
    let encoding = encoding.ok_or_else(|| header_err(lc.line(), "no 'format' line before end_header"))?;
    Ok(Header { encoding, elements, data_start: lc.pos(), lines: lc.line() })
}

/// What a vertex property feeds: nothing, or slot 0..6 of `x y z nx ny nz`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Role {
    Skip,
    Slot(usize),
}

/// Assigns roles to the vertex properties; `true` when all three normal components exist.
fn roles(el: &Element) -> Result<(Vec<Role>, bool), CloudIoError> {
    const NAMES: [[&str; 2]; 6] =
        [["x", "x"], ["y", "y"], ["z", "z"], ["nx", "normal_x"], ["ny", "normal_y"], ["nz", "normal_z"]];
    let mut found: [Option<usize>; 6] = [None; 6];
    for (i, p) in el.props.iter().enumerate() {
        if let Some(slot) = NAMES.iter().position(|n| n.contains(&p.name.as_str())) {
            if let Some(f) = found.get_mut(slot) {
                if f.is_none() {
                    if let Kind::List { .. } = p.kind {
                        return Err(header_err(
                            p.line,
                            format!("vertex property '{}' must be a scalar, not a list", p.name),
                        ));
                    }
                    *f = Some(i);
                }
            }
        }
    }
    for (slot, field) in ["x", "y", "z"].into_iter().enumerate() {
        if found.get(slot).copied().flatten().is_none() {
            return Err(CloudIoError::MissingField { format: FMT, field });
        }
    }
    let normals = found.iter().skip(3).all(Option::is_some);
    let mut roles = vec![Role::Skip; el.props.len()];
    for (slot, f) in found.iter().enumerate() {
        if let Some(i) = *f {
            if slot < 3 || normals {
                if let Some(r) = roles.get_mut(i) {
                    *r = Role::Slot(slot);
                }
            }
        }
    }
    Ok((roles, normals))
}

/// Reads the points of a PLY file.
pub(crate) fn read(data: &[u8]) -> Result<Raw, CloudIoError> {
    read_elements(data, false).map(|(raw, _)| raw)
}

/// A PLY mesh: its vertices (mm, as in the file) and its faces as vertex-index triangles
/// (polygons split into fans).
pub type PlyMesh = (Vec<[f32; 3]>, Vec<[u32; 3]>);

/// Reads a PLY mesh: every vertex in file order (non-finite ones kept, so the faces' indices
/// stay valid) and the faces of its `face` element, polygons split into triangle fans.
/// Indices are as written; the caller checks them against the vertex count.
pub fn read_ply_mesh(data: &[u8]) -> Result<PlyMesh, CloudIoError> {
    let (raw, faces) = read_elements(data, true)?;
    Ok((raw.points, faces))
}

/// The vertices and, when `faces` is set, the triangles of the `face` element (empty when the
/// file has none).
fn read_elements(data: &[u8], faces: bool) -> Result<(Raw, Vec<[u32; 3]>), CloudIoError> {
    let header = parse_header(data)?;
    let Some(vi) = header.elements.iter().position(|e| e.name == "vertex") else {
        return Err(CloudIoError::MissingField { format: FMT, field: "element vertex" });
    };
    let (before, rest) = header.elements.split_at(vi);
    let Some((vertex, after)) = rest.split_first() else {
        return Err(CloudIoError::MissingField { format: FMT, field: "element vertex" });
    };
    let (roles, has_normals) = roles(vertex)?;
    let face_element = |els: &[Element]| -> Option<usize> {
        if faces {
            els.iter().position(|e| e.name == "face")
        } else {
            None
        }
    };
    let mut triangles = Vec::new();
    match header.encoding {
        Encoding::Ascii => {
            let mut tokens = Tokens { data, pos: header.data_start, line: header.lines + 1 };
            let fb = face_element(before);
            for (i, el) in before.iter().enumerate() {
                if Some(i) == fb {
                    read_ascii_faces(&mut tokens, el, &mut triangles)?;
                } else {
                    skip_ascii(&mut tokens, el)?;
                }
            }
            let raw = read_ascii_vertices(&mut tokens, vertex, &roles, has_normals)?;
            if fb.is_none() {
                if let Some(fi) = face_element(after) {
                    for el in &after[..fi] {
                        skip_ascii(&mut tokens, el)?;
                    }
                    read_ascii_faces(&mut tokens, &after[fi], &mut triangles)?;
                }
            }
            Ok((raw, triangles))
        }
        Encoding::Le | Encoding::Be => {
            let be = header.encoding == Encoding::Be;
            let mut pos = header.data_start;
            let fb = face_element(before);
            for (i, el) in before.iter().enumerate() {
                pos = if Some(i) == fb {
                    read_binary_faces(data, header.data_start, pos, el, be, &mut triangles)?
                } else {
                    skip_binary(data, header.data_start, pos, el, be)?
                };
            }
            let (raw, mut pos) = read_binary_vertices(data, header.data_start, pos, vertex, &roles, has_normals, be)?;
            if fb.is_none() {
                if let Some(fi) = face_element(after) {
                    for el in &after[..fi] {
                        pos = skip_binary(data, header.data_start, pos, el, be)?;
                    }
                    read_binary_faces(data, header.data_start, pos, &after[fi], be, &mut triangles)?;
                }
            }
            Ok((raw, triangles))
        }
    }
}

/// Which property of a `face` element holds the corner indices.
fn index_property(el: &Element) -> Result<usize, CloudIoError> {
    el.props
        .iter()
        .position(|p| matches!(p.kind, Kind::List { .. }) && (p.name == "vertex_indices" || p.name == "vertex_index"))
        .ok_or(CloudIoError::MissingField { format: FMT, field: "face property list vertex_indices" })
}

/// Appends the triangle fan of polygon `poly` (fewer than three corners: nothing).
fn push_fan(poly: &[u32], out: &mut Vec<[u32; 3]>) {
    if let Some((&first, rest)) = poly.split_first() {
        out.extend(rest.windows(2).map(|w| [first, w[0], w[1]]));
    }
}

fn face_index(v: f64, what: impl FnOnce() -> (Option<u64>, Option<usize>)) -> Result<u32, CloudIoError> {
    if v.fract() == 0.0 && (0.0..=f64::from(u32::MAX)).contains(&v) {
        return Ok(v as u32);
    }
    let (byte_offset, line) = what();
    Err(CloudIoError::Data {
        format: FMT,
        byte_offset,
        line,
        message: format!("face corner index {v} is not a vertex index"),
    })
}

fn read_ascii_faces(tokens: &mut Tokens<'_>, el: &Element, out: &mut Vec<[u32; 3]>) -> Result<(), CloudIoError> {
    let k = index_property(el)?;
    let mut poly = Vec::new();
    for index in 0..el.count {
        poly.clear();
        for (i, p) in el.props.iter().enumerate() {
            let (tok, line) =
                tokens.next().ok_or_else(|| tokens.ended(&format!("element '{}'", el.name), index, el.count))?;
            if let Kind::List { .. } = p.kind {
                let n = list_len(tok, line, &p.name)?;
                for _ in 0..n {
                    let (tok, line) = tokens.next().ok_or_else(|| {
                        tokens.ended(&format!("list '{}' of element '{}'", p.name, el.name), index, el.count)
                    })?;
                    if i == k {
                        let v = parse_f64(tok).unwrap_or(f64::NAN);
                        poly.push(face_index(v, || (None, Some(line)))?);
                    }
                }
            }
        }
        push_fan(&poly, out);
    }
    Ok(())
}

fn read_binary_faces(
    data: &[u8],
    data_start: usize,
    mut pos: usize,
    el: &Element,
    be: bool,
    out: &mut Vec<[u32; 3]>,
) -> Result<usize, CloudIoError> {
    let k = index_property(el)?;
    let mut poly = Vec::new();
    for _ in 0..el.count {
        poly.clear();
        for (i, p) in el.props.iter().enumerate() {
            match p.kind {
                Kind::Scalar(t) => {
                    if pos + t.size() > data.len() {
                        return Err(truncated(data, data_start, (pos + t.size()) as u64));
                    }
                    pos += t.size();
                }
                Kind::List { count, item } => {
                    let n = read_scalar(data, pos, count, be)
                        .ok_or_else(|| truncated(data, data_start, (pos + count.size()) as u64))?;
                    let n = face_index(n, || (Some(pos as u64), None))? as usize;
                    pos += count.size();
                    let end = (n as u64).saturating_mul(item.size() as u64).saturating_add(pos as u64);
                    if end > data.len() as u64 {
                        return Err(truncated(data, data_start, end));
                    }
                    if i == k {
                        for j in 0..n {
                            let at = pos + j * item.size();
                            let v = read_scalar(data, at, item, be).unwrap_or(f64::NAN);
                            poly.push(face_index(v, || (Some(at as u64), None))?);
                        }
                    }
                    pos = end as usize;
                }
            }
        }
        push_fan(&poly, out);
    }
    Ok(pos)
}

fn truncated(data: &[u8], data_start: usize, needed_end: u64) -> CloudIoError {
    CloudIoError::Truncated {
        format: FMT,
        expected_bytes: needed_end.saturating_sub(data_start as u64),
        actual_bytes: data.len().saturating_sub(data_start) as u64,
    }
}

/// Bytes per record when the element has no list property.
fn fixed_stride(el: &Element) -> Option<usize> {
    el.props.iter().try_fold(0usize, |acc, p| match p.kind {
        Kind::Scalar(t) => acc.checked_add(t.size()),
        Kind::List { .. } => None,
    })
}

/// Walks one binary record starting at `pos`, storing the properties with a role in `out`.
/// Returns the offset just past the record.
fn walk_binary(
    data: &[u8],
    data_start: usize,
    mut pos: usize,
    props: &[Property],
    roles: Option<&[Role]>,
    be: bool,
    out: &mut [f32; 6],
) -> Result<usize, CloudIoError> {
    for (i, p) in props.iter().enumerate() {
        let role = roles.and_then(|r| r.get(i)).copied().unwrap_or(Role::Skip);
        let advance = match p.kind {
            Kind::Scalar(t) => {
                if let Role::Slot(s) = role {
                    let v = read_scalar(data, pos, t, be)
                        .ok_or_else(|| truncated(data, data_start, (pos + t.size()) as u64))?;
                    if let Some(o) = out.get_mut(s) {
                        *o = v as f32;
                    }
                }
                t.size() as u64
            }
            Kind::List { count, item } => {
                let n = read_scalar(data, pos, count, be)
                    .ok_or_else(|| truncated(data, data_start, (pos + count.size()) as u64))?;
                if n < 0.0 {
                    return Err(CloudIoError::Data {
                        format: FMT,
                        byte_offset: Some(pos as u64),
                        line: None,
                        message: format!("list '{}' has a negative length {n}", p.name),
                    });
                }
                (n as u64).saturating_mul(item.size() as u64).saturating_add(count.size() as u64)
            }
        };
        let end = (pos as u64).saturating_add(advance);
        if end > data.len() as u64 {
            return Err(truncated(data, data_start, end));
        }
        pos = end as usize;
    }
    Ok(pos)
}

fn skip_binary(data: &[u8], data_start: usize, pos: usize, el: &Element, be: bool) -> Result<usize, CloudIoError> {
    if el.props.is_empty() || el.count == 0 {
        return Ok(pos);
    }
    if let Some(stride) = fixed_stride(el) {
        let end = el.count.checked_mul(stride as u64).and_then(|b| b.checked_add(pos as u64)).unwrap_or(u64::MAX);
        if end > data.len() as u64 {
            return Err(truncated(data, data_start, end));
        }
        return Ok(end as usize);
    }
    // Every record takes at least one byte (a list count), so this ends with the data.
    let mut pos = pos;
    let mut scratch = [0f32; 6];
    for _ in 0..el.count {
        pos = walk_binary(data, data_start, pos, &el.props, None, be, &mut scratch)?;
    }
    Ok(pos)
}

fn read_binary_vertices(
    data: &[u8],
    data_start: usize,
    pos: usize,
    el: &Element,
    roles: &[Role],
    has_normals: bool,
    be: bool,
) -> Result<(Raw, usize), CloudIoError> {
    if let Some(stride) = fixed_stride(el) {
        // Fixed-stride fast path: precomputed column offsets.
        let mut cols: [Option<Column>; 6] = [None; 6];
        let mut off = 0usize;
        for (p, r) in el.props.iter().zip(roles) {
            if let (Kind::Scalar(ty), Role::Slot(s)) = (p.kind, r) {
                if let Some(c) = cols.get_mut(*s) {
                    *c = Some(Column { base: pos + off, stride, ty });
                }
            }
            if let Kind::Scalar(t) = p.kind {
                off += t.size();
            }
        }
        let needed = el.count.checked_mul(stride as u64).and_then(|b| b.checked_add(pos as u64)).unwrap_or(u64::MAX);
        let n = usize::try_from(el.count)
            .ok()
            .filter(|_| needed <= data.len() as u64)
            .ok_or_else(|| truncated(data, data_start, needed))?;
        let [Some(x), Some(y), Some(z), nx, ny, nz] = cols else {
            return Err(CloudIoError::MissingField { format: FMT, field: "x" });
        };
        let normals = match (has_normals, nx, ny, nz) {
            (true, Some(a), Some(b), Some(c)) => Some([a, b, c]),
            _ => None,
        };
        let layout = Layout { xyz: [x, y, z], normals, big_endian: be };
        return Ok((decode_columns(FMT, data, data_start, n, &layout)?, needed as usize));
    }
    // Variable-length records (a list property in the vertex element): walk each one.
    let min_record = el
        .props
        .iter()
        .map(|p| match p.kind {
            Kind::Scalar(t) => t.size(),
            Kind::List { count, .. } => count.size(),
        })
        .sum::<usize>()
        .max(1);
    let cap = (data.len().saturating_sub(pos) / min_record).min(el.count.min(1 << 30) as usize);
    let mut points = Vec::with_capacity(cap);
    let mut normals = has_normals.then(|| Vec::with_capacity(cap));
    let mut pos = pos;
    for _ in 0..el.count {
        let mut v = [f32::NAN; 6];
        pos = walk_binary(data, data_start, pos, &el.props, Some(roles), be, &mut v)?;
        let [x, y, z, a, b, c] = v;
        points.push([x, y, z]);
        if let Some(ns) = &mut normals {
            ns.push([a, b, c]);
        }
    }
    Ok((Raw { points, normals }, pos))
}

/// Whitespace-separated tokens of ascii data, with line numbers.
struct Tokens<'a> {
    data: &'a [u8],
    pos: usize,
    line: usize,
}

impl<'a> Tokens<'a> {
    /// The next token and its 1-based line.
    fn next(&mut self) -> Option<(&'a [u8], usize)> {
        while let Some(&b) = self.data.get(self.pos) {
            if !b.is_ascii_whitespace() {
                break;
            }
            if b == b'\n' {
                self.line += 1;
            }
            self.pos += 1;
        }
        let start = self.pos;
        while self.data.get(self.pos).is_some_and(|b| !b.is_ascii_whitespace()) {
            self.pos += 1;
        }
        let tok = self.data.get(start..self.pos)?;
        (!tok.is_empty()).then_some((tok, self.line))
    }

    fn remaining(&self) -> usize {
        self.data.len().saturating_sub(self.pos)
    }

    fn ended(&self, what: &str, index: u64, count: u64) -> CloudIoError {
        CloudIoError::Data {
            format: FMT,
            byte_offset: None,
            line: Some(self.line),
            message: format!("the data ends in {what} {index} of {count}"),
        }
    }
}

fn list_len(tok: &[u8], line: usize, name: &str) -> Result<u64, CloudIoError> {
    std::str::from_utf8(tok).ok().and_then(|s| s.parse::<u64>().ok()).ok_or_else(|| CloudIoError::Data {
        format: FMT,
        byte_offset: None,
        line: Some(line),
        message: format!("list '{name}' length '{}' is not a non-negative integer", show(tok)),
    })
}

/// Consumes one ascii record, storing the properties with a role in `out`.
fn walk_ascii(
    tokens: &mut Tokens<'_>,
    el: &Element,
    roles: Option<&[Role]>,
    index: u64,
    out: &mut [f32; 6],
) -> Result<(), CloudIoError> {
    for (i, p) in el.props.iter().enumerate() {
        let (tok, line) =
            tokens.next().ok_or_else(|| tokens.ended(&format!("element '{}'", el.name), index, el.count))?;
        match p.kind {
            Kind::Scalar(t) => {
                let role = roles.and_then(|r| r.get(i)).copied().unwrap_or(Role::Skip);
                if let Role::Slot(s) = role {
                    let v = if t == Scalar::F32 { parse_f32(tok) } else { parse_f64(tok).map(|v| v as f32) };
                    let v = v.ok_or_else(|| CloudIoError::Data {
                        format: FMT,
                        byte_offset: None,
                        line: Some(line),
                        message: format!(
                            "{} {index}: '{}' is not a number (property '{}')",
                            el.name,
                            show(tok),
                            p.name
                        ),
                    })?;
                    if let Some(o) = out.get_mut(s) {
                        *o = v;
                    }
                }
            }
            Kind::List { .. } => {
                let n = list_len(tok, line, &p.name)?;
                for _ in 0..n {
                    tokens.next().ok_or_else(|| {
                        tokens.ended(&format!("list '{}' of element '{}'", p.name, el.name), index, el.count)
                    })?;
                }
            }
        }
    }
    Ok(())
}

fn skip_ascii(tokens: &mut Tokens<'_>, el: &Element) -> Result<(), CloudIoError> {
    if el.props.is_empty() {
        return Ok(());
    }
    // Every record takes at least one token, so this ends with the data.
    let mut scratch = [0f32; 6];
    for i in 0..el.count {
        walk_ascii(tokens, el, None, i, &mut scratch)?;
    }
    Ok(())
}

fn read_ascii_vertices(
    tokens: &mut Tokens<'_>,
    el: &Element,
    roles: &[Role],
    has_normals: bool,
) -> Result<Raw, CloudIoError> {
    // Each vertex needs at least one character and a separator per property.
    let min_record = (2 * el.props.len()).saturating_sub(1).max(1);
    let cap = (tokens.remaining() / min_record + 1).min(el.count.min(1 << 30) as usize);
    let mut points = Vec::with_capacity(cap);
    let mut normals = has_normals.then(|| Vec::with_capacity(cap));
    for i in 0..el.count {
        let mut v = [f32::NAN; 6];
        walk_ascii(tokens, el, Some(roles), i, &mut v)?;
        let [x, y, z, a, b, c] = v;
        points.push([x, y, z]);
        if let Some(ns) = &mut normals {
            ns.push([a, b, c]);
        }
    }
    Ok(Raw { points, normals })
}

/// Writes `cloud` as binary little-endian PLY: `float x y z`, `float nx ny nz` when the cloud
/// has normals, and `uchar red green blue` when `colors` is given (one per point).
///
/// # Errors
/// [`CloudIoError::LengthMismatch`] when `colors` or the normals do not have one entry per
/// point, [`CloudIoError::Write`] when the writer fails.
pub fn write_ply(w: &mut impl Write, cloud: &PointCloud, colors: Option<&[[u8; 3]]>) -> Result<(), CloudIoError> {
    let normals = checked_normals(cloud)?;
    if let Some(c) = colors {
        if c.len() != cloud.points.len() {
            return Err(CloudIoError::LengthMismatch { what: "colors", expected: cloud.points.len(), actual: c.len() });
        }
    }
    let mut header = format!(
        "ply\nformat binary_little_endian 1.0\ncomment grindvis point cloud, units mm\n\
         element vertex {}\nproperty float x\nproperty float y\nproperty float z\n",
        cloud.points.len()
    );
    if normals.is_some() {
        header.push_str("property float nx\nproperty float ny\nproperty float nz\n");
    }
    if colors.is_some() {
        header.push_str("property uchar red\nproperty uchar green\nproperty uchar blue\n");
    }
    header.push_str("end_header\n");
    let mut buf = header.into_bytes();
    for (i, p) in cloud.points.iter().enumerate() {
        for v in p {
            buf.extend_from_slice(&v.to_le_bytes());
        }
        if let Some(n) = normals.and_then(|ns| ns.get(i)) {
            for v in n {
                buf.extend_from_slice(&v.to_le_bytes());
            }
        }
        if let Some(c) = colors.and_then(|cs| cs.get(i)) {
            buf.extend_from_slice(c);
        }
        flush_chunk(w, &mut buf, false)?;
    }
    flush_chunk(w, &mut buf, true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{read_bytes, CloudFormat};

    fn sample_cloud(n: usize, normals: bool) -> PointCloud {
        let mut rng = grindvis_core::rng::Rng::new(7);
        let points: Vec<[f32; 3]> = (0..n)
            .map(|i| [rng.range(-500.0, 500.0) as f32, (i as f32) * 1e-3, if i % 3 == 0 { 1e-30 } else { -123_456.79 }])
            .collect();
        let ns = normals.then(|| {
            (0..n)
                .map(|_| {
                    let v = rng.unit_vector();
                    [v[0] as f32, v[1] as f32, v[2] as f32]
                })
                .collect()
        });
        PointCloud { points, normals: ns, curvature: None }
    }

    fn load(bytes: &[u8]) -> crate::LoadedCloud {
        read_bytes(bytes, Some(CloudFormat::Ply)).unwrap()
    }

    /// Big- or little-endian byte builder.
    struct Bin {
        be: bool,
        buf: Vec<u8>,
    }

    macro_rules! put {
        ($($name:ident: $t:ty),*) => {
            impl Bin {
                $(fn $name(&mut self, v: $t) -> &mut Self {
                    let b = if self.be { v.to_be_bytes() } else { v.to_le_bytes() };
                    self.buf.extend_from_slice(&b);
                    self
                })*
            }
        };
    }
    put!(i8: i8, u8: u8, u16: u16, i16: i16, i32: i32, u32: u32, f32: f32, f64: f64);

    #[test]
    fn round_trip_with_normals_and_colors_is_exact() {
        let cloud = sample_cloud(500, true);
        let colors: Vec<[u8; 3]> = (0..500).map(|i| [i as u8, 7, 255]).collect();
        let mut bytes = Vec::new();
        write_ply(&mut bytes, &cloud, Some(&colors)).unwrap();
        let header = String::from_utf8_lossy(&bytes[..300]);
        assert!(header.contains("property uchar red"), "{header}");
        let got = read_bytes(&bytes, None).unwrap();
        assert_eq!(got.format, CloudFormat::Ply);
        assert_eq!(got.dropped_non_finite, 0);
        assert_eq!(got.cloud, cloud);
    }

    #[test]
    fn round_trip_positions_only_and_empty() {
        let cloud = sample_cloud(33, false);
        let mut bytes = Vec::new();
        write_ply(&mut bytes, &cloud, None).unwrap();
        assert_eq!(load(&bytes).cloud, cloud);

        let mut bytes = Vec::new();
        write_ply(&mut bytes, &PointCloud::default(), None).unwrap();
        let got = load(&bytes);
        assert!(got.cloud.is_empty());
        assert!(got.cloud.normals.is_none());
    }

    #[test]
    fn writer_rejects_mismatched_colors() {
        let cloud = sample_cloud(3, false);
        let err = write_ply(&mut Vec::new(), &cloud, Some(&[[0, 0, 0]])).unwrap_err();
        assert!(matches!(err, CloudIoError::LengthMismatch { what: "colors", expected: 3, actual: 1 }));
    }

    #[test]
    fn large_cloud_decodes_in_parallel_chunks_in_order() {
        let mut cloud = sample_cloud(250_123, true);
        let mut bytes = Vec::new();
        write_ply(&mut bytes, &cloud, None).unwrap();
        assert_eq!(load(&bytes).cloud, cloud);
        // NaNs in two different chunks are dropped and the order is kept.
        cloud.points[70_000][1] = f32::NAN;
        if let Some(ns) = &mut cloud.normals {
            ns[240_000][2] = f32::INFINITY;
        }
        let mut bytes = Vec::new();
        write_ply(&mut bytes, &cloud, None).unwrap();
        let got = load(&bytes);
        assert_eq!(got.dropped_non_finite, 2);
        assert_eq!(got.cloud.len(), 250_121);
        assert_eq!(got.cloud.points[70_000], cloud.points[70_001]);
        assert_eq!(got.cloud.points[239_998], cloud.points[239_999]);
        assert_eq!(got.cloud.points[239_999], cloud.points[240_001]);
        assert_eq!(got.cloud.points[250_120], cloud.points[250_122]);
    }

    const ASCII: &str = "ply\r\nformat ascii 1.0\r\ncomment hand made\r\nobj_info test\r\n\
        element camera 2\r\nproperty float f\r\nproperty list uchar int ids\r\n\
        element vertex 3\r\nproperty double x\r\nproperty double y\r\nproperty double z\r\n\
        property uchar red\r\nproperty uchar green\r\nproperty uchar blue\r\n\
        property list uchar int tags\r\nproperty float nx\r\nproperty float ny\r\nproperty float nz\r\n\
        element face 1\r\nproperty list uchar int vertex_indices\r\nend_header\r\n\
        1.5 3 4 5 6\r\n2.5 0\r\n\
        0.1 0.2 0.3 255 0 10 2 7 8 0 0 1\r\n\
        -1e3 2.5e-3 -0 1 2 3 0 1 0 0\r\n\
        4 5 6 9 9 9 3 1 2 3 0 -1 0\r\n\
        3 0 1 2\r\n";

    #[test]
    fn ascii_doubles_lists_colours_faces_and_elements_before_vertex() {
        let got = load(ASCII.as_bytes());
        assert_eq!(
            got.cloud.points,
            vec![[0.1f64 as f32, 0.2f64 as f32, 0.3f64 as f32], [-1000.0, 2.5e-3f64 as f32, -0.0], [4.0, 5.0, 6.0]]
        );
        assert_eq!(got.cloud.normals, Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]));
    }

    /// A binary file: `camera` element (with a list) before `vertex`; the vertex element
    /// has double x y z, extra scalars of several types, a list, and float32 normals;
    /// then a face element.
    fn binary(be: bool, lists_in_vertex: bool) -> Vec<u8> {
        let enc = if be { "binary_big_endian" } else { "binary_little_endian" };
        let list = if lists_in_vertex { "property list uint8 uint16 tags\n" } else { "" };
        let header = format!(
            "ply\nformat {enc} 1.0\nelement camera 2\nproperty int16 a\n\
             property list uchar float v\nelement vertex 3\nproperty float64 x\n\
             property int8 c\nproperty float64 y\nproperty float64 z\nproperty uint32 u\n\
             {list}property float32 nx\nproperty float32 ny\nproperty float32 nz\n\
             property short s\nelement face 2\nproperty list uchar int vertex_indices\n\
             end_header\n"
        );
        let mut b = Bin { be, buf: header.into_bytes() };
        b.i16(-5).u8(2).f32(1.0).f32(2.0);
        b.i16(6).u8(0);
        for i in 0..3 {
            let f = f64::from(i);
            b.f64(f + 0.5).i8(-1).f64(-f).f64(1e100 * 0.0 + f * 0.25).u32(u32::MAX);
            if lists_in_vertex {
                b.u8(i as u8);
                for k in 0..i {
                    b.u16(k as u16);
                }
            }
            b.f32(0.0).f32(1.0).f32(0.0).i16(-3);
        }
        b.u8(3).i32(0).i32(1).i32(2);
        b.u8(3).i32(2).i32(1).i32(0);
        b.buf
    }

    #[test]
    fn binary_le_and_be_with_extra_properties_lists_and_faces() {
        for be in [false, true] {
            for lists in [false, true] {
                let got = load(&binary(be, lists));
                assert_eq!(
                    got.cloud.points,
                    vec![[0.5, 0.0, 0.0], [1.5, -1.0, 0.25], [2.5, -2.0, 0.5]],
                    "be {be} lists {lists}"
                );
                assert_eq!(got.cloud.normals, Some(vec![[0.0, 1.0, 0.0]; 3]));
            }
        }
    }

    #[test]
    fn normals_need_all_three_components() {
        let text = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            property float z\nproperty float nx\nproperty float ny\nend_header\n1 2 3 0 1\n";
        let got = load(text.as_bytes());
        assert_eq!(got.cloud.points, vec![[1.0, 2.0, 3.0]]);
        assert_eq!(got.cloud.normals, None);
    }

    #[test]
    fn header_errors_name_the_line() {
        let text = "ply\nformat ascii 1.0\ncomment x\nelement vertex 1\nproperty float x\n\
            property float y\nproperty flot z\nend_header\n1 2 3\n";
        let err = read_bytes(text.as_bytes(), Some(CloudFormat::Ply)).unwrap_err();
        assert_eq!(err.to_string(), "PLY header line 7: property type 'flot' unknown");
        let cases = [
            ("plyx\n", 1),
            ("ply\nformat ascii 1.0\nelement vertex 1\n", 3),
            ("ply\nformat binary 1.0\nend_header\n", 2),
            ("ply\nproperty float x\nend_header\n", 2),
            ("ply\nformat ascii 1.0\nelement vertex -3\nend_header\n", 3),
            ("ply\nformat ascii 1.0\nelement vertex 1\nproperty list float int x\nend_header\n", 4),
            ("ply\nelement vertex 1\nend_header\n", 3),
            ("ply\nformat ascii 1.0\nbogus\nend_header\n", 3),
        ];
        for (text, line) in cases {
            match read_bytes(text.as_bytes(), Some(CloudFormat::Ply)) {
                Err(CloudIoError::Header { line: l, .. }) => assert_eq!(l, line, "{text:?}"),
                other => panic!("{text:?}: {other:?}"),
            }
        }
        let no_z = "ply\nformat ascii 1.0\nelement vertex 1\nproperty float x\nproperty float y\n\
            end_header\n1 2\n";
        assert!(matches!(
            read_bytes(no_z.as_bytes(), None),
            Err(CloudIoError::MissingField { format: "PLY", field: "z" })
        ));
        let no_vertex = "ply\nformat ascii 1.0\nelement face 0\nend_header\n";
        assert!(matches!(
            read_bytes(no_vertex.as_bytes(), None),
            Err(CloudIoError::MissingField { field: "element vertex", .. })
        ));
    }

    #[test]
    fn data_errors_and_truncation() {
        let bad = "ply\nformat ascii 1.0\nelement vertex 2\nproperty float x\nproperty float y\n\
            property float z\nend_header\n1 2 3\n4 five 6\n";
        let err = read_bytes(bad.as_bytes(), None).unwrap_err();
        assert!(matches!(err, CloudIoError::Data { line: Some(9), .. }), "{err}");
        assert!(err.to_string().contains("'five' is not a number"), "{err}");

        let short = "ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\nproperty float y\n\
            property float z\nend_header\n1 2 3\n4 5\n";
        let err = read_bytes(short.as_bytes(), None).unwrap_err();
        assert!(err.to_string().contains("ends in element 'vertex' 1 of 3"), "{err}");

        let mut bytes = Vec::new();
        write_ply(&mut bytes, &sample_cloud(10, true), None).unwrap();
        bytes.truncate(bytes.len() - 5);
        match read_bytes(&bytes, None) {
            Err(CloudIoError::Truncated { expected_bytes: 240, actual_bytes: 235, .. }) => {}
            other => panic!("{other:?}"),
        }
    }

    #[test]
    fn huge_declared_counts_fail_fast_without_allocating() {
        let huge = "18446744073709551615";
        for enc in ["ascii", "binary_little_endian", "binary_big_endian"] {
            for list in ["", "property list uchar int l\n"] {
                let text = format!(
                    "ply\nformat {enc} 1.0\nelement junk {huge}\nelement vertex {huge}\n\
                     property float x\nproperty float y\nproperty float z\n{list}end_header\n\
                     1 2 3 4 5 6 7 8 9 10 11 12 13 14 15 16 17 18 19 20 21 22\n"
                );
                let got = read_bytes(text.as_bytes(), None);
                assert!(
                    matches!(got, Err(CloudIoError::Truncated { .. } | CloudIoError::Data { .. })),
                    "{enc} {list:?}: {got:?}"
                );
            }
        }
        let list_before = "ply\nformat binary_little_endian 1.0\nelement e 4000000000\n\
            property list uint int l\nelement vertex 0\nproperty float x\nproperty float y\n\
            property float z\nend_header\n";
        let mut bytes = list_before.as_bytes().to_vec();
        bytes.extend_from_slice(&[0xff; 4]);
        assert!(matches!(read_bytes(&bytes, None), Err(CloudIoError::Truncated { .. })));
    }
}
