//! What the round trips carry, and how each end checks it.
//!
//! Every message has a header (sequence number, head sentinel, kind) at its
//! start and a tail sentinel at its very end, both derived from the
//! sequence number: a lost, repeated, reordered or torn message fails the
//! case loudly. The body is checked word by word only on *check* messages
//! (every [`CHECK_EVERY`]th), which are exchanged outside the timed region:
//! reading all 300 KB of a frame inside the timed region would measure
//! memory bandwidth, not the transport. The producer still writes every
//! byte of every message before the timer starts (see [`touch_body`]).
//!
//! Two payloads:
//! - the stack's state sample, [`hand_bus::PlantState`] (248 bytes), with
//!   `seq` and `flags` (its first and last fields) as sentinels;
//! - a 640×480 mono8 camera frame, [`BenchFrame`] (307,200 bytes), whose
//!   pixels are handled as 64-bit words so that writing and checking it is
//!   quick and the sentinels fill the first and last pixels.
//!
//! The Unix-socket and iceoryx2 frame paths share the word layout
//! (`[seq, head, kind, body…, tail]`) through the raw-pointer functions
//! below, so both write and check exactly the same bytes.

use core::fmt;
use core::mem::MaybeUninit;

use hand_bus::PlantState;
use iceoryx2::prelude::ZeroCopySend;

/// Bytes of a 640×480 mono8 frame.
pub const FRAME_BYTES: usize = 640 * 480;
/// The frame as 64-bit words.
pub const FRAME_WORDS: usize = FRAME_BYTES / 8;
/// Words of the header: sequence number, head sentinel, kind.
pub const HEADER_WORDS: usize = 3;
/// Words of the frame between the header and the tail sentinel.
pub const FRAME_BODY_WORDS: usize = FRAME_WORDS - HEADER_WORDS - 1;
/// Bytes of the state sample.
pub const STATE_BYTES: usize = core::mem::size_of::<PlantState>();
/// Every this many messages, one extra, untimed message whose whole
/// payload both ends check.
pub const CHECK_EVERY: u64 = 100;

/// Message kinds (bits of the header's kind word).
pub mod kind {
    /// A timed message (or a warm-up one).
    pub const NORMAL: u64 = 0;
    /// Untimed: both ends write and check the whole payload.
    pub const CHECK: u64 = 1;
    /// The first recorded message: the peer starts its CPU clock here.
    pub const MARK: u64 = 2;
    /// The last message: the peer replies, reports and exits.
    pub const STOP: u64 = 4;
    /// Every bit a kind may have.
    pub const ALL: u64 = CHECK | MARK | STOP;
}

const HEAD_MAGIC: u64 = 0x4845_4144_5345_4E54; // "HEADSENT"
const TAIL_MAGIC: u64 = 0x5441_494C_5345_4E54; // "TAILSENT"
const BODY_K1: u64 = 0x9E37_79B9_7F4A_7C15;
const BODY_K2: u64 = 0xD1B5_4A32_D192_ED03;

/// The head sentinel of message `seq`.
pub const fn head_sentinel(seq: u64) -> u64 {
    seq ^ HEAD_MAGIC
}

/// The tail sentinel of message `seq`.
pub const fn tail_sentinel(seq: u64) -> u64 {
    seq.rotate_left(32) ^ TAIL_MAGIC
}

/// Body word `j` of message `seq`: differs between messages and between
/// words, so a stale or shifted buffer is caught.
#[inline]
pub const fn body_word(seq: u64, j: usize) -> u64 {
    seq.wrapping_mul(BODY_K1) ^ (j as u64).wrapping_mul(BODY_K2)
}

/// A 640×480 mono8 camera frame as iceoryx2 carries it: 307,200 bytes,
/// `#[repr(C)]`, no padding, its first and last pixels holding the header
/// and the tail sentinel.
///
/// The body is `MaybeUninit`: an echoing peer stamps only the header and
/// tail of a loaned sample and leaves the body as the chunk had it (it is
/// written and read only on check messages), so a loan is never "assumed
/// initialised" while part of it is not.
#[derive(Clone, Copy, ZeroCopySend)]
#[type_name("supervisor::bench::BenchFrame@v1")]
#[repr(C)]
pub struct BenchFrame {
    /// Sequence number.
    pub seq: u64,
    /// [`head_sentinel`] of `seq`.
    pub head: u64,
    /// [`kind`] bits.
    pub kind: u64,
    /// The rest of the pixels.
    pub body: [MaybeUninit<u64>; FRAME_BODY_WORDS],
    /// [`tail_sentinel`] of `seq`.
    pub tail: u64,
}

const _: () = assert!(core::mem::size_of::<BenchFrame>() == FRAME_BYTES);
const _: () = assert!(core::mem::align_of::<BenchFrame>() == 8);

