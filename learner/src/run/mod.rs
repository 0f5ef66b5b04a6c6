//! The run folder and what is written into it.
//!
//! - [`rundir`]: the folder's layout, the resolved config, `summary.json`, atomic writes;
//! - [`checkpoint`]: everything a run needs to continue exactly, and the policy export;
//! - [`row`], [`metrics`], [`tensorboard`]: one row per epoch, to CSV, JSON lines and TensorBoard;
//! - [`progress`]: the live progress line;
//! - [`curve`] and [`stats`]: the evaluation curve, the statistics read off it, and small-sample
//!   statistics over seeds.

pub mod checkpoint;
pub(crate) mod curve;
pub(crate) mod metrics;
pub(crate) mod progress;
pub(crate) mod row;
pub mod rundir;
pub(crate) mod stats;
pub(crate) mod tensorboard;
