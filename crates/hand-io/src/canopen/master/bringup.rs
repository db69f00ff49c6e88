//! Bringing the bus up: every drive configured over SDO (identity,
//! modes, PDO mapping, error control, CST), then walked to Operation
//! enabled.

use super::*;
use crate::can::{CanFrame, CanTransport};
use crate::canopen::cia402::{cw, DriveState};
use crate::canopen::nmt::{NmtCommand, NmtState};
use crate::canopen::pdo;
use crate::canopen::sdo::{self, Reply};
use crate::canopen::{cob, obj, MODE_CST, SUPPORTED_CST};
use crate::tendon::MOTORS;
use std::time::{Duration, Instant};

impl<T: CanTransport> CanopenPlant<T> {
    pub(super) fn start(&mut self) -> Result<(), CanopenError> {
        // Forget whatever was waiting from before.
        for _ in 0..10_000 {
            if self.bus.try_recv()?.is_none() {
                break;
            }
        }
        if self.cfg.reset_nodes_at_start {
            for d in &mut self.drives {
                d.nmt = None;
            }
            self.send_nmt(NmtCommand::ResetNode)?;
            let deadline = Instant::now() + self.cfg.boot_timeout;
            while self.drives.iter().any(|d| d.nmt.is_none()) {
                if Instant::now() >= deadline {
                    let d = self
                        .drives
                        .iter()
                        .find(|d| d.nmt.is_none())
                        .expect("one is missing");
                    return Err(CanopenError::Timeout {
                        node: d.node,
                        what: "NMT reset node (no boot-up message 0x700 + node)".into(),
                    });
                }
                self.pump(Duration::from_millis(10))?;
            }
        } else {
            // Drives left NMT Stopped (by a previous run's shutdown) serve
            // no SDO (CiA 301): bring them to Pre-operational first. A
            // drive already there ignores it.
            self.send_nmt(NmtCommand::PreOperational)?;
        }
        for k in 0..MOTORS {
            self.configure(k)?;
        }
        self.nmt_started = true;
        self.send_nmt(NmtCommand::Start)?;
        let deadline = Instant::now() + self.cfg.boot_timeout;
        while let Some(d) = self
            .drives
            .iter()
            .find(|d| d.nmt != Some(NmtState::Operational))
        {
            if Instant::now() >= deadline {
                return Err(CanopenError::Timeout {
                    node: d.node,
                    what: "NMT start (no heartbeat saying Operational)".into(),
                });
            }
            self.pump(Duration::from_millis(10))?;
        }
        let hold = self.cfg.hold_torques;
        self.set_targets(&hold);
        self.enable_all()?;
        self.operating = true;
        Ok(())
    }

    /// The SDO configuration of drive `k`: identity and modes checked, the
    /// cycle period written, the PDOs mapped, heartbeats and the reaction
    /// to a lost master set, cyclic synchronous torque selected.
    pub(super) fn configure(&mut self, k: usize) -> Result<(), CanopenError> {
        self.check_identity(k)?;
        let period_us = self.cfg.cycle_period.as_micros() as u32;
        self.write(
            k,
            obj::CYCLE_PERIOD,
            0,
            &period_us.to_le_bytes(),
            "communication cycle period",
        )?;
        self.map_pdos(k)?;
        self.write_error_control(k)?;
        self.select_cst(k)
    }

