//! `erher-learner summarize`: per group of runs (a cell of the grid, see [`crate::tools::runs`]) the
//! statistics over its seeds, as `summary.md` (printed too), `summary.csv` and `comparison.png`
//! (+ `.csv`, via [`crate::tools::plot`], median and IQR by default):
//!
//! - env steps to the first and to the sustained eval success 0.5 and 0.9 ([`crate::run::curve`]):
//!   median and range, a run that never got there counting as "not by the budget" (+∞);
//! - eval success at 25 %, 50 % and 100 % of each run's budget ([`RunData::budget`]);
//! - the area under the eval curve ([`crate::run::curve::auc`]), and with `--baseline` the difference of
//!   mean AUC against that group with a bootstrap interval, a Mann–Whitney p-value and a verdict
//!   ([`crate::run::stats`]);
//! - the ranker's kept share of proposed relabels;
//! - the final success (last complete evaluation), mean ± std, as before.

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::run::curve::{Band, SUSTAIN_EPOCHS, auc, mean_std, success_at_fraction};
use crate::run::stats::{
    self, BOOTSTRAP_RESAMPLES, BOOTSTRAP_SEED, Interval, MANN_WHITNEY_EXACT_MAX, MannWhitney, Spread,
};
use crate::tools::plot::{self, format_steps};
use crate::tools::runs::{Group, RunData, RunSelection, ToolError, collect_groups, csv_field, task_title, write_file};

/// The success levels whose env steps are reported.
pub(crate) const LEVELS: [f64; 2] = [0.5, 0.9];
/// The shares of the budget at which the success is reported.
pub(crate) const FRACTIONS: [f64; 3] = [0.25, 0.5, 1.0];
/// Confidence level of the bootstrap interval.
pub(crate) const CONFIDENCE: f64 = 0.95;
/// The band `summarize` draws without `--band`.
pub(crate) const SUMMARIZE_DEFAULT_BAND: Band = Band::Iqr;

/// How the runs of a group reached a success level.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Reach {
    pub(crate) level: f64,
    /// Mean env steps over the runs that reached the level (first evaluation at or above it).
    pub(crate) mean_steps: Option<f64>,
    pub(crate) reached: usize,
    /// The same for the sustained definition (see [`crate::run::curve`]).
    pub(crate) sustained_mean_steps: Option<f64>,
    pub(crate) sustained: usize,
    pub(crate) runs: usize,
    /// Median and range of the first env steps over every run, +∞ for a run that never got there.
    pub(crate) first: Option<Spread>,
    /// The same for the sustained env steps.
    pub(crate) sustained_spread: Option<Spread>,
}

/// A group's figures against the baseline group.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Comparison {
    pub(crate) baseline: String,
    /// Mean AUC of the group minus the baseline's, with the bootstrap interval.
    pub(crate) diff: Option<Interval>,
    pub(crate) mann_whitney: Option<MannWhitney>,
    pub(crate) verdict: String,
}

/// One group's statistics.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct GroupStats {
    pub(crate) label: String,
    pub(crate) runs: usize,
    /// The runs' seeds, in order (`None`: the folder does not say).
    pub(crate) seeds: Vec<Option<u64>>,
    /// Smallest and largest budget over the runs, env steps.
    pub(crate) budget: Option<(u64, u64)>,
    pub(crate) final_mean: f64,
    pub(crate) final_std: f64,
    pub(crate) to_0_5: Reach,
    pub(crate) to_0_9: Reach,
    /// Success at each of [`FRACTIONS`] of the budget over the runs that have a value.
    pub(crate) at_fraction: [Option<Spread>; 3],
    /// Per-run AUC (see [`crate::run::curve::auc`]), in run order.
    pub(crate) aucs: Vec<f64>,
    pub(crate) auc_mean: Option<f64>,
    pub(crate) auc: Option<Spread>,
    /// Kept / proposed relabels over the runs that proposed any.
    pub(crate) kept_share: Option<Spread>,
    /// Whether every run's `metrics.csv` has the ranker's columns.
    pub(crate) has_rank_columns: bool,
    /// Filled by [`compare_all`] when there is a baseline.
    pub(crate) comparison: Option<Comparison>,
}

/// Env steps as a number, +∞ for "not by the budget".
fn steps_or_inf(s: Option<u64>) -> f64 {
    s.map_or(f64::INFINITY, |s| s as f64)
}

