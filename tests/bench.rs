//! The bench in quick mode, as CI runs it: two real processes per case,
//! a consistent report. No wall-clock figure is asserted: this machine is
//! shared, only the shape and the bookkeeping are ours to check.

use stack_tests::*;
use std::path::Path;
use std::process::Command;

use hdrhistogram::Histogram;
use serde_json::Value;
use supervisor::bench::{
    run_bench, run_bench_with, BenchCase, BenchError, BenchOptions, CycleKind, Payload, Placement,
    StackContext, StackRole, StackRow, StackRunner, Transport,
};
use supervisor::histogram::new_latency_histogram;

const SAMPLES: u64 = 2000;

fn quick(out: &Path) -> BenchOptions {
    let mut o = BenchOptions::new(out, true);
    o.samples = SAMPLES;
    o.peer = Some(binary("bench-peer"));
    o.progress = false;
    o
}

fn u(v: &Value, k: &str) -> u64 {
    v[k].as_u64()
        .unwrap_or_else(|| panic!("{k} missing or not an integer in {v}"))
}

const HANDOFFS: [&str; 3] = [
    "iceoryx2-block-state",
    "iceoryx2-block-event-state",
    "eventfd",
];

/// The ids of the pinned hand-offs a machine with `allowed` CPUs runs:
/// same-core always, cross-core with two CPUs or more.
fn pinned_ids(allowed: &[usize]) -> Vec<String> {
    let mut placements = vec!["same-core"];
    if allowed.len() >= 2 {
        placements.push("cross-core");
    }
    placements
        .iter()
        .flat_map(|p| HANDOFFS.map(|h| format!("{h}-{p}")))
        .collect()
}

/// The CPUs the bench may use, from its report.
fn allowed_cpus(json: &Value) -> Vec<usize> {
    json["machine"]["allowed_cpus"]
        .as_array()
        .expect("machine.allowed_cpus is an array")
        .iter()
        .map(|c| c.as_u64().unwrap() as usize)
        .collect()
}

/// The blocking hand-offs, pinned or not, ran in the same interleaved
/// slices (their counts, merged to exactly the samples asked for, are
/// checked with every case), each with the slices' medians.
fn assert_handoffs_interleaved(cases: &[Value], pinned: &[String]) {
    let ids = HANDOFFS
        .iter()
        .map(|h| h.to_string())
        .chain(pinned.iter().cloned());
    for id in ids {
        let c = cases.iter().find(|c| c["id"] == id.as_str()).unwrap();
        assert!(
            c["detail"]
                .as_str()
                .is_some_and(|d| d.contains("5 slices interleaved")),
            "{id}: {c}"
        );
        assert_eq!(u(&c["slices"], "slices"), 5, "{id}: {c}");
    }
}

/// Each pinned row ran where it was pinned, as both ends saw it: one CPU
/// for both ends on same-core, the first two allowed CPUs on cross-core.
fn assert_pinned_where_asked(cases: &[Value], pinned: &[String], allowed: &[usize]) {
    for id in pinned {
        let c = cases.iter().find(|c| c["id"] == id.as_str()).unwrap();
        let p = &c["pinned"];
        let (bench, peer) = (u(p, "bench_cpu") as usize, u(p, "peer_cpu") as usize);
        let ran_on = |k: &str| -> Vec<usize> {
            p[k].as_array()
                .unwrap_or_else(|| panic!("{id}: no {k} in {p}"))
                .iter()
                .map(|v| v.as_u64().unwrap() as usize)
                .collect()
        };
        assert_eq!(ran_on("bench_ran_on"), [bench], "{id}: {p}");
        assert_eq!(ran_on("peer_ran_on"), [peer], "{id}: {p}");
        assert_eq!(bench, allowed[0], "{id}: {p}");
        if id.ends_with("-same-core") {
            assert_eq!(p["placement"], "same-core", "{id}");
            assert_eq!(bench, peer, "{id}: {p}");
        } else {
            assert_eq!(p["placement"], "cross-core", "{id}");
            assert_ne!(bench, peer, "{id}: {p}");
            assert_eq!(peer, allowed[1], "{id}: {p}");
        }
        // Its own name, never the unpinned case's: the report finds rows by
        // name.
        assert_eq!(c["name"], id.replace("-state", ""), "{id}");
    }
}

