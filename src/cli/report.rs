//! The PNG report of a Detect: three orthographic views (XY, XZ, YZ, as the paper's
//! figures 10–12) of the scan in grey, the difference cloud coloured by excess height, the
//! path with its normals on top, a scale bar per view and a caption with the quality.

use std::path::Path;

use anyhow::Context;
use nalgebra::Vector3;

use grindvis_core::cloud::PointCloud;
use grindvis_core::inspect::DetectResult;

use super::font::glyph;

const PANEL: usize = 560;
const CAPTION: usize = 64;
const BG: [u8; 3] = [255, 255, 255];

struct Canvas {
    w: usize,
    h: usize,
    px: Vec<u8>,
}

impl Canvas {
    fn new(w: usize, h: usize) -> Self {
        Self { w, h, px: BG.iter().copied().cycle().take(w * h * 3).collect() }
    }

    fn set(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as usize) < self.w && (y as usize) < self.h {
            let i = (y as usize * self.w + x as usize) * 3;
            self.px[i..i + 3].copy_from_slice(&c);
        }
    }

    fn dot(&mut self, x: f64, y: f64, r: i64, c: [u8; 3]) {
        let (cx, cy) = (x.round() as i64, y.round() as i64);
        for dy in -r..=r {
            for dx in -r..=r {
                if dx * dx + dy * dy <= r * r {
                    self.set(cx + dx, cy + dy, c);
                }
            }
        }
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3]) {
        let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.set((a.0 + (b.0 - a.0) * t).round() as i64, (a.1 + (b.1 - a.1) * t).round() as i64, c);
        }
    }

    fn text(&mut self, x: usize, y: usize, s: &str, scale: usize, c: [u8; 3]) {
        let mut cx = x;
        for ch in s.chars() {
            if let Some(g) = glyph(ch) {
                for (row, bits) in g.iter().enumerate() {
                    for col in 0..5 {
                        if bits & (1 << (4 - col)) != 0 {
                            for sy in 0..scale {
                                for sx in 0..scale {
                                    self.set((cx + col * scale + sx) as i64, (y + row * scale + sy) as i64, c);
                                }
                            }
                        }
                    }
                }
            }
            cx += 6 * scale;
        }
    }
}

/// The colour of a deviation `d` (mm) against a tolerance band of ±`band` mm, as inspection
/// tools draw a deviation map: green within the band, red for extra material beyond it, blue
/// for missing material, each darker up to 4 bands beyond; grey for NaN (not the part).
pub fn deviation_color(d: f32, band: f32) -> [u8; 3] {
    let lerp = |a: [f32; 3], b: [f32; 3], t: f32| [0, 1, 2].map(|k| (a[k] + (b[k] - a[k]) * t) as u8);
    let band = band.max(1e-6);
    if d.is_nan() {
        [150, 150, 150]
    } else if d.abs() <= band {
        [40, 170, 60]
    } else if d > 0.0 {
        lerp([255.0, 160.0, 140.0], [190.0, 0.0, 0.0], ((d - band) / (4.0 * band)).clamp(0.0, 1.0))
    } else {
        lerp([140.0, 175.0, 255.0], [0.0, 30.0, 190.0], ((-d - band) / (4.0 * band)).clamp(0.0, 1.0))
    }
}

