//! `erher-learner summarize`: per group of runs (see [`crate::runs`]), the final success and the
//! env steps to 0.5 / 0.9 (first and sustained, see [`crate::curve`]), as `summary.md`,
//! `summary.csv` and `comparison.png` (+ `.csv`, via [`crate::plot`]).

use std::fmt::Write as _;
use std::path::PathBuf;

use crate::curve::{SUSTAIN_EPOCHS, mean_std};
use crate::plot;
use crate::runs::{Group, RunData, RunSelection, ToolError, collect_groups, csv_field, task_title, write_file};

/// How many runs of a group reached a success level, and how fast.
#[derive(Debug, Clone, PartialEq)]
pub struct Reach {
    pub level: f64,
    /// Mean env steps over the runs that reached the level (first evaluation at or above it).
    pub mean_steps: Option<f64>,
    pub reached: usize,
    /// The same for the sustained definition (see [`crate::curve`]).
    pub sustained_mean_steps: Option<f64>,
    pub sustained: usize,
    pub runs: usize,
}

/// One row of the summary table.
#[derive(Debug, Clone, PartialEq)]
pub struct GroupStats {
    pub label: String,
    pub runs: usize,
    pub final_mean: f64,
    pub final_std: f64,
    pub to_0_5: Reach,
    pub to_0_9: Reach,
}

fn reach(runs: &[RunData], level: f64) -> Reach {
    let steps: Vec<f64> = runs.iter().filter_map(|r| r.steps_to(level)).map(|s| s as f64).collect();
    let sus: Vec<f64> = runs.iter().filter_map(|r| r.sustained_steps_to(level)).map(|s| s as f64).collect();
    Reach {
        level,
        mean_steps: mean_std(&steps).map(|m| m.0),
        reached: steps.len(),
        sustained_mean_steps: mean_std(&sus).map(|m| m.0),
        sustained: sus.len(),
        runs: runs.len(),
    }
}

/// The summary of one group.
pub fn group_stats(g: &Group) -> GroupStats {
    let finals: Vec<f64> = g.runs.iter().filter_map(RunData::final_success).collect();
    let (final_mean, final_std) = mean_std(&finals).unwrap_or((f64::NAN, f64::NAN));
    GroupStats {
        label: g.label.clone(),
        runs: g.runs.len(),
        final_mean,
        final_std,
        to_0_5: reach(&g.runs, 0.5),
        to_0_9: reach(&g.runs, 0.9),
    }
}

fn md_reach(mean: Option<f64>, reached: usize, runs: usize) -> String {
    match mean {
        Some(m) => format!("{m:.0} ({reached}/{runs})"),
        None => format!("— (0/{runs})"),
    }
}

/// The summary as a markdown table.
pub fn markdown_table(stats: &[GroupStats]) -> String {
    let mut s = String::from(
        "| group | runs | final eval success (mean ± std) | env steps to 0.5 (mean, reached) | env steps to 0.9 (mean, reached) | 0.9 sustained (mean, reached) |\n\
         |---|---:|---:|---:|---:|---:|\n",
    );
    for g in stats {
        let (h, m) = (&g.to_0_5, &g.to_0_9);
        let _ = writeln!(
            s,
            "| {} | {} | {:.3} ± {:.3} | {} | {} | {} |",
            g.label.replace('|', "\\|"),
            g.runs,
            g.final_mean,
            g.final_std,
            md_reach(h.mean_steps, h.reached, h.runs),
            md_reach(m.mean_steps, m.reached, m.runs),
            md_reach(m.sustained_mean_steps, m.sustained, m.runs)
        );
    }
    s
}

fn opt(v: Option<f64>) -> String {
    v.map(|x| format!("{x}")).unwrap_or_default()
}

