//! The actor/learner transport: four object-safe traits and their three implementations:
//! iceoryx2 shared memory on one host ([`ipc`]), Zenoh over TCP from other hosts ([`zenoh`]) and
//! in-process channels for unit tests ([`inproc`]).
//!
//! | Trait | Side | Semantics |
//! |---|---|---|
//! | [`EpisodeSink`] | actor | lossless: an accepted episode is delivered or stays in a bounded local outbox |
//! | [`EpisodeSource`] | learner | non-blocking drain plus a blocking [`EpisodeSource::wait`] with a deadline; validates every message |
//! | [`WeightsPublisher`] | learner | newest wins, never blocks the learner |
//! | [`WeightsSubscriber`] | actor | the newest weights since the last call; a late actor gets the current ones at once |
//!
//! Implementations: [`inproc`] (channels in one process: tests and the single-process mode) and
//! [`ipc`] (iceoryx2 shared memory between processes). Both encode and decode through
//! [`crate::wire`], so validation is the same.
//!
//! ## The outbox (actor side)
//!
//! An [`EpisodeSink`] owns a bounded FIFO outbox of encoded episodes. [`EpisodeSink::send`]
//! encodes the episode, appends it, and then delivers from the front for at most the sink's send
//! timeout. Anything not delivered stays queued and goes out first on the next `send` or
//! [`EpisodeSink::flush`]; the [`SendReport`] says how many are still pending and why
//! ([`Stall`]). Only when the outbox is full *and* cannot be drained does `send` refuse the new
//! episode with [`TransportError::OutboxFull`]; the caller still owns it then. Nothing is ever
//! dropped silently. While no learner is reachable, delivery attempts back off (1 ms doubling to
//! 50 ms sleeps), so a waiting actor does not spin.
//!
//! ## Threads
//!
//! iceoryx2 `ipc::Service` ports are `!Send`: create the [`ipc`] endpoints on the thread that
//! uses them. The traits therefore do not require `Send`.

pub mod inproc;
pub mod ipc;
pub mod merge;
pub mod seq;
pub mod zenoh;

use std::collections::{BTreeMap, VecDeque};
use std::time::{Duration, Instant};

use crate::episode::Episode;
use crate::task::TaskId;
use crate::wire::{self, EpisodeHeader, WeightsMsg, WireError};

pub use seq::{SeqEvent, SeqTotals, SeqTracker};

/// Transport failures. Validation failures of received messages are not errors of the call: they
/// are reported per message (see [`EpisodeSource::recv`]) and counted.
#[derive(Debug, thiserror::Error)]
pub enum TransportError {
    #[error("invalid run id `{run_id}`: {reason}")]
    InvalidRunId { run_id: String, reason: &'static str },
    #[error("invalid transport config: {field} {reason}")]
    InvalidConfig { field: &'static str, reason: String },
    #[error("outbox full: {capacity} episodes are already waiting for the learner")]
    OutboxFull { capacity: usize },
    #[error("cannot encode: {0}")]
    Encode(#[from] WireError),
    #[error("{what} too large: {len} f32, the transport was sized for at most {max}")]
    TooLarge { what: &'static str, len: usize, max: usize },
    #[error("wrong task: the transport carries {expected}, the message is for {got}")]
    WrongTask { expected: TaskId, got: TaskId },
    #[error("iceoryx2 {op} failed: {source}")]
    Ipc { op: &'static str, source: Box<dyn std::error::Error + Send + Sync> },
    #[error("zenoh {op} failed: {reason}")]
    Zenoh { op: &'static str, reason: String },
    #[error("{path}: {reason}")]
    Secret { path: String, reason: String },
    #[error("I/O error on {path}: {source}")]
    Io { path: String, source: std::io::Error },
    #[error(
        "shared memory too small: {path} has {free_mb:.1} MB free, this run needs about {needed_mb:.1} MB; \
         enlarge it (e.g. `mount -o remount,size=1G /dev/shm`, docker --shm-size) or run fewer actors"
    )]
    ShmTooSmall { path: String, free_mb: f64, needed_mb: f64 },
}

impl TransportError {
    /// An iceoryx2 failure of `op`, keeping the error itself (its `Display` and its type).
    pub(crate) fn ipc(op: &'static str, e: impl std::error::Error + Send + Sync + 'static) -> Self {
        TransportError::Ipc { op, source: Box::new(e) }
    }
}

/// Why some episodes are still in the outbox after a send or flush.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Stall {
    /// Nobody received the episode (no learner yet, or it is restarting): it will be resent.
    NoLearner,
    /// A learner is connected but did not take the episode within the timeout (it is stalled or
    /// dead): it will be resent.
    Timeout,
}

impl std::fmt::Display for Stall {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stall::NoLearner => "no learner",
            Stall::Timeout => "learner not taking episodes",
        })
    }
}

