//! The learning test of the learner core: FetchReach in one process (`erher-learner serial`)
//! reaches an evaluation success rate of at least 0.9 (10 deterministic episodes) within 10,000
//! training environment steps, with the paper's threshold 0.3 in fp32, with plain HER in bf16
//! (on AMX where the CPU has it; elsewhere bf16 runs slower, but must learn the same), and with
//! the paper rule at 0.2 in sample mode (refused relabels redraw their rows).

use std::process::Command;

use erher_tests::learner_bin;

fn serial_run(extra: &[&str]) -> serde_json::Value {
    let bin = learner_bin().expect("erher-learner binary");
    let dir = tempfile::tempdir().expect("tempdir");
    let run = dir.path().join("run");
    let out = Command::new(bin)
        .args(["serial", "--task", "fetch-reach", "--env-steps", "10000", "--target-success", "0.9", "--threads", "1"])
        .args(extra)
        .arg("--run-dir")
        .arg(&run)
        .output()
        .expect("run erher-learner");
    assert!(out.status.success(), "erher-learner failed: {}", String::from_utf8_lossy(&out.stderr));
    let summary = std::fs::read_to_string(run.join("summary.json")).expect("summary.json");
    let metrics = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    assert!(metrics.lines().count() >= 2, "metrics has rows");
    serde_json::from_str(&summary).expect("summary json")
}

fn assert_learned(s: &serde_json::Value) {
    let best = s["best_eval_success"].as_f64().expect("an evaluation ran");
    let steps = s["env_steps"].as_u64().expect("env_steps");
    assert!(best >= 0.9, "best eval success {best} < 0.9: {s}");
    assert!(steps <= 10_000, "used {steps} env steps: {s}");
    assert!(s["steps_to_0_9"].as_u64().is_some_and(|n| n <= 10_000), "{s}");
}

#[test]
fn fetch_reach_learns_with_paper_threshold_0_3_in_fp32() {
    let s = serial_run(&["--threshold", "0.3", "--seed", "0", "--precision", "fp32"]);
    assert_eq!(s["rule"], "paper");
    assert_eq!(s["threshold"], 0.3);
    assert_eq!(s["precision"], "fp32");
    assert_learned(&s);
}

#[test]
fn fetch_reach_learns_with_the_paper_rule_in_sample_mode() {
    let s = serial_run(&["--her-mode", "sample", "--threshold", "0.2", "--seed", "0", "--precision", "fp32"]);
    assert_eq!((&s["mode"], &s["rule"], &s["threshold"]), (&"sample".into(), &"paper".into(), &0.2.into()));
    assert_learned(&s);
}

#[test]
fn fetch_reach_learns_with_plain_her_in_bf16() {
    let s = serial_run(&["--seed", "0", "--precision", "bf16"]);
    assert_eq!(s["rule"], "none");
    assert_eq!(s["precision"], "bf16");
    assert_learned(&s);
}
