//! The commands of `supervisor`: each one's arguments and what it does
//! with them, and what they share (the `--controller` values, the
//! configuration with its command-line overrides).

pub mod bench;
pub mod doctor;
pub mod faults;
pub mod inject;
pub mod replay;
pub mod run;
pub mod simulate;
pub mod sweep;
pub mod top;

use std::path::Path;
use std::process::ExitCode;

use clap::ValueEnum;
use hand_stack::config::{ConfigError, ControllerKind, StackConfig};

/// Exit code of a command refused before anything ran.
pub const REFUSED: u8 = ConfigError::EXIT_CODE as u8;

/// `--controller`'s values.
#[derive(Clone, Copy, ValueEnum)]
pub enum ControllerArg {
    /// The STP controller, Eqs. (8)-(10).
    Stp,
    /// The encoderless integral controller, Eq. (12).
    Integral,
}

impl From<ControllerArg> for ControllerKind {
    fn from(c: ControllerArg) -> Self {
        match c {
            ControllerArg::Stp => ControllerKind::Stp,
            ControllerArg::Integral => ControllerKind::Integral,
        }
    }
}

/// Command-line values that replace the configuration's.
#[derive(Default)]
pub struct Overrides {
    /// `--duration`.
    pub duration_s: Option<f64>,
    /// `--controller`.
    pub controller: Option<ControllerArg>,
    /// `--instance`.
    pub instance: Option<String>,
}

/// The configuration in `path` (without one, the paper's experiment) with
/// `overrides` applied, validated as a whole so an override is checked
/// like a file value. A refusal is printed and comes back as the exit code.
pub fn load_config(path: Option<&Path>, overrides: Overrides) -> Result<StackConfig, ExitCode> {
    let load = || {
        let mut cfg = StackConfig::load(path)?;
        if let Some(d) = overrides.duration_s {
            cfg.supervisor.duration_s = d;
        }
        if let Some(i) = overrides.instance {
            cfg.supervisor.instance = i;
        }
        if let Some(c) = overrides.controller {
            cfg.controller.kind = c.into();
        }
        cfg.validate()?;
        Ok::<_, ConfigError>(cfg)
    };
    load().map_err(|e| {
        eprintln!("supervisor: {e}");
        ExitCode::from(REFUSED)
    })
}
