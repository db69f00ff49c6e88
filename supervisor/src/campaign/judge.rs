//! What a case of the campaign kept, from the files its run left: pure
//! functions of the run's `summary.json`, its trace, the undisturbed run's
//! and `simulate`'s.

use hand_stack::faults::{FaultKind, FaultProcess};
use serde::Serialize;
use serde_json::Value;

use super::cases::{Case, Load};
use crate::sweep::metrics::TraceSample;

/// A segment's last second must be free of the fault for this long before
/// its end to be judged, s: the loop has had time to rejoin its trajectory
/// (≈ 4 time constants 1/K).
pub const REJOIN_S: f64 = 4.0;

/// A judged segment's last-second error may be this many times the
/// undisturbed run's ...
pub const SEGMENT_ERROR_RATIO: f64 = 2.0;

/// ... or this much, degrees, whichever is larger.
pub const SEGMENT_ERROR_FLOOR_DEG: f64 = 0.05;

/// One constant segment of the trajectory in a case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SegmentCheck {
    /// [start, end), s.
    pub segment_s: [f64; 2],
    /// The largest |θ_o − θ_o^d| over its last second, degrees.
    pub last_second_error_deg: Option<f64>,
    /// The same in the undisturbed run.
    pub undisturbed_deg: Option<f64>,
    /// What it may be: [`SEGMENT_ERROR_RATIO`] × the undisturbed one, or
    /// [`SEGMENT_ERROR_FLOOR_DEG`].
    pub limit_deg: f64,
    /// Whether it is judged: it lasts [`REJOIN_S`] at least (a shorter one,
    /// the initial hold or the run's end just after a step, gives the loop
    /// no time to settle, faults or not), and its last [`REJOIN_S`] are
    /// free of the fault.
    pub judged: bool,
}

/// A restart in a case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RestartFact {
    /// `vision` or `controller`.
    pub process: String,
    /// Death to the restarted process's first accepted command, ms.
    pub downtime_ms: Option<f64>,
}

/// The second stack of a [`Load::SecondStack`] case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct SecondStack {
    /// Its exit code (2: refused).
    pub exit_code: Option<i32>,
    /// Whether its message named the running stack's supervisor pid.
    pub named_the_running_pid: bool,
}

/// What a case's run left, as the campaign read it.
pub struct RunFacts<'a> {
    /// The run's exit code.
    pub exit_code: Option<i32>,
    /// Its `summary.json` (`Null` if it left none).
    pub summary: &'a Value,
    /// Its trace.
    pub trace: &'a [TraceSample],
    /// The second stack, for that case.
    pub second_stack: Option<SecondStack>,
}

/// What every case is compared with.
pub struct References<'a> {
    /// The undisturbed real-time run's `summary.json`.
    pub undisturbed: &'a Value,
    /// Its trace.
    pub undisturbed_trace: &'a [TraceSample],
    /// `simulate`'s trace of the same configuration.
    pub simulate: &'a [TraceSample],
}

/// The result of one case.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct CaseResult {
    /// The case.
    pub name: String,
    /// What ran beside it.
    pub load: Load,
    /// The run's exit code.
    pub exit_code: Option<i32>,
    /// Whether the grasp was kept to the end.
    pub grasp_kept: bool,
    /// [start, end] of the fault, s: a kill's lasts until the restarted
    /// process's first command.
    pub fault_window_s: Option<[f64; 2]>,
    /// The largest |θ_o(t) − θ_o(start)| over the window, degrees.
    pub max_move_during_fault_deg: Option<f64>,
    /// What it may be.
    pub move_limit_deg: Option<f64>,
    /// How far θ_o moved over the same window in the undisturbed run,
    /// degrees: just after a step the loop moves anyway.
    pub undisturbed_move_deg: Option<f64>,
    /// Every segment of the trajectory.
    pub segments: Vec<SegmentCheck>,
    /// The largest |θ_o − θ_o of `simulate`| over the last seconds of the
    /// judged segments after the fault, degrees.
    pub max_deviation_from_simulate_deg: Option<f64>,
    /// Samples on the plant's hold.
    pub held_samples: u64,
    /// The longest hold, ms.
    pub longest_hold_ms: f64,
    /// Holds that outlasted the watchdog.
    pub watchdog_trips: u64,
    /// Episodes of the controller holding its integrator on a stale
    /// estimate.
    pub stale_estimate_episodes: u64,
    /// Children silent past the heartbeat.
    pub silences: usize,
    /// The restarts.
    pub restarts: Vec<RestartFact>,
    /// Rows of `timeseries.csv` missing.
    pub rows_lost: u64,
    /// Whether every child had SCHED_FIFO.
    pub realtime_granted: bool,
    /// The second stack, for that case.
    pub second_stack: Option<SecondStack>,
    /// Each check the case failed, in words (empty: passed).
    pub failures: Vec<String>,
}

