//! The episode loop of an actor, as named steps over any transport.
//!
//! [`Actor::start`] waits for the learner's first weights. Then each pass of [`Actor::run`]:
//! [`Actor::make_room`] (at most [`OUTBOX_BOUND`] episodes pending, else flush) →
//! [`Actor::take_newer_weights`] → [`Actor::next_episode`] (this actor's share of an open
//! evaluation first; else a training episode while its [`erher_common::quota::Credit`] allows;
//! else deliver what is queued and wait for newer weights) → [`Actor::hand_over`] (stamp the
//! episode and give it to the sink). At the stop, [`Actor::finish`]: a bounded final flush.

use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use erher_common::ledger::LedgerWriter;
use erher_common::transport::{EpisodeSink, TransportError, WeightsSubscriber};
use erher_common::wire::WeightsMsg;
use erher_common::{Episode, EpisodeKind, EpisodeMeta, EvalTag};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use super::RunError;
use super::follow::Follow;
use super::setup::ActorSetup;
use super::weights::{EvalJob, WeightsState};
use crate::env::GoalEnv;
use crate::rollout::{self, Scratch};

/// Episodes that may wait in the outbox before the actor stops producing and only flushes.
pub const OUTBOX_BOUND: usize = 4;
/// Longest single wait (weights poll, flush slice) between two checks of the stop flag.
const WAIT_SLICE: Duration = Duration::from_millis(250);
/// Pause between two flush attempts while the learner is unreachable.
const RETRY_PAUSE: Duration = Duration::from_millis(100);
/// Interval of the "still waiting" log lines.
const LOG_EVERY: Duration = Duration::from_secs(5);

/// What an actor did, logged as one line at exit.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Episodes produced and accepted by the sink (`seq` of the next one).
    pub episodes: u64,
    /// Episodes delivered to the learner.
    pub delivered: u64,
    /// Evaluation episodes among `episodes`.
    pub eval_episodes: u64,
    /// Distinct weights versions received.
    pub weights_versions: u64,
    /// The last weights version used.
    pub last_version: Option<u64>,
    /// Episodes still undelivered at exit (lost).
    pub pending_lost: u64,
    /// Whether the actor stopped because of SIGTERM/SIGINT.
    pub signalled: bool,
}

/// An actor between its first weights and its stop.
pub struct Actor<'a> {
    setup: &'a ActorSetup,
    env: &'a mut dyn GoalEnv,
    sink: &'a mut dyn EpisodeSink,
    weights: &'a mut dyn WeightsSubscriber,
    stop: &'a AtomicBool,
    ledger: &'a mut Option<LedgerWriter>,
    follow: Follow,
    state: WeightsState,
    /// The env and exploration stream (evaluation episodes use their own seeds).
    rng: ChaCha8Rng,
    /// The episode being made (reused: no allocation in the step loop).
    ep: Episode,
    scratch: Scratch,
    /// `seq` of the next episode.
    seq: u64,
    summary: RunSummary,
}

/// What [`Actor::next_episode`] came to.
enum Next {
    /// An episode of this kind is in [`Actor::ep`].
    Made(EpisodeKind),
    /// Newer weights arrived while waiting: begin the pass again.
    Again,
    Stopped,
}

/// Runs an actor over any transport: waits for the first weights, then produces episodes until
/// `stop` is set or `setup.max_episodes` are delivered, then flushes for at most the send timeout.
pub fn produce(
    setup: &ActorSetup,
    env: &mut dyn GoalEnv,
    sink: &mut dyn EpisodeSink,
    weights: &mut dyn WeightsSubscriber,
    stop: &AtomicBool,
    ledger: &mut Option<LedgerWriter>,
) -> Result<RunSummary, RunError> {
    match Actor::start(setup, env, sink, weights, stop, ledger)? {
        Some(actor) => actor.run(),
        None => Ok(RunSummary { signalled: true, ..RunSummary::default() }),
    }
}

