//! Idle learners with `--listen` (no actor ever comes) on a machine kept busy by CPU hogs honour
//! their wall budget and SIGTERM (issue 25). Its own test binary: its hogs would starve the
//! timed tests of any binary it shared.

use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use erher_tests::{runtime_bins, workspace_root};

/// Eight idle learners with `--listen` (no actor ever comes) on a machine kept busy by CPU hogs:
/// each honours its wall budget, and SIGTERM, within seconds (issue 25: about a third hung in
/// `recvfrom` for ever when a wait's last slice fell under a microsecond).
#[test]
fn idle_listening_learners_honour_their_budget_and_sigterm_under_load() {
    let (learner, _) = runtime_bins().expect("binaries");
    let tmp = tempfile::tempdir().expect("tmp");
    let hogs: Vec<std::process::Child> =
        (0..2).map(|_| Command::new("sh").args(["-c", "while :; do :; done"]).spawn().expect("hog")).collect();
    let start = |i: usize, wall: Option<&str>| {
        let run_id = erher_tests::unique_run_id(&format!("idle{i}"));
        let run_dir = tmp.path().join(format!("run{i}"));
        let secret = tmp.path().join(format!("secret{i}"));
        assert!(
            Command::new(&learner)
                .args(["secret", "--run-id", &run_id, "--out"])
                .arg(&secret)
                .status()
                .expect("secret")
                .success()
        );
        let port = std::net::TcpListener::bind("127.0.0.1:0").expect("port").local_addr().expect("addr").port();
        let mut cmd = Command::new(&learner);
        cmd.current_dir(workspace_root())
            .args([
                "train",
                "--config",
                "configs/fetch-reach.toml",
                "--progress",
                "never",
                "--run-id",
                &run_id,
                "--run-dir",
            ])
            .arg(&run_dir)
            .args(["--listen", &format!("tcp/127.0.0.1:{port}"), "--secret"])
            .arg(&secret)
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(std::fs::File::create(tmp.path().join(format!("learner{i}.err"))).expect("log"));
        if let Some(w) = wall {
            cmd.args(["--wall-secs", w]);
        }
        (cmd.spawn().expect("learner"), run_id)
    };
    let mut budgeted: Vec<_> = (0..4).map(|i| start(i, Some("4"))).collect();
    let mut signalled: Vec<_> = (4..8).map(|i| start(i, None)).collect();
    let t0 = Instant::now();
    // SIGTERM once each has opened its metrics (its control plane, signal handlers included, is up
    // by then): a signal that comes while a process is still loading takes the default action, as
    // for any program, and that is not what this test is about.
    for i in 4..8 {
        let metrics = tmp.path().join(format!("run{i}/metrics.csv"));
        while !metrics.is_file() {
            assert!(t0.elapsed() < Duration::from_secs(120), "learner {i} has no {} after 120 s", metrics.display());
            std::thread::sleep(Duration::from_millis(50));
        }
    }
    for (c, _) in &signalled {
        assert!(erher_tests::send_signal(c.id() as i32, 15));
    }
    let signalled_at = Instant::now();
    let wait_all = |set: &mut Vec<(std::process::Child, String)>, since: Instant, limit: Duration, what: &str| {
        for (i, (c, run_id)) in set.iter_mut().enumerate() {
            loop {
                if let Some(status) = c.try_wait().expect("wait") {
                    assert!(status.code().is_some(), "{what} {i} ({run_id}) died by a signal: {status:?}");
                    break;
                }
                if since.elapsed() > limit {
                    let _ = c.kill();
                    panic!("{what} {i} ({run_id}) still ran {:?} after its stop", since.elapsed());
                }
                std::thread::sleep(Duration::from_millis(50));
            }
        }
    };
    // The wall budget of 4 s: all exited within 90 s of their spawn (eight loading side by side with
    // two hogs on two cores, the final checkpoint and report included; the bug hung for ever).
    wait_all(&mut budgeted, t0, Duration::from_secs(90), "budgeted learner");
    wait_all(&mut signalled, signalled_at, Duration::from_secs(30), "signalled learner");
    for mut h in hogs {
        let _ = h.kill();
        let _ = h.wait();
    }
    for (i, (_, run_id)) in budgeted.iter().chain(signalled.iter()).enumerate() {
        let summary = std::fs::read_to_string(tmp.path().join(format!("run{i}/summary.json"))).unwrap_or_default();
        let want = if i < 4 { "wall-time-budget" } else { "signal" };
        assert!(summary.contains(want), "learner {i} ({run_id}): {summary}");
        let _ = Command::new(&learner).args(["clean-run", "--run-id", run_id]).status();
    }
}
