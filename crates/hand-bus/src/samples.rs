//! The samples that travel between the processes of the stack.
//!
//! Every type is `#[repr(C)]`, `Copy` and holds no pointer, so that iceoryx2
//! can place it in shared memory and another process can read it in place.
//! Every iceoryx2 type name carries [`LAYOUT_VERSION`] (`…@vN`): iceoryx2
//! compares the type name and the size of the payload when a process opens
//! an existing service, so a process built from an older layout meets a
//! clear [`BusError::IncompatibleService`](crate::BusError) instead of
//! reading garbage. **Whenever a field is added, removed, reordered or
//! retyped, bump [`LAYOUT_VERSION`] and every `type_name` below** (a unit
//! test checks that they agree, and the size assertions at the bottom of
//! this file fail to compile until the new sizes are written down).
//!
//! Times are `u64` nanoseconds of `CLOCK_MONOTONIC` (see
//! [`monotonic_ns`](crate::monotonic_ns)) in real-time mode, or simulated
//! nanoseconds in lockstep mode; angles are radians, lengths metres,
//! torques N·m, all SI.
//!
//! Every type but [`VisionFrame`] is also `serde` serialisable, field by
//! field under its Rust name, for the supervisor's recording; `f64` fields
//! go through [`json_f64`](crate::json_f64), so that NaN and infinities
//! survive JSON bit for bit.

use iceoryx2::prelude::ZeroCopySend;
use serde::{Deserialize, Serialize};

/// Version of the memory layout of every sample type of this module. It is
/// part of each iceoryx2 type name, see the module documentation.
pub const LAYOUT_VERSION: u32 = 3;

/// Marker of a `u64` time or duration field that holds no measurement (for
/// instance the estimate age before the first camera frame arrived).
pub const NOT_MEASURED: u64 = u64::MAX;

/// Which process of the stack a record comes from. In samples it is stored
/// as a `u32` (see [`ProcessKind::from_u32`]) so that an unknown value sent
/// by a newer peer is an `Option::None`, never undefined behaviour.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
#[repr(u32)]
pub enum ProcessKind {
    /// The hand (simulated or real I/O).
    Plant = 1,
    /// The simulated camera and orientation estimator.
    Vision = 2,
    /// The STP / integral controller.
    Controller = 3,
    /// The operator's supervisor.
    Supervisor = 4,
}

impl ProcessKind {
    /// All processes, in the order of the data flow.
    pub const ALL: [ProcessKind; 4] = [
        ProcessKind::Plant,
        ProcessKind::Vision,
        ProcessKind::Controller,
        ProcessKind::Supervisor,
    ];

    /// The name used as the `<process>` part of the service names.
    pub const fn as_str(self) -> &'static str {
        match self {
            ProcessKind::Plant => "plant",
            ProcessKind::Vision => "vision",
            ProcessKind::Controller => "controller",
            ProcessKind::Supervisor => "supervisor",
        }
    }

    /// The value stored in [`CycleTelemetry::process`].
    pub const fn as_u32(self) -> u32 {
        self as u32
    }

    /// Decodes [`CycleTelemetry::process`]; `None` for an unknown value.
    pub const fn from_u32(value: u32) -> Option<Self> {
        match value {
            1 => Some(ProcessKind::Plant),
            2 => Some(ProcessKind::Vision),
            3 => Some(ProcessKind::Controller),
            4 => Some(ProcessKind::Supervisor),
            _ => None,
        }
    }
}

impl core::fmt::Display for ProcessKind {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.write_str(self.as_str())
    }
}

