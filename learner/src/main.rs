//! `erher-learner`: train (as the learner of a distributed run, or in one process with `serial`),
//! benchmark the learner's hot paths, and the tools over run folders. `serial` and `calibrate`
//! need the `env` feature (default), which links MuJoCo.

use std::process::ExitCode;

use clap::{Parser, Subcommand};
use erher_learner::cli::TrainArgs;
use std::path::PathBuf;

use anyhow::{Context, bail};
use erher_common::config::Config;
use erher_common::owner::{self, OwnerLock, OwnerRecord};
use erher_learner::run::checkpoint::Checkpoint;
use erher_learner::run::rundir;

#[derive(Parser)]
#[command(name = "erher-learner", version, about = "DDPG + HER with Experience Ranking: the learner")]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Train in one process (env, actor and learner together), the baselines loop.
    #[cfg(feature = "env")]
    Serial {
        #[command(flatten)]
        args: TrainArgs,
        /// Stop at the first evaluation whose success rate reaches this value.
        #[arg(long, allow_hyphen_values = true)]
        target_success: Option<f64>,
    },
    /// Train as the learner of a distributed run: actors connect over iceoryx2 (see deploy/launch.sh).
    Train {
        #[command(flatten)]
        args: TrainArgs,
        /// Names the run's shared-memory services; every actor of the run uses the same id.
        #[arg(long)]
        run_id: String,
        /// Stop at the first epoch whose evaluation success rate reaches this value.
        #[arg(long, allow_hyphen_values = true)]
        target_success: Option<f64>,
        /// Also take actors on other machines over Zenoh, listening here (e.g. tcp/0.0.0.0:7447).
        /// Nothing listens without it.
        #[arg(long, value_name = "tcp/ADDR:PORT", value_parser = parse_endpoint, requires = "secret")]
        listen: Option<erher_common::transport::zenoh::Endpoint>,
        /// The run's secret (made by deploy/launch.sh --listen); remote actors must present it.
        #[arg(long, value_name = "FILE", requires = "listen")]
        secret: Option<PathBuf>,
    },
    /// Make a run's secret for remote actors (mode 0600; deploy/launch.sh --listen does this).
    Secret {
        #[arg(long)]
        run_id: String,
        /// Where to write it; an existing file is left alone (an error).
        #[arg(long, value_name = "FILE")]
        out: PathBuf,
    },
    /// Remove every shared-memory and iceoryx2 file of a run (after all its processes ended).
    CleanRun {
        #[arg(long)]
        run_id: String,
    },
    /// Benchmark DDPG updates, HER insertion and sampling, against PyTorch where available.
    Bench(erher_learner::tools::bench::BenchArgs),
    /// Plot eval success vs env steps of run folders: median (mean with --band std) and band over seeds, PNG + CSV.
    Plot(erher_learner::tools::plot::PlotArgs),
    /// Summarize run folders per group: steps to 0.5 / 0.9 (median, range), success at 25/50/100 %
    /// of the budget, area under the curve, each group against --baseline (bootstrap interval,
    /// Mann-Whitney), with a Fig. 3-style comparison plot.
    Summarize(erher_learner::tools::aggregate::SummarizeArgs),
    /// Wall seconds and env steps to a target success per seed (what deploy/race.sh prints).
    RaceReport(erher_learner::tools::race::RaceArgs),
    /// Distances d(g', g) of HER's future goals under the initial policy, to pick a threshold.
    #[cfg(feature = "env")]
    Calibrate(erher_learner::tools::calibrate::CalibrateArgs),
    /// Write a run's policy for deployment: --format onnx makes one ONNX graph (raw observation
    /// and desired_goal in, action out; every export's policy/ folder also holds it as policy.onnx).
    Export(erher_learner::cli::ExportArgs),
}

