//! The DDPG update as explicit forward and backward passes over preallocated buffers.
//!
//! No autograd graph is built: every activation, gradient and parameter copy lives in a buffer
//! made once for the batch size, each layer is one `addmm` (bias fused) plus an in-place ReLU,
//! and each backward step is one matmul for the weights, one for the bias (a row of ones times
//! the gradient) and one for the input, with the ReLU mask applied in place. So an update
//! allocates only a few scalar-sized tensors, whatever the batch.
//!
//! Precision ([`ResolvedPrecision`]): in `Fp32` every buffer is fp32 and the parameter "copies"
//! are the master tensors themselves. In `Bf16` the master weights stay fp32 and are cast to bf16
//! once per update (one cast per network, not one per use); inputs, activations and gradients of
//! the matmuls are bf16 (AMX tiles on CPUs that have them), and the weight gradients are cast
//! back to fp32 once per network for Adam. What bf16 would round too coarsely stays fp32: the
//! critic's last layer (Q values reach −50, where bf16 steps by 0.25), the TD target, both
//! losses and everything Adam touches.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Mutex, PoisonError};

use tch::{Kind, Tensor};

use super::mlp::Mlp;

/// The precision an update actually runs in (the config's `auto` resolved).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub(crate) enum ResolvedPrecision {
    Fp32,
    Bf16,
}

impl ResolvedPrecision {
    pub(crate) fn kind(self) -> Kind {
        match self {
            ResolvedPrecision::Fp32 => Kind::Float,
            ResolvedPrecision::Bf16 => Kind::BFloat16,
        }
    }
}

impl std::fmt::Display for ResolvedPrecision {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            ResolvedPrecision::Fp32 => "fp32",
            ResolvedPrecision::Bf16 => "bf16",
        })
    }
}

/// One linear layer as views into a flat tensor: weight `[out, in]`, bias `[out]` and `[1, out]`.
struct Linear {
    w: Tensor,
    b: Tensor,
    b_row: Tensor,
}

fn linears(flat: &Tensor, mlp: &Mlp) -> Vec<Linear> {
    mlp.layers
        .iter()
        .map(|&(w, b, i, o)| Linear {
            w: flat.narrow(0, w as i64, (i * o) as i64).view([o as i64, i as i64]),
            b: flat.narrow(0, b as i64, o as i64),
            b_row: flat.narrow(0, b as i64, o as i64).view([1, o as i64]),
        })
        .collect()
}

/// The fp32 master tensors an update reads and writes.
pub(crate) struct Masters<'a> {
    pub(crate) actor: &'a Tensor,
    pub(crate) critic: &'a Tensor,
    pub(crate) actor_t: &'a Tensor,
    pub(crate) critic_t: &'a Tensor,
}

impl Masters<'_> {
    fn ptrs(&self) -> [usize; 4] {
        [self.actor, self.critic, self.actor_t, self.critic_t].map(|t| t.data_ptr() as usize)
    }
}

/// Buffers of one row count: `n`-row views of the workspace's capacity buffers.
struct Rows {
    n: usize,
    x: Tensor,
    x2: Tensor,
    xu: Tensor,
    xu_obs: Tensor,
    xu_act: Tensor,
    x2a: Tensor,
    x2a_obs: Tensor,
    x2a_act: Tensor,
    xpi: Tensor,
    xpi_obs: Tensor,
    xpi_act: Tensor,
    r: Tensor,
    y: Tensor,
    q: Tensor,
    q2: Tensor,
    qpi: Tensor,
    dq: Tensor,
    /// Actor hidden activations (also the actor target's during the target pass).
    act_h: Vec<Tensor>,
    act_z: Tensor,
    /// Critic hidden activations but the last (also the critic target's), in the update's kind.
    crit_h: Vec<Tensor>,
    /// The critic's last hidden layer, fp32.
    crit_last: Tensor,
    pi_h: Vec<Tensor>,
    pi_last: Tensor,
    /// Pre-activation scratch of the critic's last hidden layer (bf16 only).
    z_last: Option<Tensor>,
    g_a: Tensor,
    g_b: Tensor,
    /// fp32 outer-product scratch (bf16 only; `g_a` itself in fp32).
    g32: Option<Tensor>,
    gz: Tensor,
    dact: Tensor,
    /// The actor's output `π/max_u = tanh(z)` and its gradients, fp32: `1 − tanh²` near
    /// saturation and the sum of the critic and action-penalty gradients cancel too much for bf16.
    pi32: Tensor,
    dpi32: Tensor,
    gz32: Tensor,
    ones: Tensor,
    ones32: Tensor,
}

