//! The support library of the cross-process suite: every helper the
//! tests share, written once.
//!
//! - The stack's binaries are found beside the test executables
//!   (`target/<profile>/`, one level above `deps/`) or in
//!   `$HAND_STACK_BIN_DIR` ([`binary`]). `cargo test --workspace` builds
//!   them: every process package has tests of its own binary, and cargo
//!   builds a package's binaries for its tests before any test runs.
//! - Every test uses its own instance name ([`unique_instance`]), so that
//!   tests running in parallel, and other people's stacks on this machine,
//!   never see each other.
//! - Every process a test starts is held by a [`Reaped`] guard: dropped
//!   (also when the test panics) it sends SIGTERM, waits, then SIGKILLs and
//!   reaps. The supervisor stops its own children on SIGTERM; a child whose
//!   supervisor was killed stops when its stdin closes.
//! - Waits have generous timeouts that only fire when something is broken;
//!   no test asserts a duration.

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{mpsc, Mutex, MutexGuard};
use std::time::{Duration, Instant};

/// Far beyond any healthy run of these tests; only reached when broken.
pub const PATIENCE: Duration = Duration::from_secs(120);

/// Environment variable naming the directory of the stack's binaries
/// (the supervisor honours the same one).
pub const BIN_DIR_ENV: &str = supervisor::run::BIN_DIR_ENV;

/// The directory of the stack's binaries: `$HAND_STACK_BIN_DIR`, or the
/// cargo target directory of this test executable (`target/<profile>/`).
pub fn bin_dir() -> PathBuf {
    if let Some(dir) = std::env::var_os(BIN_DIR_ENV) {
        return PathBuf::from(dir);
    }
    let exe = std::env::current_exe().expect("the test executable's path");
    // target/<profile>/deps/<test>-<hash> → target/<profile>
    exe.parent()
        .and_then(Path::parent)
        .expect("the test executable lies in target/<profile>/deps")
        .to_path_buf()
}

/// The stack's binary `name` (`supervisor`, `plant`, `drive-emu`, ...),
/// which must exist: a missing one fails the test with the command that
/// builds it.
pub fn binary(name: &str) -> PathBuf {
    let path = bin_dir().join(name);
    assert!(
        path.is_file(),
        "{} is missing: build the stack's binaries with `cargo build --workspace --bins` \
         (`cargo test --workspace` builds them too), or point {BIN_DIR_ENV} at them",
        path.display()
    );
    path
}

/// The supervisor's binary.
pub fn supervisor_bin() -> PathBuf {
    binary("supervisor")
}

/// One test of a file at a time, for the tests that start real-time
/// stacks: two at once on a small machine would only measure, or starve,
/// each other. (Cargo runs the test files one after the other.)
pub fn serial() -> MutexGuard<'static, ()> {
    static LOCK: Mutex<()> = Mutex::new(());
    LOCK.lock().unwrap_or_else(|e| e.into_inner())
}

/// An instance name no other test (or test run) uses.
pub fn unique_instance(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}-{tag}-{}",
        std::process::id(),
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// A fresh directory under the system's temp dir (`tempfile`), removed on
/// drop unless the test failed: then it is kept for inspection and its
/// path printed.
pub struct TempDir {
    /// The directory.
    pub path: PathBuf,
    dir: Option<tempfile::TempDir>,
}

impl TempDir {
    /// A directory whose name says which test made it.
    pub fn new(tag: &str) -> Self {
        let dir = tempfile::Builder::new()
            .prefix(&format!("hand-{tag}-"))
            .tempdir()
            .expect("creating a temp dir");
        Self {
            path: dir.path().to_path_buf(),
            dir: Some(dir),
        }
    }

    /// `path/p`.
    pub fn join(&self, p: &str) -> PathBuf {
        self.path.join(p)
    }

    /// The directory.
    pub fn path(&self) -> &Path {
        &self.path
    }
}

impl Drop for TempDir {
    fn drop(&mut self) {
        if std::thread::panicking() {
            if let Some(dir) = self.dir.take() {
                eprintln!("kept {} for inspection", dir.keep().display());
            }
        }
    }
}

