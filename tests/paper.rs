//! The paper's claims, checked on the in-process closed loop (the same
//! parts the multi-process stack runs), and the `simulate` command line.

use hand_model::{initial_grasp, integral_static_gain, stp_static_gain, GraspSetpoints};
use hand_stack::closed_loop::StartPoint;
use hand_stack::config::{ControllerKind, StackConfig};
use stack_tests::*;
use std::process::Command;
use supervisor::simulate::simulate;

fn config(kind: ControllerKind, duration_s: f64) -> StackConfig {
    let mut cfg = StackConfig::default();
    cfg.controller.kind = kind;
    cfg.supervisor.duration_s = duration_s;
    cfg.validate().expect("a valid configuration");
    cfg
}

/// Fig. 3: θ_o follows every step of the staircase to a vanishing error,
/// while the joint errors never return to zero and the grasp holds.
#[test]
fn stp_reproduces_fig3() {
    let dir = TempDir::new("t");
    let report = simulate(&config(ControllerKind::Stp, 21.0), dir.path()).unwrap();
    let s = &report.summary;
    assert!(report.stopped.is_none(), "{:?}", report.stopped);
    assert_eq!(s.samples, 21_000);
    let steps = &s.max_abs_error_last_second_of_each_step_deg;
    assert_eq!(steps.len(), 5, "initial hold and four steps: {steps:?}");
    for (k, e) in steps.iter().enumerate() {
        let e = e.expect("every segment reached");
        assert!(
            e < 0.25,
            "segment {k}: |θ_o − θ_o^d| = {e}° in its last second"
        );
    }
    assert!(s.min_abs_joint_error_11_deg.unwrap() > 0.01, "{s:?}");
    assert!(s.min_abs_joint_error_21_deg.unwrap() > 0.01, "{s:?}");
    assert!(s.min_d_n_mm.unwrap() > 0.5, "{s:?}");
    // First-order response: no overshoot beyond the new level at any step.
    let mut overshoot: f64 = 0.0;
    for c in timeseries(dir.path()) {
        let (t, theta, desired) = (c[0], c[1], c[2]);
        // After the step to 6° (up) the response must stay below it, after
        // the step to −3° (down) above it.
        if (6.0..11.0).contains(&t) {
            overshoot = overshoot.max(theta - desired);
        }
        if (16.0..21.0).contains(&t) {
            overshoot = overshoot.max(desired - theta);
        }
    }
    assert!(overshoot < 1e-3, "overshoot {overshoot}°");
}

/// Eq. (8)'s sign, derived from the model: the static gain dθ_o/dθ₁₁^d is
/// negative, so the integrator must carry −1; the printed +1 diverges.
#[test]
fn stp_sign_follows_the_static_gain_and_the_printed_sign_diverges() {
    let cfg = config(ControllerKind::Stp, 6.0);
    let start = StartPoint::new(&cfg).unwrap();
    let g = cfg.stp_gains();
    let sp = GraspSetpoints {
        kp_index: g.kp_index,
        kp_thumb: g.kp_thumb,
        thumb_squeeze: cfg.thumb_squeeze_rad(),
    };
    let gain = stp_static_gain(&start.hand, &sp, &start.grasp).unwrap();
    assert!(gain < -1.0, "dθ_o/dθ₁₁^d = {gain}");
    assert_eq!(
        g.integrator_sign,
        gain.signum(),
        "the default sign is the stabilising one"
    );

    let dir = TempDir::new("t");
    let corrected = simulate(&cfg, dir.path()).unwrap();
    assert!(corrected.stopped.is_none());
    let corrected_error = corrected.summary.final_abs_error_deg.unwrap();
    assert!(corrected_error < 0.1, "corrected sign: {corrected_error}°");

    let mut printed = cfg.clone();
    printed.controller.stp_integrator_sign = 1.0;
    let dir = TempDir::new("t");
    let printed = simulate(&printed, dir.path()).unwrap();
    // It turns the object away from the target until the grasp is lost.
    assert!(
        printed.stopped.is_some(),
        "the printed sign must diverge: {:?}",
        printed.summary
    );
    let lost_at = printed.summary.grasp_lost_at_s.unwrap();
    assert!(lost_at > 1.0 && lost_at < 6.0, "lost at {lost_at} s");
}

/// Eq. (12): the encoderless integral controller converges on the same
/// staircase, with the sign its static gain calls for.
#[test]
fn integral_controller_follows_the_staircase() {
    let cfg = config(ControllerKind::Integral, 21.0);
    let start = StartPoint::new(&cfg).unwrap();
    let gain = integral_static_gain(&start.hand, &start.grasp).unwrap();
    assert!(gain < 0.0, "dθ_o/dX = {gain}");
    assert_eq!(cfg.integral_gains().sign, gain.signum());

    let dir = TempDir::new("t");
    let report = simulate(&cfg, dir.path()).unwrap();
    assert!(report.stopped.is_none(), "{:?}", report.stopped);
    let s = &report.summary;
    for (k, e) in s
        .max_abs_error_last_second_of_each_step_deg
        .iter()
        .enumerate()
    {
        let e = e.unwrap();
        assert!(e < 0.25, "segment {k}: {e}°");
    }
    assert!(s.min_d_n_mm.unwrap() > 0.5, "{s:?}");
}

