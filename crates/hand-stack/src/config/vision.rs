//! `[vision]`: the simulated camera. Its presets, the rendered image of
//! estimator `image`, the delay schedule, the ranges every camera timing
//! (configured, scheduled or injected live) is held to, and the camera's
//! translation into the camera model's integer nanoseconds.

use camera_model::{CameraConfig, ImageConfig, JitterDistribution};
use serde::{Deserialize, Serialize};

use crate::config::check::{accepted_range, in_range, int_range, out_of_range, range, ConfigError};
use crate::config::units::{decimal_shift, ms_to_ns};

/// A named starting point for the camera; any field given explicitly in
/// `[vision]` overrides the preset's value.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum VisionPreset {
    /// The paper's sensing: a frame every control sample, no delay, no noise.
    #[default]
    Ideal,
    /// A real camera: 30 Hz, 100 ms latency.
    Camera30,
}

/// `[vision]`: the camera. The camera fields are optional so that a preset
/// can supply them; an explicit value always wins over the preset.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct VisionConfig {
    /// Starting point for the fields left out.
    pub preset: VisionPreset,
    /// Frames per second, Hz.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub frame_rate_hz: Option<f64>,
    /// Fixed exposure-to-delivery latency, ms.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub latency_ms: Option<f64>,
    /// Jitter added to the latency, ms (its meaning depends on
    /// `jitter_distribution`).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jitter_ms: Option<f64>,
    /// Shape of the jitter: `uniform`, `normal` or `exponential`, or
    /// `adversarial`: no draw, the camera picks among the frames aged
    /// [latency, latency + jitter] the one that pushes the error away from
    /// zero (the delay study's worst case).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub jitter_distribution: Option<JitterDistribution>,
    /// Probability that a frame is lost, in [0, 1].
    #[serde(skip_serializing_if = "Option::is_none")]
    pub drop_probability: Option<f64>,
    /// Standard deviation of the noise on the estimated θ_o, degrees.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub noise_std_deg: Option<f64>,
    /// Probability that a burst of lost frames starts at a frame, in [0, 1]
    /// (an occlusion or a stalled link).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burst_drop_probability: Option<f64>,
    /// Frames lost per burst; 0 disables bursts.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub burst_length: Option<u32>,
    /// Seed of the camera's random numbers (jitter, drops, noise).
    pub seed: u64,
    /// Where the camera's θ_o comes from: `truth` (the ground truth, plus
    /// `noise_std_deg`) or `image` (rendered and measured, see
    /// [`EstimatorKind`]).
    pub estimator: EstimatorKind,
    /// The rendered image of estimator `image`.
    pub image: ImageSettings,
    /// Changes of the camera timing at given times of the run, in order
    /// (`[[vision.delay_schedule]]`): the deterministic twin of `supervisor
    /// inject`, applied through the same path.
    pub delay_schedule: Vec<DelayChange>,
    /// The largest latency `supervisor inject` may set live, ms. Absent:
    /// the latency at which linear theory predicts the loop to lose
    /// stability, π/(2K) (`hand_stack::prediction`); a live injection above
    /// half of that is accepted with a warning.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub max_inject_delay_ms: Option<f64>,
}

/// Accepted maximum of `vision.latency_ms`, of a scheduled `delay_ms` and of
/// `supervisor inject --delay-ms`, ms.
pub const MAX_LATENCY_MS: f64 = 10_000.0;
/// Accepted maximum of the jitter, configured, scheduled or injected, ms.
pub const MAX_JITTER_MS: f64 = 10_000.0;

/// What the camera measures θ_o from.
///
/// How the noise options combine: in both modes the delay line adds
/// Gaussian noise of `vision.noise_std_deg` to the value it is given. With
/// `truth` that value is the ground truth; with `image` it is the moment
/// estimate of a rendered frame, whose own error comes from the pixels
/// (edge quantisation, `vision.image.noise_std_grey`, blur). So with
/// `image`, leave `noise_std_deg` at 0 to see the image's error alone.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum EstimatorKind {
    /// The plant's ground truth θ_o (exact: the tests' and the paper's).
    #[default]
    Truth,
    /// Render every captured frame at the ground-truth pose, publish it on
    /// `<instance>/vision/frame` and estimate θ_o from its image moments.
    Image,
}

