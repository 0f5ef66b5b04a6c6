//! The distributed learner as an object: [`Learner::run`] is its loop, and each step of the loop
//! is a method with the state it owns.
//!
//! One pass: [`Learner::stop_due`] (a signal at once; a budget or the target once drained) →
//! [`Learner::take_episodes`] (only while not behind on updates) → [`Learner::train_and_broadcast`]
//! (one update, a new version when the plan says so) → [`Learner::end_epoch_if_due`] (the row
//! waits for the evaluation of the version published then) → [`Learner::housekeeping`] (ticks,
//! dead nodes, evaluation duty, checkpoints) → [`Learner::idle`] when nothing was done. At the stop,
//! [`Learner::finish`] writes `transport.json` and the run's wrap-up.

use std::path::Path;
use std::time::{Duration, Instant};

use anyhow::Context;
use erher_common::config::Config;
use erher_common::quota::broadcast_plan;
use erher_common::transport::{EpisodeSource, TransportError, WeightsPublisher};
use erher_common::{Episode, EpisodeKind};
use tracing::{info, warn};

use super::ledgers::{self, account_losses, log_restart};
use super::weights::{active, policy_snapshot, review_eval_duty, weights_msg};
use super::{EVAL_DRAIN, HEARTBEAT, LearnerOptions, unix_ms};
use crate::loops::admission::{Refusals, admit};
use crate::loops::delivery::ActorBook;
use crate::loops::session::{Session, StopReason};
use crate::run::checkpoint;
use crate::run::rundir::Summary;
use crate::trainer::Trainer;

/// The learner loop's state over an episode source `S` and a weights publisher `P`.
pub(crate) struct Learner<'a, S: EpisodeSource, P: WeightsPublisher> {
    cfg: &'a Config,
    run_dir: &'a Path,
    /// This learner's incarnation, on every weights message.
    id: u64,
    /// When this learner process started (Unix ms).
    started_ms: u64,
    source: &'a mut S,
    publisher: &'a mut P,
    trainer: Trainer,
    session: Session<'a>,
    actors: ActorBook,
    broadcast: Broadcast,
    /// Advances with each message that grants the actors a share ([`WeightsMsg::credit_serial`]).
    ///
    /// [`WeightsMsg::credit_serial`]: erher_common::wire::WeightsMsg::credit_serial
    credit_serial: u64,
    intake: Intake,
    /// The budget or target stop being drained, and since when.
    draining: Option<(StopReason, Instant)>,
    clocks: Clocks,
    /// Time spent waiting for data with no update due: what the learner lost to its actors.
    idle: Duration,
    serving: Instant,
}

/// What the learner takes in: this receive's episodes, the epoch's policy lag, and the counts of
/// what it refused.
#[derive(Debug, Default)]
struct Intake {
    train: Vec<Episode>,
    eval: Vec<Episode>,
    /// `(actor_id, replaced incarnation)` of restarts seen in this receive.
    restarts: Vec<(u32, u64)>,
    /// Episodes at which the current epoch ends: its row holds exactly its episodes.
    next_row_at: u64,
    episodes_per_epoch: u64,
    /// Versions behind of the epoch's training episodes when they were taken.
    lag: Mean,
    /// Evaluation episodes of other learners' requests (an earlier process of the run).
    foreign_evals: u64,
    refusals: Refusals,
}

/// A running mean.
#[derive(Debug, Default, Clone, Copy)]
struct Mean {
    sum: f64,
    n: u64,
}

impl Mean {
    fn add(&mut self, x: f64) {
        self.sum += x;
        self.n += 1;
    }

    /// The mean so far (none without values), and a fresh start.
    fn take(&mut self) -> Option<f64> {
        let m = (self.n > 0).then(|| self.sum / self.n as f64);
        *self = Mean::default();
        m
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
}

/// A periodic chore: due once `period` has passed since it was last due.
#[derive(Debug)]
struct Every {
    period: Duration,
    last: Instant,
}

impl Every {
    fn new(period: Duration) -> Self {
        Every { period, last: Instant::now() }
    }

