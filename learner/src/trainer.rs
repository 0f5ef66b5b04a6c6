//! The learner's state and its step functions, shared by the single-process and distributed loops.
//!
//! A [`Trainer`] owns the replay buffer, the normalizers, DDPG, the learner RNG and the counters.
//! It enforces the update ratio: `updates_per_cycle` gradient steps for every
//! `episodes_per_cycle` training episodes inserted (baselines: 40 per 2), with one target update
//! per `updates_per_cycle` steps. [`Trainer::updates_due`] tells a loop how many updates the
//! inserted data allows; a loop never trains beyond it.

use erher_common::config::Config;
use erher_common::normalizer::{NormClip, NormStats, Normalizer};
use erher_common::policy::PolicyError;
use erher_common::{Episode, EpisodeKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::batch::Batch;
use crate::ddpg::precision::PrecisionChoice;
use crate::ddpg::{Ddpg, UpdateStats};
use crate::her::ranking::RankStats;
use crate::her::replay::{ReplayBuffer, ReplayConfig, ReplayError};

/// Monotonic counters of a run (saved in checkpoints).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct Counters {
    /// Training environment steps inserted.
    pub env_steps: u64,
    /// Training episodes inserted.
    pub(crate) episodes: u64,
    /// Evaluation episodes counted (never inserted, never env steps).
    pub(crate) eval_episodes: u64,
    /// Gradient updates done.
    pub updates: u64,
    /// Version of the actor weights (bumped at every broadcast / policy sync).
    pub(crate) policy_version: u64,
}

/// Losses and counts accumulated since the last metrics row (saved in checkpoints, so a resumed
/// run's first row covers its whole epoch; the ranker's counts travel separately, see
/// [`crate::her::replay::ReplayBuffer::add_rank_counts`]).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize, serde::Deserialize)]
pub(crate) struct Window {
    pub(crate) updates: u64,
    pub(crate) critic_loss: f64,
    pub(crate) actor_loss: f64,
    pub(crate) mean_q: f64,
    pub(crate) rows: u64,
    pub(crate) train_episodes: u64,
    pub(crate) train_success: f64,
    #[serde(skip)]
    pub(crate) rank: RankStats,
}

impl Window {
    fn add_update(&mut self, s: &UpdateStats) {
        self.updates += 1;
        self.critic_loss += s.critic_loss;
        self.actor_loss += s.actor_loss;
        self.mean_q += s.mean_q;
        self.rows += s.rows as u64;
    }

    fn mean(total: f64, n: u64) -> Option<f64> {
        (n > 0).then(|| total / n as f64)
    }

    pub(crate) fn critic_loss(&self) -> Option<f64> {
        Self::mean(self.critic_loss, self.updates)
    }
    pub(crate) fn actor_loss(&self) -> Option<f64> {
        Self::mean(self.actor_loss, self.updates)
    }
    pub(crate) fn mean_q(&self) -> Option<f64> {
        Self::mean(self.mean_q, self.updates)
    }
    pub(crate) fn train_success(&self) -> Option<f64> {
        Self::mean(self.train_success, self.train_episodes)
    }
}

/// Errors building a trainer or feeding it.
#[derive(Debug, thiserror::Error)]
pub enum TrainerError {
    #[error(transparent)]
    Replay(#[from] ReplayError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
}

/// The learner.
#[derive(Debug)]
pub(crate) struct Trainer {
    pub(crate) cfg: Config,
    /// The precision the updates run in, and why.
    pub(crate) precision: PrecisionChoice,
    pub(crate) buffer: ReplayBuffer,
    pub(crate) ddpg: Ddpg,
    pub(crate) o_norm: Normalizer,
    pub(crate) g_norm: Normalizer,
    pub(crate) rng: ChaCha8Rng,
    /// Changed only here: by ingest, the updates, [`Self::publish_version`] and
    /// [`Self::count_eval_episode`] (and restored from a checkpoint).
    counters: Counters,
    pub(crate) window: Window,
    batch: Batch,
    clip: NormClip,
    o_stats: NormStats,
    g_stats: NormStats,
}

impl Trainer {
    /// A fresh learner for a validated config.
    pub(crate) fn new(cfg: &Config) -> Result<Self, TrainerError> {
        let spec = cfg.task.spec();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6c65_6172_6e65_7200);
        let d = &cfg.ddpg;
        let clip = cfg.norm_clip();
        let precision = crate::ddpg::precision::for_config(cfg);
        let ddpg = Ddpg::for_config(cfg, precision.precision, &mut rng);
        let buffer = ReplayBuffer::new(
            ReplayConfig {
                task: cfg.task,
                capacity: cfg.train.buffer_size,
                mode: cfg.her.mode,
                k: cfg.her.k,
                rule: cfg.effective_rule(),
            },
            spec.max_episode_steps,
        )?;
        let o_norm = Normalizer::new(spec.obs_dim, d.norm_eps);
        let g_norm = Normalizer::new(spec.goal_dim, d.norm_eps);
        let (o_stats, g_stats) = (o_norm.stats(), g_norm.stats());
        Ok(Trainer {
            precision,
            cfg: cfg.clone(),
            buffer,
            ddpg,
            o_norm,
            g_norm,
            rng,
            counters: Counters::default(),
            window: Window::default(),
            batch: Batch::default(),
            clip,
            o_stats,
            g_stats,
        })
    }

