//! The format of `run.mcap`, shared by its writer (`supervisor run`) and
//! its readers (`supervisor replay`, the tests): the channels, and how a
//! message is encoded and decoded.
//!
//! One MCAP channel per topic of the stack, named after its iceoryx2
//! service without the instance (`<instance>/plant/state` is
//! `/plant/state`), plus the supervisor's own events. Every message is a
//! JSON object (message encoding `json`, schema encoding `jsonschema`):
//! `publish_time_ns` and `sequence`, then the sample's fields under their
//! Rust names, flattened (`/plant/state.theta_o`, `/plant/state.d_n[0]`
//! in Foxglove's Plot panel). `f64` fields that are NaN or infinite are
//! strings (see [`hand_bus::json_f64`]), so that every value reads back
//! bit for bit. The MCAP log time and publish time of a message are its
//! `publish_time_ns` (see [`Stamped`]); the MCAP sequence is `sequence`
//! modulo 2³².

use std::marker::PhantomData;

use base64::display::Base64Display;
use base64::engine::general_purpose::STANDARD as BASE64;
use base64::Engine as _;
use hand_bus::{
    ControlReply, ControlRequest, CycleTelemetry, PlantRecord, PlantState, ProcessKind,
    TorqueCommand, VisionEstimate, VisionFrame,
};
use serde::de::DeserializeOwned;
use serde::{Deserialize, Serialize, Serializer};
use serde_json::{json, Map, Value};

/// The file a run writes into its directory.
pub const FILE_NAME: &str = "run.mcap";
/// The message encoding of every channel.
pub const MESSAGE_ENCODING: &str = "json";
/// The schema encoding of every channel.
pub const SCHEMA_ENCODING: &str = "jsonschema";
/// The MCAP profile (none of the well-known ones applies).
pub const PROFILE: &str = "";

/// A recorded sample: when it was published, its number on its topic, and
/// the sample itself (flattened into the same JSON object).
///
/// `publish_time_ns` is the sample's own time stamp of its publication
/// (`CLOCK_MONOTONIC` ns in real time, simulated ns in lockstep), as
/// [`Recordable::publish_time_ns`] says per type; where a sample carries
/// none (control requests and replies), the time the supervisor received
/// it. `sequence` is the sample's own number on its topic
/// ([`Recordable::sequence`]): the recorder counts the gaps in it as lost
/// samples.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Stamped<T> {
    /// When it was published, ns.
    pub publish_time_ns: u64,
    /// Its number on its topic.
    pub sequence: u64,
    /// The sample.
    #[serde(flatten)]
    pub sample: T,
}

/// A type that has a channel in the recording.
pub trait Recordable: Serialize + DeserializeOwned {
    /// The time of its publication, ns, from its own fields; `None` when it
    /// carries none (the recorder then uses the time it received it).
    fn publish_time_ns(&self) -> Option<u64>;
    /// Its number on its topic.
    fn sequence(&self) -> u64;
    /// A value whose JSON shows every field's kind (integers as integers,
    /// floats as floats): [`json_schema`] is derived from it.
    fn example() -> Self;
    /// What the schema derived from [`Recordable::example`] cannot say
    /// (a string that is base64, a bounded integer); nothing by default.
    fn refine_schema(_schema: &mut Value) {}
}

/// A channel of the recording, bound to the type of its messages.
pub struct Channel<T> {
    /// The MCAP topic, e.g. `/plant/state`.
    pub topic: &'static str,
    /// The schema's name, e.g. `hand_bus.PlantState`.
    pub schema_name: &'static str,
    _messages: PhantomData<fn() -> T>,
}

impl<T> Clone for Channel<T> {
    fn clone(&self) -> Self {
        *self
    }
}
impl<T> Copy for Channel<T> {}

impl<T> core::fmt::Debug for Channel<T> {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        f.debug_struct("Channel")
            .field("topic", &self.topic)
            .field("schema_name", &self.schema_name)
            .finish()
    }
}

impl<T: Recordable> Channel<T> {
    const fn new(topic: &'static str, schema_name: &'static str) -> Self {
        Self {
            topic,
            schema_name,
            _messages: PhantomData,
        }
    }

    /// The JSON Schema of its messages, as written into the recording.
    pub fn schema(&self) -> Value {
        let mut schema = json_schema(self.schema_name, &T::example());
        T::refine_schema(&mut schema);
        schema
    }

