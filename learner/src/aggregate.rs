//! Aggregation over seeds: reading run folders, grouping them, the mean curve and the summary table.
//!
//! A run folder (see [`crate::rundir`]) contributes its `metrics.csv` (the `epoch`, `env_steps`,
//! `wall_secs`, `eval_success` and `eval_complete` columns; rows whose evaluation is incomplete
//! are left out, as in the run's own summary) and, for grouping, its `config.toml` or
//! `summary.json`. Levels reached are read off the curve with the definitions of [`crate::curve`]. Groups are
//! either given explicitly (`--label NAME=DIR1,DIR2`) or formed from the ranking rule and
//! threshold of each run, labelled in the paper's legend style (`HER`, `ER_HER 0.3`).
//!
//! Curves of a group are put on a common grid (the union of the runs' evaluation steps) by a
//! step-wise hold: at grid step x a run contributes its last evaluation at or before x. A run
//! contributes from its first evaluation on (so `n_runs` can be smaller at the start of the grid)
//! and, once it has ended (budget used up, or target success reached), holds its final value.
//! Standard deviations are population ones (ddof 0), as numpy's default.
//!
//! `erher-learner summarize` ([`run_summarize`]) writes `summary.md`, `summary.csv` and
//! `comparison.png` (+ `.csv`, via [`crate::plot`]).

use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use erher_common::TaskId;
use erher_common::config::{Config, RankRule};

use crate::curve::{EvalPoint, SUSTAIN_EPOCHS, first_at_or_above, sustained_at_or_above};
use crate::plot::{self, Band};

/// A problem with the tools' inputs or outputs; every message names the file (and line).
#[derive(Debug, thiserror::Error)]
pub enum ToolError {
    #[error("{path}: {msg}")]
    Input { path: PathBuf, msg: String },
    #[error("{path}:{line}: {msg}")]
    Row { path: PathBuf, line: usize, msg: String },
    #[error("{path}: {msg}")]
    Output { path: PathBuf, msg: String },
    #[error("{0}")]
    Usage(String),
}

fn input(path: &Path, msg: impl Into<String>) -> ToolError {
    ToolError::Input { path: path.to_path_buf(), msg: msg.into() }
}

/// One `--label NAME=DIR1,DIR2,...` flag.
#[derive(Debug, Clone, PartialEq)]
pub struct LabelArg {
    pub name: String,
    pub dirs: Vec<PathBuf>,
}

impl std::str::FromStr for LabelArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        let (name, dirs) = s.split_once('=').ok_or_else(|| format!("`{s}`: expected NAME=DIR1,DIR2,..."))?;
        let name = name.trim();
        if name.is_empty() {
            return Err(format!("`{s}`: the group name before `=` is empty"));
        }
        let dirs: Vec<PathBuf> = dirs.split(',').filter(|d| !d.trim().is_empty()).map(PathBuf::from).collect();
        if dirs.is_empty() {
            return Err(format!("`{s}`: no run folder after `=`"));
        }
        Ok(LabelArg { name: name.to_string(), dirs })
    }
}

/// What a run was: read from `config.toml`, else `summary.json`.
#[derive(Debug, Clone, PartialEq)]
pub struct RunMeta {
    pub task: Option<String>,
    pub rule: RankRule,
    /// Threshold at the start of the run (`None` for plain HER).
    pub threshold: Option<f64>,
    /// A short description of a threshold schedule, if the run used one.
    pub schedule: Option<String>,
    pub seed: Option<u64>,
}

impl RunMeta {
    /// The paper's legend style: `HER`, `ER_HER 0.3`, with the rule noted when it is not the paper's.
    pub fn label(&self) -> String {
        let Some(t) = self.threshold else { return "HER".to_string() };
        let mut s = match &self.schedule {
            Some(sch) => format!("ER_HER {sch}"),
            None => format!("ER_HER {t}"),
        };
        if self.rule == RankRule::ReleasedCode {
            s.push_str(" (released-code)");
        }
        s
    }

    fn sort_key(&self) -> (u8, f64, String) {
        let rule = match (self.threshold, self.rule) {
            (None, _) | (_, RankRule::None) => 0,
            (_, RankRule::Paper) => 1,
            (_, RankRule::ReleasedCode) => 2,
        };
        (rule, self.threshold.unwrap_or(0.0), self.schedule.clone().unwrap_or_default())
    }
}

/// One run folder's evaluation curve and metadata.
#[derive(Debug, Clone, PartialEq)]
pub struct RunData {
    pub dir: PathBuf,
    pub meta: Option<RunMeta>,
    /// Every complete evaluation, in epoch order.
    pub points: Vec<EvalPoint>,
}

