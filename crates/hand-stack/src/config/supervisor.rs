//! `[supervisor]`: the run's length, the children's liveness and the
//! instance name that keeps two stacks on one machine apart.

use serde::{Deserialize, Serialize};

use crate::config::check::{int_range, range, ConfigError};

/// `[supervisor]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SupervisorConfig {
    /// Simulated (lockstep) or wall-clock (real-time) length of a run, s.
    /// 21 s covers the paper's five levels.
    pub duration_s: f64,
    /// A child that publishes nothing for this long is reported silent (an
    /// episode in the report; it is not killed for being slow), ms.
    pub heartbeat_timeout_ms: f64,
    /// Prefix of every service name, so two stacks on one machine never see
    /// each other.
    pub instance: String,
    /// What the supervisor does when the controller or vision exits during
    /// a run: `restart` it (the plant holds the hand meanwhile) or `stop`
    /// the run. A plant that exits always ends the run.
    pub on_child_failure: OnChildFailure,
    /// At most this many restarts of one process within
    /// `restart_window_s`; one more ends the run.
    pub max_restarts: u32,
    /// The window of `max_restarts`, s.
    pub restart_window_s: f64,
}

impl Default for SupervisorConfig {
    fn default() -> Self {
        Self {
            duration_s: 21.0,
            heartbeat_timeout_ms: 500.0,
            instance: "hand".to_string(),
            on_child_failure: OnChildFailure::Restart,
            max_restarts: 5,
            restart_window_s: 60.0,
        }
    }
}

/// `[supervisor] on_child_failure`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum OnChildFailure {
    /// Start the process again.
    #[default]
    Restart,
    /// End the run.
    Stop,
}

impl SupervisorConfig {
    /// Checks the run, which must last at least one `control_period_ms`
    /// (the plant's), the heartbeat and the instance name.
    pub fn validate(&self, control_period_ms: f64) -> Result<(), ConfigError> {
        // A run keeps its rows for the plot (about 150 bytes a sample): a day at
        // 1 kHz is 13 GB, the most a single run may hold.
        range(
            "supervisor.duration_s",
            self.duration_s,
            1e-3,
            86_400.0,
            "s",
        )?;
        if self.duration_s < control_period_ms * 1e-3 {
            return Err(ConfigError::invalid(
                "supervisor.duration_s",
                self.duration_s,
                "is shorter than one control period",
                format!("at least plant.control_period_ms = {control_period_ms} ms"),
            ));
        }
        range(
            "supervisor.heartbeat_timeout_ms",
            self.heartbeat_timeout_ms,
            1.0,
            600_000.0,
            "ms",
        )?;
        int_range(
            "supervisor.max_restarts",
            self.max_restarts.into(),
            0,
            1000,
            "restarts",
        )?;
        range(
            "supervisor.restart_window_s",
            self.restart_window_s,
            1e-3,
            86_400.0,
            "s",
        )?;
        let ok = !self.instance.is_empty()
            && self.instance.len() <= 64
            && self
                .instance
                .chars()
                .all(|c| c.is_ascii_alphanumeric() || c == '-' || c == '_');
        if !ok {
            return Err(ConfigError::invalid(
                "supervisor.instance",
                format!("{:?}", self.instance),
                "is not a usable service-name prefix",
                "1 to 64 characters from A-Z, a-z, 0-9, '-' and '_'",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_run_shorter_than_one_control_period_is_refused() {
        let s = SupervisorConfig {
            duration_s: 0.002,
            ..SupervisorConfig::default()
        };
        s.validate(1.0).unwrap();
        assert_eq!(
            s.validate(4.0).unwrap_err().to_string(),
            "invalid configuration: supervisor.duration_s = 0.002 is shorter than one control period; accepted: at least plant.control_period_ms = 4 ms"
        );
    }
}
