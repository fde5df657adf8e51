//! ASCII XYZ (`.xyz`, `.asc`, `.txt`, `.pts`, `.csv`): one point per line, `x y z` and
//! optionally `nx ny nz`.
//!
//! Values may be separated by whitespace, commas or semicolons. Blank lines and lines
//! starting with `#` or `//` are skipped, and so is a first line with no number in it (a
//! column header) or holding a single integer (the point count of `.pts`). Columns 4–6 are
//! taken as normals only when every row has them and they are unit vectors, so
//! `x y z r g b` or `x y z intensity …` files load as positions only.

use std::fmt::Write as _;
use std::io::Write;

use super::{checked_normals, parse_f32, parse_f64, show, CloudIoError, LineCursor, Raw};
use grindvis_core::cloud::PointCloud;

const FMT: &str = "XYZ";

fn is_sep(b: &u8) -> bool {
    matches!(b, b',' | b';') || b.is_ascii_whitespace()
}

/// Reads the points of an ASCII XYZ file.
pub(crate) fn read(data: &[u8]) -> Result<Raw, CloudIoError> {
    let data = data.strip_prefix(b"\xEF\xBB\xBF").unwrap_or(data);
    let mut lc = LineCursor::new(data);
    let mut points: Vec<[f32; 3]> = Vec::new();
    let mut normals: Option<Vec<[f32; 3]>> = Some(Vec::new());
    let mut first_content = true;
    let mut tokens: Vec<&[u8]> = Vec::with_capacity(8);
    while let Some(raw) = lc.next_line() {
        let line = raw.trim_ascii();
        if line.is_empty() || line.starts_with(b"#") || line.starts_with(b"//") {
            continue;
        }
        tokens.clear();
        tokens.extend(line.split(is_sep).filter(|t| !t.is_empty()));
        if std::mem::take(&mut first_content) {
            let no_numbers = tokens.iter().all(|t| parse_f64(t).is_none());
            let count_line = tokens.len() == 1 && tokens.first().is_some_and(|t| t.iter().all(u8::is_ascii_digit));
            if no_numbers || count_line {
                continue;
            }
        }
        let mut p = [0f32; 3];
        for (k, slot) in p.iter_mut().enumerate() {
            let tok = tokens.get(k).ok_or_else(|| CloudIoError::Data {
                format: FMT,
                byte_offset: None,
                line: Some(lc.line()),
                message: format!("{} value(s) where x y z [nx ny nz] is expected", tokens.len()),
            })?;
            *slot = parse_f32(tok).ok_or_else(|| CloudIoError::Data {
                format: FMT,
                byte_offset: None,
                line: Some(lc.line()),
                message: format!("'{}' is not a number (column {} of x y z [nx ny nz])", show(tok), k + 1),
            })?;
        }
        points.push(p);
        if let Some(ns) = &mut normals {
            let n = match tokens.get(3..6) {
                Some([a, b, c]) => parse_f32(a).zip(parse_f32(b)).zip(parse_f32(c)),
                _ => None,
            };
            match n {
                Some(((a, b), c)) => ns.push([a, b, c]),
                None => normals = None,
            }
        }
    }
    // Columns 4–6 are normals only if the finite ones are unit vectors.
    let normals = normals.filter(|ns| {
        !ns.is_empty()
            && ns
                .iter()
                .filter(|n| n.iter().all(|v| v.is_finite()))
                .all(|n| (0.81..=1.21).contains(&(n[0] * n[0] + n[1] * n[1] + n[2] * n[2])))
    });
    Ok(Raw { points, normals })
}

/// Writes `cloud` as ASCII XYZ: a `#` comment line, then `x y z` (and `nx ny nz` when the
/// cloud has normals) per line, space-separated, in the shortest form that reads back to
/// the same `f32`.
///
/// # Errors
/// [`CloudIoError::LengthMismatch`] when the normals do not have one entry per point,
/// [`CloudIoError::Write`] when the writer fails.
pub fn write_xyz(w: &mut impl Write, cloud: &PointCloud) -> Result<(), CloudIoError> {
    write_sep(w, cloud, ' ')
}