    fn due(&mut self) -> bool {
        let due = self.last.elapsed() > self.period;
        if due {
            self.last = Instant::now();
        }
        due
    }
}

/// The learner's periodic chores.
#[derive(Debug)]
struct Clocks {
    /// The publisher's tick (late-joining actors get the current weights).
    tick: Every,
    /// The source's housekeeping (iceoryx2 dead-node cleanup).
    cleanup: Every,
    /// Which actors owe their evaluation share for too long.
    duty_review: Every,
    /// The "behind the update ratio" warning.
    behind_log: Every,
}

impl<'a, S: EpisodeSource, P: WeightsPublisher> Learner<'a, S, P> {
    /// Builds (or resumes) the trainer and the session, and publishes the first weights.
    pub(crate) fn start(
        cfg: &'a Config,
        run_dir: &'a Path,
        opts: &LearnerOptions<'_>,
        source: &'a mut S,
        publisher: &'a mut P,
    ) -> anyhow::Result<Self> {
        tch::set_num_threads(cfg.train.threads as i32);
        let (trainer, resumed) = checkpoint::start(cfg, opts.resume)?;
        tch::set_num_threads(trainer.ddpg.intra_op_threads());
        let session = Session::start(cfg, run_dir, &trainer, resumed.as_ref(), opts.session)?;
        let mut actors = ActorBook::new();
        publisher.publish(&weights_msg(&trainer, &mut actors, &session, opts.learner, 0))?;
        let ledgers = ledgers::ledger_dir(run_dir);
        std::fs::create_dir_all(&ledgers).with_context(|| format!("cannot create {}", ledgers.display()))?;
        let episodes_per_epoch = (cfg.train.cycles_per_epoch * cfg.episodes_per_cycle()) as u64;
        let intake = Intake {
            next_row_at: (trainer.counters().episodes / episodes_per_epoch + 1) * episodes_per_epoch,
            episodes_per_epoch,
            ..Intake::default()
        };
        let threshold = cfg.threshold_at(0).map_or_else(|| "none".to_string(), |t| t.to_string());
        info!(run_id = %opts.run_id, task = %cfg.task, rule = %cfg.effective_rule(), %threshold,
            learner = format!("{:016x}", opts.learner), "learner waiting for actors");
        Ok(Learner {
            cfg,
            run_dir,
            id: opts.learner,
            started_ms: if opts.started_ms > 0 { opts.started_ms } else { unix_ms() },
            source,
            publisher,
            trainer,
            session,
            actors,
            broadcast: Broadcast::new(),
            credit_serial: 0,
            intake,
            draining: None,
            clocks: Clocks {
                tick: Every::new(Duration::from_millis(20)),
                cleanup: Every::new(Duration::from_secs(5)),
                duty_review: Every::new(Duration::from_secs(1)),
                behind_log: Every::new(Duration::from_secs(10)),
            },
            idle: Duration::ZERO,
            serving: Instant::now(),
        })
    }

    /// Serves until a budget, the target success, or a signal; returns the run's summary.
    pub(crate) fn run(mut self) -> anyhow::Result<Summary> {
        let reason = loop {
            if let Some(r) = self.stop_due() {
                break r;
            }
            let received = self.take_episodes()?;
            let trained = self.train_and_broadcast()?;
            self.end_epoch_if_due()?;
            self.housekeeping()?;
            if received == 0 && !trained {
                self.idle()?;
            }
        };
        self.finish(reason)
    }

    /// Updates the learner may be ahead of before it stops taking data: one cycle's.
    fn max_lead(&self) -> u64 {
        self.cfg.train.updates_per_cycle as u64
    }

    /// Whether to stop now: at a signal at once; at a budget or the target once the updates the
    /// data allows are done and the open evaluations are in, or after [`EVAL_DRAIN`] (until then
    /// the learner drains: it takes no more training data).
    fn stop_due(&mut self) -> Option<StopReason> {
        let settled = self.session.evals_open() == 0 && self.trainer.updates_due() == 0;
        match (self.draining, self.session.stop_reason(&self.trainer)) {
            (_, Some(StopReason::Signal)) => Some(StopReason::Signal),
            (Some((r, since)), _) if settled || since.elapsed() > EVAL_DRAIN => Some(r),
            (None, Some(r)) if settled => Some(r),
            (None, Some(r)) => {
                info!(open = self.session.evals_open(), reason = %r, "stopping once the open evaluations are in");
                self.draining = Some((r, Instant::now()));
                None
            }
            _ => None,
        }
    }

    /// Takes what has arrived, unless behind on updates: then the episodes wait in the actors'
    /// queues, whose backpressure slows the actors. Evaluation episodes go to the session,
    /// training episodes to the trainer (while draining they are received, so the actors' books
    /// balance, but not trained on). Returns how many messages were taken.
    fn take_episodes(&mut self) -> anyhow::Result<usize> {
        if self.draining.is_none() && self.trainer.updates_due() > self.max_lead() {
            return Ok(0);
        }
        let received = self.receive()?;
        self.record_evals();
        self.ingest_training()?;
        for (actor, old) in std::mem::take(&mut self.intake.restarts) {
            log_restart(&self.actors, self.run_dir, self.started_ms, actor, old);
        }
        Ok(received)
    }

