//! The versioned wire format of the two actor/learner flows: episodes (actor → learner) and
//! weights (learner → actors).
//!
//! A message is a fixed `#[repr(C)]` header plus a flat `[f32]` payload, which is exactly what an
//! iceoryx2 `publish_subscribe::<[f32]>().user_header::<H>()` service carries; the in-process
//! transport moves the same pair through a channel, so both go through the same validation.
//!
//! Episode payload, in this order (T = `steps`):
//! `obs` `(T+1)×obs_dim`, achieved goals `(T+1)×goal_dim`, desired `goal` `goal_dim`,
//! `actions` `T×act_dim`, `success` `T` (each 0.0 or 1.0).
//!
//! Weights payload, in this order: the actor network's `n_params` floats, then the normalizer
//! statistics `obs_mean` `obs_dim`, `obs_std` `obs_dim`, `goal_mean` `goal_dim`,
//! `goal_std` `goal_dim`.
//!
//! Decoding never panics and never trusts the header: every count is checked against the task's
//! spec before any slice is taken, and every value must be finite. Each rejection is a distinct
//! [`WireError`] variant with a stable [`WireError::reason`] string, so receivers can count
//! rejections by reason.

use iceoryx2::prelude::ZeroCopySend;

use crate::episode::{Episode, EpisodeKind, EpisodeMeta};
use crate::task::TaskId;

/// `b"ERHE"` read as a little-endian `u32`: first field of every [`EpisodeHeader`].
pub const EPISODE_MAGIC: u32 = u32::from_le_bytes(*b"ERHE");
/// `b"ERHW"` read as a little-endian `u32`: first field of every [`WeightsHeader`].
pub const WEIGHTS_MAGIC: u32 = u32::from_le_bytes(*b"ERHW");
/// The wire format version both headers carry. Bump on any layout or semantic change.
pub const WIRE_VERSION: u32 = 1;
/// Largest episode length accepted on the wire.
pub const MAX_STEPS: u32 = 1000;
/// Largest actor network accepted on the wire (floats), 64 Mi (256 MiB).
pub const MAX_PARAMS: u32 = 1 << 26;

/// Wire value of [`EpisodeKind::Train`].
pub const KIND_TRAIN: u32 = 0;
/// Wire value of [`EpisodeKind::Eval`].
pub const KIND_EVAL: u32 = 1;

/// Header of one episode message. The payload layout is described in the module docs.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("ErherEpisodeHeader")]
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
}

impl EpisodeHeader {
    /// The (untrusted) metadata the header claims, or `None` if `kind` is invalid.
    pub fn meta(&self) -> Option<EpisodeMeta> {
        Some(EpisodeMeta {
            actor_id: self.actor_id,
            incarnation: self.incarnation,
            seq: self.seq,
            policy_version: self.policy_version,
            kind: kind_from_wire(self.kind)?,
        })
    }
}

/// Header of one weights message. The payload layout is described in the module docs.
#[repr(C)]
#[derive(Debug, Default, Clone, Copy, PartialEq, Eq, ZeroCopySend)]
#[type_name("ErherWeightsHeader")]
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
    /// Number of actor network floats at the start of the payload.
    pub n_params: u32,
    /// Number of f32 in the payload; must equal [`weights_payload_len`]`(task, n_params)`.
    pub payload_len: u32,
    /// [`WeightsMsg::episode_quota`] (also keeps the struct free of implicit padding).
    pub episode_quota: u32,
}

/// One weights broadcast: the actor network and the normalizer statistics it was trained with.
#[derive(Debug, Clone, PartialEq)]
pub struct WeightsMsg {
    pub task: TaskId,
    /// Monotonic version of the learner's weights (newest wins).
    pub version: u64,
    /// Flat actor network parameters.
    pub params: Vec<f32>,
    pub obs_mean: Vec<f32>,
    pub obs_std: Vec<f32>,
    pub goal_mean: Vec<f32>,
    pub goal_std: Vec<f32>,
    /// Training episodes each actor may make with this version, set by the learner so that all
    /// actors together make about what it consumes per version (policy lag stays near zero
    /// whatever the actor count). 0: no quota from the learner; the actor's own
    /// `actors.max_episodes_per_version` applies (the smaller of the two when both are set).
    pub episode_quota: u32,
}

