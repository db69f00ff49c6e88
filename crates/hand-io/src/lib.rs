//! Hardware I/O of the hand: what stands in for the simulated plant when
//! real motor drives are connected.
//!
//! - [`tendon`]: joint torques → wire tensions → motor torques, and motor
//!   positions → joint angles, by the configurable moment-arm geometry of
//!   the paper's antagonistic wire pairs (Fig. 5, Eq. (12)).
//! - [`can`]: the CAN frame and the [`can::CanTransport`] trait; two
//!   transports implement it: [`cannelloni`] (CAN over UDP, for gateways
//!   and the emulator) and, with the `socketcan` feature, `socketcan`.
//! - [`canopen`]: NMT, SDO, PDO, EMCY and the CiA 402 state machine as pure
//!   codecs, and the master ([`canopen::master::CanopenPlant`]) that runs 8
//!   drives in cyclic synchronous torque mode with its safety checks.
//! - [`emu`]: 8 emulated CiA 402 drives backed by the simulated hand (the
//!   `drive-emu` binary serves them over cannelloni).
//! - [`truth`]: the emulator's ground truth (the simulated object's pose),
//!   offered on extended CAN identifiers that no CANopen node uses.
//!
//! The plant process uses [`CanopenPlant`] as a drop-in for the simulated
//! plant: `CanopenPlant::connect(cfg)` once, then `cycle(joint_torques)`
//! per sample, returning [`JointReadings`] (angles, rates, flags).

pub mod can;
pub mod cannelloni;
pub mod canopen;
pub mod emu;
#[cfg(feature = "socketcan")]
pub mod socketcan;
pub mod tendon;
pub mod truth;

pub use can::{CanFrame, CanTransport, TransportError};
pub use canopen::master::{
    flags, Bus, CanopenConfig, CanopenError, CanopenPlant, DriveStatus, Identity, JointReadings,
    StopReason,
};
pub use tendon::{TendonConfig, TendonMap};
