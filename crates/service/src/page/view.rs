//! [`DetectView`]: what the commissioning page draws of one Detect — the verdict and the
//! gate's figures, the stage timings, and, when the registration ran, the scan coloured by
//! its deviation, the registered sample, the rival pose and the paths.
//!
//! The clouds are decimated by a fixed stride (deterministic, every part of the scan kept in
//! proportion) and quantised to 16 bits per coordinate about their bounding box's centre: a
//! 300 mm part is drawn at 5 µm steps, and 200 000 scan points with their deviations take
//! 1.6 MB (2.1 MB as base64). The same document is served by the page's API and inlined into
//! the offline HTML of `grindvis detect --export-dir`.

use std::time::{SystemTime, UNIX_EPOCH};

use base64::Engine as _;
use serde::Serialize;

use grindvis_core::cloud::PointCloud;
use grindvis_core::inspect::{DetectParams, DetectResult};
use grindvis_core::math::Iso3;
use grindvis_core::registration::{Registration, SampleModel};

use crate::proto;
use crate::wire;

/// Scan points drawn at most (the rest are skipped by a fixed stride).
pub const MAX_SCAN_POINTS: usize = 200_000;
/// Registered-sample points drawn at most.
pub const MAX_SAMPLE_POINTS: usize = 60_000;
/// Rival-pose sample points drawn at most (a refused Detect only).
pub const MAX_RIVAL_POINTS: usize = 30_000;

/// Deviation code of a scan point that is not on the part (clutter, table, beyond the edge).
pub const OFF_PART: i16 = i16::MIN;

/// How a Detect ended.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Registered, gated and answered (with zero or more targets).
    Accepted,
    /// The registration ran and the gate refused it: no path was given.
    Refused,
    /// No registration to show: bad input, a missing workpiece, a full queue.
    Error,
}

/// The gate's thresholds in force and the rival the ambiguity test weighed.
#[derive(Debug, Clone, Default, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct Gate {
    /// Minimum fitness.
    pub min_fitness: f64,
    /// Maximum inlier RMSE (mm).
    pub max_rmse_mm: f64,
    /// Largest share of the judged scan points allowed behind the sample's surface.
    pub max_see_through: f64,
    /// Largest share of the sample's visible surface allowed seen straight through in one
    /// connected region (a feature the scanned object lacks).
    pub max_see_through_region: f64,
    /// Smallest share of the sample's visible surface the scan must cover.
    pub min_support: f64,
    /// Fitness margin within which a clearly different pose is a rival.
    pub ambiguity_margin: f64,
    /// The rival's fitness, when one was refined.
    pub runner_up_fitness: Option<f64>,
    /// RMS offset (mm) of the sample between the rival and the chosen pose.
    pub runner_up_offset_mm: Option<f64>,
    /// The rival's inlier RMSE (mm).
    pub runner_up_rmse_mm: Option<f64>,
}

/// The list entry of one Detect: everything but the clouds.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct DetectSummary {
    /// Number of this Detect since the service started (from 1).
    pub id: u64,
    /// When it finished, ms since the Unix epoch.
    pub unix_ms: u64,
    /// The stored workpiece's id, or empty for an ad hoc sample.
    pub workpiece: String,
    /// `token-name@peer` of the caller.
    pub caller: String,
    /// How it ended.
    pub verdict: Verdict,
    /// The gRPC code name (`OK`, `FAILED_PRECONDITION`, …).
    pub code: String,
    /// The refusal or error message; empty when accepted.
    pub message: String,
    /// Wall time of the RPC's work (ms), load included.
    pub ms: f64,
    /// Targets found.
    pub targets: usize,
    /// Scan points received.
    pub scan_points: usize,
    /// The registration (the refused one for a refusal), as the API returns it.
    pub registration: Option<proto::Registration>,
    /// The gate's thresholds and the rival.
    pub gate: Option<Gate>,
    /// Stage timings (ms), as the API returns them.
    pub timings: Option<proto::StageTimings>,
    /// Half-width of the tolerance band (mm): the difference threshold.
    pub tolerance_mm: f64,
    /// How many Detects in a row ended like this one (an error repeated by a client that
    /// retries is kept once, counted); 1 for the others.
    pub repeats: u64,
}

