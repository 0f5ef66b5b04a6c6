//! `erher-learner race-report`: how long runs took to a target success, seed by seed, as
//! `deploy/race.sh` prints it: wall seconds and env steps at the first complete evaluation at or
//! above the target (and at the sustained point, see [`crate::run::curve`]), the precision, the CPU,
//! the median over seeds per group and, with a second group (e.g. `--label baseline=...`), the
//! env-steps ratio on the same seeds.

use std::fmt::Write as _;

use crate::run::curve::{SUSTAIN_EPOCHS, first_at_or_above, sustained_at_or_above};
use crate::run::rundir::Summary;
use crate::tools::runs::{RunData, RunSelection, ToolError, collect_groups};

/// `erher-learner race-report` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct RaceArgs {
    /// The success level to reach (0 < target ≤ 1).
    #[arg(long)]
    pub(crate) target: f64,
    #[command(flatten)]
    pub(crate) runs: RunSelection,
}

/// One run's figures.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RaceRow {
    pub(crate) dir: String,
    pub(crate) seed: Option<u64>,
    pub(crate) secs: Option<f64>,
    pub(crate) steps: Option<u64>,
    pub(crate) sustained_secs: Option<f64>,
    pub(crate) sustained_steps: Option<u64>,
    /// Env steps and wall seconds at the run's last complete evaluation, and its best success:
    /// how far a run that did not reach the target got.
    pub(crate) last_steps: Option<u64>,
    pub(crate) last_secs: Option<f64>,
    pub(crate) best: Option<f64>,
    pub(crate) precision: String,
    pub(crate) cpu: String,
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 { v[n / 2] } else { 0.5 * (v[n / 2 - 1] + v[n / 2]) })
}

/// The median of the reached values; `None` unless every run reached the target (a run that did
/// not reach it has no time, and leaving it out would flatter the median).
pub(crate) fn median_if_all<T: Copy + Into<f64>>(v: &[Option<T>]) -> Option<f64> {
    let all: Option<Vec<f64>> = v.iter().map(|x| x.map(Into::into)).collect();
    median(all?)
}

/// A seed, or `?` for a run folder that does not say it.
fn cell<T: std::fmt::Display>(v: Option<T>) -> String {
    v.map_or_else(|| "?".to_string(), |x| x.to_string())
}

/// Builds the report's rows for one group of run folders.
fn rows(dirs: &[RunData], target: f64) -> Vec<RaceRow> {
    dirs.iter()
        .map(|r| {
            let first = first_at_or_above(&r.points, target);
            let sus = sustained_at_or_above(&r.points, target, SUSTAIN_EPOCHS);
            let summary = Summary::read(&r.dir).ok();
            RaceRow {
                dir: r.dir.display().to_string(),
                seed: r.meta.as_ref().and_then(|m| m.seed),
                secs: first.map(|p| p.wall_secs),
                steps: first.map(|p| p.env_steps),
                sustained_secs: sus.map(|p| p.wall_secs),
                sustained_steps: sus.map(|p| p.env_steps),
                last_steps: r.points.last().map(|p| p.env_steps),
                last_secs: r.points.last().map(|p| p.wall_secs),
                best: r.points.iter().map(|p| p.success).max_by(f64::total_cmp),
                precision: summary.as_ref().and_then(|s| s.precision).map_or_else(|| "?".into(), |p| p.to_string()),
                cpu: summary.and_then(|s| s.cpu).unwrap_or_else(|| "?".into()),
            }
        })
        .collect()
}

/// A point of a run as the report prints it.
fn at(secs: Option<f64>, steps: Option<u64>) -> Option<String> {
    Some(format!("{:.0} s, {} env steps", secs?, steps?))
}

/// When a run first reached the target, or how far it got without.
fn first_cell(r: &RaceRow) -> String {
    if let Some(first) = at(r.secs, r.steps) {
        return first;
    }
    match (r.last_steps, r.last_secs, r.best) {
        (Some(n), Some(t), Some(b)) => format!("not reached by {n} env steps ({t:.0} s, best eval {b})"),
        _ => "not reached (no complete evaluation)".to_string(),
    }
}

/// The env-steps ratio of run `x` (group `a`) to `y` (group `b`, the same seed), or the bound a
/// run that did not reach the target still gives: it would have needed more than its last
/// evaluation's env steps.
fn ratio_cell(a: &str, b: &str, x: &RaceRow, y: Option<&RaceRow>) -> String {
    let Some(y) = y else { return format!("– (no {b} run of this seed)") };
    match (x.steps, y.steps) {
        (Some(p), Some(q)) => format!("{:.2}", p as f64 / q as f64),
        (Some(p), None) => match y.last_steps {
            Some(m) if m > 0 => format!("< {:.2} ({b} did not reach the target by {m} env steps)", p as f64 / m as f64),
            _ => format!("– ({b} did not reach the target)"),
        },
        (None, Some(q)) => match x.last_steps {
            Some(m) => format!("> {:.2} ({a} did not reach the target by {m} env steps)", m as f64 / q as f64),
            None => format!("– ({a} did not reach the target)"),
        },
        (None, None) => "– (neither reached the target)".to_string(),
    }
}