fn main() -> ExitCode {
    let cli = match Cli::try_parse() {
        Ok(c) => c,
        Err(e) => {
            let _ = e.print();
            return if e.use_stderr() { ExitCode::from(2) } else { ExitCode::SUCCESS };
        }
    };
    let result = match cli.command {
        #[cfg(feature = "env")]
        Command::Serial { args, target_success } => run_serial(&args, target_success),
        Command::Train { args, run_id, target_success, listen, secret } => {
            run_train(&args, run_id, target_success, listen.zip(secret))
        }
        Command::CleanRun { run_id } => clean_run(&run_id),
        Command::Secret { run_id, out } => make_secret(&run_id, &out),
        Command::Bench(args) => erher_learner::tools::bench::run(&args),
        Command::Plot(args) => erher_learner::tools::plot::run(&args).map_err(anyhow::Error::from),
        Command::Summarize(args) => erher_learner::tools::aggregate::run_summarize(&args).map_err(anyhow::Error::from),
        Command::RaceReport(args) => erher_learner::tools::race::run(&args).map_err(anyhow::Error::from),
        #[cfg(feature = "env")]
        Command::Calibrate(args) => erher_learner::tools::calibrate::run(&args).map_err(anyhow::Error::from),
        Command::Export(args) => args.run(),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", erher_common::report::one_line(e.as_ref()));
            ExitCode::from(2)
        }
    }
}

fn parse_endpoint(s: &str) -> Result<erher_common::transport::zenoh::Endpoint, String> {
    erher_common::transport::zenoh::Endpoint::parse(s)
}

/// Writes a fresh secret for `run_id` to `out`, which must not exist yet.
fn make_secret(run_id: &str, out: &std::path::Path) -> anyhow::Result<()> {
    if out.exists() {
        bail!("--out {}: already exists; a run keeps its secret (remove the file to make a new one)", out.display());
    }
    erher_common::transport::zenoh::Secret::generate(run_id)?.save(out)?;
    println!("wrote the secret of run {run_id} to {}", out.display());
    Ok(())
}

/// Removes a run's shared memory and lock files, unless a process of the run still lives.
fn clean_run(run_id: &str) -> anyhow::Result<()> {
    erher_common::transport::ipc::validate_run_id(run_id)?;
    owner::run_id_free(run_id).context("clean-run refuses to pull the shared memory from under a live run")?;
    let n = erher_common::transport::ipc::remove_run_files(run_id)? + owner::remove_run_id_locks(run_id);
    println!("removed {n} files of run {run_id}");
    Ok(())
}

/// Checks `--target-success`: a success level in (0, 1].
fn check_target(t: Option<f64>) -> anyhow::Result<()> {
    match t {
        Some(v) if !(v > 0.0 && v <= 1.0) => bail!("--target-success {v}: expected a success level in (0, 1]"),
        _ => Ok(()),
    }
}

/// Refuses a config whose replay buffer does not fit in this machine's memory.
fn check_memory(cfg: &Config) -> anyhow::Result<()> {
    if let Some(avail) = erher_common::cpu::mem_available() {
        cfg.check_replay_memory(avail).context("invalid configuration")?;
    }
    Ok(())
}

/// The config, run folder (locked by this process for its life) and checkpoint of a new or
/// resumed run.
fn prepare(args: &TrainArgs) -> anyhow::Result<(Config, PathBuf, Option<Checkpoint>, OwnerLock)> {
    let lock = |dir: &std::path::Path| {
        OwnerLock::acquire(
            &owner::run_dir_lock(dir),
            OwnerRecord::default(),
            &format!("run folder {}", dir.display()),
            "; or pick another --run-dir",
        )
        .map_err(anyhow::Error::from)
    };
    match &args.resume {
        Some(dir) => {
            if !dir.join("config.toml").is_file() {
                bail!("--resume {}: no config.toml there (not a run folder)", dir.display());
            }
            // Before anything is read or rewritten: a live run's folder is its learner's.
            let held = lock(dir)?;
            let (cfg, ck) = args.resolve_resume(dir)?;
            check_memory(&cfg)?;
            rundir::write_atomic(&dir.join("config.toml"), cfg.to_toml().as_bytes())?;
            rundir::init_tracing(Some(dir), "learner");
            tracing::info!(checkpoint = %ck.path.display(), updates = ck.meta.counters.updates,
                env_steps = ck.meta.counters.env_steps, "resuming");
            Ok((cfg, dir.clone(), Some(ck), held))
        }
        None => {
            let cfg = args.resolve()?;
            check_memory(&cfg)?;
            let dir = args.run_dir(&cfg);
            std::fs::create_dir_all(&dir).with_context(|| format!("{}: cannot create run folder", dir.display()))?;
            let held = lock(&dir)?;
            let dir = rundir::create(&dir, &cfg)?;
            rundir::init_tracing(Some(&dir), "learner");
            Ok((cfg, dir, None, held))
        }
    }
}

