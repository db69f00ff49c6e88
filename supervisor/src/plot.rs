//! SVG plots of a run: the paper's Fig. 3, and HdrHistogram-style
//! percentile distributions of latencies.
//!
//! SVG through plotters' SVG backend with its built-in text layout: no
//! system fonts and no system libraries, so reports render on any machine
//! (CI included); the viewer's browser draws the text.
//!
//! A dashed line is drawn as one solid polyline in a colour reserved for
//! dashing, and that colour's strokes then get an SVG `stroke-dasharray`.
//! plotters' own `DashedLineSeries` would emit one element per dash —
//! hundreds of elements per line, and a file whose structure depends on the
//! data.

use std::path::Path;

use hdrhistogram::Histogram;
use plotters::coord::Shift;
use plotters::prelude::*;

use crate::histogram::HGRM_TICKS_PER_HALF_DISTANCE;
use crate::report::TimeseriesRow;

/// Why a plot could not be made.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// plotters refused to draw (it reports its own reason).
    #[error("cannot draw the plot: {0}")]
    Draw(String),
    /// The file could not be written.
    #[error("{source}")]
    Write {
        /// Where the plot was to go.
        path: std::path::PathBuf,
        /// What the operating system said.
        source: std::io::Error,
    },
    /// Nothing to plot.
    #[error("nothing to plot: {0}")]
    NoData(&'static str),
}

impl<E: std::error::Error + Send + Sync> From<DrawingAreaErrorKind<E>> for PlotError {
    fn from(e: DrawingAreaErrorKind<E>) -> Self {
        PlotError::Draw(e.to_string())
    }
}

/// Colour of the measured/actual series.
const ACTUAL: RGBColor = RGBColor(31, 119, 180);
/// Reserved for dashed lines: nothing else may use it (see the module doc).
const DASHED: RGBColor = RGBColor(214, 39, 40);
/// The dash pattern given to [`DASHED`] strokes, px.
const DASH_PATTERN: &str = "7 4";
/// Line colours of the percentile plot (none equal to [`DASHED`]).
const SERIES: [RGBColor; 8] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(23, 190, 207),
];

/// Points kept per series: two per pixel column of the plot area is all a
/// screen can show.
const MAX_BUCKETS: usize = 1000;

/// Draws `chart`'s legend as every plot of the supervisor does: labels of
/// `font_px` in a nearly opaque white box with a grey border, at
/// `position`.
pub(crate) fn draw_legend<'a, DB: DrawingBackend + 'a, CT: plotters::coord::CoordTranslate>(
    chart: &mut ChartContext<'a, DB, CT>,
    font_px: u32,
    position: SeriesLabelPosition,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    chart
        .configure_series_labels()
        .label_font(("sans-serif", font_px))
        .position(position)
        .background_style(WHITE.mix(0.85))
        .border_style(RGBColor(160, 160, 160))
        .draw()
}

/// Fig. 3 of the paper from a run's rows: (a) θ_o and θ_o^d, (b) θ₁₁ − θ₁₁^d,
/// (c) θ₂₁ − θ₂₁^d, all in degrees over time, written as SVG at `path`.
pub fn plot_fig3(rows: &[TimeseriesRow], path: &Path) -> Result<(), PlotError> {
    write_svg(path, &fig3_svg(rows)?)
}

