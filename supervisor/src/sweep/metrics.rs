//! What one point of the study measured, from its run's timeseries: the
//! step response's error measures and the stability verdict.
//!
//! Everything here is a pure function of the samples, so the classifier
//! can be tested on synthetic series and the numbers of a sweep can be
//! recomputed from the `timeseries.csv` files it leaves behind.

use std::io;
use std::path::Path;

use serde::{Deserialize, Serialize};

/// One control sample as the study sees it. Degrees and millimetres, as in
/// `timeseries.csv`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TraceSample {
    /// Time of the sample, s.
    pub t_s: f64,
    /// θ_o, degrees.
    pub theta_o_deg: f64,
    /// e = θ_o − θ_o^d, degrees.
    pub error_deg: f64,
    /// The smaller of the two fingertips' normal deformations d_n, mm: the
    /// grasp is lost at 0.
    pub min_d_n_mm: f64,
}

/// Reads the samples the study needs from a run's `timeseries.csv`, by
/// column name, so a reordered or extended file still reads.
pub fn read_trace(path: &Path) -> io::Result<Vec<TraceSample>> {
    let text = std::fs::read_to_string(path).map_err(|e| {
        io::Error::new(
            e.kind(),
            format!(
                "cannot read the point's timeseries {}: {e}; the runner must leave it in the point's directory",
                path.display()
            ),
        )
    })?;
    parse_trace(&text).map_err(|msg| {
        io::Error::new(
            io::ErrorKind::InvalidData,
            format!("{}: {msg}", path.display()),
        )
    })
}

/// The columns [`read_trace`] takes, by name; the others are skipped.
#[derive(Deserialize)]
struct TraceRow {
    t_s: f64,
    theta_o_deg: f64,
    theta_o_desired_deg: f64,
    d_n1_mm: f64,
    d_n2_mm: f64,
}

/// [`read_trace`] on text, with the `csv` crate.
pub fn parse_trace(text: &str) -> Result<Vec<TraceSample>, String> {
    let mut table = csv::ReaderBuilder::new()
        .trim(csv::Trim::All)
        .from_reader(text.as_bytes());
    let header = table
        .headers()
        .map_err(|e| format!("the timeseries' header cannot be read: {e}"))?;
    if header.is_empty() {
        return Err("the timeseries is empty (no header)".into());
    }
    for name in [
        "t_s",
        "theta_o_deg",
        "theta_o_desired_deg",
        "d_n1_mm",
        "d_n2_mm",
    ] {
        if !header.iter().any(|n| n == name) {
            return Err(format!(
                "not a timeseries of this stack: column `{name}` is missing from the header"
            ));
        }
    }
    table
        .deserialize()
        .map(|row| {
            let r: TraceRow = row.map_err(|e| format!("not a number where one belongs: {e}"))?;
            Ok(TraceSample {
                t_s: r.t_s,
                theta_o_deg: r.theta_o_deg,
                error_deg: r.theta_o_deg - r.theta_o_desired_deg,
                min_d_n_mm: r.d_n1_mm.min(r.d_n2_mm),
            })
        })
        .collect()
}

/// The one step of the study's trajectory: θ_o^d = 0 until `at_s`, then
/// `size_deg` to the end of the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StepInput {
    /// When θ_o^d steps, s.
    pub at_s: f64,
    /// By how much, degrees (either sign).
    pub size_deg: f64,
}

impl Default for StepInput {
    /// 3° at 1 s: the paper's first step, small enough that the grasp
    /// stays in its linear range even through a marginal oscillation that
    /// doubles it (the paper's own staircase reaches 6°).
    fn default() -> Self {
        StepInput {
            at_s: 1.0,
            size_deg: 3.0,
        }
    }
}

/// The settling band, as a fraction of the step: 5 %.
pub const SETTLING_BAND: f64 = 0.05;

/// How long |e| must have stayed inside the band at the end of the run for
/// the run to count as settled, s. Without it a run that only crosses
/// the band on its very last samples would report a settling time.
pub const SETTLING_HOLD_S: f64 = 1.0;

