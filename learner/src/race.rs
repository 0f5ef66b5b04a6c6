//! `erher-learner race-report`: how long runs took to a target success, seed by seed, as
//! `deploy/race.sh` prints it: wall seconds and env steps at the first complete evaluation at or
//! above the target (and at the sustained point, see [`crate::curve`]), the precision, the CPU,
//! the median over seeds per group and, with a second group (e.g. `--label baseline=...`), the
//! env-steps ratio on the same seeds.

use std::fmt::Write as _;

use crate::curve::{SUSTAIN_EPOCHS, first_at_or_above, sustained_at_or_above};
use crate::rundir::Summary;
use crate::runs::{RunData, RunSelection, ToolError, collect_groups};

/// `erher-learner race-report` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct RaceArgs {
    /// The success level to reach (0 < target ≤ 1).
    #[arg(long)]
    pub target: f64,
    #[command(flatten)]
    pub runs: RunSelection,
}

/// One run's figures.
#[derive(Debug, Clone, PartialEq)]
pub struct RaceRow {
    pub dir: String,
    pub seed: Option<u64>,
    pub secs: Option<f64>,
    pub steps: Option<u64>,
    pub sustained_secs: Option<f64>,
    pub sustained_steps: Option<u64>,
    pub precision: String,
    pub cpu: String,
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
pub fn median_if_all<T: Copy + Into<f64>>(v: &[Option<T>]) -> Option<f64> {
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
                precision: summary.as_ref().and_then(|s| s.precision.clone()).unwrap_or_else(|| "?".into()),
                cpu: summary.and_then(|s| s.cpu).unwrap_or_else(|| "?".into()),
            }
        })
        .collect()
}

/// The report as text.
pub fn report(args: &RaceArgs) -> Result<String, ToolError> {
    if !(args.target > 0.0 && args.target <= 1.0) {
        return Err(ToolError::Usage(format!("--target {}: expected a success level in (0, 1]", args.target)));
    }
    let groups = collect_groups(&args.runs.labels, &args.runs.dirs)?;
    let mut out = String::new();
    let mut medians = Vec::new();
    for g in &groups {
        let rows = rows(&g.runs, args.target);
        let _ = writeln!(out, "{} (target {}):", g.label, args.target);
        let reach = |secs: Option<f64>, steps: Option<u64>| match (secs, steps) {
            (Some(t), Some(n)) => format!("{t:.0} s, {n} env steps"),
            _ => "not reached".to_string(),
        };
        for r in &rows {
            let _ = writeln!(
                out,
                "  seed {:>3}: first {}; sustained {}; {} on {}; {}",
                cell(r.seed),
                reach(r.secs, r.steps),
                match (r.sustained_secs, r.sustained_steps) {
                    (Some(t), Some(n)) => format!("{t:.0} s, {n} env steps"),
                    _ => "–".to_string(),
                },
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
            let ratio = match (r.steps, other.and_then(|o| o.steps)) {
                (Some(x), Some(y)) => format!("{:.2}", x as f64 / y as f64),
                (Some(_), None) => format!("{b} did not reach the target"),
                _ => "–".to_string(),
            };
            let _ = writeln!(out, "  seed {}: {ratio}", cell(r.seed));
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
}
