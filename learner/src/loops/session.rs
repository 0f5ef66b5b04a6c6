//! One training session: everything the serial and the distributed loop share around their own
//! work — the control thread (signals, checkpoint timer), the run's metrics files, the summary,
//! the wall and rate clocks, the progress line, the evaluation book, the stop conditions, and the
//! wrap-up (rows still waiting, final checkpoint, `summary.json`).
//!
//! A loop calls [`Session::end_epoch`] when an epoch's training is done, opens its evaluation
//! ([`Session::open_eval`]), hands evaluation episodes to [`Session::record_eval`] as they come,
//! asks [`Session::stop_reason`] between steps, and ends with [`Session::finish`].

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use erher_common::config::Config;
use erher_common::cpu::this_cpu;
use erher_common::wire::PolicySnapshot;
use erher_common::{Episode, EvalTag};
use tracing::{info, warn};

use crate::loops::control::Control;
use crate::loops::evaluation::{EvalBook, EvalResult, Recorded};
use crate::run::checkpoint::{self, LoopState, RngState};
use crate::run::metrics::{MetricsWriter, RateClock};
use crate::run::progress::{Progress, ProgressMode};
use crate::run::row::MetricsRow;
pub(crate) use crate::run::rundir::StopReason;
use crate::run::rundir::Summary;
use crate::trainer::Trainer;

/// Options both loops take beyond the config.
#[derive(Debug, Clone, Copy, Default)]
pub struct SessionOptions {
    /// Stop at the first complete evaluation whose success reaches this.
    pub target_success: Option<f64>,
    pub progress: ProgressMode,
}

/// What a session holds while a loop trains.
#[derive(Debug)]
pub(crate) struct Session<'a> {
    cfg: &'a Config,
    run_dir: &'a Path,
    control: Control,
    metrics: MetricsWriter,
    pub(crate) summary: Summary,
    start: Instant,
    wall_offset: f64,
    clock: RateClock,
    progress: Progress,
    book: EvalBook,
    target: Option<f64>,
    target_reached: bool,
    solved: Solved,
    /// The next epoch (rows of all earlier ones are written or waiting in the book).
    pub(crate) epoch: u64,
    checkpoint_pending: bool,
    /// Cycles of `epoch` done when the run stops mid-epoch (see [`Session::pause_mid_epoch`]).
    cycle: u32,
    /// Evaluation episodes not counted (see [`Recorded`]), by what was wrong.
    pub(crate) eval_refused: u64,
}

impl<'a> Session<'a> {
    /// Starts the control thread and opens the run's metrics (dropping rows a crash left after
    /// the checkpoint being resumed).
    pub(crate) fn start(
        cfg: &'a Config,
        run_dir: &'a Path,
        trainer: &Trainer,
        resumed: Option<&LoopState>,
        opts: SessionOptions,
    ) -> anyhow::Result<Self> {
        let control = Control::start(Duration::from_secs_f64(cfg.checkpoint.every_minutes * 60.0))?;
        let epoch = resumed.map_or(0, |l| l.epoch);
        let metrics = MetricsWriter::open_from(run_dir, epoch)
            .with_context(|| format!("{}: cannot write metrics", run_dir.display()))?;
        let mut summary = resumed.map_or_else(|| Summary::new(cfg), |l| l.summary.clone());
        summary.precision = Some(trainer.precision.precision);
        summary.cpu = Some(this_cpu().describe());
        Ok(Session {
            cfg,
            run_dir,
            control,
            metrics,
            wall_offset: summary.wall_secs,
            summary,
            start: Instant::now(),
            clock: RateClock::new(trainer.counters().episodes, trainer.counters().updates),
            progress: Progress::new(opts.progress, cfg.budget.env_steps, trainer.counters().env_steps),
            book: EvalBook::new(cfg.train.eval_episodes as u32),
            target: opts.target_success,
            target_reached: false,
            solved: Solved::new(cfg.budget.solved),
            epoch,
            checkpoint_pending: false,
            cycle: 0,
            eval_refused: 0,
        })
    }

    /// A signal arrived: true as soon as it has (the loops check it between updates too).
    #[cfg(any(feature = "env", test))] // the serial loop's
    pub(crate) fn stop_requested(&self) -> bool {
        self.control.stop_requested()
    }

    /// The run stops after `cycle` cycles of the current epoch, without ending it: the final
    /// checkpoint records the position and a resumed run finishes the same epoch (the serial
    /// loop on a signal), so the curve does not get a partial epoch.
    #[cfg(any(feature = "env", test))] // the serial loop's
    pub(crate) fn pause_mid_epoch(&mut self, cycle: u32) {
        self.cycle = cycle;
    }

    /// Wall seconds of the run (a resumed run continues from its checkpoint's).
    pub(crate) fn wall(&self) -> f64 {
        self.wall_offset + self.start.elapsed().as_secs_f64()
    }

