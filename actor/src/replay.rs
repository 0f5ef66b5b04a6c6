//! `erher-actor replay`: replays a golden reference file (format in `reference/README.md`) through
//! our envs with the file's injected randomness, and writes what our envs produce.
//!
//! For each episode: `reset_to(goal, object xy)`, then the actions as f64. The output is
//! `{"env_id", "episodes": [{"observation", "achieved_goal", "desired_goal", "reward",
//! "is_success"}]}` with index 0 after the reset (reward and is_success `null`) and index t after
//! step t. Both layouts are accepted: goal per episode or at the top level, object xy from
//! `qpos_after_reset[15:17]` or `qpos[0][15:17]`, actions per episode or at the top level.
//! `*Dense` env ids are replayed with the dense reward `−d`.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use erher_common::TaskId;
use erher_common::goal;
use serde_json::Value;

use crate::env::{EnvError, GoalEnv};
use crate::mujoco::Model;
use crate::tasks;

/// qpos index of the object's x in the Fetch tasks with an object (`object0:joint`).
const OBJECT_QPOS_X: usize = 15;

/// Command-line arguments of `erher-actor replay`.
#[derive(Debug, Clone, clap::Args)]
pub struct ReplayArgs {
    /// Golden reference file (JSON, format of reference/README.md).
    #[arg(long, value_name = "FILE.json")]
    pub reference: PathBuf,
    /// Where to write the replayed trajectories (JSON; written atomically).
    #[arg(long, value_name = "OUT.json")]
    pub out: PathBuf,
    /// MuJoCo assets directory [default: $ERHER_ASSETS, else <workspace>/.deps/assets].
    #[arg(long, value_name = "DIR")]
    pub assets: Option<PathBuf>,
}

/// Errors of the replay. Every message is one line and names the file.
#[derive(Debug, thiserror::Error)]
pub enum ReplayError {
    /// The reference file is missing, unreadable or malformed (bad input: exit code 2).
    #[error("{}: {msg}", file.display())]
    Input { file: PathBuf, msg: String },
    /// The env could not be built or stepped.
    #[error("{}: {err}", file.display())]
    Env { file: PathBuf, err: EnvError },
    /// The output could not be written.
    #[error("{}: cannot write: {err}", file.display())]
    Write { file: PathBuf, err: std::io::Error },
}

impl ReplayError {
    /// True for errors caused by the input (reference file, assets dir): exit code 2.
    pub fn is_bad_input(&self) -> bool {
        match self {
            ReplayError::Input { .. } => true,
            ReplayError::Env { err, .. } => matches!(err, EnvError::AssetsMissing(_)),
            ReplayError::Write { .. } => false,
        }
    }
}

/// The parts of a reference file the replay needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Reference {
    pub env_id: String,
    pub task: TaskId,
    /// `*Dense` id: the reward is `−d`.
    pub dense: bool,
    pub episodes: Vec<ReferenceEpisode>,
}

/// One episode's injected randomness and actions.
#[derive(Debug, Clone, PartialEq)]
pub struct ReferenceEpisode {
    pub goal: Vec<f64>,
    /// The object xy for tasks with an object.
    pub object_xy: Option<[f64; 2]>,
    pub actions: Vec<Vec<f64>>,
}

/// What the replay produced: the output file's content.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReplayOutput {
    pub env_id: String,
    pub episodes: Vec<ReplayEpisode>,
}

/// One replayed episode. `qpos`/`qvel`/`time` are kept for tests but not written.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct ReplayEpisode {
    pub observation: Vec<Vec<f64>>,
    pub achieved_goal: Vec<Vec<f64>>,
    pub desired_goal: Vec<Vec<f64>>,
    pub reward: Vec<Option<f64>>,
    pub is_success: Vec<Option<f64>>,
    #[serde(skip)]
    pub qpos: Vec<Vec<f64>>,
    #[serde(skip)]
    pub qvel: Vec<Vec<f64>>,
    #[serde(skip)]
    pub time: Vec<f64>,
    #[serde(skip)]
    pub truncated: Vec<bool>,
}

/// Largest magnitude of any number in a reference file.
pub const MAX_ABS: f64 = 1e4;

/// Field-path-aware JSON reader for one file.
struct Reader<'a> {
    file: &'a Path,
}

