//! The delay study: its files, its search for the critical delay, and the
//! real loop's verdicts on both sides of it. (The stability classifier and
//! the bisection are tested beside their code, in `sweep::metrics` and
//! `sweep::critical`.)
//!
//! Real runs use `quick` (30 s simulated each); everything else runs on a
//! synthetic runner, so the file takes seconds.

use stack_tests::*;
use std::path::Path;
use std::sync::Mutex;

use hand_stack::config::{ControllerKind, StackConfig, VisionPreset};
use supervisor::report::{RunDir, Summary, TimeseriesRow, TimeseriesWriter};
use supervisor::sweep::{
    run_sweep, InProcessRunner, PointError, PointResult, PointRunner, SweepError, SweepOptions,
    SWEEP_CSV_HEADER,
};

fn quick(out: &Path, controllers: Vec<ControllerKind>, delays_ms: Vec<f64>) -> SweepOptions {
    SweepOptions {
        out: out.to_path_buf(),
        delays_ms,
        controllers,
        quick: true,
        jobs: Some(2),
        progress: false,
        ..Default::default()
    }
}

fn csv_rows(dir: &Path) -> (String, Vec<Vec<String>>) {
    let mut table = csv::Reader::from_path(dir.join("sweep.csv")).unwrap();
    let header = table
        .headers()
        .unwrap()
        .iter()
        .collect::<Vec<_>>()
        .join(",");
    let rows = table
        .records()
        .map(|r| r.unwrap().iter().map(str::to_string).collect())
        .collect();
    (header, rows)
}

/// The test: two delays in quick mode. The csv has its header and
/// one row per point, the larger delay has the larger RMS error, and each
/// point's report exists with the study's step in its configuration.
///
/// 1000 ms, not 300 ms: up to about 500 ms the delay makes the integrator
/// push harder during the rise (it sees the old, larger error), so the
/// RMS error first falls slightly (0.27° at 0 ms, 0.23° at 500 ms) before
/// the overshoot makes it grow.
#[test]
fn quick_sweep_writes_the_csv_and_every_points_report() {
    let dir = TempDir::new("t");
    let opts = quick(dir.path(), vec![ControllerKind::Stp], vec![1000.0, 0.0]);
    let report = run_sweep(&opts, &InProcessRunner).unwrap();

    let (header, rows) = csv_rows(dir.path());
    assert_eq!(
        header,
        "controller,delay_ms,jitter_ms,rms_error_deg,max_steady_error_deg,settling_time_s,overshoot_deg,stable"
    );
    assert_eq!(header, SWEEP_CSV_HEADER);
    assert_eq!(rows.len(), 2, "{rows:?}");
    assert_eq!(rows[0][..3], ["stp", "0.0", "0.0"]);
    assert_eq!(rows[1][..3], ["stp", "1000.0", "0.0"]);
    for r in &rows {
        assert_eq!(r.len(), 8, "{r:?}");
        assert_eq!(
            r[7], "true",
            "both delays are far below the critical one: {r:?}"
        );
    }
    let rms = |r: &Vec<String>| r[3].parse::<f64>().unwrap();
    assert!(rms(&rows[1]) > rms(&rows[0]), "{rows:?}");
    // The larger delay overshoots, and settles later.
    let col = |r: &Vec<String>, k: usize| r[k].parse::<f64>().unwrap();
    assert_eq!(
        col(&rows[0], 6),
        0.0,
        "no overshoot without delay: {rows:?}"
    );
    assert!(col(&rows[1], 6) > 0.5, "{rows:?}");
    assert!(col(&rows[1], 5) > col(&rows[0], 5), "{rows:?}");

    for p in ["stp_0ms", "stp_1000ms"] {
        let point = dir.path().join("points").join(p);
        for f in [
            "timeseries.csv",
            "summary.json",
            "config.toml",
            "fig3.svg",
            "sweep_point.json",
        ] {
            assert!(
                point.join(f).is_file(),
                "{}/{f} is missing",
                point.display()
            );
        }
        let cfg = StackConfig::load(Some(&point.join("config.toml"))).unwrap();
        assert_eq!(cfg.duration_s(), 30.0);
        let text = std::fs::read_to_string(point.join("config.toml")).unwrap();
        assert!(text.contains("levels_deg = [0.0, 3.0]"), "{text}");
    }
    assert!(dir.path().join("sweep.svg").is_file());
    assert!(dir.path().join("sweep.json").is_file());
    assert!(!dir.path().join("critical.json").exists());
    assert_eq!(report.points.len(), 2);
    assert_eq!(report.runs, 2);
}

