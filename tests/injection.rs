//! The camera's delay as the controller sees it, changed by configuration
//! (`[[vision.delay_schedule]]`) and live (`supervisor inject`), and the
//! image estimator in the loop.
//!
//! Lockstep tests assert exact rows (simulated time); the one real-time
//! test asserts only what the stack reports (exit codes, messages, the
//! timeseries column and the summary's list), never a duration.

use stack_tests::*;

use std::process::{Command, Output};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;

/// `supervisor run --mode lockstep` of `duration` s with `config`, which
/// must succeed; the directory (with `stack.toml`) and the report.
fn lockstep(tag: &str, config: &str, duration: &str) -> (TempDir, std::path::PathBuf) {
    let dir = TempDir::new(tag);
    let config = write_config(&dir, "stack.toml", config);
    let (out, run) = lockstep_into(&dir, tag, Some(&config), duration, &[]);
    assert_eq!(run.code(), Some(0), "lockstep run failed:\n{}", run.stderr);
    (dir, out)
}

/// `supervisor simulate` of the same configuration into `dir/sim`, which
/// must succeed.
fn simulate(dir: &TempDir, duration: &str) -> std::path::PathBuf {
    let (out, sim) = simulate_into(dir, "sim", Some(&dir.join("stack.toml")), duration, &[]);
    assert_eq!(sim.code(), Some(0), "simulate failed:\n{}", sim.stderr);
    out
}

/// The estimate age after the first delivery is the latency D, within one
/// camera period, and `vision_delay_ms` says D throughout.
fn assert_age_is_latency(rows: &[Vec<f64>], d_ms: f64, frame_period_ms: f64) {
    let (age, delay) = (column("estimate_age_ms"), column("vision_delay_ms"));
    let first = rows
        .iter()
        .position(|r| r[age].is_finite())
        .expect("an estimate was delivered");
    assert!(
        rows[first][column("t_s")] * 1e3 >= d_ms - 1e-9,
        "first delivery before the latency"
    );
    for r in &rows[first..] {
        assert!(
            r[age] >= d_ms - 1e-9 && r[age] <= d_ms + frame_period_ms + 1e-9,
            "age {} ms at t = {} s, latency {d_ms} ms",
            r[age],
            r[column("t_s")]
        );
    }
    assert!(rows.iter().all(|r| r[delay] == d_ms));
}

#[test]
fn fixed_latency_is_the_estimate_age_with_the_1khz_camera() {
    let _serial = serial();
    let (_dir, out) = lockstep("age1k", "[vision]\nlatency_ms = 50\n", "1");
    let rows = timeseries(&out);
    assert_eq!(rows.len(), 1000);
    assert_age_is_latency(&rows, 50.0, 1.0);
    // At 1 kHz with the control sample, the age is exactly the latency.
    assert!(rows[50..]
        .iter()
        .all(|r| r[column("estimate_age_ms")] == 50.0));
}

#[test]
fn fixed_latency_is_the_estimate_age_with_a_30hz_camera() {
    let _serial = serial();
    let (_dir, out) = lockstep(
        "age30",
        "[vision]\npreset = \"camera30\"\nlatency_ms = 100\n",
        "1",
    );
    let rows = timeseries(&out);
    assert_age_is_latency(&rows, 100.0, 1000.0 / 30.0);
    // The age saws between D and D + one period: both ends are reached.
    let ages: Vec<f64> = rows[100..]
        .iter()
        .map(|r| r[column("estimate_age_ms")])
        .collect();
    assert!(ages.contains(&100.0));
    assert!(ages.iter().any(|&a| a > 130.0));
}

#[test]
fn scheduled_change_applies_from_the_next_frame_and_lockstep_equals_simulate() {
    let _serial = serial();
    let config = "[[vision.delay_schedule]]\nat_s = 1.0\ndelay_ms = 80\n";
    let (dir, run) = lockstep("sched", config, "2");
    let sim = simulate(&dir, "2");
    assert_identical_timeseries(&run, &sim, timeseries(&sim).len());

    let rows = timeseries(&run);
    let (delay, age) = (column("vision_delay_ms"), column("estimate_age_ms"));
    // The change is in force from the sample at t = 1 s, exactly.
    let switch = rows.iter().position(|r| r[delay] == 80.0).unwrap();
    assert_eq!(switch, 1000);
    assert!(rows[..1000].iter().all(|r| r[delay] == 0.0));
    assert!(rows[1000..].iter().all(|r| r[delay] == 80.0));
    // Frame 999, the last with no latency, is used until frame 1000, the
    // first with 80 ms, arrives at 1.080 s; from then on the age is 80 ms.
    assert_eq!(rows[999][age], 0.0);
    for (k, r) in rows.iter().enumerate().take(1080).skip(1000) {
        assert_eq!(r[age], (k - 999) as f64, "row {k}");
    }
    assert!(rows[1080..].iter().all(|r| r[age] == 80.0));

    let (s, r) = (summary(&run), summary(&sim));
    assert_eq!(s["injections"], r["injections"]);
    let inj = s["injections"].as_array().unwrap();
    assert_eq!(inj.len(), 1);
    assert_eq!(inj[0]["at_s"], 1.0);
    assert_eq!(inj[0]["delay_ms"], 80.0);
    assert_eq!(inj[0]["source"], "schedule");
    assert_eq!(inj[0]["accepted"], true);
    assert_eq!(s["vision"], r["vision"]);
}