/// `[vision.image]`: the camera image of estimator `image`. The camera
/// looks at the object's nominal centre; the object's sides are the
/// plant's (`plant.object_width_mm`, `plant.object_height_mm`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ImageSettings {
    /// Columns, pixels. width × height must fit the frame sample (307,200
    /// bytes, 640 × 480).
    pub width_px: usize,
    /// Rows, pixels.
    pub height_px: usize,
    /// Side of a pixel on the hand plane, mm.
    pub pixel_size_mm: f64,
    /// Standard deviation of the Gaussian sensor noise, grey levels (0–255
    /// scale; background 40, object 200).
    pub noise_std_grey: f64,
    /// Box-blur radius, pixels (0: sharp).
    pub blur_radius_px: usize,
}

impl Default for ImageSettings {
    fn default() -> Self {
        Self {
            width_px: camera_model::image::DEFAULT_WIDTH,
            height_px: camera_model::image::DEFAULT_HEIGHT,
            pixel_size_mm: 0.25,
            noise_std_grey: 0.0,
            blur_radius_px: 0,
        }
    }
}

/// One `[[vision.delay_schedule]]` entry: from the first control sample at
/// or after `at_s`, frames get this timing. The entry sets the whole timing
/// (latency, jitter, drop probability; jitter and drops are 0 when left
/// out), as `supervisor inject` does, so that what runs after a change
/// never depends on what ran before it.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DelayChange {
    /// Time of the change since the run's start, s.
    pub at_s: f64,
    /// New latency, ms.
    pub delay_ms: f64,
    /// New jitter, ms.
    #[serde(default)]
    pub jitter_ms: f64,
    /// New probability of dropping a frame, in [0, 1].
    #[serde(default)]
    pub drop_probability: f64,
}

/// The camera fields with the preset applied: what the run really uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ResolvedVision {
    /// Hz.
    pub frame_rate_hz: f64,
    /// ms.
    pub latency_ms: f64,
    /// ms.
    pub jitter_ms: f64,
    /// Shape of the jitter.
    pub jitter_distribution: JitterDistribution,
    /// In [0, 1].
    pub drop_probability: f64,
    /// Degrees.
    pub noise_std_deg: f64,
    /// In [0, 1].
    pub burst_drop_probability: f64,
    /// Frames.
    pub burst_length: u32,
}

impl VisionPreset {
    /// The camera fields this preset stands for.
    pub fn values(self) -> ResolvedVision {
        let ideal = ResolvedVision {
            frame_rate_hz: 1000.0,
            latency_ms: 0.0,
            jitter_ms: 0.0,
            jitter_distribution: JitterDistribution::Uniform,
            drop_probability: 0.0,
            noise_std_deg: 0.0,
            burst_drop_probability: 0.0,
            burst_length: 0,
        };
        match self {
            VisionPreset::Ideal => ideal,
            VisionPreset::Camera30 => ResolvedVision {
                frame_rate_hz: 30.0,
                latency_ms: 100.0,
                ..ideal
            },
        }
    }
}

impl Default for VisionConfig {
    fn default() -> Self {
        Self {
            preset: VisionPreset::Ideal,
            frame_rate_hz: None,
            latency_ms: None,
            jitter_ms: None,
            jitter_distribution: None,
            drop_probability: None,
            noise_std_deg: None,
            burst_drop_probability: None,
            burst_length: None,
            seed: 1,
            estimator: EstimatorKind::Truth,
            image: ImageSettings::default(),
            delay_schedule: Vec::new(),
            max_inject_delay_ms: None,
        }
    }
}

/// One of the three numbers of a camera timing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum TimingField {
    /// The latency (`vision.latency_ms`, a change's `delay_ms`).
    Latency,
    /// The jitter.
    Jitter,
    /// The probability of dropping a frame.
    DropProbability,
}

impl TimingField {
    /// The accepted range and its unit (none for the probability).
    pub fn range(self) -> (f64, f64, &'static str) {
        match self {
            TimingField::Latency => (0.0, MAX_LATENCY_MS, "ms"),
            TimingField::Jitter => (0.0, MAX_JITTER_MS, "ms"),
            TimingField::DropProbability => (0.0, 1.0, ""),
        }
    }

    /// What the field accepts, as every refusal of it says.
    pub fn accepted(self) -> String {
        let (lo, hi, unit) = self.range();
        accepted_range(lo, hi, unit)
    }

