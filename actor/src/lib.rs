//! erher-actor: MuJoCo through FFI, the five tasks with gymnasium-robotics 1.4.2 semantics,
//! rollouts with the exploration policy, the conformance replay and the env benchmark.
//!
//! - [`mujoco`]: the safe wrapper over the MuJoCo 2.2.2 C API (the only `unsafe` code);
//! - [`env`]: the [`env::GoalEnv`] trait;
//! - [`tasks`]: the five tasks, model loading, the assets lookup and [`tasks::make_env`];
//! - [`replay`]: `erher-actor replay`, the golden-file conformance replay;
//! - [`bench`]: `erher-actor bench`, env step rate against raw physics;
//! - [`run`]: `erher-actor run`, one actor process of a distributed run (iceoryx2);
//! - [`eval`]: `erher-actor eval`, deterministic evaluation of an exported policy;
//! - [`render`]: `erher-actor render`, episodes drawn headless into an animated GIF.

pub mod bench;
pub mod env;
pub mod eval;
pub mod mujoco;
pub mod render;
pub mod replay;
pub mod rollout;
pub mod run;
pub mod tasks;
