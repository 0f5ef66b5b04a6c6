//! What the learner's unit tests share: a FetchReach training episode of random states.

use erher_common::{Episode, EpisodeKind, TaskId};
use rand::Rng;

/// A FetchReach training episode of random observations, goals and actions; its last step
/// succeeds when `success`.
pub(crate) fn random_episode(rng: &mut impl Rng, success: bool) -> Episode {
    let s = TaskId::FetchReach.spec();
    let mut ep = Episode::with_capacity(TaskId::FetchReach, s.max_episode_steps);
    for t in 0..=s.max_episode_steps {
        ep.obs.extend((0..s.obs_dim).map(|_| rng.random_range(-1.0f32..1.0)));
        ep.ag.extend((0..s.goal_dim).map(|_| rng.random_range(-0.2f32..0.2)));
        if t < s.max_episode_steps {
            ep.actions.extend((0..s.act_dim).map(|_| rng.random_range(-1.0f32..1.0)));
            ep.success.push(if success && t + 1 == s.max_episode_steps { 1.0 } else { 0.0 });
        }
    }
    ep.goal.extend((0..s.goal_dim).map(|_| rng.random_range(-0.2f32..0.2)));
    ep.meta.kind = EpisodeKind::Train;
    ep
}
