//! The versioned wire format of the two actor/learner flows: episodes (actor → learner) and
//! weights (learner → actors).
//!
//! A message is a fixed `#[repr(C)]` header plus a flat `[f32]` payload, which is exactly what an
//! iceoryx2 `publish_subscribe::<[f32]>().user_header::<H>()` service carries; the in-process
//! transport moves the same pair through a channel, so both go through the same validation.
//!
//! Episode payload, in this order (T = `steps`):
//! `obs` `(T+1)×obs_dim`, achieved goals `(T+1)×goal_dim`, desired `goal` `goal_dim`,
//! `actions` `T×act_dim`, `success` `T` (each 0.0 or 1.0). An evaluation episode names the
//! evaluation it belongs to (`eval_epoch`, `eval_index`) and the learner that asked for it.
//!
//! Weights payload: one [`PolicySnapshot`] — the actor network's `n_params` floats, then the
//! normalizer statistics `obs_mean` `obs_dim`, `obs_std` `obs_dim`, `goal_mean` `goal_dim`,
//! `goal_std` `goal_dim` — for the current policy, then one more per open evaluation request
//! (`n_evals` ≤ [`MAX_EVALS`]), whose epoch, version, size and finished episodes the header
//! carries beside the actors that share the evaluation episodes (see [`crate::eval`]).
//!
//! Decoding never panics and never trusts the header: every count is checked against the task's
//! spec before any slice is taken, and every value must be finite. Each rejection is a distinct
//! [`WireError`] variant with a stable [`WireError::reason`] string, so receivers can count
//! rejections by reason.

use iceoryx2::prelude::ZeroCopySend;

use crate::episode::{Episode, EpisodeKind, EpisodeMeta, EvalTag};
use crate::task::TaskId;

/// `b"ERHE"` read as a little-endian `u32`: first field of every [`EpisodeHeader`].
pub const EPISODE_MAGIC: u32 = u32::from_le_bytes(*b"ERHE");
/// `b"ERHW"` read as a little-endian `u32`: first field of every [`WeightsHeader`].
pub const WEIGHTS_MAGIC: u32 = u32::from_le_bytes(*b"ERHW");
/// The wire format version both headers carry. Bump on any layout or semantic change.
/// 2: evaluation requests in the weights, evaluation tags and the learner incarnation.
/// 3: the weights' credit serial (an epoch's evaluation version no longer grants training episodes).
pub const WIRE_VERSION: u32 = 3;
/// Largest episode length accepted on the wire.
pub const MAX_STEPS: u32 = 1000;
/// Largest actor network accepted on the wire (floats), 64 Mi (256 MiB).
pub const MAX_PARAMS: u32 = 1 << 26;
/// Evaluation requests one weights message carries at most.
pub const MAX_EVALS: usize = 4;
/// Actors that share one evaluation at most.
pub const MAX_EVAL_ACTORS: usize = 8;
/// Episodes of one evaluation at most (the finished ones are a 64-bit mask).
pub const MAX_EVAL_EPISODES: u32 = 64;

/// Wire value of [`EpisodeKind::Train`].
pub const KIND_TRAIN: u32 = 0;
/// Wire value of [`EpisodeKind::Eval`].
pub const KIND_EVAL: u32 = 1;

/// Header of one episode message. The payload layout is described in the module docs.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("ErherEpisodeHeader2")]
pub struct EpisodeHeader {
    /// [`EPISODE_MAGIC`].
    pub magic: u32,
    /// [`WIRE_VERSION`].
    pub version: u32,
    /// [`TaskId::code`].
    pub task: u32,
    pub obs_dim: u32,
    pub goal_dim: u32,
    pub act_dim: u32,
    /// Number of steps T (≥ 1, ≤ [`MAX_STEPS`]).
    pub steps: u32,
    pub actor_id: u32,
    /// Random per actor process start.
    pub incarnation: u64,
    /// Per-incarnation sequence number, from 0, no gaps.
    pub seq: u64,
    /// Version of the weights that produced the episode.
    pub policy_version: u64,
    /// [`KIND_TRAIN`] or [`KIND_EVAL`].
    pub kind: u32,
    /// Number of f32 in the payload; must equal [`payload_len`]`(task, steps)`.
    pub payload_len: u32,
    /// Incarnation of the learner whose weights produced the episode (0: none known).
    pub learner: u64,
    /// Evaluation episodes: the epoch evaluated (0 for training episodes).
    pub eval_epoch: u64,
    /// Evaluation episodes: the index within the evaluation, `< MAX_EVAL_EPISODES` (0 for
    /// training episodes).
    pub eval_index: u32,
    /// Zero.
    pub reserved: u32,
}

impl EpisodeHeader {
    /// The (untrusted) metadata the header claims, or `None` if `kind` is invalid.
    pub fn meta(&self) -> Option<EpisodeMeta> {
        Some(EpisodeMeta {
            actor_id: self.actor_id,
            incarnation: self.incarnation,
            seq: self.seq,
            policy_version: self.policy_version,
            learner: self.learner,
            kind: kind_from_wire(self.kind, self.eval_epoch, self.eval_index)?,
        })
    }
}

/// One open evaluation request in a [`WeightsHeader`].
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("ErherEvalSlot")]
pub struct EvalSlot {
    /// The epoch evaluated.
    pub epoch: u64,
    /// The weights version evaluated (the one published at the end of `epoch`).
    pub version: u64,
    /// Bit `i` set: episode `i` has reached the learner.
    pub done: u64,
    /// Episodes of the evaluation, 1..=[`MAX_EVAL_EPISODES`].
    pub episodes: u32,
    /// Zero.
    pub reserved: u32,
}

/// Header of one weights message. The payload layout is described in the module docs.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("ErherWeightsHeader3")]
pub struct WeightsHeader {
    /// [`WEIGHTS_MAGIC`].
    pub magic: u32,
    /// [`WIRE_VERSION`].
    pub version: u32,
    /// [`TaskId::code`].
    pub task: u32,
    pub obs_dim: u32,
    /// Monotonic version of the learner's weights.
    pub policy_version: u64,
    pub goal_dim: u32,
    /// Number of actor network floats at the start of the payload (and of each evaluation's).
    pub n_params: u32,
    /// Number of f32 in the payload; must equal
    /// `(1 + n_evals) ×` [`weights_payload_len`]`(task, n_params)`.
    pub payload_len: u32,
    /// [`WeightsMsg::episode_quota`].
    pub episode_quota: u32,
    /// Random per learner process start (0: none, e.g. an exported policy).
    pub learner: u64,
    /// [`WeightsMsg::credit_serial`].
    pub credit_serial: u64,
    /// Open evaluation requests in `evals`, ≤ [`MAX_EVALS`].
    pub n_evals: u32,
    /// Actors in `eval_actors`, ≤ [`MAX_EVAL_ACTORS`].
    pub n_eval_actors: u32,
    pub evals: [EvalSlot; MAX_EVALS],
    /// The actor ids that share the evaluation episodes, in share order.
    pub eval_actors: [u32; MAX_EVAL_ACTORS],
}

