//! The run's recording, `DIR/run.mcap`: every topic of the stack in one
//! MCAP file. [`format`] is the contract between the writer and every
//! reader (channels, encoding, decoding).

pub mod format;
pub mod sequence;
pub mod writer;

pub use writer::{RecordingSummary, RecordingWriter};

use hand_stack::child::LOCKSTEP_WINDOW;
use hand_stack::config::Mode;

/// The camera rate up to which `--record-frames` was measured to keep every
/// frame in real time, Hz; `None` in lockstep, which keeps every frame at
/// any rate ([`lockstep_window`]). In real time nothing waits for the
/// recorder: its frame subscription holds 2 frames (each more costs a
/// frame of shared memory per subscriber) and the supervisor drains it
/// every 2 ms, so a late drain loses frames. Release build, 2 vCPUs, 2–3 s
/// runs: 250 Hz kept 753 of 753 frames, 500 Hz 1503 of 1505, 1000 Hz (the
/// ideal camera) 1098 of 2013.
pub fn frames_kept_up_to_hz(mode: Mode) -> Option<f64> {
    match mode {
        Mode::Realtime => Some(250.0),
        Mode::Lockstep => None,
    }
}

/// What to tell the user before a run of `mode` that records the frames of
/// a camera at `frame_rate_hz`: `None` up to [`frames_kept_up_to_hz`],
/// else that frames will be lost, where that shows, and how to keep them
/// all.
pub fn frame_rate_warning(frame_rate_hz: f64, mode: Mode) -> Option<String> {
    let limit = frames_kept_up_to_hz(mode)?;
    (frame_rate_hz > limit).then(|| {
        let mb_per_s = frame_rate_hz * hand_bus::FRAME_PAYLOAD_BYTES as f64 / 1e6;
        format!(
            "--record-frames with a camera at {frame_rate_hz} frames/s ({mb_per_s:.0} MB of \
             pixels a second): the recording keeps what the supervisor drains in time (every \
             frame up to {limit} frames/s in {mode}) and counts the rest as lost in \
             summary.json's recording section; to keep them all, set [vision] frame_rate_hz = \
             {limit} or lower (or preset = \"camera30\") in --config, or run in lockstep, \
             which keeps every frame",
            mode = mode.as_str(),
        )
    })
}

/// The plant's lockstep window (`--lockstep-window`) for a run that
/// records the frames of a camera exposing one every `frame_period_ns`,
/// stepped every `control_period_ns`, into a subscription of
/// `buffer_frames`: the most samples the plant may run ahead of the
/// recording such that the frames published meanwhile fit the buffer.
/// Vision publishes at most one frame a step (frames due together share
/// it): frame n at the first step at or after its exposure, step
/// ⌈n · P⌉ for P = frame period / control period ≥ 1. Frames n to
/// n + b then span at least ⌊b · P⌋ + 1 steps, so any ⌊b · P⌋ consecutive
/// steps publish at most b frames (exactly the most when b · P is whole).
/// Capped at [`LOCKSTEP_WINDOW`], at least 1. The supervisor acknowledges
/// a row only once it has taken every frame published before it.
pub fn lockstep_window(frame_period_ns: u64, control_period_ns: u64, buffer_frames: u64) -> u64 {
    let frame_period = u128::from(frame_period_ns.max(control_period_ns));
    let window = u128::from(buffer_frames) * frame_period / u128::from(control_period_ns.max(1));
    (window.min(u128::from(LOCKSTEP_WINDOW)) as u64).max(1)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_camera_the_recorder_keeps_up_with_gets_no_warning() {
        assert_eq!(frame_rate_warning(250.0, Mode::Realtime), None);
        // Lockstep waits for the recorder: no rate loses frames.
        assert_eq!(frame_rate_warning(100_000.0, Mode::Lockstep), None);
    }

    #[test]
    fn the_ideal_camera_is_warned_of_with_its_rate_and_the_field_to_change() {
        let w = frame_rate_warning(1000.0, Mode::Realtime).expect("1000 frames/s loses frames");
        for needle in [
            "1000 frames/s",
            "307 MB of pixels a second",
            "lost",
            "frame_rate_hz = 250",
            "lockstep",
        ] {
            assert!(w.contains(needle), "{needle:?} not in {w:?}");
        }
    }

    /// Which of `steps` control steps of `control_period_ns` publish a
    /// frame, by the camera's own delay line: a step publishes one when a
    /// frame is due at it (vision renders the first of the frames due).
    fn publishing_steps(frame_period_ns: u64, control_period_ns: u64, steps: u64) -> Vec<bool> {
        let mut line = camera_model::DelayLine::new(camera_model::CameraConfig {
            frame_period_ns,
            ..Default::default()
        });
        (0..steps)
            .map(|k| {
                let t = k * control_period_ns;
                let due = line.next_capture_ns() <= t;
                line.step(t, 0.0);
                due
            })
            .collect()
    }

    /// The most frames any `w` consecutive steps publish.
    fn most_in_a_window(published: &[bool], w: u64) -> u64 {
        published
            .windows(w as usize)
            .map(|s| s.iter().filter(|&&p| p).count() as u64)
            .max()
            .unwrap()
    }

    #[test]
    fn the_window_lets_no_more_frames_through_than_the_buffer_holds() {
        let ms = 1_000_000;
        // The ideal camera (one a step) and faster ones: 2 steps.
        assert_eq!(lockstep_window(ms, ms, 2), 2);
        assert_eq!(lockstep_window(ms / 4, ms, 2), 2);
        // A frame every 2 steps: 4; 30 Hz and slower: the usual 48.
        assert_eq!(lockstep_window(2 * ms, ms, 2), 4);
        assert_eq!(lockstep_window(33_333_333, ms, 2), LOCKSTEP_WINDOW);
        assert_eq!(lockstep_window(100 * ms, ms, 2), LOCKSTEP_WINDOW);
        assert_eq!(lockstep_window(ms, ms, 1), 1);
        // Checked against the frames published in every window position.
        for (frame_period_ns, buffer) in [
            (ms, 2),
            (2 * ms, 2),
            (3 * ms, 4),
            (1_500_000, 2),
            (2_500_000, 3),
            (400_000, 2),
            (7_300_000, 3),
            (16_666_667, 2),
            (33_333_333, 2),
        ] {
            let w = lockstep_window(frame_period_ns, ms, buffer);
            let published = publishing_steps(frame_period_ns, ms, 600);
            let worst = most_in_a_window(&published, w);
            assert!(
                worst <= buffer,
                "{frame_period_ns} ns: {worst} frames in {w} steps"
            );
            // For a whole number of steps a frame the bound is exact.
            if w < LOCKSTEP_WINDOW && (buffer * frame_period_ns) % ms == 0 {
                let more = most_in_a_window(&published, w + 1);
                assert!(
                    more > buffer,
                    "{frame_period_ns} ns: {w} is not the largest"
                );
            }
        }
    }
}
