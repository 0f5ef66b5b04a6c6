//! DDPG on libtorch (CPU) with the OpenAI baselines HER defaults.
//!
//! Each network's parameters live in one flat 1-D leaf tensor in the layout of
//! [`erher_common::policy::MlpShape`]; layers are `narrow`/`view` slices of it. This makes the
//! weight broadcast a single copy, the target update one `lerp_`, and Adam (hand-written, since
//! tch cannot save optimizer state) three fused ops over one buffer, all of it checkpointable.
//!
//! Update (baselines `ddpg.py`): `y = clip(r + γ·Q'(o', g, π'(o', g)), −1/(1−γ), 0)`, critic loss
//! `mean((y − Q(o, g, u))²)`, actor loss `−mean(Q(o, g, π(o, g))) + λ·mean((π/max_u)²)`, both
//! gradients taken before either network moves.
//!
//! Tensor shapes are fixed by the validated config, so the panicking tch calls here cannot be
//! reached by bad input.

use erher_common::normalizer::{NormClip, NormStats};
use erher_common::policy::MlpShape;
use rand::Rng;
use tch::{Kind, Tensor};

use crate::replay::Batch;

/// DDPG hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DdpgParams {
    pub gamma: f64,
    pub polyak: f64,
    pub action_l2: f64,
    pub actor_lr: f64,
    pub critic_lr: f64,
    pub max_u: f64,
    pub clip: NormClip,
}

/// Adam with baselines' MpiAdam formula (ε outside the bias correction), over one flat tensor.
#[derive(Debug)]
pub struct Adam {
    pub lr: f64,
    pub beta1: f64,
    pub beta2: f64,
    pub eps: f64,
    pub m: Tensor,
    pub v: Tensor,
    pub t: u64,
}

impl Adam {
    pub fn new(n: usize, lr: f64) -> Self {
        Adam {
            lr,
            beta1: 0.9,
            beta2: 0.999,
            eps: 1e-8,
            m: Tensor::zeros([n as i64], (Kind::Float, tch::Device::Cpu)),
            v: Tensor::zeros([n as i64], (Kind::Float, tch::Device::Cpu)),
            t: 0,
        }
    }

    /// One step on `p` with gradient `g`.
    pub fn step(&mut self, p: &mut Tensor, g: &Tensor) {
        tch::no_grad(|| {
            self.t += 1;
            let t = self.t as f64;
            let a = self.lr * (1.0 - self.beta2.powf(t)).sqrt() / (1.0 - self.beta1.powf(t));
            let _ = self.m.lerp_(g, 1.0 - self.beta1);
            let _ = self.v.lerp_(&g.square(), 1.0 - self.beta2);
            let mut denom = self.v.sqrt();
            let _ = denom.g_add_scalar_(self.eps);
            let step = (&self.m / &denom) * (-a);
            let _ = p.g_add_(&step);
        });
    }
}

/// An MLP over a flat parameter tensor.
#[derive(Debug, Clone)]
pub struct Mlp {
    pub shape: MlpShape,
    layers: Vec<(usize, usize, usize, usize)>,
}

impl Mlp {
    pub fn new(shape: MlpShape) -> Self {
        let layers = shape.layers();
        Mlp { shape, layers }
    }

    /// Glorot-uniform weights and zero biases (baselines' xavier initializer).
    pub fn init_params<R: Rng>(&self, rng: &mut R) -> Vec<f32> {
        let mut p = vec![0.0f32; self.shape.n_params()];
        for &(w, _, i, o) in &self.layers {
            let lim = (6.0 / (i + o) as f64).sqrt();
            for x in &mut p[w..w + i * o] {
                *x = rng.random_range(-lim..lim) as f32;
            }
        }
        p
    }