impl CaseResult {
    /// Whether the case kept everything it must.
    pub fn passed(&self) -> bool {
        self.failures.is_empty()
    }
}

/// Judges `case` from what its run left and the references.
pub fn judge(case: &Case, run: RunFacts<'_>, refs: &References<'_>) -> CaseResult {
    let s = run.summary;
    let window = fault_window_s(case, s);
    let max_move = window.and_then(|w| max_move_deg(run.trace, w));
    let segments = segment_checks(s, refs.undisturbed, window);
    let deviation = deviation_from_simulate_deg(run.trace, refs.simulate, &segments, window);
    let restarts: Vec<RestartFact> = s["restarts"]
        .as_array()
        .map(|a| {
            a.iter()
                .map(|r| RestartFact {
                    process: r["process"].as_str().unwrap_or("?").to_owned(),
                    downtime_ms: r["downtime_ms"].as_f64(),
                })
                .collect()
        })
        .unwrap_or_default();
    let longest_hold_ms = s["hold"]["episodes"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|e| e["length_ms"].as_f64())
                .fold(0.0, f64::max)
        })
        .unwrap_or(0.0);
    let mut result = CaseResult {
        name: case.name.clone(),
        load: case.load,
        exit_code: run.exit_code,
        grasp_kept: s["grasp_lost"] == Value::Bool(false),
        fault_window_s: window,
        max_move_during_fault_deg: max_move,
        move_limit_deg: case.move_limit_deg,
        undisturbed_move_deg: window.and_then(|w| max_move_deg(refs.undisturbed_trace, w)),
        segments,
        max_deviation_from_simulate_deg: deviation,
        held_samples: s["hold"]["held_samples"].as_u64().unwrap_or(0),
        longest_hold_ms,
        watchdog_trips: s["hold"]["watchdog_trips"].as_u64().unwrap_or(0),
        stale_estimate_episodes: s["stale_estimates"]["episodes_total"].as_u64().unwrap_or(0),
        silences: s["silences"].as_array().map_or(0, Vec::len),
        restarts,
        rows_lost: s["run"]["rows_missing"].as_u64().unwrap_or(u64::MAX),
        realtime_granted: s["run"]["realtime_scheduling_granted"] == Value::Bool(true),
        second_stack: run.second_stack,
        failures: vec![],
    };
    result.failures = failures(case, &result);
    result
}

/// The checks `r` failed.
fn failures(case: &Case, r: &CaseResult) -> Vec<String> {
    let mut f = Vec::new();
    if r.exit_code != Some(0) {
        f.push(format!("the run exited with {:?}, not 0", r.exit_code));
    }
    if !r.grasp_kept {
        f.push("the grasp was lost".into());
    }
    if r.rows_lost != 0 {
        f.push(format!("{} rows of timeseries.csv missing", r.rows_lost));
    }
    if let (Some(limit), Some(moved)) = (r.move_limit_deg, r.max_move_during_fault_deg) {
        if moved > limit {
            f.push(format!(
                "θ_o moved {moved:.3}° during the fault (limit {limit}°)"
            ));
        }
    }
    let kills = case
        .faults
        .iter()
        .filter(|x| x.kind == FaultKind::Kill && x.process != FaultProcess::Plant)
        .count();
    if r.restarts.len() != kills {
        f.push(format!("{} restarts for {kills} kills", r.restarts.len()));
    }
    for seg in r.segments.iter().filter(|s| s.judged) {
        match seg.last_second_error_deg {
            Some(e) if e <= seg.limit_deg => {}
            e => f.push(format!(
                "segment {:?} s: last-second error {e:?}° above {:.3}°",
                seg.segment_s, seg.limit_deg
            )),
        }
    }
    match case.load {
        // With SCHED_FIFO the hog cannot starve the loop: no hold may
        // outlast the watchdog. Without it there is nothing to hold to.
        Load::CpuHog { .. } if r.realtime_granted && r.watchdog_trips > 0 => {
            f.push(format!(
                "{} holds outlasted the watchdog under load",
                r.watchdog_trips
            ));
        }
        Load::SecondStack => match &r.second_stack {
            Some(s) if s.exit_code == Some(2) && s.named_the_running_pid => {}
            s => f.push(format!(
                "the second stack was not refused naming the first: {s:?}"
            )),
        },
        _ => {}
    }
    f
}