/// The summary as CSV (empty cells where no run reached a level).
pub fn summary_csv(stats: &[GroupStats]) -> String {
    let mut s = String::from(
        "group,runs,final_mean,final_std,steps_to_0_5_mean,reached_0_5,steps_to_0_9_mean,reached_0_9,\
         sustained_0_5_mean,sustained_0_5,sustained_0_9_mean,sustained_0_9\n",
    );
    for g in stats {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{},{},{},{},{},{}",
            csv_field(&g.label),
            g.runs,
            g.final_mean,
            g.final_std,
            opt(g.to_0_5.mean_steps),
            g.to_0_5.reached,
            opt(g.to_0_9.mean_steps),
            g.to_0_9.reached,
            opt(g.to_0_5.sustained_mean_steps),
            g.to_0_5.sustained,
            opt(g.to_0_9.sustained_mean_steps),
            g.to_0_9.sustained
        );
    }
    s
}

/// `erher-learner summarize`.
#[derive(Debug, Clone, clap::Args)]
pub struct SummarizeArgs {
    /// Folder for summary.md, summary.csv and comparison.png (+ .csv); created if missing.
    #[arg(long)]
    pub out: PathBuf,
    #[command(flatten)]
    pub runs: RunSelection,
}

/// Runs `summarize`: table (printed and written) and the comparison plot.
pub fn run_summarize(args: &SummarizeArgs) -> Result<(), ToolError> {
    let groups = collect_groups(&args.runs.labels, &args.runs.dirs)?;
    std::fs::create_dir_all(&args.out)
        .map_err(|e| ToolError::Output { path: args.out.clone(), msg: format!("cannot create folder: {e}") })?;
    let stats: Vec<GroupStats> = groups.iter().map(group_stats).collect();
    let title = task_title(&groups);
    let table = markdown_table(&stats);
    let md = format!(
        "# {}\n\nFinal eval success: last complete evaluation of each run, mean ± population std over runs. Env \
         steps to a level: first evaluation at or above it; sustained: first epoch from which it stays at or above \
         it for {SUSTAIN_EPOCHS} consecutive epochs; each a mean over the runs that reached it (reached/runs).\n\n{table}",
        title.as_deref().unwrap_or("Summary")
    );
    write_file(&args.out.join("summary.md"), md.as_bytes())?;
    write_file(&args.out.join("summary.csv"), summary_csv(&stats).as_bytes())?;
    let png = args.out.join("comparison.png");
    plot::plot_groups(&groups, &png, args.runs.band, title.as_deref())?;
    print!("{table}");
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
    use crate::curve::EvalPoint;
    use crate::runs::parse_metrics;
    use std::path::Path;

    fn run(points: &[(u64, f64)]) -> RunData {
        let points = points
            .iter()
            .enumerate()
            .map(|(i, &(env_steps, success))| EvalPoint { epoch: i as u64, env_steps, wall_secs: 0.0, success })
            .collect();
        RunData { dir: PathBuf::from("x"), meta: None, points }
    }

    #[test]
    fn incomplete_evaluations_are_not_points_and_sustained_follows_the_curve_module() {
        let p = Path::new("r/metrics.csv");
        let text = "epoch,wall_secs,env_steps,eval_success,eval_complete\n0,1.5,100,0.2,true\n1,3,200,0.9,true\n\
                    2,4.5,300,0.95,true\n3,6,400,1.0,true\n4,7,500,0.4,false\n";
        let points = parse_metrics(text, p).expect("parses");
        assert_eq!(points.len(), 4, "the incomplete row is left out");
        assert_eq!(points[1], EvalPoint { epoch: 1, env_steps: 200, wall_secs: 3.0, success: 0.9 });
        let r = RunData { dir: PathBuf::from("x"), meta: None, points };
        assert_eq!((r.steps_to(0.9), r.sustained_steps_to(0.9), r.final_success()), (Some(200), Some(200), Some(1.0)));
        let g = group_stats(&Group { label: "HER".into(), runs: vec![r.clone(), run(&[(100, 0.95)])] });
        assert_eq!((g.to_0_9.reached, g.to_0_9.sustained, g.to_0_9.sustained_mean_steps), (2, 1, Some(200.0)));
    }
}
