//! Run configuration: TOML with unknown keys rejected, defaults from OpenAI baselines' HER.
//!
//! Load with [`Config::from_toml_file`] (or [`Config::from_toml_str`]), apply command-line
//! overrides, then call [`Config::validate`] once; the validated config is what every part of a
//! run uses and what is saved into the run folder (`config.toml`).

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::normalizer::NormClip;
use crate::policy::MlpShape;
use crate::task::TaskId;

/// A configuration problem, naming the file and key.
#[derive(Debug, thiserror::Error)]
pub enum ConfigError {
    #[error("{path}: cannot read: {source}")]
    Read { path: PathBuf, source: std::io::Error },
    #[error("{origin}: {message}")]
    Parse { origin: String, message: String },
    #[error("{key}: {message}")]
    Invalid { key: &'static str, message: String },
}

/// How hindsight goals are produced.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum HerMode {
    /// The paper's Algorithm 1: relabel (and rank) while inserting an episode.
    #[default]
    Insert,
    /// baselines / SB3: relabel lazily at sample time with probability k/(1+k).
    Sample,
}

/// Which Experience Ranking rule filters hindsight goals.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum RankRule {
    /// Keep g' only if ‖g' − g_original‖ < threshold (the paper).
    #[serde(alias = "Paper")]
    Paper,
    /// Drop sampled rows with ‖ag_{t+1} − g_train‖ ≥ threshold (the authors' released code).
    #[serde(alias = "ReleasedCode")]
    ReleasedCode,
    /// Plain HER.
    #[serde(alias = "None")]
    None,
}

impl std::fmt::Display for RankRule {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            RankRule::Paper => "paper",
            RankRule::ReleasedCode => "released-code",
            RankRule::None => "none",
        })
    }
}

impl std::fmt::Display for HerMode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            HerMode::Insert => "insert",
            HerMode::Sample => "sample",
        })
    }
}

/// How the ranking threshold changes over training (the paper's future work).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ScheduleKind {
    Constant,
    Linear,
    Exponential,
}

/// Numeric precision of the learner's DDPG update.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, Default)]
#[serde(rename_all = "kebab-case")]
pub enum Precision {
    /// bf16 where the CPU has AMX-BF16 or AVX512-BF16, else fp32 (from the CPU's flags alone).
    #[default]
    Auto,
    /// Everything in fp32.
    Fp32,
    /// Matmuls in bf16 with fp32 master weights, Adam state, targets and losses.
    Bf16,
}

impl std::fmt::Display for Precision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Precision::Auto => "auto",
            Precision::Fp32 => "fp32",
            Precision::Bf16 => "bf16",
        })
    }
}

impl std::str::FromStr for Precision {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "auto" => Ok(Precision::Auto),
            "fp32" => Ok(Precision::Fp32),
            "bf16" => Ok(Precision::Bf16),
            _ => Err(format!("`{s}`: expected auto, fp32 or bf16")),
        }
    }
}

