//! The distributed runtime on real processes: `deploy/launch.sh`, `erher-learner train` and
//! `erher-actor run` over the real iceoryx2 transport.
//!
//! - the launcher trains FetchReach to 0.9 with one actor and leaves no process or file behind;
//! - malformed episodes put on the wire are rejected and counted by reason while training goes on;
//! - a SIGKILLed actor is replaced (same id, new incarnation) and training completes;
//! - two runs side by side do not see each other's episodes;
//! - an actor whose learner is SIGKILLed waits without spinning and serves a restarted learner;
//! - two launches racing for one run folder: the loser is refused and leaves the winner's secret.
//!
//! The tests share two cores: they run one at a time (a static mutex), every one is bounded by a
//! watchdog that kills its processes, and every one removes its run's files at the end.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::collections::BTreeMap;
use std::io::{BufRead, BufReader, Write};
use std::path::{Path, PathBuf};
use std::process::{Command, ExitStatus, Stdio};
use std::sync::{Mutex, MutexGuard, PoisonError, mpsc};
use std::time::{Duration, Instant};

use erher_common::config::Config;
use erher_common::transport::ipc::{IpcConfig, IpcNode, RawEpisodePublisher};
use erher_common::wire::{self, EpisodeHeader};
use erher_common::{Episode, EpisodeKind, EpisodeMeta, TaskId};
use erher_tests::{ProcessGuard, Watchdog, describe_status, processes_with, run_files_left, runtime_bins, tail};
use rand::{Rng, SeedableRng};

/// One test at a time: they would fight for the two cores.
static SERIAL: Mutex<()> = Mutex::new(());
/// Upper bound of one test.
const LIMIT: Duration = Duration::from_secs(240);
/// The columns every metrics row has (learner/src/run/row.rs).
const METRICS_COLUMNS: [&str; 21] = [
    "epoch",
    "wall_secs",
    "env_steps",
    "episodes",
    "updates",
    "train_success",
    "eval_success",
    "eval_final_distance",
    "eval_episodes",
    "eval_version",
    "eval_complete",
    "rank_proposed",
    "rank_kept",
    "threshold",
    "critic_loss",
    "actor_loss",
    "mean_q",
    "episodes_per_sec",
    "updates_per_sec",
    "policy_lag",
    "buffer_transitions",
];

/// The processes, folder and runs of one test. Dropping it kills every child and removes the
/// runs' files; [`Harness::finish`] does the same and asserts that nothing is left.
struct Harness {
    // Field order is drop order: processes first, the lock last.
    procs: ProcessGuard,
    dog: Watchdog,
    runs: Vec<String>,
    dir: tempfile::TempDir,
    learner: PathBuf,
    actor: PathBuf,
    started: Instant,
    _serial: MutexGuard<'static, ()>,
}

impl Harness {
    fn new(name: &str) -> Harness {
        let serial = SERIAL.lock().unwrap_or_else(PoisonError::into_inner);
        let (learner, actor) = runtime_bins().expect("build erher-learner and erher-actor");
        let procs = ProcessGuard::new();
        let dog = Watchdog::start(LIMIT, name, procs.killer());
        Harness {
            procs,
            dog,
            runs: Vec::new(),
            dir: tempfile::tempdir().expect("tempdir"),
            learner,
            actor,
            started: Instant::now(),
            _serial: serial,
        }
    }

    fn path(&self, name: &str) -> PathBuf {
        self.dir.path().join(name)
    }

    /// A fresh run id, removed at the end of the test.
    fn new_run(&mut self, tag: &str) -> String {
        let id = erher_tests::unique_run_id(tag);
        self.runs.push(id.clone());
        id
    }

    fn remaining(&self) -> Duration {
        LIMIT.saturating_sub(self.started.elapsed())
    }

    /// The tails of every process output of the test, for failure messages.
    fn logs(&self) -> String {
        let mut files: Vec<PathBuf> = std::fs::read_dir(self.dir.path())
            .map(|d| d.flatten().map(|e| e.path()).filter(|p| p.extension().is_some_and(|x| x == "out")).collect())
            .unwrap_or_default();
        files.sort();
        files.iter().map(|p| format!("---- {} ----\n{}\n", p.display(), tail(p, 25))).collect::<Vec<_>>().join("")
    }

    /// Spawns `cmd` with stdout and stderr in `<tmp>/<name>.out`.
    fn spawn(&self, name: &str, cmd: &mut Command) -> u32 {
        let out = std::fs::File::create(self.path(&format!("{name}.out"))).expect("log file");
        cmd.stdin(Stdio::null()).stdout(out.try_clone().expect("dup log")).stderr(out);
        self.procs.spawn(name, cmd, false).unwrap_or_else(|e| panic!("cannot start {name}: {e}"))
    }

    /// Starts `erher-learner train` on `run_id` in `run_dir` and waits for its `config.toml`.
    /// The learner has 64-unit layers (~10× fewer FLOPs per update than the default 256): these
    /// tests are about the protocol, and the update is what paces the actors' episodes.
    fn start_learner(&self, name: &str, run_id: &str, run_dir: &Path, extra: &[&str]) -> u32 {
        let mut cmd = Command::new(&self.learner);
        cmd.args(["train", "--run-id", run_id, "--run-dir"]).arg(run_dir).args(["--set", "ddpg.hidden=64"]).args(extra);
        let pid = self.spawn(name, &mut cmd);
        let config = run_dir.join("config.toml");
        self.poll_until(&format!("{name} wrote config.toml"), Duration::from_secs(60), &[pid], || config.is_file());
        pid
    }

