//! `bench_transport` (an example of `erher-common`, run by `deploy/bench-transport.sh`): the actor/learner transport (iceoryx2, through the real
//! [`EpisodeSink`]/[`EpisodeSource`]/[`WeightsPublisher`]/[`WeightsSubscriber`]) against a Unix
//! domain socket baseline (`UnixStream::pair`) carrying the same bytes, in one run.
//!
//! ```text
//! deploy/bench-transport.sh [--episodes N] [--paced N] [--weights-rounds N] [--reps N]
//!                           [--zenoh-episodes N] [--no-zenoh]
//! ```
//!
//! For synthetic episodes (T = 50) of FetchReach, FetchPush and HandReach it prints:
//!
//! 1. burst throughput: `N` episodes from one sender thread to one receiver thread;
//! 2. paced latency p50/p99: one episode every ~1 ms, from just before `send` to the episode
//!    reaching the receiver callback (send timestamps shared through an `Arc<[AtomicU64]>`
//!    indexed by seq), for a busy-polling and a `wait()`-based iceoryx2 receiver;
//! 3. the learner-side cost of one weights broadcast (the default 3 × 256 actor) to 1, 2 and 4
//!    subscriber threads, p50 over the rounds;
//! 4. remote actors ([`zenoh`]): Zenoh between two processes — across a veth pair into a network
//!    namespace when root, else loopback TCP — against iceoryx2, FetchPush: burst episodes/s,
//!    paced latency p50/p99, weights publish cost and publish-to-actor delivery
//!    (`--zenoh-episodes N`, `--no-zenoh` to skip).
//!
//! The burst and paced measurements are repeated `--reps` times in round-robin order (iceoryx2
//! and socket alternating which goes first): burst reports the median, paced the percentiles of
//! all repetitions' samples together (the method of the transport notes, §7).
//!
//! Both sides do the same work: the socket sender encodes with [`wire::encode_episode`] and writes
//! the header and the f32 payload with `write_all`; the socket receiver reads them with
//! `read_exact` and decodes with [`wire::decode_episode`] (weights: [`wire::decode_weights`]).
//! Everything runs in one process on threads, so read the figures as ratios on this host.
//!
//! Each scenario uses its own run id `bench-<pid>-<k>`; every run's files are removed at the end,
//! on error too.

use std::error::Error;
use std::hint::black_box;
use std::io::{BufReader, Read, Write};
use std::os::unix::net::UnixStream;
use std::process::ExitCode;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::{Arc, mpsc};
use std::thread::{self, JoinHandle};
use std::time::{Duration, Instant};

use erher_common::policy::MlpShape;
use erher_common::transport::ipc::{self, IpcConfig, IpcNode};
use erher_common::transport::{EpisodeSink, EpisodeSource, TransportError, WeightsPublisher, WeightsSubscriber};
use erher_common::wire::{self, EpisodeHeader, WeightsHeader, WeightsMsg};
use erher_common::{Episode, EpisodeKind, EpisodeMeta, TaskId};

mod zenoh;

type BoxError = Box<dyn Error + Send + Sync>;
type Res<T> = Result<T, BoxError>;

const TASKS: [TaskId; 3] = [TaskId::FetchReach, TaskId::FetchPush, TaskId::HandReach];
/// Episode length of the synthetic episodes.
const STEPS: usize = 50;
/// Subscriber counts of the weights broadcast.
const SUBSCRIBERS: [usize; 3] = [1, 2, 4];
/// Pace of the latency measurement.
const PACE: Duration = Duration::from_millis(1);
/// Longest any one measurement may take before the benchmark gives up.
const PHASE_LIMIT: Duration = Duration::from_secs(120);
/// Untimed episodes sent first (connection set-up, warm caches).
const WARM_EPISODES: usize = 50;
/// Untimed paced episodes sent first.
const WARM_PACED: usize = 20;
/// Untimed weights rounds first.
const WARM_ROUNDS: u64 = 5;
/// Poll interval of a weights subscriber that found nothing.
const WEIGHTS_POLL: Duration = Duration::from_micros(50);
/// Pause between two weights rounds (after every subscriber has the previous one).
const ROUND_GAP: Duration = Duration::from_millis(1);
/// Read buffer of the socket episode receiver.
const UDS_READ_BUF: usize = 256 * 1024;

/// The actor/learner transport (iceoryx2) against a Unix-socket baseline carrying the same bytes,
/// in one run: burst throughput, paced latency, weights broadcast cost.
#[derive(Debug, Clone, clap::Parser)]
#[command(name = "bench_transport")]
struct Args {
    /// Episodes per burst-throughput measurement.
    #[arg(long, default_value_t = 20_000, value_parser = count)]
    episodes: usize,
    /// Timed episodes per paced-latency measurement, one every ~1 ms.
    #[arg(long, default_value_t = 300, value_parser = count)]
    paced: usize,
    /// Timed weights broadcasts per subscriber count.
    #[arg(long, default_value_t = 100, value_parser = count)]
    weights_rounds: usize,
    /// Repetitions of the burst and paced measurements, round-robin.
    #[arg(long, default_value_t = 3, value_parser = count)]
    reps: usize,
    /// Episodes of the Zenoh burst (and of its iceoryx2 comparison).
    #[arg(long, default_value_t = 2_000, value_parser = count)]
    zenoh_episodes: usize,
    /// Skip the Zenoh (remote actors) section.
    #[arg(long)]
    no_zenoh: bool,
    /// Internal: run as the Zenoh actor process of the Zenoh section, connecting here.
    #[arg(long, hide = true, requires_all = ["zenoh_run", "zenoh_secret"])]
    zenoh_actor: Option<String>,
    #[arg(long, hide = true)]
    zenoh_run: Option<String>,
    #[arg(long, hide = true)]
    zenoh_secret: Option<std::path::PathBuf>,
}

