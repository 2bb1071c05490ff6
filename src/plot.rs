//! A labelled SVG line chart (training curves of examples).

use anyhow::Result;
use plotters::prelude::*;
use std::path::Path;

/// One line: label, colour, points.
pub struct Series {
    /// Legend label.
    pub label: String,
    /// Colour.
    pub color: RGBColor,
    /// `(x, y)` points.
    pub points: Vec<(f64, f64)>,
}

/// Writes an SVG line chart with one panel per `(title, series)` entry, side by side.
pub fn write_line_charts(path: &Path, x_label: &str, panels: &[(&str, Vec<Series>)]) -> Result<()> {
    let width = 450 * panels.len().max(1) as u32;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (width, 380)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| anyhow::anyhow!("{e}"))?;
        let areas = root.split_evenly((1, panels.len().max(1)));
        for ((title, series), area) in panels.iter().zip(areas) {
            let points = series
                .iter()
                .flat_map(|s| s.points.iter())
                .filter(|p| p.1.is_finite());
            let (x_max, lo, hi) = points.fold((1.0f64, f64::MAX, f64::MIN), |(x, lo, hi), p| {
                (x.max(p.0), lo.min(p.1), hi.max(p.1))
            });
            let (lo, hi) = if lo < hi {
                (lo, hi + 0.05 * (hi - lo))
            } else {
                (0.0, 1.0)
            };
            let mut chart = ChartBuilder::on(&area)
                .caption(*title, ("sans-serif", 16))
                .margin(12)
                .x_label_area_size(32)
                .y_label_area_size(52)
                .build_cartesian_2d(0f64..x_max, lo..hi)
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            chart
                .configure_mesh()
                .x_desc(x_label)
                .draw()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
            for s in series {
                let color = s.color;
                chart
                    .draw_series(LineSeries::new(s.points.clone(), color.stroke_width(2)))
                    .map_err(|e| anyhow::anyhow!("{e}"))?
                    .label(s.label.clone())
                    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 16, y)], color));
            }
            chart
                .configure_series_labels()
                .background_style(WHITE.mix(0.8))
                .border_style(BLACK)
                .draw()
                .map_err(|e| anyhow::anyhow!("{e}"))?;
        }
        root.present().map_err(|e| anyhow::anyhow!("{e}"))?;
    }
    crate::image_io::write_atomic(path, svg.as_bytes())
}