/// One cloud of a view, decimated and quantised.
#[derive(Debug, Clone, PartialEq, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct Layer {
    /// Points in the layer.
    pub count: usize,
    /// Points it was decimated from.
    pub total: usize,
    /// Quantisation origin (mm, scanner frame): the bounding box's centre.
    pub origin: [f64; 3],
    /// Millimetres per quantisation step.
    pub step_mm: f64,
    /// Base64 of `count` little-endian `i16` triples: position = origin + step × q.
    pub positions: String,
    /// Base64 of `count` little-endian `i16` deviations in µm (saturating at ±32.767 mm;
    /// [`OFF_PART`] where the point is not on the part); absent for a layer without one.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub deviation_um: Option<String>,
}

/// The indices of a cloud of `n` points a layer of at most `max` draws: every
/// `ceil(n / max)`-th one.
fn drawn(n: usize, max: usize) -> Vec<usize> {
    (0..n).step_by(n.div_ceil(max.max(1)).max(1)).collect()
}

impl Layer {
    /// The points of `cloud` (moved by `iso` when given), every `ceil(n / max)`-th one, with
    /// the deviation (mm, NaN off the part) of each when given (one per point of `cloud`).
    pub fn new(cloud: &PointCloud, iso: Option<&Iso3>, deviation_mm: Option<&[f32]>, max: usize) -> Self {
        let idx = drawn(cloud.len(), max);
        let dev: Option<Vec<f32>> =
            deviation_mm.map(|d| idx.iter().map(|&i| d.get(i).copied().unwrap_or(f32::NAN)).collect());
        Self::of(cloud, iso, &idx, dev.as_deref())
    }

    /// The points `idx` of `cloud` (moved by `iso`), with `deviation_mm[k]` for `idx[k]`;
    /// non-finite points are left out with their deviation.
    fn of(cloud: &PointCloud, iso: Option<&Iso3>, idx: &[usize], deviation_mm: Option<&[f32]>) -> Self {
        let (pts, kept): (Vec<[f64; 3]>, Vec<usize>) = idx
            .iter()
            .enumerate()
            .filter_map(|(k, &i)| {
                let p = nalgebra::Point3::from(cloud.points[i].map(f64::from));
                let p = iso.map_or(p, |m| m.transform_point(&p));
                [p.x, p.y, p.z].iter().all(|v| v.is_finite()).then_some(([p.x, p.y, p.z], k))
            })
            .unzip();
        let mut lo = [f64::INFINITY; 3];
        let mut hi = [f64::NEG_INFINITY; 3];
        for p in &pts {
            for k in 0..3 {
                lo[k] = lo[k].min(p[k]);
                hi[k] = hi[k].max(p[k]);
            }
        }
        let origin = if pts.is_empty() { [0.0; 3] } else { [0, 1, 2].map(|k| 0.5 * (lo[k] + hi[k])) };
        let half = if pts.is_empty() { 0.0 } else { (0..3).map(|k| 0.5 * (hi[k] - lo[k])).fold(0.0, f64::max) };
        let step_mm = (half / f64::from(i16::MAX)).max(1e-6);
        let mut bytes = Vec::with_capacity(pts.len() * 6);
        for p in &pts {
            for k in 0..3 {
                let q = ((p[k] - origin[k]) / step_mm).round().clamp(-f64::from(i16::MAX), f64::from(i16::MAX)) as i16;
                bytes.extend_from_slice(&q.to_le_bytes());
            }
        }
        let deviation_um = deviation_mm.map(|d| {
            let mut out = Vec::with_capacity(kept.len() * 2);
            for &k in &kept {
                let v = d[k];
                let q =
                    if v.is_finite() { (f64::from(v) * 1e3).round().clamp(-32767.0, 32767.0) as i16 } else { OFF_PART };
                out.extend_from_slice(&q.to_le_bytes());
            }
            base64::engine::general_purpose::STANDARD.encode(out)
        });
        Self {
            count: pts.len(),
            total: cloud.len(),
            origin,
            step_mm,
            positions: base64::engine::general_purpose::STANDARD.encode(bytes),
            deviation_um,
        }
    }
}