/// A count in 1..=10,000,000.
fn count(s: &str) -> Result<usize, String> {
    match s.parse::<usize>() {
        Ok(n) if (1..=10_000_000).contains(&n) => Ok(n),
        _ => Err(format!("expected an integer in 1..=10000000, got `{s}`")),
    }
}

fn main() -> ExitCode {
    let args = match <Args as clap::Parser>::try_parse() {
        Ok(a) => a,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    if let (Some(endpoint), Some(run_id), Some(secret)) = (&args.zenoh_actor, &args.zenoh_run, &args.zenoh_secret) {
        return match zenoh::actor_main(&args, endpoint, run_id, secret) {
            Ok(()) => ExitCode::SUCCESS,
            Err(e) => {
                eprintln!("bench_transport (zenoh actor): error: {e}");
                ExitCode::FAILURE
            }
        };
    }
    let mut runs = Runs::new();
    let result = run(&args, &mut runs);
    let cleaned = runs.cleanup();
    match (result, cleaned) {
        (Ok(()), Ok(())) => ExitCode::SUCCESS,
        (Err(e), _) | (Ok(()), Err(e)) => {
            eprintln!("bench_transport: error: {e}");
            ExitCode::FAILURE
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Run ids and their cleanup.

/// The run ids of this invocation, `bench-<pid>-<k>`; their files are removed by
/// [`Runs::cleanup`] (and on drop, should that be missed).
struct Runs {
    base: String,
    used: Vec<String>,
}

impl Runs {
    fn new() -> Runs {
        Runs { base: format!("bench-{}", std::process::id()), used: Vec::new() }
    }

    fn next(&mut self) -> Res<String> {
        let id = format!("{}-{}", self.base, self.used.len());
        ipc::validate_run_id(&id)?;
        self.used.push(id.clone());
        Ok(id)
    }

    fn cleanup(&mut self) -> Res<()> {
        let mut first_err = None;
        for id in self.used.drain(..) {
            if let Err(e) = ipc::remove_run_files(&id) {
                first_err.get_or_insert(format!("removing the files of run {id}: {e}"));
            }
        }
        first_err.map_or(Ok(()), |e| Err(e.into()))
    }
}

impl Drop for Runs {
    fn drop(&mut self) {
        if let Err(e) = self.cleanup() {
            eprintln!("bench_transport: {e}");
        }
    }
}

// ---------------------------------------------------------------------------------------------
// The report.

fn run(args: &Args, runs: &mut Runs) -> Res<()> {
    let cpus = thread::available_parallelism().map_or(0, |n| n.get());
    let load = std::fs::read_to_string("/proc/loadavg")
        .ok()
        .and_then(|s| s.split_whitespace().next().map(str::to_string))
        .unwrap_or_else(|| "?".into());
    println!(
        "bench_transport: iceoryx2 (erher transport) vs Unix domain socket (UnixStream::pair), and Zenoh (remote actors)"
    );
    println!("CPU: {}", erher_common::cpu::this_cpu().describe());
    println!(
        "one process, one thread per endpoint; {cpus} CPUs, load average {load}; run ids {}-*; T = {STEPS} steps",
        runs.base
    );
    println!("ratio = iceoryx2 advantage over UDS (> 1: iceoryx2 better): throughput iox/uds, times uds/iox");

    println!();
    println!(
        "== Burst throughput: {} episodes, 1 sender thread -> 1 receiver thread ({WARM_EPISODES} untimed first), median of {}",
        args.episodes, args.reps
    );
    println!("   iceoryx2: EpisodeSink::send -> EpisodeSource::recv, receiver busy-polls recv (spin_loop + yield)");
    println!("   UDS: write_all(header + payload) -> BufReader(256 KiB).read_exact, decode_episode, blocking");
    println!("{:<12} {:>8} {:>8} {:>14} {:>14} {:>8}", "task", "f32/ep", "KiB/ep", "iox [ep/s]", "uds [ep/s]", "ratio");
    for task in TASKS {
        let (mut iox, mut uds) = (Vec::new(), Vec::new());
        for rep in 0..args.reps {
            if rep % 2 == 1 {
                uds.push(burst_uds(task, args.episodes)?);
            }
            iox.push(burst_ipc(&runs.next()?, task, args.episodes)?);
            if rep % 2 == 0 {
                uds.push(burst_uds(task, args.episodes)?);
            }
        }
        let (iox, uds) = (median(iox), median(uds));
        let len = wire::payload_len(task, STEPS);
        println!(
            "{:<12} {:>8} {:>8.1} {:>14.0} {:>14.0} {:>8}",
            task.name(),
            len,
            (len * 4 + size_of::<EpisodeHeader>()) as f64 / 1024.0,
            iox,
            uds,
            ratio(iox / uds)
        );
    }

    println!();
    println!(
        "== Paced latency: {} x {} episodes, one every ~{} ms ({WARM_PACED} untimed first); just before send -> receiver callback",
        args.reps,
        args.paced,
        PACE.as_millis()
    );
    println!(
        "   iox poll: receiver busy-polls recv (spin_loop + yield, burns a core); iox wait: EpisodeSource::wait then recv"
    );
    println!("   UDS: receiver blocks in read_exact (the usual socket receiver); ratio = uds / iox");
    println!(
        "{:<12} {:<9} {:>10} {:>10} {:>10} {:>10} {:>9} {:>9}",
        "task", "receiver", "iox p50", "iox p99", "uds p50", "uds p99", "ratio p50", "ratio p99"
    );
    println!("{:<12} {:<9} {:>10} {:>10} {:>10} {:>10}", "", "", "[us]", "[us]", "[us]", "[us]");
    for task in TASKS {
        let (mut poll, mut wait, mut uds) = (Vec::new(), Vec::new(), Vec::new());
        for rep in 0..args.reps {
            if rep % 2 == 1 {
                uds.extend(paced_uds(task, args.paced)?);
            }
            poll.extend(paced_ipc(&runs.next()?, task, args.paced, IpcRecvMode::Poll)?);
            wait.extend(paced_ipc(&runs.next()?, task, args.paced, IpcRecvMode::Wait)?);
            if rep % 2 == 0 {
                uds.extend(paced_uds(task, args.paced)?);
            }
        }
        let (poll, wait, uds) = (percentiles(poll), percentiles(wait), percentiles(uds));
        for (mode, iox) in [("iox poll", poll), ("iox wait", wait)] {
            println!(
                "{:<12} {:<9} {:>10.1} {:>10.1} {:>10.1} {:>10.1} {:>9} {:>9}",
                task.name(),
                mode,
                us(iox.p50),
                us(iox.p99),
                us(uds.p50),
                us(uds.p99),
                ratio(uds.p50 / iox.p50),
                ratio(uds.p99 / iox.p99)
            );
        }
    }

    println!();
    println!(
        "== Weights broadcast, learner-side cost of one broadcast, p50 over {} rounds ({WARM_ROUNDS} untimed first)",
        args.weights_rounds
    );
    println!("   actor MLP (obs+goal) -> 3 x 256 -> act; every subscriber has its copy before the next round");
    println!(
        "   iox: WeightsPublisher::publish; subscribers (own node each) poll latest() every {} us",
        WEIGHTS_POLL.as_micros()
    );
    println!(
        "   UDS: encode once, write_all(header + payload) to every socket; readers block in read_exact, decode_weights"
    );
    println!(
        "{:<12} {:>5} {:>9} {:>8} {:>12} {:>12} {:>8}",
        "task", "subs", "n_params", "MiB", "iox [us]", "uds [us]", "ratio"
    );
    for task in TASKS {
        let n_params = actor_params(task);
        for subs in SUBSCRIBERS {
            let iox = percentiles(weights_ipc(&runs.next()?, task, subs, args.weights_rounds)?);
            let uds = percentiles(weights_uds(task, subs, args.weights_rounds)?);
            println!(
                "{:<12} {:>5} {:>9} {:>8.2} {:>12.1} {:>12.1} {:>8}",
                task.name(),
                subs,
                n_params,
                (wire::weights_payload_len(task, n_params) * 4) as f64 / (1024.0 * 1024.0),
                us(iox.p50),
                us(uds.p50),
                ratio(uds.p50 / iox.p50)
            );
        }
    }
    if !args.no_zenoh {
        zenoh::section(args, runs)?;
    }
    Ok(())
}

/// The median (upper middle for an even count).
fn median(mut v: Vec<f64>) -> f64 {
    v.sort_unstable_by(f64::total_cmp);
    v.get(v.len() / 2).copied().unwrap_or(f64::NAN)
}

fn us(ns: f64) -> f64 {
    ns / 1000.0
}

/// A ratio with two decimals, or three significant digits below 0.1 (a starved receiver on a
/// loaded host can be 250x slower than the baseline: 0.004, not "0.00").
fn ratio(r: f64) -> String {
    if !r.is_finite() || r >= 0.1 || r <= 0.0 {
        return format!("{r:.2}");
    }
    let decimals = (2.0 - r.log10().floor()) as usize;
    format!("{r:.decimals$}")
}

#[derive(Debug, Clone, Copy)]
struct Pct {
    p50: f64,
    p99: f64,
}

/// Nearest-rank p50 and p99 of nanosecond samples (at least 1 ns, so ratios stay finite).
fn percentiles(mut v: Vec<u64>) -> Pct {
    v.sort_unstable();
    let at = |p: f64| {
        if v.is_empty() {
            return f64::NAN;
        }
        let rank = ((p / 100.0) * v.len() as f64).ceil() as usize;
        v[rank.clamp(1, v.len()) - 1].max(1) as f64
    };
    Pct { p50: at(50.0), p99: at(99.0) }
}

// ---------------------------------------------------------------------------------------------
// Shared pieces.

/// The default actor network size of `task`: `(obs+goal) → 3 × 256 → act`.
fn actor_params(task: TaskId) -> usize {
    let s = task.spec();
    MlpShape::new(s.obs_dim + s.goal_dim, 256, 3, s.act_dim).n_params()
}

/// A valid `STEPS`-step episode of `task` with arbitrary finite values.
fn synthetic_episode(task: TaskId) -> Episode {
    let s = task.spec();
    let mut ep = Episode::with_capacity(task, STEPS);
    let value = |i: usize| (i % 97) as f32 * 0.01 - 0.5;
    ep.obs.extend((0..(STEPS + 1) * s.obs_dim).map(value));
    ep.ag.extend((0..(STEPS + 1) * s.goal_dim).map(value));
    ep.goal.extend((0..s.goal_dim).map(value));
    ep.actions.extend((0..STEPS * s.act_dim).map(value));
    ep.success.extend((0..STEPS).map(|t| if t % 7 == 0 { 1.0 } else { 0.0 }));
    ep.meta = EpisodeMeta { actor_id: 1, incarnation: 0x5eed, kind: EpisodeKind::Train, ..EpisodeMeta::default() };
    ep
}

/// A valid weights message of `task` with the default actor size.
fn synthetic_weights(task: TaskId) -> WeightsMsg {
    let s = task.spec();
    WeightsMsg {
        policy: wire::PolicySnapshot {
            params: (0..actor_params(task)).map(|i| (i % 101) as f32 * 1e-3).collect(),
            obs_mean: vec![0.1; s.obs_dim],
            obs_std: vec![1.0; s.obs_dim],
            goal_mean: vec![0.2; s.goal_dim],
            goal_std: vec![1.0; s.goal_dim],
        },
        ..WeightsMsg::empty(task)
    }
}

fn ipc_config(run_id: &str, task: TaskId) -> IpcConfig {
    let mut cfg = IpcConfig::new(run_id, task, actor_params(task));
    cfg.max_actors = 4;
    cfg.max_steps = STEPS;
    cfg.send_timeout = Duration::from_secs(2);
    cfg.outbox = 1024;
    cfg
}

/// Abort flag and deadline of one measurement, shared by its threads.
#[derive(Debug, Clone)]
struct Phase {
    abort: Arc<AtomicBool>,
    deadline: Instant,
}

impl Phase {
    fn new() -> Phase {
        Phase { abort: Arc::new(AtomicBool::new(false)), deadline: Instant::now() + PHASE_LIMIT }
    }

    /// An error if another thread failed or the phase ran out of time.
    fn check(&self, what: &str) -> Res<()> {
        if self.abort.load(Ordering::Relaxed) {
            return Err(format!("{what}: aborted (another thread of the measurement failed)").into());
        }
        if Instant::now() >= self.deadline {
            return Err(format!("{what}: gave up after {PHASE_LIMIT:?}").into());
        }
        Ok(())
    }

    /// Spawns `f` on a named thread; an error of `f` aborts the phase's other threads.
    fn spawn<T: Send + 'static>(
        &self,
        name: &str,
        f: impl FnOnce() -> Res<T> + Send + 'static,
    ) -> Res<JoinHandle<Res<T>>> {
        let abort = self.abort.clone();
        let handle = thread::Builder::new().name(name.to_string()).spawn(move || {
            let r = f();
            if r.is_err() {
                abort.store(true, Ordering::Relaxed);
            }
            r
        })?;
        Ok(handle)
    }

    /// Waits until `cond` holds, yielding.
    fn wait_for(&self, what: &str, cond: impl Fn() -> bool) -> Res<()> {
        while !cond() {
            self.check(what)?;
            std::hint::spin_loop();
            thread::yield_now();
        }
        Ok(())
    }
}

/// Joins a measurement thread; a panic becomes an error.
fn join<T>(h: JoinHandle<Res<T>>) -> Res<T> {
    let name = h.thread().name().unwrap_or("thread").to_string();
    h.join().map_err(|_| format!("{name} panicked"))?
}

/// Joins all threads and returns the first error (or the values).
fn join_all<T>(handles: Vec<JoinHandle<Res<T>>>) -> Res<Vec<T>> {
    let mut out = Vec::new();
    let mut first_err = None;
    for h in handles {
        match join(h) {
            Ok(v) => out.push(v),
            Err(e) => {
                first_err.get_or_insert(e);
            }
        }
    }
    first_err.map_or(Ok(out), Err)
}

/// Sends one episode through the sink, retrying while the outbox is full.
fn send_ipc(sink: &mut impl EpisodeSink, ep: &Episode, phase: &Phase) -> Res<()> {
    loop {
        match sink.send(ep) {
            Ok(_) => return Ok(()),
            Err(TransportError::OutboxFull { .. }) => phase.check("episode send")?,
            Err(e) => return Err(e.into()),
        }
    }
}

/// Delivers everything still in the sink's outbox.
fn flush_ipc(sink: &mut impl EpisodeSink, phase: &Phase) -> Res<()> {
    while sink.pending() > 0 {
        phase.check("episode flush")?;
        sink.flush(Duration::from_millis(100))?;
    }
    Ok(())
}

/// `[f32]` as its bytes (native endianness: both ends are on this host).
fn f32_bytes(v: &[f32]) -> &[u8] {
    // SAFETY: f32 has no padding and u8 has alignment 1; the view covers exactly `v`'s memory and
    // borrows it immutably for its lifetime.
    unsafe { std::slice::from_raw_parts(v.as_ptr().cast::<u8>(), size_of_val(v)) }
}

/// `[f32]` as mutable bytes, to read into.
fn f32_bytes_mut(v: &mut [f32]) -> &mut [u8] {
    // SAFETY: as in `f32_bytes`, borrowing `v` mutably; every bit pattern is a valid f32, so any
    // bytes written through the view leave valid values.
    unsafe { std::slice::from_raw_parts_mut(v.as_mut_ptr().cast::<u8>(), size_of_val(v)) }
}

const EPISODE_HEADER_BYTES: usize = EpisodeHeader::BYTES;
const WEIGHTS_HEADER_BYTES: usize = WeightsHeader::BYTES;

fn put_episode_header(h: &EpisodeHeader, out: &mut Vec<u8>) {
    out.extend_from_slice(&h.to_le_bytes());
}

fn get_episode_header(bytes: &[u8; EPISODE_HEADER_BYTES]) -> EpisodeHeader {
    EpisodeHeader::from_le_bytes(bytes)
}

fn put_weights_header(h: &WeightsHeader, out: &mut Vec<u8>) {
    out.extend_from_slice(&h.to_le_bytes());
}

fn get_weights_header(bytes: &[u8; WEIGHTS_HEADER_BYTES]) -> WeightsHeader {
    WeightsHeader::from_le_bytes(bytes)
}

/// The sending half of the socket episode baseline.
struct UdsEpisodeTx {
    stream: UnixStream,
    payload: Vec<f32>,
    msg: Vec<u8>,
}

impl UdsEpisodeTx {
    fn new(stream: UnixStream) -> Self {
        UdsEpisodeTx { stream, payload: Vec::new(), msg: Vec::new() }
    }

    fn send(&mut self, ep: &Episode) -> Res<()> {
        let h = wire::encode_episode(ep, &mut self.payload)?;
        self.msg.clear();
        put_episode_header(&h, &mut self.msg);
        self.msg.extend_from_slice(f32_bytes(&self.payload));
        self.stream.write_all(&self.msg)?;
        Ok(())
    }
}

/// The receiving half of the socket episode baseline.
struct UdsEpisodeRx {
    reader: BufReader<UnixStream>,
    task: TaskId,
    payload: Vec<f32>,
    scratch: Episode,
}

impl UdsEpisodeRx {
    fn new(stream: UnixStream, task: TaskId) -> Self {
        UdsEpisodeRx {
            reader: BufReader::with_capacity(UDS_READ_BUF, stream),
            task,
            payload: Vec::new(),
            scratch: Episode::with_capacity(task, STEPS),
        }
    }

    /// Blocks for the next message and decodes it.
    fn recv(&mut self) -> Res<&Episode> {
        let mut hb = [0u8; EPISODE_HEADER_BYTES];
        self.reader.read_exact(&mut hb)?;
        let h = get_episode_header(&hb);
        let len = h.payload_len as usize;
        let max = wire::payload_len(self.task, wire::MAX_STEPS as usize);
        if len > max {
            return Err(format!("socket episode of {len} f32 exceeds {max}").into());
        }
        self.payload.resize(len, 0.0);
        self.reader.read_exact(f32_bytes_mut(&mut self.payload))?;
        wire::decode_episode(&h, &self.payload, self.task, &mut self.scratch)?;
        Ok(&self.scratch)
    }
}

// ---------------------------------------------------------------------------------------------
// Burst throughput.

/// Episodes/s of `n` episodes through the iceoryx2 sink and source.
fn burst_ipc(run_id: &str, task: TaskId, n: usize) -> Res<f64> {
    let cfg = ipc_config(run_id, task);
    let phase = Phase::new();
    let total = (WARM_EPISODES + n) as u64;
    let received = Arc::new(AtomicU64::new(0));
    let (ready_tx, ready_rx) = mpsc::channel::<()>();

    let (rcfg, rphase, rcount) = (cfg.clone(), phase.clone(), received.clone());
    let rx = phase.spawn("iox-burst-rx", move || -> Res<Instant> {
        let node = IpcNode::new(&rcfg, "bench-rx")?;
        let mut source = node.episode_source()?;
        ready_tx.send(()).map_err(|_| "sender gone")?;
        let (mut got, mut rejected) = (0u64, 0u64);
        while got < total {
            let k = source.recv(64, &mut |r| match r {
                Ok(ep) => {
                    black_box(ep.obs.first());
                    got += 1;
                }
                Err(_) => rejected += 1,
            })?;
            if rejected > 0 {
                return Err(format!("{rejected} episodes rejected").into());
            }
            rcount.store(got, Ordering::Release);
            if k == 0 {
                rphase.check("iceoryx2 burst receiver")?;
                std::hint::spin_loop();
                thread::yield_now();
            }
        }
        Ok(Instant::now())
    })?;

    let (tphase, tcount) = (phase.clone(), received);
    let tx = phase.spawn("iox-burst-tx", move || -> Res<Instant> {
        let node = IpcNode::new(&cfg, "bench-tx")?;
        let mut sink = node.episode_sink()?;
        ready_rx.recv_timeout(PHASE_LIMIT).map_err(|_| "the receiver did not start")?;
        let mut ep = synthetic_episode(task);
        for seq in 0..WARM_EPISODES as u64 {
            ep.meta.seq = seq;
            send_ipc(&mut sink, &ep, &tphase)?;
        }
        flush_ipc(&mut sink, &tphase)?;
        tphase.wait_for("iceoryx2 burst warm-up", || tcount.load(Ordering::Acquire) >= WARM_EPISODES as u64)?;
        let t0 = Instant::now();
        for seq in WARM_EPISODES as u64..total {
            ep.meta.seq = seq;
            send_ipc(&mut sink, &ep, &tphase)?;
        }
        flush_ipc(&mut sink, &tphase)?;
        // Keep the sink (and its node) alive until everything is received.
        tphase.wait_for("iceoryx2 burst", || tcount.load(Ordering::Acquire) >= total)?;
        Ok(t0)
    })?;

    let (t0, t1) = (join(tx), join(rx));
    let (t0, t1) = (t0?, t1?);
    Ok(n as f64 / t1.duration_since(t0).as_secs_f64().max(1e-9))
}

/// Episodes/s of `n` episodes through a Unix stream socket pair.
fn burst_uds(task: TaskId, n: usize) -> Res<f64> {
    let (a, b) = UnixStream::pair()?;
    let phase = Phase::new();
    let total = (WARM_EPISODES + n) as u64;
    let received = Arc::new(AtomicU64::new(0));

    let rcount = received.clone();
    let rx = phase.spawn("uds-burst-rx", move || -> Res<Instant> {
        let mut rx = UdsEpisodeRx::new(b, task);
        for got in 1..=total {
            black_box(rx.recv()?.obs.first());
            rcount.store(got, Ordering::Release);
        }
        Ok(Instant::now())
    })?;

    let tphase = phase.clone();
    let tx = phase.spawn("uds-burst-tx", move || -> Res<Instant> {
        let mut tx = UdsEpisodeTx::new(a);
        let mut ep = synthetic_episode(task);
        for seq in 0..WARM_EPISODES as u64 {
            ep.meta.seq = seq;
            tx.send(&ep)?;
        }
        tphase.wait_for("socket burst warm-up", || received.load(Ordering::Acquire) >= WARM_EPISODES as u64)?;
        let t0 = Instant::now();
        for seq in WARM_EPISODES as u64..total {
            ep.meta.seq = seq;
            tx.send(&ep)?;
        }
        Ok(t0)
    })?;

    let (t0, t1) = (join(tx), join(rx));
    let (t0, t1) = (t0?, t1?);
    Ok(n as f64 / t1.duration_since(t0).as_secs_f64().max(1e-9))
}

// ---------------------------------------------------------------------------------------------
// Paced latency.

/// Send timestamps (ns since `base`) by seq, shared by the sender and the receiver.
#[derive(Clone)]
struct Stamps {
    base: Instant,
    sent: Arc<[AtomicU64]>,
}

impl Stamps {
    fn new(n: usize) -> Stamps {
        Stamps { base: Instant::now(), sent: (0..n).map(|_| AtomicU64::new(0)).collect() }
    }

    fn now(&self) -> u64 {
        u64::try_from(self.base.elapsed().as_nanos()).unwrap_or(u64::MAX)
    }

    fn mark_sent(&self, seq: u64) {
        if let Some(s) = usize::try_from(seq).ok().and_then(|i| self.sent.get(i)) {
            s.store(self.now(), Ordering::Release);
        }
    }

    /// Latency of `seq` received now, if it is a timed one (`seq >= warm`).
    fn latency(&self, seq: u64, warm: usize) -> Option<u64> {
        let now = self.now();
        let i = usize::try_from(seq).ok().filter(|&i| i >= warm)?;
        Some(now.saturating_sub(self.sent.get(i)?.load(Ordering::Acquire)))
    }
}

/// Sends `WARM_PACED + n` episodes on a ~`PACE` schedule through `send`, waiting after the warm-up
/// until the receiver has it all.
fn paced_sender(
    task: TaskId,
    n: usize,
    stamps: &Stamps,
    received: &AtomicU64,
    phase: &Phase,
    send: &mut dyn FnMut(&Episode) -> Res<()>,
) -> Res<()> {
    let mut ep = synthetic_episode(task);
    let total = (WARM_PACED + n) as u64;
    let mut next = Instant::now();
    for seq in 0..total {
        if seq == WARM_PACED as u64 {
            phase.wait_for("paced warm-up", || received.load(Ordering::Acquire) >= WARM_PACED as u64)?;
            next = Instant::now();
        }
        phase.check("paced sender")?;
        ep.meta.seq = seq;
        stamps.mark_sent(seq);
        send(&ep)?;
        next += PACE;
        let now = Instant::now();
        if next > now {
            thread::sleep(next - now);
        }
    }
    phase.wait_for("paced receiver", || received.load(Ordering::Acquire) >= total)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum IpcRecvMode {
    /// Busy-poll `recv` with `spin_loop` + `yield_now`.
    Poll,
    /// `EpisodeSource::wait`, then `recv`.
    Wait,
}

/// Latencies (ns) of `n` paced episodes through iceoryx2.
fn paced_ipc(run_id: &str, task: TaskId, n: usize, mode: IpcRecvMode) -> Res<Vec<u64>> {
    let cfg = ipc_config(run_id, task);
    let phase = Phase::new();
    let total = (WARM_PACED + n) as u64;
    let stamps = Stamps::new(WARM_PACED + n);
    let received = Arc::new(AtomicU64::new(0));
    let (ready_tx, ready_rx) = mpsc::channel::<()>();

    let (rcfg, rphase, rcount, rstamps) = (cfg.clone(), phase.clone(), received.clone(), stamps.clone());
    let rx = phase.spawn("iox-paced-rx", move || -> Res<Vec<u64>> {
        let node = IpcNode::new(&rcfg, "bench-rx")?;
        let mut source = node.episode_source()?;
        ready_tx.send(()).map_err(|_| "sender gone")?;
        let mut lat = Vec::with_capacity(n);
        let (mut got, mut rejected) = (0u64, 0u64);
        while got < total {
            if mode == IpcRecvMode::Wait {
                source.wait(Duration::from_millis(50))?;
            }
            let k = source.recv(64, &mut |r| match r {
                Ok(ep) => {
                    if let Some(l) = rstamps.latency(ep.meta.seq, WARM_PACED) {
                        lat.push(l);
                    }
                    got += 1;
                }
                Err(_) => rejected += 1,
            })?;
            if rejected > 0 {
                return Err(format!("{rejected} episodes rejected").into());
            }
            rcount.store(got, Ordering::Release);
            if k == 0 {
                rphase.check("iceoryx2 paced receiver")?;
                if mode == IpcRecvMode::Poll {
                    std::hint::spin_loop();
                    thread::yield_now();
                }
            }
        }
        Ok(lat)
    })?;

    let tphase = phase.clone();
    let tx = phase.spawn("iox-paced-tx", move || -> Res<()> {
        let node = IpcNode::new(&cfg, "bench-tx")?;
        let mut sink = node.episode_sink()?;
        ready_rx.recv_timeout(PHASE_LIMIT).map_err(|_| "the receiver did not start")?;
        let mut send = |ep: &Episode| send_ipc(&mut sink, ep, &tphase);
        paced_sender(task, n, &stamps, &received, &tphase, &mut send)
    })?;

    let (sent, lat) = (join(tx), join(rx));
    sent?;
    lat
}

/// Latencies (ns) of `n` paced episodes through a Unix stream socket pair.
fn paced_uds(task: TaskId, n: usize) -> Res<Vec<u64>> {
    let (a, b) = UnixStream::pair()?;
    let phase = Phase::new();
    let total = (WARM_PACED + n) as u64;
    let stamps = Stamps::new(WARM_PACED + n);
    let received = Arc::new(AtomicU64::new(0));

    let (rcount, rstamps) = (received.clone(), stamps.clone());
    let rx = phase.spawn("uds-paced-rx", move || -> Res<Vec<u64>> {
        let mut rx = UdsEpisodeRx::new(b, task);
        let mut lat = Vec::with_capacity(n);
        for got in 1..=total {
            let seq = rx.recv()?.meta.seq;
            if let Some(l) = rstamps.latency(seq, WARM_PACED) {
                lat.push(l);
            }
            rcount.store(got, Ordering::Release);
        }
        Ok(lat)
    })?;

    let tphase = phase.clone();
    let tx = phase.spawn("uds-paced-tx", move || -> Res<()> {
        let mut tx = UdsEpisodeTx::new(a);
        let mut send = |ep: &Episode| tx.send(ep);
        paced_sender(task, n, &stamps, &received, &tphase, &mut send)
    })?;

    let (sent, lat) = (join(tx), join(rx));
    sent?;
    lat
}

// ---------------------------------------------------------------------------------------------
// Weights broadcast.

/// Per-subscriber newest version seen, and the stop flag of the subscriber threads.
#[derive(Clone)]
struct Seen {
    versions: Arc<[AtomicU64]>,
    stop: Arc<AtomicBool>,
}

impl Seen {
    fn new(subs: usize) -> Seen {
        Seen { versions: (0..subs).map(|_| AtomicU64::new(0)).collect(), stop: Arc::new(AtomicBool::new(false)) }
    }

    fn all_have(&self, version: u64) -> bool {
        self.versions.iter().all(|v| v.load(Ordering::Acquire) >= version)
    }

    fn set(&self, k: usize, version: u64) {
        if let Some(v) = self.versions.get(k) {
            v.store(version, Ordering::Release);
        }
    }
}

/// Runs `WARM_ROUNDS + rounds` broadcasts through `publish`; returns the timed ones' costs (ns).
fn weights_rounds(
    task: TaskId,
    rounds: usize,
    seen: &Seen,
    phase: &Phase,
    publish: &mut dyn FnMut(&WeightsMsg) -> Res<()>,
) -> Res<Vec<u64>> {
    let mut msg = synthetic_weights(task);
    let mut costs = Vec::with_capacity(rounds);
    for version in 1..=WARM_ROUNDS + rounds as u64 {
        msg.version = version;
        let t0 = Instant::now();
        publish(&msg)?;
        let cost = t0.elapsed();
        if version > WARM_ROUNDS {
            costs.push(u64::try_from(cost.as_nanos()).unwrap_or(u64::MAX));
        }
        phase.wait_for("weights subscribers", || seen.all_have(version))?;
        thread::sleep(ROUND_GAP);
    }
    Ok(costs)
}

/// Learner-side publish costs (ns) of `rounds` iceoryx2 broadcasts to `subs` subscribers.
fn weights_ipc(run_id: &str, task: TaskId, subs: usize, rounds: usize) -> Res<Vec<u64>> {
    let cfg = ipc_config(run_id, task);
    let phase = Phase::new();
    let seen = Seen::new(subs);
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let mut handles = Vec::new();
    for k in 0..subs {
        let (cfg, phase2, seen, ready_tx) = (cfg.clone(), phase.clone(), seen.clone(), ready_tx.clone());
        handles.push(phase.spawn(&format!("iox-weights-sub-{k}"), move || -> Res<()> {
            let node = IpcNode::new(&cfg, &format!("bench-sub-{k}"))?;
            let mut sub = node.weights_subscriber()?;
            ready_tx.send(()).map_err(|_| "publisher gone")?;
            while !seen.stop.load(Ordering::Relaxed) {
                match sub.latest()? {
                    Some(m) => seen.set(k, m.version),
                    None => {
                        phase2.check("iceoryx2 weights subscriber")?;
                        thread::sleep(WEIGHTS_POLL);
                    }
                }
            }
            if sub.rejected() > 0 {
                return Err(format!("subscriber {k} rejected {} weights messages", sub.rejected()).into());
            }
            Ok(())
        })?);
    }
    drop(ready_tx);
    let costs = publish_ipc(&cfg, subs, rounds, &ready_rx, &seen, &phase);
    seen.stop.store(true, Ordering::Relaxed);
    if costs.is_err() {
        phase.abort.store(true, Ordering::Relaxed);
    }
    let joined = join_all(handles);
    let costs = costs?;
    joined?;
    Ok(costs)
}

/// The publishing side of [`weights_ipc`], on the calling thread.
fn publish_ipc(
    cfg: &IpcConfig,
    subs: usize,
    rounds: usize,
    ready_rx: &mpsc::Receiver<()>,
    seen: &Seen,
    phase: &Phase,
) -> Res<Vec<u64>> {
    let node = IpcNode::new(cfg, "bench-pub")?;
    let mut publisher = node.weights_publisher()?;
    for _ in 0..subs {
        ready_rx.recv_timeout(PHASE_LIMIT).map_err(|_| "a weights subscriber did not start")?;
    }
    publisher.tick()?;
    let mut publish = |m: &WeightsMsg| -> Res<()> { Ok(publisher.publish(m)?) };
    weights_rounds(cfg.task, rounds, seen, phase, &mut publish)
}

/// Learner-side costs (ns) of `rounds` broadcasts of the same bytes to `subs` sockets.
fn weights_uds(task: TaskId, subs: usize, rounds: usize) -> Res<Vec<u64>> {
    let phase = Phase::new();
    let seen = Seen::new(subs);
    let n_params = actor_params(task);
    let mut writers = Vec::new();
    let mut handles = Vec::new();
    for k in 0..subs {
        let (w, mut r) = UnixStream::pair()?;
        writers.push(w);
        let seen = seen.clone();
        handles.push(phase.spawn(&format!("uds-weights-sub-{k}"), move || -> Res<()> {
            let mut payload = Vec::new();
            let mut msg = WeightsMsg::empty(task);
            let max = wire::weights_payload_len(task, n_params);
            let mut hb = [0u8; WEIGHTS_HEADER_BYTES];
            loop {
                match r.read_exact(&mut hb) {
                    Ok(()) => {}
                    // The learner closed the socket: the measurement is over.
                    Err(e) if e.kind() == std::io::ErrorKind::UnexpectedEof => return Ok(()),
                    Err(e) => return Err(e.into()),
                }
                let h = get_weights_header(&hb);
                let len = h.payload_len as usize;
                if len > max {
                    return Err(format!("socket weights of {len} f32 exceed {max}").into());
                }
                payload.resize(len, 0.0);
                r.read_exact(f32_bytes_mut(&mut payload))?;
                wire::decode_weights(&h, &payload, task, Some(n_params), &mut msg)?;
                seen.set(k, msg.version);
            }
        })?);
    }
    let (mut buf, mut head) = (Vec::new(), Vec::with_capacity(WEIGHTS_HEADER_BYTES));
    let mut publish = |m: &WeightsMsg| -> Res<()> {
        let h = wire::encode_weights_msg(m, &mut buf)?;
        head.clear();
        put_weights_header(&h, &mut head);
        for w in &mut writers {
            w.write_all(&head)?;
            w.write_all(f32_bytes(&buf))?;
        }
        Ok(())
    };
    let costs = weights_rounds(task, rounds, &seen, &phase, &mut publish);
    if costs.is_err() {
        phase.abort.store(true, Ordering::Relaxed);
        for w in &writers {
            // Unblocks readers stuck in the middle of a message; they see an error or EOF.
            let _ = w.shutdown(std::net::Shutdown::Both);
        }
    }
    drop(writers);
    let joined = join_all(handles);
    let costs = costs?;
    joined?;
    Ok(costs)
}
