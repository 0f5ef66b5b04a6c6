//! `erher-actor run`: one actor process of a distributed run.
//!
//! The actor loads the run's validated config and its task's model once, opens the run's iceoryx2
//! transport (node `actor-<id>`), waits for the learner's first weights and then produces whole
//! episodes: between episodes it takes newer weights, runs the evaluation episodes the weights ask
//! of it first (deterministic, with the evaluated weights and the evaluation's own reset seeds;
//! see [`erher_common::eval`]), else one training episode with baselines' exploration, stamps
//! [`EpisodeMeta`] and hands the episode to the sink.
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
//! - **No allocation in the step loop**: one [`Episode`] and one rollout [`Scratch`] are reused.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use erher_common::config::{Config, ConfigError};
use erher_common::eval::eval_seed;
use erher_common::ledger::{LedgerError, LedgerWriter};
use erher_common::normalizer::{NormClip, NormStats};
use erher_common::owner::{self, OwnerLock, OwnerRecord};
use erher_common::policy::{ActorPolicy, MlpShape, PolicyError};
use erher_common::quota::Credit;
use erher_common::seed::splitmix64;
use erher_common::transport::ipc::{self, IpcConfig, IpcNode};
use erher_common::transport::zenoh::{Endpoint, Secret, ZenohConfig, ZenohNode};
use erher_common::transport::{EpisodeSink, TransportError, WeightsSubscriber};
use erher_common::wire::{EvalRequest, PolicySnapshot, WeightsMsg};
use erher_common::{Episode, EpisodeKind, EpisodeMeta, EvalTag, TaskId};
use rand::SeedableRng;

use crate::env::{EnvError, GoalEnv};
use crate::rollout::{self, Explore, Scratch};
use crate::tasks;

/// Episodes that may wait in the outbox before the actor stops producing and only flushes.
pub const OUTBOX_BOUND: usize = 4;
/// Longest single wait (weights poll, flush slice) between two checks of the stop flag.
const WAIT_SLICE: Duration = Duration::from_millis(250);
/// Pause between two flush attempts while the learner is unreachable.
const RETRY_PAUSE: Duration = Duration::from_millis(100);
/// Interval of the "still waiting" log lines.
const LOG_EVERY: Duration = Duration::from_secs(5);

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
                | RunError::Transport(
                    TransportError::InvalidRunId { .. }
                        | TransportError::InvalidConfig { .. }
                        | TransportError::Secret { .. }
                )
        )
    }
}

/// Everything the episode loop needs, derived from the config and the process identity.
#[derive(Debug, Clone, PartialEq)]
pub struct ActorSetup {
    pub task: TaskId,
    pub actor_id: u32,
    pub incarnation: u64,
    /// Seed of the env/exploration RNG: [`actor_seed`]`(cfg.seed, actor_id, incarnation)`.
    pub rng_seed: u64,
    /// Actor network shape; must match the learner's weights.
    pub shape: MlpShape,
    pub clip: NormClip,
    pub max_u: f32,
    pub explore: Explore,
    /// The run seed (evaluation episodes reset with [`erher_common::eval::eval_seed`] of it).
    pub run_seed: u64,
    /// Upper bound of the final flush at shutdown.
    pub send_timeout: Duration,
    pub max_episodes: Option<u64>,
    /// Training episodes per weights version before waiting for newer weights (0 = no limit).
    pub max_episodes_per_version: u32,
    /// Training episodes it may hold beyond one version's share (see [`erher_common::quota`]).
    pub lead_episodes: u32,
    /// The run whose learner (the owner of its run-id lock, see [`erher_common::owner`]) this
    /// actor follows; `None` follows any (tests over the in-process transport).
    pub run_id: Option<String>,
}

impl ActorSetup {
    pub fn from_config(cfg: &Config, actor_id: u32, incarnation: u64, max_episodes: Option<u64>) -> Self {
        let d = &cfg.ddpg;
        ActorSetup {
            task: cfg.task,
            actor_id,
            incarnation,
            rng_seed: actor_seed(cfg.seed, actor_id, incarnation),
            shape: cfg.actor_shape(),
            clip: cfg.norm_clip(),
            max_u: d.max_u as f32,
            explore: Explore { random_eps: cfg.train.random_eps, noise_eps: cfg.train.noise_eps, max_u: d.max_u },
            run_seed: cfg.seed,
            send_timeout: Duration::from_millis(cfg.actors.send_timeout_ms),
            max_episodes,
            max_episodes_per_version: cfg.max_episodes_per_version(),
            lead_episodes: cfg.actors.lead_episodes,
            run_id: None,
        }
    }
}

