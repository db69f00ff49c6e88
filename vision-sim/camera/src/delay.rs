//! The delay line: frames in flight between the camera and the controller,
//! and the newest delivered estimate.

use std::collections::VecDeque;

use crate::{CameraConfig, ConfigError, Frame, FrameSource, JitterDistribution};

/// The vision estimate the controller uses.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Estimate {
    /// Estimated object orientation θ_o, rad.
    pub theta_rad: f64,
    /// When the frame was exposed, ns: the time the value describes.
    pub capture_ns: u64,
    /// When it reached the controller, ns.
    pub delivery_ns: u64,
    /// The frame's number, from 0; gaps are lost or superseded frames.
    pub frame_seq: u64,
}

impl Estimate {
    /// How old the information is at `now_ns`: time since exposure, ns
    /// (0 if `now_ns` is before the exposure). This, not the time since
    /// delivery, is the delay the control loop sees.
    pub fn age_ns(&self, now_ns: u64) -> u64 {
        now_ns.saturating_sub(self.capture_ns)
    }
}

/// What happened to the frames so far.
///
/// Every captured frame ends in exactly one of `dropped`, `overflowed`,
/// `delivered`, `superseded`, or is still in flight:
/// `captured = dropped + overflowed + delivered + superseded + in_flight`.
/// The classification depends only on the frames' capture and delivery
/// times, not on how often [`DelayLine::step`] is called.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct Counters {
    /// Frames exposed.
    pub captured: u64,
    /// Frames lost by the camera model (i.i.d. or burst drops).
    pub dropped: u64,
    /// Frames that arrived and were, at their arrival, the newest arrived
    /// frame: the ones a controller stepping at every instant would use.
    pub delivered: u64,
    /// Frames that arrive (or would arrive) after a newer frame already
    /// had: reordered by jitter, never used. Counted as soon as the newer
    /// frame arrives, since nothing can make them useful afterwards.
    pub superseded: u64,
    /// Frames discarded because the in-flight ring was full (the oldest
    /// goes). Non-zero means the ring was sized too small for the timing:
    /// see [`DelayLine::with_capacity`].
    pub overflowed: u64,
}

/// A frame on its way: captured, not lost, not yet arrived.
#[derive(Debug, Clone, Copy)]
struct InFlight {
    seq: u64,
    capture_ns: u64,
    delivery_ns: u64,
    theta_rad: f64,
}

/// The camera and its link to the controller.
///
/// Call [`step`](Self::step) once per control sample (or more often) with
/// the time and the ground truth; it captures every frame that is due,
/// and returns the newest delivered estimate.
///
/// # Semantics
///
/// - Frame k is exposed at exactly epoch + k·frame_period_ns (epoch 0 for
///   [`new`](Self::new)). It is captured by the first `step` whose `now_ns`
///   is at or after that time, and takes the `theta_truth_rad` of *that*
///   call: the ground truth is only known at the call times, and holding it
///   is what a zero-order-hold state stream gives. A call late by several
///   periods captures several frames, all with this call's truth. Its time
///   stamp stays the nominal exposure time, so the age is still right.
/// - A frame that is not lost arrives at capture + latency + jitter, with
///   the latency and jitter in force when it was captured.
/// - The estimate returned is the newest by capture time among the frames
///   with delivery time ≤ `now_ns`: a frame overtaken by a newer one never
///   replaces it. Until the first frame arrives, `None`.
/// - `now_ns` must not decrease; an earlier time is treated as the latest
///   one seen (a real-time caller must not crash on a clock glitch, and
///   nothing can be un-delivered).
///
/// With [`JitterDistribution::Adversarial`] the last two rules give way
/// to the adversary's choice (see `deliver_adversarial`): a frame is
/// available from capture + latency, a candidate while its age is at most
/// latency + jitter, and the one used is never older than the one before.
///
/// With the default config (1 kHz, no latency) and `step` at k·1 ms, the
/// estimate of sample k is exactly the truth given at sample k.
///
/// # Storage
///
/// Frames in flight live in a ring allocated once, at construction; `step`
/// never allocates. A frame leaves the ring when it arrives or when a newer
/// frame arrives before it, so the ring only holds frames newer than the
/// newest arrived one: its occupancy is bounded by about
/// (latency + jitter)/period even for the unbounded jitter distributions.
#[derive(Debug, Clone)]
pub struct DelayLine {
    source: FrameSource,
    in_flight: VecDeque<InFlight>,
    capacity: usize,
    latest: Option<Estimate>,
    last_now_ns: u64,
    counters: Counters,
}

