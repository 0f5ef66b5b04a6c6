//! Tests of the iceoryx2 transport against real shared memory. Each test uses its own run id
//! and removes the run's files at the end.

use std::sync::atomic::AtomicUsize;
use std::sync::mpsc;
use std::thread;

use super::*;
use crate::transport::Stall;
use crate::wire::tests::{sample_episode, sample_weights};

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A run id unique to this process and test, and a guard that removes its files when dropped.
struct Run {
    id: String,
}

impl Run {
    fn new() -> Run {
        let n = COUNTER.fetch_add(1, Ordering::Relaxed);
        Run { id: format!("t{}-{n}", std::process::id()) }
    }

    fn cfg(&self, task: TaskId, n_params: usize) -> IpcConfig {
        let mut c = IpcConfig::new(self.id.clone(), task, n_params);
        c.max_actors = 4;
        c
    }
}

impl Drop for Run {
    fn drop(&mut self) {
        let _ = remove_run_files(&self.id);
    }
}

fn files_of(run_id: &str) -> Vec<String> {
    fn walk(dir: &std::path::Path, prefix: &str, out: &mut Vec<String>) {
        let Ok(rd) = std::fs::read_dir(dir) else {
            return;
        };
        for e in rd.flatten() {
            let p = e.path();
            if p.is_dir() {
                walk(&p, prefix, out);
            } else if e.file_name().to_string_lossy().starts_with(prefix) {
                out.push(p.display().to_string());
            }
        }
    }
    let prefix = run_prefix(run_id).expect("valid id");
    let mut out = Vec::new();
    walk(std::path::Path::new("/dev/shm"), &prefix, &mut out);
    walk(std::path::Path::new(base_config().global.root_path().as_str()), &prefix, &mut out);
    out
}

fn thread_cpu() -> Duration {
    let mut u: libc::rusage = unsafe { std::mem::zeroed() };
    // SAFETY: `u` is a valid, writable rusage.
    let rc = unsafe { libc::getrusage(libc::RUSAGE_THREAD, &mut u) };
    assert_eq!(rc, 0);
    let tv = |t: libc::timeval| Duration::from_secs(t.tv_sec as u64) + Duration::from_micros(t.tv_usec as u64);
    tv(u.ru_utime) + tv(u.ru_stime)
}

fn drain(source: &mut IpcEpisodeSource, seqs: &mut Vec<u64>, rejected: &mut Vec<&'static str>) -> usize {
    source
        .recv(usize::MAX, &mut |r| match r {
            Ok(ep) => seqs.push(ep.meta.seq),
            Err(rej) => rejected.push(rej.error.reason()),
        })
        .expect("recv")
}

#[test]
fn run_ids_are_validated() {
    for bad in ["", "a_b", "a/b", "x y", &"a".repeat(33), "é"] {
        assert!(matches!(validate_run_id(bad), Err(TransportError::InvalidRunId { .. })), "{bad:?}");
        assert!(IpcNode::new(&IpcConfig::new(bad, TaskId::FetchPush, 10), "n").is_err());
    }
    assert_eq!(run_prefix("Run-42").expect("valid"), "erher_Run-42_");
}

