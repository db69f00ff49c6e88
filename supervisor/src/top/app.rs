//! The live view's loop: poll the stack, draw, read keys, ten times a
//! second. `+`/`-` ask the stack for 10 ms more or less camera delay
//! (`]`/`[`: 100 ms), through [`crate::inject`] on a thread of its own so
//! the view keeps refreshing while the stack answers; `q` (or Esc, or
//! Ctrl-C) quits. SIGTERM also quits, restoring the terminal.
//!
//! [`run_headless`] is the same loop without a terminal: the same polls,
//! the same frames drawn at the same rate into an off-screen buffer
//! (ratatui's `TestBackend`), no keys; SIGTERM ends it. The bench attaches
//! such viewers to measure what live viewers cost the stack.

use std::path::PathBuf;
use std::sync::mpsc::{self, Receiver};
use std::time::{Duration, Instant};

use hand_bus::StackAggregates;
use ratatui::backend::{Backend, TestBackend};
use ratatui::crossterm::event::{self, Event, KeyCode, KeyEventKind, KeyModifiers};
use ratatui::Terminal;

use super::text::controller_text;
use super::trace::Trace;
use super::view::{draw, Screen};
use super::{measured_critical_delay_ms, no_stack_message, Source};
use crate::inject::{inject, margin_warning, timing_text, InjectOptions, InjectOutcome};

/// Time between two frames: 10 a second.
pub const FRAME_PERIOD: Duration = Duration::from_millis(100);

/// What the view was asked to do.
#[derive(Debug, Clone)]
pub struct TopOptions {
    /// The stack's instance.
    pub instance: String,
    /// A sweep's directory with `critical.json`, for the measured headroom.
    pub study: Option<PathBuf>,
    /// How long to wait for the stack to appear.
    pub wait: Duration,
}

const KEYS: &str = "q quit, +/- delay 10 ms, ]/[ 100 ms";

/// The view's state between frames.
struct App {
    opts: TopOptions,
    aggregates: Option<StackAggregates>,
    trace: Trace,
    measured: Option<f64>,
    status: String,
    pending: Option<Receiver<String>>,
    /// The delay asked for last, ms (starts at the one in force).
    target_delay_ms: Option<f64>,
}

/// Runs the view until `q`; `Err` with the reason when no stack runs.
pub fn run_view(opts: TopOptions) -> Result<(), String> {
    let source = Source::open(&opts.instance).map_err(|e| e.to_string())?;
    let mut app = App::wait_for_stack(opts, &source)?;
    let mut terminal = ratatui::try_init().map_err(|e| format!("cannot open the terminal: {e}"))?;
    let result = app.event_loop(&source, &mut terminal, App::keys);
    ratatui::restore();
    result
}

/// The size of the headless view's off-screen frame: a common terminal.
pub const HEADLESS_SIZE: (u16, u16) = (120, 40);

/// Runs the view's loop without a terminal until SIGTERM (or SIGINT):
/// [`FRAME_PERIOD`] between frames, as the screen waits for its keys.
pub fn run_headless(opts: TopOptions) -> Result<(), String> {
    let source = Source::open(&opts.instance).map_err(|e| e.to_string())?;
    let mut app = App::wait_for_stack(opts, &source)?;
    let mut terminal = Terminal::new(TestBackend::new(HEADLESS_SIZE.0, HEADLESS_SIZE.1))
        .map_err(|e| e.to_string())?;
    app.event_loop(&source, &mut terminal, |_| {
        std::thread::sleep(FRAME_PERIOD);
        Ok(false)
    })
}

impl App {
    /// Waits for the stack to appear; the view's first state.
    fn wait_for_stack(opts: TopOptions, source: &Source) -> Result<Self, String> {
        let until = Instant::now() + opts.wait.max(super::DISCOVERY_TIMEOUT);
        while !source.stack_present() {
            if Instant::now() >= until || hand_stack::signals::stop_requested() {
                return Err(no_stack_message(&opts.instance));
            }
            std::thread::sleep(Duration::from_millis(10));
        }
        Ok(App {
            opts,
            aggregates: None,
            trace: Trace::default(),
            measured: None,
            status: KEYS.into(),
            pending: None,
            target_delay_ms: None,
        })
    }