/// Little-endian field-by-field writer and reader of the headers, for byte transports (sockets,
/// the network): the same bytes as the `#[repr(C)]` layout on a little-endian host.
struct Le<'a> {
    bytes: &'a mut [u8],
    at: usize,
}

impl Le<'_> {
    fn put(&mut self, b: &[u8]) {
        self.bytes[self.at..self.at + b.len()].copy_from_slice(b);
        self.at += b.len();
    }
    fn u32(&mut self, v: u32) {
        self.put(&v.to_le_bytes());
    }
    fn u64(&mut self, v: u64) {
        self.put(&v.to_le_bytes());
    }
}

struct LeRead<'a> {
    bytes: &'a [u8],
    at: usize,
}

impl LeRead<'_> {
    fn take<const N: usize>(&mut self) -> [u8; N] {
        let mut b = [0; N];
        b.copy_from_slice(&self.bytes[self.at..self.at + N]);
        self.at += N;
        b
    }
    fn u32(&mut self) -> u32 {
        u32::from_le_bytes(self.take())
    }
    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(self.take())
    }
}

impl EpisodeHeader {
    /// Size of the header on a byte transport.
    pub const BYTES: usize = std::mem::size_of::<EpisodeHeader>();

    /// The header as little-endian bytes, field by field.
    pub fn to_le_bytes(&self) -> [u8; Self::BYTES] {
        let mut out = [0u8; Self::BYTES];
        let mut w = Le { bytes: &mut out, at: 0 };
        for v in
            [self.magic, self.version, self.task, self.obs_dim, self.goal_dim, self.act_dim, self.steps, self.actor_id]
        {
            w.u32(v);
        }
        for v in [self.incarnation, self.seq, self.policy_version] {
            w.u64(v);
        }
        w.u32(self.kind);
        w.u32(self.payload_len);
        w.u64(self.learner);
        w.u64(self.eval_epoch);
        w.u32(self.eval_index);
        w.u32(self.reserved);
        out
    }

    /// The header from [`Self::to_le_bytes`] (any bytes give a header; decoding validates it).
    pub fn from_le_bytes(b: &[u8; Self::BYTES]) -> Self {
        let mut r = LeRead { bytes: b, at: 0 };
        EpisodeHeader {
            magic: r.u32(),
            version: r.u32(),
            task: r.u32(),
            obs_dim: r.u32(),
            goal_dim: r.u32(),
            act_dim: r.u32(),
            steps: r.u32(),
            actor_id: r.u32(),
            incarnation: r.u64(),
            seq: r.u64(),
            policy_version: r.u64(),
            kind: r.u32(),
            payload_len: r.u32(),
            learner: r.u64(),
            eval_epoch: r.u64(),
            eval_index: r.u32(),
            reserved: r.u32(),
        }
    }
}

impl WeightsHeader {
    /// Size of the header on a byte transport.
    pub const BYTES: usize = std::mem::size_of::<WeightsHeader>();

    /// The header as little-endian bytes, field by field.
    pub fn to_le_bytes(&self) -> [u8; Self::BYTES] {
        let mut out = [0u8; Self::BYTES];
        let mut w = Le { bytes: &mut out, at: 0 };
        for v in [self.magic, self.version, self.task, self.obs_dim] {
            w.u32(v);
        }
        w.u64(self.policy_version);
        for v in [self.goal_dim, self.n_params, self.payload_len, self.episode_quota] {
            w.u32(v);
        }
        w.u64(self.learner);
        w.u64(self.credit_serial);
        w.u32(self.n_evals);
        w.u32(self.n_eval_actors);
        for e in &self.evals {
            w.u64(e.epoch);
            w.u64(e.version);
            w.u64(e.done);
            w.u32(e.episodes);
            w.u32(e.reserved);
        }
        for &a in &self.eval_actors {
            w.u32(a);
        }
        out
    }

    /// The header from [`Self::to_le_bytes`] (any bytes give a header; decoding validates it).
    pub fn from_le_bytes(b: &[u8; Self::BYTES]) -> Self {
        let mut r = LeRead { bytes: b, at: 0 };
        let mut h = WeightsHeader {
            magic: r.u32(),
            version: r.u32(),
            task: r.u32(),
            obs_dim: r.u32(),
            policy_version: r.u64(),
            goal_dim: r.u32(),
            n_params: r.u32(),
            payload_len: r.u32(),
            episode_quota: r.u32(),
            learner: r.u64(),
            credit_serial: r.u64(),
            n_evals: r.u32(),
            n_eval_actors: r.u32(),
            ..WeightsHeader::default()
        };
        for e in &mut h.evals {
            *e = EvalSlot { epoch: r.u64(), version: r.u64(), done: r.u64(), episodes: r.u32(), reserved: r.u32() };
        }
        for a in &mut h.eval_actors {
            *a = r.u32();
        }
        h
    }
}

/// An actor network and the normalizer statistics it was trained with.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct PolicySnapshot {
    /// Flat actor network parameters.
    pub params: Vec<f32>,
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
    pub goal_mean: Vec<f32>,
    pub goal_std: Vec<f32>,
}

impl PolicySnapshot {
    /// The normalizer statistics as borrowed slices.
    pub fn stats(&self) -> NormStatsRef<'_> {
        NormStatsRef {
            obs_mean: &self.obs_mean,
            obs_std: &self.obs_std,
            goal_mean: &self.goal_mean,
            goal_std: &self.goal_std,
        }
    }
}

/// An evaluation the learner asks for: `episodes` deterministic episodes of the weights it
/// published at the end of `epoch` (`version`, carried in `policy`).
#[derive(Debug, Clone, PartialEq)]
pub struct EvalRequest {
    pub epoch: u64,
    pub version: u64,
    pub episodes: u32,
    /// Bit `i` set: episode `i` has reached the learner (no need to run it).
    pub done: u64,
    pub policy: PolicySnapshot,
}

/// One weights broadcast: the actor network and the normalizer statistics it was trained with,
/// plus the open evaluation requests.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsMsg {
    pub task: TaskId,
    /// Monotonic version of the learner's weights (newest wins).
    pub version: u64,
    /// Incarnation of the learner that published it (0: none).
    pub learner: u64,
    pub policy: PolicySnapshot,
    /// Training episodes each actor may make with this version, set by the learner so that all
    /// actors together make about what it consumes per version (policy lag stays near zero
    /// whatever the actor count). 0: no quota from the learner; the actor's own
    /// `actors.max_episodes_per_version` applies (the smaller of the two when both are set).
    pub episode_quota: u32,
    /// Advances (by one) with each message that grants every actor one more share of training
    /// episodes: a version of the broadcast plan, the learner idle for want of data, its
    /// heartbeat. A message that repeats the serial grants nothing: the version published at an
    /// epoch's end to announce its evaluation (else each epoch would add one share to the
    /// episodes queued at a busy learner, and policy lag would grow with every epoch). Counts
    /// from 0 per learner process; see [`crate::quota::Credit::on_weights`].
    pub credit_serial: u64,
    /// Open evaluation requests, oldest first (≤ [`MAX_EVALS`]).
    pub evals: Vec<EvalRequest>,
    /// The actor ids that share evaluation episodes (≤ [`MAX_EVAL_ACTORS`]).
    pub eval_actors: Vec<u32>,
}

