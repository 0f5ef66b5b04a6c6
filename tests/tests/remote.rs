//! Remote actors over Zenoh, for real: two network namespaces joined by a veth pair, the learner in
//! one, an actor in the other with its own private /dev/shm (a mount namespace), so the only way
//! between them is TCP. FetchReach must reach eval success ≥ 0.9 while the link is taken down for
//! 10 s mid-run; the ledger must show nothing lost; a peer with the wrong secret must get nothing
//! in or out and be counted; nothing but the learner's endpoint may listen.
//!
//! Needs root (network and mount namespaces); without it the test says so and skips. CI runs as
//! root.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use erher_tests::{ProcessGuard, Watchdog, runtime_bins, tail, workspace_root};

const LIMIT: Duration = Duration::from_secs(420);
const PORT: u16 = 7447;

/// Why this machine cannot run the test, if it cannot.
fn cannot_run() -> Option<String> {
    // SAFETY: geteuid has no preconditions.
    if unsafe { libc::geteuid() } != 0 {
        return Some("needs root to make network and mount namespaces (CI runs as root)".into());
    }
    for tool in ["ip", "unshare", "mount"] {
        let found = Command::new("sh").args(["-c", &format!("command -v {tool}")]).stdout(Stdio::null()).status();
        if !found.is_ok_and(|s| s.success()) {
            return Some(format!("needs `{tool}` (iproute2 / util-linux)"));
        }
    }
    None
}

fn sh(args: &[&str]) {
    let out = Command::new(args[0]).args(&args[1..]).output().expect("run a setup command");
    assert!(out.status.success(), "{args:?} failed: {}", String::from_utf8_lossy(&out.stderr));
}

/// Two namespaces `L` (learner) and `R` (remote actors) joined by a veth pair; removed on drop.
struct Net {
    l: String,
    r: String,
    veth_l: String,
    ip_l: String,
}

impl Net {
    fn create() -> Net {
        let id = std::process::id();
        let (l, r) = (format!("erher-l-{id}"), format!("erher-r-{id}"));
        let (veth_l, veth_r) = (format!("erl{}", id % 1_000_000), format!("err{}", id % 1_000_000));
        let subnet = format!("10.213.{}", 20 + id % 200);
        let (ip_l, ip_r) = (format!("{subnet}.1"), format!("{subnet}.2"));
        let net = Net { l: l.clone(), r: r.clone(), veth_l: veth_l.clone(), ip_l: ip_l.clone() };
        sh(&["ip", "netns", "add", &l]);
        sh(&["ip", "netns", "add", &r]);
        sh(&["ip", "link", "add", &veth_l, "type", "veth", "peer", "name", &veth_r]);
        sh(&["ip", "link", "set", &veth_l, "netns", &l]);
        sh(&["ip", "link", "set", &veth_r, "netns", &r]);
        for (ns, dev, ip) in [(&l, &veth_l, &ip_l), (&r, &veth_r, &ip_r)] {
            sh(&["ip", "-n", ns, "addr", "add", &format!("{ip}/24"), "dev", dev]);
            sh(&["ip", "-n", ns, "link", "set", dev, "up"]);
            sh(&["ip", "-n", ns, "link", "set", "lo", "up"]);
        }
        net
    }

    fn endpoint(&self) -> String {
        format!("tcp/{}:{PORT}", self.ip_l)
    }

    fn link(&self, up: bool) {
        sh(&["ip", "-n", &self.l, "link", "set", &self.veth_l, if up { "up" } else { "down" }]);
    }

    /// The TCP ports that listen in namespace `ns`.
    fn listening_ports(ns: &str) -> Vec<u16> {
        let out = Command::new("ip")
            .args(["netns", "exec", ns, "cat", "/proc/net/tcp", "/proc/net/tcp6"])
            .output()
            .expect("read /proc/net/tcp");
        String::from_utf8_lossy(&out.stdout)
            .lines()
            .filter_map(|l| {
                let f: Vec<&str> = l.split_whitespace().collect();
                // sl local_address rem_address st …; st 0A is LISTEN.
                (f.len() > 3 && f[3] == "0A")
                    .then(|| f[1].rsplit(':').next().and_then(|p| u16::from_str_radix(p, 16).ok()))?
            })
            .collect()
    }
}