impl RunData {
    /// Env steps at the first evaluation with success ≥ `level`.
    pub fn steps_to(&self, level: f64) -> Option<u64> {
        first_at_or_above(&self.points, level).map(|p| p.env_steps)
    }

    /// Env steps at the first epoch from which success stays ≥ `level` (see [`crate::curve`]).
    pub fn sustained_steps_to(&self, level: f64) -> Option<u64> {
        sustained_at_or_above(&self.points, level, SUSTAIN_EPOCHS).map(|p| p.env_steps)
    }

    /// The last evaluation's success.
    pub fn final_success(&self) -> Option<f64> {
        self.points.last().map(|p| p.success)
    }
}

/// Runs plotted and summarized together.
#[derive(Debug, Clone, PartialEq)]
pub struct Group {
    pub label: String,
    pub runs: Vec<RunData>,
}

impl Group {
    /// Task names of the group's runs (deduplicated, in order).
    pub fn tasks(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for t in self.runs.iter().filter_map(|r| r.meta.as_ref().and_then(|m| m.task.clone())) {
            if !v.contains(&t) {
                v.push(t);
            }
        }
        v
    }
}

/// Reads `metrics.csv` of `dir`: its complete evaluations.
pub fn read_metrics(dir: &Path) -> Result<Vec<EvalPoint>, ToolError> {
    if !dir.is_dir() {
        return Err(input(dir, "no such run folder"));
    }
    let path = dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| input(&path, format!("cannot read: {e}")))?;
    parse_metrics(&text, &path)
}

/// Parses the text of a `metrics.csv` into its complete evaluations (in epoch order); errors name
/// `path` and the 1-based line. `env_steps` and `eval_success` are required; `epoch` (default:
/// the row's position), `wall_secs` (default 0) and `eval_complete` (default: complete, as in
/// files written before it existed) are read when present.
pub fn parse_metrics(text: &str, path: &Path) -> Result<Vec<EvalPoint>, ToolError> {
    let row_err = |line: usize, msg: String| ToolError::Row { path: path.to_path_buf(), line, msg };
    let mut lines = text.lines().enumerate().map(|(i, l)| (i + 1, l.trim_end_matches('\r')));
    let (_, header) = lines.next().ok_or_else(|| row_err(1, "empty file: no CSV header".to_string()))?;
    let cols: Vec<&str> = header.split(',').map(str::trim).collect();
    let find = |name: &str| {
        cols.iter().position(|c| *c == name).ok_or_else(|| row_err(1, format!("header has no `{name}` column")))
    };
    let (i_steps, i_succ) = (find("env_steps")?, find("eval_success")?);
    let optional = |name: &str| cols.iter().position(|c| *c == name);
    let (i_epoch, i_wall, i_complete) = (optional("epoch"), optional("wall_secs"), optional("eval_complete"));
    let mut points = Vec::new();
    for (row, (n, line)) in lines.filter(|(_, l)| !l.trim().is_empty()).enumerate() {
        let fields: Vec<&str> = line.split(',').map(str::trim).collect();
        if fields.len() != cols.len() {
            return Err(row_err(n, format!("expected {} fields, found {}", cols.len(), fields.len())));
        }
        let steps: u64 = fields[i_steps]
            .parse()
            .map_err(|_| row_err(n, format!("env_steps `{}` is not a non-negative integer", fields[i_steps])))?;
        let epoch: u64 = match i_epoch {
            Some(i) => fields[i].parse().map_err(|_| row_err(n, format!("epoch `{}` is not an integer", fields[i])))?,
            None => row as u64,
        };
        let wall_secs: f64 = match i_wall {
            Some(i) => fields[i]
                .parse()
                .ok()
                .filter(|w: &f64| w.is_finite())
                .ok_or_else(|| row_err(n, format!("wall_secs `{}` is not a number", fields[i])))?,
            None => 0.0,
        };
        let complete = match i_complete.map(|i| fields[i]) {
            None | Some("true") => true,
            Some("false") => false,
            Some(other) => return Err(row_err(n, format!("eval_complete `{other}` is not true or false"))),
        };
        let s = fields[i_succ];
        if s.is_empty() || !complete {
            continue;
        }
        let v: f64 = s.parse().map_err(|_| row_err(n, format!("eval_success `{s}` is not a number")))?;
        if !(0.0..=1.0).contains(&v) {
            return Err(row_err(n, format!("eval_success {v} is not in [0, 1]")));
        }
        points.push(EvalPoint { epoch, env_steps: steps, wall_secs, success: v });
    }
    points.sort_by_key(|p| p.epoch);
    Ok(points)
}

