//! Running mean/std normalizer for observations and goals, as in OpenAI baselines' HER.
//!
//! Sums are kept in f64 with the count starting at 1 (baselines' quirk); `std` is
//! `sqrt(max(eps², sumsq/count − mean²))` and `normalize(v) = clip((clip(v, ±clip_obs) − mean)/std,
//! ±clip)`. The learner owns the running sums; actors receive only [`NormStats`].

/// Running sums of one vector quantity.
#[derive(Debug, Clone, PartialEq)]
pub struct Normalizer {
    sum: Vec<f64>,
    sumsq: Vec<f64>,
    count: f64,
    eps: f64,
}

/// Mean and std of a normalizer, as shipped to actors and saved in exports.
#[derive(Debug, Clone, PartialEq)]
pub struct NormStats {
    pub mean: Vec<f32>,
    pub std: Vec<f32>,
}

/// Normalization constants shared by every [`NormStats::normalize`] call.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormClip {
    /// Raw inputs are clipped to ±`clip_obs` first (baselines: 200).
    pub clip_obs: f32,
    /// Normalized values are clipped to ±`clip` (baselines: 5).
    pub clip: f32,
}

impl Default for NormClip {
    fn default() -> Self {
        NormClip { clip_obs: 200.0, clip: 5.0 }
    }
}

impl Normalizer {
    pub fn new(dim: usize, eps: f64) -> Self {
        Normalizer { sum: vec![0.0; dim], sumsq: vec![0.0; dim], count: 1.0, eps }
    }

    pub fn dim(&self) -> usize {
        self.sum.len()
    }

    /// Adds every row of a row-major `[n × dim]` array (raw inputs are clipped to ±`clip_obs`).
    pub fn update(&mut self, rows: &[f32], clip_obs: f32) {
        let dim = self.dim();
        debug_assert_eq!(rows.len() % dim, 0);
        for row in rows.chunks_exact(dim) {
            for ((s, q), &v) in self.sum.iter_mut().zip(&mut self.sumsq).zip(row) {
                let v = f64::from(v.clamp(-clip_obs, clip_obs));
                *s += v;
                *q += v * v;
            }
        }
        self.count += (rows.len() / dim) as f64;
    }

    pub fn stats(&self) -> NormStats {
        let mut mean = Vec::with_capacity(self.dim());
        let mut std = Vec::with_capacity(self.dim());
        for (&s, &q) in self.sum.iter().zip(&self.sumsq) {
            let m = s / self.count;
            let var = (q / self.count - m * m).max(self.eps * self.eps);
            mean.push(m as f32);
            std.push(var.sqrt() as f32);
        }
        NormStats { mean, std }
    }

    /// The raw state, for checkpoints: (sum, sumsq, count).
    pub fn state(&self) -> (&[f64], &[f64], f64) {
        (&self.sum, &self.sumsq, self.count)
    }

    /// Restores a state saved with [`Normalizer::state`]; `None` if the dimensions differ.
    pub fn from_state(sum: Vec<f64>, sumsq: Vec<f64>, count: f64, eps: f64) -> Option<Self> {
        (sum.len() == sumsq.len() && count >= 1.0).then_some(Normalizer { sum, sumsq, count, eps })
    }
}

impl NormStats {
    /// Identity statistics (mean 0, std 1).
    pub fn identity(dim: usize) -> Self {
        NormStats { mean: vec![0.0; dim], std: vec![1.0; dim] }
    }

    pub fn dim(&self) -> usize {
        self.mean.len()
    }

    /// Normalizes `v` into `out` (same length).
    #[inline]
    pub fn normalize(&self, v: &[f32], clip: NormClip, out: &mut [f32]) {
        for (((o, &x), &m), &s) in out.iter_mut().zip(v).zip(&self.mean).zip(&self.std) {
            *o = ((x.clamp(-clip.clip_obs, clip.clip_obs) - m) / s).clamp(-clip.clip, clip.clip);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn count_starts_at_one_like_baselines() {
        let mut n = Normalizer::new(1, 0.01);
        n.update(&[2.0, 4.0], 200.0);
        // sum 6, count 3 → mean 2; sumsq 20 → var 20/3 − 4 = 2.667
        let s = n.stats();
        assert!((s.mean[0] - 2.0).abs() < 1e-6);
        assert!((s.std[0] - (20.0f32 / 3.0 - 4.0).sqrt()).abs() < 1e-6);
    }

    #[test]
    fn std_never_falls_below_eps_and_output_is_clipped() {
        let mut n = Normalizer::new(2, 0.01);
        n.update(&[1.0, 1.0, 1.0, 1.0], 200.0);
        let s = n.stats();
        assert!(s.std.iter().all(|&x| x >= 0.01 - 1e-9));
        let mut out = [0.0; 2];
        s.normalize(&[100.0, -100.0], NormClip::default(), &mut out);
        assert_eq!(out, [5.0, -5.0]);
    }

    #[test]
    fn raw_inputs_are_clipped_before_accumulating() {
        let mut n = Normalizer::new(1, 0.01);
        n.update(&[1.0e6], 200.0);
        assert_eq!(n.state().0[0], 200.0);
        let back = Normalizer::from_state(vec![1.0], vec![1.0], 2.0, 0.01);
        assert!(back.is_some());
        assert!(Normalizer::from_state(vec![1.0], vec![], 2.0, 0.01).is_none());
    }
}