    /// The ranking threshold in force now.
    pub(crate) fn threshold(&self) -> Option<f64> {
        self.cfg.threshold_at(self.counters.env_steps)
    }

    /// Takes finished training episodes: into the buffer, and through the HER sampler into the
    /// normalizer (as baselines does). Evaluation episodes are not the trainer's (the loops give
    /// them to [`crate::loops::evaluation::EvalBook`]) and are skipped.
    pub(crate) fn ingest(&mut self, episodes: &[Episode]) -> Result<(), TrainerError> {
        let mut new_train = 0;
        for ep in episodes {
            match ep.meta.kind {
                EpisodeKind::Eval(_) => debug_assert!(false, "evaluation episodes are not training data"),
                EpisodeKind::Train => {
                    let thr = self.threshold();
                    self.buffer.insert(ep, thr, &mut self.rng)?;
                    self.counters.env_steps += ep.steps() as u64;
                    self.counters.episodes += 1;
                    self.window.train_episodes += 1;
                    self.window.train_success += f64::from(u8::from(ep.final_success()));
                    new_train += 1;
                }
            }
        }
        if new_train > 0 {
            let steps = self.cfg.task.spec().max_episode_steps;
            let thr = self.threshold();
            self.buffer.sample_recent(new_train, steps * new_train, thr, &mut self.rng, &mut self.batch);
            self.o_norm.update(&self.batch.o, self.clip.clip_obs);
            self.g_norm.update(&self.batch.g, self.clip.clip_obs);
            self.refresh_stats();
        }
        Ok(())
    }

    /// Recomputes the normalizer statistics the updates and the policy use.
    pub(crate) fn refresh_stats(&mut self) {
        self.o_stats = self.o_norm.stats();
        self.g_stats = self.g_norm.stats();
    }

    /// Updates the inserted data allows but that have not been done yet.
    pub(crate) fn updates_due(&self) -> u64 {
        let t = &self.cfg.train;
        let allowed = self.counters.episodes * t.updates_per_cycle as u64 / self.cfg.episodes_per_cycle() as u64;
        allowed.saturating_sub(self.counters.updates)
    }

    /// One gradient step (and a target update at the end of each cycle of updates).
    pub(crate) fn train_step(&mut self) -> Option<UpdateStats> {
        let thr = self.threshold();
        self.buffer.sample(self.cfg.batch_size(), thr, &mut self.rng, &mut self.batch);
        let stats = self.ddpg.update(&self.batch, &self.o_stats, &self.g_stats);
        // An empty batch (everything masked) still counts, so the ratio cannot stall.
        self.counters.updates += 1;
        if let Some(s) = &stats {
            self.window.add_update(s);
        }
        if self.counters.updates.is_multiple_of(self.cfg.train.updates_per_cycle.max(1) as u64) {
            self.ddpg.update_targets();
        }
        stats
    }

    /// The actor's weights and normalizer statistics, for actors and exports.
    pub(crate) fn policy_snapshot(&self) -> (Vec<f32>, NormStats, NormStats) {
        (self.ddpg.actor_params(), self.o_stats.clone(), self.g_stats.clone())
    }

    /// A plain-Rust policy with the current weights.
    #[cfg(any(feature = "env", test))] // the serial loop's and calibrate's
    pub(crate) fn make_policy(&self) -> Result<erher_common::policy::ActorPolicy, PolicyError> {
        let (p, o, g) = self.policy_snapshot();
        erher_common::policy::ActorPolicy::new(
            self.ddpg.actor.shape.clone(),
            p,
            o,
            g,
            self.clip,
            self.cfg.ddpg.max_u as f32,
        )
    }

