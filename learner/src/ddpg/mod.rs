//! DDPG on libtorch (CPU) with the OpenAI baselines HER defaults.
//!
//! Each network's parameters live in one flat fp32 tensor in the layout of
//! [`erher_common::policy::MlpShape`]; layers are `narrow`/`view` slices of it. This makes the
//! weight broadcast a single copy, the target update one `lerp_`, and Adam (hand-written, since
//! tch cannot save optimizer state) a few fused ops over one buffer, all of it checkpointable.
//!
//! Update (baselines `ddpg.py`): `y = clip(r + γ·Q'(o', g, π'(o', g)), −1/(1−γ), 0)`, critic loss
//! `mean((y − Q(o, g, u))²)`, actor loss `−mean(Q(o, g, π(o, g))) + λ·mean((π/max_u)²)`, both
//! gradients taken before either network moves. The passes are written out by hand over
//! preallocated buffers, in fp32 or bf16 ([`engine`]); no autograd graph is built.
//!
//! - [`mlp`]: layout, initialization and a plain forward pass;
//! - [`adam`]: the optimizer;
//! - [`engine`]: the forward/backward passes of one update.
//!
//! Tensor shapes are fixed by the validated config, so the panicking tch calls here cannot be
//! reached by bad input.

pub(crate) mod adam;
pub(crate) mod engine;
pub(crate) mod mlp;
pub(crate) mod precision;

use erher_common::config::Config;
use erher_common::normalizer::{NormClip, NormStats};
use erher_common::policy::MlpShape;
use rand::Rng;
use tch::Tensor;

pub(crate) use adam::Adam;
pub(crate) use engine::ResolvedPrecision;
use engine::{Coefs, Losses, Masters, Workspace};
pub(crate) use mlp::Mlp;

use crate::batch::Batch;

/// DDPG hyperparameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct DdpgParams {
    pub(crate) gamma: f64,
    pub(crate) polyak: f64,
    pub(crate) action_l2: f64,
    pub(crate) actor_lr: f64,
    pub(crate) critic_lr: f64,
    pub(crate) max_u: f64,
    pub(crate) clip: NormClip,
    pub(crate) precision: ResolvedPrecision,
    /// Threads of an update: in fp32 that many lanes share the batch's chunks, each on one
    /// libtorch thread, and with two or more the actor's and the critic's Adam steps run side
    /// by side; in bf16 libtorch's own threads over the whole batch
    /// ([`Ddpg::intra_op_threads`]).
    pub(crate) threads: usize,
}

/// Losses and statistics of one update.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct UpdateStats {
    pub(crate) critic_loss: f64,
    pub(crate) actor_loss: f64,
    pub(crate) mean_q: f64,
    pub(crate) rows: usize,
}

/// Everything DDPG learns: networks, targets and optimizer state.
#[derive(Debug)]
pub(crate) struct Ddpg {
    pub(crate) params: DdpgParams,
    pub(crate) obs_dim: usize,
    pub(crate) goal_dim: usize,
    pub(crate) act_dim: usize,
    pub(crate) actor: Mlp,
    pub(crate) critic: Mlp,
    /// fp32 masters. Replace their contents only in place (`copy_`): the update's buffers view
    /// them (a tensor moved elsewhere is noticed and the buffers rebuilt).
    pub(crate) actor_p: Tensor,
    pub(crate) critic_p: Tensor,
    pub(crate) actor_t: Tensor,
    pub(crate) critic_t: Tensor,
    pub(crate) actor_opt: Adam,
    pub(crate) critic_opt: Adam,
    pub(crate) updates: u64,
    ws: Option<Workspace>,
    // Reused host buffers for normalized inputs, scaled actions and rewards.
    x: Vec<f32>,
    x2: Vec<f32>,
    u: Vec<f32>,
}