/// Outcome of [`EpisodeSink::send`] / [`EpisodeSink::flush`].
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SendReport {
    /// Episodes delivered by this call (older queued ones included).
    pub delivered: usize,
    /// Episodes still in the outbox afterwards.
    pub pending: usize,
    /// Why `pending > 0`, if it is.
    pub stall: Option<Stall>,
}

/// Actor side of the episode flow.
pub trait EpisodeSink {
    /// Queues `ep` and delivers the outbox in order for at most the sink's send timeout.
    ///
    /// `Ok` means the episode was accepted (delivered or queued); see [`SendReport`].
    /// [`TransportError::OutboxFull`] means it was *not* accepted; keep it and retry later.
    fn send(&mut self, ep: &Episode) -> Result<SendReport, TransportError>;

    /// Delivers queued episodes for at most `timeout` (e.g. at shutdown).
    fn flush(&mut self, timeout: Duration) -> Result<SendReport, TransportError>;

    /// Episodes waiting in the outbox.
    fn pending(&self) -> usize;
}

/// A message the source refused: why, and the (untrusted) header it came with.
#[derive(Debug, Clone, Copy)]
pub struct Rejected<'a> {
    pub error: &'a WireError,
    pub header: &'a EpisodeHeader,
}

/// Counters of an [`EpisodeSource`].
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct SourceStats {
    /// Messages taken from the transport.
    pub received: u64,
    /// Valid episodes handed to the callback.
    pub accepted: u64,
    /// Invalid messages (handed to the callback as [`Rejected`]).
    pub rejected: u64,
    /// `rejected` split by [`WireError::reason`].
    pub rejected_by_reason: BTreeMap<&'static str, u64>,
    /// Valid but already-seen episodes (same actor, incarnation and an old seq): dropped, not
    /// handed to the callback.
    pub duplicates_dropped: u64,
    /// Valid episodes with an unbelievable sequence jump (forged or corrupted): dropped.
    pub seq_out_of_range: u64,
    /// Sequence bookkeeping over the accepted episodes.
    pub seq: SeqTotals,
}

/// Callback of [`EpisodeSource::recv`]: a valid episode (borrowed; copy what you keep) or a
/// rejection.
pub type RecvFn<'a> = dyn FnMut(Result<&Episode, Rejected<'_>>) + 'a;