    /// Starts `deploy/launch.sh ARGS` (in debug mode under a debug test build), with stdout in
    /// `launch-stdout.out` and stderr in `launch-stderr.out`; returns its pid and the run id it
    /// announced.
    fn spawn_launch(&mut self, args: &[&str]) -> (u32, String) {
        let target = erher_tests::target_dir().expect("target dir");
        let mut cmd = Command::new("bash");
        cmd.current_dir(erher_tests::workspace_root()).arg("deploy/launch.sh");
        if erher_tests::debug_build() {
            cmd.arg("--debug");
        }
        cmd.args(args)
            .env("CARGO_TARGET_DIR", &target)
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(self.path("launch-stdout.out")).unwrap())
            .stderr(Stdio::piped());
        let pid = self.procs.spawn("launch.sh", &mut cmd, true).expect("start deploy/launch.sh");
        // Copy stderr to a file, and pick up the run id from `launch: run <id>: ...`.
        let stderr = self.procs.take_stderr(pid).expect("launch.sh stderr");
        let (tx, rx) = mpsc::channel();
        let mut log = std::fs::File::create(self.path("launch-stderr.out")).unwrap();
        std::thread::spawn(move || {
            for line in BufReader::new(stderr).lines().map_while(Result::ok) {
                let _ = writeln!(log, "{line}");
                if let Some(rest) = line.strip_prefix("launch: run ")
                    && let Some((id, _)) = rest.split_once(':')
                {
                    let _ = tx.send(id.to_string());
                }
            }
        });
        let mut run_id = None;
        self.poll_until("launch.sh to start the run", Duration::from_secs(180), &[pid], || {
            run_id = rx.try_recv().ok();
            run_id.is_some()
        });
        let run_id = run_id.unwrap();
        self.runs.push(run_id.clone());
        assert!(erher_common::transport::ipc::validate_run_id(&run_id).is_ok(), "run id `{run_id}`");
        (pid, run_id)
    }

    /// Starts `erher-actor run` for the learner of `run_dir`.
    fn start_actor(&self, name: &str, run_id: &str, run_dir: &Path, actor_id: u32) -> u32 {
        let mut cmd = Command::new(&self.actor);
        cmd.args(["run", "--run-id", run_id, "--actor-id", &actor_id.to_string(), "--config"])
            .arg(run_dir.join("config.toml"))
            .arg("--ledger")
            .arg(run_dir.join("ledger"));
        self.spawn(name, &mut cmd)
    }

    /// Polls `cond` every 100 ms until it holds; panics (with the logs) on timeout, on the
    /// watchdog, or if a process of `alive` exits first.
    fn poll_until(&self, what: &str, timeout: Duration, alive: &[u32], mut cond: impl FnMut() -> bool) {
        let deadline = Instant::now() + timeout.min(self.remaining());
        loop {
            if cond() {
                return;
            }
            self.dog.check();
            for &p in alive {
                if let Some(s) = self.procs.try_status(p) {
                    panic!("waiting for {what}: process {p} exited ({})\n{}", describe_status(&s), self.logs());
                }
            }
            assert!(Instant::now() < deadline, "timed out waiting for {what}\n{}", self.logs());
            std::thread::sleep(Duration::from_millis(100));
        }
    }

    /// Waits for child `pid` to exit within the test's time limit.
    fn wait_exit(&self, name: &str, pid: u32) -> ExitStatus {
        let s = self.procs.wait(pid, self.remaining(), &|| self.dog.fired());
        self.dog.check();
        s.unwrap_or_else(|| panic!("{name} did not exit in time\n{}", self.logs()))
    }

    /// Waits for `name` to exit and asserts exit code 0.
    fn expect_success(&self, name: &str, pid: u32) {
        let s = self.wait_exit(name, pid);
        assert!(s.success(), "{name} failed ({})\n{}", describe_status(&s), self.logs());
    }

    fn clean_run(&self, run_id: &str) {
        let o = Command::new(&self.learner).args(["clean-run", "--run-id", run_id]).output().expect("run clean-run");
        assert!(o.status.success(), "clean-run {run_id}: {}", String::from_utf8_lossy(&o.stderr));
    }

    /// Stops what is still running (SIGTERM, then SIGKILL), runs `clean-run` for every run and
    /// asserts that no process and no file of the test's runs is left.
    fn finish(self) {
        let killed = self.procs.stop_all(Duration::from_secs(15));
        assert!(killed.is_empty(), "needed SIGKILL after SIGTERM: {killed:?}\n{}", self.logs());
        for run in &self.runs {
            self.clean_run(run);
            assert_nothing_left(run);
        }
        eprintln!("test took {:.1} s", self.started.elapsed().as_secs_f64());
    }
}

impl Drop for Harness {
    fn drop(&mut self) {
        self.procs.kill_all();
        for run in &self.runs {
            let _ = erher_common::transport::ipc::remove_run_files(run);
        }
    }
}

/// No process has `run_id` in its command line, and no file of the run is left.
fn assert_nothing_left(run_id: &str) {
    let procs = processes_with(run_id);
    assert!(procs.is_empty(), "processes of run {run_id} left: {procs:?}");
    let files = run_files_left(run_id);
    assert!(files.is_empty(), "files of run {run_id} left: {files:?}");
}

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}\n{text}", path.display()))
}

fn u64_of(v: &serde_json::Value, key: &str) -> u64 {
    v[key].as_u64().unwrap_or_else(|| panic!("no integer `{key}` in {v}"))
}

/// The metrics rows of a run folder as column → value maps (after checking the header).
fn metrics_rows(run_dir: &Path) -> Vec<BTreeMap<String, String>> {
    let p = run_dir.join("metrics.csv");
    let text = std::fs::read_to_string(&p).unwrap_or_default();
    let mut lines = text.lines();
    let Some(header) = lines.next() else { return Vec::new() };
    let cols: Vec<&str> = header.split(',').collect();
    lines
        .filter(|l| !l.is_empty())
        .map(|l| {
            let vals: Vec<&str> = l.split(',').collect();
            assert_eq!(vals.len(), cols.len(), "{}: row `{l}` does not fit header `{header}`", p.display());
            cols.iter().zip(vals).map(|(c, v)| (c.to_string(), v.to_string())).collect()
        })
        .collect()
}

fn log_has(path: &Path, needle: &str) -> bool {
    std::fs::read_to_string(path).is_ok_and(|t| t.contains(needle))
}