/// A threshold schedule from `start` to `end` over `env_steps`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ThresholdSchedule {
    pub kind: ScheduleKind,
    pub start: f64,
    pub end: f64,
    pub env_steps: u64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct HerConfig {
    pub mode: HerMode,
    /// Number of future goals per transition (baselines' replay_k).
    pub k: usize,
    pub rule: RankRule,
    /// Ranking threshold as a distance in goal units (the paper's −0.3 is 0.3). `None` = plain HER.
    pub threshold: Option<f64>,
    /// Optional decaying threshold; overrides `threshold` when set.
    pub schedule: Option<ThresholdSchedule>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct DdpgConfig {
    pub hidden: usize,
    pub layers: usize,
    pub actor_lr: f64,
    pub critic_lr: f64,
    /// Discount; `None` means baselines' `1 − 1/T`.
    pub gamma: Option<f64>,
    pub polyak: f64,
    pub action_l2: f64,
    pub batch_size: usize,
    pub max_u: f64,
    pub clip_obs: f64,
    pub norm_eps: f64,
    pub norm_clip: f64,
    /// Precision of the update: `auto` (default), `fp32` or `bf16`.
    pub precision: Precision,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct TrainConfig {
    /// Replay capacity in environment transitions.
    pub buffer_size: usize,
    /// Gradient steps per cycle (baselines' n_batches).
    pub updates_per_cycle: usize,
    /// Training episodes per cycle and worker (baselines' rollout_batch_size).
    pub episodes_per_cycle: usize,
    /// How many baselines MPI workers this one learner stands in for, N (1..=64): each worker's
    /// minibatch (`ddpg.batch_size`), rollouts per cycle (`train.episodes_per_cycle`) and
    /// per-version episodes (`actors.max_episodes_per_version`) are pooled, so one update is on
    /// `batch_size·N` transitions and a cycle is `updates_per_cycle` updates per
    /// `episodes_per_cycle·N` episodes — baselines' N workers averaging their gradients every
    /// update, with the same samples per env step. Unlike baselines, the replay buffer and the
    /// normalizer are one pool (baselines: N buffers of `buffer_size`, an allreduced normalizer).
    pub workers_equivalent: usize,
    /// Cycles per epoch (baselines' n_cycles: 50, 10 for FetchReach).
    pub cycles_per_epoch: usize,
    /// Deterministic evaluation episodes at the end of every epoch, with the weights of that
    /// moment (baselines' n_test_rollouts), 1..=64.
    pub eval_episodes: usize,
    /// Threads of the learner's update: fp32 lanes sharing a batch's chunks, bf16 libtorch threads.
    pub threads: usize,
    /// Probability of a uniformly random action.
    pub random_eps: f64,
    /// Gaussian action noise std as a fraction of max_u.
    pub noise_eps: f64,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields, default)]
pub struct BudgetConfig {
    pub env_steps: Option<u64>,
    pub episodes: Option<u64>,
    pub wall_secs: Option<f64>,
    /// Stop once the task is solved: `epochs` complete evaluations in a row at or above
    /// `success` (the other budgets stay caps). `None`: train to the budget.
    pub solved: Option<SolvedConfig>,
}

/// When a run counts as solved (see [`BudgetConfig::solved`]).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolvedConfig {
    /// Evaluation success rate, in (0, 1].
    pub success: f64,
    /// Consecutive epochs at or above it, 1..=1000.
    pub epochs: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct ActorsConfig {
    /// The learner broadcasts weights every this many updates.
    pub weights_every_updates: u64,
    /// An actor gives up a blocked send after this long and keeps the episode for later.
    pub send_timeout_ms: u64,
    /// An actor produces at most this many training episodes with one weights version, then
    /// waits for newer weights (bounds policy lag, as Sample Factory's max_policy_lag); 0 = no limit.
    pub max_episodes_per_version: u32,
    /// Training episodes an actor may make beyond its per-version share while the learner trains
    /// on the last ones (each granting weights message adds one share; at most share + lead are held),
    /// so the learner finds the next episode waiting instead of idling while it is rolled out;
    /// 0 = lockstep. The update ratio is the learner's and does not change with it.
    pub lead_episodes: u32,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct CheckpointConfig {
    pub every_minutes: f64,
    pub keep: usize,
    pub include_replay: bool,
}

/// The whole configuration of a run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields, default)]
pub struct Config {
    pub task: TaskId,
    pub seed: u64,
    pub her: HerConfig,
    pub ddpg: DdpgConfig,
    pub train: TrainConfig,
    pub budget: BudgetConfig,
    pub actors: ActorsConfig,
    pub checkpoint: CheckpointConfig,
}

impl Default for HerConfig {
    fn default() -> Self {
        HerConfig { mode: HerMode::Insert, k: 4, rule: RankRule::Paper, threshold: None, schedule: None }
    }
}

impl Default for DdpgConfig {
    fn default() -> Self {
        DdpgConfig {
            hidden: 256,
            layers: 3,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            gamma: None,
            polyak: 0.95,
            action_l2: 1.0,
            batch_size: 256,
            max_u: 1.0,
            clip_obs: 200.0,
            norm_eps: 0.01,
            norm_clip: 5.0,
            precision: Precision::Auto,
        }
    }
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            buffer_size: 1_000_000,
            updates_per_cycle: 40,
            episodes_per_cycle: 2,
            workers_equivalent: 1,
            cycles_per_epoch: 50,
            eval_episodes: 10,
            threads: 1,
            random_eps: 0.3,
            noise_eps: 0.2,
        }
    }
}

impl Default for ActorsConfig {
    fn default() -> Self {
        ActorsConfig { weights_every_updates: 40, send_timeout_ms: 2000, max_episodes_per_version: 2, lead_episodes: 1 }
    }
}

impl Default for CheckpointConfig {
    fn default() -> Self {
        CheckpointConfig { every_minutes: 10.0, keep: 2, include_replay: false }
    }
}

