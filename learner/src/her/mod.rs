//! Hindsight Experience Replay with Experience Ranking: the replay buffer of whole episodes with
//! future-strategy relabelling, and the rules that keep or refuse a relabelled goal.
//!
//! - [`replay`]: storage, relabelling at insert time (the paper) or at sample time (baselines);
//! - [`ranking`]: the paper's rule and the released code's, and the counts behind them.

pub(crate) mod ranking;
pub(crate) mod replay;
