//! The simulated hand behind the drives and where it starts.

// Index loops over joints, motors and pairs read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use crate::tendon::{TendonConfig, TendonError, TendonMap, JOINTS, MOTORS};
use hand_model::{
    initial_grasp, GraspError, GraspSetpoints, Hand, HandParams, HandState, InitialGrasp,
    JointTorques, ModelError, Observation,
};

/// The paper's start: the hand, its initial grasp, and what holds it.
#[derive(Debug, Clone)]
pub struct PaperStart {
    /// The hand model (with the MP co-contraction stiffness resting at the
    /// grasp).
    pub hand: Hand,
    /// The initial grasp.
    pub grasp: InitialGrasp,
    /// θ₁₁, θ₁₂, θ₁₃, θ₂₁, θ₂₂ at the grasp: where the encoders are zeroed.
    pub joint_angles: [f64; JOINTS],
    /// The joint torques that hold the grasp, carried by the PIP and IP
    /// joints as in Eq. (12) (a PIP torque acts on the finger with unit
    /// lever, so the generalised holding torques go there unchanged).
    pub hold_torques: [f64; JOINTS],
}

/// The initial grasp (`docs/model.md#initial-grasp`) under the STP set-points (K_P1 = 50,
/// K_P2 = 12 N·m/rad, 2° thumb squeeze), as the stack finds it, with a
/// passive MP stiffness `joint_stiffness` (N·m/rad) and viscous friction
/// `joint_friction` (N·m·s/rad) resting at the grasp. The stiffness stands
/// for the antagonistic MP pairs under bias co-contraction (motors 1, 2, 5,
/// 6): without it the grasp under constant torques has a negative
/// stiffness and drifts away (see `hand_model::HandParams::joint_stiffness`).
pub fn paper_start(joint_stiffness: f64, joint_friction: f64) -> Result<PaperStart, GraspError> {
    grasp_start(
        HandParams {
            joint_stiffness,
            joint_viscous_friction: joint_friction,
            ..HandParams::default()
        },
        &GraspSetpoints {
            kp_index: 50.0,
            kp_thumb: 12.0,
            thumb_squeeze: 2.0_f64.to_radians(),
        },
    )
}

/// The initial grasp of the hand `params` under `setpoints`, its passive
/// MP stiffness and friction (those of `params`) resting at the grasp: the
/// start of any configured hand (`drive-emu --config`).
pub fn grasp_start(
    params: HandParams,
    setpoints: &GraspSetpoints,
) -> Result<PaperStart, GraspError> {
    let springless = Hand::new(HandParams {
        joint_stiffness: 0.0,
        ..params.clone()
    });
    let grasp = initial_grasp(&springless, setpoints)?;
    let hand = Hand::new(HandParams {
        joint_rest: [grasp.state.r[3], grasp.state.r[4]],
        ..params
    });
    let o = hand.observe(&grasp.state);
    let joint_angles = [
        o.index_joints[0],
        o.index_joints[1],
        o.index_joints[2],
        o.thumb_joints[0],
        o.thumb_joints[1],
    ];
    let h = grasp.holding_torque;
    Ok(PaperStart {
        hand,
        grasp,
        joint_angles,
        hold_torques: [0.0, h[0], 0.0, 0.0, h[1]],
    })
}

/// The simulated hand behind the drives: motor torques in, encoder
/// positions out.
///
/// The passive MP stiffness of the hand model (`HandParams::joint_stiffness`)
/// stands for the antagonistic MP wire pairs under co-contraction, so it
/// scales here with the MP wires' mean tension over the bias tension
/// (capped at 1): it is all there while the master holds the bias, and
/// gone when the drives let go, when the fingers drop the object as the
/// real ones would.
#[derive(Debug, Clone)]
pub struct HandSim {
    hand: Hand,
    params: HandParams,
    stiffness: f64,
    stiffness_share: f64,
    mp_motors: Vec<usize>,
    state: HandState,
    map: TendonMap,
    rated_nm: f64,
    increments_per_rad: f64,
    step: f64,
    time: f64,
    lost: Option<ModelError>,
}

impl HandSim {
    /// At `state`, with the drives' rated torque (mN·m), encoder
    /// resolution and the physics step (s; the period is split into whole
    /// steps no longer than it).
    pub fn new(
        hand: Hand,
        state: HandState,
        tendon: TendonConfig,
        rated_torque_mnm: u32,
        encoder_increments_per_rev: f64,
        step: f64,
    ) -> Result<Self, TendonError> {
        let mp_motors = (0..MOTORS)
            .filter(|&i| tendon.moment_arms[i][0] != 0.0 || tendon.moment_arms[i][3] != 0.0)
            .collect();
        let params = hand.params().clone();
        Ok(HandSim {
            stiffness: params.joint_stiffness,
            stiffness_share: 1.0,
            params,
            mp_motors,
            hand,
            state,
            map: TendonMap::new(tendon)?,
            rated_nm: f64::from(rated_torque_mnm) * 1e-3,
            increments_per_rad: encoder_increments_per_rev / std::f64::consts::TAU,
            step,
            time: 0.0,
            lost: None,
        })
    }

