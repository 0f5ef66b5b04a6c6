//! Calibration of the ranking threshold: the distribution of d(g', g) for HER's future goals
//! under the initial, mostly random policy, as the paper computes Table I's "distance range".
//!
//! Episodes are run with a fresh [`Trainer`]'s initial actor and the baselines exploration noise
//! (as in [`crate::loops::serial`]); at every time step, k future goals are proposed exactly as the
//! insert path of the replay buffer does (t' uniform in t+1..=T) and `‖ag[t'] − g‖` is recorded.
//! Quantiles are exact (linear interpolation between order statistics, numpy's default).

use std::fmt::Write as _;
use std::path::PathBuf;

use erher_actor::env::EnvError;
use erher_actor::rollout::{Explore, Scratch, run_episode};
use erher_actor::tasks;
use erher_common::config::{Config, ConfigError};
use erher_common::goal::goal_distance;
use erher_common::policy::PolicyError;
use erher_common::{Episode, TaskId};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::her::ranking::RankStats;
use crate::trainer::{Trainer, TrainerError};

/// Errors of a calibration run.
#[derive(Debug, thiserror::Error)]
pub enum CalibrateError {
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Trainer(#[from] TrainerError),
    #[error(transparent)]
    Policy(#[from] PolicyError),
    #[error(transparent)]
    Config(#[from] ConfigError),
    #[error("{0}")]
    Invalid(String),
}

/// `erher-learner calibrate`.
#[derive(Debug, Clone, clap::Args)]
pub struct CalibrateArgs {
    /// Task: fetch-reach, fetch-push, fetch-pick-and-place, fetch-slide, hand-reach (or gym ids).
    #[arg(long)]
    pub(crate) task: TaskId,
    /// Episodes of the initial policy to run.
    #[arg(long, default_value_t = 300, value_parser = |s: &str| crate::cli::count_in(s, 1, 1_000_000))]
    pub(crate) episodes: usize,
    /// Seed of the initial actor, the env resets and the goal proposals.
    #[arg(long, default_value_t = 0)]
    pub(crate) seed: u64,
    /// Future goals proposed per time step (HER's k).
    #[arg(long, default_value_t = 4, value_parser = |s: &str| crate::cli::count_in(s, 1, 16))]
    pub(crate) k: usize,
    /// TOML config for the exploration noise and network (default: the built-in defaults).
    #[arg(long)]
    pub(crate) config: Option<PathBuf>,
    /// Print JSON instead of text.
    #[arg(long)]
    pub(crate) json: bool,
}

/// The paper's Table I row for a task.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub(crate) struct PaperRow {
    /// gym id the paper used (v1 / v0 tasks).
    pub(crate) paper_task: &'static str,
    /// The distance range in the paper's negative convention.
    pub(crate) range: [f64; 2],
    /// Tested thresholds, as distances (the paper writes them negated).
    pub(crate) tested: Vec<f64>,
    /// The best threshold (bold in Table I), as a distance.
    pub(crate) best: Option<f64>,
}

/// Table I of the paper; FetchSlide has no row.
pub(crate) fn paper_row(task: TaskId) -> Option<PaperRow> {
    let (paper_task, lo, tested): (&'static str, f64, &[f64]) = match task {
        TaskId::FetchReach => ("FetchReach-v1", -0.43, &[0.3, 0.2, 0.1]),
        TaskId::FetchPush => ("FetchPush-v1", -0.35, &[0.3, 0.2, 0.1]),
        TaskId::FetchPickAndPlace => ("FetchPickAndPlace-v1", -0.75, &[0.5, 0.4, 0.3]),
        TaskId::HandReach => ("HandReach-v0", -0.18, &[0.15, 0.1, 0.05]),
        TaskId::FetchSlide => return None,
    };
    Some(PaperRow { paper_task, range: [lo, 0.0], tested: tested.to_vec(), best: task.spec().paper_threshold })
}

/// A suggested threshold: keeping `d < threshold` keeps `kept` of the proposals.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub(crate) struct Suggestion {
    /// The target share of proposals to keep.
    pub(crate) keep: f64,
    pub(crate) threshold: f64,
    /// The share actually kept by `d < threshold` on the recorded distances.
    pub(crate) kept: f64,
}

/// Quantiles of d(g', g).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub(crate) struct Quantiles {
    pub(crate) p5: f64,
    pub(crate) p25: f64,
    pub(crate) p50: f64,
    pub(crate) p75: f64,
    pub(crate) p95: f64,
    pub(crate) p99: f64,
}

