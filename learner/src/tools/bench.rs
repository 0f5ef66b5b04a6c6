//! `erher-learner bench`: the learner's hot paths, each beside a baseline measured in the same run.
//!
//! - the DDPG update in samples/s (batch × updates/s) for every `--batch` × `--precision` ×
//!   `--threads`, beside the same update in libtorch eager ops through tch
//!   ([`super::bench_eager`], on every machine) and in PyTorch eager from Python
//!   (`deploy/bench_ddpg.py`, fp32 or bf16 autocast, run when a Python that imports torch is
//!   found), with the ratios and the fraction of the CPU's peak (AMX for bf16, the AVX-512 or AVX2
//!   FMA units for fp32) the update's FLOPs reach;
//! - insert throughput (transitions/s through relabelling and ranking) and sample throughput
//!   (rows/s), and their share of the learner's time at the configured update ratio.
//!
//! Every table starts with the CPU model and unit, since machines of one kind differ.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use erher_common::config::{Config, HerMode, RankRule};
use erher_common::cpu::this_cpu;
use erher_common::normalizer::NormStats;
use erher_common::policy::MlpShape;
use erher_common::{Episode, TaskId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::batch::Batch;
use crate::ddpg::ResolvedPrecision;
use crate::ddpg::precision::{bench_batch, bench_ddpg};
use crate::her::replay::{ReplayBuffer, ReplayConfig};
use crate::tools::bench_eager::EagerUpdate;

/// `erher-learner bench` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Task whose dimensions to use.
    #[arg(long, default_value = "fetch-push")]
    pub(crate) task: TaskId,
    /// Batch sizes (comma-separated).
    #[arg(long, value_delimiter = ',', default_value = "256,1024,4096", value_parser = |s: &str| crate::cli::count_in(s, 1, 65_536))]
    pub(crate) batch: Vec<usize>,
    /// Precisions (comma-separated): fp32, bf16.
    #[arg(long, value_delimiter = ',', default_value = "fp32,bf16", value_parser = parse_precision)]
    pub(crate) precision: Vec<ResolvedPrecision>,
    /// Update threads (comma-separated): fp32 lanes over the batch's chunks, bf16 libtorch threads.
    #[arg(long, value_delimiter = ',', default_value = "1", value_parser = |s: &str| crate::cli::count_in(s, 1, 256))]
    pub(crate) threads: Vec<usize>,
    /// Seconds per timing repeat (3 repeats per row and side, the median is shown).
    #[arg(long, default_value_t = 2.0, value_parser = |s: &str| crate::cli::seconds_in(s, 0.01, 600.0))]
    pub(crate) seconds: f64,
    /// Python interpreter for the PyTorch baseline (default: .deps/pytorch-venv/bin/python, then python3).
    #[arg(long)]
    pub(crate) python: Option<PathBuf>,
    /// Skip the replay-buffer table.
    #[arg(long)]
    pub(crate) no_buffer: bool,
}

fn parse_precision(s: &str) -> Result<ResolvedPrecision, String> {
    match s {
        "fp32" => Ok(ResolvedPrecision::Fp32),
        "bf16" => Ok(ResolvedPrecision::Bf16),
        _ => Err(format!("`{s}`: expected fp32 or bf16")),
    }
}

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// A synthetic episode whose achieved goal drifts like a random-policy Fetch episode.
fn synthetic_episode(task: TaskId, rng: &mut ChaCha8Rng) -> Episode {
    let s = task.spec();
    let t = s.max_episode_steps;
    let mut ep = Episode::with_capacity(task, t);
    let mut ag: Vec<f32> = (0..s.goal_dim).map(|_| rng.random_range(-0.1..0.1)).collect();
    for step in 0..=t {
        ep.obs.extend((0..s.obs_dim).map(|_| rng.random_range(-1.0f32..1.0)));
        ep.ag.extend_from_slice(&ag);
        for x in &mut ag {
            *x += rng.random_range(-0.01..0.01);
        }
        if step < t {
            ep.actions.extend((0..s.act_dim).map(|_| rng.random_range(-1.0f32..1.0)));
            ep.success.push(0.0);
        }
    }
    ep.goal.extend((0..s.goal_dim).map(|_| rng.random_range(-0.15f32..0.15)));
    ep
}

