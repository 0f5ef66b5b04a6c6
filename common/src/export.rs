//! The policy export: the actor network and its normalizer statistics as three files in one
//! directory, loadable from Python with numpy alone (`deploy/load_policy.py`) or with onnxruntime.
//!
//! - `policy.safetensors`: little-endian f32 tensors `actor.l{i}.weight` `[out, in]`,
//!   `actor.l{i}.bias` `[out]` for each layer `i` from 0, then `obs_mean`, `obs_std`, `goal_mean`,
//!   `goal_std` (`[obs_dim]` / `[goal_dim]`). Its `__metadata__` repeats `format`,
//!   `format_version` and `policy_version`, so a torn pair of files is detected.
//! - `policy.json` ([`PolicyMeta`]): format version, task name and gym id, dimensions, hidden sizes,
//!   `max_u`, `clip_obs`, `norm_clip`, `policy_version`, the tensor names in layer order, the
//!   activation and input conventions, and the observation and goal layouts of the task.
//! - `policy.onnx` ([`crate::onnx`]): the same actor as one ONNX graph, raw `observation` and
//!   `desired_goal` in, `action` out, with the normalizer and the output scaling inside (for
//!   onnxruntime and the deployment stacks that take ONNX; `deploy/check_onnx.py`).
//!
//! The forward pass is the one of [`crate::policy`]: `x = [clip((clip(o, ±clip_obs) − obs_mean) /
//! obs_std, ±norm_clip), same for g]`, ReLU hidden layers, `max_u · tanh` output.
//!
//! The files are written into a staging folder that then takes the export's place in one step
//! ([`write_policy`]): readers and a kill at any moment see a whole export, old or new.
//! [`read_policy`] validates everything and names the file and tensor of any problem.

use std::collections::HashMap;

use std::path::{Path, PathBuf};

use serde::{Deserialize, Serialize};

use crate::normalizer::{NormClip, NormStats};
use crate::policy::{ActorPolicy, MlpShape, PolicyError};
use crate::task::TaskId;
use crate::wire::{PolicySnapshot, WeightsMsg};

/// Value of the `format` field of both files.
pub const FORMAT: &str = "erher-policy";
/// Version of the export format this code writes and reads.
pub const FORMAT_VERSION: u32 = 2;
/// The tensors file inside an export directory.
pub const TENSORS_FILE: &str = "policy.safetensors";
/// The metadata file inside an export directory.
pub const META_FILE: &str = "policy.json";
/// The ONNX model inside an export directory ([`crate::onnx`]).
pub const ONNX_FILE: &str = "policy.onnx";
/// The subdirectory of a run or checkpoint directory that holds its export.
pub const POLICY_SUBDIR: &str = "policy";
/// The activation convention recorded in `policy.json`.
pub const ACTIVATION: &str = "relu hidden, max_u*tanh output";
/// The input convention recorded in `policy.json`.
pub const INPUT_ORDER: &str = "[clip((clip(o,±clip_obs)-obs_mean)/obs_std,±norm_clip), same for g]";

/// Why an export cannot be written or read. Every variant names the file (and tensor).
#[derive(Debug, thiserror::Error)]
pub enum ExportError {
    #[error("{}: {op}: {source}", path.display())]
    Io { path: PathBuf, op: &'static str, source: std::io::Error },
    #[error("{}: {message}", path.display())]
    Format { path: PathBuf, message: String },
    #[error("{}: tensor `{tensor}`: {message}", path.display())]
    Tensor { path: PathBuf, tensor: String, message: String },
    #[error("{}: no {TENSORS_FILE} + {META_FILE} there nor in its `{POLICY_SUBDIR}/` subdirectory", path.display())]
    NotAnExport { path: PathBuf },
    #[error("invalid policy export: {0}")]
    Invalid(String),
    #[error("policy export does not make an actor: {0}")]
    Policy(#[from] PolicyError),
}

/// One `{name, start, len}` entry of an observation or goal layout.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct LayoutEntry {
    pub name: String,
    pub start: usize,
    pub len: usize,
}

/// The contents of `policy.json`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct PolicyMeta {
    pub format: String,
    pub format_version: u32,
    pub task: TaskId,
    pub gym_id: String,
    pub obs_dim: usize,
    pub goal_dim: usize,
    pub act_dim: usize,
    /// Hidden layer sizes, input side first.
    pub hidden: Vec<usize>,
    pub max_u: f32,
    pub clip_obs: f32,
    pub norm_clip: f32,
    pub policy_version: u64,
    /// Tensor names in forward order: layers first, then the normalizer statistics.
    pub tensors: Vec<String>,
    pub activation: String,
    pub input: String,
    pub observation_layout: Vec<LayoutEntry>,
    pub goal_layout: Vec<LayoutEntry>,
    /// CRC-32 (IEEE, as zlib's) of `policy.safetensors`, 8 hex digits: a flipped bit in the
    /// tensors is refused at load, as in checkpoints.
    pub tensors_crc32: String,
}

/// Largest hidden layer and depth an export may declare (as the config allows).
pub const MAX_HIDDEN: usize = 4096;
pub const MAX_LAYERS: usize = 8;

/// A deterministic actor with everything needed to run it outside erher.
#[derive(Debug, Clone, PartialEq)]
pub struct PolicyExport {
    pub task: TaskId,
    /// Layer sizes: `obs_dim + goal_dim`, hidden..., `act_dim`.
    pub shape: MlpShape,
    /// Flat parameters in the layout of [`crate::policy`].
    pub params: Vec<f32>,
    pub obs_stats: NormStats,
    pub goal_stats: NormStats,
    pub clip: NormClip,
    pub max_u: f32,
    pub policy_version: u64,
}