/// Preallocated state of the update for one batch capacity, precision and lane count.
pub(crate) struct Workspace {
    precision: ResolvedPrecision,
    pub(crate) cap: usize,
    actor: Mlp,
    critic: Mlp,
    /// Pointers of the masters the views below were made from (rebuilt if they move).
    master_ptrs: [usize; 4],
    // Parameter copies in the update's kind (the masters themselves in fp32).
    actor_k: Tensor,
    critic_k: Tensor,
    actor_tk: Tensor,
    critic_tk: Tensor,
    /// A batch's gradients, fp32: the sum of its chunks' slots, in chunk order.
    pub(crate) actor_g: Tensor,
    pub(crate) critic_g: Tensor,
    /// fp32 view of the critic's last-layer gradient inside `critic_g`.
    c_glast: Linear,
    lanes: Vec<Lane>,
    /// One per chunk of the largest batch seen.
    slots: Vec<Mutex<Slot>>,
}

/// What one thread works with: its own views of the parameter copies (tensors are `Send`, not
/// `Sync`) and its own row buffers.
struct Lane {
    d_in: usize,
    act: usize,
    a_k: Vec<Linear>,
    c_k: Vec<Linear>,
    at_k: Vec<Linear>,
    ct_k: Vec<Linear>,
    /// The critic's and critic target's last layer, fp32 views of the masters.
    c_last: Linear,
    ct_last: Linear,
    full: Rows,
    rows: Option<Rows>,
    /// bf16: a chunk runs on [`bf16_rows`] rows, the real ones then zero-gradient padding.
    pad: bool,
}

/// One chunk's gradients (in the update's kind; the critic's last layer in fp32) and loss sums.
/// Every chunk of a batch has its own slot, written once by whichever lane takes the chunk, so
/// the batch's sum is taken in chunk order and does not depend on the lanes or their timing. In
/// fp32 the first slot is the batch's gradient tensors themselves (the other chunks add to it).
struct Slot {
    actor: Tensor,
    critic: Tensor,
    a_g: Vec<Linear>,
    c_g: Vec<Linear>,
    glast_w: Tensor,
    glast_b: Tensor,
    sums: Sums,
}

impl Slot {
    fn new(kind: Kind, actor: &Mlp, critic: &Mlp) -> Slot {
        let (na, nc) = (actor.shape.n_params() as i64, critic.shape.n_params() as i64);
        Slot::over(zeros(&[na], kind), zeros(&[nc], kind), actor, critic)
    }

    /// A slot writing into the flat gradient tensors `a` and `c`.
    fn over(a: Tensor, c: Tensor, actor: &Mlp, critic: &Mlp) -> Slot {
        let hidden = actor.shape.0[1] as i64;
        Slot {
            a_g: linears(&a, actor),
            c_g: linears(&c, critic),
            actor: a,
            critic: c,
            glast_w: zeros(&[1, hidden], Kind::Float),
            glast_b: zeros(&[1, 1], Kind::Float),
            sums: Sums::default(),
        }
    }
}
/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub(crate) struct Losses {
    pub(crate) critic_loss: f64,
    pub(crate) actor_loss: f64,
    pub(crate) mean_q: f64,
}

/// Constants of the update.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Coefs {
    pub(crate) gamma: f64,
    pub(crate) clip_return: f64,
    pub(crate) action_l2: f64,
}

