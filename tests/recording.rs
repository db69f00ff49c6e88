//! `run.mcap`: the recording of every topic of a run, read back with the
//! `mcap` crate, and a file cut by SIGKILL with Python's `mcap` streaming
//! reader too (in the Python readers' environment, `target/python-venv`).

use std::collections::BTreeMap;
use std::path::Path;
use std::time::{Duration, Instant};

use hand_bus::{PlantRecord, PlantState, VisionEstimate};
use hand_stack::config::StackConfig;
use stack_tests::*;
use supervisor::record::format::{self, CameraFrame, Stamped};

fn read(dir: &Path) -> Vec<u8> {
    let path = dir.join(format::FILE_NAME);
    std::fs::read(&path).unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()))
}

/// Every message of a recording, by topic, in file order, read with the
/// streaming reader up to its first error (the end of a cut file); and
/// whether it ended on one.
fn messages_by_topic(bytes: &[u8]) -> (BTreeMap<String, Vec<Vec<u8>>>, bool) {
    let mut by_topic: BTreeMap<String, Vec<Vec<u8>>> = BTreeMap::new();
    let mut cut = false;
    for m in mcap::MessageStream::new(bytes).expect("the file starts with mcap's magic") {
        match m {
            Ok(m) => {
                assert_eq!(m.channel.message_encoding, format::MESSAGE_ENCODING);
                let schema = m
                    .channel
                    .schema
                    .as_ref()
                    .expect("every channel has a schema");
                assert_eq!(schema.encoding, format::SCHEMA_ENCODING);
                by_topic
                    .entry(m.channel.topic.clone())
                    .or_default()
                    .push(m.data.into_owned());
            }
            Err(_) => {
                cut = true;
                break;
            }
        }
    }
    (by_topic, cut)
}

fn decode_all<T: serde::de::DeserializeOwned>(messages: &[Vec<u8>]) -> Vec<Stamped<T>> {
    messages
        .iter()
        .map(|d| format::decode(d).expect("every message decodes"))
        .collect()
}

fn plant_states(by_topic: &BTreeMap<String, Vec<Vec<u8>>>) -> Vec<PlantState> {
    decode_all::<PlantState>(&by_topic[format::PLANT_STATE.topic])
        .into_iter()
        .map(|s| s.sample)
        .collect()
}

/// The per-topic counts of summary.json's `recording` section.
fn reported_counts(summary: &serde_json::Value) -> BTreeMap<String, (u64, Option<u64>)> {
    summary["recording"]["topics"]
        .as_array()
        .expect("recording.topics")
        .iter()
        .map(|t| {
            (
                t["topic"].as_str().unwrap().to_owned(),
                (t["messages"].as_u64().unwrap(), t["lost"].as_u64()),
            )
        })
        .collect()
}

#[test]
fn a_realtime_run_records_every_topic_and_loses_nothing() {
    let _serial = serial();
    let dir = TempDir::new("rec-rt");
    let out = dir.join("run");
    let args = run_args(&out, "realtime", "3", None, &unique_instance("rec-rt"));
    let finished = run_supervisor(&strs(&args), &[]);
    assert_eq!(finished.code(), Some(0), "{}", finished.stderr);
    let s = summary(&out);
    let bytes = read(&out);

    // Indexed, with a summary: every channel declared, each with its count.
    let index = mcap::Summary::read(&bytes)
        .expect("the summary reads")
        .expect("the file has a summary section");
    assert!(!index.chunk_indexes.is_empty(), "no chunk index");
    let declared: Vec<&str> = index.channels.values().map(|c| c.topic.as_str()).collect();
    for topic in format::TOPICS {
        let expected = topic != format::PLANT_GROUND_TRUTH.topic;
        assert_eq!(declared.contains(&topic), expected, "{topic}: {declared:?}");
    }
    // The camera's frames only with --record-frames.
    assert!(!declared.contains(&format::VISION_FRAME.topic));

    // The file's messages are the report's, and none was lost.
    let (by_topic, cut) = messages_by_topic(&bytes);
    assert!(!cut, "a finished recording reads to its end");
    let reported = reported_counts(&s);
    assert_eq!(reported.len(), declared.len());
    for (topic, (messages, lost)) in &reported {
        let in_file = by_topic.get(topic).map_or(0, Vec::len) as u64;
        assert_eq!(in_file, *messages, "{topic}");
        assert!(lost.is_none_or(|l| l == 0), "{topic} lost {lost:?}");
    }
    assert_eq!(s["recording"]["lost"], 0);
    assert_eq!(s["run"]["rows_missing"], 0);

    // Every sample of the run is in the plant's records, once, in order,
    // and their states are the rows' (same bits, as the CSV writes them).
    let samples = s["run"]["samples_expected"].as_u64().unwrap();
    let records: Vec<PlantRecord> =
        decode_all::<PlantRecord>(&by_topic[format::PLANT_RECORD.topic])
            .into_iter()
            .map(|r| r.sample)
            .filter(|r| r.state.seq < samples)
            .collect();
    let seqs: Vec<u64> = records.iter().map(|r| r.state.seq).collect();
    assert_eq!(seqs, (0..samples).collect::<Vec<_>>());
    let rows = timeseries(&out);
    assert_eq!(rows.len() as u64, samples);
    let theta_o = column("theta_o_deg");
    for (r, row) in records.iter().zip(&rows) {
        assert_eq!(
            r.state.theta_o.to_degrees(),
            row[theta_o],
            "sample {}",
            r.state.seq
        );
    }
    // The states stream counts every state the plant published from 0.
    let states = plant_states(&by_topic);
    assert!(states.len() as u64 >= samples);
    assert!(states.iter().enumerate().all(|(i, s)| s.seq == i as u64));
}

