//! What an episode must be before the learner uses it, beyond what the wire format checks: the
//! task's episode length and actions within `±max_u`. A wire-valid episode can still be wrong for
//! this run (a foreign or broken publisher); it is refused and counted by reason, and the run
//! goes on — it never reaches the replay buffer, the normalizer or an evaluation.

use std::collections::BTreeMap;

use erher_common::Episode;
use erher_common::config::Config;

/// Why an episode is not admitted.
#[derive(Debug, Clone, Copy, PartialEq, thiserror::Error)]
pub(crate) enum Inadmissible {
    #[error("{got} steps, the task's episodes have {expected}")]
    Length { got: usize, expected: usize },
    #[error("action {value} at index {index} is outside ±{max_u}")]
    ActionRange { index: usize, value: f32, max_u: f64 },
}

impl Inadmissible {
    /// A short stable name, for counters (beside the wire's reasons).
    pub(crate) fn reason(&self) -> &'static str {
        match self {
            Inadmissible::Length { .. } => "length",
            Inadmissible::ActionRange { .. } => "action_range",
        }
    }
}

/// Checks an episode (already wire-valid) against the run.
pub(crate) fn admit(ep: &Episode, cfg: &Config) -> Result<(), Inadmissible> {
    let expected = cfg.task.spec().max_episode_steps;
    if ep.steps() != expected {
        return Err(Inadmissible::Length { got: ep.steps(), expected });
    }
    // Actions are clipped to ±max_u before they are stepped; allow f32 rounding of that bound.
    let max_u = cfg.ddpg.max_u;
    let bound = max_u as f32 * (1.0 + 1e-6);
    if let Some(index) = ep.actions.iter().position(|a| a.abs() > bound) {
        return Err(Inadmissible::ActionRange { index, value: ep.actions[index], max_u });
    }
    Ok(())
}

/// Refusals by reason, and when the last warning was logged (one warning per reason and 10 s).
#[derive(Debug, Default)]
pub(crate) struct Refusals {
    pub(crate) by_reason: BTreeMap<&'static str, u64>,
    last_warned: BTreeMap<&'static str, std::time::Instant>,
}

impl Refusals {
    /// Counts a refusal; logs it at warn unless the same reason was logged in the last 10 s.
    pub(crate) fn count(&mut self, reason: &'static str, actor_id: u32, detail: &dyn std::fmt::Display) {
        let n = self.by_reason.entry(reason).or_insert(0);
        *n += 1;
        let due = self.last_warned.get(reason).is_none_or(|t| t.elapsed() > std::time::Duration::from_secs(10));
        if due {
            tracing::warn!(reason, actor = actor_id, total = *n, "episode refused: {detail}");
            self.last_warned.insert(reason, std::time::Instant::now());
        }
    }

    #[cfg(test)]
    pub(crate) fn total(&self) -> u64 {
        self.by_reason.values().sum()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use erher_common::TaskId;

    fn episode(task: TaskId, steps: usize, action: f32) -> Episode {
        let s = task.spec();
        let mut ep = Episode::with_capacity(task, steps);
        ep.obs = vec![0.0; (steps + 1) * s.obs_dim];
        ep.ag = vec![0.0; (steps + 1) * s.goal_dim];
        ep.goal = vec![0.0; s.goal_dim];
        ep.actions = vec![action; steps * s.act_dim];
        ep.success = vec![0.0; steps];
        ep
    }

    #[test]
    fn only_full_length_episodes_with_actions_in_range_are_admitted() {
        let cfg = Config { task: TaskId::FetchPush, ..Config::default() };
        assert_eq!(admit(&episode(TaskId::FetchPush, 50, 1.0), &cfg), Ok(()));
        assert_eq!(admit(&episode(TaskId::FetchPush, 50, -1.0), &cfg), Ok(()));
        let e = admit(&episode(TaskId::FetchPush, 49, 0.0), &cfg).expect_err("short");
        assert_eq!((e.reason(), e.to_string().as_str()), ("length", "49 steps, the task's episodes have 50"));
        let e = admit(&episode(TaskId::FetchPush, 50, 1.5), &cfg).expect_err("out of range");
        assert_eq!(e.reason(), "action_range");
        let mut refusals = Refusals::default();
        refusals.count(e.reason(), 3, &e);
        refusals.count(e.reason(), 3, &e);
        assert_eq!((refusals.total(), refusals.by_reason["action_range"]), (2, 2));
    }
}