/// Settling time: the time from the step until |e| enters the band of
/// ±5 % of the step size for good, that is, the time after the step of the
/// first sample from which every later sample has |e| ≤ 0.05·|step|.
/// `None` if the run never settles: the last sample is outside the band,
/// or it has been inside for less than [`SETTLING_HOLD_S`], or the run has
/// no sample after the step.
pub fn settling_time_s(trace: &[TraceSample], step: &StepInput) -> Option<f64> {
    let band = SETTLING_BAND * step.size_deg.abs();
    let after: Vec<&TraceSample> = trace.iter().filter(|s| s.t_s >= step.at_s).collect();
    let last = after.last()?;
    // The first sample of the final run of in-band samples.
    let mut entered = None;
    for s in after.iter().rev() {
        if s.error_deg.abs() <= band {
            entered = Some(s.t_s);
        } else {
            break;
        }
    }
    let entered = entered?;
    (last.t_s - entered >= SETTLING_HOLD_S - 1e-9).then_some(entered - step.at_s)
}

/// Overshoot: how far θ_o went beyond the target in the step's direction,
/// max over the samples after the step of sign(step)·(θ_o − θ_o^d),
/// degrees, and 0 if it never got past the target. `None` with no sample
/// after the step.
pub fn overshoot_deg(trace: &[TraceSample], step: &StepInput) -> Option<f64> {
    let sign = if step.size_deg < 0.0 { -1.0 } else { 1.0 };
    trace
        .iter()
        .filter(|s| s.t_s >= step.at_s)
        .map(|s| sign * s.error_deg)
        .fold(None, |m: Option<f64>, v| Some(m.map_or(v, |m| m.max(v))))
        .map(|m| m.max(0.0))
}

/// The numbers [`classify`] judges by. [`StabilityCriteria::for_step`]
/// gives the study's values.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StabilityCriteria {
    /// The step the run answers.
    pub step: StepInput,
    /// Planned end of the run, s: a run whose samples stop earlier than
    /// one sample period before it did not hold the grasp to the end.
    pub end_s: f64,
    /// Control sample period, s.
    pub sample_period_s: f64,
    /// Length of the envelope windows, s. It must hold at least one full
    /// period of the slowest oscillation near the stability boundary, so
    /// that each window's peak is a point of the envelope.
    pub window_s: f64,
    /// |e| must stay at or below this everywhere, degrees.
    pub bound_deg: f64,
    /// A window whose peak is at or below this has settled, degrees: the
    /// error is down at the level of rounding (or of the camera's noise),
    /// where its envelope no longer means anything.
    pub floor_deg: f64,
    /// The envelope must shrink at least this fast, s⁻¹ (its fitted rate
    /// must be ≤ −this): a margin against calling a constant envelope
    /// (a limit cycle) decaying.
    pub min_decay_rate_per_s: f64,
}

impl StabilityCriteria {
    /// The study's criteria for `step` in a run ending at `end_s` with
    /// windows of `window_s`: bound 10 × the step (at least 10°), floor a
    /// thousandth of the step (or `noise_floor_deg` if larger), minimum
    /// decay rate 0.002 s⁻¹.
    ///
    /// Why 0.002 s⁻¹: near the critical delay τ_c of a delayed integrator
    /// of gain K the envelope's rate moves by dσ/dτ = K²/(1 + (π/2)²) ≈
    /// 0.29 K² per second of delay, about 0.0048 s⁻¹ per 1 % of τ_c at
    /// K ≈ 1.1 s⁻¹. A margin of 0.002 s⁻¹ therefore puts the classifier's
    /// boundary within about 0.4 % below the delay where the loop really
    /// stops decaying, well inside the 2 % the bisection resolves, while a
    /// limit cycle or any growth is still refused.
    pub fn for_step(
        step: StepInput,
        end_s: f64,
        sample_period_s: f64,
        window_s: f64,
        noise_floor_deg: f64,
    ) -> Self {
        StabilityCriteria {
            step,
            end_s,
            sample_period_s,
            window_s,
            bound_deg: (10.0 * step.size_deg.abs()).max(10.0),
            floor_deg: (1e-3 * step.size_deg.abs()).max(noise_floor_deg),
            min_decay_rate_per_s: 0.002,
        }
    }

