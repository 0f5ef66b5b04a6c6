//! In-process transport: the four traits over `std::sync` channels, for unit tests and the
//! single-process mode.
//!
//! Messages take the same path as over iceoryx2 (encode → header + `[f32]` payload → validate
//! and decode), so the learner sees the same validation and counters. Episodes travel through a
//! bounded `sync_channel` (a full channel is backpressure: the sink keeps the episode in its
//! outbox); weights through a single newest-wins slot with a condition variable.
//! All endpoints are `Send`.

use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TryRecvError, TrySendError};
use std::sync::{Arc, Condvar, Mutex, MutexGuard};
use std::time::{Duration, Instant};

use super::{
    Attempt, Encoded, EpisodeSink, EpisodeSource, Link, Outbox, RecvFn, SendReport, SourceCore, SourceStats,
    TransportError, WeightsPublisher, WeightsSubscriber,
};
use crate::episode::Episode;
use crate::task::TaskId;
use crate::wire::{self, EpisodeHeader, WeightsHeader, WeightsMsg};

/// Settings of an in-process episode channel.
#[derive(Debug, Clone, Copy)]
pub struct InprocConfig {
    pub task: TaskId,
    /// Channel capacity (the learner's queue), e.g. 64.
    pub queue: usize,
    /// Per-sink outbox capacity.
    pub outbox: usize,
    /// How long one `send` may wait for room.
    pub send_timeout: Duration,
}

impl InprocConfig {
    pub fn new(task: TaskId) -> Self {
        InprocConfig { task, queue: 64, outbox: 256, send_timeout: Duration::from_millis(100) }
    }
}

/// Creates a connected episode sink/source pair. Clone the sink for more actors.
pub fn episode_channel(cfg: InprocConfig) -> (InprocEpisodeSink, InprocEpisodeSource) {
    let (tx, rx) = mpsc::sync_channel(cfg.queue.max(1));
    (
        InprocEpisodeSink { link: ChannelLink { tx }, outbox: Outbox::new(cfg.outbox), cfg },
        InprocEpisodeSource { rx, peeked: None, core: SourceCore::new(cfg.task) },
    )
}

#[derive(Debug, Clone)]
struct ChannelLink {
    tx: SyncSender<Encoded>,
}

impl Link for ChannelLink {
    fn attempt(&mut self, msg: &Encoded, _limit: Duration) -> Result<Attempt, TransportError> {
        match self.tx.try_send(msg.clone()) {
            Ok(()) => Ok(Attempt::Delivered),
            // A full queue is retried with backoff like "not reached"; a dropped source means
            // no learner.
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => Ok(Attempt::NotReached),
        }
    }
}

/// Actor end of an in-process episode channel.
#[derive(Debug)]
pub struct InprocEpisodeSink {
    link: ChannelLink,
    outbox: Outbox,
    cfg: InprocConfig,
}

impl Clone for InprocEpisodeSink {
    /// Another sink on the same channel, with its own empty outbox.
    fn clone(&self) -> Self {
        InprocEpisodeSink { link: self.link.clone(), outbox: Outbox::new(self.cfg.outbox), cfg: self.cfg }
    }
}

impl InprocEpisodeSink {
    /// Queues an arbitrary (unvalidated) header and payload, for tests of the receiver.
    pub fn send_raw(&mut self, header: EpisodeHeader, payload: &[f32]) -> Result<SendReport, TransportError> {
        let msg = Encoded { header, payload: payload.to_vec() };
        self.outbox.push_raw(msg, usize::MAX, &mut self.link, self.cfg.send_timeout)
    }
}

impl EpisodeSink for InprocEpisodeSink {
    fn send(&mut self, ep: &Episode) -> Result<SendReport, TransportError> {
        if ep.task != self.cfg.task {
            return Err(TransportError::WrongTask { expected: self.cfg.task, got: ep.task });
        }
        self.outbox.send(ep, usize::MAX, &mut self.link, self.cfg.send_timeout)
    }

    fn flush(&mut self, timeout: Duration) -> Result<SendReport, TransportError> {
        self.outbox.flush(&mut self.link, timeout)
    }

    fn pending(&self) -> usize {
        self.outbox.len()
    }
}

/// Learner end of an in-process episode channel.
#[derive(Debug)]
pub struct InprocEpisodeSource {
    rx: Receiver<Encoded>,
    peeked: Option<Encoded>,
    core: SourceCore,
}

impl EpisodeSource for InprocEpisodeSource {
    fn recv(&mut self, max: usize, out: &mut RecvFn<'_>) -> Result<usize, TransportError> {
        let mut n = 0;
        while n < max {
            let msg = match self.peeked.take() {
                Some(m) => m,
                None => match self.rx.try_recv() {
                    Ok(m) => m,
                    Err(TryRecvError::Empty) | Err(TryRecvError::Disconnected) => break,
                },
            };
            self.core.handle(&msg.header, &msg.payload, out);
            n += 1;
        }
        Ok(n)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        if self.peeked.is_some() {
            return Ok(true);
        }
        match self.rx.recv_timeout(timeout) {
            Ok(m) => {
                self.peeked = Some(m);
                Ok(true)
            }
            Err(RecvTimeoutError::Timeout) => Ok(false),
            // Every sink is gone: nothing will arrive; sleep out the timeout rather than spin.
            Err(RecvTimeoutError::Disconnected) => {
                std::thread::sleep(timeout.min(super::MAX_WAIT));
                Ok(false)
            }
        }
    }

