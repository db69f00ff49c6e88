//! The drive emulator that `supervisor run --start-emulator` starts: the
//! `drive-emu` binary on a free loopback port, stopped with the run.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::Duration;

use crate::process::{sibling_binary, BinaryNotFound, OwnedChild};
use hand_stack::config::StackConfig;

/// The `drive-emu` binary: beside the supervisor's executable, or in
/// `$HAND_STACK_BIN_DIR`.
pub fn emulator_binary() -> Result<PathBuf, String> {
    sibling_binary("drive-emu").map_err(|e| match e {
        BinaryNotFound::NoOwnPath(e) => {
            format!("cannot find the supervisor's own executable: {e}")
        }
        BinaryNotFound::Missing { path, .. } => format!(
            "the drive emulator {} is missing; build it with `cargo build --workspace --bins` \
             (it is a binary of the hand-io package, which `cargo build -p supervisor` does not build)",
            path.display()
        ),
    })
}

/// A `drive-emu` process on a free loopback port, stopped (SIGTERM, then
/// reaped) when dropped.
pub struct DriveEmulator {
    child: OwnedChild,
    addr: SocketAddr,
}

impl DriveEmulator {
    /// Starts the emulator for at most `duration` (it stops by itself
    /// after it, should this process die without stopping it), simulating
    /// the hand and drives of `config` (the run's effective configuration,
    /// handed over in a file it reads at start), with `extra` arguments
    /// (fault injection). Its events go to this process's stderr, each
    /// line prefixed `drive-emu:`.
    pub fn start(
        duration: Duration,
        extra: &[String],
        config: &StackConfig,
    ) -> Result<Self, String> {
        let bin = emulator_binary()?;
        let config_file = ConfigFile::write(config)?;
        let mut child = OwnedChild::spawn(
            Command::new(&bin)
                .args(["--listen", "127.0.0.1:0", "--config"])
                .arg(config_file.path())
                .arg("--duration-s")
                .arg(format!(
                    "{:.3}",
                    duration.as_secs_f64().clamp(1.0, 86_400.0)
                ))
                .args(extra)
                .stdin(Stdio::null())
                .stdout(Stdio::piped())
                .stderr(Stdio::inherit()),
            libc::SIGTERM,
        )
        .map_err(|e| format!("cannot start {}: {e}", bin.display()))?;
        let mut line = String::new();
        // Read once it listens: the file can go.
        let read = BufReader::new(child.take_stdout().expect("piped")).read_line(&mut line);
        drop(config_file);
        let addr = read
            .ok()
            .and_then(|_| line.trim().strip_prefix("drive-emu: listening on "))
            .and_then(|a| a.parse().ok());
        match addr {
            Some(addr) => Ok(DriveEmulator { child, addr }),
            None => {
                let status = child.kill().map(|s| s.to_string()).unwrap_or_default();
                Err(format!(
                    "the drive emulator did not start ({status}; its message is above); \
                     first line {line:?}"
                ))
            }
        }
    }

    /// Its UDP address.
    pub fn addr(&self) -> SocketAddr {
        self.addr
    }

    /// Its pid.
    pub fn pid(&self) -> u32 {
        self.child.pid()
    }
}

/// The effective configuration in a private temporary file, removed when
/// dropped. `tempfile` creates it exclusively under a random name (mode
/// 0600), so that nobody can plant a symlink or a file of their own there.
struct ConfigFile(tempfile::NamedTempFile);

impl ConfigFile {
    fn write(config: &StackConfig) -> Result<Self, String> {
        use std::io::Write;
        let fail = |e: std::io::Error| {
            format!(
                "cannot write the emulator's configuration to a temporary file in {}: {e} \
                 (is it writable? set TMPDIR to a directory that is)",
                std::env::temp_dir().display()
            )
        };
        let mut file = tempfile::Builder::new()
            .prefix("drive-emu-config-")
            .suffix(".toml")
            .tempfile()
            .map_err(fail)?;
        file.write_all(config.to_toml_string().as_bytes())
            .and_then(|()| file.flush())
            .map_err(fail)?;
        Ok(ConfigFile(file))
    }

    fn path(&self) -> &Path {
        self.0.path()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_emulator_gets_the_effective_configuration_back_whole() {
        let mut cfg = StackConfig::default();
        cfg.plant.object_width_mm = 60.0;
        cfg.plant.canopen.node_ids = [11, 12, 13, 14, 15, 16, 17, 18];
        let file = ConfigFile::write(&cfg).unwrap();
        let path = file.path().to_path_buf();
        // What the emulator simulates: the plant and the controller's
        // set-points (the vision table comes back with its preset written out).
        let back = StackConfig::load(Some(&path)).unwrap();
        assert_eq!(back.plant, cfg.plant);
        assert_eq!(back.controller, cfg.controller);
        drop(file);
        assert!(!path.exists(), "removed once the emulator has read it");
    }
}
