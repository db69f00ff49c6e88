//! The stack's one configuration file, `stack.toml`.
//!
//! The file is written by people, so its units are the ones people write:
//! millimetres, grams, degrees, milliseconds, each suffixed in the field name
//! (`object_width_mm`, `initial_theta11_deg`). Everything inside the stack is
//! SI; the conversions live in this module and its tables' modules, and
//! nowhere else ([`StackConfig::hand_params`], [`StackConfig::stp_gains`],
//! ...).
//!
//! Every field has a default, and the defaults are the paper's experiment
//! (Table II with the completions of `docs/model.md#parameters`), so running with no file,
//! or with an empty one, is the paper's run. Every table refuses unknown
//! fields: a misspelt field silently taking its default would run a different
//! experiment from the one the operator wrote down.
//!
//! Length and mass conversions go through the decimal text of the number
//! ([`decimal_shift`]) rather than a multiplication by 1e-3, so that
//! `object_width_mm = 51.7` gives exactly the `f64` nearest to 0.0517 m, the
//! same bits as `HandParams::default()`: the default file and the library
//! defaults describe bit-identical runs.
//!
//! Each table's type, its checks and its translation into SI live in the
//! table's module ([`plant`], [`canopen`], [`vision`], [`controller`],
//! [`supervisor`], [`realtime`]), every check built from the same range
//! helpers and reporting the one [`ConfigError`]. No table's module reads
//! another's: a check that needs a value of another table (the plant's
//! control period, the object's sides) is given it by
//! [`StackConfig::validate`].

use std::path::Path;

use camera_model::{CameraConfig, ImageConfig};
use control_laws::{IntegralGains, StpGains, Trajectory};
use hand_model::HandParams;
use serde::{Deserialize, Serialize};

use crate::faults::{Fault, FaultKind, FaultPlan, FaultProcess};
use check::range;

pub mod canopen;
mod check;
pub mod controller;
pub mod plant;
pub mod realtime;
pub mod supervisor;
mod units;
pub mod vision;

pub use camera_model::JitterDistribution;
pub use canopen::{CanTransportKind, CanopenTable, PlantBackend, TendonTable};
pub use check::ConfigError;
pub use controller::{
    ControllerConfig, ControllerKind, RampConfig, SineConfig, StaircaseConfig, TrajectoryConfig,
};
pub use plant::PlantConfig;
pub use realtime::{RealtimeConfig, WaitStrategy};
pub use supervisor::{OnChildFailure, SupervisorConfig};
pub use units::decimal_shift;
pub(crate) use units::ms_to_ns;
pub use vision::{
    check_timing, DelayChange, EstimatorKind, ImageSettings, ResolvedVision, TimingField,
    TimingOutOfRange, VisionConfig, VisionPreset, MAX_JITTER_MS, MAX_LATENCY_MS,
};

/// How the stack runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "lowercase")]
pub enum Mode {
    /// Every process on its own clock; the plant at the control rate,
    /// applying the newest command (zero-order hold).
    Realtime,
    /// The plant is the clock master and waits for the command of each
    /// sample: simulated time, as fast as the machine allows, bit-identical
    /// to `supervisor simulate`.
    Lockstep,
}

impl Mode {
    /// The name on the command line and in reports.
    pub fn as_str(self) -> &'static str {
        match self {
            Mode::Realtime => "realtime",
            Mode::Lockstep => "lockstep",
        }
    }
}

/// The whole `stack.toml`: one table per process, plus real-time settings.
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct StackConfig {
    /// The hand model (or, later, the real hand's I/O).
    pub plant: PlantConfig,
    /// The simulated camera.
    pub vision: VisionConfig,
    /// The controller and the desired trajectory.
    pub controller: ControllerConfig,
    /// The supervisor: run length, liveness, instance name.
    pub supervisor: SupervisorConfig,
    /// Scheduling of the processes in real-time mode. Empty by default.
    pub realtime: RealtimeConfig,
    /// Faults injected on purpose (`[[faults]]`): see [`crate::faults`].
    pub faults: Vec<Fault>,
}

/// A configuration file is text of a few kilobytes; anything past this is
/// not one (a device, a log given by mistake).
pub const MAX_CONFIG_BYTES: u64 = 1 << 20;

