//! Command-line settings shared by the learner's training commands, applied on top of a config.
//!
//! Resolution happens once: the TOML file (or the built-in defaults), then these flags, then
//! [`Config::validate`]. The result is saved as `config.toml` in the run folder.

use std::path::PathBuf;

use crate::run::progress::ProgressMode;
use anyhow::{Context, bail};
use erher_common::TaskId;
use erher_common::config::{Config, HerMode, Precision, RankRule, check_threshold};

/// A ranking threshold flag: a distance, or `none` for plain HER.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) enum ThresholdArg {
    None,
    Distance(f64),
}

impl std::str::FromStr for ThresholdArg {
    type Err = String;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        if s.eq_ignore_ascii_case("none") {
            return Ok(ThresholdArg::None);
        }
        let v: f64 = s.parse().map_err(|_| format!("`{s}` is not a number or `none`"))?;
        check_threshold("--threshold", v).map_err(|e| e.to_string())?;
        Ok(ThresholdArg::Distance(v))
    }
}

/// Flags every training command accepts.
#[derive(Debug, Clone, clap::Args)]
pub struct TrainArgs {
    /// TOML config file (see configs/); flags below override it.
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Task: fetch-reach, fetch-push, fetch-pick-and-place, fetch-slide, hand-reach (or gym ids).
    #[arg(long)]
    pub(crate) task: Option<TaskId>,
    /// Experience Ranking threshold as a distance in goal units (the paper's -0.3 is 0.3), or
    /// `none` for plain HER.
    #[arg(long, allow_hyphen_values = true)]
    pub(crate) threshold: Option<ThresholdArg>,
    /// Ranking rule: paper (insertion-time, d(g', g)) or released-code (sample-time mask).
    #[arg(long, value_parser = parse_rule)]
    pub(crate) rule: Option<RankRule>,
    /// Relabelling mode: insert (Algorithm 1) or sample (baselines).
    #[arg(long, value_parser = parse_mode)]
    pub(crate) her_mode: Option<HerMode>,
    #[arg(long)]
    pub(crate) seed: Option<u64>,
    /// Stop after this many training environment steps.
    #[arg(long)]
    pub(crate) env_steps: Option<u64>,
    /// Stop after this many training episodes.
    #[arg(long)]
    pub(crate) episodes: Option<u64>,
    /// Stop after this many seconds of wall time.
    #[arg(long)]
    pub(crate) wall_secs: Option<f64>,
    /// Threads of the update (fp32: lanes over the batch's chunks; bf16: libtorch threads).
    #[arg(long)]
    pub(crate) threads: Option<usize>,
    /// Precision of the DDPG update: auto (bf16 where the CPU has AMX-BF16 or AVX512-BF16, else
    /// fp32), fp32 or bf16.
    #[arg(long)]
    pub(crate) precision: Option<Precision>,
    /// How many baselines MPI workers the learner stands in for (batch and rollouts per cycle
    /// pooled; see `train.workers_equivalent`).
    #[arg(long)]
    pub(crate) workers_equivalent: Option<usize>,
    /// Run folder (default: runs/<task>-s<seed>-<unix time>).
    #[arg(long, conflicts_with = "resume")]
    pub(crate) run_dir: Option<PathBuf>,
    /// Continue the run in this folder from its newest checkpoint (same config; budget and
    /// thread flags may be given to extend it).
    #[arg(long)]
    pub resume: Option<PathBuf>,
    /// Live progress line on the terminal: auto (when stderr is a terminal) or never.
    #[arg(long, value_enum, default_value_t = ProgressMode::Auto)]
    pub progress: ProgressMode,
    /// Override one config key by its TOML path, after the file and before the flags above
    /// (repeatable): `--set train.updates_per_cycle=20 --set her.schedule.kind=linear`. A
    /// resumed run takes only `checkpoint.*` and `budget.*` keys.
    #[arg(long = "set", value_name = "KEY=VALUE", value_parser = parse_set)]
    pub(crate) sets: Vec<(String, String)>,
}

fn parse_set(s: &str) -> Result<(String, String), String> {
    erher_common::config_set::parse_assignment(s)
}