/// Reads what a run was from `config.toml`, else `summary.json`; `None` if neither exists.
pub fn read_meta(dir: &Path) -> Result<Option<RunMeta>, ToolError> {
    let cfg_path = dir.join("config.toml");
    if cfg_path.is_file() {
        let text = std::fs::read_to_string(&cfg_path).map_err(|e| input(&cfg_path, format!("cannot read: {e}")))?;
        let cfg = Config::from_toml_str(&text, &cfg_path.display().to_string())
            .map_err(|e| ToolError::Usage(e.to_string()))?;
        let rule = cfg.effective_rule();
        let schedule = cfg
            .her
            .schedule
            .as_ref()
            .filter(|_| rule != RankRule::None)
            .map(|s| format!("{}→{} ({:?})", s.start, s.end, s.kind).to_lowercase());
        return Ok(Some(RunMeta {
            task: Some(cfg.task.to_string()),
            rule,
            threshold: cfg.threshold_at(0),
            schedule,
            seed: Some(cfg.seed),
        }));
    }
    let sum_path = dir.join("summary.json");
    if sum_path.is_file() {
        let text = std::fs::read_to_string(&sum_path).map_err(|e| input(&sum_path, format!("cannot read: {e}")))?;
        let v: serde_json::Value =
            serde_json::from_str(&text).map_err(|e| input(&sum_path, format!("malformed JSON: {e}")))?;
        let rule = match v.get("rule").and_then(|r| r.as_str()).unwrap_or("None") {
            "Paper" | "paper" => RankRule::Paper,
            "ReleasedCode" | "released-code" => RankRule::ReleasedCode,
            _ => RankRule::None,
        };
        let threshold = v.get("threshold").and_then(serde_json::Value::as_f64).filter(|_| rule != RankRule::None);
        return Ok(Some(RunMeta {
            task: v.get("task").and_then(|t| t.as_str()).map(str::to_string),
            rule: if threshold.is_none() { RankRule::None } else { rule },
            threshold,
            schedule: None,
            seed: v.get("seed").and_then(serde_json::Value::as_u64),
        }));
    }
    Ok(None)
}

/// Reads one run folder.
pub fn read_run(dir: &Path) -> Result<RunData, ToolError> {
    let points = read_metrics(dir)?;
    if points.is_empty() {
        return Err(input(&dir.join("metrics.csv"), "no row with an eval_success value yet"));
    }
    Ok(RunData { dir: dir.to_path_buf(), meta: read_meta(dir)?, points })
}

/// The groups to plot or summarize: explicit `labels` first (in order), then `dirs` grouped by
/// (rule, threshold): HER first, then thresholds in increasing order.
pub fn collect_groups(labels: &[LabelArg], dirs: &[PathBuf]) -> Result<Vec<Group>, ToolError> {
    if labels.is_empty() && dirs.is_empty() {
        return Err(ToolError::Usage("no run folders given (pass DIR... or --label NAME=DIR1,DIR2)".to_string()));
    }
    let mut groups = Vec::new();
    for l in labels {
        if groups.iter().any(|g: &Group| g.label == l.name) {
            return Err(ToolError::Usage(format!("--label {}: the group name is used twice", l.name)));
        }
        let runs = l.dirs.iter().map(|d| read_run(d)).collect::<Result<Vec<_>, _>>()?;
        groups.push(Group { label: l.name.clone(), runs });
    }
    let mut auto: Vec<(RunMeta, Group)> = Vec::new();
    for d in dirs {
        let run = read_run(d)?;
        let meta = run.meta.clone().ok_or_else(|| {
            input(d, "has neither config.toml nor summary.json to group it by; use --label NAME=DIRS")
        })?;
        let label = meta.label();
        match auto.iter_mut().find(|(_, g)| g.label == label) {
            Some((_, g)) => g.runs.push(run),
            None => auto.push((meta, Group { label, runs: vec![run] })),
        }
    }
    auto.sort_by(|a, b| {
        let (ka, kb) = (a.0.sort_key(), b.0.sort_key());
        ka.0.cmp(&kb.0).then(ka.1.total_cmp(&kb.1)).then(ka.2.cmp(&kb.2))
    });
    for (_, g) in auto {
        if groups.iter().any(|e: &Group| e.label == g.label) {
            return Err(ToolError::Usage(format!("group `{}` is both a --label and a grouped run", g.label)));
        }
        groups.push(g);
    }
    Ok(groups)
}

