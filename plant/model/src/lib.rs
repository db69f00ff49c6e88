//! The simulated hand of Inoue, Takizawa and Hirai (`docs/model.md`):
//! kinematics, the soft-fingertip contact, the
//! constrained dynamics in reduced form ([`model`]) and in KKT form
//! ([`kkt`]), the RK4 integrator and the initial grasp ([`grasp`]).
pub mod grasp;
pub mod kkt;
pub mod model;
pub mod params;

pub use grasp::{
    equilibrium, initial_grasp, integral_static_gain, stp_static_gain, GraspError, GraspSetpoints,
    Holding, InitialGrasp,
};
pub use model::{Hand, HandState, JointTorques, ModelError, Observation};
pub use params::HandParams;