/// The adversary's pick among candidate frames, given by their errors
/// (estimate − reference) in exposure order, against the error now,
/// `error_now`, of a loop that steers the error to zero (dė/dt ∝ −ê): the
/// frame whose error has the sign opposite to the present one and the
/// largest magnitude, which pushes the error away from zero hardest; if
/// none has the opposite sign, the one of the largest magnitude, which
/// drives the error through zero fastest and so makes the largest
/// overshoot for the next half-wave to hold. Ties go to the newest frame
/// (it stays a candidate longest). `None`: no candidate.
///
/// Holding the last extreme of the error for as long as its age allows is
/// the extremal strategy of the 3/2 theorem for dx/dt = −K x(t − τ(t)),
/// 0 ≤ τ ≤ r: at K·r above 3/2 it makes the error grow
/// (`hand_stack::delay_margins` checks this on the linear loop).
pub fn adversary_choice(error_now: f64, errors: impl IntoIterator<Item = f64>) -> Option<usize> {
    let sign = if error_now < 0.0 { -1.0 } else { 1.0 };
    // Most wanted first: opposite sign (score < 0) by magnitude, then the
    // same sign by magnitude.
    let rank = |e: f64| {
        let along = e * sign;
        if along < 0.0 {
            (0, -along)
        } else {
            (1, along)
        }
    };
    let mut best: Option<(usize, (u8, f64))> = None;
    for (i, e) in errors.into_iter().enumerate() {
        let r = rank(e);
        let better = match best {
            None => true,
            Some((_, b)) => r.0 < b.0 || (r.0 == b.0 && r.1 >= b.1),
        };
        if better {
            best = Some((i, r));
        }
    }
    best.map(|(i, _)| i)
}

/// Frames of headroom in the ring above the computed bound.
const RING_MARGIN: usize = 4;

impl CameraConfig {
    /// How old the newest estimate can be while the camera works as
    /// configured, ns: the latency, the jitter's practical bound (uniform:
    /// its width; half-normal: 3 σ; exponential: 5 means, exceeded by
    /// 0.7 % of the frames), three frame periods (two frames lost in a row,
    /// and the period between captures), and 10 ms for the cycles that
    /// notice a delivery. An estimate older than this means the camera
    /// stopped delivering: the controller holds its integrator on it.
    pub fn fresh_age_bound_ns(&self) -> u64 {
        let jitter = match self.jitter_distribution {
            JitterDistribution::Uniform | JitterDistribution::Adversarial => self.jitter_ns,
            JitterDistribution::Normal => self.jitter_ns.saturating_mul(3),
            JitterDistribution::Exponential => self.jitter_ns.saturating_mul(5),
        };
        self.latency_ns
            .saturating_add(jitter)
            .saturating_add(self.frame_period_ns.saturating_mul(3))
            .saturating_add(10_000_000)
    }
}

impl DelayLine {
    /// A delay line whose frame 0 is exposed at time 0, with a ring sized
    /// for `config` by [`capacity_for`](Self::capacity_for).
    ///
    /// # Panics
    /// If `config` fails [`CameraConfig::validate`].
    pub fn new(config: CameraConfig) -> Self {
        Self::with_capacity(config, Self::capacity_for(&config), 0)
    }

    /// As [`new`](Self::new), with frame 0 exposed at `epoch_ns` (a real-time
    /// caller passes its start time on CLOCK_MONOTONIC, so that the first
    /// call does not capture every frame since boot).
    pub fn starting_at(config: CameraConfig, epoch_ns: u64) -> Self {
        Self::with_capacity(config, Self::capacity_for(&config), epoch_ns)
    }

    /// As [`starting_at`](Self::starting_at), with a ring of `capacity`
    /// frames (at least 1). Use it with [`capacity_for`](Self::capacity_for)
    /// of the worst timing you will [`set_timing`](Self::set_timing) to, so
    /// that nothing is ever allocated after construction.
    ///
    /// A ring smaller than `capacity_for(&config)` is accepted (it is how
    /// the overflow path is tested), but beware: when the oldest frame is
    /// evicted to make room, a ring that is too small for the latency
    /// evicts *every* frame before it arrives, and no estimate ever comes.
    /// Evicting the oldest is right for what the margin is for, a rare
    /// frame in the tail of the jitter: it is the least valuable one, and
    /// usually about to be overtaken anyway.
    pub fn with_capacity(config: CameraConfig, capacity: usize, epoch_ns: u64) -> Self {
        let capacity = capacity.max(1);
        Self {
            source: FrameSource::starting_at(config, epoch_ns),
            in_flight: VecDeque::with_capacity(capacity),
            capacity,
            latest: None,
            last_now_ns: 0,
            counters: Counters::default(),
        }
    }