    /// Whole windows between the step and the end of the run.
    pub fn windows(&self) -> usize {
        (((self.end_s - self.step.at_s) / self.window_s) + 1e-9)
            .floor()
            .max(0.0) as usize
    }

    /// The shortest run these criteria can judge: the step plus
    /// [`MIN_WINDOWS`] windows, s.
    pub fn min_duration_s(&self) -> f64 {
        self.step.at_s + MIN_WINDOWS as f64 * self.window_s
    }
}

/// Fewest envelope windows a verdict is based on: with fewer, a slow decay
/// cannot be told from the first overshoot.
pub const MIN_WINDOWS: usize = 3;

/// The verdict on one run, with what it was based on.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct Stability {
    /// All three conditions below.
    pub stable: bool,
    /// No lost grasp: the run reached its planned end, and d_n > 0 in
    /// every sample.
    pub grasp_held: bool,
    /// Every |e| finite and within the bound.
    pub bounded: bool,
    /// The envelope decays (see [`classify`]).
    pub decays: bool,
    /// The largest |e| of the run, degrees.
    pub max_abs_error_deg: Option<f64>,
    /// Peak |e| in each window after the step, degrees.
    pub window_peaks_deg: Vec<f64>,
    /// The envelope's fitted rate over the judged windows, s⁻¹ (negative:
    /// decaying); `None` when the error had settled below the floor or no
    /// fit was possible.
    pub decay_rate_per_s: Option<f64>,
    /// Why, in one sentence.
    pub reason: String,
}

/// Whether a run is stable.
///
/// **Definition.** A run is *stable* when all three hold:
///
/// 1. *the grasp holds*: the run reaches its planned end without a lost
///    grasp (`grasp_lost` false, and d_n > 0 for both fingertips in every
///    sample);
/// 2. *the error stays bounded*: every e = θ_o − θ_o^d is finite and
///    |e| ≤ `bound_deg` (10 × the step, at least 10°);
/// 3. *its envelope decays*: cut the time after the step into consecutive
///    windows of `window_s` (at least one period of the oscillation at the
///    critical delay, ≈ 1.5 × 2π/K), and take the peak |e| of each. Over
///    the last half of the windows (at least three), either the last
///    window's peak is at or below `floor_deg` (settled: a thousandth of
///    the step) without having risen again from the floor, or the
///    least-squares slope of ln(peak) against time is at most
///    −`min_decay_rate_per_s` (0.002 s⁻¹).
///
/// Why the last half and a fitted rate: near the boundary the envelope
/// changes by only a few per cent per window, and which half-period's
/// peak falls into a window shifts from window to window, so a
/// window-to-window test with a clear margin (or "the last peak is small
/// against the step") would call slowly decaying runs unstable and put the
/// boundary several per cent below the delay where the loop really stops
/// decaying. The first windows hold the step itself and fast transients,
/// and can make a limit cycle that follows an initial drop look like a
/// decay; the last half judges the asymptotic behaviour alone. For one
/// decaying mode every window holding a full period sees the envelope at
/// a later time than the previous one, so the fitted rate has the sign of
/// the mode's real part whatever the phase.
pub fn classify(trace: &[TraceSample], grasp_lost: bool, c: &StabilityCriteria) -> Stability {
    let reached_end = trace
        .last()
        .is_some_and(|s| s.t_s >= c.end_s - 1.5 * c.sample_period_s);
    // A NaN deformation is no evidence of contact: it counts as lost.
    let contact_lost_at = trace
        .iter()
        .find(|s| s.min_d_n_mm <= 0.0 || s.min_d_n_mm.is_nan())
        .map(|s| s.t_s);
    let grasp_held = !grasp_lost && reached_end && contact_lost_at.is_none();

    let max_abs = trace
        .iter()
        .map(|s| s.error_deg.abs())
        .fold(None, |m: Option<f64>, v| {
            Some(match m {
                Some(m) if m.is_nan() => m,
                Some(_) if v.is_nan() => v,
                Some(m) => m.max(v),
                None => v,
            })
        });
    let bounded = max_abs.is_some_and(|m| m.is_finite() && m <= c.bound_deg);

    let n = c.windows();
    let mut peaks = vec![f64::NAN; n];
    for s in trace.iter().filter(|s| s.t_s >= c.step.at_s) {
        let k = ((s.t_s - c.step.at_s) / c.window_s).floor() as usize;
        if k < n {
            let e = s.error_deg.abs();
            if peaks[k].is_nan() || e > peaks[k] || e.is_nan() {
                peaks[k] = e;
            }
        }
    }
    let (decays, rate, why_not) = envelope_decays(&peaks, c);

    let stable = grasp_held && bounded && decays;
    let reason = if !grasp_held {
        match (grasp_lost || contact_lost_at.is_some(), trace.last()) {
            (true, _) => format!(
                "not stable: the grasp was lost{}",
                contact_lost_at.map_or(String::new(), |t| format!(" at {t:.3} s"))
            ),
            (false, Some(last)) => format!(
                "not stable: the run stopped at {:.3} s, before its planned end at {:.3} s",
                last.t_s, c.end_s
            ),
            (false, None) => "not stable: the run has no samples".to_string(),
        }
    } else if !bounded {
        format!(
            "not stable: max |e| = {} deg exceeds the bound of {} deg",
            max_abs.unwrap_or(f64::NAN),
            c.bound_deg
        )
    } else if !decays {
        format!("not stable: {why_not}")
    } else {
        match rate {
            Some(r) => format!(
                "stable: grasp held, max |e| {:.3} deg, envelope rate {r:.4} 1/s over the last windows of {:.2} s",
                max_abs.unwrap_or(f64::NAN),
                c.window_s
            ),
            None => format!(
                "stable: grasp held, max |e| {:.3} deg, settled below {} deg",
                max_abs.unwrap_or(f64::NAN),
                c.floor_deg
            ),
        }
    };
    Stability {
        stable,
        grasp_held,
        bounded,
        decays,
        max_abs_error_deg: max_abs,
        window_peaks_deg: peaks,
        decay_rate_per_s: rate,
        reason,
    }
}

