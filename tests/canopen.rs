//! The stack with the hardware backend (`canopen`) against the real
//! `drive-emu` binary over cannelloni UDP on loopback, in real time: the
//! grasp held through the CiA 402 master, and an emulated overcurrent
//! taking every drive to quick stop and ending the run.
//!
//! `drive-emu` belongs to the hand-io package, and cargo builds another
//! package's binaries only for that package's own tests: these tests look
//! for it beside the supervisor executable and fail, saying so, when it is
//! missing (`.ci/run` builds every binary first). They run one at a time
//! ([`serial`]): each is a real-time stack of five processes. No assertion
//! is on a duration: states, flags, counts, exit codes and files.

use stack_tests::*;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use hand_io::flags;

/// The shipped configuration of the CANopen experiment.
fn config() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("../supervisor/configs/canopen-emulator.toml")
}

/// Faults: TPDO missing, heartbeat lost, EMCY, drive state, quick stop,
/// refused command.
const FAULTS: u32 = flags::TPDO_MISSING
    | flags::HEARTBEAT_LOST
    | flags::EMERGENCY
    | flags::DRIVE_STATE
    | flags::QUICK_STOP
    | flags::COMMAND_REFUSED
    | flags::OPERATOR_STOP;

fn canopen_args(out: &Path, instance: &str, duration: &str) -> Vec<String> {
    let mut a = run_args(out, "realtime", duration, Some(&config()), instance);
    a.retain(|x| x != "--mode" && x != "realtime");
    a
}

