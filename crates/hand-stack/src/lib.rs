//! What every process of the hand stack shares.
//!
//! - [`config`]: the one configuration file, `stack.toml`, in the units
//!   people write, its checks (every refusal names the field, the value
//!   and what would be accepted) and its conversion into the SI types of
//!   the model, the controllers and the camera; [`config::canopen`] is its
//!   hardware section.
//! - [`closed_loop`] and [`camera`]: the closed loop's parts built from one
//!   configuration, used alike by the one-process simulation and by the
//!   three processes, so that lockstep reproduces it bit for bit;
//!   [`convert`] maps them to and from the bus samples.
//! - [`child`]: how the supervisor and its children talk (the `READY`,
//!   `start` and `DONE` lines) and what every child does around its loop;
//!   [`signals`] and [`alloc`] are the runtime pieces it uses.

pub mod alloc;
pub mod camera;
pub mod child;
pub mod closed_loop;
pub mod config;
pub mod convert;
pub mod delay_margins;
pub mod episodes;
pub mod faults;
pub mod hold;
pub mod in_process;
pub mod prediction;
pub mod signals;
