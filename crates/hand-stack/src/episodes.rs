//! Runs of consecutive samples in some condition (the plant on its hold,
//! the controller on a stale estimate), kept for the report without
//! allocating in the cycles.

/// A run of consecutive samples.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Episode<C> {
    /// The first sample of the run.
    pub start_sample: u64,
    /// Its samples so far.
    pub samples: u64,
    /// What began it.
    pub cause: C,
}

/// At most this many episodes are kept (the count goes on); the list is
/// reserved at start.
pub const EPISODES_KEPT: usize = 256;

/// The episodes of one condition.
#[derive(Debug, Clone)]
pub struct EpisodeLog<C> {
    closed: Vec<Episode<C>>,
    closed_total: u64,
    current: Option<Episode<C>>,
    samples: u64,
}

impl<C: Copy> Default for EpisodeLog<C> {
    fn default() -> Self {
        Self {
            closed: Vec::with_capacity(EPISODES_KEPT),
            closed_total: 0,
            current: None,
            samples: 0,
        }
    }
}

impl<C: Copy> EpisodeLog<C> {
    /// Sample `k` is in the condition (`cause` starts a new episode):
    /// returns the current episode's length so far.
    pub fn during(&mut self, k: u64, cause: C) -> u64 {
        self.samples += 1;
        let e = self.current.get_or_insert(Episode {
            start_sample: k,
            samples: 0,
            cause,
        });
        e.samples += 1;
        e.samples
    }

    /// A sample out of the condition: the current episode, if any, ends.
    pub fn outside(&mut self) {
        if let Some(e) = self.current.take() {
            self.closed_total += 1;
            if self.closed.len() < EPISODES_KEPT {
                self.closed.push(e);
            }
        }
    }

    /// Samples in the condition so far.
    pub fn samples(&self) -> u64 {
        self.samples
    }

    /// Whether an episode is open.
    pub fn is_open(&self) -> bool {
        self.current.is_some()
    }

    /// The episodes, the open one included, and how many there were in all
    /// (only the first [`EPISODES_KEPT`] are listed).
    pub fn list(&self) -> (Vec<Episode<C>>, u64) {
        let mut list = self.closed.clone();
        let mut total = self.closed_total;
        if let Some(e) = self.current {
            total += 1;
            if list.len() < EPISODES_KEPT {
                list.push(e);
            }
        }
        (list, total)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn runs_are_counted_and_listed_with_their_cause() {
        let mut log = EpisodeLog::default();
        log.outside();
        assert_eq!(log.during(3, 'a'), 1);
        assert_eq!(log.during(4, 'b'), 2, "the cause is the first sample's");
        log.outside();
        log.during(9, 'c');
        assert!(log.is_open());
        let (list, total) = log.list();
        assert_eq!(total, 2);
        assert_eq!(
            list,
            vec![
                Episode {
                    start_sample: 3,
                    samples: 2,
                    cause: 'a'
                },
                Episode {
                    start_sample: 9,
                    samples: 1,
                    cause: 'c'
                }
            ]
        );
        assert_eq!(log.samples(), 3);
    }

    #[test]
    fn the_list_is_bounded_and_never_grows_its_reservation() {
        let mut log = EpisodeLog::default();
        let cap = log.closed.capacity();
        for k in 0..(2 * EPISODES_KEPT as u64) {
            log.during(2 * k, ());
            log.outside();
        }
        let (list, total) = log.list();
        assert_eq!(
            (list.len(), total),
            (EPISODES_KEPT, 2 * EPISODES_KEPT as u64)
        );
        assert_eq!(log.closed.capacity(), cap, "no allocation in the cycles");
    }
}
