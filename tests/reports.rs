//! Nothing lost: a report directory used twice, a planted symlink, a
//! supervisor killed mid-run, a full file system, a configuration that is
//! not a file.

use stack_tests::*;

/// The sample period of the default configuration, s.
const PERIOD_S: f64 = 0.001;

/// The rows are whole and consecutive from t = 0: the file a killed or
/// stopped supervisor leaves is a CSV any reader takes.
fn assert_whole_consecutive_rows(rows: &[Vec<f64>]) {
    let width = supervisor::report::TIMESERIES_HEADER.split(',').count();
    for (k, r) in rows.iter().enumerate() {
        assert_eq!(r.len(), width, "row {k} is cut: {r:?}");
        assert!(
            (r[0] - k as f64 * PERIOD_S).abs() < 1e-9,
            "row {k} at t = {}",
            r[0]
        );
    }
}

/// A second run into the same directory replaces the first one's report
/// (a lockstep run of 0.2 s after one of 0.5 s: 200 rows, not 500, and no
/// wake-up histogram of a real-time run left over); the user's own file
/// in it stays, and a symlink planted as `summary.json` is replaced, not
/// followed.
#[test]
fn a_reused_report_directory_holds_only_the_new_report() {
    let _serial = serial();
    let dir = TempDir::new("reuse");
    let out = dir.join("report");
    let instance = unique_instance("reuse");
    let first = run_supervisor(
        &strs(&run_args(&out, "realtime", "0.5", None, &instance)),
        &[],
    );
    assert_eq!(first.code(), Some(0), "{}", first.stderr);
    assert!(out.join("histograms/plant_wakeup.hgrm").exists());
    std::fs::write(out.join("notes.txt"), "mine").unwrap();
    let victim = dir.join("victim.json");
    std::fs::write(&victim, "precious").unwrap();
    std::fs::remove_file(out.join("summary.json")).unwrap();
    std::os::unix::fs::symlink(&victim, out.join("summary.json")).unwrap();

    let second = run_supervisor(
        &strs(&run_args(&out, "lockstep", "0.2", None, &instance)),
        &[],
    );
    assert_eq!(second.code(), Some(0), "{}", second.stderr);
    let rows = timeseries(&out);
    assert_eq!(rows.len(), 200);
    assert_whole_consecutive_rows(&rows);
    assert_eq!(summary(&out)["run"]["mode"], "lockstep");
    assert!(
        !out.join("histograms/plant_wakeup.hgrm").exists(),
        "a stale histogram was left"
    );
    assert_eq!(
        std::fs::read_to_string(out.join("notes.txt")).unwrap(),
        "mine"
    );
    assert_eq!(std::fs::read_to_string(&victim).unwrap(), "precious");
}

/// `--out` naming a file is refused (exit 2) before anything starts, and
/// the file is untouched.
#[test]
fn an_out_that_is_a_file_is_refused_and_kept() {
    let dir = TempDir::new("outfile");
    let out = dir.join("not-a-dir");
    std::fs::write(&out, "keep me").unwrap();
    let r = run_supervisor(
        &strs(&run_args(&out, "lockstep", "0.2", None, "outfile")),
        &[],
    );
    assert_eq!(r.code(), Some(2), "{}", r.stderr);
    assert!(r.stderr.contains("is not a directory"), "{}", r.stderr);
    assert!(!r.stderr.contains("started plant"), "{}", r.stderr);
    assert_eq!(std::fs::read_to_string(&out).unwrap(), "keep me");
    let s = run_supervisor(
        &[
            "simulate",
            "--out",
            out.to_str().unwrap(),
            "--duration",
            "0.1",
        ],
        &[],
    );
    assert_eq!(s.code(), Some(2), "{}", s.stderr);
    assert!(s.stderr.contains("is not a directory"), "{}", s.stderr);
}