    /// Ring capacity for a timing: the frames captured over latency plus a
    /// jitter bound, plus the frame being captured and a margin of
    /// 4 frames. The jitter bound is `jitter_ns` for uniform
    /// jitter, 6 scales for half-normal (P ≈ 2·10⁻⁹) and 10 for exponential
    /// (P ≈ 5·10⁻⁵); a frame beyond the bound is usually overtaken anyway,
    /// which frees its slot.
    pub fn capacity_for(config: &CameraConfig) -> usize {
        let jitter_bound = match config.jitter_distribution {
            JitterDistribution::Uniform | JitterDistribution::Adversarial => config.jitter_ns,
            JitterDistribution::Normal => config.jitter_ns.saturating_mul(6),
            JitterDistribution::Exponential => config.jitter_ns.saturating_mul(10),
        };
        let window = config.latency_ns.saturating_add(jitter_bound);
        let frames = window.div_ceil(config.frame_period_ns.max(1));
        usize::try_from(frames)
            .unwrap_or(usize::MAX / 2)
            .saturating_add(1 + RING_MARGIN)
    }

    /// Advances to `now_ns`: captures every frame due by then (with
    /// `theta_truth_rad`), moves arrived frames out of the ring, and returns
    /// the newest delivered estimate. See the type's documentation.
    pub fn step(&mut self, now_ns: u64, theta_truth_rad: f64) -> Option<Estimate> {
        self.step_with_reference(now_ns, theta_truth_rad, 0.0)
    }

    /// As [`step`](Self::step), also given the orientation the controller
    /// steers toward, `reference_rad`: only the adversary
    /// ([`JitterDistribution::Adversarial`]) uses it, to know the error it
    /// pushes away from zero; every other camera ignores it.
    pub fn step_with_reference(
        &mut self,
        now_ns: u64,
        theta_truth_rad: f64,
        reference_rad: f64,
    ) -> Option<Estimate> {
        let now_ns = now_ns.max(self.last_now_ns);
        self.last_now_ns = now_ns;
        while self.source.next_capture_ns() <= now_ns {
            let frame = self.source.capture(theta_truth_rad);
            self.admit(frame);
            if self.source.next_capture_ns() == u64::MAX {
                break; // the clock's end: nothing more can be captured
            }
        }
        if self.source.config().jitter_distribution == JitterDistribution::Adversarial {
            self.deliver_adversarial(now_ns, theta_truth_rad - reference_rad, reference_rad);
        } else {
            self.deliver(now_ns);
        }
        self.latest
    }

    fn admit(&mut self, frame: Frame) {
        self.counters.captured += 1;
        let Some(delivery_ns) = frame.delivery_ns else {
            self.counters.dropped += 1;
            return;
        };
        if self.in_flight.len() >= self.capacity {
            self.in_flight.pop_front();
            self.counters.overflowed += 1;
        }
        self.in_flight.push_back(InFlight {
            seq: frame.seq,
            capture_ns: frame.capture_ns,
            delivery_ns,
            theta_rad: frame.theta_rad,
        });
    }

    /// The ring is in capture order. The newest arrived frame j wins;
    /// every older frame still in the ring goes with it, as `delivered` if
    /// it was the newest arrived at its own arrival time (it would have
    /// been used by a caller stepping then), else `superseded`.
    fn deliver(&mut self, now_ns: u64) {
        let Some(j) = self.in_flight.iter().rposition(|f| f.delivery_ns <= now_ns) else {
            return;
        };
        let newest = self.in_flight[j];
        let mut earliest_newer = newest.delivery_ns;
        let mut delivered = 1;
        for f in self.in_flight.range(..j).rev() {
            // Superseded iff some newer frame arrives no later than it
            // (on a tie the newer frame wins).
            if f.delivery_ns < earliest_newer {
                delivered += 1;
                earliest_newer = f.delivery_ns;
            }
        }
        self.counters.delivered += delivered;
        self.counters.superseded += (j as u64 + 1) - delivered;
        self.in_flight.drain(..=j);
        self.latest = Some(Estimate {
            theta_rad: newest.theta_rad,
            capture_ns: newest.capture_ns,
            delivery_ns: newest.delivery_ns,
            frame_seq: newest.seq,
        });
    }

