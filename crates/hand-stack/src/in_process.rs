//! The closed loop in one process, in simulated time: the plant, the
//! camera and the controller of [`crate::closed_loop`] and [`crate::camera`]
//! stepped in the order of the three processes in lockstep, with the same
//! command path ([`crate::hold`]) and the same `[[faults]]` schedule
//! ([`crate::faults`]), so that a lockstep run of the processes reproduces
//! it bit for bit, faults included.
//!
//! One control sample k, at t_k = k·T:
//! 1. the plant's state k is observed;
//! 2. vision (unless down) steps the camera with θ_o of state k and, unless
//!    stalled, delivers its newest estimate to the controller; a restarted
//!    vision starts a new camera at its first sample back;
//! 3. the controller (unless stalled or down) computes the command for k
//!    from the newest estimate it has and the joint state, after resuming
//!    from what the plant holds if it has just (re)started; the plant takes
//!    it (unless the plant is stalled at k);
//! 4. the plant applies the fresh command, or its hold, over the sample
//!    (zero-order hold over `substeps` RK4 steps) and reaches state k + 1.

use camera_model::Estimate;
use hand_model::{JointTorques, ModelError, Observation};

use crate::camera::Camera;
use crate::closed_loop::{
    CommandInfo, ControllerSim, EstimateAtUse, JointReading, PlantSim, StartPoint,
};
use crate::config::StackConfig;
use crate::faults::{Activity, FaultPlan, FaultProcess};
use crate::hold::{initial_command, CommandPath, Source};

/// What vision delivered to the controller for a sample, as the estimate
/// sample carries it: the newest estimate (none before the first frame),
/// the latency in force and the camera's bound on a fresh estimate's age.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Delivered {
    estimate: Option<Estimate>,
    delay_ms: f64,
    fresh_bound_ns: u64,
}

/// One sample as the report records it: what the plant saw at its start
/// and what it applied over it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SampleRecord {
    /// The sample.
    pub k: u64,
    /// Its time since the start of the run, ns.
    pub t_ns: u64,
    /// State k.
    pub obs: Observation,
    /// The torques applied over the sample.
    pub torques: JointTorques,
    /// θ₁₁^d of the command in force.
    pub theta11_desired: f64,
    /// θ₂₁^d of the command in force.
    pub theta21_desired: f64,
    /// Fresh command, or the plant's hold.
    pub source: Source,
    /// The estimate the command in force used, and the camera latency.
    pub info: CommandInfo,
}

/// The loop: see the module documentation.
pub struct InProcessLoop {
    cfg: StackConfig,
    start: StartPoint,
    plan: FaultPlan,
    period_ns: u64,
    plant: PlantSim,
    camera: Camera,
    controller: ControllerSim,
    path: CommandPath<CommandInfo>,
    /// The controller's newest delivery from vision.
    newest: Option<Delivered>,
    /// The controller has resumed from the plant's hold since its last
    /// (re)start.
    controller_resumed: bool,
    vision_down: bool,
}

impl InProcessLoop {
    /// At rest at the initial grasp.
    pub fn new(cfg: &StackConfig, start: &StartPoint) -> Self {
        let initial = initial_command(cfg, start);
        let watchdog_samples = cfg.watchdog_ns() / cfg.control_period_ns();
        Self {
            cfg: cfg.clone(),
            start: start.clone(),
            plan: cfg.fault_plan(),
            period_ns: cfg.control_period_ns(),
            plant: PlantSim::new(cfg, start),
            camera: Camera::new(cfg),
            controller: ControllerSim::new(cfg, start),
            path: CommandPath::new(initial, CommandInfo::initial(cfg), watchdog_samples),
            newest: None,
            controller_resumed: false,
            vision_down: false,
        }
    }

    /// Sample `k`: steps the three parts and returns what it records, with
    /// the model's error if the grasp was lost in the step.
    pub fn step(&mut self, k: u64) -> (SampleRecord, Option<ModelError>) {
        let t_ns = k * self.period_ns;
        let obs = self.plant.observe();
        self.vision(k, t_ns, &obs);
        self.control(k, t_ns, &obs);
        let joints = JointReading::of(&obs);
        let applied = self.path.apply(k, &joints);
        let lost = self.plant.step(&applied.torques).err();
        let record = SampleRecord {
            k,
            t_ns,
            obs,
            torques: applied.torques,
            theta11_desired: applied.command.theta11_desired,
            theta21_desired: applied.command.theta21_desired,
            source: applied.source,
            info: applied.extra,
        };
        (record, lost)
    }

    fn vision(&mut self, k: u64, t_ns: u64, obs: &Observation) {
        match self.plan.activity(FaultProcess::Vision, k) {
            Activity::Down { .. } => {
                self.vision_down = true;
                return;
            }
            _ if self.vision_down => {
                // Restarted: a new camera, its first frame exposed now.
                self.camera = Camera::restarted_at(&self.cfg, t_ns);
                self.vision_down = false;
            }
            _ => {}
        }
        let estimate = self.camera.step(t_ns, obs.object, None);
        if self.plan.runs(FaultProcess::Vision, k) {
            self.newest = Some(Delivered {
                estimate,
                delay_ms: self.camera.current_latency_ns() as f64 * 1e-6,
                fresh_bound_ns: self.camera.fresh_age_bound_ns(),
            });
        }
    }

    fn control(&mut self, k: u64, t_ns: u64, obs: &Observation) {
        match self.plan.activity(FaultProcess::Controller, k) {
            Activity::Down { .. } => {
                // Killed: the restarted process starts from scratch, and
                // has none of vision's deliveries.
                self.controller = ControllerSim::new(&self.cfg, &self.start);
                self.controller_resumed = false;
                self.newest = None;
                return;
            }
            Activity::Stalled => return,
            Activity::Running => {}
        }
        if !self.controller_resumed {
            let held = self.path.held();
            self.controller.resume(held.theta11_desired, held.integral);
            self.controller_resumed = true;
        }
        let used = self.newest.and_then(|d| {
            d.estimate.map(|e| EstimateAtUse {
                theta_rad: e.theta_rad,
                age_ns: e.age_ns(t_ns),
                fresh_bound_ns: d.fresh_bound_ns,
            })
        });
        let cmd = self.controller.step(k, t_ns, used, &JointReading::of(obs));
        let info = match self.newest {
            Some(d) => CommandInfo {
                estimate_theta: d.estimate.map_or(f64::NAN, |e| e.theta_rad),
                estimate_age_ns: d.estimate.map(|e| e.age_ns(t_ns)),
                vision_delay_ms: d.delay_ms,
            },
            None => CommandInfo::initial(&self.cfg),
        };
        if self.plan.runs(FaultProcess::Plant, k) {
            self.path.take(cmd, info, k);
        }
    }

    /// The camera (counters, injections, estimator report).
    pub fn camera(&self) -> &Camera {
        &self.camera
    }

    /// The controller (its stale-estimate episodes).
    pub fn controller(&self) -> &ControllerSim {
        &self.controller
    }

    /// The command path (hold episodes, refused and clamped commands).
    pub fn command_path(&self) -> &CommandPath<CommandInfo> {
        &self.path
    }

    /// The fault schedule.
    pub fn plan(&self) -> &FaultPlan {
        &self.plan
    }
}
