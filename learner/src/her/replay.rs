//! Replay buffer of whole episodes with hindsight relabelling (future strategy) and ranking.
//!
//! Storage is episode-major and preallocated: a FIFO ring of episode slots holding observations,
//! achieved goals, goals and actions. Two relabelling modes:
//! - [`HerMode::Insert`] (the paper's Algorithm 1, default): while an episode is inserted, each
//!   step gets its original transition plus up to k relabelled ones (goals `ag[t']` with t' uniform
//!   in t+1..=T), each kept only if the ranking rule passes. Kept transitions are 8-byte
//!   [`Entry`]s in a second FIFO ring, evicted together with their episode.
//! - [`HerMode::Sample`] (baselines, SB3): episodes and steps are drawn uniformly at sample time
//!   and the goal is relabelled with probability k/(1+k). Under the paper rule a refused goal
//!   redraws the row, so the batch stays full and holds what insert mode would store.
//!
//! The released-code rule is a sample-time mask in either mode: rows with `‖ag_{t+1} − g‖ ≥ thr`
//! are dropped and the minibatch shrinks. Rewards are recomputed with `erher_common::goal`.

use erher_common::config::HerMode;
use erher_common::goal::{goal_distance, sparse_reward};
use erher_common::{Episode, TaskId};
use rand::Rng;

use crate::batch::Batch;
use crate::her::ranking::{RankRule, RankStats, keeps};

/// `goal_t` value of an entry that keeps the episode's original goal.
const ORIGINAL: u8 = u8::MAX;
/// Draws of one sample-mode row under the paper rule before it takes its original goal.
const MAX_DRAWS: usize = 1024;

/// One stored transition in insert mode: an index into the episode ring.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
#[repr(C)]
pub(crate) struct Entry {
    pub(crate) slot: u32,
    pub(crate) t: u8,
    /// Index into the episode's achieved goals of the hindsight goal, or [`ORIGINAL`].
    pub(crate) goal_t: u8,
    /// Sparse reward (−1 or 0) recomputed at insertion.
    pub(crate) reward: i8,
    _pad: u8,
}

/// What to build a buffer for.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct ReplayConfig {
    pub(crate) task: TaskId,
    /// Capacity in environment transitions (episodes × T).
    pub(crate) capacity: usize,
    pub(crate) mode: HerMode,
    pub(crate) k: usize,
    pub(crate) rule: RankRule,
}

/// Errors inserting an episode.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum ReplayError {
    #[error("episode is for task {got}, buffer holds {expected}")]
    Task { got: TaskId, expected: TaskId },
    #[error("episode has {got} steps, buffer holds episodes of {expected}")]
    Steps { got: usize, expected: usize },
    #[error("episode shape: {0}")]
    Shape(String),
    #[error("episode length {0} is above the supported maximum of 254 steps")]
    TooLong(usize),
}

/// The replay buffer.
#[derive(Debug)]
pub(crate) struct ReplayBuffer {
    cfg: ReplayConfig,
    steps: usize,
    od: usize,
    gd: usize,
    ad: usize,
    slots: usize,
    obs: Vec<f32>,
    ag: Vec<f32>,
    goal: Vec<f32>,
    act: Vec<f32>,
    /// Next slot to write; the ring holds `n_episodes` episodes ending just before it.
    next: usize,
    n_episodes: usize,
    entries: Vec<Entry>,
    e_head: usize,
    e_len: usize,
    slot_entries: Vec<u32>,
    stats: RankStats,
    inserted_episodes: u64,
}

impl ReplayBuffer {
    /// Preallocates a buffer for episodes of `steps` steps.
    pub(crate) fn new(cfg: ReplayConfig, steps: usize) -> Result<Self, ReplayError> {
        if steps > 254 {
            return Err(ReplayError::TooLong(steps));
        }
        let s = cfg.task.spec();
        let slots = (cfg.capacity / steps).max(2);
        let n_entries = if cfg.mode == HerMode::Insert { slots * steps * (1 + cfg.k) } else { 0 };
        Ok(ReplayBuffer {
            cfg,
            steps,
            od: s.obs_dim,
            gd: s.goal_dim,
            ad: s.act_dim,
            slots,
            obs: vec![0.0; slots * (steps + 1) * s.obs_dim],
            ag: vec![0.0; slots * (steps + 1) * s.goal_dim],
            goal: vec![0.0; slots * s.goal_dim],
            act: vec![0.0; slots * steps * s.act_dim],
            next: 0,
            n_episodes: 0,
            entries: vec![Entry::default(); n_entries],
            e_head: 0,
            e_len: 0,
            slot_entries: vec![0; slots],
            stats: RankStats::default(),
            inserted_episodes: 0,
        })
    }

