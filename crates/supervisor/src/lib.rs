//! Supervisor library: configuration, the in-process closed loop, reports.
