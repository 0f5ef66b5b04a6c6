//! The `erher-actor` binary: a clap CLI with one module per subcommand (`replay`, `bench`, `run`,
//! `eval`, `render`).
//!
//! Errors are printed as a single `error: ...` line on stderr; bad input exits with code 2, other
//! failures with 1. Logs go to stderr through tracing (`RUST_LOG`, default `info`).

use std::process::ExitCode;

use anyhow::Context as _;
use clap::{Parser, Subcommand};
use erher_actor::{bench, env::EnvError, eval, render, replay, run};

/// The actor side of erher: MuJoCo tasks, conformance replay, benchmarks.
#[derive(Debug, Parser)]
#[command(name = "erher-actor", version, about, long_about = None)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Debug, Subcommand)]
enum Command {
    /// Replay a golden reference file through our envs with its injected randomness and write
    /// the observations, goals, rewards and success flags we produce (conformance check).
    Replay(replay::ReplayArgs),
    /// Measure env steps/s per task against raw 20 × mj_step physics on the same model/data,
    /// plus the mean reset cost.
    Bench(bench::BenchArgs),
    /// Run one actor of a distributed run: receive the learner's weights over iceoryx2, produce
    /// episodes with exploration (evaluation episodes first when the weights ask for them) and send them back.
    Run(run::RunArgs),
    /// Evaluate an exported policy: N deterministic episodes, success rate and final distance.
    Eval(eval::EvalArgs),
    /// Render deterministic episodes of an exported (or a random) policy into an animated GIF,
    /// headless (MuJoCo's renderer on Mesa's OSMesa).
    Render(render::RenderArgs),
}

/// Marks an error as caused by bad input (exit code 2).
#[derive(Debug, thiserror::Error)]
#[error("{0}")]
struct BadInput(String);

fn run(cli: Cli) -> anyhow::Result<()> {
    match cli.command {
        Command::Replay(args) => replay::cli(&args).map_err(|e| {
            if e.is_bad_input() { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
        }),
        Command::Bench(args) => bench::cli(&args)
            .map_err(|e| match e {
                EnvError::AssetsMissing(_) => anyhow::Error::new(BadInput(e.to_string())),
                e => anyhow::Error::new(e),
            })
            .context("bench"),
        Command::Run(args) => run::cli(&args).map(|_| ()).map_err(|e| {
            if e.is_bad_input() { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
        }),
        Command::Eval(args) => eval::cli(&args).map(|_| ()).map_err(|e| {
            if e.is_bad_input() { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
        }),
        Command::Render(args) => render::cli(&args).map(|_| ()).map_err(|e| {
            if e.is_bad_input() { anyhow::Error::new(BadInput(e.to_string())) } else { anyhow::Error::new(e) }
        }),
    }
}

fn main() -> ExitCode {
    tracing_subscriber::fmt()
        .with_writer(std::io::stderr)
        // Colour only on a terminal: actor logs go to files under launch.sh.
        .with_ansi(std::io::IsTerminal::is_terminal(&std::io::stderr()))
        .with_env_filter(
            tracing_subscriber::EnvFilter::try_from_default_env()
                .unwrap_or_else(|_| tracing_subscriber::EnvFilter::new("info")),
        )
        .init();
    let cli = Cli::parse();
    match run(cli) {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("error: {}", erher_common::report::one_line(e.as_ref()));
            let bad_input = e.chain().any(|c| c.is::<BadInput>());
            ExitCode::from(if bad_input { 2 } else { 1 })
        }
    }
}
