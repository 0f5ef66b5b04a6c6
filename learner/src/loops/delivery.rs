//! Counting episodes lost in flight: what each actor incarnation produced (its ledger, see
//! [`erher_common::ledger`]) against what this learner process received from it.
//!
//! For one incarnation, of its `produced` episodes (numbered `0..produced`):
//! - `before` = for a process older than this learner, the first `seq` this learner saw: those
//!   went to an earlier learner process of the run (or were lost at its death; a resumed learner
//!   cannot tell); 0 for a process that started after this learner;
//! - `received` = the distinct valid episodes this learner received (a rejected episode of a real
//!   actor counts as missing: it cannot be trained on);
//! - the rest is missing. For an incarnation that ended (its process is gone, or a later process
//!   of the same actor id started) the missing ones are **lost**: `produced -
//!   delivered` of them never left the actor's outbox, the others were handed to iceoryx2 and
//!   never read. For a live one they are **unconsumed**: still queued when the learner stopped.
//! - An incarnation this learner never heard from counts as lost entirely if it started after this
//!   learner did, and is ignored otherwise (an earlier learner's business).
//!
//! [`ActorBook`] is the learner's one record per actor: what each incarnation delivered, which
//! incarnation is current (the newer of two is the larger number: incarnations begin with their
//! start time), and when each actor id was last heard from (the quota and the evaluation share
//! count the actors heard from lately). The transport keeps its own sequence tracker only to drop
//! duplicates (see [`erher_common::transport::seq`]).
//!
//! Pure bookkeeping; the caller reads the ledger folder and says which pids are alive.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

use erher_common::ledger::LedgerEntry;
use serde::Serialize;

#[derive(Debug, Clone, Copy)]
struct Seen {
    first_seq: u64,
    received: u64,
}

/// What this learner received, per `(actor_id, incarnation)`, and when each actor id was last
/// heard from.
#[derive(Debug, Clone, Default)]
pub(crate) struct ActorBook {
    seen: BTreeMap<(u32, u64), Seen>,
    /// The newest incarnation seen per actor id.
    current: BTreeMap<u32, u64>,
    heard: BTreeMap<u32, Instant>,
    /// Which actors the evaluations may count on.
    pub(crate) eval_duty: crate::loops::eval_duty::EvalDuty,
    /// The evaluator list the weights messages carry.
    pub(crate) roster: crate::loops::eval_duty::Roster,
}

/// The accounting of one incarnation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
pub(crate) struct IncarnationCount {
    pub(crate) actor_id: u32,
    pub(crate) incarnation: u64,
    pub(crate) ended: bool,
    pub(crate) produced: u64,
    pub(crate) delivered: u64,
    pub(crate) before: u64,
    pub(crate) received: u64,
    /// Ended incarnations: lost in the actor's outbox / in flight.
    pub(crate) lost_in_outbox: u64,
    pub(crate) lost_in_flight: u64,
    /// Live incarnations: produced but not (yet) received.
    pub(crate) unconsumed: u64,
}

/// Totals over all incarnations.
#[derive(Debug, Clone, Default, PartialEq, Eq, Serialize)]
pub(crate) struct LossReport {
    pub(crate) produced: u64,
    pub(crate) before: u64,
    pub(crate) received: u64,
    pub(crate) lost: u64,
    pub(crate) lost_in_outbox: u64,
    pub(crate) lost_in_flight: u64,
    pub(crate) unconsumed: u64,
    /// Received from incarnations without a ledger file (actors run without `--ledger`, or
    /// foreign publishers).
    pub(crate) received_without_ledger: u64,
    pub(crate) incarnations: Vec<IncarnationCount>,
}

impl ActorBook {
    pub(crate) fn new() -> Self {
        Self::default()
    }

    /// Records one received (non-duplicate) episode. Returns the incarnation it replaces when it
    /// is the first of a newer incarnation of a known actor id (a restart); an older process's
    /// episode arriving late replaces nothing.
    pub(crate) fn observe(&mut self, actor_id: u32, incarnation: u64, seq: u64) -> Option<u64> {
        self.heard.insert(actor_id, Instant::now());
        let s = self.seen.entry((actor_id, incarnation)).or_insert(Seen { first_seq: seq, received: 0 });
        s.first_seq = s.first_seq.min(seq);
        s.received += 1;
        match self.current.get(&actor_id).copied() {
            Some(cur) if incarnation > cur => {
                self.current.insert(actor_id, incarnation);
                Some(cur)
            }
            Some(_) => None,
            None => {
                self.current.insert(actor_id, incarnation);
                None
            }
        }
    }

