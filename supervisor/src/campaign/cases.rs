//! The cases of the fault campaign: which faults, at which points of the
//! staircase, under which load, and what each must keep.

use hand_stack::faults::{Fault, FaultKind, FaultProcess};
use serde::Serialize;

/// What runs beside the stack during a case.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case", tag = "kind")]
pub enum Load {
    /// Nothing.
    None,
    /// `processes` busy loops at ordinary priority for the whole run.
    CpuHog {
        /// How many.
        processes: usize,
    },
    /// A second `supervisor run` on the same instance, started once the
    /// first runs: it must be refused, the first undisturbed.
    SecondStack,
}

/// How far θ_o may move while the fault lasts, degrees (the issue's
/// limits): the controller or vision stopped, or the camera lost.
pub const MOVE_LIMIT_STALL_DEG: f64 = 0.3;
/// A process killed, until the restarted one's first command.
pub const MOVE_LIMIT_KILL_DEG: f64 = 0.5;
/// The plant stopped (it catches up the missed time under the hold).
pub const MOVE_LIMIT_PLANT_DEG: f64 = 1.0;

/// One case of the campaign.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Case {
    /// A file-name-safe name, e.g. `controller-stall-500ms-at-8s`.
    pub name: String,
    /// The faults scheduled (`[[faults]]` of the run's configuration).
    pub faults: Vec<Fault>,
    /// What runs beside it.
    pub load: Load,
    /// How far θ_o may move while the fault lasts, degrees (`None`: not
    /// judged).
    pub move_limit_deg: Option<f64>,
}

impl Case {
    fn fault(process: FaultProcess, kind: FaultKind, at_s: f64, duration_ms: f64) -> Case {
        let what = match kind {
            FaultKind::Stall => "stall",
            FaultKind::Kill => "kill",
            FaultKind::CameraLoss => "camera-loss",
        };
        let name = match kind {
            FaultKind::Kill => format!("{}-{what}-at-{at_s}s", process.as_str()),
            _ => format!("{}-{what}-{duration_ms}ms-at-{at_s}s", process.as_str()),
        };
        let move_limit_deg = Some(match (process, kind) {
            (FaultProcess::Plant, _) => MOVE_LIMIT_PLANT_DEG,
            (_, FaultKind::Kill) => MOVE_LIMIT_KILL_DEG,
            _ => MOVE_LIMIT_STALL_DEG,
        });
        Case {
            name,
            faults: vec![Fault {
                at_s,
                process,
                kind,
                duration_ms,
            }],
            load: Load::None,
            move_limit_deg,
        }
    }

    fn loaded(name: &str, load: Load) -> Case {
        Case {
            name: name.into(),
            faults: vec![],
            load,
            move_limit_deg: None,
        }
    }

    /// The undisturbed run every other case is compared with.
    pub fn baseline() -> Case {
        Case::loaded(BASELINE, Load::None)
    }
}

/// The name of the undisturbed case.
pub const BASELINE: &str = "undisturbed";

/// The matrix of cases; `quick` (for tests and smoke runs): one point,
/// one duration of each kind.
///
/// Full: the controller and vision stopped for 20, 100, 500 and 2000 ms and
/// the plant for 20 and 100 ms (its limit, default scheduling or not), each
/// at three points of the paper's staircase (`points_s`: just after the
/// first step, in the middle of a hold, just after the last step), each
/// killed at those points, the camera lost for 500 and 2000 ms, two busy
/// processes on the machine's cores, and a second stack on the instance.
pub fn matrix(quick: bool, points_s: &[f64]) -> Vec<Case> {
    let (stall_ms, plant_ms, camera_ms): (&[f64], &[f64], &[f64]) = if quick {
        (&[500.0], &[100.0], &[500.0])
    } else {
        (
            &[20.0, 100.0, 500.0, 2000.0],
            &[20.0, 100.0],
            &[500.0, 2000.0],
        )
    };
    let mut cases = vec![Case::baseline()];
    for &at in points_s {
        for process in [FaultProcess::Controller, FaultProcess::Vision] {
            for &d in stall_ms {
                cases.push(Case::fault(process, FaultKind::Stall, at, d));
            }
        }
        for &d in plant_ms {
            cases.push(Case::fault(FaultProcess::Plant, FaultKind::Stall, at, d));
        }
        for process in [FaultProcess::Controller, FaultProcess::Vision] {
            // The downtime the supervisor waits before the restart: as
            // soon as it can.
            cases.push(Case::fault(process, FaultKind::Kill, at, 1.0));
        }
    }
    let camera_at = points_s[points_s.len() / 2];
    for &d in camera_ms {
        cases.push(Case::fault(
            FaultProcess::Vision,
            FaultKind::CameraLoss,
            camera_at,
            d,
        ));
    }
    cases.push(Case::loaded(
        "cpu-hog-2-processes",
        Load::CpuHog { processes: 2 },
    ));
    cases.push(Case::loaded("second-stack", Load::SecondStack));
    cases
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_quick_matrix_has_one_case_of_each_kind() {
        let names: Vec<String> = matrix(true, &[1.5]).into_iter().map(|c| c.name).collect();
        assert_eq!(
            names,
            [
                "undisturbed",
                "controller-stall-500ms-at-1.5s",
                "vision-stall-500ms-at-1.5s",
                "plant-stall-100ms-at-1.5s",
                "controller-kill-at-1.5s",
                "vision-kill-at-1.5s",
                "vision-camera-loss-500ms-at-1.5s",
                "cpu-hog-2-processes",
                "second-stack",
            ]
        );
    }

    #[test]
    fn the_full_matrix_covers_every_duration_at_every_point() {
        let cases = matrix(false, &[1.5, 8.0, 16.5]);
        // 1 + 3 × (2 × 4 + 2 + 2) + 2 + 2
        assert_eq!(cases.len(), 41);
        let limit = |name: &str| {
            cases
                .iter()
                .find(|c| c.name == name)
                .unwrap()
                .move_limit_deg
        };
        assert_eq!(limit("controller-stall-2000ms-at-16.5s"), Some(0.3));
        assert_eq!(limit("plant-stall-20ms-at-8s"), Some(1.0));
        assert_eq!(limit("vision-kill-at-8s"), Some(0.5));
        assert_eq!(limit("vision-camera-loss-2000ms-at-8s"), Some(0.3));
        assert_eq!(limit("cpu-hog-2-processes"), None);
    }
}
