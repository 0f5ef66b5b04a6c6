//! An evaluation curve and the statistics read off it, one definition for the run summary,
//! `plot`, `summarize` and `race-report`: levels reached (first and sustained), the success at a
//! point of the budget, the area under the curve, and the curve of a group of runs (mean, median,
//! quartiles) with its band.
//!
//! A point is one complete evaluation (`train.eval_episodes` deterministic episodes of an
//! epoch's final weights, see [`erher_common::eval`]); incomplete evaluations (a run stopped while
//! they ran) are not points.
//! - **first at or above** a level: the first point whose success is ≥ the level;
//! - **sustained at or above**: the first point from which the success stays ≥ the level for
//!   [`SUSTAIN_EPOCHS`] consecutive epochs (that point and the next two epochs, all evaluated).
//!   A run that stops at its first success (`--target-success`) has no sustained point.

use serde::{Deserialize, Serialize};

use crate::run::stats;

/// Consecutive epochs a level must hold to count as sustained.
pub(crate) const SUSTAIN_EPOCHS: usize = 3;

/// One complete evaluation.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub(crate) struct EvalPoint {
    pub(crate) epoch: u64,
    /// Training env steps at the end of the epoch.
    pub(crate) env_steps: u64,
    /// Wall seconds since the run started, at the end of the epoch.
    pub(crate) wall_secs: f64,
    pub(crate) success: f64,
}

/// The first point at or above `level` (points in epoch order).
pub(crate) fn first_at_or_above(points: &[EvalPoint], level: f64) -> Option<&EvalPoint> {
    points.iter().find(|p| p.success >= level)
}

/// The first point from which the success stays at or above `level` for `run` consecutive
/// epochs (points in epoch order).
pub(crate) fn sustained_at_or_above(points: &[EvalPoint], level: f64, run: usize) -> Option<&EvalPoint> {
    let run = run.max(1);
    points.windows(run).find_map(|w| {
        let consecutive = w.iter().enumerate().all(|(k, p)| p.epoch == w[0].epoch + k as u64);
        (consecutive && w.iter().all(|p| p.success >= level)).then_some(&w[0])
    })
}

/// Both statistics for one level, as the summary reports them.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize, Deserialize)]
pub(crate) struct LevelReached {
    pub(crate) first_steps: Option<u64>,
    pub(crate) first_secs: Option<f64>,
    pub(crate) sustained_steps: Option<u64>,
    pub(crate) sustained_secs: Option<f64>,
}

impl LevelReached {
    pub(crate) fn of(points: &[EvalPoint], level: f64) -> Self {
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

/// The success of the last point at or before `env_steps` (`None` before the first point): the
/// step-wise hold every statistic here uses between evaluations.
pub(crate) fn success_at(points: &[EvalPoint], env_steps: f64) -> Option<f64> {
    let i = points.partition_point(|p| p.env_steps as f64 <= env_steps);
    i.checked_sub(1).map(|i| points[i].success)
}

/// The success at `fraction` of `budget` env steps: that of the last complete evaluation at
/// env steps ≤ `fraction · budget`, `None` if there is none (points sorted by env steps, as a
/// run's are).
pub(crate) fn success_at_fraction(points: &[EvalPoint], budget: u64, fraction: f64) -> Option<f64> {
    success_at(points, fraction * budget as f64)
}

/// The area under the eval curve from 0 to `budget` env steps, divided by `budget`: a number in
/// [0, 1] (1 = solved from the first env step).
///
/// Between evaluations the curve is the step-wise hold (left-constant: the last evaluation's
/// success holds until the next one, as in [`aggregate_curve`]), and before the first evaluation
/// it is 0; no point at (0, 0) is assumed and nothing is interpolated linearly, so the integral
/// of this step function (exact, the trapezoids of a step function are its rectangles) never
/// credits a run with success before it was measured. Points past the budget are ignored; the
/// last one at or before it holds to the budget. `None` for a zero budget.
pub(crate) fn auc(points: &[EvalPoint], budget: u64) -> Option<f64> {
    if budget == 0 {
        return None;
    }
    let b = budget as f64;
    let inside: Vec<&EvalPoint> = points.iter().filter(|p| p.env_steps <= budget).collect();
    let area: f64 = inside
        .iter()
        .enumerate()
        .map(|(i, p)| {
            let end = inside.get(i + 1).map_or(b, |q| q.env_steps as f64);
            p.success * (end - p.env_steps as f64)
        })
        .sum();
    Some((area / b).clamp(0.0, 1.0))
}

/// One point of an aggregated curve: over the runs that have started by `env_steps`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct CurvePoint {
    pub(crate) env_steps: u64,
    pub(crate) mean: f64,
    pub(crate) std: f64,
    pub(crate) min: f64,
    pub(crate) max: f64,
    pub(crate) n_runs: usize,
    pub(crate) median: f64,
    /// First and third quartile (linear interpolation, see [`crate::run::stats::quantile`]).
    pub(crate) q1: f64,
    pub(crate) q3: f64,
}

/// Mean and population standard deviation.
pub(crate) fn mean_std(v: &[f64]) -> Option<(f64, f64)> {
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
/// value. Standard deviations are population ones (ddof 0), quartiles numpy's default (linear).
pub(crate) fn aggregate_curve(runs: &[&[EvalPoint]]) -> Vec<CurvePoint> {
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
        let Some((mean, std)) = mean_std(&vals) else { continue };
        vals.sort_by(f64::total_cmp);
        let q = |f: f64| stats::quantile_sorted(&vals, f).unwrap_or(f64::NAN);
        let (min, max) = (vals[0], vals[vals.len() - 1]);
        out.push(CurvePoint {
            env_steps: x,
            mean,
            std,
            min,
            max,
            n_runs: vals.len(),
            median: q(0.5),
            q1: q(0.25),
            q3: q(0.75),
        });
    }
    out
}

/// The line and the spread drawn per group: order statistics around the median, or the mean
/// with its standard deviation.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum Band {
    /// Median line, band from the minimum to the maximum over the runs.
    MinMax,
    /// Mean line, band mean ± one (population) standard deviation, clipped to [0, 1].
    Std,
    /// Median line, band the interquartile range (first to third quartile over the runs).
    Iqr,
}