/// What an actor did, logged as one line at exit.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub struct RunSummary {
    /// Episodes produced and accepted by the sink (`seq` of the next one).
    pub episodes: u64,
    /// Episodes delivered to the learner.
    pub delivered: u64,
    /// Evaluation episodes among `episodes`.
    pub eval_episodes: u64,
    /// Distinct weights versions received.
    pub weights_versions: u64,
    /// The last weights version used.
    pub last_version: Option<u64>,
    /// Episodes still undelivered at exit (lost).
    pub pending_lost: u64,
    /// Whether the actor stopped because of SIGTERM/SIGINT.
    pub signalled: bool,
}

/// The RNG seed of an actor: a SplitMix64 chain over the run seed, the actor id and the
/// incarnation, so actors and restarts of one run never share a stream.
pub fn actor_seed(seed: u64, actor_id: u32, incarnation: u64) -> u64 {
    splitmix64(splitmix64(splitmix64(seed) ^ u64::from(actor_id)) ^ incarnation)
}

/// This process's incarnation: its start in Unix ms (high 44 bits) and 20 random bits from the OS.
pub fn draw_incarnation() -> Result<u64, RunError> {
    use rand::TryRngCore as _;
    let random = rand::rngs::OsRng.try_next_u64().map_err(|e| RunError::Entropy(e.to_string()))?;
    let ms = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).map_or(0, |d| d.as_millis() as u64);
    // The start time first, so the learner can tell which of two processes of an actor id is the
    // newer one (see `erher_common::transport::seq`); 20 random bits keep them unique.
    Ok((ms << 20) | (random & 0xF_FFFF))
}

/// Loads and validates the config file; errors name the file and key.
pub fn load_config(path: &Path) -> Result<Config, RunError> {
    let cfg = Config::from_toml_file(path).map_err(RunError::ConfigLoad)?;
    cfg.validate().map_err(|error| RunError::ConfigInvalid { path: path.to_path_buf(), error })?;
    Ok(cfg)
}

/// How long after the first stop signal a further one forces an immediate exit. Signals closer
/// together are one request: Ctrl-C in a terminal reaches the actor from the terminal and again
/// from `launch.sh` forwarding it, and neither should cut the final flush short.
pub const FORCE_AFTER: Duration = Duration::from_secs(1);

/// A flag set by SIGTERM or SIGINT; a further signal at least [`FORCE_AFTER`] later exits at once
/// (code 128 + signal; the run's shared memory is then reclaimed as a dead node's by the next
/// process that opens the run).
pub fn install_stop_flag() -> Result<Arc<AtomicBool>, RunError> {
    use signal_hook::consts::{SIGINT, SIGTERM};
    let stop = Arc::new(AtomicBool::new(false));
    // Registered before this returns: from here on no stop signal takes the default action.
    let mut signals = signal_hook::iterator::Signals::new([SIGTERM, SIGINT]).map_err(RunError::Signal)?;
    let flag = Arc::clone(&stop);
    std::thread::Builder::new()
        .name("signals".into())
        .spawn(move || {
            let mut first: Option<Instant> = None;
            for sig in signals.forever() {
                flag.store(true, Ordering::SeqCst);
                match first {
                    None => first = Some(Instant::now()),
                    Some(t) if t.elapsed() >= FORCE_AFTER => {
                        tracing::warn!(signal = sig, "a second stop signal: exiting at once, without the final flush");
                        signal_hook::low_level::exit(128 + sig);
                    }
                    Some(_) => {}
                }
            }
        })
        .map_err(RunError::Signal)?;
    Ok(stop)
}

