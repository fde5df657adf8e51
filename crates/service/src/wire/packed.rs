//! The wire type `grindvis.v1.PackedPoints`, encoded and decoded in bulk.
//!
//! prost's generated code decodes a packed `repeated float` one element at a time and grows
//! the vector as it goes; for a 1.5M-point scan (4.7M floats, 18 MB) that is ~15–20 ms of the
//! Detect RPC, plus a copy into the cloud type. This type has the same fields and the same
//! wire format, but a packed field is one `memcpy` into a vector allocated once at its final
//! size, and [`PackedPoints::into_cloud`] reuses that allocation for the cloud's points.
//! Unpacked encodings (one `fixed32` per value, which proto3 parsers must also accept) and
//! unknown fields are handled as prost handles them.

use prost::bytes::{Buf, BufMut};
use prost::encoding::{self, DecodeContext, WireType};
use prost::DecodeError;

use super::{field, FieldError};
use grindvis_core::cloud::PointCloud;

/// Packed point triples (mm); normals optional, same count when present.
#[derive(Clone, PartialEq, Default, Debug)]
pub struct PackedPoints {
    /// `x y z` per point, mm.
    pub xyz: Vec<f32>,
    /// `nx ny nz` per point (unit vectors), or empty.
    pub normals: Vec<f32>,
    /// Columns of an organized capture (`xyz` row-major, NaN for holes), or 0.
    pub width: u32,
    /// Per-point confidence (0–1), or empty.
    pub confidence: Vec<f32>,
}

const XYZ: u32 = 1;
const NORMALS: u32 = 2;
const WIDTH: u32 = 3;
const CONFIDENCE: u32 = 4;

fn encode_floats(tag: u32, values: &[f32], buf: &mut impl BufMut) {
    if values.is_empty() {
        return;
    }
    if cfg!(target_endian = "little") {
        encoding::encode_key(tag, WireType::LengthDelimited, buf);
        encoding::encode_varint(4 * values.len() as u64, buf);
        buf.put_slice(bytemuck::cast_slice(values));
    } else {
        encoding::float::encode_packed(tag, values, buf);
    }
}

/// Merges one occurrence of a `repeated float` field. A packed field whose length prefix
/// lies in the buffer's first chunk and whose bytes are all there is one bulk copy; anything
/// else (unpacked values, a truncated or ragged field) goes to prost's own decoder, so errors
/// are prost's.
fn merge_floats(
    values: &mut Vec<f32>,
    wire_type: WireType,
    buf: &mut impl Buf,
    ctx: DecodeContext,
) -> Result<(), DecodeError> {
    if wire_type == WireType::LengthDelimited {
        let mut peek = buf.chunk();
        let before = peek.len();
        if let Ok(len) = encoding::decode_varint(&mut peek) {
            let prefix = before - peek.len();
            if len % 4 == 0 && len <= (buf.remaining() - prefix) as u64 {
                buf.advance(prefix);
                bulk_copy(values, (len / 4) as usize, buf);
                return Ok(());
            }
        }
    }
    encoding::float::merge_repeated(wire_type, values, buf, ctx)
}

/// Appends `n` little-endian floats from `buf` (which holds at least `4 n` bytes).
fn bulk_copy(values: &mut Vec<f32>, n: usize, buf: &mut impl Buf) {
    let start = values.len();
    if start == 0 {
        // A zeroed allocation of the final size: fresh pages, written once by the copy, and
        // a capacity of exactly `n` (so `into_cloud` can reuse it).
        *values = vec![0.0; n];
    } else {
        values.resize(start + n, 0.0);
    }
    let dst = &mut values[start..];
    buf.copy_to_slice(bytemuck::cast_slice_mut(dst));
    if cfg!(target_endian = "big") {
        for v in dst {
            *v = f32::from_bits(u32::from_le(v.to_bits()));
        }
    }
}

impl prost::Message for PackedPoints {
    fn encode_raw(&self, buf: &mut impl BufMut) {
        encode_floats(XYZ, &self.xyz, buf);
        encode_floats(NORMALS, &self.normals, buf);
        if self.width != 0 {
            encoding::uint32::encode(WIDTH, &self.width, buf);
        }
        encode_floats(CONFIDENCE, &self.confidence, buf);
    }