/// Condition 3 of [`classify`] on the window peaks: (decays, fitted rate,
/// why not).
fn envelope_decays(peaks: &[f64], c: &StabilityCriteria) -> (bool, Option<f64>, String) {
    let n = peaks.len();
    if n < MIN_WINDOWS {
        return (
            false,
            None,
            format!(
                "only {n} window(s) of {} s after the step: a run of at least {} s is needed to judge the envelope",
                c.window_s,
                c.min_duration_s()
            ),
        );
    }
    if let Some(k) = peaks.iter().position(|p| p.is_nan()) {
        return (
            false,
            None,
            format!(
                "window {} after the step has no samples (or a non-finite error)",
                k + 1
            ),
        );
    }
    let m = MIN_WINDOWS.max(n.div_ceil(2)).min(n);
    let judged = &peaks[n - m..];
    let first_judged = n - m;
    // Back above the floor after having settled: something is growing.
    if let Some(k) = (1..m).find(|&k| judged[k - 1] <= c.floor_deg && judged[k] > c.floor_deg) {
        return (
            false,
            None,
            format!(
                "the error rose again from the floor of {} deg in window {}",
                c.floor_deg,
                first_judged + k + 1
            ),
        );
    }
    let above: Vec<(f64, f64)> = judged
        .iter()
        .enumerate()
        .filter(|(_, &p)| p > c.floor_deg)
        .map(|(k, &p)| ((first_judged + k) as f64 * c.window_s, p.ln()))
        .collect();
    let rate = (above.len() >= 2).then(|| slope(&above));
    if judged[m - 1] <= c.floor_deg {
        return (true, rate, String::new());
    }
    let rate = rate.expect("the judged windows are all above the floor, and there are at least 3");
    if rate <= -c.min_decay_rate_per_s {
        (true, Some(rate), String::new())
    } else {
        (
            false,
            Some(rate),
            format!(
                "the envelope does not decay: its rate over the last {m} windows of {} s is {rate:.4} 1/s (needs <= -{} 1/s); window peaks {:?} deg",
                c.window_s,
                c.min_decay_rate_per_s,
                peaks.iter().map(|p| (p * 1e4).round() / 1e4).collect::<Vec<_>>()
            ),
        )
    }
}