    #[cfg(test)]
    /// Bytes of preallocated storage per environment transition.
    pub(crate) fn bytes_per_transition(&self) -> f64 {
        self.memory_bytes() as f64 / (self.slots * self.steps) as f64
    }

    #[cfg(test)]
    /// Total preallocated bytes.
    pub(crate) fn memory_bytes(&self) -> usize {
        4 * (self.obs.len() + self.ag.len() + self.goal.len() + self.act.len())
            + std::mem::size_of::<Entry>() * self.entries.len()
            + 4 * self.slot_entries.len()
    }

    #[cfg(test)]
    /// Stored episodes.
    pub(crate) fn episodes(&self) -> usize {
        self.n_episodes
    }

    /// Stored environment transitions.
    pub(crate) fn transitions(&self) -> usize {
        self.n_episodes * self.steps
    }

    #[cfg(test)]
    /// Stored insert-mode entries (original plus kept relabelled transitions).
    pub(crate) fn entries(&self) -> usize {
        self.e_len
    }

    /// What the ranker did so far.
    pub(crate) fn rank_stats(&self) -> &RankStats {
        &self.stats
    }

    /// Adds ranker counts (a checkpoint's, taken before the row they belong to was written).
    pub(crate) fn add_rank_counts(&mut self, proposed: u64, kept: u64) {
        self.stats.proposed += proposed;
        self.stats.kept += kept;
    }

    pub(crate) fn take_rank_stats(&mut self) -> RankStats {
        std::mem::take(&mut self.stats)
    }

    fn ag_at(&self, slot: usize, t: usize) -> &[f32] {
        let o = (slot * (self.steps + 1) + t) * self.gd;
        &self.ag[o..o + self.gd]
    }

    fn obs_at(&self, slot: usize, t: usize) -> &[f32] {
        let o = (slot * (self.steps + 1) + t) * self.od;
        &self.obs[o..o + self.od]
    }

    fn goal_of(&self, slot: usize) -> &[f32] {
        &self.goal[slot * self.gd..(slot + 1) * self.gd]
    }

    fn act_at(&self, slot: usize, t: usize) -> &[f32] {
        let o = (slot * self.steps + t) * self.ad;
        &self.act[o..o + self.ad]
    }

    /// Inserts an episode, evicting the oldest when full. In insert mode, relabels and ranks with
    /// `threshold` (the current one, if a schedule is used). Returns the number of entries added.
    pub(crate) fn insert<R: Rng>(
        &mut self,
        ep: &Episode,
        threshold: Option<f64>,
        rng: &mut R,
    ) -> Result<usize, ReplayError> {
        if ep.task != self.cfg.task {
            return Err(ReplayError::Task { got: ep.task, expected: self.cfg.task });
        }
        if ep.steps() != self.steps {
            return Err(ReplayError::Steps { got: ep.steps(), expected: self.steps });
        }
        ep.check_shape().map_err(ReplayError::Shape)?;
        let slot = self.next;
        if self.n_episodes == self.slots {
            // Evict the oldest episode, which is this slot; its entries are the oldest entries.
            let n = self.slot_entries[slot] as usize;
            self.e_head = (self.e_head + n) % self.entries.len().max(1);
            self.e_len -= n;
        } else {
            self.n_episodes += 1;
        }
        let (t1, od, gd, ad) = (self.steps + 1, self.od, self.gd, self.ad);
        self.obs[slot * t1 * od..(slot + 1) * t1 * od].copy_from_slice(&ep.obs);
        self.ag[slot * t1 * gd..(slot + 1) * t1 * gd].copy_from_slice(&ep.ag);
        self.goal[slot * gd..(slot + 1) * gd].copy_from_slice(&ep.goal);
        self.act[slot * self.steps * ad..(slot + 1) * self.steps * ad].copy_from_slice(&ep.actions);
        self.next = (self.next + 1) % self.slots;
        self.inserted_episodes += 1;
        let added = if self.cfg.mode == HerMode::Insert { self.relabel_into_entries(slot, threshold, rng) } else { 0 };
        self.slot_entries[slot] = added as u32;
        Ok(added)
    }

