//! The hardware backend's configuration (`[plant] backend = "canopen"`,
//! `[plant.canopen]`, `[plant.canopen.tendon]`), its checks and its
//! translation into `hand_io`'s [`CanopenConfig`].
//!
//! # Why the control period is the CAN cycle
//!
//! With the canopen backend a plant sample is one SYNC: the drives sample
//! their encoders at the SYNC and act on the torques of the RPDOs before
//! it. The controller integrates with the control period as its time step,
//! so the two must be one number; `plant.canopen.cycle_period_ms` is it, and
//! `plant.control_period_ms` must equal it (`supervisor run --backend
//! canopen` sets it; [`PlantConfig::validate`](super::PlantConfig::validate)
//! checks it). 8 drives on one 1 Mbit/s bus carry at most about 430 Hz
//! ([`hand_io::canopen::master::BusLoad`]), which is why the default is
//! 4 ms (250 Hz) and not the simulation's 1 ms.
//!
//! # What the hardware cannot know
//!
//! Drives measure motor positions, hence joint angles; nothing on the bus
//! knows where the object is. The plant's `plant/state` therefore carries
//! NaN for x_o, y_o, θ_o, their rates, d_n and d_t: θ_o must come from a
//! camera. With the drive emulator the hand is simulated, and so is the
//! camera, which needs the emulated object's pose to look at: the emulator
//! offers it on extended CAN identifiers (`hand_io::truth`), and the plant
//! republishes each state with it on `plant/ground_truth`, which the
//! simulated camera and the supervisor's recorder read instead of
//! `plant/state`. The controller reads `plant/state` only, as it would on
//! the real hand. With real drives `plant/ground_truth` carries NaN too.

use std::net::SocketAddr;
use std::time::Duration;

use hand_io::canopen::master::{Bus, CanopenConfig, Identity};
use hand_io::canopen::master::{EMULATOR_PRODUCT_CODE, EMULATOR_VENDOR_ID};
use hand_io::tendon::{TendonConfig, TendonMap, JOINTS, MOTORS, PAIRS};
use serde::{Deserialize, Serialize};

use crate::config::check::{int_range, range_each, ranges, ConfigError, RangeRow};

/// What stands behind `plant/state`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum PlantBackend {
    /// The simulated hand (`docs/model.md`), stepped by the plant process.
    #[default]
    Sim,
    /// 8 CiA 402 motor drives over CANopen (`[plant.canopen]`): real
    /// drives, or the drive emulator. Real-time mode only.
    Canopen,
}

impl PlantBackend {
    /// The name in the configuration and on the command line.
    pub fn as_str(self) -> &'static str {
        match self {
            PlantBackend::Sim => "sim",
            PlantBackend::Canopen => "canopen",
        }
    }
}

/// How the master reaches the CAN bus.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum CanTransportKind {
    /// CAN over UDP (cannelloni v2): a CAN-Ethernet gateway or the drive
    /// emulator, at `remote_udp`.
    #[default]
    Cannelloni,
    /// A SocketCAN interface (`interface`); needs a build with
    /// `--features hand-io/socketcan`.
    Socketcan,
}