    /// Poll, draw, then `wait` until the next frame (`true`: quit).
    fn event_loop<B: Backend>(
        &mut self,
        source: &Source,
        terminal: &mut Terminal<B>,
        mut wait: impl FnMut(&mut Self) -> Result<bool, String>,
    ) -> Result<(), String>
    where
        B::Error: std::fmt::Display,
    {
        loop {
            self.poll(source)?;
            let present = source.stack_present();
            terminal
                .draw(|f| {
                    draw(
                        f,
                        &Screen {
                            instance: &self.opts.instance,
                            aggregates: self.aggregates.as_ref(),
                            present,
                            trace: &self.trace,
                            measured_critical_ms: self.measured,
                            status: &self.status,
                        },
                    )
                })
                .map_err(|e| e.to_string())?;
            if hand_stack::signals::stop_requested() || wait(self)? {
                return Ok(());
            }
        }
    }

    fn poll(&mut self, source: &Source) -> Result<(), String> {
        let p = source.poll().map_err(|e| e.to_string())?;
        if let Some(a) = p.aggregates {
            if self.aggregates.is_none() {
                if let Some(dir) = &self.opts.study {
                    self.measured = measured_critical_delay_ms(dir, controller_text(&a))?;
                }
            }
            self.aggregates = Some(a);
        }
        self.trace.push(p.state, p.command);
        if let Some(rx) = &self.pending {
            if let Ok(answer) = rx.try_recv() {
                self.status = format!("{answer} | {KEYS}");
                self.pending = None;
            }
        }
        Ok(())
    }

    /// Reads the keys until the next frame is due; `true`: quit.
    fn keys(&mut self) -> Result<bool, String> {
        let next = Instant::now() + FRAME_PERIOD;
        loop {
            let left = next.saturating_duration_since(Instant::now());
            if left.is_zero() || !event::poll(left).map_err(|e| e.to_string())? {
                return Ok(false);
            }
            let Event::Key(k) = event::read().map_err(|e| e.to_string())? else {
                continue;
            };
            if k.kind != KeyEventKind::Press {
                continue;
            }
            let step = match k.code {
                KeyCode::Char('q') | KeyCode::Esc => return Ok(true),
                KeyCode::Char('c') if k.modifiers.contains(KeyModifiers::CONTROL) => {
                    return Ok(true)
                }
                KeyCode::Char('+') | KeyCode::Char('=') => 10.0,
                KeyCode::Char('-') => -10.0,
                KeyCode::Char(']') => 100.0,
                KeyCode::Char('[') => -100.0,
                _ => continue,
            };
            self.change_delay(step);
        }
    }

    /// Asks for the delay in force (or the one asked last) plus `step_ms`.
    fn change_delay(&mut self, step_ms: f64) {
        if self.pending.is_some() {
            self.status = format!("waiting for the stack's answer | {KEYS}");
            return;
        }
        let now = self
            .target_delay_ms
            .or(self.aggregates.map(|a| a.vision_delay_ms))
            .filter(|d| d.is_finite())
            .unwrap_or(0.0);
        let delay_ms = (now + step_ms).max(0.0);
        self.target_delay_ms = Some(delay_ms);
        let opts = InjectOptions {
            instance: self.opts.instance.clone(),
            delay_ms,
            jitter_ms: 0.0,
            drop_probability: 0.0,
        };
        let (tx, rx) = mpsc::channel();
        std::thread::spawn(move || {
            let _ = tx.send(inject_answer(&opts));
        });
        self.pending = Some(rx);
        self.status = format!("asked for {delay_ms} ms | {KEYS}");
    }
}

/// What `supervisor inject` would print for the same request, in a line.
fn inject_answer(opts: &InjectOptions) -> String {
    match inject(opts) {
        Ok(InjectOutcome::Accepted(r)) => {
            let warn = margin_warning(opts.delay_ms, &r)
                .map(|_| " (> half the critical delay: expect ringing)")
                .unwrap_or_default();
            format!("accepted: delay {} ms{warn}", r.delay_ms)
        }
        Ok(InjectOutcome::Refused(r, why)) => {
            format!("refused: {why}; keeps {}", timing_text(&r))
        }
        Ok(InjectOutcome::NoStack(why)) => why,
        Err(e) => format!("inject failed: {e}"),
    }
}