fn reach(runs: &[RunData], level: f64) -> Reach {
    let first: Vec<Option<u64>> = runs.iter().map(|r| r.steps_to(level)).collect();
    let sus: Vec<Option<u64>> = runs.iter().map(|r| r.sustained_steps_to(level)).collect();
    let reached = |v: &[Option<u64>]| -> Vec<f64> { v.iter().flatten().map(|&s| s as f64).collect() };
    let all = |v: &[Option<u64>]| -> Vec<f64> { v.iter().map(|&s| steps_or_inf(s)).collect() };
    let (rf, rs) = (reached(&first), reached(&sus));
    Reach {
        level,
        mean_steps: mean_std(&rf).map(|m| m.0),
        reached: rf.len(),
        sustained_mean_steps: mean_std(&rs).map(|m| m.0),
        sustained: rs.len(),
        runs: runs.len(),
        first: Spread::of(&all(&first)),
        sustained_spread: Spread::of(&all(&sus)),
    }
}

/// The statistics of one group (no comparison yet, see [`compare_all`]).
pub(crate) fn group_stats(g: &Group) -> GroupStats {
    let finals: Vec<f64> = g.runs.iter().filter_map(RunData::final_success).collect();
    let (final_mean, final_std) = mean_std(&finals).unwrap_or((f64::NAN, f64::NAN));
    let budgets: Vec<u64> = g.runs.iter().filter_map(RunData::budget).collect();
    let budget = budgets.iter().min().copied().zip(budgets.iter().max().copied());
    let at = |f: f64| -> Option<Spread> {
        let v: Vec<f64> = g.runs.iter().filter_map(|r| success_at_fraction(&r.points, r.budget()?, f)).collect();
        Spread::of(&v)
    };
    let aucs: Vec<f64> = g.runs.iter().filter_map(|r| auc(&r.points, r.budget()?)).collect();
    let shares: Vec<f64> = g.runs.iter().filter_map(|r| r.rank.and_then(|k| k.kept_share())).collect();
    GroupStats {
        label: g.label.clone(),
        runs: g.runs.len(),
        seeds: g.runs.iter().map(RunData::seed).collect(),
        budget,
        final_mean,
        final_std,
        to_0_5: reach(&g.runs, LEVELS[0]),
        to_0_9: reach(&g.runs, LEVELS[1]),
        at_fraction: FRACTIONS.map(at),
        auc_mean: stats::mean(&aucs),
        auc: Spread::of(&aucs),
        aucs,
        kept_share: Spread::of(&shares),
        has_rank_columns: !g.runs.is_empty() && g.runs.iter().all(|r| r.rank.is_some()),
        comparison: None,
    }
}

/// The verdict on a group against the baseline from the bootstrap interval of the difference of
/// mean AUC: better / worse when the interval excludes 0 and the rank test's p is below
/// [`SIGNIFICANCE`], else not separable at these seeds.
pub(crate) fn verdict(baseline: &str, n_cell: usize, n_base: usize, diff: Option<&Interval>, p: Option<f64>) -> String {
    if n_cell < 2 || n_base < 2 {
        return "one seed: no interval".to_string();
    }
    // Both must agree: with 2–5 seeds the percentile bootstrap alone is too narrow (it called
    // synthetic groups with a rank-test p of 0.31 "better").
    let significant = p.is_some_and(|p| p < SIGNIFICANCE);
    match diff {
        Some(d) if d.low > 0.0 && significant => format!("better than {baseline}"),
        Some(d) if d.high < 0.0 && significant => format!("worse than {baseline}"),
        _ => format!("not separable at n={n_cell}/{n_base} seeds"),
    }
}

/// The rank test's level a verdict also needs (two-sided).
pub(crate) const SIGNIFICANCE: f64 = 0.05;

/// `cell` against `base`: difference of mean AUC (cell − base) with its percentile-bootstrap
/// interval ([`CONFIDENCE`]; exact for small groups, else [`BOOTSTRAP_RESAMPLES`] resamples, seed
/// [`BOOTSTRAP_SEED`]: see [`stats::bootstrap_mean_diff`]), the
/// two-sided Mann–Whitney test of the per-run AUCs, and the [`verdict`].
pub(crate) fn compare(cell: &GroupStats, base: &GroupStats) -> Comparison {
    let diff = stats::bootstrap_mean_diff(&cell.aucs, &base.aucs, BOOTSTRAP_RESAMPLES, CONFIDENCE, BOOTSTRAP_SEED);
    let mann_whitney = stats::mann_whitney(&cell.aucs, &base.aucs);
    Comparison {
        baseline: base.label.clone(),
        verdict: verdict(
            &base.label,
            cell.aucs.len(),
            base.aucs.len(),
            diff.as_ref(),
            mann_whitney.as_ref().map(|m| m.p),
        ),
        diff,
        mann_whitney,
    }
}

/// Compares every group but the baseline with the group labelled `baseline`; an error (a usage
/// error, exit 2) if no group has that label.
pub(crate) fn compare_all(stats: &mut [GroupStats], baseline: &str) -> Result<(), ToolError> {
    let Some(base) = stats.iter().find(|g| g.label == baseline).cloned() else {
        let labels: Vec<&str> = stats.iter().map(|g| g.label.as_str()).collect();
        return Err(ToolError::Usage(format!(
            "--baseline {baseline}: no group has that label (groups: {})",
            labels.join(", ")
        )));
    };
    for g in stats.iter_mut().filter(|g| g.label != baseline) {
        g.comparison = Some(compare(g, &base));
    }
    Ok(())
}