/// [`plot_fig3`] into a string.
pub fn fig3_svg(rows: &[TimeseriesRow]) -> Result<String, PlotError> {
    if rows.is_empty() {
        return Err(PlotError::NoData("the run has no rows"));
    }
    let t0 = rows.first().map_or(0.0, |r| r.t_s);
    let t1 = rows.last().map_or(1.0, |r| r.t_s).max(t0 + 1e-3);
    let series = |f: &dyn Fn(&TimeseriesRow) -> f64| -> Vec<(f64, f64)> {
        decimate(
            &rows
                .iter()
                .map(|r| (r.t_s, f(r).to_degrees()))
                .collect::<Vec<_>>(),
            MAX_BUCKETS,
        )
    };
    let theta_o = series(&|r| r.theta_o);
    let theta_o_d = series(&|r| r.theta_o_desired);
    let e11 = series(&|r| r.theta_11 - r.theta_11_desired);
    let e21 = series(&|r| r.theta_21 - r.theta_21_desired);

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 1150)).into_drawing_area();
        root.fill(&WHITE)?;
        let panels = root.split_evenly((3, 1));
        panel(
            &panels[0],
            "(a) object orientation θ_o and its desired value θ_o^d",
            "θ_o (deg)",
            (t0, t1),
            &[("θ_o", &theta_o, ACTUAL), ("θ_o^d", &theta_o_d, DASHED)],
        )?;
        panel(
            &panels[1],
            "(b) index MP joint error θ11 − θ11^d",
            "θ11 − θ11^d (deg)",
            (t0, t1),
            &[("θ11 − θ11^d", &e11, ACTUAL)],
        )?;
        panel(
            &panels[2],
            "(c) thumb MP joint error θ21 − θ21^d",
            "θ21 − θ21^d (deg)",
            (t0, t1),
            &[("θ21 − θ21^d", &e21, ACTUAL)],
        )?;
        root.present()?;
    }
    Ok(dash(svg))
}

type Series<'a> = (&'a str, &'a [(f64, f64)], RGBColor);

/// One panel of Fig. 3: a time axis in s, a y axis in degrees, a legend.
fn panel(
    area: &DrawingArea<SVGBackend<'_>, Shift>,
    title: &str,
    y_label: &str,
    (t0, t1): (f64, f64),
    lines: &[Series<'_>],
) -> Result<(), PlotError> {
    let (y0, y1) = padded_range(lines.iter().flat_map(|(_, pts, _)| pts.iter().map(|p| p.1)));
    let mut chart = ChartBuilder::on(area)
        .caption(title, ("sans-serif", 24))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(70)
        .build_cartesian_2d(t0..t1, y0..y1)?;
    chart
        .configure_mesh()
        .x_desc("time (s)")
        .y_desc(y_label)
        .label_style(("sans-serif", 15))
        .axis_desc_style(("sans-serif", 17))
        .light_line_style(RGBColor(235, 235, 235))
        .draw()?;
    for &(name, pts, color) in lines {
        let style = ShapeStyle::from(color).stroke_width(2);
        chart
            .draw_series(LineSeries::new(pts.iter().copied(), style))?
            .label(name)
            .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
    }
    draw_legend(&mut chart, 16, SeriesLabelPosition::UpperRight)?;
    Ok(())
}

/// HdrHistogram's percentile-distribution plot: latency (µs, log scale)
/// against percentile, the x axis being log₁₀(1/(1 − p)) so the tail gets
/// the room (0 %, 90 %, 99 %, 99.9 %, ...). One line per histogram of ns.
pub fn plot_percentiles(
    histograms: &[(&str, &Histogram<u64>)],
    path: &Path,
    title: &str,
) -> Result<(), PlotError> {
    write_svg(path, &percentiles_svg(histograms, title)?)
}

/// The points of one histogram's percentile line: (log₁₀(1/(1 − p)), µs).
/// The final p = 1 row has no finite x and is left out, as HdrHistogram's
/// plotter does.
pub fn percentile_points(hist: &Histogram<u64>) -> Vec<(f64, f64)> {
    hist.iter_quantiles(HGRM_TICKS_PER_HALF_DISTANCE)
        .filter(|v| v.quantile_iterated_to() < 1.0)
        .map(|v| {
            let x = -(1.0 - v.quantile_iterated_to()).log10();
            // A log axis cannot show 0: a 0 ns latency sits at 1 ns.
            let us = v.value_iterated_to().max(1) as f64 / 1000.0;
            (x, us)
        })
        .collect()
}

/// [`plot_percentiles`] into a string.
pub fn percentiles_svg(
    histograms: &[(&str, &Histogram<u64>)],
    title: &str,
) -> Result<String, PlotError> {
    let lines: Vec<(&str, Vec<(f64, f64)>)> = histograms
        .iter()
        .map(|(name, h)| (*name, percentile_points(h)))
        .collect();
    if lines.iter().all(|(_, pts)| pts.is_empty()) {
        return Err(PlotError::NoData("every histogram is empty"));
    }
    let x_max = lines
        .iter()
        .flat_map(|(_, pts)| pts.iter().map(|p| p.0))
        .fold(5.0_f64, f64::max)
        .ceil();
    let (mut y_lo, mut y_hi) = (f64::INFINITY, 0.0_f64);
    for (_, pts) in &lines {
        for &(_, y) in pts {
            y_lo = y_lo.min(y);
            y_hi = y_hi.max(y);
        }
    }
    // Whole decades: plotters' log axis only labels from the first power
    // of ten inside the range, so a range that starts at one is labelled
    // from its bottom; 1-2-…-9 ticks when there are only a few decades.
    let y_lo = 10f64.powf(y_lo.log10().floor());
    let y_hi = 10f64.powf(y_hi.log10().ceil()).max(y_lo * 10.0);
    let decades = (y_hi / y_lo).log10().round() as usize;
    let y_labels = if decades <= 2 {
        10 * decades
    } else {
        decades + 1
    };

    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 600)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(title, ("sans-serif", 26))
            .margin(15)
            .margin_right(45)
            .x_label_area_size(45)
            .y_label_area_size(80)
            .build_cartesian_2d(0.0..x_max, (y_lo..y_hi).log_scale())?;
        chart
            .configure_mesh()
            // One tick per decade of 1/(1 − p): plotters' f64 key points
            // for 0..n with n + 1 labels are the integers.
            .x_labels(x_max as usize + 1)
            .y_labels(y_labels)
            .x_desc("percentile")
            .y_desc("latency (µs)")
            .label_style(("sans-serif", 15))
            .axis_desc_style(("sans-serif", 17))
            .x_label_formatter(&|x| percentile_label(*x))
            .y_label_formatter(&|y| three_digits(*y))
            .light_line_style(RGBColor(235, 235, 235))
            .draw()?;
        for (i, (name, pts)) in lines.iter().enumerate() {
            let style = ShapeStyle::from(SERIES[i % SERIES.len()]).stroke_width(2);
            chart
                .draw_series(LineSeries::new(pts.iter().copied(), style))?
                .label(*name)
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 24, y)], style));
        }
        draw_legend(&mut chart, 16, SeriesLabelPosition::UpperLeft)?;
        root.present()?;
    }
    Ok(svg)
}

