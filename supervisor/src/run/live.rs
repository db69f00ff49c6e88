//! What a running stack shows its live viewers (`supervisor top`): the
//! supervisor's aggregates, published once a second on
//! `<instance>/supervisor/aggregates`, and once more with the report's own
//! figures once the report is written; and the one-second interval
//! histograms behind them, which also become `histograms/NAME.hlog` and
//! `histograms/latency_per_second.svg`.
//!
//! Publishing is a copy into shared memory once a second from the
//! supervisor's own loop: no real-time process does anything more for a
//! viewer, and viewers only poll (no event listener, so no notification).

use std::cell::Cell;
use std::io::Write;
use std::os::fd::{AsFd, AsRawFd, OwnedFd, RawFd};
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant, SystemTime};

use hand_bus::{
    Bus, BusError, HistogramAggregate, ProcessAggregate, Publisher, StackAggregates,
    AGGREGATE_HISTOGRAMS,
};
use hand_stack::config::{ControllerKind, Mode, StackConfig};
use hand_stack::prediction::predict;

use super::children::{Children, PLANT};
use super::recorder::{Histograms, Recorder};
use crate::histogram::HistStats;
use crate::interval::{IntervalLogFile, WindowedRecorder};

/// How often the aggregates are published while the run records.
pub const PUBLISH_PERIOD: Duration = Duration::from_secs(1);

/// What the run does once its report is written, for its viewers.
#[derive(Debug, Clone, Default)]
pub enum Linger {
    /// Exit at once.
    #[default]
    No,
    /// Keep the final aggregates published this long (or until SIGINT or
    /// SIGTERM), so a viewer reads the report's figures.
    For(Duration),
    /// Keep them published until the view that `run --top` started is
    /// closed.
    UntilViewerQuits(Arc<Viewer>),
}

/// The view `supervisor run --top` starts on its own terminal: a child
/// `supervisor top` process. While it owns the terminal the supervisor's
/// own lines go to a log file (they would tear the view); they come back
/// to the terminal as soon as the view is closed, and the run goes on.
#[derive(Debug)]
pub struct Viewer {
    pid: u32,
    saved: Mutex<Option<(OwnedFd, OwnedFd)>>,
}

impl Viewer {
    /// Starts `supervisor top --instance INSTANCE` (this executable) on the
    /// terminal and sends this process's stdout and stderr into `log`.
    pub fn start(instance: &str, log: &Path) -> std::io::Result<Viewer> {
        let exe = std::env::current_exe()?;
        let _ = std::fs::remove_file(log);
        let log_file = crate::files::create_new(log)?;
        let child = std::process::Command::new(exe)
            .args(["top", "--instance", instance, "--wait-s", "120"])
            .spawn()?;
        let out = std::io::stdout().as_fd().try_clone_to_owned()?;
        let err = std::io::stderr().as_fd().try_clone_to_owned()?;
        let _ = std::io::stdout().flush();
        redirect(log_file.as_raw_fd(), 1)?;
        redirect(log_file.as_raw_fd(), 2)?;
        Ok(Viewer {
            pid: child.id(),
            saved: Mutex::new(Some((out, err))),
        })
    }

    /// Whether the view was closed; once it is, the terminal is ours again.
    pub fn closed(&self) -> bool {
        if self.saved.lock().map_or(true, |s| s.is_none()) {
            return true;
        }
        if child_exited(self.pid) {
            self.restore();
            return true;
        }
        false
    }

    /// Closes the view (SIGTERM; it restores the terminal) and takes the
    /// terminal back, e.g. when the run was refused.
    pub fn close(&self) {
        if !self.closed() {
            if let Ok(pid) = libc::pid_t::try_from(self.pid) {
                // SAFETY: kill and waitpid on our own child's pid; no memory
                // is handed over besides the local `status`.
                unsafe {
                    libc::kill(pid, libc::SIGTERM);
                    let mut status = 0;
                    libc::waitpid(pid, &mut status, 0);
                }
            }
            self.restore();
        }
    }

    fn restore(&self) {
        let Ok(mut saved) = self.saved.lock() else {
            return;
        };
        if let Some((out, err)) = saved.take() {
            let _ = std::io::stdout().flush();
            let _ = redirect(out.as_raw_fd(), 1);
            let _ = redirect(err.as_raw_fd(), 2);
        }
    }
}

/// Points descriptor `to` at what `from` refers to.
fn redirect(from: RawFd, to: RawFd) -> std::io::Result<()> {
    // SAFETY: dup2 on two descriptors this process holds open; it touches
    // no memory.
    if unsafe { libc::dup2(from, to) } < 0 {
        return Err(std::io::Error::last_os_error());
    }
    Ok(())
}

