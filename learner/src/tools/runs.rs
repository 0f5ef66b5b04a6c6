//! Run folders as the tools read them: what a run was (`config.toml` or `summary.json`: task,
//! rule, threshold, seed, env-steps budget), its complete evaluations and the ranker's relabel
//! counts (`metrics.csv`), and the groups `plot`, `summarize` and `race-report` compare (explicit
//! `--label NAME=DIRS`, or by rule and threshold in the paper's legend style: `HER`,
//! `ER_HER 0.3`). A folder given twice is an error (it would count as two seeds).

use std::path::{Path, PathBuf};

use erher_common::TaskId;
use erher_common::config::{Config, RankRule};

use crate::run::curve::{Band, EvalPoint, SUSTAIN_EPOCHS, first_at_or_above, sustained_at_or_above};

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
pub(crate) struct LabelArg {
    pub(crate) name: String,
    pub(crate) dirs: Vec<PathBuf>,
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
pub(crate) struct RunMeta {
    pub(crate) task: Option<String>,
    pub(crate) rule: RankRule,
    /// Threshold at the start of the run (`None` for plain HER).
    pub(crate) threshold: Option<f64>,
    /// A short description of a threshold schedule, if the run used one.
    pub(crate) schedule: Option<String>,
    pub(crate) seed: Option<u64>,
    /// `[budget] env_steps` of the run's `config.toml` (`None` from a `summary.json`).
    pub(crate) budget_env_steps: Option<u64>,
}

impl RunMeta {
    /// The paper's legend style: `HER`, `ER_HER 0.3`, with the rule noted when it is not the paper's.
    pub(crate) fn label(&self) -> String {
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

/// The ranker's relabel counts of a whole run: the sums of `metrics.csv`'s per-epoch
/// `rank_proposed` and `rank_kept`.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub(crate) struct RankTotals {
    pub(crate) proposed: u64,
    pub(crate) kept: u64,
}

impl RankTotals {
    /// Kept / proposed; `None` when nothing was proposed (plain HER ranks nothing).
    pub(crate) fn kept_share(self) -> Option<f64> {
        (self.proposed > 0).then(|| self.kept as f64 / self.proposed as f64)
    }
}

/// What the tools read of a `metrics.csv`.
#[derive(Debug, Clone, Default, PartialEq)]
pub(crate) struct MetricsTable {
    /// Every complete evaluation, in epoch order.
    pub(crate) points: Vec<EvalPoint>,
    /// `eval_episodes` of the complete evaluations when they all agree.
    pub(crate) eval_episodes: Option<u64>,
    /// Relabel counts, when the file has `rank_proposed` and `rank_kept` columns.
    pub(crate) rank: Option<RankTotals>,
}

/// One run folder's evaluation curve and metadata.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RunData {
    pub(crate) dir: PathBuf,
    pub(crate) meta: Option<RunMeta>,
    /// Every complete evaluation, in epoch order.
    pub(crate) points: Vec<EvalPoint>,
    /// Deterministic episodes per evaluation, when every complete row says the same.
    pub(crate) eval_episodes: Option<u64>,
    /// The ranker's counts over the whole run, if `metrics.csv` has them.
    pub(crate) rank: Option<RankTotals>,
}

impl RunData {
    #[cfg(test)]
    /// A run read from nothing but its points (no metadata, counts or episode count).
    pub(crate) fn from_points(dir: impl Into<PathBuf>, points: Vec<EvalPoint>) -> Self {
        RunData { dir: dir.into(), meta: None, points, eval_episodes: None, rank: None }
    }

    /// The run's env-steps budget: `[budget] env_steps` of its `config.toml`, else the env steps
    /// of its last complete evaluation (`None` without either).
    pub(crate) fn budget(&self) -> Option<u64> {
        self.meta.as_ref().and_then(|m| m.budget_env_steps).or_else(|| self.points.last().map(|p| p.env_steps))
    }

    /// The run's seed, if its config or summary says it.
    pub(crate) fn seed(&self) -> Option<u64> {
        self.meta.as_ref().and_then(|m| m.seed)
    }

    /// Env steps at the first evaluation with success ≥ `level`.
    pub(crate) fn steps_to(&self, level: f64) -> Option<u64> {
        first_at_or_above(&self.points, level).map(|p| p.env_steps)
    }