    /// The field's name in a `[[vision.delay_schedule]]` entry and in a
    /// live request.
    pub fn change_name(self) -> &'static str {
        match self {
            TimingField::Latency => "delay_ms",
            TimingField::Jitter => "jitter_ms",
            TimingField::DropProbability => "drop_probability",
        }
    }

    /// The field's full TOML path in `[vision]`.
    fn vision_path(self) -> &'static str {
        match self {
            TimingField::Latency => "vision.latency_ms",
            TimingField::Jitter => "vision.jitter_ms",
            TimingField::DropProbability => "vision.drop_probability",
        }
    }
}

/// The first number of a camera timing outside its range (see
/// [`check_timing`]).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TimingOutOfRange {
    /// Which number.
    pub field: TimingField,
    /// Its value.
    pub value: f64,
}

impl TimingOutOfRange {
    /// The refusal as a configuration error of `path`, the field's full
    /// TOML path.
    pub fn at(self, path: &str) -> ConfigError {
        let (lo, hi, unit) = self.field.range();
        out_of_range(path, self.value, lo, hi, unit)
    }
}

/// The one range check of a camera timing, configured (`[vision]`),
/// scheduled (`[[vision.delay_schedule]]`) or live (`supervisor inject`):
/// latency, jitter and drop probability, in this order, each finite and in
/// its [`TimingField::range`].
pub fn check_timing(
    latency_ms: f64,
    jitter_ms: f64,
    drop_probability: f64,
) -> Result<(), TimingOutOfRange> {
    [
        (TimingField::Latency, latency_ms),
        (TimingField::Jitter, jitter_ms),
        (TimingField::DropProbability, drop_probability),
    ]
    .into_iter()
    .find(|&(field, value)| {
        let (lo, hi, _) = field.range();
        !in_range(value, lo, hi)
    })
    .map_or(Ok(()), |(field, value)| {
        Err(TimingOutOfRange { field, value })
    })
}

impl VisionConfig {
    /// The preset with the explicit fields laid over it.
    pub fn resolved(&self) -> ResolvedVision {
        let p = self.preset.values();
        ResolvedVision {
            frame_rate_hz: self.frame_rate_hz.unwrap_or(p.frame_rate_hz),
            latency_ms: self.latency_ms.unwrap_or(p.latency_ms),
            jitter_ms: self.jitter_ms.unwrap_or(p.jitter_ms),
            jitter_distribution: self.jitter_distribution.unwrap_or(p.jitter_distribution),
            drop_probability: self.drop_probability.unwrap_or(p.drop_probability),
            noise_std_deg: self.noise_std_deg.unwrap_or(p.noise_std_deg),
            burst_drop_probability: self
                .burst_drop_probability
                .unwrap_or(p.burst_drop_probability),
            burst_length: self.burst_length.unwrap_or(p.burst_length),
        }
    }

    /// This table with every camera field the preset supplies written out,
    /// so that its text says what runs without the preset's table.
    pub fn with_preset_written_out(&self) -> VisionConfig {
        let r = self.resolved();
        VisionConfig {
            frame_rate_hz: Some(r.frame_rate_hz),
            latency_ms: Some(r.latency_ms),
            jitter_ms: Some(r.jitter_ms),
            jitter_distribution: Some(r.jitter_distribution),
            drop_probability: Some(r.drop_probability),
            noise_std_deg: Some(r.noise_std_deg),
            burst_drop_probability: Some(r.burst_drop_probability),
            burst_length: Some(r.burst_length),
            ..self.clone()
        }
    }

    /// The camera, in integer nanoseconds (frame period = round(1e9 / rate)).
    pub fn camera(&self) -> CameraConfig {
        let r = self.resolved();
        CameraConfig {
            frame_period_ns: (1e9 / r.frame_rate_hz).round() as u64,
            latency_ns: ms_to_ns(r.latency_ms),
            jitter_ns: ms_to_ns(r.jitter_ms),
            drop_probability: r.drop_probability,
            noise_std_rad: r.noise_std_deg.to_radians(),
            seed: self.seed,
            jitter_distribution: r.jitter_distribution,
            burst_drop_probability: r.burst_drop_probability,
            burst_length: r.burst_length,
        }
    }