/// `launch.sh --resume RUN` with a larger budget continues the run's curve from its checkpoint
/// (it used to stop at reading the task from an empty config path).
#[test]
fn launch_resumes_a_finished_run_with_a_larger_budget() {
    let mut h = Harness::new("launch-resume");
    let run_dir = h.path("run");
    let dir = run_dir.to_str().unwrap();
    let common = ["--actors", "1", "--threads", "1", "--no-render"];
    // 64-unit layers: the test is about the budget and the curve, not learning (the resumed run
    // keeps its own config, so the second launch has them too).
    let first = ["--env-steps", "1000", "--set", "ddpg.hidden=64", "--run-dir", dir];
    let (pid, _) = h.spawn_launch(&[&common[..], &first].concat());
    let status = h.wait_exit("launch.sh", pid);
    assert!(status.success(), "first launch failed ({})\n{}", describe_status(&status), h.logs());
    assert_eq!(u64_of(&read_json(&run_dir.join("summary.json")), "env_steps"), 1000);

    let (pid, _) = h.spawn_launch(&[&common[..], &["--env-steps", "2000", "--resume", dir]].concat());
    let status = h.wait_exit("launch.sh", pid);
    assert!(status.success(), "resumed launch failed ({})\n{}", describe_status(&status), h.logs());
    let s = read_json(&run_dir.join("summary.json"));
    assert_eq!(u64_of(&s, "env_steps"), 2000, "{s}");
    let epochs: Vec<String> = metrics_rows(&run_dir).iter().map(|r| r["epoch"].clone()).collect();
    assert_eq!(epochs, ["0", "1"], "one curve, each epoch once");
}

/// The launcher trains FetchReach with one actor to an evaluation success of 0.9, then stops
/// the actor, removes the run's shared memory and exits 0. Every epoch's row holds exactly the
/// configured 10 evaluation episodes, all of the version published at that epoch's end, and
/// evaluation episodes neither count as env steps nor enter the replay buffer.
#[test]
fn launch_trains_fetch_reach_with_one_actor_and_cleans_up() {
    let mut h = Harness::new("launch");
    let run_dir = h.path("run");
    let (pid, run_id) = h.spawn_launch(&[
        "--actors",
        "1",
        "--target-success",
        "0.9",
        "--env-steps",
        "20000",
        "--threads",
        "1",
        "--run-dir",
        run_dir.to_str().unwrap(),
    ]);

    let status = h.wait_exit("launch.sh", pid);
    assert!(status.success(), "launch.sh failed ({})\n{}", describe_status(&status), h.logs());
    let out = std::fs::read_to_string(h.path("launch-stdout.out")).unwrap();
    assert!(out.contains("launch: results in"), "{out}");

    let s = read_json(&run_dir.join("summary.json"));
    let best = s["best_eval_success"].as_f64().unwrap_or_else(|| panic!("no evaluation: {s}"));
    assert!(best >= 0.9, "best eval success {best} < 0.9: {s}");
    assert!(u64_of(&s, "env_steps") <= 20_000, "{s}");
    assert_eq!(s["stop_reason"], "target-success", "{s}");

    let header = std::fs::read_to_string(run_dir.join("metrics.csv")).unwrap();
    let header: Vec<&str> = header.lines().next().unwrap_or_default().split(',').collect();
    for c in METRICS_COLUMNS {
        assert!(header.contains(&c), "metrics.csv lacks column {c}: {header:?}");
    }
    let rows = metrics_rows(&run_dir);
    assert!(!rows.is_empty(), "no metrics rows");
    let steps: Vec<u64> = rows.iter().map(|r| r["env_steps"].parse().unwrap()).collect();
    assert!(steps.windows(2).all(|w| w[0] <= w[1]), "env_steps not monotonic: {steps:?}");
    let last_eval: f64 = rows.last().unwrap()["eval_success"].parse().expect("last row has an evaluation");
    assert!(last_eval >= 0.9, "{rows:?}");
    let mut last_version = 0;
    for (e, r) in rows.iter().enumerate() {
        assert_eq!(r["epoch"], e.to_string(), "rows in epoch order: {rows:?}");
        assert_eq!((r["eval_episodes"].as_str(), r["eval_complete"].as_str()), ("10", "true"), "row {e}: {r:?}");
        let v: u64 = r["eval_version"].parse().unwrap_or_else(|_| panic!("row {e} has no eval_version: {r:?}"));
        assert!(v > last_version, "row {e}: each epoch evaluates its own, newer version: {rows:?}");
        last_version = v;
    }
    // Evaluation episodes are not env steps, not episodes, and not in the buffer: 20 training
    // episodes of 50 steps per FetchReach epoch.
    let epochs = rows.len() as u64;
    assert_eq!(u64_of(&s, "env_steps"), 50 * u64_of(&s, "episodes"), "{s}");
    let last = rows.last().unwrap();
    let (steps, buffered): (u64, u64) =
        (last["env_steps"].parse().unwrap(), last["buffer_transitions"].parse().unwrap());
    assert_eq!((steps, buffered), (1000 * epochs, 1000 * epochs), "{last:?}");

    let t = read_json(&run_dir.join("transport.json"));
    assert_eq!(u64_of(&t, "rejected"), 0, "{t}");
    assert!(u64_of(&t, "accepted") >= 20, "{t}");
    // What arrived: the training episodes and 10 evaluation episodes per epoch (at least).
    assert!(u64_of(&t, "accepted") >= u64_of(&s, "episodes") + 10 * epochs, "{t}\n{s}");
    assert_eq!(u64_of(&t, "eval_refused"), 0, "{t}");
    assert_eq!(u64_of(&t, "incarnations"), 1, "{t}");
    // The actor was stopped by the launcher's SIGTERM, not killed.
    let actor_log = run_dir.join("actor-0.log");
    assert!(log_has(&actor_log, "actor finished"), "{}", tail(&actor_log, 20));
    // The run's export holds the ONNX graph of the final policy (onnxruntime checks the format
    // in onnx.rs), and nothing else: no staging folder left beside it.
    let onnx = run_dir.join("policy").join(erher_common::export::ONNX_FILE);
    let model = erher_common::onnx::read_model(&onnx).unwrap_or_else(|e| panic!("{e}"));
    assert_eq!(model.producer_name.as_deref(), Some(erher_common::onnx::PRODUCER));
    erher_common::export::read_policy(&run_dir.join("policy")).unwrap_or_else(|e| panic!("{e}"));
    let staged: Vec<_> = std::fs::read_dir(&run_dir)
        .unwrap()
        .flatten()
        .filter(|e| e.file_name().to_string_lossy().starts_with(".policy.new-"))
        .collect();
    assert!(staged.is_empty(), "{staged:?}");

    // The launcher cleaned up by itself.
    assert_nothing_left(&run_id);
    h.finish();
}