    /// Forward pass; ReLU between layers; the output is `max_u·tanh` when `tanh_scale` is set.
    pub fn forward(&self, p: &Tensor, x: &Tensor, tanh_scale: Option<f64>) -> Tensor {
        let last = self.layers.len() - 1;
        let mut h = x.shallow_clone();
        for (li, &(w, b, i, o)) in self.layers.iter().enumerate() {
            let wt = p.narrow(0, w as i64, (i * o) as i64).view([o as i64, i as i64]);
            let bt = p.narrow(0, b as i64, o as i64);
            h = h.linear(&wt, Some(&bt));
            if li < last {
                h = h.relu();
            }
        }
        match tanh_scale {
            Some(m) => h.tanh() * m,
            None => h,
        }
    }
}

/// Losses and statistics of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct UpdateStats {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
    pub rows: usize,
}

/// Everything DDPG learns: networks, targets and optimizer state.
#[derive(Debug)]
pub struct Ddpg {
    pub params: DdpgParams,
    pub obs_dim: usize,
    pub goal_dim: usize,
    pub act_dim: usize,
    pub actor: Mlp,
    pub critic: Mlp,
    pub actor_p: Tensor,
    pub critic_p: Tensor,
    pub actor_t: Tensor,
    pub critic_t: Tensor,
    pub actor_opt: Adam,
    pub critic_opt: Adam,
    pub updates: u64,
    // Reused host buffers for normalized inputs.
    x: Vec<f32>,
    x2: Vec<f32>,
}

fn leaf(v: &[f32]) -> Tensor {
    Tensor::from_slice(v).set_requires_grad(true)
}

impl Ddpg {
    pub fn new<R: Rng>(
        obs_dim: usize,
        goal_dim: usize,
        act_dim: usize,
        hidden: usize,
        layers: usize,
        params: DdpgParams,
        rng: &mut R,
    ) -> Self {
        let actor = Mlp::new(MlpShape::new(obs_dim + goal_dim, hidden, layers, act_dim));
        let critic = Mlp::new(MlpShape::new(obs_dim + goal_dim + act_dim, hidden, layers, 1));
        let a0 = actor.init_params(rng);
        let c0 = critic.init_params(rng);
        Ddpg {
            params,
            obs_dim,
            goal_dim,
            act_dim,
            actor_opt: Adam::new(a0.len(), params.actor_lr),
            critic_opt: Adam::new(c0.len(), params.critic_lr),
            actor_p: leaf(&a0),
            critic_p: leaf(&c0),
            actor_t: Tensor::from_slice(&a0),
            critic_t: Tensor::from_slice(&c0),
            actor,
            critic,
            updates: 0,
            x: Vec::new(),
            x2: Vec::new(),
        }
    }

    /// Normalizes `[o, g]` rows of a batch into `out` (`n × (obs_dim + goal_dim)`).
    fn normalize_inputs(o: &[f32], g: &[f32], stats: (&NormStats, &NormStats), clip: NormClip, out: &mut Vec<f32>) {
        let (os, gs) = stats;
        let (od, gd) = (os.dim(), gs.dim());
        let n = o.len() / od;
        out.resize(n * (od + gd), 0.0);
        for i in 0..n {
            let row = &mut out[i * (od + gd)..(i + 1) * (od + gd)];
            let (ro, rg) = row.split_at_mut(od);
            os.normalize(&o[i * od..(i + 1) * od], clip, ro);
            gs.normalize(&g[i * gd..(i + 1) * gd], clip, rg);
        }
    }

