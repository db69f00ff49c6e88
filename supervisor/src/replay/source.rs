//! Reading a recording: the topics replay needs, in their recorded order,
//! and the recorded run's configuration.

use std::path::Path;

use hand_stack::config::StackConfig;

use super::inputs::Recording;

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

/// Reads `path`.
pub fn read(path: &Path) -> Result<Recorded, SourceError> {
    Err(SourceError(format!("cannot read {} yet", path.display())))
}