fn zeros(shape: &[i64], kind: Kind) -> Tensor {
    Tensor::zeros(shape, (kind, tch::Device::Cpu))
}

impl Rows {
    fn alloc(cap: usize, d_in: usize, act: usize, hidden: usize, layers: usize, kind: Kind) -> Rows {
        let (c, d, a, h) = (cap as i64, d_in as i64, act as i64, hidden as i64);
        let k = |s: &[i64]| zeros(s, kind);
        let f = |s: &[i64]| zeros(s, Kind::Float);
        let bf16 = kind != Kind::Float;
        let (xu, x2a, xpi) = (k(&[c, d + a]), k(&[c, d + a]), k(&[c, d + a]));
        let g_a = k(&[c, h]);
        Rows {
            n: cap,
            x: k(&[c, d]),
            x2: k(&[c, d]),
            xu_obs: xu.narrow(1, 0, d),
            xu_act: xu.narrow(1, d, a),
            x2a_obs: x2a.narrow(1, 0, d),
            x2a_act: x2a.narrow(1, d, a),
            xpi_obs: xpi.narrow(1, 0, d),
            xpi_act: xpi.narrow(1, d, a),
            xu,
            x2a,
            xpi,
            r: f(&[c, 1]),
            y: f(&[c, 1]),
            q: f(&[c, 1]),
            q2: f(&[c, 1]),
            qpi: f(&[c, 1]),
            dq: f(&[c, 1]),
            act_h: (0..layers).map(|_| k(&[c, h])).collect(),
            act_z: k(&[c, a]),
            crit_h: (0..layers - 1).map(|_| k(&[c, h])).collect(),
            crit_last: f(&[c, h]),
            pi_h: (0..layers - 1).map(|_| k(&[c, h])).collect(),
            pi_last: f(&[c, h]),
            z_last: bf16.then(|| k(&[c, h])),
            g32: bf16.then(|| f(&[c, h])),
            g_a,
            g_b: k(&[c, h]),
            gz: k(&[c, a]),
            dact: k(&[c, a]),
            pi32: f(&[c, a]),
            dpi32: f(&[c, a]),
            gz32: f(&[c, a]),
            ones: Tensor::ones([1, c], (kind, tch::Device::Cpu)),
            ones32: Tensor::ones([1, c], (Kind::Float, tch::Device::Cpu)),
        }
    }

    /// The first `n` rows of every buffer (views; `n` ≤ the capacity).
    fn first(&self, n: usize) -> Rows {
        let n64 = n as i64;
        let r = |t: &Tensor| t.narrow(0, 0, n64);
        let cols = |t: &Tensor| t.narrow(1, 0, n64);
        let rv = |v: &[Tensor]| v.iter().map(r).collect();
        Rows {
            n,
            x: r(&self.x),
            x2: r(&self.x2),
            xu: r(&self.xu),
            xu_obs: r(&self.xu_obs),
            xu_act: r(&self.xu_act),
            x2a: r(&self.x2a),
            x2a_obs: r(&self.x2a_obs),
            x2a_act: r(&self.x2a_act),
            xpi: r(&self.xpi),
            xpi_obs: r(&self.xpi_obs),
            xpi_act: r(&self.xpi_act),
            r: r(&self.r),
            y: r(&self.y),
            q: r(&self.q),
            q2: r(&self.q2),
            qpi: r(&self.qpi),
            dq: r(&self.dq),
            act_h: rv(&self.act_h),
            act_z: r(&self.act_z),
            crit_h: rv(&self.crit_h),
            crit_last: r(&self.crit_last),
            pi_h: rv(&self.pi_h),
            pi_last: r(&self.pi_last),
            z_last: self.z_last.as_ref().map(r),
            g_a: r(&self.g_a),
            g_b: r(&self.g_b),
            g32: self.g32.as_ref().map(r),
            gz: r(&self.gz),
            dact: r(&self.dact),
            pi32: r(&self.pi32),
            dpi32: r(&self.dpi32),
            gz32: r(&self.gz32),
            ones: cols(&self.ones),
            ones32: cols(&self.ones32),
        }
    }
}

