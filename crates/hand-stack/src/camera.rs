//! The camera of the closed loop as one value: the delay line, the image
//! path of estimator `image`, the scheduled timing changes and the log of
//! every change. `supervisor simulate` and the vision process both step
//! exactly this type, in the same order of operations, so a lockstep run
//! reproduces `simulate` bit for bit in either estimator mode and with any
//! schedule.
//!
//! One step at time `now_ns`:
//! 1. the scheduled changes due by now (run time ≥ `at_s`) are applied
//!    ([`Camera::set_timing`], the path a live `supervisor inject` takes
//!    too), so the frame captured at this step already gets the new timing;
//! 2. estimator `image` with a frame due: the frame is rendered at the
//!    ground-truth pose (into the caller's buffer: the vision process
//!    passes a loaned shared-memory sample; `simulate` passes none and the
//!    camera's own scratch is used), and θ_o is estimated from its moments;
//! 3. the delay line captures the due frames with that θ_o (or, estimator
//!    `truth`, with the ground truth) and returns the newest delivered
//!    estimate.
//!
//! The delay line's own Gaussian noise (`vision.noise_std_deg`) is added to
//! whatever step 3 is given, so with `image` it comes on top of the image's
//! error; see [`crate::config::EstimatorKind`].
//!
//! Determinism: a frame's sensor noise is seeded by (seed, frame number)
//! ([`Renderer::render`]), the delay line by its seed, and a change applies
//! at a sample, never at a wall-clock instant, in lockstep and `simulate`.

use camera_model::{
    estimate_orientation, CameraConfig, Counters, DelayLine, Estimate, EstimatorConfig,
    JitterDistribution, Renderer,
};
use hand_bus::{monotonic_ns, ControlReply};
use serde::{Deserialize, Serialize};

use crate::faults::FaultPlan;

use crate::config::{
    self, ms_to_ns, DelayChange, EstimatorKind, StackConfig, TimingField, TimingOutOfRange,
    MAX_LATENCY_MS,
};

/// A timing refused by [`check_timing`]: the field, its value and what is
/// accepted, and the [`ControlReply`] error code that says so on the bus.
#[derive(Debug, Clone, PartialEq)]
pub struct TimingRefusal {
    /// `ControlReply::ERR_DELAY`, `ERR_JITTER`, `ERR_DROP_PROBABILITY` or
    /// `ERR_DELAY_BEYOND_MARGIN`.
    pub code: u32,
    /// `delay_ms`, `jitter_ms` or `drop_probability`.
    pub field: &'static str,
    /// The refused value.
    pub value: f64,
    /// For `ERR_DELAY_BEYOND_MARGIN`: the largest delay accepted live, ms.
    pub limit_ms: Option<f64>,
}

/// The reply's error code that refuses `field`.
fn code_of(field: TimingField) -> u32 {
    match field {
        TimingField::Latency => ControlReply::ERR_DELAY,
        TimingField::Jitter => ControlReply::ERR_JITTER,
        TimingField::DropProbability => ControlReply::ERR_DROP_PROBABILITY,
    }
}

/// The field a reply's error code refuses (the latency for an unknown one).
fn field_of(code: u32) -> TimingField {
    match code {
        ControlReply::ERR_JITTER => TimingField::Jitter,
        ControlReply::ERR_DROP_PROBABILITY => TimingField::DropProbability,
        _ => TimingField::Latency,
    }
}

impl TimingRefusal {
    /// The refusal of `code` for the request's values, as the stack's
    /// reply reports it (the reply carries the code, not the text).
    pub fn of_code(code: u32, delay_ms: f64, jitter_ms: f64, drop_probability: f64) -> Self {
        let field = field_of(code);
        let value = match field {
            TimingField::Latency => delay_ms,
            TimingField::Jitter => jitter_ms,
            TimingField::DropProbability => drop_probability,
        };
        Self {
            code,
            field: field.change_name(),
            value,
            limit_ms: None,
        }
    }