impl Ddpg {
    /// The networks, optimizers and hyperparameters `cfg` asks for (its task's dimensions, its
    /// `[ddpg]` and the normalizer clip), updating in `precision`.
    pub(crate) fn for_config<R: Rng>(cfg: &Config, precision: ResolvedPrecision, rng: &mut R) -> Self {
        let (s, d) = (cfg.task.spec(), &cfg.ddpg);
        let params = DdpgParams {
            gamma: cfg.gamma(),
            polyak: d.polyak,
            action_l2: d.action_l2,
            actor_lr: d.actor_lr,
            critic_lr: d.critic_lr,
            max_u: d.max_u,
            clip: cfg.norm_clip(),
            precision,
            threads: cfg.train.threads,
        };
        Ddpg::new(s.obs_dim, s.goal_dim, s.act_dim, d.hidden, d.layers, params, rng)
    }

    pub(crate) fn new<R: Rng>(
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
            actor_p: Tensor::from_slice(&a0),
            critic_p: Tensor::from_slice(&c0),
            actor_t: Tensor::from_slice(&a0),
            critic_t: Tensor::from_slice(&c0),
            actor,
            critic,
            updates: 0,
            ws: None,
            x: Vec::new(),
            x2: Vec::new(),
            u: Vec::new(),
        }
    }

    /// The libtorch thread count the caller should set (`tch::set_num_threads`) for this
    /// learner's updates: 1 in fp32 (the parallelism is across lanes), `threads` in bf16.
    pub(crate) fn intra_op_threads(&self) -> i32 {
        match self.params.precision {
            ResolvedPrecision::Fp32 => 1,
            ResolvedPrecision::Bf16 => self.params.threads.max(1) as i32,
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

    /// Computes both gradients for a raw batch into the workspace (`None` for an empty batch).
    fn gradients(&mut self, b: &Batch, os: &NormStats, gs: &NormStats) -> Option<Losses> {
        let n = b.n;
        if n == 0 {
            return None;
        }
        let (od, gd, ad) = (self.obs_dim, self.goal_dim, self.act_dim);
        let pr = self.params;
        Self::normalize_inputs(&b.o[..n * od], &b.g[..n * gd], (os, gs), pr.clip, &mut self.x);
        Self::normalize_inputs(&b.o2[..n * od], &b.g[..n * gd], (os, gs), pr.clip, &mut self.x2);
        self.u.clear();
        self.u.extend(b.u[..n * ad].iter().map(|&v| (f64::from(v) / pr.max_u) as f32));
        let m =
            Masters { actor: &self.actor_p, critic: &self.critic_p, actor_t: &self.actor_t, critic_t: &self.critic_t };
        if !self.ws.as_ref().is_some_and(|ws| ws.fits(pr.precision, n, pr.threads, &m)) {
            // Grow to the largest batch (fp32: chunk) seen (a masked batch may be smaller than
            // the next one).
            let rows = engine::rows_per_chunk(pr.precision, n);
            let cap = self.ws.as_ref().map_or(rows, |ws| ws.cap.max(rows));
            self.ws = Some(Workspace::new(pr.precision, cap, pr.threads, &self.actor, &self.critic, od + gd, ad, &m));
        }
        let ws = self.ws.as_mut()?;
        let c = Coefs { gamma: pr.gamma, clip_return: 1.0 / (1.0 - pr.gamma), action_l2: pr.action_l2 };
        Some(ws.gradients(&m, c, &self.x, &self.x2, &self.u, &b.r[..n]))
    }

    /// One gradient step on both networks from a raw batch. Returns `None` for an empty batch.
    pub(crate) fn update(&mut self, b: &Batch, os: &NormStats, gs: &NormStats) -> Option<UpdateStats> {
        let l = self.gradients(b, os, gs)?;
        let ws = self.ws.as_ref()?;
        if ws.lanes() >= 2 {
            // The two networks' steps are independent element-wise passes: one per lane (fp32
            // with 2+ threads), so the other core does not idle through them (same bits).
            let (actor_g, actor_opt, actor_p) = (ws.actor_g.shallow_clone(), &mut self.actor_opt, &mut self.actor_p);
            std::thread::scope(|s| {
                s.spawn(move || {
                    tch::set_num_threads(1);
                    actor_opt.step(actor_p, &actor_g);
                });
                self.critic_opt.step(&mut self.critic_p, &ws.critic_g);
            });
        } else {
            self.critic_opt.step(&mut self.critic_p, &ws.critic_g);
            self.actor_opt.step(&mut self.actor_p, &ws.actor_g);
        }
        self.updates += 1;
        Some(UpdateStats { critic_loss: l.critic_loss, actor_loss: l.actor_loss, mean_q: l.mean_q, rows: b.n })
    }

    /// `target ← polyak·target + (1 − polyak)·main` for both networks.
    pub(crate) fn update_targets(&mut self) {
        let w = 1.0 - self.params.polyak;
        let _ = self.actor_t.lerp_(&self.actor_p, w);
        let _ = self.critic_t.lerp_(&self.critic_p, w);
    }

    /// Copies the actor's parameters out (the weight broadcast payload).
    pub(crate) fn actor_params(&self) -> Vec<f32> {
        to_vec(&self.actor_p)
    }

    #[cfg(test)]
    /// Deterministic actions `π(o, g)` for a batch of raw rows (used by tests and evaluation).
    pub(crate) fn act_batch(&self, o: &[f32], g: &[f32], os: &NormStats, gs: &NormStats) -> Vec<f32> {
        let n = o.len() / self.obs_dim;
        let mut x = Vec::new();
        Self::normalize_inputs(o, g, (os, gs), self.params.clip, &mut x);
        let xt = Tensor::from_slice(&x).view([n as i64, (self.obs_dim + self.goal_dim) as i64]);
        let a = self.actor.forward(&self.actor_p, &xt, Some(self.params.max_u));
        to_vec(&a.reshape([-1]))
    }
}

/// Copies a float tensor into a Vec.
pub(crate) fn to_vec(t: &Tensor) -> Vec<f32> {
    let t = t.to_kind(tch::Kind::Float);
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
    use tch::Kind;

    fn params(precision: ResolvedPrecision) -> DdpgParams {
        DdpgParams {
            gamma: 0.98,
            polyak: 0.95,
            action_l2: 1.0,
            actor_lr: 1e-3,
            critic_lr: 1e-3,
            max_u: 1.0,
            clip: NormClip::default(),
            precision,
            threads: 1,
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

    /// The update's gradients written with autograd, the way the learner computed them before
    /// the hand-written passes: the reference the engine must match.
    fn autograd_gradients(d: &Ddpg, b: &Batch, os: &NormStats, gs: &NormStats) -> (Vec<f32>, Vec<f32>, [f64; 3]) {
        let (od, gd, ad, n) = (d.obs_dim, d.goal_dim, d.act_dim, b.n as i64);
        let pr = d.params;
        let (mut x, mut x2) = (Vec::new(), Vec::new());
        Ddpg::normalize_inputs(&b.o, &b.g, (os, gs), pr.clip, &mut x);
        Ddpg::normalize_inputs(&b.o2, &b.g, (os, gs), pr.clip, &mut x2);
        let x = Tensor::from_slice(&x).view([n, (od + gd) as i64]);
        let x2 = Tensor::from_slice(&x2).view([n, (od + gd) as i64]);
        let u = Tensor::from_slice(&b.u).view([n, ad as i64]) / pr.max_u;
        let r = Tensor::from_slice(&b.r).view([n, 1]);
        let ap = d.actor_p.detach().copy().set_requires_grad(true);
        let cp = d.critic_p.detach().copy().set_requires_grad(true);
        let y = tch::no_grad(|| {
            let a2 = d.actor.forward(&d.actor_t, &x2, Some(pr.max_u));
            let q2 = d.critic.forward(&d.critic_t, &Tensor::cat(&[&x2, &(a2 / pr.max_u)], 1), None);
            (r + q2 * pr.gamma).clamp(-1.0 / (1.0 - pr.gamma), 0.0)
        });
        let q = d.critic.forward(&cp, &Tensor::cat(&[&x, &u], 1), None);
        let critic_loss = (&y - &q).square().mean(Kind::Float);
        let gc = Tensor::run_backward(&[&critic_loss], &[&cp], false, false);
        let pi = d.actor.forward(&ap, &x, Some(pr.max_u));
        let pi_s = &pi / pr.max_u;
        let q_pi = d.critic.forward(&cp, &Tensor::cat(&[&x, &pi_s], 1), None);
        let actor_loss = -q_pi.mean(Kind::Float) + pi_s.square().mean(Kind::Float) * pr.action_l2;
        let ga = Tensor::run_backward(&[&actor_loss], &[&ap], false, false);
        let stats =
            [critic_loss.double_value(&[]), actor_loss.double_value(&[]), q.mean(Kind::Float).double_value(&[])];
        (to_vec(&ga[0]), to_vec(&gc[0]), stats)
    }

    fn rel_err(a: &[f32], b: &[f32]) -> f64 {
        let num: f64 = a.iter().zip(b).map(|(x, y)| f64::from(x - y).powi(2)).sum();
        let den: f64 = b.iter().map(|y| f64::from(*y).powi(2)).sum();
        (num / den.max(1e-30)).sqrt()
    }

    /// A net that has trained a little, so ReLUs and Q values are not at their initial state.
    fn trained(precision: ResolvedPrecision, seed: u64) -> (Ddpg, Batch, NormStats, NormStats) {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let (od, gd, ad) = (10, 3, 4);
        let mut d = Ddpg::new(od, gd, ad, 64, 3, params(precision), &mut rng);
        let (os, gs) = (NormStats::identity(od), NormStats::identity(gd));
        let warm = batch(128, od, gd, ad, &mut rng);
        for i in 0..30 {
            d.update(&warm, &os, &gs);
            if i % 10 == 9 {
                d.update_targets();
            }
        }
        let b = batch(200, od, gd, ad, &mut rng);
        (d, b, os, gs)
    }

    #[test]
    fn fp32_passes_match_autograd() {
        let (mut d, b, os, gs) = trained(ResolvedPrecision::Fp32, 5);
        let (ga, gc, [cl, al, mq]) = autograd_gradients(&d, &b, &os, &gs);
        let l = d.gradients(&b, &os, &gs).expect("losses");
        let ws = d.ws.as_ref().expect("workspace");
        let (ea, ec) = (rel_err(&to_vec(&ws.actor_g), &ga), rel_err(&to_vec(&ws.critic_g), &gc));
        assert!(ea < 1e-5 && ec < 1e-5, "actor {ea:e}, critic {ec:e}");
        for (x, y) in [(l.critic_loss, cl), (l.actor_loss, al), (l.mean_q, mq)] {
            assert!((x - y).abs() <= 1e-5 * y.abs().max(1.0), "{l:?} vs {cl} {al} {mq}");
        }
    }

    /// bf16 matmuls round their inputs and outputs to 8 significant bits. From the same (briefly
    /// trained) state, one bf16 update must stay within 2 % (relative L2) of the fp32 update in
    /// the parameter step Adam takes, within 10 % (actor) and 5 % (critic) in the raw gradients
    /// (PyTorch's bf16 autocast is in the same range: 0.3–3 % per layer on untrained nets, the
    /// first layer worst), and within 1 % in the losses.
    #[test]
    fn a_bf16_update_stays_close_to_the_fp32_update() {
        let (mut d, b, os, gs) = trained(ResolvedPrecision::Fp32, 9);
        let state = |d: &Ddpg| {
            [&d.actor_p, &d.critic_p, &d.actor_opt.m, &d.actor_opt.v, &d.critic_opt.m, &d.critic_opt.v].map(to_vec)
        };
        let restore = |d: &mut Ddpg, s: &[Vec<f32>; 6], t: (u64, u64)| {
            let dst = [&mut d.actor_p, &mut d.critic_p, &mut d.actor_opt.m, &mut d.actor_opt.v];
            for (t, v) in dst.into_iter().zip(s) {
                t.copy_(&Tensor::from_slice(v));
            }
            d.critic_opt.m.copy_(&Tensor::from_slice(&s[4]));
            d.critic_opt.v.copy_(&Tensor::from_slice(&s[5]));
            (d.actor_opt.t, d.critic_opt.t) = t;
        };
        let (s0, t0) = (state(&d), (d.actor_opt.t, d.critic_opt.t));
        let l32 = d.update(&b, &os, &gs).expect("losses");
        let ws = d.ws.as_ref().expect("workspace");
        let (ga, gc) = (to_vec(&ws.actor_g), to_vec(&ws.critic_g));
        let (pa32, pc32) = (to_vec(&d.actor_p), to_vec(&d.critic_p));
        restore(&mut d, &s0, t0);
        d.params.precision = ResolvedPrecision::Bf16;
        let l16 = d.update(&b, &os, &gs).expect("losses");
        let ws = d.ws.as_ref().expect("workspace");
        let (ea, ec) = (rel_err(&to_vec(&ws.actor_g), &ga), rel_err(&to_vec(&ws.critic_g), &gc));
        let step =
            |after: &[f32], before: &[f32]| -> Vec<f32> { after.iter().zip(before).map(|(a, b)| a - b).collect() };
        let sa = rel_err(&step(&to_vec(&d.actor_p), &s0[0]), &step(&pa32, &s0[0]));
        let sc = rel_err(&step(&to_vec(&d.critic_p), &s0[1]), &step(&pc32, &s0[1]));
        println!("bf16 vs fp32: gradients actor {ea:.4}, critic {ec:.4}; steps actor {sa:.4}, critic {sc:.4}");
        assert!(ea < 0.10 && ec < 0.05, "gradients: actor {ea}, critic {ec}");
        assert!(sa < 0.02 && sc < 0.02, "steps: actor {sa}, critic {sc}");
        assert!(ea > 0.0 && ec > 0.0, "bf16 must actually round something");
        for (x, y) in [(l16.critic_loss, l32.critic_loss), (l16.actor_loss, l32.actor_loss)] {
            assert!((x - y).abs() <= 0.01 * y.abs(), "{l16:?} vs {l32:?}");
        }
        // The masters and Adam stay fp32.
        assert_eq!((d.actor_p.kind(), d.actor_opt.m.kind()), (Kind::Float, Kind::Float));
    }

    /// A batch of several fp32 chunks (512, 512, 276 rows), and a small one split in two halves
    /// (150, 150), give the autograd gradients, and the same bits whether one, two or three lanes
    /// share its chunks (each chunk has its own slot, summed in chunk order).
    #[test]
    fn chunks_match_autograd_and_lanes_do_not_change_a_bit() {
        for (rows, chunk) in [(1300, engine::FP32_CHUNK), (300, 150)] {
            assert_eq!(engine::chunk_rows(rows), chunk);
            let (d0, _, os, gs) = trained(ResolvedPrecision::Fp32, 6);
            let b = batch(rows, d0.obs_dim, d0.goal_dim, d0.act_dim, &mut ChaCha8Rng::seed_from_u64(60));
            let (ga, gc, [cl, _, mq]) = autograd_gradients(&d0, &b, &os, &gs);
            let mut runs = Vec::new();
            for lanes in [1, 2, 3] {
                let (mut d, _, _, _) = trained(ResolvedPrecision::Fp32, 6);
                d.params.threads = lanes;
                let l = d.gradients(&b, &os, &gs).expect("losses");
                let ws = d.ws.as_ref().expect("workspace");
                assert_eq!((ws.lanes(), ws.cap), (lanes, chunk));
                runs.push((l, to_vec(&ws.actor_g), to_vec(&ws.critic_g)));
            }
            let (l, a, c) = &runs[0];
            let (ea, ec) = (rel_err(a, &ga), rel_err(c, &gc));
            assert!(ea < 1e-5 && ec < 1e-5, "{rows} rows: actor {ea:e}, critic {ec:e}");
            assert!(
                (l.critic_loss - cl).abs() <= 1e-5 * cl.abs().max(1.0)
                    && (l.mean_q - mq).abs() <= 1e-5 * mq.abs().max(1.0)
            );
            for (i, r) in runs.iter().enumerate().skip(1) {
                assert!(r == &runs[0], "{rows} rows: {} lanes differ from one lane", i + 1);
            }
        }
    }

    #[test]
    fn whole_updates_are_bit_identical_whether_adam_runs_on_one_lane_or_two() {
        let mut runs = Vec::new();
        for lanes in [1, 2] {
            let (mut d, _, os, gs) = trained(ResolvedPrecision::Fp32, 9);
            d.params.threads = lanes;
            let mut rng = ChaCha8Rng::seed_from_u64(90);
            for _ in 0..3 {
                let b = batch(256, d.obs_dim, d.goal_dim, d.act_dim, &mut rng);
                d.update(&b, &os, &gs).expect("an update");
            }
            d.update_targets();
            let state = [
                &d.actor_p,
                &d.critic_p,
                &d.actor_t,
                &d.critic_t,
                &d.actor_opt.m,
                &d.actor_opt.v,
                &d.critic_opt.m,
                &d.critic_opt.v,
            ]
            .map(to_vec);
            runs.push((state, d.actor_opt.t, d.critic_opt.t));
        }
        assert_eq!((runs[1].1, runs[1].2), (33, 33), "30 warm-up steps and 3 more, both networks");
        assert!(runs[0] == runs[1], "two lanes (each network's Adam step on its own) differ from one");
    }

    #[test]
    fn chunks_are_512_rows_and_a_small_batch_is_halved_unless_tiny() {
        assert_eq!(
            [4096, 1300, 513, 512, 256, 129, 128, 127, 37].map(engine::chunk_rows),
            [512, 512, 512, 256, 128, 65, 64, 127, 37]
        );
    }

    #[test]
    fn bf16_batches_run_on_at_most_eight_shapes_per_octave() {
        assert_eq!(
            [1, 16, 17, 100, 200, 256, 257, 1000, 4096].map(engine::bf16_rows),
            [16, 16, 32, 112, 208, 256, 288, 1024, 4096]
        );
        for n in 1..=4096 {
            let rows = engine::bf16_rows(n);
            assert!(rows >= n && rows * 8 < n * 9 + 128, "{n} rows run on {rows}");
        }
        let shapes: std::collections::BTreeSet<usize> = (257..=512).map(engine::bf16_rows).collect();
        assert_eq!(shapes.len(), 8, "{shapes:?}");
    }

    /// A bf16 batch of 100 rows runs on 112: the 12 padding rows (here still holding a larger
    /// earlier batch) add nothing. The gradients and losses are the same bits as a fresh engine's
    /// (padding of zeros) and as close to the fp32 update on the 100 rows as any bf16 update.
    #[test]
    fn bf16_padding_rows_add_nothing_to_the_gradients_or_losses() {
        let (mut d, b, os, gs) = trained(ResolvedPrecision::Fp32, 12);
        let mut small = b.clone();
        small.n = 100;
        let l32 = d.gradients(&small, &os, &gs).expect("losses");
        let ws = d.ws.as_ref().expect("ws");
        let (a32, c32) = (to_vec(&ws.actor_g), to_vec(&ws.critic_g));
        d.params.precision = ResolvedPrecision::Bf16;
        d.ws = None;
        let mut big = batch(128, d.obs_dim, d.goal_dim, d.act_dim, &mut ChaCha8Rng::seed_from_u64(120));
        big.o.iter_mut().chain(big.o2.iter_mut()).for_each(|v| *v = *v * 30.0 + 7.0);
        big.r.iter_mut().for_each(|r| *r = -1.0);
        d.gradients(&big, &os, &gs).expect("losses");
        let stale = d.gradients(&small, &os, &gs).expect("losses");
        let ws = d.ws.as_ref().expect("ws");
        assert_eq!(ws.cap, 128);
        let (a_stale, c_stale) = (to_vec(&ws.actor_g), to_vec(&ws.critic_g));
        d.ws = None;
        let fresh = d.gradients(&small, &os, &gs).expect("losses");
        let ws = d.ws.as_ref().expect("ws");
        assert_eq!(ws.cap, 112, "100 rows run on 112");
        assert!(stale == fresh, "{stale:?} vs {fresh:?}");
        assert!(a_stale == to_vec(&ws.actor_g) && c_stale == to_vec(&ws.critic_g), "stale padding changed a gradient");
        let (ea, ec) = (rel_err(&a_stale, &a32), rel_err(&c_stale, &c32));
        println!("bf16 (100 rows on 112) vs fp32: gradients actor {ea:.4}, critic {ec:.4}");
        assert!(ea < 0.10 && ec < 0.05, "gradients: actor {ea}, critic {ec}");
        for (x, y) in
            [(fresh.critic_loss, l32.critic_loss), (fresh.actor_loss, l32.actor_loss), (fresh.mean_q, l32.mean_q)]
        {
            assert!((x - y).abs() <= 0.01 * y.abs(), "{fresh:?} vs {l32:?}");
        }
    }

    #[test]
    fn a_smaller_batch_reuses_the_buffers_and_matches_a_fresh_engine() {
        let (mut d, b, os, gs) = trained(ResolvedPrecision::Fp32, 3);
        let mut small = b.clone();
        small.n = 37;
        let l1 = d.gradients(&small, &os, &gs).expect("losses");
        let g1 = to_vec(&d.ws.as_ref().expect("ws").critic_g);
        d.ws = None;
        let l2 = d.gradients(&small, &os, &gs).expect("losses");
        let g2 = to_vec(&d.ws.as_ref().expect("ws").critic_g);
        assert_eq!((l1, g1), (l2, g2));
    }

    #[test]
    fn rust_forward_matches_libtorch_forward() {
        let mut rng = ChaCha8Rng::seed_from_u64(0);
        let d = Ddpg::new(10, 3, 4, 32, 3, params(ResolvedPrecision::Fp32), &mut rng);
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
        for precision in [ResolvedPrecision::Fp32, ResolvedPrecision::Bf16] {
            let mut rng = ChaCha8Rng::seed_from_u64(1);
            let mut p = params(precision);
            p.gamma = 0.5;
            let mut d = Ddpg::new(4, 2, 2, 32, 2, p, &mut rng);
            let (os, gs) = (NormStats::identity(4), NormStats::identity(2));
            let b = batch(64, 4, 2, 2, &mut rng);
            let first = d.update(&b, &os, &gs).expect("stats").critic_loss;
            let mut last = first;
            for _ in 0..200 {
                last = d.update(&b, &os, &gs).expect("stats").critic_loss;
            }
            assert!(last < first * 0.5, "{precision}: critic loss {first} → {last}");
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
    }

    #[test]
    fn target_is_clipped_to_the_return_range() {
        // All rewards 0 and a critic target forced to 100: y must clip at 0, never above.
        for precision in [ResolvedPrecision::Fp32, ResolvedPrecision::Bf16] {
            let mut rng = ChaCha8Rng::seed_from_u64(2);
            let mut d = Ddpg::new(2, 1, 1, 8, 1, params(precision), &mut rng);
            let _ = d.critic_t.g_mul_scalar_(0.0);
            let n = d.critic_t.numel() as i64;
            let _ = d.critic_t.narrow(0, n - 1, 1).fill_(100.0);
            let mut b = batch(16, 2, 1, 1, &mut rng);
            b.r.iter_mut().for_each(|r| *r = 0.0);
            let (os, gs) = (NormStats::identity(2), NormStats::identity(1));
            let s = d.update(&b, &os, &gs).expect("stats");
            // With y clipped to 0 the loss is mean(Q²) of the untrained critic, not (100 − Q)².
            assert!(s.critic_loss < 100.0, "{precision}: {}", s.critic_loss);
        }
    }

    #[test]
    fn moved_masters_are_noticed() {
        let (mut d, b, os, gs) = trained(ResolvedPrecision::Fp32, 4);
        let before = d.gradients(&b, &os, &gs).expect("losses");
        // Replacing a master (not in place) must not leave the engine reading the old tensor.
        d.critic_p = d.critic_p.copy().g_mul_scalar(0.5);
        let after = d.gradients(&b, &os, &gs).expect("losses");
        assert_ne!(before.mean_q, after.mean_q);
        let (_, _, [_, _, mq]) = autograd_gradients(&d, &b, &os, &gs);
        assert!((after.mean_q - mq).abs() < 1e-5 * mq.abs().max(1.0));
    }
}
