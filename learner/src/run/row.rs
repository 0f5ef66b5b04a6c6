//! One metrics row: what every epoch reports, its CSV columns and its line. The leaf the writers
//! (CSV, JSON lines, TensorBoard) and the progress line all read.

use serde::Serialize;

/// One metrics row. Optional values are empty in CSV and `null` in JSON.
#[derive(Debug, Clone, Default, Serialize, PartialEq)]
pub(crate) struct MetricsRow {
    pub(crate) epoch: u64,
    pub(crate) wall_secs: f64,
    pub(crate) env_steps: u64,
    pub(crate) episodes: u64,
    pub(crate) updates: u64,
    pub(crate) train_success: Option<f64>,
    pub(crate) eval_success: Option<f64>,
    pub(crate) eval_final_distance: Option<f64>,
    /// Evaluation episodes counted: `train.eval_episodes` when `eval_complete`.
    pub(crate) eval_episodes: u64,
    /// The weights version evaluated (the one published at the end of this epoch).
    pub(crate) eval_version: Option<u64>,
    /// Whether all `train.eval_episodes` arrived; `false` only for rows written at stop (or given
    /// up) with what had arrived, which curves and summaries leave out.
    pub(crate) eval_complete: bool,
    pub(crate) rank_proposed: u64,
    pub(crate) rank_kept: u64,
    pub(crate) threshold: Option<f64>,
    pub(crate) critic_loss: Option<f64>,
    pub(crate) actor_loss: Option<f64>,
    pub(crate) mean_q: Option<f64>,
    pub(crate) episodes_per_sec: f64,
    pub(crate) updates_per_sec: f64,
    pub(crate) policy_lag: Option<f64>,
    pub(crate) buffer_transitions: u64,
}

/// The CSV header, in field order.
pub(crate) const COLUMNS: [&str; 21] = [
    "epoch",
    "wall_secs",
    "env_steps",
    "episodes",
    "updates",
    "train_success",
    "eval_success",
    "eval_final_distance",
    "eval_episodes",
    "eval_version",
    "eval_complete",
    "rank_proposed",
    "rank_kept",
    "threshold",
    "critic_loss",
    "actor_loss",
    "mean_q",
    "episodes_per_sec",
    "updates_per_sec",
    "policy_lag",
    "buffer_transitions",
];

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

impl MetricsRow {
    pub(crate) fn csv_line(&self) -> String {
        [
            self.epoch.to_string(),
            format!("{:.3}", self.wall_secs),
            self.env_steps.to_string(),
            self.episodes.to_string(),
            self.updates.to_string(),
            opt(self.train_success),
            opt(self.eval_success),
            opt(self.eval_final_distance),
            self.eval_episodes.to_string(),
            self.eval_version.map(|v| v.to_string()).unwrap_or_default(),
            self.eval_complete.to_string(),
            self.rank_proposed.to_string(),
            self.rank_kept.to_string(),
            opt(self.threshold),
            opt(self.critic_loss),
            opt(self.actor_loss),
            opt(self.mean_q),
            format!("{:.3}", self.episodes_per_sec),
            format!("{:.3}", self.updates_per_sec),
            opt(self.policy_lag),
            self.buffer_transitions.to_string(),
        ]
        .join(",")
    }
}

impl MetricsRow {
    /// A row from the trainer's counters and the window of statistics since the last row (its
    /// evaluation is filled in by [`crate::loops::evaluation::EvalBook`]).
    pub(crate) fn from_window(
        epoch: u64,
        wall_secs: f64,
        t: &crate::trainer::Trainer,
        w: &crate::trainer::Window,
        rates: (f64, f64),
        policy_lag: Option<f64>,
    ) -> MetricsRow {
        let c = t.counters();
        MetricsRow {
            epoch,
            wall_secs,
            env_steps: c.env_steps,
            episodes: c.episodes,
            updates: c.updates,
            train_success: w.train_success(),
            eval_success: None,
            eval_final_distance: None,
            eval_episodes: 0,
            eval_version: None,
            eval_complete: false,
            rank_proposed: w.rank.proposed,
            rank_kept: w.rank.kept,
            threshold: t.threshold(),
            critic_loss: w.critic_loss(),
            actor_loss: w.actor_loss(),
            mean_q: w.mean_q(),
            episodes_per_sec: rates.0,
            updates_per_sec: rates.1,
            policy_lag,
            buffer_transitions: t.buffer.transitions() as u64,
        }
    }
}