    fn push_entry(&mut self, e: Entry) {
        let cap = self.entries.len();
        self.entries[(self.e_head + self.e_len) % cap] = e;
        self.e_len += 1;
    }

    /// Algorithm 1, lines 9–19, for the episode in `slot`.
    fn relabel_into_entries<R: Rng>(&mut self, slot: usize, threshold: Option<f64>, rng: &mut R) -> usize {
        let thr_env = self.cfg.task.spec().distance_threshold;
        let paper = if self.cfg.rule == RankRule::Paper { threshold } else { None };
        let before = self.e_len;
        let (steps, k) = (self.steps, self.cfg.k);
        for t in 0..steps {
            let r = sparse_reward(self.ag_at(slot, t + 1), self.goal_of(slot), thr_env) as i8;
            self.push_entry(Entry { slot: slot as u32, t: t as u8, goal_t: ORIGINAL, reward: r, _pad: 0 });
            for _ in 0..k {
                let ft = rng.random_range(t + 1..=steps);
                let d = goal_distance(self.ag_at(slot, ft), self.goal_of(slot));
                let keep = keeps(d, paper);
                if self.cfg.rule == RankRule::Paper && paper.is_some() {
                    self.stats.record(d, keep);
                }
                if keep {
                    let r = sparse_reward(self.ag_at(slot, t + 1), self.ag_at(slot, ft), thr_env) as i8;
                    self.push_entry(Entry { slot: slot as u32, t: t as u8, goal_t: ft as u8, reward: r, _pad: 0 });
                }
            }
        }
        self.e_len - before
    }

    #[cfg(test)]
    /// The entries currently stored for the newest episode (insert mode), oldest first.
    pub(crate) fn newest_entries(&self) -> Vec<Entry> {
        if self.n_episodes == 0 || self.entries.is_empty() {
            return Vec::new();
        }
        let slot = (self.next + self.slots - 1) % self.slots;
        let n = self.slot_entries[slot] as usize;
        let cap = self.entries.len();
        (self.e_len - n..self.e_len).map(|i| self.entries[(self.e_head + i) % cap]).collect()
    }

    /// Samples up to `n` transitions uniformly from the whole buffer into `batch`.
    pub(crate) fn sample<R: Rng>(&mut self, n: usize, threshold: Option<f64>, rng: &mut R, batch: &mut Batch) {
        self.sample_from(self.n_episodes, n, threshold, rng, batch);
    }

    /// Samples up to `n` transitions from the newest `episodes` episodes only (used to feed the
    /// normalizer with what the sampler produces for new data, as baselines does).
    pub(crate) fn sample_recent<R: Rng>(
        &mut self,
        episodes: usize,
        n: usize,
        threshold: Option<f64>,
        rng: &mut R,
        batch: &mut Batch,
    ) {
        self.sample_from(episodes.min(self.n_episodes), n, threshold, rng, batch);
    }

