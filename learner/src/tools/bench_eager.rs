//! The baseline `erher-learner bench` measures on every machine: erher's DDPG update written the
//! way a user of libtorch writes it, eager ops and autograd through tch, on the same libtorch erher
//! links. The same networks (L × H ReLU layers, tanh actor output), losses, clipped targets, both
//! gradients taken before either network moves, Adam 1e-3 over each parameter tensor and polyak
//! 0.95 every 40 updates, as `deploy/bench_ddpg.py` does in PyTorch (which needs a Python with
//! torch, not always there). bf16 casts each layer's input, weight and bias to bfloat16 before
//! its matmul, with fp32 master weights and fp32 losses: what CPU autocast does for `linear`.

use tch::{Kind, Tensor};

use erher_common::config::Config;

use crate::ddpg::ResolvedPrecision;

/// One linear layer's weight `[out, in]` and bias `[out]`, leaves that require grad.
struct Linear {
    w: Tensor,
    b: Tensor,
}

/// An L × H ReLU MLP as a list of layers.
struct Net(Vec<Linear>);

impl Net {
    fn new(n_in: i64, n_out: i64, hidden: i64, layers: usize) -> Self {
        let mut dims = vec![n_in];
        dims.extend(std::iter::repeat_n(hidden, layers));
        dims.push(n_out);
        let opts = (Kind::Float, tch::Device::Cpu);
        Net(dims
            .windows(2)
            .map(|d| {
                let lim = (6.0 / (d[0] + d[1]) as f64).sqrt();
                let w = (Tensor::rand([d[1], d[0]], opts) * (2.0 * lim) - lim).set_requires_grad(true);
                Linear { w, b: Tensor::zeros([d[1]], opts).set_requires_grad(true) }
            })
            .collect())
    }

    /// A copy that does not require grad (a target network).
    fn detached_copy(&self) -> Self {
        Net(self.0.iter().map(|l| Linear { w: l.w.detach().copy(), b: l.b.detach().copy() }).collect())
    }

    fn params(&self) -> Vec<&Tensor> {
        self.0.iter().flat_map(|l| [&l.w, &l.b]).collect()
    }

    fn forward(&self, x: &Tensor, bf16: bool) -> Tensor {
        let last = self.0.len() - 1;
        let mut h = x.shallow_clone();
        for (i, l) in self.0.iter().enumerate() {
            h = if bf16 {
                h.to_kind(Kind::BFloat16).linear(&l.w.to_kind(Kind::BFloat16), Some(l.b.to_kind(Kind::BFloat16)))
            } else {
                h.linear(&l.w, Some(&l.b))
            };
            if i < last {
                h = h.relu();
            }
        }
        h.to_kind(Kind::Float)
    }
}

/// Adam's moments for one network's parameter tensors.
struct Adam {
    m: Vec<Tensor>,
    v: Vec<Tensor>,
    t: i32,
}

impl Adam {
    fn new(net: &Net) -> Self {
        let zeros = || net.params().iter().map(|p| p.zeros_like()).collect();
        Adam { m: zeros(), v: zeros(), t: 0 }
    }

    fn step(&mut self, net: &Net, grads: &[Tensor]) {
        const LR: f64 = 1e-3;
        const B1: f64 = 0.9;
        const B2: f64 = 0.999;
        const EPS: f64 = 1e-8;
        self.t += 1;
        let (c1, c2) = (1.0 - B1.powi(self.t), 1.0 - B2.powi(self.t));
        tch::no_grad(|| {
            for (((p, g), m), v) in net.params().into_iter().zip(grads).zip(&mut self.m).zip(&mut self.v) {
                *m *= B1;
                *m += g * (1.0 - B1);
                *v *= B2;
                *v += g.square() * (1.0 - B2);
                let step = (&*m / c1) / ((&*v / c2).sqrt() + EPS) * LR;
                let mut p = p.shallow_clone();
                p -= step;
            }
        });
    }
}

/// The eager update with a fixed random batch of normalized inputs, ready to time.
pub(crate) struct EagerUpdate {
    actor: Net,
    critic: Net,
    actor_t: Net,
    critic_t: Net,
    adam_a: Adam,
    adam_c: Adam,
    x: Tensor,
    x2: Tensor,
    u: Tensor,
    r: Tensor,
    bf16: bool,
    batch: usize,
    n: usize,
}

/// `-1 / (1 - gamma)`: the lowest return a target may take (baselines' clip_return).
const GAMMA: f64 = 0.98;

