//! The live view (`monitor --live`, `servo-loop run --live`): one terminal page, redrawn a few
//! times a second — latency percentiles per metric, the worst sensor-to-actuator latency per
//! 10 ms over the last 1.2 s, tracking, the estimates against the truth, the fault counters.
//!
//! It costs the loop nothing: it is drawn from the monitor's own records ([`LiveFrame::of`] a
//! [`Recorder`]), never from the loop's samples, on a thread of its own. The monitor's loop
//! offers a frame through a one-slot channel and never waits for it, so a slow terminal drops
//! frames, not samples. No raw mode: Ctrl-C stays a signal, and stops the run as it does without
//! the view.

use crate::latency::{us_3sig, Metric, METRICS};
use crate::report::Report;
use crate::trace::TraceRow;
use crate::Recorder;
use ratatui::backend::{CrosstermBackend, TestBackend};
use ratatui::buffer::Buffer;
use ratatui::crossterm::{cursor, execute, terminal};
use ratatui::layout::{Constraint, Layout};
use ratatui::style::{Modifier, Style};
use ratatui::text::Line;
use ratatui::widgets::{Block, Paragraph, Row, Sparkline, Table};
use ratatui::{Frame, Terminal};
use std::io::{IsTerminal, Write};
use std::sync::mpsc::{sync_channel, SyncSender};
use std::thread::JoinHandle;
use std::time::Duration;

/// How often the monitor offers a frame.
pub const LIVE_INTERVAL: Duration = Duration::from_millis(250);
/// Timeline bins the sparkline shows, the newest last (10 ms each: the last 1.2 s).
pub const LIVE_BINS: usize = 120;

/// Where the run is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Phase {
    /// No state has arrived yet.
    Waiting,
    /// States are arriving.
    Running,
    /// The run ended (end of run, a stop, or a fault); the report is being written.
    Ended,
}

/// What one redraw shows: the report of the run so far plus the newest row.
#[derive(Debug, Clone)]
pub struct LiveFrame {
    /// The run so far, as `report.json` would have it now.
    pub report: Report,
    /// The newest recorded row.
    pub now: Option<TraceRow>,
    /// The scenario's length (s of sim time).
    pub duration_s: f64,
    /// The worst `io_latency` per timeline bin over the last [`LIVE_BINS`] bins (ns).
    pub recent_io_ns: Vec<u64>,
    /// One timeline bin (s of sim time).
    pub bin_s: f64,
    /// Where the run is.
    pub phase: Phase,
}

impl LiveFrame {
    /// The frame of what `recorder` holds now. `mode` as in the report; `loop_s` the wall time
    /// since the first state.
    pub fn of(recorder: &Recorder, mode: &str, loop_s: f64, phase: Phase) -> Self {
        let (bins, steps_per_bin) = recorder.latency().timeline();
        let from = bins.len().saturating_sub(LIVE_BINS);
        let io = Metric::IoLatency.index();
        Self {
            report: recorder.report(mode, loop_s),
            now: recorder.last_row().copied(),
            duration_s: recorder.scenario_duration_s(),
            recent_io_ns: bins[from..].iter().map(|b| b[io]).collect(),
            bin_s: steps_per_bin as f64 * recorder.latency().dt_s(),
            phase,
        }
    }
}