/// Keys a resumed run may change with `--set` (how it is saved and when it stops, not what it learns).
const RESUMABLE_SET_PREFIXES: [&str; 2] = ["checkpoint.", "budget."];

/// A whole number in `lo..=hi` for a flag (clap names the flag in its error).
pub(crate) fn count_in(s: &str, lo: usize, hi: usize) -> Result<usize, String> {
    let v: usize = s.trim().parse().map_err(|_| format!("`{s}` is not a whole number"))?;
    if !(lo..=hi).contains(&v) {
        return Err(format!("{v} is out of range {lo}..={hi}"));
    }
    Ok(v)
}

/// A finite number of seconds in `lo..=hi`.
pub(crate) fn seconds_in(s: &str, lo: f64, hi: f64) -> Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|_| format!("`{s}` is not a number"))?;
    if !(v >= lo && v <= hi) {
        return Err(format!("{v} must be a number of seconds in [{lo}, {hi}]"));
    }
    Ok(v)
}

fn parse_rule(s: &str) -> Result<RankRule, String> {
    match s {
        "paper" => Ok(RankRule::Paper),
        "released-code" => Ok(RankRule::ReleasedCode),
        "none" => Ok(RankRule::None),
        _ => Err(format!("`{s}`: expected paper, released-code or none")),
    }
}

fn parse_mode(s: &str) -> Result<HerMode, String> {
    match s {
        "insert" => Ok(HerMode::Insert),
        "sample" => Ok(HerMode::Sample),
        _ => Err(format!("`{s}`: expected insert or sample")),
    }
}

impl TrainArgs {
    /// The validated config: file (or defaults), then flags.
    pub fn resolve(&self) -> anyhow::Result<Config> {
        let mut cfg = match &self.config {
            Some(p) => Config::from_toml_file(p)?,
            None => Config::default(),
        };
        if let Some(t) = self.task {
            if let Some(p) = &self.config
                && cfg.task != t
            {
                bail!(
                    "--task {t} contradicts {}, which trains {}: leave --task out to use the file's",
                    p.display(),
                    cfg.task
                );
            }
            if self.config.is_none() && t == TaskId::FetchReach {
                cfg.train.cycles_per_epoch = 10;
            }
            cfg.task = t;
        } else if self.config.is_none() {
            cfg.train.cycles_per_epoch = 10; // baselines' n_cycles for the default FetchReach
        }
        cfg = erher_common::config_set::apply_all(&cfg, &self.sets)?;
        match self.threshold {
            Some(ThresholdArg::None) => {
                cfg.her.threshold = None;
                cfg.her.schedule = None;
                cfg.her.rule = RankRule::None;
            }
            Some(ThresholdArg::Distance(d)) => {
                cfg.her.threshold = Some(d);
                cfg.her.schedule = None;
                if cfg.her.rule == RankRule::None {
                    cfg.her.rule = RankRule::Paper;
                }
            }
            None => {}
        }
        if let Some(r) = self.rule {
            if r == RankRule::None {
                cfg.her.threshold = None;
                cfg.her.schedule = None;
            } else if cfg.her.threshold.is_none() && cfg.her.schedule.is_none() {
                bail!("--rule {r:?} needs a threshold: add --threshold X or set her.threshold in the config");
            }
            cfg.her.rule = r;
        }
        if let Some(m) = self.her_mode {
            cfg.her.mode = m;
        }
        if let Some(s) = self.seed {
            cfg.seed = s;
        }
        if let Some(n) = self.workers_equivalent {
            cfg.train.workers_equivalent = n;
        }
        self.apply_budget(&mut cfg);
        cfg.validate().context("invalid configuration")?;
        Ok(cfg)
    }

    /// Applies the budget, thread and precision flags (the ones a resumed run may change).
    fn apply_budget(&self, cfg: &mut Config) {
        if let Some(p) = self.precision {
            cfg.ddpg.precision = p;
        }
        if let Some(n) = self.env_steps {
            cfg.budget.env_steps = Some(n);
        }
        if let Some(n) = self.episodes {
            cfg.budget.episodes = Some(n);
        }
        if let Some(w) = self.wall_secs {
            cfg.budget.wall_secs = Some(w);
        }
        if let Some(t) = self.threads {
            cfg.train.threads = t;
        }
    }

