//! The distributed learner: ingest episodes from actor processes over the transport (iceoryx2 on
//! this host, Zenoh from others), insert them with ranked HER, train at the configured ratio,
//! broadcast actor weights.
//!
//! Rate control (Reverb's samples-per-insert idea): the learner takes new episodes only while it
//! is at most one cycle of updates behind the data it has; otherwise it trains and leaves episodes
//! in the actors' queues, whose backpressure then slows the actors (they wait, they never drop).
//! So the update ratio holds exactly whatever the actor count, and lag shows up as policy lag.
//!
//! Evaluation (see [`erher_common::eval`]): at every epoch's end the learner publishes a new
//! version and opens its evaluation; the weights messages carry the request until its
//! `train.eval_episodes` episodes have arrived, and the row is written then ([`Session`]). The
//! learner keeps training meanwhile. At a budget or target stop it takes no more training data,
//! does the updates the data it has allows, and waits (up to [`EVAL_DRAIN`]) for the evaluations
//! still open; at a signal it stops at once.
//!
//! [`serve`] is the loop over any [`EpisodeSource`] and [`WeightsPublisher`] (the in-process
//! transport in tests); [`run`] opens the run's iceoryx2 node and serves it.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use erher_common::config::Config;
use erher_common::quota::broadcast_plan;
use erher_common::transport::ipc::{IpcConfig, IpcNode};
use erher_common::transport::merge::{Fanout, MergedSource};
use erher_common::transport::zenoh::{Endpoint, Secret, ZenohConfig, ZenohNode};
use erher_common::transport::{EpisodeSource, TransportError, WeightsPublisher};
use erher_common::wire::{MAX_EVAL_ACTORS, PolicySnapshot, WeightsMsg};
use erher_common::{Episode, EpisodeKind};
use tracing::{info, warn};

use crate::admission::{Refusals, admit};
use crate::checkpoint::{self, Checkpoint};
use crate::delivery::{ActorBook, LossReport};
use crate::rundir::Summary;
use crate::session::{Session, SessionOptions, StopReason};
use crate::trainer::Trainer;

/// Options of a distributed learner beyond the config.
#[derive(Debug, Clone, Default)]
pub struct LearnerOptions<'a> {
    pub run_id: String,
    pub session: SessionOptions,
    /// Continue from this checkpoint.
    pub resume: Option<&'a Checkpoint>,
    /// When this learner process started (Unix ms; 0: when [`run`] starts). Actor processes
    /// started before it that it never heard from are an earlier learner's business.
    pub started_ms: u64,
    /// This learner's incarnation (random per process; 0: drawn by [`run`]).
    pub learner: u64,
    /// Also serve actors on other machines over Zenoh.
    pub remote: Option<Remote>,
}

/// Where remote actors connect, and the secret they must present.
#[derive(Debug, Clone)]
pub struct Remote {
    pub endpoint: Endpoint,
    pub secret: Secret,
}

/// What one receive brought, for the loop to hand out.
#[derive(Debug, Default)]
struct Ingest {
    train: Vec<Episode>,
    eval: Vec<Episode>,
    lag_sum: f64,
    lag_n: u64,
    rejected: u64,
    /// `(actor_id, replaced incarnation)` of restarts seen in this batch.
    restarts: Vec<(u32, u64)>,
}

/// Where actors keep their episode ledgers (`erher-actor run --ledger`).
pub fn ledger_dir(run_dir: &Path) -> std::path::PathBuf {
    run_dir.join("ledger")
}

/// Whether a process runs (exists and is not a zombie).
fn pid_alive(pid: u32) -> bool {
    std::fs::read_to_string(format!("/proc/{pid}/stat")).is_ok_and(|s| {
        // `pid (comm) S ...`: the state follows the last ')'.
        s.rsplit_once(')')
            .and_then(|(_, rest)| rest.trim_start().chars().next())
            .is_some_and(|c| !matches!(c, 'Z' | 'X'))
    })
}

/// Accounts the run's ledgers against what this learner received (see [`crate::delivery`]).
fn account_losses(book: &ActorBook, run_dir: &Path, started_ms: u64) -> Option<LossReport> {
    match erher_common::ledger::read_dir(&ledger_dir(run_dir)) {
        Ok(scan) => {
            for e in &scan.unreadable {
                warn!(error = %e, "skipping an unreadable episode ledger");
            }
            Some(book.account(&scan.entries, pid_alive, started_ms))
        }
        Err(e) => {
            warn!(error = %e, "cannot read the episode ledgers; lost episodes are not counted");
            None
        }
    }
}

