//! `erher-actor run` and `erher-actor eval` as real processes: eval on a hand-built export agrees
//! with the library, bad input exits 2 naming the culprit, and `run` delivers stamped episodes to
//! an in-process fake learner over the real iceoryx2 transport, stops after `--max-episodes` or on
//! SIGTERM with exit code 0, and leaves no files once the run's files are removed.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use erher_actor::{eval, tasks};
use erher_common::export::{self, PolicyExport};
use erher_common::transport::ipc::{self, IpcConfig, IpcNode};
use erher_common::transport::{EpisodeSource, WeightsPublisher};
use erher_common::wire::EvalRequest;
use erher_common::{Episode, EpisodeKind, TaskId};

fn actor() -> Command {
    Command::new(erher_tests::actor_bin().unwrap())
}

#[test]
fn eval_prints_the_success_rate_the_library_computes() {
    let assets = tasks::find_assets_dir().unwrap();
    let dir = tempfile::tempdir().unwrap();
    let zero = PolicyExport::zero(TaskId::FetchReach, 8, 2, 9);
    let random = erher_tests::random_policy(TaskId::FetchPush, 16, 2, 4, 1);
    for (name, policy) in [("zero", zero), ("random", random)] {
        // A checkpoint directory with a policy/ subdirectory.
        let ckpt = dir.path().join(name);
        export::write_policy(&ckpt.join(export::POLICY_SUBDIR), &policy).unwrap();
        let o = actor()
            .arg("eval")
            .arg("--checkpoint")
            .arg(&ckpt)
            .args(["--episodes", "20", "--seed", "5", "--json"])
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&o.stdout);
        assert!(o.status.success(), "{stdout}\n{}", String::from_utf8_lossy(&o.stderr));
        let lines: Vec<&str> = stdout.lines().collect();
        assert_eq!(lines.len(), 3, "{stdout}");
        let rate: f64 = lines[0]
            .strip_prefix("success_rate: ")
            .and_then(|r| r.split_whitespace().next())
            .expect("success_rate line")
            .parse()
            .unwrap();
        assert!((0.0..=1.0).contains(&rate), "{stdout}");
        let lib = eval::evaluate_path(&ckpt, &assets, 20, 5).unwrap();
        assert_eq!(rate, lib.success_rate, "{stdout}");
        let dist: f64 = lines[1].strip_prefix("mean_final_distance: ").unwrap().parse().unwrap();
        assert!((dist - lib.mean_final_distance).abs() < 1e-6, "{stdout}");
        let v: serde_json::Value = serde_json::from_str(lines[2]).unwrap();
        assert_eq!(v["success_rate"].as_f64(), Some(lib.success_rate));
        assert_eq!(v["policy_version"].as_u64(), Some(policy.policy_version));
        assert_eq!(v["gym_id"], policy.task.spec().gym_id);
    }
}

#[test]
fn eval_with_a_bad_path_exits_2_naming_it() {
    let o = actor().args(["eval", "--checkpoint", "/no/such/checkpoint-dir", "--episodes", "3"]).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    let line = err.lines().find(|l| l.starts_with("error: ")).unwrap_or_default();
    assert!(line.contains("/no/such/checkpoint-dir"), "{err}");
    // A directory with a broken export names the file.
    let dir = tempfile::tempdir().unwrap();
    export::write_policy(dir.path(), &erher_tests::random_policy(TaskId::FetchReach, 4, 1, 1, 2)).unwrap();
    std::fs::write(dir.path().join(export::TENSORS_FILE), b"garbage").unwrap();
    let o = actor().arg("eval").arg("--checkpoint").arg(dir.path()).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(err.contains("policy.safetensors"), "{err}");
}

#[test]
fn run_with_a_bad_config_exits_2_naming_the_key() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("bad-run.toml");
    std::fs::write(&cfg, "task = \"fetch-reach\"\n[actors]\nweights_every_updates = 0\n").unwrap();
    let o = actor().args(["run", "--run-id", "bad-config", "--actor-id", "0", "--config"]).arg(&cfg).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    let err = String::from_utf8_lossy(&o.stderr);
    let line = err.lines().find(|l| l.starts_with("error: ")).unwrap_or_default();
    assert!(line.contains("bad-run.toml") && line.contains("actors.weights_every_updates"), "{err}");
    // An unknown key is named too.
    std::fs::write(&cfg, "[ddpg]\nhiden = 3\n").unwrap();
    let o = actor().args(["run", "--run-id", "bad-config", "--actor-id", "0", "--config"]).arg(&cfg).output().unwrap();
    assert_eq!(o.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&o.stderr).contains("hiden"));
}

/// A fake learner on a fresh run id: episode source and weights publisher over iceoryx2.
struct FakeLearner {
    run_id: String,
    source: ipc::IpcEpisodeSource,
    publisher: ipc::IpcWeightsPublisher,
    _node: IpcNode,
}

