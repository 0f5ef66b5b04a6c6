//! The minibatch: what the replay buffer samples and the DDPG update consumes, so that neither
//! imports the other.

/// A sampled minibatch of raw (unnormalized) transitions; `n` rows are valid.
#[derive(Debug, Clone, Default)]
pub(crate) struct Batch {
    pub(crate) n: usize,
    pub(crate) o: Vec<f32>,
    pub(crate) o2: Vec<f32>,
    pub(crate) g: Vec<f32>,
    pub(crate) u: Vec<f32>,
    pub(crate) r: Vec<f32>,
}

impl Batch {
    /// Empties it for `rows` rows of these dimensions (capacity kept).
    pub(crate) fn reset(&mut self, rows: usize, od: usize, gd: usize, ad: usize) {
        self.n = 0;
        for (v, d) in [(&mut self.o, od), (&mut self.o2, od), (&mut self.g, gd), (&mut self.u, ad), (&mut self.r, 1)] {
            v.clear();
            v.reserve(rows * d);
        }
    }
}
