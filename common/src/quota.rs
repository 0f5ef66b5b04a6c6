//! Flow control between the learner and its actors: how many training episodes each actor may
//! make per weights version, so that together they make what the learner consumes and policy lag
//! stays bounded whatever the actor count. The one home of the rule the learner, the actor and
//! the learner's in-process test actors all follow.
//!
//! - The learner publishes a new version every [`BroadcastPlan::every_updates`] updates and puts
//!   each actor's [`BroadcastPlan::quota`] on it ([`broadcast_plan`]). The plan's version is
//!   stretched so that the actors' shares add up to exactly what the learner consumes in it, never
//!   more: a surplus would queue at the learner, episode after episode, as policy lag.
//! - An actor may make [`per_version_limit`] training episodes per grant (the quota, capped by
//!   the config's `actors.max_episodes_per_version`). Its [`Credit`] gets one such share with
//!   every message that advances the learner's credit serial
//!   ([`crate::wire::WeightsMsg::credit_serial`]: a plan version, the learner idle for want of data,
//!   its heartbeat; not the version that announces an epoch's evaluation) and holds at most a
//!   share plus `actors.lead_episodes` ([`grant`]); with no credit left it delivers what it made
//!   and waits for the next message.
//!
//! Evaluation episodes are outside the quota (see [`crate::eval`]). The learner's own brake is
//! separate: it takes episodes only while its updates are not behind (samples per insert).

use crate::config::Config;

/// How often the learner broadcasts and how many training episodes each actor may make per
/// version.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct BroadcastPlan {
    /// Updates between two weights versions.
    pub every_updates: u64,
    /// Training episodes per actor per version (0: no quota, before any actor is known).
    pub quota: u32,
}

/// The actors together make what the learner consumes per version: a version lasts
/// `actors.weights_every_updates` updates, stretched to one episode's worth of updates per actor
/// when more actors are known than that (so each may make at least one); each actor's quota is
/// its share of the episodes those updates consume, rounded up, and the version is then stretched
/// to the updates that consume all the shares (3 actors on 16 episodes per 40 updates: quotas of
/// 6 and versions of 45 updates). Without a quota each actor would make
/// `actors.max_episodes_per_version`; with quotas rounded up and the version not stretched, N
/// actors would make up to N − 1 episodes per version more than the learner takes, and the
/// surplus would queue up as policy lag.
pub fn broadcast_plan(cfg: &Config, n_actors: usize) -> BroadcastPlan {
    let t = &cfg.train;
    let updates_per_episode = t.updates_per_cycle as f64 / cfg.episodes_per_cycle().max(1) as f64;
    let every_updates = cfg.actors.weights_every_updates.max((n_actors as f64 * updates_per_episode).ceil() as u64);
    if n_actors == 0 {
        return BroadcastPlan { every_updates, quota: 0 };
    }
    let per_version = every_updates as f64 / updates_per_episode.max(f64::MIN_POSITIVE);
    let quota = (per_version / n_actors as f64 - 1e-9).ceil().clamp(1.0, f64::from(u32::MAX)) as u32;
    // The updates that consume quota × n episodes, exactly: ⌈quota · n · updates / episodes⌉.
    let shares = u128::from(quota) * n_actors as u128 * t.updates_per_cycle as u128;
    let consuming = shares.div_ceil(cfg.episodes_per_cycle().max(1) as u128);
    let every_updates = every_updates.max(u64::try_from(consuming).unwrap_or(u64::MAX));
    BroadcastPlan { every_updates, quota }
}

/// Training episodes an actor may make per grant (one per plan version): the learner's `quota` (its share
/// of what the learner consumes) and the config's `max` (0 = no limit), whichever is smaller.
pub fn per_version_limit(max: u32, quota: u32) -> u32 {
    match (max, quota) {
        (0, q) => q,
        (m, 0) => m,
        (m, q) => m.min(q),
    }
}

/// The training episodes an actor may make before it waits again, after a weights message that
/// allows `limit` per version (0 = no limit, then this is unused): each granting message adds `limit`
/// more on top of what is left (`credit`), and at most `limit + lead` are held (the first weights
/// give `limit + lead`). With `lead = 0` that is the lockstep of one share per message; with
/// `lead > 0` the actor keeps up to `lead` episodes in hand, so the learner finds one waiting
/// when it publishes, while the episodes per message in the long run stay `limit`.
pub fn grant(credit: u32, limit: u32, lead: u32) -> u32 {
    credit.saturating_add(limit).min(limit.saturating_add(lead))
}

