//! The run folder: resolved config, metrics, logs, checkpoints and the final summary.
//!
//! ```text
//! <run>/config.toml      the resolved config (file + flags), written once at start
//! <run>/metrics.csv      one row per epoch-equivalent (and metrics.jsonl)
//! <run>/learner.log      tracing output of the learner
//! <run>/checkpoint/      the newest `checkpoint.keep` checkpoints, ckpt-<updates>.erher (see
//!                        checkpoint.rs)
//! <run>/policy/          the actor's export: safetensors + JSON + ONNX (common's export.rs)
//! <run>/tb/              TensorBoard events of the metrics
//! <run>/ledger/          each actor incarnation's produced/delivered counts (distributed runs)
//! <run>/transport.json   the transport's counters at the end (distributed runs)
//! <run>/summary.json     what the run reached, written at the end
//! <run>/.lock            the owner of the folder (common's owner.rs)
//! ```

use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use erher_common::TaskId;
use erher_common::config::{Config, HerMode, RankRule};
use serde::Serialize;

use crate::ddpg::engine::ResolvedPrecision;
use crate::run::curve::{EvalPoint, LevelReached};

/// Creates a fresh run folder (refusing one that already holds a run) and saves the config.
pub fn create(dir: &Path, cfg: &Config) -> anyhow::Result<PathBuf> {
    if dir.join("config.toml").exists() {
        bail!("{}: already holds a run; pick another --run-dir or resume it with --resume", dir.display());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("{}: cannot create run folder", dir.display()))?;
    write_atomic(&dir.join("config.toml"), cfg.to_toml().as_bytes())?;
    Ok(dir.to_path_buf())
}

/// Writes `bytes` to `path` atomically (see [`erher_common::atomic`]); the error keeps its kind.
pub fn write_atomic(path: &Path, bytes: &[u8]) -> std::io::Result<()> {
    erher_common::atomic::write_atomic(path, bytes)
}

/// Why a run stopped; serialized (in `summary.json`) with the stable names of [`Self::as_str`].
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum StopReason {
    /// SIGTERM or SIGINT.
    Signal,
    EnvStepsBudget,
    EpisodesBudget,
    WallTimeBudget,
    /// A complete evaluation reached `--target-success`.
    TargetSuccess,
    /// `budget.solved`: enough complete evaluations in a row at its success level.
    Solved,
}

impl StopReason {
    pub const ALL: [StopReason; 6] = [
        StopReason::Signal,
        StopReason::EnvStepsBudget,
        StopReason::EpisodesBudget,
        StopReason::WallTimeBudget,
        StopReason::TargetSuccess,
        StopReason::Solved,
    ];

    pub fn as_str(self) -> &'static str {
        match self {
            StopReason::Signal => "signal",
            StopReason::EnvStepsBudget => "env-steps-budget",
            StopReason::EpisodesBudget => "episodes-budget",
            StopReason::WallTimeBudget => "wall-time-budget",
            StopReason::TargetSuccess => "target-success",
            StopReason::Solved => "solved",
        }
    }
}

impl std::fmt::Display for StopReason {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.as_str())
    }
}

impl std::str::FromStr for StopReason {
    type Err = String;

    fn from_str(s: &str) -> Result<Self, String> {
        StopReason::ALL.into_iter().find(|r| r.as_str() == s).ok_or_else(|| format!("unknown stop reason `{s}`"))
    }
}

/// `summary.json`'s `stop_reason`: the stable name, `""` while the run has not stopped (the
/// summary a checkpoint holds).
mod stop_reason_json {
    use serde::{Deserialize, Deserializer, Serializer};

    use super::StopReason;

    pub(super) fn serialize<S: Serializer>(r: &Option<StopReason>, s: S) -> Result<S::Ok, S::Error> {
        s.serialize_str(r.map_or("", StopReason::as_str))
    }

    pub(super) fn deserialize<'de, D: Deserializer<'de>>(d: D) -> Result<Option<StopReason>, D::Error> {
        let s = String::deserialize(d)?;
        if s.is_empty() { Ok(None) } else { s.parse().map(Some).map_err(serde::de::Error::custom) }
    }
}

