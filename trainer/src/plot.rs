//! PNG plots of a run's curves (plotters, bitmap backend), regenerated as the run goes.

use std::path::Path;

use plotters::{coord::Shift, prelude::*};

use crate::error::{Error, Result};
use crate::files::write_atomic;

/// The canvas a picture is drawn on.
pub type Canvas<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

/// Draws a `width x height` picture with `draw` on a white canvas and writes it to `path` as
/// an 8-bit RGB PNG, whole (a reader never sees half a file); `err` turns a drawing or
/// encoding message into the caller's error.
pub fn save_png<E>(
    path: &Path,
    (width, height): (u32, u32),
    err: impl Fn(String) -> E,
    draw: impl FnOnce(&Canvas<'_>) -> std::result::Result<(), E>,
) -> std::result::Result<(), E> {
    let mut rgb = vec![0u8; width as usize * height as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (width, height)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| err(e.to_string()))?;
        draw(&root)?;
        root.present().map_err(|e| err(e.to_string()))?;
    }
    let mut png = Vec::new();
    let mut encoder = ::png::Encoder::new(&mut png, width, height);
    encoder.set_color(::png::ColorType::Rgb);
    encoder.set_depth(::png::BitDepth::Eight);
    encoder.write_header().and_then(|mut w| w.write_image_data(&rgb)).map_err(|e| err(format!("PNG encoding: {e}")))?;
    write_atomic(path, &png).map_err(|e| err(e.to_string()))
}

/// One named curve.
pub struct Series<'a> {
    pub name: &'a str,
    pub points: Vec<(f64, f64)>,
}

const COLORS: [RGBColor; 4] = [RGBColor(31, 119, 180), RGBColor(214, 39, 40), RGBColor(44, 160, 44), RGBColor(148, 103, 189)];

/// The axes around data spanning `x` and `y`: a flat x range widened to one unit, y padded
/// by 8 % of its span (at least 1e-3) so that no point sits on the frame.
pub fn axes((mut x0, mut x1): (f64, f64), (y0, y1): (f64, f64)) -> ((f64, f64), (f64, f64)) {
    if x1 - x0 < 1e-9 {
        x0 -= 0.5;
        x1 += 0.5;
    }
    let pad = ((y1 - y0) * 0.08).max(1e-3);
    ((x0, x1), (y0 - pad, y1 + pad))
}

/// Draws `series` as lines with markers into a PNG at `path`; `log_y` plots log10(y).
pub fn line_plot(path: &Path, title: &str, x_label: &str, y_label: &str, series: &[Series<'_>], log_y: bool) -> Result<()> {
    let err = |e: String| Error::Plot { path: path.display().to_string(), detail: e };
    let tf = |y: f64| if log_y { y.max(1e-12).log10() } else { y };
    let pts: Vec<(f64, f64)> = series.iter().flat_map(|s| s.points.iter().map(|&(x, y)| (x, tf(y)))).filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
    if pts.is_empty() {
        return Ok(());
    }
    let xs = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.0), b.max(p.0)));
    let ys = pts.iter().fold((f64::MAX, f64::MIN), |(a, b), p| (a.min(p.1), b.max(p.1)));
    let ((x0, x1), (y0, y1)) = axes(xs, ys);
    save_png(path, (900, 480), err, |root| {
        let mut chart = ChartBuilder::on(root)
            .caption(title, ("sans-serif", 22))
            .margin(12)
            .x_label_area_size(40)
            .y_label_area_size(60)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| err(e.to_string()))?;
        let y_desc = if log_y { format!("log10 {y_label}") } else { y_label.to_owned() };
        chart.configure_mesh().x_desc(x_label).y_desc(y_desc).draw().map_err(|e| err(e.to_string()))?;
        for (k, s) in series.iter().enumerate() {
            let c = COLORS[k % COLORS.len()];
            let data: Vec<(f64, f64)> = s.points.iter().map(|&(x, y)| (x, tf(y))).filter(|(x, y)| x.is_finite() && y.is_finite()).collect();
            chart
                .draw_series(LineSeries::new(data.clone(), c.stroke_width(2)))
                .map_err(|e| err(e.to_string()))?
                .label(s.name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
            if data.len() <= 60 {
                chart.draw_series(data.iter().map(|&p| Circle::new(p, 3, c.filled()))).map_err(|e| err(e.to_string()))?;
            }
        }
        if series.len() > 1 {
            chart.configure_series_labels().background_style(WHITE.mix(0.8)).border_style(BLACK).draw().map_err(|e| err(e.to_string()))?;
        }
        Ok(())
    })
}

/// A mass on a regular 2-D grid of cells, `mass[row][col]`, rows along y.
pub struct Grid<'a> {
    pub title: &'a str,
    pub mass: &'a [Vec<f64>],
}

/// Side-by-side heatmaps of grids over `[x0, x1] x [y0, y1]` (white = 0, dark = the
/// largest cell of all panels), into a PNG at `path`.
pub fn heatmaps(path: &Path, title: &str, range: ((f64, f64), (f64, f64)), grids: &[Grid<'_>]) -> Result<()> {
    let err = |e: String| Error::Plot { path: path.display().to_string(), detail: e };
    let ((x0, x1), (y0, y1)) = range;
    let max = grids.iter().flat_map(|g| g.mass.iter().flatten()).fold(0.0f64, |a, &b| a.max(b)).max(1e-12);
    save_png(path, (460 * grids.len().max(1) as u32, 480), err, |root| {
        let root = root.titled(title, ("sans-serif", 20)).map_err(|e| err(e.to_string()))?;
        for (area, g) in root.split_evenly((1, grids.len().max(1))).iter().zip(grids) {
            let mut chart = ChartBuilder::on(area)
                .caption(g.title, ("sans-serif", 16))
                .margin(10)
                .x_label_area_size(30)
                .y_label_area_size(35)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| err(e.to_string()))?;
            chart.configure_mesh().disable_mesh().draw().map_err(|e| err(e.to_string()))?;
            let rows = g.mass.len().max(1);
            let cols = g.mass.first().map_or(1, Vec::len).max(1);
            let (dx, dy) = ((x1 - x0) / cols as f64, (y1 - y0) / rows as f64);
            chart
                .draw_series(g.mass.iter().enumerate().flat_map(|(r, row)| {
                    row.iter().enumerate().map(move |(c, &m)| {
                        let v = (m / max).clamp(0.0, 1.0);
                        let shade = RGBColor((255.0 * (1.0 - 0.85 * v)) as u8, (255.0 * (1.0 - 0.6 * v)) as u8, 255);
                        let (cx, cy) = (x0 + c as f64 * dx, y0 + r as f64 * dy);
                        Rectangle::new([(cx, cy), (cx + dx, cy + dy)], shade.filled())
                    })
                }))
                .map_err(|e| err(e.to_string()))?;
        }
        Ok(())
    })
}
