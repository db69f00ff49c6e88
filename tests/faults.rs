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
use supervisor::campaign::judge::{max_move_deg, segment_checks};
use supervisor::sweep::metrics::read_trace;

/// One fault of the schedule, as TOML.
fn fault(at_s: f64, process: &str, kind: &str, duration_ms: f64) -> String {
    format!(
        "[[faults]]\nat_s = {at_s}\nprocess = \"{process}\"\nkind = \"{kind}\"\nduration_ms = {duration_ms}\n"
    )
}

/// A 21 s run with `config` (its faults) as the lockstep stack and in
/// `simulate` (with `extra` arguments for both): both succeed and agree
/// byte for byte.
fn faulted(tag: &str, config: &str, extra: &[&str]) -> Twin {
    let twin = lockstep_and_simulate(tag, Some(config), "21", extra);
    twin.assert_both_succeeded();
    twin.assert_identical(21_000);
    twin
}

/// The promises of the module documentation for a fault over [at, at + d):
/// θ_o moved at most `limit_deg` during it, the grasp kept, and every
/// judged segment's last-second error within its limit (the campaign's
/// judgement, `supervisor::campaign::judge`, against the undisturbed run
/// of the same configuration).
fn assert_kept(twin: &Twin, at_s: f64, duration_ms: f64, limit_deg: f64, extra: &[&str]) {
    let window = [at_s, at_s + duration_ms * 1e-3 - 1e-6];
    let trace = read_trace(&twin.run.join("timeseries.csv")).expect("the run's trace");
    let moved = max_move_deg(&trace, window).expect("the fault lies in the run");
    assert!(
        moved <= limit_deg,
        "θ_o moved {moved} deg during the fault (limit {limit_deg})"
    );
    let (faulty, undisturbed) = (summary(&twin.run), summary(&twin.undisturbed("21", extra)));
    assert_eq!(faulty["grasp_lost"], false, "the grasp was lost");
    for seg in segment_checks(&faulty, &undisturbed, Some(window)) {
        if seg.judged {
            let e = seg.last_second_error_deg.expect("every segment reached");
            assert!(e <= seg.limit_deg, "{seg:?}");
        }
    }
}

#[test]
fn a_stalled_controller_costs_a_hold_not_the_object() {
    for (at_s, duration_ms) in [(9.0, 500.0), (12.0, 2000.0)] {
        let tag = format!("c-stall-{duration_ms}");
        let twin = faulted(&tag, &fault(at_s, "controller", "stall", duration_ms), &[]);
        assert_kept(&twin, at_s, duration_ms, 0.3, &[]);
        // The plant held for exactly the stall, and says so.
        let e = hold_episode_at(&twin.run, at_s);
        assert_eq!(e["samples"].as_f64(), Some(duration_ms), "{e}");
        assert_eq!(e["cause"], "late");
        assert_eq!(
            summary(&twin.sim)["hold"],
            summary(&twin.run)["hold"],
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
    let twin = faulted(
        "c-kill",
        &fault(at_s, "controller", "kill", downtime_ms),
        &[],
    );
    assert_kept(&twin, at_s, downtime_ms, 0.5, &[]);
    let s = summary(&twin.run);
    let restarts = s["restarts"].as_array().expect("restarts");
    assert_eq!(restarts.len(), 1, "{restarts:?}");
    assert_eq!(restarts[0]["process"], "controller");
    assert_eq!(restarts[0]["how"], "killed by SIGKILL");
    // Down from its last command before 9 s to its first after 9.1 s.
    assert_eq!(hold_episode_at(&twin.run, at_s)["samples"], 100);
    // Back with its first command at 9.1 s: the downtime counts from the
    // sample the stack had reached when the supervisor saw the death.
    let back = restarts[0]["back_in_loop_at_s"].as_f64().unwrap();
    assert!((back - 9.1).abs() < 1e-9, "{back}");
    let died = restarts[0]["died_at_run_s"].as_f64().unwrap();
    assert!((9.0..9.1).contains(&died), "{died}");
    let downtime = restarts[0]["downtime_ms"].as_f64().unwrap();
    assert!((downtime - (back - died) * 1e3).abs() < 1e-9, "{downtime}");
    assert_eq!(s["run"]["failure"], serde_json::Value::Null);
}

#[test]
fn a_stalled_camera_holds_the_integrator_on_its_stale_estimate() {
    let (at_s, duration_ms) = (7.0, 2000.0);
    let twin = faulted("v-stall", &fault(at_s, "vision", "stall", duration_ms), &[]);
    assert_kept(&twin, at_s, duration_ms, 0.3, &[]);
    // The ideal camera's bound is 13 ms: the integrator holds from 7.013 s
    // to the first fresh estimate at 9 s.
    let stale = &summary(&twin.run)["stale_estimates"];
    assert_eq!(stale["samples"], 2000 - 13, "{stale}");
    assert_eq!(stale, &summary(&twin.sim)["stale_estimates"]);
}

#[test]
fn a_killed_camera_is_restarted_with_a_new_camera() {
    let (at_s, downtime_ms) = (7.0, 300.0);
    let twin = faulted("v-kill", &fault(at_s, "vision", "kill", downtime_ms), &[]);
    assert_kept(&twin, at_s, downtime_ms, 0.5, &[]);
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
    let twin = faulted("v-loss", &config, &[]);
    let trace = read_trace(&twin.run.join("timeseries.csv")).unwrap();
    let moved = max_move_deg(&trace, [at_s, at_s + duration_ms * 1e-3]).unwrap();
    assert!(moved <= 0.3, "θ_o moved {moved} deg during the camera loss");
    let stale = &summary(&twin.run)["stale_estimates"];
    assert!(stale["samples"].as_u64().unwrap() > 0, "{stale}");
}

#[test]
fn the_integral_controller_holds_its_last_torques() {
    let (at_s, duration_ms) = (9.0, 500.0);
    let extra = ["--controller", "integral"];
    let twin = faulted(
        "i-stall",
        &fault(at_s, "controller", "stall", duration_ms),
        &extra,
    );
    assert_kept(&twin, at_s, duration_ms, 0.3, &extra);
    // The hold is the last torques, unchanged through the stall.
    let rows = timeseries(&twin.run);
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
}

#[test]
fn a_stalled_plant_holds_and_catches_up() {
    let (at_s, duration_ms) = (9.0, 100.0);
    let twin = faulted("p-stall", &fault(at_s, "plant", "stall", duration_ms), &[]);
    assert_kept(&twin, at_s, duration_ms, 1.0, &[]);
    assert_eq!(hold_episode_at(&twin.run, at_s)["samples"], 100);
}

/// Six long stalls in one run: through each the plant goes on without
/// the controller, which falls behind and takes states and vision's
/// samples from buffers that overflow at different samples; at every
/// stall's end it must answer the plant, not wait for a sample of vision
/// it took already (a deadlock once seen in CI, about one run in six under
/// load before the fix). The run completes, byte-identical to `simulate`.
#[test]
fn a_controller_lagging_through_long_stalls_answers_at_their_end() {
    let schedule: String = (0..6)
        .map(|i| fault(1.5 + 3.0 * i as f64, "controller", "stall", 1500.0))
        .collect();
    let twin = faulted("c-lag", &schedule, &[]);
    let s = summary(&twin.run);
    assert_eq!(s["grasp_lost"], false);
    assert_eq!(s["run"]["rows_missing"], 0);
}