/// Now, in ms since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// The trainer's current policy as a snapshot (what actors run and evaluations evaluate).
pub fn policy_snapshot(t: &Trainer) -> PolicySnapshot {
    let (params, o, g) = t.policy_snapshot();
    PolicySnapshot { params, obs_mean: o.mean, obs_std: o.std, goal_mean: g.mean, goal_std: g.std }
}

/// Builds the weights message of the trainer's current policy, with each actor's quota of
/// training episodes for this version (see [`erher_common::quota`]) and the open evaluations.
pub fn weights_msg(t: &Trainer, actors: &ActorBook, session: &Session<'_>, learner: u64) -> WeightsMsg {
    WeightsMsg {
        task: t.cfg.task,
        version: t.counters.policy_version,
        learner,
        policy: policy_snapshot(t),
        episode_quota: broadcast_plan(&t.cfg, active(actors)).quota,
        evals: session.eval_requests(),
        eval_actors: evaluators(actors),
    }
}

/// The actors heard from in the last minute (dead or given-up actors stop counting).
fn active(book: &ActorBook) -> usize {
    book.heard_within(ACTIVE_WINDOW).count()
}

/// The actors that share evaluation episodes: heard from in the last [`EVAL_WINDOW`], at most
/// [`MAX_EVAL_ACTORS`], by id (a dead one drops out of the share soon, and its episodes go to the
/// others).
fn evaluators(book: &ActorBook) -> Vec<u32> {
    book.heard_within(EVAL_WINDOW).filter(|&id| !book.eval_duty.is_benched(id)).take(MAX_EVAL_ACTORS).collect()
}

/// Leaves out of the evaluators an actor that owes its share for too long (see
/// [`crate::eval_duty`]), so its episodes go to the others.
fn review_eval_duty(book: &mut ActorBook, session: &Session<'_>) {
    let listed = evaluators(book);
    let owes = |id| {
        session
            .eval_work_left()
            .any(|(episodes, done)| erher_common::eval::share(&listed, id, episodes, done).next().is_some())
    };
    for id in book.eval_duty.review(&listed, owes, Instant::now()) {
        warn!(
            actor = id,
            secs = crate::eval_duty::SILENCE.as_secs(),
            "an actor sent none of its evaluation episodes in time: its share goes to the others \
             (it may evaluate again in 5 minutes, or once it sends one)"
        );
    }
}

/// The last weights broadcast and what happened since: updates done and episodes taken in.
#[derive(Debug)]
struct Broadcast {
    updates: u64,
    episodes: usize,
    at: Instant,
}

impl Broadcast {
    fn new() -> Self {
        Broadcast { updates: 0, episodes: 0, at: Instant::now() }
    }

    /// Publishes the trainer's policy as a new version.
    fn new_version(
        &mut self,
        t: &mut Trainer,
        p: &mut impl WeightsPublisher,
        w: Who<'_, '_>,
    ) -> Result<(), TransportError> {
        t.counters.policy_version += 1;
        self.resend(t, p, w)
    }

    /// Publishes the current version (again), and starts counting from zero.
    fn resend(&mut self, t: &Trainer, p: &mut impl WeightsPublisher, w: Who<'_, '_>) -> Result<(), TransportError> {
        p.publish(&weights_msg(t, w.actors, w.session, w.learner))?;
        *self = Broadcast::new();
        Ok(())
    }
}

/// What a weights message is addressed by: the actors, the open evaluations, the learner.
#[derive(Clone, Copy)]
struct Who<'s, 'a> {
    actors: &'s ActorBook,
    session: &'s Session<'a>,
    learner: u64,
}

const ACTIVE_WINDOW: Duration = Duration::from_secs(60);
/// Actors heard from this recently share the evaluation episodes.
const EVAL_WINDOW: Duration = Duration::from_secs(10);
/// How long a learner that stops on a budget or the target waits for open evaluations.
pub const EVAL_DRAIN: Duration = Duration::from_secs(60);
/// An idle learner re-sends its weights this often, releasing actors that wait for a version
/// whose episodes were lost.
const HEARTBEAT: Duration = Duration::from_secs(1);

