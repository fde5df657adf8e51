//! Text helpers the readers and writers share: a line cursor, number parsing, token display,
//! chunked writes and the normals check of the writers.

use std::io::Write;

use crate::CloudIoError;
use grindvis_core::cloud::PointCloud;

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