#[test]
fn late_learner_gets_all_500_episodes_in_order() {
    let run = Run::new();
    let task = TaskId::FetchPush;
    let mut cfg = run.cfg(task, 10);
    cfg.send_timeout = Duration::from_millis(20);
    cfg.outbox = 1000;
    let (done_tx, done_rx) = mpsc::channel::<()>();
    let actor_cfg = cfg.clone();
    let actor = thread::spawn(move || -> Result<(usize, usize), TransportError> {
        // Ports are created on the thread that uses them.
        let node = IpcNode::new(&actor_cfg, "actor-0")?;
        let mut sink = node.episode_sink()?;
        let mut max_pending = 0;
        let mut no_learner = 0;
        for seq in 0..500 {
            let mut ep = sample_episode(task, 50, seq);
            ep.meta.seq = seq;
            let r = sink.send(&ep)?;
            max_pending = max_pending.max(r.pending);
            no_learner += usize::from(r.stall == Some(Stall::NoLearner));
            if seq < 10 {
                thread::sleep(Duration::from_millis(20));
            }
        }
        let r = sink.flush(Duration::from_secs(20))?;
        assert_eq!(r.pending, 0, "all delivered");
        let _ = done_rx.recv_timeout(Duration::from_secs(30));
        Ok((max_pending, no_learner))
    });
    // The learner appears late: the first episodes were sent before it existed.
    thread::sleep(Duration::from_millis(300));
    let node = IpcNode::new(&cfg, "learner").expect("node");
    let mut source = node.episode_source().expect("source");
    let (mut seqs, mut rejected) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(30);
    while seqs.len() < 500 && Instant::now() < deadline {
        source.wait(Duration::from_millis(100)).expect("wait");
        drain(&mut source, &mut seqs, &mut rejected);
    }
    done_tx.send(()).expect("actor alive");
    let (max_pending, no_learner) = actor.join().expect("actor thread").expect("actor ok");
    assert_eq!(seqs, (0..500).collect::<Vec<_>>());
    assert!(rejected.is_empty());
    let st = source.stats();
    assert_eq!((st.accepted, st.rejected, st.seq.missing, st.duplicates_dropped), (500, 0, 0, 0));
    assert!(max_pending >= 5 && no_learner >= 5, "episodes were kept while no learner: {max_pending} {no_learner}");
    eprintln!("late learner: max pending {max_pending}, sends that found no learner {no_learner}");
}

#[test]
fn late_weights_subscriber_gets_the_newest_at_once() {
    let run = Run::new();
    let task = TaskId::HandReach;
    let cfg = run.cfg(task, 5000);
    let learner = IpcNode::new(&cfg, "learner").expect("node");
    let mut publisher = learner.weights_publisher().expect("publisher");
    for v in 1..=3 {
        publisher.publish(&sample_weights(task, 5000, v)).expect("publish");
    }
    let actor = IpcNode::new(&cfg, "actor-1").expect("node");
    let mut sub = actor.weights_subscriber().expect("subscriber");
    publisher.tick().expect("tick");
    let t0 = Instant::now();
    let got = sub.wait_latest(Duration::from_secs(2)).expect("wait");
    let waited = t0.elapsed();
    assert_eq!(got, Some(sample_weights(task, 5000, 3)));
    assert!(waited < Duration::from_millis(100), "{waited:?}");
    assert_eq!(sub.latest().expect("latest"), None);
    // Newest wins: unread older versions are skipped.
    for v in 4..=9 {
        publisher.publish(&sample_weights(task, 5000, v)).expect("publish");
    }
    assert_eq!(sub.latest().expect("latest").map(|m| m.version), Some(9));
    // A message of the wrong size is rejected and counted, never returned.
    let mut buf = Vec::new();
    let w = sample_weights(task, 4000, 10);
    let h = wire::encode_weights_msg(&w, &mut buf).expect("encode");
    publisher.publish_raw(h, &buf).expect("raw");
    assert_eq!(sub.latest().expect("latest"), None);
    assert_eq!(sub.rejected(), 1);
    eprintln!("late weights subscriber: newest weights after {waited:?}");
}

