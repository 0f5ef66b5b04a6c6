//! What a weights message carries besides the policy: each actor's quota (from the actors heard
//! from lately), the open evaluations and who shares their episodes.

use std::time::{Duration, Instant};

use erher_common::quota::broadcast_plan;
use erher_common::wire::{MAX_EVAL_ACTORS, PolicySnapshot, WeightsMsg};
use tracing::warn;

use crate::loops::delivery::ActorBook;
use crate::loops::session::Session;
use crate::trainer::Trainer;

/// Actors heard from this recently count for the quota.
const ACTIVE_WINDOW: Duration = Duration::from_secs(60);
/// Actors heard from this recently share the evaluation episodes.
const EVAL_WINDOW: Duration = Duration::from_secs(10);

/// The trainer's current policy as a snapshot (what actors run and evaluations evaluate).
pub(super) fn policy_snapshot(t: &Trainer) -> PolicySnapshot {
    let (params, o, g) = t.policy_snapshot();
    PolicySnapshot { params, obs_mean: o.mean, obs_std: o.std, goal_mean: g.mean, goal_std: g.std }
}

/// Builds the weights message of the trainer's current policy, with each actor's quota of
/// training episodes for this version and the learner's credit serial (see
/// [`erher_common::quota`]) and the open evaluations.
pub(super) fn weights_msg(
    t: &Trainer,
    actors: &mut ActorBook,
    session: &Session<'_>,
    learner: u64,
    credit_serial: u64,
) -> WeightsMsg {
    WeightsMsg {
        task: t.cfg.task,
        version: t.counters().policy_version,
        learner,
        policy: policy_snapshot(t),
        episode_quota: broadcast_plan(&t.cfg, active(actors)).quota,
        credit_serial,
        evals: session.eval_requests(),
        eval_actors: evaluators(actors, session),
    }
}

/// The actors heard from in the last minute (dead or given-up actors stop counting).
pub(super) fn active(book: &ActorBook) -> usize {
    book.heard_within(ACTIVE_WINDOW).count()
}

/// The actors that may share evaluation episodes: heard from in the last [`EVAL_WINDOW`], not
/// left out, at most [`MAX_EVAL_ACTORS`], by id (a dead one drops out of the share soon, and its
/// episodes go to the others).
fn eligible(book: &ActorBook) -> Vec<u32> {
    book.heard_within(EVAL_WINDOW).filter(|&id| !book.eval_duty.is_benched(id)).take(MAX_EVAL_ACTORS).collect()
}

/// The evaluators the next weights message names: the eligible ones, except that an actor not
/// listed yet (new, or back after silence or a bench) waits until no evaluation is open
/// ([`crate::loops::eval_duty::Roster`]).
fn evaluators(book: &mut ActorBook, session: &Session<'_>) -> Vec<u32> {
    let eligible = eligible(book);
    book.roster.update(&eligible, session.evals_open() > 0).to_vec()
}

/// Leaves out of the evaluators an actor that owes its share for too long (see
/// [`crate::loops::eval_duty`]), so its episodes go to the others.
pub(super) fn review_eval_duty(book: &mut ActorBook, session: &Session<'_>) {
    let listed = evaluators(book, session);
    let owes = |id| {
        session
            .eval_work_left()
            .any(|(episodes, done)| erher_common::eval::share(&listed, id, episodes, done).next().is_some())
    };
    for id in book.eval_duty.review(&listed, owes, Instant::now()) {
        warn!(
            actor = id,
            secs = crate::loops::eval_duty::SILENCE.as_secs(),
            "an actor sent none of its evaluation episodes in time: its share goes to the others \
             (it may evaluate again in 5 minutes, or once it sends one)"
        );
    }
}
