//! `supervisor faults --quick`: the campaign's cases run for real, as the
//! stack in real time. The test checks what every case must keep (the
//! grasp, every row, exit 0, a restart per kill, the hold during a
//! controller stop, the second stack refused) and the files; the
//! campaign's figures (how far θ_o moved, downtimes) are timing, and stay
//! in its report.

use stack_tests::*;

#[test]
fn the_quick_campaign_keeps_the_grasp_through_every_fault() {
    let _serial = serial();
    let dir = TempDir::new("campaign");
    let out = dir.join("faults");
    let instance = unique_instance("campaign");
    let r = run_supervisor(
        &[
            "faults",
            "--quick",
            "--out",
            out.to_str().unwrap(),
            "--instance",
            &instance,
        ],
        &[],
    );
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("faults.json")).unwrap()).unwrap();
    let results = report["results"].as_array().unwrap();
    let case = |name: &str| {
        results
            .iter()
            .find(|c| c["name"] == name)
            .unwrap_or_else(|| panic!("no case {name} in {report}"))
    };
    assert_eq!(results.len(), 9);
    for c in results {
        let name = &c["name"];
        assert_eq!(c["exit_code"], 0, "{name}");
        assert_eq!(c["grasp_kept"], true, "{name}");
        assert_eq!(c["rows_lost"], 0, "{name}");
        // The case's own report is there, every row of it.
        let rows = timeseries(&out.join("cases").join(name.as_str().unwrap()));
        assert_eq!(rows.len(), 6000, "{name}");
    }
    // A controller stopped for 500 ms: the plant held for about as long
    // (its one long hold), and the run went on.
    let stall = case("controller-stall-500ms-at-1.5s");
    assert!(stall["held_samples"].as_u64().unwrap() >= 400, "{stall}");
    assert!(stall["watchdog_trips"].as_u64().unwrap() >= 1, "{stall}");
    // Each kill: one restart, back in the loop.
    for name in ["controller-kill-at-1.5s", "vision-kill-at-1.5s"] {
        let restarts = case(name)["restarts"].as_array().unwrap();
        assert_eq!(restarts.len(), 1, "{name}");
        assert!(
            restarts[0]["downtime_ms"].as_f64().is_some(),
            "{name}: never back"
        );
    }
    // The camera lost for 500 ms: the controller held its integrator.
    assert!(
        case("vision-camera-loss-500ms-at-1.5s")["stale_estimate_episodes"]
            .as_u64()
            .unwrap()
            >= 1
    );
    // The second stack: refused, naming the first; the first undisturbed.
    let second = &case("second-stack")["second_stack"];
    assert_eq!(second["exit_code"], 2, "{second}");
    assert_eq!(second["named_the_running_pid"], true, "{second}");
    // The table has a row per case, and the exit code says whether all passed.
    let md = std::fs::read_to_string(out.join("faults.md")).unwrap();
    for c in results {
        assert!(
            md.contains(&format!("| {} |", c["name"].as_str().unwrap())),
            "{md}"
        );
    }
    let all_passed = report["all_passed"].as_bool().unwrap();
    assert_eq!(
        r.code(),
        Some(if all_passed { 0 } else { 1 }),
        "{}",
        r.stderr
    );
}