/// A supervisor killed with SIGKILL mid-run leaves a timeseries of whole
/// rows, every one up to the last flushed batch.
#[test]
fn a_killed_supervisor_leaves_whole_rows() {
    let _serial = serial();
    let dir = TempDir::new("killed");
    let out = dir.join("report");
    let instance = unique_instance("killed");
    let mut sup = spawn_supervisor_piped(
        &strs(&run_args(&out, "lockstep", "600", None, &instance)),
        &[],
    );
    sup.line_containing("run started");
    let csv = out.join("timeseries.csv");
    let deadline = std::time::Instant::now() + PATIENCE;
    // Until rows reach the file (a loaded machine may take a while).
    while std::fs::metadata(&csv).map_or(0, |m| m.len()) < 20_000 {
        assert!(
            std::time::Instant::now() < deadline,
            "no rows reached the file"
        );
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    // SAFETY: our own child.
    assert_eq!(unsafe { libc::kill(sup.pid(), libc::SIGKILL) }, 0);
    sup.wait();
    let rows = timeseries(&out);
    assert!(rows.len() >= 50, "{} rows", rows.len());
    assert_whole_consecutive_rows(&rows);
}

/// A file system that fills up mid-run (here: the supervisor's file-size
/// limit lowered while it records, which fails its writes with EFBIG as a
/// full disk fails them with ENOSPC): the run stops with one message that
/// says what to do, exit code 1; the children are stopped; the rows that
/// made it are whole; `summary.json` says where and why the timeseries
/// ends.
#[test]
fn a_full_file_system_stops_the_run_with_one_message() {
    let _serial = serial();
    let dir = TempDir::new("full");
    let out = dir.join("report");
    let instance = unique_instance("full");
    let mut cmd = std::process::Command::new(supervisor_bin());
    cmd.args(strs(&run_args(&out, "lockstep", "600", None, &instance)))
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped());
    let mut child = cmd.spawn().expect("starting the supervisor");
    let pid = child.id() as i32;
    let stdout = std::io::BufReader::new(child.stdout.take().unwrap());
    let mut pids = None;
    for line in std::io::BufRead::lines(stdout).map_while(Result::ok) {
        if line.contains("pids plant") {
            pids = Some(parse_pids(&line));
        }
        if line.contains("run started") {
            break;
        }
    }
    let pids = pids.expect("the supervisor printed its children's pids");
    let csv = out.join("timeseries.csv");
    while std::fs::metadata(&csv).map_or(0, |m| m.len()) < 10_000 {
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let limit = std::fs::metadata(&csv).unwrap().len() + 40_000;
    let lim = libc::rlimit {
        rlim_cur: limit,
        rlim_max: libc::RLIM_INFINITY,
    };
    // SAFETY: lowering the soft file-size limit of our own child.
    let set = unsafe { libc::prlimit(pid, libc::RLIMIT_FSIZE, &lim, std::ptr::null_mut()) };
    assert_eq!(set, 0, "prlimit: {}", std::io::Error::last_os_error());
    let output = child
        .wait_with_output()
        .expect("waiting for the supervisor");
    let stderr = String::from_utf8_lossy(&output.stderr);
    eprintln!("{stderr}");
    assert_eq!(output.status.code(), Some(1), "{stderr}");
    assert_eq!(
        stderr.matches("writing timeseries.csv failed").count(),
        1,
        "{stderr}"
    );
    assert!(
        stderr.contains("free space on that file system"),
        "{stderr}"
    );
    for p in pids {
        assert!(!process_alive(p), "child {p} outlived the run");
    }
    let rows = timeseries(&out);
    assert!(rows.len() >= 50, "{} rows", rows.len());
    assert_whole_consecutive_rows(&rows);
    let s = summary(&out);
    let why = s["run"]["timeseries_write_failure"]
        .as_str()
        .expect("the failure in the summary");
    assert!(why.contains("File too large"), "{why}");
}

/// `--config` naming a device or a FIFO is refused at once (exit 2), not
/// read forever or waited on.
#[test]
fn a_config_that_is_not_a_file_is_refused() {
    let dir = TempDir::new("cfgdev");
    let fifo = dir.join("config.fifo");
    assert!(std::process::Command::new("mkfifo")
        .arg(&fifo)
        .status()
        .unwrap()
        .success());
    let out = dir.join("report");
    for config in [std::path::Path::new("/dev/zero"), fifo.as_path()] {
        let r = run_supervisor(
            &strs(&run_args(&out, "lockstep", "0.2", Some(config), "cfgdev")),
            &[],
        );
        assert_eq!(r.code(), Some(2), "{}", r.stderr);
        assert!(r.stderr.contains("not a regular file"), "{}", r.stderr);
        assert!(!out.exists());
    }
}
