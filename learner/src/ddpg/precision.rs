//! Which precision the DDPG update runs in: the config's `ddpg.precision` resolved against this
//! CPU, once per process, with the reason logged.
//!
//! `auto` takes bf16 where the CPU has AMX-BF16 (bf16 matmuls run on the tile unit, several times
//! the fp32 rate), measures both where it has only AVX512-BF16 (bf16 dot products, faster or not
//! depending on the batch), and takes fp32 elsewhere: without either, bf16 runs on slow
//! reference kernels (pytorch#111456).

use std::sync::OnceLock;
use std::time::Instant;

use erher_common::config::{Config, Precision};
use erher_common::cpu::{CpuInfo, this_cpu};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::batch::Batch;
use crate::ddpg::{Ddpg, ResolvedPrecision};

/// A resolved precision and why it was chosen.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct PrecisionChoice {
    pub(crate) precision: ResolvedPrecision,
    pub(crate) reason: String,
}

/// Resolves `setting` for `cpu`. `measure` times the update in (fp32, bf16) on this machine (in
/// samples/s); it is called only when `auto` cannot decide from the flags alone.
pub(crate) fn resolve(setting: Precision, cpu: &CpuInfo, measure: impl FnOnce() -> (f64, f64)) -> PrecisionChoice {
    let choice = |precision, reason: String| PrecisionChoice { precision, reason };
    match setting {
        Precision::Fp32 => choice(ResolvedPrecision::Fp32, "ddpg.precision = fp32".into()),
        Precision::Bf16 if cpu.amx_bf16 || cpu.avx512_bf16 => {
            choice(ResolvedPrecision::Bf16, format!("ddpg.precision = bf16 ({})", cpu.best_unit()))
        }
        Precision::Bf16 => choice(
            ResolvedPrecision::Bf16,
            format!(
                "ddpg.precision = bf16, but this CPU has neither AMX-BF16 nor AVX512-BF16 ({}): expect it to be \
                 slower than fp32",
                cpu.best_unit()
            ),
        ),
        Precision::Auto if cpu.amx_bf16 => choice(ResolvedPrecision::Bf16, "auto: the CPU has AMX-BF16".into()),
        Precision::Auto if cpu.avx512_bf16 => {
            let (fp32, bf16) = measure();
            let pick = if bf16 > fp32 { ResolvedPrecision::Bf16 } else { ResolvedPrecision::Fp32 };
            choice(
                pick,
                format!("auto: AVX512-BF16 without AMX, measured {bf16:.0} (bf16) vs {fp32:.0} (fp32) samples/s"),
            )
        }
        Precision::Auto => {
            choice(ResolvedPrecision::Fp32, format!("auto: no AMX-BF16 or AVX512-BF16 ({})", cpu.best_unit()))
        }
    }
}

/// The precision of a run with `cfg` on this machine, logged once per process.
pub(crate) fn for_config(cfg: &Config) -> PrecisionChoice {
    static LOGGED: OnceLock<()> = OnceLock::new();
    let cpu = this_cpu();
    let c = resolve(cfg.ddpg.precision, cpu, || measure_both(cfg));
    LOGGED.get_or_init(|| tracing::info!(precision = %c.precision, cpu = %cpu.describe(), "{}", c.reason));
    c
}

/// (fp32, bf16) samples/s of the update at the run's dimensions and batch, measured once per
/// process (~1 s).
fn measure_both(cfg: &Config) -> (f64, f64) {
    static MEASURED: OnceLock<(f64, f64)> = OnceLock::new();
    *MEASURED.get_or_init(|| {
        let m = |p| samples_per_sec(cfg, p, 3, 8);
        (m(ResolvedPrecision::Fp32), m(ResolvedPrecision::Bf16))
    })
}

/// A DDPG learner with `cfg`'s networks, for benchmarks (random weights).
pub(crate) fn bench_ddpg(cfg: &Config, precision: ResolvedPrecision, seed: u64) -> Ddpg {
    Ddpg::for_config(cfg, precision, &mut ChaCha8Rng::seed_from_u64(seed))
}

/// A random batch of `n` rows with `cfg`'s dimensions (about one reward in five is 0).
pub(crate) fn bench_batch(cfg: &Config, n: usize, seed: u64) -> Batch {
    use rand::Rng;
    let s = cfg.task.spec();
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut v = |k: usize| -> Vec<f32> { (0..k).map(|_| rng.random_range(-1.0..1.0)).collect() };
    Batch {
        n,
        o: v(n * s.obs_dim),
        o2: v(n * s.obs_dim),
        g: v(n * s.goal_dim),
        u: v(n * s.act_dim),
        r: (0..n).map(|i| if i % 5 == 0 { 0.0 } else { -1.0 }).collect(),
    }
}

/// Samples/s of `timed` updates at the run's batch after `warmup` ones (targets updated
/// every `updates_per_cycle`, as in training).
pub(crate) fn samples_per_sec(cfg: &Config, precision: ResolvedPrecision, warmup: usize, timed: usize) -> f64 {
    use erher_common::normalizer::NormStats;
    let s = cfg.task.spec();
    let mut d = bench_ddpg(cfg, precision, 7);
    let b = bench_batch(cfg, cfg.batch_size(), 8);
    let (os, gs) = (NormStats::identity(s.obs_dim), NormStats::identity(s.goal_dim));
    let every = cfg.train.updates_per_cycle.max(1);
    for _ in 0..warmup {
        d.update(&b, &os, &gs);
    }
    let t0 = Instant::now();
    for i in 0..timed {
        d.update(&b, &os, &gs);
        if (i + 1) % every == 0 {
            d.update_targets();
        }
    }
    (timed * b.n) as f64 / t0.elapsed().as_secs_f64().max(1e-9)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cpu(amx: bool, avx512_bf16: bool) -> CpuInfo {
        CpuInfo {
            model: "test".into(),
            logical: 2,
            amx_bf16: amx,
            avx512_bf16,
            avx512f: true,
            avx2_fma: true,
            ..CpuInfo::default()
        }
    }

    #[test]
    fn auto_follows_the_cpu_and_measures_only_when_it_must() {
        let never = || -> (f64, f64) { panic!("must not measure") };
        assert_eq!(resolve(Precision::Auto, &cpu(true, true), never).precision, ResolvedPrecision::Bf16);
        assert_eq!(resolve(Precision::Auto, &cpu(false, false), never).precision, ResolvedPrecision::Fp32);
        assert_eq!(resolve(Precision::Auto, &cpu(false, true), || (100.0, 150.0)).precision, ResolvedPrecision::Bf16);
        let slow = resolve(Precision::Auto, &cpu(false, true), || (100.0, 90.0));
        assert_eq!(slow.precision, ResolvedPrecision::Fp32);
        assert!(slow.reason.contains("90") && slow.reason.contains("100"), "{}", slow.reason);
    }

    #[test]
    fn an_explicit_setting_wins_and_a_slow_bf16_is_said() {
        let never = || -> (f64, f64) { panic!("must not measure") };
        assert_eq!(resolve(Precision::Fp32, &cpu(true, true), never).precision, ResolvedPrecision::Fp32);
        let c = resolve(Precision::Bf16, &cpu(false, false), never);
        assert_eq!(c.precision, ResolvedPrecision::Bf16);
        assert!(c.reason.contains("slower"), "{}", c.reason);
    }
}
