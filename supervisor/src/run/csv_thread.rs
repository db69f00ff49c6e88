//! `timeseries.csv`, written by a thread of its own.
//!
//! A row is 18 floating-point numbers, each printed as its shortest
//! decimal: about 4 µs of formatting per row, more than the rest of the
//! supervisor's work on a sample. On the supervisor's loop that time held
//! up the taking of the children's samples and the acknowledgements that
//! open the plant's lockstep window: formatting in place made the 21 s
//! lockstep run 0.08 s slower than not writing the file at all.
//!
//! The loop now hands each turn's rows to this thread as one batch and
//! goes on. The thread asks for `SCHED_IDLE` (no privilege needed), so
//! that it takes a CPU only when the stack's processes leave one idle and
//! gives it back the moment one of them wakes; it gets the whole machine
//! once the run is over and the children are gone. The file is the one
//! [`TimeseriesWriter`] writes, byte for byte: rows in sample order, each
//! batch handed to the file whole, and after a failed write the file cut
//! back to its last whole row.
//!
//! A write failure (a full disk) is kept for the loop to see on its next
//! turn ([`CsvThread::failure`]); the run then stops as before, and the
//! rows still coming are dropped. [`CsvThread::finish`] waits for every
//! row handed over.

use std::fs::File;
use std::io;
use std::sync::mpsc::{self, Receiver, Sender};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;

use crate::report::{TimeseriesRow, TimeseriesWriter};

/// Rows for the file: (sample index, row), in sample order.
pub(super) type Batch = Vec<(u64, TimeseriesRow)>;

/// The writing thread and its two ends: see the module documentation.
pub(super) struct CsvThread {
    batches: Option<Sender<Batch>>,
    failure: Arc<OnceLock<String>>,
    thread: Option<JoinHandle<()>>,
}

impl CsvThread {
    /// Starts the thread that writes `writer`'s rows from now on.
    pub(super) fn start(writer: TimeseriesWriter<File>) -> io::Result<Self> {
        let (batches, received) = mpsc::channel();
        let failure = Arc::new(OnceLock::new());
        let kept = Arc::clone(&failure);
        let thread = std::thread::Builder::new()
            .name("timeseries.csv".into())
            .spawn(move || {
                // Refused, the thread runs as it is: that costs only speed.
                let _ = hand_bus::run_thread_on_idle_time();
                write_batches(writer, &received, &kept);
            })?;
        Ok(Self {
            batches: Some(batches),
            failure,
            thread: Some(thread),
        })
    }

    /// Hands `batch` to the thread; never waits. After a failure the rows
    /// are dropped.
    pub(super) fn send(&self, batch: Batch) {
        if batch.is_empty() || self.failure().is_some() {
            return;
        }
        if let Some(tx) = &self.batches {
            // The thread ends only when this end is dropped, or by a panic
            // (then the rows cannot be written anyway, and `finish` says so).
            let _ = tx.send(batch);
        }
    }

    /// What the first failed write said, once one has failed: the message
    /// for the user, with how many rows made it.
    pub(super) fn failure(&self) -> Option<&str> {
        self.failure.get().map(String::as_str)
    }

    /// Waits until every row handed over is in the file (or the first
    /// failure). `Err`: the message of the failure.
    pub(super) fn finish(mut self) -> Result<(), String> {
        self.batches = None;
        if let Some(t) = self.thread.take() {
            if t.join().is_err() {
                let why =
                    "the thread writing timeseries.csv panicked; the file may lack rows at its end";
                let _ = self.failure.set(why.into());
            }
        }
        match self.failure.get() {
            Some(why) => Err(why.clone()),
            None => Ok(()),
        }
    }
}

impl Drop for CsvThread {
    /// A supervisor leaving on an error still gets its rows to the file.
    fn drop(&mut self) {
        self.batches = None;
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

/// The thread's loop: every batch into `writer`, handed to the file once no
/// other batch is waiting, until the sending end is dropped.
fn write_batches(
    mut writer: TimeseriesWriter<File>,
    received: &Receiver<Batch>,
    failure: &OnceLock<String>,
) {
    while let Ok(first) = received.recv() {
        let mut result = write_batch(&mut writer, &first);
        while let (Ok(()), Ok(next)) = (&result, received.try_recv()) {
            result = write_batch(&mut writer, &next);
        }
        if let Err(e) = result.and_then(|()| writer.flush()) {
            let _ = failure.set(failure_message(&mut writer, &e));
            // Nothing more is written; the loop stops the run.
            while received.recv().is_ok() {}
            return;
        }
    }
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

    fn temp_path(name: &str) -> std::path::PathBuf {
        let dir = std::env::temp_dir().join(format!("csv-thread-{}-{name}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        dir.join("timeseries.csv")
    }

    /// The thread's file is the one the writer makes in place, byte for
    /// byte, however the rows are cut into batches.
    #[test]
    fn the_file_is_what_the_writer_writes_in_place() {
        let period_ns = 1_000_000;
        let direct = temp_path("direct");
        let mut w = TimeseriesWriter::create(&direct, period_ns).unwrap();
        for i in 0..5000 {
            w.write_row(i, &row(i)).unwrap();
        }
        w.finish().unwrap();

        let threaded = temp_path("threaded");
        let csv =
            CsvThread::start(TimeseriesWriter::create(&threaded, period_ns).unwrap()).unwrap();
        let mut next = 0;
        for size in [1, 7, 0, 300, 2, 4690] {
            csv.send((next..next + size).map(|i| (i, row(i))).collect());
            next += size;
        }
        assert_eq!(next, 5000);
        assert_eq!(csv.finish(), Ok(()));
        let (a, b) = (
            std::fs::read(&direct).unwrap(),
            std::fs::read(&threaded).unwrap(),
        );
        assert_eq!(a.len(), b.len());
        assert!(a == b, "the two files differ");
        assert_eq!(String::from_utf8(b).unwrap().lines().count(), 5001);
    }

    /// Dropped without `finish` (a supervisor leaving on an error), the
    /// rows handed over still reach the file.
    #[test]
    fn dropping_it_still_writes_every_row() {
        let path = temp_path("dropped");
        let csv = CsvThread::start(TimeseriesWriter::create(&path, 1_000_000).unwrap()).unwrap();
        csv.send((0..100).map(|i| (i, row(i))).collect());
        drop(csv);
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.lines().count(), 101);
        assert!(text.lines().last().unwrap().starts_with("0.099,"));
    }
}
