//! The learner's in-order gate for remote episodes: takes each actor incarnation's episodes
//! strictly in sequence, so that an episode lost with a dying link and resent later is neither
//! skipped nor taken twice. Pure.
//!
//! Every episode frame carries `base`, the oldest episode the actor still holds unacknowledged
//! (its outbox's front when it sent the frame). An incarnation the learner has not heard of starts
//! at `base`, not at the first frame that happens to arrive: a restarted learner picks up where
//! the actor's outbox begins, and episodes lost in transit before the first one that arrived are
//! waited for, not acknowledged away. After that, `seq == next` is taken, `seq < next` is a duplicate (a
//! resend of something already held), `seq > next` arrived after a hole and is dropped until the
//! actor resends from `next` (go-back-N). Every verdict carries the `next` to acknowledge.
//!
//! The gate holds at most [`MAX_INCARNATIONS`] entries. When it is full, a new incarnation takes
//! the place of the least recently heard one if that one has been silent for [`RECLAIM_AFTER`]
//! (a dead actor, or a flood of made-up incarnations that stopped): a peer holding the secret can
//! delay a restarted real actor while it floods, never lock it out for good. A reclaimed
//! incarnation that speaks again starts afresh at its `base`, as after a learner restart.

use std::collections::HashMap;
use std::time::{Duration, Instant};

/// Incarnations the gate tracks at most (beyond this, a new one is refused and counted unless a
/// silent entry can be reclaimed).
pub const MAX_INCARNATIONS: usize = 4096;

/// How long an incarnation must have been silent before a new one may take its place.
pub const RECLAIM_AFTER: Duration = Duration::from_secs(30);

/// One tracked incarnation: the next expected sequence number and when it was last heard.
#[derive(Debug, Clone, Copy)]
struct Entry {
    next: u64,
    heard: Instant,
}

/// What to do with an arriving episode.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Verdict {
    /// Take it; acknowledge `next`.
    Take { next: u64 },
    /// Already held; acknowledge `next` again.
    Duplicate { next: u64 },
    /// After a hole: drop; acknowledge `next` so the actor resends from there.
    Ahead { next: u64 },
    /// No room in the learner's queue: drop without acknowledging (it will be resent).
    Full,
    /// Too many incarnations tracked: drop.
    TooMany,
}

impl Verdict {
    /// The sequence number to acknowledge, if any.
    pub fn ack(self) -> Option<u64> {
        match self {
            Verdict::Take { next } | Verdict::Duplicate { next } | Verdict::Ahead { next } => Some(next),
            Verdict::Full | Verdict::TooMany => None,
        }
    }
}

/// Next expected sequence number per `(actor_id, incarnation)`.
#[derive(Debug, Default)]
pub struct Gate {
    entries: HashMap<(u32, u64), Entry>,
    reclaimed: u64,
}

impl Gate {
    pub fn new() -> Self {
        Self::default()
    }

    /// Classifies episode `seq` of `(actor_id, incarnation)`, sent while the actor's oldest
    /// unacknowledged episode was `base`, arriving at `now`; `room` says whether the learner's
    /// queue can take it. Only [`Verdict::Take`] advances the sequence; any frame of a known
    /// incarnation counts as hearing from it.
    pub fn decide(
        &mut self,
        actor_id: u32,
        incarnation: u64,
        seq: u64,
        base: u64,
        room: bool,
        now: Instant,
    ) -> Verdict {
        let k = (actor_id, incarnation);
        let known = self.entries.get_mut(&k).map(|e| {
            e.heard = now;
            e.next
        });
        match known.unwrap_or(base) {
            next if seq < next => Verdict::Duplicate { next },
            next if seq > next => Verdict::Ahead { next },
            _ if !room => Verdict::Full,
            _ if known.is_none() && self.entries.len() >= MAX_INCARNATIONS && !self.reclaim(now) => Verdict::TooMany,
            _ => {
                let next = seq.saturating_add(1);
                self.entries.insert(k, Entry { next, heard: now });
                Verdict::Take { next }
            }
        }
    }

    /// Frees the least recently heard entry if it has been silent for [`RECLAIM_AFTER`].
    fn reclaim(&mut self, now: Instant) -> bool {
        let Some((&k, e)) = self.entries.iter().min_by_key(|(_, e)| e.heard) else { return false };
        if now.saturating_duration_since(e.heard) < RECLAIM_AFTER {
            return false;
        }
        self.entries.remove(&k);
        self.reclaimed += 1;
        true
    }

    /// Incarnations tracked.
    pub fn len(&self) -> usize {
        self.entries.len()
    }

    pub fn is_empty(&self) -> bool {
        self.entries.is_empty()
    }

