//! The learner's side of evaluation (protocol in [`erher_common::eval`]): one evaluation per
//! epoch, of the weights published at its end; results collected by episode index; metrics rows
//! released strictly in epoch order, each once its evaluation is complete.
//!
//! An [`EvalBook`] holds the open evaluations (at most [`MAX_EVALS`], each with the weights it
//! evaluates, which every weights message repeats) and the metrics row waiting for each. A row is
//! never written with a partial count silently: at stop the remaining rows are written with what
//! arrived and `eval_complete = false`, and if evaluations pile up beyond [`MAX_EVALS`] (actors
//! far behind) the oldest is given up the same way, with a warning.

use std::collections::VecDeque;

use erher_common::EvalTag;
use erher_common::eval::mark;
use erher_common::wire::{EvalRequest, MAX_EVALS, PolicySnapshot};

use crate::run::row::MetricsRow;

/// What one evaluation episode showed.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct EvalResult {
    pub(crate) success: bool,
    pub(crate) final_distance: f64,
}

/// What became of a recorded evaluation episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Recorded {
    /// Counted; `complete` if it was the evaluation's last missing episode.
    Accepted { complete: bool },
    /// That index already arrived (two actors ran it, or a restarted one ran it again).
    Duplicate,
    /// No open evaluation of that epoch (it completed, was given up, or never existed).
    Unknown,
    /// Made with other weights than the evaluation's.
    WrongVersion { expected: u64 },
    /// An index beyond the evaluation's episodes.
    OutOfRange,
}

#[derive(Debug)]
struct OpenEval {
    version: u64,
    /// The evaluated weights, for actors to run (none when the loop evaluates in-process).
    policy: Option<PolicySnapshot>,
    results: Vec<Option<EvalResult>>,
    done: u64,
    row: MetricsRow,
}

impl OpenEval {
    fn complete(&self) -> bool {
        self.results.iter().all(Option::is_some)
    }

    /// The row with the evaluation's figures over what arrived.
    fn into_row(self) -> MetricsRow {
        let complete = self.complete();
        let got: Vec<EvalResult> = self.results.into_iter().flatten().collect();
        let n = got.len();
        let mut row = self.row;
        row.eval_episodes = n as u64;
        row.eval_version = Some(self.version);
        row.eval_complete = complete;
        if n > 0 {
            row.eval_success = Some(got.iter().filter(|r| r.success).count() as f64 / n as f64);
            row.eval_final_distance = Some(got.iter().map(|r| r.final_distance).sum::<f64>() / n as f64);
        }
        row
    }
}

/// Open evaluations and the rows waiting for them, oldest first.
#[derive(Debug)]
pub(crate) struct EvalBook {
    episodes: u32,
    open: VecDeque<OpenEval>,
}

impl EvalBook {
    /// A book for evaluations of `episodes` episodes (1..=64, validated with the config).
    pub(crate) fn new(episodes: u32) -> Self {
        EvalBook { episodes: episodes.max(1), open: VecDeque::new() }
    }

    /// Opens the evaluation of `row.epoch`'s final weights (`version`; `policy`, when actors run
    /// it). Returns the oldest row, given up incomplete, if [`MAX_EVALS`] were already open.
    pub(crate) fn open(&mut self, row: MetricsRow, version: u64, policy: Option<PolicySnapshot>) -> Option<MetricsRow> {
        let given_up = (self.open.len() >= MAX_EVALS).then(|| self.open.pop_front()).flatten().map(OpenEval::into_row);
        self.open.push_back(OpenEval { version, policy, results: vec![None; self.episodes as usize], done: 0, row });
        given_up
    }

    /// Counts one evaluation episode of `version`'s weights.
    pub(crate) fn record(&mut self, tag: EvalTag, version: u64, result: EvalResult) -> Recorded {
        let Some(e) = self.open.iter_mut().find(|e| e.row.epoch == tag.epoch) else { return Recorded::Unknown };
        if e.version != version {
            return Recorded::WrongVersion { expected: e.version };
        }
        let Some(slot) = e.results.get_mut(tag.index as usize) else { return Recorded::OutOfRange };
        if slot.is_some() {
            return Recorded::Duplicate;
        }
        *slot = Some(result);
        e.done = mark(e.done, tag.index);
        Recorded::Accepted { complete: e.complete() }
    }

    /// The rows at the front whose evaluations are complete, in epoch order (a complete
    /// evaluation behind an incomplete one waits).
    pub(crate) fn pop_complete(&mut self) -> Vec<MetricsRow> {
        let mut rows = Vec::new();
        while self.open.front().is_some_and(OpenEval::complete) {
            if let Some(e) = self.open.pop_front() {
                rows.push(e.into_row());
            }
        }
        rows
    }

    /// Every remaining row, in order, with what arrived (`eval_complete = false` unless complete).
    pub(crate) fn drain(&mut self) -> Vec<MetricsRow> {
        self.open.drain(..).map(OpenEval::into_row).collect()
    }