/// An actor that keeps dying: the launcher restarts it with a growing backoff (1, 2, 4, 8, 16 s),
/// gives up after the sixth quick death with a message that says so, stops the learner (which
/// checkpoints), exits non-zero and leaves nothing behind.
#[test]
fn launch_gives_up_on_an_actor_that_keeps_dying() {
    let mut h = Harness::new("give-up");
    let run_dir = h.path("run");
    let (pid, run_id) = h.spawn_launch(&[
        "--actors",
        "1",
        "--wall-secs",
        "600",
        "--threads",
        "1",
        "--run-dir",
        run_dir.to_str().unwrap(),
    ]);
    let needle = format!("erher-actor run --run-id {run_id}");
    let mut killed = Vec::new();
    let gave_up = |h: &Harness| log_has(&h.path("launch-stderr.out"), "giving up on it");
    let ledgers = run_dir.join("ledger");
    h.poll_until("six actor deaths and the launcher giving up", Duration::from_secs(150), &[pid], || {
        // Kill each actor process once its ledger exists, so every death is on the books.
        let scan = erher_common::ledger::read_dir(&ledgers).unwrap();
        for (p, _) in processes_with(&needle) {
            let kill = || Command::new("kill").args(["-KILL", &p.to_string()]).status().is_ok_and(|s| s.success());
            if !killed.contains(&p) && scan.entries.iter().any(|e| e.pid == p) && kill() {
                killed.push(p);
            }
        }
        gave_up(&h)
    });
    let status = h.wait_exit("launch.sh", pid);
    assert_eq!(
        status.code(),
        Some(1),
        "the launcher must fail when it gave up ({})\n{}",
        describe_status(&status),
        h.logs()
    );
    let err = std::fs::read_to_string(h.path("launch-stderr.out")).unwrap();
    assert_eq!(killed.len(), 6, "six actor processes were started and killed: {killed:?}\n{err}");
    for (death, delay) in [(1, 1), (2, 2), (3, 4), (4, 8), (5, 16)] {
        let line = format!("launch: actor 0 exited (137); restarting in {delay}s (death {death})");
        assert!(err.contains(&line), "missing `{line}`:\n{err}");
    }
    assert!(err.contains("actor 0 died 6 times (last exit 137); giving up on it"), "{err}");
    assert!(err.contains("launch: no actor left"), "{err}");
    // The learner was stopped, not killed: its final checkpoint and summary are there.
    assert!(run_dir.join("summary.json").exists(), "no summary\n{err}\n{}", tail(&run_dir.join("learner.log"), 20));
    let s = read_json(&run_dir.join("summary.json"));
    assert_eq!(s["stop_reason"], "signal", "{s}");
    assert!(std::fs::read_dir(run_dir.join("checkpoint")).unwrap().next().is_some(), "no checkpoint");
    // Six processes of actor 0 died: each has a ledger, and the learner's report has each as
    // ended, with every episode it produced received or lost.
    let t = read_json(&run_dir.join("transport.json"));
    let files = erher_common::ledger::read_dir(&ledgers).unwrap().entries;
    let pids: Vec<u32> = files.iter().map(|e| e.pid).collect();
    assert_eq!(pids, killed, "one ledger per killed actor process, in order");
    let incs = t["ledger"]["incarnations"].as_array().unwrap_or_else(|| panic!("no ledger report: {t}"));
    assert_eq!(incs.len(), 6, "{t}");
    for c in incs {
        assert_eq!(c["ended"], serde_json::json!(true), "{c}");
        assert_eq!(u64_of(c, "unconsumed"), 0, "{c}");
        let sum: u64 = ["received", "lost_in_outbox", "lost_in_flight"].iter().map(|k| u64_of(c, k)).sum();
        assert_eq!(sum, u64_of(c, "produced"), "{c}");
    }
    assert_nothing_left(&run_id);
    h.finish();
}

/// A synthetic FetchReach episode with plausible values.
fn synthetic_episode(actor_id: u32, incarnation: u64, seq: u64) -> Episode {
    let task = TaskId::FetchReach;
    let s = task.spec();
    let t = s.max_episode_steps;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seq);
    let mut v = |n: usize| (0..n).map(|_| rng.random_range(-1.0f32..1.0)).collect::<Vec<f32>>();
    let mut ep = Episode::with_capacity(task, t);
    ep.meta = EpisodeMeta { actor_id, incarnation, seq, kind: EpisodeKind::Train, ..EpisodeMeta::default() };
    ep.obs = v((t + 1) * s.obs_dim);
    ep.ag = v((t + 1) * s.goal_dim);
    ep.goal = v(s.goal_dim);
    ep.actions = v(t * s.act_dim);
    ep.success = (0..t).map(|i| if i % 7 == 0 { 1.0 } else { 0.0 }).collect();
    ep
}

/// Sends one raw message, retrying until the learner took it.
fn send_until_delivered(
    h: &Harness,
    p: &mut RawEpisodePublisher,
    header: EpisodeHeader,
    payload: &[f32],
    learner: u32,
) {
    let deadline = Instant::now() + Duration::from_secs(60);
    while !p.send_raw(header, payload).expect("send_raw") {
        h.dog.check();
        assert!(h.procs.alive(learner), "the learner exited before taking every bad episode\n{}", h.logs());
        assert!(Instant::now() < deadline, "the learner never took a raw episode\n{}", h.logs());
    }
}