#[test]
fn lockstep_records_only_when_asked_and_its_states_are_the_rows() {
    let _serial = serial();
    let dir = TempDir::new("rec-ls");
    let (plain, finished) = lockstep_into(&dir, "rec-ls", None, "2", &[]);
    assert_eq!(finished.code(), Some(0), "{}", finished.stderr);
    assert!(
        !plain.join(format::FILE_NAME).exists(),
        "lockstep recorded unasked"
    );
    assert!(summary(&plain).get("recording").is_none());

    let recorded_dir = TempDir::new("rec-ls2");
    let (out, finished) = lockstep_into(&recorded_dir, "rec-ls2", None, "2", &["--record"]);
    assert_eq!(finished.code(), Some(0), "{}", finished.stderr);
    let (by_topic, cut) = messages_by_topic(&read(&out));
    assert!(!cut);
    let rows = timeseries(&out);
    assert_eq!(rows.len(), 2000);
    let states = plant_states(&by_topic);
    let cols = [
        "theta_o_deg",
        "theta_11_deg",
        "theta_21_deg",
        "d_n1_mm",
        "d_t2_mm",
    ]
    .map(column);
    for (k, row) in rows.iter().enumerate() {
        let s = states
            .iter()
            .find(|s| s.seq == k as u64)
            .unwrap_or_else(|| panic!("no state {k}"));
        let from_state = [
            s.theta_o.to_degrees(),
            s.theta11.to_degrees(),
            s.theta21.to_degrees(),
            s.d_n[0] * 1e3,
            s.d_t[1] * 1e3,
        ];
        assert_eq!(cols.map(|c| row[c]), from_state, "sample {k}");
    }
    // The rows the recording holds are the run's own: same timeseries.
    assert_identical_timeseries(&plain, &out, 2000);
    let s = summary(&out);
    assert_eq!(s["recording"]["lost"], 0);
    assert_eq!(
        reported_counts(&s)[format::PLANT_STATE.topic].0,
        states.len() as u64
    );
}

