//! Small-sample statistics over seeds, as `summarize` reports them: medians and quantiles, the
//! percentile bootstrap of a difference of means, and the two-sided Mann–Whitney U test.
//!
//! Every function is pure and total: an empty input gives `None`, never a panic. Non-finite
//! inputs are refused (`None`) by the tests of two samples; the order statistics sort with
//! [`f64::total_cmp`], so `+∞` (a run that never reached a level) sorts last, as intended.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// Resamples drawn by [`bootstrap_mean_diff`] in `summarize`.
pub(crate) const BOOTSTRAP_RESAMPLES: usize = 10_000;
/// The fixed seed of the bootstrap's RNG (ChaCha8): the same inputs give the same interval.
pub(crate) const BOOTSTRAP_SEED: u64 = 0;
/// [`bootstrap_mean_diff`] enumerates the bootstrap distribution exactly when the two samples
/// have at most this many pairs of distinct resamples (5 runs against 5: 126 × 126; 7 against 7:
/// 1,716², about 2.9 million), and draws [`BOOTSTRAP_RESAMPLES`] random resamples otherwise.
pub(crate) const BOOTSTRAP_EXACT_MAX_PAIRS: u128 = 4_000_000;
/// Pooled sample sizes up to this use the exact Mann–Whitney distribution, larger ones the normal
/// approximation.
pub(crate) const MANN_WHITNEY_EXACT_MAX: usize = 60;

fn sorted(v: &[f64]) -> Vec<f64> {
    let mut s = v.to_vec();
    s.sort_by(f64::total_cmp);
    s
}

/// The `q`-quantile (0 ≤ q ≤ 1) of sorted values by linear interpolation between order
/// statistics at position `q·(n − 1)` (numpy's default, Hyndman–Fan type 7). Infinite neighbours
/// give an infinite quantile (no `∞ − ∞`).
pub(crate) fn quantile_sorted(s: &[f64], q: f64) -> Option<f64> {
    if s.is_empty() || !(0.0..=1.0).contains(&q) {
        return None;
    }
    let pos = q * (s.len() - 1) as f64;
    let (lo, hi) = (pos.floor() as usize, pos.ceil() as usize);
    let (a, b) = (s[lo], s[hi.min(s.len() - 1)]);
    let frac = pos - lo as f64;
    Some(if frac == 0.0 || a == b { a } else { a + frac * (b - a) })
}

/// The `q`-quantile of unsorted values (see [`quantile_sorted`]).
pub(crate) fn quantile(v: &[f64], q: f64) -> Option<f64> {
    quantile_sorted(&sorted(v), q)
}

/// The median (the mean of the two middle values for an even count).
pub(crate) fn median(v: &[f64]) -> Option<f64> {
    quantile(v, 0.5)
}

/// Smallest and largest value.
pub(crate) fn min_max(v: &[f64]) -> Option<(f64, f64)> {
    let s = sorted(v);
    Some((*s.first()?, *s.last()?))
}

/// The arithmetic mean.
pub(crate) fn mean(v: &[f64]) -> Option<f64> {
    (!v.is_empty()).then(|| v.iter().sum::<f64>() / v.len() as f64)
}

/// Median, minimum and maximum of a sample (`+∞` allowed).
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Spread {
    pub(crate) median: f64,
    pub(crate) min: f64,
    pub(crate) max: f64,
    /// How many values it summarizes.
    pub(crate) n: usize,
}

impl Spread {
    pub(crate) fn of(v: &[f64]) -> Option<Self> {
        let (min, max) = min_max(v)?;
        Some(Spread { median: median(v)?, min, max, n: v.len() })
    }
}

/// A percentile-bootstrap interval of `mean(a) − mean(b)`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct Interval {
    /// The observed difference of means.
    pub(crate) estimate: f64,
    pub(crate) low: f64,
    pub(crate) high: f64,
}

