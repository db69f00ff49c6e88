//! The files of a run: `timeseries.csv`, `summary.json`, the effective
//! `stack.toml`, and where they go; the rows and summary sections that
//! `simulate` and `run` both write.
//!
//! Rows are SI inside ([`TimeseriesRow`]); the files are in degrees and
//! millimetres, which is what a person reads and what the paper plots.
//! Numbers are written with `{}` (Rust's shortest text that reads back to
//! the same `f64`), so a lockstep run and an in-process run can be compared
//! bit for bit through their CSV files.

use std::fs::File;
use std::io::{self, Write};
use std::path::{Path, PathBuf};

use control_laws::Trajectory;
use hand_model::InitialGrasp;
use serde::{Deserialize, Serialize};

use hand_stack::child::EpisodeReport;
use hand_stack::config::{ControllerKind, StackConfig};
use hand_stack::hold::Source;
use hand_stack::in_process::SampleRecord;

/// The columns of `timeseries.csv`, in order.
pub const TIMESERIES_HEADER: &str = "t_s,theta_o_deg,theta_o_desired_deg,theta_o_measured_deg,\
theta_11_deg,theta_11_desired_deg,theta_21_deg,theta_21_desired_deg,u_11_nm,u_21_nm,\
d_n1_mm,d_n2_mm,d_t1_mm,d_t2_mm,u_12_nm,u_22_nm,vision_delay_ms,estimate_age_ms";

/// One control sample of the closed loop. SI (rad, N·m, m, s) except the
/// vision delay, which is in ms as its name says.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct TimeseriesRow {
    /// Time of the sample, s (the summary uses it; the CSV writes the exact
    /// time from the sample index instead).
    pub t_s: f64,
    /// True object orientation θ_o, rad.
    pub theta_o: f64,
    /// Desired orientation θ_o^d, rad.
    pub theta_o_desired: f64,
    /// The vision estimate of θ_o the controller used, rad.
    pub theta_o_measured: f64,
    /// Index MP joint θ₁₁, rad.
    pub theta_11: f64,
    /// Its set-point θ₁₁^d, rad (NaN for a controller without one).
    pub theta_11_desired: f64,
    /// Thumb MP joint θ₂₁, rad.
    pub theta_21: f64,
    /// Its set-point θ₂₁^d, rad (NaN for a controller without one).
    pub theta_21_desired: f64,
    /// Torque at θ₁₁, N·m.
    pub u_11: f64,
    /// Torque at θ₂₁, N·m.
    pub u_21: f64,
    /// Torque at θ₁₂ (Eq. 12), N·m.
    pub u_12: f64,
    /// Torque at θ₂₂ (Eq. 12), N·m.
    pub u_22: f64,
    /// Normal fingertip deformation d_n1, m.
    pub d_n1: f64,
    /// Normal fingertip deformation d_n2, m.
    pub d_n2: f64,
    /// Tangential fingertip deformation d_t1, m.
    pub d_t1: f64,
    /// Tangential fingertip deformation d_t2, m.
    pub d_t2: f64,
    /// The vision latency setting in force at this sample, ms (what a
    /// delay study or a live injection sets).
    pub vision_delay_ms: f64,
    /// Age of the vision estimate the controller used (time since its
    /// exposure), ms; NaN before the first frame arrives.
    pub estimate_age_ms: f64,
}

/// The row of one sample from what the plant saw at its start and applied
/// over it, and θ_o^d there. `simulate` and the multi-process stack build
/// their rows with this same function, from the records they computed or
/// received. The estimate columns are the fresh command's: a sample on the
/// plant's hold had no controller, so they are NaN there.
pub fn timeseries_row(r: &SampleRecord, theta_o_desired: f64) -> TimeseriesRow {
    let fresh = r.source == Source::Fresh;
    let (obs, u) = (&r.obs, &r.torques);
    TimeseriesRow {
        t_s: r.t_ns as f64 * 1e-9,
        theta_o: obs.object[2],
        theta_o_desired,
        theta_o_measured: if fresh {
            r.info.estimate_theta
        } else {
            f64::NAN
        },
        theta_11: obs.index_joints[0],
        theta_11_desired: r.theta11_desired,
        theta_21: obs.thumb_joints[0],
        theta_21_desired: r.theta21_desired,
        u_11: u.index[0],
        u_21: u.thumb[0],
        u_12: u.index[1],
        u_22: u.thumb[1],
        d_n1: obs.d_n[0],
        d_n2: obs.d_n[1],
        d_t1: obs.d_t[0],
        d_t2: obs.d_t[1],
        vision_delay_ms: r.info.vision_delay_ms,
        estimate_age_ms: match r.info.estimate_age_ns {
            Some(age) if fresh => age as f64 * 1e-6,
            _ => f64::NAN,
        },
    }
}

