//! erher-actor: MuJoCo through FFI, the five tasks with gymnasium-robotics 1.4.2 semantics,
//! rollouts with the exploration policy, the conformance replay and the env benchmark.

pub mod env;
pub mod mujoco;
pub mod tasks;
