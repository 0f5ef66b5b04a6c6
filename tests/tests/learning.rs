//! The learning test of the learner core: FetchReach in one process (`erher-learner serial`)
//! reaches an evaluation success rate of at least 0.9 (10 deterministic episodes) within 10,000
//! training environment steps, with the paper's threshold 0.3 in fp32, with plain HER in bf16
//! (on AMX where the CPU has it; without bf16 units, with narrower hidden layers), and with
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

/// On a CPU without bf16 units (no AMX-BF16 or AVX512-BF16) libtorch emulates the bf16 matmuls
/// at ~1/20 of the fp32 speed, so there the run uses 64-unit hidden layers: the same bf16 update
/// path (casts, fp32 master weights and Adam state, fp32 targets), ~16× fewer FLOPs. Where the
/// CPU has bf16 units it runs the default 256.
#[test]
fn fetch_reach_learns_with_plain_her_in_bf16() {
    let cpu = erher_common::cpu::this_cpu();
    let narrow = !(cpu.amx_bf16 || cpu.avx512_bf16);
    let mut args = vec!["--seed", "0", "--precision", "bf16"];
    if narrow {
        args.extend(["--set", "ddpg.hidden=64"]);
    }
    let s = serial_run(&args);
    assert_eq!(s["rule"], "none");
    assert_eq!(s["precision"], "bf16");
    assert_learned(&s);
}
