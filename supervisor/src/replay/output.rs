//! The files a replay writes: `replay.json` (the verdict),
//! `commands.csv` (every replayed command, one row each, in the recorded
//! order) and `config.toml` (the configuration the replayed controller
//! ran), each created anew (`crate::files`).

use std::io;
use std::path::{Path, PathBuf};

use hand_bus::TorqueCommand;
use hand_stack::config::StackConfig;

use super::compare::fields;
use super::ReplayReport;
use crate::files::{create_new, write_new};

/// The replay's output directory.
pub struct OutDir {
    dir: PathBuf,
}

impl OutDir {
    /// `dir`, created if missing; refused when it is not a directory.
    pub fn create(dir: &Path) -> io::Result<Self> {
        std::fs::create_dir_all(dir).map_err(|e| {
            io::Error::new(
                e.kind(),
                format!(
                    "--out {} cannot be used ({e}); give a directory this user can write",
                    dir.display()
                ),
            )
        })?;
        Ok(Self {
            dir: dir.to_path_buf(),
        })
    }

    /// Writes `config.toml`; returns its path.
    pub fn write_config(&self, cfg: &StackConfig) -> io::Result<PathBuf> {
        let path = self.dir.join("config.toml");
        let text = format!(
            "# The configuration the replayed controller ran.\n{}",
            cfg.to_toml_string()
        );
        write_new(&path, text.as_bytes())?;
        Ok(path)
    }

    /// Writes `commands.csv` with the `csv` crate: a header of the
    /// command's field names, then one row per command, floats
    /// shortest-round-trip (they read back to the same bits).
    pub fn write_commands(&self, commands: &[TorqueCommand]) -> io::Result<()> {
        let path = self.dir.join("commands.csv");
        let mut table = csv::Writer::from_writer(create_new(&path)?);
        table.write_record(
            fields(&TorqueCommand::default())
                .iter()
                .map(|(name, _)| name),
        )?;
        for c in commands {
            table.write_record(fields(c).iter().map(|(_, v)| v.text()))?;
        }
        table.flush()
    }

    /// Writes `replay.json`.
    pub fn write_report(&self, report: &ReplayReport) -> io::Result<()> {
        let json = serde_json::to_string_pretty(report).map_err(io::Error::other)?;
        write_new(&self.dir.join("replay.json"), json.as_bytes())
    }
}
