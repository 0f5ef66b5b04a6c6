//! Adam with baselines' MpiAdam formula (ε outside the bias correction), over one flat fp32
//! tensor, with its scratch preallocated so a step allocates nothing.

use tch::{Kind, Tensor};

/// Adam state of one network.
#[derive(Debug)]
pub(crate) struct Adam {
    pub(crate) lr: f64,
    pub(crate) beta1: f64,
    pub(crate) beta2: f64,
    pub(crate) eps: f64,
    pub(crate) m: Tensor,
    pub(crate) v: Tensor,
    pub(crate) t: u64,
    scratch: [Tensor; 2],
}

impl Adam {
    pub(crate) fn new(n: usize, lr: f64) -> Self {
        let z = || Tensor::zeros([n as i64], (Kind::Float, tch::Device::Cpu));
        Adam { lr, beta1: 0.9, beta2: 0.999, eps: 1e-8, m: z(), v: z(), t: 0, scratch: [z(), z()] }
    }

    /// One step on `p` with gradient `g`: `m ← β1·m + (1−β1)·g`, `v ← β2·v + (1−β2)·g²`,
    /// `p ← p − lr·√(1−β2ᵗ)/(1−β1ᵗ) · m/(√v + ε)`.
    pub(crate) fn step(&mut self, p: &mut Tensor, g: &Tensor) {
        self.t += 1;
        let t = self.t as f64;
        let a = self.lr * (1.0 - self.beta2.powf(t)).sqrt() / (1.0 - self.beta1.powf(t));
        let [sq, den] = &mut self.scratch;
        let _ = self.m.lerp_(g, 1.0 - self.beta1);
        let _ = g.mul_out(sq, g);
        let _ = self.v.lerp_(sq, 1.0 - self.beta2);
        let _ = self.v.sqrt_out(den);
        let _ = den.g_add_scalar_(self.eps);
        let _ = self.m.div_out(sq, den);
        let _ = sq.g_mul_scalar_(-a);
        let _ = p.g_add_(sq);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn to_vec(t: &Tensor) -> Vec<f32> {
        let mut v = vec![0.0f32; t.numel()];
        t.copy_data(&mut v, t.numel());
        v
    }

    #[test]
    fn matches_the_closed_form_first_step() {
        let mut a = Adam::new(3, 0.1);
        let mut p = Tensor::from_slice(&[1.0f32, 2.0, 3.0]);
        let g = Tensor::from_slice(&[0.5f32, -1.0, 0.0]);
        a.step(&mut p, &g);
        // First step: m = 0.1 g, v = 0.001 g², a = 0.1·sqrt(0.001)/0.1 → step = −0.1·sign(g).
        let v = to_vec(&p);
        assert!((v[0] - 0.9).abs() < 1e-4 && (v[1] - 2.1).abs() < 1e-4 && (v[2] - 3.0).abs() < 1e-6, "{v:?}");
        assert_eq!(a.t, 1);
        // The gradient is left untouched.
        assert_eq!(to_vec(&g), [0.5, -1.0, 0.0]);
    }
}
