//! ASTM E57: one scan of a file (chosen by index or name when there
//! are several), Cartesian or spherical coordinates, invalid points as holes of the scan's
//! row/column grid, the intensity, and the scan's pose reported (not applied: a grindvis
//! scan stays in the scanner frame). E57 coordinates are metres; grindvis reads and writes
//! millimetres. The `e57` crate reads the file's structure (header, XML) and writes files;
//! the points of the common scans are decoded in parallel by [`packets`], the rest by the
//! crate's record reader.

mod packets;

use std::io::{Cursor, Read, Seek, Write};

use e57::{CartesianCoordinate, E57Reader, E57Writer, Record, RecordDataType, RecordName, RecordValue};
use grindvis_core::cloud::organized::PixelGrid;
use grindvis_core::cloud::PointCloud;
use grindvis_core::math::Iso3;
use nalgebra::{Quaternion, Translation3, UnitQuaternion};

use crate::{CloudFormat, CloudIoError, LoadedCloud};

/// What the E57 reader says about the scan it read (in [`crate::LoadedCloud::scan`]).
#[derive(Debug, Clone, PartialEq)]
pub struct E57Scan {
    /// Index of the scan in the file.
    pub index: usize,
    /// The scan's name, if it has one.
    pub name: Option<String>,
    /// Scans in the file.
    pub scans: usize,
    /// The scan's pose in the file (local → file coordinates, translation in mm), if given.
    /// The points are returned in the local (scanner) frame.
    pub pose: Option<Iso3>,
}

/// Metres (E57) to millimetres (grindvis).
const MM_PER_M: f64 = 1000.0;

fn e57_err(message: impl std::fmt::Display) -> CloudIoError {
    CloudIoError::Data { format: "E57", byte_offset: None, line: None, message: message.to_string() }
}

/// The index of the scan named or numbered by `choice` among `names`; the only scan when
/// `choice` is `None` and there is one.
fn choose(names: &[Option<String>], choice: Option<&str>) -> Result<usize, CloudIoError> {
    let list = || {
        names
            .iter()
            .enumerate()
            .map(|(i, n)| match n {
                Some(n) => format!("{i} `{n}`"),
                None => format!("{i} (unnamed)"),
            })
            .collect::<Vec<_>>()
            .join(", ")
    };
    match choice.map(str::trim).filter(|c| !c.is_empty()) {
        None if names.len() == 1 => Ok(0),
        None if names.is_empty() => Err(e57_err("the file holds no scan (no data3D entry)")),
        None => Err(CloudIoError::AmbiguousScan { scans: list() }),
        Some(c) => {
            if let Some(i) = names.iter().position(|n| n.as_deref() == Some(c)) {
                return Ok(i);
            }
            match c.parse::<usize>() {
                Ok(i) if i < names.len() => Ok(i),
                _ => Err(CloudIoError::UnknownScan { scan: c.to_string(), scans: list() }),
            }
        }
    }
}

