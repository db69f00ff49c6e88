//! The run's recording, `DIR/run.mcap`: every topic of the stack in one
//! MCAP file. [`format`] is the contract between the writer and every
//! reader (channels, encoding, decoding).

pub mod format;
pub mod sequence;
pub mod writer;

pub use writer::{RecordingSummary, RecordingWriter};