/// The fault's [start, end], s: a stall's or a camera loss's scheduled
/// window; a kill's until the restarted process was back in the loop (the
/// scheduled downtime if it never was). `None` without a fault.
pub fn fault_window_s(case: &Case, summary: &Value) -> Option<[f64; 2]> {
    let fault = case.faults.first()?;
    let scheduled_end = fault.at_s + fault.duration_ms * 1e-3;
    let end = match fault.kind {
        FaultKind::Kill => summary["restarts"]
            .as_array()
            .and_then(|a| a.first())
            .and_then(|r| r["back_in_loop_at_s"].as_f64())
            .unwrap_or(scheduled_end),
        _ => scheduled_end,
    };
    Some([fault.at_s, end.max(scheduled_end)])
}

/// The largest |θ_o(t) − θ_o(start)| for t in the window, degrees; `None`
/// if the trace has no sample in it.
pub fn max_move_deg(trace: &[TraceSample], window: [f64; 2]) -> Option<f64> {
    let mut inside = trace
        .iter()
        .filter(|s| s.t_s >= window[0] && s.t_s <= window[1]);
    let first = inside.next()?.theta_o_deg;
    Some(inside.fold(0.0, |m: f64, s| m.max((s.theta_o_deg - first).abs())))
}

/// Every segment of the case's trajectory with its last-second error, the
/// undisturbed run's, the limit and whether it is judged.
pub fn segment_checks(
    summary: &Value,
    undisturbed: &Value,
    window: Option<[f64; 2]>,
) -> Vec<SegmentCheck> {
    let errors = |s: &Value| -> Vec<Option<f64>> {
        s["max_abs_error_last_second_of_each_step_deg"]
            .as_array()
            .map(|a| a.iter().map(Value::as_f64).collect())
            .unwrap_or_default()
    };
    let (case_errors, base_errors) = (errors(summary), errors(undisturbed));
    let segments: Vec<[f64; 2]> = summary["segments_s"]
        .as_array()
        .map(|a| {
            a.iter()
                .filter_map(|p| Some([p[0].as_f64()?, p[1].as_f64()?]))
                .collect()
        })
        .unwrap_or_default();
    segments
        .iter()
        .enumerate()
        .map(|(i, &[s0, s1])| {
            let undisturbed_deg = base_errors.get(i).copied().flatten();
            let limit_deg = undisturbed_deg.map_or(SEGMENT_ERROR_FLOOR_DEG, |u| {
                (SEGMENT_ERROR_RATIO * u).max(SEGMENT_ERROR_FLOOR_DEG)
            });
            let judged_from = (s1 - REJOIN_S).max(s0);
            let judged =
                s1 - s0 >= REJOIN_S && window.is_none_or(|[w0, w1]| w1 < judged_from || w0 >= s1);
            SegmentCheck {
                segment_s: [s0, s1],
                last_second_error_deg: case_errors.get(i).copied().flatten(),
                undisturbed_deg,
                limit_deg,
                judged,
            }
        })
        .collect()
}