    /// The adversary's step: among the frame in use and the frames that
    /// have arrived (delivery time, i.e. capture + latency, ≤ `now_ns`),
    /// those aged at most latency + jitter now are the candidates, and
    /// [`adversary_choice`] picks one by its error θ − reference against
    /// `error_now`. Frames older than the pick are `superseded`, as are
    /// frames past the age limit while a newer one has arrived (they can
    /// never be picked). When no frame is young enough (a camera slower
    /// than latency + jitter allows for), the newest arrived is used, as
    /// the other cameras do: at zero jitter this is the constant delay.
    ///
    /// Unlike the other cameras, which frames count as `delivered` here
    /// depends on the times `step` is called at: the adversary decides at
    /// every call.
    fn deliver_adversarial(&mut self, now_ns: u64, error_now: f64, reference_rad: f64) {
        let config = self.source.config();
        let oldest_capture_ns =
            now_ns.saturating_sub(config.latency_ns.saturating_add(config.jitter_ns));
        let newest_arrived = self.in_flight.iter().rposition(|f| f.delivery_ns <= now_ns);
        // Past the age limit with a newer frame arrived: never a candidate again.
        if let Some(j) = newest_arrived {
            let expired = self
                .in_flight
                .range(..j)
                .take_while(|f| f.capture_ns < oldest_capture_ns)
                .count();
            self.in_flight.drain(..expired);
            self.counters.superseded += expired as u64;
        }
        let Some(j) = self.in_flight.iter().rposition(|f| f.delivery_ns <= now_ns) else {
            return;
        };
        let in_use = self.latest.filter(|e| e.capture_ns >= oldest_capture_ns);
        let arrived = self
            .in_flight
            .range(..=j)
            .filter(|f| f.capture_ns >= oldest_capture_ns);
        let errors = in_use
            .map(|e| e.theta_rad - reference_rad)
            .into_iter()
            .chain(arrived.clone().map(|f| f.theta_rad - reference_rad));
        let pick = match adversary_choice(error_now, errors) {
            // The frame in use stays.
            Some(0) if in_use.is_some() => return,
            Some(k) => {
                let f = arrived
                    .clone()
                    .nth(k - usize::from(in_use.is_some()))
                    .expect("the pick is one of the candidates");
                self.in_flight
                    .iter()
                    .position(|g| g.seq == f.seq)
                    .expect("a candidate is in the ring")
            }
            None => j,
        };
        let chosen = self.in_flight[pick];
        self.counters.delivered += 1;
        self.counters.superseded += pick as u64;
        self.in_flight.drain(..=pick);
        self.latest = Some(Estimate {
            theta_rad: chosen.theta_rad,
            capture_ns: chosen.capture_ns,
            delivery_ns: now_ns,
            frame_seq: chosen.seq,
        });
    }

    /// The newest delivered estimate as of the last `step`, without
    /// advancing.
    pub fn latest(&self) -> Option<Estimate> {
        self.latest
    }

    /// Changes latency, jitter scale and drop probability from the next
    /// captured frame on (live delay injection); frames already in flight
    /// keep their delivery times. Refused, changing nothing, if
    /// `drop_probability` is not in [0, 1].
    ///
    /// If the new timing needs a larger ring than the present one
    /// ([`capacity_for`](Self::capacity_for)), the ring grows here, which
    /// allocates once (never in `step`). Without that, a longer latency
    /// would evict every frame before it arrives and the controller would
    /// never see another estimate. A real-time caller that must not
    /// allocate at all sizes the ring for its worst timing up front with
    /// [`with_capacity`](Self::with_capacity).
    pub fn set_timing(
        &mut self,
        latency_ns: u64,
        jitter_ns: u64,
        drop_probability: f64,
    ) -> Result<(), ConfigError> {
        self.source
            .set_timing(latency_ns, jitter_ns, drop_probability)?;
        let needed = Self::capacity_for(&self.source.config());
        if needed > self.capacity {
            self.in_flight.reserve(needed - self.in_flight.len());
            self.capacity = needed;
        }
        Ok(())
    }

    /// The latency the next captured frame gets, ns.
    pub fn current_latency_ns(&self) -> u64 {
        self.source.current_latency_ns()
    }

    /// The configuration now in force, with the timing of the last
    /// `set_timing`, for the run report.
    pub fn config(&self) -> CameraConfig {
        self.source.config()
    }

    /// Counters of the frames so far.
    pub fn counters(&self) -> Counters {
        self.counters
    }

    /// Frames captured, not lost, and not yet arrived.
    pub fn in_flight(&self) -> usize {
        self.in_flight.len()
    }

    /// The ring's capacity, frames.
    pub fn capacity(&self) -> usize {
        self.capacity
    }

    /// When the next frame will be exposed, ns.
    pub fn next_capture_ns(&self) -> u64 {
        self.source.next_capture_ns()
    }