/// Reads one scan of an E57 file held in memory, refusing before decoding one that holds
/// more than `max_points` records.
pub(crate) fn read(
    bytes: &[u8],
    choice: Option<&str>,
    max_points: Option<usize>,
) -> Result<(LoadedCloud, E57Scan), CloudIoError> {
    let mut reader = E57Reader::new(Cursor::new(bytes)).map_err(e57_err)?;
    let clouds = reader.pointclouds();
    let names: Vec<Option<String>> = clouds.iter().map(|c| c.name.clone()).collect();
    let index = choose(&names, choice)?;
    let pc = &clouds[index];
    let records = usize::try_from(pc.records).unwrap_or(usize::MAX);
    if let Some(max) = max_points {
        if records > max {
            return Err(CloudIoError::TooManyPoints { declared: records, max });
        }
    }
    let has = |n: RecordName| pc.prototype.iter().any(|r| r.name == n);
    let organized = has(RecordName::RowIndex) && has(RecordName::ColumnIndex);
    let with_intensity = has(RecordName::Intensity);
    let pose = pc.transform.as_ref().map(|t| {
        let q =
            UnitQuaternion::from_quaternion(Quaternion::new(t.rotation.w, t.rotation.x, t.rotation.y, t.rotation.z));
        let v = &t.translation;
        Iso3::from_parts(Translation3::new(v.x * MM_PER_M, v.y * MM_PER_M, v.z * MM_PER_M), q)
    });
    // A record takes at least a bit per coordinate; a scan whose fields all have a single
    // value (zero bits) holds no data, and the crate's reader would fill memory with it.
    if records > bytes.len().saturating_mul(8) / 3 {
        return Err(e57_err(format!(
            "scan {index} declares {records} points, more than its {} bytes can hold",
            bytes.len()
        )));
    }
    if pc.prototype.iter().all(|r| single_valued(&r.data_type)) {
        return Err(e57_err(format!("scan {index}: every field of its points has a single value (no data)")));
    }
    let (points, intensity, grid, dropped) = match packets::read_scan(bytes, pc) {
        Some(c) => (c.points, c.intensity, c.grid, c.dropped),
        None => {
            // The crate's reader panics on some malformed files (a NaN intensity limit):
            // that is a bad file, not a crash.
            let read = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
                crate_read(&mut reader, pc, index, bytes.len(), with_intensity, organized)
            }));
            let (points, intensity, cells, dropped) =
                read.map_err(|_| e57_err(format!("scan {index}: the file's point data cannot be decoded")))??;
            (points, intensity, cells.and_then(|c| grid_of(&c)), dropped)
        }
    };
    let scan = E57Scan { index, name: pc.name.clone(), scans: clouds.len(), pose };
    let loaded = LoadedCloud {
        cloud: PointCloud::from_points(points),
        dropped_non_finite: dropped,
        format: CloudFormat::E57,
        grid,
        intensity,
        scan: None,
    };
    Ok((loaded, scan))
}

/// The crate's record-at-a-time reader, for the scans [`packets`] does not decode: (points in
/// mm, intensity, (row, column), dropped records).
#[allow(clippy::type_complexity)]
fn crate_read(
    reader: &mut E57Reader<Cursor<&[u8]>>,
    pc: &e57::PointCloud,
    index: usize,
    file_len: usize,
    with_intensity: bool,
    organized: bool,
) -> Result<(Vec<[f32; 3]>, Option<Vec<f32>>, Option<Vec<(i64, i64)>>, usize), CloudIoError> {
    let records = usize::try_from(pc.records).unwrap_or(usize::MAX);
    // Declared counts are not trusted for allocation beyond what the bytes could hold (a
    // record takes at least a bit per coordinate).
    let cap = records.min(file_len.saturating_mul(8) / 3);
    let mut points = Vec::with_capacity(cap);
    let mut intensity = with_intensity.then(|| Vec::with_capacity(cap));
    let mut cells = organized.then(|| Vec::with_capacity(cap));
    let mut dropped = 0usize;
    let mut iter = reader.pointcloud_simple(pc).map_err(e57_err)?;
    iter.apply_pose(false);
    iter.spherical_to_cartesian(true);
    iter.intensity_to_color(false);
    for (k, p) in iter.enumerate() {
        let p = p.map_err(|e| e57_err(format!("scan {index}, point {k}: {e}")))?;
        let CartesianCoordinate::Valid { x, y, z } = p.cartesian else {
            dropped += 1;
            continue;
        };
        let q = [(x * MM_PER_M) as f32, (y * MM_PER_M) as f32, (z * MM_PER_M) as f32];
        if !q.iter().all(|v| v.is_finite()) {
            dropped += 1;
            continue;
        }
        points.push(q);
        if let Some(i) = intensity.as_mut() {
            i.push(p.intensity.unwrap_or(f32::NAN));
        }
        if let Some(c) = cells.as_mut() {
            c.push((p.row, p.column));
        }
    }
    if (points.len() + dropped) as u64 != pc.records {
        return Err(e57_err(format!(
            "scan {index} declares {} points but its data holds {} (truncated file?)",
            pc.records,
            points.len() + dropped
        )));
    }
    Ok((points, intensity, cells, dropped))
}