#[test]
fn a_recording_cut_by_sigkill_reads_up_to_its_last_chunk() {
    let _serial = serial();
    let dir = TempDir::new("rec-kill");
    let out = dir.join("run");
    let args = run_args(&out, "realtime", "30", None, &unique_instance("rec-kill"));
    let mut sup = spawn_supervisor_piped(&strs(&args), &[]);
    sup.line_containing("run started");
    // Kill once the CSV holds four seconds of rows.
    let deadline = Instant::now() + PATIENCE;
    let csv = out.join("timeseries.csv");
    while std::fs::read_to_string(&csv).map_or(0, |t| t.lines().count()) < 4001 {
        assert!(Instant::now() < deadline, "the run wrote no rows");
        std::thread::sleep(Duration::from_millis(50));
    }
    // SAFETY: kill with the pid of our own unreaped child.
    unsafe { libc::kill(sup.pid(), libc::SIGKILL) };
    sup.wait();
    let rows = std::fs::read_to_string(&csv).unwrap().lines().count() as u64 - 1;

    let bytes = read(&out);
    // The record-level streaming reader gets whole records, then an error.
    let mut records = 0;
    let mut chunks = 0;
    for r in mcap::read::LinearReader::new(&bytes).expect("mcap's magic") {
        match r {
            Ok(mcap::records::Record::Chunk { .. }) => chunks += 1,
            Ok(_) => records += 1,
            Err(_) => break,
        }
    }
    assert!(
        chunks >= 1 && records >= 1,
        "{chunks} chunks, {records} records"
    );
    let (by_topic, _) = messages_by_topic(&bytes);
    let states = plant_states(&by_topic);
    assert!(states.iter().enumerate().all(|(i, s)| s.seq == i as u64));
    let kept = decode_all::<PlantRecord>(&by_topic[format::PLANT_RECORD.topic]).len() as u64;
    // At most the open chunk is lost: a second of samples (the flush
    // period) and what the CSV's last batch holds beyond it.
    assert!(
        kept + 2000 >= rows,
        "{kept} records in the cut file, {rows} rows in the CSV"
    );
    let python = python_venv("python-venv", "tests/python/requirements.txt");
    let count = python_message_count(&python, &out.join(format::FILE_NAME));
    let rust: usize = by_topic.values().map(Vec::len).sum();
    assert_eq!(count, rust, "Python's streaming reader read another count");
}

/// The messages Python's `mcap` streaming reader reads from `file` before
/// its end (or the error a cut file ends on).
fn python_message_count(python: &Path, file: &Path) -> usize {
    let script = r#"
import sys
from mcap.stream_reader import StreamReader
from mcap.records import Message
n = 0
try:
    with open(sys.argv[1], "rb") as f:
        for record in StreamReader(f, skip_magic=False).records:
            if isinstance(record, Message):
                n += 1
except Exception as e:
    print(f"stopped at: {e!r}", file=sys.stderr)
print(n)
"#;
    let out = std::process::Command::new(python)
        .args(["-c", script])
        .arg(file)
        .output()
        .expect("running Python");
    eprintln!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(out.status.success(), "the Python reader failed");
    String::from_utf8_lossy(&out.stdout)
        .trim()
        .parse()
        .expect("a count")
}

#[test]
fn a_killed_controllers_restart_is_recorded_and_its_successor_loses_nothing() {
    let _serial = serial();
    let dir = TempDir::new("rec-restart");
    let config = write_config(
        &dir,
        "stack.toml",
        "[[faults]]\nat_s = 1.0\nprocess = \"controller\"\nkind = \"kill\"\nduration_ms = 100\n",
    );
    let out = dir.join("run");
    let args = run_args(
        &out,
        "realtime",
        "3",
        Some(&config),
        &unique_instance("rec-rs"),
    );
    let finished = run_supervisor(&strs(&args), &[]);
    assert_eq!(finished.code(), Some(0), "{}", finished.stderr);
    let (by_topic, _) = messages_by_topic(&read(&out));
    let faults = decode_all::<format::FaultEvent>(&by_topic[format::SUPERVISOR_FAULT.topic]);
    let signals: Vec<(&str, &str)> = faults
        .iter()
        .map(|f| (f.sample.process.as_str(), f.sample.signal.as_str()))
        .collect();
    assert_eq!(signals, [("controller", "SIGKILL")]);
    let restarts = decode_all::<format::RestartEvent>(&by_topic[format::SUPERVISOR_RESTART.topic]);
    let steps: Vec<(&str, &str, u32)> = restarts
        .iter()
        .map(|r| {
            (
                r.sample.process.as_str(),
                r.sample.step.as_str(),
                r.sample.restart,
            )
        })
        .collect();
    assert_eq!(
        steps,
        [("controller", "died", 1), ("controller", "started", 1)]
    );
    assert!(restarts[0].sample.restarted_at_s.is_nan());
    let s = summary(&out);
    assert_eq!(
        restarts[1].sample.restarted_at_s,
        s["restarts"][0]["restarted_at_s"].as_f64().unwrap()
    );
    // The successor numbers its commands from 0 again: a second publisher,
    // and nothing lost on any topic.
    let counts: BTreeMap<String, serde_json::Value> = s["recording"]["topics"]
        .as_array()
        .unwrap()
        .iter()
        .map(|t| (t["topic"].as_str().unwrap().to_owned(), t.clone()))
        .collect();
    assert_eq!(counts[format::CONTROLLER_COMMAND.topic]["publishers"], 2);
    assert_eq!(s["recording"]["lost"], 0, "{:#}", s["recording"]);
}