/// The percentile bootstrap of `mean(a) − mean(b)`: each sample is resampled with replacement to
/// its own size, independently of the other, and the interval is the (1 − level)/2 and
/// (1 + level)/2 quantiles of the difference of the resampled means.
///
/// For the few runs of a grid cell the distribution is small and discrete (3 runs have 10
/// distinct resamples), so it is enumerated exactly whenever it has at most
/// [`BOOTSTRAP_EXACT_MAX_PAIRS`] pairs of distinct resamples: every multiset of each sample with
/// its multinomial count among the nⁿ ordered resamples, and the quantile q is the smallest
/// difference whose cumulative share is at least q. The interval is then a function of the data
/// alone; drawn at random it moved by a whole atom of the distribution with the draws (4 runs
/// against 3: upper end −0.025 or −0.034 where the exact one is −0.030). Larger samples fall back
/// to `resamples` draws of ChaCha8 seeded with `seed` ([`quantile_sorted`] of the sorted
/// differences). `None` with fewer than 2 values in either sample (a one-value sample resamples
/// to itself: no interval), a non-finite value, no resamples or a level outside (0, 1).
pub(crate) fn bootstrap_mean_diff(a: &[f64], b: &[f64], resamples: usize, level: f64, seed: u64) -> Option<Interval> {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    let level_ok = level > 0.0 && level < 1.0;
    if a.len() < 2 || b.len() < 2 || !finite(a) || !finite(b) || resamples == 0 || !level_ok {
        return None;
    }
    let estimate = mean(a)? - mean(b)?;
    let pairs = distinct_resamples(a.len()).zip(distinct_resamples(b.len())).map(|(x, y)| x.saturating_mul(y));
    if pairs.is_some_and(|p| p <= BOOTSTRAP_EXACT_MAX_PAIRS) {
        let (ra, rb) = (resample_means(a), resample_means(b));
        let mut atoms: Vec<(f64, u128)> =
            ra.iter().flat_map(|&(ma, wa)| rb.iter().map(move |&(mb, wb)| (ma - mb, wa * wb))).collect();
        atoms.sort_by(|x, y| x.0.total_cmp(&y.0));
        let total: u128 = atoms.iter().map(|x| x.1).sum();
        // The smallest difference whose cumulative count reaches q of the total.
        let at = |q: f64| {
            let mut cum = 0u128;
            atoms.iter().find(|x| {
                cum += x.1;
                cum as f64 >= q * total as f64
            })
        };
        return Some(Interval { estimate, low: at((1.0 - level) / 2.0)?.0, high: at((1.0 + level) / 2.0)?.0 });
    }
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut resampled_mean =
        |v: &[f64]| (0..v.len()).map(|_| v[rng.random_range(0..v.len())]).sum::<f64>() / v.len() as f64;
    let mut diffs: Vec<f64> = (0..resamples).map(|_| resampled_mean(a) - resampled_mean(b)).collect();
    diffs.sort_by(f64::total_cmp);
    Some(Interval {
        estimate,
        low: quantile_sorted(&diffs, (1.0 - level) / 2.0)?,
        high: quantile_sorted(&diffs, (1.0 + level) / 2.0)?,
    })
}

/// How many distinct resamples (multisets of size n from n values) a sample of n has: C(2n − 1, n);
/// `None` if that overflows.
fn distinct_resamples(n: usize) -> Option<u128> {
    let n = n as u128;
    // C(2n − 1, n) = ∏_{i=1..n} (n − 1 + i) / i, exact at every step.
    (1..=n).try_fold(1u128, |c, i| c.checked_mul(n - 1 + i).map(|x| x / i))
}

/// Every distinct resample of `v` (a multiset of v.len() of its values, by index) as its mean and
/// its multinomial count n! / ∏ cᵢ! among the nⁿ ordered resamples. The mean sums cᵢ·vᵢ in index
/// order, so the same sample always gives the same floats.
fn resample_means(v: &[f64]) -> Vec<(f64, u128)> {
    fn go(v: &[f64], i: usize, left: usize, counts: &mut Vec<usize>, fact: &[u128], out: &mut Vec<(f64, u128)>) {
        if i + 1 == v.len() {
            counts.push(left);
            let n = v.len();
            let sum: f64 = counts.iter().zip(v).map(|(&c, &x)| c as f64 * x).sum();
            let weight = counts.iter().fold(fact[n], |w, &c| w / fact[c]);
            out.push((sum / n as f64, weight));
            counts.pop();
            return;
        }
        for c in (0..=left).rev() {
            counts.push(c);
            go(v, i + 1, left - c, counts, fact, out);
            counts.pop();
        }
    }
    let n = v.len();
    let fact: Vec<u128> = (0..=n as u128)
        .scan(1u128, |f, i| {
            *f *= i.max(1);
            Some(*f)
        })
        .collect();
    let mut out = Vec::new();
    go(v, 0, n, &mut Vec::with_capacity(n), &fact, &mut out);
    out
}

