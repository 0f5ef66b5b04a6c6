//! `erher-actor bench`: env steps/s on one core for each task, beside the raw cost of the same
//! number of `20 × mj_step` calls on the same model and data, measured interleaved in the same run.
//!
//! Per episode: a timed reset and 50 timed env steps with uniform random actions, then the same
//! episode again as raw physics (see [`bench_task`]). The block-gripper tasks (Reach, Push, Slide)
//! call `mj_forward` once per env step by specification (tasks.md §4.7), so the table also shows
//! that call's cost and the overhead net of it.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use erher_common::TaskId;
use rand::{Rng, SeedableRng};

use crate::env::EnvError;
use crate::tasks::{self, N_SUBSTEPS};

/// Command-line arguments of `erher-actor bench`.
#[derive(Debug, Clone, clap::Args)]
pub struct BenchArgs {
    /// Task to benchmark (e.g. fetch-push or FetchPush-v4) [default: all five].
    #[arg(long, value_name = "T")]
    pub task: Option<TaskId>,
    /// Env steps per task.
    #[arg(long, value_name = "N", default_value_t = 2000)]
    pub steps: usize,
    /// Seed of the random actions and resets.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// MuJoCo assets directory [default: $ERHER_ASSETS, else <workspace>/.deps/assets].
    #[arg(long, value_name = "DIR")]
    pub assets: Option<PathBuf>,
}

/// Measurements for one task.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchRow {
    pub task: TaskId,
    pub steps: usize,
    /// `mj_loadXML` and the weld reset, ms.
    pub load_ms: f64,
    /// Env construction (`env_setup`, 200 substeps for Fetch), ms.
    pub setup_ms: f64,
    pub env_steps_per_s: f64,
    /// Raw `20 × mj_step` "steps" per second.
    pub raw_steps_per_s: f64,
    /// Mean cost of the `mj_forward` the block-gripper tasks call after the substeps, µs (0 for
    /// the other tasks).
    pub forward_us: f64,
    /// Mean reset cost, µs.
    pub reset_us: f64,
    /// Whether the env calls `mj_forward` after the substeps (block-gripper tasks).
    pub forward_in_step: bool,
}

impl BenchRow {
    /// Env step time over raw `20 × mj_step` time (1.03 = 3 % more).
    pub fn ratio(&self) -> f64 {
        self.raw_steps_per_s / self.env_steps_per_s
    }

    /// The env's overhead beyond raw physics and the specified `mj_forward`, in %.
    pub fn net_overhead_pct(&self) -> f64 {
        let env_us = 1e6 / self.env_steps_per_s;
        let raw_us = 1e6 / self.raw_steps_per_s;
        let fwd = if self.forward_in_step { self.forward_us } else { 0.0 };
        100.0 * (env_us - raw_us - fwd) / raw_us
    }
}

