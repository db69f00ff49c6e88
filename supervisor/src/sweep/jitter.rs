//! `supervisor sweep --jitter-margin`: how much time-varying delay the
//! loop stands on top of each constant latency L of `--delays-ms`,
//! measured with the sweep's runs and stability verdict, beside linear
//! theory (`hand_stack::delay_margins`).
//!
//! Per controller it first bisects the constant critical delay as
//! `--find-critical` does, then, per latency L, two margins on the jitter
//! J, each by bisection (2 %, whole control periods, up to
//! [`JITTER_CAP_MS`]):
//!
//! - i.i.d.: every frame's delay drawn uniform in [L, L + J], for each of
//!   the seeds; the largest J still stable, the smallest over the seeds.
//!   The controller uses the newest frame that has arrived, so at 1 kHz
//!   the delay it sees is L plus only about √(πJ/2) frames: stable up to
//!   the cap is the usual answer (`iid_capped`).
//! - worst case: the camera's adversary
//!   (`camera_model::JitterDistribution::Adversarial`) picks the frame
//!   among those aged [L, L + J]; the smallest J found unstable, an upper
//!   bound on the true worst-case margin.
//!
//! Writes `DIR/jitter.json`, `DIR/jitter.csv`, `DIR/jitter.svg`, and
//! every run's report under `DIR/points/`.

use std::sync::atomic::AtomicUsize;
use std::time::Instant;

use super::critical::Bisection;
use super::{
    check_options, controller_plans, progress_bar, run_pool, write_json, write_text,
    ControllerPlan, CriticalSearch, PointRunner, PointSpec, PointSpecs, SweepError, SweepOptions,
    CRITICAL_TOLERANCE,
};
use hand_stack::config::JitterDistribution;
use hand_stack::delay_margins::{
    constant_delay_margin_s, linear_worst_case_jitter_s, small_gain_jitter_bound_s,
    worst_case_jitter_bound_s,
};
use serde::Serialize;

/// The largest jitter searched, ms: stable there is reported as the cap.
pub const JITTER_CAP_MS: f64 = 5000.0;

/// Seeds of the i.i.d. draws per latency, by default.
pub const DEFAULT_IID_SEEDS: usize = 5;

/// The columns of `jitter.csv`, in order.
pub const JITTER_CSV_HEADER: &str = "controller,latency_ms,iid_uniform_jitter_ms,iid_capped,\
worst_case_jitter_ms,linear_adversary_jitter_ms,small_gain_bound_ms,predicted_worst_case_jitter_ms,\
constant_margin_jitter_ms";

pub use super::results::{JitterController, JitterPoint};

/// What `--jitter-margin` produced.
#[derive(Debug, Clone)]
pub struct JitterReport {
    /// The output directory.
    pub dir: std::path::PathBuf,
    /// Per controller.
    pub controllers: Vec<JitterController>,
    /// Runs made.
    pub runs: usize,
    /// Simulated run length, s.
    pub duration_s: f64,
    /// Wall-clock time, s.
    pub wall_s: f64,
}

/// Which delay a search varies the jitter of.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Draw {
    /// i.i.d. uniform with this camera seed.
    Iid(u64),
    /// The adversary.
    Adversary,
}

/// One bisection on J at one (controller, latency).
struct JitterSearch {
    plan: usize,
    latency_ms: f64,
    draw: Draw,
    bisection: Bisection,
}

impl JitterSearch {
    /// J = 0 is the constant latency, whose verdict the constant search
    /// may already know (`constant_bracket_ms`: its largest stable and
    /// smallest unstable latency); the cap is probed next, so that a
    /// search stable everywhere costs one run.
    fn new(
        plan: usize,
        latency_ms: f64,
        draw: Draw,
        resolution_ms: f64,
        constant_bracket_ms: [Option<f64>; 2],
    ) -> Self {
        let mut bisection = Bisection::new(CRITICAL_TOLERANCE, resolution_ms, JITTER_CAP_MS);
        bisection.start_ms = JITTER_CAP_MS;
        match constant_bracket_ms {
            [Some(lo), _] if latency_ms <= lo => bisection.seed(0.0, true),
            [_, Some(hi)] if latency_ms >= hi => bisection.seed(0.0, false),
            _ => {}
        }
        JitterSearch {
            plan,
            latency_ms,
            draw,
            bisection,
        }
    }
}