/// Least-squares slope of y against x.
fn slope(points: &[(f64, f64)]) -> f64 {
    let n = points.len() as f64;
    let mx = points.iter().map(|p| p.0).sum::<f64>() / n;
    let my = points.iter().map(|p| p.1).sum::<f64>() / n;
    let sxy: f64 = points.iter().map(|p| (p.0 - mx) * (p.1 - my)).sum();
    let sxx: f64 = points.iter().map(|p| (p.0 - mx).powi(2)).sum();
    sxy / sxx
}

#[cfg(test)]
mod tests {
    use super::*;

    fn step() -> StepInput {
        StepInput::default()
    }

    fn series(f: impl Fn(f64) -> f64, end_s: f64) -> Vec<TraceSample> {
        (0..(end_s * 100.0) as usize)
            .map(|k| {
                let t = k as f64 * 0.01;
                TraceSample {
                    t_s: t,
                    theta_o_deg: f(t),
                    error_deg: f(t),
                    min_d_n_mm: 1.0,
                }
            })
            .collect()
    }

    #[test]
    fn settling_and_overshoot_of_a_first_order_response() {
        // e = −3 e^{−(t−1)}: θ_o approaches +3° from below.
        let tr = series(
            |t| {
                if t < 1.0 {
                    0.0
                } else {
                    -3.0 * (-(t - 1.0)).exp()
                }
            },
            20.0,
        );
        let ts = settling_time_s(&tr, &step()).unwrap();
        assert!((ts - (20f64).ln()).abs() < 0.011, "{ts}");
        assert_eq!(overshoot_deg(&tr, &step()), Some(0.0));
    }

    #[test]
    fn overshoot_is_measured_in_the_steps_direction() {
        let tr = series(|t| if t < 1.0 { 0.0 } else { 0.7 }, 5.0);
        assert_eq!(overshoot_deg(&tr, &step()), Some(0.7));
        let down = StepInput {
            size_deg: -3.0,
            ..step()
        };
        assert_eq!(overshoot_deg(&tr, &down), Some(0.0));
        // Never back in the band: no settling time.
        assert_eq!(settling_time_s(&tr, &step()), None);
    }

    #[test]
    fn parse_reads_by_column_name() {
        let text = "t_s,theta_o_desired_deg,theta_o_deg,d_n2_mm,d_n1_mm\n0,3,1,0.5,0.7\n0.001,3,2,0.4,NaN\n";
        let tr = parse_trace(text).unwrap();
        assert_eq!(tr[0].error_deg, -2.0);
        assert_eq!(tr[0].min_d_n_mm, 0.5);
        assert_eq!(tr[1].t_s, 0.001);
        assert!(parse_trace("t_s,theta_o_deg\n")
            .unwrap_err()
            .contains("theta_o_desired_deg"));
        assert!(parse_trace("").unwrap_err().contains("empty"));
        // A field that is not a number is named with its line.
        let bad = parse_trace(
            "t_s,theta_o_desired_deg,theta_o_deg,d_n2_mm,d_n1_mm\n0,3,1,0.5,0.7\n0.001,3,x,0.4,1\n",
        )
        .unwrap_err();
        assert!(bad.contains("line: 3") || bad.contains("line 3"), "{bad}");
        // A short row is refused, not read as zeros.
        assert!(
            parse_trace("t_s,theta_o_desired_deg,theta_o_deg,d_n2_mm,d_n1_mm\n0,3,1\n").is_err()
        );
    }

    // ---- the classifier on synthetic series ----

    const END_S: f64 = 60.0;

    fn criteria() -> StabilityCriteria {
        StabilityCriteria::for_step(step(), END_S, 0.01, 8.8, 0.0)
    }

    /// e(t) after a 3° step at 1 s, sampled every 10 ms to the end.
    fn trace(e: impl Fn(f64) -> f64) -> Vec<TraceSample> {
        series(|t| if t < 1.0 { 0.0 } else { e(t - 1.0) }, END_S)
    }