/// Opens the run's iceoryx2 node and serves it until a budget, the target success, or a signal;
/// returns the run's summary.
pub fn run(cfg: &Config, run_dir: &Path, opts: &LearnerOptions<'_>) -> anyhow::Result<Summary> {
    let n_params = cfg.actor_shape().n_params();
    let mut icfg = IpcConfig::new(opts.run_id.clone(), cfg.task, n_params);
    icfg.send_timeout = Duration::from_millis(cfg.actors.send_timeout_ms);
    let node = IpcNode::new(&icfg, "learner").context("cannot open the run's iceoryx2 node")?;
    let mut source = node.episode_source()?;
    let mut publisher = node.weights_publisher()?;
    let mut opts = opts.clone();
    if opts.learner == 0 {
        use rand::TryRngCore as _;
        opts.learner = rand::rngs::OsRng.try_next_u64().context("cannot draw the learner incarnation")?.max(1);
    }
    let mut housekeeping = || {
        let c = node.cleanup_dead();
        if c.cleaned > 0 {
            info!(cleaned = c.cleaned, "cleaned up dead actor nodes");
        }
    };
    let Some(remote) = &opts.remote else {
        return serve(cfg, run_dir, &opts, &mut source, &mut publisher, &mut housekeeping);
    };
    let mut zcfg =
        ZenohConfig::new(opts.run_id.clone(), cfg.task, n_params, remote.endpoint.clone(), remote.secret.clone());
    zcfg.send_timeout = icfg.send_timeout;
    // Zenoh reads the accepted credentials from a file (mode 0600), kept out of RUN/remote/, the
    // folder that is copied to actor hosts.
    let znode = ZenohNode::listen(&zcfg, &run_dir.join("zenoh-users"))
        .with_context(|| format!("cannot listen on {} for remote actors", remote.endpoint))?;
    info!(endpoint = %remote.endpoint, "listening for remote actors (Zenoh, authenticated by the run's secret)");
    let mut source = MergedSource::new(source, znode.episode_source()?);
    let mut publisher = Fanout { a: publisher, b: znode.weights_publisher(opts.learner)? };
    let summary = serve(cfg, run_dir, &opts, &mut source, &mut publisher, &mut housekeeping)?;
    let r = source.b.remote_stats();
    info!(taken = r.taken, duplicates = r.duplicates, ahead = r.ahead, queue_full = r.queue_full,
        refused_frames = ?r.refused_frames, refused_connections = r.refused_connections, "remote actors");
    Ok(summary)
}

