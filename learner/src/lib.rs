//! erher-learner: the replay buffer with ranked hindsight relabelling, DDPG on libtorch, the
//! training loops (single process and distributed), checkpoints and the weight broadcast.
//!
//! - [`admission`]: what a received episode must be (length, action range) to be used;
//! - [`replay`] and [`ranking`]: storage, HER relabelling (insert or sample time), both ER rules;
//! - [`ddpg`]: networks over flat parameter tensors, hand-written Adam, the update in fp32 or bf16;
//! - [`precision`]: `ddpg.precision` resolved against this CPU;
//! - [`trainer`]: the learner state and the update-ratio bookkeeping both loops use;
//! - [`session`]: what both loops share (metrics, evaluation rows, stop reasons, checkpoints);
//! - [`evaluation`] and [`curve`]: the per-epoch evaluation and the statistics of its curve;
//! - [`runs`], [`plot`], [`aggregate`], [`race`], [`stats`]: the tools over run folders;
//! - [`serial`] and [`distributed`]: the two loops; [`cli`], [`rundir`], [`metrics`]: run plumbing;
//! - [`delivery`] and [`eval_duty`]: the distributed loop's book of actors (episodes lost in
//!   flight against their ledgers; which actors evaluate).
//!
//! `serial` and `calibrate` step MuJoCo in-process (through `erher-actor`) and exist only with the
//! `env` feature (on by default); without it the crate links no MuJoCo.

pub mod admission;
pub mod aggregate;
pub mod bench;
#[cfg(feature = "env")]
pub mod calibrate;
pub mod checkpoint;
pub mod cli;
pub mod control;
pub mod curve;
pub mod ddpg;
pub mod delivery;
pub mod distributed;
pub mod eval_duty;
pub mod evaluation;
pub mod metrics;
pub mod plot;
pub mod precision;
pub mod progress;
pub mod race;
pub mod ranking;
pub mod replay;
pub mod row;
pub mod rundir;
pub mod runs;
#[cfg(feature = "env")]
pub mod serial;
pub mod session;
pub mod stats;
pub mod tensorboard;
pub mod trainer;
