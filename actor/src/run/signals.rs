//! The actor's stop flag: SIGTERM and SIGINT set it; a second signal well after the first exits
//! at once.

use std::sync::Arc;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::{Duration, Instant};

use super::RunError;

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
