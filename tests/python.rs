//! Python readers of a running stack: iceoryx2's official Python bindings
//! (0.10) and the repository's `crates/hand-bus/python/hand_bus.py` (the
//! ctypes layouts and type names of the samples) read the topics of a real
//! stack while it runs (`tests/python/read_topics.py`), and what they read
//! is checked against the run's own record: the states against the
//! timeseries rows with the same sample number, the plant's records
//! against the same rows, the estimates against the records' commands.
//! And the example that loads a recording (`load_mcap.py`, with Python's
//! `mcap` reader and numpy) gives back the rows of the run it recorded.
//!
//! The environment (`target/python-venv`, pinned by
//! `tests/python/requirements.txt`) is built by `tests/setup-venv` when
//! missing; no Python fails the test, saying what to install.

use stack_tests::*;

use std::collections::HashMap;
use std::path::Path;
use std::process::{Command, Stdio};

use serde_json::Value;

/// One sample as the Python reader wrote it.
struct Read {
    topic: String,
    sample: Value,
}

/// A float the reader wrote as its Python repr (every bit kept).
fn float(v: &Value) -> f64 {
    let text = v
        .as_str()
        .unwrap_or_else(|| panic!("{v} is not a float's repr"));
    text.parse().unwrap_or_else(|e| panic!("{text:?}: {e}"))
}

fn uint(v: &Value) -> u64 {
    v.as_u64()
        .unwrap_or_else(|| panic!("{v} is not an unsigned integer"))
}

fn read_lines(path: &Path) -> Vec<Read> {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    text.lines()
        .map(|l| {
            let v: Value = serde_json::from_str(l).unwrap_or_else(|e| panic!("{l:?}: {e}"));
            Read {
                topic: v["topic"].as_str().expect("topic").to_owned(),
                sample: v["sample"].clone(),
            }
        })
        .collect()
}

/// Starts the Python reader on `instance`, writing into `out`; its stdout
/// is a pipe.
fn start_reader(python: &Path, instance: &str, out: &Path) -> Reaped {
    let child = Command::new(python)
        .arg(repo_root().join("tests/python/read_topics.py"))
        .args(["--instance", instance, "--out"])
        .arg(out)
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("starting the Python reader");
    Reaped {
        child: Some(child),
        stdout_lines: None,
    }
}

/// Every state read within the run equals the timeseries row of its
/// sample number; returns how many were compared. (The plant publishes on
/// after the run's last sample, holding, until the supervisor stops it.)
fn assert_states_are_the_rows(states: &[&Value], rows: &[Vec<f64>]) -> usize {
    let (theta_o, theta_11, theta_21, d_n1) = (
        column("theta_o_deg"),
        column("theta_11_deg"),
        column("theta_21_deg"),
        column("d_n1_mm"),
    );
    let mut last_seq = None;
    let mut compared = 0;
    for s in states {
        let seq = uint(&s["seq"]);
        assert!(
            last_seq < Some(seq),
            "states out of order: {seq} after {last_seq:?}"
        );
        last_seq = Some(seq);
        let Some(row) = rows.get(seq as usize) else {
            continue;
        };
        compared += 1;
        assert_eq!(
            row[theta_o],
            float(&s["theta_o"]).to_degrees(),
            "θo of {seq}"
        );
        assert_eq!(
            row[theta_11],
            float(&s["theta11"]).to_degrees(),
            "θ11 of {seq}"
        );
        assert_eq!(
            row[theta_21],
            float(&s["theta21"]).to_degrees(),
            "θ21 of {seq}"
        );
        assert_eq!(row[d_n1], float(&s["d_n"][0]) * 1e3, "d_n1 of {seq}");
        assert_eq!(uint(&s["reserved"]), 0, "the padding of {seq} is zeroed");
    }
    compared
}

/// Every record read holds the torques of its row; returns the commands'
/// estimates (estimate seq → θo used) for the estimate check.
fn assert_records_are_the_rows(records: &[&Value], rows: &[Vec<f64>]) -> HashMap<u64, f64> {
    let (u11, u12, u21, u22) = (
        column("u_11_nm"),
        column("u_12_nm"),
        column("u_21_nm"),
        column("u_22_nm"),
    );
    let mut used = HashMap::new();
    for r in records {
        let seq = uint(&r["state"]["seq"]);
        let Some(row) = rows.get(seq as usize) else {
            continue; // after the run's last sample
        };
        let torques: Vec<f64> = r["torques"]
            .as_array()
            .expect("torques")
            .iter()
            .map(float)
            .collect();
        assert_eq!(
            [row[u11], row[u12], row[u21], row[u22]],
            [torques[0], torques[1], torques[3], torques[4]],
            "torques of {seq}"
        );
        let command = &r["command"];
        let estimate_seq = uint(&command["estimate_seq"]);
        if uint(&r["source"]) == 0 && estimate_seq != u64::MAX {
            used.insert(estimate_seq, float(&command["estimate_theta_o"]));
        }
    }
    used
}

