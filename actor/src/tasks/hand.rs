//! HandReach-v3 of gymnasium-robotics 1.4.2 (tasks.md §5): the Shadow hand brings the thumb and
//! one finger tip together; absolute position control of 20 actuators.
//!
//! Quirk kept on purpose: no `mj_forward` after the 20 substeps, so the achieved goal (fingertip
//! sites) lags the qpos/qvel in the observation by one substep.

use std::sync::Arc;

use erher_common::TaskId;
use erher_common::goal;
use rand::Rng;
use rand_distr::StandardNormal;

use super::{N_SUBSTEPS, check_dims};
use crate::env::{EnvError, GoalEnv, GoalObs, StepOutcome};
use crate::mujoco::{Data, Model};

/// Fingertip sites in goal order (thumb last, index 4).
pub const FINGERTIP_SITES: [&str; 5] =
    ["robot0:S_fftip", "robot0:S_mftip", "robot0:S_rftip", "robot0:S_lftip", "robot0:S_thtip"];

/// Initial joint positions, set by name (tasks.md §5.1).
pub const INITIAL_QPOS: [(&str, f64); 24] = [
    ("robot0:WRJ1", -0.16514339750464327),
    ("robot0:WRJ0", -0.31973286565062153),
    ("robot0:FFJ3", 0.14340512546557435),
    ("robot0:FFJ2", 0.32028208333591573),
    ("robot0:FFJ1", 0.7126053607727917),
    ("robot0:FFJ0", 0.6705281001412586),
    ("robot0:MFJ3", 0.000246444303701037),
    ("robot0:MFJ2", 0.3152655251085491),
    ("robot0:MFJ1", 0.7659800313729842),
    ("robot0:MFJ0", 0.7323156897425923),
    ("robot0:RFJ3", 0.00038520700007378114),
    ("robot0:RFJ2", 0.36743546201985233),
    ("robot0:RFJ1", 0.7119514095008576),
    ("robot0:RFJ0", 0.6699446327514138),
    ("robot0:LFJ4", 0.0525442258033891),
    ("robot0:LFJ3", -0.13615534724474673),
    ("robot0:LFJ2", 0.39872030433433003),
    ("robot0:LFJ1", 0.7415570009679252),
    ("robot0:LFJ0", 0.704096378652974),
    ("robot0:THJ4", 0.003673823825070126),
    ("robot0:THJ3", 0.5506291436028695),
    ("robot0:THJ2", -0.014515151997119306),
    ("robot0:THJ1", -0.0015229223564485414),
    ("robot0:THJ0", -0.7894883021600622),
];

/// Success / reward threshold on the 15-value goal distance.
pub const DISTANCE_THRESHOLD: f64 = 0.01;

/// What `env_setup` leaves behind (tasks.md §5.2, §3).
#[derive(Debug, Clone, PartialEq)]
pub struct HandSetup {
    pub palm_xpos: [f64; 3],
    /// Fingertip positions after setup (15).
    pub initial_goal: [f64; 15],
    pub initial_qpos: Vec<f64>,
    pub initial_qvel: Vec<f64>,
    pub initial_time: f64,
}

/// A HandReach env: one `mjData` over a shared model.
pub struct HandEnv {
    data: Data,
    tips: [usize; 5],
    /// (qpos address, dof address) of every `robot*` joint, in model order.
    robot_joints: Vec<(usize, usize)>,
    /// Per-actuator (centre, half-range, lo, hi).
    actuation: Vec<[f64; 4]>,
    setup: HandSetup,
    goal: [f64; 15],
    obs: GoalObs,
    steps: usize,
}

impl HandEnv {
    /// Builds the env and runs `env_setup` (set the joints, one `mj_forward`).
    pub fn new(model: Arc<Model>) -> Result<HandEnv, EnvError> {
        let task = TaskId::HandReach;
        let m = &*model;
        let mut tips = [0; 5];
        for (t, name) in tips.iter_mut().zip(FINGERTIP_SITES) {
            *t = m.site_id(name)?;
        }
        let palm = m.body_id("robot0:palm")?;
        let to_usize = |v: i32| {
            usize::try_from(v).map_err(|_| EnvError::Model(format!("negative joint address in {}", m.path().display())))
        };
        let mut robot_joints = Vec::new();
        for j in 0..m.njnt() {
            if m.joint_name(j).is_some_and(|n| n.starts_with("robot")) {
                robot_joints.push((to_usize(m.jnt_qposadr()[j])?, to_usize(m.jnt_dofadr()[j])?));
            }
        }
        check_dims(task, 2 * robot_joints.len() + 15, 15, m.nu())?;
        let cr = m.actuator_ctrlrange();
        let actuation = (0..m.nu())
            .map(|i| {
                let (lo, hi) = (cr[2 * i], cr[2 * i + 1]);
                [(hi + lo) / 2.0, (hi - lo) / 2.0, lo, hi]
            })
            .collect();

        let mut data = Data::new(model.clone())?;
        for (name, v) in INITIAL_QPOS {
            let a = to_usize(m.jnt_qposadr()[m.joint_id(name)?])?;
            data.qpos_mut()[a] = v;
        }
        data.forward();
        let mut initial_goal = [0.0; 15];
        for (k, &s) in tips.iter().enumerate() {
            initial_goal[3 * k..3 * k + 3].copy_from_slice(&data.site_xpos()[3 * s..3 * s + 3]);
        }
        let p = &data.xpos()[3 * palm..3 * palm + 3];
        let setup = HandSetup {
            palm_xpos: [p[0], p[1], p[2]],
            initial_goal,
            initial_qpos: data.qpos().to_vec(),
            initial_qvel: data.qvel().to_vec(),
            initial_time: data.time(),
        };
        let obs_dim = task.spec().obs_dim;
        Ok(HandEnv {
            data,
            tips,
            robot_joints,
            actuation,
            setup,
            goal: initial_goal,
            obs: GoalObs { observation: vec![0.0; obs_dim], achieved_goal: vec![0.0; 15], desired_goal: vec![0.0; 15] },
            steps: 0,
        })
    }

