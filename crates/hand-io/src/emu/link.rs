//! The emulator on a link: in memory ([`EmulatorBus`]) or served over
//! cannelloni UDP with fault injection ([`run`]).

use crate::can::{CanFrame, CanTransport, TransportError};
use crate::cannelloni::CannelloniTransport;
use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::Emulator;

/// Decides which frames from the drives an [`EmulatorBus`] loses.
pub type DropFilter = Box<dyn FnMut(&CanFrame) -> bool + Send>;

/// The emulator behind [`CanTransport`], in memory: what the master sends
/// goes straight in, what the drives answer comes straight back. For tests
/// of the master without sockets.
pub struct EmulatorBus {
    emu: Emulator,
    rx: VecDeque<CanFrame>,
    /// Frames from the drives for which this returns true are lost.
    pub drop_filter: Option<DropFilter>,
}

impl EmulatorBus {
    /// The bus with the emulator on it.
    pub fn new(emu: Emulator) -> Self {
        EmulatorBus {
            emu,
            rx: VecDeque::new(),
            drop_filter: None,
        }
    }

    /// The emulator.
    pub fn emulator(&self) -> &Emulator {
        &self.emu
    }

    /// The emulator, to drive it directly (its clock, say).
    pub fn emulator_mut(&mut self) -> &mut Emulator {
        &mut self.emu
    }

    fn absorb(&mut self, out: Vec<CanFrame>) {
        for f in out {
            if let Some(drop) = self.drop_filter.as_mut() {
                if drop(&f) {
                    continue;
                }
            }
            self.rx.push_back(f);
        }
    }
}

impl CanTransport for EmulatorBus {
    fn send(&mut self, frame: &CanFrame) -> Result<(), TransportError> {
        // Time passed since the last call: the drives' timers first.
        let mut out = Vec::new();
        let now = Instant::now();
        self.emu.poll(now, &mut out);
        self.emu.on_frame(frame, now, &mut out);
        self.absorb(out);
        Ok(())
    }

    fn recv_timeout(&mut self, timeout: Duration) -> Result<Option<CanFrame>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let now = Instant::now();
            let mut out = Vec::new();
            self.emu.poll(now, &mut out);
            self.absorb(out);
            if let Some(f) = self.rx.pop_front() {
                return Ok(Some(f));
            }
            if now >= deadline {
                return Ok(None);
            }
            std::thread::sleep((deadline - now).min(Duration::from_micros(500)));
        }
    }

    fn try_recv(&mut self) -> Result<Option<CanFrame>, TransportError> {
        let mut out = Vec::new();
        self.emu.poll(Instant::now(), &mut out);
        self.absorb(out);
        Ok(self.rx.pop_front())
    }
}

/// Faults of the link to inject.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LinkFaults {
    /// Probability that a frame (either way) is lost.
    pub drop_probability: f64,
    /// Delay of every frame the drives send.
    pub delay: Duration,
    /// Shuffle the frames the drives send in one go (the TPDOs of a SYNC).
    pub reorder: bool,
    /// Seed of the random choices.
    pub seed: u64,
}

impl Default for LinkFaults {
    fn default() -> Self {
        LinkFaults {
            drop_probability: 0.0,
            delay: Duration::ZERO,
            reorder: false,
            seed: 1,
        }
    }
}

struct Injector {
    faults: LinkFaults,
    rng: u64,
    delayed: VecDeque<(Instant, CanFrame)>,
    dropped: u64,
}

impl Injector {
    fn new(faults: LinkFaults) -> Self {
        Injector {
            rng: faults.seed.max(1),
            faults,
            delayed: VecDeque::new(),
            dropped: 0,
        }
    }

    /// Uniform in [0, 1) (xorshift64*).
    fn uniform(&mut self) -> f64 {
        self.rng ^= self.rng >> 12;
        self.rng ^= self.rng << 25;
        self.rng ^= self.rng >> 27;
        (self.rng.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 / (1u64 << 53) as f64
    }

    fn lose(&mut self) -> bool {
        let lost =
            self.faults.drop_probability > 0.0 && self.uniform() < self.faults.drop_probability;
        self.dropped += u64::from(lost);
        lost
    }

    fn outgoing(&mut self, mut frames: Vec<CanFrame>, now: Instant) {
        frames.retain(|_| !self.lose());
        if self.faults.reorder {
            for i in (1..frames.len()).rev() {
                let j = (self.uniform() * (i + 1) as f64) as usize;
                frames.swap(i, j.min(i));
            }
        }
        let due = now + self.faults.delay;
        self.delayed.extend(frames.into_iter().map(|f| (due, f)));
    }

    fn due(&mut self, now: Instant) -> Vec<CanFrame> {
        let mut v = Vec::new();
        while self.delayed.front().is_some_and(|(t, _)| *t <= now) {
            v.push(self.delayed.pop_front().expect("checked").1);
        }
        v
    }
}

/// What a run did.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RunSummary {
    /// SYNCs served.
    pub syncs: u64,
    /// Frames lost on purpose.
    pub dropped: u64,
    /// Simulated time of the hand, s.
    pub sim_time: f64,
}

