//! The `bench-peer` process: the other end of every round trip, and the
//! process that runs the cycle loops.
//!
//! It is started by the bench only; its command line is an internal
//! protocol. It reports on standard output as `key=value` lines:
//! `cpu_s=` (CPU time of the recorded part), with `--cpu N` two `cpu=`
//! lines (the CPU it ran on at its start and at its end, `sched_getcpu`),
//! and for cycles `fifo=`,
//! `mlock=`, `count=` and one `hist=<value>:<count>` per recorded
//! histogram value, from which the bench rebuilds the histogram exactly.
//! Warnings go to standard error. Exit status 0 means every message was
//! received intact and echoed.

use std::os::fd::RawFd;
use std::process::ExitCode;
use std::time::Duration;

use clap::{Parser, Subcommand, ValueEnum};
use hand_bus::{
    apply_rt, monotonic_ns, Bus, MissedCycles, PeriodicCycle, PlantState, Publisher, RtConfig,
    ServiceNames, Subscriber, WaitStrategy, NS_PER_SEC,
};

use super::iox::{FrameIn, FrameLoan, FramePorts, StateEnd};
use super::payload::{
    check_body, check_state, fill_body, kind, make_state, read_header, read_state_header, set_kind,
    stamp, word_buffer, BenchFrame, FRAME_WORDS,
};
use super::proc::{current_cpu, pin_thread, process_cpu_s};
use super::sock::{
    as_bytes, as_bytes_mut, efd_read, efd_write, recv_msg, send_msg, set_recv_timeout, SockKind,
};
use crate::histogram::LatencyRecorder;

/// How long the peer waits for the next message before giving up (the
/// bench waits 10 s for an echo, so it always gives up first).
const IDLE_LIMIT: Duration = Duration::from_secs(30);
const SLICE: Duration = Duration::from_millis(100);
const SLICES: u32 = (IDLE_LIMIT.as_millis() / SLICE.as_millis()) as u32;

#[derive(Parser)]
#[command(about = "The peer process of `supervisor bench` (started by it; not for direct use)")]
struct Args {
    #[command(subcommand)]
    mode: Mode,
}

#[derive(Clone, Copy, ValueEnum)]
enum TransportArg {
    Iceoryx2,
    /// iceoryx2 state topics, waiting on the iceoryx2 event.
    Iceoryx2Event,
    Uds,
    Eventfd,
}

#[derive(Clone, Copy, ValueEnum)]
enum PayloadArg {
    State,
    Frame,
    None,
}

#[derive(Clone, Copy, ValueEnum)]
enum StrategyArg {
    Spin,
    Block,
    SpinThenBlock,
    YieldThenBlock,
}

#[derive(Clone, Copy, ValueEnum)]
enum CycleArg {
    Periodic,
    Bare,
}

#[derive(Subcommand)]
enum Mode {
    /// Echo every message of a round-trip case.
    Roundtrip {
        #[arg(long, value_enum)]
        transport: TransportArg,
        #[arg(long, value_enum)]
        payload: PayloadArg,
        #[arg(long, value_enum, default_value = "block")]
        strategy: StrategyArg,
        #[arg(long, default_value_t = 50_000)]
        spin_ns: u64,
        /// Service (iceoryx2 frame) or instance (iceoryx2 state) to send on.
        #[arg(long)]
        tx: Option<String>,
        /// Service or instance to receive on.
        #[arg(long)]
        rx: Option<String>,
        /// Inherited descriptor: the socket, or the eventfd to read.
        #[arg(long)]
        fd: Option<RawFd>,
        /// Inherited descriptor: the eventfd to write.
        #[arg(long)]
        fd2: Option<RawFd>,
        /// Socket type of `--fd`.
        #[arg(long)]
        sock: Option<String>,
        /// Pin the process to this CPU before anything else.
        #[arg(long)]
        cpu: Option<usize>,
    },
    /// Run a 1 kHz-style cycle and record its wake-up latency.
    Cycle {
        #[arg(long, value_enum)]
        kind: CycleArg,
        #[arg(long)]
        period_ns: u64,
        #[arg(long)]
        cycles: u64,
        #[arg(long)]
        warmup: u64,
        /// SCHED_FIFO priority; 0 for none.
        #[arg(long, default_value_t = 0)]
        priority: u8,
    },
}

