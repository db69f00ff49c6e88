//! The report of a run: the files of `simulate` (timeseries.csv,
//! summary.json, fig3.svg; config.toml is written before the start),
//! `histograms/NAME.hgrm` and `histograms/latency.svg`, and in summary.json
//! a section for each of vision, the initial grasp, the camera, the drives,
//! the latencies, the processes, the watchdog and the run.

use std::io;
use std::path::{Path, PathBuf};

use hand_stack::child::{CanopenDone, DoneReport, ReadyReport, RtStatus};
use hand_stack::closed_loop::{StartPoint, TORQUE_LIMIT_NM};
use hand_stack::config::{Mode, StackConfig};
use hand_stack::faults::FaultProcess;
use hand_stack::signals;
use hdrhistogram::Histogram;
use serde::Serialize;
use serde_json::{json, Value};

use super::children::{exit_text, ChildFailure, Children, Restart, CONTROLLER, PLANT, VISION};
use super::phases::RunEnd;
use super::recorder::{ProcessStats, Recorder};
use super::rows::RowDigest;
use crate::doctor::{Diagnosis, Verdict};
use crate::histogram::{write_hgrm, HistStats};
use crate::plot::{plot_fig3, plot_percentiles};
use crate::report::{
    faults_section, hold_section, initial_grasp_section, stale_section, HoldReport, RunDir,
    Summary, TimeseriesRow,
};

/// What a finished run produced.
#[derive(Debug, Clone)]
pub struct RunOutcome {
    /// The run's numbers, as written to `summary.json`.
    pub summary: Summary,
    /// The run's directory.
    pub dir: PathBuf,
    /// The first child failure, if any.
    pub failure: Option<ChildFailure>,
    /// The plant's physics stopped (lost grasp), with its message.
    pub stopped: Option<String>,
    /// The run was interrupted by this signal.
    pub interrupted: Option<i32>,
    /// Every histogram of `histograms/NAME.hgrm` by name, in ns, empty ones
    /// included (lockstep has no wake-ups): for callers that want them in
    /// memory, such as `supervisor bench`.
    pub histograms: Vec<(String, Histogram<u64>)>,
    /// Each child's CPU time (user + system) from the run's start to the
    /// end of its loop, s, by process name; `None` where it did not say.
    pub process_cpu_s: Vec<(String, Option<f64>)>,
}

impl RunOutcome {
    /// The histogram `name` (e.g. `sensor_to_actuator`, `plant_wakeup`).
    pub fn histogram(&self, name: &str) -> Option<&Histogram<u64>> {
        self.histograms
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, h)| h)
    }

    /// The CPU time of child `process` (`plant`, `vision`, `controller`).
    pub fn cpu_s(&self, process: &str) -> Option<f64> {
        self.process_cpu_s
            .iter()
            .find(|(n, _)| n == process)
            .and_then(|(_, c)| *c)
    }

    /// The supervisor's exit code: 0 for a complete run, 128 + signal for
    /// an interrupted one, 1 for a failed one.
    pub fn exit_code(&self) -> u8 {
        if self.failure.is_some() || self.stopped.is_some() {
            1
        } else if let Some(sig) = self.interrupted {
            (128 + sig).clamp(0, 255) as u8
        } else {
            0
        }
    }
}

/// The rows of the run, for its `run` section.
struct RowCounts {
    expected: u64,
    written: u64,
    next_row: u64,
    plant_state_gaps: u64,
    /// Why `timeseries.csv` stops early, if it does.
    write_failure: Option<String>,
}

