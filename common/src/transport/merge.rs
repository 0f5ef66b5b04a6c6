//! Two transports as one: the learner takes episodes from its iceoryx2 source and its Zenoh source
//! (remote actors) through one [`EpisodeSource`], and publishes its weights to both.
//!
//! [`MergedSource::recv`] alternates which source goes first, so neither starves the other;
//! [`MergedSource::wait`] waits on the first in short slices while polling the second (the two
//! have no common wake-up), which adds at most [`WAIT_SLICE`] of latency to an idle learner.
//! The counters are the sum of both; actor ids must differ between the two (remote actors get
//! their own range, see `deploy/actors.sh`).

use std::time::{Duration, Instant};

use super::{EpisodeSource, RecvFn, SourceStats, TransportError, WeightsPublisher};
use crate::wire::WeightsMsg;

/// Longest wait on one source while the other is polled.
pub const WAIT_SLICE: Duration = Duration::from_millis(5);

/// Episodes from `A` and `B`.
#[derive(Debug)]
pub struct MergedSource<A, B> {
    pub a: A,
    pub b: B,
    b_first: bool,
    stats: SourceStats,
}

impl<A: EpisodeSource, B: EpisodeSource> MergedSource<A, B> {
    pub fn new(a: A, b: B) -> Self {
        MergedSource { a, b, b_first: false, stats: SourceStats::default() }
    }

    fn refresh(&mut self) {
        self.stats = sum(self.a.stats(), self.b.stats());
    }
}

/// The field-wise sum of two sources' counters.
pub fn sum(x: &SourceStats, y: &SourceStats) -> SourceStats {
    let mut s = x.clone();
    s.received += y.received;
    s.accepted += y.accepted;
    s.rejected += y.rejected;
    for (k, v) in &y.rejected_by_reason {
        *s.rejected_by_reason.entry(k).or_insert(0) += v;
    }
    s.duplicates_dropped += y.duplicates_dropped;
    s.seq_out_of_range += y.seq_out_of_range;
    let (a, b) = (&mut s.seq, &y.seq);
    a.in_order += b.in_order;
    a.missing += b.missing;
    a.gaps += b.gaps;
    a.duplicates += b.duplicates;
    a.incarnations += b.incarnations;
    a.restarts += b.restarts;
    a.stale += b.stale;
    a.out_of_range += b.out_of_range;
    a.shared_ids += b.shared_ids;
    s
}

impl<A: EpisodeSource, B: EpisodeSource> EpisodeSource for MergedSource<A, B> {
    fn recv(&mut self, max: usize, out: &mut RecvFn<'_>) -> Result<usize, TransportError> {
        self.b_first = !self.b_first;
        let mut n = if self.b_first { self.b.recv(max, out)? } else { self.a.recv(max, out)? };
        if n < max {
            n += if self.b_first { self.a.recv(max - n, out)? } else { self.b.recv(max - n, out)? };
        }
        self.refresh();
        Ok(n)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        let deadline = super::deadline_after(timeout);
        loop {
            if self.b.wait(Duration::ZERO)? {
                return Ok(true);
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(false);
            }
            if self.a.wait(WAIT_SLICE.min(deadline - now))? {
                return Ok(true);
            }
        }
    }

    fn stats(&self) -> &SourceStats {
        &self.stats
    }

    fn close(&mut self) {
        self.a.close();
        self.b.close();
    }

    fn housekeeping(&mut self) {
        self.a.housekeeping();
        self.b.housekeeping();
    }

    /// `B`'s extra counters, else `A`'s.
    fn extra_report(&self) -> Option<(&'static str, serde_json::Value)> {
        self.b.extra_report().or_else(|| self.a.extra_report())
    }
}

/// Weights to `A` and `B`.
#[derive(Debug)]
pub struct Fanout<A, B> {
    pub a: A,
    pub b: B,
}

impl<A: WeightsPublisher, B: WeightsPublisher> WeightsPublisher for Fanout<A, B> {
    fn publish(&mut self, msg: &WeightsMsg) -> Result<(), TransportError> {
        self.a.publish(msg)?;
        self.b.publish(msg)
    }

    fn tick(&mut self) -> Result<(), TransportError> {
        self.a.tick()?;
        self.b.tick()
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;
    use crate::task::TaskId;
    use crate::transport::inproc::{self, InprocConfig};
    use crate::transport::{EpisodeSink, WeightsSubscriber};
    use crate::wire::tests::{sample_episode, sample_weights};

    #[test]
    fn both_sources_reach_the_callback_alternating_and_the_counters_add_up() {
        let task = TaskId::FetchReach;
        let (mut sa, a) = inproc::episode_channel(InprocConfig::new(task));
        let (mut sb, b) = inproc::episode_channel(InprocConfig::new(task));
        for seq in 0..3 {
            let mut e = sample_episode(task, 5, seq);
            e.meta.actor_id = 1;
            sa.send(&e).unwrap();
            e.meta.actor_id = 2;
            sb.send(&e).unwrap();
        }
        let mut m = MergedSource::new(a, b);
        assert!(m.wait(Duration::from_millis(10)).unwrap());
        let mut from = Vec::new();
        let n = m.recv(2, &mut |r| from.push(r.unwrap().meta.actor_id)).unwrap();
        assert_eq!(
            (n, from.as_slice()),
            (2, &[2, 2][..]),
            "b first on the first call, a fills the rest only if b had less"
        );
        from.clear();
        m.recv(1, &mut |r| from.push(r.unwrap().meta.actor_id)).unwrap();
        assert_eq!(from, [1], "a first on the next call");
        from.clear();
        assert_eq!(m.recv(10, &mut |r| from.push(r.unwrap().meta.actor_id)).unwrap(), 3);
        from.sort_unstable();
        assert_eq!(from, [1, 1, 2]);
        assert_eq!((m.stats().received, m.stats().accepted, m.stats().seq.incarnations), (6, 6, 2));
        assert!(!m.wait(Duration::from_millis(20)).unwrap(), "nothing left: times out");
    }

    #[test]
    fn fanout_publishes_to_both() {
        let task = TaskId::FetchReach;
        let (pa, mut wa) = inproc::weights_channel(task, None);
        let (pb, mut wb) = inproc::weights_channel(task, None);
        let mut f = Fanout { a: pa, b: pb };
        f.publish(&sample_weights(task, 10, 3)).unwrap();
        assert_eq!(wa.latest().unwrap().map(|w| w.version), Some(3));
        assert_eq!(wb.latest().unwrap().map(|w| w.version), Some(3));
    }
}
