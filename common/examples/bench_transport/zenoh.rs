//! The Zenoh part of the transport benchmark: remote actors' path against iceoryx2, in the same
//! run, for FetchPush episodes and weights.
//!
//! The learner side runs here; the actor side is this binary again (`--zenoh-actor`, hidden), in a
//! network namespace behind a veth pair when run as root (the remote-actor path as on two
//! machines, minus the wire), else on loopback TCP (said in the output). Both are the real
//! [`ZenohEpisodeSink`]/[`ZenohEpisodeSource`]/weights endpoints with authentication,
//! acknowledgements and the in-order gate. Latencies use CLOCK_MONOTONIC, which both processes
//! share (one host): the actor writes its send time into the episode's `policy_version`, and
//! prints the time each weights version arrived.

use std::io::{BufRead, BufReader, Write};
use std::path::Path;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use erher_common::TaskId;
use erher_common::transport::zenoh::{Endpoint, Secret, ZenohConfig, ZenohNode};
use erher_common::transport::{EpisodeSink, EpisodeSource, WeightsPublisher, WeightsSubscriber};

use super::{
    Args, IpcRecvMode, PHASE_LIMIT, Res, Runs, STEPS, WARM_EPISODES, WARM_PACED, WARM_ROUNDS, actor_params, burst_ipc,
    paced_ipc, percentiles, synthetic_episode, synthetic_weights, us, weights_ipc,
};

const TASK: TaskId = TaskId::FetchPush;

/// CLOCK_MONOTONIC in ns (the same clock in every process and network namespace of a host).
fn mono_ns() -> u64 {
    let mut ts = libc::timespec { tv_sec: 0, tv_nsec: 0 };
    // SAFETY: `ts` is a valid, writable timespec.
    unsafe { libc::clock_gettime(libc::CLOCK_MONOTONIC, &mut ts) };
    (ts.tv_sec as u64) * 1_000_000_000 + ts.tv_nsec as u64
}

/// A network namespace with a veth pair to this one; removed on drop.
struct Veth {
    ns: String,
    ip_here: String,
}

impl Veth {
    fn create() -> Res<Veth> {
        let id = std::process::id();
        let ns = format!("erher-bench-{id}");
        let (here, there) = (format!("ebh{}", id % 1_000_000), format!("ebt{}", id % 1_000_000));
        let subnet = format!("10.214.{}", 20 + id % 200);
        let v = Veth { ns: ns.clone(), ip_here: format!("{subnet}.1") };
        let run = |args: &[&str]| -> Res<()> {
            let out = Command::new("ip").args(args).output()?;
            if !out.status.success() {
                return Err(format!("ip {args:?}: {}", String::from_utf8_lossy(&out.stderr).trim()).into());
            }
            Ok(())
        };
        run(&["netns", "add", &ns])?;
        run(&["link", "add", &here, "type", "veth", "peer", "name", &there])?;
        run(&["link", "set", &there, "netns", &ns])?;
        run(&["addr", "add", &format!("{}/24", v.ip_here), "dev", &here])?;
        run(&["link", "set", &here, "up"])?;
        run(&["-n", &ns, "addr", "add", &format!("{subnet}.2/24"), "dev", &there])?;
        run(&["-n", &ns, "link", "set", &there, "up"])?;
        run(&["-n", &ns, "link", "set", "lo", "up"])?;
        Ok(v)
    }
}

impl Drop for Veth {
    fn drop(&mut self) {
        // Deleting the namespace deletes the veth pair with it.
        let _ = Command::new("ip").args(["netns", "del", &self.ns]).status();
    }
}

fn is_root() -> bool {
    // SAFETY: geteuid has no preconditions.
    unsafe { libc::geteuid() == 0 }
}

fn free_port(ip: &str) -> Res<u16> {
    Ok(std::net::TcpListener::bind((ip, 0))?.local_addr()?.port())
}

fn zenoh_config(run_id: &str, endpoint: &Endpoint, secret: Secret, outbox: usize) -> ZenohConfig {
    let mut c = ZenohConfig::new(run_id, TASK, actor_params(TASK), endpoint.clone(), secret);
    c.outbox = outbox;
    c.send_timeout = Duration::from_secs(2);
    c
}

/// What one Zenoh run measured.
struct Measured {
    burst: f64,
    paced: Vec<u64>,
    publish: Vec<u64>,
    delivery: Vec<u64>,
}