impl<'a> Actor<'a> {
    /// Waits for the learner's first weights; `None` if stopped first.
    pub fn start(
        setup: &'a ActorSetup,
        env: &'a mut dyn GoalEnv,
        sink: &'a mut dyn EpisodeSink,
        weights: &'a mut dyn WeightsSubscriber,
        stop: &'a AtomicBool,
        ledger: &'a mut Option<LedgerWriter>,
    ) -> Result<Option<Self>, RunError> {
        let mut follow = Follow::new(setup.run_id.clone());
        let Some(mut first) = wait_first_weights(weights, &mut follow, stop)? else { return Ok(None) };
        let state = WeightsState::new(setup, &mut first)?;
        tracing::info!(version = state.version, learner = format!("{:016x}", state.learner), "first weights received");
        Ok(Some(Actor {
            setup,
            env,
            sink,
            weights,
            stop,
            ledger,
            follow,
            state,
            rng: ChaCha8Rng::seed_from_u64(setup.rng_seed),
            ep: Episode::with_capacity(setup.task, setup.task.spec().max_episode_steps),
            scratch: Scratch::default(),
            seq: 0,
            summary: RunSummary { weights_versions: 1, ..RunSummary::default() },
        }))
    }

    /// Produces episodes until stopped or `max_episodes` are made, then [`Self::finish`]es.
    pub fn run(mut self) -> Result<RunSummary, RunError> {
        while !self.stopped() && self.setup.max_episodes.is_none_or(|m| self.seq < m) {
            if !self.make_room()? {
                break;
            }
            self.note_ledger(self.seq);
            self.take_newer_weights()?;
            match self.next_episode()? {
                Next::Made(kind) => {
                    if !self.hand_over(kind)? {
                        break;
                    }
                }
                Next::Again => {}
                Next::Stopped => break,
            }
        }
        self.finish()
    }

    fn stopped(&self) -> bool {
        self.stop.load(Ordering::Relaxed)
    }

    /// Flushes while more than [`OUTBOX_BOUND`] episodes are pending; `false` if stopped first.
    fn make_room(&mut self) -> Result<bool, TransportError> {
        if self.sink.pending() <= OUTBOX_BOUND {
            return Ok(true);
        }
        self.drain(OUTBOX_BOUND)
    }

    /// Takes the newest weights message, if one arrived (it may grant a share).
    fn take_newer_weights(&mut self) -> Result<(), RunError> {
        if let Some(mut w) = self.follow.latest(self.weights, None)? {
            self.summary.weights_versions += u64::from(self.state.apply(&mut w)?);
        }
        Ok(())
    }

    /// Makes the next episode: this actor's share of an open evaluation first, else a training
    /// episode if the credit allows one, else waits for newer weights.
    fn next_episode(&mut self) -> Result<Next, RunError> {
        if let Some(job) = self.state.next_eval(self.setup.actor_id)? {
            return self.evaluate(job).map(Next::Made);
        }
        if !self.state.credit.allows() {
            return self.wait_for_credit();
        }
        let explore = Some(self.setup.explore);
        rollout::run_episode(
            self.env,
            &mut self.state.policy,
            explore,
            &mut self.rng,
            &mut self.scratch,
            &mut self.ep,
        )?;
        self.ep.meta.policy_version = self.state.version;
        self.state.credit.spend();
        Ok(Next::Made(EpisodeKind::Train))
    }

    /// One evaluation episode: deterministic, the evaluated weights, the evaluation's own seed.
    fn evaluate(&mut self, job: EvalJob) -> Result<EpisodeKind, RunError> {
        let seed = erher_common::eval::eval_seed(self.setup.run_seed, job.epoch, job.index);
        let mut eval_rng = ChaCha8Rng::seed_from_u64(seed);
        rollout::run_episode(
            self.env,
            &mut self.state.eval_policy,
            None,
            &mut eval_rng,
            &mut self.scratch,
            &mut self.ep,
        )?;
        self.ep.meta.policy_version = job.version;
        Ok(EpisodeKind::Eval(EvalTag { epoch: job.epoch, index: job.index }))
    }

    /// Out of credit: delivers what is queued (the learner needs it to make new weights), then
    /// waits for a weights message that grants a share (a newer credit serial or another
    /// learner; the heartbeat re-sends the same version with a newer serial).
    fn wait_for_credit(&mut self) -> Result<Next, RunError> {
        if !self.drain(0)? {
            return Ok(Next::Stopped);
        }
        let mut log = Every { last: Some(Instant::now()) };
        loop {
            if self.stopped() {
                return Ok(Next::Stopped);
            }
            if let Some(mut w) = self.follow.latest(self.weights, Some(WAIT_SLICE))? {
                self.summary.weights_versions += u64::from(self.state.apply(&mut w)?);
                return Ok(Next::Again);
            }
            if log.due() {
                let (version, limit) = (self.state.version, self.state.credit.limit());
                tracing::info!(version, limit, "waiting for newer weights (per-version episode limit)");
            }
        }
    }