#[test]
fn quick_bench_writes_a_consistent_report() {
    let _serial = serial();
    let dir = TempDir::new("bench-quick");
    let out = dir.join("out");
    let opts = quick(&out);
    let report = run_bench(&opts).unwrap_or_else(|e| panic!("{e}"));

    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let machine = &json["machine"];
    assert!(u(machine, "cores") >= 1);
    assert!(machine["kernel"].as_str().is_some_and(|k| !k.is_empty()));
    assert!(machine["rt_granted"].is_boolean());
    let cases = json["cases"].as_array().expect("cases is an array");
    assert_eq!(cases.len(), report.cases.len());

    let cyclictest_ran = report.cases.iter().any(|c| c.name == "cyclictest");
    let mut expected: Vec<(String, u64)> = Vec::new();
    for p in ["state", "frame"] {
        for t in [
            "iceoryx2-spin",
            "iceoryx2-block",
            "iceoryx2-spin-then-block",
            "uds",
        ] {
            expected.push((format!("{t}-{p}"), SAMPLES));
        }
    }
    expected.push(("iceoryx2-block-event-state".into(), SAMPLES));
    expected.push(("eventfd".into(), SAMPLES));
    let allowed = allowed_cpus(&json);
    assert!(!allowed.is_empty(), "{machine}");
    let pinned = pinned_ids(&allowed);
    expected.extend(pinned.iter().map(|id| (id.clone(), SAMPLES)));
    expected.push(("iceoryx2-plain-spin-state".into(), SAMPLES));
    expected.push(("periodic-cycle".into(), opts.cycles()));
    expected.push(("bare-loop".into(), opts.cycles()));
    if cyclictest_ran {
        expected.push(("cyclictest".into(), opts.cycles()));
    } else {
        let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
        assert!(
            md.contains("cyclictest"),
            "the report must say cyclictest did not run"
        );
    }
    let ids: Vec<&str> = cases.iter().map(|c| c["id"].as_str().unwrap()).collect();
    assert_eq!(ids.len(), expected.len(), "{ids:?}");

    for (id, count) in &expected {
        let c = cases
            .iter()
            .find(|c| c["id"] == id.as_str())
            .unwrap_or_else(|| panic!("case {id} missing from {ids:?}"));
        assert_eq!(u(c, "count"), *count, "{id}");
        let p = ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"].map(|k| u(c, k));
        assert!(p[0] > 0, "{id}: zero p50 {c}");
        assert!(
            p.windows(2).all(|w| w[0] <= w[1]),
            "{id}: percentiles out of order {p:?}"
        );
        let kind = c["kind"].as_str().unwrap();
        assert_eq!(
            kind,
            if id.contains("cycle") || id == "bare-loop" || id == "cyclictest" {
                "cycle"
            } else {
                "roundtrip"
            },
            "{id}"
        );
        assert!(c["cpu_s"].as_f64().is_some_and(|v| v >= 0.0), "{id}: {c}");
        assert!(
            c["name"].is_string() && c["payload_bytes"].is_u64(),
            "{id}: {c}"
        );
        let hgrm = out.join(format!("{id}.hgrm"));
        assert_eq!(hgrm_total_count(&hgrm), *count, "{}", hgrm.display());
    }
    assert_handoffs_interleaved(cases, &pinned);
    assert_pinned_where_asked(cases, &pinned, &allowed);
    let state_bytes = std::mem::size_of::<hand_bus::PlantState>() as u64;
    for (id, bytes) in [
        ("uds-state", state_bytes),
        ("uds-frame", 307_200),
        ("eventfd", 0),
        ("iceoryx2-plain-spin-state", state_bytes),
    ] {
        let c = cases.iter().find(|c| c["id"] == id).unwrap();
        assert_eq!(u(c, "payload_bytes"), bytes, "{id}");
    }

    assert_ratios(&json, cyclictest_ran);
    assert_handoff_ratios(&json, &out, allowed.len() >= 2);
    assert_spinning_interleaved_cross_core(&json, &allowed);
    assert_cycle_slices(cases, cyclictest_ran);
    assert_readable_report(&out);
}