impl Drop for Net {
    fn drop(&mut self) {
        for ns in [&self.l, &self.r] {
            let _ = Command::new("ip").args(["netns", "del", ns]).status();
        }
    }
}

fn read_json(path: &Path) -> serde_json::Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn u64_at(v: &serde_json::Value, path: &[&str]) -> u64 {
    let mut x = v;
    for k in path {
        x = &x[*k];
    }
    x.as_u64().unwrap_or_else(|| panic!("{path:?} is not a number in {v}"))
}

/// `(produced, delivered)` of the single ledger in `dir`.
fn ledger(dir: &Path) -> (u64, u64) {
    let files: Vec<PathBuf> =
        std::fs::read_dir(dir).map(|d| d.flatten().map(|e| e.path()).collect()).unwrap_or_default();
    assert_eq!(files.len(), 1, "one actor incarnation, one ledger in {}: {files:?}", dir.display());
    let line = std::fs::read_to_string(&files[0]).expect("ledger");
    let field = |k: &str| -> u64 {
        line.split_whitespace()
            .find_map(|f| f.strip_prefix(&format!("{k}=")))
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("no {k} in {line}"))
    };
    (field("produced"), field("delivered"))
}

fn metrics_rows(run_dir: &Path) -> usize {
    std::fs::read_to_string(run_dir.join("metrics.csv")).map_or(0, |t| t.lines().count().saturating_sub(1))
}