/// The state of the hand and the object, published by the plant once per
/// physics step (1 kHz in real time, once per step in lockstep).
///
/// Joint order everywhere is θ11, θ12, θ13 (finger 1, base to tip), θ21,
/// θ22 (finger 2), as in the paper.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("hand_bus::PlantState@v3")]
#[repr(C)]
pub struct PlantState {
    /// Step number, 0 for the initial grasp, +1 per published state.
    pub seq: u64,
    /// When the state was sampled (monotonic ns, or simulated ns in lockstep).
    pub t_sample_ns: u64,
    /// Simulated time of the physics in ns (equals `t_sample_ns` in lockstep).
    pub sim_time_ns: u64,
    /// `seq` of the [`TorqueCommand`] applied during the step that led to this
    /// state; [`NOT_MEASURED`] before the first command arrived.
    pub applied_command_seq: u64,
    /// Watchdog trips so far (no fresh command in time → safe output).
    pub watchdog_trips: u64,
    /// Commands refused so far (a non-finite torque).
    pub refused_commands: u64,
    /// Commands whose torques were clamped to the plant's limit so far.
    pub clamped_commands: u64,
    /// The index MP set-point θ11^d of the command the plant holds (rad):
    /// the STP controller's integrator, from which a restarted controller
    /// resumes.
    #[serde(with = "crate::json_f64")]
    pub held_theta11_desired: f64,
    /// The thumb MP set-point θ21^d of the command the plant holds (rad).
    #[serde(with = "crate::json_f64")]
    pub held_theta21_desired: f64,
    /// The integral controller's integral ∫(θo^d − θo) dt of the command
    /// the plant holds (rad·s), from which a restarted controller resumes.
    #[serde(with = "crate::json_f64")]
    pub held_integral: f64,
    /// Object position x (m).
    #[serde(with = "crate::json_f64")]
    pub x_o: f64,
    /// Object position y (m).
    #[serde(with = "crate::json_f64")]
    pub y_o: f64,
    /// Object orientation θo (rad).
    #[serde(with = "crate::json_f64")]
    pub theta_o: f64,
    /// Object velocity ẋo (m/s).
    #[serde(with = "crate::json_f64")]
    pub dx_o: f64,
    /// Object velocity ẏo (m/s).
    #[serde(with = "crate::json_f64")]
    pub dy_o: f64,
    /// Object angular rate θ̇o (rad/s).
    #[serde(with = "crate::json_f64")]
    pub dtheta_o: f64,
    /// Joint angle θ11 (rad).
    #[serde(with = "crate::json_f64")]
    pub theta11: f64,
    /// Joint angle θ12 (rad).
    #[serde(with = "crate::json_f64")]
    pub theta12: f64,
    /// Joint angle θ13 (rad).
    #[serde(with = "crate::json_f64")]
    pub theta13: f64,
    /// Joint angle θ21 (rad).
    #[serde(with = "crate::json_f64")]
    pub theta21: f64,
    /// Joint angle θ22 (rad).
    #[serde(with = "crate::json_f64")]
    pub theta22: f64,
    /// Joint rate θ̇11 (rad/s).
    #[serde(with = "crate::json_f64")]
    pub dtheta11: f64,
    /// Joint rate θ̇12 (rad/s).
    #[serde(with = "crate::json_f64")]
    pub dtheta12: f64,
    /// Joint rate θ̇13 (rad/s).
    #[serde(with = "crate::json_f64")]
    pub dtheta13: f64,
    /// Joint rate θ̇21 (rad/s).
    #[serde(with = "crate::json_f64")]
    pub dtheta21: f64,
    /// Joint rate θ̇22 (rad/s).
    #[serde(with = "crate::json_f64")]
    pub dtheta22: f64,
    /// Normal deformation of the soft fingertips d_n (m), per finger.
    #[serde(with = "crate::json_f64::array")]
    pub d_n: [f64; 2],
    /// Tangential displacement of the contact d_t (m), per finger.
    #[serde(with = "crate::json_f64::array")]
    pub d_t: [f64; 2],
    /// Bitfield of `PlantState::WATCHDOG_SAFE_OUTPUT` etc.
    pub flags: u32,
    /// Unused, always 0: the 4 bytes up to the next multiple of 8, named so
    /// that they are written (as padding they would carry whatever the
    /// stack held, and a reader of the raw sample would see stale memory).
    /// The layout is unchanged: same offsets, same size.
    pub reserved: u32,
}

impl PlantState {
    /// No fresh command for longer than the watchdog: the plant has been
    /// holding (see [`PlantState::HOLDING`]) for a whole watchdog period.
    pub const WATCHDOG_SAFE_OUTPUT: u32 = 1 << 0;
    /// The last command was refused (a non-finite torque).
    pub const COMMAND_REFUSED: u32 = 1 << 1;
    /// The object left the grasp (contact lost).
    pub const GRASP_LOST: u32 = 1 << 2;
    /// The plant is stopping; this is one of its last states.
    pub const STOPPING: u32 = 1 << 3;
    /// The step that led to this state ran on the plant's hold (the held
    /// command's joint law on the current joints), not on a fresh command.
    pub const HOLDING: u32 = 1 << 4;
    /// The last command was clamped to the plant's torque limit.
    pub const COMMAND_CLAMPED: u32 = 1 << 5;

    /// True when every bit of `flag` is set.
    pub const fn has_flag(&self, flag: u32) -> bool {
        self.flags & flag == flag
    }

    /// Joint angles in the order θ11, θ12, θ13, θ21, θ22.
    pub const fn joint_angles(&self) -> [f64; 5] {
        [
            self.theta11,
            self.theta12,
            self.theta13,
            self.theta21,
            self.theta22,
        ]
    }

    /// Joint rates in the order θ̇11, θ̇12, θ̇13, θ̇21, θ̇22.
    pub const fn joint_rates(&self) -> [f64; 5] {
        [
            self.dtheta11,
            self.dtheta12,
            self.dtheta13,
            self.dtheta21,
            self.dtheta22,
        ]
    }

