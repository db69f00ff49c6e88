//! The frames of a running bus: NMT, heartbeats, the SYNC exchange and
//! what every received frame means for the drives' state.

use super::*;
use crate::can::{CanFrame, CanTransport};
use crate::canopen::cia402::DriveState;
use crate::canopen::emcy::Emergency;
use crate::canopen::nmt::{self, NmtCommand, NmtState};
use crate::canopen::pdo::{self, Rpdo1, Tpdo1};
use crate::tendon::{JOINTS, MOTORS};
use std::time::{Duration, Instant};

impl<T: CanTransport> CanopenPlant<T> {
    /// Broadcasts NMT command `cmd` to every node, remembered for the
    /// report of the states the drives were left in.
    pub(super) fn send_nmt(&mut self, cmd: NmtCommand) -> Result<(), CanopenError> {
        self.bus.send(&nmt::command_frame(cmd, 0))?;
        self.nmt_sent = Some(cmd);
        for d in &mut self.drives {
            d.heard_since_nmt = false;
        }
        Ok(())
    }

    pub(super) fn heartbeat_if_due(&mut self) -> Result<(), CanopenError> {
        let now = Instant::now();
        if now >= self.next_heartbeat {
            self.bus.send(&nmt::heartbeat_frame(
                self.cfg.master_node_id,
                NmtState::Operational,
            ))?;
            self.next_heartbeat += self.cfg.master_heartbeat;
            if self.next_heartbeat <= now {
                self.next_heartbeat = now + self.cfg.master_heartbeat;
            }
        }
        Ok(())
    }

    /// Waits up to `timeout` for one frame and handles it.
    pub(super) fn pump(&mut self, timeout: Duration) -> Result<(), CanopenError> {
        self.heartbeat_if_due()?;
        if let Some(f) = self
            .bus
            .recv_timeout(timeout.min(self.cfg.master_heartbeat))?
        {
            self.handle(&f, Instant::now());
        }
        Ok(())
    }

    pub(super) fn drive_index(&self, node: u8) -> Option<usize> {
        self.drives.iter().position(|d| d.node == node)
    }

    /// Handles a frame that is not an awaited SDO answer.
    pub(super) fn handle(&mut self, f: &CanFrame, now: Instant) {
        if self.truth.take(f) {
            return;
        }
        if let Some((node, t)) = Tpdo1::parse(f) {
            if let Some(k) = self.drive_index(node) {
                let d = &mut self.drives[k];
                d.statusword = t.statusword;
                d.state = DriveState::from_statusword(t.statusword);
                d.position = t.position;
                d.torque_actual = t.torque;
                d.fresh = true;
            }
        } else if let Some((node, state)) = nmt::parse_heartbeat(f) {
            if let Some(k) = self.drive_index(node) {
                self.drives[k].nmt = Some(state);
                self.drives[k].heard_since_nmt = true;
                self.drives[k].last_heartbeat = Some(now);
                if self.operating && state != NmtState::Operational {
                    self.latch(StopReason::NmtState { node, state });
                }
            }
        } else if let Some(e) = Emergency::parse(f) {
            if let Some(k) = self.drive_index(e.node) {
                self.drives[k].emergencies += 1;
                // Keep the first ones (what went wrong first), bounded: a
                // drive repeating its EMCY must not grow memory in the
                // cycle. The per-drive counters keep counting.
                if self.emergencies.len() < MAX_KEPT_EMERGENCIES {
                    self.emergencies.push(e);
                }
                if self.operating && !e.is_reset() {
                    self.latch(StopReason::Emergency(e));
                }
            }
        }
    }

    pub(super) fn latch(&mut self, reason: StopReason) {
        if self.stop.is_none() {
            self.stop = Some(reason);
        }
    }

    pub(super) fn set_targets(&mut self, u: &[f64; JOINTS]) -> bool {
        let t = self.map.tensions(u);
        let tm = self.map.motor_torques(&t.tension);
        for k in 0..MOTORS {
            let rated = f64::from(self.drives[k].rated_torque_mnm.max(1));
            let pm = (tm[k] * 1e6 / rated).round();
            self.targets[k] = pm.clamp(f64::from(i16::MIN), f64::from(i16::MAX)) as i16;
        }
        t.saturated()
    }

    /// RPDOs, SYNC, and the TPDOs of that SYNC (or the timeout). Returns
    /// whether every TPDO came.
    pub(super) fn sync_exchange(&mut self) -> Result<bool, CanopenError> {
        // The RPDOs, then the SYNC; built on the stack (this is the cycle).
        let frames: [CanFrame; MOTORS + 1] = std::array::from_fn(|k| match self.drives.get(k) {
            Some(d) => Rpdo1 {
                controlword: self.controlwords[k],
                target_torque: self.targets[k],
            }
            .frame(d.node),
            None => pdo::sync_frame(),
        });
        // A TPDO of the previous SYNC that came after that cycle's drain
        // must be taken now, as the previous reading: left in the queue it
        // would pass for this SYNC's and the readings would lag a cycle.
        self.drain_pending()?;
        for d in &mut self.drives {
            d.fresh = false;
        }
        self.bus.send_all(&frames)?;
        self.syncs += 1;
        let deadline = Instant::now() + self.cfg.tpdo_timeout;
        while !self.drives.iter().all(|d| d.fresh) {
            let now = Instant::now();
            if now >= deadline {
                break;
            }
            self.heartbeat_if_due()?;
            if let Some(f) = self
                .bus
                .recv_timeout((deadline - now).min(self.cfg.master_heartbeat))?
            {
                self.handle(&f, Instant::now());
            }
        }
        // Whatever else already arrived (an EMCY right behind a TPDO).
        self.drain_pending()?;
        self.heartbeat_if_due()?;
        let mut all = true;
        for d in &mut self.drives {
            if d.fresh {
                d.missed_tpdos = 0;
            } else {
                d.missed_tpdos += 1;
                all = false;
            }
        }
        Ok(all)
    }

    /// Handles every frame already received, without waiting (bounded, so
    /// a babbling bus cannot hold the cycle).
    pub(super) fn drain_pending(&mut self) -> Result<(), CanopenError> {
        for _ in 0..256 {
            match self.bus.try_recv()? {
                Some(f) => self.handle(&f, Instant::now()),
                None => break,
            }
        }
        Ok(())
    }
}
