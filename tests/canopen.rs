//! The stack with the hardware backend (`canopen`) against the real
//! `drive-emu` binary over cannelloni UDP on loopback, in real time: the
//! grasp held through the CiA 402 master; an emulated overcurrent taking
//! every drive to quick stop, ending the run as its failure, and the
//! operator's fault reset (`--clear-faults`) the next start needs; a drive
//! of another identity refused with what it answered; an address off
//! loopback refused before anything starts.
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
    canopen_args_with(out, instance, duration, &config())
}

fn canopen_args_with(out: &Path, instance: &str, duration: &str, cfg: &Path) -> Vec<String> {
    let mut a = run_args(out, "realtime", duration, Some(cfg), instance);
    a.retain(|x| x != "--mode" && x != "realtime");
    a
}

/// The shipped configuration with `lines` added to its `[plant.canopen]`
/// (its last table), written into `dir`.
fn config_with(dir: &TempDir, name: &str, lines: &str) -> PathBuf {
    let shipped = std::fs::read_to_string(config()).expect("the shipped configuration");
    write_config(dir, name, &format!("{shipped}\n{lines}\n"))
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
    for d in c["drive_states_before_shutdown"].as_array().unwrap() {
        let d = d.as_str().unwrap();
        assert!(
            d.contains(": Operation enabled (statusword 0x") && d.ends_with("NMT Operational"),
            "{d} (before the shutdown)"
        );
    }
    // After the orderly shutdown, what the drives were really left in.
    let at_end = c["drive_states_at_end"].as_array().unwrap();
    assert_eq!(at_end.len(), 8);
    for d in at_end {
        let d = d.as_str().unwrap();
        assert!(
            d.contains(": Switch on disabled (statusword 0x") && d.ends_with(", NMT Stopped"),
            "{d} (after the shutdown)"
        );
    }
    assert!(c["syncs_in_run"].as_u64().unwrap() > 0);
    // The plant said which addresses the bus uses, the bound port included.
    let bus_line = run
        .stderr
        .lines()
        .find(|l| l.contains("plant: the CAN bus is cannelloni UDP from 127.0.0.1:"))
        .unwrap_or_else(|| panic!("no bus address line in\n{}", run.stderr));
    assert!(
        bus_line.ends_with(&format!("to the gateway {remote} (loopback only)"))
            && !bus_line.contains("127.0.0.1:0 "),
        "{bus_line}"
    );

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

/// `drive-emu` on a free loopback port with `args` and no configuration
/// file (the paper's hand, the emulator's own identity); its address, and
/// the process (stopped when dropped).
fn start_emulator(args: &[&str]) -> (String, Reaped) {
    let mut emu = Command::new(binary("drive-emu"))
        .args(["--listen", "127.0.0.1:0", "--duration-s", "120"])
        .args(args)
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
    let reaped = Reaped {
        child: Some(emu),
        stdout_lines: None,
    };
    (addr, reaped)
}

#[test]
fn an_overcurrent_stops_every_drive_and_the_run() {
    let _serial = serial();
    // The emulator, started here, found with --drive-udp. The same drives
    // serve three runs: the plant binds one port in each, which the
    // emulator is given as its peer (it answers only its peer).
    let plant_port = std::net::UdpSocket::bind("127.0.0.1:0")
        .and_then(|s| s.local_addr())
        .expect("a free UDP port")
        .port();
    let plant_udp = format!("127.0.0.1:{plant_port}");
    // An overcurrent of node 3 one second after the drives were enabled.
    let (addr, _emu) = start_emulator(&[
        "--peer",
        &plant_udp,
        "--overcurrent-node",
        "3",
        "--overcurrent-at-s",
        "1.0",
    ]);

    let dir = TempDir::new("can-oc");
    let out = dir.join("report");
    let instance = unique_instance("can-oc");
    let local = format!("local_udp = \"{plant_udp}\"");
    let first = config_with(&dir, "first.toml", &local);
    let mut args = canopen_args_with(&out, &instance, "5", &first);
    args.extend(["--drive-udp".into(), addr.clone()]);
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
    // The safety stop is the run's failure: which drive, which EMCY.
    let failure = &s["run"]["failure"];
    assert_eq!(failure["process"], "plant", "{failure}");
    assert_eq!(failure["node"], 3, "{failure}");
    assert_eq!(failure["emergency_code"], "0x2310", "{failure}");
    assert!(failure["exit_code"].is_null(), "a safety stop, not a crash");
    let reason = failure["reason"].as_str().unwrap();
    assert!(reason.contains("EMCY from node 3: 0x2310"), "{reason}");
    assert_eq!(
        failure["at_s"], s["canopen"]["drives_stopped_at_s"],
        "{failure}"
    );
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
    // stop, as the master held them; then the orderly shutdown left the
    // others in Switch on disabled, and every one NMT Stopped.
    let before = c["drive_states_before_shutdown"].as_array().unwrap();
    let at_end = c["drive_states_at_end"].as_array().unwrap();
    assert_eq!((before.len(), at_end.len()), (8, 8));
    for (b, e) in before.iter().zip(at_end) {
        let (b, e) = (b.as_str().unwrap(), e.as_str().unwrap());
        let (want_before, want_end) = if b.starts_with("node 3:") {
            ("Fault", "Fault")
        } else {
            ("Quick stop active", "Switch on disabled")
        };
        assert!(
            b.contains(&format!(": {want_before} (statusword 0x")),
            "{b}"
        );
        assert!(
            e.contains(&format!(": {want_end} (statusword 0x")) && e.ends_with(", NMT Stopped"),
            "{e}"
        );
    }
    // The run ended at the stop, well before its 5 s.
    let rows = timeseries(&out);
    let t_end = rows.last().map_or(0.0, |r| r[column("t_s")]);
    assert!(t_end < 4.5, "rows up to {t_end} s");

    the_next_start_needs_the_operators_fault_reset(&dir, &instance, &addr, &local);
}

/// After the overcurrent: the next start on the same drives (at `addr`,
/// the plant at `local`), without the NMT reset that would clear the
/// fault, is refused, naming the faulted drive and the operator's fault
/// reset; with `--clear-faults` it runs.
fn the_next_start_needs_the_operators_fault_reset(
    dir: &TempDir,
    instance: &str,
    addr: &str,
    local: &str,
) {
    let no_reset = config_with(
        dir,
        "no-reset.toml",
        &format!("{local}\nreset_nodes_at_start = false"),
    );
    let refused_out = dir.join("refused");
    let mut args = canopen_args_with(&refused_out, instance, "1", &no_reset);
    args.extend(["--drive-udp".into(), addr.to_string()]);
    let run = run_supervisor(&strs(&args), &[]);
    assert_eq!(run.code(), Some(1), "{}", run.stderr);
    assert!(
        run.stderr.contains(
            "drive node 3 is in Fault (error code 0x603F = 0x2310: continuous overcurrent"
        ) && run.stderr.contains(
            "start with the operator's fault reset (clear_faults_at_start) \
             (on the command line: `supervisor run --clear-faults`)"
        ),
        "{}",
        run.stderr
    );
    // With the operator's fault reset it starts, and the run's
    // configuration records the order.
    let cleared_out = dir.join("cleared");
    let mut args = canopen_args_with(&cleared_out, instance, "1", &no_reset);
    args.extend([
        "--drive-udp".into(),
        addr.to_string(),
        "--clear-faults".into(),
    ]);
    let run = run_supervisor(&strs(&args), &[]);
    assert!(!run.stderr.contains("is in Fault"), "{}", run.stderr);
    // What the run does once started depends on the hand the safety stop
    // released: nothing re-grasps the emulated object between runs, and
    // from some of the states the stop leaves it in (how many SYNCs each
    // run's stop and refused start took, which varies with the machine's
    // load) the thumb's contact opens as the holding torques come back
    // (d_n -0.0007 mm on a loaded machine). Either the run holds to its
    // end, or it ends on that ground truth; never on the start.
    match run.code() {
        Some(0) => {}
        Some(1) => assert!(
            run.stderr
                .contains("the plant stopped: the emulated hand lost the grasp"),
            "{}",
            run.stderr
        ),
        other => panic!("exit {other:?}: {}", run.stderr),
    }
    let cfg =
        hand_stack::config::StackConfig::load(Some(&cleared_out.join("config.toml"))).unwrap();
    assert!(cfg.plant.canopen.clear_faults_at_start);
    assert!(!cfg.plant.canopen.reset_nodes_at_start);
    assert_eq!(summary(&cleared_out)["canopen"]["enabled_at_start"], 8);
}

#[test]
fn a_drive_of_another_identity_is_refused_with_what_it_answered() {
    let _serial = serial();
    binary("drive-emu");
    let dir = TempDir::new("can-id");
    // The configuration expects Maxon drives; the emulator, started
    // without it, answers with its own vendor id. (`--start-emulator`
    // would hand it the configuration, and it would answer as configured.)
    let (addr, _emu) = start_emulator(&[]);
    let maxon = config_with(&dir, "maxon.toml", "vendor_id = 0xFB");
    let out = dir.join("report");
    let instance = unique_instance("can-id");
    let mut args = canopen_args_with(&out, &instance, "1", &maxon);
    args.extend(["--drive-udp".into(), addr]);
    let run = run_supervisor(&strs(&args), &[]);
    assert_eq!(run.code(), Some(1), "{}", run.stderr);
    assert!(
        run.stderr.contains(
            "drive node 1 answered, but is not the configured product: its 0x1018:1 (vendor id) \
             is 0x48414E44 (the drive emulator), expected 0x000000FB (Maxon)"
        ) && run
            .stderr
            .contains("plant.canopen.vendor_id = 0x48414E44 in the configuration"),
        "{}",
        run.stderr
    );
    assert!(!run.stderr.contains("nothing answering"), "{}", run.stderr);
}

#[test]
fn an_address_off_loopback_is_refused_before_anything_starts() {
    let _serial = serial();
    let dir = TempDir::new("can-any");
    let any = config_with(&dir, "any.toml", "local_udp = \"0.0.0.0:0\"");
    let out = dir.join("report");
    let instance = unique_instance("can-any");
    let run = run_supervisor(&strs(&canopen_args_with(&out, &instance, "1", &any)), &[]);
    assert_eq!(run.code(), Some(2), "{}", run.stderr);
    assert!(
        run.stderr
            .contains("plant.canopen.local_udp = \"0.0.0.0:0\" is off loopback")
            && run.stderr.contains("set plant.canopen.allow_remote = true"),
        "{}",
        run.stderr
    );
    assert!(!out.exists(), "nothing may start, not even the report");
    // The key the message names lets the same address through the check.
    let allowed = config_with(
        &dir,
        "allowed.toml",
        "local_udp = \"0.0.0.0:0\"\nallow_remote = true",
    );
    let cfg = hand_stack::config::StackConfig::load(Some(&allowed)).unwrap();
    assert!(cfg.plant.canopen.allow_remote);
}