/// `hidden[l] = relu(lin[l](input or hidden[l−1]))` for every buffer in `hidden`.
fn forward_hidden(lin: &[Linear], input: &Tensor, hidden: &mut [Tensor]) {
    for (l, layer) in lin.iter().enumerate().take(hidden.len()) {
        let (done, rest) = hidden.split_at_mut(l);
        let inp = done.last().unwrap_or(input);
        let _ = layer.b.addmm_out(&rest[0], inp, &layer.w.tr());
        let _ = rest[0].relu_();
    }
}

/// The critic's hidden layers for `input`: the first `L−1` into `hidden` (update kind), the last
/// into `last` (fp32), through `z_last` when the kinds differ.
fn critic_hidden(lin: &[Linear], input: &Tensor, hidden: &mut [Tensor], last: &mut Tensor, z_last: Option<&Tensor>) {
    forward_hidden(lin, input, hidden);
    let l = hidden.len();
    let inp = hidden.last().unwrap_or(input);
    match z_last {
        None => {
            let _ = lin[l].b.addmm_out(last, inp, &lin[l].w.tr());
            let _ = last.relu_();
        }
        Some(z) => {
            let mut z = z.shallow_clone();
            let _ = lin[l].b.addmm_out(&z, inp, &lin[l].w.tr());
            let _ = z.relu_();
            last.copy_(&z);
        }
    }
}

/// Backpropagates `g`, the gradient at the pre-activation of layer `top`, down through layers
/// `top, top−1, …, 1` (`hidden[l]` is the ReLU output of layer `l`), adding each layer's weight
/// and bias gradients to `grads` when given. Returns the buffer holding the gradient at the
/// pre-activation of layer 0 (`other` is the second buffer of the ping-pong).
fn backward_hidden(
    lin: &[Linear],
    grads: Option<&[Linear]>,
    hidden: &[Tensor],
    top: usize,
    ones: &Tensor,
    mut g: Tensor,
    mut other: Tensor,
) -> Tensor {
    for l in (1..=top).rev() {
        let inp = &hidden[l - 1];
        if let Some(gr) = grads {
            write_grads(&gr[l], &g, inp, ones);
        }
        let _ = g.mm_out(&other, &lin[l].w);
        let _ = inp.threshold_backward_grad_input(&other, &other, 0.0);
        std::mem::swap(&mut g, &mut other);
    }
    g
}