    /// Actor ids heard from within `window`.
    pub(crate) fn heard_within(&self, window: Duration) -> impl Iterator<Item = u32> + '_ {
        self.heard.iter().filter(move |(_, t)| t.elapsed() < window).map(|(&id, _)| id)
    }

    /// Accounts every ledger entry. `alive(pid)` says whether an actor process still runs;
    /// `learner_started_ms` is when this learner started (Unix ms).
    pub(crate) fn account(
        &self,
        ledger: &[LedgerEntry],
        alive: impl Fn(u32) -> bool,
        learner_started_ms: u64,
    ) -> LossReport {
        let mut r = LossReport::default();
        let mut with_ledger = 0;
        for e in ledger {
            let seen = self.seen.get(&(e.actor_id, e.incarnation)).copied();
            if seen.is_none() && e.started_ms < learner_started_ms {
                continue;
            }
            // A later process of the same actor id means this one died (the launcher restarts an
            // actor only after it exited), even if its pid was reused since.
            let replaced = ledger.iter().any(|o| o.actor_id == e.actor_id && o.started_ms > e.started_ms);
            let ended = replaced || !alive(e.pid);
            let older = e.started_ms < learner_started_ms;
            let (before, received) = seen.map_or((0, 0), |s| (if older { s.first_seq } else { 0 }, s.received));
            // The ledger is written before each send, but a kill between the two can leave it one
            // behind what arrived: what arrived was produced.
            let produced = e.produced.max(before + received);
            let delivered = e.delivered.max(received.min(produced));
            with_ledger += received;
            let missing = produced - before - received;
            let in_outbox = if ended { missing.min(produced - delivered) } else { 0 };
            let c = IncarnationCount {
                actor_id: e.actor_id,
                incarnation: e.incarnation,
                ended,
                produced,
                delivered,
                before,
                received,
                lost_in_outbox: in_outbox,
                lost_in_flight: if ended { missing - in_outbox } else { 0 },
                unconsumed: if ended { 0 } else { missing },
            };
            r.produced += c.produced;
            r.before += c.before;
            r.received += c.received;
            r.lost_in_outbox += c.lost_in_outbox;
            r.lost_in_flight += c.lost_in_flight;
            r.unconsumed += c.unconsumed;
            r.incarnations.push(c);
        }
        r.lost = r.lost_in_outbox + r.lost_in_flight;
        r.received_without_ledger = self.seen.values().map(|s| s.received).sum::<u64>().saturating_sub(with_ledger);
        r
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    fn ledger(
        actor_id: u32,
        incarnation: u64,
        pid: u32,
        started_ms: u64,
        produced: u64,
        delivered: u64,
    ) -> LedgerEntry {
        LedgerEntry { actor_id, incarnation, pid, started_ms, produced, delivered }
    }

    #[test]
    fn a_killed_incarnation_loses_what_was_not_received() {
        let mut b = ActorBook::new();
        for seq in 0..10 {
            assert_eq!(b.observe(0, 11, seq), None);
        }
        // The actor was killed after producing 14 and delivering 12; its restart arrives.
        assert_eq!(b.observe(0, 22, 0), Some(11), "first episode of a new incarnation reports the restart");
        assert_eq!(b.observe(0, 22, 1), None);
        let alive = |pid| pid == 200;
        let r = b.account(&[ledger(0, 11, 100, 10, 14, 12), ledger(0, 22, 200, 20, 3, 3)], alive, 0);
        assert_eq!(
            r.incarnations[0],
            IncarnationCount {
                actor_id: 0,
                incarnation: 11,
                ended: true,
                produced: 14,
                delivered: 12,
                before: 0,
                received: 10,
                lost_in_outbox: 2,
                lost_in_flight: 2,
                unconsumed: 0,
            }
        );
        assert!(!r.incarnations[1].ended);
        assert_eq!((r.lost, r.unconsumed, r.received, r.produced), (4, 1, 12, 17));
        // The books balance: everything produced was before, received, lost or unconsumed.
        assert_eq!(r.produced, r.before + r.received + r.lost + r.unconsumed);
    }

    #[test]
    fn a_dead_process_ends_its_incarnation_even_without_a_restart() {
        let mut b = ActorBook::new();
        b.observe(1, 5, 0);
        let r = b.account(&[ledger(1, 5, 300, 10, 3, 3)], |_| false, 0);
        assert!(r.incarnations[0].ended);
        assert_eq!((r.lost_in_outbox, r.lost_in_flight, r.unconsumed), (0, 2, 0));
        let r = b.account(&[ledger(1, 5, 300, 10, 3, 3)], |_| true, 0);
        assert_eq!((r.lost, r.unconsumed), (0, 2), "a live actor's backlog is not lost");
    }

    #[test]
    fn a_resumed_learner_counts_only_from_the_first_seq_it_saw() {
        let mut b = ActorBook::new();
        for seq in 40..45 {
            b.observe(0, 7, seq);
        }
        // Started before this learner (ms 50 < 100): episodes 0..40 belong to the old learner.
        let old_unseen = ledger(1, 8, 400, 50, 30, 30);
        let r = b.account(&[ledger(0, 7, 401, 50, 46, 46), old_unseen], |_| false, 100);
        assert_eq!(r.incarnations.len(), 1, "an incarnation older than this learner and never seen is not ours");
        assert_eq!((r.before, r.received, r.lost_in_flight), (40, 5, 1));
        // One that started after this learner and was never heard from lost everything.
        let r = b.account(&[ledger(2, 9, 402, 150, 4, 1)], |_| false, 100);
        assert_eq!((r.lost_in_outbox, r.lost_in_flight, r.received_without_ledger), (3, 1, 5));
    }

    #[test]
    fn a_ledger_one_behind_what_arrived_is_not_negative_loss() {
        // Killed between handing an episode over and rewriting its ledger.
        let mut b = ActorBook::new();
        for seq in 0..4 {
            b.observe(0, 1, seq);
        }
        let r = b.account(&[ledger(0, 1, 1, 10, 3, 3)], |_| false, 0);
        assert_eq!((r.incarnations[0].produced, r.incarnations[0].delivered), (4, 4));
        assert_eq!((r.lost, r.received, r.produced), (0, 4, 4));
    }

    #[test]
    fn a_live_process_this_learner_never_heard_from_is_unconsumed_not_lost() {
        // Actor 0 restarted; its new process is alive, but all it sent is still queued.
        let mut b = ActorBook::new();
        b.observe(0, 1, 0);
        let alive = |pid| pid == 2;
        let r = b.account(&[ledger(0, 1, 1, 10, 1, 1), ledger(0, 2, 2, 20, 6, 5)], alive, 0);
        assert!(r.incarnations[0].ended && !r.incarnations[1].ended);
        assert_eq!((r.lost, r.unconsumed), (0, 6));
    }

    #[test]
    fn late_episodes_of_an_old_incarnation_do_not_flip_the_current_one() {
        let mut b = ActorBook::new();
        b.observe(0, 1, 0);
        assert_eq!(b.observe(0, 2, 0), Some(1));
        assert_eq!(b.observe(0, 1, 1), None);
        assert_eq!(b.observe(0, 2, 1), None, "incarnation 2 is still the current one");
        // The first episode of an older process (3 < 5) arriving after a newer one's is no restart.
        assert_eq!(b.observe(7, 5, 0), None);
        assert_eq!(b.observe(7, 3, 0), None, "not reported the wrong way round");
        assert_eq!(b.observe(7, 6, 0), Some(5));
        assert_eq!(b.heard_within(Duration::from_secs(60)).collect::<Vec<_>>(), [0, 7]);
        let r = b.account(&[ledger(0, 1, 1, 0, 2, 2), ledger(0, 2, 2, 5, 2, 2)], |_| true, 0);
        assert!(r.incarnations[0].ended, "replaced by a newer incarnation");
        assert!(!r.incarnations[1].ended);
        assert_eq!(r.lost + r.unconsumed, 0);
    }
}