    fn merge_field(
        &mut self,
        tag: u32,
        wire_type: WireType,
        buf: &mut impl Buf,
        ctx: DecodeContext,
    ) -> Result<(), DecodeError> {
        match tag {
            XYZ => merge_floats(&mut self.xyz, wire_type, buf, ctx).map_err(|mut e| {
                e.push("PackedPoints", "xyz");
                e
            }),
            NORMALS => merge_floats(&mut self.normals, wire_type, buf, ctx).map_err(|mut e| {
                e.push("PackedPoints", "normals");
                e
            }),
            WIDTH => encoding::uint32::merge(wire_type, &mut self.width, buf, ctx).map_err(|mut e| {
                e.push("PackedPoints", "width");
                e
            }),
            CONFIDENCE => merge_floats(&mut self.confidence, wire_type, buf, ctx).map_err(|mut e| {
                e.push("PackedPoints", "confidence");
                e
            }),
            _ => encoding::skip_field(wire_type, tag, buf, ctx),
        }
    }

    fn encoded_len(&self) -> usize {
        encoding::float::encoded_len_packed(XYZ, &self.xyz)
            + encoding::float::encoded_len_packed(NORMALS, &self.normals)
            + if self.width != 0 { encoding::uint32::encoded_len(WIDTH, &self.width) } else { 0 }
            + encoding::float::encoded_len_packed(CONFIDENCE, &self.confidence)
    }

    fn clear(&mut self) {
        self.xyz.clear();
        self.normals.clear();
        self.width = 0;
        self.confidence.clear();
    }
}

fn triples(v: Vec<f32>) -> Vec<[f32; 3]> {
    match bytemuck::allocation::try_cast_vec(v) {
        Ok(t) => t,
        // Capacity not a multiple of 3 floats (a field sent in pieces): copy.
        Err((_, v)) => v.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect(),
    }
}

/// No NaN or infinite coordinate: a branch-free test of the exponent bits.
fn finite(t: &[f32; 3]) -> bool {
    const EXP: u32 = 0x7f80_0000;
    (t[0].to_bits() & EXP != EXP) & (t[1].to_bits() & EXP != EXP) & (t[2].to_bits() & EXP != EXP)
}

/// A cloud with its pixel grid (organized captures) and per-point confidence, if any.
pub type CloudParts = (PointCloud, Option<grindvis_core::cloud::organized::PixelGrid>, Option<Vec<f32>>);

impl PackedPoints {
    /// Packs a cloud's points (and normals when it has them).
    pub fn from_cloud(c: &PointCloud) -> Self {
        PackedPoints {
            xyz: bytemuck::cast_slice(&c.points).to_vec(),
            normals: c.normals.as_deref().map(|n| bytemuck::cast_slice(n).to_vec()).unwrap_or_default(),
            ..PackedPoints::default()
        }
    }

    /// Checks the counts (`name` is the field path for the error) and the number of points.
    pub fn check(&self, name: &str) -> Result<usize, FieldError> {
        if self.xyz.len() % 3 != 0 {
            return Err(field(
                &format!("{name}.xyz"),
                format!("has {} floats, not a multiple of 3 (x y z per point)", self.xyz.len()),
            ));
        }
        if !self.normals.is_empty() && self.normals.len() != self.xyz.len() {
            return Err(field(
                &format!("{name}.normals"),
                format!(
                    "has {} floats for {} points; give 3 per point or none",
                    self.normals.len(),
                    self.xyz.len() / 3
                ),
            ));
        }
        Ok(self.xyz.len() / 3)
    }

