//! erher-common: everything both sides of the system agree on.
//!
//! - [`task`]: the five goal-conditioned tasks, their ids, aliases and dimensions;
//! - [`goal`]: goal distance, sparse reward and success, pure and batched (HER recomputes rewards
//!   with these, without MuJoCo);
//! - [`episode`]: one finished episode as actors produce it and the learner stores it;
//! - [`eval`]: the evaluation protocol (requests on the weights, shares, seeds);
//! - [`wire`]: the versioned episode and weights wire format;
//! - [`transport`]: the actor/learner transport traits with iceoryx2, Zenoh and in-process
//!   implementations;
//! - [`ledger`]: each actor's produced/delivered counts in a file, to count episodes lost in flight;
//! - [`input`]: reading a file the user named, regular files only (a FIFO is refused, not waited on);
//! - [`atomic`]: the one way run files are written (temp file, fsync, rename, fsync folder);
//! - [`config`]: run configuration, TOML with unknown keys rejected;
//! - [`config_set`]: `--set KEY=VALUE` overrides of one config key by its TOML path;
//! - [`cpu`]: the CPU model and its bf16/AMX features, read from /proc/cpuinfo;
//! - [`normalizer`]: baselines-style running mean/std for observations and goals;
//! - [`owner`]: one owner per run folder, run id and actor id (file locks);
//! - [`policy`]: the actor MLP forward pass in plain Rust over a flat f32 parameter vector;
//! - [`quota`]: flow control, the training episodes each actor may make per weights version;
//! - [`report`]: the one-line error report of the binaries;
//! - [`seed`]: seed derivation (SplitMix64) for the actors' and the evaluation's streams;
//! - [`export`]: the policy export (`policy.safetensors` + `policy.json` + `policy.onnx`), loadable
//!   with numpy;
//! - [`onnx`]: the export's actor as one ONNX graph (normalizer, MLP and output scaling inside).

pub mod atomic;
pub mod config;
pub mod config_set;
pub mod cpu;
pub mod episode;
pub mod eval;
pub mod export;
pub mod goal;
pub mod input;
pub mod ledger;
pub mod normalizer;
pub mod onnx;
pub mod owner;
pub mod policy;
pub mod quota;
pub mod report;
pub mod seed;
pub mod task;
pub mod transport;
pub mod wire;

pub use episode::{Episode, EpisodeKind, EpisodeMeta, EvalTag};
pub use task::TaskId;