    /// Sets the joint angles from the order θ11, θ12, θ13, θ21, θ22.
    pub fn set_joint_angles(&mut self, q: [f64; 5]) {
        [
            self.theta11,
            self.theta12,
            self.theta13,
            self.theta21,
            self.theta22,
        ] = q;
    }

    /// Sets the joint rates from the order θ̇11, θ̇12, θ̇13, θ̇21, θ̇22.
    pub fn set_joint_rates(&mut self, dq: [f64; 5]) {
        [
            self.dtheta11,
            self.dtheta12,
            self.dtheta13,
            self.dtheta21,
            self.dtheta22,
        ] = dq;
    }
}

/// The orientation of the object as the (simulated) camera sees it,
/// published by vision once per delivered frame.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("hand_bus::VisionEstimate@v3")]
#[repr(C)]
pub struct VisionEstimate {
    /// Number of this estimate, +1 per published estimate.
    pub seq: u64,
    /// `seq` of the newest [`PlantState`] vision had seen when it published;
    /// in lockstep the controller waits for the estimate answering its state.
    pub answers_state_seq: u64,
    /// Number of the camera frame the estimate was computed from (gaps are
    /// dropped frames).
    pub frame_seq: u64,
    /// Exposure time stamp of the frame (monotonic or simulated ns).
    pub capture_time_ns: u64,
    /// When the estimate left the delay line (monotonic or simulated ns).
    pub delivery_time_ns: u64,
    /// Measured object orientation θo (rad); meaningful only when `valid != 0`.
    #[serde(with = "crate::json_f64")]
    pub theta_o_measured: f64,
    /// The mean delay in force when the frame was delivered (ms).
    #[serde(with = "crate::json_f64")]
    pub delay_ms: f64,
    /// The age beyond which the camera, as it is set now, calls its newest
    /// estimate stale: it stopped delivering (ns).
    pub fresh_bound_ns: u64,
    /// 1 when `theta_o_measured` holds a measurement, 0 when no frame was
    /// usable yet (e.g. before the first frame left the delay line).
    pub valid: u32,
    /// 1 when vision withholds its output for this state (a stall of the
    /// lockstep fault schedule): the sample only says that vision has
    /// taken the state, and carries no estimate.
    pub withheld: u32,
}

impl VisionEstimate {
    /// True when the estimate holds a measurement.
    pub const fn is_valid(&self) -> bool {
        self.valid != 0 && self.withheld == 0
    }

    /// True when the sample carries no output (see
    /// [`VisionEstimate::withheld`]).
    pub const fn is_withheld(&self) -> bool {
        self.withheld != 0
    }
}

/// The joint torques computed by the controller for one plant state.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("hand_bus::TorqueCommand@v3")]
#[repr(C)]
pub struct TorqueCommand {
    /// Number of this command, +1 per published command.
    pub seq: u64,
    /// `seq` of the [`PlantState`] the torques were computed from; in lockstep
    /// the plant steps only with the command answering its state.
    pub answers_state_seq: u64,
    /// `seq` of the [`VisionEstimate`] used, [`NOT_MEASURED`] if none.
    pub estimate_seq: u64,
    /// When the command was computed (monotonic or simulated ns).
    pub t_computed_ns: u64,
    /// Age of the vision estimate at use: `t_computed_ns − capture_time_ns`
    /// of the estimate, [`NOT_MEASURED`] if none.
    pub estimate_age_ns: u64,
    /// Torque of joint 11 (N·m).
    #[serde(with = "crate::json_f64")]
    pub u11: f64,
    /// Torque of joint 12 (N·m).
    #[serde(with = "crate::json_f64")]
    pub u12: f64,
    /// Torque of joint 13 (N·m).
    #[serde(with = "crate::json_f64")]
    pub u13: f64,
    /// Torque of joint 21 (N·m).
    #[serde(with = "crate::json_f64")]
    pub u21: f64,
    /// Torque of joint 22 (N·m).
    #[serde(with = "crate::json_f64")]
    pub u22: f64,
    /// Desired θ11 of the controller (rad), for reporting.
    #[serde(with = "crate::json_f64")]
    pub theta11_desired: f64,
    /// Desired θ21 of the controller (rad), for reporting.
    #[serde(with = "crate::json_f64")]
    pub theta21_desired: f64,
    /// Desired object orientation θo,d (rad), for reporting.
    #[serde(with = "crate::json_f64")]
    pub theta_o_desired: f64,
    /// The controller's joint law, which the plant keeps applying on its
    /// own while commands are late: u = −K_P(θ − θ^d) − K_D θ̇ at θ11
    /// (with `theta11_desired`) and θ21 (with `theta21_desired`) where the
    /// gain is positive, the commanded torque elsewhere. K_P1 (N·m/rad);
    /// 0 for a controller that sends torques only.
    #[serde(with = "crate::json_f64")]
    pub kp_index: f64,
    /// K_P2 of the hold law (N·m/rad).
    #[serde(with = "crate::json_f64")]
    pub kp_thumb: f64,
    /// K_D of the hold law at both MP joints (N·m·s/rad).
    #[serde(with = "crate::json_f64")]
    pub kd: f64,
    /// The integral controller's ∫(θo^d − θo) dt (rad·s) after this
    /// command: the plant holds it for a restarted controller.
    #[serde(with = "crate::json_f64")]
    pub integral: f64,
    /// θo of the estimate used (rad), NaN if none.
    #[serde(with = "crate::json_f64")]
    pub estimate_theta_o: f64,
    /// Camera latency in force when that estimate was delivered (ms).
    #[serde(with = "crate::json_f64")]
    pub vision_delay_ms: f64,
}