/// A real-time run of `seconds` with `--record-frames` and the
/// configuration `text`, which must succeed: its configuration file, its
/// report directory and how it finished.
fn run_recording_frames(
    dir: &TempDir,
    name: &str,
    text: &str,
    seconds: &str,
) -> (std::path::PathBuf, std::path::PathBuf, Finished) {
    let config = write_config(dir, "stack.toml", text);
    let out = dir.join("run");
    let mut args = run_args(
        &out,
        "realtime",
        seconds,
        Some(&config),
        &unique_instance(name),
    );
    args.push("--record-frames".into());
    let finished = run_supervisor(&strs(&args), &[]);
    assert_eq!(finished.code(), Some(0), "{}", finished.stderr);
    (config, out, finished)
}

/// The image estimator at 30 frames a second: the frames are rendered.
const IMAGE_CONFIG: &str = "[vision]\nestimator = \"image\"\nframe_rate_hz = 30\n";

#[test]
fn record_frames_records_every_rendered_frame_and_its_pixels_show_the_object() {
    let _serial = serial();
    let dir = TempDir::new("rec-frames");
    let (config, out, finished) = run_recording_frames(&dir, "rec-frames", IMAGE_CONFIG, "2");
    assert!(
        !finished.stderr.contains("--record-frames with a camera"),
        "30 frames/s is no reason to warn: {}",
        finished.stderr
    );
    let s = summary(&out);
    let (by_topic, cut) = messages_by_topic(&read(&out));
    assert!(!cut);

    // Every frame vision rendered is in the file, but those the report
    // counts as lost.
    let frames = decode_all::<CameraFrame>(&by_topic[format::VISION_FRAME.topic]);
    let (messages, lost) = reported_counts(&s)[format::VISION_FRAME.topic];
    let rendered = s["estimator"]["frames_rendered"].as_u64().unwrap();
    assert!(rendered >= 30, "{rendered} frames rendered in 2 s at 30 Hz");
    assert_eq!(frames.len() as u64, messages);
    assert_eq!(messages, rendered - lost.expect("frames are counted"));
    for f in &frames {
        assert_eq!(f.sequence, f.sample.seq);
        assert_eq!(
            (f.sample.width, f.sample.height, f.sample.step),
            (640, 480, 640)
        );
        assert_eq!(f.sample.encoding, "mono8");
        let pixels = f.sample.pixels().expect("the data is base64");
        assert_eq!(pixels.len(), 640 * 480, "frame {}", f.sample.seq);
    }
    assert_frames_show_the_estimated_object(&config, &frames, &by_topic);
}

/// The estimator, run on a recorded frame's pixels, finds the θ_o that
/// vision estimated from that frame (and recorded on /vision/estimate):
/// the estimate of its number, or of a later frame that shared its image
/// (a number before the next recorded frame's).
fn assert_frames_show_the_estimated_object(
    config: &Path,
    frames: &[Stamped<CameraFrame>],
    by_topic: &BTreeMap<String, Vec<Vec<u8>>>,
) {
    let cfg = StackConfig::from_toml_str(&std::fs::read_to_string(config).unwrap(), config)
        .expect("the test's configuration loads");
    let estimator = camera_model::EstimatorConfig::for_image(&cfg.image_config());
    let estimates: BTreeMap<u64, f64> =
        decode_all::<VisionEstimate>(&by_topic[format::VISION_ESTIMATE.topic])
            .into_iter()
            .filter(|e| e.sample.valid == 1)
            .map(|e| (e.sample.frame_seq, e.sample.theta_o_measured))
            .collect();
    let mut compared = 0;
    for (i, f) in frames.iter().enumerate().take(10) {
        let next = frames.get(i + 1).map_or(u64::MAX, |n| n.sample.seq);
        let Some((_, &recorded)) = estimates.range(f.sample.seq..next).next() else {
            continue;
        };
        let pixels = f.sample.pixels().unwrap();
        let found = camera_model::estimate_orientation(&pixels, 640, 480, &estimator)
            .expect("the frame has the configured size")
            .unwrap_or_else(|| panic!("no object in frame {}", f.sample.seq));
        assert_eq!(
            found.theta_rad.to_bits(),
            recorded.to_bits(),
            "frame {}",
            f.sample.seq
        );
        compared += 1;
    }
    assert!(compared >= 5, "only {compared} frames had their estimate");
}

