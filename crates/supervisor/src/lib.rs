//! Supervisor library: configuration, the closed loop's parts, the
//! in-process simulation, reports, histograms and plots. The binaries of
//! the stack are thin layers over it.

pub mod bench;
pub mod camera;
pub mod config;
pub mod hardware;
pub mod histogram;
pub mod inject;
pub mod plot;
pub mod procs;
pub mod report;
pub mod run;
pub mod simulate;
pub mod stack;
pub mod sweep;