impl TorqueCommand {
    /// Torques in the order u11, u12, u13, u21, u22.
    pub const fn torques(&self) -> [f64; 5] {
        [self.u11, self.u12, self.u13, self.u21, self.u22]
    }

    /// Sets the torques from the order u11, u12, u13, u21, u22.
    pub fn set_torques(&mut self, u: [f64; 5]) {
        [self.u11, self.u12, self.u13, self.u21, self.u22] = u;
    }

    /// True when every torque is finite. The plant refuses anything else;
    /// the range check is the plant's, it knows the drives' limits.
    pub fn is_finite(&self) -> bool {
        self.torques().iter().all(|u| u.is_finite())
    }
}

/// What the plant did in one control sample, for the recorder: state k
/// and what it applied over [k, k+1). Published once per sample after the
/// step (the last one of a run before its `STOPPING` state), so that every
/// sample of a run reaches the record whatever the other processes did.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("hand_bus::PlantRecord@v3")]
#[repr(C)]
pub struct PlantRecord {
    /// State k, as published (with the object's pose from the ground
    /// truth where the plant has one).
    pub state: PlantState,
    /// The command in force over the sample: the fresh one answering k,
    /// or the one the plant held (see `source`).
    pub command: TorqueCommand,
    /// The torques applied, u11, u12, u13, u21, u22 (N·m): the command's,
    /// clamped, or the hold law's.
    #[serde(with = "crate::json_f64::array")]
    pub torques: [f64; 5],
    /// [`PlantRecord::FRESH`], [`PlantRecord::HELD`] or
    /// [`PlantRecord::INITIAL`].
    pub source: u32,
    /// Unused; keeps the size a multiple of 8.
    pub reserved: u32,
}

impl PlantRecord {
    /// The command answering state k was applied.
    pub const FRESH: u32 = 0;
    /// No fresh command: the plant applied its hold on the command it held.
    pub const HELD: u32 = 1;
    /// No command yet: the plant held the initial grasp's command.
    pub const INITIAL: u32 = 2;
}

/// One record per cycle of a process, for the supervisor's histograms.
///
/// Build it with [`CycleTelemetry::from_cycle`] (real-time cycle) or
/// [`CycleTelemetry::new`] (lockstep) and fill the process-specific fields.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ZeroCopySend, Serialize, Deserialize)]
#[type_name("hand_bus::CycleTelemetry@v3")]
#[repr(C)]
pub struct CycleTelemetry {
    /// Index of the cycle, from 0 (gaps are cycles skipped or records lost).
    pub cycle: u64,
    /// The absolute deadline (wake-up time) the cycle was scheduled for.
    pub deadline_ns: u64,
    /// When the process actually woke up.
    pub wake_ns: u64,
    /// When the work of the cycle ended.
    pub work_end_ns: u64,
    /// Overruns so far: cycles whose work ended after the next deadline.
    pub overruns: u64,
    /// Deadlines skipped so far because they had passed.
    pub skipped_cycles: u64,
    /// Duration of the work itself (`work_end_ns − wake_ns` unless the
    /// process measures a narrower section).
    pub compute_ns: u64,
    /// A process-specific latency: for the plant the sensor-to-actuator
    /// latency (state sampled → command for it applied); [`NOT_MEASURED`]
    /// where it does not apply.
    pub latency_ns: u64,
    /// Age of the vision estimate at use (controller); [`NOT_MEASURED`]
    /// where it does not apply.
    pub estimate_age_ns: u64,
    /// [`ProcessKind`] as `u32`, see [`CycleTelemetry::process_kind`].
    pub process: u32,
    /// Unused, always 0 (named padding, see [`PlantState::reserved`]).
    pub reserved: u32,
}

impl CycleTelemetry {
    /// A record of cycle `cycle` with every time zero and the optional
    /// measurements at [`NOT_MEASURED`].
    pub const fn new(process: ProcessKind, cycle: u64) -> Self {
        Self {
            cycle,
            deadline_ns: 0,
            wake_ns: 0,
            work_end_ns: 0,
            overruns: 0,
            skipped_cycles: 0,
            compute_ns: 0,
            latency_ns: NOT_MEASURED,
            estimate_age_ns: NOT_MEASURED,
            process: process.as_u32(),
            reserved: 0,
        }
    }