/// Streams rows to `timeseries.csv`: rows are formatted into a batch,
/// and a batch reaches the file whole (when it grows past
/// [`TimeseriesWriter::BATCH_BYTES`] or at [`TimeseriesWriter::flush`]).
/// The file so ends on a whole row: a supervisor killed mid-run leaves
/// none cut in half, and after a failed write (a full disk) the file is cut
/// back to the last whole batch ([`TimeseriesWriter::cut_to_whole_rows`]).
pub struct TimeseriesWriter<W: Write> {
    inner: W,
    sample_period_ns: u64,
    /// Rows formatted, not yet in the file.
    batch: String,
    rows_in_batch: u64,
    /// Bytes and rows known to be in the file.
    bytes_written: u64,
    rows_written: u64,
}

impl TimeseriesWriter<File> {
    /// Creates `path` anew and writes the header.
    pub fn create(path: &Path, sample_period_ns: u64) -> io::Result<Self> {
        Self::new(crate::files::create_new(path)?, sample_period_ns)
    }

    /// After a failed write: drops the batch, and cuts the file back to its
    /// last whole row (the bytes of a partly written batch go).
    pub fn cut_to_whole_rows(&mut self) -> io::Result<()> {
        self.batch.clear();
        self.rows_in_batch = 0;
        self.inner.set_len(self.bytes_written)
    }
}

impl<W: Write> TimeseriesWriter<W> {
    /// A batch larger than this is handed to the file as the next row
    /// comes.
    pub const BATCH_BYTES: usize = 64 * 1024;

    /// Wraps `inner` and writes the header. `sample_period_ns` turns a
    /// sample index into the time column.
    pub fn new(inner: W, sample_period_ns: u64) -> io::Result<Self> {
        let mut w = Self {
            inner,
            sample_period_ns,
            batch: String::with_capacity(Self::BATCH_BYTES + 512),
            rows_in_batch: 0,
            bytes_written: 0,
            rows_written: 0,
        };
        w.batch.push_str(TIMESERIES_HEADER);
        w.batch.push('\n');
        w.flush()?;
        Ok(w)
    }

    /// The rows known to be in the file.
    pub fn rows_written(&self) -> u64 {
        self.rows_written
    }

    /// Writes sample `index`. The time column is `index · period`, written
    /// as an exact decimal from integers, so that no float drift creeps
    /// into the time axis of a long run.
    pub fn write_row(&mut self, index: u64, row: &TimeseriesRow) -> io::Result<()> {
        let t = exact_seconds(index.saturating_mul(self.sample_period_ns));
        let deg = f64::to_degrees;
        let mm = |m: f64| m * 1e3;
        use std::fmt::Write as _;
        if self.batch.len() > Self::BATCH_BYTES {
            self.flush()?;
        }
        writeln!(
            self.batch,
            "{t},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}",
            deg(row.theta_o),
            deg(row.theta_o_desired),
            deg(row.theta_o_measured),
            deg(row.theta_11),
            deg(row.theta_11_desired),
            deg(row.theta_21),
            deg(row.theta_21_desired),
            row.u_11,
            row.u_21,
            mm(row.d_n1),
            mm(row.d_n2),
            mm(row.d_t1),
            mm(row.d_t2),
            row.u_12,
            row.u_22,
            row.vision_delay_ms,
            row.estimate_age_ms,
        )
        .expect("formatting into a String cannot fail");
        self.rows_in_batch += 1;
        Ok(())
    }

    /// Hands the batch to the file: a supervisor killed after this leaves
    /// these rows behind, and a full disk is known now. After an error the
    /// batch stays (see [`TimeseriesWriter::cut_to_whole_rows`]).
    pub fn flush(&mut self) -> io::Result<()> {
        if self.batch.is_empty() {
            return Ok(());
        }
        self.inner.write_all(self.batch.as_bytes())?;
        self.inner.flush()?;
        self.bytes_written += self.batch.len() as u64;
        self.rows_written += self.rows_in_batch;
        self.batch.clear();
        self.rows_in_batch = 0;
        Ok(())
    }

    /// Writes the last batch and returns the inner writer. Call it: rows
    /// still in the batch are otherwise lost.
    pub fn finish(mut self) -> io::Result<W> {
        self.flush()?;
        Ok(self.inner)
    }
}

/// `ns` as seconds in exact decimal, without trailing zeros: 1_000_000 →
/// `0.001`, 21_000_000_000 → `21`.
pub fn exact_seconds(ns: u64) -> String {
    let (s, frac) = (ns / 1_000_000_000, ns % 1_000_000_000);
    if frac == 0 {
        return s.to_string();
    }
    let digits = format!("{frac:09}");
    format!("{s}.{}", digits.trim_end_matches('0'))
}

