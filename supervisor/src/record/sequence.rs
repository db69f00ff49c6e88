//! Lost samples, from the sequence numbers of a topic: every number that
//! never arrived. A publisher numbers its samples from 0, +1 per sample; a
//! number lower than the last one is a new publisher (a restarted
//! process), which numbers from 0 again. A telemetry record also says how
//! many of its cycles the process skipped (their deadlines had passed):
//! those numbers were never published, and are not lost.

use serde::Serialize;

/// The count of one topic.
#[derive(Debug, Clone, Default)]
pub struct SequenceCounter {
    counted: bool,
    /// The last number.
    last: Option<u64>,
    /// The publisher's skips that explained gaps so far.
    skips_used: u64,
    /// The publisher is being replaced: the next number starts a new count.
    new_publisher: bool,
    messages: u64,
    lost: u64,
    repeats: u64,
    publishers: u64,
}

/// What a topic's count came to, for the report.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct TopicLoss {
    /// The MCAP topic.
    pub topic: String,
    /// Messages recorded.
    pub messages: u64,
    /// Numbers that never arrived; `None` for a topic whose numbers are
    /// not one publisher's count (control requests and replies).
    pub lost: Option<u64>,
    /// Numbers that arrived twice (recorded twice).
    pub repeats: u64,
    /// Publishers seen (1, plus one per restart of the process).
    pub publishers: u64,
}

impl SequenceCounter {
    /// A topic whose gaps are counted.
    pub fn new() -> Self {
        Self {
            counted: true,
            ..Self::default()
        }
    }

    /// A topic whose messages are only counted.
    pub fn uncounted() -> Self {
        Self::default()
    }

    /// Takes number `seq`, sent when its publisher had skipped `skipped`
    /// numbers so far (0 where it never skips). A publisher may count a
    /// skip in the record before the gap or in the one after it: the skips
    /// it has reported and no gap has used yet explain the next gaps.
    pub fn take(&mut self, seq: u64, skipped: u64) {
        self.messages += 1;
        if !self.counted {
            return;
        }
        let gap = match self.last {
            Some(last) if seq > last && !self.new_publisher => seq - last - 1,
            Some(last) if seq == last && !self.new_publisher => {
                self.repeats += 1;
                return;
            }
            // The first publisher of the run: numbers from 0.
            None => {
                self.publishers += 1;
                seq
            }
            // A new one (a restarted process: announced, or numbering
            // again from 0): its first number is where it starts.
            Some(_) => {
                self.publishers += 1;
                self.new_publisher = false;
                self.skips_used = skipped;
                0
            }
        };
        let explained = gap.min(skipped.saturating_sub(self.skips_used));
        // Saturating: a foreign publisher on the topic may send any number.
        self.skips_used = self.skips_used.saturating_add(explained);
        self.lost = self.lost.saturating_add(gap - explained);
        self.last = Some(seq);
    }

    /// The topic's publisher died and will be replaced (a restart): the
    /// next number is the new one's first, wherever it starts (a restarted
    /// controller numbers its cycles by the plant's states).
    pub fn publisher_replaced(&mut self) {
        self.new_publisher = self.last.is_some();
    }

    /// The count so far, under `topic`.
    pub fn loss(&self, topic: &str) -> TopicLoss {
        TopicLoss {
            topic: topic.to_owned(),
            messages: self.messages,
            lost: self.counted.then_some(self.lost),
            repeats: self.repeats,
            publishers: self.publishers,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn count(numbers: &[(u64, u64)]) -> TopicLoss {
        let mut c = SequenceCounter::new();
        for &(seq, skipped) in numbers {
            c.take(seq, skipped);
        }
        c.loss("/t")
    }

    #[test]
    fn every_missing_number_is_lost() {
        let l = count(&[(0, 0), (1, 0), (4, 0), (5, 0), (9, 0)]);
        assert_eq!(
            (l.messages, l.lost, l.repeats, l.publishers),
            (5, Some(5), 0, 1)
        );
        // Missing from the start.
        assert_eq!(count(&[(3, 0), (4, 0)]).lost, Some(3));
    }

    #[test]
    fn skipped_cycles_are_not_lost() {
        // Cycles 2 and 3 skipped by the process; 5 lost.
        let l = count(&[(0, 0), (1, 0), (4, 2), (6, 2)]);
        assert_eq!(l.lost, Some(1));
        // Skipped before the first record.
        assert_eq!(count(&[(2, 2), (3, 2)]).lost, Some(0));
        // The skip counted in the record before the gap.
        assert_eq!(
            count(&[(0, 1), (2, 1), (3, 1), (6, 3), (8, 3)]).lost,
            Some(1)
        );
    }

    #[test]
    fn a_restarted_publisher_counts_from_zero_and_repeats_are_told_apart() {
        let l = count(&[(0, 0), (1, 0), (2, 0), (2, 0), (0, 0), (2, 0)]);
        assert_eq!((l.lost, l.repeats, l.publishers), (Some(1), 1, 2));
    }

    #[test]
    fn a_foreign_number_far_ahead_does_not_overflow_the_count() {
        let mut c = SequenceCounter::new();
        c.take(0, 0);
        c.take(u64::MAX / 2 + 2, 0);
        c.publisher_replaced();
        c.take(0, 0);
        c.take(u64::MAX, 0);
        assert_eq!(c.loss("/t").lost, Some(u64::MAX));
    }

    #[test]
    fn a_replaced_publisher_starts_where_it_starts() {
        let mut c = SequenceCounter::new();
        for seq in [0, 1, 2] {
            c.take(seq, 0);
        }
        c.publisher_replaced();
        for (seq, skipped) in [(130, 0), (131, 0), (133, 0), (135, 1)] {
            c.take(seq, skipped);
        }
        let l = c.loss("/t");
        // 132 lost; 134 skipped by the process.
        assert_eq!((l.lost, l.publishers, l.messages), (Some(1), 2, 7));
    }

    #[test]
    fn an_uncounted_topic_only_counts_messages() {
        let mut c = SequenceCounter::uncounted();
        for seq in [5, 1, 9] {
            c.take(seq, 0);
        }
        let l = c.loss("/c");
        assert_eq!((l.messages, l.lost), (3, None));
    }
}
