//! An emulator of the hand's 8 CiA 402 drives, backed by the simulated
//! hand through the tendon mapping, so that the master can be proven here
//! where no CAN hardware exists.
//!
//! Each emulated drive has the object dictionary the master touches
//! (identity, supported modes, rated torque, cycle period, heartbeat
//! producer and consumer, PDO communication and mapping, abort connection,
//! quick stop, halt and fault reaction option codes, torque slope,
//! controlword/statusword, modes, position, torques) and a device name, an
//! NMT state machine with boot-up, an SDO server with expedited and
//! segmented transfers ([`sdo::SdoServer`]), node guarding, the CiA 402
//! state machine, PDOs (RPDO data acted on at the next SYNC; TPDOs of
//! transmission type 0, 1–240 and 254/255), a heartbeat producer, and the
//! drive-side watchdog: when the master's heartbeat stops for the consumer
//! time of 0x1016 (or its guarding for the life time), the drive sends EMCY
//! 0x8130 and applies 0x6007. In torque mode a stop ramps the torque down
//! on the torque slope 0x6087 where the option code asks for the slow-down
//! ramp, and removes it at once otherwise.
//!
//! Once the master is lost, no SYNC comes: the drives and the hand then
//! run on the emulator's own clock, one cycle period per period of the
//! time given to [`Emulator::poll`], so that what the object does after
//! the master died can be seen (and tested on simulated time).
//!
//! The motor torques the drives apply move [`HandSim`], the paper's hand
//! (`hand_model::Hand`) integrated by RK4, and the encoder positions they
//! report come from its joint angles through the same tendon geometry.
//! The hand is SYNC-driven: each SYNC advances it by the cycle period of
//! 0x1006 with the torques applied since the previous SYNC, so the
//! emulator runs in lockstep with the master however fast or slow the
//! master cycles. It starts at the paper's initial grasp and is held there
//! (as by a fixture) until every drive has reached Operation enabled:
//! without torque the fingers would drop the object before the master had
//! a chance to hold it.
//!
//! [`Emulator`] is pure (time is passed in); [`EmulatorBus`] puts it behind
//! [`CanTransport`] in memory for tests, and [`run`] serves it over a
//! cannelloni UDP endpoint with fault injection (frame drop, delay,
//! reorder), which is what the `drive-emu` binary does.

// Index loops over joints, motors and pairs read as the maths they implement.
#![allow(clippy::needless_range_loop)]

use crate::can::{CanFrame, CanTransport, FrameKind, TransportError};
use crate::cannelloni::CannelloniTransport;
use crate::canopen::cia402::DriveState;
use crate::canopen::emcy::{self, Emergency};
use crate::canopen::master::{EMULATOR_PRODUCT_CODE, EMULATOR_VENDOR_ID};
use crate::canopen::nmt::{self, NmtCommand, NmtState};
use crate::canopen::pdo::{Tpdo1, COB_ID_INVALID};
use crate::canopen::sdo::{self, ObjectDictionary, SdoServer};
use crate::canopen::{cob, obj, MODE_CST, SUPPORTED_CST};
use crate::tendon::{TendonConfig, TendonError, TendonMap, JOINTS, MOTORS};
use crate::truth::GroundTruth;
use hand_model::{
    initial_grasp, GraspError, GraspSetpoints, Hand, HandParams, HandState, InitialGrasp,
    JointTorques, ModelError, Observation,
};
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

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

/// A per-drive departure from the emulator's defaults, to test the
/// master's start-up checks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct NodeOverride {
    /// The drive.
    pub node: u8,
    /// A different 0x1018:1.
    pub vendor_id: Option<u32>,
    /// A different 0x6502.
    pub supported_modes: Option<u32>,
}

/// An overcurrent to inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Overcurrent {
    /// The drive that faults.
    pub node: u8,
    /// When, in simulated time since the hand started moving, s.
    pub at_s: f64,
}

/// The emulator's configuration.
#[derive(Debug, Clone)]
pub struct EmuConfig {
    /// Node ids of motors 1..8.
    pub node_ids: [u8; MOTORS],
    /// 0x1018:1.
    pub vendor_id: u32,
    /// 0x1018:2.
    pub product_code: u32,
    /// 0x1018:3.
    pub revision: u32,
    /// 0x6502: CSP, CSV and CST by default.
    pub supported_modes: u32,
    /// Per-drive departures.
    pub overrides: Vec<NodeOverride>,
    /// 0x6076, mN·m.
    pub rated_torque_mnm: u32,
    /// Encoder increments per motor turn.
    pub encoder_increments_per_rev: f64,
    /// The wires (encoders zeroed at `tendon.joint_zero`).
    pub tendon: TendonConfig,
    /// The hand.
    pub hand: Hand,
    /// Where it starts.
    pub start: HandState,
    /// Cycle period used while 0x1006 is 0.
    pub default_period: Duration,
    /// Physics step, s.
    pub physics_step: f64,
    /// An overcurrent fault to inject.
    pub overcurrent: Option<Overcurrent>,
    /// Send the simulated object's pose behind the TPDOs of every SYNC
    /// ([`crate::truth`]): the simulated camera's view of a hand that only
    /// the emulator has. Off: the link carries what real drives send.
    pub ground_truth: bool,
}

impl EmuConfig {
    /// The paper's hand at its initial grasp, encoders zeroed there, drives
    /// 1..8 on nodes 1..8, 30 mN·m rated, 4096 increments per turn.
    pub fn paper(start: &PaperStart) -> Self {
        EmuConfig {
            node_ids: [1, 2, 3, 4, 5, 6, 7, 8],
            vendor_id: EMULATOR_VENDOR_ID,
            product_code: EMULATOR_PRODUCT_CODE,
            revision: 0x0001_0000,
            supported_modes: SUPPORTED_CST | 1 << 8 | 1 << 7,
            overrides: Vec::new(),
            rated_torque_mnm: 30,
            encoder_increments_per_rev: 4096.0,
            tendon: TendonConfig {
                joint_zero: start.joint_angles,
                ..TendonConfig::paper()
            },
            hand: start.hand.clone(),
            start: start.grasp.state,
            default_period: Duration::from_millis(4),
            physics_step: 1e-4,
            overcurrent: None,
            ground_truth: false,
        }
    }
}

#[derive(Debug, Clone)]
struct Pdo {
    cob_id: u32,
    transmission: u8,
    map: [u32; 8],
    count: u8,
    /// Sub 3: the shortest time between two event-driven TPDOs, 100 µs.
    inhibit_100us: u16,
    /// Sub 5: an event-driven TPDO goes out at least this often, ms (0: off).
    event_timer_ms: u16,
    /// The data last sent and when (TPDO only).
    last_sent: Option<(Vec<u8>, Instant)>,
}

/// The manufacturer device name 0x1008: more than 4 bytes, so it is read
/// by segmented upload.
pub const DEVICE_NAME: &str = "hand drive-emu";

/// 0x6007 = -1, the emulator's own (manufacturer-specific) reaction to a
/// lost master: halt as 0x605D says, staying in Operation enabled.
pub const ABORT_CONNECTION_HALT: i16 = -1;

impl Pdo {
    fn new(cob: u16) -> Self {
        Pdo {
            cob_id: u32::from(cob) | COB_ID_INVALID,
            transmission: 0xFF,
            map: [0; 8],
            count: 0,
            inhibit_100us: 0,
            event_timer_ms: 0,
            last_sent: None,
        }
    }
    fn valid(&self) -> bool {
        self.cob_id & COB_ID_INVALID == 0
    }
}

#[derive(Debug, Clone)]
struct Drive {
    node: u8,
    identity: [u32; 4],
    supported_modes: u32,
    rated_torque: u32,
    nmt: NmtState,
    cycle_period_us: u32,
    consumer: u32,
    producer_ms: u16,
    rpdo: Pdo,
    tpdo: Pdo,
    abort_option: i16,
    error_code: u16,
    error_register: u8,
    controlword: u16,
    state: DriveState,
    mode: i8,
    position: i32,
    target_torque: i16,
    torque_actual: i16,
    latched: Option<[u8; 8]>,
    master_seen: Option<Instant>,
    hb_tripped: bool,
    next_heartbeat: Option<Instant>,
    sync_count: u32,
    sdo: SdoServer,
    /// 0x100C guard time, ms, and 0x100D life time factor: node guarding.
    guard_time_ms: u16,
    life_time_factor: u8,
    guard_toggle: bool,
    guard_seen: Option<Instant>,
    guard_tripped: bool,
    /// 0x605A, 0x605D, 0x605E: what quick stop, halt and a fault do.
    quick_stop_option: i16,
    halt_option: i16,
    fault_reaction_option: i16,
    /// 0x6087 torque slope, ‰ of the rated torque per second (0: no ramp).
    torque_slope: u32,
    /// A stop ramp under way: the torque falls to 0 at the slope, then the
    /// drive enters this state.
    ramp: Option<DriveState>,
    /// Halted (0x6007 = -1): no torque in Operation enabled.
    halted: bool,
}

