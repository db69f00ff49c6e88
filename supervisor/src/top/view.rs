//! One frame of the live view, laid out for 80×24 and readable without
//! colour: tables of plain text, the two lines of a chart told apart by
//! their markers (θ_o in braille dots, θ_o^d in bullets), no meaning
//! carried by colour alone.
//!
//! ```text
//! header                                   1 line
//! processes table                          4 lines
//! histograms table                         9 lines
//! camera and headroom                      2 lines
//! θ_o / θ_o^d chart | joint errors chart   the rest (7 lines at 24)
//! keys and the last request's answer       1 line
//! ```

use hand_bus::{StackAggregates, AGGREGATE_HISTOGRAMS};
use ratatui::layout::{Constraint, Layout, Rect};
use ratatui::style::{Modifier, Style};
use ratatui::symbols::Marker;
use ratatui::text::Line;
use ratatui::widgets::{Axis, Block, Chart, Dataset, GraphType, Paragraph, Row, Table};
use ratatui::Frame;

use super::text::{camera_line, header_line, headroom_line, latency_cell, yes_no, PROCESS_NAMES};
use super::trace::{Trace, TracePoint};

/// What a frame shows.
pub struct Screen<'a> {
    /// The instance name.
    pub instance: &'a str,
    /// The newest snapshot, if one came.
    pub aggregates: Option<&'a StackAggregates>,
    /// Whether the supervisor still publishes.
    pub present: bool,
    /// The charts' points.
    pub trace: &'a Trace,
    /// The measured critical delay (`--study`), if one was given.
    pub measured_critical_ms: Option<f64>,
    /// The bottom line: keys, and the last request's answer.
    pub status: &'a str,
}

/// Draws `s` into the frame.
pub fn draw(frame: &mut Frame, s: &Screen) {
    let [header, procs, hists, info, charts, status] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(4),
        Constraint::Length(9),
        Constraint::Length(2),
        Constraint::Min(4),
        Constraint::Length(1),
    ])
    .areas(frame.area());
    let bold = Style::default().add_modifier(Modifier::BOLD);
    let Some(a) = s.aggregates else {
        let waiting = format!(
            "stack {}: waiting for the supervisor's first snapshot (it publishes once a second)",
            s.instance
        );
        frame.render_widget(Paragraph::new(waiting), header);
        frame.render_widget(Paragraph::new(s.status), status);
        return;
    };
    let mut title = header_line(s.instance, a);
    if !s.present {
        title = format!("{title} [stack gone]");
    }
    frame.render_widget(Paragraph::new(title).style(bold), header);
    frame.render_widget(processes_table(a, bold), procs);
    frame.render_widget(histograms_table(a, bold), hists);
    let lines = vec![
        Line::from(camera_line(a)),
        Line::from(headroom_line(a, s.measured_critical_ms)),
    ];
    frame.render_widget(Paragraph::new(lines), info);
    let [left, right] =
        Layout::horizontal([Constraint::Percentage(50), Constraint::Percentage(50)]).areas(charts);
    draw_charts(frame, s.trace, left, right);
    frame.render_widget(Paragraph::new(s.status), status);
}

fn processes_table(a: &StackAggregates, bold: Style) -> Table<'static> {
    let header = Row::new([
        "process", "state", "cycles", "misses", "gaps", "restart", "wdog", "holds", "silent",
        "fifo",
    ])
    .style(bold);
    let rows = PROCESS_NAMES.iter().zip(&a.processes).map(|(name, p)| {
        Row::new([
            (*name).to_string(),
            p.state_text().to_string(),
            p.cycles.to_string(),
            p.deadline_misses.to_string(),
            p.sequence_gaps.to_string(),
            p.restarts.to_string(),
            p.watchdog_trips.to_string(),
            p.hold_episodes.to_string(),
            p.silences.to_string(),
            yes_no(p.fifo_granted != 0).to_string(),
        ])
    });
    Table::new(
        rows,
        [
            Constraint::Length(10),
            Constraint::Length(8),
            Constraint::Length(9),
            Constraint::Length(6),
            Constraint::Length(5),
            Constraint::Length(7),
            Constraint::Length(5),
            Constraint::Length(5),
            Constraint::Length(6),
            Constraint::Length(4),
        ],
    )
    .header(header)
    .column_spacing(1)
}

fn histograms_table(a: &StackAggregates, bold: Style) -> Table<'static> {
    let header = Row::new([
        "histogram",
        "count",
        "p50",
        "p99",
        "max",
        "1s p50",
        "1s p99",
        "1s max",
    ])
    .style(bold);
    let rows = AGGREGATE_HISTOGRAMS
        .iter()
        .zip(&a.histograms)
        .map(|(name, h)| {
            Row::new([
                (*name).to_string(),
                h.count.to_string(),
                latency_cell(h.p50_ns, h.count),
                latency_cell(h.p99_ns, h.count),
                latency_cell(h.max_ns, h.count),
                latency_cell(h.last_p50_ns, h.last_count),
                latency_cell(h.last_p99_ns, h.last_count),
                latency_cell(h.last_max_ns, h.last_count),
            ])
        });
    Table::new(
        rows,
        [
            Constraint::Length(18),
            Constraint::Length(7),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(8),
            Constraint::Length(8),
        ],
    )
    .header(header)
    .column_spacing(1)
}

fn draw_charts(frame: &mut Frame, trace: &Trace, left: Rect, right: Rect) {
    let pts = |f: fn(&TracePoint) -> f64| -> Vec<(f64, f64)> {
        trace
            .points()
            .map(|p| (p.t_s, f(p)))
            .filter(|p| p.1.is_finite())
            .collect()
    };
    let theta = pts(|p| p.theta_o_deg);
    let desired = pts(|p| p.theta_o_desired_deg);
    let e11 = pts(|p| p.e11_deg);
    let e21 = pts(|p| p.e21_deg);
    let x = trace.time_range();
    let left_chart = chart(
        "θo (⠄) θo^d (•) deg",
        vec![
            line("θo", Marker::Braille, &theta),
            line("θo^d", Marker::Dot, &desired),
        ],
        x,
        trace.range(|p| [p.theta_o_deg, p.theta_o_desired_deg]),
    );
    let right_chart = chart(
        "θ11-θ11^d (⠄) θ21-θ21^d (•)",
        vec![
            line("e11", Marker::Braille, &e11),
            line("e21", Marker::Dot, &e21),
        ],
        x,
        trace.range(|p| [p.e11_deg, p.e21_deg]),
    );
    frame.render_widget(left_chart, left);
    frame.render_widget(right_chart, right);
}

/// A bordered chart of `sets` over `x` (s) and `y` (deg), its y range
/// labelled, no legend (the title names the markers).
fn chart<'a>(title: &'a str, sets: Vec<Dataset<'a>>, x: (f64, f64), y: (f64, f64)) -> Chart<'a> {
    Chart::new(sets)
        .block(Block::bordered().title(title))
        .x_axis(Axis::default().bounds([x.0, x.1]))
        .y_axis(
            Axis::default()
                .bounds([y.0, y.1])
                .labels([format!("{:.1}", y.0), format!("{:.1}", y.1)]),
        )
        .legend_position(None)
}

fn line<'a>(name: &'a str, marker: Marker, data: &'a [(f64, f64)]) -> Dataset<'a> {
    Dataset::default()
        .name(name)
        .marker(marker)
        .graph_type(GraphType::Line)
        .data(data)
}