/// Bad episodes from a raw publisher are each rejected and counted by reason; the learner
/// trains on the real actor's episodes meanwhile and finishes its budget.
#[test]
fn malformed_episodes_are_rejected_while_training_goes_on() {
    let mut h = Harness::new("malformed");
    let run = h.new_run("bad");
    let dir = h.path("run");
    let learner = h.start_learner("learner", &run, &dir, &["--episodes", "60", "--threads", "1"]);
    let actor = h.start_actor("actor0", &run, &dir, 0);
    // Training runs once the actor's first episode has arrived.
    h.poll_until("the actor's first episode", Duration::from_secs(120), &[learner, actor], || {
        log_has(&dir.join("learner.log"), "new actor incarnation")
    });

    let cfg = Config::from_toml_file(&dir.join("config.toml")).expect("run config");
    let task = cfg.task;
    let s = task.spec();
    let n_params = cfg.actor_shape().n_params();
    let mut icfg = IpcConfig::new(run.as_str(), task, n_params);
    icfg.send_timeout = Duration::from_millis(500);
    let node = IpcNode::new(&icfg, "test-raw").expect("raw node");
    let mut raw = node.raw_episode_publisher().expect("raw publisher");

    let ep = synthetic_episode(99, 0x5eed, 0);
    let mut good = Vec::new();
    let good_h = wire::encode_episode(&ep, &mut good).expect("encode");
    type Corrupt = fn(&mut EpisodeHeader, &mut Vec<f32>);
    let obs_len = (s.max_episode_steps + 1) * s.obs_dim;
    let actions_at = obs_len + (s.max_episode_steps + 1) * s.goal_dim + s.goal_dim;
    let bad: Vec<(&str, Corrupt)> = vec![
        ("magic", |h, _| h.magic ^= 0x0100),
        ("version", |h, _| h.version = wire::WIRE_VERSION + 1),
        ("wrong_task", |h, _| h.task = TaskId::FetchPush.code()),
        ("unknown_task", |h, _| h.task = 77),
        ("dims", |h, _| h.obs_dim += 1),
        ("payload_len", |_, p| {
            p.pop();
        }),
        ("payload_len", |h, _| h.payload_len += 1),
        ("non_finite", |_, p| p[3] = f32::NAN),
        ("non_finite", |_, p| {
            let n = p.len();
            p[n - 60] = f32::INFINITY; // an action (the last 50 values are success flags)
        }),
    ];
    assert!(good.len() - 60 >= actions_at);
    let mut expected: BTreeMap<String, u64> = BTreeMap::new();
    for (reason, corrupt) in &bad {
        let (mut hd, mut p) = (good_h, good.clone());
        corrupt(&mut hd, &mut p);
        // Each corruption is rejected for the reason it is meant to test.
        let mut out = Episode::with_capacity(task, 0);
        let e = wire::decode_episode(&hd, &p, task, &mut out).expect_err("corrupted episode decodes");
        assert_eq!(e.reason(), *reason, "{e}");
        send_until_delivered(&h, &mut raw, hd, &p, learner);
        *expected.entry(reason.to_string()).or_default() += 1;
    }
    // A valid episode on the same path is accepted (so the rejections are the corruptions').
    send_until_delivered(&h, &mut raw, good_h, &good, learner);
    let sent = bad.len();
    // Wire-valid but not this run's: 49 steps, an action beyond ±max_u. Refused by the learner
    // (counted by reason), never in the buffer; the run goes on.
    let mut short = synthetic_episode(99, 0x5eed, 1);
    let a = TaskId::FetchReach.spec().act_dim;
    short.obs.truncate(50 * s.obs_dim);
    short.ag.truncate(50 * s.goal_dim);
    short.actions.truncate(49 * a);
    short.success.truncate(49);
    let mut wide = synthetic_episode(99, 0x5eed, 2);
    wide.actions[7] = 1.5;
    for ep in [&short, &wide] {
        let mut p = Vec::new();
        let hd = wire::encode_episode(ep, &mut p).expect("wire-valid");
        send_until_delivered(&h, &mut raw, hd, &p, learner);
    }
    // A forged sequence number far ahead cannot starve actor 99's next real episode.
    let mut forged = synthetic_episode(99, 0x5eed, u64::MAX);
    forged.meta.seq = u64::MAX;
    let mut next = synthetic_episode(99, 0x5eed, 3);
    next.meta.seq = 3;
    for ep in [&forged, &next] {
        let mut p = Vec::new();
        let hd = wire::encode_episode(ep, &mut p).expect("wire-valid");
        send_until_delivered(&h, &mut raw, hd, &p, learner);
    }
    // Keep the publisher until the learner has taken everything it sent.
    let log = dir.join("learner.log");
    h.poll_until("the learner to process the raw episodes", Duration::from_secs(60), &[learner], || {
        let text = std::fs::read_to_string(&log).unwrap_or_default();
        // One line per rejection (the transport's; sparse only past the 10th of a reason).
        text.matches("episode rejected").count() >= sent
            && text.lines().any(|l| l.contains("new actor incarnation") && l.contains("actor_id=99"))
            && text.contains("episode refused")
            && text.contains("unbelievable sequence number")
    });
    drop(raw);
    drop(node);
    let sent = sent as u64;

    h.expect_success("learner", learner);
    let sm = read_json(&dir.join("summary.json"));
    assert!(u64_of(&sm, "episodes") >= 60, "{sm}");
    assert!(u64_of(&sm, "updates") > 0, "{sm}");
    let t = read_json(&dir.join("transport.json"));
    assert_eq!(u64_of(&t, "rejected"), sent, "{t}");
    let by_reason: BTreeMap<String, u64> = serde_json::from_value(t["rejected_by_reason"].clone()).expect("by reason");
    assert_eq!(by_reason, expected, "{t}");
    let refused: BTreeMap<String, u64> = serde_json::from_value(t["refused_by_reason"].clone()).expect("refused");
    assert_eq!(refused, BTreeMap::from([("action_range".to_string(), 1), ("length".to_string(), 1)]), "{t}");
    assert_eq!(u64_of(&t, "seq_out_of_range"), 1, "{t}");
    // Actor 99's real episode after the forged one was taken (a gap, not a duplicate).
    assert_eq!(u64_of(&t, "duplicates_dropped"), 0, "{t}");
    assert!(u64_of(&t, "accepted") >= 61, "{t}");
    assert_eq!(
        u64_of(&t, "received"),
        u64_of(&t, "accepted") + sent + u64_of(&t, "duplicates_dropped") + u64_of(&t, "seq_out_of_range"),
        "{t}"
    );
    // The real actor and the synthetic actor 99.
    assert_eq!(u64_of(&t, "incarnations"), 2, "{t}");
    assert!(h.procs.alive(actor), "the actor died\n{}", h.logs());
    h.finish();
}