impl WeightsMsg {
    /// An empty message for `task` (all vectors empty, version 0).
    pub fn empty(task: TaskId) -> Self {
        WeightsMsg {
            task,
            version: 0,
            params: Vec::new(),
            obs_mean: Vec::new(),
            obs_std: Vec::new(),
            goal_mean: Vec::new(),
            goal_std: Vec::new(),
            episode_quota: 0,
        }
    }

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
}

impl WireError {
    /// Every value [`WireError::reason`] can return, for counters.
    pub const REASONS: [&'static str; 13] = [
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
        }
    }
}

fn kind_to_wire(kind: EpisodeKind) -> u32 {
    match kind {
        EpisodeKind::Train => KIND_TRAIN,
        EpisodeKind::Eval => KIND_EVAL,
    }
}

fn kind_from_wire(kind: u32) -> Option<EpisodeKind> {
    match kind {
        KIND_TRAIN => Some(EpisodeKind::Train),
        KIND_EVAL => Some(EpisodeKind::Eval),
        _ => None,
    }
}

/// Payload length (f32 count) of a `steps`-step episode of `task`.
pub fn payload_len(task: TaskId, steps: usize) -> usize {
    let s = task.spec();
    (steps + 1) * (s.obs_dim + s.goal_dim) + s.goal_dim + steps * (s.act_dim + 1)
}

/// Payload length (f32 count) of a weights message of `task` with `n_params` network floats.
pub fn weights_payload_len(task: TaskId, n_params: usize) -> usize {
    let s = task.spec();
    n_params + 2 * (s.obs_dim + s.goal_dim)
}

fn to_u32(field: &'static str, v: usize, max: u32) -> Result<u32, WireError> {
    match u32::try_from(v) {
        Ok(x) if x <= max => Ok(x),
        _ => Err(WireError::Shape { field, expected: max as usize, got: v }),
    }
}

/// Encodes `ep` into `buf` (cleared first, allocation reused) and returns its header.
///
/// Fails only if the episode's arrays do not have the lengths its task and step count imply, or
/// if it has 0 or more than [`MAX_STEPS`] steps. Values are not checked here (the receiver does).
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
        kind: kind_to_wire(ep.meta.kind),
        payload_len: to_u32("payload", buf.len(), u32::MAX)?,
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
/// known and equal to `expected_task`, dims equal to the task's spec, kind, `1 ≤ steps ≤
/// MAX_STEPS`, header `payload_len` and the actual payload length equal to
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
    let kind = kind_from_wire(h.kind).ok_or(WireError::BadKind { got: h.kind })?;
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

/// Encodes a weights message into `buf` (cleared first) and returns its header.
///
/// Fails if a statistics slice does not have the task's dimension or `params` has more than
/// [`MAX_PARAMS`] values.
pub fn encode_weights(
    task: TaskId,
    version: u64,
    params: &[f32],
    stats: NormStatsRef<'_>,
    buf: &mut Vec<f32>,
) -> Result<WeightsHeader, WireError> {
    let s = task.spec();
    let checks = [
        ("obs_mean", stats.obs_mean.len(), s.obs_dim),
        ("obs_std", stats.obs_std.len(), s.obs_dim),
        ("goal_mean", stats.goal_mean.len(), s.goal_dim),
        ("goal_std", stats.goal_std.len(), s.goal_dim),
    ];
    for (field, got, expected) in checks {
        if got != expected {
            return Err(WireError::Shape { field, expected, got });
        }
    }
    let n_params = to_u32("params", params.len(), MAX_PARAMS)?;
    buf.clear();
    buf.reserve(weights_payload_len(task, params.len()));
    buf.extend_from_slice(params);
    buf.extend_from_slice(stats.obs_mean);
    buf.extend_from_slice(stats.obs_std);
    buf.extend_from_slice(stats.goal_mean);
    buf.extend_from_slice(stats.goal_std);
    Ok(WeightsHeader {
        magic: WEIGHTS_MAGIC,
        version: WIRE_VERSION,
        task: task.code(),
        obs_dim: s.obs_dim as u32,
        policy_version: version,
        goal_dim: s.goal_dim as u32,
        n_params,
        payload_len: to_u32("payload", buf.len(), u32::MAX)?,
        episode_quota: 0,
    })
}

