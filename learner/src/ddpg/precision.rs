//! Which precision the DDPG update runs in: the config's `ddpg.precision` resolved against this
//! CPU, once per process, with the reason logged.
//!
//! `auto` takes bf16 where the CPU has AMX-BF16 (bf16 matmuls run on the tile unit, several times
//! the fp32 rate) or AVX512-BF16 (bf16 dot products: `erher-learner bench` measured bf16 at
//! 2-2.6x fp32 on a Zen 4 and ~6x on a Zen 5), and fp32 elsewhere: without either, bf16 runs on
//! slow reference kernels (pytorch#111456). The choice is a function of the CPU's flags alone, so
//! a run's result is a function of its config, seed and CPU kind: `auto` used to time both
//! precisions at start-up where the CPU has only AVX512-BF16, and on a loaded machine two runs of
//! one config (or a run and its resume) then took different precisions.

use std::sync::OnceLock;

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

/// Resolves `setting` for `cpu` (from its flags alone).
pub(crate) fn resolve(setting: Precision, cpu: &CpuInfo) -> PrecisionChoice {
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
            choice(ResolvedPrecision::Bf16, "auto: the CPU has AVX512-BF16 (no AMX)".into())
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
    let c = resolve(cfg.ddpg.precision, cpu);
    LOGGED.get_or_init(|| tracing::info!(precision = %c.precision, cpu = %cpu.describe(), "{}", c.reason));
    c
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
    fn auto_follows_the_cpu_flags_alone() {
        assert_eq!(resolve(Precision::Auto, &cpu(true, true)).precision, ResolvedPrecision::Bf16);
        assert_eq!(resolve(Precision::Auto, &cpu(false, false)).precision, ResolvedPrecision::Fp32);
        let avx512 = resolve(Precision::Auto, &cpu(false, true));
        assert_eq!(avx512.precision, ResolvedPrecision::Bf16);
        assert!(avx512.reason.contains("AVX512-BF16"), "{}", avx512.reason);
    }

    #[test]
    fn an_explicit_setting_wins_and_a_slow_bf16_is_said() {
        assert_eq!(resolve(Precision::Fp32, &cpu(true, true)).precision, ResolvedPrecision::Fp32);
        let c = resolve(Precision::Bf16, &cpu(false, false));
        assert_eq!(c.precision, ResolvedPrecision::Bf16);
        assert!(c.reason.contains("slower"), "{}", c.reason);
    }
}