    fn stats(&self) -> &SourceStats {
        self.core.stats()
    }
}

#[derive(Debug, Default)]
struct Slot {
    /// Number of publishes so far (0: none yet).
    count: u64,
    header: WeightsHeader,
    payload: Arc<Vec<f32>>,
}

#[derive(Debug, Default)]
struct WeightsShared {
    slot: Mutex<Slot>,
    cond: Condvar,
}

impl WeightsShared {
    fn lock(&self) -> MutexGuard<'_, Slot> {
        // A panicking holder cannot leave the slot half-written (it is replaced whole).
        self.slot.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// Creates a connected weights publisher/subscriber pair. Clone the subscriber for more actors.
/// `expected_params`: the actor network size subscribers accept (`None`: any).
pub fn weights_channel(
    task: TaskId,
    expected_params: Option<usize>,
) -> (InprocWeightsPublisher, InprocWeightsSubscriber) {
    let shared = Arc::new(WeightsShared::default());
    (
        InprocWeightsPublisher { shared: shared.clone(), task, buf: Vec::new() },
        InprocWeightsSubscriber { shared, task, expected_params, seen: 0, rejected: 0 },
    )
}

/// Learner end of an in-process weights channel.
#[derive(Debug)]
pub struct InprocWeightsPublisher {
    shared: Arc<WeightsShared>,
    task: TaskId,
    buf: Vec<f32>,
}

impl InprocWeightsPublisher {
    /// Publishes an arbitrary (unvalidated) header and payload, for tests of the receiver.
    pub fn publish_raw(&mut self, header: WeightsHeader, payload: &[f32]) {
        let mut slot = self.shared.lock();
        slot.count += 1;
        slot.header = header;
        slot.payload = Arc::new(payload.to_vec());
        drop(slot);
        self.shared.cond.notify_all();
    }
}

impl WeightsPublisher for InprocWeightsPublisher {
    fn publish(&mut self, msg: &WeightsMsg) -> Result<(), TransportError> {
        if msg.task != self.task {
            return Err(TransportError::WrongTask { expected: self.task, got: msg.task });
        }
        let header = wire::encode_weights_msg(msg, &mut self.buf)?;
        let payload = std::mem::take(&mut self.buf);
        self.publish_raw(header, &payload);
        self.buf = payload;
        Ok(())
    }
}

/// Actor end of an in-process weights channel.
#[derive(Debug)]
pub struct InprocWeightsSubscriber {
    shared: Arc<WeightsShared>,
    task: TaskId,
    expected_params: Option<usize>,
    seen: u64,
    rejected: u64,
}

impl Clone for InprocWeightsSubscriber {
    /// Another subscriber that has seen nothing yet (it gets the current weights at once).
    fn clone(&self) -> Self {
        InprocWeightsSubscriber {
            shared: self.shared.clone(),
            task: self.task,
            expected_params: self.expected_params,
            seen: 0,
            rejected: 0,
        }
    }
}

impl InprocWeightsSubscriber {
    fn take_new(&mut self, slot: &Slot) -> Option<WeightsMsg> {
        if slot.count == self.seen {
            return None;
        }
        self.seen = slot.count;
        let mut msg = WeightsMsg::empty(self.task);
        match wire::decode_weights(&slot.header, &slot.payload, self.task, self.expected_params, &mut msg) {
            Ok(()) => Some(msg),
            Err(error) => {
                self.rejected += 1;
                tracing::warn!(%error, reason = error.reason(), "weights rejected");
                None
            }
        }
    }
}

impl WeightsSubscriber for InprocWeightsSubscriber {
    fn latest(&mut self) -> Result<Option<WeightsMsg>, TransportError> {
        let shared = self.shared.clone();
        let slot = shared.lock();
        Ok(self.take_new(&slot))
    }

