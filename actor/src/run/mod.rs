//! `erher-actor run`: one actor process of a distributed run.
//!
//! The actor loads the run's validated config and its task's model once, opens the run's iceoryx2
//! transport (node `actor-<id>`), waits for the learner's first weights and then produces whole
//! episodes: between episodes it takes newer weights, runs the evaluation episodes the weights ask
//! of it first (deterministic, with the evaluated weights and the evaluation's own reset seeds;
//! see [`erher_common::eval`]), else one training episode with baselines' exploration, stamps
//! [`EpisodeMeta`](erher_common::EpisodeMeta) and hands the episode to the sink.
//!
//! - **Backpressure.** An episode the learner did not take stays in the sink's outbox. The actor
//!   keeps producing only while at most [`OUTBOX_BOUND`] episodes are pending; beyond that it
//!   flushes in slices, sleeping in between, until the learner is back. Nothing spins.
//! - **Identity and seeds.** The incarnation is a random u64 drawn once per process from OS
//!   entropy; `seq` counts accepted episodes from 0. The env and exploration RNG is ChaCha8
//!   seeded with [`actor_seed`]`(seed, actor_id, incarnation)` (logged).
//! - **Shutdown.** SIGTERM/SIGINT set a flag (a second signal, a second or more after the first,
//!   exits at once) that is checked
//!   between episodes and inside every wait; the actor then flushes for at most the send timeout,
//!   logs a one-line summary and returns normally (exit code 0). `--max-episodes N` stops after N
//!   episodes, once all of them are delivered (or a signal arrives).
//! - **No allocation in the step loop**: one episode and one rollout scratch are reused.
//!
//! - `episodes`: the episode loop as named steps ([`Actor`]);
//! - `weights`: what the actor holds of the newest weights (policies, credit, evaluation share);
//! - `follow`: which learner's weights it takes (the run's owner);
//! - `setup`: what the loop needs, derived from the config and the process identity;
//! - `signals`: the stop flag.

use std::path::PathBuf;

use erher_common::config::ConfigError;
use erher_common::ledger::{LedgerError, LedgerWriter};
use erher_common::owner::{self, OwnerLock, OwnerRecord};
use erher_common::policy::PolicyError;
use erher_common::transport::TransportError;
use erher_common::transport::ipc::{self, IpcConfig, IpcNode};
use erher_common::transport::zenoh::Endpoint;

use crate::env::EnvError;
use crate::tasks;

mod episodes;
mod follow;
#[cfg(feature = "remote")]
mod remote;
mod setup;
mod signals;
#[cfg(test)]
mod tests;
mod weights;

pub use episodes::{Actor, OUTBOX_BOUND, RunSummary, produce};
pub use setup::{ActorSetup, actor_seed, draw_incarnation, load_config};
pub use signals::{FORCE_AFTER, install_stop_flag};

/// Command-line arguments of `erher-actor run`.
#[derive(Debug, Clone, clap::Args)]
pub struct RunArgs {
    /// Run id shared with the learner (1–32 characters of [A-Za-z0-9-]).
    #[arg(long, value_name = "ID")]
    pub run_id: String,
    /// The run's config file (TOML; the learner's `config.toml`).
    #[arg(long, value_name = "FILE")]
    pub config: PathBuf,
    /// This actor's id (distinct per actor of the run).
    #[arg(long, value_name = "N")]
    pub actor_id: u32,
    /// Stop after this many episodes (once they are delivered) [default: run until signalled].
    #[arg(long, value_name = "N")]
    pub max_episodes: Option<u64>,
    /// MuJoCo assets directory [default: $ERHER_ASSETS, else <workspace>/.deps/assets].
    #[arg(long, value_name = "DIR")]
    pub assets: Option<PathBuf>,
    /// Keep this actor's episode ledger (produced/delivered counts) in DIR, so the learner can
    /// count episodes lost if this process dies (`deploy/launch.sh` passes `<run dir>/ledger`).
    #[arg(long, value_name = "DIR")]
    pub ledger: Option<PathBuf>,
    /// Reach a learner on another machine over Zenoh at this endpoint (its `--listen`), instead
    /// of iceoryx2 on this host.
    #[arg(long, value_name = "tcp/HOST:PORT", value_parser = parse_endpoint, requires = "secret")]
    pub connect: Option<Endpoint>,
    /// The run's secret file (from the learner host's `<run>/remote/secret`).
    #[arg(long, value_name = "FILE", requires = "connect")]
    pub secret: Option<PathBuf>,
}

fn parse_endpoint(s: &str) -> Result<Endpoint, String> {
    Endpoint::parse(s)
}