impl Workspace {
    /// `lanes` threads share a batch's chunks (fp32; bf16 runs one chunk on one lane).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn new(
        precision: ResolvedPrecision,
        cap: usize,
        lanes: usize,
        actor: &Mlp,
        critic: &Mlp,
        obs_goal: usize,
        act: usize,
        m: &Masters<'_>,
    ) -> Workspace {
        let kind = precision.kind();
        let layers = actor.layers.len() - 1;
        let hidden = actor.shape.0[1];
        let copy = |t: &Tensor| if kind == Kind::Float { t.shallow_clone() } else { t.to_kind(kind) };
        let (actor_k, critic_k, actor_tk, critic_tk) =
            (copy(m.actor), copy(m.critic), copy(m.actor_t), copy(m.critic_t));
        let (na, nc) = (actor.shape.n_params() as i64, critic.shape.n_params() as i64);
        let (actor_g, critic_g) = (zeros(&[na], Kind::Float), zeros(&[nc], Kind::Float));
        let last = |v: Vec<Linear>| v.into_iter().last().expect("an MLP has a layer");
        let c_glast = last(linears(&critic_g, critic));
        let lanes = if precision == ResolvedPrecision::Fp32 { lanes.max(1) } else { 1 };
        let lanes = (0..lanes)
            .map(|_| Lane {
                d_in: obs_goal,
                act,
                a_k: linears(&actor_k, actor),
                c_k: linears(&critic_k, critic),
                at_k: linears(&actor_tk, actor),
                ct_k: linears(&critic_tk, critic),
                c_last: last(linears(m.critic, critic)),
                ct_last: last(linears(m.critic_t, critic)),
                full: Rows::alloc(cap, obs_goal, act, hidden, layers, kind),
                rows: None,
                pad: precision == ResolvedPrecision::Bf16,
            })
            .collect();
        Workspace {
            precision,
            cap,
            actor: actor.clone(),
            critic: critic.clone(),
            master_ptrs: m.ptrs(),
            actor_k,
            critic_k,
            actor_tk,
            critic_tk,
            actor_g,
            critic_g,
            c_glast,
            lanes,
            slots: Vec::new(),
        }
    }

    /// How many lanes share a batch's chunks.
    pub(crate) fn lanes(&self) -> usize {
        self.lanes.len()
    }

    /// Whether this workspace serves `precision`, `n` rows, `lanes` lanes and these masters.
    pub(crate) fn fits(&self, precision: ResolvedPrecision, n: usize, lanes: usize, m: &Masters<'_>) -> bool {
        let fp32 = precision == ResolvedPrecision::Fp32;
        self.precision == precision
            && rows_per_chunk(precision, n) <= self.cap
            && (!fp32 || self.lanes.len() == lanes.max(1))
            && self.master_ptrs == m.ptrs()
    }

    /// Computes both networks' gradients (into [`Self::actor_g`] / [`Self::critic_g`], fp32) for
    /// `n` rows of normalized inputs `x = [o, g]`, `x2 = [o', g]`, scaled actions `u = a/max_u`
    /// and rewards `r`. Both gradients are taken before either network moves (baselines).
    ///
    /// In fp32 the rows go through in chunks of [`chunk_rows`] rows: the activations of a chunk
    /// stay in the core's cache, which large fp32 batches otherwise thrash. The lanes take chunks
    /// from a shared counter (a lane the actor's process preempts just takes fewer), each chunk
    /// into its own slot, and the slots are summed in chunk order, so the result is the same for
    /// any number of lanes. bf16 runs the whole batch at once on one lane (its gradients are
    /// summed by the matmul in fp32, not across chunks in bf16), with libtorch's own threads.
    pub(crate) fn gradients(
        &mut self,
        m: &Masters<'_>,
        c: Coefs,
        x: &[f32],
        x2: &[f32],
        u: &[f32],
        r: &[f32],
    ) -> Losses {
        let n = r.len();
        let (d, a) = (self.lanes[0].d_in, self.lanes[0].act);
        if self.precision == ResolvedPrecision::Bf16 {
            for (dst, src) in [
                (&mut self.actor_k, m.actor),
                (&mut self.critic_k, m.critic),
                (&mut self.actor_tk, m.actor_t),
                (&mut self.critic_tk, m.critic_t),
            ] {
                dst.copy_(src);
            }
        }
        let cap = rows_per_chunk(self.precision, n);
        debug_assert!(cap <= self.cap, "the workspace fits the batch");
        let chunks = n.div_ceil(cap);
        while self.slots.len() < chunks {
            // In fp32 the first chunk writes the batch's gradient itself: no copy for one chunk.
            let slot = if self.slots.is_empty() && self.precision == ResolvedPrecision::Fp32 {
                Slot::over(self.actor_g.shallow_clone(), self.critic_g.shallow_clone(), &self.actor, &self.critic)
            } else {
                Slot::new(self.precision.kind(), &self.actor, &self.critic)
            };
            self.slots.push(Mutex::new(slot));
        }
        let slots = &self.slots[..chunks];
        let part = |i: usize| {
            let (start, len) = (i * cap, (n - i * cap).min(cap));
            fn rows(v: &[f32], w: usize, start: usize, len: usize) -> &[f32] {
                &v[start * w..(start + len) * w]
            }
            [rows(x, d, start, len), rows(x2, d, start, len), rows(u, a, start, len), rows(r, 1, start, len)]
        };
        let next = AtomicUsize::new(0);
        let work = |lane: &mut Lane| loop {
            let i = next.fetch_add(1, Ordering::Relaxed);
            if i >= chunks {
                break;
            }
            let mut slot = slots[i].lock().unwrap_or_else(PoisonError::into_inner);
            lane.chunk(c, n, part(i), &mut slot);
        };
        let used = self.lanes.len().min(chunks);
        if let Some((first, rest)) = self.lanes[..used].split_first_mut() {
            std::thread::scope(|s| {
                for lane in rest {
                    s.spawn(|| {
                        // libtorch's thread count is per thread: one per lane.
                        tch::set_num_threads(1);
                        work(lane)
                    });
                }
                work(first);
            });
        }
        // The batch's fp32 gradients and loss sums, in chunk order.
        let mut sums = Sums::default();
        let mut gw = self.c_glast.w.shallow_clone();
        let mut gb = self.c_glast.b_row.shallow_clone();
        for (i, slot) in slots.iter().enumerate() {
            let slot = slot.lock().unwrap_or_else(PoisonError::into_inner);
            if i == 0 {
                if slot.actor.data_ptr() != self.actor_g.data_ptr() {
                    self.actor_g.copy_(&slot.actor);
                    self.critic_g.copy_(&slot.critic);
                }
                gw.copy_(&slot.glast_w);
                gb.copy_(&slot.glast_b);
            } else {
                let _ = self.actor_g.g_add_(&slot.actor);
                let _ = self.critic_g.g_add_(&slot.critic);
                let _ = gw.g_add_(&slot.glast_w);
                let _ = gb.g_add_(&slot.glast_b);
            }
            sums.add(&slot.sums);
        }
        let n = n as f64;
        Losses {
            critic_loss: sums.sq_err / n,
            actor_loss: -sums.q_pi / n + c.action_l2 * sums.pi_sq / (n * a as f64),
            mean_q: sums.q / n,
        }
    }
}