fn md_label(s: &str) -> String {
    s.replace('|', "\\|")
}

fn steps_text(v: f64) -> String {
    if v.is_finite() { format_steps(v) } else { "not by budget".to_string() }
}

/// `310k [240k–420k] (5/5)`, `not by budget (2/5)`; no range for a single run.
pub(crate) fn md_reach(s: Option<&Spread>, reached: usize) -> String {
    let Some(s) = s else { return "—".to_string() };
    if !s.median.is_finite() {
        return format!("not by budget ({reached}/{})", s.n);
    }
    if s.n == 1 {
        return format!("{} ({reached}/1)", steps_text(s.median));
    }
    format!("{} [{}–{}] ({reached}/{})", steps_text(s.median), steps_text(s.min), steps_text(s.max), s.n)
}

/// `0.80 [0.60–1.00]`, with `(k/n)` when only k of the n runs have a value.
fn md_spread(s: Option<&Spread>, runs: usize, digits: usize) -> String {
    let Some(s) = s else { return format!("— (0/{runs})") };
    let mut out = if s.n == 1 {
        format!("{:.digits$}", s.median)
    } else {
        format!("{:.digits$} [{:.digits$}–{:.digits$}]", s.median, s.min, s.max)
    };
    if s.n < runs {
        let _ = write!(out, " ({}/{runs})", s.n);
    }
    out
}

fn seeds_text(seeds: &[Option<u64>], sep: &str) -> String {
    let mut known: Vec<u64> = seeds.iter().flatten().copied().collect();
    known.sort_unstable();
    let mut parts: Vec<String> = known.iter().map(u64::to_string).collect();
    parts.extend(std::iter::repeat_n("?".to_string(), seeds.len() - known.len()));
    parts.join(sep)
}

fn budget_text(b: Option<(u64, u64)>) -> String {
    match b {
        None => "—".to_string(),
        Some((lo, hi)) if lo == hi => format_steps(lo as f64),
        Some((lo, hi)) => format!("{}–{}", format_steps(lo as f64), format_steps(hi as f64)),
    }
}

/// `10000` → `10,000`.
fn thousands(n: usize) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, ch) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(ch);
    }
    out
}

fn p_text(p: f64) -> String {
    if p < 0.001 { format!("{p:.1e}") } else { format!("{p:.3}") }
}

/// The table header row and its alignment row: `numeric` columns right-aligned, the others left.
fn md_header(cols: &[&str], numeric: &[usize]) -> String {
    let align: Vec<&str> = (0..cols.len()).map(|i| if numeric.contains(&i) { "---:" } else { "---" }).collect();
    format!("| {} |\n|{}|\n", cols.join(" | "), align.join("|"))
}

fn md_row(s: &mut String, cells: &[String]) {
    let _ = writeln!(s, "| {} |", cells.join(" | "));
}

/// Runs, seeds, budget and final success.
pub(crate) fn runs_table(stats: &[GroupStats]) -> String {
    let mut s =
        md_header(&["group", "runs", "seeds", "budget (env steps)", "final eval success (mean ± std)"], &[1, 3, 4]);
    for g in stats {
        md_row(
            &mut s,
            &[
                md_label(&g.label),
                g.runs.to_string(),
                seeds_text(&g.seeds, ", "),
                budget_text(g.budget),
                if g.final_mean.is_finite() {
                    format!("{:.3} ± {:.3}", g.final_mean, g.final_std)
                } else {
                    "—".to_string()
                },
            ],
        );
    }
    s
}

/// Env steps to 0.5 and 0.9, first and sustained.
pub(crate) fn steps_table(stats: &[GroupStats]) -> String {
    let mut s = md_header(
        &[
            "group",
            "first 0.5 (env steps)",
            "sustained 0.5 (env steps)",
            "first 0.9 (env steps)",
            "sustained 0.9 (env steps)",
        ],
        &[1, 2, 3, 4],
    );
    for g in stats {
        let mut cells = vec![md_label(&g.label)];
        for r in [&g.to_0_5, &g.to_0_9] {
            cells.push(md_reach(r.first.as_ref(), r.reached));
            cells.push(md_reach(r.sustained_spread.as_ref(), r.sustained));
        }
        md_row(&mut s, &cells);
    }
    s
}

/// Success at 25 %, 50 %, 100 % of the budget.
pub(crate) fn fraction_table(stats: &[GroupStats]) -> String {
    let mut s = md_header(&["group", "at 25 % of budget", "at 50 % of budget", "at 100 % of budget"], &[1, 2, 3]);
    for g in stats {
        let mut cells = vec![md_label(&g.label)];
        cells.extend(g.at_fraction.iter().map(|a| md_spread(a.as_ref(), g.runs, 2)));
        md_row(&mut s, &cells);
    }
    s
}

