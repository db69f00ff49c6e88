//! `supervisor top` against running stacks: `--once` and the live view (in
//! an 80×24 pseudo-terminal, read back through a terminal emulator) show
//! the stack's own figures. Exactness: after its report the supervisor
//! publishes one last snapshot built from the same counters and histograms
//! (`--linger`, or `run --top`, keeps it published), so that snapshot must
//! equal summary.json figure for figure.

use stack_tests::*;

use std::io::{Read, Write};
use std::path::Path;
use std::process::Command;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use hand_bus::AGGREGATE_HISTOGRAMS;
use portable_pty::{native_pty_system, CommandBuilder, PtySize};
use supervisor::top::text::latency_cell;

const PROCESSES: [&str; 3] = ["plant", "vision", "controller"];

/// `supervisor top --once --instance NAME`: exit code, stdout, stderr.
fn once(instance: &str) -> (Option<i32>, String, String) {
    let out = Command::new(supervisor_bin())
        .args(["top", "--once", "--instance", instance])
        .output()
        .expect("running supervisor top --once");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

/// The figures a report gives for each process, in the view's column
/// order: cycles, misses, gaps, restarts, watchdog, holds, silences, fifo.
fn process_figures(s: &serde_json::Value, p: &str) -> Vec<String> {
    let proc = &s["processes"][p];
    let count = |section: &str| {
        s[section]
            .as_array()
            .unwrap()
            .iter()
            .filter(|e| e["process"] == p)
            .count()
            .to_string()
    };
    let plant = p == "plant";
    vec![
        proc["telemetry_records"].to_string(),
        proc["deadline_misses"].to_string(),
        proc["sequence_gaps"].to_string(),
        count("restarts"),
        if plant {
            s["watchdog"]["trips_total"].to_string()
        } else {
            "0".into()
        },
        if plant {
            s["hold"]["episodes_total"].to_string()
        } else {
            "0".into()
        },
        count("silences"),
        if proc["fifo_granted"] == true {
            "yes"
        } else {
            "no"
        }
        .into(),
    ]
}

/// Asks `--once` until it shows the final snapshot (or `PATIENCE` passes).
fn final_once(instance: &str) -> String {
    let deadline = Instant::now() + PATIENCE;
    loop {
        let (code, text, err) = once(instance);
        if code == Some(0) && text.contains("finished (report written)") {
            return text;
        }
        assert!(Instant::now() < deadline, "no final snapshot: {err}");
        std::thread::sleep(Duration::from_millis(200));
    }
}

fn assert_once_equals_the_report(text: &str, s: &serde_json::Value) {
    let lines: Vec<&str> = text.lines().collect();
    for (i, p) in PROCESSES.iter().enumerate() {
        let cols: Vec<&str> = lines[2 + i].split_whitespace().collect();
        assert_eq!(cols[0], *p, "{text}");
        assert_eq!(cols[1], "stopped");
        assert_eq!(cols[2..], process_figures(s, p), "{p}: {text}");
    }
    for (i, h) in AGGREGATE_HISTOGRAMS.iter().enumerate() {
        let cols: Vec<&str> = lines[6 + i].split_whitespace().collect();
        assert_eq!(cols[0], *h, "{text}");
        let stats = &s["latency"][h];
        assert_eq!(cols[1], stats["count"].to_string(), "{h}");
        // µs to the ns: exactly the report's ns.
        for (col, key) in [(2, "p50_ns"), (3, "p99_ns"), (4, "max_ns")] {
            let ns = (cols[col].parse::<f64>().unwrap() * 1000.0).round() as u64;
            assert_eq!(Some(ns), stats[key].as_u64(), "{h} {key}: {text}");
        }
        // The last second: part of the whole, never above its max.
        let last_count: u64 = cols[7].parse().unwrap();
        assert!(last_count > 0 && last_count <= stats["count"].as_u64().unwrap());
    }
}

/// A run whose controller is killed and restarted 0.7 s in, so that the
/// restarts, the watchdog and the hold have something to count.
#[test]
fn once_prints_the_reports_own_figures_after_the_run() {
    let _serial = serial();
    let dir = TempDir::new("top-once");
    let out = dir.join("report");
    let instance = unique_instance("toponce");
    let mut args = run_args(&out, "realtime", "3", None, &instance);
    args.extend(["--linger".into(), "60".into()]);
    let mut sup = spawn_supervisor_piped(&strs(&args), &[]);
    let [_, _, controller] = parse_pids(&sup.line_containing("pids plant"));
    sup.line_containing("run started");
    // Mid-run: a running snapshot whose counters only grow after it.
    let (code, mid, err) = once(&instance);
    assert_eq!(code, Some(0), "{err}");
    assert!(mid.contains(": running, real time, stp"), "{mid}");
    std::thread::sleep(Duration::from_millis(700));
    // SAFETY: kill with the pid the supervisor reported for its child.
    assert_eq!(unsafe { libc::kill(controller, libc::SIGKILL) }, 0);
    let text = final_once(&instance);
    let s = summary(&out);
    assert_eq!(
        s["restarts"].as_array().unwrap().len(),
        1,
        "{}",
        s["restarts"]
    );
    assert!(s["watchdog"]["trips_total"].as_u64().unwrap() >= 1);
    assert!(s["hold"]["episodes_total"].as_u64().unwrap() >= 1);
    assert_once_equals_the_report(&text, &s);
    let mid_cycles: u64 = mid
        .lines()
        .nth(2)
        .unwrap()
        .split_whitespace()
        .nth(2)
        .unwrap()
        .parse()
        .unwrap();
    assert!(
        mid_cycles
            <= s["processes"]["plant"]["telemetry_records"]
                .as_u64()
                .unwrap()
    );
    // SIGTERM ends the lingering; the run itself had completed.
    // SAFETY: kill with the pid of our own unreaped child.
    unsafe { libc::kill(sup.pid(), libc::SIGTERM) };
    assert_eq!(sup.wait().code(), Some(0));
    sup.line_containing("report:");
}

#[test]
fn once_without_a_stack_says_so_and_exits_1() {
    let instance = unique_instance("topnone");
    let (code, text, err) = once(&instance);
    assert_eq!(code, Some(1), "{text}");
    assert!(text.is_empty(), "{text}");
    assert!(
        err.contains(&format!("no stack named {instance} is running")),
        "{err}"
    );
}

/// The pseudo-terminal's screen, fed by a reader thread.
struct Screen {
    parser: Arc<Mutex<vt100::Parser>>,
}

impl Screen {
    fn text(&self) -> String {
        self.parser.lock().unwrap().screen().contents()
    }

    /// Waits until the screen contains `needle`; returns the screen.
    fn wait_for(&self, needle: &str) -> String {
        let deadline = Instant::now() + PATIENCE;
        loop {
            let text = self.text();
            if text.contains(needle) {
                return text;
            }
            assert!(Instant::now() < deadline, "{needle:?} never shown:\n{text}");
            std::thread::sleep(Duration::from_millis(50));
        }
    }
}

/// The screen's row that starts with `name`, split at blanks.
fn row<'a>(screen: &'a str, name: &str) -> Vec<&'a str> {
    screen
        .lines()
        .find(|l| l.split_whitespace().next() == Some(name))
        .unwrap_or_else(|| panic!("no row {name}:\n{screen}"))
        .split_whitespace()
        .collect()
}