/// Blue → cyan → yellow → red for `t` in [0, 1].
fn heat(t: f64) -> [u8; 3] {
    let t = t.clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.33 {
        let u = t / 0.33;
        (0.0, u, 1.0)
    } else if t < 0.66 {
        let u = (t - 0.33) / 0.33;
        (u, 1.0, 1.0 - u)
    } else {
        let u = (t - 0.66) / 0.34;
        (1.0, 1.0 - u, 0.0)
    };
    [(r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8]
}

/// Writes the report of `result` on `scan` to `path`.
pub fn write_report(path: &Path, scan: &PointCloud, result: &DetectResult) -> anyhow::Result<()> {
    // Frame the part: the points inside the sample's support (height recorded), robustly.
    let inside: Vec<Vector3<f64>> = scan
        .points
        .iter()
        .zip(&result.height_mm)
        .filter(|(_, h)| h.is_finite())
        .map(|(p, _)| Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2])))
        .collect();
    let pts: &[Vector3<f64>] = &inside;
    if pts.is_empty() {
        anyhow::bail!("nothing to draw: no scan point lies on the sample");
    }
    let mut lo = Vector3::repeat(f64::INFINITY);
    let mut hi = Vector3::repeat(f64::NEG_INFINITY);
    for p in pts {
        lo = lo.inf(p);
        hi = hi.sup(p);
    }
    let views: [(usize, usize, &str); 3] = [(0, 1, "XY"), (0, 2, "XZ"), (1, 2, "YZ")];
    let mut canvas = Canvas::new(PANEL * 3, PANEL + CAPTION);
    let margin = 30.0;
    let max_excess = result.targets.iter().map(|t| t.max_excess_mm).fold(0.0, f64::max).max(1e-3);
    let thr = result.scales.difference_threshold_mm;
    let stride = (scan.len() / 400_000).max(1);
    for (v, (a, b, name)) in views.iter().enumerate() {
        let span = (hi[*a] - lo[*a]).max(hi[*b] - lo[*b]).max(1e-6);
        let s = (PANEL as f64 - 2.0 * margin) / span;
        let ox = (v * PANEL) as f64 + margin + ((PANEL as f64 - 2.0 * margin) - (hi[*a] - lo[*a]) * s) / 2.0;
        let oy = margin + ((PANEL as f64 - 2.0 * margin) - (hi[*b] - lo[*b]) * s) / 2.0;
        let map = |p: &Vector3<f64>| (ox + (p[*a] - lo[*a]) * s, oy + (hi[*b] - p[*b]) * s);
        for (i, p) in scan.points.iter().enumerate().step_by(stride) {
            let h = result.height_mm[i];
            if !h.is_finite() {
                continue;
            }
            let q = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
            let (x, y) = map(&q);
            canvas.set(x.round() as i64, y.round() as i64, deviation_color(h, thr as f32));
        }
        for t in &result.targets {
            for &i in &t.indices {
                let p = scan.points[i];
                let q = Vector3::new(f64::from(p[0]), f64::from(p[1]), f64::from(p[2]));
                let (x, y) = map(&q);
                let c = heat((f64::from(result.height_mm[i]) - thr) / (max_excess - thr).max(1e-6));
                canvas.dot(x, y, 1, c);
            }
            for w in t.path.windows(2) {
                canvas.line(map(&w[0].position), map(&w[1].position), [0, 0, 0]);
            }
            for p in &t.path {
                let tip = p.position + p.normal * 6.0;
                canvas.line(map(&p.position), map(&tip), [200, 0, 200]);
                canvas.dot(map(&p.position).0, map(&p.position).1, 3, [0, 0, 0]);
            }
        }
        // scale bar: a round length near a fifth of the panel
        let target_mm = span / 5.0;
        let bar = [1.0, 2.0, 5.0, 10.0, 20.0, 50.0, 100.0, 200.0, 500.0]
            .into_iter()
            .min_by(|x, y| (x - target_mm).abs().total_cmp(&(y - target_mm).abs()))
            .unwrap_or(10.0);
        let x0 = (v * PANEL) as f64 + 20.0;
        let y0 = PANEL as f64 - 14.0;
        for dy in 0..3 {
            canvas.line((x0, y0 + f64::from(dy)), (x0 + bar * s, y0 + f64::from(dy)), [0, 0, 0]);
        }
        canvas.text(x0 as usize, (y0 - 12.0) as usize, &format!("{bar} MM"), 1, [0, 0, 0]);
        canvas.text(v * PANEL + 10, 8, name, 2, [0, 0, 0]);
        canvas.line(((v * PANEL) as f64, 0.0), ((v * PANEL) as f64, PANEL as f64), [210, 210, 210]);
    }
    let reg = &result.registration;
    let caption = format!(
        "FITNESS {:.3}  RMSE {:.3} MM  TARGETS {}  DIFFERENCE {} PTS  MAX EXCESS {:.2} MM  THRESHOLD {:.2} MM",
        reg.quality.fitness,
        reg.quality.inlier_rmse_mm,
        result.targets.len(),
        result.difference_points,
        result.targets.iter().map(|t| t.max_excess_mm).fold(0.0, f64::max),
        thr
    );
    canvas.text(12, PANEL + 12, &caption, 2, [0, 0, 0]);
    canvas.text(
        12,
        PANEL + 40,
        "GREY SCAN  COLOUR EXCESS (BLUE LOW - RED HIGH)  BLACK PATH  MAGENTA NORMALS (6 MM)",
        1,
        [60, 60, 60],
    );

    let file = std::fs::File::create(path).with_context(|| format!("creating {}", path.display()))?;
    let mut enc = png::Encoder::new(std::io::BufWriter::new(file), canvas.w as u32, canvas.h as u32);
    enc.set_color(png::ColorType::Rgb);
    enc.set_depth(png::BitDepth::Eight);
    let mut w = enc.write_header().with_context(|| format!("writing {}", path.display()))?;
    w.write_image_data(&canvas.px).with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