/// Serves the emulator on `transport` until `stop` is set or `duration`
/// has passed, printing its events to stderr.
pub fn run(
    emu: &mut Emulator,
    transport: &mut CannelloniTransport,
    faults: LinkFaults,
    stop: &AtomicBool,
    duration: Duration,
) -> Result<RunSummary, TransportError> {
    let start = Instant::now();
    let end = start + duration;
    let mut inj = Injector::new(faults);
    let mut out = Vec::new();
    // Without --peer the first boot-up messages go nowhere: the drives
    // announce themselves again to the first peer that writes.
    let mut peer_known = transport.peer().is_some();
    while !stop.load(Ordering::Relaxed) {
        let now = Instant::now();
        if now >= end {
            break;
        }
        let mut wake = (now + Duration::from_millis(20)).min(end);
        if let Some(t) = emu.next_deadline() {
            wake = wake.min(t);
        }
        if let Some((t, _)) = inj.delayed.front() {
            wake = wake.min(*t);
        }
        if let Some(f) = transport.recv_timeout(wake.saturating_duration_since(now))? {
            // Everything that came in one go, then the answers in one go.
            let mut frames = vec![f];
            while let Some(f) = transport.try_recv()? {
                frames.push(f);
            }
            if !peer_known && transport.peer().is_some() {
                peer_known = true;
                emu.announce_boot_up(&mut out);
            }
            for f in frames {
                if !inj.lose() {
                    emu.on_frame(&f, Instant::now(), &mut out);
                }
            }
        }
        let now = Instant::now();
        emu.poll(now, &mut out);
        inj.outgoing(std::mem::take(&mut out), now);
        let due = inj.due(now);
        if !due.is_empty() && transport.peer().is_some() {
            transport.send_all(&due)?;
        }
        for e in emu.take_events() {
            eprintln!("drive-emu: {e}");
        }
    }
    Ok(RunSummary {
        syncs: emu.syncs(),
        dropped: inj.dropped,
        sim_time: emu.sim().time(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn ms(t: Instant, ms: u64) -> Instant {
        t + Duration::from_millis(ms)
    }

    fn numbered(n: usize) -> Vec<CanFrame> {
        (0..n)
            .map(|k| CanFrame::data(0x181 + (k % 8) as u16, &(k as u32).to_le_bytes()).unwrap())
            .collect()
    }

    #[test]
    fn the_link_fault_injector_counts() {
        let t = Instant::now();
        // Drop: the share lost is the probability, seeded and repeatable.
        let run = |p: f64, seed: u64| {
            let mut inj = Injector::new(LinkFaults {
                drop_probability: p,
                seed,
                ..LinkFaults::default()
            });
            inj.outgoing(numbered(10_000), t);
            (inj.due(t).len(), inj.dropped)
        };
        let (kept, dropped) = run(0.3, 1);
        assert_eq!(kept as u64 + dropped, 10_000);
        assert!((2_700..3_300).contains(&dropped), "{dropped}");
        assert_eq!(
            run(0.3, 1),
            (kept, dropped),
            "the same seed, the same losses"
        );
        assert_ne!(run(0.3, 2), (kept, dropped));
        assert_eq!(run(0.0, 1), (10_000, 0));
        assert_eq!(run(1.0, 1), (0, 10_000));
        // Delay: nothing before it, everything in order at it.
        let mut inj = Injector::new(LinkFaults {
            delay: Duration::from_millis(5),
            ..LinkFaults::default()
        });
        inj.outgoing(numbered(8), t);
        assert!(inj.due(ms(t, 4)).is_empty());
        inj.outgoing(numbered(3), ms(t, 2));
        assert_eq!(inj.due(ms(t, 5)), numbered(8));
        assert_eq!(inj.due(ms(t, 7)), numbered(3));
        // Reorder: each batch the same frames, some batches in another order.
        let mut inj = Injector::new(LinkFaults {
            reorder: true,
            ..LinkFaults::default()
        });
        let mut shuffled = 0;
        for _ in 0..10 {
            inj.outgoing(numbered(8), t);
            let got = inj.due(t);
            let mut sorted = got.clone();
            sorted.sort_by_key(|f| f.payload()[0]);
            assert_eq!(sorted, numbered(8));
            shuffled += usize::from(got != numbered(8));
        }
        assert!(shuffled >= 5, "{shuffled} of 10 batches reordered");
    }
}
