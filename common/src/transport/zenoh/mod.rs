//! Zenoh implementation of the transport, for actors on other machines.
//!
//! ## Design: the transport traits over Zenoh, not a bridge
//!
//! A remote actor process opens a Zenoh session to the learner's endpoint and uses
//! [`ZenohEpisodeSink`] / [`ZenohWeightsSubscriber`] where a local actor uses iceoryx2; the
//! learner opens one listening session and merges [`ZenohEpisodeSource`] with its iceoryx2 source
//! ([`super::merge`]), and fans its weights out to both publishers. Same wire bytes
//! ([`crate::wire`], wrapped by [`frame`]), same [`super::SourceCore`] validation, sequence
//! tracking and counters. The alternative, a bridge process per host forwarding iceoryx2 to Zenoh
//! (as iceoryx2's own tunnel does), would leave actor and learner untouched but add a process, a
//! copy and a hop per host, and would need its own acknowledgements between the bridges anyway;
//! the README compares both.
//!
//! ## Keys (namespaced by run id)
//!
//! | Key | From → to | Carries |
//! |---|---|---|
//! | `erher/<run>/episodes` | actor → learner | episode frames |
//! | `erher/<run>/acks` | learner → actors | "holds every episode of (actor, incarnation) before seq n" |
//! | `erher/<run>/weights` | learner → actors | weights frames; also a queryable answering the current weights |
//! | `erher/<run>/beacon` | learner → actors | "learner L is listening", every [`BEACON_EVERY`] |
//!
//! ## Delivery: acknowledged, resent, in order, once
//!
//! Zenoh's reliable channel is lossless only while a link lives; messages queued when a link dies
//! are gone. So erher acknowledges: an actor keeps every episode in its outbox until the learner
//! acks it, resends what is unacknowledged after [`RESEND_AFTER`] or as soon as a learner's beacon
//! reappears, and the learner takes an actor's episodes strictly in sequence ([`gate`]): older
//! ones are duplicates (dropped, re-acked), newer ones after a hole wait for the resend. An
//! episode is therefore delivered exactly once or stays in the actor's outbox (and its ledger
//! says so); a link that comes back, or a restarted learner, needs no actor restart.
//!
//! ## Security
//!
//! Nothing listens unless the learner is given `--listen`; actors only connect. Every connection
//! is authenticated by Zenoh's user/password extension (user = run id, password = the run's
//! [`secret`]); a peer with another secret, another run id or no credentials is refused during the
//! handshake, and the learner counts and logs it ([`AuthRefusals`]). Every frame also
//! carries an HMAC-SHA-256 tag with the same secret ([`frame`]), so actors authenticate the learner's
//! weights and acks, and a frame of another run never verifies. Scouting (multicast and gossip)
//! is off: peers meet only at the endpoint given. The link itself is not encrypted (plain TCP); use
//! a VPN or a private network for confidentiality.
//!
//! ## The `remote` cargo feature
//!
//! Zenoh and the crates only it needs are ~40 % of the project's build, which the default run
//! (actors on this host) does not use. So the sessions ([`ZenohNode`], [`connect`], [`listen`])
//! are built only with the `remote` feature (`erher-learner/remote`, `erher-actor/remote`;
//! `deploy/launch.sh --listen`, `deploy/actors.sh` and the tests turn it on). What the rest of the
//! code names without a session is always built: [`Endpoint`], [`ZenohConfig`], the run's
//! [`secret`], the [`frame`] format, the [`gate`] and [`AuthRefusals`].

#[cfg(feature = "remote")]
pub mod connect;
pub mod frame;
pub mod gate;
#[cfg(feature = "remote")]
pub mod listen;
mod refusals;
pub mod secret;

#[cfg(feature = "remote")]
use std::path::Path;
use std::time::Duration;

#[cfg(feature = "remote")]
use zenoh::Wait as _;

#[cfg(feature = "remote")]
use super::TransportError;
use crate::task::TaskId;

