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
use erher_common::config::{Config, HerMode, RankRule};
use serde::Serialize;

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

/// What a run reached, written to `summary.json`. Levels are read off the complete
/// evaluations (see [`crate::run::curve`]); `evals` is that curve.
#[derive(Debug, Clone, Serialize, serde::Deserialize, PartialEq)]
pub struct Summary {
    pub(crate) task: String,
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
    pub(crate) precision: Option<String>,
    #[serde(default)]
    pub(crate) cpu: Option<String>,
    /// Every complete evaluation, in epoch order.
    #[serde(default)]
    pub(crate) evals: Vec<EvalPoint>,
    pub stop_reason: String,
}

impl Summary {
    /// An empty summary for a run of `cfg`.
    pub(crate) fn new(cfg: &Config) -> Summary {
        Summary {
            task: cfg.task.to_string(),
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
            stop_reason: String::new(),
        }
    }

    /// Fills in the final counters and writes `summary.json`.
    pub(crate) fn finish(
        &mut self,
        c: &crate::trainer::Counters,
        wall_secs: f64,
        reason: &str,
        dir: &Path,
    ) -> anyhow::Result<()> {
        self.env_steps = c.env_steps;
        self.episodes = c.episodes;
        self.updates = c.updates;
        self.wall_secs = wall_secs;
        self.stop_reason = reason.to_string();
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
