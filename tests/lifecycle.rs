//! What `supervisor run` refuses before starting anything, and two stacks
//! on one machine.

use stack_tests::*;

/// A refusal: exit code 2, the message on stderr, no run directory.
fn assert_refused(args: &[String], envs: &[(&str, &str)], out: &std::path::Path, needles: &[&str]) {
    let r = run_supervisor(&strs(args), envs);
    assert_eq!(r.code(), Some(2), "exit code; stderr:\n{}", r.stderr);
    for n in needles {
        assert!(r.stderr.contains(n), "stderr lacks {n:?}:\n{}", r.stderr);
    }
    assert!(
        !r.stderr.contains("started plant"),
        "something was started:\n{}",
        r.stderr
    );
    assert!(!out.exists(), "{} was left behind", out.display());
}

#[test]
fn bad_configuration_is_refused_with_exit_code_2() {
    let dir = TempDir::new("badcfg");
    let out = dir.join("report");
    let config = write_config(&dir, "stack.toml", "[plant]\nobject_width_mm = -3\n");
    let args = run_args(&out, "lockstep", "1", Some(&config), "fine");
    assert_refused(
        &args,
        &[],
        &out,
        &["plant.object_width_mm = -3", "accepted: 1 to 500 (mm)"],
    );

    let config = write_config(&dir, "typo.toml", "[plant]\nobject_widht_mm = 50\n");
    let args = run_args(&out, "lockstep", "1", Some(&config), "fine");
    assert_refused(&args, &[], &out, &["object_widht_mm"]);

    let args = run_args(&out, "lockstep", "0", None, "fine");
    assert_refused(&args, &[], &out, &["supervisor.duration_s"]);
}

#[test]
fn an_unusable_instance_name_is_refused_with_exit_code_2() {
    let dir = TempDir::new("badinst");
    let out = dir.join("report");
    for bad in ["a/b", "hand stack", "ünï"] {
        let args = run_args(&out, "lockstep", "1", None, bad);
        assert_refused(
            &args,
            &[],
            &out,
            &["supervisor.instance", "A-Z, a-z, 0-9, '-' and '_'"],
        );
    }
}

#[test]
fn a_missing_process_binary_is_refused_naming_the_build_command() {
    let dir = TempDir::new("nobin");
    let out = dir.join("report");
    let empty = dir.join("bin");
    std::fs::create_dir_all(&empty).unwrap();
    let args = run_args(&out, "lockstep", "1", None, &unique_instance("nobin"));
    let empty = empty.display().to_string();
    assert_refused(
        &args,
        &[(supervisor::run::BIN_DIR_ENV, &empty)],
        &out,
        &["plant", "is missing", "cargo build --release"],
    );
}

/// A service of the instance that carries another sample layout (what an
/// older build of the stack, still running, would leave): a clear message
/// naming the way out, not a crash, and nothing started.
#[test]
fn a_service_of_another_layout_gives_a_clear_message() {
    use iceoryx2::prelude::*;
    let dir = TempDir::new("layout");
    let out = dir.join("report");
    let instance = unique_instance("layout");
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let name: ServiceName = format!("{instance}/plant/state")
        .as_str()
        .try_into()
        .unwrap();
    let _old = node
        .service_builder(&name)
        .publish_subscribe::<u64>()
        .create()
        .unwrap();
    let r = run_supervisor(
        &strs(&run_args(&out, "lockstep", "1", None, &instance)),
        &[],
    );
    assert_eq!(r.code(), Some(1), "{}", r.stderr);
    for needle in ["is incompatible", "hand_bus::PlantState@v", "--instance"] {
        assert!(
            r.stderr.contains(needle),
            "stderr lacks {needle:?}:\n{}",
            r.stderr
        );
    }
    assert!(!r.stderr.contains("started plant"), "{}", r.stderr);
}

