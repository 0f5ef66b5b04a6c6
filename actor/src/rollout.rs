//! Rollouts: one episode of a task under the actor policy, with baselines' exploration.
//!
//! Exploration (baselines `ddpg.py`): `u = clip(π(o, g) + noise_eps·max_u·N(0, 1), ±max_u)`, then
//! with probability `random_eps` the action is replaced by `U(−max_u, max_u)`. Evaluation episodes
//! use the deterministic `π(o, g)`.

use erher_common::Episode;
use erher_common::policy::ActorPolicy;
use rand::Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::env::{EnvError, GoalEnv};

/// Exploration noise; `None` in [`run_episode`] means deterministic.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Explore {
    pub random_eps: f64,
    pub noise_eps: f64,
    pub max_u: f64,
}

/// Reusable per-env scratch buffers so the step loop does not allocate.
#[derive(Debug, Default)]
pub struct Scratch {
    o: Vec<f32>,
    g: Vec<f32>,
    a: Vec<f32>,
    a64: Vec<f64>,
}

fn push_f32(dst: &mut Vec<f32>, src: &[f64]) {
    dst.extend(src.iter().map(|&x| x as f32));
}

/// Runs one full episode (until the time limit) into `ep`, resetting the env with `rng`.
pub fn run_episode<R: Rng>(
    env: &mut dyn GoalEnv,
    policy: &mut ActorPolicy,
    explore: Option<Explore>,
    rng: &mut R,
    scratch: &mut Scratch,
    ep: &mut Episode,
) -> Result<(), EnvError> {
    run_episode_observed(env, policy, explore, rng, scratch, ep, |_, _| {})
}

/// [`run_episode`] calling `observe(env, t)` after the reset (t = 0) and after each step t; the
/// observer sees the env read-only, so it cannot change the trajectory (rendering uses this).
pub fn run_episode_observed<R: Rng>(
    env: &mut dyn GoalEnv,
    policy: &mut ActorPolicy,
    explore: Option<Explore>,
    rng: &mut R,
    scratch: &mut Scratch,
    ep: &mut Episode,
    mut observe: impl FnMut(&dyn GoalEnv, usize),
) -> Result<(), EnvError> {
    ep.clear();
    ep.task = env.task();
    let ad = env.task().spec().act_dim;
    scratch.a.resize(ad, 0.0);
    scratch.a64.resize(ad, 0.0);
    let obs = env.reset(rng);
    push_f32(&mut ep.obs, &obs.observation);
    push_f32(&mut ep.ag, &obs.achieved_goal);
    push_f32(&mut ep.goal, &obs.desired_goal);
    observe(&*env, 0);
    loop {
        let obs = env.obs();
        scratch.o.clear();
        scratch.g.clear();
        push_f32(&mut scratch.o, &obs.observation);
        push_f32(&mut scratch.g, &obs.desired_goal);
        policy.act(&scratch.o, &scratch.g, &mut scratch.a);
        for (a, a64) in scratch.a.iter_mut().zip(&mut scratch.a64) {
            let mut u = f64::from(*a);
            if let Some(x) = explore {
                let n: f64 = StandardNormal.sample(rng);
                u = (u + x.noise_eps * x.max_u * n).clamp(-x.max_u, x.max_u);
            }
            *a64 = u;
        }
        if let Some(x) = explore
            && rng.random::<f64>() < x.random_eps
        {
            for a64 in &mut scratch.a64 {
                *a64 = rng.random_range(-x.max_u..=x.max_u);
            }
        }
        let out = env.step(&scratch.a64)?;
        ep.actions.extend(scratch.a64.iter().map(|&x| x as f32));
        let obs = env.obs();
        push_f32(&mut ep.obs, &obs.observation);
        push_f32(&mut ep.ag, &obs.achieved_goal);
        ep.success.push(if out.is_success { 1.0 } else { 0.0 });
        observe(&*env, ep.success.len());
        if out.truncated {
            return Ok(());
        }
    }
}
