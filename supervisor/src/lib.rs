//! The operator's command line of the hand stack, as a library: `run`
//! (start, watch, stop the processes and record them), `simulate` (the
//! same closed loop in one process), `sweep`, `bench`, `inject`, and the
//! reports, histograms and plots they write. `main.rs` only parses the
//! command line and calls these.

pub mod bench;
pub mod campaign;
pub mod doctor;
pub mod fault_driver;
pub mod files;
pub mod hardware;
pub mod headroom;
pub mod histogram;
pub mod inject;
pub mod interval;
pub mod interval_plot;
pub mod plot;
pub mod process;
pub mod record;
pub mod replay;
pub mod report;
pub mod restart;
pub mod run;
pub mod simulate;
pub mod sweep;
pub mod top;