/// Two stacks at once, different instances, different experiments: each
/// report holds exactly its own run (bit for bit its own `simulate`).
#[test]
fn two_instances_run_at_once_without_seeing_each_other() {
    let dir = TempDir::new("two");
    let configs = [
        ("a", "[controller.trajectory]\nkind = \"staircase\"\nlevels_deg = [0, 3]\nfirst_step_s = 0.5\n"),
        ("b", "[controller]\nkind = \"integral\"\n[controller.trajectory]\nkind = \"ramp\"\nstart_s = 0.2\nrate_deg_per_s = 4\n"),
    ];
    let mut runs = Vec::new();
    for (tag, text) in configs {
        let config = write_config(&dir, &format!("{tag}.toml"), text);
        let out = dir.join(&format!("run-{tag}"));
        let args = run_args(&out, "lockstep", "2", Some(&config), &unique_instance(tag));
        runs.push((spawn_supervisor_piped(&strs(&args), &[]), config, out));
    }
    for (sup, config, out) in &mut runs {
        assert_eq!(sup.wait().code(), Some(0));
        let sim_out = out.with_extension("sim");
        let sim = run_supervisor(
            &[
                "simulate",
                "--out",
                &sim_out.display().to_string(),
                "--duration",
                "2",
                "--config",
                &config.display().to_string(),
            ],
            &[],
        );
        assert_eq!(sim.code(), Some(0));
        let a = std::fs::read(out.join("timeseries.csv")).unwrap();
        let b = std::fs::read(sim_out.join("timeseries.csv")).unwrap();
        assert!(a == b, "{} is not its own simulation", out.display());
        let s = summary(out);
        assert_eq!(s["run"]["rows_written"], 2000);
        for p in ["plant", "vision", "controller"] {
            assert_eq!(
                s["processes"][p]["telemetry_records"], 2000,
                "{p}: foreign records?"
            );
        }
    }
    // And the two runs differ (they would not if one saw the other's samples).
    let a = std::fs::read(runs[0].2.join("timeseries.csv")).unwrap();
    let b = std::fs::read(runs[1].2.join("timeseries.csv")).unwrap();
    assert_ne!(a, b);
}

/// A supervisor killed without a chance to stop its children: they notice
/// the end of their stdin and stop by themselves.
#[test]
fn children_stop_by_themselves_when_the_supervisor_is_killed() {
    let dir = TempDir::new("orphan");
    let out = dir.join("report");
    let instance = unique_instance("orphan");
    let mut sup = spawn_supervisor_piped(
        &strs(&run_args(&out, "lockstep", "600", None, &instance)),
        &[],
    );
    let pids = parse_pids(&sup.line_containing("pids plant"));
    sup.line_containing("run started");
    std::thread::sleep(std::time::Duration::from_millis(300));
    // SAFETY: our own child.
    assert_eq!(unsafe { libc::kill(sup.pid(), libc::SIGKILL) }, 0);
    sup.wait();
    let deadline = std::time::Instant::now() + PATIENCE;
    for pid in pids {
        while process_alive(pid) {
            assert!(
                std::time::Instant::now() < deadline,
                "child {pid} outlived its supervisor"
            );
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
    }
}

/// A second stack on a running instance is refused before it touches
/// anything, naming the running stack's pid; a second plant started by hand
/// too. The first runs on undisturbed: it completes, grasp kept, every row.
#[test]
fn a_second_stack_on_a_running_instance_is_refused_and_the_first_goes_on() {
    let dir = TempDir::new("second");
    let instance = unique_instance("second");
    let first_out = dir.join("first");
    let mut first = spawn_supervisor_piped(
        &strs(&run_args(&first_out, "realtime", "3", None, &instance)),
        &[],
    );
    let [plant, _, _] = parse_pids(&first.line_containing("pids plant"));
    first.line_containing("run started");

    // The second stack, into the first one's directory even: refused, and
    // nothing of the first is touched.
    let second = run_supervisor(
        &strs(&run_args(&first_out, "realtime", "3", None, &instance)),
        &[],
    );
    assert_eq!(second.code(), Some(2), "{}", second.stderr);
    let expected = format!("its supervisor is process {}", first.pid());
    assert!(second.stderr.contains(&expected), "{}", second.stderr);
    assert!(
        !second.stderr.contains("started plant"),
        "{}",
        second.stderr
    );

    // A second plant on its own: refused too, naming the running plant.
    let config = write_config(&dir, "stack.toml", "");
    let out = std::process::Command::new(binary("plant"))
        .arg("--config")
        .arg(&config)
        .args(["--instance", &instance, "--mode", "realtime"])
        .output()
        .expect("starting a plant");
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(2), "{stderr}");
    assert!(
        stderr.contains(&format!("its plant is process {plant}")),
        "{stderr}"
    );

    assert_eq!(
        first.wait().code(),
        Some(0),
        "the first stack was disturbed"
    );
    let s = summary(&first_out);
    assert_eq!(s["grasp_lost"], false);
    assert_eq!(s["run"]["rows_missing"], 0);
    assert!(s["restarts"].as_array().unwrap().is_empty());
}