/// `[plant.canopen]`: the drives and the bus.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct CanopenTable {
    /// `cannelloni` or `socketcan`.
    pub transport: CanTransportKind,
    /// cannelloni: local UDP address to bind (port 0: any free port).
    pub local_udp: String,
    /// cannelloni: the gateway's (or the emulator's) UDP address.
    pub remote_udp: String,
    /// cannelloni: accept a `local_udp` or `remote_udp` off loopback. The
    /// bus then travels the network unauthenticated (cannelloni has no
    /// security): anyone who reaches the port can command the drives. Set
    /// it only for a gateway on a network of its own.
    pub allow_remote: bool,
    /// socketcan: the interface, e.g. `can0`.
    pub interface: String,
    /// Node id of the drive of motors 1..8 (Fig. 5 order), 1..=127.
    pub node_ids: [u8; MOTORS],
    /// The master's own node id, for its heartbeat.
    pub master_node_id: u8,
    /// 0x1018:1 every drive must report (Maxon: 251 = 0xFB; the default is
    /// the emulator's, 0x48414E44).
    pub vendor_id: u32,
    /// 0x1018:2 every drive must report (the default is the emulator's).
    pub product_code: u32,
    /// SYNC period = the control sample, ms; `plant.control_period_ms`
    /// must equal it.
    pub cycle_period_ms: f64,
    /// Bit rate of the CAN bus behind the transport, kbit/s.
    pub bitrate_kbit_per_s: u32,
    /// Highest bus load accepted, 0..1.
    pub max_bus_load: f64,
    /// Encoder increments per motor turn (0x6064 units).
    pub encoder_increments_per_rev: f64,
    /// Period of the master's heartbeat, ms.
    pub master_heartbeat_ms: u32,
    /// The drives' consumer time of the master's heartbeat (0x1016), ms:
    /// after it, each drive applies `abort_connection_option` by itself.
    pub master_heartbeat_timeout_ms: u32,
    /// The drives' heartbeat period (0x1017), ms.
    pub drive_heartbeat_ms: u32,
    /// How long the master tolerates a silent drive, ms.
    pub drive_heartbeat_timeout_ms: u32,
    /// 0x6007: 0 none, 1 fault, 2 disable voltage, 3 quick stop.
    pub abort_connection_option: i16,
    /// 0x605A, how the drives quick-stop: 5 (default) ramps the torque down
    /// on `torque_slope_per_mille_per_s` and stays in Quick stop active.
    pub quick_stop_option: i16,
    /// 0x6087, the torque slope of that ramp, ‰ of the rated torque per
    /// second (0: the torque goes at once).
    pub torque_slope_per_mille_per_s: u32,
    /// How long the master waits for the TPDOs after a SYNC, ms (less
    /// than the cycle).
    pub tpdo_timeout_ms: f64,
    /// Consecutive cycles a TPDO may be missing before every drive is
    /// stopped (0: the first).
    pub missed_tpdo_limit: u32,
    /// Start-up: wait for each SDO answer at most this long, ms.
    pub sdo_timeout_ms: f64,
    /// Start-up: wait for each CiA 402 transition at most this long, ms.
    pub state_timeout_ms: f64,
    /// Start-up: wait for every drive's boot-up at most this long, ms.
    pub boot_timeout_ms: f64,
    /// NMT reset every node at start and wait for its boot-up.
    pub reset_nodes_at_start: bool,
    /// The operator's order to reset drive faults at start (otherwise a
    /// faulted drive refuses start-up).
    pub clear_faults_at_start: bool,
    /// The wires.
    pub tendon: TendonTable,
}

impl Default for CanopenTable {
    fn default() -> Self {
        Self {
            transport: CanTransportKind::Cannelloni,
            local_udp: "127.0.0.1:0".into(),
            remote_udp: "127.0.0.1:20000".into(),
            allow_remote: false,
            interface: "can0".into(),
            node_ids: [1, 2, 3, 4, 5, 6, 7, 8],
            master_node_id: 127,
            vendor_id: EMULATOR_VENDOR_ID,
            product_code: EMULATOR_PRODUCT_CODE,
            cycle_period_ms: 4.0,
            bitrate_kbit_per_s: 1000,
            max_bus_load: 0.8,
            encoder_increments_per_rev: 4096.0,
            master_heartbeat_ms: 20,
            master_heartbeat_timeout_ms: 100,
            drive_heartbeat_ms: 20,
            drive_heartbeat_timeout_ms: 100,
            abort_connection_option: 3,
            quick_stop_option: 5,
            torque_slope_per_mille_per_s: 1000,
            tpdo_timeout_ms: 3.0,
            missed_tpdo_limit: 2,
            sdo_timeout_ms: 500.0,
            state_timeout_ms: 500.0,
            boot_timeout_ms: 5000.0,
            reset_nodes_at_start: true,
            clear_faults_at_start: false,
            tendon: TendonTable::default(),
        }
    }
}

/// `[plant.canopen.tendon]`: the moment-arm geometry of the wires
/// (`hand_io::tendon`). Defaults: `TendonConfig::paper()`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct TendonTable {
    /// R: row i is wire (motor) i + 1, column j joint θ₁₁ θ₁₂ θ₁₃ θ₂₁ θ₂₂;
    /// the moment arm, mm, positive where pulling turns the joint toward
    /// grasping. τ = Rᵀf.
    pub moment_arms_mm: [[f64; JOINTS]; MOTORS],
    /// The antagonistic pairs as motor numbers `[agonist, antagonist]`,
    /// 1..8; their rows of R must be opposite.
    pub pairs: [[u8; 2]; PAIRS],
    /// Bias co-contraction tension f_b, N.
    pub bias_tension_n: f64,
    /// Lowest tension of any wire, N.
    pub min_tension_n: f64,
    /// Highest tension of any wire, N.
    pub max_tension_n: f64,
    /// Spool radius on each motor's output, mm.
    pub spool_radius_mm: [f64; MOTORS],
    /// Gear ratio of each motor (motor turns per spool turn).
    pub gear_ratio: [f64; MOTORS],
    /// +1 where a positive motor torque reels the wire in, −1 otherwise.
    pub winding_sign: [f64; MOTORS],
    /// Joint angles at which every encoder reads zero (the homing pose),
    /// degrees. Absent: the initial grasp of this configuration, which is
    /// where the drive emulator zeroes its encoders (home the real hand
    /// there, or give the homing pose here).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub joint_zero_deg: Option<[f64; JOINTS]>,
}

