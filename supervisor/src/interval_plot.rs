//! `histograms/latency_per_second.svg`: p50, p99 and max of each latency
//! histogram per second of the run, one panel per histogram, latency on a
//! log scale (a stall shows as a spike of the max above a flat p50).
//!
//! Drawn as the other plots (`crate::plot`): plotters' SVG backend with its
//! built-in text layout, no system fonts.

use std::path::Path;

use plotters::prelude::*;

use crate::interval::IntervalStats;
use crate::plot::PlotError;

/// Line colours of p50, p99 and max.
const LINES: [(&str, RGBColor); 3] = [
    ("p50", RGBColor(31, 119, 180)),
    ("p99", RGBColor(255, 127, 14)),
    ("max", RGBColor(44, 160, 44)),
];

/// Height of one panel, px.
const PANEL_HEIGHT: u32 = 260;

/// Draws `series` (name, its closed intervals) into `path`.
pub fn plot_per_second(
    series: &[(&str, &[IntervalStats])],
    path: &Path,
    title: &str,
) -> Result<(), PlotError> {
    let svg = per_second_svg(series, title)?;
    std::fs::write(path, svg).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// The three lines of one histogram, in µs against the second's middle.
pub fn per_second_lines(intervals: &[IntervalStats]) -> [Vec<(f64, f64)>; 3] {
    let point = |s: &IntervalStats, v: u64| (s.second as f64 + 0.5, v.max(1) as f64 / 1000.0);
    [
        intervals.iter().map(|s| point(s, s.p50_ns)).collect(),
        intervals.iter().map(|s| point(s, s.p99_ns)).collect(),
        intervals.iter().map(|s| point(s, s.max_ns)).collect(),
    ]
}

/// [`plot_per_second`] into a string.
pub fn per_second_svg(
    series: &[(&str, &[IntervalStats])],
    title: &str,
) -> Result<String, PlotError> {
    if series.iter().all(|(_, s)| s.is_empty()) {
        return Err(PlotError::NoData("no interval was recorded"));
    }
    let seconds = series
        .iter()
        .flat_map(|(_, s)| s.iter().map(|i| i.second + 1))
        .max()
        .unwrap_or(1) as f64;
    let height = 60 + PANEL_HEIGHT * series.len() as u32;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, height)).into_drawing_area();
        root.fill(&WHITE)?;
        let root = root.titled(title, ("sans-serif", 26))?;
        let panels = root.split_evenly((series.len(), 1));
        for ((name, intervals), area) in series.iter().zip(&panels) {
            panel(area, name, intervals, seconds)?;
        }
        root.present()?;
    }
    Ok(svg)
}

fn panel(
    area: &DrawingArea<SVGBackend<'_>, plotters::coord::Shift>,
    name: &str,
    intervals: &[IntervalStats],
    seconds: f64,
) -> Result<(), PlotError> {
    let lines = per_second_lines(intervals);
    let (lo, hi) = lines
        .iter()
        .flatten()
        .fold((f64::INFINITY, 0.0_f64), |(lo, hi), p| {
            (lo.min(p.1), hi.max(p.1))
        });
    let lo = 10f64.powf(lo.log10().floor());
    let hi = 10f64.powf(hi.log10().ceil()).max(lo * 10.0);
    let mut chart = ChartBuilder::on(area)
        .caption(name, ("sans-serif", 18))
        .margin(8)
        .margin_right(30)
        .x_label_area_size(32)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..seconds, (lo..hi).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("second of the run")
        .y_desc("latency (µs)")
        .label_style(("sans-serif", 13))
        .axis_desc_style(("sans-serif", 14))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for ((label, color), pts) in LINES.iter().zip(&lines) {
        let style = ShapeStyle::from(*color).stroke_width(2);
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), style))?
            .label(*label)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    crate::plot::draw_legend(&mut chart, 13, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn second(s: u64, p50: u64, p99: u64, max: u64) -> IntervalStats {
        IntervalStats {
            second: s,
            count: 1000,
            p50_ns: p50,
            p99_ns: p99,
            max_ns: max,
        }
    }

    #[test]
    fn one_panel_per_histogram_with_its_three_lines() {
        let a = [
            second(0, 40_000, 90_000, 200_000),
            second(1, 41_000, 95_000, 3_000_000),
        ];
        let b = [second(0, 5_000, 7_000, 9_000)];
        let lines = per_second_lines(&a);
        assert_eq!(lines[2], vec![(0.5, 200.0), (1.5, 3000.0)]);
        assert_eq!(lines[0][1], (1.5, 41.0));
        let svg = per_second_svg(&[("sensor_to_actuator", &a), ("estimate_age", &b)], "t").unwrap();
        assert!(svg.contains("sensor_to_actuator") && svg.contains("estimate_age"));
        assert_eq!(
            svg.lines().filter(|l| l.trim() == "p99").count(),
            2,
            "one legend entry per panel"
        );
        assert!(per_second_svg(&[("x", &[])], "t").is_err());
    }
}