    /// The record of a real-time cycle, from what
    /// [`PeriodicCycle`](crate::PeriodicCycle) measured.
    pub const fn from_cycle(
        process: ProcessKind,
        start: &crate::CycleStart,
        end: &crate::CycleEnd,
    ) -> Self {
        let mut t = Self::new(process, start.cycle);
        t.deadline_ns = start.deadline_ns;
        t.wake_ns = start.wake_ns;
        t.work_end_ns = end.work_end_ns;
        t.overruns = end.overruns;
        t.skipped_cycles = end.skipped_cycles;
        t.compute_ns = end.work_end_ns.saturating_sub(start.wake_ns);
        t
    }

    /// Decodes [`CycleTelemetry::process`].
    pub const fn process_kind(&self) -> Option<ProcessKind> {
        ProcessKind::from_u32(self.process)
    }

    /// Wake-up latency of the cycle: `wake_ns − deadline_ns` (0 if negative).
    pub const fn wake_latency_ns(&self) -> u64 {
        self.wake_ns.saturating_sub(self.deadline_ns)
    }
}

/// A live change of the vision delay, published by the supervisor.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("hand_bus::ControlRequest@v3")]
#[repr(C)]
pub struct ControlRequest {
    /// Number of the request; the reply carries it back.
    pub seq: u64,
    /// New mean delay of the camera pipeline (ms).
    #[serde(with = "crate::json_f64")]
    pub delay_ms: f64,
    /// New jitter of the delay (ms).
    #[serde(with = "crate::json_f64")]
    pub jitter_ms: f64,
    /// New probability of dropping a frame, in [0, 1].
    #[serde(with = "crate::json_f64")]
    pub drop_probability: f64,
}

impl ControlRequest {
    /// The checks any receiver applies before its own range checks: all
    /// values finite, delays non-negative, probability within [0, 1].
    /// Returns [`ControlReply::OK`] or the error code of the first failure.
    pub fn basic_check(&self) -> u32 {
        if !(self.delay_ms.is_finite() && self.delay_ms >= 0.0) {
            ControlReply::ERR_DELAY
        } else if !(self.jitter_ms.is_finite() && self.jitter_ms >= 0.0) {
            ControlReply::ERR_JITTER
        } else if !(self.drop_probability.is_finite()
            && (0.0..=1.0).contains(&self.drop_probability))
        {
            ControlReply::ERR_DROP_PROBABILITY
        } else {
            ControlReply::OK
        }
    }
}

/// The answer to a [`ControlRequest`], published by the process that
/// handles it (vision).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend, Serialize, Deserialize)]
#[type_name("hand_bus::ControlReply@v3")]
#[repr(C)]
pub struct ControlReply {
    /// `seq` of the request answered.
    pub answers_seq: u64,
    /// Delay in force after the request (ms).
    #[serde(with = "crate::json_f64")]
    pub delay_ms: f64,
    /// Jitter in force after the request (ms).
    #[serde(with = "crate::json_f64")]
    pub jitter_ms: f64,
    /// Drop probability in force after the request.
    #[serde(with = "crate::json_f64")]
    pub drop_probability: f64,
    /// The largest delay the receiver accepts (ms).
    #[serde(with = "crate::json_f64")]
    pub max_delay_ms: f64,
    /// The delay at which the loop is predicted to lose stability, π/(2K)
    /// from the model's static gain (ms); NaN where the receiver does not
    /// know it.
    #[serde(with = "crate::json_f64")]
    pub predicted_critical_delay_ms: f64,
    /// 1 when the request was applied, 0 when refused.
    pub accepted: u32,
    /// [`ControlReply::OK`] or one of the `ERR_*` codes.
    pub error_code: u32,
}

impl ControlReply {
    /// Applied.
    pub const OK: u32 = 0;
    /// `delay_ms` not finite, negative, or beyond what the receiver accepts.
    pub const ERR_DELAY: u32 = 1;
    /// `jitter_ms` not finite, negative, or beyond what the receiver accepts.
    pub const ERR_JITTER: u32 = 2;
    /// `drop_probability` not finite or outside [0, 1].
    pub const ERR_DROP_PROBABILITY: u32 = 3;
    /// The receiver cannot change this setting while running.
    pub const ERR_NOT_SUPPORTED: u32 = 4;
    /// `delay_ms` is beyond what the receiver accepts live: the loop's
    /// predicted stability margin (see [`ControlReply::max_delay_ms`]).
    pub const ERR_DELAY_BEYOND_MARGIN: u32 = 5;

    /// True when the request was applied.
    pub const fn is_accepted(&self) -> bool {
        self.accepted != 0
    }

