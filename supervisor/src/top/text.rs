//! The figures of a snapshot as text: the plain snapshot of `top --once`
//! and the cells of the live view share these formats, so a test can find
//! a report's figure on the screen by formatting it the same way.

use std::fmt::Write;

use hand_bus::{HistogramAggregate, StackAggregates, AGGREGATE_HISTOGRAMS};

/// The child processes in the order of [`StackAggregates::processes`].
pub const PROCESS_NAMES: [&str; 3] = ["plant", "vision", "controller"];

/// A latency for the live view, in at most 8 characters, 4 significant
/// digits: `812ns`, `45.12us`, `105.3ms`, `1.234s`; `-` for an empty
/// histogram (count 0).
pub fn latency_cell(ns: u64, count: u64) -> String {
    if count == 0 {
        return "-".into();
    }
    let v = ns as f64;
    let (value, unit) = if ns < 1_000 {
        return format!("{ns}ns");
    } else if ns < 1_000_000 {
        (v / 1e3, "us")
    } else if ns < 1_000_000_000 {
        (v / 1e6, "ms")
    } else {
        (v / 1e9, "s")
    };
    let decimals = if value < 10.0 {
        3
    } else if value < 100.0 {
        2
    } else {
        1
    };
    format!("{value:.decimals$}{unit}")
}

/// A value in ms with one decimal, `-` when not finite.
pub fn ms_cell(ms: f64) -> String {
    if ms.is_finite() {
        format!("{ms:.1} ms")
    } else {
        "-".into()
    }
}

/// `yes` / `no`.
pub fn yes_no(b: bool) -> &'static str {
    if b {
        "yes"
    } else {
        "no"
    }
}

/// The run's phase as a word.
pub fn phase_text(a: &StackAggregates) -> &'static str {
    match a.phase {
        StackAggregates::PHASE_FINISHED => "finished (report written)",
        _ => "running",
    }
}

/// The mode as words.
pub fn mode_text(a: &StackAggregates) -> &'static str {
    if a.mode == 1 {
        "lockstep"
    } else {
        "real time"
    }
}

/// The controller's name.
pub fn controller_text(a: &StackAggregates) -> &'static str {
    if a.controller == 1 {
        "integral"
    } else {
        "stp"
    }
}

/// The delay the loop stands and how much more it stands than the delay
/// in force: measured (a sweep's critical delay) or predicted.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Headroom {
    /// The critical latency setting, ms.
    pub critical_ms: f64,
    /// Whether it was measured (`--study`) rather than predicted (π/(2K)).
    pub measured: bool,
    /// critical − the delay in force, ms.
    pub headroom_ms: f64,
}

/// The headroom of `a`, with a measured critical delay if one is known.
pub fn headroom(a: &StackAggregates, measured_critical_ms: Option<f64>) -> Headroom {
    let (critical_ms, measured) = match measured_critical_ms {
        Some(m) => (m, true),
        None => (a.predicted_critical_delay_ms, false),
    };
    Headroom {
        critical_ms,
        measured,
        headroom_ms: critical_ms - a.vision_delay_ms,
    }
}

/// The headroom line of both displays.
pub fn headroom_line(a: &StackAggregates, measured_critical_ms: Option<f64>) -> String {
    let h = headroom(a, measured_critical_ms);
    let source = if h.measured {
        "measured by the study".to_string()
    } else {
        format!("predicted pi/(2K), K = {:.3}/s", a.loop_gain_per_s)
    };
    format!(
        "headroom {} (critical delay {}, {source})",
        ms_cell(h.headroom_ms),
        ms_cell(h.critical_ms)
    )
}

/// The camera line of both displays.
pub fn camera_line(a: &StackAggregates) -> String {
    format!(
        "camera delay in force {}, estimate age {}",
        ms_cell(a.vision_delay_ms),
        ms_cell(a.estimate_age_ms)
    )
}

/// The header line of both displays (the view's fits 80 columns with an
/// instance name of up to 20 characters).
pub fn header_line(instance: &str, a: &StackAggregates) -> String {
    format!(
        "{instance}: {}, {}, {}, t {:.1}/{:.1} s, #{}",
        phase_text(a),
        mode_text(a),
        controller_text(a),
        a.run_time_ns as f64 * 1e-9,
        a.duration_ns as f64 * 1e-9,
        a.seq
    )
}

/// µs with 3 decimals: exact for integer ns.
fn us(ns: u64) -> String {
    format!("{}.{:03}", ns / 1000, ns % 1000)
}