/// The label of x = log₁₀(1/(1 − p)): 0 → "0%", 1 → "90%", 3 → "99.9%".
pub fn percentile_label(x: f64) -> String {
    let n = x.round();
    if (x - n).abs() > 1e-9 || n < 0.0 {
        // Only decades are labelled; anything else as a plain percentile.
        return format!("{:.4}%", 100.0 * (1.0 - 10f64.powf(-x)));
    }
    match n as u32 {
        0 => "0%".to_string(),
        1 => "90%".to_string(),
        2 => "99%".to_string(),
        k => format!("99.{}%", "9".repeat(k as usize - 2)),
    }
}

/// A tick value with three significant digits (log-axis ticks are often
/// not round).
fn three_digits(y: f64) -> String {
    if !(y.is_finite() && y > 0.0) {
        return format!("{y}");
    }
    let decimals = (2 - y.log10().floor() as i32).max(0) as usize;
    let text = format!("{y:.decimals$}");
    if text.contains('.') {
        text.trim_end_matches('0').trim_end_matches('.').to_string()
    } else {
        text
    }
}

/// Min–max decimation: the points split into at most `buckets` runs of
/// consecutive points, each replaced by its lowest and highest point in time
/// order. A 21 000-sample run stays a 2 000-point line whose envelope (every
/// spike, every step edge) is the original's. Non-finite points are left
/// out.
pub fn decimate(points: &[(f64, f64)], buckets: usize) -> Vec<(f64, f64)> {
    let finite: Vec<(f64, f64)> = points
        .iter()
        .copied()
        .filter(|p| p.0.is_finite() && p.1.is_finite())
        .collect();
    if buckets == 0 || finite.len() <= 2 * buckets {
        return finite;
    }
    let per = finite.len().div_ceil(buckets);
    let mut out = Vec::with_capacity(2 * buckets + 1);
    for chunk in finite.chunks(per) {
        let (mut lo, mut hi) = (0, 0);
        for (i, p) in chunk.iter().enumerate() {
            if p.1 < chunk[lo].1 {
                lo = i;
            }
            if p.1 > chunk[hi].1 {
                hi = i;
            }
        }
        let (a, b) = if lo <= hi { (lo, hi) } else { (hi, lo) };
        out.push(chunk[a]);
        if b != a {
            out.push(chunk[b]);
        }
    }
    // Keep the last point exactly, so the line ends where the run ends.
    if out.last() != finite.last() {
        out.push(finite[finite.len() - 1]);
    }
    out
}

