//! iceoryx2 (shared memory) implementation of the transport, between processes on one host.
//!
//! ## Services and QoS
//!
//! Every process of a run opens the same three services, with QoS computed in one place
//! ([`IpcConfig`] → `episodes_service` / `ready_service` / `weights_service` below), because the
//! first process to create a service fixes its QoS and a later one asking for more fails:
//!
//! | Service | Pattern | QoS |
//! |---|---|---|
//! | `erher/episodes` | pub-sub `[f32]` + [`EpisodeHeader`] | safe overflow **off**, subscriber queue 64, 2 borrowed, history 0, publishers `max_actors + 2`, subscribers 2 |
//! | `erher/episodes-ready` | event | notifiers `max_actors + 2`, listeners 2; actors notify once per delivered episode |
//! | `erher/weights` | pub-sub `[f32]` + [`WeightsHeader`] | safe overflow **on**, queue 1, 1 borrowed, **history 1**, publishers 2, subscribers `max_actors + 2` |
//!
//! Episode publishers use `RetryUntilDelivered` with a backpressure handler that gives up after
//! the remaining send timeout, and `Static` allocation sized for `max_steps` (no reallocation).
//! Weights publishers use `Static` allocation of the largest weights message (`n_params` plus
//! every evaluation slot, [`wire::max_weights_payload_len`]).
//!
//! ## Run isolation
//!
//! All files of a run carry the iceoryx2 prefix `erher_<run_id>_` (`global.prefix`), so two runs
//! on one host never see each other. `run_id` is 1–32 characters of `[A-Za-z0-9-]`: no `_`, so
//! one run's prefix is never a prefix of another's and [`remove_run_files`] cannot touch a
//! neighbour's files. The rest of the iceoryx2 configuration (e.g. `global.root-path`) comes
//! from the deployment's `iceoryx2.toml` if it has one ([`base_config`]), else from iceoryx2's
//! defaults — without iceoryx2's "No config file was loaded" warning in every process's log.
//!
//! ## Failure handling
//!
//! - no learner yet, or restarting (`send` returns `Ok(0)`): the episode stays in the sink's outbox
//!   and is resent with backoff; a restarted learner is reached again without any call;
//! - learner dead with a full queue: the backpressure handler gives up after the timeout, the
//!   episode stays queued, and the sink cleans up dead nodes so the next send sees `Ok(0)`;
//! - stale resources of killed processes are removed when an [`IpcNode`] is created and by
//!   [`IpcNode::cleanup_dead`] (call it on a periodic tick, e.g. every second in the learner).
//!
//! ## Signals
//!
//! Nodes are created with `SignalHandlingMode::Disabled`: actor and learner run tokio and handle
//! SIGINT/SIGTERM themselves, and iceoryx2's own handler would take those signals from tokio.
//! A clean shutdown is therefore: the process reacts to the signal, drops its endpoints and its
//! [`IpcNode`] (iceoryx2 removes their resources on drop). A process killed without unwinding
//! leaves a dead node behind, which the next node creation or `cleanup_dead` removes.
//!
//! ## Threads
//!
//! `ipc::Service` ports are `!Send` (they use `Rc`): create each endpoint on the thread that
//! uses it. An [`IpcNode`] is cheap; use one per thread.

use std::cell::Cell;
use std::rc::Rc;
use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::node::NodeView;
use iceoryx2::port::listener::{Listener, ListenerWaitError};
use iceoryx2::port::notifier::Notifier;
use iceoryx2::port::publisher::Publisher;
use iceoryx2::port::subscriber::Subscriber;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::port::{BackpressureAction, BackpressureInfo, SendError};
use iceoryx2::prelude::*;
use iceoryx2::service::port_factory::{event as event_factory, publish_subscribe as pubsub_factory};

use super::{
    Attempt, Encoded, EpisodeSink, EpisodeSource, Link, Outbox, RecvFn, SendReport, SourceCore, SourceStats, Stall,
    TransportError, WeightsPublisher, WeightsSubscriber,
};
use crate::episode::Episode;
use crate::task::TaskId;
use crate::wire::{self, EpisodeHeader, WeightsHeader, WeightsMsg};

/// Subscriber queue per (actor, learner) pair.
pub const EPISODE_QUEUE: usize = 64;
/// Samples the learner may hold at once.
const EPISODE_BORROWED: usize = 2;
/// Episode subscribers: the learner, plus one spare (a restarting learner before cleanup).
const EPISODE_SUBSCRIBERS: usize = 2;
/// Weights publishers: the learner, plus one spare.
const WEIGHTS_PUBLISHERS: usize = 2;
/// Extra actor-side ports beyond `max_actors` (tools, tests, a restarting actor before cleanup).
const SPARE_PORTS: usize = 2;

const EPISODES_SERVICE: &str = "erher/episodes";
const READY_SERVICE: &str = "erher/episodes-ready";
const WEIGHTS_SERVICE: &str = "erher/weights";