    /// Why the run should stop now, if it should: a signal, a used-up budget, or the target.
    pub(crate) fn stop_reason(&self, t: &Trainer) -> Option<StopReason> {
        let (b, c) = (&self.cfg.budget, &t.counters());
        if self.control.stop_requested() {
            Some(StopReason::Signal)
        } else if self.target_reached {
            Some(StopReason::TargetSuccess)
        } else if self.solved.reached() {
            Some(StopReason::Solved)
        } else if b.env_steps.is_some_and(|n| c.env_steps >= n) {
            Some(StopReason::EnvStepsBudget)
        } else if b.episodes.is_some_and(|n| c.episodes >= n) {
            Some(StopReason::EpisodesBudget)
        } else if b.wall_secs.is_some_and(|s| self.wall() >= s) {
            Some(StopReason::WallTimeBudget)
        } else {
            None
        }
    }

    /// Moves the progress line (cheap).
    pub(crate) fn tick(&self, env_steps: u64) {
        self.progress.tick(env_steps);
    }

    /// Ends the current epoch: its row (training figures, no evaluation yet). The caller opens
    /// its evaluation next.
    pub(crate) fn end_epoch(&mut self, t: &mut Trainer, policy_lag: Option<f64>) -> MetricsRow {
        let w = t.take_window();
        let rates = self.clock.lap(t.counters().episodes, t.counters().updates);
        let row = MetricsRow::from_window(self.epoch, self.wall(), t, &w, rates, policy_lag);
        self.epoch += 1;
        row
    }

    /// Opens the evaluation of `row`'s epoch, of the weights version `version` published at its
    /// end, run in this process (the serial loop).
    #[cfg(any(feature = "env", test))] // the serial loop's
    pub(crate) fn open_eval(&mut self, row: MetricsRow, version: u64) {
        self.open(row, version, None);
    }

    /// Opens the evaluation of `row`'s epoch for actors to run: `policy` is the weights of
    /// `version`, which the weights messages carry until the evaluation is complete.
    pub(crate) fn open_eval_for_actors(&mut self, row: MetricsRow, version: u64, policy: PolicySnapshot) {
        self.open(row, version, Some(policy));
    }

    fn open(&mut self, row: MetricsRow, version: u64, policy: Option<PolicySnapshot>) {
        if let Some(given_up) = self.book.open(row, version, policy) {
            warn!(
                epoch = given_up.epoch,
                arrived = given_up.eval_episodes,
                "evaluations pile up (actors far behind): writing the oldest incomplete"
            );
            self.write_row(&given_up);
        }
    }

    /// Counts a finished evaluation episode and writes the rows it completes.
    pub(crate) fn record_eval(&mut self, t: &mut Trainer, ep: &Episode, tag: EvalTag) -> Recorded {
        let result = EvalResult { success: ep.final_success(), final_distance: ep.final_distance() };
        let r = self.book.record(tag, ep.meta.policy_version, result);
        match r {
            Recorded::Accepted { complete } => {
                t.count_eval_episode();
                if complete {
                    for row in self.book.pop_complete() {
                        self.write_row(&row);
                    }
                }
            }
            other => {
                self.eval_refused += 1;
                tracing::debug!(
                    epoch = tag.epoch,
                    index = tag.index,
                    actor = ep.meta.actor_id,
                    ?other,
                    "evaluation episode not counted"
                );
            }
        }
        r
    }

    /// The open evaluation requests, for the weights message.
    pub(crate) fn eval_requests(&self) -> Vec<erher_common::wire::EvalRequest> {
        self.book.requests()
    }