/// Why the live view cannot start.
#[derive(Debug, thiserror::Error)]
pub enum LiveStartError {
    /// Standard output is a file or a pipe.
    #[error("--live needs a terminal on standard output (it is a file or a pipe); run without --live")]
    NotATerminal,
    /// The drawing thread could not be started.
    #[error("cannot start the live view: {0}")]
    Thread(#[source] std::io::Error),
}

/// The drawing thread and the slot the monitor offers frames through. Dropping it gives the
/// terminal back (whatever path the monitor leaves by) and leaves the last page on it.
#[derive(Debug)]
pub struct LiveView {
    slot: Option<SyncSender<LiveFrame>>,
    thread: Option<JoinHandle<std::io::Result<()>>>,
}

impl LiveView {
    /// Takes over the terminal (alternate screen, hidden cursor) on a thread of its own.
    pub fn start() -> Result<Self, LiveStartError> {
        if !std::io::stdout().is_terminal() {
            return Err(LiveStartError::NotATerminal);
        }
        let (slot, frames) = sync_channel::<LiveFrame>(1);
        let thread = std::thread::Builder::new()
            .name("live-view".to_owned())
            .spawn(move || {
                let mut out = std::io::stdout();
                execute!(out, terminal::EnterAlternateScreen, cursor::Hide)?;
                let mut term = Terminal::new(CrosstermBackend::new(std::io::stdout()))?;
                let mut last = None;
                // Ends when the monitor drops its side, after its last frame.
                let drawn = frames.iter().try_for_each(|frame| {
                    term.draw(|f| draw(f, &frame))?;
                    last = Some(frame);
                    Ok::<_, std::io::Error>(())
                });
                let size = term.size().unwrap_or_default();
                execute!(out, cursor::Show, terminal::LeaveAlternateScreen)?;
                drawn?;
                // The last page stays in the terminal's scroll-back, as plain text.
                if let Some(frame) = last {
                    let text = page_text(&frame, size.width, size.height.min(page_height()));
                    out.write_all(text.as_bytes())?;
                    out.flush()?;
                }
                Ok(())
            })
            .map_err(LiveStartError::Thread)?;
        Ok(Self { slot: Some(slot), thread: Some(thread) })
    }

    /// Offers a frame; dropped if the previous one is still being drawn. Never waits.
    pub fn offer(&self, frame: LiveFrame) {
        if let Some(slot) = &self.slot {
            // Full: the view is still drawing the last one. Disconnected: the view ended on a
            // terminal error, reported on drop. Either way the monitor goes on.
            let _ = slot.try_send(frame);
        }
    }