/// The figure title for a set of groups: the task's gym id when the runs agree on one.
pub fn task_title(groups: &[Group]) -> Option<String> {
    let mut tasks: Vec<String> = Vec::new();
    for t in groups.iter().flat_map(Group::tasks) {
        if !tasks.contains(&t) {
            tasks.push(t);
        }
    }
    let pretty: Vec<String> = tasks
        .iter()
        .map(|t| t.parse::<TaskId>().map_or_else(|_| t.clone(), |id| id.spec().gym_id.to_string()))
        .collect();
    (!pretty.is_empty()).then(|| pretty.join(", "))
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

/// The group's curve on the union of its runs' evaluation steps (step-wise hold, see the module
/// docs).
pub fn aggregate_curve(runs: &[RunData]) -> Vec<CurvePoint> {
    let mut grid: Vec<u64> = runs.iter().flat_map(|r| r.points.iter().map(|p| p.env_steps)).collect();
    grid.sort_unstable();
    grid.dedup();
    let mut out = Vec::with_capacity(grid.len());
    let mut vals = Vec::with_capacity(runs.len());
    for &x in &grid {
        vals.clear();
        for r in runs {
            let i = r.points.partition_point(|p| p.env_steps <= x);
            if i > 0 {
                vals.push(r.points[i - 1].success);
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

/// Quotes a CSV field if it needs it.
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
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

/// Writes `bytes` atomically (see [`crate::rundir::write_atomic`]).
pub fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ToolError> {
    crate::rundir::write_atomic(path, bytes)
        .map_err(|e| ToolError::Output { path: path.to_path_buf(), msg: format!("{e:#}") })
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

/// The runs `plot` and `summarize` read, how they are grouped, and the band drawn per group.
#[derive(Debug, Clone, clap::Args)]
pub struct RunSelection {
    /// An explicit group: NAME=DIR1,DIR2,... (repeatable). Without it, runs are grouped by rule
    /// and threshold (`HER`, `ER_HER 0.3`).
    #[arg(long = "label", value_name = "NAME=DIRS")]
    pub labels: Vec<LabelArg>,
    /// The band drawn around the mean.
    #[arg(long, value_enum, default_value_t = Band::MinMax)]
    pub band: Band,
    /// Run folders (each with metrics.csv and config.toml or summary.json).
    pub dirs: Vec<PathBuf>,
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

    fn run(points: &[(u64, f64)]) -> RunData {
        let points = points
            .iter()
            .enumerate()
            .map(|(i, &(env_steps, success))| EvalPoint { epoch: i as u64, env_steps, wall_secs: 0.0, success })
            .collect();
        RunData { dir: PathBuf::from("x"), meta: None, points }
    }

    #[test]
    fn curve_holds_the_last_value() {
        let a = run(&[(1000, 0.2), (2000, 0.6), (3000, 1.0)]);
        let b = run(&[(1500, 0.4), (3000, 0.8), (4000, 0.7)]);
        let c = aggregate_curve(&[a, b]);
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

    #[test]
    fn malformed_rows_name_the_line() {
        let p = Path::new("r/metrics.csv");
        let e = parse_metrics("env_steps,eval_success\n10,0.5\n20\n", p).err().map(|e| e.to_string());
        assert_eq!(e.as_deref(), Some("r/metrics.csv:3: expected 2 fields, found 1"));
        let e = parse_metrics("env_steps,eval_success\n10,abc\n", p).err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.starts_with("r/metrics.csv:2: ")));
        let e = parse_metrics("epoch,eval_success\n", p).err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains(":1: header has no `env_steps`")));
        let ok = parse_metrics("env_steps,eval_success\n20,\n10,0.5\n", p).ok();
        assert_eq!(ok, Some(vec![EvalPoint { epoch: 1, env_steps: 10, wall_secs: 0.0, success: 0.5 }]));
        let e = parse_metrics("env_steps,eval_success,eval_complete\n10,0.5,maybe\n", p).err().map(|e| e.to_string());
        assert!(e.is_some_and(|e| e.contains(":2: eval_complete `maybe`")));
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

    #[test]
    fn labels_follow_the_paper_legend() {
        let m = RunMeta { task: None, rule: RankRule::Paper, threshold: Some(0.3), schedule: None, seed: None };
        assert_eq!(m.label(), "ER_HER 0.3");
        let m = RunMeta { rule: RankRule::None, threshold: None, ..m };
        assert_eq!(m.label(), "HER");
        assert!("A=x,y".parse::<LabelArg>().is_ok_and(|l| l.dirs.len() == 2));
        assert!("=x".parse::<LabelArg>().is_err() && "A=".parse::<LabelArg>().is_err());
    }
}
