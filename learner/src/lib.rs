//! erher-learner: the replay buffer with ranked hindsight relabelling, DDPG on libtorch, the
//! training loops (single process and distributed), checkpoints and the weight broadcast.

pub mod ddpg;
pub mod ranking;
pub mod replay;
pub mod trainer;