impl fmt::Debug for BenchFrame {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        // 300 KB of pixels are no use in a debug print.
        f.debug_struct("BenchFrame")
            .field("seq", &self.seq)
            .field("kind", &self.kind)
            .finish_non_exhaustive()
    }
}

/// Writes the header and the tail sentinel of message `seq`.
///
/// # Safety
///
/// `ptr` must be valid for writes of `words ≥ 4` aligned `u64`s.
#[inline]
pub unsafe fn stamp(ptr: *mut u64, words: usize, seq: u64, kind: u64) {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        debug_assert!(words > HEADER_WORDS);
        ptr.write(seq);
        ptr.add(1).write(head_sentinel(seq));
        ptr.add(2).write(kind);
        ptr.add(words - 1).write(tail_sentinel(seq));
    }
}

/// Writes the kind word only (the echo learns the kind on receipt).
///
/// # Safety
///
/// As [`stamp`].
#[inline]
pub unsafe fn set_kind(ptr: *mut u64, kind: u64) {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        ptr.add(2).write(kind);
    }
}

/// Writes the whole body of message `seq`.
///
/// # Safety
///
/// As [`stamp`].
pub unsafe fn fill_body(ptr: *mut u64, words: usize, seq: u64) {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        for j in HEADER_WORDS..words - 1 {
            ptr.add(j).write(body_word(seq, j));
        }
    }
}

/// Writes every byte of the body of a timed message: a `memset` to a
/// value of `seq`, so the producer pays for (and caches) the whole payload
/// as a camera driver would, at memory speed even in a debug build. Only
/// check messages carry the word pattern of [`fill_body`], which is what
/// [`check_body`] verifies.
///
/// # Safety
///
/// As [`stamp`].
pub unsafe fn touch_body(ptr: *mut u64, words: usize, seq: u64) {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        core::ptr::write_bytes(ptr.add(HEADER_WORDS), seq as u8, words - HEADER_WORDS - 1);
    }
}

/// The sequence number and kind of a message, after checking its
/// sentinels against that sequence number.
///
/// # Safety
///
/// `ptr` must be valid for reads of `words ≥ 4` aligned, initialised
/// `u64`s at least in the header and the last word.
#[inline]
pub unsafe fn read_header(ptr: *const u64, words: usize) -> Result<(u64, u64), String> {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        let seq = ptr.read();
        let head = ptr.add(1).read();
        let kind = ptr.add(2).read();
        let tail = ptr.add(words - 1).read();
        if head != head_sentinel(seq) || tail != tail_sentinel(seq) || kind & !kind::ALL != 0 {
            return Err(format!(
                "message {seq} is corrupt: head sentinel {head:#x} (expected {:#x}), tail sentinel {tail:#x} \
                 (expected {:#x}), kind {kind:#x}",
                head_sentinel(seq),
                tail_sentinel(seq)
            ));
        }
        Ok((seq, kind))
    }
}

/// Checks that the header is that of message `seq` of kind `kind`.
///
/// # Safety
///
/// As [`read_header`].
#[inline]
pub unsafe fn check_header(
    ptr: *const u64,
    words: usize,
    seq: u64,
    kind: u64,
) -> Result<(), String> {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        let (got_seq, got_kind) = read_header(ptr, words)?;
        expect_seq_kind(got_seq, got_kind, seq, kind)
    }
}

/// An error unless (`got_seq`, `got_kind`) is (`seq`, `kind`).
pub fn expect_seq_kind(got_seq: u64, got_kind: u64, seq: u64, kind: u64) -> Result<(), String> {
    if got_seq != seq {
        let what = if got_seq < seq {
            "an old message (repeated or reordered)"
        } else {
            "a later one (messages were lost)"
        };
        return Err(format!(
            "expected message {seq}, received message {got_seq}: {what}"
        ));
    }
    if got_kind != kind {
        return Err(format!(
            "message {seq} came back with kind {got_kind:#x} instead of {kind:#x}"
        ));
    }
    Ok(())
}

/// Checks every body word of message `seq`.
///
/// # Safety
///
/// `ptr` must be valid for reads of `words` aligned, initialised `u64`s.
pub unsafe fn check_body(ptr: *const u64, words: usize, seq: u64) -> Result<(), String> {
    // SAFETY: the caller upholds this function's `# Safety` contract,
    // which is what every pointer access below needs.
    unsafe {
        for j in HEADER_WORDS..words - 1 {
            let got = ptr.add(j).read();
            if got != body_word(seq, j) {
                return Err(format!(
                    "message {seq} is corrupt: payload word {j} (byte {}) is {got:#x}, expected {:#x}",
                    8 * j,
                    body_word(seq, j)
                ));
            }
        }
        Ok(())
    }
}

