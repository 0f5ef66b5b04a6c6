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

use tch::{Kind, Tensor};

use super::mlp::Mlp;

/// The precision an update actually runs in (the config's `auto` resolved).
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum ResolvedPrecision {
    Fp32,
    Bf16,
}

impl ResolvedPrecision {
    pub fn kind(self) -> Kind {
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
    pub actor: &'a Tensor,
    pub critic: &'a Tensor,
    pub actor_t: &'a Tensor,
    pub critic_t: &'a Tensor,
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

/// Preallocated state of the update for one batch capacity and precision.
pub(crate) struct Workspace {
    precision: ResolvedPrecision,
    pub cap: usize,
    d_in: usize,
    act: usize,
    /// Pointers of the masters the views below were made from (rebuilt if they move).
    master_ptrs: [usize; 4],
    // Parameter copies in the update's kind (the masters themselves in fp32).
    actor_k: Tensor,
    critic_k: Tensor,
    actor_tk: Tensor,
    critic_tk: Tensor,
    // Gradients in the update's kind and in fp32 (the same tensors in fp32).
    actor_gk: Tensor,
    critic_gk: Tensor,
    pub actor_g: Tensor,
    pub critic_g: Tensor,
    a_k: Vec<Linear>,
    c_k: Vec<Linear>,
    at_k: Vec<Linear>,
    ct_k: Vec<Linear>,
    a_gk: Vec<Linear>,
    c_gk: Vec<Linear>,
    /// The critic's and critic target's last layer, fp32 views of the masters.
    c_last: Linear,
    ct_last: Linear,
    /// fp32 view of the critic's last-layer gradient, and its scratch.
    c_glast: Linear,
    glast_w: Tensor,
    glast_b: Tensor,
    full: Rows,
    rows: Option<Rows>,
}

/// What one update measured.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct Losses {
    pub critic_loss: f64,
    pub actor_loss: f64,
    pub mean_q: f64,
}

/// Constants of the update.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Coefs {
    pub gamma: f64,
    pub clip_return: f64,
    pub action_l2: f64,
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
            accumulate_grads(&gr[l], &g, inp, ones);
        }
        let _ = g.mm_out(&other, &lin[l].w);
        let _ = inp.threshold_backward_grad_input(&other, &other, 0.0);
        std::mem::swap(&mut g, &mut other);
    }
    g
}

impl Workspace {
    pub fn new(
        precision: ResolvedPrecision,
        cap: usize,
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
        let actor_gk = zeros(&[na], kind);
        let critic_gk = zeros(&[nc], kind);
        let (actor_g, critic_g) = if kind == Kind::Float {
            (actor_gk.shallow_clone(), critic_gk.shallow_clone())
        } else {
            (zeros(&[na], Kind::Float), zeros(&[nc], Kind::Float))
        };
        let last = |v: Vec<Linear>| v.into_iter().last();
        let c_last = last(linears(m.critic, critic)).expect("an MLP has a layer");
        let ct_last = last(linears(m.critic_t, critic)).expect("an MLP has a layer");
        let c_glast = last(linears(&critic_g, critic)).expect("an MLP has a layer");
        let full = Rows::alloc(cap, obs_goal, act, hidden, layers, kind);
        Workspace {
            precision,
            cap,
            d_in: obs_goal,
            act,
            master_ptrs: m.ptrs(),
            a_k: linears(&actor_k, actor),
            c_k: linears(&critic_k, critic),
            at_k: linears(&actor_tk, actor),
            ct_k: linears(&critic_tk, critic),
            a_gk: linears(&actor_gk, actor),
            c_gk: linears(&critic_gk, critic),
            glast_w: zeros(&[1, hidden as i64], Kind::Float),
            glast_b: zeros(&[1, 1], Kind::Float),
            c_last,
            ct_last,
            c_glast,
            actor_k,
            critic_k,
            actor_tk,
            critic_tk,
            actor_gk,
            critic_gk,
            actor_g,
            critic_g,
            full,
            rows: None,
        }
    }