    fn sample_from<R: Rng>(&mut self, newest: usize, n: usize, threshold: Option<f64>, rng: &mut R, batch: &mut Batch) {
        batch.reset(n, self.od, self.gd, self.ad);
        if newest == 0 {
            return;
        }
        let released = if self.cfg.rule == RankRule::ReleasedCode { threshold } else { None };
        let thr_env = self.cfg.task.spec().distance_threshold;
        let oldest_slot = (self.next + self.slots - newest) % self.slots;
        let mut gbuf = [0.0f32; 64];
        for _ in 0..n {
            let (slot, t, goal_t, reward) = match self.cfg.mode {
                HerMode::Insert => {
                    let recent: usize =
                        if newest == self.n_episodes { self.e_len } else { self.recent_entry_count(newest) };
                    if recent == 0 {
                        return;
                    }
                    let i = self.e_len - recent + rng.random_range(0..recent);
                    let e = self.entries[(self.e_head + i) % self.entries.len()];
                    (e.slot as usize, e.t as usize, e.goal_t, Some(f32::from(e.reward)))
                }
                HerMode::Sample => {
                    let (slot, t, goal_t) = self.draw_sample_row(oldest_slot, newest, threshold, rng);
                    (slot, t, goal_t, None)
                }
            };
            let g: &[f32] = if goal_t == ORIGINAL { self.goal_of(slot) } else { self.ag_at(slot, goal_t as usize) };
            gbuf[..self.gd].copy_from_slice(g);
            let g = &gbuf[..self.gd];
            if released.is_some() {
                let d = goal_distance(self.ag_at(slot, t + 1), g);
                let keep = keeps(d, released);
                self.stats.record(d, keep);
                if !keep {
                    continue;
                }
            }
            let r = reward.unwrap_or_else(|| sparse_reward(self.ag_at(slot, t + 1), g, thr_env) as f32);
            batch.o.extend_from_slice(self.obs_at(slot, t));
            batch.o2.extend_from_slice(self.obs_at(slot, t + 1));
            batch.g.extend_from_slice(g);
            batch.u.extend_from_slice(self.act_at(slot, t));
            batch.r.push(r);
            batch.n += 1;
        }
    }

    /// One row in sample mode: an episode among the `newest` from `oldest_slot` and a step, both
    /// uniform, and with probability k/(1+k) a future goal. Under the paper rule a refused goal
    /// makes the whole row be drawn again (each proposal counted), so rows are drawn uniformly
    /// from the transitions insert mode would store and the batch stays full. An original goal is
    /// always kept (probability ≥ 1/17 per draw with k ≤ 16), so the loop ends; after
    /// [`MAX_DRAWS`] draws the last one keeps its original goal.
    fn draw_sample_row<R: Rng>(
        &mut self,
        oldest_slot: usize,
        newest: usize,
        threshold: Option<f64>,
        rng: &mut R,
    ) -> (usize, usize, u8) {
        let paper = if self.cfg.rule == RankRule::Paper { threshold } else { None };
        let future_p = 1.0 - 1.0 / (1.0 + self.cfg.k as f64);
        let mut draws = 0;
        loop {
            let slot = (oldest_slot + rng.random_range(0..newest)) % self.slots;
            let t = rng.random_range(0..self.steps);
            if rng.random::<f64>() >= future_p {
                return (slot, t, ORIGINAL);
            }
            let ft = rng.random_range(t + 1..=self.steps);
            if paper.is_none() {
                return (slot, t, ft as u8);
            }
            let d = goal_distance(self.ag_at(slot, ft), self.goal_of(slot));
            let keep = keeps(d, paper);
            self.stats.record(d, keep);
            draws += 1;
            if keep {
                return (slot, t, ft as u8);
            }
            if draws >= MAX_DRAWS {
                return (slot, t, ORIGINAL);
            }
        }
    }

    fn recent_entry_count(&self, newest: usize) -> usize {
        (0..newest).map(|i| self.slot_entries[(self.next + self.slots - 1 - i) % self.slots] as usize).sum()
    }
}

/// The stored contents of a buffer, for checkpoints: the used slots' arrays and the live entries
/// in order (oldest first).
#[derive(Debug, Clone, PartialEq, Default)]
pub(crate) struct ReplayState {
    pub(crate) obs: Vec<f32>,
    pub(crate) ag: Vec<f32>,
    pub(crate) goal: Vec<f32>,
    pub(crate) act: Vec<f32>,
    /// Live entries as 8-byte records (slot u32 LE, t, goal_t, reward as u8, 0).
    pub(crate) entries: Vec<u8>,
    pub(crate) slot_entries: Vec<u32>,
    pub(crate) next: usize,
    pub(crate) n_episodes: usize,
    pub(crate) inserted_episodes: u64,
}

