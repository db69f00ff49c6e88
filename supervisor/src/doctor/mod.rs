//! `supervisor doctor`: is this machine ready for real-time runs?
//!
//! Each check is a pure function over the text the kernel gives (a file of
//! `/proc` or `/sys`, a limit, a command's output) in [`checks`], unit
//! tested with sample contents; [`probe`] reads the real machine into
//! [`MachineFacts`]. A check says what it found, whether it blocks a
//! real-time run (the stack's real-time set-up would be refused, or the
//! kernel cannot preempt), degrades it (longer tails) or is fine, and what
//! to change.

pub mod checks;
pub mod probe;

use serde::Serialize;

pub use probe::{probe, MachineFacts};

/// How a finding affects a real-time run.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Serialize)]
#[serde(rename_all = "lowercase")]
pub enum Verdict {
    /// Nothing to change.
    Fine,
    /// The run works, with longer or less predictable latency tails.
    Degrades,
    /// The stack's real-time set-up cannot be had: fix it before a real
    /// run.
    Blocks,
}

impl Verdict {
    /// `fine`, `degrades` or `blocks`.
    pub fn label(self) -> &'static str {
        match self {
            Verdict::Fine => "fine",
            Verdict::Degrades => "degrades",
            Verdict::Blocks => "blocks",
        }
    }
}

/// What one check found.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Finding {
    /// The check's name, e.g. `swap`.
    pub check: &'static str,
    /// Its verdict.
    pub verdict: Verdict,
    /// What it found, in words.
    pub found: String,
    /// What to change (a command or a kernel parameter); `None` when fine.
    pub change: Option<String>,
}

impl Finding {
    pub(crate) fn fine(check: &'static str, found: impl Into<String>) -> Self {
        Self {
            check,
            verdict: Verdict::Fine,
            found: found.into(),
            change: None,
        }
    }

    pub(crate) fn degrades(
        check: &'static str,
        found: impl Into<String>,
        change: impl Into<String>,
    ) -> Self {
        Self {
            check,
            verdict: Verdict::Degrades,
            found: found.into(),
            change: Some(change.into()),
        }
    }

    pub(crate) fn blocks(
        check: &'static str,
        found: impl Into<String>,
        change: impl Into<String>,
    ) -> Self {
        Self {
            check,
            verdict: Verdict::Blocks,
            found: found.into(),
            change: Some(change.into()),
        }
    }
}

/// Every finding about one machine.
#[derive(Debug, Clone, PartialEq, Eq, Serialize)]
pub struct Diagnosis {
    /// One per check, in [`diagnose`]'s order.
    pub findings: Vec<Finding>,
}

impl Diagnosis {
    /// Nothing blocks a real-time run.
    pub fn ready(&self) -> bool {
        !self.findings.iter().any(|f| f.verdict == Verdict::Blocks)
    }

    /// The names of the checks with `verdict`.
    pub fn named(&self, verdict: Verdict) -> Vec<&'static str> {
        self.findings
            .iter()
            .filter(|f| f.verdict == verdict)
            .map(|f| f.check)
            .collect()
    }

    /// The one-line verdict, e.g. `ready for real-time runs; degraded by:
    /// vm, isolation`, or `not ready for real-time runs: blocked by: rtprio`.
    pub fn one_line(&self) -> String {
        let blocks = self.named(Verdict::Blocks);
        let degrades = self.named(Verdict::Degrades);
        let mut line = if blocks.is_empty() {
            "ready for real-time runs".to_owned()
        } else {
            format!(
                "not ready for real-time runs: blocked by {}",
                blocks.join(", ")
            )
        };
        if !degrades.is_empty() {
            line.push_str(&format!("; degraded by {}", degrades.join(", ")));
        }
        line
    }

    /// The report `supervisor doctor` prints: one block per check, then
    /// the one-line verdict.
    pub fn render(&self) -> String {
        let mut out = String::new();
        for f in &self.findings {
            out.push_str(&format!(
                "{:<16} {:<9} {}\n",
                f.check,
                f.verdict.label(),
                f.found
            ));
            if let Some(c) = &f.change {
                out.push_str(&format!("{:<26} change: {c}\n", ""));
            }
        }
        out.push_str(&format!("verdict: {}\n", self.one_line()));
        out
    }
}

/// Runs every check over `facts`.
pub fn diagnose(facts: &MachineFacts) -> Diagnosis {
    let findings = vec![
        checks::preemption(
            &facts.kernel_version,
            facts.realtime_flag.as_deref(),
            facts.preempt_mode.as_deref(),
        ),
        checks::rtprio(facts.rtprio, facts.cap_eff),
        checks::memlock(facts.memlock_bytes, facts.cap_eff),
        checks::cpu_dma_latency(&facts.cpu_dma_latency),
        checks::isolation(
            facts.isolated.as_deref(),
            &facts.cmdline,
            facts.online_cpus.as_deref(),
        ),
        checks::governor(&facts.governors),
        checks::smt(facts.smt_active.as_deref(), &facts.thread_siblings),
        checks::swap(facts.swaps.as_deref()),
        checks::virtualisation(
            facts.sys_vendor.as_deref(),
            facts.cpuinfo.as_deref(),
            facts.detect_virt.as_deref(),
        ),
        checks::timer_slack(facts.timer_slack_ns.as_deref()),
    ];
    Diagnosis { findings }
}

/// The diagnosis of this machine (whose one-line verdict `supervisor run`
/// prints at start and writes into its report).
pub fn diagnose_this_machine() -> Diagnosis {
    diagnose(&probe())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn diagnosis(verdicts: &[(&'static str, Verdict)]) -> Diagnosis {
        Diagnosis {
            findings: verdicts
                .iter()
                .map(|&(check, verdict)| Finding {
                    check,
                    verdict,
                    found: "x".into(),
                    change: (verdict != Verdict::Fine).then(|| "y".into()),
                })
                .collect(),
        }
    }

    #[test]
    fn one_block_makes_the_machine_not_ready() {
        let d = diagnosis(&[
            ("rtprio", Verdict::Blocks),
            ("swap", Verdict::Fine),
            ("vm", Verdict::Degrades),
        ]);
        assert!(!d.ready());
        assert_eq!(
            d.one_line(),
            "not ready for real-time runs: blocked by rtprio; degraded by vm"
        );
        let d = diagnosis(&[("swap", Verdict::Fine), ("vm", Verdict::Degrades)]);
        assert!(d.ready());
        assert_eq!(d.one_line(), "ready for real-time runs; degraded by vm");
        assert_eq!(
            diagnosis(&[("swap", Verdict::Fine)]).one_line(),
            "ready for real-time runs"
        );
    }

    #[test]
    fn the_rendering_has_a_line_per_check_and_a_change_where_not_fine() {
        let d = diagnosis(&[("swap", Verdict::Fine), ("vm", Verdict::Degrades)]);
        let text = d.render();
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 4, "{text}");
        assert!(lines[0].starts_with("swap") && lines[0].contains("fine"));
        assert!(lines[1].starts_with("vm") && lines[1].contains("degrades"));
        assert!(lines[2].trim_start().starts_with("change: y"));
        assert_eq!(
            lines[3],
            "verdict: ready for real-time runs; degraded by vm"
        );
    }
}