/// Runs the study of `opts` with `--jitter-margin` through `runner`.
pub fn run_jitter_margin(
    opts: &SweepOptions,
    runner: &dyn PointRunner,
) -> Result<JitterReport, SweepError> {
    let wall = Instant::now();
    let duration_s = opts.effective_duration_s();
    let jobs = opts.effective_jobs();
    let (controllers, latencies) = check_options(opts, duration_s, jobs)?;
    let plans = controller_plans(opts, &controllers, duration_s)?;
    check_latencies(&plans, &latencies, opts.iid_seeds)?;
    let dir = opts.out.clone();
    super::create_points_dir(&dir)?;
    let specs = PointSpecs {
        opts,
        duration_s,
        dir: &dir,
        counter: AtomicUsize::new(0),
    };
    let bar = progress_bar(opts.progress, 0);
    bar.set_message("bisecting the constant critical delays");
    let critical_search = CriticalSearch {
        plans: &plans,
        specs: &specs,
        runner,
        jobs,
        bar: &bar,
    };
    let (critical, mut runs) = critical_search.run(&[])?;

    let resolution_ms = opts.base.plant.control_period_ms;
    let mut searches = Vec::new();
    for (p, c) in critical.iter().enumerate() {
        let bracket = c.search.bracket_ms;
        for &l in &latencies {
            for seed in 1..=opts.iid_seeds as u64 {
                searches.push(JitterSearch::new(
                    p,
                    l,
                    Draw::Iid(seed),
                    resolution_ms,
                    bracket,
                ));
            }
            searches.push(JitterSearch::new(
                p,
                l,
                Draw::Adversary,
                resolution_ms,
                bracket,
            ));
        }
    }
    bar.set_message("bisecting the jitter margins");
    while let Some(n) = round(&mut searches, &plans, &specs, runner, jobs, &bar)? {
        runs += n;
    }
    bar.finish_and_clear();

    let report = JitterReport {
        controllers: plans
            .iter()
            .enumerate()
            .map(|(p, plan)| {
                let measured = critical[p].measured_critical_delay_ms;
                controller_entry(p, plan, measured, &latencies, &searches)
            })
            .collect(),
        dir,
        runs,
        duration_s,
        wall_s: wall.elapsed().as_secs_f64(),
    };
    write_text(
        &report.dir.join("jitter.csv"),
        &jitter_csv(&report.controllers),
    )?;
    write_json(
        &report.dir.join("jitter.json"),
        &serde_json::json!({
            "duration_s": duration_s,
            "jitter_cap_ms": JITTER_CAP_MS,
            "iid_seeds": opts.iid_seeds,
            "tolerance": CRITICAL_TOLERANCE,
            "stability_definition": super::STABILITY_DEFINITION,
            "controllers": report.controllers,
        }),
    )?;
    super::plot::plot_jitter(&report.controllers, &report.dir.join("jitter.svg"))?;
    Ok(report)
}

/// Every latency must be below each controller's predicted constant
/// margin: at or above it no jitter is stable, and there is nothing to
/// search.
fn check_latencies(
    plans: &[ControllerPlan],
    latencies: &[f64],
    iid_seeds: usize,
) -> Result<(), SweepError> {
    if iid_seeds == 0 {
        return Err(SweepError::Options(
            "--jitter-seeds 0 would draw no i.i.d. delays; give at least 1 (default 5)".into(),
        ));
    }
    if latencies.is_empty() {
        return Err(SweepError::Options(
            "--jitter-margin needs the constant latencies in --delays-ms, e.g. 0,250,500,1000"
                .into(),
        ));
    }
    for plan in plans {
        let margin = plan.prediction.critical_latency_ms;
        if let Some(&l) = latencies.iter().find(|&&l| l >= margin) {
            return Err(SweepError::Options(format!(
                "latency {l} ms is at or above the {} controller's constant-delay margin, \
                 π/(2K) = {margin:.0} ms: no jitter on top of it is stable; give --delays-ms \
                 below {margin:.0}",
                plan.kind
            )));
        }
    }
    Ok(())
}

/// Runs the next probe of every search not done; how many runs, or `None`
/// when all are done.
fn round(
    searches: &mut [JitterSearch],
    plans: &[ControllerPlan],
    specs: &PointSpecs,
    runner: &dyn PointRunner,
    jobs: usize,
    bar: &indicatif::ProgressBar,
) -> Result<Option<usize>, SweepError> {
    let active: Vec<usize> = (0..searches.len())
        .filter(|&i| !searches[i].bisection.is_done())
        .collect();
    if active.is_empty() {
        return Ok(None);
    }
    let per_search = (jobs / active.len()).max(1);
    let mut round = Vec::new();
    for &i in &active {
        let s = &searches[i];
        for j in s.bisection.next_probes(per_search) {
            round.push((i, j, jitter_spec(specs, &plans[s.plan], s, j)?));
        }
    }
    bar.inc_length(round.len() as u64);
    let round_specs: Vec<PointSpec> = round.iter().map(|(_, _, s)| s.clone()).collect();
    let results = run_pool(&round_specs, runner, jobs, bar)?;
    let runs = results.len();
    for ((i, j, _), r) in round.iter().zip(results) {
        searches[*i].bisection.record(*j, r.stable);
    }
    Ok(Some(runs))
}