/// SIGKILL of the only actor mid-training: a new actor with the same id takes over (a new
/// incarnation), and the learner completes its budget.
#[test]
fn killed_actor_is_replaced_and_training_continues() {
    let mut h = Harness::new("restart-actor");
    let run = h.new_run("kill");
    let dir = h.path("run");
    let learner = h.start_learner("learner", &run, &dir, &["--episodes", "80", "--threads", "1"]);
    let first = h.start_actor("actor0-first", &run, &dir, 0);
    h.poll_until("a first metrics row", Duration::from_secs(150), &[learner, first], || !metrics_rows(&dir).is_empty());
    let at_kill: u64 = metrics_rows(&dir).last().unwrap()["episodes"].parse().unwrap();
    assert!(at_kill < 80, "the learner was done before the kill ({at_kill} episodes)");
    assert!(h.procs.signal(first, libc::SIGKILL));
    let s = h.wait_exit("actor0-first", first);
    assert_eq!(std::os::unix::process::ExitStatusExt::signal(&s), Some(libc::SIGKILL), "{}", describe_status(&s));
    assert!(h.procs.alive(learner), "the learner died with its actor\n{}", h.logs());

    let second = h.start_actor("actor0-second", &run, &dir, 0);
    h.expect_success("learner", learner);
    let sm = read_json(&dir.join("summary.json"));
    assert!(u64_of(&sm, "episodes") >= 80, "{sm}");
    let t = read_json(&dir.join("transport.json"));
    assert!(u64_of(&t, "restarts") >= 1 && u64_of(&t, "incarnations") >= 2, "{t}");
    assert_eq!(u64_of(&t, "rejected"), 0, "{t}");
    assert!(log_has(&h.path("actor0-second.out"), "first weights received"), "{}", h.logs());
    assert!(h.procs.alive(second), "the second actor died\n{}", h.logs());
    assert_losses_balance(&t, &dir);
    assert!(log_has(&dir.join("learner.log"), "actor restarted"), "the restart was not reported\n{}", h.logs());
    h.finish();
}

/// The learner's loss report (`transport.json` → `ledger`) against the actors' own ledger files:
/// every incarnation of actor 0 is there, the killed one ended, its `produced` is its final ledger
/// count, every episode is accounted for, and what was received adds up to what was accepted.
fn assert_losses_balance(t: &serde_json::Value, run_dir: &Path) {
    let l = &t["ledger"];
    let incs = l["incarnations"].as_array().unwrap_or_else(|| panic!("no ledger report: {t}"));
    let files = erher_common::ledger::read_dir(&run_dir.join("ledger")).unwrap().entries;
    assert!(incs.len() >= 2 && files.len() >= 2, "two incarnations expected: {l}");
    let first = &files[0];
    let c = incs
        .iter()
        .find(|c| c["incarnation"].as_u64() == Some(first.incarnation))
        .unwrap_or_else(|| panic!("the killed incarnation is not in the report: {l}"));
    assert_eq!(c["ended"], serde_json::json!(true), "{c}");
    assert_eq!(u64_of(c, "produced"), first.produced, "the dead actor's final ledger count: {c}");
    let parts = ["before", "received", "lost_in_outbox", "lost_in_flight", "unconsumed"];
    for c in incs {
        let sum: u64 = parts.iter().map(|k| u64_of(c, k)).sum();
        assert_eq!(sum, u64_of(c, "produced"), "episodes unaccounted for: {c}");
    }
    assert_eq!(u64_of(l, "received") + u64_of(l, "received_without_ledger"), u64_of(t, "accepted"), "{t}");
    assert_eq!(u64_of(l, "lost"), u64_of(l, "lost_in_outbox") + u64_of(l, "lost_in_flight"), "{l}");
}

/// Two runs at once on one host: each learner only ever sees its own actor.
#[test]
fn two_runs_side_by_side_do_not_interfere() {
    let mut h = Harness::new("two-runs");
    let runs = [h.new_run("sidea"), h.new_run("sideb")];
    let dirs = [h.path("run-a"), h.path("run-b")];
    let args = ["--episodes", "30", "--threads", "1"];
    let learners: Vec<u32> =
        (0..2).map(|i| h.start_learner(&format!("learner-{i}"), &runs[i], &dirs[i], &args)).collect();
    let actors: Vec<u32> = (0..2).map(|i| h.start_actor(&format!("actor-{i}"), &runs[i], &dirs[i], 0)).collect();
    for (i, &l) in learners.iter().enumerate() {
        h.expect_success(&format!("learner-{i}"), l);
    }
    for (i, dir) in dirs.iter().enumerate() {
        let sm = read_json(&dir.join("summary.json"));
        assert!(u64_of(&sm, "episodes") >= 30, "run {i}: {sm}");
        let t = read_json(&dir.join("transport.json"));
        assert_eq!(u64_of(&t, "incarnations"), 1, "run {i}: {t}");
        assert_eq!(u64_of(&t, "restarts"), 0, "run {i}: {t}");
        assert!(u64_of(&t, "accepted") >= 30, "run {i}: {t}");
        assert_eq!(u64_of(&t, "rejected"), 0, "run {i}: {t}");
        assert!(h.procs.alive(actors[i]), "actor {i} died\n{}", h.logs());
    }
    h.finish();
}

/// SIGKILL of the learner: its actor waits without spinning, and serves a new learner on the same
/// run id without being restarted.
#[test]
fn learner_restart_actor_survives_without_spinning() {
    let mut h = Harness::new("restart-learner");
    let run = h.new_run("lrn");
    let (dir_a, dir_b) = (h.path("run-a"), h.path("run-b"));
    let a = h.start_learner("learner-a", &run, &dir_a, &["--episodes", "100000", "--threads", "1"]);
    let actor = h.start_actor("actor0", &run, &dir_a, 0);
    h.poll_until("a first metrics row of learner A", Duration::from_secs(150), &[a, actor], || {
        !metrics_rows(&dir_a).is_empty()
    });
    assert!(h.procs.signal(a, libc::SIGKILL));
    h.wait_exit("learner-a", a);

    // Let the actor finish the episode it was producing, then measure while no learner exists.
    std::thread::sleep(Duration::from_secs(2));
    let window = Duration::from_secs(3);
    let before = erher_tests::cpu_time(actor).expect("actor cpu time");
    let t0 = Instant::now();
    std::thread::sleep(window);
    let used = erher_tests::cpu_time(actor).expect("actor cpu time") - before;
    let share = used.as_secs_f64() / t0.elapsed().as_secs_f64();
    eprintln!(
        "actor CPU without a learner: {:.1} ms over {:?} ({:.1}% of a core)",
        used.as_secs_f64() * 1e3,
        window,
        share * 100.0
    );
    assert!(share < 0.10, "the actor used {:.0}% of a core with no learner\n{}", share * 100.0, h.logs());
    assert!(h.procs.alive(actor), "the actor exited without its learner\n{}", h.logs());

    let b = h.start_learner("learner-b", &run, &dir_b, &["--episodes", "20", "--threads", "1"]);
    h.expect_success("learner-b", b);
    let sm = read_json(&dir_b.join("summary.json"));
    assert!(u64_of(&sm, "episodes") >= 20, "{sm}");
    let t = read_json(&dir_b.join("transport.json"));
    assert_eq!(u64_of(&t, "incarnations"), 1, "{t}");
    assert_eq!(u64_of(&t, "restarts"), 0, "{t}");
    assert_eq!(u64_of(&t, "rejected"), 0, "{t}");
    assert!(u64_of(&t, "accepted") >= 20, "{t}");
    // The same actor process served both learners.
    assert!(h.procs.alive(actor), "the actor died\n{}", h.logs());
    let log = std::fs::read_to_string(h.path("actor0.out")).unwrap_or_default();
    assert_eq!(log.matches("actor starting").count(), 1, "{log}");
    assert!(h.procs.signal(actor, libc::SIGTERM));
    let s = h.wait_exit("actor0", actor);
    assert!(s.success(), "actor exit after SIGTERM: {}\n{}", describe_status(&s), h.logs());
    h.finish();
}