    /// The refusal of a live delay beyond `limit_ms`, the loop's predicted
    /// stability margin.
    pub fn beyond_margin(delay_ms: f64, limit_ms: f64) -> Self {
        Self {
            code: ControlReply::ERR_DELAY_BEYOND_MARGIN,
            field: TimingField::Latency.change_name(),
            value: delay_ms,
            limit_ms: Some(limit_ms),
        }
    }

    /// What the field accepts, with its unit.
    pub fn accepted(&self) -> String {
        field_of(self.code).accepted()
    }
}

impl From<TimingOutOfRange> for TimingRefusal {
    fn from(e: TimingOutOfRange) -> Self {
        Self {
            code: code_of(e.field),
            field: e.field.change_name(),
            value: e.value,
            limit_ms: None,
        }
    }
}

impl std::fmt::Display for TimingRefusal {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self.limit_ms {
            Some(limit) => write!(
                f,
                "{} = {} is beyond the loop's predicted stability margin; accepted live: up to {limit:.0} ms \
                 ([vision] max_inject_delay_ms; a longer delay takes a run of its own, e.g. `supervisor sweep`)",
                self.field, self.value
            ),
            None => write!(
                f,
                "{} = {} is out of range; accepted: {}",
                self.field,
                self.value,
                self.accepted()
            ),
        }
    }
}

/// The range check of a live timing change: the configuration's
/// [`config::check_timing`], which also judges `[vision]` and every
/// scheduled change, with the refusal as the bus reply reports it.
pub fn check_timing(
    delay_ms: f64,
    jitter_ms: f64,
    drop_probability: f64,
) -> Result<(), TimingRefusal> {
    config::check_timing(delay_ms, jitter_ms, drop_probability).map_err(TimingRefusal::from)
}

/// Where a timing change came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum InjectionSource {
    /// `[[vision.delay_schedule]]`.
    Schedule,
    /// `supervisor inject`.
    Live,
}

/// One timing change, applied or refused, as the report lists it. The
/// values asked for may be anything a request carries, NaN included: they
/// are written as `null` when not finite, so that the report stays JSON.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct InjectionRecord {
    /// When it was handled, s since the run's start (simulated in lockstep).
    pub at_s: f64,
    /// Scheduled or live.
    pub source: InjectionSource,
    /// Asked latency, ms.
    #[serde(with = "finite_or_null")]
    pub delay_ms: f64,
    /// Asked jitter, ms.
    #[serde(with = "finite_or_null")]
    pub jitter_ms: f64,
    /// Asked drop probability.
    #[serde(with = "finite_or_null")]
    pub drop_probability: f64,
    /// Applied (from the next captured frame) or refused.
    pub accepted: bool,
    /// Why it was refused.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub reason: Option<String>,
    /// The live request's number.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub request_seq: Option<u64>,
}

/// A number that may be NaN or infinite as JSON: `null` when not finite
/// (JSON has no NaN), read back as NaN.
mod finite_or_null {
    use serde::{Deserialize, Deserializer, Serializer};

    pub fn serialize<S: Serializer>(v: &f64, s: S) -> Result<S::Ok, S::Error> {
        if v.is_finite() {
            s.serialize_f64(*v)
        } else {
            s.serialize_none()
        }
    }

    pub fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<f64, D::Error> {
        Ok(Option::<f64>::deserialize(d)?.unwrap_or(f64::NAN))
    }
}

/// Room for this many changes before the log allocates (in a cycle).
const INJECTION_LOG_RESERVE: usize = 64;

/// The image path's numbers for the report.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EstimatorReport {
    /// Frames rendered and measured.
    pub frames_rendered: u64,
    /// Frames on which the estimator found no object (the previous
    /// estimate was held).
    pub estimates_failed: u64,
    /// |estimate − ground truth| over the measured frames, degrees.
    pub estimator_error_deg: ErrorStats,
    /// Time to render and estimate one frame (wall clock, this machine), ms.
    pub render_estimate_ms: TimeStats,
}

/// Largest and root-mean-square error.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct ErrorStats {
    /// Largest.
    pub max: f64,
    /// Root mean square.
    pub rms: f64,
}

/// Mean and largest duration.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct TimeStats {
    /// Mean.
    pub mean: f64,
    /// Largest.
    pub max: f64,
}