fn assert_screen_equals_the_report(screen: &str, s: &serde_json::Value) {
    for p in PROCESSES {
        let cols = row(screen, p);
        assert_eq!(cols[1], "stopped", "{screen}");
        assert_eq!(cols[2..10], process_figures(s, p), "{p}:\n{screen}");
    }
    for h in AGGREGATE_HISTOGRAMS {
        let cols = row(screen, h);
        let stats = &s["latency"][h];
        let count = stats["count"].as_u64().unwrap();
        assert_eq!(cols[1], count.to_string(), "{h}");
        for (col, key) in [(2, "p50_ns"), (3, "p99_ns"), (4, "max_ns")] {
            let cell = latency_cell(stats[key].as_u64().unwrap(), count);
            assert_eq!(cols[col], cell, "{h} {key}:\n{screen}");
        }
    }
}

fn open_view(
    args: &[String],
    dir: &Path,
) -> (
    Box<dyn portable_pty::Child + Send + Sync>,
    Screen,
    Box<dyn Write + Send>,
) {
    let pty = native_pty_system()
        .openpty(PtySize {
            rows: 24,
            cols: 80,
            pixel_width: 0,
            pixel_height: 0,
        })
        .expect("a pseudo-terminal");
    let mut cmd = CommandBuilder::new(supervisor_bin());
    cmd.args(args);
    cmd.cwd(dir);
    cmd.env("TERM", "xterm");
    cmd.env(BIN_DIR_ENV, bin_dir());
    let child = pty
        .slave
        .spawn_command(cmd)
        .expect("starting supervisor run --top");
    drop(pty.slave);
    let parser = Arc::new(Mutex::new(vt100::Parser::new(24, 80, 0)));
    let mut reader = pty.master.try_clone_reader().unwrap();
    let feed = Arc::clone(&parser);
    std::thread::spawn(move || {
        let mut buf = [0u8; 4096];
        while let Ok(n) = reader.read(&mut buf) {
            if n == 0 {
                break;
            }
            feed.lock().unwrap().process(&buf[..n]);
        }
    });
    let writer = pty.master.take_writer().unwrap();
    // The master must outlive the child's use of the terminal.
    std::mem::forget(pty.master);
    (child, Screen { parser }, writer)
}