const EVENT_DATA: usize = 1;
const EVENT_NOTIFIER_CREATED: usize = 10;
const EVENT_NOTIFIER_DROPPED: usize = 11;
const EVENT_NOTIFIER_DEAD: usize = 12;

/// Settings of a run's iceoryx2 transport. Every process of a run must use the same `run_id`,
/// `task`, `max_actors` (it sizes the shared QoS) and `n_params`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct IpcConfig {
    /// Names the run; 1–32 characters of `[A-Za-z0-9-]`.
    pub run_id: String,
    pub task: TaskId,
    /// Upper bound of concurrently running actors (sizes the services).
    pub max_actors: usize,
    /// How long one `EpisodeSink::send` may block (no learner, or a full queue) before it returns
    /// with the episode kept in the outbox.
    pub send_timeout: Duration,
    /// Longest episode (steps) an actor sends; sizes the episode slices.
    pub max_steps: usize,
    /// Actor network size (floats); sizes the weights slices, and subscribers accept only this.
    pub n_params: usize,
    /// Per-actor outbox capacity (episodes).
    pub outbox: usize,
}

impl IpcConfig {
    /// Defaults: 16 actors, 500 ms send timeout, the task's episode length, outbox 256.
    pub fn new(run_id: impl Into<String>, task: TaskId, n_params: usize) -> Self {
        IpcConfig {
            run_id: run_id.into(),
            task,
            max_actors: 16,
            send_timeout: Duration::from_millis(500),
            max_steps: task.spec().max_episode_steps,
            n_params,
            outbox: 256,
        }
    }

    fn validate(&self) -> Result<(), TransportError> {
        validate_run_id(&self.run_id)?;
        let bad = |field, reason: &str| Err(TransportError::InvalidConfig { field, reason: reason.to_string() });
        if self.max_actors == 0 || self.max_actors > 1024 {
            return bad("max_actors", "must be in 1..=1024");
        }
        if self.max_steps == 0 || self.max_steps > wire::MAX_STEPS as usize {
            return bad("max_steps", "must be in 1..=1000");
        }
        if self.n_params > wire::MAX_PARAMS as usize {
            return bad("n_params", "exceeds wire::MAX_PARAMS");
        }
        Ok(())
    }

    fn max_nodes(&self) -> usize {
        2 * self.max_actors + 8
    }
}

/// Checks a run id: 1–32 characters of `[A-Za-z0-9-]`.
pub fn validate_run_id(run_id: &str) -> Result<(), TransportError> {
    let err = |reason| Err(TransportError::InvalidRunId { run_id: run_id.to_string(), reason });
    if run_id.is_empty() || run_id.len() > 32 {
        return err("must be 1 to 32 characters long");
    }
    if !run_id.bytes().all(|b| b.is_ascii_alphanumeric() || b == b'-') {
        return err("may contain only ASCII letters, digits and '-'");
    }
    Ok(())
}

/// The iceoryx2 file prefix of a run: `erher_<run_id>_`.
pub fn run_prefix(run_id: &str) -> Result<String, TransportError> {
    validate_run_id(run_id)?;
    Ok(format!("erher_{run_id}_"))
}

/// Where iceoryx2 looks for its config file, first found wins (see its `Config::global_config`).
fn config_file_candidates() -> Vec<std::path::PathBuf> {
    let mut v = vec![std::path::PathBuf::from("config/iceoryx2.toml")];
    if let Some(home) = std::env::var_os("HOME") {
        v.push(std::path::Path::new(&home).join(".config/iceoryx2/iceoryx2.toml"));
    }
    v.push(std::path::PathBuf::from("/etc/iceoryx2/iceoryx2.toml"));
    v
}

/// The iceoryx2 configuration every run starts from: the deployment's file when there is one
/// (loaded through iceoryx2's own lookup), iceoryx2's defaults otherwise (asking it to look would
/// only log a warning).
pub fn base_config() -> Config {
    if config_file_candidates().iter().any(|p| p.is_file()) {
        Config::global_config().clone()
    } else {
        Config::default()
    }
}

fn iox_config(run_id: &str) -> Result<Config, TransportError> {
    let prefix = run_prefix(run_id)?;
    let mut cfg = base_config();
    cfg.global.prefix = FileName::new(prefix.as_bytes()).map_err(|e| TransportError::ipc("set prefix", e))?;
    Ok(cfg)
}

/// Deletes every file a run left behind: its shared memory in `/dev/shm` (including the persistent
/// `…global_mgmt` file) and its files under the iceoryx2 root path. Only for when no process of
/// the run is alive (launchers, tests). Returns how many files were removed.
pub fn remove_run_files(run_id: &str) -> Result<usize, TransportError> {
    let prefix = run_prefix(run_id)?;
    let root = base_config().global.root_path().as_str().to_string();
    let mut removed = 0;
    for dir in ["/dev/shm", root.as_str()] {
        removed += remove_prefixed(std::path::Path::new(dir), &prefix, 0)?;
    }
    tracing::debug!(run_id, removed, "removed run files");
    Ok(removed)
}