    /// A human-readable meaning of [`ControlReply::error_code`].
    pub const fn error_text(code: u32) -> &'static str {
        match code {
            Self::OK => "ok",
            Self::ERR_DELAY => "delay_ms must be finite, >= 0 and within the receiver's limit",
            Self::ERR_JITTER => "jitter_ms must be finite, >= 0 and within the receiver's limit",
            Self::ERR_DROP_PROBABILITY => "drop_probability must be finite and within [0, 1]",
            Self::ERR_NOT_SUPPORTED => "the receiver cannot change this setting while running",
            Self::ERR_DELAY_BEYOND_MARGIN => {
                "delay_ms is beyond the loop's predicted stability margin (max_delay_ms)"
            }
            _ => "unknown error code",
        }
    }
}

/// Bytes of the pixel payload of a [`VisionFrame`]: one 640 × 480 Mono8
/// frame, the default camera. A smaller configured frame uses the first
/// width · height bytes; a larger one does not fit and is refused by the
/// configuration.
pub const FRAME_PAYLOAD_BYTES: usize = 640 * 480;

/// One camera image, published by vision on `<instance>/vision/frame` for
/// every frame it renders (estimator mode `image`).
///
/// The 300 KB payload is why this type exists apart from the estimate: it
/// is written in place in a loaned shared-memory sample
/// ([`Publisher::publish_frame`](crate::Publisher::publish_frame)) and read
/// in place by a subscriber, never copied. Not `Copy`-sized in spirit: do
/// not pass it by value.
#[derive(Clone, Copy, ZeroCopySend)]
#[type_name("hand_bus::VisionFrame@v3")]
#[repr(C)]
pub struct VisionFrame {
    /// The camera's frame number (the delay line's `frame_seq`; it also
    /// seeds the frame's sensor noise).
    pub seq: u64,
    /// Exposure time stamp (monotonic or simulated ns).
    pub capture_time_ns: u64,
    /// Frames the camera captured before this one without an image of
    /// their own (several frames due in one step share the first one's
    /// image), since the process started: the frame numbers missing on
    /// this topic that were never published, as a recorder must tell them
    /// from frames it lost.
    pub frames_without_image: u64,
    /// Columns of the image in `payload`.
    pub width: u32,
    /// Rows of the image in `payload`.
    pub height: u32,
    /// Mono8 pixels, row-major, row 0 at the top: the first width · height
    /// bytes are the image, the rest is unspecified.
    pub payload: [u8; FRAME_PAYLOAD_BYTES],
}

/// A [`VisionFrame`] but its pixels: what
/// [`Publisher::publish_frame`](crate::Publisher::publish_frame) writes
/// before it hands the payload to the renderer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct FrameHeader {
    /// [`VisionFrame::seq`].
    pub seq: u64,
    /// [`VisionFrame::capture_time_ns`].
    pub capture_time_ns: u64,
    /// [`VisionFrame::frames_without_image`].
    pub frames_without_image: u64,
    /// [`VisionFrame::width`].
    pub width: u32,
    /// [`VisionFrame::height`].
    pub height: u32,
}

impl VisionFrame {
    /// The image: the first width · height bytes of the payload (empty if
    /// the header claims more than the payload holds).
    pub fn image(&self) -> &[u8] {
        let n = (self.width as usize).saturating_mul(self.height as usize);
        self.payload.get(..n).unwrap_or(&[])
    }
}

impl core::fmt::Debug for VisionFrame {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        // The pixels are 300 KB: the header says what the frame is.
        f.debug_struct("VisionFrame")
            .field("seq", &self.seq)
            .field("capture_time_ns", &self.capture_time_ns)
            .field("frames_without_image", &self.frames_without_image)
            .field("width", &self.width)
            .field("height", &self.height)
            .finish_non_exhaustive()
    }
}

/// Names of the histograms of [`StackAggregates::histograms`], in its
/// order (each is `histograms/NAME.hgrm` of the run's report).
pub const AGGREGATE_HISTOGRAMS: [&str; 8] = [
    "plant_wakeup",
    "vision_wakeup",
    "controller_wakeup",
    "plant_compute",
    "vision_compute",
    "controller_compute",
    "sensor_to_actuator",
    "estimate_age",
];

/// What the supervisor knows of one child process, in a [`StackAggregates`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("hand_bus::ProcessAggregate@v3")]
#[repr(C)]
pub struct ProcessAggregate {
    /// One of the `ProcessAggregate::STATE_*` values.
    pub state: u32,
    /// 1 when the process obtained SCHED_FIFO, 0 otherwise.
    pub fifo_granted: u32,
    /// Cycles whose telemetry the supervisor recorded (the report's
    /// `processes.NAME.telemetry_records`).
    pub cycles: u64,
    /// Deadline misses (overruns) it reported.
    pub deadline_misses: u64,
    /// Cycles whose telemetry never came.
    pub sequence_gaps: u64,
    /// Times it was restarted.
    pub restarts: u64,
    /// Plant: watchdog trips; others: 0.
    pub watchdog_trips: u64,
    /// Plant: episodes on its hold (no fresh command); others: 0.
    pub hold_episodes: u64,
    /// Times it went silent (no telemetry for the heartbeat timeout).
    pub silences: u64,
}