    /// The state saved after `env_setup` and the goal-sampling constants.
    pub fn setup_constants(&self) -> &HandSetup {
        &self.setup
    }

    fn reset_sim(&mut self) {
        self.data.reset();
        self.data.set_time(self.setup.initial_time);
        self.data.qpos_mut().copy_from_slice(&self.setup.initial_qpos);
        self.data.qvel_mut().copy_from_slice(&self.setup.initial_qvel);
        self.data.forward();
        self.steps = 0;
    }

    /// Goal sampling (tasks.md §5.4).
    fn sample_goal(&self, rng: &mut dyn rand::RngCore) -> [f64; 15] {
        let finger = rng.random_range(0..4usize);
        let p = self.setup.palm_xpos;
        let mut meeting = [p[0], p[1] - 0.09, p[2] + 0.05];
        for m in &mut meeting {
            let n: f64 = rng.sample(StandardNormal);
            *m += 0.005 * n;
        }
        let mut goal = self.setup.initial_goal;
        for idx in [4, finger] {
            let g = &mut goal[3 * idx..3 * idx + 3];
            let mut dir = [meeting[0] - g[0], meeting[1] - g[1], meeting[2] - g[2]];
            let norm = (dir[0] * dir[0] + dir[1] * dir[1] + dir[2] * dir[2]).sqrt();
            for d in &mut dir {
                *d /= norm;
            }
            for k in 0..3 {
                g[k] = meeting[k] - 0.005 * dir[k];
            }
        }
        if rng.random::<f64>() < 0.1 {
            goal = self.setup.initial_goal;
        }
        goal
    }

    fn compute_obs(&mut self) {
        let n = self.robot_joints.len();
        let qpos = self.data.qpos();
        let qvel = self.data.qvel();
        let sx = self.data.site_xpos();
        let o = &mut self.obs.observation;
        for (k, &(qa, da)) in self.robot_joints.iter().enumerate() {
            o[k] = qpos[qa];
            o[n + k] = qvel[da];
        }
        for (k, &s) in self.tips.iter().enumerate() {
            self.obs.achieved_goal[3 * k..3 * k + 3].copy_from_slice(&sx[3 * s..3 * s + 3]);
        }
        o[2 * n..2 * n + 15].copy_from_slice(&self.obs.achieved_goal);
        self.obs.desired_goal.copy_from_slice(&self.goal);
    }
}

impl GoalEnv for HandEnv {
    fn task(&self) -> TaskId {
        TaskId::HandReach
    }

    fn reset(&mut self, rng: &mut dyn rand::RngCore) -> &GoalObs {
        self.reset_sim();
        self.goal = self.sample_goal(rng);
        self.compute_obs();
        &self.obs
    }

    /// `object_xy` is ignored (the hand has no object).
    fn reset_to(&mut self, goal: &[f64], _object_xy: Option<[f64; 2]>) -> Result<&GoalObs, EnvError> {
        let goal: [f64; 15] = goal.try_into().map_err(|_| EnvError::GoalShape { got: goal.len(), expected: 15 })?;
        self.reset_sim();
        self.goal = goal;
        self.compute_obs();
        Ok(&self.obs)
    }

    fn step(&mut self, action: &[f64]) -> Result<StepOutcome, EnvError> {
        let nu = self.actuation.len();
        if action.len() != nu {
            return Err(EnvError::ActionShape { got: action.len(), expected: nu });
        }
        let ctrl = self.data.ctrl_mut();
        for ((c, &a), &[centre, half, lo, hi]) in ctrl.iter_mut().zip(action).zip(&self.actuation) {
            let a = a.clamp(-1.0, 1.0);
            // np.clip semantics without `f64::clamp`'s panic on a malformed range.
            *c = (centre + a * half).max(lo).min(hi);
        }
        for _ in 0..N_SUBSTEPS {
            self.data.step();
        }
        self.steps += 1;
        self.compute_obs();
        Ok(StepOutcome {
            reward: goal::sparse_reward(&self.obs.achieved_goal, &self.goal, DISTANCE_THRESHOLD),
            is_success: goal::is_success(&self.obs.achieved_goal, &self.goal, DISTANCE_THRESHOLD),
            truncated: self.steps >= TaskId::HandReach.spec().max_episode_steps,
        })
    }

    fn obs(&self) -> &GoalObs {
        &self.obs
    }

    fn data(&self) -> &Data {
        &self.data
    }

    fn data_mut(&mut self) -> &mut Data {
        &mut self.data
    }
}