/// Whether a field of type `t` can hold one value only (it then takes no bits).
fn single_valued(t: &RecordDataType) -> bool {
    match *t {
        RecordDataType::Integer { min, max } | RecordDataType::ScaledInteger { min, max, .. } => min >= max,
        RecordDataType::Single { .. } | RecordDataType::Double { .. } => false,
    }
}

/// The pixel grid of (row, column) indices, when they form one.
fn grid_of(cells: &[(i64, i64)]) -> Option<PixelGrid> {
    let (r0, r1) = cells.iter().fold((i64::MAX, i64::MIN), |(a, b), c| (a.min(c.0), b.max(c.0)));
    let (c0, c1) = cells.iter().fold((i64::MAX, i64::MIN), |(a, b), c| (a.min(c.1), b.max(c.1)));
    if cells.is_empty() || r0 < 0 || c0 < 0 {
        return None;
    }
    let width = u32::try_from(c1.checked_sub(c0)?.checked_add(1)?).ok()?;
    let height = u32::try_from(r1.checked_sub(r0)?.checked_add(1)?).ok()?;
    let pixel: Option<Vec<u32>> = cells
        .iter()
        .map(|&(r, c)| {
            let px = (r - r0).checked_mul(i64::from(width))?.checked_add(c - c0)?;
            u32::try_from(px).ok()
        })
        .collect();
    PixelGrid::new(width, height, pixel?)
}