/// `top --once`: the whole snapshot as plain text, every latency in µs to
/// the ns, every counter in full.
pub fn snapshot_text(
    instance: &str,
    a: &StackAggregates,
    measured_critical_ms: Option<f64>,
) -> String {
    let mut out = String::new();
    let _ = writeln!(out, "{}, rows {}", header_line(instance, a), a.rows_written);
    let _ = writeln!(
        out,
        "{:<11} {:<8} {:>9} {:>7} {:>5} {:>8} {:>8} {:>5} {:>8} {:>4}",
        "process",
        "state",
        "cycles",
        "misses",
        "gaps",
        "restarts",
        "watchdog",
        "holds",
        "silences",
        "fifo"
    );
    for (name, p) in PROCESS_NAMES.iter().zip(&a.processes) {
        let _ = writeln!(
            out,
            "{:<11} {:<8} {:>9} {:>7} {:>5} {:>8} {:>8} {:>5} {:>8} {:>4}",
            name,
            p.state_text(),
            p.cycles,
            p.deadline_misses,
            p.sequence_gaps,
            p.restarts,
            p.watchdog_trips,
            p.hold_episodes,
            p.silences,
            yes_no(p.fifo_granted != 0)
        );
    }
    let _ = writeln!(
        out,
        "{:<19} {:>8} {:>12} {:>12} {:>12} | {:>6} {:>6} {:>12} {:>12} {:>12}",
        "histogram (us)", "count", "p50", "p99", "max", "second", "count", "p50", "p99", "max"
    );
    for (name, h) in AGGREGATE_HISTOGRAMS.iter().zip(&a.histograms) {
        let _ = writeln!(out, "{}", histogram_row(name, h));
    }
    let _ = writeln!(out, "{}", camera_line(a));
    let _ = writeln!(out, "{}", headroom_line(a, measured_critical_ms));
    out
}

fn histogram_row(name: &str, h: &HistogramAggregate) -> String {
    format!(
        "{:<19} {:>8} {:>12} {:>12} {:>12} | {:>6} {:>6} {:>12} {:>12} {:>12}",
        name,
        h.count,
        us(h.p50_ns),
        us(h.p99_ns),
        us(h.max_ns),
        h.last_second,
        h.last_count,
        us(h.last_p50_ns),
        us(h.last_p99_ns),
        us(h.last_max_ns)
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn latency_cells_keep_four_digits_in_eight_characters() {
        assert_eq!(latency_cell(812, 1), "812ns");
        assert_eq!(latency_cell(45_123, 1), "45.12us");
        assert_eq!(latency_cell(1_234, 1), "1.234us");
        assert_eq!(latency_cell(105_349_000, 1), "105.3ms");
        assert_eq!(latency_cell(10_000_000_000, 1), "10.00s");
        assert_eq!(latency_cell(5, 0), "-");
        for ns in [1, 999, 1_000, 999_999, 123_456_789, 10_000_000_000] {
            assert!(latency_cell(ns, 1).len() <= 8, "{ns}");
        }
    }

    #[test]
    fn the_snapshot_prints_every_figure_exactly() {
        let mut a = StackAggregates {
            seq: 7,
            run_time_ns: 3_500_000_000,
            duration_ns: 21_000_000_000,
            vision_delay_ms: 100.0,
            estimate_age_ms: 104.25,
            loop_gain_per_s: 1.0,
            predicted_critical_delay_ms: 1570.8,
            phase: StackAggregates::PHASE_RUNNING,
            ..Default::default()
        };
        a.processes[0].cycles = 3_500;
        a.processes[0].fifo_granted = 1;
        a.processes[0].state = hand_bus::ProcessAggregate::STATE_RUNNING;
        a.histograms[6].count = 3_499;
        a.histograms[6].p50_ns = 41_023;
        a.histograms[6].max_ns = 1_000_000;
        let text = snapshot_text("hand", &a, None);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 1 + 4 + 9 + 2, "{text}");
        assert_eq!(
            lines[0],
            "hand: running, real time, stp, t 3.5/21.0 s, #7, rows 0"
        );
        let plant: Vec<&str> = lines[2].split_whitespace().collect();
        assert_eq!(
            plant,
            ["plant", "running", "3500", "0", "0", "0", "0", "0", "0", "yes"]
        );
        let s2a: Vec<&str> = lines[12].split_whitespace().collect();
        assert_eq!(
            &s2a[..5],
            ["sensor_to_actuator", "3499", "41.023", "0.000", "1000.000"]
        );
        assert_eq!(
            lines[14],
            "camera delay in force 100.0 ms, estimate age 104.2 ms"
        );
        assert_eq!(
            lines[15],
            "headroom 1470.8 ms (critical delay 1570.8 ms, predicted pi/(2K), K = 1.000/s)"
        );
        let measured = headroom(&a, Some(1200.0));
        assert_eq!((measured.headroom_ms, measured.measured), (1100.0, true));
    }
}
