//! The actor's side of the Zenoh transport: the episode sink (outbox until acknowledged, resend,
//! learner presence from its beacon) and the weights subscriber (newest wins, asks the learner's
//! queryable when it has nothing).

use std::collections::VecDeque;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use zenoh::Wait as _;
use zenoh::qos::CongestionControl;

use super::frame::{self, Ack, Beacon, FrameKey, Kind};
use super::{BEACON_TIMEOUT, RESEND_AFTER, ZenohConfig, lock, zerr};
use crate::episode::Episode;
use crate::task::TaskId;
use crate::transport::{EpisodeSink, SendReport, Stall, TransportError, WeightsSubscriber, deadline_after, sparse};
use crate::wire::{self, WeightsMsg};

/// Longest single wait for acks (then the resend and presence checks run again: a learner that
/// reappears is sent the unacknowledged episodes within this).
const ACK_SLICE: Duration = Duration::from_millis(50);
/// An actor that got no weights for this long asks the learner for the current ones.
const ASK_AFTER: Duration = Duration::from_secs(5);

#[derive(Debug, Default)]
struct AckState {
    /// `(actor_id, incarnation)` of this sink's episodes, once the first is sent.
    whose: Option<(u32, u64)>,
    /// Every episode before this one is held by the learner.
    next: u64,
}

#[derive(Debug, Default)]
struct Presence {
    last: Option<Instant>,
    learner: u64,
    /// How often a learner (re)appeared: a change makes the sink resend at once.
    appearances: u64,
}

#[derive(Default)]
struct SinkShared {
    acks: Mutex<AckState>,
    acked: Condvar,
    presence: Mutex<Presence>,
    refused: AtomicU64,
}

fn refuse(counter: &AtomicU64, what: &str, e: &frame::FrameError) {
    let n = counter.fetch_add(1, Ordering::Relaxed) + 1;
    if sparse(n) {
        tracing::warn!(reason = e.reason(), error = %e, total = n, "{what} from the network refused");
    }
}

#[derive(Debug)]
struct Pending {
    seq: u64,
    /// The episode body; its base is set and the frame sealed at each send.
    body: Vec<u8>,
    sent: Option<Instant>,
}

/// An actor's episode sink over Zenoh. An episode leaves the outbox only when the learner
/// acknowledges it; see the module docs of [`super`] for the protocol.
pub struct ZenohEpisodeSink {
    shared: Arc<SinkShared>,
    publisher: zenoh::pubsub::Publisher<'static>,
    frames: FrameKey,
    queue: VecDeque<Pending>,
    capacity: usize,
    send_timeout: Duration,
    max_payload: usize,
    seen_appearances: u64,
    resent: u64,
    buf: Vec<f32>,
    sealed: Vec<u8>,
    _acks: zenoh::pubsub::Subscriber<()>,
    _beacon: zenoh::pubsub::Subscriber<()>,
}

impl std::fmt::Debug for ZenohEpisodeSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohEpisodeSink").field("pending", &self.queue.len()).field("resent", &self.resent).finish()
    }
}

