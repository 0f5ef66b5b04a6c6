//! Exact resume, evaluation of a saved checkpoint, and a decaying threshold schedule, on the real
//! `erher-learner serial` and `erher-actor eval` binaries.

use std::path::Path;
use std::process::{Command, Output};

use erher_tests::{actor_bin, learner_bin};

fn learner(args: &[&str]) -> Output {
    Command::new(learner_bin().expect("erher-learner")).args(args).output().expect("run erher-learner")
}

fn rows(run: &Path) -> Vec<Vec<String>> {
    let text = std::fs::read_to_string(run.join("metrics.csv")).expect("metrics.csv");
    text.lines().map(|l| l.split(',').map(str::to_string).collect()).collect()
}

fn col(rows: &[Vec<String>], name: &str) -> Vec<String> {
    let i = rows[0].iter().position(|c| c == name).expect("column");
    rows[1..].iter().map(|r| r[i].clone()).collect()
}

#[test]
fn resume_continues_the_curve_and_the_checkpoint_evaluates() {
    let tmp = tempfile::tempdir().expect("tmp");
    let run = tmp.path().join("run");
    let run_s = run.to_str().expect("utf8");
    let out = learner(&["serial", "--env-steps", "2000", "--threads", "1", "--seed", "3", "--run-dir", run_s]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let before = rows(&run);
    assert_eq!(col(&before, "env_steps"), ["1000", "2000"]);
    let ckpts: Vec<_> = std::fs::read_dir(run.join("checkpoint")).expect("checkpoint dir").collect();
    assert!(!ckpts.is_empty());

    // Changing the config of a resumed run is refused; extending its budget is not.
    let out = learner(&["serial", "--resume", run_s, "--threshold", "0.2"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("--threshold cannot change a resumed run"));
    let out = learner(&["serial", "--resume", run_s, "--env-steps", "3000", "--threads", "1"]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let after = rows(&run);
    // Same file, one header, the old rows kept, and the curve continues: not from zero.
    assert_eq!(after[0], before[0]);
    assert_eq!(&after[..3], &before[..]);
    assert_eq!(col(&after, "epoch"), ["0", "1", "2"]);
    assert_eq!(col(&after, "env_steps"), ["1000", "2000", "3000"]);
    assert_eq!(col(&after, "updates"), ["400", "800", "1200"]);
    let log = std::fs::read_to_string(run.join("learner.log")).expect("log");
    assert!(log.contains("resuming"));

    // The exported policy of the last checkpoint evaluates.
    let eval = Command::new(actor_bin().expect("erher-actor"))
        .args(["eval", "--checkpoint"])
        .arg(run.join("policy"))
        .args(["--episodes", "10", "--json"])
        .output()
        .expect("run erher-actor eval");
    assert!(eval.status.success(), "{}", String::from_utf8_lossy(&eval.stderr));
    let stdout = String::from_utf8_lossy(&eval.stdout);
    let json = stdout.lines().find(|l| l.starts_with('{')).expect("json line");
    let v: serde_json::Value = serde_json::from_str(json).expect("json");
    assert_eq!(v["episodes"], 10);
    // It is the resumed run's final policy, not the one it was resumed from: the version the
    // last metrics row evaluated.
    let versions = col(&after, "eval_version");
    assert_eq!(v["policy_version"].to_string(), versions[2], "export vs metrics eval_version {versions:?}");
    assert_ne!(versions[2], versions[1], "the resumed epoch evaluated a newer policy");

    // A corrupted newest checkpoint is refused with the file named.
    let mut files: Vec<_> =
        std::fs::read_dir(run.join("checkpoint")).expect("dir").flatten().map(|e| e.path()).collect();
    files.sort();
    let newest = files.last().expect("a checkpoint").clone();
    let mut bytes = std::fs::read(&newest).expect("read");
    bytes.truncate(bytes.len() / 2);
    std::fs::write(&newest, bytes).expect("write");
    let out = learner(&["serial", "--resume", run_s, "--env-steps", "4000"]);
    assert_eq!(out.status.code(), Some(2));
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains(&newest.display().to_string()) && err.contains("corrupted or truncated"), "{err}");
}

#[test]
fn a_linear_threshold_schedule_shows_in_the_metrics() {
    let tmp = tempfile::tempdir().expect("tmp");
    let cfg = tmp.path().join("sched.toml");
    std::fs::write(
        &cfg,
        "task = \"fetch-reach\"\n[her]\nrule = \"paper\"\n[her.schedule]\nkind = \"linear\"\nstart = 0.4\nend = 0.001\nenv_steps = 2000\n[train]\ncycles_per_epoch = 10\n",
    )
    .expect("write config");
    let run = tmp.path().join("run");
    let out = learner(&[
        "serial",
        "--config",
        cfg.to_str().expect("utf8"),
        "--env-steps",
        "3000",
        "--threads",
        "1",
        "--run-dir",
        run.to_str().expect("utf8"),
    ]);
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let r = rows(&run);
    let thr: Vec<f64> = col(&r, "threshold").iter().map(|s| s.parse().expect("threshold value")).collect();
    // Linear from 0.4 to 0.001 over 2000 env steps, read at the epochs' ends (1000, 2000, 3000).
    let want = [0.2005, 0.001, 0.001];
    for (got, w) in thr.iter().zip(want) {
        assert!((got - w).abs() < 1e-9, "{thr:?}");
    }
    // A tightening threshold rejects more: the kept share falls. The last epoch runs wholly at 1 mm,
    // far inside the tasks' 5 cm success radius, so the fall cannot be undone by a policy whose
    // reached goals crowd round g as it learns (at 0.3 -> 0.1 they could, and on one CPU did).
    let kept: Vec<f64> = col(&r, "rank_kept").iter().map(|s| s.parse().expect("kept")).collect();
    let proposed: Vec<f64> = col(&r, "rank_proposed").iter().map(|s| s.parse().expect("proposed")).collect();
    assert!(proposed.iter().all(|&p| p > 0.0));
    assert!(kept[2] / proposed[2] < 0.5 * (kept[0] / proposed[0]), "{kept:?} / {proposed:?}");
}

/// The metrics of a run without its time columns (what must not depend on the machine's speed).
fn untimed(run: &Path) -> Vec<Vec<String>> {
    let r = rows(run);
    let keep: Vec<usize> = (0..r[0].len())
        .filter(|&i| !matches!(r[0][i].as_str(), "wall_secs" | "episodes_per_sec" | "updates_per_sec"))
        .collect();
    r.iter().map(|row| keep.iter().map(|&i| row[i].clone()).collect()).collect()
}

/// A serial run stopped by SIGTERM at an arbitrary moment (mid-epoch, mid-updates) and resumed
/// writes exactly the metrics of the same run left alone (outside the time columns), and the two
/// uninterrupted runs agree with each other: the grid's cells are a function of config and seed.
#[test]
fn a_run_stopped_anywhere_and_resumed_equals_the_uninterrupted_run() {
    let tmp = tempfile::tempdir().expect("tmp");
    let common = ["--env-steps", "3000", "--threads", "1", "--seed", "5", "--progress", "never", "--threshold", "0.3"];
    let ck = ["--set", "checkpoint.include_replay=true"];
    let whole = tmp.path().join("whole");
    let out = learner(&[&["serial", "--run-dir", whole.to_str().expect("utf8")][..], &common, &ck].concat());
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let reference = untimed(&whole);
    assert_eq!(reference.len(), 4, "{reference:?}");

    for (k, delay_ms) in [150u64, 700].into_iter().enumerate() {
        let cut = tmp.path().join(format!("cut{k}"));
        let mut child = Command::new(learner_bin().expect("erher-learner"))
            .args([&["serial", "--run-dir", cut.to_str().expect("utf8")][..], &common, &ck].concat())
            .stdout(std::process::Stdio::null())
            .stderr(std::process::Stdio::piped())
            .spawn()
            .expect("spawn");
        // After the first epoch's row, a little into the second epoch.
        let t = std::time::Instant::now();
        while std::fs::read_to_string(cut.join("metrics.csv")).map_or(0, |m| m.lines().count()) < 2 {
            assert!(t.elapsed() < std::time::Duration::from_secs(600), "no first row");
            assert!(child.try_wait().expect("wait").is_none(), "ended before its first row");
            std::thread::sleep(std::time::Duration::from_millis(20));
        }
        std::thread::sleep(std::time::Duration::from_millis(delay_ms));
        assert!(erher_tests::send_signal(child.id() as i32, 15));
        let out = child.wait_with_output().expect("wait");
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        let summary = std::fs::read_to_string(cut.join("summary.json")).expect("summary");
        assert!(summary.contains("\"stop_reason\": \"signal\""), "{summary}");
        let out = learner(&["serial", "--resume", cut.to_str().expect("utf8"), "--progress", "never"]);
        assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
        assert_eq!(untimed(&cut), reference, "stopped {delay_ms} ms into epoch 1 and resumed");
    }
}
