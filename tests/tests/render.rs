//! `erher-actor render` as a real process on Mesa's OSMesa: the GIF decodes with one frame per
//! env step (plus each reset) at the asked size and rate, its frames differ from each other and
//! show the scene (a coarse colour histogram close to the reset frame's, not one flat colour), the
//! same seed gives the same bytes, and bad input is a one-line error with exit 2. In the library:
//! a rendered episode's trajectory equals the unrendered one bit for bit.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;
use std::process::{Command, Output};

use erher_actor::mujoco::render::{self as mjrender, Renderer};
use erher_actor::render::camera_for;
use erher_actor::rollout::{self, Explore, Scratch};
use erher_actor::tasks;
use erher_common::export::{self, PolicyExport};
use erher_common::{Episode, TaskId};
use rand::SeedableRng;

fn render(args: &[&str]) -> Output {
    Command::new(erher_tests::actor_bin().unwrap()).arg("render").args(args).output().expect("run erher-actor render")
}

/// Decoded frames (RGBA, width × height × 4) with their delays.
fn decode(path: &Path) -> (u16, u16, Vec<(Vec<u8>, u16)>) {
    let mut opts = gif::DecodeOptions::new();
    opts.set_color_output(gif::ColorOutput::RGBA);
    let mut d = opts.read_info(std::fs::File::open(path).unwrap()).unwrap();
    let (w, h) = (d.width(), d.height());
    let mut frames = Vec::new();
    while let Some(f) = d.read_next_frame().unwrap() {
        assert_eq!((f.width, f.height, f.left, f.top), (w, h, 0, 0), "every frame covers the image");
        frames.push((f.buffer.to_vec(), f.delay));
    }
    (w, h, frames)
}

/// Fractions of the pixels in 4 × 4 × 4 colour bins.
fn histogram(rgba: &[u8]) -> Vec<f64> {
    let mut bins = vec![0.0; 64];
    let n = rgba.len() / 4;
    for p in rgba.chunks_exact(4) {
        bins[usize::from(p[0] >> 6) * 16 + usize::from(p[1] >> 6) * 4 + usize::from(p[2] >> 6)] += 1.0 / n as f64;
    }
    bins
}

fn l1(a: &[f64], b: &[f64]) -> f64 {
    a.iter().zip(b).map(|(x, y)| (x - y).abs()).sum()
}

#[test]
fn a_random_fetch_push_gif_has_a_frame_per_step_showing_the_scene_and_is_reproducible() {
    let tmp = tempfile::tempdir().unwrap();
    let a = tmp.path().join("a.gif");
    let args = |out: &Path, seed: &str| {
        let o = render(&[
            "--policy",
            "random",
            "--task",
            "fetch-push",
            "--episodes",
            "2",
            "--width",
            "240",
            "--height",
            "180",
            "--fps",
            "20",
            "--seed",
            seed,
            "--out",
            out.to_str().unwrap(),
        ]);
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        String::from_utf8_lossy(&o.stdout).into_owned()
    };
    let said = args(&a, "3");
    assert!(said.contains("102 frames 240×180") && said.contains("frames/s"), "{said}");
    let (w, h, frames) = decode(&a);
    assert_eq!((w, h, frames.len()), (240, 180, 2 * 51), "2 episodes × (reset + 50 steps)");
    assert!(frames.iter().all(|(_, delay)| *delay == 5), "20 fps is 5/100 s per frame");

    let reset = histogram(&frames[0].0);
    for (i, (rgba, _)) in frames.iter().enumerate() {
        let hist = histogram(rgba);
        let busy = hist.iter().filter(|&&f| f > 0.005).count();
        assert!(busy >= 6, "frame {i} is nearly one colour ({busy} colour bins above 0.5 %)");
        assert!(l1(&hist, &reset) < 0.6, "frame {i} does not look like the scene at reset: L1 {}", l1(&hist, &reset));
    }
    // The arm moves under random actions: most consecutive frames differ, and the last frame of
    // an episode is not its first.
    let changed = frames.windows(2).filter(|p| p[0].0 != p[1].0).count();
    assert!(changed > frames.len() / 2, "only {changed} of {} frame pairs differ", frames.len() - 1);
    assert_ne!(frames[0].0, frames[50].0);

    let again = tmp.path().join("b.gif");
    args(&again, "3");
    assert_eq!(std::fs::read(&a).unwrap(), std::fs::read(&again).unwrap(), "same seed, same bytes");
    let other = tmp.path().join("c.gif");
    args(&other, "4");
    assert_ne!(std::fs::read(&a).unwrap(), std::fs::read(&other).unwrap(), "another seed, other episodes");
}