/// The `main` of `bench-peer`.
pub fn peer_main() -> ExitCode {
    let args = Args::parse();
    let result = match args.mode {
        Mode::Roundtrip {
            transport,
            payload,
            strategy,
            spin_ns,
            tx,
            rx,
            fd,
            fd2,
            sock,
            cpu,
        } => {
            let pinned = match cpu.map(pinned_at) {
                Some(Err(e)) => return fail(&e),
                Some(Ok(c)) => Some(c),
                None => None,
            };
            let strategy = match strategy {
                StrategyArg::Spin => WaitStrategy::Spin,
                StrategyArg::Block => WaitStrategy::Block,
                StrategyArg::SpinThenBlock => WaitStrategy::SpinThenBlock { spin_ns },
                StrategyArg::YieldThenBlock => WaitStrategy::YieldThenBlock { yield_ns: spin_ns },
            };
            let r = roundtrip(transport, payload, strategy, tx, rx, fd, fd2, sock);
            if let (Ok(()), Some(start)) = (&r, pinned) {
                report_cpus(start);
            }
            r
        }
        Mode::Cycle {
            kind,
            period_ns,
            cycles,
            warmup,
            priority,
        } => cycle(kind, period_ns, cycles, warmup, priority),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => fail(&e),
    }
}

/// The state ping-pong's ports: publishing on instance `tx`'s state
/// topic, subscribed to `rx`'s; and their bus, which must outlive them.
fn state_ports(
    tx: Option<String>,
    rx: Option<String>,
) -> Result<(Publisher<PlantState>, Subscriber<PlantState>, Bus), String> {
    let tx = ServiceNames::new(&need(tx, "tx")?).map_err(|e| e.to_string())?;
    let rx = ServiceNames::new(&need(rx, "rx")?).map_err(|e| e.to_string())?;
    let bus = Bus::open(tx.instance(), "peer").map_err(|e| e.to_string())?;
    let publisher = bus
        .publisher(&tx.plant_state())
        .map_err(|e| e.to_string())?;
    let subscriber = bus
        .subscriber(&rx.plant_state())
        .map_err(|e| e.to_string())?;
    Ok((publisher, subscriber, bus))
}

fn fail(e: &str) -> ExitCode {
    eprintln!("bench-peer: {e}");
    ExitCode::FAILURE
}

/// Pins the process to `cpu` (its only thread so far; the threads it makes
/// later inherit it) and returns the CPU it then runs on.
fn pinned_at(cpu: usize) -> Result<usize, String> {
    pin_thread(cpu).map_err(|e| format!("cannot pin to CPU {cpu} (--cpu): {e}"))?;
    current_cpu().ok_or_else(|| "sched_getcpu failed".to_owned())
}

/// The CPUs the pinned peer ran on, at its start and now, for the bench
/// to check and report.
fn report_cpus(start: usize) {
    println!("cpu={start}");
    if let Some(end) = current_cpu() {
        println!("cpu={end}");
    }
}

fn need<T>(v: Option<T>, what: &str) -> Result<T, String> {
    v.ok_or_else(|| format!("missing --{what} (bench-peer is started by `supervisor bench`)"))
}

