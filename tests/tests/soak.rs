//! The short soak from the default test run: `deploy/soak.sh --minutes 1` (learner + 2 actors,
//! actors SIGKILLed at random and restarted by the launcher) must pass its own checks: the curve
//! rises, the learner's memory stays bounded, received = accepted + rejected + duplicates, and
//! each actor process's ledger balances (produced = received + lost + still queued); and the run
//! lasts the minute (the task's `solved` stop is off in a soak).

use std::process::Command;

use erher_tests::workspace_root;

#[test]
fn short_soak_survives_random_actor_kills() {
    let tmp = tempfile::tempdir().expect("tmp");
    let run = tmp.path().join("soak");
    let mut cmd = Command::new("bash");
    cmd.current_dir(workspace_root()).args(["deploy/soak.sh", "--minutes", "1"]);
    // The binaries of the running test's profile (a debug soak under a release test run built
    // every dependency again in the debug profile).
    if erher_tests::debug_build() {
        cmd.arg("--debug");
    }
    let out = cmd.arg("--run-dir").arg(&run).output().expect("run soak.sh");
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(out.status.success(), "soak failed:\n{stdout}\n{}", String::from_utf8_lossy(&out.stderr));
    assert!(stdout.contains("soak: passed"), "{stdout}");
    let killed: u32 = stdout
        .lines()
        .find_map(|l| l.strip_prefix("soak: ")?.split(" actors killed").next()?.parse().ok())
        .expect("kill count line");
    assert!(killed >= 1, "the soak must kill at least one actor: {stdout}");
    let t: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("transport.json")).expect("transport.json"))
            .expect("json");
    assert!(t["restarts"].as_u64().expect("restarts") >= 1, "{t}");
    // The actors' ledgers are accounted: both actors' processes and at least one restart.
    assert!(stdout.contains("soak: actors produced"), "{stdout}");
    let incs = t["ledger"]["incarnations"].as_array().expect("ledger report");
    assert!(incs.len() >= 3, "{t}");
    assert!(incs.iter().any(|c| c["ended"] == true), "no killed process accounted: {t}");
    // It soaked for its minute: the wall-time budget ended it, not the task being solved.
    let s: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(run.join("summary.json")).expect("summary.json")).expect("json");
    assert_eq!(s["stop_reason"], "wall-time-budget", "{s}");
}