/// AUC and, with a baseline, the comparison.
pub(crate) fn auc_table(stats: &[GroupStats], baseline: Option<&str>) -> String {
    let mut cols = vec!["group", "AUC mean", "AUC median [min–max]"];
    let diff_col = baseline.map(|b| format!("Δ mean AUC vs {b} [95 % CI]"));
    if let Some(d) = &diff_col {
        cols.extend([d.as_str(), "Mann–Whitney p", "verdict"]);
    }
    let mut s = md_header(&cols, &[1, 2, 3, 4]);
    for g in stats {
        let mut cells = vec![
            md_label(&g.label),
            g.auc_mean.map_or_else(|| "—".to_string(), |m| format!("{m:.3}")),
            md_spread(g.auc.as_ref(), g.runs, 3),
        ];
        if baseline.is_some() {
            match &g.comparison {
                None => cells.extend(["(baseline)".to_string(), String::new(), String::new()]),
                Some(c) => {
                    cells.push(match (c.diff, mean_auc_diff(g, stats)) {
                        (Some(d), _) => format!("{:+.3} [{:+.3}, {:+.3}]", d.estimate, d.low, d.high),
                        (None, Some(m)) => format!("{m:+.3}"),
                        (None, None) => "—".to_string(),
                    });
                    cells.push(c.mann_whitney.map_or_else(|| "—".to_string(), |m| p_text(m.p)));
                    cells.push(c.verdict.clone());
                }
            }
        }
        md_row(&mut s, &cells);
    }
    s
}

/// The ranker's kept share.
pub(crate) fn ranker_table(stats: &[GroupStats]) -> String {
    let mut s = md_header(&["group", "relabels kept / proposed (median [min–max])"], &[1]);
    for g in stats {
        let cell = match (&g.kept_share, g.has_rank_columns) {
            (Some(k), _) => md_spread(Some(k), g.runs, 3),
            (None, true) => "— (nothing proposed)".to_string(),
            (None, false) => String::new(),
        };
        md_row(&mut s, &[md_label(&g.label), cell]);
    }
    s
}