    /// −3 e^{σt} cos(2πt/P): the free response of a loop near its boundary.
    fn oscillation(sigma: f64, period_s: f64) -> impl Fn(f64) -> f64 {
        move |t| -3.0 * (sigma * t).exp() * (std::f64::consts::TAU * t / period_s).cos()
    }

    #[test]
    fn a_decaying_oscillation_is_stable() {
        let v = classify(&trace(oscillation(-0.05, 6.0)), false, &criteria());
        assert!(v.stable, "{v:?}");
        assert!(v.decay_rate_per_s.unwrap() < -0.04, "{v:?}");
    }

    /// 1 % below the boundary the envelope falls by only 8 % per window; a
    /// window-to-window test with a margin would call this unstable.
    #[test]
    fn a_slowly_decaying_oscillation_is_stable() {
        for period in [5.0, 6.0, 7.3] {
            let v = classify(&trace(oscillation(-0.009, period)), false, &criteria());
            assert!(v.stable, "period {period}: {v:?}");
        }
    }

    #[test]
    fn a_growing_oscillation_is_not_stable() {
        for sigma in [0.003, 0.02] {
            let v = classify(&trace(oscillation(sigma, 6.0)), false, &criteria());
            assert!(!v.stable && v.grasp_held && v.bounded, "σ {sigma}: {v:?}");
            assert!(!v.decays, "σ {sigma}: {v:?}");
        }
        // Fast growth leaves the bound.
        let v = classify(&trace(oscillation(0.2, 6.0)), false, &criteria());
        assert!(!v.stable && !v.bounded, "{v:?}");
    }

    /// A limit cycle after an initial drop: the first windows fall, the
    /// envelope does not.
    #[test]
    fn a_limit_cycle_is_not_stable() {
        let e = |t: f64| {
            let transient = 2.0 * (-t).exp();
            -(1.0 + transient) * (std::f64::consts::TAU * t / 6.0).cos()
        };
        let v = classify(&trace(e), false, &criteria());
        assert!(!v.stable && !v.decays, "{v:?}");
    }

    #[test]
    fn a_first_order_response_settles_and_is_stable() {
        let v = classify(&trace(|t| -3.0 * (-t).exp()), false, &criteria());
        assert!(v.stable, "{v:?}");
        assert_eq!(v.decay_rate_per_s, None, "settled below the floor: {v:?}");
    }

    #[test]
    fn a_lost_grasp_is_not_stable() {
        // Decaying, but a fingertip lets go at 20 s and the run stops there.
        let mut tr: Vec<TraceSample> = trace(oscillation(-0.05, 6.0))
            .into_iter()
            .filter(|s| s.t_s <= 20.0)
            .collect();
        tr.last_mut().unwrap().min_d_n_mm = -0.01;
        let v = classify(&tr, true, &criteria());
        assert!(!v.stable && !v.grasp_held, "{v:?}");
        assert!(v.reason.contains("grasp was lost"), "{}", v.reason);
        // The same run reported complete but with d_n ≤ 0 in one sample.
        let mut tr = trace(oscillation(-0.05, 6.0));
        tr[3000].min_d_n_mm = 0.0;
        let v = classify(&tr, false, &criteria());
        assert!(!v.stable && !v.grasp_held, "{v:?}");
        // And a run that stops early without saying why is not stable either.
        let tr: Vec<TraceSample> = trace(|t| -3.0 * (-t).exp())
            .into_iter()
            .filter(|s| s.t_s < 40.0)
            .collect();
        assert!(!classify(&tr, false, &criteria()).stable);
    }

    #[test]
    fn a_non_finite_error_is_not_stable() {
        let mut tr = trace(oscillation(-0.05, 6.0));
        tr[2000].error_deg = f64::NAN;
        let v = classify(&tr, false, &criteria());
        assert!(!v.stable && !v.bounded, "{v:?}");
    }

    #[test]
    fn rising_again_from_the_floor_is_not_stable() {
        // Settles, then something starts to grow late in the run.
        let e = |t: f64| -3.0 * (-t).exp() + if t > 45.0 { 0.01 * (t - 45.0) } else { 0.0 };
        let v = classify(&trace(e), false, &criteria());
        assert!(!v.stable, "{v:?}");
    }
}