/// Writes the report of the run `cfg` started from `start` into `dir`, from
/// what `rec` recorded and the `children` said, and says how it ended.
pub(super) fn write_report(
    cfg: &StackConfig,
    start: &StartPoint,
    dir: &RunDir,
    mut rec: Recorder,
    children: &Children,
    end: RunEnd,
    doctor: Option<&Diagnosis>,
) -> io::Result<RunOutcome> {
    let mode = rec.mode;
    let recording = rec.finish_recording();
    let lost_at_s = rec.grasp_lost_seq.map(|seq| rec.seconds_at(seq));
    let drives_stopped_at_s = rec.drives_stopped_seq.map(|seq| rec.seconds_at(seq));
    let Recorder {
        csv,
        mut summary,
        rows,
        hist,
        procs,
        mut watchdog,
        next_row,
        grasp_lost_seq,
        samples,
        state_gaps,
        write_failure,
        ..
    } = rec;
    // fig3 is drawn beside the rest of the report (both CPUs are free once
    // the children are gone); the scope waits for it.
    std::thread::scope(|scope| {
        scope.spawn(|| draw_fig3(rows.plotted(), dir));
        watchdog.close();
        let plant_done = children.done(PLANT);
        let stopped = stop_reason(plant_done, drives_stopped_at_s);
        if let Some(t) = lost_at_s {
            summary.grasp_lost(t);
        }
        let mut summary = summary.finish(end.wall_s);
        let plant = (stopped.as_ref(), drives_stopped_at_s);
        insert_process_sections(&mut summary, (cfg, start), children, &rows, plant)?;
        let named = hist.named();
        write_histograms(&dir.dir.join("histograms"), mode, &named)?;
        insert(&mut summary, "latency", latency_section(&named)?)?;
        insert(
            &mut summary,
            "latency_notes",
            latency_notes(mode, hist.commands_late),
        )?;
        insert(
            &mut summary,
            "processes",
            processes_section(children, &procs),
        )?;
        insert(&mut summary, "watchdog", &watchdog)?;
        if let Some(d) = doctor {
            insert(&mut summary, "doctor", doctor_section(d))?;
        }
        // Taken back only here, where the summary says how many rows made
        // it: the file's thread writes on while the rest is put together.
        let finished = csv.finish();
        // After a failure seen during the run the file's end is lost anyway,
        // and the rest of the report is still worth writing.
        if let (Err(why), None) = (finished, &write_failure) {
            return Err(io::Error::other(why));
        }
        let counts = RowCounts {
            expected: grasp_lost_seq.map_or(samples, |s| s.min(samples)),
            written: summary.samples,
            next_row,
            plant_state_gaps: state_gaps,
            write_failure,
        };
        insert(
            &mut summary,
            "run",
            run_section(cfg, mode, &counts, children, &end, drives_stopped_at_s),
        )?;
        if let Some(r) = &recording {
            insert(&mut summary, "recording", r)?;
        }
        summary.write_json(&dir.summary_json())?;
        Ok(RunOutcome {
            summary,
            dir: dir.dir.clone(),
            failure: end.failure,
            stopped,
            interrupted: end.interrupted,
            histograms: named
                .iter()
                .map(|(n, h)| ((*n).to_owned(), (*h).clone()))
                .collect(),
            process_cpu_s: children
                .iter()
                .map(|c| (c.name().to_owned(), c.done.as_ref().and_then(|d| d.cpu_s)))
                .collect(),
        })
    })
}

/// The sections the children's `DONE` lines and the rows give: vision's
/// counters, the initial grasp, the camera, the safety sections, and the
/// plant's `(stop, time of the drives' safety stop)`.
fn insert_process_sections(
    summary: &mut Summary,
    (cfg, start): (&StackConfig, &StartPoint),
    children: &Children,
    rows: &RowDigest,
    (stopped, drives_stopped_at_s): (Option<&String>, Option<f64>),
) -> io::Result<()> {
    if let Some(v) = children.done(VISION).and_then(|d| d.vision) {
        insert(summary, "vision", v)?;
    }
    insert(
        summary,
        "initial_grasp",
        initial_grasp_section(&start.grasp, rows.first()),
    )?;
    for (name, value) in camera_sections(children) {
        insert(summary, name, value)?;
    }
    for (name, value) in safety_sections(cfg, children, rows) {
        insert(summary, name, value)?;
    }
    if let Some(e) = stopped {
        insert(summary, "stopped", json!(e))?;
    }
    if let Some(c) = children.done(PLANT).and_then(|d| d.canopen.as_ref()) {
        let mut v = serde_json::to_value(c).map_err(io::Error::other)?;
        v["drives_stopped_at_s"] = json!(drives_stopped_at_s);
        insert(summary, "canopen", v)?;
    }
    Ok(())
}

/// The `doctor` section: `supervisor doctor`'s one-line verdict of the
/// machine at the run's start, and the checks behind it.
fn doctor_section(d: &Diagnosis) -> Value {
    json!({
        "verdict": d.one_line(),
        "ready": d.ready(),
        "blocked_by": d.named(Verdict::Blocks),
        "degraded_by": d.named(Verdict::Degrades),
    })
}

