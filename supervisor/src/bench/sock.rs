//! The baselines' system calls: a Unix domain socket pair (seqpacket, or
//! stream where the kernel refuses a frame-sized datagram) and eventfds.
//!
//! A blocking receive on a socket has a receive timeout (`SO_RCVTIMEO`, a
//! socket option, so no extra system call per message) so that a dead peer
//! becomes an error instead of a hang.

use std::io;
use std::os::fd::{AsRawFd, FromRawFd, OwnedFd, RawFd};
use std::time::Duration;

/// The kind of Unix socket a case used.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SockKind {
    /// `SOCK_SEQPACKET`: message boundaries kept, one send per message.
    Seqpacket,
    /// `SOCK_STREAM`: a byte stream, written and read in a loop.
    Stream,
}

impl SockKind {
    /// The name used on the peer's command line and in the report.
    pub fn as_str(self) -> &'static str {
        match self {
            SockKind::Seqpacket => "seqpacket",
            SockKind::Stream => "stream",
        }
    }

    /// The inverse of [`as_str`](Self::as_str).
    pub fn parse(s: &str) -> Option<Self> {
        match s {
            "seqpacket" => Some(SockKind::Seqpacket),
            "stream" => Some(SockKind::Stream),
            _ => None,
        }
    }
}

fn cvt(rc: libc::c_int) -> io::Result<libc::c_int> {
    if rc < 0 {
        Err(io::Error::last_os_error())
    } else {
        Ok(rc)
    }
}

/// A connected pair of close-on-exec Unix sockets.
pub fn socketpair(kind: SockKind) -> io::Result<(OwnedFd, OwnedFd)> {
    let ty = match kind {
        SockKind::Seqpacket => libc::SOCK_SEQPACKET,
        SockKind::Stream => libc::SOCK_STREAM,
    };
    let mut fds = [0 as RawFd; 2];
    // SAFETY: `fds` has room for the two descriptors.
    cvt(unsafe { libc::socketpair(libc::AF_UNIX, ty | libc::SOCK_CLOEXEC, 0, fds.as_mut_ptr()) })?;
    // SAFETY: both descriptors were just created and are owned by nobody else.
    Ok(unsafe { (OwnedFd::from_raw_fd(fds[0]), OwnedFd::from_raw_fd(fds[1])) })
}

fn set_opt(fd: RawFd, opt: libc::c_int, value: &impl Sized) -> io::Result<()> {
    let len = core::mem::size_of_val(value) as libc::socklen_t;
    // SAFETY: `value` is valid for `len` bytes.
    cvt(unsafe {
        libc::setsockopt(
            fd,
            libc::SOL_SOCKET,
            opt,
            (value as *const _ as *const libc::c_void).cast(),
            len,
        )
    })
    .map(|_| ())
}

/// Sets the receive timeout of `fd`.
pub fn set_recv_timeout(fd: RawFd, timeout: Duration) -> io::Result<()> {
    let tv = libc::timeval {
        tv_sec: timeout.as_secs() as libc::time_t,
        tv_usec: timeout.subsec_micros() as libc::suseconds_t,
    };
    set_opt(fd, libc::SO_RCVTIMEO, &tv)
}

/// Asks for send and receive buffers of `bytes` each (the kernel caps the
/// request at `net.core.wmem_max` / `rmem_max`).
pub fn set_buffers(fd: RawFd, bytes: usize) -> io::Result<()> {
    let v = libc::c_int::try_from(bytes).unwrap_or(libc::c_int::MAX);
    set_opt(fd, libc::SO_SNDBUF, &v)?;
    set_opt(fd, libc::SO_RCVBUF, &v)
}

/// A socket pair for messages of `bytes`: seqpacket if the kernel takes a
/// datagram that large (after raising the buffers), else stream. The
/// choice is probed by sending one message through the new pair.
pub fn pair_for(bytes: usize) -> io::Result<(OwnedFd, OwnedFd, SockKind)> {
    let (a, b) = socketpair(SockKind::Seqpacket)?;
    // Room for two messages, so one in each direction never blocks.
    set_buffers(a.as_raw_fd(), 2 * bytes + 4096)?;
    set_buffers(b.as_raw_fd(), 2 * bytes + 4096)?;
    let probe = vec![0u8; bytes];
    // SAFETY: `probe` is valid for `bytes` bytes.
    let sent = unsafe {
        libc::send(
            a.as_raw_fd(),
            probe.as_ptr().cast(),
            bytes,
            libc::MSG_DONTWAIT,
        )
    };
    if sent == bytes as isize {
        let mut back = vec![0u8; bytes];
        // SAFETY: `back` is valid for `bytes` bytes.
        let got = unsafe {
            libc::recv(
                b.as_raw_fd(),
                back.as_mut_ptr().cast(),
                bytes,
                libc::MSG_DONTWAIT,
            )
        };
        if got == bytes as isize {
            return Ok((a, b, SockKind::Seqpacket));
        }
    }
    // EMSGSIZE (or ENOBUFS): the datagram limit forbids it.
    let (a, b) = socketpair(SockKind::Stream)?;
    set_buffers(a.as_raw_fd(), 2 * bytes + 4096)?;
    set_buffers(b.as_raw_fd(), 2 * bytes + 4096)?;
    Ok((a, b, SockKind::Stream))
}

/// The bytes of a word buffer.
pub fn as_bytes(w: &[u64]) -> &[u8] {
    // SAFETY: u64 has no padding; any u64 is 8 initialised bytes.
    unsafe { core::slice::from_raw_parts(w.as_ptr().cast(), w.len() * 8) }
}