#[test]
fn a_remote_actor_across_a_veth_pair_trains_fetch_reach_through_a_10s_outage_and_a_wrong_secret_is_refused() {
    if let Some(why) = cannot_run() {
        eprintln!("SKIPPED remote-actor namespace test: {why}");
        return;
    }
    let (learner, actor) = runtime_bins().expect("build erher-learner and erher-actor");
    let procs = ProcessGuard::new();
    let dog = Watchdog::start(LIMIT, "remote actor test", procs.killer());
    let tmp = tempfile::tempdir().expect("tempdir");
    let (run_dir, run_id) = (tmp.path().join("run"), erher_tests::unique_run_id("remote"));
    let net = Net::create();
    let logs = || {
        ["learner", "actor", "intruder"]
            .iter()
            .map(|n| format!("---- {n} ----\n{}\n", tail(&tmp.path().join(format!("{n}.out")), 30)))
            .collect::<String>()
    };
    let spawn = |name: &str, cmd: &mut Command| -> u32 {
        let out = std::fs::File::create(tmp.path().join(format!("{name}.out"))).expect("log");
        cmd.current_dir(workspace_root()).stdin(Stdio::null()).stdout(out.try_clone().expect("dup")).stderr(out);
        procs.spawn(name, cmd, false).unwrap_or_else(|e| panic!("cannot start {name}: {e}"))
    };

    // The run's secret (as deploy/launch.sh --listen makes it), and a wrong one for the same run.
    let secret = run_dir.join("remote/secret");
    std::fs::create_dir_all(secret.parent().expect("parent")).expect("mkdir");
    let wrong = tmp.path().join("wrong-secret");
    for f in [&secret, &wrong] {
        let ok = Command::new(&learner).args(["secret", "--run-id", &run_id, "--out"]).arg(f).status().expect("secret");
        assert!(ok.success());
    }
    assert_eq!(Net::listening_ports(&net.l), Vec::<u16>::new(), "a fresh namespace listens nowhere");

    // The learner in L, listening on its veth address only.
    let mut cmd = Command::new("ip");
    cmd.args(["netns", "exec", &net.l])
        .arg(&learner)
        .args(["train", "--config", "configs/fetch-reach.toml", "--run-id", &run_id, "--run-dir"])
        .arg(&run_dir)
        .args(["--listen", &net.endpoint(), "--secret"])
        .arg(&secret)
        .args(["--env-steps", "10000"])
        // 64-unit layers (the actor takes them from the run's config.toml): the test is about
        // the link, and a cheaper update is a shorter test; FetchReach still reaches 0.9.
        .args(["--set", "ddpg.hidden=64"]);
    let learner_pid = spawn("learner", &mut cmd);
    let started = Instant::now();
    while !run_dir.join("config.toml").is_file() {
        assert!(
            procs.alive(learner_pid) && started.elapsed() < Duration::from_secs(60),
            "learner did not start\n{}",
            logs()
        );
        std::thread::sleep(Duration::from_millis(100));
    }

    // The actor (and an intruder with the wrong secret) in R, each with a private /dev/shm.
    let remote_actor = |name: &str, id: &str, secret: &Path, ledger: &Path| {
        std::fs::create_dir_all(ledger).expect("ledger dir");
        let mut cmd = Command::new("ip");
        cmd.args(["netns", "exec", &net.r, "unshare", "--mount", "--propagation", "private", "sh", "-c"])
            .arg(r#"mount -t tmpfs -o size=64m erher-remote-shm /dev/shm && exec "$0" "$@""#)
            .arg(&actor)
            .args(["run", "--run-id", &run_id, "--config"])
            .arg(run_dir.join("config.toml"))
            .args(["--actor-id", id, "--connect", &net.endpoint(), "--secret"])
            .arg(secret)
            .arg("--ledger")
            .arg(ledger);
        spawn(name, &mut cmd)
    };
    let (good_ledger, bad_ledger) = (tmp.path().join("ledger-actor"), tmp.path().join("ledger-intruder"));
    let actor_pid = remote_actor("actor", "100", &secret, &good_ledger);
    let intruder_pid = remote_actor("intruder", "101", &wrong, &bad_ledger);

    // Mid-run (two epochs in), the link goes down for 10 s and comes back.
    let t = Instant::now();
    while metrics_rows(&run_dir) < 2 {
        assert!(procs.alive(learner_pid), "learner died\n{}", logs());
        assert!(t.elapsed() < Duration::from_secs(150), "no two epochs in 150 s\n{}", logs());
        std::thread::sleep(Duration::from_millis(200));
    }
    let (l_ports, r_ports) = (Net::listening_ports(&net.l), Net::listening_ports(&net.r));
    assert_eq!(l_ports, vec![PORT], "the learner listens on its endpoint only");
    assert_eq!(r_ports, Vec::<u16>::new(), "actors listen nowhere");
    let rows_before = metrics_rows(&run_dir);
    net.link(false);
    std::thread::sleep(Duration::from_secs(10));
    net.link(true);
    let rows_at_up = metrics_rows(&run_dir);

    let status = procs.wait(learner_pid, LIMIT, &|| dog.fired()).expect("learner exit");
    dog.check();
    assert!(status.success(), "learner failed: {status:?}\n{}", logs());
    for pid in [actor_pid, intruder_pid] {
        procs.signal(pid, libc::SIGTERM);
        procs.wait(pid, Duration::from_secs(30), &|| false).expect("actor exit");
    }

    // Learned, through the outage.
    let summary = read_json(&run_dir.join("summary.json"));
    let best = summary["best_eval_success"].as_f64().unwrap_or(0.0);
    assert!(best >= 0.9, "best eval success {best} < 0.9\n{}", logs());
    assert!(metrics_rows(&run_dir) > rows_at_up, "training went on after the link came back\n{}", logs());
    assert!(rows_at_up <= rows_before + 1, "the outage held training up (rows {rows_before} → {rows_at_up})");
    // The actor saw the learner go away and come back (its beacon silent for more than 2 s).
    let actor_log = std::fs::read_to_string(tmp.path().join("actor.out")).expect("actor log");
    let field = |name: &str| -> u64 {
        actor_log
            .lines()
            .rev()
            .find_map(|l| {
                l.split_once(&format!("{name}=")).and_then(|(_, r)| r.split_whitespace().next()?.parse().ok())
            })
            .unwrap_or_else(|| panic!("no {name} in the actor's `remote link` line\n{}", logs()))
    };
    assert!(field("learner_appearances") >= 2, "the outage was seen by the actor\n{}", logs());
    eprintln!("remote actor: resent {} episodes after the outage", field("resent"));

    // Nothing lost: every episode the actor counts as delivered was taken by the learner, once,
    // with no hole in the sequence (what was taken reached the trainer or was still queued).
    let transport = read_json(&run_dir.join("transport.json"));
    let (produced, delivered) = ledger(&good_ledger);
    // `taken` may exceed `delivered` by acks still on the way when the learner stopped.
    let taken = u64_at(&transport, &["remote", "taken"]);
    assert!(
        delivered <= taken && taken <= produced && taken - delivered <= 5,
        "delivered {delivered}, taken {taken}, produced {produced}: {transport}"
    );
    assert!(produced - delivered <= 8, "produced {produced}, delivered {delivered}");
    assert_eq!(u64_at(&transport, &["gaps_missing"]), 0, "{transport}");
    assert_eq!(u64_at(&transport, &["rejected"]), 0, "{transport}");
    assert_eq!(u64_at(&transport, &["incarnations"]), 1, "only the good actor got in: {transport}");
    assert_eq!(u64_at(&transport, &["received"]) + u64_at(&transport, &["remote", "queued"]), taken, "{transport}");

    // The intruder got nothing in or out, and the learner counted it.
    assert!(u64_at(&transport, &["remote", "refused_connections"]) >= 1, "{transport}");
    assert_eq!(ledger(&bad_ledger), (0, 0), "the intruder never got weights, so it made nothing");
    let intruder_log = std::fs::read_to_string(tmp.path().join("intruder.out")).expect("intruder log");
    assert!(!intruder_log.contains("first weights received"), "{intruder_log}");
    let learner_log = std::fs::read_to_string(run_dir.join("learner.log")).expect("learner.log");
    assert!(learner_log.contains("refused remote connections"), "the learner logs the refusal");
    drop(net);
}

/// The two scripts as a user runs them, on loopback (no root needed): `launch.sh --listen` with no
/// local actor makes the join folder, `actors.sh --connect --join` feeds the learner from it, and
/// FetchReach reaches its target; `actors.sh` refuses a missing or mismatched join folder.
#[test]
fn launch_listen_and_actors_sh_train_fetch_reach_over_loopback() {
    let (_learner, _actor) = runtime_bins().expect("build erher-learner and erher-actor");
    let procs = ProcessGuard::new();
    let dog = Watchdog::start(LIMIT, "launch --listen + actors.sh", procs.killer());
    let tmp = tempfile::tempdir().expect("tempdir");
    let target = erher_tests::target_dir().expect("target dir");
    let port = std::net::TcpListener::bind("127.0.0.1:0").expect("bind").local_addr().expect("addr").port();
    let endpoint = format!("tcp/127.0.0.1:{port}");
    let (run_dir, log_dir) = (tmp.path().join("run"), tmp.path().join("remote-logs"));
    let script = |name: &str, args: &[&str]| {
        let mut cmd = Command::new("bash");
        cmd.current_dir(workspace_root()).arg(format!("deploy/{name}")).args(args).env("CARGO_TARGET_DIR", &target);
        if erher_tests::debug_build() {
            cmd.arg("--debug");
        }
        cmd
    };
    let spawn = |name: &str, mut cmd: Command| -> u32 {
        let out = std::fs::File::create(tmp.path().join(format!("{name}.out"))).expect("log");
        cmd.stdin(Stdio::null()).stdout(out.try_clone().expect("dup")).stderr(out);
        procs.spawn(name, &mut cmd, true).unwrap_or_else(|e| panic!("cannot start {name}: {e}"))
    };
    let logs = || {
        ["launch", "actors"]
            .iter()
            .map(|n| format!("---- {n} ----\n{}\n", tail(&tmp.path().join(format!("{n}.out")), 30)))
            .collect::<String>()
    };

    // Bad input first: no join folder, a folder without the secret, a run id that is not the folder's.
    let (run_s, log_s) = (run_dir.to_str().expect("utf-8"), log_dir.to_str().expect("utf-8"));
    for (args, needle) in [
        (vec!["--connect", endpoint.as_str()], "--join DIR is required"),
        (vec!["--connect", endpoint.as_str(), "--join", log_s], "no secret there"),
    ] {
        let out = script("actors.sh", &args).output().expect("actors.sh");
        let err = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(needle), "{args:?}: {err}");
    }

    let launch = script(
        "launch.sh",
        &[
            "--listen",
            &endpoint,
            "--actors",
            "0",
            "--target-success",
            "0.9",
            // As in the veth test: 64-unit layers, the scripts and the link are under test.
            "--set",
            "ddpg.hidden=64",
            "--run-dir",
            run_s,
            "--no-render",
        ],
    );
    let launch_pid = spawn("launch", launch);
    let join = run_dir.join("remote");
    let t = Instant::now();
    while !join.join("config.toml").is_file() {
        assert!(procs.alive(launch_pid) && t.elapsed() < Duration::from_secs(240), "no join folder\n{}", logs());
        std::thread::sleep(Duration::from_millis(200));
    }
    use std::os::unix::fs::PermissionsExt as _;
    let mode = std::fs::metadata(join.join("secret")).expect("secret").permissions().mode() & 0o777;
    assert_eq!(mode, 0o600, "the secret is private");
    let mut names: Vec<String> = std::fs::read_dir(&join)
        .expect("join")
        .flatten()
        .map(|e| e.file_name().to_string_lossy().into_owned())
        .collect();
    names.sort();
    assert_eq!(names, ["config.toml", "run-id", "secret"], "the join folder holds what an actor host needs, no more");
    let run_id = std::fs::read_to_string(join.join("run-id")).expect("run-id").trim().to_string();

    let join_s = join.to_str().expect("utf-8");
    let out = script("actors.sh", &["--connect", &endpoint, "--join", join_s, "--run-id", "other-run"])
        .output()
        .expect("actors.sh");
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains(&format!("is for run {run_id}")));

    let actors_pid = spawn(
        "actors",
        script("actors.sh", &["--connect", &endpoint, "--join", join_s, "--actors", "1", "--log-dir", log_s]),
    );
    let status = procs.wait(launch_pid, LIMIT, &|| dog.fired()).expect("launch exit");
    dog.check();
    assert!(status.success(), "launch.sh failed: {status:?}\n{}", logs());
    procs.signal(actors_pid, libc::SIGTERM);
    let status = procs.wait(actors_pid, Duration::from_secs(60), &|| false).expect("actors.sh exit");
    assert!(status.success(), "actors.sh after SIGTERM: {status:?}\n{}", logs());

    let summary = read_json(&run_dir.join("summary.json"));
    assert_eq!(summary["stop_reason"], "target-success", "{summary}\n{}", logs());
    let transport = read_json(&run_dir.join("transport.json"));
    let (produced, delivered) = ledger(&log_dir.join("ledger"));
    let taken = u64_at(&transport, &["remote", "taken"]);
    assert!(
        delivered > 0 && delivered <= taken && taken <= produced,
        "delivered {delivered}, taken {taken}, produced {produced}"
    );
    assert!(taken - delivered <= 5, "acks missing for {} episodes: {transport}", taken - delivered);
    assert_eq!(u64_at(&transport, &["gaps_missing"]), 0, "{transport}");
    assert!(
        std::fs::read_to_string(log_dir.join("actor-100.log")).expect("actor log").contains("first weights received")
    );
}
