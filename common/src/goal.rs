//! Goal distance, sparse reward and success: the exact gymnasium-robotics rules, as pure functions.
//!
//! With `d = ‖achieved − desired‖₂` over the whole goal vector: reward `−(d > thr)` (so −0.0 on
//! success) and success `d < thr`. At `d == thr` the reward is −0.0 while success is false.

/// Euclidean distance between two goals of equal length.
#[inline]
pub fn goal_distance<T: Into<f64> + Copy>(a: &[T], b: &[T]) -> f64 {
    debug_assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(&x, &y)| {
            let d = x.into() - y.into();
            d * d
        })
        .sum::<f64>()
        .sqrt()
}

/// Sparse reward from a distance: −1.0 if `d > thr`, else −0.0.
#[inline]
pub fn sparse_reward_from_distance(d: f64, thr: f64) -> f64 {
    -f64::from(u8::from(d > thr))
}

/// Sparse reward of an (achieved, desired) pair.
#[inline]
pub fn sparse_reward<T: Into<f64> + Copy>(achieved: &[T], desired: &[T], thr: f64) -> f64 {
    sparse_reward_from_distance(goal_distance(achieved, desired), thr)
}

/// Success of an (achieved, desired) pair: `d < thr`.
#[inline]
pub fn is_success<T: Into<f64> + Copy>(achieved: &[T], desired: &[T], thr: f64) -> bool {
    goal_distance(achieved, desired) < thr
}

/// Dense reward `−d` (the `*Dense` task variants).
#[inline]
pub fn dense_reward<T: Into<f64> + Copy>(achieved: &[T], desired: &[T]) -> f64 {
    -goal_distance(achieved, desired)
}

/// Batched sparse reward over row-major `[n × goal_dim]` arrays, written into `out` (length n).
pub fn sparse_reward_batch(achieved: &[f32], desired: &[f32], goal_dim: usize, thr: f64, out: &mut [f32]) {
    assert_eq!(achieved.len(), desired.len());
    assert_eq!(achieved.len(), out.len() * goal_dim);
    for ((a, d), o) in achieved.chunks_exact(goal_dim).zip(desired.chunks_exact(goal_dim)).zip(out) {
        *o = sparse_reward(a, d, thr) as f32;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn distance_is_euclidean_over_the_whole_vector() {
        assert_eq!(goal_distance(&[0.0, 0.0, 0.0], &[3.0, 4.0, 0.0]), 5.0);
        assert_eq!(goal_distance(&[1.0f32; 15], &[1.0f32; 15]), 0.0);
    }

    #[test]
    fn reward_is_minus_one_outside_and_negative_zero_inside() {
        let r_out = sparse_reward(&[0.0, 0.0, 0.0], &[0.1, 0.0, 0.0], 0.05);
        assert_eq!(r_out, -1.0);
        let r_in = sparse_reward(&[0.0, 0.0, 0.0], &[0.01, 0.0, 0.0], 0.05);
        assert_eq!(r_in.to_bits(), (-0.0f64).to_bits());
    }

    #[test]
    fn at_exactly_the_threshold_reward_is_zero_but_not_success() {
        assert_eq!(sparse_reward_from_distance(0.05, 0.05), 0.0);
        assert!(!is_success(&[0.0], &[0.05], 0.05));
        assert!(is_success(&[0.0], &[0.0499], 0.05));
    }

    #[test]
    fn batch_matches_scalar() {
        let ag = [0.0f32, 0.0, 0.0, 1.0, 1.0, 1.0];
        let g = [0.0f32, 0.0, 0.04, 0.0, 0.0, 0.0];
        let mut out = [9.0f32; 2];
        sparse_reward_batch(&ag, &g, 3, 0.05, &mut out);
        assert_eq!(out, [0.0, -1.0]);
        assert_eq!(dense_reward(&[0.0, 0.0], &[3.0, 4.0]), -5.0);
    }
}