    /// Refreshes `policy` with the current weights, as a new version.
    #[cfg(any(feature = "env", test))] // the serial loop's and calibrate's
    pub(crate) fn sync_policy(&mut self, policy: &mut erher_common::policy::ActorPolicy) -> Result<(), PolicyError> {
        let (p, o, g) = self.policy_snapshot();
        policy.update(&p, o, g)?;
        self.publish_version();
        Ok(())
    }

    /// The run's counters.
    pub(crate) fn counters(&self) -> &Counters {
        &self.counters
    }

    /// The current weights become a new version (a broadcast, or the serial loop's policy sync);
    /// returns its number.
    pub(crate) fn publish_version(&mut self) -> u64 {
        self.counters.policy_version += 1;
        self.counters.policy_version
    }

    /// One evaluation episode counted (evaluation episodes are neither env steps nor stored).
    pub(crate) fn count_eval_episode(&mut self) {
        self.counters.eval_episodes += 1;
    }

    /// The counters of a checkpoint being resumed.
    pub(crate) fn restore_counters(&mut self, c: Counters) {
        self.counters = c;
    }

    /// Takes the window (losses, successes, ranker counts) for a metrics row and starts a new one.
    pub(crate) fn take_window(&mut self) -> Window {
        let mut w = std::mem::take(&mut self.window);
        w.rank = self.buffer.take_rank_stats();
        w
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use erher_common::TaskId;

    use super::*;
    use crate::test_support::random_episode as episode;

    fn small_trainer() -> Trainer {
        let mut cfg = Config { task: TaskId::FetchReach, ..Config::default() };
        cfg.ddpg.hidden = 16;
        cfg.ddpg.layers = 1;
        cfg.ddpg.batch_size = 32;
        cfg.ddpg.precision = erher_common::config::Precision::Fp32;
        cfg.train.buffer_size = 5_000;
        cfg.train.episodes_per_cycle = 2;
        cfg.train.updates_per_cycle = 5;
        cfg.validate().unwrap();
        Trainer::new(&cfg).unwrap()
    }

    #[test]
    fn ingest_counts_steps_episodes_and_the_window() {
        let mut t = small_trainer();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        t.ingest(&[episode(&mut rng, true), episode(&mut rng, false), episode(&mut rng, true)]).unwrap();
        let c = *t.counters();
        assert_eq!((c.episodes, c.env_steps, c.updates, c.eval_episodes), (3, 150, 0, 0));
        let w = t.take_window();
        assert_eq!((w.train_episodes, w.updates), (3, 0));
        assert!((w.train_success().unwrap() - 2.0 / 3.0).abs() < 1e-12, "{w:?}");
        assert_eq!(t.take_window().train_episodes, 0, "a new window starts empty");
        let wrong = Episode::with_capacity(TaskId::FetchPush, 50);
        assert!(t.ingest(&[wrong]).is_err(), "an episode of another task is an error");
        assert_eq!(t.counters().episodes, 3, "and counts nothing");
    }

    #[test]
    fn the_data_allows_exactly_the_configured_updates() {
        let mut t = small_trainer();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        assert_eq!(t.updates_due(), 0, "no data, no update");
        t.ingest(&[episode(&mut rng, false)]).unwrap();
        assert_eq!(t.updates_due(), 2, "5 updates per 2 episodes: 2 for the first, rounded down");
        t.ingest(&[episode(&mut rng, false)]).unwrap();
        assert_eq!(t.updates_due(), 5);
        while t.updates_due() > 0 {
            assert!(t.train_step().is_some(), "a full buffer gives a batch");
        }
        let c = *t.counters();
        assert_eq!((c.updates, t.take_window().updates), (5, 5));
        t.ingest(&[episode(&mut rng, false), episode(&mut rng, false)]).unwrap();
        assert_eq!(t.updates_due(), 5, "one cycle more");
    }

    #[test]
    fn versions_and_evaluation_episodes_have_one_owner() {
        let mut t = small_trainer();
        assert_eq!(t.counters().policy_version, 0);
        assert_eq!((t.publish_version(), t.publish_version()), (1, 2));
        let mut policy = t.make_policy().unwrap();
        t.sync_policy(&mut policy).unwrap();
        assert_eq!(t.counters().policy_version, 3, "a policy sync is a new version too");
        t.count_eval_episode();
        let c = *t.counters();
        assert_eq!((c.eval_episodes, c.episodes, c.env_steps), (1, 0, 0), "evaluation episodes are not data");
        t.restore_counters(Counters { updates: 7, ..c });
        assert_eq!(t.counters().updates, 7);
    }
}