    /// For `--resume DIR`: the checkpoint, its config with budget/thread flags applied, and DIR.
    pub fn resolve_resume(
        &self,
        dir: &std::path::Path,
    ) -> anyhow::Result<(Config, crate::run::checkpoint::Checkpoint)> {
        let changing = [
            ("--config", self.config.is_some()),
            ("--task", self.task.is_some()),
            ("--threshold", self.threshold.is_some()),
            ("--rule", self.rule.is_some()),
            ("--her-mode", self.her_mode.is_some()),
            ("--seed", self.seed.is_some()),
            ("--workers-equivalent", self.workers_equivalent.is_some()),
        ];
        if let Some((flag, _)) = changing.iter().find(|(_, set)| *set) {
            bail!("{flag} cannot change a resumed run (its config is in {}/config.toml)", dir.display());
        }
        if let Some((k, v)) = self.sets.iter().find(|(k, _)| !RESUMABLE_SET_PREFIXES.iter().any(|p| k.starts_with(p))) {
            bail!(
                "--set {k}={v} cannot change a resumed run (only checkpoint.* and budget.* keys can; its config is in {}/config.toml)",
                dir.display()
            );
        }
        let ck = crate::run::checkpoint::load_latest(dir)?;
        let mut cfg = erher_common::config_set::apply_all(&ck.config()?, &self.sets)?;
        self.apply_budget(&mut cfg);
        cfg.validate().context("invalid configuration")?;
        Ok((cfg, ck))
    }

    /// The run folder to use for `cfg`.
    pub fn run_dir(&self, cfg: &Config) -> PathBuf {
        self.run_dir.clone().unwrap_or_else(|| {
            let t = std::time::SystemTime::now()
                .duration_since(std::time::UNIX_EPOCH)
                .map(|d| d.as_secs())
                .unwrap_or_default();
            PathBuf::from("runs").join(format!("{}-s{}-{t}", cfg.task, cfg.seed))
        })
    }
}

/// `erher-learner export`: a run's policy in a format for deployment.
#[derive(Debug, Clone, clap::Args)]
pub struct ExportArgs {
    /// The format to write: onnx (one graph from the raw observation and desired_goal to the
    /// action, the normalizer and max_u inside; check it with deploy/check_onnx.py).
    #[arg(long, value_enum)]
    pub(crate) format: ExportFormat,
    /// A run or checkpoint folder (its policy/ export), or a folder holding policy.safetensors +
    /// policy.json.
    #[arg(long, value_name = "PATH")]
    pub(crate) policy: PathBuf,
    /// The file to write (replaced atomically; only a regular file or a new path).
    #[arg(long, value_name = "FILE")]
    pub(crate) out: PathBuf,
}

/// The formats of `erher-learner export`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub(crate) enum ExportFormat {
    Onnx,
}

