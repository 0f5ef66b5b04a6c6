//! One finished episode, as an actor produces it and the learner stores it.
//!
//! Layout (all row-major f32): `obs` is `(T+1) × obs_dim`, `ag` is `(T+1) × goal_dim`, `actions` is
//! `T × act_dim`, `goal` is the desired goal (constant over an episode), `success` is the env's
//! `is_success` after each step (length T). Index 0 of `obs`/`ag` is the state after reset.

use crate::task::TaskId;

/// Whether an episode is for training or a deterministic evaluation (never trained on).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum EpisodeKind {
    Train,
    /// Episode `index` of the evaluation of `epoch`'s final weights (see [`crate::eval`]).
    Eval(EvalTag),
}

impl EpisodeKind {
    pub fn is_eval(self) -> bool {
        matches!(self, EpisodeKind::Eval(_))
    }
}

/// Which evaluation an evaluation episode belongs to.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
pub struct EvalTag {
    /// The epoch whose final weights are evaluated.
    pub epoch: u64,
    /// The episode's index within the evaluation (it fixes the reset seed).
    pub index: u32,
}

/// Where an episode came from.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct EpisodeMeta {
    pub actor_id: u32,
    /// Random per actor process start: tells restarts apart.
    pub incarnation: u64,
    /// Per-incarnation episode sequence number, from 0, no gaps.
    pub seq: u64,
    /// Version of the weights that produced the episode.
    pub policy_version: u64,
    /// Incarnation of the learner whose weights produced the episode (0: none known).
    pub learner: u64,
    pub kind: EpisodeKind,
}

impl Default for EpisodeMeta {
    fn default() -> Self {
        EpisodeMeta { actor_id: 0, incarnation: 0, seq: 0, policy_version: 0, learner: 0, kind: EpisodeKind::Train }
    }
}

/// A whole episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Episode {
    pub task: TaskId,
    pub meta: EpisodeMeta,
    pub obs: Vec<f32>,
    pub ag: Vec<f32>,
    pub goal: Vec<f32>,
    pub actions: Vec<f32>,
    pub success: Vec<f32>,
}

impl Episode {
    /// An empty episode with capacity for `T` steps of `task`.
    pub fn with_capacity(task: TaskId, steps: usize) -> Self {
        let s = task.spec();
        Episode {
            task,
            meta: EpisodeMeta::default(),
            obs: Vec::with_capacity((steps + 1) * s.obs_dim),
            ag: Vec::with_capacity((steps + 1) * s.goal_dim),
            goal: Vec::with_capacity(s.goal_dim),
            actions: Vec::with_capacity(steps * s.act_dim),
            success: Vec::with_capacity(steps),
        }
    }

    /// Clears the data, keeping the allocations.
    pub fn clear(&mut self) {
        self.obs.clear();
        self.ag.clear();
        self.goal.clear();
        self.actions.clear();
        self.success.clear();
    }

    /// Number of steps T.
    pub fn steps(&self) -> usize {
        self.success.len()
    }

    pub fn obs_at(&self, t: usize) -> &[f32] {
        let d = self.task.spec().obs_dim;
        &self.obs[t * d..(t + 1) * d]
    }

    pub fn ag_at(&self, t: usize) -> &[f32] {
        let d = self.task.spec().goal_dim;
        &self.ag[t * d..(t + 1) * d]
    }

    pub fn action_at(&self, t: usize) -> &[f32] {
        let d = self.task.spec().act_dim;
        &self.actions[t * d..(t + 1) * d]
    }

    /// `is_success` after the last step (the baselines success metric).
    pub fn final_success(&self) -> bool {
        self.success.last().is_some_and(|&s| s > 0.5)
    }

    /// Goal distance after the last step.
    pub fn final_distance(&self) -> f64 {
        let t = self.steps();
        crate::goal::goal_distance(self.ag_at(t), &self.goal)
    }

    /// Checks that every array has the length the task and step count imply.
    pub fn check_shape(&self) -> Result<(), String> {
        let s = self.task.spec();
        let t = self.steps();
        let checks = [
            ("obs", self.obs.len(), (t + 1) * s.obs_dim),
            ("achieved_goal", self.ag.len(), (t + 1) * s.goal_dim),
            ("goal", self.goal.len(), s.goal_dim),
            ("actions", self.actions.len(), t * s.act_dim),
        ];
        for (name, got, want) in checks {
            if got != want {
                return Err(format!("{name} has {got} values, expected {want} for {t} steps of {}", s.name));
            }
        }
        if t == 0 {
            return Err("episode has no steps".into());
        }
        Ok(())
    }
}