fn remove_prefixed(dir: &std::path::Path, prefix: &str, depth: usize) -> Result<usize, TransportError> {
    let io = |e| TransportError::Io { path: dir.display().to_string(), source: e };
    let entries = match std::fs::read_dir(dir) {
        Ok(e) => e,
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => return Ok(0),
        Err(e) => return Err(io(e)),
    };
    let mut removed = 0;
    for entry in entries {
        let entry = entry.map_err(io)?;
        let path = entry.path();
        let ft = entry.file_type().map_err(io)?;
        if ft.is_dir() {
            if depth < 4 {
                removed += remove_prefixed(&path, prefix, depth + 1)?;
            }
        } else if entry.file_name().to_string_lossy().starts_with(prefix) {
            match std::fs::remove_file(&path) {
                Ok(()) => removed += 1,
                Err(e) if e.kind() == std::io::ErrorKind::NotFound => {}
                Err(e) => {
                    return Err(TransportError::Io { path: path.display().to_string(), source: e });
                }
            }
        }
    }
    Ok(removed)
}

/// Makes the run's files in /dev/shm private to their owner (0600). iceoryx2 creates its data
/// segments 0600 but its per-prefix management file world-readable; this closes that gap.
/// Returns how many files were tightened.
pub fn restrict_run_files(run_id: &str) -> Result<usize, TransportError> {
    use std::os::unix::fs::PermissionsExt;
    let prefix = run_prefix(run_id)?;
    let dir = std::path::Path::new("/dev/shm");
    let Ok(entries) = std::fs::read_dir(dir) else { return Ok(0) };
    let mut n = 0;
    for e in entries.flatten() {
        if !e.file_name().to_string_lossy().starts_with(&prefix) {
            continue;
        }
        let Ok(meta) = e.metadata() else { continue };
        let mode = meta.permissions().mode();
        if mode & 0o077 != 0 {
            std::fs::set_permissions(e.path(), std::fs::Permissions::from_mode(mode & 0o700))
                .map_err(|source| TransportError::Io { path: e.path().display().to_string(), source })?;
            n += 1;
        }
    }
    Ok(n)
}

/// What a dead-node cleanup did.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct CleanupReport {
    pub cleaned: u64,
    pub failed: u64,
}

/// One iceoryx2 node of a run, from which the endpoints are made. Cheap to clone (shared); `!Send`.
#[derive(Debug, Clone)]
pub struct IpcNode {
    node: Rc<RunNode>,
    cfg: IpcConfig,
}

/// Shared memory a run needs at most (bytes): every publisher preallocates its worst case.
pub fn shm_bytes_needed(cfg: &IpcConfig) -> u64 {
    let episode_chunk = (wire::payload_len(cfg.task, cfg.max_steps) * 4 + 128) as u64;
    let episode_chunks = (EPISODE_SUBSCRIBERS * (EPISODE_QUEUE + EPISODE_BORROWED) + 2) as u64;
    let weights_chunk = wire::max_weights_payload_len(cfg.task, cfg.n_params) as u64 * 4 + 512;
    let weights_chunks = ((cfg.max_actors + SPARE_PORTS) as u64) * 2 + 2;
    let publishers = (cfg.max_actors + SPARE_PORTS) as u64;
    publishers * episode_chunks * episode_chunk + WEIGHTS_PUBLISHERS as u64 * weights_chunks * weights_chunk
}

/// Checks that `dir` (normally /dev/shm) has room for the run, with a clear error otherwise.
pub fn check_shm_space(cfg: &IpcConfig, dir: &std::path::Path) -> Result<(), TransportError> {
    let needed = shm_bytes_needed(cfg);
    let Some(free) = free_bytes(dir) else { return Ok(()) };
    if free < needed {
        return Err(TransportError::ShmTooSmall {
            path: dir.display().to_string(),
            free_mb: free as f64 / 1e6,
            needed_mb: needed as f64 / 1e6,
        });
    }
    Ok(())
}

fn free_bytes(dir: &std::path::Path) -> Option<u64> {
    use std::os::unix::ffi::OsStrExt;
    let c = std::ffi::CString::new(dir.as_os_str().as_bytes()).ok()?;
    // SAFETY: `c` is a valid NUL-terminated path and `st` a properly sized out-parameter.
    let mut st: libc::statvfs = unsafe { std::mem::zeroed() };
    let rc = unsafe { libc::statvfs(c.as_ptr(), &mut st) };
    (rc == 0).then(|| st.f_bavail as u64 * st.f_frsize as u64)
}