impl ReplayBuffer {
    /// Copies out what is stored.
    pub(crate) fn save_state(&self) -> ReplayState {
        let used = self.n_episodes; // slots 0..used when not yet wrapped, all slots once full
        let (t1, od, gd, ad) = (self.steps + 1, self.od, self.gd, self.ad);
        let mut entries = Vec::with_capacity(self.e_len * 8);
        for i in 0..self.e_len {
            let e = self.entries[(self.e_head + i) % self.entries.len()];
            entries.extend_from_slice(&e.slot.to_le_bytes());
            entries.extend_from_slice(&[e.t, e.goal_t, e.reward as u8, 0]);
        }
        ReplayState {
            obs: self.obs[..used * t1 * od].to_vec(),
            ag: self.ag[..used * t1 * gd].to_vec(),
            goal: self.goal[..used * gd].to_vec(),
            act: self.act[..used * self.steps * ad].to_vec(),
            entries,
            slot_entries: self.slot_entries[..used].to_vec(),
            next: self.next,
            n_episodes: self.n_episodes,
            inserted_episodes: self.inserted_episodes,
        }
    }

    /// Restores a state saved by [`ReplayBuffer::save_state`] of a buffer with the same config.
    pub(crate) fn restore_state(&mut self, st: &ReplayState) -> Result<(), StateError> {
        let used = st.n_episodes;
        let (t1, od, gd, ad) = (self.steps + 1, self.od, self.gd, self.ad);
        let checks = [
            (
                "episodes",
                used <= self.slots && st.next < self.slots && (used == self.slots || st.next == used % self.slots),
            ),
            ("obs", st.obs.len() == used * t1 * od),
            ("achieved goals", st.ag.len() == used * t1 * gd),
            ("goals", st.goal.len() == used * gd),
            ("actions", st.act.len() == used * self.steps * ad),
            ("slot entries", st.slot_entries.len() == used),
            ("entries", st.entries.len().is_multiple_of(8) && st.entries.len() / 8 <= self.entries.len()),
            ("entry count", st.slot_entries.iter().map(|&n| n as u64).sum::<u64>() == st.entries.len() as u64 / 8),
        ];
        if let Some((what, _)) = checks.iter().find(|(_, ok)| !ok) {
            return Err(StateError::Shape(what));
        }
        // Every entry is checked before anything is copied: a crafted state cannot leave the
        // buffer half restored, nor point outside it.
        let decode = |c: &[u8]| Entry {
            slot: u32::from_le_bytes([c[0], c[1], c[2], c[3]]),
            t: c[4],
            goal_t: c[5],
            reward: c[6] as i8,
            _pad: 0,
        };
        for (i, c) in st.entries.chunks_exact(8).enumerate() {
            let e = decode(c);
            let t = usize::from(e.t);
            let goal_ok = e.goal_t == ORIGINAL || (usize::from(e.goal_t) > t && usize::from(e.goal_t) <= self.steps);
            if e.slot as usize >= used.max(1) || t >= self.steps || !goal_ok || !(e.reward == 0 || e.reward == -1) {
                return Err(StateError::Entry { index: i, slot: e.slot, t: e.t, goal_t: e.goal_t, reward: e.reward });
            }
        }
        self.obs[..st.obs.len()].copy_from_slice(&st.obs);
        self.ag[..st.ag.len()].copy_from_slice(&st.ag);
        self.goal[..st.goal.len()].copy_from_slice(&st.goal);
        self.act[..st.act.len()].copy_from_slice(&st.act);
        self.slot_entries.fill(0);
        self.slot_entries[..used].copy_from_slice(&st.slot_entries);
        for (i, c) in st.entries.chunks_exact(8).enumerate() {
            self.entries[i] = decode(c);
        }
        self.e_head = 0;
        self.e_len = st.entries.len() / 8;
        self.next = st.next;
        self.n_episodes = used;
        self.inserted_episodes = st.inserted_episodes;
        Ok(())
    }
}

/// Why a saved replay state does not fit a buffer.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub(crate) enum StateError {
    #[error("replay state does not fit this buffer: {0}")]
    Shape(&'static str),
    #[error(
        "replay state entry {index} points outside the buffer (slot {slot}, t {t}, goal_t {goal_t}, reward {reward})"
    )]
    Entry { index: usize, slot: u32, t: u8, goal_t: u8, reward: i8 },
}

