//! `[realtime]`: how the processes are scheduled and wait in real-time
//! mode. By default the stack asks for SCHED_FIFO (the plant above vision
//! and the controller, as ros2_control runs its loop at FIFO 50) and for
//! locked memory, and holds idle CPUs to fast wake-ups (a PM QoS request
//! on `/dev/cpu_dma_latency`) and its timers to their deadlines (1 ns of
//! timer slack); where the machine refuses, each process runs with
//! ordinary scheduling and the run says so once. A priority of 0 asks for
//! ordinary scheduling.

use serde::{Deserialize, Serialize};

use crate::config::check::{int_range, ConfigError};

/// How a process waits for its next sample (the file's side of
/// `hand_bus::WaitStrategy`, which carries `spin_ns` in its
/// `SpinThenBlock`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum WaitStrategy {
    /// Sleep in the kernel (clock_nanosleep, event wait): no CPU burnt.
    #[default]
    Block,
    /// Busy-poll: lowest wake-up latency, one core fully used.
    Spin,
    /// Busy-poll for up to `spin_ns`, then block for the rest: fast when
    /// the sample comes soon, cheap when it does not.
    SpinThenBlock,
}

/// `[realtime]`: scheduling in real-time mode.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct RealtimeConfig {
    /// SCHED_FIFO priority of the plant, 1..=99; 0: ordinary scheduling.
    /// Above the others': the plant holds the hand.
    pub plant_priority: u8,
    /// SCHED_FIFO priority of the controller, 1..=99; 0: ordinary.
    pub controller_priority: u8,
    /// SCHED_FIFO priority of vision, 1..=99; 0: ordinary.
    pub vision_priority: u8,
    /// CPU the plant is pinned to; none: not pinned.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub plant_cpu: Option<u16>,
    /// CPU the controller is pinned to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub controller_cpu: Option<u16>,
    /// CPU vision is pinned to.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub vision_cpu: Option<u16>,
    /// mlockall(MCL_CURRENT | MCL_FUTURE) so that no page fault lands in a
    /// cycle (where the machine permits).
    pub lock_memory: bool,
    /// Hold a PM QoS request on `/dev/cpu_dma_latency` while each process
    /// runs (where the machine permits): idle CPUs then stay in C-states
    /// they leave within `cpu_dma_latency_us`, so a blocked process wakes
    /// fast. It covers the whole machine for as long as the run lasts
    /// (more power drawn by idle cores), as cyclictest does while it
    /// measures.
    pub hold_cpu_dma_latency: bool,
    /// The wake-up latency asked of idle CPUs, µs; 0: the shallowest
    /// idle state (polling or C1).
    pub cpu_dma_latency_us: u32,
    /// Timer slack of each process's loop thread, ns (`PR_SET_TIMERSLACK`):
    /// how late the kernel may fire its timers to batch them. Linux gives a
    /// normally scheduled thread 50 µs, which delays every
    /// `clock_nanosleep` wake-up by as much where SCHED_FIFO is refused;
    /// SCHED_FIFO threads have none whatever is asked. 0: keep the
    /// kernel's default.
    pub timer_slack_ns: u64,
    /// How the processes wait.
    pub wait_strategy: WaitStrategy,
    /// For `spin-then-block`: how long to spin before blocking, ns.
    pub spin_ns: u64,
}

impl Default for RealtimeConfig {
    fn default() -> Self {
        Self {
            plant_priority: 50,
            controller_priority: 49,
            vision_priority: 49,
            plant_cpu: None,
            controller_cpu: None,
            vision_cpu: None,
            lock_memory: true,
            hold_cpu_dma_latency: true,
            cpu_dma_latency_us: 0,
            timer_slack_ns: 1,
            wait_strategy: WaitStrategy::Block,
            spin_ns: 50_000,
        }
    }
}

impl RealtimeConfig {
    /// The configured timer slack as asked of the system: `None` for 0
    /// (the kernel's default).
    pub fn timer_slack(&self) -> Option<u64> {
        (self.timer_slack_ns > 0).then_some(self.timer_slack_ns)
    }

    /// A configured priority as asked of the system: `None` for 0.
    pub fn fifo(priority: u8) -> Option<u8> {
        (priority > 0).then_some(priority)
    }

    /// Checks the priorities, the CPU indices and the spin time.
    pub fn validate(&self) -> Result<(), ConfigError> {
        for (field, p) in [
            ("realtime.plant_priority", self.plant_priority),
            ("realtime.controller_priority", self.controller_priority),
            ("realtime.vision_priority", self.vision_priority),
        ] {
            int_range(
                field,
                p.into(),
                0,
                99,
                "SCHED_FIFO priority; 0: ordinary scheduling",
            )?;
        }
        for (field, c) in [
            ("realtime.plant_cpu", self.plant_cpu),
            ("realtime.controller_cpu", self.controller_cpu),
            ("realtime.vision_cpu", self.vision_cpu),
        ] {
            if let Some(c) = c {
                // CPU_SETSIZE; whether the CPU exists is checked when the
                // process pins itself, on the machine that runs it.
                int_range(field, c.into(), 0, 1023, "CPU index")?;
            }
        }
        int_range(
            "realtime.cpu_dma_latency_us",
            self.cpu_dma_latency_us.into(),
            0,
            10_000_000,
            "µs of wake-up latency asked of idle CPUs",
        )?;
        int_range(
            "realtime.timer_slack_ns",
            self.timer_slack_ns,
            0,
            1_000_000_000,
            "ns of timer slack; 0: the kernel's default",
        )?;
        int_range("realtime.spin_ns", self.spin_ns, 0, 1_000_000_000, "ns")
    }
}