    /// The joint torques the motors' per-mille torques produce through the
    /// wires (a motor pushing leaves its wire slack).
    pub fn joint_torques(&self, torque_per_mille: &[i16; MOTORS]) -> JointTorques {
        let j = self.map.joint_torques(&self.tensions(torque_per_mille));
        JointTorques {
            index: [j[0], j[1], j[2]],
            thumb: [j[3], j[4]],
        }
    }

    /// The wire tensions of the motors' per-mille torques, N.
    pub fn tensions(&self, torque_per_mille: &[i16; MOTORS]) -> [f64; MOTORS] {
        let t: [f64; MOTORS] =
            std::array::from_fn(|i| f64::from(torque_per_mille[i]) * 1e-3 * self.rated_nm);
        self.map.tensions_from_motor_torques(&t)
    }

    /// Advances `period` seconds with the torques held. Once the grasp is
    /// lost the hand stays where it was (the model is not valid beyond).
    pub fn advance(&mut self, torque_per_mille: &[i16; MOTORS], period: f64) {
        if self.lost.is_some() {
            return;
        }
        let f = self.tensions(torque_per_mille);
        let bias = self.map.config().bias_tension;
        let mean =
            self.mp_motors.iter().map(|&i| f[i]).sum::<f64>() / self.mp_motors.len().max(1) as f64;
        let share = if bias > 0.0 {
            (mean / bias).clamp(0.0, 1.0)
        } else {
            1.0
        };
        if share != self.stiffness_share {
            self.stiffness_share = share;
            self.hand = Hand::new(HandParams {
                joint_stiffness: self.stiffness * share,
                ..self.params.clone()
            });
        }
        let u = self.joint_torques(torque_per_mille);
        let n = (period / self.step).ceil().max(1.0) as u32;
        let mut s = self.state;
        match self.hand.advance(&mut s, &u, period / f64::from(n), n) {
            Ok(()) => {
                self.state = s;
                self.time += period;
            }
            Err(e) => self.lost = Some(e),
        }
    }

    /// Joint angles θ₁₁, θ₁₂, θ₁₃, θ₂₁, θ₂₂.
    pub fn joint_angles(&self) -> [f64; JOINTS] {
        let o = self.hand.observe(&self.state);
        [
            o.index_joints[0],
            o.index_joints[1],
            o.index_joints[2],
            o.thumb_joints[0],
            o.thumb_joints[1],
        ]
    }

    /// The encoder positions (increments) of the 8 motors.
    pub fn motor_increments(&self) -> [i32; MOTORS] {
        let phi = self.map.motor_positions(&self.joint_angles());
        phi.map(|p| (p * self.increments_per_rad).round() as i32)
    }

    /// Everything the model shows of the current state.
    pub fn observe(&self) -> Observation {
        self.hand.observe(&self.state)
    }

    /// Simulated time, s.
    pub fn time(&self) -> f64 {
        self.time
    }

    /// Why the simulation stopped, if it did.
    pub fn lost(&self) -> Option<&ModelError> {
        self.lost.as_ref()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::emu::{paper_start, EmuConfig, PaperStart};

    fn start() -> PaperStart {
        paper_start(5.0, 0.1).unwrap()
    }

    #[test]
    fn the_hand_holds_under_the_holding_torques() {
        // The emulator's physics with the holding torques through the
        // wires, quantised to per mille: the grasp holds.
        let s = start();
        let cfg = EmuConfig::paper(&s);
        let map = TendonMap::new(cfg.tendon.clone()).unwrap();
        let mut sim = HandSim::new(
            cfg.hand.clone(),
            cfg.start,
            cfg.tendon.clone(),
            30,
            4096.0,
            1e-4,
        )
        .unwrap();
        let t = map.tensions(&s.hold_torques);
        assert!(!t.saturated());
        let pm = map
            .motor_torques(&t.tension)
            .map(|m| (m * 1e6 / 30.0).round() as i16);
        for _ in 0..250 {
            sim.advance(&pm, 4e-3);
        }
        assert!(sim.lost().is_none());
        let a = sim.joint_angles();
        for j in 0..JOINTS {
            assert!(
                (a[j] - s.joint_angles[j]).abs() < 2e-3,
                "joint {j}: {} vs {}",
                a[j],
                s.joint_angles[j]
            );
        }
        assert!(sim.observe().d_n.iter().all(|&d| d > 0.0));
        // Without torque it drops the object.
        let mut limp =
            HandSim::new(cfg.hand.clone(), cfg.start, cfg.tendon, 30, 4096.0, 1e-4).unwrap();
        for _ in 0..250 {
            limp.advance(&[0; MOTORS], 4e-3);
        }
        assert!(limp.lost().is_some(), "no torque, no grasp");
    }
}