/// A word buffer of `bytes` (a multiple of 8, at least 32) for the socket
/// paths, zeroed so that it is initialised from the start.
pub fn word_buffer(bytes: usize) -> Vec<u64> {
    assert!(
        bytes.is_multiple_of(8) && bytes >= 32,
        "payload of {bytes} bytes"
    );
    vec![0u64; bytes / 8]
}

/// The state sample of message `seq`: every field written, from `seq`.
pub fn make_state(seq: u64, kind: u64) -> PlantState {
    // Finite values only, so that the comparison below is exact.
    let f = |j: u64| ((seq.wrapping_mul(31).wrapping_add(j)) % 1_000_003) as f64 * 0.5;
    PlantState {
        seq,
        t_sample_ns: head_sentinel(seq),
        sim_time_ns: seq.wrapping_mul(1_000_000),
        applied_command_seq: seq.wrapping_sub(1),
        watchdog_trips: kind,
        refused_commands: seq ^ 0x55,
        clamped_commands: seq ^ 0xAA,
        held_theta11_desired: f(21),
        held_theta21_desired: f(22),
        held_integral: f(23),
        x_o: f(1),
        y_o: f(2),
        theta_o: f(3),
        dx_o: f(4),
        dy_o: f(5),
        dtheta_o: f(6),
        theta11: f(7),
        theta12: f(8),
        theta13: f(9),
        theta21: f(10),
        theta22: f(11),
        dtheta11: f(12),
        dtheta12: f(13),
        dtheta13: f(14),
        dtheta21: f(15),
        dtheta22: f(16),
        d_n: [f(17), f(18)],
        d_t: [f(19), f(20)],
        flags: tail_sentinel(seq) as u32,
        reserved: 0,
    }
}

/// The sequence number and kind of a state sample, after checking its
/// sentinels (the first and last fields).
pub fn read_state_header(s: &PlantState) -> Result<(u64, u64), String> {
    let seq = s.seq;
    if s.t_sample_ns != head_sentinel(seq)
        || s.flags != tail_sentinel(seq) as u32
        || s.watchdog_trips & !kind::ALL != 0
    {
        return Err(format!(
            "state message {seq} is corrupt: head sentinel {:#x} (expected {:#x}), tail sentinel {:#x} \
             (expected {:#x}), kind {:#x}",
            s.t_sample_ns,
            head_sentinel(seq),
            s.flags,
            tail_sentinel(seq) as u32,
            s.watchdog_trips
        ));
    }
    Ok((seq, s.watchdog_trips))
}

/// Checks a state sample: header always, every field when `full`.
pub fn check_state(s: &PlantState, seq: u64, kind: u64, full: bool) -> Result<(), String> {
    let (got_seq, got_kind) = read_state_header(s)?;
    expect_seq_kind(got_seq, got_kind, seq, kind)?;
    if full && *s != make_state(seq, kind) {
        return Err(format!(
            "state message {seq} is corrupt: its fields differ from what was sent"
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn words_round_trip_and_corruption_is_caught() {
        let mut buf = word_buffer(FRAME_BYTES);
        let p = buf.as_mut_ptr();
        // SAFETY: `p` points to `buf`, `buf.len()` aligned u64s.
        unsafe {
            stamp(p, buf.len(), 7, kind::CHECK);
            fill_body(p, buf.len(), 7);
            assert_eq!(read_header(p, buf.len()).unwrap(), (7, kind::CHECK));
            check_header(p, buf.len(), 7, kind::CHECK).unwrap();
            check_body(p, buf.len(), 7).unwrap();
            assert!(check_header(p, buf.len(), 8, kind::CHECK)
                .unwrap_err()
                .contains("expected message 8"));
            assert!(check_body(p, buf.len(), 8).is_err());
        }
        buf[1000] ^= 1;
        // SAFETY: as above, read only.
        let e = unsafe { check_body(buf.as_ptr(), buf.len(), 7) }.unwrap_err();
        assert!(e.contains("word 1000"), "{e}");
        let last = buf.len() - 1;
        buf[last] ^= 1;
        // SAFETY: as above, read only.
        assert!(unsafe { read_header(buf.as_ptr(), buf.len()) }.is_err());
    }

    #[test]
    fn state_sentinels_and_fields() {
        let s = make_state(42, kind::NORMAL);
        check_state(&s, 42, kind::NORMAL, true).unwrap();
        assert!(check_state(&s, 43, kind::NORMAL, false).is_err());
        let mut bad = s;
        bad.flags ^= 1;
        assert!(check_state(&bad, 42, kind::NORMAL, false).is_err());
        let mut bad = s;
        bad.theta12 += 1.0;
        check_state(&bad, 42, kind::NORMAL, false).unwrap();
        assert!(check_state(&bad, 42, kind::NORMAL, true).is_err());
        assert_eq!(STATE_BYTES, 248);
    }
}