#[allow(clippy::too_many_arguments)]
fn roundtrip(
    transport: TransportArg,
    payload: PayloadArg,
    strategy: WaitStrategy,
    tx: Option<String>,
    rx: Option<String>,
    fd: Option<RawFd>,
    fd2: Option<RawFd>,
    sock: Option<String>,
) -> Result<(), String> {
    let cpu = match (transport, payload) {
        (TransportArg::Eventfd, _) => serve(&mut EventfdEcho {
            ping: need(fd, "fd")?,
            pong: need(fd2, "fd2")?,
            value: 0,
            seq: 0,
        })?,
        (TransportArg::Uds, payload) => {
            let bytes = match payload {
                PayloadArg::State => super::payload::STATE_BYTES,
                PayloadArg::Frame => super::payload::FRAME_BYTES,
                PayloadArg::None => return Err("a socket case needs a payload".into()),
            };
            let fd = need(fd, "fd")?;
            let kind =
                SockKind::parse(&need(sock, "sock")?).ok_or("--sock is seqpacket or stream")?;
            set_recv_timeout(fd, SLICE).map_err(|e| format!("setting SO_RCVTIMEO: {e}"))?;
            serve(&mut UdsEcho {
                fd,
                kind,
                tx: word_buffer(bytes),
                rx: word_buffer(bytes),
            })?
        }
        (TransportArg::Iceoryx2, PayloadArg::State) => {
            let (publisher, subscriber, _bus) = state_ports(tx, rx)?;
            serve(&mut StateEnd::new(publisher, subscriber, strategy))?
        }
        (TransportArg::Iceoryx2, PayloadArg::Frame) => {
            let tx = need(tx, "tx")?;
            let rx = need(rx, "rx")?;
            let node = format!("{}/peer", tx.split('/').next().unwrap_or("bench"));
            serve(&mut IoxFrameEcho {
                ports: FramePorts::open(&node, &tx, &rx)?,
                strategy,
                loan: None,
                got: None,
            })?
        }
        (TransportArg::Iceoryx2Event, PayloadArg::State) => {
            let (publisher, subscriber, _bus) = state_ports(tx, rx)?;
            serve(&mut StateEnd::on_iceoryx2_event(publisher, subscriber))?
        }
        (TransportArg::Iceoryx2Event, _) => {
            return Err("iceoryx2-event runs with the state payload only".into())
        }
        (TransportArg::Iceoryx2, PayloadArg::None) => {
            return Err("an iceoryx2 case needs a payload".into())
        }
    };
    println!("cpu_s={cpu}");
    Ok(())
}

/// The peer's end of a ping-pong.
trait EchoSide {
    /// Prepares the echo of message `seq` before it arrives.
    fn prepare(&mut self, seq: u64) -> Result<(), String>;
    /// Waits for the next message; its (seq, kind), sentinels checked.
    fn receive(&mut self) -> Result<(u64, u64), String>;
    /// Checks every word of the message received (check messages).
    fn verify_body(&mut self, seq: u64) -> Result<(), String>;
    /// Sends the echo (written whole on check messages).
    fn reply(&mut self, seq: u64, kind: u64) -> Result<(), String>;
}

/// Echoes until the stop message; the CPU time from the first recorded
/// message on.
fn serve<S: EchoSide>(side: &mut S) -> Result<f64, String> {
    let mut expected = 1u64;
    let mut cpu0 = None;
    loop {
        side.prepare(expected)?;
        let (seq, k) = side.receive()?;
        if seq != expected {
            return Err(format!(
                "expected message {expected}, received {seq}: messages were lost, repeated or reordered"
            ));
        }
        if k & kind::CHECK != 0 {
            side.verify_body(seq)?;
        }
        if k & kind::MARK != 0 {
            cpu0 = Some(process_cpu_s());
        }
        side.reply(seq, k)?;
        if k & kind::STOP != 0 {
            return Ok(cpu0.map_or(0.0, |c| process_cpu_s() - c));
        }
        expected += 1;
    }
}

impl EchoSide for StateEnd {
    fn prepare(&mut self, seq: u64) -> Result<(), String> {
        self.out = make_state(seq, kind::NORMAL);
        Ok(())
    }

    fn receive(&mut self) -> Result<(u64, u64), String> {
        if self.wait_receive(SLICE, SLICES)? {
            read_state_header(&self.got)
        } else {
            Err("no message for 30 s".into())
        }
    }