/// Object sizes and access: (size in bytes, writable, RPDO-mappable,
/// TPDO-mappable).
fn object(index: u16, sub: u8) -> Result<(u8, bool, bool, bool), u32> {
    let r = match (index, sub) {
        (0x1000, 0) => (4, false, false, false),
        (0x1001, 0) => (1, false, false, true),
        (0x1006, 0) => (4, true, false, false),
        (0x1008, 0) => (DEVICE_NAME.len() as u8, false, false, false),
        (0x100C, 0) => (2, true, false, false),
        (0x100D, 0) => (1, true, false, false),
        (0x1016, 0) => (1, false, false, false),
        (0x1016, 1) => (4, true, false, false),
        (0x1017, 0) => (2, true, false, false),
        (0x1018, 0) => (1, false, false, false),
        (0x1018, 1..=4) => (4, false, false, false),
        (0x1400 | 0x1800, 0) => (1, false, false, false),
        (0x1400 | 0x1800, 1) => (4, true, false, false),
        (0x1400 | 0x1800, 2) => (1, true, false, false),
        (0x1800, 3 | 5) => (2, true, false, false),
        (0x1600 | 0x1A00, 0) => (1, true, false, false),
        (0x1600 | 0x1A00, 1..=8) => (4, true, false, false),
        (0x6007 | 0x605A | 0x605D | 0x605E, 0) => (2, true, false, false),
        (0x6087, 0) => (4, true, false, false),
        (0x603F, 0) => (2, false, false, true),
        (0x6040, 0) => (2, true, true, false),
        (0x6041, 0) => (2, false, false, true),
        (0x6060, 0) => (1, true, true, false),
        (0x6061, 0) => (1, false, false, true),
        (0x6064, 0) => (4, false, false, true),
        (0x6071, 0) => (2, true, true, false),
        (0x6076, 0) => (4, false, false, false),
        (0x6077, 0) => (2, false, false, true),
        (0x6502, 0) => (4, false, false, false),
        (0x1000 | 0x1001 | 0x1006 | 0x1008 | 0x100C | 0x100D, _)
        | (0x1016 | 0x1017 | 0x1018 | 0x605A | 0x605D | 0x605E | 0x6087, _)
        | (0x1400 | 0x1600 | 0x1800 | 0x1A00, _)
        | (0x6007 | 0x603F | 0x6040 | 0x6041 | 0x6060 | 0x6061, _)
        | (0x6064 | 0x6071 | 0x6076 | 0x6077 | 0x6502, _) => return Err(sdo::ABORT_NO_SUB),
        _ => return Err(sdo::ABORT_NO_OBJECT),
    };
    Ok(r)
}

impl Drive {
    fn new(node: u8, cfg: &EmuConfig) -> Self {
        let o = cfg.overrides.iter().find(|o| o.node == node);
        Drive {
            node,
            identity: [
                o.and_then(|o| o.vendor_id).unwrap_or(cfg.vendor_id),
                cfg.product_code,
                cfg.revision,
                0x0000_1000 + u32::from(node),
            ],
            supported_modes: o
                .and_then(|o| o.supported_modes)
                .unwrap_or(cfg.supported_modes),
            rated_torque: cfg.rated_torque_mnm,
            nmt: NmtState::PreOperational,
            cycle_period_us: 0,
            consumer: 0,
            producer_ms: 0,
            rpdo: Pdo::new(cob::RPDO1 + u16::from(node)),
            tpdo: Pdo::new(cob::TPDO1 + u16::from(node)),
            abort_option: 1,
            error_code: 0,
            error_register: 0,
            controlword: 0,
            state: DriveState::SwitchOnDisabled,
            mode: 0,
            position: 0,
            target_torque: 0,
            torque_actual: 0,
            latched: None,
            master_seen: None,
            hb_tripped: false,
            next_heartbeat: None,
            sync_count: 0,
            sdo: SdoServer::new(),
            guard_time_ms: 0,
            life_time_factor: 0,
            guard_toggle: false,
            guard_seen: None,
            guard_tripped: false,
            // Stay in Quick stop active, the torque removed at once (the
            // quick stop ramp in torque mode here), until the master says.
            quick_stop_option: 6,
            halt_option: 1,
            fault_reaction_option: 2,
            torque_slope: 0,
            ramp: None,
            halted: false,
        }
    }

    fn get(&self, index: u16, sub: u8) -> Result<u32, u32> {
        object(index, sub)?;
        let pdo = |p: &Pdo, s: u8| match s {
            0 if p.cob_id & 0x780 == u32::from(cob::TPDO1) => 5,
            0 => 2,
            1 => p.cob_id,
            3 => u32::from(p.inhibit_100us),
            5 => u32::from(p.event_timer_ms),
            _ => u32::from(p.transmission),
        };
        let map = |p: &Pdo, s: u8| {
            if s == 0 {
                u32::from(p.count)
            } else {
                p.map[s as usize - 1]
            }
        };
        Ok(match index {
            0x1000 => 0x0002_0192,
            0x1001 => u32::from(self.error_register),
            0x1006 => self.cycle_period_us,
            0x100C => u32::from(self.guard_time_ms),
            0x100D => u32::from(self.life_time_factor),
            0x1016 => {
                if sub == 0 {
                    1
                } else {
                    self.consumer
                }
            }
            0x1017 => u32::from(self.producer_ms),
            0x1018 => {
                if sub == 0 {
                    4
                } else {
                    self.identity[sub as usize - 1]
                }
            }
            0x1400 => pdo(&self.rpdo, sub),
            0x1800 => pdo(&self.tpdo, sub),
            0x1600 => map(&self.rpdo, sub),
            0x1A00 => map(&self.tpdo, sub),
            0x6007 => self.abort_option as u16 as u32,
            0x605A => self.quick_stop_option as u16 as u32,
            0x605D => self.halt_option as u16 as u32,
            0x605E => self.fault_reaction_option as u16 as u32,
            0x6087 => self.torque_slope,
            0x603F => u32::from(self.error_code),
            0x6040 => u32::from(self.controlword),
            0x6041 => u32::from(self.statusword()),
            0x6060 | 0x6061 => self.mode as u8 as u32,
            0x6064 => self.position as u32,
            0x6071 => self.target_torque as u16 as u32,
            0x6076 => self.rated_torque,
            0x6077 => self.torque_actual as u16 as u32,
            0x6502 => self.supported_modes,
            _ => return Err(sdo::ABORT_NO_OBJECT),
        })
    }

    fn statusword(&self) -> u16 {
        // Bit 9 (remote): the controlword is obeyed.
        self.state.statusword_bits() | 0x0200
    }

    fn set(
        &mut self,
        index: u16,
        sub: u8,
        v: u32,
        now: Instant,
        ev: &mut Vec<String>,
        out: &mut Vec<CanFrame>,
    ) -> Result<(), u32> {
        let (_, writable, _, _) = object(index, sub)?;
        if !writable {
            return Err(sdo::ABORT_READ_ONLY);
        }
        match (index, sub) {
            (0x1006, _) => self.cycle_period_us = v,
            (0x100C, _) => self.guard_time_ms = v as u16,
            (0x100D, _) => self.life_time_factor = v as u8,
            (0x1016, _) => {
                self.consumer = v;
                self.master_seen = None;
                self.hb_tripped = false;
            }
            (0x1017, _) => {
                self.producer_ms = v as u16;
                self.next_heartbeat = (v > 0).then(|| now + Duration::from_millis(u64::from(v)));
            }
            (0x1400 | 0x1800, 1) => {
                let p = if index == 0x1400 {
                    &mut self.rpdo
                } else {
                    &mut self.tpdo
                };
                if p.valid() && v & COB_ID_INVALID == 0 && (v & 0x7FF) != (p.cob_id & 0x7FF) {
                    return Err(sdo::ABORT_VALUE);
                }
                p.cob_id = v;
            }
            (0x1800, 3) => self.tpdo.inhibit_100us = v as u16,
            (0x1800, 5) => self.tpdo.event_timer_ms = v as u16,
            (0x1400 | 0x1800, _) => {
                // 0 acyclic synchronous, 1..=240 every n-th SYNC, 254/255
                // event-driven; 241..=251 are reserved, and 252/253 (on
                // RTR only) are not served here.
                let t = v as u8;
                if !matches!(t, 0..=240 | 254 | 255) {
                    return Err(sdo::ABORT_VALUE);
                }
                let p = if index == 0x1400 {
                    &mut self.rpdo
                } else {
                    &mut self.tpdo
                };
                p.transmission = t;
                p.last_sent = None;
            }
            (0x1600 | 0x1A00, s) => self.set_mapping(index == 0x1600, s, v)?,
            (0x6007 | 0x605A | 0x605D | 0x605E, _) => {
                let o = v as u16 as i16;
                let valid = match index {
                    0x6007 => (ABORT_CONNECTION_HALT..=3).contains(&o),
                    0x605A => (0..=8).contains(&o),
                    0x605D => (1..=4).contains(&o),
                    _ => (0..=4).contains(&o),
                };
                if !valid {
                    return Err(sdo::ABORT_VALUE);
                }
                match index {
                    0x6007 => self.abort_option = o,
                    0x605A => self.quick_stop_option = o,
                    0x605D => self.halt_option = o,
                    _ => self.fault_reaction_option = o,
                }
            }
            (0x6087, _) => self.torque_slope = v,
            (0x6040, _) => self.controlword_in(v as u16, ev, out),
            (0x6060, _) => {
                let m = v as u8 as i8;
                if !(1..=10).contains(&m) || self.supported_modes & (1 << (m - 1)) == 0 {
                    return Err(sdo::ABORT_VALUE);
                }
                self.mode = m;
            }
            (0x6071, _) => self.target_torque = v as u16 as i16,
            _ => return Err(sdo::ABORT_READ_ONLY),
        }
        Ok(())
    }