/// Learner side of the episode flow.
pub trait EpisodeSource {
    /// Takes up to `max` messages that have arrived, without blocking, validates each and calls
    /// `out` once per message (duplicates excepted). Returns how many messages were taken.
    fn recv(&mut self, max: usize, out: &mut RecvFn<'_>) -> Result<usize, TransportError>;

    /// Blocks until a message may have arrived or `timeout` passed. Returns `true` if woken by
    /// activity (a spurious `true` is possible), `false` on timeout. Does not spin.
    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError>;

    /// Counters since creation.
    fn stats(&self) -> &SourceStats;

    /// Stops taking messages: once it returns, nothing more is taken, counted or acknowledged, so
    /// the counters a final report reads next are what the senders were told (a transport with
    /// acknowledgements leaves later messages unacknowledged: their senders keep them). Nothing
    /// to do by default (no acknowledgements).
    fn close(&mut self) {}

    /// Periodic upkeep, every few seconds: iceoryx2 removes what dead actor processes left
    /// behind (their nodes, ports and queues). Nothing to do by default.
    fn housekeeping(&mut self) {}

    /// Counters particular to this transport, for the run's `transport.json` (e.g. the Zenoh
    /// side's), as `(key, value)`; none by default.
    fn extra_report(&self) -> Option<(&'static str, serde_json::Value)> {
        None
    }
}

/// Learner side of the weights flow.
pub trait WeightsPublisher {
    /// Publishes `msg`, replacing older unread weights. Never blocks on slow actors.
    fn publish(&mut self, msg: &WeightsMsg) -> Result<(), TransportError>;

    /// Periodic housekeeping (call every ~10–100 ms): lets actors that appeared since the last
    /// publish receive the current weights without waiting for the next one.
    fn tick(&mut self) -> Result<(), TransportError> {
        Ok(())
    }
}

/// Actor side of the weights flow.
pub trait WeightsSubscriber {
    /// The newest valid weights received since the last call (older ones are skipped), or
    /// `None`. Non-blocking. Invalid messages are logged, counted in [`Self::rejected`] and
    /// skipped.
    fn latest(&mut self) -> Result<Option<WeightsMsg>, TransportError>;

    /// Like [`Self::latest`], but waits (without spinning) up to `timeout` for a message.
    fn wait_latest(&mut self, timeout: Duration) -> Result<Option<WeightsMsg>, TransportError>;

    /// Number of invalid weights messages received.
    fn rejected(&self) -> u64;
}

// ---------------------------------------------------------------------------------------------
// Shared machinery of the implementations.

/// One encoded episode.
#[derive(Debug, Clone)]
pub(crate) struct Encoded {
    pub header: EpisodeHeader,
    pub payload: Vec<f32>,
}

/// Result of one delivery attempt of the front of the outbox.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Attempt {
    Delivered,
    NotReached,
    TimedOut,
}

/// A way to push one encoded episode towards the learner. `limit` bounds how long the attempt may
/// block on a full queue.
pub(crate) trait Link {
    fn attempt(&mut self, msg: &Encoded, limit: Duration) -> Result<Attempt, TransportError>;
    /// Called once a flush stalls (e.g. to clean up a dead learner).
    fn on_stall(&mut self, _stall: Stall) {}
}

/// Longest wait any call honours (longer timeouts are clamped): one day.
pub(crate) const MAX_WAIT: Duration = Duration::from_secs(86_400);

/// `now + timeout` without overflow (timeouts are clamped to [`MAX_WAIT`]).
pub(crate) fn deadline_after(timeout: Duration) -> Instant {
    Instant::now() + timeout.min(MAX_WAIT)
}

const BACKOFF_MIN: Duration = Duration::from_millis(1);
const BACKOFF_MAX: Duration = Duration::from_millis(50);

/// The bounded FIFO outbox of an [`EpisodeSink`].
#[derive(Debug)]
pub(crate) struct Outbox {
    queue: VecDeque<Encoded>,
    spare: Vec<Vec<f32>>,
    capacity: usize,
    stalled: Option<Stall>,
}

impl Outbox {
    pub fn new(capacity: usize) -> Self {
        Outbox { queue: VecDeque::new(), spare: Vec::new(), capacity: capacity.max(1), stalled: None }
    }

    pub fn len(&self) -> usize {
        self.queue.len()
    }

