//! `erher-actor eval`: deterministic evaluation of an exported policy.
//!
//! `--checkpoint PATH` is an export directory (`policy.safetensors` + `policy.json`) or a run or
//! checkpoint directory with a `policy/` subdirectory. The policy runs `--episodes` deterministic
//! episodes (no exploration) on one env whose resets draw from ChaCha8 seeded with `--seed`, so a
//! result is reproducible. Reported: the success rate (final-step `is_success`, the baselines
//! metric) and the mean final goal distance, one line each, plus a JSON line with `--json`.

use std::path::{Path, PathBuf};

use erher_common::export::{self, ExportError, PolicyExport};
use erher_common::{Episode, TaskId};
use rand::SeedableRng;

use crate::env::{EnvError, GoalEnv};
use crate::rollout::{self, Scratch};
use crate::tasks;

/// Command-line arguments of `erher-actor eval`.
#[derive(Debug, Clone, clap::Args)]
pub struct EvalArgs {
    /// Export directory (policy.safetensors + policy.json), or a run/checkpoint directory with a
    /// `policy/` subdirectory.
    #[arg(long, value_name = "PATH")]
    pub checkpoint: PathBuf,
    /// Number of deterministic episodes.
    #[arg(long, value_name = "N", default_value_t = 100)]
    pub episodes: usize,
    /// Seed of the env resets (goals, object positions).
    #[arg(long, value_name = "S", default_value_t = 0)]
    pub seed: u64,
    /// MuJoCo assets directory [default: $ERHER_ASSETS, else <workspace>/.deps/assets].
    #[arg(long, value_name = "DIR")]
    pub assets: Option<PathBuf>,
    /// Also print the result as one JSON line.
    #[arg(long)]
    pub json: bool,
}

/// Why an evaluation cannot run.
#[derive(Debug, thiserror::Error)]
pub enum EvalError {
    #[error(transparent)]
    Export(#[from] ExportError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error("--episodes must be at least 1")]
    NoEpisodes,
}

impl EvalError {
    /// Whether the error comes from the command line or the files it names (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        matches!(self, EvalError::Export(_) | EvalError::NoEpisodes | EvalError::Env(EnvError::AssetsMissing(_)))
    }
}

/// The result of an evaluation.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct EvalReport {
    pub task: TaskId,
    pub gym_id: &'static str,
    pub policy_version: u64,
    pub seed: u64,
    pub episodes: usize,
    pub successes: usize,
    /// `successes / episodes`, by final-step `is_success`.
    pub success_rate: f64,
    /// Mean goal distance after the last step.
    pub mean_final_distance: f64,
}

impl EvalReport {
    /// The printed lines: success rate, mean final distance, and the JSON line if asked.
    pub fn format(&self, json: bool) -> String {
        let mut s = format!(
            "success_rate: {} ({}/{} episodes, {}, policy_version {}, seed {})\nmean_final_distance: {:.6}\n",
            self.success_rate,
            self.successes,
            self.episodes,
            self.gym_id,
            self.policy_version,
            self.seed,
            self.mean_final_distance
        );
        if json {
            s.push_str(&serde_json::to_string(self).unwrap_or_else(|e| format!("{{\"error\":\"{e}\"}}")));
            s.push('\n');
        }
        s
    }
}

/// Runs `episodes` deterministic episodes of `export` on `env` (which must be of its task).
pub fn evaluate(
    export: &PolicyExport,
    env: &mut dyn GoalEnv,
    episodes: usize,
    seed: u64,
) -> Result<EvalReport, EvalError> {
    if episodes == 0 {
        return Err(EvalError::NoEpisodes);
    }
    if env.task() != export.task {
        return Err(EvalError::Env(EnvError::Model(format!(
            "the policy is for {}, the env is {}",
            export.task,
            env.task()
        ))));
    }
    let mut policy = export.to_actor_policy()?;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut ep = Episode::with_capacity(export.task, export.task.spec().max_episode_steps);
    let mut scratch = Scratch::default();
    let (mut successes, mut dist) = (0usize, 0.0f64);
    for _ in 0..episodes {
        rollout::run_episode(env, &mut policy, None, &mut rng, &mut scratch, &mut ep)?;
        successes += usize::from(ep.final_success());
        dist += ep.final_distance();
    }
    Ok(EvalReport {
        task: export.task,
        gym_id: export.task.spec().gym_id,
        policy_version: export.policy_version,
        seed,
        episodes,
        successes,
        success_rate: successes as f64 / episodes as f64,
        mean_final_distance: dist / episodes as f64,
    })
}

/// Reads the export at `path` (see [`export::find_policy_dir`]) and evaluates it.
pub fn evaluate_path(path: &Path, assets: &Path, episodes: usize, seed: u64) -> Result<EvalReport, EvalError> {
    if episodes == 0 {
        return Err(EvalError::NoEpisodes);
    }
    let dir = export::find_policy_dir(path)?;
    let policy = export::read_policy(&dir)?;
    let model = tasks::load_model(policy.task, assets)?;
    let mut env = tasks::make_env(policy.task, model)?;
    evaluate(&policy, env.as_mut(), episodes, seed)
}

/// `erher-actor eval`: evaluates and prints the report on stdout.
pub fn cli(args: &EvalArgs) -> Result<EvalReport, EvalError> {
    let assets = match &args.assets {
        Some(dir) => tasks::assets_dir_from(Some(dir.clone()))?,
        None => tasks::find_assets_dir()?,
    };
    let report = evaluate_path(&args.checkpoint, &assets, args.episodes, args.seed)?;
    print!("{}", report.format(args.json));
    Ok(report)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;

    fn zero_policy(task: TaskId) -> PolicyExport {
        PolicyExport::zero(task, 8, 2, 3)
    }

    #[test]
    fn evaluation_is_reproducible_and_reported() {
        let Ok(assets) = tasks::find_assets_dir() else {
            println!("note: MuJoCo assets not installed; skipping");
            return;
        };
        let dir = tempfile::tempdir().unwrap();
        export::write_policy(&dir.path().join("policy"), &zero_policy(TaskId::FetchReach)).unwrap();
        let a = evaluate_path(dir.path(), &assets, 5, 1).unwrap();
        let b = evaluate_path(&dir.path().join("policy"), &assets, 5, 1).unwrap();
        assert_eq!(a, b);
        assert!((0.0..=1.0).contains(&a.success_rate) && a.mean_final_distance > 0.0, "{a:?}");
        let text = a.format(true);
        let lines: Vec<&str> = text.lines().collect();
        assert_eq!(lines.len(), 3, "{text}");
        assert!(lines[0].starts_with("success_rate: ") && lines[1].starts_with("mean_final_distance: "));
        let v: serde_json::Value = serde_json::from_str(lines[2]).unwrap();
        assert_eq!(v["task"], "fetch-reach");
        assert_eq!(v["episodes"], 5);
    }

    #[test]
    fn bad_paths_and_counts_are_bad_input() {
        let e = evaluate_path(Path::new("/no/such/ckpt"), Path::new("/tmp"), 5, 0).unwrap_err();
        assert!(e.is_bad_input() && e.to_string().contains("/no/such/ckpt"), "{e}");
        let e = evaluate_path(Path::new("/no/such/ckpt"), Path::new("/tmp"), 0, 0).unwrap_err();
        assert!(matches!(e, EvalError::NoEpisodes));
    }
}
