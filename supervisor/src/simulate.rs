//! `supervisor simulate`: plant, camera and controller closed in one
//! process, in simulated time, as fast as the machine allows.

use crate::plot::{plot_fig3, PlotError};
use crate::report::{
    initial_grasp_section, timeseries_row, RunDir, Summary, SummaryBuilder, TimeseriesWriter,
};
use hand_model::{GraspError, ModelError};
use hand_stack::camera::{report_sections, Camera};
use hand_stack::closed_loop::{ControllerSim, JointReading, PlantSim, StartPoint};
use hand_stack::config::StackConfig;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// Why a simulation could not run or could not be written.
#[derive(Debug, thiserror::Error)]
pub enum SimError {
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

/// Runs the closed loop of `cfg` and writes the run's files into `out`:
/// `timeseries.csv`, `summary.json`, `fig3.svg`, `config.toml`.
pub fn simulate(cfg: &StackConfig, out: &Path) -> Result<SimulateReport, SimError> {
    let dir = RunDir::create(out)?;
    dir.write_config(cfg)?;
    let start = StartPoint::new(cfg)?;
    let mut plant = PlantSim::new(cfg, &start);
    let mut camera = Camera::new(cfg);
    let mut controller = ControllerSim::new(cfg, &start);
    let period_ns = cfg.control_period_ns();
    let samples = cfg.total_samples();
    let mut writer = TimeseriesWriter::create(&dir.timeseries_csv(), period_ns)?;
    let mut summary = SummaryBuilder::new(
        cfg.controller_kind().as_str(),
        controller.trajectory(),
        cfg.duration_s(),
    );
    // Reserve for up to ten minutes; longer runs grow as they go.
    let mut rows = Vec::with_capacity(samples.min(600_000) as usize);
    let mut stopped = None;

    let wall = Instant::now();
    for k in 0..samples {
        let t_ns = k * period_ns;
        let obs = plant.observe();
        let estimate = camera.step(t_ns, obs.object, None);
        let cmd = controller.step(t_ns, estimate.map(|e| e.theta_rad), &JointReading::of(&obs));
        let delay_ms = camera.current_latency_ns() as f64 * 1e-6;
        let row = timeseries_row(t_ns, &obs, estimate.as_ref(), &cmd, delay_ms);
        writer.write_row(k, &row)?;
        summary.push(&row);
        rows.push(row);
        if let Err(e) = plant.step(&cmd.torques) {
            summary.grasp_lost((k + 1) as f64 * period_ns as f64 * 1e-9);
            stopped = Some(e);
            break;
        }
    }
    writer.finish()?;
    let wall_s = wall.elapsed().as_secs_f64();

    let mut summary = summary.finish(wall_s);
    let counters = camera.counters();
    summary
        .insert_section(
            "vision",
            serde_json::json!({
                "frames_captured": counters.captured,
                "frames_dropped": counters.dropped,
                "frames_delivered": counters.delivered,
                "frames_superseded": counters.superseded,
            }),
        )
        .map_err(std::io::Error::other)?;
    summary
        .insert_section(
            "initial_grasp",
            initial_grasp_section(&start.grasp, rows.first()),
        )
        .map_err(std::io::Error::other)?;
    for (name, value) in report_sections(camera.injections(), camera.estimator_report().as_ref()) {
        summary
            .insert_section(name, value)
            .map_err(std::io::Error::other)?;
    }
    if let Some(e) = &stopped {
        summary
            .insert_section("stopped", e.to_string())
            .map_err(std::io::Error::other)?;
    }
    summary.write_json(&dir.summary_json())?;
    plot_fig3(&rows, &dir.fig3_svg())?;
    Ok(SimulateReport {
        summary,
        dir: dir.dir,
        stopped,
    })
}
