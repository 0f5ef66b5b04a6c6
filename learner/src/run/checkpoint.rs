//! Checkpoints: everything a run needs to continue exactly where it stopped.
//!
//! One file per checkpoint, `<run>/checkpoint/ckpt-<updates>.erher`: a safetensors container
//! (networks, target networks, Adam moments, normalizer sums, optionally the replay buffer) whose
//! metadata holds the counters, the RNG states, the resolved config and the summary so far,
//! followed by an 8-byte trailer `CRC1` + CRC-32 of everything before it. Files are written
//! atomically (temp file, fsync, rename, fsync dir), so a crash mid-write leaves the previous
//! checkpoint intact; a truncated or corrupted file fails its checksum and is refused. The last
//! `checkpoint.keep` files are kept, and the policy export (`<run>/policy/`) is refreshed too.

use std::collections::HashMap;
use std::path::{Path, PathBuf};

use erher_common::config::Config;
use erher_common::export::{PolicyExport, write_policy};
use erher_common::normalizer::Normalizer;
use rand_chacha::ChaCha8Rng;
use safetensors::tensor::{Dtype, TensorView};
use serde::{Deserialize, Serialize};
use tch::Tensor;

use crate::ddpg::to_vec;
use crate::her::replay::ReplayState;
use crate::run::rundir::Summary;
use crate::trainer::{Counters, Trainer, Window};

const TRAILER: &[u8; 4] = b"CRC1";
const FORMAT: &str = "erher-checkpoint";
const VERSION: u32 = 1;

/// Checkpoint errors, each naming the file.
#[derive(Debug, thiserror::Error)]
pub(crate) enum CheckpointError {
    #[error("{path}: {op}: {source}")]
    Io { path: PathBuf, op: &'static str, source: std::io::Error },
    #[error("{path}: corrupted or truncated checkpoint ({reason}); {hint}")]
    Corrupt { path: PathBuf, reason: String, hint: String },
    #[error("{path}: {message}")]
    Invalid { path: PathBuf, message: String },
    #[error("{0}: no checkpoint found (expected checkpoint/ckpt-*.erher)")]
    Missing(PathBuf),
}

/// Why a trainer could not be serialized (a bug, not bad input: every size comes from the config).
#[derive(Debug, thiserror::Error)]
pub(crate) enum EncodeError {
    #[error("checkpoint metadata: {0}")]
    Meta(#[from] serde_json::Error),
    #[error("checkpoint tensor {name}: {source}")]
    Tensor { name: String, source: safetensors::SafeTensorError },
    #[error("checkpoint container: {0}")]
    Container(safetensors::SafeTensorError),
}

/// Serializable ChaCha8 state.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct RngState {
    pub(crate) seed: [u8; 32],
    pub(crate) stream: u64,
    pub(crate) word_pos: u128,
}

impl RngState {
    pub(crate) fn of(r: &ChaCha8Rng) -> Self {
        RngState { seed: r.get_seed(), stream: r.get_stream(), word_pos: r.get_word_pos() }
    }