/// Removes the resources of the run's dead nodes, logging what it did.
fn cleanup_dead(node: &RunNode) -> CleanupReport {
    let s = node.try_cleanup_dead_nodes();
    if s.cleanups > 0 || s.failed_cleanups > 0 {
        tracing::info!(cleaned = s.cleanups, failed = s.failed_cleanups, "cleaned up dead iceoryx2 nodes");
    }
    CleanupReport { cleaned: s.cleanups, failed: s.failed_cleanups }
}

impl IpcNode {
    /// Creates the node `name` (e.g. `actor-3`, `learner`) in run `cfg.run_id`, after removing
    /// the stale resources of dead nodes of the run.
    pub fn new(cfg: &IpcConfig, name: &str) -> Result<IpcNode, TransportError> {
        cfg.validate()?;
        check_shm_space(cfg, std::path::Path::new("/dev/shm"))?;
        let iox = iox_config(&cfg.run_id)?;
        let stale = remove_stale_nodes(&iox);
        let node_name = NodeName::new(name)
            .map_err(|e| TransportError::InvalidConfig { field: "node name", reason: format!("`{name}`: {e:?}") })?;
        let node = NodeBuilder::new()
            .name(&node_name)
            .config(&iox)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| TransportError::ipc("create node", e))?;
        let cleaned = node.try_cleanup_dead_nodes();
        restrict_run_files(&cfg.run_id)?;
        tracing::debug!(run_id = %cfg.run_id, name, stale, cleaned = cleaned.cleanups, "iceoryx2 node created");
        let last_out = LastOut { iox, run_id: cfg.run_id.clone() };
        Ok(IpcNode { node: Rc::new(RunNode { node, _last_out: last_out }), cfg: cfg.clone() })
    }

    pub fn config(&self) -> &IpcConfig {
        &self.cfg
    }

    /// Removes the resources of dead nodes of this run (call periodically, e.g. each second).
    pub fn cleanup_dead(&self) -> CleanupReport {
        cleanup_dead(&self.node)
    }

    fn episodes_service(
        &self,
    ) -> Result<pubsub_factory::PortFactory<ipc::Service, [f32], EpisodeHeader>, TransportError> {
        let c = &self.cfg;
        self.node
            .service_builder(&service_name(EPISODES_SERVICE)?)
            .publish_subscribe::<[f32]>()
            .user_header::<EpisodeHeader>()
            .enable_safe_overflow(false)
            .subscriber_max_buffer_size(EPISODE_QUEUE)
            .subscriber_max_borrowed_samples(EPISODE_BORROWED)
            .history_size(0)
            .max_publishers(c.max_actors + SPARE_PORTS)
            .max_subscribers(EPISODE_SUBSCRIBERS)
            .max_nodes(c.max_nodes())
            .open_or_create()
            .map_err(|e| TransportError::ipc("open episodes service (QoS must match in every process of the run)", e))
    }

    fn ready_service(&self) -> Result<event_factory::PortFactory<ipc::Service>, TransportError> {
        let c = &self.cfg;
        self.node
            .service_builder(&service_name(READY_SERVICE)?)
            .event()
            .max_notifiers(c.max_actors + SPARE_PORTS)
            .max_listeners(EPISODE_SUBSCRIBERS)
            .max_nodes(c.max_nodes())
            .notifier_created_event(EventId::new(EVENT_NOTIFIER_CREATED))
            .notifier_dropped_event(EventId::new(EVENT_NOTIFIER_DROPPED))
            .notifier_dead_event(EventId::new(EVENT_NOTIFIER_DEAD))
            .open_or_create()
            .map_err(|e| TransportError::ipc("open episodes-ready event service (QoS must match)", e))
    }

    fn weights_service(
        &self,
    ) -> Result<pubsub_factory::PortFactory<ipc::Service, [f32], WeightsHeader>, TransportError> {
        let c = &self.cfg;
        self.node
            .service_builder(&service_name(WEIGHTS_SERVICE)?)
            .publish_subscribe::<[f32]>()
            .user_header::<WeightsHeader>()
            .enable_safe_overflow(true)
            .subscriber_max_buffer_size(1)
            .subscriber_max_borrowed_samples(1)
            .history_size(1)
            .max_publishers(WEIGHTS_PUBLISHERS)
            .max_subscribers(c.max_actors + SPARE_PORTS)
            .max_nodes(c.max_nodes())
            .open_or_create()
            .map_err(|e| TransportError::ipc("open weights service (QoS must match in every process of the run)", e))
    }

    /// The actor's episode sink.
    pub fn episode_sink(&self) -> Result<IpcEpisodeSink, TransportError> {
        let service = self.episodes_service()?;
        let ready = self.ready_service()?;
        let limit = Arc::new(AtomicU64::new(duration_nanos(self.cfg.send_timeout)));
        let handler_limit = limit.clone();
        let max_payload = wire::payload_len(self.cfg.task, self.cfg.max_steps);
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_payload)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(2)
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &BackpressureInfo| {
                if duration_nanos(info.elapsed_time) >= handler_limit.load(Ordering::Relaxed) {
                    BackpressureAction::DiscardDataAndFail
                } else {
                    BackpressureAction::Retry
                }
            })
            .create()
            .map_err(|e| TransportError::ipc("create episode publisher", e))?;
        let notifier = ready
            .notifier_builder()
            .default_event_id(EventId::new(EVENT_DATA))
            .create()
            .map_err(|e| TransportError::ipc("create episode notifier", e))?;
        Ok(IpcEpisodeSink {
            link: PublisherLink {
                node: self.node.clone(),
                publisher,
                notifier,
                limit,
                notify_failures: Cell::new(0),
                last_cleanup: None,
            },
            outbox: Outbox::new(self.cfg.outbox),
            max_payload,
            cfg: self.cfg.clone(),
            _service: service,
            _ready: ready,
        })
    }

    /// The learner's episode source.
    pub fn episode_source(&self) -> Result<IpcEpisodeSource, TransportError> {
        let service = self.episodes_service()?;
        let ready = self.ready_service()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(EPISODE_QUEUE)
            .create()
            .map_err(|e| TransportError::ipc("create episode subscriber", e))?;
        let listener =
            ready.listener_builder().create().map_err(|e| TransportError::ipc("create episode listener", e))?;
        Ok(IpcEpisodeSource {
            subscriber,
            listener,
            core: SourceCore::new(self.cfg.task),
            _service: service,
            _ready: ready,
            node: self.node.clone(),
        })
    }

    /// The learner's weights publisher.
    pub fn weights_publisher(&self) -> Result<IpcWeightsPublisher, TransportError> {
        let service = self.weights_service()?;
        let max_payload = wire::max_weights_payload_len(self.cfg.task, self.cfg.n_params);
        let publisher = service
            .publisher_builder()
            .initial_max_slice_len(max_payload)
            .allocation_strategy(AllocationStrategy::Static)
            .max_loaned_samples(1)
            .create()
            .map_err(|e| TransportError::ipc("create weights publisher", e))?;
        Ok(IpcWeightsPublisher {
            publisher,
            buf: Vec::with_capacity(max_payload),
            max_payload,
            cfg: self.cfg.clone(),
            _service: service,
            _node: self.node.clone(),
        })
    }

    /// The actor's weights subscriber.
    pub fn weights_subscriber(&self) -> Result<IpcWeightsSubscriber, TransportError> {
        let service = self.weights_service()?;
        let subscriber = service
            .subscriber_builder()
            .buffer_size(1)
            .create()
            .map_err(|e| TransportError::ipc("create weights subscriber", e))?;
        Ok(IpcWeightsSubscriber {
            subscriber,
            header: WeightsHeader::default(),
            buf: Vec::new(),
            rejected: 0,
            cfg: self.cfg.clone(),
            _service: service,
            _node: self.node.clone(),
        })
    }

    /// A raw episode publisher on the run's service (same QoS, no validation, no outbox): for
    /// tools and tests that must put arbitrary bytes on the wire.
    pub fn raw_episode_publisher(&self) -> Result<RawEpisodePublisher, TransportError> {
        let mut sink = self.episode_sink()?;
        sink.outbox = Outbox::new(1);
        Ok(RawEpisodePublisher { sink })
    }
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(|e| TransportError::ipc("service name", e))
}