#[test]
fn the_stack_holds_the_grasp_through_canopen_against_the_emulator() {
    let _serial = serial();
    binary("drive-emu");
    let dir = TempDir::new("can");
    let out = dir.join("report");
    let instance = unique_instance("can");
    let mut args = canopen_args(&out, &instance, "2.5");
    args.push("--start-emulator".into());
    let run = run_supervisor(&strs(&args), &[]);
    assert_eq!(run.code(), Some(0), "{}", run.stderr);

    for f in ["timeseries.csv", "summary.json", "fig3.svg", "config.toml"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let s = summary(&out);
    assert!(s["run"]["failure"].is_null(), "{}", s["run"]);
    assert!(s["stopped"].is_null(), "{}", s["stopped"]);
    assert_eq!(s["grasp_lost"], false);
    // The effective configuration says what ran: the canopen backend at
    // the CAN cycle, against the emulator the supervisor started.
    let cfg = hand_stack::config::StackConfig::load(Some(&out.join("config.toml"))).unwrap();
    assert_eq!(cfg.plant.backend, hand_stack::config::PlantBackend::Canopen);
    assert_eq!(cfg.plant.control_period_ms, 4.0);
    let remote: std::net::SocketAddr = cfg.plant.canopen.remote_udp.parse().unwrap();
    assert!(remote.ip().is_loopback());

    // Every drive enabled, the emulator's ground truth received, no fault.
    let c = &s["canopen"];
    assert_eq!(c["enabled_at_start"], 8, "{c}");
    assert_eq!(c["nodes"], serde_json::json!([1, 2, 3, 4, 5, 6, 7, 8]));
    assert!(c["stop_reason"].is_null(), "{c}");
    assert!(c["emergencies"].as_array().unwrap().is_empty(), "{c}");
    let seen = c["flags_seen"].as_u64().unwrap() as u32;
    assert_eq!(
        seen & FAULTS,
        0,
        "fault flags in the plant states: {seen:#x}"
    );
    assert!(c["ground_truth_sets"].as_u64().unwrap() > 0, "{c}");
    for d in c["drive_states_at_end"].as_array().unwrap() {
        assert!(
            d.as_str().unwrap().ends_with("Operation enabled"),
            "{d} (before the shutdown)"
        );
    }
    assert!(c["syncs_in_run"].as_u64().unwrap() > 0);

    // The grasp holds, and θ_o (the emulated hand's) follows the target:
    // still before the step at 1 s, moving toward 3° after it.
    let rows = timeseries(&out);
    assert!(rows.len() > 100, "{} rows", rows.len());
    let (t, th, thd) = (
        column("t_s"),
        column("theta_o_deg"),
        column("theta_o_desired_deg"),
    );
    let (dn1, dn2) = (column("d_n1_mm"), column("d_n2_mm"));
    for r in &rows {
        assert!(r[th].is_finite() && r[dn1] > 0.5 && r[dn2] > 0.5, "{r:?}");
        assert!(
            (r[th] - r[thd]).abs() <= 3.0 + 0.2,
            "θ_o {} far from θ_o^d {} at {} s",
            r[th],
            r[thd],
            r[t]
        );
        if r[t] < 1.0 {
            assert!(r[th].abs() < 0.2, "θ_o {} before the step", r[th]);
        }
    }
    let last = rows.last().unwrap();
    assert!(
        last[t] > 2.0 && last[th] > 1.0 && last[th] < 3.2,
        "θ_o {} at {} s",
        last[th],
        last[t]
    );
    // The controller saw the emulated hand through the camera.
    assert!(rows
        .iter()
        .any(|r| r[column("theta_o_measured_deg")].is_finite()));
    assert!(
        s["latency"]["sensor_to_actuator"]["count"]
            .as_u64()
            .unwrap()
            > 0
    );
}

#[test]
fn an_overcurrent_stops_every_drive_and_the_run() {
    let _serial = serial();
    // The emulator, started here with an overcurrent of node 3 one second
    // after the drives were enabled, found with --drive-udp.
    let mut emu = Command::new(binary("drive-emu"))
        .args([
            "--listen",
            "127.0.0.1:0",
            "--duration-s",
            "120",
            "--overcurrent-node",
            "3",
            "--overcurrent-at-s",
            "1.0",
        ])
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit())
        .spawn()
        .expect("drive-emu starts");
    let mut line = String::new();
    BufReader::new(emu.stdout.take().unwrap())
        .read_line(&mut line)
        .unwrap();
    let addr = line
        .trim()
        .strip_prefix("drive-emu: listening on ")
        .unwrap_or_else(|| panic!("{line:?}"))
        .to_string();
    let _emu = Reaped {
        child: Some(emu),
        stdout_lines: None,
    };

    let dir = TempDir::new("can-oc");
    let out = dir.join("report");
    let instance = unique_instance("can-oc");
    let mut args = canopen_args(&out, &instance, "5");
    args.extend(["--drive-udp".into(), addr]);
    let run = run_supervisor(&strs(&args), &[]);
    assert_eq!(run.code(), Some(1), "{}", run.stderr);
    assert!(
        run.stderr
            .contains("the plant stopped: every drive was stopped"),
        "{}",
        run.stderr
    );

    // The report is written and says what happened.
    for f in ["timeseries.csv", "summary.json", "config.toml"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    let s = summary(&out);
    assert!(s["run"]["failure"].is_null(), "a safety stop, not a crash");
    let stopped = s["stopped"].as_str().unwrap();
    assert!(
        stopped.contains("quick stop") && stopped.contains("node 3") && stopped.contains("0x2310"),
        "{stopped}"
    );
    let c = &s["canopen"];
    assert_eq!(c["stop_node"], 3, "{c}");
    assert!(c["drives_stopped_at_s"].as_f64().unwrap() < 5.0);
    let seen = c["flags_seen"].as_u64().unwrap() as u32;
    assert_eq!(
        seen & (flags::EMERGENCY | flags::QUICK_STOP),
        flags::EMERGENCY | flags::QUICK_STOP,
        "{seen:#x}"
    );
    assert!(
        c["emergencies"]
            .as_array()
            .unwrap()
            .iter()
            .any(|e| e.as_str().unwrap().contains("node 3: 0x2310")),
        "{c}"
    );
    // Every drive stopped: the faulted one in Fault, the others in quick
    // stop, as the master left them.
    for d in c["drive_states_at_end"].as_array().unwrap() {
        let d = d.as_str().unwrap();
        let want = if d.starts_with("node 3:") {
            "Fault"
        } else {
            "Quick stop active"
        };
        assert!(d.ends_with(want), "{d}");
    }
    // The run ended at the stop, well before its 5 s.
    let rows = timeseries(&out);
    let t_end = rows.last().map_or(0.0, |r| r[column("t_s")]);
    assert!(t_end < 4.5, "rows up to {t_end} s");
}