/// Adds section `name` to the summary.
fn insert(summary: &mut Summary, name: &str, value: impl Serialize) -> io::Result<()> {
    summary
        .insert_section(name, value)
        .map_err(io::Error::other)
}

/// Why the plant stopped before the run's end, if it did: its lost grasp,
/// or every drive in quick stop (at `drives_stopped_at_s`).
fn stop_reason(
    plant_done: Option<&DoneReport>,
    drives_stopped_at_s: Option<f64>,
) -> Option<String> {
    plant_done.and_then(|d| d.grasp_lost.clone()).or_else(|| {
        let reason = plant_done
            .and_then(|d| d.canopen.as_ref())
            .and_then(|c| c.stop_reason.as_deref());
        drives_stopped_at_s.map(|t| {
            format!(
                "every drive was stopped (quick stop) at {t:.3} s: {}",
                reason.unwrap_or("the plant did not report why")
            )
        })
    })
}

/// `fig3.svg`, if a sample was recorded; a figure that cannot be drawn
/// costs only itself.
fn draw_fig3(rows: &[TimeseriesRow], dir: &RunDir) {
    if rows.is_empty() {
        eprintln!("supervisor: no sample was recorded; fig3.svg is not drawn");
    } else if let Err(e) = plot_fig3(rows, &dir.fig3_svg()) {
        eprintln!("supervisor: fig3.svg was not drawn: {e}");
    }
}

/// The plant's hold, the controller's stale estimates, the fault
/// schedule and the delay headroom, as `simulate` reports them (from the `DONE` lines of the
/// plant and of the controller's last incarnation).
fn safety_sections(
    cfg: &StackConfig,
    children: &Children,
    rows: &RowDigest,
) -> Vec<(&'static str, Value)> {
    let period_ns = cfg.control_period_ns();
    let plant = children.done(PLANT).cloned().unwrap_or_default();
    let hold = HoldReport {
        held_samples: plant.held_samples,
        watchdog_trips: plant.watchdog_trips,
        refused_commands: plant.refused_commands,
        clamped_commands: plant.clamped_commands,
        episodes: plant.hold_episodes,
        episodes_total: plant.hold_episodes_total,
    };
    let controller = children.done(CONTROLLER).cloned().unwrap_or_default();
    vec![
        (
            "hold",
            hold_section(&hold, cfg.controller_kind(), period_ns),
        ),
        (
            "stale_estimates",
            stale_section(
                controller.stale_estimate_samples,
                &controller.stale_estimate_episodes,
                controller.stale_estimate_episodes_total,
                period_ns,
            ),
        ),
        ("faults", faults_section(cfg)),
        ("restarts", restarts_section(&children.restarts, rows)),
        ("silences", json!(children.silences)),
        ("delay_headroom", {
            let (ages, with_estimate) = rows.estimate_ages();
            json!(crate::headroom::delay_headroom_of(cfg, ages, with_estimate))
        }),
    ]
}

/// Each restart, with when the restarted process was back in the loop and
/// its downtime (death to first accepted command), from the rows.
fn restarts_section(restarts: &[Restart], rows: &RowDigest) -> Value {
    let entries: Vec<Value> = restarts
        .iter()
        .map(|r| {
            let process = match r.process.as_str() {
                "vision" => FaultProcess::Vision,
                _ => FaultProcess::Controller,
            };
            let back = rows.back_in_loop_at_s(process, r.died_at_run_s);
            let mut v = json!(r);
            v["back_in_loop_at_s"] = json!(back);
            v["downtime_ms"] = json!(back.map(|b| (b - r.died_at_run_s) * 1e3));
            v
        })
        .collect();
    Value::Array(entries)
}

/// The camera's changes and image path, as `simulate` reports them.
fn camera_sections(children: &Children) -> Vec<(&'static str, Value)> {
    let vision_done = children.done(VISION);
    hand_stack::camera::report_sections(
        vision_done.map_or(&[][..], |d| &d.injections[..]),
        vision_done.and_then(|d| d.estimator.as_ref()),
    )
}

