//! The live progress line on the terminal: env steps against the budget, the latest success
//! rates and throughput, redrawn in place (indicatif) while training.
//!
//! Shown when stderr is a terminal (`--progress auto`, the default) or never (`--progress
//! never`), and cleared when training ends (the summary follows); logs and metrics files are the
//! same either way. While a bar is up, tracing lines go through [`ProgressStderr`], which lifts
//! the bar, prints the line above it and redraws it, so logs and the bar never tear each other.
//!
//! [`status_line`] is pure and tested; [`Progress`] holds the bar.

use std::io::Write;
use std::sync::{Mutex, PoisonError};
use std::time::Duration;

use indicatif::{ProgressBar, ProgressDrawTarget, ProgressStyle};

use crate::run::row::MetricsRow;

/// When to draw the progress line.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum ProgressMode {
    /// When stderr is a terminal.
    #[default]
    Auto,
    /// Never (logs only).
    Never,
}

/// The bar tracing output must draw around, if one is up.
static ACTIVE: Mutex<Option<ProgressBar>> = Mutex::new(None);

/// One line of what the latest metrics row says.
pub(crate) fn status_line(row: &MetricsRow) -> String {
    let rate = |x: Option<f64>| x.map_or_else(|| "–".to_string(), |v| format!("{v:.2}"));
    let mut s = format!(
        "epoch {} · eval {} · train {} · {:.1} ep/s · {:.1} upd/s",
        row.epoch,
        rate(row.eval_success),
        rate(row.train_success),
        row.episodes_per_sec,
        row.updates_per_sec
    );
    if let Some(lag) = row.policy_lag {
        s.push_str(&format!(" · lag {lag:.1}"));
    }
    if let Some(t) = row.threshold {
        s.push_str(&format!(" · thr {t:.3}"));
    }
    s
}

/// The progress bar of one training run (hidden when not drawing).
#[derive(Debug)]
pub(crate) struct Progress {
    bar: ProgressBar,
}

impl Progress {
    /// A bar over `budget_steps` env steps (a spinner without a step budget), drawn per `mode`.
    pub(crate) fn new(mode: ProgressMode, budget_steps: Option<u64>, start_steps: u64) -> Self {
        let draw = mode == ProgressMode::Auto && std::io::IsTerminal::is_terminal(&std::io::stderr());
        let target = if draw { ProgressDrawTarget::stderr_with_hz(4) } else { ProgressDrawTarget::hidden() };
        Self::with_target(target, budget_steps, start_steps)
    }

    /// A bar drawn to `target` (tests use a hidden one).
    pub(crate) fn with_target(target: ProgressDrawTarget, budget_steps: Option<u64>, start_steps: u64) -> Self {
        let bar = match budget_steps {
            Some(n) => ProgressBar::with_draw_target(Some(n), target).with_style(
                ProgressStyle::with_template(
                    "[{elapsed_precise}] {wide_bar} {human_pos}/{human_len} steps, eta {eta} · {msg}",
                )
                .unwrap_or_else(|_| ProgressStyle::default_bar()),
            ),
            None => ProgressBar::with_draw_target(None, target).with_style(
                ProgressStyle::with_template("{spinner} [{elapsed_precise}] {human_pos} steps · {msg}")
                    .unwrap_or_else(|_| ProgressStyle::default_spinner()),
            ),
        };
        bar.set_position(start_steps);
        bar.set_message("waiting for the first epoch");
        if !bar.is_hidden() {
            bar.enable_steady_tick(Duration::from_millis(250));
            *ACTIVE.lock().unwrap_or_else(PoisonError::into_inner) = Some(bar.clone());
        }
        Self { bar }
    }

    /// Moves the bar to `env_steps` (cheap: call it as often as you like).
    pub(crate) fn tick(&self, env_steps: u64) {
        self.bar.set_position(env_steps);
    }

    /// Shows a new metrics row.
    pub(crate) fn on_row(&self, row: &MetricsRow) {
        self.bar.set_position(row.env_steps);
        self.bar.set_message(status_line(row));
    }

    #[cfg(test)]
    /// The bar's current message and position.
    pub(crate) fn state(&self) -> (String, u64) {
        (self.bar.message(), self.bar.position())
    }
}

impl Drop for Progress {
    fn drop(&mut self) {
        // One run (so one drawn bar) per process: a drawn bar is the registered one.
        if !self.bar.is_hidden() {
            *ACTIVE.lock().unwrap_or_else(PoisonError::into_inner) = None;
        }
        self.bar.finish_and_clear();
    }
}

/// Tracing's stderr writer: one buffered event per writer, printed around the progress bar.
#[derive(Debug, Default)]
pub(crate) struct ProgressStderr {
    buf: Vec<u8>,
}

impl Write for ProgressStderr {
    fn write(&mut self, data: &[u8]) -> std::io::Result<usize> {
        self.buf.extend_from_slice(data);
        Ok(data.len())
    }

    fn flush(&mut self) -> std::io::Result<()> {
        Ok(())
    }
}

impl Drop for ProgressStderr {
    fn drop(&mut self) {
        let bar = ACTIVE.lock().unwrap_or_else(PoisonError::into_inner).clone();
        let out = |buf: &[u8]| {
            let _ = std::io::stderr().lock().write_all(buf);
        };
        match bar {
            Some(b) => b.suspend(|| out(&self.buf)),
            None => out(&self.buf),
        }
    }
}

/// `MakeWriter` for [`ProgressStderr`].
pub(crate) fn progress_stderr() -> ProgressStderr {
    ProgressStderr::default()
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn row() -> MetricsRow {
        MetricsRow {
            epoch: 7,
            env_steps: 8000,
            eval_success: Some(0.9),
            train_success: Some(0.6),
            episodes_per_sec: 41.04,
            updates_per_sec: 62.54,
            policy_lag: Some(0.3),
            threshold: Some(0.3),
            ..MetricsRow::default()
        }
    }

    #[test]
    fn the_status_line_shows_success_rates_and_throughput() {
        assert_eq!(
            status_line(&row()),
            "epoch 7 · eval 0.90 · train 0.60 · 41.0 ep/s · 62.5 upd/s · lag 0.3 · thr 0.300"
        );
        let serial = MetricsRow { eval_success: None, policy_lag: None, threshold: None, ..row() };
        assert_eq!(status_line(&serial), "epoch 7 · eval – · train 0.60 · 41.0 ep/s · 62.5 upd/s");
    }

    #[test]
    fn the_bar_follows_steps_and_rows() {
        let p = Progress::with_target(ProgressDrawTarget::hidden(), Some(50_000), 1000);
        assert_eq!(p.state(), ("waiting for the first epoch".to_string(), 1000));
        p.tick(1500);
        assert_eq!(p.state().1, 1500);
        p.on_row(&row());
        assert_eq!(p.state(), (status_line(&row()), 8000));
        // A hidden bar is never registered for tracing to draw around.
        assert!(ACTIVE.lock().unwrap().is_none());
    }
}
