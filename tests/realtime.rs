//! Real-time mode and the safety paths that need it: the report and its
//! histograms, the watchdog after the controller's death, refused
//! commands, a hung child, SIGINT.
//!
//! The tests of this file run one at a time ([`serial`]): each is a
//! real-time stack of three processes on a small machine, and two at once
//! would only measure each other. Nothing here asserts a duration: counts,
//! sequence numbers, flags, exit codes and files.

use stack_tests::*;

use std::time::{Duration, Instant};

use hand_bus::{Bus, PlantState, TorqueCommand, WaitStrategy, NOT_MEASURED};

/// Every histogram of a run's report, by the name of its file.
const HISTOGRAMS: [&str; 8] = hand_bus::AGGREGATE_HISTOGRAMS;

#[test]
fn realtime_run_writes_the_report_with_every_histogram() {
    let _serial = serial();
    let dir = TempDir::new("rt");
    let out = dir.join("report");
    let instance = unique_instance("rt");
    let run = run_supervisor(
        &strs(&run_args(&out, "realtime", "3", None, &instance)),
        &[],
    );
    assert_eq!(run.code(), Some(0), "{}", run.stderr);

    // The files of `simulate`, and they parse.
    for f in ["timeseries.csv", "summary.json", "fig3.svg", "config.toml"] {
        assert!(out.join(f).is_file(), "{f} missing");
    }
    hand_stack::config::StackConfig::load(Some(&out.join("config.toml")))
        .expect("config.toml loads");
    assert!(out.join("histograms/latency.svg").is_file());
    let s = summary(&out);
    let rows = timeseries(&out);
    assert_eq!(s["run"]["mode"], "realtime");
    assert_eq!(s["run"]["rows_written"].as_u64(), Some(rows.len() as u64));
    assert!(s["run"]["failure"].is_null());

    // Every histogram: as many values as its process recorded cycles (the
    // plant's answer latency, plus the cycles whose command came late),
    // the same count in its .hgrm file, and the statistics asked for. The
    // plant runs exactly one cycle per sample (catch-up); the controller
    // and vision may skip samples on a loaded machine, which their
    // sequence gaps count, never more than the run's 3000.
    let samples = 3000;
    let records = |p: &str| s["processes"][p]["telemetry_records"].as_u64().unwrap();
    for p in ["vision", "controller"] {
        let gaps = s["processes"][p]["sequence_gaps"].as_u64().unwrap();
        assert!(records(p) + gaps <= samples, "{p}: {}", s["processes"][p]);
        assert!(records(p) > 0, "{p}");
    }
    let late = s["latency_notes"]["plant_commands_late"].as_u64().unwrap();
    for name in HISTOGRAMS {
        let h = &s["latency"][name];
        let count = h["count"].as_u64().unwrap_or_else(|| panic!("{name}: {h}"));
        let recorded = match name.split('_').next().unwrap() {
            "plant" => samples,
            "sensor" => samples - late,
            "vision" => records("vision"),
            _ => records("controller"),
        };
        if name == "estimate_age" {
            // None before the controller's first estimate.
            assert!(
                count <= recorded && count > 0,
                "{name}: {count} of {recorded}"
            );
        } else {
            assert_eq!(count, recorded, "{name}");
        }
        assert_eq!(
            hgrm_total_count(&out.join(format!("histograms/{name}.hgrm"))),
            count,
            "{name}"
        );
        for key in ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"] {
            assert!(h[key].is_u64(), "{name}.{key}");
        }
        assert!(
            h["p50_ns"].as_u64() <= h["p99_ns"].as_u64()
                && h["p99_ns"].as_u64() <= h["max_ns"].as_u64()
        );
    }
    for p in ["plant", "vision", "controller"] {
        let proc = &s["processes"][p];
        for key in ["deadline_misses", "sequence_gaps"] {
            assert!(proc[key].is_u64(), "{p}.{key}");
        }
        assert!(proc["fifo_granted"].is_boolean(), "{p}");
        // The default's PM QoS request (0 µs): held, or refused saying why.
        match proc["cpu_dma_latency_us"].as_u64() {
            Some(us) => assert_eq!(us, 0, "{p}"),
            None => assert!(
                proc["rt_warnings"]
                    .as_array()
                    .unwrap()
                    .iter()
                    .any(|w| w.as_str().unwrap().contains("/dev/cpu_dma_latency")),
                "{p}: {proc}"
            ),
        }
        // The real-time cycles, waits and publishes included, never call
        // into the heap (iceoryx2's per-loan block comes from the pool).
        assert_eq!(proc["heap_allocations_in_cycles"], 0, "{p}");
    }
    assert!(s["run"]["realtime_scheduling_granted"].is_boolean());
    // The plant ran exactly one cycle per period (catch-up): 3000 samples.
    assert_eq!(s["processes"]["plant"]["telemetry_records"], 3000);
    assert_eq!(s["processes"]["plant"]["sequence_gaps"], 0);
    // A noisy machine may starve the plant past its watchdog; the hold
    // then keeps the object, and the report accounts for every trip.
    assert_trips_are_the_long_hold_episodes(&out, &s);
    assert_eq!(s["grasp_lost"], false);

    // θ_o tracks the trajectory: the first step (3° at 1 s) has settled
    // within 0.5° by 2.9 s, as it does in simulation (2.7 s).
    let late: Vec<&Vec<f64>> = rows.iter().filter(|r| r[0] >= 2.9).collect();
    assert!(late.len() > 50, "too few rows after 2.9 s: {}", late.len());
    for r in late {
        assert!(
            (r[1] - r[2]).abs() < 0.5,
            "t = {} s: θo {} vs θo^d {}",
            r[0],
            r[1],
            r[2]
        );
    }
}

