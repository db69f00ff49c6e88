//! The writer of `run.mcap`: every sample the supervisor receives, as it
//! receives it, into zstd-compressed chunks that reach the file at least
//! once a second, so that a supervisor killed mid-run leaves a file that
//! mcap's streaming reader reads up to its last whole chunk.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use hand_bus::{CycleTelemetry, ProcessKind, VisionFrame};
use serde::Serialize;

use super::format::{self, CameraFrameRef, Channel, Recordable};
use super::sequence::{SequenceCounter, TopicLoss};

/// The largest chunk, uncompressed: a chunk is closed when it passes this.
pub const CHUNK_BYTES: u64 = 1 << 20;
/// The longest a message waits in memory before its chunk reaches the
/// file: what a SIGKILL of the supervisor can cost.
pub const FLUSH_PERIOD_NS: u64 = 1_000_000_000;
/// The zstd level: fast (the supervisor shares the cores with the loop).
const ZSTD_LEVEL: u32 = 1;

struct TopicEntry {
    channel_id: u16,
    counter: SequenceCounter,
}

/// An open recording.
pub struct RecordingWriter {
    mcap: mcap::Writer<BufWriter<File>>,
    topics: BTreeMap<&'static str, TopicEntry>,
    last_flush_ns: u64,
    scratch: Vec<u8>,
    failure: Option<String>,
    /// Paused (the bench's slices without recording): messages are counted
    /// but neither encoded nor written.
    paused: bool,
    paused_messages: u64,
}

/// What a recording holds, for the report.
#[derive(Debug, Clone, PartialEq, Serialize)]
pub struct RecordingSummary {
    /// The file, relative to the run directory.
    pub file: &'static str,
    /// Messages and lost samples per topic, in topic order.
    pub topics: Vec<TopicLoss>,
    /// Messages written, every topic.
    pub messages: u64,
    /// Samples lost, every topic (sequence numbers that never arrived).
    pub lost: u64,
    /// Why the file stops early, if it does (the run went on).
    pub write_failure: Option<String>,
    /// Messages counted in `messages` but not in the file because the
    /// recording was paused then (not lost: see `paused_seconds`).
    #[serde(skip_serializing_if = "is_zero")]
    pub paused_messages: u64,
    /// The run's seconds (by the supervisor's clock) in which the
    /// recording was paused for a while; empty when it never was.
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub paused_seconds: Vec<u64>,
}

fn is_zero(n: &u64) -> bool {
    *n == 0
}

impl RecordingWriter {
    /// Creates `path` anew and declares its channels (the ground truth's
    /// only when `ground_truth`, the camera frames' only when `frames`).
    pub fn create(
        path: &Path,
        ground_truth: bool,
        frames: bool,
        now_ns: u64,
    ) -> std::io::Result<Self> {
        let file = BufWriter::new(crate::files::create_new(path)?);
        let options = mcap::WriteOptions::new()
            .compression(Some(mcap::Compression::Zstd))
            .compression_level(ZSTD_LEVEL)
            .chunk_size(Some(CHUNK_BYTES))
            .profile(format::PROFILE)
            .library(concat!("hand-stack supervisor ", env!("CARGO_PKG_VERSION")));
        let failed = |e: mcap::McapError| {
            std::io::Error::other(format!("cannot write {}: {e}", path.display()))
        };
        let mcap = options.create(file).map_err(failed)?;
        let mut w = Self {
            mcap,
            topics: BTreeMap::new(),
            last_flush_ns: now_ns,
            scratch: Vec::with_capacity(4096),
            failure: None,
            paused: false,
            paused_messages: 0,
        };
        w.declare_all(ground_truth).map_err(failed)?;
        if frames {
            w.declare(&format::VISION_FRAME).map_err(failed)?;
        }
        Ok(w)
    }

    fn declare_all(&mut self, ground_truth: bool) -> mcap::McapResult<()> {
        self.declare(&format::PLANT_STATE)?;
        if ground_truth {
            self.declare(&format::PLANT_GROUND_TRUTH)?;
        }
        self.declare(&format::PLANT_RECORD)?;
        self.declare(&format::VISION_ESTIMATE)?;
        self.declare(&format::CONTROLLER_COMMAND)?;
        for p in [
            ProcessKind::Plant,
            ProcessKind::Vision,
            ProcessKind::Controller,
        ] {
            if let Some(c) = format::telemetry_channel(p) {
                self.declare(&c)?;
            }
        }
        self.declare(&format::SUPERVISOR_CONTROL)?;
        self.declare(&format::VISION_CONTROL_REPLY)?;
        self.declare(&format::SUPERVISOR_FAULT)?;
        self.declare(&format::SUPERVISOR_RESTART)
    }