/// The report as text.
pub(crate) fn report(args: &RaceArgs) -> Result<String, ToolError> {
    if !(args.target > 0.0 && args.target <= 1.0) {
        return Err(ToolError::Usage(format!("--target {}: expected a success level in (0, 1]", args.target)));
    }
    let groups = collect_groups(&args.runs.labels, &args.runs.dirs)?;
    let mut out = String::new();
    let mut medians = Vec::new();
    for g in &groups {
        let rows = rows(&g.runs, args.target);
        let _ = writeln!(out, "{} (target {}):", g.label, args.target);
        for r in &rows {
            let _ = writeln!(
                out,
                "  seed {:>3}: first {}; sustained {}; {} on {}; {}",
                cell(r.seed),
                first_cell(r),
                at(r.sustained_secs, r.sustained_steps).unwrap_or_else(|| "–".to_string()),
                r.precision,
                r.cpu,
                r.dir
            );
        }
        let secs: Vec<Option<f64>> = rows.iter().map(|r| r.secs).collect();
        let steps: Vec<Option<u64>> = rows.iter().map(|r| r.steps).collect();
        let (ms, mt) =
            (median_if_all(&secs), median_if_all(&steps.iter().map(|s| s.map(|x| x as f64)).collect::<Vec<_>>()));
        let _ = writeln!(
            out,
            "  median over {} seed(s): {}",
            rows.len(),
            match (ms, mt) {
                (Some(t), Some(n)) => format!("{t:.0} s, {n:.0} env steps"),
                _ => "– (a seed did not reach the target)".to_string(),
            }
        );
        medians.push((g.label.clone(), rows));
    }
    if let [(a, ra), (b, rb)] = medians.as_slice() {
        let _ = writeln!(out, "env steps {a} / {b}, same seeds:");
        for r in ra {
            let other = rb.iter().find(|o| o.seed == r.seed);
            let _ = writeln!(out, "  seed {}: {}", cell(r.seed), ratio_cell(a, b, r, other));
        }
    }
    Ok(out)
}

/// Runs `race-report`.
pub fn run(args: &RaceArgs) -> Result<(), ToolError> {
    print!("{}", report(args)?);
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_needs_every_seed() {
        assert_eq!(median_if_all(&[Some(3.0), Some(1.0), Some(2.0)]), Some(2.0));
        assert_eq!(median_if_all(&[Some(4.0), Some(1.0)]), Some(2.5));
        assert_eq!(median_if_all(&[Some(4.0), None]), None, "a seed that never got there is not left out");
        assert_eq!(median_if_all::<f64>(&[]), None);
    }

    fn row(steps: Option<u64>, last: Option<u64>) -> RaceRow {
        RaceRow {
            dir: "d".into(),
            seed: Some(0),
            secs: steps.map(|s| s as f64 / 100.0),
            steps,
            sustained_secs: None,
            sustained_steps: None,
            last_steps: last,
            last_secs: last.map(|s| s as f64 / 100.0),
            best: last.map(|_| 0.4),
            precision: "fp32".into(),
            cpu: "c".into(),
        }
    }

    #[test]
    fn a_run_short_of_the_target_still_bounds_the_ratio() {
        let (hit, miss) = (row(Some(600), Some(800)), row(None, Some(800)));
        assert_eq!(ratio_cell("a", "b", &hit, Some(&row(Some(400), Some(400)))), "1.50");
        assert_eq!(ratio_cell("a", "b", &hit, Some(&miss)), "< 0.75 (b did not reach the target by 800 env steps)");
        assert_eq!(
            ratio_cell("a", "b", &miss, Some(&row(Some(400), Some(400)))),
            "> 2.00 (a did not reach the target by 800 env steps)"
        );
        assert_eq!(ratio_cell("a", "b", &miss, Some(&miss)), "– (neither reached the target)");
        assert_eq!(ratio_cell("a", "b", &hit, None), "– (no b run of this seed)");
        assert_eq!(ratio_cell("a", "b", &hit, Some(&row(None, None))), "– (b did not reach the target)");
        assert_eq!(first_cell(&hit), "6 s, 600 env steps");
        assert_eq!(first_cell(&miss), "not reached by 800 env steps (8 s, best eval 0.4)");
        assert_eq!(first_cell(&row(None, None)), "not reached (no complete evaluation)");
    }
}
