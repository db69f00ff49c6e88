//! The closed loop's three parts as plain values, built from one
//! configuration. The in-process `simulate` loop and the three processes of
//! the multi-process stack use exactly these types, in the same order of
//! operations, so that a lockstep run of the processes reproduces
//! `simulate` bit for bit.
//!
//! One control sample k, at t_k = k·T:
//! 1. the plant's state k is observed;
//! 2. the camera sees θ_o of state k and delivers its newest estimate;
//! 3. the controller computes the command for k from the estimate and the
//!    joint state;
//! 4. the plant integrates the sample with the command held (zero-order
//!    hold over `substeps` RK4 steps) and reaches state k + 1.

use crate::config::{ControllerKind, StackConfig};
use crate::episodes::EpisodeLog;
use control_laws::{
    integral_step, stp_step, IntegralGains, IntegralState, StpGains, StpInput, StpState, Trajectory,
};
use hand_model::{
    initial_grasp, GraspError, GraspSetpoints, Hand, HandParams, HandState, InitialGrasp,
    JointTorques, ModelError, Observation,
};

/// Largest torque magnitude the plant applies at any joint, N·m.
///
/// The paper's run needs well under 1 N·m (the holding torques are a few
/// tenths); 5 N·m is several times what any configured gain produces in
/// a sane run, and still within what the small geared motors of such a
/// hand can deliver. A command beyond it is a bug or a corrupted sample,
/// and is refused.
pub const TORQUE_LIMIT_NM: f64 = 5.0;

/// Where every part starts: the initial grasp (`docs/model.md#initial-grasp`), found once
/// from the configuration. Each process finds it for itself from the same
/// configuration; the solver is deterministic, so they all agree exactly.
#[derive(Debug, Clone)]
pub struct StartPoint {
    /// The hand model the run integrates (with its passive joint spring,
    /// if any, resting at the grasp).
    pub hand: Hand,
    /// The equilibrium.
    pub grasp: InitialGrasp,
}

impl StartPoint {
    /// Finds the initial grasp under the STP set-points (K_P1, K_P2 and the
    /// thumb squeeze of the configuration). The integral controller starts
    /// from the same grasp, its bias torques being the torques that hold it.
    pub fn new(cfg: &StackConfig) -> Result<Self, GraspError> {
        let params = cfg.hand_params();
        let gains = cfg.stp_gains();
        let setpoints = GraspSetpoints {
            kp_index: gains.kp_index,
            kp_thumb: gains.kp_thumb,
            thumb_squeeze: cfg.thumb_squeeze_rad(),
        };
        // The grasp is the equilibrium of the controller's springs alone;
        // a passive joint spring then rests exactly there, adding nothing.
        let springless = Hand::new(HandParams {
            joint_stiffness: 0.0,
            ..params.clone()
        });
        let grasp = initial_grasp(&springless, &setpoints)?;
        let hand = Hand::new(HandParams {
            joint_rest: [grasp.state.r[3], grasp.state.r[4]],
            ..params
        });
        Ok(StartPoint { hand, grasp })
    }
}

/// The simulated plant: the hand and its state.
#[derive(Debug, Clone)]
pub struct PlantSim {
    hand: Hand,
    state: HandState,
    step_s: f64,
    substeps: u32,
}

impl PlantSim {
    /// At rest at the initial grasp.
    pub fn new(cfg: &StackConfig, start: &StartPoint) -> Self {
        PlantSim {
            hand: start.hand.clone(),
            state: start.grasp.state,
            step_s: cfg.physics_step_s(),
            substeps: cfg.substeps_per_sample(),
        }
    }

    /// Outputs at the current state.
    pub fn observe(&self) -> Observation {
        self.hand.observe(&self.state)
    }

    /// The current state.
    pub fn state(&self) -> &HandState {
        &self.state
    }

    /// The model.
    pub fn hand(&self) -> &Hand {
        &self.hand
    }

    /// Integrates one control sample with `torques` held.
    pub fn step(&mut self, torques: &JointTorques) -> Result<(), ModelError> {
        self.hand
            .advance(&mut self.state, torques, self.step_s, self.substeps)
    }
}

