//! The actor network's forward pass in plain Rust, over a flat f32 parameter vector.
//!
//! Layout (shared with the learner's libtorch networks and the safetensors export): for each
//! layer `l` with `n_in → n_out`, the weight matrix `W_l` (`n_out × n_in`, row-major) followed by
//! the bias `b_l` (`n_out`). Input is `[norm(o), norm(g)]`; hidden layers are ReLU; the output is
//! `max_u · tanh(·)`. Actors need no libtorch: a 3 × 256 forward pass is ~135k multiply-adds.

use crate::normalizer::{NormClip, NormStats};

/// Layer sizes of an MLP, input first, output last.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct MlpShape(pub Vec<usize>);

impl MlpShape {
    /// `n_in → hidden × layers → n_out`.
    pub fn new(n_in: usize, hidden: usize, layers: usize, n_out: usize) -> Self {
        let mut v = vec![n_in];
        v.extend(std::iter::repeat_n(hidden, layers));
        v.push(n_out);
        MlpShape(v)
    }

    /// Total number of parameters.
    pub fn n_params(&self) -> usize {
        self.0.windows(2).map(|w| w[0] * w[1] + w[1]).sum()
    }

    /// `(weight offset, bias offset, n_in, n_out)` for each layer.
    pub fn layers(&self) -> Vec<(usize, usize, usize, usize)> {
        let mut off = 0;
        self.0
            .windows(2)
            .map(|w| {
                let (i, o) = (w[0], w[1]);
                let l = (off, off + i * o, i, o);
                off += i * o + o;
                l
            })
            .collect()
    }
}

/// Why a parameter vector cannot be used as an actor.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum PolicyError {
    #[error("actor has {got} parameters, expected {expected} for layers {shape:?}")]
    ParamCount { got: usize, expected: usize, shape: Vec<usize> },
    #[error("normalizer stats have dimension {got}, expected {expected} ({what})")]
    StatsDim { what: &'static str, got: usize, expected: usize },
}

/// A deterministic actor `π(o, g)` with its normalizer statistics.
#[derive(Debug, Clone)]
pub struct ActorPolicy {
    shape: MlpShape,
    layers: Vec<(usize, usize, usize, usize)>,
    params: Vec<f32>,
    obs_stats: NormStats,
    goal_stats: NormStats,
    clip: NormClip,
    max_u: f32,
    scratch: [Vec<f32>; 2],
}

impl ActorPolicy {
    pub fn new(
        shape: MlpShape,
        params: Vec<f32>,
        obs_stats: NormStats,
        goal_stats: NormStats,
        clip: NormClip,
        max_u: f32,
    ) -> Result<Self, PolicyError> {
        if params.len() != shape.n_params() {
            return Err(PolicyError::ParamCount { got: params.len(), expected: shape.n_params(), shape: shape.0 });
        }
        let n_in = shape.0[0];
        if obs_stats.dim() + goal_stats.dim() != n_in || obs_stats.std.len() != obs_stats.dim() {
            return Err(PolicyError::StatsDim {
                what: "observation + goal",
                got: obs_stats.dim() + goal_stats.dim(),
                expected: n_in,
            });
        }
        let widest = shape.0.iter().copied().max().unwrap_or(0);
        let layers = shape.layers();
        Ok(ActorPolicy {
            shape,
            layers,
            params,
            obs_stats,
            goal_stats,
            clip,
            max_u,
            scratch: [vec![0.0; widest], vec![0.0; widest]],
        })
    }

    pub fn shape(&self) -> &MlpShape {
        &self.shape
    }

    pub fn act_dim(&self) -> usize {
        self.shape.0.last().copied().unwrap_or(0)
    }

    /// Replaces parameters and statistics in place (same shape), e.g. on new weights.
    pub fn update(&mut self, params: &[f32], obs_stats: NormStats, goal_stats: NormStats) -> Result<(), PolicyError> {
        if params.len() != self.params.len() {
            return Err(PolicyError::ParamCount {
                got: params.len(),
                expected: self.params.len(),
                shape: self.shape.0.clone(),
            });
        }
        if obs_stats.dim() != self.obs_stats.dim() {
            return Err(PolicyError::StatsDim {
                what: "observation",
                got: obs_stats.dim(),
                expected: self.obs_stats.dim(),
            });
        }
        if goal_stats.dim() != self.goal_stats.dim() {
            return Err(PolicyError::StatsDim { what: "goal", got: goal_stats.dim(), expected: self.goal_stats.dim() });
        }
        self.params.copy_from_slice(params);
        self.obs_stats = obs_stats;
        self.goal_stats = goal_stats;
        Ok(())
    }