    pub(crate) fn restore(&self) -> ChaCha8Rng {
        use rand::SeedableRng;
        let mut r = ChaCha8Rng::from_seed(self.seed);
        r.set_stream(self.stream);
        r.set_word_pos(self.word_pos);
        r
    }
}

/// The metadata part of a checkpoint.
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct Meta {
    pub(crate) format: String,
    pub(crate) version: u32,
    pub(crate) config_toml: String,
    pub counters: Counters,
    pub(crate) rng: RngState,
    /// Loop-owned RNGs (e.g. the serial loop's env RNG).
    pub(crate) extra_rngs: Vec<RngState>,
    pub(crate) actor_adam_t: u64,
    pub(crate) critic_adam_t: u64,
    pub(crate) o_count: f64,
    pub(crate) g_count: f64,
    pub(crate) epoch: u64,
    /// Cycles of `epoch` already done (a serial run stopped by a signal mid-epoch); 0 at an
    /// epoch's start.
    #[serde(default)]
    pub(crate) cycle: u32,
    pub(crate) summary: Summary,
    pub(crate) replay: Option<ReplayMeta>,
    /// The current epoch's training figures so far, and the ranker's counts.
    #[serde(default)]
    pub(crate) window: Window,
    #[serde(default)]
    pub(crate) window_rank: (u64, u64),
}

#[derive(Debug, Clone, Copy, Serialize, Deserialize, PartialEq)]
pub(crate) struct ReplayMeta {
    pub(crate) next: usize,
    pub(crate) n_episodes: usize,
    pub(crate) inserted_episodes: u64,
}

/// What a loop saves beside the trainer.
#[derive(Debug, Clone)]
pub(crate) struct LoopState {
    /// Epochs whose metrics rows are written: the next row's epoch. A resumed run continues
    /// from it, and drops rows at or past it (written after this checkpoint, before a crash).
    pub(crate) epoch: u64,
    /// Cycles of `epoch` already done: 0 at an epoch's start; more when a serial run stopped by
    /// a signal mid-epoch (it resumes in the same epoch, so the curve is the uninterrupted one).
    pub(crate) cycle: u32,
    pub(crate) summary: Summary,
    pub(crate) extra_rngs: Vec<RngState>,
}

fn f32_bytes(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn f64_bytes(v: &[f64]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}
fn u32_bytes(v: &[u32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

/// Serializes the trainer (and loop state) into checkpoint bytes.
pub(crate) fn encode(t: &Trainer, ls: &LoopState, include_replay: bool) -> Result<Vec<u8>, EncodeError> {
    let (o_sum, o_sq, o_n) = t.o_norm.state();
    let (g_sum, g_sq, g_n) = t.g_norm.state();
    let d = &t.ddpg;
    let mut arrays: Vec<(String, Dtype, Vec<u8>)> = vec![
        ("actor".into(), Dtype::F32, f32_bytes(&to_vec(&d.actor_p))),
        ("critic".into(), Dtype::F32, f32_bytes(&to_vec(&d.critic_p))),
        ("actor_target".into(), Dtype::F32, f32_bytes(&to_vec(&d.actor_t))),
        ("critic_target".into(), Dtype::F32, f32_bytes(&to_vec(&d.critic_t))),
        ("actor_adam_m".into(), Dtype::F32, f32_bytes(&to_vec(&d.actor_opt.m))),
        ("actor_adam_v".into(), Dtype::F32, f32_bytes(&to_vec(&d.actor_opt.v))),
        ("critic_adam_m".into(), Dtype::F32, f32_bytes(&to_vec(&d.critic_opt.m))),
        ("critic_adam_v".into(), Dtype::F32, f32_bytes(&to_vec(&d.critic_opt.v))),
        ("o_sum".into(), Dtype::F64, f64_bytes(o_sum)),
        ("o_sumsq".into(), Dtype::F64, f64_bytes(o_sq)),
        ("g_sum".into(), Dtype::F64, f64_bytes(g_sum)),
        ("g_sumsq".into(), Dtype::F64, f64_bytes(g_sq)),
    ];
    let replay = include_replay.then(|| {
        let st = t.buffer.save_state();
        arrays.push(("replay_obs".into(), Dtype::F32, f32_bytes(&st.obs)));
        arrays.push(("replay_ag".into(), Dtype::F32, f32_bytes(&st.ag)));
        arrays.push(("replay_goal".into(), Dtype::F32, f32_bytes(&st.goal)));
        arrays.push(("replay_act".into(), Dtype::F32, f32_bytes(&st.act)));
        arrays.push(("replay_entries".into(), Dtype::U8, st.entries.clone()));
        arrays.push(("replay_slot_entries".into(), Dtype::U32, u32_bytes(&st.slot_entries)));
        ReplayMeta { next: st.next, n_episodes: st.n_episodes, inserted_episodes: st.inserted_episodes }
    });
    let meta = Meta {
        format: FORMAT.into(),
        version: VERSION,
        config_toml: t.cfg.to_toml(),
        counters: *t.counters(),
        rng: RngState::of(&t.rng),
        extra_rngs: ls.extra_rngs.clone(),
        actor_adam_t: d.actor_opt.t,
        critic_adam_t: d.critic_opt.t,
        o_count: o_n,
        g_count: g_n,
        epoch: ls.epoch,
        cycle: ls.cycle,
        summary: ls.summary.clone(),
        replay,
        window: t.window.clone(),
        window_rank: (t.buffer.rank_stats().proposed, t.buffer.rank_stats().kept),
    };
    let meta_json = serde_json::to_string(&meta)?;
    let mut views = Vec::with_capacity(arrays.len());
    for (name, dtype, bytes) in &arrays {
        let n = bytes.len() * 8 / dtype.bitsize();
        let view = TensorView::new(*dtype, vec![n], bytes)
            .map_err(|source| EncodeError::Tensor { name: name.clone(), source })?;
        views.push((name.clone(), view));
    }
    let info = HashMap::from([("erher".to_string(), meta_json)]);
    let mut out = safetensors::serialize(views, Some(info)).map_err(EncodeError::Container)?;
    let crc = crc32fast::hash(&out);
    out.extend_from_slice(TRAILER);
    out.extend_from_slice(&crc.to_le_bytes());
    Ok(out)
}

/// A decoded checkpoint.
#[derive(Debug)]
pub struct Checkpoint {
    pub path: PathBuf,
    pub meta: Meta,
    arrays: HashMap<String, Vec<u8>>,
}

/// Verifies the trailer and decodes checkpoint bytes read from `path`.
pub(crate) fn decode(path: &Path, bytes: &[u8], hint: &str) -> Result<Checkpoint, CheckpointError> {
    let corrupt =
        |reason: String| CheckpointError::Corrupt { path: path.to_path_buf(), reason, hint: hint.to_string() };
    if bytes.len() < 8 || &bytes[bytes.len() - 8..bytes.len() - 4] != TRAILER {
        return Err(corrupt("checksum trailer missing".into()));
    }
    let body = &bytes[..bytes.len() - 8];
    let mut crc = [0u8; 4];
    crc.copy_from_slice(&bytes[bytes.len() - 4..]);
    if crc32fast::hash(body) != u32::from_le_bytes(crc) {
        return Err(corrupt("CRC-32 mismatch".into()));
    }
    let (_, md) = safetensors::SafeTensors::read_metadata(body).map_err(|e| corrupt(e.to_string()))?;
    let meta_json =
        md.metadata().as_ref().and_then(|m| m.get("erher")).ok_or_else(|| corrupt("no erher metadata".into()))?;
    let meta: Meta = serde_json::from_str(meta_json).map_err(|e| corrupt(format!("metadata: {e}")))?;
    if meta.format != FORMAT || meta.version != VERSION {
        return Err(CheckpointError::Invalid {
            path: path.into(),
            message: format!("format {} v{} is not {FORMAT} v{VERSION}", meta.format, meta.version),
        });
    }
    let st = safetensors::SafeTensors::deserialize(body).map_err(|e| corrupt(e.to_string()))?;
    let arrays = st.tensors().into_iter().map(|(n, v)| (n, v.data().to_vec())).collect();
    Ok(Checkpoint { path: path.to_path_buf(), meta, arrays })
}

impl Checkpoint {
    fn bytes(&self, name: &str, len: usize, size: usize) -> Result<&[u8], CheckpointError> {
        let b = self.arrays.get(name).ok_or_else(|| CheckpointError::Invalid {
            path: self.path.clone(),
            message: format!("tensor `{name}` missing"),
        })?;
        if len != usize::MAX && b.len() != len * size {
            return Err(CheckpointError::Invalid {
                path: self.path.clone(),
                message: format!("tensor `{name}` has {} values, expected {len}", b.len() / size),
            });
        }
        Ok(b)
    }
    fn f32s(&self, name: &str, len: usize) -> Result<Vec<f32>, CheckpointError> {
        let b = self.bytes(name, len, 4)?;
        Ok(b.chunks_exact(4).map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect())
    }
    fn f64s(&self, name: &str, len: usize) -> Result<Vec<f64>, CheckpointError> {
        let b = self.bytes(name, len, 8)?;
        Ok(b.chunks_exact(8).map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]])).collect())
    }