/// The run's numbers in one JSON object (`summary.json`).
///
/// Angles in degrees, deformations in mm. `None` (JSON null) where there
/// was no sample to compute a value from (a run that stopped early).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Summary {
    /// Which controller ran (`stp`, `integral`).
    pub controller: String,
    /// Rows seen.
    pub samples: u64,
    /// Simulated time covered: the time of the last row, s.
    pub simulated_s: f64,
    /// Wall-clock time the run took, s.
    pub wall_s: f64,
    /// simulated_s / wall_s (> 1: faster than real time).
    pub realtime_factor: Option<f64>,
    /// |θ_o − θ_o^d| at the last row, degrees.
    pub final_abs_error_deg: Option<f64>,
    /// For each constant segment of the trajectory (the initial hold, each
    /// step, the last one ending at the run's end), the largest
    /// |θ_o − θ_o^d| over its last second, degrees: the steady-state error
    /// the paper's Fig. 3 claims goes to zero. Ramp and sine: one entry,
    /// the last second of the run.
    pub max_abs_error_last_second_of_each_step_deg: Vec<Option<f64>>,
    /// [start, end) of each of those segments, s.
    pub segments_s: Vec<[f64; 2]>,
    /// RMS of θ_o − θ_o^d over the whole run, degrees.
    pub rms_error_deg: Option<f64>,
    /// Smallest normal deformation of either fingertip, mm (the grasp's
    /// margin: it is lost at 0).
    pub min_d_n_mm: Option<f64>,
    /// Smallest |θ₁₁ − θ₁₁^d| after the first step, degrees. Fig. 3 (b): it
    /// never returns to zero because the joint carries the load.
    pub min_abs_joint_error_11_deg: Option<f64>,
    /// Smallest |θ₂₁ − θ₂₁^d| after the first step, degrees (Fig. 3 (c)).
    pub min_abs_joint_error_21_deg: Option<f64>,
    /// Largest |θ₁₁ − θ₁₁^d| after the first step, degrees.
    pub max_abs_joint_error_11_deg: Option<f64>,
    /// Largest |θ₂₁ − θ₂₁^d| after the first step, degrees.
    pub max_abs_joint_error_21_deg: Option<f64>,
    /// Whether a fingertip lost contact (d_n ≤ 0) or the plant said so.
    pub grasp_lost: bool,
    /// When, s.
    pub grasp_lost_at_s: Option<f64>,
    /// Further sections (real-time histograms, benchmark results, ...),
    /// written as top-level keys of the same object.
    #[serde(flatten)]
    pub sections: serde_json::Map<String, serde_json::Value>,
}

impl Summary {
    /// The summary of a complete list of rows (the streaming
    /// [`SummaryBuilder`] does the work).
    pub fn from_rows(
        rows: &[TimeseriesRow],
        controller: &str,
        trajectory: &Trajectory,
        duration_s: f64,
        wall_s: f64,
    ) -> Summary {
        let mut b = SummaryBuilder::new(controller, trajectory, duration_s);
        rows.iter().for_each(|r| b.push(r));
        b.finish(wall_s)
    }

    /// Adds (or replaces) a top-level section, e.g. `"latency"` with the
    /// histograms' statistics.
    pub fn insert_section(&mut self, name: &str, value: impl Serialize) -> serde_json::Result<()> {
        self.sections
            .insert(name.to_string(), serde_json::to_value(value)?);
        Ok(())
    }

    /// Pretty JSON, with a final newline.
    pub fn to_json_string(&self) -> String {
        let mut s = serde_json::to_string_pretty(self)
            .expect("a Summary is plain data: always serialisable");
        s.push('\n');
        s
    }

    /// Writes `summary.json`.
    pub fn write_json(&self, path: &Path) -> io::Result<()> {
        crate::files::write_new(path, self.to_json_string().as_bytes())
    }
}

/// The `initial_grasp` section of `summary.json`: the equilibrium the run
/// started from, and the fingertips' deformation in its first row (`null`
/// without rows).
pub fn initial_grasp_section(
    grasp: &InitialGrasp,
    first_row: Option<&TimeseriesRow>,
) -> serde_json::Value {
    serde_json::json!({
        "theta11_desired_deg": grasp.theta11_desired.to_degrees(),
        "theta21_desired_deg": grasp.theta21_desired.to_degrees(),
        "holding_torque_nm": grasp.holding_torque,
        "d_n_mm": first_row.map(|r| [r.d_n1 * 1e3, r.d_n2 * 1e3]),
    })
}

/// What the plant's command path did in a run, for the `hold` section.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct HoldReport {
    /// Samples on the hold.
    pub held_samples: u64,
    /// Episodes that outlasted the watchdog.
    pub watchdog_trips: u64,
    /// Commands refused (a non-finite torque).
    pub refused_commands: u64,
    /// Commands clamped to the torque limit.
    pub clamped_commands: u64,
    /// The first episodes.
    pub episodes: Vec<EpisodeReport>,
    /// How many there were.
    pub episodes_total: u64,
}