    /// The cloud with its pixel grid (when `width` > 0) and its confidence (when given): the
    /// points with a NaN or infinite coordinate (or normal) are dropped and become the grid's
    /// holes. `name` is the field path for errors.
    pub fn into_parts(self, name: &str) -> Result<CloudParts, FieldError> {
        let n = self.check(name)?;
        if !self.confidence.is_empty() && self.confidence.len() != n {
            return Err(field(
                &format!("{name}.confidence"),
                format!("has {} values for {n} points; give one per point or none", self.confidence.len()),
            ));
        }
        let width = self.width;
        if width == 0 && self.confidence.is_empty() {
            return Ok((self.into_cloud(name)?, None, None));
        }
        let rows = if width > 0 { n / width as usize } else { 0 };
        if width > 0 && (n % width as usize != 0 || rows == 0) {
            return Err(field(
                &format!("{name}.width"),
                format!("is {width} but the {n} points are not whole rows of it (row-major, NaN for holes)"),
            ));
        }
        // The decoded arrays become the cloud's, filtered in place (an 8M-point capture is
        // 95 MB: no copy of it).
        let PackedPoints { xyz, normals, confidence, .. } = self;
        let mut pts = triples(xyz);
        let mut nrm = (!normals.is_empty()).then(|| triples(normals));
        let keep: Vec<usize> =
            (0..n).filter(|&i| finite(&pts[i]) && nrm.as_ref().is_none_or(|v| finite(&v[i]))).collect();
        if keep.len() < n {
            let mut mask = vec![false; n];
            keep.iter().for_each(|&i| mask[i] = true);
            let retain = |v: &mut Vec<[f32; 3]>| {
                let mut k = mask.iter();
                v.retain(|_| k.next().copied().unwrap_or(false));
            };
            retain(&mut pts);
            if let Some(v) = nrm.as_mut() {
                retain(v);
            }
        }
        let cloud = match nrm {
            Some(v) => PointCloud::with_normals(pts, v),
            None => PointCloud::from_points(pts),
        };
        let conf = (!confidence.is_empty()).then(|| keep.iter().map(|&i| confidence[i]).collect());
        let grid = if width > 0 {
            let pixel = keep.iter().map(|&i| i as u32).collect();
            let g = grindvis_core::cloud::organized::PixelGrid::new(width, rows as u32, pixel).ok_or_else(|| {
                field(&format!("{name}.width"), format!("{width} × {rows} pixels is more than a grid can index"))
            })?;
            Some(g)
        } else {
            None
        };
        Ok((cloud, grid, conf))
    }