/// SIGTERM makes the learner write a final checkpoint; a learner started with `--resume` on the
/// same run id continues that curve, and the running actor picks up its weights unrestarted. The
/// run's shared-memory files are private to their owner.
#[test]
fn sigterm_checkpoints_and_resume_continues_with_the_same_actor() {
    use std::os::unix::fs::PermissionsExt;
    let mut h = Harness::new("resume-learner");
    let run = h.new_run("resume");
    let dir = h.path("run");
    let cfg = h.path("fast-ckpt.toml");
    std::fs::write(
        &cfg,
        "task = \"fetch-reach\"\n[train]\ncycles_per_epoch = 10\n[checkpoint]\nevery_minutes = 0.02\n",
    )
    .expect("config");
    let cfg_s = cfg.to_str().expect("utf8");
    let a = h.start_learner("learner-a", &run, &dir, &["--config", cfg_s, "--episodes", "100000", "--threads", "1"]);
    let actor = h.start_actor("actor0", &run, &dir, 0);
    h.poll_until("a first metrics row", Duration::from_secs(150), &[a, actor], || !metrics_rows(&dir).is_empty());
    let files = erher_tests::run_files_left(&run);
    assert!(!files.is_empty(), "the running run has shared-memory files");
    for f in files.iter().filter(|f| f.starts_with("/dev/shm")) {
        let mode = std::fs::metadata(f).map(|m| m.permissions().mode()).unwrap_or(0);
        assert_eq!(mode & 0o077, 0, "{} is readable by others: {mode:o}", f.display());
    }
    assert!(h.procs.signal(a, libc::SIGTERM));
    let s = h.wait_exit("learner-a", a);
    assert!(s.success(), "learner after SIGTERM: {}\n{}", describe_status(&s), h.logs());
    let first = read_json(&dir.join("summary.json"));
    assert_eq!(first["stop_reason"], "signal", "{first}");
    let episodes_a = u64_of(&first, "episodes");
    let rows_a = metrics_rows(&dir).len();
    assert!(dir.join("checkpoint").read_dir().expect("checkpoint dir").count() >= 1);

    let target = (episodes_a + 20).to_string();
    let mut cmd = Command::new(&h.learner);
    cmd.args(["train", "--run-id", &run, "--resume"]).arg(&dir).args(["--episodes", &target, "--threads", "1"]);
    let b = h.spawn("learner-b", &mut cmd);
    h.expect_success("learner-b", b);
    let second = read_json(&dir.join("summary.json"));
    assert!(u64_of(&second, "episodes") >= episodes_a + 20, "{second}");
    assert!(u64_of(&second, "updates") > u64_of(&first, "updates"), "{second}");
    let rows = metrics_rows(&dir);
    assert!(rows.len() > rows_a, "the resumed learner appended rows");
    let epochs: Vec<u64> = rows.iter().map(|r| r["epoch"].parse().expect("epoch")).collect();
    assert_eq!(epochs, (0..rows.len() as u64).collect::<Vec<_>>(), "epochs continue, each once: {epochs:?}");
    assert!(log_has(&dir.join("learner.log"), "resuming"), "{}", h.logs());
    let log = std::fs::read_to_string(h.path("actor0.out")).unwrap_or_default();
    assert_eq!(log.matches("actor starting").count(), 1, "{log}");
    assert!(h.procs.alive(actor), "the actor died\n{}", h.logs());
    h.finish();
}

/// Bad launcher input is refused with exit 2 and a message naming the flag, before any process of
/// a run starts: an unknown flag, an actor count out of range, a run folder that already holds a
/// run (which must be resumed, not overwritten), and a `--bin` folder without the binaries.
#[test]
fn launch_refuses_bad_flags_and_an_occupied_run_dir() {
    let tmp = tempfile::tempdir().unwrap();
    let occupied = tmp.path().join("old-run");
    std::fs::create_dir_all(&occupied).unwrap();
    std::fs::write(occupied.join("config.toml"), "task = \"fetch-reach\"\n").unwrap();
    let target = erher_tests::target_dir().expect("target dir");
    let occupied_s = occupied.to_str().unwrap();
    for (args, needle) in [
        (&["--bogus"][..], "unknown flag --bogus"),
        (&["--actors", "0"][..], "--actors must be 1..16, got 0"),
        (&["--actors", "1", "--run-dir", occupied_s][..], "already holds a run"),
        (&["--resume", occupied_s, "--task", "fetch-push"][..], "drop --config, --task and --run-dir"),
        (&["--resume", occupied_s, "--config", "configs/fetch-reach.toml"][..], "drop --config, --task and --run-dir"),
        (&["--actors", "1", "--bin", occupied_s][..], "erher-learner and erher-actor binaries"),
    ] {
        let mut cmd = Command::new("bash");
        cmd.current_dir(erher_tests::workspace_root()).arg("deploy/launch.sh").args(args);
        if erher_tests::debug_build() {
            cmd.arg("--debug");
        }
        let out = cmd.env("CARGO_TARGET_DIR", &target).stdin(Stdio::null()).output().expect("run launch.sh");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }
    assert_eq!(std::fs::read_dir(&occupied).unwrap().count(), 1, "the old run folder was touched");
}