    /// One gradient step on both networks from a raw batch. Returns `None` for an empty batch.
    pub fn update(&mut self, b: &Batch, os: &NormStats, gs: &NormStats) -> Option<UpdateStats> {
        let n = b.n;
        if n == 0 {
            return None;
        }
        let (od, gd, ad) = (self.obs_dim, self.goal_dim, self.act_dim);
        let pr = self.params;
        Self::normalize_inputs(&b.o[..n * od], &b.g[..n * gd], (os, gs), pr.clip, &mut self.x);
        Self::normalize_inputs(&b.o2[..n * od], &b.g[..n * gd], (os, gs), pr.clip, &mut self.x2);
        let nn = n as i64;
        let x = Tensor::from_slice(&self.x).view([nn, (od + gd) as i64]);
        let x2 = Tensor::from_slice(&self.x2).view([nn, (od + gd) as i64]);
        let u = Tensor::from_slice(&b.u[..n * ad]).view([nn, ad as i64]) / pr.max_u;
        let r = Tensor::from_slice(&b.r[..n]).view([nn, 1]);
        let clip_return = 1.0 / (1.0 - pr.gamma);

        let y = tch::no_grad(|| {
            let a2 = self.actor.forward(&self.actor_t, &x2, Some(pr.max_u));
            let q2 = self.critic.forward(&self.critic_t, &Tensor::cat(&[&x2, &(a2 / pr.max_u)], 1), None);
            (r + q2 * pr.gamma).clamp(-clip_return, 0.0)
        });
        let q = self.critic.forward(&self.critic_p, &Tensor::cat(&[&x, &u], 1), None);
        let critic_loss = (&y - &q).square().mean(Kind::Float);
        let gc = Tensor::run_backward(&[&critic_loss], &[&self.critic_p], false, false);

        let pi = self.actor.forward(&self.actor_p, &x, Some(pr.max_u));
        let pi_s = &pi / pr.max_u;
        let q_pi = self.critic.forward(&self.critic_p, &Tensor::cat(&[&x, &pi_s], 1), None);
        let actor_loss = -q_pi.mean(Kind::Float) + pi_s.square().mean(Kind::Float) * pr.action_l2;
        let ga = Tensor::run_backward(&[&actor_loss], &[&self.actor_p], false, false);

        self.critic_opt.step(&mut self.critic_p, &gc[0]);
        self.actor_opt.step(&mut self.actor_p, &ga[0]);
        self.updates += 1;
        Some(UpdateStats {
            critic_loss: critic_loss.double_value(&[]),
            actor_loss: actor_loss.double_value(&[]),
            mean_q: q.mean(Kind::Float).double_value(&[]),
            rows: n,
        })
    }

    /// `target ← polyak·target + (1 − polyak)·main` for both networks.
    pub fn update_targets(&mut self) {
        let w = 1.0 - self.params.polyak;
        tch::no_grad(|| {
            let _ = self.actor_t.lerp_(&self.actor_p, w);
            let _ = self.critic_t.lerp_(&self.critic_p, w);
        });
    }

    /// Copies the actor's parameters out (the weight broadcast payload).
    pub fn actor_params(&self) -> Vec<f32> {
        to_vec(&self.actor_p)
    }

    /// Deterministic actions `π(o, g)` for a batch of raw rows (used by tests and evaluation).
    pub fn act_batch(&self, o: &[f32], g: &[f32], os: &NormStats, gs: &NormStats) -> Vec<f32> {
        let n = o.len() / self.obs_dim;
        let mut x = Vec::new();
        Self::normalize_inputs(o, g, (os, gs), self.params.clip, &mut x);
        let xt = Tensor::from_slice(&x).view([n as i64, (self.obs_dim + self.goal_dim) as i64]);
        let a = tch::no_grad(|| self.actor.forward(&self.actor_p, &xt, Some(self.params.max_u)));
        to_vec(&a.reshape([-1]))
    }
}

/// Copies a float tensor into a Vec.
pub fn to_vec(t: &Tensor) -> Vec<f32> {
    let n = t.numel();
    let mut v = vec![0.0f32; n];
    t.detach().copy_data(&mut v, n);
    v
}

#[cfg(test)]
mod tests {
    use super::*;
    use erher_common::policy::ActorPolicy;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    fn params() -> DdpgParams {
        DdpgParams {
            gamma: 0.98,
            polyak: 0.95,
            action_l2: 1.0,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            max_u: 1.0,
            clip: NormClip::default(),
        }
    }