    /// Entries given to a new incarnation after their own fell silent.
    pub fn reclaimed(&self) -> u64 {
        self.reclaimed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The tests' clock: a fixed instant (time matters only to reclaiming).
    fn t0() -> Instant {
        static T: std::sync::OnceLock<Instant> = std::sync::OnceLock::new();
        *T.get_or_init(Instant::now)
    }

    #[test]
    fn in_order_is_taken_older_is_duplicate_newer_waits_for_the_resend() {
        let mut g = Gate::new();
        assert_eq!(
            g.decide(1, 9, 5, 5, true, t0()),
            Verdict::Take { next: 6 },
            "the first episode heard starts the incarnation"
        );
        assert_eq!(g.decide(1, 9, 6, 6, true, t0()), Verdict::Take { next: 7 });
        assert_eq!(g.decide(1, 9, 6, 6, true, t0()), Verdict::Duplicate { next: 7 });
        assert_eq!(g.decide(1, 9, 0, 0, true, t0()), Verdict::Duplicate { next: 7 });
        // 7 was lost with the link: 8 and 9 wait, 7 (resent) and then 8, 9 are taken.
        assert_eq!(g.decide(1, 9, 8, 8, true, t0()), Verdict::Ahead { next: 7 });
        assert_eq!(g.decide(1, 9, 9, 9, true, t0()), Verdict::Ahead { next: 7 });
        assert_eq!(g.decide(1, 9, 7, 7, true, t0()), Verdict::Take { next: 8 });
        assert_eq!(g.decide(1, 9, 8, 8, true, t0()), Verdict::Take { next: 9 });
        assert_eq!(g.decide(1, 9, 9, 9, true, t0()), Verdict::Take { next: 10 });
    }

    #[test]
    fn an_unknown_incarnation_starts_at_the_actors_oldest_unacknowledged_episode() {
        let mut g = Gate::new();
        // 0..5 were lost in transit to a new learner: 5 arrives first but must wait for them.
        assert_eq!(g.decide(1, 9, 5, 0, true, t0()), Verdict::Ahead { next: 0 });
        assert_eq!(g.decide(1, 9, 0, 0, true, t0()), Verdict::Take { next: 1 });
        // A restarted learner: the old one took 0..3, so the actor's outbox begins at 3.
        let mut g = Gate::new();
        assert_eq!(g.decide(1, 9, 3, 3, true, t0()), Verdict::Take { next: 4 });
        assert_eq!(
            g.decide(1, 9, 2, 2, true, t0()),
            Verdict::Duplicate { next: 4 },
            "a known incarnation ignores base"
        );
    }

    #[test]
    fn incarnations_and_actors_are_separate_and_a_full_queue_takes_nothing() {
        let mut g = Gate::new();
        assert_eq!(g.decide(1, 9, 0, 0, true, t0()), Verdict::Take { next: 1 });
        assert_eq!(g.decide(1, 10, 0, 0, true, t0()), Verdict::Take { next: 1 }, "a new incarnation starts afresh");
        assert_eq!(g.decide(2, 9, 3, 3, true, t0()), Verdict::Take { next: 4 });
        assert_eq!(g.decide(1, 9, 1, 1, false, t0()), Verdict::Full);
        assert_eq!(
            g.decide(1, 9, 1, 1, true, t0()),
            Verdict::Take { next: 2 },
            "a refused episode is taken when resent"
        );
        assert_eq!(g.decide(1, 9, 0, 0, false, t0()), Verdict::Duplicate { next: 2 }, "a duplicate needs no room");
        assert_eq!(Verdict::Full.ack(), None);
        assert_eq!(g.len(), 3);
    }

    #[test]
    fn the_number_of_incarnations_is_bounded() {
        let mut g = Gate::new();
        for i in 0..MAX_INCARNATIONS as u64 {
            assert!(matches!(g.decide(0, i, 0, 0, true, t0()), Verdict::Take { .. }));
        }
        assert_eq!(g.decide(0, u64::MAX, 0, 0, true, t0()), Verdict::TooMany);
        assert_eq!(g.decide(0, 3, 1, 1, true, t0()), Verdict::Take { next: 2 }, "known ones go on");
        assert_eq!(g.decide(0, 3, u64::MAX, u64::MAX, true, t0()), Verdict::Ahead { next: 2 });
    }

    #[test]
    fn a_full_gate_reclaims_the_least_recently_heard_silent_entry() {
        let mut g = Gate::new();
        // A flood of made-up incarnations fills the gate at t0; a real actor was heard later.
        for i in 0..MAX_INCARNATIONS as u64 - 1 {
            assert!(matches!(g.decide(7, i, 0, 0, true, t0()), Verdict::Take { .. }));
        }
        let real = t0() + Duration::from_secs(20);
        assert_eq!(g.decide(1, u64::MAX, 0, 0, true, real), Verdict::Take { next: 1 });
        // While the flood is recent, a restarted actor's new incarnation waits (refused, counted).
        let soon = t0() + RECLAIM_AFTER - Duration::from_secs(1);
        assert_eq!(g.decide(1, 1234, 0, 0, true, soon), Verdict::TooMany);
        // Once the flood has been silent long enough, it gets a reclaimed entry.
        let later = t0() + RECLAIM_AFTER;
        assert_eq!(g.decide(1, 1234, 0, 0, true, later), Verdict::Take { next: 1 });
        assert_eq!((g.len(), g.reclaimed()), (MAX_INCARNATIONS, 1));
        // The least recently heard went (a flood entry), not the real actor heard at t0 + 20 s.
        assert_eq!(g.decide(1, u64::MAX, 1, 1, true, later), Verdict::Take { next: 2 });
        // Hearing an entry keeps it: every flood entry reclaimed next is one never heard again.
        for i in 0..10 {
            assert!(matches!(g.decide(2, i, 0, 0, true, later + Duration::from_secs(1)), Verdict::Take { .. }));
        }
        assert_eq!(
            g.decide(1, 1234, 1, 1, true, later),
            Verdict::Take { next: 2 },
            "the restarted actor kept its place"
        );
    }
}