/// The whole `summary.md`.
pub(crate) fn markdown(title: &str, stats: &[GroupStats], baseline: Option<&str>) -> String {
    let mut md = format!("# {title}\n\n");
    md.push_str(
        "Env steps are training env steps (evaluation episodes are not counted). Eval success: the share of an \
         epoch's `eval_episodes` deterministic evaluation episodes that succeeded; only complete evaluations count. \
         Each run's budget is `[budget] env_steps` of its config.toml, else the env steps of its last evaluation. \
         Figures over seeds are median [min–max] unless said otherwise.\n\n## Runs\n\n",
    );
    md.push_str(&runs_table(stats));
    let _ = write!(
        md,
        "\n## Env steps to an eval success level\n\nFirst: the first evaluation at or above the level; sustained: \
         the first epoch from which it stays at or above it for {SUSTAIN_EPOCHS} consecutive epochs. (k/n): k of \
         the n runs reached it. Runs that never reached a level count as \"not by the budget\" (+∞ in the median \
         and the range).\n\n"
    );
    md.push_str(&steps_table(stats));
    md.push_str(
        "\n## Eval success at a share of the budget\n\nThe success of the last complete evaluation at or before \
         25 %, 50 % and 100 % of each run's budget; (k/n) when only k of the n runs had evaluated by then.\n\n",
    );
    md.push_str(&fraction_table(stats));
    let _ = write!(
        md,
        "\n## Area under the eval curve\n\nPer run: the integral of the eval success over env steps from 0 to the \
         budget, divided by the budget (0 to 1); the success holds its last evaluated value until the next \
         evaluation and is 0 before the first."
    );
    match baseline {
        Some(b) => {
            let _ = write!(
                md,
                " Against {b}: the difference of mean AUC (group − {b}) with a {:.0} % percentile-bootstrap interval \
                 (each group's runs resampled with replacement: every resample enumerated exactly for the small \
                 groups of a grid, else {} random resamples with a fixed seed), and the \
                 two-sided Mann–Whitney U p-value of the per-run AUCs (exact for up to {MANN_WHITNEY_EXACT_MAX} \
                 runs pooled, else the normal approximation with tie correction). Better / worse: the interval \
                 excludes 0 and p < 0.05.\n\n",
                CONFIDENCE * 100.0,
                thousands(BOOTSTRAP_RESAMPLES)
            );
        }
        None => md.push_str(" (No --baseline: no comparison.)\n\n"),
    }
    md.push_str(&auc_table(stats, baseline));
    md.push_str(
        "\n## Ranker\n\nRelabels kept / proposed over each whole run (the sums of metrics.csv's `rank_kept` and \
         `rank_proposed`). Empty: metrics.csv has no such columns.\n\n",
    );
    md.push_str(&ranker_table(stats));
    md
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

/// The columns of `summary.csv`, in order (see [`summary_csv`]).
pub(crate) const CSV_COLUMNS: &[&str] = &[
    "group",
    "runs",
    "seeds",
    "budget_env_steps_min",
    "budget_env_steps_max",
    "final_mean",
    "final_std",
    "steps_to_0_5_mean",
    "reached_0_5",
    "steps_to_0_9_mean",
    "reached_0_9",
    "sustained_0_5_mean",
    "sustained_0_5",
    "sustained_0_9_mean",
    "sustained_0_9",
    "first_0_5_median",
    "first_0_5_min",
    "first_0_5_max",
    "sustained_0_5_median",
    "sustained_0_5_min",
    "sustained_0_5_max",
    "first_0_9_median",
    "first_0_9_min",
    "first_0_9_max",
    "sustained_0_9_median",
    "sustained_0_9_min",
    "sustained_0_9_max",
    "success_at_25_median",
    "success_at_25_min",
    "success_at_25_max",
    "success_at_25_n",
    "success_at_50_median",
    "success_at_50_min",
    "success_at_50_max",
    "success_at_50_n",
    "success_at_100_median",
    "success_at_100_min",
    "success_at_100_max",
    "success_at_100_n",
    "auc_mean",
    "auc_median",
    "auc_min",
    "auc_max",
    "baseline",
    "auc_diff_mean",
    "auc_diff_ci_low",
    "auc_diff_ci_high",
    "mann_whitney_u",
    "mann_whitney_p",
    "mann_whitney_exact",
    "verdict",
    "kept_share_median",
    "kept_share_min",
    "kept_share_max",
];

/// The group's mean AUC minus its baseline's (the bootstrap interval's estimate when there is
/// one; also when a side has too few runs for an interval). `None` without a comparison or AUCs.
fn mean_auc_diff(g: &GroupStats, stats: &[GroupStats]) -> Option<f64> {
    let c = g.comparison.as_ref()?;
    if let Some(d) = c.diff {
        return Some(d.estimate);
    }
    let base = stats.iter().find(|b| b.label == c.baseline)?;
    Some(g.auc_mean? - base.auc_mean?)
}

/// The summary as CSV, one row per group, the columns of [`CSV_COLUMNS`]. Env steps and success
/// are plain numbers; `inf` where the median or range of env steps is "not by the budget"; empty
/// where there is no value (no run reached a level for the `_mean` columns, no baseline, no
/// ranker columns). `seeds` is the run seeds separated by spaces (`?` for an unknown one).
pub(crate) fn summary_csv(stats: &[GroupStats]) -> String {
    let mut s = CSV_COLUMNS.join(",");
    s.push('\n');
    let spread3 = |v: Option<&Spread>| -> [String; 3] {
        v.map_or_else(Default::default, |x| [x.median, x.min, x.max].map(|y| format!("{y}")))
    };
    for g in stats {
        let mut f: Vec<String> = vec![
            csv_field(&g.label),
            g.runs.to_string(),
            seeds_text(&g.seeds, " "),
            g.budget.map(|b| b.0.to_string()).unwrap_or_default(),
            g.budget.map(|b| b.1.to_string()).unwrap_or_default(),
            format!("{}", g.final_mean),
            format!("{}", g.final_std),
        ];
        for r in [&g.to_0_5, &g.to_0_9] {
            f.extend([opt(r.mean_steps), r.reached.to_string()]);
        }
        for r in [&g.to_0_5, &g.to_0_9] {
            f.extend([opt(r.sustained_mean_steps), r.sustained.to_string()]);
        }
        for r in [&g.to_0_5, &g.to_0_9] {
            f.extend(spread3(r.first.as_ref()));
            f.extend(spread3(r.sustained_spread.as_ref()));
        }
        for a in &g.at_fraction {
            f.extend(spread3(a.as_ref()));
            f.push(a.map_or(0, |x| x.n).to_string());
        }
        f.push(opt(g.auc_mean));
        f.extend(spread3(g.auc.as_ref()));
        let c = g.comparison.as_ref();
        f.push(c.map(|c| csv_field(&c.baseline)).unwrap_or_default());
        let d = c.and_then(|c| c.diff);
        f.extend([opt(mean_auc_diff(g, stats)), opt(d.map(|d| d.low)), opt(d.map(|d| d.high))]);
        let m = c.and_then(|c| c.mann_whitney);
        f.extend([opt(m.map(|m| m.u)), opt(m.map(|m| m.p)), m.map(|m| m.exact.to_string()).unwrap_or_default()]);
        f.push(c.map(|c| csv_field(&c.verdict)).unwrap_or_default());
        f.extend(spread3(g.kept_share.as_ref()));
        s.push_str(&f.join(","));
        s.push('\n');
    }
    s
}

/// `erher-learner summarize`.
#[derive(Debug, Clone, clap::Args)]
pub struct SummarizeArgs {
    /// Folder for summary.md, summary.csv and comparison.png (+ .csv); created if missing.
    #[arg(long)]
    pub(crate) out: PathBuf,
    /// The group every other one is compared with (difference of mean AUC, Mann–Whitney, verdict),
    /// e.g. HER.
    #[arg(long, value_name = "LABEL")]
    pub(crate) baseline: Option<String>,
    #[command(flatten)]
    pub(crate) runs: RunSelection,
}

/// Runs `summarize`: the markdown (printed and written), the CSV and the comparison plot.
pub fn run_summarize(args: &SummarizeArgs) -> Result<(), ToolError> {
    let groups = collect_groups(&args.runs.labels, &args.runs.dirs)?;
    let mut stats: Vec<GroupStats> = groups.iter().map(group_stats).collect();
    if let Some(b) = &args.baseline {
        compare_all(&mut stats, b)?;
    }
    std::fs::create_dir_all(&args.out)
        .map_err(|e| ToolError::Output { path: args.out.clone(), msg: format!("cannot create folder: {e}") })?;
    let task = task_title(&groups);
    let labels: Vec<&str> = groups.iter().map(|g| g.label.as_str()).collect();
    let head = match &task {
        Some(t) => format!("{t}: {}", labels.join(" vs ")),
        None => labels.join(" vs "),
    };
    let md = markdown(&head, &stats, args.baseline.as_deref());
    write_file(&args.out.join("summary.md"), md.as_bytes())?;
    write_file(&args.out.join("summary.csv"), summary_csv(&stats).as_bytes())?;
    let png = args.out.join("comparison.png");
    plot::plot_groups(&groups, &png, args.runs.band.unwrap_or(SUMMARIZE_DEFAULT_BAND), task.as_deref())?;
    print!("{md}");
    println!(
        "wrote {}, {}, {} and {}",
        args.out.join("summary.md").display(),
        args.out.join("summary.csv").display(),
        png.display(),
        png.with_extension("csv").display()
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::run::curve::EvalPoint;
    use crate::tools::runs::{RankTotals, parse_metrics};
    use std::path::Path;

    fn run(points: &[(u64, f64)]) -> RunData {
        let points = points
            .iter()
            .enumerate()
            .map(|(i, &(env_steps, success))| EvalPoint { epoch: i as u64, env_steps, wall_secs: 0.0, success })
            .collect();
        RunData::from_points("x", points)
    }

    fn group(label: &str, runs: Vec<RunData>) -> Group {
        Group { label: label.into(), runs }
    }

    #[test]
    fn incomplete_evaluations_are_not_points_and_sustained_follows_the_curve_module() {
        let p = Path::new("r/metrics.csv");
        let text = "epoch,wall_secs,env_steps,eval_success,eval_complete\n0,1.5,100,0.2,true\n1,3,200,0.9,true\n\
                    2,4.5,300,0.95,true\n3,6,400,1.0,true\n4,7,500,0.4,false\n";
        let points = parse_metrics(text, p).expect("parses");
        assert_eq!(points.len(), 4, "the incomplete row is left out");
        assert_eq!(points[1], EvalPoint { epoch: 1, env_steps: 200, wall_secs: 3.0, success: 0.9 });
        let r = RunData::from_points("x", points);
        assert_eq!((r.steps_to(0.9), r.sustained_steps_to(0.9), r.final_success()), (Some(200), Some(200), Some(1.0)));
        let g = group_stats(&group("HER", vec![r.clone(), run(&[(100, 0.95)])]));
        assert_eq!((g.to_0_9.reached, g.to_0_9.sustained, g.to_0_9.sustained_mean_steps), (2, 1, Some(200.0)));
    }

    #[test]
    fn an_unreached_run_counts_as_infinity_in_the_median_and_the_range() {
        // To 0.5: 2000, 1000, never, 3000, never → median of {1000, 2000, 3000, ∞, ∞} = 3000.
        let runs = vec![
            run(&[(1000, 0.1), (2000, 0.5)]),
            run(&[(1000, 0.6)]),
            run(&[(1000, 0.1), (2000, 0.2)]),
            run(&[(1000, 0.1), (3000, 0.9)]),
            run(&[(1000, 0.4)]),
        ];
        let g = group_stats(&group("A", runs.clone()));
        let f = g.to_0_5.first.expect("runs");
        assert_eq!((f.median, f.min, f.max, g.to_0_5.reached), (3000.0, 1000.0, f64::INFINITY, 3));
        assert_eq!(md_reach(Some(&f), 3), "3k [1k–not by budget] (3/5)");
        assert_eq!(g.to_0_5.mean_steps, Some(2000.0), "the old column: mean over the runs that reached it");
        // To 0.9 only one of five: the median is not by the budget.
        let n = g.to_0_9.first.expect("runs");
        assert!(n.median.is_infinite());
        assert_eq!(md_reach(Some(&n), g.to_0_9.reached), "not by budget (1/5)");
        let all = group_stats(&group("B", runs[..2].to_vec()));
        assert_eq!(md_reach(all.to_0_5.first.as_ref(), all.to_0_5.reached), "1.5k [1k–2k] (2/2)");
        let csv = summary_csv(&[g]);
        let row: Vec<&str> = csv.lines().nth(1).expect("row").split(',').collect();
        let col = |name: &str| row[CSV_COLUMNS.iter().position(|c| *c == name).expect("column")];
        assert_eq!((col("first_0_5_median"), col("first_0_5_min"), col("first_0_5_max")), ("3000", "1000", "inf"));
        assert_eq!((col("first_0_9_median"), col("reached_0_9")), ("inf", "1"));
    }

    #[test]
    fn success_at_shares_of_the_budget_and_the_auc_per_group() {
        // Budgets are the last evaluations (no config): 4000 and 2000.
        let a = run(&[(1000, 0.2), (2000, 0.6), (3000, 1.0), (4000, 1.0)]);
        let b = run(&[(1000, 0.4), (2000, 0.8)]);
        let g = group_stats(&group("A", vec![a, b]));
        assert_eq!(g.budget, Some((2000, 4000)));
        // 25 %: a at 1000 → 0.2; b at 500 → none. 50 %: a 2000 → 0.6, b 1000 → 0.4.
        let [q, h, full] = g.at_fraction;
        let q = q.expect("a has one");
        assert_eq!((q.median, q.n), (0.2, 1));
        let h = h.expect("both");
        assert!((h.median - 0.5).abs() < 1e-12 && h.min == 0.4 && h.max == 0.6);
        let full = full.expect("both");
        assert!((full.median - 0.9).abs() < 1e-12 && full.min == 0.8 && full.max == 1.0);
        assert_eq!(md_spread(Some(&q), 2, 2), "0.20 (1/2)");
        // AUC a: (0.2 + 0.6 + 1.0)·1000/4000 = 0.45; b: 0.4·1000/2000 = 0.2.
        assert_eq!(g.aucs.len(), 2);
        assert!((g.aucs[0] - 0.45).abs() < 1e-12 && (g.aucs[1] - 0.2).abs() < 1e-12, "{:?}", g.aucs);
        assert!((g.auc_mean.expect("two") - 0.325).abs() < 1e-12);
    }

    #[test]
    fn small_formats() {
        assert_eq!(
            (thousands(10_000), thousands(999), thousands(1_234_567)),
            ("10,000".into(), "999".into(), "1,234,567".into())
        );
        assert_eq!((p_text(0.1), p_text(0.0004)), ("0.100".to_string(), "4.0e-4".to_string()));
        assert_eq!(seeds_text(&[Some(3), None, Some(1)], ", "), "1, 3, ?");
        assert_eq!((budget_text(Some((2000, 4000))), budget_text(None)), ("2k–4k".to_string(), "—".to_string()));
    }

    #[test]
    fn verdicts_follow_the_interval_and_one_seed_has_none() {
        let i = |low, high| Interval { estimate: 0.5 * (low + high), low, high };
        assert_eq!(verdict("HER", 5, 5, Some(&i(0.01, 0.2)), Some(0.008)), "better than HER");
        assert_eq!(verdict("HER", 5, 5, Some(&i(-0.3, -0.01)), Some(0.03)), "worse than HER");
        assert_eq!(
            verdict("HER", 5, 5, Some(&i(0.01, 0.2)), Some(0.31)),
            "not separable at n=5/5 seeds",
            "the rank test disagrees"
        );
        assert_eq!(verdict("HER", 5, 5, Some(&i(0.01, 0.2)), None), "not separable at n=5/5 seeds");
        assert_eq!(verdict("HER", 3, 5, Some(&i(-0.1, 0.2)), Some(0.01)), "not separable at n=3/5 seeds");
        assert_eq!(verdict("HER", 5, 5, Some(&i(0.0, 0.2)), Some(0.01)), "not separable at n=5/5 seeds", "0 is inside");
        assert_eq!(verdict("HER", 1, 5, None, None), "one seed: no interval");
        assert_eq!(verdict("HER", 5, 1, None, None), "one seed: no interval");
    }

    #[test]
    fn the_comparison_against_a_baseline_separates_clear_groups_only() {
        let curve = |s: f64| run(&[(1000, s), (2000, s)]);
        let her = group("HER", [0.1, 0.15, 0.2].map(curve).to_vec());
        let er = group("ER", [0.6, 0.7, 0.8, 0.9, 1.0].map(curve).to_vec());
        let same = group("same", [0.1, 0.15, 0.2].map(curve).to_vec());
        let one = group("one", vec![curve(0.9)]);
        let sep3 = group("sep3", [0.7, 0.8, 0.9].map(curve).to_vec());
        let mut stats: Vec<GroupStats> = [&her, &er, &same, &one, &sep3].map(group_stats).to_vec();
        compare_all(&mut stats, "HER").expect("HER is a group");
        assert!(stats[0].comparison.is_none(), "the baseline is not compared with itself");
        let c = stats[1].comparison.clone().expect("compared");
        let d = c.diff.expect("5 vs 3");
        // Constant curves: AUC = success (held from 1000 over a budget of 2000, so half of it).
        // HER 0.05, 0.075, 0.1 (mean 0.075); ER 0.3 … 0.5 (mean 0.4).
        assert!((d.estimate - 0.325).abs() < 1e-12 && d.low > 0.0, "{d:?}");
        // Separated 5 vs 3: exact p = 2/56.
        assert!(c.mann_whitney.is_some_and(|m| m.exact && (m.p - 2.0 / 56.0).abs() < 1e-12), "{c:?}");
        assert_eq!(c.verdict, "better than HER");
        // Separated 3 vs 3: the interval excludes 0, but the exact p = 2/20 cannot reach 0.05.
        let c3 = stats[4].comparison.clone().expect("compared");
        assert!(c3.diff.is_some_and(|d| d.low > 0.0), "{c3:?}");
        assert!(c3.mann_whitney.is_some_and(|m| (m.p - 0.1).abs() < 1e-12), "{c3:?}");
        assert_eq!(c3.verdict, "not separable at n=3/3 seeds");
        let s = stats[2].comparison.clone().expect("compared");
        assert!(s.diff.is_some_and(|d| d.low < 0.0 && d.high > 0.0), "{s:?}");
        assert_eq!(s.verdict, "not separable at n=3/3 seeds");
        assert_eq!(stats[3].comparison.as_ref().map(|c| c.verdict.as_str()), Some("one seed: no interval"));
        // One seed: no interval, but the difference of means in both tables (0.45 − 0.075).
        let md = auc_table(&stats, Some("HER"));
        assert!(md.contains("| one | 0.450 | 0.450 | +0.375 |"), "{md}");
        let csv = summary_csv(&stats);
        let col = CSV_COLUMNS.iter().position(|c| *c == "auc_diff_mean").expect("column");
        let row = csv.lines().find(|l| l.starts_with("one,")).expect("row of `one`");
        let diff: f64 = row.split(',').nth(col).expect("field").parse().expect("a number");
        assert!((diff - 0.375).abs() < 1e-12, "{row}");
        assert!(md.contains("| ER | 0.400 | 0.400 [0.300–0.500] | +0.325 ["), "{md}");
        assert!(md.contains("| 0.036 | better than HER |") && md.contains("| HER | 0.075 |"), "{md}");
        assert!(md.contains("(baseline)"), "{md}");
        let e = compare_all(&mut stats, "HRE").expect_err("no such group").to_string();
        assert!(e.contains("--baseline HRE") && e.contains("HER, ER, same, one, sep3"), "{e}");
    }

    #[test]
    fn the_kept_share_is_a_median_over_runs_and_empty_without_columns() {
        let with = |p, k| RunData { rank: Some(RankTotals { proposed: p, kept: k }), ..run(&[(1000, 0.5)]) };
        let g = group_stats(&group("ER", vec![with(100, 50), with(100, 80), with(200, 140)]));
        let k = g.kept_share.expect("shares");
        assert!((k.median - 0.7).abs() < 1e-12 && (k.min - 0.5).abs() < 1e-12 && (k.max - 0.8).abs() < 1e-12);
        assert!(ranker_table(&[g]).contains("| ER | 0.700 [0.500–0.800] |"));
        let her = group_stats(&group("HER", vec![with(0, 0)]));
        assert!(her.kept_share.is_none() && ranker_table(&[her]).contains("| HER | — (nothing proposed) |"));
        let old = group_stats(&group("old", vec![run(&[(1000, 0.5)])]));
        assert!(ranker_table(&[old]).contains("| old |  |"));
    }

    #[test]
    fn an_empty_group_gives_empty_statistics_not_a_panic() {
        let g = group_stats(&group("none", vec![]));
        assert!(g.auc.is_none() && g.to_0_5.first.is_none() && g.budget.is_none() && g.final_mean.is_nan());
        let md = markdown("t", std::slice::from_ref(&g), None);
        assert!(md.contains("| none | 0 |"), "{md}");
        assert_eq!(summary_csv(&[g]).lines().nth(1).map(|l| l.split(',').count()), Some(CSV_COLUMNS.len()));
    }
}