impl ZenohEpisodeSink {
    pub(super) fn new(
        session: &zenoh::Session,
        cfg: &ZenohConfig,
        frames: &FrameKey,
    ) -> Result<ZenohEpisodeSink, TransportError> {
        let shared = Arc::new(SinkShared::default());
        let publisher = session
            .declare_publisher(cfg.key("episodes"))
            // Block: a full link queue slows the actor instead of dropping (Zenoh closes a link
            // blocked for 5 s; what it held is resent after reconnecting).
            .congestion_control(CongestionControl::Block)
            .wait()
            .map_err(|e| zerr("declare the episode publisher", e))?;
        let (sh, key) = (Arc::clone(&shared), frames.clone());
        let acks = session
            .declare_subscriber(cfg.key("acks"))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let ack = match key.open(Kind::Ack, &bytes).and_then(Ack::parse) {
                    Ok(a) => a,
                    Err(e) => return refuse(&sh.refused, "ack", &e),
                };
                let mut st = lock(&sh.acks);
                if st.whose == Some((ack.actor_id, ack.incarnation)) && ack.next_seq > st.next {
                    st.next = ack.next_seq;
                    sh.acked.notify_all();
                }
            })
            .wait()
            .map_err(|e| zerr("declare the ack subscriber", e))?;
        let (sh, key) = (Arc::clone(&shared), frames.clone());
        let beacon = session
            .declare_subscriber(cfg.key("beacon"))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let b = match key.open(Kind::Beacon, &bytes).and_then(Beacon::parse) {
                    Ok(b) => b,
                    Err(e) => return refuse(&sh.refused, "beacon", &e),
                };
                let mut p = lock(&sh.presence);
                let gone = p.last.is_none_or(|t| t.elapsed() > BEACON_TIMEOUT);
                if gone || p.learner != b.learner {
                    p.appearances += 1;
                    p.learner = b.learner;
                }
                p.last = Some(Instant::now());
            })
            .wait()
            .map_err(|e| zerr("declare the beacon subscriber", e))?;
        Ok(ZenohEpisodeSink {
            shared,
            publisher,
            frames: frames.clone(),
            queue: VecDeque::new(),
            capacity: cfg.outbox.max(1),
            send_timeout: cfg.send_timeout,
            max_payload: wire::payload_len(cfg.task, cfg.task.spec().max_episode_steps),
            seen_appearances: 0,
            resent: 0,
            buf: Vec::new(),
            sealed: Vec::new(),
            _acks: acks,
            _beacon: beacon,
        })
    }

    /// Episodes sent more than once so far.
    pub fn resent(&self) -> u64 {
        self.resent
    }

    /// How often a learner's beacon appeared after a silence of [`BEACON_TIMEOUT`] (1 for a link
    /// that never broke; each outage or learner restart adds one).
    pub fn learner_appearances(&self) -> u64 {
        lock(&self.shared.presence).appearances
    }

    /// Frames (acks, beacons) refused so far.
    pub fn refused(&self) -> u64 {
        self.shared.refused.load(Ordering::Relaxed)
    }

    /// Whether a learner's beacon was heard within [`BEACON_TIMEOUT`].
    pub fn learner_present(&self) -> bool {
        lock(&self.shared.presence).last.is_some_and(|t| t.elapsed() <= BEACON_TIMEOUT)
    }

    /// Drops what the learner acknowledged; returns how many.
    fn pop_acked(&mut self) -> usize {
        let next = lock(&self.shared.acks).next;
        let mut n = 0;
        while self.queue.front().is_some_and(|p| p.seq < next) {
            self.queue.pop_front();
            n += 1;
        }
        n
    }

    /// Sends what was never sent, and everything unacknowledged for [`RESEND_AFTER`] or since a
    /// learner (re)appeared.
    fn transmit_due(&mut self) -> Result<(), TransportError> {
        let appearances = lock(&self.shared.presence).appearances;
        let again = appearances != self.seen_appearances;
        if again && appearances > 1 {
            let unacked = self.queue.iter().filter(|p| p.sent.is_some()).count();
            tracing::info!(appearances, unacked, "learner reachable again; resending what it did not acknowledge");
        }
        self.seen_appearances = appearances;
        // The oldest unacknowledged episode: where a learner that does not know this actor starts.
        let base = self.queue.front().map_or(0, |p| p.seq);
        for p in &mut self.queue {
            let due = match p.sent {
                None => true,
                Some(t) => again || t.elapsed() >= RESEND_AFTER,
            };
            if !due {
                continue;
            }
            if p.sent.is_some() {
                self.resent += 1;
            }
            frame::set_base(&mut p.body, base);
            self.frames.seal_into(Kind::Episode, &p.body, &mut self.sealed);
            self.publisher.put(self.sealed.as_slice()).wait().map_err(|e| zerr("publish an episode", e))?;
            p.sent = Some(Instant::now());
        }
        Ok(())
    }

    /// Sends and collects acks until at most `keep` episodes are pending or `deadline` passes.
    fn pump(&mut self, keep: usize, deadline: Instant) -> Result<SendReport, TransportError> {
        let mut delivered = 0;
        loop {
            delivered += self.pop_acked();
            self.transmit_due()?;
            let now = Instant::now();
            if self.queue.len() <= keep || now >= deadline {
                break;
            }
            let st = lock(&self.shared.acks);
            let next = st.next;
            let slice = ACK_SLICE.min(deadline - now);
            drop(
                self.shared
                    .acked
                    .wait_timeout_while(st, slice, |s| s.next == next)
                    .unwrap_or_else(std::sync::PoisonError::into_inner),
            );
        }
        delivered += self.pop_acked();
        let pending = self.queue.len();
        let stall = (pending > 0).then(|| if self.learner_present() { Stall::Timeout } else { Stall::NoLearner });
        Ok(SendReport { delivered, pending, stall })
    }
}