impl PolicyExport {
    /// A policy of `task` that always outputs 0: zero weights (`layers × hidden` ReLU units),
    /// identity statistics. The starting point of a random policy (with `random_eps = 1`) and a
    /// fixed, known policy for tests.
    pub fn zero(task: TaskId, hidden: usize, layers: usize, policy_version: u64) -> PolicyExport {
        let s = task.spec();
        let shape = MlpShape::new(s.obs_dim + s.goal_dim, hidden, layers, s.act_dim);
        PolicyExport {
            task,
            params: vec![0.0; shape.n_params()],
            shape,
            obs_stats: NormStats::identity(s.obs_dim),
            goal_stats: NormStats::identity(s.goal_dim),
            clip: NormClip::default(),
            max_u: 1.0,
            policy_version,
        }
    }
}

type Layout = &'static [(&'static str, usize, usize)];

/// tasks.md §4.8 (Push / PickAndPlace / Slide).
const FETCH_OBJECT_OBS: Layout = &[
    ("grip_pos", 0, 3),
    ("object_pos", 3, 3),
    ("object_rel_pos", 6, 3),
    ("gripper_state", 9, 2),
    ("object_rot", 11, 3),
    ("object_velp", 14, 3),
    ("object_velr", 17, 3),
    ("grip_velp", 20, 3),
    ("gripper_vel", 23, 2),
];
/// tasks.md §4.8 (Reach).
const FETCH_REACH_OBS: Layout =
    &[("grip_pos", 0, 3), ("gripper_state", 3, 2), ("grip_velp", 5, 3), ("gripper_vel", 8, 2)];
/// tasks.md §5.6.
const HAND_OBS: Layout = &[("robot_qpos", 0, 24), ("robot_qvel", 24, 24), ("achieved_goal", 48, 15)];
const FETCH_OBJECT_GOAL: Layout = &[("object_pos", 0, 3)];
const FETCH_REACH_GOAL: Layout = &[("grip_pos", 0, 3)];
const HAND_GOAL: Layout =
    &[("ff_tip_pos", 0, 3), ("mf_tip_pos", 3, 3), ("rf_tip_pos", 6, 3), ("lf_tip_pos", 9, 3), ("th_tip_pos", 12, 3)];

fn to_entries(l: Layout) -> Vec<LayoutEntry> {
    l.iter().map(|&(name, start, len)| LayoutEntry { name: name.to_string(), start, len }).collect()
}

/// The observation layout of `task` (tasks.md §4.8, §5.6).
pub fn observation_layout(task: TaskId) -> Vec<LayoutEntry> {
    to_entries(match task {
        TaskId::FetchReach => FETCH_REACH_OBS,
        TaskId::HandReach => HAND_OBS,
        _ => FETCH_OBJECT_OBS,
    })
}

/// The desired/achieved goal layout of `task`.
pub fn goal_layout(task: TaskId) -> Vec<LayoutEntry> {
    to_entries(match task {
        TaskId::FetchReach => FETCH_REACH_GOAL,
        TaskId::HandReach => HAND_GOAL,
        _ => FETCH_OBJECT_GOAL,
    })
}

/// The tensor names of an actor of `shape`, in forward order.
pub fn tensor_names(shape: &MlpShape) -> Vec<String> {
    let n_layers = shape.0.len().saturating_sub(1);
    let mut names = Vec::with_capacity(2 * n_layers + 4);
    for i in 0..n_layers {
        names.push(format!("actor.l{i}.weight"));
        names.push(format!("actor.l{i}.bias"));
    }
    names.extend(["obs_mean", "obs_std", "goal_mean", "goal_std"].map(String::from));
    names
}

impl PolicyExport {
    /// An export of the weights an actor received (`shape`, `clip` and `max_u` come from the
    /// run's config).
    pub fn from_weights(msg: &WeightsMsg, shape: MlpShape, clip: NormClip, max_u: f32) -> Self {
        PolicyExport {
            task: msg.task,
            shape,
            params: msg.policy.params.clone(),
            obs_stats: NormStats { mean: msg.policy.obs_mean.clone(), std: msg.policy.obs_std.clone() },
            goal_stats: NormStats { mean: msg.policy.goal_mean.clone(), std: msg.policy.goal_std.clone() },
            clip,
            max_u,
            policy_version: msg.version,
        }
    }

    /// The weights message carrying this policy (what the learner broadcasts).
    pub fn to_weights_msg(&self) -> WeightsMsg {
        WeightsMsg {
            policy: PolicySnapshot {
                params: self.params.clone(),
                obs_mean: self.obs_stats.mean.clone(),
                obs_std: self.obs_stats.std.clone(),
                goal_mean: self.goal_stats.mean.clone(),
                goal_std: self.goal_stats.std.clone(),
            },
            version: self.policy_version,
            ..WeightsMsg::empty(self.task)
        }
    }

    /// The hidden layer sizes.
    pub fn hidden(&self) -> &[usize] {
        let s = &self.shape.0;
        if s.len() >= 2 { &s[1..s.len() - 1] } else { &[] }
    }

