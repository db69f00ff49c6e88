//! A real-time run's interval logs (`histograms/NAME.hlog`) read by an
//! independent implementation: Python's `hdrhistogram` package
//! (`HistogramLogReader`, `tests/python/read_hlog.py`, in the Python
//! readers' environment, `target/python-venv`). Every log's intervals
//! are the run's seconds, one second long, and their counts add up to the
//! `.hgrm`'s total and the report's count; the per-second plot is drawn.

use stack_tests::*;

use std::path::Path;
use std::process::Command;

/// What `read_hlog.py` read: each log's intervals.
fn read_logs(run: &Path) -> serde_json::Value {
    let python = python_venv("python-venv", "tests/python/requirements.txt");
    let out = Command::new(python)
        .arg(repo_root().join("tests/python/read_hlog.py"))
        .arg(run)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("running read_hlog.py");
    assert!(
        out.status.success(),
        "read_hlog.py failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    serde_json::from_slice(&out.stdout).expect("read_hlog.py prints JSON")
}

#[test]
fn python_reads_every_interval_log_and_the_counts_add_up() {
    let _serial = serial();
    let dir = TempDir::new("hlog");
    let out = dir.join("report");
    let instance = unique_instance("hlog");
    let run = run_supervisor(
        &strs(&run_args(&out, "realtime", "3", None, &instance)),
        &[],
    );
    assert_eq!(run.code(), Some(0), "{}", run.stderr);
    let s = summary(&out);
    let logs = read_logs(&out);
    let logs = logs.as_object().expect("one entry per log");
    // Real time: every histogram has values, so every one has its log.
    assert_eq!(logs.len(), 8, "{:?}", logs.keys().collect::<Vec<_>>());
    for (name, intervals) in logs {
        let intervals = intervals.as_array().unwrap();
        let counts: Vec<u64> = intervals
            .iter()
            .map(|i| i["count"].as_u64().unwrap())
            .collect();
        let total = hgrm_total_count(&out.join(format!("histograms/{name}.hgrm")));
        assert_eq!(counts.iter().sum::<u64>(), total, "{name}: {counts:?}");
        assert_eq!(Some(total), s["latency"][name]["count"].as_u64(), "{name}");
        // The run's three seconds, in order, each 1 s long (the plant's
        // stopping cycles after the end are not recorded).
        let starts: Vec<f64> = intervals
            .iter()
            .map(|i| i["start_s"].as_f64().unwrap())
            .collect();
        assert_eq!(starts.len(), 3, "{name}: {starts:?}");
        for (k, t) in starts.iter().enumerate() {
            assert!((t - k as f64).abs() < 1e-3, "{name}: {starts:?}");
        }
        assert!(intervals.iter().all(|i| i["length_s"] == 1.0), "{name}");
        // The largest interval max is the run's max: the same bucket's top.
        let max = intervals
            .iter()
            .map(|i| i["max_ns"].as_u64().unwrap())
            .max()
            .unwrap();
        let run_max = s["latency"][name]["max_ns"].as_u64().unwrap();
        assert_eq!(max, run_max, "{name}");
    }
    // The plant runs one cycle per sample: 1000 values in each second.
    let plant: Vec<u64> = logs["plant_compute"]
        .as_array()
        .unwrap()
        .iter()
        .map(|i| i["count"].as_u64().unwrap())
        .collect();
    assert_eq!(plant, [1000, 1000, 1000]);
    let svg = std::fs::read_to_string(out.join("histograms/latency_per_second.svg"))
        .expect("latency_per_second.svg");
    for name in logs.keys() {
        assert!(svg.contains(name.as_str()), "{name} has no panel");
    }
}
