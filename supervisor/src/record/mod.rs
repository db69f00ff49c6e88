//! The run's recording, `DIR/run.mcap`: every topic of the stack in one
//! MCAP file. [`format`] is the contract between the writer and every
//! reader (channels, encoding, decoding).

pub mod format;
pub mod sequence;
pub mod writer;

pub use writer::{RecordingSummary, RecordingWriter};

/// The camera rate up to which `--record-frames` was measured to keep every
/// frame, Hz. The recorder's frame subscription holds 2 frames (each more
/// costs a frame of shared memory per subscriber) and the supervisor drains
/// it every 2 ms, so above 500 frames/s any late drain loses frames. Real
/// time, release build, 2 vCPUs: 250 Hz kept 753 of 753 frames, 500 Hz lost
/// 2 of 1503, 1000 Hz (the ideal camera) lost 915 of 2013.
pub const FRAMES_KEPT_UP_TO_HZ: f64 = 250.0;

/// What to tell the user before a run that records the frames of a camera
/// at `frame_rate_hz`: `None` up to [`FRAMES_KEPT_UP_TO_HZ`], else that
/// frames will be lost, where that shows, and how to keep them all.
pub fn frame_rate_warning(frame_rate_hz: f64) -> Option<String> {
    (frame_rate_hz > FRAMES_KEPT_UP_TO_HZ).then(|| {
        let mb_per_s = frame_rate_hz * hand_bus::FRAME_PAYLOAD_BYTES as f64 / 1e6;
        format!(
            "--record-frames with a camera at {frame_rate_hz} frames/s ({mb_per_s:.0} MB/s of \
             pixels): the recording keeps what the supervisor drains in time (every frame up to \
             {FRAMES_KEPT_UP_TO_HZ} frames/s) and counts the rest as lost in summary.json's \
             recording section; to keep them all, set [vision] frame_rate_hz = \
             {FRAMES_KEPT_UP_TO_HZ} or lower (or preset = \"camera30\") in --config"
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_the_recorder_keeps_up_with_gets_no_warning() {
        assert_eq!(frame_rate_warning(30.0), None);
        assert_eq!(frame_rate_warning(FRAMES_KEPT_UP_TO_HZ), None);
    }

    #[test]
    fn the_ideal_camera_is_warned_of_with_its_rate_and_the_field_to_change() {
        let w = frame_rate_warning(1000.0).expect("1000 frames/s loses frames");
        for needle in ["1000 frames/s", "307 MB/s", "lost", "frame_rate_hz = 250"] {
            assert!(w.contains(needle), "{needle:?} not in {w:?}");
        }
    }
}