struct ImagePath {
    renderer: Renderer,
    estimator: EstimatorConfig,
    width: usize,
    height: usize,
    /// The frame of `simulate` (the vision process renders into its loans).
    scratch: Vec<u8>,
    /// The last successful estimate, held when a frame yields none.
    last: Option<f64>,
    frames: u64,
    failures: u64,
    max_err_deg: f64,
    sum_sq_err_deg: f64,
    work_ns: u64,
    max_work_ns: u64,
}

impl ImagePath {
    /// Renders frame `seq` at `pose` into `frame` (or the scratch) and
    /// returns the θ_o to feed the delay line. A frame without a usable
    /// object (the estimator says so; or a non-finite pose, which a lost
    /// grasp can give) holds the previous estimate, as a real pipeline
    /// holds its output; before any, the ground truth.
    fn measure(&mut self, seq: u64, pose: [f64; 3], frame: Option<&mut [u8]>) -> f64 {
        let start = monotonic_ns();
        let buf = match frame {
            Some(b) => b,
            None => &mut self.scratch[..],
        };
        let estimate = match self.renderer.render(seq, pose, buf) {
            Ok(()) => estimate_orientation(buf, self.width, self.height, &self.estimator)
                .ok()
                .flatten(),
            Err(_) => None,
        };
        let work = monotonic_ns().saturating_sub(start);
        self.work_ns += work;
        self.max_work_ns = self.max_work_ns.max(work);
        self.frames += 1;
        match estimate {
            Some(e) => {
                // The estimate is in (−90°, 90°]: compare modulo a half turn.
                let half = std::f64::consts::PI;
                let d = (e.theta_rad - pose[2] + half / 2.0).rem_euclid(half) - half / 2.0;
                let err = d.abs().to_degrees();
                self.max_err_deg = self.max_err_deg.max(err);
                self.sum_sq_err_deg += err * err;
                self.last = Some(e.theta_rad);
                e.theta_rad
            }
            None => {
                self.failures += 1;
                self.last.unwrap_or(pose[2])
            }
        }
    }

    fn report(&self) -> EstimatorReport {
        let measured = self.frames - self.failures;
        EstimatorReport {
            frames_rendered: self.frames,
            estimates_failed: self.failures,
            estimator_error_deg: ErrorStats {
                max: self.max_err_deg,
                rms: if measured > 0 {
                    (self.sum_sq_err_deg / measured as f64).sqrt()
                } else {
                    0.0
                },
            },
            render_estimate_ms: TimeStats {
                mean: if self.frames > 0 {
                    self.work_ns as f64 * 1e-6 / self.frames as f64
                } else {
                    0.0
                },
                max: self.max_work_ns as f64 * 1e-6,
            },
        }
    }
}

/// The camera: see the module documentation.
pub struct Camera {
    delay: DelayLine,
    /// The trajectory the controller follows, for the adversarial camera
    /// only (it pushes the error against it away from zero); `None` for
    /// every other camera, whose frames do not depend on it.
    reference: Option<control_laws::Trajectory>,
    epoch_ns: u64,
    /// The run's start on the camera's clock: the `[[faults]]` times count
    /// from it.
    run_start_ns: u64,
    /// The run's fault schedule (its camera losses).
    plan: FaultPlan,
    /// The newest estimate not lost to a camera loss.
    last_kept: Option<Estimate>,
    /// The largest latency a live change may ask for, ms.
    live_limit_ms: f64,
    /// Frames delivered but lost to a camera loss.
    lost_to_faults: u64,
    /// Frames captured in a call that rendered the image of an earlier
    /// frame of the same call (see [`Camera::frames_without_own_image`]).
    frames_without_own_image: u64,
    image: Option<ImagePath>,
    schedule: Vec<(u64, DelayChange)>,
    next_change: usize,
    injections: Vec<InjectionRecord>,
}

impl std::fmt::Debug for Camera {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Camera")
            .field("delay", &self.delay)
            .field("image", &self.image.is_some())
            .field("next_change", &self.next_change)
            .finish_non_exhaustive()
    }
}