    /// The config the checkpointed run used.
    pub(crate) fn config(&self) -> Result<Config, CheckpointError> {
        Config::from_toml_str(&self.meta.config_toml, &self.path.display().to_string())
            .map_err(|e| CheckpointError::Invalid { path: self.path.clone(), message: e.to_string() })
    }

    /// Overwrites a trainer (built from the same config) with the checkpointed state.
    pub(crate) fn restore_into(&self, t: &mut Trainer) -> Result<LoopState, CheckpointError> {
        let invalid = |m: String| CheckpointError::Invalid { path: self.path.clone(), message: m };
        let (na, nc) = (t.ddpg.actor.shape.n_params(), t.ddpg.critic.shape.n_params());
        let set = |dst: &mut Tensor, v: Vec<f32>| tch::no_grad(|| dst.copy_(&Tensor::from_slice(&v)));
        set(&mut t.ddpg.actor_p, self.f32s("actor", na)?);
        set(&mut t.ddpg.critic_p, self.f32s("critic", nc)?);
        set(&mut t.ddpg.actor_t, self.f32s("actor_target", na)?);
        set(&mut t.ddpg.critic_t, self.f32s("critic_target", nc)?);
        set(&mut t.ddpg.actor_opt.m, self.f32s("actor_adam_m", na)?);
        set(&mut t.ddpg.actor_opt.v, self.f32s("actor_adam_v", na)?);
        set(&mut t.ddpg.critic_opt.m, self.f32s("critic_adam_m", nc)?);
        set(&mut t.ddpg.critic_opt.v, self.f32s("critic_adam_v", nc)?);
        t.ddpg.actor_opt.t = self.meta.actor_adam_t;
        t.ddpg.critic_opt.t = self.meta.critic_adam_t;
        t.ddpg.updates = self.meta.counters.updates;
        let (od, gd) = (t.o_norm.dim(), t.g_norm.dim());
        let eps = t.cfg.ddpg.norm_eps;
        t.o_norm = Normalizer::from_state(self.f64s("o_sum", od)?, self.f64s("o_sumsq", od)?, self.meta.o_count, eps)
            .ok_or_else(|| invalid("observation normalizer state is invalid".into()))?;
        t.g_norm = Normalizer::from_state(self.f64s("g_sum", gd)?, self.f64s("g_sumsq", gd)?, self.meta.g_count, eps)
            .ok_or_else(|| invalid("goal normalizer state is invalid".into()))?;
        t.refresh_stats();
        t.restore_counters(self.meta.counters);
        t.rng = self.meta.rng.restore();
        t.window = self.meta.window.clone();
        t.buffer.add_rank_counts(self.meta.window_rank.0, self.meta.window_rank.1);
        if let Some(r) = &self.meta.replay {
            let bytes = self.bytes("replay_entries", usize::MAX, 1)?.to_vec();
            let se = self.bytes("replay_slot_entries", usize::MAX, 4)?;
            let st = ReplayState {
                obs: self.f32s("replay_obs", self.bytes("replay_obs", usize::MAX, 4)?.len() / 4)?,
                ag: self.f32s("replay_ag", self.bytes("replay_ag", usize::MAX, 4)?.len() / 4)?,
                goal: self.f32s("replay_goal", self.bytes("replay_goal", usize::MAX, 4)?.len() / 4)?,
                act: self.f32s("replay_act", self.bytes("replay_act", usize::MAX, 4)?.len() / 4)?,
                entries: bytes,
                slot_entries: se.chunks_exact(4).map(|c| u32::from_le_bytes([c[0], c[1], c[2], c[3]])).collect(),
                next: r.next,
                n_episodes: r.n_episodes,
                inserted_episodes: r.inserted_episodes,
            };
            t.buffer.restore_state(&st).map_err(|e| invalid(e.to_string()))?;
        }
        Ok(LoopState {
            epoch: self.meta.epoch,
            cycle: self.meta.cycle,
            summary: self.meta.summary.clone(),
            extra_rngs: self.meta.extra_rngs.clone(),
        })
    }
}