impl ProcessAggregate {
    /// Started, not yet `READY`.
    pub const STATE_STARTING: u32 = 0;
    /// Running and heard from.
    pub const STATE_RUNNING: u32 = 1;
    /// No telemetry for the heartbeat timeout (held, not killed).
    pub const STATE_SILENT: u32 = 2;
    /// Exited; restarted if the policy allows.
    pub const STATE_DOWN: u32 = 3;
    /// Stopped at the end of the run.
    pub const STATE_STOPPED: u32 = 4;

    /// The state as a word for displays.
    pub const fn state_text(&self) -> &'static str {
        match self.state {
            Self::STATE_STARTING => "starting",
            Self::STATE_RUNNING => "running",
            Self::STATE_SILENT => "silent",
            Self::STATE_DOWN => "down",
            Self::STATE_STOPPED => "stopped",
            _ => "unknown",
        }
    }
}

/// One latency histogram in a [`StackAggregates`]: since the start and over
/// the newest closed one-second interval, ns (0 when empty).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, ZeroCopySend)]
#[type_name("hand_bus::HistogramAggregate@v3")]
#[repr(C)]
pub struct HistogramAggregate {
    /// Values since the start.
    pub count: u64,
    /// Median since the start.
    pub p50_ns: u64,
    /// 99th percentile since the start.
    pub p99_ns: u64,
    /// Largest value since the start.
    pub max_ns: u64,
    /// The second of the run the last interval covers.
    pub last_second: u64,
    /// Values in the last interval.
    pub last_count: u64,
    /// Median of the last interval.
    pub last_p50_ns: u64,
    /// 99th percentile of the last interval.
    pub last_p99_ns: u64,
    /// Largest value of the last interval.
    pub last_max_ns: u64,
}

/// The supervisor's aggregates of a running stack, published once a second
/// on `<instance>/supervisor/aggregates` (and once more, flagged
/// [`StackAggregates::PHASE_FINISHED`], with the report's own figures when
/// the report is written), so that a viewer attaching mid-run sees the
/// whole run.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[type_name("hand_bus::StackAggregates@v3")]
#[repr(C)]
pub struct StackAggregates {
    /// Number of this snapshot, +1 per snapshot.
    pub seq: u64,
    /// The run's time by the plant (its newest state), ns.
    pub run_time_ns: u64,
    /// The run's configured length, ns.
    pub duration_ns: u64,
    /// Rows of the timeseries written so far.
    pub rows_written: u64,
    /// Per child: plant, vision, controller.
    pub processes: [ProcessAggregate; 3],
    /// Per histogram, in the order of [`AGGREGATE_HISTOGRAMS`].
    pub histograms: [HistogramAggregate; 8],
    /// The camera latency in force at the newest row, ms (NaN before one).
    pub vision_delay_ms: f64,
    /// The age of the estimate the controller used at the newest row, ms.
    pub estimate_age_ms: f64,
    /// The loop gain K from the model's static gain, s⁻¹ (NaN if none).
    pub loop_gain_per_s: f64,
    /// The predicted critical delay π/(2K), ms (NaN if none).
    pub predicted_critical_delay_ms: f64,
    /// `PHASE_*`.
    pub phase: u32,
    /// 0 real time, 1 lockstep.
    pub mode: u32,
    /// 0 STP, 1 integral.
    pub controller: u32,
    /// Always 0 (written, so no stale memory travels in the padding).
    pub reserved: u32,
}

impl StackAggregates {
    /// The run is recording.
    pub const PHASE_RUNNING: u32 = 1;
    /// The run is over and its report written; the figures are the
    /// report's.
    pub const PHASE_FINISHED: u32 = 2;
}