/// The `hold` section: how often and how long the plant held the hand on
/// its own, and what it did then.
pub fn hold_section(h: &HoldReport, kind: ControllerKind, period_ns: u64) -> serde_json::Value {
    serde_json::json!({
        "held_samples": h.held_samples,
        "watchdog_trips": h.watchdog_trips,
        "refused_commands": h.refused_commands,
        "clamped_commands": h.clamped_commands,
        "episodes_total": h.episodes_total,
        "episodes": episodes_json(&h.episodes, period_ns),
        "the_plant_holds_with": match kind {
            ControllerKind::Stp => "the STP controller's joint PD on the held set-points θ11^d, θ21^d (its integrator frozen)",
            ControllerKind::Integral => "the integral controller's last torques",
        },
    })
}

/// The `stale_estimates` section: the samples whose estimate was too old,
/// on which the controller held its integrator.
pub fn stale_section(
    samples: u64,
    episodes: &[EpisodeReport],
    total: u64,
    period_ns: u64,
) -> serde_json::Value {
    serde_json::json!({
        "samples": samples,
        "episodes_total": total,
        "episodes": episodes_json(episodes, period_ns),
    })
}

fn episodes_json(episodes: &[EpisodeReport], period_ns: u64) -> serde_json::Value {
    let s = |samples: u64| samples as f64 * period_ns as f64 * 1e-9;
    serde_json::Value::Array(
        episodes
            .iter()
            .map(|e| {
                serde_json::json!({
                    "start_s": s(e.start_sample),
                    "samples": e.samples,
                    "length_ms": s(e.samples) * 1e3,
                    "cause": e.cause,
                })
            })
            .collect(),
    )
}

/// The `faults` section: the schedule of the run, as configured.
pub fn faults_section(cfg: &StackConfig) -> serde_json::Value {
    serde_json::Value::Array(
        cfg.faults
            .iter()
            .map(|f| {
                serde_json::json!({
                    "at_s": f.at_s,
                    "process": f.process.as_str(),
                    "kind": f.kind.as_str(),
                    "duration_ms": f.duration_ms,
                })
            })
            .collect(),
    )
}

/// Builds a [`Summary`] one row at a time, so the closed loop need not keep
/// the rows (it may still keep them for the plot).
#[derive(Debug, Clone)]
pub struct SummaryBuilder {
    controller: String,
    /// Times at which a new segment begins (the staircase's step times);
    /// a row belongs to segment `#{boundaries ≤ t}`, exactly as
    /// `Trajectory::desired` picks its level (right-continuous).
    boundaries: Vec<f64>,
    /// [start, end) of every segment, the last one ending at the run's end.
    segments: Vec<[f64; 2]>,
    window_max: Vec<Option<f64>>,
    joint_error_from_s: f64,
    samples: u64,
    sum_sq: f64,
    last_abs_error: Option<f64>,
    last_t: f64,
    min_d_n: Option<f64>,
    e11: MinMax,
    e21: MinMax,
    grasp_lost_at_s: Option<f64>,
}

/// Tolerance on the start of a "last second" window, s: far below a sample
/// period, far above the rounding of `k · dt`.
const WINDOW_TOLERANCE_S: f64 = 1e-9;

impl SummaryBuilder {
    /// `duration_s` is the planned length of the run: the last segment ends
    /// there.
    pub fn new(controller: &str, trajectory: &Trajectory, duration_s: f64) -> Self {
        let (boundaries, joint_error_from_s) = match trajectory {
            Trajectory::Staircase {
                levels_rad,
                first_step_s,
                step_period_s,
            } => {
                // The same formula as the controller's step times, so the
                // segments agree with θ_o^d to the last bit.
                let steps: Vec<f64> = (0..levels_rad.len().saturating_sub(1))
                    .map(|k| {
                        if *step_period_s > 0.0 {
                            first_step_s + k as f64 * step_period_s
                        } else {
                            *first_step_s
                        }
                    })
                    .collect();
                let from = steps.first().copied().unwrap_or(0.0);
                (steps, from)
            }
            Trajectory::Ramp { start_s, .. } | Trajectory::Sine { start_s, .. } => {
                (Vec::new(), *start_s)
            }
        };
        let starts = std::iter::once(0.0).chain(boundaries.iter().copied());
        let ends = boundaries
            .iter()
            .copied()
            .chain(std::iter::once(duration_s));
        let segments: Vec<[f64; 2]> = starts
            .zip(ends)
            .map(|(s, e)| [s, e.min(duration_s)])
            .collect();
        Self {
            controller: controller.to_string(),
            window_max: vec![None; segments.len()],
            boundaries,
            segments,
            joint_error_from_s,
            samples: 0,
            sum_sq: 0.0,
            last_abs_error: None,
            last_t: 0.0,
            min_d_n: None,
            e11: MinMax::default(),
            e21: MinMax::default(),
            grasp_lost_at_s: None,
        }
    }