#[test]
fn two_runs_do_not_see_each_other() {
    let (run_a, run_b) = (Run::new(), Run::new());
    let task = TaskId::FetchReach;
    let node_a = IpcNode::new(&run_a.cfg(task, 10), "a").expect("node");
    let node_b = IpcNode::new(&run_b.cfg(task, 10), "b").expect("node");
    let mut src_a = node_a.episode_source().expect("source");
    let mut src_b = node_b.episode_source().expect("source");
    let mut sink_a = node_a.episode_sink().expect("sink");
    for seq in 0..3 {
        let r = sink_a.send(&sample_episode(task, 10, seq)).expect("send");
        assert_eq!(r.pending, 0);
    }
    let (mut a, mut b, mut rej) = (Vec::new(), Vec::new(), Vec::new());
    assert!(src_a.wait(Duration::from_millis(100)).expect("wait"));
    drain(&mut src_a, &mut a, &mut rej);
    assert!(!src_b.wait(Duration::from_millis(50)).expect("wait"));
    drain(&mut src_b, &mut b, &mut rej);
    assert_eq!(a, [0, 1, 2]);
    assert!(b.is_empty() && rej.is_empty());
    assert!(!files_of(&run_a.id).is_empty());
    assert!(files_of(&run_a.id).iter().all(|f| !f.contains(&run_b.id)));
}

#[test]
fn malformed_episodes_are_rejected_and_counted() {
    let run = Run::new();
    let task = TaskId::FetchPush;
    let cfg = run.cfg(task, 10);
    let node = IpcNode::new(&cfg, "learner").expect("node");
    let mut source = node.episode_source().expect("source");
    let mut sink = node.episode_sink().expect("sink");
    let mut raw = node.raw_episode_publisher().expect("raw");
    let mut buf = Vec::new();
    let good = sample_episode(task, 50, 0);
    let h = wire::encode_episode(&good, &mut buf).expect("encode");
    sink.send(&good).expect("send");
    let mut bad = h;
    bad.magic = u32::from_le_bytes(*b"EVIL");
    assert!(raw.send_raw(bad, &buf).expect("raw"));
    let mut nan = buf.clone();
    nan[17] = f32::NAN;
    assert!(raw.send_raw(h, &nan).expect("raw"));
    let mut ep = sample_episode(task, 50, 1);
    ep.meta.seq = 1;
    sink.send(&ep).expect("send");
    let (mut seqs, mut rejected) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(5);
    while seqs.len() + rejected.len() < 4 && Instant::now() < deadline {
        source.wait(Duration::from_millis(50)).expect("wait");
        drain(&mut source, &mut seqs, &mut rejected);
    }
    assert_eq!(seqs, [0, 1]);
    rejected.sort_unstable();
    assert_eq!(rejected, ["magic", "non_finite"]);
    let st = source.stats();
    assert_eq!((st.received, st.accepted, st.rejected), (4, 2, 2));
    assert_eq!(st.rejected_by_reason.get("magic"), Some(&1));
    assert_eq!(st.rejected_by_reason.get("non_finite"), Some(&1));
    // Too large for the slice: refused at the sender.
    let big = sample_episode(task, 51, 2);
    assert!(matches!(sink.send(&big), Err(TransportError::TooLarge { .. })));
}

#[test]
fn sender_without_learner_waits_at_most_the_timeout_and_does_not_spin() {
    let run = Run::new();
    let task = TaskId::FetchPush;
    let mut cfg = run.cfg(task, 10);
    cfg.send_timeout = Duration::from_millis(300);
    let node = IpcNode::new(&cfg, "actor-0").expect("node");
    let mut sink = node.episode_sink().expect("sink");
    let (cpu0, t0) = (thread_cpu(), Instant::now());
    let r = sink.send(&sample_episode(task, 50, 0)).expect("accepted");
    let r2 = sink.flush(Duration::from_millis(200)).expect("flush");
    let (cpu, wall) = (thread_cpu() - cpu0, t0.elapsed());
    assert_eq!((r.pending, r.stall), (1, Some(Stall::NoLearner)));
    assert_eq!((r2.pending, r2.stall), (1, Some(Stall::NoLearner)));
    assert_eq!(sink.pending(), 1);
    assert!(wall >= Duration::from_millis(500) && wall < Duration::from_millis(900), "{wall:?}");
    assert!(cpu < wall / 10, "cpu {cpu:?} for wall {wall:?}");
    eprintln!("no learner: send+flush blocked {wall:?} wall, {cpu:?} thread CPU");
    // Once a learner appears, the kept episode goes out first.
    let mut source = node.episode_source().expect("source");
    let r = sink.send(&sample_episode(task, 50, 1)).expect("send");
    assert_eq!((r.delivered, r.pending, r.stall), (2, 0, None));
    let (mut seqs, mut rej) = (Vec::new(), Vec::new());
    drain(&mut source, &mut seqs, &mut rej);
    assert_eq!(seqs.len(), 2);
}

