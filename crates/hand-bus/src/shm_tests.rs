//! Tests through real iceoryx2 shared memory, inside this test process.
//! Each test uses its own instance name so that parallel tests (and other
//! people's stacks on this machine) never see each other.

use core::time::Duration;
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::{Arc, Barrier};

use crate::names::{Qos, Topic};
use crate::*;

fn unique_instance(tag: &str) -> String {
    static COUNTER: AtomicU32 = AtomicU32::new(0);
    format!(
        "t{}-{}-{}",
        std::process::id(),
        tag,
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// Generous: only reached when something is broken, never asserted as a duration.
const PATIENCE: Duration = Duration::from_secs(10);

fn state(seq: u64) -> PlantState {
    let mut s = PlantState {
        seq,
        t_sample_ns: 1_000 + seq,
        sim_time_ns: seq * 1_000_000,
        theta_o: seq as f64 * 1e-3,
        d_n: [seq as f64, -(seq as f64)],
        flags: (seq % 16) as u32,
        ..Default::default()
    };
    s.set_joint_angles([0.1, 0.2, 0.3, 0.4, seq as f64 / 7.0]);
    s
}

fn command_for(s: &PlantState, seq: u64) -> TorqueCommand {
    let mut c = TorqueCommand {
        seq,
        answers_state_seq: s.seq,
        t_computed_ns: s.t_sample_ns + 5,
        theta_o_desired: s.theta_o * 2.0,
        ..Default::default()
    };
    c.set_torques([
        s.theta_o,
        -s.theta_o,
        s.theta22,
        1.0 / (1.0 + s.seq as f64),
        0.0,
    ]);
    c
}

/// The lockstep pattern of the stack: the plant publishes state k and waits
/// for the command answering k; the controller waits for each state with
/// the strategy under test. 1000 exchanges, every value checked exactly.
fn lockstep_round_trip(strategy: WaitStrategy) {
    const N: u64 = 1000;
    let instance = unique_instance("rt");
    let ready = Arc::new(Barrier::new(2));

    let controller = {
        let instance = instance.clone();
        let ready = ready.clone();
        std::thread::spawn(move || {
            let bus = Bus::open(&instance, "controller").unwrap();
            let states = bus.subscriber(&bus.names().plant_state()).unwrap();
            let commands = bus.publisher(&bus.names().controller_command()).unwrap();
            ready.wait();
            for k in 0..N {
                let s = states
                    .wait_receive(strategy, PATIENCE)
                    .unwrap()
                    .unwrap_or_else(|| panic!("{strategy:?}: state {k} never arrived"));
                assert_eq!(
                    s,
                    state(k),
                    "{strategy:?}: state {k} altered or out of order"
                );
                commands.publish(command_for(&s, k)).unwrap();
            }
            // Nothing beyond the N states.
            assert_eq!(states.receive().unwrap(), None);
        })
    };

    let bus = Bus::open(&instance, "plant").unwrap();
    let states = bus.publisher(&bus.names().plant_state()).unwrap();
    let commands = bus.subscriber(&bus.names().controller_command()).unwrap();
    ready.wait();
    for k in 0..N {
        let s = state(k);
        assert_eq!(states.publish(s).unwrap(), 1, "one subscriber expected");
        let c = commands
            .wait_receive(WaitStrategy::Block, PATIENCE)
            .unwrap()
            .unwrap_or_else(|| panic!("{strategy:?}: command {k} never arrived"));
        assert_eq!(c, command_for(&s, k), "{strategy:?}: command {k}");
    }
    controller.join().unwrap();
}

#[test]
fn lockstep_round_trip_block() {
    lockstep_round_trip(WaitStrategy::Block);
}

#[test]
fn lockstep_round_trip_spin() {
    lockstep_round_trip(WaitStrategy::Spin);
}

#[test]
fn lockstep_round_trip_spin_then_block() {
    lockstep_round_trip(WaitStrategy::SpinThenBlock { spin_ns: 20_000 });
}

#[test]
fn lockstep_round_trip_yield_then_block() {
    lockstep_round_trip(WaitStrategy::YieldThenBlock { yield_ns: 50_000 });
}

#[test]
fn burst_within_buffer_arrives_in_order_and_latest_is_newest() {
    let bus = Bus::open(&unique_instance("burst"), "t").unwrap();
    let topic = bus.names().plant_state();
    let sub = bus.subscriber(&topic).unwrap();
    let publ = bus.publisher(&topic).unwrap();
    assert_eq!(publ.subscriber_count(), 1);
    assert_eq!(sub.publisher_count(), 1);

    for k in 0..50 {
        publ.publish(state(k)).unwrap();
    }
    let mut got = Vec::with_capacity(64);
    assert_eq!(sub.receive_all(&mut got).unwrap(), 50);
    assert_eq!(got, (0..50).map(state).collect::<Vec<_>>());

    for k in 50..60 {
        publ.publish(state(k)).unwrap();
    }
    assert_eq!(sub.receive_latest().unwrap(), Some(state(59)));
    assert!(!sub.has_samples().unwrap());
    assert_eq!(sub.receive_latest().unwrap(), None);
}

#[test]
fn overflow_keeps_the_newest_samples() {
    let bus = Bus::open(&unique_instance("ovf"), "t").unwrap();
    let topic = bus.names().plant_state();
    let sub = bus.subscriber(&topic).unwrap();
    let publ = bus.publisher(&topic).unwrap();
    let n = Qos::STREAM.subscriber_buffer as u64 + 36;
    for k in 0..n {
        // A full buffer never blocks or fails the publisher.
        publ.publish(state(k)).unwrap();
    }
    let mut seqs = Vec::new();
    sub.drain(|s| seqs.push(s.seq)).unwrap();
    let first = n - Qos::STREAM.subscriber_buffer as u64;
    assert_eq!(seqs, (first..n).collect::<Vec<_>>());
}

#[test]
fn late_subscriber_gets_the_last_state_from_history() {
    let bus = Bus::open(&unique_instance("hist"), "t").unwrap();
    let topic = bus.names().plant_state();
    let publ = bus.publisher(&topic).unwrap();
    publ.publish(state(6)).unwrap();
    publ.publish(state(7)).unwrap();
    let sub = bus.subscriber(&topic).unwrap();
    publ.update_connections().unwrap();
    assert_eq!(sub.receive().unwrap(), Some(state(7)));
    assert_eq!(sub.receive().unwrap(), None);
}

#[test]
fn waits_time_out_without_a_sample() {
    let bus = Bus::open(&unique_instance("tmo"), "t").unwrap();
    let topic = bus.names().controller_command();
    let sub = bus.subscriber(&topic).unwrap();
    let _publ = bus.publisher(&topic).unwrap(); // connected, but silent
    let timeout = Duration::from_millis(20);
    for strategy in [
        WaitStrategy::Block,
        WaitStrategy::Spin,
        WaitStrategy::SpinThenBlock { spin_ns: 5_000_000 },
        WaitStrategy::YieldThenBlock {
            yield_ns: 5_000_000,
        },
    ] {
        let t0 = monotonic_ns();
        assert_eq!(
            sub.wait(strategy, timeout).unwrap(),
            WaitOutcome::TimedOut,
            "{strategy:?}"
        );
        // Lower bound only: the wait must not give up early.
        assert!(
            monotonic_ns() - t0 >= timeout.as_nanos() as u64,
            "{strategy:?}"
        );
        assert_eq!(sub.wait_receive(strategy, Duration::ZERO).unwrap(), None);
    }
}

#[test]
fn blocked_wait_wakes_when_a_sample_is_published() {
    let instance = unique_instance("wake");
    let bus = Bus::open(&instance, "sub").unwrap();
    let sub = bus.subscriber(&bus.names().vision_estimate()).unwrap();
    let publisher = std::thread::spawn(move || {
        let bus = Bus::open(&instance, "pub").unwrap();
        let publ = bus.publisher(&bus.names().vision_estimate()).unwrap();
        std::thread::sleep(Duration::from_millis(30));
        publ.publish(VisionEstimate {
            seq: 3,
            theta_o_measured: 0.25,
            valid: 1,
            ..Default::default()
        })
        .unwrap();
        // Keep the publisher alive until the sample was read.
        std::thread::sleep(Duration::from_millis(200));
    });
    let e = sub
        .wait_receive(WaitStrategy::Block, PATIENCE)
        .unwrap()
        .expect("woken without a sample");
    assert_eq!((e.seq, e.theta_o_measured, e.is_valid()), (3, 0.25, true));
    publisher.join().unwrap();
}

#[test]
fn instances_do_not_see_each_other() {
    let a = Bus::open(&unique_instance("a"), "plant").unwrap();
    let b = Bus::open(&unique_instance("b"), "plant").unwrap();
    let a_sub = a.subscriber(&a.names().plant_state()).unwrap();
    let b_sub = b.subscriber(&b.names().plant_state()).unwrap();
    let a_pub = a.publisher(&a.names().plant_state()).unwrap();
    assert_eq!(a_pub.publish(state(1)).unwrap(), 1, "only a's subscriber");
    assert_eq!(b_sub.publisher_count(), 0);
    assert_eq!(
        b_sub
            .wait(WaitStrategy::Block, Duration::from_millis(20))
            .unwrap(),
        WaitOutcome::TimedOut
    );
    assert_eq!(b_sub.receive().unwrap(), None);
    assert_eq!(a_sub.receive().unwrap(), Some(state(1)));
}

#[test]
fn another_sample_type_on_an_existing_service_is_refused_clearly() {
    let bus = Bus::open(&unique_instance("type"), "t").unwrap();
    let topic = bus.names().plant_state();
    let _publ = bus.publisher(&topic).unwrap();

    // A stale build that thinks this topic carries torque commands.
    let wrong: Topic<TorqueCommand> = Topic::new(topic.name().to_owned(), topic.qos());
    let err = bus.subscriber(&wrong).unwrap_err();
    assert!(
        matches!(err, BusError::IncompatibleService { .. }),
        "{err:?}"
    );
    assert!(err.needs_cleanup());
    let msg = err.to_string();
    for part in [
        topic.name(),
        &format!("hand_bus::TorqueCommand@v{}", crate::LAYOUT_VERSION),
        "another sample type or layout",
        "stop it",
        "--instance",
        "cleanup",
    ] {
        assert!(msg.contains(part), "message lacks {part:?}: {msg}");
    }

    // A build with a larger buffer is refused too, naming the QoS.
    let bigger = Qos {
        recorder_buffer: Qos::STREAM.recorder_buffer * 2,
        ..Qos::STREAM
    };
    let err = bus
        .subscriber(&Topic::<PlantState>::new(topic.name().to_owned(), bigger))
        .unwrap_err();
    assert!(
        matches!(err, BusError::IncompatibleService { .. }),
        "{err:?}"
    );
    assert!(err.to_string().contains("QoS"), "{err}");

    // The right type still opens.
    assert!(bus.subscriber(&topic).is_ok());
}

#[test]
fn telemetry_records_arrive_with_their_process() {
    let bus = Bus::open(&unique_instance("tel"), "t").unwrap();
    let sub = bus
        .subscriber(&bus.names().telemetry(ProcessKind::Vision))
        .unwrap();
    let tel = TelemetryPublisher::open(&bus, ProcessKind::Vision).unwrap();
    let mut cycle = PeriodicCycle::with_first_deadline(1_000, 100, MissedCycles::Skip);
    let start = cycle.start_at(1_010);
    let end = cycle.end_at(1_070);
    tel.publish_cycle(&start, &end, |r| r.latency_ns = 42)
        .unwrap();
    let mut rec = CycleTelemetry::new(ProcessKind::Plant, 9); // process is overwritten
    rec.compute_ns = 5;
    tel.publish(rec).unwrap();

    let mut got = Vec::new();
    sub.receive_all(&mut got).unwrap();
    assert_eq!(got.len(), 2);
    assert_eq!(got[0].process_kind(), Some(ProcessKind::Vision));
    assert_eq!((got[0].wake_latency_ns(), got[0].compute_ns), (10, 60));
    assert_eq!(
        (got[0].latency_ns, got[0].estimate_age_ns),
        (42, NOT_MEASURED)
    );
    assert_eq!(
        (got[1].process_kind(), got[1].cycle),
        (Some(ProcessKind::Vision), 9)
    );
}

#[test]
fn control_request_and_reply_travel() {
    let bus = Bus::open(&unique_instance("ctl"), "t").unwrap();
    let names = bus.names().clone();
    let req_sub = bus.subscriber(&names.supervisor_control()).unwrap();
    let rep_sub = bus
        .subscriber(&names.control_reply(ProcessKind::Vision))
        .unwrap();
    let req_pub = bus.publisher(&names.supervisor_control()).unwrap();
    let rep_pub = bus
        .publisher(&names.control_reply(ProcessKind::Vision))
        .unwrap();

    let req = ControlRequest {
        seq: 4,
        delay_ms: 120.0,
        jitter_ms: 3.0,
        drop_probability: 0.05,
    };
    req_pub.publish(req).unwrap();
    let got = req_sub.receive().unwrap().unwrap();
    assert_eq!(got, req);
    assert_eq!(got.basic_check(), ControlReply::OK);
    rep_pub
        .publish(ControlReply {
            answers_seq: got.seq,
            delay_ms: got.delay_ms,
            jitter_ms: got.jitter_ms,
            drop_probability: got.drop_probability,
            max_delay_ms: 1471.0,
            predicted_critical_delay_ms: 1471.0,
            accepted: 1,
            error_code: ControlReply::OK,
        })
        .unwrap();
    let rep = rep_sub.receive().unwrap().unwrap();
    assert!(rep.is_accepted());
    assert_eq!((rep.answers_seq, rep.delay_ms), (4, 120.0));
}

#[test]
fn cleanup_leaves_live_nodes_alone() {
    let bus = Bus::open(&unique_instance("clean"), "t").unwrap();
    let topic = bus.names().plant_state();
    let publ = bus.publisher(&topic).unwrap();
    let sub = bus.subscriber(&topic).unwrap();
    let report = cleanup_stale_resources().unwrap();
    assert!(report.alive_nodes >= 1, "{report:?}");
    // Our own ports still work afterwards.
    publ.publish(state(5)).unwrap();
    assert_eq!(sub.receive().unwrap(), Some(state(5)));
}

#[test]
fn bus_refuses_a_bad_instance() {
    let err = Bus::open("two words", "t").unwrap_err();
    assert!(matches!(err, BusError::InvalidInstance { .. }), "{err:?}");
}

/// Not a test by itself: run as a child process by
/// `cleanup_removes_what_a_crashed_process_left`. It opens a topic and
/// dies without running any destructor, as a crash or SIGKILL would.
#[test]
#[ignore = "helper run in a child process"]
fn crash_helper() {
    let Ok(instance) = std::env::var("HAND_BUS_CRASH_INSTANCE") else {
        return;
    };
    let bus = Bus::open(&instance, "crasher").unwrap();
    let publ = bus.publisher(&bus.names().plant_state()).unwrap();
    publ.publish(state(1)).unwrap();
    // SAFETY: _exit ends the process at once; nothing is shared with it.
    unsafe { libc::_exit(0) };
}

#[test]
fn cleanup_removes_what_a_crashed_process_left() {
    let instance = unique_instance("crash");
    let status = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "shm_tests::crash_helper",
            "--exact",
            "--ignored",
            "--test-threads=1",
        ])
        .env("HAND_BUS_CRASH_INSTANCE", &instance)
        .stdout(std::process::Stdio::null())
        .status()
        .unwrap();
    assert!(status.success(), "helper failed: {status}");

    // The dead process's service (of PlantState) is still there: a build
    // that expects another layout on this name is in its way…
    // (Other tests creating nodes in parallel may clean it up already, so
    // the report's counts are not asserted; the effect is.)
    let report = cleanup_stale_resources().unwrap();
    assert_eq!(report.failed_dead_nodes, 0, "{report:?}");
    // Its wake-up segment, which no live process holds, is gone too.
    let segment = wake_segment_path(&format!("{instance}/plant/state"));
    assert!(!segment.exists(), "{segment:?} outlived the cleanup");

    // …and after the cleanup the name is free for any layout.
    let bus = Bus::open(&instance, "new-build").unwrap();
    let other_layout: Topic<TorqueCommand> =
        Topic::new(bus.names().plant_state().name().to_owned(), Qos::STREAM);
    let sub = bus.subscriber(&other_layout).unwrap();
    assert_eq!(sub.publisher_count(), 0, "the dead publisher is gone");
}