    /// The open evaluations actors run, as the weights message carries them.
    pub(crate) fn requests(&self) -> Vec<EvalRequest> {
        self.open
            .iter()
            .filter_map(|e| {
                let policy = e.policy.clone()?;
                Some(EvalRequest {
                    epoch: e.row.epoch,
                    version: e.version,
                    episodes: self.episodes,
                    done: e.done,
                    policy,
                })
            })
            .collect()
    }

    /// `(episodes, done)` of each open evaluation: what [`Self::requests`] says of the work left,
    /// without copying their policies.
    pub(crate) fn work_left(&self) -> impl Iterator<Item = (u32, u64)> + '_ {
        self.open.iter().filter(|e| e.policy.is_some()).map(|e| (self.episodes, e.done))
    }

    pub(crate) fn is_empty(&self) -> bool {
        self.open.is_empty()
    }

    /// Open evaluations.
    pub(crate) fn len(&self) -> usize {
        self.open.len()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn row(epoch: u64) -> MetricsRow {
        MetricsRow { epoch, env_steps: 1000 * (epoch + 1), ..MetricsRow::default() }
    }

    fn ok(success: bool) -> EvalResult {
        EvalResult { success, final_distance: if success { 0.01 } else { 0.2 } }
    }

    fn tag(epoch: u64, index: u32) -> EvalTag {
        EvalTag { epoch, index }
    }

    #[test]
    fn rows_are_released_in_epoch_order_once_complete() {
        let mut b = EvalBook::new(2);
        assert!(b.open(row(0), 10, Some(PolicySnapshot::default())).is_none());
        assert!(b.open(row(1), 11, Some(PolicySnapshot::default())).is_none());
        // Epoch 1 completes first: it waits behind epoch 0.
        assert_eq!(b.record(tag(1, 0), 11, ok(true)), Recorded::Accepted { complete: false });
        assert_eq!(b.record(tag(1, 1), 11, ok(true)), Recorded::Accepted { complete: true });
        assert!(b.pop_complete().is_empty());
        assert_eq!(b.record(tag(0, 1), 10, ok(false)), Recorded::Accepted { complete: false });
        assert_eq!(b.record(tag(0, 0), 10, ok(true)), Recorded::Accepted { complete: true });
        let rows = b.pop_complete();
        let got: Vec<_> =
            rows.iter().map(|r| (r.epoch, r.eval_episodes, r.eval_success, r.eval_version, r.eval_complete)).collect();
        assert_eq!(got, [(0, 2, Some(0.5), Some(10), true), (1, 2, Some(1.0), Some(11), true)]);
        assert!((rows[0].eval_final_distance.unwrap_or(0.0) - 0.105).abs() < 1e-12);
        assert!(b.is_empty());
    }

    #[test]
    fn wrong_duplicate_unknown_and_out_of_range_episodes_are_not_counted() {
        let mut b = EvalBook::new(3);
        b.open(row(4), 7, Some(PolicySnapshot::default()));
        assert_eq!(b.record(tag(4, 0), 6, ok(true)), Recorded::WrongVersion { expected: 7 });
        assert_eq!(b.record(tag(5, 0), 7, ok(true)), Recorded::Unknown);
        assert_eq!(b.record(tag(4, 3), 7, ok(true)), Recorded::OutOfRange);
        assert_eq!(b.record(tag(4, 2), 7, ok(true)), Recorded::Accepted { complete: false });
        assert_eq!(b.record(tag(4, 2), 7, ok(false)), Recorded::Duplicate);
        let r = b.requests();
        assert_eq!((r.len(), r[0].epoch, r[0].version, r[0].episodes, r[0].done), (1, 4, 7, 3, 0b100));
        // At stop the row is written with what arrived, marked incomplete.
        let rows = b.drain();
        assert_eq!((rows[0].eval_episodes, rows[0].eval_success, rows[0].eval_complete), (1, Some(1.0), false));
    }

    #[test]
    fn beyond_the_limit_the_oldest_evaluation_is_given_up_incomplete() {
        let mut b = EvalBook::new(1);
        for e in 0..MAX_EVALS as u64 {
            assert!(b.open(row(e), e, Some(PolicySnapshot::default())).is_none());
        }
        let given_up = b.open(row(99), 99, Some(PolicySnapshot::default())).expect("oldest given up");
        assert_eq!(
            (given_up.epoch, given_up.eval_episodes, given_up.eval_complete, given_up.eval_success),
            (0, 0, false, None)
        );
        assert_eq!(b.len(), MAX_EVALS);
        assert_eq!(b.record(tag(0, 0), 0, ok(true)), Recorded::Unknown);
    }

    #[test]
    fn an_in_process_evaluation_is_not_asked_of_actors() {
        let mut b = EvalBook::new(2);
        b.open(row(0), 3, None);
        assert_eq!((b.len(), b.requests().len(), b.work_left().count()), (1, 0, 0));
        b.open(row(1), 4, Some(PolicySnapshot::default()));
        let asked: Vec<_> = b.requests().iter().map(|r| (r.epoch, r.version)).collect();
        assert_eq!((asked, b.work_left().count()), (vec![(1, 4)], 1));
        assert_eq!(
            b.record(EvalTag { epoch: 0, index: 1 }, 3, EvalResult { success: true, final_distance: 0.0 }),
            Recorded::Accepted { complete: false }
        );
    }
}