impl FakeLearner {
    fn new(tag: &str, task: TaskId, n_params: usize) -> Self {
        let nanos = std::time::SystemTime::now().duration_since(std::time::UNIX_EPOCH).unwrap().subsec_nanos();
        let run_id = format!("t{tag}-{}-{nanos:x}", std::process::id());
        let cfg = IpcConfig::new(run_id.as_str(), task, n_params);
        let node = IpcNode::new(&cfg, "learner").unwrap();
        let source = node.episode_source().unwrap();
        let publisher = node.weights_publisher().unwrap();
        FakeLearner { run_id, source, publisher, _node: node }
    }

    /// Receives until `n` episodes arrived (ticking the publisher), or panics after `timeout`.
    fn receive(&mut self, n: usize, timeout: Duration, child: &mut Child) -> Vec<Episode> {
        let deadline = Instant::now() + timeout;
        let mut got = Vec::new();
        while got.len() < n {
            assert!(Instant::now() < deadline, "only {} of {n} episodes arrived", got.len());
            let exited = child.try_wait().unwrap();
            self.publisher.tick().unwrap();
            self.source.wait(Duration::from_millis(50)).unwrap();
            self.source
                .recv(16, &mut |r| match r {
                    Ok(ep) => got.push(ep.clone()),
                    Err(rej) => panic!("episode rejected: {}", rej.error),
                })
                .unwrap();
            if let Some(status) = exited {
                assert!(got.len() >= n, "actor exited early ({status}) after {} episodes", got.len());
            }
        }
        got
    }

    /// Drops every endpoint, removes the run's files and checks that nothing is left.
    fn finish(self) {
        let run_id = self.run_id.clone();
        drop(self);
        ipc::remove_run_files(&run_id).unwrap();
        assert_eq!(ipc::remove_run_files(&run_id).unwrap(), 0);
        let prefix = ipc::run_prefix(&run_id).unwrap();
        let left: Vec<_> = std::fs::read_dir("/dev/shm")
            .map(|d| d.filter_map(Result::ok).map(|e| e.file_name().to_string_lossy().into_owned()).collect())
            .unwrap_or_else(|_| Vec::new())
            .into_iter()
            .filter(|n: &String| n.starts_with(&prefix))
            .collect();
        assert!(left.is_empty(), "{left:?}");
    }
}

fn write_config(dir: &Path, task: TaskId, hidden: usize, layers: usize) -> std::path::PathBuf {
    let p = dir.join("config.toml");
    let text = format!(
        "task = \"{}\"\nseed = 11\n[ddpg]\nhidden = {hidden}\nlayers = {layers}\n[actors]\nsend_timeout_ms = 1000\n",
        task.name()
    );
    std::fs::write(&p, text).unwrap();
    p
}

fn spawn_actor(run_id: &str, config: &Path, actor_id: u32, max_episodes: Option<u64>, log: &Path) -> Child {
    let mut cmd = actor();
    cmd.args(["run", "--run-id", run_id, "--actor-id", &actor_id.to_string(), "--config"]).arg(config);
    if let Some(n) = max_episodes {
        cmd.args(["--max-episodes", &n.to_string()]);
    }
    cmd.stdin(Stdio::null()).stdout(Stdio::null()).stderr(std::fs::File::create(log).unwrap()).spawn().unwrap()
}

fn wait_exit(child: &mut Child, timeout: Duration, log: &Path) -> std::process::ExitStatus {
    let deadline = Instant::now() + timeout;
    loop {
        if let Some(s) = child.try_wait().unwrap() {
            return s;
        }
        if Instant::now() > deadline {
            let _ = child.kill();
            let _ = child.wait();
            panic!("actor did not exit in time:\n{}", std::fs::read_to_string(log).unwrap_or_default());
        }
        std::thread::sleep(Duration::from_millis(20));
    }
}

