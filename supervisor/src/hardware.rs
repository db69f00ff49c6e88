//! The drive emulator that `supervisor run --start-emulator` starts: the
//! `drive-emu` binary on a free loopback port, stopped with the run.

use std::io::{BufRead, BufReader};
use std::net::SocketAddr;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::time::Duration;

/// The `drive-emu` binary: beside the supervisor's executable, or in
/// `$HAND_STACK_BIN_DIR`.
pub fn emulator_binary() -> Result<PathBuf, String> {
    let dir = match std::env::var_os(crate::run::BIN_DIR_ENV) {
        Some(d) => PathBuf::from(d),
        None => std::env::current_exe()
            .map_err(|e| format!("cannot find the supervisor's own executable: {e}"))?
            .parent()
            .map(std::path::Path::to_path_buf)
            .unwrap_or_default(),
    };
    let path = dir.join("drive-emu");
    if !path.is_file() {
        return Err(format!(
            "the drive emulator {} is missing; build it with `cargo build --workspace --bins` \
             (it is a binary of the hand-io package, which `cargo build -p supervisor` does not build)",
            path.display()
        ));
    }
    Ok(path)
}

/// A `drive-emu` process on a free loopback port, stopped (SIGTERM, then
/// reaped) when dropped.
pub struct DriveEmulator {
    child: Child,
    addr: SocketAddr,
}

impl DriveEmulator {
    /// Starts the emulator for at most `duration` (it stops by itself
    /// after it, should this process die without stopping it), with
    /// `extra` arguments (fault injection). Its events go to this
    /// process's stderr, each line prefixed `drive-emu:`.
    pub fn start(duration: Duration, extra: &[String]) -> Result<Self, String> {
        let bin = emulator_binary()?;
        let mut child = Command::new(&bin)
            .args(["--listen", "127.0.0.1:0", "--duration-s"])
            .arg(format!(
                "{:.3}",
                duration.as_secs_f64().clamp(1.0, 86_400.0)
            ))
            .args(extra)
            .stdin(Stdio::null())
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .map_err(|e| format!("cannot start {}: {e}", bin.display()))?;
        let mut line = String::new();
        let read = BufReader::new(child.stdout.take().expect("piped")).read_line(&mut line);
        let addr = read
            .ok()
            .and_then(|_| line.trim().strip_prefix("drive-emu: listening on "))
            .and_then(|a| a.parse().ok());
        match addr {
            Some(addr) => Ok(DriveEmulator { child, addr }),
            None => {
                let _ = child.kill();
                let status = child.wait().map(|s| s.to_string()).unwrap_or_default();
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
        self.child.id()
    }
}

impl Drop for DriveEmulator {
    fn drop(&mut self) {
        // SAFETY: signalling our own, not yet reaped child by its pid.
        unsafe { libc::kill(self.child.id() as libc::pid_t, libc::SIGTERM) };
        let _ = self.child.wait();
    }
}