/// The run of `search` at jitter `jitter_ms`: the point at its latency,
/// with the jitter, the draw (its seed, or the adversary) and its own name.
fn jitter_spec(
    specs: &PointSpecs,
    plan: &ControllerPlan,
    search: &JitterSearch,
    jitter_ms: f64,
) -> Result<PointSpec, SweepError> {
    let mut spec = specs.spec(plan, search.latency_ms)?;
    let draw = match search.draw {
        Draw::Iid(seed) => {
            spec.cfg.vision.jitter_distribution = Some(JitterDistribution::Uniform);
            spec.cfg.vision.seed = seed;
            format!("iid{seed}")
        }
        Draw::Adversary => {
            spec.cfg.vision.jitter_distribution = Some(JitterDistribution::Adversarial);
            "adversary".to_string()
        }
    };
    spec.cfg.vision.jitter_ms = Some(jitter_ms);
    spec.name = format!("{}_jitter{}ms_{draw}", spec.name, jitter_ms);
    spec.dir = specs.dir.join("points").join(&spec.name);
    spec.cfg.validate().map_err(|source| SweepError::Config {
        point: spec.name.clone(),
        source,
    })?;
    Ok(spec)
}

/// A controller's entry from its finished searches, beside theory at each
/// latency (the loop delay is the latency plus what the camera's frames
/// add on average).
fn controller_entry(
    p: usize,
    plan: &ControllerPlan,
    measured_critical_ms: Option<f64>,
    latencies: &[f64],
    searches: &[JitterSearch],
) -> JitterController {
    let k = plan.prediction.loop_gain_per_s;
    let extra_s = plan.prediction.camera_extra_delay_ms * 1e-3;
    let period_s = plan.criteria.sample_period_s;
    let points = latencies
        .iter()
        .map(|&l| {
            let mine = |s: &&JitterSearch| s.plan == p && s.latency_ms == l;
            let iid: Vec<_> = searches
                .iter()
                .filter(mine)
                .filter(|s| matches!(s.draw, Draw::Iid(_)))
                .map(|s| s.bisection.outcome())
                .collect();
            let adversary = searches
                .iter()
                .filter(mine)
                .find(|s| s.draw == Draw::Adversary)
                .map(|s| s.bisection.outcome())
                .expect("every latency has its adversary's search");
            let iid_capped = iid.iter().all(|o| o.critical_delay_ms.is_none());
            let loop_s = l * 1e-3 + extra_s;
            JitterPoint {
                latency_ms: l,
                iid_uniform_jitter_ms: iid
                    .iter()
                    .map(|o| o.bracket_ms[0].unwrap_or(0.0))
                    .fold(JITTER_CAP_MS, f64::min),
                iid_capped,
                worst_case_jitter_ms: adversary.critical_delay_ms,
                small_gain_bound_ms: small_gain_jitter_bound_s(k, loop_s) * 1e3,
                predicted_worst_case_jitter_ms: worst_case_jitter_bound_s(k, loop_s) * 1e3,
                constant_margin_jitter_ms: (constant_delay_margin_s(k) - loop_s).max(0.0) * 1e3,
                linear_adversary_jitter_ms: linear_worst_case_jitter_s(
                    k,
                    loop_s,
                    period_s,
                    JITTER_CAP_MS * 1e-3,
                )
                .map(|j| j * 1e3),
                iid_brackets_ms: iid.iter().map(|o| o.bracket_ms).collect(),
                worst_case_bracket_ms: adversary.bracket_ms,
            }
        })
        .collect();
    JitterController {
        controller: plan.kind.as_str().to_string(),
        loop_gain_per_s: k,
        constant_critical_delay_ms: measured_critical_ms,
        predicted_critical_delay_ms: plan.prediction.critical_latency_ms,
        points,
    }
}

