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
            Some(last) if seq > last => seq - last - 1,
            Some(last) if seq == last => {
                self.repeats += 1;
                return;
            }
            // The first publisher, or a new one: numbers from 0.
            _ => {
                self.publishers += 1;
                self.skips_used = 0;
                seq
            }
        };
        let explained = gap.min(skipped.saturating_sub(self.skips_used));
        self.skips_used += explained;
        self.lost += gap - explained;
        self.last = Some(seq);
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
    fn an_uncounted_topic_only_counts_messages() {
        let mut c = SequenceCounter::uncounted();
        for seq in [5, 1, 9] {
            c.take(seq, 0);
        }
        let l = c.loss("/c");
        assert_eq!((l.messages, l.lost), (3, None));
    }
}