    /// 0x1018 (identity) against the configured one, 0x6502 (supported
    /// modes) for CST, 0x6076 (rated torque) set: a drive that is not the
    /// one configured, or cannot do the job, is refused before it moves.
    pub(super) fn check_identity(&mut self, k: usize) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        let id = self.cfg.identity;
        let vendor = self.read_u32(k, obj::IDENTITY, 1, "identity: vendor id")?;
        if vendor != id.vendor_id {
            return Err(CanopenError::Identity {
                node,
                object: "0x1018:1 (vendor id)",
                expected: id.vendor_id,
                found: vendor,
            });
        }
        let product = self.read_u32(k, obj::IDENTITY, 2, "identity: product code")?;
        if product != id.product_code {
            return Err(CanopenError::Identity {
                node,
                object: "0x1018:2 (product code)",
                expected: id.product_code,
                found: product,
            });
        }
        let revision = self.read_u32(k, obj::IDENTITY, 3, "identity: revision")?;
        let serial = self.read_u32(k, obj::IDENTITY, 4, "identity: serial number")?;
        self.drives[k].identity = [vendor, product, revision, serial];
        let modes = self.read_u32(k, obj::SUPPORTED_MODES, 0, "supported drive modes")?;
        if modes & SUPPORTED_CST == 0 {
            return Err(CanopenError::ModeUnsupported {
                node,
                supported: modes,
            });
        }
        let rated = self.read_u32(k, obj::RATED_TORQUE, 0, "motor rated torque")?;
        if rated == 0 {
            return Err(CanopenError::Sdo {
                node,
                index: obj::RATED_TORQUE,
                sub: 0,
                what: "motor rated torque is 0 mN·m: set the motor data in the drive first".into(),
            });
        }
        self.drives[k].rated_torque_mnm = rated;
        Ok(())
    }

    /// RPDO1 and TPDO1 of drive `k`, by the CiA 301 procedure: invalidate
    /// the PDO, clear the mapping, write the entries, set their number,
    /// validate the PDO; then all of it read back, since a drive may
    /// accept a write and keep another value.
    pub(super) fn map_pdos(&mut self, k: usize) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        let rx_cob = u32::from(cob::RPDO1 + u16::from(node));
        let tx_cob = u32::from(cob::TPDO1 + u16::from(node));
        for (comm, map, cob_id, entries) in [
            (
                obj::RPDO1_COMM,
                obj::RPDO1_MAP,
                rx_cob,
                &pdo::RPDO1_MAPPING[..],
            ),
            (
                obj::TPDO1_COMM,
                obj::TPDO1_MAP,
                tx_cob,
                &pdo::TPDO1_MAPPING[..],
            ),
        ] {
            self.write(
                k,
                comm,
                1,
                &(cob_id | pdo::COB_ID_INVALID).to_le_bytes(),
                "PDO COB-ID (disable)",
            )?;
            self.write(
                k,
                comm,
                2,
                &[pdo::SYNC_EVERY_CYCLE],
                "PDO transmission type",
            )?;
            self.write(k, map, 0, &[0], "PDO mapping count (clear)")?;
            for (s, e) in entries.iter().enumerate() {
                self.write(k, map, s as u8 + 1, &e.to_le_bytes(), "PDO mapping entry")?;
            }
            self.write(k, map, 0, &[entries.len() as u8], "PDO mapping count")?;
            self.write(k, comm, 1, &cob_id.to_le_bytes(), "PDO COB-ID (enable)")?;
            self.check_masked(k, comm, 1, cob_id, !pdo::COB_ID_NO_RTR)?;
            self.check(k, comm, 2, pdo::SYNC_EVERY_CYCLE.into())?;
            self.check(k, map, 0, entries.len() as u32)?;
            for (s, e) in entries.iter().enumerate() {
                self.check(k, map, s as u8 + 1, *e)?;
            }
        }
        Ok(())
    }

    /// The drive's heartbeat (0x1017), its watch of the master's (0x1016),
    /// and what it does by itself when the master falls silent (0x6007).
    pub(super) fn write_error_control(&mut self, k: usize) -> Result<(), CanopenError> {
        let hb = self.cfg.drive_heartbeat.as_millis() as u16;
        self.write(
            k,
            obj::PRODUCER_HEARTBEAT,
            0,
            &hb.to_le_bytes(),
            "producer heartbeat time",
        )?;
        let consumer = u32::from(self.cfg.master_node_id) << 16
            | self.cfg.master_heartbeat_timeout.as_millis() as u32;
        self.write(
            k,
            obj::CONSUMER_HEARTBEAT,
            1,
            &consumer.to_le_bytes(),
            "consumer heartbeat time",
        )?;
        self.write(
            k,
            obj::ABORT_CONNECTION,
            0,
            &self.cfg.abort_connection_option.to_le_bytes(),
            "abort connection option code",
        )?;
        self.write(
            k,
            obj::QUICK_STOP_OPTION,
            0,
            &self.cfg.quick_stop_option.to_le_bytes(),
            "quick stop option code",
        )?;
        // The slope only matters to the slow-down ramp (1, 5): a drive
        // without 0x6087 can still quick-stop otherwise.
        if !matches!(self.cfg.quick_stop_option, 1 | 5) {
            return Ok(());
        }
        self.write(
            k,
            obj::TORQUE_SLOPE,
            0,
            &self.cfg.torque_slope_per_mille_per_s.to_le_bytes(),
            "torque slope",
        )
    }

    /// Mode 10 (cyclic synchronous torque) written to 0x6060 and waited
    /// for in 0x6061.
    pub(super) fn select_cst(&mut self, k: usize) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        self.write(
            k,
            obj::MODES_OF_OPERATION,
            0,
            &[MODE_CST as u8],
            "modes of operation",
        )?;
        let deadline = Instant::now() + self.cfg.state_timeout;
        loop {
            let shown =
                self.read_u32(k, obj::MODES_DISPLAY, 0, "modes of operation display")? as u8 as i8;
            if shown == MODE_CST {
                return Ok(());
            }
            if Instant::now() >= deadline {
                return Err(CanopenError::Sdo {
                    node,
                    index: obj::MODES_DISPLAY,
                    sub: 0,
                    what: format!(
                        "modes of operation display is {shown}, not 10 (cyclic synchronous torque), after writing 0x6060 = 10"
                    ),
                });
            }
        }
    }

    pub(super) fn check(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        want: u32,
    ) -> Result<(), CanopenError> {
        self.check_masked(k, index, sub, want, u32::MAX)
    }

    /// [`check`](Self::check) comparing only the bits of `mask`.
    pub(super) fn check_masked(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        want: u32,
        mask: u32,
    ) -> Result<(), CanopenError> {
        let read = self.read_u32(k, index, sub, "read-back")?;
        if read & mask != want & mask {
            return Err(CanopenError::Readback {
                node: self.drives[k].node,
                index,
                sub,
                wrote: want,
                read,
            });
        }
        Ok(())
    }

    /// One SDO exchange: sends `request`, waits for the answer about
    /// index:sub, handling every other frame on the way.
    pub(super) fn sdo(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        request: CanFrame,
        what: &'static str,
    ) -> Result<Reply, CanopenError> {
        let node = self.drives[k].node;
        self.bus.send(&request)?;
        let deadline = Instant::now() + self.cfg.sdo_timeout;
        loop {
            let now = Instant::now();
            if now >= deadline {
                // Tell the server to forget the transfer.
                self.bus.send(&sdo::abort_frame(
                    node,
                    index,
                    sub,
                    sdo::ABORT_TIMEOUT,
                    true,
                ))?;
                return Err(CanopenError::Timeout {
                    node,
                    what: format!("SDO access to 0x{index:04X}:{sub} ({what})"),
                });
            }
            self.heartbeat_if_due()?;
            let wait = (deadline - now).min(self.cfg.master_heartbeat);
            let Some(f) = self.bus.recv_timeout(wait)? else {
                continue;
            };
            match sdo::parse_reply(node, index, sub, &f) {
                Some(Reply::Aborted(code)) => {
                    return Err(CanopenError::SdoAbort { node, index, sub, what, code })
                }
                Some(Reply::Segmented) => {
                    return Err(CanopenError::Sdo {
                        node,
                        index,
                        sub,
                        what: format!("{what}: the drive answered with a segmented transfer (object larger than 4 bytes), which this master does not read"),
                    })
                }
                Some(Reply::Unexpected(c)) => {
                    return Err(CanopenError::Sdo {
                        node,
                        index,
                        sub,
                        what: format!("{what}: unexpected command specifier 0x{c:02X}"),
                    })
                }
                Some(r) => return Ok(r),
                None => self.handle(&f, Instant::now()),
            }
        }
    }

    pub(super) fn read_u32(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        what: &'static str,
    ) -> Result<u32, CanopenError> {
        let node = self.drives[k].node;
        match self.sdo(k, index, sub, sdo::upload_request(node, index, sub), what)? {
            Reply::Uploaded { data, len } => {
                let mut d = [0u8; 4];
                d[..len as usize].copy_from_slice(&data[..len as usize]);
                Ok(u32::from_le_bytes(d))
            }
            r => Err(CanopenError::Sdo {
                node,
                index,
                sub,
                what: format!("{what}: answered a read with {r:?}"),
            }),
        }
    }

    pub(super) fn write(
        &mut self,
        k: usize,
        index: u16,
        sub: u8,
        data: &[u8],
        what: &'static str,
    ) -> Result<(), CanopenError> {
        let node = self.drives[k].node;
        match self.sdo(
            k,
            index,
            sub,
            sdo::download_request(node, index, sub, data),
            what,
        )? {
            Reply::Downloaded => Ok(()),
            r => Err(CanopenError::Sdo {
                node,
                index,
                sub,
                what: format!("{what}: answered a write with {r:?}"),
            }),
        }
    }

    pub(super) fn enable_all(&mut self) -> Result<(), CanopenError> {
        let mut since = [Instant::now(); MOTORS];
        let mut last = [DriveState::Unknown; MOTORS];
        let max_syncs = 10_000;
        for _ in 0..max_syncs {
            for k in 0..MOTORS {
                let s = self.drives[k].state;
                if s == DriveState::Fault
                    && self.cfg.clear_faults_at_start
                    && self.controlwords[k] != cw::FAULT_RESET
                {
                    // The operator's explicit fault reset (rising edge).
                    self.controlwords[k] = cw::FAULT_RESET;
                } else {
                    self.controlwords[k] = s.next_toward_enabled().unwrap_or(cw::DISABLE_VOLTAGE);
                }
            }
            self.sync_exchange()?;
            if let Some(r) = self.stop.take() {
                return Err(CanopenError::Stopped(r));
            }
            let now = Instant::now();
            for k in 0..MOTORS {
                let d = &self.drives[k];
                if d.state != last[k] {
                    last[k] = d.state;
                    since[k] = now;
                }
                if d.state == DriveState::Fault && !self.cfg.clear_faults_at_start {
                    let node = d.node;
                    let error_code = self
                        .read_u32(k, obj::ERROR_CODE, 0, "error code")
                        .unwrap_or(0) as u16;
                    return Err(CanopenError::DriveFault { node, error_code });
                }
                if d.state != DriveState::OperationEnabled
                    && now - since[k] > self.cfg.state_timeout
                {
                    let want = match d.state {
                        DriveState::SwitchOnDisabled => DriveState::ReadyToSwitchOn,
                        DriveState::ReadyToSwitchOn => DriveState::SwitchedOn,
                        DriveState::Fault => DriveState::SwitchOnDisabled,
                        _ => DriveState::OperationEnabled,
                    };
                    return Err(CanopenError::Transition {
                        node: d.node,
                        state: d.state,
                        want,
                    });
                }
            }
            if self
                .drives
                .iter()
                .all(|d| d.state == DriveState::OperationEnabled)
            {
                return Ok(());
            }
        }
        Err(CanopenError::Transition {
            node: self.drives[0].node,
            state: self.drives[0].state,
            want: DriveState::OperationEnabled,
        })
    }
}
