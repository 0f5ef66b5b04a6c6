//! Offline commands over run folders, and the benchmark.
//!
//! - [`runs`]: run folders as the tools read them, grouped into cells;
//! - [`plot`], [`aggregate`], [`race`]: curves, per-cell summaries (statistics over seeds from
//!   [`crate::run::stats`]), time to a target;
//! - [`calibrate`]: the distribution of d(g', g) behind a ranking threshold (needs `env`);
//! - [`bench`]: the learner's hot paths, each beside a baseline measured in the same run
//!   ([`bench_eager`]: the update in libtorch eager ops, the baseline every machine has).

pub mod aggregate;
pub mod bench;
pub(crate) mod bench_eager;
#[cfg(feature = "env")]
pub mod calibrate;
pub mod plot;
pub mod race;
pub(crate) mod runs;