#[cfg(feature = "remote")]
pub use connect::{ZenohEpisodeSink, ZenohWeightsSubscriber};
#[cfg(feature = "remote")]
pub use listen::{RemoteStats, ZenohEpisodeSource, ZenohWeightsPublisher};
pub use refusals::AuthRefusals;
pub use secret::Secret;

/// How long an unacknowledged episode waits before the actor sends it again.
pub const RESEND_AFTER: Duration = Duration::from_secs(1);
/// How often the learner says it listens.
pub const BEACON_EVERY: Duration = Duration::from_millis(200);
/// An actor that heard no beacon for this long reports "no learner".
pub const BEACON_TIMEOUT: Duration = Duration::from_secs(2);
/// Zenoh link lease: a link silent this long is closed (and re-established by the actor side).
#[cfg(feature = "remote")]
const LEASE_MS: u64 = 4_000;

/// A Zenoh TCP endpoint, `tcp/HOST:PORT`.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Endpoint(String);

impl Endpoint {
    /// Parses `tcp/HOST:PORT` (HOST an IPv4 address, a name, or `[IPv6]`; PORT 1–65535).
    pub fn parse(s: &str) -> Result<Endpoint, String> {
        let expected = "expected tcp/HOST:PORT, e.g. tcp/0.0.0.0:7447 or tcp/10.0.0.2:7447";
        let Some(rest) = s.strip_prefix("tcp/") else {
            return Err(format!("`{s}`: {expected} (only tcp is built in)"));
        };
        let Some((host, port)) = rest.rsplit_once(':') else {
            return Err(format!("`{s}`: no port; {expected}"));
        };
        let port_ok = port.parse::<u16>().is_ok_and(|p| p > 0);
        let host_ok = !host.is_empty()
            && host.chars().all(|c| c.is_ascii_alphanumeric() || matches!(c, '.' | '-' | ':' | '[' | ']'));
        if !port_ok {
            return Err(format!("`{s}`: port `{port}` is not in 1..=65535; {expected}"));
        }
        if !host_ok {
            return Err(format!("`{s}`: host `{host}` is not an address or name; {expected}"));
        }
        Ok(Endpoint(s.to_string()))
    }

    pub fn as_str(&self) -> &str {
        &self.0
    }

    /// Whether this machine can listen here now: binds and at once releases a TCP socket on the
    /// address. The learner asks before it makes a run folder, so a busy port or a foreign
    /// address is a clear error with nothing left behind (Zenoh binds it for real later).
    pub fn check_can_listen(&self) -> std::io::Result<()> {
        let addr = self.0.strip_prefix("tcp/").unwrap_or(&self.0);
        std::net::TcpListener::bind(addr).map(drop)
    }
}

impl std::fmt::Display for Endpoint {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(&self.0)
    }
}

/// Settings of a run's Zenoh transport; both sides must agree on `run_id`, `task`, `n_params` and
/// the secret.
#[derive(Debug, Clone)]
pub struct ZenohConfig {
    pub run_id: String,
    pub task: TaskId,
    pub n_params: usize,
    /// The learner's endpoint (it listens there; actors connect there).
    pub endpoint: Endpoint,
    pub secret: Secret,
    /// How long an actor's `send` may wait when its outbox is full.
    pub send_timeout: Duration,
    /// Per-actor outbox capacity (episodes).
    pub outbox: usize,
}

impl ZenohConfig {
    pub fn new(run_id: impl Into<String>, task: TaskId, n_params: usize, endpoint: Endpoint, secret: Secret) -> Self {
        ZenohConfig {
            run_id: run_id.into(),
            task,
            n_params,
            endpoint,
            secret,
            send_timeout: Duration::from_millis(500),
            outbox: 256,
        }
    }