#[test]
fn image_estimator_closes_the_loop_like_truth_and_publishes_frames() {
    let _serial = serial();
    let config = "[vision]\nestimator = \"image\"\n";
    let dir = TempDir::new("image");
    let config_path = write_config(&dir, "stack.toml", config);
    let instance = unique_instance("image");
    let out = dir.join("run");

    // A viewer of the frame topic, in a thread of its own (a Bus is not
    // Send), reading each frame's header in place.
    let stop = Arc::new(AtomicBool::new(false));
    let (ready_tx, ready_rx) = std::sync::mpsc::channel();
    let viewer = {
        let stop = stop.clone();
        let instance = instance.clone();
        std::thread::spawn(move || {
            let bus = hand_bus::Bus::open(&instance, "viewer").unwrap();
            let frames = bus.subscriber(&bus.names().vision_frame()).unwrap();
            ready_tx.send(()).unwrap();
            let mut seen = Vec::new();
            while !stop.load(Ordering::Relaxed) {
                while let Some(h) = frames
                    .receive_in_place(|f| {
                        // The object (grey 200) is at the centre, the
                        // background (40) in the corner.
                        let img = f.image();
                        let w = f.width as usize;
                        let centre = img[(f.height as usize / 2) * w + w / 2];
                        (f.seq, f.width, f.height, img.len(), centre, img[0])
                    })
                    .unwrap()
                {
                    seen.push(h);
                }
                std::thread::sleep(std::time::Duration::from_micros(200));
            }
            seen
        })
    };
    ready_rx.recv().unwrap();
    let run = run_supervisor(
        &strs(&run_args(
            &out,
            "lockstep",
            "2",
            Some(&config_path),
            &instance,
        )),
        &[],
    );
    stop.store(true, Ordering::Relaxed);
    let seen = viewer.join().unwrap();
    assert_eq!(run.code(), Some(0), "lockstep run failed:\n{}", run.stderr);

    assert!(!seen.is_empty(), "no frame reached the viewer");
    assert!(
        seen.windows(2).all(|w| w[0].0 < w[1].0),
        "frame seq increases"
    );
    for &(seq, w, h, len, centre, corner) in &seen {
        assert_eq!((w, h, len), (640, 480, 640 * 480), "frame {seq}");
        assert_eq!((centre, corner), (200, 40), "frame {seq}");
    }

    let sim = simulate(&dir, "2");
    assert_identical_timeseries(&out, &sim, timeseries(&sim).len());
    let (s, r) = (summary(&out), summary(&sim));
    let err = &s["estimator_error_deg"];
    assert_eq!(err, &r["estimator_error_deg"]);
    assert!(err["max"].as_f64().unwrap() < 0.2, "{err}");
    assert!(err["rms"].as_f64().unwrap() <= err["max"].as_f64().unwrap());
    assert_eq!(s["estimator"]["frames_rendered"], 2000);
    assert_eq!(s["estimator"]["estimates_failed"], 0);

    // The same run with the ground truth: the loop converges alike.
    let truth_dir = TempDir::new("image-truth");
    let truth = truth_dir.join("sim");
    let t = run_supervisor(
        &[
            "simulate",
            "--out",
            &truth.display().to_string(),
            "--duration",
            "2",
        ],
        &[],
    );
    assert_eq!(t.code(), Some(0));
    let (fi, ft) = (
        s["final_abs_error_deg"].as_f64().unwrap(),
        summary(&truth)["final_abs_error_deg"].as_f64().unwrap(),
    );
    assert!((fi - ft).abs() < 0.01, "image {fi}° vs truth {ft}°");
}