/// The spinning state and frame round trips and their plain iceoryx2
/// floor ran in the same interleaved slices, the spinning pairs pinned to
/// two CPUs where there are two; `hand_bus`'s overhead is the ratio of the
/// slice medians.
fn assert_spinning_interleaved_cross_core(json: &Value, allowed: &[usize]) {
    let cases = json["cases"].as_array().unwrap();
    let case = |id: &str| cases.iter().find(|c| c["id"] == id).unwrap();
    for id in [
        "iceoryx2-spin-state",
        "iceoryx2-spin-frame",
        "iceoryx2-plain-spin-state",
    ] {
        let c = case(id);
        assert_eq!(u(&c["slices"], "slices"), 5, "{id}: {c}");
        let detail = c["detail"].as_str().unwrap();
        assert!(
            detail.contains("5 slices interleaved with the other spinning round trips"),
            "{id}: {detail}"
        );
    }
    for id in [
        "iceoryx2-spin-state",
        "iceoryx2-spin-frame",
        "iceoryx2-spin-then-block-state",
        "iceoryx2-spin-then-block-frame",
    ] {
        let detail = case(id)["detail"].as_str().unwrap().to_owned();
        if let [bench, peer, ..] = allowed {
            let pinned = format!(
                "the bench's thread pinned to CPU {bench}, the peer to CPU {peer} (a spinning pair runs cross-core only)"
            );
            assert!(detail.contains(&pinned), "{id}: {detail}");
        } else {
            assert!(!detail.contains("pinned to CPU"), "{id}: {detail}");
        }
    }
    let p50 = |id: &str| u(&case(id)["slices"], "p50_ns") as f64;
    let ratio = json["ratios"]["iceoryx2_spin_over_plain_p50_state"]
        .as_f64()
        .unwrap();
    let expected = p50("iceoryx2-spin-state") / p50("iceoryx2-plain-spin-state");
    assert!(
        (ratio - expected).abs() < 1e-12,
        "{ratio} against {expected}"
    );
}

/// Every ratio the run could compute is there and positive.
fn assert_ratios(json: &Value, cyclictest_ran: bool) {
    let ratios = json["ratios"].as_object().expect("ratios is an object");
    let mut keys = vec![
        "iceoryx2_spin_over_uds_p50_state",
        "iceoryx2_spin_over_uds_p50_frame",
        "cycle_p99_over_bare_p99",
        "iceoryx2_spin_over_plain_p50_state",
    ];
    if cyclictest_ran {
        keys.extend([
            "cycle_p50_over_cyclictest_p50",
            "cycle_p99_over_cyclictest_p99",
        ]);
    }
    for k in keys {
        assert!(
            ratios[k].as_f64().is_some_and(|v| v > 0.0),
            "{k} in {ratios:?}"
        );
    }
}

/// The futex hand-off over the eventfd floor, p50 and p99, unpinned, on
/// one core and (with two CPUs) across two: each the ratio of its rows'
/// slice medians, and a target in `bench.md`, met or missed.
fn assert_handoff_ratios(json: &Value, out: &Path, cross_core: bool) {
    let cases = json["cases"].as_array().unwrap();
    let medians = |id: &str| {
        let c = cases.iter().find(|c| c["id"] == id).unwrap();
        (u(&c["slices"], "p50_ns"), u(&c["slices"], "p99_ns"))
    };
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    let mut placements = vec![""];
    placements.push("-same-core");
    if cross_core {
        placements.push("-cross-core");
    }
    for suffix in placements {
        let (b50, b99) = medians(&format!("iceoryx2-block-state{suffix}"));
        let (f50, f99) = medians(&format!("eventfd{suffix}"));
        for (pct, b, f) in [("p50", b50, f50), ("p99", b99, f99)] {
            let key = format!(
                "iceoryx2_block_state_over_eventfd_{pct}{}",
                suffix.replace('-', "_")
            );
            let v = json["ratios"][&key]
                .as_f64()
                .unwrap_or_else(|| panic!("{key} in {}", json["ratios"]));
            assert!((v - b as f64 / f as f64).abs() < 1e-9, "{key}: {v}");
            let line = md
                .lines()
                .find(|l| {
                    l.contains(&format!(
                        "| iceoryx2-block-state{suffix} {pct} / eventfd{suffix} {pct}"
                    ))
                })
                .unwrap_or_else(|| panic!("no {key} target in {md}"));
            assert!(line.contains(&format!("{v:.3}")), "{line}");
            assert!(
                line.ends_with("| met |") || line.ends_with("| **missed** |"),
                "{line}"
            );
        }
    }
    if !cross_core {
        assert!(md.contains("the cross-core cases were skipped"), "{md}");
    }
    assert!(
        md.contains("two spinners at SCHED_FIFO on one core never yield"),
        "{md}"
    );
}

