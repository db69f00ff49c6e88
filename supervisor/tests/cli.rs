//! The `supervisor` command line alone, before it starts anything. (The
//! stack's cross-process suite is in `tests/`; having this test also makes
//! `cargo test --workspace` build `supervisor` and `bench-peer`, which that
//! suite starts.)

use std::process::Command;

fn supervisor(args: &[&str]) -> (Option<i32>, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_supervisor"))
        .args(args)
        .output()
        .expect("starting the supervisor");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn the_help_names_every_command() {
    let (code, stdout, _) = supervisor(&["--help"]);
    assert_eq!(code, Some(0));
    for command in ["simulate", "run", "sweep", "inject", "bench"] {
        assert!(
            stdout.lines().any(|l| l.trim_start().starts_with(command)),
            "{command} missing from\n{stdout}"
        );
    }
}

#[test]
fn canopen_in_lockstep_is_refused_with_exit_code_2_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("run");
    let (code, _, stderr) = supervisor(&[
        "run",
        "--mode",
        "lockstep",
        "--backend",
        "canopen",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.contains("plant.backend = \"canopen\" cannot run in lockstep mode"),
        "{stderr}"
    );
    assert!(!out.exists(), "nothing is written for a refused run");
}