    /// The number of the next frame to capture: what an image path needs
    /// to render that frame (its noise is seeded by the number) before
    /// [`step`](Self::step) captures it.
    pub fn next_frame_seq(&self) -> u64 {
        self.source.next_seq()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_fresh_age_bound_is_above_the_latency_by_frames_jitter_and_a_margin() {
        let ideal = CameraConfig::default();
        assert_eq!(ideal.fresh_age_bound_ns(), 3_000_000 + 10_000_000);
        let camera30 = CameraConfig::camera30();
        assert_eq!(
            camera30.fresh_age_bound_ns(),
            100_000_000 + 3 * 33_333_333 + 10_000_000
        );
        let jittery = CameraConfig {
            jitter_ns: 2_000_000,
            jitter_distribution: JitterDistribution::Exponential,
            ..camera30
        };
        assert_eq!(
            jittery.fresh_age_bound_ns(),
            camera30.fresh_age_bound_ns() + 10_000_000
        );
        assert!(jittery.fresh_age_bound_ns() > jittery.latency_ns);
    }

    const MS: u64 = 1_000_000;

    /// Steps every `dt_ns` up to `end_ns`, truth = time in ms, and returns
    /// (now, estimate) at every call.
    fn run(line: &mut DelayLine, dt_ns: u64, end_ns: u64) -> Vec<(u64, Option<Estimate>)> {
        (0..=end_ns / dt_ns)
            .map(|k| {
                let now = k * dt_ns;
                (now, line.step(now, now as f64 / MS as f64))
            })
            .collect()
    }

    fn check_invariant(line: &DelayLine) {
        let c = line.counters();
        assert_eq!(
            c.captured,
            c.dropped + c.overflowed + c.delivered + c.superseded + line.in_flight() as u64,
            "{c:?}"
        );
    }

    #[test]
    fn ideal_default_returns_the_same_sample_truth() {
        let mut line = DelayLine::new(CameraConfig::default());
        for k in 0..2000u64 {
            let truth = (k as f64 * 1e-3).sin() * 0.05;
            let e = line.step(k * MS, truth).expect("an estimate every sample");
            assert_eq!(
                e,
                Estimate {
                    theta_rad: truth,
                    capture_ns: k * MS,
                    delivery_ns: k * MS,
                    frame_seq: k
                }
            );
            assert_eq!(e.age_ns(k * MS), 0);
        }
        assert_eq!(line.in_flight(), 0);
        assert_eq!(
            line.counters(),
            Counters {
                captured: 2000,
                delivered: 2000,
                ..Counters::default()
            }
        );
    }

    #[test]
    fn camera30_exact_delivery_times_and_order() {
        let mut line = DelayLine::new(CameraConfig::camera30());
        let out = run(&mut line, MS, 400 * MS);
        // Nothing before 100 ms.
        assert!(out[..100].iter().all(|(_, e)| e.is_none()));
        // The estimate changes exactly at the first sample at or after each
        // delivery time 100 ms + k·33.333333 ms, to frame k, captured at the
        // first sample at or after k·33.333333 ms with that sample's truth.
        let changes: Vec<(u64, Estimate)> = out
            .windows(2)
            .filter(|w| w[0].1 != w[1].1)
            .map(|w| (w[1].0, w[1].1.unwrap()))
            .collect();
        let expected: Vec<(u64, u64, u64, f64)> = vec![
            // (sample time ms, capture ns, delivery ns, truth at capture sample)
            (100, 0, 100_000_000, 0.0),
            (134, 33_333_333, 133_333_333, 34.0),
            (167, 66_666_666, 166_666_666, 67.0),
            (200, 99_999_999, 199_999_999, 100.0),
            (234, 133_333_332, 233_333_332, 134.0),
            (267, 166_666_665, 266_666_665, 167.0),
            (300, 199_999_998, 299_999_998, 200.0),
            (334, 233_333_331, 333_333_331, 234.0),
            (367, 266_666_664, 366_666_664, 267.0),
            (400, 299_999_997, 399_999_997, 300.0),
        ];
        assert_eq!(changes.len(), expected.len(), "{changes:?}");
        for (k, ((t, e), &(t_ms, cap, del, truth))) in changes.iter().zip(&expected).enumerate() {
            assert_eq!(*t, t_ms * MS, "frame {k}");
            assert_eq!(e.frame_seq, k as u64);
            assert_eq!(e.capture_ns, cap);
            assert_eq!(e.delivery_ns, del);
            assert_eq!(e.theta_rad, truth, "frame {k}");
        }
        // At 250 ms the controller sees frame 4, captured 116.67 ms earlier.
        assert_eq!(out[250].1.unwrap().age_ns(250 * MS), 250 * MS - 133_333_332);
        check_invariant(&line);
    }

    #[test]
    fn a_step_exactly_at_the_delivery_time_gets_the_frame() {
        let mut line = DelayLine::new(CameraConfig::camera30());
        assert_eq!(line.step(99_999_999, 0.0), None);
        assert_eq!(line.step(100_000_000, 0.0).unwrap().frame_seq, 0);
        assert_eq!(line.step(133_333_332, 0.0).unwrap().frame_seq, 0);
        assert_eq!(line.step(133_333_333, 0.0).unwrap().frame_seq, 1);
    }

    /// Brute force: the newest (by capture) of all non-lost frames with
    /// delivery ≤ now, from an independent camera with the same seed.
    fn reference(
        config: CameraConfig,
        truth_at_capture: impl Fn(u64) -> f64,
        n: usize,
    ) -> Vec<Frame> {
        let mut src = FrameSource::new(config);
        (0..n)
            .map(|_| {
                let t = src.next_capture_ns();
                src.capture(truth_at_capture(t))
            })
            .collect()
    }

    #[test]
    fn jitter_never_reorders_the_used_estimate() {
        for dist in [
            JitterDistribution::Uniform,
            JitterDistribution::Normal,
            JitterDistribution::Exponential,
        ] {
            // Jitter of several frame periods: frames overtake each other.
            let cfg = CameraConfig {
                frame_period_ns: 10 * MS,
                latency_ns: 20 * MS,
                jitter_ns: 30 * MS,
                jitter_distribution: dist,
                drop_probability: 0.1,
                seed: 7,
                ..CameraConfig::default()
            };
            let end = 20_000 * MS;
            // Captures fall on the 1 ms grid, so the truth at capture is
            // the truth of the capture time.
            let frames = reference(cfg, |t| t as f64, (end / cfg.frame_period_ns) as usize + 1);
            let mut line = DelayLine::new(cfg);
            let mut last_capture = None;
            let mut overtaken = 0;
            for w in frames.windows(2) {
                if let (Some(a), Some(b)) = (w[0].delivery_ns, w[1].delivery_ns) {
                    overtaken += usize::from(b <= a);
                }
            }
            assert!(
                overtaken > 100,
                "{dist:?}: the test must see reordering ({overtaken})"
            );
            for k in 0..=end / MS {
                let now = k * MS;
                let got = line.step(now, now as f64);
                let want = frames
                    .iter()
                    .rfind(|f| f.capture_ns <= now && f.delivery_ns.is_some_and(|d| d <= now));
                assert_eq!(
                    got.map(|e| e.frame_seq),
                    want.map(|f| f.seq),
                    "{dist:?} at {now}"
                );
                if let (Some(e), Some(f)) = (got, want) {
                    assert_eq!(
                        (e.capture_ns, Some(e.delivery_ns), e.theta_rad),
                        (f.capture_ns, f.delivery_ns, f.theta_rad)
                    );
                    assert!(
                        Some(e.capture_ns) >= last_capture,
                        "{dist:?}: went back in capture time"
                    );
                    last_capture = Some(e.capture_ns);
                }
            }
            let c = line.counters();
            assert!(c.superseded > 100, "{dist:?}: {c:?}");
            assert_eq!(c.overflowed, 0, "{dist:?}: the default ring must suffice");
            check_invariant(&line);
        }
    }

    #[test]
    fn results_do_not_depend_on_how_often_step_is_called() {
        let cfg = CameraConfig {
            frame_period_ns: 10 * MS,
            latency_ns: 35 * MS,
            jitter_ns: 15 * MS,
            drop_probability: 0.15,
            burst_drop_probability: 0.02,
            burst_length: 4,
            noise_std_rad: 1e-3,
            seed: 42,
            ..CameraConfig::default()
        };
        // Truth constant over each frame period, so that every schedule
        // below (all on multiples of the capture times) hands each capture
        // the same value.
        let truth = |t: u64| (t / (10 * MS)) as f64 * 1e-3;
        let schedule = |dt: u64| {
            let mut line = DelayLine::new(cfg);
            let mut at_5ms = Vec::new();
            for k in 0..=(10_000 * MS) / dt {
                let now = k * dt;
                let e = line.step(now, truth(now));
                if now.is_multiple_of(5 * MS) {
                    at_5ms.push(e);
                }
            }
            (at_5ms, line.counters(), line.in_flight())
        };
        let fine = schedule(MS / 4);
        assert_eq!(fine, schedule(MS));
        assert_eq!(fine, schedule(5 * MS));
        assert!(fine.1.dropped > 0 && fine.1.superseded > 0, "{:?}", fine.1);
    }

    #[test]
    fn same_seed_same_estimates_other_seed_other_estimates() {
        let cfg = CameraConfig {
            jitter_ns: 20 * MS,
            jitter_distribution: JitterDistribution::Exponential,
            drop_probability: 0.2,
            burst_drop_probability: 0.05,
            burst_length: 3,
            noise_std_rad: 5e-4,
            ..CameraConfig::camera30()
        };
        let a = run(&mut DelayLine::new(cfg), MS, 5000 * MS);
        assert_eq!(a, run(&mut DelayLine::new(cfg), MS, 5000 * MS));
        let b = run(
            &mut DelayLine::new(CameraConfig { seed: 99, ..cfg }),
            MS,
            5000 * MS,
        );
        assert_ne!(a, b);
        let seqs = |r: &[(u64, Option<Estimate>)]| {
            r.iter()
                .filter_map(|(_, e)| e.map(|e| e.frame_seq))
                .collect::<Vec<_>>()
        };
        assert_ne!(
            seqs(&a),
            seqs(&b),
            "the drop patterns differ, not only the noise"
        );
    }

    #[test]
    fn drop_rate_over_many_frames() {
        let cfg = CameraConfig {
            drop_probability: 0.25,
            seed: 3,
            ..CameraConfig::default()
        };
        let mut line = DelayLine::new(cfg);
        let n = 100_000u64;
        let mut fresh = 0;
        for k in 0..n {
            // With no latency, a frame is fresh at its own sample unless lost.
            fresh += u64::from(line.step(k * MS, 0.0).is_some_and(|e| e.frame_seq == k));
        }
        let c = line.counters();
        assert_eq!(c.captured, n);
        assert_eq!(c.dropped + c.delivered, n);
        assert_eq!(c.delivered, fresh);
        let rate = c.dropped as f64 / n as f64;
        assert!(
            (rate - 0.25).abs() < 5.0 * (0.25f64 * 0.75 / n as f64).sqrt(),
            "rate {rate}"
        );
    }

    #[test]
    fn set_timing_applies_from_the_next_captured_frame() {
        let mut line = DelayLine::new(CameraConfig::camera30());
        assert_eq!(line.step(50 * MS, 0.0), None); // frames 0 and 1 captured
        line.set_timing(10 * MS, 0, 0.0).unwrap();
        assert_eq!(line.current_latency_ns(), 10 * MS);
        assert_eq!(line.config().latency_ns, 10 * MS);
        // Frame 2 (66.67 ms) gets 10 ms and overtakes frames 0 and 1, which
        // keep their 100 ms.
        assert_eq!(line.step(76 * MS, 0.0), None);
        let e = line.step(77 * MS, 0.0).unwrap();
        assert_eq!(
            (e.frame_seq, e.capture_ns, e.delivery_ns),
            (2, 66_666_666, 76_666_666)
        );
        assert_eq!(line.counters().superseded, 2);
        assert_eq!(line.in_flight(), 0);
        // Back to a slow link: frame 3 (100 ms) is the first with 100 ms again.
        line.step(90 * MS, 0.0);
        line.set_timing(100 * MS, 0, 0.0).unwrap();
        assert_eq!(line.step(199 * MS, 0.0).unwrap().frame_seq, 2);
        assert_eq!(line.step(200 * MS, 0.0).unwrap().frame_seq, 3);
        assert!(line.set_timing(0, 0, 2.0).is_err());
        assert_eq!(line.current_latency_ns(), 100 * MS);
        check_invariant(&line);
    }

    #[test]
    fn a_full_ring_drops_the_oldest_and_counts_it() {
        // 1 kHz with 3 ms latency and 0..=4 ms jitter needs 7 slots + margin.
        let cfg = CameraConfig {
            latency_ns: 3 * MS,
            jitter_ns: 4 * MS,
            seed: 5,
            ..CameraConfig::default()
        };
        assert_eq!(DelayLine::capacity_for(&cfg), 7 + 1 + RING_MARGIN);
        let mut roomy = DelayLine::new(cfg);
        let full = run(&mut roomy, MS, 2000 * MS);
        assert_eq!(roomy.counters().overflowed, 0);
        // Five slots: frames that draw a long jitter are evicted (they are
        // the oldest in flight) while the others still get through.
        let mut tight = DelayLine::with_capacity(cfg, 5, 0);
        assert_eq!(tight.capacity(), 5);
        let out = run(&mut tight, MS, 2000 * MS);
        let c = tight.counters();
        assert!(c.overflowed > 0 && c.delivered > 0, "{c:?}");
        assert!(tight.in_flight() <= 5);
        check_invariant(&tight);
        // Every estimate the tight ring gives is one the roomy ring gave
        // at some time, and never newer than the roomy one at that time.
        for ((t, a), (_, b)) in out.iter().zip(&full) {
            if let Some(a) = a {
                let b = b.expect("roomy has one whenever tight has");
                assert!(a.frame_seq <= b.frame_seq, "at {t}");
                assert_eq!(
                    a.delivery_ns,
                    full.iter()
                        .find_map(|(_, e)| e.filter(|e| e.frame_seq == a.frame_seq))
                        .unwrap()
                        .delivery_ns
                );
            }
        }
        // Far too small for the latency: every frame is evicted before it
        // arrives, which is why set_timing grows the ring.
        let mut starved = DelayLine::with_capacity(
            CameraConfig {
                latency_ns: 10 * MS,
                ..CameraConfig::default()
            },
            4,
            0,
        );
        assert!(run(&mut starved, MS, 100 * MS)
            .iter()
            .all(|(_, e)| e.is_none()));
        assert_eq!(starved.counters().overflowed, 101 - 4);
    }

    #[test]
    fn set_timing_grows_the_ring_for_a_longer_latency() {
        let mut line = DelayLine::new(CameraConfig::default());
        assert_eq!(line.capacity(), 1 + RING_MARGIN);
        line.step(0, 0.0);
        line.set_timing(50 * MS, 0, 0.0).unwrap();
        assert_eq!(line.capacity(), 50 + 1 + RING_MARGIN);
        let e = line.step(51 * MS, 0.0).unwrap();
        assert_eq!((e.frame_seq, e.delivery_ns), (1, 51 * MS));
        assert_eq!(line.counters().overflowed, 0);
        // A shorter latency never shrinks it.
        line.set_timing(0, 0, 0.0).unwrap();
        assert_eq!(line.capacity(), 50 + 1 + RING_MARGIN);
    }

    #[test]
    fn late_calls_capture_every_due_frame_with_the_call_truth() {
        let mut line = DelayLine::new(CameraConfig::default());
        line.step(0, 1.0);
        // 5 ms late: frames 1..=5 captured now, all with truth 2.0.
        let e = line.step(5 * MS, 2.0).unwrap();
        assert_eq!((e.frame_seq, e.capture_ns, e.theta_rad), (5, 5 * MS, 2.0));
        let c = line.counters();
        assert_eq!(c.captured, 6);
        // Frames 1..4 arrived (at their capture times) before frame 5.
        assert_eq!((c.delivered, c.superseded), (6, 0));
    }

    #[test]
    fn epoch_and_a_clock_that_goes_back() {
        let t0 = 1_234_567_890_123_456;
        let mut line = DelayLine::starting_at(CameraConfig::camera30(), t0);
        assert_eq!(line.next_capture_ns(), t0);
        assert_eq!(line.step(t0 + 99 * MS, 0.5), None);
        assert_eq!(line.counters().captured, 3);
        let e = line.step(t0 + 100 * MS, 0.5).unwrap();
        assert_eq!((e.capture_ns, e.delivery_ns), (t0, t0 + 100 * MS));
        // An earlier time is the latest seen: nothing is un-delivered.
        assert_eq!(line.step(t0, 0.0), Some(e));
        assert_eq!(line.counters().captured, 4);
        assert_eq!(e.age_ns(t0 - 1), 0);
    }

    #[test]
    fn the_adversary_pushes_away_from_zero_else_rushes_through_it() {
        // Error now +: the most negative candidate wins.
        assert_eq!(adversary_choice(0.5, [0.3, -0.2, -0.4, 0.1]), Some(2));
        // Error now −: the most positive.
        assert_eq!(adversary_choice(-0.5, [0.3, -0.2, 0.7, 0.1]), Some(2));
        // No opposite sign: the largest of the same sign.
        assert_eq!(adversary_choice(0.5, [0.3, 0.9, 0.2]), Some(1));
        // Ties go to the newest.
        assert_eq!(adversary_choice(1.0, [-0.4, -0.4, 0.0]), Some(1));
        assert_eq!(adversary_choice(1.0, []), None);
    }

    fn adversarial(latency_ms: u64, jitter_ms: u64) -> CameraConfig {
        CameraConfig {
            latency_ns: latency_ms * MS,
            jitter_ns: jitter_ms * MS,
            jitter_distribution: JitterDistribution::Adversarial,
            ..CameraConfig::default()
        }
    }

    #[test]
    fn the_adversary_at_zero_jitter_is_the_constant_delay() {
        let mut adv = DelayLine::new(adversarial(40, 0));
        let mut constant = DelayLine::new(CameraConfig {
            latency_ns: 40 * MS,
            ..CameraConfig::default()
        });
        for k in 0..2000u64 {
            let truth = (k as f64 * 3e-3).sin();
            let a = adv.step_with_reference(k * MS, truth, 0.2);
            let c = constant.step(k * MS, truth);
            assert_eq!(
                a.map(|e| (e.frame_seq, e.theta_rad)),
                c.map(|e| (e.frame_seq, e.theta_rad))
            );
        }
        check_invariant(&adv);
    }

    #[test]
    fn the_adversary_keeps_ages_in_range_and_frames_in_order() {
        let (l, j) = (30, 50);
        let mut line = DelayLine::new(adversarial(l, j));
        let mut last_seq = None;
        let mut ages = Vec::new();
        for k in 0..5000u64 {
            let now = k * MS;
            // An oscillating truth around the reference 0.
            let truth = (k as f64 * 2e-2).sin();
            if let Some(e) = line.step_with_reference(now, truth, 0.0) {
                assert!(Some(e.frame_seq) >= last_seq, "at {now}");
                last_seq = Some(e.frame_seq);
                if now >= (l + j) * MS {
                    ages.push(e.age_ns(now) / MS);
                }
            }
        }
        let (lo, hi) = (*ages.iter().min().unwrap(), *ages.iter().max().unwrap());
        assert!(lo >= l && hi <= l + j, "{lo}..{hi}");
        // It uses the whole range: it holds extremes to the oldest age.
        assert_eq!(hi, l + j);
        assert!(lo < l + j / 2, "{lo}");
        assert_eq!(line.counters().overflowed, 0);
        check_invariant(&line);
    }
}
