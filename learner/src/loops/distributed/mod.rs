//! The distributed learner: ingest episodes from actor processes over the transport (iceoryx2 on
//! this host, Zenoh from others), insert them with ranked HER, train at the configured ratio,
//! broadcast actor weights.
//!
//! Rate control (Reverb's samples-per-insert idea): the learner takes new episodes only while it
//! is at most one cycle of updates behind the data it has; otherwise it trains and leaves episodes
//! in the actors' queues, whose backpressure then slows the actors (they wait, they never drop).
//! So the update ratio holds exactly whatever the actor count, and lag shows up as policy lag.
//!
//! Evaluation (see [`erher_common::eval`]): at every epoch's end the learner publishes a new
//! version and opens its evaluation; the weights messages carry the request until its
//! `train.eval_episodes` episodes have arrived, and the row is written then ([`crate::loops::session::Session`]). The
//! learner keeps training meanwhile. At a budget or target stop it takes no more training data,
//! does the updates the data it has allows, and waits (up to [`EVAL_DRAIN`]) for the evaluations
//! still open; at a signal it stops at once.
//!
//! [`Learner`] is the loop over any episode source and weights publisher (the in-process transport
//! in tests), one method per step; [`run`] opens the run's iceoryx2 node (and Zenoh for remote
//! actors) and runs it. The quota rule it publishes is [`erher_common::quota`]'s.
//!
//! - [`learner`]: the loop and its steps;
//! - [`weights`]: what a weights message carries (quota, open evaluations, evaluators);
//! - [`ledgers`]: the actors' episode ledgers against what was received (losses, restarts).

use std::path::Path;
use std::time::Duration;

use anyhow::Context;
use erher_common::config::Config;
use erher_common::transport::ipc::{IpcConfig, IpcNode};
use erher_common::transport::zenoh::{Endpoint, Secret};

use crate::loops::session::SessionOptions;
use crate::run::checkpoint::Checkpoint;
use crate::run::rundir::Summary;

mod learner;
mod ledgers;
#[cfg(test)]
mod tests;
mod weights;

pub(crate) use learner::Learner;

/// Options of a distributed learner beyond the config.
#[derive(Debug, Clone, Default)]
pub struct LearnerOptions<'a> {
    pub run_id: String,
    pub session: SessionOptions,
    /// Continue from this checkpoint.
    pub resume: Option<&'a Checkpoint>,
    /// When this learner process started (Unix ms; 0: when [`run`] starts). Actor processes
    /// started before it that it never heard from are an earlier learner's business.
    pub started_ms: u64,
    /// This learner's incarnation (random per process; 0: drawn by [`run`]).
    pub learner: u64,
    /// Also serve actors on other machines over Zenoh.
    pub remote: Option<Remote>,
}

/// Where remote actors connect, and the secret they must present.
#[derive(Debug, Clone)]
pub struct Remote {
    pub endpoint: Endpoint,
    pub secret: Secret,
}

/// Now, in ms since the Unix epoch.
pub fn unix_ms() -> u64 {
    std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64)
}

/// How long a learner that stops on a budget or the target waits for open evaluations.
pub(crate) const EVAL_DRAIN: Duration = Duration::from_secs(60);
/// An idle learner re-sends its weights this often, releasing actors that wait for a version
/// whose episodes were lost.
const HEARTBEAT: Duration = Duration::from_secs(1);

/// Opens the run's iceoryx2 node and serves it until a budget, the target success, or a signal;
/// returns the run's summary.
pub fn run(cfg: &Config, run_dir: &Path, opts: &LearnerOptions<'_>) -> anyhow::Result<Summary> {
    let n_params = cfg.actor_shape().n_params();
    let mut icfg = IpcConfig::new(opts.run_id.clone(), cfg.task, n_params);
    icfg.send_timeout = Duration::from_millis(cfg.actors.send_timeout_ms);
    let node = IpcNode::new(&icfg, "learner").context("cannot open the run's iceoryx2 node")?;
    let mut source = node.episode_source()?;
    let mut publisher = node.weights_publisher()?;
    let mut opts = opts.clone();
    if opts.learner == 0 {
        use rand::TryRngCore as _;
        opts.learner = rand::rngs::OsRng.try_next_u64().context("cannot draw the learner incarnation")?.max(1);
    }
    let Some(remote) = &opts.remote else {
        return Learner::start(cfg, run_dir, &opts, &mut source, &mut publisher)?.run();
    };
    serve_remote(cfg, run_dir, &opts, remote, icfg.send_timeout, source, publisher)
}

/// Without the `remote` feature a learner cannot listen (the CLI says so before a run starts).
#[cfg(not(feature = "remote"))]
fn serve_remote(
    _cfg: &Config,
    _run_dir: &Path,
    _opts: &LearnerOptions<'_>,
    remote: &Remote,
    _send_timeout: Duration,
    _source: impl erher_common::transport::EpisodeSource,
    _publisher: impl erher_common::transport::WeightsPublisher,
) -> anyhow::Result<Summary> {
    anyhow::bail!("cannot listen on {} for remote actors: {NO_REMOTE}", remote.endpoint)
}

/// What a learner built without the `remote` feature says to `--listen`.
pub const NO_REMOTE: &str = "this erher-learner was built without the remote transport (the \
    `remote` cargo feature; `deploy/launch.sh --listen` builds with it, or `cargo build --release \
    -p erher-learner --features remote`)";

/// The iceoryx2 `source` and `publisher` merged with a Zenoh session listening for remote actors.
#[cfg(feature = "remote")]
fn serve_remote(
    cfg: &Config,
    run_dir: &Path,
    opts: &LearnerOptions<'_>,
    remote: &Remote,
    send_timeout: Duration,
    source: impl erher_common::transport::EpisodeSource,
    publisher: impl erher_common::transport::WeightsPublisher,
) -> anyhow::Result<Summary> {
    use erher_common::transport::merge::{Fanout, MergedSource};
    use erher_common::transport::zenoh::{ZenohConfig, ZenohNode};
    use tracing::info;
    let n_params = cfg.actor_shape().n_params();
    let mut zcfg =
        ZenohConfig::new(opts.run_id.clone(), cfg.task, n_params, remote.endpoint.clone(), remote.secret.clone());
    zcfg.send_timeout = send_timeout;
    // Zenoh reads the accepted credentials from a file (mode 0600), kept out of RUN/remote/, the
    // folder that is copied to actor hosts.
    let znode = ZenohNode::listen(&zcfg, &run_dir.join("zenoh-users"))
        .with_context(|| format!("cannot listen on {} for remote actors", remote.endpoint))?;
    info!(endpoint = %remote.endpoint, "listening for remote actors (Zenoh, authenticated by the run's secret)");
    let mut source = MergedSource::new(source, znode.episode_source()?);
    let mut publisher = Fanout { a: publisher, b: znode.weights_publisher(opts.learner)? };
    let summary = Learner::start(cfg, run_dir, opts, &mut source, &mut publisher)?.run()?;
    let r = source.b.remote_stats();
    info!(taken = r.taken, duplicates = r.duplicates, ahead = r.ahead, queue_full = r.queue_full,
        refused_frames = ?r.refused_frames, refused_connections = r.refused_connections, "remote actors");
    Ok(summary)
}