/// The section: Zenoh (two processes) and iceoryx2 (the same measurements), FetchPush.
pub fn section(args: &Args, runs: &mut Runs) -> Res<()> {
    let veth = if is_root() { Some(Veth::create()?) } else { None };
    let ip = veth.as_ref().map_or("127.0.0.1", |v| v.ip_here.as_str()).to_string();
    let path = match &veth {
        Some(v) => format!("veth pair into network namespace {} (two processes)", v.ns),
        None => "loopback TCP (not root: no network namespace), two processes".to_string(),
    };
    let n = args.zenoh_episodes;
    println!();
    println!(
        "== Remote actors: Zenoh over {path} vs iceoryx2 (one process, threads), {}, T = {STEPS}, same run",
        TASK.name()
    );
    println!(
        "   zenoh: authenticated frames, acks, in-order gate; burst {n} episodes ({WARM_EPISODES} untimed first), paced {} one per ~1 ms, weights {} rounds",
        args.paced, args.weights_rounds
    );
    let z = zenoh_run(args, runs, &ip, veth.as_ref().map(|v| v.ns.as_str()))?;
    let iox_burst = burst_ipc(&runs.next()?, TASK, n)?;
    let iox_paced = percentiles(paced_ipc(&runs.next()?, TASK, args.paced, IpcRecvMode::Wait)?);
    let iox_publish = percentiles(weights_ipc(&runs.next()?, TASK, 1, args.weights_rounds)?);
    let (zp, zpub, zdel) = (percentiles(z.paced), percentiles(z.publish), percentiles(z.delivery));
    println!("{:<44} {:>12} {:>12} {:>10}", "", "zenoh", "iceoryx2", "iox/zenoh");
    println!(
        "{:<44} {:>12.0} {:>12.0} {:>10.2}",
        "burst throughput [episodes/s]",
        z.burst,
        iox_burst,
        iox_burst / z.burst
    );
    for (what, zv, iv) in [
        ("paced latency p50 [us] (iox: wait receiver)", zp.p50, iox_paced.p50),
        ("paced latency p99 [us]", zp.p99, iox_paced.p99),
    ] {
        println!("{:<44} {:>12.1} {:>12.1} {:>10.2}", what, us(zv), us(iv), zv / iv);
    }
    println!(
        "{:<44} {:>12.1} {:>12.1} {:>10.2}",
        "weights publish cost p50 [us], 1 actor",
        us(zpub.p50),
        us(iox_publish.p50),
        zpub.p50 / iox_publish.p50
    );
    println!("{:<44} {:>12.1} {:>12}", "weights publish → actor has it, p50 [us]", us(zdel.p50), "–");
    println!("{:<44} {:>12.1} {:>12}", "weights publish → actor has it, p99 [us]", us(zdel.p99), "–");
    Ok(())
}

fn zenoh_run(args: &Args, runs: &mut Runs, ip: &str, ns: Option<&str>) -> Res<Measured> {
    let run_id = runs.next()?;
    let dir = tempfile::tempdir()?;
    let secret_file = dir.path().join("secret");
    let secret = Secret::generate(&run_id)?;
    secret.save(&secret_file)?;
    let endpoint = Endpoint::parse(&format!("tcp/{ip}:{}", free_port(ip)?))?;
    let cfg = zenoh_config(&run_id, &endpoint, secret, 1);
    let node = ZenohNode::listen(&cfg, &dir.path().join("users"))?;
    let mut source = node.episode_source()?;
    let mut publisher = node.weights_publisher(1)?;

    let exe = std::env::current_exe()?;
    let mut cmd = match ns {
        Some(ns) => {
            let mut c = Command::new("ip");
            c.args(["netns", "exec", ns]).arg(&exe);
            c
        }
        None => Command::new(&exe),
    };
    cmd.args(["--zenoh-actor", endpoint.as_str(), "--zenoh-run", &run_id, "--zenoh-secret"])
        .arg(&secret_file)
        .args([
            "--zenoh-episodes",
            &args.zenoh_episodes.to_string(),
            "--paced",
            &args.paced.to_string(),
            "--weights-rounds",
            &args.weights_rounds.to_string(),
        ])
        .stdin(Stdio::null())
        .stdout(Stdio::piped());
    let mut child = cmd.spawn()?;
    let stdout = child.stdout.take().ok_or("no child stdout")?;
    let (tx, rx) = mpsc::channel::<(u64, u64)>();
    let reader = std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            let f: Vec<&str> = line.split_whitespace().collect();
            if let ["w", v, t] = f.as_slice()
                && let (Ok(v), Ok(t)) = (v.parse(), t.parse())
            {
                let _ = tx.send((v, t));
            }
        }
    });
    let measured = learner_side(args, &mut source, &mut publisher, &rx);
    let status = child.wait()?;
    let _ = reader.join();
    let m = measured?;
    if !status.success() {
        return Err(format!("the zenoh actor process failed ({status})").into());
    }
    Ok(m)
}