/// `supervisor inject ARGS` to completion, stdout and stderr captured.
fn inject(args: &[&str]) -> Output {
    let out = Command::new(supervisor_bin())
        .arg("inject")
        .args(args)
        .output()
        .expect("running supervisor inject");
    eprintln!(
        "inject {args:?}: {:?}\n{}{}",
        out.status.code(),
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn live_injection_into_a_running_stack_is_acknowledged_recorded_or_refused() {
    let _serial = serial();
    let dir = TempDir::new("live");
    let out = dir.join("run");
    let instance = unique_instance("live");
    let mut run = spawn_supervisor_piped(
        &strs(&run_args(&out, "realtime", "4", None, &instance)),
        &[],
    );
    run.line_containing("run started");

    let ok = inject(&["--instance", &instance, "--delay-ms", "40"]);
    assert_eq!(ok.status.code(), Some(0));
    let ack = String::from_utf8_lossy(&ok.stdout);
    assert!(
        ack.contains("accepted") && ack.contains("delay 40 ms"),
        "{ack}"
    );

    let bad = inject(&["--instance", &instance, "--delay-ms", "-5"]);
    assert_eq!(bad.status.code(), Some(2));
    let why = String::from_utf8_lossy(&bad.stderr);
    assert!(why.contains("delay_ms = -5"), "{why}");
    assert!(why.contains("0 to 10000"), "{why}");
    assert!(
        why.contains("keeps delay 40 ms"),
        "the old setting stays: {why}"
    );

    let bad = inject(&["--instance", &instance, "--delay-ms", "1", "--drop", "2"]);
    assert_eq!(bad.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&bad.stderr).contains("drop_probability = 2"));

    assert_eq!(run.wait().code(), Some(0), "the real-time run failed");
    let rows = timeseries(&out);
    let delay = column("vision_delay_ms");
    let first = rows
        .iter()
        .position(|r| r[delay] == 40.0)
        .expect("no row shows the injected 40 ms");
    assert!(rows[..first].iter().all(|r| r[delay] == 0.0));
    assert!(
        rows[first..].iter().all(|r| r[delay] == 40.0),
        "a refused change must not alter the delay"
    );
    let s = summary(&out);
    let inj = s["injections"].as_array().expect("injections listed");
    assert_eq!(inj.len(), 3, "{inj:?}");
    assert_eq!(inj[0]["source"], "live");
    assert_eq!(inj[0]["delay_ms"], 40.0);
    assert_eq!(inj[0]["accepted"], true);
    assert!(inj[0]["at_s"].as_f64().unwrap() > 0.0);
    assert_eq!(inj[1]["delay_ms"], -5.0);
    assert_eq!(inj[1]["accepted"], false);
    assert!(inj[1]["reason"].as_str().unwrap().contains("delay_ms"));
    assert_eq!(inj[2]["accepted"], false);
}

#[test]
fn inject_into_no_stack_says_so_and_exits_1() {
    let _serial = serial();
    let instance = unique_instance("nostack");
    let out = inject(&["--instance", &instance, "--delay-ms", "40"]);
    assert_eq!(out.status.code(), Some(1));
    let msg = String::from_utf8_lossy(&out.stderr);
    assert!(
        msg.contains(&format!("no stack named {instance} is running")),
        "{msg}"
    );
}

/// Live delays are judged against the loop's predicted stability margin
/// (π/(2K) ≈ 1471 ms for the paper's STP loop): above half of it accepted
/// with a warning, beyond it refused; a NaN is refused and the report keeps
/// every section (the request's values are written as null).
#[test]
fn live_delays_are_judged_against_the_stability_margin_and_nan_keeps_the_report() {
    let _serial = serial();
    let dir = TempDir::new("margin");
    let out = dir.join("run");
    let instance = unique_instance("margin");
    let mut run = spawn_supervisor_piped(
        &strs(&run_args(&out, "realtime", "2", None, &instance)),
        &[],
    );
    run.line_containing("run started");

    let warned = inject(&["--instance", &instance, "--delay-ms", "800"]);
    assert_eq!(warned.status.code(), Some(0));
    let w = String::from_utf8_lossy(&warned.stderr);
    assert!(
        w.contains("warning")
            && w.contains("above half the loop's predicted critical delay (1471 ms"),
        "{w}"
    );

    let beyond = inject(&["--instance", &instance, "--delay-ms", "5000"]);
    assert_eq!(beyond.status.code(), Some(2));
    let why = String::from_utf8_lossy(&beyond.stderr);
    assert!(
        why.contains("delay_ms = 5000 is beyond the loop's predicted stability margin")
            && why.contains("up to 1471 ms"),
        "{why}"
    );
    assert!(why.contains("keeps delay 800 ms"), "{why}");

    let nan = inject(&["--instance", &instance, "--delay-ms", "nan"]);
    assert_eq!(nan.status.code(), Some(2));

    assert_eq!(run.wait().code(), Some(0), "the real-time run failed");
    let s = summary(&out);
    let inj = s["injections"]
        .as_array()
        .expect("the injections survive a NaN");
    assert_eq!(inj.len(), 3, "{inj:?}");
    assert_eq!(inj[0]["accepted"], true);
    assert_eq!(inj[1]["accepted"], false);
    assert_eq!(inj[2]["accepted"], false);
    assert!(inj[2]["delay_ms"].is_null(), "{}", inj[2]);
    assert!(
        s["vision"]["frames_captured"].as_u64() > Some(0),
        "{}",
        s["vision"]
    );
}
