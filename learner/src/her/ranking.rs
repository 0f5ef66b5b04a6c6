//! Experience Ranking: the keep/reject decision for hindsight goals and the counts behind it.
//!
//! Two rules, both with a threshold given as a distance in goal units:
//! - [`RankRule::Paper`] (Algorithm 1): keep a relabelled goal g' iff `‖g' − g‖ < threshold`,
//!   where g is the episode's original goal; original transitions are always kept.
//! - [`RankRule::ReleasedCode`] (aralab-unr/ExperienceRanking `her.py`): at sample time, drop every
//!   row with `‖ag_{t+1} − g_train‖ ≥ threshold`, relabelled or not, shrinking the minibatch.
//!
//! [`RankStats`] counts what was proposed, kept and rejected, and keeps a histogram of the
//! distances (Table I's "distance range" is its support).

pub(crate) use erher_common::config::RankRule;

/// Width of one histogram bin, in goal units.
pub(crate) const HIST_BIN: f64 = 0.01;
/// Number of regular bins; distances ≥ `HIST_BINS · HIST_BIN` go to the overflow bin.
pub(crate) const HIST_BINS: usize = 200;

/// Whether a candidate at distance `d` passes a threshold (`None` keeps everything).
#[inline]
pub(crate) fn keeps(d: f64, threshold: Option<f64>) -> bool {
    threshold.is_none_or(|t| d < t)
}

/// Counts of the ranker's decisions and a histogram of the distances it saw.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct RankStats {
    pub(crate) proposed: u64,
    pub(crate) kept: u64,
    /// `HIST_BINS` regular bins plus one overflow bin.
    pub(crate) hist: Vec<u64>,
    pub(crate) min: f64,
    pub(crate) max: f64,
}

impl Default for RankStats {
    fn default() -> Self {
        RankStats { proposed: 0, kept: 0, hist: vec![0; HIST_BINS + 1], min: f64::INFINITY, max: 0.0 }
    }
}

impl RankStats {
    /// Records one decision on a candidate at distance `d`.
    #[inline]
    pub(crate) fn record(&mut self, d: f64, kept: bool) {
        self.proposed += 1;
        self.kept += u64::from(kept);
        let bin = ((d / HIST_BIN) as usize).min(HIST_BINS);
        self.hist[bin] += 1;
        self.min = self.min.min(d);
        self.max = self.max.max(d);
    }

    #[cfg(test)]
    pub(crate) fn rejected(&self) -> u64 {
        self.proposed - self.kept
    }

    #[cfg(test)]
    /// Approximate `q`-quantile of the distances (upper edge of the bin that reaches it).
    pub(crate) fn quantile(&self, q: f64) -> Option<f64> {
        let total: u64 = self.hist.iter().sum();
        if total == 0 {
            return None;
        }
        let target = (q.clamp(0.0, 1.0) * total as f64).ceil().max(1.0) as u64;
        let mut acc = 0;
        for (i, &c) in self.hist.iter().enumerate() {
            acc += c;
            if acc >= target {
                return Some(if i == HIST_BINS { self.max } else { ((i + 1) as f64 * HIST_BIN).min(self.max) });
            }
        }
        Some(self.max)
    }

    #[cfg(test)]
    /// Adds another set of counts into this one.
    pub(crate) fn merge(&mut self, other: &RankStats) {
        self.proposed += other.proposed;
        self.kept += other.kept;
        for (a, b) in self.hist.iter_mut().zip(&other.hist) {
            *a += b;
        }
        self.min = self.min.min(other.min);
        self.max = self.max.max(other.max);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn keep_is_strictly_below_the_threshold() {
        assert!(keeps(0.29, Some(0.3)));
        assert!(!keeps(0.3, Some(0.3)));
        assert!(keeps(10.0, None));
    }

    #[test]
    fn stats_count_and_bin() {
        let mut s = RankStats::default();
        s.record(0.005, true);
        s.record(0.255, false);
        s.record(5.0, false);
        assert_eq!((s.proposed, s.kept, s.rejected()), (3, 1, 2));
        assert_eq!(s.hist[0], 1);
        assert_eq!(s.hist[25], 1);
        assert_eq!(s.hist[HIST_BINS], 1);
        assert_eq!(s.min, 0.005);
        assert_eq!(s.max, 5.0);
        assert_eq!(s.quantile(0.0), Some(0.01));
        assert_eq!(s.quantile(0.5), Some(0.26));
        assert_eq!(s.quantile(1.0), Some(5.0));
        let mut t = RankStats::default();
        t.merge(&s);
        assert_eq!(t, s);
    }
}
