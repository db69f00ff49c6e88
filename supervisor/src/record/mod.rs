//! The run's recording, `DIR/run.mcap`: every topic of the stack in one
//! MCAP file. [`format`] is the contract between the writer and every
//! reader (channels, encoding, decoding).

pub mod format;
pub mod sequence;
pub mod writer;

pub use writer::{RecordingSummary, RecordingWriter};

use hand_stack::config::Mode;

/// The camera rate up to which `--record-frames` was measured to keep every
/// frame, Hz, in real time and in lockstep. The recorder's frame
/// subscription holds 2 frames (each more costs a frame of shared memory
/// per subscriber) and the supervisor drains it every 2 ms (0.5 ms in
/// lockstep), and nothing waits for it: a late drain loses frames. Release
/// build, 2 vCPUs, 2–3 s runs. Real time: 250 Hz kept 753 of 753 frames,
/// 500 Hz 1503 of 1505, 1000 Hz (the ideal camera) 1098 of 2013.
/// Lockstep, which runs the frames about ten times faster than real time:
/// 30 Hz kept 90 of 90 twice, 60 Hz lost 15–16 of 180, 100 Hz 104–121 of
/// 300.
pub fn frames_kept_up_to_hz(mode: Mode) -> f64 {
    match mode {
        Mode::Realtime => 250.0,
        Mode::Lockstep => 30.0,
    }
}

/// What to tell the user before a run of `mode` that records the frames of
/// a camera at `frame_rate_hz`: `None` up to [`frames_kept_up_to_hz`],
/// else that frames will be lost, where that shows, and how to keep them
/// all.
pub fn frame_rate_warning(frame_rate_hz: f64, mode: Mode) -> Option<String> {
    let limit = frames_kept_up_to_hz(mode);
    (frame_rate_hz > limit).then(|| {
        let mb_per_s = frame_rate_hz * hand_bus::FRAME_PAYLOAD_BYTES as f64 / 1e6;
        let time = match mode {
            Mode::Realtime => "",
            Mode::Lockstep => " of simulated time (lockstep runs faster than real time)",
        };
        format!(
            "--record-frames with a camera at {frame_rate_hz} frames/s{time} ({mb_per_s:.0} MB of \
             pixels a second): the recording keeps what the supervisor drains in time (every \
             frame up to {limit} frames/s in {mode}) and counts the rest as lost in \
             summary.json's recording section; to keep them all, set [vision] frame_rate_hz = \
             {limit} or lower (or preset = \"camera30\") in --config",
            mode = mode.as_str(),
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_the_recorder_keeps_up_with_gets_no_warning() {
        assert_eq!(frame_rate_warning(30.0, Mode::Lockstep), None);
        assert_eq!(frame_rate_warning(250.0, Mode::Realtime), None);
    }

    #[test]
    fn the_ideal_camera_is_warned_of_with_its_rate_and_the_field_to_change() {
        let w = frame_rate_warning(1000.0, Mode::Realtime).expect("1000 frames/s loses frames");
        for needle in [
            "1000 frames/s",
            "307 MB of pixels a second",
            "lost",
            "frame_rate_hz = 250",
        ] {
            assert!(w.contains(needle), "{needle:?} not in {w:?}");
        }
    }

    #[test]
    fn lockstep_warns_of_a_rate_real_time_keeps_up_with() {
        let w = frame_rate_warning(100.0, Mode::Lockstep).expect("lockstep loses frames at 100");
        for needle in ["simulated time", "frame_rate_hz = 30", "in lockstep"] {
            assert!(w.contains(needle), "{needle:?} not in {w:?}");
        }
        assert_eq!(frame_rate_warning(100.0, Mode::Realtime), None);
    }
}