    fn batch(n: usize, od: usize, gd: usize, ad: usize, rng: &mut ChaCha8Rng) -> Batch {
        let mut b = Batch { n, ..Batch::default() };
        b.o = (0..n * od).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.o2 = (0..n * od).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.g = (0..n * gd).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.u = (0..n * ad).map(|_| rng.random_range(-1.0..1.0)).collect();
        b.r = (0..n).map(|i| if i % 3 == 0 { 0.0 } else { -1.0 }).collect();
        b
    }

    #[test]
    fn rust_forward_matches_libtorch_forward() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let d = Ddpg::new(10, 3, 4, 32, 3, params(), &mut rng);
        let (os, gs) = (NormStats::identity(10), NormStats::identity(3));
        let o: Vec<f32> = (0..10).map(|i| i as f32 * 0.1 - 0.5).collect();
        let g = vec![0.3, -0.2, 0.1];
        let tch_a = d.act_batch(&o, &g, &os, &gs);
        let mut pol = ActorPolicy::new(d.actor.shape.clone(), d.actor_params(), os, gs, NormClip::default(), 1.0)
            .expect("policy");
        let mut a = vec![0.0; 4];
        pol.act(&o, &g, &mut a);
        for (x, y) in a.iter().zip(&tch_a) {
            assert!((x - y).abs() < 1e-5, "{a:?} vs {tch_a:?}");
        }
    }

    #[test]
    fn critic_fits_a_constant_target_and_targets_move_by_polyak() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut p = params();
        p.gamma = 0.5;
        let mut d = Ddpg::new(4, 2, 2, 32, 2, p, &mut rng);
        let (os, gs) = (NormStats::identity(4), NormStats::identity(2));
        let b = batch(64, 4, 2, 2, &mut rng);
        let first = d.update(&b, &os, &gs).expect("stats").critic_loss;
        let mut last = first;
        for _ in 0..200 {
            last = d.update(&b, &os, &gs).expect("stats").critic_loss;
        }
        assert!(last < first * 0.5, "critic loss {first} → {last}");
        // Target update: exactly lerp by 1 − polyak.
        let before = to_vec(&d.actor_t);
        let main = d.actor_params();
        d.update_targets();
        let after = to_vec(&d.actor_t);
        for i in (0..before.len()).step_by(97) {
            let want = 0.95 * before[i] + 0.05 * main[i];
            assert!((after[i] - want).abs() < 1e-6);
        }
        assert_eq!(d.updates, 201);
    }

    #[test]
    fn adam_matches_the_closed_form_first_step() {
        let mut a = Adam::new(3, 0.1);
        let mut p = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let g = Tensor::from_slice(&[0.5f32, -1.0, 0.0]);
        a.step(&mut p, &g);
        // First step: m = 0.1 g, v = 0.001 g², a = 0.1·sqrt(0.001)/0.1 → step = −0.1·sign(g).
        let v = to_vec(&p);
        assert!((v[0] - 0.9).abs() < 1e-4 && (v[1] - 2.1).abs() < 1e-4 && (v[2] - 3.0).abs() < 1e-6, "{v:?}");
    }

    #[test]
    fn target_is_clipped_to_the_return_range() {
        // All rewards 0 and a critic forced positive: y must clip at 0, never above.
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let mut d = Ddpg::new(2, 1, 1, 8, 1, params(), &mut rng);
        tch::no_grad(|| {
            let _ = d.critic_t.g_mul_scalar_(0.0);
            let n = d.critic_t.numel() as i64;
            let _ = d.critic_t.narrow(0, n - 1, 1).fill_(100.0);
        });
        let mut b = batch(16, 2, 1, 1, &mut rng);
        b.r.iter_mut().for_each(|r| *r = 0.0);
        let (os, gs) = (NormStats::identity(2), NormStats::identity(1));
        let s = d.update(&b, &os, &gs).expect("stats");
        // With y clipped to 0 the loss is mean(Q²) of the untrained critic, not (100 − Q)².
        assert!(s.critic_loss < 100.0, "{}", s.critic_loss);
    }
}