/// A two-sided Mann–Whitney U test of `a` against `b`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub(crate) struct MannWhitney {
    /// U of `a`: the pairs (x in a, y in b) with x > y, ties counting ½ (`U_a + U_b = n_a·n_b`).
    pub(crate) u: f64,
    /// Two-sided p-value.
    pub(crate) p: f64,
    /// Whether `p` is from the exact distribution (else the normal approximation).
    pub(crate) exact: bool,
}

/// Mid-ranks (1-based, tied values share the mean of their ranks), doubled so they are integers.
fn doubled_midranks(pooled: &[f64]) -> Vec<u64> {
    let mut idx: Vec<usize> = (0..pooled.len()).collect();
    idx.sort_by(|&i, &j| pooled[i].total_cmp(&pooled[j]));
    let mut ranks = vec![0u64; pooled.len()];
    let mut start = 0;
    while start < idx.len() {
        let mut end = start + 1;
        while end < idx.len() && pooled[idx[end]] == pooled[idx[start]] {
            end += 1;
        }
        // Ranks start+1 ..= end: their mean, doubled, is start + 1 + end.
        for &i in &idx[start..end] {
            ranks[i] = (start + 1 + end) as u64;
        }
        start = end;
    }
    ranks
}

/// The two-sided Mann–Whitney U test (Wilcoxon rank-sum) of `a` against `b`, ties by mid-ranks.
///
/// With at most [`MANN_WHITNEY_EXACT_MAX`] values pooled the p-value is exact: the permutation
/// distribution of `a`'s rank sum given the pooled mid-ranks (ties included), counted by dynamic
/// programming over all `C(n_a + n_b, n_a)` ways to pick `a`'s ranks, and
/// `p = min(1, 2·min(P(W ≤ w), P(W ≥ w)))`. Larger samples use the normal approximation with the
/// tie-corrected variance `n_a·n_b/12 · ((N + 1) − Σ(t³ − t)/(N(N − 1)))` and a continuity
/// correction of ½. `None` if a sample is empty or a value is not finite.
pub(crate) fn mann_whitney(a: &[f64], b: &[f64]) -> Option<MannWhitney> {
    let finite = |v: &[f64]| v.iter().all(|x| x.is_finite());
    if a.is_empty() || b.is_empty() || !finite(a) || !finite(b) {
        return None;
    }
    let (na, nb) = (a.len(), b.len());
    let pooled: Vec<f64> = a.iter().chain(b).copied().collect();
    let ranks = doubled_midranks(&pooled);
    let w2: u64 = ranks[..na].iter().sum();
    let u = w2 as f64 / 2.0 - (na * (na + 1)) as f64 / 2.0;
    if pooled.len() <= MANN_WHITNEY_EXACT_MAX {
        let p = exact_two_sided(&ranks, na, w2)?;
        return Some(MannWhitney { u, p, exact: true });
    }
    let n = pooled.len() as f64;
    let ties: f64 = tie_sizes(&pooled).into_iter().map(|t| t * t * t - t).sum();
    let var = (na * nb) as f64 / 12.0 * ((n + 1.0) - ties / (n * (n - 1.0)));
    if var <= 0.0 {
        return Some(MannWhitney { u, p: 1.0, exact: false });
    }
    let dev = (u - (na * nb) as f64 / 2.0).abs();
    let z = (dev - 0.5).max(0.0) / var.sqrt();
    Some(MannWhitney { u, p: erfc(z / std::f64::consts::SQRT_2).min(1.0), exact: false })
}

/// Sizes of the groups of equal values.
fn tie_sizes(v: &[f64]) -> Vec<f64> {
    let s = sorted(v);
    let mut out = Vec::new();
    let mut i = 0;
    while i < s.len() {
        let mut j = i + 1;
        while j < s.len() && s[j] == s[i] {
            j += 1;
        }
        out.push((j - i) as f64);
        i = j;
    }
    out
}