    /// The cloud, without points that have a NaN or infinite coordinate (or normal); the
    /// point array reuses the decoded allocation when it can. `name` is the field path.
    pub fn into_cloud(self, name: &str) -> Result<PointCloud, FieldError> {
        self.check(name)?;
        let mut pts = triples(self.xyz);
        if self.normals.is_empty() {
            pts.retain(finite);
            return Ok(PointCloud::from_points(pts));
        }
        let mut nrm = triples(self.normals);
        if !(pts.iter().all(finite) && nrm.iter().all(finite)) {
            let keep: Vec<bool> = pts.iter().zip(&nrm).map(|(a, b)| finite(a) && finite(b)).collect();
            let mut k = keep.iter();
            pts.retain(|_| k.next().copied().unwrap_or(false));
            let mut k = keep.iter();
            nrm.retain(|_| k.next().copied().unwrap_or(false));
        }
        Ok(PointCloud::with_normals(pts, nrm))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use prost::Message;

    /// The generated-code encoding: prost's own packed (or unpacked) float encoder.
    fn reference(xyz: &[f32], normals: &[f32], packed: bool) -> Vec<u8> {
        let mut b = Vec::new();
        for (tag, v) in [(XYZ, xyz), (NORMALS, normals)] {
            if packed {
                encoding::float::encode_packed(tag, v, &mut b);
            } else {
                encoding::float::encode_repeated(tag, v, &mut b);
            }
        }
        b
    }

    #[test]
    fn same_bytes_as_prost_and_decodes_both_encodings() {
        let xyz: Vec<f32> = (0..3000).map(|i| i as f32 * 0.37 - 100.0).collect();
        let normals: Vec<f32> = (0..3000).map(|i| (i as f32).sin()).collect();
        let p = PackedPoints { xyz: xyz.clone(), normals: normals.clone(), ..PackedPoints::default() };
        let ours = p.encode_to_vec();
        assert_eq!(ours, reference(&xyz, &normals, true));
        assert_eq!(ours.len(), p.encoded_len());
        assert_eq!(PackedPoints::decode(&ours[..]).expect("packed"), p);
        let unpacked = reference(&xyz, &normals, false);
        assert_eq!(PackedPoints::decode(&unpacked[..]).expect("unpacked"), p);
        // A field sent in two pieces is concatenated; an unknown field is skipped.
        let mut split = reference(&xyz[..300], &[], true);
        encoding::string::encode(9, &"extra".to_string(), &mut split);
        split.extend(reference(&xyz[300..], &normals, true));
        assert_eq!(PackedPoints::decode(&split[..]).expect("split"), p);
        assert_eq!(PackedPoints::decode(&[][..]).expect("empty"), PackedPoints::default());
    }

    #[test]
    fn proto3_json_mapping_is_kept() {
        let p = PackedPoints { xyz: vec![1.5, -2.0, 3.0], ..PackedPoints::default() };
        let json = serde_json::to_string(&p).expect("json");
        assert_eq!(json, r#"{"xyz":[1.5,-2.0,3.0]}"#);
        assert_eq!(serde_json::from_str::<PackedPoints>(&json).expect("parse"), p);
        let special: PackedPoints = serde_json::from_str(r#"{"xyz":["NaN",1,"2.5"],"normals":[]}"#).expect("parse");
        assert!(special.xyz[0].is_nan() && special.xyz[1..] == [1.0, 2.5]);
    }

    #[test]
    fn truncated_or_ragged_fields_are_errors() {
        let good = reference(&[1.0, 2.0, 3.0], &[], true);
        for cut in 1..good.len() {
            assert!(PackedPoints::decode(&good[..cut]).is_err(), "cut at {cut}");
        }
        // Length 5: not a whole number of floats.
        let ragged = [0x0a, 5, 0, 0, 128, 63, 7];
        assert!(PackedPoints::decode(&ragged[..]).is_err());
    }

    #[test]
    fn an_organized_capture_keeps_its_grid_its_holes_and_its_confidence() {
        let nan = f32::NAN;
        let p = PackedPoints {
            xyz: vec![0.0, 0.0, 400.0, nan, nan, nan, 2.0, 0.0, 400.0, 0.0, 1.0, 400.0, 1.0, 1.0, 400.0, nan, 0.0, 0.0],
            width: 3,
            confidence: vec![0.9, 0.0, 0.8, 0.7, 0.6, 0.5],
            ..PackedPoints::default()
        };
        let decoded = PackedPoints::decode(&p.encode_to_vec()[..]).expect("decode");
        assert_eq!((decoded.width, decoded.confidence.len()), (3, 6));
        let (c, grid, conf) = decoded.into_parts("scan.points").expect("parts");
        let g = grid.expect("grid");
        assert_eq!((g.width, g.height, g.pixel.clone()), (3, 2, vec![0, 2, 3, 4]));
        assert_eq!(c.points[1], [2.0, 0.0, 400.0]);
        assert_eq!(conf, Some(vec![0.9, 0.8, 0.7, 0.6]));
        let ragged = PackedPoints { width: 4, ..p.clone() }.into_parts("scan.points").unwrap_err();
        assert_eq!(ragged.field, "scan.points.width");
        let short = PackedPoints { confidence: vec![1.0], ..p }.into_parts("scan.points").unwrap_err();
        assert_eq!(short.field, "scan.points.confidence");
    }

    #[test]
    fn into_cloud_drops_non_finite_points_and_checks_counts() {
        let p = PackedPoints {
            xyz: vec![1.0, 2.0, 3.0, f32::NAN, 0.0, 0.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0],
            normals: vec![0.0, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0, f32::INFINITY, 0.0, 1.0, 0.0, 0.0],
            ..PackedPoints::default()
        };
        let c = p.clone().into_cloud("scan.points").expect("cloud");
        assert_eq!(c.points, vec![[1.0, 2.0, 3.0], [7.0, 8.0, 9.0]]);
        assert_eq!(c.normals, Some(vec![[0.0, 0.0, 1.0], [1.0, 0.0, 0.0]]));
        let bare = PackedPoints { normals: vec![], ..p.clone() }.into_cloud("s").expect("cloud");
        assert_eq!(bare.points, vec![[1.0, 2.0, 3.0], [4.0, 5.0, 6.0], [7.0, 8.0, 9.0]]);
        let decoded = PackedPoints::decode(&PackedPoints::from_cloud(&c).encode_to_vec()[..]).expect("decode");
        assert_eq!(decoded.into_cloud("s").expect("cloud"), c);
        let e = PackedPoints { xyz: vec![1.0, 2.0], ..PackedPoints::default() }.into_cloud("scan.points").unwrap_err();
        assert_eq!(e.field, "scan.points.xyz");
        let e = PackedPoints { xyz: vec![1.0; 6], normals: vec![0.0; 3], ..PackedPoints::default() }
            .into_cloud("scan.points")
            .unwrap_err();
        assert_eq!(e.field, "scan.points.normals");
    }
}
