//! The PNG report of a Detect, drawn with plotters: three orthographic views (XY, XZ, YZ, as
//! the paper's figures 10–12) of the part's scan points coloured by their deviation in the
//! tolerance band, each target's points by their excess height, the paths with their
//! normals; axes in millimetres, a caption with the gate's figures and two colour bars. Text
//! is set in DejaVu Sans (`assets/fonts`, embedded).

use std::path::Path;

use anyhow::Context;
use plotters::coord::Shift;
use plotters::prelude::*;

use grindvis_core::cloud::PointCloud;
use grindvis_core::inspect::DetectResult;

const PANEL: u32 = 620;
const FOOTER: u32 = 170;
const FONT: &str = "sans-serif";
/// DejaVu Sans cut to the characters the report draws (see `assets/fonts/README.md`).
const FONT_BYTES: &[u8] = include_bytes!("../../assets/fonts/DejaVuSans-subset.ttf");
/// Scan points drawn per view at most (a fixed stride over the rest).
const MAX_POINTS: usize = 400_000;

/// The colour of a deviation `d` (mm) against a tolerance band of ±`band` mm, as inspection
/// tools draw a deviation map: green within the band, red for extra material beyond it, blue
/// for missing material, each darker up to 4 bands beyond; grey for NaN (not the part). The
/// commissioning page draws the same colours (`web/src/decode.js`).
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
fn heat(t: f64) -> RGBColor {
    let t = t.clamp(0.0, 1.0);
    let (r, g, b) = if t < 0.33 {
        (0.0, t / 0.33, 1.0)
    } else if t < 0.66 {
        let u = (t - 0.33) / 0.33;
        (u, 1.0, 1.0 - u)
    } else {
        (1.0, 1.0 - (t - 0.66) / 0.34, 0.0)
    };
    RGBColor((r * 255.0) as u8, (g * 255.0) as u8, (b * 255.0) as u8)
}

fn rgb(c: [u8; 3]) -> RGBColor {
    RGBColor(c[0], c[1], c[2])
}

/// A drawing error as an `anyhow` error (plotters' errors borrow the backend).
fn draw_err<E: std::fmt::Debug>(e: E) -> anyhow::Error {
    anyhow::anyhow!("drawing the report: {e:?}")
}

/// What the views draw, in mm (scanner frame).
struct Scene<'a> {
    scan: &'a PointCloud,
    result: &'a DetectResult,
    /// The scan points on the part (deviation measured), every stride-th.
    part: Vec<usize>,
    lo: [f64; 3],
    hi: [f64; 3],
    band: f32,
    max_excess: f64,
}

impl Scene<'_> {
    fn point(&self, i: usize) -> [f64; 3] {
        self.scan.points[i].map(f64::from)
    }
}