impl Camera {
    /// The camera of `cfg` in simulated time: frame 0 exposed at 0, the
    /// ring of [`DelayLine::new`] (it grows when a change needs more, so
    /// simulate and lockstep need no worst case).
    pub fn new(cfg: &StackConfig) -> Self {
        Self::with_delay_line(cfg, DelayLine::new(cfg.camera()), 0)
    }

    /// The camera of a vision process restarted in a lockstep run (whose
    /// start is 0): its first frame exposed at `epoch_ns`.
    pub fn restarted_at(cfg: &StackConfig, epoch_ns: u64) -> Self {
        let mut camera = Self::starting_at(cfg, epoch_ns);
        camera.run_start_ns = 0;
        camera
    }

    /// The camera of `cfg` on CLOCK_MONOTONIC, frame 0 exposed at
    /// `epoch_ns` (real time). The ring is sized for the longest latency a
    /// live change may ask for, so an injection does not allocate in the
    /// cycle (a larger jitter than configured still grows it, once).
    pub fn starting_at(cfg: &StackConfig, epoch_ns: u64) -> Self {
        let cc = cfg.camera();
        let worst = CameraConfig {
            latency_ns: cc.latency_ns.max(ms_to_ns(MAX_LATENCY_MS)),
            ..cc
        };
        let ring = DelayLine::with_capacity(cc, DelayLine::capacity_for(&worst), epoch_ns);
        Self::with_delay_line(cfg, ring, epoch_ns)
    }

    fn with_delay_line(cfg: &StackConfig, delay: DelayLine, epoch_ns: u64) -> Self {
        let image = (cfg.vision.estimator == EstimatorKind::Image).then(|| {
            let ic = cfg.image_config();
            ImagePath {
                renderer: Renderer::new(ic)
                    .expect("StackConfig::validate checks the image configuration"),
                estimator: EstimatorConfig::for_image(&ic),
                width: ic.width,
                height: ic.height,
                scratch: vec![0; ic.frame_len()],
                last: None,
                frames: 0,
                failures: 0,
                max_err_deg: 0.0,
                sum_sq_err_deg: 0.0,
                work_ns: 0,
                max_work_ns: 0,
            }
        });
        let schedule: Vec<(u64, DelayChange)> = cfg
            .vision
            .delay_schedule
            .iter()
            .map(|c| ((c.at_s * 1e9).round() as u64, c.clone()))
            .collect();
        let adversarial = cfg.jitter_distribution() == JitterDistribution::Adversarial;
        Self {
            delay,
            reference: adversarial.then(|| cfg.trajectory()),
            epoch_ns,
            run_start_ns: epoch_ns,
            plan: cfg.fault_plan(),
            last_kept: None,
            live_limit_ms: f64::INFINITY,
            lost_to_faults: 0,
            frames_without_own_image: 0,
            image,
            injections: Vec::with_capacity(schedule.len() + INJECTION_LOG_RESERVE),
            schedule,
            next_change: 0,
        }
    }

    /// The image size of estimator `image` (`None` for `truth`).
    pub fn image_size(&self) -> Option<(u32, u32)> {
        self.image
            .as_ref()
            .map(|i| (i.width as u32, i.height as u32))
    }

    /// The frame (number, exposure time) that a step at `now_ns` renders,
    /// if it renders one: estimator `image` and a frame due by then. The
    /// vision process loans a sample for it only then.
    pub fn frame_due(&self, now_ns: u64) -> Option<(u64, u64)> {
        let due = self.image.is_some() && self.delay.next_capture_ns() <= now_ns;
        due.then(|| (self.delay.next_frame_seq(), self.delay.next_capture_ns()))
    }