/// A trainer for `cfg`, restored from `resume` when given, with the loop state to continue from.
pub(crate) fn start(cfg: &Config, resume: Option<&Checkpoint>) -> anyhow::Result<(Trainer, Option<LoopState>)> {
    let mut t = Trainer::new(cfg)?;
    let ls = match resume {
        Some(ck) => Some(ck.restore_into(&mut t)?),
        None => None,
    };
    Ok((t, ls))
}

/// Saves a checkpoint, logging (not propagating) a failure: training goes on with its state intact.
pub(crate) fn save_logged(t: &Trainer, ls: &LoopState, run_dir: &Path) -> bool {
    match save(t, ls, run_dir) {
        Ok(p) => {
            tracing::info!(path = %p.display(), updates = t.counters().updates, "checkpoint written");
            true
        }
        Err(e) => {
            tracing::error!("checkpoint failed, training state kept in memory: {e}");
            false
        }
    }
}

/// The checkpoint folder of a run.
pub(crate) fn dir_of(run_dir: &Path) -> PathBuf {
    run_dir.join("checkpoint")
}

/// Checkpoint files of a run, newest (most updates) first.
pub(crate) fn list(run_dir: &Path) -> Vec<PathBuf> {
    let mut v: Vec<(u64, PathBuf)> = std::fs::read_dir(dir_of(run_dir))
        .into_iter()
        .flatten()
        .flatten()
        .filter_map(|e| {
            let name = e.file_name().into_string().ok()?;
            let n = name.strip_prefix("ckpt-")?.strip_suffix(".erher")?.parse().ok()?;
            Some((n, e.path()))
        })
        .collect();
    v.sort_by_key(|e| std::cmp::Reverse(e.0));
    v.into_iter().map(|(_, p)| p).collect()
}