/// The bytes of a word buffer, writable.
pub fn as_bytes_mut(w: &mut [u64]) -> &mut [u8] {
    // SAFETY: as `as_bytes`; every byte pattern is a valid u64.
    unsafe { core::slice::from_raw_parts_mut(w.as_mut_ptr().cast(), w.len() * 8) }
}

/// Sends one message: one `send` on a seqpacket socket, a write loop on a
/// stream.
#[inline]
pub fn send_msg(fd: RawFd, buf: &[u8], kind: SockKind) -> Result<(), String> {
    let mut off = 0;
    while off < buf.len() {
        // SAFETY: the range is within `buf`.
        let n = unsafe { libc::send(fd, buf[off..].as_ptr().cast(), buf.len() - off, 0) };
        if n < 0 {
            let e = io::Error::last_os_error();
            if e.kind() == io::ErrorKind::Interrupted {
                continue;
            }
            return Err(format!("sending on the Unix socket: {e}"));
        }
        off += n as usize;
        if kind == SockKind::Seqpacket && off != buf.len() {
            return Err(format!(
                "the Unix socket took {off} of {} bytes of a datagram",
                buf.len()
            ));
        }
    }
    Ok(())
}

/// Receives one message of exactly `buf.len()` bytes. A receive timeout
/// (`SO_RCVTIMEO`) is retried up to `max_timeouts` times, then an error.
#[inline]
pub fn recv_msg(
    fd: RawFd,
    buf: &mut [u8],
    kind: SockKind,
    max_timeouts: u32,
) -> Result<(), String> {
    let mut off = 0;
    let mut timeouts = 0;
    while off < buf.len() {
        // SAFETY: the range is within `buf`.
        let n = unsafe {
            libc::recv(
                fd,
                buf[off..].as_mut_ptr().cast(),
                buf.len() - off,
                libc::MSG_TRUNC * (kind == SockKind::Seqpacket) as libc::c_int,
            )
        };
        if n < 0 {
            let e = io::Error::last_os_error();
            match e.kind() {
                io::ErrorKind::Interrupted => continue,
                io::ErrorKind::WouldBlock | io::ErrorKind::TimedOut => {
                    timeouts += 1;
                    if timeouts >= max_timeouts {
                        return Err("no message arrived on the Unix socket in time".into());
                    }
                    continue;
                }
                _ => return Err(format!("receiving on the Unix socket: {e}")),
            }
        }
        if n == 0 {
            return Err("the other end closed the Unix socket".into());
        }
        if kind == SockKind::Seqpacket && n as usize != buf.len() {
            return Err(format!(
                "a datagram of {n} bytes arrived, expected {}",
                buf.len()
            ));
        }
        off += n as usize;
    }
    Ok(())
}

/// A close-on-exec eventfd, counter mode (a read returns and clears the sum
/// of the writes).
pub fn eventfd() -> io::Result<OwnedFd> {
    // SAFETY: no pointers.
    let fd = cvt(unsafe { libc::eventfd(0, libc::EFD_CLOEXEC) })?;
    // SAFETY: just created, owned by nobody else.
    Ok(unsafe { OwnedFd::from_raw_fd(fd) })
}

/// Adds `value` to the eventfd's counter.
#[inline]
pub fn efd_write(fd: RawFd, value: u64) -> Result<(), String> {
    loop {
        // SAFETY: 8 bytes from a u64.
        let n = unsafe { libc::write(fd, (&value as *const u64).cast(), 8) };
        if n == 8 {
            return Ok(());
        }
        let e = io::Error::last_os_error();
        if e.kind() != io::ErrorKind::Interrupted {
            return Err(format!("writing the eventfd: {e}"));
        }
    }
}

/// Blocks until the eventfd's counter is non-zero, returns and clears it.
#[inline]
pub fn efd_read(fd: RawFd) -> Result<u64, String> {
    let mut value = 0u64;
    loop {
        // SAFETY: 8 bytes into a u64.
        let n = unsafe { libc::read(fd, (&mut value as *mut u64).cast(), 8) };
        if n == 8 {
            return Ok(value);
        }
        let e = io::Error::last_os_error();
        if e.kind() != io::ErrorKind::Interrupted {
            return Err(format!("reading the eventfd: {e}"));
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn socket_pairs_carry_state_and_frame_sizes() {
        for bytes in [248usize, 307_200] {
            let (a, b, kind) = pair_for(bytes).unwrap();
            let mut tx = vec![7u64; bytes / 8];
            tx[0] = 99;
            let mut rx = vec![0u64; bytes / 8];
            let t = std::thread::spawn(move || {
                set_recv_timeout(b.as_raw_fd(), Duration::from_millis(100)).unwrap();
                recv_msg(b.as_raw_fd(), as_bytes_mut(&mut rx), kind, 50).unwrap();
                rx
            });
            send_msg(a.as_raw_fd(), as_bytes(&tx), kind).unwrap();
            assert_eq!(t.join().unwrap(), tx, "{bytes} bytes over {kind:?}");
        }
        let (a, b) = socketpair(SockKind::Seqpacket).unwrap();
        drop(a);
        let mut buf = [0u8; 8];
        assert!(recv_msg(b.as_raw_fd(), &mut buf, SockKind::Seqpacket, 1)
            .unwrap_err()
            .contains("closed"));
    }

    #[test]
    fn eventfd_counts() {
        let e = eventfd().unwrap();
        efd_write(e.as_raw_fd(), 3).unwrap();
        efd_write(e.as_raw_fd(), 2).unwrap();
        assert_eq!(efd_read(e.as_raw_fd()).unwrap(), 5);
    }
}
