//! Bad input on the real binaries (issue 14): every case gets one `error:` line naming the
//! key, flag or file and exit code 2 — no panic (101), no abort (134), no half-made run folder.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

use erher_tests::{actor_bin, learner_bin, reference_dir};

fn learner() -> Command {
    Command::new(learner_bin().unwrap())
}

fn actor() -> Command {
    Command::new(actor_bin().unwrap())
}

/// The one `error:` line of a run that must exit 2.
fn refused(o: &Output) -> String {
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(2), "expected exit 2:\n{err}");
    let lines: Vec<&str> = err.lines().filter(|l| l.starts_with("error: ")).collect();
    assert_eq!(lines.len(), 1, "one error line:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    lines[0].to_string()
}

fn serial(config_text: &str, dir: &Path, extra: &[&str]) -> Output {
    let cfg = dir.join("cfg.toml");
    std::fs::write(&cfg, config_text).unwrap();
    learner()
        .args(["serial", "--progress", "never", "--config"])
        .arg(&cfg)
        .arg("--run-dir")
        .arg(dir.join("run"))
        .args(extra)
        .output()
        .unwrap()
}

#[test]
fn config_values_that_used_to_panic_or_abort_name_their_key() {
    let dir = tempfile::tempdir().unwrap();
    for (text, key) in [
        ("[checkpoint]\nevery_minutes = 1e300\n", "checkpoint.every_minutes"),
        ("[checkpoint]\nevery_minutes = 1e-12\n", "checkpoint.every_minutes"),
        ("[train]\nbuffer_size = 100000000000\n", "train.buffer_size"),
        ("[train]\nbuffer_size = 900000000\n", "train.buffer_size"),
        ("[ddpg]\nhidden = 100000\n", "ddpg.hidden"),
    ] {
        let line = refused(&serial(text, dir.path(), &[]));
        assert!(line.contains(key), "{text}: {line}");
        assert!(!dir.path().join("run").exists(), "{text}: a run folder was made before the error");
    }
    // The memory check says what the buffer needs and what the machine has.
    let line = refused(&serial("task = \"fetch-push\"\n[train]\nbuffer_size = 900000000\n", dir.path(), &[]));
    assert!(line.contains("GB of replay memory") && line.contains("available"), "{line}");
}

#[test]
fn a_target_success_must_be_a_level() {
    let dir = tempfile::tempdir().unwrap();
    for t in ["NaN", "0", "1.5", "-0.3"] {
        let line = refused(&serial("", dir.path(), &["--target-success", t]));
        assert!(line.contains("--target-success"), "{t}: {line}");
    }
}

#[test]
fn a_missing_config_file_says_the_os_error_once() {
    let o = learner().args(["serial", "--config", "/no/such/erher.toml"]).output().unwrap();
    let line = refused(&o);
    assert!(line.contains("/no/such/erher.toml"), "{line}");
    assert_eq!(line.matches("No such file or directory").count(), 1, "{line}");
}

#[test]
fn replay_with_wrong_assets_or_a_huge_position_exits_2() {
    let golden = reference_dir().join("mujoco-2.2.2").join("FetchPush-v4.json");
    let dir = tempfile::tempdir().unwrap();
    let out = dir.path().join("out.json");
    let o = actor()
        .args(["replay", "--assets", "/tmp", "--reference"])
        .arg(&golden)
        .arg("--out")
        .arg(&out)
        .output()
        .unwrap();
    assert!(refused(&o).contains("/tmp"));
    // An object position of 1e308: refused naming the field, nothing written.
    let text = std::fs::read_to_string(&golden).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    v["episodes"][0]["goal"][0] = serde_json::json!(1e308);
    let bad = dir.path().join("bad.json");
    std::fs::write(&bad, serde_json::to_string(&v).unwrap()).unwrap();
    let o = actor().args(["replay", "--reference"]).arg(&bad).arg("--out").arg(&out).output().unwrap();
    let line = refused(&o);
    assert!(line.contains("episodes[0].goal[0]") && line.contains("1e308"), "{line}");
    assert!(!out.exists());
}

#[test]
fn summarize_refuses_a_folder_given_twice() {
    let dir = tempfile::tempdir().unwrap();
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("metrics.csv"), "epoch,env_steps,eval_success\n0,100,0.5\n").unwrap();
    let o = learner()
        .args(["summarize", "--out"])
        .arg(dir.path().join("out"))
        .arg(&run)
        .arg(&run)
        .arg(&run)
        .output()
        .unwrap();
    assert!(refused(&o).contains("given more than once"));
}

