//! `supervisor sweep --cost`: the loop's quadratic cost against latency
//! and jitter, a deterministic cousin of Jitterbug's: the mean squared
//! error e = θ_o − θ_o^d over the run after the step, measured from each
//! run's `timeseries.csv` and computed from the linear loop
//! dθ/dt = K·(θ^d − θ̂) (`hand_stack::delay_margins::linear_loop_errors`)
//! with the very same camera: its frame period, latency, jitter
//! distribution and seed, so the same frames arrive at the same samples.
//! The camera is the base configuration's (`preset = "camera30"` for the
//! 30 Hz one).
//!
//! Writes `DIR/cost.json`, `DIR/cost.csv`, `DIR/cost.svg` and every run's report under
//! `DIR/points/`.

use std::sync::atomic::AtomicUsize;

use super::metrics::read_trace;
use super::{
    check_options, controller_plans, create_points_dir, progress_bar, run_pool, write_json,
    write_text, PointRunner, PointSpec, PointSpecs, SweepError, SweepOptions,
};
use crate::report::RunDir;
use hand_stack::delay_margins::linear_loop_errors;

/// The columns of `cost.csv`, in order.
pub const COST_CSV_HEADER: &str = "controller,frame_rate_hz,latency_ms,jitter_ms,\
measured_mse_deg2,linear_mse_deg2,linear_to_measured,stable";

pub use super::results::CostPoint;

/// What `--cost` produced.
#[derive(Debug, Clone)]
pub struct CostReport {
    /// The output directory.
    pub dir: std::path::PathBuf,
    /// By controller, latency, jitter.
    pub points: Vec<CostPoint>,
    /// Runs made.
    pub runs: usize,
    /// Wall-clock time, s.
    pub wall_s: f64,
}

/// The mean of e² over the samples (t, e) at or after `from_s`; `None`
/// if there are none.
pub fn mean_square_after(
    samples: impl IntoIterator<Item = (f64, f64)>,
    from_s: f64,
) -> Option<f64> {
    let (n, sum) = samples
        .into_iter()
        .filter(|&(t, e)| t >= from_s && e.is_finite())
        .fold((0usize, 0.0), |(n, s), (_, e)| (n + 1, s + e * e));
    (n > 0).then(|| sum / n as f64)
}

/// Runs the cost study of `opts` through `runner`.
pub fn run_cost(opts: &SweepOptions, runner: &dyn PointRunner) -> Result<CostReport, SweepError> {
    let wall = std::time::Instant::now();
    let duration_s = opts.effective_duration_s();
    let jobs = opts.effective_jobs();
    let (controllers, latencies) = check_options(opts, duration_s, jobs)?;
    let plans = controller_plans(opts, &controllers, duration_s)?;
    let jitters = check_jitters(&opts.cost_jitters_ms)?;
    create_points_dir(&opts.out)?;
    let specs = PointSpecs {
        opts,
        duration_s,
        dir: &opts.out,
        counter: AtomicUsize::new(0),
    };
    let mut runs: Vec<(usize, PointSpec)> = Vec::new();
    for (p, plan) in plans.iter().enumerate() {
        for &l in &latencies {
            for &j in &jitters {
                let mut spec = specs.spec(plan, l)?;
                spec.cfg.vision.jitter_ms = Some(j);
                spec.name = format!("{}_jitter{j}ms", spec.name);
                spec.dir = opts.out.join("points").join(&spec.name);
                spec.cfg.validate().map_err(|source| SweepError::Config {
                    point: spec.name.clone(),
                    source,
                })?;
                runs.push((p, spec));
            }
        }
    }
    let bar = progress_bar(opts.progress, runs.len());
    let run_specs: Vec<PointSpec> = runs.iter().map(|(_, s)| s.clone()).collect();
    let results = run_pool(&run_specs, runner, jobs, &bar)?;
    bar.finish_and_clear();
    let mut points = Vec::with_capacity(results.len());
    for ((p, spec), metrics) in runs.iter().zip(&results) {
        let k = plans[*p].prediction.loop_gain_per_s;
        points.push(cost_point(spec, k, metrics.stable, opts)?);
    }
    write_text(&opts.out.join("cost.csv"), &cost_csv(&points))?;
    super::plot::plot_cost(&points, &opts.out.join("cost.svg"))?;
    write_json(
        &opts.out.join("cost.json"),
        &serde_json::json!({
            "duration_s": duration_s,
            "step": opts.step,
            "window": "from the step to the end of the run",
            "points": points,
        }),
    )?;
    Ok(CostReport {
        dir: opts.out.clone(),
        points,
        runs: results.len(),
        wall_s: wall.elapsed().as_secs_f64(),
    })
}

fn check_jitters(jitters: &[f64]) -> Result<Vec<f64>, SweepError> {
    if jitters.is_empty() {
        return Err(SweepError::Options(
            "--cost needs the jitters to run at each latency: give --cost-jitters-ms, e.g. 0,250,500"
                .into(),
        ));
    }
    if let Some(j) = jitters.iter().find(|j| !(j.is_finite() && **j >= 0.0)) {
        return Err(SweepError::Options(format!(
            "jitter {j} ms in --cost-jitters-ms is not a non-negative number of ms"
        )));
    }
    let mut v = jitters.to_vec();
    v.sort_by(f64::total_cmp);
    v.dedup();
    Ok(v)
}

/// The measured and the linear cost of one run.
fn cost_point(
    spec: &PointSpec,
    loop_gain_per_s: f64,
    stable: bool,
    opts: &SweepOptions,
) -> Result<CostPoint, SweepError> {
    let trace = read_trace(
        &RunDir {
            dir: spec.dir.clone(),
        }
        .timeseries_csv(),
    )?;
    let step = opts.step;
    let measured = mean_square_after(trace.iter().map(|s| (s.t_s, s.error_deg)), step.at_s);
    let period_s = spec.cfg.control_period_s();
    let errors = linear_loop_errors(
        loop_gain_per_s,
        spec.cfg.camera(),
        period_s,
        (step.at_s, step.size_deg.to_radians()),
        spec.cfg.supervisor.duration_s,
    );
    let linear = mean_square_after(
        errors
            .iter()
            .enumerate()
            .map(|(k, e)| (k as f64 * period_s, e.to_degrees())),
        step.at_s,
    );
    let v = spec.cfg.vision.resolved();
    Ok(CostPoint {
        controller: spec.kind.as_str().to_string(),
        frame_rate_hz: v.frame_rate_hz,
        latency_ms: spec.delay_ms,
        jitter_ms: v.jitter_ms,
        measured_mse_deg2: measured,
        linear_mse_deg2: linear,
        linear_to_measured: linear.zip(measured).map(|(l, m)| l / m),
        stable,
    })
}

/// `cost.csv`: [`COST_CSV_HEADER`] and one row per run
/// ([`super::csv_table`]).
pub fn cost_csv(points: &[CostPoint]) -> String {
    super::csv_table(COST_CSV_HEADER, points)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_mean_square_counts_from_the_step_on() {
        let samples = [(0.5, 10.0), (1.0, 1.0), (1.5, -3.0), (2.0, f64::NAN)];
        assert_eq!(mean_square_after(samples, 1.0), Some(5.0));
        assert_eq!(mean_square_after(samples, 3.0), None);
    }

    #[test]
    fn jitters_are_checked_sorted_and_deduplicated() {
        assert_eq!(
            check_jitters(&[500.0, 0.0, 500.0]).unwrap(),
            vec![0.0, 500.0]
        );
        assert!(check_jitters(&[]).is_err());
        assert!(check_jitters(&[-1.0]).is_err());
    }
}