    /// The rendered image of estimator `image`, in SI: `[vision.image]`,
    /// the object of the sides given (the plant's), the camera's seed
    /// (which, with the frame number, seeds each frame's sensor noise).
    pub fn image_config(&self, object_width_mm: f64, object_height_mm: f64) -> ImageConfig {
        let i = &self.image;
        ImageConfig {
            width: i.width_px,
            height: i.height_px,
            pixel_size_m: decimal_shift(i.pixel_size_mm, -3),
            object_width_m: decimal_shift(object_width_mm, -3),
            object_height_m: decimal_shift(object_height_mm, -3),
            noise_std: i.noise_std_grey,
            blur_radius: i.blur_radius_px,
            seed: self.seed,
            ..ImageConfig::default()
        }
    }

    /// Checks the camera (the preset applied), the image of estimator
    /// `image` for an object of the sides given (the plant's), and the
    /// delay schedule.
    pub fn validate(&self, object_width_mm: f64, object_height_mm: f64) -> Result<(), ConfigError> {
        let r = self.resolved();
        range(
            "vision.frame_rate_hz",
            r.frame_rate_hz,
            0.1,
            100_000.0,
            "Hz",
        )?;
        check_timing(r.latency_ms, r.jitter_ms, r.drop_probability)
            .map_err(|e| e.at(e.field.vision_path()))?;
        if let Some(max) = self.max_inject_delay_ms {
            range("vision.max_inject_delay_ms", max, 0.0, MAX_LATENCY_MS, "ms")?;
        }
        range(
            "vision.noise_std_deg",
            r.noise_std_deg,
            0.0,
            90.0,
            "degrees",
        )?;
        range(
            "vision.burst_drop_probability",
            r.burst_drop_probability,
            0.0,
            1.0,
            "",
        )?;
        int_range(
            "vision.burst_length",
            r.burst_length.into(),
            0,
            1_000_000,
            "frames",
        )?;
        self.validate_image(object_width_mm, object_height_mm)?;
        self.validate_delay_schedule()?;
        // Backstop: whatever the camera model itself refuses is refused here
        // too, before anything starts (its own ranges are looser than ours).
        self.camera().validate().map_err(|e| {
            ConfigError::invalid(
                format!("vision (camera model field {})", e.field),
                &e.value,
                "is refused by the camera model",
                e.expected,
            )
        })
    }

    fn validate_image(
        &self,
        object_width_mm: f64,
        object_height_mm: f64,
    ) -> Result<(), ConfigError> {
        let i = &self.image;
        let max = hand_bus::FRAME_PAYLOAD_BYTES as u64;
        int_range("vision.image.width_px", i.width_px as u64, 1, max, "pixels")?;
        int_range(
            "vision.image.height_px",
            i.height_px as u64,
            1,
            max,
            "pixels",
        )?;
        if (i.width_px as u64) * (i.height_px as u64) > max {
            return Err(ConfigError::invalid(
                "vision.image.height_px",
                i.height_px,
                format!(
                    "gives a frame of {} x {} pixels, too large",
                    i.width_px, i.height_px
                ),
                format!("width_px * height_px <= {max} (the frame sample holds 640 x 480)"),
            ));
        }
        range(
            "vision.image.pixel_size_mm",
            i.pixel_size_mm,
            0.001,
            10.0,
            "mm",
        )?;
        range(
            "vision.image.noise_std_grey",
            i.noise_std_grey,
            0.0,
            100.0,
            "grey levels",
        )?;
        int_range(
            "vision.image.blur_radius_px",
            i.blur_radius_px as u64,
            0,
            64,
            "pixels",
        )?;
        // The estimator refuses an object cut by the frame's border; the
        // object turns, so its whole circumscribed circle must be in view
        // (only asked of a run that renders: truth runs ignore the image).
        let diagonal_px = object_width_mm.hypot(object_height_mm) / i.pixel_size_mm
            + 2.0 * i.blur_radius_px as f64
            + 8.0;
        let short_side = i.width_px.min(i.height_px) as f64;
        if self.estimator == EstimatorKind::Image && diagonal_px > short_side {
            return Err(ConfigError::invalid(
                "vision.image.pixel_size_mm",
                i.pixel_size_mm,
                format!(
                    "makes the turning object ({diagonal_px:.0} px across, blur and margin included) larger than the frame's short side ({short_side} px)"
                ),
                "a larger pixel size or a larger frame",
            ));
        }
        self.image_config(object_width_mm, object_height_mm)
            .validate()
            .map_err(|e| {
                ConfigError::invalid(
                    format!("vision.image (image model field {})", e.field),
                    &e.value,
                    "is refused by the image model",
                    e.expected,
                )
            })
    }