/// `min(1, 2·min(P(W ≤ w2), P(W ≥ w2)))` where W is the sum of `k` of the doubled `ranks` drawn
/// without replacement, all subsets equally likely.
fn exact_two_sided(ranks: &[u64], k: usize, w2: u64) -> Option<f64> {
    let total: u64 = ranks.iter().sum();
    let width = usize::try_from(total).ok()? + 1;
    // ways[j][s]: subsets of size j of the ranks seen so far with sum s. f64 counts are exact up
    // to 2^53; beyond (C(60, 30) ≈ 1.2e17) they are rounded, a relative error of about 1e-15.
    let mut ways = vec![vec![0f64; width]; k + 1];
    ways[0][0] = 1.0;
    let mut reach = 0usize;
    for &r in ranks {
        let r = r as usize;
        reach += r;
        for j in (1..=k).rev() {
            let (lower, upper) = ways.split_at_mut(j);
            let (prev, cur) = (&lower[j - 1], &mut upper[0]);
            for s in (r..=reach.min(width - 1)).rev() {
                cur[s] += prev[s - r];
            }
        }
    }
    let dist = &ways[k];
    let all: f64 = dist.iter().sum();
    if all <= 0.0 {
        return None;
    }
    let w = usize::try_from(w2).ok()?.min(width - 1);
    let le: f64 = dist[..=w].iter().sum::<f64>() / all;
    let ge: f64 = dist[w..].iter().sum::<f64>() / all;
    Some((2.0 * le.min(ge)).min(1.0))
}