#[test]
fn the_view_in_a_terminal_shows_the_reports_figures_changes_the_delay_and_quits_on_q() {
    let _serial = serial();
    let dir = TempDir::new("top-view");
    let out = dir.join("report");
    let instance = unique_instance("topview");
    let mut args = run_args(&out, "realtime", "4", None, &instance);
    args.push("--top".into());
    let (mut child, screen, mut keys) = open_view(&args, dir.path());
    let first = screen.wait_for(": running, real time, stp");
    assert!(
        first.contains("plant_wakeup") && first.contains("headroom"),
        "{first}"
    );
    // `]`: 100 ms more camera delay, through inject's path.
    keys.write_all(b"]").unwrap();
    keys.flush().unwrap();
    screen.wait_for("accepted: delay 100 ms");
    let last = screen.wait_for("finished (report written)");
    let s = summary(&out);
    assert_screen_equals_the_report(&last, &s);
    let injections = s["injections"].as_array().expect("injections listed");
    assert_eq!(injections.len(), 1, "{injections:?}");
    assert_eq!(injections[0]["source"], "live");
    assert_eq!(injections[0]["delay_ms"], 100.0, "{injections:?}");
    assert_eq!(injections[0]["accepted"], true);
    // Every row fits the 80 columns (nothing wrapped into the next row).
    assert!(last.lines().count() <= 24);
    keys.write_all(b"q").unwrap();
    keys.flush().unwrap();
    let deadline = Instant::now() + PATIENCE;
    let status = loop {
        if let Some(status) = child.try_wait().unwrap() {
            break status;
        }
        assert!(Instant::now() < deadline, "the run did not exit after q");
        std::thread::sleep(Duration::from_millis(50));
    };
    assert_eq!(status.exit_code(), 0, "{}", screen.text());
    let log = std::fs::read_to_string(out.join("supervisor.log")).expect("supervisor.log");
    assert!(log.contains("supervisor: run started"), "{log}");
}
