//! `sweep.svg`: the error measures against the delay, one line per
//! controller, with the points that are not stable marked.
//!
//! SVG through plotters' own text layout, like `crate::plot`: no system
//! fonts, so it renders on any machine. The y axes are logarithmic: a
//! stable point's steady error is a thousandth of an unstable one's, and
//! both must be readable on one plot.

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::coord::Shift;
use plotters::prelude::*;

use super::results::{CostPoint, JitterController};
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
    crate::plot::draw_legend(&mut chart, 14, SeriesLabelPosition::UpperLeft)?;
    Ok(())
}

/// A theory curve of `jitter.svg`: its legend, colour and points.
type TheoryCurve = (&'static str, RGBColor, Vec<(f64, f64)>);

/// Points of each theory curve across the latency axis.
const THEORY_SAMPLES: usize = 200;

/// Writes `jitter.svg`: per controller, the jitter margin J against the
/// latency L, measured (i.i.d. and worst case) and predicted (constant
/// delay, the 3/2 theorem, small gain), to `path`.
pub fn plot_jitter(controllers: &[JitterController], path: &Path) -> Result<(), PlotError> {
    let svg = jitter_svg(controllers)?;
    crate::files::write_new(path, svg.as_bytes()).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// [`plot_jitter`] into a string.
pub fn jitter_svg(controllers: &[JitterController]) -> Result<String, PlotError> {
    if controllers.iter().all(|c| c.points.is_empty()) {
        return Err(PlotError::NoData("the jitter study has no points"));
    }
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (600 * controllers.len() as u32, 560))
            .into_drawing_area();
        root.fill(&WHITE)?;
        let (title, body) = root.split_vertically(40);
        title.draw(&Text::new(
            "Jitter margin on top of a constant latency: measured (markers), \
             linear theory (lines); a triangle is stable up to the search's cap",
            (20, 10),
            ("sans-serif", 18).into_font(),
        ))?;
        let panels = body.split_evenly((1, controllers.len()));
        for (area, c) in panels.iter().zip(controllers) {
            jitter_panel(area, c)?;
        }
        root.present()?;
    }
    Ok(svg)
}