/// Writes `dir/NAME.hgrm` for every histogram with samples, and their
/// percentile plot `dir/latency.svg`.
fn write_histograms(dir: &Path, mode: Mode, named: &[(&str, &Histogram<u64>)]) -> io::Result<()> {
    std::fs::create_dir_all(dir)
        .map_err(|e| io::Error::new(e.kind(), format!("cannot create {}: {e}", dir.display())))?;
    let non_empty: Vec<(&str, &Histogram<u64>)> = named
        .iter()
        .filter(|(_, h)| !h.is_empty())
        .map(|(n, h)| (*n, *h))
        .collect();
    for (name, h) in &non_empty {
        let path = dir.join(format!("{name}.hgrm"));
        let file = crate::files::create_new(&path)?;
        write_hgrm(h, io::BufWriter::new(file), 1000.0)?;
    }
    if !non_empty.is_empty() {
        let title = format!("hand stack, {} mode: latency by percentile", mode.as_str());
        if let Err(e) = plot_percentiles(&non_empty, &dir.join("latency.svg"), &title) {
            eprintln!("supervisor: the percentile plot was not drawn: {e}");
        }
    }
    Ok(())
}

/// The `latency` section: every histogram's statistics, by name.
fn latency_section(named: &[(&str, &Histogram<u64>)]) -> io::Result<Value> {
    let mut latency = serde_json::Map::new();
    for (name, h) in named {
        latency.insert(
            (*name).into(),
            serde_json::to_value(HistStats::from_histogram(h)).map_err(io::Error::other)?,
        );
    }
    Ok(Value::Object(latency))
}

/// The `latency_notes` section: what each histogram measures in `mode`.
fn latency_notes(mode: Mode, plant_commands_late: u64) -> Value {
    json!({
        "unit": "ns",
        "sensor_to_actuator": match mode {
            Mode::Realtime => "plant: state k stamped -> the command answering k received",
            Mode::Lockstep => "plant: state k published -> the command answering k received (the round trip of three hand-offs, wall clock)",
        },
        "estimate_age": match mode {
            Mode::Realtime => "controller: command computed -> exposure of the estimate it used (CLOCK_MONOTONIC)",
            Mode::Lockstep => "controller: sample time -> exposure of the estimate it used (simulated time)",
        },
        "wakeup": "real time only: wake-up time minus deadline (controller: minus the state's sample time)",
        "plant_commands_late": plant_commands_late,
    })
}

/// The real-time set-up a child reported in its `READY` line (nothing
/// granted without one).
fn rt_status(ready: Option<&ReadyReport>) -> RtStatus {
    ready.map(|r| r.rt.clone()).unwrap_or_default()
}

/// The `processes` section: each child's exit, real-time set-up, and
/// counters from its telemetry (`procs`, by child index) and its `DONE`
/// line.
fn processes_section(children: &Children, procs: &[ProcessStats; 3]) -> Value {
    let mut processes = serde_json::Map::new();
    for (c, p) in children.iter().zip(procs) {
        let rt = rt_status(c.ready.as_ref());
        let done = c.done.as_ref();
        let d = done.cloned().unwrap_or_default();
        processes.insert(
            c.name().into(),
            json!({
                "pid": c.pid(),
                "exit": exit_text(c.status().as_ref()),
                "fifo_requested": rt.fifo_requested,
                "fifo_granted": rt.fifo_granted,
                "memory_locked": rt.memory_locked,
                "affinity_set": rt.affinity_set,
                "cpu_dma_latency_us": rt.cpu_dma_latency_us,
                "timer_slack_ns": rt.timer_slack_ns,
                "rt_warnings": rt.warnings,
                "telemetry_records": p.records,
                "deadline_misses": p.deadline_misses.max(d.deadline_misses),
                "sequence_gaps": p.sequence_gaps,
                "cycles": d.cycles,
                "heap_allocations_in_cycles": done.map(|d| d.heap_allocations_in_cycles),
                "watchdog_trips": d.watchdog_trips,
                "safe_output_cycles": d.safe_output_cycles,
                "refused_commands": d.refused_commands,
                "inputs_skipped": d.sequence_gaps,
                "reported_done": done.is_some(),
                "cpu_s": d.cpu_s,
            }),
        );
    }
    Value::Object(processes)
}