    fn validate_delay_schedule(&self) -> Result<(), ConfigError> {
        let mut last = 0.0;
        for (k, c) in self.delay_schedule.iter().enumerate() {
            let f = |name: &str| format!("vision.delay_schedule[{k}].{name}");
            range(&f("at_s"), c.at_s, 0.0, 1e6, "s")?;
            if c.at_s < last {
                return Err(ConfigError::invalid(
                    f("at_s"),
                    c.at_s,
                    format!("is before the previous entry's {last}"),
                    "entries in order of at_s",
                ));
            }
            last = c.at_s;
            check_timing(c.delay_ms, c.jitter_ms, c.drop_probability)
                .map_err(|e| e.at(&f(e.field.change_name())))?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn check_timing_refuses_a_value_just_outside_each_range_by_name() {
        let up = |x: f64| x + x.abs().max(1.0) * 1e-9;
        let down = -1e-9;
        for (args, field) in [
            ((up(MAX_LATENCY_MS), 0.0, 0.0), TimingField::Latency),
            ((down, 0.0, 0.0), TimingField::Latency),
            ((0.0, up(MAX_JITTER_MS), 0.0), TimingField::Jitter),
            ((0.0, down, 0.0), TimingField::Jitter),
            ((0.0, 0.0, up(1.0)), TimingField::DropProbability),
            ((0.0, 0.0, down), TimingField::DropProbability),
            ((0.0, 0.0, f64::NAN), TimingField::DropProbability),
            ((f64::INFINITY, f64::NAN, 2.0), TimingField::Latency),
        ] {
            let e = check_timing(args.0, args.1, args.2).unwrap_err();
            assert_eq!(e.field, field, "{args:?}");
        }
        // The ends of every range are accepted.
        check_timing(0.0, 0.0, 0.0).unwrap();
        check_timing(MAX_LATENCY_MS, MAX_JITTER_MS, 1.0).unwrap();
        // Each call site names the field its own way, with one message.
        let e = check_timing(0.0, up(MAX_JITTER_MS), 0.0).unwrap_err();
        assert_eq!(
            e.at("vision.delay_schedule[2].jitter_ms").to_string(),
            format!(
                "invalid configuration: vision.delay_schedule[2].jitter_ms = {} is out of range; accepted: 0 to 10000 (ms)",
                up(MAX_JITTER_MS)
            )
        );
        let e = check_timing(f64::NAN, 0.0, 0.0).unwrap_err();
        assert_eq!(
            e.at(e.field.vision_path()).to_string(),
            "invalid configuration: vision.latency_ms = NaN is not a finite number; accepted: 0 to 10000 (ms)"
        );
        assert_eq!(TimingField::DropProbability.accepted(), "0 to 1");
        assert_eq!(TimingField::Latency.change_name(), "delay_ms");
    }

    #[test]
    fn the_schedule_names_the_entry_and_the_field() {
        let mut v = VisionConfig {
            delay_schedule: vec![
                DelayChange {
                    at_s: 1.0,
                    delay_ms: 20.0,
                    jitter_ms: 0.0,
                    drop_probability: 0.0,
                },
                DelayChange {
                    at_s: 2.0,
                    delay_ms: 20.0,
                    jitter_ms: 0.0,
                    drop_probability: 1.01,
                },
            ],
            ..VisionConfig::default()
        };
        assert_eq!(
            v.validate(51.7, 80.0).unwrap_err().to_string(),
            "invalid configuration: vision.delay_schedule[1].drop_probability = 1.01 is out of range; accepted: 0 to 1"
        );
        v.delay_schedule[1].at_s = 0.5;
        assert_eq!(
            v.validate(51.7, 80.0).unwrap_err().field(),
            Some("vision.delay_schedule[1].at_s")
        );
    }

    #[test]
    fn the_written_out_table_is_the_same_camera() {
        let v = VisionConfig {
            preset: VisionPreset::Camera30,
            latency_ms: Some(50.0),
            ..VisionConfig::default()
        };
        let w = v.with_preset_written_out();
        assert_eq!(w.camera(), v.camera());
        assert_eq!((w.frame_rate_hz, w.latency_ms), (Some(30.0), Some(50.0)));
        assert_eq!(w.with_preset_written_out(), w);
    }
}