impl Default for Config {
    fn default() -> Self {
        Config {
            task: TaskId::FetchReach,
            seed: 0,
            her: HerConfig::default(),
            ddpg: DdpgConfig::default(),
            train: TrainConfig::default(),
            budget: BudgetConfig::default(),
            actors: ActorsConfig::default(),
            checkpoint: CheckpointConfig::default(),
        }
    }
}

/// Largest replay buffer a config may ask for (transitions); the learner also checks it against
/// the memory the machine has ([`Config::replay_bytes`]).
pub const MAX_BUFFER: usize = 1_000_000_000;
/// Longest wall-time budget (seconds): ten years.
pub const MAX_WALL_SECS: f64 = 3.2e8;

fn invalid(key: &'static str, message: impl Into<String>) -> ConfigError {
    ConfigError::Invalid { key, message: message.into() }
}

/// Checks a ranking threshold given on the command line or in a file.
pub fn check_threshold(key: &'static str, t: f64) -> Result<(), ConfigError> {
    if t < 0.0 {
        return Err(invalid(
            key,
            format!("{t} is negative; give the threshold as a distance in goal units: the paper's {t} is {}", -t),
        ));
    }
    if !t.is_finite() || t == 0.0 {
        return Err(invalid(key, format!("{t} is not a positive finite distance")));
    }
    Ok(())
}

impl Config {
    pub fn from_toml_str(text: &str, origin: &str) -> Result<Self, ConfigError> {
        toml::from_str(text).map_err(|e| ConfigError::Parse {
            origin: origin.to_string(),
            message: e.to_string().trim().replace('\n', " "),
        })
    }

