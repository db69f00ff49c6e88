//! `timeseries.csv`, written by a thread of its own.
//!
//! A row is 18 floating-point numbers, each printed as its shortest
//! decimal: about 4 µs of formatting per row, more than the rest of the
//! supervisor's work on a sample. On the supervisor's loop that time held
//! up the taking of the children's samples and the acknowledgements that
//! open the plant's lockstep window: formatting in place made the 21 s
//! lockstep run 0.08 s slower than not writing the file at all.
//!
//! The loop hands each turn's rows to this thread as one batch and goes
//! on. In lockstep the thread asks for `SCHED_IDLE` (no privilege needed):
//! it takes a CPU only when the stack's processes leave one idle and gives
//! it back the moment one of them wakes. In real time it runs as the loop
//! does (the loop is not the bottleneck there, and the file keeps up with
//! the run). The file is the one [`TimeseriesWriter`] writes, byte for
//! byte: rows in sample order, each batch handed to the file whole, after
//! a failed write the file cut back to its last whole row.
//!
//! An idle thread can be starved by other work on the machine (two CPU
//! hogs leave it almost nothing), and it could not be given its priority
//! back without privilege. So the rows it has not taken never wait on it
//! for long: past [`MAX_PENDING_ROWS`] the loop takes the writer back and
//! writes in place from then on, as it did before, and
//! [`TimeseriesOutput::finish`] takes it back too, so the last rows are
//! written at the supervisor's own priority.
//!
//! A write failure (a full disk) is kept for the loop to see on its next
//! turn ([`TimeseriesOutput::failure`]); the run then stops as before, and
//! the rows still coming are dropped.

use std::fs::File;
use std::io;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;

use crate::report::{TimeseriesRow, TimeseriesWriter};

/// Rows for the file: (sample index, row), in sample order.
pub(super) type Batch = Vec<(u64, TimeseriesRow)>;

/// Rows handed to the thread and not yet written, past which the loop
/// takes the writer back: 10 s of real time, about 1.5 MB of rows.
pub(super) const MAX_PENDING_ROWS: u64 = 10_000;

/// What the thread hands back: the writer, and the batches it had not
/// taken.
type Handed = (TimeseriesWriter<File>, Receiver<Batch>);

/// The thread at work, and what the loop shares with it.
struct Worker {
    batches: Sender<Batch>,
    pending: Arc<AtomicU64>,
    stop: Arc<AtomicBool>,
    thread: JoinHandle<Handed>,
}

/// Where the rows go: to the thread, or (once taken back) to the writer
/// in place. See the module documentation.
pub(super) struct TimeseriesOutput {
    worker: Option<Worker>,
    in_place: Option<TimeseriesWriter<File>>,
    /// The first failure, the thread's or the loop's own.
    failure: Arc<OnceLock<String>>,
}

impl TimeseriesOutput {
    /// Starts the thread that writes `writer`'s rows from now on; `idle`:
    /// under `SCHED_IDLE` (lockstep).
    pub(super) fn start(writer: TimeseriesWriter<File>, idle: bool) -> io::Result<Self> {
        let (batches, received) = mpsc::channel();
        let failure = Arc::new(OnceLock::new());
        let pending = Arc::new(AtomicU64::new(0));
        let stop = Arc::new(AtomicBool::new(false));
        let shared = (
            Arc::clone(&failure),
            Arc::clone(&pending),
            Arc::clone(&stop),
        );
        let thread = std::thread::Builder::new()
            .name("timeseries.csv".into())
            .spawn(move || {
                if idle {
                    // Refused, the thread runs as it is: that costs only speed.
                    let _ = hand_bus::run_thread_on_idle_time();
                }
                let (failure, pending, stop) = shared;
                write_batches(writer, received, (&failure, &pending, &stop))
            })?;
        Ok(Self {
            worker: Some(Worker {
                batches,
                pending,
                stop,
                thread,
            }),
            in_place: None,
            failure,
        })
    }