#[test]
fn stalled_learner_times_out_and_keeps_the_episode() {
    let run = Run::new();
    let task = TaskId::FetchReach;
    let mut cfg = run.cfg(task, 10);
    cfg.send_timeout = Duration::from_millis(200);
    let node = IpcNode::new(&cfg, "both").expect("node");
    let mut source = node.episode_source().expect("source");
    let mut sink = node.episode_sink().expect("sink");
    for seq in 0..EPISODE_QUEUE as u64 {
        let mut ep = sample_episode(task, 5, seq);
        ep.meta.seq = seq;
        assert_eq!(sink.send(&ep).expect("send").pending, 0);
        if seq == 0 {
            // The learner completes its half of the connection (it does so in every wait/recv);
            // before that, a full queue reads as "nobody reached".
            source.wait(Duration::ZERO).expect("wait");
        }
    }
    // The queue is full and the learner does not read: the next send gives up after the timeout.
    let (cpu0, t0) = (thread_cpu(), Instant::now());
    let mut ep = sample_episode(task, 5, 64);
    ep.meta.seq = 64;
    let r = sink.send(&ep).expect("accepted");
    let (cpu, wall) = (thread_cpu() - cpu0, t0.elapsed());
    assert_eq!((r.pending, r.stall), (1, Some(Stall::Timeout)));
    assert!(wall >= Duration::from_millis(190) && wall < Duration::from_millis(600), "{wall:?}");
    eprintln!("stalled learner: send gave up after {wall:?} wall, {cpu:?} thread CPU");
    let (mut seqs, mut rej) = (Vec::new(), Vec::new());
    drain(&mut source, &mut seqs, &mut rej);
    assert_eq!(sink.flush(Duration::from_millis(200)).expect("flush").pending, 0);
    drain(&mut source, &mut seqs, &mut rej);
    assert_eq!(seqs, (0..=64).collect::<Vec<_>>());
}

#[test]
fn dropping_everything_and_remove_run_files_leaves_nothing() {
    let run = Run::new();
    let task = TaskId::FetchReach;
    {
        let cfg = run.cfg(task, 10);
        let node = IpcNode::new(&cfg, "n").expect("node");
        let _src = node.episode_source().expect("source");
        let mut sink = node.episode_sink().expect("sink");
        let _wp = node.weights_publisher().expect("publisher");
        let _ws = node.weights_subscriber().expect("subscriber");
        sink.send(&sample_episode(task, 5, 0)).expect("send");
        assert!(!files_of(&run.id).is_empty());
        assert_eq!(node.cleanup_dead(), CleanupReport::default());
    }
    let left = files_of(&run.id);
    eprintln!("files left after drop: {left:?}");
    let removed = remove_run_files(&run.id).expect("remove");
    assert_eq!(removed, left.len());
    assert!(files_of(&run.id).is_empty());
}

#[test]
fn idle_learner_wait_does_not_spin() {
    let run = Run::new();
    let node = IpcNode::new(&run.cfg(TaskId::FetchPush, 10), "learner").expect("node");
    let mut source = node.episode_source().expect("source");
    let (cpu0, t0) = (thread_cpu(), Instant::now());
    let mut woken = 0;
    for _ in 0..4 {
        woken += usize::from(source.wait(Duration::from_millis(50)).expect("wait"));
    }
    let (cpu, wall) = (thread_cpu() - cpu0, t0.elapsed());
    assert_eq!(woken, 0);
    assert!(wall >= Duration::from_millis(195), "{wall:?}");
    assert!(cpu < wall / 10, "cpu {cpu:?} for wall {wall:?}");
    eprintln!("idle learner: 4 waits of 50 ms took {wall:?} wall, {cpu:?} thread CPU");
}

