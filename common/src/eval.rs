//! The evaluation protocol both sides follow, as baselines evaluates: at the end of every epoch
//! `train.eval_episodes` deterministic episodes (no exploration noise, no random actions) run
//! with the weights published at that moment; they never enter the replay buffer or the
//! normalizer and do not count as environment steps.
//!
//! - **Requests ride on the weights.** At an epoch's end the learner publishes a new version and
//!   opens an evaluation of it; every later weights message carries each open evaluation with its
//!   own copy of the evaluated weights ([`crate::wire::EvalRequest`]), the episodes already
//!   received (`done`), and the actors that share the work ([`crate::wire::WeightsMsg::eval_actors`]).
//!   Being state rather than a one-off event, a request survives lost messages, a restarted
//!   actor, and newer weights being published meanwhile (newest-wins keeps delivering it).
//! - **Actors run them first.** Between two episodes an actor runs the evaluation episodes of its
//!   share ([`share`]) before any training episode, with the request's weights, and sends them
//!   tagged ([`crate::EpisodeKind::Eval`]) through the same lossless channel. Training waits for
//!   nothing: the learner keeps updating on the data it has meanwhile.
//! - **Seeds belong to the evaluation, not the actor.** Episode `i` of the evaluation of epoch
//!   `e` resets its env with [`eval_seed`]`(seed, e, i)`, so the evaluation of given weights is
//!   the same whichever actor (or the serial loop) runs it.
//! - **The learner completes rows in epoch order** (see the learner's `evaluation` module).

use crate::seed::splitmix64;

/// The reset seed of evaluation episode `index` of epoch `epoch` in a run seeded `seed`
/// (independent of the training streams, which use other chains).
pub fn eval_seed(seed: u64, epoch: u64, index: u32) -> u64 {
    splitmix64(splitmix64(splitmix64(seed ^ 0x6576_616c_7561_7465) ^ epoch) ^ u64::from(index))
}

/// The evaluation episodes `actor_id` should run: those with `index % n == slot` (its position
/// in `eval_actors`, `n` their number) that are not yet `done`. Empty if it is not listed.
pub fn share(eval_actors: &[u32], actor_id: u32, episodes: u32, done: u64) -> impl Iterator<Item = u32> {
    let n = eval_actors.len().max(1) as u32;
    let slot = eval_actors.iter().position(|&a| a == actor_id).map(|s| s as u32);
    (0..episodes).filter(move |&i| slot == Some(i % n) && (i >= 64 || done & (1u64 << i) == 0))
}

/// `done` with bit `index` set.
pub fn mark(done: u64, index: u32) -> u64 {
    if index < 64 { done | (1u64 << index) } else { done }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn seeds_differ_per_epoch_index_and_run() {
        let a = eval_seed(0, 3, 4);
        assert_eq!(a, eval_seed(0, 3, 4));
        assert_ne!(a, eval_seed(0, 3, 5));
        assert_ne!(a, eval_seed(0, 4, 4));
        assert_ne!(a, eval_seed(1, 3, 4));
    }

    #[test]
    fn shares_cover_every_episode_once_and_skip_done_ones() {
        let actors = [4, 0, 9];
        let mut all: Vec<u32> = actors.iter().flat_map(|&a| share(&actors, a, 10, 0)).collect();
        all.sort_unstable();
        assert_eq!(all, (0..10).collect::<Vec<_>>());
        assert_eq!(share(&actors, 0, 10, 0).collect::<Vec<_>>(), [1, 4, 7]);
        assert_eq!(share(&actors, 0, 10, mark(mark(0, 4), 1)).collect::<Vec<_>>(), [7]);
        assert_eq!(share(&actors, 5, 10, 0).count(), 0, "an unlisted actor runs nothing");
        assert_eq!(share(&[7], 7, 10, 0).count(), 10, "one actor runs them all");
    }
}