    pub fn from_toml_file(path: &Path) -> Result<Self, ConfigError> {
        let text =
            crate::input::read_to_string(path).map_err(|source| ConfigError::Read { path: path.into(), source })?;
        Self::from_toml_str(&text, &path.display().to_string())
    }

    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_else(|e| format!("# config could not be serialized: {e}\n"))
    }

    /// The minibatch of one update: `ddpg.batch_size × train.workers_equivalent`.
    pub fn batch_size(&self) -> usize {
        self.ddpg.batch_size * self.train.workers_equivalent
    }

    /// The actor MLP, (observation, goal) → `ddpg.layers` × `ddpg.hidden` → action: the one
    /// derivation actors, the learner and the weights transport size it by.
    pub fn actor_shape(&self) -> MlpShape {
        let s = self.task.spec();
        MlpShape::new(s.obs_dim + s.goal_dim, self.ddpg.hidden, self.ddpg.layers, s.act_dim)
    }

    /// The critic MLP, (observation, goal, action) → `ddpg.layers` × `ddpg.hidden` → Q.
    pub fn critic_shape(&self) -> MlpShape {
        let s = self.task.spec();
        MlpShape::new(s.obs_dim + s.goal_dim + s.act_dim, self.ddpg.hidden, self.ddpg.layers, 1)
    }

    /// The normalizer's clip ranges (`ddpg.clip_obs`, `ddpg.norm_clip`), as the policy applies them.
    pub fn norm_clip(&self) -> NormClip {
        NormClip { clip_obs: self.ddpg.clip_obs as f32, clip: self.ddpg.norm_clip as f32 }
    }

    /// Training episodes per cycle: `train.episodes_per_cycle × train.workers_equivalent`.
    pub fn episodes_per_cycle(&self) -> usize {
        self.train.episodes_per_cycle * self.train.workers_equivalent
    }

    /// Training episodes an actor makes per weights version at most (0: no limit):
    /// `actors.max_episodes_per_version × train.workers_equivalent`.
    pub fn max_episodes_per_version(&self) -> u32 {
        self.actors.max_episodes_per_version.saturating_mul(self.train.workers_equivalent as u32)
    }

    /// Bytes the replay buffer preallocates: per transition the observation, achieved goal and
    /// action, per episode one more observation and goal, and in insert mode `1 + k` 8-byte
    /// entries per transition (see the learner's `replay` module).
    pub fn replay_bytes(&self) -> u128 {
        let s = self.task.spec();
        let t = s.max_episode_steps as u128;
        let slots = (self.train.buffer_size as u128 / t).max(2);
        let floats = slots * ((t + 1) * (s.obs_dim + s.goal_dim) as u128 + s.goal_dim as u128 + t * s.act_dim as u128);
        let entries = if self.her.mode == HerMode::Insert { slots * t * (1 + self.her.k as u128) * 8 } else { 0 };
        4 * floats + entries + 4 * slots
    }

    /// Checks the replay buffer against `available` bytes of memory (90 % of them at most), so a
    /// buffer too large is a one-line error before anything is allocated.
    pub fn check_replay_memory(&self, available: u64) -> Result<(), ConfigError> {
        let need = self.replay_bytes();
        if need > available as u128 / 10 * 9 {
            return Err(invalid(
                "train.buffer_size",
                format!(
                    "{} transitions need {:.1} GB of replay memory; this machine has {:.1} GB available",
                    self.train.buffer_size,
                    need as f64 / 1e9,
                    available as f64 / 1e9
                ),
            ));
        }
        Ok(())
    }

    /// The discount actually used: the configured one or `1 − 1/T`.
    pub fn gamma(&self) -> f64 {
        self.ddpg.gamma.unwrap_or(1.0 - 1.0 / self.task.spec().max_episode_steps as f64)
    }

    /// The effective ranking rule: `None` when no threshold is configured.
    pub fn effective_rule(&self) -> RankRule {
        if self.her.threshold.is_none() && self.her.schedule.is_none() { RankRule::None } else { self.her.rule }
    }

    /// The ranking threshold after `env_steps` environment steps (`None` for plain HER).
    pub fn threshold_at(&self, env_steps: u64) -> Option<f64> {
        if self.effective_rule() == RankRule::None {
            return None;
        }
        match &self.her.schedule {
            None => self.her.threshold,
            Some(s) => Some(s.value_at(env_steps)),
        }
    }

    /// Checks every value, naming the first offending key.
    pub fn validate(&self) -> Result<(), ConfigError> {
        let d = &self.ddpg;
        let t = &self.train;
        if self.her.k == 0 || self.her.k > 16 {
            return Err(invalid("her.k", format!("{} is out of range 1..=16", self.her.k)));
        }
        if let Some(th) = self.her.threshold {
            check_threshold("her.threshold", th)?;
        }
        if let Some(s) = &self.her.schedule {
            check_threshold("her.schedule.start", s.start)?;
            check_threshold("her.schedule.end", s.end)?;
            if s.env_steps == 0 {
                return Err(invalid("her.schedule.env_steps", "must be at least 1"));
            }
        }
        if self.her.rule == RankRule::None && (self.her.threshold.is_some() || self.her.schedule.is_some()) {
            return Err(invalid(
                "her.rule",
                "is `none` but a threshold or schedule is set; pick `paper` or `released-code`",
            ));
        }
        for (key, v) in [("ddpg.hidden", d.hidden), ("ddpg.layers", d.layers), ("ddpg.batch_size", d.batch_size)] {
            if v == 0 {
                return Err(invalid(key, "must be at least 1"));
            }
        }
        if d.hidden > crate::export::MAX_HIDDEN {
            return Err(invalid("ddpg.hidden", format!("{} is above {}", d.hidden, crate::export::MAX_HIDDEN)));
        }
        if d.layers > crate::export::MAX_LAYERS {
            return Err(invalid("ddpg.layers", format!("{} is above {}", d.layers, crate::export::MAX_LAYERS)));
        }
        for (key, v, max) in [("ddpg.actor_lr", d.actor_lr, 10.0), ("ddpg.critic_lr", d.critic_lr, 10.0)] {
            if !(v > 0.0 && v <= max) {
                return Err(invalid(key, format!("{v} must be a number in (0, {max}]")));
            }
        }
        // Exported and sent as f32: a value that rounds to 0 there would make every export fail.
        if !(d.max_u >= 1e-6 && d.max_u <= 1e6) {
            return Err(invalid("ddpg.max_u", format!("{} must be a number in [1e-6, 1e6]", d.max_u)));
        }
        if let Some(g) = d.gamma
            && !(g > 0.0 && g < 1.0)
        {
            return Err(invalid("ddpg.gamma", format!("{g} must be in (0, 1)")));
        }
        if !(0.0..1.0).contains(&d.polyak) {
            return Err(invalid("ddpg.polyak", format!("{} must be in [0, 1)", d.polyak)));
        }
        if !(d.action_l2 >= 0.0 && d.action_l2 <= 1e6) {
            return Err(invalid("ddpg.action_l2", format!("{} must be a number in [0, 1e6]", d.action_l2)));
        }
        for (key, v) in [("ddpg.clip_obs", d.clip_obs), ("ddpg.norm_eps", d.norm_eps), ("ddpg.norm_clip", d.norm_clip)]
        {
            if !(1e-6..=1e9).contains(&v) {
                return Err(invalid(key, format!("{v} must be a number in [1e-6, 1e9]")));
            }
        }
        let steps = self.task.spec().max_episode_steps;
        if t.buffer_size < steps * 2 {
            return Err(invalid(
                "train.buffer_size",
                format!("{} holds fewer than 2 episodes of {steps} steps", t.buffer_size),
            ));
        }
        if t.buffer_size > MAX_BUFFER {
            return Err(invalid("train.buffer_size", format!("{} is above {MAX_BUFFER} transitions", t.buffer_size)));
        }
        for (key, v, max) in [
            ("train.updates_per_cycle", t.updates_per_cycle, 100_000),
            ("train.episodes_per_cycle", t.episodes_per_cycle, 100_000),
            ("train.cycles_per_epoch", t.cycles_per_epoch, 1_000_000),
        ] {
            if v > max {
                return Err(invalid(key, format!("{v} is above {max}")));
            }
        }
        if t.updates_per_cycle == 0 {
            return Err(invalid("train.updates_per_cycle", "must be at least 1"));
        }
        if t.eval_episodes == 0 || t.eval_episodes > crate::wire::MAX_EVAL_EPISODES as usize {
            return Err(invalid(
                "train.eval_episodes",
                format!("{} is out of range 1..={}", t.eval_episodes, crate::wire::MAX_EVAL_EPISODES),
            ));
        }
        for (key, v) in [
            ("train.episodes_per_cycle", t.episodes_per_cycle),
            ("train.cycles_per_epoch", t.cycles_per_epoch),
            ("train.threads", t.threads),
        ] {
            if v == 0 {
                return Err(invalid(key, "must be at least 1"));
            }
        }
        if t.workers_equivalent == 0 || t.workers_equivalent > 64 {
            return Err(invalid(
                "train.workers_equivalent",
                format!("{} is out of range 1..=64", t.workers_equivalent),
            ));
        }
        if self.batch_size() > 1 << 20 {
            return Err(invalid(
                "ddpg.batch_size",
                format!("{} × {} workers is above 1,048,576 rows per update", d.batch_size, t.workers_equivalent),
            ));
        }
        if t.threads > 64 {
            return Err(invalid("train.threads", "at most 64"));
        }
        for (key, v) in [("train.random_eps", t.random_eps), ("train.noise_eps", t.noise_eps)] {
            if !(0.0..=1.0).contains(&v) {
                return Err(invalid(key, format!("{v} must be in [0, 1]")));
            }
        }
        if self.budget.env_steps == Some(0) {
            return Err(invalid("budget.env_steps", "must be at least 1 (leave it out for no env-steps budget)"));
        }
        if self.budget.episodes == Some(0) {
            return Err(invalid("budget.episodes", "must be at least 1 (leave it out for no episodes budget)"));
        }
        if let Some(sv) = self.budget.solved {
            if !(sv.success > 0.0 && sv.success <= 1.0) {
                return Err(invalid(
                    "budget.solved.success",
                    format!("{} must be a success rate in (0, 1]", sv.success),
                ));
            }
            if !(1..=1000).contains(&sv.epochs) {
                return Err(invalid("budget.solved.epochs", format!("{} is out of range 1..=1000", sv.epochs)));
            }
        }
        if let Some(w) = self.budget.wall_secs
            && !(w > 0.0 && w <= MAX_WALL_SECS)
        {
            return Err(invalid(
                "budget.wall_secs",
                format!("{w} must be a number of seconds in (0, {MAX_WALL_SECS}]"),
            ));
        }
        if !(1..=1_000_000_000).contains(&self.actors.weights_every_updates) {
            return Err(invalid(
                "actors.weights_every_updates",
                format!("{} is out of range 1..=1e9", self.actors.weights_every_updates),
            ));
        }
        if self.actors.lead_episodes > 1_000_000 {
            return Err(invalid(
                "actors.lead_episodes",
                format!("{} is out of range 0..=1000000", self.actors.lead_episodes),
            ));
        }
        if !(1..=3_600_000).contains(&self.actors.send_timeout_ms) {
            return Err(invalid(
                "actors.send_timeout_ms",
                format!("{} is out of range 1..=3600000 (an hour)", self.actors.send_timeout_ms),
            ));
        }
        let every = self.checkpoint.every_minutes;
        if !(0.001..=525_600.0).contains(&every) {
            return Err(invalid(
                "checkpoint.every_minutes",
                format!("{every} must be a number of minutes from 0.001 (60 ms) to 525600 (a year)"),
            ));
        }
        if !(1..=1000).contains(&self.checkpoint.keep) {
            return Err(invalid("checkpoint.keep", format!("{} is out of range 1..=1000", self.checkpoint.keep)));
        }
        Ok(())
    }
}

