//! `sweep.svg`: the error measures against the delay, one line per
//! controller, with the points that are not stable marked.
//!
//! SVG through plotters' own text layout, like `crate::plot`: no system
//! fonts, so it renders on any machine. The y axes are logarithmic: a
//! stable point's steady error is a thousandth of an unstable one's, and
//! both must be readable on one plot.

use std::path::Path;

use plotters::coord::Shift;
use plotters::prelude::*;

use super::PointMetrics;
use crate::plot::PlotError;

/// One colour per controller, in the order of the sweep's controllers.
const COLOURS: [RGBColor; 4] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
];

/// Where a value too small for the log axis (an overshoot of 0) is drawn,
/// as a fraction of the axis's top.
const LOG_FLOOR_FRACTION: f64 = 1e-4;

/// Writes the plot of `points` (any order) to `path`.
pub fn plot_sweep(points: &[PointMetrics], path: &Path) -> Result<(), PlotError> {
    let svg = sweep_svg(points)?;
    crate::files::write_new(path, svg.as_bytes()).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

type Measure = (&'static str, &'static str, fn(&PointMetrics) -> Option<f64>);

/// [`plot_sweep`] into a string.
pub fn sweep_svg(points: &[PointMetrics]) -> Result<String, PlotError> {
    if points.is_empty() {
        return Err(PlotError::NoData("the sweep has no points"));
    }
    let mut controllers: Vec<&str> = Vec::new();
    for p in points {
        if !controllers.contains(&p.controller.as_str()) {
            controllers.push(&p.controller);
        }
    }
    let x_max = points.iter().map(|p| p.delay_ms).fold(0.0_f64, f64::max);
    let x_range = (0.0, if x_max > 0.0 { x_max * 1.05 } else { 1.0 });
    let measures: [Measure; 4] = [
        ("(a) RMS error over the run", "RMS |e| (deg)", |p| {
            p.rms_error_deg
        }),
        (
            "(b) max steady error (last second before each step)",
            "max |e| (deg)",
            |p| p.max_steady_error_deg,
        ),
        ("(c) overshoot beyond the target", "overshoot (deg)", |p| {
            p.overshoot_deg
        }),
        (
            "(d) settling time to ±5 % of the step",
            "settling (s)",
            |p| p.settling_time_s,
        ),
    ];

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1200, 900)).into_drawing_area();
        root.fill(&WHITE)?;
        let (title, body) = root.split_vertically(40);
        title.draw(&Text::new(
            "Delay sweep: filled circles stable, crosses not stable; \
             values below an axis are drawn on it",
            (20, 10),
            ("sans-serif", 22).into_font(),
        ))?;
        let panels = body.split_evenly((2, 2));
        for (area, m) in panels.iter().zip(measures.iter()) {
            panel(area, m, points, &controllers, x_range)?;
        }
        root.present()?;
    }
    Ok(svg)
}

fn panel(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    (title, y_label, value): &Measure,
    points: &[PointMetrics],
    controllers: &[&str],
    (x0, x1): (f64, f64),
) -> Result<(), PlotError> {
    let values: Vec<f64> = points
        .iter()
        .filter_map(value)
        .filter(|v| v.is_finite() && *v > 0.0)
        .collect();
    let top = values.iter().copied().fold(f64::NEG_INFINITY, f64::max);
    let bottom = values.iter().copied().fold(f64::INFINITY, f64::min);
    // Whole decades, exact (parsed, not powf), one label each; the range
    // reaches a little beyond them, because plotters leaves out the label
    // of a decade that sits exactly on the range's end.
    let decade = |k: f64| -> f64 { format!("1e{}", k as i32).parse().unwrap_or(1.0) };
    let (hi_exp, lo_exp) = if top.is_finite() {
        let hi = top.log10().ceil();
        let lo = bottom.log10().floor().max(hi + LOG_FLOOR_FRACTION.log10());
        (hi.max(lo + 1.0), lo)
    } else {
        (0.0, -3.0)
    };
    let (y_hi, y_lo) = (decade(hi_exp) * 1.25, decade(lo_exp) * 0.8);
    let y_labels = (hi_exp - lo_exp).round() as usize + 1;
    let clamp = |v: f64| v.max(y_lo).min(y_hi);

    let mut chart = ChartBuilder::on(area)
        .caption(*title, ("sans-serif", 19))
        .margin(10)
        .margin_right(25)
        .x_label_area_size(38)
        .y_label_area_size(70)
        .build_cartesian_2d(x0..x1, (y_lo..y_hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("vision delay (ms)")
        .y_desc(*y_label)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .y_labels(y_labels)
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(&|y| format!("{}", (*y as f32)))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;

    for (i, name) in controllers.iter().enumerate() {
        let colour = COLOURS[i % COLOURS.len()];
        let mut pts: Vec<(f64, Option<f64>, bool)> = points
            .iter()
            .filter(|p| p.controller == *name)
            .map(|p| (p.delay_ms, value(p).filter(|v| v.is_finite()), p.stable))
            .collect();
        pts.sort_by(|a, b| a.0.total_cmp(&b.0));
        let line: Vec<(f64, f64)> = pts
            .iter()
            .filter_map(|&(d, v, _)| v.map(|v| (d, clamp(v))))
            .collect();
        let style = ShapeStyle::from(colour).stroke_width(2);
        chart
            .draw_series(LineSeries::new(line, style))?
            .label(*name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        chart.draw_series(
            pts.iter()
                .filter(|p| p.2)
                .filter_map(|&(d, v, _)| v.map(|v| Circle::new((d, clamp(v)), 5, colour.filled()))),
        )?;
        chart.draw_series(pts.iter().filter(|p| !p.2).filter_map(|&(d, v, _)| {
            v.map(|v| Cross::new((d, clamp(v)), 7, colour.stroke_width(3)))
        }))?;
    }
    chart
        .configure_series_labels()
        .label_font(("sans-serif", 14))
        .position(SeriesLabelPosition::UpperLeft)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .draw()?;
    Ok(())
}