    /// Writes sub `s` of the RPDO (`rx`) or TPDO mapping: entries only
    /// while the PDO is invalid and its count 0; the count checks them.
    fn set_mapping(&mut self, rx: bool, s: u8, v: u32) -> Result<(), u32> {
        let p = if rx { &mut self.rpdo } else { &mut self.tpdo };
        if p.valid() {
            return Err(sdo::ABORT_DEVICE_STATE);
        }
        if s == 0 {
            if v > 8 {
                return Err(0x0609_0031);
            }
            let mut bits = 0u32;
            for &e in &p.map[..v as usize] {
                let (size, _, rmap, tmap) = object((e >> 16) as u16, (e >> 8) as u8)
                    .map_err(|_| sdo::ABORT_NOT_MAPPABLE)?;
                if !(if rx { rmap } else { tmap }) || u32::from(size) * 8 != e & 0xFF {
                    return Err(sdo::ABORT_NOT_MAPPABLE);
                }
                bits += e & 0xFF;
            }
            if bits > 64 {
                return Err(sdo::ABORT_PDO_LENGTH);
            }
            p.count = v as u8;
        } else {
            if p.count != 0 {
                return Err(sdo::ABORT_DEVICE_STATE);
            }
            p.map[s as usize - 1] = v;
        }
        Ok(())
    }

    fn controlword_in(&mut self, word: u16, ev: &mut Vec<String>, out: &mut Vec<CanFrame>) {
        let before = self.state;
        self.state = self.state.on_controlword(word, self.controlword);
        self.controlword = word;
        if before == DriveState::Fault && self.state != DriveState::Fault {
            self.error_code = 0;
            self.error_register = 0;
            // CiA 301: the error is gone, say so (EMCY 0x0000).
            self.emergency(emcy::NO_ERROR, 0, out);
            ev.push(format!("node {}: fault reset (EMCY 0x0000)", self.node));
        }
        if before != self.state {
            self.ramp = None;
            self.halted = false;
            if before == DriveState::OperationEnabled && self.state == DriveState::QuickStopActive {
                self.quick_stop();
            }
        }
        self.update_torque();
    }

    fn update_torque(&mut self) {
        if self.ramp.is_some() {
            // The stop ramp owns the torque until it ends.
            return;
        }
        self.torque_actual = if self.state.torque_enabled() && self.mode == MODE_CST && !self.halted
        {
            self.target_torque
        } else {
            0
        };
    }

    /// Starts a stop: the torque falls to 0 at the torque slope 0x6087
    /// (`slow`), or at once, then the drive enters `then`.
    fn stop_ramp(&mut self, slow: bool, then: DriveState) {
        if slow && self.torque_slope > 0 && self.torque_actual != 0 {
            self.ramp = Some(then);
        } else {
            self.ramp = None;
            self.torque_actual = 0;
            self.state = then;
        }
    }

    /// Operation enabled → Quick stop active, as 0x605A says. In torque
    /// mode the slow-down ramp (1, 5) is the torque slope 0x6087; the quick
    /// stop ramp and the current and voltage limits (2–4, 6–8) remove the
    /// torque at once, since this emulation has no velocity loop to follow
    /// the quick stop deceleration 0x6085; 0 lets the motor coast. 1–4 end
    /// in Switch on disabled, 5–8 stay in Quick stop active.
    fn quick_stop(&mut self) {
        self.state = DriveState::QuickStopActive;
        let then = if (5..=8).contains(&self.quick_stop_option) {
            DriveState::QuickStopActive
        } else {
            DriveState::SwitchOnDisabled
        };
        self.stop_ramp(matches!(self.quick_stop_option, 1 | 5), then);
    }

    /// Advances a stop ramp by `dt` seconds.
    fn tick(&mut self, dt: f64) {
        let Some(then) = self.ramp else { return };
        let step = (f64::from(self.torque_slope) * dt).round().max(1.0);
        let t = f64::from(self.torque_actual);
        self.torque_actual = if t.abs() <= step {
            0
        } else {
            (t - step * t.signum()) as i16
        };
        if self.torque_actual == 0 {
            self.ramp = None;
            self.state = then;
        }
    }

    fn emergency(&mut self, code: u16, register: u8, out: &mut Vec<CanFrame>) {
        self.error_register |= register;
        if self.nmt == NmtState::Stopped {
            // CiA 301: a stopped node sends no EMCY.
            return;
        }
        out.push(
            Emergency {
                node: self.node,
                code,
                register: self.error_register,
                vendor: [0; 5],
            }
            .frame(),
        );
    }

    /// A fault: EMCY, then the fault reaction 0x605E where `reaction`
    /// (1 slows down on the torque slope through Fault reaction active;
    /// anything else removes the torque at once), then Fault.
    fn fault(&mut self, code: u16, register: u8, reaction: bool, out: &mut Vec<CanFrame>) {
        self.emergency(code, register, out);
        self.enter_fault(code, reaction);
    }

    /// The fault's state change without its EMCY (already sent).
    fn enter_fault(&mut self, code: u16, reaction: bool) {
        self.error_code = code;
        self.halted = false;
        let slow = reaction && self.fault_reaction_option == 1 && self.state.torque_enabled();
        if slow {
            self.state = DriveState::FaultReactionActive;
        }
        self.stop_ramp(slow, DriveState::Fault);
        self.update_torque();
    }

    /// What 0x6007 says to do when the master is lost.
    fn abort_connection(&mut self) {
        match self.abort_option {
            // The caller sent the EMCY 0x8130 already.
            1 => self.enter_fault(emcy::HEARTBEAT_ERROR, true),
            2 if !matches!(
                self.state,
                DriveState::Fault | DriveState::NotReadyToSwitchOn
            ) =>
            {
                self.ramp = None;
                self.state = DriveState::SwitchOnDisabled;
            }
            3 => match self.state {
                DriveState::OperationEnabled => self.quick_stop(),
                DriveState::ReadyToSwitchOn | DriveState::SwitchedOn => {
                    self.state = DriveState::SwitchOnDisabled
                }
                _ => {}
            },
            ABORT_CONNECTION_HALT if self.state == DriveState::OperationEnabled => {
                // 0x605D: 1 on the slow-down ramp (torque slope), 2–4 at once.
                self.halted = true;
                self.stop_ramp(self.halt_option == 1, DriveState::OperationEnabled);
            }
            _ => {}
        }
        self.update_torque();
    }

    fn nmt_command(&mut self, c: NmtCommand, cfg: &EmuConfig, out: &mut Vec<CanFrame>) {
        let operational = self.nmt == NmtState::Operational;
        match c {
            NmtCommand::Start => self.nmt = NmtState::Operational,
            NmtCommand::Stop => self.nmt = NmtState::Stopped,
            NmtCommand::PreOperational => self.nmt = NmtState::PreOperational,
            NmtCommand::ResetNode | NmtCommand::ResetCommunication => {
                let app = (
                    self.state,
                    self.mode,
                    self.error_code,
                    self.error_register,
                    self.abort_option,
                );
                *self = Drive::new(self.node, cfg);
                if c == NmtCommand::ResetCommunication {
                    (
                        self.state,
                        self.mode,
                        self.error_code,
                        self.error_register,
                        self.abort_option,
                    ) = app;
                }
                out.push(nmt::heartbeat_frame(self.node, NmtState::BootUp));
                return;
            }
        }
        if operational
            && self.nmt != NmtState::Operational
            && self.state == DriveState::OperationEnabled
        {
            self.abort_connection();
        }
    }

    /// Serves an SDO request frame through the drive's server.
    fn sdo_frame(
        &mut self,
        f: &CanFrame,
        now: Instant,
        out: &mut Vec<CanFrame>,
        ev: &mut Vec<String>,
    ) {
        let mut server = std::mem::take(&mut self.sdo);
        let mut od = DriveDictionary {
            drive: self,
            now,
            ev,
            out: Vec::new(),
        };
        let reply = server.handle(od.drive.node, f, &mut od);
        let side = od.out;
        self.sdo = server;
        out.extend(reply);
        out.extend(side);
    }

    fn rpdo_data(&mut self, data: &[u8], out: &mut Vec<CanFrame>, ev: &mut Vec<String>) {
        if !self.rpdo_long_enough(data, out) {
            return;
        }
        let mut d = [0u8; 8];
        d[..data.len()].copy_from_slice(data);
        if self.rpdo.transmission <= 240 {
            self.latched = Some(d);
        } else {
            self.apply_rpdo(&d, ev, out);
        }
    }

    fn rpdo_long_enough(&mut self, data: &[u8], out: &mut Vec<CanFrame>) -> bool {
        let need: u32 = self.rpdo.map[..self.rpdo.count as usize]
            .iter()
            .map(|e| e & 0xFF)
            .sum::<u32>()
            / 8;
        if (data.len() as u32) < need {
            self.emergency(emcy::PDO_LENGTH, 0x10, out);
            return false;
        }
        true
    }