impl Default for TendonTable {
    fn default() -> Self {
        let p = TendonConfig::paper();
        Self {
            moment_arms_mm: p.moment_arms.map(|row| row.map(|r| r * 1e3)),
            pairs: p.pairs.map(|pair| pair.map(|m| m as u8 + 1)),
            bias_tension_n: p.bias_tension,
            min_tension_n: p.min_tension,
            max_tension_n: p.max_tension,
            spool_radius_mm: p.spool_radius.map(|r| r * 1e3),
            gear_ratio: p.gear_ratio,
            winding_sign: p.winding_sign,
            joint_zero_deg: None,
        }
    }
}

impl TendonTable {
    /// The geometry in SI; `joint_zero` applies where `joint_zero_deg` is
    /// absent.
    pub fn to_config(&self, joint_zero: [f64; JOINTS]) -> TendonConfig {
        TendonConfig {
            moment_arms: self.moment_arms_mm.map(|row| row.map(|r| r * 1e-3)),
            pairs: self
                .pairs
                .map(|pair| pair.map(|m| usize::from(m).saturating_sub(1))),
            bias_tension: self.bias_tension_n,
            min_tension: self.min_tension_n,
            max_tension: self.max_tension_n,
            spool_radius: self.spool_radius_mm.map(|r| r * 1e-3),
            gear_ratio: self.gear_ratio,
            winding_sign: self.winding_sign,
            joint_zero: self
                .joint_zero_deg
                .map_or(joint_zero, |z| z.map(|d| d.to_radians())),
        }
    }
}

/// Milliseconds as a duration. Saturating, never panicking: the table is
/// translated before its timeouts are range-checked (the bus-load check
/// needs the translation), so an infinite timeout must reach that check.
fn ms(x: f64) -> Duration {
    Duration::try_from_secs_f64(x.max(0.0) * 1e-3).unwrap_or(Duration::MAX)
}

impl CanopenTable {
    fn socket_addr(&self, field: &str, text: &str) -> Result<SocketAddr, ConfigError> {
        text.parse().map_err(|_| {
            ConfigError::invalid(
                field,
                format!("{text:?}"),
                "is not a UDP address",
                "IP:PORT, e.g. \"127.0.0.1:20000\" (the emulator on loopback) or a gateway's address",
            )
        })
    }

    /// A cannelloni address off loopback is refused unless `allow_remote`
    /// says so: an unspecified local address (`0.0.0.0`) listens on every
    /// interface, and any remote one sends the bus over the network.
    fn check_loopback(&self, bus: &Bus) -> Result<(), ConfigError> {
        let Bus::Cannelloni { local, remote } = bus else {
            return Ok(());
        };
        if self.allow_remote {
            return Ok(());
        }
        for (field, addr) in [
            ("plant.canopen.local_udp", local),
            ("plant.canopen.remote_udp", remote),
        ] {
            if !addr.ip().is_loopback() {
                return Err(ConfigError::invalid(
                    field,
                    format!("{:?}", addr.to_string()),
                    "is off loopback: the drives' bus would travel the network, where anyone who reaches the port can command the drives",
                    "a loopback address (127.0.0.1:PORT); for a CAN gateway on a network of its own, set plant.canopen.allow_remote = true",
                ));
            }
        }
        Ok(())
    }

    /// The bus of this table.
    pub fn bus(&self) -> Result<Bus, ConfigError> {
        Ok(match self.transport {
            CanTransportKind::Cannelloni => Bus::Cannelloni {
                local: self.socket_addr("plant.canopen.local_udp", &self.local_udp)?,
                remote: self.socket_addr("plant.canopen.remote_udp", &self.remote_udp)?,
            },
            CanTransportKind::Socketcan => Bus::SocketCan {
                interface: self.interface.clone(),
            },
        })
    }