impl Reader<'_> {
    fn err(&self, path: &str, msg: impl std::fmt::Display) -> ReplayError {
        let msg = if path.is_empty() { msg.to_string() } else { format!("{path}: {msg}") };
        ReplayError::Input { file: self.file.to_path_buf(), msg }
    }

    fn kind(v: &Value) -> &'static str {
        match v {
            Value::Null => "null",
            Value::Bool(_) => "a boolean",
            Value::Number(_) => "a number",
            Value::String(_) => "a string",
            Value::Array(_) => "an array",
            Value::Object(_) => "an object",
        }
    }

    fn array<'v>(&self, v: &'v Value, path: &str) -> Result<&'v [Value], ReplayError> {
        v.as_array()
            .map(Vec::as_slice)
            .ok_or_else(|| self.err(path, format!("expected an array, got {}", Self::kind(v))))
    }

    /// A number within ±[`MAX_ABS`] (positions in metres, joint angles, actions: anything larger
    /// is corrupt, and would make the physics produce non-finite values).
    fn number(&self, v: &Value, path: &str) -> Result<f64, ReplayError> {
        let x = v.as_f64().ok_or_else(|| self.err(path, format!("expected a number, got {}", Self::kind(v))))?;
        if x.is_nan() || x.abs() > MAX_ABS {
            return Err(self.err(path, format!("expected a number within ±{MAX_ABS}, got {x:e}")));
        }
        Ok(x)
    }

    /// A vector of numbers, of length `len` if given (at least `min_len` otherwise).
    fn numbers(&self, v: &Value, path: &str, len: Option<usize>, min_len: usize) -> Result<Vec<f64>, ReplayError> {
        let a = self.array(v, path)?;
        match len {
            Some(n) if a.len() != n => {
                return Err(self.err(path, format!("expected {n} numbers, got {}", a.len())));
            }
            None if a.len() < min_len => {
                return Err(self.err(path, format!("expected at least {min_len} numbers, got {}", a.len())));
            }
            _ => {}
        }
        a.iter().enumerate().map(|(i, x)| self.number(x, &format!("{path}[{i}]"))).collect()
    }
}

/// Reads and validates a reference file.
pub fn parse_reference(file: &Path) -> Result<Reference, ReplayError> {
    let r = Reader { file };
    let text = erher_common::input::read_to_string(file).map_err(|e| r.err("", format!("cannot read: {e}")))?;
    let root: Value = serde_json::from_str(&text).map_err(|e| r.err("", format!("invalid JSON: {e}")))?;
    let top =
        root.as_object().ok_or_else(|| r.err("", format!("expected a JSON object, got {}", Reader::kind(&root))))?;

    let env_id = match top.get("env_id") {
        Some(Value::String(s)) => s.clone(),
        Some(v) => {
            return Err(r.err("env_id", format!("expected a string, got {}", Reader::kind(v))));
        }
        None => return Err(r.err("env_id", "missing")),
    };
    let dense = env_id.contains("Dense-");
    let task: TaskId = env_id.replacen("Dense-", "-", 1).parse().map_err(|e| r.err("env_id", e))?;
    let spec = task.spec();

    let top_goal = top.get("goal");
    let top_actions = top.get("actions");
    let episodes_v = top.get("episodes").ok_or_else(|| r.err("episodes", "missing"))?;
    let eps = r.array(episodes_v, "episodes")?;
    if eps.is_empty() {
        return Err(r.err("episodes", "expected at least one episode, got 0"));
    }

    let mut episodes = Vec::with_capacity(eps.len());
    for (i, ep) in eps.iter().enumerate() {
        let p = format!("episodes[{i}]");
        let obj = ep.as_object().ok_or_else(|| r.err(&p, format!("expected an object, got {}", Reader::kind(ep))))?;

        let goal = match (obj.get("goal"), top_goal) {
            (Some(g), _) => r.numbers(g, &format!("{p}.goal"), Some(spec.goal_dim), 0)?,
            (None, Some(g)) => r.numbers(g, "goal", Some(spec.goal_dim), 0)?,
            (None, None) => {
                return Err(r.err(&format!("{p}.goal"), "missing (and no top-level goal)"));
            }
        };

        let object_xy = if task.is_fetch() && task != TaskId::FetchReach {
            let (q, qp) = match obj.get("qpos_after_reset") {
                Some(q) => (q, format!("{p}.qpos_after_reset")),
                None => {
                    let qpos = obj.get("qpos").ok_or_else(|| {
                        r.err(&format!("{p}.qpos_after_reset"), "missing (and no qpos[0] for the object xy)")
                    })?;
                    let rows = r.array(qpos, &format!("{p}.qpos"))?;
                    let first = rows.first().ok_or_else(|| r.err(&format!("{p}.qpos"), "empty: no qpos[0]"))?;
                    (first, format!("{p}.qpos[0]"))
                }
            };
            let q = r.numbers(q, &qp, None, OBJECT_QPOS_X + 2)?;
            Some([q[OBJECT_QPOS_X], q[OBJECT_QPOS_X + 1]])
        } else {
            None
        };

        let (actions_v, ap) = match (obj.get("actions"), top_actions) {
            (Some(a), _) => (a, format!("{p}.actions")),
            (None, Some(a)) => (a, "actions".to_string()),
            (None, None) => {
                return Err(r.err(&format!("{p}.actions"), "missing (and no top-level actions)"));
            }
        };
        let rows = r.array(actions_v, &ap)?;
        if rows.len() > spec.max_episode_steps {
            return Err(
                r.err(&ap, format!("{} rows, at most {} (max_episode_steps)", rows.len(), spec.max_episode_steps))
            );
        }
        let actions = rows
            .iter()
            .enumerate()
            .map(|(t, row)| r.numbers(row, &format!("{ap}[{t}]"), Some(spec.act_dim), 0))
            .collect::<Result<Vec<_>, _>>()?;
        episodes.push(ReferenceEpisode { goal, object_xy, actions });
    }
    Ok(Reference { env_id, task, dense, episodes })
}