fn jitter_panel(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    c: &JitterController,
) -> Result<(), PlotError> {
    use hand_stack::delay_margins::{
        constant_delay_margin_s, small_gain_jitter_bound_s, worst_case_jitter_bound_s,
    };
    let k = c.loop_gain_per_s;
    let margin_ms = constant_delay_margin_s(k) * 1e3;
    let x_max = c
        .points
        .iter()
        .map(|p| p.latency_ms)
        .fold(margin_ms, f64::max)
        * 1.05;
    // The i.i.d. cap is far above the rest: the axis stops a little above
    // the constant margin, and capped points sit on its top.
    let y_max = margin_ms * 1.3;
    let top = |v: f64| v.min(y_max);
    let mut chart = latency_chart(
        area,
        &format!("{} (K = {k:.3} 1/s)", c.controller),
        "constant latency L (ms)",
        x_max,
        ("jitter J (ms): delays in [L, L + J]", y_max, &|y| {
            format!("{y:.0}")
        }),
    )?;
    let curve = |f: &dyn Fn(f64) -> f64| -> Vec<(f64, f64)> {
        (0..=THEORY_SAMPLES)
            .map(|i| margin_ms * i as f64 / THEORY_SAMPLES as f64)
            .map(|l| (l, top(f(l * 1e-3) * 1e3)))
            .collect()
    };
    let theory: [TheoryCurve; 3] = [
        (
            "constant delay: π/(2K) − L",
            RGBColor(120, 120, 120),
            curve(&|l| (constant_delay_margin_s(k) - l).max(0.0)),
        ),
        (
            "3/2 theorem: 3/(2K) − L",
            COLOURS[2],
            curve(&|l| worst_case_jitter_bound_s(k, l)),
        ),
        (
            "small gain (Kao–Lincoln)",
            COLOURS[3],
            curve(&|l| small_gain_jitter_bound_s(k, l)),
        ),
    ];
    for (name, colour, line) in theory {
        let style = ShapeStyle::from(colour).stroke_width(2);
        chart
            .draw_series(LineSeries::new(line, style))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    let iid = COLOURS[0];
    chart
        .draw_series(c.points.iter().map(|p| {
            let at = (p.latency_ms, top(p.iid_uniform_jitter_ms));
            if p.iid_capped {
                TriangleMarker::new(at, 7, iid.filled()).into_dyn()
            } else {
                Circle::new(at, 5, iid.filled()).into_dyn()
            }
        }))?
        .label("measured: i.i.d. uniform (smallest of the seeds)")
        .legend(move |(x, y)| Circle::new((x + 12, y), 5, iid.filled()));
    let worst = COLOURS[1];
    chart
        .draw_series(c.points.iter().filter_map(|p| {
            p.worst_case_jitter_ms
                .map(|j| Cross::new((p.latency_ms, top(j)), 7, worst.stroke_width(3)))
        }))?
        .label("measured: adversary (smallest unstable)")
        .legend(move |(x, y)| Cross::new((x + 12, y), 7, worst.stroke_width(3)));
    let linear = COLOURS[1];
    chart
        .draw_series(c.points.iter().filter_map(|p| {
            p.linear_adversary_jitter_ms
                .map(|j| Circle::new((p.latency_ms, top(j)), 6, linear.stroke_width(1)))
        }))?
        .label("linear loop K/s, the same adversary")
        .legend(move |(x, y)| Circle::new((x + 12, y), 6, linear.stroke_width(1)));
    crate::plot::draw_legend(&mut chart, 13, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

/// Writes `cost.svg`: per controller, the mean squared error after the
/// step against the latency, one colour per jitter: measured (markers)
/// and the linear loop with the same camera (lines).
pub fn plot_cost(points: &[CostPoint], path: &Path) -> Result<(), PlotError> {
    let svg = cost_svg(points)?;
    crate::files::write_new(path, svg.as_bytes()).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// The distinct values of `key` over `points`, in their first order.
fn distinct<'a, T: PartialEq>(
    points: impl IntoIterator<Item = &'a CostPoint>,
    key: impl Fn(&'a CostPoint) -> T,
) -> Vec<T> {
    let mut seen = Vec::new();
    for p in points {
        let k = key(p);
        if !seen.contains(&k) {
            seen.push(k);
        }
    }
    seen
}

/// [`plot_cost`] into a string.
pub fn cost_svg(points: &[CostPoint]) -> Result<String, PlotError> {
    if points.is_empty() {
        return Err(PlotError::NoData("the cost study has no points"));
    }
    let controllers = distinct(points, |p| p.controller.as_str());
    let frame_rate = points[0].frame_rate_hz;
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (600 * controllers.len() as u32, 480))
            .into_drawing_area();
        root.fill(&WHITE)?;
        let (title, body) = root.split_vertically(40);
        title.draw(&Text::new(
            format!(
                "Cost of delay and jitter, {frame_rate:.0} Hz camera: mean squared error after \
                 the step, measured (markers) and linear loop (lines); crosses not stable"
            ),
            (20, 10),
            ("sans-serif", 16).into_font(),
        ))?;
        let panels = body.split_evenly((1, controllers.len()));
        for (area, c) in panels.iter().zip(&controllers) {
            let mine: Vec<&CostPoint> = points.iter().filter(|p| p.controller == *c).collect();
            cost_panel(area, c, &mine)?;
        }
        root.present()?;
    }
    Ok(svg)
}

fn cost_panel(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    controller: &str,
    points: &[&CostPoint],
) -> Result<(), PlotError> {
    let values = points
        .iter()
        .flat_map(|p| [p.measured_mse_deg2, p.linear_mse_deg2])
        .flatten()
        .filter(|v| v.is_finite());
    let y_max = values.fold(0.0_f64, f64::max).max(1e-6) * 1.15;
    let x_max = points
        .iter()
        .map(|p| p.latency_ms)
        .fold(0.0_f64, f64::max)
        .max(1.0)
        * 1.05;
    let mut chart = latency_chart(
        area,
        controller,
        "latency L (ms)",
        x_max,
        ("mean squared error (deg²)", y_max, &|y| format!("{y:.3}")),
    )?;
    for (i, jitter) in distinct(points.iter().copied(), |p| p.jitter_ms)
        .into_iter()
        .enumerate()
    {
        let colour = COLOURS[i % COLOURS.len()];
        let mut at: Vec<&CostPoint> = points
            .iter()
            .copied()
            .filter(|p| p.jitter_ms == jitter)
            .collect();
        at.sort_by(|a, b| a.latency_ms.total_cmp(&b.latency_ms));
        let style = ShapeStyle::from(colour).stroke_width(2);
        chart
            .draw_series(LineSeries::new(
                at.iter()
                    .filter_map(|p| p.linear_mse_deg2.map(|v| (p.latency_ms, v.min(y_max)))),
                style,
            ))?
            .label(format!("J = {jitter:.0} ms"))
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        chart.draw_series(at.iter().filter_map(|p| {
            let v = p.measured_mse_deg2?.min(y_max);
            Some(if p.stable {
                Circle::new((p.latency_ms, v), 5, colour.filled()).into_dyn()
            } else {
                Cross::new((p.latency_ms, v), 6, colour.stroke_width(3)).into_dyn()
            })
        }))?;
    }
    crate::plot::draw_legend(&mut chart, 13, SeriesLabelPosition::UpperLeft)?;
    Ok(())
}

/// A y axis: its description, its top, and how its labels read.
type YAxis<'f> = (&'f str, f64, &'f dyn Fn(&f64) -> String);

/// A linear chart over latency (0..`x_max`, ms) in `area`, its mesh drawn:
/// the frame of the jitter and cost panels. `y`: the axis's description,
/// top and label format.
fn latency_chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    caption: &str,
    x_desc: &str,
    x_max: f64,
    y: YAxis<'_>,
) -> Result<ChartContext<'a, SVGBackend<'b>, Cartesian2d<RangedCoordf64, RangedCoordf64>>, PlotError>
{
    let (y_desc, y_max, y_format) = y;
    let mut chart = ChartBuilder::on(area)
        .caption(caption, ("sans-serif", 19))
        .margin(10)
        .margin_right(25)
        .x_label_area_size(38)
        .y_label_area_size(70)
        .build_cartesian_2d(0.0..x_max, 0.0..y_max)?;
    chart
        .configure_mesh()
        .x_desc(x_desc)
        .y_desc(y_desc)
        .label_style(("sans-serif", 14))
        .axis_desc_style(("sans-serif", 15))
        .x_label_formatter(&|x| format!("{x:.0}"))
        .y_label_formatter(y_format)
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    Ok(chart)
}
