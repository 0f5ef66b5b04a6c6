//! `erher-actor render`: deterministic episodes of an exported policy (or of a random policy)
//! drawn headless by MuJoCo's renderer into an animated GIF: every env step a frame (plus the
//! reset), the goal where gymnasium-robotics shows it (Fetch: the `target0` sphere; HandReach:
//! the `target0..4` spheres at the goal and `finger0..4` at the fingertips), gymnasium's default
//! camera of the task, and a caption per episode (episode, step, success, final distance).
//!
//! Each episode runs twice from the same random state: once unrendered, which gives the caption
//! its result, and once rendered; the two trajectories must agree bit for bit (rendering works
//! on a copy of the state, see [`crate::mujoco::render`]), else the command fails.

use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use erher_common::export::{self, ExportError, PolicyExport};
use erher_common::policy::ActorPolicy;
use erher_common::{Episode, TaskId};
use rand::SeedableRng;

use crate::env::{EnvError, GoalEnv};
use crate::mujoco::render::{self as mjrender, Camera, RenderError as MjRenderError, Renderer};
use crate::rollout::{self, Explore, Scratch};
use crate::tasks;

/// The policies `--policy` names.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum PolicyKind {
    /// Uniformly random actions in [−1, 1].
    Random,
}

/// Command-line arguments of `erher-actor render`.
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// Export directory (policy.safetensors + policy.json), or a run folder with `policy/`.
    #[arg(long, value_name = "PATH", required_unless_present = "policy", conflicts_with = "policy")]
    pub checkpoint: Option<PathBuf>,
    /// Render this policy instead of a checkpoint (needs --task).
    #[arg(long, value_enum)]
    pub policy: Option<PolicyKind>,
    /// Task (e.g. fetch-push); with --checkpoint it must be the policy's task.
    #[arg(long, value_name = "T")]
    pub task: Option<TaskId>,
    /// Deterministic episodes to render (1..=100).
    #[arg(long, value_name = "N", default_value_t = 3)]
    pub episodes: usize,
    /// The GIF to write.
    #[arg(long, value_name = "FILE.gif")]
    pub out: PathBuf,
    /// Frame width in pixels (16..=2048).
    #[arg(long, default_value_t = 360)]
    pub width: usize,
    /// Frame height in pixels (16..=2048).
    #[arg(long, default_value_t = 360)]
    pub height: usize,
    /// Frames per second of the GIF (1..=50; 25 is the tasks' real time).
    #[arg(long, default_value_t = 25)]
    pub fps: u32,
    /// Seed of the env resets (and of the random policy's actions).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// MuJoCo assets directory [default: $ERHER_ASSETS, else <workspace>/.deps/assets].
    #[arg(long, value_name = "DIR")]
    pub assets: Option<PathBuf>,
}