    /// Checks shapes against the task, finiteness, positive stds and positive constants.
    pub fn validate(&self) -> Result<(), ExportError> {
        let spec = self.task.spec();
        let s = &self.shape.0;
        let bad = |m: String| Err(ExportError::Invalid(m));
        if s.len() < 2 || s.contains(&0) {
            return bad(format!("layer sizes {s:?} need an input, an output and no empty layer"));
        }
        if s[0] != spec.obs_dim + spec.goal_dim || s[s.len() - 1] != spec.act_dim {
            return bad(format!(
                "layer sizes {s:?} do not fit {} (input {} + {}, output {})",
                spec.gym_id, spec.obs_dim, spec.goal_dim, spec.act_dim
            ));
        }
        if self.params.len() != self.shape.n_params() {
            return bad(format!("{} parameters, layers {s:?} need {}", self.params.len(), self.shape.n_params()));
        }
        for (name, v, dim) in [
            ("obs_mean", &self.obs_stats.mean, spec.obs_dim),
            ("obs_std", &self.obs_stats.std, spec.obs_dim),
            ("goal_mean", &self.goal_stats.mean, spec.goal_dim),
            ("goal_std", &self.goal_stats.std, spec.goal_dim),
        ] {
            if v.len() != dim {
                return bad(format!("{name} has {} values, {} needs {dim}", v.len(), spec.gym_id));
            }
        }
        for (name, v) in [
            ("params", &self.params),
            ("obs_mean", &self.obs_stats.mean),
            ("obs_std", &self.obs_stats.std),
            ("goal_mean", &self.goal_stats.mean),
            ("goal_std", &self.goal_stats.std),
        ] {
            if let Some(i) = v.iter().position(|x| !x.is_finite()) {
                return bad(format!("{name}[{i}] = {} is not finite", v[i]));
            }
        }
        for (name, v) in [("obs_std", &self.obs_stats.std), ("goal_std", &self.goal_stats.std)] {
            if let Some(i) = v.iter().position(|&x| x <= 0.0) {
                return bad(format!("{name}[{i}] = {} is not positive", v[i]));
            }
        }
        for (name, v) in [("max_u", self.max_u), ("clip_obs", self.clip.clip_obs), ("norm_clip", self.clip.clip)] {
            if !(v > 0.0 && v.is_finite()) {
                return bad(format!("{name} = {v} must be a positive number"));
            }
        }
        Ok(())
    }

    /// The `policy.json` contents of this export.
    pub fn meta(&self, tensors_crc32: u32) -> PolicyMeta {
        let spec = self.task.spec();
        PolicyMeta {
            format: FORMAT.to_string(),
            format_version: FORMAT_VERSION,
            task: self.task,
            gym_id: spec.gym_id.to_string(),
            obs_dim: spec.obs_dim,
            goal_dim: spec.goal_dim,
            act_dim: spec.act_dim,
            hidden: self.hidden().to_vec(),
            max_u: self.max_u,
            clip_obs: self.clip.clip_obs,
            norm_clip: self.clip.clip,
            policy_version: self.policy_version,
            tensors: tensor_names(&self.shape),
            activation: ACTIVATION.to_string(),
            input: INPUT_ORDER.to_string(),
            observation_layout: observation_layout(self.task),
            goal_layout: goal_layout(self.task),
            tensors_crc32: format!("{tensors_crc32:08x}"),
        }
    }

    /// The tensors in forward order: `(name, shape, values)`.
    fn tensors(&self) -> Vec<(String, Vec<usize>, &[f32])> {
        let mut out = Vec::new();
        for (i, (w_off, b_off, n_in, n_out)) in self.shape.layers().into_iter().enumerate() {
            out.push((format!("actor.l{i}.weight"), vec![n_out, n_in], &self.params[w_off..w_off + n_in * n_out]));
            out.push((format!("actor.l{i}.bias"), vec![n_out], &self.params[b_off..b_off + n_out]));
        }
        let (o, g) = (self.obs_stats.dim(), self.goal_stats.dim());
        out.push(("obs_mean".into(), vec![o], &self.obs_stats.mean[..]));
        out.push(("obs_std".into(), vec![o], &self.obs_stats.std[..]));
        out.push(("goal_mean".into(), vec![g], &self.goal_stats.mean[..]));
        out.push(("goal_std".into(), vec![g], &self.goal_stats.std[..]));
        out
    }

    /// The `policy.safetensors` bytes of this (validated) export.
    fn safetensors_bytes(&self, path: &Path) -> Result<Vec<u8>, ExportError> {
        let tensors = self.tensors();
        let bytes: Vec<Vec<u8>> =
            tensors.iter().map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
        let fail = |tensor: &str, e: safetensors::SafeTensorError| ExportError::Tensor {
            path: path.to_path_buf(),
            tensor: tensor.to_string(),
            message: e.to_string(),
        };
        let mut views = Vec::with_capacity(tensors.len());
        for ((name, shape, _), b) in tensors.iter().zip(&bytes) {
            let view = safetensors::tensor::TensorView::new(safetensors::Dtype::F32, shape.clone(), b)
                .map_err(|e| fail(name, e))?;
            views.push((name.clone(), view));
        }
        let info = HashMap::from([
            ("format".to_string(), FORMAT.to_string()),
            ("format_version".to_string(), FORMAT_VERSION.to_string()),
            ("policy_version".to_string(), self.policy_version.to_string()),
            ("task".to_string(), self.task.name().to_string()),
        ]);
        safetensors::serialize(views, Some(info))
            .map_err(|e| ExportError::Format { path: path.to_path_buf(), message: format!("cannot serialize: {e}") })
    }