/// The complementary error function by Numerical Recipes' Chebyshev fit `erfcc` (fractional
/// error < 1.2e-7 everywhere), for the normal tail.
fn erfc(x: f64) -> f64 {
    let z = x.abs();
    let t = 1.0 / (1.0 + 0.5 * z);
    let poly = -z * z - 1.265_512_23
        + t * (1.000_023_68
            + t * (0.374_091_96
                + t * (0.096_784_18
                    + t * (-0.186_288_06
                        + t * (0.278_868_07
                            + t * (-1.135_203_98 + t * (1.488_515_87 + t * (-0.822_152_23 + t * 0.170_872_77))))))));
    let r = t * poly.exp();
    if x >= 0.0 { r } else { 2.0 - r }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f64, b: f64, tol: f64) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn quantiles_interpolate_like_numpy_and_infinity_sorts_last() {
        let v = [3.0, 1.0, 4.0, 2.0];
        assert_eq!(median(&v), Some(2.5));
        assert_eq!(quantile(&v, 0.25), Some(1.75), "position 0.75 between 1 and 2");
        assert_eq!(quantile(&v, 0.75), Some(3.25));
        assert_eq!(quantile(&v, 0.0), Some(1.0));
        assert_eq!(quantile(&v, 1.0), Some(4.0));
        assert_eq!(median(&[]), None);
        assert_eq!(quantile(&v, 1.5), None);
        // Two runs of five never reached a level: the median is the third value, still finite.
        let inf = f64::INFINITY;
        assert_eq!(median(&[300.0, inf, 100.0, inf, 200.0]), Some(300.0));
        // Three of five never reached it: the median is not by the budget.
        assert_eq!(median(&[inf, 100.0, inf, 200.0, inf]), Some(inf));
        // An even count with one infinite middle value: infinite, not NaN.
        assert_eq!(median(&[100.0, inf]), Some(inf));
        assert_eq!(min_max(&[inf, 100.0, 50.0]), Some((50.0, inf)));
        assert_eq!(mean(&[1.0, 2.0, 6.0]), Some(3.0));
        let s = Spread::of(&[0.2, 0.9, 0.5]).expect("three values");
        assert_eq!((s.median, s.min, s.max, s.n), (0.5, 0.2, 0.9, 3));
    }

    #[test]
    fn mann_whitney_matches_hand_computed_exact_p_values() {
        // Complete separation, 3 vs 3: P(U = 0) = 1 / C(6, 3) = 1/20, two-sided 0.1.
        let m = mann_whitney(&[1.0, 2.0, 3.0], &[4.0, 5.0, 6.0]).expect("test");
        assert!(m.exact && m.u == 0.0 && close(m.p, 0.1, 1e-12), "{m:?}");
        // Reversed: U = 9, the same p.
        let m = mann_whitney(&[4.0, 5.0, 6.0], &[1.0, 2.0, 3.0]).expect("test");
        assert!(m.u == 9.0 && close(m.p, 0.1, 1e-12), "{m:?}");
        // 5 vs 5 separated: 2 / C(10, 5) = 2/252.
        let m = mann_whitney(&[1.0, 2.0, 3.0, 4.0, 5.0], &[6.0, 7.0, 8.0, 9.0, 10.0]).expect("test");
        assert!(close(m.p, 2.0 / 252.0, 1e-12), "{m:?}");
        // a = {1, 4}, b = {2, 3}: U_a = 2 (4 > 2, 4 > 3). Rank sums of a over the 6 subsets of
        // {1,2,3,4}: 3,4,5,5,6,7; w = 5: P(W ≤ 5) = 4/6, P(W ≥ 5) = 4/6 → p = 1.
        let m = mann_whitney(&[1.0, 4.0], &[2.0, 3.0]).expect("test");
        assert!(m.u == 2.0 && close(m.p, 1.0, 1e-12), "{m:?}");
        // a = {1, 2}, b = {3, 4, 5}: w = 3, the smallest of C(5, 2) = 10 sums: p = 2/10.
        let m = mann_whitney(&[1.0, 2.0], &[3.0, 4.0, 5.0]).expect("test");
        assert!(m.u == 0.0 && close(m.p, 0.2, 1e-12), "{m:?}");
        // Ties: a = {1, 2}, b = {2, 3}: mid-ranks 1, 2.5 | 2.5, 4; U_a = 0.5. Doubled rank sums
        // of the 6 pairs of {2, 5, 5, 8}: 7, 7, 10, 10, 13, 13; w = 7: P(W ≤ 7) = 2/6 → p = 2/3.
        let m = mann_whitney(&[1.0, 2.0], &[2.0, 3.0]).expect("test");
        assert!(m.u == 0.5 && close(m.p, 2.0 / 3.0, 1e-12), "{m:?}");
        // All tied: nothing separates them.
        let m = mann_whitney(&[0.5, 0.5], &[0.5, 0.5, 0.5]).expect("test");
        assert!(m.u == 3.0 && close(m.p, 1.0, 1e-12), "{m:?}");
        assert!(mann_whitney(&[], &[1.0]).is_none() && mann_whitney(&[f64::NAN], &[1.0]).is_none());
    }

    #[test]
    fn mann_whitney_uses_the_normal_approximation_for_large_samples() {
        // 31 vs 31, separated: U = 0, mean 480.5, variance 31·31·63/12 = 5045.25,
        // z = (480.5 − 0.5)/71.03 = 6.758, two-sided p = erfc(6.758/√2) ≈ 1.40e-11.
        let a: Vec<f64> = (0..31).map(f64::from).collect();
        let b: Vec<f64> = (31..62).map(f64::from).collect();
        let m = mann_whitney(&a, &b).expect("test");
        assert!(!m.exact && m.u == 0.0, "{m:?}");
        assert!(m.p > 1.2e-11 && m.p < 1.6e-11, "{m:?}");
        // Interleaved: a_i = 2i beats b_j = 2j + 1 for j < i, U = 0 + 1 + … + 30 = 465;
        // z = (480.5 − 465 − 0.5)/71.03 = 0.2112, p = erfc(0.2112/√2) = 0.8327.
        let a: Vec<f64> = (0..31).map(|i| f64::from(2 * i)).collect();
        let b: Vec<f64> = (0..31).map(|i| f64::from(2 * i + 1)).collect();
        let m = mann_whitney(&a, &b).expect("test");
        assert!(!m.exact && m.u == 465.0 && close(m.p, 0.8327, 1e-3), "{m:?}");
        // The erfc approximation: erfc(0) = 1, erfc(1) = 0.157299…, erfc(-1) = 1.842700…
        assert!(close(erfc(0.0), 1.0, 1e-7) && close(erfc(1.0), 0.157_299_207, 1e-7));
        assert!(close(erfc(-1.0), 1.842_700_793, 1e-7));
    }

    /// The exact bootstrap against brute force: FetchPush's ER_paper_0.2 (3 runs) against HER
    /// (4 runs) as the grid had them, every one of the 3³ × 4⁴ = 6,912 ordered pairs of resamples
    /// enumerated here one by one: the same quantiles (−0.25625 and −0.03, the second where the
    /// random draws gave −0.025), and the multiset counts add up to the ordered resamples.
    #[test]
    fn the_exact_bootstrap_equals_brute_force_over_every_ordered_resample() {
        let her = [0.365, 0.44, 0.51, 0.275];
        let paper = [0.21, 0.195, 0.345];
        let i = bootstrap_mean_diff(&paper, &her, BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED).expect("interval");
        let mut all = Vec::new();
        for p in 0..27usize {
            let mp = (0..3).map(|k| paper[(p / 3usize.pow(k)) % 3]).sum::<f64>() / 3.0;
            for h in 0..256usize {
                let mh = (0..4).map(|k| her[(h / 4usize.pow(k)) % 4]).sum::<f64>() / 4.0;
                all.push(mp - mh);
            }
        }
        all.sort_by(f64::total_cmp);
        // The smallest value with at least q of the 6,912: the ⌈q·6912⌉-th.
        let q = |x: f64| all[(x * all.len() as f64).ceil() as usize - 1];
        assert!(close(i.low, q(0.025), 1e-12) && close(i.high, q(0.975), 1e-12), "{i:?}");
        assert!(close(i.low, -0.25625, 1e-12) && close(i.high, -0.03, 1e-12), "{i:?}");
        assert_eq!(resample_means(&her).len(), 35);
        assert_eq!(resample_means(&her).iter().map(|x| x.1).sum::<u128>(), 256);
        assert_eq!(distinct_resamples(5), Some(126));
        assert_eq!(distinct_resamples(7), Some(1716));
        // 8 runs against 8 (6,435² pairs) draws at random, and so depends on the seed.
        let (x, y): (Vec<f64>, Vec<f64>) =
            ((0..8).map(|k| f64::from(k) / 8.0).collect(), (0..8).map(|k| f64::from(k * k) / 64.0).collect());
        let r = |seed| bootstrap_mean_diff(&x, &y, 2000, 0.95, seed).expect("interval");
        assert_ne!(r(1), r(2));
        assert_eq!(
            bootstrap_mean_diff(&x[..7], &y[..7], 2000, 0.95, 1),
            bootstrap_mean_diff(&x[..7], &y[..7], 2000, 0.95, 2)
        );
    }

    #[test]
    fn the_bootstrap_interval_separates_clear_differences_and_straddles_zero_otherwise() {
        let (lo, hi) = ([0.20, 0.25, 0.30, 0.22, 0.28], [0.70, 0.75, 0.80, 0.72, 0.78]);
        let up = bootstrap_mean_diff(&hi, &lo, BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED).expect("interval");
        assert!(close(up.estimate, 0.5, 1e-12), "{up:?}");
        // Resampled means stay within each sample's range: the difference is in [0.40, 0.60].
        assert!(up.low > 0.4 && up.high < 0.6 && up.low < 0.5 && up.high > 0.5, "{up:?}");
        let down = bootstrap_mean_diff(&lo, &hi, BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED).expect("interval");
        assert!(down.high < 0.0 && close(down.estimate, -0.5, 1e-12), "{down:?}");
        let same = bootstrap_mean_diff(&lo, &lo, BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED).expect("interval");
        assert!(same.low < 0.0 && same.high > 0.0 && same.estimate == 0.0, "{same:?}");
        // Reproducible.
        assert_eq!(bootstrap_mean_diff(&lo, &hi, 1000, 0.95, 7), bootstrap_mean_diff(&lo, &hi, 1000, 0.95, 7));
        // Constant identical samples: a zero-width interval at 0.
        let c = bootstrap_mean_diff(&[0.5, 0.5], &[0.5, 0.5], 100, 0.95, 0).expect("interval");
        assert_eq!((c.low, c.high), (0.0, 0.0));
        // Both samples are resampled: a constant one against {0, 1} gives means 0, ½, 1 of the
        // other (¼, ½, ¼), so the interval is exactly [−½, ½], whichever side varies.
        let flat = [0.5, 0.5, 0.5];
        let i = bootstrap_mean_diff(&flat, &[0.0, 1.0], BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED).expect("interval");
        assert_eq!((i.estimate, i.low, i.high), (0.0, -0.5, 0.5));
        let i = bootstrap_mean_diff(&[0.0, 1.0], &flat, BOOTSTRAP_RESAMPLES, 0.95, BOOTSTRAP_SEED).expect("interval");
        assert_eq!((i.estimate, i.low, i.high), (0.0, -0.5, 0.5));
        // One value in a sample, NaN, or no resamples: no interval.
        assert!(bootstrap_mean_diff(&[0.5], &lo, 100, 0.95, 0).is_none());
        assert!(bootstrap_mean_diff(&[0.5, f64::NAN], &lo, 100, 0.95, 0).is_none());
        assert!(bootstrap_mean_diff(&lo, &hi, 0, 0.95, 0).is_none());
    }
}