/// One orthographic view onto axes `a` (right) and `b` (up), equal scales.
fn view(area: &DrawingArea<BitMapBackend<'_>, Shift>, s: &Scene<'_>, a: usize, b: usize) -> anyhow::Result<()> {
    const AXES: [&str; 3] = ["x", "y", "z"];
    let span = (s.hi[a] - s.lo[a]).max(s.hi[b] - s.lo[b]).max(1e-3) * 1.06;
    let (ca, cb) = (0.5 * (s.lo[a] + s.hi[a]), 0.5 * (s.lo[b] + s.hi[b]));
    let mut chart = ChartBuilder::on(area)
        .caption(format!("{}{} view", AXES[a].to_uppercase(), AXES[b].to_uppercase()), (FONT, 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(52)
        .build_cartesian_2d(ca - span / 2.0..ca + span / 2.0, cb - span / 2.0..cb + span / 2.0)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .light_line_style(RGBColor(238, 238, 238))
        .x_desc(format!("{} (mm)", AXES[a]))
        .y_desc(format!("{} (mm)", AXES[b]))
        .label_style((FONT, 13))
        .axis_desc_style((FONT, 14))
        .draw()
        .map_err(draw_err)?;
    let r = s.result;
    chart
        .draw_series(s.part.iter().map(|&i| {
            let p = s.point(i);
            Pixel::new((p[a], p[b]), rgb(deviation_color(r.height_mm[i], s.band)))
        }))
        .map_err(draw_err)?;
    let thr = r.scales.difference_threshold_mm;
    for t in &r.targets {
        chart
            .draw_series(t.indices.iter().map(|&i| {
                let p = s.point(i);
                let c = heat((f64::from(r.height_mm[i]) - thr) / (s.max_excess - thr).max(1e-6));
                Circle::new((p[a], p[b]), 1, c.filled())
            }))
            .map_err(draw_err)?;
        let normal = span / 40.0;
        chart
            .draw_series(t.path.iter().map(|p| {
                let tip = p.position + p.normal * normal;
                PathElement::new(vec![(p.position[a], p.position[b]), (tip[a], tip[b])], RGBColor(200, 0, 200))
            }))
            .map_err(draw_err)?;
        chart
            .draw_series(LineSeries::new(t.path.iter().map(|p| (p.position[a], p.position[b])), BLACK.stroke_width(2)))
            .map_err(draw_err)?;
        chart
            .draw_series(t.path.iter().map(|p| Circle::new((p.position[a], p.position[b]), 3, BLACK.filled())))
            .map_err(draw_err)?;
    }
    Ok(())
}

/// A horizontal colour bar over `range` (mm) coloured by `color`, with its axis and title.
fn colour_bar(
    area: &DrawingArea<BitMapBackend<'_>, Shift>,
    title: &str,
    range: std::ops::Range<f64>,
    color: impl Fn(f64) -> RGBColor,
) -> anyhow::Result<()> {
    let mut chart = ChartBuilder::on(area)
        .caption(title, (FONT, 15))
        .margin_left(20)
        .margin_right(30)
        .x_label_area_size(28)
        .build_cartesian_2d(range.clone(), 0.0..1.0)
        .map_err(draw_err)?;
    chart
        .configure_mesh()
        .disable_y_axis()
        .disable_mesh()
        .x_labels(7)
        .label_style((FONT, 12))
        .draw()
        .map_err(draw_err)?;
    let n = 240;
    let w = (range.end - range.start) / f64::from(n);
    chart
        .draw_series((0..n).map(|k| {
            let x = range.start + w * f64::from(k);
            Rectangle::new([(x, 0.0), (x + w, 1.0)], color(x + w / 2.0).filled())
        }))
        .map_err(draw_err)?;
    Ok(())
}

/// Writes the report of `result` on `scan` to `path`.
///
/// # Errors
/// No scan point lies on the sample, or the file cannot be written.
pub fn write_report(path: &Path, scan: &PointCloud, result: &DetectResult) -> anyhow::Result<()> {
    // Registering the same bytes again is harmless; a font that does not parse is a build bug.
    plotters::style::register_font(FONT, FontStyle::Normal, FONT_BYTES)
        .map_err(|_| anyhow::anyhow!("the embedded report font does not parse"))?;
    let on_part: Vec<usize> = (0..scan.len()).filter(|&i| result.height_mm[i].is_finite()).collect();
    if on_part.is_empty() {
        anyhow::bail!("nothing to draw: no scan point lies on the sample");
    }
    let mut lo = [f64::INFINITY; 3];
    let mut hi = [f64::NEG_INFINITY; 3];
    for &i in &on_part {
        for k in 0..3 {
            lo[k] = lo[k].min(f64::from(scan.points[i][k]));
            hi[k] = hi[k].max(f64::from(scan.points[i][k]));
        }
    }
    let stride = on_part.len().div_ceil(MAX_POINTS).max(1);
    let thr = result.scales.difference_threshold_mm;
    let max_excess = result.targets.iter().map(|t| t.max_excess_mm).fold(0.0, f64::max);
    let scene = Scene {
        scan,
        result,
        part: on_part.into_iter().step_by(stride).collect(),
        lo,
        hi,
        band: thr as f32,
        max_excess: max_excess.max(thr + 1e-3),
    };

    let (w, h) = (PANEL * 3, PANEL + FOOTER);
    let mut px = vec![255u8; (w * h * 3) as usize];
    {
        let root = BitMapBackend::with_buffer(&mut px, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(draw_err)?;
        let (top, footer) = root.split_vertically(PANEL);
        let panels = top.split_evenly((1, 3));
        for (area, (a, b)) in panels.iter().zip([(0, 1), (0, 2), (1, 2)]) {
            view(area, &scene, a, b)?;
        }
        let reg = &result.registration;
        let q = &reg.quality;
        let caption = format!(
            "fitness {:.3}   inlier RMSE {:.4} mm   noise σ {:.4} mm   targets {}   difference points {}   \
             max excess {:.2} mm   tolerance ±{:.2} mm",
            q.fitness,
            q.inlier_rmse_mm,
            q.noise_mm,
            result.targets.len(),
            result.difference_points,
            max_excess,
            thr
        );
        footer.draw(&Text::new(caption, (20, 10), (FONT, 17).into_font())).map_err(draw_err)?;
        footer
            .draw(&Text::new(
                "black: path (dots: path points)   magenta: normals (1/40 of the view)   circles: target points by excess",
                (20, 34),
                (FONT, 14).into_font().color(&RGBColor(70, 70, 70)),
            ))
            .map_err(draw_err)?;
        let bars = footer.margin(60, 8, 0, 0);
        let (left, right) = bars.split_horizontally(w / 2);
        let b = f64::from(scene.band.max(1e-6));
        colour_bar(
            &left,
            "deviation (mm): green within the tolerance band, red extra, blue missing",
            -5.0 * b..5.0 * b,
            |x| rgb(deviation_color(x as f32, scene.band)),
        )?;
        colour_bar(&right, "target points: excess height (mm)", thr..scene.max_excess, |x| {
            heat((x - thr) / (scene.max_excess - thr).max(1e-6))
        })?;
        root.present().map_err(draw_err)?;
    }

    // Through the atomic writer, as every file grindvis writes: a crash leaves the old
    // report or none, never half of one.
    grindvis_io::atomic_write_with(path, |out| {
        let mut enc = png::Encoder::new(out, w, h);
        enc.set_color(png::ColorType::Rgb);
        enc.set_depth(png::BitDepth::Eight);
        let io = |e: png::EncodingError| grindvis_io::FileError {
            op: "writing",
            path: path.to_path_buf(),
            source: std::io::Error::other(e.to_string()),
        };
        let mut writer = enc.write_header().map_err(io)?;
        writer.write_image_data(&px).map_err(io)?;
        writer.finish().map_err(io)
    })
    .with_context(|| format!("writing the report {}", path.display()))?;
    Ok(())
}
