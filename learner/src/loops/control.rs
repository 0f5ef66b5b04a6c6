//! The control plane: a tokio runtime on its own thread that turns signals and timers into flags.
//!
//! The data plane (iceoryx2 ports, which are `!Send`, and the tensor math) stays on the learner's
//! main thread and only reads these flags, so no blocking call ever runs on a tokio worker.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, AtomicU32, Ordering};
use std::thread::JoinHandle;
use std::time::Duration;

/// Flags the data plane polls.
#[derive(Debug, Default)]
pub struct Flags {
    /// Set on SIGINT/SIGTERM (or by a test's stop request).
    pub(crate) stop: AtomicBool,
    /// Which signal asked to stop (0 = none).
    pub signal: AtomicU32,
    /// Set by the checkpoint timer; the data plane clears it after checkpointing.
    pub(crate) checkpoint_due: AtomicBool,
    /// Set if the control thread ended before it was asked to (it cannot see signals any more,
    /// so it asks the data plane to stop too: a checkpoint rather than a learner deaf to SIGTERM).
    pub(crate) died: AtomicBool,
}

/// Raises `stop` (and `died`, unless shut down on purpose) when the control thread ends.
struct OnExit {
    flags: Arc<Flags>,
    asked: Arc<AtomicBool>,
}

impl Drop for OnExit {
    fn drop(&mut self) {
        if !self.asked.load(Ordering::SeqCst) {
            tracing::error!(panicked = std::thread::panicking(), "the control thread ended; stopping the learner");
            self.flags.died.store(true, Ordering::SeqCst);
            self.flags.stop.store(true, Ordering::SeqCst);
        }
    }
}

/// Handle of the control-plane thread.
#[derive(Debug)]
pub struct Control {
    pub flags: Arc<Flags>,
    shutdown: Option<tokio::sync::oneshot::Sender<()>>,
    asked: Arc<AtomicBool>,
    thread: Option<JoinHandle<()>>,
}

impl Control {
    /// Starts the runtime: signal handlers, and a checkpoint timer every `checkpoint_every` (at
    /// least 10 ms).
    pub fn start(checkpoint_every: Duration) -> std::io::Result<Control> {
        let checkpoint_every = checkpoint_every.max(Duration::from_millis(10));
        let flags = Arc::new(Flags::default());
        let asked = Arc::new(AtomicBool::new(false));
        let (tx, rx) = tokio::sync::oneshot::channel::<()>();
        let rt = tokio::runtime::Builder::new_current_thread().enable_all().build()?;
        // The handlers are installed here, before `start` returns: a SIGTERM that arrives once the
        // caller holds a `Control` is always seen (installed on the thread, one that came while
        // the thread was starting took the default action and killed the learner unsaved).
        let (mut term, mut int) = {
            use tokio::signal::unix::{SignalKind, signal};
            let _in_runtime = rt.enter();
            (signal(SignalKind::terminate())?, signal(SignalKind::interrupt())?)
        };
        let f = flags.clone();
        let guard = OnExit { flags: flags.clone(), asked: asked.clone() };
        let thread = std::thread::Builder::new().name("control".into()).spawn(move || {
            let _guard = guard;
            rt.block_on(async move {
                let mut tick = tokio::time::interval(checkpoint_every);
                tick.tick().await; // the first tick is immediate
                let mut rx = rx;
                loop {
                    tokio::select! {
                        _ = term.recv() => { f.signal.store(15, Ordering::SeqCst); f.stop.store(true, Ordering::SeqCst); }
                        _ = int.recv() => { f.signal.store(2, Ordering::SeqCst); f.stop.store(true, Ordering::SeqCst); }
                        _ = tick.tick() => f.checkpoint_due.store(true, Ordering::SeqCst),
                        _ = &mut rx => break,
                    }
                }
            });
        })?;
        Ok(Control { flags, shutdown: Some(tx), asked, thread: Some(thread) })
    }

    pub fn stop_requested(&self) -> bool {
        self.flags.stop.load(Ordering::SeqCst)
    }

    #[cfg(test)]
    pub(crate) fn request_stop(&self) {
        self.flags.stop.store(true, Ordering::SeqCst);
    }

    /// True once per timer period.
    pub(crate) fn take_checkpoint_due(&self) -> bool {
        self.flags.checkpoint_due.swap(false, Ordering::SeqCst)
    }
}

impl Drop for Control {
    fn drop(&mut self) {
        self.asked.store(true, Ordering::SeqCst);
        if let Some(tx) = self.shutdown.take() {
            let _ = tx.send(());
        }
        if let Some(t) = self.thread.take() {
            let _ = t.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_control_thread_that_ends_unasked_stops_the_data_plane() {
        let flags = Arc::new(Flags::default());
        let asked = Arc::new(AtomicBool::new(false));
        let guard = OnExit { flags: flags.clone(), asked: asked.clone() };
        let t = std::thread::spawn(move || {
            let _guard = guard;
            panic!("the runtime failed");
        });
        assert!(t.join().is_err());
        assert!(flags.stop.load(Ordering::SeqCst) && flags.died.load(Ordering::SeqCst));
        // Shut down on purpose: nothing raised.
        let c = Control::start(Duration::ZERO).expect("a zero period is raised to 10 ms");
        let f = c.flags.clone();
        drop(c);
        assert!(!f.stop.load(Ordering::SeqCst) && !f.died.load(Ordering::SeqCst));
    }

    #[test]
    fn timer_sets_the_checkpoint_flag_and_drop_joins() {
        let c = Control::start(Duration::from_millis(20)).expect("start");
        std::thread::sleep(Duration::from_millis(120));
        assert!(c.take_checkpoint_due());
        assert!(!c.stop_requested());
        c.request_stop();
        assert!(c.stop_requested());
    }
}
