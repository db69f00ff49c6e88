//! SIGINT/SIGTERM as a flag: the handler only stores into atomics (the one
//! thing a signal handler may safely do), and every loop of the stack
//! checks [`stop_requested`] at least once per cycle or wait timeout.
//!
//! The handlers are installed without `SA_RESTART`, so a blocking wait in
//! iceoryx2 returns `Interrupted` and the loop sees the flag at once.

use std::sync::atomic::{AtomicBool, AtomicI32, Ordering};

static STOP: AtomicBool = AtomicBool::new(false);
static SIGNAL: AtomicI32 = AtomicI32::new(0);

extern "C" fn on_signal(signal: libc::c_int) {
    SIGNAL.store(signal, Ordering::Relaxed);
    STOP.store(true, Ordering::Relaxed);
}

/// Installs the handler for SIGINT and SIGTERM, and ignores SIGXFSZ: a
/// file grown past the file-size limit is then a write error the process
/// reports (and stops on, as on a full disk) rather than a core dump that
/// takes the rest of the report with it.
pub fn install_stop_handlers() {
    // SAFETY: SIG_IGN is a valid disposition for SIGXFSZ.
    unsafe {
        libc::signal(libc::SIGXFSZ, libc::SIG_IGN);
    }
    for signal in [libc::SIGINT, libc::SIGTERM] {
        // SAFETY: a zeroed sigaction is a valid "no flags, empty mask"
        // value; the handler is an `extern "C" fn(c_int)` that only touches
        // atomics, which is async-signal-safe.
        unsafe {
            let mut action: libc::sigaction = core::mem::zeroed();
            action.sa_sigaction = on_signal as extern "C" fn(libc::c_int) as libc::sighandler_t;
            libc::sigemptyset(&mut action.sa_mask);
            action.sa_flags = 0;
            libc::sigaction(signal, &action, core::ptr::null_mut());
        }
    }
}

/// The flag the handlers set, for loops that take an `&AtomicBool`.
pub fn stop_flag() -> &'static AtomicBool {
    &STOP
}

/// True once SIGINT or SIGTERM arrived.
pub fn stop_requested() -> bool {
    STOP.load(Ordering::Relaxed)
}

/// The last stop signal received (0 for none).
pub fn last_signal() -> i32 {
    SIGNAL.load(Ordering::Relaxed)
}

/// The conventional name of a signal number, for reports.
pub fn signal_name(signal: i32) -> String {
    match signal {
        libc::SIGINT => "SIGINT".into(),
        libc::SIGTERM => "SIGTERM".into(),
        libc::SIGKILL => "SIGKILL".into(),
        libc::SIGSEGV => "SIGSEGV".into(),
        libc::SIGABRT => "SIGABRT".into(),
        libc::SIGBUS => "SIGBUS".into(),
        libc::SIGHUP => "SIGHUP".into(),
        libc::SIGPIPE => "SIGPIPE".into(),
        libc::SIGSTOP => "SIGSTOP".into(),
        other => format!("signal {other}"),
    }
}