    #[cfg(feature = "remote")]
    fn validate(&self) -> Result<(), TransportError> {
        super::ipc::validate_run_id(&self.run_id)?;
        if self.secret.run_id() != self.run_id {
            return Err(TransportError::InvalidConfig {
                field: "secret",
                reason: format!("the secret is for run `{}`, not `{}`", self.secret.run_id(), self.run_id),
            });
        }
        if self.n_params > crate::wire::MAX_PARAMS as usize {
            return Err(TransportError::InvalidConfig { field: "n_params", reason: "exceeds wire::MAX_PARAMS".into() });
        }
        Ok(())
    }

    #[cfg(feature = "remote")]
    pub(crate) fn key(&self, channel: &str) -> String {
        format!("erher/{}/{channel}", self.run_id)
    }
}

/// One process's Zenoh session of a run: listening (the learner) or connecting (an actor).
#[cfg(feature = "remote")]
pub struct ZenohNode {
    session: zenoh::Session,
    cfg: ZenohConfig,
    frames: frame::FrameKey,
}

#[cfg(feature = "remote")]
impl std::fmt::Debug for ZenohNode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("ZenohNode").field("run_id", &self.cfg.run_id).field("endpoint", &self.cfg.endpoint).finish()
    }
}

/// Locks `m`; a panic of another holder does not make the state unusable (counters and queues).
fn lock<T>(m: &std::sync::Mutex<T>) -> std::sync::MutexGuard<'_, T> {
    m.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

#[cfg(feature = "remote")]
fn zerr(op: &'static str, e: impl std::fmt::Display) -> TransportError {
    TransportError::Zenoh { op, reason: e.to_string() }
}

/// How long an incoming connection may take to authenticate (ms); a real handshake takes a few
/// round trips.
pub const ACCEPT_TIMEOUT_MS: u64 = 2000;
/// Incoming connections that may be authenticating at once.
pub const ACCEPT_PENDING: usize = 1024;
/// Room on top of a payload for the frame's envelope, tag and headers.
const MESSAGE_SLACK: usize = 64 * 1024;

/// The largest message the learner reassembles: an episode frame of the longest episode.
pub fn max_episode_message(cfg: &ZenohConfig) -> usize {
    4 * crate::wire::payload_len(cfg.task, crate::wire::MAX_STEPS as usize) + MESSAGE_SLACK
}

#[cfg(feature = "remote")]
impl ZenohNode {
    /// The learner's session: listens on the endpoint and accepts only peers that present the
    /// run's credentials. Zenoh reads them from a file: `users_file` is written (mode 0600) and
    /// must be in a private directory (the run folder).
    pub fn listen(cfg: &ZenohConfig, users_file: &Path) -> Result<ZenohNode, TransportError> {
        cfg.validate()?;
        cfg.secret.write_users_file(users_file)?;
        let users = users_file.to_str().ok_or_else(|| TransportError::InvalidConfig {
            field: "users_file",
            reason: format!("{} is not UTF-8", users_file.display()),
        })?;
        let json = serde_json::json!({
            "mode": "peer",
            "listen": { "endpoints": [cfg.endpoint.as_str()], "exit_on_failure": true },
            "connect": { "endpoints": [] },
            "transport": {
                "auth": { "usrpwd": { "dictionary_file": users } },
                // Connections that never authenticate hold a pending slot only this long, and up
                // to this many may be pending at once: idle floods do not delay a real actor's join.
                "unicast": { "accept_timeout": ACCEPT_TIMEOUT_MS, "accept_pending": ACCEPT_PENDING },
                // No message larger than the largest episode frame is reassembled in memory.
                "link": { "tx": { "lease": LEASE_MS }, "rx": { "max_message_size": max_episode_message(cfg) } },
            },
        });
        Self::open(cfg, json)
    }