impl EagerUpdate {
    pub(crate) fn new(cfg: &Config, precision: ResolvedPrecision) -> Self {
        let s = cfg.task.spec();
        let (h, l) = (cfg.ddpg.hidden as i64, cfg.ddpg.layers);
        let (n_in, act, batch) = ((s.obs_dim + s.goal_dim) as i64, s.act_dim as i64, cfg.batch_size());
        tch::manual_seed(0);
        let actor = Net::new(n_in, act, h, l);
        let critic = Net::new(n_in + act, 1, h, l);
        let opts = (Kind::Float, tch::Device::Cpu);
        let b = batch as i64;
        let mut e = EagerUpdate {
            actor_t: actor.detached_copy(),
            critic_t: critic.detached_copy(),
            adam_a: Adam::new(&actor),
            adam_c: Adam::new(&critic),
            actor,
            critic,
            x: Tensor::randn([b, n_in], opts).clamp(-5.0, 5.0),
            x2: Tensor::randn([b, n_in], opts).clamp(-5.0, 5.0),
            u: Tensor::rand([b, act], opts) * 2.0 - 1.0,
            r: -Tensor::rand([b, 1], opts).gt(0.2).to_kind(Kind::Float),
            bf16: precision == ResolvedPrecision::Bf16,
            batch,
            n: 0,
        };
        for _ in 0..5 {
            e.step();
        }
        e
    }

    /// The critic's and the actor's losses of one update, then both Adam steps.
    pub(crate) fn step(&mut self) -> (f64, f64) {
        let bf = self.bf16;
        let y = tch::no_grad(|| {
            let a2 = self.actor_t.forward(&self.x2, bf).tanh();
            let q2 = self.critic_t.forward(&Tensor::cat(&[&self.x2, &a2], 1), bf);
            (&self.r + q2 * GAMMA).clamp(-1.0 / (1.0 - GAMMA), 0.0)
        });
        let q = self.critic.forward(&Tensor::cat(&[&self.x, &self.u], 1), bf);
        let lc = (&y - q).square().mean(Kind::Float);
        let pi = self.actor.forward(&self.x, bf).tanh();
        let la = -self.critic.forward(&Tensor::cat(&[&self.x, &pi], 1), bf).mean(Kind::Float)
            + pi.square().mean(Kind::Float);
        // Both gradients before either network moves (as erher's learner and baselines do).
        let gc = Tensor::run_backward(&[&lc], &self.critic.params(), false, false);
        let ga = Tensor::run_backward(&[&la], &self.actor.params(), false, false);
        self.adam_c.step(&self.critic, &gc);
        self.adam_a.step(&self.actor, &ga);
        self.n += 1;
        if self.n.is_multiple_of(40) {
            tch::no_grad(|| {
                for (t, s) in self
                    .actor_t
                    .params()
                    .into_iter()
                    .chain(self.critic_t.params())
                    .zip(self.actor.params().into_iter().chain(self.critic.params()))
                {
                    let _ = t.shallow_clone().lerp_(s, 0.05);
                }
            });
        }
        (lc.double_value(&[]), la.double_value(&[]))
    }

    /// Samples/s over `seconds` of updates.
    pub(crate) fn rate(&mut self, seconds: f64) -> f64 {
        let (t0, mut k) = (std::time::Instant::now(), 0usize);
        while t0.elapsed().as_secs_f64() < seconds {
            self.step();
            k += 1;
        }
        (k * self.batch) as f64 / t0.elapsed().as_secs_f64()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use erher_common::TaskId;

    /// A real update, not a stand-in: on its fixed batch the critic's loss falls and the target
    /// networks move only at the polyak step (update 40, counting the 5 warm-up updates).
    #[test]
    fn the_eager_update_learns_its_batch_and_moves_the_targets_every_40_updates() {
        let mut cfg = Config { task: TaskId::FetchReach, ..Config::default() };
        cfg.ddpg.hidden = 32;
        cfg.ddpg.batch_size = 64;
        let mut e = EagerUpdate::new(&cfg, ResolvedPrecision::Fp32);
        let first = e.step().0;
        let target0 = e.critic_t.0[0].w.copy();
        let mut last = first;
        for _ in 0..33 {
            last = e.step().0;
        }
        assert_eq!(e.n, 39);
        assert!(e.critic_t.0[0].w.equal(&target0), "the targets moved before the polyak step");
        e.step();
        assert!(!e.critic_t.0[0].w.equal(&target0), "the polyak step did not move the targets");
        assert!(last < 0.5 * first, "the critic's loss went from {first} to {last}");
    }
}