/// Why a rendering failed.
#[derive(Debug, thiserror::Error)]
pub enum RenderError {
    #[error(transparent)]
    Export(#[from] ExportError),
    #[error(transparent)]
    Env(#[from] EnvError),
    #[error(transparent)]
    Render(#[from] MjRenderError),
    #[error("{0}")]
    Input(String),
    #[error("GIF encoding: {0}")]
    Gif(#[from] gif::EncodingError),
    #[error("{}: cannot write: {source}", path.display())]
    Write { path: PathBuf, source: std::io::Error },
    #[error(
        "episode {episode}: the rendered trajectory differs from the unrendered one (a bug: rendering must not change physics)"
    )]
    Diverged { episode: usize },
}

impl RenderError {
    /// Whether the error comes from the command line or the files it names (exit code 2).
    pub fn is_bad_input(&self) -> bool {
        matches!(self, RenderError::Export(_) | RenderError::Input(_) | RenderError::Env(EnvError::AssetsMissing(_)))
    }
}

/// What a rendering made.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct RenderReport {
    pub task: TaskId,
    pub episodes: usize,
    pub successes: usize,
    pub frames: usize,
    pub width: usize,
    pub height: usize,
    pub bytes: usize,
    /// Frames rendered per second (MuJoCo scene + OpenGL + read-back; physics and GIF excluded).
    pub render_fps: f64,
    /// The baseline of the same run: env steps per second of the unrendered pass (physics and
    /// policy alone).
    pub physics_steps_per_sec: f64,
    /// Wall seconds of the whole command after loading (physics, rendering, GIF encoding).
    pub secs: f64,
}

/// gymnasium-robotics' `DEFAULT_CAMERA_CONFIG` of each task family.
pub fn camera_for(task: TaskId) -> Camera {
    match task {
        TaskId::HandReach => Camera { lookat: [1.0, 0.96, 0.14], distance: 0.5, azimuth: 55.0, elevation: -25.0 },
        _ => Camera { lookat: [1.3, 0.75, 0.55], distance: 2.5, azimuth: 132.0, elevation: -14.0 },
    }
}

/// Sites moved to show the goal: `(site, goal component, from achieved goal?)`.
fn marker_sites(task: TaskId, env: &dyn GoalEnv) -> Result<Vec<(usize, usize, bool)>, EnvError> {
    let m = env.data().model();
    Ok(match task {
        TaskId::HandReach => {
            let mut v = Vec::with_capacity(10);
            for k in 0..5 {
                v.push((m.site_id(&format!("target{k}"))?, k, false));
                v.push((m.site_id(&format!("finger{k}"))?, k, true));
            }
            v
        }
        _ => vec![(m.site_id("target0")?, 0, false)],
    })
}

/// Uniformly random actions: a zero policy whose every action is replaced by a random one.
fn random_policy(task: TaskId) -> Result<(ActorPolicy, Option<Explore>), RenderError> {
    let policy = PolicyExport::zero(task, 1, 1, 0).to_actor_policy()?;
    Ok((policy, Some(Explore { random_eps: 1.0, noise_eps: 0.0, max_u: 1.0 })))
}

fn check(args: &RenderArgs) -> Result<(), RenderError> {
    let bad = |m: String| Err(RenderError::Input(m));
    if !(1..=100).contains(&args.episodes) {
        return bad(format!("--episodes {}: expected 1..=100", args.episodes));
    }
    if !(16..=2048).contains(&args.width) || !(16..=2048).contains(&args.height) {
        return bad(format!("--width {} --height {}: each must be 16..=2048 pixels", args.width, args.height));
    }
    if !(1..=50).contains(&args.fps) {
        return bad(format!("--fps {}: expected 1..=50", args.fps));
    }
    // Before rendering for seconds: --out must be a regular file or a new path.
    erher_common::atomic::check_replaceable(&args.out).map_err(|e| RenderError::Input(format!("--out {e}")))?;
    Ok(())
}

/// Renders the episodes `args` asks for into the GIF bytes; returns them with the report.
pub fn render_gif(args: &RenderArgs, assets: &Path) -> Result<(Vec<u8>, RenderReport), RenderError> {
    check(args)?;
    let (task, mut policy, explore, label) = match (&args.checkpoint, args.policy) {
        (Some(path), _) => {
            let export = export::read_policy(&export::find_policy_dir(path)?)?;
            if let Some(t) = args.task.filter(|&t| t != export.task) {
                return Err(RenderError::Input(format!(
                    "--task {t}: the policy at {} is for {}",
                    path.display(),
                    export.task
                )));
            }
            let label = format!("trained (version {})", export.policy_version);
            (export.task, export.to_actor_policy()?, None, label)
        }
        (None, Some(PolicyKind::Random)) => {
            let task = args.task.ok_or_else(|| RenderError::Input("--policy random needs --task".into()))?;
            let (p, x) = random_policy(task)?;
            (task, p, x, "random".to_string())
        }
        (None, None) => return Err(RenderError::Input("give --checkpoint PATH or --policy random".into())),
    };
    let started = Instant::now();
    let mut model = tasks::load_model(task, assets)?;
    mjrender::set_offscreen_size(&mut model, args.width.max(640), args.height.max(480))?;
    let mut renderer = Renderer::new(model.clone(), args.width, args.height, camera_for(task))?;
    let mut env = tasks::make_env(task, model.clone())?;
    let mut reference = tasks::make_env(task, model)?;
    let markers = marker_sites(task, env.as_ref())?;

    let (w, h) = (args.width as u16, args.height as u16);
    let mut bytes = Vec::new();
    let mut encoder = gif::Encoder::new(&mut bytes, w, h, &[])?;
    encoder.set_repeat(gif::Repeat::Infinite)?;
    let delay = (100 / args.fps).max(1) as u16;

    let spec = task.spec();
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(args.seed);
    let mut scratch = Scratch::default();
    let mut ep = Episode::with_capacity(task, spec.max_episode_steps);
    let mut ep_ref = Episode::with_capacity(task, spec.max_episode_steps);
    let (mut frames, mut successes, mut render_time, mut physics_time) =
        (0usize, 0usize, Duration::ZERO, Duration::ZERO);
    for e in 0..args.episodes {
        let mut rng_ref = rng.clone();
        let t0 = Instant::now();
        rollout::run_episode(reference.as_mut(), &mut policy, explore, &mut rng_ref, &mut scratch, &mut ep_ref)?;
        physics_time += t0.elapsed();
        let (success, dist) = (ep_ref.final_success(), ep_ref.final_distance());
        successes += usize::from(success);
        let mut failed: Option<gif::EncodingError> = None;
        let mut marks: Vec<(usize, [f64; 3])> = Vec::with_capacity(markers.len());
        rollout::run_episode_observed(
            env.as_mut(),
            &mut policy,
            explore,
            &mut rng,
            &mut scratch,
            &mut ep,
            |env, t| {
                if failed.is_some() {
                    return;
                }
                let obs = env.obs();
                marks.clear();
                for &(site, k, achieved) in &markers {
                    let src = if achieved { &obs.achieved_goal } else { &obs.desired_goal };
                    marks.push((site, [src[3 * k], src[3 * k + 1], src[3 * k + 2]]));
                }
                let caption = format!(
                    "{}, {label}\nepisode {} of {}, step {t} of {}\nsuccess {}, final distance {dist:.3} m",
                    spec.gym_id,
                    e + 1,
                    args.episodes,
                    spec.max_episode_steps,
                    if success { "yes" } else { "no" },
                );
                let t0 = Instant::now();
                let rgb = renderer.render(env.data(), &marks, (&caption, ""));
                render_time += t0.elapsed();
                let mut frame = gif::Frame::from_rgb_speed(w, h, rgb, 10);
                frame.delay = delay;
                if let Err(err) = encoder.write_frame(&frame) {
                    failed = Some(err);
                }
                frames += 1;
            },
        )?;
        if let Some(err) = failed {
            return Err(err.into());
        }
        let same =
            |a: &[f32], b: &[f32]| a.len() == b.len() && a.iter().zip(b).all(|(x, y)| x.to_bits() == y.to_bits());
        if !(same(&ep.obs, &ep_ref.obs)
            && same(&ep.ag, &ep_ref.ag)
            && same(&ep.actions, &ep_ref.actions)
            && same(&ep.success, &ep_ref.success))
        {
            return Err(RenderError::Diverged { episode: e + 1 });
        }
    }
    encoder.into_inner().map_err(gif::EncodingError::from)?;
    let report = RenderReport {
        task,
        episodes: args.episodes,
        successes,
        frames,
        width: args.width,
        height: args.height,
        bytes: bytes.len(),
        render_fps: frames as f64 / render_time.as_secs_f64().max(1e-9),
        physics_steps_per_sec: (args.episodes * spec.max_episode_steps) as f64 / physics_time.as_secs_f64().max(1e-9),
        secs: started.elapsed().as_secs_f64(),
    };
    Ok((bytes, report))
}

/// `erher-actor render`: renders and writes the GIF atomically; prints one summary line.
pub fn cli(args: &RenderArgs) -> Result<RenderReport, RenderError> {
    check(args)?;
    let assets = match &args.assets {
        Some(dir) => tasks::assets_dir_from(Some(dir.clone()))?,
        None => tasks::find_assets_dir()?,
    };
    let (bytes, report) = render_gif(args, &assets)?;
    erher_common::atomic::write_atomic(&args.out, &bytes)
        .map_err(|source| RenderError::Write { path: args.out.clone(), source })?;
    println!(
        "wrote {}: {} episode(s) of {} ({} successful), {} frames {}×{}, {} KiB; rendering {:.0} frames/s \
         (the unrendered env {:.0} steps/s: a frame costs {:.1} env steps), {:.1} s in all",
        args.out.display(),
        report.episodes,
        report.task.spec().gym_id,
        report.successes,
        report.frames,
        report.width,
        report.height,
        report.bytes / 1024,
        report.render_fps,
        report.physics_steps_per_sec,
        report.physics_steps_per_sec / report.render_fps.max(1e-9),
        report.secs
    );
    Ok(report)
}