    fn wait_latest(&mut self, timeout: Duration) -> Result<Option<WeightsMsg>, TransportError> {
        let deadline = super::deadline_after(timeout);
        let shared = self.shared.clone();
        let mut slot = shared.lock();
        loop {
            if let Some(m) = self.take_new(&slot) {
                return Ok(Some(m));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            slot = shared.cond.wait_timeout(slot, deadline - now).unwrap_or_else(|e| e.into_inner()).0;
        }
    }

    fn rejected(&self) -> u64 {
        self.rejected
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::transport::Stall;
    use crate::wire::tests::{sample_episode, sample_weights};

    #[test]
    fn episodes_round_trip_in_order_and_bad_ones_are_counted() {
        let task = TaskId::FetchPush;
        let (mut sink, mut source) = episode_channel(InprocConfig::new(task));
        let mut got = Vec::new();
        for seq in 0..10 {
            let r = sink.send(&sample_episode(task, 50, seq)).expect("send");
            assert_eq!((r.pending, r.stall), (0, None));
        }
        let mut bad_h = wire::encode_episode(&sample_episode(task, 3, 99), &mut Vec::new()).expect("encode");
        bad_h.magic = 0;
        sink.send_raw(bad_h, &vec![0.0; wire::payload_len(task, 3)]).expect("raw send");
        let mut rejected = Vec::new();
        assert!(source.wait(Duration::from_millis(10)).expect("wait"));
        let n = source
            .recv(100, &mut |r| match r {
                Ok(ep) => got.push(ep.clone()),
                Err(rej) => rejected.push(rej.error.reason()),
            })
            .expect("recv");
        assert_eq!(n, 11);
        assert_eq!(got.len(), 10);
        for (i, ep) in got.iter().enumerate() {
            assert_eq!(*ep, sample_episode(task, 50, i as u64));
        }
        assert_eq!(rejected, ["magic"]);
        let st = source.stats();
        assert_eq!((st.received, st.accepted, st.rejected), (11, 10, 1));
        assert_eq!(st.rejected_by_reason.get("magic"), Some(&1));
        assert_eq!(st.seq.in_order, 9);
        assert!(!source.wait(Duration::from_millis(5)).expect("wait"));
    }

    #[test]
    fn full_channel_keeps_episodes_in_the_outbox() {
        let task = TaskId::FetchReach;
        let mut cfg = InprocConfig::new(task);
        cfg.queue = 2;
        cfg.send_timeout = Duration::from_millis(5);
        cfg.outbox = 3;
        let (mut sink, mut source) = episode_channel(cfg);
        for seq in 0..5 {
            let r = sink.send(&sample_episode(task, 5, seq)).expect("accepted");
            assert_eq!(r.pending, seq.saturating_sub(1) as usize);
            if r.pending > 0 {
                assert_eq!(r.stall, Some(Stall::NoLearner));
            }
        }
        // Outbox (3) is full now: the next one is refused, not dropped.
        assert!(matches!(sink.send(&sample_episode(task, 5, 5)), Err(TransportError::OutboxFull { capacity: 3 })));
        let mut seqs = Vec::new();
        loop {
            source.recv(10, &mut |r| seqs.push(r.map(|e| e.meta.seq).ok())).expect("recv");
            if sink.flush(Duration::from_millis(5)).expect("flush").pending == 0 {
                source.recv(10, &mut |r| seqs.push(r.map(|e| e.meta.seq).ok())).expect("recv");
                break;
            }
        }
        assert_eq!(seqs, (0..5).map(Some).collect::<Vec<_>>());
        assert_eq!(source.stats().seq.missing, 0);
        // Huge timeouts do not overflow.
        assert_eq!(sink.flush(Duration::MAX).expect("flush").pending, 0);
    }

    #[test]
    fn duplicates_are_dropped_and_wrong_task_refused() {
        let task = TaskId::FetchSlide;
        let (mut sink, mut source) = episode_channel(InprocConfig::new(task));
        let ep = sample_episode(task, 4, 0);
        sink.send(&ep).expect("send");
        sink.send(&ep).expect("send");
        let mut n = 0;
        source.recv(10, &mut |r| n += usize::from(r.is_ok())).expect("recv");
        assert_eq!(n, 1);
        assert_eq!(source.stats().duplicates_dropped, 1);
        assert!(matches!(sink.send(&sample_episode(TaskId::FetchPush, 4, 1)), Err(TransportError::WrongTask { .. })));
    }

    #[test]
    fn weights_newest_wins_and_late_subscribers_get_it() {
        let task = TaskId::FetchPush;
        let (mut publisher, mut sub) = weights_channel(task, Some(100));
        assert_eq!(sub.latest().expect("latest"), None);
        assert_eq!(sub.wait_latest(Duration::from_millis(5)).expect("wait"), None);
        publisher.publish(&sample_weights(task, 100, 1)).expect("publish");
        publisher.publish(&sample_weights(task, 100, 2)).expect("publish");
        assert_eq!(sub.latest().expect("latest").map(|m| m.version), Some(2));
        assert_eq!(sub.latest().expect("latest"), None);
        let mut late = sub.clone();
        assert_eq!(late.latest().expect("latest"), Some(sample_weights(task, 100, 2)));

        let handle = std::thread::spawn(move || {
            std::thread::sleep(Duration::from_millis(20));
            publisher.publish(&sample_weights(task, 100, 3)).expect("publish");
            publisher
        });
        let t0 = Instant::now();
        let got = sub.wait_latest(Duration::from_secs(5)).expect("wait");
        assert!(t0.elapsed() < Duration::from_secs(2));
        assert_eq!(got.map(|m| m.version), Some(3));
        let mut publisher = handle.join().expect("publisher thread");
        publisher.publish_raw(WeightsHeader::default(), &[1.0]);
        assert_eq!(sub.latest().expect("latest"), None);
        assert_eq!(sub.rejected(), 1);
    }
}