/// Lockstep waits for the recorder: the frames of a camera faster than
/// the loop (2.5 kHz against 1 kHz: two or three frames due in each step,
/// one image for them) are recorded whole, none lost, and the numbers of
/// the frames that shared an image are not counted as lost.
#[test]
fn lockstep_records_every_frame_of_a_camera_faster_than_the_loop() {
    let dir = TempDir::new("rec-frames-ls");
    let config = write_config(
        &dir,
        "fast.toml",
        "[vision]\nestimator = \"image\"\nframe_rate_hz = 2500\n",
    );
    let (out, finished) = lockstep_into(
        &dir,
        "rec-frames-ls",
        Some(&config),
        "0.2",
        &["--record-frames"],
    );
    assert_eq!(finished.code(), Some(0), "{}", finished.stderr);
    assert!(
        !finished.stderr.contains("--record-frames with a camera"),
        "lockstep loses no frame, so it does not warn: {}",
        finished.stderr
    );
    let s = summary(&out);
    let (by_topic, cut) = messages_by_topic(&read(&out));
    assert!(!cut);
    let frames = decode_all::<CameraFrame>(&by_topic[format::VISION_FRAME.topic]);
    // One image a step, each the first frame exposed in (t_k - 1 ms, t_k].
    assert_eq!(s["estimator"]["frames_rendered"], 200);
    assert_eq!(
        reported_counts(&s)[format::VISION_FRAME.topic],
        (200, Some(0))
    );
    let numbers: Vec<u64> = frames.iter().map(|f| f.sample.seq).collect();
    let first_of_each_step: Vec<u64> = (0..200u64)
        .map(|k| if k == 0 { 0 } else { (k - 1) * 10 / 4 + 1 })
        .collect();
    assert_eq!(numbers, first_of_each_step);
    // Before frame i, its number less i frames went without an image.
    for (i, f) in frames.iter().enumerate() {
        assert_eq!(f.sample.frames_without_image, f.sample.seq - i as u64);
    }
    assert_frames_show_the_estimated_object(&config, &frames, &by_topic);
}

#[test]
fn record_frames_of_the_ideal_camera_warns_that_frames_will_be_lost() {
    let _serial = serial();
    let dir = TempDir::new("rec-frames-1k");
    // The image estimator with the ideal camera's 1000 frames a second.
    let ideal = "[vision]\nestimator = \"image\"\n";
    let (_, out, finished) = run_recording_frames(&dir, "rec-frames-1k", ideal, "0.5");
    for needle in [
        "warning: --record-frames with a camera at 1000 frames/s",
        "frame_rate_hz = 250",
    ] {
        assert!(
            finished.stderr.contains(needle),
            "{needle:?} not in {}",
            finished.stderr
        );
    }
    // The frames it could not take are counted, not hidden.
    let s = summary(&out);
    let (messages, lost) = reported_counts(&s)[format::VISION_FRAME.topic];
    let rendered = s["estimator"]["frames_rendered"].as_u64().unwrap();
    assert!(
        messages > 0 && messages <= rendered,
        "{messages} of {rendered}"
    );
    assert!(lost.is_some(), "the lost frames are counted");
}

#[test]
fn record_frames_is_refused_when_no_frame_is_rendered() {
    let dir = TempDir::new("rec-frames-truth");
    let out = dir.join("run");
    let mut args = run_args(
        &out,
        "realtime",
        "1",
        None,
        &unique_instance("rec-frames-truth"),
    );
    args.push("--record-frames".into());
    let finished = run_supervisor(&strs(&args), &[]);
    assert_eq!(finished.code(), Some(2), "{}", finished.stderr);
    assert!(
        finished.stderr.contains("estimator = \"image\""),
        "{}",
        finished.stderr
    );
    assert!(!out.join(format::FILE_NAME).exists());
}