    fn verify_body(&mut self, seq: u64) -> Result<(), String> {
        check_state(&self.got, seq, self.got.watchdog_trips, true)
    }

    fn reply(&mut self, _seq: u64, kind: u64) -> Result<(), String> {
        // The echo is make_state(seq) with the kind: whole on every message.
        self.out.watchdog_trips = kind;
        self.send()?;
        Ok(())
    }
}

struct IoxFrameEcho {
    ports: FramePorts,
    strategy: WaitStrategy,
    loan: Option<FrameLoan>,
    got: Option<FrameIn>,
}

impl EchoSide for IoxFrameEcho {
    fn prepare(&mut self, seq: u64) -> Result<(), String> {
        let mut loan = self.ports.loan()?;
        // SAFETY: one BenchFrame of FRAME_WORDS aligned words.
        unsafe {
            stamp(
                loan.payload_mut().as_mut_ptr().cast(),
                FRAME_WORDS,
                seq,
                kind::NORMAL,
            )
        };
        self.loan = Some(loan);
        Ok(())
    }

    fn receive(&mut self) -> Result<(u64, u64), String> {
        let s = self
            .ports
            .wait_receive(self.strategy, SLICE, SLICES)?
            .ok_or("no message for 30 s")?;
        let p = (s.payload() as *const BenchFrame).cast::<u64>();
        self.got = Some(s);
        // SAFETY: the bench stamps header and tail of every frame.
        unsafe { read_header(p, FRAME_WORDS) }
    }

    fn verify_body(&mut self, seq: u64) -> Result<(), String> {
        let s = self.got.as_ref().ok_or("no frame received")?;
        // SAFETY: the bench writes every word of every frame.
        unsafe { check_body((s.payload() as *const BenchFrame).cast(), FRAME_WORDS, seq) }
    }

    fn reply(&mut self, seq: u64, k: u64) -> Result<(), String> {
        let mut loan = self.loan.take().ok_or("no echo prepared")?;
        let p = loan.payload_mut().as_mut_ptr().cast::<u64>();
        // SAFETY: header and tail were stamped in `prepare`; the body is
        // MaybeUninit and written whole on check messages only.
        let out = unsafe {
            set_kind(p, k);
            if k & kind::CHECK != 0 {
                fill_body(p, FRAME_WORDS, seq);
            }
            loan.assume_init()
        };
        self.ports.send(out)?;
        // Released after the echo left, so the release is off the path.
        self.got = None;
        Ok(())
    }
}

struct UdsEcho {
    fd: RawFd,
    kind: SockKind,
    tx: Vec<u64>,
    rx: Vec<u64>,
}

impl EchoSide for UdsEcho {
    fn prepare(&mut self, seq: u64) -> Result<(), String> {
        let n = self.tx.len();
        // SAFETY: `tx` holds `n` words.
        unsafe { stamp(self.tx.as_mut_ptr(), n, seq, kind::NORMAL) };
        Ok(())
    }

    fn receive(&mut self) -> Result<(u64, u64), String> {
        recv_msg(self.fd, as_bytes_mut(&mut self.rx), self.kind, SLICES)?;
        // SAFETY: `rx` holds its initialised words.
        unsafe { read_header(self.rx.as_ptr(), self.rx.len()) }
    }

    fn verify_body(&mut self, seq: u64) -> Result<(), String> {
        // SAFETY: as above.
        unsafe { check_body(self.rx.as_ptr(), self.rx.len(), seq) }
    }

    fn reply(&mut self, seq: u64, k: u64) -> Result<(), String> {
        let n = self.tx.len();
        // SAFETY: `tx` holds `n` words.
        unsafe {
            set_kind(self.tx.as_mut_ptr(), k);
            if k & kind::CHECK != 0 {
                fill_body(self.tx.as_mut_ptr(), n, seq);
            }
        }
        send_msg(self.fd, as_bytes(&self.tx), self.kind)
    }
}

struct EventfdEcho {
    ping: RawFd,
    pong: RawFd,
    value: u64,
    seq: u64,
}

