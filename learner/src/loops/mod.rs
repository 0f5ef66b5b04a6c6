//! The training loops and what they share.
//!
//! - [`serial`]: one process, the loop of baselines (needs the `env` feature: MuJoCo in-process);
//! - [`distributed`]: the learner of actor processes over iceoryx2 (and Zenoh);
//! - [`session`] and [`control`]: what both loops share (metrics rows, evaluations, stop reasons,
//!   checkpoints; signals and timers);
//! - [`evaluation`]: the per-epoch evaluation book;
//! - [`admission`], [`delivery`] and [`eval_duty`]: the distributed loop's checks and book of
//!   actors (what an episode must be; episodes lost in flight; which actors evaluate).

pub(crate) mod admission;
pub mod control;
pub(crate) mod delivery;
pub mod distributed;
pub(crate) mod eval_duty;
pub(crate) mod evaluation;
#[cfg(feature = "env")]
pub mod serial;
pub mod session;