impl EpisodeSink for ZenohEpisodeSink {
    fn send(&mut self, ep: &Episode) -> Result<SendReport, TransportError> {
        let header = wire::encode_episode(ep, &mut self.buf)?;
        if self.buf.len() > self.max_payload {
            return Err(TransportError::TooLarge {
                what: "episode payload",
                len: self.buf.len(),
                max: self.max_payload,
            });
        }
        {
            let mut st = lock(&self.shared.acks);
            let whose = (header.actor_id, header.incarnation);
            if st.whose != Some(whose) {
                *st = AckState { whose: Some(whose), next: 0 };
            }
        }
        let mut delivered = 0;
        if self.queue.len() >= self.capacity {
            let r = self.pump(self.capacity - 1, deadline_after(self.send_timeout))?;
            delivered = r.delivered;
            if self.queue.len() >= self.capacity {
                return Err(TransportError::OutboxFull { capacity: self.capacity });
            }
        }
        let mut body = Vec::new();
        frame::episode_body(0, &header, &self.buf, &mut body);
        self.queue.push_back(Pending { seq: header.seq, body, sent: None });
        // Non-blocking: send, take the acks that are in; the outbox holds the rest.
        let mut r = self.pump(usize::MAX, Instant::now())?;
        r.delivered += delivered;
        Ok(r)
    }

    fn flush(&mut self, timeout: Duration) -> Result<SendReport, TransportError> {
        self.pump(0, deadline_after(timeout))
    }

    fn pending(&self) -> usize {
        self.queue.len()
    }
}

// ---------------------------------------------------------------------------------------------
// Weights.

#[derive(Default)]
struct WeightsShared {
    /// The newest frame, and whether it answers a query (rather than being a publish).
    newest: Mutex<Option<(Vec<u8>, bool)>>,
    arrived: Condvar,
}

/// An actor's weights subscriber over Zenoh.
pub struct ZenohWeightsSubscriber {
    shared: Arc<WeightsShared>,
    session: zenoh::Session,
    key: String,
    frames: FrameKey,
    task: TaskId,
    n_params: usize,
    rejected: u64,
    last_arrival: Option<Instant>,
    last_ask: Option<Instant>,
    /// `(learner, version, credit serial)` last handed out: an older version of the same learner
    /// is skipped.
    last: Option<(u64, u64, u64)>,
    payload: Vec<f32>,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl std::fmt::Debug for ZenohWeightsSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohWeightsSubscriber").field("rejected", &self.rejected).field("last", &self.last).finish()
    }
}