/// `erher-actor run`.
pub fn cli(args: &RunArgs) -> Result<RunSummary, RunError> {
    let stop = install_stop_flag()?;
    let span = tracing::info_span!("actor", id = args.actor_id);
    let _entered = span.enter();
    let cfg = load_config(&args.config)?;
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
        (Some(endpoint), Some(file)) => {
            let secret = Secret::load(file, &args.run_id)?;
            let mut zcfg = ZenohConfig::new(args.run_id.as_str(), cfg.task, icfg.n_params, endpoint.clone(), secret);
            zcfg.send_timeout = icfg.send_timeout;
            tracing::info!(%endpoint, "connecting to a remote learner over Zenoh");
            let node = ZenohNode::connect(&zcfg)?;
            let mut sink = node.episode_sink()?;
            let mut weights = node.weights_subscriber()?;
            let s = actor_loop(&setup, env.as_mut(), &mut sink, &mut weights, &stop, &mut ledger)?;
            tracing::info!(
                resent = sink.resent(),
                learner_appearances = sink.learner_appearances(),
                refused_frames = sink.refused(),
                "remote link"
            );
            s
        }
        _ => {
            let node = IpcNode::new(&icfg, &format!("actor-{}", args.actor_id))?;
            let mut sink = node.episode_sink()?;
            let mut weights = node.weights_subscriber()?;
            actor_loop(&setup, env.as_mut(), &mut sink, &mut weights, &stop, &mut ledger)?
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

/// Rate-limits "still waiting" log lines.
struct Every {
    last: Option<Instant>,
}

impl Every {
    fn due(&mut self) -> bool {
        let due = self.last.is_none_or(|t| t.elapsed() >= LOG_EVERY);
        if due {
            self.last = Some(Instant::now());
        }
        due
    }
}

fn stats_of(p: &mut PolicySnapshot) -> (NormStats, NormStats) {
    (
        NormStats { mean: std::mem::take(&mut p.obs_mean), std: std::mem::take(&mut p.obs_std) },
        NormStats { mean: std::mem::take(&mut p.goal_mean), std: std::mem::take(&mut p.goal_std) },
    )
}

/// Which learner this actor follows: the one that owns the run's run-id lock (see
/// [`erher_common::owner`]). Weights of any other learner are ignored and counted; a new owner
/// (a resumed run) is adopted when its lock names it, not because its weights came last.
#[derive(Debug, Default)]
struct Follow {
    run_id: Option<String>,
    adopted: Option<u64>,
    /// Learners refused lately (the lock is read again for them after [`RECHECK`]).
    refused: std::collections::HashMap<u64, Instant>,
    ignored: u64,
}

/// How long a refused learner stays refused before the owner lock is read again for it.
const RECHECK: Duration = Duration::from_secs(2);

impl Follow {
    fn new(run_id: Option<String>) -> Self {
        Follow { run_id, ..Follow::default() }
    }

    /// Whether to take weights published by learner `learner`.
    fn accepts(&mut self, learner: u64) -> bool {
        let Some(run_id) = &self.run_id else { return true };
        if self.adopted == Some(learner) {
            return true;
        }
        if self.refused.get(&learner).is_some_and(|t| t.elapsed() < RECHECK) {
            self.ignored += 1;
            return false;
        }
        match owner::run_owner(run_id) {
            Some(rec) if rec.learner == Some(learner) => {
                tracing::info!(
                    learner = format!("{learner:016x}"),
                    pid = rec.pid,
                    "following the learner that owns the run"
                );
                self.adopted = Some(learner);
                true
            }
            Some(rec) => {
                if self.refused.len() > 64 {
                    self.refused.clear();
                }
                self.refused.insert(learner, Instant::now());
                self.ignored += 1;
                tracing::warn!(
                    learner = format!("{learner:016x}"),
                    owner = rec.learner.map(|l| format!("{l:016x}")),
                    owner_pid = rec.pid,
                    ignored = self.ignored,
                    "weights from a learner that does not own the run: ignored"
                );
                false
            }
            None => {
                tracing::warn!(learner = format!("{learner:016x}"), "no live learner owns the run; following this one");
                self.adopted = Some(learner);
                true
            }
        }
    }

    /// The newest weights of the followed learner, waiting up to `wait` (`None`: not at all).
    fn latest(
        &mut self,
        weights: &mut dyn WeightsSubscriber,
        wait: Option<Duration>,
    ) -> Result<Option<WeightsMsg>, TransportError> {
        let msg = match wait {
            Some(t) => weights.wait_latest(t)?,
            None => weights.latest()?,
        };
        Ok(msg.filter(|m| self.accepts(m.learner)))
    }
}

/// Waits (polling in slices, no spinning) for the first weights; `None` if stopped first.
fn wait_first_weights(
    weights: &mut dyn WeightsSubscriber,
    follow: &mut Follow,
    stop: &AtomicBool,
) -> Result<Option<WeightsMsg>, TransportError> {
    let started = Instant::now();
    let mut log = Every { last: Some(started) };
    loop {
        if stop.load(Ordering::Relaxed) {
            return Ok(None);
        }
        if let Some(msg) = follow.latest(weights, Some(WAIT_SLICE))? {
            return Ok(Some(msg));
        }
        if log.due() {
            tracing::info!(waited_s = started.elapsed().as_secs(), "waiting for the learner's first weights");
        }
    }
}

/// Flushes until at most `target` episodes are pending; `false` if stopped first.
fn drain(
    sink: &mut dyn EpisodeSink,
    target: usize,
    stop: &AtomicBool,
    summary: &mut RunSummary,
) -> Result<bool, TransportError> {
    let mut log = Every { last: None };
    while sink.pending() > target {
        if stop.load(Ordering::Relaxed) {
            return Ok(false);
        }
        let r = sink.flush(WAIT_SLICE)?;
        summary.delivered += r.delivered as u64;
        if sink.pending() <= target {
            break;
        }
        if log.due() {
            let stall = r.stall.map_or_else(|| "–".to_string(), |s| s.to_string());
            tracing::warn!(pending = sink.pending(), %stall, "not producing: waiting for the learner");
        }
        std::thread::sleep(RETRY_PAUSE);
    }
    Ok(true)
}

/// Updates the ledger; a ledger that cannot be written is dropped with one warning (the counts are
/// bookkeeping, not a reason to stop producing).
fn note_ledger(ledger: &mut Option<LedgerWriter>, produced: u64, delivered: u64) {
    if let Some(w) = ledger
        && let Err(e) = w.record(produced, delivered)
    {
        tracing::warn!(error = %e, "cannot update the episode ledger; lost episodes of this actor will not be counted");
        *ledger = None;
    }
}

/// One evaluation episode to run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
struct EvalJob {
    epoch: u64,
    version: u64,
    index: u32,
}

/// What the actor holds of the learner's newest weights message: the training policy, its
/// version and quota, and the open evaluation requests with what this process already ran.
struct WeightsState {
    policy: ActorPolicy,
    version: u64,
    learner: u64,
    /// Training episodes still allowed before waiting for newer weights.
    credit: Credit,
    evals: Vec<EvalRequest>,
    eval_actors: Vec<u32>,
    /// `(learner, epoch, index)` of the evaluation episodes this process made for open requests.
    ran: Vec<(u64, u64, u32)>,
    /// The policy of the evaluation last run, and which `(learner, version)` it holds.
    eval_policy: ActorPolicy,
    eval_policy_of: Option<(u64, u64)>,
}

impl WeightsState {
    fn new(setup: &ActorSetup, first: &mut WeightsMsg) -> Result<Self, RunError> {
        let (o, g) = stats_of(&mut first.policy);
        let policy = ActorPolicy::new(
            setup.shape.clone(),
            std::mem::take(&mut first.policy.params),
            o,
            g,
            setup.clip,
            setup.max_u,
        )?;
        Ok(WeightsState {
            eval_policy: policy.clone(),
            eval_policy_of: None,
            policy,
            version: first.version,
            learner: first.learner,
            credit: Credit::first(setup.max_episodes_per_version, setup.lead_episodes, first.episode_quota),
            evals: std::mem::take(&mut first.evals),
            eval_actors: std::mem::take(&mut first.eval_actors),
            ran: Vec::new(),
        })
    }

    /// Takes a newer message (every message grants a share, releasing the per-version wait);
    /// returns whether its version differs from the one held.
    fn apply(&mut self, w: &mut WeightsMsg) -> Result<bool, RunError> {
        let (o, g) = stats_of(&mut w.policy);
        self.policy.update(&w.policy.params, o, g)?;
        let changed = w.version != self.version || w.learner != self.learner;
        self.version = w.version;
        self.learner = w.learner;
        self.credit.on_weights(w.episode_quota);
        self.evals = std::mem::take(&mut w.evals);
        self.eval_actors = std::mem::take(&mut w.eval_actors);
        // Forget what was run for requests that are closed.
        let (learner, evals) = (self.learner, &self.evals);
        self.ran.retain(|&(l, e, _)| l == learner && evals.iter().any(|r| r.epoch == e));
        tracing::debug!(version = self.version, quota = self.credit.quota(), evals = self.evals.len(), "new weights");
        Ok(changed)
    }

    /// The next evaluation episode of this actor's share not yet run, oldest request first, with
    /// [`Self::eval_policy`] holding the evaluated weights.
    fn next_eval(&mut self, actor_id: u32) -> Result<Option<EvalJob>, RunError> {
        let learner = self.learner;
        for r in &self.evals {
            let Some(index) = erher_common::eval::share(&self.eval_actors, actor_id, r.episodes, r.done)
                .find(|&i| !self.ran.contains(&(learner, r.epoch, i)))
            else {
                continue;
            };
            self.ran.push((learner, r.epoch, index));
            if self.eval_policy_of != Some((learner, r.version)) {
                let p = &r.policy;
                let o = NormStats { mean: p.obs_mean.clone(), std: p.obs_std.clone() };
                let g = NormStats { mean: p.goal_mean.clone(), std: p.goal_std.clone() };
                self.eval_policy.update(&p.params, o, g)?;
                self.eval_policy_of = Some((learner, r.version));
            }
            return Ok(Some(EvalJob { epoch: r.epoch, version: r.version, index }));
        }
        Ok(None)
    }
}

/// The episode loop over any transport: waits for the first weights, then produces episodes until
/// `stop` is set or `setup.max_episodes` are delivered, then flushes for at most the send timeout.
pub fn actor_loop(
    setup: &ActorSetup,
    env: &mut dyn GoalEnv,
    sink: &mut dyn EpisodeSink,
    weights: &mut dyn WeightsSubscriber,
    stop: &AtomicBool,
    ledger: &mut Option<LedgerWriter>,
) -> Result<RunSummary, RunError> {
    let mut summary = RunSummary::default();
    let mut follow = Follow::new(setup.run_id.clone());
    let Some(mut first) = wait_first_weights(weights, &mut follow, stop)? else {
        summary.signalled = true;
        return Ok(summary);
    };
    let mut state = WeightsState::new(setup, &mut first)?;
    summary.weights_versions = 1;
    tracing::info!(version = state.version, learner = format!("{:016x}", state.learner), "first weights received");

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(setup.rng_seed);
    let mut ep = Episode::with_capacity(setup.task, setup.task.spec().max_episode_steps);
    let mut scratch = Scratch::default();
    let mut seq = 0u64;
    'episodes: loop {
        if stop.load(Ordering::Relaxed) || setup.max_episodes.is_some_and(|m| seq >= m) {
            break;
        }
        if sink.pending() > OUTBOX_BOUND && !drain(sink, OUTBOX_BOUND, stop, &mut summary)? {
            break;
        }
        note_ledger(ledger, seq, summary.delivered);
        if let Some(mut w) = follow.latest(weights, None)? {
            summary.weights_versions += u64::from(state.apply(&mut w)?);
        }
        let kind = match state.next_eval(setup.actor_id)? {
            Some(job) => {
                // Evaluation first: deterministic, the evaluated weights, the evaluation's seed.
                let mut eval_rng =
                    rand_chacha::ChaCha8Rng::seed_from_u64(eval_seed(setup.run_seed, job.epoch, job.index));
                rollout::run_episode(env, &mut state.eval_policy, None, &mut eval_rng, &mut scratch, &mut ep)?;
                ep.meta.policy_version = job.version;
                EpisodeKind::Eval(EvalTag { epoch: job.epoch, index: job.index })
            }
            None => {
                if !state.credit.allows() {
                    let limit = state.credit.limit();
                    // Deliver what is queued (the learner needs it to make new weights), then wait.
                    if !drain(sink, 0, stop, &mut summary)? {
                        break;
                    }
                    let mut log = Every { last: Some(Instant::now()) };
                    loop {
                        if stop.load(Ordering::Relaxed) {
                            break 'episodes;
                        }
                        // Every message is a new publish (a restarted learner may reuse a version number).
                        if let Some(mut w) = follow.latest(weights, Some(WAIT_SLICE))? {
                            summary.weights_versions += u64::from(state.apply(&mut w)?);
                            continue 'episodes;
                        }
                        if log.due() {
                            tracing::info!(
                                version = state.version,
                                limit,
                                "waiting for newer weights (per-version episode limit)"
                            );
                        }
                    }
                }
                rollout::run_episode(env, &mut state.policy, Some(setup.explore), &mut rng, &mut scratch, &mut ep)?;
                ep.meta.policy_version = state.version;
                state.credit.spend();
                EpisodeKind::Train
            }
        };
        ep.meta = EpisodeMeta {
            actor_id: setup.actor_id,
            incarnation: setup.incarnation,
            seq,
            policy_version: ep.meta.policy_version,
            learner: state.learner,
            kind,
        };
        // Counted as produced before it is handed over: a kill from here on loses it visibly.
        note_ledger(ledger, seq + 1, summary.delivered);
        loop {
            match sink.send(&ep) {
                Ok(r) => {
                    summary.delivered += r.delivered as u64;
                    break;
                }
                Err(TransportError::OutboxFull { capacity }) => {
                    tracing::warn!(capacity, "outbox full; waiting for the learner before queueing more");
                    if !drain(sink, 0, stop, &mut summary)? {
                        // Stopped with this episode still unaccepted: it is lost too.
                        summary.pending_lost += 1;
                        break 'episodes;
                    }
                }
                Err(e) => return Err(e.into()),
            }
        }
        seq += 1;
        summary.episodes = seq;
        if kind.is_eval() {
            summary.eval_episodes += 1;
        }
        note_ledger(ledger, seq, summary.delivered);
    }
    if follow.ignored > 0 {
        tracing::warn!(ignored = follow.ignored, "weights messages of learners that do not own the run were ignored");
    }
    // With --max-episodes, deliver everything (until signalled); then a bounded final flush.
    drain(sink, 0, stop, &mut summary)?;
    if sink.pending() > 0 {
        let r = sink.flush(setup.send_timeout)?;
        summary.delivered += r.delivered as u64;
    }
    note_ledger(ledger, seq, summary.delivered);
    summary.pending_lost += sink.pending() as u64;
    summary.last_version = Some(state.version);
    summary.signalled = stop.load(Ordering::Relaxed);
    Ok(summary)
}

#[cfg(test)]
#[allow(clippy::unwrap_used, clippy::expect_used)]
mod tests {
    use super::*;
    use erher_common::transport::inproc::{self, InprocConfig};
    use erher_common::transport::{EpisodeSource, WeightsPublisher};

    #[test]
    fn seeds_differ_per_actor_and_incarnation() {
        let a = actor_seed(1, 0, 7);
        assert_eq!(a, actor_seed(1, 0, 7));
        assert_ne!(a, actor_seed(1, 1, 7));
        assert_ne!(a, actor_seed(1, 0, 8));
        assert_ne!(a, actor_seed(2, 0, 7));
        assert_ne!(draw_incarnation().unwrap(), draw_incarnation().unwrap());
    }

    #[test]
    fn config_errors_name_the_file_and_key() {
        let dir = tempfile::tempdir().unwrap();
        let p = dir.path().join("bad.toml");
        std::fs::write(&p, "[ddpg]\npolyak = 1.5\n").unwrap();
        let e = load_config(&p).unwrap_err();
        assert!(e.is_bad_input());
        let msg = e.to_string();
        assert!(msg.contains("bad.toml") && msg.contains("ddpg.polyak"), "{msg}");
        std::fs::write(&p, "[actors]\nevry = 3\n").unwrap();
        let msg = load_config(&p).unwrap_err().to_string();
        assert!(msg.contains("bad.toml") && msg.contains("evry"), "{msg}");
        let msg = load_config(&dir.path().join("missing.toml")).unwrap_err().to_string();
        assert!(msg.contains("missing.toml"), "{msg}");
    }

    fn snapshot(n: usize, task: TaskId, w: f32) -> PolicySnapshot {
        let spec = task.spec();
        PolicySnapshot {
            params: (0..n).map(|i| w * ((i % 7) as f32 - 3.0)).collect(),
            obs_mean: vec![0.0; spec.obs_dim],
            obs_std: vec![1.0; spec.obs_dim],
            goal_mean: vec![0.0; spec.goal_dim],
            goal_std: vec![1.0; spec.goal_dim],
        }
    }

    /// The whole loop over the in-process transport: weights first, the evaluation episodes of
    /// this actor's share before any training episode (with the evaluated weights and the
    /// evaluation's seeds, exactly as a direct deterministic rollout), then training episodes.
    #[test]
    fn loop_runs_its_evaluation_share_first_then_stamped_training_episodes() {
        let Ok(assets) = tasks::find_assets_dir() else {
            println!("note: MuJoCo assets not installed; skipping");
            return;
        };
        let mut cfg = Config { task: TaskId::FetchReach, seed: 3, ..Config::default() };
        cfg.ddpg.hidden = 8;
        cfg.ddpg.layers = 1;
        cfg.actors.max_episodes_per_version = 3;
        let setup = ActorSetup::from_config(&cfg, 5, 99, Some(5));
        let model = tasks::load_model(cfg.task, &assets).unwrap();
        let mut env = tasks::make_env(cfg.task, model.clone()).unwrap();
        let n = setup.shape.n_params();
        let (mut sink, mut source) = inproc::episode_channel(InprocConfig::new(cfg.task));
        let (mut publisher, mut sub) = inproc::weights_channel(cfg.task, Some(n));
        let eval_policy = snapshot(n, cfg.task, 0.3);
        let msg = WeightsMsg {
            task: cfg.task,
            version: 17,
            learner: 0xAB,
            policy: snapshot(n, cfg.task, 0.01),
            episode_quota: 0,
            // Actor 5 shares with actor 2 (slot 0): it runs indices 1, 3 and 5, of which 3 is done.
            evals: vec![EvalRequest { epoch: 4, version: 16, episodes: 6, done: 1 << 3, policy: eval_policy.clone() }],
            eval_actors: vec![2, 5],
        };
        publisher.publish(&msg).unwrap();
        let stop = AtomicBool::new(false);
        let s = actor_loop(&setup, env.as_mut(), &mut sink, &mut sub, &stop, &mut None).unwrap();
        let want = RunSummary {
            episodes: 5,
            delivered: 5,
            eval_episodes: 2,
            weights_versions: 1,
            last_version: Some(17),
            pending_lost: 0,
            signalled: false,
        };
        assert_eq!(s, want);
        let mut got = Vec::new();
        source
            .recv(10, &mut |r| {
                let ep = r.unwrap();
                ep.check_shape().unwrap();
                got.push(ep.clone());
            })
            .unwrap();
        let kinds: Vec<_> = got.iter().map(|e| e.meta.kind).collect();
        let eval = |index| EpisodeKind::Eval(EvalTag { epoch: 4, index });
        assert_eq!(kinds, [eval(1), eval(5), EpisodeKind::Train, EpisodeKind::Train, EpisodeKind::Train]);
        for (i, e) in got.iter().enumerate() {
            let m = e.meta;
            assert_eq!((m.actor_id, m.incarnation, m.seq, m.learner), (5, 99, i as u64, 0xAB));
            assert_eq!(m.policy_version, if i < 2 { 16 } else { 17 });
        }
        // An evaluation episode is a deterministic rollout of the evaluated weights from the
        // evaluation's seed, whoever runs it.
        let mut direct_env = tasks::make_env(cfg.task, model).unwrap();
        let mut p = eval_policy.clone();
        let (o, g) = stats_of(&mut p);
        let mut pol = ActorPolicy::new(setup.shape.clone(), p.params, o, g, setup.clip, setup.max_u).unwrap();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(eval_seed(cfg.seed, 4, 5));
        let mut direct = Episode::with_capacity(cfg.task, 50);
        rollout::run_episode(direct_env.as_mut(), &mut pol, None, &mut rng, &mut Scratch::default(), &mut direct)
            .unwrap();
        assert_eq!((&direct.obs, &direct.actions, &direct.ag), (&got[1].obs, &got[1].actions, &got[1].ag));
        assert_ne!(got[0].obs, got[1].obs, "each index has its own reset");
    }

    /// Evaluation episodes of a request are made once per process, even while the learner has
    /// not marked them done yet; an actor outside the share runs none.
    #[test]
    fn evaluation_episodes_are_not_repeated_and_only_listed_actors_run_them() {
        let mut cfg = Config { task: TaskId::FetchReach, ..Config::default() };
        cfg.ddpg.hidden = 4;
        cfg.ddpg.layers = 1;
        let setup = ActorSetup::from_config(&cfg, 1, 2, None);
        let n = setup.shape.n_params();
        let mut msg = WeightsMsg {
            task: cfg.task,
            version: 3,
            learner: 9,
            policy: snapshot(n, cfg.task, 0.1),
            episode_quota: 0,
            evals: vec![EvalRequest { epoch: 0, version: 3, episodes: 2, done: 0, policy: snapshot(n, cfg.task, 0.2) }],
            eval_actors: vec![1],
        };
        let mut st = WeightsState::new(&setup, &mut msg.clone()).unwrap();
        let jobs: Vec<_> = std::iter::from_fn(|| st.next_eval(1).unwrap()).map(|j| j.index).collect();
        assert_eq!(jobs, [0, 1]);
        // The same request again (the learner has not seen the results yet): nothing new.
        st.apply(&mut msg.clone()).unwrap();
        assert_eq!(st.next_eval(1).unwrap(), None);
        // The request closed, then a new one: its episodes run.
        msg.evals[0].epoch = 1;
        st.apply(&mut msg.clone()).unwrap();
        assert_eq!(st.next_eval(1).unwrap().map(|j| (j.epoch, j.index)), Some((1, 0)));
        assert_eq!(st.ran.len(), 1, "closed requests are forgotten");
        assert_eq!(st.next_eval(7).unwrap(), None, "actor 7 is not in the share");
    }

    /// Without a learner the actor produces at most `OUTBOX_BOUND + 1` episodes, then only waits
    /// (sleeping) until stopped, and reports the undelivered ones as lost.
    #[test]
    fn without_a_learner_production_pauses_at_the_outbox_bound() {
        let Some(s) = run_without_learner(0, 0, 0) else { return };
        assert_eq!(s.episodes, OUTBOX_BOUND as u64 + 1, "{s:?}");
        assert_eq!((s.delivered, s.pending_lost, s.signalled), (0, s.episodes, true), "{s:?}");
    }

    #[test]
    fn without_new_weights_production_pauses_at_the_per_version_limit() {
        let Some(s) = run_without_learner(2, 0, 0) else { return };
        assert_eq!(s.episodes, 2, "{s:?}");
        assert!(s.signalled);
        // The learner's quota (its share for this actor) lowers the limit.
        let Some(s) = run_without_learner(2, 1, 0) else { return };
        assert_eq!(s.episodes, 1, "{s:?}");
        // The lead adds its episodes once, on top of the share.
        let Some(s) = run_without_learner(2, 1, 1) else { return };
        assert_eq!(s.episodes, 2, "{s:?}");
        let Some(s) = run_without_learner(2, 0, 3) else { return };
        assert_eq!(s.episodes, 5, "{s:?}");
    }

    /// Runs the actor loop for 1.5 s with weights once published and no learner reading.
    fn run_without_learner(per_version: u32, quota: u32, lead: u32) -> Option<RunSummary> {
        let Ok(assets) = tasks::find_assets_dir() else {
            println!("note: MuJoCo assets not installed; skipping");
            return None;
        };
        let mut cfg = Config { task: TaskId::FetchReach, ..Config::default() };
        cfg.ddpg.hidden = 4;
        cfg.ddpg.layers = 1;
        let mut setup = ActorSetup::from_config(&cfg, 1, 2, Some(50));
        setup.send_timeout = Duration::from_millis(20);
        setup.max_episodes_per_version = per_version;
        setup.lead_episodes = lead;
        let mut env = tasks::make_env(cfg.task, tasks::load_model(cfg.task, &assets).unwrap()).unwrap();
        let n = setup.shape.n_params();
        let mut icfg = InprocConfig::new(cfg.task);
        icfg.send_timeout = Duration::from_millis(20);
        let (mut sink, source) = inproc::episode_channel(icfg);
        drop(source);
        let (mut publisher, mut sub) = inproc::weights_channel(cfg.task, Some(n));
        let msg = WeightsMsg {
            version: 1,
            policy: snapshot(n, cfg.task, 0.0),
            episode_quota: quota,
            ..WeightsMsg::empty(cfg.task)
        };
        publisher.publish(&msg).unwrap();
        let stop = Arc::new(AtomicBool::new(false));
        let stopper = {
            let stop = Arc::clone(&stop);
            std::thread::spawn(move || {
                std::thread::sleep(Duration::from_millis(1500));
                stop.store(true, Ordering::Relaxed);
            })
        };
        let t = Instant::now();
        let s = actor_loop(&setup, env.as_mut(), &mut sink, &mut sub, &stop, &mut None).unwrap();
        stopper.join().unwrap();
        assert!(t.elapsed() < Duration::from_secs(5), "{:?}", t.elapsed());
        Some(s)
    }

    #[test]
    fn a_stop_before_the_first_weights_returns_at_once() {
        let Ok(assets) = tasks::find_assets_dir() else {
            println!("note: MuJoCo assets not installed; skipping");
            return;
        };
        let cfg = Config::default();
        let setup = ActorSetup::from_config(&cfg, 0, 1, None);
        let mut env = tasks::make_env(cfg.task, tasks::load_model(cfg.task, &assets).unwrap()).unwrap();
        let (mut sink, _source) = inproc::episode_channel(InprocConfig::new(cfg.task));
        let (_publisher, mut sub) = inproc::weights_channel(cfg.task, None);
        let stop = AtomicBool::new(true);
        let s = actor_loop(&setup, env.as_mut(), &mut sink, &mut sub, &stop, &mut None).unwrap();
        assert!(s.signalled && s.episodes == 0);
    }
}