/// A row of `jitter.csv`: the controller and its [`JitterPoint`] at one
/// latency, without the searches' brackets.
#[derive(Serialize)]
struct JitterCsvRow<'a> {
    controller: &'a str,
    latency_ms: f64,
    iid_uniform_jitter_ms: f64,
    iid_capped: bool,
    worst_case_jitter_ms: Option<f64>,
    linear_adversary_jitter_ms: Option<f64>,
    small_gain_bound_ms: f64,
    predicted_worst_case_jitter_ms: f64,
    constant_margin_jitter_ms: f64,
}

impl<'a> JitterCsvRow<'a> {
    fn new(controller: &'a str, p: &JitterPoint) -> Self {
        JitterCsvRow {
            controller,
            latency_ms: p.latency_ms,
            iid_uniform_jitter_ms: p.iid_uniform_jitter_ms,
            iid_capped: p.iid_capped,
            worst_case_jitter_ms: p.worst_case_jitter_ms,
            linear_adversary_jitter_ms: p.linear_adversary_jitter_ms,
            small_gain_bound_ms: p.small_gain_bound_ms,
            predicted_worst_case_jitter_ms: p.predicted_worst_case_jitter_ms,
            constant_margin_jitter_ms: p.constant_margin_jitter_ms,
        }
    }
}

/// `jitter.csv`: [`JITTER_CSV_HEADER`] and one row per (controller,
/// latency) ([`super::csv_table`]); an empty field where an adversary
/// found nothing unstable.
pub fn jitter_csv(controllers: &[JitterController]) -> String {
    let rows = controllers
        .iter()
        .flat_map(|c| c.points.iter().map(|p| JitterCsvRow::new(&c.controller, p)));
    super::csv_table(JITTER_CSV_HEADER, rows)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn search(latency_ms: f64, constant: [Option<f64>; 2]) -> JitterSearch {
        JitterSearch::new(0, latency_ms, Draw::Adversary, 1.0, constant)
    }

    #[test]
    fn a_search_knows_the_constant_latency_and_probes_the_cap_first() {
        // Below the constant bracket: J = 0 is stable, the cap comes next.
        let s = search(1000.0, [Some(1510.0), Some(1532.0)]);
        assert_eq!(s.bisection.next_probes(1), vec![JITTER_CAP_MS]);
        // At or above its unstable end: nothing to search, J = 0.
        let s = search(1532.0, [Some(1510.0), Some(1532.0)]);
        assert!(s.bisection.is_done());
        assert_eq!(s.bisection.outcome().critical_delay_ms, Some(0.0));
        // Inside the bracket: J = 0 is run first.
        let s = search(1520.0, [Some(1510.0), Some(1532.0)]);
        assert_eq!(s.bisection.next_probes(1), vec![0.0]);
    }

    #[test]
    fn stable_at_the_cap_ends_the_search_and_an_unstable_cap_is_bisected() {
        let mut s = search(0.0, [Some(1000.0), None]);
        s.bisection.record(JITTER_CAP_MS, true);
        assert!(s.bisection.is_done());
        assert_eq!(
            s.bisection.outcome().bracket_ms,
            [Some(JITTER_CAP_MS), None]
        );
        let mut s = search(0.0, [Some(1000.0), None]);
        s.bisection.record(JITTER_CAP_MS, false);
        assert_eq!(s.bisection.next_probes(1), vec![2500.0]);
    }

    #[test]
    fn latencies_at_the_predicted_margin_and_no_seeds_are_refused() {
        let plan = |margin: f64| ControllerPlan {
            kind: hand_stack::config::ControllerKind::Stp,
            prediction: hand_stack::prediction::LoopPrediction {
                controller: "stp".into(),
                static_gain: -5.0,
                static_gain_unit: String::new(),
                ki: 1.0,
                ki_unit: String::new(),
                loop_gain_per_s: 1.0,
                critical_delay_ms: margin,
                camera_extra_delay_ms: 0.0,
                critical_latency_ms: margin,
                oscillation_period_s: std::f64::consts::TAU,
            },
            criteria: super::super::metrics::StabilityCriteria::for_step(
                super::super::metrics::StepInput::default(),
                60.0,
                1e-3,
                9.0,
                0.0,
            ),
        };
        let plans = [plan(1471.0)];
        assert!(check_latencies(&plans, &[0.0, 1470.0], 5).is_ok());
        let e = check_latencies(&plans, &[0.0, 1471.0], 5)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("latency 1471 ms is at or above the stp controller's"),
            "{e}"
        );
        assert!(check_latencies(&plans, &[0.0], 0).is_err());
        assert!(check_latencies(&plans, &[], 5).is_err());
    }
}
