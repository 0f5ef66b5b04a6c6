//! The learner's side of the Zenoh transport: the episode source (authenticate, gate, queue,
//! acknowledge), the weights publisher (publish, beacon, answer late joiners), and the count of
//! refused connections.

use std::collections::{BTreeMap, VecDeque};
use std::sync::{Arc, Condvar, Mutex};
use std::time::{Duration, Instant};

use zenoh::Wait as _;
use zenoh::qos::CongestionControl;

use super::frame::{self, Ack, Beacon, FrameKey, Kind};
use super::gate::{Gate, Verdict};
use super::{AuthRefusals, BEACON_EVERY, ZenohConfig, lock, zerr};
use crate::task::TaskId;
use crate::transport::{EpisodeSource, RecvFn, SourceCore, SourceStats, TransportError, WeightsPublisher, sparse};
use crate::wire::{self, EpisodeHeader, WeightsMsg};

/// Remote episodes the learner holds before it refuses more (unacknowledged: they are resent).
pub const QUEUE_CAP: usize = 1024;

/// Counters of the Zenoh side of the learner (besides the [`SourceStats`] every source has).
#[derive(Debug, Clone, Default, PartialEq, Eq, serde::Serialize)]
pub struct RemoteStats {
    /// Frames that arrived on the episodes key.
    pub frames: u64,
    /// Episodes taken (in sequence) into the learner's queue.
    pub taken: u64,
    /// Resends of episodes already held (dropped, acknowledged again).
    pub duplicates: u64,
    /// Episodes after a hole (dropped until the actor resends from the hole).
    pub ahead: u64,
    /// Episodes refused because the queue was full (resent later).
    pub queue_full: u64,
    /// Episodes of incarnations beyond the gate's bound.
    pub too_many_incarnations: u64,
    /// Frames that failed authentication or framing, by reason.
    pub refused_frames: BTreeMap<&'static str, u64>,
    /// Connections refused during Zenoh's authentication (wrong secret, run, or none).
    pub refused_connections: u64,
    /// Episodes taken but not yet handed to the learner (at a stop: taken, never trained on).
    pub queued: u64,
}

// ---------------------------------------------------------------------------------------------
// Episodes.

struct Inbox {
    queue: VecDeque<(EpisodeHeader, Vec<f32>)>,
    gate: Gate,
    stats: RemoteStats,
    /// Set by [`EpisodeSource::close`]: frames are then ignored (not counted, not acknowledged).
    closed: bool,
    /// Where a frame's episode is decoded before it may take a gate entry.
    scratch: crate::episode::Episode,
}

/// What one episode frame did: whether it was queued, and the ack to send.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct Handled {
    taken: bool,
    ack: Option<Ack>,
}