impl Lane {
    /// One chunk of `[x, x2, u, r]` rows of a batch of `n_total`: its share of both gradients
    /// and of the loss sums, into `slot`.
    fn chunk(&mut self, c: Coefs, n_total: usize, [x, x2, u, r]: [&[f32]; 4], slot: &mut Slot) {
        let (d, a) = (self.d_in as i64, self.act as i64);
        let n = r.len();
        let real = n as i64;
        // The matmuls run on `nn` rows: in bf16 the real ones and then padding, whose rows of
        // the loss gradients are zeroed below, so they add exactly nothing to a weight or bias
        // gradient and nothing to the loss sums (taken over the real rows).
        let nn = if self.pad { bf16_rows(n) as i64 } else { real };
        if self.rows.as_ref().is_none_or(|rows| rows.n as i64 != nn) {
            self.rows = Some(self.full.first(nn as usize));
        }
        let Some(rw) = self.rows.as_mut() else { unreachable!("rows set just above") };
        let head = |t: &Tensor| t.narrow(0, 0, real);
        let zero_tail = |t: &Tensor| {
            if nn > real {
                let _ = t.narrow(0, real, nn - real).zero_();
            }
        };

        // Inputs (one host → tensor copy each, cast to the update's kind on the way).
        let xt = Tensor::from_slice(x).view([real, d]);
        let x2t = Tensor::from_slice(x2).view([real, d]);
        let ut = Tensor::from_slice(u).view([real, a]);
        for (dst, src) in [
            (&rw.x, &xt),
            (&rw.xu_obs, &xt),
            (&rw.xpi_obs, &xt),
            (&rw.x2, &x2t),
            (&rw.x2a_obs, &x2t),
            (&rw.xu_act, &ut),
        ] {
            head(dst).copy_(src);
        }
        head(&rw.r).copy_(&Tensor::from_slice(r).view([real, 1]));
        let layers = rw.act_h.len();
        let total = n_total as f64;

        // Target: y = clip(r + γ·Q'(x2, π'(x2)), −1/(1−γ), 0).
        forward_hidden(&self.at_k, &rw.x2, &mut rw.act_h);
        let _ = self.at_k[layers].b.addmm_out(&rw.act_z, &rw.act_h[layers - 1], &self.at_k[layers].w.tr());
        let _ = rw.act_z.tanh_out(&rw.x2a_act);
        critic_hidden(&self.ct_k, &rw.x2a, &mut rw.crit_h, &mut rw.crit_last, rw.z_last.as_ref());
        let _ = self.ct_last.b.addmm_out(&rw.q2, &rw.crit_last, &self.ct_last.w.tr());
        rw.y.copy_(&rw.q2);
        let _ = rw.y.g_mul_scalar_(c.gamma);
        let _ = rw.y.g_add_(&rw.r);
        let _ = rw.y.clamp_(-c.clip_return, 0.0);

        // Critic: loss mean((Q(x, u) − y)²), gradient 2(Q − y)/n.
        critic_hidden(&self.c_k, &rw.xu, &mut rw.crit_h, &mut rw.crit_last, rw.z_last.as_ref());
        let _ = self.c_last.b.addmm_out(&rw.q, &rw.crit_last, &self.c_last.w.tr());
        let _ = rw.q.sub_out(&rw.dq, &rw.y);
        zero_tail(&rw.dq);
        let sums = &mut slot.sums;
        sums.sq_err = rw.dq.square().sum(Kind::Float).double_value(&[]);
        sums.q = head(&rw.q).sum(Kind::Float).double_value(&[]);
        let _ = rw.dq.g_mul_scalar_(2.0 / total);
        let _ = rw.dq.tr().mm_out(&slot.glast_w, &rw.crit_last);
        let _ = rw.ones32.mm_out(&slot.glast_b, &rw.dq);
        let g32 = rw.g32.as_ref().unwrap_or(&rw.g_a);
        let _ = rw.dq.mm_out(g32, &self.c_last.w);
        let _ = rw.crit_last.threshold_backward_grad_input(&rw.g_a, g32, 0.0);
        let top = layers - 1;
        let g = backward_hidden(
            &self.c_k,
            Some(&slot.c_g),
            &rw.crit_h,
            top,
            &rw.ones,
            rw.g_a.shallow_clone(),
            rw.g_b.shallow_clone(),
        );
        write_grads(&slot.c_g[0], &g, &rw.xu, &rw.ones);

        // Actor: loss −mean(Q(x, π(x))) + λ·mean((π/max_u)²), through the critic to the actions.
        forward_hidden(&self.a_k, &rw.x, &mut rw.act_h);
        let _ = self.a_k[layers].b.addmm_out(&rw.act_z, &rw.act_h[layers - 1], &self.a_k[layers].w.tr());
        let _ = rw.act_z.tanh_out(&rw.pi32);
        rw.xpi_act.copy_(&rw.pi32);
        critic_hidden(&self.c_k, &rw.xpi, &mut rw.pi_h, &mut rw.pi_last, rw.z_last.as_ref());
        let _ = self.c_last.b.addmm_out(&rw.qpi, &rw.pi_last, &self.c_last.w.tr());
        let sums = &mut slot.sums;
        sums.pi_sq = head(&rw.pi32).square().sum(Kind::Float).double_value(&[]);
        sums.q_pi = head(&rw.qpi).sum(Kind::Float).double_value(&[]);
        let vrow = self.c_last.w.g_mul_scalar(-1.0 / total);
        let hidden = rw.g_a.size()[1];
        let _ = rw.pi_last.threshold_backward_grad_input(&rw.g_a, &vrow.expand([nn, hidden], false), 0.0);
        zero_tail(&rw.g_a);
        let g =
            backward_hidden(&self.c_k, None, &rw.pi_h, top, &rw.ones, rw.g_a.shallow_clone(), rw.g_b.shallow_clone());
        let _ = g.mm_out(&rw.dact, &self.c_k[0].w.narrow(1, d, a));
        let _ = rw.pi32.g_mul_scalar(2.0 * c.action_l2 / (total * self.act as f64)).add_out(&rw.dpi32, &rw.dact);
        zero_tail(&rw.dpi32);
        let _ = Tensor::tanh_backward_grad_input(&rw.gz32, &rw.dpi32, &rw.pi32);
        rw.gz.copy_(&rw.gz32);
        write_grads(&slot.a_g[layers], &rw.gz, &rw.act_h[layers - 1], &rw.ones);
        let _ = rw.gz.mm_out(&rw.g_a, &self.a_k[layers].w);
        let _ = rw.act_h[layers - 1].threshold_backward_grad_input(&rw.g_a, &rw.g_a, 0.0);
        let g = backward_hidden(
            &self.a_k,
            Some(&slot.a_g),
            &rw.act_h,
            layers - 1,
            &rw.ones,
            rw.g_a.shallow_clone(),
            rw.g_b.shallow_clone(),
        );
        write_grads(&slot.a_g[0], &g, &rw.x, &rw.ones);
    }
}