    /// Stamps the episode made and hands it to the sink, waiting for room while the outbox is
    /// full; `false` if stopped with it still unaccepted (then it is lost, and counted).
    fn hand_over(&mut self, kind: EpisodeKind) -> Result<bool, RunError> {
        let setup = self.setup;
        self.ep.meta = EpisodeMeta {
            actor_id: setup.actor_id,
            incarnation: setup.incarnation,
            seq: self.seq,
            policy_version: self.ep.meta.policy_version,
            learner: self.state.learner,
            kind,
        };
        // Counted as produced before it is handed over: a kill from here on loses it visibly.
        self.note_ledger(self.seq + 1);
        loop {
            match self.sink.send(&self.ep) {
                Ok(r) => {
                    self.summary.delivered += r.delivered as u64;
                    break;
                }
                Err(TransportError::OutboxFull { capacity }) => {
                    tracing::warn!(capacity, "outbox full; waiting for the learner before queueing more");
                    if !self.drain(0)? {
                        self.summary.pending_lost += 1;
                        return Ok(false);
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        self.seq += 1;
        self.summary.episodes = self.seq;
        self.summary.eval_episodes += u64::from(kind.is_eval());
        self.note_ledger(self.seq);
        Ok(true)
    }

    /// Delivers everything (with `--max-episodes`, until signalled), then flushes for at most the
    /// send timeout; what is still pending is lost, and counted.
    fn finish(mut self) -> Result<RunSummary, RunError> {
        if self.follow.ignored > 0 {
            tracing::warn!(
                ignored = self.follow.ignored,
                "weights messages of learners that do not own the run were ignored"
            );
        }
        self.drain(0)?;
        if self.sink.pending() > 0 {
            let r = self.sink.flush(self.setup.send_timeout)?;
            self.summary.delivered += r.delivered as u64;
        }
        self.note_ledger(self.seq);
        self.summary.pending_lost += self.sink.pending() as u64;
        self.summary.last_version = Some(self.state.version);
        self.summary.signalled = self.stopped();
        Ok(self.summary)
    }

    fn drain(&mut self, target: usize) -> Result<bool, TransportError> {
        drain(self.sink, target, self.stop, &mut self.summary)
    }

    fn note_ledger(&mut self, produced: u64) {
        note_ledger(self.ledger, produced, self.summary.delivered);
    }
}

/// Waits (polling in slices, no spinning) for the first weights; `None` if stopped first.
fn wait_first_weights(
    weights: &mut dyn WeightsSubscriber,
    follow: &mut Follow,
    stop: &AtomicBool,
) -> Result<Option<WeightsMsg>, TransportError> {
    let started = Instant::now();
    let mut log = Every { last: Some(started) };
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if let Some(msg) = follow.latest(weights, Some(WAIT_SLICE))? {
            return Ok(Some(msg));
        }
        if log.due() {
            tracing::info!(waited_s = started.elapsed().as_secs(), "waiting for the learner's first weights");
        }
    }
}

/// Flushes until at most `target` episodes are pending; `false` if stopped first.
fn drain(
    sink: &mut dyn EpisodeSink,
    target: usize,
    stop: &AtomicBool,
    summary: &mut RunSummary,
) -> Result<bool, TransportError> {
    let mut log = Every { last: None };
    while sink.pending() > target {
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        let r = sink.flush(WAIT_SLICE)?;
        summary.delivered += r.delivered as u64;
        if sink.pending() <= target {
            break;
        }
        if log.due() {
            let stall = r.stall.map_or_else(|| "–".to_string(), |s| s.to_string());
            tracing::warn!(pending = sink.pending(), %stall, "not producing: waiting for the learner");
        }
        std::thread::sleep(RETRY_PAUSE);
    }
    Ok(true)
}

/// Updates the ledger; a ledger that cannot be written is dropped with one warning (the counts are
/// bookkeeping, not a reason to stop producing).
fn note_ledger(ledger: &mut Option<LedgerWriter>, produced: u64, delivered: u64) {
    if let Some(w) = ledger
        && let Err(e) = w.record(produced, delivered)
    {
        tracing::warn!(error = %e, "cannot update the episode ledger; lost episodes of this actor will not be counted");
        *ledger = None;
    }
}

/// Rate-limits "still waiting" log lines.
struct Every {
    last: Option<Instant>,
}

impl Every {
    fn due(&mut self) -> bool {
        let due = self.last.is_none_or(|t| t.elapsed() >= LOG_EVERY);
        if due {
            self.last = Some(Instant::now());
        }
        due
    }
}