/// One episode frame from the network, in order: authenticate (tag), bound its size, parse the
/// envelope, run the wire checks, and only then let the gate decide. Every refusal is counted
/// by reason in `inbox.stats` (and logged sparsely); nothing before the gate can take a slot.
fn handle_episode_frame(key: &FrameKey, task: TaskId, inbox: &mut Inbox, bytes: &[u8], now: Instant) -> Handled {
    let nothing = Handled { taken: false, ack: None };
    if inbox.closed {
        return nothing;
    }
    inbox.stats.frames += 1;
    let max_body =
        frame::BASE_BYTES + EpisodeHeader::BYTES + 4 * wire::payload_len(task, crate::wire::MAX_STEPS as usize);
    let mut payload = Vec::new();
    let parsed = key.open(Kind::Episode, bytes).and_then(|body| {
        if body.len() > max_body {
            return Err(frame::FrameError::Body { what: "episode", len: body.len() });
        }
        frame::parse_episode(body, &mut payload)
    });
    let refuse = |inbox: &mut Inbox, reason: &'static str, error: &dyn std::fmt::Display| {
        let n = inbox.stats.refused_frames.entry(reason).or_insert(0);
        *n += 1;
        if sparse(*n) {
            tracing::warn!(reason, error = %error, total = *n, "remote frame refused");
        }
    };
    let (base, h) = match parsed {
        Ok(parsed) => parsed,
        Err(e) => {
            refuse(inbox, e.reason(), &e);
            return nothing;
        }
    };
    // The wire checks (magic, version, task, dims, finite values) before the gate.
    if let Err(e) = wire::decode_episode(&h, &payload, task, &mut inbox.scratch) {
        refuse(inbox, e.reason(), &e);
        return nothing;
    }
    let room = inbox.queue.len() < QUEUE_CAP;
    let verdict = inbox.gate.decide(h.actor_id, h.incarnation, h.seq, base, room, now);
    let taken = matches!(verdict, Verdict::Take { .. });
    match verdict {
        Verdict::Take { .. } => {
            inbox.stats.taken += 1;
            inbox.queue.push_back((h, payload));
        }
        Verdict::Duplicate { .. } => inbox.stats.duplicates += 1,
        Verdict::Ahead { .. } => inbox.stats.ahead += 1,
        Verdict::Full => inbox.stats.queue_full += 1,
        Verdict::TooMany => inbox.stats.too_many_incarnations += 1,
    }
    let ack = verdict.ack().map(|next_seq| Ack { actor_id: h.actor_id, incarnation: h.incarnation, next_seq });
    Handled { taken, ack }
}

struct Shared {
    inbox: Mutex<Inbox>,
    ready: Condvar,
}

/// The learner's source of remote episodes.
pub struct ZenohEpisodeSource {
    shared: Arc<Shared>,
    core: SourceCore,
    batch: Vec<(EpisodeHeader, Vec<f32>)>,
    refusals_logged: u64,
    _subscriber: zenoh::pubsub::Subscriber<()>,
}

impl std::fmt::Debug for ZenohEpisodeSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohEpisodeSource").field("stats", self.core.stats()).finish()
    }
}

impl ZenohEpisodeSource {
    pub(super) fn new(
        session: &zenoh::Session,
        cfg: &ZenohConfig,
        frames: &FrameKey,
    ) -> Result<ZenohEpisodeSource, TransportError> {
        if !AuthRefusals::installed() {
            tracing::warn!(
                "the AuthRefusals tracing layer is not installed: refused remote connections are not counted"
            );
        }
        let shared = Arc::new(Shared {
            inbox: Mutex::new(Inbox {
                queue: VecDeque::new(),
                gate: Gate::new(),
                stats: RemoteStats::default(),
                closed: false,
                scratch: crate::episode::Episode::with_capacity(cfg.task, cfg.task.spec().max_episode_steps),
            }),
            ready: Condvar::new(),
        });
        let acks = session
            .declare_publisher(cfg.key("acks"))
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| zerr("declare the ack publisher", e))?;
        let (sh, key, task) = (Arc::clone(&shared), frames.clone(), cfg.task);
        let subscriber = session
            .declare_subscriber(cfg.key("episodes"))
            .callback(move |sample| {
                let bytes = sample.payload().to_bytes();
                let mut inbox = lock(&sh.inbox);
                let handled = handle_episode_frame(&key, task, &mut inbox, &bytes, std::time::Instant::now());
                drop(inbox);
                if handled.taken {
                    sh.ready.notify_all();
                }
                if let Some(ack) = handled.ack
                    && let Err(e) = acks.put(key.seal(Kind::Ack, &ack.to_bytes())).wait()
                {
                    tracing::warn!(error = %e, "cannot send an ack (the actor will resend)");
                }
            })
            .wait()
            .map_err(|e| zerr("declare the episode subscriber", e))?;
        Ok(ZenohEpisodeSource {
            shared,
            core: SourceCore::new(cfg.task),
            batch: Vec::new(),
            refusals_logged: 0,
            _subscriber: subscriber,
        })
    }

    /// The Zenoh-side counters, refused connections included.
    pub fn remote_stats(&self) -> RemoteStats {
        let inbox = lock(&self.shared.inbox);
        let mut s = inbox.stats.clone();
        s.queued = inbox.queue.len() as u64;
        drop(inbox);
        s.refused_connections = AuthRefusals::count();
        s
    }

    /// Logs refused connections since the last call (once per call, with the total).
    fn log_refusals(&mut self) {
        let n = AuthRefusals::count();
        if n > self.refusals_logged {
            tracing::warn!(
                new = n - self.refusals_logged,
                total = n,
                last = %AuthRefusals::last(),
                "refused remote connections (authentication failed: wrong secret or run, or none)"
            );
            self.refusals_logged = n;
        }
    }
}