    /// Env steps at the first epoch from which success stays ≥ `level` (see [`crate::run::curve`]).
    pub(crate) fn sustained_steps_to(&self, level: f64) -> Option<u64> {
        sustained_at_or_above(&self.points, level, SUSTAIN_EPOCHS).map(|p| p.env_steps)
    }

    /// The last evaluation's success.
    pub(crate) fn final_success(&self) -> Option<f64> {
        self.points.last().map(|p| p.success)
    }
}

/// Runs plotted and summarized together.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Group {
    pub(crate) label: String,
    pub(crate) runs: Vec<RunData>,
}

impl Group {
    /// Every run's complete evaluations, for [`crate::run::curve::aggregate_curve`].
    pub(crate) fn curves(&self) -> Vec<&[EvalPoint]> {
        self.runs.iter().map(|r| r.points.as_slice()).collect()
    }

    /// Task names of the group's runs (deduplicated, in order).
    pub(crate) fn tasks(&self) -> Vec<String> {
        let mut v: Vec<String> = Vec::new();
        for t in self.runs.iter().filter_map(|r| r.meta.as_ref().and_then(|m| m.task.clone())) {
            if !v.contains(&t) {
                v.push(t);
            }
        }
        v
    }
}

/// Reads `metrics.csv` of `dir` (see [`parse_metrics_table`]).
pub(crate) fn read_metrics(dir: &Path) -> Result<MetricsTable, ToolError> {
    if !dir.is_dir() {
        return Err(input(dir, "no such run folder"));
    }
    let path = dir.join("metrics.csv");
    let text = std::fs::read_to_string(&path).map_err(|e| input(&path, format!("cannot read: {e}")))?;
    parse_metrics_table(&text, &path)
}

#[cfg(test)]
/// The complete evaluations of a `metrics.csv`'s text (see [`parse_metrics_table`]).
pub(crate) fn parse_metrics(text: &str, path: &Path) -> Result<Vec<EvalPoint>, ToolError> {
    parse_metrics_table(text, path).map(|t| t.points)
}

/// Parses the text of a `metrics.csv`: its complete evaluations (in epoch order), their episode
/// count and the ranker's totals; errors name `path` and the 1-based line. `env_steps` and
/// `eval_success` are required; `epoch` (default: the row's position), `wall_secs` (default 0),
/// `eval_complete` (default: complete, as in files written before it existed), `eval_episodes`
/// and `rank_proposed` / `rank_kept` (summed over every row, evaluated or not) are read when
/// present.
pub(crate) fn parse_metrics_table(text: &str, path: &Path) -> Result<MetricsTable, ToolError> {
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
    let i_rank = optional("rank_proposed").zip(optional("rank_kept"));
    let i_episodes = optional("eval_episodes");
    let mut points = Vec::new();
    let mut rank = i_rank.map(|_| RankTotals::default());
    let mut episodes: Vec<u64> = Vec::new();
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
        let count = |i: usize| -> Result<Option<u64>, ToolError> {
            let f = fields[i];
            if f.is_empty() {
                return Ok(None);
            }
            f.parse().map(Some).map_err(|_| row_err(n, format!("{} `{f}` is not a non-negative integer", cols[i])))
        };
        if let (Some((ip, ik)), Some(r)) = (i_rank, rank.as_mut()) {
            r.proposed = r.proposed.saturating_add(count(ip)?.unwrap_or(0));
            r.kept = r.kept.saturating_add(count(ik)?.unwrap_or(0));
        }
        let s = fields[i_succ];
        if s.is_empty() || !complete {
            continue;
        }
        if let Some(e) = i_episodes.map(count).transpose()?.flatten() {
            episodes.push(e);
        }
        let v: f64 = s.parse().map_err(|_| row_err(n, format!("eval_success `{s}` is not a number")))?;
        if !(0.0..=1.0).contains(&v) {
            return Err(row_err(n, format!("eval_success {v} is not in [0, 1]")));
        }
        points.push(EvalPoint { epoch, env_steps: steps, wall_secs, success: v });
    }
    points.sort_by_key(|p| p.epoch);
    let eval_episodes =
        episodes.first().copied().filter(|e| episodes.len() == points.len() && episodes.iter().all(|x| x == e));
    Ok(MetricsTable { points, eval_episodes, rank })
}