#[cfg(test)]
mod tests {
    use super::*;
    use erher_common::EpisodeMeta;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    /// A FetchReach-shaped episode of `steps` steps whose achieved goal moves along x by
    /// `xs[t]` and whose original goal is at x = `gx`; observations encode t in every entry.
    fn line_episode(xs: &[f32], gx: f32) -> Episode {
        let task = TaskId::FetchReach;
        let s = task.spec();
        let steps = xs.len() - 1;
        let mut ep = Episode::with_capacity(task, steps);
        ep.meta = EpisodeMeta::default();
        for (t, &x) in xs.iter().enumerate() {
            ep.obs.extend(std::iter::repeat_n(t as f32, s.obs_dim));
            ep.ag.extend_from_slice(&[x, 0.0, 0.0]);
        }
        ep.goal.extend_from_slice(&[gx, 0.0, 0.0]);
        for t in 0..steps {
            ep.actions.extend(std::iter::repeat_n(t as f32 / 100.0, s.act_dim));
            ep.success.push(0.0);
        }
        ep
    }

    fn cfg(mode: HerMode, rule: RankRule, k: usize) -> ReplayConfig {
        ReplayConfig { task: TaskId::FetchReach, capacity: 1000, mode, k, rule }
    }

    #[test]
    fn insert_mode_keeps_only_goals_near_the_original_goal() {
        // ag: t=0 → 0.0, 1 → 0.1, 2 → 0.5, 3 → 0.9; original goal at x = 1.0.
        // d(ag[t'], g) = 0.9, 0.5, 0.1 for t' = 1, 2, 3. With threshold 0.3 only t' = 3 passes.
        let ep = line_episode(&[0.0, 0.1, 0.5, 0.9], 1.0);
        let mut rb = ReplayBuffer::new(cfg(HerMode::Insert, RankRule::Paper, 4), 3).expect("buffer");
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        rb.insert(&ep, Some(0.3), &mut rng).expect("insert");
        let entries = rb.newest_entries();
        // Every step keeps its original transition.
        for t in 0..3u8 {
            assert_eq!(entries.iter().filter(|e| e.t == t && e.goal_t == ORIGINAL).count(), 1);
        }
        // Every kept relabelled goal is t' = 3, the only one within 0.3 of g.
        let relabelled: Vec<_> = entries.iter().filter(|e| e.goal_t != ORIGINAL).collect();
        assert!(relabelled.iter().all(|e| e.goal_t == 3));
        // At t = 2 the only future index is 3, so all k = 4 proposals are kept.
        assert_eq!(relabelled.iter().filter(|e| e.t == 2).count(), 4);
        let s = rb.rank_stats();
        assert_eq!(s.proposed, 12);
        assert_eq!(s.kept as usize, relabelled.len());
        assert_eq!(s.kept + s.rejected(), 12);
        // Rewards are recomputed against the new goal: ag[t+1] vs ag[3].
        for e in &relabelled {
            let expect = if e.t == 2 { 0 } else { -1 }; // ag[3] == ag[3]; ag[1], ag[2] are ≥ 0.4 away
            assert_eq!(e.reward, expect, "{e:?}");
        }
        assert!(entries.iter().filter(|e| e.goal_t == ORIGINAL).all(|e| e.reward == -1));
    }

    #[test]
    fn every_goal_rejected_leaves_only_originals() {
        // All achieved goals are ≥ 2 away from the goal at x = 5.
        let ep = line_episode(&[0.0, 1.0, 2.0, 3.0, 2.5], 5.0);
        let mut rb = ReplayBuffer::new(cfg(HerMode::Insert, RankRule::Paper, 4), 4).expect("buffer");
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        assert_eq!(rb.insert(&ep, Some(0.3), &mut rng).expect("insert"), 4);
        assert!(rb.newest_entries().iter().all(|e| e.goal_t == ORIGINAL));
        assert_eq!((rb.rank_stats().proposed, rb.rank_stats().kept), (16, 0));
    }

    #[test]
    fn every_goal_kept_with_a_loose_threshold_and_with_plain_her() {
        let ep = line_episode(&[0.0, 0.1, 0.2, 0.3, 0.4], 0.2);
        for (rule, thr) in [(RankRule::Paper, Some(1.0)), (RankRule::None, None)] {
            let mut rb = ReplayBuffer::new(cfg(HerMode::Insert, rule, 4), 4).expect("buffer");
            let mut rng = ChaCha8Rng::seed_from_u64(3);
            assert_eq!(rb.insert(&ep, thr, &mut rng).expect("insert"), 4 * 5);
            let e = rb.newest_entries();
            // Future goals only: t' in t+1..=T.
            assert!(e.iter().filter(|e| e.goal_t != ORIGINAL).all(|e| e.goal_t > e.t && e.goal_t <= 4));
        }
    }

