//! The `erher-actor` CLI surface and the benchmarks: `--help` documents the subcommands, bad
//! arguments exit with code 2, and `bench` (the actor's and the learner's) measures what it
//! claims on a short run.

#![allow(clippy::unwrap_used)]

use std::process::Command;

use erher_actor::bench;
use erher_actor::tasks;
use erher_common::TaskId;

#[test]
fn help_lists_the_subcommands() {
    let o = Command::new(erher_tests::actor_bin().unwrap()).arg("--help").output().unwrap();
    assert!(o.status.success());
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("replay") && s.contains("bench"), "{s}");
    let o = Command::new(erher_tests::actor_bin().unwrap()).args(["replay", "--help"]).output().unwrap();
    let s = String::from_utf8_lossy(&o.stdout);
    assert!(s.contains("--reference") && s.contains("--out"), "{s}");
}

#[test]
fn bench_with_an_unknown_task_exits_2() {
    let o = Command::new(erher_tests::actor_bin().unwrap())
        .args(["bench", "--task", "FetchFoo-v4", "--steps", "1"])
        .output()
        .unwrap();
    assert_eq!(o.status.code(), Some(2));
    let s = String::from_utf8_lossy(&o.stderr);
    assert!(s.contains("FetchFoo-v4"), "{s}");
}

#[test]
fn bench_measures_env_and_raw_steps() {
    let assets = tasks::find_assets_dir().unwrap();
    for task in [TaskId::FetchReach, TaskId::FetchPickAndPlace, TaskId::HandReach] {
        let row = bench::bench_task(task, &assets, 60, 1).unwrap();
        assert_eq!(row.steps, 60);
        assert!(row.env_steps_per_s > 0.0 && row.raw_steps_per_s > 0.0 && row.reset_us > 0.0, "{row:?}");
        // The env does the raw physics plus a little more. 60 steps timed beside other tests on
        // 2 cores are noisy (0.495 seen with the paper grid running), so only a gross error (the
        // env stepping several times the physics, or none) fails here; the figures are
        // `erher-actor bench`'s to report.
        assert!(row.ratio() > 0.2 && row.ratio() < 5.0, "{row:?}");
        assert_eq!(row.forward_in_step, task == TaskId::FetchReach);
        let table = bench::format_table(&[row]);
        assert!(table.contains(task.spec().gym_id), "{table}");
    }
}

/// `erher-learner bench` times the update beside the libtorch eager baseline on every machine
/// (no Python needed): each row has both rates, and the ratio it prints is theirs.
#[test]
fn learner_bench_prints_the_update_beside_the_libtorch_eager_baseline() {
    let o = Command::new(erher_tests::learner_bin().unwrap())
        .args(["bench", "--task", "fetch-reach", "--batch", "64", "--precision", "fp32", "--threads", "1"])
        .args(["--seconds", "0.05", "--no-buffer", "--python", "/nonexistent/python"])
        .output()
        .unwrap();
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(o.status.success(), "{out}{}", String::from_utf8_lossy(&o.stderr));
    let row: Vec<&str> = out
        .lines()
        .find(|l| l.trim_start().starts_with("64 fp32"))
        .expect("a batch-64 row")
        .split_whitespace()
        .collect();
    assert_eq!(row.len(), 10, "{out}");
    let (erher, eager): (f64, f64) = (row[3].parse().unwrap(), row[4].parse().unwrap());
    assert!(erher > 0.0 && eager > 0.0, "{out}");
    let ratio: f64 = row[5].trim_end_matches('x').parse().unwrap();
    assert!((ratio - erher / eager).abs() < 0.01, "{out}");
    assert_eq!(&row[6..8], ["-", "-"], "no PyTorch here: {out}");
    assert!(out.contains("the libtorch eager baseline ran"), "{out}");
}