/// What the controller reads in one sample besides the estimate: the joint
/// state the plant publishes (the encoderless controller ignores it).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct JointReading {
    /// θ₁₁, θ̇₁₁, θ₂₁, θ̇₂₁.
    pub theta11: f64,
    /// θ̇₁₁.
    pub theta11_dot: f64,
    /// θ₂₁.
    pub theta21: f64,
    /// θ̇₂₁.
    pub theta21_dot: f64,
}

impl JointReading {
    /// The reading of an observation.
    pub fn of(o: &Observation) -> Self {
        JointReading {
            theta11: o.index_joints[0],
            theta11_dot: o.finger_rates[0],
            theta21: o.thumb_joints[0],
            theta21_dot: o.finger_rates[1],
        }
    }
}

/// The controller's command for one sample, with what it aimed at and the
/// joint law the plant keeps applying while commands are late (the hold
/// of the plant's command path).
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct Command {
    /// The joint torques.
    pub torques: JointTorques,
    /// θ_o^d at this sample.
    pub theta_o_desired: f64,
    /// θ₁₁^d (STP; the initial value for the integral controller).
    pub theta11_desired: f64,
    /// θ₂₁^d.
    pub theta21_desired: f64,
    /// The PD gains of the hold law at the MP joints (zero for a controller
    /// that sends torques only).
    pub hold: HoldGains,
    /// The integral controller's ∫(θ_o^d − θ_o) dt after this sample, rad·s
    /// (0 for STP, whose integrator is θ₁₁^d).
    pub integral: f64,
}

/// What a command carries besides its law, for the record: the estimate
/// it used and the camera latency in force then.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandInfo {
    /// θ_o of the estimate used, rad; NaN for none.
    pub estimate_theta: f64,
    /// Its age at use, ns; `None` for none.
    pub estimate_age_ns: Option<u64>,
    /// The camera latency in force when it was delivered, ms; NaN when no
    /// delivery was known.
    pub vision_delay_ms: f64,
}

impl CommandInfo {
    /// No estimate, no latency known.
    pub fn none() -> Self {
        Self {
            estimate_theta: f64::NAN,
            estimate_age_ns: None,
            vision_delay_ms: f64::NAN,
        }
    }

    /// The initial command's: no estimate, the configured latency.
    pub fn initial(cfg: &StackConfig) -> Self {
        Self {
            vision_delay_ms: cfg.camera().latency_ns as f64 * 1e-6,
            ..Self::none()
        }
    }
}

/// The joint law of a command that the plant applies on its own while no
/// fresh command comes: at θ₁₁ and θ₂₁, where the gain is positive,
/// u = −K_P(θ − θ^d) − K_D θ̇ with the command's set-points (the STP
/// controller's own PD stage, its integrator frozen); elsewhere the
/// command's torque.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct HoldGains {
    /// K_P1 at θ₁₁, N·m/rad.
    pub kp_index: f64,
    /// K_P2 at θ₂₁, N·m/rad.
    pub kp_thumb: f64,
    /// K_D at both, N·m·s/rad.
    pub kd: f64,
}

#[derive(Debug, Clone)]
enum Law {
    Stp {
        gains: StpGains,
        state: StpState,
    },
    Integral {
        gains: IntegralGains,
        state: IntegralState,
    },
}

/// What the controller knows of the newest estimate at a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EstimateAtUse {
    /// θ_o, rad.
    pub theta_rad: f64,
    /// Its age now, ns (now − exposure, on the clock of the run).
    pub age_ns: u64,
    /// The age beyond which the camera, as it is set now, says an estimate
    /// is stale ([`camera_model::CameraConfig::fresh_age_bound_ns`]), ns.
    pub fresh_bound_ns: u64,
}

/// The configured controller with its state and trajectory.
#[derive(Debug, Clone)]
pub struct ControllerSim {
    law: Law,
    trajectory: Trajectory,
    theta11_desired_0: f64,
    theta21_desired: f64,
    bias: [f64; 2],
    dt_s: f64,
    /// `[controller] max_estimate_age_ms`, if set: overrides the camera's
    /// own bound.
    max_estimate_age_ns: Option<u64>,
    stale: EpisodeLog<()>,
}