impl ExportArgs {
    /// Reads and validates the export `--policy` names and writes it to `--out` in `--format`.
    pub fn run(&self) -> anyhow::Result<()> {
        use erher_common::export;
        let dir = export::find_policy_dir(&self.policy).context("--policy")?;
        let policy = export::read_policy(&dir)?;
        match self.format {
            ExportFormat::Onnx => erher_common::onnx::write_onnx(&self.out, &policy).context("--out")?,
        }
        println!(
            "wrote {} (ONNX, {} policy version {}) from {}",
            self.out.display(),
            policy.task.spec().gym_id,
            policy.policy_version,
            dir.display()
        );
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct T {
        #[command(flatten)]
        a: TrainArgs,
    }

    fn parse(args: &[&str]) -> Result<TrainArgs, clap::Error> {
        T::try_parse_from(std::iter::once("x").chain(args.iter().copied())).map(|t| t.a)
    }

    #[test]
    fn a_task_flag_must_agree_with_the_config_file() {
        let dir = tempfile::tempdir().expect("tempdir");
        let f = dir.path().join("push.toml");
        std::fs::write(&f, "task = \"fetch-push\"\n").expect("write");
        let file = f.to_str().expect("utf-8");
        let c = parse(&["--config", file]).expect("parse").resolve().expect("the file's task");
        assert_eq!(c.task, TaskId::FetchPush);
        let c = parse(&["--config", file, "--task", "FetchPush-v4"]).expect("parse").resolve().expect("agrees");
        assert_eq!(c.task, TaskId::FetchPush);
        let e = parse(&["--config", file, "--task", "fetch-reach"]).expect("parse").resolve().expect_err("contradicts");
        let msg = format!("{e:#}");
        assert!(msg.contains("--task fetch-reach") && msg.contains("push.toml") && msg.contains("fetch-push"), "{msg}");
    }

    #[test]
    fn negative_threshold_flag_explains_the_sign() {
        let e = parse(&["--threshold", "-0.3"]).expect_err("negative rejected").to_string();
        assert!(e.contains("--threshold") && e.contains("0.3") && e.contains("negative"), "{e}");
    }

    #[test]
    fn threshold_flag_turns_on_the_paper_rule_and_none_turns_it_off() {
        let c = parse(&["--threshold", "0.3"]).expect("parse").resolve().expect("resolve");
        assert_eq!(c.effective_rule(), RankRule::Paper);
        assert_eq!(c.threshold_at(0), Some(0.3));
        let c = parse(&["--threshold", "none"]).expect("parse").resolve().expect("resolve");
        assert_eq!(c.effective_rule(), RankRule::None);
        let c = parse(&[]).expect("parse").resolve().expect("resolve");
        assert_eq!((c.task, c.effective_rule(), c.train.cycles_per_epoch), (TaskId::FetchReach, RankRule::None, 10));
        assert!(parse(&["--rule", "released-code"]).expect("parse").resolve().is_err());
        let c = parse(&["--workers-equivalent", "8"]).expect("parse").resolve().expect("resolve");
        assert_eq!((c.batch_size(), c.episodes_per_cycle(), c.max_episodes_per_version()), (2048, 16, 16));
        assert!(parse(&["--task", "fetch-pusj"]).is_err());
    }

    #[test]
    fn set_overrides_the_file_and_flags_override_set() {
        let c = parse(&[
            "--task",
            "fetch-push",
            "--set",
            "train.updates_per_cycle=20",
            "--set",
            "her.rule=released-code",
            "--threshold",
            "0.4",
        ])
        .expect("parse")
        .resolve()
        .expect("resolve");
        assert_eq!(
            (c.train.updates_per_cycle, c.effective_rule(), c.threshold_at(0)),
            (20, RankRule::ReleasedCode, Some(0.4))
        );
        // The defaults' FetchReach cycles are set before --set, so --set can change them.
        let c = parse(&["--set", "train.cycles_per_epoch=3"]).expect("parse").resolve().expect("resolve");
        assert_eq!(c.train.cycles_per_epoch, 3);
        // Values are validated after the overrides.
        let e = parse(&["--set", "ddpg.polyak=1.5"]).expect("parse").resolve().expect_err("invalid");
        assert!(format!("{e:#}").contains("ddpg.polyak"), "{e:#}");
        let e = parse(&["--set", "train.nope=1"]).expect("parse").resolve().expect_err("unknown");
        assert!(format!("{e:#}").contains("--set train.nope=1"), "{e:#}");
        assert!(parse(&["--set", "no-equals-sign"]).is_err());
    }

    #[test]
    fn a_resumed_run_takes_only_checkpoint_and_budget_sets() {
        let dir = tempfile::tempdir().expect("tempdir");
        let e = parse(&["--resume", "x", "--set", "ddpg.polyak=0.9"])
            .expect("parse")
            .resolve_resume(dir.path())
            .expect_err("refused");
        assert!(format!("{e:#}").contains("--set ddpg.polyak=0.9 cannot change a resumed run"), "{e:#}");
        // An allowed key goes on to the checkpoint (none here): the error is the missing checkpoint.
        let e = parse(&["--resume", "x", "--set", "checkpoint.every_minutes=1"])
            .expect("parse")
            .resolve_resume(dir.path())
            .expect_err("no checkpoint");
        assert!(format!("{e:#}").contains("no checkpoint"), "{e:#}");
    }
}