    fn apply_rpdo(&mut self, d: &[u8; 8], ev: &mut Vec<String>, out: &mut Vec<CanFrame>) {
        let mut at = 0usize;
        let mut new_cw = None;
        for &e in &self.rpdo.map[..self.rpdo.count as usize] {
            let bytes = (e & 0xFF) as usize / 8;
            let mut v = [0u8; 4];
            v[..bytes].copy_from_slice(&d[at..at + bytes]);
            at += bytes;
            let v = u32::from_le_bytes(v);
            match (e >> 16) as u16 {
                obj::CONTROLWORD => new_cw = Some(v as u16),
                obj::TARGET_TORQUE => self.target_torque = v as u16 as i16,
                obj::MODES_OF_OPERATION => {
                    let m = v as u8 as i8;
                    if (1..=10).contains(&m) && self.supported_modes & (1 << (m - 1)) != 0 {
                        self.mode = m;
                    }
                }
                _ => {}
            }
        }
        match new_cw {
            Some(c) => self.controlword_in(c, ev, out),
            None => self.update_torque(),
        }
    }

    /// Node guarding's life time (guard time × life time factor), if on.
    fn life_time(&self) -> Option<Duration> {
        let ms = u64::from(self.guard_time_ms) * u64::from(self.life_time_factor);
        (ms > 0).then(|| Duration::from_millis(ms))
    }

    fn send_tpdo(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        let f = self.tpdo_frame();
        self.tpdo.last_sent = Some((f.payload().to_vec(), now));
        out.push(f);
    }

    /// When the event-driven TPDO is due (at once if never sent): after
    /// the inhibit time if the data changed, after the event timer if not.
    fn event_tpdo_due(&self, now: Instant) -> Option<Instant> {
        let Some((last, at)) = &self.tpdo.last_sent else {
            return Some(now);
        };
        let inhibit = Duration::from_micros(u64::from(self.tpdo.inhibit_100us) * 100);
        if self.tpdo_frame().payload() != &last[..] {
            return Some(*at + inhibit);
        }
        (self.tpdo.event_timer_ms > 0)
            .then(|| *at + Duration::from_millis(u64::from(self.tpdo.event_timer_ms)).max(inhibit))
    }

    /// [`Drive::event_tpdo_due`] once sent (before, the next poll sends it).
    fn event_tpdo_due_at(&self) -> Option<Instant> {
        self.tpdo
            .last_sent
            .as_ref()
            .and_then(|(_, at)| self.event_tpdo_due(*at))
    }

    fn tpdo_frame(&self) -> CanFrame {
        if self.tpdo.count == 3 && self.tpdo.map[..3] == crate::canopen::pdo::TPDO1_MAPPING {
            return Tpdo1 {
                statusword: self.statusword(),
                position: self.position,
                torque: self.torque_actual,
            }
            .frame(self.node);
        }
        let mut d = Vec::with_capacity(8);
        for &e in &self.tpdo.map[..self.tpdo.count as usize] {
            let v = self.get((e >> 16) as u16, (e >> 8) as u8).unwrap_or(0);
            d.extend_from_slice(&v.to_le_bytes()[..(e & 0xFF) as usize / 8]);
        }
        CanFrame::data((self.tpdo.cob_id & 0x7FF) as u16, &d).expect("at most 64 mapped bits")
    }
}

/// A drive's object dictionary as its SDO server sees it: values in the
/// little-endian bytes of their type, sizes checked, writes acted on.
struct DriveDictionary<'a> {
    drive: &'a mut Drive,
    now: Instant,
    ev: &'a mut Vec<String>,
    out: Vec<CanFrame>,
}

impl ObjectDictionary for DriveDictionary<'_> {
    fn read(&mut self, index: u16, sub: u8) -> Result<Vec<u8>, u32> {
        let (size, ..) = object(index, sub)?;
        if (index, sub) == (0x1008, 0) {
            return Ok(DEVICE_NAME.as_bytes().to_vec());
        }
        let v = self.drive.get(index, sub)?;
        Ok(v.to_le_bytes()[..usize::from(size)].to_vec())
    }

    fn write(&mut self, index: u16, sub: u8, data: &[u8]) -> Result<(), u32> {
        let (size, writable, ..) = object(index, sub)?;
        if !writable {
            return Err(sdo::ABORT_READ_ONLY);
        }
        if data.len() != usize::from(size) {
            return Err(sdo::ABORT_LENGTH);
        }
        let mut v = [0u8; 4];
        v[..data.len()].copy_from_slice(data);
        self.drive.set(
            index,
            sub,
            u32::from_le_bytes(v),
            self.now,
            self.ev,
            &mut self.out,
        )
    }
}

/// The 8 emulated drives and the hand behind them.
#[derive(Debug, Clone)]
pub struct Emulator {
    cfg: EmuConfig,
    drives: Vec<Drive>,
    sim: HandSim,
    running: bool,
    overcurrent_done: bool,
    syncs: u64,
    events: Vec<String>,
    /// Since the master was lost: the drives' own clock (its start, and
    /// the cycles run on it), which moves the hand and the stop ramps
    /// while no SYNC comes.
    free_run: Option<(Instant, u64)>,
    /// Whether the stop after a lost master was reported.
    stop_reported: bool,
}

impl Emulator {
    /// The drives booting (their boot-up messages come from the first
    /// [`Emulator::poll`]).
    pub fn new(cfg: EmuConfig) -> Result<Self, TendonError> {
        let sim = HandSim::new(
            cfg.hand.clone(),
            cfg.start,
            cfg.tendon.clone(),
            cfg.rated_torque_mnm,
            cfg.encoder_increments_per_rev,
            cfg.physics_step,
        )?;
        let mut drives: Vec<Drive> = cfg.node_ids.iter().map(|&n| Drive::new(n, &cfg)).collect();
        let pos = sim.motor_increments();
        for (d, p) in drives.iter_mut().zip(pos) {
            d.position = p;
        }
        Ok(Emulator {
            drives,
            sim,
            running: false,
            overcurrent_done: false,
            syncs: 0,
            events: vec!["booting".into()],
            free_run: None,
            stop_reported: false,
            cfg,
        })
    }

    /// The boot-up message of every drive, to a peer that just became
    /// known (in place of the first [`Emulator::poll`]'s, if not yet sent).
    pub fn announce_boot_up(&mut self, out: &mut Vec<CanFrame>) {
        if self.events.first().is_some_and(|e| e == "booting") {
            self.events.remove(0);
        }
        out.extend(
            self.drives
                .iter()
                .map(|d| nmt::heartbeat_frame(d.node, NmtState::BootUp)),
        );
    }

    fn period(&self) -> f64 {
        match self.drives[0].cycle_period_us {
            0 => self.cfg.default_period.as_secs_f64(),
            us => f64::from(us) * 1e-6,
        }
    }

    /// Handles one frame from the master; replies go to `out`.
    pub fn on_frame(&mut self, f: &CanFrame, now: Instant, out: &mut Vec<CanFrame>) {
        if f.kind() == FrameKind::Remote {
            for d in &mut self.drives {
                if nmt::is_guard_request(f, d.node) {
                    out.push(nmt::guard_reply(d.node, d.nmt, d.guard_toggle));
                    d.guard_toggle = !d.guard_toggle;
                    d.guard_seen = Some(now);
                    if d.guard_tripped {
                        d.guard_tripped = false;
                        self.events
                            .push(format!("node {}: node guarding back", d.node));
                    }
                }
            }
            return;
        }
        let Some(id) = f.cob_id() else { return };
        if let Some((c, target)) = nmt::parse_command(f) {
            for d in &mut self.drives {
                if target == 0 || target == d.node {
                    d.nmt_command(c, &self.cfg, out);
                }
            }
            let pos = self.sim.motor_increments();
            for (d, p) in self.drives.iter_mut().zip(pos) {
                d.position = p;
            }
            return;
        }
        if id == cob::SYNC && f.payload().len() <= 1 {
            self.on_sync(now, out);
            return;
        }
        let events = &mut self.events;
        for d in &mut self.drives {
            if let Some((node, _)) = nmt::parse_heartbeat(f) {
                if d.consumer != 0 && u32::from(node) == (d.consumer >> 16) & 0x7F {
                    d.master_seen = Some(now);
                    if d.hb_tripped {
                        d.hb_tripped = false;
                        events.push(format!("node {}: master heartbeat back", d.node));
                    }
                }
                continue;
            }
            if d.nmt == NmtState::Stopped {
                continue;
            }
            if id == cob::SDO_RX + u16::from(d.node) {
                d.sdo_frame(f, now, out, events);
            } else if d.nmt == NmtState::Operational
                && d.rpdo.valid()
                && u32::from(id) == d.rpdo.cob_id & 0x7FF
            {
                d.rpdo_data(f.payload(), out, events);
            }
        }
    }

    /// One cycle of the drives and the hand: the hand moves `period` under
    /// the torques applied, then the stop ramps advance.
    fn advance_cycle(&mut self) {
        let period = self.period();
        if self.running {
            let torques: [i16; MOTORS] = std::array::from_fn(|k| self.drives[k].torque_actual);
            self.sim.advance(&torques, period);
            if let Some(e) = self.sim.lost() {
                let since = self.free_run.map_or(String::new(), |(_, done)| {
                    format!(
                        " ({} cycles, {:.0} ms, after the master was lost)",
                        done + 1,
                        (done + 1) as f64 * period * 1e3
                    )
                });
                self.events.push(format!(
                    "hand at t = {:.3} s{since}: {e}; the hand stays where it was",
                    self.sim.time()
                ));
                self.running = false;
            }
        }
        for d in &mut self.drives {
            d.tick(period);
        }
    }