/// Reads what a run was from `config.toml`, else `summary.json`; `None` if neither exists.
pub(crate) fn read_meta(dir: &Path) -> Result<Option<RunMeta>, ToolError> {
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
            budget_env_steps: cfg.budget.env_steps,
        }));
    }
    let sum_path = dir.join("summary.json");
    if sum_path.is_file() {
        /// What grouping needs of a `summary.json` (an unknown rule is an error, not plain HER).
        #[derive(serde::Deserialize)]
        struct SummaryMeta {
            task: Option<String>,
            rule: Option<RankRule>,
            threshold: Option<f64>,
            seed: Option<u64>,
        }
        let text = std::fs::read_to_string(&sum_path).map_err(|e| input(&sum_path, format!("cannot read: {e}")))?;
        let m: SummaryMeta =
            serde_json::from_str(&text).map_err(|e| input(&sum_path, format!("malformed summary.json: {e}")))?;
        let rule = m.rule.unwrap_or(RankRule::None);
        let threshold = m.threshold.filter(|_| rule != RankRule::None);
        return Ok(Some(RunMeta {
            task: m.task,
            rule: if threshold.is_none() { RankRule::None } else { rule },
            threshold,
            schedule: None,
            seed: m.seed,
            budget_env_steps: None,
        }));
    }
    Ok(None)
}

/// Reads one run folder.
pub(crate) fn read_run(dir: &Path) -> Result<RunData, ToolError> {
    let MetricsTable { points, eval_episodes, rank } = read_metrics(dir)?;
    if points.is_empty() {
        return Err(input(&dir.join("metrics.csv"), "no row with an eval_success value yet"));
    }
    Ok(RunData { dir: dir.to_path_buf(), meta: read_meta(dir)?, points, eval_episodes, rank })
}

/// The groups to plot or summarize: explicit `labels` first (in order), then `dirs` grouped by
/// (rule, threshold): HER first, then thresholds in increasing order.
pub(crate) fn collect_groups(labels: &[LabelArg], dirs: &[PathBuf]) -> Result<Vec<Group>, ToolError> {
    if labels.is_empty() && dirs.is_empty() {
        return Err(ToolError::Usage("no run folders given (pass DIR... or --label NAME=DIR1,DIR2)".to_string()));
    }
    // A folder given twice would count as two seeds.
    let mut seen = std::collections::HashSet::new();
    for d in labels.iter().flat_map(|l| l.dirs.iter()).chain(dirs) {
        let key = std::fs::canonicalize(d).unwrap_or_else(|_| d.clone());
        if !seen.insert(key) {
            return Err(ToolError::Usage(format!(
                "{}: given more than once (it would count as two runs)",
                d.display()
            )));
        }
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
pub(crate) fn task_title(groups: &[Group]) -> Option<String> {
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

/// Quotes a CSV field if it needs it.
pub(crate) fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n']) { format!("\"{}\"", s.replace('"', "\"\"")) } else { s.to_string() }
}

/// Writes `bytes` atomically (see [`erher_common::atomic`]).
pub(crate) fn write_file(path: &Path, bytes: &[u8]) -> Result<(), ToolError> {
    erher_common::atomic::write_atomic(path, bytes)
        .map_err(|e| ToolError::Output { path: path.to_path_buf(), msg: e.to_string() })
}

/// The runs `plot` and `summarize` read, how they are grouped, and the band drawn per group.
#[derive(Debug, Clone, clap::Args)]
pub(crate) struct RunSelection {
    /// An explicit group: NAME=DIR1,DIR2,... (repeatable). Without it, runs are grouped by rule
    /// and threshold (`HER`, `ER_HER 0.3`).
    #[arg(long = "label", value_name = "NAME=DIRS")]
    pub(crate) labels: Vec<LabelArg>,
    /// The line and band drawn per group [default: iqr for summarize, min-max for plot].
    #[arg(long, value_enum)]
    pub(crate) band: Option<Band>,
    /// Run folders (each with metrics.csv and config.toml or summary.json).
    pub(crate) dirs: Vec<PathBuf>,
}