#[test]
fn a_killed_controller_is_restarted_and_the_run_completes() {
    let _serial = serial();
    let dir = TempDir::new("kill");
    let out = dir.join("report");
    let instance = unique_instance("kill");
    let args = run_args(&out, "realtime", "3", None, &instance);
    let mut sup = spawn_supervisor_piped(&strs(&args), &[]);
    let [_, _, controller] = parse_pids(&sup.line_containing("pids plant"));
    sup.line_containing("run started");
    std::thread::sleep(Duration::from_millis(700));
    // SAFETY: kill with the pid the supervisor reported for its child.
    assert_eq!(unsafe { libc::kill(controller, libc::SIGKILL) }, 0);
    let status = sup.wait();
    assert_eq!(
        status.code(),
        Some(0),
        "a restarted controller fails nothing"
    );

    let s = summary(&out);
    assert!(s["run"]["failure"].is_null(), "{}", s["run"]);
    assert_eq!(s["grasp_lost"], false);
    let restarts = s["restarts"].as_array().expect("restarts");
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    let r = &restarts[0];
    assert_eq!(r["process"], "controller");
    assert_eq!(r["restart"], 1);
    assert_eq!(r["how"], "killed by SIGKILL");
    assert!(
        r["ready_at_s"].as_f64() >= r["restarted_at_s"].as_f64(),
        "{r}"
    );
    // The plant held from the kill to the new controller's first command:
    // one episode at least as long as the time it took to restart.
    let hold = &s["hold"];
    let longest = hold["episodes"]
        .as_array()
        .unwrap()
        .iter()
        .map(|e| e["samples"].as_u64().unwrap())
        .max()
        .unwrap();
    assert!(longest >= 20, "no hold through the restart: {hold}");
    assert_eq!(
        s["run"]["rows_missing"], 0,
        "every sample reached the record"
    );

    // A new run right after, on the same instance, starts cleanly (the
    // killed controller's iceoryx2 resources are cleaned).
    let out2 = dir.join("again");
    let again = run_supervisor(
        &strs(&run_args(&out2, "lockstep", "0.3", None, &instance)),
        &[],
    );
    assert_eq!(again.code(), Some(0), "{}", again.stderr);
    assert_eq!(summary(&out2)["run"]["rows_written"], 300);
}