/// Writes a checkpoint and the policy export, then prunes old checkpoints. Training state is only
/// read, so a failure (e.g. a full disk) leaves it intact; the error names the file.
pub(crate) fn save(t: &Trainer, ls: &LoopState, run_dir: &Path) -> Result<PathBuf, CheckpointError> {
    let dir = dir_of(run_dir);
    std::fs::create_dir_all(&dir).map_err(|source| CheckpointError::Io { path: dir.clone(), op: "create", source })?;
    let path = dir.join(format!("ckpt-{:012}.erher", t.counters().updates));
    let bytes = encode(t, ls, t.cfg.checkpoint.include_replay)
        .map_err(|e| CheckpointError::Invalid { path: path.clone(), message: e.to_string() })?;
    erher_common::atomic::write_atomic(&path, &bytes).map_err(|source| CheckpointError::Io {
        path: path.clone(),
        op: "write",
        source,
    })?;
    let (params, os, gs) = t.policy_snapshot();
    let export = PolicyExport {
        task: t.cfg.task,
        shape: t.ddpg.actor.shape.clone(),
        params,
        obs_stats: os,
        goal_stats: gs,
        clip: t.cfg.norm_clip(),
        max_u: t.cfg.ddpg.max_u as f32,
        policy_version: t.counters().policy_version,
    };
    let pdir = run_dir.join("policy");
    write_policy(&pdir, &export).map_err(|e| CheckpointError::Io {
        path: pdir.clone(),
        op: "export",
        source: std::io::Error::other(e.to_string()),
    })?;
    for old in list(run_dir).into_iter().skip(t.cfg.checkpoint.keep) {
        let _ = std::fs::remove_file(old);
    }
    Ok(path)
}

/// Loads the newest checkpoint of a run, refusing a corrupted one with a clear error.
pub(crate) fn load_latest(run_dir: &Path) -> Result<Checkpoint, CheckpointError> {
    let files = list(run_dir);
    let newest = files.first().ok_or_else(|| CheckpointError::Missing(run_dir.to_path_buf()))?;
    let hint = match files.get(1) {
        Some(older) => format!(
            "the previous checkpoint {} may be intact: move the bad file away to resume from it",
            older.display()
        ),
        None => "no older checkpoint to fall back to".to_string(),
    };
    let bytes = erher_common::input::read(newest).map_err(|source| CheckpointError::Io {
        path: newest.clone(),
        op: "read",
        source,
    })?;
    decode(newest, &bytes, &hint)
}

#[cfg(test)]
mod tests {
    use super::*;
    use erher_common::Episode;
    use rand::SeedableRng;

    fn episode(rng: &mut ChaCha8Rng) -> Episode {
        crate::test_support::random_episode(rng, false)
    }

    fn small_config() -> Config {
        let mut c = Config::default();
        c.ddpg.hidden = 32;
        c.train.buffer_size = 5000;
        c.her.threshold = Some(0.3);
        c.checkpoint.include_replay = true;
        c.checkpoint.keep = 2;
        c
    }

    fn loop_state(t: &Trainer) -> LoopState {
        LoopState {
            epoch: 3,
            cycle: 0,
            summary: Summary::new(&t.cfg),
            extra_rngs: vec![RngState::of(&ChaCha8Rng::seed_from_u64(5))],
        }
    }