    /// One step at `now_ns` with the plant's ground-truth pose [x_o, y_o,
    /// θ_o]; `frame` is where to render the due frame (see
    /// [`frame_due`](Self::frame_due); `None`: the camera's own buffer).
    /// Returns the newest delivered estimate.
    ///
    /// When several frames are due at once (a camera faster than the
    /// control rate, or a late real-time call), they are all captured with
    /// the one image's estimate, as the delay line gives them all the one
    /// truth of the call.
    pub fn step(
        &mut self,
        now_ns: u64,
        pose: [f64; 3],
        frame: Option<&mut [u8]>,
    ) -> Option<Estimate> {
        self.apply_schedule(now_ns);
        let first_seq = self.delay.next_frame_seq();
        let rendered = self.image.is_some() && self.delay.next_capture_ns() <= now_ns;
        let theta = match &mut self.image {
            Some(img) if rendered => img.measure(first_seq, pose, frame),
            _ => pose[2],
        };
        let newest = match &self.reference {
            Some(trajectory) => {
                let t_s = now_ns.saturating_sub(self.run_start_ns) as f64 * 1e-9;
                self.delay
                    .step_with_reference(now_ns, theta, trajectory.desired(t_s))
            }
            None => self.delay.step(now_ns, theta),
        };
        if rendered {
            let captured = self.delay.next_frame_seq() - first_seq;
            self.frames_without_own_image += captured.saturating_sub(1);
        }
        let newest = newest?;
        // A frame exposed during a camera loss never arrives: the newest
        // before it stays the newest.
        let exposed = newest.capture_ns.saturating_sub(self.run_start_ns);
        if self.plan.camera_lost(exposed) {
            if self
                .last_kept
                .is_none_or(|k| k.frame_seq != newest.frame_seq)
            {
                self.lost_to_faults += 1;
            }
            return self.last_kept;
        }
        self.last_kept = Some(newest);
        Some(newest)
    }

    /// Frames captured so far that got no image of their own: when
    /// several frames are due in one [`step`](Self::step), the image is
    /// rendered (and published) for the first of them only, so the
    /// numbers of the others never appear on the frame topic. A recorder
    /// counts them as skipped, not lost.
    pub fn frames_without_own_image(&self) -> u64 {
        self.frames_without_own_image
    }

    /// Frames lost to the camera losses of the fault schedule.
    pub fn lost_to_faults(&self) -> u64 {
        self.lost_to_faults
    }

    fn apply_schedule(&mut self, now_ns: u64) {
        let run_ns = now_ns.saturating_sub(self.epoch_ns);
        while let Some((at_ns, c)) = self.schedule.get(self.next_change) {
            if run_ns < *at_ns {
                break;
            }
            let (d, j, p) = (c.delay_ms, c.jitter_ms, c.drop_probability);
            self.next_change += 1;
            // Validated with the configuration: never refused here.
            let _ = self.set_timing(now_ns, d, j, p, InjectionSource::Schedule, None);
        }
    }

    /// Changes the timing from the next captured frame on (frames in
    /// flight keep theirs), after [`check_timing`]; a refusal changes
    /// nothing. Either way the change is logged for the report.
    pub fn set_timing(
        &mut self,
        now_ns: u64,
        delay_ms: f64,
        jitter_ms: f64,
        drop_probability: f64,
        source: InjectionSource,
        request_seq: Option<u64>,
    ) -> Result<(), TimingRefusal> {
        let beyond = source == InjectionSource::Live && delay_ms > self.live_limit_ms;
        let result = if beyond {
            Err(TimingRefusal::beyond_margin(delay_ms, self.live_limit_ms))
        } else {
            check_timing(delay_ms, jitter_ms, drop_probability)
        };
        let result = result.and_then(|()| {
            self.delay
                .set_timing(ms_to_ns(delay_ms), ms_to_ns(jitter_ms), drop_probability)
                .map_err(|_| {
                    TimingRefusal::of_code(
                        ControlReply::ERR_DROP_PROBABILITY,
                        delay_ms,
                        jitter_ms,
                        drop_probability,
                    )
                })
        });
        self.injections.push(InjectionRecord {
            at_s: now_ns.saturating_sub(self.epoch_ns) as f64 / 1e9,
            source,
            delay_ms,
            jitter_ms,
            drop_probability,
            accepted: result.is_ok(),
            reason: result.as_ref().err().map(|r| r.to_string()),
            request_seq,
        });
        result
    }

    /// Refuses live changes of the latency beyond `limit_ms` (the loop's
    /// predicted stability margin; scheduled changes are not limited: a
    /// delay study needs them beyond it).
    pub fn limit_live_latency(&mut self, limit_ms: f64) {
        self.live_limit_ms = limit_ms;
    }

