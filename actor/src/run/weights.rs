//! What an actor holds of the learner's newest weights message: the training policy and its
//! version, the credit of training episodes ([`erher_common::quota`]), and the open evaluations with
//! this process's share of them.

use erher_common::normalizer::NormStats;
use erher_common::policy::ActorPolicy;
use erher_common::quota::Credit;
use erher_common::wire::{EvalRequest, PolicySnapshot, WeightsMsg};

use super::RunError;
use super::setup::ActorSetup;

pub(super) fn stats_of(p: &mut PolicySnapshot) -> (NormStats, NormStats) {
    (
        NormStats { mean: std::mem::take(&mut p.obs_mean), std: std::mem::take(&mut p.obs_std) },
        NormStats { mean: std::mem::take(&mut p.goal_mean), std: std::mem::take(&mut p.goal_std) },
    )
}

/// One evaluation episode to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(super) struct EvalJob {
    pub(super) epoch: u64,
    pub(super) version: u64,
    pub(super) index: u32,
}

/// What the actor holds of the learner's newest weights message: the training policy, its
/// version and quota, and the open evaluation requests with what this process already ran.
pub(super) struct WeightsState {
    pub(super) policy: ActorPolicy,
    pub(super) version: u64,
    pub(super) learner: u64,
    /// Training episodes still allowed before waiting for newer weights.
    pub(super) credit: Credit,
    pub(super) evals: Vec<EvalRequest>,
    pub(super) eval_actors: Vec<u32>,
    /// `(learner, epoch, index)` of the evaluation episodes this process made for open requests.
    pub(super) ran: Vec<(u64, u64, u32)>,
    /// The policy of the evaluation last run, and which `(learner, version)` it holds.
    pub(super) eval_policy: ActorPolicy,
    pub(super) eval_policy_of: Option<(u64, u64)>,
}

impl WeightsState {
    pub(super) fn new(setup: &ActorSetup, first: &mut WeightsMsg) -> Result<Self, RunError> {
        let (o, g) = stats_of(&mut first.policy);
        let policy = ActorPolicy::new(
            setup.shape.clone(),
            std::mem::take(&mut first.policy.params),
            o,
            g,
            setup.clip,
            setup.max_u,
        )?;
        Ok(WeightsState {
            eval_policy: policy.clone(),
            eval_policy_of: None,
            policy,
            version: first.version,
            learner: first.learner,
            credit: Credit::first(
                setup.max_episodes_per_version,
                setup.lead_episodes,
                first.episode_quota,
                first.learner,
                first.credit_serial,
            ),
            evals: std::mem::take(&mut first.evals),
            eval_actors: std::mem::take(&mut first.eval_actors),
            ran: Vec::new(),
        })
    }

    /// Takes a newer message (one that advances the learner's credit serial grants a share,
    /// releasing the per-version wait); returns whether its version differs from the one held.
    pub(super) fn apply(&mut self, w: &mut WeightsMsg) -> Result<bool, RunError> {
        let (o, g) = stats_of(&mut w.policy);
        self.policy.update(&w.policy.params, o, g)?;
        let changed = w.version != self.version || w.learner != self.learner;
        self.version = w.version;
        self.learner = w.learner;
        self.credit.on_weights(w.episode_quota, w.learner, w.credit_serial);
        self.evals = std::mem::take(&mut w.evals);
        self.eval_actors = std::mem::take(&mut w.eval_actors);
        // Forget what was run for requests that are closed.
        let (learner, evals) = (self.learner, &self.evals);
        self.ran.retain(|&(l, e, _)| l == learner && evals.iter().any(|r| r.epoch == e));
        tracing::debug!(version = self.version, quota = self.credit.quota(), evals = self.evals.len(), "new weights");
        Ok(changed)
    }

    /// The next evaluation episode of this actor's share not yet run, oldest request first, with
    /// [`Self::eval_policy`] holding the evaluated weights.
    pub(super) fn next_eval(&mut self, actor_id: u32) -> Result<Option<EvalJob>, RunError> {
        let learner = self.learner;
        for r in &self.evals {
            let Some(index) = erher_common::eval::share(&self.eval_actors, actor_id, r.episodes, r.done)
                .find(|&i| !self.ran.contains(&(learner, r.epoch, i)))
            else {
                continue;
            };
            self.ran.push((learner, r.epoch, index));
            if self.eval_policy_of != Some((learner, r.version)) {
                let p = &r.policy;
                let o = NormStats { mean: p.obs_mean.clone(), std: p.obs_std.clone() };
                let g = NormStats { mean: p.goal_mean.clone(), std: p.goal_std.clone() };
                self.eval_policy.update(&p.params, o, g)?;
                self.eval_policy_of = Some((learner, r.version));
            }
            return Ok(Some(EvalJob { epoch: r.epoch, version: r.version, index }));
        }
        Ok(None)
    }
}