/// Multiply-add FLOPs of one update per sample: target actor and critic forward; critic forward,
/// weight and input backward; actor forward, critic forward and input backward, actor weight and
/// input backward (first-layer input gradients are not computed).
pub(crate) fn update_flops_per_sample(cfg: &Config) -> f64 {
    let fwd = |shape: &MlpShape| -> (f64, f64) {
        let f: f64 = shape.0.windows(2).map(|w| 2.0 * (w[0] * w[1]) as f64).sum();
        (f, 2.0 * (shape.0[0] * shape.0[1]) as f64)
    };
    let (fa, fa1) = fwd(&cfg.actor_shape());
    let (fc, fc1) = fwd(&cfg.critic_shape());
    4.0 * fa - fa1 + 6.0 * fc - fc1
}

/// The header's peak per core: AMX for bf16 rows, the FMA units for fp32 rows, at the listed
/// clock (`cpu MHz`, on most virtual machines the base clock, so a boosting core can pass 100 %).
fn peak_line(amx: Option<f64>, fma: Option<(f64, &str)>, mhz: Option<f64>) -> String {
    let mut parts = Vec::new();
    if let Some(a) = amx {
        parts.push(format!("AMX {:.2} TFLOP/s bf16", a / 1e12));
    }
    if let Some((f, unit)) = fma {
        parts.push(format!("{unit} {:.0} GFLOP/s fp32", f / 1e9));
    }
    match mhz {
        Some(m) if !parts.is_empty() => format!("peak per core at the listed {m:.0} MHz: {}", parts.join(", ")),
        _ => "peak unknown (no clock or no FMA unit listed)".to_string(),
    }
}

/// erher's update, ready to time: learner, batch, normalizer statistics.
struct ErherUpdate {
    d: crate::ddpg::Ddpg,
    b: Batch,
    stats: (NormStats, NormStats),
    n: usize,
}

impl ErherUpdate {
    fn new(cfg: &Config, precision: ResolvedPrecision) -> Self {
        let s = cfg.task.spec();
        let mut u = ErherUpdate {
            d: bench_ddpg(cfg, precision, 7),
            b: bench_batch(cfg, cfg.batch_size(), 8),
            stats: (NormStats::identity(s.obs_dim), NormStats::identity(s.goal_dim)),
            n: 0,
        };
        tch::set_num_threads(u.d.intra_op_threads());
        for _ in 0..5 {
            u.step();
        }
        u
    }

    fn step(&mut self) {
        self.d.update(&self.b, &self.stats.0, &self.stats.1);
        self.n += 1;
        if self.n.is_multiple_of(40) {
            self.d.update_targets();
        }
    }

    /// Samples/s over `seconds` of updates.
    fn rate(&mut self, seconds: f64) -> f64 {
        // The eager baseline timed between two repeats sets libtorch's threads its own way.
        tch::set_num_threads(self.d.intra_op_threads());
        let (t0, mut k) = (Instant::now(), 0usize);
        while t0.elapsed().as_secs_f64() < seconds {
            self.step();
            k += 1;
        }
        (k * self.b.n) as f64 / t0.elapsed().as_secs_f64()
    }
}

fn find_python(explicit: Option<&Path>) -> Option<PathBuf> {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).parent()?.to_path_buf();
    let candidates: Vec<PathBuf> = match explicit {
        Some(p) => vec![p.to_path_buf()],
        None => vec![root.join(".deps/pytorch-venv/bin/python"), PathBuf::from("python3")],
    };
    candidates.into_iter().find(|p| {
        let probe = Command::new(p).env_remove("LD_LIBRARY_PATH").args(["-c", "import torch"]).output();
        probe.is_ok_and(|o| o.status.success())
    })
}

/// One repeat of PyTorch eager's samples/s for the same row, or `None` if it cannot run.
fn pytorch_samples_per_sec(
    py: &Path,
    cfg: &Config,
    precision: ResolvedPrecision,
    threads: usize,
    seconds: f64,
) -> Option<f64> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).parent()?.join("deploy/bench_ddpg.py");
    let s = cfg.task.spec();
    let d = &cfg.ddpg;
    let args = [
        ("--threads", threads.to_string()),
        ("--seconds", seconds.to_string()),
        ("--obs", s.obs_dim.to_string()),
        ("--goal", s.goal_dim.to_string()),
        ("--act", s.act_dim.to_string()),
        ("--batch", cfg.batch_size().to_string()),
        ("--hidden", d.hidden.to_string()),
        ("--layers", d.layers.to_string()),
        ("--precision", precision.to_string()),
    ];
    // The trimmed libtorch on LD_LIBRARY_PATH must not shadow the venv's full torch.
    let mut cmd = Command::new(py);
    cmd.env_remove("LD_LIBRARY_PATH").arg(&script);
    for (k, v) in &args {
        cmd.arg(k).arg(v);
    }
    let out = cmd.output().ok()?;
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
    Some(v["updates_per_sec"].as_f64()? * cfg.batch_size() as f64)
}