    /// `(episodes, done)` of each open evaluation (no policy copies).
    pub(crate) fn eval_work_left(&self) -> impl Iterator<Item = (u32, u64)> + '_ {
        self.book.work_left()
    }

    /// Evaluations still running.
    pub(crate) fn evals_open(&self) -> usize {
        self.book.len()
    }

    fn write_row(&mut self, row: &MetricsRow) {
        self.metrics.write_logged(row);
        self.progress.on_row(row);
        self.summary.observe_row(row);
        let fmt = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |x| format!("{x:.3}"));
        info!(
            epoch = row.epoch,
            env_steps = row.env_steps,
            eval = %fmt(row.eval_success),
            eval_episodes = row.eval_episodes,
            eval_version = row.eval_version.unwrap_or(0),
            complete = row.eval_complete,
            train = %fmt(row.train_success),
            updates = row.updates,
            eps_per_sec = format!("{:.1}", row.episodes_per_sec),
            upd_per_sec = format!("{:.1}", row.updates_per_sec),
            lag = %fmt(row.policy_lag),
            "epoch"
        );
        if let (Some(target), Some(s)) = (self.target, row.eval_success)
            && row.eval_complete
            && s >= target
        {
            self.target_reached = true;
        }
        if self.solved.observe(row.eval_complete.then_some(row.eval_success).flatten())
            && let Some(sv) = self.cfg.budget.solved
        {
            info!(
                env_steps = row.env_steps,
                "solved: eval success >= {} in {} epochs in a row; stopping (budget.solved)", sv.success, sv.epochs
            );
        }
    }

    /// Writes a checkpoint when the timer asked for one and no evaluation is waiting for its
    /// episodes (a checkpoint holds whole epochs: every row before it is written).
    pub(crate) fn checkpoint_if_due(&mut self, t: &Trainer, extra_rngs: &[RngState]) {
        self.checkpoint_pending |= self.control.take_checkpoint_due();
        if self.checkpoint_pending && self.book.is_empty() {
            self.checkpoint_pending = false;
            self.save(t, extra_rngs);
        }
    }

    fn save(&mut self, t: &Trainer, extra_rngs: &[RngState]) -> bool {
        self.summary.wall_secs = self.wall();
        let ls = LoopState {
            epoch: self.epoch,
            cycle: self.cycle,
            summary: self.summary.clone(),
            extra_rngs: extra_rngs.to_vec(),
        };
        checkpoint::save_logged(t, &ls, self.run_dir)
    }

    /// Writes the rows still waiting (marked incomplete), the final checkpoint and
    /// `summary.json`; returns the summary and whether the final checkpoint (with the policy
    /// export) was written.
    pub(crate) fn finish(
        mut self,
        t: &Trainer,
        reason: StopReason,
        extra_rngs: &[RngState],
    ) -> anyhow::Result<Finished> {
        for row in self.book.drain() {
            if !row.eval_complete {
                warn!(epoch = row.epoch, arrived = row.eval_episodes, "run stopped before this evaluation completed");
            }
            self.write_row(&row);
        }
        if let Err(e) = self.metrics.retry() {
            tracing::error!("{e}");
        }
        let saved = self.save(t, extra_rngs);
        let wall = self.wall();
        let summary_error = self.summary.finish(t.counters(), wall, reason, self.run_dir).err();
        Ok(Finished { summary: self.summary, final_checkpoint_written: saved, summary_error })
    }
}

/// Counts complete evaluations in a row at or above `budget.solved.success`. Rows arrive in epoch
/// order; an incomplete evaluation breaks the run. A resumed run counts from its resume.
#[derive(Debug, Clone, Copy)]
struct Solved {
    rule: Option<erher_common::config::SolvedConfig>,
    in_a_row: u32,
}

impl Solved {
    fn new(rule: Option<erher_common::config::SolvedConfig>) -> Self {
        Solved { rule, in_a_row: 0 }
    }

    /// Takes the next row's complete evaluation (`None`: incomplete or missing); true when this
    /// row makes the run solved.
    fn observe(&mut self, eval: Option<f64>) -> bool {
        let Some(rule) = self.rule else { return false };
        let was = self.reached();
        self.in_a_row = match eval {
            Some(s) if s >= rule.success => self.in_a_row.saturating_add(1),
            _ => 0,
        };
        !was && self.reached()
    }

    fn reached(&self) -> bool {
        self.rule.is_some_and(|r| self.in_a_row >= r.epochs)
    }
}

/// What [`Session::finish`] leaves: the summary, and whether the final checkpoint was written.
#[derive(Debug)]
pub(crate) struct Finished {
    pub(crate) summary: Summary,
    pub(crate) final_checkpoint_written: bool,
    /// Why `summary.json` could not be written, if it could not.
    pub(crate) summary_error: Option<anyhow::Error>,
}

impl Finished {
    /// The summary, or an error when the final checkpoint (or the policy export beside it)
    /// could not be written: the run then exits non-zero with that as its last line, since what
    /// it learned since its last good checkpoint is not on disk (the log names the cause, e.g. a
    /// full disk).
    pub(crate) fn into_result(self, run_dir: &Path) -> anyhow::Result<Summary> {
        let also = self.summary_error.as_ref().map_or_else(String::new, |e| format!("; summary.json neither: {e:#}"));
        if !self.final_checkpoint_written {
            anyhow::bail!(
                "{}: the final checkpoint or policy export could not be written (see the checkpoint error above); \
                 the run stopped at {} env steps but only its last good checkpoint is on disk{also}",
                run_dir.display(),
                self.summary.env_steps
            )
        }
        match self.summary_error {
            Some(e) => Err(e),
            None => Ok(self.summary),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn solved_needs_its_epochs_in_a_row_of_complete_evaluations() {
        let rule = erher_common::config::SolvedConfig { success: 0.95, epochs: 3 };
        let mut s = Solved::new(Some(rule));
        let seen: Vec<bool> =
            [Some(1.0), Some(0.95), None, Some(1.0), Some(0.96), Some(0.9), Some(1.0), Some(1.0), Some(1.0), Some(1.0)]
                .iter()
                .map(|e| s.observe(*e))
                .collect();
        // An incomplete row (None) and a 0.9 break the run; the third of 1.0, 1.0, 1.0 solves it, once.
        assert_eq!(seen, [false, false, false, false, false, false, false, false, true, false]);
        assert!(s.reached());
        let mut off = Solved::new(None);
        assert!(!off.observe(Some(1.0)) && !off.reached());
    }
}