    /// Hands `batch` to the thread, or writes it in place once the writer
    /// is back (the thread fell [`MAX_PENDING_ROWS`] behind). After a
    /// failure the rows are dropped.
    pub(super) fn send(&mut self, batch: Batch) {
        if batch.is_empty() || self.failure().is_some() {
            return;
        }
        if let Some(w) = &self.worker {
            if w.pending.load(Ordering::Relaxed) <= MAX_PENDING_ROWS {
                w.pending.fetch_add(batch.len() as u64, Ordering::Relaxed);
                // The thread hands its end back only when told to stop.
                let _ = w.batches.send(batch);
                return;
            }
            eprintln!(
                "supervisor: the thread writing timeseries.csv fell {MAX_PENDING_ROWS} rows behind \
                 (other work holds the CPUs); the rows are written in place from now on"
            );
            self.take_back();
        }
        self.write_in_place(&batch);
    }

    /// Whether the loop writes in place (it took the writer back).
    #[cfg(test)]
    fn in_place(&self) -> bool {
        self.in_place.is_some()
    }

    /// What the first failed write said, once one has failed: the message
    /// for the user, with how many rows made it.
    pub(super) fn failure(&self) -> Option<&str> {
        self.failure.get().map(String::as_str)
    }

    /// Writes every row handed over (the thread's last batch, the rest in
    /// place). `Err`: the message of the first failure.
    pub(super) fn finish(mut self) -> Result<(), String> {
        self.take_back();
        if let Some(w) = &mut self.in_place {
            if self.failure.get().is_none() {
                if let Err(e) = w.flush() {
                    let _ = self.failure.set(failure_message(w, &e));
                }
            }
        }
        match self.failure.get() {
            Some(why) => Err(why.clone()),
            None => Ok(()),
        }
    }

    /// Stops the thread after the batch it is writing, and writes what it
    /// had not taken in place. Does nothing once done.
    fn take_back(&mut self) {
        let Some(w) = self.worker.take() else {
            return;
        };
        w.stop.store(true, Ordering::Relaxed);
        drop(w.batches);
        let Ok((writer, left)) = w.thread.join() else {
            let why =
                "the thread writing timeseries.csv panicked; the file may lack rows at its end";
            let _ = self.failure.set(why.into());
            return;
        };
        self.in_place = Some(writer);
        for batch in left.try_iter() {
            self.write_in_place(&batch);
        }
    }

    fn write_in_place(&mut self, batch: &Batch) {
        if self.failure.get().is_some() {
            return;
        }
        if let Some(w) = &mut self.in_place {
            if let Err(e) = write_batch(w, batch).and_then(|()| w.flush()) {
                let _ = self.failure.set(failure_message(w, &e));
            }
        }
    }
}

impl Drop for TimeseriesOutput {
    /// A supervisor leaving on an error still gets its rows to the file.
    fn drop(&mut self) {
        self.take_back();
        if let Some(w) = &mut self.in_place {
            let _ = w.flush();
        }
    }
}

/// The thread's loop: every batch into `writer`, handed to the file once no
/// other batch is waiting, until told to stop (after the batch at hand) or
/// the sending end is dropped; then the writer and the batches not taken go
/// back. After a failure nothing more is written.
fn write_batches(
    mut writer: TimeseriesWriter<File>,
    received: Receiver<Batch>,
    (failure, pending, stop): (&OnceLock<String>, &AtomicU64, &AtomicBool),
) -> Handed {
    while !stop.load(Ordering::Relaxed) {
        let Ok(batch) = received.recv() else { break };
        let mut result = write_batch(&mut writer, &batch);
        pending.fetch_sub(batch.len() as u64, Ordering::Relaxed);
        while result.is_ok() && !stop.load(Ordering::Relaxed) {
            let Ok(next) = received.try_recv() else { break };
            result = write_batch(&mut writer, &next);
            pending.fetch_sub(next.len() as u64, Ordering::Relaxed);
        }
        if let Err(e) = result.and_then(|()| writer.flush()) {
            let _ = failure.set(failure_message(&mut writer, &e));
            break;
        }
    }
    (writer, received)
}