#[test]
fn run_delivers_stamped_episodes_over_iceoryx2_and_exits_cleanly() {
    let task = TaskId::FetchReach;
    let (hidden, layers) = (16, 2);
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), task, hidden, layers);
    let policy = erher_tests::random_policy(task, hidden, layers, 7, 3);
    let mut learner = FakeLearner::new("run", task, policy.shape.n_params());
    // The weights ask actor 2 for one evaluation episode of them: it comes first.
    let mut msg = policy.to_weights_msg();
    msg.evals.push(EvalRequest { epoch: 0, version: 7, episodes: 1, done: 0, policy: msg.policy.clone() });
    msg.eval_actors = vec![2];
    learner.publisher.publish(&msg).unwrap();

    let log = dir.path().join("actor.log");
    let mut child = spawn_actor(&learner.run_id, &config, 2, Some(3), &log);
    let eps = learner.receive(3, Duration::from_secs(60), &mut child);
    let status = wait_exit(&mut child, Duration::from_secs(30), &log);
    let stderr = std::fs::read_to_string(&log).unwrap();
    assert!(status.success(), "{status}\n{stderr}");
    assert!(stderr.contains("actor finished: 3 episodes (1 eval), 3 delivered"), "{stderr}");

    let s = task.spec();
    for (i, ep) in eps.iter().enumerate() {
        ep.check_shape().unwrap();
        assert_eq!(ep.task, task);
        assert_eq!(ep.steps(), s.max_episode_steps);
        assert_eq!(ep.goal.len(), s.goal_dim);
        assert_eq!(ep.obs.len(), (s.max_episode_steps + 1) * s.obs_dim);
        let m = ep.meta;
        assert_eq!((m.actor_id, m.seq, m.policy_version), (2, i as u64, 7), "{m:?}");
        assert_eq!(m.incarnation, eps[0].meta.incarnation);
        let eval = EpisodeKind::Eval(erher_common::EvalTag { epoch: 0, index: 0 });
        assert_eq!(m.kind, if i == 0 { eval } else { EpisodeKind::Train }, "{m:?}");
        assert!(ep.actions.iter().all(|a| a.abs() <= 1.0));
    }
    // The evaluation episode is the deterministic policy: replaying its observations through the
    // published policy gives its actions.
    let mut pi = policy.to_actor_policy().unwrap();
    let mut u = vec![0.0; s.act_dim];
    for t in 0..eps[0].steps() {
        pi.act(eps[0].obs_at(t), &eps[0].goal, &mut u);
        for (a, b) in u.iter().zip(eps[0].action_at(t)) {
            assert!((a - b).abs() < 1e-6, "step {t}: {u:?} vs {:?}", eps[0].action_at(t));
        }
    }
    learner.finish();
}

/// A FetchReach actor (8 × 1 network) running for a fake learner that has published weights: the
/// start of the signal tests. The temporary folder holds the config and `log`.
fn actor_to_signal(tag: &str) -> (tempfile::TempDir, FakeLearner, Child, std::path::PathBuf) {
    let task = TaskId::FetchReach;
    let dir = tempfile::tempdir().unwrap();
    let config = write_config(dir.path(), task, 8, 1);
    let policy = erher_tests::random_policy(task, 8, 1, 1, 4);
    let mut learner = FakeLearner::new(tag, task, policy.shape.n_params());
    learner.publisher.publish(&policy.to_weights_msg()).unwrap();
    let log = dir.path().join("actor.log");
    let child = spawn_actor(&learner.run_id, &config, 0, None, &log);
    (dir, learner, child, log)
}

/// Keeps receiving while the actor shuts down (so its final flush is delivered); its exit status
/// and log.
fn drain_until_exit(learner: &mut FakeLearner, child: &mut Child, log: &Path) -> (std::process::ExitStatus, String) {
    let deadline = Instant::now() + Duration::from_secs(30);
    while child.try_wait().unwrap().is_none() && Instant::now() < deadline {
        learner.source.wait(Duration::from_millis(20)).unwrap();
        learner.source.recv(16, &mut |_| {}).unwrap();
    }
    let status = wait_exit(child, Duration::from_secs(1), log);
    (status, std::fs::read_to_string(log).unwrap())
}

/// Two SIGTERMs in a row (as Ctrl-C in a terminal plus `launch.sh` forwarding it deliver) are one
/// stop request: the actor still finishes its flush and summary and exits 0 (issue 25: it exited
/// at once, with code 1, leaving its shared memory).
#[test]
fn two_sigterms_in_a_row_are_one_graceful_stop() {
    let (_dir, mut learner, mut child, log) = actor_to_signal("sig2");
    learner.receive(1, Duration::from_secs(60), &mut child);
    for _ in 0..2 {
        assert!(Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap().success());
        std::thread::sleep(Duration::from_millis(30));
    }
    let (status, stderr) = drain_until_exit(&mut learner, &mut child, &log);
    assert!(status.success(), "{status}\n{stderr}");
    assert!(stderr.contains("actor finished:") && stderr.contains("stopped by signal"), "{stderr}");
    learner.finish();
}

#[test]
fn run_stops_on_sigterm_with_exit_code_0() {
    let (_dir, mut learner, mut child, log) = actor_to_signal("sig");
    let eps = learner.receive(2, Duration::from_secs(60), &mut child);
    assert_eq!(eps[0].meta.seq, 0);
    let kill = Command::new("kill").args(["-TERM", &child.id().to_string()]).status().unwrap();
    assert!(kill.success());
    let (status, stderr) = drain_until_exit(&mut learner, &mut child, &log);
    assert!(status.success(), "{status}\n{stderr}");
    assert!(stderr.contains("actor finished:") && stderr.contains("stopped by signal"), "{stderr}");
    assert!(stderr.contains("0 pending lost"), "{stderr}");
    learner.finish();
}
