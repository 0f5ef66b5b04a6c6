//! Per-actor sequence tracking for the learner: gaps, duplicates and restarts.
//!
//! Every actor process numbers its episodes `0, 1, 2, …` under an `incarnation` drawn at start:
//! its start time in Unix ms in the high bits and 20 random bits, so of two incarnations of one
//! actor id the larger started later. The learner feeds every accepted episode's `(actor_id, incarnation, seq)` to a
//! [`SeqTracker`], which says whether it is the next one, whether some are missing, whether it was
//! seen already (a resend after a timeout can duplicate one), or whether it is the first of a new
//! incarnation (an actor start or restart, or a learner restart meeting a running actor).
//!
//! Pure bookkeeping: no I/O, no clock.

use std::collections::HashMap;

/// What one observed sequence number means.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum SeqEvent {
    /// Exactly the next expected number.
    InOrder,
    /// The first episode of an `(actor_id, incarnation)` pair not seen before. `previous` is the
    /// incarnation this actor id had until now (a restart), `None` for a first contact.
    /// `first_seq` > 0 is normal when the learner restarted while the actor kept running.
    NewIncarnation { previous: Option<u64>, first_seq: u64 },
    /// `missing` numbers were skipped before this one (which is accepted as the new position).
    Gap { missing: u64 },
    /// Below the next expected number: a duplicate or an out-of-order episode.
    Duplicate { expected: u64 },
    /// An older incarnation of an actor whose newer incarnation was already seen.
    StaleIncarnation { current: u64 },
    /// Further ahead than any real gap can be ([`MAX_SEQ_JUMP`]): a forged or corrupted number.
    /// Not accepted, and the expected number does not move (so it cannot starve the actor's
    /// real episodes as duplicates).
    OutOfRange { expected: u64 },
}

/// The largest believable jump of an actor's sequence: far more episodes than an actor's outbox
/// and the learner's queue can lose.
pub const MAX_SEQ_JUMP: u64 = 1 << 20;

/// Running totals over all actors.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct SeqTotals {
    pub in_order: u64,
    /// Sum of the `missing` counts of [`SeqEvent::Gap`].
    pub missing: u64,
    pub gaps: u64,
    pub duplicates: u64,
    pub incarnations: u64,
    /// New incarnations of an actor id already seen.
    pub restarts: u64,
    pub stale: u64,
    pub out_of_range: u64,
    /// Actor ids that two live processes send as (see [`SHARED_ID_AFTER`]).
    pub shared_ids: u64,
}

/// Episodes of one replaced incarnation after which it is taken to be alive, not late: a
/// restarted actor's old process can deliver at most its outbox late, a second live process with
/// the same actor id (two hosts using the same `--first-id`) keeps sending.
pub const SHARED_ID_AFTER: u64 = 32;

#[derive(Debug, Clone, Copy)]
struct ActorState {
    incarnation: u64,
    next: u64,
}

/// The learner's view of every actor's sequence.
#[derive(Debug, Clone, Default)]
pub struct SeqTracker {
    actors: HashMap<u32, ActorState>,
    /// Incarnations that were replaced, per actor id, so their late episodes are recognised.
    retired: HashMap<u32, Vec<u64>>,
    /// Episodes received per replaced incarnation (bounded: cleared past 4,096 entries).
    stale_from: HashMap<(u32, u64), u64>,
    totals: SeqTotals,
}

impl SeqTracker {
    pub fn new() -> Self {
        Self::default()
    }

    /// Records one episode and classifies it.
    pub fn observe(&mut self, actor_id: u32, incarnation: u64, seq: u64) -> SeqEvent {
        let ev = match self.actors.get_mut(&actor_id) {
            None => {
                self.actors.insert(actor_id, ActorState { incarnation, next: seq.saturating_add(1) });
                SeqEvent::NewIncarnation { previous: None, first_seq: seq }
            }
            Some(st) if st.incarnation == incarnation => {
                if seq == st.next {
                    st.next = seq.saturating_add(1);
                    SeqEvent::InOrder
                } else if seq > st.next.saturating_add(MAX_SEQ_JUMP) {
                    SeqEvent::OutOfRange { expected: st.next }
                } else if seq > st.next {
                    let missing = seq - st.next;
                    st.next = seq.saturating_add(1);
                    SeqEvent::Gap { missing }
                } else {
                    SeqEvent::Duplicate { expected: st.next }
                }
            }
            Some(st) => {
                let retired = self.retired.entry(actor_id).or_default();
                // An older process arriving late (its number is smaller) is not a restart.
                if retired.contains(&incarnation) || incarnation < st.incarnation {
                    if self.stale_from.len() >= 4096 {
                        self.stale_from.clear();
                    }
                    let n = self.stale_from.entry((actor_id, incarnation)).or_insert(0);
                    *n += 1;
                    if *n == SHARED_ID_AFTER {
                        self.totals.shared_ids += 1;
                    }
                    SeqEvent::StaleIncarnation { current: st.incarnation }
                } else {
                    let previous = st.incarnation;
                    retired.push(previous);
                    // Bounded: only the last few replaced incarnations matter.
                    if retired.len() > 8 {
                        retired.remove(0);
                    }
                    *st = ActorState { incarnation, next: seq.saturating_add(1) };
                    SeqEvent::NewIncarnation { previous: Some(previous), first_seq: seq }
                }
            }
        };
        let t = &mut self.totals;
        match ev {
            SeqEvent::InOrder => t.in_order += 1,
            SeqEvent::NewIncarnation { previous, .. } => {
                t.incarnations += 1;
                if previous.is_some() {
                    t.restarts += 1;
                }
            }
            SeqEvent::Gap { missing } => {
                t.gaps += 1;
                t.missing += missing;
            }
            SeqEvent::Duplicate { .. } => t.duplicates += 1,
            SeqEvent::StaleIncarnation { .. } => t.stale += 1,
            SeqEvent::OutOfRange { .. } => t.out_of_range += 1,
        }
        ev
    }