    /// Takes one row into account.
    pub fn push(&mut self, row: &TimeseriesRow) {
        let t = row.t_s;
        let err = (row.theta_o - row.theta_o_desired).to_degrees().abs();
        self.samples += 1;
        self.sum_sq += err * err;
        self.last_abs_error = Some(err);
        self.last_t = t;

        let seg = self.boundaries.partition_point(|&b| b <= t);
        let [_, end] = self.segments[seg];
        if t >= end - 1.0 - WINDOW_TOLERANCE_S {
            max_into(&mut self.window_max[seg], err);
        }

        for d in [row.d_n1, row.d_n2] {
            min_into(&mut self.min_d_n, d * 1e3);
            if d <= 0.0 {
                self.grasp_lost(t);
            }
        }
        if t >= self.joint_error_from_s {
            self.e11
                .push((row.theta_11 - row.theta_11_desired).to_degrees().abs());
            self.e21
                .push((row.theta_21 - row.theta_21_desired).to_degrees().abs());
        }
    }

    /// Records a lost grasp reported by the plant (the first one counts).
    pub fn grasp_lost(&mut self, t_s: f64) {
        self.grasp_lost_at_s.get_or_insert(t_s);
    }

    /// The summary; `wall_s` is how long the run took on the wall clock.
    pub fn finish(self, wall_s: f64) -> Summary {
        // Segments that start at or after the run's end (steps the run never
        // reached) or have no length (a first step at t = 0) are left out.
        let (segments_s, max_abs): (Vec<_>, Vec<_>) = self
            .segments
            .iter()
            .zip(&self.window_max)
            .filter(|([s, e], _)| e > s)
            .map(|(seg, m)| (*seg, *m))
            .unzip();
        let simulated_s = self.last_t;
        Summary {
            controller: self.controller,
            samples: self.samples,
            simulated_s,
            wall_s,
            realtime_factor: (wall_s > 0.0).then(|| simulated_s / wall_s),
            final_abs_error_deg: self.last_abs_error,
            max_abs_error_last_second_of_each_step_deg: max_abs,
            segments_s,
            rms_error_deg: (self.samples > 0).then(|| (self.sum_sq / self.samples as f64).sqrt()),
            min_d_n_mm: self.min_d_n,
            min_abs_joint_error_11_deg: self.e11.min,
            min_abs_joint_error_21_deg: self.e21.min,
            max_abs_joint_error_11_deg: self.e11.max,
            max_abs_joint_error_21_deg: self.e21.max,
            grasp_lost: self.grasp_lost_at_s.is_some(),
            grasp_lost_at_s: self.grasp_lost_at_s,
            sections: serde_json::Map::new(),
        }
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct MinMax {
    min: Option<f64>,
    max: Option<f64>,
}

impl MinMax {
    fn push(&mut self, v: f64) {
        min_into(&mut self.min, v);
        max_into(&mut self.max, v);
    }
}

/// NaN (a controller without a joint set-point) is skipped, not propagated.
fn min_into(slot: &mut Option<f64>, v: f64) {
    if !v.is_nan() {
        *slot = Some(slot.map_or(v, |m| m.min(v)));
    }
}

fn max_into(slot: &mut Option<f64>, v: f64) {
    if !v.is_nan() {
        *slot = Some(slot.map_or(v, |m| m.max(v)));
    }
}

/// A run's output directory and the names of its files.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RunDir {
    /// The directory.
    pub dir: PathBuf,
}

impl RunDir {
    /// Makes `dir` ready for the report of one run
    /// ([`prepare_report_dir`](crate::files::prepare_report_dir)): created
    /// if needed, refused (an `InvalidInput` error) if it cannot hold one,
    /// an earlier report's files removed.
    pub fn create(dir: &Path) -> io::Result<RunDir> {
        crate::files::prepare_report_dir(dir)?;
        Ok(RunDir {
            dir: dir.to_path_buf(),
        })
    }

    /// `timeseries.csv`.
    pub fn timeseries_csv(&self) -> PathBuf {
        self.dir.join("timeseries.csv")
    }

    /// `summary.json`.
    pub fn summary_json(&self) -> PathBuf {
        self.dir.join("summary.json")
    }

    /// `fig3.svg`.
    pub fn fig3_svg(&self) -> PathBuf {
        self.dir.join("fig3.svg")
    }

    /// `config.toml`: the effective configuration of the run.
    pub fn config_toml(&self) -> PathBuf {
        self.dir.join("config.toml")
    }