    /// Receives at most a cycle's episodes, never past the epoch's end, sorting them by kind and
    /// refusing those the config does not admit.
    fn receive(&mut self) -> Result<usize, TransportError> {
        let room = self.intake.next_row_at.saturating_sub(self.trainer.counters().episodes).max(1);
        let max = (self.cfg.episodes_per_cycle() as u64).min(room).max(1) as usize;
        let (cfg, book, intake) = (self.cfg, &mut self.actors, &mut self.intake);
        self.source.recv(max, &mut |r| {
            // A message the transport refused is logged (sparsely) and counted by reason there.
            let Ok(ep) = r else { return };
            if let Some(old) = book.observe(ep.meta.actor_id, ep.meta.incarnation, ep.meta.seq) {
                intake.restarts.push((ep.meta.actor_id, old));
            }
            if let Err(e) = admit(ep, cfg) {
                intake.refusals.count(e.reason(), ep.meta.actor_id, &e);
            } else if ep.meta.kind.is_eval() {
                intake.eval.push(ep.clone());
            } else {
                intake.train.push(ep.clone());
            }
        })
    }

    /// Hands this learner's evaluation episodes to the session (which writes the rows they
    /// complete); counts those of other learners.
    fn record_evals(&mut self) {
        let mut eval = std::mem::take(&mut self.intake.eval);
        for ep in eval.drain(..) {
            match ep.meta.kind {
                EpisodeKind::Eval(tag) if ep.meta.learner == self.id => {
                    self.actors.eval_duty.delivered(ep.meta.actor_id);
                    self.session.record_eval(&mut self.trainer, &ep, tag);
                }
                _ => self.intake.foreign_evals += 1,
            }
        }
        self.intake.eval = eval;
    }

    /// Inserts the training episodes received (with ranked HER) and notes their policy lag.
    fn ingest_training(&mut self) -> anyhow::Result<()> {
        let mut train = std::mem::take(&mut self.intake.train);
        if !train.is_empty() && self.draining.is_none() {
            let version = self.trainer.counters().policy_version;
            for ep in &train {
                self.intake.lag.add(version.saturating_sub(ep.meta.policy_version) as f64);
            }
            self.broadcast.episodes += train.len();
            self.trainer.ingest(&train)?;
            self.session.tick(self.trainer.counters().env_steps);
        }
        train.clear();
        self.intake.train = train;
        Ok(())
    }

    /// One update if one is due, and a new weights version when the broadcast plan says so.
    /// Returns whether it trained.
    fn train_and_broadcast(&mut self) -> Result<bool, TransportError> {
        if self.trainer.updates_due() == 0 {
            return Ok(false);
        }
        self.trainer.train_step();
        self.broadcast.updates += 1;
        // The plan never shortens a version below `weights_every_updates`: look it up only then.
        if self.broadcast.updates >= self.cfg.actors.weights_every_updates
            && self.broadcast.updates >= broadcast_plan(self.cfg, active(&self.actors)).every_updates
        {
            self.new_version()?;
        }
        let due = self.trainer.updates_due();
        if due > 4 * self.max_lead() && self.clocks.behind_log.due() {
            warn!(due, "learner is behind the configured update ratio");
        }
        Ok(true)
    }

    /// At the epoch's last episode: its row, which waits for the evaluation of the version
    /// published now. That message announces the evaluation and grants no training episodes (it
    /// repeats the credit serial): one more share per epoch would queue up at a busy learner, and
    /// policy lag would grow with every epoch.
    fn end_epoch_if_due(&mut self) -> Result<(), TransportError> {
        if self.draining.is_some() || self.trainer.counters().episodes < self.intake.next_row_at {
            return Ok(());
        }
        self.intake.next_row_at += self.intake.episodes_per_epoch;
        let lag = self.intake.lag.take();
        let row = self.session.end_epoch(&mut self.trainer, lag);
        let version = self.trainer.counters().policy_version + 1;
        self.session.open_eval_for_actors(row, version, policy_snapshot(&self.trainer));
        self.announce()
    }

    /// The periodic chores: the publisher's tick, the source's housekeeping, the evaluation duty
    /// review, and a checkpoint when the timer asks for one.
    fn housekeeping(&mut self) -> Result<(), TransportError> {
        if self.clocks.tick.due() {
            self.publisher.tick()?;
        }
        if self.clocks.cleanup.due() {
            self.source.housekeeping();
        }
        if self.clocks.duty_review.due() {
            review_eval_duty(&mut self.actors, &self.session);
        }
        self.session.checkpoint_if_due(&self.trainer, &[]);
        Ok(())
    }