/// The learner loop over any transport. `housekeeping` runs every few seconds (dead-node cleanup
/// for iceoryx2).
pub fn serve(
    cfg: &Config,
    run_dir: &Path,
    opts: &LearnerOptions<'_>,
    source: &mut impl EpisodeSource,
    publisher: &mut impl WeightsPublisher,
    housekeeping: &mut dyn FnMut(),
) -> anyhow::Result<Summary> {
    tch::set_num_threads(cfg.train.threads as i32);
    let (mut trainer, resumed) = checkpoint::start(cfg, opts.resume)?;
    tch::set_num_threads(trainer.ddpg.intra_op_threads());
    let learner = opts.learner;
    let mut session = Session::start(cfg, run_dir, &trainer, resumed.as_ref(), opts.session)?;
    let mut actors = ActorBook::new();
    publisher.publish(&weights_msg(&trainer, &actors, &session, learner))?;
    let started_ms = if opts.started_ms > 0 { opts.started_ms } else { unix_ms() };
    let ledgers = ledger_dir(run_dir);
    std::fs::create_dir_all(&ledgers).with_context(|| format!("cannot create {}", ledgers.display()))?;
    let episodes_per_epoch = (cfg.train.cycles_per_epoch * cfg.episodes_per_cycle()) as u64;
    let max_lead = cfg.train.updates_per_cycle as u64;
    let mut ingest = Ingest::default();
    let (mut lag_sum, mut lag_n) = (0.0, 0u64);
    let mut next_row_at = (trainer.counters.episodes / episodes_per_epoch + 1) * episodes_per_epoch;
    let (mut last_tick, mut last_cleanup, mut last_behind_log) = (Instant::now(), Instant::now(), Instant::now());
    let mut last_duty_review = Instant::now();
    let mut broadcast = Broadcast::new();
    let mut foreign_evals = 0u64;
    let mut refusals = Refusals::default();
    let threshold = cfg.threshold_at(0).map_or_else(|| "none".to_string(), |t| t.to_string());
    info!(run_id = %opts.run_id, task = %cfg.task, rule = %cfg.effective_rule(), %threshold,
        learner = format!("{learner:016x}"), "learner waiting for actors");
    let mut draining: Option<(StopReason, Instant)> = None;
    // Time spent waiting for data with no update due: what the learner lost to its actors.
    let mut idle = Duration::ZERO;
    let serving = Instant::now();
    let stop_reason = loop {
        // Stopping: a signal at once; a budget or the target once the updates the data allows are
        // done and the open evaluations are in.
        let settled = session.evals_open() == 0 && trainer.updates_due() == 0;
        match (draining, session.stop_reason(&trainer)) {
            (_, Some(StopReason::Signal)) => break StopReason::Signal,
            (Some((r, since)), _) if settled || since.elapsed() > EVAL_DRAIN => break r,
            (None, Some(r)) if settled => break r,
            (None, Some(r)) => {
                info!(open = session.evals_open(), reason = %r, "stopping once the open evaluations are in");
                draining = Some((r, Instant::now()));
            }
            _ => {}
        }
        // Take data only while not behind; otherwise leave it queued (backpressure on actors).
        let mut received = 0;
        if draining.is_some() || trainer.updates_due() <= max_lead {
            let version = trainer.counters.policy_version;
            let (eps, book, refused) = (&mut ingest, &mut actors, &mut refusals);
            // Never past the epoch's end: its row holds exactly its episodes.
            let room = next_row_at.saturating_sub(trainer.counters.episodes).max(1);
            let max = (cfg.episodes_per_cycle() as u64).min(room).max(1) as usize;
            received = source.recv(max, &mut |r| match r {
                Ok(ep) => {
                    if let Some(old) = book.observe(ep.meta.actor_id, ep.meta.incarnation, ep.meta.seq) {
                        eps.restarts.push((ep.meta.actor_id, old));
                    }
                    if let Err(e) = admit(ep, cfg) {
                        refused.count(e.reason(), ep.meta.actor_id, &e);
                    } else if ep.meta.kind.is_eval() {
                        eps.eval.push(ep.clone());
                    } else {
                        eps.lag_sum += version.saturating_sub(ep.meta.policy_version) as f64;
                        eps.lag_n += 1;
                        eps.train.push(ep.clone());
                    }
                }
                // Logged (sparsely) and counted by reason where it was decoded.
                Err(_) => eps.rejected += 1,
            })?;
            for ep in ingest.eval.drain(..) {
                match ep.meta.kind {
                    EpisodeKind::Eval(tag) if ep.meta.learner == learner => {
                        actors.eval_duty.delivered(ep.meta.actor_id);
                        session.record_eval(&mut trainer, &ep, tag);
                    }
                    _ => foreign_evals += 1,
                }
            }
            // While draining, training data is received (the actors' books balance) but no
            // longer trained on: the budget is used up.
            if !ingest.train.is_empty() && draining.is_none() {
                broadcast.episodes += ingest.train.len();
                trainer.ingest(&ingest.train)?;
                session.tick(trainer.counters.env_steps);
                (lag_sum, lag_n) = (lag_sum + ingest.lag_sum, lag_n + ingest.lag_n);
            }
            ingest.train.clear();
            (ingest.lag_sum, ingest.lag_n) = (0.0, 0);
            for (actor, old) in ingest.restarts.drain(..) {
                log_restart(&actors, run_dir, started_ms, actor, old);
            }
        }
        let who = Who { actors: &actors, session: &session, learner };
        let mut worked = received > 0;
        if trainer.updates_due() > 0 {
            trainer.train_step();
            broadcast.updates += 1;
            worked = true;
            // The plan never shortens a version below `weights_every_updates`: look it up only then.
            if broadcast.updates >= cfg.actors.weights_every_updates
                && broadcast.updates >= broadcast_plan(cfg, active(&actors)).every_updates
            {
                broadcast.new_version(&mut trainer, publisher, who)?;
            }
            if trainer.updates_due() > 4 * max_lead && last_behind_log.elapsed() > Duration::from_secs(10) {
                warn!(due = trainer.updates_due(), "learner is behind the configured update ratio");
                last_behind_log = Instant::now();
            }
        }
        if draining.is_none() && trainer.counters.episodes >= next_row_at {
            // The epoch ends: its row waits for the evaluation of the version published now.
            next_row_at += episodes_per_epoch;
            let lag = (lag_n > 0).then(|| lag_sum / lag_n as f64);
            (lag_sum, lag_n) = (0.0, 0);
            let row = session.end_epoch(&mut trainer, lag);
            session.open_eval(row, trainer.counters.policy_version + 1, policy_snapshot(&trainer));
            let who = Who { actors: &actors, session: &session, learner };
            broadcast.new_version(&mut trainer, publisher, who)?;
        }
        if last_tick.elapsed() > Duration::from_millis(20) {
            publisher.tick()?;
            last_tick = Instant::now();
        }
        if last_cleanup.elapsed() > Duration::from_secs(5) {
            housekeeping();
            last_cleanup = Instant::now();
        }
        if last_duty_review.elapsed() > Duration::from_secs(1) {
            review_eval_duty(&mut actors, &session);
            last_duty_review = Instant::now();
        }
        session.checkpoint_if_due(&trainer, &[]);
        if !worked {
            // Caught up and idle: make sure actors waiting for newer weights get them (a new
            // version after any training or data, else the same one now and then).
            let who = Who { actors: &actors, session: &session, learner };
            if draining.is_none() && (broadcast.updates > 0 || broadcast.episodes > 0) {
                broadcast.new_version(&mut trainer, publisher, who)?;
            } else if active(&actors) > 0 && broadcast.at.elapsed() > HEARTBEAT {
                broadcast.resend(&trainer, publisher, who)?;
            }
            let t0 = Instant::now();
            source.wait(Duration::from_millis(20))?;
            idle += t0.elapsed();
        }
    };
    let served = serving.elapsed().as_secs_f64();
    // Nothing is taken (or acknowledged to a remote actor) after this, so the report below counts
    // every episode an actor was told the learner has.
    source.close();
    let st = source.stats().clone();
    let lost = account_losses(&actors, run_dir, started_ms);
    if let Some(l) = &lost {
        let log = if l.lost > 0 { "episodes were lost in flight (actors died)" } else { "no episode lost in flight" };
        info!(
            produced = l.produced,
            received = l.received,
            lost = l.lost,
            lost_in_outbox = l.lost_in_outbox,
            lost_in_flight = l.lost_in_flight,
            unconsumed_at_stop = l.unconsumed,
            earlier_learner = l.before,
            "{log}"
        );
    }
    info!(reason = %stop_reason, received = st.received, accepted = st.accepted, rejected = st.rejected,
        rejected_by_reason = ?st.rejected_by_reason, gaps = st.seq.missing, duplicates = st.duplicates_dropped,
        eval_refused = session.eval_refused, foreign_evals, refused = ?refusals.by_reason,
        idle_secs = format!("{:.1}", idle.as_secs_f64()), served_secs = format!("{served:.1}"), "learner stopping");
    let eval_refused = session.eval_refused;
    let finished = session.finish(&trainer, stop_reason, &[])?;
    let mut report = serde_json::json!({
            "received": st.received, "accepted": st.accepted, "rejected": st.rejected,
            "rejected_by_reason": st.rejected_by_reason, "gaps_missing": st.seq.missing,
            "duplicates_dropped": st.duplicates_dropped, "seq_out_of_range": st.seq_out_of_range,
            "refused_by_reason": refusals.by_reason, "incarnations": st.seq.incarnations,
            "restarts": st.seq.restarts, "stale": st.seq.stale, "shared_actor_ids": st.seq.shared_ids, "ledger": lost,
            "eval_refused": eval_refused, "eval_foreign": foreign_evals,
            "learner_idle_secs": idle.as_secs_f64(), "learner_served_secs": served,
    });
    if let Some((key, value)) = source.extra_report() {
        report[key] = value;
    }
    crate::rundir::write_atomic(&run_dir.join("transport.json"), serde_json::to_string_pretty(&report)?.as_bytes())?;
    finished.into_result(run_dir)
}