#[cfg(test)]
mod tests {
    use super::*;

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
    fn summary_rules_read_old_and_new_names_and_refuse_unknown_ones() {
        let dir = tempfile::tempdir().expect("tempdir");
        let write = |rule: &str| {
            let text = format!("{{\"task\": \"fetch-push\", \"rule\": \"{rule}\", \"threshold\": 0.2, \"seed\": 3}}");
            std::fs::write(dir.path().join("summary.json"), text).expect("write");
        };
        for (name, rule) in
            [("Paper", RankRule::Paper), ("paper", RankRule::Paper), ("released-code", RankRule::ReleasedCode)]
        {
            write(name);
            let m = read_meta(dir.path()).expect("reads").expect("a summary");
            assert_eq!((m.rule, m.threshold, m.seed), (rule, Some(0.2), Some(3)), "{name}");
        }
        write("Papr");
        let e = read_meta(dir.path()).expect_err("unknown rule").to_string();
        assert!(e.contains("summary.json") && e.contains("Papr"), "{e}");
    }

    #[test]
    fn ranker_totals_sum_every_row_and_the_episode_count_is_read() {
        let p = Path::new("r/metrics.csv");
        let text = "epoch,env_steps,eval_success,eval_episodes,eval_complete,rank_proposed,rank_kept\n\
                    0,100,0.2,10,true,400,300\n1,200,,0,false,100,100\n2,300,0.5,10,true,500,200\n";
        let t = parse_metrics_table(text, p).expect("parses");
        assert_eq!(t.points.len(), 2);
        assert_eq!(t.rank, Some(RankTotals { proposed: 1000, kept: 600 }));
        assert_eq!(t.rank.and_then(RankTotals::kept_share), Some(0.6));
        assert_eq!(t.eval_episodes, Some(10));
        assert_eq!(RankTotals::default().kept_share(), None, "HER proposes nothing");
        let t = parse_metrics_table("env_steps,eval_success\n100,0.5\n", p).expect("parses");
        assert_eq!((t.rank, t.eval_episodes), (None, None));
        let t =
            parse_metrics_table("env_steps,eval_success,eval_episodes\n100,0.5,10\n200,0.5,5\n", p).expect("parses");
        assert_eq!(t.eval_episodes, None, "the runs disagree");
        let e =
            parse_metrics_table("env_steps,eval_success,rank_proposed,rank_kept\n100,0.5,x,1\n", p).expect_err("bad");
        assert!(e.to_string().contains(":2: rank_proposed `x`"), "{e}");
    }

    #[test]
    fn the_budget_comes_from_config_toml_else_the_last_evaluation() {
        let dir = tempfile::tempdir().expect("tempdir");
        std::fs::write(
            dir.path().join("config.toml"),
            "task = \"fetch-reach\"\nseed = 4\n[budget]\nenv_steps = 5000\n",
        )
        .expect("write");
        std::fs::write(dir.path().join("metrics.csv"), "env_steps,eval_success\n1000,0.5\n2000,0.7\n").expect("write");
        let r = read_run(dir.path()).expect("reads");
        assert_eq!((r.budget(), r.seed()), (Some(5000), Some(4)));
        let bare = RunData::from_points("x", r.points.clone());
        assert_eq!((bare.budget(), bare.seed()), (Some(2000), None));
        assert_eq!(RunData::from_points("x", vec![]).budget(), None);
    }

    #[test]
    fn a_folder_given_twice_is_refused() {
        let dir = tempfile::tempdir().expect("tempdir");
        let d = dir.path().to_path_buf();
        let again = dir.path().join(".");
        let e = collect_groups(&[], &[d.clone(), again]).expect_err("twice").to_string();
        assert!(e.contains("given more than once"), "{e}");
        let l = LabelArg { name: "A".into(), dirs: vec![d.clone()] };
        assert!(collect_groups(&[l], &[d]).is_err(), "in a label and as a folder");
    }

    #[test]
    fn labels_follow_the_paper_legend() {
        let m = RunMeta {
            task: None,
            rule: RankRule::Paper,
            threshold: Some(0.3),
            schedule: None,
            seed: None,
            budget_env_steps: None,
        };
        assert_eq!(m.label(), "ER_HER 0.3");
        let m = RunMeta { rule: RankRule::None, threshold: None, ..m };
        assert_eq!(m.label(), "HER");
        assert!("A=x,y".parse::<LabelArg>().is_ok_and(|l| l.dirs.len() == 2));
        assert!("=x".parse::<LabelArg>().is_err() && "A=".parse::<LabelArg>().is_err());
    }
}