/// The real loop on both sides of the boundary (linear theory: 1.47 s):
/// stable at 100 ms, not stable at 3 s.
#[test]
fn stp_is_stable_at_100_ms_and_not_at_3_s() {
    let dir = TempDir::new("t");
    let opts = quick(dir.path(), vec![ControllerKind::Stp], vec![100.0, 3000.0]);
    let report = run_sweep(&opts, &InProcessRunner).unwrap();
    let [slow, fast] = [100.0, 3000.0].map(|d| {
        report
            .points
            .iter()
            .find(|p| p.delay_ms == d)
            .unwrap()
            .clone()
    });
    assert!(slow.stable, "{:?}", slow.stability);
    assert!(!fast.stable, "{:?}", fast.stability);
    assert!(slow.settling_time_s.is_some());
    assert_eq!(fast.settling_time_s, None, "{fast:?}");
    let p = &report.predictions[0];
    assert!((p.static_gain + 5.34).abs() < 0.05, "{p:?}");
    assert!((p.critical_latency_ms - 1471.0).abs() < 15.0, "{p:?}");
}

// ---- the pipeline on a synthetic runner ----

/// Writes the files of a run without simulating: a 3° step answered by
/// e(t) = −3 e^{σ(τ)(t − 1)} cos(2π(t − 1)/5 s), σ(τ) = (τ − 700 ms)/1000 ms
/// per second, so the study's critical delay is 700 ms. Records the
/// instance names and directories it was given.
struct SyntheticRunner {
    calls: Mutex<Vec<(String, String, std::path::PathBuf)>>,
    fail_at_ms: Option<f64>,
}

impl PointRunner for SyntheticRunner {
    fn run_point(
        &self,
        cfg: &StackConfig,
        instance: &str,
        out_dir: &Path,
    ) -> Result<PointResult, PointError> {
        let delay = cfg.vision.latency_ms.unwrap();
        self.calls.lock().unwrap().push((
            instance.to_string(),
            cfg.supervisor.instance.clone(),
            out_dir.to_path_buf(),
        ));
        if self.fail_at_ms == Some(delay) {
            return Err("the synthetic stack refused to start".into());
        }
        let run = RunDir::create(out_dir)?;
        let period_ns = cfg.control_period_ns();
        let mut w = TimeseriesWriter::create(&run.timeseries_csv(), period_ns)?;
        let traj = cfg.trajectory();
        let sigma = (delay - 700.0) / 1000.0;
        let mut rows = Vec::new();
        for k in 0..cfg.total_samples() {
            let t = k as f64 * period_ns as f64 * 1e-9;
            let target = traj.desired(t);
            let e_deg = if t < 1.0 {
                0.0
            } else {
                -3.0 * (sigma * (t - 1.0)).exp() * (std::f64::consts::TAU * (t - 1.0) / 5.0).cos()
            };
            let row = TimeseriesRow {
                t_s: t,
                theta_o: target + e_deg.to_radians(),
                theta_o_desired: target,
                d_n1: 1e-3,
                d_n2: 1e-3,
                ..Default::default()
            };
            w.write_row(k, &row)?;
            rows.push(row);
        }
        w.finish()?;
        let summary = Summary::from_rows(
            &rows,
            cfg.controller_kind().as_str(),
            &traj,
            cfg.duration_s(),
            0.0,
        );
        summary.write_json(&run.summary_json())?;
        PointResult::from_dir(out_dir)
    }
}

fn synthetic_options(out: &Path) -> SweepOptions {
    let mut base = StackConfig::default();
    // 10 ms samples: a tenth of the rows, the same study.
    base.plant.control_period_ms = 10.0;
    SweepOptions {
        delays_ms: vec![0.0, 200.0, 400.0, 1000.0],
        jobs: Some(3),
        find_critical: true,
        base,
        ..quick(
            out,
            vec![ControllerKind::Stp, ControllerKind::Integral],
            vec![],
        )
    }
}

