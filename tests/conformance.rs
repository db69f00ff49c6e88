//! The conformance suite (`tests/conformance/`, Python): python-canopen,
//! an independently written CANopen stack, as the master of the real
//! `drive-emu` binary, and as eight standard slave nodes that the project's
//! master configures through `supervisor run --backend canopen`.
//!
//! This test makes it part of `cargo test --workspace`: it creates the
//! suite's virtual environment when missing (`tests/setup-venv` into
//! `target/conformance-venv`, pinned by `requirements.txt`; it needs
//! Python 3.11+ and, the first time, network access for pip), runs
//! `python -m pytest tests/conformance -q` with the stack's binaries
//! passed in `$HAND_STACK_BIN_DIR`, and fails with pytest's output when
//! any Python test fails. Nothing is skipped: no Python or a failed install
//! fails the test, saying what to install.

use stack_tests::*;

use std::process::Command;

#[test]
fn python_canopen_conformance_suite_passes() {
    // Both binaries the suite starts, with the command that builds them.
    binary("drive-emu");
    binary("supervisor");
    let _serial = serial();
    let python = python_venv("conformance-venv", "tests/conformance/requirements.txt");

    let pytest = Command::new(python)
        .args(["-m", "pytest", "tests/conformance", "-q"])
        .current_dir(repo_root())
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
