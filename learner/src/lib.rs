//! erher-learner: the replay buffer with ranked hindsight relabelling, DDPG on libtorch, the
//! training loops (single process and distributed), checkpoints and the weight broadcast.
//!
//! The folders are the layers, each importing only from those above it in this list:
//! - [`batch`]: the minibatch, what [`her`] samples and [`ddpg`] consumes;
//! - [`her`]: the replay buffer, hindsight relabelling (insert or sample time), both ER rules;
//! - [`ddpg`]: networks over flat parameter tensors, hand-written Adam, the update in fp32 or bf16,
//!   and the precision resolved against this CPU;
//! - [`trainer`]: the learner state (buffer, normalizers, DDPG, counters) and the update ratio;
//! - [`run`]: the run folder: resolved config, metrics rows, TensorBoard, the progress line,
//!   checkpoints and the statistics of the curve;
//! - [`cli`]: the command line of `erher-learner` (its flags and their parsers);
//! - [`loops`]: the serial and the distributed loop, the session they share (signals,
//!   evaluations, stop reasons), and the distributed loop's book of actors;
//! - [`tools`]: offline commands over run folders (runs, plot, summarize, race, calibrate) and
//!   the benchmark.
//!
//! `loops::serial` and `tools::calibrate` step MuJoCo in-process (through `erher-actor`) and exist
//! only with the `env` feature (on by default); without it the crate links no MuJoCo.

pub mod batch;
pub mod cli;
pub mod ddpg;
pub mod her;
pub mod loops;
pub mod run;
#[cfg(test)]
mod test_support;
pub mod tools;
pub mod trainer;