    /// The largest latency a live change may ask for, ms.
    pub fn live_latency_limit_ms(&self) -> f64 {
        self.live_limit_ms
    }

    /// The timing in force for the next frame: (latency ms, jitter ms, drop
    /// probability).
    pub fn timing(&self) -> (f64, f64, f64) {
        let c = self.delay.config();
        (
            c.latency_ns as f64 * 1e-6,
            c.jitter_ns as f64 * 1e-6,
            c.drop_probability,
        )
    }

    /// How old the newest estimate can be while the camera works as it is
    /// set now ([`camera_model::CameraConfig::fresh_age_bound_ns`]), ns.
    pub fn fresh_age_bound_ns(&self) -> u64 {
        self.delay.config().fresh_age_bound_ns()
    }

    /// The latency the next captured frame gets, ns.
    pub fn current_latency_ns(&self) -> u64 {
        self.delay.current_latency_ns()
    }

    /// The delay line's frame counters.
    pub fn counters(&self) -> Counters {
        self.delay.counters()
    }

    /// Every change so far, in order.
    pub fn injections(&self) -> &[InjectionRecord] {
        &self.injections
    }

    /// The image path's numbers (`None` for estimator `truth`).
    pub fn estimator_report(&self) -> Option<EstimatorReport> {
        self.image.as_ref().map(ImagePath::report)
    }
}