    /// Shows a frame for sure (waits for at most the frame being drawn): the run's last one.
    pub fn show(&self, frame: LiveFrame) {
        if let Some(slot) = &self.slot {
            // Fails only if the drawing thread ended on a terminal error, reported on drop.
            let _ = slot.send(frame);
        }
    }
}

impl Drop for LiveView {
    fn drop(&mut self) {
        drop(self.slot.take());
        if let Some(thread) = self.thread.take() {
            match thread.join() {
                Ok(Ok(())) => {}
                Ok(Err(e)) => eprintln!("monitor: the live view stopped: {e}"),
                Err(_) => eprintln!("monitor: the live view panicked"),
            }
        }
    }
}

/// Rows of the latency block: its borders, the header, a row per metric.
const LATENCY_ROWS: u16 = 2 + 1 + METRICS.len() as u16;

/// Rows the page needs; a taller terminal leaves the rest empty.
pub const fn page_height() -> u16 {
    // title 1, latency 2 + 1 + one row per metric, sparkline 5, panels 2 + 12, footer 1
    1 + LATENCY_ROWS + 5 + 14 + 1
}

/// The page's text, one line per row, trailing blanks trimmed (what a test or the scroll-back
/// sees).
pub fn buffer_text(buffer: &Buffer) -> String {
    let area = buffer.area;
    let mut out = String::new();
    for y in area.top()..area.bottom() {
        let mut line = String::new();
        for x in area.left()..area.right() {
            line.push_str(buffer[(x, y)].symbol());
        }
        out.push_str(line.trim_end());
        out.push('\n');
    }
    out
}

/// The page drawn on a `width` × `height` terminal, as text (the scroll-back copy, the tests).
pub fn page_text(frame: &LiveFrame, width: u16, height: u16) -> String {
    let mut term = match Terminal::new(TestBackend::new(width, height)) {
        Ok(term) => term,
        Err(_) => return String::new(),
    };
    match term.draw(|f| draw(f, frame)) {
        Ok(_) => buffer_text(term.backend().buffer()),
        Err(_) => String::new(),
    }
}

/// Seconds as `1.23e-4`, `-` when there is none.
fn sci(v: Option<f64>) -> String {
    v.map_or_else(|| "-".to_owned(), |x| format!("{x:.3e}"))
}

/// Draws the page (pure: what [`LiveView`] shows and the tests check).
///
/// Long because it is the page: one block per panel, in screen order.
pub fn draw(f: &mut Frame, live: &LiveFrame) {
    let r = &live.report;
    let [title, latency, spark, panels, footer] = Layout::vertical([
        Constraint::Length(1),
        Constraint::Length(LATENCY_ROWS),
        Constraint::Length(5),
        Constraint::Length(14),
        Constraint::Length(1),
    ])
    .areas(f.area());

    let t = live.now.map_or(0.0, |row| row.t_s);
    let phase = match live.phase {
        Phase::Waiting => "waiting for the driver",
        Phase::Running => "running",
        Phase::Ended => "ended",
    };
    let rtf = if r.wall.loop_s > 0.0 {
        format!(" · real-time factor {:.2}", r.wall.real_time_factor)
    } else {
        String::new()
    };
    f.render_widget(
        Paragraph::new(Line::from(format!(
            "servo-loop · {} · {} · {phase} · t {t:.2} / {:.2} s · step {} · period {} µs{rtf}",
            r.scenario,
            r.mode,
            live.duration_s,
            r.steps,
            us_3sig((r.dt_s * 1e9).round() as u64),
        )))
        .style(Style::new().add_modifier(Modifier::BOLD)),
        title,
    );

    let header = Row::new(["metric (µs)", "count", "p50", "p90", "p99", "p99.9", "p99.99", "max", "at step"])
        .style(Style::new().add_modifier(Modifier::BOLD));
    let rows = METRICS.iter().map(|m| {
        let name = m.name();
        match r.latency_ns.get(name) {
            Some(s) => Row::new([
                name.to_owned(),
                s.count.to_string(),
                us_3sig(s.p50),
                us_3sig(s.p90),
                us_3sig(s.p99),
                us_3sig(s.p999),
                us_3sig(s.p9999),
                us_3sig(s.max),
                s.max_at_step.to_string(),
            ]),
            None => Row::new([name.to_owned(), "0".to_owned(), "-".to_owned()]),
        }
    });
    let widths = [Constraint::Length(14), Constraint::Length(9)]
        .into_iter()
        .chain([Constraint::Length(8); 6])
        .chain([Constraint::Length(10)]);
    f.render_widget(
        Table::new(rows, widths).header(header).block(Block::bordered().title(" latency percentiles ")),
        latency,
    );

    let worst = live.recent_io_ns.iter().copied().max().unwrap_or(0);
    let span_s = live.recent_io_ns.len() as f64 * live.bin_s;
    f.render_widget(
        Sparkline::default().data(&live.recent_io_ns).block(Block::bordered().title(format!(
            " worst io_latency per {:.0} ms, last {span_s:.1} s: max {} µs ",
            live.bin_s * 1e3,
            us_3sig(worst)
        ))),
        spark,
    );

    let [tracking, estimates, faults] = Layout::horizontal([
        Constraint::Percentage(32),
        Constraint::Percentage(36),
        Constraint::Percentage(32),
    ])
    .areas(panels);
    let tr = &r.tracking;
    let now = live.now;
    let kv = |k: &str, v: String| Row::new([k.to_owned(), v]);
    let tracking_rows = [
        kv("e now (rad)", sci(now.map(|n| n.e_rad))),
        kv("max|e| (rad)", sci(tr.max_abs_e)),
        kv("rms e (rad)", sci(tr.rms_e)),
        kv(&format!("late max|e| (t≥{:.1} s)", tr.late_from_s), sci(tr.max_abs_e_late)),
        kv(
            &format!("settled (|e| < {:.0e})", tr.settle_band),
            tr.settle_time_s.map_or_else(|| "not yet".to_owned(), |s| format!("{s:.4} s")),
        ),
        kv("u now (V)", now.map_or_else(|| "-".to_owned(), |n| format!("{:.4}", n.u_v))),
        kv("max|u| (V)", r.input.max_abs_u.map_or_else(|| "-".to_owned(), |u| format!("{u:.4}"))),
        kv("θ now (rad)", now.map_or_else(|| "-".to_owned(), |n| format!("{:.5}", n.theta_rad))),
        kv("θd now (rad)", now.map_or_else(|| "-".to_owned(), |n| format!("{:.5}", n.theta_d_rad))),
    ];
    f.render_widget(
        Table::new(tracking_rows, [Constraint::Length(22), Constraint::Min(10)])
            .block(Block::bordered().title(" tracking ")),
        tracking,
    );

    let estimates_block = Block::bordered().title(" estimates (used at the newest step) ");
    match &r.estimates {
        Some(e) => {
            let line = |name: &str, hat: f64, truth: f64| {
                let err = if truth == 0.0 {
                    "-".to_owned()
                } else {
                    format!("{:+.1} %", (hat - truth) / truth.abs() * 100.0)
                };
                Row::new([name.to_owned(), format!("{hat:.3e}"), format!("{truth:.3e}"), err])
            };
            let rows = match e.truth {
                Some(t) => vec![
                    line("Ĵ", e.j_hat, t.j),
                    line("B̂", e.b_hat, t.b),
                    line("d̂₊ (V)", e.d_plus_hat, t.d_plus),
                    line("d̂₋ (V)", e.d_minus_hat, t.d_minus),
                ],
                None => [("Ĵ", e.j_hat), ("B̂", e.b_hat), ("d̂₊ (V)", e.d_plus_hat), ("d̂₋ (V)", e.d_minus_hat)]
                    .into_iter()
                    .map(|(name, hat)| {
                        Row::new([name.to_owned(), format!("{hat:.3e}"), "-".to_owned(), "-".to_owned()])
                    })
                    .collect(),
            };
            let widths =
                [Constraint::Length(7), Constraint::Length(10), Constraint::Length(10), Constraint::Min(8)];
            let bold = Style::new().add_modifier(Modifier::BOLD);
            f.render_widget(
                Table::new(rows, widths)
                    .header(Row::new(["", "estimate", "truth", "error"]).style(bold))
                    .block(estimates_block),
                estimates,
            );
        }
        None => f.render_widget(Paragraph::new("no command yet").block(estimates_block), estimates),
    }

    let c = &r.counters;
    let count = |k: &str, v: u64| Row::new([k.to_owned(), v.to_string()]);
    let fault_rows = [
        count("deadline misses", c.deadline_misses),
        count("overruns", c.overruns),
        count("lost samples", c.lost_samples),
        count("rejected samples", c.rejected_samples),
        count("watchdog trips", c.watchdog_trips),
        count("worst periods to safe", c.worst_time_to_safe_periods),
        count("stale-command states", c.stale_command_states),
        count("stale-state commands", c.stale_state_commands),
        count("unanswered states", c.unanswered_states),
        count("driver restarts", c.driver_restarts),
        count("law resets", c.law_resets),
        count("stale states with output", c.stale_states_with_output),
    ];
    f.render_widget(
        Table::new(fault_rows, [Constraint::Length(24), Constraint::Min(6)])
            .block(Block::bordered().title(" faults ")),
        faults,
    );

    f.render_widget(
        Paragraph::new("Ctrl-C stops the run; the report is written when it ends. The view reads the monitor, never the loop."),
        footer,
    );
}

#[cfg(test)]
mod tests {
    use super::*;
    use common::config::Scenario;
    use common::sample::{CommandSample, StateSample, LAYOUT_VERSION, NONE};