    fn declare<T: Recordable>(&mut self, channel: &Channel<T>) -> mcap::McapResult<()> {
        let schema = serde_json::to_vec(&channel.schema()).expect("a schema serialises");
        let schema_id =
            self.mcap
                .add_schema(channel.schema_name, format::SCHEMA_ENCODING, &schema)?;
        let channel_id = self.mcap.add_channel(
            schema_id,
            channel.topic,
            format::MESSAGE_ENCODING,
            &BTreeMap::new(),
        )?;
        let counter = match channel.topic {
            // Requests come from any number of `supervisor inject`s, each
            // numbering its own; replies answer them: no gaps to count.
            t if t == format::SUPERVISOR_CONTROL.topic => SequenceCounter::uncounted(),
            t if t == format::VISION_CONTROL_REPLY.topic => SequenceCounter::uncounted(),
            _ => SequenceCounter::new(),
        };
        self.topics.insert(
            channel.topic,
            TopicEntry {
                channel_id,
                counter,
            },
        );
        Ok(())
    }

    /// Records `sample` on `channel`, received at `received_ns` (its
    /// publish time where it carries none).
    pub fn write<T: Recordable>(&mut self, channel: &Channel<T>, sample: &T, received_ns: u64) {
        let sequence = sample.sequence();
        if let Some(t) = self.topics.get_mut(channel.topic) {
            t.counter.take(sequence, 0);
        }
        self.put(
            channel.topic,
            sample,
            sequence,
            sample.publish_time_ns().unwrap_or(received_ns),
        );
    }

    /// Records a telemetry record of `process`: a cycle the process
    /// skipped (its deadline had passed) is not a lost record.
    pub fn write_telemetry(&mut self, process: ProcessKind, r: &CycleTelemetry) {
        let Some(channel) = format::telemetry_channel(process) else {
            return;
        };
        if let Some(t) = self.topics.get_mut(channel.topic) {
            t.counter.take(r.cycle, r.skipped_cycles);
        }
        self.put(channel.topic, r, r.cycle, r.work_end_ns);
    }

    fn put<T: Serialize>(&mut self, topic: &'static str, sample: &T, sequence: u64, time_ns: u64) {
        if self.failure.is_some() {
            return;
        }
        if self.paused {
            self.paused_messages += 1;
            return;
        }
        let Some(channel_id) = self.topics.get(topic).map(|t| t.channel_id) else {
            return;
        };
        self.scratch.clear();
        format::encode_into(&mut self.scratch, time_ns, sequence, sample);
        let header = mcap::records::MessageHeader {
            channel_id,
            sequence: sequence as u32,
            log_time: time_ns,
            publish_time: time_ns,
        };
        if let Err(e) = self.mcap.write_to_known_channel(&header, &self.scratch) {
            self.fail(e);
        }
    }

    /// Records a camera frame where it lies (in shared memory), received
    /// at `received_ns`: its pixels are read once, into the message's
    /// base64. Nothing when the recording has no frame channel.
    pub fn write_frame(&mut self, frame: &VisionFrame, received_ns: u64) {
        let topic = format::VISION_FRAME.topic;
        let Some(t) = self.topics.get_mut(topic) else {
            return;
        };
        // The numbers of frames that shared an earlier frame's image were
        // never published: skipped, not lost.
        t.counter.take(frame.seq, frame.frames_without_image);
        self.put(topic, &CameraFrameRef::of(frame), frame.seq, received_ns);
    }

    /// `process` died and will be restarted: its topics' next numbers are
    /// its successor's.
    pub fn publisher_replaced(&mut self, process: ProcessKind) {
        let prefix = format!("/{}/", process.as_str());
        for (topic, t) in &mut self.topics {
            if topic.starts_with(&prefix) {
                t.counter.publisher_replaced();
            }
        }
    }

    /// Pauses (`true`) or resumes the writing; the counting goes on.
    pub fn set_paused(&mut self, paused: bool) {
        self.paused = paused;
    }

    /// Puts the open chunk into the file if the last one went there
    /// [`FLUSH_PERIOD_NS`] ago or more.
    pub fn flush_if_due(&mut self, now_ns: u64) {
        if self.failure.is_none() && now_ns >= self.last_flush_ns + FLUSH_PERIOD_NS {
            self.last_flush_ns = now_ns;
            if let Err(e) = self.mcap.flush() {
                self.fail(e);
            }
        }
    }

    fn fail(&mut self, e: mcap::McapError) {
        eprintln!("supervisor: writing run.mcap failed ({e}); the run goes on without it");
        self.failure = Some(format!(
            "writing run.mcap failed ({e}); the file holds what came before; free space or give --out another"
        ));
    }

    /// Writes the summary and closes the file.
    pub fn finish(mut self) -> RecordingSummary {
        if self.failure.is_none() {
            if let Err(e) = self.mcap.finish() {
                self.fail(e);
            }
        }
        let topics: Vec<TopicLoss> = self
            .topics
            .iter()
            .map(|(topic, t)| t.counter.loss(topic))
            .collect();
        RecordingSummary {
            file: format::FILE_NAME,
            messages: topics.iter().map(|t| t.messages).sum(),
            lost: topics
                .iter()
                .fold(0u64, |a, t| a.saturating_add(t.lost.unwrap_or(0))),
            topics,
            write_failure: self.failure,
            paused_messages: self.paused_messages,
            paused_seconds: Vec::new(),
        }
    }
}