    fn on_sync(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        self.syncs += 1;
        // The master's SYNC drives the hand again.
        self.free_run = None;
        self.advance_cycle();
        if let Some(oc) = self.cfg.overcurrent {
            if !self.overcurrent_done && self.running && self.sim.time() >= oc.at_s - 1e-9 {
                self.overcurrent_done = true;
                if let Some(d) = self.drives.iter_mut().find(|d| d.node == oc.node) {
                    d.fault(emcy::OVERCURRENT, 0x03, false, out);
                    self.events.push(format!(
                        "node {}: overcurrent injected at t = {:.3} s (EMCY 0x2310, Fault)",
                        oc.node,
                        self.sim.time()
                    ));
                }
            }
        }
        let pos = self.sim.motor_increments();
        let events = &mut self.events;
        for (d, p) in self.drives.iter_mut().zip(pos) {
            if d.nmt != NmtState::Operational {
                continue;
            }
            if let Some(data) = d.latched.take() {
                d.apply_rpdo(&data, events, out);
            }
            d.position = p;
        }
        if !self.running
            && self.sim.lost().is_none()
            && self
                .drives
                .iter()
                .all(|d| d.state == DriveState::OperationEnabled && d.mode == MODE_CST)
        {
            self.running = true;
            self.events
                .push("every drive enabled: the hand is released and moves".into());
        }
        for d in &mut self.drives {
            if d.nmt != NmtState::Operational || !d.tpdo.valid() {
                continue;
            }
            let send = match d.tpdo.transmission {
                // Acyclic synchronous: at the SYNC, if the data changed.
                0 => {
                    let f = d.tpdo_frame();
                    d.tpdo.last_sent.as_ref().map(|(l, _)| &l[..]) != Some(f.payload())
                }
                n @ 1..=240 => {
                    d.sync_count += 1;
                    d.sync_count % u32::from(n) == 0
                }
                _ => false,
            };
            if send {
                d.send_tpdo(now, out);
            }
        }
        self.event_tpdos(now, out);
        if self.cfg.ground_truth {
            let o = self.sim.observe();
            let truth = GroundTruth {
                time_s: self.sim.time(),
                object: o.object,
                object_rate: o.object_rate,
                d_n: o.d_n,
                d_t: o.d_t,
                lost: self.sim.lost().is_some(),
            };
            out.extend(truth.frames());
        }
    }

    /// Event-driven TPDOs (254, 255): sent when the mapped data changed,
    /// no sooner than the inhibit time after the last, and at least every
    /// event timer.
    fn event_tpdos(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        for d in &mut self.drives {
            if d.nmt == NmtState::Operational
                && d.tpdo.valid()
                && d.tpdo.transmission >= 254
                && d.event_tpdo_due(now).is_some_and(|t| t <= now)
            {
                d.send_tpdo(now, out);
            }
        }
    }

    /// Time-driven work: boot-up after start, heartbeats, the watchdog.
    pub fn poll(&mut self, now: Instant, out: &mut Vec<CanFrame>) {
        if self.events.first().is_some_and(|e| e == "booting") {
            self.events.remove(0);
            for d in &self.drives {
                out.push(nmt::heartbeat_frame(d.node, NmtState::BootUp));
            }
        }
        for d in &mut self.drives {
            if let Some(t) = d.next_heartbeat {
                if now >= t {
                    out.push(nmt::heartbeat_frame(d.node, d.nmt));
                    let p = Duration::from_millis(u64::from(d.producer_ms));
                    let next = t + p;
                    d.next_heartbeat = Some(if next <= now { now + p } else { next });
                }
            }
            let timeout = Duration::from_millis(u64::from(d.consumer & 0xFFFF));
            // In NMT Stopped (the master's orderly stop) the drive carries no
            // torque and may send no EMCY: nothing for the watchdog to do.
            let watched = d.nmt != NmtState::Stopped;
            if let Some(seen) = d.master_seen.filter(|_| watched) {
                if !d.hb_tripped
                    && !timeout.is_zero()
                    && now.saturating_duration_since(seen) > timeout
                {
                    d.hb_tripped = true;
                    d.emergency(emcy::HEARTBEAT_ERROR, 0x11, out);
                    let before = d.state;
                    d.abort_connection();
                    self.events.push(format!(
                        "node {}: master heartbeat lost (EMCY 0x8130); abort connection option {}: {before} → {}",
                        d.node, d.abort_option, d.state
                    ));
                }
            }
            if let Some(life) = d.life_time().filter(|_| watched && !d.guard_tripped) {
                if d.guard_seen
                    .is_some_and(|s| now.saturating_duration_since(s) > life)
                {
                    d.guard_tripped = true;
                    d.emergency(emcy::HEARTBEAT_ERROR, 0x11, out);
                    let before = d.state;
                    d.abort_connection();
                    self.events.push(format!(
                        "node {}: node guarding lost (EMCY 0x8130); abort connection option {}: {before} → {}",
                        d.node, d.abort_option, d.state
                    ));
                }
            }
        }
        self.free_run_to(now);
        self.event_tpdos(now, out);
    }

    /// Whether some drive lost its master (heartbeat or guarding).
    pub fn master_lost(&self) -> bool {
        self.drives.iter().any(|d| d.hb_tripped || d.guard_tripped)
    }

    /// Without SYNC after the master was lost, the drives and the hand run
    /// on their own clock, one cycle period at a time: a real hand does
    /// not wait for the master to fall.
    fn free_run_to(&mut self, now: Instant) {
        if !self.master_lost() {
            return;
        }
        let period = Duration::from_secs_f64(self.period());
        let (start, done) = *self.free_run.get_or_insert((now, 0));
        let due =
            (now.saturating_duration_since(start).as_nanos() / period.as_nanos().max(1)) as u64;
        for k in done..due {
            self.free_run = Some((start, k));
            self.advance_cycle();
            if !self.stop_reported && !self.stopping() && self.torques() == [0; MOTORS] {
                self.stop_reported = true;
                self.events.push(format!(
                    "every drive stopped {} cycles ({:.0} ms) after the master was lost: {}",
                    k + 1,
                    (k + 1) as f64 * period.as_secs_f64() * 1e3,
                    self.drives[0].state
                ));
            }
        }
        self.free_run = Some((start, due.max(done)));
        let pos = self.sim.motor_increments();
        for (d, p) in self.drives.iter_mut().zip(pos) {
            d.position = p;
        }
    }

    /// The earliest time [`Emulator::poll`] has work, if any.
    pub fn next_deadline(&self) -> Option<Instant> {
        self.drives
            .iter()
            .flat_map(|d| {
                let watched = d.nmt != NmtState::Stopped;
                let watchdog = d
                    .master_seen
                    .filter(|_| watched && !d.hb_tripped && d.consumer & 0xFFFF != 0)
                    .map(|s| s + Duration::from_millis(u64::from(d.consumer & 0xFFFF) + 1));
                let guard = d
                    .life_time()
                    .filter(|_| watched && !d.guard_tripped)
                    .and_then(|l| d.guard_seen.map(|s| s + l + Duration::from_millis(1)));
                let tpdo = (d.nmt == NmtState::Operational
                    && d.tpdo.valid()
                    && d.tpdo.transmission >= 254)
                    .then(|| d.event_tpdo_due_at())
                    .flatten();
                [d.next_heartbeat, watchdog, guard, tpdo]
            })
            .flatten()
            .chain(self.free_run.map(|(start, done)| {
                start + Duration::from_secs_f64(self.period()) * (done as u32 + 1)
            }))
            .min()
    }

    /// Messages about what happened (faults, watchdog trips, the hand),
    /// taken out.
    pub fn take_events(&mut self) -> Vec<String> {
        let keep_boot = self.events.first().is_some_and(|e| e == "booting");
        let start = usize::from(keep_boot);
        self.events.drain(start..).collect()
    }

    /// The CiA 402 state of each drive.
    pub fn drive_states(&self) -> Vec<(u8, DriveState)> {
        self.drives.iter().map(|d| (d.node, d.state)).collect()
    }

    /// The NMT state of each drive.
    pub fn nmt_states(&self) -> Vec<(u8, NmtState)> {
        self.drives.iter().map(|d| (d.node, d.nmt)).collect()
    }

    /// Whether some drive is still on a stop ramp (torque falling).
    pub fn stopping(&self) -> bool {
        self.drives.iter().any(|d| d.ramp.is_some())
    }

    /// The torque each drive applies, ‰ of its rated torque.
    pub fn torques(&self) -> [i16; MOTORS] {
        std::array::from_fn(|k| self.drives[k].torque_actual)
    }

    /// The hand.
    pub fn sim(&self) -> &HandSim {
        &self.sim
    }

    /// SYNCs received.
    pub fn syncs(&self) -> u64 {
        self.syncs
    }

    /// Whether the hand is moving (every drive was enabled, grasp held).
    pub fn running(&self) -> bool {
        self.running
    }
}

/// Decides which frames from the drives an [`EmulatorBus`] loses.
pub type DropFilter = Box<dyn FnMut(&CanFrame) -> bool + Send>;

/// The emulator behind [`CanTransport`], in memory: what the master sends
/// goes straight in, what the drives answer comes straight back. For tests
/// of the master without sockets.
pub struct EmulatorBus {
    emu: Emulator,
    rx: VecDeque<CanFrame>,
    /// Frames from the drives for which this returns true are lost.
    pub drop_filter: Option<DropFilter>,
}

impl EmulatorBus {
    /// The bus with the emulator on it.
    pub fn new(emu: Emulator) -> Self {
        EmulatorBus {
            emu,
            rx: VecDeque::new(),
            drop_filter: None,
        }
    }