#[test]
fn restarted_learner_is_reconnected_automatically() {
    let run = Run::new();
    let task = TaskId::FetchPush;
    let mut cfg = run.cfg(task, 10);
    cfg.send_timeout = Duration::from_millis(50);
    cfg.outbox = 1000;
    let n = 400u64;
    let (done_tx, done_rx) = mpsc::channel::<()>();
    let actor_cfg = cfg.clone();
    let actor = thread::spawn(move || -> Result<(), TransportError> {
        let node = IpcNode::new(&actor_cfg, "actor-0")?;
        let mut sink = node.episode_sink()?;
        for seq in 0..n {
            let mut ep = sample_episode(task, 50, seq);
            ep.meta.seq = seq;
            sink.send(&ep)?;
            thread::sleep(Duration::from_millis(1));
        }
        sink.flush(Duration::from_secs(20))?;
        let _ = done_rx.recv_timeout(Duration::from_secs(30));
        Ok(())
    });
    let (mut first, mut second, mut rej) = (Vec::new(), Vec::new(), Vec::new());
    {
        let node = IpcNode::new(&cfg, "learner").expect("node");
        let mut source = node.episode_source().expect("source");
        let deadline = Instant::now() + Duration::from_secs(20);
        while first.len() < 100 && Instant::now() < deadline {
            source.wait(Duration::from_millis(20)).expect("wait");
            drain(&mut source, &mut first, &mut rej);
        }
    }
    thread::sleep(Duration::from_millis(50));
    let node = IpcNode::new(&cfg, "learner").expect("node");
    let mut source = node.episode_source().expect("source");
    let deadline = Instant::now() + Duration::from_secs(20);
    while second.last() != Some(&(n - 1)) && Instant::now() < deadline {
        source.wait(Duration::from_millis(20)).expect("wait");
        drain(&mut source, &mut second, &mut rej);
    }
    done_tx.send(()).expect("actor alive");
    actor.join().expect("actor thread").expect("actor ok");
    assert!(rej.is_empty());
    assert_eq!(first, (0..first.len() as u64).collect::<Vec<_>>());
    let start = second.first().copied().expect("second learner received episodes");
    assert_eq!(second, (start..n).collect::<Vec<_>>(), "contiguous after the restart");
    let lost = start - first.len() as u64;
    assert!(lost <= EPISODE_QUEUE as u64 + 1, "only the dropped learner's queue is lost: {lost}");
    eprintln!(
        "learner restart: first got {}, second got {} from seq {start}; {lost} lost with the first learner's queue",
        first.len(),
        second.len()
    );
}

/// Entry point of the child processes of the crash tests (run only by them, via
/// `ERHER_IPC_CHILD`): `actor` sends 60 episodes and sleeps; `learner` keeps its connections up
/// but never reads. Both print `READY` and wait to be killed.
#[test]
#[ignore = "child process of the crash tests"]
fn ipc_crash_child() {
    let (Ok(role), Ok(run_id)) = (std::env::var("ERHER_IPC_CHILD"), std::env::var("ERHER_IPC_RUN")) else {
        return;
    };
    let mut cfg = IpcConfig::new(run_id, TaskId::FetchReach, 10);
    cfg.max_actors = 4;
    let node = IpcNode::new(&cfg, &role).expect("node");
    let deadline = Instant::now() + Duration::from_secs(30);
    match role.as_str() {
        "actor" => {
            let mut sink = node.episode_sink().expect("sink");
            for seq in 0..60 {
                let mut ep = sample_episode(TaskId::FetchReach, 5, seq);
                ep.meta.seq = seq;
                assert_eq!(sink.send(&ep).expect("send").pending, 0);
            }
            println!("READY");
            thread::sleep(Duration::from_secs(30));
        }
        _ => {
            let mut source = node.episode_source().expect("source");
            println!("READY");
            while Instant::now() < deadline {
                source.wait(Duration::from_millis(10)).expect("wait");
                thread::sleep(Duration::from_millis(10));
            }
        }
    }
}