impl WeightsMsg {
    /// An empty message for `task` (all vectors empty, version 0).
    pub fn empty(task: TaskId) -> Self {
        WeightsMsg {
            task,
            version: 0,
            learner: 0,
            policy: PolicySnapshot::default(),
            episode_quota: 0,
            credit_serial: 0,
            evals: Vec::new(),
            eval_actors: Vec::new(),
        }
    }
}

/// Borrowed normalizer statistics, as [`encode_weights`] takes them.
#[derive(Debug, Clone, Copy)]
pub struct NormStatsRef<'a> {
    pub obs_mean: &'a [f32],
    pub obs_std: &'a [f32],
    pub goal_mean: &'a [f32],
    pub goal_std: &'a [f32],
}

/// Why a message was refused. One variant per reason; [`WireError::reason`] names it stably.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum WireError {
    #[error("bad magic: expected {expected:#010x}, got {got:#010x}")]
    BadMagic { expected: u32, got: u32 },
    #[error("unsupported wire version: expected {expected}, got {got}")]
    BadVersion { expected: u32, got: u32 },
    #[error("unknown task code {got}")]
    UnknownTask { got: u32 },
    #[error("wrong task: expected {expected} (code {}), got {got} (code {})", expected.code(), got.code())]
    WrongTask { expected: TaskId, got: TaskId },
    #[error("{field} mismatch: expected {expected}, got {got}")]
    DimMismatch { field: &'static str, expected: u32, got: u32 },
    #[error("steps out of range: expected 1..={max}, got {got}")]
    BadSteps { max: u32, got: u32 },
    #[error("invalid kind: expected 0 (train) or 1 (eval), got {got}")]
    BadKind { got: u32 },
    #[error("{field} length mismatch: expected {expected}, got {got}")]
    PayloadLength { field: &'static str, expected: usize, got: usize },
    #[error("non-finite value in {field} at index {index}: expected a finite f32, got {value}")]
    NonFinite { field: &'static str, index: usize, value: f32 },
    #[error("invalid success value at step {index}: expected 0 or 1, got {value}")]
    BadSuccess { index: usize, value: f32 },
    #[error("n_params mismatch: expected {expected}, got {got}")]
    ParamCount { expected: usize, got: usize },
    #[error("non-positive std in {field} at index {index}: expected > 0, got {value}")]
    NonPositiveStd { field: &'static str, index: usize, value: f32 },
    #[error("cannot encode: {field} has {got} values, expected {expected}")]
    Shape { field: &'static str, expected: usize, got: usize },
    #[error("invalid evaluation field {field}: {detail}")]
    BadEval { field: &'static str, detail: String },
}

impl WireError {
    /// Every value [`WireError::reason`] can return, for counters.
    pub const REASONS: [&'static str; 14] = [
        "magic",
        "version",
        "unknown_task",
        "wrong_task",
        "dims",
        "steps",
        "kind",
        "payload_len",
        "non_finite",
        "success",
        "n_params",
        "std",
        "shape",
        "eval",
    ];

    /// A short stable name of the reason, for counting rejections.
    pub fn reason(&self) -> &'static str {
        match self {
            WireError::BadMagic { .. } => "magic",
            WireError::BadVersion { .. } => "version",
            WireError::UnknownTask { .. } => "unknown_task",
            WireError::WrongTask { .. } => "wrong_task",
            WireError::DimMismatch { .. } => "dims",
            WireError::BadSteps { .. } => "steps",
            WireError::BadKind { .. } => "kind",
            WireError::PayloadLength { .. } => "payload_len",
            WireError::NonFinite { .. } => "non_finite",
            WireError::BadSuccess { .. } => "success",
            WireError::ParamCount { .. } => "n_params",
            WireError::NonPositiveStd { .. } => "std",
            WireError::Shape { .. } => "shape",
            WireError::BadEval { .. } => "eval",
        }
    }
}

fn bad_eval(field: &'static str, detail: impl Into<String>) -> WireError {
    WireError::BadEval { field, detail: detail.into() }
}

/// `(kind, eval_epoch, eval_index)` of an episode kind.
fn kind_to_wire(kind: EpisodeKind) -> (u32, u64, u32) {
    match kind {
        EpisodeKind::Train => (KIND_TRAIN, 0, 0),
        EpisodeKind::Eval(t) => (KIND_EVAL, t.epoch, t.index),
    }
}

fn kind_from_wire(kind: u32, epoch: u64, index: u32) -> Option<EpisodeKind> {
    match kind {
        KIND_TRAIN => Some(EpisodeKind::Train),
        KIND_EVAL => Some(EpisodeKind::Eval(EvalTag { epoch, index })),
        _ => None,
    }
}

/// Payload length (f32 count) of a `steps`-step episode of `task`.
pub fn payload_len(task: TaskId, steps: usize) -> usize {
    let s = task.spec();
    (steps + 1) * (s.obs_dim + s.goal_dim) + s.goal_dim + steps * (s.act_dim + 1)
}

/// Payload length (f32 count) of one policy snapshot of `task` with `n_params` network floats
/// (a weights message carries `1 + n_evals` of them).
pub fn weights_payload_len(task: TaskId, n_params: usize) -> usize {
    let s = task.spec();
    n_params + 2 * (s.obs_dim + s.goal_dim)
}

/// The largest weights payload of `task` with `n_params` network floats (every evaluation slot
/// used): what a transport must size its buffers for.
pub fn max_weights_payload_len(task: TaskId, n_params: usize) -> usize {
    (1 + MAX_EVALS) * weights_payload_len(task, n_params)
}

fn to_u32(field: &'static str, v: usize, max: u32) -> Result<u32, WireError> {
    match u32::try_from(v) {
        Ok(x) if x <= max => Ok(x),
        _ => Err(WireError::Shape { field, expected: max as usize, got: v }),
    }
}

/// Encodes `ep` into `buf` (cleared first, allocation reused) and returns its header.
///
/// Fails only if the episode's arrays do not have the lengths its task and step count imply, if
/// it has 0 or more than [`MAX_STEPS`] steps, or if an evaluation index is out of range. Values
/// are not checked here (the receiver does).
pub fn encode_episode(ep: &Episode, buf: &mut Vec<f32>) -> Result<EpisodeHeader, WireError> {
    let s = ep.task.spec();
    let t = ep.steps();
    if t == 0 || t > MAX_STEPS as usize {
        return Err(WireError::Shape { field: "success (steps)", expected: MAX_STEPS as usize, got: t });
    }
    let checks = [
        ("obs", ep.obs.len(), (t + 1) * s.obs_dim),
        ("achieved_goal", ep.ag.len(), (t + 1) * s.goal_dim),
        ("goal", ep.goal.len(), s.goal_dim),
        ("actions", ep.actions.len(), t * s.act_dim),
    ];
    for (field, got, expected) in checks {
        if got != expected {
            return Err(WireError::Shape { field, expected, got });
        }
    }
    let (kind, eval_epoch, eval_index) = kind_to_wire(ep.meta.kind);
    if eval_index >= MAX_EVAL_EPISODES {
        return Err(bad_eval("eval_index", format!("{eval_index} is not below {MAX_EVAL_EPISODES}")));
    }
    buf.clear();
    buf.reserve(payload_len(ep.task, t));
    buf.extend_from_slice(&ep.obs);
    buf.extend_from_slice(&ep.ag);
    buf.extend_from_slice(&ep.goal);
    buf.extend_from_slice(&ep.actions);
    buf.extend_from_slice(&ep.success);
    Ok(EpisodeHeader {
        magic: EPISODE_MAGIC,
        version: WIRE_VERSION,
        task: ep.task.code(),
        obs_dim: s.obs_dim as u32,
        goal_dim: s.goal_dim as u32,
        act_dim: s.act_dim as u32,
        steps: t as u32,
        actor_id: ep.meta.actor_id,
        incarnation: ep.meta.incarnation,
        seq: ep.meta.seq,
        policy_version: ep.meta.policy_version,
        kind,
        payload_len: to_u32("payload", buf.len(), u32::MAX)?,
        learner: ep.meta.learner,
        eval_epoch,
        eval_index,
        reserved: 0,
    })
}

fn check_common(
    magic_expected: u32,
    magic: u32,
    version: u32,
    task: u32,
    expected_task: TaskId,
) -> Result<(), WireError> {
    if magic != magic_expected {
        return Err(WireError::BadMagic { expected: magic_expected, got: magic });
    }
    if version != WIRE_VERSION {
        return Err(WireError::BadVersion { expected: WIRE_VERSION, got: version });
    }
    let got = TaskId::from_code(task).ok_or(WireError::UnknownTask { got: task })?;
    if got != expected_task {
        return Err(WireError::WrongTask { expected: expected_task, got });
    }
    Ok(())
}

fn check_dim(field: &'static str, expected: usize, got: u32) -> Result<(), WireError> {
    if expected != got as usize {
        return Err(WireError::DimMismatch { field, expected: expected as u32, got });
    }
    Ok(())
}

fn check_len(field: &'static str, expected: usize, got: usize) -> Result<(), WireError> {
    if expected != got {
        return Err(WireError::PayloadLength { field, expected, got });
    }
    Ok(())
}

fn check_finite(field: &'static str, values: &[f32]) -> Result<(), WireError> {
    match values.iter().position(|v| !v.is_finite()) {
        None => Ok(()),
        Some(index) => Err(WireError::NonFinite { field, index, value: values[index] }),
    }
}

/// Splits `payload` into consecutive parts of the given lengths (which must add up to its length;
/// the callers have checked that).
fn split_parts<const N: usize>(payload: &[f32], lens: [usize; N]) -> [&[f32]; N] {
    let mut rest = payload;
    lens.map(|n| {
        let (head, tail) = rest.split_at(n.min(rest.len()));
        rest = tail;
        head
    })
}

/// Validates an episode message and decodes it into `out` (allocations reused).
///
/// `out` is written only when the message is valid. The checks, in order: magic, version, task
/// known and equal to `expected_task`, dims equal to the task's spec, kind and its evaluation
/// fields (zero for training episodes, an index below [`MAX_EVAL_EPISODES`] for evaluation ones),
/// `1 ≤ steps ≤ MAX_STEPS`, header `payload_len` and the actual payload length equal to
/// [`payload_len`]`(task, steps)`, every value finite, every success value 0 or 1.
pub fn decode_episode(
    h: &EpisodeHeader,
    payload: &[f32],
    expected_task: TaskId,
    out: &mut Episode,
) -> Result<(), WireError> {
    check_common(EPISODE_MAGIC, h.magic, h.version, h.task, expected_task)?;
    let s = expected_task.spec();
    check_dim("obs_dim", s.obs_dim, h.obs_dim)?;
    check_dim("goal_dim", s.goal_dim, h.goal_dim)?;
    check_dim("act_dim", s.act_dim, h.act_dim)?;
    let kind = kind_from_wire(h.kind, h.eval_epoch, h.eval_index).ok_or(WireError::BadKind { got: h.kind })?;
    if h.reserved != 0 {
        return Err(bad_eval("reserved", format!("expected 0, got {}", h.reserved)));
    }
    match kind {
        EpisodeKind::Train if h.eval_epoch != 0 || h.eval_index != 0 => {
            return Err(bad_eval(
                "eval_epoch/eval_index",
                format!("a training episode has none, got {}/{}", h.eval_epoch, h.eval_index),
            ));
        }
        EpisodeKind::Eval(t) if t.index >= MAX_EVAL_EPISODES => {
            return Err(bad_eval("eval_index", format!("{} is not below {MAX_EVAL_EPISODES}", t.index)));
        }
        _ => {}
    }
    if h.steps == 0 || h.steps > MAX_STEPS {
        return Err(WireError::BadSteps { max: MAX_STEPS, got: h.steps });
    }
    let t = h.steps as usize;
    let expected = payload_len(expected_task, t);
    check_len("header payload_len", expected, h.payload_len as usize)?;
    check_len("payload", expected, payload.len())?;
    let [obs, ag, goal, actions, success] =
        split_parts(payload, [(t + 1) * s.obs_dim, (t + 1) * s.goal_dim, s.goal_dim, t * s.act_dim, t]);
    check_finite("obs", obs)?;
    check_finite("achieved_goal", ag)?;
    check_finite("goal", goal)?;
    check_finite("actions", actions)?;
    if let Some(index) = success.iter().position(|&v| v != 0.0 && v != 1.0) {
        return Err(WireError::BadSuccess { index, value: success[index] });
    }
    out.task = expected_task;
    out.meta = EpisodeMeta {
        actor_id: h.actor_id,
        incarnation: h.incarnation,
        seq: h.seq,
        policy_version: h.policy_version,
        learner: h.learner,
        kind,
    };
    out.clear();
    out.obs.extend_from_slice(obs);
    out.ag.extend_from_slice(ag);
    out.goal.extend_from_slice(goal);
    out.actions.extend_from_slice(actions);
    // Normalise -0.0 to 0.0 so the stored flags are canonical.
    out.success.extend(success.iter().map(|&v| if v == 1.0 { 1.0 } else { 0.0 }));
    Ok(())
}

/// Appends one policy snapshot to `buf`, after checking its statistics have the task's dims.
fn push_snapshot(task: TaskId, p: &PolicySnapshot, buf: &mut Vec<f32>) -> Result<(), WireError> {
    let s = task.spec();
    let checks = [
        ("obs_mean", p.obs_mean.len(), s.obs_dim),
        ("obs_std", p.obs_std.len(), s.obs_dim),
        ("goal_mean", p.goal_mean.len(), s.goal_dim),
        ("goal_std", p.goal_std.len(), s.goal_dim),
    ];
    for (field, got, expected) in checks {
        if got != expected {
            return Err(WireError::Shape { field, expected, got });
        }
    }
    buf.extend_from_slice(&p.params);
    buf.extend_from_slice(&p.obs_mean);
    buf.extend_from_slice(&p.obs_std);
    buf.extend_from_slice(&p.goal_mean);
    buf.extend_from_slice(&p.goal_std);
    Ok(())
}

/// Encodes a weights message into `buf` (cleared first) and returns its header.
///
/// Fails if a statistics slice does not have the task's dimension, `params` has more than
/// [`MAX_PARAMS`] values, an evaluation's network differs in size from the main one, or the
/// evaluation lists exceed [`MAX_EVALS`] / [`MAX_EVAL_ACTORS`] / [`MAX_EVAL_EPISODES`].
pub fn encode_weights_msg(msg: &WeightsMsg, buf: &mut Vec<f32>) -> Result<WeightsHeader, WireError> {
    let s = msg.task.spec();
    let n = msg.policy.params.len();
    let n_params = to_u32("params", n, MAX_PARAMS)?;
    if msg.evals.len() > MAX_EVALS {
        return Err(WireError::Shape { field: "evals", expected: MAX_EVALS, got: msg.evals.len() });
    }
    if msg.eval_actors.len() > MAX_EVAL_ACTORS {
        return Err(WireError::Shape { field: "eval_actors", expected: MAX_EVAL_ACTORS, got: msg.eval_actors.len() });
    }
    buf.clear();
    buf.reserve((1 + msg.evals.len()) * weights_payload_len(msg.task, n));
    push_snapshot(msg.task, &msg.policy, buf)?;
    let mut evals = [EvalSlot::default(); MAX_EVALS];
    for (slot, e) in evals.iter_mut().zip(&msg.evals) {
        if e.policy.params.len() != n {
            return Err(WireError::Shape { field: "eval params", expected: n, got: e.policy.params.len() });
        }
        if e.episodes == 0 || e.episodes > MAX_EVAL_EPISODES {
            return Err(bad_eval("episodes", format!("{} is not in 1..={MAX_EVAL_EPISODES}", e.episodes)));
        }
        push_snapshot(msg.task, &e.policy, buf)?;
        *slot = EvalSlot { epoch: e.epoch, version: e.version, done: e.done, episodes: e.episodes, reserved: 0 };
    }
    let mut eval_actors = [0u32; MAX_EVAL_ACTORS];
    eval_actors[..msg.eval_actors.len()].copy_from_slice(&msg.eval_actors);
    Ok(WeightsHeader {
        magic: WEIGHTS_MAGIC,
        version: WIRE_VERSION,
        task: msg.task.code(),
        obs_dim: s.obs_dim as u32,
        policy_version: msg.version,
        goal_dim: s.goal_dim as u32,
        n_params,
        payload_len: to_u32("payload", buf.len(), u32::MAX)?,
        episode_quota: msg.episode_quota,
        learner: msg.learner,
        credit_serial: msg.credit_serial,
        n_evals: msg.evals.len() as u32,
        n_eval_actors: msg.eval_actors.len() as u32,
        evals,
        eval_actors,
    })
}

/// The five parts of one snapshot in a weights payload.
fn snapshot_parts(task: TaskId, n: usize, part: &[f32]) -> [&[f32]; 5] {
    let s = task.spec();
    split_parts(part, [n, s.obs_dim, s.obs_dim, s.goal_dim, s.goal_dim])
}

/// Checks one snapshot's part of a weights payload: finite values, positive stds.
fn check_snapshot(task: TaskId, n: usize, part: &[f32]) -> Result<(), WireError> {
    let [params, obs_mean, obs_std, goal_mean, goal_std] = snapshot_parts(task, n, part);
    check_finite("params", params)?;
    check_finite("obs_mean", obs_mean)?;
    check_finite("obs_std", obs_std)?;
    check_finite("goal_mean", goal_mean)?;
    check_finite("goal_std", goal_std)?;
    for (field, std) in [("obs_std", obs_std), ("goal_std", goal_std)] {
        if let Some(index) = std.iter().position(|&v| v <= 0.0) {
            return Err(WireError::NonPositiveStd { field, index, value: std[index] });
        }
    }
    Ok(())
}

/// Copies a checked snapshot part into `out` (allocations reused).
fn copy_snapshot(task: TaskId, n: usize, part: &[f32], out: &mut PolicySnapshot) {
    let [params, obs_mean, obs_std, goal_mean, goal_std] = snapshot_parts(task, n, part);
    for (dst, src) in [
        (&mut out.params, params),
        (&mut out.obs_mean, obs_mean),
        (&mut out.obs_std, obs_std),
        (&mut out.goal_mean, goal_mean),
        (&mut out.goal_std, goal_std),
    ] {
        dst.clear();
        dst.extend_from_slice(src);
    }
}

/// Validates a weights message and decodes it into `out` (allocations reused).
///
/// `expected_params` is the actor network size the receiver was built for (`None`: any size up
/// to [`MAX_PARAMS`]). Checks magic, version, task, dims, `n_params`, the evaluation fields
/// (counts within their maxima, 1..=64 episodes, no finished bit beyond them), both lengths, that
/// every value is finite and every std is > 0. `out` is written only when the message is valid.
pub fn decode_weights(
    h: &WeightsHeader,
    payload: &[f32],
    expected_task: TaskId,
    expected_params: Option<usize>,
    out: &mut WeightsMsg,
) -> Result<(), WireError> {
    check_common(WEIGHTS_MAGIC, h.magic, h.version, h.task, expected_task)?;
    let s = expected_task.spec();
    check_dim("obs_dim", s.obs_dim, h.obs_dim)?;
    check_dim("goal_dim", s.goal_dim, h.goal_dim)?;
    let n = h.n_params as usize;
    match expected_params {
        Some(expected) if expected != n => return Err(WireError::ParamCount { expected, got: n }),
        None if h.n_params > MAX_PARAMS => {
            return Err(WireError::ParamCount { expected: MAX_PARAMS as usize, got: n });
        }
        _ => {}
    }
    let n_evals = h.n_evals as usize;
    if n_evals > MAX_EVALS {
        return Err(bad_eval("n_evals", format!("{n_evals} is above {MAX_EVALS}")));
    }
    if h.n_eval_actors as usize > MAX_EVAL_ACTORS {
        return Err(bad_eval("n_eval_actors", format!("{} is above {MAX_EVAL_ACTORS}", h.n_eval_actors)));
    }
    for slot in &h.evals[..n_evals] {
        if slot.episodes == 0 || slot.episodes > MAX_EVAL_EPISODES {
            return Err(bad_eval("episodes", format!("{} is not in 1..={MAX_EVAL_EPISODES}", slot.episodes)));
        }
        if slot.episodes < 64 && slot.done >> slot.episodes != 0 {
            return Err(bad_eval("done", format!("{:#x} marks episodes beyond {}", slot.done, slot.episodes)));
        }
    }
    let one = weights_payload_len(expected_task, n);
    let expected = one * (1 + n_evals);
    check_len("header payload_len", expected, h.payload_len as usize)?;
    check_len("payload", expected, payload.len())?;
    let part = |i: usize| &payload[i * one..(i + 1) * one];
    for i in 0..=n_evals {
        check_snapshot(expected_task, n, part(i))?;
    }
    copy_snapshot(expected_task, n, part(0), &mut out.policy);
    out.evals.resize_with(n_evals, || EvalRequest {
        epoch: 0,
        version: 0,
        episodes: 0,
        done: 0,
        policy: PolicySnapshot::default(),
    });
    for (i, (e, slot)) in out.evals.iter_mut().zip(&h.evals).enumerate() {
        copy_snapshot(expected_task, n, part(1 + i), &mut e.policy);
        (e.epoch, e.version, e.episodes, e.done) = (slot.epoch, slot.version, slot.episodes, slot.done);
    }
    out.task = expected_task;
    out.version = h.policy_version;
    out.learner = h.learner;
    out.episode_quota = h.episode_quota;
    out.credit_serial = h.credit_serial;
    out.eval_actors.clear();
    out.eval_actors.extend_from_slice(&h.eval_actors[..h.n_eval_actors as usize]);
    Ok(())
}

#[cfg(test)]
pub(crate) mod tests {
    use super::*;
    use proptest::prelude::*;

    /// A valid episode of `task` with `steps` steps and deterministic contents.
    pub(crate) fn sample_episode(task: TaskId, steps: usize, seq: u64) -> Episode {
        let s = task.spec();
        let mut ep = Episode::with_capacity(task, steps);
        let f = |i: usize| ((i as f32) * 0.37 + seq as f32).sin();
        ep.obs.extend((0..(steps + 1) * s.obs_dim).map(f));
        ep.ag.extend((0..(steps + 1) * s.goal_dim).map(|i| f(i + 7)));
        ep.goal.extend((0..s.goal_dim).map(|i| f(i + 11)));
        ep.actions.extend((0..steps * s.act_dim).map(|i| f(i + 13).clamp(-1.0, 1.0)));
        ep.success.extend((0..steps).map(|i| if i % 3 == 0 { 1.0 } else { 0.0 }));
        ep.meta = EpisodeMeta {
            actor_id: 3,
            incarnation: 0xDEAD_BEEF,
            seq,
            policy_version: 17,
            learner: 0xC0FFEE,
            kind: EpisodeKind::Eval(EvalTag { epoch: 12, index: 7 }),
        };
        ep
    }

    pub(crate) fn sample_snapshot(task: TaskId, n_params: usize, salt: f32) -> PolicySnapshot {
        let s = task.spec();
        PolicySnapshot {
            params: (0..n_params).map(|i| (i as f32 * 0.01 + salt).cos()).collect(),
            obs_mean: vec![0.5; s.obs_dim],
            obs_std: vec![1.5; s.obs_dim],
            goal_mean: vec![-0.25; s.goal_dim],
            goal_std: vec![0.01; s.goal_dim],
        }
    }

    pub(crate) fn sample_weights(task: TaskId, n_params: usize, version: u64) -> WeightsMsg {
        WeightsMsg {
            task,
            version,
            learner: 0xABCD,
            policy: sample_snapshot(task, n_params, version as f32),
            episode_quota: (version % 5) as u32,
            credit_serial: version * 3 + 1,
            evals: Vec::new(),
            eval_actors: Vec::new(),
        }
    }

    fn encoded(task: TaskId) -> (EpisodeHeader, Vec<f32>) {
        let ep = sample_episode(task, 50, 5);
        let mut buf = Vec::new();
        let h = encode_episode(&ep, &mut buf).expect("valid episode encodes");
        (h, buf)
    }

    fn reason_of(h: &EpisodeHeader, p: &[f32], task: TaskId) -> &'static str {
        let mut out = Episode::with_capacity(task, 0);
        decode_episode(h, p, task, &mut out).expect_err("must be rejected").reason()
    }

    #[test]
    fn episode_round_trips_for_every_task() {
        for task in TaskId::ALL {
            for steps in [1, 50, 1000] {
                let ep = sample_episode(task, steps, 9);
                let mut buf = vec![42.0; 3];
                let h = encode_episode(&ep, &mut buf).expect("encodes");
                assert_eq!(buf.len(), payload_len(task, steps));
                assert_eq!(h.payload_len as usize, buf.len());
                let mut out = Episode::with_capacity(TaskId::FetchReach, 0);
                decode_episode(&h, &buf, task, &mut out).expect("decodes");
                assert_eq!(out, ep);
                assert_eq!(h.meta(), Some(ep.meta));
            }
        }
    }

    #[test]
    fn headers_round_trip_through_bytes() {
        let ep = sample_episode(TaskId::HandReach, 7, 3);
        let h = encode_episode(&ep, &mut Vec::new()).expect("encodes");
        assert_eq!(EpisodeHeader::from_le_bytes(&h.to_le_bytes()), h);
        let mut msg = sample_weights(TaskId::FetchPush, 10, 4);
        msg.eval_actors = vec![3, 1];
        msg.evals.push(EvalRequest { epoch: 9, version: 4, episodes: 10, done: 5, policy: msg.policy.clone() });
        let h = encode_weights_msg(&msg, &mut Vec::new()).expect("encodes");
        assert_eq!(WeightsHeader::from_le_bytes(&h.to_le_bytes()), h);
        assert_eq!(&h.to_le_bytes()[..4], b"ERHW");
    }

    #[test]
    fn header_layout_has_no_padding() {
        assert_eq!(std::mem::size_of::<EpisodeHeader>(), 88);
        assert_eq!(std::mem::size_of::<EvalSlot>(), 32);
        assert_eq!(std::mem::size_of::<WeightsHeader>(), 64 + 32 * MAX_EVALS + 4 * MAX_EVAL_ACTORS);
        assert_eq!(&EPISODE_MAGIC.to_le_bytes(), b"ERHE");
    }

    #[test]
    fn encode_rejects_bad_shapes() {
        let mut ep = sample_episode(TaskId::FetchPush, 10, 0);
        ep.obs.pop();
        assert_eq!(encode_episode(&ep, &mut Vec::new()).map_err(|e| e.reason()), Err("shape"));
        let mut ep = Episode::with_capacity(TaskId::FetchPush, 0);
        ep.goal = vec![0.0; 3];
        assert_eq!(encode_episode(&ep, &mut Vec::new()).map_err(|e| e.reason()), Err("shape"));
    }

    #[test]
    fn each_corruption_is_rejected_with_its_reason() {
        let task = TaskId::FetchPush;
        let (h, p) = encoded(task);
        let with = |f: &dyn Fn(&mut EpisodeHeader)| {
            let mut h2 = h;
            f(&mut h2);
            h2
        };
        assert_eq!(reason_of(&with(&|h| h.magic = u32::from_le_bytes(*b"XXXX")), &p, task), "magic");
        assert_eq!(reason_of(&with(&|h| h.version = 1), &p, task), "version");
        assert_eq!(reason_of(&with(&|h| h.task = 99), &p, task), "unknown_task");
        assert_eq!(reason_of(&h, &p, TaskId::FetchSlide), "wrong_task");
        assert_eq!(reason_of(&with(&|h| h.obs_dim = 10), &p, task), "dims");
        assert_eq!(reason_of(&with(&|h| h.goal_dim = 4), &p, task), "dims");
        assert_eq!(reason_of(&with(&|h| h.act_dim = 3), &p, task), "dims");
        assert_eq!(reason_of(&with(&|h| h.kind = 2), &p, task), "kind");
        assert_eq!(reason_of(&with(&|h| h.eval_index = MAX_EVAL_EPISODES), &p, task), "eval");
        assert_eq!(reason_of(&with(&|h| h.reserved = 1), &p, task), "eval");
        assert_eq!(reason_of(&with(&|h| h.kind = KIND_TRAIN), &p, task), "eval", "a training episode has no tag");
        assert_eq!(reason_of(&with(&|h| h.steps = 0), &p, task), "steps");
        assert_eq!(reason_of(&with(&|h| h.steps = MAX_STEPS + 1), &p, task), "steps");
        assert_eq!(reason_of(&with(&|h| h.steps = 49), &p, task), "payload_len");
        assert_eq!(reason_of(&with(&|h| h.payload_len += 1), &p, task), "payload_len");
        assert_eq!(reason_of(&h, &p[..p.len() - 1], task), "payload_len");
        let mut longer = p.clone();
        longer.push(0.0);
        assert_eq!(reason_of(&h, &longer, task), "payload_len");
        for (at, v) in [(0, f32::NAN), (1300, f32::INFINITY), (p.len() - 60, f32::NEG_INFINITY)] {
            let mut bad = p.clone();
            bad[at] = v;
            assert_eq!(reason_of(&h, &bad, task), "non_finite", "index {at}");
        }
        for v in [0.5, -1.0, 2.0, f32::NAN] {
            let mut bad = p.clone();
            let last = bad.len() - 1;
            bad[last] = v;
            assert_eq!(reason_of(&h, &bad, task), "success", "value {v}");
        }
        // Messages name the field, the expected and the got value.
        let mut out = Episode::with_capacity(task, 0);
        let e = decode_episode(&with(&|h| h.obs_dim = 10), &p, task, &mut out).expect_err("dims");
        assert_eq!(e.to_string(), "obs_dim mismatch: expected 25, got 10");
        assert_eq!(out.steps(), 0, "out is untouched on error");
    }

    #[test]
    fn every_reason_is_listed() {
        let all: std::collections::HashSet<_> = WireError::REASONS.into_iter().collect();
        assert_eq!(all.len(), WireError::REASONS.len());
        let samples = [
            WireError::BadMagic { expected: 0, got: 1 },
            WireError::BadVersion { expected: 0, got: 1 },
            WireError::UnknownTask { got: 0 },
            WireError::WrongTask { expected: TaskId::FetchPush, got: TaskId::HandReach },
            WireError::DimMismatch { field: "x", expected: 0, got: 1 },
            WireError::BadSteps { max: 0, got: 1 },
            WireError::BadKind { got: 3 },
            WireError::PayloadLength { field: "x", expected: 0, got: 1 },
            WireError::NonFinite { field: "x", index: 0, value: f32::NAN },
            WireError::BadSuccess { index: 0, value: 0.5 },
            WireError::ParamCount { expected: 0, got: 1 },
            WireError::NonPositiveStd { field: "x", index: 0, value: 0.0 },
            WireError::Shape { field: "x", expected: 0, got: 1 },
            WireError::BadEval { field: "x", detail: String::new() },
        ];
        for e in &samples {
            assert!(all.contains(e.reason()), "{e}");
        }
        assert_eq!(samples.len(), all.len());
    }

    #[test]
    fn weights_round_trip_and_corruptions() {
        let task = TaskId::HandReach;
        let msg = sample_weights(task, 1234, 77);
        let mut buf = Vec::new();
        let h = encode_weights_msg(&msg, &mut buf).expect("encodes");
        assert_eq!(buf.len(), weights_payload_len(task, 1234));
        let mut out = WeightsMsg::empty(TaskId::FetchReach);
        decode_weights(&h, &buf, task, Some(1234), &mut out).expect("decodes");
        assert_eq!(out, msg);
        decode_weights(&h, &buf, task, None, &mut out).expect("decodes without a size");

        let reason = |h: &WeightsHeader, p: &[f32], t: TaskId, n: Option<usize>| {
            let mut o = WeightsMsg::empty(t);
            decode_weights(h, p, t, n, &mut o).expect_err("rejected").reason()
        };
        let with = |f: &dyn Fn(&mut WeightsHeader)| {
            let mut h2 = h;
            f(&mut h2);
            h2
        };
        assert_eq!(reason(&with(&|h| h.magic = EPISODE_MAGIC), &buf, task, None), "magic");
        assert_eq!(reason(&with(&|h| h.version = 0), &buf, task, None), "version");
        assert_eq!(reason(&with(&|h| h.task = 0), &buf, task, None), "unknown_task");
        assert_eq!(reason(&h, &buf, TaskId::FetchPush, None), "wrong_task");
        assert_eq!(reason(&with(&|h| h.obs_dim = 25), &buf, task, None), "dims");
        assert_eq!(reason(&with(&|h| h.goal_dim = 3), &buf, task, None), "dims");
        assert_eq!(reason(&h, &buf, task, Some(1000)), "n_params");
        assert_eq!(reason(&with(&|h| h.n_params = u32::MAX), &buf, task, None), "n_params");
        assert_eq!(reason(&with(&|h| h.n_params = 1233), &buf, task, None), "payload_len");
        assert_eq!(reason(&h, &buf[1..], task, None), "payload_len");
        let mut bad = buf.clone();
        bad[5] = f32::NAN;
        assert_eq!(reason(&h, &bad, task, None), "non_finite");
        let mut bad = buf.clone();
        let last = bad.len() - 1;
        bad[last] = 0.0;
        assert_eq!(reason(&h, &bad, task, None), "std");

        let mut short = msg.clone();
        short.policy.goal_std.pop();
        assert_eq!(encode_weights_msg(&short, &mut buf).map_err(|e| e.reason()), Err("shape"));
    }

    #[test]
    fn evaluation_requests_round_trip_and_are_checked() {
        let task = TaskId::FetchPush;
        let mut msg = sample_weights(task, 300, 9);
        msg.eval_actors = vec![2, 0];
        for (i, epoch) in [4u64, 5].into_iter().enumerate() {
            msg.evals.push(EvalRequest {
                epoch,
                version: 7 + i as u64,
                episodes: 10,
                done: 0b101,
                policy: sample_snapshot(task, 300, epoch as f32),
            });
        }
        let mut buf = Vec::new();
        let h = encode_weights_msg(&msg, &mut buf).expect("encodes");
        assert_eq!(buf.len(), 3 * weights_payload_len(task, 300));
        assert!(buf.len() <= max_weights_payload_len(task, 300));
        let mut out = WeightsMsg::empty(task);
        decode_weights(&h, &buf, task, Some(300), &mut out).expect("decodes");
        assert_eq!(out, msg);
        // A message without evaluations after one with them leaves none behind.
        let plain = sample_weights(task, 300, 10);
        let h2 = encode_weights_msg(&plain, &mut buf).expect("encodes");
        decode_weights(&h2, &buf, task, Some(300), &mut out).expect("decodes");
        assert_eq!(out, plain);

        let h = encode_weights_msg(&msg, &mut buf).expect("encodes");
        let reason = |h: &WeightsHeader, p: &[f32]| {
            let mut o = sample_weights(task, 300, 1);
            let before = o.clone();
            let r = decode_weights(h, p, task, Some(300), &mut o).expect_err("rejected").reason();
            assert_eq!(o, before, "out is untouched on error");
            r
        };
        let with = |f: &dyn Fn(&mut WeightsHeader)| {
            let mut h2 = h;
            f(&mut h2);
            h2
        };
        assert_eq!(reason(&with(&|h| h.n_evals = MAX_EVALS as u32 + 1), &buf), "eval");
        assert_eq!(reason(&with(&|h| h.n_eval_actors = MAX_EVAL_ACTORS as u32 + 1), &buf), "eval");
        assert_eq!(reason(&with(&|h| h.evals[1].episodes = 0), &buf), "eval");
        assert_eq!(reason(&with(&|h| h.evals[0].episodes = MAX_EVAL_EPISODES + 1), &buf), "eval");
        assert_eq!(reason(&with(&|h| h.evals[0].done = 1 << 10), &buf), "eval");
        assert_eq!(reason(&with(&|h| h.n_evals = 1), &buf), "payload_len");
        let mut bad = buf.clone();
        let last = bad.len() - 1;
        bad[last] = -1.0;
        assert_eq!(reason(&h, &bad), "std", "the last evaluation's stds are checked too");
        let mut bad = buf.clone();
        bad[weights_payload_len(task, 300) + 3] = f32::NAN;
        assert_eq!(reason(&h, &bad), "non_finite");

        let mut odd = msg.clone();
        odd.evals[0].policy.params.pop();
        assert_eq!(encode_weights_msg(&odd, &mut buf).map_err(|e| e.reason()), Err("shape"));
        let mut many = msg.clone();
        many.eval_actors = (0..9).collect();
        assert_eq!(encode_weights_msg(&many, &mut buf).map_err(|e| e.reason()), Err("shape"));
    }

    fn arb_header() -> impl Strategy<Value = EpisodeHeader> {
        let small = prop_oneof![0u32..8, 0u32..70, any::<u32>()];
        (
            prop_oneof![Just(EPISODE_MAGIC), any::<u32>()],
            prop_oneof![Just(WIRE_VERSION), any::<u32>()],
            small.clone(),
            (small.clone(), small.clone(), small.clone()),
            prop_oneof![1u32..60, any::<u32>()],
            any::<(u32, u64, u64, u64)>(),
            prop_oneof![0u32..3, any::<u32>()],
            prop_oneof![0u32..4000, any::<u32>()],
            (any::<u64>(), prop_oneof![Just(0u64), any::<u64>()], prop_oneof![0u32..70, any::<u32>()], 0u32..2),
        )
            .prop_map(|(magic, version, task, (o, g, a), steps, (actor_id, inc, seq, pv), kind, len, eval)| {
                EpisodeHeader {
                    magic,
                    version,
                    task,
                    obs_dim: o,
                    goal_dim: g,
                    act_dim: a,
                    steps,
                    actor_id,
                    incarnation: inc,
                    seq,
                    policy_version: pv,
                    kind,
                    payload_len: len,
                    learner: eval.0,
                    eval_epoch: eval.1,
                    eval_index: eval.2,
                    reserved: eval.3,
                }
            })
    }

    fn arb_f32() -> impl Strategy<Value = f32> {
        prop_oneof![
            -2.0f32..2.0,
            Just(0.0),
            Just(1.0),
            Just(f32::NAN),
            Just(f32::INFINITY),
            any::<u32>().prop_map(f32::from_bits),
        ]
    }

    proptest! {
        #![proptest_config(ProptestConfig { cases: 2000, ..ProptestConfig::default() })]

        #[test]
        fn decode_never_panics_on_random_input(
            h in arb_header(),
            p in proptest::collection::vec(arb_f32(), 0..3000),
            task_i in 0usize..5,
        ) {
            let task = TaskId::ALL[task_i];
            let mut out = Episode::with_capacity(task, 0);
            let r = decode_episode(&h, &p, task, &mut out);
            if r.is_ok() {
                prop_assert_eq!(out.check_shape(), Ok(()));
            }
        }

        #[test]
        fn decode_never_panics_on_mutated_valid_messages(
            task_i in 0usize..5,
            steps in 1usize..60,
            header_edits in proptest::collection::vec((0usize..17, any::<u64>()), 0..3),
            payload_edits in proptest::collection::vec((any::<usize>(), arb_f32()), 0..4),
            truncate in prop_oneof![Just(None), any::<usize>().prop_map(Some)],
        ) {
            let task = TaskId::ALL[task_i];
            let ep = sample_episode(task, steps, 1);
            let mut p = Vec::new();
            let mut h = encode_episode(&ep, &mut p).map_err(|e| TestCaseError::fail(e.to_string()))?;
            for (field, v) in &header_edits {
                let v32 = *v as u32;
                match field {
                    0 => h.magic = v32,
                    1 => h.version = v32,
                    2 => h.task = v32,
                    3 => h.obs_dim = v32,
                    4 => h.goal_dim = v32,
                    5 => h.act_dim = v32,
                    6 => h.steps = v32,
                    7 => h.actor_id = v32,
                    8 => h.incarnation = *v,
                    9 => h.seq = *v,
                    10 => h.policy_version = *v,
                    11 => h.kind = v32,
                    12 => h.payload_len = v32,
                    13 => h.learner = *v,
                    14 => h.eval_epoch = *v,
                    15 => h.eval_index = v32,
                    _ => h.reserved = v32,
                }
            }
            let n = p.len();
            for (at, v) in &payload_edits {
                p[at % n] = *v;
            }
            if let Some(t) = truncate {
                p.truncate(t % (n + 1));
            }
            let mut out = Episode::with_capacity(task, 0);
            if decode_episode(&h, &p, task, &mut out).is_ok() {
                prop_assert_eq!(out.check_shape(), Ok(()));
                prop_assert!(out.obs.iter().chain(&out.ag).chain(&out.goal).chain(&out.actions).all(|v| v.is_finite()));
            }
        }

        #[test]
        fn decode_weights_never_panics(
            magic in prop_oneof![Just(WEIGHTS_MAGIC), any::<u32>()],
            task in 0u32..7,
            dims in (0u32..70, 0u32..20),
            n_params in prop_oneof![0u32..100, any::<u32>()],
            len in prop_oneof![0u32..300, any::<u32>()],
            p in proptest::collection::vec(arb_f32(), 0..300),
            expected in prop_oneof![Just(None), (0usize..100).prop_map(Some)],
            evals in (0u32..6, 0u32..10, any::<u64>(), 0u32..70),
        ) {
            let h = WeightsHeader {
                magic, version: WIRE_VERSION, task, obs_dim: dims.0, policy_version: 1,
                goal_dim: dims.1, n_params, payload_len: len, episode_quota: 0, learner: 1, credit_serial: 2,
                n_evals: evals.0, n_eval_actors: evals.1,
                evals: [EvalSlot { epoch: 1, version: 2, done: evals.2, episodes: evals.3, reserved: 0 }; MAX_EVALS],
                eval_actors: [0; MAX_EVAL_ACTORS],
            };
            let mut out = WeightsMsg::empty(TaskId::FetchReach);
            let _ = decode_weights(&h, &p, TaskId::FetchReach, expected, &mut out);
        }
    }
}