fn duration_nanos(d: Duration) -> u64 {
    u64::try_from(d.as_nanos()).unwrap_or(u64::MAX)
}

/// This process's node of a run. Fields drop in order: the node first, then [`LastOut`].
struct RunNode {
    node: Node<ipc::Service>,
    _last_out: LastOut,
}

impl std::ops::Deref for RunNode {
    type Target = Node<ipc::Service>;
    fn deref(&self) -> &Node<ipc::Service> {
        &self.node
    }
}

impl std::fmt::Debug for RunNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("RunNode").field("run_id", &self._last_out.run_id).finish_non_exhaustive()
    }
}

/// When the last live node of a run goes away (a standalone learner or actor exiting cleanly),
/// takes the run's leftover files with it: iceoryx2 keeps a per-prefix management file in
/// /dev/shm that no node owns.
struct LastOut {
    iox: Config,
    run_id: String,
}

impl Drop for LastOut {
    fn drop(&mut self) {
        let mut alive = 0;
        let listed = Node::<ipc::Service>::list(&self.iox, |state| {
            if let NodeState::Alive(_) = state {
                alive += 1;
            }
            CallbackProgression::Continue
        });
        if listed.is_ok() && alive == 0 {
            match remove_run_files(&self.run_id) {
                Ok(n) => tracing::debug!(run_id = %self.run_id, removed = n, "last node of the run: its files removed"),
                Err(e) => tracing::debug!(run_id = %self.run_id, error = %e, "could not remove the run's files"),
            }
        }
    }
}