/// What a run reached, written to `summary.json`. Levels are read off the complete
/// evaluations (see [`crate::run::curve`]); `evals` is that curve.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    pub(crate) task: TaskId,
    /// The ranking rule in force (`none`: plain HER); files before it were enums read
    /// `"Paper"`, `"ReleasedCode"`, `"None"`, which still parse.
    pub(crate) rule: RankRule,
    /// Where relabelling happens.
    #[serde(default)]
    pub(crate) mode: HerMode,
    pub(crate) threshold: Option<f64>,
    pub(crate) seed: u64,
    /// The run's totals when it stopped: training episodes that arrived after the last epoch
    /// row (e.g. an actor's lead episode while the last evaluation was out) count here, so
    /// these can be a little past that row; the `_to_` fields below use the rows.
    pub env_steps: u64,
    pub(crate) episodes: u64,
    pub(crate) updates: u64,
    pub wall_secs: f64,
    pub final_eval_success: Option<f64>,
    pub best_eval_success: Option<f64>,
    /// Training env steps at the first complete evaluation with success ≥ 0.5 / ≥ 0.9.
    pub(crate) steps_to_0_5: Option<u64>,
    pub steps_to_0_9: Option<u64>,
    /// Wall seconds (from the run's start) at the end of that epoch.
    #[serde(default)]
    pub(crate) secs_to_0_5: Option<f64>,
    #[serde(default)]
    pub secs_to_0_9: Option<f64>,
    /// The same for the first epoch from which the success stays at or above the level for
    /// [`crate::run::curve::SUSTAIN_EPOCHS`] consecutive epochs.
    #[serde(default)]
    pub(crate) sustained_steps_to_0_5: Option<u64>,
    #[serde(default)]
    pub sustained_steps_to_0_9: Option<u64>,
    #[serde(default)]
    pub(crate) sustained_secs_to_0_5: Option<f64>,
    #[serde(default)]
    pub sustained_secs_to_0_9: Option<f64>,
    /// Rows written with an incomplete evaluation (at stop, or given up).
    #[serde(default)]
    pub(crate) incomplete_evals: u64,
    /// The precision the updates ran in, and the CPU.
    #[serde(default)]
    pub(crate) precision: Option<ResolvedPrecision>,
    #[serde(default)]
    pub(crate) cpu: Option<String>,
    /// Every complete evaluation, in epoch order.
    #[serde(default)]
    pub(crate) evals: Vec<EvalPoint>,
    /// Why it stopped (none in the summary a checkpoint holds).
    #[serde(with = "stop_reason_json")]
    pub stop_reason: Option<StopReason>,
}

impl Summary {
    /// An empty summary for a run of `cfg`.
    pub(crate) fn new(cfg: &Config) -> Summary {
        Summary {
            task: cfg.task,
            rule: cfg.effective_rule(),
            mode: cfg.her.mode,
            threshold: cfg.threshold_at(0),
            seed: cfg.seed,
            env_steps: 0,
            episodes: 0,
            updates: 0,
            wall_secs: 0.0,
            final_eval_success: None,
            best_eval_success: None,
            steps_to_0_5: None,
            steps_to_0_9: None,
            secs_to_0_5: None,
            secs_to_0_9: None,
            sustained_steps_to_0_5: None,
            sustained_steps_to_0_9: None,
            sustained_secs_to_0_5: None,
            sustained_secs_to_0_9: None,
            incomplete_evals: 0,
            precision: None,
            cpu: None,
            evals: Vec::new(),
            stop_reason: None,
        }
    }

    /// Fills in the final counters and writes `summary.json`.
    pub(crate) fn finish(
        &mut self,
        c: &crate::trainer::Counters,
        wall_secs: f64,
        reason: StopReason,
        dir: &Path,
    ) -> anyhow::Result<()> {
        self.env_steps = c.env_steps;
        self.episodes = c.episodes;
        self.updates = c.updates;
        self.wall_secs = wall_secs;
        self.stop_reason = Some(reason);
        self.write(dir)
    }

    pub(crate) fn write(&self, dir: &Path) -> anyhow::Result<()> {
        let text = serde_json::to_string_pretty(self)?;
        Ok(write_atomic(&dir.join("summary.json"), text.as_bytes())?)
    }

    pub(crate) fn read(dir: &Path) -> anyhow::Result<Summary> {
        let p = dir.join("summary.json");
        let text = std::fs::read_to_string(&p).with_context(|| format!("{}: cannot read", p.display()))?;
        serde_json::from_str(&text).with_context(|| format!("{}: malformed", p.display()))
    }