/// A y range around the finite values with 8 % margins; ±1 around a flat
/// line; [−1, 1] with no value at all.
fn padded_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| {
            (lo.min(v), hi.max(v))
        });
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = hi - lo;
    if span < 1e-12 {
        return (lo - 1.0, hi + 1.0);
    }
    (lo - 0.08 * span, hi + 0.08 * span)
}

/// Gives every stroke in the reserved [`DASHED`] colour a dash pattern.
fn dash(svg: String) -> String {
    let stroke = format!(
        "stroke=\"#{:02X}{:02X}{:02X}\"",
        DASHED.0, DASHED.1, DASHED.2
    );
    svg.replace(
        &stroke,
        &format!("{stroke} stroke-dasharray=\"{DASH_PATTERN}\""),
    )
}

fn write_svg(path: &Path, svg: &str) -> Result<(), PlotError> {
    crate::files::write_new(path, svg.as_bytes()).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::histogram::new_latency_histogram;
    use control_laws::Trajectory;

    fn rows() -> Vec<TimeseriesRow> {
        let tr = Trajectory::default();
        (0..=21_000)
            .map(|k| {
                let t = k as f64 / 1000.0;
                let d = tr.desired(t);
                TimeseriesRow {
                    t_s: t,
                    theta_o: d * (1.0 - (-t / 0.5).exp()),
                    theta_o_desired: d,
                    theta_11: -40.0_f64.to_radians() + 0.3_f64.to_radians() + 0.05 * d,
                    theta_11_desired: -40.0_f64.to_radians(),
                    theta_21: -40.0_f64.to_radians() - 0.2_f64.to_radians() + 0.02 * d,
                    theta_21_desired: -40.0_f64.to_radians(),
                    ..TimeseriesRow::default()
                }
            })
            .collect()
    }

    /// Every polyline that is a data line or a legend sample: plotters
    /// also draws the axes and their ticks as black polylines.
    fn polylines(svg: &str) -> Vec<&str> {
        svg.match_indices("<polyline")
            .map(|(i, _)| &svg[i..i + svg[i..].find("/>").unwrap()])
            .filter(|tag| !tag.contains("stroke=\"#000000\""))
            .collect()
    }

    /// The text of every `<text>` element.
    fn texts(svg: &str) -> Vec<&str> {
        svg.split("<text")
            .skip(1)
            .map(|t| t[t.find('>').unwrap() + 1..t.find("</text>").unwrap()].trim())
            .collect()
    }

    fn temp(name: &str) -> std::path::PathBuf {
        std::env::temp_dir().join(format!("supervisor-plot-{}-{name}", std::process::id()))
    }

    #[test]
    fn fig3_renders_three_panels() {
        let path = temp("fig3.svg");
        plot_fig3(&rows(), &path).unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert!(svg.starts_with("<svg") || svg.contains("<svg "), "not SVG");
        assert!(svg.trim_end().ends_with("</svg>"));
        for title in [
            "(a) object orientation",
            "(b) index MP joint error",
            "(c) thumb MP joint error",
        ] {
            assert!(svg.contains(title), "{title} missing");
        }
        let t = texts(&svg);
        assert_eq!(t.iter().filter(|s| **s == "time (s)").count(), 3);
        for label in [
            "θ_o (deg)",
            "θ11 − θ11^d (deg)",
            "θ21 − θ21^d (deg)",
            "θ_o",
            "θ_o^d",
            "θ11 − θ11^d",
        ] {
            assert!(t.contains(&label), "{label} missing from {t:?}");
        }
        // Four data lines (θ_o, θ_o^d, two joint errors) and their four
        // legend samples; nothing else is a polyline.
        let lines = polylines(&svg);
        assert_eq!(lines.len(), 8, "{} polylines", lines.len());
        let long: Vec<_> = lines
            .iter()
            .filter(|l| l.matches(',').count() > 100)
            .collect();
        assert_eq!(long.len(), 4);
        // θ_o^d and its legend sample are dashed, nothing else is.
        assert_eq!(
            lines
                .iter()
                .filter(|l| l.contains("stroke-dasharray"))
                .count(),
            2
        );
        // Decimated: no line has more than 2 points per bucket (+ the end).
        assert!(long
            .iter()
            .all(|l| l.matches(',').count() <= 2 * MAX_BUCKETS + 1));
        assert!(fig3_svg(&[]).is_err());
    }

    #[test]
    fn percentile_plot_has_one_line_per_histogram() {
        let mut a = new_latency_histogram();
        let mut b = new_latency_histogram();
        for v in 1..=100_000u64 {
            a.record(50_000 + v % 1000).unwrap();
            b.record(v * 10).unwrap();
        }
        a.record(3_000_000).unwrap();
        let path = temp("pct.svg");
        plot_percentiles(
            &[("plant wake-up", &a), ("controller wake-up", &b)],
            &path,
            "Wake-up latency",
        )
        .unwrap();
        let svg = std::fs::read_to_string(&path).unwrap();
        std::fs::remove_file(&path).unwrap();
        assert!(svg.contains("<svg") && svg.contains("Wake-up latency"));
        assert!(svg.contains("plant wake-up") && svg.contains("controller wake-up"));
        let t = texts(&svg);
        assert!(
            t.contains(&"latency (µs)") && t.contains(&"percentile"),
            "{t:?}"
        );
        for label in ["0%", "90%", "99%", "99.9%", "99.99%", "99.999%"] {
            assert!(t.contains(&label), "{label} missing from {t:?}");
        }
        assert_eq!(polylines(&svg).len(), 4); // 2 lines + 2 legend samples
        assert!(percentiles_svg(&[("empty", &new_latency_histogram())], "x").is_err());
    }

    #[test]
    fn percentile_points_and_labels() {
        let mut h = new_latency_histogram();
        for v in 1..=10_000u64 {
            h.record(v * 1000).unwrap();
        }
        let pts = percentile_points(&h);
        assert_eq!(pts[0], (0.0, 1.0));
        assert!(pts.windows(2).all(|w| w[0].0 < w[1].0 && w[0].1 <= w[1].1));
        // p = 0.5 is at x = log10(2), value ~5000 µs.
        let half = pts
            .iter()
            .find(|p| (p.0 - 2f64.log10()).abs() < 1e-12)
            .unwrap();
        assert!((half.1 - 5000.0).abs() <= 5.0, "{half:?}");
        assert_eq!(percentile_label(0.0), "0%");
        assert_eq!(percentile_label(1.0), "90%");
        assert_eq!(percentile_label(2.0), "99%");
        assert_eq!(percentile_label(5.0), "99.999%");
        assert_eq!(percentile_label(std::f64::consts::LOG10_2), "50.0000%");
        assert_eq!(three_digits(10.0), "10");
        assert_eq!(three_digits(100.0), "100");
        assert_eq!(three_digits(0.5), "0.5");
        assert_eq!(three_digits(52.345), "52.3");
        assert_eq!(three_digits(2000.0), "2000");
    }

    #[test]
    fn decimation_keeps_the_envelope() {
        let pts: Vec<(f64, f64)> = (0..10_000)
            .map(|i| (i as f64, if i == 4321 { 9.0 } else { (i % 7) as f64 }))
            .collect();
        let d = decimate(&pts, 100);
        assert!(d.len() <= 201);
        assert!(d.contains(&(4321.0, 9.0)), "spike lost");
        assert_eq!(d.first(), Some(&(0.0, 0.0)));
        assert_eq!(d.last(), pts.last());
        assert!(d.windows(2).all(|w| w[0].0 < w[1].0), "not in time order");
        let with_nan = [(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0)];
        assert_eq!(decimate(&with_nan, 100), vec![(0.0, 1.0), (2.0, 3.0)]);
    }
}