/// How many round trips the cross-process echo makes.
const ECHOES: u64 = 500;

/// Not a test by itself: run as a child process by
/// `blocking_hand_off_between_processes_loses_no_wake_up`. It answers each
/// of [`ECHOES`] states with its command, blocking on the futex word.
#[test]
#[ignore = "helper run in a child process"]
fn echo_helper() {
    let Ok(instance) = std::env::var("HAND_BUS_ECHO_INSTANCE") else {
        return;
    };
    let bus = Bus::open(&instance, "echo").unwrap();
    let states = bus.subscriber(&bus.names().plant_state()).unwrap();
    let commands = bus.publisher(&bus.names().controller_command()).unwrap();
    for k in 0..ECHOES {
        let s = states
            .wait_receive(WaitStrategy::Block, PATIENCE)
            .unwrap()
            .unwrap_or_else(|| panic!("state {k} never woke the echo"));
        assert_eq!(s, state(k), "state {k}");
        assert_eq!(commands.publish(command_for(&s, k)).unwrap(), 1);
    }
}

/// Both ends block on the futex words of segments shared by two
/// processes: every one of [`ECHOES`] round trips completes with its exact
/// values, so no wake-up was lost across the process boundary; and the
/// last user removes each segment.
#[test]
fn blocking_hand_off_between_processes_loses_no_wake_up() {
    let instance = unique_instance("echo");
    let bus = Bus::open(&instance, "plant").unwrap();
    let states = bus.publisher(&bus.names().plant_state()).unwrap();
    let commands = bus.subscriber(&bus.names().controller_command()).unwrap();
    let mut child = std::process::Command::new(std::env::current_exe().unwrap())
        .args([
            "shm_tests::echo_helper",
            "--exact",
            "--ignored",
            "--test-threads=1",
        ])
        .env("HAND_BUS_ECHO_INSTANCE", &instance)
        .stdout(std::process::Stdio::null())
        .spawn()
        .unwrap();
    let began = std::time::Instant::now();
    while states.subscriber_count() == 0 || commands.publisher_count() == 0 {
        assert!(began.elapsed() < PATIENCE, "the echo never connected");
        std::thread::sleep(Duration::from_millis(1));
    }
    for k in 0..ECHOES {
        let s = state(k);
        assert_eq!(states.publish(s).unwrap(), 1);
        let c = commands
            .wait_receive(WaitStrategy::Block, PATIENCE)
            .unwrap()
            .unwrap_or_else(|| panic!("command {k} never woke the plant"));
        assert_eq!(c, command_for(&s, k), "command {k}");
    }
    assert!(child.wait().unwrap().success(), "the echo failed");
    let segment = wake_segment_path(states.service_name());
    assert!(segment.exists(), "this process still holds {segment:?}");
    drop((states, commands));
    assert!(
        !segment.exists(),
        "the last user did not remove {segment:?}"
    );
}