impl ThresholdSchedule {
    /// The threshold after `step` environment steps.
    pub fn value_at(&self, step: u64) -> f64 {
        let f = (step as f64 / self.env_steps as f64).min(1.0);
        match self.kind {
            ScheduleKind::Constant => self.start,
            ScheduleKind::Linear => self.start + (self.end - self.start) * f,
            ScheduleKind::Exponential => self.start * (self.end / self.start).powf(f),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn defaults_are_baselines_and_valid() {
        let c = Config::default();
        c.validate().expect("defaults valid");
        assert!((c.gamma() - 0.98).abs() < 1e-12);
        assert_eq!(c.effective_rule(), RankRule::None);
        assert_eq!(c.train.updates_per_cycle, 40);
    }

    #[test]
    fn the_networks_and_the_clip_are_derived_from_task_and_ddpg() {
        let c = Config::from_toml_str(
            "task = \"fetch-push\"\n[ddpg]\nhidden = 64\nlayers = 2\nclip_obs = 50.0\nnorm_clip = 3.0\n",
            "x.toml",
        )
        .expect("config");
        // FetchPush: 25 observation + 3 goal inputs, 4 actions.
        assert_eq!(c.actor_shape().0, [28, 64, 64, 4]);
        assert_eq!(c.critic_shape().0, [32, 64, 64, 1]);
        assert_eq!(c.norm_clip(), NormClip { clip_obs: 50.0, clip: 3.0 });
    }

    /// Every config the repository ships parses, validates and names its own file's task;
    /// `configs/paper/` holds exactly Table I's settings (the paper rule at the paper's best
    /// threshold, fp32), whatever the task defaults in `configs/` become.
    #[test]
    fn the_shipped_configs_are_valid_and_the_paper_ones_are_table_i() {
        let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs");
        let mut seen = 0;
        for sub in ["", "paper", "fast"] {
            let Ok(entries) = std::fs::read_dir(root.join(sub)) else { continue };
            for entry in entries {
                let path = entry.expect("dir entry").path();
                if path.extension().is_none_or(|e| e != "toml") {
                    continue;
                }
                let c = Config::from_toml_file(&path).unwrap_or_else(|e| panic!("{e}"));
                c.validate().unwrap_or_else(|e| panic!("{}: {e}", path.display()));
                let stem = path.file_stem().and_then(|s| s.to_str()).expect("utf-8 name");
                assert_eq!(c.task.name(), stem, "{}: the file is named after its task", path.display());
                if sub == "paper" {
                    let best = match c.task {
                        TaskId::FetchReach | TaskId::FetchPickAndPlace => 0.3,
                        TaskId::FetchPush => 0.2,
                        TaskId::HandReach => 0.05,
                        TaskId::FetchSlide => panic!("{}: Table I has no FetchSlide", path.display()),
                    };
                    assert_eq!((c.her.rule, c.her.threshold), (RankRule::Paper, Some(best)), "{}", path.display());
                    assert!(c.her.schedule.is_none() && c.her.k == 4, "{}", path.display());
                    assert_eq!(c.ddpg.precision, Precision::Fp32, "{}", path.display());
                }
                seen += 1;
            }
        }
        assert!(seen >= 9, "found {seen} configs under {}", root.display());
    }

    #[test]
    fn unknown_keys_are_rejected_with_their_name() {
        let e = Config::from_toml_str("[ddpg]\nhiddn = 3\n", "x.toml").expect_err("unknown key");
        let msg = e.to_string();
        assert!(msg.contains("x.toml") && msg.contains("hiddn"), "{msg}");
        let e = Config::from_toml_str("task = \"fetch-pusj\"\n", "y.toml").expect_err("bad task");
        assert!(e.to_string().contains("y.toml"));
    }

    #[test]
    fn negative_threshold_explains_the_sign_convention() {
        let mut c = Config::default();
        c.her.threshold = Some(-0.3);
        let msg = c.validate().expect_err("negative").to_string();
        assert!(msg.contains("her.threshold") && msg.contains("0.3"), "{msg}");
        c.her.threshold = Some(0.3);
        c.validate().expect("positive ok");
        assert_eq!(c.threshold_at(0), Some(0.3));
    }

    #[test]
    fn out_of_range_values_name_the_key() {
        let mut c = Config::default();
        c.ddpg.polyak = 1.5;
        assert!(c.validate().expect_err("polyak").to_string().starts_with("ddpg.polyak"));
        let mut c = Config::default();
        c.train.buffer_size = 10;
        assert!(c.validate().expect_err("buffer").to_string().starts_with("train.buffer_size"));
    }

    #[test]
    fn schedules_decay_from_start_to_end() {
        let lin = ThresholdSchedule { kind: ScheduleKind::Linear, start: 0.4, end: 0.1, env_steps: 100 };
        assert!((lin.value_at(50) - 0.25).abs() < 1e-12);
        assert!((lin.value_at(1000) - 0.1).abs() < 1e-12);
        let exp = ThresholdSchedule { kind: ScheduleKind::Exponential, start: 0.4, end: 0.1, env_steps: 100 };
        assert!((exp.value_at(50) - 0.2).abs() < 1e-12);
        assert_eq!(ThresholdSchedule { kind: ScheduleKind::Constant, ..exp }.value_at(70), 0.4);
    }

    #[test]
    fn values_that_would_panic_or_abort_are_refused_naming_the_key() {
        let key_of = |f: &dyn Fn(&mut Config)| {
            let mut c = Config::default();
            f(&mut c);
            match c.validate() {
                Err(ConfigError::Invalid { key, .. }) => key,
                other => panic!("{other:?}"),
            }
        };
        assert_eq!(key_of(&|c| c.checkpoint.every_minutes = 1e300), "checkpoint.every_minutes");
        assert_eq!(key_of(&|c| c.checkpoint.every_minutes = 1e-12), "checkpoint.every_minutes");
        assert_eq!(key_of(&|c| c.checkpoint.every_minutes = f64::NAN), "checkpoint.every_minutes");
        assert_eq!(key_of(&|c| c.train.buffer_size = 100_000_000_000), "train.buffer_size");
        assert_eq!(key_of(&|c| c.ddpg.layers = 9), "ddpg.layers");
        assert_eq!(key_of(&|c| c.budget.wall_secs = Some(f64::INFINITY)), "budget.wall_secs");
        assert_eq!(key_of(&|c| c.actors.send_timeout_ms = u64::MAX), "actors.send_timeout_ms");
        assert_eq!(key_of(&|c| c.actors.lead_episodes = 1_000_001), "actors.lead_episodes");
        assert_eq!(key_of(&|c| c.train.workers_equivalent = 0), "train.workers_equivalent");
        // Memory: the default buffer fits in 1 GB; a hundred times it does not, and says the sizes.
        let c = Config { task: TaskId::FetchPush, ..Config::default() };
        c.check_replay_memory(1 << 30).expect("fits");
        let big = Config { train: TrainConfig { buffer_size: 100_000_000, ..c.train.clone() }, ..c };
        let msg = big.check_replay_memory(1 << 30).expect_err("too big").to_string();
        assert!(
            msg.starts_with("train.buffer_size: 100000000 transitions need 17.") && msg.contains("has 1.1 GB"),
            "{msg}"
        );
    }

    mod fuzz {
        use super::*;
        use proptest::prelude::*;

        fn wide_f64() -> impl Strategy<Value = f64> {
            prop_oneof![
                -1e3f64..1e3,
                0.0f64..2.0,
                Just(0.0),
                Just(-0.0),
                Just(1e-300),
                Just(1e300),
                Just(f64::MAX),
                Just(f64::MIN_POSITIVE),
                any::<f64>().prop_filter("finite for TOML", |v| v.is_finite()),
            ]
        }

        fn wide_usize() -> impl Strategy<Value = usize> {
            prop_oneof![0usize..100, 0usize..100_000, Just(usize::MAX >> 1), any::<u32>().prop_map(|v| v as usize)]
        }

        /// Every key a validation error may name.
        const KEYS: &[&str] = &[
            "her.k",
            "her.threshold",
            "her.schedule.start",
            "her.schedule.end",
            "her.schedule.env_steps",
            "her.rule",
            "ddpg.hidden",
            "ddpg.layers",
            "ddpg.batch_size",
            "ddpg.actor_lr",
            "ddpg.critic_lr",
            "ddpg.max_u",
            "ddpg.gamma",
            "ddpg.polyak",
            "ddpg.action_l2",
            "ddpg.clip_obs",
            "ddpg.norm_eps",
            "ddpg.norm_clip",
            "train.buffer_size",
            "train.eval_episodes",
            "train.episodes_per_cycle",
            "train.cycles_per_epoch",
            "train.threads",
            "train.workers_equivalent",
            "train.updates_per_cycle",
            "train.random_eps",
            "train.noise_eps",
            "budget.wall_secs",
            "budget.env_steps",
            "budget.episodes",
            "budget.solved.success",
            "budget.solved.epochs",
            "actors.weights_every_updates",
            "actors.send_timeout_ms",
            "actors.lead_episodes",
            "checkpoint.every_minutes",
            "checkpoint.keep",
        ];

        proptest! {
            #![proptest_config(ProptestConfig { cases: 1500, ..ProptestConfig::default() })]

            /// Any config of valid types, however extreme its numbers, validates or names its key;
            /// nothing panics, and sizes derived from a valid one are finite.
            #[test]
            fn any_config_validates_or_names_its_key(
                f in proptest::collection::vec(wide_f64(), 14),
                u in proptest::collection::vec(wide_usize(), 12),
                seed in any::<u64>(),
                budget in (any::<Option<u64>>(), any::<Option<u64>>()),
                (send, weights_every, per_version, lead) in (any::<u64>(), any::<u64>(), any::<u32>(), any::<u32>()),
            ) {
                let mut c = Config { task: TaskId::ALL[seed as usize % 5], seed, ..Config::default() };
                c.her.k = u[0];
                c.her.threshold = (f[0] > 0.5).then_some(f[1]);
                c.ddpg.hidden = u[1];
                c.ddpg.layers = u[2];
                (c.ddpg.actor_lr, c.ddpg.critic_lr, c.ddpg.gamma) = (f[2], f[3], (f[4] > 0.0).then_some(f[5]));
                (c.ddpg.polyak, c.ddpg.action_l2, c.ddpg.max_u) = (f[6], f[7], f[8]);
                (c.ddpg.clip_obs, c.ddpg.norm_eps, c.ddpg.norm_clip) = (f[9], f[10], f[11]);
                c.ddpg.batch_size = u[3];
                c.train.buffer_size = u[4];
                c.train.updates_per_cycle = u[5];
                c.train.episodes_per_cycle = u[6];
                c.train.cycles_per_epoch = u[7];
                c.train.eval_episodes = u[8];
                c.train.threads = u[9];
                c.train.workers_equivalent = u[10];
                c.checkpoint.keep = u[11];
                (c.train.random_eps, c.train.noise_eps) = (f[12], f[13]);
                c.checkpoint.every_minutes = f[seed as usize % 14];
                (c.budget.env_steps, c.budget.episodes) = budget;
                c.budget.wall_secs = (seed % 3 == 0).then_some(f[(seed as usize / 3) % 14]);
                (c.actors.send_timeout_ms, c.actors.weights_every_updates, c.actors.max_episodes_per_version) =
                    (send, weights_every, per_version);
                c.actors.lead_episodes = lead;
                // Through TOML, as a file would arrive.
                let text = c.to_toml();
                let parsed = Config::from_toml_str(&text, "fuzz.toml");
                prop_assume!(parsed.is_ok());
                let parsed = parsed.map_err(|e| TestCaseError::fail(e.to_string()))?;
                match parsed.validate() {
                    Ok(()) => {
                        let _ = parsed.replay_bytes();
                        prop_assert!(parsed.batch_size() >= 1 && parsed.episodes_per_cycle() >= 1);
                        prop_assert!(std::time::Duration::try_from_secs_f64(parsed.checkpoint.every_minutes * 60.0).is_ok());
                        let _ = parsed.check_replay_memory(u64::MAX);
                        // What a valid config implies downstream holds: the f32 values of the
                        // export and the wire are positive and finite.
                        for v in [parsed.ddpg.max_u, parsed.ddpg.clip_obs, parsed.ddpg.norm_clip, parsed.ddpg.norm_eps] {
                            prop_assert!((v as f32) > 0.0 && (v as f32).is_finite(), "{v}");
                        }
                    }
                    Err(ConfigError::Invalid { key, message }) => {
                        prop_assert!(KEYS.contains(&key), "unknown key {key}: {message}");
                    }
                    Err(e) => prop_assert!(false, "{e}"),
                }
            }
        }
    }

    #[test]
    fn round_trips_through_toml() {
        let mut c = Config::default();
        c.her.threshold = Some(0.2);
        c.task = TaskId::FetchPush;
        let back = Config::from_toml_str(&c.to_toml(), "saved").expect("parse back");
        assert_eq!(back, c);
    }
}