    #[test]
    fn resumed_trainer_continues_bit_for_bit() {
        let cfg = small_config();
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let eps: Vec<Episode> = (0..6).map(|_| episode(&mut rng)).collect();
        let mut a = Trainer::new(&cfg).expect("trainer");
        a.ingest(&eps[..4]).expect("ingest");
        for _ in 0..30 {
            a.train_step();
        }
        let dir = tempfile::tempdir().expect("tmp");
        save(&a, &loop_state(&a), dir.path()).expect("save");
        let ck = load_latest(dir.path()).expect("load");
        let mut b = Trainer::new(&ck.config().expect("config")).expect("trainer");
        let ls = ck.restore_into(&mut b).expect("restore");
        assert_eq!(ls.epoch, 3);
        assert_eq!(b.counters(), a.counters());
        // Continue both identically: same data, same updates.
        for t in [&mut a, &mut b] {
            t.ingest(&eps[4..]).expect("ingest");
            for _ in 0..25 {
                t.train_step();
            }
        }
        assert_eq!(to_vec(&a.ddpg.actor_p), to_vec(&b.ddpg.actor_p));
        assert_eq!(to_vec(&a.ddpg.critic_t), to_vec(&b.ddpg.critic_t));
        assert_eq!(a.policy_snapshot().1, b.policy_snapshot().1);
        assert!(dir.path().join("policy/policy.json").exists());
    }

    /// A checkpoint whose CRC is right but whose replay entry points past the episode (a crafted
    /// `goal_t`) is refused with an error, never a panic, and leaves the trainer untouched.
    #[test]
    fn a_crafted_replay_entry_is_refused_not_trusted() {
        let cfg = small_config();
        let mut rng = ChaCha8Rng::seed_from_u64(4);
        let eps: Vec<Episode> = (0..3).map(|_| episode(&mut rng)).collect();
        let mut a = Trainer::new(&cfg).expect("trainer");
        a.ingest(&eps).expect("ingest");
        let dir = tempfile::tempdir().expect("tmp");
        save(&a, &loop_state(&a), dir.path()).expect("save");
        for (byte, value) in [(5usize, 200u8), (4, 50), (6, 7)] {
            let mut ck = load_latest(dir.path()).expect("load");
            let entries = ck.arrays.get_mut("replay_entries").expect("entries");
            entries[byte] = value; // goal_t past the episode / t = T / reward 7
            let mut b = Trainer::new(&cfg).expect("trainer");
            let e = ck.restore_into(&mut b).expect_err("crafted entry").to_string();
            assert!(e.contains("entry 0 points outside the buffer"), "{e}");
            assert_eq!(b.buffer.episodes(), 0, "nothing half restored");
        }
    }

    #[test]
    fn corrupted_and_truncated_checkpoints_are_refused_and_old_ones_pruned() {
        let cfg = small_config();
        let mut t = Trainer::new(&cfg).expect("trainer");
        let dir = tempfile::tempdir().expect("tmp");
        for _ in 0..3 {
            let c = *t.counters();
            t.restore_counters(Counters { updates: c.updates + 1, ..c });
            save(&t, &loop_state(&t), dir.path()).expect("save");
        }
        let files = list(dir.path());
        assert_eq!(files.len(), 2, "keep = 2");
        let newest = files[0].clone();
        let mut bytes = std::fs::read(&newest).expect("read");
        let mid = bytes.len() / 2;
        bytes[mid] ^= 0xff;
        std::fs::write(&newest, &bytes).expect("write");
        let e = load_latest(dir.path()).expect_err("corrupted").to_string();
        assert!(e.contains("CRC-32 mismatch") && e.contains(&newest.display().to_string()), "{e}");
        assert!(e.contains("previous checkpoint"), "{e}");
        bytes.truncate(mid);
        std::fs::write(&newest, &bytes).expect("write");
        assert!(load_latest(dir.path()).expect_err("truncated").to_string().contains("trailer"));
        std::fs::remove_file(&newest).expect("rm");
        let ck = load_latest(dir.path()).expect("older one is intact");
        assert_eq!(ck.meta.counters.updates, 2);
        assert!(matches!(load_latest(&dir.path().join("none")), Err(CheckpointError::Missing(_))));
    }

    #[test]
    fn unwritable_dir_is_a_clear_error_and_state_is_untouched() {
        let cfg = small_config();
        let t = Trainer::new(&cfg).expect("trainer");
        let before = to_vec(&t.ddpg.actor_p);
        let dir = tempfile::tempdir().expect("tmp");
        std::fs::write(dir.path().join("checkpoint"), b"a file, not a folder").expect("write");
        let e = save(&t, &loop_state(&t), dir.path()).expect_err("cannot create").to_string();
        assert!(e.contains("checkpoint"), "{e}");
        assert_eq!(to_vec(&t.ddpg.actor_p), before);
    }
}
