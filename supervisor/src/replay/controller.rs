//! The controller binary in its replay mode (`controller --replay --mode
//! lockstep`), one process per recorded lifetime, on a private instance of
//! its own: the supervisor presents each decision's state and estimate
//! and takes the command that answers it before presenting the next.

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{ChildStdin, Command, Stdio};
use std::sync::mpsc::{channel, Receiver, RecvTimeoutError};
use std::sync::{Arc, Mutex};
use std::time::Duration;

use hand_bus::{
    monotonic_ns, Bus, BusError, PlantState, ProcessKind, Publisher, RoleLock, Subscriber,
    TorqueCommand, VisionEstimate, WaitStrategy,
};
use hand_stack::child::{CONNECT_TIMEOUT, DONE_PREFIX, READY_PREFIX, START_PREFIX};

use super::inputs::Presentation;
use crate::process::OwnedChild;

/// How long the controller may take to answer one presented state: far
/// beyond a decision's microseconds, short enough that a hung process
/// ends the replay with a message.
const ANSWER_TIMEOUT: Duration = Duration::from_secs(10);

/// Why a lifetime could not be replayed.
#[derive(Debug, thiserror::Error)]
pub enum DriveError {
    /// The bus failed.
    #[error("{0}")]
    Bus(#[from] BusError),
    /// The process could not be started, or failed.
    #[error("{0}")]
    Controller(String),
}

/// The supervisor's side of the private instance.
struct Ports {
    states: Publisher<PlantState>,
    estimates: Publisher<VisionEstimate>,
    commands: Subscriber<TorqueCommand>,
}

impl Ports {
    fn open(bus: &Bus) -> Result<Self, BusError> {
        let names = bus.names().clone();
        let commands = bus.subscriber(&names.controller_command())?;
        // The listener exists before the controller's first notification.
        commands.wait(WaitStrategy::Block, Duration::ZERO)?;
        Ok(Self {
            states: bus.publisher(&names.plant_state())?,
            estimates: bus.publisher(&names.vision_estimate())?,
            commands,
        })
    }
}

/// One controller process and what it says.
struct Controller {
    process: OwnedChild,
    stdin: ChildStdin,
    stdout: Receiver<String>,
    stderr_tail: Arc<Mutex<VecDeque<String>>>,
}

impl Controller {
    fn start(binary: &Path, config: &Path, instance: &str) -> Result<Self, DriveError> {
        use std::os::unix::process::CommandExt;
        let mut process = OwnedChild::spawn(
            Command::new(binary)
                .arg("--config")
                .arg(config)
                .args(["--instance", instance, "--mode", "lockstep", "--replay"])
                .stdin(Stdio::piped())
                .stdout(Stdio::piped())
                .stderr(Stdio::piped())
                .process_group(0),
            libc::SIGKILL,
        )
        .map_err(|e| DriveError::Controller(format!("cannot start {}: {e}", binary.display())))?;
        let (tx, stdout) = channel();
        let out = process.take_stdout().expect("piped");
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines().map_while(Result::ok) {
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        let stderr_tail = Arc::new(Mutex::new(VecDeque::new()));
        let tail = Arc::clone(&stderr_tail);
        let err = process.take_stderr().expect("piped");
        std::thread::spawn(move || {
            for line in BufReader::new(err).lines().map_while(Result::ok) {
                let mut t = tail.lock().expect("no panic holds it");
                if t.len() == 8 {
                    t.pop_front();
                }
                t.push_back(line);
            }
        });
        let stdin = process.take_stdin().expect("piped");
        Ok(Self {
            process,
            stdin,
            stdout,
            stderr_tail,
        })
    }

    /// Waits for the protocol line starting with `prefix`.
    fn expect_line(&mut self, prefix: &str, timeout: Duration) -> Result<(), DriveError> {
        let deadline = monotonic_ns() + timeout.as_nanos() as u64;
        loop {
            let left = deadline.saturating_sub(monotonic_ns());
            match self.stdout.recv_timeout(Duration::from_nanos(left)) {
                Ok(line) if line.starts_with(prefix) => return Ok(()),
                Ok(_) => {}
                Err(RecvTimeoutError::Timeout) => {
                    return Err(self.failed(&format!("said no {}within {timeout:?}", prefix)))
                }
                Err(RecvTimeoutError::Disconnected) => {
                    return Err(self.failed(&format!("ended before its {}line", prefix)))
                }
            }
        }
    }

    /// The error for a controller that `what`, with its exit and stderr.
    fn failed(&mut self, what: &str) -> DriveError {
        let status = self.process.try_wait().ok().flatten();
        let tail = self.stderr_tail.lock().expect("no panic holds it");
        DriveError::Controller(format!(
            "the replayed controller {what}{}{}",
            status.map(|s| format!(" (exit: {s})")).unwrap_or_default(),
            if tail.is_empty() {
                String::new()
            } else {
                format!("; its stderr: {}", Vec::from(tail.clone()).join(" | "))
            }
        ))
    }
}

/// The commands a fresh controller process sends for `lifetime`'s
/// presentations, one for each, in order, on the private `instance`.
pub fn replay_lifetime(
    binary: &Path,
    config: &Path,
    instance: &str,
    lifetime: &[Presentation],
) -> Result<Vec<TorqueCommand>, DriveError> {
    let _lock = RoleLock::acquire(instance, ProcessKind::Supervisor.as_str())?;
    let bus = Bus::open(instance, "replay")?;
    let ports = Ports::open(&bus)?;
    let mut controller = Controller::start(binary, config, instance)?;
    controller.expect_line(READY_PREFIX, CONNECT_TIMEOUT + Duration::from_secs(5))?;
    writeln!(controller.stdin, "{START_PREFIX}0")
        .and_then(|()| controller.stdin.flush())
        .map_err(|e| controller.failed(&format!("took no start line ({e})")))?;
    let mut commands = Vec::with_capacity(lifetime.len());
    for p in lifetime {
        ports.estimates.publish(p.estimate)?;
        ports.states.publish(p.state)?;
        commands.push(answer(&ports, &mut controller, p.state.seq)?);
    }
    let last = lifetime.last().map_or(0, |p| p.state.seq);
    ports.states.publish(PlantState {
        seq: last + 1,
        flags: PlantState::STOPPING,
        ..Default::default()
    })?;
    controller.expect_line(DONE_PREFIX, ANSWER_TIMEOUT)?;
    let status = controller
        .process
        .wait()
        .map_err(|e| DriveError::Controller(format!("waiting for the controller: {e}")))?;
    if !status.success() {
        return Err(controller.failed("failed after its report"));
    }
    Ok(commands)
}

/// The command answering state `k`.
fn answer(ports: &Ports, controller: &mut Controller, k: u64) -> Result<TorqueCommand, DriveError> {
    let deadline = monotonic_ns() + ANSWER_TIMEOUT.as_nanos() as u64;
    loop {
        if let Some(c) = ports
            .commands
            .wait_receive(WaitStrategy::Block, Duration::from_millis(100))?
        {
            if c.answers_state_seq == k {
                return Ok(c);
            }
            return Err(controller.failed(&format!(
                "answered state {} when shown state {k}",
                c.answers_state_seq
            )));
        }
        if monotonic_ns() > deadline || controller.process.try_wait().ok().flatten().is_some() {
            return Err(controller.failed(&format!("did not answer state {k}")));
        }
    }
}
