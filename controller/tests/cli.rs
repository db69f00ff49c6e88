//! The `controller` binary alone: what it does before it has any peer. (The
//! stack's cross-process suite is in `tests/`; having this test also makes
//! `cargo test --workspace` build the binary that suite starts.)

use std::process::Command;

fn controller(args: &[&str]) -> (Option<i32>, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_controller"))
        .args(args)
        .output()
        .expect("starting the binary");
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_missing_configuration_file_is_refused_with_exit_code_2() {
    let (code, stderr) = controller(&["--config", "/nonexistent/stack.toml", "--mode", "lockstep"]);
    assert_eq!(code, Some(2), "{stderr}");
    assert!(
        stderr.starts_with("controller: cannot read configuration file /nonexistent/stack.toml"),
        "{stderr}"
    );
}

#[test]
fn the_canopen_backend_is_refused_in_lockstep_before_anything_starts() {
    let dir = tempfile::tempdir().unwrap();
    let config = dir.path().join("stack.toml");
    std::fs::write(&config, "").unwrap();
    let config = config.to_str().unwrap();
    let (code, stderr) = controller(&[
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
