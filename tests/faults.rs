//! No single fault drops the object, exactly: faults from the `[[faults]]`
//! schedule in lockstep, where every process reads the same schedule, so
//! that the hold, the restarts and the stale-estimate logic are compared
//! with `supervisor simulate` byte for byte, and the object's motion during
//! each fault is checked against the limits the stack promises:
//!
//! - while a controller or vision is stalled or dead, θ_o stays within
//!   0.3° (0.5° for a kill) of where it was when the fault began; a plant
//!   stall within 1°;
//! - afterwards the loop rejoins its trajectory: in every segment of the
//!   staircase whose last 4 s are free of the fault, the last-second error
//!   is within 2× the undisturbed run's, or 0.05°, whichever is larger;
//! - the run completes with exit 0, and the report lists the episodes.

use stack_tests::*;

/// The staircase segments: (start, end) s of each constant level of the
/// default trajectory over 21 s.
const SEGMENTS: [(f64, f64); 5] = [
    (0.0, 1.0),
    (1.0, 6.0),
    (6.0, 11.0),
    (11.0, 16.0),
    (16.0, 21.0),
];

/// One fault of the schedule, as TOML.
fn fault(at_s: f64, process: &str, kind: &str, duration_ms: f64) -> String {
    format!(
        "[[faults]]\nat_s = {at_s}\nprocess = \"{process}\"\nkind = \"{kind}\"\nduration_ms = {duration_ms}\n"
    )
}

/// The largest |θ_o(t) − θ_o(at)| over the samples of [at, at + d), deg.
fn largest_move_during(rows: &[Vec<f64>], at_s: f64, duration_ms: f64) -> f64 {
    let (t, theta) = (column("t_s"), column("theta_o_deg"));
    let start = rows
        .iter()
        .find(|r| r[t] >= at_s - 1e-9)
        .expect("the fault lies in the run")[theta];
    rows.iter()
        .filter(|r| r[t] >= at_s - 1e-9 && r[t] < at_s + duration_ms * 1e-3 - 1e-9)
        .map(|r| (r[theta] - start).abs())
        .fold(0.0, f64::max)
}

/// Checks a run with one fault against the promises of the module
/// documentation, given the undisturbed run of the same configuration.
fn assert_rejoins(
    faulty: &std::path::Path,
    undisturbed: &std::path::Path,
    at_s: f64,
    duration_ms: f64,
) {
    let (f, u) = (summary(faulty), summary(undisturbed));
    let errors = |s: &serde_json::Value| -> Vec<f64> {
        s["max_abs_error_last_second_of_each_step_deg"]
            .as_array()
            .expect("segment errors")
            .iter()
            .map(|e| e.as_f64().expect("every segment reached"))
            .collect()
    };
    let (fe, ue) = (errors(&f), errors(&u));
    let fault_end = at_s + duration_ms * 1e-3;
    for (i, &(start, end)) in SEGMENTS.iter().enumerate() {
        let last_four = (end - 4.0).max(start);
        let free = fault_end <= last_four || at_s >= end;
        if free {
            let limit = (2.0 * ue[i]).max(0.05);
            assert!(
                fe[i] <= limit,
                "segment {i} ({start}-{end} s): last-second error {} deg, undisturbed {} deg, limit {limit}",
                fe[i],
                ue[i]
            );
        }
    }
    assert_eq!(f["grasp_lost"], false, "the grasp was lost");
}

#[test]
fn a_stalled_controller_costs_a_hold_not_the_object() {
    for (at_s, duration_ms) in [(9.0, 500.0), (12.0, 2000.0)] {
        let tag = format!("c-stall-{duration_ms}");
        let twin = lockstep_and_simulate(
            &tag,
            Some(&fault(at_s, "controller", "stall", duration_ms)),
            "21",
            &[],
        );
        twin.assert_both_succeeded();
        twin.assert_identical(21_000);
        let moved = largest_move_during(&timeseries(&twin.run), at_s, duration_ms);
        assert!(moved <= 0.3, "θ_o moved {moved} deg during the stall");
        assert_rejoins(&twin.run, &twin.undisturbed("21", &[]), at_s, duration_ms);
        // The plant held for exactly the stall, and says so.
        let hold = &summary(&twin.run)["hold"];
        let episodes = hold["episodes"].as_array().expect("hold episodes");
        let e = episodes
            .iter()
            .find(|e| e["start_s"].as_f64() == Some(at_s))
            .unwrap_or_else(|| panic!("no hold episode at {at_s} s in {hold}"));
        assert_eq!(e["samples"].as_f64(), Some(duration_ms), "{e}");
        assert_eq!(e["cause"], "late");
        assert_eq!(
            summary(&twin.sim)["hold"],
            *hold,
            "simulate reports the same hold"
        );
    }
}

/// The hold episode that starts at `at_s`, from the report's `hold`.
fn hold_episode_at(report: &std::path::Path, at_s: f64) -> serde_json::Value {
    let hold = &summary(report)["hold"];
    hold["episodes"]
        .as_array()
        .expect("hold episodes")
        .iter()
        .find(|e| e["start_s"].as_f64() == Some(at_s))
        .unwrap_or_else(|| panic!("no hold episode at {at_s} s in {hold}"))
        .clone()
}