    /// Whether this workspace serves `precision`, `n` rows and these masters.
    pub fn fits(&self, precision: ResolvedPrecision, n: usize, m: &Masters<'_>) -> bool {
        let chunked = precision == ResolvedPrecision::Fp32 && self.cap >= FP32_CHUNK;
        self.precision == precision && (n <= self.cap || chunked) && self.master_ptrs == m.ptrs()
    }

    /// Computes both networks' gradients (into [`Self::actor_g`] / [`Self::critic_g`], fp32) for
    /// `n` rows of normalized inputs `x = [o, g]`, `x2 = [o', g]`, scaled actions `u = a/max_u`
    /// and rewards `r`. Both gradients are taken before either network moves (baselines).
    ///
    /// In fp32 the rows go through in chunks of at most [`FP32_CHUNK`] (the workspace's
    /// capacity), their weight gradients summed in place: the activations of a chunk stay in the
    /// core's cache, which large fp32 batches otherwise thrash. bf16 runs the whole batch at once
    /// (its gradients are summed by the matmul in fp32, not across chunks in bf16).
    pub fn gradients(&mut self, m: &Masters<'_>, c: Coefs, x: &[f32], x2: &[f32], u: &[f32], r: &[f32]) -> Losses {
        let n = r.len();
        let (d, a) = (self.d_in, self.act);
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
        for g in [&mut self.actor_gk, &mut self.critic_gk, &mut self.glast_w, &mut self.glast_b] {
            let _ = g.zero_();
        }
        let mut sums = Sums::default();
        let mut start = 0;
        while start < n {
            let len = (n - start).min(self.cap);
            fn rows(v: &[f32], w: usize, start: usize, len: usize) -> &[f32] {
                &v[start * w..(start + len) * w]
            }
            let parts =
                [rows(x, d, start, len), rows(x2, d, start, len), rows(u, a, start, len), rows(r, 1, start, len)];
            self.chunk(c, n, parts, &mut sums);
            start += len;
        }
        // fp32 gradients for Adam.
        if self.precision == ResolvedPrecision::Bf16 {
            self.actor_g.copy_(&self.actor_gk);
            self.critic_g.copy_(&self.critic_gk);
        }
        let mut w = self.c_glast.w.shallow_clone();
        w.copy_(&self.glast_w);
        let mut b = self.c_glast.b_row.shallow_clone();
        b.copy_(&self.glast_b);
        let n = n as f64;
        Losses {
            critic_loss: sums.sq_err / n,
            actor_loss: -sums.q_pi / n + c.action_l2 * sums.pi_sq / (n * self.act as f64),
            mean_q: sums.q / n,
        }
    }