#[test]
fn with_the_stop_policy_a_killed_controller_ends_the_run_on_the_hold() {
    let _serial = serial();
    let dir = TempDir::new("kill-stop");
    let out = dir.join("report");
    let instance = unique_instance("kill-stop");
    let config = write_config(
        &dir,
        "stack.toml",
        "[supervisor]\non_child_failure = \"stop\"\n",
    );
    let args = run_args(&out, "realtime", "30", Some(&config), &instance);
    let mut sup = spawn_supervisor_piped(&strs(&args), &[]);
    let [_, _, controller] = parse_pids(&sup.line_containing("pids plant"));
    sup.line_containing("run started");
    std::thread::sleep(Duration::from_millis(700));
    // SAFETY: kill with the pid the supervisor reported for its child.
    assert_eq!(unsafe { libc::kill(controller, libc::SIGKILL) }, 0);
    let status = sup.wait();
    assert_eq!(status.code(), Some(1), "the run must fail");
    let s = summary(&out);
    let f = &s["run"]["failure"];
    assert_eq!(f["process"], "controller", "{f}");
    assert_eq!(f["signal"], "SIGKILL", "{f}");
    assert!(
        f["what"].as_str().unwrap().contains("on_child_failure"),
        "{f}"
    );
    // The plant held the hand until it was stopped, past its watchdog.
    let w = &s["watchdog"];
    assert!(w["safe_output_at_state"].as_u64().is_some(), "{w}");
    assert!(s["processes"]["plant"]["watchdog_trips"].as_u64() >= Some(1));
    assert_eq!(s["grasp_lost"], false);
    assert!(timeseries(&out).len() > 100);
    assert!(out.join("histograms/plant_wakeup.hgrm").is_file());
}

#[test]
fn non_finite_commands_are_refused_over_limit_ones_clamped_and_the_object_stays_held() {
    let _serial = serial();
    let dir = TempDir::new("nan");
    let out = dir.join("report");
    let instance = unique_instance("nan");
    let args = run_args(&out, "realtime", "2", None, &instance);
    // The test's own ports on the stack's services, opened before the
    // stack so that nothing is missed.
    let bus = Bus::open(&instance, "test").expect("test node");
    let commands = bus.publisher(&bus.names().controller_command()).unwrap();
    let states = bus.subscriber(&bus.names().plant_state()).unwrap();
    let mut sup = spawn_supervisor_piped(&strs(&args), &[]);
    sup.line_containing("run started");

    let deadline = Instant::now() + PATIENCE;
    let mut newest = 0;
    while newest < 500 {
        assert!(
            Instant::now() < deadline,
            "the plant never reached state 500"
        );
        states
            .wait(WaitStrategy::Block, Duration::from_millis(100))
            .unwrap();
        if let Some(s) = states.receive_latest().unwrap() {
            newest = s.seq;
        }
    }
    let mut nan = TorqueCommand {
        seq: u64::MAX - 1,
        answers_state_seq: NOT_MEASURED,
        ..Default::default()
    };
    nan.set_torques([0.1, f64::NAN, 0.0, 0.1, 0.0]);
    commands.publish(nan).unwrap();
    let mut huge = nan;
    huge.seq = u64::MAX - 2;
    huge.answers_state_seq = newest;
    huge.set_torques([100.0, 0.0, 0.0, 0.1, 0.0]);
    commands.publish(huge).unwrap();
    // Watch the plant's states until one is flagged.
    let mut flagged = None;
    while flagged.is_none() {
        assert!(
            Instant::now() < deadline,
            "no state was flagged COMMAND_REFUSED"
        );
        states
            .wait(WaitStrategy::Block, Duration::from_millis(100))
            .unwrap();
        while let Some(s) = states.receive().unwrap() {
            if s.has_flag(PlantState::COMMAND_REFUSED) {
                flagged = Some(s);
            }
        }
    }
    let flagged = flagged.unwrap();
    assert!(flagged.refused_commands >= 1);
    assert_ne!(
        flagged.applied_command_seq,
        u64::MAX - 1,
        "the refused command was applied"
    );
    drop((commands, states, bus));

    let status = sup.wait();
    assert_eq!(status.code(), Some(0), "refusals do not fail the run");
    let s = summary(&out);
    // The NaN one refused, the over-limit one clamped (to the limit, not
    // replaced by a stale command).
    assert_eq!(s["processes"]["plant"]["refused_commands"], 1);
    assert_eq!(s["hold"]["refused_commands"], 1);
    assert_eq!(s["hold"]["clamped_commands"], 1);
    assert_trips_are_the_long_hold_episodes(&out, &s);
    assert_eq!(s["grasp_lost"], false);
    let rows = timeseries(&out);
    let last = rows.last().unwrap();
    assert!(
        (last[1] - last[2]).abs() < 1.5,
        "θo {} vs θo^d {}",
        last[1],
        last[2]
    );
    assert!(
        rows.iter().all(|r| r[8].is_finite() && r[9].is_finite()),
        "a NaN torque was recorded"
    );
}