    /// Caught up, with nothing received: makes sure actors waiting for newer weights get them (a
    /// new version after any training or data, else the same one now and then: the heartbeat
    /// that releases an actor whose episodes were lost), then waits briefly for data. Both grant
    /// the actors a share: the learner has taken all that reached it and has no update due, so
    /// the share goes to actors that are waiting or mid-rollout, not to a queue at the learner.
    fn idle(&mut self) -> Result<(), TransportError> {
        if self.draining.is_none() && (self.broadcast.updates > 0 || self.broadcast.episodes > 0) {
            self.new_version()?;
        } else if active(&self.actors) > 0 && self.broadcast.at.elapsed() > HEARTBEAT {
            self.resend()?;
        }
        let t0 = Instant::now();
        self.source.wait(Duration::from_millis(20))?;
        self.idle += t0.elapsed();
        Ok(())
    }

    /// Publishes the trainer's policy as a new version that grants nothing (the one announcing an
    /// epoch's evaluation): the updates and episodes counted toward the next plan version and the
    /// heartbeat's clock go on, so the next granting message comes when it would have without it.
    fn announce(&mut self) -> Result<(), TransportError> {
        self.trainer.publish_version();
        let msg = weights_msg(&self.trainer, &mut self.actors, &self.session, self.id, self.credit_serial);
        self.publisher.publish(&msg)
    }

    /// Publishes the trainer's policy as a new version that grants the actors a share.
    fn new_version(&mut self) -> Result<(), TransportError> {
        self.trainer.publish_version();
        self.resend()
    }

    /// Publishes the current version (again) with a new credit serial, so that it grants the
    /// actors a share, and starts counting from zero. The only place the serial advances: every
    /// granting message comes through here, and [`Self::announce`] (which grants nothing) does not.
    fn resend(&mut self) -> Result<(), TransportError> {
        self.credit_serial += 1;
        let msg = weights_msg(&self.trainer, &mut self.actors, &self.session, self.id, self.credit_serial);
        self.publisher.publish(&msg)?;
        self.broadcast = Broadcast::new();
        Ok(())
    }

    /// Closes the source, accounts lost episodes, writes the rows still waiting, the final
    /// checkpoint, `summary.json` and `transport.json`.
    fn finish(self, reason: StopReason) -> anyhow::Result<Summary> {
        let served = self.serving.elapsed().as_secs_f64();
        // Nothing is taken (or acknowledged to a remote actor) after this, so the report below
        // counts every episode an actor was told the learner has.
        self.source.close();
        let st = self.source.stats().clone();
        let lost = account_losses(&self.actors, self.run_dir, self.started_ms);
        if let Some(l) = &lost {
            let log =
                if l.lost > 0 { "episodes were lost in flight (actors died)" } else { "no episode lost in flight" };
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
        let (intake, session, idle) = (&self.intake, &self.session, self.idle.as_secs_f64());
        info!(%reason, received = st.received, accepted = st.accepted, rejected = st.rejected,
            rejected_by_reason = ?st.rejected_by_reason, gaps = st.seq.missing, duplicates = st.duplicates_dropped,
            eval_refused = session.eval_refused, foreign_evals = intake.foreign_evals, refused = ?intake.refusals.by_reason,
            idle_secs = format!("{idle:.1}"), served_secs = format!("{served:.1}"), "learner stopping");
        let mut report = serde_json::json!({
                "received": st.received, "accepted": st.accepted, "rejected": st.rejected,
                "rejected_by_reason": st.rejected_by_reason, "gaps_missing": st.seq.missing,
                "duplicates_dropped": st.duplicates_dropped, "seq_out_of_range": st.seq_out_of_range,
                "refused_by_reason": intake.refusals.by_reason, "incarnations": st.seq.incarnations,
                "restarts": st.seq.restarts, "stale": st.seq.stale, "shared_actor_ids": st.seq.shared_ids, "ledger": lost,
                "eval_refused": session.eval_refused, "eval_foreign": intake.foreign_evals,
                "learner_idle_secs": idle, "learner_served_secs": served,
        });
        if let Some((key, value)) = self.source.extra_report() {
            report[key] = value;
        }
        let finished = self.session.finish(&self.trainer, reason, &[])?;
        crate::run::rundir::write_atomic(
            &self.run_dir.join("transport.json"),
            serde_json::to_string_pretty(&report)?.as_bytes(),
        )?;
        finished.into_result(self.run_dir)
    }
}