impl EpisodeSource for ZenohEpisodeSource {
    fn recv(&mut self, max: usize, out: &mut RecvFn<'_>) -> Result<usize, TransportError> {
        self.log_refusals();
        {
            let mut inbox = lock(&self.shared.inbox);
            let n = max.min(inbox.queue.len());
            self.batch.extend(inbox.queue.drain(..n));
        }
        let n = self.batch.len();
        for (h, payload) in self.batch.drain(..) {
            self.core.handle(&h, &payload, out);
        }
        Ok(n)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        let inbox = lock(&self.shared.inbox);
        if !inbox.queue.is_empty() {
            return Ok(true);
        }
        let (inbox, _) = self
            .shared
            .ready
            .wait_timeout_while(inbox, timeout.min(crate::transport::MAX_WAIT), |i| i.queue.is_empty())
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        Ok(!inbox.queue.is_empty())
    }

    fn stats(&self) -> &SourceStats {
        self.core.stats()
    }

    /// Taking and acknowledging happen under the inbox lock, so after this nothing is taken and
    /// every acknowledgement already sent is for an episode `taken` counts.
    fn close(&mut self) {
        lock(&self.shared.inbox).closed = true;
    }

    fn extra_report(&self) -> Option<(&'static str, serde_json::Value)> {
        serde_json::to_value(self.remote_stats()).ok().map(|v| ("remote", v))
    }
}

// ---------------------------------------------------------------------------------------------
// Weights.

/// The learner's weights publisher for remote actors; also sends the beacon and answers the
/// queries of actors that joined (or came back) since the last publish.
pub struct ZenohWeightsPublisher {
    publisher: zenoh::pubsub::Publisher<'static>,
    beacon: zenoh::pubsub::Publisher<'static>,
    current: Arc<Mutex<Option<Vec<u8>>>>,
    frames: FrameKey,
    learner: u64,
    beacons: u64,
    last_beacon: Option<Instant>,
    buf: Vec<f32>,
    body: Vec<u8>,
    _queryable: zenoh::query::Queryable<()>,
}

impl std::fmt::Debug for ZenohWeightsPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohWeightsPublisher").field("learner", &self.learner).field("beacons", &self.beacons).finish()
    }
}

impl ZenohWeightsPublisher {
    pub(super) fn new(
        session: &zenoh::Session,
        cfg: &ZenohConfig,
        frames: &FrameKey,
        learner: u64,
    ) -> Result<ZenohWeightsPublisher, TransportError> {
        let publisher = session
            .declare_publisher(cfg.key("weights"))
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| zerr("declare the weights publisher", e))?;
        let beacon = session
            .declare_publisher(cfg.key("beacon"))
            .congestion_control(CongestionControl::Drop)
            .wait()
            .map_err(|e| zerr("declare the beacon publisher", e))?;
        let current: Arc<Mutex<Option<Vec<u8>>>> = Arc::new(Mutex::new(None));
        let cur = Arc::clone(&current);
        let queryable = session
            .declare_queryable(cfg.key("weights"))
            .callback(move |query| {
                let Some(frame) = lock(&cur).clone() else { return };
                if let Err(e) = query.reply(query.key_expr().clone(), frame).wait() {
                    tracing::debug!(error = %e, "cannot answer a weights query");
                }
            })
            .wait()
            .map_err(|e| zerr("declare the weights queryable", e))?;
        Ok(ZenohWeightsPublisher {
            publisher,
            beacon,
            current,
            frames: frames.clone(),
            learner,
            beacons: 0,
            last_beacon: None,
            buf: Vec::new(),
            body: Vec::new(),
            _queryable: queryable,
        })
    }
}