/// The cycle cases (cyclictest too, where it ran) ran in the same 5
/// interleaved slices of a quick run, and each slice median lies within
/// its case's recorded values.
fn assert_cycle_slices(cases: &[Value], cyclictest_ran: bool) {
    let mut sliced = vec!["periodic-cycle", "bare-loop"];
    if cyclictest_ran {
        sliced.push("cyclictest");
    }
    for id in sliced {
        let c = cases.iter().find(|c| c["id"] == id).unwrap();
        let m = &c["slices"];
        assert_eq!(u(m, "slices"), 5, "{id}: {c}");
        for (k, hi) in [("p50_ns", "max_ns"), ("p99_ns", "max_ns")] {
            assert!(u(m, k) > 0 && u(m, k) <= u(c, hi), "{id}: {k} {c}");
        }
        if id != "cyclictest" {
            assert!(
                c["detail"].as_str().unwrap().contains("5 slices"),
                "{id}: {c}"
            );
        }
    }
}

/// `bench.md` states the targets and the noise; the plots are drawn.
fn assert_readable_report(out: &Path) {
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert!(md.contains("## Targets"), "{md}");
    assert!(md.contains("met") || md.contains("missed"), "{md}");
    assert!(md.contains("## Noise"), "{md}");
    for svg in ["latency.svg", "cycle.svg"] {
        let s = std::fs::read_to_string(out.join(svg)).unwrap();
        assert!(s.contains("<svg"), "{svg}");
        assert!(
            s.contains("iceoryx2-spin-frame") && s.contains("eventfd-same-core")
                || svg == "cycle.svg",
            "{svg}"
        );
    }
}

/// A stand-in for case 3: fixed histograms, so the hook, the rows and the
/// ratios are checked without the real stack.
struct FakeStack;

impl StackRunner for FakeStack {
    fn run(&mut self, ctx: &StackContext<'_>) -> Result<Vec<StackRow>, BenchError> {
        assert!(ctx.duration_s > 0.0 && ctx.out.is_dir());
        let hist = |base: u64| -> Histogram<u64> {
            let mut h = new_latency_histogram();
            for v in 0..1000 {
                h.record(base + v).unwrap();
            }
            h
        };
        Ok(vec![
            StackRow {
                name: "stack-s2a".into(),
                role: StackRole::SensorToActuator {
                    strategy: hand_bus::WaitStrategy::Block,
                },
                payload_bytes: std::mem::size_of::<hand_bus::PlantState>(),
                hist: hist(50_000),
                cpu_s: 0.1,
                wall_s: 1.0,
                detail: "fake".into(),
                slices: None,
            },
            StackRow {
                name: "stack-wake-plant".into(),
                role: StackRole::WakeUp,
                payload_bytes: 0,
                hist: hist(20_000),
                cpu_s: 0.1,
                wall_s: 1.0,
                detail: "fake".into(),
                slices: None,
            },
        ])
    }
}

#[test]
fn stack_hook_adds_rows_and_ratios() {
    let _serial = serial();
    let dir = TempDir::new("bench-stack");
    let out = dir.join("out");
    let mut opts = quick(&out);
    opts.samples = 300;
    opts.cycle_s = Some(0.2);
    opts.cases = Some(vec![
        BenchCase::RoundTrip {
            transport: Transport::IoxBlock,
            payload: Payload::State,
        },
        BenchCase::Cycle(CycleKind::Bare),
    ]);
    let report = run_bench_with(&opts, Some(&mut FakeStack)).unwrap_or_else(|e| panic!("{e}"));
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let stack: Vec<&Value> = json["cases"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|c| c["kind"] == "stack")
        .collect();
    assert_eq!(stack.len(), 2, "{json}");
    assert_eq!(u(stack[0], "count"), 1000);
    let ratios = &json["ratios"];
    let s2a = ratios["stack_s2a_p50_over_roundtrip_p50"].as_f64().unwrap();
    let rt = report.case("iceoryx2-block-state").unwrap().p50_ns as f64;
    let fake_p50 = report.case("stack-s2a").unwrap().p50_ns as f64;
    assert!((s2a - fake_p50 / rt).abs() < 1e-9);
    assert!(ratios["stack_wake_plant_p99_over_bare_p99"]
        .as_f64()
        .is_some());
    assert_eq!(hgrm_total_count(&out.join("stack-s2a.hgrm")), 1000);
    assert!(report
        .targets
        .iter()
        .any(|t| t.ratio == "stack_s2a_p50_over_roundtrip_p50" && t.met.is_some()));
}

