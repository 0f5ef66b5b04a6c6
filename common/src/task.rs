//! The five tasks of gymnasium-robotics 1.4.2 (Fetch v4, HandReach v3): ids, aliases, dimensions.
//!
//! Everything here is a constant of the task; the physics lives in the actor crate.

use std::fmt;
use std::str::FromStr;

/// One of the supported goal-conditioned tasks.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum TaskId {
    FetchReach,
    FetchPush,
    FetchPickAndPlace,
    FetchSlide,
    HandReach,
}

/// Static description of a task.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TaskSpec {
    /// Canonical name, e.g. `fetch-push`.
    pub name: &'static str,
    /// gymnasium id, e.g. `FetchPush-v4`.
    pub gym_id: &'static str,
    /// Top-level XML, relative to the assets folder.
    pub xml: &'static str,
    pub obs_dim: usize,
    pub goal_dim: usize,
    pub act_dim: usize,
    /// Success / sparse-reward threshold on the goal distance.
    pub distance_threshold: f64,
    /// Episode length (TimeLimit).
    pub max_episode_steps: usize,
    /// The paper's best Experience Ranking threshold (Table I) where it has one.
    pub paper_threshold: Option<f64>,
}

impl TaskId {
    pub const ALL: [TaskId; 5] =
        [TaskId::FetchReach, TaskId::FetchPush, TaskId::FetchPickAndPlace, TaskId::FetchSlide, TaskId::HandReach];

    pub const fn spec(self) -> &'static TaskSpec {
        match self {
            TaskId::FetchReach => &FETCH_REACH,
            TaskId::FetchPush => &FETCH_PUSH,
            TaskId::FetchPickAndPlace => &FETCH_PICK_AND_PLACE,
            TaskId::FetchSlide => &FETCH_SLIDE,
            TaskId::HandReach => &HAND_REACH,
        }
    }

    pub fn name(self) -> &'static str {
        self.spec().name
    }

    /// Stable small integer used on the wire.
    pub const fn code(self) -> u32 {
        match self {
            TaskId::FetchReach => 1,
            TaskId::FetchPush => 2,
            TaskId::FetchPickAndPlace => 3,
            TaskId::FetchSlide => 4,
            TaskId::HandReach => 5,
        }
    }

    pub fn from_code(code: u32) -> Option<TaskId> {
        TaskId::ALL.into_iter().find(|t| t.code() == code)
    }

    /// True for the four Fetch tasks.
    pub fn is_fetch(self) -> bool {
        !matches!(self, TaskId::HandReach)
    }
}

const FETCH_REACH: TaskSpec = TaskSpec {
    name: "fetch-reach",
    gym_id: "FetchReach-v4",
    xml: "fetch/reach.xml",
    obs_dim: 10,
    goal_dim: 3,
    act_dim: 4,
    distance_threshold: 0.05,
    max_episode_steps: 50,
    paper_threshold: Some(0.3),
};
const FETCH_PUSH: TaskSpec = TaskSpec {
    name: "fetch-push",
    gym_id: "FetchPush-v4",
    xml: "fetch/push.xml",
    obs_dim: 25,
    goal_dim: 3,
    act_dim: 4,
    distance_threshold: 0.05,
    max_episode_steps: 50,
    paper_threshold: Some(0.2),
};
const FETCH_PICK_AND_PLACE: TaskSpec = TaskSpec {
    name: "fetch-pick-and-place",
    gym_id: "FetchPickAndPlace-v4",
    xml: "fetch/pick_and_place.xml",
    obs_dim: 25,
    goal_dim: 3,
    act_dim: 4,
    distance_threshold: 0.05,
    max_episode_steps: 50,
    paper_threshold: Some(0.3),
};
const FETCH_SLIDE: TaskSpec = TaskSpec {
    name: "fetch-slide",
    gym_id: "FetchSlide-v4",
    xml: "fetch/slide.xml",
    obs_dim: 25,
    goal_dim: 3,
    act_dim: 4,
    distance_threshold: 0.05,
    max_episode_steps: 50,
    paper_threshold: None,
};
const HAND_REACH: TaskSpec = TaskSpec {
    name: "hand-reach",
    gym_id: "HandReach-v3",
    xml: "hand/reach.xml",
    obs_dim: 63,
    goal_dim: 15,
    act_dim: 20,
    distance_threshold: 0.01,
    max_episode_steps: 50,
    paper_threshold: Some(0.05),
};

/// An unknown task name.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error(
    "unknown task `{0}`: expected one of fetch-reach, fetch-push, fetch-pick-and-place, fetch-slide, hand-reach (or FetchReach-v4 ... HandReach-v3)"
)]
pub struct UnknownTask(pub String);

impl FromStr for TaskId {
    type Err = UnknownTask;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        TaskId::ALL
            .into_iter()
            .find(|t| t.spec().name == s || t.spec().gym_id == s)
            .ok_or_else(|| UnknownTask(s.to_string()))
    }
}

impl fmt::Display for TaskId {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_and_gym_ids_parse_to_the_same_task() {
        for t in TaskId::ALL {
            assert_eq!(t.spec().name.parse::<TaskId>(), Ok(t));
            assert_eq!(t.spec().gym_id.parse::<TaskId>(), Ok(t));
            assert_eq!(TaskId::from_code(t.code()), Some(t));
        }
        assert!("FetchReach-v1".parse::<TaskId>().is_err());
        assert_eq!(TaskId::from_code(0), None);
    }
}