    /// An actor's session: connects to the learner's endpoint (retrying in the background, also
    /// after a lost link) and listens nowhere.
    pub fn connect(cfg: &ZenohConfig) -> Result<ZenohNode, TransportError> {
        cfg.validate()?;
        let json = serde_json::json!({
            "mode": "peer",
            "listen": { "endpoints": [] },
            "connect": {
                "endpoints": [cfg.endpoint.as_str()],
                "timeout_ms": -1,
                "exit_on_failure": false,
                "retry": { "period_init_ms": 200, "period_max_ms": 1000, "period_increase_factor": 2 },
            },
            "transport": {
                "auth": { "usrpwd": { "user": cfg.run_id, "password": cfg.secret.password() } },
                "link": { "tx": { "lease": LEASE_MS } },
            },
        });
        Self::open(cfg, json)
    }

    fn open(cfg: &ZenohConfig, mut json: serde_json::Value) -> Result<ZenohNode, TransportError> {
        json["scouting"] = serde_json::json!({ "multicast": { "enabled": false }, "gossip": { "enabled": false } });
        let config = zenoh::Config::from_json5(&json.to_string()).map_err(|e| zerr("config", e))?;
        let session = zenoh::open(config).wait().map_err(|e| zerr("open session", e))?;
        Ok(ZenohNode { session, cfg: cfg.clone(), frames: frame::FrameKey::new(cfg.secret.key(), &cfg.run_id) })
    }

    pub fn config(&self) -> &ZenohConfig {
        &self.cfg
    }

    /// The learner's episode source.
    pub fn episode_source(&self) -> Result<ZenohEpisodeSource, TransportError> {
        listen::ZenohEpisodeSource::new(&self.session, &self.cfg, &self.frames)
    }

    /// The learner's weights publisher (also beacons and answers weights queries).
    pub fn weights_publisher(&self, learner: u64) -> Result<ZenohWeightsPublisher, TransportError> {
        listen::ZenohWeightsPublisher::new(&self.session, &self.cfg, &self.frames, learner)
    }

    /// An actor's episode sink.
    pub fn episode_sink(&self) -> Result<ZenohEpisodeSink, TransportError> {
        connect::ZenohEpisodeSink::new(&self.session, &self.cfg, &self.frames)
    }

    /// An actor's weights subscriber.
    pub fn weights_subscriber(&self) -> Result<ZenohWeightsSubscriber, TransportError> {
        connect::ZenohWeightsSubscriber::new(&self.session, &self.cfg, &self.frames)
    }
}

#[cfg(test)]
#[allow(clippy::unwrap_used)]
mod tests {
    use super::*;

    #[test]
    fn endpoints_are_tcp_host_port_and_errors_say_what_is_expected() {
        for ok in ["tcp/0.0.0.0:7447", "tcp/10.0.0.2:1", "tcp/learner-box.lan:65535", "tcp/[::1]:7447"] {
            assert_eq!(Endpoint::parse(ok).map(|e| e.to_string()), Ok(ok.to_string()));
        }
        for (bad, says) in [
            ("udp/1.2.3.4:7447", "only tcp"),
            ("tcp/1.2.3.4", "no port"),
            ("tcp/1.2.3.4:0", "port `0`"),
            ("tcp/1.2.3.4:70000", "port `70000`"),
            ("tcp/:7447", "host ``"),
            ("tcp/a b:7447", "host `a b`"),
        ] {
            let e = Endpoint::parse(bad).unwrap_err();
            assert!(e.contains(says) && e.contains("tcp/HOST:PORT"), "{bad}: {e}");
        }
    }

    #[test]
    fn a_busy_port_cannot_be_listened_on_and_a_free_one_can() {
        let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
        let port = held.local_addr().unwrap().port();
        let ep = Endpoint::parse(&format!("tcp/127.0.0.1:{port}")).unwrap();
        assert_eq!(ep.check_can_listen().unwrap_err().kind(), std::io::ErrorKind::AddrInUse);
        drop(held);
        ep.check_can_listen().unwrap();
        // And the probe leaves the port free for the real listener.
        std::net::TcpListener::bind(format!("127.0.0.1:{port}")).unwrap();
    }
}

#[cfg(all(test, feature = "remote"))]
#[path = "loopback_tests.rs"]
mod loopback_tests;