/// What a calibration found.
#[derive(Debug, Clone, Serialize, PartialEq)]
pub(crate) struct Calibration {
    pub(crate) task: String,
    pub(crate) gym_id: String,
    pub(crate) episodes: usize,
    pub(crate) k: usize,
    pub(crate) seed: u64,
    pub(crate) random_eps: f64,
    pub(crate) noise_eps: f64,
    pub(crate) proposals: usize,
    pub(crate) min: f64,
    pub(crate) max: f64,
    pub(crate) mean: f64,
    /// `[−max, −min]`: the range in the paper's convention (scores −d, 0 is perfect).
    pub(crate) paper_convention_range: [f64; 2],
    pub(crate) quantiles: Quantiles,
    pub(crate) suggested: Vec<Suggestion>,
    /// Share of proposals that Table I's best threshold would keep.
    pub(crate) paper_best_keeps: Option<f64>,
    pub(crate) paper: Option<PaperRow>,
    /// The recorded distances binned as the ranker's statistics ([`RankStats`]), 0.01 wide.
    #[serde(skip)]
    pub(crate) stats: RankStats,
}

/// The `q`-quantile of sorted values, linear between order statistics.
pub(crate) fn quantile(sorted: &[f64], q: f64) -> f64 {
    if sorted.is_empty() {
        return f64::NAN;
    }
    let pos = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    sorted[lo] + (sorted[hi] - sorted[lo]) * (pos - lo as f64)
}

fn kept_share(sorted: &[f64], threshold: f64) -> f64 {
    sorted.partition_point(|&d| d < threshold) as f64 / sorted.len().max(1) as f64
}

/// Summarizes recorded distances.
pub(crate) fn summarize(
    mut d: Vec<f64>,
    task: TaskId,
    episodes: usize,
    k: usize,
    seed: u64,
    cfg: &Config,
) -> Calibration {
    d.sort_by(f64::total_cmp);
    let mut stats = RankStats::default();
    for &x in &d {
        stats.record(x, true);
    }
    let q = |p: f64| quantile(&d, p);
    let (min, max) = (d.first().copied().unwrap_or(f64::NAN), d.last().copied().unwrap_or(f64::NAN));
    let suggested = [0.95, 0.75, 0.5]
        .into_iter()
        .map(|keep| {
            let threshold = q(keep);
            Suggestion { keep, threshold, kept: kept_share(&d, threshold) }
        })
        .collect();
    let paper = paper_row(task);
    Calibration {
        task: task.to_string(),
        gym_id: task.spec().gym_id.to_string(),
        episodes,
        k,
        seed,
        random_eps: cfg.train.random_eps,
        noise_eps: cfg.train.noise_eps,
        proposals: d.len(),
        min,
        max,
        mean: d.iter().sum::<f64>() / d.len().max(1) as f64,
        paper_convention_range: [-max, -min],
        quantiles: Quantiles { p5: q(0.05), p25: q(0.25), p50: q(0.5), p75: q(0.75), p95: q(0.95), p99: q(0.99) },
        suggested,
        paper_best_keeps: paper.as_ref().and_then(|p| p.best).map(|b| kept_share(&d, b)),
        paper,
        stats,
    }
}

/// Runs the episodes and records d(g', g) of every proposed future goal.
pub(crate) fn calibrate(args: &CalibrateArgs) -> Result<Calibration, CalibrateError> {
    if args.episodes == 0 {
        return Err(CalibrateError::Invalid("--episodes must be at least 1".to_string()));
    }
    if !(1..=16).contains(&args.k) {
        return Err(CalibrateError::Invalid(format!("--k {} is out of range 1..=16", args.k)));
    }
    let mut cfg = match &args.config {
        Some(p) => Config::from_toml_file(p)?,
        None => Config::default(),
    };
    cfg.task = args.task;
    cfg.seed = args.seed;
    cfg.her.k = args.k;
    let steps = cfg.task.spec().max_episode_steps;
    // The buffer is not used: keep it at its minimum.
    cfg.train.buffer_size = 2 * steps;
    cfg.validate()?;
    tch::set_num_threads(1);
    let assets = tasks::find_assets_dir()?;
    let model = tasks::load_model(cfg.task, &assets)?;
    let mut env = tasks::make_env(cfg.task, model)?;
    let trainer = Trainer::new(&cfg)?;
    let mut policy = trainer.make_policy()?;
    let explore = Explore { random_eps: cfg.train.random_eps, noise_eps: cfg.train.noise_eps, max_u: cfg.ddpg.max_u };
    let mut env_rng = ChaCha8Rng::seed_from_u64(cfg.seed);
    let mut her_rng = ChaCha8Rng::seed_from_u64(cfg.seed ^ 0x6361_6c69_6272_6174);
    let mut scratch = Scratch::default();
    let mut ep = Episode::with_capacity(cfg.task, steps);
    let mut d = Vec::with_capacity(args.episodes * steps * args.k);
    for _ in 0..args.episodes {
        run_episode(env.as_mut(), &mut policy, Some(explore), &mut env_rng, &mut scratch, &mut ep)?;
        let t_max = ep.steps();
        for t in 0..t_max {
            for _ in 0..args.k {
                let ft = her_rng.random_range(t + 1..=t_max);
                d.push(goal_distance(ep.ag_at(ft), &ep.goal));
            }
        }
    }
    Ok(summarize(d, cfg.task, args.episodes, args.k, args.seed, &cfg))
}