#[test]
fn python_reads_a_running_stack_as_the_run_records_it() {
    binary("plant");
    let python = python_venv("python-venv", "tests/python/requirements.txt");
    let _serial = serial();
    let dir = TempDir::new("python-live");
    let instance = unique_instance("python");
    let read_path = dir.join("read.jsonl");
    let out = dir.join("run");

    let mut reader = start_reader(&python, &instance, &read_path);
    let mut said = reader
        .child
        .as_mut()
        .and_then(|c| c.stdout.take())
        .expect("piped");
    let run = run_supervisor(
        &strs(&run_args(&out, "realtime", "3", None, &instance)),
        &[],
    );
    assert_eq!(run.code(), Some(0), "{}", run.stderr);
    assert!(reader.wait().success(), "the Python reader failed");
    let mut stdout = String::new();
    std::io::Read::read_to_string(&mut said, &mut stdout).expect("the reader's stdout");
    // A reader of another layout version is refused, and told what to do.
    assert!(
        stdout.contains("stale layout: ") && stdout.contains("carries another layout than"),
        "{stdout}"
    );

    let rows = timeseries(&out);
    assert_eq!(rows.len(), 3000, "one row per sample");
    let read = read_lines(&read_path);
    let of = |topic: &str| -> Vec<&Value> {
        read.iter()
            .filter(|r| r.topic == topic)
            .map(|r| &r.sample)
            .collect()
    };
    let (states, records, estimates) =
        (of("plant/state"), of("plant/record"), of("vision/estimate"));
    // The reader polls every 2 ms with buffers of 64: it cannot keep every
    // sample on a loaded machine, but far more than these.
    assert!(records.len() >= 100, "{} records read", records.len());
    assert!(estimates.len() >= 10, "{} estimates read", estimates.len());

    let compared = assert_states_are_the_rows(&states, &rows);
    assert!(compared >= 100, "{compared} states of the run read");
    let used = assert_records_are_the_rows(&records, &rows);
    let mut checked = 0;
    for e in &estimates {
        if let Some(theta) = used.get(&uint(&e["seq"])) {
            assert_eq!(
                float(&e["theta_o_measured"]),
                *theta,
                "estimate {}",
                e["seq"]
            );
            checked += 1;
        }
    }
    assert!(
        checked >= 5,
        "only {checked} estimates were used by a record read"
    );
}

/// The columns `load_mcap.py --topic TOPIC` prints for a recording.
fn mcap_columns(python: &Path, mcap: &Path, topic: &str) -> serde_json::Map<String, Value> {
    let out = Command::new(python)
        .arg(repo_root().join("crates/hand-bus/python/examples/load_mcap.py"))
        .arg(mcap)
        .args(["--topic", topic])
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("running load_mcap.py");
    assert!(out.status.success(), "{}", output_of("load_mcap.py", &out));
    match serde_json::from_slice(&out.stdout).expect("load_mcap.py prints JSON") {
        Value::Object(columns) => columns,
        other => panic!("not a map of columns: {other}"),
    }
}

#[test]
fn the_python_example_loads_a_recording_as_the_run_wrote_it() {
    let python = python_venv("python-venv", "tests/python/requirements.txt");
    let dir = TempDir::new("python-mcap");
    let out = dir.join("run");
    let instance = unique_instance("python-mcap");
    let mut args = run_args(&out, "lockstep", "2", None, &instance);
    args.push("--record".into());
    let run = run_supervisor(&strs(&args), &[]);
    assert_eq!(run.code(), Some(0), "{}", run.stderr);

    let rows = timeseries(&out);
    assert_eq!(rows.len(), 2000);
    let columns = mcap_columns(&python, &out.join("run.mcap"), "/plant/record");
    let column_of = |name: &str| -> Vec<&Value> {
        columns[name]
            .as_array()
            .unwrap_or_else(|| panic!("no column {name}"))
            .iter()
            .collect()
    };
    let seq: Vec<u64> = column_of("state.seq").into_iter().map(uint).collect();
    // Lockstep records every sample, in order, and nothing after the run.
    assert_eq!(seq, (0..2000).collect::<Vec<u64>>());
    let theta_o = column_of("state.theta_o");
    let u11 = column_of("torques[0]");
    let (theta_col, u11_col) = (column("theta_o_deg"), column("u_11_nm"));
    for (k, row) in rows.iter().enumerate() {
        assert_eq!(row[theta_col], float(theta_o[k]).to_degrees(), "θo of {k}");
        assert_eq!(row[u11_col], float(u11[k]), "u11 of {k}");
    }
}