/// [`write_xyz`] with a chosen separator (`','` for `.csv`).
pub(crate) fn write_sep(w: &mut impl Write, cloud: &PointCloud, sep: char) -> Result<(), CloudIoError> {
    let normals = checked_normals(cloud)?;
    let mut buf = String::with_capacity(1 << 17);
    buf.push_str(if normals.is_some() { "# x y z nx ny nz (mm)\n" } else { "# x y z (mm)\n" });
    let mut flush = |buf: &mut String, last: bool| -> Result<(), CloudIoError> {
        if last || buf.len() >= 1 << 16 {
            w.write_all(buf.as_bytes()).map_err(|source| CloudIoError::Write { source })?;
            buf.clear();
        }
        Ok(())
    };
    for (i, [x, y, z]) in cloud.points.iter().enumerate() {
        // Writing to a String cannot fail.
        let _ = write!(buf, "{x}{sep}{y}{sep}{z}");
        if let Some([a, b, c]) = normals.and_then(|ns| ns.get(i)) {
            let _ = write!(buf, "{sep}{a}{sep}{b}{sep}{c}");
        }
        buf.push('\n');
        flush(&mut buf, false)?;
    }
    flush(&mut buf, true)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{read_bytes, CloudFormat, LoadedCloud};

    fn load(text: &str) -> LoadedCloud {
        read_bytes(text.as_bytes(), Some(CloudFormat::Xyz)).unwrap()
    }

    #[test]
    fn separators_comments_and_header_line() {
        let got = load("X, Y, Z\n# comment\n// another\n\n1,2,3\r\n4;5;6\n  7 \t8  9  \n10, 11 ;12\n");
        assert_eq!(got.cloud.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0], [10.0, 11.0, 12.0]]);
        assert_eq!(got.cloud.normals, None);
        assert_eq!(got.format, CloudFormat::Xyz);
        // A UTF-8 byte-order mark is ignored.
        assert_eq!(load("\u{feff}1 2 3\n").cloud.points, vec![[1.0, 2.0, 3.0]]);
        // A .pts point count on the first line.
        let got = load("2\n1 2 3 0.5 10 20 30\n4 5 6 0.5 10 20 30\n");
        assert_eq!(got.cloud.len(), 2);
        assert_eq!(got.cloud.normals, None);
    }

    #[test]
    fn normals_only_when_every_row_has_unit_columns() {
        let got = load("1 2 3 0 0 1\n4 5 6 0.6 0.8 0\n");
        assert_eq!(got.cloud.normals, Some(vec![[0.0, 0.0, 1.0], [0.6, 0.8, 0.0]]));
        // Colours are not normals.
        assert_eq!(load("1 2 3 255 0 0\n4 5 6 0 255 0\n").cloud.normals, None);
        // One row without normals: none at all.
        assert_eq!(load("1 2 3 0 0 1\n4 5 6\n").cloud.normals, None);
        // A non-finite normal drops its point.
        let got = load("1 2 3 0 0 1\n4 5 6 nan 0 0\n7 8 9 1 0 0\n");
        assert_eq!(got.dropped_non_finite, 1);
        assert_eq!(got.cloud.points, vec![[1.0, 2.0, 3.0], [7.0, 8.0, 9.0]]);
    }

    #[test]
    fn errors_name_the_line() {
        let err = read_bytes(b"1 2 3\n# c\n4 5 x\n", Some(CloudFormat::Xyz)).unwrap_err();
        assert_eq!(err.to_string(), "XYZ data line 3: 'x' is not a number (column 3 of x y z [nx ny nz])");
        let err = read_bytes(b"1 2 3\n4 5\n", Some(CloudFormat::Xyz)).unwrap_err();
        assert!(matches!(err, CloudIoError::Data { line: Some(2), .. }), "{err}");
        // Non-numbers are a header only on the first content line.
        let err = read_bytes(b"1 2 3\nx y z\n", Some(CloudFormat::Xyz)).unwrap_err();
        assert!(matches!(err, CloudIoError::Data { line: Some(2), .. }), "{err}");
    }

    #[test]
    fn round_trip_is_exact() {
        let mut rng = grindvis_core::rng::Rng::new(11);
        let points: Vec<[f32; 3]> = (0..200)
            .map(|i| {
                [
                    rng.gaussian() as f32 * 1e3,
                    if i == 0 { 1e-38 } else { rng.uniform() as f32 },
                    if i == 1 { -0.0 } else { 3.4e38 },
                ]
            })
            .collect();
        let normals: Vec<[f32; 3]> = (0..200)
            .map(|_| {
                let v = rng.unit_vector();
                [v[0] as f32, v[1] as f32, v[2] as f32]
            })
            .collect();
        for cloud in
            [PointCloud::from_points(points.clone()), PointCloud::with_normals(points.clone(), normals.clone())]
        {
            for sep in [' ', ','] {
                let mut bytes = Vec::new();
                write_sep(&mut bytes, &cloud, sep).unwrap();
                let got = read_bytes(&bytes, Some(CloudFormat::Xyz)).unwrap();
                assert_eq!(got.cloud, cloud);
                assert!(got.cloud.points[1][2].is_sign_negative());
            }
        }
        let mut bytes = Vec::new();
        write_xyz(&mut bytes, &PointCloud::from_points(vec![[1.5, -2.0, 0.25]])).unwrap();
        assert_eq!(String::from_utf8(bytes).unwrap(), "# x y z (mm)\n1.5 -2 0.25\n");
    }
}