#[test]
fn find_critical_brackets_the_synthetic_boundary_and_writes_critical_json() {
    let dir = TempDir::new("t");
    let runner = SyntheticRunner {
        calls: Mutex::new(Vec::new()),
        fail_at_ms: None,
    };
    let report = run_sweep(&synthetic_options(dir.path()), &runner).unwrap();

    let (_, rows) = csv_rows(dir.path());
    assert_eq!(rows.len(), 8, "two controllers × four delays");
    assert_eq!(rows[0][0], "stp");
    assert_eq!(rows[4][0], "integral");
    let stable: Vec<&str> = rows.iter().map(|r| r[7].as_str()).collect();
    assert_eq!(stable, ["true", "true", "true", "false"].repeat(2));

    assert_eq!(report.critical.len(), 2);
    for c in &report.critical {
        let m = c.measured_critical_delay_ms.unwrap();
        // The classifier's margin (0.002 1/s) moves the boundary by 2 ms.
        assert!((700.0..=714.0).contains(&m), "{c:?}");
        assert!(c.search.converged);
        assert_eq!(c.reused_sweep_points, 4);
        assert_eq!(c.search.runs, c.probes.len());
        let ratio = c.ratio_measured_to_predicted.unwrap();
        assert_eq!(ratio, m / c.predicted_critical_delay_ms);
    }
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("critical.json")).unwrap())
            .unwrap();
    let stp = &json["controllers"][0];
    assert_eq!(stp["controller"], "stp");
    for key in [
        "measured_critical_delay_ms",
        "predicted_critical_delay_ms",
        "ratio_measured_to_predicted",
    ] {
        assert!(stp[key].is_number(), "{key}: {stp}");
    }
    assert!(stp["search"]["bracket_ms"][0].is_number());
    assert!(stp["search"]["runs"].is_number());
    assert!(stp["prediction"]["static_gain"].as_f64().unwrap() < -5.0);
    assert!(
        json["controllers"][1]["prediction"]["loop_gain_per_s"]
            .as_f64()
            .unwrap()
            > 1.0
    );

    // Every run had its own instance, given both as the argument and in
    // the configuration, and its own directory under points/.
    let calls = runner.calls.lock().unwrap();
    assert_eq!(calls.len(), report.runs);
    let mut instances: Vec<&str> = calls.iter().map(|c| c.0.as_str()).collect();
    instances.sort();
    instances.dedup();
    assert_eq!(instances.len(), calls.len());
    for (arg, in_cfg, out) in calls.iter() {
        assert_eq!(arg, in_cfg);
        assert!(arg.starts_with(&format!("sweep-{}-", std::process::id())));
        assert_eq!(out.parent().unwrap(), dir.path().join("points"));
    }
    assert!(dir
        .path()
        .join("points/stp_1000ms/sweep_point.json")
        .is_file());
}

#[test]
fn a_failing_point_stops_the_sweep_and_names_the_point() {
    let dir = TempDir::new("t");
    let runner = SyntheticRunner {
        calls: Mutex::new(Vec::new()),
        fail_at_ms: Some(400.0),
    };
    let mut opts = synthetic_options(dir.path());
    opts.controllers = vec![ControllerKind::Stp];
    let err = run_sweep(&opts, &runner).unwrap_err();
    assert!(matches!(err, SweepError::Point { .. }), "{err}");
    assert!(err.to_string().contains("stp_400ms"), "{err}");
    assert!(err.to_string().contains("refused to start"), "{err}");
}

#[test]
fn bad_options_are_refused_before_anything_runs() {
    let dir = TempDir::new("t");
    let mut opts = quick(dir.path(), vec![ControllerKind::Stp], vec![0.0]);
    opts.duration_s = Some(10.0);
    let err = run_sweep(&opts, &InProcessRunner).unwrap_err().to_string();
    assert!(
        err.contains("too short") && err.contains("at least 28"),
        "{err}"
    );

    opts.duration_s = None;
    opts.delays_ms = vec![20_000.0];
    let err = run_sweep(&opts, &InProcessRunner).unwrap_err().to_string();
    assert!(err.contains("20000") && err.contains("0 to 10000"), "{err}");

    opts.delays_ms = vec![];
    assert!(run_sweep(&opts, &InProcessRunner).is_err());
    assert!(
        !dir.path().join("points").exists(),
        "nothing may be written"
    );
}