/// Frame `seq`'s header, two frames without an image before each.
fn header(seq: u64, capture_time_ns: u64, width: u32, height: u32) -> FrameHeader {
    FrameHeader {
        seq,
        capture_time_ns,
        frames_without_image: 2 * seq,
        width,
        height,
    }
}

/// A frame is rendered in place into the loan and read in place by the
/// subscriber: header and pixels arrive; a failing fill sends nothing; a
/// frame larger than the payload is refused.
#[test]
fn frames_are_written_and_read_in_place() {
    let bus = Bus::open(&unique_instance("frame"), "test").unwrap();
    let topic = bus.names().vision_frame();
    let sub = bus.subscriber(&topic).unwrap();
    let publisher = bus.publisher(&topic).unwrap();
    for seq in 0..3u64 {
        let n = publisher
            .publish_frame(header(seq, 100 + seq, 4, 3), |px| {
                assert_eq!(px.len(), 12);
                for (i, p) in px.iter_mut().enumerate() {
                    *p = (i as u64 + seq) as u8;
                }
                Ok::<(), BusError>(())
            })
            .unwrap();
        assert_eq!(n, 1);
        let got = sub
            .receive_in_place(|f| {
                (
                    f.seq,
                    f.capture_time_ns,
                    f.frames_without_image,
                    f.width,
                    f.height,
                    f.image().to_vec(),
                )
            })
            .unwrap()
            .expect("the frame arrived");
        let want: Vec<u8> = (0..12).map(|i| (i + seq) as u8).collect();
        assert_eq!(got, (seq, 100 + seq, 2 * seq, 4, 3, want));
    }
    let failed = publisher.publish_frame(header(9, 0, 4, 3), |_| {
        Err(BusError::Transport {
            action: "rendering",
            service: "test".into(),
            detail: "fill failed".into(),
        })
    });
    assert!(failed.is_err());
    assert!(
        sub.receive_in_place(|f| f.seq).unwrap().is_none(),
        "nothing sent"
    );
    let too_big = publisher.publish_frame(header(0, 0, 641, 480), |_| Ok::<(), BusError>(()));
    assert!(too_big.unwrap_err().to_string().contains("does not fit"));
}

