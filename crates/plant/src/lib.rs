//! The simulated hand (see `PHYSICS.md` in the shared folder).
pub mod params;
pub use params::{HandParams, DEG};