/// Removes the stale resources of every dead node of the run; returns how many were removed.
fn remove_stale_nodes(iox: &Config) -> usize {
    let mut removed = 0;
    let listed = Node::<ipc::Service>::list(iox, |state| {
        if let NodeState::Dead(view) = state {
            let name = view.details().as_ref().map(|d| d.name().to_string());
            match view.try_remove_stale_resources() {
                Ok(()) => {
                    removed += 1;
                    tracing::info!(?name, "removed stale resources of a dead node");
                }
                Err(e) => {
                    tracing::warn!(?name, error = ?e, "could not remove a dead node's resources")
                }
            }
        }
        CallbackProgression::Continue
    });
    if let Err(e) = listed {
        tracing::warn!(error = ?e, "could not list iceoryx2 nodes");
    }
    removed
}

struct PublisherLink {
    node: Rc<RunNode>,
    publisher: Publisher<ipc::Service, [f32], EpisodeHeader>,
    notifier: Notifier<ipc::Service>,
    /// Give-up time of the backpressure handler, in ns of blocking on a full queue.
    limit: Arc<AtomicU64>,
    notify_failures: Cell<u64>,
    last_cleanup: Option<Instant>,
}

impl PublisherLink {
    fn notify(&self) {
        if let Err(e) = self.notifier.notify() {
            let n = self.notify_failures.get() + 1;
            self.notify_failures.set(n);
            if n.is_power_of_two() {
                tracing::warn!(error = ?e, failures = n, "could not notify the learner");
            }
        }
    }
}

impl Link for PublisherLink {
    fn attempt(&mut self, msg: &Encoded, limit: Duration) -> Result<Attempt, TransportError> {
        self.limit.store(duration_nanos(limit), Ordering::Relaxed);
        let mut sample =
            self.publisher.loan_slice_uninit(msg.payload.len()).map_err(|e| TransportError::ipc("loan episode", e))?;
        *sample.user_header_mut() = msg.header;
        let sample = sample.write_from_slice(&msg.payload);
        match sample.send() {
            Ok(0) => {
                // Nobody reached: no learner, or it has not completed the connection yet. Wake
                // it so it updates its connections; the outbox resends after a backoff.
                self.notify();
                Ok(Attempt::NotReached)
            }
            Ok(_) => {
                self.notify();
                Ok(Attempt::Delivered)
            }
            Err(SendError::UnableToDeliver) => Ok(Attempt::TimedOut),
            Err(e) => Err(TransportError::ipc("send episode", e)),
        }
    }

    fn on_stall(&mut self, stall: Stall) {
        // The learner may be dead (with a full queue it blocks each send for the timeout): remove
        // dead nodes so the next send sees "nobody reached" at once. At every timeout, and at
        // most once a second while nobody is reached.
        let due = self.last_cleanup.is_none_or(|t| t.elapsed() >= Duration::from_secs(1));
        if stall == Stall::Timeout || due {
            self.last_cleanup = Some(Instant::now());
            let s = self.node.try_cleanup_dead_nodes();
            if s.cleanups > 0 {
                tracing::info!(cleaned = s.cleanups, ?stall, "cleaned up dead nodes after a stalled send");
            }
        }
    }
}

/// Actor end of the episode flow over iceoryx2. `!Send`.
pub struct IpcEpisodeSink {
    link: PublisherLink,
    outbox: Outbox,
    max_payload: usize,
    cfg: IpcConfig,
    _service: pubsub_factory::PortFactory<ipc::Service, [f32], EpisodeHeader>,
    _ready: event_factory::PortFactory<ipc::Service>,
}

impl std::fmt::Debug for IpcEpisodeSink {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcEpisodeSink").field("run_id", &self.cfg.run_id).field("pending", &self.outbox.len()).finish()
    }
}

impl EpisodeSink for IpcEpisodeSink {
    fn send(&mut self, ep: &Episode) -> Result<SendReport, TransportError> {
        if ep.task != self.cfg.task {
            return Err(TransportError::WrongTask { expected: self.cfg.task, got: ep.task });
        }
        self.outbox.send(ep, self.max_payload, &mut self.link, self.cfg.send_timeout)
    }

    fn flush(&mut self, timeout: Duration) -> Result<SendReport, TransportError> {
        self.outbox.flush(&mut self.link, timeout)
    }

    fn pending(&self) -> usize {
        self.outbox.len()
    }
}

/// Puts arbitrary headers and payloads on a run's episode service (tools and tests).
pub struct RawEpisodePublisher {
    sink: IpcEpisodeSink,
}

