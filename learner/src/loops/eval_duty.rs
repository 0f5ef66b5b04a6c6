//! Which actors the evaluations may count on: an actor asked for evaluation episodes that sends
//! none for [`SILENCE`] (a fake or broken actor id that only sends training episodes) is left out
//! of the evaluators, so its share goes to the others and the epoch's row completes; it may
//! evaluate again after [`BENCH`], or as soon as it sends an evaluation episode.
//!
//! [`Roster`] keeps the evaluator list steady while an evaluation is open, so that an actor that
//! joins never reruns an episode another actor already has under way.
//!
//! Pure bookkeeping over explicit instants; the learner loop calls [`EvalDuty::review`] about once
//! a second and [`EvalDuty::delivered`] for every evaluation episode.

use std::collections::BTreeMap;
use std::time::{Duration, Instant};

/// How long an actor may owe evaluation episodes before it is left out.
pub(crate) const SILENCE: Duration = Duration::from_secs(30);
/// How long an actor that owed too long is left out.
pub(crate) const BENCH: Duration = Duration::from_secs(300);

/// Per actor id: since when it owes evaluation episodes, and since when it is left out.
#[derive(Debug, Clone, Default)]
pub(crate) struct EvalDuty {
    owing: BTreeMap<u32, Instant>,
    benched: BTreeMap<u32, Instant>,
}

impl EvalDuty {
    /// Whether `actor_id` is left out of the evaluators now.
    pub(crate) fn is_benched(&self, actor_id: u32) -> bool {
        self.benched.contains_key(&actor_id)
    }

    /// An evaluation episode arrived from `actor_id`: it owes nothing and may evaluate again.
    pub(crate) fn delivered(&mut self, actor_id: u32) {
        self.owing.remove(&actor_id);
        self.benched.remove(&actor_id);
    }

    /// Looks at the evaluators named now (`listed`) and whether each has episodes to run
    /// (`owes`): an actor that owes starts owing now unless it already did, one that owes
    /// nothing is cleared. An actor that has owed for longer than [`SILENCE`] is left out, unless
    /// no other listed actor would be left to evaluate. Returns the actors left out by this call
    /// (to be logged); those left out for longer than [`BENCH`] are let back in.
    pub(crate) fn review(&mut self, listed: &[u32], owes: impl Fn(u32) -> bool, now: Instant) -> Vec<u32> {
        self.benched.retain(|_, since| now.saturating_duration_since(*since) < BENCH);
        self.owing.retain(|id, _| listed.contains(id) && owes(*id));
        for &id in listed {
            if owes(id) {
                self.owing.entry(id).or_insert(now);
            }
        }
        let mut left_out = Vec::new();
        let mut remaining = listed.len();
        for &id in listed {
            let late = self.owing.get(&id).is_some_and(|since| now.saturating_duration_since(*since) > SILENCE);
            if late && remaining > 1 {
                self.owing.remove(&id);
                self.benched.insert(id, now);
                left_out.push(id);
                remaining -= 1;
            }
        }
        left_out
    }
}

/// The evaluator list the weights messages carry. Episodes are shared by position in it
/// ([`erher_common::eval::share`]), so a list that changes while an evaluation is open moves
/// indices between actors, and an index that moved may already be under way at its old owner
/// (the learner has not received it yet): the new owner runs it again. So while an evaluation is
/// open the list only loses actors (silent or left out: their episodes must go to the others);
/// newly heard actors join once no evaluation is open, or at once when nobody else is left.
#[derive(Debug, Clone, Default)]
pub(crate) struct Roster {
    listed: Vec<u32>,
}

impl Roster {
    /// The list for the next weights message, from the actors that may evaluate now
    /// (`eligible`, in share order) and whether an evaluation is open.
    pub(crate) fn update(&mut self, eligible: &[u32], open: bool) -> &[u32] {
        if open {
            self.listed.retain(|id| eligible.contains(id));
        }
        if !open || self.listed.is_empty() {
            self.listed.clear();
            self.listed.extend_from_slice(eligible);
        }
        &self.listed
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_roster_takes_newcomers_only_between_evaluations_and_loses_the_silent_at_once() {
        let mut r = Roster::default();
        assert_eq!(r.update(&[3], false), [3]);
        // Actor 1 is heard while actor 3 runs an open evaluation alone: 3 keeps every index.
        assert_eq!(r.update(&[1, 3], true), [3]);
        // Once no evaluation is open it joins, in share order.
        assert_eq!(r.update(&[1, 3], false), [1, 3]);
        // An actor that falls silent or is left out goes at once, open or not.
        assert_eq!(r.update(&[1], true), [1]);
        // With nobody left, whoever is eligible takes over the open evaluation.
        assert_eq!(r.update(&[4, 5], true), [4, 5]);
        assert_eq!(r.update(&[], true), [] as [u32; 0]);
        assert_eq!(r.update(&[2], true), [2]);
    }

    #[test]
    fn an_actor_that_never_evaluates_is_left_out_and_its_share_moves() {
        let t0 = Instant::now();
        let mut d = EvalDuty::default();
        let listed = [1, 2];
        // Both owe; actor 2 answers, actor 1 never does.
        assert!(d.review(&listed, |_| true, t0).is_empty());
        d.delivered(2);
        assert!(d.review(&listed, |_| true, t0 + Duration::from_secs(10)).is_empty());
        assert!(d.review(&listed, |_| true, t0 + Duration::from_secs(29)).is_empty());
        assert_eq!(d.review(&listed, |_| true, t0 + Duration::from_secs(31)), [1]);
        assert!(d.is_benched(1) && !d.is_benched(2));
        // Back after BENCH, or at once when it sends an evaluation episode.
        assert!(d.review(&[2], |_| true, t0 + Duration::from_secs(200)).is_empty());
        assert!(d.is_benched(1));
        d.review(&[2], |_| true, t0 + Duration::from_secs(31) + BENCH);
        assert!(!d.is_benched(1));
        d.review(&listed, |_| true, t0 + Duration::from_secs(400));
        d.review(&listed, |_| true, t0 + Duration::from_secs(431));
        assert!(d.is_benched(1));
        d.delivered(1);
        assert!(!d.is_benched(1));
    }

    #[test]
    fn nothing_owed_is_never_late_and_the_last_evaluator_stays() {
        let t0 = Instant::now();
        let mut d = EvalDuty::default();
        // Listed but with no episode in its share (more actors than episodes): never late.
        assert!(d.review(&[1, 2], |id| id == 2, t0).is_empty());
        assert_eq!(d.review(&[1, 2], |id| id == 2, t0 + Duration::from_secs(60)), [2]);
        assert!(!d.is_benched(1));
        // A lone actor that is slow is never left out: nobody else would evaluate.
        let mut d = EvalDuty::default();
        d.review(&[7], |_| true, t0);
        assert!(d.review(&[7], |_| true, t0 + Duration::from_secs(120)).is_empty());
        assert!(!d.is_benched(7));
        // Owing stops when the evaluations close (nothing open): a later one starts afresh.
        let mut d = EvalDuty::default();
        d.review(&[1, 2], |_| true, t0);
        d.review(&[1, 2], |_| false, t0 + Duration::from_secs(20));
        assert!(d.review(&[1, 2], |_| true, t0 + Duration::from_secs(40)).is_empty());
        assert!(!d.is_benched(1) && !d.is_benched(2));
    }
}
