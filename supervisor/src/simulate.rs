//! `supervisor simulate`: plant, camera and controller closed in one
//! process, in simulated time, as fast as the machine allows.

use crate::plot::{plot_fig3, PlotError};
use crate::report::{
    faults_section, hold_section, initial_grasp_section, stale_section, timeseries_row, HoldReport,
    RunDir, Summary, SummaryBuilder, TimeseriesRow, TimeseriesWriter,
};
use hand_model::{GraspError, ModelError};
use hand_stack::camera::report_sections;
use hand_stack::child::EpisodeReport;
use hand_stack::closed_loop::StartPoint;
use hand_stack::config::StackConfig;
use hand_stack::hold::loss_message;
use hand_stack::in_process::InProcessLoop;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why a simulation could not run or could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
    /// `--out` cannot hold a report (exit code 2: nothing ran).
    #[error("{0}")]
    OutDir(std::io::Error),
    /// No initial grasp exists for this configuration.
    #[error("{0}")]
    Grasp(#[from] GraspError),
    /// Writing the report failed.
    #[error("{0}")]
    Io(#[from] std::io::Error),
    /// Drawing the plot failed.
    #[error("{0}")]
    Plot(#[from] PlotError),
}

/// What a finished simulation produced.
#[derive(Debug, Clone)]
pub struct SimulateReport {
    /// The run's numbers, as written to `summary.json`.
    pub summary: Summary,
    /// The run's directory.
    pub dir: PathBuf,
    /// Why the run stopped early, if it did (the report is still written).
    pub stopped: Option<ModelError>,
}

/// Runs the closed loop of `cfg` (with its `[[faults]]` schedule) and
/// writes the run's files into `out`: `timeseries.csv`, `summary.json`,
/// `fig3.svg`, `config.toml`.
pub fn simulate(cfg: &StackConfig, out: &Path) -> Result<SimulateReport, SimError> {
    let dir = RunDir::create(out).map_err(SimError::OutDir)?;
    dir.write_config(cfg)?;
    let start = StartPoint::new(cfg)?;
    let mut run = InProcessLoop::new(cfg, &start);
    let period_ns = cfg.control_period_ns();
    let samples = cfg.total_samples();
    let trajectory = cfg.trajectory();
    let mut writer = TimeseriesWriter::create(&dir.timeseries_csv(), period_ns)?;
    let mut summary = SummaryBuilder::new(
        cfg.controller_kind().as_str(),
        &trajectory,
        cfg.duration_s(),
    );
    // Reserve for up to ten minutes; longer runs grow as they go.
    let mut rows = Vec::with_capacity(samples.min(600_000) as usize);
    let mut stopped = None;

    let wall = Instant::now();
    for k in 0..samples {
        let (record, lost) = run.step(k);
        let row = timeseries_row(&record, trajectory.desired(record.t_ns as f64 * 1e-9));
        writer.write_row(k, &row)?;
        summary.push(&row);
        rows.push(row);
        if let Some(e) = lost {
            summary.grasp_lost((k + 1) as f64 * period_ns as f64 * 1e-9);
            stopped = Some(e);
            break;
        }
    }
    writer.finish()?;
    let wall_s = wall.elapsed().as_secs_f64();
    let summary = sections(
        cfg,
        &start,
        &run,
        summary.finish(wall_s),
        &rows,
        stopped.as_ref(),
    )?;
    summary.write_json(&dir.summary_json())?;
    plot_fig3(&rows, &dir.fig3_svg())?;
    Ok(SimulateReport {
        summary,
        dir: dir.dir,
        stopped,
    })
}

/// The summary's sections beside the numbers of the rows: the camera,
/// the initial grasp, the hold and the stale estimates, the faults, why
/// the run stopped.
fn sections(
    cfg: &StackConfig,
    start: &StartPoint,
    run: &InProcessLoop,
    mut summary: Summary,
    rows: &[TimeseriesRow],
    stopped: Option<&ModelError>,
) -> Result<Summary, std::io::Error> {
    let period_ns = cfg.control_period_ns();
    let camera = run.camera();
    let counters = camera.counters();
    let path = run.command_path();
    let (episodes, episodes_total) = path.episodes();
    let hold = HoldReport {
        held_samples: path.held_samples(),
        watchdog_trips: path.watchdog_trips(),
        refused_commands: path.refused(),
        clamped_commands: path.clamped(),
        episodes: episodes.iter().map(EpisodeReport::from).collect(),
        episodes_total,
    };
    let stale = run.controller().stale_estimates();
    let (stale_episodes, stale_total) = stale.list();
    let stale_episodes: Vec<EpisodeReport> = stale_episodes.iter().map(Into::into).collect();
    let mut named = vec![
        (
            "vision",
            serde_json::json!({
                "frames_captured": counters.captured,
                "frames_dropped": counters.dropped,
                "frames_delivered": counters.delivered,
                "frames_superseded": counters.superseded,
            }),
        ),
        (
            "initial_grasp",
            initial_grasp_section(&start.grasp, rows.first()),
        ),
        (
            "hold",
            hold_section(&hold, cfg.controller_kind(), period_ns),
        ),
        (
            "stale_estimates",
            stale_section(stale.samples(), &stale_episodes, stale_total, period_ns),
        ),
        ("faults", faults_section(cfg)),
        (
            "delay_headroom",
            serde_json::to_value(crate::headroom::delay_headroom(cfg, rows))?,
        ),
    ];
    named.extend(report_sections(
        camera.injections(),
        camera.estimator_report().as_ref(),
    ));
    if let Some(e) = stopped {
        let k = (rows.len() as u64).saturating_sub(1);
        let message = loss_message(e, run.command_path(), k, period_ns);
        named.push(("stopped", serde_json::json!(message)));
    }
    for (name, value) in named {
        summary
            .insert_section(name, value)
            .map_err(std::io::Error::other)?;
    }
    Ok(summary)
}