impl RawEpisodePublisher {
    /// Sends one message as is (the payload must fit the slice size), waiting up to the send
    /// timeout for a learner. Returns whether it was delivered.
    pub fn send_raw(&mut self, header: EpisodeHeader, payload: &[f32]) -> Result<bool, TransportError> {
        let msg = Encoded { header, payload: payload.to_vec() };
        let r =
            self.sink.outbox.push_raw(msg, self.sink.max_payload, &mut self.sink.link, self.sink.cfg.send_timeout)?;
        if r.pending > 0 {
            self.sink.outbox = Outbox::new(1);
        }
        Ok(r.pending == 0)
    }
}

/// Learner end of the episode flow over iceoryx2. `!Send`.
pub struct IpcEpisodeSource {
    subscriber: Subscriber<ipc::Service, [f32], EpisodeHeader>,
    listener: Listener<ipc::Service>,
    core: SourceCore,
    _service: pubsub_factory::PortFactory<ipc::Service, [f32], EpisodeHeader>,
    _ready: event_factory::PortFactory<ipc::Service>,
    node: Rc<RunNode>,
}

impl std::fmt::Debug for IpcEpisodeSource {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcEpisodeSource").field("stats", self.core.stats()).finish()
    }
}

impl EpisodeSource for IpcEpisodeSource {
    fn recv(&mut self, max: usize, out: &mut RecvFn<'_>) -> Result<usize, TransportError> {
        let mut n = 0;
        while n < max {
            match self.subscriber.receive() {
                Ok(Some(sample)) => {
                    self.core.handle(sample.user_header(), sample.payload(), out);
                    n += 1;
                }
                Ok(None) => break,
                Err(e) => return Err(TransportError::ipc("receive episode", e)),
            }
        }
        Ok(n)
    }

    fn wait(&mut self, timeout: Duration) -> Result<bool, TransportError> {
        let has = self.subscriber.has_samples().map_err(|e| TransportError::ipc("has_samples", e))?;
        // A signal (SIGTERM to stop the learner) interrupts the wait: that is a wake-up, not a
        // failure, so the caller gets to see its stop flag and checkpoint.
        let woken = if has {
            match self.listener.try_wait(|_| {}) {
                Ok(_) | Err(ListenerWaitError::InterruptSignal) => true,
                Err(e) => return Err(TransportError::ipc("listener try_wait", e)),
            }
        } else if let Some(t) = listener_timeout(timeout) {
            match self.listener.timed_wait(|_| {}, t) {
                Ok(n) => n > 0,
                Err(ListenerWaitError::InterruptSignal) => false,
                Err(e) => return Err(TransportError::ipc("listener timed_wait", e)),
            }
        } else {
            let mut events = 0usize;
            match self.listener.try_wait(|_| events += 1) {
                Ok(_) => events > 0,
                Err(ListenerWaitError::InterruptSignal) => false,
                Err(e) => return Err(TransportError::ipc("listener try_wait", e)),
            }
        };
        // Complete connections of actors that appeared (their first sends may have reached
        // nobody); harmless when nothing changed.
        if let Err(e) = self.subscriber.update_connections() {
            tracing::debug!(error = ?e, "episode subscriber update_connections");
        }
        Ok(woken)
    }

    fn stats(&self) -> &SourceStats {
        self.core.stats()
    }

    fn housekeeping(&mut self) {
        cleanup_dead(&self.node);
    }
}

/// The listener timeout of a wait of `timeout`: `None` (poll without blocking) for zero, else the
/// wait rounded *up* to a whole microsecond (and clamped to a day). iceoryx2 turns the duration
/// into the socket's `SO_RCVTIMEO` by truncating it to microseconds, and a `timeval` of `{0, 0}`
/// means *no timeout* on Linux: a remaining wait under 1 µs (the merged source's last slice before
/// its deadline) blocked the learner forever, deaf to its budget and to SIGTERM.
pub(crate) fn listener_timeout(timeout: Duration) -> Option<Duration> {
    if timeout.is_zero() {
        return None;
    }
    let micros = timeout.min(super::MAX_WAIT).as_nanos().div_ceil(1000);
    Some(Duration::from_micros(u64::try_from(micros).unwrap_or(u64::MAX)))
}

/// Learner end of the weights flow over iceoryx2. `!Send`.
pub struct IpcWeightsPublisher {
    publisher: Publisher<ipc::Service, [f32], WeightsHeader>,
    buf: Vec<f32>,
    max_payload: usize,
    cfg: IpcConfig,
    _service: pubsub_factory::PortFactory<ipc::Service, [f32], WeightsHeader>,
    _node: Rc<RunNode>,
}

impl std::fmt::Debug for IpcWeightsPublisher {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcWeightsPublisher").field("run_id", &self.cfg.run_id).finish()
    }
}

