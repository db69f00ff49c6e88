//! Lockstep: the four processes reproduce `supervisor simulate` bit for
//! bit, and nothing in the cycles allocates but iceoryx2's loans.

use stack_tests::*;

#[test]
fn lockstep_stp_is_bit_identical_to_simulate() {
    let twin = lockstep_and_simulate("ls-stp", None, "6", &[]);
    twin.assert_both_succeeded();
    twin.assert_identical(6000);
    let s = summary(&twin.run);
    let r = summary(&twin.sim);
    assert_eq!(s["run"]["mode"], "lockstep");
    assert_eq!(s["run"]["rows_written"], 6000);
    assert_eq!(s["run"]["rows_missing"], 0);
    assert!(s["run"]["failure"].is_null());
    // The summary's numbers come from the same rows.
    for key in [
        "samples",
        "final_abs_error_deg",
        "rms_error_deg",
        "min_d_n_mm",
        "max_abs_error_last_second_of_each_step_deg",
        "vision",
        "initial_grasp",
    ] {
        assert_eq!(s[key], r[key], "{key}");
    }
    // No sample lost anywhere, every process answered every sample.
    for p in ["plant", "vision", "controller"] {
        let proc = &s["processes"][p];
        assert_eq!(proc["cycles"], 6000, "{p}");
        assert_eq!(proc["telemetry_records"], 6000, "{p}");
        assert_eq!(proc["sequence_gaps"], 0, "{p}");
        assert_eq!(proc["exit"], "exit code 0", "{p}");
    }
    assert_eq!(s["run"]["plant_state_gaps"], 0);
    assert_eq!(s["latency"]["sensor_to_actuator"]["count"], 6000);
    assert_eq!(s["latency"]["plant_compute"]["count"], 6000);
}

/// The integral controller with a camera that delays, jitters, drops and
/// adds noise: the seeded camera, the invalid estimates before the first
/// frame and Eq. (12) cross the process boundaries exactly too.
#[test]
fn lockstep_integral_with_a_noisy_camera_is_bit_identical_to_simulate() {
    let config = r#"
[controller]
kind = "integral"
[vision]
preset = "camera30"
latency_ms = 40
jitter_ms = 5
jitter_distribution = "exponential"
drop_probability = 0.1
noise_std_deg = 0.05
seed = 7
"#;
    let twin = lockstep_and_simulate("ls-int", Some(config), "2", &[]);
    twin.assert_both_succeeded();
    twin.assert_identical(2000);
    let s = summary(&twin.run);
    assert_eq!(s["controller"], "integral");
    let rows = timeseries(&twin.run);
    // Before the first frame arrives (40 ms and more) there is no estimate.
    assert!(rows[0][3].is_nan(), "θ_o measured at t = 0 must be NaN");
    assert!(rows[1999][3].is_finite());
    assert_eq!(s["vision"], summary(&twin.sim)["vision"]);
}

/// After start-up the cycles of the plant, the controller and vision never
/// call into the heap: iceoryx2 0.10's one small allocation per loaned
/// sample is served by the binaries' real-time pool (`procs::alloc`), and
/// nothing else allocates. Counted by the binaries' global allocator.
#[test]
fn cycles_never_call_into_the_heap() {
    let dir = TempDir::new("alloc");
    let out = dir.join("report");
    let instance = unique_instance("alloc");
    let run = run_supervisor(
        &strs(&run_args(&out, "lockstep", "0.5", None, &instance)),
        &[],
    );
    assert_eq!(run.code(), Some(0), "{}", run.stderr);
    let s = summary(&out);
    for p in ["plant", "controller", "vision"] {
        let proc = &s["processes"][p];
        let cycles = proc["cycles"].as_u64().unwrap();
        assert_eq!(cycles, 500, "{p}");
        assert_eq!(
            proc["heap_allocations_in_cycles"].as_u64(),
            Some(0),
            "{p}: heap allocations in the cycles"
        );
    }
}

/// A run whose grasp is lost: the lockstep stack stops where `simulate`
/// stops, with the same rows, says why, and exits 1 like `simulate`.
#[test]
fn a_lost_grasp_stops_lockstep_where_simulate_stops() {
    // An integrator forty times the paper's on a 30° step: the object
    // rolls out of the fingers within about 0.1 s, with torques still
    // inside the plant's limit (so nothing is refused).
    let config = "[controller]\nki_stp_per_s = 8\n[controller.trajectory]\nkind = \"staircase\"\nlevels_deg = [0, 30]\nfirst_step_s = 0.1\n";
    let twin = lockstep_and_simulate("lost", Some(config), "3", &[]);
    let (run, sim) = (&twin.run_finished, &twin.sim_finished);
    let (run_out, sim_out) = (&twin.run, &twin.sim);
    let (s, r) = (summary(run_out), summary(sim_out));
    assert_eq!(
        r["grasp_lost"], true,
        "the premise: simulate loses the grasp"
    );
    assert_eq!((run.code(), sim.code()), (Some(1), Some(1)));
    assert_eq!(s["grasp_lost"], true);
    assert_eq!(s["grasp_lost_at_s"], r["grasp_lost_at_s"]);
    assert_eq!(s["stopped"], r["stopped"]);
    assert_eq!(s["processes"]["plant"]["refused_commands"], 0);
    assert!(
        s["run"]["failure"].is_null(),
        "a lost grasp is not a process failure"
    );
    let rows = timeseries(sim_out).len();
    assert_identical_timeseries(run_out, sim_out, rows);
    assert!(run.stderr.contains("grasp lost"), "{}", run.stderr);
}

/// The blocking hand-off's wake-up segments (one per topic, in /dev/shm)
/// live as long as their ports: a finished run leaves none of its own.
#[test]
fn a_finished_lockstep_run_leaves_no_wake_up_segment() {
    let dir = TempDir::new("ls-wake");
    let instance = unique_instance("ls-wake");
    let out = dir.join("run");
    let args = run_args(&out, "lockstep", "1", None, &instance);
    let finished = run_supervisor(&strs(&args), &[]);
    assert_eq!(finished.code(), Some(0), "{}", finished.stderr);
    assert_eq!(summary(&out)["run"]["rows_written"], 1000);
    let names = hand_bus::ServiceNames::new(&instance).unwrap();
    let topics = [
        names.plant_state().name().to_owned(),
        names.plant_record().name().to_owned(),
        names.vision_estimate().name().to_owned(),
        names.controller_command().name().to_owned(),
        names.supervisor_control().name().to_owned(),
    ];
    let left: Vec<_> = topics
        .iter()
        .map(|t| hand_bus::wake_segment_path(t))
        .filter(|p| p.exists())
        .collect();
    assert!(left.is_empty(), "left behind: {left:?}");
}