fn spawn_child(role: &str, run_id: &str) -> std::process::Child {
    use std::io::BufRead;
    let exe = std::env::current_exe().expect("test binary");
    let mut child = std::process::Command::new(exe)
        .args(["--ignored", "--exact", "transport::ipc::tests::ipc_crash_child", "--nocapture", "--test-threads=1"])
        .env("ERHER_IPC_CHILD", role)
        .env("ERHER_IPC_RUN", run_id)
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::null())
        .spawn()
        .expect("spawn child");
    let stdout = child.stdout.take().expect("piped");
    let mut lines = std::io::BufReader::new(stdout).lines();
    loop {
        match lines.next() {
            Some(Ok(l)) if l.trim_end().ends_with("READY") => break,
            Some(Ok(_)) => {}
            _ => panic!("child {role} ended before READY"),
        }
    }
    child
}

#[test]
fn killed_actor_episodes_arrive_and_its_node_is_cleaned_up() {
    let run = Run::new();
    let cfg = run.cfg(TaskId::FetchReach, 10);
    let node = IpcNode::new(&cfg, "learner").expect("node");
    let mut source = node.episode_source().expect("source");
    let mut child = spawn_child("actor", &run.id);
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");
    let (mut seqs, mut rej) = (Vec::new(), Vec::new());
    let deadline = Instant::now() + Duration::from_secs(5);
    while seqs.len() < 60 && Instant::now() < deadline {
        source.wait(Duration::from_millis(20)).expect("wait");
        drain(&mut source, &mut seqs, &mut rej);
    }
    assert_eq!(seqs, (0..60).collect::<Vec<_>>());
    let report = node.cleanup_dead();
    assert_eq!(report.cleaned, 1, "{report:?}");
    assert_eq!(node.cleanup_dead(), CleanupReport::default());
}

#[test]
fn killed_learner_with_a_full_queue_releases_the_actor_after_the_timeout() {
    let run = Run::new();
    let task = TaskId::FetchReach;
    let mut cfg = run.cfg(task, 10);
    cfg.send_timeout = Duration::from_millis(300);
    let mut child = spawn_child("learner", &run.id);
    let node = IpcNode::new(&cfg, "actor-0").expect("node");
    let mut sink = node.episode_sink().expect("sink");
    let mut seq = 0;
    // Fill the learner's queue (it connects within ~10 ms but never reads).
    let deadline = Instant::now() + Duration::from_secs(5);
    while seq < EPISODE_QUEUE as u64 && Instant::now() < deadline {
        let mut ep = sample_episode(task, 5, seq);
        ep.meta.seq = seq;
        let r = sink.send(&ep).expect("send");
        seq += 1;
        if r.pending > 0 {
            thread::sleep(Duration::from_millis(20));
        }
    }
    assert_eq!(sink.flush(Duration::from_secs(2)).expect("flush").pending, 0);
    child.kill().expect("SIGKILL");
    child.wait().expect("reaped");
    let t0 = Instant::now();
    let mut ep = sample_episode(task, 5, seq);
    ep.meta.seq = seq;
    let r = sink.send(&ep).expect("accepted");
    let first = t0.elapsed();
    let r0 = r;
    // Depending on when iceoryx2 notices the dead subscriber this is a give-up of the
    // backpressure handler (Timeout) or "nobody reached" (NoLearner); either way it is bounded
    // by the timeout and the episode is kept.
    assert_eq!(r.pending, 1);
    assert!(r.stall.is_some());
    assert!(first < Duration::from_millis(800), "{first:?}");
    // The timeout cleaned up the dead learner: now nobody is reached, and the episode is kept.
    let t1 = Instant::now();
    let r = sink.flush(Duration::from_millis(100)).expect("flush");
    let second = t1.elapsed();
    assert_eq!((r.pending, r.stall), (1, Some(Stall::NoLearner)));
    assert!(second < Duration::from_millis(400), "{second:?}");
    // A new learner gets it.
    let learner = IpcNode::new(&cfg, "learner").expect("node");
    let mut source = learner.episode_source().expect("source");
    assert_eq!(sink.flush(Duration::from_secs(2)).expect("flush").pending, 0);
    let (mut seqs, mut rej) = (Vec::new(), Vec::new());
    drain(&mut source, &mut seqs, &mut rej);
    assert_eq!(seqs, [seq]);
    eprintln!("killed learner: send released after {first:?} ({:?}), then 'no learner' within {second:?}", r0.stall);
}