#[test]
fn a_missing_peer_says_how_to_build_it() {
    let _serial = serial();
    let dir = TempDir::new("bench-nopeer");
    let out = dir.join("out");
    let mut opts = quick(&out);
    opts.peer = Some(out.join("no-such-bench-peer"));
    let e = run_bench(&opts).unwrap_err();
    assert!(matches!(e, BenchError::PeerNotFound { .. }), "{e}");
    assert!(e.to_string().contains("cargo build -p supervisor"), "{e}");
}

/// The stack case's slices: each factor's two conditions and the left-out
/// switch seconds add up to the run's sensor-to-actuator count; every
/// condition had slices; the recording says which seconds it was paused,
/// and was paused for part of the run only.
fn assert_slices_account_for_the_run(sliced: &[&Value], s2a_count: u64, stack_summary: &Value) {
    let count = |id: &str| {
        let c = sliced.iter().find(|c| c["id"] == id).unwrap();
        if id != "stack-s2a-switch-seconds" {
            assert!(u(&c["slices"], "slices") >= 1, "{id}: {c}");
        }
        u(c, "count")
    };
    let left_out = count("stack-s2a-switch-seconds");
    assert!(left_out > 0, "the switch seconds hold samples");
    assert_eq!(
        count("stack-s2a-recording-off") + count("stack-s2a-recording-on") + left_out,
        s2a_count
    );
    assert_eq!(
        count("stack-s2a-viewers-0") + count("stack-s2a-viewers-2") + left_out,
        s2a_count
    );
    let recording = &stack_summary["recording"];
    assert!(u(recording, "paused_messages") > 0, "{recording}");
    let paused = recording["paused_seconds"]
        .as_array()
        .expect("paused seconds");
    assert!(!paused.is_empty(), "{recording}");
    // The switch flips on the bench's clock and the writer follows it at
    // its next flush, so a paused second can sit on either side of a slice
    // edge: what is asserted is that the pause took effect, not when.
    let seconds: Vec<u64> = paused.iter().map(|s| s.as_u64().unwrap()).collect();
    assert!(seconds.windows(2).all(|w| w[0] < w[1]), "{recording}");
    let run_s = u(&stack_summary["run"], "samples_expected").div_ceil(1000);
    assert!(seconds.iter().all(|&s| s <= run_s), "{recording}");
    // Half the slices record: neither none nor all of the seconds paused.
    assert!(seconds.len() < run_s as usize, "{recording}");
    // And the slices with recording wrote.
    assert!(u(recording, "messages") > 0, "{recording}");
}

/// The stack case's ratios are in `bench.json`, its targets in `bench.md`.
fn assert_stack_ratios_and_targets(json: &Value, out: &Path) {
    let ratios = &json["ratios"];
    for k in [
        "stack_s2a_p50_over_roundtrip_p50",
        "stack_wake_plant_p99_over_bare_p99",
        "stack_wake_vision_p99_over_bare_p99",
        "stack_s2a_p50_recording_on_over_off",
        "stack_s2a_p50_viewers_2_over_0",
    ] {
        assert!(
            ratios[k].as_f64().is_some_and(|v| v > 0.0),
            "{k} in {ratios}"
        );
    }
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert!(md.contains("## The whole stack in real time"), "{md}");
    assert!(
        md.contains("stack-s2a p50 / iceoryx2-block state round trip p50"),
        "{md}"
    );
    assert!(md.contains("controller's compute"), "{md}");
    assert!(
        md.contains("slices recording run.mcap / slices with it paused"),
        "{md}"
    );
    assert!(
        md.contains("slices with 2 live viewers / slices with none"),
        "{md}"
    );
}