    /// Computes `π(o, g)` into `out` (length act_dim). `o` and `g` are raw (unnormalized).
    pub fn act(&mut self, o: &[f32], g: &[f32], out: &mut [f32]) {
        let [a, b] = &mut self.scratch;
        let no = self.obs_stats.dim();
        self.obs_stats.normalize(o, self.clip, &mut a[..no]);
        self.goal_stats.normalize(g, self.clip, &mut a[no..no + self.goal_stats.dim()]);
        let (mut x, mut y) = (a, b);
        let last = self.layers.len() - 1;
        for (li, &(w_off, b_off, n_in, n_out)) in self.layers.iter().enumerate() {
            let w = &self.params[w_off..w_off + n_in * n_out];
            let bias = &self.params[b_off..b_off + n_out];
            let input = &x[..n_in];
            for (j, yj) in y[..n_out].iter_mut().enumerate() {
                let row = &w[j * n_in..(j + 1) * n_in];
                let s = dot(row, input) + bias[j];
                *yj = if li == last { self.max_u * s.tanh() } else { s.max(0.0) };
            }
            std::mem::swap(&mut x, &mut y);
        }
        out.copy_from_slice(&x[..out.len()]);
    }
}

/// Dot product in 8 independent lanes so the compiler vectorizes it.
#[inline]
fn dot(a: &[f32], b: &[f32]) -> f32 {
    let mut acc = [0.0f32; 8];
    let (ca, cb) = (a.chunks_exact(8), b.chunks_exact(8));
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for k in 0..8 {
            acc[k] += x[k] * y[k];
        }
    }
    let tail: f32 = ra.iter().zip(rb).map(|(x, y)| x * y).sum();
    acc.iter().sum::<f32>() + tail
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> ActorPolicy {
        // 2 → 2 → 1, W1 = [[1, 0], [0, -1]], b1 = [0, 0], W2 = [[1, 1]], b2 = [0.5]
        let shape = MlpShape(vec![2, 2, 1]);
        let params = vec![1.0, 0.0, 0.0, -1.0, 0.0, 0.0, 1.0, 1.0, 0.5];
        ActorPolicy::new(shape, params, NormStats::identity(1), NormStats::identity(1), NormClip::default(), 2.0)
            .expect("valid tiny policy")
    }

    #[test]
    fn shape_counts_and_offsets() {
        let s = MlpShape::new(13, 256, 3, 4);
        assert_eq!(s.n_params(), 13 * 256 + 256 + 2 * (256 * 256 + 256) + 256 * 4 + 4);
        let l = s.layers();
        assert_eq!(l[1].0, 13 * 256 + 256);
        assert_eq!(l.len(), 4);
    }

    #[test]
    fn forward_matches_hand_computation() {
        let mut p = tiny();
        let mut out = [0.0];
        // h = relu([1, -(-3)]) = [1, 3]; y = 2·tanh(1 + 3 + 0.5)
        p.act(&[1.0], &[-3.0], &mut out);
        assert!((out[0] - 2.0 * 4.5f32.tanh()).abs() < 1e-6);
        // h = relu([-1, -2]) = [0, 0]; y = 2·tanh(0.5)
        p.act(&[-1.0], &[2.0], &mut out);
        assert!((out[0] - 2.0 * 0.5f32.tanh()).abs() < 1e-6);
    }

    #[test]
    fn wrong_sizes_are_errors() {
        let shape = MlpShape(vec![2, 2, 1]);
        let e = ActorPolicy::new(
            shape,
            vec![0.0; 3],
            NormStats::identity(1),
            NormStats::identity(1),
            NormClip::default(),
            1.0,
        );
        assert!(matches!(e, Err(PolicyError::ParamCount { got: 3, expected: 9, .. })));
        let mut p = tiny();
        assert!(p.update(&[0.0; 9], NormStats::identity(2), NormStats::identity(1)).is_err());
        assert!(p.update(&[0.0; 9], NormStats::identity(1), NormStats::identity(1)).is_ok());
    }

    #[test]
    fn dot_handles_remainders() {
        let a: Vec<f32> = (0..13).map(|i| i as f32).collect();
        let b = vec![1.0f32; 13];
        assert_eq!(dot(&a, &b), 78.0);
    }
}
