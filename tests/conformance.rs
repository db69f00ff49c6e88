//! The conformance suite (`tests/conformance/`, Python): python-canopen,
//! an independently written CANopen stack, as the master of the real
//! `drive-emu` binary, and as eight standard slave nodes that the project's
//! master configures through `supervisor run --backend canopen`.
//!
//! This test makes it part of `cargo test --workspace`: it creates the
//! suite's virtual environment when missing (`tests/conformance/setup-venv`
//! into `target/conformance-venv`, pinned by `requirements.txt`; it needs
//! Python 3.11+ and, the first time, network access for pip), runs
//! `python -m pytest tests/conformance -q` with the stack's binaries
//! passed in `$HAND_STACK_BIN_DIR`, and fails with pytest's output when
//! any Python test fails. Nothing is skipped: no Python or a failed install
//! fails the test, saying what to install.

use stack_tests::*;

use std::path::{Path, PathBuf};
use std::process::Command;

/// The repository's root.
fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("tests/ lies in the repository")
        .to_path_buf()
}

/// `target/`: the parent of the profile directory this test runs from.
fn target_dir() -> PathBuf {
    let exe = std::env::current_exe().expect("the test executable's path");
    // target/<profile>/deps/<test>-<hash> → target
    exe.ancestors()
        .nth(3)
        .expect("the test executable lies in target/<profile>/deps")
        .to_path_buf()
}

/// The Python 3 that builds the environment: `$HAND_STACK_PYTHON`, else
/// `python3` on the PATH.
fn python() -> String {
    std::env::var("HAND_STACK_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn output_of(what: &str, out: &std::process::Output) -> String {
    format!(
        "{what} exited with {}\n--- stdout ---\n{}\n--- stderr ---\n{}",
        out.status,
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    )
}

#[test]
fn python_canopen_conformance_suite_passes() {
    // Both binaries the suite starts, with the command that builds them.
    binary("drive-emu");
    binary("supervisor");
    let _serial = serial();
    let repo = repo();
    let venv = target_dir().join("conformance-venv");

    let setup = Command::new(python())
        .arg(repo.join("tests/conformance/setup-venv"))
        .arg(&venv)
        .output()
        .unwrap_or_else(|e| {
            panic!(
                "cannot run `{}` ({e}): the conformance suite needs Python 3.11 or newer with \
                 its venv module (Debian/Ubuntu: apt-get install python3 python3-venv), or \
                 set HAND_STACK_PYTHON to a Python 3 interpreter",
                python()
            )
        });
    assert!(
        setup.status.success(),
        "{}",
        output_of("tests/conformance/setup-venv", &setup)
    );

    let pytest = Command::new(venv.join("bin/python"))
        .args(["-m", "pytest", "tests/conformance", "-q"])
        .current_dir(&repo)
        .env(BIN_DIR_ENV, bin_dir())
        // Nothing written into the source tree.
        .env("PYTHONDONTWRITEBYTECODE", "1")
        .output()
        .expect("running pytest in the conformance environment");
    assert!(
        pytest.status.success(),
        "the python-canopen conformance suite failed:\n{}",
        output_of("python -m pytest tests/conformance -q", &pytest)
    );
    // A suite that collected nothing must not pass as green.
    let stdout = String::from_utf8_lossy(&pytest.stdout);
    assert!(
        stdout.contains(" passed") && !stdout.contains("no tests ran"),
        "{stdout}"
    );
}
