//! `supervisor replay`: a recorded run's commands made again by the
//! controller binary, bit for bit; a changed gain diverges where it first
//! acts; a bad recording is refused with exit 2.
//!
//! The real-time runs of this file run one at a time ([`serial`]).

use stack_tests::*;

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};

use hand_bus::NOT_MEASURED;
use hand_stack::config::StackConfig;

/// A finished `supervisor replay`: its exit code, stdout and stderr.
struct Replayed {
    code: Option<i32>,
    stdout: String,
    stderr: String,
}

fn replay(recording: &Path, out: &Path, config: Option<&Path>) -> Replayed {
    replay_within(recording, out, config, None)
}

/// [`replay`], with the replaying processes' data (`RLIMIT_DATA`: the heap,
/// not a file's mapped pages) limited to `data_limit` bytes if given.
fn replay_within(
    recording: &Path,
    out: &Path,
    config: Option<&Path>,
    data_limit: Option<u64>,
) -> Replayed {
    let mut cmd = Command::new(supervisor_bin());
    cmd.arg("replay").arg(recording).arg("--out").arg(out);
    if let Some(c) = config {
        cmd.arg("--config").arg(c);
    }
    if let Some(limit) = data_limit {
        // SAFETY: setrlimit is async-signal-safe; it lowers the limit of
        // the child about to exec (and of the controller it starts) only.
        unsafe {
            std::os::unix::process::CommandExt::pre_exec(&mut cmd, move || {
                let lim = libc::rlimit {
                    rlim_cur: limit,
                    rlim_max: libc::RLIM_INFINITY,
                };
                if libc::setrlimit(libc::RLIMIT_DATA, &lim) == 0 {
                    Ok(())
                } else {
                    Err(std::io::Error::last_os_error())
                }
            });
        }
    }
    let done = cmd
        .stdin(Stdio::null())
        .output()
        .expect("starting supervisor replay");
    let r = Replayed {
        code: done.status.code(),
        stdout: String::from_utf8_lossy(&done.stdout).into_owned(),
        stderr: String::from_utf8_lossy(&done.stderr).into_owned(),
    };
    eprintln!("{}{}", r.stdout, r.stderr);
    r
}

fn report(out: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(out.join("replay.json")).expect("replay.json");
    serde_json::from_str(&text).expect("replay.json parses")
}

/// `commands.csv` as rows of named text fields.
fn commands_csv(out: &Path) -> Vec<std::collections::HashMap<String, String>> {
    let mut table = csv::Reader::from_path(out.join("commands.csv")).expect("commands.csv");
    table
        .deserialize()
        .map(|row| row.expect("a row of commands.csv"))
        .collect()
}

/// A recorded run of `duration` s in `mode` (with `extra` arguments) into
/// `dir/run`; its `run.mcap`.
fn recorded_run(
    dir: &TempDir,
    mode: &str,
    duration: &str,
    config: &Path,
    extra: &[&str],
) -> PathBuf {
    let out = dir.join("run");
    let instance = unique_instance("replay");
    let mut args = run_args(&out, mode, duration, Some(config), &instance);
    args.extend(extra.iter().map(|s| s.to_string()));
    let run = run_supervisor(&strs(&args), &[]);
    assert_eq!(run.code(), Some(0), "{}", run.stderr);
    let mcap = out.join("run.mcap");
    assert!(mcap.is_file(), "the run wrote no run.mcap");
    mcap
}

/// The stale-estimate bound set explicitly, so the test knows which
/// estimates the law used.
const MAX_AGE_MS: f64 = 200.0;

fn base_config(dir: &TempDir) -> PathBuf {
    write_config(
        dir,
        "base.toml",
        &format!("[controller]\nmax_estimate_age_ms = {MAX_AGE_MS}\n"),
    )
}

/// The count of `topic` in the `recording` section of summary `s`.
fn recorded_topic<'a>(s: &'a serde_json::Value, topic: &str) -> &'a serde_json::Value {
    s["recording"]["topics"]
        .as_array()
        .expect("recording.topics")
        .iter()
        .find(|t| t["topic"] == topic)
        .unwrap_or_else(|| panic!("no {topic} in the recording"))
}

