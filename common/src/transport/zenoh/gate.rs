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

use std::collections::HashMap;

/// Incarnations the gate tracks at most (an authenticated peer flooding new incarnations is
/// refused beyond this, and counted).
pub const MAX_INCARNATIONS: usize = 4096;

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
    next: HashMap<(u32, u64), u64>,
}

impl Gate {
    pub fn new() -> Self {
        Self::default()
    }

    /// Classifies episode `seq` of `(actor_id, incarnation)`, sent while the actor's oldest
    /// unacknowledged episode was `base`; `room` says whether the learner's queue can take it.
    /// Only [`Verdict::Take`] advances the state.
    pub fn decide(&mut self, actor_id: u32, incarnation: u64, seq: u64, base: u64, room: bool) -> Verdict {
        let k = (actor_id, incarnation);
        let known = self.next.get(&k).copied();
        match known.unwrap_or(base) {
            next if seq < next => Verdict::Duplicate { next },
            next if seq > next => Verdict::Ahead { next },
            _ if !room => Verdict::Full,
            _ if known.is_none() && self.next.len() >= MAX_INCARNATIONS => Verdict::TooMany,
            _ => {
                let next = seq.saturating_add(1);
                self.next.insert(k, next);
                Verdict::Take { next }
            }
        }
    }

    /// Incarnations tracked.
    pub fn len(&self) -> usize {
        self.next.len()
    }

    pub fn is_empty(&self) -> bool {
        self.next.is_empty()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn in_order_is_taken_older_is_duplicate_newer_waits_for_the_resend() {
        let mut g = Gate::new();
        assert_eq!(
            g.decide(1, 9, 5, 5, true),
            Verdict::Take { next: 6 },
            "the first episode heard starts the incarnation"
        );
        assert_eq!(g.decide(1, 9, 6, 6, true), Verdict::Take { next: 7 });
        assert_eq!(g.decide(1, 9, 6, 6, true), Verdict::Duplicate { next: 7 });
        assert_eq!(g.decide(1, 9, 0, 0, true), Verdict::Duplicate { next: 7 });
        // 7 was lost with the link: 8 and 9 wait, 7 (resent) and then 8, 9 are taken.
        assert_eq!(g.decide(1, 9, 8, 8, true), Verdict::Ahead { next: 7 });
        assert_eq!(g.decide(1, 9, 9, 9, true), Verdict::Ahead { next: 7 });
        assert_eq!(g.decide(1, 9, 7, 7, true), Verdict::Take { next: 8 });
        assert_eq!(g.decide(1, 9, 8, 8, true), Verdict::Take { next: 9 });
        assert_eq!(g.decide(1, 9, 9, 9, true), Verdict::Take { next: 10 });
    }

    #[test]
    fn an_unknown_incarnation_starts_at_the_actors_oldest_unacknowledged_episode() {
        let mut g = Gate::new();
        // 0..5 were lost in transit to a new learner: 5 arrives first but must wait for them.
        assert_eq!(g.decide(1, 9, 5, 0, true), Verdict::Ahead { next: 0 });
        assert_eq!(g.decide(1, 9, 0, 0, true), Verdict::Take { next: 1 });
        // A restarted learner: the old one took 0..3, so the actor's outbox begins at 3.
        let mut g = Gate::new();
        assert_eq!(g.decide(1, 9, 3, 3, true), Verdict::Take { next: 4 });
        assert_eq!(g.decide(1, 9, 2, 2, true), Verdict::Duplicate { next: 4 }, "a known incarnation ignores base");
    }

    #[test]
    fn incarnations_and_actors_are_separate_and_a_full_queue_takes_nothing() {
        let mut g = Gate::new();
        assert_eq!(g.decide(1, 9, 0, 0, true), Verdict::Take { next: 1 });
        assert_eq!(g.decide(1, 10, 0, 0, true), Verdict::Take { next: 1 }, "a new incarnation starts afresh");
        assert_eq!(g.decide(2, 9, 3, 3, true), Verdict::Take { next: 4 });
        assert_eq!(g.decide(1, 9, 1, 1, false), Verdict::Full);
        assert_eq!(g.decide(1, 9, 1, 1, true), Verdict::Take { next: 2 }, "a refused episode is taken when resent");
        assert_eq!(g.decide(1, 9, 0, 0, false), Verdict::Duplicate { next: 2 }, "a duplicate needs no room");
        assert_eq!(Verdict::Full.ack(), None);
        assert_eq!(g.len(), 3);
    }

    #[test]
    fn the_number_of_incarnations_is_bounded() {
        let mut g = Gate::new();
        for i in 0..MAX_INCARNATIONS as u64 {
            assert!(matches!(g.decide(0, i, 0, 0, true), Verdict::Take { .. }));
        }
        assert_eq!(g.decide(0, u64::MAX, 0, 0, true), Verdict::TooMany);
        assert_eq!(g.decide(0, 3, 1, 1, true), Verdict::Take { next: 2 }, "known ones go on");
        assert_eq!(g.decide(0, 3, u64::MAX, u64::MAX, true), Verdict::Ahead { next: 2 });
    }
}