/// [`encode_weights`] of a whole [`WeightsMsg`], its episode quota included.
pub fn encode_weights_msg(msg: &WeightsMsg, buf: &mut Vec<f32>) -> Result<WeightsHeader, WireError> {
    let mut h = encode_weights(msg.task, msg.version, &msg.params, msg.stats(), buf)?;
    h.episode_quota = msg.episode_quota;
    Ok(h)
}

/// Validates a weights message and decodes it into `out` (allocations reused).
///
/// `expected_params` is the actor network size the receiver was built for (`None`: any size up
/// to [`MAX_PARAMS`]). Checks magic, version, task, dims, `n_params`, both lengths, that every
/// value is finite and every std is > 0. `out` is written only when the message is valid.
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
    let expected = weights_payload_len(expected_task, n);
    check_len("header payload_len", expected, h.payload_len as usize)?;
    check_len("payload", expected, payload.len())?;
    let [params, obs_mean, obs_std, goal_mean, goal_std] =
        split_parts(payload, [n, s.obs_dim, s.obs_dim, s.goal_dim, s.goal_dim]);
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
    out.task = expected_task;
    out.version = h.policy_version;
    out.episode_quota = h.episode_quota;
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
        ep.meta =
            EpisodeMeta { actor_id: 3, incarnation: 0xDEAD_BEEF, seq, policy_version: 17, kind: EpisodeKind::Eval };
        ep
    }

    pub(crate) fn sample_weights(task: TaskId, n_params: usize, version: u64) -> WeightsMsg {
        let s = task.spec();
        WeightsMsg {
            task,
            version,
            params: (0..n_params).map(|i| (i as f32 * 0.01 + version as f32).cos()).collect(),
            obs_mean: vec![0.5; s.obs_dim],
            obs_std: vec![1.5; s.obs_dim],
            goal_mean: vec![-0.25; s.goal_dim],
            goal_std: vec![0.01; s.goal_dim],
            episode_quota: (version % 5) as u32,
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
    fn header_layout_has_no_padding() {
        assert_eq!(std::mem::size_of::<EpisodeHeader>(), 64);
        assert_eq!(std::mem::size_of::<WeightsHeader>(), 40);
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
        assert_eq!(reason_of(&with(&|h| h.version = 2), &p, task), "version");
        assert_eq!(reason_of(&with(&|h| h.task = 99), &p, task), "unknown_task");
        assert_eq!(reason_of(&h, &p, TaskId::FetchSlide), "wrong_task");
        assert_eq!(reason_of(&with(&|h| h.obs_dim = 10), &p, task), "dims");
        assert_eq!(reason_of(&with(&|h| h.goal_dim = 4), &p, task), "dims");
        assert_eq!(reason_of(&with(&|h| h.act_dim = 3), &p, task), "dims");
        assert_eq!(reason_of(&with(&|h| h.kind = 2), &p, task), "kind");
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
        short.goal_std.pop();
        assert_eq!(encode_weights_msg(&short, &mut buf).map_err(|e| e.reason()), Err("shape"));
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
        )
            .prop_map(|(magic, version, task, (o, g, a), steps, (actor_id, inc, seq, pv), kind, len)| {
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
            header_edits in proptest::collection::vec((0usize..13, any::<u64>()), 0..3),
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
                    _ => h.payload_len = v32,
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
        ) {
            let h = WeightsHeader {
                magic, version: WIRE_VERSION, task, obs_dim: dims.0, policy_version: 1,
                goal_dim: dims.1, n_params, payload_len: len, episode_quota: 0,
            };
            let mut out = WeightsMsg::empty(TaskId::FetchReach);
            let _ = decode_weights(&h, &p, TaskId::FetchReach, expected, &mut out);
        }
    }
}