impl IpcWeightsPublisher {
    /// Publishes an arbitrary (unvalidated) header and payload, for tests of the receiver.
    pub fn publish_raw(&mut self, header: WeightsHeader, payload: &[f32]) -> Result<usize, TransportError> {
        if payload.len() > self.max_payload {
            return Err(TransportError::TooLarge {
                what: "weights payload",
                len: payload.len(),
                max: self.max_payload,
            });
        }
        let mut sample =
            self.publisher.loan_slice_uninit(payload.len()).map_err(|e| TransportError::ipc("loan weights", e))?;
        *sample.user_header_mut() = header;
        sample.write_from_slice(payload).send().map_err(|e| TransportError::ipc("send weights", e))
    }
}

impl WeightsPublisher for IpcWeightsPublisher {
    fn publish(&mut self, msg: &WeightsMsg) -> Result<(), TransportError> {
        if msg.task != self.cfg.task {
            return Err(TransportError::WrongTask { expected: self.cfg.task, got: msg.task });
        }
        let header = wire::encode_weights_msg(msg, &mut self.buf)?;
        let payload = std::mem::take(&mut self.buf);
        let r = self.publish_raw(header, &payload);
        self.buf = payload;
        let reached = r?;
        tracing::trace!(version = msg.version, reached, "weights published");
        Ok(())
    }

    fn tick(&mut self) -> Result<(), TransportError> {
        // Connecting new subscribers is what delivers the history (the current weights) to them.
        self.publisher.update_connections().map_err(|e| TransportError::ipc("weights update_connections", e))
    }
}

/// Actor end of the weights flow over iceoryx2. `!Send`.
pub struct IpcWeightsSubscriber {
    subscriber: Subscriber<ipc::Service, [f32], WeightsHeader>,
    header: WeightsHeader,
    buf: Vec<f32>,
    rejected: u64,
    cfg: IpcConfig,
    _service: pubsub_factory::PortFactory<ipc::Service, [f32], WeightsHeader>,
    _node: Rc<RunNode>,
}

impl std::fmt::Debug for IpcWeightsSubscriber {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("IpcWeightsSubscriber")
            .field("run_id", &self.cfg.run_id)
            .field("rejected", &self.rejected)
            .finish()
    }
}

impl WeightsSubscriber for IpcWeightsSubscriber {
    fn latest(&mut self) -> Result<Option<WeightsMsg>, TransportError> {
        // Copy out the newest sample (at most one may be borrowed at a time), then decode it.
        let mut got = false;
        while let Some(sample) = self.subscriber.receive().map_err(|e| TransportError::ipc("receive weights", e))? {
            self.header = *sample.user_header();
            self.buf.clear();
            self.buf.extend_from_slice(sample.payload());
            got = true;
        }
        if !got {
            return Ok(None);
        }
        let mut msg = WeightsMsg::empty(self.cfg.task);
        match wire::decode_weights(&self.header, &self.buf, self.cfg.task, Some(self.cfg.n_params), &mut msg) {
            Ok(()) => Ok(Some(msg)),
            Err(error) => {
                self.rejected += 1;
                tracing::warn!(%error, reason = error.reason(), "weights rejected");
                Ok(None)
            }
        }
    }

    fn wait_latest(&mut self, timeout: Duration) -> Result<Option<WeightsMsg>, TransportError> {
        let deadline = super::deadline_after(timeout);
        let mut pause = Duration::from_millis(1);
        loop {
            if let Some(m) = self.latest()? {
                return Ok(Some(m));
            }
            let now = Instant::now();
            if now >= deadline {
                return Ok(None);
            }
            std::thread::sleep(pause.min(deadline - now));
            pause = (pause * 2).min(Duration::from_millis(20));
        }
    }

    fn rejected(&self) -> u64 {
        self.rejected
    }
}

#[cfg(test)]
mod shm_tests {
    use super::*;

    #[test]
    fn shm_need_is_sized_from_the_qos_and_a_full_dir_is_refused() {
        let small = IpcConfig::new("x", TaskId::FetchReach, 1000);
        let mut big = small.clone();
        big.max_actors = 64;
        assert!(shm_bytes_needed(&big) > shm_bytes_needed(&small));
        // About 5.5 MB per actor's episode segment for Fetch, as measured in the notes.
        let per_actor = shm_bytes_needed(&big)
            - shm_bytes_needed(&{
                let mut c = big.clone();
                c.max_actors = 63;
                c
            });
        assert!(per_actor > 500_000 && per_actor < 4_000_000, "{per_actor}");
        check_shm_space(&small, std::path::Path::new("/dev/shm")).expect("room for a small run");
        let mut huge = small.clone();
        huge.n_params = 1 << 30;
        huge.max_actors = 1024;
        let e = check_shm_space(&huge, std::path::Path::new("/dev/shm")).expect_err("too big").to_string();
        assert!(e.contains("/dev/shm") && e.contains("too small"), "{e}");
    }
}

#[cfg(test)]
#[path = "ipc_tests.rs"]
mod tests;