/// A wait whose time out is under a microsecond returns (timed out): a
/// time out truncated to zero is taken by the kernel as "no time out" (the
/// plant froze for a whole controller stop on iceoryx2's socket time out).
/// With nobody publishing, such a wait would block for ever; the thread
/// turns a hang into a failure.
#[test]
fn a_wait_of_less_than_a_microsecond_times_out() {
    let (done, finished) = std::sync::mpsc::channel();
    let instance = unique_instance("submicro");
    std::thread::spawn(move || {
        let bus = Bus::open(&instance, "plant").unwrap();
        let sub = bus.subscriber(&bus.names().plant_state()).unwrap();
        // Time outs from 0 to 20 µs in 25 ns steps: whatever this
        // machine's cost of the check before the wait, some of them leave
        // less than a microsecond to wait when the wait begins.
        let outcomes: Vec<WaitOutcome> = (0..800u64)
            .map(|i| {
                sub.wait(WaitStrategy::Block, Duration::from_nanos(i * 25))
                    .unwrap()
            })
            .collect();
        done.send(outcomes).unwrap();
    });
    let outcomes = finished
        .recv_timeout(Duration::from_secs(60))
        .expect("a sub-microsecond wait blocked instead of timing out");
    assert_eq!(outcomes.len(), 800);
    assert!(
        outcomes.iter().all(|o| *o == WaitOutcome::TimedOut),
        "{outcomes:?}"
    );
}