fn write_batch(writer: &mut TimeseriesWriter<File>, batch: &Batch) -> io::Result<()> {
    batch
        .iter()
        .try_for_each(|(k, row)| writer.write_row(*k, row))
}

/// Cuts the file back to its last whole row and says what was lost.
fn failure_message(writer: &mut TimeseriesWriter<File>, e: &io::Error) -> String {
    let cut = match writer.cut_to_whole_rows() {
        Ok(()) => String::new(),
        Err(c) => format!(" (and its last row may be cut: {c})"),
    };
    format!(
        "writing timeseries.csv failed after {} rows ({e}){cut}; the run was stopped \
         (the children in order, the plant last); free space on that file system, or give --out another, and run again",
        writer.rows_written()
    )
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(i: u64) -> TimeseriesRow {
        let x = i as f64;
        TimeseriesRow {
            theta_o: 0.001 * x,
            u_11: -0.5 + x * 1e-7,
            d_n1: 1.0 / (x + 3.0),
            vision_delay_ms: 40.0,
            ..Default::default()
        }
    }

    /// A fresh directory (removed when dropped) and its `timeseries.csv`.
    fn temp_path() -> (tempfile::TempDir, std::path::PathBuf) {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("timeseries.csv");
        (dir, path)
    }

    fn batch(rows: std::ops::Range<u64>) -> Batch {
        rows.map(|i| (i, row(i))).collect()
    }

    /// The file the writer makes in place, rows 0..n.
    fn direct(n: u64) -> Vec<u8> {
        let (_dir, path) = temp_path();
        let mut w = TimeseriesWriter::create(&path, 1_000_000).unwrap();
        for i in 0..n {
            w.write_row(i, &row(i)).unwrap();
        }
        w.finish().unwrap();
        std::fs::read(&path).unwrap()
    }

    /// The thread's file is the one the writer makes in place, byte for
    /// byte, however the rows are cut into batches, idle or not.
    #[test]
    fn the_file_is_what_the_writer_writes_in_place() {
        let expected = direct(5000);
        for idle in [true, false] {
            let (_dir, path) = temp_path();
            let writer = TimeseriesWriter::create(&path, 1_000_000).unwrap();
            let mut out = TimeseriesOutput::start(writer, idle).unwrap();
            let mut next = 0;
            for size in [1, 7, 0, 300, 2, 4690] {
                out.send(batch(next..next + size));
                next += size;
            }
            assert_eq!(next, 5000);
            assert_eq!(out.finish(), Ok(()));
            let got = std::fs::read(&path).unwrap();
            assert_eq!(got.len(), expected.len());
            assert!(got == expected, "the two files differ (idle {idle})");
        }
    }

    /// Past `MAX_PENDING_ROWS` not yet written, the loop takes the writer
    /// back and writes in place, the rows still in order.
    #[test]
    fn a_thread_left_behind_hands_the_writer_back() {
        let (_dir, path) = temp_path();
        let writer = TimeseriesWriter::create(&path, 1_000_000).unwrap();
        let mut out = TimeseriesOutput::start(writer, true).unwrap();
        out.send(batch(0..10));
        assert!(!out.in_place());
        // Held as a thread that gets no CPU would be: more than the limit
        // handed over and still pending.
        let w = out.worker.as_ref().unwrap();
        w.pending.fetch_add(MAX_PENDING_ROWS + 1, Ordering::Relaxed);
        out.send(batch(10..20));
        assert!(out.in_place(), "past the limit the loop writes in place");
        out.send(batch(20..12_000));
        assert_eq!(out.finish(), Ok(()));
        assert!(std::fs::read(&path).unwrap() == direct(12_000));
    }

    /// Dropped without `finish` (a supervisor leaving on an error), the
    /// rows handed over still reach the file.
    #[test]
    fn dropping_it_still_writes_every_row() {
        let (_dir, path) = temp_path();
        let writer = TimeseriesWriter::create(&path, 1_000_000).unwrap();
        let mut out = TimeseriesOutput::start(writer, true).unwrap();
        out.send(batch(0..100));
        drop(out);
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 101);
        assert!(text.lines().last().unwrap().starts_with("0.099,"));
    }
}