/// The largest |θ_o − θ_o of `simulate`| over the last seconds of the
/// judged segments that end after the fault, degrees (sample by sample:
/// both traces are on the same grid of k·T).
pub fn deviation_from_simulate_deg(
    trace: &[TraceSample],
    simulate: &[TraceSample],
    segments: &[SegmentCheck],
    window: Option<[f64; 2]>,
) -> Option<f64> {
    let after = window.map_or(0.0, |w| w[1]);
    let last_seconds: Vec<[f64; 2]> = segments
        .iter()
        .filter(|s| s.judged && s.segment_s[1] > after)
        .map(|s| [(s.segment_s[1] - 1.0).max(s.segment_s[0]), s.segment_s[1]])
        .collect();
    trace
        .iter()
        .zip(simulate)
        .filter(|(a, _)| {
            last_seconds
                .iter()
                .any(|[l0, l1]| a.t_s >= *l0 && a.t_s < *l1)
        })
        .map(|(a, b)| (a.theta_o_deg - b.theta_o_deg).abs())
        .reduce(f64::max)
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde_json::json;

    fn sample(t_s: f64, theta_o_deg: f64) -> TraceSample {
        TraceSample {
            t_s,
            theta_o_deg,
            error_deg: 0.0,
            min_d_n_mm: 1.0,
        }
    }

    fn stall_at(at_s: f64, duration_ms: f64) -> Case {
        super::super::cases::matrix(true, &[at_s])
            .into_iter()
            .find(|c| c.name.starts_with("controller-stall"))
            .map(|mut c| {
                c.faults[0].duration_ms = duration_ms;
                c
            })
            .unwrap()
    }

    #[test]
    fn the_move_is_measured_from_where_theta_was_when_the_fault_began() {
        let trace: Vec<TraceSample> = (0..100)
            .map(|k| {
                sample(
                    k as f64 * 0.01,
                    if k < 50 {
                        3.0
                    } else {
                        3.0 + 0.001 * (k - 50) as f64
                    },
                )
            })
            .collect();
        let m = max_move_deg(&trace, [0.5, 0.705]).unwrap();
        assert!((m - 0.020).abs() < 1e-12, "{m}");
        assert_eq!(max_move_deg(&trace, [2.0, 3.0]), None);
    }

    #[test]
    fn a_kill_lasts_until_the_restarted_process_is_back() {
        let mut case = stall_at(8.0, 1.0);
        case.faults[0].kind = FaultKind::Kill;
        let summary = json!({"restarts": [{"back_in_loop_at_s": 8.15}]});
        assert_eq!(fault_window_s(&case, &summary), Some([8.0, 8.15]));
        // Never back: the scheduled downtime.
        assert_eq!(fault_window_s(&case, &json!({})), Some([8.0, 8.001]));
    }

    #[test]
    fn only_segments_whose_last_seconds_are_free_of_the_fault_are_judged() {
        let summary = json!({
            "segments_s": [[0.0, 1.0], [1.0, 6.0], [6.0, 11.0]],
            "max_abs_error_last_second_of_each_step_deg": [0.0, 0.09, 0.2],
        });
        let undisturbed = json!({
            "max_abs_error_last_second_of_each_step_deg": [0.0, 0.04, 0.06],
        });
        // A fault over [1.5, 3.5]: [1, 6] is judged only from 2 s on.
        let checks = segment_checks(&summary, &undisturbed, Some([1.5, 3.5]));
        let judged: Vec<bool> = checks.iter().map(|c| c.judged).collect();
        // [0, 1] is too short to be judged at all.
        assert_eq!(judged, [false, false, true]);
        let limits: Vec<f64> = checks.iter().map(|c| c.limit_deg).collect();
        assert_eq!(limits, [0.05, 0.08, 0.12]);
        // Before 2 s it is.
        let checks = segment_checks(&summary, &undisturbed, Some([1.5, 1.9]));
        assert!(checks[1].judged);
    }

    #[test]
    fn a_case_fails_for_each_thing_it_did_not_keep() {
        let case = stall_at(1.5, 500.0);
        let trace: Vec<TraceSample> = (0..300)
            .map(|k| sample(k as f64 * 0.01, if k < 160 { 1.0 } else { 1.5 }))
            .collect();
        let summary = json!({
            "grasp_lost": false,
            "segments_s": [[0.0, 1.0], [1.0, 3.0]],
            "max_abs_error_last_second_of_each_step_deg": [0.0, 0.01],
            "hold": {"held_samples": 500, "watchdog_trips": 1, "episodes": [{"length_ms": 500.0}]},
            "stale_estimates": {"episodes_total": 0},
            "restarts": [], "silences": [{}],
            "run": {"rows_missing": 0, "realtime_scheduling_granted": true},
        });
        let undisturbed = json!({"max_abs_error_last_second_of_each_step_deg": [0.0, 0.01]});
        let refs = References {
            undisturbed: &undisturbed,
            undisturbed_trace: &trace,
            simulate: &trace,
        };
        let run = RunFacts {
            exit_code: Some(0),
            summary: &summary,
            trace: &trace,
            second_stack: None,
        };
        let r = judge(&case, run, &refs);
        assert_eq!(r.max_move_during_fault_deg, Some(0.5));
        assert_eq!(r.undisturbed_move_deg, Some(0.5));
        assert_eq!(r.longest_hold_ms, 500.0);
        assert_eq!(r.silences, 1);
        assert_eq!(
            r.failures,
            ["θ_o moved 0.500° during the fault (limit 0.3°)"]
        );
        assert!(!r.passed());

        let lost = json!({"grasp_lost": true, "run": {"rows_missing": 3}});
        let run = RunFacts {
            exit_code: Some(3),
            summary: &lost,
            trace: &trace,
            second_stack: None,
        };
        let r = judge(&case, run, &refs);
        assert_eq!(r.failures.len(), 4, "{:?}", r.failures); // exit, grasp, rows, move
    }
}