/// Why an actor cannot run.
#[derive(Debug, thiserror::Error)]
pub enum RunError {
    /// The config file cannot be read or parsed (the message names the file).
    #[error("{0}")]
    ConfigLoad(ConfigError),
    /// The config parsed but a value is invalid.
    #[error("{}: {error}", path.display())]
    ConfigInvalid { path: PathBuf, error: ConfigError },
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Transport(#[from] TransportError),
    #[error("the learner's weights do not fit this actor: {0}")]
    Policy(#[from] PolicyError),
    #[error("cannot install the SIGTERM/SIGINT handlers: {0}")]
    Signal(std::io::Error),
    #[error("cannot draw the incarnation from OS entropy: {0}")]
    Entropy(String),
    #[error("--ledger: {0}")]
    Ledger(#[from] LedgerError),
    #[error(transparent)]
    Owner(#[from] erher_common::owner::OwnerError),
    /// `--connect` to a build without the `remote` feature.
    #[error(
        "--connect {0}: this erher-actor was built without the remote transport (the `remote` cargo feature; \
         `deploy/actors.sh` builds with it, or `cargo build --release -p erher-actor --features remote`)"
    )]
    NoRemote(Endpoint),
}

impl RunError {
    /// Whether the error comes from the command line or the config (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        matches!(
            self,
            RunError::ConfigLoad(_)
                | RunError::ConfigInvalid { .. }
                | RunError::Env(EnvError::AssetsMissing(_))
                | RunError::Owner(erher_common::owner::OwnerError::Busy { .. })
                | RunError::NoRemote(_)
                | RunError::Transport(
                    TransportError::InvalidRunId { .. }
                        | TransportError::InvalidConfig { .. }
                        | TransportError::Secret { .. }
                )
        )
    }
}

/// `erher-actor run`.
pub fn cli(args: &RunArgs) -> Result<RunSummary, RunError> {
    let stop = install_stop_flag()?;
    let span = tracing::info_span!("actor", id = args.actor_id);
    let _entered = span.enter();
    let cfg = load_config(&args.config)?;
    if let Some(endpoint) = &args.connect
        && !cfg!(feature = "remote")
    {
        return Err(RunError::NoRemote(endpoint.clone()));
    }
    ipc::validate_run_id(&args.run_id)?;
    // One process per actor id of a run: a second one is refused while the first lives.
    let _lock = OwnerLock::acquire(
        &owner::run_id_lock(&args.run_id, &format!("actor-{}", args.actor_id)),
        OwnerRecord::default(),
        &format!("actor id {} of run {}", args.actor_id, args.run_id),
        "; or give this actor another --actor-id",
    )?;
    let assets = match &args.assets {
        Some(dir) => tasks::assets_dir_from(Some(dir.clone()))?,
        None => tasks::find_assets_dir()?,
    };
    let model = tasks::load_model(cfg.task, &assets)?;
    let mut env = tasks::make_env(cfg.task, model)?;
    let incarnation = draw_incarnation()?;
    let mut setup = ActorSetup::from_config(&cfg, args.actor_id, incarnation, args.max_episodes);
    setup.run_id = Some(args.run_id.clone());
    let mut icfg = IpcConfig::new(args.run_id.as_str(), cfg.task, setup.shape.n_params());
    icfg.send_timeout = setup.send_timeout;
    tracing::info!(
        run_id = %args.run_id,
        task = %cfg.task,
        incarnation,
        rng_seed = setup.rng_seed,
        config_seed = cfg.seed,
        n_params = icfg.n_params,
        "actor starting"
    );
    let mut ledger = match &args.ledger {
        Some(dir) => Some(LedgerWriter::create(dir, args.actor_id, incarnation)?),
        None => None,
    };
    let s = match (&args.connect, &args.secret) {
        #[cfg(feature = "remote")]
        (Some(endpoint), Some(file)) => {
            remote::produce(&setup, env.as_mut(), endpoint, file, &args.run_id, cfg.task, &icfg, &stop, &mut ledger)?
        }
        _ => {
            let node = IpcNode::new(&icfg, &format!("actor-{}", args.actor_id))?;
            let mut sink = node.episode_sink()?;
            let mut weights = node.weights_subscriber()?;
            produce(&setup, env.as_mut(), &mut sink, &mut weights, &stop, &mut ledger)?
        }
    };
    tracing::info!(
        "actor finished: {} episodes ({} eval), {} delivered, {} weights versions (last {}), {} pending lost{}",
        s.episodes,
        s.eval_episodes,
        s.delivered,
        s.weights_versions,
        s.last_version.map_or_else(|| "none".to_string(), |v| v.to_string()),
        s.pending_lost,
        if s.signalled { ", stopped by signal" } else { "" }
    );
    Ok(s)
}