    const PERIOD_NS: u64 = 100_000;
    /// Steps whose command reaches the plant after its period (150 µs): two deadline misses.
    const LATE: [u64; 2] = [500, 1500];

    fn io_ns(k: u64) -> u64 {
        if LATE.contains(&k) {
            150_000
        } else {
            3_000
        }
    }

    /// A realtime run of 2001 states with known latencies and estimates 10 % off the truth.
    fn fed() -> Recorder {
        let scenario = Scenario::builtin("paper-adaptive").unwrap();
        let (j, d_plus) = (scenario.plant().j, scenario.amplifier().d_plus_v);
        let mut rec = Recorder::new(&scenario, 10);
        rec.set_realtime(true);
        let t0 = 1_000_000_000u64;
        for k in 0..=2000u64 {
            let publish = t0 + k * PERIOD_NS;
            let state = StateSample {
                seq: k,
                t_sim_s: k as f64 * 1e-4,
                cmd_seq_applied: if k == 0 { NONE } else { k - 1 },
                t_deadline_ns: publish - 5_000,
                t_wake_ns: publish - 2_000,
                t_publish_ns: publish,
                t_cmd_rx_ns: if k == 0 { NONE } else { publish - PERIOD_NS + io_ns(k - 1) },
                u_applied_v: if k == 0 { 0.0 } else { 0.25 },
                layout_version: LAYOUT_VERSION,
                ..StateSample::zeroed()
            };
            rec.on_state(&state);
            let cmd = CommandSample {
                seq: k,
                t_sim_s: state.t_sim_s,
                u_v: 0.25,
                j_hat: 1.1 * j,
                d_plus_hat_v: 0.9 * d_plus,
                t_state_rx_ns: publish + 1_000,
                t_publish_ns: publish + 1_500,
                layout_version: LAYOUT_VERSION,
                ..CommandSample::zeroed()
            };
            rec.on_command(&cmd);
        }
        rec
    }