/// The lockstep part of case 3: three whole-process runs of each kind (the
/// quick bench's), their last reports byte-identical, and the ratio of the
/// medians in `bench.json` and as a target in `bench.md`.
fn assert_lockstep_against_simulate(walls: &[&Value], json: &Value, out: &Path) {
    for row in walls {
        let id = row["id"].as_str().unwrap();
        assert_eq!(u(row, "count"), 3, "{id}: {row}");
        assert!(u(row, "p50_ns") > 0, "{id}: {row}");
        assert_eq!(hgrm_total_count(&out.join(format!("{id}.hgrm"))), 3, "{id}");
    }
    let csv =
        |kind: &str| std::fs::read(out.join("lockstep").join(kind).join("timeseries.csv")).unwrap();
    let lockstep = csv("lockstep");
    // The paper's 21 s at 1 kHz: a header and 21000 rows.
    assert_eq!(lockstep.iter().filter(|&&b| b == b'\n').count(), 21_001);
    assert!(
        lockstep == csv("simulate"),
        "lockstep's timeseries differs from simulate's"
    );
    let ratio = json["ratios"]["stack_lockstep_wall_p50_over_simulate_p50"]
        .as_f64()
        .unwrap_or_else(|| panic!("no lockstep ratio in {}", json["ratios"]));
    let expected = u(walls[0], "p50_ns") as f64 / u(walls[1], "p50_ns") as f64;
    assert!(
        (ratio - expected).abs() < 1e-12,
        "{ratio} against {expected}"
    );
    let md = std::fs::read_to_string(out.join("bench.md")).unwrap();
    assert!(
        md.contains("lockstep run wall time / simulate wall time"),
        "{md}"
    );
}

