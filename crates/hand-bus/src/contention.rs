//! [`WaitStrategy::YieldThenBlock`](crate::WaitStrategy::YieldThenBlock)'s
//! answer to a contended core: when a `sched_yield` kept the caller off its
//! core for long, the subscriber blocks on the futex for a while instead of
//! polling, and the while doubles each time the contention comes back
//! right after it.
//!
//! # Why a backoff
//!
//! A yield to a CPU-bound task (a compiler, another stack, a host stealing
//! the vCPU) costs a whole scheduler slice, a futex wake-up does not; so
//! under a hog a poller must stop polling. But one long yield is usually
//! not a hog: the supervisor creating its files, a kernel thread, a burst
//! of interrupts. On the 2-vCPU bench machine a 21 s lockstep run saw about
//! ten yields over 0.5 ms, 40–80 ms apart, with no hog at all; a fixed
//! 50 ms block after each kept its three processes blocking (a futex
//! wake-up per hop, 37,500 futex calls in the run) for most of it.
//! Doubling from 1 ms costs such a burst 1 ms (5,700 futex calls), and
//! still reaches the 50 ms ceiling within seven long yields when a hog
//! takes the core every time polling resumes. Interleaved runs, medians:
//! 0.86 s with the fixed block, 0.67 s with the backoff (nine of each);
//! with two CPU hogs, 2.6–3.5 s and 2.8–3.0 s (blocking at once:
//! 1.9–2.5 s).

/// A yield that kept the caller off its core this long (ns) means other
/// work holds the core for whole scheduler slices, not a peer of the stack
/// answering within µs.
pub(crate) const YIELD_CONTENDED_NS: u64 = 500_000;

/// The first block after a long yield, ns.
pub(crate) const FIRST_BLOCK_NS: u64 = 1_000_000;

/// The longest block, ns: what one long yield costs (a slice, a few ms)
/// stays a small part of the time under a hog.
pub(crate) const MAX_BLOCK_NS: u64 = 50_000_000;

/// A long yield this soon (ns) after the previous block ended is the same
/// contention coming back: a hog takes the core within a slice of polling
/// resuming, a passing burst does not.
pub(crate) const REPEAT_WITHIN_NS: u64 = 10_000_000;

/// When a subscriber may poll again, and how long it blocked last time.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct ContentionBackoff {
    /// Monotonic ns before which the subscriber blocks instead of polling
    /// (0: never contended).
    block_until_ns: u64,
    /// The last block's length, ns (0: never contended).
    block_ns: u64,
}

impl ContentionBackoff {
    /// Whether a wait starting at `now_ns` may poll.
    pub(crate) fn may_poll(&self, now_ns: u64) -> bool {
        now_ns >= self.block_until_ns
    }

    /// After a yield that ended at `now_ns` and kept the caller off its core
    /// for `off_core_ns`: `true` when the core is contended, and then the
    /// subscriber blocks until [`may_poll`](Self::may_poll) says otherwise.
    pub(crate) fn after_yield(&mut self, now_ns: u64, off_core_ns: u64) -> bool {
        if off_core_ns <= YIELD_CONTENDED_NS {
            return false;
        }
        let repeated =
            self.block_ns > 0 && now_ns.saturating_sub(self.block_until_ns) <= REPEAT_WITHIN_NS;
        self.block_ns = if repeated {
            (self.block_ns * 2).min(MAX_BLOCK_NS)
        } else {
            FIRST_BLOCK_NS
        };
        self.block_until_ns = now_ns.saturating_add(self.block_ns);
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: u64 = 1_000_000;

    #[test]
    fn a_short_yield_is_no_contention() {
        let mut b = ContentionBackoff::default();
        assert!(!b.after_yield(5 * MS, YIELD_CONTENDED_NS));
        assert!(b.may_poll(5 * MS));
        assert_eq!(b, ContentionBackoff::default());
    }

    #[test]
    fn one_long_yield_blocks_for_the_first_block_only() {
        let mut b = ContentionBackoff::default();
        assert!(b.after_yield(100 * MS, YIELD_CONTENDED_NS + 1));
        assert!(!b.may_poll(100 * MS));
        assert!(!b.may_poll(101 * MS - 1));
        assert!(b.may_poll(101 * MS));
    }

    #[test]
    fn contention_right_after_each_block_doubles_it_up_to_the_ceiling() {
        let mut b = ContentionBackoff::default();
        let mut now = 0;
        let mut blocks = Vec::new();
        for _ in 0..9 {
            assert!(b.after_yield(now, 3 * MS));
            blocks.push(b.block_ns / MS);
            // Polling resumes at the block's end; the hog takes the core
            // again within its slice.
            now = b.block_until_ns + 3 * MS;
        }
        assert_eq!(blocks, [1, 2, 4, 8, 16, 32, 50, 50, 50]);
    }

    #[test]
    fn contention_long_after_the_last_block_starts_again_from_the_first() {
        let mut b = ContentionBackoff::default();
        assert!(b.after_yield(0, MS));
        assert!(b.after_yield(b.block_until_ns + MS, MS));
        assert_eq!(b.block_ns, 2 * MS);
        let later = b.block_until_ns + REPEAT_WITHIN_NS + 1;
        assert!(b.after_yield(later, MS));
        assert_eq!(b.block_ns, FIRST_BLOCK_NS);
        assert_eq!(b.block_until_ns, later + FIRST_BLOCK_NS);
    }
}
