//! Counting the connections Zenoh refuses in its handshake, as a `tracing` layer. Not gated by
//! the `remote` feature: the learner installs it in every build (a build without Zenoh simply
//! never sees such an event).

use std::sync::Mutex;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};

use super::lock;

static REFUSED: AtomicU64 = AtomicU64::new(0);
static INSTALLED: AtomicBool = AtomicBool::new(false);
static LAST_REFUSAL: Mutex<String> = Mutex::new(String::new());

/// Counts the connections Zenoh refuses in its user/password handshake. Zenoh reports those only
/// as debug events of its handshake module; this `tracing` layer (install it with
/// [`AuthRefusals::layer`]) picks them out, so the learner can count and log them. The matching
/// is on Zenoh's message text ("UsrPwd extension - …"), pinned by the Zenoh version in
/// `Cargo.lock`; the remote integration test fails if an upgrade changes it.
#[derive(Debug, Clone, Copy, Default)]
pub struct AuthRefusals;

/// Where Zenoh logs a failed handshake of an incoming link (its `accept_link`).
const HANDSHAKE_TARGET: &str = "zenoh_transport::unicast::establishment::accept";

impl AuthRefusals {
    /// The layer, with its own filter (Zenoh's handshake debug events only; nothing else of the
    /// subscriber's filtering changes).
    pub fn layer<S>() -> impl tracing_subscriber::Layer<S>
    where
        S: tracing::Subscriber + for<'a> tracing_subscriber::registry::LookupSpan<'a>,
    {
        use tracing_subscriber::Layer as _;
        INSTALLED.store(true, Ordering::Relaxed);
        AuthRefusals.with_filter(
            tracing_subscriber::filter::Targets::new().with_target(HANDSHAKE_TARGET, tracing::Level::DEBUG),
        )
    }

    /// Connections refused since the process started.
    pub fn count() -> u64 {
        REFUSED.load(Ordering::Relaxed)
    }

    /// Zenoh's words for the last refusal.
    pub fn last() -> String {
        lock(&LAST_REFUSAL).clone()
    }

    /// Whether [`Self::layer`] was installed (otherwise refusals are not counted).
    pub fn installed() -> bool {
        INSTALLED.load(Ordering::Relaxed)
    }

    /// Counts `message` if it is a refusal (the layer's test, public for unit tests).
    pub fn observe(target: &str, message: &str) -> bool {
        // "UsrPwd extension - Recv InitSyn. Expected extension." (no credentials), "… Recv OpenSyn.
        // Invalid user." (another run), "… Invalid password." (another secret).
        let refusal = target == HANDSHAKE_TARGET && message.contains("UsrPwd extension - Recv");
        if refusal {
            REFUSED.fetch_add(1, Ordering::Relaxed);
            *lock(&LAST_REFUSAL) = message.to_string();
        }
        refusal
    }
}

struct MessageVisitor(String);

impl tracing::field::Visit for MessageVisitor {
    fn record_debug(&mut self, field: &tracing::field::Field, value: &dyn std::fmt::Debug) {
        if field.name() == "message" {
            self.0 = format!("{value:?}");
        }
    }
}

impl<S: tracing::Subscriber> tracing_subscriber::Layer<S> for AuthRefusals {
    fn on_event(&self, event: &tracing::Event<'_>, _ctx: tracing_subscriber::layer::Context<'_, S>) {
        let mut v = MessageVisitor(String::new());
        event.record(&mut v);
        AuthRefusals::observe(event.metadata().target(), &v.0);
    }
}