    /// The master's configuration, with the encoders zeroed at
    /// `joint_zero` (unless the table says otherwise) and `hold_torques`
    /// as the holding torques.
    pub fn to_config(
        &self,
        joint_zero: [f64; JOINTS],
        hold_torques: [f64; JOINTS],
    ) -> Result<CanopenConfig, ConfigError> {
        let mut c = CanopenConfig::new(self.bus()?);
        c.node_ids = self.node_ids;
        c.master_node_id = self.master_node_id;
        c.identity = Identity {
            vendor_id: self.vendor_id,
            product_code: self.product_code,
        };
        c.cycle_period = ms(self.cycle_period_ms);
        c.tendon = self.tendon.to_config(joint_zero);
        c.encoder_increments_per_rev = self.encoder_increments_per_rev;
        c.hold_torques = hold_torques;
        c.master_heartbeat = Duration::from_millis(self.master_heartbeat_ms.into());
        c.master_heartbeat_timeout = Duration::from_millis(self.master_heartbeat_timeout_ms.into());
        c.drive_heartbeat = Duration::from_millis(self.drive_heartbeat_ms.into());
        c.drive_heartbeat_timeout = Duration::from_millis(self.drive_heartbeat_timeout_ms.into());
        c.abort_connection_option = self.abort_connection_option;
        c.quick_stop_option = self.quick_stop_option;
        c.torque_slope_per_mille_per_s = self.torque_slope_per_mille_per_s;
        c.reset_nodes_at_start = self.reset_nodes_at_start;
        c.clear_faults_at_start = self.clear_faults_at_start;
        c.boot_timeout = ms(self.boot_timeout_ms);
        c.sdo_timeout = ms(self.sdo_timeout_ms);
        c.state_timeout = ms(self.state_timeout_ms);
        c.tpdo_timeout = ms(self.tpdo_timeout_ms);
        c.missed_tpdo_limit = self.missed_tpdo_limit;
        c.bitrate = self.bitrate_kbit_per_s.saturating_mul(1000);
        c.max_bus_load = self.max_bus_load;
        Ok(c)
    }
}

impl CanopenTable {
    /// Checks `[plant.canopen]` and its tendon table: each number in its
    /// range, the cycle within what the bus carries, the geometry, and
    /// what the master itself checks (node ids, heartbeats, 0x6007).
    pub fn validate(&self) -> Result<(), ConfigError> {
        #[rustfmt::skip]
        let bus: &[RangeRow] = &[
            ("plant.canopen.cycle_period_ms", self.cycle_period_ms, 0.1, 1000.0, "ms"),
            ("plant.canopen.max_bus_load", self.max_bus_load, 0.01, 1.0, "fraction of the bit rate"),
        ];
        ranges(bus)?;
        int_range(
            "plant.canopen.bitrate_kbit_per_s",
            self.bitrate_kbit_per_s.into(),
            10,
            1000,
            "kbit/s, classic CAN",
        )?;
        if !(0..=8).contains(&self.quick_stop_option) {
            return Err(ConfigError::invalid(
                "plant.canopen.quick_stop_option",
                self.quick_stop_option,
                "is no CiA 402 quick stop option code (0x605A)",
                "0..=8; 5 ramps the torque down on torque_slope_per_mille_per_s and stays in quick stop",
            ));
        }
        let c = self.to_config([0.0; JOINTS], [0.0; JOINTS])?;
        self.check_loopback(&c.bus)?;
        self.validate_bus_load(&c)?;
        #[rustfmt::skip]
        let timing: &[RangeRow] = &[
            ("plant.canopen.encoder_increments_per_rev", self.encoder_increments_per_rev,
                1.0, 1e9, "increments"),
            ("plant.canopen.tpdo_timeout_ms", self.tpdo_timeout_ms,
                0.05, self.cycle_period_ms, "ms, at most the cycle period"),
            ("plant.canopen.sdo_timeout_ms", self.sdo_timeout_ms, 1.0, 600_000.0, "ms"),
            ("plant.canopen.state_timeout_ms", self.state_timeout_ms, 1.0, 600_000.0, "ms"),
            ("plant.canopen.boot_timeout_ms", self.boot_timeout_ms, 1.0, 600_000.0, "ms"),
        ];
        ranges(timing)?;
        self.tendon.validate()?;
        c.validate().map_err(|e| {
            let msg = e.to_string();
            let msg = msg.trim_start_matches("CANopen configuration: ");
            ConfigError::invalid(
                "plant.canopen.node_ids / heartbeats / abort_connection_option",
                "(see the problem)",
                format!("is refused: {msg}"),
                "distinct node ids 1..=127 (the master's differs), heartbeat timeouts longer than the periods, abort_connection_option 0..=3",
            )
        })
    }