    /// The emulator.
    pub fn emulator(&self) -> &Emulator {
        &self.emu
    }

    /// The emulator, to drive it directly (its clock, say).
    pub fn emulator_mut(&mut self) -> &mut Emulator {
        &mut self.emu
    }

    fn absorb(&mut self, out: Vec<CanFrame>) {
        for f in out {
            if let Some(drop) = self.drop_filter.as_mut() {
                if drop(&f) {
                    continue;
                }
            }
            self.rx.push_back(f);
        }
    }
}

impl CanTransport for EmulatorBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        // Time passed since the last call: the drives' timers first.
        let mut out = Vec::new();
        let now = Instant::now();
        self.emu.poll(now, &mut out);
        self.emu.on_frame(frame, now, &mut out);
        self.absorb(out);
        Ok(())
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            let mut out = Vec::new();
            self.emu.poll(now, &mut out);
            self.absorb(out);
            if let Some(f) = self.rx.pop_front() {
                return Ok(Some(f));
            }
            if now >= deadline {
                return Ok(None);
            }
            std::thread::sleep((deadline - now).min(Duration::from_micros(500)));
        }
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        let mut out = Vec::new();
        self.emu.poll(Instant::now(), &mut out);
        self.absorb(out);
        Ok(self.rx.pop_front())
    }
}

/// Faults of the link to inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkFaults {
    /// Probability that a frame (either way) is lost.
    pub drop_probability: f64,
    /// Delay of every frame the drives send.
    pub delay: Duration,
    /// Shuffle the frames the drives send in one go (the TPDOs of a SYNC).
    pub reorder: bool,
    /// Seed of the random choices.
    pub seed: u64,
}

impl Default for LinkFaults {
    fn default() -> Self {
        LinkFaults {
            drop_probability: 0.0,
            delay: Duration::ZERO,
            reorder: false,
            seed: 1,
        }
    }
}

struct Injector {
    faults: LinkFaults,
    rng: u64,
    delayed: VecDeque<(Instant, CanFrame)>,
    dropped: u64,
}

impl Injector {
    fn new(faults: LinkFaults) -> Self {
        Injector {
            rng: faults.seed.max(1),
            faults,
            delayed: VecDeque::new(),
            dropped: 0,
        }
    }