/// Replays a parsed reference on a model of its task.
pub fn replay(reference: &Reference, model: Arc<Model>) -> Result<Vec<ReplayEpisode>, EnvError> {
    let mut env = tasks::make_env(reference.task, model)?;
    let thr = reference.task.spec().distance_threshold;
    let mut out = Vec::with_capacity(reference.episodes.len());
    for ep in &reference.episodes {
        let n = ep.actions.len() + 1;
        let mut rec = ReplayEpisode {
            observation: Vec::with_capacity(n),
            achieved_goal: Vec::with_capacity(n),
            desired_goal: Vec::with_capacity(n),
            reward: Vec::with_capacity(n),
            is_success: Vec::with_capacity(n),
            qpos: Vec::with_capacity(n),
            qvel: Vec::with_capacity(n),
            time: Vec::with_capacity(n),
            truncated: Vec::with_capacity(n),
        };
        env.reset_to(&ep.goal, ep.object_xy)?;
        record(&mut rec, env.as_ref(), None, false);
        for a in &ep.actions {
            let o = env.step(a)?;
            let reward = if reference.dense {
                goal::dense_reward(&env.obs().achieved_goal, &env.obs().desired_goal)
            } else {
                debug_assert_eq!(
                    o.reward.to_bits(),
                    goal::sparse_reward(&env.obs().achieved_goal, &ep.goal, thr).to_bits()
                );
                o.reward
            };
            record(&mut rec, env.as_ref(), Some((reward, o.is_success)), o.truncated);
        }
        out.push(rec);
    }
    Ok(out)
}

fn record(rec: &mut ReplayEpisode, env: &(dyn GoalEnv + Send), step: Option<(f64, bool)>, truncated: bool) {
    let obs = env.obs();
    rec.observation.push(obs.observation.clone());
    rec.achieved_goal.push(obs.achieved_goal.clone());
    rec.desired_goal.push(obs.desired_goal.clone());
    rec.reward.push(step.map(|(r, _)| r));
    rec.is_success.push(step.map(|(_, s)| if s { 1.0 } else { 0.0 }));
    rec.qpos.push(env.data().qpos().to_vec());
    rec.qvel.push(env.data().qvel().to_vec());
    rec.time.push(env.data().time());
    rec.truncated.push(truncated);
}

/// Parses `reference`, loads the task's model from `assets`, and replays every episode.
pub fn replay_file(reference: &Path, assets: &Path) -> Result<ReplayOutput, ReplayError> {
    let parsed = parse_reference(reference)?;
    let env_err = |err| ReplayError::Env { file: reference.to_path_buf(), err };
    let model = tasks::load_model(parsed.task, assets).map_err(env_err)?;
    let episodes = replay(&parsed, model).map_err(env_err)?;
    Ok(ReplayOutput { env_id: parsed.env_id, episodes })
}

/// Writes `value` as JSON to `out` atomically (see [`erher_common::atomic`]).
pub fn write_json_atomic<T: serde::Serialize>(out: &Path, value: &T) -> Result<(), ReplayError> {
    let werr = |err| ReplayError::Write { file: out.to_path_buf(), err };
    let mut bytes = serde_json::to_vec(value).map_err(|e| werr(e.into()))?;
    bytes.push(b'\n');
    erher_common::atomic::write_atomic(out, &bytes).map_err(werr)
}

/// `erher-actor replay`: replay `reference` and write the result to `out`.
pub fn run(reference: &Path, out: &Path, assets: &Path) -> Result<ReplayOutput, ReplayError> {
    let output = replay_file(reference, assets)?;
    write_json_atomic(out, &output)?;
    Ok(output)
}

/// Entry point of the subcommand: resolves the assets directory and runs [`run`].
pub fn cli(args: &ReplayArgs) -> Result<(), ReplayError> {
    if let Some(kind) = erher_common::atomic::non_regular_kind(&args.out) {
        let msg = format!("--out is {kind}; only a regular file is replaced (give the path of a file to write)");
        return Err(ReplayError::Input { file: args.out.clone(), msg });
    }
    let assets = match &args.assets {
        Some(a) => tasks::assets_dir_from(Some(a.clone())),
        None => tasks::find_assets_dir(),
    }
    .map_err(|err| ReplayError::Env { file: args.reference.clone(), err })?;
    let output = run(&args.reference, &args.out, &assets)?;
    let steps: usize = output.episodes.iter().map(|e| e.reward.len().saturating_sub(1)).sum();
    tracing::info!(
        env_id = %output.env_id,
        episodes = output.episodes.len(),
        steps,
        out = %args.out.display(),
        "replay written"
    );
    Ok(())
}