    /// Encodes `ep`, appends it if there is room, and flushes for at most `timeout`.
    pub fn send(
        &mut self,
        ep: &Episode,
        max_payload: usize,
        link: &mut dyn Link,
        timeout: Duration,
    ) -> Result<SendReport, TransportError> {
        let mut payload = self.spare.pop().unwrap_or_default();
        let header = match wire::encode_episode(ep, &mut payload) {
            Ok(h) => h,
            Err(e) => {
                self.spare.push(payload);
                return Err(e.into());
            }
        };
        self.push_raw(Encoded { header, payload }, max_payload, link, timeout)
    }

    /// Appends an already encoded message (not validated) and flushes.
    pub fn push_raw(
        &mut self,
        msg: Encoded,
        max_payload: usize,
        link: &mut dyn Link,
        timeout: Duration,
    ) -> Result<SendReport, TransportError> {
        if msg.payload.len() > max_payload {
            let len = msg.payload.len();
            self.spare.push(msg.payload);
            return Err(TransportError::TooLarge { what: "episode payload", len, max: max_payload });
        }
        let deadline = deadline_after(timeout);
        let mut delivered = 0;
        if self.queue.len() >= self.capacity {
            let r = self.flush_until(link, deadline)?;
            delivered = r.delivered;
            if self.queue.len() >= self.capacity {
                self.spare.push(msg.payload);
                return Err(TransportError::OutboxFull { capacity: self.capacity });
            }
        }
        self.queue.push_back(msg);
        let mut r = self.flush_until(link, deadline)?;
        r.delivered += delivered;
        Ok(r)
    }

    pub fn flush(&mut self, link: &mut dyn Link, timeout: Duration) -> Result<SendReport, TransportError> {
        self.flush_until(link, deadline_after(timeout))
    }

    fn flush_until(&mut self, link: &mut dyn Link, deadline: Instant) -> Result<SendReport, TransportError> {
        let mut delivered = 0;
        let mut backoff = BACKOFF_MIN;
        let stall = loop {
            let Some(front) = self.queue.front() else {
                break None;
            };
            let limit = deadline.saturating_duration_since(Instant::now());
            match link.attempt(front, limit)? {
                Attempt::Delivered => {
                    delivered += 1;
                    backoff = BACKOFF_MIN;
                    if let Some(done) = self.queue.pop_front() {
                        self.spare.push(done.payload);
                        self.spare.truncate(4);
                    }
                }
                Attempt::NotReached => {
                    let now = Instant::now();
                    if now >= deadline {
                        break Some(Stall::NoLearner);
                    }
                    std::thread::sleep(backoff.min(deadline - now));
                    backoff = (backoff * 2).min(BACKOFF_MAX);
                }
                Attempt::TimedOut => break Some(Stall::Timeout),
            }
        };
        if stall != self.stalled {
            match stall {
                Some(s) => {
                    tracing::warn!(pending = self.queue.len(), reason = %s, "episodes are waiting for the learner")
                }
                None if self.stalled.is_some() => {
                    tracing::info!(delivered, "learner reachable again, outbox drained")
                }
                None => {}
            }
            self.stalled = stall;
        }
        if let Some(s) = stall {
            link.on_stall(s);
        }
        Ok(SendReport { delivered, pending: self.queue.len(), stall })
    }
}

/// Whether the `n`-th occurrence of something is logged: 1, 2, …, 10, 20, …, 100, 200, … (so a
/// flood is visible without flooding the log).
pub(crate) fn sparse(n: u64) -> bool {
    let mut p = 1;
    while n >= p * 10 {
        p *= 10;
    }
    n.is_multiple_of(p)
}

/// Decoding, counting and sequence tracking shared by the [`EpisodeSource`] implementations.
#[derive(Debug)]
pub(crate) struct SourceCore {
    task: TaskId,
    scratch: Episode,
    stats: SourceStats,
    tracker: SeqTracker,
}

impl SourceCore {
    pub fn new(task: TaskId) -> Self {
        SourceCore {
            task,
            scratch: Episode::with_capacity(task, task.spec().max_episode_steps),
            stats: SourceStats::default(),
            tracker: SeqTracker::new(),
        }
    }

