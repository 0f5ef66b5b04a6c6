//! An MLP's layout over one flat parameter vector, its initialization, and a plain forward pass
//! (for evaluation and as the reference the update engine is tested against).

use erher_common::policy::MlpShape;
use rand::Rng;
#[cfg(test)]
use tch::Tensor;

/// An MLP over a flat parameter tensor in the layout of [`MlpShape`].
#[derive(Debug, Clone)]
pub(crate) struct Mlp {
    pub(crate) shape: MlpShape,
    /// `(weight offset, bias offset, n_in, n_out)` per linear layer.
    pub(crate) layers: Vec<(usize, usize, usize, usize)>,
}

impl Mlp {
    pub(crate) fn new(shape: MlpShape) -> Self {
        let layers = shape.layers();
        Mlp { shape, layers }
    }

    /// Glorot-uniform weights and zero biases (baselines' xavier initializer).
    pub(crate) fn init_params<R: Rng>(&self, rng: &mut R) -> Vec<f32> {
        let mut p = vec![0.0f32; self.shape.n_params()];
        for &(w, _, i, o) in &self.layers {
            let lim = (6.0 / (i + o) as f64).sqrt();
            for x in &mut p[w..w + i * o] {
                *x = rng.random_range(-lim..lim) as f32;
            }
        }
        p
    }

    #[cfg(test)]
    /// Forward pass; ReLU between layers; the output is `max_u·tanh` when `tanh_scale` is set.
    pub(crate) fn forward(&self, p: &Tensor, x: &Tensor, tanh_scale: Option<f64>) -> Tensor {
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