/// A started process that is always reaped.
pub struct Reaped {
    pub child: Option<Child>,
    pub stdout_lines: Option<mpsc::Receiver<String>>,
}

impl Reaped {
    pub fn pid(&self) -> i32 {
        self.child.as_ref().expect("running").id() as i32
    }

    /// Waits for the exit (panics after [`PATIENCE`]).
    pub fn wait(&mut self) -> ExitStatus {
        let child = self.child.as_mut().expect("not yet waited for");
        let deadline = Instant::now() + PATIENCE;
        loop {
            if let Some(status) = child.try_wait().expect("try_wait") {
                self.child = None;
                return status;
            }
            assert!(
                Instant::now() < deadline,
                "the process did not exit within {PATIENCE:?}"
            );
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    /// The next stdout line that contains `needle` (stdout must have been
    /// captured with [`spawn_supervisor_piped`]).
    pub fn line_containing(&mut self, needle: &str) -> String {
        let rx = self.stdout_lines.as_ref().expect("stdout captured");
        let deadline = Instant::now() + PATIENCE;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match rx.recv_timeout(left) {
                Ok(line) if line.contains(needle) => return line,
                Ok(_) => continue,
                Err(e) => panic!("no stdout line with {needle:?}: {e}"),
            }
        }
    }
}

impl Drop for Reaped {
    fn drop(&mut self) {
        let Some(mut child) = self.child.take() else {
            return;
        };
        if child.try_wait().ok().flatten().is_some() {
            return;
        }
        // SAFETY: kill with the pid of our own unreaped child.
        unsafe {
            libc::kill(child.id() as libc::pid_t, libc::SIGTERM);
        }
        let deadline = Instant::now() + Duration::from_secs(10);
        while Instant::now() < deadline {
            if child.try_wait().ok().flatten().is_some() {
                return;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = child.kill();
        let _ = child.wait();
    }
}

/// Starts `supervisor ARGS` with stdout captured line by line (stderr
/// inherited, so a failing test shows what the stack said).
pub fn spawn_supervisor_piped(args: &[&str], envs: &[(&str, &str)]) -> Reaped {
    let mut cmd = Command::new(supervisor_bin());
    cmd.args(args)
        .stdout(Stdio::piped())
        .stderr(Stdio::inherit());
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("starting the supervisor");
    let stdout = child.stdout.take().expect("piped");
    let (tx, rx) = mpsc::channel();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            println!("supervisor stdout: {line}");
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    Reaped {
        child: Some(child),
        stdout_lines: Some(rx),
    }
}

/// What a finished supervisor said.
pub struct Finished {
    pub status: ExitStatus,
    pub stderr: String,
}

impl Finished {
    pub fn code(&self) -> Option<i32> {
        self.status.code()
    }
}

/// Runs `supervisor ARGS` to completion, capturing stderr (and echoing
/// it, so a failing test shows it).
pub fn run_supervisor(args: &[&str], envs: &[(&str, &str)]) -> Finished {
    let mut cmd = Command::new(supervisor_bin());
    cmd.args(args)
        .stdout(Stdio::inherit())
        .stderr(Stdio::piped());
    for (k, v) in envs {
        cmd.env(k, v);
    }
    let mut child = cmd.spawn().expect("starting the supervisor");
    let stderr = child.stderr.take().expect("piped");
    let reader = std::thread::spawn(move || {
        let mut all = String::new();
        for line in BufReader::new(stderr).lines().map_while(Result::ok) {
            eprintln!("{line}");
            all.push_str(&line);
            all.push('\n');
        }
        all
    });
    let mut guard = Reaped {
        child: Some(child),
        stdout_lines: None,
    };
    let status = guard.wait();
    let stderr = reader.join().expect("stderr reader");
    Finished { status, stderr }
}

/// `supervisor run` of `duration` s in `mode` into `out`.
pub fn run_args<'a>(
    out: &'a Path,
    mode: &'a str,
    duration: &'a str,
    config: Option<&'a Path>,
    instance: &'a str,
) -> Vec<String> {
    let mut a = vec![
        "run".to_string(),
        "--out".into(),
        out.display().to_string(),
        "--mode".into(),
        mode.into(),
        "--duration".into(),
        duration.into(),
        "--instance".into(),
        instance.into(),
    ];
    if let Some(c) = config {
        a.push("--config".into());
        a.push(c.display().to_string());
    }
    a
}

pub fn strs(v: &[String]) -> Vec<&str> {
    v.iter().map(String::as_str).collect()
}

pub fn summary(dir: &Path) -> serde_json::Value {
    let path = dir.join("summary.json");
    let text = std::fs::read_to_string(&path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{} does not parse: {e}", path.display()))
}

/// The watchdog accounting of a real-time run in `dir` (its report `s`):
/// every trip the plant counted is an episode on the hold that outlasted
/// the watchdog, and the report lists each one. Whether a run on a shared
/// machine trips at all is timing, which the fault campaign measures; this
/// is what must hold whatever the timing was. Returns the trips.
pub fn assert_trips_are_the_long_hold_episodes(dir: &Path, s: &serde_json::Value) -> u64 {
    let cfg = hand_stack::config::StackConfig::load(Some(&dir.join("config.toml")))
        .expect("config.toml loads");
    let watchdog_samples = cfg.watchdog_ns() / cfg.control_period_ns();
    let hold = &s["hold"];
    let episodes = hold["episodes"].as_array().expect("hold.episodes");
    assert_eq!(
        hold["episodes_total"].as_u64(),
        Some(episodes.len() as u64),
        "every episode listed: {hold}"
    );
    let long = episodes
        .iter()
        .filter(|e| e["samples"].as_u64().expect("episode samples") > watchdog_samples)
        .count() as u64;
    let trips = hold["watchdog_trips"]
        .as_u64()
        .expect("hold.watchdog_trips");
    assert_eq!(
        trips, long,
        "trips against episodes over {watchdog_samples} samples: {hold}"
    );
    let during_run = s["watchdog"]["trips_during_run"]
        .as_u64()
        .expect("trips_during_run");
    assert!(during_run <= trips, "{}", s["watchdog"]);
    trips
}

/// The index of the timeseries column `name`.
pub fn column(name: &str) -> usize {
    supervisor::report::TIMESERIES_HEADER
        .split(',')
        .position(|c| c == name)
        .unwrap_or_else(|| panic!("no timeseries column {name}"))
}

/// The `Total count` of an `.hgrm` file's footer (HdrHistogram's
/// percentile format), after checking its header.
pub fn hgrm_total_count(path: &Path) -> u64 {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    assert!(
        text.starts_with("       Value     Percentile TotalCount 1/(1-Percentile)"),
        "{} does not start with the hgrm header",
        path.display()
    );
    let footer = text
        .lines()
        .find(|l| l.contains("Total count"))
        .unwrap_or_else(|| panic!("{} has no Total count line", path.display()));
    footer
        .rsplit('=')
        .next()
        .and_then(|n| n.trim().trim_end_matches(']').trim().parse().ok())
        .unwrap_or_else(|| panic!("unreadable footer {footer:?}"))
}

/// The timeseries as rows of numbers, read with the `csv` crate (header
/// checked against the lib's).
pub fn timeseries(dir: &Path) -> Vec<Vec<f64>> {
    let path = dir.join("timeseries.csv");
    let mut table =
        csv::Reader::from_path(&path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    let header: Vec<&str> = supervisor::report::TIMESERIES_HEADER.split(',').collect();
    assert_eq!(table.headers().expect("a header"), header, "header");
    table
        .deserialize()
        .map(|row| row.unwrap_or_else(|e| panic!("{}: {e}", path.display())))
        .collect()
}

/// Whether a process exists (and is not a zombie).
pub fn process_alive(pid: i32) -> bool {
    match std::fs::read_to_string(format!("/proc/{pid}/stat")) {
        Err(_) => false,
        Ok(stat) => {
            // The state is the field after the parenthesised command name.
            let state = stat
                .rsplit(')')
                .next()
                .and_then(|r| r.split_whitespace().next());
            !matches!(state, Some("Z") | Some("X"))
        }
    }
}

/// The pids the supervisor printed on its stdout line
/// `... pids plant P vision V controller C`.
pub fn parse_pids(line: &str) -> [i32; 3] {
    let word = |name: &str| -> i32 {
        let mut it = line.split_whitespace();
        while let Some(w) = it.next() {
            if w == name {
                if let Some(n) = it.next().and_then(|n| n.parse().ok()) {
                    return n;
                }
            }
        }
        panic!("no pid of {name} in {line:?}")
    };
    [word("plant"), word("vision"), word("controller")]
}

pub fn write_config(dir: &TempDir, name: &str, text: &str) -> PathBuf {
    let p = dir.join(name);
    std::fs::write(&p, text).expect("writing a config");
    p
}

/// What every child binary of the stack (`plant`, `vision-sim`,
/// `controller`) does on its own before it has any peer: a missing
/// configuration file is refused with exit code 2 and a message that names
/// it; the `canopen` backend is refused in lockstep, before anything
/// starts. `binary` is the child's executable, `name` its message prefix.
pub fn assert_child_refuses_bad_starts(binary: &Path, name: &str) {
    let run = |args: &[&str]| {
        let out = Command::new(binary)
            .args(args)
            .args(["--instance", &unique_instance("cli")])
            .output()
            .expect("starting the binary");
        (
            out.status.code(),
            String::from_utf8_lossy(&out.stderr).into_owned(),
        )
    };
    let (code, stderr) = run(&["--config", "/nonexistent/stack.toml", "--mode", "lockstep"]);
    assert_eq!(code, Some(2), "{stderr}");
    let expected = format!("{name}: cannot read configuration file /nonexistent/stack.toml");
    assert!(stderr.starts_with(&expected), "{stderr}");

    let dir = TempDir::new(&format!("{name}-cli"));
    let config = write_config(&dir, "stack.toml", "");
    let config = config.to_str().expect("a UTF-8 temp path");
    let (code, stderr) = run(&[
        "--config",
        config,
        "--mode",
        "lockstep",
        "--backend",
        "canopen",
    ]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("plant.backend = \"canopen\" cannot run in lockstep mode"),
        "{stderr}"
    );
}

/// `supervisor run --mode lockstep` and `supervisor simulate` of the same
/// configuration: the directory that holds both reports, and each report.
pub struct Twin {
    /// Holds `stack.toml`, `run/` and `sim/`.
    pub dir: TempDir,
    /// The lockstep run's report.
    pub run: PathBuf,
    /// The simulation's report.
    pub sim: PathBuf,
    /// What the lockstep supervisor said.
    pub run_finished: Finished,
    /// What `simulate` said.
    pub sim_finished: Finished,
}

/// `supervisor run --mode lockstep` of `duration` s into `dir/run`, with
/// `config` (`dir/stack.toml`, if any) and `extra` arguments.
pub fn lockstep_into(
    dir: &TempDir,
    tag: &str,
    config: Option<&Path>,
    duration: &str,
    extra: &[&str],
) -> (PathBuf, Finished) {
    let out = dir.join("run");
    let mut args = run_args(&out, "lockstep", duration, config, &unique_instance(tag));
    args.extend(extra.iter().map(|a| a.to_string()));
    let finished = run_supervisor(&strs(&args), &[]);
    (out, finished)
}

/// `supervisor simulate` of `duration` s into `dir/name`, with `config`
/// and `extra` arguments.
pub fn simulate_into(
    dir: &TempDir,
    name: &str,
    config: Option<&Path>,
    duration: &str,
    extra: &[&str],
) -> (PathBuf, Finished) {
    let out = dir.join(name);
    let mut args = vec![
        "simulate".to_string(),
        "--out".into(),
        out.display().to_string(),
        "--duration".into(),
        duration.into(),
    ];
    if let Some(c) = config {
        args.push("--config".into());
        args.push(c.display().to_string());
    }
    args.extend(extra.iter().map(|a| a.to_string()));
    let finished = run_supervisor(&strs(&args), &[]);
    (out, finished)
}

/// Runs `supervisor run --mode lockstep` and `supervisor simulate` of
/// `duration` s with `config` (none: the defaults), with `extra` arguments
/// for both (e.g. `--controller integral`). Either may fail: the caller
/// checks the exit codes it expects ([`Twin::run_finished`]).
pub fn lockstep_and_simulate(
    tag: &str,
    config: Option<&str>,
    duration: &str,
    extra: &[&str],
) -> Twin {
    let dir = TempDir::new(tag);
    let config_path = config.map(|text| write_config(&dir, "stack.toml", text));
    let (run, run_finished) = lockstep_into(&dir, tag, config_path.as_deref(), duration, extra);
    let (sim, sim_finished) = simulate_into(&dir, "sim", config_path.as_deref(), duration, extra);
    Twin {
        dir,
        run,
        sim,
        run_finished,
        sim_finished,
    }
}

impl Twin {
    /// Both exited 0.
    pub fn assert_both_succeeded(&self) {
        assert_eq!(
            self.run_finished.code(),
            Some(0),
            "supervisor run failed:\n{}",
            self.run_finished.stderr
        );
        assert_eq!(
            self.sim_finished.code(),
            Some(0),
            "supervisor simulate failed:\n{}",
            self.sim_finished.stderr
        );
    }

    /// `supervisor simulate` of the same run without the configuration (the
    /// defaults: the undisturbed run), into `dir/plain`, which must succeed.
    pub fn undisturbed(&self, duration: &str, extra: &[&str]) -> PathBuf {
        let (out, sim) = simulate_into(&self.dir, "plain", None, duration, extra);
        assert_eq!(sim.code(), Some(0), "simulate failed:\n{}", sim.stderr);
        out
    }

    /// The two `timeseries.csv` are the same bytes, with `rows` rows.
    pub fn assert_identical(&self, rows: usize) {
        assert_identical_timeseries(&self.run, &self.sim, rows);
    }
}

/// `a/timeseries.csv` and `b/timeseries.csv` are the same bytes, with
/// `rows` rows (the first differing line is shown).
pub fn assert_identical_timeseries(a: &Path, b: &Path, rows: usize) {
    let x = std::fs::read_to_string(a.join("timeseries.csv")).expect("the first timeseries");
    let y = std::fs::read_to_string(b.join("timeseries.csv")).expect("the second timeseries");
    assert_eq!(
        x.lines().count(),
        rows + 1,
        "rows + header in {}",
        a.display()
    );
    for (i, (p, q)) in x.lines().zip(y.lines()).enumerate() {
        assert_eq!(p, q, "line {i} differs");
    }
    assert!(x == y, "timeseries.csv differ byte for byte");
}

/// The repository's root.
pub fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lies in the repository")
        .to_path_buf()
}

/// The Python 3 that builds the test environments: `$HAND_STACK_PYTHON`,
/// else `python3` on the PATH.
pub fn python3() -> String {
    std::env::var("HAND_STACK_PYTHON").unwrap_or_else(|_| "python3".into())
}

/// What a finished command printed, for a failure message.
pub fn output_of(what: &str, out: &std::process::Output) -> String {
    format!(
        "{what} exited with {}\n--- stdout ---\n{}\n--- stderr ---\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

/// The Python interpreter of the test environment `target/NAME` with the
/// pinned packages of `requirements` (relative to the repository), built
/// by `tests/setup-venv` when missing (once: it is idempotent and locked).
/// It needs Python 3.11+ and, the first time, pip's network access; a
/// failure fails the test saying what to install, nothing is skipped.
pub fn python_venv(name: &str, requirements: &str) -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    // target/<profile>/deps/<test>-<hash> → target
    let venv = exe
        .ancestors()
        .nth(3)
        .expect("the test executable lies in target/<profile>/deps")
        .join(name);
    let setup = Command::new(python3())
        .arg(repo_root().join("tests/setup-venv"))
        .arg(&venv)
        .arg(repo_root().join(requirements))
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run `{}` ({e}): the Python tests need Python 3.11 or newer with its \
                 venv module (Debian/Ubuntu: apt-get install python3 python3-venv), or set \
                 HAND_STACK_PYTHON to a Python 3 interpreter",
                python3()
            )
        });
    assert!(
        setup.status.success(),
        "{}",
        output_of("tests/setup-venv", &setup)
    );
    venv.join("bin/python")
}