/// `--jitter-margin` at one latency, quick, one seed, in process: the
/// files, and each measured curve's point against theory. STP at
/// L = 1000 ms, K = 1.068 1/s: the 3/2 theorem says 405 ms, a constant
/// delay is unstable from 1511 − 1000 ms (measured, quick); the adversary
/// must land in between (measured 474 ms). The i.i.d. delays, which the
/// newest-frame rule averages out, stay stable to the cap. A rerun is
/// byte-identical.
#[test]
fn jitter_margin_measures_one_point_per_curve_within_theory() {
    use supervisor::sweep::jitter::{run_jitter_margin, JITTER_CAP_MS, JITTER_CSV_HEADER};
    let dir = TempDir::new("jitter");
    let opts = SweepOptions {
        jitter_margin: true,
        iid_seeds: 1,
        ..quick(dir.path(), vec![ControllerKind::Stp], vec![1000.0])
    };
    let report = run_jitter_margin(&opts, &InProcessRunner).unwrap();
    let c = &report.controllers[0];
    let critical = c.constant_critical_delay_ms.unwrap();
    assert!((1480.0..1560.0).contains(&critical), "{critical}");
    let p = &c.points[0];
    assert_eq!(p.latency_ms, 1000.0);
    assert!(
        p.iid_capped && p.iid_uniform_jitter_ms == JITTER_CAP_MS,
        "{p:?}"
    );
    let worst = p.worst_case_jitter_ms.unwrap();
    assert!(
        worst >= p.predicted_worst_case_jitter_ms && worst <= critical - 1000.0,
        "{worst} outside [{}, {}]",
        p.predicted_worst_case_jitter_ms,
        critical - 1000.0
    );
    // The same adversary on the linear loop K/s: 437 ms; the hand, whose
    // constant boundary is 3 % above π/(2K), stands a little more.
    let linear = p.linear_adversary_jitter_ms.unwrap();
    assert!((linear - 437.0).abs() <= 2.0, "{linear}");
    assert!(
        worst >= linear && worst <= linear * 1.15,
        "{worst} against {linear}"
    );
    // Theory at the loop's K: 3/(2K) − L and the constant margin π/(2K) − L.
    let k = c.loop_gain_per_s;
    assert!((p.predicted_worst_case_jitter_ms - (1500.0 / k - 1000.0)).abs() < 1e-9);
    assert!(
        (p.constant_margin_jitter_ms - (500.0 * std::f64::consts::PI / k - 1000.0)).abs() < 1e-9
    );
    assert!(
        p.small_gain_bound_ms > 0.0 && p.small_gain_bound_ms < p.predicted_worst_case_jitter_ms
    );

    let mut csv = csv::Reader::from_path(dir.path().join("jitter.csv")).unwrap();
    let header: Vec<&str> = JITTER_CSV_HEADER.split(',').collect();
    assert_eq!(csv.headers().unwrap(), header);
    let (controller, latency, iid, capped, row_worst): (String, f64, f64, bool, f64) = csv
        .records()
        .next()
        .unwrap()
        .unwrap()
        .deserialize(None)
        .map(
            |(c, l, i, capped, w, ..): (
                String,
                f64,
                f64,
                bool,
                f64,
                Option<f64>,
                f64,
                f64,
                f64,
            )| { (c, l, i, capped, w) },
        )
        .unwrap();
    assert_eq!(
        (controller.as_str(), latency, iid, capped, row_worst),
        ("stp", 1000.0, 5000.0, true, worst)
    );
    let json: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("jitter.json")).unwrap())
            .unwrap();
    assert_eq!(
        json["controllers"][0]["points"][0]["worst_case_jitter_ms"],
        worst
    );
    let svg = std::fs::read_to_string(dir.path().join("jitter.svg")).unwrap();
    assert!(svg.contains("3/2 theorem") && svg.contains("adversary"));

    let again = TempDir::new("jitter-again");
    let opts = SweepOptions {
        out: again.path().to_path_buf(),
        ..opts
    };
    run_jitter_margin(&opts, &InProcessRunner).unwrap();
    for f in ["jitter.csv", "jitter.svg"] {
        assert_eq!(
            std::fs::read(dir.path().join(f)).unwrap(),
            std::fs::read(again.path().join(f)).unwrap(),
            "{f}"
        );
    }
}