impl ControllerSim {
    /// The controller at the start of a run.
    pub fn new(cfg: &StackConfig, start: &StartPoint) -> Self {
        let g = &start.grasp;
        let law = match cfg.controller_kind() {
            ControllerKind::Stp => Law::Stp {
                gains: cfg.stp_gains(),
                state: StpState::new(g.theta11_desired),
            },
            ControllerKind::Integral => Law::Integral {
                gains: cfg.integral_gains(),
                state: IntegralState::default(),
            },
        };
        ControllerSim {
            law,
            trajectory: cfg.trajectory(),
            theta11_desired_0: g.theta11_desired,
            theta21_desired: g.theta21_desired,
            bias: g.holding_torque,
            dt_s: cfg.control_period_s(),
            max_estimate_age_ns: cfg.max_estimate_age_ns(),
            stale: EpisodeLog::default(),
        }
    }

    /// Continues from what the plant holds: the STP integrator (θ₁₁^d) or
    /// the integral controller's ∫e of the command in force. A controller
    /// always starts so, from the first state it answers: at the start of
    /// a run these are the initial values bit for bit; after a restart the
    /// loop resumes where it was, without a bump.
    pub fn resume(&mut self, held_theta11_desired: f64, held_integral: f64) {
        match &mut self.law {
            Law::Stp { state, .. } => state.theta11_desired = held_theta11_desired,
            Law::Integral { state, .. } => state.integral = held_integral,
        }
    }

    /// The samples run on a stale estimate (integrator held) and their
    /// episodes.
    pub fn stale_estimates(&self) -> &EpisodeLog<()> {
        &self.stale
    }

    /// The measurement the law gets at sample `k`: the estimate, unless it
    /// is older than the limit (then none: the integrator holds), counted.
    fn measurement(&mut self, k: u64, estimate: Option<EstimateAtUse>) -> Option<f64> {
        let e = estimate?;
        let limit = self.max_estimate_age_ns.unwrap_or(e.fresh_bound_ns);
        if e.age_ns > limit {
            self.stale.during(k, ());
            None
        } else {
            self.stale.outside();
            Some(e.theta_rad)
        }
    }

    /// The desired trajectory.
    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// Sample `k`, at `t_ns` (time since the start of the run), with the
    /// newest estimate of θ_o, if any has arrived yet. A stale estimate
    /// holds the integrator (the PD stage runs on).
    pub fn step(
        &mut self,
        k: u64,
        t_ns: u64,
        estimate: Option<EstimateAtUse>,
        joints: &JointReading,
    ) -> Command {
        let theta_o_measured = self.measurement(k, estimate);
        let theta_o_desired = self.trajectory.desired(t_ns as f64 * 1e-9);
        match &mut self.law {
            Law::Stp { gains, state } => {
                let out = stp_step(
                    gains,
                    state,
                    self.theta21_desired,
                    &StpInput {
                        theta_o_desired,
                        theta_o_measured,
                        theta11: joints.theta11,
                        theta11_dot: joints.theta11_dot,
                        theta21: joints.theta21,
                        theta21_dot: joints.theta21_dot,
                    },
                    self.dt_s,
                );
                Command {
                    torques: JointTorques {
                        index: [out.u11, 0.0, 0.0],
                        thumb: [out.u21, 0.0],
                    },
                    theta_o_desired,
                    theta11_desired: out.theta11_desired,
                    theta21_desired: out.theta21_desired,
                    hold: HoldGains {
                        kp_index: gains.kp_index,
                        kp_thumb: gains.kp_thumb,
                        kd: gains.kd,
                    },
                    integral: 0.0,
                }
            }
            Law::Integral { gains, state } => {
                let out = integral_step(
                    gains,
                    state,
                    self.bias,
                    theta_o_desired,
                    theta_o_measured,
                    self.dt_s,
                );
                Command {
                    torques: JointTorques {
                        index: [0.0, out.u12, 0.0],
                        thumb: [0.0, out.u22],
                    },
                    theta_o_desired,
                    theta11_desired: self.theta11_desired_0,
                    theta21_desired: self.theta21_desired,
                    hold: HoldGains::default(),
                    integral: state.integral,
                }
            }
        }
    }
}