#[test]
fn listener_timeouts_never_truncate_to_zero() {
    assert_eq!(listener_timeout(Duration::ZERO), None);
    for ns in [1, 500, 999, 1000, 1001, 1_999] {
        let t = listener_timeout(Duration::from_nanos(ns)).expect("a real wait");
        assert!(t.as_micros() >= 1 && t >= Duration::from_nanos(ns), "{ns} ns -> {t:?}");
        assert_eq!(t.subsec_nanos() % 1000, 0, "{ns} ns -> {t:?}: whole microseconds");
    }
    assert_eq!(listener_timeout(Duration::from_nanos(1_000_001)), Some(Duration::from_micros(1001)));
    assert_eq!(listener_timeout(Duration::MAX), Some(crate::transport::MAX_WAIT));
}

/// Waits of every length under a microsecond (and zero), on the real iceoryx2 source and on the
/// merged source over it, return at once instead of blocking forever. A watchdog aborts the test
/// process if one hangs (the old code did: `SO_RCVTIMEO = {0, 0}` is "no timeout").
#[test]
fn sub_microsecond_waits_return() {
    let run = Run::new();
    let cfg = run.cfg(TaskId::FetchReach, 10);
    let node = IpcNode::new(&cfg, "learner").expect("node");
    let done = Arc::new(std::sync::atomic::AtomicBool::new(false));
    let watchdog = {
        let done = done.clone();
        thread::spawn(move || {
            let start = Instant::now();
            while !done.load(Ordering::Relaxed) {
                if start.elapsed() > Duration::from_secs(20) {
                    eprintln!("sub_microsecond_waits_return: a wait blocked for 20 s");
                    std::process::abort();
                }
                thread::sleep(Duration::from_millis(10));
            }
        })
    };
    let mut source = node.episode_source().expect("source");
    let t0 = Instant::now();
    // A socket timeout is at least one kernel tick (4 ms at HZ=250): a few dozen waits each.
    for ns in [0, 1, 10, 100, 500, 999] {
        for _ in 0..30 {
            assert!(!source.wait(Duration::from_nanos(ns)).expect("wait"), "{ns} ns: nothing was sent");
        }
    }
    // The merged source (the learner with --listen) slices its wait and hands the iceoryx2
    // source every remainder down to nanoseconds before its deadline.
    let (_sink, other) =
        crate::transport::inproc::episode_channel(crate::transport::inproc::InprocConfig::new(TaskId::FetchReach));
    let mut merged = crate::transport::merge::MergedSource::new(source, other);
    for us in [1, 2, 3, 5, 7] {
        for _ in 0..30 {
            assert!(!merged.wait(Duration::from_micros(us)).expect("merged wait"));
        }
    }
    assert!(t0.elapsed() < Duration::from_secs(15), "330 waits of under 7 us took {:?}", t0.elapsed());
    done.store(true, Ordering::Relaxed);
    watchdog.join().expect("watchdog");
}
