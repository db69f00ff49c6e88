//! The live progress line on a terminal's stderr.

use std::io::{IsTerminal, Write};
use std::time::{Duration, Instant};

use super::children::{CONTROLLER, PLANT, VISION};
use crate::report::TimeseriesRow;

/// How often the line is redrawn.
const REFRESH: Duration = Duration::from_millis(200);

/// One line, redrawn in place; nothing when stderr is not a terminal.
pub(super) struct Progress {
    enabled: bool,
    last: Instant,
}

impl Progress {
    pub(super) fn new() -> Self {
        Self {
            enabled: std::io::stderr().is_terminal(),
            last: Instant::now(),
        }
    }

    /// Shows the time so far of `total_s`, the orientation in the last row
    /// and the children's deadline misses (by child index).
    pub(super) fn show(
        &mut self,
        elapsed_s: f64,
        total_s: f64,
        row: Option<&TimeseriesRow>,
        misses: [u64; 3],
    ) {
        if !self.enabled || self.last.elapsed() < REFRESH {
            return;
        }
        self.last = Instant::now();
        let (o, d) = row.map_or((f64::NAN, f64::NAN), |r| {
            (r.theta_o.to_degrees(), r.theta_o_desired.to_degrees())
        });
        eprint!(
            "\r\x1b[K{elapsed_s:6.2}/{total_s:.2} s  θo {o:+7.3}° (θo^d {d:+6.2}°)  deadline misses: plant {} vision {} controller {}",
            misses[PLANT], misses[VISION], misses[CONTROLLER]
        );
        let _ = std::io::stderr().flush();
    }

    /// Removes the line.
    pub(super) fn clear(&mut self) {
        if self.enabled {
            eprint!("\r\x1b[K");
        }
    }
}
