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

/// The controller's command for one sample, with what it aimed at.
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

/// The configured controller with its state and trajectory.
#[derive(Debug, Clone)]
pub struct ControllerSim {
    law: Law,
    trajectory: Trajectory,
    theta11_desired_0: f64,
    theta21_desired: f64,
    bias: [f64; 2],
    dt_s: f64,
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
        }
    }

    /// The desired trajectory.
    pub fn trajectory(&self) -> &Trajectory {
        &self.trajectory
    }

    /// One sample at `t_ns` (time since the start of the run) with the
    /// newest estimate of θ_o, if any has arrived yet.
    pub fn step(
        &mut self,
        t_ns: u64,
        theta_o_measured: Option<f64>,
        joints: &JointReading,
    ) -> Command {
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
                }
            }
        }
    }
}