/// Replays `recording` of the run in `run_dir` and checks that it is
/// identical, over every command the recording holds, made by `lifetimes`
/// controller processes.
fn assert_identical(recording: &Path, out: &Path, run_dir: &Path, lifetimes: u64) {
    let r = replay(recording, out, None);
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("identical"), "{}", r.stdout);
    let rep = report(out);
    assert_eq!(rep["verdict"], "identical");
    assert!(rep["first_difference"].is_null());
    assert_eq!(rep["lifetimes"].as_u64(), Some(lifetimes));
    // Every command the run recorded was replayed, none lost on the way.
    let s = summary(run_dir);
    let commands = recorded_topic(&s, "/controller/command");
    assert_eq!(commands["lost"].as_u64(), Some(0));
    let recorded = commands["messages"].as_u64().unwrap();
    assert_eq!(rep["commands"].as_u64(), Some(recorded));
    assert_eq!(commands_csv(out).len() as u64, recorded);
    if lifetimes == 1 {
        // ... and they are every command the controller says it sent.
        let sent = s["processes"]["controller"]["cycles"].as_u64().unwrap();
        assert_eq!(recorded, sent);
    }
}

#[test]
fn a_real_time_run_replays_identically() {
    let _serial = serial();
    let dir = TempDir::new("replay-rt");
    let recording = recorded_run(&dir, "realtime", "2", &base_config(&dir), &[]);
    assert_identical(&recording, &dir.join("replayed"), &dir.join("run"), 1);
}

#[test]
fn a_lockstep_run_with_record_replays_identically() {
    let _serial = serial();
    let dir = TempDir::new("replay-ls");
    let recording = recorded_run(&dir, "lockstep", "2", &base_config(&dir), &["--record"]);
    assert_identical(&recording, &dir.join("replayed"), &dir.join("run"), 1);
}

/// A recording of the camera's frames is far larger than what replay needs
/// (its small topics): replay maps the file instead of reading it, so a
/// recording larger than the memory the process may allocate still
/// replays. Here: ~35 MB of noisy frames against a 24 MiB limit on the
/// replaying processes' data (`RLIMIT_DATA`, which counts the heap, not a
/// file's mapped pages); reading the file into memory fails with "out of
/// memory" under it.
#[test]
fn a_recording_larger_than_the_memory_allowed_still_replays() {
    let _serial = serial();
    let dir = TempDir::new("replay-big");
    let config = write_config(
        &dir,
        "frames.toml",
        &format!(
            "[controller]\nmax_estimate_age_ms = {MAX_AGE_MS}\n\
             [vision]\nestimator = \"image\"\nframe_rate_hz = 30.0\n\
             [vision.image]\nnoise_std_grey = 8.0\n"
        ),
    );
    let recording = recorded_run(&dir, "lockstep", "4", &config, &["--record-frames"]);
    let limit: u64 = 24 << 20;
    let size = std::fs::metadata(&recording).unwrap().len();
    assert!(
        size > limit + (8 << 20),
        "the recording is only {size} bytes"
    );
    let out = dir.join("replayed");
    let r = replay_within(&recording, &out, None, Some(limit));
    assert_eq!(r.code, Some(0), "{}", r.stderr);
    assert!(r.stdout.contains("identical"), "{}", r.stdout);
    let rep = report(&out);
    assert_eq!(rep["verdict"], "identical");
    let s = summary(&dir.join("run"));
    let frames = recorded_topic(&s, "/vision/frame");
    assert!(frames["messages"].as_u64().unwrap() >= 100, "{frames}");
}

/// A run of `mode` whose controller is killed at 1.2 s (the supervisor's
/// SIGKILL in real time, the schedule in lockstep) and restarted: the
/// restarted controller resumed from what the plant held, and replays as
/// a second process from the same held state.
fn assert_a_restart_replays_identically(mode: &str, extra: &[&str]) {
    let dir = TempDir::new("replay-restart");
    let config = write_config(
        &dir,
        "kill.toml",
        &format!(
            "[controller]\nmax_estimate_age_ms = {MAX_AGE_MS}\n\n\
             [[faults]]\nat_s = 1.2\nprocess = \"controller\"\nkind = \"kill\"\nduration_ms = 50\n"
        ),
    );
    let recording = recorded_run(&dir, mode, "2.5", &config, extra);
    let s = summary(&dir.join("run"));
    assert_eq!(
        s["restarts"].as_array().map(Vec::len),
        Some(1),
        "{}",
        s["restarts"]
    );
    assert_identical(&recording, &dir.join("replayed"), &dir.join("run"), 2);
}