    /// The deterministic actor of this export.
    pub fn to_actor_policy(&self) -> Result<ActorPolicy, ExportError> {
        self.validate()?;
        Ok(ActorPolicy::new(
            self.shape.clone(),
            self.params.clone(),
            self.obs_stats.clone(),
            self.goal_stats.clone(),
            self.clip,
            self.max_u,
        )?)
    }
}

/// Writes `policy.safetensors`, `policy.onnx` and `policy.json` as the export directory `dir`,
/// whole: the files are written into a fresh sibling directory (`.<name>.new-<pid>`), which then takes `dir`'s place in
/// one step (Linux `renameat2(RENAME_EXCHANGE)`, or a rename when there is no `dir` yet), and the
/// old pair is removed. A kill at any moment leaves `dir` holding a whole pair, the old or the
/// new, and at most a leftover staging folder, which the next export removes.
///
/// Where the filesystem cannot exchange two paths, the files are written in place, tensors first and
/// `policy.json` last: a crash in between leaves a pair whose `policy_version`s differ, which
/// [`read_policy`] refuses.
pub fn write_policy(dir: &Path, export: &PolicyExport) -> Result<(), ExportError> {
    export.validate()?;
    if dir.exists() && !dir.is_dir() {
        return Err(ExportError::Io {
            path: dir.to_path_buf(),
            op: "cannot export into",
            source: std::io::Error::other("not a directory"),
        });
    }
    let staging = stage_policy(dir, export)?;
    if !dir.exists() {
        std::fs::rename(&staging, dir).map_err(io_error(dir, "cannot move the new export into place"))?;
    } else {
        match exchange(&staging, dir) {
            Ok(()) => {}
            Err(e) if matches!(e.raw_os_error(), Some(libc::EINVAL | libc::ENOSYS | libc::EOPNOTSUPP)) => {
                let _ = std::fs::remove_dir_all(&staging);
                return write_pair(dir, export);
            }
            Err(e) => return Err(io_error(dir, "cannot swap the new export into place")(e)),
        }
        // `staging` now holds the old pair.
        let _ = std::fs::remove_dir_all(&staging);
    }
    crate::atomic::sync_parent(dir).map_err(io_error(dir, "cannot sync the directory of"))
}

/// Writes the export into a fresh staging folder beside `dir` (removing earlier sessions'
/// leftovers first) and returns it.
fn stage_policy(dir: &Path, export: &PolicyExport) -> Result<PathBuf, ExportError> {
    let parent = match dir.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    let name = dir.file_name().map_or_else(|| "policy".into(), |n| n.to_string_lossy().into_owned());
    std::fs::create_dir_all(&parent).map_err(io_error(&parent, "cannot create directory"))?;
    let prefix = format!(".{name}.new-");
    if let Ok(entries) = std::fs::read_dir(&parent) {
        for e in entries.flatten() {
            if e.file_name().to_string_lossy().starts_with(&prefix) {
                let _ = std::fs::remove_dir_all(e.path());
            }
        }
    }
    let staging = parent.join(format!("{prefix}{}", std::process::id()));
    std::fs::create_dir(&staging).map_err(io_error(&staging, "cannot create directory"))?;
    write_pair(&staging, export)?;
    Ok(staging)
}

/// An I/O error of `op` on `path`, as a `map_err` argument.
fn io_error(path: &Path, op: &'static str) -> impl FnOnce(std::io::Error) -> ExportError {
    let path = path.to_path_buf();
    move |source| ExportError::Io { path, op, source }
}

/// Swaps the two paths in one step (both must exist).
fn exchange(a: &Path, b: &Path) -> std::io::Result<()> {
    use std::os::unix::ffi::OsStrExt as _;
    let c = |p: &Path| std::ffi::CString::new(p.as_os_str().as_bytes()).map_err(std::io::Error::other);
    let (ca, cb) = (c(a)?, c(b)?);
    // SAFETY: both are valid NUL-terminated paths that outlive the call.
    let rc =
        unsafe { libc::renameat2(libc::AT_FDCWD, ca.as_ptr(), libc::AT_FDCWD, cb.as_ptr(), libc::RENAME_EXCHANGE) };
    if rc == 0 { Ok(()) } else { Err(std::io::Error::last_os_error()) }
}

/// Writes the three files into `dir` (created if needed), each atomically: tensors first,
/// `policy.onnx`, then `policy.json`.
fn write_pair(dir: &Path, export: &PolicyExport) -> Result<(), ExportError> {
    std::fs::create_dir_all(dir).map_err(|source| ExportError::Io {
        path: dir.to_path_buf(),
        op: "cannot create directory",
        source,
    })?;
    let tensors_path = dir.join(TENSORS_FILE);
    let bytes = export.safetensors_bytes(&tensors_path)?;
    write_atomic(&tensors_path, &bytes)?;
    let onnx_path = dir.join(ONNX_FILE);
    let onnx = crate::onnx::to_bytes(export)
        .map_err(|e| ExportError::Format { path: onnx_path.clone(), message: e.to_string() })?;
    write_atomic(&onnx_path, &onnx)?;
    let meta_path = dir.join(META_FILE);
    let mut json = serde_json::to_vec_pretty(&export.meta(crc32fast::hash(&bytes)))
        .map_err(|e| ExportError::Format { path: meta_path.clone(), message: format!("cannot serialize: {e}") })?;
    json.push(b'\n');
    write_atomic(&meta_path, &json)
}