    /// The next expected sequence number of `actor_id`'s current incarnation.
    pub fn next_expected(&self, actor_id: u32) -> Option<(u64, u64)> {
        self.actors.get(&actor_id).map(|s| (s.incarnation, s.next))
    }

    /// Number of actor ids seen.
    pub fn actors(&self) -> usize {
        self.actors.len()
    }

    pub fn totals(&self) -> SeqTotals {
        self.totals
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn two_live_processes_with_one_actor_id_are_told_from_a_restart() {
        // A restart: the old process delivers a few late episodes. Not shared.
        let mut t = SeqTracker::new();
        for s in 0..5 {
            t.observe(3, 10, s);
        }
        t.observe(3, 20, 0);
        for s in 5..10 {
            assert_eq!(t.observe(3, 10, s), SeqEvent::StaleIncarnation { current: 20 });
        }
        assert_eq!(t.totals().shared_ids, 0);
        // Two hosts both sending as actor 7, interleaved: counted once, whichever is newer.
        let mut t = SeqTracker::new();
        for s in 0..(2 * SHARED_ID_AFTER) {
            t.observe(7, 500, s);
            t.observe(7, 400, s);
        }
        assert_eq!(t.totals().shared_ids, 1);
    }

    #[test]
    fn a_forged_huge_sequence_number_cannot_starve_the_real_episodes() {
        let mut t = SeqTracker::new();
        assert!(matches!(t.observe(1, 9, 0), SeqEvent::NewIncarnation { .. }));
        assert_eq!(t.observe(1, 9, u64::MAX), SeqEvent::OutOfRange { expected: 1 });
        assert_eq!(t.observe(1, 9, 1), SeqEvent::InOrder, "the real next one is still accepted");
        assert_eq!(t.observe(1, 9, 2 + MAX_SEQ_JUMP + 1), SeqEvent::OutOfRange { expected: 2 });
        assert_eq!(t.observe(1, 9, 2 + MAX_SEQ_JUMP), SeqEvent::Gap { missing: MAX_SEQ_JUMP });
        assert_eq!(t.totals().out_of_range, 2);
    }

    #[test]
    fn in_order_gaps_duplicates_and_restarts() {
        let mut t = SeqTracker::new();
        assert_eq!(t.observe(1, 100, 0), SeqEvent::NewIncarnation { previous: None, first_seq: 0 });
        assert_eq!(t.observe(1, 100, 1), SeqEvent::InOrder);
        assert_eq!(t.observe(1, 100, 2), SeqEvent::InOrder);
        assert_eq!(t.observe(1, 100, 5), SeqEvent::Gap { missing: 2 });
        assert_eq!(t.observe(1, 100, 6), SeqEvent::InOrder);
        assert_eq!(t.observe(1, 100, 6), SeqEvent::Duplicate { expected: 7 });
        assert_eq!(t.observe(1, 100, 3), SeqEvent::Duplicate { expected: 7 });
        assert_eq!(t.next_expected(1), Some((100, 7)));
        // Another actor is independent.
        assert_eq!(t.observe(2, 7, 40), SeqEvent::NewIncarnation { previous: None, first_seq: 40 });
        assert_eq!(t.observe(2, 7, 41), SeqEvent::InOrder);
        // Actor 1 restarts.
        assert_eq!(t.observe(1, 200, 0), SeqEvent::NewIncarnation { previous: Some(100), first_seq: 0 });
        assert_eq!(t.observe(1, 200, 1), SeqEvent::InOrder);
        // A late episode of the old incarnation is recognised as stale, not as another restart.
        assert_eq!(t.observe(1, 100, 7), SeqEvent::StaleIncarnation { current: 200 });
        assert_eq!(t.next_expected(1), Some((200, 2)));
        let tot = t.totals();
        assert_eq!(tot.in_order, 5);
        assert_eq!((tot.gaps, tot.missing), (1, 2));
        assert_eq!(tot.duplicates, 2);
        assert_eq!((tot.incarnations, tot.restarts), (3, 1));
        assert_eq!(tot.stale, 1);
        assert_eq!(t.actors(), 2);
    }

    #[test]
    fn an_older_process_first_heard_from_late_is_stale_not_a_restart() {
        let mut t = SeqTracker::new();
        assert!(matches!(t.observe(3, 500, 0), SeqEvent::NewIncarnation { previous: None, .. }));
        // Incarnation 400 started before 500 but its first episode arrives only now.
        assert_eq!(t.observe(3, 400, 9), SeqEvent::StaleIncarnation { current: 500 });
        assert_eq!(t.observe(3, 500, 1), SeqEvent::InOrder, "500 is still the current one");
        assert_eq!(t.totals().restarts, 0);
    }

    #[test]
    fn extreme_numbers_do_not_overflow() {
        let mut t = SeqTracker::new();
        t.observe(0, 0, u64::MAX);
        assert_eq!(t.observe(0, 0, 0), SeqEvent::Duplicate { expected: u64::MAX });
    }
}
