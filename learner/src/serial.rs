//! One-process training, the loop of baselines: collect, store, train, update targets, evaluate.
//!
//! No shared memory and no threads: the env, the plain-Rust actor policy and the learner share one
//! process. Used for debugging and for the learning test. One epoch is `cycles_per_epoch` cycles of
//! [`episodes_per_cycle` exploration episodes → insert with ranked HER → the due updates → policy
//! sync], followed by `eval_episodes` deterministic episodes.

use std::path::Path;
use std::time::Instant;

use anyhow::Context;
use erher_actor::rollout::{Explore, Scratch, run_episode};
use erher_actor::tasks;
use erher_common::config::Config;
use erher_common::{Episode, EpisodeKind};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::info;

use crate::checkpoint::{self, Checkpoint, LoopState, RngState};
use crate::control::Control;
use crate::metrics::{MetricsRow, MetricsWriter, RateClock};
use crate::progress::{Progress, ProgressMode};
use crate::rundir::Summary;

/// Options of a serial run beyond the config.
#[derive(Debug, Clone, Copy, Default)]
pub struct SerialOptions<'a> {
    /// Stop at the first evaluation whose success reaches this.
    pub target_success: Option<f64>,
    /// Continue from this checkpoint.
    pub resume: Option<&'a Checkpoint>,
    /// The live progress line.
    pub progress: ProgressMode,
}

/// Runs a whole serial training into `run_dir` and returns its summary.
pub fn run(cfg: &Config, run_dir: &Path, opts: SerialOptions<'_>) -> anyhow::Result<Summary> {
    tch::set_num_threads(cfg.train.threads as i32);
    let assets = tasks::find_assets_dir()?;
    let model = tasks::load_model(cfg.task, &assets)?;
    let mut env = tasks::make_env(cfg.task, model.clone())?;
    let mut eval_env = tasks::make_env(cfg.task, model)?;
    let (mut trainer, resumed) = checkpoint::start(cfg, opts.resume)?;
    let mut policy = trainer.make_policy()?;
    let mut env_rng = match resumed.as_ref().and_then(|l| l.extra_rngs.first()) {
        Some(r) => r.restore(),
        None => ChaCha8Rng::seed_from_u64(cfg.seed),
    };
    let mut scratch = Scratch::default();
    let steps = cfg.task.spec().max_episode_steps;
    let mut eps: Vec<Episode> =
        (0..cfg.train.episodes_per_cycle).map(|_| Episode::with_capacity(cfg.task, steps)).collect();
    let mut eval_eps: Vec<Episode> =
        (0..cfg.train.eval_episodes).map(|_| Episode::with_capacity(cfg.task, steps)).collect();
    let explore = Explore { random_eps: cfg.train.random_eps, noise_eps: cfg.train.noise_eps, max_u: cfg.ddpg.max_u };
    let mut metrics = MetricsWriter::open_from(run_dir, resumed.as_ref().map_or(0, |l| l.epoch))
        .with_context(|| format!("{}: cannot write metrics", run_dir.display()))?;
    let mut summary = resumed.as_ref().map_or_else(|| Summary::new(cfg), |l| l.summary.clone());
    let first_epoch = resumed.as_ref().map_or(0, |l| l.epoch);
    // SIGTERM/Ctrl-C stop at the end of the current cycle, with a final checkpoint.
    let control = Control::start(std::time::Duration::from_secs_f64(cfg.checkpoint.every_minutes * 60.0))?;
    let start = Instant::now();
    let wall_offset = resumed.as_ref().map_or(0.0, |l| l.summary.wall_secs);
    let wall = || wall_offset + start.elapsed().as_secs_f64();
    let mut clock = RateClock::new(trainer.counters.episodes, trainer.counters.updates);
    let progress = Progress::new(opts.progress, cfg.budget.env_steps, trainer.counters.env_steps);
    info!(task = %cfg.task, rule = ?cfg.effective_rule(), threshold = ?cfg.threshold_at(0), mode = ?cfg.her.mode, "serial training");
    let mut stop = None;
    let mut epoch = first_epoch;
    loop {
        for _ in 0..cfg.train.cycles_per_epoch {
            for ep in &mut eps {
                run_episode(env.as_mut(), &mut policy, Some(explore), &mut env_rng, &mut scratch, ep)?;
                ep.meta.kind = EpisodeKind::Train;
                ep.meta.policy_version = trainer.counters.policy_version;
            }
            trainer.ingest(&eps)?;
            progress.tick(trainer.counters.env_steps);
            while trainer.updates_due() > 0 {
                trainer.train_step();
            }
            trainer.sync_policy(&mut policy)?;
            stop = trainer
                .over_budget(std::time::Duration::from_secs_f64(wall()))
                .or_else(|| control.stop_requested().then_some("signal"));
            if stop.is_some() {
                break;
            }
        }
        let mut eval_rng = ChaCha8Rng::seed_from_u64(cfg.seed.wrapping_mul(1_000_003).wrapping_add(epoch));
        for ep in &mut eval_eps {
            run_episode(eval_env.as_mut(), &mut policy, None, &mut eval_rng, &mut scratch, ep)?;
            ep.meta.kind = EpisodeKind::Eval;
        }
        trainer.ingest(&eval_eps)?;
        let w = trainer.take_window();
        let c = trainer.counters;
        let rates = clock.lap(c.episodes, c.updates);
        let row = MetricsRow::from_window(epoch, wall(), &trainer, &w, rates, Some(0.0));
        metrics.write_logged(&row);
        progress.on_row(&row);
        if let Some(s) = row.eval_success {
            summary.observe_eval(c.env_steps, s);
        }
        info!(
            epoch,
            env_steps = c.env_steps,
            eval_success = ?row.eval_success,
            train_success = ?row.train_success,
            critic_loss = ?row.critic_loss,
            kept = w.rank.kept,
            proposed = w.rank.proposed,
            "epoch"
        );
        if let (Some(t), Some(s)) = (opts.target_success, row.eval_success)
            && s >= t
        {
            stop = Some("target success reached");
        }
        if control.take_checkpoint_due() {
            summary.wall_secs = wall();
            let ls = LoopState { epoch: epoch + 1, summary: summary.clone(), extra_rngs: vec![RngState::of(&env_rng)] };
            checkpoint::save_logged(&trainer, &ls, run_dir);
        }
        if stop.is_some() {
            break;
        }
        epoch += 1;
    }
    if let Err(e) = metrics.retry() {
        tracing::error!("{e}");
    }
    summary.wall_secs = wall();
    // The loop ends right after writing the row of `epoch`.
    let ls = LoopState { epoch: epoch + 1, summary: summary.clone(), extra_rngs: vec![RngState::of(&env_rng)] };
    checkpoint::save_logged(&trainer, &ls, run_dir);
    summary.finish(&trainer.counters, wall(), stop.unwrap_or("stopped"), run_dir)?;
    Ok(summary)
}