    #[test]
    fn released_code_rule_drops_rows_far_from_their_training_goal() {
        // ag moves 0 → 1 in big steps; the original goal is far (x = 10). Original-goal rows have
        // ‖ag_{t+1} − g‖ ≥ 9 and are dropped; relabelled rows with t' = t+1 have distance 0.
        let ep = line_episode(&[0.0, 1.0, 2.0], 10.0);
        let mut rb = ReplayBuffer::new(cfg(HerMode::Sample, RankRule::ReleasedCode, 4), 2).expect("buffer");
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        rb.insert(&ep, Some(0.4), &mut rng).expect("insert");
        let mut b = Batch::default();
        rb.sample(1000, Some(0.4), &mut rng, &mut b);
        assert!(b.n < 1000, "rows must be dropped, batch shrinks");
        assert!(b.n > 200);
        for i in 0..b.n {
            let g = &b.g[i * 3..i * 3 + 3];
            assert!(g[0] <= 2.0, "original goal rows must all be dropped");
            assert_eq!(b.r[i], 0.0, "kept rows have ag_(t+1) == g");
        }
        assert_eq!(rb.rank_stats().proposed, 1000);
        assert_eq!(rb.rank_stats().kept as usize, b.n);
    }

    #[test]
    fn sample_mode_relabels_about_k_over_k_plus_one() {
        let ep = line_episode(&[0.0, 0.1, 0.2, 0.3, 0.4, 0.5], 9.0);
        let mut rb = ReplayBuffer::new(cfg(HerMode::Sample, RankRule::None, 4), 5).expect("buffer");
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        rb.insert(&ep, None, &mut rng).expect("insert");
        let mut b = Batch::default();
        rb.sample(10_000, None, &mut rng, &mut b);
        assert_eq!(b.n, 10_000);
        let relabelled = (0..b.n).filter(|&i| b.g[i * 3] != 9.0).count();
        let share = relabelled as f64 / 10_000.0;
        assert!((share - 0.8).abs() < 0.02, "{share}");
        // o2 is the step after o, and the goal comes from the future (≥ t+1).
        for i in 0..b.n {
            let t = b.o[i * 10];
            assert_eq!(b.o2[i * 10], t + 1.0);
            if b.g[i * 3] != 9.0 {
                assert!(b.g[i * 3] >= (t + 1.0) * 0.1 - 1e-6);
            }
        }
    }

    #[test]
    fn sample_mode_paper_rule_redraws_to_a_full_batch_with_insert_modes_mix() {
        // ag moves along x by 0.1 per step, the original goal sits at x = 0: with threshold 0.25
        // only the goals at x = 0.1 and 0.2 pass. Per step t the chance that a future goal passes
        // is 2/5, 1/4, 0, 0, 0, so insert mode stores 4·0.65 relabels per 5 originals and samples
        // a relabelled row with probability 2.6/7.6 = 0.342; sample mode must match it.
        let ep = line_episode(&[0.0, 0.1, 0.2, 0.3, 0.4, 0.5], 0.0);
        let thr = Some(0.25);
        let share_of = |b: &Batch| (0..b.n).filter(|&i| b.g[i * 3] != 0.0).count() as f64 / b.n as f64;
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        let mut sample = ReplayBuffer::new(cfg(HerMode::Sample, RankRule::Paper, 4), 5).expect("buffer");
        sample.insert(&ep, thr, &mut rng).expect("insert");
        let mut b = Batch::default();
        sample.sample(20_000, thr, &mut rng, &mut b);
        assert_eq!(b.n, 20_000, "a refused goal redraws its row: the batch stays full");
        for i in 0..b.n {
            assert!(b.g[i * 3] < 0.25, "row {i} trains on a refused goal {}", b.g[i * 3]);
        }
        let stats = sample.rank_stats();
        assert!(stats.kept < stats.proposed, "refusals were proposed and counted");
        let expected = 2.6 / 7.6;
        assert!((share_of(&b) - expected).abs() < 0.015, "sample mode share {}", share_of(&b));

        let mut insert = ReplayBuffer::new(cfg(HerMode::Insert, RankRule::Paper, 4), 5).expect("buffer");
        for _ in 0..200 {
            insert.insert(&ep, thr, &mut rng).expect("insert");
        }
        let mut bi = Batch::default();
        insert.sample(20_000, thr, &mut rng, &mut bi);
        assert!((share_of(&bi) - share_of(&b)).abs() < 0.02, "insert {} vs sample {}", share_of(&bi), share_of(&b));
    }