fn learner_side(
    args: &Args,
    source: &mut impl EpisodeSource,
    publisher: &mut impl WeightsPublisher,
    weights_seen: &mpsc::Receiver<(u64, u64)>,
) -> Res<Measured> {
    let deadline = Instant::now() + PHASE_LIMIT;
    let (burst_n, paced_n) = ((WARM_EPISODES + args.zenoh_episodes) as u64, (WARM_PACED + args.paced) as u64);
    let (mut got, mut rejected) = (0u64, 0u64);
    let (mut t_first, mut t_last) = (None, Instant::now());
    let mut paced = Vec::with_capacity(args.paced);
    while got < burst_n + paced_n {
        if Instant::now() > deadline {
            return Err(format!("zenoh episodes: {got} of {} after {PHASE_LIMIT:?}", burst_n + paced_n).into());
        }
        publisher.tick()?;
        source.wait(Duration::from_millis(5))?;
        source.recv(256, &mut |r| match r {
            Ok(ep) => {
                let seq = ep.meta.seq;
                if seq == WARM_EPISODES as u64 {
                    t_first = Some(Instant::now());
                }
                if seq + 1 == burst_n {
                    t_last = Instant::now();
                }
                if seq >= burst_n + WARM_PACED as u64 {
                    paced.push(mono_ns().saturating_sub(ep.meta.policy_version));
                }
                got += 1;
            }
            Err(_) => rejected += 1,
        })?;
        if rejected > 0 {
            return Err(format!("{rejected} zenoh episodes rejected").into());
        }
    }
    let t_first = t_first.ok_or("the first timed burst episode never arrived")?;
    let burst = (args.zenoh_episodes as f64 - 1.0) / t_last.duration_since(t_first).as_secs_f64().max(1e-9);

    let mut msg = synthetic_weights(TASK);
    let (mut publish, mut delivery) = (Vec::new(), Vec::new());
    for version in 1..=WARM_ROUNDS + args.weights_rounds as u64 {
        msg.version = version;
        let t0 = mono_ns();
        publisher.publish(&msg)?;
        let cost = mono_ns() - t0;
        let (v, t) = loop {
            let r = weights_seen
                .recv_timeout(Duration::from_secs(30))
                .map_err(|_| format!("weights {version} never arrived"))?;
            if r.0 == version {
                break r;
            }
        };
        if v > WARM_ROUNDS {
            publish.push(cost);
            delivery.push(t.saturating_sub(t0));
        }
        std::thread::sleep(Duration::from_millis(1));
    }
    Ok(Measured { burst, paced, publish, delivery })
}

/// The actor process (`--zenoh-actor ENDPOINT`): burst, paced, then report weights arrivals.
pub fn actor_main(args: &Args, endpoint: &str, run_id: &str, secret_file: &Path) -> Res<()> {
    let endpoint = Endpoint::parse(endpoint)?;
    let secret = Secret::load(secret_file, run_id)?;
    let total = WARM_EPISODES + args.zenoh_episodes + WARM_PACED + args.paced;
    let cfg = zenoh_config(run_id, &endpoint, secret, total);
    let node = ZenohNode::connect(&cfg)?;
    let mut sink = node.episode_sink()?;
    let mut weights = node.weights_subscriber()?;
    let deadline = Instant::now() + PHASE_LIMIT;
    while !sink.learner_present() {
        if Instant::now() > deadline {
            return Err("no learner beacon".into());
        }
        sink.flush(Duration::from_millis(20))?;
    }
    let flush_all = |sink: &mut erher_common::transport::zenoh::ZenohEpisodeSink| -> Res<()> {
        while sink.pending() > 0 {
            if Instant::now() > deadline {
                return Err("episodes not acknowledged in time".into());
            }
            sink.flush(Duration::from_millis(100))?;
        }
        Ok(())
    };
    let mut ep = synthetic_episode(TASK);
    let mut seq = 0u64;
    for (count, paced) in [(WARM_EPISODES, false), (args.zenoh_episodes, false), (WARM_PACED + args.paced, true)] {
        for _ in 0..count {
            ep.meta.seq = seq;
            ep.meta.policy_version = mono_ns();
            sink.send(&ep)?;
            seq += 1;
            if paced {
                std::thread::sleep(Duration::from_millis(1));
            }
        }
        flush_all(&mut sink)?;
    }
    let last = WARM_ROUNDS + args.weights_rounds as u64;
    let mut out = std::io::stdout().lock();
    loop {
        if Instant::now() > deadline {
            return Err("weights rounds did not finish".into());
        }
        if let Some(w) = weights.wait_latest(Duration::from_millis(100))? {
            writeln!(out, "w {} {}", w.version, mono_ns())?;
            out.flush()?;
            if w.version >= last {
                return Ok(());
            }
        }
    }
}
