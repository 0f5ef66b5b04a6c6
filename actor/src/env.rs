//! The goal-conditioned environment interface every task implements.
//!
//! Observations are f64, as gymnasium-robotics returns them. Rewards are recomputed by
//! [`erher_common::goal`]; an env's `step` returns the same values those functions give.

use erher_common::TaskId;

/// The dict observation of a goal-conditioned task.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct GoalObs {
    pub observation: Vec<f64>,
    pub achieved_goal: Vec<f64>,
    pub desired_goal: Vec<f64>,
}

/// What one step returns besides the observation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepOutcome {
    /// Sparse reward `−(d > thr)`: −1.0 or −0.0.
    pub reward: f64,
    pub is_success: bool,
    /// True at the time limit (step 50); `terminated` is always false for these tasks.
    pub truncated: bool,
}

/// Errors from env construction and stepping.
#[derive(Debug, thiserror::Error)]
pub enum EnvError {
    #[error("action has {got} values, expected {expected}")]
    ActionShape { got: usize, expected: usize },
    #[error("goal has {got} values, expected {expected}")]
    GoalShape { got: usize, expected: usize },
    #[error(transparent)]
    Mujoco(#[from] crate::mujoco::MjError),
    #[error("{0}")]
    Model(String),
    #[error("MuJoCo assets directory {} not found: run deploy/setup.sh (or set ERHER_ASSETS)", .0.display())]
    AssetsMissing(std::path::PathBuf),
}

/// A goal-conditioned robotics task with gymnasium-robotics semantics.
pub trait GoalEnv {
    fn task(&self) -> TaskId;
    /// Resets with fresh randomness (object position, goal) from `rng`.
    fn reset(&mut self, rng: &mut dyn rand::RngCore) -> &GoalObs;
    /// Deterministic part of the reset with injected randomness: the goal and, for tasks with an
    /// object, its xy position (ignored otherwise). Used by the conformance replay.
    fn reset_to(&mut self, goal: &[f64], object_xy: Option<[f64; 2]>) -> Result<&GoalObs, EnvError>;
    /// Clips `action` to [−1, 1] and advances 20 substeps.
    fn step(&mut self, action: &[f64]) -> Result<StepOutcome, EnvError>;
    /// The current observation.
    fn obs(&self) -> &GoalObs;
    /// The MuJoCo state (qpos, qvel, ctrl, mocap, time ...), for conformance checks and
    /// diagnostics.
    fn data(&self) -> &crate::mujoco::Data;
    /// Mutable MuJoCo state, for benchmarks and diagnostics only: writing to it bypasses the
    /// task logic, and the cached observation is stale until the next `reset`/`step`.
    fn data_mut(&mut self) -> &mut crate::mujoco::Data;
}