    /// Writes the effective configuration, so the run can be repeated with
    /// `--config <run dir>/config.toml`.
    pub fn write_config(&self, config: &StackConfig) -> io::Result<()> {
        let path = self.config_toml();
        let text = format!(
            "# Effective configuration of this run: every field, defaults included.\n{}",
            config.to_toml_string()
        );
        crate::files::write_new(&path, text.as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const LEVELS_DEG: [f64; 5] = [0.0, 3.0, 6.0, 2.0, -3.0];
    const TAU: f64 = 0.4;

    /// The paper's staircase at 1 kHz with θ_o approaching each level like
    /// exp(−t/τ), starting 1° off the initial level; d_n, joint errors
    /// synthetic but known.
    fn synthetic_rows(n: u64) -> Vec<TimeseriesRow> {
        let tr = Trajectory::default();
        let steps = [1.0, 6.0, 11.0, 16.0];
        (0..n)
            .map(|k| {
                let t = k as f64 / 1000.0;
                let seg = steps.iter().filter(|&&s| s <= t).count();
                let start = if seg == 0 { 0.0 } else { steps[seg - 1] };
                let from = if seg == 0 { 1.0 } else { LEVELS_DEG[seg - 1] };
                let to = LEVELS_DEG[seg];
                let theta_o = (to + (from - to) * (-(t - start) / TAU).exp()).to_radians();
                let e11 = if t < 1.0 { 0.0 } else { 0.5 + 0.1 * (t - 1.0) };
                TimeseriesRow {
                    t_s: t,
                    theta_o,
                    theta_o_desired: tr.desired(t),
                    theta_o_measured: theta_o,
                    theta_11: -40.0_f64.to_radians() + e11.to_radians(),
                    theta_11_desired: -40.0_f64.to_radians(),
                    theta_21: -40.0_f64.to_radians() - 0.25_f64.to_radians(),
                    theta_21_desired: -40.0_f64.to_radians(),
                    d_n1: 1e-3 - 1e-6 * t,
                    d_n2: 2e-3,
                    ..TimeseriesRow::default()
                }
            })
            .collect()
    }

    fn abs_err_deg(r: &TimeseriesRow) -> f64 {
        (r.theta_o - r.theta_o_desired).to_degrees().abs()
    }

    /// The largest error over rows whose integer index lies in [lo, hi).
    fn max_over(rows: &[TimeseriesRow], lo: usize, hi: usize) -> f64 {
        rows[lo..hi]
            .iter()
            .map(abs_err_deg)
            .fold(f64::MIN, f64::max)
    }

    #[test]
    fn csv_header_and_rows_are_exact() {
        let mut w = TimeseriesWriter::new(Vec::new(), 1_000_000).unwrap();
        let row = TimeseriesRow {
            t_s: 1.234,
            theta_o: 3.0_f64.to_radians(),
            theta_o_desired: 0.1,
            theta_o_measured: -1e-7,
            theta_11: -40.0_f64.to_radians(),
            theta_11_desired: f64::NAN,
            theta_21: 0.3,
            theta_21_desired: 1.0 / 3.0,
            u_11: -0.123456789,
            u_21: 2.5,
            u_12: 1e-20,
            u_22: -7.0,
            d_n1: 0.000015468,
            d_n2: 1e-3,
            d_t1: -2e-6,
            d_t2: 0.0,
            vision_delay_ms: 100.0,
            estimate_age_ms: 100.5,
        };
        w.write_row(1234, &row).unwrap();
        w.write_row(0, &row).unwrap();
        w.write_row(21_000, &row).unwrap();
        let text = String::from_utf8(w.finish().unwrap()).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4);
        assert!(lines[0].starts_with(
            "t_s,theta_o_deg,theta_o_desired_deg,theta_o_measured_deg,theta_11_deg,theta_11_desired_deg,\
theta_21_deg,theta_21_desired_deg,u_11_nm,u_21_nm,d_n1_mm,d_n2_mm,d_t1_mm,d_t2_mm"
        ));
        assert!(lines[0].ends_with(",u_12_nm,u_22_nm,vision_delay_ms,estimate_age_ms"));
        let cols: Vec<&str> = lines[1].split(',').collect();
        assert_eq!(cols.len(), lines[0].split(',').count());
        assert_eq!(cols[0], "1.234");
        assert_eq!(lines[2].split(',').next(), Some("0"));
        assert_eq!(lines[3].split(',').next(), Some("21"));
        // Bit-faithful: every value reads back to exactly what was meant.
        let expected = [
            row.theta_o.to_degrees(),
            row.theta_o_desired.to_degrees(),
            row.theta_o_measured.to_degrees(),
            row.theta_11.to_degrees(),
            f64::NAN,
            row.theta_21.to_degrees(),
            row.theta_21_desired.to_degrees(),
            row.u_11,
            row.u_21,
            row.d_n1 * 1e3,
            row.d_n2 * 1e3,
            row.d_t1 * 1e3,
            row.d_t2 * 1e3,
            row.u_12,
            row.u_22,
            row.vision_delay_ms,
            row.estimate_age_ms,
        ];
        for (i, (col, want)) in cols[1..].iter().zip(expected).enumerate() {
            let got: f64 = col.parse().unwrap();
            assert!(
                got.to_bits() == want.to_bits() || (got.is_nan() && want.is_nan()),
                "column {}: {col} vs {want}",
                i + 1
            );
        }
        assert_eq!(cols[5], "NaN");
        assert_eq!(cols[8], "-0.123456789");
        assert_eq!(cols[16], "100");
        assert_eq!(cols[17], "100.5");
    }

    #[test]
    fn exact_seconds_from_integers() {
        assert_eq!(exact_seconds(0), "0");
        assert_eq!(exact_seconds(1_000_000), "0.001");
        assert_eq!(exact_seconds(3 * 33_333_333), "0.099999999");
        assert_eq!(exact_seconds(20_999_000_000), "20.999");
        assert_eq!(exact_seconds(21_000_000_000), "21");
        assert_eq!(exact_seconds(1), "0.000000001");
    }

    #[test]
    fn per_segment_maxima_over_each_last_second() {
        let rows = synthetic_rows(21_001); // t = 0 .. 21 s inclusive
        let s = Summary::from_rows(&rows, "stp", &Trajectory::default(), 21.0, 2.0);
        assert_eq!(
            s.segments_s,
            vec![
                [0.0, 1.0],
                [1.0, 6.0],
                [6.0, 11.0],
                [11.0, 16.0],
                [16.0, 21.0]
            ]
        );
        // Windows by integer index: [end − 1 s, end), the last one up to and
        // including the run's end.
        let expected = [
            max_over(&rows, 0, 1000),
            max_over(&rows, 5000, 6000),
            max_over(&rows, 10_000, 11_000),
            max_over(&rows, 15_000, 16_000),
            max_over(&rows, 20_000, 21_001),
        ];
        let got: Vec<f64> = s
            .max_abs_error_last_second_of_each_step_deg
            .iter()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(got, expected);
        // The error decays monotonically, so each maximum sits at the
        // window's first sample: e.g. the initial hold starts 1° off.
        assert_eq!(got[0], 1.0);
        assert_eq!(got[1], abs_err_deg(&rows[5000]));
        let step2 = (LEVELS_DEG[2] - LEVELS_DEG[1]).abs();
        assert!(
            (got[2] - step2 * (-4.0 / TAU).exp()).abs() < 1e-12,
            "{}",
            got[2]
        );
        assert_eq!(s.final_abs_error_deg, Some(abs_err_deg(&rows[21_000])));
        let rms =
            (rows.iter().map(|r| abs_err_deg(r).powi(2)).sum::<f64>() / rows.len() as f64).sqrt();
        assert_eq!(s.rms_error_deg, Some(rms));
        assert_eq!(s.samples, 21_001);
        assert_eq!(s.simulated_s, 21.0);
        assert_eq!(s.realtime_factor, Some(10.5));
        // d_n1 decreases linearly: its minimum is at the end.
        assert_eq!(s.min_d_n_mm, Some((1e-3 - 1e-6 * 21.0) * 1e3));
        assert!(!s.grasp_lost);
        // Joint errors only after the first step: θ₁₁'s is 0 before 1 s.
        let e11 = |t: f64| {
            ((-40.0_f64.to_radians() + (0.5 + 0.1 * (t - 1.0)).to_radians())
                - (-40.0_f64.to_radians()))
            .to_degrees()
        };
        assert_eq!(s.min_abs_joint_error_11_deg, Some(e11(1.0)));
        assert!((s.max_abs_joint_error_11_deg.unwrap() - 2.5).abs() < 1e-9);
        assert!((s.min_abs_joint_error_21_deg.unwrap() - 0.25).abs() < 1e-12);
    }

    #[test]
    fn a_shorter_run_truncates_the_segments() {
        let rows = synthetic_rows(8_001);
        let s = Summary::from_rows(&rows, "stp", &Trajectory::default(), 8.0, 0.0);
        assert_eq!(s.segments_s, vec![[0.0, 1.0], [1.0, 6.0], [6.0, 8.0]]);
        let got: Vec<f64> = s
            .max_abs_error_last_second_of_each_step_deg
            .iter()
            .map(|m| m.unwrap())
            .collect();
        assert_eq!(
            got,
            [
                max_over(&rows, 0, 1000),
                max_over(&rows, 5000, 6000),
                max_over(&rows, 7000, 8001)
            ]
        );
        assert_eq!(s.realtime_factor, None);
        // A run that stopped early leaves the unreached windows empty.
        let s = Summary::from_rows(&rows[..3000], "stp", &Trajectory::default(), 8.0, 1.0);
        assert_eq!(
            s.max_abs_error_last_second_of_each_step_deg,
            vec![Some(1.0), None, None]
        );
    }

    #[test]
    fn ramp_and_sine_use_the_last_second_of_the_run() {
        let tr = Trajectory::Ramp {
            start_rad: 0.0,
            end_rad: 0.05,
            start_s: 0.5,
            rate_rad_per_s: 0.1,
        };
        let rows: Vec<TimeseriesRow> = (0..=3000)
            .map(|k| {
                let t = k as f64 / 1000.0;
                TimeseriesRow {
                    t_s: t,
                    theta_o: tr.desired(t) + 1e-3 * t,
                    theta_o_desired: tr.desired(t),
                    theta_11_desired: f64::NAN,
                    theta_21_desired: 0.0,
                    d_n1: 1e-3,
                    d_n2: 1e-3,
                    ..Default::default()
                }
            })
            .collect();
        let s = Summary::from_rows(&rows, "integral", &tr, 3.0, 1.0);
        assert_eq!(s.segments_s, vec![[0.0, 3.0]]);
        assert_eq!(
            s.max_abs_error_last_second_of_each_step_deg,
            vec![Some(max_over(&rows, 2000, 3001))]
        );
        assert_eq!(s.controller, "integral");
        // NaN set-points (no joint set-point in Eq. 12) are skipped.
        assert_eq!(s.min_abs_joint_error_11_deg, None);
        assert_eq!(s.max_abs_joint_error_11_deg, None);
        assert_eq!(s.min_abs_joint_error_21_deg, Some(0.0));
    }

    #[test]
    fn grasp_loss_is_reported_once_at_its_first_time() {
        let mut rows = synthetic_rows(3000);
        rows[2000].d_n2 = 0.0;
        rows[2500].d_n1 = -1e-6;
        let s = Summary::from_rows(&rows, "stp", &Trajectory::default(), 21.0, 1.0);
        assert!(s.grasp_lost);
        assert_eq!(s.grasp_lost_at_s, Some(2.0));
        assert_eq!(s.min_d_n_mm, Some(-1e-3));
        let mut b = SummaryBuilder::new("stp", &Trajectory::default(), 21.0);
        b.push(&rows[0]);
        b.grasp_lost(0.25);
        b.grasp_lost(0.5);
        assert_eq!(b.finish(1.0).grasp_lost_at_s, Some(0.25));
    }

    #[test]
    fn json_has_every_field_and_the_extra_sections() {
        let rows = synthetic_rows(2000);
        let mut s = Summary::from_rows(&rows, "stp", &Trajectory::default(), 21.0, 1.0);
        s.insert_section("latency", serde_json::json!({"p99_ns": 1234}))
            .unwrap();
        let text = s.to_json_string();
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        for key in [
            "final_abs_error_deg",
            "max_abs_error_last_second_of_each_step_deg",
            "rms_error_deg",
            "min_d_n_mm",
            "min_abs_joint_error_11_deg",
            "min_abs_joint_error_21_deg",
            "max_abs_joint_error_11_deg",
            "max_abs_joint_error_21_deg",
            "simulated_s",
            "wall_s",
            "realtime_factor",
            "controller",
            "grasp_lost",
            "grasp_lost_at_s",
        ] {
            assert!(v.get(key).is_some(), "{key} missing from {text}");
        }
        assert_eq!(v["latency"]["p99_ns"], 1234);
        assert_eq!(v["grasp_lost_at_s"], serde_json::Value::Null);
        assert_eq!(
            v["max_abs_error_last_second_of_each_step_deg"][2],
            serde_json::Value::Null
        );
        let back: Summary = serde_json::from_str(&text).unwrap();
        assert_eq!(back, s);
    }

    #[test]
    fn run_dir_writes_files() {
        let dir =
            std::env::temp_dir().join(format!("supervisor-report-test-{}", std::process::id()));
        let run = RunDir::create(&dir).unwrap();
        run.write_config(&StackConfig::default()).unwrap();
        let back = StackConfig::load(Some(&run.config_toml())).unwrap();
        assert_eq!(back.hand_params(), StackConfig::default().hand_params());
        let mut w = TimeseriesWriter::create(&run.timeseries_csv(), 1_000_000).unwrap();
        for (k, r) in synthetic_rows(10).iter().enumerate() {
            w.write_row(k as u64, r).unwrap();
        }
        w.finish().unwrap();
        let csv = std::fs::read_to_string(run.timeseries_csv()).unwrap();
        assert_eq!(csv.lines().count(), 11);
        assert_eq!(
            csv.lines().nth(10).unwrap().split(',').next(),
            Some("0.009")
        );
        let s = Summary::from_rows(
            &synthetic_rows(10),
            "stp",
            &Trajectory::default(),
            21.0,
            1.0,
        );
        s.write_json(&run.summary_json()).unwrap();
        assert!(std::fs::read_to_string(run.summary_json())
            .unwrap()
            .contains("\"controller\": \"stp\""));
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