/// Median samples/s of one row: erher, libtorch eager (with `threads` intra-op threads, as a
/// libtorch user sets them) and PyTorch (if it runs), their repeats interleaved so that a drift in
/// the machine's speed touches every side alike.
fn row_rates(
    cfg: &Config,
    precision: ResolvedPrecision,
    threads: usize,
    seconds: f64,
    py: Option<&Path>,
) -> (f64, f64, Option<f64>) {
    let mut e = ErherUpdate::new(cfg, precision);
    tch::set_num_threads(threads as i32);
    let mut eager = EagerUpdate::new(cfg, precision);
    let (mut es, mut gs, mut ps) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..3 {
        es.push(e.rate(seconds));
        tch::set_num_threads(threads as i32);
        gs.push(eager.rate(seconds));
        if let Some(p) = py.and_then(|py| pytorch_samples_per_sec(py, cfg, precision, threads, seconds)) {
            ps.push(p);
        }
    }
    (median(es), median(gs), (!ps.is_empty()).then(|| median(ps)))
}

/// Insert throughput (transitions/s) and sample throughput (rows/s) for one mode and rule.
fn buffer_rates(task: TaskId, mode: HerMode, rule: RankRule, threshold: Option<f64>, batch: usize) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let eps: Vec<Episode> = (0..64).map(|_| synthetic_episode(task, &mut rng)).collect();
    let cfg = ReplayConfig { task, capacity: 1_000_000, mode, k: 4, rule };
    let steps = task.spec().max_episode_steps;
    let Ok(mut rb) = ReplayBuffer::new(cfg, steps) else { return (0.0, 0.0) };
    // Filled to capacity: sampling a full buffer is what a long run pays (random reads over
    // ~170 MB for FetchPush miss the caches and the TLB; a small buffer would flatter it).
    let n_insert = cfg.capacity / steps;
    let t0 = Instant::now();
    for i in 0..n_insert {
        let _ = rb.insert(&eps[i % eps.len()], threshold, &mut rng);
    }
    let insert_rate = (n_insert * steps) as f64 / t0.elapsed().as_secs_f64();
    let mut b = Batch::default();
    let n_sample = (512_000 / batch).max(10);
    let (t0, mut rows) = (Instant::now(), 0);
    for _ in 0..n_sample {
        rb.sample(batch, threshold, &mut rng, &mut b);
        rows += b.n;
    }
    // Rows actually produced: the released-code mask drops some.
    let sample_rate = rows as f64 / t0.elapsed().as_secs_f64();
    (insert_rate, sample_rate)
}