/// `--out` naming a FIFO, a folder or (through a symlink) a character device is refused with exit
/// 2 by every command that writes a file, and the thing it names is left as it was (issue 25: as
/// root the atomic writer used to rename a GIF over `/dev/full`).
#[test]
fn out_paths_that_are_not_regular_files_are_refused_and_left_alone() {
    use std::os::unix::fs::FileTypeExt as _;
    let dir = tempfile::tempdir().unwrap();
    let golden = reference_dir().join("mujoco-2.2.2").join("FetchReach-v4.json");
    let run = dir.path().join("run");
    std::fs::create_dir_all(&run).unwrap();
    std::fs::write(run.join("metrics.csv"), "epoch,env_steps,eval_success\n0,100,0.5\n1,200,0.9\n").unwrap();
    let label = format!("HER={}", run.display());
    for (kind, what) in [("fifo", "a FIFO"), ("folder", "a folder"), ("devlink", "a character device")] {
        // One of each per command, with the extension the command wants.
        let make = |ext: &str| {
            let p = dir.path().join(format!("{kind}.{ext}"));
            match kind {
                "fifo" => assert!(Command::new("mkfifo").arg(&p).status().unwrap().success()),
                "folder" => std::fs::create_dir(&p).unwrap(),
                _ => std::os::unix::fs::symlink("/dev/null", &p).unwrap(),
            }
            p
        };
        let (json, gif, png) = (make("json"), make("gif"), make("png"));
        let replay = actor().args(["replay", "--reference"]).arg(&golden).arg("--out").arg(&json).output().unwrap();
        let render = actor()
            .args(["render", "--policy", "random", "--task", "fetch-reach", "--episodes", "1", "--out"])
            .arg(&gif)
            .output()
            .unwrap();
        let plot = learner().args(["plot", "--label", &label, "--out"]).arg(&png).output().unwrap();
        for (cmd, o, out) in [("replay", replay, &json), ("render", render, &gif), ("plot", plot, &png)] {
            let line = refused(&o);
            assert!(line.contains(&out.display().to_string()) && line.contains(what), "{cmd}: {line}");
            let t = std::fs::symlink_metadata(out).unwrap().file_type();
            let intact = match kind {
                "fifo" => t.is_fifo(),
                "folder" => t.is_dir() && std::fs::read_dir(out).unwrap().next().is_none(),
                _ => t.is_symlink() && std::fs::read_link(out).unwrap() == Path::new("/dev/null"),
            };
            assert!(intact, "{cmd} changed {}", out.display());
        }
    }
}

/// A FIFO given as an input file (a config, a golden file) is refused at once with exit 2 naming
/// it, instead of a read that blocks forever (issue 25).
#[test]
fn a_fifo_as_an_input_file_is_refused_at_once() {
    let dir = tempfile::tempdir().unwrap();
    let fifo = dir.path().join("input.fifo");
    assert!(Command::new("mkfifo").arg(&fifo).status().unwrap().success());
    let t = std::time::Instant::now();
    let o = learner().args(["serial", "--progress", "never", "--config"]).arg(&fifo).output().unwrap();
    let line = refused(&o);
    assert!(line.contains(&fifo.display().to_string()) && line.contains("a FIFO"), "{line}");
    let o = actor()
        .args(["replay", "--reference"])
        .arg(&fifo)
        .arg("--out")
        .arg(dir.path().join("o.json"))
        .output()
        .unwrap();
    let line = refused(&o);
    assert!(line.contains("a FIFO"), "{line}");
    assert!(t.elapsed() < std::time::Duration::from_secs(60), "took {:?}", t.elapsed());
}

/// Numeric flags of the offline commands are bounded: zero, NaN, infinite and huge counts are
/// refused naming the flag (exit 2) instead of nonsense rows, endless runs or allocation aborts.
#[test]
fn bench_and_calibrate_bound_their_numbers() {
    for args in [
        &["bench", "--batch", "0"][..],
        &["bench", "--batch", "99999999999"],
        &["bench", "--threads", "0"],
        &["bench", "--seconds", "NaN"],
        &["bench", "--seconds", "inf"],
        &["bench", "--seconds", "0"],
        &["calibrate", "--task", "fetch-reach", "--episodes", "0"],
        &["calibrate", "--task", "fetch-reach", "--episodes", "1e9"],
        &["calibrate", "--task", "fetch-reach", "--k", "17"],
    ] {
        let o = learner().args(args).output().unwrap();
        assert_eq!(o.status.code(), Some(2), "{args:?}: {}", String::from_utf8_lossy(&o.stderr));
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(err.contains(args[args.len() - 2]), "{args:?}: {err}");
    }
    // A zero budget is refused, not run for a cycle.
    let dir = tempfile::tempdir().unwrap();
    let line = refused(&serial("", dir.path(), &["--env-steps", "0"]));
    assert!(line.contains("budget.env_steps"), "{line}");
    assert!(!dir.path().join("run").exists());
}

/// `--listen` on a port already in use: one error naming the flag, before any run folder is made
/// (issue 25: the learner wrote its folder, then failed to bind, and launch.sh printed join
/// instructions for an endpoint no one listened on).
#[test]
fn listen_on_a_busy_port_is_refused_before_a_run_folder_exists() {
    let dir = tempfile::tempdir().unwrap();
    let run_id = erher_tests::unique_run_id("busy");
    let secret = dir.path().join("secret");
    assert!(learner().args(["secret", "--run-id", &run_id, "--out"]).arg(&secret).status().unwrap().success());
    let held = std::net::TcpListener::bind("127.0.0.1:0").unwrap();
    let port = held.local_addr().unwrap().port();
    let o = learner()
        .current_dir(erher_tests::workspace_root())
        .args(["train", "--progress", "never", "--config", "configs/fetch-reach.toml", "--run-id", &run_id])
        .arg("--run-dir")
        .arg(dir.path().join("run"))
        .args(["--listen", &format!("tcp/127.0.0.1:{port}"), "--secret"])
        .arg(&secret)
        .output()
        .unwrap();
    let line = refused(&o);
    assert!(line.contains(&format!("--listen tcp/127.0.0.1:{port}")) && line.contains("in use"), "{line}");
    assert!(!dir.path().join("run").exists(), "a run folder was made before the error");
    drop(held);
}