/// The same seed and configuration give bit-identical runs, and a noisy,
/// delayed camera changes them (the camera is really in the loop).
#[test]
fn runs_are_reproducible_and_see_the_camera() {
    let mut cfg = config(ControllerKind::Stp, 3.0);
    cfg.vision.latency_ms = Some(50.0);
    cfg.vision.noise_std_deg = Some(0.05);
    cfg.validate().unwrap();
    let a = TempDir::new("t");
    let b = TempDir::new("t");
    simulate(&cfg, a.path()).unwrap();
    simulate(&cfg, b.path()).unwrap();
    let read = |d: &TempDir| std::fs::read(d.path().join("timeseries.csv")).unwrap();
    assert_eq!(read(&a), read(&b));
    let ideal = TempDir::new("t");
    simulate(&config(ControllerKind::Stp, 3.0), ideal.path()).unwrap();
    assert_ne!(read(&a), read(&ideal));
    // The recorded age of the estimate is the latency (a frame per ms).
    let last = timeseries(a.path()).pop().unwrap();
    assert_eq!(last[column("estimate_age_ms")], 50.0);
}

#[test]
fn simulate_writes_the_report_files() {
    let dir = TempDir::new("t");
    let out = Command::new(supervisor_bin())
        .args(["simulate", "--duration", "1.5", "--out"])
        .arg(dir.path())
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let csv = std::fs::read_to_string(dir.path().join("timeseries.csv")).unwrap();
    assert!(csv.starts_with(
        "t_s,theta_o_deg,theta_o_desired_deg,theta_o_measured_deg,theta_11_deg,theta_11_desired_deg,\
         theta_21_deg,theta_21_desired_deg,u_11_nm,u_21_nm,d_n1_mm,d_n2_mm,d_t1_mm,d_t2_mm"
    ));
    assert_eq!(csv.lines().count(), 1 + 1500);
    let summary: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(dir.path().join("summary.json")).unwrap())
            .unwrap();
    for key in [
        "final_abs_error_deg",
        "max_abs_error_last_second_of_each_step_deg",
        "min_d_n_mm",
        "simulated_s",
        "wall_s",
        "realtime_factor",
    ] {
        assert!(summary.get(key).is_some(), "summary.json lacks {key}");
    }
    let svg = std::fs::read_to_string(dir.path().join("fig3.svg")).unwrap();
    assert!(svg.contains("<svg"));
    // The effective configuration reloads to the same configuration.
    let effective = StackConfig::load(Some(&dir.path().join("config.toml"))).unwrap();
    let mut expected = StackConfig::default();
    expected.supervisor.duration_s = 1.5;
    assert_eq!(effective.to_toml_string(), expected.to_toml_string());
}

/// `supervisor simulate --out DIR/run` with `extra` arguments: its exit
/// code and standard error.
fn simulate_cli(dir: &std::path::Path, extra: &[&std::ffi::OsStr]) -> (Option<i32>, String) {
    let out = Command::new(supervisor_bin())
        .args(["simulate", "--out"])
        .arg(dir.join("run"))
        .args(extra)
        .output()
        .unwrap();
    (
        out.status.code(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn a_bad_configuration_is_refused_with_the_field_value_and_range() {
    let dir = TempDir::new("t");
    let file = dir.path().join("bad.toml");
    let with_file = [std::ffi::OsStr::new("--config"), file.as_os_str()];

    std::fs::write(&file, "[plant]\nobject_width_mm = -3\n").unwrap();
    let (code, err) = simulate_cli(dir.path(), &with_file);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("plant.object_width_mm = -3"), "{err}");
    assert!(err.contains("accepted: 1 to 500"), "{err}");
    assert!(
        !dir.path().join("run").exists(),
        "nothing may start on a bad configuration"
    );

    std::fs::write(&file, "[plant]\nobject_widht_mm = 50\n").unwrap();
    let (code, err) = simulate_cli(dir.path(), &with_file);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("object_widht_mm"), "{err}");

    let (code, err) = simulate_cli(dir.path(), &["--duration".as_ref(), "nan".as_ref()]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("supervisor.duration_s"), "{err}");
}

#[test]
fn the_printed_grasp_procedure_matches_the_start_point() {
    // StartPoint is the initial grasp (docs/model.md#initial-grasp) under the STP set-points.
    let cfg = StackConfig::default();
    let start = StartPoint::new(&cfg).unwrap();
    let g = cfg.stp_gains();
    let direct = initial_grasp(
        &hand_model::Hand::new(cfg.hand_params()),
        &GraspSetpoints {
            kp_index: g.kp_index,
            kp_thumb: g.kp_thumb,
            thumb_squeeze: cfg.thumb_squeeze_rad(),
        },
    )
    .unwrap();
    assert_eq!(start.grasp, direct);
}