    /// The bus-load rule, reported on the field that decides it.
    fn validate_bus_load(&self, c: &CanopenConfig) -> Result<(), ConfigError> {
        let load = c.bus_load();
        if load.load <= c.max_bus_load {
            return Ok(());
        }
        Err(ConfigError::invalid(
            "plant.canopen.cycle_period_ms",
            self.cycle_period_ms,
            format!(
                "is too short for the bus: a {:.0} Hz cycle of 8 drives needs {:.0}% of the {} kbit/s bus (limit plant.canopen.max_bus_load = {:.0}%)",
                1e3 / self.cycle_period_ms,
                100.0 * load.load,
                self.bitrate_kbit_per_s,
                100.0 * c.max_bus_load
            ),
            format!(
                "at least {:.2} ms (the highest rate that fits is {:.0} Hz), or put the drives on two buses",
                1e3 / load.max_rate_hz.max(1e-9),
                load.max_rate_hz
            ),
        ))
    }
}

impl TendonTable {
    /// Checks `[plant.canopen.tendon]`: the tensions, spools and gears in
    /// their ranges, the pairs naming existing motors, the homing pose, and
    /// the geometry as a whole (pairs opposite, signs ±1, ranges ordered:
    /// hand-io's own checks, reported on the table).
    pub fn validate(&self) -> Result<(), ConfigError> {
        #[rustfmt::skip]
        let tensions: &[RangeRow] = &[
            ("plant.canopen.tendon.bias_tension_n", self.bias_tension_n, 0.0, 10_000.0, "N"),
            ("plant.canopen.tendon.min_tension_n", self.min_tension_n, 0.0, 10_000.0, "N"),
            ("plant.canopen.tendon.max_tension_n", self.max_tension_n, 0.0, 10_000.0, "N"),
        ];
        ranges(tensions)?;
        range_each(
            "plant.canopen.tendon.spool_radius_mm",
            &self.spool_radius_mm,
            0.1,
            1000.0,
            "mm",
        )?;
        range_each(
            "plant.canopen.tendon.gear_ratio",
            &self.gear_ratio,
            0.01,
            100_000.0,
            "motor turns per spool turn",
        )?;
        for (p, pair) in self.pairs.iter().enumerate() {
            if pair.iter().any(|m| !(1..=MOTORS as u8).contains(m)) {
                return Err(ConfigError::invalid(
                    format!("plant.canopen.tendon.pairs[{p}]"),
                    format!("{pair:?}"),
                    "names a motor that does not exist",
                    "motor numbers 1 to 8, [agonist, antagonist]",
                ));
            }
        }
        if let Some(z) = &self.joint_zero_deg {
            range_each(
                "plant.canopen.tendon.joint_zero_deg",
                z,
                -180.0,
                180.0,
                "degrees",
            )?;
        }
        TendonMap::new(self.to_config([0.0; JOINTS])).map_err(|e| {
            ConfigError::invalid(
                "plant.canopen.tendon",
                "(the table)",
                format!("is not a usable geometry: {}", e.0),
                "opposite rows of moment_arms_mm for each pair, winding_sign ±1, 0 <= min_tension_n <= bias_tension_n <= max_tension_n",
            )
        })?;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_defaults_are_the_papers_tendons_on_loopback_at_250_hz() {
        let t = CanopenTable::default();
        assert_eq!(t.tendon.to_config([0.0; JOINTS]), TendonConfig::paper());
        let c = t.to_config([0.0; JOINTS], [0.0; JOINTS]).unwrap();
        match c.bus {
            Bus::Cannelloni { local, remote } => {
                assert!(local.ip().is_loopback() && remote.ip().is_loopback());
                assert_eq!(remote.port(), 20000);
            }
            b => panic!("{b:?}"),
        }
        assert_eq!(c.cycle_period, Duration::from_millis(4));
        c.validate().unwrap();
        t.validate().unwrap();
    }

    #[test]
    fn a_cycle_the_bus_cannot_carry_is_refused_with_the_rate_that_fits() {
        let t = CanopenTable {
            cycle_period_ms: 1.0,
            ..CanopenTable::default()
        };
        let e = t.validate().unwrap_err();
        assert_eq!(e.field(), Some("plant.canopen.cycle_period_ms"));
        let e = e.to_string();
        assert!(
            e.contains("1000 Hz") && e.contains("highest rate that fits is 4"),
            "{e}"
        );
    }

    /// The refusal of the default table with `edit` applied.
    fn refusal(edit: fn(&mut CanopenTable)) -> ConfigError {
        let mut t = CanopenTable::default();
        edit(&mut t);
        t.validate().unwrap_err()
    }

    #[test]
    fn bad_fields_are_named() {
        let e = refusal(|t| t.remote_udp = "localhost".into());
        assert_eq!(e.field(), Some("plant.canopen.remote_udp"));
        let e = refusal(|t| t.node_ids[3] = 2).to_string();
        assert!(e.contains("node 2 is given to two motors"), "{e}");
        let e = refusal(|t| t.tendon.moment_arms_mm[1][0] = 10.0);
        assert_eq!(e.field(), Some("plant.canopen.tendon"));
        let e = refusal(|t| t.tendon.pairs[0] = [1, 9]);
        assert_eq!(e.field(), Some("plant.canopen.tendon.pairs[0]"));
        let e = refusal(|t| t.tpdo_timeout_ms = 10.0);
        assert_eq!(e.field(), Some("plant.canopen.tpdo_timeout_ms"));
        assert_eq!(
            e.to_string(),
            "invalid configuration: plant.canopen.tpdo_timeout_ms = 10 is out of range; accepted: 0.05 to 4 (ms, at most the cycle period)"
        );
        assert_eq!(
            refusal(|t| t.bitrate_kbit_per_s = 2000).to_string(),
            "invalid configuration: plant.canopen.bitrate_kbit_per_s = 2000 is out of range; accepted: 10 to 1000 (kbit/s, classic CAN)"
        );
        assert_eq!(
            refusal(|t| t.tendon.gear_ratio[5] = f64::NAN).to_string(),
            "invalid configuration: plant.canopen.tendon.gear_ratio[5] = NaN is not a finite number; accepted: 0.01 to 100000 (motor turns per spool turn)"
        );
        // Translated before its timeouts are checked: an infinite one is
        // refused, not a panic.
        assert_eq!(
            refusal(|t| t.boot_timeout_ms = f64::INFINITY).to_string(),
            "invalid configuration: plant.canopen.boot_timeout_ms = inf is not a finite number; accepted: 1 to 600000 (ms)"
        );
    }

    #[test]
    fn an_address_off_loopback_needs_allow_remote() {
        let e = refusal(|t| t.local_udp = "0.0.0.0:0".into());
        assert_eq!(e.field(), Some("plant.canopen.local_udp"));
        let text = e.to_string();
        assert!(
            text.contains("\"0.0.0.0:0\" is off loopback")
                && text.contains("set plant.canopen.allow_remote = true"),
            "{text}"
        );
        let e = refusal(|t| t.remote_udp = "192.168.1.20:20000".into());
        assert_eq!(e.field(), Some("plant.canopen.remote_udp"));
        let gateway = CanopenTable {
            local_udp: "0.0.0.0:0".into(),
            remote_udp: "192.168.1.20:20000".into(),
            allow_remote: true,
            ..CanopenTable::default()
        };
        gateway.validate().unwrap();
        // SocketCAN has no UDP address to check.
        CanopenTable {
            transport: CanTransportKind::Socketcan,
            local_udp: "0.0.0.0:0".into(),
            ..CanopenTable::default()
        }
        .validate()
        .unwrap();
    }

    #[test]
    fn the_table_round_trips_through_toml() {
        use crate::config::StackConfig;
        let mut cfg = StackConfig::default();
        cfg.select_backend(PlantBackend::Canopen);
        cfg.plant.canopen.tendon.joint_zero_deg = Some([-40.0, 40.0, 70.0, -40.0, 80.0]);
        let text = cfg.to_toml_string();
        assert!(text.contains("[plant.canopen]") && text.contains("[plant.canopen.tendon]"));
        let back = StackConfig::from_toml_str(&text, std::path::Path::new("<test>")).unwrap();
        assert_eq!(back.plant, cfg.plant);
        let e = StackConfig::from_toml_str(
            "[plant]\nbackend = \"canopen\"\ncontrol_period_ms = 4.0\n[plant.canopen]\ntransport = \"socketcan\"\ninterface = \"can1\"\n",
            std::path::Path::new("<test>"),
        )
        .unwrap();
        assert_eq!(
            e.plant.canopen.bus().unwrap(),
            Bus::SocketCan {
                interface: "can1".into()
            }
        );
    }
}
