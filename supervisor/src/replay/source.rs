//! Reading a recording: the topics replay needs from `run.mcap`, through
//! the recording's own format (`crate::record::format`), and the recorded
//! run's configuration, `config.toml` beside it.

use std::path::Path;

use hand_stack::config::StackConfig;

use super::inputs::Recording;
use crate::record::format::{CONTROLLER_COMMAND, PLANT_STATE, VISION_ESTIMATE};

/// A recording as replay takes it.
pub struct Recorded {
    /// States, estimates, commands.
    pub topics: Recording,
    /// The configuration the run ran.
    pub config: StackConfig,
}

/// Why a recording cannot be read.
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
pub struct SourceError(String);

/// Reads `path` (a run's `run.mcap`) and the `config.toml` beside it. The
/// commands come in the order of their publication (the log time; the
/// file's order where it is the same).
pub fn read(path: &Path) -> Result<Recorded, SourceError> {
    let bad = |what: String| SourceError(format!("{}: {what}", path.display()));
    let bytes = std::fs::read(path).map_err(|e| bad(format!("cannot be read ({e})")))?;
    let stream = mcap::MessageStream::new(&bytes)
        .map_err(|e| bad(format!("is not an MCAP recording ({e})")))?;
    let mut topics = Recording::default();
    let mut commands = Vec::new();
    for message in stream {
        let m = message.map_err(|e| bad(format!("is corrupt or not an MCAP recording ({e})")))?;
        let broken = |e: crate::record::format::DecodeError| {
            bad(format!(
                "message on {} at {} ns: {e}",
                m.channel.topic, m.log_time
            ))
        };
        if let Some(s) = PLANT_STATE.decode(&m) {
            topics.states.push(s.map_err(broken)?.sample);
        } else if let Some(e) = VISION_ESTIMATE.decode(&m) {
            topics.estimates.push(e.map_err(broken)?.sample);
        } else if let Some(c) = CONTROLLER_COMMAND.decode(&m) {
            let c = c.map_err(broken)?;
            commands.push((c.publish_time_ns, c.sample));
        }
    }
    commands.sort_by_key(|(t, _)| *t);
    topics.commands = commands.into_iter().map(|(_, c)| c).collect();
    let config_path = path.with_file_name("config.toml");
    let config = StackConfig::load(Some(&config_path)).map_err(|e| {
        SourceError(format!(
            "the recorded run's configuration, {} beside the recording, cannot be used: {e}",
            config_path.display()
        ))
    })?;
    Ok(Recorded { topics, config })
}
