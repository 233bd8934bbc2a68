//! PNG figures with plotters (bitmap backend, the DejaVu font embedded in the binary).

use anyhow::{Context, Result};
use plotters::prelude::*;
use plotters::style::register_font;
use std::path::Path;

static FONT: &[u8] = include_bytes!("../assets/DejaVuSans.ttf");

/// Registers the embedded font once (plotters' ab_glyph backend has no system fonts).
pub fn init_font() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        let _ = register_font("sans-serif", FontStyle::Normal, FONT);
    });
}

/// A line series: label and (x, y) points.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
}

fn bounds(series: &[Series]) -> ((f64, f64), (f64, f64)) {
    let mut xr = (f64::MAX, f64::MIN);
    let mut yr = (f64::MAX, f64::MIN);
    for s in series {
        for &(x, y) in &s.points {
            if x.is_finite() && y.is_finite() {
                xr = (xr.0.min(x), xr.1.max(x));
                yr = (yr.0.min(y), yr.1.max(y));
            }
        }
    }
    if xr.0 > xr.1 {
        xr = (0.0, 1.0);
    }
    if yr.0 > yr.1 {
        yr = (0.0, 1.0);
    }
    if (xr.1 - xr.0).abs() < 1e-9 {
        xr.1 = xr.0 + 1.0;
    }
    if (yr.1 - yr.0).abs() < 1e-9 {
        yr = (yr.0 - 0.5, yr.1 + 0.5);
    }
    (xr, yr)
}

/// Draws one chart of line series into a drawing area.
pub fn chart<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    title: &str,
    x_label: &str,
    y_label: &str,
    series: &[Series],
    legend: bool,
    equal_aspect: bool,
) -> Result<()>
where
    DB::ErrorType: 'static,
{
    let ((mut x0, mut x1), (mut y0, mut y1)) = bounds(series);
    if equal_aspect {
        let h = (x1 - x0).max(y1 - y0) / 2.0 * 1.05;
        let (cx, cy) = ((x0 + x1) / 2.0, (y0 + y1) / 2.0);
        (x0, x1, y0, y1) = (cx - h, cx + h, cy - h, cy + h);
    }
    let mut c = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 18))
        .margin(8)
        .x_label_area_size(32)
        .y_label_area_size(48)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| anyhow::anyhow!("chart: {e}"))?;
    c.configure_mesh()
        .x_desc(x_label)
        .y_desc(y_label)
        .label_style(("sans-serif", 12))
        .draw()
        .map_err(|e| anyhow::anyhow!("mesh: {e}"))?;
    for (i, s) in series.iter().enumerate() {
        let color = Palette99::pick(i).mix(if legend { 1.0 } else { 0.5 });
        let drawn = c
            .draw_series(LineSeries::new(
                s.points.iter().copied(),
                color.stroke_width(if legend { 2 } else { 1 }),
            ))
            .map_err(|e| anyhow::anyhow!("series: {e}"))?;
        if legend {
            drawn.label(s.label.clone()).legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 16, y)], color.stroke_width(2))
            });
        }
    }
    if legend {
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 12))
            .draw()
            .map_err(|e| anyhow::anyhow!("legend: {e}"))?;
    }
    Ok(())
}

/// A grid of charts written to `path`: `charts` = (title, x label, y label, series, legend, equal aspect).
#[allow(clippy::type_complexity)]
pub fn grid(
    path: &Path,
    cols: usize,
    charts: &[(String, &str, &str, Vec<Series>, bool, bool)],
) -> Result<()> {
    init_font();
    let rows = charts.len().div_ceil(cols);
    let root = BitMapBackend::new(path, (cols as u32 * 480, rows as u32 * 360)).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| anyhow::anyhow!("fill: {e}"))?;
    let areas = root.split_evenly((rows, cols));
    for (a, (t, xl, yl, s, legend, eq)) in areas.iter().zip(charts) {
        chart(a, t, xl, yl, s, *legend, *eq)?;
    }
    root.present()
        .with_context(|| format!("writing {}", path.display()))?;
    Ok(())
}