/// Everything the page draws of one Detect.
#[derive(Debug, Clone, Serialize)]
#[serde(rename_all = "camelCase")]
pub struct DetectView {
    /// The list entry.
    #[serde(flatten)]
    pub summary: DetectSummary,
    /// The scan, coloured by its deviation when the Detect was accepted.
    pub scan: Option<Layer>,
    /// The sample at the chosen pose (the refused one for a refusal).
    pub sample: Option<Layer>,
    /// The sample at the rival pose the ambiguity test weighed, when there was one.
    pub rival: Option<Layer>,
    /// The targets and their paths (scanner frame), as the API returns them.
    pub paths: Vec<proto::MachiningTarget>,
}

impl DetectView {
    /// A view of `summary` with its clouds and paths.
    pub fn new(summary: DetectSummary, layers: Layers, paths: Vec<proto::MachiningTarget>) -> Self {
        Self { summary, scan: layers.scan, sample: layers.sample, rival: layers.rival, paths }
    }
}

/// The clouds of a view, built on the compute pool where the scan and the model are at hand.
#[derive(Debug, Clone, Default)]
pub struct Layers {
    /// See [`DetectView::scan`].
    pub scan: Option<Layer>,
    /// See [`DetectView::sample`].
    pub sample: Option<Layer>,
    /// See [`DetectView::rival`].
    pub rival: Option<Layer>,
}

impl Layers {
    /// The layers of a registration: the scan, coloured by `deviation_mm` (the deviation map
    /// of an accepted Detect) or, without one, by its distance to the sample at the chosen
    /// pose (a refused Detect: what the refused pose explains); the sample at the chosen pose
    /// and at the rival pose.
    pub fn new(model: &SampleModel, scan: &PointCloud, reg: &Registration, deviation_mm: Option<&[f32]>) -> Self {
        let idx = drawn(scan.len(), MAX_SCAN_POINTS);
        let dev: Vec<f32> = match deviation_mm {
            Some(d) => idx.iter().map(|&i| d.get(i).copied().unwrap_or(f32::NAN)).collect(),
            None => distance_to_pose(model, scan, &idx, &reg.scan_from_sample, reg.quality.inlier_distance_mm),
        };
        Self {
            scan: Some(Layer::of(scan, None, &idx, Some(&dev))),
            sample: Some(Layer::new(&model.fine.cloud, Some(&reg.scan_from_sample), None, MAX_SAMPLE_POINTS)),
            rival: reg.runner_up.map(|p| Layer::new(&model.fine.cloud, Some(&p), None, MAX_RIVAL_POINTS)),
        }
    }
}

/// Signed distance (mm) of the scan points `idx` to the sample at `pose`, along the nearest
/// fine sample point's normal; NaN beyond five `band`s.
fn distance_to_pose(model: &SampleModel, scan: &PointCloud, idx: &[usize], pose: &Iso3, band_mm: f64) -> Vec<f32> {
    use rayon::prelude::*;
    let inv = pose.inverse();
    let normals = model.fine.normals();
    let cutoff = (5.0 * band_mm) as f32;
    idx.par_iter()
        .map(|&i| {
            let q = inv.transform_point(&nalgebra::Point3::from(scan.points[i].map(f64::from)));
            let q = [q.x as f32, q.y as f32, q.z as f32];
            let Some(nb) = model.fine.grid.nearest_within(&q, cutoff) else { return f32::NAN };
            let s = model.fine.cloud.points[nb.index];
            match normals.get(nb.index) {
                Some(nrm) => (0..3).map(|k| (q[k] - s[k]) * nrm[k]).sum(),
                None => nb.distance,
            }
        })
        .collect()
}

