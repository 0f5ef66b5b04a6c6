//! erher-learner: the replay buffer with ranked hindsight relabelling, DDPG on libtorch, the
//! training loops (single process and distributed), checkpoints and the weight broadcast.
//!
//! - [`replay`] and [`ranking`]: storage, HER relabelling (insert or sample time), both ER rules;
//! - [`ddpg`]: networks over flat parameter tensors, hand-written Adam, the update;
//! - [`trainer`]: the learner state and the update-ratio bookkeeping both loops use;
//! - [`serial`]: the single-process loop; [`cli`], [`rundir`], [`metrics`]: run plumbing.

pub mod aggregate;
pub mod bench;
pub mod calibrate;
pub mod checkpoint;
pub mod cli;
pub mod control;
pub mod ddpg;
pub mod distributed;
pub mod losses;
pub mod metrics;
pub mod plot;
pub mod progress;
pub mod ranking;
pub mod replay;
pub mod rundir;
pub mod serial;
pub mod tensorboard;
pub mod trainer;