impl ZenohWeightsSubscriber {
    pub(super) fn new(
        session: &zenoh::Session,
        cfg: &ZenohConfig,
        frames: &FrameKey,
    ) -> Result<ZenohWeightsSubscriber, TransportError> {
        let shared = Arc::new(WeightsShared::default());
        let sh = Arc::clone(&shared);
        let subscriber = session
            .declare_subscriber(cfg.key("weights"))
            .callback(move |sample| {
                *lock(&sh.newest) = Some((sample.payload().to_bytes().into_owned(), false));
                sh.arrived.notify_all();
            })
            .wait()
            .map_err(|e| zerr("declare the weights subscriber", e))?;
        Ok(ZenohWeightsSubscriber {
            shared,
            session: session.clone(),
            key: cfg.key("weights"),
            frames: frames.clone(),
            task: cfg.task,
            n_params: cfg.n_params,
            rejected: 0,
            last_arrival: None,
            last_ask: None,
            last: None,
            payload: Vec::new(),
            _subscriber: subscriber,
        })
    }

    /// Asks the learner's queryable for the current weights when none came for [`ASK_AFTER`]
    /// (a new actor, or one whose link was down); the answer arrives like a publish.
    fn ask_if_starved(&mut self) {
        let starved = self.last_arrival.is_none_or(|t| t.elapsed() >= ASK_AFTER);
        let asked_lately = self.last_ask.is_some_and(|t| t.elapsed() < Duration::from_secs(1));
        if !starved || asked_lately {
            return;
        }
        self.last_ask = Some(Instant::now());
        let sh = Arc::clone(&self.shared);
        let asked = self
            .session
            .get(self.key.as_str())
            .callback(move |reply| {
                if let Ok(sample) = reply.result() {
                    let mut newest = lock(&sh.newest);
                    if newest.is_none() {
                        *newest = Some((sample.payload().to_bytes().into_owned(), true));
                    }
                    sh.arrived.notify_all();
                }
            })
            .timeout(Duration::from_secs(2))
            .wait();
        if let Err(e) = asked {
            tracing::debug!(error = %e, "cannot ask the learner for weights");
        }
    }

    fn decode(&mut self, bytes: &[u8]) -> Result<WeightsMsg, String> {
        let body = self.frames.open(Kind::Weights, bytes).map_err(|e| e.to_string())?;
        let h = frame::parse_weights(body, &mut self.payload).map_err(|e| e.to_string())?;
        let mut msg = WeightsMsg::empty(self.task);
        wire::decode_weights(&h, &self.payload, self.task, Some(self.n_params), &mut msg).map_err(|e| e.to_string())?;
        Ok(msg)
    }
}

impl WeightsSubscriber for ZenohWeightsSubscriber {
    fn latest(&mut self) -> Result<Option<WeightsMsg>, TransportError> {
        self.ask_if_starved();
        let Some((bytes, answer)) = lock(&self.shared.newest).take() else {
            return Ok(None);
        };
        self.last_arrival = Some(Instant::now());
        match self.decode(&bytes) {
            Ok(msg) => {
                // Every publish counts (the actor's credit decides whether it grants); an answer to
                // a query only if it brings a newer version or credit serial (a heartbeat keeps
                // the version and advances the serial: it must release a waiting actor even when
                // only the answer to its query got through).
                let seen =
                    self.last.is_some_and(|(l, v, s)| l == msg.learner && msg.version <= v && msg.credit_serial <= s);
                let older = self.last.is_some_and(|(l, v, _)| l == msg.learner && msg.version < v);
                if older || (answer && seen) {
                    return Ok(None);
                }
                self.last = Some((msg.learner, msg.version, msg.credit_serial));
                Ok(Some(msg))
            }
            Err(error) => {
                self.rejected += 1;
                tracing::warn!(%error, total = self.rejected, "weights from the network rejected");
                Ok(None)
            }
        }
    }

    fn wait_latest(&mut self, timeout: Duration) -> Result<Option<WeightsMsg>, TransportError> {
        let deadline = deadline_after(timeout);
        loop {
            if let Some(m) = self.latest()? {
                return Ok(Some(m));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            let newest = lock(&self.shared.newest);
            drop(
                self.shared
                    .arrived
                    .wait_timeout_while(newest, (deadline - now).min(Duration::from_millis(250)), |n| n.is_none())
                    .unwrap_or_else(std::sync::PoisonError::into_inner),
            );
        }
    }

    fn rejected(&self) -> u64 {
        self.rejected
    }
}