/// Writes `cloud` as an E57 file with one scan named `name`: Cartesian coordinates in
/// metres (f32, as the cloud holds them), and the row/column indices when `grid` is given. Normals are not part of
/// the E57 standard's point record and are left out.
///
/// # Errors
/// [`CloudIoError::Write`] when the stream fails, [`CloudIoError::LengthMismatch`] when the
/// grid does not have one pixel per point.
pub fn write_e57<W: Read + Write + Seek>(
    w: W,
    cloud: &PointCloud,
    grid: Option<&PixelGrid>,
    name: &str,
) -> Result<(), CloudIoError> {
    if let Some(g) = grid {
        if g.pixel.len() != cloud.points.len() {
            return Err(CloudIoError::LengthMismatch {
                what: "grid pixels",
                expected: cloud.points.len(),
                actual: g.pixel.len(),
            });
        }
    }
    let werr = |e: e57::Error| CloudIoError::Write { source: std::io::Error::other(e.to_string()) };
    let mut writer = E57Writer::new(w, "{grindvis}").map_err(werr)?;
    let mut prototype = vec![Record::CARTESIAN_X_F32, Record::CARTESIAN_Y_F32, Record::CARTESIAN_Z_F32];
    if let Some(g) = grid {
        let int = |max: u32| RecordDataType::Integer { min: 0, max: i64::from(max.max(1)) - 1 };
        prototype.push(Record { name: RecordName::RowIndex, data_type: int(g.height) });
        prototype.push(Record { name: RecordName::ColumnIndex, data_type: int(g.width) });
    }
    {
        let mut pw = writer.add_pointcloud("{grindvis-scan}", prototype).map_err(werr)?;
        pw.set_name(Some(name.to_string()));
        for (i, p) in cloud.points.iter().enumerate() {
            let m = |v: f32| RecordValue::Single((f64::from(v) / MM_PER_M) as f32);
            let mut v = vec![m(p[0]), m(p[1]), m(p[2])];
            if let Some(g) = grid {
                let px = g.pixel[i];
                v.push(RecordValue::Integer(i64::from(px / g.width)));
                v.push(RecordValue::Integer(i64::from(px % g.width)));
            }
            pw.add_point(v).map_err(werr)?;
        }
        pw.finalize().map_err(werr)?;
    }
    writer.finalize().map_err(werr)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scans_are_chosen_by_name_or_index_and_ambiguity_is_refused_with_the_list() {
        let names = vec![Some("front".to_string()), None, Some("back".to_string())];
        assert_eq!(choose(&names, Some("back")).unwrap(), 2);
        assert_eq!(choose(&names, Some("1")).unwrap(), 1);
        let e = choose(&names, None).unwrap_err().to_string();
        assert!(e.contains("0 `front`, 1 (unnamed), 2 `back`"), "{e}");
        let e = choose(&names, Some("side")).unwrap_err().to_string();
        assert!(e.contains("side") && e.contains("`back`"), "{e}");
        assert!(choose(&names, Some("7")).is_err());
        assert_eq!(choose(&names[..1], None).unwrap(), 0);
    }

    use e57::RecordDataType as T;

    /// A scan of `n` records the crate's writer stores with every kind of field the packet
    /// decoder reads: spherical coordinates as a scaled integer, a single and a double, an
    /// invalid state, a 12-bit intensity with its own invalid flag, row and column indices.
    fn synthetic(n: usize) -> Vec<u8> {
        let mut buf = Cursor::new(Vec::new());
        {
            let mut w = E57Writer::new(&mut buf, "{packets}").unwrap();
            let rec = |name, data_type| Record { name, data_type };
            let proto = vec![
                rec(RecordName::SphericalRange, T::ScaledInteger { min: 0, max: 1 << 20, scale: 1e-6, offset: 0.3 }),
                rec(RecordName::SphericalAzimuth, T::Single { min: None, max: None }),
                rec(RecordName::SphericalElevation, T::Double { min: None, max: None }),
                rec(RecordName::SphericalInvalidState, T::Integer { min: 0, max: 2 }),
                rec(RecordName::Intensity, T::Integer { min: 0, max: 4095 }),
                rec(RecordName::IsIntensityInvalid, T::Integer { min: 0, max: 1 }),
                rec(RecordName::RowIndex, T::Integer { min: 0, max: 999 }),
                rec(RecordName::ColumnIndex, T::Integer { min: 0, max: 999 }),
            ];
            let mut pc = w.add_pointcloud("{scan}", proto).unwrap();
            for i in 0..n as i64 {
                pc.add_point(vec![
                    RecordValue::ScaledInteger((i * 7919) % (1 << 20)),
                    RecordValue::Single((i % 640) as f32 * 1e-3 - 0.3),
                    RecordValue::Double((i / 640) as f64 * 1e-3 - 0.2),
                    RecordValue::Integer(if i % 17 == 0 { 2 } else { 0 }),
                    RecordValue::Integer((i * 31) % 4096),
                    RecordValue::Integer(i64::from(i % 13 == 0)),
                    RecordValue::Integer(i / 1000),
                    RecordValue::Integer(i % 1000),
                ])
                .unwrap();
            }
            pc.finalize().unwrap();
            w.finalize().unwrap();
        }
        buf.into_inner()
    }

    fn same_f32(a: &[f32], b: &[f32]) -> bool {
        a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits())
    }

    /// The parallel decoder gives what the crate's reader gives, bit for bit: on the files of
    /// another implementation (pye57 / libE57Format) and on a 150 000-record scan of every
    /// field kind (records over several packets and several decoding chunks).
    #[test]
    fn the_packet_decoder_equals_the_crate_reader() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../tests/data/e57");
        let mut files: Vec<Vec<u8>> =
            ["organized.e57", "two_scans.e57"].iter().map(|f| std::fs::read(dir.join(f)).unwrap()).collect();
        files.push(synthetic(150_000));
        let mut scans = 0;
        for bytes in &files {
            let mut reader = E57Reader::new(Cursor::new(&bytes[..])).unwrap();
            for (i, pc) in reader.pointclouds().iter().enumerate() {
                let has = |n: RecordName| pc.prototype.iter().any(|r| r.name == n);
                let fast = packets::read_scan(bytes, pc).expect("a scan the packet decoder reads");
                let (points, intensity, cells, dropped) = crate_read(
                    &mut reader,
                    pc,
                    i,
                    bytes.len(),
                    has(RecordName::Intensity),
                    has(RecordName::RowIndex) && has(RecordName::ColumnIndex),
                )
                .unwrap();
                assert_eq!(fast.dropped, dropped, "scan {i}");
                let flat = |p: &[[f32; 3]]| p.iter().flatten().copied().collect::<Vec<f32>>();
                assert!(same_f32(&flat(&fast.points), &flat(&points)), "scan {i}: points differ");
                match (&fast.intensity, &intensity) {
                    (Some(a), Some(b)) => assert!(same_f32(a, b), "scan {i}: intensities differ"),
                    (a, b) => assert_eq!(a.is_some(), b.is_some()),
                }
                assert_eq!(fast.grid, cells.and_then(|c| grid_of(&c)), "scan {i}");
                scans += 1;
            }
        }
        assert_eq!(scans, 4);
        let big = packets::read_scan(&files[2], &E57Reader::new(Cursor::new(&files[2][..])).unwrap().pointclouds()[0])
            .unwrap();
        assert_eq!(big.dropped, 150_000usize.div_ceil(17), "the invalid records are dropped");
        assert!(big.intensity.as_ref().unwrap().iter().filter(|v| v.is_nan()).count() > 10_000);
    }

    /// A data page whose CRC does not match is declined by the packet decoder, and the read
    /// fails with the crate's checksum error.
    #[test]
    fn a_damaged_page_is_an_error() {
        let mut bytes = synthetic(20_000);
        let pc = E57Reader::new(Cursor::new(&bytes[..])).unwrap().pointclouds()[0].clone();
        let at = usize::try_from(pc.file_offset).unwrap() + 2000;
        bytes[at] ^= 0x5a;
        assert!(packets::read_scan(&bytes, &pc).is_none());
        let e = read(&bytes, None, None).expect_err("a damaged page");
        assert!(e.to_string().contains("checksum"), "{e}");
    }

    /// Damage the binary section anywhere — packet headers, buffer sizes, values — with the
    /// page checksums made right again, so the decoder sees it: it never panics, and where it
    /// and the crate's reader both decode the scan they agree.
    #[test]
    fn damaged_packets_with_right_checksums_never_panic() {
        let clean = synthetic(3000);
        let pc = E57Reader::new(Cursor::new(&clean[..])).unwrap().pointclouds()[0].clone();
        let page = usize::try_from(u64::from_le_bytes(clean[40..48].try_into().unwrap())).unwrap();
        let start = usize::try_from(pc.file_offset).unwrap();
        let mut state = 0x9e37_79b9_7f4a_7c15_u64;
        let mut next = || {
            state ^= state << 13;
            state ^= state >> 7;
            state ^= state << 17;
            state
        };
        let (mut both, mut declined) = (0, 0);
        for _ in 0..400 {
            let mut bytes = clean.clone();
            for _ in 0..1 + next() % 4 {
                // Mostly the section's first packets (headers and sizes), sometimes anywhere.
                let span = if next() % 2 == 0 { 200 } else { clean.len() - start };
                let at = start + (next() as usize) % span.min(clean.len() - start);
                if at % page < page - 4 {
                    bytes[at] = next() as u8;
                }
            }
            for p in bytes.chunks_exact_mut(page) {
                let (data, crc) = p.split_at_mut(page - 4);
                crc.copy_from_slice(&crc32c::crc32c(data).to_be_bytes());
            }
            let Ok(mut reader) = E57Reader::new(Cursor::new(&bytes[..])) else { continue };
            let Some(pc) = reader.pointclouds().first().cloned() else { continue };
            let fast = packets::read_scan(&bytes, &pc);
            let slow = crate_read(&mut reader, &pc, 0, bytes.len(), true, true);
            match (fast, slow) {
                (Some(f), Ok((points, _, _, dropped))) => {
                    both += 1;
                    assert_eq!((f.points.len(), f.dropped), (points.len(), dropped));
                }
                (None, _) => declined += 1,
                _ => {}
            }
        }
        assert!(both > 0 && declined > 0, "{both} decoded by both, {declined} declined");
    }
}