/// The run's live side: the aggregates publisher and the interval logs'
/// directory.
pub(super) struct Live {
    publisher: Publisher<StackAggregates>,
    histograms_dir: PathBuf,
    seq: Cell<u64>,
    next_publish: Cell<Instant>,
    loop_gain_per_s: f64,
    predicted_critical_delay_ms: f64,
    duration_ns: u64,
    controller: u32,
}

impl Live {
    /// Opens the aggregates topic of `bus`; the logs go into
    /// `histograms_dir`.
    pub(super) fn open(
        bus: &Bus,
        cfg: &StackConfig,
        histograms_dir: PathBuf,
    ) -> Result<Self, BusError> {
        let k = predict(cfg, cfg.controller_kind())
            .ok()
            .map_or(f64::NAN, |p| p.loop_gain_per_s);
        Ok(Self {
            publisher: bus.publisher(&bus.names().supervisor_aggregates())?,
            histograms_dir,
            seq: Cell::new(0),
            next_publish: Cell::new(Instant::now()),
            loop_gain_per_s: k,
            predicted_critical_delay_ms: std::f64::consts::FRAC_PI_2 / k * 1e3,
            duration_ns: (cfg.duration_s() * 1e9) as u64,
            controller: match cfg.controller_kind() {
                ControllerKind::Stp => 0,
                ControllerKind::Integral => 1,
            },
        })
    }

    /// At the run's start (its second 0 begins `lead` from now): every
    /// histogram's intervals go into `histograms/NAME.hlog` from now on.
    pub(super) fn open_interval_logs(&self, rec: &mut Recorder, lead: Duration) {
        let start = SystemTime::now() + lead;
        for (name, w) in rec.hist.windowed_mut() {
            let path = self.histograms_dir.join(format!("{name}.hlog"));
            w.log_into(IntervalLogFile::new(path, name, start));
        }
    }

    /// Publishes the aggregates if a period has passed since the last.
    pub(super) fn tick(&self, rec: &Recorder, children: &Children, linger: &Linger) {
        let now = Instant::now();
        if now < self.next_publish.get() {
            return;
        }
        self.next_publish.set(now + PUBLISH_PERIOD);
        if let Linger::UntilViewerQuits(v) = linger {
            // The view closed mid-run: its lines are the terminal's again.
            v.closed();
        }
        let snapshot = self.snapshot(rec, children, StackAggregates::PHASE_RUNNING);
        self.publish(snapshot);
    }

    /// The aggregates as `rec` and `children` have them now.
    pub(super) fn snapshot(
        &self,
        rec: &Recorder,
        children: &Children,
        phase: u32,
    ) -> StackAggregates {
        let last = rec.rows.last();
        StackAggregates {
            seq: 0,
            // The plant's last states come after the run's end.
            run_time_ns: ((rec.run_time_s() * 1e9) as u64).min(self.duration_ns),
            duration_ns: self.duration_ns,
            rows_written: rec.rows.len(),
            processes: process_aggregates(rec, children, phase),
            histograms: histogram_aggregates(&rec.hist),
            vision_delay_ms: last.map_or(f64::NAN, |r| r.vision_delay_ms),
            estimate_age_ms: last.map_or(f64::NAN, |r| r.estimate_age_ms),
            loop_gain_per_s: self.loop_gain_per_s,
            predicted_critical_delay_ms: self.predicted_critical_delay_ms,
            phase,
            mode: match rec.mode {
                Mode::Realtime => 0,
                Mode::Lockstep => 1,
            },
            controller: self.controller,
            reserved: 0,
        }
    }

    /// Publishes `snapshot` under the next sequence number.
    pub(super) fn publish(&self, mut snapshot: StackAggregates) {
        snapshot.seq = self.seq.get() + 1;
        self.seq.set(snapshot.seq);
        if let Err(e) = self.publisher.publish(snapshot) {
            eprintln!("supervisor: the live aggregates were not published: {e}");
        }
    }

    /// Publishes the final snapshot and keeps it published as `linger`
    /// says; a stop signal ends the wait.
    pub(super) fn linger(&self, last: StackAggregates, linger: &Linger) {
        self.publish(last);
        let until = match linger {
            Linger::No => return,
            Linger::For(d) => Some(Instant::now() + *d),
            Linger::UntilViewerQuits(_) => None,
        };
        loop {
            if hand_stack::signals::stop_requested() {
                return;
            }
            if until.is_some_and(|u| Instant::now() >= u) {
                return;
            }
            if let Linger::UntilViewerQuits(v) = linger {
                if v.closed() {
                    return;
                }
            }
            // A viewer attaching now gets the snapshot as history.
            let _ = self.publisher.update_connections();
            std::thread::sleep(Duration::from_millis(20));
        }
    }
}