/// Two launches race for one new `--run-dir` with `--listen`: one sets the folder up and trains,
/// the other waits for it and is then refused as for any occupied folder (exit 2, no run of its
/// own), and `RUN/remote/` holds the winner's run id and secret, so that remote actors given that
/// folder join the run that trains (the loser used to write its own secret there).
#[test]
fn two_launches_racing_for_one_run_dir_leave_the_winners_join_folder() {
    let mut h = Harness::new("race-dir");
    let run_dir = h.path("run");
    let target = erher_tests::target_dir().expect("target dir");
    let mut pids = Vec::new();
    for i in 0..2 {
        let port = std::net::TcpListener::bind("127.0.0.1:0").unwrap().local_addr().unwrap().port();
        let mut cmd = Command::new("bash");
        cmd.current_dir(erher_tests::workspace_root()).arg("deploy/launch.sh");
        if erher_tests::debug_build() {
            cmd.arg("--debug");
        }
        let out = std::fs::File::create(h.path(&format!("launch-{i}.out"))).unwrap();
        let listen = format!("tcp/127.0.0.1:{port}");
        cmd.args(["--actors", "1", "--env-steps", "1000", "--threads", "1", "--no-render", "--listen", &listen])
            .arg("--run-dir")
            .arg(&run_dir)
            .env("CARGO_TARGET_DIR", &target)
            .stdin(Stdio::null())
            .stdout(out.try_clone().unwrap())
            .stderr(out);
        pids.push(h.procs.spawn(&format!("launch-{i}"), &mut cmd, true).unwrap());
    }
    let codes: Vec<Option<i32>> =
        pids.iter().enumerate().map(|(i, &p)| h.wait_exit(&format!("launch-{i}"), p).code()).collect();
    let logs: Vec<String> =
        (0..2).map(|i| std::fs::read_to_string(h.path(&format!("launch-{i}.out"))).unwrap()).collect();
    let winner = codes.iter().position(|c| *c == Some(0));
    let winner = winner.unwrap_or_else(|| panic!("no launch succeeded: {codes:?}\n{}", h.logs()));
    let loser = 1 - winner;
    assert_eq!(codes[loser], Some(2), "the losing launch must be refused with exit 2\n{}", h.logs());
    assert!(logs[loser].contains("already holds a run"), "{}", logs[loser]);
    assert!(!logs[loser].contains("launch: run "), "the losing launch started a run: {}", logs[loser]);
    let run_id = logs[winner]
        .lines()
        .find_map(|l| Some(l.strip_prefix("launch: run ")?.split_once(':')?.0.to_string()))
        .unwrap_or_else(|| panic!("no `launch: run` line: {}", logs[winner]));
    h.runs.push(run_id.clone());
    let join = run_dir.join("remote");
    assert_eq!(std::fs::read_to_string(join.join("run-id")).unwrap().trim(), run_id, "{}", h.logs());
    let secret = std::fs::read_to_string(join.join("secret")).unwrap();
    assert!(secret.contains(&format!(" run={run_id} ")), "RUN/remote/secret is not the winner's ({run_id}): {secret}");
    h.finish();
}

/// One owner per run (issue 14): while a learner and an actor run, a second learner on the run id,
/// a resume of the live folder, a clean-run of the live run id and a second actor with the same
/// id are each refused (exit 2) with a one-line error naming the owner's PID, and nothing of the
/// live run is touched; the live learner finishes its budget.
#[test]
fn a_live_run_has_one_owner() {
    let mut h = Harness::new("owner");
    let run = h.new_run("own");
    let dir = h.path("run");
    let learner = h.start_learner("learner", &run, &dir, &["--episodes", "120", "--threads", "1"]);
    let actor = h.start_actor("actor0", &run, &dir, 0);
    h.poll_until("a first metrics row", Duration::from_secs(150), &[learner, actor], || !metrics_rows(&dir).is_empty());
    let rows_before = metrics_rows(&dir).len();
    let config_before = std::fs::read(dir.join("config.toml")).expect("config");
    let refused = |what: &str, o: std::process::Output| {
        let err = String::from_utf8_lossy(&o.stderr).into_owned();
        assert_eq!(o.status.code(), Some(2), "{what}: {err}");
        let line =
            err.lines().find(|l| l.starts_with("error: ")).unwrap_or_else(|| panic!("{what}: no error line: {err}"));
        assert!(line.contains("in use by PID"), "{what}: {line}");
        line.to_string()
    };
    let other = h.path("other");
    let line = refused(
        "second learner",
        Command::new(&h.learner)
            .args(["train", "--run-id", &run, "--episodes", "4", "--run-dir"])
            .arg(&other)
            .output()
            .expect("run"),
    );
    assert!(line.contains(&run), "{line}");
    assert!(!other.join("config.toml").exists(), "the refused learner made a run folder");
    let line = refused(
        "resume of a live run",
        Command::new(&h.learner)
            .args(["train", "--run-id", "another-id", "--wall-secs", "1", "--resume"])
            .arg(&dir)
            .output()
            .expect("run"),
    );
    assert!(line.contains(".lock") || line.contains("run folder"), "{line}");
    refused("clean-run", Command::new(&h.learner).args(["clean-run", "--run-id", &run]).output().expect("run"));
    let mut second = Command::new(&h.actor);
    second.args(["run", "--run-id", &run, "--actor-id", "0", "--config"]).arg(dir.join("config.toml"));
    let line = refused("second actor 0", second.output().expect("run"));
    assert!(line.contains("actor id 0"), "{line}");
    // The live run is intact and goes on.
    assert_eq!(std::fs::read(dir.join("config.toml")).expect("config"), config_before);
    assert!(metrics_rows(&dir).len() >= rows_before, "rows were dropped");
    assert!(!run_files_left(&run).is_empty(), "the live run's shared memory was removed");
    h.expect_success("learner", learner);
    let s = read_json(&dir.join("summary.json"));
    assert!(u64_of(&s, "episodes") >= 120, "{s}");
    h.finish();
}