    /// Decodes `message` if it is on this channel: `None` for a message of
    /// another channel, an error for one of this channel that does not
    /// decode.
    pub fn decode(&self, message: &mcap::Message<'_>) -> Option<Result<Stamped<T>, DecodeError>> {
        (message.channel.topic == self.topic).then(|| decode(&message.data))
    }
}

/// The plant's state, 1 kHz (real time) or once per step (lockstep).
pub const PLANT_STATE: Channel<PlantState> = Channel::new("/plant/state", "hand_bus.PlantState");
/// The plant's ground truth (a hardware backend only; see
/// `hand_bus::ServiceNames::plant_ground_truth`).
pub const PLANT_GROUND_TRUTH: Channel<PlantState> =
    Channel::new("/plant/ground_truth", "hand_bus.PlantState");
/// The plant's record of every sample: state k and what it applied.
pub const PLANT_RECORD: Channel<PlantRecord> =
    Channel::new("/plant/record", "hand_bus.PlantRecord");
/// Vision's estimates.
pub const VISION_ESTIMATE: Channel<VisionEstimate> =
    Channel::new("/vision/estimate", "hand_bus.VisionEstimate");
/// The controller's commands.
pub const CONTROLLER_COMMAND: Channel<TorqueCommand> =
    Channel::new("/controller/command", "hand_bus.TorqueCommand");
/// The plant's per-cycle telemetry.
pub const PLANT_TELEMETRY: Channel<CycleTelemetry> =
    Channel::new("/plant/telemetry", "hand_bus.CycleTelemetry");
/// Vision's per-cycle telemetry.
pub const VISION_TELEMETRY: Channel<CycleTelemetry> =
    Channel::new("/vision/telemetry", "hand_bus.CycleTelemetry");
/// The controller's per-cycle telemetry.
pub const CONTROLLER_TELEMETRY: Channel<CycleTelemetry> =
    Channel::new("/controller/telemetry", "hand_bus.CycleTelemetry");
/// Control requests (`supervisor inject`).
pub const SUPERVISOR_CONTROL: Channel<ControlRequest> =
    Channel::new("/supervisor/control", "hand_bus.ControlRequest");
/// Vision's replies to control requests.
pub const VISION_CONTROL_REPLY: Channel<ControlReply> =
    Channel::new("/vision/control_reply", "hand_bus.ControlReply");
/// The supervisor's fault actions (the `[[faults]]` schedule in real time).
pub const SUPERVISOR_FAULT: Channel<FaultEvent> =
    Channel::new("/supervisor/fault", "hand_stack.FaultEvent");
/// The supervisor's restarts of a child: its death, its new start.
pub const SUPERVISOR_RESTART: Channel<RestartEvent> =
    Channel::new("/supervisor/restart", "hand_stack.RestartEvent");

/// The camera's frames (`supervisor run --record-frames`, estimator
/// `image`), as Foxglove's `foxglove.RawImage`, which its Image panel shows.
pub const VISION_FRAME: Channel<CameraFrame> = Channel::new("/vision/frame", "foxglove.RawImage");

/// The telemetry channel of `process` (plant, vision or controller).
pub fn telemetry_channel(process: ProcessKind) -> Option<Channel<CycleTelemetry>> {
    match process {
        ProcessKind::Plant => Some(PLANT_TELEMETRY),
        ProcessKind::Vision => Some(VISION_TELEMETRY),
        ProcessKind::Controller => Some(CONTROLLER_TELEMETRY),
        ProcessKind::Supervisor => None,
    }
}

/// Every topic a recording holds, in the order the writer declares them.
/// `/plant/ground_truth` only with a hardware backend; not listed:
/// [`VISION_FRAME`], only with `--record-frames`.
pub const TOPICS: [&str; 12] = [
    PLANT_STATE.topic,
    PLANT_GROUND_TRUTH.topic,
    PLANT_RECORD.topic,
    VISION_ESTIMATE.topic,
    CONTROLLER_COMMAND.topic,
    PLANT_TELEMETRY.topic,
    VISION_TELEMETRY.topic,
    CONTROLLER_TELEMETRY.topic,
    SUPERVISOR_CONTROL.topic,
    VISION_CONTROL_REPLY.topic,
    SUPERVISOR_FAULT.topic,
    SUPERVISOR_RESTART.topic,
];

