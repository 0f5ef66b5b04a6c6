//! An evaluation curve and the statistics read off it, one definition for the run summary,
//! `plot` and `summarize`.
//!
//! A point is one complete evaluation (`train.eval_episodes` deterministic episodes of an
//! epoch's final weights, see [`erher_common::eval`]); incomplete evaluations (a run stopped while
//! they ran) are not points.
//! - **first at or above** a level: the first point whose success is ≥ the level;
//! - **sustained at or above**: the first point from which the success stays ≥ the level for
//!   [`SUSTAIN_EPOCHS`] consecutive epochs (that point and the next two epochs, all evaluated).
//!   A run that stops at its first success (`--target-success`) has no sustained point.

use serde::{Deserialize, Serialize};

/// Consecutive epochs a level must hold to count as sustained.
pub const SUSTAIN_EPOCHS: usize = 3;

/// One complete evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EvalPoint {
    pub epoch: u64,
    /// Training env steps at the end of the epoch.
    pub env_steps: u64,
    /// Wall seconds since the run started, at the end of the epoch.
    pub wall_secs: f64,
    pub success: f64,
}

/// The first point at or above `level` (points in epoch order).
pub fn first_at_or_above(points: &[EvalPoint], level: f64) -> Option<&EvalPoint> {
    points.iter().find(|p| p.success >= level)
}

/// The first point from which the success stays at or above `level` for `run` consecutive
/// epochs (points in epoch order).
pub fn sustained_at_or_above(points: &[EvalPoint], level: f64, run: usize) -> Option<&EvalPoint> {
    let run = run.max(1);
    points.windows(run).find_map(|w| {
        let consecutive = w.iter().enumerate().all(|(k, p)| p.epoch == w[0].epoch + k as u64);
        (consecutive && w.iter().all(|p| p.success >= level)).then_some(&w[0])
    })
}

/// Both statistics for one level, as the summary reports them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub struct LevelReached {
    pub first_steps: Option<u64>,
    pub first_secs: Option<f64>,
    pub sustained_steps: Option<u64>,
    pub sustained_secs: Option<f64>,
}

impl LevelReached {
    pub fn of(points: &[EvalPoint], level: f64) -> Self {
        let first = first_at_or_above(points, level);
        let sustained = sustained_at_or_above(points, level, SUSTAIN_EPOCHS);
        LevelReached {
            first_steps: first.map(|p| p.env_steps),
            first_secs: first.map(|p| p.wall_secs),
            sustained_steps: sustained.map(|p| p.env_steps),
            sustained_secs: sustained.map(|p| p.wall_secs),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn curve(v: &[(u64, f64)]) -> Vec<EvalPoint> {
        v.iter()
            .map(|&(epoch, success)| EvalPoint {
                epoch,
                env_steps: 1000 * (epoch + 1),
                wall_secs: epoch as f64,
                success,
            })
            .collect()
    }

    #[test]
    fn sustained_needs_three_consecutive_epochs_at_or_above() {
        // 0.9 first at epoch 2, drops at 3, then holds from 4 (4, 5, 6).
        let c = curve(&[(0, 0.1), (1, 0.5), (2, 0.9), (3, 0.8), (4, 0.9), (5, 1.0), (6, 0.9), (7, 0.7)]);
        assert_eq!(first_at_or_above(&c, 0.9).map(|p| p.epoch), Some(2));
        assert_eq!(sustained_at_or_above(&c, 0.9, 3).map(|p| p.epoch), Some(4));
        assert_eq!(first_at_or_above(&c, 0.5).map(|p| p.epoch), Some(1));
        assert_eq!(sustained_at_or_above(&c, 0.5, 3).map(|p| p.epoch), Some(1), "0.9, 0.8 still ≥ 0.5");
        let r = LevelReached::of(&c, 0.9);
        assert_eq!((r.first_steps, r.sustained_steps, r.sustained_secs), (Some(3000), Some(5000), Some(4.0)));
    }

    #[test]
    fn a_gap_in_the_epochs_breaks_the_run_and_a_short_tail_is_not_sustained() {
        // Epoch 5 has no complete evaluation: 4, 6, 7 are not consecutive; 6, 7, 8 are.
        let c = curve(&[(4, 1.0), (6, 1.0), (7, 1.0), (8, 1.0)]);
        assert_eq!(sustained_at_or_above(&c, 0.9, 3).map(|p| p.epoch), Some(6));
        let short = curve(&[(0, 0.2), (1, 0.95), (2, 0.97)]);
        assert_eq!(sustained_at_or_above(&short, 0.9, 3), None);
        assert_eq!(first_at_or_above(&short, 0.9).map(|p| p.epoch), Some(1));
        assert_eq!(LevelReached::of(&[], 0.5), LevelReached::default());
    }
}