/// `supervisor bench --quick` as a user runs it: cases 1 and 2, and case 3
/// with the real stack (three processes over iceoryx2 in real time for
/// 24 s of interleaved slices, started by `supervisor::run::run` from
/// beside the executable, two viewers attached in half of them).
#[test]
fn quick_bench_with_the_real_stack() {
    let _serial = serial();
    let dir = TempDir::new("bench-real-stack");
    let out = dir.join("out");
    let run = Command::new(supervisor_bin())
        .args([
            "bench",
            "--quick",
            "--samples",
            &SAMPLES.to_string(),
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("the supervisor binary starts");
    assert!(
        run.status.success(),
        "supervisor bench failed ({}):\n{}",
        run.status,
        String::from_utf8_lossy(&run.stderr)
    );
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let cases = json["cases"].as_array().expect("cases is an array");
    let stack: Vec<&Value> = cases.iter().filter(|c| c["kind"] == "stack").collect();
    let ids: Vec<&str> = stack.iter().map(|c| c["id"].as_str().unwrap()).collect();
    assert_eq!(
        ids,
        [
            "stack-s2a",
            "stack-wake-plant",
            "stack-wake-vision",
            "stack-wake-controller",
            "stack-controller-compute",
            "stack-s2a-recording-off",
            "stack-s2a-recording-on",
            "stack-s2a-viewers-0",
            "stack-s2a-viewers-2",
            "stack-s2a-switch-seconds",
            "stack-lockstep-wall",
            "stack-simulate-wall",
        ],
        "{json}"
    );
    // Each case is its histogram in the stack's own report (`stack/`): the
    // same count. The plant runs exactly one cycle per period (catch-up):
    // 1 kHz for the run's length (its slices). The others may skip a sample
    // on a loaded machine, which their report counts, never more than that.
    let stack_summary = summary(&out.join("stack"));
    let samples = u(&stack_summary["run"], "samples_expected");
    let (whole, rest) = stack.split_at(5);
    let (sliced, walls) = rest.split_at(5);
    assert_slices_account_for_the_run(sliced, u(whole[0], "count"), &stack_summary);
    assert_lockstep_against_simulate(walls, &json, &out);
    for c in whole {
        let id = c["id"].as_str().unwrap();
        let histogram = match id {
            "stack-s2a" => "sensor_to_actuator",
            "stack-wake-plant" => "plant_wakeup",
            "stack-wake-vision" => "vision_wakeup",
            "stack-wake-controller" => "controller_wakeup",
            _ => "controller_compute",
        };
        let count = u(c, "count");
        assert_eq!(
            Some(count),
            stack_summary["latency"][histogram]["count"].as_u64(),
            "{id} against the stack's {histogram}"
        );
        if id == "stack-wake-plant" {
            assert_eq!(count, samples, "{id}");
        } else {
            assert!(count > 0 && count <= samples, "{id}: {count} of {samples}");
        }
        let p = ["p50_ns", "p90_ns", "p99_ns", "p999_ns", "max_ns"].map(|k| u(c, k));
        assert!(p[0] > 0, "{id}: zero p50 {c}");
        assert!(
            p.windows(2).all(|w| w[0] <= w[1]),
            "{id}: percentiles out of order {p:?}"
        );
        assert!(c["cpu_s"].as_f64().is_some_and(|v| v > 0.0), "{id}: {c}");
        assert_eq!(
            hgrm_total_count(&out.join(format!("{id}.hgrm"))),
            u(c, "count"),
            "{id}"
        );
    }
    assert_stack_ratios_and_targets(&json, &out);
    // The run's own report is kept beside the bench's.
    assert!(out.join("stack/summary.json").is_file());
}

/// With one CPU allowed the same-core hand-offs run, both ends on it, and
/// the cross-core ones are skipped with a note, not a failure.
#[test]
fn one_allowed_cpu_skips_the_cross_core_cases() {
    let _serial = serial();
    let dir = TempDir::new("bench-one-cpu");
    let out = dir.join("out");
    let mut opts = quick(&out);
    opts.samples = 300;
    let handoffs = [
        (Transport::IoxBlock, Payload::State),
        (Transport::IoxBlockEvent, Payload::State),
        (Transport::Eventfd, Payload::Empty),
    ];
    let mut cases: Vec<BenchCase> = handoffs
        .iter()
        .map(|&(transport, payload)| BenchCase::RoundTrip { transport, payload })
        .collect();
    for placement in [Placement::SameCore, Placement::CrossCore] {
        cases.extend(
            handoffs
                .iter()
                .map(|&(transport, payload)| BenchCase::PinnedRoundTrip {
                    transport,
                    payload,
                    placement,
                }),
        );
    }
    opts.cases = Some(cases);
    // The test's own first allowed CPU, for a thread of its own.
    let cpu = std::thread::spawn(|| {
        // SAFETY: sched_getcpu takes no argument.
        usize::try_from(unsafe { libc::sched_getcpu() }).unwrap()
    })
    .join()
    .unwrap();
    let report = std::thread::spawn(move || {
        // The bench reads its allowed CPUs from the thread that runs it.
        hand_bus::pin_thread_to_cpu(cpu).expect("pinning the test's thread");
        run_bench(&opts).unwrap_or_else(|e| panic!("{e}"))
    })
    .join()
    .unwrap();
    assert_eq!(report.machine.allowed_cpus, [cpu]);
    let ids: Vec<&str> = report.cases.iter().map(|c| c.id.as_str()).collect();
    let mut expected: Vec<String> = HANDOFFS.iter().map(|h| h.to_string()).collect();
    expected.extend(pinned_ids(&[cpu]));
    assert_eq!(ids, expected);
    let json: Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("bench.json")).unwrap()).unwrap();
    let cases = json["cases"].as_array().unwrap();
    for c in cases {
        assert_eq!(u(c, "count"), 300, "{c}");
        let id = c["id"].as_str().unwrap();
        assert_eq!(
            hgrm_total_count(&out.join(format!("{id}.hgrm"))),
            300,
            "{id}"
        );
    }
    let pinned = pinned_ids(&[cpu]);
    assert_handoffs_interleaved(cases, &pinned);
    assert_pinned_where_asked(cases, &pinned, &[cpu]);
    assert_handoff_ratios(&json, &out, false);
    let cross = report
        .targets
        .iter()
        .find(|t| t.ratio == "iceoryx2_block_state_over_eventfd_p50_cross_core")
        .expect("the cross-core target is listed");
    assert_eq!(cross.met, None, "not measured, not missed");
}