#[test]
fn a_killed_controller_is_restarted_and_resumes_from_what_the_plant_holds() {
    let (at_s, downtime_ms) = (9.0, 100.0);
    let twin = lockstep_and_simulate(
        "c-kill",
        Some(&fault(at_s, "controller", "kill", downtime_ms)),
        "21",
        &[],
    );
    twin.assert_both_succeeded();
    twin.assert_identical(21_000);
    let moved = largest_move_during(&timeseries(&twin.run), at_s, downtime_ms);
    assert!(
        moved <= 0.5,
        "θ_o moved {moved} deg while the controller was down"
    );
    assert_rejoins(&twin.run, &twin.undisturbed("21", &[]), at_s, downtime_ms);
    let s = summary(&twin.run);
    let restarts = s["restarts"].as_array().expect("restarts");
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    assert_eq!(restarts[0]["process"], "controller");
    assert_eq!(restarts[0]["how"], "killed by SIGKILL");
    // Down from its last command before 9 s to its first after 9.1 s.
    assert_eq!(hold_episode_at(&twin.run, at_s)["samples"], 100);
    assert_eq!(s["run"]["failure"], serde_json::Value::Null);
}

#[test]
fn a_stalled_camera_holds_the_integrator_on_its_stale_estimate() {
    let (at_s, duration_ms) = (7.0, 2000.0);
    let twin = lockstep_and_simulate(
        "v-stall",
        Some(&fault(at_s, "vision", "stall", duration_ms)),
        "21",
        &[],
    );
    twin.assert_both_succeeded();
    twin.assert_identical(21_000);
    let moved = largest_move_during(&timeseries(&twin.run), at_s, duration_ms);
    assert!(
        moved <= 0.3,
        "θ_o moved {moved} deg while the camera was silent"
    );
    assert_rejoins(&twin.run, &twin.undisturbed("21", &[]), at_s, duration_ms);
    // The ideal camera's bound is 13 ms: the integrator holds from 7.013 s
    // to the first fresh estimate at 9 s.
    let stale = &summary(&twin.run)["stale_estimates"];
    assert_eq!(stale["samples"], 2000 - 13, "{stale}");
    assert_eq!(stale, &summary(&twin.sim)["stale_estimates"]);
}

#[test]
fn a_killed_camera_is_restarted_with_a_new_camera() {
    let (at_s, downtime_ms) = (7.0, 300.0);
    let twin = lockstep_and_simulate(
        "v-kill",
        Some(&fault(at_s, "vision", "kill", downtime_ms)),
        "21",
        &[],
    );
    twin.assert_both_succeeded();
    twin.assert_identical(21_000);
    let moved = largest_move_during(&timeseries(&twin.run), at_s, downtime_ms);
    assert!(moved <= 0.5, "θ_o moved {moved} deg while vision was down");
    let s = summary(&twin.run);
    let restarts = s["restarts"].as_array().expect("restarts");
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    assert_eq!(restarts[0]["process"], "vision");
}

#[test]
fn a_camera_loss_with_a_real_camera_holds_the_integrator() {
    let (at_s, duration_ms) = (3.0, 500.0);
    let config = format!(
        "[vision]\npreset = \"camera30\"\n{}",
        fault(at_s, "vision", "camera_loss", duration_ms)
    );
    let twin = lockstep_and_simulate("v-loss", Some(&config), "21", &[]);
    twin.assert_both_succeeded();
    twin.assert_identical(21_000);
    let moved = largest_move_during(&timeseries(&twin.run), at_s, duration_ms);
    assert!(moved <= 0.3, "θ_o moved {moved} deg during the camera loss");
    let stale = &summary(&twin.run)["stale_estimates"];
    assert!(stale["samples"].as_u64().unwrap() > 0, "{stale}");
}

#[test]
fn the_integral_controller_holds_its_last_torques() {
    let (at_s, duration_ms) = (9.0, 500.0);
    let extra = ["--controller", "integral"];
    let twin = lockstep_and_simulate(
        "i-stall",
        Some(&fault(at_s, "controller", "stall", duration_ms)),
        "21",
        &extra,
    );
    twin.assert_both_succeeded();
    twin.assert_identical(21_000);
    let rows = timeseries(&twin.run);
    let moved = largest_move_during(&rows, at_s, duration_ms);
    assert!(moved <= 0.3, "θ_o moved {moved} deg during the stall");
    // The hold is the last torques, unchanged through the stall.
    let (t, u12) = (column("t_s"), column("u_12_nm"));
    let during: Vec<f64> = rows
        .iter()
        .filter(|r| r[t] >= at_s && r[t] < at_s + 0.5)
        .map(|r| r[u12])
        .collect();
    assert!(
        during.windows(2).all(|w| w[0] == w[1]),
        "u12 changed while held"
    );
    assert_rejoins(
        &twin.run,
        &twin.undisturbed("21", &extra),
        at_s,
        duration_ms,
    );
}

#[test]
fn a_stalled_plant_holds_and_catches_up() {
    let (at_s, duration_ms) = (9.0, 100.0);
    let twin = lockstep_and_simulate(
        "p-stall",
        Some(&fault(at_s, "plant", "stall", duration_ms)),
        "21",
        &[],
    );
    twin.assert_both_succeeded();
    twin.assert_identical(21_000);
    let moved = largest_move_during(&timeseries(&twin.run), at_s, duration_ms);
    assert!(
        moved <= 1.0,
        "θ_o moved {moved} deg while the plant was stalled"
    );
    assert_eq!(hold_episode_at(&twin.run, at_s)["samples"], 100);
}