impl WeightsPublisher for ZenohWeightsPublisher {
    fn publish(&mut self, msg: &WeightsMsg) -> Result<(), TransportError> {
        let header = wire::encode_weights_msg(msg, &mut self.buf)?;
        frame::weights_body(&header, &self.buf, &mut self.body);
        let sealed = self.frames.seal(Kind::Weights, &self.body);
        *lock(&self.current) = Some(sealed.clone());
        // Newest wins: a message Zenoh drops under congestion is replaced by the next publish,
        // and an actor without weights asks the queryable.
        self.publisher.put(sealed).wait().map_err(|e| zerr("publish weights", e))?;
        self.tick()
    }

    fn tick(&mut self) -> Result<(), TransportError> {
        if self.last_beacon.is_some_and(|t| t.elapsed() < BEACON_EVERY) {
            return Ok(());
        }
        self.beacons += 1;
        let b = Beacon { learner: self.learner, n: self.beacons };
        self.beacon
            .put(self.frames.seal(Kind::Beacon, &b.to_bytes()))
            .wait()
            .map_err(|e| zerr("send the beacon", e))?;
        self.last_beacon = Some(Instant::now());
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::super::gate;
    use super::*;
    use crate::wire::tests::sample_episode;
    use proptest::prelude::*;

    fn inbox(task: TaskId) -> Inbox {
        Inbox {
            queue: VecDeque::new(),
            gate: Gate::new(),
            stats: RemoteStats::default(),
            closed: false,
            scratch: crate::episode::Episode::with_capacity(task, 50),
        }
    }

    /// A sealed episode frame of `ep` (as a real actor sends it), with `base`.
    fn frame_of(key: &FrameKey, ep: &crate::episode::Episode, base: u64) -> Vec<u8> {
        let mut payload = Vec::new();
        let h = wire::encode_episode(ep, &mut payload).expect("encode");
        let mut body = Vec::new();
        frame::episode_body(base, &h, &payload, &mut body);
        key.seal(Kind::Episode, &body)
    }

    /// An insider (holding the secret) sending authenticated garbage, wire-invalid episodes and a
    /// flood of made-up incarnations cannot stop, stall or lock out a real actor: the real
    /// actor's episodes are taken in order and acknowledged throughout, every garbage frame is
    /// counted as refused, and wire-invalid frames take no gate entry.
    #[test]
    fn an_insider_cannot_lock_out_a_real_actor() {
        let task = TaskId::FetchReach;
        let key = FrameKey::new(&[3; 32], "run");
        let mut ib = inbox(task);
        let now = Instant::now();
        // Wire-invalid but authenticated: a NaN in the payload, a wrong magic, another task.
        let mut bad = sample_episode(task, 50, 0);
        bad.meta.actor_id = 66;
        let mut payload = Vec::new();
        let h = wire::encode_episode(&bad, &mut payload).expect("encode");
        for i in 0..5000u64 {
            let (mut h2, mut p2) = (h, payload.clone());
            h2.incarnation = i;
            match i % 3 {
                0 => {
                    let at = i as usize % p2.len();
                    p2[at] = f32::NAN;
                }
                1 => h2.magic ^= 1,
                _ => h2.task = 250,
            }
            let mut body = Vec::new();
            frame::episode_body(0, &h2, &p2, &mut body);
            let r = handle_episode_frame(&key, task, &mut ib, &key.seal(Kind::Episode, &body), now);
            assert_eq!(r, Handled { taken: false, ack: None });
        }
        assert!(ib.gate.is_empty(), "wire-invalid frames took {} gate entries", ib.gate.len());
        assert_eq!(ib.stats.refused_frames.values().sum::<u64>(), 5000);
        // Valid made-up incarnations fill the gate...
        for i in 0..gate::MAX_INCARNATIONS as u64 {
            let mut e = sample_episode(task, 50, 0);
            e.meta.actor_id = 66;
            e.meta.incarnation = 1_000_000 + i;
            assert!(handle_episode_frame(&key, task, &mut ib, &frame_of(&key, &e, 0), now).taken);
            ib.queue.clear(); // the learner drains its queue
        }
        // ...and a real actor's new incarnation gets in once the flood has been silent a while.
        let mut real = sample_episode(task, 50, 0);
        real.meta.actor_id = 1;
        real.meta.incarnation = 42;
        let refused = handle_episode_frame(&key, task, &mut ib, &frame_of(&key, &real, 0), now);
        assert_eq!(refused, Handled { taken: false, ack: None }, "during the flood: refused, counted");
        let later = now + gate::RECLAIM_AFTER;
        for seq in 0..5 {
            real.meta.seq = seq;
            let r = handle_episode_frame(&key, task, &mut ib, &frame_of(&key, &real, seq), later);
            assert!(r.taken, "seq {seq}");
            assert_eq!(r.ack.map(|a| a.next_seq), Some(seq + 1));
        }
        assert_eq!(ib.stats.too_many_incarnations, 1);
        // Frames without the secret are refused by the tag and take nothing.
        let outsider = FrameKey::new(&[4; 32], "run");
        real.meta.seq = 5;
        assert!(!handle_episode_frame(&key, task, &mut ib, &frame_of(&outsider, &real, 5), later).taken);
    }

    proptest! {
        #![proptest_config(ProptestConfig::with_cases(512))]
        /// Any bytes, authenticated or not, and any bit flip of a valid frame: no panic, a frame
        /// is either taken with its ack or refused and counted, never queued without passing the
        /// wire checks.
        #[test]
        fn any_frame_is_taken_or_counted_and_never_panics(
            raw in proptest::collection::vec(any::<u8>(), 0..600),
            seal in any::<bool>(),
            flip in any::<u16>(),
        ) {
            let task = TaskId::FetchReach;
            let key = FrameKey::new(&[3; 32], "run");
            let mut ib = inbox(task);
            let now = Instant::now();
            let bytes = if seal { key.seal(Kind::Episode, &raw) } else { raw.clone() };
            let r = handle_episode_frame(&key, task, &mut ib, &bytes, now);
            let refused: u64 = ib.stats.refused_frames.values().sum();
            prop_assert_eq!(ib.stats.frames, 1);
            prop_assert!(!r.taken && r.ack.is_none() && refused == 1, "{:?} {:?}", r, ib.stats.refused_frames);
            // A valid frame with one bit flipped anywhere: refused (tag), and the original taken.
            let good = frame_of(&key, &sample_episode(task, 50, 0), 0);
            let mut bent = good.clone();
            let bit = flip as usize % (8 * bent.len());
            bent[bit / 8] ^= 1 << (bit % 8);
            prop_assert!(!handle_episode_frame(&key, task, &mut ib, &bent, now).taken);
            prop_assert!(handle_episode_frame(&key, task, &mut ib, &good, now).taken);
            prop_assert_eq!(ib.queue.len(), 1);
        }
    }

    #[test]
    fn only_zenoh_usrpwd_handshake_failures_count_as_refusals() {
        let before = AuthRefusals::count();
        assert!(AuthRefusals::observe(
            "zenoh_transport::unicast::establishment::accept",
            "UsrPwd extension - Recv OpenSyn. Invalid password."
        ));
        assert!(!AuthRefusals::observe(
            "zenoh_transport::unicast::establishment::accept",
            "New transport link accepted"
        ));
        assert!(!AuthRefusals::observe("erher_learner", "UsrPwd extension - Recv OpenSyn. Invalid password."));
        assert!(!AuthRefusals::observe(
            "zenoh_transport::unicast::establishment::ext::auth::usrpwd",
            "UsrPwd extension - From config. User-password authentication is enabled."
        ));
        assert!(AuthRefusals::count() > before);
        assert!(AuthRefusals::last().contains("Invalid password"));
    }
}
