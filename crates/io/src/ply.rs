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
mod tests;