// Layout guards: a change of any sample type makes these fail to compile.
// Bump LAYOUT_VERSION and the `type_name`s, then write the new sizes here.
const _: () = assert!(core::mem::size_of::<PlantState>() == 7 * 8 + 3 * 8 + 16 * 8 + 4 * 8 + 8);
const _: () = assert!(core::mem::size_of::<VisionEstimate>() == 5 * 8 + 2 * 8 + 8 + 2 * 4);
const _: () = assert!(core::mem::size_of::<TorqueCommand>() == 5 * 8 + 14 * 8);
const _: () = assert!(
    core::mem::size_of::<PlantRecord>()
        == core::mem::size_of::<PlantState>() + core::mem::size_of::<TorqueCommand>() + 5 * 8 + 8
);
const _: () = assert!(core::mem::size_of::<CycleTelemetry>() == 9 * 8 + 8);
const _: () = assert!(core::mem::size_of::<ControlRequest>() == 4 * 8);
const _: () = assert!(core::mem::size_of::<ControlReply>() == 6 * 8 + 8);
const _: () = assert!(core::mem::size_of::<VisionFrame>() == 3 * 8 + 2 * 4 + FRAME_PAYLOAD_BYTES);
const _: () = assert!(core::mem::size_of::<ProcessAggregate>() == 2 * 4 + 7 * 8);
const _: () = assert!(core::mem::size_of::<HistogramAggregate>() == 9 * 8);
const _: () = assert!(
    core::mem::size_of::<StackAggregates>()
        == 4 * 8 + 3 * (2 * 4 + 7 * 8) + 8 * 9 * 8 + 4 * 8 + 4 * 4
);

#[cfg(test)]
mod tests {
    use super::*;

    fn name<T: ZeroCopySend>() -> &'static str {
        // SAFETY: `type_name` is `unsafe` only because a wrong manual
        // implementation could lie about the type; ours come from the derive.
        unsafe { <T as ZeroCopySend>::type_name() }
    }

    #[test]
    fn type_names_carry_the_layout_version() {
        let suffix = format!("@v{LAYOUT_VERSION}");
        for n in [
            name::<PlantState>(),
            name::<VisionEstimate>(),
            name::<TorqueCommand>(),
            name::<PlantRecord>(),
            name::<CycleTelemetry>(),
            name::<ControlRequest>(),
            name::<ControlReply>(),
            name::<VisionFrame>(),
            name::<ProcessAggregate>(),
            name::<HistogramAggregate>(),
            name::<StackAggregates>(),
        ] {
            assert!(n.starts_with("hand_bus::"), "{n}");
            assert!(n.ends_with(&suffix), "{n} lacks {suffix}");
        }
    }

    #[test]
    fn process_kind_round_trips_and_rejects_unknown() {
        for p in ProcessKind::ALL {
            assert_eq!(ProcessKind::from_u32(p.as_u32()), Some(p));
        }
        assert_eq!(ProcessKind::from_u32(0), None);
        assert_eq!(ProcessKind::from_u32(99), None);
    }

    #[test]
    fn joint_and_torque_accessors_keep_the_paper_order() {
        let mut s = PlantState::default();
        s.set_joint_angles([1.0, 2.0, 3.0, 4.0, 5.0]);
        s.set_joint_rates([6.0, 7.0, 8.0, 9.0, 10.0]);
        assert_eq!(s.theta13, 3.0);
        assert_eq!(s.theta21, 4.0);
        assert_eq!(s.dtheta22, 10.0);
        assert_eq!(s.joint_angles(), [1.0, 2.0, 3.0, 4.0, 5.0]);
        assert_eq!(s.joint_rates(), [6.0, 7.0, 8.0, 9.0, 10.0]);

        let mut c = TorqueCommand::default();
        c.set_torques([0.1, 0.2, 0.3, 0.4, 0.5]);
        assert_eq!(c.u21, 0.4);
        assert!(c.is_finite());
        c.u13 = f64::NAN;
        assert!(!c.is_finite());
    }

    #[test]
    fn flags_are_distinct_bits() {
        let all = [
            PlantState::WATCHDOG_SAFE_OUTPUT,
            PlantState::COMMAND_REFUSED,
            PlantState::GRASP_LOST,
            PlantState::STOPPING,
            PlantState::HOLDING,
            PlantState::COMMAND_CLAMPED,
        ];
        let s = PlantState {
            flags: PlantState::GRASP_LOST | PlantState::STOPPING,
            ..Default::default()
        };
        assert!(s.has_flag(PlantState::GRASP_LOST));
        assert!(!s.has_flag(PlantState::WATCHDOG_SAFE_OUTPUT));
        assert_eq!(all.iter().fold(0, |a, f| a | f).count_ones(), 6);
    }

    #[test]
    fn control_request_basic_check() {
        let ok = ControlRequest {
            seq: 1,
            delay_ms: 50.0,
            jitter_ms: 2.0,
            drop_probability: 0.1,
        };
        assert_eq!(ok.basic_check(), ControlReply::OK);
        let bad = ControlRequest {
            delay_ms: -1.0,
            ..ok
        };
        assert_eq!(bad.basic_check(), ControlReply::ERR_DELAY);
        let bad = ControlRequest {
            jitter_ms: f64::INFINITY,
            ..ok
        };
        assert_eq!(bad.basic_check(), ControlReply::ERR_JITTER);
        let bad = ControlRequest {
            drop_probability: 1.5,
            ..ok
        };
        assert_eq!(bad.basic_check(), ControlReply::ERR_DROP_PROBABILITY);
    }
}
