//! Which learner an actor follows: the owner of the run's run-id lock.

use std::time::{Duration, Instant};

use erher_common::owner;
use erher_common::transport::{TransportError, WeightsSubscriber};
use erher_common::wire::WeightsMsg;

/// Which learner this actor follows: the one that owns the run's run-id lock (see
/// [`erher_common::owner`]). Weights of any other learner are ignored and counted; a new owner
/// (a resumed run) is adopted when its lock names it, not because its weights came last.
#[derive(Debug, Default)]
pub(super) struct Follow {
    run_id: Option<String>,
    adopted: Option<u64>,
    /// Learners refused lately (the lock is read again for them after [`RECHECK`]).
    refused: std::collections::HashMap<u64, Instant>,
    pub(super) ignored: u64,
}

/// How long a refused learner stays refused before the owner lock is read again for it.
const RECHECK: Duration = Duration::from_secs(2);

impl Follow {
    pub(super) fn new(run_id: Option<String>) -> Self {
        Follow { run_id, ..Follow::default() }
    }

    /// Whether to take weights published by learner `learner`.
    fn accepts(&mut self, learner: u64) -> bool {
        let Some(run_id) = &self.run_id else { return true };
        if self.adopted == Some(learner) {
            return true;
        }
        if self.refused.get(&learner).is_some_and(|t| t.elapsed() < RECHECK) {
            self.ignored += 1;
            return false;
        }
        match owner::run_owner(run_id) {
            Some(rec) if rec.learner == Some(learner) => {
                tracing::info!(
                    learner = format!("{learner:016x}"),
                    pid = rec.pid,
                    "following the learner that owns the run"
                );
                self.adopted = Some(learner);
                true
            }
            Some(rec) => {
                if self.refused.len() > 64 {
                    self.refused.clear();
                }
                self.refused.insert(learner, Instant::now());
                self.ignored += 1;
                tracing::warn!(
                    learner = format!("{learner:016x}"),
                    owner = rec.learner.map(|l| format!("{l:016x}")),
                    owner_pid = rec.pid,
                    ignored = self.ignored,
                    "weights from a learner that does not own the run: ignored"
                );
                false
            }
            None => {
                tracing::warn!(learner = format!("{learner:016x}"), "no live learner owns the run; following this one");
                self.adopted = Some(learner);
                true
            }
        }
    }

    /// The newest weights of the followed learner, waiting up to `wait` (`None`: not at all).
    pub(super) fn latest(
        &mut self,
        weights: &mut dyn WeightsSubscriber,
        wait: Option<Duration>,
    ) -> Result<Option<WeightsMsg>, TransportError> {
        let msg = match wait {
            Some(t) => weights.wait_latest(t)?,
            None => weights.latest()?,
        };
        Ok(msg.filter(|m| self.accepts(m.learner)))
    }
}