    #[test]
    fn fifo_eviction_keeps_entries_consistent() {
        let mut rb = ReplayBuffer::new(
            ReplayConfig { task: TaskId::FetchReach, capacity: 6, mode: HerMode::Insert, k: 4, rule: RankRule::None },
            3,
        )
        .expect("buffer");
        let mut rng = ChaCha8Rng::seed_from_u64(6);
        for i in 0..5 {
            let ep = line_episode(&[0.0, 0.1, 0.2, i as f32], 0.0);
            rb.insert(&ep, None, &mut rng).expect("insert");
            assert!(rb.episodes() <= 2);
            assert_eq!(rb.entries(), rb.episodes() * 3 * 5);
        }
        // Only the two newest episodes (i = 3, 4) remain: ag[3] ∈ {3, 4}.
        let mut b = Batch::default();
        rb.sample(500, None, &mut rng, &mut b);
        assert_eq!(b.n, 500);
        for i in 0..b.n {
            let g = b.g[i * 3];
            assert!(g == 0.0 || g == 0.1 || g == 0.2 || g == 3.0 || g == 4.0, "{g}");
        }
    }

    #[test]
    fn state_round_trips_and_sampling_continues_identically() {
        let mut rb = ReplayBuffer::new(cfg(HerMode::Insert, RankRule::Paper, 4), 3).expect("buffer");
        let mut rng = ChaCha8Rng::seed_from_u64(8);
        for i in 0..7 {
            rb.insert(&line_episode(&[0.0, 0.1, 0.2, i as f32 * 0.05], 0.1), Some(0.3), &mut rng).expect("insert");
        }
        let st = rb.save_state();
        let mut back = ReplayBuffer::new(cfg(HerMode::Insert, RankRule::Paper, 4), 3).expect("buffer");
        back.restore_state(&st).expect("restore");
        assert_eq!(back.save_state(), st);
        let (mut r1, mut r2) = (ChaCha8Rng::seed_from_u64(9), ChaCha8Rng::seed_from_u64(9));
        let (mut b1, mut b2) = (Batch::default(), Batch::default());
        rb.sample(64, Some(0.3), &mut r1, &mut b1);
        back.sample(64, Some(0.3), &mut r2, &mut b2);
        assert_eq!((b1.o, b1.g, b1.r), (b2.o, b2.g, b2.r));
        let mut bad = st.clone();
        bad.obs.pop();
        assert!(back.restore_state(&bad).is_err());
    }

    #[test]
    fn wrong_episodes_are_errors() {
        let mut rb = ReplayBuffer::new(cfg(HerMode::Insert, RankRule::None, 4), 3).expect("buffer");
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let ep = line_episode(&[0.0, 0.1], 0.0);
        assert!(matches!(rb.insert(&ep, None, &mut rng), Err(ReplayError::Steps { got: 1, expected: 3 })));
        let mut ep = line_episode(&[0.0, 0.1, 0.2, 0.3], 0.0);
        ep.goal.pop();
        assert!(matches!(rb.insert(&ep, None, &mut rng), Err(ReplayError::Shape(_))));
        assert!(ReplayBuffer::new(cfg(HerMode::Insert, RankRule::None, 4), 300).is_err());
    }

    #[test]
    fn memory_per_transition_is_as_documented() {
        let rb = ReplayBuffer::new(
            ReplayConfig {
                task: TaskId::FetchPush,
                capacity: 1_000_000,
                mode: HerMode::Insert,
                k: 4,
                rule: RankRule::Paper,
            },
            50,
        )
        .expect("buffer");
        // (25 + 3 + 4) f32 per step, plus one extra obs/ag and a goal per episode, plus 5 entries.
        let bpt = rb.bytes_per_transition();
        assert!(bpt > 128.0 + 40.0 && bpt < 175.0, "{bpt}");
    }
}