#[test]
fn hand_reach_renders_the_hand() {
    let tmp = tempfile::tempdir().unwrap();
    let out = tmp.path().join("hand.gif");
    let o = render(&[
        "--policy",
        "random",
        "--task",
        "hand-reach",
        "--episodes",
        "1",
        "--width",
        "64",
        "--height",
        "64",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let (_, _, frames) = decode(&out);
    assert_eq!(frames.len(), 51);
    let busy = histogram(&frames[25].0).iter().filter(|&&f| f > 0.005).count();
    assert!(busy >= 4, "the hand frame is nearly one colour ({busy} bins)");
    assert_ne!(frames[0].0, frames[50].0, "the fingers move");
}

#[test]
fn an_export_renders_and_bad_input_is_one_line_with_exit_2() {
    let tmp = tempfile::tempdir().unwrap();
    let run = tmp.path().join("run");
    export::write_policy(&run.join("policy"), &PolicyExport::zero(TaskId::FetchReach, 8, 2, 7)).unwrap();
    let out = tmp.path().join("reach.gif");
    let o = render(&[
        "--checkpoint",
        run.to_str().unwrap(),
        "--episodes",
        "1",
        "--width",
        "48",
        "--height",
        "48",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    assert_eq!(decode(&out).2.len(), 51);

    let refused = |args: &[&str], needle: &str| {
        let o = render(args);
        let e = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {e}");
        // clap's own errors add a "For more information, try '--help'." hint line.
        let said: Vec<&str> =
            e.lines().filter(|l| !l.trim().is_empty() && !l.starts_with("For more information")).collect();
        assert!(e.contains(needle) && said.len() == 1, "{args:?}: {e}");
    };
    let gif = tmp.path().join("x.gif");
    let g = gif.to_str().unwrap();
    refused(&["--checkpoint", "/no/such/policy", "--out", g], "/no/such/policy");
    refused(&["--checkpoint", run.to_str().unwrap(), "--task", "hand-reach", "--out", g], "--task");
    refused(&["--policy", "random", "--out", g], "--task");
    refused(&["--policy", "random", "--task", "fetch-push", "--width", "5", "--out", g], "--width");
    refused(&["--policy", "random", "--task", "fetch-push", "--episodes", "0", "--out", g], "--episodes");
    refused(&["--policy", "random", "--task", "fetch-push", "--fps", "500", "--out", g], "--fps");
    refused(&["--policy", "random", "--task", "no-such-task", "--out", g], "no-such-task");
    assert!(!gif.exists(), "nothing written on bad input");
}

/// Rendering reads a copy of the state: the rendered trajectory is the unrendered one, bit for bit.
#[test]
fn rendering_does_not_change_the_physics() {
    let assets = tasks::find_assets_dir().unwrap();
    for task in [TaskId::FetchPickAndPlace, TaskId::HandReach] {
        let mut policy = PolicyExport::zero(task, 1, 1, 0).to_actor_policy().unwrap();
        let explore = Some(Explore { random_eps: 0.5, noise_eps: 0.2, max_u: 1.0 });
        let mut model = tasks::load_model(task, &assets).unwrap();
        mjrender::set_offscreen_size(&mut model, 640, 480).unwrap();
        let mut renderer = Renderer::new(model.clone(), 32, 32, camera_for(task)).unwrap();
        let mut plain_env = tasks::make_env(task, model.clone()).unwrap();
        let mut seen_env = tasks::make_env(task, model).unwrap();
        let (mut plain, mut seen) = (Episode::with_capacity(task, 50), Episode::with_capacity(task, 50));
        let mut scratch = Scratch::default();
        let (mut r1, mut r2) = (rand_chacha::ChaCha8Rng::seed_from_u64(9), rand_chacha::ChaCha8Rng::seed_from_u64(9));
        let mut frames = 0;
        for _ in 0..2 {
            rollout::run_episode(plain_env.as_mut(), &mut policy, explore, &mut r1, &mut scratch, &mut plain).unwrap();
            rollout::run_episode_observed(
                seen_env.as_mut(),
                &mut policy,
                explore,
                &mut r2,
                &mut scratch,
                &mut seen,
                |env, _| {
                    let _ = renderer.render(env.data(), &[], ("", ""));
                    frames += 1;
                },
            )
            .unwrap();
            let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
            assert_eq!(bits(&plain.obs), bits(&seen.obs), "{task}");
            assert_eq!(bits(&plain.ag), bits(&seen.ag), "{task}");
            assert_eq!(bits(&plain.actions), bits(&seen.actions), "{task}");
            assert_eq!(plain.success, seen.success, "{task}");
            assert_eq!(plain_env.data().qpos(), seen_env.data().qpos(), "{task}");
        }
        assert_eq!(frames, 102);
    }
}