impl EchoSide for EventfdEcho {
    fn prepare(&mut self, seq: u64) -> Result<(), String> {
        self.seq = seq;
        Ok(())
    }

    fn receive(&mut self) -> Result<(u64, u64), String> {
        // A plain blocking read, as the floor should be; the peer dies with
        // the bench (PR_SET_PDEATHSIG), so it cannot hang as an orphan.
        self.value = efd_read(self.ping)?;
        let k = self.value.wrapping_sub(1);
        if self.value == 0 || k & !kind::ALL != 0 {
            return Err(format!(
                "the eventfd read {} (wake-ups were lost or doubled)",
                self.value
            ));
        }
        Ok((self.seq, k))
    }

    fn verify_body(&mut self, _seq: u64) -> Result<(), String> {
        Ok(())
    }

    fn reply(&mut self, _seq: u64, _kind: u64) -> Result<(), String> {
        efd_write(self.pong, self.value)
    }
}

/// Runs `warmup + cycles` cycles of `period_ns` and prints the wake-up
/// latency histogram of the last `cycles`.
///
/// Both loops read the clock once after waking and skip deadlines that
/// have passed (as `cyclictest` does), so the figures differ only by what
/// `PeriodicCycle` adds.
fn cycle(
    kind: CycleArg,
    period_ns: u64,
    cycles: u64,
    warmup: u64,
    priority: u8,
) -> Result<(), String> {
    if period_ns == 0 || period_ns >= 10 * NS_PER_SEC {
        return Err(format!("--period-ns {period_ns} is outside 1 ns .. 10 s"));
    }
    // The bench itself holds the PM QoS request for every case.
    let rt = apply_rt(&RtConfig {
        priority: (priority > 0).then_some(priority),
        lock_memory: true,
        ..RtConfig::default()
    });
    for w in &rt.warnings {
        eprintln!("warning: {w}");
    }
    let mut rec = LatencyRecorder::new();
    let mut cpu0 = process_cpu_s();
    match kind {
        CycleArg::Periodic => {
            let mut c = PeriodicCycle::new(period_ns, MissedCycles::Skip);
            for n in 0..warmup + cycles {
                if n == warmup {
                    cpu0 = process_cpu_s();
                }
                let s = c.wait();
                if n >= warmup {
                    rec.record(s.wake_latency_ns());
                }
                c.end();
            }
        }
        CycleArg::Bare => {
            let mut deadline = monotonic_ns() + period_ns;
            for n in 0..warmup + cycles {
                if n == warmup {
                    cpu0 = process_cpu_s();
                }
                let ts = libc::timespec {
                    tv_sec: (deadline / NS_PER_SEC) as libc::time_t,
                    tv_nsec: (deadline % NS_PER_SEC) as libc::c_long,
                };
                // SAFETY: a valid timespec; no remainder with TIMER_ABSTIME.
                while unsafe {
                    libc::clock_nanosleep(
                        libc::CLOCK_MONOTONIC,
                        libc::TIMER_ABSTIME,
                        &ts,
                        core::ptr::null_mut(),
                    )
                } == libc::EINTR
                {}
                let now = monotonic_ns();
                if n >= warmup {
                    rec.record(now.saturating_sub(deadline));
                }
                deadline += period_ns;
                while deadline < now {
                    deadline += period_ns;
                }
            }
        }
    }
    let cpu = process_cpu_s() - cpu0;
    let hist = rec.histogram();
    let mut out = String::with_capacity(64 * 1024);
    out.push_str(&format!(
        "fifo={}\nmlock={}\ncount={}\ncpu_s={cpu}\n",
        rt.fifo_granted,
        rt.memory_locked,
        hist.len()
    ));
    for v in hist.iter_recorded() {
        out.push_str(&format!(
            "hist={}:{}\n",
            v.value_iterated_to(),
            v.count_at_value()
        ));
    }
    print!("{out}");
    Ok(())
}
