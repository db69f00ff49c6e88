//! `supervisor inject`: changes a running stack's camera timing.
//!
//! The request goes on `<instance>/supervisor/control` as a
//! [`ControlRequest`]; the stack's vision process applies it from its next
//! captured frame (or refuses it, keeping its old timing) and answers on
//! `<instance>/vision/control_reply` (see the `vision-sim` binary). This
//! side only sends, waits for the answer to its own request, and says what
//! happened. The range check is the stack's: the same function
//! ([`hand_stack::camera::check_timing`]) judges scheduled and live changes, so
//! a value is refused by the process that would have to apply it.

use std::time::{Duration, Instant};

use hand_bus::{
    monotonic_ns, Bus, BusError, ControlReply, ControlRequest, ProcessKind, WaitStrategy,
};

use hand_stack::camera::TimingRefusal;

/// How long `inject` looks for the stack's control subscriber: the
/// service exists as soon as the vision process has opened its ports.
pub const DISCOVERY_TIMEOUT: Duration = Duration::from_millis(1500);

/// How long `inject` waits for the answer. The vision process polls for
/// requests every control period (real time) or every sample (lockstep), so
/// a healthy stack answers within milliseconds.
pub const REPLY_TIMEOUT: Duration = Duration::from_secs(5);

/// What to inject where.
#[derive(Debug, Clone, PartialEq)]
pub struct InjectOptions {
    /// The stack's instance name.
    pub instance: String,
    /// New latency, ms.
    pub delay_ms: f64,
    /// New jitter, ms.
    pub jitter_ms: f64,
    /// New drop probability.
    pub drop_probability: f64,
}

/// How an injection ended.
#[derive(Debug, Clone, PartialEq)]
pub enum InjectOutcome {
    /// Applied from the next frame; the reply holds the timing in force.
    Accepted(ControlReply),
    /// Refused; the reply holds the timing the stack keeps.
    Refused(ControlReply, TimingRefusal),
    /// No stack of that name answers: the reason.
    NoStack(String),
}

/// Sends the request and waits for its answer; see the module docs.
pub fn inject(opts: &InjectOptions) -> Result<InjectOutcome, BusError> {
    let bus = Bus::open(&opts.instance, "inject")?;
    let names = bus.names().clone();
    let replies = bus.subscriber(&names.control_reply(ProcessKind::Vision))?;
    let requests = bus.publisher(&names.supervisor_control())?;
    let until = Instant::now() + DISCOVERY_TIMEOUT;
    while requests.subscriber_count() == 0 || replies.publisher_count() == 0 {
        if Instant::now() >= until {
            return Ok(InjectOutcome::NoStack(format!(
                "no stack named {} is running (nothing listens on {}); start one with \
                 `supervisor run --instance {}`, or check the name",
                opts.instance,
                requests.service_name(),
                opts.instance
            )));
        }
        std::thread::sleep(Duration::from_millis(5));
    }
    // Unique enough among the requests one stack sees: the clock and the pid.
    let seq = monotonic_ns() ^ (u64::from(std::process::id()) << 48);
    requests.publish(ControlRequest {
        seq,
        delay_ms: opts.delay_ms,
        jitter_ms: opts.jitter_ms,
        drop_probability: opts.drop_probability,
    })?;
    let until = Instant::now() + REPLY_TIMEOUT;
    loop {
        let left = until.saturating_duration_since(Instant::now());
        if left.is_zero() {
            return Ok(InjectOutcome::NoStack(format!(
                "stack {} did not answer within {} s (its vision process may be stuck or \
                 stopping); check that the run is still going",
                opts.instance,
                REPLY_TIMEOUT.as_secs()
            )));
        }
        let Some(reply) = replies.wait_receive(WaitStrategy::Block, left)? else {
            continue;
        };
        if reply.answers_seq != seq {
            continue; // another operator's request
        }
        return Ok(if reply.is_accepted() {
            InjectOutcome::Accepted(reply)
        } else if reply.error_code == ControlReply::ERR_DELAY_BEYOND_MARGIN {
            let refusal = TimingRefusal::beyond_margin(opts.delay_ms, reply.max_delay_ms);
            InjectOutcome::Refused(reply, refusal)
        } else {
            let refusal = TimingRefusal::of_code(
                reply.error_code,
                opts.delay_ms,
                opts.jitter_ms,
                opts.drop_probability,
            );
            InjectOutcome::Refused(reply, refusal)
        });
    }
}

/// The warning for an accepted delay above half the loop's predicted
/// critical delay, if it is: the loop still holds, but rings.
pub fn margin_warning(delay_ms: f64, r: &ControlReply) -> Option<String> {
    let critical = r.predicted_critical_delay_ms;
    (critical.is_finite() && delay_ms > critical / 2.0).then(|| {
        format!(
            "{delay_ms} ms is above half the loop's predicted critical delay ({critical:.0} ms, \
             π/(2K)): expect overshoot and ringing, and a loss of stability from {critical:.0} ms"
        )
    })
}

/// The timing of a reply, for messages.
pub fn timing_text(r: &ControlReply) -> String {
    format!(
        "delay {} ms, jitter {} ms, drop probability {}",
        r.delay_ms, r.jitter_ms, r.drop_probability
    )
}
