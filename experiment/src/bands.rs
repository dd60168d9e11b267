//! PNG curves with std bands (plotters, bitmap backend): the mean over seeds as a line with
//! markers, mean +- std as a light band of the same colour; panels stacked vertically
//! (the paper's figures: return on top, distinctive trajectories below).

use std::path::Path;

use macfn_trainer::plot::save_png;
use plotters::prelude::*;

use crate::{Error, Result};

/// One method's curve: (x, mean, std) per point, and how many seeds made it.
pub struct Band {
    pub name: String,
    /// Index into the palette (a method keeps its colour in every picture).
    pub color: usize,
    pub points: Vec<(f64, f64, f64)>,
}

/// One panel of a picture.
pub struct Panel {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub bands: Vec<Band>,
}

/// A colour per method (matplotlib's tab10, in the order of the method registry, `macfn_trainer::methods`).
pub(crate) const PALETTE: [RGBColor; 8] = [
    RGBColor(214, 39, 40),
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
];

fn range(values: impl Iterator<Item = f64>) -> Option<(f64, f64)> {
    let (lo, hi) = values.filter(|v| v.is_finite()).fold((f64::MAX, f64::MIN), |(a, b), v| (a.min(v), b.max(v)));
    (lo <= hi).then_some((lo, hi))
}

/// Draws `panels` stacked into a PNG at `path` (`title` above them). Panels without a
/// finite point show "no data"; nothing is invented.
pub fn band_plot(path: &Path, title: &str, panels: &[Panel]) -> Result<()> {
    let err = |e: String| Error::Plot { path: path.display().to_string(), detail: e };
    save_png(path, (900, 380 * panels.len().max(1) as u32 + 40), err, |root| {
        let root = root.titled(title, ("sans-serif", 22)).map_err(|e| err(e.to_string()))?;
        for (area, panel) in root.split_evenly((panels.len().max(1), 1)).iter().zip(panels) {
            let finite = |p: &&(f64, f64, f64)| p.0.is_finite() && p.1.is_finite() && p.2.is_finite();
            let xs = range(panel.bands.iter().flat_map(|b| b.points.iter().filter(finite).map(|p| p.0)));
            let ys = range(panel.bands.iter().flat_map(|b| b.points.iter().filter(finite).flat_map(|p| [p.1 - p.2, p.1 + p.2])));
            let (Some(xs), Some(ys)) = (xs, ys) else {
                area.draw(&Text::new(format!("{}: no data", panel.title), (20, 40), ("sans-serif", 18))).map_err(|e| err(e.to_string()))?;
                continue;
            };
            let ((x0, x1), (y0, y1)) = macfn_trainer::plot::axes(xs, ys);
            let mut chart = ChartBuilder::on(area)
                .caption(&panel.title, ("sans-serif", 18))
                .margin(12)
                .x_label_area_size(40)
                .y_label_area_size(60)
                .build_cartesian_2d(x0..x1, y0..y1)
                .map_err(|e| err(e.to_string()))?;
            chart.configure_mesh().x_desc(panel.x_label.as_str()).y_desc(panel.y_label.as_str()).draw().map_err(|e| err(e.to_string()))?;
            for b in &panel.bands {
                let c = PALETTE[b.color % PALETTE.len()];
                let pts: Vec<(f64, f64, f64)> = b.points.iter().filter(finite).copied().collect();
                if pts.is_empty() {
                    continue;
                }
                if pts.len() > 1 {
                    let mut outline: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1 + p.2)).collect();
                    outline.extend(pts.iter().rev().map(|p| (p.0, p.1 - p.2)));
                    chart.draw_series(std::iter::once(Polygon::new(outline, c.mix(0.18).filled()))).map_err(|e| err(e.to_string()))?;
                } else {
                    let p = pts[0];
                    chart
                        .draw_series(std::iter::once(PathElement::new(vec![(p.0, p.1 - p.2), (p.0, p.1 + p.2)], c.stroke_width(2))))
                        .map_err(|e| err(e.to_string()))?;
                }
                let line: Vec<(f64, f64)> = pts.iter().map(|p| (p.0, p.1)).collect();
                chart
                    .draw_series(LineSeries::new(line.clone(), c.stroke_width(2)))
                    .map_err(|e| err(e.to_string()))?
                    .label(b.name.as_str())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 18, y)], c.stroke_width(2)));
                if line.len() <= 60 {
                    chart.draw_series(line.iter().map(|&p| Circle::new(p, 3, c.filled()))).map_err(|e| err(e.to_string()))?;
                }
            }
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperLeft)
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| err(e.to_string()))?;
        }
        Ok(())
    })
}