/// Whether our child `pid` has exited (and reaps it).
fn child_exited(pid: u32) -> bool {
    let Ok(pid) = libc::pid_t::try_from(pid) else {
        return true;
    };
    let mut status = 0;
    // SAFETY: waitpid with WNOHANG on our own child only reads its status
    // into `status`, a valid local.
    let r = unsafe { libc::waitpid(pid, &mut status, libc::WNOHANG) };
    r != 0
}

/// Each child as the supervisor knows it; the final snapshot takes the
/// figures the report takes from the children's `DONE` lines.
fn process_aggregates(rec: &Recorder, children: &Children, phase: u32) -> [ProcessAggregate; 3] {
    let mut out = [ProcessAggregate::default(); 3];
    for (i, (c, p)) in children.iter().zip(&rec.procs).enumerate().take(3) {
        let done = c.done.as_ref();
        let name = c.name();
        let silent = children
            .silences
            .iter()
            .any(|s| s.process == name && s.to_s.is_none());
        let state = if phase == StackAggregates::PHASE_FINISHED {
            ProcessAggregate::STATE_STOPPED
        } else if c.status().is_some() {
            ProcessAggregate::STATE_DOWN
        } else if silent {
            ProcessAggregate::STATE_SILENT
        } else if c.ready.is_some() {
            ProcessAggregate::STATE_RUNNING
        } else {
            ProcessAggregate::STATE_STARTING
        };
        let plant = i == PLANT;
        out[i] = ProcessAggregate {
            state,
            fifo_granted: u32::from(c.ready.as_ref().is_some_and(|r| r.rt.fifo_granted)),
            cycles: p.records,
            deadline_misses: p.deadline_misses.max(done.map_or(0, |d| d.deadline_misses)),
            sequence_gaps: p.sequence_gaps,
            restarts: children
                .restarts
                .iter()
                .filter(|r| r.process == name)
                .count() as u64,
            watchdog_trips: if plant { rec.watchdog_trips() } else { 0 },
            hold_episodes: match (plant, done) {
                (false, _) => 0,
                (true, Some(d)) => d.hold_episodes_total,
                (true, None) => rec.holds.episodes(),
            },
            silences: children
                .silences
                .iter()
                .filter(|s| s.process == name)
                .count() as u64,
        };
    }
    out
}

/// Every histogram since the start and over its newest closed second.
fn histogram_aggregates(hist: &Histograms) -> [HistogramAggregate; 8] {
    let windowed = hist.windowed();
    core::array::from_fn(|i| aggregate_of(windowed[i]))
}

fn aggregate_of(w: &WindowedRecorder) -> HistogramAggregate {
    let total = HistStats::from_histogram(w.histogram());
    let last = w.intervals().last_closed().copied().unwrap_or_default();
    HistogramAggregate {
        count: total.count,
        p50_ns: total.p50_ns,
        p99_ns: total.p99_ns,
        max_ns: total.max_ns,
        last_second: last.second,
        last_count: last.count,
        last_p50_ns: last.p50_ns,
        last_p99_ns: last.p99_ns,
        last_max_ns: last.max_ns,
    }
}

/// Closes every histogram's open interval and its log (warning of a log
/// that could not be written), then draws the per-second plot into
/// `dir/latency_per_second.svg`.
pub(super) fn finish_intervals(hist: &mut Histograms, dir: &Path, mode: Mode) {
    for (name, w) in hist.windowed_mut() {
        if let Err(e) = w.finish() {
            eprintln!("supervisor: {name}.hlog is incomplete: {e}");
        }
    }
    let series: Vec<(&str, &[crate::interval::IntervalStats])> = AGGREGATE_HISTOGRAMS
        .iter()
        .zip(hist.windowed())
        .map(|(n, w)| (*n, w.intervals().closed()))
        .filter(|(_, c)| !c.is_empty())
        .collect();
    if series.is_empty() {
        return;
    }
    if let Err(e) = std::fs::create_dir_all(dir) {
        eprintln!("supervisor: cannot create {}: {e}", dir.display());
        return;
    }
    let title = format!(
        "hand stack, {} mode: latency per second of the run",
        mode.as_str()
    );
    if let Err(e) =
        crate::interval_plot::plot_per_second(&series, &dir.join("latency_per_second.svg"), &title)
    {
        eprintln!("supervisor: latency_per_second.svg was not drawn: {e}");
    }
}