/// Benchmarks one task for `steps` env steps.
///
/// Each episode runs twice from the same seed: first through the env (timed per step), recording
/// the controls and mocap targets the env set; then raw, with those controls written into the
/// same data before each `20 × mj_step` (timed) and, for block-gripper tasks, the specified finger
/// reset plus `mj_forward` (timed separately). Both passes therefore simulate the same states,
/// so the difference is the env's own cost, not a difference in contacts or solver iterations.
pub fn bench_task(task: TaskId, assets: &Path, steps: usize, seed: u64) -> Result<BenchRow, EnvError> {
    let t = Instant::now();
    let model = tasks::load_model(task, assets)?;
    let load_ms = t.elapsed().as_secs_f64() * 1e3;
    let t = Instant::now();
    let mut env = tasks::make_env(task, model.clone())?;
    let setup_ms = t.elapsed().as_secs_f64() * 1e3;

    let spec = task.spec();
    let block_gripper = tasks::FetchConfig::of(task).is_some_and(|c| c.block_gripper);
    let fingers = if block_gripper {
        let adr = |name: &str| -> Result<usize, EnvError> {
            let j = model.joint_id(name)?;
            usize::try_from(model.jnt_qposadr()[j]).map_err(|_| EnvError::Model(format!("bad qpos address of {name}")))
        };
        Some([adr("robot0:l_gripper_finger_joint")?, adr("robot0:r_gripper_finger_joint")?])
    } else {
        None
    };
    let (nu, nm) = (model.nu(), model.nmocap());
    let ep_len = spec.max_episode_steps;
    let mut actions = vec![0.0; ep_len * spec.act_dim];
    let mut ctrl = vec![0.0; ep_len * nu];
    let mut mpos = vec![0.0; ep_len * 3 * nm];
    let mut mquat = vec![0.0; ep_len * 4 * nm];

    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let (mut env_t, mut raw_t, mut fwd_t, mut reset_t) =
        (Duration::ZERO, Duration::ZERO, Duration::ZERO, Duration::ZERO);
    let (mut done, mut resets) = (0usize, 0usize);
    while done < steps {
        let n = ep_len.min(steps - done);
        for a in &mut actions {
            *a = rng.random_range(-1.0..=1.0);
        }
        let mut replay_rng = rng.clone();

        let t = Instant::now();
        env.reset(&mut rng);
        reset_t += t.elapsed();
        resets += 1;
        for (k, a) in actions.chunks_exact(spec.act_dim).take(n).enumerate() {
            let t = Instant::now();
            env.step(a)?;
            env_t += t.elapsed();
            let d = env.data();
            ctrl[k * nu..(k + 1) * nu].copy_from_slice(d.ctrl());
            mpos[k * 3 * nm..(k + 1) * 3 * nm].copy_from_slice(d.mocap_pos());
            mquat[k * 4 * nm..(k + 1) * 4 * nm].copy_from_slice(d.mocap_quat());
        }

        env.reset(&mut replay_rng);
        let d = env.data_mut();
        for k in 0..n {
            d.ctrl_mut().copy_from_slice(&ctrl[k * nu..(k + 1) * nu]);
            d.mocap_pos_mut().copy_from_slice(&mpos[k * 3 * nm..(k + 1) * 3 * nm]);
            d.mocap_quat_mut().copy_from_slice(&mquat[k * 4 * nm..(k + 1) * 4 * nm]);
            let t = Instant::now();
            for _ in 0..N_SUBSTEPS {
                d.step();
            }
            raw_t += t.elapsed();
            if let Some([l, r]) = fingers {
                d.qpos_mut()[l] = 0.0;
                d.qpos_mut()[r] = 0.0;
                let t = Instant::now();
                d.forward();
                fwd_t += t.elapsed();
            }
        }
        done += n;
    }
    let per_s = |d: Duration| done as f64 / d.as_secs_f64().max(1e-12);
    Ok(BenchRow {
        task,
        steps: done,
        load_ms,
        setup_ms,
        env_steps_per_s: per_s(env_t),
        raw_steps_per_s: per_s(raw_t),
        forward_us: if block_gripper { fwd_t.as_secs_f64() * 1e6 / done.max(1) as f64 } else { 0.0 },
        reset_us: reset_t.as_secs_f64() * 1e6 / resets.max(1) as f64,
        forward_in_step: block_gripper,
    })
}

/// Formats rows as a table.
pub fn format_table(rows: &[BenchRow]) -> String {
    let mut s = format!(
        "{:<22} {:>7} {:>12} {:>12} {:>8} {:>12} {:>13} {:>10} {:>9} {:>9}\n",
        "task",
        "steps",
        "env step/s",
        "raw step/s",
        "env/raw",
        "mj_fwd µs",
        "net overhead",
        "reset µs",
        "load ms",
        "setup ms"
    );
    for r in rows {
        let fwd = if r.forward_in_step { format!("{:.1}*", r.forward_us) } else { "-".to_string() };
        s.push_str(&format!(
            "{:<22} {:>7} {:>12.1} {:>12.1} {:>8.4} {:>12} {:>12.2}% {:>10.1} {:>9.1} {:>9.1}\n",
            r.task.spec().gym_id,
            r.steps,
            r.env_steps_per_s,
            r.raw_steps_per_s,
            r.ratio(),
            fwd,
            r.net_overhead_pct(),
            r.reset_us,
            r.load_ms,
            r.setup_ms
        ));
    }
    s.push_str(
        "raw = 20 × mj_step on the same model/data and the same states (each episode replayed with the env's controls); env/raw = time per env step over raw \
         (target ≤ 1.03).\n* the env calls mj_forward after the substeps (block_gripper, tasks.md §4.7); \
         net overhead = (env − raw − that mj_forward) / raw.\n",
    );
    s
}

/// Entry point of the subcommand: benchmarks the chosen task(s) and prints the table.
pub fn cli(args: &BenchArgs) -> Result<(), EnvError> {
    let assets = match &args.assets {
        Some(a) => a.clone(),
        None => tasks::find_assets_dir()?,
    };
    let chosen: Vec<TaskId> = match args.task {
        Some(t) => vec![t],
        None => TaskId::ALL.to_vec(),
    };
    let mut rows = Vec::with_capacity(chosen.len());
    for task in chosen {
        tracing::info!(%task, steps = args.steps, "benchmarking");
        rows.push(bench_task(task, &assets, args.steps, args.seed)?);
    }
    print!("{}", format_table(&rows));
    Ok(())
}
