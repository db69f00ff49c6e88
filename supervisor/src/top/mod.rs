//! `supervisor top`: a live view of a running stack.
//!
//! The viewer is a reader: it subscribes to the supervisor's aggregates
//! (`<instance>/supervisor/aggregates`, once a second), the plant's state
//! and the controller's command, and polls them with `receive_latest` —
//! it never creates an event listener, so no process of the stack ever
//! notifies it. Its only output is the camera-timing request that
//! `supervisor inject` sends ([`crate::inject`]), on a key.
//!
//! `text` formats the figures (shared by `--once` and the screen), `trace`
//! keeps the scrolling charts' points, `view` draws a frame with ratatui,
//! `app` runs the terminal: poll, draw, keys.

pub mod app;
pub mod text;
pub mod trace;
pub mod view;

use std::path::Path;
use std::time::{Duration, Instant};

use hand_bus::{Bus, BusError, PlantState, StackAggregates, Subscriber, TorqueCommand};

/// How long a viewer looks for the stack before it says none runs.
pub const DISCOVERY_TIMEOUT: Duration = Duration::from_millis(1500);

/// The stack's topics, as a viewer reads them.
pub struct Source {
    /// The instance name.
    pub instance: String,
    aggregates: Subscriber<StackAggregates>,
    states: Subscriber<PlantState>,
    commands: Subscriber<TorqueCommand>,
    _bus: Bus,
}

/// What one poll found: the newest of each topic, if any came.
#[derive(Debug, Clone, Copy, Default)]
pub struct Polled {
    /// The newest aggregates.
    pub aggregates: Option<StackAggregates>,
    /// The newest plant state.
    pub state: Option<PlantState>,
    /// The newest command.
    pub command: Option<TorqueCommand>,
}

impl Source {
    /// Joins stack `instance` as a reader.
    pub fn open(instance: &str) -> Result<Self, BusError> {
        let bus = Bus::open(instance, "top")?;
        let n = bus.names().clone();
        Ok(Self {
            instance: instance.to_owned(),
            aggregates: bus.subscriber(&n.supervisor_aggregates())?,
            states: bus.subscriber(&n.plant_state())?,
            commands: bus.subscriber(&n.controller_command())?,
            _bus: bus,
        })
    }

    /// Whether a supervisor publishes the aggregates.
    pub fn stack_present(&self) -> bool {
        self.aggregates.publisher_count() > 0
    }

    /// The newest sample of each topic since the last poll.
    pub fn poll(&self) -> Result<Polled, BusError> {
        Ok(Polled {
            aggregates: self.aggregates.receive_latest()?,
            state: self.states.receive_latest()?,
            command: self.commands.receive_latest()?,
        })
    }

    /// Waits up to `timeout` for a supervisor and its first snapshot.
    /// `Ok(None)`: no stack of that name runs.
    pub fn first_snapshot(&self, timeout: Duration) -> Result<Option<StackAggregates>, BusError> {
        let until = Instant::now() + timeout;
        loop {
            if let Some(a) = self.aggregates.receive_latest()? {
                return Ok(Some(a));
            }
            if Instant::now() >= until {
                return Ok(None);
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }
}

/// The message for a stack that does not run.
pub fn no_stack_message(instance: &str) -> String {
    format!(
        "no stack named {instance} is running (nothing publishes {instance}/supervisor/aggregates); \
         start one with `supervisor run --instance {instance}`, or check the name"
    )
}

/// The measured critical delay of `controller` (`stp`, `integral`) in a
/// sweep's `DIR/critical.json` (`supervisor sweep --find-critical`).
pub fn measured_critical_delay_ms(study: &Path, controller: &str) -> Result<Option<f64>, String> {
    let path = study.join("critical.json");
    let text = std::fs::read_to_string(&path).map_err(|e| {
        format!(
            "cannot read {} ({e}): give --study the directory of a `supervisor sweep --find-critical` run",
            path.display()
        )
    })?;
    let v: serde_json::Value = serde_json::from_str(&text)
        .map_err(|e| format!("{} is not a sweep's critical.json: {e}", path.display()))?;
    Ok(v["controllers"].as_array().and_then(|cs| {
        cs.iter()
            .find(|c| c["controller"] == controller)
            .and_then(|c| c["measured_critical_delay_ms"].as_f64())
    }))
}

/// `top --once`: one snapshot as text, or `Err` with the reason when no
/// stack runs. Waits up to `wait` (at least [`DISCOVERY_TIMEOUT`]) for the
/// supervisor, and, when it runs, for its next once-a-second snapshot.
pub fn once(instance: &str, study: Option<&Path>, wait: Duration) -> Result<String, String> {
    let source = Source::open(instance).map_err(|e| e.to_string())?;
    let wait = wait.max(DISCOVERY_TIMEOUT);
    let until = Instant::now() + wait;
    while !source.stack_present() {
        if Instant::now() >= until {
            return Err(no_stack_message(instance));
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let left = until.saturating_duration_since(Instant::now());
    let a = source
        .first_snapshot(left.max(crate::run::PUBLISH_PERIOD * 2))
        .map_err(|e| e.to_string())?
        .ok_or_else(|| no_stack_message(instance))?;
    let measured = match study {
        Some(dir) => measured_critical_delay_ms(dir, text::controller_text(&a))?,
        None => None,
    };
    Ok(text::snapshot_text(instance, &a, measured))
}
