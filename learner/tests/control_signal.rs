//! A SIGTERM that arrives the moment `Control::start` has returned is seen as a stop request, not
//! fatal. Its own test binary: the signal goes to the whole process, and every `Control` alive in
//! it would see the stop.

use std::time::{Duration, Instant};

use erher_learner::loops::control::Control;

#[test]
fn a_sigterm_right_after_start_is_a_stop_request_not_the_default_death() {
    let c = Control::start(Duration::from_secs(600)).expect("start");
    let sent =
        std::process::Command::new("kill").args(["-TERM", &std::process::id().to_string()]).status().expect("kill(1)");
    assert!(sent.success());
    let t0 = Instant::now();
    while !c.stop_requested() {
        assert!(t0.elapsed() < Duration::from_secs(10), "SIGTERM not seen in 10 s");
        std::thread::sleep(Duration::from_millis(5));
    }
    assert_eq!(c.flags.signal.load(std::sync::atomic::Ordering::SeqCst), 15);
}