    /// Folds one written metrics row in: a complete evaluation is a point of the curve; an
    /// incomplete one is only counted.
    pub(crate) fn observe_row(&mut self, row: &crate::run::metrics::MetricsRow) {
        match row.eval_success {
            Some(success) if row.eval_complete => self.observe_eval(EvalPoint {
                epoch: row.epoch,
                env_steps: row.env_steps,
                wall_secs: row.wall_secs,
                success,
            }),
            _ => self.incomplete_evals += 1,
        }
    }

    /// Folds one complete evaluation in.
    pub(crate) fn observe_eval(&mut self, p: EvalPoint) {
        self.final_eval_success = Some(p.success);
        self.best_eval_success = Some(self.best_eval_success.map_or(p.success, |b| b.max(p.success)));
        self.evals.push(p);
        let (half, most) = (LevelReached::of(&self.evals, 0.5), LevelReached::of(&self.evals, 0.9));
        (self.steps_to_0_5, self.secs_to_0_5) = (half.first_steps, half.first_secs);
        (self.steps_to_0_9, self.secs_to_0_9) = (most.first_steps, most.first_secs);
        (self.sustained_steps_to_0_5, self.sustained_secs_to_0_5) = (half.sustained_steps, half.sustained_secs);
        (self.sustained_steps_to_0_9, self.sustained_secs_to_0_9) = (most.sustained_steps, most.sustained_secs);
    }
}

/// Starts tracing to stderr and to `<run>/<name>.log`.
pub fn init_tracing(dir: Option<&Path>, name: &str) {
    use tracing_subscriber::EnvFilter;
    use tracing_subscriber::prelude::*;
    let filter = || EnvFilter::try_from_env("ERHER_LOG").unwrap_or_else(|_| EnvFilter::new("info"));
    let stderr = tracing_subscriber::fmt::layer()
        .with_writer(crate::run::progress::progress_stderr)
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_target(false)
        .with_filter(filter());
    let file = dir
        .and_then(|d| std::fs::File::options().create(true).append(true).open(d.join(format!("{name}.log"))).ok())
        .map(|f| {
            tracing_subscriber::fmt::layer()
                .with_writer(std::sync::Mutex::new(f))
                .with_ansi(false)
                .with_target(false)
                .with_filter(filter())
        });
    // Counts the remote connections Zenoh refuses (its handshake reports them only as debug events).
    let refusals = erher_common::transport::zenoh::AuthRefusals::layer();
    let _ = tracing_subscriber::registry().with(stderr).with(file).with(refusals).try_init();
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn stop_reasons_have_stable_names() {
        let names: Vec<_> = StopReason::ALL.iter().map(|r| r.to_string()).collect();
        assert_eq!(
            names,
            ["signal", "env-steps-budget", "episodes-budget", "wall-time-budget", "target-success", "solved"]
        );
        for r in StopReason::ALL {
            assert_eq!(r.as_str().parse::<StopReason>(), Ok(r));
        }
        assert!("budget".parse::<StopReason>().is_err());
    }

    #[test]
    fn the_summary_json_keeps_its_strings_and_reads_a_checkpoints_empty_reason() {
        let mut s = Summary::new(&Config::default());
        s.precision = Some(ResolvedPrecision::Bf16);
        let v = serde_json::to_value(&s).unwrap();
        assert_eq!((v["task"].as_str(), v["stop_reason"].as_str()), (Some("fetch-reach"), Some("")));
        assert_eq!(v["precision"].as_str(), Some("bf16"));
        assert_eq!(serde_json::from_value::<Summary>(v).unwrap(), s, "a checkpoint's summary round-trips");
        s.stop_reason = Some(StopReason::WallTimeBudget);
        let v = serde_json::to_value(&s).unwrap();
        assert_eq!(v["stop_reason"].as_str(), Some("wall-time-budget"));
        assert_eq!(serde_json::from_value::<Summary>(v).unwrap(), s);
        let mut bad = serde_json::to_value(&s).unwrap();
        bad["stop_reason"] = "tired".into();
        let e = serde_json::from_value::<Summary>(bad).unwrap_err().to_string();
        assert!(e.contains("unknown stop reason `tired`"), "{e}");
    }
}