/// The adversarial camera in the three-process lockstep stack gives the
/// same run as in process, bit for bit.
#[test]
fn the_adversarial_camera_is_deterministic_in_lockstep() {
    let dir = TempDir::new("adversary-lockstep");
    let cfg = write_config(
        &dir,
        "adv.toml",
        "[vision]\nlatency_ms = 300\njitter_ms = 600\njitter_distribution = \"adversarial\"\n",
    );
    let config = cfg.display().to_string();
    let (mut outs, mut headrooms) = (Vec::new(), Vec::new());
    for (mode, name) in [("lockstep", "ls"), ("simulate", "sim")] {
        let out = dir.join(name);
        let out_s = out.display().to_string();
        let instance = unique_instance("adv");
        let mut args: Vec<&str> = if mode == "lockstep" {
            vec!["run", "--mode", "lockstep", "--instance", &instance]
        } else {
            vec!["simulate"]
        };
        args.extend(["--duration", "8", "--config", &config, "--out", &out_s]);
        let done = run_supervisor(&args, &[]);
        assert_eq!(done.code(), Some(0), "{}", done.stderr);
        outs.push(std::fs::read(out.join("timeseries.csv")).unwrap());
        headrooms.push(summary(&out)["delay_headroom"].clone());
    }
    assert_eq!(outs[0], outs[1]);
    // Both reports hold the same headroom: the ages of the adversary's
    // frames, within [300, 900] ms, against the margins at 300 ms.
    assert_eq!(headrooms[0], headrooms[1]);
    let h = &headrooms[0];
    let max = h["estimate_age_max_ms"].as_f64().unwrap();
    let p999 = h["estimate_age_p999_ms"].as_f64().unwrap();
    assert!(
        (300.0..=900.0).contains(&p999) && p999 <= max && max <= 900.0,
        "{h}"
    );
    let k = h["loop_gain_per_s"].as_f64().unwrap();
    let worst = h["worst_case_margin_ms"].as_f64().unwrap();
    assert!((worst - 1500.0 / k).abs() < 1e-9, "{h}");
    assert_eq!(
        h["max_age_headroom_to_worst_case_ms"].as_f64().unwrap(),
        worst - max
    );
}

/// A latency at or above the constant margin is refused with exit 2
/// before anything runs.
#[test]
fn jitter_margin_refuses_a_latency_beyond_the_constant_margin() {
    let dir = TempDir::new("jitter-refused");
    let out = dir.join("out").display().to_string();
    let done = run_supervisor(
        &[
            "sweep",
            "--out",
            &out,
            "--jitter-margin",
            "--delays-ms",
            "0,1500",
            "--controllers",
            "stp",
        ],
        &[],
    );
    assert_eq!(done.code(), Some(2), "{}", done.stderr);
    assert!(
        done.stderr
            .contains("latency 1500 ms is at or above the stp controller's constant-delay margin"),
        "{}",
        done.stderr
    );
    assert!(!dir.join("out").join("points").exists());
}

/// `--cost` at one latency, quick, in process, for the 1 kHz camera and
/// camera30: the measured mean squared error after the step and the linear
/// loop's with the same camera agree within 15 % (measured: the linear
/// loop is 5–10 % below, the hand's lags add a little error), jitter on
/// the 1 kHz camera barely changes it (the newest-frame rule), and the
/// slower camera costs more.
#[test]
fn cost_measured_and_linear_agree_for_both_cameras() {
    use supervisor::sweep::cost::{run_cost, COST_CSV_HEADER};
    let mut costs = Vec::new();
    for preset in [VisionPreset::Ideal, VisionPreset::Camera30] {
        let dir = TempDir::new("cost");
        let mut base = StackConfig::default();
        base.vision.preset = preset;
        let opts = SweepOptions {
            cost: true,
            cost_jitters_ms: vec![0.0, 500.0],
            base,
            ..quick(dir.path(), vec![ControllerKind::Stp], vec![500.0])
        };
        let report = run_cost(&opts, &InProcessRunner).unwrap();
        assert_eq!(report.points.len(), 2);
        for p in &report.points {
            let ratio = p.linear_to_measured.unwrap();
            assert!((0.85..=1.15).contains(&ratio), "{p:?}");
            assert!(p.stable, "{p:?}");
        }
        // The plot beside the table: a panel per controller, a line per jitter.
        let svg = std::fs::read_to_string(dir.path().join("cost.svg")).unwrap();
        for label in ["J = 0 ms", "J = 500 ms", "mean squared error"] {
            assert!(svg.contains(label), "cost.svg lacks {label:?}");
        }
        let csv = std::fs::read_to_string(dir.path().join("cost.csv")).unwrap();
        assert_eq!(csv.lines().next().unwrap(), COST_CSV_HEADER);
        assert_eq!(csv.lines().count(), 3);
        costs.push(report.points);
    }
    let ideal = &costs[0];
    let (j0, j500) = (
        ideal[0].measured_mse_deg2.unwrap(),
        ideal[1].measured_mse_deg2.unwrap(),
    );
    assert!((j500 / j0 - 1.0).abs() < 0.05, "{j0} {j500}");
    assert_eq!(costs[1][0].frame_rate_hz, 30.0);
    assert!(costs[1][0].measured_mse_deg2.unwrap() > j0, "{costs:?}");
}
