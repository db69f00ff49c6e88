//! The campaign's `faults.json` and `faults.md`.

use std::fmt::Write as _;
use std::path::Path;

use hand_stack::config::StackConfig;
use serde_json::json;

use super::cases::Load;
use super::judge::CaseResult;

/// Writes `faults.json` (every figure of every case) and `faults.md` (the
/// table) into `dir`.
pub fn write(
    dir: &Path,
    cfg: &StackConfig,
    quick: bool,
    results: &[CaseResult],
) -> std::io::Result<()> {
    let json = json!({
        "controller": cfg.controller_kind().as_str(),
        "duration_s": cfg.duration_s(),
        "quick": quick,
        "cases": results.len(),
        "passed": results.iter().filter(|r| r.passed()).count(),
        "all_passed": results.iter().all(CaseResult::passed),
        "results": results,
    });
    let text = serde_json::to_string_pretty(&json).map_err(std::io::Error::other)?;
    crate::files::write_new(&dir.join("faults.json"), format!("{text}\n").as_bytes())?;
    crate::files::write_new(&dir.join("faults.md"), markdown(cfg, results).as_bytes())
}

/// `x` with `digits` decimals, or `–`.
fn num(x: Option<f64>, digits: usize) -> String {
    x.map_or("–".into(), |v| format!("{v:.digits$}"))
}

/// The table of the campaign, one row per case.
pub fn markdown(cfg: &StackConfig, results: &[CaseResult]) -> String {
    let passed = results.iter().filter(|r| r.passed()).count();
    let mut md = String::new();
    let _ = writeln!(
        md,
        "# Fault campaign: {} controller, {} s runs in real time\n",
        cfg.controller_kind().as_str(),
        cfg.duration_s()
    );
    let _ = writeln!(md, "{passed} of {} cases kept everything.\n", results.len());
    let _ = writeln!(
        md,
        "| case | grasp | max θ_o move during the fault (limit; the undisturbed run's over the same window) | worst judged segment: error / limit | longest hold | stale-estimate episodes | restarts: downtime | rows lost | exit | verdict |"
    );
    let _ = writeln!(md, "|---|---|---|---|---|---|---|---|---|---|");
    for r in results {
        let undisturbed = r
            .undisturbed_move_deg
            .map_or(String::new(), |u| format!("; undisturbed {u:.3}°"));
        let moved = match (r.max_move_during_fault_deg, r.move_limit_deg) {
            (Some(m), Some(l)) => format!("{m:.3}° ({l}°{undisturbed})"),
            (Some(m), None) => format!("{m:.3}° ({undisturbed})"),
            _ => "–".into(),
        };
        let worst = r
            .segments
            .iter()
            .filter(|s| s.judged)
            .filter_map(|s| Some((s.last_second_error_deg?, s.limit_deg)))
            .max_by(|a, b| (a.0 / a.1).total_cmp(&(b.0 / b.1)))
            .map_or("–".into(), |(e, l)| format!("{e:.3}° / {l:.3}°"));
        let restarts = if r.restarts.is_empty() {
            "–".to_string()
        } else {
            r.restarts
                .iter()
                .map(|x| format!("{} {} ms", x.process, num(x.downtime_ms, 0)))
                .collect::<Vec<_>>()
                .join(", ")
        };
        let exit = match (&r.load, &r.second_stack) {
            (Load::SecondStack, Some(s)) => format!(
                "{} (second: {})",
                num(r.exit_code.map(f64::from), 0),
                num(s.exit_code.map(f64::from), 0)
            ),
            _ => num(r.exit_code.map(f64::from), 0),
        };
        let verdict = if r.passed() {
            "pass".to_string()
        } else {
            format!("**fail**: {}", r.failures.join("; "))
        };
        let _ = writeln!(
            md,
            "| {} | {} | {moved} | {worst} | {:.0} ms | {} | {restarts} | {} | {exit} | {verdict} |",
            r.name,
            if r.grasp_kept { "kept" } else { "**lost**" },
            r.longest_hold_ms,
            r.stale_estimate_episodes,
            r.rows_lost,
        );
    }
    let granted = results.iter().all(|r| r.realtime_granted);
    let _ = writeln!(
        md,
        "\nSCHED_FIFO {} for every child of every case. A segment is judged when it lasts 4 s and its last 4 s are free of the fault; its limit is 2× the undisturbed run's last-second error, or 0.05°, whichever is larger. Each case's own report is in `cases/<case>/`.",
        if granted { "granted" } else { "**not** granted" }
    );
    md
}

#[cfg(test)]
mod tests {
    use super::super::judge::{RestartFact, SegmentCheck};
    use super::*;

    #[test]
    fn the_table_has_one_row_per_case_with_its_figures() {
        let ok = CaseResult {
            name: "controller-kill-at-8s".into(),
            load: Load::None,
            exit_code: Some(0),
            grasp_kept: true,
            fault_window_s: Some([8.0, 8.15]),
            max_move_during_fault_deg: Some(0.0123),
            move_limit_deg: Some(0.5),
            undisturbed_move_deg: Some(0.0101),
            segments: vec![SegmentCheck {
                segment_s: [11.0, 16.0],
                last_second_error_deg: Some(0.04),
                undisturbed_deg: Some(0.03),
                limit_deg: 0.06,
                judged: true,
            }],
            max_deviation_from_simulate_deg: Some(0.001),
            held_samples: 150,
            longest_hold_ms: 150.0,
            watchdog_trips: 1,
            stale_estimate_episodes: 0,
            silences: 0,
            restarts: vec![RestartFact {
                process: "controller".into(),
                downtime_ms: Some(149.6),
            }],
            rows_lost: 0,
            realtime_granted: true,
            second_stack: None,
            failures: vec![],
        };
        let lost = CaseResult {
            name: "plant-stall-100ms-at-8s".into(),
            grasp_kept: false,
            failures: vec!["the grasp was lost".into()],
            restarts: vec![],
            ..ok.clone()
        };
        let md = markdown(&StackConfig::default(), &[ok, lost]);
        assert!(md.contains("1 of 2 cases kept everything"), "{md}");
        assert!(md.contains(
            "| controller-kill-at-8s | kept | 0.012° (0.5°; undisturbed 0.010°) | 0.040° / 0.060° | 150 ms | 0 | controller 150 ms | 0 | 0 | pass |"
        ), "{md}");
        assert!(
            md.contains("| plant-stall-100ms-at-8s | **lost** |"),
            "{md}"
        );
        assert!(md.contains("**fail**: the grasp was lost"), "{md}");
    }
}