    /// Uniform in [0, 1) (xorshift64*).
    fn uniform(&mut self) -> f64 {
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        (self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn lose(&mut self) -> bool {
        let lost =
            self.faults.drop_probability > 0.0 && self.uniform() < self.faults.drop_probability;
        self.dropped += u64::from(lost);
        lost
    }

    fn outgoing(&mut self, mut frames: Vec<CanFrame>, now: Instant) {
        frames.retain(|_| !self.lose());
        if self.faults.reorder {
            for i in (1..frames.len()).rev() {
                let j = (self.uniform() * (i + 1) as f64) as usize;
                frames.swap(i, j.min(i));
            }
        }
        let due = now + self.faults.delay;
        self.delayed.extend(frames.into_iter().map(|f| (due, f)));
    }

    fn due(&mut self, now: Instant) -> Vec<CanFrame> {
        let mut v = Vec::new();
        while self.delayed.front().is_some_and(|(t, _)| *t <= now) {
            v.push(self.delayed.pop_front().expect("checked").1);
        }
        v
    }
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSummary {
    /// SYNCs served.
    pub syncs: u64,
    /// Frames lost on purpose.
    pub dropped: u64,
    /// Simulated time of the hand, s.
    pub sim_time: f64,
}

/// Serves the emulator on `transport` until `stop` is set or `duration`
/// has passed, printing its events to stderr.
pub fn run(
    emu: &mut Emulator,
    transport: &mut CannelloniTransport,
    faults: LinkFaults,
    stop: &AtomicBool,
    duration: Duration,
) -> Result<RunSummary, TransportError> {
    let start = Instant::now();
    let end = start + duration;
    let mut inj = Injector::new(faults);
    let mut out = Vec::new();
    // Without --peer the first boot-up messages go nowhere: the drives
    // announce themselves again to the first peer that writes.
    let mut peer_known = transport.peer().is_some();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= end {
            break;
        }
        let mut wake = (now + Duration::from_millis(20)).min(end);
        if let Some(t) = emu.next_deadline() {
            wake = wake.min(t);
        }
        if let Some((t, _)) = inj.delayed.front() {
            wake = wake.min(*t);
        }
        if let Some(f) = transport.recv_timeout(wake.saturating_duration_since(now))? {
            // Everything that came in one go, then the answers in one go.
            let mut frames = vec![f];
            while let Some(f) = transport.try_recv()? {
                frames.push(f);
            }
            if !peer_known && transport.peer().is_some() {
                peer_known = true;
                emu.announce_boot_up(&mut out);
            }
            for f in frames {
                if !inj.lose() {
                    emu.on_frame(&f, Instant::now(), &mut out);
                }
            }
        }
        let now = Instant::now();
        emu.poll(now, &mut out);
        inj.outgoing(std::mem::take(&mut out), now);
        let due = inj.due(now);
        if !due.is_empty() && transport.peer().is_some() {
            transport.send_all(&due)?;
        }
        for e in emu.take_events() {
            eprintln!("drive-emu: {e}");
        }
    }
    Ok(RunSummary {
        syncs: emu.syncs(),
        dropped: inj.dropped,
        sim_time: emu.sim().time(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn start() -> PaperStart {
        paper_start(5.0, 0.1).unwrap()
    }

    fn ms(t: Instant, ms: u64) -> Instant {
        t + Duration::from_millis(ms)
    }

    /// The emulator after its boot-up, and its frames taken.
    fn booted() -> (Emulator, Instant) {
        let mut emu = Emulator::new(EmuConfig::paper(&start())).unwrap();
        let now = Instant::now();
        emu.poll(now, &mut Vec::new());
        (emu, now)
    }

    fn write(
        emu: &mut Emulator,
        node: u8,
        index: u16,
        sub: u8,
        data: &[u8],
        t: Instant,
    ) -> CanFrame {
        let mut out = Vec::new();
        emu.on_frame(&sdo::download_request(node, index, sub, data), t, &mut out);
        assert_eq!(out.len(), 1, "one answer to {index:04X}:{sub}: {out:?}");
        out[0]
    }

    fn write_ok(emu: &mut Emulator, node: u8, index: u16, sub: u8, data: &[u8], t: Instant) {
        assert_eq!(
            write(emu, node, index, sub, data, t),
            sdo::download_reply(node, index, sub),
            "{index:04X}:{sub}"
        );
    }

    /// Node 1's TPDO1 mapped as the master maps it, with transmission type
    /// `kind`, and the node started.
    fn tpdo_of_node_1(emu: &mut Emulator, kind: u8, t: Instant) {
        let cob = 0x181u32;
        write_ok(emu, 1, 0x1800, 1, &(cob | COB_ID_INVALID).to_le_bytes(), t);
        write_ok(emu, 1, 0x1800, 2, &[kind], t);
        write_ok(emu, 1, 0x1A00, 0, &[0], t);
        for (k, e) in crate::canopen::pdo::TPDO1_MAPPING.iter().enumerate() {
            write_ok(emu, 1, 0x1A00, k as u8 + 1, &e.to_le_bytes(), t);
        }
        write_ok(emu, 1, 0x1A00, 0, &[3], t);
        write_ok(emu, 1, 0x1800, 1, &cob.to_le_bytes(), t);
        emu.on_frame(
            &nmt::command_frame(NmtCommand::Start, 1),
            t,
            &mut Vec::new(),
        );
    }

    fn tpdos(out: &[CanFrame]) -> usize {
        out.iter().filter(|f| f.cob_id() == Some(0x181)).count()
    }

    fn sync(emu: &mut Emulator, t: Instant) -> Vec<CanFrame> {
        let mut out = Vec::new();
        emu.on_frame(&crate::canopen::pdo::sync_frame(), t, &mut out);
        out
    }

    #[test]
    fn segmented_upload_of_the_device_name() {
        let (mut emu, t) = booted();
        let mut out = Vec::new();
        emu.on_frame(&sdo::upload_request(2, 0x1008, 0), t, &mut out);
        assert_eq!(out[0].payload(), &[0x41, 0x08, 0x10, 0, 14, 0, 0, 0]);
        let mut name = Vec::new();
        for toggle in [0x00u8, 0x10] {
            out.clear();
            let req = CanFrame::data(0x602, &[0x60 | toggle, 0, 0, 0, 0, 0, 0, 0]).unwrap();
            emu.on_frame(&req, t, &mut out);
            let d = out[0].payload();
            assert_eq!(d[0] & 0x10, toggle);
            name.extend_from_slice(&d[1..8 - usize::from((d[0] >> 1) & 7)]);
        }
        assert_eq!(name, DEVICE_NAME.as_bytes());
        // Segmented download of the 4-byte cycle period, then read back.
        out.clear();
        let seg = |b: [u8; 8]| CanFrame::data(0x602, &b).unwrap();
        emu.on_frame(&seg([0x21, 0x06, 0x10, 0, 4, 0, 0, 0]), t, &mut out);
        emu.on_frame(&seg([0x07, 0xA0, 0x0F, 0, 0, 0, 0, 0]), t, &mut out);
        assert_eq!(out[1].payload()[0], 0x20);
        out.clear();
        emu.on_frame(&sdo::upload_request(2, 0x1006, 0), t, &mut out);
        assert_eq!(
            out,
            vec![sdo::upload_reply(2, 0x1006, 0, &4000u32.to_le_bytes())]
        );
        // Toggle error: abort 0x05030000, nothing written.
        out.clear();
        emu.on_frame(&seg([0x21, 0x06, 0x10, 0, 4, 0, 0, 0]), t, &mut out);
        emu.on_frame(&seg([0x17, 0x10, 0x27, 0, 0, 0, 0, 0]), t, &mut out);
        assert_eq!(
            out[1],
            sdo::abort_frame(2, 0x1006, 0, sdo::ABORT_TOGGLE, false)
        );
    }

    #[test]
    fn tpdo_transmission_types() {
        let (mut emu, t) = booted();
        // Reserved and RTR-only types are refused.
        for kind in [241u8, 251, 252, 253] {
            assert_eq!(
                write(&mut emu, 1, 0x1800, 2, &[kind], t),
                sdo::abort_frame(1, 0x1800, 2, sdo::ABORT_VALUE, false),
                "type {kind}"
            );
        }
        // Every 3rd SYNC.
        tpdo_of_node_1(&mut emu, 3, t);
        let n: usize = (0..9).map(|_| tpdos(&sync(&mut emu, t))).sum();
        assert_eq!(n, 3);
        // Acyclic synchronous: at a SYNC after the data changed only.
        let (mut emu, t) = booted();
        tpdo_of_node_1(&mut emu, 0, t);
        let n: Vec<usize> = (0..4).map(|_| tpdos(&sync(&mut emu, t))).collect();
        assert_eq!(n, [1, 0, 0, 0], "the first, then nothing changed");
        write_ok(&mut emu, 1, 0x6040, 0, &0x0006u16.to_le_bytes(), t);
        let n: Vec<usize> = (0..3).map(|_| tpdos(&sync(&mut emu, t))).collect();
        assert_eq!(n, [1, 0, 0], "the statusword changed once");
        // Event-driven with a 10 ms inhibit time and a 50 ms event timer.
        let (mut emu, t) = booted();
        tpdo_of_node_1(&mut emu, 254, t);
        write_ok(&mut emu, 1, 0x1800, 3, &100u16.to_le_bytes(), t);
        write_ok(&mut emu, 1, 0x1800, 5, &50u16.to_le_bytes(), t);
        let mut out = Vec::new();
        emu.poll(t, &mut out);
        assert_eq!(tpdos(&out), 1, "sent once operational");
        out.clear();
        assert_eq!(tpdos(&sync(&mut emu, ms(t, 1))), 0, "no SYNC trigger");
        write_ok(&mut emu, 1, 0x6040, 0, &0x0006u16.to_le_bytes(), ms(t, 2));
        emu.poll(ms(t, 5), &mut out);
        assert_eq!(tpdos(&out), 0, "inhibited until 10 ms");
        emu.poll(ms(t, 10), &mut out);
        assert_eq!(tpdos(&out), 1, "the change, when the inhibit time is over");
        assert_eq!(Tpdo1::parse(&out[0]).unwrap().1.statusword & 0x6F, 0x21);
        out.clear();
        emu.poll(ms(t, 40), &mut out);
        assert_eq!(tpdos(&out), 0);
        emu.poll(ms(t, 60), &mut out);
        assert_eq!(tpdos(&out), 1, "the event timer, 50 ms after the last");
    }

    #[test]
    fn node_guarding_and_life_guarding() {
        let (mut emu, t) = booted();
        let rtr = CanFrame::remote(
            embedded_can::Id::Standard(embedded_can::StandardId::new(0x704).unwrap()),
            1,
        )
        .unwrap();
        let mut out = Vec::new();
        for _ in 0..2 {
            emu.on_frame(&rtr, t, &mut out);
        }
        emu.on_frame(&nmt::command_frame(NmtCommand::Start, 4), t, &mut out);
        emu.on_frame(&rtr, t, &mut out);
        let b: Vec<u8> = out.iter().map(|f| f.payload()[0]).collect();
        assert!(out.iter().all(|f| f.cob_id() == Some(0x704)));
        assert_eq!(
            b,
            [0x7F, 0xFF, 0x05],
            "state with the alternating toggle bit"
        );
        // Life guarding: 10 ms × 3; the request stops.
        write_ok(&mut emu, 4, 0x100C, 0, &10u16.to_le_bytes(), t);
        write_ok(&mut emu, 4, 0x100D, 0, &[3], t);
        emu.on_frame(&rtr, t, &mut Vec::new());
        out.clear();
        emu.poll(ms(t, 30), &mut out);
        assert!(out.iter().all(|f| Emergency::parse(f).is_none()));
        emu.poll(ms(t, 32), &mut out);
        let e: Vec<Emergency> = out.iter().filter_map(Emergency::parse).collect();
        assert_eq!(e.len(), 1);
        assert_eq!((e[0].node, e[0].code), (4, emcy::HEARTBEAT_ERROR));
    }

    #[test]
    fn a_fault_reset_sends_emcy_0000() {
        let (mut emu, t) = booted();
        // Heartbeat consumer of node 0x7F, 100 ms, fault on loss.
        write_ok(
            &mut emu,
            5,
            0x1016,
            1,
            &(0x7Fu32 << 16 | 100).to_le_bytes(),
            t,
        );
        write_ok(&mut emu, 5, 0x6007, 0, &1i16.to_le_bytes(), t);
        emu.on_frame(
            &nmt::heartbeat_frame(0x7F, NmtState::Operational),
            t,
            &mut Vec::new(),
        );
        let mut out = Vec::new();
        emu.poll(ms(t, 150), &mut out);
        assert_eq!(emu.drive_states()[4].1, DriveState::Fault);
        assert!(out
            .iter()
            .filter_map(Emergency::parse)
            .all(|e| e.code == emcy::HEARTBEAT_ERROR));
        emu.on_frame(
            &nmt::heartbeat_frame(0x7F, NmtState::Operational),
            ms(t, 160),
            &mut out,
        );
        out.clear();
        emu.on_frame(
            &sdo::download_request(5, 0x6040, 0, &0x0080u16.to_le_bytes()),
            ms(t, 160),
            &mut out,
        );
        let e: Vec<Emergency> = out.iter().filter_map(Emergency::parse).collect();
        assert_eq!(
            e,
            [Emergency {
                node: 5,
                code: 0x0000,
                register: 0,
                vendor: [0; 5]
            }]
        );
        assert_eq!(emu.drive_states()[4].1, DriveState::SwitchOnDisabled);
    }

    #[test]
    fn boots_and_serves_sdo() {
        let mut emu = Emulator::new(EmuConfig::paper(&start())).unwrap();
        let now = Instant::now();
        let mut out = Vec::new();
        emu.poll(now, &mut out);
        assert_eq!(out.len(), 8, "eight boot-up messages");
        assert_eq!(out[2], nmt::heartbeat_frame(3, NmtState::BootUp));
        out.clear();
        emu.on_frame(&sdo::upload_request(3, 0x1018, 1), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::upload_reply(
                3,
                0x1018,
                1,
                &EMULATOR_VENDOR_ID.to_le_bytes()
            )]
        );
        out.clear();
        emu.on_frame(&sdo::upload_request(3, 0x2000, 0), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::abort_frame(3, 0x2000, 0, sdo::ABORT_NO_OBJECT, false)]
        );
        out.clear();
        emu.on_frame(&sdo::download_request(3, 0x6060, 0, &[4]), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::abort_frame(3, 0x6060, 0, sdo::ABORT_VALUE, false)],
            "no torque profile mode"
        );
        out.clear();
        // Mapping entries only while the PDO is invalid and its count 0.
        emu.on_frame(
            &sdo::download_request(3, 0x1600, 1, &0x6041_0010u32.to_le_bytes()),
            now,
            &mut out,
        );
        emu.on_frame(&sdo::download_request(3, 0x1600, 0, &[1]), now, &mut out);
        assert_eq!(
            out[1],
            sdo::abort_frame(3, 0x1600, 0, sdo::ABORT_NOT_MAPPABLE, false),
            "statusword is not an RPDO object"
        );
        out.clear();
        emu.on_frame(&sdo::download_request(3, 0x6041, 0, &[0, 0]), now, &mut out);
        assert_eq!(
            out,
            vec![sdo::abort_frame(3, 0x6041, 0, sdo::ABORT_READ_ONLY, false)]
        );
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

    use crate::canopen::master::{Bus, CanopenConfig, CanopenPlant};

    /// The project's master, started against the in-memory emulator and
    /// holding the grasp for a few cycles.
    fn holding_plant(s: &PaperStart) -> CanopenPlant<EmulatorBus> {
        let mut c = CanopenConfig::new(Bus::SocketCan {
            interface: "unused".into(),
        });
        c.tendon.joint_zero = s.joint_angles;
        c.hold_torques = s.hold_torques;
        let bus = EmulatorBus::new(Emulator::new(EmuConfig::paper(s)).unwrap());
        let mut p = CanopenPlant::with_transport(c, bus).expect("start-up");
        for _ in 0..5 {
            assert_eq!(p.cycle(s.hold_torques).unwrap().flags, 0);
        }
        p
    }

    #[test]
    fn no_heartbeat_alarm_after_an_orderly_stop() {
        let s = start();
        let mut p = holding_plant(&s);
        p.shutdown().unwrap();
        let emu = p.transport_mut().emulator_mut();
        emu.take_events();
        let mut out = Vec::new();
        // Long after the 100 ms consumer time.
        emu.poll(Instant::now() + Duration::from_secs(2), &mut out);
        assert!(emu
            .nmt_states()
            .iter()
            .all(|&(_, s)| s == NmtState::Stopped));
        assert!(
            emu.drive_states()
                .iter()
                .all(|&(_, s)| s == DriveState::SwitchOnDisabled),
            "{:?}",
            emu.drive_states()
        );
        assert_eq!(
            out.iter().filter_map(Emergency::parse).count(),
            0,
            "{out:?}"
        );
        let events = emu.take_events();
        assert!(
            !events.iter().any(|e| e.contains("heartbeat lost")),
            "{events:?}"
        );
        assert!(!emu.master_lost());
    }

    /// How the emulated object fares after the master dies: cycles of the
    /// drives' own clock from the heartbeat timeout until every drive is
    /// stopped, until the grasp is lost (if it is within `horizon`
    /// cycles), and θ_o's drift meanwhile.
    #[derive(Debug)]
    struct AfterLoss {
        stopped_at: Option<u64>,
        lost_at: Option<u64>,
        drift_at_stop: f64,
        drift_max: f64,
        states: Vec<DriveState>,
    }

    /// SDO writes to every drive: (index, value bytes) of sub-index 0.
    type Writes = Vec<(u16, Vec<u8>)>;

    /// The master holds the grasp, then dies: the emulator (a copy of the
    /// one the master ran) is driven on simulated time, one cycle period
    /// per poll, with the drives' reaction set by `writes` beforehand.
    fn master_dies(writes: &[(u16, Vec<u8>)], horizon: u64) -> AfterLoss {
        let s = start();
        let p = holding_plant(&s);
        let mut emu = p.transport().emulator().clone();
        drop(p);
        let t0 = Instant::now();
        for n in 1..=8u8 {
            for (index, v) in writes {
                write_ok(&mut emu, n, *index, 0, v, t0);
            }
        }
        let period = Duration::from_millis(4);
        let mut k = 0u64;
        let mut out = Vec::new();
        while !emu.master_lost() {
            k += 1;
            assert!(k < 1000, "the watchdog never tripped");
            emu.poll(t0 + period * k as u32, &mut out);
        }
        let theta0 = emu.sim().observe().object[2];
        let mut r = AfterLoss {
            stopped_at: None,
            lost_at: None,
            drift_at_stop: 0.0,
            drift_max: 0.0,
            states: Vec::new(),
        };
        for c in 0..=horizon {
            if c > 0 {
                emu.poll(t0 + period * (k + c) as u32, &mut out);
            }
            let drift = (emu.sim().observe().object[2] - theta0).abs();
            if emu.sim().lost().is_none() {
                r.drift_max = r.drift_max.max(drift);
            } else if r.lost_at.is_none() {
                r.lost_at = Some(c);
            }
            if r.stopped_at.is_none() && !emu.stopping() && emu.torques() == [0; MOTORS] {
                r.stopped_at = Some(c);
                r.drift_at_stop = drift;
                r.states = emu.drive_states().into_iter().map(|(_, s)| s).collect();
            }
        }
        r
    }

    /// The figures of the README's table (not assertions: run with
    /// `cargo test -p hand-io --lib measure_master_loss -- --ignored --nocapture`).
    #[test]
    #[ignore = "a measurement that prints its figures"]
    fn measure_master_loss_reactions() {
        let i16b = |v: i16| v.to_le_bytes().to_vec();
        let slope = |v: u32| (0x6087u16, v.to_le_bytes().to_vec());
        let s = start();
        let p = holding_plant(&s);
        println!("hold torques, per mille: {:?}", p.targets());
        drop(p);
        let horizon = 500; // 2 s at 4 ms
        let mut cases: Vec<(String, Writes)> = vec![
            ("6007=0 no action".into(), vec![(0x6007, i16b(0))]),
            ("6007=2 disable voltage".into(), vec![(0x6007, i16b(2))]),
            (
                "6007=1 fault, 605E=0 coast".into(),
                vec![(0x6007, i16b(1)), (0x605E, i16b(0))],
            ),
            (
                "6007=1 fault, 605E=2".into(),
                vec![(0x6007, i16b(1)), (0x605E, i16b(2))],
            ),
            (
                "6007=3 quick stop, 605A=0".into(),
                vec![(0x6007, i16b(3)), (0x605A, i16b(0))],
            ),
            (
                "6007=3 quick stop, 605A=2".into(),
                vec![(0x6007, i16b(3)), (0x605A, i16b(2))],
            ),
            (
                "6007=3 quick stop, 605A=6".into(),
                vec![(0x6007, i16b(3)), (0x605A, i16b(6))],
            ),
        ];
        for v in [250u32, 500, 1000, 2000, 4000] {
            cases.push((
                format!("6007=1 fault, 605E=1, 6087={v}"),
                vec![(0x6007, i16b(1)), (0x605E, i16b(1)), slope(v)],
            ));
            for q in [1i16, 5] {
                cases.push((
                    format!("6007=3 quick stop, 605A={q}, 6087={v}"),
                    vec![(0x6007, i16b(3)), (0x605A, i16b(q)), slope(v)],
                ));
            }
            cases.push((
                format!("6007=-1 halt, 605D=1, 6087={v}"),
                vec![(0x6007, i16b(-1)), (0x605D, i16b(1)), slope(v)],
            ));
        }
        for (name, w) in cases {
            let r = master_dies(&w, horizon);
            let ms = |c: Option<u64>| {
                c.map_or(format!("> {} ms", horizon * 4), |c| format!("{} ms", c * 4))
            };
            println!(
                "{name:45} stopped {:>9}  grasp lost {:>9}  θo drift at stop {:.4}°, max while held {:.4}°  end {:?}",
                ms(r.stopped_at),
                ms(r.lost_at),
                r.drift_at_stop.to_degrees(),
                r.drift_max.to_degrees(),
                r.states.first()
            );
        }
    }

    #[test]
    fn a_dead_master_stops_every_drive_on_the_torque_ramp_and_the_grasp_outlasts_it() {
        // The master's defaults: 0x6007 = 3 (quick stop), 0x605A = 5
        // (slow-down ramp, stay in Quick stop active), 0x6087 = 1000 ‰/s.
        let r = master_dies(&[], 100);
        // The largest holding torque, 266 ‰ (motor 7), falls 4 ‰ a 4 ms
        // cycle: every drive has stopped 67 cycles after the timeout.
        assert_eq!(r.stopped_at, Some(67), "{r:?}");
        assert!(
            r.states.iter().all(|&s| s == DriveState::QuickStopActive),
            "{r:?}"
        );
        let lost = r.lost_at.expect("without torque the object falls");
        assert!(
            lost > 67,
            "the grasp holds through the ramp: lost at cycle {lost}"
        );
        // Removing the torque at once (0x605A = 6) stops at once, and loses
        // the grasp in less than half the time.
        let at_once = master_dies(&[(0x605A, 6i16.to_le_bytes().to_vec())], 100);
        assert_eq!(at_once.stopped_at, Some(0));
        let lost_at_once = at_once.lost_at.expect("the object falls");
        assert!(2 * lost_at_once < lost, "{lost_at_once} vs {lost}");
    }

    fn numbered(n: usize) -> Vec<CanFrame> {
        (0..n)
            .map(|k| CanFrame::data(0x181 + (k % 8) as u16, &(k as u32).to_le_bytes()).unwrap())
            .collect()
    }

    #[test]
    fn the_link_fault_injector_counts() {
        let t = Instant::now();
        // Drop: the share lost is the probability, seeded and repeatable.
        let run = |p: f64, seed: u64| {
            let mut inj = Injector::new(LinkFaults {
                drop_probability: p,
                seed,
                ..LinkFaults::default()
            });
            inj.outgoing(numbered(10_000), t);
            (inj.due(t).len(), inj.dropped)
        };
        let (kept, dropped) = run(0.3, 1);
        assert_eq!(kept as u64 + dropped, 10_000);
        assert!((2_700..3_300).contains(&dropped), "{dropped}");
        assert_eq!(
            run(0.3, 1),
            (kept, dropped),
            "the same seed, the same losses"
        );
        assert_ne!(run(0.3, 2), (kept, dropped));
        assert_eq!(run(0.0, 1), (10_000, 0));
        assert_eq!(run(1.0, 1), (0, 10_000));
        // Delay: nothing before it, everything in order at it.
        let mut inj = Injector::new(LinkFaults {
            delay: Duration::from_millis(5),
            ..LinkFaults::default()
        });
        inj.outgoing(numbered(8), t);
        assert!(inj.due(ms(t, 4)).is_empty());
        inj.outgoing(numbered(3), ms(t, 2));
        assert_eq!(inj.due(ms(t, 5)), numbered(8));
        assert_eq!(inj.due(ms(t, 7)), numbered(3));
        // Reorder: each batch the same frames, some batches in another order.
        let mut inj = Injector::new(LinkFaults {
            reorder: true,
            ..LinkFaults::default()
        });
        let mut shuffled = 0;
        for _ in 0..10 {
            inj.outgoing(numbered(8), t);
            let got = inj.due(t);
            let mut sorted = got.clone();
            sorted.sort_by_key(|f| f.payload()[0]);
            assert_eq!(sorted, numbered(8));
            shuffled += usize::from(got != numbered(8));
        }
        assert!(shuffled >= 5, "{shuffled} of 10 batches reordered");
    }
}