/// Reads a configuration file: a regular file of at most
/// [`MAX_CONFIG_BYTES`]. A FIFO, a device or a directory is refused at
/// once: opened without blocking and looked at before a byte is read, so a
/// `--config` pointing at one neither hangs nor reads forever.
fn read_config_text(path: &Path) -> std::io::Result<String> {
    use std::io::Read;
    use std::os::unix::fs::OpenOptionsExt;
    let file = std::fs::OpenOptions::new()
        .read(true)
        .custom_flags(libc::O_NONBLOCK)
        .open(path)?;
    let meta = file.metadata()?;
    if !meta.is_file() {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            "not a regular file; give a TOML file such as the report's config.toml",
        ));
    }
    let mut text = String::new();
    file.take(MAX_CONFIG_BYTES + 1).read_to_string(&mut text)?;
    if text.len() as u64 > MAX_CONFIG_BYTES {
        return Err(std::io::Error::new(
            std::io::ErrorKind::InvalidInput,
            format!("larger than {MAX_CONFIG_BYTES} bytes, too large to be a configuration"),
        ));
    }
    Ok(text)
}

impl StackConfig {
    /// Reads and validates `stack.toml`; `None` gives the defaults, which
    /// are the paper's experiment.
    pub fn load(path: Option<&Path>) -> Result<StackConfig, ConfigError> {
        let Some(path) = path else {
            let config = StackConfig::default();
            config.validate()?;
            return Ok(config);
        };
        let text = read_config_text(path).map_err(|source| ConfigError::Read {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_toml_str(&text, path)
    }

    /// Parses and validates configuration text; `origin` names it in
    /// messages (a file name, or e.g. `<command line>`).
    pub fn from_toml_str(text: &str, origin: &Path) -> Result<StackConfig, ConfigError> {
        let config: StackConfig = toml::from_str(text).map_err(|e| ConfigError::Parse {
            path: origin.to_path_buf(),
            message: e.to_string(),
        })?;
        config.validate()?;
        Ok(config)
    }

    /// The effective configuration as TOML: every field, defaults and the
    /// preset's camera values written out, so that a run's report says
    /// exactly what ran and the text loads back to the same configuration.
    /// (TOML has no null: an unset optional field, such as a real-time
    /// priority, is left out, which is how it reads back unset.)
    pub fn to_toml_string(&self) -> String {
        let effective = StackConfig {
            vision: self.vision.with_preset_written_out(),
            ..self.clone()
        };
        toml::to_string(&effective)
            .expect("StackConfig holds only numbers, strings, arrays and tables: always TOML")
    }

    /// Checks every number is finite and physically sensible, and the
    /// fields agree with each other. The first problem found is reported,
    /// with the field's full TOML path, its value and the accepted range.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let p = &self.plant;
        p.validate()?;
        self.vision
            .validate(p.object_width_mm, p.object_height_mm)?;
        self.controller.validate(p.control_period_ms)?;
        self.supervisor.validate(p.control_period_ms)?;
        self.realtime.validate()?;
        self.validate_faults()
    }

    /// Each `[[faults]]` entry within the run, sensible, and no two of one
    /// process overlapping (the schedule would not say which applies).
    fn validate_faults(&self) -> Result<(), ConfigError> {
        let duration = self.supervisor.duration_s;
        for (i, f) in self.faults.iter().enumerate() {
            let field = |name: &str| format!("faults[{i}].{name}");
            range(&field("at_s"), f.at_s, 0.0, duration, "s, within the run")?;
            range(&field("duration_ms"), f.duration_ms, 0.001, 1e6, "ms")?;
            if f.kind == FaultKind::CameraLoss && f.process != FaultProcess::Vision {
                return Err(ConfigError::invalid(
                    field("process"),
                    format!("{:?}", f.process.as_str()),
                    "cannot have a camera loss",
                    "\"vision\" for kind = \"camera_loss\"",
                ));
            }
            if f.kind == FaultKind::Kill && f.at_s <= 0.0 {
                return Err(ConfigError::invalid(
                    field("at_s"),
                    f.at_s,
                    "kills a process before it ever ran",
                    "a time after the start of the run, > 0 (s)",
                ));
            }
            let overlap = self.faults[..i].iter().position(|g| {
                g.process == f.process && g.start_ns() < f.end_ns() && f.start_ns() < g.end_ns()
            });
            if let Some(j) = overlap {
                return Err(ConfigError::invalid(
                    field("at_s"),
                    f.at_s,
                    format!("overlaps faults[{j}] of the same process"),
                    "faults of one process one after the other",
                ));
            }
        }
        Ok(())
    }

    /// The fault schedule resolved to control samples.
    pub fn fault_plan(&self) -> FaultPlan {
        FaultPlan::new(&self.faults, self.control_period_ns())
    }

    /// `[controller] max_estimate_age_ms` in ns, if set.
    pub fn max_estimate_age_ns(&self) -> Option<u64> {
        self.controller.max_estimate_age_ms.map(ms_to_ns)
    }

    /// Selects `backend`; for `canopen` the control period becomes the CAN
    /// cycle (see [`canopen`]).
    pub fn select_backend(&mut self, backend: PlantBackend) {
        self.plant.backend = backend;
        if backend == PlantBackend::Canopen {
            self.plant.control_period_ms = self.plant.canopen.cycle_period_ms;
        }
    }

    /// Whether this configuration can run in `mode`: the `canopen`
    /// backend cannot run in lockstep (the drives and the hand keep their
    /// own time; only the simulated plant can wait for each command).
    pub fn check_mode(&self, mode: Mode) -> Result<(), ConfigError> {
        if mode == Mode::Lockstep && self.plant.backend == PlantBackend::Canopen {
            return Err(ConfigError::invalid(
                "plant.backend",
                "\"canopen\"",
                "cannot run in lockstep mode (the drives and the hand keep their own time; only the simulated plant can wait for each command)",
                "--mode realtime with backend \"canopen\", or backend \"sim\" for lockstep",
            ));
        }
        Ok(())
    }

    /// The hand model's parameters in SI. The joint viscous friction and
    /// stiffness are those for the configured controller (the `integral_`
    /// fields for Eq. 12). The stiffness's rest angles are the Table II
    /// θ₁₁, θ₂₁; the closed loop moves them to the initial grasp's
    /// equilibrium once it has found it.
    pub fn hand_params(&self) -> HandParams {
        let p = &self.plant;
        let mm = |x: f64| decimal_shift(x, -3);
        let g = |x: f64| decimal_shift(x, -3);
        HandParams {
            gravity: p.gravity_m_per_s2,
            object_width: mm(p.object_width_mm),
            object_height: mm(p.object_height_mm),
            object_mass: g(p.object_mass_g),
            base_half_distance: mm(p.base_distance_mm) / 2.0,
            fingertip_radius: mm(p.fingertip_radius_mm),
            young_modulus: decimal_shift(p.young_modulus_mpa, 6),
            index_link_mass: p.link_masses_index_g.map(g),
            thumb_link_mass: p.link_masses_thumb_g.map(g),
            index_link_length: p.link_lengths_index_mm.map(mm),
            thumb_link_length: p.link_lengths_thumb_mm.map(mm),
            link_width: mm(p.link_width_mm),
            fingertip_damping_normal: p.fingertip_damping_normal_ns_per_m,
            fingertip_damping_tangential: p.fingertip_damping_tangential_ns_per_m,
            joint_viscous_friction: self.joint_viscous_friction(),
            joint_stiffness: self.joint_stiffness(),
            joint_rest: [
                p.initial_theta11_deg.to_radians(),
                p.initial_theta21_deg.to_radians(),
            ],
            index_fixed_joint: p.index_fixed_joint_deg.to_radians(),
            thumb_fixed_joint: p.thumb_fixed_joint_deg.to_radians(),
            initial_index_joints: [
                p.initial_theta11_deg.to_radians(),
                p.initial_theta12_deg.to_radians(),
                p.initial_theta13_deg.to_radians(),
            ],
            initial_thumb_joints: [
                p.initial_theta21_deg.to_radians(),
                p.initial_theta22_deg.to_radians(),
            ],
            initial_object_orientation: p.initial_theta_o_deg.to_radians(),
        }
    }

    /// The joint viscous friction that applies to the configured controller,
    /// N·m·s/rad.
    pub fn joint_viscous_friction(&self) -> f64 {
        match self.controller.kind {
            ControllerKind::Stp => self.plant.joint_viscous_friction_nms_per_rad,
            ControllerKind::Integral => self.plant.integral_joint_viscous_friction_nms_per_rad,
        }
    }

    /// The passive joint stiffness that applies to the configured
    /// controller, N·m/rad.
    pub fn joint_stiffness(&self) -> f64 {
        match self.controller.kind {
            ControllerKind::Stp => self.plant.joint_stiffness_nm_per_rad,
            ControllerKind::Integral => self.plant.integral_joint_stiffness_nm_per_rad,
        }
    }

    /// STP gains in SI.
    pub fn stp_gains(&self) -> StpGains {
        self.controller.stp_gains()
    }

    /// Integral-controller gains in SI.
    pub fn integral_gains(&self) -> IntegralGains {
        self.controller.integral_gains()
    }

    /// θ_o^d(t) in radians.
    pub fn trajectory(&self) -> Trajectory {
        self.controller.trajectory.to_trajectory()
    }

    /// The camera, in integer nanoseconds (frame period = round(1e9 / rate)).
    pub fn camera(&self) -> CameraConfig {
        self.vision.camera()
    }

    /// The rendered image of estimator `image`, in SI: `[vision.image]`,
    /// the plant's object, the camera's seed (which, with the frame number,
    /// seeds each frame's sensor noise).
    pub fn image_config(&self) -> ImageConfig {
        self.vision
            .image_config(self.plant.object_width_mm, self.plant.object_height_mm)
    }

    /// The jitter's distribution, with the preset applied.
    pub fn jitter_distribution(&self) -> JitterDistribution {
        self.vision.resolved().jitter_distribution
    }

    /// Physics steps per control sample.
    pub fn substeps_per_sample(&self) -> u32 {
        self.plant.substeps_per_sample
    }

    /// Control sample period, s.
    pub fn control_period_s(&self) -> f64 {
        decimal_shift(self.plant.control_period_ms, -3)
    }

    /// Control sample period, integer ns (the clocks of the stack count ns).
    pub fn control_period_ns(&self) -> u64 {
        ms_to_ns(self.plant.control_period_ms)
    }

    /// The integrator's step h = control period / substeps, s.
    pub fn physics_step_s(&self) -> f64 {
        self.control_period_s() / f64::from(self.plant.substeps_per_sample)
    }

    /// Plant watchdog, ns.
    pub fn watchdog_ns(&self) -> u64 {
        ms_to_ns(self.plant.watchdog_ms)
    }

    /// The thumb squeeze θ₂₁^d − θ₂₁(0), rad.
    pub fn thumb_squeeze_rad(&self) -> f64 {
        self.controller.thumb_squeeze_deg.to_radians()
    }

    /// Which controller runs.
    pub fn controller_kind(&self) -> ControllerKind {
        self.controller.kind
    }

    /// Length of the run, s.
    pub fn duration_s(&self) -> f64 {
        self.supervisor.duration_s
    }

    /// Number of control samples in the run, round(duration / period).
    pub fn total_samples(&self) -> u64 {
        (self.supervisor.duration_s * 1e9 / self.control_period_ns() as f64).round() as u64
    }

    /// How long a silent child may stay silent, ns.
    pub fn heartbeat_timeout_ns(&self) -> u64 {
        ms_to_ns(self.supervisor.heartbeat_timeout_ms)
    }

    /// The service-name prefix.
    pub fn instance(&self) -> &str {
        &self.supervisor.instance
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<StackConfig, ConfigError> {
        StackConfig::from_toml_str(text, Path::new("stack.toml"))
    }

    fn invalid_message(text: &str) -> String {
        match parse(text) {
            Err(e) => e.to_string(),
            Ok(c) => panic!("accepted {text:?} as {c:?}"),
        }
    }

    #[test]
    fn defaults_are_the_papers_run() {
        let c = StackConfig::load(None).unwrap();
        let h = c.hand_params();
        // Exact: the same bits as the library defaults.
        assert_eq!(h.object_width, 0.0517);
        assert_eq!(h.young_modulus, 0.232e6);
        assert_eq!(
            h.initial_index_joints[0],
            -40.0 * std::f64::consts::PI / 180.0
        );
        assert_eq!(h.base_half_distance, 0.065);
        assert_eq!(h.index_link_mass, [0.088, 0.088, 0.088, 0.060]);
        assert_eq!(h.joint_viscous_friction, 0.0);
        assert_eq!(h, HandParams::default());
        let g = c.stp_gains();
        assert_eq!(g.ki, 0.2);
        assert_eq!(
            (g.kp_index, g.kp_thumb, g.kd, g.integrator_sign),
            (50.0, 12.0, 1.0, -1.0)
        );
        assert_eq!(g, StpGains::default());
        assert_eq!(c.trajectory(), Trajectory::default());
        assert_eq!(c.camera(), CameraConfig::default());
        assert_eq!(
            c.integral_gains(),
            IntegralGains {
                ki: 0.6,
                sign: -1.0
            }
        );
        assert_eq!(c.substeps_per_sample(), 10);
        assert_eq!(c.control_period_s(), 0.001);
        assert_eq!(c.control_period_ns(), 1_000_000);
        assert_eq!(c.physics_step_s(), 0.001 / 10.0);
        assert_eq!(c.thumb_squeeze_rad(), 2.0_f64.to_radians());
        assert_eq!(c.controller_kind(), ControllerKind::Stp);
        assert_eq!(c.duration_s(), 21.0);
        assert_eq!(c.total_samples(), 21_000);
        assert_eq!(c.watchdog_ns(), 20_000_000);
        assert_eq!(c.instance(), "hand");
        // An empty file is the same as no file.
        assert_eq!(parse("").unwrap(), c);
    }

    #[test]
    fn integral_controller_gets_the_motor_friction() {
        let c = parse("[controller]\nkind = \"integral\"\n").unwrap();
        assert_eq!(c.controller_kind(), ControllerKind::Integral);
        assert_eq!(c.hand_params().joint_viscous_friction, 0.1);
        assert_eq!(c.hand_params().joint_stiffness, 5.0);
        assert_eq!(StackConfig::default().hand_params().joint_stiffness, 0.0);
    }

    #[test]
    fn human_units_convert_to_si() {
        let c = parse(
            r#"
            [plant]
            object_width_mm = 60
            link_masses_index_g = [88, 88, 88, 61]
            young_modulus_mpa = 1.5
            initial_theta11_deg = -35.5
            [controller]
            kp_index_nm_per_rad = 40
            ki_stp_per_s = 0.3
            [vision]
            latency_ms = 12.5
            frame_rate_hz = 60
            noise_std_deg = 0.1
            "#,
        )
        .unwrap();
        let h = c.hand_params();
        assert_eq!(h.object_width, 0.060);
        assert_eq!(h.index_link_mass[3], 0.061);
        assert_eq!(h.young_modulus, 1.5e6);
        assert_eq!(h.initial_index_joints[0], -35.5_f64.to_radians());
        assert_eq!(c.stp_gains().kp_index, 40.0);
        assert_eq!(c.stp_gains().ki, 0.3);
        let cam = c.camera();
        assert_eq!(cam.latency_ns, 12_500_000);
        assert_eq!(cam.frame_period_ns, 16_666_667);
        assert_eq!(cam.noise_std_rad, 0.1_f64.to_radians());
        let c = parse(
            "[vision]\njitter_ms = 2\njitter_distribution = \"exponential\"\nburst_drop_probability = 0.01\nburst_length = 30\n",
        )
        .unwrap();
        let cam = c.camera();
        assert_eq!(cam.jitter_ns, 2_000_000);
        assert_eq!(
            cam.jitter_distribution,
            camera_model::JitterDistribution::Exponential
        );
        assert_eq!((cam.burst_drop_probability, cam.burst_length), (0.01, 30));
    }

    #[test]
    fn unknown_field_is_refused_by_name() {
        let m = invalid_message("[plant]\nobject_widht_mm = 50\n");
        assert!(m.contains("object_widht_mm"), "{m}");
        assert!(m.contains("stack.toml"), "{m}");
        // serde lists what would have been accepted.
        assert!(m.contains("object_width_mm"), "{m}");
        let m = invalid_message("[camera]\nlatency_ms = 3\n");
        assert!(m.contains("camera") && m.contains("vision"), "{m}");
        let m = invalid_message("[controller.trajectory]\nkind = \"staircase\"\nlevel_deg = [1]\n");
        assert!(m.contains("level_deg"), "{m}");
        let m = invalid_message("[controller.trajectory]\nkind = \"zigzag\"\n");
        assert!(m.contains("zigzag"), "{m}");
    }

    #[test]
    fn syntax_error_names_the_file_and_line() {
        let m = invalid_message("[plant]\nobject_width_mm = = 3\n");
        assert!(m.contains("stack.toml") && m.contains("line 2"), "{m}");
    }

    #[test]
    fn out_of_range_is_refused_with_field_value_and_range() {
        let m = invalid_message("[plant]\nobject_width_mm = -3\n");
        assert_eq!(
            m,
            "invalid configuration: plant.object_width_mm = -3 is out of range; accepted: 1 to 500 (mm)"
        );
        let e = parse("[plant]\nobject_width_mm = -3\n").unwrap_err();
        assert_eq!(e.field(), Some("plant.object_width_mm"));
        let m = invalid_message("[plant]\nlink_masses_thumb_g = [88, 0, 60]\n");
        assert!(
            m.contains("plant.link_masses_thumb_g[1] = 0 is out of range"),
            "{m}"
        );
        let m = invalid_message("[vision]\ndrop_probability = 1.5\n");
        assert!(
            m.contains("vision.drop_probability = 1.5") && m.contains("0 to 1"),
            "{m}"
        );
        let m = invalid_message("[vision]\nlatency_ms = -1\n");
        assert!(m.contains("vision.latency_ms = -1"), "{m}");
        let m = invalid_message("[plant]\nsubsteps_per_sample = 0\n");
        assert!(
            m.contains("plant.substeps_per_sample = 0") && m.contains("1 to"),
            "{m}"
        );
        let m = invalid_message("[controller.trajectory]\nkind = \"staircase\"\nlevels_deg = []\n");
        assert!(
            m.contains("controller.trajectory.levels_deg = [] is empty"),
            "{m}"
        );
        let m = invalid_message("[controller]\nstp_integrator_sign = 0.5\n");
        assert!(
            m.contains("controller.stp_integrator_sign = 0.5") && m.contains("-1 or 1"),
            "{m}"
        );
        let m = invalid_message("[realtime]\nplant_priority = 100\n");
        assert!(
            m.contains("realtime.plant_priority = 100") && m.contains("0 to 99"),
            "{m}"
        );
        let m = invalid_message("[plant]\nwatchdog_ms = 0.5\n");
        assert!(
            m.contains("plant.watchdog_ms = 0.5") && m.contains("control_period_ms"),
            "{m}"
        );
        let m = invalid_message("[supervisor]\ninstance = \"a/b\"\n");
        assert!(m.contains("supervisor.instance = \"a/b\""), "{m}");
        let m = invalid_message("[vision]\nburst_drop_probability = -0.1\n");
        assert!(m.contains("vision.burst_drop_probability = -0.1"), "{m}");
        // Range ends are accepted.
        parse("[plant]\nobject_width_mm = 500\n[vision]\ndrop_probability = 1\n").unwrap();
    }

    #[test]
    fn non_finite_values_are_refused() {
        let m = invalid_message("[plant]\nobject_width_mm = nan\n");
        assert_eq!(
            m,
            "invalid configuration: plant.object_width_mm = NaN is not a finite number; accepted: 1 to 500 (mm)"
        );
        let m = invalid_message("[controller]\nkd_nms_per_rad = inf\n");
        assert!(
            m.contains("controller.kd_nms_per_rad = inf is not a finite number"),
            "{m}"
        );
        let m = invalid_message("[vision]\nlatency_ms = -inf\n");
        assert!(m.contains("vision.latency_ms = -inf"), "{m}");
        let m = invalid_message("[controller.trajectory]\nkind = \"ramp\"\nrate_deg_per_s = nan\n");
        assert!(
            m.contains("controller.trajectory.rate_deg_per_s = NaN"),
            "{m}"
        );
    }

    #[test]
    fn effective_config_round_trips() {
        for text in [
            "",
            "[vision]\npreset = \"camera30\"\nseed = 7\n",
            "[vision]\njitter_ms = 1.5\njitter_distribution = \"normal\"\nburst_length = 3\n",
            "[controller]\nkind = \"integral\"\n[controller.trajectory]\nkind = \"sine\"\namplitude_deg = 2\n",
            "[controller.trajectory]\nkind = \"ramp\"\nend_deg = -4\n[realtime]\nplant_priority = 80\nwait_strategy = \"spin-then-block\"\n",
        ] {
            let c = parse(text).unwrap();
            let written = c.to_toml_string();
            let back = parse(&written).unwrap_or_else(|e| panic!("{e}\n{written}"));
            // The same run: every conversion agrees ...
            assert_eq!(back.hand_params(), c.hand_params());
            assert_eq!(back.camera(), c.camera());
            assert_eq!(back.trajectory(), c.trajectory());
            assert_eq!(back.realtime, c.realtime);
            // ... and the text is a fixed point.
            assert_eq!(back.to_toml_string(), written);
        }
        // Every field is written, defaults included.
        let written = StackConfig::default().to_toml_string();
        for field in [
            "object_width_mm = 51.7",
            "young_modulus_mpa = 0.232",
            "initial_theta11_deg = -40.0",
            "ki_stp_per_s = 0.2",
            "frame_rate_hz = 1000.0",
            "latency_ms = 0.0",
            "kind = \"staircase\"",
            "levels_deg = [",
            "duration_s = 21.0",
            "wait_strategy = \"block\"",
            "[realtime]",
        ] {
            assert!(written.contains(field), "{field} missing from\n{written}");
        }
    }

    #[test]
    fn presets_and_overrides() {
        let c = parse("[vision]\npreset = \"camera30\"\n").unwrap();
        assert_eq!(c.camera().frame_period_ns, 33_333_333);
        assert_eq!(c.camera().latency_ns, 100_000_000);
        assert_eq!(c.camera(), CameraConfig::camera30());
        // An explicit field wins over the preset.
        let c = parse("[vision]\npreset = \"camera30\"\nlatency_ms = 50\n").unwrap();
        assert_eq!(c.camera().latency_ns, 50_000_000);
        assert_eq!(c.camera().frame_period_ns, 33_333_333);
        let c = parse("[vision]\npreset = \"ideal\"\n").unwrap();
        assert_eq!(c.camera(), CameraConfig::default());
    }

    #[test]
    fn the_canopen_backend_runs_at_the_can_cycle_and_in_real_time_only() {
        let mut c = StackConfig::default();
        c.plant.backend = PlantBackend::Canopen;
        assert_eq!(
            c.validate().unwrap_err().field(),
            Some("plant.control_period_ms")
        );
        c.select_backend(PlantBackend::Canopen);
        assert_eq!(c.plant.control_period_ms, c.plant.canopen.cycle_period_ms);
        c.validate().unwrap();
        c.check_mode(Mode::Realtime).unwrap();
        assert_eq!(
            c.check_mode(Mode::Lockstep).unwrap_err().field(),
            Some("plant.backend")
        );
    }

    #[test]
    fn read_error_names_the_path() {
        let e = StackConfig::load(Some(Path::new("/nonexistent/stack.toml"))).unwrap_err();
        assert!(matches!(e, ConfigError::Read { .. }));
        assert!(e.to_string().contains("/nonexistent/stack.toml"), "{e}");
        assert_eq!(ConfigError::EXIT_CODE, 2);
    }

    #[test]
    fn a_device_a_fifo_or_a_huge_file_is_refused_without_hanging() {
        let dir = tempfile::tempdir().unwrap();
        let fifo = dir.path().join("config.fifo");
        let made = std::process::Command::new("mkfifo")
            .arg(&fifo)
            .status()
            .unwrap();
        assert!(made.success());
        let huge = dir.path().join("huge.toml");
        std::fs::write(&huge, "#".repeat(MAX_CONFIG_BYTES as usize + 1)).unwrap();
        for (path, says) in [
            (Path::new("/dev/zero"), "not a regular file"),
            (fifo.as_path(), "not a regular file"),
            (dir.path(), "not a regular file"),
            (huge.as_path(), "too large"),
        ] {
            let e = StackConfig::load(Some(path)).unwrap_err();
            assert!(matches!(e, ConfigError::Read { .. }), "{e}");
            assert!(e.to_string().contains(says), "{}: {e}", path.display());
        }
    }
}