/// The gate in force for `reg` under `params`.
pub fn gate(reg: &Registration, params: &DetectParams) -> Gate {
    let g = &params.registration.gate;
    let q = &reg.quality;
    Gate {
        min_fitness: g.min_fitness,
        max_rmse_mm: g.max_rmse_for(q),
        max_see_through: g.max_see_through,
        max_see_through_region: g.max_see_through_region,
        min_support: g.min_support,
        ambiguity_margin: g.ambiguity_margin,
        runner_up_fitness: q.runner_up_fitness,
        runner_up_offset_mm: q.runner_up_offset_mm,
        runner_up_rmse_mm: q.runner_up_rmse_mm,
    }
}

/// The summary and paths of an accepted Detect (`resp` is what the API returned).
pub fn accepted(
    result: &DetectResult,
    params: &DetectParams,
    resp: &proto::DetectResponse,
    scan_points: usize,
) -> (DetectSummary, Vec<proto::MachiningTarget>) {
    let summary = DetectSummary {
        ms: resp.timings.as_ref().map_or(0.0, |t| t.total_ms),
        targets: resp.targets.len(),
        scan_points,
        registration: resp.registration.clone(),
        gate: Some(gate(&result.registration, params)),
        timings: resp.timings,
        tolerance_mm: result.scales.difference_threshold_mm,
        ..outcome(Verdict::Accepted, tonic::Code::Ok, String::new())
    };
    (summary, resp.targets.clone())
}

/// The summary of a refused Detect: the refused registration and why.
pub fn refused(
    reg: &Registration,
    params: &DetectParams,
    code: tonic::Code,
    message: String,
    scan_points: usize,
) -> DetectSummary {
    let t = &reg.timings;
    DetectSummary {
        ms: t.total_ms,
        targets: 0,
        scan_points,
        registration: Some(wire::registration(reg)),
        gate: Some(gate(reg, params)),
        timings: Some(proto::StageTimings {
            downsample_ms: t.downsample_ms,
            normals_ms: t.normals_ms,
            features_ms: t.features_ms,
            coarse_ms: t.coarse_ms,
            icp_ms: t.icp_ms,
            total_ms: t.total_ms,
            ..Default::default()
        }),
        // The scan is coloured by its distance to the refused pose, in inlier distances.
        tolerance_mm: reg.quality.inlier_distance_mm,
        ..outcome(Verdict::Refused, code, message)
    }
}

/// The summary of a Detect that gave no registration.
pub fn failed(code: tonic::Code, message: String) -> DetectSummary {
    outcome(Verdict::Error, code, message)
}

/// A summary with the outcome alone, stamped now; the figures are filled by the caller.
fn outcome(verdict: Verdict, code: tonic::Code, message: String) -> DetectSummary {
    DetectSummary {
        id: 0,
        unix_ms: unix_ms(),
        workpiece: String::new(),
        caller: String::new(),
        verdict,
        code: code_name(code).into(),
        message,
        ms: 0.0,
        targets: 0,
        scan_points: 0,
        registration: None,
        gate: None,
        timings: None,
        tolerance_mm: 0.0,
        repeats: 1,
    }
}

/// Strings kept in the history at most this long (bytes): a request may carry a workpiece id
/// or provoke a message of megabytes, which the page needs no more of.
pub const MAX_TEXT: usize = 512;

/// `s` cut to [`MAX_TEXT`] bytes at a character boundary, marked with `…` when cut.
pub fn clip(mut s: String) -> String {
    if s.len() > MAX_TEXT {
        let mut end = MAX_TEXT;
        while !s.is_char_boundary(end) {
            end -= 1;
        }
        s.truncate(end);
        s.push('…');
    }
    s
}