    /// One chunk of `[x, x2, u, r]` rows of a batch of `n_total`: adds its share of both
    /// gradients and of the loss sums.
    fn chunk(&mut self, c: Coefs, n_total: usize, [x, x2, u, r]: [&[f32]; 4], sums: &mut Sums) {
        let (d, a) = (self.d_in as i64, self.act as i64);
        let n = r.len();
        let nn = n as i64;
        if self.rows.as_ref().is_none_or(|rows| rows.n != n) {
            self.rows = Some(self.full.first(n));
        }
        let Some(rw) = self.rows.as_mut() else { unreachable!("rows set just above") };

        // Inputs (one host → tensor copy each, cast to the update's kind on the way).
        let xt = Tensor::from_slice(x).view([nn, d]);
        let x2t = Tensor::from_slice(x2).view([nn, d]);
        let ut = Tensor::from_slice(u).view([nn, a]);
        for (dst, src) in [
            (&rw.x, &xt),
            (&rw.xu_obs, &xt),
            (&rw.xpi_obs, &xt),
            (&rw.x2, &x2t),
            (&rw.x2a_obs, &x2t),
            (&rw.xu_act, &ut),
        ] {
            let mut dst = dst.shallow_clone();
            dst.copy_(src);
        }
        rw.r.copy_(&Tensor::from_slice(r).view([nn, 1]));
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
        sums.sq_err += rw.dq.square().sum(Kind::Float).double_value(&[]);
        sums.q += rw.q.sum(Kind::Float).double_value(&[]);
        let _ = rw.dq.g_mul_scalar_(2.0 / total);
        let _ = self.glast_w.addmm_(&rw.dq.tr(), &rw.crit_last);
        let _ = self.glast_b.addmm_(&rw.ones32, &rw.dq);
        let g32 = rw.g32.as_ref().unwrap_or(&rw.g_a);
        let _ = rw.dq.mm_out(g32, &self.c_last.w);
        let _ = rw.crit_last.threshold_backward_grad_input(&rw.g_a, g32, 0.0);
        let top = layers - 1;
        let g = backward_hidden(
            &self.c_k,
            Some(&self.c_gk),
            &rw.crit_h,
            top,
            &rw.ones,
            rw.g_a.shallow_clone(),
            rw.g_b.shallow_clone(),
        );
        accumulate_grads(&self.c_gk[0], &g, &rw.xu, &rw.ones);

        // Actor: loss −mean(Q(x, π(x))) + λ·mean((π/max_u)²), through the critic to the actions.
        forward_hidden(&self.a_k, &rw.x, &mut rw.act_h);
        let _ = self.a_k[layers].b.addmm_out(&rw.act_z, &rw.act_h[layers - 1], &self.a_k[layers].w.tr());
        let _ = rw.act_z.tanh_out(&rw.pi32);
        rw.xpi_act.copy_(&rw.pi32);
        critic_hidden(&self.c_k, &rw.xpi, &mut rw.pi_h, &mut rw.pi_last, rw.z_last.as_ref());
        let _ = self.c_last.b.addmm_out(&rw.qpi, &rw.pi_last, &self.c_last.w.tr());
        sums.pi_sq += rw.pi32.square().sum(Kind::Float).double_value(&[]);
        sums.q_pi += rw.qpi.sum(Kind::Float).double_value(&[]);
        let vrow = self.c_last.w.g_mul_scalar(-1.0 / total);
        let hidden = rw.g_a.size()[1];
        let _ = rw.pi_last.threshold_backward_grad_input(&rw.g_a, &vrow.expand([nn, hidden], false), 0.0);
        let g =
            backward_hidden(&self.c_k, None, &rw.pi_h, top, &rw.ones, rw.g_a.shallow_clone(), rw.g_b.shallow_clone());
        let _ = g.mm_out(&rw.dact, &self.c_k[0].w.narrow(1, d, a));
        let _ = rw.pi32.g_mul_scalar(2.0 * c.action_l2 / (total * self.act as f64)).add_out(&rw.dpi32, &rw.dact);
        let _ = Tensor::tanh_backward_grad_input(&rw.gz32, &rw.dpi32, &rw.pi32);
        rw.gz.copy_(&rw.gz32);
        accumulate_grads(&self.a_gk[layers], &rw.gz, &rw.act_h[layers - 1], &rw.ones);
        let _ = rw.gz.mm_out(&rw.g_a, &self.a_k[layers].w);
        let _ = rw.act_h[layers - 1].threshold_backward_grad_input(&rw.g_a, &rw.g_a, 0.0);
        let g = backward_hidden(
            &self.a_k,
            Some(&self.a_gk),
            &rw.act_h,
            layers - 1,
            &rw.ones,
            rw.g_a.shallow_clone(),
            rw.g_b.shallow_clone(),
        );
        accumulate_grads(&self.a_gk[0], &g, &rw.x, &rw.ones);
    }
}

/// Rows of one fp32 chunk (see [`Workspace::gradients`]), measured on a Xeon with AMX: 512 rows
/// keep a chunk's activations in the core's L2 cache.
pub const FP32_CHUNK: usize = 512;

/// Loss sums over the chunks of a batch.
#[derive(Debug, Default)]
struct Sums {
    sq_err: f64,
    q: f64,
    q_pi: f64,
    pi_sq: f64,
}

/// `W += gᵀ·input`, `b += 1ᵀ·g` for one layer.
fn accumulate_grads(grads: &Linear, g: &Tensor, input: &Tensor, ones: &Tensor) {
    let mut w = grads.w.shallow_clone();
    let _ = w.addmm_(&g.tr(), input);
    let mut b = grads.b_row.shallow_clone();
    let _ = b.addmm_(ones, g);
}

impl std::fmt::Debug for Workspace {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Workspace").field("precision", &self.precision).field("cap", &self.cap).finish_non_exhaustive()
    }
}