/// Logs what the replaced incarnation of a restarted actor produced, and how much of it is lost.
fn log_restart(book: &ActorBook, run_dir: &Path, started_ms: u64, actor: u32, old: u64) {
    let Some(r) = account_losses(book, run_dir, started_ms) else { return };
    match r.incarnations.iter().find(|c| c.actor_id == actor && c.incarnation == old) {
        Some(c) if c.lost_in_outbox + c.lost_in_flight > 0 => warn!(
            actor,
            incarnation = format!("{old:016x}"),
            produced = c.produced,
            received = c.received,
            lost_in_outbox = c.lost_in_outbox,
            lost_in_flight = c.lost_in_flight,
            "actor restarted; episodes of its previous process were lost"
        ),
        Some(c) => info!(
            actor,
            incarnation = format!("{old:016x}"),
            produced = c.produced,
            received = c.received,
            "actor restarted; nothing of its previous process was lost"
        ),
        None => {
            info!(actor, incarnation = format!("{old:016x}"), "actor restarted (its previous process kept no ledger)")
        }
    }
}

/// The learner loop in one process, over the in-process transport, with fake actors that make
/// synthetic episodes (no MuJoCo): the update ratio, the quota and the heartbeat that release
/// them, and the evaluation protocol, end to end.
#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod serve_tests {
    use std::sync::Arc;
    use std::sync::atomic::{AtomicBool, Ordering};

    use erher_common::TaskId;
    use erher_common::quota::Credit;
    use erher_common::transport::inproc::{self, InprocConfig};
    use erher_common::transport::{EpisodeSink, WeightsSubscriber};
    use erher_common::{EpisodeMeta, EvalTag};

    use super::*;
    use crate::row::COLUMNS;

    /// A synthetic episode: `success` decides the last step's flag.
    fn episode(task: TaskId, meta: EpisodeMeta, success: bool) -> Episode {
        let s = task.spec();
        let t = s.max_episode_steps;
        let mut ep = Episode::with_capacity(task, t);
        let v = |i: usize| ((i as f32 + meta.seq as f32) * 0.37).sin() * 0.1;
        ep.obs.extend((0..(t + 1) * s.obs_dim).map(v));
        ep.ag.extend((0..(t + 1) * s.goal_dim).map(|i| v(i + 5)));
        ep.goal.extend((0..s.goal_dim).map(|i| v(i + 9)));
        ep.actions.extend((0..t * s.act_dim).map(|i| v(i + 3)));
        ep.success.extend((0..t).map(|i| if i + 1 == t && success { 1.0 } else { 0.0 }));
        ep.meta = meta;
        ep
    }

    #[derive(Debug, Default)]
    struct FakeStats {
        train: u64,
        eval: u64,
        quota_waits: u64,
        /// Training episodes made but never sent (lost in flight on purpose).
        lost: u32,
        /// Weights messages that repeated the version held (the learner's heartbeat).
        resends: u64,
        /// Training episodes made beyond the per-version limit (by an actor ignoring it).
        over_quota: u64,
    }

    /// How a fake actor departs from `erher-actor run`.
    #[derive(Debug, Clone, Copy)]
    struct Quirks {
        /// Honour the per-version limit and the learner's quota (false: produce without pause).
        obey_quota: bool,
        /// Lose this many training episodes made from version 2 on (never sent).
        lose: u32,
        /// This actor id never runs its evaluation share (sends training episodes only).
        never_eval: Option<u32>,
    }

    const OBEDIENT: Quirks = Quirks { obey_quota: true, lose: 0, never_eval: None };

    /// Obeys the protocol as `erher-actor run` does: evaluation share first (success on even
    /// indices), training episodes while its [`Credit`] allows, then waits for newer weights.
    fn fake_actor(
        id: u32,
        cfg: &Config,
        quirks: Quirks,
        mut sink: impl EpisodeSink,
        mut sub: impl WeightsSubscriber,
        stop: &AtomicBool,
    ) -> FakeStats {
        let mut st = FakeStats::default();
        let mut w = loop {
            if let Some(w) = sub.wait_latest(Duration::from_millis(10)).unwrap() {
                break w;
            }
            if stop.load(Ordering::Relaxed) {
                return st;
            }
        };
        let task = cfg.task;
        let mut credit = Credit::for_config(cfg, w.episode_quota);
        let (mut seq, mut ran) = (0u64, Vec::<(u64, u32)>::new());
        let take = |w: &mut WeightsMsg, n: WeightsMsg, credit: &mut Credit, st: &mut FakeStats| {
            st.resends += u64::from(n.version == w.version);
            credit.on_weights(n.episode_quota);
            *w = n;
        };
        while !stop.load(Ordering::Relaxed) {
            if let Some(n) = sub.latest().unwrap() {
                take(&mut w, n, &mut credit, &mut st);
            }
            let job = w.evals.iter().filter(|_| quirks.never_eval != Some(id)).find_map(|r| {
                erher_common::eval::share(&w.eval_actors, id, r.episodes, r.done)
                    .find(|&i| !ran.contains(&(r.epoch, i)))
                    .map(|i| (r.epoch, r.version, i))
            });
            let meta = |kind, version| EpisodeMeta {
                actor_id: id,
                incarnation: 7,
                seq,
                policy_version: version,
                learner: w.learner,
                kind,
            };
            let ep = match job {
                Some((epoch, version, index)) => {
                    ran.push((epoch, index));
                    st.eval += 1;
                    episode(task, meta(EpisodeKind::Eval(EvalTag { epoch, index }), version), index % 2 == 0)
                }
                None if quirks.obey_quota && !credit.allows() => {
                    st.quota_waits += 1;
                    if let Some(n) = sub.wait_latest(Duration::from_millis(20)).unwrap() {
                        take(&mut w, n, &mut credit, &mut st);
                    }
                    continue;
                }
                None => {
                    st.over_quota += u64::from(!credit.allows());
                    credit.spend();
                    st.train += 1;
                    if w.version >= 2 && st.lost < quirks.lose {
                        st.lost += 1;
                        seq += 1;
                        continue;
                    }
                    episode(task, meta(EpisodeKind::Train, w.version), false)
                }
            };
            while sink.send(&ep).is_err() {
                std::thread::sleep(Duration::from_millis(1));
            }
            seq += 1;
        }
        let _ = sink.flush(Duration::from_millis(100));
        st
    }

    fn small_config() -> Config {
        let mut cfg = Config { task: TaskId::FetchReach, seed: 5, ..Config::default() };
        cfg.ddpg.hidden = 16;
        cfg.ddpg.layers = 1;
        cfg.ddpg.batch_size = 32;
        cfg.ddpg.precision = erher_common::config::Precision::Fp32;
        cfg.train.buffer_size = 10_000;
        cfg.train.cycles_per_epoch = 3;
        cfg.train.episodes_per_cycle = 2;
        cfg.train.updates_per_cycle = 4;
        cfg.train.eval_episodes = 4;
        cfg.actors.weights_every_updates = 4;
        cfg.budget.episodes = Some(18);
        cfg.validate().unwrap();
        cfg
    }

    fn serve_with_actors(cfg: &Config, actors: &[u32]) -> (Summary, Vec<FakeStats>, tempfile::TempDir) {
        serve_with(cfg, actors, OBEDIENT)
    }

    /// Serves `cfg` to fake actors on their own threads; panics if the run does not end within a
    /// minute (a learner and actors waiting on each other).
    fn serve_with(cfg: &Config, actors: &[u32], quirks: Quirks) -> (Summary, Vec<FakeStats>, tempfile::TempDir) {
        let dir = tempfile::tempdir().unwrap();
        let n_params = erher_common::policy::MlpShape::new(13, 16, 1, 4).n_params();
        let mut icfg = InprocConfig::new(cfg.task);
        icfg.queue = 8;
        let (sink, mut source) = inproc::episode_channel(icfg);
        let (mut publisher, sub) = inproc::weights_channel(cfg.task, Some(n_params));
        let stop = Arc::new(AtomicBool::new(false));
        let handles: Vec<_> = actors
            .iter()
            .map(|&id| {
                let (sink, sub, stop, cfg) = (sink.clone(), sub.clone(), stop.clone(), cfg.clone());
                std::thread::spawn(move || fake_actor(id, &cfg, quirks, sink, sub, &stop))
            })
            .collect();
        drop(sink);
        let (done_tx, done_rx) = std::sync::mpsc::channel();
        let (cfg2, path) = (cfg.clone(), dir.path().to_path_buf());
        std::thread::spawn(move || {
            let opts = LearnerOptions { run_id: "inproc".into(), learner: 0xBEEF, ..LearnerOptions::default() };
            let _ = done_tx.send(
                serve(&cfg2, &path, &opts, &mut source, &mut publisher, &mut || {}).map_err(|e| format!("{e:#}")),
            );
        });
        let summary = done_rx
            .recv_timeout(Duration::from_secs(60))
            .expect("the run hung: learner and actors wait on each other")
            .expect("serve");
        stop.store(true, Ordering::Relaxed);
        let stats = handles.into_iter().map(|h| h.join().unwrap()).collect();
        (summary, stats, dir)
    }

    fn rows(dir: &Path) -> Vec<std::collections::HashMap<String, String>> {
        let text = std::fs::read_to_string(dir.join("metrics.csv")).unwrap();
        let mut lines = text.lines();
        let header: Vec<String> = lines.next().unwrap().split(',').map(String::from).collect();
        assert_eq!(header, COLUMNS);
        lines.map(|l| header.iter().cloned().zip(l.split(',').map(String::from)).collect()).collect()
    }

    #[test]
    fn one_actor_every_epoch_evaluated_once_at_the_ratio_with_nothing_in_the_buffer_from_evals() {
        let cfg = small_config();
        let (s, stats, dir) = serve_with_actors(&cfg, &[3]);
        let rows = rows(dir.path());
        assert_eq!(rows.len(), 3, "{rows:?}");
        let mut versions = Vec::new();
        for (e, r) in rows.iter().enumerate() {
            assert_eq!(
                (r["epoch"].as_str(), r["eval_episodes"].as_str(), r["eval_complete"].as_str()),
                (e.to_string().as_str(), "4", "true")
            );
            assert_eq!(r["eval_success"], "0.5", "indices 0 and 2 of 4 succeed: {r:?}");
            // 6 training episodes of 50 steps per epoch; evaluation episodes are neither steps nor stored.
            let want = (300 * (e + 1)).to_string();
            assert_eq!((&r["env_steps"], &r["buffer_transitions"]), (&want, &want), "{r:?}");
            versions.push(r["eval_version"].parse::<u64>().unwrap());
        }
        assert!(versions.windows(2).all(|w| w[0] < w[1]), "{versions:?}");
        assert_eq!(s.env_steps, 50 * s.episodes);
        assert!((18..=20).contains(&s.episodes), "{s:?}");
        // Exactly `updates_per_cycle` per `episodes_per_cycle` (at most one cycle behind).
        assert!(s.updates <= 2 * s.episodes && s.updates + 4 >= 2 * s.episodes, "{s:?}");
        assert_eq!((s.incomplete_evals, s.evals.len(), s.stop_reason.as_str()), (0, 3, "episodes-budget"));
        // The actor made exactly the evaluation episodes asked of it, and waited on the quota.
        assert_eq!(stats[0].eval, 12, "{stats:?}");
        assert!(stats[0].quota_waits > 0 && stats[0].train >= s.episodes, "{stats:?}");
    }

    #[test]
    fn two_actors_share_each_evaluation_without_running_an_episode_twice() {
        let cfg = small_config();
        let (s, stats, dir) = serve_with_actors(&cfg, &[0, 1]);
        let rows = rows(dir.path());
        assert_eq!(rows.len(), 3);
        assert!(rows.iter().all(|r| r["eval_episodes"] == "4" && r["eval_complete"] == "true"), "{rows:?}");
        // Each evaluation's 4 episodes split 2 + 2 (the share follows the ids).
        assert_eq!((stats[0].eval, stats[1].eval), (6, 6), "{stats:?}");
        assert_eq!(s.evals.len(), 3);
    }

    /// An actor id that sends training episodes but never its evaluation share (issue 25: the
    /// epoch rows stayed incomplete for good) is left out of the evaluators after
    /// [`crate::eval_duty::SILENCE`]; the other actor runs its share and every row completes.
    #[test]
    fn an_actor_that_never_evaluates_loses_its_share_and_the_rows_complete() {
        let cfg = small_config();
        let (s, stats, dir) = serve_with(&cfg, &[0, 1], Quirks { never_eval: Some(1), ..OBEDIENT });
        let rows = rows(dir.path());
        assert_eq!(rows.len(), 3, "{s:?}");
        assert!(rows.iter().all(|r| r["eval_episodes"] == "4" && r["eval_complete"] == "true"), "{rows:?}");
        assert_eq!(stats[1].eval, 0, "{stats:?}");
        assert_eq!(stats[0].eval, 12, "{stats:?}");
    }

    /// An actor whose whole share of a version is lost in flight waits for newer weights while the
    /// learner, having received nothing, has nothing to train on: only the heartbeat (the same
    /// version re-sent after a second idle) releases it, and the run completes.
    #[test]
    fn the_heartbeat_releases_an_actor_whose_episodes_were_lost() {
        // No lead: an episode held in hand would reach the learner and release the actor itself.
        let mut cfg = small_config();
        cfg.actors.lead_episodes = 0;
        let quota = cfg.max_episodes_per_version();
        let (s, stats, dir) = serve_with(&cfg, &[0], Quirks { obey_quota: true, lose: quota, never_eval: None });
        assert_eq!(stats[0].lost, quota, "{stats:?}");
        assert!(stats[0].resends >= 1, "no heartbeat reached the actor: {stats:?}");
        assert_eq!((s.stop_reason.as_str(), s.evals.len()), ("episodes-budget", 3), "{s:?}");
        assert!(s.episodes >= 18 && s.env_steps == 50 * s.episodes, "{s:?}");
        assert_eq!(rows(dir.path()).len(), 3);
    }

    /// An actor that ignores its quota floods the queue: the learner takes data only while its
    /// updates are not behind, so the update ratio and the epoch boundaries still hold (and the
    /// episodes beyond the budget are never taken).
    #[test]
    fn a_flooding_actor_is_held_back_and_the_ratio_holds() {
        let cfg = small_config();
        let (s, stats, dir) = serve_with(&cfg, &[0], Quirks { obey_quota: false, lose: 0, never_eval: None });
        assert!(stats[0].over_quota > 0, "the actor kept to its quota: {stats:?}");
        assert!(stats[0].train > s.episodes, "{stats:?} {s:?}");
        // 4 updates per 2 episodes, at most one cycle of updates short at the stop.
        assert!(s.updates <= 2 * s.episodes && s.updates + 4 >= 2 * s.episodes, "{s:?}");
        let rows = rows(dir.path());
        assert_eq!(rows.len(), 3);
        for (e, r) in rows.iter().enumerate() {
            assert_eq!(r["env_steps"], (300 * (e + 1)).to_string(), "{r:?}");
            assert_eq!(r["eval_episodes"], "4", "{r:?}");
        }
    }
}
