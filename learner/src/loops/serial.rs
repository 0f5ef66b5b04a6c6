//! One-process training, the loop of baselines: collect, store, train, update targets, evaluate.
//!
//! No shared memory and no threads: the env, the plain-Rust actor policy and the learner share one
//! process. Used for debugging and for the learning test. One epoch is `cycles_per_epoch` cycles of
//! [`episodes_per_cycle` exploration episodes → insert with ranked HER → the due updates → policy
//! sync], followed by the evaluation of the weights at the epoch's end: `train.eval_episodes`
//! deterministic episodes with the same reset seeds the distributed mode uses
//! ([`erher_common::eval::eval_seed`]).
//!
//! A signal stops the run at the end of the current update (SIGTERM is honoured within one
//! update, whatever `updates_per_cycle` is); mid-epoch, no partial epoch is evaluated: the final
//! checkpoint records the cycle, and `--resume` finishes the same epoch, so an interrupted and
//! resumed run writes the same metrics as an uninterrupted one (outside the time columns).

use std::path::Path;

use erher_actor::rollout::{Explore, Scratch, run_episode};
use erher_actor::tasks;
use erher_common::config::Config;
use erher_common::eval::eval_seed;
use erher_common::policy::ActorPolicy;
use erher_common::{Episode, EpisodeKind, EvalTag};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use tracing::info;

use crate::loops::session::{Session, SessionOptions, StopReason};
use crate::run::checkpoint::{self, Checkpoint, RngState};
use crate::run::rundir::Summary;
use crate::trainer::Trainer;

/// Options of a serial run beyond the config.
#[derive(Debug, Clone, Copy, Default)]
pub struct SerialOptions<'a> {
    pub session: SessionOptions,
    /// Continue from this checkpoint.
    pub resume: Option<&'a Checkpoint>,
}

/// Runs a whole serial training into `run_dir` and returns its summary.
pub fn run(cfg: &Config, run_dir: &Path, opts: SerialOptions<'_>) -> anyhow::Result<Summary> {
    tch::set_num_threads(cfg.train.threads as i32);
    let assets = tasks::find_assets_dir()?;
    let model = tasks::load_model(cfg.task, &assets)?;
    let mut env = tasks::make_env(cfg.task, model.clone())?;
    let mut eval_env = tasks::make_env(cfg.task, model)?;
    let (mut trainer, resumed) = checkpoint::start(cfg, opts.resume)?;
    tch::set_num_threads(trainer.ddpg.intra_op_threads());
    let mut policy = trainer.make_policy()?;
    let mut env_rng = match resumed.as_ref().and_then(|l| l.extra_rngs.first()) {
        Some(r) => r.restore(),
        None => ChaCha8Rng::seed_from_u64(cfg.seed),
    };
    let mut scratch = Scratch::default();
    let steps = cfg.task.spec().max_episode_steps;
    let mut eps: Vec<Episode> =
        (0..cfg.episodes_per_cycle()).map(|_| Episode::with_capacity(cfg.task, steps)).collect();
    let mut eval_ep = Episode::with_capacity(cfg.task, steps);
    let explore = Explore { random_eps: cfg.train.random_eps, noise_eps: cfg.train.noise_eps, max_u: cfg.ddpg.max_u };
    // SIGTERM/Ctrl-C stop at the end of the current cycle, with a final checkpoint.
    let mut session = Session::start(cfg, run_dir, &trainer, resumed.as_ref(), opts.session)?;
    let threshold = cfg.threshold_at(0).map_or_else(|| "none".to_string(), |t| t.to_string());
    info!(task = %cfg.task, rule = %cfg.effective_rule(), %threshold, mode = %cfg.her.mode, "serial training");
    // A run stopped by a signal mid-epoch resumes in that epoch, after its last whole cycle,
    // first finishing the updates the signal cut short.
    let mut from_cycle = resumed.as_ref().map_or(0, |l| l.cycle);
    if trainer.updates_due() > 0 {
        run_due_updates(&mut trainer, &mut policy, || false)?;
    }
    let stop = 'run: loop {
        let mut stop = None;
        for cycle in from_cycle..cfg.train.cycles_per_epoch as u32 {
            for ep in &mut eps {
                run_episode(env.as_mut(), &mut policy, Some(explore), &mut env_rng, &mut scratch, ep)?;
                ep.meta.kind = EpisodeKind::Train;
                ep.meta.policy_version = trainer.counters().policy_version;
            }
            trainer.ingest(&eps)?;
            session.tick(trainer.counters().env_steps);
            run_due_updates(&mut trainer, &mut policy, || session.stop_requested())?;
            stop = session.stop_reason(&trainer);
            let cut_short = trainer.updates_due() > 0;
            if stop == Some(StopReason::Signal) && (cycle + 1 < cfg.train.cycles_per_epoch as u32 || cut_short) {
                // Mid-epoch (or mid-updates): no partial evaluation; the final checkpoint holds
                // the position, and the resumed run first does the updates left.
                session.pause_mid_epoch(cycle + 1);
                break 'run StopReason::Signal;
            }
            if stop.is_some() {
                break; // a budget stop mid-epoch still evaluates (and writes) the partial epoch
            }
        }
        from_cycle = 0;
        // The epoch's evaluation, of the policy just synced (the epoch's final weights).
        let epoch = session.epoch;
        let version = trainer.counters().policy_version;
        let row = session.end_epoch(&mut trainer, Some(0.0));
        session.open_eval(row, version);
        for index in 0..cfg.train.eval_episodes as u32 {
            let mut rng = ChaCha8Rng::seed_from_u64(eval_seed(cfg.seed, epoch, index));
            run_episode(eval_env.as_mut(), &mut policy, None, &mut rng, &mut scratch, &mut eval_ep)?;
            eval_ep.meta.policy_version = version;
            let tag = EvalTag { epoch, index };
            eval_ep.meta.kind = EpisodeKind::Eval(tag);
            session.record_eval(&mut trainer, &eval_ep, tag);
        }
        session.checkpoint_if_due(&trainer, &[RngState::of(&env_rng)]);
        if let Some(r) = stop.or_else(|| session.stop_reason(&trainer)) {
            break r;
        }
    };
    session.finish(&trainer, stop, &[RngState::of(&env_rng)])?.into_result(run_dir)
}

/// Runs the updates due (until `stop` says so) and, once none is left, gives the rollouts the new
/// weights; cut short, the rollouts keep the old ones and the updates left stay due.
fn run_due_updates(
    trainer: &mut Trainer,
    policy: &mut ActorPolicy,
    stop: impl Fn() -> bool,
) -> Result<(), erher_common::policy::PolicyError> {
    while trainer.updates_due() > 0 && !stop() {
        trainer.train_step();
    }
    if trainer.updates_due() == 0 {
        trainer.sync_policy(policy)?;
    }
    Ok(())
}