#[test]
fn a_real_time_run_with_a_controller_restart_replays_identically() {
    let _serial = serial();
    assert_a_restart_replays_identically("realtime", &[]);
}

#[test]
fn a_lockstep_run_with_a_controller_restart_replays_identically() {
    let _serial = serial();
    assert_a_restart_replays_identically("lockstep", &["--record"]);
}

/// The first command after the step at `first_step_s` whose estimate the
/// law used (valid and no older than the bound): the first at which the
/// integrator gain acts. (Before the step θ_o is within 1e-14 rad of its
/// zero target, and K_I·e·dt is far below half an ulp of θ₁₁^d: the
/// integrator's bits do not move.)
fn first_acting_command(commands: &[std::collections::HashMap<String, String>]) -> usize {
    commands
        .iter()
        .position(|c| {
            let desired: f64 = c["theta_o_desired"].parse().unwrap();
            let estimate: u64 = c["estimate_seq"].parse().unwrap();
            let age: u64 = c["estimate_age_ns"].parse().unwrap();
            desired != 0.0 && estimate != NOT_MEASURED && age as f64 <= MAX_AGE_MS * 1e6
        })
        .expect("a command after the step used an estimate")
}

#[test]
fn a_changed_integrator_gain_diverges_at_the_first_command_after_the_step() {
    let _serial = serial();
    let dir = TempDir::new("replay-ki");
    let recording = recorded_run(&dir, "realtime", "2", &base_config(&dir), &[]);
    // The recorded commands, as the identical replay writes them.
    let same = dir.join("same");
    assert_eq!(replay(&recording, &same, None).code, Some(0));
    let expected = first_acting_command(&commands_csv(&same));

    let mut cfg = StackConfig::load(Some(&dir.join("run/config.toml"))).unwrap();
    cfg.controller.ki_stp_per_s *= 1.5;
    let changed = write_config(&dir, "ki.toml", &cfg.to_toml_string());
    let out = dir.join("ki");
    let r = replay(&recording, &out, Some(&changed));
    assert_eq!(r.code, Some(3), "{}", r.stderr);
    assert!(r.stdout.contains("differs"), "{}", r.stdout);
    let d = &report(&out)["first_difference"];
    assert_eq!(d["index"].as_u64(), Some(expected as u64), "{d}");
    // θ₁₁^d moves first, and u11 is the first field made from it.
    assert_eq!(d["field"], "u11", "{d}");
    // What the changed controller would have commanded: every command.
    let replayed = commands_csv(&out);
    assert_eq!(replayed.len(), commands_csv(&same).len());
    assert_eq!(replayed[..expected], commands_csv(&same)[..expected]);
    assert_ne!(
        replayed[expected]["theta11_desired"],
        commands_csv(&same)[expected]["theta11_desired"]
    );
}

#[test]
fn a_missing_or_corrupt_recording_is_refused_with_exit_2() {
    let dir = TempDir::new("replay-bad");
    let missing = replay(&dir.join("nothing/run.mcap"), &dir.join("out1"), None);
    assert_eq!(missing.code, Some(2), "{}", missing.stderr);
    assert!(
        missing.stderr.contains("cannot be read"),
        "{}",
        missing.stderr
    );

    let corrupt = dir.join("run.mcap");
    std::fs::write(&corrupt, b"this is not an MCAP file at all").unwrap();
    let r = replay(&corrupt, &dir.join("out2"), None);
    assert_eq!(r.code, Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("not an MCAP recording"), "{}", r.stderr);
    assert!(
        r.stderr.contains(&corrupt.display().to_string()),
        "{}",
        r.stderr
    );
    assert!(!dir.join("out2/replay.json").exists());
}