/// Rows of one fp32 chunk (see [`Workspace::gradients`]), measured on a Xeon with AMX: 512 rows
/// keep a chunk's activations in the core's L2 cache.
pub(crate) const FP32_CHUNK: usize = 512;

/// The smallest half [`chunk_rows`] splits a batch into.
const MIN_HALF: usize = 64;

/// Rows per fp32 chunk for a batch of `n`: [`FP32_CHUNK`], and a batch of at most that in two
/// halves (if each has at least [`MIN_HALF`] rows), so that two lanes share a small batch too.
/// A function of `n` alone, so the result does not depend on the lanes. Measured on an AMD EPYC
/// (AVX2), batch 256 (FetchReach's), alternating the two builds: 2 lanes 39-47k samples/s with
/// two 128-row chunks against 24-27k with one; 1 lane 22.0-25.9k against 24.0-25.4k (the price
/// of the smaller matmuls).
pub(crate) fn chunk_rows(n: usize) -> usize {
    if n > FP32_CHUNK {
        FP32_CHUNK
    } else if n >= 2 * MIN_HALF {
        n.div_ceil(2)
    } else {
        n
    }
}

/// Rows per chunk of a batch of `n` in `precision`: [`chunk_rows`] in fp32, the whole batch
/// padded to [`bf16_rows`] in bf16. The workspace's capacity is the largest this has been.
pub(crate) fn rows_per_chunk(precision: ResolvedPrecision, n: usize) -> usize {
    if precision == ResolvedPrecision::Fp32 { chunk_rows(n) } else { bf16_rows(n) }
}