/// Writes `bytes` to `path` atomically ([`crate::atomic`]).
pub fn write_atomic(path: &Path, bytes: &[u8]) -> Result<(), ExportError> {
    crate::atomic::write_atomic(path, bytes).map_err(|source| ExportError::Io {
        path: path.to_path_buf(),
        op: "cannot write",
        source,
    })
}

/// The export directory for `path`: `path` itself if it holds `policy.safetensors`, else
/// `path/policy/` if that does (a run or checkpoint directory).
pub fn find_policy_dir(path: &Path) -> Result<PathBuf, ExportError> {
    if path.join(TENSORS_FILE).is_file() {
        return Ok(path.to_path_buf());
    }
    let sub = path.join(POLICY_SUBDIR);
    if sub.join(TENSORS_FILE).is_file() {
        return Ok(sub);
    }
    Err(ExportError::NotAnExport { path: path.to_path_buf() })
}

fn read_file(path: &Path) -> Result<Vec<u8>, ExportError> {
    crate::input::read(path).map_err(|source| ExportError::Io { path: path.to_path_buf(), op: "cannot read", source })
}

/// Reads and validates the export in `dir` (exactly that directory; see [`find_policy_dir`]).
pub fn read_policy(dir: &Path) -> Result<PolicyExport, ExportError> {
    let meta_path = dir.join(META_FILE);
    let tensors_path = dir.join(TENSORS_FILE);
    let meta_err = |message: String| ExportError::Format { path: meta_path.clone(), message };

    let text = read_file(&meta_path)?;
    let meta: PolicyMeta = serde_json::from_slice(&text).map_err(|e| meta_err(format!("invalid policy.json: {e}")))?;
    if meta.format != FORMAT || meta.format_version != FORMAT_VERSION {
        return Err(meta_err(format!(
            "format {} version {} is not {FORMAT} version {FORMAT_VERSION}",
            meta.format, meta.format_version
        )));
    }
    let task = meta.task;
    let spec = task.spec();
    if meta.gym_id != spec.gym_id {
        return Err(meta_err(format!("gym_id {} does not match task {task} ({})", meta.gym_id, spec.gym_id)));
    }
    for (key, got, want) in [
        ("obs_dim", meta.obs_dim, spec.obs_dim),
        ("goal_dim", meta.goal_dim, spec.goal_dim),
        ("act_dim", meta.act_dim, spec.act_dim),
    ] {
        if got != want {
            return Err(meta_err(format!("{key} is {got}, {} has {want}", spec.gym_id)));
        }
    }
    if meta.hidden.contains(&0) || meta.hidden.len() > MAX_LAYERS || meta.hidden.iter().any(|&h| h > MAX_HIDDEN) {
        return Err(meta_err(format!(
            "hidden sizes {:?} are not a valid network (1..={MAX_LAYERS} layers of 1..={MAX_HIDDEN})",
            meta.hidden
        )));
    }
    let mut sizes = vec![spec.obs_dim + spec.goal_dim];
    sizes.extend(&meta.hidden);
    sizes.push(spec.act_dim);
    let shape = MlpShape(sizes);
    let names = tensor_names(&shape);
    if meta.tensors != names {
        return Err(meta_err(format!("tensors {:?} are not the expected {:?}", meta.tensors, names)));
    }
    if meta.activation != ACTIVATION || meta.input != INPUT_ORDER {
        return Err(meta_err(format!(
            "activation `{}` / input `{}` are not `{ACTIVATION}` / `{INPUT_ORDER}`",
            meta.activation, meta.input
        )));
    }
    if meta.observation_layout != observation_layout(task) || meta.goal_layout != goal_layout(task) {
        return Err(meta_err(format!("observation or goal layout differs from the {} layout", spec.gym_id)));
    }

    let bytes = read_file(&tensors_path)?;
    let crc = format!("{:08x}", crc32fast::hash(&bytes));
    if crc != meta.tensors_crc32 {
        return Err(ExportError::Format {
            path: tensors_path.clone(),
            message: format!(
                "CRC-32 {crc} does not match {META_FILE}'s tensors_crc32 {} (truncated, corrupted, or not this \
                 export's tensors)",
                meta.tensors_crc32
            ),
        });
    }
    let st = safetensors::SafeTensors::deserialize(&bytes).map_err(|e| ExportError::Format {
        path: tensors_path.clone(),
        message: format!("not a valid safetensors file (truncated or corrupt?): {e}"),
    })?;
    let (_, st_meta) = safetensors::SafeTensors::read_metadata(&bytes)
        .map_err(|e| ExportError::Format { path: tensors_path.clone(), message: e.to_string() })?;
    let stored_version = st_meta.metadata().as_ref().and_then(|m| m.get("policy_version")).cloned();
    if stored_version.as_deref() != Some(meta.policy_version.to_string().as_str()) {
        return Err(ExportError::Format {
            path: tensors_path.clone(),
            message: format!(
                "policy_version {} does not match {META_FILE}'s {} (a torn or mixed export)",
                stored_version.as_deref().unwrap_or("(missing)"),
                meta.policy_version
            ),
        });
    }
    if let Some(extra) = st.names().into_iter().find(|n| !names.iter().any(|m| m == n)) {
        return Err(ExportError::Tensor {
            path: tensors_path.clone(),
            tensor: extra.to_string(),
            message: "unexpected tensor".into(),
        });
    }

    let tensor_err = |tensor: &str, message: String| ExportError::Tensor {
        path: tensors_path.clone(),
        tensor: tensor.into(),
        message,
    };
    let read = |name: &str, want: &[usize]| -> Result<Vec<f32>, ExportError> {
        let view = st.tensor(name).map_err(|_| tensor_err(name, "missing".into()))?;
        if view.dtype() != safetensors::Dtype::F32 {
            return Err(tensor_err(name, format!("dtype {:?}, expected F32", view.dtype())));
        }
        if view.shape() != want {
            return Err(tensor_err(name, format!("shape {:?}, expected {want:?}", view.shape())));
        }
        let v: Vec<f32> = view.data().chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect();
        if let Some(i) = v.iter().position(|x| !x.is_finite()) {
            return Err(tensor_err(name, format!("value [{i}] = {} is not finite", v[i])));
        }
        Ok(v)
    };
    let mut params = Vec::with_capacity(shape.n_params());
    for (i, (_, _, n_in, n_out)) in shape.layers().into_iter().enumerate() {
        params.extend(read(&format!("actor.l{i}.weight"), &[n_out, n_in])?);
        params.extend(read(&format!("actor.l{i}.bias"), &[n_out])?);
    }
    let obs_stats = NormStats { mean: read("obs_mean", &[spec.obs_dim])?, std: read("obs_std", &[spec.obs_dim])? };
    let goal_stats = NormStats { mean: read("goal_mean", &[spec.goal_dim])?, std: read("goal_std", &[spec.goal_dim])? };
    for (name, v) in [("obs_std", &obs_stats.std), ("goal_std", &goal_stats.std)] {
        if let Some(i) = v.iter().position(|&x| x <= 0.0) {
            return Err(tensor_err(name, format!("value [{i}] = {} is not positive", v[i])));
        }
    }
    let export = PolicyExport {
        task,
        shape,
        params,
        obs_stats,
        goal_stats,
        clip: NormClip { clip_obs: meta.clip_obs, clip: meta.norm_clip },
        max_u: meta.max_u,
        policy_version: meta.policy_version,
    };
    export.validate().map_err(|e| meta_err(e.to_string()))?;
    Ok(export)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
pub(crate) mod tests {
    use super::*;
    use rand::{Rng, SeedableRng};

    /// A random valid export of `task` with small hidden layers.
    pub(crate) fn random_export(task: TaskId, seed: u64) -> PolicyExport {
        let spec = task.spec();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let shape = MlpShape::new(spec.obs_dim + spec.goal_dim, 16, 2, spec.act_dim);
        let params = (0..shape.n_params()).map(|_| rng.random_range(-0.5f32..0.5)).collect();
        let stats = |rng: &mut rand_chacha::ChaCha8Rng, d: usize| NormStats {
            mean: (0..d).map(|_| rng.random_range(-1.0f32..1.0)).collect(),
            std: (0..d).map(|_| rng.random_range(0.1f32..2.0)).collect(),
        };
        let obs_stats = stats(&mut rng, spec.obs_dim);
        let goal_stats = stats(&mut rng, spec.goal_dim);
        PolicyExport {
            task,
            shape,
            params,
            obs_stats,
            goal_stats,
            clip: NormClip { clip_obs: 200.0, clip: 5.0 },
            max_u: 1.0,
            policy_version: 42,
        }
    }

    #[test]
    fn round_trip_is_exact_and_acts_the_same() {
        let dir = tempfile::tempdir().unwrap();
        for (i, task) in TaskId::ALL.into_iter().enumerate() {
            let e = random_export(task, i as u64);
            let d = dir.path().join(task.name());
            write_policy(&d, &e).unwrap();
            let back = read_policy(&d).unwrap();
            assert_eq!(back, e);
            let onnx = std::fs::read(d.join(ONNX_FILE)).unwrap();
            assert_eq!(onnx, crate::onnx::to_bytes(&e).unwrap(), "{task}: {ONNX_FILE} is the export's model");
            let (mut a, mut b) = (e.to_actor_policy().unwrap(), back.to_actor_policy().unwrap());
            let spec = task.spec();
            let o: Vec<f32> = (0..spec.obs_dim).map(|k| (k as f32 * 0.3).sin()).collect();
            let g: Vec<f32> = (0..spec.goal_dim).map(|k| (k as f32 * 0.7).cos()).collect();
            let (mut ua, mut ub) = (vec![0.0; spec.act_dim], vec![0.0; spec.act_dim]);
            a.act(&o, &g, &mut ua);
            b.act(&o, &g, &mut ub);
            assert_eq!(ua, ub);
        }
        // No temporary files are left behind.
        let leftovers: Vec<_> = std::fs::read_dir(dir.path().join("fetch-push"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(leftovers.len(), 3, "{leftovers:?}");
    }

    #[test]
    fn meta_describes_the_network_and_layout() {
        let e = random_export(TaskId::FetchPush, 1);
        let m = e.meta(0);
        assert_eq!(m.hidden, vec![16, 16]);
        assert_eq!(m.tensors.first().map(String::as_str), Some("actor.l0.weight"));
        assert_eq!(m.tensors.len(), 3 * 2 + 4);
        for task in TaskId::ALL {
            for (layout, dim) in
                [(observation_layout(task), task.spec().obs_dim), (goal_layout(task), task.spec().goal_dim)]
            {
                let mut next = 0;
                for entry in &layout {
                    assert_eq!(entry.start, next, "{task}: {layout:?}");
                    next += entry.len;
                }
                assert_eq!(next, dim, "{task}");
            }
        }
    }

    /// issue 25: a kill between the two renames of the in-place write left a torn export.
    #[test]
    fn an_export_killed_at_any_step_leaves_a_whole_pair_and_the_next_one_cleans_up() {
        let root = tempfile::tempdir().unwrap();
        let dir = root.path().join(POLICY_SUBDIR);
        let mut old = random_export(TaskId::FetchReach, 1);
        old.policy_version = 1;
        let mut new = random_export(TaskId::FetchReach, 2);
        new.policy_version = 2;
        write_policy(&dir, &old).unwrap();
        // Killed once the new pair is staged, before the swap: the old pair, whole.
        let staged = stage_policy(&dir, &new).unwrap();
        assert_eq!(read_policy(&dir).unwrap().policy_version, 1);
        // Killed after the swap, before the old pair is removed: the new pair, whole.
        exchange(&staged, &dir).unwrap();
        assert_eq!(read_policy(&dir).unwrap().policy_version, 2);
        // The next export removes the leftover: only the export is left.
        write_policy(&dir, &old).unwrap();
        assert_eq!(read_policy(&dir).unwrap().policy_version, 1);
        let names: Vec<String> =
            std::fs::read_dir(root.path()).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into()).collect();
        assert_eq!(names, [POLICY_SUBDIR]);
        let inside: Vec<String> =
            std::fs::read_dir(&dir).unwrap().flatten().map(|e| e.file_name().to_string_lossy().into()).collect();
        assert_eq!(inside.len(), 3, "{inside:?}");
    }

    #[test]
    fn truncated_tensors_file_is_refused_naming_it() {
        let dir = tempfile::tempdir().unwrap();
        write_policy(dir.path(), &random_export(TaskId::FetchReach, 2)).unwrap();
        let p = dir.path().join(TENSORS_FILE);
        let bytes = std::fs::read(&p).unwrap();
        std::fs::write(&p, &bytes[..bytes.len() - 10]).unwrap();
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("policy.safetensors") && msg.contains("truncated"), "{msg}");
        std::fs::write(&p, &bytes[..5]).unwrap();
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("policy.safetensors"), "{msg}");
    }

    #[test]
    fn missing_or_malformed_tensors_are_refused_naming_them() {
        let dir = tempfile::tempdir().unwrap();
        let e = random_export(TaskId::FetchReach, 3);
        write_policy(dir.path(), &e).unwrap();
        let p = dir.path().join(TENSORS_FILE);
        // Rewrite the tensors file without `goal_std` (same metadata).
        let rewrite = |skip: &str, replace: Option<(&str, Vec<usize>, Vec<f32>)>| {
            let tensors: Vec<(String, Vec<usize>, Vec<f32>)> = e
                .tensors()
                .into_iter()
                .filter(|(n, _, _)| n != skip)
                .map(|(n, s, v)| match &replace {
                    Some((r, shape, vals)) if *r == n => (n, shape.clone(), vals.clone()),
                    _ => (n, s, v.to_vec()),
                })
                .collect();
            let bytes: Vec<Vec<u8>> =
                tensors.iter().map(|(_, _, v)| v.iter().flat_map(|x| x.to_le_bytes()).collect()).collect();
            let views: Vec<_> = tensors
                .iter()
                .zip(&bytes)
                .map(|((n, s, _), b)| {
                    (n.clone(), safetensors::tensor::TensorView::new(safetensors::Dtype::F32, s.clone(), b).unwrap())
                })
                .collect();
            let info = HashMap::from([("policy_version".to_string(), "42".to_string())]);
            let bytes = safetensors::serialize(views, Some(info)).unwrap();
            // A crafted export: its policy.json carries the new file's checksum, so the tensor
            // checks behind the checksum are what refuses it.
            let meta = serde_json::to_vec(&e.meta(crc32fast::hash(&bytes))).unwrap();
            std::fs::write(dir.path().join(META_FILE), meta).unwrap();
            std::fs::write(&p, bytes).unwrap();
        };
        rewrite("goal_std", None);
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("policy.safetensors") && msg.contains("`goal_std`") && msg.contains("missing"), "{msg}");
        rewrite("", Some(("actor.l1.bias", vec![8], vec![0.0; 8])));
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("`actor.l1.bias`") && msg.contains("shape [8]"), "{msg}");
        let mut nan = e.obs_stats.mean.clone();
        nan[4] = f32::NAN;
        rewrite("", Some(("obs_mean", vec![nan.len()], nan)));
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("`obs_mean`") && msg.contains("not finite"), "{msg}");
        rewrite("", Some(("goal_std", vec![3], vec![1.0, 0.0, 1.0])));
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("`goal_std`") && msg.contains("not positive"), "{msg}");
    }

    #[test]
    fn missing_files_and_mismatched_metadata_are_refused() {
        let dir = tempfile::tempdir().unwrap();
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("policy.json"), "{msg}");
        let e = random_export(TaskId::HandReach, 4);
        write_policy(&dir.path().join(POLICY_SUBDIR), &e).unwrap();
        assert_eq!(find_policy_dir(dir.path()).unwrap(), dir.path().join(POLICY_SUBDIR));
        let msg = find_policy_dir(&dir.path().join("nope")).unwrap_err().to_string();
        assert!(msg.contains("nope"), "{msg}");
        // A policy.json of another version than the tensors (a torn export).
        let d = dir.path().join(POLICY_SUBDIR);
        let mut other = e.clone();
        other.policy_version = 43;
        let crc = crc32fast::hash(&std::fs::read(d.join(TENSORS_FILE)).unwrap());
        let json = serde_json::to_vec(&other.meta(crc)).unwrap();
        std::fs::write(d.join(META_FILE), json).unwrap();
        let msg = read_policy(&d).unwrap_err().to_string();
        assert!(msg.contains("policy.safetensors") && msg.contains("43"), "{msg}");
        // A policy.json with wrong dims.
        let mut meta = e.meta(crc);
        meta.act_dim = 3;
        std::fs::write(d.join(META_FILE), serde_json::to_vec(&meta).unwrap()).unwrap();
        let msg = read_policy(&d).unwrap_err().to_string();
        assert!(msg.contains("policy.json") && msg.contains("act_dim"), "{msg}");
    }

    #[test]
    fn a_flipped_bit_in_the_tensors_is_refused_and_huge_layers_are_not_allocated() {
        let dir = tempfile::tempdir().unwrap();
        write_policy(dir.path(), &random_export(TaskId::FetchPush, 6)).unwrap();
        read_policy(dir.path()).expect("intact");
        let path = dir.path().join(TENSORS_FILE);
        let mut bytes = std::fs::read(&path).unwrap();
        let last = bytes.len() - 1;
        bytes[last] ^= 0x40; // an exponent bit of the last float
        std::fs::write(&path, &bytes).unwrap();
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("policy.safetensors") && msg.contains("CRC-32"), "{msg}");
        // A policy.json declaring a trillion-wide layer is refused before anything is allocated.
        let meta_path = dir.path().join(META_FILE);
        let text = std::fs::read_to_string(&meta_path).unwrap();
        let huge = text.replacen("\"hidden\": [\n    16,\n    16\n  ]", "\"hidden\": [16, 16, 1000000000000]", 1);
        assert_ne!(huge, text, "the test edits the hidden sizes");
        std::fs::write(&meta_path, huge).unwrap();
        let msg = read_policy(dir.path()).unwrap_err().to_string();
        assert!(msg.contains("policy.json") && msg.contains("1000000000000"), "{msg}");
    }

    #[test]
    fn invalid_exports_are_not_written() {
        let dir = tempfile::tempdir().unwrap();
        let mut e = random_export(TaskId::FetchSlide, 5);
        e.params.pop();
        assert!(matches!(write_policy(dir.path(), &e), Err(ExportError::Invalid(_))));
        let mut e = random_export(TaskId::FetchSlide, 5);
        e.obs_stats.std[0] = 0.0;
        assert!(write_policy(dir.path(), &e).unwrap_err().to_string().contains("obs_std[0]"));
        assert!(!dir.path().join(TENSORS_FILE).exists());
    }

    /// `deploy/load_policy.py` (numpy only) computes the same actions as [`ActorPolicy::act`].
    #[test]
    fn numpy_loader_matches_the_rust_forward_pass() {
        use std::io::Write as _;
        let has_numpy = std::process::Command::new("python3")
            .args(["-c", "import numpy"])
            .output()
            .is_ok_and(|o| o.status.success());
        if !has_numpy {
            println!("note: python3 with numpy not available; skipping the numpy loader check");
            return;
        }
        let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../deploy/load_policy.py");
        let dir = tempfile::tempdir().unwrap();
        for (k, task) in [TaskId::FetchPush, TaskId::HandReach].into_iter().enumerate() {
            let mut e = random_export(task, 10 + k as u64);
            e.max_u = 0.7;
            e.clip = NormClip { clip_obs: 3.0, clip: 2.5 };
            let d = dir.path().join(task.name());
            write_policy(&d, &e).unwrap();
            let spec = task.spec();
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(7);
            let obs: Vec<Vec<f32>> =
                (0..5).map(|_| (0..spec.obs_dim).map(|_| rng.random_range(-4.0f32..4.0)).collect()).collect();
            let goal: Vec<Vec<f32>> =
                (0..5).map(|_| (0..spec.goal_dim).map(|_| rng.random_range(-4.0f32..4.0)).collect()).collect();
            let input = serde_json::json!({ "obs": obs, "goal": goal }).to_string();
            let mut child = std::process::Command::new("python3")
                .arg(&script)
                .arg(&d)
                .arg("--act")
                .stdin(std::process::Stdio::piped())
                .stdout(std::process::Stdio::piped())
                .stderr(std::process::Stdio::piped())
                .spawn()
                .unwrap();
            child.stdin.take().unwrap().write_all(input.as_bytes()).unwrap();
            let out = child.wait_with_output().unwrap();
            assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
            let actions = v["actions"].as_array().unwrap();
            let mut pi = read_policy(&d).unwrap().to_actor_policy().unwrap();
            let mut u = vec![0.0; spec.act_dim];
            for (i, (o, g)) in obs.iter().zip(&goal).enumerate() {
                pi.act(o, g, &mut u);
                let py: Vec<f64> = actions[i].as_array().unwrap().iter().map(|x| x.as_f64().unwrap()).collect();
                assert_eq!(py.len(), u.len());
                for (a, b) in u.iter().zip(&py) {
                    assert!((f64::from(*a) - b).abs() < 1e-5, "{task} row {i}: rust {u:?} numpy {py:?}");
                }
            }
        }
    }

    #[test]
    fn weights_messages_convert_both_ways() {
        let e = random_export(TaskId::FetchPush, 6);
        let msg = e.to_weights_msg();
        assert_eq!(msg.version, 42);
        let back = PolicyExport::from_weights(&msg, e.shape.clone(), e.clip, e.max_u);
        assert_eq!(back, e);
    }
}