/// The run's failure when the drives' safety stop ended it (every drive in
/// quick stop at `at_s`): the plant's reason, the drive, and the emergency
/// code where an EMCY caused it. Shaped as a child's failure (`process`,
/// `what`, `at_s`), with no exit code or signal: the plant did not die.
fn drive_stop_failure(canopen: &CanopenDone, at_s: f64) -> Value {
    json!({
        "process": "plant",
        "what": "stopped every drive (quick stop)",
        "exit_code": null,
        "signal": null,
        "at_s": at_s,
        "reason": canopen.stop_reason.as_deref().unwrap_or("the plant did not report why"),
        "node": canopen.stop_node,
        "emergency_code": canopen.stop_emergency_code.map(|c| format!("0x{c:04X}")),
    })
}

/// The `run` section: how the run went as a whole. Its failure is the
/// first child's, else the drives' safety stop (at `drives_stopped_at_s`).
fn run_section(
    cfg: &StackConfig,
    mode: Mode,
    rows: &RowCounts,
    children: &Children,
    end: &RunEnd,
    drives_stopped_at_s: Option<f64>,
) -> Value {
    let drive_stop = children
        .done(PLANT)
        .and_then(|d| d.canopen.as_ref())
        .zip(drives_stopped_at_s)
        .map(|(c, t)| drive_stop_failure(c, t));
    let all_granted = children
        .iter()
        .all(|c| rt_status(c.ready.as_ref()).fifo_granted);
    json!({
        "mode": mode.as_str(),
        "instance": cfg.instance(),
        "samples_expected": rows.expected,
        "rows_written": rows.written,
        "rows_missing": rows.expected.saturating_sub(rows.written),
        "next_row": rows.next_row,
        "plant_state_gaps": rows.plant_state_gaps,
        "timeseries_write_failure": rows.write_failure,
        "realtime_scheduling_granted": all_granted && children.len() == 3,
        "interrupted": end.interrupted.map(signals::signal_name),
        "failure": end.failure.as_ref().map(|f| json!(f)).or(drive_stop),
        "torque_limit_nm": TORQUE_LIMIT_NM,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn an_emergency_stop_is_the_runs_failure_naming_drive_and_code() {
        let c = CanopenDone {
            stop_reason: Some("EMCY from node 3: 0x2310 continuous overcurrent".into()),
            stop_node: Some(3),
            stop_emergency_code: Some(0x2310),
            ..Default::default()
        };
        let f = drive_stop_failure(&c, 1.25);
        assert_eq!(f["process"], "plant");
        assert_eq!(f["node"], 3);
        assert_eq!(f["emergency_code"], "0x2310");
        assert_eq!(f["at_s"], 1.25);
        assert_eq!(
            f["reason"],
            "EMCY from node 3: 0x2310 continuous overcurrent"
        );
        let silent = CanopenDone {
            stop_reason: Some("drive node 4 sent no heartbeat for 120 ms".into()),
            stop_node: Some(4),
            ..Default::default()
        };
        let f = drive_stop_failure(&silent, 0.5);
        assert!(f["emergency_code"].is_null());
        assert_eq!(f["node"], 4);
    }

    #[test]
    fn exit_code_says_how_the_run_ended() {
        let outcome = |failure: bool, stopped: bool, interrupted: Option<i32>| RunOutcome {
            summary: Summary::from_rows(&[], "stp", &control_laws::Trajectory::default(), 1.0, 1.0),
            dir: PathBuf::new(),
            failure: failure.then(|| ChildFailure {
                process: "controller".into(),
                what: "exited".into(),
                exit_code: Some(1),
                signal: None,
                at_s: 0.5,
                stderr_tail: vec![],
            }),
            stopped: stopped.then(|| "grasp lost".into()),
            interrupted,
            histograms: Vec::new(),
            process_cpu_s: Vec::new(),
        };
        assert_eq!(outcome(false, false, None).exit_code(), 0);
        assert_eq!(outcome(true, false, None).exit_code(), 1);
        assert_eq!(outcome(false, true, None).exit_code(), 1);
        assert_eq!(outcome(false, false, Some(libc::SIGINT)).exit_code(), 130);
        assert_eq!(outcome(false, false, Some(libc::SIGTERM)).exit_code(), 143);
        assert_eq!(outcome(true, false, Some(libc::SIGINT)).exit_code(), 1);
    }
}