    fn line_of<'a>(page: &'a str, label: &str) -> &'a str {
        page.lines()
            .find(|l| l.contains(label))
            .unwrap_or_else(|| panic!("no line with {label:?} in\n{page}"))
    }

    fn cells(line: &str) -> Vec<&str> {
        line.split(|c: char| c.is_whitespace() || c == '│').filter(|c| !c.is_empty()).collect()
    }

    #[test]
    fn the_page_shows_the_recorded_percentiles_counters_and_estimates() {
        let rec = fed();
        let frame = LiveFrame::of(&rec, "realtime", 0.2, Phase::Running);
        let page = page_text(&frame, 120, page_height());
        for label in ["latency percentiles", "tracking", "estimates", "faults", "p99.99", "at step"] {
            assert!(page.contains(label), "{label:?} missing:\n{page}");
        }
        assert!(line_of(&page, "servo-loop").contains("paper-adaptive · realtime · running"), "{page}");
        assert!(line_of(&page, "servo-loop").contains("step 2000 · period 100 µs"), "{page}");
        // io_latency (not of step 0, start-up): 1997 samples of 3 µs and two of 150 µs, the
        // first at step 500.
        let io = cells(line_of(&page, "io_latency"));
        assert_eq!(io, ["io_latency", "1999", "3.00", "3.00", "3.00", "150", "150", "150", "500"], "{page}");
        // The third leg of the same samples: io − (ctrl 1 µs + compute 0.5 µs), worst at 500.
        let cmd = cells(line_of(&page, "cmd_latency"));
        assert_eq!(
            cmd,
            ["cmd_latency", "1999", "1.50", "1.50", "1.50", "148", "148", "148", "500"],
            "{page}"
        );
        let compute = cells(line_of(&page, "compute"));
        assert_eq!(&compute[..3], ["compute", "2000", "0.50"], "{page}");
        assert_eq!(cells(line_of(&page, "deadline misses")).last(), Some(&"2"), "{page}");
        assert_eq!(cells(line_of(&page, "lost samples")).last(), Some(&"0"), "{page}");
        // Ĵ 10 % above the truth, d̂₊ 10 % below.
        assert!(line_of(&page, "Ĵ").contains("+10.0 %"), "{page}");
        assert!(line_of(&page, "d̂₊").contains("-10.0 %"), "{page}");
        assert!(line_of(&page, "u now").contains("0.2500"), "{page}");
        // The sparkline's title carries the worst io_latency of the last bins.
        assert!(page.contains("max 150 µs"), "{page}");
    }

    #[test]
    fn before_any_state_and_on_a_small_terminal_the_page_still_draws() {
        let scenario = Scenario::builtin("paper-pd").unwrap();
        let rec = Recorder::new(&scenario, 10);
        let frame = LiveFrame::of(&rec, "lockstep", 0.0, Phase::Waiting);
        let page = page_text(&frame, 120, page_height());
        assert!(line_of(&page, "servo-loop").contains("waiting for the driver"), "{page}");
        assert!(line_of(&page, "io_latency").contains(" 0 "), "{page}");
        assert!(page.contains("no command yet"), "{page}");
        // Far too small: whatever fits, no panic.
        let tiny = page_text(&frame, 20, 5);
        assert_eq!(tiny.lines().count(), 5);
    }
}
