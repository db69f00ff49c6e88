//! `faults.svg`: every case's largest move of θ_o during its fault, as a
//! fraction of the case's limit, beside the undisturbed run's move over
//! the same window; a case that failed in red.
//!
//! SVG through plotters' own text layout, like `crate::plot`: no system
//! fonts, so it renders on any machine.

use std::path::Path;

use plotters::prelude::*;

use super::judge::CaseResult;
use crate::plot::PlotError;

const PASSED: RGBColor = RGBColor(31, 119, 180);
const FAILED: RGBColor = RGBColor(214, 39, 40);
const UNDISTURBED: RGBColor = RGBColor(170, 170, 170);

/// Writes the plot of `results` to `path`.
pub fn plot_campaign(results: &[CaseResult], path: &Path) -> Result<(), PlotError> {
    let svg = campaign_svg(results)?;
    crate::files::write_new(path, svg.as_bytes()).map_err(|source| PlotError::Write {
        path: path.to_path_buf(),
        source,
    })
}

/// [`plot_campaign`] into a string.
pub fn campaign_svg(results: &[CaseResult]) -> Result<String, PlotError> {
    let judged: Vec<(&CaseResult, f64, f64)> = results
        .iter()
        .filter_map(|r| {
            let limit = r.move_limit_deg?;
            let moved = r.max_move_during_fault_deg?;
            Some((
                r,
                moved / limit,
                r.undisturbed_move_deg.unwrap_or(0.0) / limit,
            ))
        })
        .collect();
    if judged.is_empty() {
        return Err(PlotError::NoData("no case has a fault with a limit"));
    }
    let n = judged.len();
    let x_max = judged
        .iter()
        .map(|(_, m, u)| m.max(*u))
        .fold(1.2_f64, f64::max)
        * 1.05;
    let mut svg = String::new();
    {
        let height = 120 + 22 * n as u32;
        let root = SVGBackend::with_string(&mut svg, (1100, height)).into_drawing_area();
        root.fill(&WHITE)?;
        let mut chart = ChartBuilder::on(&root)
            .caption(
                "Largest move of θ_o during each fault / its limit (grey: the undisturbed run over the same window)",
                ("sans-serif", 18),
            )
            .margin(15)
            .x_label_area_size(40)
            .y_label_area_size(330)
            .build_cartesian_2d(0.0..x_max, 0.0..n as f64)?;
        chart
            .configure_mesh()
            .y_labels(0)
            .disable_y_mesh()
            .x_desc("move / limit (1 = the limit)")
            .draw()?;
        for (i, (r, moved, undisturbed)) in judged.iter().enumerate() {
            let y = (n - 1 - i) as f64;
            let colour = if r.passed() { PASSED } else { FAILED };
            chart.draw_series([
                Rectangle::new(
                    [(0.0, y + 0.55), (*undisturbed, y + 0.9)],
                    UNDISTURBED.filled(),
                ),
                Rectangle::new([(0.0, y + 0.1), (*moved, y + 0.55)], colour.filled()),
            ])?;
            chart.draw_series([Text::new(
                r.name.clone(),
                (-x_max * 0.01, y + 0.75),
                ("sans-serif", 13).into_font().color(&BLACK).pos(
                    plotters::style::text_anchor::Pos::new(
                        plotters::style::text_anchor::HPos::Right,
                        plotters::style::text_anchor::VPos::Center,
                    ),
                ),
            )])?;
        }
        chart.draw_series(LineSeries::new(
            [(1.0, 0.0), (1.0, n as f64)],
            BLACK.stroke_width(2),
        ))?;
        root.present()?;
    }
    Ok(svg)
}

#[cfg(test)]
mod tests {
    use super::super::cases::Load;
    use super::*;

    #[test]
    fn a_bar_per_case_with_a_limit_and_failures_in_red() {
        let case = |name: &str, moved: f64, passed: bool| CaseResult {
            name: name.into(),
            load: Load::None,
            exit_code: Some(0),
            grasp_kept: true,
            fault_window_s: Some([1.5, 2.0]),
            max_move_during_fault_deg: Some(moved),
            move_limit_deg: Some(0.3),
            undisturbed_move_deg: Some(0.7),
            segments: vec![],
            max_deviation_from_simulate_deg: None,
            held_samples: 0,
            longest_hold_ms: 0.0,
            watchdog_trips: 0,
            stale_estimate_episodes: 0,
            silences: 0,
            restarts: vec![],
            rows_lost: 0,
            realtime_granted: true,
            second_stack: None,
            failures: if passed { vec![] } else { vec!["moved".into()] },
        };
        let mut baseline = case("undisturbed", 0.0, true);
        baseline.move_limit_deg = None;
        let svg = campaign_svg(&[
            baseline,
            case("controller-stall-500ms-at-1.5s", 0.07, true),
            case("vision-camera-loss-500ms-at-1.5s", 0.46, false),
        ])
        .unwrap();
        assert!(svg.contains("controller-stall-500ms-at-1.5s"));
        assert!(
            !svg.contains(">undisturbed<"),
            "a case without a limit has no bar"
        );
        assert!(svg.contains("#D62728"), "the failed case is red");
        assert!(campaign_svg(&[]).is_err());
    }
}