    pub fn stats(&self) -> &SourceStats {
        &self.stats
    }

    /// Validates one message and reports it to `out`.
    pub fn handle(&mut self, header: &EpisodeHeader, payload: &[f32], out: &mut RecvFn<'_>) {
        self.stats.received += 1;
        match wire::decode_episode(header, payload, self.task, &mut self.scratch) {
            Ok(()) => {
                let m = self.scratch.meta;
                let shared_before = self.tracker.totals().shared_ids;
                let ev = self.tracker.observe(m.actor_id, m.incarnation, m.seq);
                self.stats.seq = self.tracker.totals();
                if self.stats.seq.shared_ids > shared_before {
                    tracing::warn!(
                        actor_id = m.actor_id,
                        incarnation = m.incarnation,
                        "two live processes send as this actor id (a replaced incarnation keeps sending): \
                         give each actor host its own ids (deploy/actors.sh --first-id)"
                    );
                }
                match ev {
                    SeqEvent::InOrder | SeqEvent::StaleIncarnation { .. } => {}
                    SeqEvent::NewIncarnation { previous, first_seq } => tracing::info!(
                        actor_id = m.actor_id,
                        incarnation = m.incarnation,
                        ?previous,
                        first_seq,
                        "new actor incarnation"
                    ),
                    SeqEvent::Gap { missing } => tracing::warn!(
                        actor_id = m.actor_id,
                        incarnation = m.incarnation,
                        seq = m.seq,
                        missing,
                        "episodes missing from an actor's sequence"
                    ),
                    SeqEvent::Duplicate { expected } => {
                        self.stats.duplicates_dropped += 1;
                        if sparse(self.stats.duplicates_dropped) {
                            tracing::warn!(
                                actor_id = m.actor_id,
                                seq = m.seq,
                                expected,
                                total = self.stats.duplicates_dropped,
                                "duplicate episode dropped"
                            );
                        }
                        return;
                    }
                    SeqEvent::OutOfRange { expected } => {
                        self.stats.seq_out_of_range += 1;
                        if sparse(self.stats.seq_out_of_range) {
                            tracing::warn!(
                                actor_id = m.actor_id,
                                seq = m.seq,
                                expected,
                                total = self.stats.seq_out_of_range,
                                "episode with an unbelievable sequence number dropped (forged or corrupted)"
                            );
                        }
                        return;
                    }
                }
                self.stats.accepted += 1;
                out(Ok(&self.scratch));
            }
            Err(error) => {
                self.stats.rejected += 1;
                let n = self.stats.rejected_by_reason.entry(error.reason()).or_insert(0);
                *n += 1;
                // The one log line of a rejection (the receiver only counts it); sparse, so a flood
                // is seen without flooding the log: the exact counts are in the stats.
                if sparse(*n) {
                    tracing::warn!(actor_id = header.actor_id, seq = header.seq, %error, total = *n, "episode rejected");
                }
                out(Err(Rejected { error: &error, header }));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn traits_are_object_safe_and_inproc_endpoints_are_send() {
        fn send<T: Send>(_: &T) {}
        let (sink, source) = inproc::episode_channel(inproc::InprocConfig::new(TaskId::FetchPush));
        let (publisher, sub) = inproc::weights_channel(TaskId::FetchPush, None);
        send(&sink);
        send(&source);
        send(&publisher);
        send(&sub);
        let sink: Box<dyn EpisodeSink> = Box::new(sink);
        let source: Box<dyn EpisodeSource> = Box::new(source);
        let publisher: Box<dyn WeightsPublisher> = Box::new(publisher);
        let sub: Box<dyn WeightsSubscriber> = Box::new(sub);
        assert_eq!(sink.pending(), 0);
        assert_eq!(source.stats().received, 0);
        assert_eq!(sub.rejected(), 0);
        drop(publisher);
    }
}