/// The report sections of the camera, the same for `simulate` and `run`:
/// `injections` (always, possibly empty), and for estimator `image` the
/// `estimator` section and the top-level `estimator_error_deg` {max, rms}.
pub fn report_sections(
    injections: &[InjectionRecord],
    estimator: Option<&EstimatorReport>,
) -> Vec<(&'static str, serde_json::Value)> {
    let mut out = vec![(
        "injections",
        serde_json::to_value(injections).expect("plain data"),
    )];
    if let Some(e) = estimator {
        out.push((
            "estimator_error_deg",
            serde_json::to_value(e.estimator_error_deg).expect("plain data"),
        ));
        out.push(("estimator", serde_json::to_value(e).expect("plain data")));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cfg(text: &str) -> StackConfig {
        StackConfig::from_toml_str(text, std::path::Path::new("<test>")).unwrap()
    }

    #[test]
    fn truth_mode_is_the_bare_delay_line() {
        let c = cfg("[vision]\nlatency_ms = 3\nnoise_std_deg = 0.1\nseed = 9\n");
        let mut cam = Camera::new(&c);
        let mut line = DelayLine::new(c.camera());
        for k in 0..50u64 {
            let t = k * 1_000_000;
            let theta = 0.01 * k as f64;
            assert_eq!(cam.frame_due(t), None);
            assert_eq!(cam.step(t, [0.0, 0.0, theta], None), line.step(t, theta));
        }
    }

    #[test]
    fn schedule_applies_at_the_first_step_at_or_after_its_time() {
        let c = cfg("[[vision.delay_schedule]]\nat_s = 0.0105\ndelay_ms = 5\n");
        let mut cam = Camera::new(&c);
        for k in 0..=10u64 {
            cam.step(k * 1_000_000, [0.0; 3], None);
            assert_eq!(cam.current_latency_ns(), 0, "step {k}");
        }
        cam.step(11_000_000, [0.0; 3], None);
        assert_eq!(cam.current_latency_ns(), 5_000_000);
        let log = cam.injections();
        assert_eq!(log.len(), 1);
        assert!(log[0].accepted && log[0].source == InjectionSource::Schedule);
        assert_eq!(log[0].at_s, 0.011);
    }

    #[test]
    fn refused_timing_keeps_the_old_one_and_names_the_field() {
        let mut cam = Camera::new(&cfg("[vision]\nlatency_ms = 7\n"));
        let e = cam
            .set_timing(0, -5.0, 0.0, 0.0, InjectionSource::Live, Some(3))
            .unwrap_err();
        assert_eq!(e.code, ControlReply::ERR_DELAY);
        assert_eq!(
            e.to_string(),
            "delay_ms = -5 is out of range; accepted: 0 to 10000 (ms)"
        );
        let e = cam
            .set_timing(0, 1.0, 0.0, 1.5, InjectionSource::Live, Some(4))
            .unwrap_err();
        assert_eq!(e.field, "drop_probability");
        assert_eq!(cam.timing(), (7.0, 0.0, 0.0));
        assert_eq!(cam.injections().len(), 2);
        assert!(!cam.injections()[0].accepted);
        cam.set_timing(0, 40.0, 1.0, 0.5, InjectionSource::Live, Some(5))
            .unwrap();
        assert_eq!(cam.timing(), (40.0, 1.0, 0.5));
    }

    #[test]
    fn a_refusal_reads_the_same_from_the_check_and_from_the_reply_code() {
        for (args, code) in [
            ((MAX_LATENCY_MS + 1.0, 0.0, 0.0), ControlReply::ERR_DELAY),
            ((0.0, -1.0, 0.0), ControlReply::ERR_JITTER),
            ((0.0, 0.0, f64::NAN), ControlReply::ERR_DROP_PROBABILITY),
        ] {
            let e = check_timing(args.0, args.1, args.2).unwrap_err();
            assert_eq!(e.code, code);
            let from_reply = TimingRefusal::of_code(code, args.0, args.1, args.2);
            assert_eq!(from_reply.to_string(), e.to_string());
        }
        assert_eq!(
            check_timing(0.0, 10_000.5, 0.0).unwrap_err().to_string(),
            "jitter_ms = 10000.5 is out of range; accepted: 0 to 10000 (ms)"
        );
        check_timing(MAX_LATENCY_MS, 0.0, 1.0).unwrap();
    }

    #[test]
    fn image_mode_measures_the_truth_closely() {
        let c = cfg("[vision]\nestimator = \"image\"\n");
        let mut cam = Camera::new(&c);
        let mut buf = vec![0u8; 640 * 480];
        for k in 0..20u64 {
            let t = k * 1_000_000;
            let theta = (-20.0 + 2.0 * k as f64).to_radians();
            assert_eq!(cam.frame_due(t), Some((k, t)));
            let e = cam.step(t, [0.0054, 0.094, theta], Some(&mut buf)).unwrap();
            assert!((e.theta_rad - theta).abs().to_degrees() < 0.01, "{k}");
        }
        let r = cam.estimator_report().unwrap();
        assert_eq!((r.frames_rendered, r.estimates_failed), (20, 0));
        assert!(r.estimator_error_deg.max < 0.01, "{r:?}");
    }

    #[test]
    fn frames_due_together_share_one_image_and_are_counted() {
        // A 2.5 kHz camera (frame n exposed at 0.4 n ms) stepped every
        // millisecond: frames {0}, {1, 2}, {3, 4, 5}, {6, 7}, ... are due
        // together; the image is the first's.
        let c = cfg("[vision]\nestimator = \"image\"\nframe_rate_hz = 2500.0\n");
        let mut cam = Camera::new(&c);
        let mut buf = vec![0u8; 640 * 480];
        let mut rendered = Vec::new();
        for k in 0..10u64 {
            let t = k * 1_000_000;
            if let Some((seq, _)) = cam.frame_due(t) {
                rendered.push(seq);
            }
            cam.step(t, [0.0054, 0.094, 0.0], Some(&mut buf));
        }
        // 0..=22 captured by 9 ms (frame 22 at 8.8 ms): 10 images.
        assert_eq!(rendered, [0, 1, 3, 6, 8, 11, 13, 16, 18, 21]);
        let captured = cam.delay.next_frame_seq();
        assert_eq!(captured, 23);
        assert_eq!(cam.estimator_report().unwrap().frames_rendered, 10);
        assert_eq!(cam.frames_without_own_image(), captured - 10);
        // A camera slower than the steps renders every frame it captures.
        let mut slow = Camera::new(&cfg("[vision]\nestimator = \"image\"\n"));
        for k in 0..10u64 {
            slow.step(k * 1_000_000, [0.0054, 0.094, 0.0], Some(&mut buf));
        }
        assert_eq!(slow.frames_without_own_image(), 0);
    }
}