/// The row count a bf16 batch of `n` runs on: `n` rounded up to a multiple of a step that is a
/// sixteenth of the next power of two (at least 16), so 8 shapes per octave and under 12.5 %
/// padding (past the smallest batches, where the step of 16 rows dominates). libtorch builds and caches a
/// oneDNN kernel for every bf16 matmul shape; the released-code rule's masked batches take
/// any size, and one kernel set per size grew a FetchReach learner from 130 MB to 880 MB of
/// heap in its first minute (and slowed it while it built them). fp32 matmuls keep no such
/// cache.
pub(crate) fn bf16_rows(n: usize) -> usize {
    let step = (n.next_power_of_two() / 16).max(16);
    n.div_ceil(step) * step
}

/// Loss sums of a chunk, or over the chunks of a batch.
#[derive(Debug, Default, Clone, Copy)]
struct Sums {
    sq_err: f64,
    q: f64,
    q_pi: f64,
    pi_sq: f64,
}

impl Sums {
    fn add(&mut self, o: &Sums) {
        self.sq_err += o.sq_err;
        self.q += o.q;
        self.q_pi += o.q_pi;
        self.pi_sq += o.pi_sq;
    }
}

/// `W = gᵀ·input`, `b = 1ᵀ·g` for one layer (each layer's slot is written once per chunk).
fn write_grads(grads: &Linear, g: &Tensor, input: &Tensor, ones: &Tensor) {
    let _ = g.tr().mm_out(&grads.w, input);
    let _ = ones.mm_out(&grads.b_row, g);
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace").field("precision", &self.precision).field("cap", &self.cap).finish_non_exhaustive()
    }
}