/// The canonical (`SCREAMING_SNAKE`) name of a gRPC code, as grpcurl prints it.
pub fn code_name(code: tonic::Code) -> &'static str {
    use tonic::Code as C;
    match code {
        C::Ok => "OK",
        C::Cancelled => "CANCELLED",
        C::Unknown => "UNKNOWN",
        C::InvalidArgument => "INVALID_ARGUMENT",
        C::DeadlineExceeded => "DEADLINE_EXCEEDED",
        C::NotFound => "NOT_FOUND",
        C::AlreadyExists => "ALREADY_EXISTS",
        C::PermissionDenied => "PERMISSION_DENIED",
        C::ResourceExhausted => "RESOURCE_EXHAUSTED",
        C::FailedPrecondition => "FAILED_PRECONDITION",
        C::Aborted => "ABORTED",
        C::OutOfRange => "OUT_OF_RANGE",
        C::Unimplemented => "UNIMPLEMENTED",
        C::Internal => "INTERNAL",
        C::Unavailable => "UNAVAILABLE",
        C::DataLoss => "DATA_LOSS",
        C::Unauthenticated => "UNAUTHENTICATED",
    }
}

fn unix_ms() -> u64 {
    SystemTime::now().duration_since(UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn decode_i16(s: &str) -> Vec<i16> {
        let b = base64::engine::general_purpose::STANDARD.decode(s).unwrap();
        b.chunks_exact(2).map(|c| i16::from_le_bytes([c[0], c[1]])).collect()
    }

    /// Decimation keeps every stride-th point, and the quantised positions come back within
    /// half a step; deviations come back in µm with the off-part code where NaN.
    #[test]
    fn layers_round_trip_within_half_a_step() {
        let pts: Vec<[f32; 3]> = (0..10_000)
            .map(|i| [(i % 100) as f32 * 1.5 - 70.0, (i / 100) as f32 * 0.7 + 3.0, (i as f32 * 0.01).sin()])
            .collect();
        let dev: Vec<f32> =
            (0..10_000).map(|i| if i % 7 == 0 { f32::NAN } else { (i % 50) as f32 * 0.01 - 0.2 }).collect();
        let cloud = PointCloud::from_points(pts.clone());
        let l = Layer::new(&cloud, None, Some(&dev), 3000);
        let stride = 10_000usize.div_ceil(3000);
        assert_eq!(l.count, 10_000usize.div_ceil(stride));
        assert_eq!(l.total, 10_000);
        let q = decode_i16(&l.positions);
        let d = decode_i16(l.deviation_um.as_deref().unwrap());
        assert_eq!(q.len(), 3 * l.count);
        assert_eq!(d.len(), l.count);
        for (j, i) in (0..10_000).step_by(stride).enumerate() {
            for k in 0..3 {
                let back = l.origin[k] + l.step_mm * f64::from(q[3 * j + k]);
                assert!((back - f64::from(pts[i][k])).abs() <= 0.5 * l.step_mm + 1e-5, "point {i} axis {k}");
            }
            if dev[i].is_nan() {
                assert_eq!(d[j], OFF_PART);
            } else {
                assert!((f64::from(d[j]) - f64::from(dev[i]) * 1e3).abs() <= 0.5 + 1e-3);
            }
        }
        // 5 µm steps or finer for a part 300 mm across.
        assert!(l.step_mm < 0.005, "step {}", l.step_mm);
    }

    #[test]
    fn long_texts_are_clipped_at_a_character_boundary() {
        assert_eq!(clip("short".into()), "short");
        let long = "é".repeat(MAX_TEXT);
        let c = clip(long);
        assert!(c.len() <= MAX_TEXT + '…'.len_utf8() && c.ends_with('…'));
    }

    #[test]
    fn non_finite_points_are_skipped_with_their_deviation() {
        let cloud = PointCloud::from_points(vec![[0.0, 0.0, 0.0], [f32::NAN, 0.0, 0.0], [1.0, 2.0, 3.0]]);
        let l = Layer::new(&cloud, None, Some(&[0.1, 0.2, 0.3]), 10);
        assert_eq!(l.count, 2);
        assert_eq!(decode_i16(l.deviation_um.as_deref().unwrap()), vec![100, 300]);
    }
}
