//! `erher-learner bench`: the learner's hot paths, each beside a baseline measured in the same run.
//!
//! - DDPG updates/s at batch 256 with 1 and 2 libtorch threads, beside the same update in PyTorch
//!   from Python (`deploy/bench_ddpg.py`, run when a Python that imports torch is found);
//! - insert throughput (transitions/s through relabelling and ranking) and sample throughput
//!   (rows/s), and their share of the learner's time at the configured update ratio.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use erher_common::config::{Config, HerMode, RankRule};
use erher_common::normalizer::NormStats;
use erher_common::{Episode, TaskId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::ddpg::{Ddpg, DdpgParams};
use crate::replay::{Batch, ReplayBuffer, ReplayConfig};

/// `erher-learner bench` flags.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Task whose dimensions to use.
    #[arg(long, default_value = "fetch-reach")]
    pub task: TaskId,
    /// Updates per timing repeat.
    #[arg(long, default_value_t = 200)]
    pub updates: usize,
    /// Python interpreter for the PyTorch baseline (default: .deps/pytorch-venv/bin/python, then python3).
    #[arg(long)]
    pub python: Option<PathBuf>,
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

fn rust_updates_per_sec(task: TaskId, threads: usize, updates: usize) -> f64 {
    tch::set_num_threads(threads as i32);
    let s = task.spec();
    let cfg = Config::default();
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let params = DdpgParams {
        gamma: cfg.gamma(),
        polyak: cfg.ddpg.polyak,
        action_l2: cfg.ddpg.action_l2,
        actor_lr: cfg.ddpg.actor_lr,
        critic_lr: cfg.ddpg.critic_lr,
        max_u: cfg.ddpg.max_u,
        clip: Default::default(),
    };
    let mut d = Ddpg::new(s.obs_dim, s.goal_dim, s.act_dim, cfg.ddpg.hidden, cfg.ddpg.layers, params, &mut rng);
    let n = cfg.ddpg.batch_size;
    let mut b = Batch { n, ..Batch::default() };
    b.o = (0..n * s.obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    b.o2 = (0..n * s.obs_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    b.g = (0..n * s.goal_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    b.u = (0..n * s.act_dim).map(|_| rng.random_range(-1.0..1.0)).collect();
    b.r = (0..n).map(|i| if i % 5 == 0 { 0.0 } else { -1.0 }).collect();
    let (os, gs) = (NormStats::identity(s.obs_dim), NormStats::identity(s.goal_dim));
    for _ in 0..20 {
        d.update(&b, &os, &gs);
    }
    let reps = (0..3)
        .map(|_| {
            let t0 = Instant::now();
            for i in 0..updates {
                d.update(&b, &os, &gs);
                if (i + 1) % 40 == 0 {
                    d.update_targets();
                }
            }
            updates as f64 / t0.elapsed().as_secs_f64()
        })
        .collect();
    median(reps)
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

fn python_updates_per_sec(py: &Path, task: TaskId, threads: usize, updates: usize) -> Option<f64> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).parent()?.join("deploy/bench_ddpg.py");
    let s = task.spec();
    let reps: Vec<f64> = (0..3)
        .filter_map(|_| {
            // The trimmed libtorch on LD_LIBRARY_PATH must not shadow the venv's full torch.
            let out = Command::new(py)
                .env_remove("LD_LIBRARY_PATH")
                .arg(&script)
                .args(["--threads", &threads.to_string(), "--updates", &updates.to_string()])
                .args([
                    "--obs",
                    &s.obs_dim.to_string(),
                    "--goal",
                    &s.goal_dim.to_string(),
                    "--act",
                    &s.act_dim.to_string(),
                ])
                .output()
                .ok()?;
            let v: serde_json::Value = serde_json::from_slice(&out.stdout).ok()?;
            v["updates_per_sec"].as_f64()
        })
        .collect();
    (!reps.is_empty()).then(|| median(reps))
}

/// Insert throughput (transitions/s) and sample throughput (rows/s) for one mode and rule.
fn buffer_rates(task: TaskId, mode: HerMode, rule: RankRule, threshold: Option<f64>) -> (f64, f64) {
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let eps: Vec<Episode> = (0..64).map(|_| synthetic_episode(task, &mut rng)).collect();
    let cfg = ReplayConfig { task, capacity: 1_000_000, mode, k: 4, rule };
    let steps = task.spec().max_episode_steps;
    let Ok(mut rb) = ReplayBuffer::new(cfg, steps) else { return (0.0, 0.0) };
    let n_insert = 4000;
    let t0 = Instant::now();
    for i in 0..n_insert {
        let _ = rb.insert(&eps[i % eps.len()], threshold, &mut rng);
    }
    let insert_rate = (n_insert * steps) as f64 / t0.elapsed().as_secs_f64();
    let mut b = Batch::default();
    let n_sample = 2000;
    let t0 = Instant::now();
    for _ in 0..n_sample {
        rb.sample(256, threshold, &mut rng, &mut b);
    }
    let sample_rate = (n_sample * 256) as f64 / t0.elapsed().as_secs_f64();
    (insert_rate, sample_rate)
}

/// Runs the benchmark and prints the table.
pub fn run(args: &BenchArgs) -> anyhow::Result<()> {
    let task = args.task;
    let s = task.spec();
    println!(
        "erher-learner bench: {} (obs {}, goal {}, act {}), batch 256, 3 x 256 ReLU",
        task, s.obs_dim, s.goal_dim, s.act_dim
    );
    let py = find_python(args.python.as_deref());
    println!("\nDDPG update (median of 3 x {} updates)", args.updates);
    println!("{:>8} {:>14} {:>16} {:>8}", "threads", "rust upd/s", "pytorch upd/s", "ratio");
    let mut rust_1 = 0.0;
    for threads in [1, 2] {
        let r = rust_updates_per_sec(task, threads, args.updates);
        if threads == 1 {
            rust_1 = r;
        }
        let p = py.as_deref().and_then(|py| python_updates_per_sec(py, task, threads, args.updates));
        match p {
            Some(p) => println!("{threads:>8} {r:>14.1} {p:>16.1} {:>7.2}x", r / p),
            None => println!("{threads:>8} {r:>14.1} {:>16} {:>8}", "-", "-"),
        }
    }
    if py.is_none() {
        println!(
            "(PyTorch baseline skipped: no Python that imports torch; deploy/setup-pytorch-bench.sh installs one)"
        );
    }
    println!("\nreplay buffer, 1e6 capacity, k = 4 (transitions/s through insert; rows/s through sample)");
    println!("{:<32} {:>14} {:>14} {:>18}", "mode / rule", "insert tr/s", "sample rows/s", "share @ 20 upd/ep");
    let cases = [
        ("insert / none", HerMode::Insert, RankRule::None, None),
        ("insert / paper 0.3", HerMode::Insert, RankRule::Paper, Some(0.3)),
        ("sample / none", HerMode::Sample, RankRule::None, None),
        ("sample / released-code 0.4", HerMode::Sample, RankRule::ReleasedCode, Some(0.4)),
    ];
    let cfg = Config::default();
    let upd_per_ep = cfg.train.updates_per_cycle as f64 / cfg.train.episodes_per_cycle as f64;
    for (name, mode, rule, thr) in cases {
        let (ins, smp) = buffer_rates(task, mode, rule, thr);
        // Per episode: insert T transitions, then upd_per_ep × (sample 256 + one update).
        let t_insert = s.max_episode_steps as f64 / ins;
        let t_sample = upd_per_ep * 256.0 / smp;
        let t_update = upd_per_ep / rust_1.max(1e-9);
        let share = (t_insert + t_sample) / (t_insert + t_sample + t_update);
        println!("{name:<32} {ins:>14.0} {smp:>14.0} {:>17.2}%", share * 100.0);
    }
    println!(
        "\n(share = insert + sample time as a fraction of the learner's time at the default ratio, 1 thread; target < 2%)"
    );
    Ok(())
}