/// An actor's allowance of training episodes under the newest weights message it holds.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Credit {
    /// `(learner, credit_serial)` of the last message that granted a share.
    granted_by: (u64, u64),
    /// The config's cap per version (0 = none).
    max_per_version: u32,
    /// Episodes it may hold beyond one share.
    lead: u32,
    /// The learner's quota on the message held (0 = none).
    quota: u32,
    /// Training episodes still allowed before waiting for a newer message.
    left: u32,
}

impl Credit {
    /// The allowance the first weights message gives (from `learner`, at `serial`): a share and
    /// the lead.
    pub fn first(max_per_version: u32, lead: u32, quota: u32, learner: u64, serial: u64) -> Self {
        let limit = per_version_limit(max_per_version, quota);
        Credit { granted_by: (learner, serial), max_per_version, lead, quota, left: limit.saturating_add(lead) }
    }

    /// The allowance of `cfg`'s actors after a first message with `quota` from `learner` at
    /// `serial`.
    pub fn for_config(cfg: &Config, quota: u32, learner: u64, serial: u64) -> Self {
        Credit::first(cfg.max_episodes_per_version(), cfg.actors.lead_episodes, quota, learner, serial)
    }

    /// A newer message (a new version, or the same one re-sent): its quota, and one more share if
    /// it advances the credit serial of its learner or comes from another learner (a restart,
    /// whose serial starts again). Returns whether it granted. A message that repeats the serial
    /// (the version announcing an epoch's evaluation) grants nothing, so announcements do not add
    /// up to a queue at a busy learner.
    pub fn on_weights(&mut self, quota: u32, learner: u64, serial: u64) -> bool {
        self.quota = quota;
        if self.granted_by == (learner, serial) {
            return false;
        }
        self.granted_by = (learner, serial);
        self.left = grant(self.left, self.limit(), self.lead);
        true
    }

    /// Training episodes per version under the quota held (0 = no limit).
    pub fn limit(&self) -> u32 {
        per_version_limit(self.max_per_version, self.quota)
    }

    /// The learner's quota on the message held.
    pub fn quota(&self) -> u32 {
        self.quota
    }

    /// Training episodes still allowed before waiting.
    pub fn left(&self) -> u32 {
        self.left
    }

    /// Whether a training episode may be made now: no limit, or credit left.
    pub fn allows(&self) -> bool {
        self.limit() == 0 || self.left > 0
    }

    /// One training episode made.
    pub fn spend(&mut self) {
        self.left = self.left.saturating_sub(1);
    }
}

#[cfg(test)]
mod tests {
    use proptest::prelude::*;

    use super::*;

    fn plan(cfg: &Config, n: usize) -> (u64, u32) {
        let p = broadcast_plan(cfg, n);
        (p.every_updates, p.quota)
    }

    #[test]
    fn actors_share_what_the_learner_consumes_per_version() {
        let mut cfg = Config::default();
        // Baselines: 2 episodes per 40 updates, weights every 40 updates: 2 episodes per version.
        let t = (cfg.train.episodes_per_cycle, cfg.train.updates_per_cycle, cfg.actors.weights_every_updates);
        assert_eq!(t, (2, 40, 40));
        assert_eq!(plan(&cfg, 0), (40, 0), "no actor known yet: no quota");
        assert_eq!(plan(&cfg, 1), (40, 2));
        assert_eq!(plan(&cfg, 2), (40, 1));
        // More actors than episodes per version: the version lasts one episode per actor.
        assert_eq!(plan(&cfg, 3), (60, 1));
        assert_eq!(plan(&cfg, 16), (320, 1));
        cfg.actors.weights_every_updates = 200; // 10 episodes per version
        assert_eq!(plan(&cfg, 3), (240, 4), "rounded up, and the version stretched to the 12 episodes");
        assert_eq!(plan(&cfg, 10), (200, 1));
        assert_eq!(plan(&cfg, 5), (200, 2), "exact shares are not rounded up");
        // FetchPush's 8 workers pooled: 16 episodes per 40 updates.
        cfg.train.workers_equivalent = 8;
        cfg.actors.weights_every_updates = 40;
        assert_eq!(plan(&cfg, 1), (40, 16));
        assert_eq!(plan(&cfg, 3), (45, 6), "18 episodes made, 18 consumed");
    }

    #[test]
    fn the_per_version_limit_is_the_smaller_of_quota_and_config() {
        assert_eq!(per_version_limit(2, 0), 2, "no quota from the learner");
        assert_eq!(per_version_limit(2, 1), 1, "two actors share what one would make");
        assert_eq!(per_version_limit(2, 5), 2, "the config caps a generous quota");
        assert_eq!(per_version_limit(0, 3), 3);
        assert_eq!(per_version_limit(0, 0), 0, "no limit at all");
    }