/// `-x` to 2 decimals, printing `0` rather than `-0.00`.
fn neg2(x: f64) -> String {
    let s = format!("{:.2}", -x);
    if s == "-0.00" || s == "0.00" { "0".to_string() } else { s }
}

/// The human-readable report.
pub(crate) fn format_text(c: &Calibration) -> String {
    let mut s = String::new();
    let _ = writeln!(
        s,
        "calibrate {} ({}): {} episodes of the initial policy (random_eps {}, noise_eps {}), k = {}, seed {}",
        c.task, c.gym_id, c.episodes, c.random_eps, c.noise_eps, c.k, c.seed
    );
    let _ = writeln!(s, "d(g', g) = ‖ag[t'] − g‖ over {} proposed future goals (goal units):", c.proposals);
    let _ = writeln!(
        s,
        "  range      [{:.4}, {:.4}]   paper convention (−d): [{}, {}]",
        c.min,
        c.max,
        neg2(c.max),
        neg2(c.min)
    );
    let q = &c.quantiles;
    let _ = writeln!(s, "  mean       {:.4}", c.mean);
    let _ = writeln!(
        s,
        "  quantiles  p5 {:.4}  p25 {:.4}  p50 {:.4}  p75 {:.4}  p95 {:.4}  p99 {:.4}",
        q.p5, q.p25, q.p50, q.p75, q.p95, q.p99
    );
    let _ = writeln!(s, "suggested thresholds (the ranker keeps g' iff d < threshold):");
    for g in &c.suggested {
        let _ = writeln!(
            s,
            "  keep {:>3.0}%: --threshold {:.3}   (paper style {}; keeps {:.1}% here)",
            g.keep * 100.0,
            g.threshold,
            neg2(g.threshold),
            g.kept * 100.0
        );
    }
    match &c.paper {
        Some(p) => {
            let tested: Vec<String> = p.tested.iter().map(|t| format!("-{t}")).collect();
            let _ =
                write!(s, "paper Table I ({}): range [{}, 0], tested [{}]", p.paper_task, p.range[0], tested.join(" "));
            if let (Some(b), Some(k)) = (p.best, c.paper_best_keeps) {
                let _ = write!(s, ", best -{b} (d < {b}: keeps {:.1}% here)", k * 100.0);
            }
            s.push('\n');
        }
        None => {
            let _ = writeln!(s, "paper Table I: no row for {}", c.gym_id);
        }
    }
    s
}

/// Runs `calibrate` and prints the report (text or JSON).
pub fn run(args: &CalibrateArgs) -> Result<(), CalibrateError> {
    let c = calibrate(args)?;
    if args.json {
        let text = serde_json::to_string_pretty(&c).map_err(|e| CalibrateError::Invalid(e.to_string()))?;
        println!("{text}");
    } else {
        print!("{}", format_text(&c));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_like_numpy() {
        let v = [1.0, 2.0, 3.0, 4.0];
        assert_eq!(quantile(&v, 0.0), 1.0);
        assert_eq!(quantile(&v, 1.0), 4.0);
        assert!((quantile(&v, 0.5) - 2.5).abs() < 1e-12);
        assert!((quantile(&v, 0.25) - 1.75).abs() < 1e-12);
        assert_eq!(kept_share(&v, 2.5), 0.5);
    }

    #[test]
    fn summary_has_the_paper_row_and_negative_range() {
        let c = summarize(vec![0.3, 0.1, 0.2, 0.4], TaskId::FetchReach, 1, 4, 0, &Config::default());
        assert_eq!((c.min, c.max), (0.1, 0.4));
        assert_eq!(c.paper_convention_range, [-0.4, -0.1]);
        assert_eq!(c.paper.as_ref().and_then(|p| p.best), Some(0.3));
        assert_eq!(c.paper_best_keeps, Some(0.5));
        assert_eq!(c.stats.proposed, 4);
        assert!(format_text(&c).contains("[-0.43, 0]"));
        assert!(paper_row(TaskId::FetchSlide).is_none());
        assert_eq!(neg2(0.001), "0");
    }
}