/// A fault action the supervisor took on a child (real time: it executes
/// the schedule with signals; in lockstep each process applies its own).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct FaultEvent {
    /// Number of the action in the run, from 0.
    pub seq: u64,
    /// When it was sent (monotonic ns).
    pub sent_ns: u64,
    /// When, s since the run's start.
    #[serde(with = "hand_bus::json_f64")]
    pub at_s: f64,
    /// `plant`, `vision` or `controller`.
    pub process: String,
    /// `SIGSTOP` (a stall begins), `SIGCONT` (it ends) or `SIGKILL`.
    pub signal: String,
}

/// A step of a child's restart: `died` (it exited during the run and will
/// be started again) or `started` (its successor was started).
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct RestartEvent {
    /// Number of the event in the run, from 0.
    pub seq: u64,
    /// When the supervisor saw it (monotonic ns).
    pub seen_ns: u64,
    /// `vision` or `controller`.
    pub process: String,
    /// `died` or `started`.
    pub step: String,
    /// Which restart of that process (1 for the first).
    pub restart: u32,
    /// How the previous one ended (`killed by signal (SIGKILL)`, …).
    pub how: String,
    /// When it died, s since the run's start (wall clock).
    #[serde(with = "hand_bus::json_f64")]
    pub died_at_s: f64,
    /// When it died by the plant's clock, s (the time of the newest plant
    /// state then).
    #[serde(with = "hand_bus::json_f64")]
    pub died_at_run_s: f64,
    /// When its successor was started, s (NaN in a `died` event).
    #[serde(with = "hand_bus::json_f64")]
    pub restarted_at_s: f64,
}

/// A time as Foxglove's schemas have it (`foxglove.Time`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct FoxgloveTime {
    /// Whole seconds.
    pub sec: u64,
    /// Nanoseconds, 0 to 999 999 999.
    pub nsec: u32,
}

impl FoxgloveTime {
    /// `ns` nanoseconds.
    pub fn from_ns(ns: u64) -> Self {
        Self {
            sec: ns / 1_000_000_000,
            nsec: (ns % 1_000_000_000) as u32,
        }
    }
}

/// The `frame_id` of every camera frame: the camera's optical frame.
pub const CAMERA_FRAME_ID: &str = "camera";
/// The pixel encoding of every camera frame.
pub const CAMERA_ENCODING: &str = "mono8";

/// A camera frame as recorded: the fields of `foxglove.RawImage` (JSON:
/// `data` is the pixels in base64), then the frame's own number and
/// exposure time. Read back with [`CameraFrame::pixels`]; written from the
/// frame in shared memory by [`CameraFrameRef`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct CameraFrame {
    /// The exposure time.
    pub timestamp: FoxgloveTime,
    /// [`CAMERA_FRAME_ID`].
    pub frame_id: String,
    /// Columns.
    pub width: u32,
    /// Rows.
    pub height: u32,
    /// [`CAMERA_ENCODING`].
    pub encoding: String,
    /// Bytes per row (mono8: the width).
    pub step: u32,
    /// The pixels, row-major, row 0 at the top, in base64 (standard
    /// alphabet, padded).
    pub data: String,
    /// The camera's frame number (the estimate's `frame_seq`).
    pub seq: u64,
    /// The exposure time stamp, ns (the `timestamp` in one number).
    pub capture_time_ns: u64,
    /// Frames captured before this one without an image of their own
    /// (`hand_bus::VisionFrame::frames_without_image`): frame numbers
    /// missing from the channel that were never published. 0 in a
    /// recording made before the field existed.
    #[serde(default)]
    pub frames_without_image: u64,
}

impl CameraFrame {
    /// The pixels, decoded from `data`.
    pub fn pixels(&self) -> Result<Vec<u8>, base64::DecodeError> {
        BASE64.decode(&self.data)
    }
}

/// A [`VisionFrame`] in shared memory, serialised as a [`CameraFrame`]: its
/// pixels go straight from the sample into the message's base64, with no
/// copy in between.
#[derive(Serialize)]
pub struct CameraFrameRef<'a> {
    timestamp: FoxgloveTime,
    frame_id: &'static str,
    width: u32,
    height: u32,
    encoding: &'static str,
    step: u32,
    #[serde(serialize_with = "base64_of")]
    data: &'a [u8],
    seq: u64,
    capture_time_ns: u64,
    frames_without_image: u64,
}