    #[test]
    fn each_grant_adds_a_share_and_the_lead_caps_what_is_held() {
        // Lockstep: every grant gives exactly one share, whatever was left.
        assert_eq!(grant(0, 2, 0), 2);
        assert_eq!(grant(1, 2, 0), 2);
        // A lead of 1: one episode in hand at most, however many messages arrive unused.
        assert_eq!(grant(0, 2, 1), 2);
        assert_eq!(grant(1, 2, 1), 3);
        assert_eq!(grant(3, 2, 1), 3);
        // In the long run one share per message: make 2, get 2, from the first message's 2 + 1.
        let mut credit = 3;
        let mut made = 0;
        for _ in 0..100 {
            made += credit.min(2);
            credit -= credit.min(2);
            credit = grant(credit, 2, 1);
        }
        assert_eq!((made, credit), (200, 3));
        assert_eq!(grant(u32::MAX, u32::MAX, u32::MAX), u32::MAX, "saturates, no overflow");
    }

    #[test]
    fn the_credit_starts_with_a_share_and_the_lead_and_waits_when_spent() {
        let mut c = Credit::first(2, 1, 0, 7, 0);
        assert_eq!((c.limit(), c.left()), (2, 3));
        for _ in 0..3 {
            assert!(c.allows());
            c.spend();
        }
        assert!(!c.allows(), "spent: wait for a newer message");
        assert!(c.on_weights(1, 7, 1));
        assert_eq!((c.quota(), c.limit(), c.left()), (1, 1, 1), "the learner's quota lowers the share");
        assert!(c.on_weights(1, 7, 2));
        assert_eq!(c.left(), 2, "one share plus the lead at most");
        assert!(c.on_weights(1, 7, 3));
        assert_eq!(c.left(), 2);
        let mut free = Credit::first(0, 0, 0, 7, 0);
        free.spend();
        assert!(free.allows() && free.limit() == 0, "no limit at all: never waits");
    }

    #[test]
    fn a_message_that_repeats_the_serial_grants_nothing() {
        let mut c = Credit::first(2, 0, 0, 7, 4);
        c.spend();
        c.spend();
        assert!(!c.on_weights(2, 7, 4), "the evaluation announcement repeats serial 4");
        assert!(!c.allows(), "no share from it");
        assert!(c.on_weights(2, 7, 5));
        assert_eq!(c.left(), 2);
        c.spend();
        c.spend();
        assert!(c.on_weights(2, 9, 5), "a restarted learner grants, even at a serial seen before");
        assert_eq!(c.left(), 2);
    }

    proptest! {
        /// What N actors make per version is what the learner consumes in it, never more (a
        /// surplus would queue up as lag), and less only by a fraction of one update's episodes
        /// (the learner idles at most briefly, and its idle grants make that up).
        #[test]
        fn what_the_actors_make_per_version_matches_what_the_learner_consumes(
            epc in 1usize..8, upc in 1usize..100, every in 1u64..400, n in 1usize..64,
        ) {
            let mut cfg = Config::default();
            cfg.train.episodes_per_cycle = epc;
            cfg.train.updates_per_cycle = upc;
            cfg.actors.weights_every_updates = every;
            let p = broadcast_plan(&cfg, n);
            let consumed = p.every_updates as f64 * epc as f64 / upc as f64;
            let made = (n as u64 * u64::from(p.quota)) as f64;
            prop_assert!(made <= consumed + 1e-9, "{p:?}: {made} made, {consumed} consumed");
            prop_assert!(consumed < made + epc as f64 / upc as f64, "{p:?}: {made} made, {consumed} consumed");
            prop_assert!(p.every_updates >= every && p.quota >= 1);
        }

        /// Over many messages, an actor that makes all it may makes one share per message on
        /// average, never holds more than a share plus the lead, and never makes more than it was
        /// granted.
        #[test]
        fn a_credit_yields_one_share_per_message_in_the_long_run(
            max in 0u32..6, quota in 0u32..6, lead in 0u32..4, use_every in 1u32..4,
        ) {
            let mut c = Credit::first(max, lead, quota, 1, 0);
            let limit = c.limit();
            prop_assume!(limit > 0);
            let (mut made, messages) = (0u64, 200u64);
            for m in 0..messages {
                if m % u64::from(use_every) == 0 {
                    while c.allows() {
                        c.spend();
                        made += 1;
                    }
                }
                prop_assert!(c.on_weights(quota, 1, m + 1));
                prop_assert!(c.left() <= limit + lead);
            }
            prop_assert!(made <= u64::from(limit) * messages + u64::from(lead));
            if use_every == 1 {
                prop_assert!(made + u64::from(limit) + u64::from(lead) >= u64::from(limit) * messages);
            }
        }
    }
}