impl Band {
    /// What the line is, for the legend and the title.
    pub(crate) fn line(self) -> &'static str {
        match self {
            Band::MinMax | Band::Iqr => "median",
            Band::Std => "mean",
        }
    }

    /// What the band is, for the legend and the title.
    pub(crate) fn legend(self) -> &'static str {
        match self {
            Band::MinMax => "min–max",
            Band::Std => "±1 std",
            Band::Iqr => "IQR",
        }
    }

    /// The line's value at a point.
    pub(crate) fn center(self, p: &CurvePoint) -> f64 {
        match self {
            Band::MinMax | Band::Iqr => p.median,
            Band::Std => p.mean,
        }
    }

    pub(crate) fn bounds(self, p: &CurvePoint) -> (f64, f64) {
        match self {
            Band::MinMax => (p.min, p.max),
            Band::Std => ((p.mean - p.std).max(0.0), (p.mean + p.std).min(1.0)),
            Band::Iqr => (p.q1, p.q3),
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
        // Two values 0.4, 0.6: median 0.5, quartiles at positions 0.25 and 0.75: 0.45, 0.55.
        assert!((c[2].median - 0.5).abs() < 1e-12 && (c[2].q1 - 0.45).abs() < 1e-12 && (c[2].q3 - 0.55).abs() < 1e-12);
        assert_eq!(Band::Iqr.bounds(&c[2]), (c[2].q1, c[2].q3));
        assert_eq!((Band::Iqr.center(&c[2]), Band::Std.center(&c[2])), (c[2].median, c[2].mean));
    }

    fn at(v: &[(u64, f64)]) -> Vec<EvalPoint> {
        v.iter()
            .enumerate()
            .map(|(i, &(env_steps, success))| EvalPoint { epoch: i as u64, env_steps, wall_secs: 0.0, success })
            .collect()
    }

    #[test]
    fn median_and_quartiles_of_five_runs_ignore_an_outlier() {
        let runs: Vec<Vec<EvalPoint>> = [0.0, 0.2, 0.4, 0.6, 1.0].iter().map(|&s| at(&[(100, s)])).collect();
        let refs: Vec<&[EvalPoint]> = runs.iter().map(Vec::as_slice).collect();
        let c = aggregate_curve(&refs);
        assert_eq!(c.len(), 1);
        let p = &c[0];
        assert!((p.mean - 0.44).abs() < 1e-12, "{p:?}");
        assert_eq!((p.median, p.q1, p.q3, p.min, p.max, p.n_runs), (0.4, 0.2, 0.6, 0.0, 1.0, 5));
    }

    #[test]
    fn success_at_a_fraction_of_the_budget_is_the_last_evaluation_at_or_before_it() {
        let c = at(&[(1000, 0.1), (2000, 0.5), (3000, 0.9), (4000, 0.8)]);
        // Budget 4000: 25 % = 1000 (that point itself), 50 % = 2000, 100 % = 4000.
        let f = |x| success_at_fraction(&c, 4000, x);
        assert_eq!((f(0.25), f(0.5), f(1.0)), (Some(0.1), Some(0.5), Some(0.8)));
        // Budget 6000: 25 % = 1500 → the 1000 point; 50 % = 3000; 100 % holds the last point.
        let g = |x| success_at_fraction(&c, 6000, x);
        assert_eq!((g(0.25), g(0.5), g(1.0)), (Some(0.1), Some(0.9), Some(0.8)));
        // Budget 3000: 25 % = 750, before the first evaluation.
        assert_eq!(success_at_fraction(&c, 3000, 0.25), None);
        assert_eq!(success_at_fraction(&[], 3000, 1.0), None);
    }

    #[test]
    fn area_under_the_curve_is_the_step_hold_integral_over_the_budget() {
        // 0 until 1000, 0.5 on [1000, 2000), 1.0 on [2000, 4000]: (0.5·1000 + 1.0·2000)/4000.
        let c = at(&[(1000, 0.5), (2000, 1.0)]);
        assert!((auc(&c, 4000).expect("budget") - 0.625).abs() < 1e-12);
        // A point past the budget is ignored; the hold stops at the budget: 0.5·1000/2000.
        let c = at(&[(1000, 0.5), (3000, 1.0)]);
        assert!((auc(&c, 2000).expect("budget") - 0.25).abs() < 1e-12);
        // Solved at the first evaluation, which is at the very start: 1.
        assert_eq!(auc(&at(&[(0, 1.0), (500, 1.0)]), 1000), Some(1.0));
        // Nothing measured inside the budget: 0; a zero budget: none.
        assert_eq!(auc(&at(&[(5000, 1.0)]), 1000), Some(0.0));
        assert_eq!(auc(&c, 0), None);
        // Four points: 0.1·1000 + 0.5·1000 + 0.9·1000 + 0.8·0 over 4000 = 0.375.
        let c = at(&[(1000, 0.1), (2000, 0.5), (3000, 0.9), (4000, 0.8)]);
        assert!((auc(&c, 4000).expect("budget") - 0.375).abs() < 1e-12);
    }
}