impl<'a> CameraFrameRef<'a> {
    /// The message of `frame`.
    pub fn of(frame: &'a VisionFrame) -> Self {
        Self {
            timestamp: FoxgloveTime::from_ns(frame.capture_time_ns),
            frame_id: CAMERA_FRAME_ID,
            width: frame.width,
            height: frame.height,
            encoding: CAMERA_ENCODING,
            step: frame.width,
            data: frame.image(),
            seq: frame.seq,
            capture_time_ns: frame.capture_time_ns,
            frames_without_image: frame.frames_without_image,
        }
    }
}

/// Streams `bytes` as base64 into the serialiser's output (serde_json
/// writes a `collect_str` without an intermediate string).
fn base64_of<S: Serializer>(bytes: &&[u8], s: S) -> Result<S::Ok, S::Error> {
    s.collect_str(&Base64Display::new(bytes, &BASE64))
}

/// Why a message did not decode.
#[derive(Debug, thiserror::Error)]
#[error("a run.mcap message does not decode ({0}); was the file written by another version of the stack?")]
pub struct DecodeError(#[from] serde_json::Error);

/// The JSON of a message: `sample` stamped with its time and number.
pub fn encode<T: Serialize>(publish_time_ns: u64, sequence: u64, sample: &T) -> Vec<u8> {
    // Serialising plain structs of numbers and strings cannot fail.
    let mut out = Vec::new();
    encode_into(&mut out, publish_time_ns, sequence, sample);
    out
}

/// [`encode`] into `out` (appended), for a writer that reuses its buffer.
pub fn encode_into<T: Serialize>(
    out: &mut Vec<u8>,
    publish_time_ns: u64,
    sequence: u64,
    sample: &T,
) {
    let stamped = Stamped {
        publish_time_ns,
        sequence,
        sample,
    };
    serde_json::to_writer(out, &stamped).expect("a sample serialises to JSON");
}

/// A message's data decoded: every field bit for bit as it was written.
pub fn decode<T: DeserializeOwned>(data: &[u8]) -> Result<Stamped<T>, DecodeError> {
    Ok(serde_json::from_slice(data)?)
}

/// The JSON Schema (draft 2020-12) of `Stamped<T>` messages, from an
/// `example` value: integers (`u64`, `u32`) as `integer`, floats as
/// `number`, fixed arrays with their length, strings as `string`. Floats
/// are declared `number`, which is what Foxglove needs to offer them in
/// its Plot panel; their non-finite values are strings (see the
/// description).
pub fn json_schema<T: Serialize>(title: &str, example: &T) -> Value {
    let mut schema = schema_of(
        &serde_json::to_value(Stamped {
            publish_time_ns: 0,
            sequence: 0,
            sample: example,
        })
        .expect("a sample serialises to JSON"),
    );
    schema["$schema"] = json!("https://json-schema.org/draft/2020-12/schema");
    schema["title"] = json!(title);
    schema["description"] = json!(
        "A sample of the hand stack, stamped with its publish time (ns) and its sequence \
         number. Angles rad, lengths m, torques N·m, times ns. Float fields that are NaN or \
         infinite are strings: \"NaN\", \"inf\", \"-inf\" or \"NaN:0x<bits>\"."
    );
    schema
}

fn schema_of(value: &Value) -> Value {
    match value {
        Value::Object(fields) => {
            let properties: Map<String, Value> = fields
                .iter()
                .map(|(k, v)| (k.clone(), schema_of(v)))
                .collect();
            let required: Vec<&String> = fields.keys().collect();
            json!({"type": "object", "properties": properties, "required": required})
        }
        Value::Array(items) => json!({
            "type": "array",
            "items": items.first().map_or(json!({}), schema_of),
            "minItems": items.len(),
            "maxItems": items.len(),
        }),
        Value::Number(n) if n.is_f64() => json!({"type": "number"}),
        Value::Number(n) if n.is_u64() => json!({"type": "integer", "minimum": 0}),
        Value::Number(_) => json!({"type": "integer"}),
        Value::String(_) => json!({"type": "string"}),
        Value::Bool(_) => json!({"type": "boolean"}),
        Value::Null => json!({}),
    }
}

/// [`Recordable`] for a sample type whose [`example`](Recordable::example)
/// is its `Default`: `recordable!(Type, |sample| publish time, sequence)`.
macro_rules! recordable {
    ($t:ty, |$s:ident| $time:expr, $seq:expr) => {
        impl Recordable for $t {
            fn publish_time_ns(&self) -> Option<u64> {
                // Unused where the type carries no publication time.
                #[allow(unused_variables)]
                let $s = self;
                $time
            }
            fn sequence(&self) -> u64 {
                let $s = self;
                $seq
            }
            fn example() -> Self {
                Self::default()
            }
        }
    };
}

recordable!(PlantState, |s| Some(s.t_sample_ns), s.seq);
// The time of the sample it records (it is published after the step).
recordable!(PlantRecord, |r| Some(r.state.t_sample_ns), r.state.seq);
recordable!(VisionEstimate, |e| Some(e.delivery_time_ns), e.seq);
recordable!(TorqueCommand, |c| Some(c.t_computed_ns), c.seq);
recordable!(ControlRequest, |r| None, r.seq);
// Its number is the request it answers.
recordable!(ControlReply, |r| None, r.answers_seq);
recordable!(FaultEvent, |f| Some(f.sent_ns), f.seq);
recordable!(RestartEvent, |r| Some(r.seen_ns), r.seq);

impl Recordable for CycleTelemetry {
    /// The end of the cycle's work, after which it is published.
    fn publish_time_ns(&self) -> Option<u64> {
        Some(self.work_end_ns)
    }
    fn sequence(&self) -> u64 {
        self.cycle
    }
    fn example() -> Self {
        Self::new(ProcessKind::Plant, 0)
    }
}

impl Recordable for CameraFrame {
    /// A frame carries only its exposure time: it is published when it is
    /// rendered, which the recorder knows by when it received it.
    fn publish_time_ns(&self) -> Option<u64> {
        None
    }
    fn sequence(&self) -> u64 {
        self.seq
    }
    fn example() -> Self {
        Self::default()
    }
    /// As Foxglove's own `foxglove.RawImage` JSON Schema says.
    fn refine_schema(schema: &mut Value) {
        let p = &mut schema["properties"];
        p["data"]["contentEncoding"] = json!("base64");
        p["timestamp"]["title"] = json!("time");
        p["timestamp"]["properties"]["nsec"]["maximum"] = json!(999_999_999);
        schema["description"] = json!(
            "A camera frame of the hand stack as foxglove.RawImage (mono8, data in base64), \
             stamped with the time the supervisor received it (ns) and its frame number, \
             with its own frame number `seq`, exposure time `capture_time_ns`, and \
             `frames_without_image`, the frames captured so far without an image of their \
             own (their numbers are skipped, not lost)."
        );
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn command() -> TorqueCommand {
        TorqueCommand {
            seq: 7,
            answers_state_seq: 9,
            u11: -0.012_345_678_901_234_5,
            u22: 1e-300,
            estimate_theta_o: f64::NAN,
            vision_delay_ms: f64::INFINITY,
            integral: f64::from_bits(0xfff8_0000_0000_0000),
            ..Default::default()
        }
    }

    #[test]
    fn a_message_decodes_to_the_same_bits() {
        let c = command();
        let data = encode(123, 7, &c);
        let back: Stamped<TorqueCommand> = decode(&data).unwrap();
        assert_eq!((back.publish_time_ns, back.sequence), (123, 7));
        let bits = |c: &TorqueCommand| {
            [
                c.u11,
                c.u22,
                c.estimate_theta_o,
                c.vision_delay_ms,
                c.integral,
            ]
            .map(f64::to_bits)
        };
        assert_eq!(bits(&back.sample), bits(&c));
        assert_eq!(back.sample.seq, 7);
        let record = PlantRecord {
            command: c,
            torques: [1.0, f64::NAN, -0.0, 3.5, 1e9],
            ..Default::default()
        };
        let back: Stamped<PlantRecord> = decode(&encode(1, 2, &record)).unwrap();
        assert_eq!(
            back.sample.torques.map(f64::to_bits),
            record.torques.map(f64::to_bits)
        );
        assert_eq!(back.sample.command.u11.to_bits(), c.u11.to_bits());
    }

    #[test]
    fn fields_are_flat_beside_the_stamp() {
        let s = PlantState {
            theta_o: 0.25,
            d_n: [1e-3, 2e-3],
            ..Default::default()
        };
        let v: Value = serde_json::from_slice(&encode(5, 6, &s)).unwrap();
        assert_eq!(v["publish_time_ns"], json!(5));
        assert_eq!(v["sequence"], json!(6));
        assert_eq!(v["theta_o"], json!(0.25));
        assert_eq!(v["d_n"][1], json!(2e-3));
    }

    #[test]
    fn the_schema_names_every_field_with_its_kind() {
        let schema = PLANT_STATE.schema();
        let p = &schema["properties"];
        assert_eq!(p["publish_time_ns"]["type"], "integer");
        assert_eq!(p["seq"]["type"], "integer");
        assert_eq!(p["flags"]["type"], "integer");
        assert_eq!(p["theta_o"]["type"], "number");
        assert_eq!(p["d_n"]["type"], "array");
        assert_eq!(p["d_n"]["items"]["type"], "number");
        assert_eq!(p["d_n"]["maxItems"], 2);
        let example = serde_json::to_value(Stamped {
            publish_time_ns: 0,
            sequence: 0,
            sample: PlantState::default(),
        })
        .unwrap();
        assert_eq!(
            p.as_object().unwrap().len(),
            example.as_object().unwrap().len()
        );
        let record = PLANT_RECORD.schema();
        assert_eq!(
            record["properties"]["command"]["properties"]["estimate_theta_o"]["type"],
            "number"
        );
        assert_eq!(record["title"], "hand_bus.PlantRecord");
    }

    #[test]
    fn a_channel_decodes_only_its_own_messages() {
        let channel = std::sync::Arc::new(mcap::Channel {
            id: 1,
            topic: CONTROLLER_COMMAND.topic.into(),
            schema: None,
            message_encoding: MESSAGE_ENCODING.into(),
            metadata: Default::default(),
        });
        let message = mcap::Message {
            channel,
            sequence: 7,
            log_time: 123,
            publish_time: 123,
            data: encode(123, 7, &command()).into(),
        };
        assert!(PLANT_STATE.decode(&message).is_none());
        let back = CONTROLLER_COMMAND.decode(&message).unwrap().unwrap();
        assert_eq!(back.sample.answers_state_seq, 9);
        let wrong = mcap::Message {
            data: b"{\"publish_time_ns\":1}".to_vec().into(),
            ..message
        };
        let err = CONTROLLER_COMMAND.decode(&wrong).unwrap().unwrap_err();
        assert!(err.to_string().contains("another version"), "{err}");
    }

    #[test]
    fn a_frame_is_recorded_as_a_raw_image_whose_pixels_decode() {
        let mut frame = Box::new(VisionFrame {
            seq: 41,
            capture_time_ns: 3_000_000_007,
            frames_without_image: 6,
            width: 5,
            height: 3,
            payload: [0; hand_bus::FRAME_PAYLOAD_BYTES],
        });
        for (i, p) in frame.payload[..15].iter_mut().enumerate() {
            *p = (i * 17) as u8;
        }
        frame.payload[15] = 0xff; // beyond the image: not recorded
        let data = encode(9, 41, &CameraFrameRef::of(&frame));
        let back: Stamped<CameraFrame> = decode(&data).unwrap();
        let f = &back.sample;
        assert_eq!(
            (
                back.sequence,
                f.seq,
                f.capture_time_ns,
                f.frames_without_image
            ),
            (41, 41, 3_000_000_007, 6)
        );
        assert_eq!(f.timestamp, FoxgloveTime { sec: 3, nsec: 7 });
        assert_eq!((f.width, f.height, f.step), (5, 3, 5));
        assert_eq!(
            (f.encoding.as_str(), f.frame_id.as_str()),
            ("mono8", "camera")
        );
        assert_eq!(f.pixels().unwrap(), frame.payload[..15].to_vec());
        let schema = VISION_FRAME.schema();
        assert_eq!(schema["title"], "foxglove.RawImage");
        let p = &schema["properties"];
        assert_eq!(p["data"]["type"], "string");
        assert_eq!(p["data"]["contentEncoding"], "base64");
        assert_eq!(p["timestamp"]["properties"]["nsec"]["type"], "integer");
        assert_eq!(p["step"]["type"], "integer");
    }

    #[test]
    fn topics_are_distinct_and_telemetry_has_one_per_child() {
        let mut t = TOPICS.to_vec();
        t.sort_unstable();
        t.dedup();
        assert_eq!(t.len(), TOPICS.len());
        assert_eq!(
            telemetry_channel(ProcessKind::Vision).unwrap().topic,
            "/vision/telemetry"
        );
        assert!(telemetry_channel(ProcessKind::Supervisor).is_none());
    }
}