#[test]
fn a_silent_child_is_reported_and_held_not_killed() {
    let _serial = serial();
    let dir = TempDir::new("hang");
    let out = dir.join("report");
    let instance = unique_instance("hang");
    let config = write_config(
        &dir,
        "stack.toml",
        "[supervisor]\nheartbeat_timeout_ms = 200\n",
    );
    let args = run_args(&out, "realtime", "3", Some(&config), &instance);
    let mut sup = spawn_supervisor_piped(&strs(&args), &[]);
    let [_, vision, _] = parse_pids(&sup.line_containing("pids plant"));
    sup.line_containing("run started");
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: the pid the supervisor reported for its child. SIGSTOP: alive
    // but silent, the case an exit status cannot reveal.
    assert_eq!(unsafe { libc::kill(vision, libc::SIGSTOP) }, 0);
    std::thread::sleep(Duration::from_millis(800));
    // SAFETY: as above.
    assert_eq!(unsafe { libc::kill(vision, libc::SIGCONT) }, 0);
    let status = sup.wait();
    assert_eq!(status.code(), Some(0), "a slow child fails nothing");
    let s = summary(&out);
    assert!(s["run"]["failure"].is_null(), "{}", s["run"]);
    let silences = s["silences"].as_array().expect("silences");
    let v = silences
        .iter()
        .find(|x| x["process"] == "vision")
        .unwrap_or_else(|| panic!("vision's silence not reported: {silences:?}"));
    assert!(v["to_s"].as_f64() > v["from_s"].as_f64(), "{v}");
    // Without frames the controller held its integrator.
    assert!(s["stale_estimates"]["samples"].as_u64() > Some(0));
    assert_eq!(s["grasp_lost"], false);
    assert!(s["restarts"].as_array().unwrap().is_empty());
}

#[test]
fn sigint_stops_the_run_cleanly_with_the_report_written() {
    let _serial = serial();
    let dir = TempDir::new("int");
    let out = dir.join("report");
    let instance = unique_instance("int");
    let args = run_args(&out, "realtime", "30", None, &instance);
    let mut sup = spawn_supervisor_piped(&strs(&args), &[]);
    let pids = parse_pids(&sup.line_containing("pids plant"));
    sup.line_containing("run started");
    std::thread::sleep(Duration::from_millis(500));
    // SAFETY: our own child.
    assert_eq!(unsafe { libc::kill(sup.pid(), libc::SIGINT) }, 0);
    let status = sup.wait();
    assert_eq!(status.code(), Some(130), "128 + SIGINT");
    let s = summary(&out);
    assert_eq!(s["run"]["interrupted"], "SIGINT");
    assert!(s["run"]["failure"].is_null(), "{}", s["run"]["failure"]);
    assert!(s["run"]["rows_written"].as_u64() > Some(0));
    assert!(!timeseries(&out).is_empty());
    for (name, pid) in ["plant", "vision", "controller"].iter().zip(pids) {
        assert!(!process_alive(pid), "{name} still runs");
        assert_eq!(
            s["processes"][*name]["exit"], "exit code 0",
            "{name} did not stop cleanly"
        );
        assert_eq!(s["processes"][*name]["reported_done"], true, "{name}");
    }
}