fn print_summary(dir: &std::path::Path, s: &rundir::Summary) {
    let rate = |v: Option<f64>| v.map_or_else(|| "–".to_string(), |x| format!("{x:.2}"));
    let reach = |steps: Option<u64>, secs: Option<f64>| match (steps, secs) {
        (Some(n), Some(t)) => format!("at {n} env steps, {t:.0} s"),
        (Some(n), None) => format!("at {n} env steps"),
        _ => "not reached".to_string(),
    };
    if s.stop_reason == Some(rundir::StopReason::Solved) {
        println!(
            "solved: the evaluation held budget.solved's level (config.toml), so the run stopped before its budget"
        );
    }
    println!(
        "run folder: {}\nfinal eval success {}, best {}; 0.9 first {}, sustained {} ({}, {} env steps, {:.0} s)",
        dir.display(),
        rate(s.final_eval_success),
        rate(s.best_eval_success),
        reach(s.steps_to_0_9, s.secs_to_0_9),
        reach(s.sustained_steps_to_0_9, s.sustained_secs_to_0_9),
        s.stop_reason.map_or("running", rundir::StopReason::as_str),
        s.env_steps,
        s.wall_secs
    );
}

#[cfg(feature = "env")]
fn run_serial(args: &TrainArgs, target_success: Option<f64>) -> anyhow::Result<()> {
    use erher_learner::loops::serial;
    check_target(target_success)?;
    let (cfg, dir, ck, _lock) = prepare(args)?;
    let session = erher_learner::loops::session::SessionOptions { target_success, progress: args.progress };
    let s = serial::run(&cfg, &dir, serial::SerialOptions { session, resume: ck.as_ref() })?;
    print_summary(&dir, &s);
    Ok(())
}

fn run_train(
    args: &TrainArgs,
    run_id: String,
    target_success: Option<f64>,
    listen: Option<(erher_common::transport::zenoh::Endpoint, PathBuf)>,
) -> anyhow::Result<()> {
    // Before the run folder exists: actors start when its config.toml appears.
    let started_ms = erher_learner::loops::distributed::unix_ms();
    check_target(target_success)?;
    erher_common::transport::ipc::validate_run_id(&run_id)?;
    let remote = match listen {
        Some((endpoint, file)) => {
            if !cfg!(feature = "remote") {
                bail!("--listen {endpoint}: {}", erher_learner::loops::distributed::NO_REMOTE);
            }
            let secret = erher_common::transport::zenoh::Secret::load(&file, &run_id).context("--secret")?;
            endpoint.check_can_listen().with_context(|| {
                format!("--listen {endpoint}: cannot listen there (a port in use, or an address not of this machine)")
            })?;
            Some(erher_learner::loops::distributed::Remote { endpoint, secret })
        }
        None => None,
    };
    // The run id first: a second learner on a live run id is refused before it touches anything.
    let learner = {
        use rand::TryRngCore as _;
        rand::rngs::OsRng.try_next_u64().context("cannot draw the learner incarnation")?.max(1)
    };
    let _id_lock = OwnerLock::acquire(
        &owner::run_id_lock(&run_id, "learner"),
        OwnerRecord { pid: None, learner: Some(learner) },
        &format!("run id {run_id}"),
        "; or use another --run-id",
    )?;
    let (cfg, dir, ck, _dir_lock) = prepare(args)?;
    let opts = erher_learner::loops::distributed::LearnerOptions {
        run_id,
        session: erher_learner::loops::session::SessionOptions { target_success, progress: args.progress },
        resume: ck.as_ref(),
        started_ms,
        learner,
        remote,
    };
    let s = erher_learner::loops::distributed::run(&cfg, &dir, &opts)?;
    print_summary(&dir, &s);
    Ok(())
}
