//! An evaluation curve and the statistics read off it, one definition for the run summary,
//! `plot`, `summarize` and `race-report`: levels reached (first and sustained) and the mean curve
//! of a group of runs with its band.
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

/// One point of an aggregated curve.
#[derive(Debug, Clone, PartialEq)]
pub struct CurvePoint {
    pub env_steps: u64,
    pub mean: f64,
    pub std: f64,
    pub min: f64,
    pub max: f64,
    pub n_runs: usize,
}

/// Mean and population standard deviation.
pub fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
    if v.is_empty() {
        return None;
    }
    let n = v.len() as f64;
    let mean = v.iter().sum::<f64>() / n;
    let var = v.iter().map(|x| (x - mean) * (x - mean)).sum::<f64>() / n;
    Some((mean, var.sqrt()))
}

/// A group's curve on the union of its runs' evaluation steps, by a step-wise hold: at grid
/// step x a run contributes its last evaluation at or before x; a run contributes from its first
/// evaluation on (so `n_runs` can be smaller at the start) and, once it has ended, holds its final
/// value. Standard deviations are population ones (ddof 0), as numpy's default.
pub fn aggregate_curve(runs: &[&[EvalPoint]]) -> Vec<CurvePoint> {
    let mut grid: Vec<u64> = runs.iter().flat_map(|r| r.iter().map(|p| p.env_steps)).collect();
    grid.sort_unstable();
    grid.dedup();
    let mut out = Vec::with_capacity(grid.len());
    let mut vals = Vec::with_capacity(runs.len());
    for &x in &grid {
        vals.clear();
        for r in runs {
            let i = r.partition_point(|p| p.env_steps <= x);
            if i > 0 {
                vals.push(r[i - 1].success);
            }
        }
        if let Some((mean, std)) = mean_std(&vals) {
            let min = vals.iter().copied().fold(f64::INFINITY, f64::min);
            let max = vals.iter().copied().fold(f64::NEG_INFINITY, f64::max);
            out.push(CurvePoint { env_steps: x, mean, std, min, max, n_runs: vals.len() });
        }
    }
    out
}

/// The spread drawn around each group's mean.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Band {
    /// Minimum to maximum over the runs.
    MinMax,
    /// Mean ± one (population) standard deviation, clipped to [0, 1].
    Std,
}

impl Band {
    pub fn legend(self) -> &'static str {
        match self {
            Band::MinMax => "band min–max",
            Band::Std => "band ±1 std",
        }
    }

    pub fn bounds(self, p: &CurvePoint) -> (f64, f64) {
        match self {
            Band::MinMax => (p.min, p.max),
            Band::Std => ((p.mean - p.std).max(0.0), (p.mean + p.std).min(1.0)),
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

    #[test]
    fn curve_holds_the_last_value() {
        let points = |v: &[(u64, f64)]| -> Vec<EvalPoint> {
            v.iter()
                .enumerate()
                .map(|(i, &(env_steps, success))| EvalPoint { epoch: i as u64, env_steps, wall_secs: 0.0, success })
                .collect()
        };
        let (a, b) =
            (points(&[(1000, 0.2), (2000, 0.6), (3000, 1.0)]), points(&[(1500, 0.4), (3000, 0.8), (4000, 0.7)]));
        let c = aggregate_curve(&[&a, &b]);
        let got: Vec<(u64, f64, usize)> = c.iter().map(|p| (p.env_steps, p.mean, p.n_runs)).collect();
        // a ended at 3000 and holds 1.0 at 4000.
        let want = [(1000, 0.2, 1), (1500, 0.3, 2), (2000, 0.5, 2), (3000, 0.9, 2), (4000, 0.85, 2)];
        assert_eq!(got.len(), want.len());
        for (g, w) in got.iter().zip(want) {
            assert_eq!((g.0, g.2), (w.0, w.2));
            assert!((g.1 - w.1).abs() < 1e-12, "{g:?} vs {w:?}");
        }
        assert!((c[2].std - 0.1).abs() < 1e-12 && c[2].min == 0.4 && c[2].max == 0.6);
    }
}