/// Runs the benchmark and prints the tables.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let task = args.task;
    let s = task.spec();
    let cpu = this_cpu();
    let mut cfg = Config { task, ..Config::default() };
    println!("erher-learner bench on {}", cpu.describe());
    println!(
        "task {} (obs {}, goal {}, act {}), {} x {} ReLU, {:.2} MFLOP per sample and update",
        task,
        s.obs_dim,
        s.goal_dim,
        s.act_dim,
        cfg.ddpg.layers,
        cfg.ddpg.hidden,
        update_flops_per_sample(&cfg) / 1e6
    );
    let py = find_python(args.python.as_deref());
    let amx_peak = cpu.amx_peak_flops_per_core();
    let fma = cpu.fma_peak_flops_per_core();
    println!(
        "\nDDPG update, samples/s = batch x updates/s (median of 3 x {:.1} s, erher, libtorch eager and PyTorch interleaved); {}",
        args.seconds,
        peak_line(amx_peak, fma, cpu.mhz)
    );
    println!(
        "{:>6} {:>9} {:>7} {:>13} {:>13} {:>9} {:>15} {:>7} {:>10} {:>8}",
        "batch",
        "precision",
        "threads",
        "erher smp/s",
        "eager smp/s",
        "vs eager",
        "pytorch smp/s",
        "ratio",
        "GFLOP/s",
        "of peak"
    );
    let flops = update_flops_per_sample(&cfg);
    for &threads in &args.threads {
        cfg.train.threads = threads;
        for &batch in &args.batch {
            for &precision in &args.precision {
                cfg.ddpg.batch_size = batch;
                let (e, g, p) = row_rates(&cfg, precision, threads, args.seconds, py.as_deref());
                let gflops = e * flops / 1e9;
                let peak = match precision {
                    ResolvedPrecision::Bf16 => amx_peak,
                    ResolvedPrecision::Fp32 => fma.map(|(p, _)| p),
                }
                .map(|p| p * threads as f64);
                let of_peak = peak.map_or_else(|| "-".to_string(), |p| format!("{:.1}%", 100.0 * gflops * 1e9 / p));
                let (ps, ratio) = match p {
                    Some(p) => (format!("{p:.0}"), format!("{:.2}x", e / p)),
                    None => ("-".to_string(), "-".to_string()),
                };
                let vs_eager = format!("{:.2}x", e / g);
                println!(
                    "{batch:>6} {precision:>9} {threads:>7} {e:>13.0} {g:>13.0} {vs_eager:>9} {ps:>15} {ratio:>7} {gflops:>10.1} {of_peak:>8}"
                );
            }
        }
    }
    if py.is_none() {
        println!(
            "(PyTorch baseline skipped: no Python that imports torch; deploy/setup-pytorch-bench.sh installs one; the libtorch eager baseline ran)"
        );
    }
    if args.no_buffer {
        return Ok(());
    }
    let batch = args.batch.first().copied().unwrap_or(256);
    cfg.ddpg.batch_size = batch;
    println!(
        "\nreplay buffer, 1e6 capacity filled, k = 4, batch {batch} (transitions/s through insert; rows/s through sample)"
    );
    println!("{:<32} {:>14} {:>14} {:>18}", "mode / rule", "insert tr/s", "sample rows/s", "share of learner");
    let cases = [
        ("insert / none", HerMode::Insert, RankRule::None, None),
        ("insert / paper 0.3", HerMode::Insert, RankRule::Paper, Some(0.3)),
        ("sample / none", HerMode::Sample, RankRule::None, None),
        ("sample / paper 0.2 (redraws)", HerMode::Sample, RankRule::Paper, Some(0.2)),
        ("sample / released-code 0.4", HerMode::Sample, RankRule::ReleasedCode, Some(0.4)),
    ];
    cfg.train.threads = 1;
    let update_rate = ErherUpdate::new(&cfg, ResolvedPrecision::Fp32).rate(args.seconds.min(1.0)) / batch as f64;
    let upd_per_ep = cfg.train.updates_per_cycle as f64 / cfg.train.episodes_per_cycle as f64;
    for (name, mode, rule, thr) in cases {
        let (ins, smp) = buffer_rates(task, mode, rule, thr, batch);
        // Per episode: insert T transitions, then upd_per_ep × (sample a batch + one update).
        let t_insert = s.max_episode_steps as f64 / ins;
        let t_sample = upd_per_ep * batch as f64 / smp;
        let t_update = upd_per_ep / update_rate.max(1e-9);
        let share = (t_insert + t_sample) / (t_insert + t_sample + t_update);
        println!("{name:<32} {ins:>14.0} {smp:>14.0} {:>17.2}%", share * 100.0);
    }
    println!(
        "\n(share = insert + sample time as a fraction of the learner's time at the default ratio, fp32, 1 thread)"
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_peak_line_names_each_unit_its_rate_and_the_clock_or_says_it_is_unknown() {
        let both = peak_line(Some(2.1504e12), Some((134.4e9, "AVX-512 FMA")), Some(2100.0));
        assert_eq!(both, "peak per core at the listed 2100 MHz: AMX 2.15 TFLOP/s bf16, AVX-512 FMA 134 GFLOP/s fp32");
        let avx2 = peak_line(None, Some((78.25e9, "AVX2 FMA")), Some(2445.4));
        assert_eq!(avx2, "peak per core at the listed 2445 MHz: AVX2 FMA 78 GFLOP/s fp32");
        assert!(peak_line(None, None, Some(2000.0)).starts_with("peak unknown"));
    }
}
